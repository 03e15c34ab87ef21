//! `watchlearn run`: the paper's pipeline (Fig. 2) from simulated human demonstrations to an
//! evaluated robot policy, as a chain of the stage commands (no second implementation of any
//! of them): record → keypoints (train, evaluate, track) → CycleGAN (train, select, apply) →
//! BC and SQIL on (translated image, keypoint action) → evaluation at the start offsets →
//! report. Every stage goes through [`StageCache`], keyed by its config and its inputs' keys,
//! so a re-run skips finished stages and a killed run resumes where it stopped.

use std::path::{Path, PathBuf};

use anyhow::Context;
use serde::{Deserialize, Serialize};
use watchlearn_nn::Runtime;
use watchlearn_sim::demonstrator::DemonstratorKind;
use watchlearn_sim::embodiment::Embodiment;
use watchlearn_sim::env::EnvConfig;
use watchlearn_sim::task::TaskKind;

use super::keypoints::FrameMode;
use super::online::{Method, OnlineRequest};
use super::policy::{ActionStream, EvalRequest, ImageStream, PolicySpec};
use crate::config::Config;
use crate::io::{fresh_dir, write_json};
use crate::progress::Progress;
use crate::run_folder::{BC_RUN, KEYPOINT_RUN, ONLINE_RUN, RunFolder, RunKind, TRANSLATION_RUN};
use crate::run_stages as stage;
use crate::segment::SEGMENT_RUN;
use crate::stages::StageCache;

/// The `[run]` section: what `watchlearn run` records, trains and evaluates. The other
/// sections (`[keypoints]`, `[translate]`, `[bc]`, `[sac]`, `[online]`, …) configure the stages
/// themselves; a profile (`config/profiles/*.toml`) sets both.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RunConfig {
    /// Side of every image in the run (demonstrations, labelled sets, translation, policies).
    pub image_size: u32,
    /// Human demonstrations per task.
    pub place_demos: usize,
    pub pour_demos: usize,
    /// Start offsets of the demonstrations, U(±d, ±d, +d) cm (0 = all from the nominal start,
    /// as the paper's; the human's own variation still differs from demo to demo).
    pub demo_offset_cm: f64,
    /// Of the demonstrations, the first this many start from the nominal start whatever
    /// `demo_offset_cm` (the evaluation's 0 cm trials all start there).
    pub nominal_demos: usize,
    /// Camera poses perturbed per episode, as if set up by eye (demonstrations and image sets).
    pub camera_jitter: bool,
    /// Labelled images per camera from the simulator for the keypoint model (scene variety on).
    pub keypoint_images: usize,
    /// Labelled human episodes (scene variety on) added to the keypoint training data.
    pub keypoint_episodes: usize,
    /// Task modules (`watchlearn module list`) whose pre-trained models the run fine-tunes
    /// instead of training from scratch: a keypoint model, a translator, or both, from one
    /// module or two; each is verified and must be made for the task and `image_size`.
    pub modules: Vec<String>,
    /// Demonstrations of the paper's Table 1 (the hand moves the object by 20, 20, 0 cm),
    /// placement only; 0 skips Table 1.
    pub table1_demos: usize,
    /// States per unpaired CycleGAN training set (each seen by every camera).
    pub translate_states: usize,
    /// Paired states for selecting the CycleGAN checkpoint.
    pub translate_val_states: usize,
    /// Camera whose tracked keypoints become the actions: one name for both tasks, or
    /// `{ place = "side", pour = "front" }`. Each task wants the camera that sees its motion
    /// across the image: placement moves along x and z, which the side camera sees (the front
    /// one looks along x, so its depth error lands in the actions: total wrist motion recovered
    /// 15.6 / 18.9 / −15.4 cm of 20.0 / 21.4 / −20.3 with the front camera, 18.6 / 20.5 /
    /// −18.1 with the side one, 20 demonstrations at 64²); pouring moves along y and z and
    /// rolls about x, the front camera's optical axis (docs/evaluation.md has the validation
    /// measurement).
    pub action_camera: PerTask<String>,
    /// How that camera's axes become the robot's (`naive` = as set up by eye, the paper's).
    pub frame_mode: FrameMode,
    /// Re-estimate BC's batch-norm statistics on the translator's unpaired robot images
    /// (`bc adapt`, AdaBN) after training. Measured on placement with a quick-profile
    /// translator: 0 / 0 / 0 % without, 100 / 43 / 23 % with (30 trials).
    pub adapt_batch_norm: bool,
    /// The demonstration frames BC learns from: `translated` (the paper's) or
    /// `translated+rgb` (each frame also as recorded, with the same action).
    pub bc_images: ImageStream,
    /// Where BC's encoders start: `random` (the paper's) or `keypoints`, the backbone of this
    /// run's keypoint model (needs [keypoints.model] backbone = [bc] backbone).
    pub bc_encoder_init: BcEncoderInit,
    /// BC initialisations (libtorch seeds of BC's stage), each trained and evaluated; the
    /// report gives each and their mean. With more than one, the policy handed on is the one
    /// with the best success on `validation_trials` validation trials per offset.
    pub bc_seeds: Vec<u64>,
    /// Validation trials per offset that choose among the BC seeds (protocol's validation
    /// block, never the test trials).
    pub validation_trials: usize,
    /// SQIL interaction budget in environment steps; 0 skips SQIL.
    pub sqil_steps: u64,
    /// The demonstration frames SQIL learns from (as `bc_images`; the paper's: `translated`).
    pub sqil_images: ImageStream,
    /// Image side for SQIL and RAQ (their demonstrations are resized to it); unset: the run's.
    /// Online RL steps the simulator and updates SAC-AE every step, so it is the stage that
    /// most needs small images on a CPU.
    pub online_image_size: Option<u32>,
    /// RAQ at SQIL's budget (Table 5); needs `sqil_steps` > 0.
    pub raq: bool,
    /// Evaluation start offsets, cm.
    pub offsets_cm: Vec<f64>,
    /// Evaluation trials per offset (trial i uses the test block's seed i, `docs/evaluation.md`).
    pub trials: usize,
    /// Rollout GIFs per policy and offset in the report.
    pub gifs: usize,
    /// What turns the person's frames into the robot's: `cyclegan` (the paper's) or `overlay`
    /// (the person removed with the clean plate, the robot drawn at the tracked grasp).
    pub translator: Translator,
    /// Record the demonstrations' paired robot frames (the robot at the person's pose, same
    /// state) and score the translated frames against them (SSIM, PSNR) in the report.
    pub robot_truth: bool,
    /// Policies are validated and tested on the robot's frames with the robot re-rendered
    /// over itself at its measured joints (the overlay's test-time step).
    pub rerender_robot: bool,
}

