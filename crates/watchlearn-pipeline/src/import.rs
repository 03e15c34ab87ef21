//! Real recordings in as episodes: RealSense bags and image folders.

use std::path::{Path, PathBuf};

use anyhow::Context;
use watchlearn_data::PoseRecord;
use watchlearn_interop::bag::{BagImportOptions, import_bag};
use watchlearn_interop::folder::{FolderImportOptions, import_folder};

use crate::progress::Progress;

fn camera_pose(path: Option<&Path>) -> anyhow::Result<Option<PoseRecord>> {
    let Some(path) = path else {
        return Ok(None);
    };
    let text =
        std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    let pose: PoseRecord = serde_json::from_str(&text).with_context(|| {
        format!(
            "{}: not a pose {{\"pos\": [x, y, z], \"quat_xyzw\": [x, y, z, w]}}",
            path.display()
        )
    })?;
    let q = pose.quat_xyzw;
    let norm = q.iter().map(|v| v * v).sum::<f64>().sqrt();
    anyhow::ensure!(
        (norm - 1.0).abs() < 1e-3,
        "{}: quat_xyzw has norm {norm:.4}, not a unit quaternion",
        path.display()
    );
    Ok(Some(pose))
}

/// What a real recording is of, shared by the importers.
#[derive(Debug, Clone)]
pub struct Recording {
    /// The episode directory to create (must not exist).
    pub out: PathBuf,
    /// Name of the camera in the episode.
    pub camera: String,
    /// What the recording shows (free text; `place` and `pour` are the simulator's tasks).
    pub task: String,
    /// Who demonstrates: human or robot.
    pub embodiment: String,
    /// A JSON file with the camera's pose in the robot frame (default identity).
    pub camera_pose: Option<PathBuf>,
    /// Where the clean plate (the scene without the person, for the robot overlay) comes from.
    pub clean_plate: CleanPlateSource,
    /// Which calibration board locates the camera when no pose is given.
    pub board: BoardChoice,
    /// The board is looked for in this many first frames (and the clean plate).
    pub board_frames: usize,
}

/// Which calibration board an import looks for when no `--camera-pose` is given.
#[derive(Debug, Clone, Default, PartialEq)]
pub enum BoardChoice {
    /// The shipped board (`config/boards/default.toml`, `watchlearn calibrate print`); not seeing it
    /// leaves the pose unknown, as the account says.
    #[default]
    Shipped,
    /// A board file: the recording must show it.
    File(PathBuf),
    /// No board: the pose stays unknown.
    Off,
}

/// Frames looked at for the board by default: half a second at 20 Hz.
pub const DEFAULT_BOARD_FRAMES: usize = 10;

/// Locates the camera of the imported episode at `dir` from the board in its clean plate and
/// first frames, and records the pose in its `meta.json`; returns the account's clause.
fn locate_from_board(dir: &Path, recording: &Recording) -> anyhow::Result<String> {
    let (board, must) = match &recording.board {
        BoardChoice::Off => return Ok(String::new()),
        BoardChoice::Shipped => (watchlearn_calibrate::DEFAULT_BOARD, false),
        BoardChoice::File(path) => (
            watchlearn_calibrate::read_board(path).map_err(anyhow::Error::msg)?,
            true,
        ),
    };
    let mut episode = watchlearn_data::Episode::open(dir)?;
    let camera = episode.meta.cameras[0].clone();
    let mut images = Vec::new();
    if let Some((plate, _)) = episode.clean_plate(&camera.name)? {
        images.push(plate);
    }
    for t in 0..recording.board_frames.min(episode.len()) {
        images.push(episode.rgb(&camera.name, t)?);
    }
    let mut sightings = Vec::with_capacity(images.len());
    for image in &images {
        let (w, h) = image.dimensions();
        sightings.push(watchlearn_calibrate::detect_tags(
            image.as_raw(),
            w as usize,
            h as usize,
            &watchlearn_calibrate::DetectOptions::default(),
        )?);
    }
    let fix = match watchlearn_calibrate::locate_camera(&board, &camera.intrinsics, &sightings) {
        Ok(fix) => fix,
        Err(e) if !must && matches!(e, watchlearn_calibrate::CalibrationError::NoBoard { .. }) => {
            return Ok(format!(
                "; camera pose unknown: {e} (give --camera-pose FILE, or record the board: \
                 `watchlearn calibrate print`)"
            ));
        }
        Err(e) => anyhow::bail!("{}: locating the camera from the board: {e}", dir.display()),
    };
    let mut meta = episode.meta.clone();
    meta.cameras[0].camera_to_world = PoseRecord::from_isometry(&fix.camera_to_world);
    meta.cameras[0].calibration = Some(crate::calibrate::calibration_record(&board, &fix));
    episode.rewrite_meta(meta)?;
    let p = fix.camera_to_world.translation.vector;
    Ok(format!(
        "; camera located from the board ({} tags in {} of {} frames, {:.2} px rms): at \
         ({:.3}, {:.3}, {:.3}) m",
        fix.tags.len(),
        fix.frames_with_board,
        fix.frames,
        fix.rms_px,
        p.x,
        p.y,
        p.z
    ))
}

