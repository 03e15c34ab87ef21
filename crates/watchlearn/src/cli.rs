//! Command-line grammar (clap derive). Global flags apply to every subcommand.

use std::path::PathBuf;

use clap::{Args, Parser, Subcommand};
use watchlearn_nn::DeviceSpec;
use watchlearn_sim::demonstrator::DemonstratorKind;
use watchlearn_sim::embodiment::Embodiment;
use watchlearn_sim::task::TaskKind;

#[derive(Debug, Parser)]
#[command(
    name = "watchlearn",
    version,
    about = "Learn robot tasks by watching a human demonstrate them"
)]
pub struct Cli {
    #[command(flatten)]
    pub global: GlobalArgs,
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, Args)]
pub struct GlobalArgs {
    /// Compute device: auto, cpu, cuda or cuda:N (overrides [runtime] device).
    #[arg(long, global = true, value_name = "DEVICE")]
    pub device: Option<DeviceSpec>,
    /// libtorch intra-op threads; 0 = one per core (overrides [runtime] threads).
    #[arg(long, global = true, value_name = "N")]
    pub threads: Option<usize>,
    /// Root seed for everything random (overrides [runtime] seed).
    #[arg(long, global = true, value_name = "S")]
    pub seed: Option<u64>,
    /// TOML config file; unset sections and keys take their defaults.
    #[arg(long, global = true, value_name = "FILE", env = "WATCHLEARN_CONFIG")]
    pub config: Option<PathBuf>,
    /// More log output (-v debug, -vv trace).
    #[arg(short, long, global = true, action = clap::ArgAction::Count, conflicts_with = "quiet")]
    pub verbose: u8,
    /// Less output: warnings and errors only, no progress bars.
    #[arg(short, long, global = true)]
    pub quiet: bool,
}

impl GlobalArgs {
    /// What the flags lay over the config files.
    pub fn overrides(&self) -> watchlearn_pipeline::config::Overrides {
        watchlearn_pipeline::config::Overrides {
            config: self.config.clone(),
            device: self.device,
            threads: self.threads,
            seed: self.seed,
        }
    }

