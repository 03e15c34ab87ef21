//! The rasterizer against the exact ray-cast reference, on the Panda and a table scene.

use nalgebra::{Isometry3, Point3, Vector3};
use watchlearn_geometry::{CameraIntrinsics, CameraPose};
use watchlearn_sim::render::{Camera, Frame, Rasterizer, Scene, SceneItem, raycast_depth};
use watchlearn_sim::robot::{PANDA_READY, RobotModel, ShapeKind};

fn panda_on_a_table(q: &[f64; 7]) -> Scene {
    let model = RobotModel::panda();
    let poses = model.link_poses(q, 0.02);
    let mut items = vec![
        SceneItem {
            shape: ShapeKind::Cuboid {
                half_extents: [0.6, 0.6, 0.02],
            },
            pose: Isometry3::translation(0.4, 0.0, -0.02),
            rgb: [0.6, 0.45, 0.3],
            label: 1,
        },
        SceneItem {
            shape: ShapeKind::Cylinder {
                radius: 0.04,
                half_length: 0.05,
            },
            pose: Isometry3::translation(0.5, 0.2, 0.05),
            rgb: [0.2, 0.3, 0.8],
            label: 2,
        },
    ];
    for (link, pose) in model.links.iter().zip(&poses) {
        for shape in &link.shapes {
            items.push(SceneItem {
                shape: shape.kind,
                pose: pose * shape.origin,
                rgb: [shape.rgba[0], shape.rgba[1], shape.rgba[2]],
                label: 10,
            });
        }
    }
    Scene {
        items,
        ..Scene::default()
    }
}

#[test]
fn rasterized_depth_agrees_with_ray_casting_within_a_millimetre() {
    let k = CameraIntrinsics::d435_square(256);
    let cameras = [
        CameraPose::look_at(
            Point3::new(1.6, 0.9, 0.9),
            Point3::new(0.3, 0.0, 0.35),
            Vector3::z(),
        )
        .unwrap(),
        CameraPose::look_at(
            Point3::new(0.4, -1.5, 0.5),
            Point3::new(0.4, 0.0, 0.3),
            Vector3::z(),
        )
        .unwrap(),
    ];
    let mut rasterizer = Rasterizer::new();
    let mut frame = Frame::default();
    for (c, pose) in cameras.iter().enumerate() {
        for q in [PANDA_READY, [0.4, 0.2, -0.3, -1.9, 0.2, 2.2, 0.3]] {
            let scene = panda_on_a_table(&q);
            let camera = Camera {
                intrinsics: k,
                pose: *pose,
            };
            rasterizer.render(&scene, &camera, &mut frame);
            let reference = raycast_depth(&scene, &camera);
            let n = reference.len();
            let agree = frame
                .depth_m
                .iter()
                .zip(&reference)
                .filter(|(a, b)| (**a - **b).abs() <= 1e-3)
                .count();
            let covered = reference.iter().filter(|d| **d > 0.0).count();
            let silhouette = frame
                .depth_m
                .iter()
                .zip(&reference)
                .filter(|(a, b)| (**a == 0.0) != (**b == 0.0))
                .count();
            let both = frame
                .depth_m
                .iter()
                .zip(&reference)
                .filter(|(a, b)| **a > 0.0 && **b > 0.0 && (**a - **b).abs() > 1e-3)
                .count();
            let far = frame
                .depth_m
                .iter()
                .zip(&reference)
                .filter(|(a, b)| **a > 0.0 && **b > 0.0 && (**a - **b).abs() > 2e-2)
                .count();
            println!("disagree: silhouette {silhouette}, both-hit {both} (of which > 2 cm: {far})");
            let fraction = agree as f64 / n as f64;
            println!(
                "camera {c}: {:.3} % of pixels within 1 mm ({covered} covered)",
                fraction * 100.0
            );
            assert!(covered > n / 4, "the scene should fill the view");
            assert!(
                fraction >= 0.995,
                "camera {c}: only {:.3} % within 1 mm",
                fraction * 100.0
            );
        }
    }
}

#[test]
fn near_plane_clipping_keeps_geometry_that_crosses_the_camera_plane() {
    // A floor that extends behind the camera: without clipping it would vanish or smear.
    let k = CameraIntrinsics::d435_square(64);
    let camera = Camera {
        intrinsics: k,
        pose: CameraPose::look_at(
            Point3::new(0.0, 0.0, 0.5),
            Point3::new(1.0, 0.0, 0.0),
            Vector3::z(),
        )
        .unwrap(),
    };
    let scene = Scene {
        items: vec![SceneItem {
            shape: ShapeKind::Cuboid {
                half_extents: [3.0, 3.0, 0.01],
            },
            pose: Isometry3::translation(0.0, 0.0, -0.01),
            rgb: [0.5; 3],
            label: 1,
        }],
        ..Scene::default()
    };
    let mut frame = Frame::default();
    Rasterizer::new().render(&scene, &camera, &mut frame);
    let reference = raycast_depth(&scene, &camera);
    let bottom_row = &frame.depth_m[63 * 64..];
    assert!(
        bottom_row.iter().all(|d| *d > 0.0),
        "floor below the camera must be drawn"
    );
    let agree = frame
        .depth_m
        .iter()
        .zip(&reference)
        .filter(|(a, b)| (**a - **b).abs() <= 1e-3)
        .count();
    assert!(agree as f64 / reference.len() as f64 > 0.99);
}
