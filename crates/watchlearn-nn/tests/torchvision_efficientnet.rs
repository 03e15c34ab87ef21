//! Our EfficientNet is torchvision's: load weights saved by torchvision and reproduce the
//! output of every stage of `features` within 1e-4 (relative to the stage's largest value).
//! Skipped, saying so, where the project venv has no torchvision (`scripts/setup` installs it).

use std::path::{Path, PathBuf};
use std::process::Command;

use tch::{Device, Tensor, nn};
use watchlearn_nn::efficientnet::{EfficientNet, EfficientNetVariant, load_torchvision_weights};

fn venv_python() -> Option<PathBuf> {
    let python = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../.venv/bin/python");
    let ok = Command::new(&python)
        .args(["-c", "import torchvision, safetensors"])
        .output()
        .is_ok_and(|o| o.status.success());
    ok.then_some(python)
}

/// Runs the reference script for `variant` at `size`; its output folder (None: skipped on
/// purpose with `WATCHLEARN_SKIP_TORCHVISION=1`).
fn torchvision_reference(variant: &str, size: u32) -> Option<tempfile::TempDir> {
    // Never a silent skip: without the venv the check fails unless the opt-out is explicit.
    if std::env::var("WATCHLEARN_SKIP_TORCHVISION").as_deref() == Ok("1") {
        eprintln!("SKIPPED the torchvision cross-check: WATCHLEARN_SKIP_TORCHVISION=1");
        return None;
    }
    let Some(python) = venv_python() else {
        panic!(
            ".venv has no torchvision/safetensors for the torchvision cross-check: run \
             scripts/setup, or set WATCHLEARN_SKIP_TORCHVISION=1 to skip it on purpose"
        );
    };
    let out = tempfile::tempdir().unwrap();
    let script = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../bench/reference/torchvision_efficientnet.py");
    let status = Command::new(&python)
        .arg(&script)
        .arg(out.path())
        .args(["--variant", variant, "--size", &size.to_string()])
        .status()
        .unwrap();
    assert!(status.success(), "reference script failed");
    Some(out)
}

#[test]
fn b2_reproduces_torchvision_stage_by_stage() {
    let Some(out) = torchvision_reference("b2", 64) else {
        return;
    };
    tch::manual_seed(1);
    let mut vs = nn::VarStore::new(Device::Cpu);
    let net = EfficientNet::new(&vs.root(), EfficientNetVariant::B2);
    load_torchvision_weights(&mut vs, &out.path().join("weights.safetensors")).unwrap();
    let reference: std::collections::HashMap<String, Tensor> =
        Tensor::read_safetensors(out.path().join("features.safetensors"))
            .unwrap()
            .into_iter()
            .collect();
    let features = tch::no_grad(|| net.features(&reference["input"], false));
    assert_eq!(features.len(), 9);
    for (i, ours) in features.iter().enumerate() {
        let theirs = &reference[&format!("stage{i}")];
        assert_eq!(ours.size(), theirs.size(), "stage {i}");
        let scale = theirs.abs().max().double_value(&[]).max(1.0);
        let err = (ours - theirs).abs().max().double_value(&[]) / scale;
        println!("stage {i}: {:?}, max relative error {err:.2e}", ours.size());
        assert!(err < 1e-4, "stage {i}: {err}");
    }
}

#[test]
fn a_weights_file_for_another_variant_is_a_clear_error() {
    let Some(out) = torchvision_reference("b0", 32) else {
        return;
    };
    let mut vs = nn::VarStore::new(Device::Cpu);
    let _net = EfficientNet::new(&vs.root(), EfficientNetVariant::B2);
    let err = load_torchvision_weights(&mut vs, &out.path().join("weights.safetensors"))
        .unwrap_err()
        .to_string();
    assert!(err.contains("weights.safetensors"), "{err}");
}