    pub fn verbosity(&self) -> tracing::Level {
        match (self.quiet, self.verbose) {
            (true, _) => tracing::Level::WARN,
            (false, 0) => tracing::Level::INFO,
            (false, 1) => tracing::Level::DEBUG,
            (false, _) => tracing::Level::TRACE,
        }
    }
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// The whole method in one command: record human demonstrations, track keypoints,
    /// translate images, train BC (and SQIL, RAQ), evaluate at the start offsets, and write
    /// report.md, report.html and summary.json. Finished stages are cached; a killed run
    /// resumes where it stopped.
    Run {
        /// place, pour or all.
        #[arg(long, default_value = "place")]
        task: String,
        /// quick (CPU, 64², minutes), paper (the paper's sizes, for a GPU), or a profile file
        /// of the same form (config/profiles/*.toml); `--config FILE` is laid over it.
        #[arg(long, default_value = "quick")]
        profile: String,
        /// Human demonstrations per task (default: the profile's, 20 place / 30 pour).
        #[arg(long)]
        demos: Option<usize>,
        /// Run folder (default: runs/<task>-<profile>).
        #[arg(long, value_name = "DIR")]
        out: Option<PathBuf>,
        /// Task module to start from (repeatable; replaces [run] modules): a keypoint model, a
        /// translator or both (`watchlearn module list`).
        #[arg(long = "module", value_name = "NAME")]
        modules: Vec<String>,
    },
    /// The demonstration service (docs/service.md): an HTTP API and web page to upload
    /// recordings, run jobs on them with a task module (convert, dataset, train, evaluate) and
    /// download the results. One machine by default: SQLite and files under --data, an
    /// in-process worker, 127.0.0.1.
    Serve {
        #[command(flatten)]
        backing: BackingArgs,
        /// Address to listen on (port 0: any free port; the bound one is printed).
        #[arg(long, default_value = "127.0.0.1:8377")]
        listen: std::net::SocketAddr,
        /// Largest upload accepted, in MiB (larger ones get 413 and leave nothing on disk).
        #[arg(long, default_value_t = 2048)]
        max_upload_mb: u64,
        /// Workers inside the server (0: jobs wait for `watchlearn worker` processes).
        #[arg(long, default_value_t = 1)]
        workers: usize,
        #[command(flatten)]
        lease: LeaseArgs,
        #[command(subcommand)]
        action: Option<ServeAction>,
    },
    /// The labelling page on 127.0.0.1: correct a keypoint model's guesses on frames of your
    /// own recording (the least sure first); every change is saved as COCO keypoint JSON, for
    /// `keypoints train --data LABELS --init-model MODEL`.
    Label {
        /// Episodes (one, or a folder of them) or a folder of .png/.jpg images.
        data: PathBuf,
        /// The task module whose keypoint model guesses (see `module list`).
        #[arg(long, value_name = "NAME", required_unless_present = "model")]
        module: Option<String>,
        /// A `keypoints train` run instead of a module.
        #[arg(long, value_name = "RUN", conflicts_with = "module")]
        model: Option<PathBuf>,
        /// The labels file, read back if it is there.
        #[arg(long, value_name = "FILE", default_value = "labels.json")]
        out: PathBuf,
        /// The episodes' camera.
        #[arg(long, default_value = "front")]
        camera: String,
        /// How many frames to propose first for training.
        #[arg(long, default_value_t = 40)]
        propose: usize,
        /// How many more to propose and hold out: their labels go to LABELS.held-out.json, are
        /// never trained on, and give the page's before / after error.
        #[arg(long, default_value_t = 10)]
        held_out: usize,
        #[arg(long, default_value = "127.0.0.1:8378")]
        listen: std::net::SocketAddr,
    },
    /// A worker of the demonstration service: runs jobs from the shared queue (the same
    /// --database and --store as the server) until stopped.
    Worker {
        #[command(flatten)]
        backing: BackingArgs,
        /// Its name in the jobs table (default host:pid).
        #[arg(long)]
        name: Option<String>,
        #[command(flatten)]
        lease: LeaseArgs,
    },
    /// Task modules: pre-trained keypoint models and translators, verified by SHA-256.
    Module {
        #[command(subcommand)]
        action: ModuleAction,
    },
    /// The result tables of README and docs/results.md, regenerated from `summary.json` files
    /// of `watchlearn run` (scripts/tables runs both).
    Tables {
        /// One or more run summaries (RUN/summary.json).
        #[arg(required = true, value_name = "SUMMARY")]
        summaries: Vec<PathBuf>,
        /// Write the Markdown here (atomically) instead of to stdout.
        #[arg(long, value_name = "FILE")]
        out: Option<PathBuf>,
    },
    /// Finished runs of `watchlearn run` side by side in one report (report.md, report.html):
    /// translations, paired scores and every policy's success per start offset. For runs on
    /// the same demonstrations that differ in a setting, e.g. `[run] translator = "cyclegan"`
    /// and `"overlay"`; runs whose demonstrations differ are refused.
    Report {
        /// Two or more run folders (each with summary.json).
        #[arg(required = true, num_args = 2.., value_name = "RUN")]
        runs: Vec<PathBuf>,
        #[arg(long, value_name = "DIR")]
        out: PathBuf,
    },
    /// Versions of watchlearn and libtorch, CUDA availability and devices, threads.
    Info {
        /// Print JSON instead of text.
        #[arg(long)]
        json: bool,
    },
    /// Check the learning stack end to end: train a small conv net on synthetic images.
    Smoke,
    /// The robot model: kinematics queries.
    Robot {
        #[command(subcommand)]
        action: RobotAction,
    },
    /// Simulated demonstrations: record episodes, success statistics.
    Demos {
        #[command(subcommand)]
        action: DemosAction,
    },
    /// Look at the simulator: scene renders, episode GIFs, labelled images.
    Sim {
        #[command(subcommand)]
        action: SimAction,
    },
    /// Keypoint tracking: train the heat-map model.
    Keypoints {
        #[command(subcommand)]
        action: KeypointsAction,
    },
    /// Image translation: CycleGAN from hand images to robot images, or the robot overlay.
    Translate {
        #[command(subcommand)]
        action: TranslateAction,
    },
    /// Person segmentation for the robot overlay: train and score the segmenter.
    Segment {
        #[command(subcommand)]
        action: SegmentAction,
    },
    /// Behaviour cloning from demonstration episodes.
    Bc {
        #[command(subcommand)]
        action: BcAction,
    },
    /// SQIL on SAC-AE: learn from demonstrations (reward 1) and interactions (reward 0).
    Sqil {
        #[command(subcommand)]
        action: SqilAction,
    },
    /// The RAQ baseline: SAC-AE on a success classifier's reward, with active queries.
    Raq {
        #[command(subcommand)]
        action: RaqAction,
    },
    /// The paper's Table 5: online runs (SQIL, RAQ) evaluated on the same seeds, with the
    /// step budget each used.
    Compare {
        /// `sqil train` / `raq train` run folders.
        #[arg(long = "run", value_name = "RUN", required = true)]
        runs: Vec<PathBuf>,
        #[arg(long, value_delimiter = ',', default_value = "0,3,5")]
        offsets: Vec<f64>,
        #[arg(long, default_value_t = 100)]
        trials: usize,
        #[arg(long, default_value_t = 25)]
        batch: usize,
        /// Also write FILE.json and FILE.md.
        #[arg(long, value_name = "FILE")]
        out: Option<PathBuf>,
        /// Rollout GIFs of the first N trials per run and offset, in FILE-gifs/.
        #[arg(long, default_value_t = 0, value_name = "N")]
        gifs: usize,
        /// Seed block of the trials (docs/evaluation.md): `test` for tables, `validation`
        /// for anything that chooses.
        #[arg(long, value_enum, default_value = "test")]
        trial_seeds: TrialSeeds,
    },
    /// Success rates in the simulator per start offset (the paper's Tables 3–4 layout), for
    /// one or more policies on the same seeds.
    Eval {
        /// `oracle`, `blind:RUN` (replay the mean demonstration of BC run RUN, no images), a
        /// `bc train` run, a `sqil train`/`raq train` run (its mean action) or `sampled:RUN`
        /// (that run's actions drawn from its policy, as in training; noise seeded by --seed);
        /// repeatable.
        #[arg(long = "policy", value_name = "POLICY", required = true)]
        policies: Vec<String>,
        /// Task (needed for `oracle`; BC runs know theirs).
        #[arg(long)]
        task: Option<TaskKind>,
        /// Start offsets in cm, comma-separated.
        #[arg(long, value_delimiter = ',', default_value = "0,3,5")]
        offsets: Vec<f64>,
        #[arg(long, default_value_t = 100)]
        trials: usize,
        /// Environments stepped together (batched inference).
        #[arg(long, default_value_t = 25)]
        batch: usize,
        /// Also write FILE.json and FILE.md.
        #[arg(long, value_name = "FILE")]
        out: Option<PathBuf>,
        #[arg(long)]
        json: bool,
        /// Rollout GIFs of the first N trials per policy and offset, in FILE-gifs/.
        #[arg(long, default_value_t = 0, value_name = "N")]
        gifs: usize,
        /// Camera of the GIFs (default: the first of [cameras] views).
        #[arg(long)]
        gif_camera: Option<String>,
        /// Seed block of the trials (docs/evaluation.md): `test` for tables, `validation`
        /// for anything that chooses.
        #[arg(long, value_enum, default_value = "test")]
        trial_seeds: TrialSeeds,
        /// Show the policies the robot's frames with the robot re-rendered over itself at its
        /// measured joints (the robot overlay's test-time step, for policies trained on
        /// overlaid frames).
        #[arg(long)]
        rerender_robot: bool,
    },
    /// The calibration board that locates a camera in the robot frame.
    Calibrate {
        #[command(subcommand)]
        action: CalibrateAction,
    },
    /// Bring real recordings in as episodes (RealSense bags, image folders).
    Import {
        #[command(subcommand)]
        action: ImportAction,
    },
    /// Convert data to the field's standard formats.
    Export {
        #[command(subcommand)]
        action: ExportAction,
    },
    /// Inspect and validate episodes and datasets.
    Data {
        #[command(subcommand)]
        action: DataAction,
    },
    /// Performance measurements against reference implementations.
    Bench {
        #[command(subcommand)]
        action: BenchAction,
    },
    /// Inspect configuration.
    Config {
        #[command(subcommand)]
        action: ConfigAction,
    },
    /// Internal: one BC seed of `run`, trained from the request file its parent wrote.
    #[command(hide = true)]
    StageChild {
        #[arg(value_name = "REQUEST_JSON")]
        request: PathBuf,
    },
}

