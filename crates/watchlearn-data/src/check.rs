//! `watchlearn data check`: validation of an episode or a dataset beyond what opening it
//! checks: every stream has one image per frame of the right size and type, the intrinsics
//! describe a plausible camera, depth is mostly valid, and time runs forward at the stated rate.

use std::path::{Path, PathBuf};

use image::{ColorType, ImageDecoder, ImageReader};

use crate::episode::{Episode, list_episodes};

/// How bad a finding is: errors make the data unusable, warnings deserve a look.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Severity {
    Warning,
    Error,
}

#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Finding {
    pub severity: Severity,
    pub path: PathBuf,
    pub message: String,
}

/// Per-camera figures of one episode.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct CameraSummary {
    pub name: String,
    pub width: u32,
    pub height: u32,
    /// Fraction of depth pixels with a reading, over the sampled frames.
    pub valid_depth: f64,
    pub depth_frames_sampled: usize,
}

#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct EpisodeCheck {
    pub dir: PathBuf,
    pub frames: usize,
    pub fps: f64,
    pub cameras: Vec<CameraSummary>,
    pub findings: Vec<Finding>,
}

/// Depth frames decoded per camera to estimate the valid fraction (evenly spaced).
const DEPTH_SAMPLES: usize = 20;
/// Below this valid-depth fraction a camera gets a warning.
const MIN_VALID_DEPTH: f64 = 0.5;

fn finding(severity: Severity, path: &Path, message: impl Into<String>) -> Finding {
    Finding {
        severity,
        path: path.to_path_buf(),
        message: message.into(),
    }
}

/// Checks `dir`: an episode, or a directory of episodes (each checked; leftovers of interrupted
/// writes reported).
pub fn check(dir: &Path) -> Result<Vec<EpisodeCheck>, crate::DataError> {
    if dir.join("meta.json").is_file() {
        return Ok(vec![check_episode(dir)]);
    }
    let episodes = list_episodes(dir)?;
    let mut out: Vec<EpisodeCheck> = episodes.iter().map(|e| check_episode(e)).collect();
    let partial: Vec<PathBuf> = std::fs::read_dir(dir)
        .map_err(|cause| crate::DataError::Io {
            path: dir.to_path_buf(),
            cause,
        })?
        .filter_map(|e| e.ok())
        .filter(|e| e.file_name().to_string_lossy().starts_with(".partial-"))
        .map(|e| e.path())
        .collect();
    if episodes.is_empty() || !partial.is_empty() {
        let mut findings = Vec::new();
        if episodes.is_empty() {
            findings.push(finding(
                Severity::Error,
                dir,
                "no episodes (no meta.json here or in a subdirectory)",
            ));
        }
        for p in partial {
            findings.push(finding(
                Severity::Warning,
                &p,
                "leftover of an interrupted write (safe to delete)",
            ));
        }
        out.push(EpisodeCheck {
            dir: dir.to_path_buf(),
            frames: 0,
            fps: 0.0,
            cameras: Vec::new(),
            findings,
        });
    }
    Ok(out)
}

fn header(path: &Path) -> Result<((u32, u32), ColorType), String> {
    let decoder = ImageReader::open(path)
        .map_err(|e| e.to_string())?
        .with_guessed_format()
        .map_err(|e| e.to_string())?
        .into_decoder()
        .map_err(|e| e.to_string())?;
    Ok((decoder.dimensions(), decoder.color_type()))
}