/// The translated demonstrations scored against their paired robot frames (`[run]
/// robot_truth`), in a task's run folder.
pub const PAIRED_SCORES: &str = "translation-scores.json";

/// `[run] translator`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Translator {
    Cyclegan,
    Overlay,
}

impl Translator {
    pub fn name(self) -> &'static str {
        match self {
            Self::Cyclegan => "cyclegan",
            Self::Overlay => "overlay",
        }
    }
}

/// `[run] bc_encoder_init`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum BcEncoderInit {
    Random,
    Keypoints,
}

impl Default for RunConfig {
    fn default() -> Self {
        Self {
            image_size: 64,
            place_demos: 20,
            pour_demos: 30,
            demo_offset_cm: 0.0,
            nominal_demos: 0,
            camera_jitter: true,
            keypoint_images: 300,
            keypoint_episodes: 5,
            modules: Vec::new(),
            table1_demos: 5,
            translate_states: 100,
            translate_val_states: 30,
            action_camera: PerTask::Each {
                place: "side".into(),
                pour: "front".into(),
            },
            frame_mode: FrameMode::Naive,
            adapt_batch_norm: true,
            bc_images: ImageStream::Translated,
            bc_encoder_init: BcEncoderInit::Random,
            bc_seeds: vec![0],
            validation_trials: 30,
            sqil_steps: 0,
            sqil_images: ImageStream::Translated,
            online_image_size: None,
            raq: false,
            offsets_cm: vec![0.0, 3.0, 5.0],
            trials: 100,
            gifs: 1,
            translator: Translator::Cyclegan,
            robot_truth: false,
            rerender_robot: false,
        }
    }
}

/// A `[run]` setting that is either one value for every task or one per task.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum PerTask<T> {
    Same(T),
    Each { place: T, pour: T },
}

impl<T> PerTask<T> {
    pub fn get(&self, task: TaskKind) -> &T {
        match (self, task) {
            (Self::Same(v), _) => v,
            (Self::Each { place, .. }, TaskKind::Place) => place,
            (Self::Each { pour, .. }, TaskKind::Pour) => pour,
        }
    }
}

/// The profiles shipped with watchlearn; `--profile NAME` takes one of these, `--profile FILE`
/// any file of the same form (copy one to start).
pub const PROFILES: [(&str, &str); 2] = [
    ("quick", include_str!("../../../config/profiles/quick.toml")),
    ("paper", include_str!("../../../config/profiles/paper.toml")),
];

/// The profile's text: a shipped name or a path.
pub fn profile_text(profile: &str) -> anyhow::Result<(String, String)> {
    if let Some((name, text)) = PROFILES.iter().find(|(n, _)| *n == profile) {
        return Ok((format!("profile {name}"), (*text).to_string()));
    }
    let path = Path::new(profile);
    if !path.is_file() {
        anyhow::bail!(
            "profile {profile}: neither a shipped profile (quick, paper) nor a file that exists"
        );
    }
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("cannot read profile {}", path.display()))?;
    Ok((format!("profile {}", path.display()), text))
}

/// What `watchlearn run` was asked for.
#[derive(Debug, Clone)]
pub struct RunRequest {
    pub tasks: Vec<TaskKind>,
    pub profile: String,
    pub out: PathBuf,
    /// Human demonstrations per task instead of the profile's.
    pub demos: Option<usize>,
    /// How to start a child process for each BC seed, to train them side by side on a CPU;
    /// `None` trains them one after the other in this process.
    pub child_launcher: Option<super::side_by_side::ChildLauncher>,
    /// Folders searched for `[run] modules` ([`crate::modules::search_path`] by default).
    pub module_path: Vec<PathBuf>,
}

/// The pre-trained models a task's run starts from, taken from `[run] modules`.
#[derive(Debug, Clone, Default)]
struct TaskModels {
    keypoints: Option<PathBuf>,
    translator: Option<PathBuf>,
    segmenter: Option<PathBuf>,
}

/// The models of the (found and verified) `[run] modules` for `task`: each model kind from at most
/// one module.
fn task_models(
    modules: &[crate::modules::Module],
    task: TaskKind,
    image_size: u32,
) -> anyhow::Result<TaskModels> {
    use crate::modules::ComponentKind;
    let mut models = TaskModels::default();
    let mut from: [Option<&str>; 3] = [None, None, None];
    for module in modules {
        let name = module.manifest.name.as_str();
        for (i, kind) in [
            ComponentKind::Keypoints,
            ComponentKind::Translator,
            ComponentKind::Segmenter,
        ]
        .into_iter()
        .enumerate()
        {
            let Some(dir) = module.component_for(kind, task, image_size)? else {
                continue;
            };
            if module.component(kind).is_some_and(|c| c.format.is_some()) {
                anyhow::bail!(
                    "[run] modules: {name} holds a hand landmark model, which `watchlearn run` cannot fine-tune (use it with `keypoints track`, `keypoints score` or a service job's convert step)"
                );
            }
            if let Some(other) = from[i] {
                anyhow::bail!(
                    "[run] modules: {other} and {name} both hold a {} model; name one",
                    kind.name()
                );
            }
            from[i] = Some(name);
            match kind {
                ComponentKind::Keypoints => models.keypoints = Some(dir),
                ComponentKind::Translator => models.translator = Some(dir),
                ComponentKind::Segmenter => models.segmenter = Some(dir),
            }
        }
    }
    Ok(models)
}

