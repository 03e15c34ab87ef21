//! Tracking a recorded demonstration: per frame, 2D keypoints with a confidence (the heat-map
//! peak), depth from a robust window, camera-frame 3D by Eq. 6; then, per keypoint over time,
//! outlier rejection (a point far from the median of its neighbours is dropped), gap filling by
//! linear interpolation, and optional moving-average smoothing.

use serde::{Deserialize, Serialize};
use tch::{Kind, Tensor};
use watchlearn_geometry::CameraIntrinsics;

use crate::heatmap::{AMPLITUDE, peak_confidence, soft_argmax};
use crate::lift::{DepthWindow, lift, robust_depth_m};
use crate::model::KeypointModel;

/// The `[keypoints.track]` config.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrackConfig {
    pub depth_window: DepthWindow,
    /// Detections with a lower heat-map peak (fraction of the amplitude) count as missing.
    pub min_confidence: f64,
    /// A 3D point farther than this from the median of its ±`outlier_window` neighbours is an
    /// outlier, metres.
    pub max_deviation_m: f64,
    pub outlier_window: usize,
    /// Moving-average half window in frames (0 = no smoothing).
    pub smoothing: usize,
    /// Rejects stretches where the detector follows something else: off (0) by default.
    pub speed_gate: SpeedGate,
    /// Detections closer than this to the image's edge, a fraction of its width, count as
    /// missing: a keypoint outside the frame is still found, pulled inside it (the placement
    /// hand's wrist above the side camera's top edge was tracked 2–20 px off, within 3 px of
    /// the edge at 64²). 0 keeps every detection.
    pub border_margin: f64,
    /// Frames per inference batch.
    pub batch: i64,
    /// How a frame of another scale than the model's is resampled to it. Nearest, as the
    /// simulator's point-sampled renders the models learnt from: on validation recordings
    /// (seed 7301, 3 per task, both cameras, 640×480 against 64²) with two phases the 2D error
    /// in model pixels was 1.01× the 64² frames' on average (area 1.04×; one phase: nearest
    /// 1.12×, area 1.08×).
    pub resample: crate::scale::Resample,
    /// A frame finer than the model's scale is seen this many times per axis, its sampling
    /// grid shifted by a fraction of a model pixel each time, and each keypoint taken as the
    /// median of the passes: the finer frame's extra samples, not thrown away (1 = one pass).
    pub phases: usize,
    /// A frame shows a hand when at least this many keypoints are detected with
    /// `min_confidence`; a frame without one gives no keypoint and no action.
    pub hand_keypoints: usize,
    /// A frame shows a confident hand when the median of its keypoints' confidences reaches
    /// this. Chosen on validation recordings (seed 7301, 3 per task, both cameras, 64² and
    /// 640×480): every one had a confident hand in at least 57 % of its frames (the action
    /// cameras 79 %), a 640×480 gradient with a moving square in none (at 0.2, 45 %).
    pub hand_confidence: f64,
    /// A recording in which fewer of the frames than this show a confident hand is refused:
    /// the person is not in view, or the model does not find their hand.
    pub min_hand_fraction: f64,
    /// How far behind the visible surface each keypoint lies, metres: depth cameras see the
    /// skin, the keypoint is the joint or fingertip centre (half a wrist, half a finger).
    pub surface_to_keypoint_m: [f64; 3],
}

