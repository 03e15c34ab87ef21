//! What a job is and how one runs: the steps a client asks for (convert, dataset, train,
//! evaluate), each a stage whose outputs go to the store as one archive when it finishes, so
//! that a job whose worker dies resumes on another worker from its last finished stage.
//!
//! A stage calls the pipeline library (`watchlearn_pipeline`), never the command line. It runs
//! on a blocking thread and reaches the database and store through the runtime's handle.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};

use anyhow::Context;
use serde::{Deserialize, Serialize};
use sha2::Digest;
use watchlearn_pipeline::config::{Config, Overrides};
use watchlearn_pipeline::import::{CleanPlateSource, Recording};
use watchlearn_pipeline::modules::{ComponentKind, Module};
use watchlearn_pipeline::progress::{Progress, ProgressBar};
use watchlearn_pipeline::report::Block;
use watchlearn_sim::embodiment::Embodiment;
use watchlearn_sim::task::TaskKind;

use crate::archive::{self, RecordingKind};
use crate::db::{ArtefactRow, Db, Lease, RecordingRow, StageRow, now_ms};
use crate::store::Store;

/// A step of a job, in the order they run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Step {
    /// Import each recording, `data check` it, track its keypoints, translate its frames.
    Convert,
    /// The converted demonstrations as a LeRobotDataset v3.0 (`dataset.tar`).
    Dataset,
    /// Behaviour cloning on (translated image, tracked action) (`policy.tar`).
    Train,
    /// The policy in the simulator at the profile's offsets (`report.html`, `evaluation.md`).
    Evaluate,
}

impl Step {
    pub const ALL: [Step; 4] = [Step::Convert, Step::Dataset, Step::Train, Step::Evaluate];

    pub fn name(self) -> &'static str {
        match self {
            Self::Convert => "convert",
            Self::Dataset => "dataset",
            Self::Train => "train",
            Self::Evaluate => "evaluate",
        }
    }

    /// The folder of the job's work directory the stage writes (and its archive holds).
    fn dir(self) -> &'static str {
        match self {
            Self::Convert => "demos",
            Self::Dataset => "dataset",
            Self::Train => "policy",
            Self::Evaluate => "evaluation",
        }
    }

    /// The steps it needs before it.
    fn needs(self) -> &'static [Step] {
        match self {
            Self::Convert => &[],
            Self::Dataset | Self::Train => &[Step::Convert],
            Self::Evaluate => &[Step::Convert, Step::Train],
        }
    }
}

/// A job as a client asks for it (`POST /api/jobs`).
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct JobRequest {
    /// Recording ids, in the order their episodes are numbered.
    pub recordings: Vec<String>,
    /// `place` or `pour`.
    pub task: String,
    /// Task modules whose keypoint model and translator (or segmenter) convert the recordings.
    pub modules: Vec<String>,
    pub steps: Vec<Step>,
    /// The recordings' camera name (the simulator's `front` or `side` for an evaluation).
    #[serde(default = "default_camera")]
    pub camera: String,
    /// Frame rate of folder recordings.
    #[serde(default = "default_fps")]
    pub fps: f64,
    /// The camera's pose in the robot frame, `{"pos": [x, y, z], "quat_xyzw": [x, y, z, w]}`.
    #[serde(default)]
    pub camera_pose: Option<watchlearn_data::PoseRecord>,
    /// The clean plate from each recording's first N frames (the robot overlay needs one).
    #[serde(default)]
    pub clean_plate_frames: Option<usize>,
    /// Train SQIL after BC (`[run] sqil_steps` of the config: the quick profile's 3,000).
    #[serde(default)]
    pub sqil: bool,
    /// TOML laid over the quick profile (`[bc] epochs = 5`, `[run] trials = 20`, …).
    #[serde(default)]
    pub config: String,
}

fn default_camera() -> String {
    "front".into()
}

fn default_fps() -> f64 {
    20.0
}

/// A module the job uses, pinned by its manifest's SHA-256 when the job was made: a worker
/// whose copy differs refuses the job rather than give other outputs.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct PinnedModule {
    pub name: String,
    pub manifest_sha256: String,
}

/// What the database holds for a job: the request, checked, with its recordings and modules.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct JobSpec {
    pub request: JobRequest,
    pub recordings: Vec<RecordingRef>,
    pub modules: Vec<PinnedModule>,
}

/// A recording as a job needs it.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct RecordingRef {
    pub id: String,
    pub kind: String,
    pub sha256: String,
    pub store_key: String,
}

impl RecordingRef {
    pub fn of(row: &RecordingRow) -> Self {
        Self {
            id: row.id.clone(),
            kind: row.kind.clone(),
            sha256: row.sha256.clone(),
            store_key: row.store_key.clone(),
        }
    }
}

/// A job request that cannot run, with what is wrong (a client error).
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct BadRequest(pub String);

