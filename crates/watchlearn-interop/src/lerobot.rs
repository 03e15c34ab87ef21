//! Episodes → a LeRobotDataset v3.0 (the layout `lerobot` 0.4 loads with `LeRobotDataset`).
//!
//! ```text
//! OUT/meta/info.json                               codebase_version "v3.0", fps, features, totals
//! OUT/meta/stats.json                              min/max/mean/std/count/q01…q99 per feature
//! OUT/meta/tasks.parquet                           task_index, task (pandas index = task)
//! OUT/meta/episodes/chunk-000/file-000.parquet     one row per episode: length, index range, file
//! OUT/data/chunk-CCC/file-FFF.parquet              one row per frame
//! ```
//!
//! Images are stored *inside* the data parquet files as LeRobot image features (`dtype:
//! "image"`, a `struct<bytes, path>` holding the episode's PNG bytes unchanged) rather than as
//! MP4 videos: LeRobot loads both, and image features need no video encoder (no ffmpeg in the
//! product path) and keep frames bit-exact. Data files are cut at episode boundaries once they
//! pass `DATA_FILE_TARGET_MB` (LeRobot's default file size), 1000 files per chunk directory.
//!
//! Per frame: `observation.images.<camera>` for each exported camera, `observation.state`
//! (TCP x, y, z and, for 4-D actions, the gripper angle θ; only when every frame records the
//! TCP, i.e. simulated episodes), `action` (the episode's recorded actions or the tracked ones;
//! the last frame, which has no action, gets zeros: hold still), `timestamp` (= frame_index /
//! fps, as LeRobot expects; the recording's own stamps stay in the episode), `frame_index`,
//! `episode_index`, `index`, `task_index`.

use std::collections::BTreeMap;
use std::fs::{self, File};
use std::path::{Path, PathBuf};
use std::sync::Arc;

use arrow_array::builder::{BinaryBuilder, StringBuilder};
use arrow_array::{
    ArrayRef, FixedSizeListArray, Float32Array, Int64Array, RecordBatch, StringArray, StructArray,
};
use arrow_schema::{DataType, Field, Fields, Schema};
use parquet::arrow::ArrowWriter;
use parquet::basic::Compression;
use parquet::file::properties::WriterProperties;
use serde_json::{Value, json};
use watchlearn_data::Episode;

use crate::{InteropError, invalid};

pub const CODEBASE_VERSION: &str = "v3.0";
const CHUNKS_SIZE: usize = 1000;
const DATA_FILE_TARGET_MB: usize = 100;

pub use watchlearn_data::{ActionStream, ImageStream};

/// Which images and actions to export.
#[derive(Debug, Clone)]
pub struct LeRobotExportOptions {
    /// Cameras to export (default: every camera of the first episode).
    pub cameras: Vec<String>,
    /// One stream: `rgb` or `translated` (a dataset holds one image per camera and frame).
    pub images: ImageStream,
    pub actions: ActionStream,
    /// The camera whose tracked actions are exported (with `ActionStream::Keypoints`).
    pub action_camera: String,
    /// `robot_type` in info.json.
    pub robot_type: Option<String>,
}

impl Default for LeRobotExportOptions {
    fn default() -> Self {
        Self {
            cameras: Vec::new(),
            images: ImageStream::Rgb,
            actions: ActionStream::Truth,
            action_camera: "front".into(),
            robot_type: Some("franka_panda".into()),
        }
    }
}

/// The frame folder of the options' image stream; both streams at once is an error.
fn image_folder(options: &LeRobotExportOptions, out: &Path) -> Result<&'static str, InteropError> {
    options.images.folder().ok_or_else(|| {
        invalid(
            out,
            format!(
                "image stream '{}': a LeRobot dataset holds one per camera, rgb or translated",
                options.images
            ),
        )
    })
}

/// What was written.
#[derive(Debug, Clone, PartialEq)]
pub struct LeRobotExportReport {
    pub episodes: usize,
    pub frames: usize,
    pub data_files: usize,
    pub features: Vec<String>,
}

