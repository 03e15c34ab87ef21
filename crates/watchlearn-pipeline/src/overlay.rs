//! `watchlearn translate apply --method overlay` and `translate score`: the robot-overlay
//! translator run over episodes (person segmented, removed with the episode's clean plate, the
//! Panda drawn at the tracked grasp in every camera), written in CycleGAN's layout
//! (`<camera>/translated/`), and either translator's frames scored against the paired robot
//! frames (`robot_truth/`) where a simulated episode has them.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, bail};
use image::RgbImage;
use serde::{Deserialize, Serialize};
use tch::Tensor;
use watchlearn_keypoints::KeypointsConfig;
use watchlearn_nn::Runtime;
use watchlearn_overlay::{CleanPlate, OverlayFrame, PersonFrame, RobotPainter, overlay, tcp_pose};
use watchlearn_sim::render::Camera;
use watchlearn_sim::task::TaskKind;

use crate::io::{replace_dir, write_json};
use crate::progress::Progress;
use crate::segment::Segmenter;

/// Distance the two fingertip keypoints sit outside the finger pads together (the thumb's and
/// the index's radii): the grip opening is half of what is left of their distance.
const FINGERTIP_RADII_M: f64 = 0.0095 + 0.0085;
/// The Panda's largest half-opening, m.
const MAX_OPENING_M: f64 = 0.04;
/// Half window of the running median on the grip opening, frames: the fingertips' 3D points
/// are noisy along the optical axis, a grip changes over a second.
const OPENING_MEDIAN_HALF: usize = 10;

/// What `translated.json` says about overlaid frames.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct OverlayInfo {
    pub method: String,
    pub segmenter: PathBuf,
    /// The camera whose keypoint track posed the robot.
    pub track_camera: String,
    pub frames: usize,
    /// Largest TCP position error of the IK solutions, m.
    pub largest_ik_error_m: f64,
    /// Largest joint change between consecutive frames, rad.
    pub largest_joint_step_rad: f64,
    /// Mean time per frame of removal, posing, rendering and compositing (not segmentation), ms.
    pub overlay_ms_per_frame: f64,
    /// The correction of the tracked grasp found by aligning the hand model to the person's
    /// measured surface (none when not aligned, or when no frame allowed it), m.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub hand_offset_m: Option<[f64; 3]>,
    /// Frame-and-camera estimates the correction is the median of.
    #[serde(default)]
    pub hand_offset_estimates: usize,
    /// Where the episode knows the true TCP (simulated): the posed TCP minus the true one,
    /// mean per world axis (the bias) and RMS of the distance, m.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tcp_bias_m: Option<[f64; 3]>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tcp_rms_error_m: Option<f64>,
}