impl Default for TrackConfig {
    fn default() -> Self {
        Self {
            depth_window: DepthWindow::default(),
            min_confidence: 0.2,
            max_deviation_m: 0.04,
            outlier_window: 2,
            smoothing: 0,
            speed_gate: SpeedGate::default(),
            border_margin: 0.0,
            batch: 16,
            resample: crate::scale::Resample::Nearest,
            phases: 2,
            hand_keypoints: 2,
            hand_confidence: 0.3,
            min_hand_fraction: 0.5,
            surface_to_keypoint_m: [0.025, 0.009, 0.008],
        }
    }
}

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum TrackConfigError {
    #[error("keypoints.track.{key} = {value}: must be in [0, 1]")]
    Fraction { key: &'static str, value: f64 },
    #[error("keypoints.track.phases = 0: must be at least 1 (one pass)")]
    NoPhases,
}

impl TrackConfig {
    /// Range checks of the keys a user is likely to set.
    pub fn validate(&self) -> Result<(), TrackConfigError> {
        for (key, value) in [
            ("min_confidence", self.min_confidence),
            ("hand_confidence", self.hand_confidence),
            ("min_hand_fraction", self.min_hand_fraction),
        ] {
            if !(0.0..=1.0).contains(&value) {
                return Err(TrackConfigError::Fraction { key, value });
            }
        }
        if self.phases == 0 {
            return Err(TrackConfigError::NoPhases);
        }
        Ok(())
    }
}

/// A hand's speed limit on each keypoint's 3D track: from a start in the opening second,
/// forward and backward, a point is kept only if it lies within `noise_m` + `step_m` × (frames
/// since the oldest of the last three kept points) of their median. The neighbour-median
/// outlier test cannot catch a detector that follows another object for many frames (its
/// points agree with each other); a hand cannot get there that fast. `step_m` = 0 turns the
/// gate off.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SpeedGate {
    /// Farthest a hand moves in one frame, metres (0.02 at 20 Hz: 0.4 m/s, twice the fastest
    /// step of the simulated demonstrations).
    pub step_m: f64,
    /// Detection noise allowed on top, metres.
    pub noise_m: f64,
}

impl Default for SpeedGate {
    fn default() -> Self {
        Self {
            step_m: 0.0,
            noise_m: 0.03,
        }
    }
}

/// Frames of the opening second that choose the gate's start (20 Hz).
const GATE_OPENING_FRAMES: usize = 20;

/// Applies [`SpeedGate`] to one keypoint's series (None: missing), dropping what it rejects.
pub fn speed_gate(series: &mut [Option<[f64; 3]>], gate: &SpeedGate) {
    if gate.step_m <= 0.0 {
        return;
    }
    let measured: Vec<(usize, [f64; 3])> = series
        .iter()
        .enumerate()
        .filter_map(|(t, p)| p.map(|p| (t, p)))
        .collect();
    if measured.is_empty() {
        return;
    }
    // The start: the opening point with the least total distance to the other opening points.
    let opening = &measured[..measured.len().min(GATE_OPENING_FRAMES)];
    let totals: Vec<f64> = opening
        .iter()
        .map(|(_, p)| opening.iter().map(|(_, q)| distance(p, q)).sum())
        .collect();
    let start = (0..totals.len())
        .min_by(|&a, &b| totals[a].total_cmp(&totals[b]))
        .expect("non-empty");
    let mut keep = vec![false; series.len()];
    let mut follow = |points: &mut dyn Iterator<Item = (usize, [f64; 3])>| {
        let mut kept: Vec<(usize, [f64; 3])> = Vec::new();
        for (t, p) in points {
            if !kept.is_empty() {
                let recent = &kept[kept.len().saturating_sub(3)..];
                let anchor: [f64; 3] =
                    std::array::from_fn(|a| median(recent.iter().map(|(_, q)| q[a]).collect()));
                // Frames since the oldest point of the anchor: the median may sit that far back.
                let reach = gate.noise_m + gate.step_m * t.abs_diff(recent[0].0) as f64;
                if distance(&p, &anchor) > reach {
                    continue;
                }
            }
            kept.push((t, p));
            keep[t] = true;
        }
    };
    follow(&mut measured[start..].iter().copied());
    follow(&mut measured[..=start].iter().rev().copied());
    for (point, kept) in series.iter_mut().zip(keep) {
        if !kept {
            *point = None;
        }
    }
}

