//! Simulator commands end to end: record episodes, read them back, make a GIF and renders;
//! bad input fails with one line naming the problem.

mod common;

use std::path::Path;
use std::process::Output;

use common::{ok, s, stderr_line, watchlearn};
use watchlearn_data::{Episode, list_episodes};

fn one_line_error(out: &Output) -> String {
    assert!(!out.status.success());
    stderr_line(out)
}

#[test]
fn recorded_human_demos_open_as_episodes_and_become_a_gif() {
    let root = tempfile::tempdir().unwrap();
    let out = root.path().join("demos");
    let args = [
        "--seed",
        "5",
        "-q",
        "demos",
        "record",
        "--task",
        "place",
        "--embodiment",
        "human",
        "--episodes",
        "2",
        "--size",
        "32",
        "--camera-jitter",
        "--out",
        s(&out),
    ];
    let stdout = ok(&watchlearn(&args));
    assert!(
        stdout.contains("recorded 2 place human episode(s)"),
        "{stdout}"
    );
    let episodes = list_episodes(&out).unwrap();
    assert_eq!(episodes.len(), 2);
    let ep = Episode::open(&episodes[1]).unwrap();
    assert_eq!(ep.meta.seed, Some(6));
    assert_eq!(ep.meta.embodiment, "human");
    assert_eq!(ep.meta.success, Some(true));
    assert_eq!(ep.meta.cameras.len(), 2);
    assert!(ep.meta.cameras[0].jitter.is_some());
    // The cameras located themselves from the board, as a real recording's would: the pose
    // the pipeline runs on is the estimate, the truth is kept beside it.
    assert!(
        stdout.contains("cameras located from the calibration board"),
        "{stdout}"
    );
    for camera in &ep.meta.cameras {
        let record = camera.calibration.as_ref().expect("located from the board");
        assert!(record.tags.len() >= 8 && record.rms_px < 1.0, "{record:?}");
        let truth = camera.true_camera_to_world.as_ref().unwrap().to_isometry();
        let estimate = camera.camera_to_world.to_isometry();
        assert_ne!(estimate, truth);
        let (moved, turned) = watchlearn_calibrate::pose_error(&estimate, &truth);
        assert!(
            moved < 0.01 && turned < 1.0,
            "{}: {moved} m, {turned}°",
            camera.name
        );
    }
    assert!(ep.len() > 20, "{} frames", ep.len());
    // Every frame but the last carries the executed action; the keypoints are in both views.
    assert!(
        ep.frames[..ep.len() - 1]
            .iter()
            .all(|f| f.action.as_ref().is_some_and(|a| a.len() == 3))
    );
    assert!(ep.frames.last().unwrap().action.is_none());
    assert_eq!(ep.frames[0].keypoints_2d["front"].len(), 3);
    let depth = ep.depth_mm("side", 3).unwrap();
    assert!(depth.pixels().filter(|p| p.0[0] > 0).count() > 32 * 32 / 3);
    // Recording into a directory that already holds episodes is refused.
    let err = one_line_error(&watchlearn(&args));
    assert!(err.contains("already holds 2 episode(s)"), "{err}");

    let gif = root.path().join("ep.gif");
    let stdout = ok(&watchlearn(&[
        "sim",
        "gif",
        s(&episodes[0]),
        "--camera",
        "front",
        "--out",
        s(&gif),
    ]));
    assert!(stdout.contains("frames of camera front"), "{stdout}");
    assert_eq!(&std::fs::read(&gif).unwrap()[..6], b"GIF89a");
    let err = one_line_error(&watchlearn(&[
        "sim",
        "gif",
        s(&episodes[0]),
        "--camera",
        "top",
    ]));
    assert!(err.ends_with("no camera 'top' (has: side, front)"), "{err}");
}

#[test]
fn renders_and_labelled_images_are_written() {
    let root = tempfile::tempdir().unwrap();
    let out = root.path().join("render");
    ok(&watchlearn(&[
        "sim",
        "render",
        "--task",
        "pour",
        "--size",
        "32",
        "--out",
        s(&out),
    ]));
    for name in [
        "pour-human-front.png",
        "pour-robot-side.png",
        "pour-robot-side-depth.png",
    ] {
        assert!(out.join(name).is_file(), "{name}");
    }
    let images = root.path().join("images");
    ok(&watchlearn(&[
        "-q",
        "sim",
        "images",
        "--task",
        "place",
        "--count",
        "3",
        "--size",
        "32",
        "--out",
        s(&images),
    ]));
    let labels = std::fs::read_to_string(images.join("labels.jsonl")).unwrap();
    assert_eq!(labels.lines().count(), 6);
    let first: serde_json::Value = serde_json::from_str(labels.lines().next().unwrap()).unwrap();
    assert_eq!(first["keypoints"].as_array().unwrap().len(), 3);
    assert!(images.join(first["rgb"].as_str().unwrap()).is_file());
}

