//! The binary's contract with its user: one-line errors and non-zero exits on bad input,
//! machine-readable output where promised.

mod common;

use common::{stderr_line, watchlearn};
use std::path::Path;

#[test]
fn unavailable_cuda_device_is_a_one_line_error() {
    // No machine has 100 GPUs, so this fails with or without CUDA.
    let out = watchlearn(&["--device", "cuda:99", "info"]);
    assert!(!out.status.success());
    let err = stderr_line(&out);
    assert!(
        err.starts_with("error: device cuda:99 requested but"),
        "{err}"
    );
}

#[test]
fn info_json_reports_libtorch_2_11() {
    let out = watchlearn(&["--device", "cpu", "info", "--json"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let info: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert!(
        info["libtorch"]["version"]
            .as_str()
            .unwrap()
            .starts_with("2.11.0"),
        "{info}"
    );
    assert_eq!(info["device"], "cpu");
}

#[test]
fn robot_fk_prints_flange_and_hand_poses_and_rejects_bad_files() {
    let dir = std::env::temp_dir().join(format!("watchlearn-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let good = dir.join("joints.json");
    std::fs::write(&good, "[[0, 0, 0, -0.5, 0, 0, 0]]").unwrap();
    let out = watchlearn(&["robot", "fk", "--joints", good.to_str().unwrap()]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let fk: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let pos: Vec<f64> =
        serde_json::from_value(fk["configs"][0]["panda_link8"]["pos"].clone()).unwrap();
    let quat: Vec<f64> =
        serde_json::from_value(fk["configs"][0]["panda_hand"]["quat_xyzw"].clone()).unwrap();
    assert_eq!(pos.len(), 3);
    assert!((quat.iter().map(|q| q * q).sum::<f64>() - 1.0).abs() < 1e-9);

    for (content, expected) in [
        (
            "[[0, 0, 0, -0.5, 0, 0]]",
            "configuration 0 has 6 joint values, expected 7",
        ),
        (
            "[[0, 0, 0, 0.5, 0, 0, 0]]",
            "configuration 0 q4 = 0.5 is outside its limits",
        ),
        ("{\"q\": 1}", "expected a JSON list of 7-number lists"),
    ] {
        let bad = dir.join("bad.json");
        std::fs::write(&bad, content).unwrap();
        let out = watchlearn(&["robot", "fk", "--joints", bad.to_str().unwrap()]);
        assert!(!out.status.success());
        let err = stderr_line(&out);
        assert!(err.contains("bad.json") && err.contains(expected), "{err}");
    }
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn every_shipped_config_file_parses() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config");
    let mut files: Vec<_> = ["", "profiles"]
        .iter()
        .flat_map(|sub| std::fs::read_dir(root.join(sub)).unwrap())
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x == "toml"))
        .collect();
    files.sort();
    assert!(files.len() >= 10, "{files:?}");
    for file in files {
        let out = watchlearn(&["--config", file.to_str().unwrap(), "config", "print"]);
        assert!(
            out.status.success(),
            "{}: {}",
            file.display(),
            stderr_line(&out)
        );
    }
    // The calibration boards are files of another kind: each one prints.
    let boards = std::fs::read_dir(root.join("boards")).unwrap();
    let png = std::env::temp_dir().join(format!("watchlearn-board-{}.png", std::process::id()));
    for board in boards.map(|e| e.unwrap().path()) {
        let out = watchlearn(&[
            "calibrate",
            "print",
            "--board",
            board.to_str().unwrap(),
            "--out",
            png.to_str().unwrap(),
            "--dpi",
            "72",
        ]);
        assert!(
            out.status.success(),
            "{}: {}",
            board.display(),
            stderr_line(&out)
        );
    }
    std::fs::remove_file(&png).ok();
}

#[test]
fn config_print_round_trips_and_unknown_keys_fail_with_file_and_line() {
    let out = watchlearn(&["--seed", "5", "config", "print"]);
    assert!(out.status.success());
    let printed = String::from_utf8(out.stdout).unwrap();
    assert!(printed.contains("seed = 5"), "{printed}");
    let dir = std::env::temp_dir().join(format!("watchlearn-cfg-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join("run.toml");
    std::fs::write(&file, "[runtime]\nseed = 1\nsead = 3\n").unwrap();
    let out = watchlearn(&["--config", file.to_str().unwrap(), "config", "print"]);
    assert!(!out.status.success());
    let err = stderr_line(&out);
    assert!(
        err.contains("run.toml: line 3") && err.contains("unknown field `sead`"),
        "{err}"
    );
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn bench_bc_times_both_layouts_in_one_run() {
    // Small and short: what is checked is that both layouts ran and a ratio came out, never a
    // timing (docs/benchmarks.md has the figures).
    let out = watchlearn(&[
        "--threads",
        "1",
        "bench",
        "bc",
        "--size",
        "32",
        "--iters",
        "1",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8_lossy(&out.stdout);
    let row = |name: &str| {
        text.lines()
            .find(|l| l.starts_with(&format!("| {name}")))
            .unwrap_or_else(|| panic!("no row {name}: {text}"))
            .split('|')
            .map(str::trim)
            .filter(|c| !c.is_empty())
            .map(str::to_string)
            .collect::<Vec<_>>()
    };
    let (first, last) = (row("channels first"), row("channels last"));
    let ms = |r: &[String]| r[1].parse::<f64>().unwrap();
    assert!(ms(&first) > 0.0 && ms(&last) > 0.0, "{text}");
    let speed_up: f64 = last[3].parse().unwrap();
    assert!(
        (speed_up - ms(&first) / ms(&last)).abs() < 0.02 * speed_up + 0.01,
        "the ratio is first / last: {text}"
    );
}
