//! The hand landmark model (keypoints-real) run from Rust through ONNX Runtime against the
//! fixture `scripts/setup-handlandmark` made from the PyPI wheel: the same landmarks as the
//! wheel's tflite model and as onnxruntime's Python API gave on a rendered hand; a missing or
//! corrupt model file is one line naming it. Needs the setup script's output (`scripts/test`
//! runs it); without it the test fails saying so, never skips.

use std::path::{Path, PathBuf};

use watchlearn_keypoints::landmark::{HandLandmarker, INPUT, LandmarkError, OrientedWindow};

fn fixture_dir() -> PathBuf {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../build/handlandmark");
    assert!(
        dir.join("reference.json").is_file(),
        "{}: no fixture; run `bash scripts/setup-handlandmark` first",
        dir.display()
    );
    dir
}

fn numbers(v: &serde_json::Value) -> Vec<f64> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect()
}

#[test]
fn the_onnx_model_gives_the_wheel_s_landmarks_on_the_reference_input() {
    let dir = fixture_dir();
    let reference: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("reference.json")).unwrap())
            .unwrap();
    let image = image::open(dir.join("reference-input.png"))
        .unwrap()
        .to_rgb8();
    assert_eq!(image.dimensions(), (INPUT as u32, INPUT as u32));
    let model = HandLandmarker::load(&dir.join("hand_landmark_full.onnx"), 1).unwrap();
    // The window that covers the 224² image exactly samples it unchanged: value = png / 255.
    let window = OrientedWindow {
        centre: [112.0, 112.0],
        side: INPUT as f64,
        angle: 0.0,
    };
    let (points, presence) = model.infer(window.sample(&image)).unwrap();
    let outputs = reference["outputs"].as_array().unwrap();
    let landmarks = outputs.iter().find(|o| o["name"] == "Identity").unwrap();
    let present = outputs.iter().find(|o| o["name"] == "Identity_1").unwrap();
    for runtime in ["onnx", "tflite"] {
        let expected = numbers(&landmarks[runtime]);
        assert_eq!(expected.len(), 63);
        let worst = points
            .iter()
            .flatten()
            .zip(&expected)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        // The fixture's own tflite-vs-ONNX difference is 1e-4 px; a wrong layout or scale
        // would be tens of pixels off.
        assert!(worst < 1e-3, "{runtime}: landmarks differ by {worst} px");
        let p = numbers(&present[runtime])[0];
        assert!(
            (presence - p).abs() < 1e-4,
            "{runtime}: presence {presence} vs {p}"
        );
    }
    assert!(presence > 0.5, "the rendered hand is a hand: {presence}");
    // Through the window again, the landmarks come back in the image's pixels (here the
    // input's own).
    let found = model.in_window(&image, window).unwrap();
    let wrist = found.keypoints()[0].0;
    assert!((wrist[0] - points[0][0]).abs() < 1e-3 && (wrist[1] - points[0][1]).abs() < 1e-3);
}

#[test]
fn a_missing_or_corrupt_model_file_is_one_line_naming_it() {
    fixture_dir();
    let tmp = tempfile::tempdir().unwrap();
    let missing = tmp.path().join("hand_landmark_full.onnx");
    let err = HandLandmarker::load(&missing, 1).unwrap_err();
    assert!(matches!(err, LandmarkError::MissingModel(_)), "{err}");
    let text = err.to_string();
    assert!(
        text.starts_with(&missing.display().to_string())
            && text.contains("scripts/setup-handlandmark")
            && !text.contains('\n'),
        "{text}"
    );
    let corrupt = tmp.path().join("corrupt.onnx");
    std::fs::write(&corrupt, b"\x08\x07not a protobuf at all").unwrap();
    let err = HandLandmarker::load(&corrupt, 1).unwrap_err();
    assert!(matches!(err, LandmarkError::BadModel { .. }), "{err}");
    let text = err.to_string();
    assert!(
        text.starts_with(&format!("{}: not a hand landmark model", corrupt.display())),
        "{text}"
    );
    assert_eq!(text.lines().count(), 1, "{text}");
}
