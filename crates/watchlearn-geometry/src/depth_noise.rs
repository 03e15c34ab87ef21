//! Depth as an active stereo camera like the RealSense D435 measures it.
//!
//! A stereo camera measures disparity `d = f·b / z`; a sub-pixel matching error `σ_d` becomes
//! a depth error `σ_z = z²·σ_d / (f·b)`, growing with the square of the distance. Depth edges
//! fail to match (holes), readings are quantised to 1 mm, and out-of-range pixels read 0.

use std::sync::OnceLock;

use rand::Rng;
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
        // f32 throughout the per-pixel loop: it runs on every pixel of every frame.
        let (min_z, max_z) = (self.min_depth_m as f32, self.max_depth_m as f32);
        let valid = |z: f32| z >= min_z && z <= max_z; // false for NaN
        let threshold = self.edge_threshold_m as f32;
        // A hole when a uniform u32 falls below p·2³².
        let as_u32 = |p: f64| (p.clamp(0.0, 1.0) * 4_294_967_296.0).min(u32::MAX as f64) as u32;
        let (edge_hole, random_hole) = (
            as_u32(self.edge_hole_probability),
            as_u32(self.random_hole_probability),
        );
        let sigma_per_z2 = (self.disparity_noise_px / (self.focal_px * self.baseline_m)) as f32;
        // A discontinuity is a jump the local slope does not explain: the pixel departs from
        // the mean of two opposite neighbours, or a neighbour has no depth. (A plain neighbour
        // difference would call every grazing-angle floor pixel an edge at low resolutions.)
        let jump = |a: Option<f32>, z: f32, b: Option<f32>| match (a, b) {
            (Some(a), Some(b)) => !valid(a) || !valid(b) || ((a + b) * 0.5 - z).abs() > threshold,
            (Some(n), None) | (None, Some(n)) => !valid(n),
            (None, None) => false,
        };
        let normal = normal_quantiles();
        for y in 0..height {
            for x in 0..width {
                let i = y * width + x;
                let z = depth_m[i];
                if !valid(z) {
                    out[i] = 0;
                    continue;
                }
                if !self.enabled {
                    out[i] = to_mm(f64::from(z));
                    continue;
                }
                let left = (x > 0).then(|| depth_m[i - 1]);
                let right = (x + 1 < width).then(|| depth_m[i + 1]);
                let up = (y > 0).then(|| depth_m[i - width]);
                let down = (y + 1 < height).then(|| depth_m[i + width]);
                let on_edge = jump(left, z, right) || jump(up, z, down);
                let hole = if on_edge { edge_hole } else { random_hole };
                // One draw per pixel: the low half decides a hole, the top 12 bits pick the noise.
                let r = rng.next_u64();
                if (r as u32) < hole {
                    out[i] = 0;
                    continue;
                }
                let noise = normal[(r >> (64 - NORMAL_TABLE_BITS)) as usize];
                let measured = z + noise * sigma_per_z2 * z * z;
                out[i] = if valid(measured) {
                    to_mm(f64::from(measured))
                } else {
                    0
                };
            }
        }
    }
}

const NORMAL_TABLE_BITS: u32 = 12;

/// Standard normal variates by inverse-transform sampling from a table of 4096 quantiles
/// Φ⁻¹((i + ½)/4096): one table lookup per pixel instead of a ziggurat draw, which was a
/// third of the noise model's time. The table spans ±3.7σ; after 1 mm quantisation of a
/// σ of a few mm nothing finer is observable.
fn normal_quantiles() -> &'static [f32; 1 << NORMAL_TABLE_BITS] {
    static TABLE: OnceLock<[f32; 1 << NORMAL_TABLE_BITS]> = OnceLock::new();
    TABLE.get_or_init(|| {
        let n = 1 << NORMAL_TABLE_BITS;
        std::array::from_fn(|i| inverse_normal_cdf((i as f64 + 0.5) / n as f64) as f32)
    })
}

/// Φ⁻¹(p) by Acklam's rational approximation (relative error < 1.2e-9), written here because
/// it is a dozen coefficients and `rand_distr` exposes no quantile function.
fn inverse_normal_cdf(p: f64) -> f64 {
    const A: [f64; 6] = [
        -3.969683028665376e1,
        2.209460984245205e2,
        -2.759285104469687e2,
        1.383_577_518_672_69e2,
        -3.066479806614716e1,
        2.506628277459239,
    ];
    const B: [f64; 5] = [
        -5.447609879822406e1,
        1.615858368580409e2,
        -1.556989798598866e2,
        6.680131188771972e1,
        -1.328068155288572e1,
    ];
    const C: [f64; 6] = [
        -7.784894002430293e-3,
        -3.223964580411365e-1,
        -2.400758277161838,
        -2.549732539343734,
        4.374664141464968,
        2.938163982698783,
    ];
    const D: [f64; 4] = [
        7.784695709041462e-3,
        3.224671290700398e-1,
        2.445134137142996,
        3.754408661907416,
    ];
    let tail = |q: f64| {
        (((((C[0] * q + C[1]) * q + C[2]) * q + C[3]) * q + C[4]) * q + C[5])
            / ((((D[0] * q + D[1]) * q + D[2]) * q + D[3]) * q + 1.0)
    };
    if p < 0.02425 {
        tail((-2.0 * p.ln()).sqrt())
    } else if p > 1.0 - 0.02425 {
        -tail((-2.0 * (1.0 - p).ln()).sqrt())
    } else {
        let q = p - 0.5;
        let r = q * q;
        (((((A[0] * r + A[1]) * r + A[2]) * r + A[3]) * r + A[4]) * r + A[5]) * q
            / (((((B[0] * r + B[1]) * r + B[2]) * r + B[3]) * r + B[4]) * r + 1.0)
    }
}

#[inline]
fn to_mm(z_m: f64) -> u16 {
    // Callers pass valid (positive, finite) depths; adding 0.5 and truncating rounds them
    // without the libm `round` call that showed up in profiles.
    (z_m * 1000.0 + 0.5).clamp(1.0, f64::from(u16::MAX)) as u16
}

#[cfg(test)]
mod tests {
    use rand::SeedableRng;
    use rand::rngs::StdRng;

    use super::*;

    #[test]
    fn quantile_table_is_a_standard_normal() {
        // Known quantiles: Φ⁻¹(0.975) = 1.959964, Φ⁻¹(0.5) = 0, Φ⁻¹(0.001) = −3.090232.
        assert!((inverse_normal_cdf(0.975) - 1.959_963_985).abs() < 1e-8);
        assert!(inverse_normal_cdf(0.5).abs() < 1e-12);
        assert!((inverse_normal_cdf(0.001) + 3.090_232_306).abs() < 1e-8);
        let t = normal_quantiles();
        let n = t.len() as f64;
        let mean = t.iter().map(|&v| f64::from(v)).sum::<f64>() / n;
        let var = t.iter().map(|&v| f64::from(v).powi(2)).sum::<f64>() / n - mean * mean;
        assert!(
            mean.abs() < 1e-6 && (var - 1.0).abs() < 2e-3,
            "{mean} {var}"
        );
    }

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
