//! Tessellation of the URDF primitives into triangles with outward face normals.

use std::f64::consts::PI;

use nalgebra::{Point3, Vector3};

use crate::robot::ShapeKind;

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Triangle {
    pub vertices: [Point3<f64>; 3],
    /// Outward unit normal, for flat Lambert shading.
    pub normal: Vector3<f64>,
}

/// A triangle of an indexed mesh.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Face {
    pub indices: [u32; 3],
    pub normal: Vector3<f64>,
}

#[derive(Debug, Clone, PartialEq, Default)]
pub struct Mesh {
    pub triangles: Vec<Triangle>,
    /// The same surface indexed: each shared vertex once, so a renderer transforms ~6× fewer.
    pub vertices: Vec<Point3<f64>>,
    pub faces: Vec<Face>,
    segments: usize,
    radius: f64,
}

/// Most segments around a cylinder or sphere: the chord of 48 segments deviates from the circle
/// by r·(1 − cos(π/48)) ≈ 0.2 % of the radius (0.13 mm on the Panda's 6 cm links). With 32,
/// grazing views of the links put the rasterizer's depth > 1 mm off the exact shape on 0.5 % of
/// pixels. Small shapes far away need far fewer (see `segments_for`).
pub const MAX_SEGMENTS: usize = 48;
const MIN_SEGMENTS: usize = 8;
/// Largest distance between the true outline and the tessellated one, pixels.
const MAX_CHORD_ERROR_PX: f64 = 0.05;

/// Segments needed for a circle of `radius_px` pixels to stay within `MAX_CHORD_ERROR_PX` of
/// its true outline: n = π / acos(1 − e/r), rounded up to a multiple of 4 (fewer cached meshes).
pub fn segments_for(radius_px: f64) -> usize {
    // Also catches NaN.
    if radius_px.is_nan() || radius_px <= MAX_CHORD_ERROR_PX {
        return MIN_SEGMENTS;
    }
    let n = (PI / (1.0 - MAX_CHORD_ERROR_PX / radius_px).acos()).ceil() as usize;
    n.div_ceil(4)
        .saturating_mul(4)
        .clamp(MIN_SEGMENTS, MAX_SEGMENTS)
}

impl Mesh {
    /// The shape with `segments` around its round parts (cuboids ignore it).
    pub fn of(shape: &ShapeKind, segments: usize) -> Self {
        let mut mesh = Mesh {
            segments: segments.clamp(MIN_SEGMENTS, MAX_SEGMENTS),
            ..Mesh::default()
        };
        match *shape {
            ShapeKind::Cuboid {
                half_extents: [x, y, z],
            } => mesh.cuboid(x, y, z),
            ShapeKind::Cylinder {
                radius,
                half_length,
            } => mesh.cylinder(radius, half_length),
            ShapeKind::Sphere { radius } => mesh.sphere_cap(radius, 0.0, 0.0, PI),
            ShapeKind::Capsule {
                radius,
                half_length,
            } => {
                mesh.cylinder_side(radius, half_length);
                mesh.sphere_cap(radius, half_length, 0.0, PI / 2.0);
                mesh.sphere_cap(radius, -half_length, PI / 2.0, PI);
            }
        }
        mesh.index();
        mesh
    }

    /// Distance of the farthest vertex from the shape's origin.
    pub fn bounding_radius(&self) -> f64 {
        self.radius
    }

    /// Builds `vertices` and `faces` from `triangles`, merging bit-identical vertices (the
    /// generators compute shared corners with the same expression, so they are identical).
    fn index(&mut self) {
        let mut seen = std::collections::HashMap::new();
        for t in &self.triangles {
            let indices = t.vertices.map(|p| {
                let key = [p.x.to_bits(), p.y.to_bits(), p.z.to_bits()];
                *seen.entry(key).or_insert_with(|| {
                    self.vertices.push(p);
                    (self.vertices.len() - 1) as u32
                })
            });
            self.faces.push(Face {
                indices,
                normal: t.normal,
            });
        }
        self.radius = self
            .vertices
            .iter()
            .map(|p| p.coords.norm())
            .fold(0.0, f64::max);
    }

    fn push(&mut self, a: Point3<f64>, b: Point3<f64>, c: Point3<f64>, outward_hint: Vector3<f64>) {
        let n = (b - a).cross(&(c - a));
        if n.norm() < 1e-15 {
            return;
        }
        let mut normal = n.normalize();
        let mut vertices = [a, b, c];
        if normal.dot(&outward_hint) < 0.0 {
            normal = -normal;
            vertices.swap(1, 2);
        }
        self.triangles.push(Triangle { vertices, normal });
    }

