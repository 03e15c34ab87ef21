//! Temporal smoothing of a tracked motion before it is differenced into actions (paper Eq. 7
//! differences a track; ours is noisy frame to frame).
//!
//! A 64² keypoint model and a D435-like depth reading put 3–7 mm of independent noise on every
//! frame's grasp point — mostly along the camera's optical axis — while a person's hand moves
//! 1–10 mm per frame at 20 Hz: differencing the raw track gives actions that are mostly noise
//! (pouring's validation demonstrations: the x step's error 9.4 mm against a true step spread of
//! 1 mm). Each axis of the grasp point and the roll is therefore smoothed with a
//! Rauch–Tung–Striebel smoother (`adskalman`) under a constant-velocity model whose
//! acceleration is white noise, before it is differenced. The smoother uses the whole
//! demonstration (it is offline), so it has no lag.
//!
//! Owns the smoothing of sequences; knows nothing of keypoints, cameras or episodes.

use adskalman::{
    KalmanFilterNoControl, ObservationModel, StateAndCovariance, TransitionModelLinearNoControl,
};
use nalgebra::{Matrix1, Matrix1x2, Matrix2, Matrix2x1, U1, U2, Vector1, Vector2};
use serde::{Deserialize, Serialize};

/// How a track is smoothed.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SmootherMethod {
    /// Constant-velocity Rauch–Tung–Striebel smoother per axis.
    #[default]
    Rts,
    /// Actions are differences of the raw track.
    None,
}

impl SmootherMethod {
    /// The name in config files: `rts` or `none`.
    pub fn name(self) -> &'static str {
        match self {
            Self::Rts => "rts",
            Self::None => "none",
        }
    }
}

/// The `[keypoints.actions.smoother]` config. Only the ratio of acceleration to measurement
/// noise sets how much is smoothed; the defaults were chosen on pouring's validation
/// demonstrations (docs/evaluation.md; `docs/architecture.md` has the sweep).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SmootherConfig {
    pub method: SmootherMethod,
    /// Standard deviation of one frame's grasp-point error, m.
    pub position_noise_m: f64,
    /// Standard deviation of the hand's acceleration, m/s² (white, per frame).
    pub position_acceleration_m_s2: f64,
    /// Standard deviation of one frame's roll error, rad.
    pub rotation_noise_rad: f64,
    /// Standard deviation of the roll's angular acceleration, rad/s².
    pub rotation_acceleration_rad_s2: f64,
}

impl Default for SmootherConfig {
    fn default() -> Self {
        Self {
            method: SmootherMethod::Rts,
            position_noise_m: 0.01,
            position_acceleration_m_s2: 0.6,
            rotation_noise_rad: 0.1,
            rotation_acceleration_rad_s2: 3.0,
        }
    }
}

/// Why a sequence could not be smoothed.
#[derive(Debug, thiserror::Error)]
pub enum SmoothError {
    #[error("smoother settings must be positive and finite: {0}")]
    Settings(String),
    #[error("a tracked value is not finite (frame {0})")]
    NotFinite(usize),
    #[error("the Kalman smoother failed: {0:?}")]
    Kalman(adskalman::Error),
}

/// x_{t+1} = x_t + v_t dt, v_{t+1} = v_t + a dt, with a ~ N(0, σ_a²) held over each step (the
/// discrete white-noise acceleration model).
struct ConstantVelocity {
    f: Matrix2<f64>,
    ft: Matrix2<f64>,
    q: Matrix2<f64>,
}

impl ConstantVelocity {
    fn new(dt: f64, acceleration_std: f64) -> Self {
        let f = Matrix2::new(1.0, dt, 0.0, 1.0);
        let g = Vector2::new(dt * dt / 2.0, dt);
        let q = g * g.transpose() * acceleration_std.powi(2);
        Self {
            f,
            ft: f.transpose(),
            q,
        }
    }
}

impl TransitionModelLinearNoControl<f64, U2> for ConstantVelocity {
    fn F(&self) -> &Matrix2<f64> {
        &self.f
    }
    fn FT(&self) -> &Matrix2<f64> {
        &self.ft
    }
    fn Q(&self) -> &Matrix2<f64> {
        &self.q
    }
}

