//! `watchlearn keypoints train`: labelled images in, a keypoint model out, with per-epoch
//! metrics (CSV) and resumable checkpoints.

use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use serde::{Deserialize, Serialize};
use tch::{Kind, Tensor, nn};
use watchlearn_data::read_labelled_images;
use watchlearn_keypoints::refine::{RefineConfig, RefineSpec, detection_centre};
use watchlearn_keypoints::train::{EpochMetrics, LabelledSet, TrainConfig, split_by_group, train};
use watchlearn_keypoints::{KeypointModel, KeypointModelConfig, KeypointsConfig};
use watchlearn_nn::Runtime;
use watchlearn_nn::efficientnet::load_torchvision_weights;

use crate::progress::Progress;
use crate::run_folder::{KEYPOINT_RUN, KeepRow, RunFolder, first_rows};

/// What a run directory records about itself, so `--resume` continues the same run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct RunState {
    model: KeypointModelConfig,
    train: TrainConfig,
    image_size: [i64; 2],
    epochs_done: usize,
    data: Vec<PathBuf>,
    /// Set for a refine model (crop-and-refine's second pass): what crops it learnt from.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    refine: Option<RefineSpec>,
    /// The run it was fine-tuned from (`--init-model`), as given then: what a module made of
    /// it names as the model it improves on.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    init_model: Option<PathBuf>,
    /// The COCO keypoint files among `data` as they were when training began (a labelling
    /// page goes on changing its file).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    labels: Vec<LabelsFile>,
    /// The images those files labelled then (absolute): what held-out labels must not hold.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    labelled_images: Vec<PathBuf>,
}

/// A labels file as a model was made from it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LabelsFile {
    /// Where it was (absolute).
    pub file: PathBuf,
    pub sha256: String,
    /// Labelled images in it.
    pub images: usize,
}

impl LabelsFile {
    /// The COCO keypoint file `path` as it is now.
    pub fn of(path: &Path) -> anyhow::Result<Self> {
        let bytes =
            std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))?;
        Ok(Self {
            file: std::path::absolute(path)?,
            sha256: crate::stages::sha256_hex(&bytes),
            images: watchlearn_data::read_coco_keypoints(path)?.len(),
        })
    }
}

const CHECKPOINT: &str = "checkpoint.safetensors";
const OPTIMIZER: &str = "optimizer.safetensors";
const METRICS: &str = "metrics.csv";

/// Labelled images of a path: a COCO keypoint `.json` file, a folder with `labels.jsonl` (from
/// `sim images`), a simulated episode (every other frame of every camera, ground-truth
/// keypoints), or a folder of such episodes.
pub fn labelled_items(dir: &Path) -> anyhow::Result<Vec<watchlearn_data::LabelledImage>> {
    if dir.is_file() && dir.extension().is_some_and(|e| e == "json") {
        return Ok(watchlearn_data::read_coco_keypoints(dir)?);
    }
    if !dir.is_dir() {
        bail!("{}: no such directory", dir.display());
    }
    if dir.join("labels.jsonl").is_file() {
        return Ok(read_labelled_images(dir)?);
    }
    let episodes = if dir.join("meta.json").is_file() {
        vec![dir.to_path_buf()]
    } else {
        watchlearn_data::list_episodes(dir)?
    };
    if episodes.is_empty() {
        bail!("{}: neither labels.jsonl nor episodes", dir.display());
    }
    let mut items = Vec::new();
    for path in episodes {
        let ep = watchlearn_data::Episode::open(&path)?;
        // A full-resolution twin is another size of the same frames: it is the refine pass's
        // input, not more labelled images of the camera's scale.
        for camera in ep.meta.views() {
            let plate = path
                .join(&camera.name)
                .join(watchlearn_data::episode::CLEAN_PLATE_DIR);
            for (i, frame) in ep.frames.iter().enumerate().step_by(2) {
                let Some(kps) = frame.keypoints_2d.get(&camera.name) else {
                    bail!(
                        "{}: frame {i} has no keypoints for camera {}",
                        path.display(),
                        camera.name
                    );
                };
                let file = format!("{i:06}.png");
                items.push(watchlearn_data::LabelledImage {
                    rgb: path.join(&camera.name).join("rgb").join(&file),
                    depth: None,
                    mask: camera
                        .has_labels
                        .then(|| path.join(&camera.name).join("labels").join(&file)),
                    plate: Some(plate.join("rgb.png")).filter(|p| p.is_file()),
                    plate_mask: None,
                    camera: camera.name.clone(),
                    group: path.display().to_string(),
                    keypoint_names: ep.meta.keypoint_names.clone(),
                    keypoints: kps
                        .iter()
                        .map(|k| watchlearn_data::LabelledKeypoint {
                            uv: k.uv,
                            depth_m: k.depth_m,
                            visible: k.visible,
                        })
                        .collect(),
                    hand_box: None,
                });
            }
        }
    }
    Ok(items)
}

/// Refuses an image of another size than the first (`size`, set by it), or a first one whose
/// sides are not multiples of 32 (five stride-2 stages in the backbone).
pub(crate) fn check_image_size(
    size: &mut Option<(u32, u32)>,
    path: &Path,
    w: u32,
    h: u32,
) -> anyhow::Result<()> {
    match *size {
        None if !w.is_multiple_of(32) || !h.is_multiple_of(32) => bail!(
            "{}: {w}×{h} images; the model needs sides that are multiples of 32",
            path.display()
        ),
        None => *size = Some((w, h)),
        Some(s) if s != (w, h) => bail!(
            "{}: {w}×{h}, but earlier images are {}×{}",
            path.display(),
            s.0,
            s.1
        ),
        Some(_) => {}
    }
    Ok(())
}