/// First seeds of the run's random streams, from the evaluation protocol's blocks
/// (`docs/evaluation.md`, `watchlearn_eval::seeds`): every data set its own block, so that no
/// two sets share scenes, and none near the test or validation trials.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct RunSeeds {
    pub demos: u64,
    pub keypoint_images: u64,
    pub keypoint_episodes: u64,
    pub table1: u64,
    pub translate_a: u64,
    pub translate_b: u64,
    pub translate_validation: u64,
    /// First test trial: trial i of every offset uses `test + i`.
    pub test: u64,
}

impl RunSeeds {
    pub fn new(
        root: u64,
        task: TaskKind,
        config: &RunConfig,
        demos: usize,
    ) -> anyhow::Result<Self> {
        use watchlearn_eval::SeedBlock as B;
        let first = |block: B, count: usize| -> anyhow::Result<u64> {
            Ok(block.for_run(root, task, count)?.start)
        };
        Ok(Self {
            demos: first(B::Demonstrations, demos)?,
            keypoint_images: first(B::KeypointImages, config.keypoint_images)?,
            keypoint_episodes: first(B::KeypointEpisodes, config.keypoint_episodes)?,
            table1: first(B::Table1, config.table1_demos)?,
            translate_a: first(B::TranslateA, config.translate_states)?,
            translate_b: first(B::TranslateB, config.translate_states)?,
            translate_validation: first(B::TranslateValidation, config.translate_val_states)?,
            test: B::Test.trials(config.trials)?.start,
        })
    }
}

/// A stage key for a file read from outside the run (a module's model): its SHA-256.
fn file_key(path: &Path) -> anyhow::Result<String> {
    let bytes = std::fs::read(path)
        .with_context(|| format!("[run] modules: cannot read {}", path.display()))?;
    Ok(super::stages::sha256_hex(&bytes))
}

/// Where one task's stages write.
struct TaskDirs {
    root: PathBuf,
}

impl TaskDirs {
    fn join(&self, name: &str) -> PathBuf {
        self.root.join(name)
    }
}

/// What the report reads from one task's stages.
#[derive(Debug, Clone)]
pub struct TaskOutputs {
    pub task: TaskKind,
    pub dir: PathBuf,
    pub demos: usize,
    /// The camera whose keypoints gave the actions.
    pub action_camera: String,
    /// SQIL's budget (0: not trained).
    pub sqil_steps: u64,
    /// Whether SQIL kept an agent and was evaluated.
    pub sqil: bool,
    /// Whether the Table 5 comparison ran.
    pub raq: bool,
    /// The seeds its data sets and trials came from.
    pub seeds: RunSeeds,
    /// BC's seeds, in the evaluation's order, and which policy is handed on.
    pub bc_seeds: Vec<u64>,
    pub bc_choice: BcChoice,
    pub validation_trials: usize,
}

/// `watchlearn run`.
pub fn run_command(
    config: &Config,
    config_text: &str,
    request: &RunRequest,
    runtime: &Runtime,
    threads: usize,
    progress: &dyn Progress,
) -> anyhow::Result<String> {
    let run = &config.run;
    if run.bc_seeds.is_empty() {
        anyhow::bail!("[run] bc_seeds is empty: give at least one BC seed, e.g. [0]");
    }
    if (1..run.bc_seeds.len()).any(|i| run.bc_seeds[..i].contains(&run.bc_seeds[i])) {
        anyhow::bail!("[run] bc_seeds = {:?} repeats a seed", run.bc_seeds);
    }
    if run.bc_seeds.len() > 1 && run.validation_trials == 0 {
        anyhow::bail!("[run] validation_trials = 0 cannot choose among several bc_seeds");
    }
    if run.raq && run.sqil_steps == 0 {
        anyhow::bail!("[run] raq = true compares against SQIL: set [run] sqil_steps > 0");
    }
    if config.cameras.width != 0 {
        anyhow::bail!(
            "[cameras] width = {}: `watchlearn run` renders square frames of [run] image_size; a camera's own shape is for `demos record` and `sim images`",
            config.cameras.width
        );
    }
    for task in &request.tasks {
        let camera = run.action_camera.get(*task);
        if !config.cameras.views.iter().any(|v| v.name() == camera) {
            anyhow::bail!(
                "[run] action_camera: {camera:?} (for {}) is not one of [cameras] views",
                task.name()
            );
        }
    }
    // Each module is found and its files hashed once, then checked against every task.
    let modules = run
        .modules
        .iter()
        .map(|name| {
            let module = crate::modules::Module::find(name, &request.module_path)?;
            module.verify()?;
            Ok(module)
        })
        .collect::<anyhow::Result<Vec<_>>>()?;
    let models: Vec<TaskModels> = request
        .tasks
        .iter()
        .map(|&task| task_models(&modules, task, run.image_size))
        .collect::<anyhow::Result<_>>()?;
    std::fs::create_dir_all(&request.out)
        .with_context(|| format!("cannot create {}", request.out.display()))?;
    let started = std::time::Instant::now();
    let mut cache = StageCache::new(&request.out)?;
    let mut tasks = Vec::new();
    for (&task, models) in request.tasks.iter().zip(&models) {
        let demos = request.demos.unwrap_or(match task {
            TaskKind::Place => run.place_demos,
            TaskKind::Pour => run.pour_demos,
        });
        if demos == 0 {
            anyhow::bail!(
                "[run] {}_demos = 0: a task needs at least one demonstration",
                task.name()
            );
        }
        let dirs = TaskDirs {
            root: request.out.join(task.name()),
        };
        let context = TaskContext {
            runtime,
            threads,
            launcher: request.child_launcher.as_ref(),
            models,
            progress,
        };
        let result = run_task(config, task, demos, &dirs, &mut cache, &context)?;
        tasks.push(TaskOutputs {
            task,
            dir: dirs.root.clone(),
            demos,
            action_camera: run.action_camera.get(task).clone(),
            sqil_steps: run.sqil_steps,
            sqil: result.sqil_evaluated,
            raq: result.raq_compared,
            seeds: result.seeds,
            bc_seeds: run.bc_seeds.clone(),
            bc_choice: result.bc_choice,
            validation_trials: run.validation_trials,
        });
    }
    let report = super::report::Report {
        out: request.out.clone(),
        profile: request.profile.clone(),
        config_text: config_text.to_string(),
        runtime: *runtime,
        threads,
        tasks,
        stages: cache.summaries.clone(),
        wall_s: started.elapsed().as_secs_f64(),
    };
    report.write()
}

