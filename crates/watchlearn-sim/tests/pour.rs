//! The pouring task's physics and its scripted oracle.

use watchlearn_sim::embodiment::Embodiment;
use watchlearn_sim::pour::{PourState, PourTask, PourTaskConfig, pour_oracle_action};

fn run_oracle(config: &PourTaskConfig, embodiment: Embodiment, seed: u64) -> PourState {
    let mut task = PourTask::reset(config, embodiment, seed).unwrap();
    let mut state = task.state();
    while !state.done {
        state = task.step(pour_oracle_action(&state, config));
    }
    state
}

#[test]
fn oracle_pours_most_particles_into_the_tray_in_both_embodiments() {
    for embodiment in [Embodiment::Robot, Embodiment::Human] {
        for offset_cm in [0.0, 5.0] {
            let config = PourTaskConfig {
                offset_cm,
                ..Default::default()
            };
            for seed in 0..3 {
                let state = run_oracle(&config, embodiment, seed);
                println!(
                    "{embodiment:?} offset {offset_cm} seed {seed}: {}/{} in tray at {:.2}s",
                    state.particles_in_tray, state.particle_count, state.time_s
                );
                assert!(
                    state.success,
                    "{embodiment:?} offset {offset_cm} cm seed {seed}"
                );
            }
        }
    }
}

#[test]
fn holding_the_cup_upright_keeps_the_particles_in_it() {
    let config = PourTaskConfig {
        time_limit_s: 2.0,
        ..Default::default()
    };
    let mut task = PourTask::reset(&config, Embodiment::Robot, 0).unwrap();
    let mut state = task.state();
    while !state.done {
        state = task.step([0.0, 0.0, 0.0, 0.0]);
    }
    assert!(!state.success);
    assert_eq!(state.particles_in_tray, 0);
    let cup = state.cup.translation.vector;
    let in_cup = task
        .workcell
        .particle_positions()
        .filter(|p| (p - cup).norm() < config.cup_height_m)
        .count();
    assert_eq!(
        in_cup, config.particle_count,
        "particles escaped from an upright cup"
    );
}

#[test]
fn invalid_pour_config_names_the_field() {
    let config = PourTaskConfig {
        cup_wall_m: 0.05,
        ..Default::default()
    };
    let Err(err) = PourTask::reset(&config, Embodiment::Robot, 0) else {
        panic!("a 5 cm cup wall was accepted")
    };
    assert!(
        err.to_string().starts_with("pour.cup_wall_m = 0.05:"),
        "{err}"
    );
}

#[test]
fn an_upright_cup_lowered_into_the_tray_does_not_pour() {
    // The exploit issue 17 found: carry the cup over the tray (24 × +1 cm in y) and lower it
    // (20 × −0.75 cm in z) without tilting. The kinematic cup sinks into the tray with its
    // particles, which then lie inside the tray's box, but they never left the cup.
    for (offset_cm, seed) in [(0.0, 0), (3.0, 1), (3.0, 2)] {
        let config = PourTaskConfig {
            offset_cm,
            ..Default::default()
        };
        let mut task = PourTask::reset(&config, Embodiment::Robot, seed).unwrap();
        let mut state = task.state();
        let script = std::iter::repeat_n([0.0, 0.01, 0.0, 0.0], 24)
            .chain(std::iter::repeat_n([0.0, 0.0, -0.0075, 0.0], 20))
            .chain(std::iter::repeat([0.0; 4]));
        for action in script {
            if state.done {
                break;
            }
            state = task.step(action);
        }
        let in_tray_box = task
            .workcell
            .particle_positions()
            .filter(|p| config.in_tray(p))
            .count();
        println!(
            "offset {offset_cm} seed {seed}: {in_tray_box} particle centres in the tray's box, \
             {} poured",
            state.particles_in_tray
        );
        assert!(
            in_tray_box >= 24,
            "the script should bring the particles into the tray's box (the exploit), got {in_tray_box}"
        );
        assert!(
            !state.success,
            "offset {offset_cm} seed {seed}: upright cup counted as a pour"
        );
        assert_eq!(state.particles_in_tray, 0);
    }
}
