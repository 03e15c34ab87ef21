//! The environment API that demonstrators, policies and evaluation use: `reset(seed)` and
//! `step(action)`, observations from the configured cameras (RGB, noisy depth in mm, labels,
//! ground-truth keypoints) plus proprioception, and a vectorised wrapper over threads.

use nalgebra::{Isometry3, Point3};
use rand::rngs::{SmallRng, StdRng};
use rand::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};
use watchlearn_geometry::{CameraIntrinsics, DepthNoiseModel};

use crate::cameras::{CameraConfig, CameraConfigError, CameraName, RigCamera, camera_rig};
use crate::embodiment::{AppearanceChoice, Effector, Embodiment, HumanAppearance};
use crate::place::TaskConfigError;
use crate::render::{Camera, Frame, Rasterizer, Scene};
use crate::scene::{Cast, SceneStyle, compose, compose_cast, labels, paint_background};
use crate::task::{ActionError, Task, TaskKind, TaskState, TasksConfig};

/// Everything that defines an environment.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EnvConfig {
    pub task: TaskKind,
    pub embodiment: Embodiment,
    pub tasks: TasksConfig,
    pub cameras: CameraConfig,
    pub depth_noise: DepthNoiseModel,
    /// Random scene styles (backgrounds, colours, lighting, distractors) per episode.
    pub variety: bool,
    /// The person's appearance, over the style's (`variety`'s or the plain one): a fixed one,
    /// or one drawn per episode from a stream of its own.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub appearance: Option<AppearanceChoice>,
}

impl Default for EnvConfig {
    fn default() -> Self {
        Self {
            task: TaskKind::Place,
            embodiment: Embodiment::Robot,
            tasks: TasksConfig::default(),
            cameras: CameraConfig::default(),
            depth_noise: DepthNoiseModel::default(),
            variety: false,
            appearance: None,
        }
    }
}

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum EnvError {
    #[error(transparent)]
    Task(#[from] TaskConfigError),
    #[error(transparent)]
    Cameras(#[from] CameraConfigError),
    #[error("appearance: {0}")]
    Appearance(String),
}

/// A keypoint as one camera sees it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Keypoint2d {
    /// Pixel coordinates (pixel centres at +0.5).
    pub uv: [f64; 2],
    /// Depth along the optical axis, metres (camera-frame z).
    pub depth_m: f64,
    /// Inside the image and not hidden behind something else.
    pub visible: bool,
}

/// One camera's observation.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraView {
    pub name: CameraName,
    pub width: usize,
    pub height: usize,
    /// Row-major RGB8.
    pub rgb: Vec<u8>,
    /// Depth as the sensor reports it, millimetres, 0 = no reading.
    pub depth_mm: Vec<u16>,
    /// Object ids (`scene::labels`), row-major.
    pub labels: Vec<u16>,
    /// Ground truth, in `KEYPOINT_NAMES` order.
    pub keypoints: [Keypoint2d; 3],
}

#[derive(Debug, Clone, PartialEq)]
pub struct Obs {
    pub views: Vec<CameraView>,
    /// The same cameras at `cameras.full_size` (empty when that is 0), in `views`' order.
    pub full_views: Vec<CameraView>,
    /// TCP x, y, z (m), gripper rotation θ (rad), finger half-opening (m), held (0/1).
    pub proprio: [f64; 6],
    pub state: TaskState,
    /// Keypoints in the world frame, `KEYPOINT_NAMES` order.
    pub keypoints_world: [Point3<f64>; 3],
    /// Robot joint angles (none for the human).
    pub joints: Option<[f64; 7]>,
}

#[derive(Debug, Clone, PartialEq)]
pub struct Step {
    pub obs: Obs,
    /// Sparse task reward: 1 on the step the task succeeds and after, else 0.
    pub reward: f64,
    pub done: bool,
    pub success: bool,
}

/// Depth in front of a keypoint within which it still counts as visible: keypoints sit inside
/// the fingertips and wrist (up to 2.6 cm under the surface the camera sees).
const VISIBILITY_MARGIN_M: f64 = 0.03;

/// Seed stream of an episode's rendering randomness (camera jitter, style, depth noise), kept
/// apart from the task's own stream so that rendering options never change the physics.
const RENDER_STREAM: u64 = 0x9e37_79b9_7f4a_7c15;

/// Seed stream of the full-size twins' depth noise: apart from `RENDER_STREAM`'s draws, which
/// stay those of a run without twins.
const FULL_SIZE_NOISE_STREAM: u64 = 0x5851_f42d_4c95_7f2d;

