//! Depth-to-colour registration: the depth image re-sampled in the colour camera, so that a
//! keypoint found in the colour image gets its depth at the same pixel.
//!
//! An RGB-D camera such as the RealSense D435 has its depth imager and colour imager a few
//! centimetres apart, with different lenses and resolutions. Each depth pixel is lifted to 3-D with
//! the depth intrinsics, moved into the colour camera by the depth→colour extrinsic and projected
//! with the colour intrinsics. A depth pixel covers an area, so its corners are projected and
//! the colour pixels inside receive its depth (no pin-holes when the colour
//! image is finer than the depth image), and where several depth pixels land on one colour pixel
//! the nearest wins (z-buffer: a foreground hand must not be painted over by the table behind
//! it). This is what librealsense's `rs2::align` does; it is written here because no Rust crate
//! offers it and the product path must not depend on the RealSense SDK.

use nalgebra::{Isometry3, Point3};
use serde::{Deserialize, Serialize};

use crate::CameraIntrinsics;

/// Lens distortion of one stream, as `sensor_msgs/CameraInfo` describes it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
#[serde(tag = "model", rename_all = "snake_case")]
pub enum Distortion {
    /// An ideal pinhole (also what the RealSense SDK reports for most D435 streams).
    #[default]
    None,
    /// OpenCV's `plumb_bob`: radial k1, k2, k3 and tangential p1, p2, in OpenCV's order
    /// `[k1, k2, p1, p2, k3]`.
    BrownConrady { coeffs: [f64; 5] },
}

impl Distortion {
    /// From a CameraInfo `distortion_model` and `D`; all-zero coefficients are no distortion.
    pub fn from_camera_info(model: &str, d: &[f64]) -> Result<Self, String> {
        if d.iter().all(|c| *c == 0.0) {
            return Ok(Self::None);
        }
        match model {
            "plumb_bob" | "brown_conrady" | "rational_polynomial" if d.len() >= 5 => {
                if model == "rational_polynomial" && d[5..].iter().any(|c| *c != 0.0) {
                    return Err(format!(
                        "distortion model '{model}' with non-zero k4..k6 is not supported"
                    ));
                }
                let mut coeffs = [0.0; 5];
                coeffs.copy_from_slice(&d[..5]);
                Ok(Self::BrownConrady { coeffs })
            }
            _ => Err(format!(
                "distortion model '{model}' with {} coefficients is not supported \
                 (plumb_bob with 5 is)",
                d.len()
            )),
        }
    }

    /// Normalised image coordinates (x/z, y/z) → distorted normalised coordinates.
    fn distort(&self, x: f64, y: f64) -> (f64, f64) {
        match *self {
            Self::None => (x, y),
            Self::BrownConrady {
                coeffs: [k1, k2, p1, p2, k3],
            } => {
                let r2 = x * x + y * y;
                let radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
                (
                    x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x),
                    y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y,
                )
            }
        }
    }

    /// Inverse of `distort` by fixed-point iteration (OpenCV's `undistortPoints` scheme); the
    /// D435's distortion is mild, so a few iterations reach well below a thousandth of a pixel.
    fn undistort(&self, xd: f64, yd: f64) -> (f64, f64) {
        if matches!(self, Self::None) {
            return (xd, yd);
        }
        let (mut x, mut y) = (xd, yd);
        for _ in 0..20 {
            let (fx, fy) = self.distort(x, y);
            x += xd - fx;
            y += yd - fy;
        }
        (x, y)
    }
}

/// A camera stream: pinhole intrinsics (pixel centres at +0.5) and lens distortion.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StreamModel {
    pub intrinsics: CameraIntrinsics,
    pub distortion: Distortion,
}

impl StreamModel {
    fn deproject(&self, u: f64, v: f64, z: f64) -> Point3<f64> {
        let k = &self.intrinsics;
        let (x, y) = self
            .distortion
            .undistort((u - k.cx) / k.fx, (v - k.cy) / k.fy);
        Point3::new(x * z, y * z, z)
    }

    fn project(&self, p: &Point3<f64>) -> [f64; 2] {
        let k = &self.intrinsics;
        let (x, y) = self.distortion.distort(p.x / p.z, p.y / p.z);
        [x * k.fx + k.cx, y * k.fy + k.cy]
    }
}