/// The task's instruction as LeRobot stores tasks (natural language).
pub fn task_description(task: &str) -> String {
    match task {
        "place" => "place the held object on the raised target".into(),
        "pour" => "pour the particles from the cup into the tray".into(),
        other => other.into(),
    }
}

/// One episode's exported columns.
struct EpisodeColumns {
    images: Vec<Vec<Vec<u8>>>, // [camera][frame] PNG bytes
    state: Option<Vec<Vec<f32>>>,
    actions: Vec<Vec<f32>>,
    task: String,
}

fn episode_columns(
    episode: &Episode,
    options: &LeRobotExportOptions,
    cameras: &[String],
    action_dim: usize,
) -> Result<EpisodeColumns, InteropError> {
    let n = episode.len();
    let mut images = Vec::with_capacity(cameras.len());
    for camera in cameras {
        if episode.meta.camera(camera).is_none() {
            return Err(invalid(
                &episode.dir,
                format!("no camera '{camera}' (the first episode has it)"),
            ));
        }
        let mut frames = Vec::with_capacity(n);
        for i in 0..n {
            let path = episode.frame_path(camera, image_folder(options, &episode.dir)?, i);
            let bytes = fs::read(&path).map_err(|e| {
                let hint = if options.images == ImageStream::Translated {
                    " (run `translate apply` on the episode first)"
                } else {
                    ""
                };
                invalid(&path, format!("{e}{hint}"))
            })?;
            if !bytes.starts_with(b"\x89PNG\r\n\x1a\n") {
                return Err(invalid(&path, "not a PNG file"));
            }
            frames.push(bytes);
        }
        images.push(frames);
    }
    let actions = match options.actions {
        ActionStream::Truth => {
            let a = episode.recorded_actions();
            if a.len() + 1 != n {
                return Err(invalid(
                    &episode.dir,
                    format!(
                        "{} recorded actions for {n} frames (real recordings have none: export \
                         tracked actions)",
                        a.len()
                    ),
                ));
            }
            a
        }
        ActionStream::Keypoints => episode.tracked_actions(&options.action_camera)?,
    };
    let mut actions: Vec<Vec<f32>> = actions
        .iter()
        .map(|a| a.iter().map(|&v| v as f32).collect())
        .collect();
    if let Some(bad) = actions.iter().position(|a| a.len() != action_dim) {
        return Err(invalid(
            &episode.dir,
            format!(
                "action {bad} has {} values, the dataset's actions have {action_dim}",
                actions[bad].len()
            ),
        ));
    }
    actions.push(vec![0.0; action_dim]);
    let state = episode
        .frames
        .iter()
        .map(|f| {
            f.ee.map(|ee| {
                let mut s: Vec<f32> = ee.pos.iter().map(|&v| v as f32).collect();
                if action_dim == 4 {
                    s.push(f.theta.unwrap_or(0.0) as f32);
                }
                s
            })
        })
        .collect::<Option<Vec<_>>>();
    Ok(EpisodeColumns {
        images,
        state,
        actions,
        task: task_description(&episode.meta.task),
    })
}

fn image_type() -> DataType {
    DataType::Struct(Fields::from(vec![
        Field::new("bytes", DataType::Binary, true),
        Field::new("path", DataType::Utf8, true),
    ]))
}

fn vector_type(dim: usize) -> DataType {
    DataType::FixedSizeList(
        Arc::new(Field::new("item", DataType::Float32, true)),
        dim as i32,
    )
}

fn parquet_err(path: &Path) -> impl Fn(parquet::errors::ParquetError) -> InteropError + '_ {
    move |e| invalid(path, e.to_string())
}

fn arrow_err(path: &Path) -> impl Fn(arrow_schema::ArrowError) -> InteropError + '_ {
    move |e| invalid(path, e.to_string())
}

