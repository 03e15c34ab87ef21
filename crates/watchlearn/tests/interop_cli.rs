//! Real-recording import and dataset export end to end through the CLI: a generated RealSense
//! bag and an image folder become episodes that `data check` passes; simulated episodes go out
//! as COCO and LeRobotDataset v3.0, and LeRobot's own loader (when its venv exists) reads back
//! the same frames, actions and lengths.

#[path = "../../watchlearn-interop/tests/support/bag_writer.rs"]
mod bag_writer;
mod common;

use std::path::{Path, PathBuf};
use std::process::Command;

use common::{ok, record_demos, s, stderr_line, watchlearn};
use watchlearn_data::{Episode, list_episodes};

fn record(task: &str, dir: &Path, episodes: &str) {
    record_demos(dir, task, "robot", episodes.parse().unwrap(), 16, &[]);
}

fn small_bag(path: &Path) {
    use bag_writer::{realsense_frame, realsense_header, write_bag};
    let (w, h) = (8u32, 6u32);
    let mut m = realsense_header(w, h, [6.0, 6.0, 3.5, 2.5]);
    for i in 0..4u32 {
        let t = 1_000_000_000 + u64::from(i) * 50_000_000;
        let rgb: Vec<u8> = (0..w * h * 3).map(|v| (v + i) as u8).collect();
        let depth: Vec<u8> = (0..w * h).flat_map(|_| 800u16.to_le_bytes()).collect();
        m.extend(realsense_frame(i + 1, t, w, h, &rgb, &depth));
    }
    write_bag(path, "lz4", &m, 4);
}

#[test]
fn a_bag_and_a_folder_import_and_pass_data_check_and_bad_input_fails_on_one_line() {
    let tmp = tempfile::tempdir().unwrap();
    let t = tmp.path();
    let bag = t.join("demo.bag");
    small_bag(&bag);
    let ep = t.join("bag-episode");
    let out = ok(&watchlearn(&[
        "-q",
        "import",
        "bag",
        s(&bag),
        "--out",
        s(&ep),
        "--task",
        "place",
        "--camera",
        "front",
    ]));
    assert!(out.contains("4 frames at 20 fps"), "{out}");
    let episode = Episode::open(&ep).unwrap();
    assert_eq!(episode.len(), 4);
    assert_eq!(
        episode.depth_mm("front", 2).unwrap().get_pixel(3, 3)[0],
        800
    );
    let check = ok(&watchlearn(&["data", "check", s(&ep)]));
    assert!(check.contains("0 error(s), 0 warning(s)"), "{check}");

    // Folder import from the bag episode's own files.
    let folder = t.join("folder");
    std::fs::create_dir_all(&folder).unwrap();
    for stream in ["rgb", "depth"] {
        let dst = folder.join(stream);
        std::fs::create_dir_all(&dst).unwrap();
        for i in 0..4 {
            std::fs::copy(
                episode.frame_path("front", stream, i),
                dst.join(format!("{i:04}.png")),
            )
            .unwrap();
        }
    }
    std::fs::write(
        folder.join("intrinsics.json"),
        r#"{"fx": 6, "fy": 6, "cx": 3.5, "cy": 2.5, "width": 8, "height": 6, "depth_scale": 0.001}"#,
    )
    .unwrap();
    let ep2 = t.join("folder-episode");
    ok(&watchlearn(&[
        "-q",
        "import",
        "folder",
        s(&folder),
        "--out",
        s(&ep2),
        "--fps",
        "20",
    ]));
    let check = ok(&watchlearn(&["data", "check", s(&ep2)]));
    assert!(check.contains("4 frames at 20 fps"), "{check}");

    // data check finds a broken episode: a depth frame replaced by an 8-bit one.
    image::GrayImage::new(8, 6)
        .save(ep2.join("realsense/depth/000002.png"))
        .unwrap();
    let bad = watchlearn(&["data", "check", s(&ep2)]);
    assert!(!bad.status.success());
    let text = String::from_utf8_lossy(&bad.stdout);
    assert!(text.contains("000002.png: L8 pixels"), "{text}");
    assert!(stderr_line(&bad).contains("1 error(s) found"));

    // One-line errors, nothing written.
    let truncated = t.join("truncated.bag");
    let bytes = std::fs::read(&bag).unwrap();
    std::fs::write(&truncated, &bytes[..bytes.len() / 2]).unwrap();
    let no_depth = t.join("no-depth");
    std::fs::create_dir_all(no_depth.join("rgb")).unwrap();
    for (args, expected) in [
        (
            vec!["import", "bag", s(&truncated), "--out", s(&t.join("x"))],
            "truncated",
        ),
        (
            vec![
                "import",
                "bag",
                s(&t.join("nope.bag")),
                "--out",
                s(&t.join("x")),
            ],
            "nope.bag",
        ),
        (
            vec!["import", "folder", s(&no_depth), "--out", s(&t.join("x"))],
            "no intrinsics",
        ),
    ] {
        let out = watchlearn(&args);
        assert!(!out.status.success());
        assert!(stderr_line(&out).contains(expected), "{args:?}");
        assert!(!t.join("x").exists());
    }
}

fn lerobot_python() -> Option<PathBuf> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    // scripts/setup-lerobot writes the marker last, so a half-installed venv is never used.
    let python = root.join(".venv-lerobot/bin/python");
    (python.is_file() && root.join(".venv-lerobot/.watchlearn-ready").is_file()).then_some(python)
}

