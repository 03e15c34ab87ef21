//! The Env API: determinism, ground truth, demonstrators, vectorised stepping.

use watchlearn_sim::cameras::CameraName;
use watchlearn_sim::demonstrator::{Demonstrator, DemonstratorKind, HumanMotionConfig};
use watchlearn_sim::embodiment::Embodiment;
use watchlearn_sim::env::{Env, EnvConfig, VecEnv};
use watchlearn_sim::scene::labels;
use watchlearn_sim::task::{Task, TaskKind, TasksConfig};

fn config(task: TaskKind, embodiment: Embodiment, size: u32) -> EnvConfig {
    let mut c = EnvConfig {
        task,
        embodiment,
        variety: true,
        ..Default::default()
    };
    c.cameras.size = size;
    c.cameras.jitter.enabled = true;
    c.tasks = c.tasks.with_offset_cm(3.0);
    c
}

#[test]
fn reset_with_the_same_seed_gives_identical_frames() {
    for task in TaskKind::ALL {
        for embodiment in [Embodiment::Robot, Embodiment::Human] {
            let mut env = Env::new(config(task, embodiment, 64)).unwrap();
            let run = |env: &mut Env, seed| {
                let mut obs = env.reset(seed);
                let mut demo = Demonstrator::new(
                    DemonstratorKind::Human,
                    env.task(),
                    HumanMotionConfig::default(),
                    seed,
                );
                for _ in 0..8 {
                    let action = demo.act(env.task());
                    obs = env.step(&action).unwrap().obs;
                }
                obs
            };
            let a = run(&mut env, 11);
            let b = run(&mut env, 11);
            let c = run(&mut env, 12);
            assert_eq!(
                a, b,
                "{task:?} {embodiment:?}: same seed, different episode"
            );
            assert_ne!(a.views[0].rgb, c.views[0].rgb, "{task:?} {embodiment:?}");
        }
    }
}

#[test]
fn both_cameras_see_the_effector_and_its_keypoints() {
    for task in TaskKind::ALL {
        for embodiment in [Embodiment::Robot, Embodiment::Human] {
            let mut c = config(task, embodiment, 128);
            c.variety = false;
            c.cameras.jitter.enabled = false;
            let obs = Env::new(c).unwrap().reset(0);
            for view in &obs.views {
                let effector = view
                    .labels
                    .iter()
                    .filter(|&&l| l == labels::EFFECTOR)
                    .count();
                assert!(
                    effector > 200,
                    "{task:?} {embodiment:?} {:?}: {effector} effector pixels",
                    view.name
                );
                let object = view.labels.iter().filter(|&&l| l == labels::OBJECT).count();
                assert!(object > 10, "{task:?} {embodiment:?} {:?}", view.name);
                for (k, kp) in view.keypoints.iter().enumerate() {
                    assert!(
                        kp.uv[0] > 0.0 && kp.uv[0] < 128.0 && kp.uv[1] > 0.0 && kp.uv[1] < 128.0,
                        "{task:?} {embodiment:?} {:?} keypoint {k} outside: {:?}",
                        view.name,
                        kp.uv
                    );
                }
                // The front camera faces the hand: the wrist is always visible there.
                if view.name == CameraName::Front {
                    assert!(view.keypoints[0].visible, "{task:?} {embodiment:?}");
                }
                // Depth reads on most pixels that show an object (holes are at depth edges).
                let (hit, valid) = view
                    .labels
                    .iter()
                    .zip(&view.depth_mm)
                    .filter(|(l, _)| **l != labels::BACKGROUND)
                    .fold((0, 0), |(h, v), (_, d)| (h + 1, v + usize::from(*d > 0)));
                assert!(valid as f64 > 0.75 * hit as f64, "{valid}/{hit}");
            }
        }
    }
}

#[test]
fn the_front_camera_sees_the_pouring_rotation_as_the_thumb_index_angle() {
    let mut c = config(TaskKind::Pour, Embodiment::Human, 256);
    c.cameras.jitter.enabled = false;
    c.variety = false;
    let mut env = Env::new(c).unwrap();
    let angle = |obs: &watchlearn_sim::env::Obs| {
        let view = obs
            .views
            .iter()
            .find(|v| v.name == CameraName::Front)
            .unwrap();
        let [t, i] = [view.keypoints[1].uv, view.keypoints[2].uv];
        (i[1] - t[1]).atan2(i[0] - t[0])
    };
    let obs0 = env.reset(0);
    let a0 = angle(&obs0);
    let mut obs = obs0;
    for _ in 0..6 {
        obs = env.step(&[0.0, 0.0, 0.0, -0.15]).unwrap().obs;
    }
    let turned = angle(&obs) - a0;
    let theta = obs.state.theta;
    assert!((theta + 0.9).abs() < 1e-9, "{theta}");
    // Image v points down, so a roll of θ about the optical axis turns the image line by ±θ.
    assert!(
        (turned.abs() - theta.abs()).abs() < 0.03,
        "image angle changed by {turned}, wrist rolled {theta}"
    );
}

