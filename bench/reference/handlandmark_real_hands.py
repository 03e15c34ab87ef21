"""Reference for the hand landmark model in Rust: MediaPipe's hand_landmark_full as ONNX
(scripts/setup-handlandmark) under onnxruntime, measured on the 16 labelled real photos in
../shared/real-hands/ (read from there, never copied), plus its inference time per 224² crop.

Top-down protocol (the labelled hand box is given, as when a landmark model is evaluated on its
own): pass 1 crops a square around the box centre, side = SCALE x max(box w, h), no rotation,
resized to 224² (bilinear, edges replicated as MediaPipe's CPU ImageToTensor does), RGB / 255.
SCALE = 1.4 is MediaPipe's own crop size expressed in full-hand boxes, not fitted to these
images: MediaPipe tracks with a crop 2.0 x the box of the 12 palm landmarks (wrist, thumb CMC to
IP, the four MCPs and the index/middle/ring/little PIPs; hand_landmark_landmarks_to_roi.pbtxt),
and on an open hand those reach the PIP joints, about 0.7 of the wrist-to-fingertip length
(metacarpal ~0.45 + proximal phalanx ~0.25), so 2.0 x 0.7 = 1.4 full-hand boxes.
Pass 2 re-crops exactly as MediaPipe's tracking does from the previous landmarks (here pass 1's):
HandLandmarksToRectCalculator's rotated box of those 12 landmarks, rotated so wrist -> mean of
the index/middle/ring PIPs points up, then RectTransformation scale 2.0, shift_y -0.1,
square_long.

Errors are in the photo's pixels, for wrist (MediaPipe landmark 0), thumb tip (4) and index tip
(8); hand size = max(box w, h); PCK at 0.2 hand sizes. The wrist offset (model minus label, in
hand sizes) is also given along the label's own hand axis (wrist -> middle MCP, from the
sources' 21-point annotations; + = towards the fingers), per source set, over the hands the
model keeps (presence > 0.5), because the sets put the wrist at different places on the forearm.

Usage: .venv-mediapipe/bin/python bench/reference/handlandmark_real_hands.py \\
         [--model build/handlandmark/hand_landmark_full.onnx] [--data ../shared/real-hands]
Prints a table, then one JSON line.
"""

import argparse
import json
import math
import time
from pathlib import Path

import cv2
import numpy as np
import onnxruntime as ort

SIZE = 224
SCALE = 1.4
POINTS = {"wrist": 0, "thumb_tip": 4, "index_tip": 8}  # label name -> MediaPipe landmark
PALM = [0, 1, 2, 3, 5, 6, 9, 10, 13, 14, 17, 18]  # HandLandmarksToRectCalculator's subset


def rot(a):
    return np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])


def crop(img, centre, side, angle):
    """The 224² RGB float crop of the square (continuous image coordinates: a pixel's centre
    is at index + 0.5) with this centre, side and rotation (MediaPipe's: crop x axis =
    R(angle) (1, 0) in the image, y down)."""
    a = rot(angle) * (side / SIZE)
    # warpAffine maps destination pixel indices to source indices; shift both by half a pixel.
    t = np.asarray(centre) + a @ np.array([0.5 - SIZE / 2, 0.5 - SIZE / 2]) - 0.5
    m = np.hstack([a, t[:, None]])
    out = cv2.warpAffine(img, m, (SIZE, SIZE), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                         borderMode=cv2.BORDER_REPLICATE)
    return out.astype(np.float32) / 255.0


def run(sess, img, centre, side, angle):
    """Landmarks (21 x 2, COCO pixel indices of the photo) and the presence score."""
    x = crop(img, centre, side, angle).transpose(2, 0, 1)[None]
    lm, presence = sess.run(["Identity", "Identity_1"], {"input_1": np.ascontiguousarray(x)})
    u = lm.reshape(21, 3)[:, :2] / SIZE - 0.5  # crop-normalised, centred
    pts = np.asarray(centre) + side * u @ rot(angle).T
    return pts - 0.5, float(presence.item())


def tracking_roi(pts):
    """MediaPipe's next-frame ROI from landmarks (pixel coordinates): centre, side, rotation."""
    p = pts[PALM] + 0.5
    x0, y0 = p[0]
    x1, y1 = ((p[4] + p[8]) / 2 + p[6]) / 2  # mean of index/ring PIPs, then with middle PIP
    angle = math.pi / 2 - math.atan2(-(y1 - y0), x1 - x0)
    angle = angle - 2 * math.pi * math.floor((angle + math.pi) / (2 * math.pi))
    c0 = (p.min(0) + p.max(0)) / 2
    q = (p - c0) @ rot(-angle).T  # into the hand's upright frame
    lo, hi = q.min(0), q.max(0)
    centre = c0 + rot(angle) @ ((lo + hi) / 2)
    w, h = hi - lo
    centre = centre + rot(angle) @ np.array([0.0, -0.1 * h])  # shift_y -0.1 (before squaring)
    return centre, 2.0 * max(w, h), angle


def summary(errs, sizes):
    e, s = np.array(errs), np.array(sizes)
    return {"n": len(e), "mean_px": float(e.mean()), "median_px": float(np.median(e)),
            "pck_0.2": float((e <= 0.2 * s).mean()), "mean_per_size": float((e / s).mean())}