    fn cuboid(&mut self, x: f64, y: f64, z: f64) {
        let h = [x, y, z];
        for axis in 0..3 {
            for sign in [-1.0, 1.0] {
                let (u, v) = ((axis + 1) % 3, (axis + 2) % 3);
                let corner = |su: f64, sv: f64| {
                    let mut p = [0.0; 3];
                    p[axis] = sign * h[axis];
                    p[u] = su * h[u];
                    p[v] = sv * h[v];
                    Point3::from(p)
                };
                let mut n = [0.0; 3];
                n[axis] = sign;
                let n = Vector3::from(n);
                let (a, b, c, d) = (
                    corner(-1.0, -1.0),
                    corner(1.0, -1.0),
                    corner(1.0, 1.0),
                    corner(-1.0, 1.0),
                );
                self.push(a, b, c, n);
                self.push(a, c, d, n);
            }
        }
    }

    fn ring(&self, radius: f64, z: f64, i: usize) -> Point3<f64> {
        let a = 2.0 * PI * i as f64 / self.segments as f64;
        Point3::new(radius * a.cos(), radius * a.sin(), z)
    }

    fn cylinder_side(&mut self, r: f64, h: f64) {
        for i in 0..self.segments {
            let (a0, a1) = (self.ring(r, -h, i), self.ring(r, -h, i + 1));
            let (b0, b1) = (self.ring(r, h, i), self.ring(r, h, i + 1));
            let mid = 2.0 * PI * (i as f64 + 0.5) / self.segments as f64;
            let out = Vector3::new(mid.cos(), mid.sin(), 0.0);
            self.push(a0, a1, b1, out);
            self.push(a0, b1, b0, out);
        }
    }

    fn cylinder(&mut self, r: f64, h: f64) {
        self.cylinder_side(r, h);
        for (z, n) in [(h, Vector3::z()), (-h, -Vector3::z())] {
            let centre = Point3::new(0.0, 0.0, z);
            for i in 0..self.segments {
                self.push(centre, self.ring(r, z, i), self.ring(r, z, i + 1), n);
            }
        }
    }

    /// Sphere (part) of radius `r` centred at height `z0`, polar angles `theta0..theta1`
    /// measured from +z.
    fn sphere_cap(&mut self, r: f64, z0: f64, theta0: f64, theta1: f64) {
        let segments = self.segments;
        let rings = (segments / 2).max(2) / if theta1 - theta0 < PI - 1e-9 { 2 } else { 1 };
        let point = |ring: usize, seg: usize| {
            let theta = theta0 + (theta1 - theta0) * ring as f64 / rings as f64;
            let phi = 2.0 * PI * seg as f64 / segments as f64;
            Point3::new(
                r * theta.sin() * phi.cos(),
                r * theta.sin() * phi.sin(),
                z0 + r * theta.cos(),
            )
        };
        let centre = Point3::new(0.0, 0.0, z0);
        for ring in 0..rings {
            for seg in 0..segments {
                let (a, b) = (point(ring, seg), point(ring, seg + 1));
                let (c, d) = (point(ring + 1, seg), point(ring + 1, seg + 1));
                let out =
                    ((a.coords + b.coords + c.coords + d.coords) / 4.0 - centre.coords).normalize();
                self.push(a, c, d, out);
                self.push(a, d, b, out);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Signed volume by the divergence theorem: positive and close to the true volume only if
    /// the mesh is closed and every normal points outward.
    fn volume(mesh: &Mesh) -> f64 {
        mesh.triangles
            .iter()
            .map(|t| {
                t.vertices[0]
                    .coords
                    .dot(&t.vertices[1].coords.cross(&t.vertices[2].coords))
                    / 6.0
            })
            .sum()
    }

    #[test]
    fn tessellations_are_closed_outward_and_close_to_the_true_volume() {
        let r = 0.05;
        for (shape, exact) in [
            (
                ShapeKind::Cuboid {
                    half_extents: [0.1, 0.2, 0.3],
                },
                0.2 * 0.4 * 0.6,
            ),
            (
                ShapeKind::Cylinder {
                    radius: r,
                    half_length: 0.1,
                },
                PI * r * r * 0.2,
            ),
            (ShapeKind::Sphere { radius: r }, 4.0 / 3.0 * PI * r.powi(3)),
            (
                ShapeKind::Capsule {
                    radius: r,
                    half_length: 0.1,
                },
                PI * r * r * 0.2 + 4.0 / 3.0 * PI * r.powi(3),
            ),
        ] {
            let v = volume(&Mesh::of(&shape, MAX_SEGMENTS));
            assert!(
                v > 0.0 && (v - exact).abs() / exact < 0.03,
                "{shape:?}: {v} vs {exact}"
            );
        }
    }
}