/// A stage function's account of what it did, into the log: the pipeline's result is the run
/// folder, not these lines.
fn said<T: std::fmt::Display>(outcome: anyhow::Result<T>) -> anyhow::Result<()> {
    outcome.map(|what| tracing::info!("{what}"))
}

/// The env of a stage: the config's sections at the run's image size.
fn env(config: &Config, task: TaskKind, embodiment: Embodiment) -> EnvConfig {
    let mut env = config.env(task, embodiment);
    env.cameras.size = config.run.image_size;
    // The method's frames are square at [run] image_size (`[cameras] width` is refused in
    // the run's config check); a camera's own shape is for `demos record` and `sim images`.
    env.cameras.width = 0;
    env
}

/// A human-side env as the demonstrator's camera sees it: jitter as configured.
fn human_env(config: &Config, task: TaskKind, variety: bool) -> EnvConfig {
    let mut env = env(config, task, Embodiment::Human);
    env.cameras.jitter.enabled |= config.run.camera_jitter;
    env.variety = variety;
    env
}

/// Runs `body` on a fresh `dir` unless a resumable attempt left a run of `kind` behind, in
/// which case it continues it.
fn resumable(
    dir: &Path,
    kind: &'static RunKind,
    resume: bool,
    body: impl FnOnce(bool) -> anyhow::Result<()>,
) -> anyhow::Result<()> {
    body(continue_or_empty(dir, kind, resume)?)
}

/// Whether the stage continues the run of `kind` in `dir` (when resuming and one is there);
/// if not, `dir` is emptied for a fresh one.
fn continue_or_empty(dir: &Path, kind: &'static RunKind, resume: bool) -> anyhow::Result<bool> {
    let continue_it = resume && RunFolder::holds_run(dir, kind);
    if !continue_it {
        fresh_dir(dir)?;
    }
    Ok(continue_it)
}

/// What every stage of a task runs with.
struct TaskContext<'a> {
    runtime: &'a Runtime,
    threads: usize,
    launcher: Option<&'a super::side_by_side::ChildLauncher>,
    models: &'a TaskModels,
    progress: &'a dyn Progress,
}

