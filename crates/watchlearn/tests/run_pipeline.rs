//! `watchlearn run` end to end on a tiny profile (3 demonstrations, 32² images, a few steps per
//! stage): killed during CycleGAN training, re-run to completion from the last checkpoint, then
//! re-run once more with every stage cached. Checks that every artefact exists and parses.

mod common;

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use common::s;

const TINY_PROFILE: &str = "\
[run]
image_size = 32
place_demos = 3
demo_offset_cm = 5.0
camera_jitter = true
keypoint_images = 8
keypoint_episodes = 1
table1_demos = 1
translate_states = 24
translate_val_states = 4
sqil_steps = 450
sqil_images = \"translated+rgb\"
trials = 2
bc_seeds = [0, 1]
validation_trials = 2
gifs = 1
[keypoints.model]
backbone = \"small\"
[keypoints.train]
epochs = 3
batch_size = 8
# A model this small and short finds the keypoints with low confidence: keep every detection.
[keypoints.track]
min_confidence = 0.0
[translate]
epochs = 4
decay_epochs = 4
checkpoint_every = 1
[translate.network]
generator_filters = 4
discriminator_filters = 4
residual_blocks = 1
[bc]
epochs = 2
batch_size = 16
hidden = [16, 16]
[sac]
hidden = 16
batch_size = 8
[sac.encoder]
filters = 8
feature_dim = 8
[online]
random_steps = 20
updates_after = 20
frame_stack = 2
replay_capacity = 500
success_window = 2
";

fn command(profile: &Path, out: &Path) -> Command {
    command_with_threads(profile, out, "1")
}

fn command_with_threads(profile: &Path, out: &Path, threads: &str) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_watchlearn"));
    c.args([
        "-q",
        "--threads",
        threads,
        "run",
        "--task",
        "place",
        "--profile",
        s(profile),
        "--out",
        s(out),
    ])
    .env_remove("WATCHLEARN_CONFIG")
    .env("RUST_LOG", "watchlearn=info");
    c
}

