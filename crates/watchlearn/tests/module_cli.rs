//! `watchlearn module …` on the shipped modules: verify, a changed byte named, pack/install
//! round trip, and `run` refusing a module that does not match.

mod common;

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use common::{copy_dir, ok, s, stderr_line};

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// The binary with `WATCHLEARN_MODULE_PATH` set to `path`.
fn with_modules(path: &Path, args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_watchlearn"))
        .args(args)
        .env_remove("WATCHLEARN_CONFIG")
        .env("WATCHLEARN_MODULE_PATH", path)
        .output()
        .unwrap()
}

#[test]
fn the_shipped_modules_verify_and_a_changed_byte_is_named() {
    let models = repo().join("models");
    for name in [
        "keypoints-small-64",
        "translate-place-64",
        "segment-small-64",
        "segment-small-128",
        "segment-plate-128",
    ] {
        let text = ok(&with_modules(&models, &["module", "verify", name]));
        assert!(text.contains("files match module.toml"), "{text}");
    }
    let listed = ok(&with_modules(&models, &["module", "list"]));
    assert!(
        listed.contains("| keypoints-small-64 | place, pour | 64² | keypoints |"),
        "{listed}"
    );

    let dir = tempfile::tempdir().unwrap();
    copy_dir(
        &models.join("translate-place-64"),
        &dir.path().join("translate-place-64"),
    );
    let weights = dir
        .path()
        .join("translate-place-64/checkpoints/epoch_0004.safetensors");
    let mut bytes = std::fs::read(&weights).unwrap();
    let middle = bytes.len() / 2;
    bytes[middle] ^= 0x01;
    std::fs::write(&weights, bytes).unwrap();
    let out = with_modules(dir.path(), &["module", "verify", "translate-place-64"]);
    assert!(!out.status.success());
    let err = stderr_line(&out);
    assert!(
        err.contains("checkpoints/epoch_0004.safetensors: SHA-256"),
        "{err}"
    );
    assert!(err.contains("does not match"), "{err}");
}

#[test]
fn pack_and_install_round_trip_byte_for_byte() {
    let models = repo().join("models");
    let dir = tempfile::tempdir().unwrap();
    let archive = dir.path().join("kp.tar.zst");
    ok(&with_modules(
        &models,
        &["module", "pack", "keypoints-small-64", "--out", s(&archive)],
    ));
    let into = dir.path().join("installed");
    let text = ok(&with_modules(
        &into,
        &["module", "install", s(&archive), "--into", s(&into)],
    ));
    assert!(
        text.contains("installed module keypoints-small-64"),
        "{text}"
    );
    for file in [
        "checkpoint.safetensors",
        "state.json",
        "module.toml",
        "README.md",
    ] {
        assert_eq!(
            std::fs::read(into.join("keypoints-small-64").join(file)).unwrap(),
            std::fs::read(models.join("keypoints-small-64").join(file)).unwrap(),
            "{file}"
        );
    }
    ok(&with_modules(
        &into,
        &["module", "verify", "keypoints-small-64"],
    ));
    // Packing is deterministic: the same module gives the same archive.
    let again = dir.path().join("again.tar.zst");
    ok(&with_modules(
        &into,
        &["module", "pack", "keypoints-small-64", "--out", s(&again)],
    ));
    assert_eq!(
        std::fs::read(&archive).unwrap(),
        std::fs::read(&again).unwrap()
    );
    let out = with_modules(
        &into,
        &["module", "install", s(&archive), "--into", s(&into)],
    );
    assert!(stderr_line(&out).contains("installed already"));
}

#[test]
fn run_refuses_a_module_not_made_for_its_image_size_before_any_stage() {
    let models = repo().join("models");
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("small.toml");
    std::fs::write(&config, "[run]\nimage_size = 32\n").unwrap();
    let out_dir = dir.path().join("run");
    let out = with_modules(
        &models,
        &[
            "--config",
            s(&config),
            "run",
            "--task",
            "place",
            "--module",
            "keypoints-small-64",
            "--out",
            s(&out_dir),
        ],
    );
    assert!(!out.status.success());
    let err = stderr_line(&out);
    assert!(
        err.contains("keypoints-small-64/module.toml: module keypoints-small-64 takes 64² images, the run makes 32²"),
        "{err}"
    );
    // A hand landmark module takes frames of any size, but the run cannot fine-tune it.
    let out = with_modules(
        &models,
        &[
            "run",
            "--task",
            "place",
            "--module",
            "keypoints-real",
            "--out",
            s(&out_dir),
        ],
    );
    assert!(!out.status.success());
    let err = stderr_line(&out);
    assert!(
        err.contains(
            "keypoints-real holds a hand landmark model, which `watchlearn run` cannot fine-tune"
        ),
        "{err}"
    );
    assert!(!out_dir.exists(), "nothing may be written");
}