fn distance(a: &[f64; 3], b: &[f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

/// One keypoint in one frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TrackedKeypoint {
    /// Pixels; NaN where no hand was found (written as `null`, read back as NaN).
    #[serde(deserialize_with = "uv_or_nan")]
    pub uv: [f64; 2],
    pub confidence: f64,
    /// Camera-frame position after filtering (None where nothing usable was found nearby).
    pub xyz_cam: Option<[f64; 3]>,
    /// Whether `xyz_cam` was measured in this frame (false: interpolated or missing).
    pub measured: bool,
}

/// JSON has no NaN: serde_json writes it as `null`, which is read back as NaN here.
fn uv_or_nan<'de, D: serde::Deserializer<'de>>(d: D) -> Result<[f64; 2], D::Error> {
    let uv = <[Option<f64>; 2]>::deserialize(d)?;
    Ok(uv.map(|v| v.unwrap_or(f64::NAN)))
}

/// 2D detections for a batch of images (N×3×H×W in [0, 1]): uv (N×K×2) and confidence (N×K).
pub fn detect(model: &KeypointModel, images: &Tensor) -> (Tensor, Tensor) {
    tch::no_grad(|| {
        let maps = model.forward_t(images, false);
        let c = &model.config;
        let uv = soft_argmax(&maps, c.soft_argmax_window_sigmas * c.sigma_px);
        (uv, peak_confidence(&maps, AMPLITUDE).clamp(0.0, 1.0))
    })
}

/// One frame's keypoints: each position (pixels) with its confidence.
pub type FrameDetections = Vec<([f64; 2], f64)>;

/// 2D detections for a batch of frames (N×3×H×W in [0, 1]) of any size, in the frames' own
/// pixels: each seen at the model's learnt scale (`scale::Rescale`), a frame finer than it
/// `config.phases`² times on shifted grids (each keypoint the per-axis median of the passes,
/// its confidence their mean); a peak in the padding is no detection.
pub fn detect_at_scale(
    model: &KeypointModel,
    frames: &Tensor,
    device: tch::Device,
    frame_focal_px: f64,
    model_focal_px: f64,
    config: &TrackConfig,
) -> Vec<Vec<([f64; 2], f64)>> {
    use crate::scale::Rescale;
    let size = frames.size();
    let (h, w) = (size[2], size[3]);
    let whole = Rescale::for_frame([w, h], frame_focal_px, model_focal_px);
    // Frame pixels per model pixel.
    let step = w as f64 / whole.content[0] as f64;
    let phases = if step >= 2.0 { config.phases.max(1) } else { 1 };
    // Shifts below a model pixel, and never the whole frame (a frame a few pixels high).
    let offsets: Vec<i64> = (0..phases)
        .map(|k| ((k as f64 * step / phases as f64).round() as i64).min(w.min(h) - 1))
        .collect();
    let mut passes: Vec<Vec<FrameDetections>> = Vec::new();
    for &oy in &offsets {
        for &ox in &offsets {
            let part = frames.narrow(3, ox, w - ox).narrow(2, oy, h - oy);
            let rescale = Rescale::for_frame([w - ox, h - oy], frame_focal_px, model_focal_px);
            let input = rescale.apply(&part, config.resample).to_device(device);
            let (uv, conf) = detect(model, &input);
            passes.push(
                to_frames(&uv, &conf)
                    .into_iter()
                    .map(|dets| {
                        dets.into_iter()
                            .map(|(uv, c)| {
                                let c = if rescale.on_frame(uv) { c } else { 0.0 };
                                let p = rescale.to_frame(uv);
                                ([p[0] + ox as f64, p[1] + oy as f64], c)
                            })
                            .collect()
                    })
                    .collect(),
            );
        }
    }
    if passes.len() == 1 {
        return passes.pop().expect("one pass");
    }
    let (n, keypoints) = (passes[0].len(), passes[0].first().map_or(0, Vec::len));
    (0..n)
        .map(|i| {
            (0..keypoints)
                .map(|k| {
                    let uv = std::array::from_fn(|a| {
                        median(passes.iter().map(|p| p[i][k].0[a]).collect())
                    });
                    let c = passes.iter().map(|p| p[i][k].1).sum::<f64>() / passes.len() as f64;
                    (uv, c)
                })
                .collect()
        })
        .collect()
}

/// Reads uv/confidence tensors into per-frame arrays.
pub fn to_frames(uv: &Tensor, confidence: &Tensor) -> Vec<Vec<([f64; 2], f64)>> {
    let uv = uv.to_kind(Kind::Double).to_device(tch::Device::Cpu);
    let conf = confidence.to_kind(Kind::Double).to_device(tch::Device::Cpu);
    let size = uv.size();
    (0..size[0])
        .map(|i| {
            (0..size[1])
                .map(|k| {
                    (
                        [uv.double_value(&[i, k, 0]), uv.double_value(&[i, k, 1])],
                        conf.double_value(&[i, k]),
                    )
                })
                .collect()
        })
        .collect()
}

/// Lifts per-frame detections with their depth images (mm, row-major) and filters each
/// keypoint's track over time.
pub fn lift_and_filter(
    detections: &[Vec<([f64; 2], f64)>],
    depth_mm: &[Vec<u16>],
    intrinsics: &CameraIntrinsics,
    config: &TrackConfig,
) -> Vec<Vec<TrackedKeypoint>> {
    let (w, h) = (intrinsics.width as usize, intrinsics.height as usize);
    let margin = config.border_margin * w as f64;
    let inside = |uv: [f64; 2]| {
        uv[0] >= margin
            && uv[1] >= margin
            && uv[0] <= w as f64 - margin
            && uv[1] <= h as f64 - margin
    };
    let keypoints = detections.first().map_or(0, Vec::len);
    let mut frames: Vec<Vec<TrackedKeypoint>> = detections
        .iter()
        .zip(depth_mm)
        .map(|(dets, depth)| {
            let hand = hand_in_frame(dets, config);
            dets.iter()
                .enumerate()
                .map(|(k, &(uv, confidence))| {
                    let behind = config.surface_to_keypoint_m.get(k).copied().unwrap_or(0.0);
                    let xyz = (hand && confidence >= config.min_confidence && inside(uv))
                        .then(|| {
                            robust_depth_m(depth, w, h, intrinsics.fy, uv, &config.depth_window)
                        })
                        .flatten()
                        .map(|z| lift(intrinsics, uv, z + behind));
                    TrackedKeypoint {
                        uv,
                        confidence,
                        xyz_cam: xyz,
                        measured: xyz.is_some(),
                    }
                })
                .collect()
        })
        .collect();
    for k in 0..keypoints {
        let mut series: Vec<Option<[f64; 3]>> = frames.iter().map(|f| f[k].xyz_cam).collect();
        reject_outliers(&mut series, config.outlier_window, config.max_deviation_m);
        speed_gate(&mut series, &config.speed_gate);
        let filled = interpolate_gaps(&series);
        let smoothed = smooth(&filled, config.smoothing);
        for (t, frame) in frames.iter_mut().enumerate() {
            frame[k].measured &= series[t].is_some();
            frame[k].xyz_cam = smoothed[t];
        }
    }
    frames
}

/// Whether a frame's detections show a hand: at least `hand_keypoints` of them confident
/// (`min_confidence`). One confident point alone is what a model finds in an empty scene.
pub fn hand_in_frame(detections: &[([f64; 2], f64)], config: &TrackConfig) -> bool {
    let confident = detections
        .iter()
        .filter(|(uv, c)| *c >= config.min_confidence && uv.iter().all(|v| v.is_finite()))
        .count();
    confident >= config.hand_keypoints.min(detections.len()).max(1)
}

/// Whether a frame's detections show a confident hand: the median of their confidences
/// reaches `hand_confidence`.
pub fn confident_hand(detections: &[([f64; 2], f64)], config: &TrackConfig) -> bool {
    let mut c: Vec<f64> = detections
        .iter()
        .map(|(uv, c)| {
            if uv.iter().all(|v| v.is_finite()) {
                *c
            } else {
                0.0
            }
        })
        .collect();
    !c.is_empty() && median(std::mem::take(&mut c)) >= config.hand_confidence
}

/// How many of a recording's frames showed a hand, and a confident one.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct HandFrames {
    pub frames: usize,
    /// Frames with a hand found ([`hand_in_frame`]).
    pub with_hand: usize,
    /// Frames with a confident hand ([`confident_hand`]).
    pub confident: usize,
}

