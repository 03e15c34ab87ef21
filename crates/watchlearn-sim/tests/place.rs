//! The placement task's physics and its scripted oracle.

use watchlearn_sim::embodiment::Embodiment;
use watchlearn_sim::place::{PlaceTask, PlaceTaskConfig, place_oracle_action};

fn run_oracle(config: &PlaceTaskConfig, embodiment: Embodiment, seed: u64) -> (bool, f64) {
    let mut task = PlaceTask::reset(config, embodiment, seed).unwrap();
    let mut state = task.state();
    while !state.done {
        state = task.step(place_oracle_action(&state, config));
    }
    (state.success, state.time_s)
}

#[test]
fn oracle_places_the_object_from_offset_starts_in_both_embodiments() {
    for embodiment in [Embodiment::Robot, Embodiment::Human] {
        for offset_cm in [0.0, 3.0, 5.0] {
            let config = PlaceTaskConfig {
                offset_cm,
                ..Default::default()
            };
            let results: Vec<(bool, f64)> = (0..10)
                .map(|seed| run_oracle(&config, embodiment, seed))
                .collect();
            let successes = results.iter().filter(|r| r.0).count();
            println!(
                "{embodiment:?} offset {offset_cm} cm: {successes}/10, times {:?}",
                results.iter().map(|r| r.1).collect::<Vec<_>>()
            );
            assert_eq!(successes, 10, "{embodiment:?} offset {offset_cm} cm");
        }
    }
}

#[test]
fn doing_nothing_never_succeeds_and_the_object_stays_held() {
    let config = PlaceTaskConfig {
        time_limit_s: 2.0,
        ..Default::default()
    };
    let mut task = PlaceTask::reset(&config, Embodiment::Robot, 0).unwrap();
    let start = task.state().object.translation.vector;
    let mut state = task.state();
    while !state.done {
        state = task.step([0.0; 3]);
    }
    assert!(!state.success && state.held);
    assert!(
        (state.object.translation.vector - start).norm() < 2e-3,
        "held object drifted"
    );
}

#[test]
fn reset_with_the_same_seed_gives_the_same_episode() {
    let config = PlaceTaskConfig {
        offset_cm: 5.0,
        ..Default::default()
    };
    let run = |seed| {
        let mut task = PlaceTask::reset(&config, Embodiment::Robot, seed).unwrap();
        let mut state = task.state();
        for _ in 0..40 {
            state = task.step(place_oracle_action(&state, &config));
        }
        state.object
    };
    assert_eq!(run(7), run(7));
    assert_ne!(run(7), run(8));
}

#[test]
fn invalid_task_config_names_the_field() {
    let config = PlaceTaskConfig {
        platform_height_m: 0.5,
        ..Default::default()
    };
    let err = PlaceTask::reset(&config, Embodiment::Robot, 0)
        .unwrap_err()
        .to_string();
    assert!(err.starts_with("place.platform_height_m = 0.5:"), "{err}");
}
