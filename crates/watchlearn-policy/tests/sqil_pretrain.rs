//! SQIL's pretraining with the behaviour-cloning term (`[online] pretrain_updates`, `[sac]
//! bc_weight`): updates from the demonstrations alone, before any interaction, give an actor
//! that already does the task. One test per binary (libtorch's global generator).

mod common;

use common::{HORIZON, PointMassReach, expert_action, final_distance};
use tch::{Device, Tensor};
use watchlearn_policy::{
    Environment, ObservationSpec, OnlineConfig, ReplayBuffer, Sac, SacConfig, SqilReplay,
    train_online,
};

const SPEC: ObservationSpec = ObservationSpec::State { dim: 4 };

fn expert_demonstrations(episodes: u64) -> SqilReplay {
    let mut replay = SqilReplay::new(
        ReplayBuffer::new(episodes as usize * HORIZON, SPEC, 2),
        1000,
        SPEC,
    );
    let mut env = PointMassReach::default();
    for e in 0..episodes {
        let mut obs: Tensor = env.reset(500 + e);
        for _ in 0..HORIZON {
            let action = expert_action(&env);
            let next = env.step(&action).obs;
            replay.push_demo(&obs, &action, &next, false);
            obs = next;
        }
    }
    replay
}

#[test]
fn pretraining_with_the_bc_term_imitates_the_demonstrations_before_any_interaction() {
    tch::manual_seed(0);
    tch::set_num_threads(1);
    let config = SacConfig {
        hidden: 64,
        bc_weight: 0.4,
        ..Default::default()
    };
    let mut agent = Sac::new(config, SPEC, 2, Device::Cpu);
    let online = OnlineConfig {
        steps: 0,
        pretrain_updates: 1500,
        frame_stack: 1,
        ..Default::default()
    };
    let mut scheme = expert_demonstrations(20);
    let mut env = PointMassReach::default();
    let progress = train_online(
        &mut agent,
        &mut env,
        &mut scheme,
        &online,
        1,
        Default::default(),
        |_: &Sac, _: &_| Ok(()),
        |_| Ok::<(), ()>(()),
    )
    .unwrap();
    assert_eq!((progress.steps, agent.updates()), (0, 1500));
    assert_eq!(scheme.agent.len(), 0, "pretraining must not interact");
    let standing_still = final_distance(None, 20);
    let pretrained = final_distance(Some(&agent), 20);
    eprintln!("final distance {pretrained} (standing still {standing_still})");
    assert!(standing_still > 0.7, "{standing_still}");
    assert!(
        pretrained < 0.15,
        "final distance {pretrained} (standing still {standing_still})"
    );
}