#[test]
fn simulated_episodes_round_trip_through_coco_and_lerobot() {
    let tmp = tempfile::tempdir().unwrap();
    let t = tmp.path();
    let demos = t.join("demos");
    record("place", &demos, "2");
    let pour = t.join("pour");
    record("pour", &pour, "1");
    let episodes = list_episodes(&demos).unwrap();

    let coco = t.join("labels.json");
    ok(&watchlearn(&[
        "-q",
        "export",
        "coco",
        s(&demos),
        "--out",
        s(&coco),
    ]));
    let doc = watchlearn_data::read_coco_keypoints(&coco).unwrap();
    let frames: usize = episodes
        .iter()
        .map(|e| Episode::open(e).unwrap().len())
        .sum();
    assert!(!doc.is_empty() && doc.len() <= frames * 2);
    // Every COCO image is an episode frame, and its keypoints are that frame's ground truth.
    for labelled in &doc {
        let rgb = std::fs::canonicalize(&labelled.rgb).unwrap();
        let frame_dir = rgb.parent().unwrap().parent().unwrap(); // EPISODE/<camera>/rgb/N.png
        let camera = frame_dir.file_name().unwrap().to_str().unwrap();
        let ep = Episode::open(frame_dir.parent().unwrap()).unwrap();
        let index: usize = rgb.file_stem().unwrap().to_str().unwrap().parse().unwrap();
        let truth = &ep.frames[index].keypoints_2d[camera];
        assert_eq!(labelled.keypoints.len(), truth.len());
        for (got, want) in labelled.keypoints.iter().zip(truth) {
            if want.visible {
                assert!(got.visible);
                assert!(
                    (got.uv[0] - want.uv[0]).abs() < 1e-6 && (got.uv[1] - want.uv[1]).abs() < 1e-6
                );
            }
        }
    }

    let dataset = t.join("lerobot");
    let out = ok(&watchlearn(&[
        "-q",
        "export",
        "lerobot",
        s(&demos),
        "--out",
        s(&dataset),
    ]));
    assert!(
        out.contains(&format!("2 episodes, {frames} frames")),
        "{out}"
    );
    let info: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dataset.join("meta/info.json")).unwrap())
            .unwrap();
    assert_eq!(info["codebase_version"], "v3.0");
    assert_eq!(info["total_frames"], frames);
    assert_eq!(
        info["features"]["observation.images.front"]["shape"],
        serde_json::json!([16, 16, 3])
    );
    assert!(dataset.join("data/chunk-000/file-000.parquet").is_file());
    let again = watchlearn(&["export", "lerobot", s(&demos), "--out", s(&dataset)]);
    assert!(stderr_line(&again).contains("already exists"));
    // data check reads the dataset back: sound as exported, refused once info.json lies.
    let checked = ok(&watchlearn(&["data", "check", s(&dataset)]));
    assert!(
        checked.contains(&format!("LeRobotDataset v3.0: 2 episodes, {frames} frames")),
        "{checked}"
    );
    let broken = t.join("lerobot-broken");
    common::copy_dir(&dataset, &broken);
    let info_path = broken.join("meta/info.json");
    let mut lied = info.clone();
    lied["total_frames"] = serde_json::json!(frames + 1);
    std::fs::write(&info_path, lied.to_string()).unwrap();
    let refused = watchlearn(&["data", "check", s(&broken)]);
    assert!(!refused.status.success());
    let line = stderr_line(&refused);
    assert!(
        line.contains("meta/info.json: total_frames")
            && line.contains(&format!("the data has {frames}")),
        "{line}"
    );
    // Pouring: 4-D actions (with the gripper rotation) and θ in the state.
    let pour_dataset = t.join("lerobot-pour");
    ok(&watchlearn(&[
        "-q",
        "export",
        "lerobot",
        s(&pour),
        "--out",
        s(&pour_dataset),
    ]));
    let info: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(pour_dataset.join("meta/info.json")).unwrap(),
    )
    .unwrap();
    assert_eq!(
        info["features"]["action"]["names"],
        serde_json::json!(["dx", "dy", "dz", "dtheta"])
    );
    assert_eq!(
        info["features"]["observation.state"]["shape"],
        serde_json::json!([4])
    );

    // The check never skips on its own: a missing venv fails unless the opt-out is explicit.
    if std::env::var("WATCHLEARN_SKIP_LEROBOT").as_deref() == Ok("1") {
        eprintln!("SKIPPED the LeRobot load check: WATCHLEARN_SKIP_LEROBOT=1");
        return;
    }
    let Some(python) = lerobot_python() else {
        panic!(
            "no ready .venv-lerobot for the LeRobot load check: run scripts/setup-lerobot, or \
             set WATCHLEARN_SKIP_LEROBOT=1 to skip this one check on purpose"
        );
    };
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../scripts/lerobot-check.py");
    for (dataset, episodes) in [
        (&dataset, episodes),
        (&pour_dataset, list_episodes(&pour).unwrap()),
    ] {
        let mut cmd = Command::new(&python);
        cmd.arg(&script).arg(dataset).args(&episodes);
        cmd.env("HF_HUB_OFFLINE", "1")
            .env("HF_DATASETS_CACHE", t.join("hf-cache"))
            .env("HF_HOME", t.join("hf-home"));
        let out = cmd.output().unwrap();
        let stdout = String::from_utf8_lossy(&out.stdout);
        eprintln!("{stdout}");
        assert!(
            out.status.success(),
            "LeRobot check failed:\n{stdout}\n{}",
            String::from_utf8_lossy(&out.stderr)
        );
        assert!(stdout.contains("OK: "), "{stdout}");
    }
}
