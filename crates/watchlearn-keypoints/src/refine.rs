//! Crop-and-refine: the coarse model finds the hand in the camera's image; a second model of the
//! same kind locates the keypoints again in a crop of the full-resolution frame centred there.
//! At 64² a pixel of the coarse image spans ~8 mm at the hand, which limits both the keypoints'
//! precision and the depth read at thin fingertips; the crop sees the hand at the full frame's
//! scale (3× at the quick profile's 192² twins), so the refined pixel is that much finer.
//!
//! Owns the crop geometry (training crops from labelled images, a frame's crop from the coarse
//! detections) and the `[keypoints.refine]` config. Must not read files: the CLI loads the
//! frames and the two models.

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};
use tch::{Kind, Tensor};

use crate::train::{LabelledSet, TrainConfig};

/// The `[keypoints.refine]` config.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RefineConfig {
    /// `watchlearn run` trains a refine model and tracks with it (demonstrations are then
    /// recorded with full-resolution twins of their cameras).
    pub enabled: bool,
    /// Side of the full-resolution frame, pixels (the simulator's `cameras.full_size`).
    pub full_size: u32,
    /// Side of the crop, full-resolution pixels: the refine model's input (a multiple of 32).
    pub crop_px: i64,
    /// Training crops are centred within ± this of the labelled keypoints' centroid
    /// (full-resolution pixels), as the coarse detections scatter around the hand.
    pub jitter_px: f64,
    /// Training crops drawn from each labelled image.
    pub crops_per_image: usize,
    /// Labelled full-resolution images `watchlearn run` renders for the refine model.
    pub images: usize,
    /// Training of the refine model (it starts from the run's coarse model).
    pub train: TrainConfig,
}

impl Default for RefineConfig {
    fn default() -> Self {
        Self {
            enabled: false,
            full_size: 192,
            crop_px: 64,
            jitter_px: 8.0,
            crops_per_image: 4,
            images: 150,
            train: TrainConfig::default(),
        }
    }
}

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum RefineConfigError {
    #[error(
        "keypoints.refine.crop_px = {0}: must be a positive multiple of 32 (the backbone's stride)"
    )]
    Crop(i64),
    #[error("keypoints.refine.crop_px = {crop} is larger than full_size = {full}")]
    CropLargerThanFrame { crop: i64, full: u32 },
    #[error("keypoints.refine.crops_per_image must be at least 1")]
    NoCrops,
}

impl RefineConfig {
    pub fn validate(&self) -> Result<(), RefineConfigError> {
        if self.crop_px <= 0 || self.crop_px % 32 != 0 {
            return Err(RefineConfigError::Crop(self.crop_px));
        }
        if self.crop_px > i64::from(self.full_size) {
            return Err(RefineConfigError::CropLargerThanFrame {
                crop: self.crop_px,
                full: self.full_size,
            });
        }
        if self.crops_per_image == 0 {
            return Err(RefineConfigError::NoCrops);
        }
        Ok(())
    }
}

/// What a refine model was trained on, recorded in its run so that tracking can check a frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RefineSpec {
    /// Crop side, pixels of the full-resolution frame.
    pub crop_px: i64,
    /// Width and height of the full-resolution frames it was trained on.
    pub frame_size: [i64; 2],
}

/// Top-left corner of the `crop`-sided square centred on `centre` (pixel coordinates, pixel
/// centres at +0.5), moved inside a `width`×`height` frame.
pub fn crop_origin(centre: [f64; 2], crop: i64, width: i64, height: i64) -> [i64; 2] {
    let corner = |c: f64, side: i64| {
        let lo = (c - crop as f64 / 2.0).round() as i64;
        lo.clamp(0, (side - crop).max(0))
    };
    [corner(centre[0], width), corner(centre[1], height)]
}

/// Where the coarse pass saw the hand: the mean of the confident keypoints' coordinates.
pub fn detection_centre(detections: &[([f64; 2], f64)], min_confidence: f64) -> Option<[f64; 2]> {
    let found: Vec<[f64; 2]> = detections
        .iter()
        .filter(|(uv, c)| *c >= min_confidence && uv.iter().all(|v| v.is_finite()))
        .map(|(uv, _)| *uv)
        .collect();
    (!found.is_empty()).then(|| {
        let n = found.len() as f64;
        [
            found.iter().map(|p| p[0]).sum::<f64>() / n,
            found.iter().map(|p| p[1]).sum::<f64>() / n,
        ]
    })
}

/// `crop`-sided windows of an N×C×H×W batch, one per image at its `origins` entry.
pub fn crop_images(images: &Tensor, origins: &[[i64; 2]], crop: i64) -> Tensor {
    let crops: Vec<Tensor> = origins
        .iter()
        .enumerate()
        .map(|(i, o)| {
            images
                .get(i as i64)
                .narrow(1, o[1], crop)
                .narrow(2, o[0], crop)
        })
        .collect();
    Tensor::stack(&crops, 0)
}