pub fn check_episode(dir: &Path) -> EpisodeCheck {
    let mut findings = Vec::new();
    let episode = match Episode::open(dir) {
        Ok(e) => e,
        Err(e) => {
            findings.push(finding(Severity::Error, dir, e.to_string()));
            return EpisodeCheck {
                dir: dir.to_path_buf(),
                frames: 0,
                fps: 0.0,
                cameras: Vec::new(),
                findings,
            };
        }
    };
    let meta_path = dir.join("meta.json");
    let n = episode.len();
    if n == 0 {
        findings.push(finding(Severity::Error, dir, "no frames"));
    }
    if !(episode.meta.fps.is_finite() && episode.meta.fps > 0.0) {
        findings.push(finding(
            Severity::Error,
            &meta_path,
            format!("fps {} is not positive", episode.meta.fps),
        ));
    }
    if episode.meta.cameras.is_empty() {
        findings.push(finding(Severity::Error, &meta_path, "no cameras"));
    }

    let mut cameras = Vec::new();
    for camera in &episode.meta.cameras {
        let k = camera.intrinsics;
        let cam_dir = dir.join(&camera.name);
        if let Err(e) = k.validate() {
            findings.push(finding(
                Severity::Error,
                &meta_path,
                format!("camera '{}': {e}", camera.name),
            ));
        } else {
            let (w, h) = (f64::from(k.width), f64::from(k.height));
            let hfov = 2.0 * (w / (2.0 * k.fx)).atan().to_degrees();
            if !(10.0..=150.0).contains(&hfov) {
                findings.push(finding(
                    Severity::Warning,
                    &meta_path,
                    format!(
                        "camera '{}': horizontal field of view {hfov:.0}° is implausible",
                        camera.name
                    ),
                ));
            }
            if !(0.5..=2.0).contains(&(k.fx / k.fy)) {
                findings.push(finding(
                    Severity::Warning,
                    &meta_path,
                    format!("camera '{}': fx / fy = {:.2}", camera.name, k.fx / k.fy),
                ));
            }
            if !(0.0..=w).contains(&k.cx) || !(0.0..=h).contains(&k.cy) {
                findings.push(finding(
                    Severity::Warning,
                    &meta_path,
                    format!(
                        "camera '{}': principal point ({:.1}, {:.1}) outside the {}×{} image",
                        camera.name, k.cx, k.cy, k.width, k.height
                    ),
                ));
            }
        }
        if !(camera.depth_scale_m.is_finite() && camera.depth_scale_m > 0.0) {
            findings.push(finding(
                Severity::Error,
                &meta_path,
                format!(
                    "camera '{}': depth_scale_m {}",
                    camera.name, camera.depth_scale_m
                ),
            ));
        }

        // Every stream: one image per frame, right size and pixel type.
        let mut streams = vec![("rgb", true), ("depth", true)];
        if camera.has_labels {
            streams.push(("labels", true));
        }
        if cam_dir.join("translated").is_dir() {
            streams.push(("translated", false)); // translated frames have the run's size
        }
        if cam_dir.join(crate::episode::ROBOT_TRUTH_STREAM).is_dir() {
            streams.push((crate::episode::ROBOT_TRUTH_STREAM, true));
        }
        if cam_dir.join(crate::episode::CLEAN_PLATE_DIR).is_dir()
            && let Err(e) = episode.clean_plate(&camera.name)
        {
            findings.push(finding(Severity::Error, &cam_dir, e.to_string()));
        }
        for (stream, sized_like_camera) in streams {
            let stream_dir = cam_dir.join(stream);
            let files = std::fs::read_dir(&stream_dir)
                .map(|r| {
                    r.filter_map(|e| e.ok())
                        .filter(|e| e.path().extension().is_some_and(|x| x == "png"))
                        .count()
                })
                .unwrap_or(0);
            if files != n {
                findings.push(finding(
                    Severity::Error,
                    &stream_dir,
                    format!("{files} images for {n} frames"),
                ));
            }
            let mut first_size = None;
            for i in 0..n {
                let path = episode.frame_path(&camera.name, stream, i);
                if !path.is_file() {
                    if files == n {
                        findings.push(finding(Severity::Error, &path, "missing"));
                    }
                    continue;
                }
                let ((w, h), color) = match header(&path) {
                    Ok(x) => x,
                    Err(e) => {
                        findings.push(finding(Severity::Error, &path, e));
                        continue;
                    }
                };
                let expected_size = if sized_like_camera {
                    (k.width, k.height)
                } else {
                    *first_size.get_or_insert((w, h))
                };
                if (w, h) != expected_size {
                    findings.push(finding(
                        Severity::Error,
                        &path,
                        format!("{w}×{h}, expected {}×{}", expected_size.0, expected_size.1),
                    ));
                }
                let type_ok = match stream {
                    "depth" => color == ColorType::L16,
                    "labels" => color == ColorType::L8,
                    _ => matches!(color, ColorType::Rgb8 | ColorType::Rgba8),
                };
                if !type_ok {
                    findings.push(finding(
                        Severity::Error,
                        &path,
                        format!("{color:?} pixels, not what a {stream} image holds"),
                    ));
                }
            }
        }

        // Valid depth over evenly spaced frames.
        let samples: Vec<usize> = if n == 0 {
            Vec::new()
        } else {
            let k = DEPTH_SAMPLES.min(n);
            (0..k).map(|j| j * (n - 1) / (k - 1).max(1)).collect()
        };
        let (mut valid, mut total, mut sampled) = (0u64, 0u64, 0usize);
        for &i in &samples {
            if let Ok(d) = episode.depth_mm(&camera.name, i) {
                valid += d.pixels().filter(|p| p[0] != 0).count() as u64;
                total += d.pixels().len() as u64;
                sampled += 1;
            }
        }
        let valid_depth = if total > 0 {
            valid as f64 / total as f64
        } else {
            0.0
        };
        if sampled > 0 && valid_depth < MIN_VALID_DEPTH {
            findings.push(finding(
                Severity::Warning,
                &cam_dir.join("depth"),
                format!(
                    "only {:.0} % of depth pixels have a reading (over {sampled} frames)",
                    valid_depth * 100.0
                ),
            ));
        }
        cameras.push(CameraSummary {
            name: camera.name.clone(),
            width: k.width,
            height: k.height,
            valid_depth,
            depth_frames_sampled: sampled,
        });
    }

    // Time: strictly increasing, at about the stated rate; sensor stamps monotonic.
    let frames_path = dir.join("frames.jsonl");
    let times: Vec<f64> = episode.frames.iter().map(|f| f.time_s).collect();
    if let Some(i) = times
        .windows(2)
        .position(|w| w[1].partial_cmp(&w[0]) != Some(std::cmp::Ordering::Greater))
    {
        findings.push(finding(
            Severity::Error,
            &frames_path,
            format!(
                "time_s does not increase at frame {} ({} → {})",
                i + 1,
                times[i],
                times[i + 1]
            ),
        ));
    } else if times.len() > 2 && episode.meta.fps > 0.0 {
        let mut gaps: Vec<f64> = times.windows(2).map(|w| w[1] - w[0]).collect();
        gaps.sort_by(f64::total_cmp);
        let median = gaps[gaps.len() / 2];
        let period = 1.0 / episode.meta.fps;
        if (median - period).abs() > 0.1 * period {
            findings.push(finding(
                Severity::Warning,
                &frames_path,
                format!(
                    "median frame interval {:.1} ms, fps {} says {:.1} ms",
                    median * 1e3,
                    episode.meta.fps,
                    period * 1e3
                ),
            ));
        }
        let long = gaps.iter().filter(|&&g| g > 1.5 * period).count();
        if long > 0 {
            findings.push(finding(
                Severity::Warning,
                &frames_path,
                format!("{long} gaps longer than 1.5 frame intervals (dropped frames)"),
            ));
        }
    }
    let streams: std::collections::BTreeSet<&String> = episode
        .frames
        .iter()
        .flat_map(|f| f.stamps_ns.keys())
        .collect();
    for stream in streams {
        let stamps: Vec<Option<u64>> = episode
            .frames
            .iter()
            .map(|f| f.stamps_ns.get(stream).copied())
            .collect();
        if stamps.iter().any(Option::is_none) {
            findings.push(finding(
                Severity::Warning,
                &frames_path,
                format!("'{stream}' stamps missing on some frames"),
            ));
        } else if let Some(i) = stamps.windows(2).position(|w| w[1] <= w[0]) {
            findings.push(finding(
                Severity::Error,
                &frames_path,
                format!("'{stream}' stamps do not increase at frame {}", i + 1),
            ));
        }
    }
    let action_dim = episode.meta.action_names.len();
    if action_dim > 0 {
        for f in &episode.frames {
            if let Some(a) = &f.action
                && a.len() != action_dim
            {
                findings.push(finding(
                    Severity::Error,
                    &frames_path,
                    format!(
                        "frame {}: {} action values, action_names has {action_dim}",
                        f.index,
                        a.len()
                    ),
                ));
                break;
            }
        }
    }
    EpisodeCheck {
        dir: dir.to_path_buf(),
        frames: n,
        fps: episode.meta.fps,
        cameras,
        findings,
    }
}
