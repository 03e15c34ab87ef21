//! One demonstration = one directory:
//!
//! ```text
//! EPISODE/
//!   meta.json                 task, embodiment, seed, fps, cameras (intrinsics, extrinsics), …
//!   frames.jsonl              one FrameRecord per line, in frame order
//!   <camera>/rgb/000000.png   RGB8
//!   <camera>/depth/000000.png uint16 grey, millimetres, 0 = no reading
//!   <camera>/labels/000000.png optional uint8 object ids (simulated episodes)
//!   <camera>/robot_truth/000000.png optional RGB8: the robot at the person's pose, same state
//!                             (simulated human demonstrations; the translators' paired truth)
//!   <camera>/clean_plate/rgb.png, depth.png  optional: the scene without the person
//! ```
//!
//! The writer builds the episode in a hidden sibling directory and renames it into place at
//! `finish`, so a killed process never leaves something that opens as an episode.

use std::collections::BTreeMap;
use std::fs::{self, File};
use std::io::{BufRead, BufReader, BufWriter, Write};
use std::path::{Path, PathBuf};

use image::{GrayImage, ImageBuffer, Luma, RgbImage};
use serde::{Deserialize, Serialize};
use watchlearn_geometry::{CameraIntrinsics, CameraPose};

pub const FORMAT_NAME: &str = "watchlearn-episode";
pub const FORMAT_VERSION: u32 = 1;
/// The tracked keypoints, in the order of every keypoint array of the format.
pub const KEYPOINT_NAMES: [&str; 3] = ["wrist", "thumb_tip", "index_tip"];
const META_FILE: &str = "meta.json";
const FRAMES_FILE: &str = "frames.jsonl";
/// Stream of the paired robot frames of a simulated human demonstration.
pub const ROBOT_TRUTH_STREAM: &str = "robot_truth";
/// Folder (per camera) of the clean plate: the scene without the person, `rgb.png` + `depth.png`.
pub const CLEAN_PLATE_DIR: &str = "clean_plate";
/// Prefix of in-progress episode directories (never listed as episodes).
const TEMP_PREFIX: &str = ".partial-";

#[derive(Debug, thiserror::Error)]
/// Field `cause` (not `source`) on purpose: the message already includes it, and a `source`
/// would make `anyhow`'s `{:#}` print it twice.
pub enum DataError {
    #[error("{path}: {cause}")]
    Io {
        path: PathBuf,
        cause: std::io::Error,
    },
    #[error("{path}: line {line}: {cause}")]
    Json {
        path: PathBuf,
        line: usize,
        cause: serde_json::Error,
    },
    #[error("{path}: {cause}")]
    Image {
        path: PathBuf,
        cause: image::ImageError,
    },
    #[error("{path}: {reason}")]
    Format { path: PathBuf, reason: String },
}

fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> DataError + '_ {
    move |cause| DataError::Io {
        path: path.to_path_buf(),
        cause,
    }
}

fn format_err(path: &Path, reason: impl Into<String>) -> DataError {
    DataError::Format {
        path: path.to_path_buf(),
        reason: reason.into(),
    }
}

/// A rigid pose: position (m) and unit quaternion (x, y, z, w).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PoseRecord {
    pub pos: [f64; 3],
    pub quat_xyzw: [f64; 4],
}

impl PoseRecord {
    pub fn from_isometry(pose: &nalgebra::Isometry3<f64>) -> Self {
        let t = pose.translation.vector;
        let q = pose.rotation.quaternion();
        Self {
            pos: [t.x, t.y, t.z],
            quat_xyzw: [q.i, q.j, q.k, q.w],
        }
    }

    pub fn to_isometry(&self) -> nalgebra::Isometry3<f64> {
        let [x, y, z] = self.pos;
        let [qx, qy, qz, qw] = self.quat_xyzw;
        nalgebra::Isometry3::from_parts(
            nalgebra::Translation3::new(x, y, z),
            nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(qw, qx, qy, qz)),
        )
    }
}

