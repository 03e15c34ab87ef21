"""Writes the hand-landmark reference fixture for the Rust side (run by scripts/setup-handlandmark
with .venv-mediapipe/bin/python; setup only, never the product path).

It renders a deterministic, hand-like 224x224 RGB picture (a palm and five fingers on a
gradient; no real photo, so the fixture carries no third-party image), stores it as an 8-bit PNG
(the model's input is then png / 255, since MediaPipe's hand_landmark_cpu graph feeds the tflite
model RGB floats in [0, 1]), and runs it through both the original tflite model (tflite-runtime)
and the converted ONNX model (onnxruntime), recording every output of both and their largest
difference. The ONNX model takes NCHW (tflite2onnx transposes the tflite NHWC input); the
fixture records both layouts so Rust knows which one it feeds.

Usage: python scripts/handlandmark-reference.py TFLITE ONNX OUT_DIR
"""

import hashlib
import json
import sys
from pathlib import Path

import cv2
import numpy as np
import onnxruntime as ort
import tflite_runtime.interpreter as tfl
from PIL import Image

SIZE = 224
# What each output is, in MediaPipe's own order (hand_landmark_cpu.pbtxt splits the tflite
# outputs 0..3 into these); the names are the tensors' names in both models.
MEANING = {
    "Identity": "21 landmarks x (x, y, z): x, y in crop pixels (0..224, continuous), z relative depth",
    "Identity_1": "hand presence score (after sigmoid; MediaPipe keeps the hand when > 0.5)",
    "Identity_2": "handedness score (after sigmoid; MediaPipe's binary label map: Left, Right)",
    "Identity_3": "21 world landmarks x (x, y, z) in metres, origin at the hand's centre",
}


def render_hand():
    """A right hand, palm towards the camera, fingers up, drawn with anti-aliased OpenCV
    primitives (deterministic for a given OpenCV; the PNG is what the fixture pins anyway)."""
    yy, xx = np.mgrid[0:SIZE, 0:SIZE].astype(np.float32) / (SIZE - 1)
    img = np.stack([60 + 80 * xx, 70 + 60 * yy, 90 + 50 * (1 - xx)], -1).astype(np.uint8)
    skin, shade = (224, 172, 140), (196, 140, 110)
    cv2.ellipse(img, (112, 150), (46, 52), 0, 0, 360, skin, -1, cv2.LINE_AA)  # palm
    cv2.rectangle(img, (86, 180), (138, 224), skin, -1, cv2.LINE_AA)  # wrist / forearm
    # Fingers: (base, tip, width) for index, middle, ring, little, then the thumb.
    fingers = [((88, 108), (80, 40), 17), ((108, 102), (108, 28), 18),
               ((127, 105), (136, 38), 17), ((145, 115), (160, 62), 14),
               ((70, 150), (40, 112), 19)]
    for (base, tip, w) in fingers:
        cv2.line(img, base, tip, skin, w, cv2.LINE_AA)
        # A knuckle crease halfway, so the fingers have some structure to find.
        mid = ((base[0] + tip[0]) // 2, (base[1] + tip[1]) // 2)
        cv2.circle(img, mid, 2, shade, -1, cv2.LINE_AA)
    return img


def main():
    tflite_path, onnx_path, out_dir = Path(sys.argv[1]), Path(sys.argv[2]), Path(sys.argv[3])
    png = out_dir / "reference-input.png"
    Image.fromarray(render_hand(), "RGB").save(png)
    # Read the PNG back, so the float input is exactly what Rust gets from the file.
    rgb = np.asarray(Image.open(png).convert("RGB"))
    nhwc = (rgb.astype(np.float32) / 255.0)[None]
    nchw = np.ascontiguousarray(nhwc.transpose(0, 3, 1, 2))

    it = tfl.Interpreter(str(tflite_path), num_threads=1)
    it.allocate_tensors()
    inp = it.get_input_details()[0]
    it.set_tensor(inp["index"], nhwc)
    it.invoke()
    tfl_out = {d["name"]: it.get_tensor(d["index"]) for d in it.get_output_details()}

    so = ort.SessionOptions()
    so.intra_op_num_threads = 1
    sess = ort.InferenceSession(str(onnx_path), so, providers=["CPUExecutionProvider"])
    x = sess.get_inputs()[0]
    onnx_out = dict(zip([o.name for o in sess.get_outputs()], sess.run(None, {x.name: nchw})))

    outputs, worst = [], 0.0
    for o in sess.get_outputs():
        a, b = tfl_out[o.name], onnx_out[o.name]
        diff = float(np.abs(a - b).max())
        worst = max(worst, diff)
        outputs.append({"name": o.name, "shape": list(b.shape), "meaning": MEANING.get(o.name, ""),
                        "tflite": a.reshape(-1).tolist(), "onnx": b.reshape(-1).tolist(),
                        "max_abs_diff": diff})
    doc = {
        "model": {"onnx": onnx_path.name, "onnx_sha256": sha256(onnx_path),
                  "tflite": "mediapipe==0.10.21 mediapipe/modules/hand_landmark/" + tflite_path.name,
                  "tflite_sha256": sha256(tflite_path),
                  "onnxruntime": ort.__version__},
        "input": {"png": png.name, "png_sha256": sha256(png), "name": x.name,
                  "onnx_shape": list(x.shape), "onnx_layout": "NCHW",
                  "tflite_shape": [int(v) for v in inp["shape"]], "tflite_layout": "NHWC",
                  "dtype": "float32", "channels": "RGB", "range": [0.0, 1.0],
                  "from_png": "value = png_u8 / 255",
                  "sum": float(nchw.sum(dtype=np.float64))},
        "outputs": outputs,
        "max_abs_diff_tflite_vs_onnx": worst,
    }
    (out_dir / "reference.json").write_text(json.dumps(doc, indent=1) + "\n")
    lm = onnx_out["Identity"].reshape(21, 3)
    print(f"presence {onnx_out['Identity_1'].item():.3f}, wrist at ({lm[0, 0]:.1f}, {lm[0, 1]:.1f}) px, "
          f"max |tflite - onnx| {worst:.3g}")


def sha256(path):
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


if __name__ == "__main__":
    main()
