//! Translation commands end to end on tiny images: paired renders, CycleGAN training with
//! checkpoints and resume, selection, applying to an episode, the grid; bad input fails with
//! one line.

mod common;

use common::{copy_dir, ok, record_demos, s, stderr_line, watchlearn};
use watchlearn_data::Episode;

const TINY: &str = "[translate]\nepochs = 2\ndecay_epochs = 1\ncheckpoint_every = 1\n\
    [translate.network]\ngenerator_filters = 8\nresidual_blocks = 1\ndiscriminator_filters = 8\n";

#[test]
fn cyclegan_trains_resumes_selects_and_translates_an_episode() {
    let root = tempfile::tempdir().unwrap();
    let r = root.path();
    for (seed, name) in [("1", "a"), ("2", "b"), ("3", "val")] {
        let stdout = ok(&watchlearn(&[
            "-q",
            "--seed",
            seed,
            "sim",
            "pairs",
            "--task",
            "place",
            "--count",
            "3",
            "--size",
            "32",
            "--out",
            s(&r.join(name)),
        ]));
        assert!(stdout.contains("3 states × 2 cameras"), "{stdout}");
    }
    // Same state, two embodiments: most pixels (the scene) agree.
    let hand = image::open(r.join("val/hand/000000_side.png"))
        .unwrap()
        .to_rgb8();
    let robot = image::open(r.join("val/robot/000000_side.png"))
        .unwrap()
        .to_rgb8();
    let same = hand
        .pixels()
        .zip(robot.pixels())
        .filter(|(p, q)| p.0.iter().zip(q.0).all(|(a, b)| a.abs_diff(b) < 3))
        .count();
    assert!(same * 10 > hand.len() / 3 * 6, "only {same} pixels agree");
    let cfg = r.join("tiny.toml");
    std::fs::write(&cfg, TINY).unwrap();
    let run = r.join("run");
    let (hand_dir, robot_dir) = (r.join("a/hand"), r.join("b/robot"));
    // `translate train` on the tiny sets into `out`; quiet, or with its log on stderr.
    let train_to = |out: &std::path::Path, quiet: bool, extra: &[&str]| {
        let mut args = if quiet { vec!["-q"] } else { Vec::new() };
        args.extend([
            "--config",
            s(&cfg),
            "translate",
            "train",
            "--hand",
            s(&hand_dir),
            "--robot",
            s(&robot_dir),
            "--out",
            s(out),
        ]);
        args.extend_from_slice(extra);
        watchlearn(&args)
    };
    let train = |extra: &[&str]| train_to(&run, true, extra);
    let stdout = ok(&train(&["--epochs", "1"]));
    assert!(stdout.contains("trained epochs 1..2"), "{stdout}");
    let err = stderr_line(&train(&[]));
    assert!(
        err.contains("already holds a translation run; use --resume"),
        "{err}"
    );
    let stdout = ok(&train(&["--resume"]));
    assert!(stdout.contains("trained epochs 3..3"), "{stdout}");
    for f in [
        "run.json",
        "losses.csv",
        "losses.png",
        "grid.png",
        "state/progress.json",
        "state/adam_g.safetensors",
        "state/pools.safetensors",
    ] {
        assert!(run.join(f).is_file(), "{f} missing");
    }
    let csv = std::fs::read_to_string(run.join("losses.csv")).unwrap();
    let epochs: Vec<&str> = csv
        .lines()
        .skip(1)
        .map(|l| l.split(',').next().unwrap())
        .collect();
    assert_eq!(epochs, ["1", "2", "3"]);
    for e in 0..=3 {
        assert!(
            run.join(format!("checkpoints/epoch_{e:04}.safetensors"))
                .is_file()
        );
    }
    // A (barely trained) keypoint model of the robot's gripper, for the wrist error.
    let kp_images = r.join("kp_images");
    let kp = r.join("kp");
    ok(&watchlearn(&[
        "-q",
        "sim",
        "images",
        "--task",
        "place",
        "--embodiment",
        "robot",
        "--count",
        "4",
        "--size",
        "32",
        "--out",
        s(&kp_images),
    ]));
    ok(&watchlearn(&[
        "-q",
        "keypoints",
        "train",
        "--data",
        s(&kp_images),
        "--out",
        s(&kp),
        "--backbone",
        "small",
        "--epochs",
        "1",
    ]));
    let stdout = ok(&watchlearn(&[
        "translate",
        "select",
        "--keypoints",
        s(&kp),
        "--model",
        s(&run),
        "--hand",
        s(&r.join("val/hand")),
        "--robot",
        s(&r.join("val/robot")),
        "--json",
    ]));
    let selection: serde_json::Value = serde_json::from_str(&stdout).unwrap();
    assert_eq!(selection["scores"].as_array().unwrap().len(), 4);
    assert!(selection["selected_epoch"].as_u64().unwrap() >= 1);
    assert!(selection["scores"][0]["ssim"].as_f64().is_some());
    assert!(selection["scores"][3]["wrist_error_px"].as_f64().unwrap() >= 0.0);
    assert!(run.join("selection.json").is_file());
    // Apply to a recorded episode: one translated frame per frame and camera.
    let demos = r.join("demos");
    record_demos(&demos, "place", "human", 1, 32, &[]);
    let stdout = ok(&watchlearn(&[
        "-q",
        "translate",
        "apply",
        s(&demos),
        "--model",
        s(&run),
    ]));
    assert!(stdout.contains("translated"), "{stdout}");
    let episode = demos.join("episode_0000");
    let frames = Episode::open(&episode).unwrap().len();
    for camera in ["side", "front"] {
        let dir = episode.join(camera).join("translated");
        let pngs = std::fs::read_dir(&dir)
            .unwrap()
            .filter(|e| e.as_ref().unwrap().path().extension().unwrap() == "png")
            .count();
        assert_eq!(pngs, frames, "{camera}");
        assert!(dir.join("translated.json").is_file());
    }
    let grid = r.join("grid.png");
    ok(&watchlearn(&[
        "translate",
        "grid",
        "--model",
        s(&run),
        "--hand",
        s(&r.join("val/hand")),
        "--count",
        "3",
        "--out",
        s(&grid),
    ]));
    let (w, h) = image::image_dimensions(&grid).unwrap();
    assert_eq!((w, h), (3 * 32 + 4, 3 * 32 + 4));

    // Fine-tuning a pre-trained module: from its selected generators, and from its
    // discriminators only when its training state is from that epoch (here 3, the last).
    let module = r.join("module");
    copy_dir(&run, &module);
    let mut chosen: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(module.join("selection.json")).unwrap())
            .unwrap();
    chosen["selected_epoch"] = 3.into();
    std::fs::write(module.join("selection.json"), chosen.to_string()).unwrap();
    let fine_tune = |out: &str| {
        let out = r.join(out);
        let o = train_to(
            &out,
            false,
            &[
                "--epochs",
                "1",
                "--decay-epochs",
                "0",
                "--init-model",
                s(&module),
            ],
        );
        let log = String::from_utf8_lossy(&o.stderr).to_string();
        assert!(o.status.success(), "{log}");
        (log, out)
    };
    let (log, tuned) = fine_tune("tuned");
    assert!(log.contains("(epoch 3) and its discriminators"), "{log}");
    let tensors = |path: std::path::PathBuf| {
        let mut named = tch::Tensor::read_safetensors(path).unwrap();
        named.sort_by(|a, b| a.0.cmp(&b.0));
        named
    };
    let start = tensors(tuned.join("checkpoints/epoch_0000.safetensors"));
    let from = tensors(module.join("checkpoints/epoch_0003.safetensors"));
    assert_eq!(start.len(), from.len());
    for ((name, x), (other, y)) in start.iter().zip(&from) {
        assert!(
            name == other && x.equal(y),
            "{name} differs from the module's"
        );
    }
    // A selection other than the state's epoch: the discriminators start fresh.
    chosen["selected_epoch"] = 2.into();
    std::fs::write(module.join("selection.json"), chosen.to_string()).unwrap();
    let (log, _) = fine_tune("tuned2");
    assert!(log.contains("(epoch 2); discriminators fresh"), "{log}");
}

#[test]
fn bad_translation_input_is_a_one_line_error() {
    let root = tempfile::tempdir().unwrap();
    let r = root.path();
    let err = stderr_line(&watchlearn(&[
        "translate",
        "train",
        "--hand",
        s(&r.join("none")),
        "--robot",
        s(r),
        "--out",
        s(&r.join("run")),
    ]));
    assert!(err.ends_with("none: no such directory"), "{err}");
    std::fs::create_dir_all(r.join("empty")).unwrap();
    let err = stderr_line(&watchlearn(&[
        "translate",
        "train",
        "--hand",
        s(&r.join("empty")),
        "--robot",
        s(r),
        "--out",
        s(&r.join("run")),
    ]));
    assert!(err.contains("no PNG or JPEG images"), "{err}");
    let err = stderr_line(&watchlearn(&[
        "translate",
        "train",
        "--hand",
        s(r),
        "--robot",
        s(r),
        "--out",
        s(&r.join("run")),
        "--resume",
    ]));
    assert!(err.contains("holds no translation run"), "{err}");
    let err = stderr_line(&watchlearn(&[
        "translate",
        "select",
        "--model",
        s(r),
        "--hand",
        s(r),
    ]));
    assert!(err.contains("run.json"), "{err}");
}