/// The track measures the position only.
struct PositionOnly {
    h: Matrix1x2<f64>,
    ht: Matrix2x1<f64>,
    r: Matrix1<f64>,
}

impl ObservationModel<f64, U2, U1> for PositionOnly {
    fn H(&self) -> &Matrix1x2<f64> {
        &self.h
    }
    fn HT(&self) -> &Matrix2x1<f64> {
        &self.ht
    }
    fn R(&self) -> &Matrix1<f64> {
        &self.r
    }
}

/// The smoothed positions of one axis sampled every `dt` seconds.
pub fn smooth_series(
    series: &[f64],
    measurement_std: f64,
    acceleration_std: f64,
    dt: f64,
) -> Result<Vec<f64>, SmoothError> {
    for (name, v) in [
        ("measurement noise", measurement_std),
        ("acceleration", acceleration_std),
        ("frame interval", dt),
    ] {
        if !(v.is_finite() && v > 0.0) {
            return Err(SmoothError::Settings(format!("{name} = {v}")));
        }
    }
    if let Some(t) = series.iter().position(|v| !v.is_finite()) {
        return Err(SmoothError::NotFinite(t));
    }
    if series.len() < 2 {
        return Ok(series.to_vec());
    }
    let motion = ConstantVelocity::new(dt, acceleration_std);
    let h = Matrix1x2::new(1.0, 0.0);
    let observation = PositionOnly {
        h,
        ht: h.transpose(),
        r: Matrix1::new(measurement_std.powi(2)),
    };
    // The filter predicts before its first update; start one step before the first frame, at
    // rest, with a covariance wide enough (1 m, 10 m/s) that the data, not the start, decide.
    let start = StateAndCovariance::new(
        motion.f.try_inverse().expect("F is unit upper triangular") * Vector2::new(series[0], 0.0),
        Matrix2::new(1.0, 0.0, 0.0, 100.0),
    );
    let observations: Vec<Vector1<f64>> = series.iter().map(|&v| Vector1::new(v)).collect();
    let smoothed = KalmanFilterNoControl::new(&motion, &observation)
        .smooth(&start, &observations)
        .map_err(SmoothError::Kalman)?;
    Ok(smoothed.iter().map(|s| s.state()[0]).collect())
}

