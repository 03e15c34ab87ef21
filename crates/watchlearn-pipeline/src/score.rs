//! `keypoints score`: a keypoint model's 2D error on labelled images of any size, per
//! keypoint in pixels and normalised by the hand's size (where the labels give its box).
//!
//! Two ways to show a model an image (`ScoreCrop`): the whole frame at the scale the model
//! learnt (what tracking does; a D435-like focal length is assumed for an image without
//! intrinsics), or top-down from the labelled hand box (the usual protocol for a landmark
//! model given boxes: a square window around the box, of the size at which the model learnt
//! a hand). Owns the protocol and the figures; the models are behind [`HandKeypoints`].
//! Must not print.

use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use image::RgbImage;
use serde::Serialize;
use tch::Tensor;
use watchlearn_data::LabelledImage;
use watchlearn_keypoints::KeypointModel;
use watchlearn_keypoints::scale::learnt_focal_px;

/// How a scored image is shown to the model.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum ScoreCrop {
    /// The whole image at the model's learnt scale (as tracking sees a frame).
    Frame,
    /// A square window around the labelled hand box (COCO `bbox`), the hand at the size the
    /// model learnt it.
    HandBox,
}

impl std::str::FromStr for ScoreCrop {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "frame" => Ok(Self::Frame),
            "hand-box" => Ok(Self::HandBox),
            _ => Err(format!("unknown crop '{s}' (expected frame or hand-box)")),
        }
    }
}

/// A window of an image: `side` pixels square from `origin` (may reach outside the image,
/// whose edge pixels are then repeated).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Window {
    pub origin: [f64; 2],
    pub side: f64,
}

impl Window {
    /// The square centred on `hand_box` (x, y, w, h) in which the hand spans `hand_fraction`
    /// of the side.
    pub fn around(hand_box: [f64; 4], hand_fraction: f64) -> Self {
        let side = hand_box[2].max(hand_box[3]) / hand_fraction;
        let centre = [
            hand_box[0] + hand_box[2] / 2.0,
            hand_box[1] + hand_box[3] / 2.0,
        ];
        Self {
            origin: [centre[0] - side / 2.0, centre[1] - side / 2.0],
            side,
        }
    }

    /// The window resampled to `input`² pixels as a 3×input×input tensor in [0, 1]: each
    /// output pixel centre's bilinear sample (edge pixels repeated beyond the image), over a
    /// box filter when the window is more than twice the output's resolution.
    pub fn sample(&self, image: &RgbImage, input: u32) -> Tensor {
        let (w, h) = image.dimensions();
        // Integer window with a margin, padded by repetition, then resized exactly: a crop at
        // whole pixels keeps the mapping exact (u = origin + u' · side / input).
        let x0 = self.origin[0].floor() as i64;
        let y0 = self.origin[1].floor() as i64;
        let side = self.side.round().max(1.0) as i64;
        let frame = crate::images::rgb_tensor(image).unsqueeze(0);
        let pad = [
            (-x0).max(0),
            (x0 + side - i64::from(w)).max(0),
            (-y0).max(0),
            (y0 + side - i64::from(h)).max(0),
        ];
        let padded = if pad.iter().any(|&p| p > 0) {
            frame.replication_pad2d(pad)
        } else {
            frame
        };
        let window = padded
            .narrow(3, x0 + pad[0], side)
            .narrow(2, y0 + pad[2], side);
        window
            .internal_upsample_bilinear2d_aa(
                [i64::from(input), i64::from(input)],
                false,
                None,
                None,
            )
            .clamp(0.0, 1.0)
            .squeeze_dim(0)
    }

    /// The whole-pixel window [`Window::sample`] reads.
    pub fn exact(&self) -> Self {
        Self {
            origin: [self.origin[0].floor(), self.origin[1].floor()],
            side: self.side.round().max(1.0),
        }
    }

