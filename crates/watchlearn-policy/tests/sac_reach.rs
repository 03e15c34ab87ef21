//! SAC solves a small continuous-control task from state observations within a fixed budget:
//! a point mass on the plane must reach a random goal. One test per binary, so that libtorch's
//! global generator (action noise, initial weights) is seeded for this test alone.

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use tch::{Device, Tensor};
use watchlearn_policy::online::{EnvironmentReward, train_online};
use watchlearn_policy::{
    EnvStep, Environment, ObservationSpec, OnlineConfig, ReplayBuffer, Sac, SacConfig,
};

/// Position and goal in [−1, 1]²; actions move by up to 0.1 per step; reward −distance;
/// 30 steps per episode.
struct PointMassReach {
    position: [f64; 2],
    goal: [f64; 2],
    t: usize,
}

const HORIZON: usize = 30;

impl PointMassReach {
    fn observe(&self) -> Tensor {
        Tensor::from_slice(&[
            self.position[0] as f32,
            self.position[1] as f32,
            self.goal[0] as f32,
            self.goal[1] as f32,
        ])
    }

    fn distance(&self) -> f64 {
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
fn final_distance(agent: Option<&Sac>, episodes: u64) -> f64 {
    let mut env = PointMassReach {
        position: [0.0; 2],
        goal: [0.0; 2],
        t: 0,
    };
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

#[test]
fn sac_reaches_point_mass_goals_within_a_fixed_budget() {
    tch::manual_seed(0);
    tch::set_num_threads(1);
    let config = SacConfig {
        hidden: 64,
        batch_size: 64,
        ..Default::default()
    };
    let mut agent = Sac::new(config, ObservationSpec::State { dim: 4 }, 2, Device::Cpu);
    let online = OnlineConfig {
        steps: 5000,
        random_steps: 300,
        updates_after: 300,
        frame_stack: 1,
        replay_capacity: 10_000,
        stop_success_rate: None,
        ..Default::default()
    };
    let mut env = PointMassReach {
        position: [0.0; 2],
        goal: [0.0; 2],
        t: 0,
    };
    let mut scheme = EnvironmentReward(ReplayBuffer::new(
        10_000,
        ObservationSpec::State { dim: 4 },
        2,
    ));
    let mut returns = Vec::new();
    let progress = train_online(
        &mut agent,
        &mut env,
        &mut scheme,
        &online,
        1,
        Default::default(),
        |end| {
            returns.push(end.record.env_return);
            Ok::<(), ()>(())
        },
    )
    .unwrap();
    assert_eq!(progress.steps, 5000);
    assert_eq!(progress.episodes, 166);
    let standing_still = final_distance(None, 20);
    let learnt = final_distance(Some(&agent), 20);
    // Random start and goal are ~1.0 apart; reaching takes ≤ 29 steps of 0.1.
    assert!(standing_still > 0.7, "{standing_still}");
    eprintln!("final distance {learnt} (standing still {standing_still})");
    assert!(
        learnt < 0.1,
        "final distance {learnt} (standing still {standing_still})"
    );
    let early: f64 = returns[..10].iter().sum::<f64>() / 10.0;
    let late: f64 = returns[returns.len() - 10..].iter().sum::<f64>() / 10.0;
    assert!(late > early / 3.0, "returns {early} -> {late}");
}
