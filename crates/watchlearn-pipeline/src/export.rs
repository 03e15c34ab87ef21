//! `watchlearn export …`: data in the field's standard formats.

use std::path::{Path, PathBuf};

use anyhow::{Context, bail};

use crate::progress::Progress;

/// `watchlearn export coco`: the labelled images of `data` as one COCO keypoint file.
pub fn coco(data: &[PathBuf], out: &Path) -> anyhow::Result<String> {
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
    Ok(format!(
        "{} images, keypoints {:?}, written to {}",
        coco.images.len(),
        coco.categories[0].keypoints,
        out.display()
    ))
}

/// What [`lerobot`] wrote.
#[derive(Debug, Clone)]
pub struct LerobotExported {
    pub out: PathBuf,
    pub report: watchlearn_interop::lerobot::LeRobotExportReport,
}

impl std::fmt::Display for LerobotExported {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let r = &self.report;
        write!(
            f,
            "{}: LeRobotDataset v3.0, {} episodes, {} frames in {} data file(s); features: {}",
            self.out.display(),
            r.episodes,
            r.frames,
            r.data_files,
            r.features.join(", ")
        )
    }
}

/// Episodes as a LeRobotDataset v3.0 at `out`.
pub fn lerobot(
    demos: &[PathBuf],
    out: &Path,
    options: &watchlearn_interop::lerobot::LeRobotExportOptions,
    progress: &dyn Progress,
) -> anyhow::Result<LerobotExported> {
    let episodes = super::policy::episode_dirs(demos)?;
    let bar = progress.bar(episodes.len() as u64, "export");
    let report =
        watchlearn_interop::lerobot::export_lerobot(&episodes, out, options, &mut |done, _| {
            bar.set_position(done as u64)
        });
    bar.finish();
    Ok(LerobotExported {
        out: out.to_path_buf(),
        report: report?,
    })
}
