//! `watchlearn bc train` and `watchlearn eval`: behaviour cloning from episodes (their own robot
//! frames or translated ones; true or keypoint-tracked actions), and success rates in the
//! simulator per start offset.

use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use serde::{Deserialize, Serialize};
use tch::{Kind, Tensor, nn};
use watchlearn_data::Episode;
use watchlearn_eval::{
    BcController, BlindController, CellResult, Controller, EnsembleController, OracleController,
};
use watchlearn_nn::{Adam, Runtime};
use watchlearn_policy::bc::{DemoTensors, train};
use watchlearn_policy::{ActionNormaliser, BcConfig, BcPolicy, BlindReplay};
use watchlearn_sim::env::EnvConfig;
use watchlearn_sim::task::TaskKind;

use crate::images::{load_image_rgb, rgb_tensor};
use crate::io::write_json;
use crate::progress::Progress;
use crate::run_folder::{
    BC_RUN, KeepRow, RecordPaths, RunFolder, first_rows, path_for_record, path_from_record,
};

const WEIGHTS: &str = "policy.safetensors";
const OPTIMIZER: &str = "optimizer.safetensors";
const LOSSES: &str = "losses.csv";

pub use watchlearn_data::{ActionStream, ImageStream};

/// What a BC run records about itself.
#[derive(Debug, Clone, Serialize, Deserialize)]
struct PolicyRun {
    task: TaskKind,
    cameras: Vec<String>,
    image_size: [i64; 2],
    images: ImageStream,
    actions: ActionStream,
    action_camera: String,
    /// How `demos`, `adapted_to` and `encoder_init` read (older records: as given).
    #[serde(default)]
    paths: RecordPaths,
    demos: Vec<PathBuf>,
    normaliser: ActionNormaliser,
    config: BcConfig,
    epochs_done: usize,
    /// Unpaired robot images the batch-norm statistics were re-estimated on (`bc adapt`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    adapted_to: Option<PathBuf>,
    /// The keypoint run whose backbone the encoders started from (`--encoder-init`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    encoder_init: Option<PathBuf>,
    /// With `[bc] odometry`: the displacement-since-start input's scaling, fitted on the
    /// demonstrations' running sums of actions.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    odometry: Option<ActionNormaliser>,
    /// With `[bc] position`: the position input's scaling, fitted on the demonstrations'
    /// positions (start plus running sum of actions).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    position: Option<ActionNormaliser>,
}

/// Per step of one demonstration, the displacement since its start: the running sum of the
/// actions before that step (zero at step 0), what the robot's proprioception measures as its
/// TCP (and gripper angle) minus where it began.
fn displacements(actions: &[Vec<f64>]) -> Vec<Vec<f64>> {
    let dim = actions.first().map_or(0, Vec::len);
    let mut sum = vec![0.0; dim];
    actions
        .iter()
        .map(|a| {
            let before = sum.clone();
            for (s, x) in sum.iter_mut().zip(a) {
                *s += x;
            }
            before
        })
        .collect()
}

/// The odometry input's scaling: the demonstrations' range of each displacement, and at least
/// ±1 cm (or ±0.01 rad) about its centre, so that a component the demonstrations barely moved
/// cannot blow a robot's small drift up to a huge input.
fn fit_odometry(rows: &[Vec<f64>]) -> ActionNormaliser {
    let fitted = ActionNormaliser::fit(rows);
    let (min, max) = fitted
        .min
        .iter()
        .zip(&fitted.max)
        .map(|(a, b)| {
            let (centre, half) = (0.5 * (a + b), (0.5 * (b - a)).max(0.01));
            (centre - half, centre + half)
        })
        .unzip();
    ActionNormaliser { min, max }
}

/// The head's non-image input (`BcConfig::proprio_width`): each present input's rows
/// normalised, side by side in the config's order; `None` when the policy takes none.
fn proprio_tensor(inputs: &[(Option<&ActionNormaliser>, &[Vec<f64>])]) -> Option<Tensor> {
    let columns: Vec<Tensor> = inputs
        .iter()
        .filter_map(|(normaliser, rows)| {
            normaliser.map(|n| {
                let flat: Vec<f64> = rows.iter().flatten().copied().collect();
                n.normalise(&Tensor::from_slice(&flat).view([rows.len() as i64, n.dim() as i64]))
                    .to_kind(Kind::Float)
            })
        })
        .collect();
    (!columns.is_empty()).then(|| Tensor::cat(&columns, 1))
}

