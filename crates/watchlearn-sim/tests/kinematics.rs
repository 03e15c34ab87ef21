//! The Panda model's forward kinematics against Franka's DH table computed independently, and
//! the IK solver's reach over random reachable targets.

use nalgebra::{Isometry3, Matrix4, Vector3};
use rand::{Rng, SeedableRng, rngs::StdRng};
use watchlearn_sim::robot::{ArmConfig, IkConfig, PANDA_READY, RobotModel, solve_ik};

/// Franka's modified-DH rows (a, d, α), joints 1–7 then the flange.
const DH: [(f64, f64, f64); 8] = [
    (0.0, 0.333, 0.0),
    (0.0, 0.0, -std::f64::consts::FRAC_PI_2),
    (0.0, 0.316, std::f64::consts::FRAC_PI_2),
    (0.0825, 0.0, std::f64::consts::FRAC_PI_2),
    (-0.0825, 0.384, -std::f64::consts::FRAC_PI_2),
    (0.0, 0.0, std::f64::consts::FRAC_PI_2),
    (0.088, 0.0, std::f64::consts::FRAC_PI_2),
    (0.0, 0.107, 0.0),
];

/// Craig's convention: T = RotX(α)·TransX(a)·RotZ(θ)·TransZ(d), written out element by element.
fn dh_transform(a: f64, d: f64, alpha: f64, theta: f64) -> Matrix4<f64> {
    let (st, ct) = theta.sin_cos();
    let (sa, ca) = alpha.sin_cos();
    Matrix4::new(
        ct,
        -st,
        0.0,
        a, //
        st * ca,
        ct * ca,
        -sa,
        -d * sa, //
        st * sa,
        ct * sa,
        ca,
        d * ca, //
        0.0,
        0.0,
        0.0,
        1.0,
    )
}

fn flange_by_dh(q: &ArmConfig) -> Matrix4<f64> {
    DH.iter()
        .enumerate()
        .fold(Matrix4::identity(), |t, (i, &(a, d, alpha))| {
            t * dh_transform(a, d, alpha, if i < 7 { q[i] } else { 0.0 })
        })
}

fn random_config(rng: &mut StdRng, model: &RobotModel) -> ArmConfig {
    let (lo, hi) = (model.arm_lower_limits(), model.arm_upper_limits());
    std::array::from_fn(|i| rng.random_range(lo[i]..hi[i]))
}

#[test]
fn forward_kinematics_matches_the_dh_table_within_a_tenth_of_a_millimetre() {
    let model = RobotModel::panda();
    let link8 = model.link_index("panda_link8").unwrap();
    // At q = 0 the arm stands upright; by hand from the table: x = a7 = 0.088,
    // z = d1 + d3 + d5 − d_flange = 0.333 + 0.316 + 0.384 − 0.107 = 0.926.
    let zero = model.link_pose(&[0.0; 7], link8).translation.vector;
    assert!(
        (zero - Vector3::new(0.088, 0.0, 0.926)).norm() < 1e-4,
        "{zero}"
    );
    let mut rng = StdRng::seed_from_u64(3);
    let mut configs = vec![[0.0; 7], PANDA_READY];
    configs.extend((0..50).map(|_| random_config(&mut rng, &model)));
    for q in configs {
        let expected = flange_by_dh(&q);
        let actual: Matrix4<f64> = model.link_pose(&q, link8).to_homogeneous();
        let position_error =
            (expected.fixed_view::<3, 1>(0, 3) - actual.fixed_view::<3, 1>(0, 3)).norm();
        let rotation_error =
            (expected.fixed_view::<3, 3>(0, 0) - actual.fixed_view::<3, 3>(0, 0)).norm();
        assert!(position_error < 1e-4, "q = {q:?}: {position_error} m");
        assert!(
            rotation_error < 1e-9,
            "q = {q:?}: rotation differs by {rotation_error}"
        );
    }
}

#[test]
fn hand_and_tcp_sit_on_the_flange_axis() {
    let model = RobotModel::panda();
    let poses = model.link_poses(&PANDA_READY, 0.0);
    let flange = poses[model.link_index("panda_link8").unwrap()];
    let hand = poses[model.link_index("panda_hand").unwrap()];
    let tcp = poses[model.link_index("panda_hand_tcp").unwrap()];
    let expected_tcp = flange * Isometry3::translation(0.0, 0.0, 0.1034);
    assert!((tcp.translation.vector - expected_tcp.translation.vector).norm() < 1e-9);
    // The hand is turned −45° about the flange axis.
    let turn = (flange.rotation.inverse() * hand.rotation).scaled_axis();
    assert!(
        (turn - Vector3::new(0.0, 0.0, -std::f64::consts::FRAC_PI_4)).norm() < 1e-9,
        "{turn}"
    );
    // In the ready posture the hand points straight down.
    let down = tcp.rotation * Vector3::z();
    assert!(
        (down - Vector3::new(0.0, 0.0, -1.0)).norm() < 1e-6,
        "{down}"
    );
}

#[test]
fn ik_reaches_300_random_reachable_targets_within_a_millimetre() {
    let model = RobotModel::panda();
    let tcp = model.link_index("panda_hand_tcp").unwrap();
    let mut rng = StdRng::seed_from_u64(4);
    let config = IkConfig::default();
    let mut worst: f64 = 0.0;
    let mut iterations = 0;
    for trial in 0..300 {
        // Reachable by construction: the FK of a configuration around the working posture.
        let mut q_target: ArmConfig =
            std::array::from_fn(|i| PANDA_READY[i] + rng.random_range(-0.6..0.6));
        model.clamp_to_limits(&mut q_target);
        let target = model.link_pose(&q_target, tcp);
        let solution = solve_ik(&model, tcp, &target, &PANDA_READY, &PANDA_READY, &config);
        assert!(
            solution.position_error < 1e-3,
            "trial {trial}: {:.2} mm after {} iterations",
            solution.position_error * 1e3,
            solution.iterations
        );
        for (i, qi) in solution.q.iter().enumerate() {
            let j = model.arm_joint(i);
            assert!(
                *qi >= j.lower && *qi <= j.upper,
                "joint {i} outside its limits"
            );
        }
        worst = worst.max(solution.position_error);
        iterations += solution.iterations;
    }
    println!(
        "worst {:.4} mm, mean {:.1} iterations",
        worst * 1e3,
        iterations as f64 / 300.0
    );
}

#[test]
fn ik_keeps_partial_progress_towards_an_unreachable_target() {
    let model = RobotModel::panda();
    let tcp = model.link_index("panda_hand_tcp").unwrap();
    let start = model.link_pose(&PANDA_READY, tcp);
    let far = Isometry3::from_parts(nalgebra::Translation3::new(2.0, 0.0, 0.5), start.rotation);
    let solution = solve_ik(
        &model,
        tcp,
        &far,
        &PANDA_READY,
        &PANDA_READY,
        &IkConfig::default(),
    );
    assert!(!solution.converged);
    let start_distance = (far.translation.vector - start.translation.vector).norm();
    assert!(
        solution.position_error < start_distance - 0.3,
        "no progress kept: {}",
        solution.position_error
    );
}