/// Seed streams of the clean plate's and the robot stand-in's depth noise: rendering them
/// leaves the episode's own frames as they were.
const PLATE_NOISE_STREAM: u64 = 0x2545_f491_4f6c_dd1d;
const STAND_IN_NOISE_STREAM: u64 = 0x94d0_49bb_1331_11eb;
const CALIBRATION_NOISE_STREAM: u64 = 0xbf58_476d_1ce4_e5b9;
/// Seed stream of `--appearance random`: apart from `RENDER_STREAM`'s, so that choosing it
/// changes the person and nothing else of the scene.
const APPEARANCE_STREAM: u64 = 0xd6e8_feb8_6659_fd93;

/// Which seeded stream a render draws its depth noise from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum NoiseStream {
    Main,
    FullSize,
    Plate,
    StandIn,
    Calibration,
}

#[derive(Debug)]
pub struct Env {
    config: EnvConfig,
    task: Task,
    cameras: Vec<RigCamera>,
    style: SceneStyle,
    rasterizer: Rasterizer,
    scene: Scene,
    frame: Frame,
    rng: StdRng,
    /// Per-pixel depth noise draws ~130k numbers per step: a fast generator (xoshiro), seeded
    /// from the episode's stream, so noise stays reproducible per seed.
    noise_rng: SmallRng,
    /// The full-size twins' depth noise (`cameras.full_size`).
    full_noise_rng: SmallRng,
    plate_noise_rng: SmallRng,
    stand_in_noise_rng: SmallRng,
    calibration_noise_rng: SmallRng,
    /// The robot posed at the human's TCP for paired renders (`observe_robot_stand_in`),
    /// created on first use after each reset and moved by IK from its last joints.
    stand_in: Option<Effector>,
    seed: u64,
}

impl Env {
    /// Validates the config and resets to seed 0.
    pub fn new(config: EnvConfig) -> Result<Self, EnvError> {
        config.cameras.validate()?;
        if let Some(AppearanceChoice::Fixed(a)) = &config.appearance {
            a.check().map_err(EnvError::Appearance)?;
        }
        let task = Task::reset(config.task, &config.tasks, config.embodiment, 0)?;
        let mut env = Self {
            style: SceneStyle::plain(&task),
            task,
            cameras: Vec::new(),
            rasterizer: Rasterizer::new(),
            scene: Scene::default(),
            frame: Frame::default(),
            rng: StdRng::seed_from_u64(0),
            noise_rng: SmallRng::seed_from_u64(0),
            full_noise_rng: SmallRng::seed_from_u64(0),
            plate_noise_rng: SmallRng::seed_from_u64(0),
            stand_in_noise_rng: SmallRng::seed_from_u64(0),
            calibration_noise_rng: SmallRng::seed_from_u64(0),
            stand_in: None,
            seed: 0,
            config,
        };
        env.reset(0);
        Ok(env)
    }

    pub fn config(&self) -> &EnvConfig {
        &self.config
    }

    /// A new episode. The same seed gives the same episode, frames included.
    pub fn reset(&mut self, seed: u64) -> Obs {
        let c = &self.config;
        self.task = Task::reset(c.task, &c.tasks, c.embodiment, seed)
            .expect("the task config was validated in Env::new");
        self.rng = StdRng::seed_from_u64(seed ^ RENDER_STREAM);
        self.cameras = camera_rig(c.task, &c.cameras, &mut self.rng);
        self.style = if c.variety {
            SceneStyle::random(&self.task, &mut self.rng)
        } else {
            SceneStyle::plain(&self.task)
        };
        match c.appearance {
            Some(AppearanceChoice::Fixed(a)) => self.style.human = a,
            Some(AppearanceChoice::Random) => {
                let mut draw = StdRng::seed_from_u64(seed ^ APPEARANCE_STREAM);
                self.style.human = HumanAppearance::random(&mut draw);
            }
            None => {}
        }
        self.task.effector_mut().set_appearance(self.style.human);
        self.noise_rng = SmallRng::seed_from_u64(self.rng.random());
        self.full_noise_rng = SmallRng::seed_from_u64(seed ^ FULL_SIZE_NOISE_STREAM);
        self.plate_noise_rng = SmallRng::seed_from_u64(seed ^ PLATE_NOISE_STREAM);
        self.stand_in_noise_rng = SmallRng::seed_from_u64(seed ^ STAND_IN_NOISE_STREAM);
        self.calibration_noise_rng = SmallRng::seed_from_u64(seed ^ CALIBRATION_NOISE_STREAM);
        self.stand_in = None;
        self.seed = seed;
        self.observe()
    }

    pub fn seed(&self) -> u64 {
        self.seed
    }

    pub fn task(&self) -> &Task {
        &self.task
    }

    /// Direct access, e.g. to pose the effector for labelled images (`Task::teleport`).
    pub fn task_mut(&mut self) -> &mut Task {
        &mut self.task
    }