/// Imports, then (no pose given) locates the camera from the board; a failure removes what
/// the import wrote, so nothing half-made is left at `out`.
fn import_and_locate(
    recording: &Recording,
    import: impl FnOnce(&Path) -> anyhow::Result<String>,
) -> anyhow::Result<String> {
    let said = import_with_plate(recording, import)?;
    if recording.camera_pose.is_some() {
        return Ok(said);
    }
    match locate_from_board(&recording.out, recording) {
        Ok(clause) => Ok(said + &clause),
        Err(e) => {
            let _ = std::fs::remove_dir_all(&recording.out);
            Err(e)
        }
    }
}

/// Where an imported recording's clean plate comes from.
#[derive(Debug, Clone, Default, PartialEq)]
pub enum CleanPlateSource {
    /// None: the overlay refuses the recording.
    #[default]
    None,
    /// The recording's first N frames, before the person walks in (they are not part of the
    /// demonstration).
    FirstFrames(usize),
    /// An imported episode of the empty scene, from the same camera pose.
    Episode(PathBuf),
}

/// A clean plate: colour and depth (mm).
type Plate = (
    image::RgbImage,
    image::ImageBuffer<image::Luma<u16>, Vec<u16>>,
);

/// The per-pixel median of `frames` of `camera` (colour per channel; depth over the frames
/// with a reading, 0 where none has one): people passing through some frames leave no trace.
fn median_plate(
    episode: &watchlearn_data::Episode,
    camera: &str,
    frames: std::ops::Range<usize>,
) -> anyhow::Result<Plate> {
    let mut colours = Vec::new();
    let mut depths = Vec::new();
    for t in frames {
        colours.push(episode.rgb(camera, t)?);
        depths.push(episode.depth_mm(camera, t)?);
    }
    let (w, h) = colours[0].dimensions();
    let median = |mut v: Vec<u16>| -> u16 {
        if v.is_empty() {
            return 0;
        }
        v.sort_unstable();
        v[v.len() / 2]
    };
    let rgb = image::RgbImage::from_fn(w, h, |x, y| {
        image::Rgb(std::array::from_fn(|c| {
            median(
                colours
                    .iter()
                    .map(|f| u16::from(f.get_pixel(x, y)[c]))
                    .collect(),
            ) as u8
        }))
    });
    let depth = image::ImageBuffer::from_fn(w, h, |x, y| {
        image::Luma([median(
            depths
                .iter()
                .map(|d| d.get_pixel(x, y)[0])
                .filter(|&v| v > 0)
                .collect(),
        )])
    });
    Ok((rgb, depth))
}

/// Rebuilds the imported episode at `imported` into `out` with its clean plate: the first
/// `skip` frames dropped (the plate's own), every other frame kept as it was.
fn rebuild_with_plate(
    imported: &Path,
    out: &Path,
    source: &CleanPlateSource,
) -> anyhow::Result<String> {
    let episode = watchlearn_data::Episode::open(imported)?;
    let camera = episode.meta.cameras[0].name.clone();
    let (skip, plate, from) = match source {
        CleanPlateSource::None => unreachable!("only called with a plate source"),
        CleanPlateSource::FirstFrames(n) => {
            if *n == 0 || *n >= episode.len() {
                anyhow::bail!(
                    "--clean-plate-frames {n}: the recording has {} frames; the plate needs at \
                     least one and the demonstration the rest",
                    episode.len()
                );
            }
            (
                *n,
                median_plate(&episode, &camera, 0..*n)?,
                format!("the first {n} frames"),
            )
        }
        CleanPlateSource::Episode(dir) => {
            let empty = watchlearn_data::Episode::open(dir)?;
            let theirs = &empty.meta.cameras[0];
            if theirs.intrinsics != episode.meta.cameras[0].intrinsics {
                anyhow::bail!(
                    "{}: the clean plate's camera intrinsics differ from the recording's (it \
                     must be the same camera at the same pose)",
                    dir.display()
                );
            }
            let plate = median_plate(&empty, &theirs.name, 0..empty.len())?;
            (
                0,
                plate,
                format!("{} ({} frames)", dir.display(), empty.len()),
            )
        }
    };
    let mut writer = watchlearn_data::EpisodeWriter::create(out)?;
    writer.write_clean_plate(&camera, &plate.0, &plate.1)?;
    for (t, frame) in episode.frames.iter().enumerate().skip(skip) {
        writer.write_images(
            &camera,
            &episode.rgb(&camera, t)?,
            &episode.depth_mm(&camera, t)?,
            None,
        )?;
        writer.push_frame(frame.clone())?;
    }
    let mut meta = episode.meta.clone();
    if let Some(map) = meta.config.as_object_mut() {
        map.insert(
            "clean_plate".into(),
            serde_json::json!({ "from": from, "frames_dropped": skip }),
        );
    }
    let frames = writer.frame_count();
    writer.finish(meta)?;
    Ok(format!(
        "; clean plate from {from}, {frames} demonstration frames kept"
    ))
}

