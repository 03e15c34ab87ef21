//! The person segmenter the robot overlay removes the person with: the keypoint network's
//! architecture (EfficientNet backbone, the same U-shaped head) with one output channel read as
//! the logit of "forearm or hand" per pixel, so it can start from a keypoint model's backbone.
//! Trained on labelled masks (the simulator's label images, or masks of real recordings) with
//! binary cross-entropy plus soft Dice (Dice keeps a thin forearm from being outvoted by the
//! background), the keypoint trainer's augmentation with the masks warped alike, Adam; scored by
//! intersection over union. It never sees label images at inference.

use serde::{Deserialize, Serialize};
use tch::nn;
use tch::{Device, Kind, Tensor};
use watchlearn_nn::Adam;

use crate::model::{KeypointModel, KeypointModelConfig};
use crate::train::{TrainConfig, Warp, colour_and_blur, replace_background};

/// The `[segment]` config section: the segmenter's network (the keypoint model's, one output
/// channel) and training.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SegmentConfig {
    pub model: KeypointModelConfig,
    pub train: TrainConfig,
    /// Label-image id of the person in the training masks (the simulator's `effector`).
    pub person_label: u8,
}

impl Default for SegmentConfig {
    fn default() -> Self {
        Self {
            model: KeypointModelConfig::default(),
            train: TrainConfig {
                epochs: 10,
                schedule: crate::train::LearningRateSchedule::Cosine,
                ..Default::default()
            },
            person_label: 6,
        }
    }
}

/// Images with their person masks, in memory.
#[derive(Debug)]
pub struct MaskSet {
    /// N×3×H×W in [0, 1].
    pub images: Tensor,
    /// N×1×H×W, 1 on the person.
    pub person: Tensor,
    /// N×1×H×W, 1 on everything that is not background (for background replacement).
    pub foreground: Option<Tensor>,
}

impl MaskSet {
    pub fn len(&self) -> i64 {
        self.images.size()[0]
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    pub fn select(&self, index: &Tensor) -> MaskSet {
        MaskSet {
            images: self.images.index_select(0, index),
            person: self.person.index_select(0, index),
            foreground: self.foreground.as_ref().map(|f| f.index_select(0, index)),
        }
    }

    pub fn to_device(&self, device: Device) -> MaskSet {
        MaskSet {
            images: self.images.to_device(device),
            person: self.person.to_device(device),
            foreground: self.foreground.as_ref().map(|f| f.to_device(device)),
        }
    }
}

/// The segmenter's network: the keypoint model's, with one output channel.
pub fn segmenter_config(mut model: KeypointModelConfig) -> KeypointModelConfig {
    model.keypoints = 1;
    model
}

#[derive(Debug)]
pub struct PersonSegmenter {
    net: KeypointModel,
}

impl PersonSegmenter {
    /// `config`'s output channel count is set to one.
    pub fn new(root: &nn::Path, config: KeypointModelConfig) -> Self {
        Self {
            net: KeypointModel::new(root, segmenter_config(config)),
        }
    }

    pub fn config(&self) -> &KeypointModelConfig {
        &self.net.config
    }

    /// Logits N×1×H×W for images N×3×H×W in [0, 1].
    pub fn logits_t(&self, images: &Tensor, train: bool) -> Tensor {
        self.net.unit_maps_t(images, train)
    }

    /// Person probability N×1×H×W, without gradients, in batches of `batch`.
    pub fn probabilities(&self, images: &Tensor, batch: i64) -> Tensor {
        tch::no_grad(|| {
            let n = images.size()[0];
            let mut parts = Vec::new();
            let mut start = 0;
            while start < n {
                let len = batch.max(1).min(n - start);
                parts.push(
                    self.logits_t(&images.narrow(0, start, len), false)
                        .sigmoid(),
                );
                start += len;
            }
            Tensor::cat(&parts, 0)
        })
    }

    /// As [`Self::probabilities`], with the network run at `size` (H, W): the images resized
    /// to it (antialiased) and the probabilities back to the images' size. A segmenter sees
    /// the person at the scale it learnt, and a frame twice its side costs a quarter.
    pub fn probabilities_at(&self, images: &Tensor, size: [i64; 2], batch: i64) -> Tensor {
        let shape = images.size();
        let (h, w) = (shape[2], shape[3]);
        if [h, w] == size {
            return self.probabilities(images, batch);
        }
        let small =
            tch::no_grad(|| images.internal_upsample_bilinear2d_aa(size, false, None, None));
        tch::no_grad(|| {
            self.probabilities(&small, batch)
                .upsample_bilinear2d([h, w], false, None, None)
        })
    }