/// Demonstrations loaded from episodes.
struct LoadedDemos {
    task: TaskKind,
    cameras: Vec<String>,
    views: Vec<Tensor>,
    /// Per episode, its actions in order.
    actions: Vec<Vec<Vec<f64>>>,
    /// Per episode (as `actions`), where the grasp was at step 0 in the robot frame (and, for
    /// pouring, its tilt 0), when asked for.
    starts: Vec<Vec<f64>>,
    /// Per step of every episode in `actions`' order: whether its frames showed a hand (a
    /// tracked step without one is gap filling, not a motion seen, and is not trained on).
    seen: Vec<bool>,
}

/// `items` where `keep` is true (`keep` as long as `items`).
fn kept<T: Clone>(items: &[T], keep: &[bool]) -> Vec<T> {
    items
        .iter()
        .zip(keep)
        .filter(|(_, k)| **k)
        .map(|(i, _)| i.clone())
        .collect()
}

/// Where an episode's grasp began in the robot frame, as wide as its actions: the recorded TCP
/// for the true actions; for tracked ones the track's start (`keypoints track`) moved by the
/// overlay's hand correction when the episode was overlaid, since that correction is what
/// put the drawn robot where the person's hand was.
fn episode_start(
    episode: &Episode,
    source: ActionStream,
    camera: &str,
    dim: usize,
) -> anyhow::Result<Vec<f64>> {
    let position = match source {
        ActionStream::Truth => episode
            .frames
            .first()
            .and_then(|f| f.ee)
            .map(|ee| ee.pos)
            .with_context(|| {
                format!(
                    "{}: frame 0 has no recorded TCP; [bc] position needs it with true actions",
                    episode.dir.display()
                )
            })?,
        ActionStream::Keypoints => {
            let mut start = episode.tracked_start(camera)?;
            // CycleGAN's translated.json has no hand offset; the overlay's may have none
            // either (no frame allowed the alignment).
            #[derive(Deserialize)]
            struct Translated {
                #[serde(default)]
                hand_offset_m: Option<[f64; 3]>,
            }
            let info = episode.dir.join(camera).join("translated/translated.json");
            if info.is_file() {
                let translated: Translated = crate::io::read_json(&info)?;
                for (s, o) in start
                    .iter_mut()
                    .zip(translated.hand_offset_m.unwrap_or_default())
                {
                    *s += o;
                }
            }
            start
        }
    };
    let mut start = position.to_vec();
    start.resize(dim, 0.0);
    Ok(start)
}

pub(crate) fn episode_dirs(dirs: &[PathBuf]) -> anyhow::Result<Vec<PathBuf>> {
    let mut all = Vec::new();
    for dir in dirs {
        if dir.join("meta.json").is_file() {
            all.push(dir.clone());
        } else {
            let list = watchlearn_data::list_episodes(dir)?;
            if list.is_empty() {
                bail!("{}: no episodes", dir.display());
            }
            all.extend(list);
        }
    }
    Ok(all)
}

/// An episode's actions from `source` (the recorded ones, or tracked ones of `camera`).
pub(crate) fn episode_actions(
    episode: &Episode,
    source: ActionStream,
    camera: &str,
) -> anyhow::Result<Vec<Vec<f64>>> {
    Ok(match source {
        ActionStream::Truth => episode.recorded_actions(),
        ActionStream::Keypoints => episode.tracked_actions(camera)?,
    })
}

/// Frame `t` of `camera` in an episode, from `images`; translated frames must exist.
pub(crate) fn frame_path(
    episode: &Path,
    camera: &str,
    images: ImageStream,
    t: usize,
) -> anyhow::Result<PathBuf> {
    let folder = match images {
        ImageStream::Rgb => "rgb",
        ImageStream::Translated => "translated",
        ImageStream::TranslatedAndRgb => {
            bail!(
                "{}: translated+rgb is two image streams; pick one",
                episode.display()
            )
        }
    };
    let file = episode
        .join(camera)
        .join(folder)
        .join(format!("{t:06}.png"));
    if images == ImageStream::Translated && !file.is_file() {
        bail!(
            "{}: missing (run `translate apply` on the episode first)",
            file.display()
        );
    }
    Ok(file)
}

