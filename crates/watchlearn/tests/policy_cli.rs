//! Behaviour cloning and evaluation end to end on tiny images: train on recorded robot demos,
//! resume, evaluate the policy, its blind-replay floor and the oracle on the same seeds.

mod common;

use common::{ok, record_demos, s, stderr_line, watchlearn};

#[test]
fn bc_trains_resumes_and_is_evaluated_against_its_floor_and_the_oracle() {
    let root = tempfile::tempdir().unwrap();
    let r = root.path();
    let demos = r.join("demos");
    record_demos(&demos, "place", "robot", 2, 32, &[]);
    let cfg = r.join("bc.toml");
    // A short time limit keeps failing rollouts short (the oracle needs ~1 s).
    std::fs::write(
        &cfg,
        "[bc]\nbatch_size = 16\nhidden = [16, 16]\n[place]\ntime_limit_s = 2.0\n",
    )
    .unwrap();
    let run = r.join("run");
    let train_into = |config: &std::path::Path, out: &std::path::Path, extra: &[&str]| {
        let mut args = vec![
            "-q",
            "--config",
            s(config),
            "bc",
            "train",
            "--demos",
            s(&demos),
            "--out",
            s(out),
        ];
        args.extend_from_slice(extra);
        watchlearn(&args)
    };
    let train = |extra: &[&str]| train_into(&cfg, &run, extra);
    let stdout = ok(&train(&["--epochs", "1"]));
    assert!(stdout.contains("trained 1 epochs"), "{stdout}");
    let err = stderr_line(&train(&["--epochs", "2"]));
    assert!(
        err.contains("already holds a policy; use --resume"),
        "{err}"
    );
    let stdout = ok(&train(&["--epochs", "2", "--resume"]));
    assert!(stdout.contains("trained 1 epochs"), "{stdout}");
    let meta: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run.join("policy.json")).unwrap()).unwrap();
    assert_eq!(meta["epochs_done"], 2);
    assert_eq!(meta["cameras"], serde_json::json!(["side", "front"]));
    assert_eq!(meta["normaliser"]["min"].as_array().unwrap().len(), 3);
    // Encoders from the shipped keypoint module's backbone (conv weights do not depend on the
    // image size, so its 64² backbone starts a 32² policy); a folder that is not a keypoint
    // run is refused with a line naming what it lacks.
    let module =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models/keypoints-small-64");
    let from_module = r.join("run-from-module");
    let init = |out: &std::path::Path, from: &std::path::Path| {
        train_into(&cfg, out, &["--epochs", "1", "--encoder-init", s(from)])
    };
    ok(&init(&from_module, &module));
    let meta: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(from_module.join("policy.json")).unwrap())
            .unwrap();
    assert!(
        meta["encoder_init"]
            .as_str()
            .unwrap()
            .ends_with("keypoints-small-64"),
        "{meta}"
    );
    let err = stderr_line(&init(&r.join("run-from-demos"), &demos));
    assert!(err.contains("state.json"), "{err}");
    assert!(
        !r.join("run-from-demos").exists(),
        "no output from a refused start"
    );
    // With the displacement since the start as an input (`[bc] odometry`): its scaling covers
    // the demonstrated motion (the oracle carries the object ~20 cm along x), and the policy
    // acts from the robot's proprioception in `eval`.
    let odometry_cfg = r.join("odometry.toml");
    std::fs::write(
        &odometry_cfg,
        "[bc]\nbatch_size = 16\nhidden = [16, 16]\nodometry = true\n[place]\ntime_limit_s = 2.0\n",
    )
    .unwrap();
    let with_odometry = r.join("run-odometry");
    ok(&train_into(
        &odometry_cfg,
        &with_odometry,
        &["--epochs", "1"],
    ));
    let meta: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(with_odometry.join("policy.json")).unwrap())
            .unwrap();
    assert_eq!(meta["config"]["odometry"], true);
    let span = |k: usize| {
        meta["odometry"]["max"][k].as_f64().unwrap() - meta["odometry"]["min"][k].as_f64().unwrap()
    };
    assert!(
        span(0) > 0.15 && span(0) < 0.3,
        "x displacement span {}",
        span(0)
    );
    let cells: serde_json::Value = serde_json::from_str(&ok(&watchlearn(&[
        "-q",
        "--config",
        s(&odometry_cfg),
        "eval",
        "--policy",
        s(&with_odometry),
        "--offsets",
        "0",
        "--trials",
        "2",
        "--batch",
        "2",
        "--json",
    ])))
    .unwrap();
    assert_eq!(cells[0]["trials"], 2);
    // With the grasp's position in the robot frame as well (`[bc] position`): from the true
    // actions its scaling covers where the recorded TCP went (the oracle carries the object
    // from x ≈ 0.40 to 0.60 m), and `eval` feeds the robot's measured TCP.
    let position_cfg = r.join("position.toml");
    std::fs::write(
        &position_cfg,
        "[bc]\nbatch_size = 16\nhidden = [16, 16]\nodometry = true\nposition = true\n\
         [place]\ntime_limit_s = 2.0\n",
    )
    .unwrap();
    let with_position = r.join("run-position");
    ok(&train_into(
        &position_cfg,
        &with_position,
        &["--epochs", "1", "--actions", "truth"],
    ));
    let meta: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(with_position.join("policy.json")).unwrap())
            .unwrap();
    let (lo, hi) = (
        meta["position"]["min"][0].as_f64().unwrap(),
        meta["position"]["max"][0].as_f64().unwrap(),
    );
    assert!(
        (0.35..0.45).contains(&lo) && (0.55..0.65).contains(&hi),
        "x position range {lo}..{hi}"
    );
    let cells: serde_json::Value = serde_json::from_str(&ok(&watchlearn(&[
        "-q",
        "--config",
        s(&position_cfg),
        "eval",
        "--policy",
        s(&with_position),
        "--offsets",
        "3",
        "--trials",
        "2",
        "--batch",
        "2",
        "--json",
    ])))
    .unwrap();
    assert_eq!(cells[0]["trials"], 2);
    // A run without them keeps its old policy.json and config (no `odometry` or `position`
    // key): older runs and their cache keys are unchanged.
    let plain: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run.join("policy.json")).unwrap()).unwrap();
    assert!(plain.get("odometry").is_none() && plain["config"].get("odometry").is_none());
    assert!(plain.get("position").is_none() && plain["config"].get("position").is_none());
    let table = r.join("table");
    let blind = format!("blind:{}", s(&run));
    // Two trials from the nominal start, as JSON cells.
    let eval_at_0 = |policies: &[&str], extra: &[&str]| -> serde_json::Value {
        let mut args = vec!["-q", "--config", s(&cfg), "eval"];
        for p in policies {
            args.extend(["--policy", p]);
        }
        args.extend(["--offsets", "0", "--trials", "2", "--batch", "2", "--json"]);
        args.extend(extra);
        serde_json::from_str(&ok(&watchlearn(&args))).unwrap()
    };
    let cells = eval_at_0(&[s(&run), &blind, "oracle"], &["--out", s(&table)]);
    let cells = cells.as_array().unwrap();
    assert_eq!(cells.len(), 3);
    // The oracle (the demonstrator itself) succeeds; every cell has its interval.
    assert_eq!(cells[2]["controller"], "oracle");
    assert_eq!(cells[2]["successes"], 2);
    for c in cells {
        let [lo, hi] = [
            c["wilson_95"][0].as_f64().unwrap(),
            c["wilson_95"][1].as_f64().unwrap(),
        ];
        assert!(lo <= c["success_rate"].as_f64().unwrap() && hi >= lo);
    }
    let md = std::fs::read_to_string(r.join("table.md")).unwrap();
    assert!(
        md.contains("| blind replay |") && md.contains("| oracle | 100 %"),
        "{md}"
    );
    // An ensemble of a policy with itself acts as that policy: the same cell, exactly.
    let twice = format!("ensemble:{},{}", s(&run), s(&run));
    let ensemble = eval_at_0(&[&twice], &[]);
    assert_eq!(ensemble[0]["controller"], "BC ensemble of 2");
    for field in ["successes", "distinct_episodes", "mean_steps_to_success"] {
        assert_eq!(
            ensemble[0][field], cells[0][field],
            "{field}: {ensemble} vs {cells:?}"
        );
    }
    let err = stderr_line(&watchlearn(&[
        "eval",
        "--policy",
        &format!("ensemble:{}", s(&run)),
        "--trials",
        "1",
    ]));
    assert!(
        err.contains("an ensemble needs two or more members"),
        "{err}"
    );
    let err = stderr_line(&watchlearn(&["eval", "--policy", s(r), "--trials", "1"]));
    assert!(
        err.contains("expected oracle, blind:RUN, a `bc train` run"),
        "{err}"
    );
    let err = stderr_line(&watchlearn(&[
        "bc",
        "train",
        "--demos",
        s(&demos),
        "--out",
        s(&r.join("run2")),
        "--images",
        "translated",
    ]));
    assert!(
        err.contains("run `translate apply` on the episode first"),
        "{err}"
    );

    // translated+rgb: every frame twice (translated, then as recorded) with the same action;
    // here the "translations" are copies, so only the sample count tells the streams apart.
    let samples = |out: &std::process::Output| -> usize {
        let log = String::from_utf8_lossy(&out.stderr).to_string();
        let at = log
            .find(" samples from ")
            .unwrap_or_else(|| panic!("{log}"));
        let digits: String = log[..at]
            .chars()
            .rev()
            .take_while(|c| c.is_ascii_digit())
            .collect();
        digits.chars().rev().collect::<String>().parse().unwrap()
    };
    for episode in std::fs::read_dir(&demos).unwrap() {
        let episode = episode.unwrap().path();
        if !episode.join("meta.json").is_file() {
            continue;
        }
        for camera in ["side", "front"] {
            let dir = episode.join(camera);
            std::fs::create_dir_all(dir.join("translated")).unwrap();
            for frame in std::fs::read_dir(dir.join("rgb")).unwrap() {
                let frame = frame.unwrap().path();
                std::fs::copy(
                    &frame,
                    dir.join("translated").join(frame.file_name().unwrap()),
                )
                .unwrap();
            }
        }
    }
    let jitter = r.join("jitter.toml");
    std::fs::write(
        &jitter,
        "[bc]\nbatch_size = 16\nhidden = [16, 16]\ncolour_jitter = 0.3\n",
    )
    .unwrap();
    let train_on = |images: &str, out: &str| {
        let out = watchlearn(&[
            "--config",
            s(&jitter),
            "bc",
            "train",
            "--demos",
            s(&demos),
            "--out",
            s(&r.join(out)),
            "--epochs",
            "1",
            "--images",
            images,
        ]);
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        out
    };
    let single = samples(&train_on("translated", "run-translated"));
    let both = samples(&train_on("translated+rgb", "run-both"));
    assert!(single > 0 && both == 2 * single, "{single} vs {both}");
    let meta: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(r.join("run-both/policy.json")).unwrap())
            .unwrap();
    assert_eq!(meta["images"], "translated+rgb");
    assert_eq!(meta["config"]["colour_jitter"], 0.3);
}

