//! Evaluation episodes during online training (`[online] eval_every`): one before the first
//! interaction, after any pretraining, then at the first episode end `eval_every` steps after
//! the last, and at the stop — and a resumed run carries on the schedule instead of starting
//! it again.

mod common;

use common::{HORIZON, PointMassReach};
use tch::{Device, Kind, Tensor};
use watchlearn_policy::online::{EnvironmentReward, OnlineProgress};
use watchlearn_policy::{
    EnvStep, Environment, ObservationSpec, OnlineConfig, ReplayBuffer, Sac, SacConfig, SqilReplay,
    train_online,
};

const SPEC: ObservationSpec = ObservationSpec::State { dim: 4 };

#[test]
fn evaluations_follow_pretraining_then_every_eval_every_steps_at_episode_ends() {
    tch::manual_seed(0);
    tch::set_num_threads(1);
    let config = SacConfig {
        hidden: 16,
        batch_size: 8,
        ..Default::default()
    };
    let mut agent = Sac::new(config, SPEC, 2, Device::Cpu);
    let mut online = OnlineConfig {
        steps: 3 * HORIZON as u64,
        random_steps: 1_000_000,
        updates_after: 1_000_000,
        pretrain_updates: 4,
        frame_stack: 1,
        stop_success_rate: None,
        eval_every: 50,
        ..Default::default()
    };
    // Demonstrations make the pretraining run: any stored transitions will do here.
    let mut replay = SqilReplay::new(ReplayBuffer::new(8, SPEC, 2), 1000, SPEC);
    let mut env = PointMassReach::default();
    let obs = env.reset(0);
    for _ in 0..8 {
        replay.push_demo(&obs, &[0.5, -0.5], &obs, false);
    }
    let mut evaluations: Vec<(u64, u64)> = Vec::new();
    let mut episodes = 0;
    let progress = train_online(
        &mut agent,
        &mut env,
        &mut replay,
        &online,
        1,
        OnlineProgress::default(),
        |agent: &Sac, p: &OnlineProgress| {
            evaluations.push((p.steps, agent.updates()));
            Ok::<(), ()>(())
        },
        |_| {
            episodes += 1;
            Ok(())
        },
    )
    .unwrap();
    // Episodes end at 30, 60, 90: evaluations at 0 (after the 4 pretraining updates) and at
    // 60, the first episode end 50 steps after it.
    assert_eq!(evaluations, vec![(0, 4), (60, 4)]);
    assert_eq!((progress.steps, episodes), (90, 3));
    assert_eq!(progress.evaluated_at, Some(60));

    // Resumed from there: no second evaluation at its start, the next at 120 (≥ 60 + 50).
    online.steps = 7 * HORIZON as u64;
    evaluations.clear();
    train_online(
        &mut agent,
        &mut env,
        &mut replay,
        &online,
        1,
        progress,
        |_: &Sac, p: &OnlineProgress| {
            evaluations.push((p.steps, 0));
            Ok::<(), ()>(())
        },
        |_| Ok(()),
    )
    .unwrap();
    assert_eq!(evaluations, vec![(120, 0), (180, 0)]);

    // Off (the default): never called.
    let mut plain = EnvironmentReward(ReplayBuffer::new(100, SPEC, 2));
    let mut called = false;
    train_online(
        &mut agent,
        &mut env,
        &mut plain,
        &OnlineConfig {
            eval_every: 0,
            ..online
        },
        1,
        OnlineProgress::default(),
        |_: &Sac, _: &OnlineProgress| {
            called = true;
            Ok::<(), ()>(())
        },
        |_| Ok(()),
    )
    .unwrap();
    assert!(!called);

    // A run that passes the stop rate is evaluated at that episode end too.
    let mut always = AlwaysSucceeds::default();
    let mut plain = EnvironmentReward(ReplayBuffer::new(100, SPEC, 2));
    evaluations.clear();
    let stopped = train_online(
        &mut agent,
        &mut always,
        &mut plain,
        &OnlineConfig {
            success_window: 2,
            stop_success_rate: Some(0.5),
            eval_every: 50,
            ..online
        },
        1,
        OnlineProgress::default(),
        |_: &Sac, p: &OnlineProgress| {
            evaluations.push((p.steps, 0));
            Ok::<(), ()>(())
        },
        |_| Ok(()),
    )
    .unwrap();
    assert_eq!(stopped.reached_stop_rate_at, Some((10, 2)));
    assert_eq!(evaluations, vec![(0, 0), (10, 0)]);
}

/// Five-step episodes that always end in success.
#[derive(Debug, Default)]
struct AlwaysSucceeds {
    t: usize,
}

impl Environment for AlwaysSucceeds {
    fn frame_spec(&self) -> ObservationSpec {
        SPEC
    }

    fn action_dim(&self) -> i64 {
        2
    }

    fn reset(&mut self, _seed: u64) -> Tensor {
        self.t = 0;
        Tensor::zeros([4], (Kind::Float, Device::Cpu))
    }

    fn step(&mut self, _action: &[f64]) -> EnvStep {
        self.t += 1;
        EnvStep {
            obs: Tensor::zeros([4], (Kind::Float, Device::Cpu)),
            reward: 0.0,
            done: self.t == 5,
            success: true,
        }
    }
}
