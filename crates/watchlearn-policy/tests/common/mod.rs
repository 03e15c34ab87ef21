//! The point-mass reach task that the learners' integration tests share.
// Each test binary compiles this module and uses a part of it.
#![allow(dead_code)]

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use tch::Tensor;
use watchlearn_policy::{EnvStep, Environment, ObservationSpec, Sac};

/// Position and goal in [−1, 1]²; actions move by up to 0.1 per step; reward −distance;
/// 30 steps per episode.
#[derive(Debug, Default)]
pub struct PointMassReach {
    pub position: [f64; 2],
    pub goal: [f64; 2],
    pub t: usize,
}

pub const HORIZON: usize = 30;

impl PointMassReach {
    pub fn observe(&self) -> Tensor {
        Tensor::from_slice(&[
            self.position[0] as f32,
            self.position[1] as f32,
            self.goal[0] as f32,
            self.goal[1] as f32,
        ])
    }

    pub fn distance(&self) -> f64 {
        (self.position[0] - self.goal[0]).hypot(self.position[1] - self.goal[1])
    }
}

impl Environment for PointMassReach {
    fn frame_spec(&self) -> ObservationSpec {
        ObservationSpec::State { dim: 4 }
    }

    fn action_dim(&self) -> i64 {
        2
    }

    fn reset(&mut self, seed: u64) -> Tensor {
        let mut rng = StdRng::seed_from_u64(seed);
        self.position = [rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0)];
        self.goal = [rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0)];
        self.t = 0;
        self.observe()
    }

    fn step(&mut self, action: &[f64]) -> EnvStep {
        for (p, a) in self.position.iter_mut().zip(action) {
            *p = (*p + 0.1 * a.clamp(-1.0, 1.0)).clamp(-1.0, 1.0);
        }
        self.t += 1;
        let success = self.distance() < 0.05;
        EnvStep {
            obs: self.observe(),
            reward: -self.distance(),
            done: self.t == HORIZON,
            success,
        }
    }
}

/// Mean final distance of the deterministic policy over `episodes` fresh starts.
pub fn final_distance(agent: Option<&Sac>, episodes: u64) -> f64 {
    let mut env = PointMassReach::default();
    let mut total = 0.0;
    for e in 0..episodes {
        let mut obs = env.reset(10_000 + e);
        for _ in 0..HORIZON {
            let action = match agent {
                Some(a) => Vec::<f64>::try_from(
                    a.act(&obs.unsqueeze(0), true)
                        .to_kind(tch::Kind::Double)
                        .flatten(0, -1),
                )
                .unwrap(),
                None => vec![0.0, 0.0],
            };
            obs = env.step(&action).obs;
        }
        total += env.distance();
    }
    total / episodes as f64
}

/// The scripted expert: full speed towards the goal, per axis.
pub fn expert_action(env: &PointMassReach) -> Vec<f64> {
    (0..2)
        .map(|i| ((env.goal[i] - env.position[i]) / 0.1).clamp(-1.0, 1.0))
        .collect()
}
