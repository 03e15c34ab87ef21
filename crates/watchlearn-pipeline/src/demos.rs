//! `watchlearn demos record|stats`: demonstrations from the simulator into episodes, and the
//! success rates of the demonstrators.

use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use image::{GrayImage, ImageBuffer, Luma, RgbImage};
use watchlearn_data::{
    CameraMeta, EpisodeMeta, EpisodeWriter, FORMAT_NAME, FORMAT_VERSION, FrameRecord,
    Keypoint2dRecord, PoseRecord, full_size_camera_name, list_episodes, remove_partial_episodes,
};
use watchlearn_sim::arm::clamp_action;
use watchlearn_sim::demonstrator::{
    Demonstrator, DemonstratorKind, HumanDemonstrator, HumanMotionConfig,
};
use watchlearn_sim::embodiment::{Embodiment, KEYPOINT_NAMES};
use watchlearn_sim::env::{Env, EnvConfig, Obs};
use watchlearn_sim::geometry::CameraIntrinsics;
use watchlearn_sim::scene::labels;
use watchlearn_sim::task::{Task, TaskKind, TasksConfig};

use crate::config::Config;
use crate::progress::Progress;

/// Everything `demos record` needs.
#[derive(Debug, Clone)]
pub struct RecordRequest {
    pub env: EnvConfig,
    pub demonstrator: DemonstratorKind,
    pub motion: HumanMotionConfig,
    pub episodes: usize,
    pub first_seed: u64,
    pub out: PathBuf,
    /// Instead of the task: move the held object by this much (metres) and stop (Table 1).
    pub translate_m: Option<[f64; 3]>,
    /// Also write each frame as the robot would show it (`robot_truth/`): the paired ground
    /// truth the translators are scored against.
    pub robot_truth: bool,
    /// The first this many episodes start from the nominal start whatever `env`'s start
    /// offset (`[run] nominal_demos`): spread starts rarely come near the nominal one, which the
    /// evaluation's 0 cm trials start from every time.
    pub nominal_episodes: usize,
}

/// The demonstrator that normally drives an embodiment: the simulated person drives the hand,
/// the IK oracle the robot.
pub fn default_demonstrator(embodiment: Embodiment) -> DemonstratorKind {
    match embodiment {
        Embodiment::Robot => DemonstratorKind::Oracle,
        Embodiment::Human => DemonstratorKind::Human,
    }
}

fn episode_name(index: usize) -> String {
    format!("episode_{index:04}")
}

fn images(
    view: &watchlearn_sim::env::CameraView,
) -> (RgbImage, ImageBuffer<Luma<u16>, Vec<u16>>, GrayImage) {
    let (w, h) = (view.width as u32, view.height as u32);
    let rgb = RgbImage::from_raw(w, h, view.rgb.clone()).expect("view buffers match their size");
    let depth = ImageBuffer::from_raw(w, h, view.depth_mm.clone()).expect("depth matches size");
    let labels = GrayImage::from_raw(
        w,
        h,
        view.labels.iter().map(|&l| l.min(255) as u8).collect(),
    )
    .expect("labels match size");
    (rgb, depth, labels)
}

fn frame_record(obs: &Obs, action: Option<Vec<f64>>) -> FrameRecord {
    let s = &obs.state;
    FrameRecord {
        index: 0,
        time_s: s.time_s,
        ee: Some(PoseRecord::from_isometry(&s.tcp)),
        theta: Some(s.theta),
        opening: Some(s.opening),
        held: Some(s.held),
        joints: obs.joints.map(|q| q.to_vec()),
        action,
        keypoints_world: Some(
            obs.keypoints_world
                .iter()
                .map(|p| [p.x, p.y, p.z])
                .collect(),
        ),
        keypoints_2d: obs
            .views
            .iter()
            .map(|v| (v, v.name.name().to_string()))
            .chain(
                obs.full_views
                    .iter()
                    .map(|v| (v, full_size_camera_name(v.name.name()))),
            )
            .map(|(v, name)| {
                let kps = v
                    .keypoints
                    .iter()
                    .map(|k| Keypoint2dRecord {
                        uv: k.uv,
                        depth_m: k.depth_m,
                        visible: k.visible,
                    })
                    .collect();
                (name, kps)
            })
            .collect(),
        success: Some(s.success),
        stamps_ns: Default::default(),
    }
}