/// Registers `depth` (row-major `width × height` of the depth stream, raw units of
/// `depth_scale_m` metres, 0 = no reading) into the colour camera. Returns the colour-sized
/// depth in millimetres (0 = no reading), the format of episode depth PNGs.
pub fn align_depth_to_color(
    depth: &[u16],
    depth_stream: &StreamModel,
    depth_scale_m: f64,
    color_stream: &StreamModel,
    depth_to_color: &Isometry3<f64>,
) -> Vec<u16> {
    let (dw, dh) = (
        depth_stream.intrinsics.width as usize,
        depth_stream.intrinsics.height as usize,
    );
    let (cw, ch) = (
        color_stream.intrinsics.width as usize,
        color_stream.intrinsics.height as usize,
    );
    assert_eq!(
        depth.len(),
        dw * dh,
        "depth buffer does not match its intrinsics"
    );
    let mut out = vec![0u16; cw * ch];
    let to_color_px = |u: f64, v: f64, z: f64| -> Option<([f64; 2], f64)> {
        let p = depth_to_color * depth_stream.deproject(u, v, z);
        (p.z > 0.0).then(|| (color_stream.project(&p), p.z))
    };
    for v in 0..dh {
        for u in 0..dw {
            let raw = depth[v * dw + u];
            if raw == 0 {
                continue;
            }
            let z = f64::from(raw) * depth_scale_m;
            let Some((_, z_color)) = to_color_px(u as f64 + 0.5, v as f64 + 0.5, z) else {
                continue;
            };
            // The bounding box of the pixel's four projected corners. librealsense projects two
            // opposite corners only, which leaves slivers between neighbours when the cameras
            // are rotated about the optical axis; overlaps instead are resolved by the z-buffer.
            let mut a = [f64::INFINITY; 2];
            let mut b = [f64::NEG_INFINITY; 2];
            let mut behind = false;
            for (du, dv) in [(0.0, 0.0), (1.0, 0.0), (0.0, 1.0), (1.0, 1.0)] {
                match to_color_px(u as f64 + du, v as f64 + dv, z) {
                    Some((c, _)) => {
                        a = [a[0].min(c[0]), a[1].min(c[1])];
                        b = [b[0].max(c[0]), b[1].max(c[1])];
                    }
                    None => behind = true,
                }
            }
            if behind {
                continue;
            }
            let mm = (z_color * 1000.0).round();
            if !(1.0..=f64::from(u16::MAX)).contains(&mm) {
                continue;
            }
            let mm = mm as u16;
            // Colour pixels whose centres lie inside the projected footprint; at least the one
            // under the projected centre, so a coarse colour image still receives every sample.
            let span = |lo: f64, hi: f64, n: usize| -> Option<(usize, usize)> {
                let (lo, hi) = (lo.min(hi), lo.max(hi));
                let first = (lo - 0.5).ceil().max(0.0);
                let last = ((hi - 0.5).floor()).min(n as f64 - 1.0);
                if last >= first {
                    Some((first as usize, last as usize))
                } else {
                    let centre = ((lo + hi) / 2.0).floor();
                    (centre >= 0.0 && centre < n as f64)
                        .then_some((centre as usize, centre as usize))
                }
            };
            let (Some((u0, u1)), Some((v0, v1))) = (span(a[0], b[0], cw), span(a[1], b[1], ch))
            else {
                continue;
            };
            for cv in v0..=v1 {
                for cu in u0..=u1 {
                    let slot = &mut out[cv * cw + cu];
                    if *slot == 0 || mm < *slot {
                        *slot = mm;
                    }
                }
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn undistort_inverts_distort() {
        let d = Distortion::BrownConrady {
            coeffs: [0.12, -0.25, 0.001, -0.0015, 0.08],
        };
        for &(x, y) in &[(0.0, 0.0), (0.3, -0.2), (-0.45, 0.35), (0.1, 0.5)] {
            let (xd, yd) = d.distort(x, y);
            let (xu, yu) = d.undistort(xd, yd);
            assert!((xu - x).abs() < 1e-9 && (yu - y).abs() < 1e-9, "{x},{y}");
        }
    }

    #[test]
    fn zero_coefficients_are_no_distortion_and_unknown_models_are_refused() {
        assert_eq!(
            Distortion::from_camera_info("plumb_bob", &[0.0; 5]).unwrap(),
            Distortion::None
        );
        assert!(Distortion::from_camera_info("equidistant", &[0.1, 0.0, 0.0, 0.0]).is_err());
    }

    #[test]
    fn identical_cameras_copy_depth_in_millimetres() {
        let k = CameraIntrinsics::d435_square(8);
        let stream = StreamModel {
            intrinsics: k,
            distortion: Distortion::None,
        };
        let depth: Vec<u16> = (0..64).map(|i| if i == 9 { 0 } else { 4000 + i }).collect();
        // Raw units of 0.25 mm.
        let out = align_depth_to_color(&depth, &stream, 0.00025, &stream, &Isometry3::identity());
        for (i, (&raw, &mm)) in depth.iter().zip(&out).enumerate() {
            let expected = (f64::from(raw) * 0.25).round() as u16;
            assert_eq!(mm, expected, "pixel {i}");
        }
    }
}
