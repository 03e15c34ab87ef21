//! Training the keypoint model: augmentation on whole batches (one affine warp that also
//! moves the keypoints, flips, colour jitter, blur, background replacement), Adam, and per-epoch
//! metrics on the training and held-out images: heat-map MSE, coordinate error, PCK.

use serde::{Deserialize, Serialize};
use tch::nn;
use tch::{Device, Kind, Tensor};
use watchlearn_nn::Adam;

use crate::model::KeypointModel;

/// Labelled images in memory.
#[derive(Debug)]
pub struct LabelledSet {
    /// N×3×H×W, values in [0, 1].
    pub images: Tensor,
    /// N×K×2 pixel coordinates.
    pub uv: Tensor,
    /// N×K, 1 where the keypoint is labelled and visible.
    pub visible: Tensor,
    /// N×1×H×W, 1 on the foreground (what is not background), if known: enables background
    /// replacement.
    pub foreground: Option<Tensor>,
}

impl LabelledSet {
    pub fn len(&self) -> i64 {
        self.images.size()[0]
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    pub fn select(&self, index: &Tensor) -> LabelledSet {
        LabelledSet {
            images: self.images.index_select(0, index),
            uv: self.uv.index_select(0, index),
            visible: self.visible.index_select(0, index),
            foreground: self.foreground.as_ref().map(|f| f.index_select(0, index)),
        }
    }

    pub fn to_device(&self, device: Device) -> LabelledSet {
        LabelledSet {
            images: self.images.to_device(device),
            uv: self.uv.to_device(device),
            visible: self.visible.to_device(device),
            foreground: self.foreground.as_ref().map(|f| f.to_device(device)),
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AugmentConfig {
    pub enabled: bool,
    /// Probability of a horizontal flip. The keypoints keep their names: a mirrored right hand
    /// is a left hand whose thumb is still the thumb.
    pub flip_probability: f64,
    pub max_rotation_deg: f64,
    /// Scale drawn from [lo, hi].
    pub scale: [f64; 2],
    /// Largest shift, fraction of the image size.
    pub max_shift: f64,
    /// Largest brightness / contrast / per-channel gain change (±).
    pub colour_jitter: f64,
    pub blur_probability: f64,
    /// Probability that the background is replaced by random colour and noise (needs masks).
    pub background_probability: f64,
}

impl Default for AugmentConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            flip_probability: 0.5,
            max_rotation_deg: 20.0,
            scale: [0.85, 1.15],
            max_shift: 0.08,
            colour_jitter: 0.2,
            blur_probability: 0.2,
            background_probability: 0.3,
        }
    }
}

/// The `[keypoints.train]` config.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrainConfig {
    pub epochs: usize,
    pub batch_size: i64,
    pub learning_rate: f64,
    /// How the learning rate changes over the epochs.
    pub schedule: LearningRateSchedule,
    /// Fraction of the images held out for testing.
    pub test_fraction: f64,
    /// PCK threshold: a keypoint is correct within this fraction of the image's larger side.
    pub pck_fraction: f64,
    pub augment: AugmentConfig,
}