/// One camera of an episode.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraMeta {
    pub name: String,
    pub intrinsics: CameraIntrinsics,
    /// Camera-to-world pose, OpenCV axes (x right, y down, z forward).
    pub camera_to_world: PoseRecord,
    /// Metres per depth unit in the depth PNGs (0.001: millimetres).
    pub depth_scale_m: f64,
    /// The "set up by eye" perturbation applied to the nominal pose, if any: tilt as an
    /// axis-angle vector in the camera frame (rad) and offset in the world frame (m).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub jitter: Option<([f64; 3], [f64; 3])>,
    #[serde(default)]
    pub has_labels: bool,
    /// How `camera_to_world` was found, when the camera located itself (absent: the pose was
    /// given, or is the simulator's own).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub calibration: Option<CalibrationRecord>,
    /// The simulator's true pose where `camera_to_world` is an estimate. Read only to report
    /// the estimate's error and to undo the set-up-by-eye jitter for the nominal pose; the
    /// pipeline runs on `camera_to_world`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub true_camera_to_world: Option<PoseRecord>,
}

/// A camera's pose found from a calibration board in its frames.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CalibrationRecord {
    /// The board file's contents (layout and where it lay).
    pub board: serde_json::Value,
    /// The board's tags seen, by id.
    pub tags: Vec<u32>,
    /// Frames looked at, and how many showed the board.
    pub frames: usize,
    pub frames_with_board: usize,
    /// Reprojection error over the tag corners, pixels.
    pub rms_px: f64,
}

impl CameraMeta {
    pub fn pose(&self) -> CameraPose {
        CameraPose(self.camera_to_world.to_isometry())
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EpisodeMeta {
    pub format: String,
    pub version: u32,
    /// `place`, `pour`, or whatever a real recording is of.
    pub task: String,
    /// `robot` or `human`.
    pub embodiment: String,
    /// Who produced the motion: `oracle`, `human` (simulated), `recording` (real).
    pub source: String,
    pub seed: Option<u64>,
    pub fps: f64,
    pub frame_count: usize,
    /// Whether the task succeeded (unknown for real recordings).
    pub success: Option<bool>,
    pub cameras: Vec<CameraMeta>,
    pub keypoint_names: Vec<String>,
    pub action_names: Vec<String>,
    /// Label image ids → names.
    #[serde(default)]
    pub labels: BTreeMap<u16, String>,
    /// Units of every quantity in the files.
    pub units: BTreeMap<String, String>,
    /// The configuration that produced the episode (free-form).
    #[serde(default)]
    pub config: serde_json::Value,
    pub created_by: String,
}

impl EpisodeMeta {
    /// The units this format uses, for `units`.
    pub fn standard_units() -> BTreeMap<String, String> {
        [
            ("length", "m"),
            ("angle", "rad"),
            ("time", "s"),
            ("depth_png", "mm (uint16, 0 = invalid)"),
            ("pixel", "px, pixel centres at +0.5"),
        ]
        .into_iter()
        .map(|(k, v)| (k.to_string(), v.to_string()))
        .collect()
    }

    pub fn camera(&self, name: &str) -> Option<&CameraMeta> {
        self.cameras.iter().find(|c| c.name == name)
    }

    /// The cameras the policy, the translator and the exports see: all but the full-resolution
    /// twins (which only the keypoint tracker's refine pass reads).
    pub fn views(&self) -> impl Iterator<Item = &CameraMeta> {
        self.cameras
            .iter()
            .filter(|c| !is_full_size_camera(&c.name))
    }

    /// The full-resolution twin of camera `name` (`<name>_full`), if the episode has one.
    pub fn full_size_camera(&self, name: &str) -> Option<&CameraMeta> {
        self.camera(&full_size_camera_name(name))
    }
}

/// Suffix of a camera's full-resolution twin: the same sensor and pose at a larger image size
/// (the keypoint tracker's crop-and-refine pass reads it; every other stage uses the camera).
pub const FULL_SIZE_SUFFIX: &str = "_full";

/// `<name>_full`.
pub fn full_size_camera_name(name: &str) -> String {
    format!("{name}{FULL_SIZE_SUFFIX}")
}

/// Whether `name` is a full-resolution twin.
pub fn is_full_size_camera(name: &str) -> bool {
    name.ends_with(FULL_SIZE_SUFFIX)
}

/// A keypoint as one camera sees it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Keypoint2dRecord {
    pub uv: [f64; 2],
    pub depth_m: f64,
    pub visible: bool,
}

/// Per-frame ground truth and commands. Everything but `index` and `time_s` is optional, since
/// a real recording has none of it until tracking fills it in.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct FrameRecord {
    pub index: usize,
    pub time_s: f64,
    /// End-effector (TCP) pose in the world.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ee: Option<PoseRecord>,
    /// Gripper rotation about the approach axis, rad.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub theta: Option<f64>,
    /// Finger half-opening, m.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub opening: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub held: Option<bool>,
    /// Robot joint angles, rad.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub joints: Option<Vec<f64>>,
    /// The action applied after this frame (none on the last frame).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub action: Option<Vec<f64>>,
    /// Keypoints in the world frame, `keypoint_names` order.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub keypoints_world: Option<Vec<[f64; 3]>>,
    /// Keypoints per camera name.
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub keypoints_2d: BTreeMap<String, Vec<Keypoint2dRecord>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub success: Option<bool>,
    /// Sensor timestamps of the frame's sources (e.g. `color`, `depth`), ns on the recording's
    /// clock; real recordings only.
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub stamps_ns: BTreeMap<String, u64>,
}