    /// Binary cross-entropy (mean over pixels) plus soft Dice loss (1 − Dice, per image,
    /// averaged) of logits against masks.
    pub fn loss(logits: &Tensor, person: &Tensor) -> (Tensor, Tensor) {
        let bce = logits.binary_cross_entropy_with_logits::<Tensor>(
            person,
            None,
            None,
            tch::Reduction::Mean,
        );
        let p = logits.sigmoid().flatten(1, -1);
        let t = person.flatten(1, -1);
        let overlap = (&p * &t).sum_dim_intlist(1, false, Kind::Float);
        let total =
            p.sum_dim_intlist(1, false, Kind::Float) + t.sum_dim_intlist(1, false, Kind::Float);
        let dice = (overlap * 2.0 + 1.0) / (total + 1.0);
        let dice_loss = (dice.neg() + 1.0).mean(Kind::Float);
        (&bce + &dice_loss, bce)
    }
}

/// Intersection over union of predicted (probability ≥ 0.5) and true person pixels, pooled over
/// all images: (intersection, union) counts.
pub fn iou_counts(probability: &Tensor, person: &Tensor) -> (f64, f64) {
    let p = probability.ge(0.5);
    let t = person.ge(0.5);
    let inter = p.logical_and(&t).sum(Kind::Double).double_value(&[]);
    let union = p.logical_or(&t).sum(Kind::Double).double_value(&[]);
    (inter, union)
}

/// The same augmentation as the keypoint trainer's (background replacement, one affine warp,
/// flips, colour jitter, blur), the masks warped with the images.
pub fn augment(batch: &MaskSet, config: &crate::train::AugmentConfig) -> (Tensor, Tensor) {
    let size = batch.images.size();
    let (n, h, w) = (size[0], size[2], size[3]);
    let mut images = batch.images.shallow_clone();
    if let Some(fg) = &batch.foreground {
        images = replace_background(&images, fg, config);
    }
    let warp = Warp::random(n, config, images.device());
    let grid = warp.grid(n, h, w);
    images = images.grid_sampler(&grid, 0, 1, false);
    // Bilinear, then hard again: a warped mask stays a mask.
    let person = batch
        .person
        .grid_sampler(&grid, 0, 0, false)
        .ge(0.5)
        .to_kind(Kind::Float);
    (colour_and_blur(&images, config), person)
}

/// One epoch's figures.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SegmentEpoch {
    pub epoch: usize,
    pub train_loss: f64,
    pub train_iou: f64,
    pub test_bce: f64,
    pub test_iou: f64,
    pub seconds: f64,
}

impl SegmentEpoch {
    pub const CSV_HEADER: &'static str = "epoch,train_loss,train_iou,test_bce,test_iou,seconds";

    pub fn csv_row(&self) -> String {
        format!(
            "{},{:.6},{:.4},{:.6},{:.4},{:.2}",
            self.epoch, self.train_loss, self.train_iou, self.test_bce, self.test_iou, self.seconds
        )
    }
}

/// Mean BCE and pooled IoU over a set, without augmentation.
pub fn evaluate(model: &PersonSegmenter, data: &MaskSet, batch: i64) -> (f64, f64) {
    let n = data.len();
    if n == 0 {
        return (f64::NAN, f64::NAN);
    }
    let (mut bce, mut inter, mut union) = (0.0, 0.0, 0.0);
    tch::no_grad(|| {
        let mut start = 0;
        while start < n {
            let len = batch.max(1).min(n - start);
            let images = data.images.narrow(0, start, len);
            let person = data.person.narrow(0, start, len);
            let logits = model.logits_t(&images, false);
            bce += PersonSegmenter::loss(&logits, &person).1.double_value(&[]) * len as f64;
            let (i, u) = iou_counts(&logits.sigmoid(), &person);
            inter += i;
            union += u;
            start += len;
        }
    });
    (
        bce / n as f64,
        if union > 0.0 { inter / union } else { 1.0 },
    )
}

