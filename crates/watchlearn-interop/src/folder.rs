//! A plain image folder → a watchlearn episode. For recordings made with any RGB-D camera and
//! tool that saves frames as files:
//!
//! ```text
//! DIR/rgb/*.png | *.jpg | *.jpeg     colour frames, sorted by file name
//! DIR/depth/*.png                    16-bit grey depth registered to colour (same size), sorted
//! DIR/intrinsics.json | .yaml | .yml fx, fy, cx, cy, width, height, depth_scale
//! ```
//!
//! `cx`, `cy` follow OpenCV's convention (the first pixel's centre is 0), as every calibration
//! tool writes them; watchlearn's pixel centres are at +0.5, so 0.5 is added on import.
//! `depth_scale` is metres per depth unit (0.001 for millimetres); depth is rescaled to
//! millimetres. Frames are paired by position in the sorted lists, so the two folders must hold
//! the same number of frames.

use std::path::{Path, PathBuf};

use image::{DynamicImage, ImageBuffer, Luma};
use serde::Deserialize;
use watchlearn_data::{EpisodeWriter, FrameRecord, PoseRecord};
use watchlearn_geometry::CameraIntrinsics;

use crate::{InteropError, invalid};

/// The intrinsics file, OpenCV pixel convention.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FolderIntrinsics {
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    pub width: u32,
    pub height: u32,
    /// Metres per depth unit.
    pub depth_scale: f64,
}

impl FolderIntrinsics {
    /// Reads `intrinsics.json` (or `.yaml` / `.yml`) and checks that it describes a camera.
    pub fn read(path: &Path) -> Result<Self, InteropError> {
        let text = std::fs::read_to_string(path).map_err(|e| invalid(path, e.to_string()))?;
        let yaml = matches!(
            path.extension().and_then(|e| e.to_str()),
            Some("yaml" | "yml")
        );
        let parsed: Self = if yaml {
            serde_norway::from_str(&text).map_err(|e| invalid(path, one_line(&e.to_string())))?
        } else {
            serde_json::from_str(&text).map_err(|e| invalid(path, e.to_string()))?
        };
        parsed
            .pinhole()
            .validate()
            .map_err(|e| invalid(path, e.to_string()))?;
        if !(parsed.depth_scale.is_finite() && parsed.depth_scale > 0.0 && parsed.depth_scale < 1.0)
        {
            return Err(invalid(
                path,
                format!(
                    "depth_scale {} is not metres per depth unit (0 < s < 1; 0.001 for millimetres)",
                    parsed.depth_scale
                ),
            ));
        }
        Ok(parsed)
    }

    /// As watchlearn intrinsics (pixel centres at +0.5).
    pub fn pinhole(&self) -> CameraIntrinsics {
        CameraIntrinsics {
            fx: self.fx,
            fy: self.fy,
            cx: self.cx + 0.5,
            cy: self.cy + 0.5,
            width: self.width,
            height: self.height,
        }
    }
}

fn one_line(s: &str) -> String {
    s.split_whitespace().collect::<Vec<_>>().join(" ")
}

#[derive(Debug, Clone)]
pub struct FolderImportOptions {
    pub camera: String,
    pub task: String,
    pub embodiment: String,
    pub fps: f64,
    /// The camera's pose in the robot/world frame, when known (identity otherwise).
    pub camera_to_world: Option<PoseRecord>,
}

impl Default for FolderImportOptions {
    fn default() -> Self {
        Self {
            camera: "camera".into(),
            task: "unknown".into(),
            embodiment: "human".into(),
            fps: 20.0,
            camera_to_world: None,
        }
    }
}

fn sorted_files(dir: &Path, extensions: &[&str]) -> Result<Vec<PathBuf>, InteropError> {
    let entries = std::fs::read_dir(dir).map_err(|e| invalid(dir, e.to_string()))?;
    let mut files = Vec::new();
    for entry in entries {
        let path = entry.map_err(|e| invalid(dir, e.to_string()))?.path();
        let ext = path
            .extension()
            .and_then(|e| e.to_str())
            .map(str::to_ascii_lowercase);
        if path.is_file() && ext.is_some_and(|e| extensions.contains(&e.as_str())) {
            files.push(path);
        }
    }
    files.sort();
    Ok(files)
}