/// A `bc train` started as `watchlearn run` starts its side-by-side seeds (with
/// WATCHLEARN_EXIT_WITH_PARENT) stops once its parent has gone, rather than training on as an
/// orphan beside the re-run that resumes it.
#[test]
fn a_side_by_side_child_stops_when_its_parent_is_gone() {
    let root = tempfile::tempdir().unwrap();
    let r = root.path();
    let demos = r.join("demos");
    record_demos(&demos, "place", "robot", 1, 32, &[]);
    let cfg = r.join("bc.toml");
    std::fs::write(
        &cfg,
        "[bc]\nepochs = 100000\nbatch_size = 16\nhidden = [16, 16]\n",
    )
    .unwrap();
    let (out, log) = (r.join("run"), r.join("child.log"));
    // The shell starts the child in the background with its own id as the parent's, prints
    // the child's id and exits: the child is an orphan from then on.
    let script = format!(
        "WATCHLEARN_EXIT_WITH_PARENT=$$ '{}' -q --threads 1 --config '{}' bc train --demos '{}' \
         --out '{}' > '{}' 2>&1 & echo $!",
        env!("CARGO_BIN_EXE_watchlearn"),
        s(&cfg),
        s(&demos),
        s(&out),
        s(&log)
    );
    let shell = std::process::Command::new("sh")
        .args(["-c", &script])
        .env_remove("WATCHLEARN_CONFIG")
        .output()
        .unwrap();
    let pid: u32 = String::from_utf8_lossy(&shell.stdout)
        .trim()
        .parse()
        .unwrap();
    let alive = || {
        // Gone, or a zombie waiting for whoever adopted it to reap it.
        std::fs::read_to_string(format!("/proc/{pid}/stat"))
            .map(|stat| {
                !stat
                    .rsplit(')')
                    .next()
                    .unwrap_or("")
                    .trim_start()
                    .starts_with('Z')
            })
            .unwrap_or(false)
    };
    let started = std::time::Instant::now();
    while alive() && started.elapsed() < std::time::Duration::from_secs(20) {
        std::thread::sleep(std::time::Duration::from_millis(100));
    }
    let text = std::fs::read_to_string(&log).unwrap_or_default();
    let still = alive();
    if still {
        let _ = std::process::Command::new("kill")
            .args(["-9", &pid.to_string()])
            .status();
    }
    assert!(
        !still,
        "the orphaned child still runs after 20 s; its log:\n{text}"
    );
    assert!(text.contains("has gone; stopping"), "{text}");
}