fn run_task(
    config: &Config,
    task: TaskKind,
    demos: usize,
    dirs: &TaskDirs,
    cache: &mut StageCache,
    context: &TaskContext,
) -> anyhow::Result<TaskResult> {
    let TaskContext {
        runtime,
        threads,
        launcher,
        models,
        progress,
    } = *context;
    let run = &config.run;
    let name = task.name();
    let seed = RunSeeds::new(runtime.seed, task, run, demos)?;
    let with_seed = |s: u64| Runtime {
        seed: s,
        ..*runtime
    };
    let record = |env: EnvConfig,
                  episodes: usize,
                  first_seed: u64,
                  out: PathBuf,
                  translate_m,
                  robot_truth,
                  nominal_episodes| {
        super::demos::record(
            &super::demos::RecordRequest {
                env,
                demonstrator: DemonstratorKind::Human,
                motion: config.human,
                episodes,
                first_seed,
                out,
                translate_m,
                robot_truth,
                nominal_episodes,
            },
            progress,
        )
    };

    // 1. The human demonstrations and the data sets the stage models learn from.
    let demos_dir = dirs.join("demos");
    let refine = &config.keypoints.refine;
    let mut demo_env = human_env(config, task, false);
    demo_env.tasks = demo_env.tasks.with_offset_cm(run.demo_offset_cm);
    if refine.enabled {
        refine.validate()?;
        demo_env.cameras.full_size = refine.full_size;
    }
    let demos_key = cache.run(
        name,
        &stage::Demos {
            env: &demo_env,
            human: config.human,
            episodes: demos,
            seed: seed.demos,
            robot_truth: run.robot_truth,
            nominal: run.nominal_demos,
        },
        |_| {
            fresh_dir(&demos_dir)?;
            said(record(
                demo_env.clone(),
                demos,
                seed.demos,
                demos_dir.clone(),
                None,
                run.robot_truth,
                run.nominal_demos,
            ))
        },
    )?;
    let kp_data = dirs.join("keypoint-data");
    let kp_env = human_env(config, task, true);
    // The run's own segmenter learns from the keypoint images: with plates if it sees them.
    let clean_plates = run.translator == Translator::Overlay
        && config.segment.clean_plate
        && models.segmenter.is_none();
    let kp_data_key = cache.run(
        name,
        &stage::KeypointData {
            env: &kp_env,
            human: config.human,
            images: run.keypoint_images,
            episodes: run.keypoint_episodes,
            seeds: stage::KeypointDataSeeds {
                images: seed.keypoint_images,
                episodes: seed.keypoint_episodes,
            },
            clean_plates,
        },
        |_| {
            fresh_dir(&kp_data)?;
            super::sim::images(
                &kp_env,
                run.keypoint_images,
                seed.keypoint_images,
                clean_plates,
                &kp_data.join("images"),
                progress,
            )?;
            if run.keypoint_episodes > 0 {
                record(
                    kp_env.clone(),
                    run.keypoint_episodes,
                    seed.keypoint_episodes,
                    kp_data.join("episodes"),
                    None,
                    false,
                    0,
                )?;
            }
            Ok(())
        },
    )?;
    let table1 = (task == TaskKind::Place && run.table1_demos > 0).then(|| dirs.join("table1"));
    let table1_key = match &table1 {
        Some(dir) => {
            let mut env = human_env(config, task, false);
            if refine.enabled {
                env.cameras.full_size = refine.full_size;
            }
            Some(cache.run(
                name,
                &stage::Table1Demos(stage::Demos {
                    env: &env,
                    human: config.human,
                    episodes: run.table1_demos,
                    seed: seed.table1,
                    robot_truth: false,
                    nominal: 0,
                }),
                |_| {
                    fresh_dir(dir)?;
                    said(record(
                        env.clone(),
                        run.table1_demos,
                        seed.table1,
                        dir.clone(),
                        Some([0.2, 0.2, 0.0]),
                        false,
                        0,
                    ))
                },
            )?)
        }
        None => None,
    };

    // 2. Keypoints: train, measure against the simulator's truth, track the demonstrations.
    let kp_dir = dirs.join("keypoints");
    let kp_key = cache.run(
        name,
        &stage::KeypointsTrain {
            data: &kp_data_key,
            model: &config.keypoints.model,
            train: &config.keypoints.train,
            seed: runtime.seed,
            init: models
                .keypoints
                .as_ref()
                .map(|p| file_key(&p.join("checkpoint.safetensors")))
                .transpose()?,
        },
        |resume| {
            resumable(&kp_dir, &KEYPOINT_RUN, resume, |resume| {
                let mut data = vec![kp_data.join("images")];
                if run.keypoint_episodes > 0 {
                    data.push(kp_data.join("episodes"));
                }
                said(super::keypoints::train_command(
                    &config.keypoints,
                    &super::keypoints::TrainRequest {
                        data,
                        out: kp_dir.clone(),
                        resume,
                        init_weights: None,
                        init_model: models.keypoints.clone(),
                        refine: None,
                    },
                    runtime,
                    progress,
                ))
            })
        },
    )?;
    // Crop-and-refine's second pass: labelled images of the same scenes at the full
    // resolution, and a model (started from the coarse one) trained on hand-centred crops.
    let refine_dir = dirs.join("keypoints-refine");
    let refine_key = if refine.enabled {
        let data = dirs.join("keypoint-refine-data");
        let mut env = kp_env.clone();
        env.cameras.size = refine.full_size;
        let data_key = cache.run(
            name,
            &stage::KeypointRefineData {
                env: &env,
                human: config.human,
                images: refine.images,
                seed: seed.keypoint_images,
            },
            |_| {
                fresh_dir(&data)?;
                said(super::sim::images(
                    &env,
                    refine.images,
                    seed.keypoint_images,
                    false,
                    &data,
                    progress,
                ))
            },
        )?;
        Some(cache.run(
            name,
            &stage::KeypointsRefineTrain {
                data: &data_key,
                coarse: &kp_key,
                refine,
                seed: runtime.seed,
            },
            |resume| {
                resumable(&refine_dir, &KEYPOINT_RUN, resume, |resume| {
                    let keypoints = watchlearn_keypoints::KeypointsConfig {
                        train: refine.train.clone(),
                        ..config.keypoints.clone()
                    };
                    said(super::keypoints::train_command(
                        &keypoints,
                        &super::keypoints::TrainRequest {
                            data: vec![data.clone()],
                            out: refine_dir.clone(),
                            resume,
                            init_weights: None,
                            init_model: Some(kp_dir.clone()),
                            refine: Some(refine.clone()),
                        },
                        runtime,
                        progress,
                    ))
                })
            },
        )?)
    } else {
        None
    };
    let refine_run = refine_key.as_ref().map(|_| refine_dir.as_path());
    let camera = run.action_camera.get(task).as_str();
    cache.run(
        name,
        &stage::KeypointsEval {
            model: &kp_key,
            demos: &demos_key,
            table1: table1_key.as_deref(),
            camera,
            track: &config.keypoints.track,
            actions: &config.keypoints.actions,
            refine: refine_key.as_deref(),
        },
        |_| {
            let report = super::keypoints::tracking_report(
                &demos_dir,
                &kp_dir,
                refine_run,
                camera,
                &config.keypoints,
                runtime,
            )?;
            crate::io::write_json(&kp_dir.join("eval-demos.json"), &report.to_value())?;
            if let Some(dir) = &table1 {
                let report = super::keypoints::tracking_report(
                    dir,
                    &kp_dir,
                    refine_run,
                    camera,
                    &config.keypoints,
                    runtime,
                )?;
                crate::io::write_json(&kp_dir.join("eval-table1.json"), &report.to_value())?;
            }
            Ok(())
        },
    )?;
    let track_key = cache.run(
        name,
        &stage::Track {
            model: &kp_key,
            demos: &demos_key,
            camera,
            mode: run.frame_mode,
            track: &config.keypoints.track,
            actions: &config.keypoints.actions,
            refine: refine_key.as_deref(),
        },
        |_| {
            let models =
                super::keypoints::LoadedTrackModels::load(&kp_dir, refine_run, runtime.device)?;
            for episode in watchlearn_data::list_episodes(&demos_dir)? {
                super::keypoints::track_and_write(
                    &episode,
                    models.get(),
                    camera,
                    run.frame_mode,
                    &config.keypoints,
                    runtime,
                )?;
            }
            Ok(())
        },
    )?;

    // 3. CycleGAN: unpaired hand and robot sets, train, select a checkpoint, translate.
    let pairs = dirs.join("translate-data");
    let pairs_env = human_env(config, task, false);
    let pairs_key = cache.run(
        name,
        &stage::TranslateData {
            env: &pairs_env,
            states: run.translate_states,
            val_states: run.translate_val_states,
            seeds: stage::TranslateDataSeeds {
                hand: seed.translate_a,
                robot: seed.translate_b,
                validation: seed.translate_validation,
            },
        },
        |_| {
            fresh_dir(&pairs)?;
            for (set, count, s) in [
                ("a", run.translate_states, seed.translate_a),
                ("b", run.translate_states, seed.translate_b),
                ("val", run.translate_val_states, seed.translate_validation),
            ] {
                super::sim::pairs(&pairs_env, count, s, &pairs.join(set), progress)?;
            }
            Ok(())
        },
    )?;
    // The translator: CycleGAN (the paper's), or the robot overlay.
    let apply_key = match run.translator {
        Translator::Cyclegan => {
            let tr_dir = dirs.join("translate");
            let tr_key = cache.run(
                name,
                &stage::TranslateTrain {
                    data: &pairs_key,
                    translate: &config.translate,
                    size: run.image_size,
                    seed: runtime.seed,
                    init: models
                        .translator
                        .as_ref()
                        .map(|p| super::translate::module_key(p))
                        .transpose()?,
                },
                |resume| {
                    resumable(&tr_dir, &TRANSLATION_RUN, resume, |resume| {
                        said(super::translate::train_command(
                            &config.translate,
                            &super::translate::TrainRequest {
                                hand: pairs.join("a/hand"),
                                robot: pairs.join("b/robot"),
                                out: tr_dir.clone(),
                                resume,
                                size: Some(run.image_size),
                                init_model: models.translator.clone(),
                            },
                            runtime,
                            progress,
                        ))
                    })?;
                    said(super::translate::select_command(
                        &tr_dir,
                        &pairs.join("val/hand"),
                        Some(&pairs.join("val/robot")),
                        None,
                        0.5,
                        runtime,
                    ))?;
                    said(super::translate::grid_command(
                        &tr_dir,
                        &pairs.join("val/hand"),
                        None,
                        6,
                        &tr_dir.join("grid-selected.png"),
                        runtime,
                    ))
                },
            )?;
            cache.run(
                name,
                &stage::TranslateApply {
                    model: &tr_key,
                    demos: &demos_key,
                },
                |_| {
                    said(super::translate::apply_command(
                        &demos_dir, &tr_dir, None, runtime, progress,
                    ))
                },
            )?
        }
        Translator::Overlay => {
            let (seg_dir, seg_key) = match &models.segmenter {
                Some(dir) => (dir.clone(), file_key(&dir.join("checkpoint.safetensors"))?),
                None => {
                    let seg_dir = dirs.join("segment");
                    let key = cache.run(
                        name,
                        &stage::SegmentTrain {
                            data: &kp_data_key,
                            segment: &config.segment,
                            seed: runtime.seed,
                            backbone: &kp_key,
                        },
                        |resume| {
                            resumable(&seg_dir, &SEGMENT_RUN, resume, |resume| {
                                let mut data = vec![kp_data.join("images")];
                                if run.keypoint_episodes > 0 {
                                    data.push(kp_data.join("episodes"));
                                }
                                said(super::segment::train_command(
                                    &config.segment,
                                    &super::segment::TrainRequest {
                                        data,
                                        out: seg_dir.clone(),
                                        resume,
                                        init_model: Some(kp_dir.clone()),
                                    },
                                    runtime,
                                    progress,
                                ))
                            })
                        },
                    )?;
                    (seg_dir, key)
                }
            };
            cache.run(
                name,
                &stage::OverlayApply {
                    segmenter: &seg_key,
                    demos: &demos_key,
                    track: &track_key,
                    camera,
                    aligned: true,
                },
                |_| {
                    said(super::overlay::apply_command(
                        &demos_dir,
                        &seg_dir,
                        Some(camera),
                        true,
                        &config.keypoints,
                        runtime,
                        progress,
                    ))
                },
            )?
        }
    };
    if run.robot_truth {
        let scores = super::overlay::score_command(&demos_dir)?;
        for s in &scores {
            tracing::info!(
                "{name}: {} frames against the robot's: SSIM {:.3}, PSNR {:.2} dB ({} frames)",
                s.camera,
                s.ssim,
                s.psnr_db,
                s.frames
            );
        }
        write_json(&dirs.join(PAIRED_SCORES), &scores)?;
    }

    // 4. Policies on (translated image, keypoint action).
    let policy_inputs = stage::PolicyInputs {
        images: &apply_key,
        actions: &track_key,
        camera,
        seed: runtime.seed,
    };
    let encoder_init = run.bc_encoder_init == BcEncoderInit::Keypoints;
    let bc_stages: Vec<stage::BcTrain> = run
        .bc_seeds
        .iter()
        .map(|&bc_seed| stage::BcTrain {
            demos: policy_inputs,
            bc: &config.bc,
            images: run.bc_images,
            adapt_to: run.adapt_batch_norm.then_some(pairs_key.as_str()),
            bc_seed,
            encoder_init: encoder_init.then_some(kp_key.as_str()),
        })
        .collect();
    let bc_keys = cache.run_group(name, &bc_stages, |pending| {
        let mut jobs = Vec::with_capacity(pending.len());
        for &(i, resume) in pending {
            let seed = run.bc_seeds[i];
            let out = dirs.join(&bc_dir_name(seed));
            let resume = continue_or_empty(&out, &BC_RUN, resume)?;
            jobs.push(super::side_by_side::SeedJob {
                seed,
                request: super::policy::BcRequest {
                    demos: vec![demos_dir.clone()],
                    out,
                    images: run.bc_images,
                    actions: ActionStream::Keypoints,
                    action_camera: camera.to_string(),
                    encoder_init: encoder_init.then(|| kp_dir.clone()),
                    resume,
                },
            });
        }
        let each = super::side_by_side::threads_each(jobs.len(), threads, runtime.device);
        match (each, launcher) {
            (Some(each), Some(launcher)) => {
                super::side_by_side::train(launcher, &config.bc, &jobs, each, progress)?;
            }
            _ => {
                for job in &jobs {
                    super::policy::bc_train_command(
                        &config.bc,
                        &job.request,
                        &with_seed(job.seed),
                        progress,
                    )
                    .with_context(|| format!("BC seed {}", job.seed))?;
                }
            }
        }
        if run.adapt_batch_norm {
            for job in &jobs {
                super::policy::adapt_command(
                    &job.request.out,
                    &pairs.join("b/robot"),
                    &with_seed(job.seed),
                )?;
            }
        }
        Ok(())
    })?;
    let bc_runs: Vec<(u64, PathBuf, String)> = run
        .bc_seeds
        .iter()
        .zip(bc_keys)
        .map(|(&seed, key)| (seed, dirs.join(&bc_dir_name(seed)), key))
        .collect();
    let robot_env = env(config, task, Embodiment::Robot);
    let online_size = run.online_image_size.unwrap_or(run.image_size);
    let mut online = config.online.clone();
    online.steps = run.sqil_steps;
    let online_train = |method: Method, dir: &Path, resume: bool| {
        resumable(dir, &ONLINE_RUN, resume, |resume| {
            said(super::online::train_command(
                &robot_env,
                &config.sac,
                &online,
                &config.raq,
                &OnlineRequest {
                    method,
                    task: Some(task),
                    demos: if method == Method::Sqil {
                        vec![demos_dir.clone()]
                    } else {
                        Vec::new()
                    },
                    images: if method == Method::Sqil {
                        run.sqil_images
                    } else {
                        ImageStream::Translated
                    },
                    actions: ActionStream::Keypoints,
                    action_camera: camera.to_string(),
                    size: Some(online_size),
                    positives: None,
                    out: dir.to_path_buf(),
                    resume,
                    checkpoint_every: 1000,
                    threads,
                },
                runtime,
                progress,
            ))
        })
    };
    let sqil_dir = dirs.join("sqil");
    let sqil_key = if run.sqil_steps > 0 {
        Some(cache.run(
            name,
            &stage::SqilTrain {
                demos: policy_inputs,
                sac: &config.sac,
                online: &online,
                env: &robot_env,
                size: online_size,
                images: run.sqil_images,
            },
            |resume| online_train(Method::Sqil, &sqil_dir, resume),
        )?)
    } else {
        None
    };
    let raq_dir = dirs.join("raq");
    let raq_key = if run.raq {
        Some(cache.run(
            name,
            &stage::RaqTrain {
                sac: &config.sac,
                online: &online,
                raq: &config.raq,
                env: &robot_env,
                seed: runtime.seed,
                size: online_size,
            },
            |resume| online_train(Method::Raq, &raq_dir, resume),
        )?)
    } else {
        None
    };

    // 5. Evaluation on the same seeds: the floor (blind replay), BC, SQIL; then Table 5.
    let bc_choice = choose_bc(
        &bc_runs,
        &ChooseArgs {
            task: name,
            offsets_cm: &run.offsets_cm,
            trials: run.validation_trials,
            env: &robot_env,
            dir: &dirs.join("bc-select"),
            rerender_robot: run.rerender_robot,
        },
        cache,
        runtime,
        threads,
        progress,
    )?;
    let eval_dir = dirs.join("eval");
    let mut policies = vec![PolicySpec::Blind(bc_runs[0].1.clone())];
    policies.extend(bc_policies(&bc_runs));
    // SQIL keeps its best agent once a full success window has been seen; a budget too small
    // for that leaves nothing to evaluate, which the report says.
    let sqil_evaluated = sqil_key.is_some() && sqil_dir.join("best").is_dir();
    if sqil_evaluated {
        policies.push(PolicySpec::Online(sqil_dir.clone()));
    }
    let eval_request = |policies: Vec<PolicySpec>, file: &str| EvalRequest {
        policies,
        task: Some(task),
        offsets_cm: run.offsets_cm.clone(),
        trials: run.trials,
        batch: 25,
        out: Some(eval_dir.join(file)),
        gifs: run.gifs,
        gif_camera: Some(camera.to_string()),
        first_seed: seed.test,
        rerender_robot: run.rerender_robot,
    };
    let eval_runtime = with_seed(0);
    cache.run(
        name,
        &stage::Eval {
            bc: bc_runs.iter().map(|(_, _, k)| k.as_str()).collect(),
            bc_ensemble: bc_runs.len() > 1,
            sqil: sqil_key.as_deref().filter(|_| sqil_evaluated),
            offsets: &run.offsets_cm,
            trials: run.trials,
            first_seed: seed.test,
            gifs: run.gifs,
            env: &robot_env,
            rerender_robot: run.rerender_robot,
        },
        |_| {
            fresh_dir(&eval_dir)?;
            said(super::policy::eval_command(
                &robot_env,
                &eval_request(policies.clone(), "table"),
                &eval_runtime,
                threads,
                progress,
            ))
        },
    )?;
    let compare = match (&sqil_key, &raq_key) {
        (Some(sqil_key), Some(raq_key)) if sqil_evaluated && raq_dir.join("best").is_dir() => {
            Some((sqil_key, raq_key))
        }
        _ => None,
    };
    if let Some((sqil_key, raq_key)) = compare {
        let compare_dir = dirs.join("compare");
        cache.run(
            name,
            &stage::Compare {
                sqil: sqil_key,
                raq: raq_key,
                offsets: &run.offsets_cm,
                trials: run.trials,
                first_seed: seed.test,
                env: &robot_env,
            },
            |_| {
                fresh_dir(&compare_dir)?;
                let mut request = eval_request(
                    vec![
                        PolicySpec::Online(sqil_dir.clone()),
                        PolicySpec::Online(raq_dir.clone()),
                    ],
                    "table5",
                );
                request.out = Some(compare_dir.join("table5"));
                request.gifs = 0;
                said(super::online::compare_command(
                    &robot_env,
                    &request,
                    &eval_runtime,
                    threads,
                    progress,
                ))
            },
        )?;
    }
    Ok(TaskResult {
        sqil_evaluated,
        raq_compared: compare.is_some(),
        seeds: seed,
        bc_choice,
    })
}