/// Loads every labelled image of `dirs` into one set, with each image's group (scene or
/// episode, for the split); all images must share one size that is a multiple of 32 (five
/// stride-2 stages in the backbone).
fn load_sets(dirs: &[PathBuf], keypoints: i64) -> anyhow::Result<(LabelledSet, Vec<String>)> {
    let mut images = Vec::new();
    let mut uv = Vec::new();
    let mut visible = Vec::new();
    let mut masks = Vec::new();
    let mut groups = Vec::new();
    let mut all_masks = true;
    let mut size = None;
    let mut names: Option<Vec<String>> = None;
    for dir in dirs {
        for item in labelled_items(dir)? {
            match &names {
                None => names = Some(item.keypoint_names.clone()),
                Some(n) if *n != item.keypoint_names => bail!(
                    "{}: keypoints {:?}, but earlier images have {n:?}",
                    item.rgb.display(),
                    item.keypoint_names
                ),
                Some(_) => {}
            }
            if item.keypoints.len() as i64 != keypoints {
                bail!(
                    "{}: {} keypoints per image, the model has {keypoints}",
                    dir.display(),
                    item.keypoints.len()
                );
            }
            let rgb = crate::images::load_image_rgb(&item.rgb)?;
            let (w, h) = rgb.dimensions();
            check_image_size(&mut size, &item.rgb, w, h)?;
            images.push(crate::images::rgb_tensor(&rgb));
            groups.push(item.group.clone());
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
    let set = LabelledSet {
        images: Tensor::stack(&images, 0),
        uv: Tensor::from_slice(&uv)
            .view([n, keypoints, 2])
            .nan_to_num(0.0, None, None),
        visible: Tensor::from_slice(&visible).view([n, keypoints]),
        foreground: (all_masks && !masks.is_empty()).then(|| Tensor::stack(&masks, 0)),
    };
    Ok((set, groups))
}

/// Training curves from `metrics.csv` (like the paper's Figs. 4–5): heat-map MSE, coordinate
/// error and PCK, train and test, per epoch.
fn plot_curves(csv: &Path, png: &Path) -> anyhow::Result<()> {
    use crate::plots::{Series, line_panels, read_csv_rows};
    let rows = read_csv_rows(csv)?;
    let col = |i: usize| rows.iter().map(|r| (r[0], r[i])).collect::<Vec<_>>();
    let pair = |train: usize, test: usize| {
        vec![
            Series {
                label: "train",
                points: col(train),
            },
            Series {
                label: "test",
                points: col(test),
            },
        ]
    };
    line_panels(
        png,
        "epoch",
        &[
            ("heat-map MSE", "MSE", pair(1, 4)),
            ("coordinate error", "RMSE (px)", pair(2, 5)),
            ("accuracy", "PCK", pair(3, 6)),
        ],
    )
}

/// Options of `keypoints train` that are not in the config file.
#[derive(Debug, Clone)]
pub struct TrainRequest {
    pub data: Vec<PathBuf>,
    pub out: PathBuf,
    pub resume: bool,
    pub init_weights: Option<PathBuf>,
    /// Start from the weights of an earlier `keypoints train` run (a pre-trained module) and
    /// fine-tune; its model config must be the one configured.
    pub init_model: Option<PathBuf>,
    /// Train a refine model: on hand-centred crops of the (full-resolution) labelled images,
    /// drawn as this config says.
    pub refine: Option<RefineConfig>,
}

/// Loads a pre-trained run's weights into `vs`, refusing a run of another architecture.
fn load_initial_model(
    vs: &mut nn::VarStore,
    run: &Path,
    model: &watchlearn_keypoints::KeypointModelConfig,
) -> anyhow::Result<()> {
    let state: RunState = RunFolder::read(run, &KEYPOINT_RUN)
        .with_context(|| format!("initial model {}", run.display()))?;
    if &state.model != model {
        bail!(
            "initial model {}: trained with another model config ({:?} backbone) than the one \
             configured ({:?}); set [keypoints.model] to the run's",
            run.display(),
            state.model.backbone,
            model.backbone
        );
    }
    let checkpoint = run.join(CHECKPOINT);
    vs.load(&checkpoint)
        .with_context(|| format!("cannot load {}", checkpoint.display()))?;
    tracing::info!("starting from the weights of {}", run.display());
    Ok(())
}

/// A keypoint or segmentation run's weights and Adam state, for `--resume`.
pub(crate) fn load_weights_and_optimizer(
    run: &Path,
    vs: &mut nn::VarStore,
    optimizer: &mut watchlearn_nn::Adam,
) -> anyhow::Result<()> {
    let checkpoint = run.join(CHECKPOINT);
    vs.load(&checkpoint)
        .with_context(|| format!("cannot load {}", checkpoint.display()))?;
    let path = run.join(OPTIMIZER);
    optimizer
        .load(&path)
        .with_context(|| format!("cannot load the optimizer state {}", path.display()))
}

/// Saves what [`load_weights_and_optimizer`] reads, both files renamed into place together.
pub(crate) fn save_weights_and_optimizer(
    folder: &RunFolder,
    vs: &nn::VarStore,
    optimizer: &watchlearn_nn::Adam,
) -> anyhow::Result<()> {
    folder.save_files(&[
        (CHECKPOINT, &|p: &Path| Ok(vs.save(p)?)),
        (OPTIMIZER, &|p: &Path| Ok(optimizer.save(p)?)),
    ])
}

/// `watchlearn keypoints train`.
pub fn train_command(
    config: &KeypointsConfig,
    request: &TrainRequest,
    runtime: &Runtime,
    progress: &dyn Progress,
) -> anyhow::Result<String> {
    let out = &request.out;
    let (folder, resumed) = RunFolder::open::<RunState>(out, &KEYPOINT_RUN, request.resume)?;
    let fresh = resumed.is_none();
    let mut state = match resumed {
        Some(state) => {
            if state.data != request.data {
                tracing::warn!(
                    "resuming on the run's own data ({} folders), not the data given now",
                    state.data.len()
                );
            }
            if state.model != config.model {
                tracing::info!(
                    "resuming with the run's own model config ({:?} backbone)",
                    state.model.backbone
                );
            }
            state
        }
        None => RunState {
            // Fine-tuning keeps the initial model's architecture, whatever is configured.
            model: match &request.init_model {
                Some(run) => {
                    RunFolder::read::<RunState>(run, &KEYPOINT_RUN)
                        .with_context(|| format!("initial model {}", run.display()))?
                        .model
                }
                None => config.model.clone(),
            },
            train: config.train.clone(),
            image_size: [0, 0],
            epochs_done: 0,
            data: request.data.clone(),
            refine: None,
            init_model: match &request.init_model {
                Some(run) => Some(std::path::absolute(run)?),
                None => None,
            },
            labels: Vec::new(),
            labelled_images: Vec::new(),
        },
    };
    // The epoch count may be raised on resume; everything else comes from the run.
    state.train.epochs = config.train.epochs;
    if let Some(held) = state.data.iter().find(|p| is_held_out_labels(p)) {
        bail!(
            "{}: held-out labels are never trained on (they check the fine-tune); give the \
             labels file beside it",
            held.display()
        );
    }
    if fresh {
        // A file given more than once (to weigh it) was still tuned on once.
        let mut seen = std::collections::BTreeSet::new();
        for path in &state.data {
            if path.is_file()
                && path.extension().is_some_and(|e| e == "json")
                && seen.insert(std::path::absolute(path)?)
            {
                state.labels.push(LabelsFile::of(path)?);
                for image in watchlearn_data::read_coco_keypoints(path)? {
                    state.labelled_images.push(std::path::absolute(&image.rgb)?);
                }
            }
        }
    }
    let (mut data, mut groups) = load_sets(&state.data, state.model.keypoints)?;
    if let Some(refine) = &request.refine {
        refine.validate()?;
        let full = data.images.size();
        if full[2] < refine.crop_px || full[3] < refine.crop_px {
            bail!(
                "{}: {}×{} images are smaller than the refine crop of {} px",
                state.data[0].display(),
                full[3],
                full[2],
                refine.crop_px
            );
        }
        let (crops, sources) = watchlearn_keypoints::refine::hand_crops(
            &data,
            refine.crop_px,
            refine.jitter_px,
            refine.crops_per_image,
            runtime.seed,
        );
        tracing::info!(
            "refine: {} crops of {} px from {} images of {}×{}",
            crops.len(),
            refine.crop_px,
            data.len(),
            full[3],
            full[2]
        );
        groups = sources.iter().map(|&i| groups[i].clone()).collect();
        data = crops;
        state.refine = Some(RefineSpec {
            crop_px: refine.crop_px,
            frame_size: [full[3], full[2]],
        });
    }
    let size = data.images.size();
    state.image_size = [size[2], size[3]];
    let (train_idx, test_idx) = split_by_group(&groups, state.train.test_fraction, runtime.seed);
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
    // Seeded here, not only at start-up: inside `watchlearn run` earlier stages draw from the
    // same generator, so the weights would depend on which stages ran (or were cached) first.
    tch::manual_seed(runtime.seed as i64 ^ state.epochs_done as i64);
    let mut vs = nn::VarStore::new(runtime.device);
    let model = KeypointModel::new(&vs.root(), state.model.clone());
    let mut optimizer = watchlearn_nn::Adam::new(&vs, state.train.learning_rate);
    if request.resume {
        load_weights_and_optimizer(out, &mut vs, &mut optimizer)?;
    } else if let Some(run) = &request.init_model {
        load_initial_model(&mut vs, run, &state.model)?;
    } else if let Some(w) = &request.init_weights {
        load_torchvision_weights(&mut vs, w)?;
    }
    let metrics = folder.log(
        METRICS,
        EpochMetrics::CSV_HEADER,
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
            save_weights_and_optimizer(&folder, &vs, optimizer)?;
            metrics.append(&m.csv_row())?;
            plot_curves(metrics.path(), &out.join("curves.png"))?;
            state.epochs_done = m.epoch;
            folder.save_record(&state)?;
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
            crate::progress::stop_point(progress)?;
            Ok(())
        },
    )?;
    bar.finish();
    plot_curves(metrics.path(), &out.join("curves.png"))?;
    let Some(last) = history.last() else {
        return Ok(format!(
            "{}: already trained for {} epochs",
            out.display(),
            state.epochs_done
        ));
    };
    Ok(format!(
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

/// How the camera's axes are turned into the robot's: `naive` takes the camera as set up by
/// eye to be exactly where it was meant to be (the nominal pose, the paper's mode); `calibrated`
/// uses the measured extrinsics in the episode's metadata.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum FrameMode {
    Naive,
    Calibrated,
    /// Naive, levelled by the table plane fitted (RANSAC) in the first depth frame: corrects the
    /// by-eye tilt without any calibration, not the heading.
    Levelled,
}

impl FrameMode {
    pub const ALL: [FrameMode; 3] = [Self::Naive, Self::Calibrated, Self::Levelled];

    pub fn name(self) -> &'static str {
        match self {
            Self::Naive => "naive",
            Self::Calibrated => "calibrated",
            Self::Levelled => "levelled",
        }
    }
}

impl std::str::FromStr for FrameMode {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        Self::ALL
            .into_iter()
            .find(|m| m.name() == s)
            .ok_or_else(|| {
                format!("unknown frame mode '{s}' (expected naive, calibrated or levelled)")
            })
    }
}

/// Rotation from the camera frame to the robot (world) frame for `mode`.
fn robot_from_camera(
    episode: &watchlearn_data::Episode,
    camera: &watchlearn_data::CameraMeta,
    mode: FrameMode,
) -> anyhow::Result<nalgebra::Matrix3<f64>> {
    let actual = camera.camera_to_world.to_isometry().rotation;
    // The perturbation was applied as nominal · exp(tilt) to the true pose (which an estimated
    // `camera_to_world` only approximates); undo it to get the nominal pose.
    let applied = camera
        .true_camera_to_world
        .as_ref()
        .map_or(actual, |truth| truth.to_isometry().rotation);
    let nominal = match camera.jitter {
        Some((tilt, _)) => {
            applied
                * nalgebra::UnitQuaternion::from_scaled_axis(nalgebra::Vector3::from(tilt))
                    .inverse()
        }
        None => applied,
    };
    let rotation = match mode {
        FrameMode::Naive => nominal,
        FrameMode::Calibrated => actual,
        FrameMode::Levelled => {
            let depth = episode.depth_mm(&camera.name, 0)?.into_raw();
            let plane =
                watchlearn_keypoints::level::fit_plane(&depth, &camera.intrinsics, 300, 0.01)
                    .with_context(|| {
                        format!(
                            "{}: too little depth in frame 0 to find the table",
                            episode.dir.display()
                        )
                    })?;
            watchlearn_keypoints::level::level(&nominal, &plane.normal)
        }
    };
    Ok(rotation.to_rotation_matrix().into_inner())
}

/// A trained model from a `keypoints train` run directory.
pub fn load_model(
    run: &Path,
    device: tch::Device,
) -> anyhow::Result<(nn::VarStore, KeypointModel)> {
    let (vs, model, _) = load_run(run, device)?;
    Ok((vs, model))
}

/// A trained model from a `keypoints train` run directory, with the width and height of the
/// images it learnt from.
pub fn load_model_and_size(
    run: &Path,
    device: tch::Device,
) -> anyhow::Result<(nn::VarStore, KeypointModel, [i64; 2])> {
    let (vs, model, state) = load_run(run, device)?;
    let [h, w] = state.image_size;
    Ok((vs, model, [w, h]))
}

/// A refine model (`keypoints train --refine`) and the crops it was trained on.
pub fn load_refine_model(run: &Path, device: tch::Device) -> anyhow::Result<RefineModel> {
    let (weights, model, state) = load_run(run, device)?;
    let Some(spec) = state.refine else {
        bail!(
            "{}: a coarse keypoint model, not a refine model (train one with `keypoints train --refine`)",
            run.join(KEYPOINT_RUN.record).display()
        );
    };
    Ok(RefineModel {
        _weights: weights,
        model,
        spec,
    })
}

/// The second pass of crop-and-refine, loaded.
#[derive(Debug)]
pub struct RefineModel {
    _weights: nn::VarStore,
    pub model: KeypointModel,
    pub spec: RefineSpec,
}

impl RefineModel {
    /// The focal length of the full-resolution frames it learnt from, pixels.
    pub fn learnt_focal_px(&self) -> f64 {
        watchlearn_keypoints::scale::learnt_focal_px(self.spec.frame_size[1])
    }
}

fn load_run(
    run: &Path,
    device: tch::Device,
) -> anyhow::Result<(nn::VarStore, KeypointModel, RunState)> {
    let state: RunState = RunFolder::read(run, &KEYPOINT_RUN)?;
    let mut vs = nn::VarStore::new(device);
    let model = KeypointModel::new(&vs.root(), state.model.clone());
    let checkpoint = run.join(CHECKPOINT);
    vs.load(&checkpoint)
        .with_context(|| format!("cannot load {}", checkpoint.display()))?;
    Ok((vs, model, state))
}

/// Tracks one camera of an episode, whatever its frame size: each frame is seen at the scale
/// the coarse model learnt (resized by the ratio of focal lengths and padded to the backbone's
/// stride, `watchlearn_keypoints::scale`) and the detections are mapped back to the frame's
/// pixels. With `refine`, each frame's keypoints are located again in a window centred on the
/// coarse detections, read at the refine model's scale from the camera's full-resolution twin
/// (`<camera>_full`, the simulator's) or, without one, from the frame itself; depth is read
/// there, and the coordinates are reported in the camera's pixels. Fails on one line when too
/// few frames show a hand (`[keypoints.track] min_hand_fraction`).
pub fn track_episode(
    models: TrackModels,
    device: tch::Device,
    episode: &watchlearn_data::Episode,
    camera: &str,
    config: &watchlearn_keypoints::track::TrackConfig,
) -> anyhow::Result<(
    Vec<Vec<watchlearn_keypoints::track::TrackedKeypoint>>,
    watchlearn_keypoints::track::HandFrames,
)> {
    let (track, hands) = track_frames(models, device, episode, camera, config)?;
    if !hands.enough(config) {
        bail!(
            "{}: camera {camera}: a confident hand in {} of {} frames (fewer than {:.0} %): is the person's hand in view, and is the keypoint model made for such images?",
            episode.dir.display(),
            hands.confident,
            hands.frames,
            config.min_hand_fraction * 100.0
        );
    }
    Ok((track, hands))
}

/// [`track_episode`] without the refusal: the track and how many frames showed a hand (for
/// `keypoints eval`, which measures every frame against the simulator's truth).
pub fn track_frames(
    models: TrackModels,
    device: tch::Device,
    episode: &watchlearn_data::Episode,
    camera: &str,
    config: &watchlearn_keypoints::track::TrackConfig,
) -> anyhow::Result<(
    Vec<Vec<watchlearn_keypoints::track::TrackedKeypoint>>,
    watchlearn_keypoints::track::HandFrames,
)> {
    use watchlearn_keypoints::track::{HandFrames, lift_and_filter};
    config.validate()?;
    let meta = episode
        .meta
        .camera(camera)
        .with_context(|| format!("{}: no camera '{camera}'", episode.dir.display()))?;
    let k = meta.intrinsics;
    let (detections, depths, source) = match models {
        TrackModels::Heatmap {
            coarse,
            coarse_focal_px,
            refine,
        } => heatmap_detections(
            coarse,
            coarse_focal_px,
            refine,
            device,
            episode,
            meta,
            config,
        )?,
        TrackModels::Landmarks(landmarker) => {
            let (detections, depths) = landmark_detections(landmarker, episode, camera)?;
            (detections, depths, None)
        }
    };
    let twin = source.unwrap_or_else(|| meta.clone());
    let hands = HandFrames::of(&detections, config);
    // Lifted at the source's resolution (same pose, so the same camera frame), then reported
    // in the camera's pixels.
    let to_source = f64::from(twin.intrinsics.width) / f64::from(k.width);
    let mut track = lift_and_filter(&detections, &depths, &twin.intrinsics, config);
    if to_source != 1.0 {
        for frame in &mut track {
            for kp in frame {
                kp.uv = [kp.uv[0] / to_source, kp.uv[1] / to_source];
            }
        }
    }
    Ok((track, hands))
}

/// Per frame: the three keypoints with their confidences, in the pixels of the frames depth
/// is read from.
type Detections = Vec<Vec<([f64; 2], f64)>>;

/// The hand landmark model over a recording, as MediaPipe tracks: a frame's window from the
/// previous frame's landmarks while the hand stays present, else a search of the frame. Every
/// frame at its own size; depth from the camera's own frames.
fn landmark_detections(
    landmarker: &watchlearn_keypoints::landmark::HandLandmarker,
    episode: &watchlearn_data::Episode,
    camera: &str,
) -> anyhow::Result<(Detections, Vec<Vec<u16>>)> {
    let mut detections = Vec::with_capacity(episode.len());
    let mut depths = Vec::with_capacity(episode.len());
    let mut previous = None;
    for i in 0..episode.len() {
        let found = landmarker.next_frame(&episode.rgb(camera, i)?, previous)?;
        previous = found;
        detections.push(match found {
            Some(f) => f.keypoints().to_vec(),
            None => vec![([f64::NAN; 2], 0.0); 3],
        });
        depths.push(episode.depth_mm(camera, i)?.into_raw());
    }
    Ok((detections, depths))
}

/// The heat-map model's detections of a recording: coarse at its learnt scale and, with a
/// refine model, refined in windows of the full-resolution source (returned when it is not
/// the camera itself).
#[allow(clippy::too_many_arguments)]
fn heatmap_detections(
    coarse: &KeypointModel,
    coarse_focal_px: f64,
    refine: Option<&RefineModel>,
    device: tch::Device,
    episode: &watchlearn_data::Episode,
    meta: &watchlearn_data::CameraMeta,
    config: &watchlearn_keypoints::track::TrackConfig,
) -> anyhow::Result<(
    Detections,
    Vec<Vec<u16>>,
    Option<watchlearn_data::CameraMeta>,
)> {
    use watchlearn_keypoints::scale::ScaledCrop;
    use watchlearn_keypoints::track::{detect, detect_at_scale, to_frames};
    let camera = meta.name.as_str();
    let k = meta.intrinsics;
    // Where the refine pass reads its windows and depth is read: the twin, or the frame.
    let source = match refine {
        Some(r) => Some(refine_source(episode, camera, r)?),
        None => None,
    };
    let mut detections = Vec::with_capacity(episode.len());
    let mut depths = Vec::with_capacity(episode.len());
    let mut start = 0;
    while start < episode.len() {
        let end = (start + config.batch.max(1) as usize).min(episode.len());
        let mut batch = Vec::new();
        for i in start..end {
            let rgb = episode.rgb(camera, i)?;
            batch.push(crate::images::rgb_tensor(&rgb));
        }
        let found = detect_at_scale(
            coarse,
            &Tensor::stack(&batch, 0),
            device,
            k.fy,
            coarse_focal_px,
            config,
        );
        match (refine, &source) {
            (Some(r), Some(twin)) => {
                let to_source = f64::from(twin.intrinsics.width) / f64::from(k.width);
                let twin_size = [
                    i64::from(twin.intrinsics.width),
                    i64::from(twin.intrinsics.height),
                ];
                let frames = (start..end)
                    .map(|i| {
                        episode
                            .rgb(&twin.name, i)
                            .map(|rgb| crate::images::rgb_tensor(&rgb))
                    })
                    .collect::<Result<Vec<_>, _>>()?;
                let centres: Vec<Option<[f64; 2]>> = found
                    .iter()
                    .map(|dets| detection_centre(dets, config.min_confidence))
                    .collect();
                let crops: Vec<ScaledCrop> = centres
                    .iter()
                    .map(|c| {
                        let centre =
                            c.map_or([-1.0, -1.0], |c| [c[0] * to_source, c[1] * to_source]);
                        ScaledCrop::centred(
                            centre,
                            r.spec.crop_px,
                            twin_size,
                            twin.intrinsics.fy,
                            r.learnt_focal_px(),
                        )
                    })
                    .collect::<Option<_>>()
                    .with_context(|| {
                        format!(
                            "{}: camera '{}' is smaller than the refine model's window",
                            episode.dir.join("meta.json").display(),
                            twin.name
                        )
                    })?;
                let windows: Vec<Tensor> = frames
                    .iter()
                    .zip(&crops)
                    .map(|(f, c)| c.apply(f, config.resample))
                    .collect();
                let (uv, conf) = detect(&r.model, &Tensor::stack(&windows, 0).to_device(device));
                for ((refined, crop), centre) in
                    to_frames(&uv, &conf).into_iter().zip(&crops).zip(&centres)
                {
                    // A frame where the coarse pass found nothing has no crop to trust.
                    let found = centre.is_some();
                    detections.push(
                        refined
                            .into_iter()
                            .map(|(uv, c)| (crop.to_frame(uv), if found { c } else { 0.0 }))
                            .collect::<Vec<_>>(),
                    );
                }
                for i in start..end {
                    depths.push(episode.depth_mm(&twin.name, i)?.into_raw());
                }
            }
            _ => {
                detections.extend(found);
                for i in start..end {
                    depths.push(episode.depth_mm(camera, i)?.into_raw());
                }
            }
        }
        start = end;
    }
    Ok((detections, depths, source))
}

/// Where `refine` reads its windows: the full-resolution twin of `camera` that it was trained
/// for (the simulator's), or else the camera's own frames where they are finer than the
/// refine model's scale (a real camera's 640×480 or larger).
fn refine_source(
    episode: &watchlearn_data::Episode,
    camera: &str,
    refine: &RefineModel,
) -> anyhow::Result<watchlearn_data::CameraMeta> {
    let name = watchlearn_data::full_size_camera_name(camera);
    let window_fits = |meta: &watchlearn_data::CameraMeta| {
        let k = meta.intrinsics;
        watchlearn_keypoints::scale::ScaledCrop::centred(
            [0.0, 0.0],
            refine.spec.crop_px,
            [i64::from(k.width), i64::from(k.height)],
            k.fy,
            refine.learnt_focal_px(),
        )
        .is_some_and(|c| !c.upsamples())
    };
    if let Some(twin) = episode.meta.camera(&name) {
        let size = [
            i64::from(twin.intrinsics.width),
            i64::from(twin.intrinsics.height),
        ];
        if size != refine.spec.frame_size && !window_fits(twin) {
            bail!(
                "{}: camera '{name}' is {}×{}, but the refine model learnt from {}×{} frames",
                episode.dir.join("meta.json").display(),
                size[0],
                size[1],
                refine.spec.frame_size[0],
                refine.spec.frame_size[1]
            );
        }
        return Ok(twin.clone());
    }
    let own = episode
        .meta
        .camera(camera)
        .expect("the caller found the camera");
    if window_fits(own) {
        return Ok(own.clone());
    }
    bail!(
        "{}: no camera '{name}', and camera '{camera}' ({}×{}) is coarser than the refine model's {}×{} frames (crop-and-refine needs the full-resolution frames: record with [cameras] full_size, or [keypoints.refine] enabled in `watchlearn run`)",
        episode.dir.join("meta.json").display(),
        own.intrinsics.width,
        own.intrinsics.height,
        refine.spec.frame_size[0],
        refine.spec.frame_size[1]
    )
}

/// What the grasp actions take from an episode's task: its rotation axis (for an episode
/// with a rotation action) and, where the task is known, its start posture's approach.
#[derive(Debug, Clone, Copy)]
pub(crate) struct TaskGeometry {
    rotation_axis: Option<nalgebra::Unit<nalgebra::Vector3<f64>>>,
    start_approach: Option<nalgebra::Unit<nalgebra::Vector3<f64>>>,
}

pub(crate) fn task_geometry(episode: &watchlearn_data::Episode) -> anyhow::Result<TaskGeometry> {
    let task: Result<watchlearn_sim::task::TaskKind, String> = episode.meta.task.parse();
    let rotation_axis = if episode.meta.action_names.len() == 4 {
        let task = task.as_ref().map_err(|e| {
            anyhow::anyhow!(
                "{}: a rotation action needs the task's axis: {e}",
                episode.dir.display()
            )
        })?;
        task.rotation_axis()
    } else {
        None
    };
    Ok(TaskGeometry {
        rotation_axis,
        start_approach: task.ok().map(|t| t.start_approach()),
    })
}

/// Actions from a track: by `config.method`, the grasp's (translation of the grasp point and,
/// with `rotation_axis`, the roll about it) or the wrist point's (and the image finger angle),
/// the motion smoothed by `config.smoother` before it is differenced; `dt` is the frame
/// interval, s.
fn tracked_actions(
    track: &[Vec<watchlearn_keypoints::track::TrackedKeypoint>],
    robot_from_camera: &nalgebra::Matrix3<f64>,
    task: TaskGeometry,
    config: &watchlearn_keypoints::actions::ActionConfig,
    dt: f64,
) -> anyhow::Result<Vec<Vec<f64>>> {
    let raw = raw_tracked_actions(track, robot_from_camera, task, config)?;
    watchlearn_keypoints::smooth::smooth_actions(&raw, &config.smoother, dt)
        .context("smoothing the tracked motion ([keypoints.actions.smoother])")
}

/// The first keypoint the actions of `method` need that the track never has in 3D in some
/// frame (the tracker fills gaps between detections, not a keypoint never found): the
/// actions cannot be made from such a track.
pub fn keypoint_missing_from(
    track: &[Vec<watchlearn_keypoints::track::TrackedKeypoint>],
    method: watchlearn_keypoints::actions::ActionMethod,
) -> Option<&'static str> {
    use watchlearn_keypoints::actions::ActionMethod;
    let needed = match method {
        ActionMethod::Grasp => 3,
        ActionMethod::Wrist => 1,
    };
    (0..needed)
        .find(|&k| track.iter().any(|f| f[k].xyz_cam.is_none()))
        .map(|k| watchlearn_sim::embodiment::KEYPOINT_NAMES[k])
}

