//! `watchlearn translate train|select|apply|grid`: CycleGAN from hand images to robot images,
//! with resumable training, score-based checkpoint selection, and translation of episodes.

use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use image::RgbImage;
use serde::{Deserialize, Serialize};
use tch::nn::{self, Module};
use tch::{Device, Kind, Tensor};
use watchlearn_nn::Runtime;
use watchlearn_translate::model::{Generator, to_signed, to_unit};
use watchlearn_translate::{CycleGan, CycleGanConfig, StepLosses, scores};

use crate::images::{load_image_rgb, rgb_tensor};
use crate::io::{read_json, replace_dir, write_json};
use crate::progress::Progress;
use crate::run_folder::{KeepRow, RunFolder, TRANSLATION_RUN, first_rows};

const STATE: &str = "state";
const PROGRESS: &str = "progress.json";
const LOSSES: &str = "losses.csv";
const CHECKPOINTS: &str = "checkpoints";
const SELECTION: &str = "selection.json";

/// What a translation run records about itself (written once, at the start).
#[derive(Debug, Clone, Serialize, Deserialize)]
struct RunInfo {
    config: CycleGanConfig,
    size: [i64; 2],
    seed: u64,
    hand: PathBuf,
    robot: PathBuf,
}

#[derive(Debug, Clone, Copy, Serialize, Deserialize)]
struct EpochsDone {
    epochs_done: usize,
}

/// Image files (PNG/JPEG) of a folder, sorted by name.
fn image_files(dir: &Path) -> anyhow::Result<Vec<PathBuf>> {
    if !dir.is_dir() {
        bail!("{}: no such directory", dir.display());
    }
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .with_context(|| format!("cannot list {}", dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.extension()
                .and_then(|e| e.to_str())
                .is_some_and(|e| matches!(e.to_ascii_lowercase().as_str(), "png" | "jpg" | "jpeg"))
        })
        .collect();
    files.sort();
    if files.is_empty() {
        bail!("{}: no PNG or JPEG images", dir.display());
    }
    Ok(files)
}

/// Loads images as N×3×H×W in [0, 1]; each is resized to `size` (w, h) when given and
/// different, else all must share the first one's size.
fn load_images(files: &[PathBuf], size: Option<(u32, u32)>) -> anyhow::Result<Tensor> {
    let mut target = size;
    let mut tensors = Vec::with_capacity(files.len());
    for file in files {
        let mut rgb = load_image_rgb(file)?;
        let dims = rgb.dimensions();
        match target {
            None => target = Some(dims),
            Some(t) if t != dims => {
                if size.is_none() {
                    bail!(
                        "{}: {}×{}, but earlier images are {}×{}",
                        file.display(),
                        dims.0,
                        dims.1,
                        t.0,
                        t.1
                    );
                }
                rgb =
                    image::imageops::resize(&rgb, t.0, t.1, image::imageops::FilterType::Triangle);
            }
            Some(_) => {}
        }
        tensors.push(rgb_tensor(&rgb));
    }
    Ok(Tensor::stack(&tensors, 0))
}

fn unit_to_rgb(image: &Tensor) -> RgbImage {
    let size = image.size();
    let bytes = (image.clamp(0.0, 1.0) * 255.0)
        .round()
        .to_kind(Kind::Uint8)
        .permute([1, 2, 0])
        .contiguous()
        .to_device(Device::Cpu);
    let data = Vec::<u8>::try_from(bytes.flatten(0, -1)).expect("uint8 image");
    RgbImage::from_raw(size[2] as u32, size[1] as u32, data).expect("buffer matches size")
}

/// A run's training state folder, as last saved (see [`RunFolder::saved_dir`]).
fn state_dir(run: &Path) -> Option<PathBuf> {
    crate::run_folder::saved_dir(run, STATE, PROGRESS)
}

/// Options of `translate train` that are not in the config file.
#[derive(Debug, Clone)]
pub struct TrainRequest {
    pub hand: PathBuf,
    pub robot: PathBuf,
    pub out: PathBuf,
    pub resume: bool,
    /// Square size to resize to; default: the hand images' own size.
    pub size: Option<u32>,
    /// Start from the networks of an earlier `translate train` run (a pre-trained module) and
    /// fine-tune them on these images; its network config must be the one configured.
    pub init_model: Option<PathBuf>,
}