/// What happened to the optional stages of a task.
struct TaskResult {
    sqil_evaluated: bool,
    raq_compared: bool,
    seeds: RunSeeds,
    bc_choice: BcChoice,
}

/// Which BC policy a run hands on, chosen on validation trials.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BcChoice {
    /// The seed with the most validation successes (the lower seed on a tie).
    pub best_seed: u64,
    /// Whether the ensemble of all seeds did better still, and so is handed on instead.
    pub ensemble: bool,
}

/// The `--policy` specs of each BC run and, for several, of their ensemble (last).
fn bc_policies(runs: &[(u64, PathBuf, String)]) -> Vec<PolicySpec> {
    let mut policies: Vec<PolicySpec> = runs
        .iter()
        .map(|(_, d, _)| PolicySpec::Bc(d.clone()))
        .collect();
    if runs.len() > 1 {
        policies.push(PolicySpec::Ensemble(policies.clone()));
    }
    policies
}

/// The folder of BC seed `seed`'s run in a task's folder.
pub fn bc_dir_name(seed: u64) -> String {
    format!("bc-seed{seed}")
}

/// What [`choose_bc`] needs besides the runs.
struct ChooseArgs<'a> {
    task: &'a str,
    offsets_cm: &'a [f64],
    trials: usize,
    env: &'a EnvConfig,
    dir: &'a Path,
    rerender_robot: bool,
}