fn raw_tracked_actions(
    track: &[Vec<watchlearn_keypoints::track::TrackedKeypoint>],
    robot_from_camera: &nalgebra::Matrix3<f64>,
    task: TaskGeometry,
    config: &watchlearn_keypoints::actions::ActionConfig,
) -> anyhow::Result<Vec<Vec<f64>>> {
    use watchlearn_keypoints::actions::{ActionMethod, actions, finger_angle};
    match config.method {
        ActionMethod::Grasp => Ok(grasp_track(track, robot_from_camera, task, config)?
            .actions(task.rotation_axis.is_some())),
        ActionMethod::Wrist => {
            let wrist: Option<Vec<[f64; 3]>> = track.iter().map(|f| f[0].xyz_cam).collect();
            let Some(wrist) = wrist else {
                bail!("the wrist was never found in this camera's frames");
            };
            let angles: Vec<f64> = track
                .iter()
                .map(|f| finger_angle(f[1].uv, f[2].uv))
                .collect();
            Ok(actions(
                &wrist,
                task.rotation_axis.is_some().then_some(angles.as_slice()),
                robot_from_camera,
                ROTATION_SIGN,
            ))
        }
    }
}

/// The grasp's motion from a track (every frame needs all three keypoints in 3D; the tracker
/// fills gaps between detections).
pub(crate) fn grasp_track(
    track: &[Vec<watchlearn_keypoints::track::TrackedKeypoint>],
    robot_from_camera: &nalgebra::Matrix3<f64>,
    task: TaskGeometry,
    config: &watchlearn_keypoints::actions::ActionConfig,
) -> anyhow::Result<watchlearn_keypoints::actions::GraspTrack> {
    use watchlearn_keypoints::actions::GraspModel;
    let names = watchlearn_sim::embodiment::KEYPOINT_NAMES;
    let mut keypoints = Vec::with_capacity(track.len());
    for frame in track {
        let mut k = [[0.0; 3]; 3];
        for (i, slot) in k.iter_mut().enumerate() {
            *slot = frame[i].xyz_cam.with_context(|| {
                format!(
                    "the {} was never found in this camera's frames (grasp actions need all three keypoints)",
                    names[i]
                )
            })?;
        }
        keypoints.push(k);
    }
    let measured: Vec<[bool; 3]> = track
        .iter()
        .map(|f| std::array::from_fn(|k| f[k].measured))
        .collect();
    watchlearn_keypoints::actions::grasp_track_fused(
        &keypoints,
        &measured,
        robot_from_camera,
        &GraspModel {
            rotation_axis: task.rotation_axis,
            wrist_to_grasp_m: config.wrist_to_grasp_m,
            start_approach: task.start_approach,
        },
        &config.fusion,
    )
    .context("no frames, or the wrist and fingertips coincide: no grasp to track")
}