/// The manifest's SHA-256, which pins a module's every file (it lists their hashes).
pub fn manifest_sha256(module: &Module) -> anyhow::Result<String> {
    let path = module.dir.join("module.toml");
    let bytes = std::fs::read(&path).with_context(|| format!("cannot read {}", path.display()))?;
    Ok(watchlearn_pipeline::stages::sha256_hex(&bytes))
}

impl JobRequest {
    /// Checks what can be checked without running anything; the modules are found in
    /// `module_path` and pinned.
    pub fn check(&self, module_path: &[PathBuf]) -> Result<Vec<PinnedModule>, BadRequest> {
        let bad = |s: String| Err(BadRequest(s));
        if self.recordings.is_empty() {
            return bad("recordings: at least one recording id".into());
        }
        if self.steps.is_empty() {
            return bad("steps: at least one of convert, dataset, train, evaluate".into());
        }
        for step in &self.steps {
            for need in step.needs() {
                if !self.steps.contains(need) {
                    return bad(format!(
                        "steps: {} needs {} in the same job",
                        step.name(),
                        need.name()
                    ));
                }
            }
        }
        let task: TaskKind = self
            .task
            .parse()
            .map_err(|e| BadRequest(format!("task: {e}")))?;
        if !(self.camera.len() <= 32
            && !self.camera.is_empty()
            && self
                .camera
                .bytes()
                .all(|b| b.is_ascii_alphanumeric() || b == b'_'))
        {
            return bad(format!(
                "camera {:?}: 1–32 letters, digits or '_'",
                self.camera
            ));
        }
        if !(self.fps.is_finite() && self.fps > 0.0 && self.fps <= 1000.0) {
            return bad(format!("fps {}: must be in (0, 1000]", self.fps));
        }
        if self.modules.is_empty() {
            return bad("modules: at least one task module (GET /api/modules lists them)".into());
        }
        let config = self
            .config()
            .map_err(|e| BadRequest(format!("config: {e:#}")))?;
        if self.sqil && !self.steps.contains(&Step::Train) {
            return bad("sqil: needs the train step".into());
        }
        if self.sqil && config.run.sqil_steps == 0 {
            return bad("sqil: the config's [run] sqil_steps is 0".into());
        }
        let mut pinned = Vec::new();
        let mut kinds = Vec::new();
        for name in &self.modules {
            let module =
                Module::find(name, module_path).map_err(|e| BadRequest(format!("{e:#}")))?;
            for (kind, _) in module.components() {
                module
                    .component_for(kind, task, config.run.image_size)
                    .map_err(|e| BadRequest(format!("{e:#}")))?;
                kinds.push(kind);
            }
            pinned.push(PinnedModule {
                name: name.clone(),
                manifest_sha256: manifest_sha256(&module)
                    .map_err(|e| BadRequest(format!("{e:#}")))?,
            });
        }
        if self.steps.contains(&Step::Convert) {
            if !kinds.contains(&ComponentKind::Keypoints) {
                return bad("modules: convert needs a module with a keypoint model".into());
            }
            if !kinds.contains(&ComponentKind::Translator)
                && !kinds.contains(&ComponentKind::Segmenter)
            {
                return bad(
                    "modules: convert needs a module with a translator or a person segmenter"
                        .into(),
                );
            }
        }
        Ok(pinned)
    }

    /// The quick profile with the request's config laid over it.
    pub fn config(&self) -> anyhow::Result<Config> {
        let (name, text) = watchlearn_pipeline::pipeline::profile_text("quick")?;
        let overlay = tempfile_with(&self.config)?;
        Config::layered(
            &name,
            &text,
            &Overrides {
                config: Some(overlay.path().to_path_buf()),
                ..Default::default()
            },
        )
    }

    fn task(&self) -> TaskKind {
        self.task.parse().expect("checked when the job was made")
    }
}

/// `text` in a temporary file (the config layering reads a file, so that errors name lines).
fn tempfile_with(text: &str) -> anyhow::Result<tempfile::NamedTempFile> {
    let mut file = tempfile::Builder::new()
        .prefix("job-config-")
        .suffix(".toml")
        .tempfile()?;
    std::io::Write::write_all(&mut file, text.as_bytes())?;
    Ok(file)
}

// ---- progress ----

#[derive(Debug, Default, Clone, Serialize)]
struct BarState {
    what: String,
    position: u64,
    length: u64,
    detail: String,
    done: bool,
}

/// What a job's progress looks like to a client: the stage, the stages done, its bars.
#[derive(Debug, Default)]
pub struct JobProgress {
    state: Mutex<ProgressState>,
    stop: AtomicBool,
}

#[derive(Debug, Default, Serialize)]
struct ProgressState {
    stage: String,
    stages_done: Vec<String>,
    steps: Vec<String>,
    bars: Vec<BarState>,
}