    /// A point of the resampled window (`input` px), in the image's pixels.
    pub fn to_image(&self, uv: [f64; 2], input: u32) -> [f64; 2] {
        let e = self.exact();
        let s = e.side / f64::from(input);
        [e.origin[0] + uv[0] * s, e.origin[1] + uv[1] * s]
    }
}

/// One image's three keypoints as a model found them: image pixels (continuous, pixel
/// centres at +0.5) and a confidence in [0, 1].
pub type Found = [([f64; 2], f64); 3];

/// A model that finds the wrist, thumb tip and index tip in an image.
pub trait HandKeypoints {
    /// Each image's keypoints; `hand_box` per image where the crop is `HandBox`.
    fn find(
        &self,
        images: &[RgbImage],
        hand_box: &[Option<[f64; 4]>],
    ) -> anyhow::Result<Vec<Found>>;
    /// What it is and how it looks at an image, for the report.
    fn describe(&self) -> String;
}

/// The fraction of its input's side a hand's box spans in the simulator's images the heat-map
/// models learnt from: the hand (≈ 0.19 m from wrist to fingertips) 0.6–0.8 m from a camera
/// of 82 px focal length at 64², ≈ 20–26 px of 64.
pub const HEATMAP_HAND_FRACTION: f64 = 0.35;

/// The paper's heat-map model (a `keypoints train` run) as a [`HandKeypoints`].
#[derive(Debug)]
pub struct HeatmapKeypoints {
    model: KeypointModel,
    _weights: tch::nn::VarStore,
    /// Width, height of the images it learnt from.
    image_size: [i64; 2],
    crop: ScoreCrop,
    device: tch::Device,
}

impl HeatmapKeypoints {
    pub fn load(run: &Path, crop: ScoreCrop, device: tch::Device) -> anyhow::Result<Self> {
        let (weights, model, image_size) = crate::keypoints::load_model_and_size(run, device)?;
        Ok(Self {
            model,
            _weights: weights,
            image_size,
            crop,
            device,
        })
    }

    fn run(&self, input: &Tensor) -> Vec<Vec<([f64; 2], f64)>> {
        let (uv, conf) =
            watchlearn_keypoints::track::detect(&self.model, &input.to_device(self.device));
        watchlearn_keypoints::track::to_frames(&uv, &conf)
    }
}

impl HandKeypoints for HeatmapKeypoints {
    fn find(
        &self,
        images: &[RgbImage],
        hand_box: &[Option<[f64; 4]>],
    ) -> anyhow::Result<Vec<Found>> {
        let learnt = learnt_focal_px(self.image_size[1]);
        let mut out = Vec::with_capacity(images.len());
        for (image, hand_box) in images.iter().zip(hand_box) {
            let found = match (self.crop, hand_box) {
                (ScoreCrop::HandBox, Some(b)) => {
                    let input = self.image_size[1] as u32;
                    let window = Window::around(*b, HEATMAP_HAND_FRACTION);
                    let dets = self.run(&window.sample(image, input).unsqueeze(0));
                    dets[0]
                        .iter()
                        .map(|&(uv, c)| (window.to_image(uv, input), c))
                        .collect::<Vec<_>>()
                }
                (ScoreCrop::HandBox, None) => {
                    bail!("a hand-box score needs each image's hand box (a COCO bbox)")
                }
                (ScoreCrop::Frame, _) => {
                    // As tracking sees a frame, with its default settings.
                    let (w, h) = image.dimensions();
                    let assumed = watchlearn_geometry::CameraIntrinsics::d435(w, h).fy;
                    watchlearn_keypoints::track::detect_at_scale(
                        &self.model,
                        &crate::images::rgb_tensor(image).unsqueeze(0),
                        self.device,
                        assumed,
                        learnt,
                        &watchlearn_keypoints::track::TrackConfig::default(),
                    )
                    .remove(0)
                }
            };
            out.push(std::array::from_fn(|k| found[k]));
        }
        Ok(out)
    }

