//! SAC solves a small continuous-control task from state observations within a fixed budget:
//! a point mass on the plane must reach a random goal. One test per binary, so that libtorch's
//! global generator (action noise, initial weights) is seeded for this test alone.

mod common;

use common::{PointMassReach, final_distance};
use tch::Device;
use watchlearn_policy::online::{EnvironmentReward, train_online};
use watchlearn_policy::{ObservationSpec, OnlineConfig, ReplayBuffer, Sac, SacConfig};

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
    let mut env = PointMassReach::default();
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
        |_: &Sac, _: &_| Ok(()),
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