#[derive(Debug, Subcommand)]
pub enum ModuleAction {
    /// Every module in the search path (WATCHLEARN_MODULE_PATH, else ./models then the user's
    /// data folder), first found first.
    List,
    /// A module's manifest: tasks, image size, cameras, how each model was made.
    Show { name: String },
    /// Check every file of a module against the SHA-256 in its module.toml.
    Verify { name: String },
    /// Write a verified module as one .tar.zst archive; with --keypoints, a new version of it
    /// whose keypoint model is a fine-tune of its own (module.toml records the labels).
    Pack {
        name: String,
        #[arg(long, value_name = "FILE")]
        out: PathBuf,
        /// A `keypoints train --init-model` run fine-tuned from the module's keypoint model.
        #[arg(long, value_name = "RUN", requires = "new_name")]
        keypoints: Option<PathBuf>,
        /// The new module's name.
        #[arg(long = "as", value_name = "NAME", requires = "keypoints")]
        new_name: Option<String>,
    },
    /// Unpack a `module pack` archive into the user's module folder (or --into), verified.
    Install {
        file: PathBuf,
        /// Module folder to install into (default: the user's data folder).
        #[arg(long, value_name = "DIR")]
        into: Option<PathBuf>,
    },
    /// For a module's author: rewrite [files] of DIR/module.toml from the files there now.
    Seal { dir: PathBuf },
}

#[derive(Debug, Subcommand)]
pub enum ConfigAction {
    /// Print the effective config (defaults, then --config FILE, then flags) as TOML.
    Print,
}

#[derive(Debug, Subcommand)]
pub enum RobotAction {
    /// Forward kinematics: link8 (flange) and hand poses, base at the world origin, as JSON.
    Fk {
        /// JSON file: `[[q1, ..., q7], ...]`, radians.
        #[arg(long, value_name = "FILE")]
        joints: PathBuf,
    },
}

/// Rendering options shared by the commands that produce images.
#[derive(Debug, Args, Clone)]
pub struct RenderArgs {
    /// Square image size in pixels (overrides [cameras] size).
    #[arg(long, value_name = "PX")]
    pub size: Option<u32>,
    /// Perturb the camera poses per episode as if set up by eye.
    #[arg(long)]
    pub camera_jitter: bool,
    /// Exact depth (quantised to 1 mm) instead of the D435 noise model.
    #[arg(long)]
    pub no_depth_noise: bool,
    /// Random scene styles: backgrounds, colours, lighting, skin, distractors.
    #[arg(long)]
    pub variety: bool,
    /// The person's look, over the scene style: default, light, dark, bare-forearm,
    /// blue-glove, large-hand, small-hand, random (skin or glove, sleeve colour and length,
    /// hand size drawn per episode) or a JSON object ({"skin_rgb": [r, g, b], "sleeve_rgb":
    /// …, "sleeve_from_wrist_m": 0.2, "hand_scale": 1.1}).
    #[arg(long, value_name = "LOOK")]
    pub appearance: Option<watchlearn_sim::embodiment::AppearanceChoice>,
}

impl RenderArgs {
    pub fn options(&self) -> watchlearn_pipeline::config::RenderOptions {
        watchlearn_pipeline::config::RenderOptions {
            size: self.size,
            camera_jitter: self.camera_jitter,
            no_depth_noise: self.no_depth_noise,
            variety: self.variety,
            appearance: self.appearance,
        }
    }
}

fn parse_demonstrator(s: &str) -> Result<DemonstratorKind, String> {
    match s {
        "oracle" => Ok(DemonstratorKind::Oracle),
        "human" => Ok(DemonstratorKind::Human),
        _ => Err(format!(
            "unknown demonstrator '{s}' (expected oracle or human)"
        )),
    }
}

#[derive(Debug, Subcommand)]
pub enum DemosAction {
    /// Record demonstrations at 20 Hz into episode directories under --out.
    Record {
        #[arg(long)]
        task: TaskKind,
        #[arg(long, default_value = "human")]
        embodiment: Embodiment,
        /// Who moves: oracle (IK waypoints) or human (simulated person); default: the human
        /// for the human embodiment, the oracle for the robot.
        #[arg(long, value_parser = parse_demonstrator)]
        demonstrator: Option<DemonstratorKind>,
        #[arg(long, default_value_t = 10)]
        episodes: usize,
        #[arg(long, value_name = "DIR")]
        out: PathBuf,
        /// Start perturbation d: U(±d, ±d, +d) cm.
        #[arg(long, default_value_t = 0.0, value_name = "D")]
        offset_cm: f64,
        /// Instead of the task, the human moves the held object by DX,DY,DZ cm and stops
        /// (the paper's Table 1 experiment uses 20,20,0).
        #[arg(
            long,
            value_name = "DX,DY,DZ",
            value_delimiter = ',',
            allow_negative_numbers = true
        )]
        translate_cm: Option<Vec<f64>>,
        /// Also write every frame as the robot would show it at the same pose and state
        /// (`<camera>/robot_truth/`): the paired truth `translate score` compares against.
        #[arg(long)]
        robot_truth: bool,
        #[command(flatten)]
        render: RenderArgs,
    },
    /// Success rates of the demonstrators per task, embodiment and start offset.
    Stats {
        #[arg(long, value_delimiter = ',', default_value = "place,pour")]
        tasks: Vec<TaskKind>,
        #[arg(long, value_delimiter = ',', default_value = "robot,human")]
        embodiments: Vec<Embodiment>,
        #[arg(long, value_delimiter = ',', default_value = "0,3,5")]
        offsets: Vec<f64>,
        /// Seeds per cell (seed, seed+1, …).
        #[arg(long, default_value_t = 100)]
        trials: usize,
        #[arg(long)]
        json: bool,
    },
}