impl HandFrames {
    pub fn of(detections: &[Vec<([f64; 2], f64)>], config: &TrackConfig) -> Self {
        Self {
            frames: detections.len(),
            with_hand: detections
                .iter()
                .filter(|d| hand_in_frame(d, config))
                .count(),
            confident: detections
                .iter()
                .filter(|d| confident_hand(d, config))
                .count(),
        }
    }

    /// Enough frames show a confident hand to track the recording (`min_hand_fraction`).
    pub fn enough(&self, config: &TrackConfig) -> bool {
        self.frames > 0 && self.confident as f64 >= config.min_hand_fraction * self.frames as f64
    }
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    let m = v.len() / 2;
    if v.len() % 2 == 1 {
        v[m]
    } else {
        (v[m - 1] + v[m]) / 2.0
    }
}

/// Drops points farther than `max_dev` from the per-axis median of their neighbours.
pub fn reject_outliers(series: &mut [Option<[f64; 3]>], window: usize, max_dev: f64) {
    let original = series.to_vec();
    for t in 0..series.len() {
        let Some(p) = original[t] else { continue };
        let lo = t.saturating_sub(window);
        let hi = (t + window + 1).min(original.len());
        let neighbours: Vec<[f64; 3]> = (lo..hi)
            .filter(|&i| i != t)
            .filter_map(|i| original[i])
            .collect();
        if neighbours.len() < 2 {
            continue;
        }
        let m: [f64; 3] =
            std::array::from_fn(|a| median(neighbours.iter().map(|n| n[a]).collect()));
        if distance(&p, &m) > max_dev {
            series[t] = None;
        }
    }
}