fn write_parquet(path: &Path, batch: &RecordBatch) -> Result<(), InteropError> {
    if let Some(dir) = path.parent() {
        fs::create_dir_all(dir).map_err(|e| invalid(dir, e.to_string()))?;
    }
    let file = File::create(path).map_err(|e| invalid(path, e.to_string()))?;
    let props = WriterProperties::builder()
        .set_compression(Compression::SNAPPY)
        .build();
    let mut writer =
        ArrowWriter::try_new(file, batch.schema(), Some(props)).map_err(parquet_err(path))?;
    writer.write(batch).map_err(parquet_err(path))?;
    writer.close().map_err(parquet_err(path))?;
    Ok(())
}

fn vector_array(rows: &[Vec<f32>], dim: usize) -> Result<ArrayRef, arrow_schema::ArrowError> {
    let values = Float32Array::from(rows.iter().flatten().copied().collect::<Vec<_>>());
    Ok(Arc::new(FixedSizeListArray::try_new(
        Arc::new(Field::new("item", DataType::Float32, true)),
        dim as i32,
        Arc::new(values),
        None,
    )?))
}

fn image_array(frames: &[&[u8]]) -> ArrayRef {
    let mut bytes = BinaryBuilder::new();
    let mut paths = StringBuilder::new();
    for f in frames {
        bytes.append_value(f);
        paths.append_null();
    }
    Arc::new(StructArray::new(
        match image_type() {
            DataType::Struct(fields) => fields,
            _ => unreachable!(),
        },
        vec![Arc::new(bytes.finish()), Arc::new(paths.finish())],
        None,
    ))
}

/// Per-feature statistics in LeRobot's stats.json layout.
struct VectorStats {
    rows: Vec<Vec<f64>>,
}

impl VectorStats {
    fn to_json(&self, dim: usize) -> Value {
        let n = self.rows.len();
        let mut per_dim: Vec<Vec<f64>> = (0..dim)
            .map(|d| self.rows.iter().map(|r| r[d]).collect())
            .collect();
        for col in &mut per_dim {
            col.sort_by(f64::total_cmp);
        }
        let stat =
            |f: &dyn Fn(&[f64]) -> f64| -> Vec<f64> { per_dim.iter().map(|c| f(c)).collect() };
        let mean = |c: &[f64]| c.iter().sum::<f64>() / c.len() as f64;
        let std = |c: &[f64]| {
            let m = mean(c);
            (c.iter().map(|v| (v - m).powi(2)).sum::<f64>() / c.len() as f64).sqrt()
        };
        let mut out = json!({
            "min": stat(&|c| c[0]),
            "max": stat(&|c| c[c.len() - 1]),
            "mean": stat(&mean),
            "std": stat(&std),
            "count": [n],
        });
        for q in [1, 10, 50, 90, 99] {
            out[format!("q{q:02}")] = json!(stat(&|c| quantile_sorted(c, f64::from(q) / 100.0)));
        }
        out
    }
}

/// numpy's default (linear) quantile of sorted values.
fn quantile_sorted(sorted: &[f64], q: f64) -> f64 {
    let pos = q * (sorted.len() - 1) as f64;
    let (lo, hi) = (pos.floor() as usize, pos.ceil() as usize);
    sorted[lo] + (sorted[hi] - sorted[lo]) * (pos - lo as f64)
}

/// Per-channel image statistics over every pixel, in [0, 1], shaped (3, 1, 1) as LeRobot's.
struct ImageStats {
    histogram: [[u64; 256]; 3],
    images: usize,
}

impl Default for ImageStats {
    fn default() -> Self {
        Self {
            histogram: [[0; 256]; 3],
            images: 0,
        }
    }
}

impl ImageStats {
    fn add(&mut self, png: &[u8], path: &Path) -> Result<(u32, u32), InteropError> {
        let image = image::load_from_memory_with_format(png, image::ImageFormat::Png)
            .map_err(|e| invalid(path, e.to_string()))?
            .to_rgb8();
        for p in image.pixels() {
            for c in 0..3 {
                self.histogram[c][p[c] as usize] += 1;
            }
        }
        self.images += 1;
        Ok(image.dimensions())
    }

