//! A camera's own frame sizes through tracking: the same simulated demonstration recorded at
//! the shipped model's 64² and at a RealSense's 640×480, 848×480 and 1280×720 tracks as well
//! at each (the model sees every frame at the scale it learnt); a recording without a person
//! in it is refused on one line.

mod common;

use std::path::{Path, PathBuf};

use common::{ok, record_demos, s, stderr_line, watchlearn};

fn shipped_model() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models/keypoints-small-64")
}

/// One placement demonstration of seed 7300 seen by the side camera at `width`×`height`.
fn record(root: &Path, width: u32, height: u32) -> PathBuf {
    let cfg = root.join(format!("cameras-{width}x{height}.toml"));
    std::fs::write(
        &cfg,
        format!("[cameras]\nviews = [\"side\"]\nwidth = {width}\n"),
    )
    .unwrap();
    let out = root.join(format!("demos-{width}x{height}"));
    record_demos(
        &out,
        "place",
        "human",
        1,
        height,
        &["--seed", "7300", "--config", s(&cfg)],
    );
    out
}

/// `keypoints track` of the shipped model on the episode's side camera.
fn track(episode: &Path) -> std::process::Output {
    watchlearn(&[
        "-q",
        "keypoints",
        "track",
        s(episode),
        "--model",
        s(&shipped_model()),
        "--camera",
        "side",
    ])
}

/// `keypoints eval` of the shipped model on the side camera: per keypoint, the mean 2D error
/// in the frame's pixels and the mean 3D error in cm.
fn errors(demos: &Path) -> Vec<(f64, f64)> {
    let report: serde_json::Value = serde_json::from_str(&ok(&watchlearn(&[
        "-q",
        "keypoints",
        "eval",
        "--episodes",
        s(demos),
        "--model",
        s(&shipped_model()),
        "--camera",
        "side",
        "--json",
    ])))
    .unwrap();
    report["keypoints"]
        .as_array()
        .unwrap()
        .iter()
        .map(|k| {
            (
                k["error_2d_px_mean"].as_f64().unwrap(),
                k["error_3d_cm_mean"].as_f64().unwrap(),
            )
        })
        .collect()
}

#[test]
fn a_camera_s_own_frame_sizes_track_as_well_as_the_model_s_own() {
    let root = tempfile::tempdir().unwrap();
    let square = errors(&record(root.path(), 64, 64));
    for (width, height) in [(640, 480), (848, 480), (1280, 720)] {
        let demos = record(root.path(), width, height);
        let episode = demos.join("episode_0000");
        // `keypoints track` takes the frames as they are and reports in their pixels.
        let text = ok(&track(&episode));
        assert!(text.contains("tracked"), "{text}");
        let line = std::fs::read_to_string(episode.join("keypoints_side.jsonl")).unwrap();
        let first: serde_json::Value = serde_json::from_str(line.lines().next().unwrap()).unwrap();
        let uv = first["keypoints"][0]["uv"].as_array().unwrap();
        let u = uv[0].as_f64().unwrap();
        assert!(u > 64.0 && u < f64::from(width), "{first}");
        // Errors in the model's 64-px frame: the frame's pixels × 64 / height (same vertical
        // field of view, so one 64² pixel is height / 64 of the frame's); the mean over the
        // three keypoints within 10 % of the 64² frames' (the target).
        let here = errors(&demos);
        let mean = |v: &[(f64, f64)], scale: f64| {
            (
                v.iter().map(|e| e.0 * scale).sum::<f64>() / 3.0,
                v.iter().map(|e| e.1).sum::<f64>() / 3.0,
            )
        };
        let (px, cm) = mean(&here, 64.0 / f64::from(height));
        let (px64, cm64) = mean(&square, 1.0);
        eprintln!(
            "{width}×{height}: {px:.3} px of 64, {cm:.3} cm; 64²: {px64:.3} px, {cm64:.3} cm"
        );
        assert!(
            px <= 1.1 * px64,
            "{width}×{height}: 2D {px:.3} px of 64 against {px64:.3} at 64²"
        );
        assert!(
            cm <= 1.1 * cm64,
            "{width}×{height}: 3D {cm:.3} cm against {cm64:.3} at 64²"
        );
    }
}

#[test]
fn a_recording_without_a_person_is_refused_on_one_line() {
    let root = tempfile::tempdir().unwrap();
    let demos = record(root.path(), 640, 480);
    let episode = demos.join("episode_0000");
    // No person: a gradient with a moving square, every frame.
    let frames = episode.join("side/rgb");
    let mut files: Vec<PathBuf> = std::fs::read_dir(&frames)
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    files.sort();
    for (t, file) in files.iter().enumerate() {
        let image = image::RgbImage::from_fn(640, 480, |x, y| {
            let inside = (x as usize).abs_diff(100 + 4 * t) < 30 && (y as i64 - 240).abs() < 30;
            if inside {
                image::Rgb([230, 40, 40])
            } else {
                image::Rgb([(x * 255 / 640) as u8, (y * 255 / 480) as u8, 128])
            }
        });
        image.save(file).unwrap();
    }
    let out = track(&episode);
    assert!(!out.status.success());
    let err = stderr_line(&out);
    assert!(err.contains("camera side: a confident hand in"), "{err}");
    assert!(err.contains("fewer than 50 %"), "{err}");
    // Nothing was written.
    assert!(!episode.join("actions_side.json").exists());
    assert!(!episode.join("keypoints_side.jsonl").exists());
}
