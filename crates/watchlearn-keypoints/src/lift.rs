//! From a 2D keypoint to camera-frame 3D (paper Eq. 6): depth at the keypoint from a robust
//! window of the depth image, then back-projection with the intrinsics.

use serde::{Deserialize, Serialize};
use watchlearn_geometry::CameraIntrinsics;

/// How depth is read around a keypoint.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DepthWindow {
    /// Half side of the square window, pixels (3 → 7×7), for a 256-pixel-wide image.
    pub radius_px: usize,
    /// Scale the window with the image's scale (radius_px × fy / 328, at least 1: 328 px is
    /// the focal length of a 256-px D435-like square frame, so square simulator frames scale
    /// with their width): at 64² a 7×7 window is wider than a fingertip, and the fingertips'
    /// 3D error doubled with it.
    pub scale_with_image: bool,
    /// Fewer valid readings than this: no depth.
    pub min_valid: usize,
    /// A jump larger than this between sorted readings separates the near surface (the hand)
    /// from what lies behind it, metres.
    pub edge_gap_m: f64,
}

impl Default for DepthWindow {
    fn default() -> Self {
        Self {
            radius_px: 3,
            scale_with_image: true,
            min_valid: 3,
            edge_gap_m: 0.02,
        }
    }
}

/// Depth at pixel (u, v) in metres: the median of the valid readings (non-zero) of the window's
/// nearest surface. Keypoints sit on the hand, in front of the table, so at a depth edge the
/// window's far readings belong to the background and are dropped; holes (0) are skipped.
/// `None` when too few readings remain.
pub fn robust_depth_m(
    depth_mm: &[u16],
    width: usize,
    height: usize,
    focal_px: f64,
    uv: [f64; 2],
    window: &DepthWindow,
) -> Option<f64> {
    if !(uv[0].is_finite() && uv[1].is_finite()) {
        return None;
    }
    let (cx, cy) = (uv[0].floor() as i64, uv[1].floor() as i64);
    let r = if window.scale_with_image {
        (window.radius_px as f64 * focal_px / CameraIntrinsics::d435_square(256).fy)
            .round()
            .max(1.0) as i64
    } else {
        window.radius_px as i64
    };
    let mut values: Vec<u16> = Vec::with_capacity((2 * r as usize + 1).pow(2));
    for y in (cy - r).max(0)..=(cy + r).min(height as i64 - 1) {
        for x in (cx - r).max(0)..=(cx + r).min(width as i64 - 1) {
            let d = depth_mm[y as usize * width + x as usize];
            if d > 0 {
                values.push(d);
            }
        }
    }
    values.sort_unstable();
    let gap_mm = (window.edge_gap_m * 1000.0).max(1.0);
    let near = values
        .windows(2)
        .position(|w| f64::from(w[1] - w[0]) > gap_mm)
        .map_or(values.len(), |i| i + 1);
    let cluster = if near >= window.min_valid {
        &values[..near]
    } else {
        &values[..]
    };
    if cluster.len() < window.min_valid.max(1) {
        return None;
    }
    let mid = cluster.len() / 2;
    let median = if cluster.len() % 2 == 1 {
        f64::from(cluster[mid])
    } else {
        (f64::from(cluster[mid - 1]) + f64::from(cluster[mid])) / 2.0
    };
    Some(median / 1000.0)
}

/// Camera-frame 3D point of pixel (u, v) at depth z (Eq. 6).
pub fn lift(intrinsics: &CameraIntrinsics, uv: [f64; 2], z_m: f64) -> [f64; 3] {
    let p = intrinsics.back_project(uv[0], uv[1], z_m);
    [p.x, p.y, p.z]
}

#[cfg(test)]
mod tests {
    use nalgebra::Point3;

    use super::*;

    #[test]
    fn project_then_lift_round_trips() {
        let k = CameraIntrinsics::d435_square(256);
        for p in [[0.1, -0.05, 0.8], [-0.2, 0.15, 1.3], [0.0, 0.0, 0.25]] {
            let uv = k.project(&Point3::from(p)).unwrap();
            let q = lift(&k, uv, p[2]);
            let err = (0..3).map(|i| (q[i] - p[i]).abs()).fold(0.0, f64::max);
            assert!(err < 1e-6, "{p:?} → {q:?}");
        }
    }

    #[test]
    fn robust_depth_ignores_holes_and_the_background_behind_an_edge() {
        let (w, h) = (9, 9);
        // Left half: the hand at 600 mm (with holes); right half: the table at 900 mm.
        let depth: Vec<u16> = (0..w * h)
            .map(|i| {
                let (x, y) = (i % w, i / w);
                if x < 5 {
                    if (x + y) % 4 == 0 {
                        0
                    } else {
                        600 + (y as u16 % 3)
                    }
                } else {
                    900
                }
            })
            .collect();
        let fixed = DepthWindow {
            scale_with_image: false,
            ..Default::default()
        };
        let z = robust_depth_m(&depth, w, h, 9.0, [4.9, 4.5], &fixed).unwrap();
        assert!((z - 0.601).abs() < 0.0015, "{z}");
        let none = robust_depth_m(
            &vec![0; w * h],
            w,
            h,
            9.0,
            [4.0, 4.0],
            &DepthWindow::default(),
        );
        assert_eq!(none, None);
        assert_eq!(
            robust_depth_m(&depth, w, h, 9.0, [f64::NAN, 1.0], &DepthWindow::default()),
            None
        );
    }
}