/// The front camera faces the hand, so the image angle turns opposite to the wrist roll.
const ROTATION_SIGN: f64 = -1.0;

/// The frames with the tracked keypoints drawn on them, as an animated GIF.
fn write_overlay_gif(
    episode: &watchlearn_data::Episode,
    camera: &str,
    track: &[Vec<watchlearn_keypoints::track::TrackedKeypoint>],
    path: &Path,
) -> anyhow::Result<()> {
    use image::codecs::gif::{GifEncoder, Repeat};
    crate::io::write_atomically(path, |temp| {
        let file = std::fs::File::create(temp)
            .with_context(|| format!("cannot write {}", temp.display()))?;
        let mut gif = GifEncoder::new_with_speed(std::io::BufWriter::new(file), 10);
        gif.set_repeat(Repeat::Infinite)?;
        let delay = image::Delay::from_numer_denom_ms((1000.0 / episode.meta.fps) as u32, 1);
        for (i, frame) in track.iter().enumerate() {
            let mut rgb = episode.rgb(camera, i)?;
            let uv: Vec<[f64; 2]> = frame.iter().map(|k| k.uv).collect();
            crate::plots::draw_keypoints(&mut rgb, &uv);
            let rgba = image::DynamicImage::ImageRgb8(rgb).to_rgba8();
            gif.encode_frame(image::Frame::from_parts(rgba, 0, 0, delay))?;
        }
        Ok(())
    })
}

/// The wrist trajectory recovered from the actions (robot frame, from the first frame), beside
/// the ground truth where the episode has it.
fn plot_trajectory(
    episode: &watchlearn_data::Episode,
    actions: &[Vec<f64>],
    path: &Path,
) -> anyhow::Result<()> {
    use crate::plots::{Series, line_panels};
    let dt = 1.0 / episode.meta.fps;
    let mut tracked: [Vec<(f64, f64)>; 3] = Default::default();
    let mut p = [0.0; 3];
    for (t, a) in std::iter::once(&vec![0.0; 3]).chain(actions).enumerate() {
        for i in 0..3 {
            p[i] += a[i];
            tracked[i].push((t as f64 * dt, p[i] * 100.0));
        }
    }
    let truth: Option<Vec<[f64; 3]>> = episode
        .frames
        .iter()
        .map(|f| f.keypoints_world.as_ref().map(|k| k[0]))
        .collect();
    let axes = ["x", "y", "z"];
    let panels: Vec<(&str, &str, Vec<Series>)> = (0..3)
        .map(|i| {
            let mut series = vec![Series {
                label: "tracked",
                points: tracked[i].clone(),
            }];
            if let Some(truth) = &truth {
                let first = truth[0][i];
                series.push(Series {
                    label: "ground truth",
                    points: truth
                        .iter()
                        .enumerate()
                        .map(|(t, k)| (t as f64 * dt, (k[i] - first) * 100.0))
                        .collect(),
                });
            }
            (axes[i], "wrist displacement (cm)", series)
        })
        .collect();
    line_panels(path, "time (s)", &panels)
}

/// `watchlearn keypoints track EPISODE --model RUN`: writes `keypoints_<camera>.jsonl` and
/// `actions_<camera>.json` into the episode.
pub fn track_command(
    episode_dir: &Path,
    run: &Path,
    refine: Option<&Path>,
    camera: &str,
    mode: FrameMode,
    config: &KeypointsConfig,
    runtime: &Runtime,
) -> anyhow::Result<String> {
    let models = LoadedTrackModels::load(run, refine, runtime.device)?;
    track_and_write(episode_dir, models.get(), camera, mode, config, runtime)
}

/// The models a track runs: the paper's heat-map model (the coarse one and, for
/// crop-and-refine, the second pass), or the hand landmark model for real hands.
#[derive(Debug, Clone, Copy)]
pub enum TrackModels<'a> {
    Heatmap {
        coarse: &'a KeypointModel,
        /// The focal length of the images the coarse model learnt from, pixels.
        coarse_focal_px: f64,
        refine: Option<&'a RefineModel>,
    },
    Landmarks(&'a watchlearn_keypoints::landmark::HandLandmarker),
}

/// What keypoint model a folder holds: a `keypoints train` run, or a module whose keypoint
/// component is a hand landmark model (`keypoints-real`).
#[derive(Debug, Clone, PartialEq)]
pub enum KeypointSource {
    Heatmap(PathBuf),
    /// The ONNX file.
    Landmarks(PathBuf),
}

impl KeypointSource {
    pub fn of(dir: &Path) -> anyhow::Result<Self> {
        use crate::modules::{ComponentFormat, HAND_LANDMARK_FILE, Module};
        if dir.join("module.toml").is_file() {
            let module = Module::open(dir)?;
            if let Some(c) = &module.manifest.keypoints {
                let folder = module.dir.join(&c.path);
                return Ok(match c.format {
                    Some(ComponentFormat::HandLandmarkOnnx) => {
                        Self::Landmarks(folder.join(HAND_LANDMARK_FILE))
                    }
                    None => Self::Heatmap(folder),
                });
            }
        }
        Ok(Self::Heatmap(dir.to_path_buf()))
    }
}

