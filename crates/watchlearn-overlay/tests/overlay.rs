//! The overlay against the simulator's truth: with the true person mask and pose, a human
//! demonstration's frames become the robot's own frames of the same state; a robot
//! demonstration overlaid from its own keypoints reproduces itself.

use nalgebra::Vector3;
use watchlearn_overlay::{CleanPlate, OverlayFrame, PersonFrame, RobotPainter, overlay, tcp_pose};
use watchlearn_sim::demonstrator::{Demonstrator, DemonstratorKind, HumanMotionConfig};
use watchlearn_sim::embodiment::Embodiment;
use watchlearn_sim::env::{CameraView, Env, EnvConfig, Obs};
use watchlearn_sim::scene::labels;
use watchlearn_sim::task::TaskKind;

fn env(task: TaskKind, embodiment: Embodiment) -> Env {
    let mut c = EnvConfig {
        task,
        embodiment,
        ..Default::default()
    };
    c.cameras.size = 64;
    c.cameras.jitter.enabled = true;
    if std::env::var("EXACT").is_ok() {
        c.depth_noise = watchlearn_geometry::DepthNoiseModel::exact();
    }
    Env::new(c).unwrap()
}

fn plates(env: &mut Env) -> Vec<CleanPlate> {
    env.observe_clean_plate()
        .into_iter()
        .map(|v| CleanPlate::full(v.rgb, v.depth_mm))
        .collect()
}

/// Fraction of pixels whose largest channel difference exceeds `levels`, and the mean
/// absolute difference per value.
fn difference(a: &[u8], b: &[u8], levels: u8) -> (f64, f64) {
    let pixels = a.len() / 3;
    let far = a
        .chunks(3)
        .zip(b.chunks(3))
        .filter(|(p, q)| p.iter().zip(*q).any(|(x, y)| x.abs_diff(*y) > levels))
        .count();
    let mean = a
        .iter()
        .zip(b)
        .map(|(x, y)| f64::from(x.abs_diff(*y)))
        .sum::<f64>()
        / a.len() as f64;
    (far as f64 / pixels as f64, mean)
}

fn effector_mask(view: &CameraView) -> Vec<bool> {
    view.labels.iter().map(|&l| l == labels::EFFECTOR).collect()
}

/// Runs a demonstration; calls `each(env, obs)` on every frame.
fn demonstrate(env: &mut Env, seed: u64, steps: usize, mut each: impl FnMut(&mut Env, &Obs)) {
    let mut obs = env.reset(seed);
    let mut demo = Demonstrator::new(
        DemonstratorKind::Human,
        env.task(),
        HumanMotionConfig::default(),
        seed,
    );
    for _ in 0..steps {
        each(env, &obs);
        if obs.state.done || demo.finished() {
            break;
        }
        let action = demo.act(env.task());
        obs = env.step(&action).unwrap().obs;
    }
}

#[test]
fn a_human_frame_with_the_true_mask_and_pose_becomes_the_robots_frame_of_the_same_state() {
    for task in TaskKind::ALL {
        let mut env = env(task, Embodiment::Human);
        env.reset(5);
        let plates = plates(&mut env);
        let cameras: Vec<_> = env.cameras().iter().map(|r| r.camera).collect();
        let mut painters: Vec<RobotPainter> = cameras.iter().map(|_| RobotPainter::new()).collect();
        let (mut worst_far, mut worst_step, mut frames) = (0.0f64, 0.0f64, 0);
        demonstrate(&mut env, 5, 60, |env, obs| {
            let truth = env.observe_robot_stand_in();
            for (c, view) in obs.views.iter().enumerate() {
                let mask = effector_mask(view);
                let input = OverlayFrame {
                    frame: PersonFrame {
                        width: view.width,
                        height: view.height,
                        rgb: &view.rgb,
                        depth_mm: &view.depth_mm,
                        person: &mask,
                    },
                    plate: &plates[c],
                    camera: &cameras[c],
                    tcp: obs.state.tcp,
                    opening: obs.state.opening,
                };
                let (out, report) = overlay(&mut painters[c], &input).unwrap();
                assert!(report.position_error_m < 2e-3, "{task:?}: {report:?}");
                worst_step = worst_step.max(report.largest_joint_step_rad);
                let (far, _) = difference(&out, &truth[c].rgb, 40);
                worst_far = worst_far.max(far);
            }
            frames += 1;
        });
        assert!(frames > 20, "{task:?}: {frames} frames");
        // Depth noise decides a few contact pixels between fingers and object either way, and
        // what the hand hid and the robot does not is the plate's (seen: at most 0.7 %).
        assert!(
            worst_far < 0.01,
            "{task:?}: {:.2} % of pixels far off",
            worst_far * 100.0
        );
        // No configuration flips: at 20 Hz the joints move by well under 0.3 rad a frame.
        assert!(
            worst_step < 0.3,
            "{task:?}: a joint jumped {worst_step:.2} rad"
        );
    }
}

