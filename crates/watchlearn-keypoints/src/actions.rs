//! From keypoint tracks to robot actions (paper §3.3, Table 2).
//!
//! Two ways. [`grasp_actions`], the pipeline's: the actions of the *grasp* — the point between
//! thumb and index tips that the robot's TCP stands for — and of the hand's rotation about the
//! task's axis, both from the three 3D keypoints. The hand's roll about the axis is the
//! least-squares rotation that carries the first frame's keypoint triangle onto each frame's
//! (so it uses every keypoint and any camera that sees them in 3D); the grasp is the wrist plus
//! the wrist→grasp offset turned by that roll. A tilt of the hand about the grasp therefore
//! gives a rotation and no translation, where the wrist point alone would swing by the offset
//! (≈ 10 cm) times the angle. [`actions`], the paper's literal reading: differences of the
//! wrist point and the thumb→index angle in one camera's image (an atan2, which is what
//! Table 2's quadrant rule computes), unwrapped across ±π.

use nalgebra::{Matrix3, Rotation3, Unit, Vector3};

/// Angle of the thumb→index line in the image, radians in (−π, π].
pub fn finger_angle(thumb_uv: [f64; 2], index_uv: [f64; 2]) -> f64 {
    (index_uv[1] - thumb_uv[1]).atan2(index_uv[0] - thumb_uv[0])
}

/// Unwraps a sequence of angles so that consecutive values never jump by more than π.
pub fn unwrap_angles(angles: &[f64]) -> Vec<f64> {
    let mut out = Vec::with_capacity(angles.len());
    let mut offset = 0.0;
    for (i, &a) in angles.iter().enumerate() {
        if i > 0 {
            let d = a + offset - out[i - 1];
            if d > std::f64::consts::PI {
                offset -= std::f64::consts::TAU;
            } else if d < -std::f64::consts::PI {
                offset += std::f64::consts::TAU;
            }
        }
        out.push(a + offset);
    }
    out
}

/// Actions of a demonstration: for each t < T−1, the wrist displacement (robot frame:
/// `robot_from_camera` applied to camera-frame differences) and, when `rotation_sign` is given,
/// the change of the finger angle times that sign (the image angle turns opposite to the wrist
/// roll when the camera faces the hand).
pub fn actions(
    wrist_cam: &[[f64; 3]],
    finger_angles: Option<&[f64]>,
    robot_from_camera: &Matrix3<f64>,
    rotation_sign: f64,
) -> Vec<Vec<f64>> {
    let unwrapped = finger_angles.map(unwrap_angles);
    (0..wrist_cam.len().saturating_sub(1))
        .map(|t| {
            let d = Vector3::from(wrist_cam[t + 1]) - Vector3::from(wrist_cam[t]);
            let r = robot_from_camera * d;
            let mut a = vec![r.x, r.y, r.z];
            if let Some(theta) = &unwrapped {
                a.push(rotation_sign * (theta[t + 1] - theta[t]));
            }
            a
        })
        .collect()
}

/// Which actions tracking makes.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ActionMethod {
    /// The grasp point's motion and the roll about the task's axis ([`grasp_actions`]).
    #[default]
    Grasp,
    /// The wrist point's motion and the image finger angle ([`actions`]).
    Wrist,
}

/// The `[keypoints.actions]` config.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ActionConfig {
    pub method: ActionMethod,
    /// Wrist→grasp distance, m (grasp method); unset: calibrated per demonstration.
    pub wrist_to_grasp_m: Option<f64>,
    /// The track is smoothed before it is differenced ([`crate::smooth`]).
    pub smoother: crate::smooth::SmootherConfig,
    /// Where each frame's grasp point comes from ([`grasp_track_fused`]).
    pub fusion: GraspFusionConfig,
}

/// The `[keypoints.actions.fusion]` config: each frame's grasp point from the wrist's estimate
/// (the wrist plus the turned wrist→grasp offset) and the fingertips' (their midpoint plus an
/// offset calibrated on the demonstration), weighted by how well each is seen — across the
/// camera's view and along its optical axis, where depth at thin fingertips is poor.
///
/// Why: the side camera's top edge cuts the placement hand's wrist in about half of the
/// demonstrations (its true image row < 3 px of 64), and there the wrist detection wanders
/// while both fingertips stay in view; with the wrist alone, one Table-1 demonstration whose
/// wrist left the frame moved 1.4 cm instead of 28.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GraspFusionConfig {
    /// Fuse both estimates; false: the wrist's alone.
    pub enabled: bool,
    /// One frame's error of the wrist's estimate across the view and along the optical axis, m.
    pub wrist_sigma_m: [f64; 2],
    /// The same for the fingertips' estimate.
    pub fingertips_sigma_m: [f64; 2],
    /// Estimates farther apart than this disagree: the one farther from the previous frame's
    /// grasp is dropped (the fingertips' in the first frame), m.
    pub disagreement_m: f64,
}