/// The models of a track, loaded from their run folders (`keypoints train`, and
/// `keypoints train --refine` for crop-and-refine) or a hand landmark module.
pub enum LoadedTrackModels {
    Heatmap {
        _weights: nn::VarStore,
        coarse: Box<KeypointModel>,
        coarse_focal_px: f64,
        refine: Option<Box<RefineModel>>,
    },
    Landmarks(watchlearn_keypoints::landmark::HandLandmarker),
}

impl std::fmt::Debug for LoadedTrackModels {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Heatmap { refine, .. } => {
                write!(f, "heat-map model (refine: {})", refine.is_some())
            }
            Self::Landmarks(l) => write!(f, "{l:?}"),
        }
    }
}

/// Threads the hand landmark model's session runs on.
const LANDMARK_THREADS: usize = 2;

impl LoadedTrackModels {
    /// `run`: a `keypoints train` run or a keypoint module's folder (a hand landmark module
    /// takes no refine model).
    pub fn load(run: &Path, refine: Option<&Path>, device: tch::Device) -> anyhow::Result<Self> {
        if let KeypointSource::Landmarks(onnx) = KeypointSource::of(run)? {
            if let Some(r) = refine {
                bail!(
                    "{}: a hand landmark model takes no refine model ({} given)",
                    run.display(),
                    r.display()
                );
            }
            return Ok(Self::Landmarks(
                watchlearn_keypoints::landmark::HandLandmarker::load(&onnx, LANDMARK_THREADS)?,
            ));
        }
        let (weights, coarse, state) = load_run(run, device)?;
        let refine = refine.map(|r| load_refine_model(r, device)).transpose()?;
        Ok(Self::Heatmap {
            _weights: weights,
            coarse: Box::new(coarse),
            coarse_focal_px: watchlearn_keypoints::scale::learnt_focal_px(state.image_size[0]),
            refine: refine.map(Box::new),
        })
    }

    pub fn get(&self) -> TrackModels<'_> {
        match self {
            Self::Heatmap {
                coarse,
                coarse_focal_px,
                refine,
                ..
            } => TrackModels::Heatmap {
                coarse,
                coarse_focal_px: *coarse_focal_px,
                refine: refine.as_deref(),
            },
            Self::Landmarks(l) => TrackModels::Landmarks(l),
        }
    }
}

/// The file `keypoints track` writes a camera's track to.
pub fn track_path(episode_dir: &Path, camera: &str) -> PathBuf {
    episode_dir.join(format!("keypoints_{camera}.jsonl"))
}

/// A camera's track as `keypoints track` wrote it, one entry of three keypoints per frame.
pub fn read_track(
    episode_dir: &Path,
    camera: &str,
) -> anyhow::Result<Vec<Vec<watchlearn_keypoints::track::TrackedKeypoint>>> {
    #[derive(Deserialize)]
    struct Line {
        index: usize,
        keypoints: Vec<watchlearn_keypoints::track::TrackedKeypoint>,
    }
    let path = track_path(episode_dir, camera);
    let text = std::fs::read_to_string(&path)
        .with_context(|| format!("cannot read {}", path.display()))?;
    let mut track = Vec::new();
    for (i, line) in text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
    {
        let line: Line = serde_json::from_str(line)
            .with_context(|| format!("{}: line {}", path.display(), i + 1))?;
        if line.index != track.len() || line.keypoints.len() != 3 {
            bail!(
                "{}: line {}: frame {} with {} keypoints (expected frame {} with 3)",
                path.display(),
                i + 1,
                line.index,
                line.keypoints.len(),
                track.len()
            );
        }
        track.push(line.keypoints);
    }
    Ok(track)
}

/// Tracks one episode with a loaded model and writes what `keypoints track` writes.
pub fn track_and_write(
    episode_dir: &Path,
    models: TrackModels,
    camera: &str,
    mode: FrameMode,
    config: &KeypointsConfig,
    runtime: &Runtime,
) -> anyhow::Result<String> {
    let episode = watchlearn_data::Episode::open(episode_dir)?;
    let started = std::time::Instant::now();
    let (track, hands) = track_episode(models, runtime.device, &episode, camera, &config.track)?;
    // Reading the frames, finding the keypoints and lifting them: what a frame costs to track
    // (not the overlay GIF and the plot written below).
    let per_frame_ms = started.elapsed().as_secs_f64() * 1000.0 / track.len().max(1) as f64;
    // Actions first: if they cannot be made, nothing is written.
    let meta = episode.meta.camera(camera).expect("checked while tracking");
    let acts = tracked_actions(
        &track,
        &robot_from_camera(&episode, meta, mode)?,
        task_geometry(&episode)?,
        &config.actions,
        1.0 / episode.meta.fps,
    )
    .with_context(|| format!("{}: camera {camera}", episode_dir.display()))?;
    // Only `[bc] position` reads it: a track without it is still a track.
    let start = grasp_start(&episode, meta, &track, &acts, config)
        .inspect_err(|e| {
            tracing::warn!(
                "{}: camera {camera}: no grasp start written ({e:#})",
                episode_dir.display()
            )
        })
        .ok();
    let hand = hand_steps(&track, &config.track);
    let path = track_path(episode_dir, camera);
    let mut text = String::new();
    for (i, frame) in track.iter().enumerate() {
        text += &serde_json::to_string(&serde_json::json!({ "index": i, "keypoints": frame }))?;
        text.push('\n');
    }
    crate::io::write_atomically(&path, |p| Ok(std::fs::write(p, &text)?))?;
    let actions_path = episode_dir.join(format!("actions_{camera}.json"));
    let json = serde_json::to_string_pretty(&serde_json::json!({
        "mode": mode,
        "camera": camera,
        "method": config.actions.method,
        "smoother": config.actions.smoother,
        "action_names": episode.meta.action_names,
        "actions": acts,
        "hand": hand,
        "start_m": start,
    }))?;
    crate::io::write_atomically(&actions_path, |p| Ok(std::fs::write(p, &json)?))?;
    write_overlay_gif(
        &episode,
        camera,
        &track,
        &episode_dir.join(format!("keypoints_{camera}.gif")),
    )?;
    plot_trajectory(
        &episode,
        &acts,
        &episode_dir.join(format!("trajectory_{camera}.png")),
    )?;
    let measured = track.iter().filter(|f| f[0].measured).count();
    let (with_hand, confident) = (hands.with_hand, hands.confident);
    Ok(format!(
        "tracked {} frames of camera {camera} in {per_frame_ms:.1} ms a frame (a confident hand in {confident}, a hand in {with_hand}, wrist measured in {measured}; {} of {} steps with a hand); wrote {} and {}",
        track.len(),
        hand.iter().filter(|&&h| h).count(),
        hand.len(),
        path.display(),
        actions_path.display()
    ))
}

/// Whether a tracked frame showed a hand (`[keypoints.track] hand_keypoints`).
pub fn frame_has_hand(
    frame: &[watchlearn_keypoints::track::TrackedKeypoint],
    config: &watchlearn_keypoints::track::TrackConfig,
) -> bool {
    let detections: Vec<([f64; 2], f64)> = frame.iter().map(|k| (k.uv, k.confidence)).collect();
    watchlearn_keypoints::track::hand_in_frame(&detections, config)
}

/// Per action step (frame t to t + 1): whether both frames showed a hand. A step without one
/// is the gap filling's guess, not a motion seen, and is not trained on.
fn hand_steps(
    track: &[Vec<watchlearn_keypoints::track::TrackedKeypoint>],
    config: &watchlearn_keypoints::track::TrackConfig,
) -> Vec<bool> {
    let frames: Vec<bool> = track.iter().map(|f| frame_has_hand(f, config)).collect();
    frames.windows(2).map(|w| w[0] && w[1]).collect()
}

/// Where the grasp was at frame 0 in the robot frame (the camera's recorded pose): the offset
/// that best fits the actions' running sum to the absolute grasp track (its mean over all
/// frames, so one noisy first frame does not decide it). Consistent with the actions by
/// construction, which is what a policy fed "start + displacement" needs (`[bc] position`).
fn grasp_start(
    episode: &watchlearn_data::Episode,
    camera: &watchlearn_data::CameraMeta,
    track: &[Vec<watchlearn_keypoints::track::TrackedKeypoint>],
    actions: &[Vec<f64>],
    config: &KeypointsConfig,
) -> anyhow::Result<[f64; 3]> {
    let pose = camera.camera_to_world.to_isometry();
    let world_from_camera = pose.rotation.to_rotation_matrix().into_inner();
    let grasp = grasp_track(
        track,
        &world_from_camera,
        task_geometry(episode)?,
        &config.actions,
    )?;
    let mut sum = nalgebra::Vector3::zeros();
    let mut travelled = nalgebra::Vector3::zeros();
    for (t, g) in grasp.grasp.iter().enumerate() {
        sum += pose.translation.vector + g - travelled;
        if let Some(a) = actions.get(t) {
            travelled += nalgebra::Vector3::new(a[0], a[1], a[2]);
        }
    }
    let start = sum / grasp.grasp.len().max(1) as f64;
    Ok([start.x, start.y, start.z])
}

/// Total wrist motion of one episode, cm per axis: (truth, naive, calibrated, levelled).
type Motion = ([f64; 3], [f64; 3], [f64; 3], [f64; 3]);

fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len().max(1) as f64
}

fn rms(v: &[f64]) -> f64 {
    mean(&v.iter().map(|x| x * x).collect::<Vec<_>>()).sqrt()
}

/// The pairs minus their means (truth and tracked each).
fn centred(pairs: &[(f64, f64)]) -> Vec<(f64, f64)> {
    let n = pairs.len().max(1) as f64;
    let (mt, ms) = pairs
        .iter()
        .fold((0.0, 0.0), |(a, b), (t, s)| (a + t / n, b + s / n));
    pairs.iter().map(|(t, s)| (t - mt, s - ms)).collect()
}

