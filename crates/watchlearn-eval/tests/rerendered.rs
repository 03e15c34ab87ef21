//! The test-time half of the robot overlay: a controller shown the robot re-rendered over itself
//! sees (in the simulator, whose robot is the renderer's) nearly the camera's own frames, and
//! acting on them changes nothing for a controller that ignores images.

use std::sync::{Arc, Mutex};

use watchlearn_eval::{Controller, OracleController, RerenderedRobot, evaluate};
use watchlearn_sim::env::{Env, EnvConfig, Obs};
use watchlearn_sim::task::TaskKind;

/// The oracle, keeping every front frame it was shown.
struct Watching {
    seen: Arc<Mutex<Vec<Vec<u8>>>>,
}

impl Controller for Watching {
    fn name(&self) -> String {
        "watching oracle".into()
    }

    fn act(&mut self, envs: &[Env], obs: &[Obs], step: usize) -> Vec<Vec<f64>> {
        self.seen
            .lock()
            .unwrap()
            .extend(obs.iter().map(|o| o.views[0].rgb.clone()));
        OracleController.act(envs, obs, step)
    }
}

#[test]
fn the_rerendered_robot_looks_like_the_camera_saw_it_and_acts_the_same() {
    let mut config = EnvConfig {
        task: TaskKind::Place,
        ..Default::default()
    };
    config.cameras.size = 32;
    let run = |rerender: bool| {
        let seen = Arc::new(Mutex::new(Vec::new()));
        let watching = Box::new(Watching { seen: seen.clone() });
        let mut controller: Box<dyn Controller> = if rerender {
            Box::new(RerenderedRobot::new(watching, 0))
        } else {
            watching
        };
        let cells = evaluate(&config, controller.as_mut(), &[0.0], 2, 7, 2, 1, || {}).unwrap();
        let frames = seen.lock().unwrap().clone();
        (cells[0].successes, frames)
    };
    let (plain_successes, plain) = run(false);
    let (successes, rerendered) = run(true);
    assert_eq!(successes, plain_successes);
    assert_eq!(plain.len(), rerendered.len());
    let (mut far, mut pixels) = (0usize, 0usize);
    for (a, b) in plain.iter().zip(&rerendered) {
        pixels += a.len() / 3;
        far += a
            .chunks(3)
            .zip(b.chunks(3))
            .filter(|(p, q)| p.iter().zip(*q).any(|(x, y)| x.abs_diff(*y) > 40))
            .count();
    }
    assert!(
        (far as f64) < 0.01 * pixels as f64,
        "{far} of {pixels} pixels differ"
    );
}