fn load_demos(
    dirs: &[PathBuf],
    images: ImageStream,
    actions: ActionStream,
    action_camera: &str,
    with_starts: bool,
) -> anyhow::Result<LoadedDemos> {
    let mut task = None;
    let mut cameras: Option<Vec<String>> = None;
    let mut per_view: Vec<Vec<Tensor>> = Vec::new();
    let mut all_actions = Vec::new();
    let mut starts = Vec::new();
    let mut seen = Vec::new();
    for path in episode_dirs(dirs)? {
        let episode = Episode::open(&path)?;
        let kind: TaskKind = episode
            .meta
            .task
            .parse()
            .map_err(|e: String| anyhow::anyhow!("{}: {e}", path.display()))?;
        if *task.get_or_insert(kind) != kind {
            bail!(
                "{}: a {} episode among {:?} ones",
                path.display(),
                kind.name(),
                task
            );
        }
        let names: Vec<String> = episode.meta.views().map(|c| c.name.clone()).collect();
        if cameras.get_or_insert_with(|| names.clone()) != &names {
            bail!(
                "{}: cameras {names:?} differ from the other episodes'",
                path.display()
            );
        }
        let acts = episode_actions(&episode, actions, action_camera)?;
        let steps = acts.len().min(episode.len().saturating_sub(1));
        if steps == 0 {
            bail!("{}: no actions", path.display());
        }
        if acts.iter().any(|a| a.len() != kind.action_dim()) {
            bail!(
                "{}: actions must have {} components ({})",
                path.display(),
                kind.action_dim(),
                kind.action_names().join(", ")
            );
        }
        per_view.resize_with(names.len(), Vec::new);
        let start = if with_starts {
            episode_start(&episode, actions, action_camera, kind.action_dim())?
        } else {
            Vec::new()
        };
        let hand = match actions {
            ActionStream::Truth => vec![true; steps],
            ActionStream::Keypoints => episode.tracked_steps_with_hand(action_camera)?,
        };
        for &stream in images.streams() {
            seen.extend_from_slice(&hand[..steps]);
            for (v, camera) in names.iter().enumerate() {
                for t in 0..steps {
                    let file = frame_path(&path, camera, stream, t)?;
                    per_view[v].push(rgb_tensor(&load_image_rgb(&file)?));
                }
            }
            all_actions.push(acts[..steps].to_vec());
            starts.push(start.clone());
        }
    }
    let views = per_view
        .iter()
        .map(|frames| Tensor::stack(frames, 0))
        .collect();
    Ok(LoadedDemos {
        task: task.expect("at least one episode"),
        cameras: cameras.expect("at least one episode"),
        views,
        actions: all_actions,
        starts,
        seen,
    })
}

/// What to train a BC policy on, besides `[bc]`.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct BcRequest {
    pub demos: Vec<PathBuf>,
    pub out: PathBuf,
    pub images: ImageStream,
    pub actions: ActionStream,
    pub action_camera: String,
    /// A `keypoints train` run whose backbone starts every view's encoder.
    pub encoder_init: Option<PathBuf>,
    pub resume: bool,
}

