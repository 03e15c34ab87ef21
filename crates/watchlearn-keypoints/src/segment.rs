//! The person segmenter the robot overlay removes the person with: the keypoint network's
//! architecture (EfficientNet backbone, the same U-shaped head) with one output channel read as
//! the logit of "forearm or hand" per pixel, so it can start from a keypoint model's backbone.
//! Trained on labelled masks (the simulator's label images, or masks of real recordings) with
//! binary cross-entropy plus soft Dice (Dice keeps a thin forearm from being outvoted by the
//! background), the keypoint trainer's augmentation with the masks warped alike, Adam; scored by
//! intersection over union. It never sees label images at inference.
//!
//! With `clean_plate` on, it also sees the scene without the person (the clean plate the
//! overlay removes the person with): the frame's difference to it enters through its own 3×3
//! convolution added to the backbone's stem output, zero at the start, so such a segmenter can
//! be fine-tuned from one that saw colour alone and starts out as that one. A long sleeve that
//! matches a busy background in colour is plain in the difference.

use serde::{Deserialize, Serialize};
use tch::nn;
use tch::{Device, Kind, Tensor};
use watchlearn_nn::Adam;

use crate::model::{KeypointModel, KeypointModelConfig};
use crate::train::{Photometric, RandomBackground, TrainConfig, Warp, replace_background};

/// The `[segment]` config section: the segmenter's network (the keypoint model's, one output
/// channel) and training.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SegmentConfig {
    pub model: KeypointModelConfig,
    pub train: TrainConfig,
    /// Label-image id of the person in the training masks (the simulator's `effector`).
    pub person_label: u8,
    /// Whether the network also sees each frame's clean plate (see the module doc). Its
    /// training images then need plates (`sim images --clean-plates` writes them). Left out of
    /// the serialised config when off, so that the stage keys of earlier runs hold.
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub clean_plate: bool,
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
            clean_plate: false,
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
    /// N×3×H×W in [0, 1]: each image's clean plate, for a segmenter that sees one.
    pub plates: Option<Tensor>,
    /// N×1×H×W, the plates' foreground (background replacement puts the frame's background
    /// behind it too).
    pub plate_foreground: Option<Tensor>,
}