/// Which BC policy the run hands on: the only one, or of each seed's and their ensemble's the
/// one with the most successes over all offsets on the validation trials (a single seed on a
/// tie, the lower seed among seeds). Never the test trials.
fn choose_bc(
    runs: &[(u64, PathBuf, String)],
    args: &ChooseArgs,
    cache: &mut StageCache,
    runtime: &Runtime,
    threads: usize,
    progress: &dyn Progress,
) -> anyhow::Result<BcChoice> {
    if runs.len() == 1 {
        return Ok(BcChoice {
            best_seed: runs[0].0,
            ensemble: false,
        });
    }
    let first_seed = watchlearn_eval::SeedBlock::Validation
        .trials(args.trials)?
        .start;
    let table = args.dir.join("validation");
    cache.run(
        args.task,
        &stage::BcSelect {
            bc: runs.iter().map(|(_, _, k)| k.as_str()).collect(),
            ensemble: true,
            offsets: args.offsets_cm,
            trials: args.trials,
            first_seed,
            env: args.env,
            rerender_robot: args.rerender_robot,
        },
        |_| {
            fresh_dir(args.dir)?;
            said(super::policy::eval_command(
                args.env,
                &EvalRequest {
                    policies: bc_policies(runs),
                    task: None,
                    offsets_cm: args.offsets_cm.to_vec(),
                    trials: args.trials,
                    batch: 25,
                    out: Some(table.clone()),
                    gifs: 0,
                    gif_camera: None,
                    first_seed,
                    rerender_robot: args.rerender_robot,
                },
                runtime,
                threads,
                progress,
            ))
        },
    )?;
    let path = table.with_extension("json");
    let text = std::fs::read_to_string(&path)
        .with_context(|| format!("cannot read {}", path.display()))?;
    let cells: Vec<watchlearn_eval::CellResult> = serde_json::from_str(&text)
        .with_context(|| format!("{}: not evaluation cells", path.display()))?;
    let per_run = args.offsets_cm.len();
    if cells.len() != per_run * (runs.len() + 1) {
        anyhow::bail!(
            "{}: {} cells for {} BC runs and their ensemble at {} offsets",
            path.display(),
            cells.len(),
            runs.len(),
            per_run
        );
    }
    let successes: Vec<usize> = cells
        .chunks(per_run)
        .map(|c| c.iter().map(|x| x.successes).sum())
        .collect();
    let best = (0..runs.len())
        .max_by(|&a, &b| successes[a].cmp(&successes[b]).then(b.cmp(&a)))
        .expect("at least two runs");
    Ok(BcChoice {
        best_seed: runs[best].0,
        ensemble: successes[runs.len()] > successes[best],
    })
}