#[test]
fn a_robot_demonstration_overlaid_from_its_own_keypoints_reproduces_its_frames() {
    for task in TaskKind::ALL {
        let mut env = env(task, Embodiment::Robot);
        env.reset(9);
        let plates = plates(&mut env);
        let cameras: Vec<_> = env.cameras().iter().map(|r| r.camera).collect();
        let mut painters: Vec<RobotPainter> = cameras.iter().map(|_| RobotPainter::new()).collect();
        let mut first_thumb_to_index: Option<Vector3<f64>> = None;
        let (mut worst_far, mut worst_mean) = (0.0f64, 0.0f64);
        demonstrate(&mut env, 9, 60, |_, obs| {
            let [_, thumb, index] = obs.keypoints_world;
            let grasp = nalgebra::center(&thumb, &index).coords;
            // The roll about the task's axis, from the fingertips alone.
            let across = thumb - index;
            let start = *first_thumb_to_index.get_or_insert(across);
            let roll = match task.rotation_axis() {
                Some(axis) => {
                    let perp = |v: Vector3<f64>| v - axis.into_inner() * axis.dot(&v);
                    let (a, b) = (perp(start), perp(across));
                    axis.dot(&a.cross(&b)).atan2(a.dot(&b))
                }
                None => 0.0,
            };
            for (c, view) in obs.views.iter().enumerate() {
                let mask = effector_mask(view);
                let input = OverlayFrame {
                    frame: PersonFrame {
                        width: view.width,
                        height: view.height,
                        rgb: &view.rgb,
                        depth_mm: &view.depth_mm,
                        person: &mask,
                    },
                    plate: &plates[c],
                    camera: &cameras[c],
                    tcp: tcp_pose(task, grasp, roll),
                    opening: obs.state.opening,
                };
                let (out, _) = overlay(&mut painters[c], &input).unwrap();
                let (far, mean) = difference(&out, &view.rgb, 40);
                worst_far = worst_far.max(far);
                worst_mean = worst_mean.max(mean);
            }
        });
        // Seen: at most 0.5 % of the pixels, mean 0.36 levels (pouring).
        assert!(
            worst_far < 0.01,
            "{task:?}: {:.2} % of pixels far off",
            worst_far * 100.0
        );
        assert!(
            worst_mean < 1.0,
            "{task:?}: mean difference {worst_mean:.2} levels"
        );
    }
}

#[test]
fn a_mask_of_the_wrong_size_is_refused_with_what_is_wrong() {
    let plate = CleanPlate::full(vec![0; 4 * 4 * 3], vec![0; 16]);
    let frame = PersonFrame {
        width: 4,
        height: 4,
        rgb: &[0; 48],
        depth_mm: &[0; 16],
        person: &[false; 15],
    };
    let e = watchlearn_overlay::remove_person(&frame, &plate).unwrap_err();
    assert_eq!(
        e.to_string(),
        "person mask: 15 values for a 4×4 image (expected 16)"
    );
}

#[test]
fn the_hand_model_aligned_to_the_persons_depth_recovers_an_offset_of_the_tracked_grasp() {
    use watchlearn_overlay::align::{HandAligner, median_offset};
    let bias = Vector3::new(0.015, -0.018, 0.010);
    for task in TaskKind::ALL {
        let mut env = env(task, Embodiment::Human);
        env.reset(3);
        let cameras: Vec<_> = env.cameras().iter().map(|r| r.camera).collect();
        let mut aligner = HandAligner::new();
        let mut offsets = Vec::new();
        demonstrate(&mut env, 3, 40, |_, obs| {
            let mut tracked = obs.state.tcp;
            tracked.translation.vector += bias;
            for (c, view) in obs.views.iter().enumerate() {
                let mask = effector_mask(view);
                let frame = PersonFrame {
                    width: view.width,
                    height: view.height,
                    rgb: &view.rgb,
                    depth_mm: &view.depth_mm,
                    person: &mask,
                };
                offsets.extend(aligner.offset(&frame, &cameras[c], &tracked, obs.state.opening));
            }
        });
        assert!(offsets.len() > 40, "{task:?}: {} estimates", offsets.len());
        let offset = median_offset(&offsets).unwrap();
        // The offset undoes the bias, to within the depth noise and the pixel grid of 64².
        let residual = (offset + bias).norm();
        assert!(
            residual < 0.003,
            "{task:?}: offset {offset:?} for bias {bias:?}"
        );
    }
}

#[test]
fn the_robots_own_frames_rerendered_at_its_measured_joints_stay_its_frames() {
    for task in TaskKind::ALL {
        let mut env = env(task, Embodiment::Robot);
        env.reset(11);
        let plates = plates(&mut env);
        let cameras: Vec<_> = env.cameras().iter().map(|r| r.camera).collect();
        let mut painter = RobotPainter::new();
        let mut worst = [0.0f64; 2];
        demonstrate(&mut env, 11, 40, |_, obs| {
            let q = obs.joints.expect("the robot has joints");
            for (c, view) in obs.views.iter().enumerate() {
                for grow in [0, 1] {
                    let out = watchlearn_overlay::rerender_robot(
                        &mut painter,
                        &view.rgb,
                        &view.depth_mm,
                        &plates[c],
                        &cameras[c],
                        q,
                        obs.state.opening,
                        grow,
                    )
                    .unwrap();
                    worst[grow] = worst[grow].max(difference(&out, &view.rgb, 40).0);
                }
            }
        });
        // The simulator's robot is the renderer's: at its measured joints it covers its own
        // pixels exactly; a grown mask also takes the ring around it from the plate, which
        // lacks the held cup and particles beside the fingers.
        assert!(
            worst[0] < 0.005,
            "{task:?}: {:.2} % of pixels far off",
            worst[0] * 100.0
        );
        assert!(
            worst[1] < 0.02,
            "{task:?}: {:.2} % off (grown)",
            worst[1] * 100.0
        );
    }
}