    pub fn cameras(&self) -> &[RigCamera] {
        &self.cameras
    }

    pub fn style(&self) -> &SceneStyle {
        &self.style
    }

    pub fn step(&mut self, action: &[f64]) -> Result<Step, ActionError> {
        let state = self.task.step(action)?;
        let obs = self.observe();
        Ok(Step {
            obs,
            reward: if state.success { 1.0 } else { 0.0 },
            done: state.done,
            success: state.success,
        })
    }

    /// Renders the cameras at the current state.
    pub fn observe(&mut self) -> Obs {
        compose(&self.task, &self.style, &mut self.scene);
        let state = self.task.state();
        let effector = self.task.effector();
        let keypoints_world = effector.keypoints(state.opening);
        let joints = effector.joints();
        let mut views = Vec::with_capacity(self.cameras.len());
        let mut full_views = Vec::new();
        let full_size = self.config.cameras.full_size;
        // By index, each camera copied out (it is Copy): each render borrows `self` mutably,
        // and a per-step observation allocates no copy of the list.
        for i in 0..self.cameras.len() {
            let rig = self.cameras[i];
            views.push(self.render_view(
                rig.name,
                &rig.camera,
                &keypoints_world,
                NoiseStream::Main,
            ));
            if full_size > 0 {
                let camera = Camera {
                    intrinsics: CameraIntrinsics::d435_square(full_size),
                    pose: rig.camera.pose,
                };
                full_views.push(self.render_view(
                    rig.name,
                    &camera,
                    &keypoints_world,
                    NoiseStream::FullSize,
                ));
            }
        }
        let t = state.tcp.translation.vector;
        Obs {
            views,
            full_views,
            proprio: [
                t.x,
                t.y,
                t.z,
                state.theta,
                state.opening,
                f64::from(u8::from(state.held)),
            ],
            state,
            keypoints_world,
            joints,
        }
    }

    /// The clean plate: every camera's view of the scenery alone (no person or robot, no held
    /// object or particles), as a recording's frames before the person walks in. Its depth
    /// noise has its own stream, so the episode's frames are the same with or without it.
    pub fn observe_clean_plate(&mut self) -> Vec<CameraView> {
        compose_cast(&self.task, &self.style, Cast::SceneryOnly, &mut self.scene);
        self.render_cast(NoiseStream::Plate)
    }

    /// Every camera's view of the calibration board lying on the scenery before the person
    /// walks in, at `cameras.calibration`'s size (the cameras' poses and field of view). Its
    /// depth noise has its own stream, so the episode's frames are the same with or without it.
    pub fn observe_calibration(&mut self, board: &watchlearn_calibrate::Board) -> Vec<CameraView> {
        compose_cast(&self.task, &self.style, Cast::SceneryOnly, &mut self.scene);
        // The table is cleared for the board: distractors would only hide tags.
        self.scene
            .items
            .retain(|item| item.label != labels::DISTRACTOR);
        self.scene.items.push(crate::board::board_item(board));
        let intrinsics = self.config.cameras.calibration.intrinsics();
        let keypoints_world = self.task.effector().keypoints(self.task.state().opening);
        (0..self.cameras.len())
            .map(|i| {
                let rig = self.cameras[i];
                let camera = Camera {
                    intrinsics,
                    pose: rig.camera.pose,
                };
                let mut view = self.render_view(
                    rig.name,
                    &camera,
                    &keypoints_world,
                    NoiseStream::Calibration,
                );
                crate::board::paint_board(&mut view.rgb, &view.labels, view.width, &camera, board);
                view
            })
            .collect()
    }

    /// The current state as the robot would show it: the Panda's TCP at the effector's (by IK
    /// from the stand-in's previous joints, so no configuration flips between frames), holding
    /// the object where it is, at the same grip opening. The paired ground truth of a human
    /// demonstration's frame; for a robot episode it is the robot itself.
    pub fn observe_robot_stand_in(&mut self) -> Vec<CameraView> {
        let tcp = self.task.effector().tcp_pose();
        match &mut self.stand_in {
            Some(robot) => robot.teleport(tcp),
            None => self.stand_in = Some(Effector::new(Embodiment::Robot, tcp, Default::default())),
        }
        let robot = self.stand_in.as_ref().expect("set above");
        let cast = match self.config.embodiment {
            Embodiment::Robot => Cast::Everything,
            Embodiment::Human => Cast::HeldBy(robot),
        };
        compose_cast(&self.task, &self.style, cast, &mut self.scene);
        self.render_cast(NoiseStream::StandIn)
    }