fn frame_file(dir: &Path, camera: &str, stream: &str, index: usize) -> PathBuf {
    dir.join(camera)
        .join(stream)
        .join(format!("{index:06}.png"))
}

/// Builds one episode in a hidden temporary directory next to its destination.
#[derive(Debug)]
pub struct EpisodeWriter {
    destination: PathBuf,
    temp: PathBuf,
    frames: BufWriter<File>,
    frame_count: usize,
    finished: bool,
}

impl EpisodeWriter {
    /// Starts an episode that will appear at `destination` on `finish`. Fails if it exists.
    pub fn create(destination: &Path) -> Result<Self, DataError> {
        if destination.exists() {
            return Err(format_err(
                destination,
                "already exists; remove it or choose another --out",
            ));
        }
        let parent = destination
            .parent()
            .filter(|p| !p.as_os_str().is_empty())
            .unwrap_or(Path::new("."));
        fs::create_dir_all(parent).map_err(io_err(parent))?;
        let name = destination
            .file_name()
            .ok_or_else(|| format_err(destination, "not a directory name"))?
            .to_string_lossy();
        let temp = parent.join(format!("{TEMP_PREFIX}{name}-{}", std::process::id()));
        if temp.exists() {
            fs::remove_dir_all(&temp).map_err(io_err(&temp))?;
        }
        fs::create_dir_all(&temp).map_err(io_err(&temp))?;
        let frames_path = temp.join(FRAMES_FILE);
        let frames = BufWriter::new(File::create(&frames_path).map_err(io_err(&frames_path))?);
        Ok(Self {
            destination: destination.to_path_buf(),
            temp,
            frames,
            frame_count: 0,
            finished: false,
        })
    }

    pub fn frame_count(&self) -> usize {
        self.frame_count
    }

    fn save(
        &self,
        camera: &str,
        stream: &str,
        save: impl FnOnce(&Path) -> image::ImageResult<()>,
    ) -> Result<(), DataError> {
        let path = frame_file(&self.temp, camera, stream, self.frame_count);
        if let Some(dir) = path.parent() {
            fs::create_dir_all(dir).map_err(io_err(dir))?;
        }
        save(&path).map_err(|cause| DataError::Image { path, cause })
    }