#[derive(Debug, Subcommand)]
pub enum SimAction {
    /// PNGs of the task scenes in both embodiments from both cameras (RGB + depth preview).
    Render {
        /// place, pour or all.
        #[arg(long, default_value = "all")]
        task: String,
        #[arg(long, value_name = "DIR", default_value = "sim-render")]
        out: PathBuf,
        /// Demonstrator steps to take before rendering.
        #[arg(long, default_value_t = 0)]
        steps: usize,
        #[command(flatten)]
        render: RenderArgs,
    },
    /// Animated GIF of one camera of an episode.
    Gif {
        episode: PathBuf,
        /// Camera name (default: the episode's first).
        #[arg(long)]
        camera: Option<String>,
        /// Output file (default: EPISODE/<camera>.gif).
        #[arg(long, value_name = "FILE")]
        out: Option<PathBuf>,
        /// Keep every N-th frame.
        #[arg(long, default_value_t = 1)]
        every: usize,
    },
    /// Labelled images (RGB, depth, keypoints) with scene variety and random wrist poses.
    Images {
        #[arg(long)]
        task: TaskKind,
        #[arg(long, default_value = "human")]
        embodiment: Embodiment,
        /// Images per camera.
        #[arg(long, default_value_t = 100)]
        count: usize,
        #[arg(long, value_name = "DIR")]
        out: PathBuf,
        /// Also each view's clean plate (the scenery alone) and its label image, for a
        /// segmenter with `[segment] clean_plate = true`.
        #[arg(long)]
        clean_plates: bool,
        #[command(flatten)]
        render: RenderArgs,
    },
    /// The same random states rendered with the human hand (hand/) and with the robot
    /// (robot/), same file names: unpaired training sets (use different seeds) and paired
    /// ground truth for `translate select`.
    Pairs {
        #[arg(long)]
        task: TaskKind,
        /// States (each seen by every camera).
        #[arg(long, default_value_t = 100)]
        count: usize,
        #[arg(long, value_name = "DIR")]
        out: PathBuf,
        #[command(flatten)]
        render: RenderArgs,
    },
}

#[derive(Debug, Subcommand)]
pub enum BenchAction {
    /// The demonstration service on loopback: CLIENTS threads uploading small recordings and
    /// polling their status for SECONDS; request latencies (p50, p99), uploads/s, and every
    /// upload accounted for.
    Serve {
        #[arg(long, default_value_t = 50)]
        clients: usize,
        #[arg(long, default_value_t = 60)]
        seconds: u64,
        /// Frames per uploaded recording (16×12 colour and depth PNGs in a tar).
        #[arg(long, default_value_t = 4)]
        frames: usize,
        #[arg(long)]
        json: bool,
    },
    /// Env steps/s with two RGB-D renders per step on one thread, place and pour, with the
    /// PyBullet reference (bench/reference/pybullet_sim.py) run beside it.
    Sim {
        #[arg(long, default_value_t = 200)]
        steps: usize,
        /// Square image size (overrides [cameras] size).
        #[arg(long, value_name = "PX")]
        size: Option<u32>,
        /// Also run the PyBullet reference with this Python (e.g. .venv/bin/python).
        #[arg(long, value_name = "PYTHON")]
        reference: Option<PathBuf>,
        #[arg(long)]
        json: bool,
    },
    /// Keypoint network: inference (batch 1) and training-step time, with the same network in
    /// PyTorch (bench/reference/keypoint_model.py) run beside it.
    Keypoints {
        #[arg(long, default_value_t = 256)]
        size: i64,
        #[arg(long, default_value_t = 128)]
        train_size: i64,
        #[arg(long, default_value_t = 8)]
        train_batch: i64,
        #[arg(long, default_value_t = 20)]
        iters: usize,
        /// Backbone (overrides [keypoints.model] backbone).
        #[arg(long)]
        backbone: Option<watchlearn_nn::efficientnet::EfficientNetVariant>,
        /// Also run the PyTorch reference with this Python (e.g. .venv/bin/python).
        #[arg(long, value_name = "PYTHON")]
        reference: Option<PathBuf>,
    },
    /// The robot overlay's time per frame by step (removal, alignment, IK, render,
    /// composite) and the person segmenter's, against CycleGAN's generator on the same frame.
    Overlay {
        #[arg(long, default_value_t = 256)]
        size: u32,
        /// Also time the segmenter run at this side, the frame resized in and the mask out (a
        /// segmenter trained at that size; default: half of --size).
        #[arg(long)]
        segmenter_size: Option<u32>,
        #[arg(long, default_value_t = 60)]
        frames: usize,
    },
    /// BC training step ([bc] config: two views, random shift and colour jitter, Adam) with the
    /// images channels last, as `bc train` runs, against the channels-first baseline, in one run.
    Bc {
        #[arg(long, default_value_t = 64)]
        size: i64,
        #[arg(long, default_value_t = 10)]
        iters: usize,
    },
    /// CycleGAN training step (both generators, then both discriminators) vs PyTorch.
    Translate {
        #[arg(long, default_value_t = 128)]
        size: i64,
        #[arg(long, default_value_t = 1)]
        batch: i64,
        #[arg(long, default_value_t = 5)]
        iters: usize,
        /// Also run the PyTorch reference with this Python (e.g. .venv/bin/python).
        #[arg(long, value_name = "PYTHON")]
        reference: Option<PathBuf>,
    },
}