    fn describe(&self) -> String {
        match self.crop {
            ScoreCrop::Frame => format!(
                "heat-map model ({}×{} training images), each image whole at its learnt scale",
                self.image_size[0], self.image_size[1]
            ),
            ScoreCrop::HandBox => format!(
                "heat-map model ({}×{} training images), top-down: a window around the labelled hand box, the hand {:.0} % of its side",
                self.image_size[0],
                self.image_size[1],
                HEATMAP_HAND_FRACTION * 100.0
            ),
        }
    }
}

/// MediaPipe's hand landmark model (`keypoints-real`) as a [`HandKeypoints`]: top-down from
/// the hand box, or a search of the whole frame.
#[derive(Debug)]
pub struct LandmarkKeypoints {
    landmarker: watchlearn_keypoints::landmark::HandLandmarker,
    crop: ScoreCrop,
}

impl LandmarkKeypoints {
    pub fn load(onnx: &Path, crop: ScoreCrop, threads: usize) -> anyhow::Result<Self> {
        Ok(Self {
            landmarker: watchlearn_keypoints::landmark::HandLandmarker::load(onnx, threads)?,
            crop,
        })
    }
}

impl HandKeypoints for LandmarkKeypoints {
    fn find(
        &self,
        images: &[RgbImage],
        hand_box: &[Option<[f64; 4]>],
    ) -> anyhow::Result<Vec<Found>> {
        images
            .iter()
            .zip(hand_box)
            .map(|(image, hand_box)| {
                let found = match (self.crop, hand_box) {
                    (ScoreCrop::HandBox, Some(b)) => Some(self.landmarker.from_box(image, *b)?),
                    (ScoreCrop::HandBox, None) => {
                        bail!("a hand-box score needs each image's hand box (a COCO bbox)")
                    }
                    (ScoreCrop::Frame, _) => self.landmarker.search(image)?,
                };
                Ok(found.map_or([([f64::NAN; 2], 0.0); 3], |f| f.keypoints()))
            })
            .collect()
    }

    fn describe(&self) -> String {
        match self.crop {
            ScoreCrop::HandBox => format!(
                "hand landmark model (MediaPipe's, ONNX), top-down: a window {} × the labelled hand box at four orientations, the most present kept, then {} windows from its landmarks",
                watchlearn_keypoints::landmark::BOX_SCALE,
                watchlearn_keypoints::landmark::RECROPS
            ),
            ScoreCrop::Frame => {
                "hand landmark model (MediaPipe's, ONNX), each image searched whole for the hand"
                    .into()
            }
        }
    }
}

/// One keypoint's errors over the scored images.
#[derive(Debug, Clone, Serialize)]
pub struct ScoreErrors {
    /// Instances with a visible label.
    pub count: usize,
    /// Of those, the images where the model found no hand (an infinite error: outside every
    /// PCK radius, at the top of the median; left out of the means).
    pub missed: usize,
    /// Mean over the images where a hand was found.
    pub mean_px: f64,
    pub median_px: f64,
    pub p95_px: f64,
    /// Share within `pck_fraction` × the image's longer side.
    pub pck: f64,
    /// Mean of error ÷ max(box width, height), over the images with a hand box where a hand
    /// was found.
    pub mean_hand: Option<f64>,
    pub median_hand: Option<f64>,
    /// Share within 0.2 hand sizes.
    pub pck_hand: Option<f64>,
}

/// What `keypoints score` found.
#[derive(Debug, Clone, Serialize)]
pub struct KeypointScores {
    pub images: usize,
    /// Width, height of the first image (images may differ).
    pub size: [i64; 2],
    /// Whether every image had that size.
    pub one_size: bool,
    /// PCK's radius, pixels (of the first image's size).
    pub pck_px: f64,
    /// The hand-size fraction of `pck_hand`.
    pub pck_hand_fraction: f64,
    /// How the model saw the images.
    pub protocol: String,
    pub keypoints: Vec<(String, ScoreErrors)>,
}