fn plot_losses(csv: &Path, png: &Path) -> anyhow::Result<()> {
    use crate::plots::{Series, line_panels, read_csv_rows};
    let rows = read_csv_rows(csv)?;
    let col = |i: usize| rows.iter().map(|r| (r[0], r[i])).collect::<Vec<_>>();
    let s = |label, i| Series {
        label,
        points: col(i),
    };
    // Columns: epoch, d_a, g_a, cycle_a, idt_a, d_b, g_b, cycle_b, idt_b, seconds.
    line_panels(
        png,
        "epoch",
        &[
            (
                "discriminators (LSGAN)",
                "loss",
                vec![s("D_A (robot)", 1), s("D_B (hand)", 5)],
            ),
            (
                "generators (LSGAN)",
                "loss",
                vec![s("G_A hand→robot", 2), s("G_B robot→hand", 6)],
            ),
            ("cycle (×λ)", "L1", vec![s("A→B→A", 3), s("B→A→B", 7)]),
            (
                "identity (×λ/2)",
                "L1",
                vec![s("G_A(robot)", 4), s("G_B(hand)", 8)],
            ),
        ],
    )
}

/// A grid PNG like the paper's Fig. 7: per row one hand image, its translation to the robot
/// domain, and the reconstruction back to the hand domain.
pub fn write_grid(
    g_a: &Generator,
    g_b: &Generator,
    hand: &Tensor,
    path: &Path,
) -> anyhow::Result<()> {
    let (fake, rec) = tch::no_grad(|| {
        let x = to_signed(hand);
        let fake = g_a.forward(&x);
        let rec = g_b.forward(&fake);
        (to_unit(&fake), to_unit(&rec))
    });
    let size = hand.size();
    let (n, h, w) = (size[0] as u32, size[2] as u32, size[3] as u32);
    let gap = 2;
    let mut grid =
        RgbImage::from_pixel(3 * w + 2 * gap, n * h + (n - 1) * gap, image::Rgb([255; 3]));
    for i in 0..n {
        for (col, images) in [hand, &fake, &rec].iter().enumerate() {
            let tile = unit_to_rgb(&images.get(i64::from(i)));
            image::imageops::replace(
                &mut grid,
                &tile,
                i64::from(col as u32 * (w + gap)),
                i64::from(i * (h + gap)),
            );
        }
    }
    grid.save(path)
        .with_context(|| format!("cannot write {}", path.display()))
}

fn checkpoint_name(epoch: usize) -> String {
    format!("epoch_{epoch:04}.safetensors")
}

