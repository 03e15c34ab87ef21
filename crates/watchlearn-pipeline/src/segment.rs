//! `watchlearn segment train|eval`: the robot overlay's person segmenter trained on labelled
//! masks (the simulator's label images, from `sim images` folders or simulated episodes),
//! resumable like the keypoint trainer, and scored by IoU on images it never saw.

use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use serde::{Deserialize, Serialize};
use tch::{Kind, Tensor, nn};
use watchlearn_keypoints::KeypointModelConfig;
use watchlearn_keypoints::segment::{
    MaskSet, PersonSegmenter, SegmentConfig, SegmentEpoch, evaluate, iou_counts, train,
};
use watchlearn_keypoints::train::{TrainConfig, split_by_group};
use watchlearn_nn::Runtime;

use crate::progress::Progress;
use crate::run_folder::{KeepRow, RunFolder, RunKind, first_rows};

/// `segment train`: `segmenter.json`, `checkpoint.safetensors`, `optimizer.safetensors`,
/// `metrics.csv`.
pub const SEGMENT_RUN: RunKind = RunKind {
    record: "segmenter.json",
    holds: "a segmenter",
    noun: "segmentation run",
    command: "segment train",
};

/// The same weight file names as a keypoint run's (the two share their resume code).
const CHECKPOINT: &str = "checkpoint.safetensors";
const METRICS: &str = "metrics.csv";

/// What a segmentation run records about itself.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct SegmentRun {
    model: KeypointModelConfig,
    train: TrainConfig,
    person_label: u8,
    /// Height, width.
    image_size: [i64; 2],
    epochs_done: usize,
    data: Vec<PathBuf>,
    /// The keypoint run whose backbone it started from, or the segmentation run it fine-tuned.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    init: Option<PathBuf>,
    /// Whether the network sees each frame's clean plate (`[segment] clean_plate`).
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    clean_plate: bool,
}