#[derive(Debug, Subcommand)]
pub enum TranslateAction {
    /// Train on unpaired folders of hand and robot images; resumable, checkpoints every
    /// [translate] checkpoint_every epochs.
    Train {
        /// Images of the human hand (domain A).
        #[arg(long, value_name = "DIR")]
        hand: PathBuf,
        /// Images of the robot (domain B).
        #[arg(long, value_name = "DIR")]
        robot: PathBuf,
        #[arg(long, value_name = "DIR")]
        out: PathBuf,
        /// Continue the run in --out from its last completed epoch.
        #[arg(long)]
        resume: bool,
        /// Epochs at the initial learning rate (overrides [translate] epochs).
        #[arg(long)]
        epochs: Option<usize>,
        /// Epochs of linear decay after them (overrides [translate] decay_epochs).
        #[arg(long)]
        decay_epochs: Option<usize>,
        /// Resize images to this square size (default: the hand images' size).
        #[arg(long, value_name = "PX")]
        size: Option<u32>,
        /// Fine-tune an earlier run (a pre-trained module): its selected generators, and its
        /// discriminators when its training state is from that epoch.
        #[arg(long, value_name = "RUN")]
        init_model: Option<PathBuf>,
    },
    /// Score every checkpoint of a run (variation ratio; PSNR/SSIM against paired robot images)
    /// and pick one; writes RUN/selection.json.
    Select {
        #[arg(long, value_name = "RUN")]
        model: PathBuf,
        /// Validation hand images.
        #[arg(long, value_name = "DIR")]
        hand: PathBuf,
        /// The true robot images of the same states, same file names (`sim pairs`).
        #[arg(long, value_name = "DIR")]
        robot: Option<PathBuf>,
        /// A `keypoints train` run that finds the gripper in robot images: adds the wrist
        /// position error between translated and true images (needs --robot).
        #[arg(long, value_name = "RUN")]
        keypoints: Option<PathBuf>,
        /// Checkpoints whose outputs vary less than this fraction of their inputs' variation
        /// count as collapsed.
        #[arg(long, default_value_t = 0.5)]
        min_variation: f64,
        #[arg(long)]
        json: bool,
    },
    /// Translate the frames of an episode (or a folder of episodes), every camera.
    Apply {
        episodes: PathBuf,
        /// cyclegan (a `translate train` run, --model) or overlay (the person removed with the
        /// episode's clean plate and the robot drawn at the tracked grasp: --segmenter; needs
        /// `keypoints track` first).
        #[arg(long, default_value = "cyclegan")]
        method: TranslatorMethod,
        /// The CycleGAN run (--method cyclegan).
        #[arg(long, value_name = "RUN", required_if_eq("method", "cyclegan"))]
        model: Option<PathBuf>,
        /// Checkpoint epoch (default: the run's selection, else its latest).
        #[arg(long)]
        epoch: Option<usize>,
        /// A `segment train` run (--method overlay).
        #[arg(long, value_name = "RUN", required_if_eq("method", "overlay"))]
        segmenter: Option<PathBuf>,
        /// The camera whose keypoint track poses the robot (default: the first with one).
        #[arg(long, value_name = "NAME")]
        track_camera: Option<String>,
        /// Draw the robot at the tracked grasp as it is, without first moving it onto the
        /// person's measured surface (one offset per episode, from the hand model aligned to
        /// the depth of the segmented person).
        #[arg(long)]
        no_align: bool,
    },
    /// SSIM and PSNR of translated frames (either method) against the paired robot frames of
    /// simulated episodes recorded with `demos record --robot-truth`, per camera.
    Score {
        episodes: PathBuf,
        #[arg(long)]
        json: bool,
    },
    /// A PNG grid: input, translated and reconstructed images (like the paper's Fig. 7).
    Grid {
        #[arg(long, value_name = "RUN")]
        model: PathBuf,
        #[arg(long, value_name = "DIR")]
        hand: PathBuf,
        #[arg(long)]
        epoch: Option<usize>,
        #[arg(long, default_value_t = 6)]
        count: usize,
        #[arg(long, value_name = "FILE")]
        out: PathBuf,
    },
}

/// Options shared by `sqil train` and `raq train`.
#[derive(Debug, clap::Args)]
pub struct OnlineArgs {
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    /// Environment steps in all (overrides [online] steps).
    #[arg(long)]
    pub steps: Option<u64>,
    /// Continue the run in --out from its last checkpoint.
    #[arg(long)]
    pub resume: bool,
    /// Write a resumable checkpoint at the first episode end after every N steps.
    #[arg(long, default_value_t = 2000, value_name = "N")]
    pub checkpoint_every: u64,
    /// Keep training after the success window passes [online] stop_success_rate.
    #[arg(long)]
    pub no_early_stop: bool,
}

#[derive(Debug, Subcommand)]
pub enum SqilAction {
    /// Train on demonstration episodes while interacting with the simulated robot.
    Train {
        /// Episodes, or folders of episodes (repeatable); the run uses their task, cameras
        /// and image size.
        #[arg(long = "demos", value_name = "DIR", required = true)]
        demos: Vec<PathBuf>,
        #[arg(long)]
        task: Option<TaskKind>,
        /// Frames of the demonstrations: rgb (as recorded), translated (`translate apply`) or
        /// translated+rgb (each demonstration in both, the same actions).
        #[arg(long, default_value = "rgb", value_parser = image_stream())]
        images: watchlearn_data::ImageStream,
        #[arg(long, default_value = "truth", value_parser = action_stream())]
        actions: watchlearn_data::ActionStream,
        #[arg(long, default_value = "front")]
        action_camera: String,
        #[command(flatten)]
        common: OnlineArgs,
    },
}

#[derive(Debug, Subcommand)]
pub enum RaqAction {
    /// Pre-train the success classifier on goal images, then learn from its reward.
    Train {
        #[arg(long)]
        task: TaskKind,
        /// Square image size (overrides [cameras] size).
        #[arg(long, value_name = "PX")]
        size: Option<u32>,
        /// Goal images for the classifier (default: the paper's 248 placement / 120 pouring).
        #[arg(long, value_name = "N")]
        positives: Option<usize>,
        #[command(flatten)]
        common: OnlineArgs,
    },
}