impl Default for TrainConfig {
    fn default() -> Self {
        Self {
            epochs: 30,
            batch_size: 16,
            learning_rate: 1e-3,
            schedule: LearningRateSchedule::Constant,
            test_fraction: 0.1,
            pck_fraction: 0.05,
            augment: AugmentConfig::default(),
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum LearningRateSchedule {
    Constant,
    /// Half a cosine from the initial rate towards zero over `epochs`. At a constant 1e-3 the
    /// last epochs' test error varied by ±40 % epoch to epoch (README run), so the model kept
    /// is whichever the last epoch left; not yet the default because the published figures
    /// were measured at a constant rate.
    Cosine,
}

impl TrainConfig {
    /// The learning rate during epoch `epoch` (0-based).
    pub fn learning_rate_at(&self, epoch: usize) -> f64 {
        match self.schedule {
            LearningRateSchedule::Constant => self.learning_rate,
            LearningRateSchedule::Cosine => {
                let t = epoch as f64 / self.epochs.max(1) as f64;
                self.learning_rate * 0.5 * (1.0 + (std::f64::consts::PI * t).cos())
            }
        }
    }
}

/// One epoch's figures.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct EpochMetrics {
    pub epoch: usize,
    pub train_heatmap_mse: f64,
    pub train_coordinate_rmse_px: f64,
    pub train_pck: f64,
    pub test_heatmap_mse: f64,
    pub test_coordinate_rmse_px: f64,
    pub test_pck: f64,
    pub seconds: f64,
}

impl EpochMetrics {
    pub const CSV_HEADER: &'static str = "epoch,train_heatmap_mse,train_coordinate_rmse_px,train_pck,test_heatmap_mse,test_coordinate_rmse_px,test_pck,seconds";

    pub fn csv_row(&self) -> String {
        format!(
            "{},{:.4},{:.4},{:.4},{:.4},{:.4},{:.4},{:.2}",
            self.epoch,
            self.train_heatmap_mse,
            self.train_coordinate_rmse_px,
            self.train_pck,
            self.test_heatmap_mse,
            self.test_coordinate_rmse_px,
            self.test_pck,
            self.seconds
        )
    }
}

/// Splits images into (train, test) index tensors by group, reproducibly from `seed` (its
/// own generator, not libtorch's global one, which parallel work shares): `groups[i]` names the group of image `i` (a scene, an episode), and a group goes
/// whole to one side, so the test images are unseen scenes. The test side gets
/// `round(groups × test_fraction)` groups, at least one when there are two or more.
pub fn split_by_group<G: Ord>(groups: &[G], test_fraction: f64, seed: u64) -> (Tensor, Tensor) {
    use rand::SeedableRng;
    use rand::seq::SliceRandom;
    let mut distinct: Vec<&G> = groups.iter().collect();
    distinct.sort();
    distinct.dedup();
    let n = distinct.len() as i64;
    let test_groups = if n < 2 {
        0
    } else {
        ((n as f64 * test_fraction).round() as i64).clamp(1, n - 1)
    };
    let mut perm: Vec<i64> = (0..n).collect();
    perm.shuffle(&mut rand::rngs::StdRng::seed_from_u64(seed));
    let mut is_test = vec![false; distinct.len()];
    for &g in &perm[..test_groups as usize] {
        is_test[g as usize] = true;
    }
    let (mut train, mut test) = (Vec::new(), Vec::new());
    for (i, g) in groups.iter().enumerate() {
        let rank = distinct.binary_search(&g).expect("every group is listed");
        if is_test[rank] {
            test.push(i as i64);
        } else {
            train.push(i as i64);
        }
    }
    (Tensor::from_slice(&train), Tensor::from_slice(&test))
}

fn uniform(n: i64, lo: f64, hi: f64, device: Device) -> Tensor {
    Tensor::rand([n], (Kind::Float, device)) * (hi - lo) + lo
}

/// Augments a batch; returns new images, keypoints and visibility.
pub fn augment(batch: &LabelledSet, config: &AugmentConfig) -> (Tensor, Tensor, Tensor) {
    let size = batch.images.size();
    let (n, h, w) = (size[0], size[2], size[3]);
    let device = batch.images.device();
    let mut images = batch.images.shallow_clone();
    if let Some(fg) = &batch.foreground {
        images = replace_background(&images, fg, config);
    }
    let warp = Warp::random(n, config, device);
    let grid = warp.grid(n, h, w);
    images = images.grid_sampler(&grid, 0, 1, false);
    let Warp {
        a00,
        a01,
        a10,
        a11,
        tx,
        ty,
    } = warp;
    // Keypoints move the other way: p_out = A⁻¹ (p_in − t), in normalised coordinates.
    let norm = Tensor::from_slice(&[2.0 / w as f32, 2.0 / h as f32]).to_device(device);
    let p = &batch.uv * &norm - 1.0;
    let (px, py) = (
        p.select(2, 0) - tx.unsqueeze(1),
        p.select(2, 1) - ty.unsqueeze(1),
    );
    let det = &a00 * &a11 - &a01 * &a10;
    let (i00, i01, i10, i11) = (
        (&a11 / &det).unsqueeze(1),
        (-&a01 / &det).unsqueeze(1),
        (-&a10 / &det).unsqueeze(1),
        (&a00 / &det).unsqueeze(1),
    );
    let qx = &i00 * &px + &i01 * &py;
    let qy = &i10 * &px + &i11 * &py;
    let uv = Tensor::stack(
        &[(qx + 1.0) / (2.0 / w as f64), (qy + 1.0) / (2.0 / h as f64)],
        -1,
    );
    let inside = uv
        .select(2, 0)
        .ge(0.0)
        .logical_and(&uv.select(2, 0).lt(w as f64))
        .logical_and(&uv.select(2, 1).ge(0.0))
        .logical_and(&uv.select(2, 1).lt(h as f64));
    let visible = &batch.visible * inside.to_kind(Kind::Float);
    (colour_and_blur(&images, config), uv, visible)
}

/// Random background behind the foreground (mask 1) of some images of a batch: random colour
/// plus smooth noise, with probability `background_probability` per image.
pub(crate) fn replace_background(
    images: &Tensor,
    foreground: &Tensor,
    config: &AugmentConfig,
) -> Tensor {
    RandomBackground::draw(images, config).behind(images, foreground)
}

/// One draw of [`replace_background`]'s random backgrounds, to put behind several images of
/// the same scenes (the segmenter's frames and their clean plates get the same background).
pub(crate) struct RandomBackground {
    replace: Tensor,
    background: Tensor,
}

impl RandomBackground {
    /// Backgrounds of `like`'s batch size and image size.
    pub(crate) fn draw(like: &Tensor, config: &AugmentConfig) -> Self {
        let size = like.size();
        let (n, h, w) = (size[0], size[2], size[3]);
        let device = like.device();
        let replace = uniform(n, 0.0, 1.0, device)
            .lt(config.background_probability)
            .to_kind(Kind::Float)
            .view([n, 1, 1, 1]);
        let colour = Tensor::rand([n, 3, 1, 1], (Kind::Float, device));
        let noise = Tensor::rand([n, 3, h / 8 + 1, w / 8 + 1], (Kind::Float, device))
            .upsample_bilinear2d([h, w], false, None, None);
        let background = (colour * 0.7 + noise * 0.3).clamp(0.0, 1.0);
        Self {
            replace,
            background,
        }
    }

    /// `images` with this background where `foreground` is 0 (in the images drawn to replace).
    pub(crate) fn behind(&self, images: &Tensor, foreground: &Tensor) -> Tensor {
        let keep = (self.replace.neg() + 1.0 + foreground).clamp(0.0, 1.0);
        images * &keep + &self.background * (1.0 - keep)
    }
}

/// One random affine warp per image (rotation, scale, flip, shift), as the inverse map
/// output → input in normalised coordinates: input = A·output + t.
pub(crate) struct Warp {
    pub a00: Tensor,
    pub a01: Tensor,
    pub a10: Tensor,
    pub a11: Tensor,
    pub tx: Tensor,
    pub ty: Tensor,
}

impl Warp {
    pub(crate) fn random(n: i64, config: &AugmentConfig, device: Device) -> Self {
        let angle = uniform(n, -1.0, 1.0, device) * config.max_rotation_deg.to_radians();
        let scale = uniform(n, config.scale[0], config.scale[1], device);
        let flip = uniform(n, 0.0, 1.0, device)
            .lt(config.flip_probability)
            .to_kind(Kind::Float)
            * -2.0
            + 1.0;
        let tx = uniform(n, -1.0, 1.0, device) * (2.0 * config.max_shift);
        let ty = uniform(n, -1.0, 1.0, device) * (2.0 * config.max_shift);
        let (c, s) = (angle.cos() / &scale, angle.sin() / &scale);
        // The flip is applied to the output x.
        Self {
            a00: &c * &flip,
            a01: -&s,
            a10: &s * &flip,
            a11: c,
            tx,
            ty,
        }
    }

    /// The sampling grid for N×C×H×W images.
    pub(crate) fn grid(&self, n: i64, h: i64, w: i64) -> Tensor {
        let theta = Tensor::stack(
            &[
                Tensor::stack(&[&self.a00, &self.a01, &self.tx], -1),
                Tensor::stack(&[&self.a10, &self.a11, &self.ty], -1),
            ],
            1,
        );
        Tensor::affine_grid_generator(&theta, [n, 3, h, w], false)
    }
}

/// Brightness, contrast and per-channel gain jitter, then a 3×3 box blur on some images.
pub(crate) fn colour_and_blur(images: &Tensor, config: &AugmentConfig) -> Tensor {
    Photometric::draw(images.size()[0], config, images.device()).apply(images)
}

/// One draw of [`colour_and_blur`]'s jitter and blur, to apply alike to several images of the
/// same scenes (a frame and its clean plate are seen by one camera in one light).
pub(crate) struct Photometric {
    gain: Tensor,
    brightness: Tensor,
    contrast: Tensor,
    blur: Tensor,
}

impl Photometric {
    pub(crate) fn draw(n: i64, config: &AugmentConfig, device: Device) -> Self {
        let j = config.colour_jitter;
        let gain = (Tensor::rand([n, 3, 1, 1], (Kind::Float, device)) * 2.0 - 1.0) * j + 1.0;
        let brightness = (Tensor::rand([n, 1, 1, 1], (Kind::Float, device)) * 2.0 - 1.0) * j;
        let contrast = (Tensor::rand([n, 1, 1, 1], (Kind::Float, device)) * 2.0 - 1.0) * j + 1.0;
        let blur = uniform(n, 0.0, 1.0, device)
            .lt(config.blur_probability)
            .to_kind(Kind::Float)
            .view([n, 1, 1, 1]);
        Self {
            gain,
            brightness,
            contrast,
            blur,
        }
    }

    pub(crate) fn apply(&self, images: &Tensor) -> Tensor {
        let mean = images.mean_dim([1i64, 2, 3].as_slice(), true, Kind::Float);
        let images = ((images - &mean) * &self.contrast + mean + &self.brightness) * &self.gain;
        // Blur some images with a 3×3 box filter.
        let blurred = images.avg_pool2d([3, 3], [1, 1], [1, 1], false, false, None::<i64>);
        (&images * (self.blur.neg() + 1.0) + blurred * &self.blur).clamp(0.0, 1.0)
    }
}

/// One keypoint's 2D error over the labelled, visible instances of a data set.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct KeypointErrors {
    /// Instances with a visible label.
    pub count: usize,
    pub mean_px: f64,
    pub median_px: f64,
    pub p95_px: f64,
    /// Fraction within `pck_px` of the label.
    pub pck: f64,
}

/// Each keypoint's 2D error on `data` (no augmentation), in its images' pixels.
pub fn keypoint_errors(
    model: &KeypointModel,
    data: &LabelledSet,
    batch: i64,
    pck_px: f64,
) -> Vec<KeypointErrors> {
    let n = data.len();
    let k = data.uv.size()[1] as usize;
    let mut errors: Vec<Vec<f64>> = vec![Vec::new(); k];
    tch::no_grad(|| {
        let mut start = 0;
        while start < n {
            let len = batch.min(n - start);
            let pred = model.forward_t(&data.images.narrow(0, start, len), false);
            let uv = data.uv.narrow(0, start, len);
            let vis = data.visible.narrow(0, start, len);
            let predicted = model.losses(&pred, &uv, &vis).predicted_uv;
            let d = (predicted - &uv)
                .square()
                .sum_dim_intlist(-1, false, Kind::Double)
                .sqrt();
            let flat = |t: &Tensor| {
                Vec::<f64>::try_from(t.to_kind(Kind::Double).flatten(0, -1))
                    .expect("a CPU-readable tensor")
            };
            let (d, vis) = (flat(&d), flat(&vis));
            for (i, (&d, &v)) in d.iter().zip(&vis).enumerate() {
                if v > 0.5 {
                    errors[i % k].push(d);
                }
            }
            start += len;
        }
    });
    errors
        .into_iter()
        .map(|mut e| {
            e.sort_by(f64::total_cmp);
            let at = |q: f64| {
                if e.is_empty() {
                    f64::NAN
                } else {
                    e[((e.len() - 1) as f64 * q).round() as usize]
                }
            };
            KeypointErrors {
                count: e.len(),
                mean_px: e.iter().sum::<f64>() / e.len().max(1) as f64,
                median_px: at(0.5),
                p95_px: at(0.95),
                pck: e.iter().filter(|&&x| x <= pck_px).count() as f64 / e.len().max(1) as f64,
            }
        })
        .collect()
}

/// Sums over a data set, evaluated without augmentation.
fn evaluate(model: &KeypointModel, data: &LabelledSet, batch: i64, pck_px: f64) -> (f64, f64, f64) {
    let n = data.len();
    if n == 0 {
        return (f64::NAN, f64::NAN, f64::NAN);
    }
    let (mut heat, mut sq, mut correct, mut count) = (0.0, 0.0, 0.0, 0.0);
    tch::no_grad(|| {
        let mut start = 0;
        while start < n {
            let len = batch.min(n - start);
            let images = data.images.narrow(0, start, len);
            let (uv, vis) = (
                data.uv.narrow(0, start, len),
                data.visible.narrow(0, start, len),
            );
            let pred = model.forward_t(&images, false);
            let losses = model.losses(&pred, &uv, &vis);
            heat += losses.heatmap.double_value(&[]) * len as f64;
            let d2 = (&losses.predicted_uv - &uv)
                .square()
                .sum_dim_intlist(-1, false, Kind::Float);
            sq += (&d2 * &vis).sum(Kind::Float).double_value(&[]);
            correct += (d2.le(pck_px * pck_px).to_kind(Kind::Float) * &vis)
                .sum(Kind::Float)
                .double_value(&[]);
            count += vis.sum(Kind::Float).double_value(&[]);
            start += len;
        }
    });
    let count = count.max(1.0);
    (heat / n as f64, (sq / count).sqrt(), correct / count)
}

/// Trains for epochs `first_epoch..config.epochs` with `optimizer` (fresh, or restored with the
/// checkpoint), calling `on_epoch` after each (to write metrics, weights and the optimizer
/// state; an error there stops training).
#[allow(clippy::too_many_arguments)]
pub fn train<E>(
    model: &KeypointModel,
    vs: &nn::VarStore,
    optimizer: &mut Adam,
    train_set: &LabelledSet,
    test_set: &LabelledSet,
    config: &TrainConfig,
    first_epoch: usize,
    mut on_epoch: impl FnMut(&EpochMetrics, &Adam) -> Result<(), E>,
) -> Result<Vec<EpochMetrics>, E> {
    let size = train_set.images.size();
    let pck_px = config.pck_fraction * size[2].max(size[3]) as f64;
    let device = vs.device();
    let train_set = train_set.to_device(device);
    let test_set = test_set.to_device(device);
    let mut history = Vec::new();
    for epoch in first_epoch..config.epochs {
        let start = std::time::Instant::now();
        optimizer.learning_rate = config.learning_rate_at(epoch);
        let n = train_set.len();
        let order = Tensor::randperm(n, (Kind::Int64, device));
        let mut i = 0;
        while i < n {
            let len = config.batch_size.min(n - i);
            let batch = train_set.select(&order.narrow(0, i, len));
            let (images, uv, visible) = if config.augment.enabled {
                augment(&batch, &config.augment)
            } else {
                (batch.images, batch.uv, batch.visible)
            };
            let pred = model.forward_t(&images, true);
            let losses = model.losses(&pred, &uv, &visible);
            optimizer.backward_step(&losses.total);
            i += len;
        }
        let (train_heatmap_mse, train_coordinate_rmse_px, train_pck) =
            evaluate(model, &train_set, config.batch_size, pck_px);
        let (test_heatmap_mse, test_coordinate_rmse_px, test_pck) =
            evaluate(model, &test_set, config.batch_size, pck_px);
        let metrics = EpochMetrics {
            epoch: epoch + 1,
            train_heatmap_mse,
            train_coordinate_rmse_px,
            train_pck,
            test_heatmap_mse,
            test_coordinate_rmse_px,
            test_pck,
            seconds: start.elapsed().as_secs_f64(),
        };
        on_epoch(&metrics, optimizer)?;
        history.push(metrics);
    }
    Ok(history)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cosine_schedule_falls_from_the_initial_rate_towards_zero() {
        let c = TrainConfig {
            epochs: 10,
            schedule: LearningRateSchedule::Cosine,
            ..Default::default()
        };
        assert_eq!(c.learning_rate_at(0), 1e-3);
        assert!((c.learning_rate_at(5) - 0.5e-3).abs() < 1e-12);
        let rates: Vec<f64> = (0..10).map(|e| c.learning_rate_at(e)).collect();
        assert!(rates.windows(2).all(|w| w[1] < w[0]));
        assert!(rates[9] > 0.0 && rates[9] < 0.03e-3);
        let constant = TrainConfig {
            schedule: LearningRateSchedule::Constant,
            ..c
        };
        assert_eq!(constant.learning_rate_at(9), 1e-3);
    }

    #[test]
    fn split_keeps_groups_whole_and_is_reproducible() {
        // 30 scenes seen by two cameras each, plus one episode of 40 frames.
        let mut groups: Vec<String> = (0..60).map(|i| format!("scene{}", i / 2)).collect();
        groups.extend((0..40).map(|_| "episode".to_string()));
        let (train, test) = split_by_group(&groups, 0.1, 1);
        let (train, test) = (
            Vec::<i64>::try_from(train).unwrap(),
            Vec::<i64>::try_from(test).unwrap(),
        );
        assert_eq!(train.len() + test.len(), groups.len());
        let side = |i: &i64| &groups[*i as usize];
        for t in &test {
            assert!(
                train.iter().all(|r| side(r) != side(t)),
                "group {} on both sides",
                side(t)
            );
        }
        // round(31 × 0.1) = 3 groups held out.
        let mut held: Vec<&String> = test.iter().map(side).collect();
        held.dedup();
        assert_eq!(held.len(), 3);
        let (_, again) = split_by_group(&groups, 0.1, 1);
        assert_eq!(Vec::<i64>::try_from(again).unwrap(), test);
        let (_, other) = split_by_group(&groups, 0.1, 2);
        assert_ne!(Vec::<i64>::try_from(other).unwrap(), test);
        // One group alone cannot be split: everything trains.
        let (train, test) = split_by_group(&["a"; 5], 0.5, 1);
        assert_eq!((train.size()[0], test.size()[0]), (5, 0));
    }

    #[test]
    fn augmentation_moves_keypoints_with_the_image() {
        tch::manual_seed(4);
        // A single bright pixel per image, labelled where it is; after any warp the brightest
        // pixel must still be (within interpolation) where the keypoint went.
        let (n, h, w) = (16, 48, 48);
        let images = Tensor::zeros([n, 3, h, w], (Kind::Float, Device::Cpu));
        let mut uv = Vec::new();
        for i in 0..n {
            let (x, y) = (12 + i, 30 - i);
            let _ = images.get(i).narrow(1, y, 3).narrow(2, x, 3).fill_(1.0);
            uv.extend([x as f32 + 1.5, y as f32 + 1.5]);
        }
        let set = LabelledSet {
            images,
            uv: Tensor::from_slice(&uv).view([n, 1, 2]),
            visible: Tensor::ones([n, 1], (Kind::Float, Device::Cpu)),
            foreground: None,
        };
        let config = AugmentConfig {
            colour_jitter: 0.0,
            blur_probability: 0.0,
            ..Default::default()
        };
        let (out, moved, vis) = augment(&set, &config);
        for i in 0..n {
            if vis.double_value(&[i, 0]) == 0.0 {
                continue;
            }
            let flat = out
                .get(i)
                .sum_dim_intlist(0, false, Kind::Float)
                .flatten(0, -1)
                .argmax(0, false);
            let idx = flat.int64_value(&[]);
            let (bx, by) = ((idx % w) as f64 + 0.5, (idx / w) as f64 + 0.5);
            let (kx, ky) = (
                moved.double_value(&[i, 0, 0]),
                moved.double_value(&[i, 0, 1]),
            );
            assert!(
                (bx - kx).abs() <= 1.6 && (by - ky).abs() <= 1.6,
                "image {i}: blob at ({bx}, {by}), keypoint at ({kx}, {ky})"
            );
        }
    }
}
