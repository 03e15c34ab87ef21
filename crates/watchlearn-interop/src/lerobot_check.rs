//! `data check` of a LeRobotDataset v3.0 (what `export lerobot` writes and the service hands
//! out): the metadata agrees with the data. `meta/info.json` is v3.0 with its features and
//! totals; every data file has a column per feature of the declared type and length; the
//! global `index` runs 0..total_frames; each episode's frames are numbered 0..length in one
//! block, with `timestamp` = frame_index / fps; `meta/episodes` gives each episode's length
//! and index range as the data has them; every image decodes to the declared shape.
//!
//! It reads the files with the parquet crate's own Arrow reader, independently of the writer,
//! so that a dataset changed or cut short after export is caught.

use std::collections::BTreeMap;
use std::fs::File;
use std::path::{Path, PathBuf};

use arrow_array::cast::AsArray;
use arrow_array::types::{Float32Type, Int64Type};
use arrow_array::{Array, RecordBatch};
use arrow_schema::DataType;
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use serde_json::Value;

use crate::lerobot::CODEBASE_VERSION;
use crate::{InteropError, invalid};

/// What [`check_lerobot`] found in a sound dataset.
#[derive(Debug, Clone, PartialEq)]
pub struct LeRobotCheck {
    pub episodes: usize,
    pub frames: usize,
    pub fps: f64,
    pub data_files: usize,
    /// Images decoded (every one of them).
    pub images: usize,
}

/// Whether `dir` looks like a LeRobot dataset (has `meta/info.json`).
pub fn is_lerobot_dataset(dir: &Path) -> bool {
    dir.join("meta/info.json").is_file()
}

fn read_batches(path: &Path) -> Result<Vec<RecordBatch>, InteropError> {
    let file = File::open(path).map_err(|e| invalid(path, e.to_string()))?;
    let reader = ParquetRecordBatchReaderBuilder::try_new(file)
        .map_err(|e| invalid(path, format!("not a readable parquet file: {e}")))?
        .build()
        .map_err(|e| invalid(path, e.to_string()))?;
    reader
        .map(|b| b.map_err(|e| invalid(path, e.to_string())))
        .collect()
}

fn int_column(batch: &RecordBatch, path: &Path, name: &str) -> Result<Vec<i64>, InteropError> {
    let column = batch
        .column_by_name(name)
        .ok_or_else(|| invalid(path, format!("no column {name}")))?;
    let ints = column.as_primitive_opt::<Int64Type>().ok_or_else(|| {
        invalid(
            path,
            format!("column {name} is {}, not int64", column.data_type()),
        )
    })?;
    if ints.null_count() > 0 {
        return Err(invalid(path, format!("column {name} has nulls")));
    }
    Ok(ints.values().to_vec())
}

fn shape_of(feature: &Value) -> Vec<u64> {
    feature["shape"]
        .as_array()
        .map(|s| s.iter().filter_map(Value::as_u64).collect())
        .unwrap_or_default()
}