/// `watchlearn bc train`.
pub fn bc_train_command(
    config: &BcConfig,
    request: &BcRequest,
    runtime: &Runtime,
    progress: &dyn Progress,
) -> anyhow::Result<String> {
    let fraction = config.action_range_fraction;
    if !(fraction > 0.0 && fraction <= 1.0) {
        bail!("[bc] action_range_fraction = {fraction}: must be in (0, 1]");
    }
    let out = &request.out;
    let (folder, mut run) = RunFolder::open::<PolicyRun>(out, &BC_RUN, request.resume)?;
    let (demos, images, actions, action_camera) = match &run {
        Some(r) => (
            r.demos
                .iter()
                .map(|p| path_from_record(out, r.paths, p))
                .collect(),
            r.images,
            r.actions,
            r.action_camera.clone(),
        ),
        None => (
            request.demos.clone(),
            request.images,
            request.actions,
            request.action_camera.clone(),
        ),
    };
    let with_position = run.as_ref().map_or(config.position, |r| r.config.position);
    let loaded = load_demos(&demos, images, actions, &action_camera, with_position)?;
    let rows: Vec<Vec<f64>> = loaded.actions.iter().flatten().cloned().collect();
    // Each step's displacement since its episode began, for the odometry input's scaling and
    // its tensor (a few thousand rows: cheap enough to build whether or not the run uses it).
    let displaced: Vec<Vec<f64>> = loaded
        .actions
        .iter()
        .flat_map(|a| displacements(a))
        .collect();
    // And where it was (`[bc] position`): each episode's start plus that displacement.
    let positions: Vec<Vec<f64>> = if with_position {
        loaded
            .actions
            .iter()
            .zip(&loaded.starts)
            .flat_map(|(a, start)| {
                displacements(a)
                    .into_iter()
                    .map(|d| d.iter().zip(start).map(|(d, s)| d + s).collect())
                    .collect::<Vec<Vec<f64>>>()
            })
            .collect()
    } else {
        Vec::new()
    };
    // Steps whose frames showed no hand are left out (all kept for the simulator's hand).
    let (rows, displaced, positions, views) = if loaded.seen.iter().all(|&k| k) {
        (
            rows,
            displaced,
            positions,
            loaded
                .views
                .iter()
                .map(Tensor::shallow_clone)
                .collect::<Vec<_>>(),
        )
    } else {
        let index: Vec<i64> = (0..loaded.seen.len() as i64)
            .filter(|&i| loaded.seen[i as usize])
            .collect();
        if index.is_empty() {
            bail!("no demonstration step shows a hand in both its frames: nothing to learn from");
        }
        let index = Tensor::from_slice(&index);
        let positions = if with_position {
            kept(&positions, &loaded.seen)
        } else {
            positions
        };
        (
            kept(&rows, &loaded.seen),
            kept(&displaced, &loaded.seen),
            positions,
            loaded
                .views
                .iter()
                .map(|v| v.index_select(0, &index))
                .collect(),
        )
    };
    let size = views[0].size();
    let mut state = match run.take() {
        Some(mut r) => {
            r.config.epochs = config.epochs;
            r
        }
        None => PolicyRun {
            odometry: config.odometry.then(|| fit_odometry(&displaced)),
            position: config.position.then(|| fit_odometry(&positions)),
            task: loaded.task,
            cameras: loaded.cameras.clone(),
            image_size: [size[2], size[3]],
            images,
            actions,
            action_camera,
            paths: RecordPaths::RunFolder,
            demos: demos
                .iter()
                .map(|p| path_for_record(out, p))
                .collect::<anyhow::Result<_>>()?,
            normaliser: ActionNormaliser::fit_within(&rows, config.action_range_fraction),
            config: config.clone(),
            epochs_done: 0,
            adapted_to: None,
            encoder_init: match &request.encoder_init {
                Some(p) => Some(path_for_record(out, p)?),
                None => None,
            },
        },
    };
    let flat: Vec<f64> = rows.iter().flatten().copied().collect();
    let dim = state.normaliser.dim() as i64;
    let data = DemoTensors {
        views: views.iter().map(|v| v.to_device(runtime.device)).collect(),
        actions: state
            .normaliser
            .normalise(&Tensor::from_slice(&flat).view([rows.len() as i64, dim]))
            .to_kind(Kind::Float)
            .to_device(runtime.device),
        proprio: proprio_tensor(&[
            (state.odometry.as_ref(), &displaced),
            (state.position.as_ref(), &positions),
        ])
        .map(|t| t.to_device(runtime.device)),
    };
    if state.config.odometry != state.odometry.is_some()
        || state.config.position != state.position.is_some()
    {
        bail!(
            "{}: [bc] odometry = {}, position = {} but the run has scalings for {}",
            folder.record_path().display(),
            state.config.odometry,
            state.config.position,
            match (state.odometry.is_some(), state.position.is_some()) {
                (true, true) => "both",
                (true, false) => "odometry only",
                (false, true) => "position only",
                (false, false) => "neither",
            }
        );
    }
    // Seeded here, not only at start-up: inside `watchlearn run` earlier stages draw from the
    // same generator, and BC's transfer to the robot is sensitive to it (two initialisations
    // on the same data: 100 / 86 / 55 % and 0 / 1 / 2 %), so it must not depend on which
    // stages ran (or were cached) first.
    tch::manual_seed(runtime.seed as i64 ^ state.epochs_done as i64);
    let mut vs = nn::VarStore::new(runtime.device);
    let policy = BcPolicy::new(&vs.root(), state.config.clone(), state.cameras.len(), dim);
    if state.epochs_done == 0
        && let Some(run) = &state.encoder_init
    {
        let run = path_from_record(out, state.paths, run);
        init_encoders_from_keypoints(&vs, &run, &state.config)?;
    }
    let mut adam = Adam::new(&vs, state.config.learning_rate);
    if request.resume && state.epochs_done > 0 {
        vs.load(out.join(WEIGHTS))
            .with_context(|| format!("cannot load {}", out.join(WEIGHTS).display()))?;
        adam.load(&out.join(OPTIMIZER))
            .with_context(|| format!("cannot load {}", out.join(OPTIMIZER).display()))?;
    }
    let losses = folder.log(
        LOSSES,
        "epoch,loss",
        request
            .resume
            .then_some(&first_rows(state.epochs_done) as KeepRow),
    )?;
    tracing::info!(
        "{} samples from {} episodes ({} image stream(s)), {} views of {}×{}, {} actions, device {}",
        data.len(),
        loaded.actions.len() / images.streams().len(),
        images.streams().len(),
        state.cameras.len(),
        size[3],
        size[2],
        dim,
        runtime.device_label()
    );
    let first = state.epochs_done;
    let bar = progress.bar(state.config.epochs.saturating_sub(first) as u64, "epochs");
    let history = train(&policy, &mut adam, &data, first, |epoch, loss, adam| {
        folder.save_files(&[
            (WEIGHTS, &|p: &Path| Ok(vs.save(p)?)),
            (OPTIMIZER, &|p: &Path| Ok(adam.save(p)?)),
        ])?;
        losses.append(&format!("{epoch},{loss:.6}"))?;
        state.epochs_done = epoch;
        folder.save_record(&state)?;
        tracing::info!("epoch {epoch}: loss {loss:.5}");
        bar.inc(1);
        crate::progress::stop_point(progress)?;
        anyhow::Ok(())
    })?;
    bar.finish();
    Ok(format!(
        "trained {} epochs; final loss {}; policy in {}",
        history.len(),
        history
            .last()
            .map_or("-".into(), |l| format!("{l:.5} (normalised actions)")),
        out.display()
    ))
}