    /// Writes one camera's images for the frame being built (call before `push_frame`).
    pub fn write_images(
        &mut self,
        camera: &str,
        rgb: &RgbImage,
        depth_mm: &ImageBuffer<Luma<u16>, Vec<u16>>,
        labels: Option<&GrayImage>,
    ) -> Result<(), DataError> {
        self.save(camera, "rgb", |p| rgb.save(p))?;
        self.save(camera, "depth", |p| depth_mm.save(p))?;
        if let Some(labels) = labels {
            self.save(camera, "labels", |p| labels.save(p))?;
        }
        Ok(())
    }

    /// Writes one camera's paired robot frame for the frame being built (call before
    /// `push_frame`).
    pub fn write_robot_truth(&mut self, camera: &str, rgb: &RgbImage) -> Result<(), DataError> {
        self.save(camera, ROBOT_TRUTH_STREAM, |p| rgb.save(p))
    }

    /// Writes one camera's clean plate (once per episode).
    pub fn write_clean_plate(
        &mut self,
        camera: &str,
        rgb: &RgbImage,
        depth_mm: &ImageBuffer<Luma<u16>, Vec<u16>>,
    ) -> Result<(), DataError> {
        let dir = self.temp.join(camera).join(CLEAN_PLATE_DIR);
        fs::create_dir_all(&dir).map_err(io_err(&dir))?;
        for (name, result) in [
            ("rgb.png", rgb.save(dir.join("rgb.png"))),
            ("depth.png", depth_mm.save(dir.join("depth.png"))),
        ] {
            result.map_err(|cause| DataError::Image {
                path: dir.join(name),
                cause,
            })?;
        }
        Ok(())
    }

    /// Appends the frame's record; its `index` is set to the frame number.
    pub fn push_frame(&mut self, mut record: FrameRecord) -> Result<(), DataError> {
        record.index = self.frame_count;
        let path = self.temp.join(FRAMES_FILE);
        serde_json::to_writer(&mut self.frames, &record).map_err(|cause| DataError::Json {
            path: path.clone(),
            line: self.frame_count + 1,
            cause,
        })?;
        self.frames.write_all(b"\n").map_err(io_err(&path))?;
        self.frame_count += 1;
        Ok(())
    }

    /// Writes `meta.json` (its `frame_count` is set here) and moves the episode into place.
    pub fn finish(mut self, mut meta: EpisodeMeta) -> Result<PathBuf, DataError> {
        meta.frame_count = self.frame_count;
        let frames_path = self.temp.join(FRAMES_FILE);
        self.frames.flush().map_err(io_err(&frames_path))?;
        write_meta(&self.temp.join(META_FILE), &meta)?;
        fs::rename(&self.temp, &self.destination).map_err(io_err(&self.destination))?;
        self.finished = true;
        Ok(self.destination.clone())
    }
}

impl Drop for EpisodeWriter {
    fn drop(&mut self) {
        if !self.finished {
            // Best effort: an abandoned episode must not linger; a kill leaves a hidden
            // `.partial-*` directory that readers ignore and writers clean up.
            let _ = fs::remove_dir_all(&self.temp);
        }
    }
}

/// `meta` as pretty JSON at `path`.
fn write_meta(path: &Path, meta: &EpisodeMeta) -> Result<(), DataError> {
    let text = serde_json::to_string_pretty(meta).map_err(|cause| DataError::Json {
        path: path.to_path_buf(),
        line: 0,
        cause,
    })?;
    fs::write(path, text + "\n").map_err(io_err(path))
}

/// An episode opened for reading: metadata and frame records in memory, images on demand.
#[derive(Debug, Clone)]
pub struct Episode {
    pub dir: PathBuf,
    pub meta: EpisodeMeta,
    pub frames: Vec<FrameRecord>,
}

/// What `keypoints track` writes to `actions_<camera>.json` that episodes read back.
#[derive(Deserialize)]
struct TrackedActions {
    actions: Vec<Vec<f64>>,
    /// Per step, whether both its frames showed a hand (absent: tracked before it was said).
    #[serde(default)]
    hand: Option<Vec<bool>>,
    #[serde(default)]
    start_m: Option<[f64; 3]>,
}

