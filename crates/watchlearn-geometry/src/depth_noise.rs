//! Depth as an active stereo camera like the RealSense D435 measures it.
//!
//! A stereo camera measures disparity `d = f·b / z`; a sub-pixel matching error `σ_d` becomes
//! a depth error `σ_z = z²·σ_d / (f·b)`, growing with the square of the distance. Depth edges
//! fail to match (holes), readings are quantised to 1 mm, and out-of-range pixels read 0.

use rand::Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DepthNoiseModel {
    /// Off: exact depth, still quantised to 1 mm and range-limited.
    pub enabled: bool,
    /// Focal length of the depth imager, pixels (D435 at 640×480: ≈ 385).
    pub focal_px: f64,
    /// Stereo baseline, metres (D435: 50 mm).
    pub baseline_m: f64,
    /// Sub-pixel disparity noise, pixels (D435: ≈ 0.08).
    pub disparity_noise_px: f64,
    /// Nearest and farthest valid depth, metres; others read 0.
    pub min_depth_m: f64,
    pub max_depth_m: f64,
    /// A pixel is on a depth edge when it departs from the mean of two opposite neighbours by
    /// more than this, metres, or a neighbour has no depth.
    pub edge_threshold_m: f64,
    /// Probability that an edge pixel reads 0 (no stereo match).
    pub edge_hole_probability: f64,
    /// Probability that any other pixel reads 0.
    pub random_hole_probability: f64,
}

impl Default for DepthNoiseModel {
    fn default() -> Self {
        Self {
            enabled: true,
            focal_px: 385.0,
            baseline_m: 0.05,
            disparity_noise_px: 0.08,
            min_depth_m: 0.2,
            max_depth_m: 10.0,
            edge_threshold_m: 0.02,
            edge_hole_probability: 0.6,
            random_hole_probability: 0.002,
        }
    }
}

impl DepthNoiseModel {
    pub fn exact() -> Self {
        Self {
            enabled: false,
            ..Self::default()
        }
    }

    /// Standard deviation of the depth reading at distance `z`, metres.
    pub fn sigma_m(&self, z: f64) -> f64 {
        z * z * self.disparity_noise_px / (self.focal_px * self.baseline_m)
    }

    /// Converts a row-major depth image in metres (0 or non-finite = nothing there) to what the
    /// camera reports, in millimetres, writing into `out` (same length). Deterministic for a
    /// given `rng` state.
    pub fn apply_into(&self, depth_m: &[f32], width: usize, out: &mut [u16], rng: &mut impl Rng) {
        assert_eq!(
            depth_m.len(),
            out.len(),
            "depth and output buffers differ in size"
        );
        let height = depth_m.len().checked_div(width).unwrap_or(0);
        let valid = |z: f64| z.is_finite() && z >= self.min_depth_m && z <= self.max_depth_m;
        for y in 0..height {
            for x in 0..width {
                let i = y * width + x;
                let z = f64::from(depth_m[i]);
                if !valid(z) {
                    out[i] = 0;
                    continue;
                }
                if !self.enabled {
                    out[i] = to_mm(z);
                    continue;
                }
                let at = |nx: i64, ny: i64| {
                    (nx >= 0 && ny >= 0 && nx < width as i64 && ny < height as i64)
                        .then(|| f64::from(depth_m[ny as usize * width + nx as usize]))
                };
                // A discontinuity is a jump the local slope does not explain: the pixel departs
                // from the mean of two opposite neighbours. (A plain neighbour difference would
                // call every grazing-angle floor pixel an edge at low resolutions.)
                let on_edge = [(1, 0), (0, 1)].iter().any(|&(dx, dy)| {
                    let (xi, yi) = (x as i64, y as i64);
                    match (at(xi - dx, yi - dy), at(xi + dx, yi + dy)) {
                        (Some(a), Some(b)) => {
                            !valid(a)
                                || !valid(b)
                                || ((a + b) / 2.0 - z).abs() > self.edge_threshold_m
                        }
                        (Some(n), None) | (None, Some(n)) => !valid(n),
                        (None, None) => false,
                    }
                });
                let hole_p = if on_edge {
                    self.edge_hole_probability
                } else {
                    self.random_hole_probability
                };
                if rng.random::<f64>() < hole_p {
                    out[i] = 0;
                    continue;
                }
                let noise: f64 = StandardNormal.sample(rng);
                let measured = z + noise * self.sigma_m(z);
                out[i] = if valid(measured) { to_mm(measured) } else { 0 };
            }
        }
    }
}

fn to_mm(z_m: f64) -> u16 {
    (z_m * 1000.0).round().clamp(1.0, f64::from(u16::MAX)) as u16
}

#[cfg(test)]
mod tests {
    use rand::SeedableRng;
    use rand::rngs::StdRng;

    use super::*;

    #[test]
    fn depth_noise_grows_with_the_square_of_distance_like_a_d435() {
        let model = DepthNoiseModel {
            edge_hole_probability: 0.0,
            random_hole_probability: 0.0,
            ..Default::default()
        };
        let mut rng = StdRng::seed_from_u64(1);
        let n = 64 * 64;
        let mut out = vec![0u16; n];
        let mut spread = Vec::new();
        for z in [0.5f32, 1.0, 2.0] {
            model.apply_into(&vec![z; n], 64, &mut out, &mut rng);
            let mean = out.iter().map(|&d| f64::from(d)).sum::<f64>() / n as f64;
            let var = out
                .iter()
                .map(|&d| (f64::from(d) - mean).powi(2))
                .sum::<f64>()
                / n as f64;
            assert!(
                (mean - f64::from(z) * 1000.0).abs() < 1.0,
                "unbiased: {mean} at {z}"
            );
            spread.push(var.sqrt());
        }
        // σ(1 m) ≈ 0.08 / (385·0.05) m = 4.2 mm; ×4 per doubling of distance.
        assert!((spread[1] - 4.16).abs() < 0.4, "σ at 1 m = {}", spread[1]);
        assert!((spread[2] / spread[1] - 4.0).abs() < 0.5, "{spread:?}");
    }

    #[test]
    fn edges_get_holes_flat_regions_do_not_and_exact_mode_only_quantises() {
        let (w, h) = (32, 32);
        let depth: Vec<f32> = (0..w * h)
            .map(|i| if i % w < w / 2 { 0.8 } else { 1.5 })
            .collect();
        let mut out = vec![0u16; w * h];
        let model = DepthNoiseModel {
            edge_hole_probability: 1.0,
            random_hole_probability: 0.0,
            ..Default::default()
        };
        model.apply_into(&depth, w, &mut out, &mut StdRng::seed_from_u64(2));
        for y in 0..h {
            assert_eq!(out[y * w + w / 2 - 1], 0, "edge pixel must be a hole");
            assert_eq!(out[y * w + w / 2], 0, "edge pixel must be a hole");
            assert_ne!(out[y * w + 2], 0, "flat pixel must be valid");
        }
        DepthNoiseModel::exact().apply_into(
            &[0.8004, 0.0, 20.0, f32::NAN],
            4,
            &mut out[..4],
            &mut StdRng::seed_from_u64(3),
        );
        assert_eq!(&out[..4], &[800, 0, 0, 0]);
    }
}