/// Starts a fresh policy's encoders from a keypoint run's backbone (see
/// `watchlearn_policy::bc::init_encoders_from`).
fn init_encoders_from_keypoints(
    vs: &nn::VarStore,
    run: &Path,
    config: &BcConfig,
) -> anyhow::Result<()> {
    let (keypoint_vars, model) = super::keypoints::load_model(run, tch::Device::Cpu)
        .with_context(|| format!("BC encoders from {}", run.display()))?;
    let backbone = model.config.backbone;
    if backbone != config.backbone {
        bail!(
            "BC encoders from {}: its backbone is {backbone:?}, [bc] backbone is {:?}",
            run.display(),
            config.backbone
        );
    }
    // The weights `load_model` has just read, not a second read of the checkpoint.
    let tensors: Vec<(String, Tensor)> = keypoint_vars.variables().into_iter().collect();
    let copied = watchlearn_policy::bc::init_encoders_from(vs, &tensors)
        .with_context(|| format!("BC encoders from {}", run.display()))?;
    tracing::info!("encoders start from {} ({copied} tensors)", run.display());
    Ok(())
}

/// The frames a BC run learnt from.
pub(crate) fn trained_on_images(dir: &Path) -> anyhow::Result<ImageStream> {
    Ok(RunFolder::read::<PolicyRun>(dir, &BC_RUN)?.images)
}