fn json(path: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

fn outcomes(summary: &serde_json::Value) -> Vec<(String, String)> {
    summary["stages"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| {
            (
                s["stage"].as_str().unwrap().to_string(),
                s["outcome"].as_str().unwrap().to_string(),
            )
        })
        .collect()
}

#[test]
fn the_pipeline_survives_a_kill_during_cyclegan_and_caches_finished_stages() {
    let root = tempfile::tempdir().unwrap();
    let profile = root.path().join("tiny.toml");
    std::fs::write(&profile, TINY_PROFILE).unwrap();
    let out = root.path().join("run");

    // 1. Killed once CycleGAN has written its first checkpoint (of 8 epochs).
    let mut child = command(&profile, &out)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let first_checkpoint = out.join("place/translate/checkpoints/epoch_0001.safetensors");
    let started = Instant::now();
    while !first_checkpoint.exists() {
        if let Some(status) = child.try_wait().unwrap() {
            let rerun = command(&profile, &out).output().unwrap();
            panic!(
                "the run ended ({status}) before CycleGAN wrote a checkpoint; again:\n{}",
                String::from_utf8_lossy(&rerun.stderr)
            );
        }
        assert!(
            started.elapsed() < Duration::from_secs(150),
            "no checkpoint"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    child.kill().unwrap();
    child.wait().unwrap();
    assert!(!out.join("report.md").exists());
    let record = json(&out.join("stages/place-translate-train.json"));
    assert_eq!(record["complete"], false, "{record}");
    assert_eq!(json(&out.join("stages/place-demos.json"))["complete"], true);

    // 2. Re-run: finished stages cached, CycleGAN resumed from its checkpoint, report written.
    let second = command(&profile, &out).output().unwrap();
    let stderr = String::from_utf8_lossy(&second.stderr);
    assert!(second.status.success(), "{stderr}");
    assert!(
        stderr.contains("translate-train: resuming an interrupted attempt"),
        "{stderr}"
    );
    assert!(
        stderr.contains("resuming") && stderr.contains("after epoch"),
        "{stderr}"
    );
    let summary = json(&out.join("summary.json"));
    let stages = outcomes(&summary);
    for (stage, outcome) in &stages {
        let expected = match stage.as_str() {
            "demos" | "keypoint-data" | "table1-demos" | "keypoints-train" | "keypoints-eval"
            | "track" | "translate-data" => "cached",
            "translate-train" => "resumed",
            _ => "ran",
        };
        assert_eq!(outcome, expected, "stage {stage}: {stages:?}");
    }
    assert!(stages.iter().any(|(s, _)| s == "sqil-train"), "{stages:?}");
    // SQIL learnt from every demonstration in both appearances (`sqil_images`).
    assert!(
        stderr.contains("from 3 episodes × 2 image stream(s)"),
        "{stderr}"
    );

    // Every artefact exists and parses.
    let place = &summary["tasks"]["place"];
    let ensemble = "BC ensemble of 2 seeds (mean action)";
    for policy in [
        "blind replay of the mean demo (floor)",
        "BC seed 0",
        "BC seed 1",
        "BC, mean of 2 seeds (pooled trials)",
        ensemble,
        "SQIL",
    ] {
        let cells = place["evaluation"][policy].as_array().unwrap();
        assert_eq!(cells.len(), 3, "{policy}: {cells:?}");
        for c in cells {
            let pooled = policy.starts_with("BC, mean");
            assert_eq!(c["trials"], if pooled { 4 } else { 2 });
            let rate = c["success_rate"].as_f64().unwrap();
            assert!((0.0..=1.0).contains(&rate));
        }
    }
    // Two seeds and their ensemble were evaluated on validation trials, which chose the
    // policy handed on.
    assert!(stages.iter().any(|(s, _)| s == "bc-select"), "{stages:?}");
    let validation = json(&out.join("place/bc-select/validation.json"));
    assert_eq!(validation.as_array().unwrap().len(), 9, "{validation}");
    let handed_on = place["bc_handed_on"].as_str().unwrap();
    assert!(
        ["BC seed 0", "BC seed 1", ensemble].contains(&handed_on),
        "{handed_on}"
    );
    assert_eq!(place["keypoints"]["keypoints"].as_array().unwrap().len(), 3);
    assert!(
        place["table1"]["total_motion_cm"]["truth"][0]
            .as_f64()
            .unwrap()
            > 15.0
    );
    assert!(place["translation"]["selected_epoch"].as_u64().is_some());
    // The report names the seeds: test trials and data sets from the protocol's blocks.
    assert_eq!(place["seeds"]["test"], 10_000_000);
    assert_eq!(place["seeds"]["demos"], 30_000_000);
    // Tracked actions, not the recorded (true) ones, reach BC: its action normaliser is the
    // range of the tracked grasp actions of the demonstrations, which the truth's is not.
    let policy = json(&out.join("place/bc-seed0/policy.json"));
    assert_eq!(policy["actions"], "keypoints");
    let camera = policy["action_camera"].as_str().unwrap().to_string();
    assert_eq!(camera, "side");
    let (mut tracked, mut truth) = (Vec::new(), Vec::new());
    for entry in std::fs::read_dir(out.join("place/demos")).unwrap() {
        let episode = entry.unwrap().path();
        if !episode.join("meta.json").is_file() {
            continue;
        }
        let file = json(&episode.join(format!("actions_{camera}.json")));
        assert_eq!(file["method"], "grasp");
        tracked.extend(file["actions"].as_array().unwrap().clone());
        let frames = std::fs::read_to_string(episode.join("frames.jsonl")).unwrap();
        for line in frames.lines() {
            let frame: serde_json::Value = serde_json::from_str(line).unwrap();
            if frame["action"].is_array() {
                truth.push(frame["action"].clone());
            }
        }
    }
    let range = |actions: &[serde_json::Value], i: usize| {
        let v: Vec<f64> = actions.iter().map(|a| a[i].as_f64().unwrap()).collect();
        (
            v.iter().copied().fold(f64::INFINITY, f64::min),
            v.iter().copied().fold(f64::NEG_INFINITY, f64::max),
        )
    };
    let norm = &policy["normaliser"];
    for i in 0..3 {
        let (lo, hi) = range(&tracked, i);
        let (nlo, nhi) = (
            norm["min"][i].as_f64().unwrap(),
            norm["max"][i].as_f64().unwrap(),
        );
        assert!(
            (nlo - lo).abs() < 1e-9 && (nhi - hi).abs() < 1e-9,
            "axis {i}: BC's range [{nlo}, {nhi}], tracked [{lo}, {hi}]"
        );
    }
    assert_ne!(
        (0..3).map(|i| range(&truth, i)).collect::<Vec<_>>(),
        (0..3).map(|i| range(&tracked, i)).collect::<Vec<_>>(),
        "tracked and true actions coincide: the test cannot tell them apart"
    );
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    for heading in [
        "Table 1",
        "Table 3",
        "Keypoint tracking",
        "Image translation",
        "Stages",
    ] {
        assert!(md.contains(heading), "report.md lacks {heading}");
    }
    // Every figure the Markdown links exists and is a PNG or GIF.
    let mut figures = 0;
    for line in md.lines().filter(|l| l.starts_with("![")) {
        let path = &line[line.find("](").unwrap() + 2..line.len() - 1];
        let bytes = std::fs::read(out.join(path)).unwrap_or_else(|e| panic!("{path}: {e}"));
        assert!(
            bytes.starts_with(b"\x89PNG") || bytes.starts_with(b"GIF8"),
            "{path}"
        );
        figures += 1;
    }
    assert!(figures >= 4, "{figures} figures");
    let html = std::fs::read_to_string(out.join("report.html")).unwrap();
    assert!(html.starts_with("<!DOCTYPE html>") && html.trim_end().ends_with("</html>"));
    assert_eq!(html.matches("<img src=\"data:image/").count(), figures);
    assert!(!html.contains("src=\"place/"), "report.html links a file");

    // 3. Once more: nothing runs, the same numbers come out.
    let third = command(&profile, &out).output().unwrap();
    assert!(third.status.success());
    let again = json(&out.join("summary.json"));
    assert!(outcomes(&again).iter().all(|(_, o)| o == "cached"));
    assert_eq!(again["tasks"]["place"]["evaluation"], place["evaluation"]);

    // 4. BC's seeds again, now with 2 threads: they train side by side in child processes of
    // one thread each, and each trains exactly as it did alone in this process with one
    // thread (same losses, same Adam moments to the byte); every other stage stays cached.
    let copy = root.path().join("run-side-by-side");
    copy_dir(&out, &copy);
    for seed in [0, 1] {
        std::fs::remove_file(copy.join(format!("stages/place-bc-train-seed{seed}.json"))).unwrap();
        std::fs::remove_dir_all(copy.join(format!("place/bc-seed{seed}"))).unwrap();
    }
    let fourth = command_with_threads(&profile, &copy, "2").output().unwrap();
    let stderr = String::from_utf8_lossy(&fourth.stderr);
    assert!(fourth.status.success(), "{stderr}");
    assert!(
        stderr.contains("side by side, 1 thread(s) each"),
        "{stderr}"
    );
    let summary = json(&copy.join("summary.json"));
    for (stage, outcome) in outcomes(&summary) {
        let expected = if stage.starts_with("bc-train-seed") {
            "ran"
        } else {
            "cached"
        };
        assert_eq!(outcome, expected, "stage {stage}");
    }
    for seed in [0, 1] {
        for file in ["losses.csv", "optimizer.safetensors"] {
            let (alone, beside) = (
                out.join(format!("place/bc-seed{seed}/{file}")),
                copy.join(format!("place/bc-seed{seed}/{file}")),
            );
            assert!(
                std::fs::read(&alone).unwrap() == std::fs::read(&beside).unwrap(),
                "seed {seed}: {file} differs when trained side by side"
            );
        }
    }
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for entry in std::fs::read_dir(from).unwrap() {
        let entry = entry.unwrap();
        let target = to.join(entry.file_name());
        if entry.file_type().unwrap().is_dir() {
            copy_dir(&entry.path(), &target);
        } else {
            std::fs::copy(entry.path(), &target).unwrap();
        }
    }
}

#[test]
fn bad_profiles_are_refused_on_one_line() {
    let root = tempfile::tempdir().unwrap();
    let bad = root.path().join("bad.toml");
    std::fs::write(&bad, "[run]\nimage_sise = 32\n").unwrap();
    for (profile, expected) in [
        ("nonesuch", "neither a shipped profile"),
        (s(&bad), "unknown field `image_sise`"),
    ] {
        let out = common::watchlearn(&["run", "--profile", profile, "--out", s(root.path())]);
        assert!(!out.status.success());
        let line = common::stderr_line(&out);
        assert!(line.contains(expected), "{line}");
    }
}