/// Training crops of labelled full-resolution images: `copies` per image that shows at least
/// one keypoint, each centred within ± `jitter_px` of the visible keypoints' centroid; the
/// coordinates move with the crop and a keypoint outside it is not visible. Returns the crops
/// and, per crop, the index of its source image (for a split that keeps an image's crops
/// together).
pub fn hand_crops(
    set: &LabelledSet,
    crop: i64,
    jitter_px: f64,
    copies: usize,
    seed: u64,
) -> (LabelledSet, Vec<usize>) {
    let size = set.images.size();
    let (height, width) = (size[2], size[3]);
    let uv = set.uv.to_kind(Kind::Double).to_device(tch::Device::Cpu);
    let visible = set
        .visible
        .to_kind(Kind::Double)
        .to_device(tch::Device::Cpu);
    let keypoints = uv.size()[1];
    let mut rng = StdRng::seed_from_u64(seed ^ 0xc20b_f1e5);
    let (mut origins, mut sources) = (Vec::new(), Vec::new());
    for i in 0..set.len() {
        let labelled: Vec<([f64; 2], f64)> = (0..keypoints)
            .map(|k| {
                (
                    [uv.double_value(&[i, k, 0]), uv.double_value(&[i, k, 1])],
                    visible.double_value(&[i, k]),
                )
            })
            .collect();
        let Some(centre) = detection_centre(&labelled, 0.5) else {
            continue;
        };
        for _ in 0..copies {
            let mut jitter = || {
                if jitter_px > 0.0 {
                    rng.random_range(-jitter_px..=jitter_px)
                } else {
                    0.0
                }
            };
            let c = [centre[0] + jitter(), centre[1] + jitter()];
            origins.push(crop_origin(c, crop, width, height));
            sources.push(i as usize);
        }
    }
    let device = set.images.device();
    let index = Tensor::from_slice(&sources.iter().map(|&s| s as i64).collect::<Vec<_>>())
        .to_device(device);
    let source = set.select(&index);
    let shift: Vec<f32> = origins
        .iter()
        .flat_map(|o| [o[0] as f32, o[1] as f32])
        .collect();
    let shift = Tensor::from_slice(&shift)
        .view([-1, 1, 2])
        .to_device(device)
        .to_kind(source.uv.kind());
    let moved = &source.uv - shift;
    let inside = moved
        .ge(0.0)
        .logical_and(&moved.lt(crop as f64))
        .all_dim(2, false)
        .to_kind(source.visible.kind());
    let crops = LabelledSet {
        images: crop_images(&source.images, &origins, crop),
        uv: moved,
        visible: &source.visible * inside,
        foreground: source
            .foreground
            .as_ref()
            .map(|f| crop_images(f, &origins, crop)),
    };
    (crops, sources)
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::Device;

    #[test]
    fn a_crop_centres_on_the_point_and_stays_inside_the_frame() {
        assert_eq!(crop_origin([96.0, 96.0], 64, 192, 192), [64, 64]);
        assert_eq!(crop_origin([10.0, 180.0], 64, 192, 192), [0, 128]);
        assert_eq!(crop_origin([500.0, -3.0], 64, 192, 160), [128, 0]);
    }

    #[test]
    fn the_centre_is_the_mean_of_the_confident_detections() {
        let d = [
            ([10.0, 20.0], 0.9),
            ([30.0, 40.0], 0.8),
            ([500.0, 500.0], 0.1),
        ];
        assert_eq!(detection_centre(&d, 0.5), Some([20.0, 30.0]));
        assert_eq!(detection_centre(&d, 0.95), None);
    }

    #[test]
    fn hand_crops_move_the_labels_with_the_pixels() {
        // One 96² image: a single bright pixel at each keypoint; every crop must show the
        // bright pixel where its moved label says.
        let (w, kps) = (96, [[40.5, 50.5], [47.5, 44.5], [20.5, 90.5]]);
        let image = Tensor::zeros([1, 3, w, w], (Kind::Float, Device::Cpu));
        for p in kps {
            let _ = image
                .get(0)
                .narrow(1, p[1] as i64, 1)
                .narrow(2, p[0] as i64, 1)
                .fill_(1.0);
        }
        let uv: Vec<f32> = kps
            .iter()
            .flat_map(|p| [p[0] as f32, p[1] as f32])
            .collect();
        let set = LabelledSet {
            images: image,
            uv: Tensor::from_slice(&uv).view([1, 3, 2]),
            visible: Tensor::from_slice(&[1.0f32, 1.0, 0.0]).view([1, 3]),
            foreground: None,
        };
        let (crops, sources) = hand_crops(&set, 32, 4.0, 5, 7);
        assert_eq!(sources, vec![0; 5]);
        assert_eq!(crops.images.size(), [5, 3, 32, 32]);
        for i in 0..5 {
            for k in 0..2 {
                let (u, v) = (
                    crops.uv.double_value(&[i, k, 0]),
                    crops.uv.double_value(&[i, k, 1]),
                );
                let inside = crops.visible.double_value(&[i, k]) > 0.5;
                assert_eq!(inside, (0.0..32.0).contains(&u) && (0.0..32.0).contains(&v));
                if inside {
                    let lit = crops.images.double_value(&[i, 0, v as i64, u as i64]);
                    assert_eq!(lit, 1.0, "crop {i} keypoint {k} at ({u}, {v})");
                }
            }
            // The unlabelled keypoint stays unlabelled wherever it falls.
            assert_eq!(crops.visible.double_value(&[i, 2]), 0.0);
        }
        let (again, _) = hand_crops(&set, 32, 4.0, 5, 7);
        assert!(again.uv.equal(&crops.uv), "seeded crops repeat");
    }

    #[test]
    fn refine_configs_are_checked() {
        let ok = RefineConfig::default();
        assert_eq!(ok.validate(), Ok(()));
        let bad = RefineConfig {
            crop_px: 48,
            ..ok.clone()
        };
        assert_eq!(bad.validate(), Err(RefineConfigError::Crop(48)));
        let bad = RefineConfig { crop_px: 256, ..ok };
        assert!(
            bad.validate()
                .unwrap_err()
                .to_string()
                .contains("full_size = 192")
        );
    }
}