#[test]
fn human_demonstrator_succeeds_in_both_tasks() {
    for task in TaskKind::ALL {
        for offset_cm in [0.0, 5.0] {
            let config = TasksConfig::default().with_offset_cm(offset_cm);
            let mut successes = 0;
            let mut times = Vec::new();
            for seed in 0..8 {
                let mut t = Task::reset(task, &config, Embodiment::Human, seed).unwrap();
                let mut demo = Demonstrator::new(
                    DemonstratorKind::Human,
                    &t,
                    HumanMotionConfig::default(),
                    seed,
                );
                let mut state = t.state();
                while !state.done {
                    let action = demo.act(&t);
                    state = t.step(&action).unwrap();
                }
                successes += usize::from(state.success);
                times.push(state.time_s);
            }
            println!("{task:?} offset {offset_cm}: {successes}/8, times {times:.2?}");
            assert!(successes >= 7, "{task:?} offset {offset_cm}: {successes}/8");
        }
    }
}

#[test]
fn vectorised_envs_match_sequential_ones() {
    let c = config(TaskKind::Place, Embodiment::Robot, 32);
    let seeds = [3, 4, 5];
    let mut venv = VecEnv::new(&c, 3, 2).unwrap();
    venv.reset(&seeds);
    let actions = vec![vec![0.01, 0.0, -0.01]; 3];
    let parallel = venv.step(&actions).unwrap();
    for (i, seed) in seeds.iter().enumerate() {
        let mut env = Env::new(c.clone()).unwrap();
        env.reset(*seed);
        let step = env.step(&actions[i]).unwrap();
        assert_eq!(step, parallel[i]);
    }
}

#[test]
fn a_wrong_sized_action_is_an_error_naming_the_task() {
    let mut env = Env::new(config(TaskKind::Pour, Embodiment::Robot, 32)).unwrap();
    let err = env.step(&[0.0; 3]).unwrap_err().to_string();
    assert_eq!(
        err,
        "action has 3 components; task pour expects 4 (dx, dy, dz, dtheta)"
    );
}

#[test]
fn full_size_twins_scale_the_keypoints_and_leave_the_other_frames_alone() {
    for task in TaskKind::ALL {
        let base = config(task, Embodiment::Human, 64);
        let mut twin = base.clone();
        twin.cameras.full_size = 192;
        let plain = Env::new(base).unwrap().reset(5);
        let with = Env::new(twin).unwrap().reset(5);
        assert!(plain.full_views.is_empty());
        // The camera-size frames, noise included, are those of a run without twins.
        assert_eq!(plain.views, with.views, "{task:?}");
        assert_eq!(with.full_views.len(), with.views.len());
        for (small, full) in with.views.iter().zip(&with.full_views) {
            assert_eq!((full.name, full.width, full.height), (small.name, 192, 192));
            for (k, f) in small.keypoints.iter().zip(&full.keypoints) {
                // Pixel coordinates scale with the image (pixel centres at +0.5 in both).
                for a in 0..2 {
                    assert!(
                        (f.uv[a] - 3.0 * k.uv[a]).abs() < 1e-9,
                        "{task:?} {k:?} {f:?}"
                    );
                }
                assert!((f.depth_m - k.depth_m).abs() < 1e-12);
            }
            let mean = |v: &[u16]| {
                let valid: Vec<f64> = v
                    .iter()
                    .filter(|&&d| d > 0)
                    .map(|&d| f64::from(d))
                    .collect();
                valid.iter().sum::<f64>() / valid.len() as f64
            };
            // The same scene at 9× the pixels: the mean valid depth agrees within a few percent.
            let (m_small, m_full) = (mean(&small.depth_mm), mean(&full.depth_mm));
            assert!(
                (m_small - m_full).abs() < 0.05 * m_small,
                "{m_small} {m_full}"
            );
        }
    }
    let mut bad = config(TaskKind::Place, Embodiment::Human, 64);
    bad.cameras.full_size = 64;
    let err = Env::new(bad).unwrap_err().to_string();
    assert!(err.contains("cameras.full_size = 64"), "{err}");
}

