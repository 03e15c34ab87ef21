//! Reference renderer: one exact ray cast per pixel against the true (untessellated) shapes,
//! with parry's ray queries. Slow; it exists to check the rasterizer.

use parry3d::query::{Ray, RayCast};
use parry3d::shape::{Ball, Capsule, Cuboid, Cylinder};
use rapier3d::parry as parry3d;

use super::{Camera, Scene};
use crate::convert::{to_pose, to_vector};
use crate::robot::ShapeKind;

/// Depth along the optical axis per pixel (0 = nothing hit), row-major.
pub fn raycast_depth(scene: &Scene, camera: &Camera) -> Vec<f32> {
    let k = camera.intrinsics;
    let (w, h) = (k.width as usize, k.height as usize);
    let origin = to_vector(&camera.pose.0.translation.vector);
    // parry cylinders and capsules run along y; ours along z.
    let z_to_y =
        nalgebra::Isometry3::rotation(nalgebra::Vector3::x() * std::f64::consts::FRAC_PI_2);
    let shapes: Vec<(Box<dyn RayCast>, parry3d::math::Pose)> = scene
        .items
        .iter()
        .map(|item| {
            let (shape, pose): (Box<dyn RayCast>, _) = match item.shape {
                ShapeKind::Cuboid {
                    half_extents: [x, y, z],
                } => (
                    Box::new(Cuboid::new(parry3d::math::Vector::new(
                        x as f32, y as f32, z as f32,
                    ))),
                    item.pose,
                ),
                ShapeKind::Sphere { radius } => (Box::new(Ball::new(radius as f32)), item.pose),
                ShapeKind::Cylinder {
                    radius,
                    half_length,
                } => (
                    Box::new(Cylinder::new(half_length as f32, radius as f32)),
                    item.pose * z_to_y,
                ),
                ShapeKind::Capsule {
                    radius,
                    half_length,
                } => (
                    Box::new(Capsule::new_y(half_length as f32, radius as f32)),
                    item.pose * z_to_y,
                ),
            };
            (shape, to_pose(&pose))
        })
        .collect();
    let mut depth = vec![0.0f32; w * h];
    for py in 0..h {
        for px in 0..w {
            let ray_cam = k.ray(px as f64 + 0.5, py as f64 + 0.5);
            let dir_world = camera.pose.0.rotation * ray_cam;
            let ray = Ray::new(origin, to_vector(&dir_world));
            let hit = shapes
                .iter()
                .filter_map(|(shape, pose)| shape.cast_ray(pose, &ray, 100.0, true))
                .fold(f32::INFINITY, f32::min);
            if hit.is_finite() {
                depth[py * w + px] = hit * ray_cam.z as f32;
            }
        }
    }
    depth
}
