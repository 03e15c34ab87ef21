//! `watchlearn export …`: data in the field's standard formats.

use std::path::{Path, PathBuf};

use anyhow::{Context, bail};

/// `watchlearn export coco`: the labelled images of `data` as one COCO keypoint file.
pub fn coco(data: &[PathBuf], out: &Path) -> anyhow::Result<()> {
    let mut images = Vec::new();
    for path in data {
        images.extend(super::keypoints::labelled_items(path)?);
    }
    if let Some(first) = images.first()
        && let Some(other) = images
            .iter()
            .find(|i| i.keypoint_names != first.keypoint_names)
    {
        bail!(
            "{}: keypoints {:?}, but {} has {:?}; one COCO category needs one set",
            other.rgb.display(),
            other.keypoint_names,
            first.rgb.display(),
            first.keypoint_names
        );
    }
    let sizes = images
        .iter()
        .map(|i| {
            image::image_dimensions(&i.rgb)
                .with_context(|| format!("cannot read image {}", i.rgb.display()))
        })
        .collect::<anyhow::Result<Vec<_>>>()?;
    let json_dir = std::path::absolute(out.parent().unwrap_or(Path::new(".")))
        .with_context(|| format!("cannot resolve {}", out.display()))?;
    let absolute: Vec<_> = images
        .into_iter()
        .map(|mut i| {
            i.rgb = std::path::absolute(&i.rgb).unwrap_or(i.rgb);
            i
        })
        .collect();
    let coco = watchlearn_data::to_coco_keypoints(&absolute, &sizes, &json_dir);
    watchlearn_data::write_coco_keypoints(&coco, out)?;
    crate::output::println(&format!(
        "{} images, keypoints {:?}, written to {}",
        coco.images.len(),
        coco.categories[0].keypoints,
        out.display()
    ))
}