impl JobProgress {
    /// The progress as JSON (stored with each heartbeat, sent as server-sent events).
    pub fn snapshot(&self) -> serde_json::Value {
        let state = self.state.lock().expect("not poisoned");
        serde_json::to_value(&*state).expect("serialisable")
    }

    /// Asks the running stage to stop at its next checkpoint (the lease was lost).
    pub fn request_stop(&self) {
        self.stop.store(true, Ordering::SeqCst);
    }

    fn start_stage(&self, steps: &[Step], stage: Step) {
        let mut state = self.state.lock().expect("not poisoned");
        state.steps = steps.iter().map(|s| s.name().to_string()).collect();
        state.stage = stage.name().to_string();
        state.bars.clear();
    }

    fn end_stage(&self, stage: Step) {
        let mut state = self.state.lock().expect("not poisoned");
        if !state.stages_done.iter().any(|s| s == stage.name()) {
            state.stages_done.push(stage.name().to_string());
        }
        state.bars.clear();
    }
}

struct JobBar {
    progress: Arc<JobProgress>,
    index: usize,
}

impl JobBar {
    fn with(&self, f: impl FnOnce(&mut BarState)) {
        let mut state = self.progress.state.lock().expect("not poisoned");
        if let Some(bar) = state.bars.get_mut(self.index) {
            f(bar);
        }
    }
}

impl ProgressBar for JobBar {
    fn inc(&self, steps: u64) {
        self.with(|b| b.position += steps);
    }
    fn set_position(&self, steps: u64) {
        self.with(|b| b.position = steps);
    }
    fn set_length(&self, len: u64) {
        self.with(|b| b.length = len);
    }
    fn set_detail(&self, detail: String) {
        self.with(|b| b.detail = detail);
    }
    fn finish(&self) {
        self.with(|b| b.done = true);
    }
}

/// The [`Progress`] a stage sees: bars into the job's progress, stop when the lease is lost.
#[derive(Clone)]
struct StageProgress(Arc<JobProgress>);

impl Progress for StageProgress {
    fn bar(&self, len: u64, what: &str) -> Box<dyn ProgressBar> {
        let mut state = self.0.state.lock().expect("not poisoned");
        state.bars.push(BarState {
            what: what.to_string(),
            length: len,
            ..Default::default()
        });
        Box::new(JobBar {
            progress: self.0.clone(),
            index: state.bars.len() - 1,
        })
    }

    fn stop_requested(&self) -> bool {
        self.0.stop.load(Ordering::SeqCst)
    }
}

// ---- running ----

/// What a worker runs jobs with.
#[derive(Debug, Clone)]
pub struct JobContext {
    pub db: Db,
    pub store: Store,
    pub runtime: tokio::runtime::Handle,
    /// Where this worker keeps jobs' work directories.
    pub work_dir: PathBuf,
    pub module_path: Vec<PathBuf>,
    /// Over the job's `[runtime] device`: the device of the machine the worker runs on.
    pub device: Option<watchlearn_nn::DeviceSpec>,
}

impl JobContext {
    fn block<T>(&self, f: impl std::future::Future<Output = T>) -> T {
        self.runtime.block_on(f)
    }

    fn log(&self, lease: &Lease, line: &str) -> anyhow::Result<()> {
        tracing::info!(job = %lease.job.id, "{line}");
        self.block(self.db.log(lease, line))
    }
}

/// Runs every step of the leased job not yet finished, after restoring the finished ones from
/// the store; each stage's summary goes to the job's log.
pub fn run_job(ctx: &JobContext, lease: &Lease, progress: &Arc<JobProgress>) -> anyhow::Result<()> {
    let spec: JobSpec =
        serde_json::from_value(lease.job.spec.clone()).context("the job's spec does not parse")?;
    let request = &spec.request;
    let work = ctx.work_dir.join(&lease.job.id);
    // A fresh work directory every attempt: what earlier attempts finished comes from the
    // store, so every worker starts from the same bytes.
    if work.exists() {
        std::fs::remove_dir_all(&work)
            .with_context(|| format!("cannot clear {}", work.display()))?;
    }
    std::fs::create_dir_all(&work).with_context(|| format!("cannot create {}", work.display()))?;
    let modules = pinned_modules(&spec, &ctx.module_path)?;
    let config = request.config()?;
    let mut runtime_config = config.runtime.clone();
    if let Some(device) = ctx.device {
        runtime_config.device = device;
    }
    let runtime = watchlearn_nn::Runtime::init(&runtime_config)?;
    let finished = ctx.block(ctx.db.stages(&lease.job.id))?;
    let mut steps = request.steps.clone();
    steps.sort();
    steps.dedup();
    for &step in &steps {
        progress.start_stage(&steps, step);
        if let Some(done) = finished.iter().find(|s| s.stage == step.name()) {
            restore_stage(ctx, done, &work.join(step.dir()))?;
            ctx.log(
                lease,
                &format!(
                    "{}: restored from the store ({})",
                    step.name(),
                    done.summary
                ),
            )?;
            progress.end_stage(step);
            continue;
        }
        ctx.log(lease, &format!("{}: started", step.name()))?;
        let stage_progress = StageProgress(progress.clone());
        let inputs = StageInputs {
            ctx,
            lease,
            spec: &spec,
            work: &work,
            modules: &modules,
            config: &config,
            runtime: &runtime,
            progress: &stage_progress,
        };
        let summary = match step {
            Step::Convert => convert(&inputs)?,
            Step::Dataset => dataset(&inputs)?,
            Step::Train => train(&inputs)?,
            Step::Evaluate => evaluate(&inputs)?,
        };
        save_stage(ctx, lease, step, &work, &summary)?;
        ctx.log(lease, &format!("{}: finished: {summary}", step.name()))?;
        progress.end_stage(step);
    }
    Ok(())
}