#[test]
fn bad_simulator_input_is_a_one_line_error() {
    let root = tempfile::tempdir().unwrap();
    let cfg = root.path().join("bad.toml");
    std::fs::write(&cfg, "[place]\nplatform_height_m = 0.5\n").unwrap();
    let out = root.path().join("x");
    let err = one_line_error(&watchlearn(&[
        "--config",
        s(&cfg),
        "demos",
        "record",
        "--task",
        "place",
        "--episodes",
        "1",
        "--out",
        s(&out),
    ]));
    assert!(
        err.starts_with("error: place.platform_height_m = 0.5:"),
        "{err}"
    );
    assert!(!out.join("episode_0000").exists());
    let err = one_line_error(&watchlearn(&[
        "sim",
        "render",
        "--task",
        "stack",
        "--out",
        s(&out),
    ]));
    assert!(err.contains("unknown task 'stack'"), "{err}");
    let err = one_line_error(&watchlearn(&["sim", "gif", s(&root.path().join("nope"))]));
    assert!(err.contains("nope/meta.json: "), "{err}");
    let err = one_line_error(&watchlearn(&[
        "demos",
        "record",
        "--task",
        "place",
        "--size",
        "4",
        "--out",
        s(&out),
    ]));
    assert!(err.contains("cameras.size = 4"), "{err}");
    let err = one_line_error(&watchlearn(&[
        "demos",
        "record",
        "--task",
        "place",
        "--embodiment",
        "human",
        "--translate-cm",
        "20,20",
        "--out",
        s(&out),
    ]));
    assert!(err.contains("--translate-cm takes three numbers"), "{err}");
}