impl Default for GraspFusionConfig {
    fn default() -> Self {
        Self {
            enabled: false,
            wrist_sigma_m: [0.01, 0.01],
            fingertips_sigma_m: [0.007, 0.03],
            disagreement_m: 0.04,
        }
    }
}

/// How [`grasp_actions`] models the hand.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GraspModel {
    /// The task's rotation axis in the robot frame (unit), or none for tasks without a
    /// rotation action (the hand is then taken not to turn).
    pub rotation_axis: Option<Unit<Vector3<f64>>>,
    /// Distance from the wrist keypoint to the grasp point, m; none: calibrated from the
    /// demonstration as the median distance from the wrist to the midpoint of the fingertips.
    pub wrist_to_grasp_m: Option<f64>,
    /// The wrist→grasp direction of the task's start posture (robot frame), if known: the
    /// roll is taken up from an opening frame whose hand is within 60° of it about the axis.
    pub start_approach: Option<Unit<Vector3<f64>>>,
}

impl GraspModel {
    /// The hand's rotation by `theta` about the task's axis (none without an axis).
    fn turn(&self, theta: f64) -> Rotation3<f64> {
        match &self.rotation_axis {
            Some(axis) => Rotation3::from_axis_angle(axis, theta),
            None => Rotation3::identity(),
        }
    }
}

/// The hand's motion recovered from a demonstration, robot frame (axes; the origin is the
/// camera's, which differences do not see).
#[derive(Debug, Clone, PartialEq)]
pub struct GraspTrack {
    /// Grasp point per frame.
    pub grasp: Vec<Vector3<f64>>,
    /// Roll about the task's axis per frame, relative to the first frame, rad (unwrapped).
    pub roll: Vec<f64>,
    /// The wrist→grasp distance used, m.
    pub wrist_to_grasp_m: f64,
    /// The wrist→grasp direction at the first frame's roll (unit).
    pub approach: Vector3<f64>,
}

impl GraspTrack {
    /// Actions a_t = (g_{t+1} − g_t, and with a rotation axis θ_{t+1} − θ_t).
    pub fn actions(&self, with_rotation: bool) -> Vec<Vec<f64>> {
        (0..self.grasp.len().saturating_sub(1))
            .map(|t| {
                let d = self.grasp[t + 1] - self.grasp[t];
                let mut a = vec![d.x, d.y, d.z];
                if with_rotation {
                    a.push(self.roll[t + 1] - self.roll[t]);
                }
                a
            })
            .collect()
    }
}

/// The least-squares rotation angle about `axis` that carries the centred points `from` onto
/// the centred points `to` (the one-axis case of Procrustes: maximise Σ to_i · R(θ) from_i).
fn roll_about(axis: &Unit<Vector3<f64>>, from: &[Vector3<f64>; 3], to: &[Vector3<f64>; 3]) -> f64 {
    let centre = |p: &[Vector3<f64>; 3]| (p[0] + p[1] + p[2]) / 3.0;
    let (cf, ct) = (centre(from), centre(to));
    let (mut sin, mut cos) = (0.0, 0.0);
    for (f, t) in from.iter().zip(to) {
        let (f, t) = (f - cf, t - ct);
        // Components perpendicular to the axis; R(θ)f⊥ = cos θ f⊥ + sin θ (n × f⊥).
        let f_perp = f - axis.into_inner() * axis.dot(&f);
        cos += t.dot(&f_perp);
        sin += t.dot(&axis.cross(&f_perp));
    }
    sin.atan2(cos)
}

fn median(mut v: Vec<f64>) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    Some(v[v.len() / 2])
}

/// Largest relative deviation of a frame's wrist→fingertips distance from the demonstration's
/// median for its fingertips to count (a real hand's changes by a few millimetres of 10 cm).
const PLAUSIBLE_REACH_FRACTION: f64 = 0.25;

/// Half window of the median filter on the roll, frames: removes single-frame spikes of the
/// fingertip detections without lagging a steady turn (the median of a ramp is the ramp).
const ROLL_MEDIAN_HALF: usize = 2;