/// The job's modules on this worker, each checked against its pin and its files' hashes.
fn pinned_modules(spec: &JobSpec, path: &[PathBuf]) -> anyhow::Result<Vec<Module>> {
    spec.modules
        .iter()
        .map(|pin| {
            let module = Module::find(&pin.name, path)?;
            let have = manifest_sha256(&module)?;
            anyhow::ensure!(
                have == pin.manifest_sha256,
                "{}: module {} differs from the one the job was made with (manifest SHA-256 \
                 {have}, the job's {}): install the same version on every worker",
                module.dir.display(),
                pin.name,
                pin.manifest_sha256
            );
            module.verify()?;
            Ok(module)
        })
        .collect()
}

struct StageInputs<'a> {
    ctx: &'a JobContext,
    lease: &'a Lease,
    spec: &'a JobSpec,
    work: &'a Path,
    modules: &'a [Module],
    config: &'a Config,
    runtime: &'a watchlearn_nn::Runtime,
    progress: &'a StageProgress,
}

impl StageInputs<'_> {
    fn component(&self, kind: ComponentKind) -> anyhow::Result<Option<PathBuf>> {
        for module in self.modules {
            if let Some(dir) =
                module.component_for(kind, self.spec.request.task(), self.config.run.image_size)?
            {
                return Ok(Some(dir));
            }
        }
        Ok(None)
    }

    fn demos(&self) -> PathBuf {
        self.work.join(Step::Convert.dir())
    }
}

/// The episode folder of the job's `i`-th recording.
fn episode_name(i: usize) -> String {
    format!("episode_{i:04}")
}

fn convert(s: &StageInputs) -> anyhow::Result<String> {
    let request = &s.spec.request;
    let inputs = s.work.join("inputs");
    std::fs::create_dir_all(&inputs)?;
    // Staged beside the stage's folder and moved in when whole: a half-converted set of
    // episodes is never archived.
    let staging = s.work.join(".partial-demos");
    std::fs::create_dir_all(&staging)?;
    let pose_file = match &request.camera_pose {
        Some(pose) => {
            let path = inputs.join("camera_pose.json");
            watchlearn_pipeline::io::write_json(&path, pose)?;
            Some(path)
        }
        None => None,
    };
    let mut lines = Vec::new();
    for (i, recording) in s.spec.recordings.iter().enumerate() {
        let kind = RecordingKind::parse(&recording.kind)?;
        let local = inputs.join(format!("{i:04}.{}", kind.name()));
        s.ctx
            .block(s.ctx.store.get_to_file(&recording.store_key, &local))?;
        let source = if kind.is_archive() {
            let unpacked = inputs.join(format!("{i:04}-unpacked"));
            archive::extract(&local, kind, &unpacked)?;
            archive::recording_root(&unpacked)?
        } else {
            local
        };
        let out = staging.join(episode_name(i));
        let target = Recording {
            out: out.clone(),
            camera: request.camera.clone(),
            task: request.task.clone(),
            embodiment: "human".into(),
            camera_pose: pose_file.clone(),
            clean_plate: match request.clean_plate_frames {
                Some(n) => CleanPlateSource::FirstFrames(n),
                None => CleanPlateSource::None,
            },
            // No pose given: the camera is located from the shipped board if it shows.
            board: watchlearn_pipeline::import::BoardChoice::Shipped,
            board_frames: watchlearn_pipeline::import::DEFAULT_BOARD_FRAMES,
        };
        let imported = if kind.is_archive() {
            watchlearn_pipeline::import::folder(&source, &target, request.fps, s.progress)
        } else {
            watchlearn_pipeline::import::bag(&source, &target, s.progress)
        }
        .with_context(|| format!("recording {}", recording.id))?;
        s.ctx.log(s.lease, &relative(&imported, s.work))?;
        check_recording(&out, &recording.id)
            .map_err(|e| anyhow::anyhow!(relative(&format!("{e:#}"), s.work)))?;
        let track = watchlearn_pipeline::keypoints::track_command(
            &out,
            &s.component(ComponentKind::Keypoints)?
                .context("no keypoint model in the job's modules")?,
            None,
            &request.camera,
            s.config.run.frame_mode,
            &s.config.keypoints,
            s.runtime,
        )
        .with_context(|| format!("recording {}: tracking", recording.id))?;
        s.ctx.log(s.lease, &relative(&track, s.work))?;
        lines.push(format!("{}: {}", recording.id, episode_name(i)));
        watchlearn_pipeline::progress::stop_point(s.progress)?;
    }
    let translated = if let Some(translator) = s.component(ComponentKind::Translator)? {
        watchlearn_pipeline::translate::apply_command(
            &staging,
            &translator,
            None,
            s.runtime,
            s.progress,
        )?
    } else {
        let segmenter = s
            .component(ComponentKind::Segmenter)?
            .context("no translator or segmenter in the job's modules")?;
        watchlearn_pipeline::overlay::apply_command(
            &staging,
            &segmenter,
            Some(&request.camera),
            true,
            &s.config.keypoints,
            s.runtime,
            s.progress,
        )?
    };
    s.ctx.log(s.lease, &relative(&translated, s.work))?;
    std::fs::rename(&staging, s.demos())?;
    Ok(format!(
        "{} recording(s) imported, checked, tracked and translated",
        s.spec.recordings.len()
    ))
}