/// Each camera's pose found from the calibration board before an episode (by camera name), as
/// a real camera would be located: the board rendered at `cameras.calibration`'s size, its
/// tags detected, the pose fitted. Empty when calibration is off (the true poses are stated).
fn locate_cameras(
    env: &mut Env,
    seed: u64,
) -> anyhow::Result<std::collections::BTreeMap<String, watchlearn_calibrate::CameraFix>> {
    let calibration = env.config().cameras.calibration;
    let mut fixes = std::collections::BTreeMap::new();
    if !calibration.enabled {
        return Ok(fixes);
    }
    let board = watchlearn_calibrate::DEFAULT_BOARD;
    let intrinsics = calibration.intrinsics();
    for view in env.observe_calibration(&board) {
        let tags = watchlearn_calibrate::detect_tags(
            &view.rgb,
            view.width,
            view.height,
            &CALIBRATION_DETECT,
        )?;
        let fix = watchlearn_calibrate::locate_camera(&board, &intrinsics, &[tags]).with_context(
            || {
                format!(
                    "seed {seed}, camera {}: locating the camera from the calibration board",
                    view.name.name()
                )
            },
        )?;
        fixes.insert(view.name.name().to_string(), fix);
    }
    Ok(fixes)
}

/// The board's frames are large (1920×1080 by default): quads are found at half size, the
/// corners refined at full size.
const CALIBRATION_DETECT: watchlearn_calibrate::DetectOptions =
    watchlearn_calibrate::DetectOptions { decimate: 2.0 };

fn episode_meta(
    env: &Env,
    request: &RecordRequest,
    seed: u64,
    frames: usize,
    success: bool,
    fixes: &std::collections::BTreeMap<String, watchlearn_calibrate::CameraFix>,
) -> EpisodeMeta {
    let config = env.config();
    EpisodeMeta {
        format: FORMAT_NAME.into(),
        version: FORMAT_VERSION,
        task: config.task.name().into(),
        embodiment: config.embodiment.name().into(),
        source: match request.demonstrator {
            DemonstratorKind::Oracle => "oracle".into(),
            DemonstratorKind::Human => "human".into(),
        },
        seed: Some(seed),
        fps: 1.0 / watchlearn_sim::arm::CONTROL_DT,
        frame_count: frames,
        success: Some(success),
        cameras: env
            .cameras()
            .iter()
            .map(|rig| (rig, rig.name.name().to_string(), rig.camera.intrinsics))
            .chain(
                (config.cameras.full_size > 0)
                    .then(|| {
                        env.cameras().iter().map(|rig| {
                            (
                                rig,
                                full_size_camera_name(rig.name.name()),
                                CameraIntrinsics::d435_square(config.cameras.full_size),
                            )
                        })
                    })
                    .into_iter()
                    .flatten(),
            )
            .map(|(rig, name, intrinsics)| {
                let truth = PoseRecord::from_isometry(&rig.camera.pose.0);
                let fix = fixes.get(rig.name.name());
                CameraMeta {
                    name,
                    intrinsics,
                    camera_to_world: fix
                        .map_or(truth, |f| PoseRecord::from_isometry(&f.camera_to_world)),
                    depth_scale_m: 0.001,
                    jitter: config
                        .cameras
                        .jitter
                        .enabled
                        .then(|| (rig.tilt.into(), rig.offset.into())),
                    has_labels: true,
                    calibration: fix.map(|f| {
                        crate::calibrate::calibration_record(
                            &watchlearn_calibrate::DEFAULT_BOARD,
                            f,
                        )
                    }),
                    true_camera_to_world: fix.map(|_| truth),
                }
            })
            .collect(),
        keypoint_names: KEYPOINT_NAMES.iter().map(|s| s.to_string()).collect(),
        action_names: config
            .task
            .action_names()
            .iter()
            .map(|s| s.to_string())
            .collect(),
        labels: labels::NAMES
            .iter()
            .map(|(id, name)| (*id, name.to_string()))
            .collect(),
        units: EpisodeMeta::standard_units(),
        config: serde_json::json!({
            "env": config,
            "demonstrator": request.demonstrator,
            "human_motion": request.motion,
            "translate_m": request.translate_m,
        }),
        created_by: format!("watchlearn {}", env!("CARGO_PKG_VERSION")),
    }
}