/// `watchlearn bc adapt RUN --images DIR`: AdaBN (Li et al., "Revisiting batch normalization
/// for practical domain adaptation", 2017). A policy trained on CycleGAN's translations acts on
/// the robot's own images, whose statistics differ (the translations are noisier and blurrier);
/// re-estimating each encoder's batch-norm statistics on unpaired robot images — no actions
/// needed, the translator's robot training set will do — moves the features back to where the
/// trained layers expect them. Weights other than the running statistics are unchanged.
pub fn adapt_command(dir: &Path, images: &Path, runtime: &Runtime) -> anyhow::Result<String> {
    let (folder, mut run) = RunFolder::existing::<PolicyRun>(dir, &BC_RUN)?;
    tch::manual_seed(runtime.seed as i64);
    let mut vs = nn::VarStore::new(runtime.device);
    let dim = run.normaliser.dim() as i64;
    let policy = BcPolicy::new(&vs.root(), run.config.clone(), run.cameras.len(), dim);
    vs.load(dir.join(WEIGHTS))
        .with_context(|| format!("cannot load {}", dir.join(WEIGHTS).display()))?;
    let entries: Vec<PathBuf> = std::fs::read_dir(images)
        .with_context(|| format!("cannot list {}", images.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .collect();
    let (h, w) = (run.image_size[0] as u32, run.image_size[1] as u32);
    let mut views = Vec::new();
    for camera in &run.cameras {
        let suffix = format!("_{camera}.png");
        let mut files: Vec<&PathBuf> = entries
            .iter()
            .filter(|p| {
                p.file_name()
                    .is_some_and(|n| n.to_string_lossy().ends_with(&suffix))
            })
            .collect();
        files.sort();
        if files.is_empty() {
            bail!(
                "{}: no images named *{suffix} (the policy sees camera {camera})",
                images.display()
            );
        }
        let tensors = files
            .iter()
            .map(|f| {
                let mut image = load_image_rgb(f)?;
                if image.dimensions() != (w, h) {
                    image = image::imageops::resize(
                        &image,
                        w,
                        h,
                        image::imageops::FilterType::Triangle,
                    );
                }
                Ok(rgb_tensor(&image))
            })
            .collect::<anyhow::Result<Vec<_>>>()?;
        views.push(Tensor::stack(&tensors, 0).to_device(runtime.device));
    }
    let n = views.iter().map(|v| v.size()[0]).min().unwrap_or(0);
    let data = DemoTensors {
        views: views.iter().map(|v| v.narrow(0, 0, n)).collect(),
        actions: Tensor::zeros([n, dim], (Kind::Float, runtime.device)),
        proprio: None,
    };
    watchlearn_policy::bc::recalibrate_batch_norm(
        &policy,
        &data,
        watchlearn_policy::bc::recalibration_passes(n, run.config.batch_size),
    );
    // Before the weights go in, so that nothing can fail between them and their record.
    let adapted_to = match run.paths {
        RecordPaths::RunFolder => path_for_record(dir, images)?,
        RecordPaths::WorkingDirectory => images.to_path_buf(),
    };
    folder.save_files(&[(WEIGHTS, &|p: &Path| Ok(vs.save(p)?))])?;
    run.adapted_to = Some(adapted_to);
    folder.save_record(&run)?;
    Ok(format!(
        "re-estimated batch-norm statistics of {} on {n} images per camera from {}",
        dir.display(),
        images.display()
    ))
}

/// The task and image size (H, W) a policy was trained on.
type TrainedOn = (TaskKind, [i64; 2]);

/// A controller from a `--policy` argument: `oracle`, `blind:RUN` (the mean demonstration of
/// BC run RUN, replayed open loop), a BC run directory, an online run, `sampled:RUN`, or
/// `ensemble:A,B,…` (the mean action of two or more of these, trained on one task and size).
/// A policy to evaluate.
#[derive(Debug, Clone, PartialEq)]
pub enum PolicySpec {
    /// The scripted robot demonstrator (IK waypoints): the ceiling.
    Oracle,
    /// The mean demonstration of a BC run's training data replayed open loop, no images: the
    /// floor any closed-loop policy must beat.
    Blind(PathBuf),
    /// A `bc train` run.
    Bc(PathBuf),
    /// A `sqil train` / `raq train` run, acting with its mean action.
    Online(PathBuf),
    /// An online run acting with actions drawn from its policy, as in training.
    Sampled(PathBuf),
    /// The members' actions averaged (two or more policies, none an ensemble).
    Ensemble(Vec<PolicySpec>),
}

impl PolicySpec {
    /// A run folder as a policy: an online run if it has `online.json`, else a BC run.
    pub fn trained(dir: &Path) -> Self {
        if super::online::is_online_run(dir) {
            Self::Online(dir.to_path_buf())
        } else {
            Self::Bc(dir.to_path_buf())
        }
    }
}

impl std::str::FromStr for PolicySpec {
    type Err = anyhow::Error;
    /// `oracle`, `blind:RUN`, `sampled:RUN`, `ensemble:A,B,…` or a run folder.
    fn from_str(text: &str) -> anyhow::Result<Self> {
        if text == "oracle" {
            return Ok(Self::Oracle);
        }
        if let Some(list) = text.strip_prefix("ensemble:") {
            // How many members, and none an ensemble, is `ensemble`'s check at evaluation.
            let members = list
                .split(',')
                .map(|m| {
                    if m.is_empty() {
                        bail!("policy {text}: members are comma-separated policies, not empty");
                    }
                    m.parse()
                })
                .collect::<anyhow::Result<Vec<_>>>()?;
            return Ok(Self::Ensemble(members));
        }
        if let Some(dir) = text.strip_prefix("sampled:") {
            if !super::online::is_online_run(Path::new(dir)) {
                bail!("policy {text}: sampled: takes a `sqil train`/`raq train` run");
            }
            return Ok(Self::Sampled(dir.into()));
        }
        if let Some(dir) = text.strip_prefix("blind:") {
            return Ok(Self::Blind(dir.into()));
        }
        Ok(Self::trained(Path::new(text)))
    }
}

impl std::fmt::Display for PolicySpec {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Oracle => f.write_str("oracle"),
            Self::Blind(d) => write!(f, "blind:{}", d.display()),
            Self::Bc(d) | Self::Online(d) => write!(f, "{}", d.display()),
            Self::Sampled(d) => write!(f, "sampled:{}", d.display()),
            Self::Ensemble(members) => {
                let names: Vec<String> = members.iter().map(ToString::to_string).collect();
                write!(f, "ensemble:{}", names.join(","))
            }
        }
    }
}

fn controller(
    spec: &PolicySpec,
    env_cameras: &[&str],
    runtime: &Runtime,
) -> anyhow::Result<(Box<dyn Controller>, Option<TrainedOn>)> {
    let dir = match spec {
        PolicySpec::Oracle => return Ok((Box::new(OracleController), None)),
        PolicySpec::Ensemble(list) => return ensemble(spec, list, env_cameras, runtime),
        PolicySpec::Online(dir) | PolicySpec::Sampled(dir) => {
            let (mut c, task, size) = super::online::controller(dir, env_cameras, runtime)?;
            if matches!(spec, PolicySpec::Sampled(_)) {
                c.sampled = Some(runtime.seed);
                c.label = format!("{}, sampled actions", c.label);
            }
            return Ok((Box::new(c), Some((task, [i64::from(size); 2]))));
        }
        PolicySpec::Blind(dir) | PolicySpec::Bc(dir) => dir,
    };
    bc_controller(spec, dir, env_cameras, runtime)
}