/// Smooths the motion that `actions` (per-step differences, three position columns then,
/// optionally, one rotation column) integrate to, and differences it again. `dt` is the frame
/// interval, s. With [`SmootherMethod::None`] the actions come back unchanged.
pub fn smooth_actions(
    actions: &[Vec<f64>],
    config: &SmootherConfig,
    dt: f64,
) -> Result<Vec<Vec<f64>>, SmoothError> {
    if config.method == SmootherMethod::None || actions.is_empty() {
        return Ok(actions.to_vec());
    }
    let columns = actions[0].len();
    let mut out = vec![vec![0.0; columns]; actions.len()];
    for c in 0..columns {
        let (noise, acceleration) = if c < 3 {
            (config.position_noise_m, config.position_acceleration_m_s2)
        } else {
            (
                config.rotation_noise_rad,
                config.rotation_acceleration_rad_s2,
            )
        };
        let mut track = Vec::with_capacity(actions.len() + 1);
        track.push(0.0);
        for a in actions {
            track.push(track[track.len() - 1] + a[c]);
        }
        let smoothed = smooth_series(&track, noise, acceleration, dt)?;
        for (t, row) in out.iter_mut().enumerate() {
            row[c] = smoothed[t + 1] - smoothed[t];
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    fn noisy(truth: &[f64], std: f64, seed: u64) -> Vec<f64> {
        let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
        let normal = rand_distr::Normal::new(0.0, std).unwrap();
        truth.iter().map(|v| v + rng.sample(normal)).collect()
    }

    fn rms(a: &[f64], b: &[f64]) -> f64 {
        (a.iter().zip(b).map(|(x, y)| (x - y).powi(2)).sum::<f64>() / a.len() as f64).sqrt()
    }

    fn steps(x: &[f64]) -> Vec<f64> {
        x.windows(2).map(|w| w[1] - w[0]).collect()
    }

    /// A hand that accelerates, cruises and stops (a minimum-jerk reach of 25 cm in 4 s).
    fn reach(frames: usize, dt: f64) -> Vec<f64> {
        let duration = (frames - 1) as f64 * dt;
        (0..frames)
            .map(|i| {
                let s = i as f64 * dt / duration;
                0.25 * (10.0 * s.powi(3) - 15.0 * s.powi(4) + 6.0 * s.powi(5))
            })
            .collect()
    }

    #[test]
    fn a_straight_line_passes_through_unchanged() {
        let line: Vec<f64> = (0..50).map(|i| 0.3 + 0.004 * i as f64).collect();
        let smoothed = smooth_series(&line, 0.01, 0.6, 0.05).unwrap();
        // Only the start's weak prior (at rest) bends it, by well under a micrometre.
        assert!(rms(&smoothed, &line) < 1e-6, "{}", rms(&smoothed, &line));
    }

    #[test]
    fn smoothing_cuts_the_step_error_of_a_noisy_reach() {
        let dt = 0.05;
        let truth = reach(81, dt);
        for seed in 0..3 {
            let measured = noisy(&truth, 0.007, seed);
            let smoothed = smooth_series(&measured, 0.01, 0.6, dt).unwrap();
            let (raw, smooth) = (
                rms(&steps(&measured), &steps(&truth)),
                rms(&steps(&smoothed), &steps(&truth)),
            );
            // White noise of σ on positions is √2 σ on steps; the smoother must remove most.
            assert!(raw > 0.008, "seed {seed}: raw step error {raw}");
            assert!(smooth < raw / 4.0, "seed {seed}: {smooth} vs {raw}");
            // The reach's length survives: no shrinkage at the ends.
            let total = smoothed[smoothed.len() - 1] - smoothed[0];
            assert!((total - 0.25).abs() < 0.01, "seed {seed}: total {total}");
        }
    }

    #[test]
    fn actions_are_smoothed_as_the_motion_they_integrate_to() {
        let dt = 0.05;
        let x = noisy(&reach(61, dt), 0.007, 7);
        let roll: Vec<f64> = reach(61, dt).iter().map(|v| -8.0 * v).collect();
        let roll = noisy(&roll, 0.05, 8);
        let actions: Vec<Vec<f64>> = (0..60)
            .map(|t| vec![x[t + 1] - x[t], 0.0, 0.0, roll[t + 1] - roll[t]])
            .collect();
        let config = SmootherConfig::default();
        let smoothed = smooth_actions(&actions, &config, dt).unwrap();
        assert_eq!(smoothed.len(), 60);
        let expect = smooth_series(&x, config.position_noise_m, 0.6, dt).unwrap();
        let column: Vec<f64> = smoothed.iter().map(|a| a[0]).collect();
        // The smoother is linear and shift-invariant, so integrating from 0 changes nothing.
        let gap = rms(&column, &steps(&expect));
        assert!(gap < 1e-9, "{gap}");
        assert!(smoothed.iter().all(|a| a[1].abs() < 1e-12));
        let off = SmootherConfig {
            method: SmootherMethod::None,
            ..config
        };
        assert_eq!(smooth_actions(&actions, &off, dt).unwrap(), actions);
    }

    #[test]
    fn bad_settings_and_values_are_errors() {
        assert!(matches!(
            smooth_series(&[0.0, 1.0], 0.0, 0.6, 0.05),
            Err(SmoothError::Settings(_))
        ));
        assert!(matches!(
            smooth_series(&[0.0, f64::NAN, 1.0], 0.01, 0.6, 0.05),
            Err(SmoothError::NotFinite(1))
        ));
        assert_eq!(smooth_series(&[0.2], 0.01, 0.6, 0.05).unwrap(), vec![0.2]);
    }
}
