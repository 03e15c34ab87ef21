//! Labelled keypoint images as `watchlearn sim images` writes them (`docs/formats.md`):
//! `labels.jsonl` beside `rgb/`, `depth/` and optional `labels/` (object-id masks).

use std::path::{Path, PathBuf};

use serde::Deserialize;

use crate::episode::DataError;

#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct LabelledKeypoint {
    pub uv: [f64; 2],
    #[serde(default)]
    pub depth_m: f64,
    pub visible: bool,
}

/// One labelled image; paths are absolute (resolved against the folder).
#[derive(Debug, Clone, PartialEq)]
pub struct LabelledImage {
    pub rgb: PathBuf,
    pub depth: Option<PathBuf>,
    /// Object ids (0 = background), when the folder has masks.
    pub mask: Option<PathBuf>,
    /// The clean plate (the same view without the person), when the folder has one.
    pub plate: Option<PathBuf>,
    /// The clean plate's object ids.
    pub plate_mask: Option<PathBuf>,
    pub camera: String,
    /// Images of one group (one scene seen by several cameras, one episode) are never split
    /// between training and test: near-duplicates on both sides would flatter the test score.
    pub group: String,
    pub keypoint_names: Vec<String>,
    pub keypoints: Vec<LabelledKeypoint>,
    /// The hand's box (x, y, width, height; continuous pixels), where the labels give one
    /// (a COCO `bbox`): the hand's size for hand-normalised errors, and where a top-down
    /// scorer crops.
    pub hand_box: Option<[f64; 4]>,
}

#[derive(Debug, Deserialize)]
struct Line {
    rgb: String,
    #[serde(default)]
    depth: Option<String>,
    #[serde(default)]
    mask: Option<String>,
    #[serde(default)]
    plate: Option<String>,
    #[serde(default)]
    plate_mask: Option<String>,
    #[serde(default)]
    camera: String,
    /// The scene the image shows; absent, every line is its own group.
    #[serde(default)]
    scene: Option<u64>,
    keypoint_names: Vec<String>,
    keypoints: Vec<LabelledKeypoint>,
}

/// Reads `DIR/labels.jsonl`; every referenced image must exist.
pub fn read_labelled_images(dir: &Path) -> Result<Vec<LabelledImage>, DataError> {
    let path = dir.join("labels.jsonl");
    let text = std::fs::read_to_string(&path).map_err(|cause| DataError::Io {
        path: path.clone(),
        cause,
    })?;
    let mut images = Vec::new();
    for (i, line) in text.lines().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        let l: Line = serde_json::from_str(line).map_err(|cause| DataError::Json {
            path: path.clone(),
            line: i + 1,
            cause,
        })?;
        if l.keypoints.len() != l.keypoint_names.len() {
            return Err(DataError::Format {
                path: path.clone(),
                reason: format!(
                    "line {}: {} keypoints for {} names",
                    i + 1,
                    l.keypoints.len(),
                    l.keypoint_names.len()
                ),
            });
        }
        let resolve = |p: &str| -> Result<PathBuf, DataError> {
            let full = dir.join(p);
            if full.is_file() {
                Ok(full)
            } else {
                Err(DataError::Format {
                    path: full,
                    reason: format!("missing (named on line {} of {})", i + 1, path.display()),
                })
            }
        };
        images.push(LabelledImage {
            rgb: resolve(&l.rgb)?,
            depth: l.depth.as_deref().map(resolve).transpose()?,
            mask: l.mask.as_deref().map(resolve).transpose()?,
            plate: l.plate.as_deref().map(resolve).transpose()?,
            plate_mask: l.plate_mask.as_deref().map(resolve).transpose()?,
            camera: l.camera,
            group: match l.scene {
                Some(scene) => format!("{}#scene{scene}", dir.display()),
                None => format!("{}#line{}", dir.display(), i + 1),
            },
            keypoint_names: l.keypoint_names,
            keypoints: l.keypoints,
            hand_box: None,
        });
    }
    if images.is_empty() {
        return Err(DataError::Format {
            path,
            reason: "no labelled images".into(),
        });
    }
    Ok(images)
}