/// One recorded episode: its frames, whether the task succeeded, and how far the cameras'
/// poses found from the board are from the truth (largest over the cameras: metres, degrees;
/// none when calibration is off).
#[derive(Debug, Clone, Copy)]
pub struct Recorded {
    pub frames: usize,
    pub success: bool,
    pub pose_error: Option<(f64, f64)>,
}

/// Records one episode into `dir` (atomically).
pub fn record_episode(
    env: &mut Env,
    request: &RecordRequest,
    seed: u64,
    dir: &Path,
) -> anyhow::Result<Recorded> {
    let mut obs = env.reset(seed);
    let fixes = locate_cameras(env, seed)?;
    let mut demo = match request.translate_m {
        Some(d) => Demonstrator::Human(Box::new(HumanDemonstrator::translation(
            env.task(),
            d,
            request.motion,
            seed,
        ))),
        None => Demonstrator::new(request.demonstrator, env.task(), request.motion, seed),
    };
    let mut writer = EpisodeWriter::create(dir)?;
    // The clean plate, as a camera running before the person walks in would record it.
    for view in env.observe_clean_plate() {
        let (rgb, depth, _) = images(&view);
        writer.write_clean_plate(view.name.name(), &rgb, &depth)?;
    }
    loop {
        for view in &obs.views {
            let (rgb, depth, labels) = images(view);
            writer.write_images(view.name.name(), &rgb, &depth, Some(&labels))?;
        }
        if request.robot_truth {
            for view in env.observe_robot_stand_in() {
                let (rgb, _, _) = images(&view);
                writer.write_robot_truth(view.name.name(), &rgb)?;
            }
        }
        for view in &obs.full_views {
            let (rgb, depth, labels) = images(view);
            let name = full_size_camera_name(view.name.name());
            writer.write_images(&name, &rgb, &depth, Some(&labels))?;
        }
        if obs.state.done || demo.finished() {
            writer.push_frame(frame_record(&obs, None))?;
            break;
        }
        // Recorded as executed: clamped to the task's bounds.
        let bounds = env.task().action_bounds();
        let action: Vec<f64> = demo
            .act(env.task())
            .iter()
            .zip(&bounds)
            .map(|(a, b)| clamp_action([*a], &[*b])[0])
            .collect();
        writer.push_frame(frame_record(&obs, Some(action.clone())))?;
        obs = env.step(&action)?.obs;
    }
    let (frames, success) = (writer.frame_count(), obs.state.success);
    let pose_error = (!fixes.is_empty()).then(|| {
        env.cameras()
            .iter()
            .filter_map(|rig| {
                let fix = fixes.get(rig.name.name())?;
                Some(watchlearn_calibrate::pose_error(
                    &fix.camera_to_world,
                    &rig.camera.pose.0,
                ))
            })
            .fold((0.0f64, 0.0f64), |w, e| (w.0.max(e.0), w.1.max(e.1)))
    });
    writer.finish(episode_meta(env, request, seed, frames, success, &fixes))?;
    Ok(Recorded {
        frames,
        success,
        pose_error,
    })
}