/// A failed job's one-line error for its owner: paths inside the work directory named from
/// there, the store not named by where it is, a full disk said first (the stage that hit it
/// wrote nothing the job lists).
pub fn failure_message(e: &anyhow::Error, work: &Path, store: &Store) -> String {
    let text = relative(&crate::error_line(e), work)
        .replace(&format!("store {}: ", store.url()), "the store: ");
    if crate::store::is_storage_full(e) {
        format!("out of disk space: {text}")
    } else {
        text
    }
}

/// Paths inside the work directory as relative ones, so that logs do not depend on where
/// a worker keeps its jobs.
fn relative(text: &str, work: &Path) -> String {
    text.replace(&format!("{}/", work.display()), "")
        .replace(&work.display().to_string(), ".")
        .replace(".partial-demos", "demos")
}

/// `data check` of an imported recording: its first error, as one line, fails the job.
fn check_recording(episode: &Path, id: &str) -> anyhow::Result<()> {
    let report = watchlearn_pipeline::data::check_dir(episode)?;
    if report.errors == 0 {
        return Ok(());
    }
    let first = report
        .results
        .iter()
        .flat_map(|r| &r.findings)
        .find(|f| f.severity == watchlearn_data::check::Severity::Error)
        .map(|f| format!("{}: {}", f.path.display(), f.message))
        .unwrap_or_default();
    anyhow::bail!(
        "recording {id}: data check found {} error(s): {first}",
        report.errors
    )
}

fn dataset(s: &StageInputs) -> anyhow::Result<String> {
    let out = s.work.join(Step::Dataset.dir());
    let options = watchlearn_interop::lerobot::LeRobotExportOptions {
        cameras: vec![s.spec.request.camera.clone()],
        images: watchlearn_data::ImageStream::Translated,
        actions: watchlearn_data::ActionStream::Keypoints,
        action_camera: s.spec.request.camera.clone(),
        ..Default::default()
    };
    let exported = watchlearn_pipeline::export::lerobot(&[s.demos()], &out, &options, s.progress)?;
    Ok(relative(&exported.to_string(), s.work))
}

/// The train stage's folders for BC, and for SQIL where the job asks for it.
const BC_DIR: &str = "bc";
const SQIL_DIR: &str = "sqil";

/// BC on the converted demonstrations, then, where the job asks for it, SQIL on them for
/// `[run] sqil_steps` (the settings `watchlearn run` takes: `[bc]`, `[sac]`, `[online]`,
/// `[run] sqil_images`, `online_image_size`).
fn train(s: &StageInputs) -> anyhow::Result<String> {
    let run = &s.config.run;
    let encoder_init = match run.bc_encoder_init {
        watchlearn_pipeline::pipeline::BcEncoderInit::Keypoints => {
            s.component(ComponentKind::Keypoints)?
        }
        watchlearn_pipeline::pipeline::BcEncoderInit::Random => None,
    };
    let out = s.work.join(Step::Train.dir());
    let request = watchlearn_pipeline::policy::BcRequest {
        demos: vec![s.demos()],
        out: out.join(BC_DIR),
        images: run.bc_images,
        actions: watchlearn_data::ActionStream::Keypoints,
        action_camera: s.spec.request.camera.clone(),
        encoder_init,
        resume: false,
    };
    let mut said = vec![format!(
        "BC: {}",
        watchlearn_pipeline::policy::bc_train_command(
            &s.config.bc,
            &request,
            s.runtime,
            s.progress,
        )?
    )];
    if s.spec.request.sqil {
        let task = s.spec.request.task();
        let mut online = s.config.online.clone();
        online.steps = run.sqil_steps;
        let request = watchlearn_pipeline::online::OnlineRequest {
            method: watchlearn_pipeline::online::Method::Sqil,
            task: Some(task),
            demos: vec![s.demos()],
            images: run.sqil_images,
            actions: watchlearn_data::ActionStream::Keypoints,
            action_camera: s.spec.request.camera.clone(),
            size: Some(run.online_image_size.unwrap_or(run.image_size)),
            positives: None,
            out: out.join(SQIL_DIR),
            resume: false,
            checkpoint_every: 1000,
            threads: s.config.threads(),
        };
        // It says "SQIL: …" itself.
        said.push(watchlearn_pipeline::online::train_command(
            &s.config.env(task, Embodiment::Robot),
            &s.config.sac,
            &online,
            &s.config.raq,
            &request,
            s.runtime,
            s.progress,
        )?);
    }
    Ok(relative(&said.join("; "), s.work))
}