#[test]
fn the_clean_plate_and_the_robot_stand_in_leave_the_episode_as_it_was() {
    for task in TaskKind::ALL {
        let mut plain = Env::new(config(task, Embodiment::Human, 32)).unwrap();
        let mut extra = Env::new(config(task, Embodiment::Human, 32)).unwrap();
        let (a, b) = (plain.reset(4), extra.reset(4));
        assert_eq!(a, b);
        let plate = extra.observe_clean_plate();
        for view in &plate {
            // Scenery only: no person, object or particles.
            assert!(
                view.labels
                    .iter()
                    .all(|&l| ![labels::EFFECTOR, labels::OBJECT, labels::PARTICLES].contains(&l))
            );
        }
        let mut demo = Demonstrator::new(
            DemonstratorKind::Human,
            plain.task(),
            HumanMotionConfig::default(),
            4,
        );
        for _ in 0..6 {
            let action = demo.act(plain.task());
            let stand_in = extra.observe_robot_stand_in();
            let (a, b) = (plain.step(&action).unwrap(), extra.step(&action).unwrap());
            assert_eq!(a.obs, b.obs);
            // The stand-in is the robot, holding the object where the person holds it.
            let robot: usize = stand_in
                .iter()
                .map(|v| v.labels.iter().filter(|&&l| l == labels::EFFECTOR).count())
                .sum();
            let object: usize = stand_in
                .iter()
                .map(|v| v.labels.iter().filter(|&&l| l == labels::OBJECT).count())
                .sum();
            assert!(
                robot > 0 && object > 0,
                "{task:?}: {robot} robot, {object} object pixels"
            );
        }
    }
}

#[test]
fn a_chosen_appearance_changes_the_person_and_nothing_else_of_the_scene() {
    use watchlearn_sim::embodiment::{APPEARANCE_NAMES, AppearanceChoice, HumanAppearance};
    let mut base = config(TaskKind::Place, Embodiment::Human, 64);
    base.cameras.jitter.enabled = false;
    let observe = |appearance: Option<AppearanceChoice>, seed| {
        let mut c = base.clone();
        c.appearance = appearance;
        Env::new(c).unwrap().reset(seed)
    };
    let plain = observe(None, 3);
    let person = |obs: &watchlearn_sim::env::Obs| {
        let view = &obs.views[0];
        let mut pixels = Vec::new();
        for (i, &label) in view.labels.iter().enumerate() {
            if label == labels::EFFECTOR {
                pixels.push(i);
            }
        }
        pixels
    };
    for name in APPEARANCE_NAMES.iter().skip(1).chain(&["random"]) {
        let choice: AppearanceChoice = name.parse().unwrap();
        let obs = observe(Some(choice), 3);
        // The labels' keypoints are the grasp's: no appearance moves them.
        assert_eq!(obs.views[0].keypoints, plain.views[0].keypoints, "{name}");
        assert_eq!(obs.proprio, plain.proprio, "{name}");
        // Off the person (its pixels in either image), every pixel is the same.
        let on_person: std::collections::HashSet<usize> =
            person(&obs).into_iter().chain(person(&plain)).collect();
        fn rgb(o: &watchlearn_sim::env::Obs, i: usize) -> &[u8] {
            &o.views[0].rgb[3 * i..3 * i + 3]
        }
        let changed = (0..64 * 64)
            .filter(|&i| rgb(&obs, i) != rgb(&plain, i))
            .count();
        let changed_off = (0..64 * 64)
            .filter(|i| !on_person.contains(i) && rgb(&obs, *i) != rgb(&plain, *i))
            .count();
        assert!(changed > 0, "{name}: the person looks the same");
        assert_eq!(changed_off, 0, "{name}: the scene changed off the person");
    }
    // `random` draws the same person for the same seed.
    let a = observe(Some(AppearanceChoice::Random), 5);
    let b = observe(Some(AppearanceChoice::Random), 5);
    assert_eq!(a.views[0].rgb, b.views[0].rgb);
    // Bad input: one line naming what is wrong.
    let e = "purple".parse::<AppearanceChoice>().unwrap_err();
    assert!(
        e.starts_with("appearance \"purple\": expected random"),
        "{e}"
    );
    let e = r#"{"hand_scale": 3.0}"#.parse::<AppearanceChoice>().unwrap_err();
    assert_eq!(e, "appearance: hand_scale = 3: must be in [0.5, 1.5]");
    let parsed: AppearanceChoice = r#"{"skin_rgb": [0.1, 0.2, 0.3]}"#.parse().unwrap();
    assert_eq!(
        parsed,
        AppearanceChoice::Fixed(HumanAppearance {
            skin_rgb: [0.1, 0.2, 0.3],
            ..HumanAppearance::default()
        })
    );
}