#[derive(Debug, Subcommand)]
pub enum BcAction {
    /// Train on episodes: (image per camera, action) pairs; checkpoints every epoch.
    Train {
        /// Episodes, or folders of episodes (repeatable).
        #[arg(long = "demos", value_name = "DIR", required = true)]
        demos: Vec<PathBuf>,
        #[arg(long, value_name = "DIR")]
        out: PathBuf,
        /// Frames to learn from: rgb (as recorded), translated (`translate apply`) or
        /// translated+rgb (each frame in both, the same action).
        #[arg(long, default_value = "rgb", value_parser = image_stream())]
        images: watchlearn_data::ImageStream,
        /// Actions to imitate: truth (recorded) or keypoints (`keypoints track`).
        #[arg(long, default_value = "truth", value_parser = action_stream())]
        actions: watchlearn_data::ActionStream,
        /// Camera whose tracked actions to use with --actions keypoints.
        #[arg(long, default_value = "front")]
        action_camera: String,
        /// Epochs in all (overrides [bc] epochs).
        #[arg(long)]
        epochs: Option<usize>,
        /// Start every view's encoder from this `keypoints train` run's backbone (same
        /// EfficientNet variant as [bc] backbone) instead of a random initialisation.
        #[arg(long, value_name = "KEYPOINT_RUN")]
        encoder_init: Option<PathBuf>,
        #[arg(long)]
        resume: bool,
    },
    /// Re-estimate a trained policy's batch-norm statistics on unpaired images of the robot
    /// (AdaBN): for policies trained on translated images, the statistics of the robot's own.
    Adapt {
        /// A `bc train` run (changed in place; policy.json records the images).
        run: PathBuf,
        /// Folder of robot images named <anything>_<camera>.png, as `sim pairs` writes robot/.
        #[arg(long, value_name = "DIR")]
        images: PathBuf,
    },
}

/// What a real recording is of, shared by the importers.
#[derive(Debug, Args)]
pub struct RecordingArgs {
    /// The episode directory to create (must not exist).
    #[arg(long, value_name = "EPISODE_DIR")]
    pub out: PathBuf,
    /// Name of the camera in the episode (`keypoints track --camera` uses it).
    #[arg(long, default_value = "realsense")]
    pub camera: String,
    /// What the recording shows (free text; `place` and `pour` are the simulator's tasks).
    #[arg(long, default_value = "unknown")]
    pub task: String,
    /// Who demonstrates: human or robot.
    #[arg(long, default_value = "human")]
    pub embodiment: String,
    /// The camera's pose in the robot frame, JSON {"pos": [x, y, z], "quat_xyzw": [x, y, z, w]}.
    /// Without it the camera is located from the calibration board in the first frames; with
    /// neither, the pose is unknown (identity: tracked actions then come out in camera axes).
    #[arg(long, value_name = "FILE")]
    pub camera_pose: Option<PathBuf>,
    /// The calibration board's file (layout and where it lies; default the shipped
    /// config/boards/default.toml's, printed by `watchlearn calibrate print`). Given, the recording must
    /// show it.
    #[arg(long, value_name = "FILE", conflicts_with_all = ["camera_pose", "no_board"])]
    pub board: Option<PathBuf>,
    /// Do not look for the calibration board.
    #[arg(long, conflicts_with = "camera_pose")]
    pub no_board: bool,
    /// Look for the board in this many first frames (and the clean plate).
    #[arg(long, value_name = "N", default_value_t = watchlearn_pipeline::import::DEFAULT_BOARD_FRAMES)]
    pub board_frames: usize,
    /// The recording's first N frames show the scene without the person: they become the
    /// clean plate the robot overlay fills the person's pixels from, not demonstration frames.
    #[arg(long, value_name = "N", conflicts_with = "clean_plate")]
    pub clean_plate_frames: Option<usize>,
    /// An imported episode of the empty scene (same camera, same pose) whose frames' median is
    /// the clean plate.
    #[arg(long, value_name = "EPISODE_DIR")]
    pub clean_plate: Option<PathBuf>,
}

impl RecordingArgs {
    pub fn recording(&self) -> watchlearn_pipeline::import::Recording {
        watchlearn_pipeline::import::Recording {
            out: self.out.clone(),
            camera: self.camera.clone(),
            task: self.task.clone(),
            embodiment: self.embodiment.clone(),
            camera_pose: self.camera_pose.clone(),
            clean_plate: match (self.clean_plate_frames, &self.clean_plate) {
                (Some(n), _) => watchlearn_pipeline::import::CleanPlateSource::FirstFrames(n),
                (None, Some(dir)) => {
                    watchlearn_pipeline::import::CleanPlateSource::Episode(dir.clone())
                }
                (None, None) => watchlearn_pipeline::import::CleanPlateSource::None,
            },
            board: match (&self.board, self.no_board) {
                (Some(file), _) => watchlearn_pipeline::import::BoardChoice::File(file.clone()),
                (None, true) => watchlearn_pipeline::import::BoardChoice::Off,
                (None, false) => watchlearn_pipeline::import::BoardChoice::Shipped,
            },
            board_frames: self.board_frames,
        }
    }
}

#[derive(Debug, Subcommand)]
pub enum CalibrateAction {
    /// Write the board as a PNG to print (at 100 %), with the sizes to check.
    Print {
        /// The board file (default the shipped config/boards/default.toml's board).
        #[arg(long, value_name = "FILE")]
        board: Option<PathBuf>,
        #[arg(long, value_name = "FILE.png")]
        out: PathBuf,
        #[arg(long, default_value_t = 300.0)]
        dpi: f64,
    },
}

#[derive(Debug, Subcommand)]
pub enum ImportAction {
    /// A RealSense recording: a .bag (rosbag v1, SDK ≤ 2.54) or a .db3 / rosbag2 folder (ROS 2,
    /// what the SDK and realsense-viewer write today), told apart by content: colour, depth
    /// registered to colour, intrinsics, stamps.
    Bag {
        /// The .bag or .db3 file, or a rosbag2 folder (with metadata.yaml).
        file: PathBuf,
        #[command(flatten)]
        recording: RecordingArgs,
    },
    /// A folder with rgb/ (PNG/JPEG), depth/ (16-bit PNG, registered to colour) and
    /// intrinsics.json|yaml (fx, fy, cx, cy, width, height, depth_scale; OpenCV pixel centres).
    Folder {
        /// The folder.
        dir: PathBuf,
        #[command(flatten)]
        recording: RecordingArgs,
        /// Frame rate of the sequence.
        #[arg(long, default_value_t = 20.0)]
        fps: f64,
    },
}