#[test]
fn keypoint_training_checkpoints_every_epoch_and_resumes() {
    let root = tempfile::tempdir().unwrap();
    let images = root.path().join("images");
    ok(&watchlearn(&[
        "-q",
        "sim",
        "images",
        "--task",
        "place",
        "--count",
        "8",
        "--size",
        "32",
        "--out",
        s(&images),
    ]));
    let run = root.path().join("run");
    let train = |extra: &[&str]| {
        let mut args = vec![
            "-q",
            "--threads",
            "2",
            "keypoints",
            "train",
            "--data",
            s(&images),
            "--out",
            s(&run),
            "--backbone",
            "small",
        ];
        args.extend_from_slice(extra);
        watchlearn(&args)
    };
    let stdout = ok(&train(&["--epochs", "2"]));
    assert!(stdout.contains("trained 2 epochs (1 to 2)"), "{stdout}");
    assert!(run.join("checkpoint.safetensors").is_file());
    assert!(run.join("optimizer.safetensors").is_file());
    let err = one_line_error(&train(&["--epochs", "3"]));
    assert!(
        err.contains("already holds a trained model; use --resume"),
        "{err}"
    );
    let stdout = ok(&train(&["--epochs", "3", "--resume"]));
    assert!(stdout.contains("trained 1 epochs (3 to 3)"), "{stdout}");
    let csv = std::fs::read_to_string(run.join("metrics.csv")).unwrap();
    let epochs: Vec<&str> = csv
        .lines()
        .skip(1)
        .map(|l| l.split(',').next().unwrap())
        .collect();
    assert_eq!(epochs, ["1", "2", "3"]);
    // Track a recorded episode with it: per-frame keypoints and one action per step.
    let demos = root.path().join("demos");
    ok(&watchlearn(&[
        "-q",
        "demos",
        "record",
        "--task",
        "place",
        "--episodes",
        "1",
        "--size",
        "32",
        "--out",
        s(&demos),
    ]));
    let episode = demos.join("episode_0000");
    // An untrained model is weak and jumpy: accept every detection so the track is complete.
    let cfg = root.path().join("track.toml");
    std::fs::write(
        &cfg,
        "[keypoints.track]\nmin_confidence = 0.0\nhand_confidence = 0.0\nmax_deviation_m = 10.0\n",
    )
    .unwrap();
    let stdout = ok(&watchlearn(&[
        "--config",
        s(&cfg),
        "keypoints",
        "track",
        s(&episode),
        "--model",
        s(&run),
        "--camera",
        "front",
    ]));
    assert!(stdout.contains("tracked"), "{stdout}");
    let frames = Episode::open(&episode).unwrap().len();
    let tracked = std::fs::read_to_string(episode.join("keypoints_front.jsonl")).unwrap();
    assert_eq!(tracked.lines().count(), frames);
    let actions: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(episode.join("actions_front.json")).unwrap())
            .unwrap();
    assert_eq!(actions["actions"].as_array().unwrap().len(), frames - 1);
    // Smoothed before differencing by default, and the file says with what.
    assert_eq!(actions["smoother"]["method"], "rts", "{actions}");
    // The same labels as COCO keypoint JSON train a model too.
    let coco = root.path().join("labels.coco.json");
    let stdout = ok(&watchlearn(&[
        "export",
        "coco",
        s(&images),
        "--out",
        s(&coco),
    ]));
    assert!(stdout.contains("16 images"), "{stdout}");
    let doc: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&coco).unwrap()).unwrap();
    assert_eq!(
        doc["categories"][0]["keypoints"],
        serde_json::json!(["wrist", "thumb_tip", "index_tip"])
    );
    assert!(
        doc["images"][0]["file_name"]
            .as_str()
            .unwrap()
            .starts_with("images/rgb/")
    );
    let stdout = ok(&watchlearn(&[
        "-q",
        "keypoints",
        "train",
        "--data",
        s(&coco),
        "--out",
        s(&root.path().join("run_coco")),
        "--backbone",
        "small",
        "--epochs",
        "1",
    ]));
    assert!(stdout.contains("trained 1 epochs"), "{stdout}");
    let err = one_line_error(&watchlearn(&[
        "keypoints",
        "train",
        "--data",
        s(&root.path().join("none")),
        "--out",
        s(&root.path().join("run2")),
    ]));
    assert!(err.ends_with("none: no such directory"), "{err}");
    // Fine-tuning keeps the initial model's architecture, whatever backbone is configured (the
    // default is B2; this one is small).
    let tuned = root.path().join("tuned");
    let stdout = ok(&watchlearn(&[
        "-q",
        "keypoints",
        "train",
        "--data",
        s(&coco),
        "--init-model",
        s(&run),
        "--out",
        s(&tuned),
        "--epochs",
        "1",
    ]));
    assert!(stdout.contains("trained 1 epochs"), "{stdout}");
    let state: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(tuned.join("state.json")).unwrap()).unwrap();
    assert_eq!(state["model"]["backbone"], "small", "{state}");
    // Scores on labelled images: the same labels as a folder and as COCO score the same.
    let score = |data: &Path| -> serde_json::Value {
        serde_json::from_str(&ok(&watchlearn(&[
            "-q",
            "keypoints",
            "score",
            "--model",
            s(&run),
            "--data",
            s(data),
            "--json",
        ])))
        .unwrap()
    };
    let (folder, from_coco) = (score(&images), score(&coco));
    assert_eq!(folder["images"], 16, "{folder}");
    assert_eq!(folder["keypoints"][0][0], "wrist", "{folder}");
    let wrist = &folder["keypoints"][0][1];
    assert!(wrist["count"].as_u64().unwrap() > 0, "{folder}");
    assert!(wrist["mean_px"].as_f64().unwrap() > 0.0, "{folder}");
    assert!(wrist["p95_px"].as_f64().unwrap() >= wrist["median_px"].as_f64().unwrap());
    for k in 0..3 {
        let (a, b) = (&folder["keypoints"][k][1], &from_coco["keypoints"][k][1]);
        assert_eq!(a["count"], b["count"]);
        let (a, b) = (
            a["mean_px"].as_f64().unwrap(),
            b["mean_px"].as_f64().unwrap(),
        );
        assert!((a - b).abs() < 1e-3, "folder {a} px, COCO {b} px");
    }
}