/// The policies the train stage left: BC, and SQIL where it ran.
fn trained_policies(work: &Path) -> Vec<watchlearn_pipeline::policy::PolicySpec> {
    let out = work.join(Step::Train.dir());
    // A train stage archived before SQIL was offered holds the BC run folder itself.
    let bc = if out.join(BC_DIR).is_dir() {
        out.join(BC_DIR)
    } else {
        out.clone()
    };
    let mut policies = vec![watchlearn_pipeline::policy::PolicySpec::Bc(bc)];
    if out.join(SQIL_DIR).is_dir() {
        policies.push(watchlearn_pipeline::policy::PolicySpec::Online(
            out.join(SQIL_DIR),
        ));
    }
    policies
}

fn evaluate(s: &StageInputs) -> anyhow::Result<String> {
    let out = s.work.join(Step::Evaluate.dir());
    std::fs::create_dir_all(&out)?;
    let task = s.spec.request.task();
    let env = s.config.env(task, Embodiment::Robot);
    let trials = s.config.run.trials;
    let request = watchlearn_pipeline::policy::EvalRequest {
        policies: trained_policies(s.work),
        task: Some(task),
        offsets_cm: s.config.run.offsets_cm.clone(),
        trials,
        batch: 1,
        out: None,
        gifs: 0,
        gif_camera: None,
        first_seed: watchlearn_eval::SeedBlock::Test.trials(trials)?.start,
        rerender_robot: false,
    };
    let table = watchlearn_pipeline::policy::eval_command(
        &env,
        &request,
        s.runtime,
        s.config.threads(),
        s.progress,
    )?;
    // The policy is named by its folder inside the job, not by where this worker keeps it.
    let text = relative(&table.to_string(), s.work);
    watchlearn_pipeline::io::write_text(&out.join("evaluation.md"), &format!("{text}\n"))?;
    let blocks = report_blocks(s, &text)?;
    let html = watchlearn_pipeline::report::html(&out, "watchlearn job report", &blocks)?;
    watchlearn_pipeline::io::write_text(&out.join("report.html"), &html)?;
    watchlearn_pipeline::io::write_text(
        &out.join("report.md"),
        &watchlearn_pipeline::report::markdown(&blocks),
    )?;
    let rows = table.cells.len();
    Ok(format!(
        "{rows} cell(s) of {trials} trials: evaluation/report.html"
    ))
}

/// The job's report: what went in, what each stage said, the evaluation table.
fn report_blocks(s: &StageInputs, table: &str) -> anyhow::Result<Vec<Block>> {
    let request = &s.spec.request;
    let mut blocks = vec![
        Block::Heading(1, format!("Job {}", s.lease.job.id)),
        Block::Text(format!(
            "Task {}, {} recording(s) from camera {}, modules {}; steps {}.",
            request.task,
            s.spec.recordings.len(),
            request.camera,
            request.modules.join(", "),
            request
                .steps
                .iter()
                .map(|s| s.name())
                .collect::<Vec<_>>()
                .join(", ")
        )),
        Block::Table(
            vec!["recording".into(), "kind".into(), "SHA-256".into()],
            s.spec
                .recordings
                .iter()
                .map(|r| vec![r.id.clone(), r.kind.clone(), r.sha256[..16].to_string()])
                .collect(),
        ),
    ];
    let log = s.ctx.block(s.ctx.db.log_lines(&s.lease.job.id, 0))?;
    blocks.push(Block::Heading(2, "Stages".into()));
    blocks.push(Block::Code(
        log.iter()
            .map(|l| l.line.as_str())
            .collect::<Vec<_>>()
            .join("\n"),
    ));
    blocks.push(Block::Heading(2, "Evaluation in the simulator".into()));
    let mut lines = table.lines();
    if let Some(first) = lines.next() {
        blocks.push(Block::Text(first.to_string()));
    }
    let rows: Vec<Vec<String>> = lines
        .filter(|l| l.starts_with('|') && !l.starts_with("|---") && !l.contains("---|"))
        .map(|l| {
            l.trim_matches('|')
                .split('|')
                .map(|c| c.trim().to_string())
                .collect()
        })
        .collect();
    if let Some((header, body)) = rows.split_first() {
        blocks.push(Block::Table(header.clone(), body.to_vec()));
    }
    if let Some(strip) = sample_strip(s)? {
        blocks.push(Block::Figure(
            strip,
            "recorded (top) and translated (bottom) frames of the first demonstration".into(),
        ));
    }
    Ok(blocks)
}