fn find_intrinsics(dir: &Path) -> Result<PathBuf, InteropError> {
    ["intrinsics.json", "intrinsics.yaml", "intrinsics.yml"]
        .iter()
        .map(|name| dir.join(name))
        .find(|p| p.is_file())
        .ok_or_else(|| {
            invalid(
                dir,
                "no intrinsics.json, intrinsics.yaml or intrinsics.yml (fx, fy, cx, cy, width, height, depth_scale)",
            )
        })
}

/// Imports the folder `dir` into a new episode at `out` (nothing appears there on failure).
pub fn import_folder(
    dir: &Path,
    out: &Path,
    options: &FolderImportOptions,
    progress: &mut dyn FnMut(usize, usize),
) -> Result<PathBuf, InteropError> {
    if !(options.fps.is_finite() && options.fps > 0.0) {
        return Err(invalid(
            dir,
            format!("fps {} must be positive", options.fps),
        ));
    }
    let intrinsics_path = find_intrinsics(dir)?;
    let intrinsics = FolderIntrinsics::read(&intrinsics_path)?;
    let rgb_dir = dir.join("rgb");
    let depth_dir = dir.join("depth");
    let rgb_files = sorted_files(&rgb_dir, &["png", "jpg", "jpeg"])?;
    let depth_files = sorted_files(&depth_dir, &["png"])?;
    if rgb_files.is_empty() {
        return Err(invalid(&rgb_dir, "no PNG or JPEG frames"));
    }
    if rgb_files.len() != depth_files.len() {
        return Err(invalid(
            dir,
            format!(
                "{} colour frames in rgb/ but {} depth frames in depth/",
                rgb_files.len(),
                depth_files.len()
            ),
        ));
    }
    let (w, h) = (intrinsics.width, intrinsics.height);
    let mut writer = EpisodeWriter::create(out)?;
    for (i, (rgb_path, depth_path)) in rgb_files.iter().zip(&depth_files).enumerate() {
        let rgb = image::open(rgb_path).map_err(|e| invalid(rgb_path, e.to_string()))?;
        if rgb.color().channel_count() < 3 {
            return Err(invalid(
                rgb_path,
                format!("colour frame is {:?}, not RGB", rgb.color()),
            ));
        }
        let rgb = rgb.to_rgb8();
        let depth = match image::open(depth_path).map_err(|e| invalid(depth_path, e.to_string()))? {
            DynamicImage::ImageLuma16(d) => d,
            other => {
                return Err(invalid(
                    depth_path,
                    format!(
                        "depth must be a 16-bit greyscale PNG, found {:?}",
                        other.color()
                    ),
                ));
            }
        };
        for (path, size) in [
            (rgb_path, rgb.dimensions()),
            (depth_path, depth.dimensions()),
        ] {
            if size != (w, h) {
                return Err(invalid(
                    path,
                    format!(
                        "{}×{} frame, {} says {w}×{h}",
                        size.0,
                        size.1,
                        intrinsics_path.display()
                    ),
                ));
            }
        }
        let depth_mm: ImageBuffer<Luma<u16>, Vec<u16>> = if intrinsics.depth_scale == 0.001 {
            depth
        } else {
            let k = intrinsics.depth_scale * 1000.0;
            ImageBuffer::from_fn(w, h, |x, y| {
                let mm = (f64::from(depth.get_pixel(x, y)[0]) * k).round();
                Luma([if mm > f64::from(u16::MAX) {
                    0
                } else {
                    mm as u16
                }])
            })
        };
        writer.write_images(&options.camera, &rgb, &depth_mm, None)?;
        writer.push_frame(FrameRecord {
            time_s: i as f64 / options.fps,
            ..FrameRecord::default()
        })?;
        progress(i + 1, rgb_files.len());
    }
    let file_names = |files: &[PathBuf]| -> Vec<String> {
        files
            .iter()
            .map(|p| {
                p.file_name()
                    .unwrap_or_default()
                    .to_string_lossy()
                    .into_owned()
            })
            .collect()
    };
    let meta = crate::recording_meta(
        &options.camera,
        &options.task,
        &options.embodiment,
        options.camera_to_world,
        intrinsics.pinhole(),
        options.fps,
        serde_json::json!({
            "import": {
                "from": "image_folder",
                "folder": dir.display().to_string(),
                "intrinsics_file": intrinsics_path.display().to_string(),
                "depth_scale_m": intrinsics.depth_scale,
                "rgb_files": file_names(&rgb_files),
                "depth_files": file_names(&depth_files),
            }
        }),
    );
    Ok(writer.finish(meta)?)
}