/// The members of an ensemble, all trained on one task and image size.
fn ensemble(
    spec: &PolicySpec,
    list: &[PolicySpec],
    env_cameras: &[&str],
    runtime: &Runtime,
) -> anyhow::Result<(Box<dyn Controller>, Option<TrainedOn>)> {
    let mut members = Vec::new();
    let mut shape: Option<TrainedOn> = None;
    let mut all_bc = true;
    if list.len() < 2 || list.iter().any(|m| matches!(m, PolicySpec::Ensemble(_))) {
        bail!("policy {spec}: an ensemble needs two or more members, none an ensemble");
    }
    for member in list {
        let (c, trained_on) = controller(member, env_cameras, runtime)?;
        all_bc &= c.name().starts_with("BC");
        match (shape, trained_on) {
            (Some(a), Some(b)) if a != b => bail!(
                "policy {spec}: {member} was trained on {} at {}×{}, the first member on {} at {}×{}",
                b.0.name(),
                b.1[0],
                b.1[1],
                a.0.name(),
                a.1[0],
                a.1[1]
            ),
            (None, Some(b)) => shape = Some(b),
            _ => {}
        }
        members.push(c);
    }
    let label = format!(
        "{} of {}",
        if all_bc { "BC ensemble" } else { "ensemble" },
        members.len()
    );
    Ok((Box::new(EnsembleController { members, label }), shape))
}

/// A BC run's policy, or (`Blind`) the replay of its demonstrations' mean.
fn bc_controller(
    spec: &PolicySpec,
    dir: &Path,
    env_cameras: &[&str],
    runtime: &Runtime,
) -> anyhow::Result<(Box<dyn Controller>, Option<TrainedOn>)> {
    let blind = matches!(spec, PolicySpec::Blind(_));
    if !RunFolder::holds_run(dir, &BC_RUN) {
        bail!(
            "policy {spec}: {} holds no {} (expected oracle, blind:RUN, a `bc train` run, a `sqil train`/`raq train` run or sampled:RUN)",
            dir.display(),
            BC_RUN.record
        );
    }
    let run: PolicyRun = RunFolder::read(dir, &BC_RUN)?;
    let shape = Some((run.task, run.image_size));
    if blind {
        let demos: Vec<PathBuf> = run
            .demos
            .iter()
            .map(|p| path_from_record(dir, run.paths, p))
            .collect();
        let loaded_actions: Vec<Vec<Vec<f64>>> = episode_dirs(&demos)?
            .iter()
            .map(|p| episode_actions(&Episode::open(p)?, run.actions, &run.action_camera))
            .collect::<anyhow::Result<_>>()?;
        let replay = BlindReplay::from_demonstrations(&loaded_actions);
        return Ok((Box::new(BlindController(replay)), shape));
    }
    let mut vs = nn::VarStore::new(runtime.device);
    let policy = BcPolicy::new(
        &vs.root(),
        run.config.clone(),
        run.cameras.len(),
        run.normaliser.dim() as i64,
    );
    vs.load(dir.join(WEIGHTS))
        .with_context(|| format!("cannot load {}", dir.join(WEIGHTS).display()))?;
    let view_indices = run
        .cameras
        .iter()
        .map(|c| {
            env_cameras.iter().position(|e| e == c).with_context(|| {
                format!(
                    "{}: camera {c} is not a simulator camera",
                    dir.join(BC_RUN.record).display()
                )
            })
        })
        .collect::<anyhow::Result<_>>()?;
    Ok((
        Box::new(BcController {
            policy,
            normaliser: run.normaliser,
            view_indices,
            device: runtime.device,
            label: format!("BC ({})", dir.display()),
            odometry: run.odometry.clone(),
            position: run.position.clone(),
            starts: Vec::new(),
        }),
        shape,
    ))
}

/// Options of `watchlearn eval`.
#[derive(Debug, Clone)]
pub struct EvalRequest {
    pub policies: Vec<PolicySpec>,
    pub task: Option<TaskKind>,
    pub offsets_cm: Vec<f64>,
    pub trials: usize,
    pub batch: usize,
    pub out: Option<PathBuf>,
    /// Rollout GIFs of the first `gifs` trials per policy and offset (needs `out`).
    pub gifs: usize,
    pub gif_camera: Option<String>,
    /// Seed of trial 0 at every offset (trial i uses `first_seed + i`): the test block's
    /// start unless choosing on validation trials (`docs/evaluation.md`).
    pub first_seed: u64,
    /// Policies see the robot re-rendered over itself at its measured joints (the test-time
    /// half of the robot overlay, `watchlearn_eval::RerenderedRobot`).
    pub rerender_robot: bool,
}