/// `watchlearn demos record`.
pub fn record(request: &RecordRequest, progress: &dyn Progress) -> anyhow::Result<String> {
    let out = &request.out;
    if out.is_file() {
        bail!("{}: is a file, not a directory", out.display());
    }
    let removed = remove_partial_episodes(out)?;
    if removed > 0 {
        tracing::info!(
            "removed {removed} unfinished episode(s) left in {}",
            out.display()
        );
    }
    if out.is_dir() {
        let existing = list_episodes(out)?;
        if !existing.is_empty() {
            bail!(
                "{}: already holds {} episode(s); choose an empty folder",
                out.display(),
                existing.len()
            );
        }
    }
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    let mut env = Env::new(request.env.clone())?;
    let mut nominal_env = if request.nominal_episodes > 0 {
        let mut config = request.env.clone();
        config.tasks = config.tasks.with_offset_cm(0.0);
        Some(Env::new(config)?)
    } else {
        None
    };
    let bar = progress.bar(request.episodes as u64, "episodes");
    let (mut successes, mut frames) = (0, 0);
    let mut worst_pose: Option<(f64, f64)> = None;
    for i in 0..request.episodes {
        let seed = request.first_seed + i as u64;
        let env = match &mut nominal_env {
            Some(nominal) if i < request.nominal_episodes => nominal,
            _ => &mut env,
        };
        let recorded = record_episode(env, request, seed, &out.join(episode_name(i)))?;
        successes += usize::from(recorded.success);
        frames += recorded.frames;
        if let Some((moved, turned)) = recorded.pose_error {
            let w = worst_pose.get_or_insert((0.0f64, 0.0f64));
            *w = (w.0.max(moved), w.1.max(turned));
        }
        bar.inc(1);
    }
    bar.finish();
    Ok(format!(
        "recorded {} {} {} episode(s) ({} frames, {} successful) in {}{}",
        request.episodes,
        request.env.task.name(),
        request.env.embodiment.name(),
        frames,
        successes,
        out.display(),
        match worst_pose {
            Some((moved, turned)) => format!(
                "; cameras located from the calibration board, at most {:.2} mm and {:.3}° from \
                 their true poses",
                moved * 1000.0,
                turned
            ),
            None => String::new(),
        }
    ))
}

/// Runs one demonstration without rendering; returns whether it succeeded.
pub fn run_demo(
    task: TaskKind,
    tasks: &TasksConfig,
    embodiment: Embodiment,
    demonstrator: DemonstratorKind,
    motion: HumanMotionConfig,
    seed: u64,
) -> anyhow::Result<bool> {
    let mut t = Task::reset(task, tasks, embodiment, seed)?;
    let mut demo = Demonstrator::new(demonstrator, &t, motion, seed);
    let mut state = t.state();
    while !state.done {
        let action = demo.act(&t);
        state = t.step(&action)?;
    }
    Ok(state.success)
}

/// One row of `demos stats`.
#[derive(Debug, Clone, serde::Serialize)]
pub struct StatsRow {
    pub task: TaskKind,
    pub embodiment: Embodiment,
    pub demonstrator: DemonstratorKind,
    pub offset_cm: f64,
    pub successes: usize,
    pub trials: usize,
}

/// The cells of `demos stats`: every task × embodiment × offset, `trials` seeds each.
#[derive(Debug, Clone)]
pub struct StatsGrid {
    pub tasks: Vec<TaskKind>,
    pub embodiments: Vec<Embodiment>,
    pub offsets: Vec<f64>,
    pub trials: usize,
}