/// A strip of recorded / translated frames of the first episode, in `evaluation/`.
fn sample_strip(s: &StageInputs) -> anyhow::Result<Option<String>> {
    let demos = watchlearn_data::list_episodes(&s.demos())?;
    let Some(first) = demos.first() else {
        return Ok(None);
    };
    let episode = watchlearn_data::Episode::open(first)?;
    let camera = &s.spec.request.camera;
    let n = episode.len();
    if n == 0 {
        return Ok(None);
    }
    let picks: Vec<usize> = (0..4).map(|k| k * (n - 1) / 3).collect();
    let first_rgb = episode.rgb(camera, 0)?;
    let (w, h) = first_rgb.dimensions();
    let mut strip = image::RgbImage::new(w * picks.len() as u32, h * 2);
    for (c, &t) in picks.iter().enumerate() {
        let translated = watchlearn_pipeline::images::load_image_rgb(&episode.frame_path(
            camera,
            "translated",
            t,
        ))?;
        let translated =
            image::imageops::resize(&translated, w, h, image::imageops::FilterType::Triangle);
        image::imageops::replace(
            &mut strip,
            &episode.rgb(camera, t)?,
            (c as u32 * w).into(),
            0,
        );
        image::imageops::replace(&mut strip, &translated, (c as u32 * w).into(), h.into());
    }
    let name = "sample.png";
    let path = s.work.join(Step::Evaluate.dir()).join(name);
    strip
        .save(&path)
        .with_context(|| format!("cannot write {}", path.display()))?;
    Ok(Some(name.to_string()))
}

// ---- stage archives ----

/// The store key of a stage's archive, per attempt: a worker that lost its lease writes its
/// own key and can never replace what the holder wrote.
fn stage_key(job: &str, step: Step, attempt: i64) -> String {
    format!("jobs/{job}/stages/{}-attempt{attempt}.tar", step.name())
}

/// Archives the stage's folder (deterministically: sorted, zero times and owners), puts it in
/// the store, lists its artefacts, then records the stage as finished.
fn save_stage(
    ctx: &JobContext,
    lease: &Lease,
    step: Step,
    work: &Path,
    summary: &str,
) -> anyhow::Result<()> {
    let dir = work.join(step.dir());
    let tar = work.join(format!("{}.tar", step.name()));
    let sha256 = pack_dir(&dir, &tar)?;
    let key = stage_key(&lease.job.id, step, lease.job.attempts);
    let size = ctx.block(ctx.store.put_file(&key, &tar))?;
    let artefacts: Vec<(String, String, u64, String)> = match step {
        Step::Convert => vec![],
        Step::Dataset => vec![("dataset.tar".into(), key.clone(), size, sha256.clone())],
        Step::Train => vec![("policy.tar".into(), key.clone(), size, sha256.clone())],
        Step::Evaluate => {
            let mut out = Vec::new();
            for name in ["report.html", "evaluation.md"] {
                let file = dir.join(name);
                let key = format!(
                    "jobs/{}/artefacts/attempt{}/{name}",
                    lease.job.id, lease.job.attempts
                );
                let size = ctx.block(ctx.store.put_file(&key, &file))?;
                out.push((name.to_string(), key, size, sha256_file(&file)?));
            }
            out
        }
    };
    for (name, key, size, sha256) in artefacts {
        ctx.block(ctx.db.record_artefact(
            lease,
            &ArtefactRow {
                name,
                store_key: key,
                size: size as i64,
                sha256,
            },
        ))?;
    }
    ctx.block(ctx.db.record_stage(
        lease,
        &StageRow {
            stage: step.name().into(),
            store_key: key,
            sha256,
            summary: summary.to_string(),
            finished_ms: now_ms(),
        },
    ))?;
    std::fs::remove_file(&tar)?;
    Ok(())
}

fn restore_stage(ctx: &JobContext, stage: &StageRow, dir: &Path) -> anyhow::Result<()> {
    let tar = dir.with_extension("restore.tar");
    ctx.block(ctx.store.get_to_file(&stage.store_key, &tar))?;
    let sha = sha256_file(&tar)?;
    anyhow::ensure!(
        sha == stage.sha256,
        "{}: SHA-256 {sha} of the stored stage differs from its record {}",
        stage.store_key,
        stage.sha256
    );
    let unpacked = dir.with_extension("restore");
    archive::extract(&tar, RecordingKind::Tar, &unpacked)?;
    std::fs::rename(&unpacked, dir)?;
    std::fs::remove_file(&tar)?;
    Ok(())
}

