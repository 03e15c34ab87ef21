//! The real-hand path through the command line: `keypoints score` of the hand landmark module
//! (keypoints-real) on labelled images of two sizes, top-down from their hand boxes, with the
//! hand-normalised figures; a module whose converted model is missing or corrupt is one line.
//! Needs `scripts/setup-handlandmark`'s output (`scripts/test` runs it).

mod common;

use std::path::{Path, PathBuf};

use common::{copy_dir, ok, s, stderr_line};

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn watchlearn_with_modules(modules: &Path, args: &[&str]) -> std::process::Output {
    std::process::Command::new(env!("CARGO_BIN_EXE_watchlearn"))
        .args(args)
        .env_remove("WATCHLEARN_CONFIG")
        .env("WATCHLEARN_MODULE_PATH", modules)
        .output()
        .unwrap()
}

/// A COCO keypoint file of the fixture's rendered hand, once at 224² and once pasted into a
/// 640×480 frame, labelled where the fixture's ONNX output puts our three keypoints.
fn labelled_hand(dir: &Path) -> PathBuf {
    let fixture = repo().join("build/handlandmark");
    let reference: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(fixture.join("reference.json"))
            .expect("run `bash scripts/setup-handlandmark` first"),
    )
    .unwrap();
    let landmarks: Vec<f64> = reference["outputs"]
        .as_array()
        .unwrap()
        .iter()
        .find(|o| o["name"] == "Identity")
        .unwrap()["onnx"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    let hand = image::open(fixture.join("reference-input.png"))
        .unwrap()
        .to_rgb8();
    hand.save(dir.join("hand-224.png")).unwrap();
    let mut frame = image::RgbImage::from_pixel(640, 480, image::Rgb([128, 128, 128]));
    image::imageops::overlay(&mut frame, &hand, 300, 150);
    frame.save(dir.join("hand-640.png")).unwrap();
    // COCO keypoints are pixel indices: the continuous coordinate minus half a pixel.
    let point = |i: usize, dx: f64, dy: f64| {
        vec![
            landmarks[3 * i] + dx - 0.5,
            landmarks[3 * i + 1] + dy - 0.5,
            2.0,
        ]
    };
    let annotation = |id: u64, dx: f64, dy: f64| {
        let keypoints: Vec<f64> = [0, 4, 8].iter().flat_map(|&i| point(i, dx, dy)).collect();
        serde_json::json!({
            "id": id, "image_id": id, "category_id": 1, "keypoints": keypoints,
            "num_keypoints": 3, "bbox": [dx + 40.0, dy + 40.0, 150.0, 150.0], "area": 22500.0,
            "iscrowd": 0
        })
    };
    let coco = serde_json::json!({
        "images": [
            {"id": 1, "file_name": "hand-224.png", "width": 224, "height": 224},
            {"id": 2, "file_name": "hand-640.png", "width": 640, "height": 480}
        ],
        "annotations": [annotation(1, 0.0, 0.0), annotation(2, 300.0, 150.0)],
        "categories": [{"id": 1, "name": "hand", "supercategory": "person",
                        "keypoints": ["wrist", "thumb_tip", "index_tip"], "skeleton": [[1, 2], [1, 3]]}]
    });
    let path = dir.join("hand.json");
    std::fs::write(&path, coco.to_string()).unwrap();
    path
}

#[test]
fn the_hand_landmark_module_scores_images_of_any_size_and_a_missing_model_is_one_line() {
    let tmp = tempfile::tempdir().unwrap();
    let coco = labelled_hand(tmp.path());
    let modules = repo().join("models");
    let text = ok(&watchlearn_with_modules(
        &modules,
        &[
            "-q",
            "keypoints",
            "score",
            "--module",
            "keypoints-real",
            "--data",
            s(&coco),
            "--crop",
            "hand-box",
            "--json",
        ],
    ));
    let scores: serde_json::Value = serde_json::from_str(&text).unwrap();
    assert_eq!(scores["images"], 2, "{scores}");
    assert_eq!(scores["one_size"], false, "{scores}");
    for k in 0..3 {
        let e = &scores["keypoints"][k][1];
        assert_eq!(e["count"], 2, "{e}");
        assert_eq!(e["missed"], 0, "{e}");
        // Labelled where the model put them on the exact 224² window: found again within a
        // few pixels from the hand box, in both images.
        assert!(e["mean_px"].as_f64().unwrap() < 8.0, "{scores}");
        assert_eq!(e["pck_hand"], 1.0, "{scores}");
        assert!(e["mean_hand"].as_f64().unwrap() < 0.06, "{scores}");
    }

    // The module without its converted model (or with a corrupt one): one line each.
    let broken = tmp.path().join("modules");
    copy_dir(
        &modules.join("keypoints-real"),
        &broken.join("keypoints-real"),
    );
    let onnx = broken.join("keypoints-real/hand_landmark_full.onnx");
    std::fs::remove_file(&onnx).unwrap();
    let args = [
        "-q",
        "keypoints",
        "score",
        "--module",
        "keypoints-real",
        "--data",
        s(&coco),
    ];
    let out = watchlearn_with_modules(&broken, &args);
    assert!(!out.status.success());
    let err = stderr_line(&out);
    assert!(
        err.contains("hand_landmark_full.onnx: listed in")
            && err.contains("but missing (made by `bash scripts/setup-handlandmark`)"),
        "{err}"
    );
    std::fs::write(&onnx, b"not a model").unwrap();
    let out = watchlearn_with_modules(&broken, &args);
    assert!(!out.status.success());
    let err = stderr_line(&out);
    assert!(err.contains("does not match"), "{err}");
    // Tracking with such a folder is refused on one line too.
    let out = watchlearn_with_modules(
        &broken,
        &[
            "-q",
            "keypoints",
            "track",
            s(tmp.path()),
            "--model",
            s(&broken.join("keypoints-real")),
        ],
    );
    assert!(!out.status.success());
    stderr_line(&out);
}