/// Runs `import` into a hidden sibling of `recording.out` when a clean plate is to be made
/// (then rebuilds the episode at `out` with it), else straight into `out`.
fn import_with_plate(
    recording: &Recording,
    import: impl FnOnce(&Path) -> anyhow::Result<String>,
) -> anyhow::Result<String> {
    if recording.clean_plate == CleanPlateSource::None {
        return import(&recording.out);
    }
    if recording.out.exists() {
        anyhow::bail!(
            "{}: already exists; remove it or choose another --out",
            recording.out.display()
        );
    }
    let parent = recording
        .out
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    let name = recording
        .out
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    // `.partial-` names are never listed as episodes and are cleaned up by writers.
    let staging = parent.join(format!(".partial-import-{name}-{}", std::process::id()));
    if staging.exists() {
        std::fs::remove_dir_all(&staging)
            .with_context(|| format!("cannot remove {}", staging.display()))?;
    }
    let outcome = import(&staging).and_then(|said| {
        let plate = rebuild_with_plate(&staging, &recording.out, &recording.clean_plate)?;
        Ok(said.replace(
            &staging.display().to_string(),
            &recording.out.display().to_string(),
        ) + &plate)
    });
    let _ = std::fs::remove_dir_all(&staging);
    outcome
}

type RecordingFields = (String, String, String, Option<PoseRecord>);

fn recording_fields(r: &Recording) -> anyhow::Result<RecordingFields> {
    Ok((
        r.camera.clone(),
        r.task.clone(),
        r.embodiment.clone(),
        camera_pose(r.camera_pose.as_deref())?,
    ))
}

/// Runs an importer with a progress bar fed by its `(done, total)` reports.
fn with_bar<T>(
    progress: &dyn Progress,
    import: impl FnOnce(&mut dyn FnMut(usize, usize)) -> anyhow::Result<T>,
) -> anyhow::Result<T> {
    let bar = progress.bar(0, "import");
    let imported = import(&mut |done, total| {
        bar.set_length(total as u64);
        bar.set_position(done as u64);
    });
    bar.finish();
    imported
}

/// A RealSense recording (v1 `.bag`, ROS 2 `.db3` or rosbag2 folder) as an episode; returns a
/// one-line account of what was imported.
pub fn bag(file: &Path, recording: &Recording, progress: &dyn Progress) -> anyhow::Result<String> {
    let (camera, task, embodiment, camera_to_world) = recording_fields(recording)?;
    let options = BagImportOptions {
        camera,
        task,
        embodiment,
        camera_to_world,
    };
    import_and_locate(recording, |out| {
        let (dir, report) = with_bar(progress, |report| {
            import_bag(file, out, &options, report).map_err(Into::into)
        })?;
        Ok(format!(
            "{}: {} frames at {} fps from {} colour / {} depth messages ({}); \
                 left out {} colour frames without depth within half a period; camera dropped \
                 {} colour, {} depth frames; {} depth frames unused; largest colour-depth offset \
                 {:.1} ms; depth units {} m{}",
            dir.display(),
            report.frames_written,
            report.fps,
            report.color_messages,
            report.depth_messages,
            if report.chunk_compression.is_empty() {
                report.format.clone()
            } else {
                format!(
                    "{}, chunks: {}",
                    report.format,
                    report.chunk_compression.join(", ")
                )
            },
            report.color_without_depth,
            report.color_dropped,
            report.depth_dropped,
            report.depth_unused,
            report.max_pair_offset_ms,
            report.depth_units_m,
            if report.depth_units_recorded {
                ""
            } else {
                " (not in the bag: SDK default)"
            }
        ))
    })
}

/// A folder of colour and depth images as an episode at `fps`.
pub fn folder(
    dir: &Path,
    recording: &Recording,
    fps: f64,
    progress: &dyn Progress,
) -> anyhow::Result<String> {
    let (camera, task, embodiment, camera_to_world) = recording_fields(recording)?;
    let options = FolderImportOptions {
        camera,
        task,
        embodiment,
        fps,
        camera_to_world,
    };
    import_and_locate(recording, |out| {
        let out = with_bar(progress, |report| {
            import_folder(dir, out, &options, report).map_err(Into::into)
        })?;
        let episode = watchlearn_data::Episode::open(&out)?;
        Ok(format!(
            "{}: {} frames at {} fps",
            out.display(),
            episode.len(),
            fps
        ))
    })
}