#[test]
fn crop_and_refine_tracks_in_the_full_resolution_twin() {
    let root = tempfile::tempdir().unwrap();
    let cfg = root.path().join("refine.toml");
    // 32² cameras with 64² twins; an untrained model is weak, so accept every detection.
    std::fs::write(
        &cfg,
        "[cameras]\nfull_size = 64\n\n[keypoints.refine]\nfull_size = 64\ncrop_px = 32\n\
         crops_per_image = 2\n\n[keypoints.track]\nmin_confidence = 0.0\nhand_confidence = 0.0\nmax_deviation_m = 10.0\n",
    )
    .unwrap();
    let run = |args: &[&str]| {
        let mut all = vec!["-q", "--threads", "2", "--config", s(&cfg)];
        all.extend_from_slice(args);
        watchlearn(&all)
    };
    let (coarse_images, full_images) = (root.path().join("i32"), root.path().join("i64"));
    for (dir, size) in [(&coarse_images, "32"), (&full_images, "64")] {
        // Without the config: its 64² twins are no larger than 64² images.
        ok(&watchlearn(&[
            "-q",
            "sim",
            "images",
            "--task",
            "place",
            "--count",
            "4",
            "--size",
            size,
            "--out",
            s(dir),
        ]));
    }
    let (coarse, refine) = (root.path().join("coarse"), root.path().join("refine"));
    let train = |data: &Path, out: &Path, extra: &[&str]| {
        let mut args = vec![
            "keypoints",
            "train",
            "--data",
            s(data),
            "--out",
            s(out),
            "--backbone",
            "small",
            "--epochs",
            "1",
        ];
        args.extend_from_slice(extra);
        run(&args)
    };
    ok(&train(&coarse_images, &coarse, &[]));
    ok(&train(
        &full_images,
        &refine,
        &["--refine", "--init-model", s(&coarse)],
    ));
    let state: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(refine.join("state.json")).unwrap()).unwrap();
    assert_eq!(
        state["refine"],
        serde_json::json!({"crop_px": 32, "frame_size": [64, 64]}),
        "{state}"
    );
    assert_eq!(state["image_size"], serde_json::json!([32, 32]));
    // Demonstrations with full-resolution twins of both cameras.
    let demos = root.path().join("demos");
    ok(&run(&[
        "demos",
        "record",
        "--task",
        "place",
        "--episodes",
        "1",
        "--size",
        "32",
        "--out",
        s(&demos),
    ]));
    let episode = demos.join("episode_0000");
    let meta = Episode::open(&episode).unwrap().meta;
    let twin = meta
        .camera("front_full")
        .expect("a twin of the front camera");
    assert_eq!(
        (twin.intrinsics.width, twin.intrinsics.fx),
        (64, 2.0 * meta.camera("front").unwrap().intrinsics.fx)
    );
    // The twins are not more labelled images of the camera's scale: training on the episode
    // sees only its 32² frames.
    ok(&train(&demos, &root.path().join("coarse-demos"), &[]));
    let stdout = ok(&run(&[
        "keypoints",
        "track",
        s(&episode),
        "--model",
        s(&coarse),
        "--refine",
        s(&refine),
        "--camera",
        "front",
    ]));
    assert!(stdout.contains("tracked"), "{stdout}");
    let frames = Episode::open(&episode).unwrap().len();
    let tracked = std::fs::read_to_string(episode.join("keypoints_front.jsonl")).unwrap();
    assert_eq!(tracked.lines().count(), frames);
    // Coordinates come back in the camera's own pixels.
    for line in tracked.lines() {
        let frame: serde_json::Value = serde_json::from_str(line).unwrap();
        for kp in frame["keypoints"].as_array().unwrap() {
            for v in kp["uv"].as_array().unwrap() {
                let v = v.as_f64().unwrap();
                assert!((0.0..=32.0).contains(&v), "{kp}");
            }
        }
    }
    // A coarse run is no refine model, and an episode without twins cannot be refined.
    let err = one_line_error(&run(&[
        "keypoints",
        "track",
        s(&episode),
        "--model",
        s(&coarse),
        "--refine",
        s(&coarse),
    ]));
    assert!(
        err.contains("a coarse keypoint model, not a refine model"),
        "{err}"
    );
    let plain = root.path().join("plain");
    ok(&watchlearn(&[
        "-q",
        "demos",
        "record",
        "--task",
        "place",
        "--episodes",
        "1",
        "--size",
        "32",
        "--out",
        s(&plain),
    ]));
    let err = one_line_error(&run(&[
        "keypoints",
        "track",
        s(&plain.join("episode_0000")),
        "--model",
        s(&coarse),
        "--refine",
        s(&refine),
        "--camera",
        "front",
    ]));
    assert!(err.contains("meta.json: no camera 'front_full'"), "{err}");
}

#[test]
fn keypoints_eval_leaves_out_the_motion_of_an_episode_whose_hand_was_never_found() {
    let root = tempfile::tempdir().unwrap();
    let demos = root.path().join("demos");
    ok(&watchlearn(&[
        "-q",
        "--seed",
        "7100",
        "demos",
        "record",
        "--task",
        "place",
        "--embodiment",
        "human",
        "--episodes",
        "2",
        "--size",
        "64",
        "--out",
        s(&demos),
    ]));
    // The person stepped out of the second recording's view: its frames are the empty scene.
    let front = demos.join("episode_0001/front");
    for frame in std::fs::read_dir(front.join("rgb")).unwrap() {
        std::fs::copy(front.join("clean_plate/rgb.png"), frame.unwrap().path()).unwrap();
    }
    let model = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models/keypoints-small-64");
    let text = ok(&watchlearn(&[
        "-q",
        "keypoints",
        "eval",
        "--episodes",
        s(&demos),
        "--model",
        s(&model),
        "--camera",
        "front",
    ]));
    assert!(text.starts_with("2 episodes, camera front"), "{text}");
    assert!(
        text.contains(
            "the motion figures below leave out 1 of the 2 episodes: episode_0001: the wrist was \
             never found"
        ),
        "{text}"
    );
    // The first episode's motion is still measured.
    let truth = text
        .lines()
        .find(|l| l.starts_with("| truth |"))
        .expect("a truth row");
    assert!(!truth.contains("NaN"), "{truth}");
}