/// Fills gaps linearly between measured points; leading/trailing gaps take the nearest one.
pub fn interpolate_gaps(series: &[Option<[f64; 3]>]) -> Vec<Option<[f64; 3]>> {
    let known: Vec<usize> = (0..series.len()).filter(|&i| series[i].is_some()).collect();
    if known.is_empty() {
        return series.to_vec();
    }
    (0..series.len())
        .map(|t| {
            if series[t].is_some() {
                return series[t];
            }
            let next = known.iter().position(|&i| i > t);
            match next {
                None => series[*known.last().expect("non-empty")],
                Some(0) => series[known[0]],
                Some(j) => {
                    let (a, b) = (known[j - 1], known[j]);
                    let (pa, pb) = (series[a].expect("known"), series[b].expect("known"));
                    let s = (t - a) as f64 / (b - a) as f64;
                    Some(std::array::from_fn(|i| pa[i] + (pb[i] - pa[i]) * s))
                }
            }
        })
        .collect()
}

/// Centred moving average over ±`half` frames (0 = unchanged).
pub fn smooth(series: &[Option<[f64; 3]>], half: usize) -> Vec<Option<[f64; 3]>> {
    if half == 0 {
        return series.to_vec();
    }
    (0..series.len())
        .map(|t| {
            let lo = t.saturating_sub(half);
            let hi = (t + half + 1).min(series.len());
            let pts: Vec<[f64; 3]> = series[lo..hi].iter().flatten().copied().collect();
            (!pts.is_empty()).then(|| {
                std::array::from_fn(|a| pts.iter().map(|p| p[a]).sum::<f64>() / pts.len() as f64)
            })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn detections_at_the_image_edge_count_as_missing_with_a_border_margin() {
        let k = CameraIntrinsics::d435_square(64);
        let depth = vec![vec![700u16; 64 * 64]; 3];
        // Frame 1's keypoint is 1 px from the top edge: an out-of-frame wrist pulled inside.
        let detections: Vec<Vec<([f64; 2], f64)>> = [[30.5, 3.0], [30.5, 1.0], [30.5, 3.0]]
            .iter()
            .map(|&uv| vec![(uv, 0.9)])
            .collect();
        let kept = lift_and_filter(&detections, &depth, &k, &TrackConfig::default());
        assert!(kept.iter().all(|f| f[0].measured));
        let config = TrackConfig {
            border_margin: 0.03,
            ..Default::default()
        };
        let gated = lift_and_filter(&detections, &depth, &k, &config);
        let measured: Vec<bool> = gated.iter().map(|f| f[0].measured).collect();
        assert_eq!(measured, [true, false, true]);
        // The gap is filled from its neighbours, not from the edge detection.
        assert_eq!(gated[1][0].xyz_cam, gated[0][0].xyz_cam);
    }

    #[test]
    fn a_hand_is_two_confident_keypoints_and_a_recording_needs_half_its_frames_confident() {
        let c = TrackConfig::default();
        let frame =
            |a: f64, b: f64, d: f64| vec![([1.0, 1.0], a), ([2.0, 2.0], b), ([3.0, 3.0], d)];
        assert!(hand_in_frame(&frame(0.9, 0.25, 0.0), &c));
        assert!(!hand_in_frame(&frame(0.9, 0.1, 0.0), &c));
        // Confident: the median peak reaches 0.3; a missing point counts as nothing.
        assert!(confident_hand(&frame(0.9, 0.35, 0.0), &c));
        assert!(!confident_hand(&frame(0.9, 0.25, 0.0), &c));
        assert!(!confident_hand(
            &[([f64::NAN, 1.0], 0.9), ([1.0, 1.0], 0.9), ([1.0, 1.0], 0.1)],
            &c
        ));
        let recording = vec![
            frame(0.9, 0.9, 0.9),
            frame(0.9, 0.25, 0.1),
            frame(0.2, 0.1, 0.0),
        ];
        let hands = HandFrames::of(&recording, &c);
        assert_eq!(
            hands,
            HandFrames {
                frames: 3,
                with_hand: 2,
                confident: 1
            }
        );
        assert!(!hands.enough(&c));
        assert!(HandFrames::of(&recording[..2], &c).enough(&c));
        assert!(!HandFrames::of(&[], &c).enough(&c));
    }

    #[test]
    fn the_speed_gate_drops_a_detector_that_followed_something_else() {
        let gate = SpeedGate {
            step_m: 0.02,
            noise_m: 0.03,
        };
        // A hand moving 4 mm per frame; frames 0–2 and 30–41 are 40 cm off (the detector
        // followed another object), frames 50–69 are missing (occluded) while the hand moves
        // on at 1 cm per frame.
        let truth = |t: usize| {
            let s = if t < 50 {
                0.004 * t as f64
            } else {
                0.2 + 0.01 * (t - 50) as f64
            };
            [0.1 + s, 0.05, 0.6 - 0.5 * s]
        };
        let mut series: Vec<Option<[f64; 3]>> = (0..90)
            .map(|t| {
                let p = truth(t);
                match t {
                    0..=2 | 30..=41 => Some([p[0] + 0.4, p[1], p[2]]),
                    50..=69 => None,
                    _ => Some(p),
                }
            })
            .collect();
        speed_gate(&mut series, &gate);
        for (t, p) in series.iter().enumerate() {
            let expected = !matches!(t, 0..=2 | 30..=41 | 50..=69);
            assert_eq!(p.is_some(), expected, "frame {t}: {p:?}");
        }
        // Off, nothing changes.
        let mut again: Vec<Option<[f64; 3]>> = (0..10).map(|t| Some(truth(t))).collect();
        again[5] = Some([9.0, 9.0, 9.0]);
        let before = again.clone();
        speed_gate(&mut again, &SpeedGate::default());
        assert_eq!(again, before);
    }

    #[test]
    fn track_configs_are_range_checked() {
        assert_eq!(TrackConfig::default().validate(), Ok(()));
        let bad = TrackConfig {
            min_hand_fraction: f64::NAN,
            ..Default::default()
        };
        assert!(
            bad.validate()
                .unwrap_err()
                .to_string()
                .starts_with("keypoints.track.min_hand_fraction = NaN")
        );
        let bad = TrackConfig {
            phases: 0,
            ..Default::default()
        };
        assert_eq!(bad.validate(), Err(TrackConfigError::NoPhases));
    }

    #[test]
    fn a_keypoint_without_a_hand_round_trips_through_json() {
        let k = TrackedKeypoint {
            uv: [f64::NAN; 2],
            confidence: 0.0,
            xyz_cam: None,
            measured: false,
        };
        let text = serde_json::to_string(&k).unwrap();
        assert!(text.contains("\"uv\":[null,null]"), "{text}");
        let back: TrackedKeypoint = serde_json::from_str(&text).unwrap();
        assert!(back.uv.iter().all(|v| v.is_nan()));
    }

    #[test]
    fn an_outlier_is_dropped_and_the_gap_interpolated() {
        let mut s: Vec<Option<[f64; 3]>> =
            (0..9).map(|t| Some([t as f64 * 0.01, 0.0, 0.8])).collect();
        s[4] = Some([0.04, 0.3, 0.8]); // a 30 cm jump for one frame
        s[6] = None; // a hole
        reject_outliers(&mut s, 2, 0.04);
        assert_eq!(s[4], None);
        let f = interpolate_gaps(&s);
        for (t, p) in f.iter().enumerate() {
            let p = p.unwrap();
            assert!(
                (p[0] - t as f64 * 0.01).abs() < 1e-12 && p[1] == 0.0,
                "{t}: {p:?}"
            );
        }
        let sm = smooth(&f, 1);
        assert!((sm[4].unwrap()[0] - 0.04).abs() < 1e-12);
    }
}