/// Mean signed difference per axis and RMS distance of the posed TCPs to the episode's true
/// ones, where every frame has one.
fn tcp_errors(
    episode: &watchlearn_data::Episode,
    tcp: &[nalgebra::Isometry3<f64>],
) -> Option<([f64; 3], f64)> {
    let truth: Option<Vec<_>> = episode.frames.iter().map(|f| f.ee).collect();
    let truth = truth?;
    let n = truth.len().max(1) as f64;
    let mut bias = nalgebra::Vector3::zeros();
    let mut sq = 0.0;
    for (t, posed) in truth.iter().zip(tcp) {
        let d = posed.translation.vector - nalgebra::Vector3::from(t.pos);
        bias += d / n;
        sq += d.norm_squared() / n;
    }
    Some(([bias.x, bias.y, bias.z], sq.sqrt()))
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// The camera of `episode` with a keypoint track: `preferred` if given, else the first view
/// that has one.
fn track_camera(
    episode: &watchlearn_data::Episode,
    preferred: Option<&str>,
) -> anyhow::Result<String> {
    if let Some(name) = preferred {
        return Ok(name.to_string());
    }
    episode
        .meta
        .views()
        .map(|c| c.name.clone())
        .find(|name| crate::keypoints::track_path(&episode.dir, name).is_file())
        .with_context(|| {
            format!(
                "{}: no keypoint track (keypoints_<camera>.jsonl); the overlay poses the robot \
                 from it: run `keypoints track` first",
                episode.dir.display()
            )
        })
}

/// The robot's TCP (world) and grip opening per frame, from the tracked grasp.
fn robot_track(
    episode: &watchlearn_data::Episode,
    camera: &str,
    config: &KeypointsConfig,
) -> anyhow::Result<(TaskKind, Vec<nalgebra::Isometry3<f64>>, Vec<f64>)> {
    let task: TaskKind = episode.meta.task.parse().map_err(|e: String| {
        anyhow::anyhow!(
            "{}: {e}; the overlay needs the task's start posture",
            episode.dir.join("meta.json").display()
        )
    })?;
    let meta = episode
        .meta
        .camera(camera)
        .with_context(|| format!("{}: no camera '{camera}'", episode.dir.display()))?;
    let track = crate::keypoints::read_track(&episode.dir, camera)?;
    if track.len() != episode.len() {
        bail!(
            "{}: {} tracked frames for {} frames; track the episode again",
            crate::keypoints::track_path(&episode.dir, camera).display(),
            track.len(),
            episode.len()
        );
    }
    let pose = meta.camera_to_world.to_isometry();
    let world_from_camera = pose.rotation.to_rotation_matrix().into_inner();
    let grasp = crate::keypoints::grasp_track(
        &track,
        &world_from_camera,
        crate::keypoints::task_geometry(episode)?,
        &config.actions,
    )
    .with_context(|| format!("{}: camera {camera}", episode.dir.display()))?;
    let origin = pose.translation.vector;
    let tcp = grasp
        .grasp
        .iter()
        .zip(&grasp.roll)
        .map(|(g, roll)| tcp_pose(task, origin + g, *roll))
        .collect();
    let raw: Vec<f64> = track
        .iter()
        .map(|f| match (f[1].xyz_cam, f[2].xyz_cam) {
            (Some(a), Some(b)) => {
                let d = nalgebra::Vector3::from(a) - nalgebra::Vector3::from(b);
                ((d.norm() - FINGERTIP_RADII_M) / 2.0).clamp(0.0, MAX_OPENING_M)
            }
            _ => f64::NAN,
        })
        .collect();
    let opening = (0..raw.len())
        .map(|t| {
            let lo = t.saturating_sub(OPENING_MEDIAN_HALF);
            let hi = (t + OPENING_MEDIAN_HALF + 1).min(raw.len());
            let window: Vec<f64> = raw[lo..hi]
                .iter()
                .copied()
                .filter(|v| v.is_finite())
                .collect();
            if window.is_empty() {
                0.0
            } else {
                median(window)
            }
        })
        .collect();
    Ok((task, tcp, opening))
}

/// Refuses a recording whose camera pose was never given: the overlay draws the robot where
/// the robot frame says, so an identity pose would put it anywhere.
fn check_camera_pose(episode: &watchlearn_data::Episode) -> anyhow::Result<()> {
    let given = episode
        .meta
        .config
        .get("camera_pose")
        .is_some_and(|v| !v.is_null());
    let located = episode.meta.cameras.iter().all(|c| c.calibration.is_some());
    if episode.meta.source == "recording" && !given && !located {
        bail!(
            "{}: the camera's pose in the robot frame is unknown (imported without --camera-pose \
             and no calibration board seen); the overlay needs it to draw the robot: import \
             again with the board in the first frames (`--board FILE`) or `--camera-pose FILE`",
            episode.dir.join("meta.json").display()
        );
    }
    Ok(())
}

/// `watchlearn translate apply --method overlay`.
#[allow(clippy::too_many_arguments)]
pub fn apply_command(
    episodes: &Path,
    segmenter_run: &Path,
    track_camera_name: Option<&str>,
    align: bool,
    config: &KeypointsConfig,
    runtime: &Runtime,
    progress: &dyn Progress,
) -> anyhow::Result<String> {
    let segmenter = Segmenter::load(segmenter_run, runtime.device)?;
    let list = crate::translate::episode_list(episodes)?;
    // Everything is checked before anything is written.
    let mut plans = Vec::new();
    for path in &list {
        let episode = watchlearn_data::Episode::open(path)?;
        check_camera_pose(&episode)?;
        let camera = track_camera(&episode, track_camera_name)?;
        let (task, tcp, opening) = robot_track(&episode, &camera, config)?;
        for view in episode.meta.views() {
            if episode.clean_plate(&view.name)?.is_none() {
                bail!(
                    "{}: no clean plate (the scene without the person); `demos record` writes \
                     one, a recording needs frames without the person: see docs/formats.md",
                    path.join(&view.name)
                        .join(watchlearn_data::episode::CLEAN_PLATE_DIR)
                        .display()
                );
            }
        }
        plans.push((episode, camera, task, tcp, opening));
    }
    let mut frames_done = 0;
    let mut timing = (0.0, 0usize);
    for (episode, camera, _task, tracked, opening) in &plans {
        // Every view's frames read once, the person's masks, and the grasp corrected against
        // their depth; the frames stay in memory (one episode at a time) for drawing below.
        let mut views = Vec::new();
        let mut aligner = watchlearn_overlay::align::HandAligner::new();
        let mut offsets = Vec::new();
        for view in episode.meta.views() {
            let cam = Camera {
                intrinsics: view.intrinsics,
                pose: view.pose(),
            };
            let mut rgbs = Vec::with_capacity(episode.len());
            let mut depths = Vec::with_capacity(episode.len());
            let mut masks = Vec::with_capacity(episode.len());
            for t in 0..episode.len() {
                rgbs.push(episode.rgb(&view.name, t)?);
                depths.push(episode.depth_mm(&view.name, t)?);
            }
            let (plate_rgb, plate_depth) = episode.clean_plate(&view.name)?.expect("checked");
            let plate_tensor = segmenter
                .takes_plate()
                .then(|| crate::images::rgb_tensor(&plate_rgb).unsqueeze(0));
            for batch in rgbs.chunks(16) {
                let batch: Vec<Tensor> = batch.iter().map(crate::images::rgb_tensor).collect();
                let plates = plate_tensor
                    .as_ref()
                    .map(|p| p.expand([batch.len() as i64, -1, -1, -1], false));
                masks.extend(segmenter.masks(
                    &Tensor::stack(&batch, 0),
                    plates.as_ref(),
                    view.intrinsics.fy,
                ));
            }
            if align {
                for (t, (mask, depth)) in masks.iter().zip(&depths).enumerate() {
                    let frame = PersonFrame {
                        width: view.intrinsics.width as usize,
                        height: view.intrinsics.height as usize,
                        rgb: &[],
                        depth_mm: depth.as_raw(),
                        person: mask,
                    };
                    offsets.extend(aligner.offset(&frame, &cam, &tracked[t], opening[t]));
                }
            }
            let plate = CleanPlate::full(plate_rgb.into_raw(), plate_depth.into_raw());
            views.push((view, cam, rgbs, depths, masks, plate));
        }
        // Without a single estimate (the segmenter found the person nowhere near the grasp)
        // the robot is drawn at the tracked grasp as it is, and translated.json says so.
        let hand_offset = watchlearn_overlay::align::median_offset(&offsets);
        if align && hand_offset.is_none() {
            tracing::warn!(
                "{}: the person was never seen near the tracked grasp in depth; the robot is \
                 drawn at the tracked grasp without the correction",
                episode.dir.display()
            );
        }
        let tcp: Vec<nalgebra::Isometry3<f64>> = tracked
            .iter()
            .map(|p| {
                let mut p = *p;
                p.translation.vector += hand_offset.unwrap_or_default();
                p
            })
            .collect();
        let errors = tcp_errors(episode, &tcp);
        for (view, cam, rgbs, depths, masks, plate) in &views {
            let bar = progress.bar(episode.len() as u64, &view.name);
            let mut painter = RobotPainter::new();
            let (mut worst_ik, mut worst_step) = (0.0f64, 0.0f64);
            let mut seconds = 0.0;
            let dir = episode.dir.join(&view.name).join("translated");
            replace_dir(&dir, |temp| {
                for (t, ((rgb, depth), mask)) in rgbs.iter().zip(depths).zip(masks).enumerate() {
                    let started = Instant::now();
                    let input = OverlayFrame {
                        frame: PersonFrame {
                            width: rgb.width() as usize,
                            height: rgb.height() as usize,
                            rgb: rgb.as_raw(),
                            depth_mm: depth.as_raw(),
                            person: mask,
                        },
                        plate,
                        camera: cam,
                        tcp: tcp[t],
                        opening: opening[t],
                    };
                    let (out, report) = overlay(&mut painter, &input)?;
                    seconds += started.elapsed().as_secs_f64();
                    worst_ik = worst_ik.max(report.position_error_m);
                    worst_step = worst_step.max(report.largest_joint_step_rad);
                    let file = temp.join(format!("{t:06}.png"));
                    RgbImage::from_raw(rgb.width(), rgb.height(), out)
                        .expect("the overlay keeps the frame's size")
                        .save(&file)
                        .with_context(|| format!("cannot write {}", file.display()))?;
                    bar.inc(1);
                }
                write_json(
                    &temp.join("translated.json"),
                    &OverlayInfo {
                        method: "overlay".into(),
                        segmenter: std::path::absolute(segmenter_run)
                            .unwrap_or(segmenter_run.to_path_buf()),
                        track_camera: camera.clone(),
                        frames: episode.len(),
                        largest_ik_error_m: worst_ik,
                        largest_joint_step_rad: worst_step,
                        overlay_ms_per_frame: seconds * 1000.0 / episode.len().max(1) as f64,
                        hand_offset_m: hand_offset.map(|o| [o.x, o.y, o.z]),
                        hand_offset_estimates: offsets.len(),
                        tcp_bias_m: errors.map(|e| e.0),
                        tcp_rms_error_m: errors.map(|e| e.1),
                    },
                )
            })?;
            bar.finish();
            timing.0 += seconds;
            timing.1 += episode.len();
            frames_done += episode.len();
        }
    }
    Ok(format!(
        "overlaid {frames_done} frames of {} episode(s) ({:.1} ms per frame for removal, posing, \
         rendering and compositing) with segmenter {}",
        list.len(),
        timing.0 * 1000.0 / timing.1.max(1) as f64,
        segmenter_run.display()
    ))
}

/// Paired scores of one camera's translated frames against its `robot_truth` frames.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct PairedScores {
    pub camera: String,
    pub frames: usize,
    pub ssim: f64,
    pub psnr_db: f64,
}

