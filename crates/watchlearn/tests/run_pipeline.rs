//! `watchlearn run` end to end on a tiny profile (3 demonstrations, 32² images, a few steps per
//! stage): run, then re-run with every stage cached, then BC's seeds again side by side in
//! child processes. Checks that every artefact exists and parses. (Stopping mid-stage and
//! resuming is tested through the library: watchlearn-pipeline/tests/run_resume.rs.)

mod common;

use std::path::Path;
use std::process::Command;

use common::{copy_dir, s};

const TINY_PROFILE: &str = include_str!("../../watchlearn-pipeline/tests/tiny-profile.toml");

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
fn the_pipeline_runs_caches_finished_stages_and_trains_bc_seeds_side_by_side() {
    let root = tempfile::tempdir().unwrap();
    let profile = root.path().join("tiny.toml");
    std::fs::write(&profile, TINY_PROFILE).unwrap();
    let out = root.path().join("run");

    // 1. A fresh run: every stage runs, the report is written.
    let first = command(&profile, &out).output().unwrap();
    let stderr = String::from_utf8_lossy(&first.stderr);
    assert!(first.status.success(), "{stderr}");
    let summary = json(&out.join("summary.json"));
    let stages = outcomes(&summary);
    for (stage, outcome) in &stages {
        assert_eq!(outcome, "ran", "stage {stage}: {stages:?}");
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

    // 2. Once more: nothing runs, the same numbers come out.
    let third = command(&profile, &out).output().unwrap();
    assert!(third.status.success());
    let again = json(&out.join("summary.json"));
    assert!(outcomes(&again).iter().all(|(_, o)| o == "cached"));
    assert_eq!(again["tasks"]["place"]["evaluation"], place["evaluation"]);

    // 3. BC's seeds again, now with 2 threads: they train side by side in child processes of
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

#[test]
fn bad_profiles_are_refused_on_one_line() {
    let root = tempfile::tempdir().unwrap();
    let bad = root.path().join("bad.toml");
    std::fs::write(&bad, "[run]\nimage_sise = 32\n").unwrap();
    // A camera's own frame shape is for recording, not for the method's square frames.
    let wide = root.path().join("wide.toml");
    std::fs::write(&wide, format!("{TINY_PROFILE}\n[cameras]\nwidth = 640\n")).unwrap();
    for (profile, expected) in [
        ("nonesuch", "neither a shipped profile"),
        (s(&bad), "unknown field `image_sise`"),
        (
            s(&wide),
            "[cameras] width = 640: `watchlearn run` renders square frames",
        ),
    ] {
        let out = common::watchlearn(&["run", "--profile", profile, "--out", s(root.path())]);
        assert!(!out.status.success());
        let line = common::stderr_line(&out);
        assert!(line.contains(expected), "{line}");
    }
}

#[test]
fn the_pipeline_with_the_robot_overlay_trains_a_segmenter_scores_the_frames_and_reports_them() {
    let root = tempfile::tempdir().unwrap();
    let profile = root.path().join("tiny-overlay.toml");
    // The tiny profile with paired robot frames, one BC seed and no SQIL; with the overlay and
    // BC told where the grasp is (`[bc] position`), and the same with CycleGAN.
    let base = TINY_PROFILE
        .replace("sqil_steps = 450", "sqil_steps = 0")
        .replace("bc_seeds = [0, 1]", "bc_seeds = [0]")
        .replace("[run]\n", "[run]\nrobot_truth = true\n");
    let text = base
        .replace("[run]\n", "[run]\ntranslator = \"overlay\"\n")
        .replace("[bc]\n", "[bc]\nposition = true\n")
        + "[segment.model]\nbackbone = \"small\"\n[segment.train]\nepochs = 1\nbatch_size = 8\n";
    std::fs::write(&profile, text).unwrap();
    let out = root.path().join("run");
    let status = command(&profile, &out).output().unwrap();
    assert!(
        status.status.success(),
        "{}",
        String::from_utf8_lossy(&status.stderr)
    );
    let summary = json(&out.join("summary.json"));
    let stages: Vec<String> = outcomes(&summary).into_iter().map(|(s, _)| s).collect();
    for stage in ["segment-train", "overlay-apply", "bc-train-seed0", "eval"] {
        assert!(
            stages.iter().any(|s| s == stage),
            "no {stage} in {stages:?}"
        );
    }
    assert!(!stages.iter().any(|s| s == "translate-train"), "{stages:?}");
    let place = &summary["tasks"]["place"];
    assert_eq!(place["translator"], "overlay");
    let scores = place["paired_scores"].as_array().unwrap();
    assert_eq!(scores.len(), 2, "{scores:?}");
    for score in scores {
        let ssim = score["ssim"].as_f64().unwrap();
        assert!(ssim > 0.0 && ssim <= 1.0, "{score}");
    }
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(md.contains("Image translation (robot overlay)"), "{md}");
    assert!(md.contains("robot-overlay images"), "{md}");
    assert!(out.join("place/translated-samples.png").is_file());
    assert!(out.join("place/segment/segmenter.json").is_file());
    // BC's position input: from each demonstration's tracked start moved by the overlay's hand
    // correction, so its scaling spans where the person's grasp went (x ≈ 0.40 → 0.60 m).
    let policy = json(&out.join("place/bc-seed0/policy.json"));
    assert_eq!(policy["config"]["position"], true);
    let (lo, hi) = (
        policy["position"]["min"][0].as_f64().unwrap(),
        policy["position"]["max"][0].as_f64().unwrap(),
    );
    assert!(
        lo < 0.47 && hi > 0.53 && lo > 0.3 && hi < 0.7,
        "x {lo}..{hi}"
    );

    // CycleGAN on the same seed, then both runs side by side in one report: the CycleGAN
    // frames scored against the overlay run's robot frames of the same demonstrations.
    let cyclegan_profile = root.path().join("tiny-cyclegan.toml");
    std::fs::write(&cyclegan_profile, &base).unwrap();
    let cyclegan = root.path().join("run-cyclegan");
    let status = command(&cyclegan_profile, &cyclegan).output().unwrap();
    assert!(
        status.status.success(),
        "{}",
        String::from_utf8_lossy(&status.stderr)
    );
    let report = root.path().join("side-by-side");
    let done = common::ok(&common::watchlearn(&[
        "report",
        s(&cyclegan),
        s(&out),
        "--out",
        s(&report),
    ]));
    assert!(done.contains("2 runs side by side (place)"), "{done}");
    let md = std::fs::read_to_string(report.join("report.md")).unwrap();
    for label in ["cyclegan (run-cyclegan)", "overlay (run)"] {
        let row = md
            .lines()
            .find(|l| l.starts_with(&format!("| {label} | ")) && l.contains("dB"))
            .unwrap_or_else(|| panic!("no scored translation row for {label}: {md}"));
        assert_eq!(row.matches(" dB").count(), 2, "{row}");
        assert!(
            md.lines()
                .any(|l| l.starts_with("| BC (handed on) |") && l.contains(&format!("| {label} |"))),
            "no BC row of {label}: {md}"
        );
    }
    let html = std::fs::read_to_string(report.join("report.html")).unwrap();
    assert_eq!(html.matches("<img src=\"data:image/png").count(), 2);
    // Runs on other demonstrations are refused on one line, and nothing is written.
    let altered = root.path().join("run-altered");
    copy_dir(&out, &altered);
    let episode = watchlearn_data::list_episodes(&altered.join("place/demos")).unwrap()[0].clone();
    let frames = episode.join("frames.jsonl");
    let text = std::fs::read_to_string(&frames).unwrap();
    let mut lines: Vec<String> = text.lines().map(String::from).collect();
    let mut first: serde_json::Value = serde_json::from_str(&lines[0]).unwrap();
    first["action"][0] = serde_json::json!(first["action"][0].as_f64().unwrap() + 0.001);
    lines[0] = first.to_string();
    std::fs::write(&frames, lines.join("\n") + "\n").unwrap();
    let refused = root.path().join("refused");
    let line = common::stderr_line(&common::watchlearn(&[
        "report",
        s(&cyclegan),
        s(&altered),
        "--out",
        s(&refused),
    ]));
    assert!(
        line.contains("did not learn from the same demonstrations"),
        "{line}"
    );
    assert!(!refused.exists(), "output from a refused report");
}
