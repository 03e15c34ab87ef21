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

/// `watchlearn export lerobot`: episodes as a LeRobotDataset v3.0.
pub fn lerobot(
    demos: &[PathBuf],
    out: &Path,
    cameras: Vec<String>,
    images: super::policy::ImageSource,
    actions: super::policy::ActionSource,
    action_camera: String,
    quiet: bool,
) -> anyhow::Result<()> {
    use watchlearn_interop::lerobot::{
        ActionStream, ImageStream, LeRobotExportOptions, export_lerobot,
    };
    let episodes = super::policy::episode_dirs(demos)?;
    let options = LeRobotExportOptions {
        cameras,
        images: match images {
            super::policy::ImageSource::Rgb => ImageStream::Rgb,
            super::policy::ImageSource::Translated => ImageStream::Translated,
            super::policy::ImageSource::TranslatedAndRgb => {
                anyhow::bail!("export lerobot: --images takes one stream (rgb or translated)")
            }
        },
        actions: match actions {
            super::policy::ActionSource::Truth => ActionStream::Recorded,
            super::policy::ActionSource::Keypoints => ActionStream::Tracked {
                camera: action_camera,
            },
        },
        ..LeRobotExportOptions::default()
    };
    let bar = crate::progress::bar(episodes.len() as u64, "export", quiet);
    let report = export_lerobot(&episodes, out, &options, &mut |done, _| {
        bar.set_position(done as u64)
    })?;
    bar.finish_and_clear();
    crate::output::println(&format!(
        "{}: LeRobotDataset v3.0, {} episodes, {} frames in {} data file(s); features: {}",
        out.display(),
        report.episodes,
        report.frames,
        report.data_files,
        report.features.join(", ")
    ))
}