/// Largest roll change between consecutive frames that counts as the hand turning, rad, plus
/// the detection noise allowed on top: a person rolls a cup at up to ~6 rad/s (0.3 rad per
/// frame at 20 Hz); the 64² model's roll is good to ~0.4 rad in a frame.
const ROLL_RATE_PER_FRAME: f64 = 0.3;
const ROLL_NOISE_RAD: f64 = 0.5;
/// However long the gap, a frame more than this from the anchor is an outlier: a hand seen
/// upside down (tips and wrist swapped) is π away and must never be taken up.
const ROLL_MAX_REACH_RAD: f64 = 2.0;

/// Frame rolls (wrapped, relative to the reference frame) made continuous: each takes the 2π
/// branch nearest the median of the last three accepted, and is dropped as an outlier if even
/// that is farther than the hand could have turned since (a flipped or misplaced fingertip
/// detection). Plain unwrapping would carry one such frame's wrong branch to every later frame.
///
/// The pass starts from the circular medoid of the first second's rolls and runs forward and
/// backward from there, not from the first frame: a demonstration can open with a few frames
/// whose fingertips are found beside the wrist.
///
/// `start_ok(t)` says whether frame t may start the pass (its hand is in the task's start
/// posture); where no opening frame is, any may.
fn continuous_roll(
    measured: &[(usize, f64)],
    start_ok: impl Fn(usize) -> bool,
) -> Vec<(usize, f64)> {
    let opening = &measured[..measured.len().min(OPENING_FRAMES)];
    let candidates: Vec<(usize, f64)> = opening
        .iter()
        .copied()
        .filter(|(t, _)| start_ok(*t))
        .collect();
    let pool = if candidates.is_empty() {
        opening
    } else {
        &candidates
    };
    let Some(start) = circular_medoid(pool) else {
        return Vec::new();
    };
    let start = measured
        .iter()
        .position(|(t, _)| *t == pool[start].0)
        .expect("the pool is drawn from `measured`");
    let forward = follow(measured[start..].iter().copied());
    let mut backward = follow(measured[..=start].iter().rev().copied());
    backward.reverse();
    backward.pop(); // the start, which `forward` holds too
    backward.extend(forward);
    backward
}

/// One direction of [`continuous_roll`], from the first item on.
fn follow(frames: impl Iterator<Item = (usize, f64)>) -> Vec<(usize, f64)> {
    use std::f64::consts::TAU;
    let mut accepted: Vec<(usize, f64)> = Vec::new();
    for (t, angle) in frames {
        let Some(&(last_t, _)) = accepted.last() else {
            accepted.push((t, angle));
            continue;
        };
        let recent: Vec<f64> = accepted.iter().rev().take(3).map(|(_, a)| *a).collect();
        let anchor = median(recent).expect("at least one accepted");
        let branch = angle + TAU * ((anchor - angle) / TAU).round();
        let reach = (ROLL_NOISE_RAD + ROLL_RATE_PER_FRAME * t.abs_diff(last_t) as f64)
            .min(ROLL_MAX_REACH_RAD);
        if (branch - anchor).abs() <= reach {
            accepted.push((t, branch));
        }
    }
    accepted
}

/// How far from the start posture's approach an opening frame's may be, about the axis.
const START_TOLERANCE_RAD: f64 = std::f64::consts::FRAC_PI_3;

/// Frames whose rolls choose the first anchor (a second at 20 Hz).
const OPENING_FRAMES: usize = 20;

/// Index of the angle with the least total angular distance to the others.
fn circular_medoid(items: &[(usize, f64)]) -> Option<usize> {
    let distance = |a: f64, b: f64| {
        let d = (a - b).rem_euclid(std::f64::consts::TAU);
        d.min(std::f64::consts::TAU - d)
    };
    let cost = |x: f64| items.iter().map(|(_, y)| distance(x, *y)).sum::<f64>();
    (0..items.len()).min_by(|&a, &b| cost(items[a].1).total_cmp(&cost(items[b].1)))
}

/// A full series from values known at some indices (increasing): linear between them, held
/// before the first and after the last.
fn fill_by_interpolation(known: &[(usize, f64)], len: usize) -> Vec<f64> {
    let mut out = vec![0.0; len];
    if known.is_empty() {
        return out;
    }
    for (t, slot) in out.iter_mut().enumerate() {
        let after = known.partition_point(|(i, _)| *i < t);
        *slot = match (after.checked_sub(1).map(|i| known[i]), known.get(after)) {
            (_, Some(&(i, v))) if i == t => v,
            (Some((i0, v0)), Some(&(i1, v1))) => {
                v0 + (v1 - v0) * (t - i0) as f64 / (i1 - i0) as f64
            }
            (Some((_, v)), None) | (None, Some(&(_, v))) => v,
            (None, None) => unreachable!("known is not empty"),
        };
    }
    out
}