    fn to_json(&self) -> Value {
        let per_channel = |f: &dyn Fn(&[u64; 256]) -> f64| -> Value {
            json!(
                self.histogram
                    .iter()
                    .map(|h| vec![vec![f(h)]])
                    .collect::<Vec<_>>()
            )
        };
        let total = |h: &[u64; 256]| h.iter().sum::<u64>() as f64;
        let mean = |h: &[u64; 256]| {
            h.iter()
                .enumerate()
                .map(|(v, &n)| v as f64 / 255.0 * n as f64)
                .sum::<f64>()
                / total(h)
        };
        let quantile = |h: &[u64; 256], q: f64| {
            // The value at rank q·(n − 1), linear between neighbouring ranks (as numpy's).
            let pos = q * (total(h) - 1.0);
            let value_at = |rank: f64| {
                let mut seen = 0u64;
                for (v, &n) in h.iter().enumerate() {
                    seen += n;
                    if seen as f64 > rank {
                        return v as f64;
                    }
                }
                255.0
            };
            let (lo, hi) = (value_at(pos.floor()), value_at(pos.ceil()));
            (lo + (hi - lo) * (pos - pos.floor())) / 255.0
        };
        let mut out = json!({
            "min": per_channel(&|h| h.iter().position(|&n| n > 0).unwrap_or(0) as f64 / 255.0),
            "max": per_channel(&|h| h.iter().rposition(|&n| n > 0).unwrap_or(0) as f64 / 255.0),
            "mean": per_channel(&mean),
            "std": per_channel(&|h| {
                let m = mean(h);
                (h.iter()
                    .enumerate()
                    .map(|(v, &n)| (v as f64 / 255.0 - m).powi(2) * n as f64)
                    .sum::<f64>()
                    / total(h))
                .sqrt()
            }),
            "count": [self.images],
        });
        for q in [1, 10, 50, 90, 99] {
            out[format!("q{q:02}")] = per_channel(&|h| quantile(h, f64::from(q) / 100.0));
        }
        out
    }
}

fn scalar_feature(dtype: &str) -> Value {
    json!({"dtype": dtype, "shape": [1], "names": null})
}

/// Writes `episodes` as a LeRobotDataset v3.0 at `out`, atomically (built in a hidden sibling
/// directory and renamed). `progress(done, total)` is called per episode.
pub fn export_lerobot(
    episode_dirs: &[PathBuf],
    out: &Path,
    options: &LeRobotExportOptions,
    progress: &mut dyn FnMut(usize, usize),
) -> Result<LeRobotExportReport, InteropError> {
    if out.exists() {
        return Err(invalid(
            out,
            "already exists; remove it or choose another folder",
        ));
    }
    image_folder(options, out)?;
    let Some(first_dir) = episode_dirs.first() else {
        return Err(invalid(out, "no episodes to export"));
    };
    let first = Episode::open(first_dir)?;
    let cameras: Vec<String> = if options.cameras.is_empty() {
        first.meta.views().map(|c| c.name.clone()).collect()
    } else {
        options.cameras.clone()
    };
    let action_names = first.meta.action_names.clone();
    let action_dim = if action_names.is_empty() {
        match options.actions {
            ActionStream::Keypoints => first
                .tracked_actions(&options.action_camera)?
                .first()
                .map_or(0, Vec::len),
            ActionStream::Truth => 0,
        }
    } else {
        action_names.len()
    };
    if action_dim == 0 {
        return Err(invalid(first_dir, "episode has no actions to export"));
    }
    let fps = first.meta.fps;

    let parent = out
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    fs::create_dir_all(parent).map_err(|e| invalid(parent, e.to_string()))?;
    let name = out
        .file_name()
        .ok_or_else(|| invalid(out, "not a directory name"))?
        .to_string_lossy()
        .into_owned();
    let temp = parent.join(format!(".partial-{name}-{}", std::process::id()));
    if temp.exists() {
        fs::remove_dir_all(&temp).map_err(|e| invalid(&temp, e.to_string()))?;
    }
    let result = write_dataset(
        episode_dirs,
        &temp,
        options,
        &cameras,
        action_dim,
        &action_names,
        fps,
        progress,
    )
    .and_then(|report| {
        fs::rename(&temp, out).map_err(|e| invalid(out, e.to_string()))?;
        Ok(report)
    });
    if result.is_err() {
        let _ = fs::remove_dir_all(&temp);
    }
    result
}