impl Episode {
    /// Replaces `meta.json` (atomically: a new file renamed over the old) and the copy held.
    pub fn rewrite_meta(&mut self, meta: EpisodeMeta) -> Result<(), DataError> {
        let path = self.dir.join(META_FILE);
        let temp = self.dir.join(format!(".{META_FILE}.partial"));
        write_meta(&temp, &meta)?;
        fs::rename(&temp, &path).map_err(io_err(&path))?;
        self.meta = meta;
        Ok(())
    }

    /// Opens and checks an episode: the format and version, one record per frame in order,
    /// and every camera's first and last images present.
    pub fn open(dir: &Path) -> Result<Self, DataError> {
        let meta_path = dir.join(META_FILE);
        let text = fs::read_to_string(&meta_path).map_err(io_err(&meta_path))?;
        let meta: EpisodeMeta = serde_json::from_str(&text).map_err(|cause| DataError::Json {
            path: meta_path.clone(),
            line: cause.line(),
            cause,
        })?;
        if meta.format != FORMAT_NAME {
            return Err(format_err(
                &meta_path,
                format!("format is '{}', not '{FORMAT_NAME}'", meta.format),
            ));
        }
        if meta.version != FORMAT_VERSION {
            return Err(format_err(
                &meta_path,
                format!(
                    "format version {} is not supported (this build reads {FORMAT_VERSION})",
                    meta.version
                ),
            ));
        }
        let frames_path = dir.join(FRAMES_FILE);
        let file = File::open(&frames_path).map_err(io_err(&frames_path))?;
        let mut frames = Vec::with_capacity(meta.frame_count);
        for (i, line) in BufReader::new(file).lines().enumerate() {
            let line = line.map_err(io_err(&frames_path))?;
            if line.trim().is_empty() {
                continue;
            }
            let record: FrameRecord =
                serde_json::from_str(&line).map_err(|cause| DataError::Json {
                    path: frames_path.clone(),
                    line: i + 1,
                    cause,
                })?;
            if record.index != frames.len() {
                return Err(format_err(
                    &frames_path,
                    format!(
                        "line {}: frame index {} out of order (expected {})",
                        i + 1,
                        record.index,
                        frames.len()
                    ),
                ));
            }
            frames.push(record);
        }
        if frames.len() != meta.frame_count {
            return Err(format_err(
                &frames_path,
                format!(
                    "{} frame records, meta.json says {}",
                    frames.len(),
                    meta.frame_count
                ),
            ));
        }
        let episode = Self {
            dir: dir.to_path_buf(),
            meta,
            frames,
        };
        if episode.meta.frame_count > 0 {
            for camera in &episode.meta.cameras {
                for i in [0, episode.meta.frame_count - 1] {
                    for stream in ["rgb", "depth"] {
                        let path = frame_file(dir, &camera.name, stream, i);
                        if !path.is_file() {
                            return Err(format_err(&path, "missing"));
                        }
                    }
                }
            }
        }
        Ok(episode)
    }

    pub fn len(&self) -> usize {
        self.frames.len()
    }

    pub fn is_empty(&self) -> bool {
        self.frames.is_empty()
    }

    fn camera_checked(&self, camera: &str) -> Result<&CameraMeta, DataError> {
        self.meta.camera(camera).ok_or_else(|| {
            let names: Vec<_> = self.meta.cameras.iter().map(|c| c.name.as_str()).collect();
            format_err(
                &self.dir,
                format!("no camera '{camera}' (has: {})", names.join(", ")),
            )
        })
    }

    fn load(
        &self,
        camera: &str,
        stream: &str,
        index: usize,
    ) -> Result<(PathBuf, image::DynamicImage), DataError> {
        let meta = self.camera_checked(camera)?;
        if index >= self.frames.len() {
            return Err(format_err(
                &self.dir,
                format!("frame {index} out of range (0..{})", self.frames.len()),
            ));
        }
        let path = frame_file(&self.dir, camera, stream, index);
        let image = image::open(&path).map_err(|cause| DataError::Image {
            path: path.clone(),
            cause,
        })?;
        let k = &meta.intrinsics;
        if (image.width(), image.height()) != (k.width, k.height) {
            return Err(format_err(
                &path,
                format!(
                    "{}×{} image, intrinsics say {}×{}",
                    image.width(),
                    image.height(),
                    k.width,
                    k.height
                ),
            ));
        }
        Ok((path, image))
    }

