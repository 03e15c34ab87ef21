//! `watchlearn keypoints train`: labelled images in, a keypoint model out, with per-epoch
//! metrics (CSV) and resumable checkpoints.

use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use serde::{Deserialize, Serialize};
use tch::{Kind, Tensor, nn};
use watchlearn_data::read_labelled_images;
use watchlearn_keypoints::train::{EpochMetrics, LabelledSet, TrainConfig, split, train};
use watchlearn_keypoints::{KeypointModel, KeypointModelConfig, KeypointsConfig};
use watchlearn_nn::Runtime;
use watchlearn_nn::efficientnet::load_torchvision_weights;

/// What a run directory records about itself, so `--resume` continues the same run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct RunState {
    model: KeypointModelConfig,
    train: TrainConfig,
    image_size: [i64; 2],
    epochs_done: usize,
    data: Vec<PathBuf>,
}

const CHECKPOINT: &str = "checkpoint.safetensors";
const STATE: &str = "state.json";
const METRICS: &str = "metrics.csv";

fn load_image_rgb(path: &Path) -> anyhow::Result<image::RgbImage> {
    Ok(image::open(path)
        .with_context(|| format!("cannot read image {}", path.display()))?
        .to_rgb8())
}

/// Loads every labelled image of `dirs` into one set; all images must share one size that is
/// a multiple of 32 (five stride-2 stages in the backbone).
fn load_sets(dirs: &[PathBuf], keypoints: i64) -> anyhow::Result<LabelledSet> {
    let mut images = Vec::new();
    let mut uv = Vec::new();
    let mut visible = Vec::new();
    let mut masks = Vec::new();
    let mut all_masks = true;
    let mut size = None;
    for dir in dirs {
        for item in read_labelled_images(dir)? {
            if item.keypoints.len() as i64 != keypoints {
                bail!(
                    "{}: {} keypoints per image, the model has {keypoints}",
                    dir.join("labels.jsonl").display(),
                    item.keypoints.len()
                );
            }
            let rgb = load_image_rgb(&item.rgb)?;
            let (w, h) = rgb.dimensions();
            match size {
                None => {
                    if w % 32 != 0 || h % 32 != 0 {
                        bail!(
                            "{}: {w}×{h} images; the model needs sides that are multiples of 32",
                            item.rgb.display()
                        );
                    }
                    size = Some((w, h));
                }
                Some(s) if s != (w, h) => bail!(
                    "{}: {w}×{h}, but earlier images are {}×{}",
                    item.rgb.display(),
                    s.0,
                    s.1
                ),
                Some(_) => {}
            }
            let t = Tensor::from_slice(rgb.as_raw())
                .view([h as i64, w as i64, 3])
                .permute([2, 0, 1])
                .to_kind(Kind::Float)
                / 255.0;
            images.push(t);
            for k in &item.keypoints {
                uv.extend([k.uv[0] as f32, k.uv[1] as f32]);
                let ok = k.visible && k.uv.iter().all(|v| v.is_finite());
                visible.push(if ok { 1.0f32 } else { 0.0 });
            }
            match &item.mask {
                Some(path) => {
                    let m = image::open(path)
                        .with_context(|| format!("cannot read mask {}", path.display()))?
                        .to_luma8();
                    let fg: Vec<f32> = m.as_raw().iter().map(|&l| f32::from(l != 0)).collect();
                    masks.push(Tensor::from_slice(&fg).view([1, h as i64, w as i64]));
                }
                None => all_masks = false,
            }
        }
    }
    let n = images.len() as i64;
    Ok(LabelledSet {
        images: Tensor::stack(&images, 0),
        uv: Tensor::from_slice(&uv)
            .view([n, keypoints, 2])
            .nan_to_num(0.0, None, None),
        visible: Tensor::from_slice(&visible).view([n, keypoints]),
        foreground: (all_masks && !masks.is_empty()).then(|| Tensor::stack(&masks, 0)),
    })
}

fn write_atomically(
    path: &Path,
    write: impl FnOnce(&Path) -> anyhow::Result<()>,
) -> anyhow::Result<()> {
    // Same extension as the target: libtorch picks the file format from it.
    let name = path
        .file_name()
        .map_or_else(Default::default, |n| n.to_string_lossy().to_string());
    let temp = path.with_file_name(format!(".partial-{name}"));
    write(&temp)?;
    std::fs::rename(&temp, path).with_context(|| format!("cannot write {}", path.display()))
}