struct EpisodeRow {
    index: usize,
    task: String,
    length: usize,
    from: usize,
    file: usize,
}

#[allow(clippy::too_many_arguments)]
fn write_dataset(
    episode_dirs: &[PathBuf],
    root: &Path,
    options: &LeRobotExportOptions,
    cameras: &[String],
    action_dim: usize,
    action_names: &[String],
    fps: f64,
    progress: &mut dyn FnMut(usize, usize),
) -> Result<LeRobotExportReport, InteropError> {
    let image_keys: Vec<String> = cameras
        .iter()
        .map(|c| format!("observation.images.{c}"))
        .collect();
    let mut tasks: Vec<String> = Vec::new();
    let mut rows: Vec<EpisodeRow> = Vec::new();
    let mut image_stats: Vec<ImageStats> = cameras.iter().map(|_| ImageStats::default()).collect();
    let mut image_shapes: Vec<Option<(u32, u32)>> = vec![None; cameras.len()];
    let mut state_stats = VectorStats { rows: Vec::new() };
    let mut action_stats = VectorStats { rows: Vec::new() };
    let mut has_state: Option<bool> = None;

    // The frames of the data file being filled.
    let mut pending: Vec<(usize, EpisodeColumns)> = Vec::new();
    let mut pending_bytes = 0usize;
    let mut file_index = 0usize;
    let mut total_frames = 0usize;

    let data_path = |file: usize| {
        root.join(format!(
            "data/chunk-{:03}/file-{:03}.parquet",
            file / CHUNKS_SIZE,
            file % CHUNKS_SIZE
        ))
    };
    let flush = |pending: &mut Vec<(usize, EpisodeColumns)>,
                 file: usize,
                 first_index: usize,
                 tasks: &[String],
                 has_state: bool|
     -> Result<(), InteropError> {
        let path = data_path(file);
        let mut fields = Vec::new();
        let mut columns: Vec<ArrayRef> = Vec::new();
        for (c, key) in image_keys.iter().enumerate() {
            let frames: Vec<&[u8]> = pending
                .iter()
                .flat_map(|(_, e)| e.images[c].iter().map(Vec::as_slice))
                .collect();
            fields.push(Field::new(key, image_type(), true));
            columns.push(image_array(&frames));
        }
        let state_dim = if action_dim == 4 { 4 } else { 3 };
        if has_state {
            let state: Vec<Vec<f32>> = pending
                .iter()
                .flat_map(|(_, e)| e.state.clone().unwrap_or_default())
                .collect();
            fields.push(Field::new(
                "observation.state",
                vector_type(state_dim),
                true,
            ));
            columns.push(vector_array(&state, state_dim).map_err(arrow_err(&path))?);
        }
        let actions: Vec<Vec<f32>> = pending
            .iter()
            .flat_map(|(_, e)| e.actions.clone())
            .collect();
        fields.push(Field::new("action", vector_type(action_dim), true));
        columns.push(vector_array(&actions, action_dim).map_err(arrow_err(&path))?);
        let (mut ts, mut frame_index, mut episode_index, mut task_index) =
            (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        for (ep, e) in pending.iter() {
            let task = tasks.iter().position(|t| *t == e.task).unwrap_or(0) as i64;
            for i in 0..e.actions.len() {
                ts.push((i as f64 / fps) as f32);
                frame_index.push(i as i64);
                episode_index.push(*ep as i64);
                task_index.push(task);
            }
        }
        let index: Vec<i64> = (first_index..first_index + ts.len())
            .map(|i| i as i64)
            .collect();
        for (name, array) in [
            ("timestamp", Arc::new(Float32Array::from(ts)) as ArrayRef),
            ("frame_index", Arc::new(Int64Array::from(frame_index))),
            ("episode_index", Arc::new(Int64Array::from(episode_index))),
            ("index", Arc::new(Int64Array::from(index))),
            ("task_index", Arc::new(Int64Array::from(task_index))),
        ] {
            fields.push(Field::new(name, array.data_type().clone(), true));
            columns.push(array);
        }
        // The `huggingface` metadata lets plain `datasets` decode the image columns too.
        let mut hf = serde_json::Map::new();
        for key in &image_keys {
            hf.insert(key.clone(), json!({"_type": "Image"}));
        }
        let vector = |n: usize| json!({"feature": {"dtype": "float32", "_type": "Value"}, "length": n, "_type": "List"});
        if has_state {
            hf.insert("observation.state".into(), vector(state_dim));
        }
        hf.insert("action".into(), vector(action_dim));
        hf.insert(
            "timestamp".into(),
            json!({"dtype": "float32", "_type": "Value"}),
        );
        for k in ["frame_index", "episode_index", "index", "task_index"] {
            hf.insert(k.into(), json!({"dtype": "int64", "_type": "Value"}));
        }
        let metadata: std::collections::HashMap<String, String> = [(
            "huggingface".to_string(),
            json!({"info": {"features": hf}}).to_string(),
        )]
        .into();
        let schema = Arc::new(Schema::new(fields).with_metadata(metadata));
        let batch = RecordBatch::try_new(schema, columns).map_err(arrow_err(&path))?;
        write_parquet(&path, &batch)?;
        pending.clear();
        Ok(())
    };

    let mut file_first_index = 0usize;
    for (ep, dir) in episode_dirs.iter().enumerate() {
        let episode = Episode::open(dir)?;
        if (episode.meta.fps - fps).abs() > 1e-9 {
            return Err(invalid(
                dir,
                format!("{} fps, the first episode has {fps}", episode.meta.fps),
            ));
        }
        if episode.is_empty() {
            return Err(invalid(dir, "episode has no frames"));
        }
        let columns = episode_columns(&episode, options, cameras, action_dim)?;
        let state_here = columns.state.is_some();
        if *has_state.get_or_insert(state_here) != state_here {
            return Err(invalid(
                dir,
                "some episodes record the TCP pose (observation.state) and others do not",
            ));
        }
        for (c, frames) in columns.images.iter().enumerate() {
            for (i, png) in frames.iter().enumerate() {
                let path = episode.frame_path(&cameras[c], image_folder(options, &episode.dir)?, i);
                let size = image_stats[c].add(png, &path)?;
                match image_shapes[c] {
                    None => image_shapes[c] = Some(size),
                    Some(s) if s != size => {
                        return Err(invalid(
                            &path,
                            format!(
                                "{}×{} image, earlier frames are {}×{}",
                                size.0, size.1, s.0, s.1
                            ),
                        ));
                    }
                    Some(_) => {}
                }
            }
        }
        if let Some(state) = &columns.state {
            state_stats.rows.extend(
                state
                    .iter()
                    .map(|r| r.iter().map(|&v| f64::from(v)).collect()),
            );
        }
        action_stats.rows.extend(
            columns
                .actions
                .iter()
                .map(|r| r.iter().map(|&v| f64::from(v)).collect()),
        );
        if !tasks.contains(&columns.task) {
            tasks.push(columns.task.clone());
        }
        let length = episode.len();
        rows.push(EpisodeRow {
            index: ep,
            task: columns.task.clone(),
            length,
            from: total_frames,
            file: file_index,
        });
        total_frames += length;
        pending_bytes += columns.images.iter().flatten().map(Vec::len).sum::<usize>();
        pending.push((ep, columns));
        if pending_bytes > DATA_FILE_TARGET_MB * 1024 * 1024 {
            flush(
                &mut pending,
                file_index,
                file_first_index,
                &tasks,
                has_state.unwrap_or(false),
            )?;
            file_index += 1;
            file_first_index = total_frames;
            pending_bytes = 0;
        }
        progress(ep + 1, episode_dirs.len());
    }
    let has_state = has_state.unwrap_or(false);
    let data_files = if pending.is_empty() {
        file_index
    } else {
        flush(
            &mut pending,
            file_index,
            file_first_index,
            &tasks,
            has_state,
        )?;
        file_index + 1
    };

    // meta/tasks.parquet: a pandas frame indexed by the task string.
    let tasks_path = root.join("meta/tasks.parquet");
    let pandas = json!({
        "index_columns": ["task"], "column_indexes": [],
        "columns": [
            {"name": "task_index", "field_name": "task_index", "pandas_type": "int64",
             "numpy_type": "int64", "metadata": null},
            {"name": "task", "field_name": "task", "pandas_type": "unicode",
             "numpy_type": "object", "metadata": null}]
    });
    let schema = Schema::new(vec![
        Field::new("task_index", DataType::Int64, true),
        Field::new("task", DataType::Utf8, true),
    ])
    .with_metadata(
        [("pandas".to_string(), pandas.to_string())]
            .into_iter()
            .collect::<std::collections::HashMap<_, _>>(),
    );
    let batch = RecordBatch::try_new(
        Arc::new(schema),
        vec![
            Arc::new(Int64Array::from(
                (0..tasks.len() as i64).collect::<Vec<_>>(),
            )),
            Arc::new(StringArray::from(tasks.clone())),
        ],
    )
    .map_err(arrow_err(&tasks_path))?;
    write_parquet(&tasks_path, &batch)?;

    // meta/episodes: one row per episode.
    let episodes_path = root.join("meta/episodes/chunk-000/file-000.parquet");
    let int = |f: &dyn Fn(&EpisodeRow) -> usize| -> ArrayRef {
        Arc::new(Int64Array::from(
            rows.iter().map(|r| f(r) as i64).collect::<Vec<_>>(),
        ))
    };
    let mut task_builder = arrow_array::builder::ListBuilder::new(StringBuilder::new());
    for r in &rows {
        task_builder.values().append_value(&r.task);
        task_builder.append(true);
    }
    let columns: Vec<(&str, ArrayRef)> = vec![
        ("episode_index", int(&|r| r.index)),
        ("tasks", Arc::new(task_builder.finish())),
        ("length", int(&|r| r.length)),
        ("data/chunk_index", int(&|r| r.file / CHUNKS_SIZE)),
        ("data/file_index", int(&|r| r.file % CHUNKS_SIZE)),
        ("dataset_from_index", int(&|r| r.from)),
        ("dataset_to_index", int(&|r| r.from + r.length)),
        ("meta/episodes/chunk_index", int(&|_| 0)),
        ("meta/episodes/file_index", int(&|_| 0)),
    ];
    let schema = Schema::new(
        columns
            .iter()
            .map(|(n, a)| Field::new(*n, a.data_type().clone(), true))
            .collect::<Vec<_>>(),
    );
    let batch = RecordBatch::try_new(
        Arc::new(schema),
        columns.into_iter().map(|(_, a)| a).collect(),
    )
    .map_err(arrow_err(&episodes_path))?;
    write_parquet(&episodes_path, &batch)?;

    // meta/info.json and meta/stats.json.
    let state_dim = if action_dim == 4 { 4 } else { 3 };
    let mut features = serde_json::Map::new();
    let mut stats = serde_json::Map::new();
    for (c, key) in image_keys.iter().enumerate() {
        let (w, h) = image_shapes[c].unwrap_or((0, 0));
        features.insert(
            key.clone(),
            json!({"dtype": "image", "shape": [h, w, 3], "names": ["height", "width", "channels"]}),
        );
        stats.insert(key.clone(), image_stats[c].to_json());
    }
    if has_state {
        let mut names = vec!["x", "y", "z"];
        if state_dim == 4 {
            names.push("theta");
        }
        features.insert(
            "observation.state".into(),
            json!({"dtype": "float32", "shape": [state_dim], "names": names}),
        );
        stats.insert("observation.state".into(), state_stats.to_json(state_dim));
    }
    let action_names: Vec<String> = if action_names.len() == action_dim {
        action_names.to_vec()
    } else {
        (0..action_dim).map(|i| format!("a{i}")).collect()
    };
    features.insert(
        "action".into(),
        json!({"dtype": "float32", "shape": [action_dim], "names": action_names}),
    );
    stats.insert("action".into(), action_stats.to_json(action_dim));
    features.insert("timestamp".into(), scalar_feature("float32"));
    for k in ["frame_index", "episode_index", "index", "task_index"] {
        features.insert(k.into(), scalar_feature("int64"));
    }
    // Stats of the bookkeeping columns, as LeRobot writes them.
    let mut bookkeeping: BTreeMap<&str, Vec<Vec<f64>>> = BTreeMap::new();
    for r in &rows {
        let task = tasks.iter().position(|t| *t == r.task).unwrap_or(0) as f64;
        for i in 0..r.length {
            bookkeeping
                .entry("timestamp")
                .or_default()
                .push(vec![i as f64 / fps]);
            bookkeeping
                .entry("frame_index")
                .or_default()
                .push(vec![i as f64]);
            bookkeeping
                .entry("episode_index")
                .or_default()
                .push(vec![r.index as f64]);
            bookkeeping
                .entry("index")
                .or_default()
                .push(vec![(r.from + i) as f64]);
            bookkeeping
                .entry("task_index")
                .or_default()
                .push(vec![task]);
        }
    }
    for (k, rows) in bookkeeping {
        stats.insert(k.into(), VectorStats { rows }.to_json(1));
    }
    let episodes = rows.len();
    let info = json!({
        "codebase_version": CODEBASE_VERSION,
        "robot_type": options.robot_type,
        "total_episodes": episodes,
        "total_frames": total_frames,
        "total_tasks": tasks.len(),
        "chunks_size": CHUNKS_SIZE,
        "data_files_size_in_mb": DATA_FILE_TARGET_MB,
        "video_files_size_in_mb": 200,
        "fps": fps,
        "splits": {"train": format!("0:{episodes}")},
        "data_path": "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet",
        "video_path": null,
        "features": features,
    });
    let write_json = |path: PathBuf, value: &Value| -> Result<(), InteropError> {
        let text =
            serde_json::to_string_pretty(value).map_err(|e| invalid(&path, e.to_string()))?;
        fs::write(&path, text + "\n").map_err(|e| invalid(&path, e.to_string()))
    };
    write_json(root.join("meta/info.json"), &info)?;
    write_json(root.join("meta/stats.json"), &Value::Object(stats))?;
    Ok(LeRobotExportReport {
        episodes,
        frames: total_frames,
        data_files,
        features: info["features"]
            .as_object()
            .map(|f| f.keys().cloned().collect())
            .unwrap_or_default(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantiles_match_numpy_linear() {
        let v = [1.0, 2.0, 3.0, 4.0, 10.0];
        assert_eq!(quantile_sorted(&v, 0.5), 3.0);
        assert!((quantile_sorted(&v, 0.9) - 7.6).abs() < 1e-12);
        assert_eq!(quantile_sorted(&v, 0.0), 1.0);
    }

    #[test]
    fn image_stats_are_per_channel_in_unit_range() {
        let mut s = ImageStats::default();
        let img = image::RgbImage::from_fn(2, 1, |x, _| {
            image::Rgb([0, 255, if x == 0 { 0 } else { 255 }])
        });
        let mut png = Vec::new();
        img.write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)
            .unwrap();
        s.add(&png, Path::new("x.png")).unwrap();
        let j = s.to_json();
        assert_eq!(j["mean"], json!([[[0.0]], [[1.0]], [[0.5]]]));
        assert_eq!(j["max"], json!([[[0.0]], [[1.0]], [[1.0]]]));
        assert_eq!(j["count"], json!([1]));
    }
}