/// Checks the dataset at `dir`; the first problem is the error, naming its file.
pub fn check_lerobot(dir: &Path) -> Result<LeRobotCheck, InteropError> {
    let info_path = dir.join("meta/info.json");
    let text =
        std::fs::read_to_string(&info_path).map_err(|e| invalid(&info_path, e.to_string()))?;
    let info: Value =
        serde_json::from_str(&text).map_err(|e| invalid(&info_path, format!("not JSON: {e}")))?;
    if info["codebase_version"] != CODEBASE_VERSION {
        return Err(invalid(
            &info_path,
            format!(
                "codebase_version {}, not {CODEBASE_VERSION}",
                info["codebase_version"]
            ),
        ));
    }
    let fps = info["fps"]
        .as_f64()
        .filter(|f| *f > 0.0)
        .ok_or_else(|| invalid(&info_path, "no positive fps"))?;
    let total_episodes = info["total_episodes"]
        .as_u64()
        .ok_or_else(|| invalid(&info_path, "no total_episodes"))? as usize;
    let total_frames = info["total_frames"]
        .as_u64()
        .ok_or_else(|| invalid(&info_path, "no total_frames"))? as usize;
    let features = info["features"]
        .as_object()
        .ok_or_else(|| invalid(&info_path, "no features"))?;
    for required in [
        "action",
        "timestamp",
        "frame_index",
        "episode_index",
        "index",
        "task_index",
    ] {
        if !features.contains_key(required) {
            return Err(invalid(&info_path, format!("no feature {required}")));
        }
    }

    // Data files, in chunk and file order.
    let mut data_files: Vec<PathBuf> = Vec::new();
    let data_dir = dir.join("data");
    let mut chunks: Vec<PathBuf> = std::fs::read_dir(&data_dir)
        .map_err(|e| invalid(&data_dir, e.to_string()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.is_dir())
        .collect();
    chunks.sort();
    for chunk in chunks {
        let mut files: Vec<PathBuf> = std::fs::read_dir(&chunk)
            .map_err(|e| invalid(&chunk, e.to_string()))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.extension().is_some_and(|x| x == "parquet"))
            .collect();
        files.sort();
        data_files.extend(files);
    }
    if data_files.is_empty() {
        return Err(invalid(&data_dir, "no data files"));
    }

    let mut next_index = 0i64;
    // Per episode: (first global index, frames seen, last frame_index).
    let mut seen: BTreeMap<i64, (i64, i64)> = BTreeMap::new();
    let mut last_episode: Option<i64> = None;
    let mut images = 0usize;
    for path in &data_files {
        for batch in read_batches(path)? {
            let n = batch.num_rows();
            for (key, feature) in features {
                let column = batch
                    .column_by_name(key)
                    .ok_or_else(|| invalid(path, format!("no column for feature {key}")))?;
                let shape = shape_of(feature);
                match feature["dtype"].as_str() {
                    Some("image") => {
                        let DataType::Struct(_) = column.data_type() else {
                            return Err(invalid(path, format!("{key} is not an image struct")));
                        };
                        let bytes = column
                            .as_struct()
                            .column_by_name("bytes")
                            .and_then(|b| b.as_binary_opt::<i32>().cloned())
                            .ok_or_else(|| invalid(path, format!("{key} has no bytes")))?;
                        for row in 0..n {
                            if bytes.is_null(row) {
                                return Err(invalid(
                                    path,
                                    format!("{key}: row {row} has no image"),
                                ));
                            }
                            let image = image::load_from_memory(bytes.value(row))
                                .map_err(|e| invalid(path, format!("{key}: row {row}: {e}")))?;
                            let got = [u64::from(image.height()), u64::from(image.width()), 3];
                            if shape.as_slice() != got {
                                return Err(invalid(
                                    path,
                                    format!(
                                        "{key}: row {row} is {got:?}, info.json says {shape:?}"
                                    ),
                                ));
                            }
                            images += 1;
                        }
                    }
                    Some("float32") if key != "timestamp" => {
                        let dim = shape.first().copied().unwrap_or(1) as i32;
                        match column.data_type() {
                            DataType::FixedSizeList(_, d) if *d == dim => {}
                            other => {
                                return Err(invalid(
                                    path,
                                    format!("{key} is {other}, info.json says {dim} × float32"),
                                ));
                            }
                        }
                        let values = column
                            .as_fixed_size_list()
                            .values()
                            .as_primitive::<Float32Type>()
                            .clone();
                        if values.iter().any(|v| v.is_none_or(|v| !v.is_finite())) {
                            return Err(invalid(
                                path,
                                format!("{key} has a missing or non-finite value"),
                            ));
                        }
                    }
                    _ => {}
                }
            }
            let index = int_column(&batch, path, "index")?;
            let episode = int_column(&batch, path, "episode_index")?;
            let frame = int_column(&batch, path, "frame_index")?;
            let ts = batch
                .column_by_name("timestamp")
                .and_then(|c| c.as_primitive_opt::<Float32Type>().cloned())
                .ok_or_else(|| invalid(path, "no float32 column timestamp"))?;
            for row in 0..n {
                if index[row] != next_index {
                    return Err(invalid(
                        path,
                        format!("row {row}: index {}, expected {next_index}", index[row]),
                    ));
                }
                next_index += 1;
                let e = episode[row];
                if e < 0 || e as usize >= total_episodes {
                    return Err(invalid(
                        path,
                        format!("row {row}: episode_index {e} outside 0..{total_episodes}"),
                    ));
                }
                if last_episode != Some(e) && seen.contains_key(&e) {
                    return Err(invalid(
                        path,
                        format!("episode {e}: its frames are not in one block"),
                    ));
                }
                last_episode = Some(e);
                let entry = seen.entry(e).or_insert((index[row], 0));
                if frame[row] != entry.1 {
                    return Err(invalid(
                        path,
                        format!(
                            "row {row}: episode {e} frame_index {}, expected {}",
                            frame[row], entry.1
                        ),
                    ));
                }
                entry.1 += 1;
                let expected = frame[row] as f64 / fps;
                if (f64::from(ts.value(row)) - expected).abs() > 1e-3 {
                    return Err(invalid(
                        path,
                        format!(
                            "row {row}: timestamp {} s, frame_index / fps = {expected:.4} s",
                            ts.value(row)
                        ),
                    ));
                }
            }
        }
    }
    if next_index as usize != total_frames {
        return Err(invalid(
            &info_path,
            format!("total_frames {total_frames}, the data has {next_index}"),
        ));
    }
    if seen.len() != total_episodes {
        return Err(invalid(
            &info_path,
            format!(
                "total_episodes {total_episodes}, the data has {}",
                seen.len()
            ),
        ));
    }

    // meta/episodes agrees with the data.
    let episodes_dir = dir.join("meta/episodes");
    let mut rows = 0usize;
    let mut episode_files: Vec<PathBuf> = Vec::new();
    for chunk in
        std::fs::read_dir(&episodes_dir).map_err(|e| invalid(&episodes_dir, e.to_string()))?
    {
        let chunk = chunk
            .map_err(|e| invalid(&episodes_dir, e.to_string()))?
            .path();
        if chunk.is_dir() {
            for f in std::fs::read_dir(&chunk)
                .map_err(|e| invalid(&chunk, e.to_string()))?
                .flatten()
            {
                episode_files.push(f.path());
            }
        }
    }
    episode_files.sort();
    for path in &episode_files {
        for batch in read_batches(path)? {
            let index = int_column(&batch, path, "episode_index")?;
            let length = int_column(&batch, path, "length")?;
            let from = int_column(&batch, path, "dataset_from_index")?;
            let to = int_column(&batch, path, "dataset_to_index")?;
            for row in 0..batch.num_rows() {
                rows += 1;
                let Some(&(first, count)) = seen.get(&index[row]) else {
                    return Err(invalid(
                        path,
                        format!("episode {} is not in the data", index[row]),
                    ));
                };
                if length[row] != count || from[row] != first || to[row] != first + count {
                    return Err(invalid(
                        path,
                        format!(
                            "episode {}: length {} over {}..{}, the data has {count} frames over {first}..{}",
                            index[row],
                            length[row],
                            from[row],
                            to[row],
                            first + count
                        ),
                    ));
                }
            }
        }
    }
    if rows != total_episodes {
        return Err(invalid(
            &episodes_dir,
            format!("{rows} episode rows, info.json says {total_episodes}"),
        ));
    }
    let tasks = dir.join("meta/tasks.parquet");
    let task_rows: usize = read_batches(&tasks)?
        .iter()
        .map(RecordBatch::num_rows)
        .sum();
    if task_rows == 0 {
        return Err(invalid(&tasks, "no tasks"));
    }
    Ok(LeRobotCheck {
        episodes: total_episodes,
        frames: total_frames,
        fps,
        data_files: data_files.len(),
        images,
    })
}