/// Running median over ±`half` frames, the window kept centred (so narrower) at the ends: a
/// lopsided window would bend a steady turn there.
fn median_filter(series: &[f64], half: usize) -> Vec<f64> {
    (0..series.len())
        .map(|t| {
            let h = half.min(t).min(series.len() - 1 - t);
            let window = &series[t - h..=t + h];
            median(window.to_vec()).expect("a window holds at least its centre")
        })
        .collect()
}

/// The grasp's motion from per-frame camera-frame keypoints (wrist, thumb tip, index tip),
/// `robot_from_camera` turning camera axes into the robot's. Every frame needs all three
/// keypoints (the tracker fills gaps); none for an empty track.
pub fn grasp_track(
    keypoints_cam: &[[[f64; 3]; 3]],
    robot_from_camera: &Matrix3<f64>,
    model: &GraspModel,
) -> Option<GraspTrack> {
    let frames: Vec<[Vector3<f64>; 3]> = keypoints_cam
        .iter()
        .map(|k| k.map(|p| robot_from_camera * Vector3::from(p)))
        .collect();
    let mid = |f: &[Vector3<f64>; 3]| (f[1] + f[2]) / 2.0;
    // A hand is rigid: a frame whose wrist→fingertips distance is far from the demonstration's
    // median has a fingertip detection off the fingers (the 64² model sometimes puts both tips
    // next to the wrist for a few frames). Its roll is not measured but interpolated.
    let reach: Vec<f64> = frames.iter().map(|f| (mid(f) - f[0]).norm()).collect();
    let typical = median(reach.clone())?;
    let plausible: Vec<bool> = reach
        .iter()
        .map(|r| (r - typical).abs() <= PLAUSIBLE_REACH_FRACTION * typical)
        .collect();
    let reference = frames
        .iter()
        .zip(&plausible)
        .find_map(|(f, ok)| ok.then_some(f))?;
    // Frames whose fingertips are trusted: plausible, and (with an axis) not a roll outlier.
    let mut kept = plausible.clone();
    let roll: Vec<f64> = match &model.rotation_axis {
        Some(axis) => {
            let measured: Vec<(usize, f64)> = frames
                .iter()
                .enumerate()
                .filter(|(t, _)| plausible[*t])
                .map(|(t, f)| (t, roll_about(axis, reference, f)))
                .collect();
            // At the start the hand is in the task's start posture: its approach within
            // START_TOLERANCE_RAD of the model's start approach, seen about the axis.
            let start_ok = |t: usize| match &model.start_approach {
                Some(r) => {
                    let f = &frames[t];
                    let u = mid(f) - f[0];
                    let (u, r) = (u - axis.into_inner() * axis.dot(&u), r.into_inner());
                    let r = r - axis.into_inner() * axis.dot(&r);
                    axis.dot(&r.cross(&u)).atan2(r.dot(&u)).abs() <= START_TOLERANCE_RAD
                }
                None => true,
            };
            let known = continuous_roll(&measured, start_ok);
            for (t, k) in kept.iter_mut().enumerate() {
                *k = known.binary_search_by_key(&t, |(i, _)| *i).is_ok();
            }
            median_filter(
                &fill_by_interpolation(&known, frames.len()),
                ROLL_MEDIAN_HALF,
            )
        }
        None => vec![0.0; frames.len()],
    };
    let turn = |theta: f64| model.turn(theta);
    // The wrist→grasp direction, turned back to the first frame's roll and averaged over the
    // demonstration: the fingertips' depth errors are large at thin fingers, the mean of many
    // frames is not.
    let mut approach = Vector3::zeros();
    for ((f, &theta), _) in frames.iter().zip(&roll).zip(&kept).filter(|(_, ok)| **ok) {
        let u = mid(f) - f[0];
        if let Some(u) = u.try_normalize(1e-9) {
            approach += turn(-theta) * u;
        }
    }
    let approach = approach.try_normalize(1e-9)?;
    let length = match model.wrist_to_grasp_m {
        Some(l) => l,
        None => typical,
    };
    let grasp = frames
        .iter()
        .zip(&roll)
        .map(|(f, &theta)| f[0] + turn(theta) * approach * length)
        .collect();
    Some(GraspTrack {
        grasp,
        roll,
        wrist_to_grasp_m: length,
        approach,
    })
}