    /// The actions executed after each frame but the last, as recorded (simulated episodes).
    pub fn recorded_actions(&self) -> Vec<Vec<f64>> {
        self.frames
            .iter()
            .filter_map(|f| f.action.clone())
            .collect()
    }

    /// The actions `keypoints track` derived from `camera` (`actions_<camera>.json`), one per
    /// frame but the last.
    pub fn tracked_actions(&self, camera: &str) -> Result<Vec<Vec<f64>>, DataError> {
        Ok(self.read_tracked(camera)?.actions)
    }

    /// Per tracked action, whether both its frames showed a hand (`hand` of
    /// `actions_<camera>.json`; all true for a file from before it was recorded): a step
    /// without one is the tracker's gap filling, not a motion seen.
    pub fn tracked_steps_with_hand(&self, camera: &str) -> Result<Vec<bool>, DataError> {
        let tracked = self.read_tracked(camera)?;
        match tracked.hand {
            None => Ok(vec![true; tracked.actions.len()]),
            Some(hand) if hand.len() == tracked.actions.len() => Ok(hand),
            Some(hand) => Err(format_err(
                &self.dir.join(format!("actions_{camera}.json")),
                format!(
                    "{} hand flags for {} actions (expected one per action)",
                    hand.len(),
                    tracked.actions.len()
                ),
            )),
        }
    }

    /// Where `keypoints track` put the grasp at frame 0 in the robot frame, m (`start_m` of
    /// `actions_<camera>.json`): with the tracked actions' running sum, the grasp's position
    /// at every step.
    pub fn tracked_start(&self, camera: &str) -> Result<[f64; 3], DataError> {
        self.read_tracked(camera)?.start_m.ok_or_else(|| {
            format_err(
                &self.dir.join(format!("actions_{camera}.json")),
                "no start_m (tracked by an older version): run `keypoints track` again",
            )
        })
    }

    fn read_tracked(&self, camera: &str) -> Result<TrackedActions, DataError> {
        let path = self.dir.join(format!("actions_{camera}.json"));
        let text = fs::read_to_string(&path).map_err(|cause| {
            if cause.kind() == std::io::ErrorKind::NotFound {
                format_err(
                    &path,
                    "missing (run `keypoints track` on the episode first)",
                )
            } else {
                DataError::Io {
                    path: path.clone(),
                    cause,
                }
            }
        })?;
        let tracked: TrackedActions =
            serde_json::from_str(&text).map_err(|cause| DataError::Json {
                path: path.clone(),
                line: cause.line(),
                cause,
            })?;
        if tracked.actions.len() + 1 != self.frames.len() {
            return Err(format_err(
                &path,
                format!(
                    "{} actions for {} frames (expected one per frame but the last)",
                    tracked.actions.len(),
                    self.frames.len()
                ),
            ));
        }
        Ok(tracked)
    }

    /// The PNG file of frame `index` of `camera`'s `stream` (`rgb`, `depth`, `translated`, …).
    pub fn frame_path(&self, camera: &str, stream: &str, index: usize) -> PathBuf {
        frame_file(&self.dir, camera, stream, index)
    }

    pub fn rgb(&self, camera: &str, index: usize) -> Result<RgbImage, DataError> {
        let (path, image) = self.load(camera, "rgb", index)?;
        match image {
            image::DynamicImage::ImageRgb8(rgb) => Ok(rgb),
            other => {
                if other.color().has_alpha() || other.color().channel_count() == 3 {
                    Ok(other.to_rgb8())
                } else {
                    Err(format_err(
                        &path,
                        format!("expected an RGB image, found {:?}", other.color()),
                    ))
                }
            }
        }
    }

