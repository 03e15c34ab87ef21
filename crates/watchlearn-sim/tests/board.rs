//! The camera located from the rendered board: ten scenes (both tasks, cameras set up by eye,
//! random scene styles) give every camera's pose within 1 cm and 1° of the truth.

use watchlearn_calibrate::{DEFAULT_BOARD, DetectOptions, detect_tags, locate_camera, pose_error};
use watchlearn_sim::cameras::CameraJitter;
use watchlearn_sim::embodiment::Embodiment;
use watchlearn_sim::env::{Env, EnvConfig};
use watchlearn_sim::task::TaskKind;

#[test]
fn the_board_locates_every_camera_within_a_centimetre_and_a_degree() {
    let mut worst = (0.0f64, 0.0f64);
    let mut rms: Vec<f64> = Vec::new();
    for (scene, task) in (0..10).zip([TaskKind::Place, TaskKind::Pour].into_iter().cycle()) {
        let mut config = EnvConfig {
            task,
            embodiment: Embodiment::Human,
            variety: true,
            ..EnvConfig::default()
        };
        config.cameras.size = 64;
        config.cameras.jitter = CameraJitter {
            enabled: true,
            ..CameraJitter::default()
        };
        let mut env = Env::new(config.clone()).unwrap();
        env.reset(9100 + scene);
        let intrinsics = config.cameras.calibration.intrinsics();
        let truths: Vec<_> = env.cameras().iter().map(|c| c.camera.pose.0).collect();
        for (view, truth) in env.observe_calibration(&DEFAULT_BOARD).iter().zip(truths) {
            let tags = detect_tags(
                &view.rgb,
                view.width,
                view.height,
                &DetectOptions { decimate: 2.0 },
            )
            .unwrap();
            let fix = locate_camera(&DEFAULT_BOARD, &intrinsics, &[tags])
                .unwrap_or_else(|e| panic!("scene {scene}, {}: {e}", view.name.name()));
            let (moved, turned) = pose_error(&fix.camera_to_world, &truth);
            eprintln!(
                "scene {scene} {:?} {}: {} tags, {:.2} px rms, {:.2} mm, {:.3}°",
                task,
                view.name.name(),
                fix.tags.len(),
                fix.rms_px,
                moved * 1000.0,
                turned
            );
            worst = (worst.0.max(moved), worst.1.max(turned));
            rms.push(fix.rms_px);
        }
    }
    eprintln!(
        "worst: {:.2} mm, {:.3}°; rms {:.2}..{:.2} px",
        worst.0 * 1000.0,
        worst.1,
        rms.iter().copied().fold(f64::INFINITY, f64::min),
        rms.iter().copied().fold(0.0, f64::max)
    );
    assert!(worst.0 <= 0.01 && worst.1 <= 1.0, "{worst:?}");
}
