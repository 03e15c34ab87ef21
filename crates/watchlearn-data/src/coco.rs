//! Keypoint labels in the COCO keypoint format (`images`, `annotations` with `keypoints` as
//! x, y, v triples, `categories` with keypoint `names` and `skeleton`), read and written.
//!
//! Coordinates: COCO labels pixel *indices* (the centre of the top-left pixel is 0, 0), while
//! watchlearn uses continuous image coordinates (that centre is 0.5, 0.5), so 0.5 is added on
//! reading and taken off on writing. Visibility: v = 2 labelled and visible, 1 labelled but
//! hidden, 0 not labelled (x = y = 0).

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::episode::DataError;
use crate::labelled::{LabelledImage, LabelledKeypoint};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CocoImage {
    pub id: u64,
    pub file_name: String,
    pub width: u32,
    pub height: u32,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CocoAnnotation {
    pub id: u64,
    pub image_id: u64,
    pub category_id: u64,
    /// x, y, v per keypoint (none in a segmentation-only file).
    #[serde(default)]
    pub keypoints: Vec<f64>,
    #[serde(default)]
    pub num_keypoints: usize,
    #[serde(default)]
    pub bbox: Vec<f64>,
    #[serde(default)]
    pub area: f64,
    #[serde(default)]
    pub iscrowd: u8,
    /// The instance's mask: polygons or run-length encoded (`crate::coco_mask`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub segmentation: Option<crate::coco_mask::CocoSegmentation>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CocoCategory {
    pub id: u64,
    pub name: String,
    #[serde(default)]
    pub supercategory: String,
    #[serde(default)]
    pub keypoints: Vec<String>,
    /// Pairs of 1-based keypoint indices.
    #[serde(default)]
    pub skeleton: Vec<[usize; 2]>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CocoKeypoints {
    pub images: Vec<CocoImage>,
    pub annotations: Vec<CocoAnnotation>,
    pub categories: Vec<CocoCategory>,
}

fn format_err(path: &Path, reason: impl Into<String>) -> DataError {
    DataError::Format {
        path: path.to_path_buf(),
        reason: reason.into(),
    }
}

/// A COCO document as it is on disk (keypoints, masks or both), errors naming the file.
pub(crate) fn read_coco_file(path: &Path) -> Result<CocoKeypoints, DataError> {
    let text = std::fs::read_to_string(path).map_err(|cause| DataError::Io {
        path: path.to_path_buf(),
        cause,
    })?;
    serde_json::from_str(&text).map_err(|cause| DataError::Json {
        path: path.to_path_buf(),
        line: cause.line(),
        cause,
    })
}

/// Reads a COCO keypoint file; image paths are taken relative to the file's folder (absolute
/// ones as they are) and must exist. An image with several annotations (several hands) gives
/// the one with the most labelled keypoints, since the model tracks one hand; images without
/// any annotation are skipped.
pub fn read_coco_keypoints(path: &Path) -> Result<Vec<LabelledImage>, DataError> {
    let coco = read_coco_file(path)?;
    let root = path.parent().unwrap_or(Path::new("."));
    let categories: HashMap<u64, &CocoCategory> =
        coco.categories.iter().map(|c| (c.id, c)).collect();
    let mut best: HashMap<u64, (&CocoAnnotation, usize)> = HashMap::new();
    for a in &coco.annotations {
        let Some(category) = categories.get(&a.category_id) else {
            return Err(format_err(
                path,
                format!("annotation {}: unknown category {}", a.id, a.category_id),
            ));
        };
        if category.keypoints.is_empty() {
            return Err(format_err(
                path,
                format!(
                    "category {:?} has no keypoints (masks only? `segment train` reads those)",
                    category.name
                ),
            ));
        }
        if a.keypoints.len() != 3 * category.keypoints.len() {
            return Err(format_err(
                path,
                format!(
                    "annotation {}: {} keypoint values, category {:?} has {} keypoints (x, y, v each)",
                    a.id,
                    a.keypoints.len(),
                    category.name,
                    category.keypoints.len()
                ),
            ));
        }
        let labelled = a.keypoints.chunks(3).filter(|k| k[2] > 0.0).count();
        match best.get(&a.image_id) {
            Some(&(_, n)) if n >= labelled => {}
            _ => {
                best.insert(a.image_id, (a, labelled));
            }
        }
    }
    let mut images = Vec::new();
    for image in &coco.images {
        let Some(&(annotation, _)) = best.get(&image.id) else {
            continue;
        };
        let category = categories[&annotation.category_id];
        let file = root.join(&image.file_name);
        if !file.is_file() {
            return Err(format_err(
                &file,
                format!("missing (image {} of {})", image.id, path.display()),
            ));
        }
        let keypoints = annotation
            .keypoints
            .chunks(3)
            .map(|k| {
                let labelled = k[2] > 0.0;
                LabelledKeypoint {
                    uv: if labelled {
                        [k[0] + 0.5, k[1] + 0.5]
                    } else {
                        [f64::NAN, f64::NAN]
                    },
                    depth_m: 0.0,
                    visible: k[2] >= 2.0,
                }
            })
            .collect();
        images.push(LabelledImage {
            rgb: file,
            depth: None,
            mask: None,
            plate: None,
            plate_mask: None,
            camera: String::new(),
            group: format!("{}#image{}", path.display(), image.id),
            keypoint_names: category.keypoints.clone(),
            keypoints,
            hand_box: (annotation.bbox.len() == 4
                && annotation.bbox[2] > 0.0
                && annotation.bbox[3] > 0.0)
                .then(|| {
                    [
                        annotation.bbox[0],
                        annotation.bbox[1],
                        annotation.bbox[2],
                        annotation.bbox[3],
                    ]
                }),
        });
    }
    if images.is_empty() {
        return Err(format_err(path, "no annotated images"));
    }
    Ok(images)
}

/// Path of `file` relative to `base` when it lies below it, else `file` itself.
fn relative_to(file: &Path, base: &Path) -> String {
    file.strip_prefix(base)
        .map(Path::to_path_buf)
        .unwrap_or_else(|_| file.to_path_buf())
        .to_string_lossy()
        .into_owned()
}

/// What [`check_coco_keypoints`] counted in a file it found sound.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CocoCheck {
    pub images: usize,
    pub annotations: usize,
    /// Keypoints labelled and visible (v = 2), labelled but hidden (v = 1).
    pub visible: usize,
    pub hidden: usize,
}

/// Checks a COCO keypoint file through: every annotation's image and category exist, its
/// keypoints are x, y, v triples for the category's names with v in {0, 1, 2} and labelled
/// ones inside the image, `num_keypoints` counts them; every image file exists with the size
/// the file gives. The first problem is the error, naming the file and the entry.
pub fn check_coco_keypoints(path: &Path) -> Result<CocoCheck, DataError> {
    let coco = read_coco_file(path)?;
    let root = path.parent().unwrap_or(Path::new("."));
    let mut images: HashMap<u64, &CocoImage> = HashMap::new();
    for image in &coco.images {
        if images.insert(image.id, image).is_some() {
            return Err(format_err(path, format!("image id {} twice", image.id)));
        }
        let file = root.join(&image.file_name);
        let (w, h) = image::image_dimensions(&file).map_err(|e| {
            format_err(path, format!("image {}: {}: {e}", image.id, file.display()))
        })?;
        if (w, h) != (image.width, image.height) {
            return Err(format_err(
                path,
                format!(
                    "image {}: {} is {w}×{h}, the file says {}×{}",
                    image.id, image.file_name, image.width, image.height
                ),
            ));
        }
    }
    let categories: HashMap<u64, &CocoCategory> =
        coco.categories.iter().map(|c| (c.id, c)).collect();
    let (mut visible, mut hidden) = (0, 0);
    for a in &coco.annotations {
        let bad = |reason: String| Err(format_err(path, format!("annotation {}: {reason}", a.id)));
        let Some(category) = categories.get(&a.category_id) else {
            return bad(format!("unknown category {}", a.category_id));
        };
        let Some(image) = images.get(&a.image_id) else {
            return bad(format!("unknown image {}", a.image_id));
        };
        if category.keypoints.is_empty() {
            return bad(format!("category {} names no keypoints", category.name));
        }
        if a.keypoints.len() != 3 * category.keypoints.len() {
            return bad(format!(
                "{} keypoint values, expected {} (x, y, v for {})",
                a.keypoints.len(),
                3 * category.keypoints.len(),
                category.keypoints.join(", ")
            ));
        }
        let mut labelled = 0;
        for (name, xyv) in category.keypoints.iter().zip(a.keypoints.chunks(3)) {
            let (x, y, v) = (xyv[0], xyv[1], xyv[2]);
            if ![0.0, 1.0, 2.0].contains(&v) {
                return bad(format!("{name}: visibility {v}, expected 0, 1 or 2"));
            }
            if v == 0.0 {
                continue;
            }
            // Pixel indices: the last pixel's centre is width − 1; its edge is allowed.
            let inside = x.is_finite()
                && y.is_finite()
                && (-0.5..=f64::from(image.width) - 0.5).contains(&x)
                && (-0.5..=f64::from(image.height) - 0.5).contains(&y);
            if !inside {
                return bad(format!(
                    "{name} at ({x}, {y}) is outside its {}×{} image",
                    image.width, image.height
                ));
            }
            labelled += 1;
            if v == 2.0 {
                visible += 1;
            } else {
                hidden += 1;
            }
        }
        if a.num_keypoints != labelled {
            return bad(format!(
                "num_keypoints {} but {labelled} labelled",
                a.num_keypoints
            ));
        }
    }
    Ok(CocoCheck {
        images: coco.images.len(),
        annotations: coco.annotations.len(),
        visible,
        hidden,
    })
}

/// Converts labelled images to one COCO keypoint document with a single category `hand`
/// (`skeleton`: the first keypoint, the wrist, joined to each other one). Image paths are made
/// relative to `json_dir`, where the document will be written.
pub fn to_coco_keypoints(
    images: &[LabelledImage],
    sizes: &[(u32, u32)],
    json_dir: &Path,
) -> CocoKeypoints {
    let names = images
        .first()
        .map(|i| i.keypoint_names.clone())
        .unwrap_or_default();
    let mut coco = CocoKeypoints {
        images: Vec::new(),
        annotations: Vec::new(),
        categories: vec![CocoCategory {
            id: 1,
            name: "hand".into(),
            supercategory: "person".into(),
            skeleton: (2..=names.len()).map(|j| [1, j]).collect(),
            keypoints: names,
        }],
    };
    for (i, (image, &(width, height))) in images.iter().zip(sizes).enumerate() {
        let id = i as u64 + 1;
        coco.images.push(CocoImage {
            id,
            file_name: relative_to(&image.rgb, json_dir),
            width,
            height,
        });
        let mut keypoints = Vec::with_capacity(3 * image.keypoints.len());
        let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
        let mut labelled = 0;
        for k in &image.keypoints {
            if k.uv.iter().all(|v| v.is_finite()) {
                let (x, y) = (k.uv[0] - 0.5, k.uv[1] - 0.5);
                keypoints.extend([x, y, if k.visible { 2.0 } else { 1.0 }]);
                lo = [lo[0].min(x), lo[1].min(y)];
                hi = [hi[0].max(x), hi[1].max(y)];
                labelled += 1;
            } else {
                keypoints.extend([0.0, 0.0, 0.0]);
            }
        }
        let bbox = if labelled > 0 {
            vec![lo[0], lo[1], hi[0] - lo[0], hi[1] - lo[1]]
        } else {
            vec![0.0; 4]
        };
        coco.annotations.push(CocoAnnotation {
            id,
            image_id: id,
            category_id: 1,
            keypoints,
            num_keypoints: labelled,
            area: bbox[2] * bbox[3],
            bbox,
            iscrowd: 0,
            segmentation: None,
        });
    }
    coco
}

/// Writes `coco` to `path` atomically (a temporary file renamed into place).
pub fn write_coco_keypoints(coco: &CocoKeypoints, path: &Path) -> Result<(), DataError> {
    let text = serde_json::to_string(coco).map_err(|cause| format_err(path, cause.to_string()))?;
    let temp: PathBuf = path.with_extension("json.partial");
    std::fs::write(&temp, text)
        .and_then(|()| std::fs::rename(&temp, path))
        .map_err(|cause| DataError::Io {
            path: path.to_path_buf(),
            cause,
        })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn image(dir: &Path, name: &str, uv: [[f64; 2]; 3], visible: [bool; 3]) -> LabelledImage {
        let rgb = dir.join("rgb").join(name);
        std::fs::create_dir_all(rgb.parent().unwrap()).unwrap();
        std::fs::write(&rgb, b"not read here").unwrap();
        LabelledImage {
            rgb,
            depth: None,
            mask: None,
            plate: None,
            plate_mask: None,
            camera: "side".into(),
            group: name.into(),
            keypoint_names: vec!["wrist".into(), "thumb_tip".into(), "index_tip".into()],
            keypoints: uv
                .iter()
                .zip(visible)
                .map(|(&uv, visible)| LabelledKeypoint {
                    uv,
                    depth_m: 0.0,
                    visible,
                })
                .collect(),
            hand_box: None,
        }
    }

    #[test]
    fn round_trip_keeps_positions_visibility_and_names() {
        let dir = tempfile::tempdir().unwrap();
        let images = vec![
            image(
                dir.path(),
                "a.png",
                [[10.25, 20.5], [30.0, 5.75], [f64::NAN, f64::NAN]],
                [true, false, false],
            ),
            image(
                dir.path(),
                "b.png",
                [[1.0, 2.0], [3.0, 4.0], [5.0, 6.0]],
                [true, true, true],
            ),
        ];
        let coco = to_coco_keypoints(&images, &[(64, 64), (64, 64)], dir.path());
        assert_eq!(coco.images[0].file_name, "rgb/a.png");
        assert_eq!(coco.categories[0].skeleton, vec![[1, 2], [1, 3]]);
        // COCO's pixel-index convention on disk.
        assert_eq!(
            coco.annotations[0].keypoints,
            vec![9.75, 20.0, 2.0, 29.5, 5.25, 1.0, 0.0, 0.0, 0.0]
        );
        let path = dir.path().join("labels.coco.json");
        write_coco_keypoints(&coco, &path).unwrap();
        let back = read_coco_keypoints(&path).unwrap();
        assert_eq!(back.len(), 2);
        for (a, b) in images.iter().zip(&back) {
            assert_eq!(a.rgb, b.rgb);
            assert_eq!(a.keypoint_names, b.keypoint_names);
            for (ka, kb) in a.keypoints.iter().zip(&b.keypoints) {
                assert_eq!(ka.visible, kb.visible);
                for (x, y) in ka.uv.iter().zip(kb.uv) {
                    assert!(x == &y || (x.is_nan() && y.is_nan()), "{x} vs {y}");
                }
            }
        }
    }

    #[test]
    fn bad_files_name_the_problem() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("c.json");
        std::fs::write(&path, "{\"images\": [").unwrap();
        let err = read_coco_keypoints(&path).unwrap_err().to_string();
        assert!(err.contains("c.json"), "{err}");
        std::fs::write(
            &path,
            r#"{"images":[{"id":1,"file_name":"x.png","width":4,"height":4}],
                "annotations":[{"id":1,"image_id":1,"category_id":1,"keypoints":[1,2,2]}],
                "categories":[{"id":1,"name":"hand","keypoints":["wrist","thumb_tip"]}]}"#,
        )
        .unwrap();
        let err = read_coco_keypoints(&path).unwrap_err().to_string();
        assert!(err.contains("3 keypoint values"), "{err}");
        std::fs::write(
            &path,
            r#"{"images":[{"id":1,"file_name":"x.png","width":4,"height":4}],
                "annotations":[{"id":1,"image_id":1,"category_id":1,"keypoints":[1,2,2]}],
                "categories":[{"id":1,"name":"hand","keypoints":["wrist"]}]}"#,
        )
        .unwrap();
        let err = read_coco_keypoints(&path).unwrap_err().to_string();
        assert!(err.contains("x.png") && err.contains("missing"), "{err}");
    }

    #[test]
    fn a_checked_file_is_counted_and_a_bad_one_named() {
        let dir = tempfile::tempdir().unwrap();
        let mut first = image(
            dir.path(),
            "a.png",
            [[3.0, 4.0], [5.0, 6.0], [7.0, 8.0]],
            [true, false, true],
        );
        image::RgbImage::new(16, 12).save(&first.rgb).unwrap();
        let coco = to_coco_keypoints(std::slice::from_ref(&first), &[(16, 12)], dir.path());
        let path = dir.path().join("labels.json");
        write_coco_keypoints(&coco, &path).unwrap();
        assert_eq!(
            check_coco_keypoints(&path).unwrap(),
            CocoCheck {
                images: 1,
                annotations: 1,
                visible: 2,
                hidden: 1
            }
        );
        // The file says another size than the image has.
        let wrong = to_coco_keypoints(std::slice::from_ref(&first), &[(20, 12)], dir.path());
        write_coco_keypoints(&wrong, &path).unwrap();
        let e = check_coco_keypoints(&path).unwrap_err().to_string();
        assert!(e.contains("a.png is 16×12, the file says 20×12"), "{e}");
        // A label outside its image.
        first.keypoints[2].uv = [30.0, 8.0];
        let outside = to_coco_keypoints(std::slice::from_ref(&first), &[(16, 12)], dir.path());
        write_coco_keypoints(&outside, &path).unwrap();
        let e = check_coco_keypoints(&path).unwrap_err().to_string();
        assert!(
            e.contains("annotation 1: index_tip at (29.5, 7.5) is outside its 16×12 image"),
            "{e}"
        );
    }
}