def timing(model, threads, reps=200):
    so = ort.SessionOptions()
    so.intra_op_num_threads = threads
    so.inter_op_num_threads = 1
    sess = ort.InferenceSession(model, so, providers=["CPUExecutionProvider"])
    x = np.random.default_rng(0).random((1, 3, SIZE, SIZE), dtype=np.float32)
    for _ in range(20):
        sess.run(None, {"input_1": x})
    ts = []
    for _ in range(reps):
        t = time.perf_counter()
        sess.run(None, {"input_1": x})
        ts.append((time.perf_counter() - t) * 1e3)
    return {"threads": threads, "median_ms": float(np.median(ts)), "p10_ms": float(np.percentile(ts, 10))}


def main():
    ap = argparse.ArgumentParser()
    root = Path(__file__).resolve().parents[2]
    ap.add_argument("--model", default=str(root / "build/handlandmark/hand_landmark_full.onnx"))
    ap.add_argument("--data", default=str(root.parent / "shared/real-hands"))
    args = ap.parse_args()
    data = Path(args.data)
    doc = json.loads((data / "real-hands.json").read_text())
    images = {im["id"]: im for im in doc["images"]}
    names = doc["categories"][0]["keypoints"]
    # The sources' own 21 points, by file name, for the hand axis of the wrist offset.
    axis = {}
    for src in ("freihand", "onehand10k", "panoptic"):
        o = json.loads((data / f"original-{src}.json").read_text())
        files = {im["id"]: im["file_name"] for im in o["images"]}
        for a in o["annotations"]:
            k = np.array(a["keypoints"], dtype=float).reshape(21, 3)
            if k[0, 2] > 0 and k[9, 2] > 0:
                d = k[9, :2] - k[0, :2]
                axis[f"images/{src}_{files[a['image_id']]}"] = d / np.linalg.norm(d)

    so = ort.SessionOptions()
    so.intra_op_num_threads = 2
    sess = ort.InferenceSession(args.model, so, providers=["CPUExecutionProvider"])
    passes = {"pass1": {n: ([], []) for n in names}, "pass2": {n: ([], []) for n in names}}
    offsets, presence = {}, {"pass1": [], "pass2": []}
    for a in doc["annotations"]:
        im = images[a["image_id"]]
        bgr = cv2.imread(str(data / im["file_name"]), cv2.IMREAD_COLOR)
        img = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
        bx, by, bw, bh = a["bbox"]
        size = max(bw, bh)
        kp = np.array(a["keypoints"], dtype=float).reshape(-1, 3)
        pts1, p1 = run(sess, img, (bx + bw / 2, by + bh / 2), SCALE * size, 0.0)
        pts2, p2 = run(sess, img, *tracking_roi(pts1))
        presence["pass1"].append(p1)
        presence["pass2"].append(p2)
        src = Path(im["file_name"]).name.split("_")[0]
        for key, pts, pres in (("pass1", pts1, p1), ("pass2", pts2, p2)):
            for n, (x, y, v) in zip(names, kp):
                if v > 0:
                    passes[key][n][0].append(float(np.hypot(*(pts[POINTS[n]] - (x, y)))))
                    passes[key][n][1].append(size)
            # Only hands the model keeps (presence > 0.5, MediaPipe's threshold): a miss says
            # nothing about where a label set puts the wrist.
            if kp[0, 2] > 0 and im["file_name"] in axis and pres > 0.5:
                d = (pts[0] - kp[0, :2]) / size
                ax = axis[im["file_name"]]
                offsets.setdefault(key, {}).setdefault(src, []).append(
                    (d[0], d[1], d @ ax, ax[0] * d[1] - ax[1] * d[0]))

    result = {"model": Path(args.model).name, "scale": SCALE, "onnxruntime": ort.__version__,
              "presence_mean": {k: float(np.mean(v)) for k, v in presence.items()},
              "presence_below_0.5": {k: int(np.sum(np.array(v) <= 0.5)) for k, v in presence.items()}}
    for key in passes:
        result[key] = {n: summary(*passes[key][n]) for n in names}
        result[key]["wrist_offset_hand_sizes"] = {
            src: dict(zip(["dx", "dy", "along_axis", "across_axis"], np.mean(v, 0).round(3).tolist()),
                      n=len(v)) for src, v in sorted(offsets[key].items())}
    result["timing"] = [timing(args.model, t) for t in (1, 2)]

    for key in passes:
        kept = len(presence[key]) - result["presence_below_0.5"][key]
        print(f"{key}: the model keeps {kept} of {len(presence[key])} hands (presence > 0.5)")
        print(f"{key}: {'point':<10} {'n':>3} {'mean px':>8} {'median':>7} {'PCK0.2':>7} {'err/size':>8}")
        for n in names:
            s = result[key][n]
            print(f"       {n:<10} {s['n']:>3} {s['mean_px']:>8.1f} {s['median_px']:>7.1f} "
                  f"{s['pck_0.2']:>7.2f} {s['mean_per_size']:>8.3f}")
        for src, o in result[key]["wrist_offset_hand_sizes"].items():
            print(f"       wrist offset {src:<10} (n={o['n']}): dx {o['dx']:+.3f} dy {o['dy']:+.3f} "
                  f"along hand axis {o['along_axis']:+.3f} across {o['across_axis']:+.3f} hand sizes")
    for t in result["timing"]:
        print(f"onnxruntime {ort.__version__}, {t['threads']} thread(s): {t['median_ms']:.2f} ms per 224² crop (median)")
    print(json.dumps(result))


if __name__ == "__main__":
    main()