/// `watchlearn translate train`.
pub fn train_command(
    config: &CycleGanConfig,
    request: &TrainRequest,
    runtime: &Runtime,
    progress: &dyn Progress,
) -> anyhow::Result<String> {
    let out = &request.out;
    let (folder, resumed) = RunFolder::open::<RunInfo>(out, &TRANSLATION_RUN, request.resume)?;
    let (info, epochs_done) = if let Some(mut info) = resumed {
        let done = match state_dir(out) {
            Some(dir) => read_json::<EpochsDone>(&dir.join(PROGRESS))?.epochs_done,
            None => 0,
        };
        // The schedule may be lengthened on resume; the networks come from the run.
        info.config.epochs = config.epochs;
        info.config.decay_epochs = config.decay_epochs;
        info.config.checkpoint_every = config.checkpoint_every;
        tracing::info!(
            "resuming {} after epoch {done} of {}",
            out.display(),
            info.config.epochs + info.config.decay_epochs
        );
        (info, done)
    } else {
        let probe = load_images(&image_files(&request.hand)?[..1], None)?;
        let size = match request.size {
            Some(s) => [i64::from(s), i64::from(s)],
            None => [probe.size()[2], probe.size()[3]],
        };
        if size[0] % 4 != 0 || size[1] % 4 != 0 {
            bail!(
                "{}: {}×{} images; the generator needs sides that are multiples of 4 (resize them)",
                request.hand.display(),
                size[1],
                size[0]
            );
        }
        let info = RunInfo {
            config: config.clone(),
            size,
            seed: runtime.seed,
            hand: request.hand.clone(),
            robot: request.robot.clone(),
        };
        (info, 0)
    };
    let target = Some((info.size[1] as u32, info.size[0] as u32));
    let hand = load_images(&image_files(&info.hand)?, target)?.to_device(runtime.device);
    let robot = load_images(&image_files(&info.robot)?, target)?.to_device(runtime.device);
    let (n_a, n_b) = (hand.size()[0], robot.size()[0]);
    let checkpoints = folder.sub_dir(CHECKPOINTS)?;
    if !request.resume {
        folder.save_record(&info)?;
    }
    let c = &info.config;
    tch::manual_seed(info.seed as i64);
    let mut gan = CycleGan::new(
        c.clone(),
        info.size[0].min(info.size[1]),
        runtime.device,
        info.seed,
    );
    if let Some(dir) = state_dir(out) {
        gan.load_training_state(&dir)
            .with_context(|| format!("cannot load the training state in {}", dir.display()))?;
    } else if let Some(module) = &request.init_model {
        let module_info: RunInfo = RunFolder::read(module, &TRANSLATION_RUN)
            .with_context(|| format!("initial model {}", module.display()))?;
        if module_info.config.network != c.network || module_info.size != info.size {
            bail!(
                "initial model {}: trained with another network or image size ({:?}, {}²) than \
                 configured ({:?}, {}²)",
                module.display(),
                module_info.config.network,
                module_info.size[0],
                c.network,
                info.size[0]
            );
        }
        // The module's chosen translator (its selection, else its latest checkpoint); its
        // discriminators too when it kept its training state at that epoch, else they start
        // fresh. Fresh discriminators give the generators little adversarial signal at first,
        // and the cycle and identity losses pull them back towards the input: one epoch of
        // fine-tuning from fresh ones turned the module's robot-coloured arm back into the
        // human's sleeve (and BC on its translations failed, 0 / 0 / 0 %).
        let (epoch, generators) = chosen_checkpoint(module, None)?;
        gan.generators
            .load(&generators)
            .with_context(|| format!("cannot load {}", generators.display()))?;
        let discriminators = module_discriminators(module, epoch)?;
        if let Some(file) = &discriminators {
            gan.discriminators
                .load(file)
                .with_context(|| format!("cannot load {}", file.display()))?;
        }
        tracing::info!(
            "starting from the generators of {} (epoch {epoch}){}",
            module.display(),
            if discriminators.is_some() {
                " and its discriminators"
            } else {
                "; discriminators fresh (the module kept no training state at that epoch)"
            }
        );
    }
    let losses = folder.log(
        LOSSES,
        &format!("epoch,{},seconds", StepLosses::CSV_HEADER),
        request
            .resume
            .then_some(&first_rows(epochs_done) as KeepRow),
    )?;
    if epochs_done == 0 {
        let first = checkpoints.join(checkpoint_name(0));
        crate::io::write_atomically(&first, |p| {
            gan.generators
                .save(p)
                .with_context(|| format!("cannot write {}", p.display()))
        })?;
    }
    let total = c.total_epochs();
    let steps_per_epoch = (n_a.max(n_b) + c.batch_size - 1) / c.batch_size;
    tracing::info!(
        "{n_a} hand and {n_b} robot images of {}×{}, {} residual blocks, device {}; epochs {}..{total}",
        info.size[1],
        info.size[0],
        c.network.blocks_for(info.size[0].min(info.size[1])),
        runtime.device_label(),
        epochs_done + 1
    );
    let bar = progress.bar(
        (total.saturating_sub(epochs_done) as i64 * steps_per_epoch) as u64,
        "steps",
    );
    let grid_hand = hand.narrow(0, 0, n_a.min(6));
    for epoch in epochs_done..total {
        let start = std::time::Instant::now();
        // Every epoch reseeds its random streams, so a resumed run repeats what an
        // uninterrupted one would have drawn.
        tch::manual_seed(info.seed.wrapping_add(epoch as u64) as i64);
        gan.start_epoch(epoch, info.seed);
        let n = n_a.max(n_b);
        let order = Tensor::randperm(n, (Kind::Int64, runtime.device)).remainder(n_a);
        let b_index = Tensor::randint(n_b, [n], (Kind::Int64, runtime.device));
        let mut mean = StepLosses::default();
        let mut i = 0;
        while i < n {
            let len = c.batch_size.min(n - i);
            let mut a = hand.index_select(0, &order.narrow(0, i, len));
            let mut b = robot.index_select(0, &b_index.narrow(0, i, len));
            if c.flip {
                for x in [&mut a, &mut b] {
                    let mask = Tensor::rand([len, 1, 1, 1], (Kind::Float, runtime.device)).lt(0.5);
                    *x = x.flip([3]).where_self(&mask, x);
                }
            }
            let step = gan.step(&to_signed(&a), &to_signed(&b));
            mean.add(&step, len as f64 / n as f64);
            i += len;
            bar.inc(1);
        }
        let done = epoch + 1;
        let seconds = start.elapsed().as_secs_f64();
        losses.append(&format!("{done},{},{seconds:.2}", mean.csv()))?;
        plot_losses(losses.path(), &out.join("losses.png"))?;
        if done % c.checkpoint_every.max(1) == 0 || done == total {
            let path = checkpoints.join(checkpoint_name(done));
            crate::io::write_atomically(&path, |p| {
                gan.generators
                    .save(p)
                    .with_context(|| format!("cannot write {}", p.display()))
            })?;
            write_grid(&gan.g_a, &gan.g_b, &grid_hand, &out.join("grid.png"))?;
        }
        folder.save_dir(STATE, |dir| {
            gan.save_training_state(dir)
                .with_context(|| format!("cannot write {}", dir.display()))?;
            write_json(&dir.join(PROGRESS), &EpochsDone { epochs_done: done })
        })?;
        tracing::info!(
            "epoch {done}/{total} (lr {:.2e}): D_A {:.3} D_B {:.3} G_A {:.3} G_B {:.3} cycle {:.3}/{:.3}, {seconds:.1} s",
            c.learning_rate_at(epoch),
            mean.d_a,
            mean.d_b,
            mean.g_a,
            mean.g_b,
            mean.cycle_a,
            mean.cycle_b
        );
        crate::progress::stop_point(progress)?;
    }
    bar.finish();
    Ok(format!(
        "trained epochs {}..{total}; generator checkpoints in {}",
        epochs_done + 1,
        checkpoints.display()
    ))
}