/// Images and person masks of `dirs` (what `keypoints train` reads; every image needs a mask:
/// label images, or a COCO file's `segmentation`s), with each image's group for the split.
/// All images share one size, a multiple of 32. With `clean_plate`, every image's clean
/// plate too (`sim images --clean-plates` folders, episodes with plates); an image without
/// one is refused by name.
pub fn load_mask_sets(
    dirs: &[PathBuf],
    person_label: u8,
    clean_plate: bool,
) -> anyhow::Result<(MaskSet, Vec<String>)> {
    let (mut images, mut person, mut foreground, mut groups) =
        (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let (mut plates, mut plate_foreground) = (Vec::new(), Vec::new());
    let mut size = None;
    for dir in dirs {
        if dir.is_file() && dir.extension().is_some_and(|e| e == "json") {
            if clean_plate {
                bail!(
                    "{}: COCO masks name no clean plate; a segmenter with [segment] \
                     clean_plate = true learns from `sim images --clean-plates` folders or \
                     episodes with clean plates",
                    dir.display()
                );
            }
            // Real recordings' masks (COCO polygons or RLE): the person is the foreground too,
            // so background replacement keeps only the person.
            for item in watchlearn_data::read_coco_masks(dir)? {
                let rgb = crate::images::load_image_rgb(&item.rgb)?;
                let (w, h) = rgb.dimensions();
                if (w, h) != (item.width, item.height) {
                    bail!(
                        "{}: the image is {w}×{h}, {} says {}×{}",
                        item.rgb.display(),
                        dir.display(),
                        item.width,
                        item.height
                    );
                }
                crate::keypoints::check_image_size(&mut size, &item.rgb, w, h)?;
                let v: Vec<f32> = item.mask.iter().map(|&m| f32::from(u8::from(m))).collect();
                let mask = Tensor::from_slice(&v).view([1, i64::from(h), i64::from(w)]);
                foreground.push(mask.copy());
                person.push(mask);
                images.push(crate::images::rgb_tensor(&rgb));
                groups.push(item.group);
            }
            continue;
        }
        for item in crate::keypoints::labelled_items(dir)? {
            let Some(mask_path) = &item.mask else {
                bail!(
                    "{}: no mask for this image (the segmenter learns from label images: \
                     `sim images` folders or simulated episodes)",
                    item.rgb.display()
                );
            };
            let rgb = crate::images::load_image_rgb(&item.rgb)?;
            let (w, h) = rgb.dimensions();
            crate::keypoints::check_image_size(&mut size, &item.rgb, w, h)?;
            let mask = image::open(mask_path)
                .with_context(|| format!("cannot read mask {}", mask_path.display()))?
                .to_luma8();
            if mask.dimensions() != (w, h) {
                bail!(
                    "{}: {}×{} mask for a {w}×{h} image",
                    mask_path.display(),
                    mask.width(),
                    mask.height()
                );
            }
            let shape = [1, i64::from(h), i64::from(w)];
            let ids = mask.as_raw();
            let is = |f: &dyn Fn(u8) -> bool| -> Tensor {
                let v: Vec<f32> = ids.iter().map(|&l| f32::from(u8::from(f(l)))).collect();
                Tensor::from_slice(&v).view(shape)
            };
            let mut image_foreground = is(&|l| l != 0);
            if clean_plate {
                let Some(plate_path) = &item.plate else {
                    bail!(
                        "{}: no clean plate for this image ([segment] clean_plate = true; \
                         `sim images --clean-plates` writes them)",
                        item.rgb.display()
                    );
                };
                let plate = crate::images::load_image_rgb(plate_path)?;
                if plate.dimensions() != (w, h) {
                    bail!(
                        "{}: {}×{} clean plate for a {w}×{h} image",
                        plate_path.display(),
                        plate.width(),
                        plate.height()
                    );
                }
                plates.push(crate::images::rgb_tensor(&plate));
                // Without the plate's labels the background cannot be replaced behind both
                // alike: this image keeps its own (foreground everywhere).
                match &item.plate_mask {
                    Some(path) => plate_foreground.push(foreground_of(path, (w, h))?),
                    None => {
                        image_foreground = Tensor::ones(shape, (Kind::Float, tch::Device::Cpu));
                        plate_foreground.push(image_foreground.copy());
                    }
                }
            }
            person.push(is(&|l| l == person_label));
            foreground.push(image_foreground);
            images.push(crate::images::rgb_tensor(&rgb));
            groups.push(item.group.clone());
        }
    }
    if images.is_empty() {
        bail!("no labelled images in {dirs:?}");
    }
    let stack = |v: &[Tensor]| (!v.is_empty()).then(|| Tensor::stack(v, 0));
    Ok((
        MaskSet {
            images: Tensor::stack(&images, 0),
            person: Tensor::stack(&person, 0),
            foreground: Some(Tensor::stack(&foreground, 0)),
            plates: stack(&plates),
            plate_foreground: stack(&plate_foreground),
        },
        groups,
    ))
}

/// 1×H×W, 1 where the label image at `path` (of `size`) is not background.
fn foreground_of(path: &Path, (w, h): (u32, u32)) -> anyhow::Result<Tensor> {
    let mask = image::open(path)
        .with_context(|| format!("cannot read mask {}", path.display()))?
        .to_luma8();
    if mask.dimensions() != (w, h) {
        bail!(
            "{}: {}×{} mask for a {w}×{h} image",
            path.display(),
            mask.width(),
            mask.height()
        );
    }
    let v: Vec<f32> = mask
        .as_raw()
        .iter()
        .map(|&l| f32::from(u8::from(l != 0)))
        .collect();
    Ok(Tensor::from_slice(&v).view([1, i64::from(h), i64::from(w)]))
}

/// Options of `segment train` that are not in the config file.
#[derive(Debug, Clone)]
pub struct TrainRequest {
    pub data: Vec<PathBuf>,
    pub out: PathBuf,
    pub resume: bool,
    /// A run to start from: a `keypoints train` run gives the backbone (the head is new); a
    /// `segment train` run gives every weight (fine-tuning, e.g. at a larger image size: the
    /// network is fully convolutional).
    pub init_model: Option<PathBuf>,
}

/// Starts `vs` from `run`: every weight of a segmentation run (same network), or the backbone
/// of a keypoint run.
/// `segmenter` is what [`init_segmenter`] found in `run`.
fn load_init(
    vs: &nn::VarStore,
    run: &Path,
    segmenter: Option<&SegmentRun>,
    model: &KeypointModelConfig,
) -> anyhow::Result<()> {
    let Some(state) = segmenter else {
        return load_backbone(vs, run, model);
    };
    let checkpoint = run.join(CHECKPOINT);
    let saved = Tensor::read_safetensors(&checkpoint)
        .with_context(|| format!("cannot load {}", checkpoint.display()))?;
    let mut variables = vs.variables();
    // A segmenter that sees the plate may start from one that did not: its plate entry then
    // starts at zero (the network as the initial one was).
    let new_plate_entry = variables
        .keys()
        .filter(|name| name.starts_with("plate.") && !saved.iter().any(|(s, _)| s == *name))
        .count();
    if saved.len() + new_plate_entry != variables.len() {
        bail!(
            "{}: {} tensors, the segmenter has {}",
            checkpoint.display(),
            saved.len(),
            variables.len()
        );
    }
    tch::no_grad(|| -> anyhow::Result<()> {
        for (name, tensor) in &saved {
            match variables.get_mut(name) {
                Some(var) if var.size() == tensor.size() => {
                    var.copy_(tensor);
                }
                _ => bail!(
                    "{}: tensor {name} {:?} does not fit the segmenter",
                    checkpoint.display(),
                    tensor.size()
                ),
            }
        }
        Ok(())
    })?;
    tracing::info!(
        "every weight ({} tensors) from the segmenter {} ({}×{}){}",
        saved.len(),
        run.display(),
        state.image_size[1],
        state.image_size[0],
        if new_plate_entry > 0 {
            "; the clean plate's entry starts at zero"
        } else {
            ""
        }
    );
    Ok(())
}

/// The segmentation run `run` holds, if it is one (`None`: a keypoint run), refused unless its
/// network is `model`. Checked before the new run's folder is made, so that a refusal leaves
/// nothing behind.
fn init_segmenter(
    run: &Path,
    model: &KeypointModelConfig,
    clean_plate: bool,
) -> anyhow::Result<Option<SegmentRun>> {
    if !run.join(SEGMENT_RUN.record).is_file() {
        return Ok(None);
    }
    let state: SegmentRun = RunFolder::read(run, &SEGMENT_RUN)?;
    if state.clean_plate && !clean_plate {
        bail!(
            "initial segmenter {}: it sees the clean plate, the configured one does not; set \
             [segment] clean_plate = true",
            run.display()
        );
    }
    if state.model != *model {
        bail!(
            "initial segmenter {}: its network ({:?} backbone) differs from the configured one \
             ({:?}); set [segment.model] to the run's",
            run.display(),
            state.model.backbone,
            model.backbone
        );
    }
    Ok(Some(state))
}

/// Copies the backbone (`features.*`) of a keypoint run into `vs`.
fn load_backbone(vs: &nn::VarStore, run: &Path, model: &KeypointModelConfig) -> anyhow::Result<()> {
    let (_, keypoints) = crate::keypoints::load_model(run, tch::Device::Cpu)
        .with_context(|| format!("initial backbone {}", run.display()))?;
    if keypoints.config.backbone != model.backbone {
        bail!(
            "initial backbone {}: a {:?} backbone, the segmenter is configured with {:?}; set \
             [segment.model] backbone to the run's",
            run.display(),
            keypoints.config.backbone,
            model.backbone
        );
    }
    let checkpoint = run.join(CHECKPOINT);
    let saved = Tensor::read_safetensors(&checkpoint)
        .with_context(|| format!("cannot load {}", checkpoint.display()))?;
    let mut variables = vs.variables();
    let mut copied = 0;
    tch::no_grad(|| {
        for (name, tensor) in &saved {
            if name.starts_with("features.")
                && let Some(var) = variables.get_mut(name)
                && var.size() == tensor.size()
            {
                var.copy_(tensor);
                copied += 1;
            }
        }
    });
    if copied == 0 {
        bail!(
            "{}: no backbone weights to start from",
            checkpoint.display()
        );
    }
    tracing::info!("backbone ({copied} tensors) from {}", run.display());
    Ok(())
}

fn plot_curves(csv: &Path, png: &Path) -> anyhow::Result<()> {
    use crate::plots::{Series, line_panels, read_csv_rows};
    let rows = read_csv_rows(csv)?;
    let col = |i: usize| rows.iter().map(|r| (r[0], r[i])).collect::<Vec<_>>();
    line_panels(
        png,
        "epoch",
        &[
            (
                "loss",
                "BCE + Dice (train), BCE (test)",
                vec![
                    Series {
                        label: "train",
                        points: col(1),
                    },
                    Series {
                        label: "test",
                        points: col(3),
                    },
                ],
            ),
            (
                "person IoU",
                "IoU",
                vec![
                    Series {
                        label: "train",
                        points: col(2),
                    },
                    Series {
                        label: "test",
                        points: col(4),
                    },
                ],
            ),
        ],
    )
}

/// `watchlearn segment train`.
pub fn train_command(
    config: &SegmentConfig,
    request: &TrainRequest,
    runtime: &Runtime,
    progress: &dyn Progress,
) -> anyhow::Result<String> {
    let out = &request.out;
    let init_run = match (&request.init_model, request.resume) {
        (Some(run), false) => {
            let model = watchlearn_keypoints::segment::segmenter_config(config.model.clone());
            Some((run, init_segmenter(run, &model, config.clean_plate)?))
        }
        _ => None,
    };
    // A new run's data is read before its folder is made: images it cannot learn from (no
    // mask, no plate, another size) leave nothing behind.
    let fresh_data = if request.resume {
        None
    } else {
        Some(load_mask_sets(
            &request.data,
            config.person_label,
            config.clean_plate,
        )?)
    };
    let (folder, resumed) = RunFolder::open::<SegmentRun>(out, &SEGMENT_RUN, request.resume)?;
    let mut state = match resumed {
        Some(state) => state,
        None => SegmentRun {
            model: watchlearn_keypoints::segment::segmenter_config(config.model.clone()),
            train: config.train.clone(),
            person_label: config.person_label,
            image_size: [0, 0],
            epochs_done: 0,
            data: request.data.clone(),
            init: request.init_model.clone(),
            clean_plate: config.clean_plate,
        },
    };
    state.train.epochs = config.train.epochs;
    let (data, groups) = match fresh_data {
        Some(loaded) => loaded,
        None => load_mask_sets(&state.data, state.person_label, state.clean_plate)?,
    };
    let size = data.images.size();
    state.image_size = [size[2], size[3]];
    let (train_idx, test_idx) = split_by_group(&groups, state.train.test_fraction, runtime.seed);
    let (train_set, test_set) = (data.select(&train_idx), data.select(&test_idx));
    let share = data.person.mean(Kind::Double).double_value(&[]);
    tracing::info!(
        "{} training and {} test images of {}×{} ({:.1} % person pixels), backbone {:?}, device {}",
        train_set.len(),
        test_set.len(),
        size[3],
        size[2],
        share * 100.0,
        state.model.backbone,
        runtime.device_label()
    );
    tch::manual_seed(runtime.seed as i64 ^ state.epochs_done as i64);
    let mut vs = nn::VarStore::new(runtime.device);
    let model = PersonSegmenter::new(&vs.root(), state.model.clone(), state.clean_plate);
    let mut optimizer = watchlearn_nn::Adam::new(&vs, state.train.learning_rate);
    if request.resume {
        crate::keypoints::load_weights_and_optimizer(out, &mut vs, &mut optimizer)?;
    } else if let Some((run, segmenter)) = &init_run {
        load_init(&vs, run, segmenter.as_ref(), &state.model)?;
    }
    let metrics = folder.log(
        METRICS,
        SegmentEpoch::CSV_HEADER,
        request
            .resume
            .then_some(&first_rows(state.epochs_done) as KeepRow),
    )?;
    let remaining = state.train.epochs.saturating_sub(state.epochs_done);
    let bar = progress.bar(remaining as u64, "epochs");
    let first = state.epochs_done;
    let train_config = state.train.clone();
    let history = train(
        &model,
        &vs,
        &mut optimizer,
        &train_set,
        &test_set,
        &train_config,
        first,
        |m, optimizer| -> anyhow::Result<()> {
            crate::keypoints::save_weights_and_optimizer(&folder, &vs, optimizer)?;
            metrics.append(&m.csv_row())?;
            plot_curves(metrics.path(), &out.join("curves.png"))?;
            state.epochs_done = m.epoch;
            folder.save_record(&state)?;
            tracing::info!(
                "epoch {}: test IoU {:.3} (train {:.3}), loss {:.4}, {:.1} s",
                m.epoch,
                m.test_iou,
                m.train_iou,
                m.train_loss,
                m.seconds
            );
            bar.inc(1);
            crate::progress::stop_point(progress)?;
            Ok(())
        },
    )?;
    bar.finish();
    let Some(last) = history.last() else {
        return Ok(format!(
            "{}: already trained for {} epochs",
            out.display(),
            state.epochs_done
        ));
    };
    Ok(format!(
        "trained {} epochs ({} to {}): test person IoU {:.3} (train {:.3}); segmenter in {}",
        history.len(),
        first + 1,
        last.epoch,
        last.test_iou,
        last.train_iou,
        out.display()
    ))
}

/// A trained segmenter, loaded.
#[derive(Debug)]
pub struct Segmenter {
    _vs: nn::VarStore,
    model: PersonSegmenter,
    /// Height, width it learnt from.
    pub image_size: [i64; 2],
    device: tch::Device,
}

impl Segmenter {
    pub fn load(run: &Path, device: tch::Device) -> anyhow::Result<Self> {
        let state: SegmentRun = RunFolder::read(run, &SEGMENT_RUN)?;
        let mut vs = nn::VarStore::new(device);
        let model = PersonSegmenter::new(&vs.root(), state.model, state.clean_plate);
        let checkpoint = run.join(CHECKPOINT);
        vs.load(&checkpoint)
            .with_context(|| format!("cannot load {}", checkpoint.display()))?;
        Ok(Self {
            _vs: vs,
            model,
            image_size: state.image_size,
            device,
        })
    }

    /// Person probability N×1×H×W (CPU) for images N×3×H×W in [0, 1]. Frames of another
    /// size than the segmenter learnt from are segmented at its size (antialiased resize) and
    /// the probabilities resized back: the network sees the person at the scale it learnt,
    /// and a frame 2× its size costs a quarter of what segmenting it whole would (the robot
    /// overlay at 256² with a 128² segmenter, `watchlearn bench overlay`).
    ///
    /// `plates` (N×3×H×W, each image's clean plate) are read by a segmenter that
    /// [`Self::takes_plate`]; it panics without them (callers check first).
    pub fn probabilities(&self, images: &Tensor, plates: Option<&Tensor>) -> Tensor {
        let on_device = |t: &Tensor| t.to_device(self.device).to_kind(Kind::Float);
        let plates = plates.map(on_device);
        self.model
            .probabilities_at(&on_device(images), plates.as_ref(), self.image_size, 16)
            .to_device(tch::Device::Cpu)
    }

    /// Whether the segmenter sees each frame's clean plate.
    pub fn takes_plate(&self) -> bool {
        self.model.takes_plate()
    }

    /// Whether frames of `width`×`height` can be segmented: the segmenter's aspect ratio
    /// (within 1 %), so that resizing to its size does not stretch the person.
    pub fn takes(&self, width: u32, height: u32) -> bool {
        let [sh, sw] = self.image_size;
        let frame = f64::from(width) / f64::from(height);
        let own = sw as f64 / sh as f64;
        (frame / own - 1.0).abs() < 0.01
    }

    /// [`Self::probabilities`] for frames of any shape from a camera of vertical focal length
    /// `focal_px`: frames of the segmenter's aspect ratio are resized to its size as before;
    /// any other (640×480, 848×480 for a square segmenter) is resized by the ratio of focal
    /// lengths (the person at the scale the segmenter learnt, not stretched), padded by
    /// repeating its edges to the network's stride, and the probabilities of the frame's own
    /// region resized back.
    pub fn probabilities_for(
        &self,
        images: &Tensor,
        plates: Option<&Tensor>,
        focal_px: f64,
    ) -> Tensor {
        let shape = images.size();
        let (h, w) = (shape[2], shape[3]);
        if self.takes(w as u32, h as u32) {
            return self.probabilities(images, plates);
        }
        use watchlearn_keypoints::scale::{Resample, Rescale, learnt_focal_px};
        // The learnt focal length of the segmenter's square training frames, over its height.
        let rescale = Rescale::for_frame([w, h], focal_px, learnt_focal_px(self.image_size[0]));
        let on_device = |t: &Tensor| t.to_device(self.device).to_kind(Kind::Float);
        let input = rescale.apply(&on_device(images), Resample::Area);
        let input_plates = plates.map(|p| rescale.apply(&on_device(p), Resample::Area));
        let [cw, ch] = rescale.content;
        tch::no_grad(|| {
            self.model
                .probabilities_at(
                    &input,
                    input_plates.as_ref(),
                    [rescale.input[1], rescale.input[0]],
                    16,
                )
                .narrow(2, 0, ch)
                .narrow(3, 0, cw)
                .upsample_bilinear2d([h, w], false, None, None)
                .to_device(tch::Device::Cpu)
        })
    }

    /// One boolean mask per image (probability ≥ 0.5), row-major, for frames from a camera of
    /// vertical focal length `focal_px` ([`Self::probabilities_for`]).
    pub fn masks(&self, images: &Tensor, plates: Option<&Tensor>, focal_px: f64) -> Vec<Vec<bool>> {
        let p = self
            .probabilities_for(images, plates, focal_px)
            .ge(0.5)
            .to_kind(Kind::Uint8);
        let n = p.size()[0];
        (0..n)
            .map(|i| {
                let v = Vec::<u8>::try_from(p.get(i).flatten(0, -1)).expect("a byte vector");
                v.into_iter().map(|b| b != 0).collect()
            })
            .collect()
    }
}

/// `watchlearn segment eval`: person IoU of a segmenter on labelled images (all of them);
/// with `errors` = (PNG, n), also the n images with the lowest IoU drawn into the PNG.
pub fn eval_command(
    run: &Path,
    data: &[PathBuf],
    errors: Option<(&Path, usize)>,
    runtime: &Runtime,
) -> anyhow::Result<String> {
    let state: SegmentRun = RunFolder::read(run, &SEGMENT_RUN)?;
    let segmenter = Segmenter::load(run, runtime.device)?;
    let (set, _) = load_mask_sets(data, state.person_label, state.clean_plate)?;
    let size = set.images.size();
    let (height, width) = (size[2], size[3]);
    if !segmenter.takes(width as u32, height as u32) {
        bail!(
            "{}: {width}×{height} images, the segmenter learnt from {}×{} (another aspect ratio)",
            data[0].display(),
            segmenter.image_size[1],
            segmenter.image_size[0]
        );
    }
    // At another size the IoU is the overlay's (segmented at the learnt size, resized back);
    // the BCE is the network's own, so it needs images of the learnt size.
    let bce = if [height, width] == segmenter.image_size {
        let (bce, _) = evaluate(&segmenter.model, &set.to_device(runtime.device), 16);
        format!(", BCE {bce:.4}")
    } else {
        format!(
            " (segmented at {}×{})",
            segmenter.image_size[1], segmenter.image_size[0]
        )
    };
    let probabilities = segmenter.probabilities(&set.images, set.plates.as_ref());
    let (inter, union) = iou_counts(&probabilities, &set.person);
    let drawn = match errors {
        Some((png, n)) => {
            draw_worst(&set, &probabilities, n, png)?;
            format!("; the {n} worst in {}", png.display())
        }
        None => String::new(),
    };
    Ok(format!(
        "person IoU {:.3} over {} images of {width}×{height} ({inter:.0} of {union:.0} pixels){bce}{drawn}",
        inter / union.max(1.0),
        set.len()
    ))
}

/// The `n` images of `set` with the lowest IoU, one row each: the image, then its errors over
/// the dimmed image (green: person found, red: taken for the person wrongly, blue: missed),
/// written atomically to `png`.
fn draw_worst(set: &MaskSet, probabilities: &Tensor, n: usize, png: &Path) -> anyhow::Result<()> {
    let predicted = probabilities.ge(0.5);
    let truth = set.person.ge(0.5);
    let inter =
        predicted
            .logical_and(&truth)
            .sum_dim_intlist([1i64, 2, 3].as_slice(), false, Kind::Double);
    let union =
        predicted
            .logical_or(&truth)
            .sum_dim_intlist([1i64, 2, 3].as_slice(), false, Kind::Double);
    let iou = Vec::<f64>::try_from(inter / union.clamp_min(1.0))?;
    let mut order: Vec<usize> = (0..iou.len()).collect();
    order.sort_by(|&a, &b| iou[a].total_cmp(&iou[b]));
    order.truncate(n.max(1));
    let size = set.images.size();
    let (h, w) = (size[2] as u32, size[3] as u32);
    let mut grid = image::RgbImage::new(2 * w, h * order.len() as u32);
    for (row, &i) in order.iter().enumerate() {
        let rgb = (set.images.get(i as i64).clamp(0.0, 1.0) * 255.0)
            .round()
            .to_kind(Kind::Uint8)
            .permute([1, 2, 0])
            .contiguous();
        let rgb = Vec::<u8>::try_from(rgb.flatten(0, -1))?;
        let flat = |t: &Tensor| -> anyhow::Result<Vec<bool>> {
            Ok(
                Vec::<u8>::try_from(t.get(i as i64).to_kind(Kind::Uint8).flatten(0, -1))?
                    .into_iter()
                    .map(|b| b != 0)
                    .collect(),
            )
        };
        let (p, t) = (flat(&predicted)?, flat(&truth)?);
        for y in 0..h {
            for x in 0..w {
                let k = (y * w + x) as usize;
                let px = [rgb[3 * k], rgb[3 * k + 1], rgb[3 * k + 2]];
                let y0 = row as u32 * h + y;
                grid.put_pixel(x, y0, image::Rgb(px));
                let dim = px.map(|c| c / 3);
                let error = match (p[k], t[k]) {
                    (true, true) => [0, 200, 0],
                    (true, false) => [230, 0, 0],
                    (false, true) => [0, 80, 255],
                    (false, false) => dim,
                };
                grid.put_pixel(w + x, y0, image::Rgb(error));
            }
        }
    }
    crate::io::write_atomically(png, |temp| {
        grid.save_with_format(temp, image::ImageFormat::Png)
            .with_context(|| format!("cannot write {}", png.display()))
    })
}