/// Least-squares slope of tracked on true motion (centred pairs): 1 when the track moves as
/// far as the keypoint, below 1 when it shrinks the motion.
fn gain(pairs: &[(f64, f64)]) -> f64 {
    let (st, tt) = pairs
        .iter()
        .fold((0.0, 0.0), |(a, b), (t, s)| (a + t * s, b + t * t));
    if tt > 0.0 { st / tt } else { f64::NAN }
}

fn p95(v: &[f64]) -> f64 {
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    s.get(((s.len() as f64 * 0.95).ceil() as usize).saturating_sub(1))
        .copied()
        .unwrap_or(f64::NAN)
}

/// A keypoint lying more than this behind where the depth image expects it (the surface at
/// its true pixel plus the keypoint's `surface_to_keypoint_m`) is hidden from the depth
/// camera, m. Why it is measured: the placement grasp holds the object between thumb and index,
/// and from either camera the index tip lies about 5 cm behind the object's (or the thumb's)
/// surface, so its depth cannot be read at all — no window or filter recovers it.
const HIDDEN_BEHIND_SURFACE_M: f64 = 0.015;

/// Whether the keypoint at true pixel `uv` and true camera depth `z_m` is hidden from the depth
/// image (something nearer covers its pixel); none where the pixel has no reading.
fn hidden_in_depth(
    depth: &image::ImageBuffer<image::Luma<u16>, Vec<u16>>,
    uv: [f64; 2],
    z_m: f64,
    surface_to_keypoint_m: f64,
) -> Option<bool> {
    let (u, v) = (uv[0].floor(), uv[1].floor());
    if u < 0.0 || v < 0.0 || u >= f64::from(depth.width()) || v >= f64::from(depth.height()) {
        return None;
    }
    let reading = depth.get_pixel(u as u32, v as u32)[0];
    (reading > 0).then(|| {
        z_m - f64::from(reading) / 1000.0 > surface_to_keypoint_m + HIDDEN_BEHIND_SURFACE_M
    })
}

/// `watchlearn keypoints eval --episodes DIR --model RUN`: tracking against the simulator's
/// ground truth — 2D error (px), 3D error (cm) per keypoint, and the total wrist motion per axis
/// recovered in naive and calibrated mode against the true one (the Table 1 experiment).
pub fn eval_command(
    episodes_dir: &Path,
    run: &Path,
    refine: Option<&Path>,
    camera: &str,
    config: &KeypointsConfig,
    runtime: &Runtime,
) -> anyhow::Result<crate::tracking::TrackingReport> {
    tracking_report(episodes_dir, run, refine, camera, config, runtime)
}

/// A keypoint model's guess for one frame, with how sure it is: what the labelling page
/// places for a person to correct, and how it picks the frames worth labelling.
#[derive(Debug, Clone, serde::Serialize)]
pub struct FramePrediction {
    /// Each keypoint in the frame's own pixels (continuous: pixel centres at +0.5).
    pub uv: [[f64; 2]; 3],
    /// Each heat map's peak over the training amplitude (about 1 where the model is sure).
    pub peak: [f64; 3],
    /// How far the guesses move when the frame is mirrored and the answer mirrored back
    /// (thumb and index matched either way round, since a mirrored right hand is a left), px.
    pub flip_px: f64,
}

impl FramePrediction {
    /// Larger is less sure: a low peak, a guess that does not survive mirroring.
    pub fn uncertainty(&self, frame_side_px: f64) -> f64 {
        let weakest = self.peak.iter().copied().fold(f64::INFINITY, f64::min);
        (1.0 - weakest.min(1.0)) + self.flip_px / frame_side_px.max(1.0)
    }
}

/// [`FramePrediction`]s of the model in `run` for the frames (any size: each is resized to
/// the model's input and the answer scaled back).
pub fn predict_frames(
    run: &Path,
    frames: &[PathBuf],
    device: tch::Device,
) -> anyhow::Result<Vec<FramePrediction>> {
    if let KeypointSource::Landmarks(onnx) = KeypointSource::of(run)? {
        return predict_frames_with_landmarks(&onnx, frames);
    }
    let (_vs, model, state) = load_run(run, device)?;
    let [mh, mw] = state.image_size;
    let window = model.config.soft_argmax_window_sigmas * model.config.sigma_px;
    // Frames go through the model a batch at a time, each with its mirror image.
    const BATCH: usize = 16;
    let mut out = Vec::with_capacity(frames.len());
    for chunk in frames.chunks(BATCH) {
        let mut inputs = Vec::with_capacity(chunk.len());
        let mut sizes = Vec::with_capacity(chunk.len());
        for path in chunk {
            let rgb = crate::images::load_image_rgb(path)?;
            let (w, h) = rgb.dimensions();
            sizes.push((w, h));
            let input = if (w as i64, h as i64) == (mw, mh) {
                rgb
            } else {
                image::imageops::resize(
                    &rgb,
                    mw as u32,
                    mh as u32,
                    image::imageops::FilterType::Triangle,
                )
            };
            inputs.push(crate::images::rgb_tensor(&input));
        }
        let n = inputs.len();
        let x = Tensor::stack(&inputs, 0).to_device(device);
        let both = Tensor::cat(&[x.shallow_clone(), x.flip([3])], 0);
        let (uv, peak) = tch::no_grad(|| {
            let maps = model.forward_t(&both, false);
            let uv = watchlearn_keypoints::heatmap::soft_argmax(&maps, window);
            let peak =
                maps.amax([2i64, 3].as_slice(), false) / watchlearn_keypoints::heatmap::AMPLITUDE;
            (uv, peak)
        });
        let flat = |t: &Tensor| -> anyhow::Result<Vec<f64>> {
            Ok(Vec::<f64>::try_from(
                t.to_kind(Kind::Double)
                    .to_device(tch::Device::Cpu)
                    .flatten(0, -1),
            )?)
        };
        let (uv, peak) = (flat(&uv)?, flat(&peak)?);
        for (i, &(w, h)) in sizes.iter().enumerate() {
            let (sx, sy) = (f64::from(w) / mw as f64, f64::from(h) / mh as f64);
            // Row i of the batch is the frame, row n + i its mirror image.
            let at = |row: usize, k: usize| [uv[row * 6 + 2 * k], uv[row * 6 + 2 * k + 1]];
            let direct: [[f64; 2]; 3] = std::array::from_fn(|k| at(i, k));
            // Mirrored back: u → width − u.
            let mirrored: [[f64; 2]; 3] = std::array::from_fn(|k| {
                let [u, v] = at(n + i, k);
                [mw as f64 - u, v]
            });
            let d = |a: [f64; 2], b: [f64; 2]| ((a[0] - b[0]) * sx).hypot((a[1] - b[1]) * sy);
            let fingers = (d(direct[1], mirrored[1]) + d(direct[2], mirrored[2]))
                .min(d(direct[1], mirrored[2]) + d(direct[2], mirrored[1]))
                / 2.0;
            out.push(FramePrediction {
                uv: direct.map(|[u, v]| [u * sx, v * sy]),
                peak: [peak[i * 3], peak[i * 3 + 1], peak[i * 3 + 2]],
                flip_px: (d(direct[0], mirrored[0]) + fingers) / 2.0,
            });
        }
    }
    Ok(out)
}

/// [`predict_frames`] with the hand landmark model (`keypoints-real`): frames in order, each
/// window from the last frame's landmarks while the hand stays present (else a search), each
/// keypoint's peak the hand's presence. The landmark model is not mirrored (`flip_px` 0): its
/// presence alone says how sure it is.
fn predict_frames_with_landmarks(
    onnx: &Path,
    frames: &[PathBuf],
) -> anyhow::Result<Vec<FramePrediction>> {
    let landmarker = watchlearn_keypoints::landmark::HandLandmarker::load(onnx, LANDMARK_THREADS)?;
    let mut previous = None;
    let mut out = Vec::with_capacity(frames.len());
    for path in frames {
        let rgb = crate::images::load_image_rgb(path)?;
        let found = landmarker.next_frame(&rgb, previous)?;
        previous = found;
        let (w, h) = rgb.dimensions();
        out.push(match found {
            Some(f) => FramePrediction {
                uv: f.keypoints().map(|k| k.0),
                peak: [f.presence; 3],
                flip_px: 0.0,
            },
            // No hand found: the frame's centre, and as unsure as can be.
            None => FramePrediction {
                uv: [[f64::from(w) / 2.0, f64::from(h) / 2.0]; 3],
                peak: [0.0; 3],
                flip_px: 0.0,
            },
        });
    }
    Ok(out)
}

/// Which `count` frames of `uncertainty` (in recording order) to label first: the recording
/// cut into `count` stretches, the least sure frame of each — spread over it, not the first
/// `count`.
pub fn propose_frames(uncertainty: &[f64], count: usize) -> Vec<usize> {
    let n = uncertainty.len();
    let count = count.min(n);
    (0..count)
        .map(|b| {
            let (lo, hi) = (b * n / count, (b + 1) * n / count);
            (lo..hi)
                .max_by(|&i, &j| uncertainty[i].total_cmp(&uncertainty[j]))
                .expect("a stretch holds a frame")
        })
        .collect()
}

/// Which of the `count` frames proposed (in recording order) are held out when `propose` were
/// asked for training and `held_out` more: the same share of them (a short recording holds
/// out as large a part, not all but a few), evenly spread, the first only if all are. Their
/// labels check a fine-tune and are never trained on.
pub fn held_out_of_proposed(count: usize, propose: usize, held_out: usize) -> Vec<bool> {
    let asked = propose + held_out;
    let held_out = (count * held_out + asked / 2)
        .checked_div(asked)
        .unwrap_or(0)
        .min(count);
    (0..count)
        .map(|j| held_out > 0 && (j + 1) * held_out / count > j * held_out / count)
        .collect()
}

/// Whether `path` is a held-out labels file ([`held_out_labels_path`]'s name).
pub fn is_held_out_labels(path: &Path) -> bool {
    path.file_name()
        .is_some_and(|n| n.to_string_lossy().ends_with(".held-out.json"))
}

/// Where the held-out labels of the labels file `labels` are kept: `NAME.held-out.json`
/// beside `NAME.json`, so that `--data NAME.json` never trains on them.
pub fn held_out_labels_path(labels: &Path) -> PathBuf {
    let stem = labels
        .file_stem()
        .map_or_else(|| "labels".into(), |s| s.to_string_lossy().into_owned());
    labels.with_file_name(format!("{stem}.held-out.json"))
}