    /// Depth in millimetres (0 = no reading).
    pub fn depth_mm(
        &self,
        camera: &str,
        index: usize,
    ) -> Result<ImageBuffer<Luma<u16>, Vec<u16>>, DataError> {
        let (path, image) = self.load(camera, "depth", index)?;
        match image {
            image::DynamicImage::ImageLuma16(d) => Ok(d),
            other => Err(format_err(
                &path,
                format!("expected 16-bit grey depth, found {:?}", other.color()),
            )),
        }
    }

    /// The paired robot frame (`robot_truth` stream), if the episode has them.
    pub fn robot_truth(&self, camera: &str, index: usize) -> Result<RgbImage, DataError> {
        let (_, image) = self.load(camera, ROBOT_TRUTH_STREAM, index)?;
        Ok(image.to_rgb8())
    }

    pub fn has_robot_truth(&self, camera: &str) -> bool {
        self.frame_path(camera, ROBOT_TRUTH_STREAM, 0).is_file()
    }

    /// The camera's clean plate (colour, depth in mm), or none if the episode has none.
    #[allow(clippy::type_complexity)]
    pub fn clean_plate(
        &self,
        camera: &str,
    ) -> Result<Option<(RgbImage, ImageBuffer<Luma<u16>, Vec<u16>>)>, DataError> {
        let meta = self.camera_checked(camera)?;
        let dir = self.dir.join(camera).join(CLEAN_PLATE_DIR);
        if !dir.is_dir() {
            return Ok(None);
        }
        let open = |name: &str| {
            let path = dir.join(name);
            let image = image::open(&path).map_err(|cause| DataError::Image {
                path: path.clone(),
                cause,
            })?;
            let k = &meta.intrinsics;
            if (image.width(), image.height()) != (k.width, k.height) {
                return Err(format_err(
                    &path,
                    format!(
                        "{}×{} clean plate, intrinsics say {}×{}",
                        image.width(),
                        image.height(),
                        k.width,
                        k.height
                    ),
                ));
            }
            Ok((path, image))
        };
        let (_, rgb) = open("rgb.png")?;
        let (depth_path, depth) = open("depth.png")?;
        let image::DynamicImage::ImageLuma16(depth) = depth else {
            return Err(format_err(&depth_path, "expected 16-bit grey depth"));
        };
        Ok(Some((rgb.to_rgb8(), depth)))
    }

    pub fn labels(&self, camera: &str, index: usize) -> Result<GrayImage, DataError> {
        let (path, image) = self.load(camera, "labels", index)?;
        match image {
            image::DynamicImage::ImageLuma8(l) => Ok(l),
            other => Err(format_err(
                &path,
                format!("expected 8-bit grey labels, found {:?}", other.color()),
            )),
        }
    }
}

/// Episode directories directly under `dir` (sorted by name), skipping in-progress ones.
pub fn list_episodes(dir: &Path) -> Result<Vec<PathBuf>, DataError> {
    let mut episodes = Vec::new();
    for entry in fs::read_dir(dir).map_err(io_err(dir))? {
        let entry = entry.map_err(io_err(dir))?;
        let path = entry.path();
        let hidden = entry.file_name().to_string_lossy().starts_with('.');
        if !hidden && path.join(META_FILE).is_file() {
            episodes.push(path);
        }
    }
    episodes.sort();
    Ok(episodes)
}

/// Removes in-progress directories left under `dir` by killed writers; returns how many.
pub fn remove_partial_episodes(dir: &Path) -> Result<usize, DataError> {
    let Ok(entries) = fs::read_dir(dir) else {
        return Ok(0);
    };
    let mut removed = 0;
    for entry in entries {
        let entry = entry.map_err(io_err(dir))?;
        if entry.file_name().to_string_lossy().starts_with(TEMP_PREFIX) {
            let path = entry.path();
            fs::remove_dir_all(&path).map_err(io_err(&path))?;
            removed += 1;
        }
    }
    Ok(removed)
}
