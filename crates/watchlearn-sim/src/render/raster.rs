//! The z-buffer rasterizer. Per triangle: to camera frame, back-face cull, clip against the
//! near plane, project, then fill pixel centres inside all three edges with perspective-correct
//! depth (1/z interpolates linearly in screen space). Flat Lambert shading per face.

use std::collections::HashMap;

use nalgebra::{Point3, Vector3};

use super::mesh::Mesh;
use super::{Camera, Frame, Scene, to_u8};
use crate::robot::ShapeKind;

/// Closest distance along the optical axis that is drawn, metres.
const NEAR_M: f64 = 0.01;

/// Tessellations are cached per distinct shape, so rendering a frame allocates nothing once
/// every shape has been seen.
#[derive(Debug, Default)]
pub struct Rasterizer {
    meshes: HashMap<[u64; 4], Mesh>,
}

fn shape_key(shape: &ShapeKind) -> [u64; 4] {
    let b = |v: f64| v.to_bits();
    match *shape {
        ShapeKind::Cuboid {
            half_extents: [x, y, z],
        } => [0, b(x), b(y), b(z)],
        ShapeKind::Cylinder {
            radius,
            half_length,
        } => [1, b(radius), b(half_length), 0],
        ShapeKind::Capsule {
            radius,
            half_length,
        } => [2, b(radius), b(half_length), 0],
        ShapeKind::Sphere { radius } => [3, b(radius), 0, 0],
    }
}

#[derive(Clone, Copy)]
struct ScreenVertex {
    x: f32,
    y: f32,
    inv_z: f32,
}

impl Rasterizer {
    pub fn new() -> Self {
        Self::default()
    }

    /// Renders `scene` as seen by `camera` into `frame` (resized to the camera's image).
    pub fn render(&mut self, scene: &Scene, camera: &Camera, frame: &mut Frame) {
        let k = camera.intrinsics;
        let (w, h) = (k.width as usize, k.height as usize);
        frame.reset(w, h, scene.background_rgb);
        let light = Vector3::from(scene.light_direction).normalize();
        let world_to_cam = camera.pose.0.inverse();
        for item in &scene.items {
            let mesh = self
                .meshes
                .entry(shape_key(&item.shape))
                .or_insert_with(|| Mesh::of(&item.shape));
            let to_cam = world_to_cam * item.pose;
            for tri in &mesh.triangles {
                let n_cam = to_cam.rotation * tri.normal;
                let v = tri.vertices.map(|p| to_cam * p);
                // Back-face: the camera (origin) lies behind the triangle's plane.
                if v[0].coords.dot(&n_cam) >= 0.0 {
                    continue;
                }
                let n_world = item.pose.rotation * tri.normal;
                let shade = scene.ambient + scene.diffuse * n_world.dot(&light).max(0.0) as f32;
                let rgb = [
                    to_u8(item.rgb[0] * shade),
                    to_u8(item.rgb[1] * shade),
                    to_u8(item.rgb[2] * shade),
                ];
                let mut clipped = [Point3::origin(); 4];
                let count = clip_near(&v, &mut clipped);
                let project = |p: &Point3<f64>| ScreenVertex {
                    x: (k.fx * p.x / p.z + k.cx) as f32,
                    y: (k.fy * p.y / p.z + k.cy) as f32,
                    inv_z: (1.0 / p.z) as f32,
                };
                if count >= 3 {
                    let s0 = project(&clipped[0]);
                    for i in 1..count - 1 {
                        fill(
                            frame,
                            [s0, project(&clipped[i]), project(&clipped[i + 1])],
                            rgb,
                            item.label,
                        );
                    }
                }
            }
        }
    }
}

/// Sutherland–Hodgman against the plane z = NEAR: a triangle becomes 0, 3 or 4 vertices.
fn clip_near(v: &[Point3<f64>; 3], out: &mut [Point3<f64>; 4]) -> usize {
    let mut n = 0;
    for i in 0..3 {
        let (a, b) = (v[i], v[(i + 1) % 3]);
        let (a_in, b_in) = (a.z >= NEAR_M, b.z >= NEAR_M);
        if a_in {
            out[n] = a;
            n += 1;
        }
        if a_in != b_in {
            let t = (NEAR_M - a.z) / (b.z - a.z);
            out[n] = a + (b - a) * t;
            n += 1;
        }
    }
    n
}

fn edge(a: ScreenVertex, b: ScreenVertex, x: f32, y: f32) -> f32 {
    (b.x - a.x) * (y - a.y) - (b.y - a.y) * (x - a.x)
}

fn fill(frame: &mut Frame, t: [ScreenVertex; 3], rgb: [u8; 3], label: u16) {
    let area = edge(t[0], t[1], t[2].x, t[2].y);
    if area.abs() < 1e-12 {
        return;
    }
    let (w, h) = (frame.width as f32, frame.height as f32);
    let min_x = t.iter().map(|v| v.x).fold(f32::INFINITY, f32::min).max(0.0);
    let max_x = t
        .iter()
        .map(|v| v.x)
        .fold(f32::NEG_INFINITY, f32::max)
        .min(w);
    let min_y = t.iter().map(|v| v.y).fold(f32::INFINITY, f32::min).max(0.0);
    let max_y = t
        .iter()
        .map(|v| v.y)
        .fold(f32::NEG_INFINITY, f32::max)
        .min(h);
    if min_x >= max_x || min_y >= max_y {
        return;
    }
    // Pixel (px, py) has its centre at (px + 0.5, py + 0.5).
    let x0 = (min_x - 0.5).ceil().max(0.0) as usize;
    let x1 = ((max_x - 0.5).floor() as isize).min(frame.width as isize - 1);
    let y0 = (min_y - 0.5).ceil().max(0.0) as usize;
    let y1 = ((max_y - 0.5).floor() as isize).min(frame.height as isize - 1);
    if x1 < x0 as isize || y1 < y0 as isize {
        return;
    }
    let inv_area = 1.0 / area;
    for py in y0..=y1 as usize {
        let y = py as f32 + 0.5;
        let row = py * frame.width;
        for px in x0..=x1 as usize {
            let x = px as f32 + 0.5;
            let b0 = edge(t[1], t[2], x, y) * inv_area;
            let b1 = edge(t[2], t[0], x, y) * inv_area;
            let b2 = edge(t[0], t[1], x, y) * inv_area;
            if b0 < 0.0 || b1 < 0.0 || b2 < 0.0 {
                continue;
            }
            let z = 1.0 / (b0 * t[0].inv_z + b1 * t[1].inv_z + b2 * t[2].inv_z);
            let i = row + px;
            let current = frame.depth_m[i];
            if current == 0.0 || z < current {
                frame.depth_m[i] = z;
                frame.labels[i] = label;
                frame.rgb[3 * i..3 * i + 3].copy_from_slice(&rgb);
            }
        }
    }
}