fn sha256_file(path: &Path) -> anyhow::Result<String> {
    let mut file =
        std::fs::File::open(path).with_context(|| format!("cannot open {}", path.display()))?;
    let mut hasher = sha2::Sha256::new();
    std::io::copy(&mut file, &mut hasher)?;
    Ok(format!("{:x}", hasher.finalize()))
}

/// Writes `dir`'s files into the tar `out`: names sorted, times, owners and modes fixed, so
/// that the same folder always gives the same bytes. Returns the archive's SHA-256.
pub fn pack_dir(dir: &Path, out: &Path) -> anyhow::Result<String> {
    let mut files = Vec::new();
    collect_files(dir, Path::new(""), &mut files)?;
    files.sort();
    let file =
        std::fs::File::create(out).with_context(|| format!("cannot create {}", out.display()))?;
    let mut builder = tar::Builder::new(std::io::BufWriter::new(file));
    for rel in files {
        let path = dir.join(&rel);
        let mut input = std::fs::File::open(&path)
            .with_context(|| format!("cannot open {}", path.display()))?;
        let len = input.metadata()?.len();
        let mut header = tar::Header::new_gnu();
        header.set_size(len);
        header.set_mode(0o644);
        header.set_mtime(0);
        header.set_uid(0);
        header.set_gid(0);
        header.set_entry_type(tar::EntryType::Regular);
        builder
            .append_data(&mut header, &rel, &mut input)
            .with_context(|| format!("cannot archive {}", path.display()))?;
    }
    let writer = builder.into_inner()?;
    writer
        .into_inner()
        .map_err(|e| anyhow::anyhow!("cannot write {}: {}", out.display(), e.error()))?
        .sync_all()?;
    sha256_file(out)
}

fn collect_files(root: &Path, rel: &Path, out: &mut Vec<PathBuf>) -> anyhow::Result<()> {
    let dir = root.join(rel);
    for entry in
        std::fs::read_dir(&dir).with_context(|| format!("cannot list {}", dir.display()))?
    {
        let entry = entry?;
        let name = rel.join(entry.file_name());
        let kind = entry.file_type()?;
        if kind.is_dir() {
            collect_files(root, &name, out)?;
        } else if kind.is_file() {
            out.push(name);
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_folder_packs_to_the_same_bytes_whatever_its_times() {
        let dir = tempfile::tempdir().unwrap();
        let a = dir.path().join("a");
        std::fs::create_dir_all(a.join("sub")).unwrap();
        std::fs::write(a.join("sub/x.txt"), b"x").unwrap();
        std::fs::write(a.join("y.txt"), b"yy").unwrap();
        let first = pack_dir(&a, &dir.path().join("1.tar")).unwrap();
        std::thread::sleep(std::time::Duration::from_millis(1100));
        std::fs::write(a.join("y.txt"), b"yy").unwrap();
        let second = pack_dir(&a, &dir.path().join("2.tar")).unwrap();
        assert_eq!(first, second);
        let back = dir.path().join("back");
        archive::extract(&dir.path().join("2.tar"), RecordingKind::Tar, &back).unwrap();
        assert_eq!(std::fs::read(back.join("sub/x.txt")).unwrap(), b"x");
    }

    #[test]
    fn steps_need_their_predecessors_and_modules_must_exist() {
        let request = JobRequest {
            recordings: vec!["rec-000000000000".into()],
            task: "place".into(),
            modules: vec!["no-such-module".into()],
            steps: vec![Step::Train],
            camera: "front".into(),
            fps: 20.0,
            camera_pose: None,
            clean_plate_frames: None,
            sqil: false,
            config: String::new(),
        };
        let e = request.check(&[]).unwrap_err().to_string();
        assert_eq!(e, "steps: train needs convert in the same job");
        let request = JobRequest {
            steps: vec![Step::Convert],
            ..request
        };
        let e = request.check(&[]).unwrap_err().to_string();
        assert!(e.contains("no-such-module"), "{e}");
        let request = JobRequest {
            config: "[bc]\nepochz = 3\n".into(),
            ..request
        };
        let e = request.check(&[]).unwrap_err().to_string();
        assert!(e.starts_with("config: ") && e.contains("epochz"), "{e}");
        let request = JobRequest {
            config: String::new(),
            sqil: true,
            ..request
        };
        assert_eq!(
            request.check(&[]).unwrap_err().to_string(),
            "sqil: needs the train step"
        );
        let request = JobRequest {
            steps: vec![Step::Convert, Step::Train],
            config: "[run]\nsqil_steps = 0\n".into(),
            ..request
        };
        assert_eq!(
            request.check(&[]).unwrap_err().to_string(),
            "sqil: the config's [run] sqil_steps is 0"
        );
    }
}