    /// Renders the composed scene from every camera (no full-size twins).
    fn render_cast(&mut self, noise: NoiseStream) -> Vec<CameraView> {
        let keypoints_world = self.task.effector().keypoints(self.task.state().opening);
        (0..self.cameras.len())
            .map(|i| {
                let rig = self.cameras[i];
                self.render_view(rig.name, &rig.camera, &keypoints_world, noise)
            })
            .collect()
    }

    /// One camera's images and ground-truth keypoints. Each kind of render draws its depth
    /// noise from its own stream, so rendering extra views leaves the others as they were.
    fn render_view(
        &mut self,
        name: CameraName,
        camera: &Camera,
        keypoints_world: &[Point3<f64>; 3],
        noise: NoiseStream,
    ) -> CameraView {
        self.rasterizer.render(&self.scene, camera, &mut self.frame);
        paint_background(&mut self.frame, &self.style.background);
        let (w, h) = (self.frame.width, self.frame.height);
        let mut depth_mm = vec![0u16; w * h];
        let noise_rng = match noise {
            NoiseStream::Main => &mut self.noise_rng,
            NoiseStream::FullSize => &mut self.full_noise_rng,
            NoiseStream::Plate => &mut self.plate_noise_rng,
            NoiseStream::StandIn => &mut self.stand_in_noise_rng,
            NoiseStream::Calibration => &mut self.calibration_noise_rng,
        };
        self.config
            .depth_noise
            .apply_into(&self.frame.depth_m, w, &mut depth_mm, noise_rng);
        let keypoints = keypoints_world.map(|p| {
            let p_cam = camera.pose.world_to_camera(&p);
            let Some(uv) = camera.intrinsics.project(&p_cam) else {
                return Keypoint2d {
                    uv: [f64::NAN; 2],
                    depth_m: p_cam.z,
                    visible: false,
                };
            };
            let visible = camera.intrinsics.contains(uv) && {
                let i = (uv[1] as usize) * w + uv[0] as usize;
                let d = f64::from(self.frame.depth_m[i]);
                self.frame.labels[i] == labels::EFFECTOR
                    || d == 0.0
                    || d > p_cam.z - VISIBILITY_MARGIN_M
            };
            Keypoint2d {
                uv,
                depth_m: p_cam.z,
                visible,
            }
        });
        CameraView {
            name,
            width: w,
            height: h,
            rgb: self.frame.rgb.clone(),
            depth_mm,
            labels: self.frame.labels.clone(),
            keypoints,
        }
    }

    /// Poses the effector at `tcp` (see `Task::teleport`) and renders.
    pub fn pose_effector(&mut self, tcp: Isometry3<f64>) -> Obs {
        self.task.teleport(tcp);
        self.observe()
    }
}

/// N environments stepped in parallel on threads (one per env, at most `threads` at a time).
#[derive(Debug)]
pub struct VecEnv {
    pub envs: Vec<Env>,
    threads: usize,
}

impl VecEnv {
    pub fn new(config: &EnvConfig, count: usize, threads: usize) -> Result<Self, EnvError> {
        let envs = (0..count)
            .map(|_| Env::new(config.clone()))
            .collect::<Result<_, _>>()?;
        Ok(Self {
            envs,
            threads: threads.max(1),
        })
    }

    pub fn len(&self) -> usize {
        self.envs.len()
    }

    pub fn is_empty(&self) -> bool {
        self.envs.is_empty()
    }

    /// Resets env i with `seeds[i]`.
    pub fn reset(&mut self, seeds: &[u64]) -> Vec<Obs> {
        assert_eq!(seeds.len(), self.envs.len(), "one seed per env");
        self.map(|env, i| env.reset(seeds[i]))
    }

    /// Steps env i with `actions[i]`.
    pub fn step(&mut self, actions: &[Vec<f64>]) -> Result<Vec<Step>, ActionError> {
        assert_eq!(actions.len(), self.envs.len(), "one action per env");
        self.map(|env, i| env.step(&actions[i]))
            .into_iter()
            .collect()
    }

    fn map<T: Send>(&mut self, f: impl Fn(&mut Env, usize) -> T + Sync) -> Vec<T> {
        let chunk = self.envs.len().div_ceil(self.threads).max(1);
        let f = &f;
        std::thread::scope(|scope| {
            let handles: Vec<_> = self
                .envs
                .chunks_mut(chunk)
                .enumerate()
                .map(|(c, envs)| {
                    scope.spawn(move || {
                        envs.iter_mut()
                            .enumerate()
                            .map(|(k, env)| f(env, c * chunk + k))
                            .collect::<Vec<T>>()
                    })
                })
                .collect();
            handles
                .into_iter()
                .flat_map(|h| h.join().expect("env thread panicked"))
                .collect()
        })
    }
}
