//! An online run (RAQ, which needs no demonstrations) called as a library and asked to stop:
//! it checkpoints at the next episode end and returns `Stopped`; its record, state and episode
//! log agree on where it stands; resumed, it trains on to its budget with one log row per
//! episode.

use std::sync::atomic::{AtomicUsize, Ordering};

use watchlearn_nn::Runtime;
use watchlearn_pipeline::config::{Config, Overrides};
use watchlearn_pipeline::online::{Method, OnlineRequest, train_command};
use watchlearn_pipeline::progress::Stopped;
use watchlearn_pipeline::{NoProgress, Progress, ProgressBar};
use watchlearn_sim::embodiment::Embodiment;
use watchlearn_sim::task::TaskKind;

const CONFIG: &str = include_str!("tiny-online.toml");

/// Asks to stop from its `after`-th question on (the run asks once per episode end).
struct StopAfter {
    asked: AtomicUsize,
    after: usize,
}

impl Progress for StopAfter {
    fn bar(&self, _len: u64, _what: &str) -> Box<dyn ProgressBar> {
        Box::new(NoProgress)
    }

    fn stop_requested(&self) -> bool {
        self.asked.fetch_add(1, Ordering::SeqCst) + 1 >= self.after
    }
}

fn json(path: &std::path::Path) -> serde_json::Value {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_json::from_str(&text).unwrap()
}

#[test]
fn an_online_run_asked_to_stop_checkpoints_at_the_episode_end_and_resumes() {
    let root = tempfile::tempdir().unwrap();
    let out = root.path().join("raq");
    let overrides = Overrides {
        threads: Some(1),
        ..Overrides::default()
    };
    let config = Config::layered("online test", CONFIG, &overrides).unwrap();
    let runtime = Runtime::init(&config.runtime).unwrap();
    let env = config.env(TaskKind::Place, Embodiment::Robot);
    let mut online = config.online.clone();
    online.steps = 80;
    online.stop_success_rate = None;
    let request = |resume: bool| OnlineRequest {
        method: Method::Raq,
        task: Some(TaskKind::Place),
        demos: Vec::new(),
        images: watchlearn_data::ImageStream::Rgb,
        actions: watchlearn_data::ActionStream::Truth,
        action_camera: String::new(),
        size: Some(16),
        positives: Some(4),
        out: out.clone(),
        resume,
        // Far apart: only the stop makes a checkpoint before the end.
        checkpoint_every: 10_000,
        threads: 1,
    };
    let train = |resume: bool, progress: &dyn Progress| {
        train_command(
            &env,
            &config.sac,
            &online,
            &config.raq,
            &request(resume),
            &runtime,
            progress,
        )
    };

    let stop = StopAfter {
        asked: AtomicUsize::new(0),
        after: 2,
    };
    let err = train(false, &stop).unwrap_err();
    assert!(err.downcast_ref::<Stopped>().is_some(), "{err:#}");
    let record = json(&out.join("online.json"));
    let (steps, episodes) = (
        record["progress"]["steps"].as_u64().unwrap(),
        record["progress"]["episodes"].as_u64().unwrap(),
    );
    // Stopped at the second episode end (each episode of the 1 s place task is 20 steps).
    assert_eq!((steps, episodes), (40, 2), "{record}");
    assert!(out.join("state/agent.safetensors").is_file());
    let rows = |name: &str| {
        std::fs::read_to_string(out.join(name))
            .unwrap()
            .lines()
            .count()
            - 1
    };
    assert_eq!(rows("episodes.csv"), 2);

    // A new run is refused there; resumed, it trains the rest of its budget.
    let err = train(false, &NoProgress).unwrap_err();
    assert!(err.to_string().contains("already holds a run"), "{err:#}");
    let said = train(true, &NoProgress).unwrap();
    assert!(said.contains("RAQ: 80 steps, 4 episodes"), "{said}");
    assert_eq!(rows("episodes.csv"), 4);
    let record = json(&out.join("online.json"));
    assert_eq!(record["progress"]["steps"], 80, "{record}");
}