impl MaskSet {
    pub fn len(&self) -> i64 {
        self.images.size()[0]
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    pub fn select(&self, index: &Tensor) -> MaskSet {
        let pick = |t: &Option<Tensor>| t.as_ref().map(|t| t.index_select(0, index));
        MaskSet {
            images: self.images.index_select(0, index),
            person: self.person.index_select(0, index),
            foreground: pick(&self.foreground),
            plates: pick(&self.plates),
            plate_foreground: pick(&self.plate_foreground),
        }
    }

    pub fn to_device(&self, device: Device) -> MaskSet {
        let to = |t: &Option<Tensor>| t.as_ref().map(|t| t.to_device(device));
        MaskSet {
            images: self.images.to_device(device),
            person: self.person.to_device(device),
            foreground: to(&self.foreground),
            plates: to(&self.plates),
            plate_foreground: to(&self.plate_foreground),
        }
    }

    /// Images `start..start + len`.
    pub fn narrow(&self, start: i64, len: i64) -> MaskSet {
        let cut = |t: &Option<Tensor>| t.as_ref().map(|t| t.narrow(0, start, len));
        MaskSet {
            images: self.images.narrow(0, start, len),
            person: self.person.narrow(0, start, len),
            foreground: cut(&self.foreground),
            plates: cut(&self.plates),
            plate_foreground: cut(&self.plate_foreground),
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
    /// The clean plate's entry (`plate.*`): (frame − plate, |frame − plate|) through a 3×3
    /// stride-2 convolution, added to the stem's output; zero-initialised.
    plate: Option<nn::Conv2D>,
}

impl PersonSegmenter {
    /// `config`'s output channel count is set to one; with `clean_plate`, the network also
    /// takes each frame's clean plate.
    pub fn new(root: &nn::Path, config: KeypointModelConfig, clean_plate: bool) -> Self {
        let net = KeypointModel::new(root, segmenter_config(config));
        let plate = clean_plate.then(|| {
            nn::conv2d(
                root / "plate",
                6,
                net.stem_channels(),
                3,
                nn::ConvConfig {
                    stride: 2,
                    padding: 1,
                    ws_init: nn::Init::Const(0.0),
                    bs_init: nn::Init::Const(0.0),
                    ..Default::default()
                },
            )
        });
        Self { net, plate }
    }

    pub fn config(&self) -> &KeypointModelConfig {
        &self.net.config
    }

    /// Whether the network takes clean plates.
    pub fn takes_plate(&self) -> bool {
        self.plate.is_some()
    }

    /// Logits N×1×H×W for images N×3×H×W in [0, 1] and, for a segmenter that takes them,
    /// their clean plates (N×3×H×W in [0, 1]; ignored by one that does not).
    ///
    /// # Panics
    /// If the segmenter takes plates and none are given: callers check [`Self::takes_plate`]
    /// against their data first and refuse with the file to blame.
    pub fn logits_t(&self, images: &Tensor, plates: Option<&Tensor>, train: bool) -> Tensor {
        let addition = self.plate.as_ref().map(|conv| {
            let plates = plates.expect("a segmenter that sees the clean plate needs plates");
            let difference = images - plates;
            Tensor::cat(&[difference.shallow_clone(), difference.abs()], 1).apply(conv)
        });
        self.net
            .unit_maps_with_stem_addition_t(images, addition.as_ref(), train)
    }

    /// Person probability N×1×H×W, without gradients, in batches of `batch`.
    pub fn probabilities(&self, images: &Tensor, plates: Option<&Tensor>, batch: i64) -> Tensor {
        tch::no_grad(|| {
            let n = images.size()[0];
            let mut parts = Vec::new();
            let mut start = 0;
            while start < n {
                let len = batch.max(1).min(n - start);
                let plates = plates.map(|p| p.narrow(0, start, len));
                parts.push(
                    self.logits_t(&images.narrow(0, start, len), plates.as_ref(), false)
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
    pub fn probabilities_at(
        &self,
        images: &Tensor,
        plates: Option<&Tensor>,
        size: [i64; 2],
        batch: i64,
    ) -> Tensor {
        let shape = images.size();
        let (h, w) = (shape[2], shape[3]);
        if [h, w] == size {
            return self.probabilities(images, plates, batch);
        }
        let resize = |t: &Tensor| {
            tch::no_grad(|| t.internal_upsample_bilinear2d_aa(size, false, None, None))
        };
        let small = resize(images);
        let small_plates = plates.map(resize);
        tch::no_grad(|| {
            self.probabilities(&small, small_plates.as_ref(), batch)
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

/// An augmented batch: images, their plates (if the set has them), person masks.
#[derive(Debug)]
pub struct Augmented {
    pub images: Tensor,
    pub plates: Option<Tensor>,
    pub person: Tensor,
}

/// Gain and offset of a clean plate's own colour drift, on top of the frame's jitter: a real
/// plate is taken minutes before the demonstration, under auto-exposure.
const PLATE_DRIFT: f64 = 0.05;

/// The same augmentation as the keypoint trainer's (background replacement, one affine warp,
/// flips, colour jitter, blur), the masks warped with the images. A frame's clean plate gets
/// the same background, warp (one camera) and jitter (one light), and a small drift of its own
/// ([`PLATE_DRIFT`]).
pub fn augment(batch: &MaskSet, config: &crate::train::AugmentConfig) -> Augmented {
    let size = batch.images.size();
    let (n, h, w) = (size[0], size[2], size[3]);
    let device = batch.images.device();
    let mut images = batch.images.shallow_clone();
    let mut plates = batch.plates.as_ref().map(|p| p.shallow_clone());
    if let Some(fg) = &batch.foreground {
        match &mut plates {
            None => images = replace_background(&images, fg, config),
            Some(plates) => {
                let background = RandomBackground::draw(&images, config);
                images = background.behind(&images, fg);
                let plate_fg = batch
                    .plate_foreground
                    .as_ref()
                    .expect("a set with plates and foregrounds has the plates' foregrounds");
                *plates = background.behind(plates, plate_fg);
            }
        }
    }
    let warp = Warp::random(n, config, device);
    let grid = warp.grid(n, h, w);
    images = images.grid_sampler(&grid, 0, 1, false);
    // Bilinear, then hard again: a warped mask stays a mask.
    let person = batch
        .person
        .grid_sampler(&grid, 0, 0, false)
        .ge(0.5)
        .to_kind(Kind::Float);
    let photometric = Photometric::draw(n, config, device);
    let plates = plates.map(|plates| {
        let drift = |shape: [i64; 4]| {
            (Tensor::rand(shape, (Kind::Float, device)) * 2.0 - 1.0) * PLATE_DRIFT
        };
        let warped = plates.grid_sampler(&grid, 0, 1, false);
        let drifted = (warped * (drift([n, 3, 1, 1]) + 1.0) + drift([n, 1, 1, 1])).clamp(0.0, 1.0);
        photometric.apply(&drifted)
    });
    Augmented {
        images: photometric.apply(&images),
        plates,
        person,
    }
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
            let part = data.narrow(start, len);
            let (images, person) = (&part.images, &part.person);
            let logits = model.logits_t(images, part.plates.as_ref(), false);
            bce += PersonSegmenter::loss(&logits, person).1.double_value(&[]) * len as f64;
            let (i, u) = iou_counts(&logits.sigmoid(), person);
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
            let Augmented {
                images,
                plates,
                person,
            } = if config.augment.enabled {
                augment(&batch, &config.augment)
            } else {
                Augmented {
                    images: batch.images,
                    plates: batch.plates,
                    person: batch.person,
                }
            };
            let logits = model.logits_t(&images, plates.as_ref(), true);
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
            plates: None,
            plate_foreground: None,
        }
    }

    /// Two bright squares of one colour on dark noise, one of them the "person"; the clean
    /// plate shows the noise and the other square (scenery) but not the person. Colour alone
    /// cannot tell which square is the person; the plate can.
    fn squares_with_scenery(n: i64, seed: i64) -> MaskSet {
        tch::manual_seed(seed);
        let plates = Tensor::rand([n, 3, 32, 32], (Kind::Float, Device::Cpu)) * 0.3;
        let images = plates.copy();
        let person = Tensor::zeros([n, 1, 32, 32], (Kind::Float, Device::Cpu));
        // Corners and which square is the person drawn at random, so that neither the
        // position nor the order of the images gives the person away.
        let draws =
            Vec::<f64>::try_from(Tensor::rand([n * 5], (Kind::Double, Device::Cpu))).unwrap();
        for i in 0..n as usize {
            let d = &draws[5 * i..5 * i + 5];
            let at = |u: f64| (u * 6.0) as i64;
            let a = (1 + at(d[0]), 1 + at(d[1]));
            let b = (16 + at(d[2]), 16 + at(d[3]));
            let (person_at, scenery_at) = if d[4] < 0.5 { (a, b) } else { (b, a) };
            let i = i as i64;
            let square = |t: &Tensor, (y, x): (i64, i64), v: f64| {
                let _ = t.get(i).narrow(1, y, 10).narrow(2, x, 10).fill_(v);
            };
            square(&plates, scenery_at, 0.9);
            square(&images, scenery_at, 0.9);
            square(&images, person_at, 0.9);
            square(&person, person_at, 1.0);
        }
        MaskSet {
            images,
            person,
            foreground: None,
            plates: Some(plates),
            plate_foreground: None,
        }
    }

    fn train_on(
        model: &PersonSegmenter,
        vs: &nn::VarStore,
        train_set: &MaskSet,
        test_set: &MaskSet,
        epochs: usize,
    ) -> Vec<SegmentEpoch> {
        let mut optimizer = Adam::new(vs, 3e-3);
        let config = TrainConfig {
            epochs,
            batch_size: 8,
            learning_rate: 3e-3,
            augment: crate::train::AugmentConfig {
                enabled: false,
                ..Default::default()
            },
            ..Default::default()
        };
        train(
            model,
            vs,
            &mut optimizer,
            train_set,
            test_set,
            &config,
            0,
            |_, _| Ok::<(), ()>(()),
        )
        .unwrap()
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
        let model = PersonSegmenter::new(&vs.root(), small(), false);
        assert_eq!(
            model.logits_t(&squares(2, 0).images, None, false).size(),
            vec![2, 1, 32, 32]
        );
        let (train_set, test_set) = (squares(16, 2), squares(6, 3));
        let history = train_on(&model, &vs, &train_set, &test_set, 40);
        let last = history.last().unwrap();
        assert!(last.test_iou > 0.8, "{history:?}");
        // Frames twice the size it learnt from, segmented at its own size and the
        // probabilities brought back: the squares are still found, at the frames' size.
        let big = |t: &Tensor| t.upsample_nearest2d([64, 64], None, None);
        let p = model.probabilities_at(&big(&test_set.images), None, [32, 32], 4);
        assert_eq!(p.size(), vec![6, 1, 64, 64]);
        let (inter, union) = iou_counts(&p.ge(0.5).to_kind(Kind::Float), &big(&test_set.person));
        assert!(inter / union > 0.75, "IoU {} at 2× size", inter / union);
        let same = model.probabilities_at(&test_set.images, None, [32, 32], 4);
        assert!(same.equal(&model.probabilities(&test_set.images, None, 4)));
    }

    #[test]
    fn the_clean_plate_tells_the_person_from_scenery_of_the_same_colour() {
        let (train_set, test_set) = (squares_with_scenery(24, 6), squares_with_scenery(8, 7));
        let iou = |clean_plate: bool| {
            tch::manual_seed(2);
            let vs = nn::VarStore::new(Device::Cpu);
            let model = PersonSegmenter::new(&vs.root(), small(), clean_plate);
            let history = train_on(&model, &vs, &train_set, &test_set, 25);
            history.last().unwrap().test_iou
        };
        let (colour_only, with_plate) = (iou(false), iou(true));
        assert!(with_plate > 0.8, "with the plate: IoU {with_plate}");
        assert!(
            colour_only < with_plate - 0.2,
            "colour alone {colour_only}, with the plate {with_plate}"
        );
    }

    #[test]
    fn a_new_plate_entry_leaves_the_colour_network_as_it_was() {
        tch::manual_seed(3);
        let colour = nn::VarStore::new(Device::Cpu);
        let colour_model = PersonSegmenter::new(&colour.root(), small(), false);
        let plate = nn::VarStore::new(Device::Cpu);
        let plate_model = PersonSegmenter::new(&plate.root(), small(), true);
        tch::no_grad(|| {
            let from = colour.variables();
            for (name, mut var) in plate.variables() {
                if let Some(src) = from.get(&name) {
                    var.copy_(src);
                } else {
                    assert!(name.starts_with("plate."), "{name}");
                }
            }
        });
        let set = squares_with_scenery(2, 8);
        let a = colour_model.logits_t(&set.images, None, false);
        let b = plate_model.logits_t(&set.images, set.plates.as_ref(), false);
        assert!(a.allclose(&b, 1e-6, 1e-6, false));
    }

    #[test]
    fn augmentation_warps_the_mask_with_the_image() {
        tch::manual_seed(4);
        let set = squares(8, 5);
        let Augmented { images, person, .. } = augment(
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