/// Options of `keypoints train` that are not in the config file.
#[derive(Debug, Clone)]
pub struct TrainRequest {
    pub data: Vec<PathBuf>,
    pub out: PathBuf,
    pub resume: bool,
    pub init_weights: Option<PathBuf>,
}

/// `watchlearn keypoints train`.
pub fn train_command(
    config: &KeypointsConfig,
    request: &TrainRequest,
    runtime: &Runtime,
    quiet: bool,
) -> anyhow::Result<()> {
    let out = &request.out;
    let state_path = out.join(STATE);
    let mut state = if request.resume {
        let text = std::fs::read_to_string(&state_path).with_context(|| {
            format!(
                "--resume: cannot read {} (no run to resume there)",
                state_path.display()
            )
        })?;
        let state: RunState = serde_json::from_str(&text)
            .with_context(|| format!("{}: not a keypoint run state", state_path.display()))?;
        if state.model != config.model {
            tracing::info!(
                "resuming with the run's own model config ({:?} backbone)",
                state.model.backbone
            );
        }
        state
    } else {
        if out.join(CHECKPOINT).exists() {
            bail!(
                "{}: already holds a trained model; use --resume or another --out",
                out.display()
            );
        }
        RunState {
            model: config.model.clone(),
            train: config.train.clone(),
            image_size: [0, 0],
            epochs_done: 0,
            data: request.data.clone(),
        }
    };
    // The epoch count may be raised on resume; everything else comes from the run.
    state.train.epochs = config.train.epochs;
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    let data = load_sets(&state.data, state.model.keypoints)?;
    let size = data.images.size();
    state.image_size = [size[2], size[3]];
    let (train_idx, test_idx) = split(data.len(), state.train.test_fraction);
    let (train_set, test_set) = (data.select(&train_idx), data.select(&test_idx));
    tracing::info!(
        "{} training and {} test images of {}×{}, backbone {:?}, device {}",
        train_set.len(),
        test_set.len(),
        size[3],
        size[2],
        state.model.backbone,
        runtime.device_label()
    );
    let mut vs = nn::VarStore::new(runtime.device);
    let model = KeypointModel::new(&vs.root(), state.model.clone());
    if request.resume {
        vs.load(out.join(CHECKPOINT))
            .with_context(|| format!("cannot load {}", out.join(CHECKPOINT).display()))?;
    } else if let Some(w) = &request.init_weights {
        load_torchvision_weights(&mut vs, w)?;
    }
    let metrics_path = out.join(METRICS);
    if !request.resume || !metrics_path.exists() {
        std::fs::write(&metrics_path, format!("{}\n", EpochMetrics::CSV_HEADER))
            .with_context(|| format!("cannot write {}", metrics_path.display()))?;
    }
    let remaining = state.train.epochs.saturating_sub(state.epochs_done);
    let bar = crate::progress::bar(remaining as u64, "epochs", quiet);
    let first = state.epochs_done;
    let train_config = state.train.clone();
    let history = train(
        &model,
        &vs,
        &train_set,
        &test_set,
        &train_config,
        first,
        |m| -> anyhow::Result<()> {
            write_atomically(&out.join(CHECKPOINT), |p| {
                vs.save(p)
                    .with_context(|| format!("cannot write {}", p.display()))
            })?;
            let mut csv = std::fs::OpenOptions::new()
                .append(true)
                .open(&metrics_path)
                .with_context(|| format!("cannot write {}", metrics_path.display()))?;
            writeln!(csv, "{}", m.csv_row())?;
            state.epochs_done = m.epoch;
            let text = serde_json::to_string_pretty(&state)?;
            write_atomically(&state_path, |p| Ok(std::fs::write(p, &text)?))?;
            tracing::info!(
                "epoch {}: test PCK {:.3}, coordinate RMSE {:.2} px (train {:.3}, {:.2} px), {:.1} s",
                m.epoch,
                m.test_pck,
                m.test_coordinate_rmse_px,
                m.train_pck,
                m.train_coordinate_rmse_px,
                m.seconds
            );
            bar.inc(1);
            Ok(())
        },
    )?;
    bar.finish_and_clear();
    let Some(last) = history.last() else {
        return crate::output::println(&format!(
            "{}: already trained for {} epochs",
            out.display(),
            state.epochs_done
        ));
    };
    crate::output::println(&format!(
        "trained {} epochs ({} to {}): test PCK@{:.0}% {:.3}, test RMSE {:.2} px; model in {}",
        history.len(),
        first + 1,
        last.epoch,
        state.train.pck_fraction * 100.0,
        last.test_pck,
        last.test_coordinate_rmse_px,
        out.join(CHECKPOINT).display()
    ))
}