/// What a `keypoints train` run records of its making: the labelled data and the run it was
/// fine-tuned from.
#[derive(Debug, Clone, PartialEq)]
pub struct RunOrigin {
    pub data: Vec<PathBuf>,
    pub init_model: Option<PathBuf>,
    pub labels: Vec<LabelsFile>,
    /// The images `labels` held when training began.
    pub labelled_images: Vec<PathBuf>,
    pub epochs_done: usize,
    /// Its input, height × width.
    pub image_size: [i64; 2],
}

/// What the `keypoints train` run in `run` records of its making.
pub fn run_origin(run: &Path) -> anyhow::Result<RunOrigin> {
    let state: RunState = RunFolder::read(run, &KEYPOINT_RUN)?;
    Ok(RunOrigin {
        data: state.data,
        init_model: state.init_model,
        labels: state.labels,
        labelled_images: state.labelled_images,
        epochs_done: state.epochs_done,
        image_size: state.image_size,
    })
}

/// A [`tracking_report`] as Markdown tables.
pub fn tracking_text(report: &crate::tracking::TrackingReport) -> String {
    let n = crate::report::numbers;
    let mut text = format!(
        "{} episodes, camera {}\n| keypoint | 2D error px (mean / p95) | 3D error cm (mean / p95) | frames | hidden from depth | 3D error cm where seen |\n|---|---|---|---|---|---|\n",
        report.episodes, report.camera
    );
    for k in &report.keypoints {
        text += &format!(
            "| {} | {:.2} / {:.2} | {:.2} / {:.2} | {} | {:.0} % | {:.2} ({} frames) |\n",
            k.name,
            k.error_2d_px_mean,
            k.error_2d_px_p95,
            k.error_3d_cm_mean,
            k.error_3d_cm_p95,
            k.frames_3d,
            k.hidden_in_depth_fraction.unwrap_or(f64::NAN) * 100.0,
            k.error_3d_cm_mean_seen.unwrap_or(f64::NAN),
            k.frames_3d_seen
        );
    }
    if !report.motion_left_out.is_empty() {
        text += &format!(
            "\nthe motion figures below leave out {} of the {} episodes: {}\n",
            report.motion_left_out.len(),
            report.episodes,
            report.motion_left_out.join("; ")
        );
    }
    text += "\nmotion gain, tracked on true (1 = no shrinkage): image u / v, camera x / y / z\n";
    for k in &report.keypoints {
        let (uv, xyz) = k
            .motion_gain
            .as_ref()
            .map_or((&[][..], &[][..]), |g| (&g.image_uv[..], &g.camera_xyz[..]));
        text += &format!(
            "| {} | {} | {} |\n",
            k.name,
            n(uv, 2, " / "),
            n(xyz, 3, " / ")
        );
    }
    if let Some(g) = &report.grasp_motion_cm {
        text += &format!(
            "\nmean total grasp motion (cm, naive frame): true TCP {}, tracked {} (largest per-episode error {}); wrist→grasp {:.2} cm\n",
            n(&g.true_tcp, 3, " / "),
            n(&g.tracked, 3, " / "),
            n(&g.max_abs_error, 3, " / "),
            g.wrist_to_grasp_cm_mean,
        );
    }
    if let Some(st) = &report.action_step {
        text += &format!(
            "per-step action error, RMS (mm, mm, mm, deg): {} against true steps of {} ({} steps)\n",
            n(&st.rms_error_mm_deg, 4, " / "),
            n(&st.rms_true_mm_deg, 4, " / "),
            st.steps,
        );
    }
    if let Some(r) = report.total_roll_deg.as_ref().filter(|r| r.episodes > 0) {
        text += &format!(
            "mean total roll about the task axis (deg): true {:.1}, tracked {:.1}\n",
            r.truth, r.tracked
        );
    }
    text += "\nmean total hand motion per axis (cm; the actions' method, no rotation): x / y / z\n";
    let m = &report.total_motion_cm;
    for (label, v) in [
        ("truth", &m.truth),
        ("naive", &m.naive),
        ("calibrated", &m.calibrated),
        ("levelled", &m.levelled),
    ] {
        text += &format!("| {label} | {} |\n", n(v, 3, " | "));
    }
    text
}