/// Trains for epochs `first_epoch..config.epochs`, calling `on_epoch` after each (to save;
/// an error there stops training).
#[allow(clippy::too_many_arguments)]
pub fn train<E>(
    model: &PersonSegmenter,
    vs: &nn::VarStore,
    optimizer: &mut Adam,
    train_set: &MaskSet,
    test_set: &MaskSet,
    config: &TrainConfig,
    first_epoch: usize,
    mut on_epoch: impl FnMut(&SegmentEpoch, &Adam) -> Result<(), E>,
) -> Result<Vec<SegmentEpoch>, E> {
    let device = vs.device();
    let train_set = train_set.to_device(device);
    let test_set = test_set.to_device(device);
    let mut history = Vec::new();
    for epoch in first_epoch..config.epochs {
        let start = std::time::Instant::now();
        optimizer.learning_rate = config.learning_rate_at(epoch);
        let n = train_set.len();
        let order = Tensor::randperm(n, (Kind::Int64, device));
        let (mut loss_sum, mut inter, mut union) = (0.0, 0.0, 0.0);
        let mut i = 0;
        while i < n {
            let len = config.batch_size.min(n - i);
            let batch = train_set.select(&order.narrow(0, i, len));
            let (images, person) = if config.augment.enabled {
                augment(&batch, &config.augment)
            } else {
                (batch.images, batch.person)
            };
            let logits = model.logits_t(&images, true);
            let (loss, _) = PersonSegmenter::loss(&logits, &person);
            optimizer.backward_step(&loss);
            loss_sum += loss.double_value(&[]) * len as f64;
            let (a, b) = iou_counts(&logits.detach().sigmoid(), &person);
            inter += a;
            union += b;
            i += len;
        }
        let (test_bce, test_iou) = evaluate(model, &test_set, config.batch_size);
        let metrics = SegmentEpoch {
            epoch: epoch + 1,
            train_loss: loss_sum / n.max(1) as f64,
            train_iou: if union > 0.0 { inter / union } else { 1.0 },
            test_bce,
            test_iou,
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
    use crate::model::HeadResolution;
    use watchlearn_nn::efficientnet::EfficientNetVariant;

    fn small() -> KeypointModelConfig {
        KeypointModelConfig {
            backbone: EfficientNetVariant::Small,
            head_channels: [32, 24, 16, 16, 8, 8],
            last_block: HeadResolution::Full,
            ..Default::default()
        }
    }

    /// Bright squares on dark noise: the "person" is the square.
    fn squares(n: i64, seed: i64) -> MaskSet {
        tch::manual_seed(seed);
        let mut images = Tensor::rand([n, 3, 32, 32], (Kind::Float, Device::Cpu)) * 0.3;
        let person = Tensor::zeros([n, 1, 32, 32], (Kind::Float, Device::Cpu));
        for i in 0..n {
            let (y, x) = (4 + (i * 7) % 16, 2 + (i * 5) % 18);
            let _ = images.get(i).narrow(1, y, 10).narrow(2, x, 12).fill_(0.9);
            let _ = person.get(i).narrow(1, y, 10).narrow(2, x, 12).fill_(1.0);
        }
        images = images.contiguous();
        MaskSet {
            images,
            person,
            foreground: None,
        }
    }

    #[test]
    fn a_perfect_prediction_has_iou_one_and_a_disjoint_one_zero() {
        let set = squares(3, 0);
        assert_eq!(
            iou_counts(&set.person, &set.person).0,
            iou_counts(&set.person, &set.person).1
        );
        let (inter, union) = iou_counts(&(set.person.neg() + 1.0), &set.person);
        assert_eq!(inter, 0.0);
        assert!(union > 0.0);
    }

    #[test]
    fn training_learns_to_find_the_squares() {
        tch::manual_seed(1);
        let vs = nn::VarStore::new(Device::Cpu);
        let model = PersonSegmenter::new(&vs.root(), small());
        assert_eq!(
            model.logits_t(&squares(2, 0).images, false).size(),
            vec![2, 1, 32, 32]
        );
        let mut optimizer = Adam::new(&vs, 3e-3);
        let (train_set, test_set) = (squares(16, 2), squares(6, 3));
        let config = TrainConfig {
            epochs: 40,
            batch_size: 8,
            learning_rate: 3e-3,
            augment: crate::train::AugmentConfig {
                enabled: false,
                ..Default::default()
            },
            ..Default::default()
        };
        let history = train(
            &model,
            &vs,
            &mut optimizer,
            &train_set,
            &test_set,
            &config,
            0,
            |_, _| Ok::<(), ()>(()),
        )
        .unwrap();
        let last = history.last().unwrap();
        assert!(last.test_iou > 0.8, "{history:?}");
        // Frames twice the size it learnt from, segmented at its own size and the
        // probabilities brought back: the squares are still found, at the frames' size.
        let big = |t: &Tensor| t.upsample_nearest2d([64, 64], None, None);
        let p = model.probabilities_at(&big(&test_set.images), [32, 32], 4);
        assert_eq!(p.size(), vec![6, 1, 64, 64]);
        let (inter, union) = iou_counts(&p.ge(0.5).to_kind(Kind::Float), &big(&test_set.person));
        assert!(inter / union > 0.75, "IoU {} at 2× size", inter / union);
        let same = model.probabilities_at(&test_set.images, [32, 32], 4);
        assert!(same.equal(&model.probabilities(&test_set.images, 4)));
    }

    #[test]
    fn augmentation_warps_the_mask_with_the_image() {
        tch::manual_seed(4);
        let set = squares(8, 5);
        let (images, person) = augment(
            &set,
            &crate::train::AugmentConfig {
                colour_jitter: 0.0,
                blur_probability: 0.0,
                ..Default::default()
            },
        );
        // The square's pixels are the bright ones, after the warp too.
        let bright = images
            .mean_dim(1, true, Kind::Float)
            .ge(0.6)
            .to_kind(Kind::Float);
        let (inter, union) = iou_counts(&bright, &person);
        assert!(inter / union > 0.85, "{inter} / {union}");
    }
}