/// `watchlearn eval`: the robustness table of every `--policy`, same seeds for all.
pub fn eval_command(
    base: &EnvConfig,
    request: &EvalRequest,
    runtime: &Runtime,
    threads: usize,
    progress: &dyn Progress,
) -> anyhow::Result<EvalTable> {
    let mut cells: Vec<CellResult> = Vec::new();
    // `oracle` without --task takes the task of a BC run evaluated with it.
    let mut known: Option<TrainedOn> = None;
    if request.gifs > 0 && request.out.is_none() {
        bail!("rollout GIFs need an output path for the table (they go beside it)");
    }
    let names: Vec<&str> = base.cameras.views.iter().map(|v| v.name()).collect();
    let gif_view = match &request.gif_camera {
        Some(c) => names
            .iter()
            .position(|n| n == c)
            .with_context(|| format!("GIF camera {c}: not one of {names:?}"))?,
        None => 0,
    };
    for (p, spec) in request.policies.iter().enumerate() {
        let (mut controller, shape) = controller(spec, &names, runtime)?;
        if request.rerender_robot {
            controller = Box::new(watchlearn_eval::RerenderedRobot::new(controller, 0));
        }
        let mut env = base.clone();
        env.embodiment = watchlearn_sim::embodiment::Embodiment::Robot;
        match (shape, request.task) {
            (Some((task, size)), requested) => {
                if requested.is_some_and(|t| t != task) {
                    bail!(
                        "policy {spec} was trained on {}, not on the task asked for",
                        task.name()
                    );
                }
                env.task = task;
                env.cameras.size = size[0] as u32;
                known.get_or_insert((task, size));
            }
            (None, Some(task)) => env.task = task,
            (None, None) => match known {
                Some((task, size)) => {
                    env.task = task;
                    env.cameras.size = size[0] as u32;
                }
                None => bail!("policy {spec}: give the task (or list a BC run before it)"),
            },
        }
        let bar = progress.bar(
            (request.trials * request.offsets_cm.len()) as u64,
            "episodes",
        );
        let mut frames: std::collections::BTreeMap<(usize, usize), Vec<image::RgbImage>> =
            Default::default();
        let result = watchlearn_eval::evaluate_observed(
            &env,
            controller.as_mut(),
            &request.offsets_cm,
            request.trials,
            request.first_seed,
            request.batch,
            threads,
            || bar.inc(1),
            |offset, trial, obs| {
                if trial < request.gifs {
                    let o = request
                        .offsets_cm
                        .iter()
                        .position(|x| *x == offset)
                        .unwrap_or(0);
                    let v = &obs.views[gif_view];
                    if let Some(img) =
                        image::RgbImage::from_raw(v.width as u32, v.height as u32, v.rgb.clone())
                    {
                        frames.entry((o, trial)).or_default().push(img);
                    }
                }
            },
        )?;
        bar.finish();
        if let (Some(out), false) = (&request.out, frames.is_empty()) {
            let dir = out.with_file_name(format!(
                "{}-gifs",
                out.file_name()
                    .map_or("eval".into(), |n| n.to_string_lossy())
            ));
            std::fs::create_dir_all(&dir)
                .with_context(|| format!("cannot create {}", dir.display()))?;
            let name = result
                .first()
                .map_or("policy".into(), |c| slug(&c.controller));
            for ((o, trial), images) in frames {
                let path = dir.join(format!(
                    "{p}-{name}-{}cm-trial{trial}.gif",
                    request.offsets_cm[o]
                ));
                super::sim::write_gif(&path, images.into_iter().map(Ok), 50)?;
            }
        }
        cells.extend(result);
    }
    let table = watchlearn_eval::markdown_table(&cells);
    if let Some(path) = &request.out {
        write_json(&path.with_extension("json"), &cells)?;
        crate::io::write_atomically(&path.with_extension("md"), |p| {
            Ok(std::fs::write(p, &table)?)
        })?;
    }
    Ok(EvalTable {
        cells,
        trials: request.trials,
        first_seed: request.first_seed,
    })
}

/// The success table of [`eval_command`]: one cell per policy and offset, same seeds for all.
#[derive(Debug, Clone)]
pub struct EvalTable {
    pub cells: Vec<CellResult>,
    pub trials: usize,
    pub first_seed: u64,
}

impl std::fmt::Display for EvalTable {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} trials per cell, seeds {}..{}; success % [95 % Wilson interval]\n{}",
            self.trials,
            self.first_seed,
            self.first_seed + self.trials as u64 - 1,
            watchlearn_eval::markdown_table(&self.cells).trim_end()
        )
    }
}

/// A file-name-safe short name of a controller label: its first word, lowercase.
fn slug(label: &str) -> String {
    label
        .split_whitespace()
        .next()
        .unwrap_or("policy")
        .chars()
        .filter(char::is_ascii_alphanumeric)
        .collect::<String>()
        .to_lowercase()
}