/// The PCK radius in hand sizes (the and the hand-pose literature's 0.2).
pub const PCK_HAND_FRACTION: f64 = 0.2;

impl std::fmt::Display for KeypointScores {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(
            f,
            "{} images{}; PCK within {:.1} px{}; {}",
            self.images,
            if self.one_size {
                format!(" of {}×{}", self.size[0], self.size[1])
            } else {
                " of several sizes".into()
            },
            self.pck_px,
            if self.one_size {
                ""
            } else {
                " of the first image"
            },
            self.protocol
        )?;
        writeln!(
            f,
            "| keypoint | labelled | no hand found | 2D error px (mean / median / p95) | PCK | error ÷ hand size (mean / median) | PCK at {} hand |",
            self.pck_hand_fraction
        )?;
        writeln!(f, "|---|---|---|---|---|---|---|")?;
        let opt = |v: Option<f64>, digits: usize| {
            v.map_or_else(|| "–".to_string(), |v| format!("{v:.digits$}"))
        };
        for (name, e) in &self.keypoints {
            writeln!(
                f,
                "| {name} | {} | {} | {:.2} / {:.2} / {:.2} | {:.3} | {} / {} | {} |",
                e.count,
                e.missed,
                e.mean_px,
                e.median_px,
                e.p95_px,
                e.pck,
                opt(e.mean_hand, 3),
                opt(e.median_hand, 3),
                opt(e.pck_hand, 3)
            )?;
        }
        Ok(())
    }
}

/// Scores `model` on the labelled images of `data` (any sizes); `pck_fraction` of each
/// image's longer side is PCK's radius in pixels.
pub fn score(
    model: &dyn HandKeypoints,
    data: &[PathBuf],
    pck_fraction: f64,
) -> anyhow::Result<KeypointScores> {
    let mut items: Vec<LabelledImage> = Vec::new();
    for path in data {
        items.extend(crate::keypoints::labelled_items(path)?);
    }
    if items.is_empty() {
        bail!("no labelled images in {data:?}");
    }
    let names = watchlearn_sim::embodiment::KEYPOINT_NAMES;
    for item in &items {
        if item.keypoints.len() != names.len() {
            bail!(
                "{}: {} keypoints labelled, the model finds {} ({})",
                item.rgb.display(),
                item.keypoints.len(),
                names.len(),
                names.join(", ")
            );
        }
    }
    let mut px: Vec<Vec<f64>> = vec![Vec::new(); names.len()];
    let mut within: Vec<Vec<bool>> = vec![Vec::new(); names.len()];
    let mut hand: Vec<Vec<f64>> = vec![Vec::new(); names.len()];
    let mut sizes = Vec::new();
    const BATCH: usize = 16;
    for chunk in items.chunks(BATCH) {
        let images = chunk
            .iter()
            .map(|i| crate::images::load_image_rgb(&i.rgb))
            .collect::<anyhow::Result<Vec<_>>>()?;
        let boxes: Vec<Option<[f64; 4]>> = chunk.iter().map(|i| i.hand_box).collect();
        let found = model
            .find(&images, &boxes)
            .with_context(|| format!("{}", chunk[0].rgb.display()))?;
        for ((item, image), found) in chunk.iter().zip(&images).zip(&found) {
            let (w, h) = image.dimensions();
            sizes.push([i64::from(w), i64::from(h)]);
            let radius = pck_fraction * f64::from(w.max(h));
            for (k, label) in item.keypoints.iter().enumerate() {
                if !label.visible || !label.uv.iter().all(|v| v.is_finite()) {
                    continue;
                }
                let d = (found[k].0[0] - label.uv[0]).hypot(found[k].0[1] - label.uv[1]);
                let d = if d.is_finite() { d } else { f64::INFINITY };
                px[k].push(d);
                within[k].push(d <= radius);
                if let Some(b) = item.hand_box {
                    hand[k].push(d / b[2].max(b[3]));
                }
            }
        }
    }
    let first = sizes[0];
    let keypoints = names
        .iter()
        .enumerate()
        .map(|(k, name)| {
            let hand_figures = (!hand[k].is_empty()).then(|| {
                (
                    mean(&hand[k]),
                    quantile(&hand[k], 0.5),
                    share(&hand[k], |d| d <= PCK_HAND_FRACTION),
                )
            });
            (
                name.to_string(),
                ScoreErrors {
                    count: px[k].len(),
                    missed: px[k].iter().filter(|d| d.is_infinite()).count(),
                    mean_px: mean(&px[k]),
                    median_px: quantile(&px[k], 0.5),
                    p95_px: quantile(&px[k], 0.95),
                    pck: within[k].iter().filter(|&&b| b).count() as f64
                        / within[k].len().max(1) as f64,
                    mean_hand: hand_figures.map(|f| f.0),
                    median_hand: hand_figures.map(|f| f.1),
                    pck_hand: hand_figures.map(|f| f.2),
                },
            )
        })
        .collect();
    Ok(KeypointScores {
        images: items.len(),
        size: first,
        one_size: sizes.iter().all(|s| *s == first),
        pck_px: pck_fraction * first[0].max(first[1]) as f64,
        pck_hand_fraction: PCK_HAND_FRACTION,
        protocol: model.describe(),
        keypoints,
    })
}