/// The generators of a checkpoint file.
fn load_generators(
    run: &Path,
    checkpoint: &Path,
    device: Device,
) -> anyhow::Result<(Generator, Generator, nn::VarStore)> {
    let info: RunInfo = RunFolder::read(run, &TRANSLATION_RUN)?;
    let mut vs = nn::VarStore::new(device);
    let n = &info.config.network;
    let blocks = n.blocks_for(info.size[0].min(info.size[1]));
    let g_a = Generator::new(&(vs.root() / "g_a"), n.generator_filters, blocks);
    let g_b = Generator::new(&(vs.root() / "g_b"), n.generator_filters, blocks);
    vs.load(checkpoint)
        .with_context(|| format!("cannot load {}", checkpoint.display()))?;
    Ok((g_a, g_b, vs))
}

/// Checkpoints of a run, by epoch.
fn checkpoints(run: &Path) -> anyhow::Result<Vec<(usize, PathBuf)>> {
    let dir = run.join(CHECKPOINTS);
    let mut list: Vec<(usize, PathBuf)> = std::fs::read_dir(&dir)
        .with_context(|| format!("{}: not a translation run (no checkpoints/)", run.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter_map(|p| {
            let stem = p
                .file_stem()?
                .to_str()?
                .strip_prefix("epoch_")?
                .parse()
                .ok()?;
            (p.extension()? == "safetensors").then_some((stem, p))
        })
        .collect();
    list.sort();
    if list.is_empty() {
        bail!("{}: no checkpoints", dir.display());
    }
    Ok(list)
}

/// Scores of one checkpoint on the validation images.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct CheckpointScores {
    pub epoch: usize,
    pub variation_ratio: f64,
    pub psnr_db: Option<f64>,
    pub ssim: Option<f64>,
    /// Mean distance (px) between where a keypoint model finds the wrist in the translated
    /// image and in the true robot image of the same state.
    pub wrist_error_px: Option<f64>,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Selection {
    pub selected_epoch: usize,
    pub checkpoint: PathBuf,
    pub reason: String,
    pub min_variation: f64,
    pub scores: Vec<CheckpointScores>,
}

fn translate_batched(g_a: &Generator, images: &Tensor, batch: i64) -> Tensor {
    let n = images.size()[0];
    let mut out = Vec::new();
    tch::no_grad(|| {
        let mut i = 0;
        while i < n {
            let len = batch.min(n - i);
            out.push(to_unit(&g_a.forward(&to_signed(&images.narrow(0, i, len)))));
            i += len;
        }
    });
    Tensor::cat(&out, 0)
}

/// `watchlearn translate select`: scores every checkpoint and picks one.
pub fn select_command(
    run: &Path,
    hand: &Path,
    robot: Option<&Path>,
    keypoints: Option<&Path>,
    min_variation: f64,
    runtime: &Runtime,
) -> anyhow::Result<Selection> {
    if keypoints.is_some() && robot.is_none() {
        bail!(
            "a keypoint model compares translated images against the true robot images: give those too"
        );
    }
    let info: RunInfo = RunFolder::read(run, &TRANSLATION_RUN)?;
    let files = image_files(hand)?;
    let target = Some((info.size[1] as u32, info.size[0] as u32));
    let inputs = load_images(&files, target)?.to_device(runtime.device);
    let truth = match robot {
        Some(dir) => {
            let paired: Vec<PathBuf> = files
                .iter()
                .map(|f| dir.join(f.file_name().expect("files have names")))
                .collect();
            if let Some(missing) = paired.iter().find(|p| !p.is_file()) {
                bail!(
                    "{}: missing (the pair of a hand image of the same name)",
                    missing.display()
                );
            }
            Some(load_images(&paired, target)?.to_device(runtime.device))
        }
        None => None,
    };
    let keypoint_model = keypoints
        .map(|k| super::keypoints::load_model(k, runtime.device))
        .transpose()?;
    // Where the keypoint model finds the wrist; in the true robot images, the reference.
    let wrist = |images: &Tensor| -> Option<Tensor> {
        let (_, model) = keypoint_model.as_ref()?;
        let (uv, _) = watchlearn_keypoints::track::detect(model, images);
        Some(uv.select(1, 0))
    };
    let true_wrist = truth.as_ref().and_then(&wrist);
    let mut table = Vec::new();
    for (epoch, path) in checkpoints(run)? {
        let (g_a, _, _vs) = load_generators(run, &path, runtime.device)?;
        let outputs = translate_batched(&g_a, &inputs, 16);
        table.push(CheckpointScores {
            epoch,
            variation_ratio: scores::variation_ratio(&inputs, &outputs),
            psnr_db: truth.as_ref().map(|t| scores::psnr(&outputs, t)),
            ssim: truth.as_ref().map(|t| scores::ssim(&outputs, t)),
            wrist_error_px: true_wrist.as_ref().and_then(|reference| {
                let found = wrist(&outputs)?;
                let d = (found - reference)
                    .square()
                    .sum_dim_intlist(1, false, Kind::Float)
                    .sqrt();
                Some(d.mean(Kind::Double).double_value(&[]))
            }),
        });
    }
    let trained: Vec<&CheckpointScores> = table.iter().filter(|s| s.epoch > 0).collect();
    let alive: Vec<&CheckpointScores> = trained
        .iter()
        .copied()
        .filter(|s| s.variation_ratio >= min_variation)
        .collect();
    let (chosen, reason) = if alive.is_empty() {
        let best = trained
            .iter()
            .copied()
            .max_by(|a, b| a.variation_ratio.total_cmp(&b.variation_ratio))
            .unwrap_or(&table[0]);
        (
            best,
            format!(
                "every trained checkpoint is below the variation ratio {min_variation} (collapsed or untrained); took the least collapsed"
            ),
        )
    } else if truth.is_some() {
        let best = alive
            .iter()
            .copied()
            .max_by(|a, b| a.ssim.unwrap_or(0.0).total_cmp(&b.ssim.unwrap_or(0.0)))
            .expect("non-empty");
        (
            best,
            format!(
                "highest SSIM to the paired robot images ({:.3}, PSNR {:.1} dB) among the {} of {} trained checkpoints whose variation ratio is ≥ {min_variation}",
                best.ssim.unwrap_or(f64::NAN),
                best.psnr_db.unwrap_or(f64::NAN),
                alive.len(),
                trained.len()
            ),
        )
    } else {
        let last = *alive.last().expect("non-empty");
        (
            last,
            format!(
                "the latest trained checkpoint whose variation ratio ({:.3}) is ≥ {min_variation} (no paired images given)",
                last.variation_ratio
            ),
        )
    };
    let selection = Selection {
        selected_epoch: chosen.epoch,
        checkpoint: run.join(CHECKPOINTS).join(checkpoint_name(chosen.epoch)),
        reason,
        min_variation,
        scores: table.clone(),
    };
    write_json(&run.join(SELECTION), &selection)?;
    Ok(selection)
}

impl std::fmt::Display for Selection {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let mut text = String::from(
            "| epoch | variation ratio | PSNR (dB) | SSIM | wrist error (px) |\n|---|---|---|---|---|\n",
        );
        for s in &self.scores {
            let mark = if s.epoch == self.selected_epoch {
                " ←"
            } else {
                ""
            };
            text += &format!(
                "| {}{mark} | {:.3} | {} | {} | {} |\n",
                s.epoch,
                s.variation_ratio,
                s.psnr_db.map_or("-".into(), |v| format!("{v:.2}")),
                s.ssim.map_or("-".into(), |v| format!("{v:.3}")),
                s.wrist_error_px.map_or("-".into(), |v| format!("{v:.2}"))
            );
        }
        text += &format!("selected epoch {}: {}", self.selected_epoch, self.reason);
        f.write_str(&text)
    }
}

/// The checkpoint to use: `epoch` if given, else the run's selection, else its latest.
fn chosen_checkpoint(run: &Path, epoch: Option<usize>) -> anyhow::Result<(usize, PathBuf)> {
    let list = checkpoints(run)?;
    if let Some(e) = epoch {
        return list
            .into_iter()
            .find(|(x, _)| *x == e)
            .with_context(|| format!("{}: no checkpoint for epoch {e}", run.display()));
    }
    let selection = run.join(SELECTION);
    if selection.is_file() {
        let s: Selection = read_json(&selection)?;
        if let Some(found) = list.iter().find(|(x, _)| *x == s.selected_epoch) {
            return Ok(found.clone());
        }
    }
    Ok(list.last().expect("checked non-empty").clone())
}

/// A cache key for a pre-trained translation module: the SHA-256 of its chosen generators,
/// and of its discriminators when fine-tuning starts from them (`module_discriminators`).
pub(crate) fn module_key(module: &Path) -> anyhow::Result<String> {
    let (epoch, path) = chosen_checkpoint(module, None)?;
    let mut bytes =
        std::fs::read(&path).with_context(|| format!("cannot read {}", path.display()))?;
    if let Some(file) = module_discriminators(module, epoch)? {
        bytes.extend(
            std::fs::read(&file).with_context(|| format!("cannot read {}", file.display()))?,
        );
    }
    Ok(super::stages::sha256_hex(&bytes))
}

/// A module's discriminators if its training state is from `epoch`, the chosen one.
fn module_discriminators(module: &Path, epoch: usize) -> anyhow::Result<Option<PathBuf>> {
    let Some(dir) = state_dir(module) else {
        return Ok(None);
    };
    let done = read_json::<EpochsDone>(&dir.join(PROGRESS))?.epochs_done;
    Ok((done == epoch).then(|| dir.join("discriminators.safetensors")))
}

/// The episode at `episodes`, or the episodes of the folder (at least one).
pub fn episode_list(episodes: &Path) -> anyhow::Result<Vec<PathBuf>> {
    let list = if episodes.join("meta.json").is_file() {
        vec![episodes.to_path_buf()]
    } else {
        watchlearn_data::list_episodes(episodes)?
    };
    if list.is_empty() {
        bail!("{}: no episodes", episodes.display());
    }
    Ok(list)
}

/// `watchlearn translate apply`: translated frames beside the originals, per camera:
/// `<camera>/translated/NNNNNN.png` and `translated.json` (which model and checkpoint).
pub fn apply_command(
    episodes: &Path,
    run: &Path,
    epoch: Option<usize>,
    runtime: &Runtime,
    progress: &dyn Progress,
) -> anyhow::Result<String> {
    let (epoch, checkpoint) = chosen_checkpoint(run, epoch)?;
    let info: RunInfo = RunFolder::read(run, &TRANSLATION_RUN)?;
    let (g_a, _, _vs) = load_generators(run, &checkpoint, runtime.device)?;
    let list = episode_list(episodes)?;
    let mut frames_done = 0;
    for path in &list {
        let episode = watchlearn_data::Episode::open(path)?;
        for camera in episode.meta.views() {
            let files: Vec<PathBuf> = (0..episode.len())
                .map(|i| {
                    path.join(&camera.name)
                        .join("rgb")
                        .join(format!("{i:06}.png"))
                })
                .collect();
            // One read per frame: load_images resizes only frames that differ from the model.
            let (w, h) = (info.size[1] as u32, info.size[0] as u32);
            let first = image::image_dimensions(&files[0])
                .with_context(|| format!("cannot read image {}", files[0].display()))?;
            if first != (w, h) {
                tracing::info!(
                    "{}: {}×{} frames resized to the model's {w}×{h}",
                    path.display(),
                    first.0,
                    first.1
                );
            }
            let inputs = load_images(&files, Some((w, h)))?;
            let bar = progress.bar(files.len() as u64, &camera.name);
            let dir = path.join(&camera.name).join("translated");
            replace_dir(&dir, |temp| {
                let n = inputs.size()[0];
                let mut i = 0;
                while i < n {
                    let len = 16.min(n - i);
                    let batch = inputs.narrow(0, i, len).to_device(runtime.device);
                    let out = translate_batched(&g_a, &batch, len);
                    for j in 0..len {
                        let file = temp.join(format!("{:06}.png", i + j));
                        unit_to_rgb(&out.get(j))
                            .save(&file)
                            .with_context(|| format!("cannot write {}", file.display()))?;
                    }
                    bar.inc(len as u64);
                    i += len;
                }
                write_json(
                    &temp.join("translated.json"),
                    &serde_json::json!({
                        "run": std::path::absolute(run).unwrap_or(run.to_path_buf()),
                        "epoch": epoch,
                        "checkpoint": checkpoint,
                        "frames": n,
                    }),
                )
            })?;
            bar.finish();
            frames_done += files.len();
        }
    }
    Ok(format!(
        "translated {frames_done} frames of {} episode(s) with epoch {epoch} of {}",
        list.len(),
        run.display()
    ))
}

/// `watchlearn translate grid`: input / translated / reconstructed for the first `count`
/// images of a folder.
pub fn grid_command(
    run: &Path,
    hand: &Path,
    epoch: Option<usize>,
    count: usize,
    out: &Path,
    runtime: &Runtime,
) -> anyhow::Result<String> {
    let (epoch, checkpoint) = chosen_checkpoint(run, epoch)?;
    let info: RunInfo = RunFolder::read(run, &TRANSLATION_RUN)?;
    let (g_a, g_b, _vs) = load_generators(run, &checkpoint, runtime.device)?;
    let files = image_files(hand)?;
    let files = &files[..count.min(files.len())];
    let images = load_images(files, Some((info.size[1] as u32, info.size[0] as u32)))?
        .to_device(runtime.device);
    write_grid(&g_a, &g_b, &images, out)?;
    Ok(format!(
        "grid of {} images (input | translated | reconstructed), epoch {epoch}: {}",
        files.len(),
        out.display()
    ))
}