/// [`grasp_track`] with each frame's grasp point fused from the wrist's and the fingertips'
/// estimates ([`GraspFusionConfig`]); `measured[t][k]` says whether keypoint k was measured in
/// frame t (not interpolated by the tracker). The roll is [`grasp_track`]'s. Frames where
/// neither estimate is measured are interpolated. With fusion off, [`grasp_track`] itself.
///
/// # Panics
/// If `measured` and `keypoints_cam` differ in length: both come from the same track, so a
/// mismatch is the caller's bug, not bad input.
pub fn grasp_track_fused(
    keypoints_cam: &[[[f64; 3]; 3]],
    measured: &[[bool; 3]],
    robot_from_camera: &Matrix3<f64>,
    model: &GraspModel,
    fusion: &GraspFusionConfig,
) -> Option<GraspTrack> {
    assert_eq!(
        measured.len(),
        keypoints_cam.len(),
        "one measured flag per tracked frame"
    );
    let base = grasp_track(keypoints_cam, robot_from_camera, model)?;
    if !fusion.enabled {
        return Some(base);
    }
    let turn = |theta: f64| model.turn(theta);
    let mids: Vec<Vector3<f64>> = keypoints_cam
        .iter()
        .map(|k| robot_from_camera * (Vector3::from(k[1]) + Vector3::from(k[2])) / 2.0)
        .collect();
    // The fingertips' offset to the grasp, in the first frame's roll, from frames where all
    // three keypoints were measured.
    let offsets: Vec<Vector3<f64>> = (0..mids.len())
        .filter(|&t| measured[t].iter().all(|&m| m))
        .map(|t| turn(-base.roll[t]) * (base.grasp[t] - mids[t]))
        .collect();
    if offsets.is_empty() {
        return Some(base);
    }
    let offset = Vector3::from_fn(|a, _| {
        median(offsets.iter().map(|o| o[a]).collect()).expect("offsets is not empty")
    });
    let optical = (robot_from_camera * Vector3::z()).try_normalize(1e-9)?;
    let along = optical * optical.transpose();
    let information = |sigma: [f64; 2]| {
        (Matrix3::identity() - along) / sigma[0].powi(2) + along / sigma[1].powi(2)
    };
    let (wrist_info, tips_info) = (
        information(fusion.wrist_sigma_m),
        information(fusion.fingertips_sigma_m),
    );
    let mut known: [Vec<(usize, f64)>; 3] = Default::default();
    let mut previous: Option<Vector3<f64>> = None;
    for t in 0..mids.len() {
        let from_wrist = base.grasp[t];
        let from_tips = mids[t] + turn(base.roll[t]) * offset;
        let (mut use_wrist, mut use_tips) = (measured[t][0], measured[t][1] && measured[t][2]);
        if use_wrist && use_tips && (from_wrist - from_tips).norm() > fusion.disagreement_m {
            match previous {
                Some(p) if (from_wrist - p).norm() <= (from_tips - p).norm() => use_tips = false,
                Some(_) => use_wrist = false,
                None => use_tips = false,
            }
        }
        let mut info = Matrix3::zeros();
        let mut weighted = Vector3::zeros();
        if use_wrist {
            info += wrist_info;
            weighted += wrist_info * from_wrist;
        }
        if use_tips {
            info += tips_info;
            weighted += tips_info * from_tips;
        }
        if let Some(g) = info.try_inverse().map(|inv| inv * weighted) {
            for (a, series) in known.iter_mut().enumerate() {
                series.push((t, g[a]));
            }
            previous = Some(g);
        }
    }
    if known[0].is_empty() {
        return Some(base);
    }
    let axes = known.map(|k| fill_by_interpolation(&k, mids.len()));
    Some(GraspTrack {
        grasp: (0..mids.len())
            .map(|t| Vector3::new(axes[0][t], axes[1][t], axes[2][t]))
            .collect(),
        ..base
    })
}