#[derive(Debug, Subcommand)]
pub enum DataAction {
    /// Validate an episode or a dataset: frames per stream, image sizes and types, intrinsics,
    /// valid depth, timestamps. Exits non-zero when something is wrong.
    Check {
        /// An episode or a folder of episodes.
        dir: PathBuf,
        /// Print the findings as JSON.
        #[arg(long)]
        json: bool,
    },
}

#[derive(Debug, Subcommand)]
pub enum ExportAction {
    /// Keypoint labels as COCO keypoint JSON (from `sim images` folders or episodes).
    Coco {
        /// Labelled images: a folder with labels.jsonl, an episode or a folder of episodes
        /// (repeatable).
        #[arg(required = true)]
        data: Vec<PathBuf>,
        /// The JSON file to write; image paths in it are relative to its folder.
        #[arg(long, value_name = "FILE")]
        out: PathBuf,
    },
    /// Episodes as a LeRobotDataset v3.0 (images inside the parquet files), for LeRobot's
    /// `LeRobotDataset(repo_id, root=DIR)`.
    Lerobot {
        /// Episodes or folders of episodes (repeatable).
        #[arg(required = true)]
        demos: Vec<PathBuf>,
        /// The dataset directory to create.
        #[arg(long, value_name = "DIR")]
        out: PathBuf,
        /// Cameras to export (repeatable; default: all of the first episode's).
        #[arg(long = "camera")]
        cameras: Vec<String>,
        /// Frames to export: the recorded colour frames or the translated ones.
        #[arg(long, default_value = "rgb", value_parser = image_stream())]
        images: watchlearn_data::ImageStream,
        /// Actions to export: the recorded ones or those tracked from keypoints.
        #[arg(long, default_value = "truth", value_parser = action_stream())]
        actions: watchlearn_data::ActionStream,
        /// The camera whose tracked actions to export (with --actions keypoints).
        #[arg(long, default_value = "front")]
        action_camera: String,
    },
}

/// Which translator turns the person's frames into the robot's.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum TranslatorMethod {
    Cyclegan,
    Overlay,
}

#[derive(Debug, Subcommand)]
pub enum SegmentAction {
    /// Train on labelled masks (`sim images` folders or simulated episodes); checkpoints every
    /// epoch.
    Train {
        /// Labelled images with masks (repeatable).
        #[arg(long, value_name = "PATH", required = true)]
        data: Vec<PathBuf>,
        #[arg(long, value_name = "DIR")]
        out: PathBuf,
        /// Continue the run in --out from its last checkpoint.
        #[arg(long)]
        resume: bool,
        /// Epochs in all (overrides [segment.train] epochs).
        #[arg(long)]
        epochs: Option<usize>,
        /// Backbone: small, b0 … b7 (overrides [segment.model] backbone).
        #[arg(long)]
        backbone: Option<watchlearn_nn::efficientnet::EfficientNetVariant>,
        /// Start from a run: a `keypoints train` run's backbone (a task module's keypoint
        /// model), or every weight of a `segment train` run (fine-tune, e.g. at a larger size).
        #[arg(long, value_name = "RUN")]
        init_model: Option<PathBuf>,
    },
    /// Person IoU of a segmenter on labelled images.
    Eval {
        #[arg(long, value_name = "RUN")]
        model: PathBuf,
        #[arg(long, value_name = "PATH", required = true)]
        data: Vec<PathBuf>,
        /// Also draw the images it segments worst (image | errors: green found, red taken
        /// wrongly, blue missed) into this PNG.
        #[arg(long, value_name = "FILE.png")]
        errors: Option<PathBuf>,
        /// How many images `--errors` shows.
        #[arg(long, default_value_t = 12, requires = "errors")]
        worst: usize,
    },
}

#[derive(Debug, Subcommand)]
pub enum KeypointsAction {
    /// Train on labelled images; checkpoints every epoch.
    Train {
        /// Labelled images (repeatable): a folder with labels.jsonl (`sim images`), a COCO
        /// keypoint .json file, an episode or a folder of episodes.
        #[arg(long, value_name = "PATH", required = true)]
        data: Vec<PathBuf>,
        #[arg(long, value_name = "DIR")]
        out: PathBuf,
        /// Continue the run in --out from its last checkpoint.
        #[arg(long)]
        resume: bool,
        /// Epochs in all (overrides [keypoints.train] epochs).
        #[arg(long)]
        epochs: Option<usize>,
        /// Backbone: small, b0 … b7 (overrides [keypoints.model] backbone).
        #[arg(long)]
        backbone: Option<watchlearn_nn::efficientnet::EfficientNetVariant>,
        /// Start the backbone from torchvision weights (.safetensors, e.g. ImageNet).
        #[arg(long, value_name = "FILE", conflicts_with = "init_model")]
        init_weights: Option<PathBuf>,
        /// Start the whole model from an earlier `keypoints train` run (fine-tuning).
        #[arg(long, value_name = "RUN")]
        init_model: Option<PathBuf>,
        /// Train crop-and-refine's second pass: on hand-centred crops of full-resolution
        /// labelled images ([keypoints.refine] crop_px, jitter_px, crops_per_image).
        #[arg(long)]
        refine: bool,
    },
    /// Track keypoints in an episode: writes keypoints_<camera>.jsonl and actions_<camera>.json.
    Track {
        episode: PathBuf,
        /// A `keypoints train` run directory.
        #[arg(long, value_name = "RUN")]
        model: PathBuf,
        /// Crop-and-refine: a `keypoints train --refine` run that locates the keypoints again
        /// in the camera's full-resolution frames (camera <camera>_full).
        #[arg(long, value_name = "RUN")]
        refine: Option<PathBuf>,
        #[arg(long, default_value = "front")]
        camera: String,
        /// Camera-to-robot frame: naive (camera as set up by eye), calibrated (extrinsics) or
        /// levelled (naive, tilt corrected by the table plane in the depth).
        #[arg(long, default_value = "calibrated", value_parser = frame_mode())]
        mode: watchlearn_pipeline::keypoints::FrameMode,
    },
    /// Tracking against the simulator's ground truth: 2D/3D errors and total motion recovered.
    Eval {
        /// Folder of simulated episodes.
        #[arg(long, value_name = "DIR")]
        episodes: PathBuf,
        #[arg(long, value_name = "RUN")]
        model: PathBuf,
        /// Crop-and-refine's second pass (see `keypoints track --refine`).
        #[arg(long, value_name = "RUN")]
        refine: Option<PathBuf>,
        #[arg(long, default_value = "front")]
        camera: String,
        #[arg(long)]
        json: bool,
    },
    /// Each keypoint's 2D error on labelled images of any size, in pixels and in hand sizes:
    /// before / after a fine-tune, or a model on real photos.
    Score {
        /// A `keypoints train` run directory or a module's keypoint model.
        #[arg(
            long,
            value_name = "RUN",
            required_unless_present = "module",
            conflicts_with = "module"
        )]
        model: Option<PathBuf>,
        /// A task module's keypoint model, by name (`watchlearn module list`).
        #[arg(long, value_name = "NAME")]
        module: Option<String>,
        /// Labelled images (repeatable): a `sim images` folder, a COCO keypoint .json file,
        /// an episode or a folder of episodes.
        #[arg(long, value_name = "PATH", required = true)]
        data: Vec<PathBuf>,
        /// How the model sees an image: `frame` (whole, at its learnt scale, as tracking
        /// does) or `hand-box` (top-down, a window around each image's labelled hand box).
        #[arg(long, default_value = "frame", value_parser = named::<watchlearn_pipeline::score::ScoreCrop>(["frame", "hand-box"]))]
        crop: watchlearn_pipeline::score::ScoreCrop,
        #[arg(long)]
        json: bool,
    },
}