/// The mean of the finite values (NaN when none).
fn mean(v: &[f64]) -> f64 {
    let finite: Vec<f64> = v.iter().copied().filter(|d| d.is_finite()).collect();
    if finite.is_empty() {
        f64::NAN
    } else {
        finite.iter().sum::<f64>() / finite.len() as f64
    }
}

/// The `q` quantile (nearest rank) of `v`, NaN when empty.
fn quantile(v: &[f64], q: f64) -> f64 {
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    if s.is_empty() {
        f64::NAN
    } else {
        s[((s.len() - 1) as f64 * q).round() as usize]
    }
}

fn share(v: &[f64], keep: impl Fn(f64) -> bool) -> f64 {
    v.iter().filter(|&&d| keep(d)).count() as f64 / v.len().max(1) as f64
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_hand_box_window_maps_its_pixels_back_exactly() {
        let window = Window::around([100.0, 50.0, 40.0, 20.0], 0.5);
        assert_eq!(window.side, 80.0);
        assert_eq!(window.origin, [80.0, 20.0]);
        // The window's centre is the box's centre.
        assert_eq!(window.to_image([112.0, 112.0], 224), [120.0, 60.0]);
    }

    #[test]
    fn a_window_past_the_image_edge_repeats_the_edge() {
        let mut image = RgbImage::new(20, 10);
        for (x, _, p) in image.enumerate_pixels_mut() {
            *p = image::Rgb([(x * 10) as u8, 0, 0]);
        }
        let window = Window {
            origin: [-10.0, -10.0],
            side: 40.0,
        };
        let t = window.sample(&image, 40);
        assert_eq!(t.size(), [3, 40, 40]);
        // Top-left of the window lies outside: it takes the image's first column's red (0).
        assert_eq!(t.double_value(&[0, 0, 0]), 0.0);
        // Column 10 + 5 of the window is the image's column 5: red 50 / 255.
        assert!((t.double_value(&[0, 15, 15]) - 50.0 / 255.0).abs() < 1e-6);
    }

    #[test]
    fn quantiles_and_shares() {
        let v = [0.1, 0.5, 0.3, 0.25];
        assert_eq!(quantile(&v, 0.5), 0.3);
        assert!(quantile(&[], 0.5).is_nan());
        assert_eq!(share(&v, |d| d <= 0.2), 0.25);
    }
}
