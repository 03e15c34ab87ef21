//! The z-buffer rasterizer. Per triangle: to camera frame, back-face cull, clip against the
//! near plane, project, then fill pixel centres inside all three edges with perspective-correct
//! depth (1/z interpolates linearly in screen space). Flat Lambert shading per face.

use std::collections::HashMap;

use nalgebra::{Point3, Vector3};

use super::mesh::{MAX_SEGMENTS, Mesh, segments_for};
use super::{Camera, Frame, Scene, to_u8};
use crate::robot::ShapeKind;

/// Closest distance along the optical axis that is drawn, metres.
const NEAR_M: f64 = 0.01;

/// Tessellations are cached per distinct shape and level of detail, so rendering a frame
/// allocates nothing once every shape has been seen.
#[derive(Debug, Default)]
pub struct Rasterizer {
    meshes: HashMap<([u64; 4], usize), Mesh>,
    /// Mesh vertices in the camera frame and on screen, reused between items.
    camera_vertices: Vec<Point3<f64>>,
    screen_vertices: Vec<ScreenVertex>,
}

/// Radius of a shape's round parts and of its bounding sphere, metres (None for cuboids).
fn round_radius(shape: &ShapeKind) -> Option<(f64, f64)> {
    match *shape {
        ShapeKind::Cuboid { .. } => None,
        ShapeKind::Cylinder {
            radius,
            half_length,
        }
        | ShapeKind::Capsule {
            radius,
            half_length,
        } => Some((radius, radius + half_length)),
        ShapeKind::Sphere { radius } => Some((radius, radius)),
    }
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

#[derive(Debug, Clone, Copy)]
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
        let focal = k.fx.max(k.fy);
        // Side planes of the view frustum (through the camera centre), inward unit normals.
        let frustum = [
            Vector3::new(k.fx, 0.0, k.cx),
            Vector3::new(-k.fx, 0.0, f64::from(k.width) - k.cx),
            Vector3::new(0.0, k.fy, k.cy),
            Vector3::new(0.0, -k.fy, f64::from(k.height) - k.cy),
        ]
        .map(|n| n.normalize());
        let project = |p: &Point3<f64>| ScreenVertex {
            x: (k.fx * p.x / p.z + k.cx) as f32,
            y: (k.fy * p.y / p.z + k.cy) as f32,
            inv_z: (1.0 / p.z) as f32,
        };
        let light_cam = world_to_cam.rotation * light;
        for item in &scene.items {
            let to_cam = world_to_cam * item.pose;
            let centre = Point3::from(to_cam.translation.vector);
            if let ShapeKind::Sphere { radius } = item.shape
                && centre.z - radius > NEAR_M
            {
                let shading = (scene.ambient, scene.diffuse, light_cam);
                draw_sphere(frame, camera, &centre, radius, item, shading);
                continue;
            }
            // Level of detail: as many segments as the shape's size on screen needs.
            let segments = round_radius(&item.shape).map_or(0, |(r, bound)| {
                // The nearest the shape can come to the camera sets its size on screen.
                let z = centre.z - bound;
                if z <= NEAR_M {
                    MAX_SEGMENTS
                } else {
                    segments_for(focal * r / z)
                }
            });
            let mesh = self
                .meshes
                .entry((shape_key(&item.shape), segments))
                .or_insert_with(|| Mesh::of(&item.shape, segments));
            // Whole items outside the view cost nothing (a bounding-sphere test).
            let radius = mesh.bounding_radius();
            if centre.z + radius < NEAR_M || frustum.iter().any(|n| n.dot(&centre.coords) < -radius)
            {
                continue;
            }
            self.camera_vertices.clear();
            self.screen_vertices.clear();
            for p in &mesh.vertices {
                let c = to_cam * p;
                self.camera_vertices.push(c);
                self.screen_vertices.push(if c.z >= NEAR_M {
                    project(&c)
                } else {
                    ScreenVertex {
                        x: f32::NAN,
                        y: f32::NAN,
                        inv_z: 0.0,
                    }
                });
            }
            // Culling and shading in the item's own frame: no per-face rotation.
            let eye_local = to_cam.inverse_transform_point(&Point3::origin());
            let light_local = item.pose.rotation.inverse_transform_vector(&light);
            for face in &mesh.faces {
                let [i0, i1, i2] = face.indices.map(|i| i as usize);
                // Back-face: the camera lies behind the triangle's plane.
                if (mesh.vertices[i0] - eye_local).dot(&face.normal) >= 0.0 {
                    continue;
                }
                let shade =
                    scene.ambient + scene.diffuse * face.normal.dot(&light_local).max(0.0) as f32;
                let rgb = [
                    to_u8(item.rgb[0] * shade),
                    to_u8(item.rgb[1] * shade),
                    to_u8(item.rgb[2] * shade),
                ];
                let v = [
                    self.camera_vertices[i0],
                    self.camera_vertices[i1],
                    self.camera_vertices[i2],
                ];
                if v.iter().all(|p| p.z >= NEAR_M) {
                    let s = [
                        self.screen_vertices[i0],
                        self.screen_vertices[i1],
                        self.screen_vertices[i2],
                    ];
                    fill(frame, s, rgb, item.label);
                    continue;
                }
                let mut clipped = [Point3::origin(); 4];
                let count = clip_near(&v, &mut clipped);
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
        for d in &mut frame.depth_m {
            if *d > 0.0 {
                *d = 1.0 / *d;
            }
        }
    }
}

/// Spheres are drawn exactly, per pixel, by intersecting each pixel's ray with the sphere
/// (an "impostor"): cheaper than the ~400–2300 triangles a tessellation needs at the accuracy
/// the depth tests demand, and exact in depth and outline. Shading is per-pixel Lambert.
fn draw_sphere(
    frame: &mut Frame,
    camera: &Camera,
    centre: &Point3<f64>,
    radius: f64,
    item: &super::SceneItem,
    (ambient, diffuse, light_cam): (f32, f32, Vector3<f64>),
) {
    let k = camera.intrinsics;
    let (c, r) = (centre.coords, radius);
    // Conservative screen bounds: each side divided by the depth that makes it widest.
    let bound = |lo: f64, hi: f64, f: f64, principal: f64| {
        let near = c.z - r;
        let far = c.z + r;
        let a = if lo < 0.0 { lo / near } else { lo / far };
        let b = if hi > 0.0 { hi / near } else { hi / far };
        (f * a + principal, f * b + principal)
    };
    let (u0, u1) = bound(c.x - r, c.x + r, k.fx, k.cx);
    let (v0, v1) = bound(c.y - r, c.y + r, k.fy, k.cy);
    let (w, h) = (frame.width as isize, frame.height as isize);
    let x0 = ((u0 - 0.5).ceil() as isize).max(0);
    let x1 = ((u1 - 0.5).floor() as isize).min(w - 1);
    let y0 = ((v0 - 0.5).ceil() as isize).max(0);
    let y1 = ((v1 - 0.5).floor() as isize).min(h - 1);
    let cc = c.dot(&c) - r * r;
    for py in y0..=y1 {
        let dy = (py as f64 + 0.5 - k.cy) / k.fy;
        for px in x0..=x1 {
            let d = Vector3::new((px as f64 + 0.5 - k.cx) / k.fx, dy, 1.0);
            let (dd, dc) = (d.dot(&d), d.dot(&c));
            let disc = dc * dc - dd * cc;
            if disc < 0.0 {
                continue;
            }
            // Nearest intersection; with d.z = 1 the ray parameter is the depth.
            let z = (dc - disc.sqrt()) / dd;
            let i = py as usize * frame.width + px as usize;
            let inv_z = (1.0 / z) as f32;
            if inv_z > frame.depth_m[i] {
                let normal = (d * z - c) / r;
                let shade = ambient + diffuse * normal.dot(&light_cam).max(0.0) as f32;
                frame.depth_m[i] = inv_z;
                frame.labels[i] = item.label;
                let rgb = item.rgb.map(|v| to_u8(v * shade));
                frame.rgb[3 * i..3 * i + 3].copy_from_slice(&rgb);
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

/// `f32::floor` and `ceil` are libm calls on baseline x86-64 (no SSE4.1 `roundss`), and they
/// showed in profiles of the span loop; these are exact for |x| < 2³¹, which screen spans are.
fn floor(x: f32) -> f32 {
    let t = x as i32 as f32;
    if t > x { t - 1.0 } else { t }
}

fn ceil(x: f32) -> f32 {
    let t = x as i32 as f32;
    if t < x { t + 1.0 } else { t }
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
    let min_x = t[0].x.min(t[1].x).min(t[2].x).max(0.0);
    let max_x = t[0].x.max(t[1].x).max(t[2].x).min(w);
    let min_y = t[0].y.min(t[1].y).min(t[2].y).max(0.0);
    let max_y = t[0].y.max(t[1].y).max(t[2].y).min(h);
    if min_x >= max_x || min_y >= max_y {
        return;
    }
    // Pixel (px, py) has its centre at (px + 0.5, py + 0.5).
    let x0 = ceil(min_x - 0.5).max(0.0) as usize;
    let x1 = (floor(max_x - 0.5) as isize).min(frame.width as isize - 1);
    let y0 = ceil(min_y - 0.5).max(0.0) as usize;
    let y1 = (floor(max_y - 0.5) as isize).min(frame.height as isize - 1);
    if x1 < x0 as isize || y1 < y0 as isize {
        return;
    }
    let inv_area = 1.0 / area;
    // Barycentrics b_i = c_i + s_i·x are affine along a row; so is 1/z. Each row's covered span
    // is solved from b_i ≥ 0 directly, so the inner loop only visits covered pixels.
    let slope = [
        -(t[2].y - t[1].y) * inv_area,
        -(t[0].y - t[2].y) * inv_area,
        -(t[1].y - t[0].y) * inv_area,
    ];
    let inv_z_slope = slope[0] * t[0].inv_z + slope[1] * t[1].inv_z + slope[2] * t[2].inv_z;
    for py in y0..=y1 as usize {
        let y = py as f32 + 0.5;
        let at_zero = [
            edge(t[1], t[2], 0.0, y) * inv_area,
            edge(t[2], t[0], 0.0, y) * inv_area,
            edge(t[0], t[1], 0.0, y) * inv_area,
        ];
        let (mut lo, mut hi) = (x0 as f32, x1 as f32);
        for i in 0..3 {
            let (c, s) = (at_zero[i], slope[i]);
            if s > 0.0 {
                lo = lo.max(ceil(-c / s - 0.5));
            } else if s < 0.0 {
                hi = hi.min(floor(-c / s - 0.5));
            } else if c < 0.0 {
                hi = -1.0;
            }
        }
        if hi < lo {
            continue;
        }
        let inv_z_at_zero =
            at_zero[0] * t[0].inv_z + at_zero[1] * t[1].inv_z + at_zero[2] * t[2].inv_z;
        let row = py * frame.width;
        for px in lo as usize..=hi as usize {
            let inv_z = inv_z_at_zero + inv_z_slope * (px as f32 + 0.5);
            let i = row + px;
            // `depth_m` holds 1/z while rendering (0 = nothing yet; larger = nearer).
            if inv_z > frame.depth_m[i] {
                frame.depth_m[i] = inv_z;
                frame.labels[i] = label;
                frame.rgb[3 * i..3 * i + 3].copy_from_slice(&rgb);
            }
        }
    }
}