/// A parser that lists the accepted names in `--help` and parses them with the library's
/// `FromStr` (the library knows no clap).
fn named<T>(
    names: impl IntoIterator<Item = &'static str>,
) -> impl clap::builder::TypedValueParser<Value = T>
where
    T: std::str::FromStr + Clone + Send + Sync + 'static,
    T::Err: std::fmt::Debug,
{
    use clap::builder::TypedValueParser as _;
    clap::builder::PossibleValuesParser::new(names)
        .map(|s| s.parse::<T>().expect("a listed name parses"))
}

fn image_stream() -> impl clap::builder::TypedValueParser<Value = watchlearn_data::ImageStream> {
    named(watchlearn_data::ImageStream::ALL.map(|s| s.name()))
}

fn action_stream() -> impl clap::builder::TypedValueParser<Value = watchlearn_data::ActionStream> {
    named(watchlearn_data::ActionStream::ALL.map(|s| s.name()))
}

fn frame_mode()
-> impl clap::builder::TypedValueParser<Value = watchlearn_pipeline::keypoints::FrameMode> {
    named(watchlearn_pipeline::keypoints::FrameMode::ALL.map(|m| m.name()))
}

/// Which of the protocol's trial blocks an evaluation draws its starts from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum TrialSeeds {
    Test,
    Validation,
}

impl TrialSeeds {
    /// Seed of trial 0 (trial i uses this plus i).
    pub fn first(self, trials: usize) -> anyhow::Result<u64> {
        let block = match self {
            Self::Test => watchlearn_eval::SeedBlock::Test,
            Self::Validation => watchlearn_eval::SeedBlock::Validation,
        };
        Ok(block.trials(trials)?.start)
    }
}

/// Where the service keeps its state.
#[derive(Debug, clap::Args)]
pub struct BackingArgs {
    /// Data folder of the one-machine default: watchlearn.db, store/, work/.
    #[arg(long, value_name = "DIR", default_value = "service")]
    pub data: PathBuf,
    /// Metadata and job queue: sqlite://PATH or postgres://USER:PASSWORD@HOST/DB
    /// (default sqlite://DATA/watchlearn.db).
    #[arg(long, value_name = "URL", env = "WATCHLEARN_DATABASE")]
    pub database: Option<String>,
    /// Files: a directory or s3://BUCKET/PREFIX (endpoint and keys from AWS_* variables;
    /// default DATA/store).
    #[arg(long, value_name = "URL", env = "WATCHLEARN_STORE")]
    pub store: Option<String>,
    /// Local scratch for uploads and jobs (default DATA/work).
    #[arg(long, value_name = "DIR")]
    pub work: Option<PathBuf>,
}

impl BackingArgs {
    pub fn backing(&self) -> watchlearn_service::Backing {
        let local = watchlearn_service::Backing::local(&self.data);
        watchlearn_service::Backing {
            database: self.database.clone().unwrap_or(local.database),
            store: self.store.clone().unwrap_or(local.store),
            work_dir: self.work.clone().unwrap_or(local.work_dir),
        }
    }
}

/// How long a worker's lease on a job lasts without a heartbeat.
#[derive(Debug, clap::Args)]
pub struct LeaseArgs {
    /// Seconds; a killed worker's job is taken over this long after its last heartbeat.
    #[arg(long, default_value_t = 30)]
    pub lease_seconds: u64,
}

#[derive(Debug, Subcommand)]
pub enum ServeAction {
    /// API tokens.
    Token {
        #[command(subcommand)]
        action: TokenAction,
    },
}

#[derive(Debug, Subcommand)]
pub enum TokenAction {
    /// Make a token and print it (it is stored only as an argon2 hash: keep it).
    Create {
        /// uploader (its own recordings and jobs) or admin (everything, tokens).
        #[arg(long)]
        role: watchlearn_service::auth::Role,
        /// Who it is for: the owner of what it uploads.
        #[arg(long)]
        name: String,
    },
    /// Every token: id, role, name, when it was made (never the secret).
    List {
        #[arg(long)]
        json: bool,
    },
    /// Revoke a token by its id (the 12 hex digits after `wl_`, as `token list` shows).
    Revoke { id: String },
}