/// Actions of the grasp ([`grasp_track`]): the grasp point's displacement per step (robot
/// frame) and, with a rotation axis, the change of the roll about it.
pub fn grasp_actions(
    keypoints_cam: &[[[f64; 3]; 3]],
    robot_from_camera: &Matrix3<f64>,
    model: &GraspModel,
) -> Vec<Vec<f64>> {
    grasp_track(keypoints_cam, robot_from_camera, model)
        .map(|t| t.actions(model.rotation_axis.is_some()))
        .unwrap_or_default()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn angles_unwrap_across_pi_and_follow_table_2s_quadrants() {
        // Table 2's quadrants: index right of thumb → 0, below → +π/2 (image v down), left → π.
        assert!((finger_angle([0.0, 0.0], [1.0, 0.0])).abs() < 1e-12);
        assert!((finger_angle([0.0, 0.0], [0.0, 1.0]) - std::f64::consts::FRAC_PI_2).abs() < 1e-12);
        assert!(
            (finger_angle([0.0, 0.0], [-1.0, -1e-9]).abs() - std::f64::consts::PI).abs() < 1e-6
        );
        let raw = [3.0, 3.1, -3.1, -3.0, 3.1];
        let u = unwrap_angles(&raw);
        for w in u.windows(2) {
            assert!((w[1] - w[0]).abs() < 0.3, "{u:?}");
        }
    }

    #[test]
    fn wrist_differences_become_robot_frame_actions() {
        // Camera looking along robot −x (front camera): robot x = −z_cam, y = −x_cam... any
        // rotation must map camera differences, not positions.
        let r = Matrix3::new(0.0, 0.0, -1.0, -1.0, 0.0, 0.0, 0.0, -1.0, 0.0);
        let track = [[0.0, 0.0, 1.0], [0.01, 0.0, 0.98], [0.01, -0.02, 0.98]];
        let a = actions(&track, Some(&[0.0, 0.1, 0.3]), &r, -1.0);
        assert_eq!(a.len(), 2);
        let close = |x: &[f64], y: &[f64]| x.iter().zip(y).all(|(p, q)| (p - q).abs() < 1e-12);
        assert!(close(&a[0], &[0.02, -0.01, 0.0, -0.1]), "{:?}", a[0]);
        assert!(close(&a[1], &[0.0, 0.0, 0.02, -0.2]), "{:?}", a[1]);
    }

    /// A hand like the simulator's: wrist 10.34 cm behind the grasp along the approach axis,
    /// fingertips ±2 cm across it (the grasp is their midpoint), posed by a rotation about
    /// world x through the grasp.
    fn hand(grasp: Vector3<f64>, roll: f64) -> [[f64; 3]; 3] {
        let r = Rotation3::from_axis_angle(&Vector3::x_axis(), roll);
        // Downward hand: approach −z, fingers open along y.
        let local = [
            Vector3::new(0.0, 0.0, 0.1034),
            Vector3::new(0.0, 0.02, 0.0),
            Vector3::new(0.0, -0.02, 0.0),
        ];
        local.map(|p| (grasp + r * p).into())
    }

    #[test]
    fn a_pure_tilt_about_the_grasp_gives_rotation_and_no_translation() {
        let grasp = Vector3::new(0.45, 0.12, 0.25);
        let track: Vec<_> = (0..=20).map(|t| hand(grasp, -0.115 * t as f64)).collect();
        let model = GraspModel {
            rotation_axis: Some(Vector3::x_axis()),
            wrist_to_grasp_m: None,
            start_approach: None,
        };
        let a = grasp_actions(&track, &Matrix3::identity(), &model);
        assert_eq!(a.len(), 20);
        let (mut moved, mut turned) = (Vector3::zeros(), 0.0);
        for step in &a {
            moved += Vector3::new(step[0], step[1], step[2]);
            turned += step[3];
        }
        assert!(moved.norm() < 1e-9, "grasp moved {moved:?}");
        assert!((turned + 2.3).abs() < 1e-9, "turned {turned}");
        // The wrist point alone swings by ≈ the offset times the angle: what this replaces.
        let wrist: Vec<[f64; 3]> = track.iter().map(|k| k[0]).collect();
        let naive = actions(&wrist, None, &Matrix3::identity(), 1.0);
        let swing: Vector3<f64> = naive.iter().map(|s| Vector3::new(s[0], s[1], s[2])).sum();
        assert!(swing.norm() > 0.15, "{swing:?}");
    }

    #[test]
    fn grasp_actions_follow_a_moving_turning_hand_seen_from_a_rotated_camera() {
        // A camera looking along robot −x (front camera); keypoints in its frame.
        let robot_from_camera = Matrix3::new(0.0, 0.0, -1.0, -1.0, 0.0, 0.0, 0.0, -1.0, 0.0);
        let camera_from_robot = robot_from_camera.transpose();
        let path = |t: f64| Vector3::new(0.0, 0.01 * t, -0.004 * t);
        let roll = |t: f64| -0.1 * t;
        let track: Vec<[[f64; 3]; 3]> = (0..=15)
            .map(|t| {
                hand(path(t as f64), roll(t as f64))
                    .map(|p| (camera_from_robot * Vector3::from(p)).into())
            })
            .collect();
        let model = GraspModel {
            rotation_axis: Some(Vector3::x_axis()),
            wrist_to_grasp_m: Some(0.1034),
            start_approach: Some(-Vector3::z_axis()),
        };
        for (t, a) in grasp_actions(&track, &robot_from_camera, &model)
            .iter()
            .enumerate()
        {
            let d = path(t as f64 + 1.0) - path(t as f64);
            let want = [d.x, d.y, d.z, roll(t as f64 + 1.0) - roll(t as f64)];
            for (x, y) in a.iter().zip(want) {
                assert!((x - y).abs() < 1e-9, "step {t}: {a:?} vs {want:?}");
            }
        }
    }

    #[test]
    fn fusion_carries_the_grasp_through_frames_whose_wrist_was_lost() {
        // A hand moving 1 cm per frame along x; in frames 8–15 the wrist detection sat still
        // 5 cm off (the tracker marked it unmeasured, and filled it from frame 7).
        let truth = |t: usize| Vector3::new(0.01 * t as f64, 0.0, 0.0);
        let mut track: Vec<_> = (0..24).map(|t| hand(truth(t), 0.0)).collect();
        let mut measured = vec![[true; 3]; track.len()];
        for t in 8..16 {
            track[t][0] = track[7][0];
            measured[t][0] = false;
        }
        let model = GraspModel {
            rotation_axis: None,
            wrist_to_grasp_m: None,
            start_approach: None,
        };
        let camera = Matrix3::identity();
        let wrist_only = grasp_track(&track, &camera, &model).unwrap();
        let stuck = wrist_only.grasp[15] - wrist_only.grasp[7];
        assert!(stuck.norm() < 1e-9, "the wrist's grasp froze: {stuck:?}");
        let fusion = GraspFusionConfig {
            enabled: true,
            ..Default::default()
        };
        let fused = grasp_track_fused(&track, &measured, &camera, &model, &fusion).unwrap();
        for t in 1..track.len() {
            let step = fused.grasp[t] - fused.grasp[t - 1];
            assert!(
                (step - Vector3::new(0.01, 0.0, 0.0)).norm() < 1e-9,
                "step {t}: {step:?}"
            );
        }
        // Off, it is the wrist's track.
        let off = GraspFusionConfig::default();
        assert_eq!(
            grasp_track_fused(&track, &measured, &camera, &model, &off),
            Some(wrist_only)
        );
        // Flags of the wrong length are a caller's bug, never silently the wrist's track.
        let short = std::panic::catch_unwind(|| {
            grasp_track_fused(&track, &measured[..3], &camera, &model, &fusion)
        });
        assert!(short.is_err(), "mismatched flags must panic");
    }

    #[test]
    fn fusion_drops_a_wrist_that_jumps_away_from_the_fingertips() {
        // Frame 10's wrist is 8 cm off but still marked measured: the fingertips agree with
        // the previous frame's grasp, so the wrist is the one dropped.
        let mut track: Vec<_> = (0..20)
            .map(|_| hand(Vector3::new(0.4, 0.0, 0.3), 0.0))
            .collect();
        track[10][0][2] += 0.08;
        let measured = vec![[true; 3]; track.len()];
        let model = GraspModel {
            rotation_axis: None,
            wrist_to_grasp_m: None,
            start_approach: None,
        };
        let fusion = GraspFusionConfig {
            enabled: true,
            ..Default::default()
        };
        let fused =
            grasp_track_fused(&track, &measured, &Matrix3::identity(), &model, &fusion).unwrap();
        let jump = (fused.grasp[10] - fused.grasp[9]).norm();
        assert!(jump < 1e-9, "{jump}");
    }

    #[test]
    fn without_a_rotation_axis_the_grasp_moves_with_the_wrist() {
        let track: Vec<_> = (0..5)
            .map(|t| hand(Vector3::new(0.01 * t as f64, 0.0, 0.0), 0.0))
            .collect();
        let model = GraspModel {
            rotation_axis: None,
            wrist_to_grasp_m: None,
            start_approach: None,
        };
        let t = grasp_track(&track, &Matrix3::identity(), &model).unwrap();
        assert!(
            (t.wrist_to_grasp_m - 0.1034).abs() < 1e-3,
            "{}",
            t.wrist_to_grasp_m
        );
        let a = t.actions(false);
        assert!(
            a.iter()
                .all(|s| s.len() == 3 && (s[0] - 0.01).abs() < 1e-12)
        );
        assert!(grasp_track(&[], &Matrix3::identity(), &model).is_none());
    }

    #[test]
    fn fingertips_found_next_to_the_wrist_do_not_set_the_roll() {
        // The first four frames put both tips beside the wrist (what the 64² model did on
        // some pouring demonstrations): the roll must still start at 0 and follow the turn.
        let grasp = Vector3::new(0.45, 0.0, 0.3);
        let mut track: Vec<_> = (0..=20).map(|t| hand(grasp, -0.1 * t as f64)).collect();
        for frame in track.iter_mut().take(4) {
            let wrist = frame[0];
            frame[1] = [wrist[0], wrist[1] + 0.03, wrist[2] - 0.02];
            frame[2] = [wrist[0], wrist[1] + 0.035, wrist[2] - 0.02];
        }
        let model = GraspModel {
            rotation_axis: Some(Vector3::x_axis()),
            wrist_to_grasp_m: None,
            start_approach: None,
        };
        let t = grasp_track(&track, &Matrix3::identity(), &model).unwrap();
        for (i, roll) in t.roll.iter().enumerate().skip(4) {
            let want = -0.1 * i as f64 + 0.4;
            assert!((roll - want).abs() < 1e-9, "frame {i}: {roll} vs {want}");
        }
        let moved = t.grasp[20] - t.grasp[4];
        assert!(moved.norm() < 1e-9, "{moved:?}");
    }

    #[test]
    fn gaps_are_interpolated_and_spikes_filtered() {
        let filled = fill_by_interpolation(&[(1, 1.0), (3, 3.0)], 5);
        assert_eq!(filled, vec![1.0, 1.0, 2.0, 3.0, 3.0]);
        let spiky = [0.0, 0.1, 0.2, 3.0, 0.4, 0.5, 0.6];
        let f = median_filter(&spiky, 2);
        assert!(f.iter().all(|x| *x < 1.0), "{f:?}");
        let ramp: Vec<f64> = (0..10).map(|i| i as f64).collect();
        assert_eq!(median_filter(&ramp, 2), ramp);
    }

    #[test]
    fn a_flipped_frame_does_not_put_the_roll_on_another_branch() {
        // A steady turn to −3.45 rad (through the wrap at −π) with one frame 180° off.
        let measured: Vec<(usize, f64)> = (0..24)
            .map(|t| {
                let mut a = -0.15 * t as f64;
                if t == 10 {
                    a += std::f64::consts::PI;
                }
                (
                    t,
                    (a + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU)
                        - std::f64::consts::PI,
                )
            })
            .collect();
        let kept = continuous_roll(&measured, |_| true);
        assert_eq!(kept.len(), 23, "the flipped frame is dropped");
        for (t, a) in kept {
            assert!((a + 0.15 * t as f64).abs() < 1e-9, "frame {t}: {a}");
        }
    }

    #[test]
    fn the_first_anchor_comes_from_the_opening_second_not_the_first_frame() {
        // Frames 0–3 are 2.8 rad off (tips found on the wrong side), the rest hold still and
        // then turn by −1.5 rad: the result follows the majority, and frames 0–3 are dropped.
        let measured: Vec<(usize, f64)> = (0..40)
            .map(|t| {
                let truth = if t < 25 {
                    -2.8
                } else {
                    -2.8 - 0.1 * (t - 25) as f64
                };
                (t, if t < 4 { 0.0 } else { truth })
            })
            .collect();
        let kept = continuous_roll(&measured, |_| true);
        assert_eq!(kept.first().unwrap().0, 4);
        assert!((kept.last().unwrap().1 - kept.first().unwrap().1 + 1.4).abs() < 1e-9);
    }

    #[test]
    fn an_opening_with_the_hand_seen_upside_down_is_not_the_start() {
        // For 12 of the first 20 frames the tips are found above the wrist (the triangle
        // turned by π, plausible in size); the hand then holds still and turns by −1.2 rad.
        // With the start posture known the roll is taken up from the upright frames.
        let grasp = Vector3::new(0.45, 0.0, 0.3);
        let roll_at = |t: usize| {
            if t < 30 {
                0.0
            } else {
                -0.1 * (t - 30).min(12) as f64
            }
        };
        let track: Vec<_> = (0..50)
            .map(|t| {
                let mut k = hand(grasp, roll_at(t));
                if t < 12 {
                    let flipped = hand(grasp, std::f64::consts::PI);
                    let shift = Vector3::from(k[0]) - Vector3::from(flipped[0]);
                    k = flipped.map(|p| (Vector3::from(p) + shift).into());
                }
                k
            })
            .collect();
        let model = GraspModel {
            rotation_axis: Some(Vector3::x_axis()),
            wrist_to_grasp_m: None,
            start_approach: Some(-Vector3::z_axis()),
        };
        let t = grasp_track(&track, &Matrix3::identity(), &model).unwrap();
        for i in 12..50 {
            let want = roll_at(i) - roll_at(12) + t.roll[12];
            assert!(
                (t.roll[i] - want).abs() < 1e-9,
                "frame {i}: {} vs {want}",
                t.roll[i]
            );
        }
        assert!((t.roll[49] - t.roll[0] + 1.2).abs() < 1e-9, "{:?}", t.roll);
    }
}