/// `watchlearn translate score`: SSIM and PSNR of every camera's `translated/` frames (either
/// translator's) against the paired robot frames of simulated episodes (`demos record
/// --robot-truth`), per camera over all episodes. Translated frames of another size than the
/// truth are resized to it first.
pub fn score_command(episodes: &Path) -> anyhow::Result<Vec<PairedScores>> {
    let list = crate::translate::episode_list(episodes)?;
    score_pairs(&list, &list)
}

/// The translated frames of `translated`'s episodes scored against the robot frames of
/// `truth`'s, episode by episode (the same demonstrations, e.g. of two runs one of which
/// recorded the robot's frames).
pub(crate) fn score_pairs(
    translated: &[PathBuf],
    truth: &[PathBuf],
) -> anyhow::Result<Vec<PairedScores>> {
    let mut per_camera: std::collections::BTreeMap<String, (Vec<Tensor>, Vec<Tensor>)> =
        Default::default();
    for (path, truth_path) in translated.iter().zip(truth) {
        let translated_episode = watchlearn_data::Episode::open(path)?;
        let episode = watchlearn_data::Episode::open(truth_path)?;
        for view in episode.meta.views() {
            if !episode.has_robot_truth(&view.name) {
                bail!(
                    "{}: camera {} has no robot_truth frames (record with `demos record \
                     --robot-truth`)",
                    truth_path.display(),
                    view.name
                );
            }
            let translated_dir = path.join(&view.name).join("translated");
            if !translated_dir.is_dir() {
                bail!(
                    "{}: no translated frames (run `translate apply`)",
                    translated_dir.display()
                );
            }
            let entry = per_camera.entry(view.name.clone()).or_default();
            for t in 0..episode.len() {
                let truth = episode.robot_truth(&view.name, t)?;
                let file = translated_episode.frame_path(&view.name, "translated", t);
                let mut translated = crate::images::load_image_rgb(&file)?;
                if translated.dimensions() != truth.dimensions() {
                    translated = image::imageops::resize(
                        &translated,
                        truth.width(),
                        truth.height(),
                        image::imageops::FilterType::Triangle,
                    );
                }
                entry.0.push(crate::images::rgb_tensor(&translated));
                entry.1.push(crate::images::rgb_tensor(&truth));
            }
        }
    }
    Ok(per_camera
        .into_iter()
        .map(|(camera, (a, b))| {
            let (a, b) = (Tensor::stack(&a, 0), Tensor::stack(&b, 0));
            PairedScores {
                frames: a.size()[0] as usize,
                ssim: watchlearn_translate::scores::ssim(&a, &b),
                psnr_db: watchlearn_translate::scores::psnr(&a, &b),
                camera,
            }
        })
        .collect())
}