/// Tracking of every episode under `episodes_dir` against the simulator's ground truth: 2D/3D
/// error per keypoint and the mean total wrist motion per axis in each frame mode.
pub fn tracking_report(
    episodes_dir: &Path,
    run: &Path,
    refine: Option<&Path>,
    camera: &str,
    config: &KeypointsConfig,
    runtime: &Runtime,
) -> anyhow::Result<crate::tracking::TrackingReport> {
    let dirs = watchlearn_data::list_episodes(episodes_dir)?;
    if dirs.is_empty() {
        bail!("{}: no episodes", episodes_dir.display());
    }
    let loaded = LoadedTrackModels::load(run, refine, runtime.device)?;
    let models = loaded.get();
    let mut err2d: [Vec<f64>; 3] = Default::default();
    let mut err3d: [Vec<f64>; 3] = Default::default();
    // Per keypoint: whether the depth image sees it at its true pixel, and the 3D errors of the
    // frames where it does (see HIDDEN_BEHIND_SURFACE_M).
    let mut hidden: [Vec<bool>; 3] = Default::default();
    let mut err3d_seen: [Vec<f64>; 3] = Default::default();
    // Per keypoint: image u, v and camera x, y, z, as (truth, tracked) pairs centred on each
    // episode's mean, for the gain of the tracked motion against the true one.
    let mut gain_pairs: [[Vec<(f64, f64)>; 5]; 3] = Default::default();
    let mut motion: Vec<Motion> = Vec::new();
    let mut grasp_motion: Vec<([f64; 3], [f64; 3])> = Vec::new();
    let mut wrist_to_grasp: Vec<f64> = Vec::new();
    let mut motion_left_out: Vec<String> = Vec::new();
    let mut roll_deg: Vec<(f64, f64)> = Vec::new();
    // Per step: (true TCP step, tracked action − true step), mm ×3 and the roll in degrees.
    let mut step_errors: Vec<([f64; 4], [f64; 4])> = Vec::new();
    for dir in &dirs {
        let episode = watchlearn_data::Episode::open(dir)?;
        let (track, _) = track_frames(models, runtime.device, &episode, camera, &config.track)?;
        let meta = episode.meta.camera(camera).expect("checked while tracking");
        let dt = 1.0 / episode.meta.fps;
        let world_from_cam = meta.camera_to_world.to_isometry();
        let mut episode_pairs: [[Vec<(f64, f64)>; 5]; 3] = Default::default();
        for (index, (frame, record)) in track.iter().zip(&episode.frames).enumerate() {
            let (Some(gt2d), Some(gtw)) =
                (record.keypoints_2d.get(camera), &record.keypoints_world)
            else {
                bail!(
                    "{}: no ground truth for camera {camera}: not a simulated episode",
                    dir.display()
                );
            };
            let depth = episode.depth_mm(camera, index)?;
            for k in 0..3 {
                if gt2d[k].visible {
                    let truth =
                        world_from_cam.inverse_transform_point(&nalgebra::Point3::from(gtw[k]));
                    let is_hidden = hidden_in_depth(
                        &depth,
                        gt2d[k].uv,
                        truth.z,
                        config.track.surface_to_keypoint_m[k],
                    );
                    if let Some(h) = is_hidden {
                        hidden[k].push(h);
                    }
                    let d = ((frame[k].uv[0] - gt2d[k].uv[0]).powi(2)
                        + (frame[k].uv[1] - gt2d[k].uv[1]).powi(2))
                    .sqrt();
                    // A frame where the model found no hand has no 2D position to measure.
                    if d.is_finite() {
                        err2d[k].push(d);
                    }
                    if let (Some(p), true) = (frame[k].xyz_cam, frame[k].measured) {
                        let error_cm = (nalgebra::Point3::from(p) - truth).norm() * 100.0;
                        err3d[k].push(error_cm);
                        if is_hidden == Some(false) {
                            err3d_seen[k].push(error_cm);
                        }
                        let (image, camera) = episode_pairs[k].split_at_mut(2);
                        for (a, pairs) in image.iter_mut().enumerate() {
                            pairs.push((gt2d[k].uv[a], frame[k].uv[a]));
                        }
                        for (a, pairs) in camera.iter_mut().enumerate() {
                            pairs.push((truth[a], p[a]));
                        }
                    }
                }
            }
        }
        for (all, episode) in gain_pairs.iter_mut().zip(episode_pairs) {
            for (all, pairs) in all.iter_mut().zip(episode) {
                all.extend(centred(&pairs));
            }
        }
        let (Some(first), Some(last)) = (episode.frames.first(), episode.frames.last()) else {
            continue;
        };
        // An episode whose hand the model lost for good has its 2D / 3D errors above, but no
        // motion to compare: it is left out of the motion figures, and the report says so.
        if let Some(name) = keypoint_missing_from(&track, config.actions.method) {
            motion_left_out.push(format!(
                "{}: the {name} was never found",
                dir.file_name().map_or_else(
                    || dir.display().to_string(),
                    |n| n.to_string_lossy().into_owned()
                )
            ));
            continue;
        }
        let (a, b) = (
            first.keypoints_world.as_ref().map(|k| k[0]),
            last.keypoints_world.as_ref().map(|k| k[0]),
        );
        if let (Some(a), Some(b)) = (a, b) {
            let truth: [f64; 3] = std::array::from_fn(|i| (b[i] - a[i]) * 100.0);
            let total = |mode| -> anyhow::Result<[f64; 3]> {
                let rotation = robot_from_camera(&episode, meta, mode)?;
                // The hand's motion as the actions see it (the configured method), without
                // a rotation: Table 1's hand only translates.
                let no_rotation = TaskGeometry {
                    rotation_axis: None,
                    start_approach: None,
                };
                let acts = tracked_actions(&track, &rotation, no_rotation, &config.actions, dt)
                    .with_context(|| format!("{}: camera {camera}", dir.display()))?;
                Ok(std::array::from_fn(|i| {
                    acts.iter().map(|x| x[i]).sum::<f64>() * 100.0
                }))
            };
            motion.push((
                truth,
                total(FrameMode::Naive)?,
                total(FrameMode::Calibrated)?,
                total(FrameMode::Levelled)?,
            ));
        }
        // The actions' motion against the TCP it stands for (naive frame, the pipeline's), and
        // the roll: totals, and the error of every step (what BC learns from).
        if let (Some(a), Some(b)) = (&first.ee, &last.ee) {
            let geometry = task_geometry(&episode)?;
            let rotation = robot_from_camera(&episode, meta, FrameMode::Naive)?;
            let acts = tracked_actions(&track, &rotation, geometry, &config.actions, dt)
                .with_context(|| format!("{}: camera {camera}", dir.display()))?;
            grasp_motion.push((
                std::array::from_fn(|i| (b.pos[i] - a.pos[i]) * 100.0),
                std::array::from_fn(|i| acts.iter().map(|x| x[i]).sum::<f64>() * 100.0),
            ));
            wrist_to_grasp.push(
                grasp_track(&track, &rotation, geometry, &config.actions)
                    .with_context(|| format!("{}: camera {camera}", dir.display()))?
                    .wrist_to_grasp_m
                    * 100.0,
            );
            if let (Some(t0), Some(t1)) = (first.theta, last.theta) {
                let seen: f64 = acts.iter().filter_map(|x| x.get(3)).sum();
                roll_deg.push(((t1 - t0).to_degrees(), seen.to_degrees()));
            }
            for (t, act) in acts.iter().enumerate() {
                let (Some(p0), Some(p1)) = (
                    episode.frames.get(t).and_then(|f| f.ee.as_ref()),
                    episode.frames.get(t + 1).and_then(|f| f.ee.as_ref()),
                ) else {
                    continue;
                };
                let mut error = [0.0; 4];
                let mut truth = [0.0; 4];
                for i in 0..3 {
                    truth[i] = (p1.pos[i] - p0.pos[i]) * 1000.0;
                    error[i] = act[i] * 1000.0 - truth[i];
                }
                let thetas = (episode.frames[t].theta, episode.frames[t + 1].theta);
                if let (Some(th0), Some(th1), Some(seen)) = (thetas.0, thetas.1, act.get(3)) {
                    truth[3] = (th1 - th0).to_degrees();
                    error[3] = seen.to_degrees() - truth[3];
                }
                step_errors.push((truth, error));
            }
        }
    }
    let names = ["wrist", "thumb_tip", "index_tip"];
    let axis_mean = |f: &dyn Fn(&Motion) -> [f64; 3]| -> [f64; 3] {
        std::array::from_fn(|i| mean(&motion.iter().map(|m| f(m)[i]).collect::<Vec<_>>()))
    };
    let truth = axis_mean(&|m| m.0);
    let naive = axis_mean(&|m| m.1);
    let calibrated = axis_mean(&|m| m.2);
    let levelled = axis_mean(&|m| m.3);
    use crate::tracking::{
        ActionStepErrors, GraspMotion, KeypointErrors, MotionGain, TotalMotion, TotalRoll,
        TrackingReport,
    };
    // Each step's (true, error) in mm, mm, mm, degrees.
    type StepError = ([f64; 4], [f64; 4]);
    let column = |pick: fn(&StepError) -> [f64; 4]| {
        (0..4)
            .map(|i| rms(&step_errors.iter().map(|e| pick(e)[i]).collect::<Vec<_>>()))
            .collect::<Vec<_>>()
    };
    Ok(TrackingReport {
        episodes: dirs.len(),
        camera: camera.to_string(),
        motion_left_out,
        keypoints: names
            .iter()
            .enumerate()
            .map(|(k, n)| KeypointErrors {
                name: n.to_string(),
                error_2d_px_mean: mean(&err2d[k]),
                error_2d_px_p95: p95(&err2d[k]),
                error_3d_cm_mean: mean(&err3d[k]),
                error_3d_cm_p95: p95(&err3d[k]),
                frames_2d: err2d[k].len(),
                frames_3d: err3d[k].len(),
                hidden_in_depth_fraction: Some(mean(
                    &hidden[k]
                        .iter()
                        .map(|&h| f64::from(u8::from(h)))
                        .collect::<Vec<_>>(),
                )),
                error_3d_cm_mean_seen: (!err3d_seen[k].is_empty()).then(|| mean(&err3d_seen[k])),
                frames_3d_seen: err3d_seen[k].len(),
                motion_gain: Some(MotionGain {
                    image_uv: vec![gain(&gain_pairs[k][0]), gain(&gain_pairs[k][1])],
                    camera_xyz: vec![
                        gain(&gain_pairs[k][2]),
                        gain(&gain_pairs[k][3]),
                        gain(&gain_pairs[k][4]),
                    ],
                }),
            })
            .collect(),
        total_motion_cm: TotalMotion {
            truth: truth.to_vec(),
            naive: naive.to_vec(),
            calibrated: calibrated.to_vec(),
            levelled: levelled.to_vec(),
        },
        grasp_motion_cm: Some(GraspMotion {
            method: config.actions.method,
            true_tcp: (0..3)
                .map(|i| mean(&grasp_motion.iter().map(|m| m.0[i]).collect::<Vec<_>>()))
                .collect(),
            tracked: (0..3)
                .map(|i| mean(&grasp_motion.iter().map(|m| m.1[i]).collect::<Vec<_>>()))
                .collect(),
            max_abs_error: (0..3)
                .map(|i| {
                    grasp_motion
                        .iter()
                        .map(|m| (m.1[i] - m.0[i]).abs())
                        .fold(0.0, f64::max)
                })
                .collect(),
            wrist_to_grasp_cm_mean: mean(&wrist_to_grasp),
        }),
        action_step: Some(ActionStepErrors {
            rms_true_mm_deg: column(|e| e.0),
            rms_error_mm_deg: column(|e| e.1),
            steps: step_errors.len(),
            smoother: config.actions.smoother,
        }),
        total_roll_deg: Some(TotalRoll {
            truth: mean(&roll_deg.iter().map(|r| r.0).collect::<Vec<_>>()),
            tracked: mean(&roll_deg.iter().map(|r| r.1).collect::<Vec<_>>()),
            episodes: roll_deg.len(),
        }),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn proposed_frames_are_the_least_sure_of_each_stretch() {
        // Sure everywhere but at 2, 3 (more) and 8; four stretches of 10 frames: 0–1, 2–4, 5–6,
        // 7–9.
        let mut u = vec![0.1; 10];
        u[2] = 0.5;
        u[3] = 0.9;
        u[8] = 0.7;
        // (Where a stretch is equally sure throughout, its last frame.)
        assert_eq!(propose_frames(&u, 4), [1, 3, 6, 8]);
        assert_eq!(propose_frames(&u, 1), [3]);
        // More asked for than there are: every frame once.
        assert_eq!(propose_frames(&u[..3], 5), [0, 1, 2]);
    }

    #[test]
    fn a_keypoint_never_found_in_3d_is_named_for_the_actions_that_need_it() {
        use watchlearn_keypoints::actions::ActionMethod;
        use watchlearn_keypoints::track::TrackedKeypoint;
        let at = |xyz: Option<[f64; 3]>| TrackedKeypoint {
            uv: [1.0, 2.0],
            confidence: 0.9,
            xyz_cam: xyz,
            measured: xyz.is_some(),
        };
        let seen = Some([0.0, 0.0, 0.5]);
        let whole = vec![vec![at(seen), at(seen), at(seen)]; 3];
        assert_eq!(keypoint_missing_from(&whole, ActionMethod::Grasp), None);
        let mut thumb_lost = whole.clone();
        thumb_lost[1][1] = at(None);
        assert_eq!(
            keypoint_missing_from(&thumb_lost, ActionMethod::Grasp),
            Some("thumb_tip")
        );
        // The wrist method needs the wrist alone.
        assert_eq!(
            keypoint_missing_from(&thumb_lost, ActionMethod::Wrist),
            None
        );
        let mut wrist_lost = whole;
        wrist_lost[2][0] = at(None);
        assert_eq!(
            keypoint_missing_from(&wrist_lost, ActionMethod::Wrist),
            Some("wrist")
        );
    }

    #[test]
    fn held_out_frames_are_spread_over_the_proposed_ones() {
        let picked = |n, p, h| {
            held_out_of_proposed(n, p, h)
                .iter()
                .enumerate()
                .filter_map(|(i, &b)| b.then_some(i))
                .collect::<Vec<_>>()
        };
        // 40 + 10 asked for.
        assert_eq!(picked(50, 40, 10), [4, 9, 14, 19, 24, 29, 34, 39, 44, 49]);
        // A recording of 12 frames: a fifth of them, not 10.
        assert_eq!(picked(12, 40, 10), [5, 11]);
        assert_eq!(picked(3, 2, 1), [2]);
        assert_eq!(picked(5, 5, 0), Vec::<usize>::new());
        assert_eq!(picked(2, 0, 5), [0, 1]);
        assert!(is_held_out_labels(Path::new("/a/labels.held-out.json")));
        assert!(!is_held_out_labels(Path::new("/a/labels.json")));
        assert_eq!(
            held_out_labels_path(Path::new("/a/labels.json")),
            Path::new("/a/labels.held-out.json")
        );
    }

    #[test]
    fn a_keypoint_behind_a_nearer_surface_is_hidden_from_depth() {
        // A 4×4 depth image: the object's face at 0.70 m over the left half, the table at
        // 1.00 m over the right.
        let depth = image::ImageBuffer::from_fn(4, 4, |x, _| {
            image::Luma([if x < 2 { 700u16 } else { 1000 }])
        });
        // A fingertip 0.8 cm inside its finger, whose skin is the surface seen: not hidden.
        assert_eq!(
            hidden_in_depth(&depth, [0.5, 1.5], 0.708, 0.008),
            Some(false)
        );
        // The far fingertip, 5 cm behind the object's face at its pixel: hidden.
        assert_eq!(hidden_in_depth(&depth, [1.5, 1.5], 0.75, 0.008), Some(true));
        // The wrist centre 2.5 cm inside the forearm is where the depth image expects it.
        assert_eq!(
            hidden_in_depth(&depth, [0.2, 0.2], 0.725, 0.025),
            Some(false)
        );
        // No reading, or off the image: unknown.
        let mut holed = depth.clone();
        holed.put_pixel(3, 3, image::Luma([0]));
        assert_eq!(hidden_in_depth(&holed, [3.5, 3.5], 0.9, 0.008), None);
        assert_eq!(hidden_in_depth(&depth, [4.0, 1.0], 0.9, 0.008), None);
        assert_eq!(hidden_in_depth(&depth, [-0.5, 1.0], 0.9, 0.008), None);
    }
}