/// `watchlearn demos stats`: success rates of both demonstrators over seeds, per task and
/// start offset, physics only (the cameras do not change the outcome).
pub fn stats(
    config: &Config,
    grid: &StatsGrid,
    threads: usize,
    progress: &dyn Progress,
) -> anyhow::Result<Vec<StatsRow>> {
    let trials = grid.trials;
    let mut cells = Vec::new();
    for &task in &grid.tasks {
        for &embodiment in &grid.embodiments {
            for &offset_cm in &grid.offsets {
                cells.push((task, embodiment, offset_cm));
            }
        }
    }
    let bar = progress.bar((cells.len() * trials) as u64, "episodes");
    let base_seed = config.runtime.seed;
    let mut rows = Vec::new();
    for (task, embodiment, offset_cm) in cells {
        let tasks_config = config.tasks().with_offset_cm(offset_cm);
        let demonstrator = default_demonstrator(embodiment);
        let seeds: Vec<u64> = (0..trials as u64).map(|i| base_seed + i).collect();
        let chunk = seeds.len().div_ceil(threads.max(1)).max(1);
        let outcomes: Vec<anyhow::Result<bool>> = std::thread::scope(|scope| {
            let handles: Vec<_> = seeds
                .chunks(chunk)
                .map(|part| {
                    let (tasks_config, bar) = (&tasks_config, &bar);
                    scope.spawn(move || {
                        part.iter()
                            .map(|&seed| {
                                let r = run_demo(
                                    task,
                                    tasks_config,
                                    embodiment,
                                    demonstrator,
                                    config.human,
                                    seed,
                                );
                                bar.inc(1);
                                r
                            })
                            .collect::<Vec<_>>()
                    })
                })
                .collect();
            handles
                .into_iter()
                .flat_map(|h| h.join().expect("demo thread panicked"))
                .collect()
        });
        let mut successes = 0;
        for outcome in outcomes {
            successes += usize::from(outcome?);
        }
        rows.push(StatsRow {
            task,
            embodiment,
            demonstrator,
            offset_cm,
            successes,
            trials,
        });
    }
    bar.finish();
    Ok(rows)
}

/// The rows of [`stats`] as a Markdown table.
pub fn stats_table(rows: &[StatsRow]) -> String {
    let mut text = String::from(
        "| task | embodiment | demonstrator | offset (cm) | success |\n|---|---|---|---|---|\n",
    );
    for r in rows {
        text += &format!(
            "| {} | {} | {} | {} | {}/{} ({:.0} %) |\n",
            r.task.name(),
            r.embodiment.name(),
            match r.demonstrator {
                DemonstratorKind::Oracle => "oracle",
                DemonstratorKind::Human => "human",
            },
            r.offset_cm,
            r.successes,
            r.trials,
            100.0 * r.successes as f64 / r.trials.max(1) as f64
        );
    }
    text
}

#[cfg(test)]
mod tests {
    use super::*;

    fn request(offset_cm: f64, episodes: usize, nominal: usize, out: PathBuf) -> RecordRequest {
        let mut env = EnvConfig {
            embodiment: Embodiment::Human,
            ..EnvConfig::default()
        };
        env.cameras.size = 32;
        env.cameras.views.truncate(1);
        env.tasks = env.tasks.with_offset_cm(offset_cm);
        RecordRequest {
            env,
            demonstrator: DemonstratorKind::Human,
            motion: HumanMotionConfig::default(),
            episodes,
            first_seed: 40,
            out,
            translate_m: None,
            robot_truth: false,
            nominal_episodes: nominal,
        }
    }

    fn frames(dir: &Path, episode: usize) -> String {
        std::fs::read_to_string(dir.join(episode_name(episode)).join("frames.jsonl")).unwrap()
    }

    #[test]
    fn the_first_nominal_episodes_are_those_of_the_nominal_start_the_rest_are_spread() {
        let root = tempfile::tempdir().unwrap();
        let (mixed, nominal, spread) = (
            root.path().join("mixed"),
            root.path().join("nominal"),
            root.path().join("spread"),
        );
        let quiet = crate::progress::NoProgress;
        record(&request(5.0, 2, 1, mixed.clone()), &quiet).unwrap();
        record(&request(0.0, 1, 0, nominal.clone()), &quiet).unwrap();
        record(&request(5.0, 2, 0, spread.clone()), &quiet).unwrap();
        // Same seeds: episode 0 is the nominal start's, episode 1 the spread start's.
        assert_eq!(frames(&mixed, 0), frames(&nominal, 0));
        assert_ne!(frames(&mixed, 0), frames(&spread, 0));
        assert_eq!(frames(&mixed, 1), frames(&spread, 1));
    }
}
