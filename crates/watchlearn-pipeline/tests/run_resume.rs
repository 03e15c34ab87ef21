//! `run` called as a library, stopped mid-stage and resumed: a `Progress` asks to stop once
//! CycleGAN trains, so the run ends with `Stopped` after translation's first checkpoint; run
//! again, the finished stages are cached, CycleGAN continues from its checkpoint and the rest
//! runs to the report. (The command line's end-to-end test checks the artefacts.)

use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};

use watchlearn_nn::Runtime;
use watchlearn_pipeline::config::{Config, Overrides};
use watchlearn_pipeline::pipeline::{RunRequest, run_command};
use watchlearn_pipeline::progress::Stopped;
use watchlearn_pipeline::{NoProgress, Progress, ProgressBar};
use watchlearn_sim::task::TaskKind;

const TINY_PROFILE: &str = include_str!("tiny-profile.toml");

/// Asks to stop from the moment translation's training loop starts ("steps" is its bar).
#[derive(Default)]
struct StopOnceTranslating {
    translating: AtomicBool,
}

impl Progress for StopOnceTranslating {
    fn bar(&self, _len: u64, what: &str) -> Box<dyn ProgressBar> {
        if what == "steps" {
            self.translating.store(true, Ordering::SeqCst);
        }
        Box::new(NoProgress)
    }

    fn stop_requested(&self) -> bool {
        self.translating.load(Ordering::SeqCst)
    }
}

fn json(path: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_json::from_str(&text).unwrap()
}

#[test]
fn a_run_stopped_during_cyclegan_resumes_from_its_checkpoint() {
    let root = tempfile::tempdir().unwrap();
    let out = root.path().join("run");
    let overrides = Overrides {
        threads: Some(1),
        ..Overrides::default()
    };
    let config = Config::layered("tiny profile", TINY_PROFILE, &overrides).unwrap();
    let runtime = Runtime::init(&config.runtime).unwrap();
    let request = RunRequest {
        tasks: vec![TaskKind::Place],
        profile: "tiny".into(),
        out: out.clone(),
        demos: None,
        child_launcher: None,
        module_path: Vec::new(),
    };
    let run = |progress: &dyn Progress| {
        run_command(&config, &config.to_toml(), &request, &runtime, 1, progress)
    };

    let err = run(&StopOnceTranslating::default()).unwrap_err();
    assert!(
        err.chain().any(|e| e.downcast_ref::<Stopped>().is_some()),
        "{err:#}"
    );
    assert!(
        format!("{err:#}").contains("stage translate-train"),
        "{err:#}"
    );
    assert!(
        out.join("place/translate/checkpoints/epoch_0001.safetensors")
            .is_file()
    );
    assert!(
        !out.join("place/translate/checkpoints/epoch_0002.safetensors")
            .exists()
    );
    assert_eq!(
        json(&out.join("stages/place-translate-train.json"))["complete"],
        false
    );
    assert!(!out.join("report.md").exists());

    let written = run(&NoProgress).unwrap();
    assert!(written.contains("report.md"), "{written}");
    let summary = json(&out.join("summary.json"));
    for stage in summary["stages"].as_array().unwrap() {
        let (name, outcome) = (
            stage["stage"].as_str().unwrap(),
            stage["outcome"].as_str().unwrap(),
        );
        let expected = match name {
            "demos" | "keypoint-data" | "table1-demos" | "keypoints-train" | "keypoints-eval"
            | "track" | "translate-data" => "cached",
            "translate-train" => "resumed",
            _ => "ran",
        };
        assert_eq!(outcome, expected, "stage {name}");
    }
    // Resumed, CycleGAN trained its remaining epochs: 4 at the initial rate, 4 decaying.
    assert!(
        out.join("place/translate/checkpoints/epoch_0008.safetensors")
            .is_file()
    );
    let losses = std::fs::read_to_string(out.join("place/translate/losses.csv")).unwrap();
    assert_eq!(losses.lines().count(), 1 + 8, "{losses}");
}
