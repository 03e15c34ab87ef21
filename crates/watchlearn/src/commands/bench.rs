//! `watchlearn bench sim`: env steps per second with two RGB-D renders per step on one thread,
//! for both tasks, beside the PyBullet reference script run in the same invocation.

use std::path::Path;
use std::process::Command;
use std::time::Instant;

use anyhow::Context;
use serde::Serialize;
use watchlearn_sim::demonstrator::{Demonstrator, DemonstratorKind, HumanMotionConfig};
use watchlearn_sim::embodiment::Embodiment;
use watchlearn_sim::env::{Env, EnvConfig};
use watchlearn_sim::task::{Task, TaskKind};

#[derive(Debug, Serialize)]
struct TaskBench {
    task: TaskKind,
    steps: usize,
    /// Full env steps (physics + two renders + depth noise + ground truth).
    env_steps_per_s: f64,
    /// Physics and control only.
    physics_steps_per_s: f64,
    /// PyBullet reference, same work per step (None when not run).
    pybullet_steps_per_s: Option<f64>,
    ratio: Option<f64>,
}

/// Steps `env` with the oracle for `steps` steps (resetting when an episode ends); steps/s.
fn time_env(env: &mut Env, steps: usize) -> anyhow::Result<f64> {
    let mut seed = 0;
    env.reset(seed);
    let mut demo = Demonstrator::new(
        DemonstratorKind::Oracle,
        env.task(),
        HumanMotionConfig::default(),
        0,
    );
    let start = Instant::now();
    for _ in 0..steps {
        let action = demo.act(env.task());
        if env.step(&action)?.done {
            seed += 1;
            env.reset(seed);
        }
    }
    Ok(steps as f64 / start.elapsed().as_secs_f64())
}

fn time_physics(base: &EnvConfig, steps: usize) -> anyhow::Result<f64> {
    let mut seed = 0;
    let mut task = Task::reset(base.task, &base.tasks, Embodiment::Robot, seed)?;
    let start = Instant::now();
    for _ in 0..steps {
        let action = task.oracle_action();
        if task.step(&action)?.done {
            seed += 1;
            task = Task::reset(base.task, &base.tasks, Embodiment::Robot, seed)?;
        }
    }
    Ok(steps as f64 / start.elapsed().as_secs_f64())
}

fn pybullet(python: &Path, task: TaskKind, steps: usize, size: u32) -> anyhow::Result<f64> {
    let script = Path::new("bench/reference/pybullet_sim.py");
    let output = Command::new(python)
        .arg(script)
        .args([
            "--task",
            task.name(),
            "--steps",
            &steps.to_string(),
            "--size",
            &size.to_string(),
        ])
        .output()
        .with_context(|| format!("cannot run {} {}", python.display(), script.display()))?;
    if !output.status.success() {
        let stderr = String::from_utf8_lossy(&output.stderr);
        let last = stderr.lines().last().unwrap_or("no output");
        anyhow::bail!("{} failed: {last}", script.display());
    }
    let line = String::from_utf8_lossy(&output.stdout);
    let value: serde_json::Value = serde_json::from_str(line.trim())
        .with_context(|| format!("{}: unexpected output {line:?}", script.display()))?;
    value["steps_per_s"]
        .as_f64()
        .with_context(|| format!("{}: no steps_per_s in {line:?}", script.display()))
}

/// `watchlearn bench sim`.
pub fn sim(
    base: &EnvConfig,
    steps: usize,
    python: Option<&Path>,
    json: bool,
) -> anyhow::Result<()> {
    let mut results = Vec::new();
    for task in TaskKind::ALL {
        let config = EnvConfig {
            task,
            embodiment: Embodiment::Robot,
            ..base.clone()
        };
        let mut env = Env::new(config.clone())?;
        // One warm-up episode fills the rasterizer's mesh cache.
        time_env(&mut env, 20)?;
        let env_rate = time_env(&mut env, steps)?;
        let physics_rate = time_physics(&config, steps * 5)?;
        let reference = python
            .map(|py| pybullet(py, task, steps, base.cameras.size))
            .transpose()?;
        results.push(TaskBench {
            task,
            steps,
            env_steps_per_s: env_rate,
            physics_steps_per_s: physics_rate,
            pybullet_steps_per_s: reference,
            ratio: reference.map(|r| env_rate / r),
        });
    }
    if json {
        return crate::output::println(&serde_json::to_string_pretty(&results)?);
    }
    let views = base.cameras.views.len();
    let size = base.cameras.size;
    let mut text = format!(
        "env steps/s, {views} RGB-D renders of {size}×{size} per step, 1 thread\n\
         | task | watchlearn env | physics only | PyBullet | ratio |\n|---|---|---|---|---|\n"
    );
    for r in &results {
        text += &format!(
            "| {} | {:.0} | {:.0} | {} | {} |\n",
            r.task.name(),
            r.env_steps_per_s,
            r.physics_steps_per_s,
            r.pybullet_steps_per_s
                .map_or("not run".into(), |v| format!("{v:.1}")),
            r.ratio.map_or("-".into(), |v| format!("{v:.1}×")),
        );
    }
    crate::output::print(&text)
}

/// `watchlearn bench keypoints`: inference (batch 1, eval) and training-step time of the
/// keypoint network, beside the same network in PyTorch (bench/reference/keypoint_model.py).
pub fn keypoints(
    model_config: &watchlearn_keypoints::KeypointModelConfig,
    size: i64,
    train_size: i64,
    train_batch: i64,
    iters: usize,
    threads: usize,
    python: Option<&Path>,
) -> anyhow::Result<()> {
    use tch::{Kind, Tensor, nn};
    tch::set_num_threads(threads as i32);
    tch::manual_seed(0);
    let vs = nn::VarStore::new(tch::Device::Cpu);
    let model = watchlearn_keypoints::KeypointModel::new(&vs.root(), model_config.clone());
    let x = Tensor::rand([1, 3, size, size], (Kind::Float, tch::Device::Cpu));
    let infer_ms = tch::no_grad(|| {
        mean_ms(3, iters, || {
            let _ = model.forward_t(&x, false);
        })
    });
    let backbone_ms = tch::no_grad(|| {
        mean_ms(3, iters, || {
            let normalised = watchlearn_nn::efficientnet::imagenet_normalise(&x);
            let _ = model.backbone().features(&normalised, false);
        })
    });
    // The trainer's own optimizer (state saved with checkpoints), as `keypoints train` runs.
    let mut opt = watchlearn_nn::Adam::new(&vs, 1e-3);
    let xb = Tensor::rand(
        [train_batch, 3, train_size, train_size],
        (Kind::Float, tch::Device::Cpu),
    );
    let target = Tensor::rand(
        [train_batch, 3, train_size, train_size],
        (Kind::Float, tch::Device::Cpu),
    ) * 255.0;
    let train_ms = mean_ms(2, (iters / 4).max(3), || {
        let loss = model
            .forward_t(&xb, true)
            .mse_loss(&target, tch::Reduction::Mean);
        opt.backward_step(&loss);
    });
    let reference = python
        .map(|py| -> anyhow::Result<serde_json::Value> {
            let script = Path::new("bench/reference/keypoint_model.py");
            let variant = serde_json::to_value(model_config.backbone)?;
            let last_block = serde_json::to_value(model_config.last_block)?;
            run_reference(
                py,
                script,
                &[
                    "--variant",
                    variant.as_str().unwrap_or("b2"),
                    "--last-block",
                    last_block.as_str().unwrap_or("full"),
                    "--size",
                    &size.to_string(),
                    "--train-size",
                    &train_size.to_string(),
                    "--train-batch",
                    &train_batch.to_string(),
                    "--threads",
                    &threads.to_string(),
                    "--iters",
                    &iters.to_string(),
                ],
            )
        })
        .transpose()?;
    let mut text = format!(
        "keypoint model {:?}, last head block at {:?} resolution, {threads} threads\n| | watchlearn (tch) | PyTorch | ratio |\n|---|---|---|---|\n",
        model_config.backbone, model_config.last_block
    );
    let row = |name: &str, ours: f64, key: &str| {
        let theirs = reference.as_ref().and_then(|r| r[key].as_f64());
        format!(
            "| {name} | {ours:.1} ms | {} | {} |\n",
            theirs.map_or("not run".into(), |t| format!("{t:.1} ms")),
            theirs.map_or("-".into(), |t| format!("{:.2}", ours / t))
        )
    };
    text += &row(
        &format!("inference {size}², batch 1"),
        infer_ms,
        "inference_ms",
    );
    text += &row(
        &format!("backbone alone {size}², batch 1"),
        backbone_ms,
        "backbone_ms",
    );
    text += &row(
        &format!("training step {train_size}², batch {train_batch}"),
        train_ms,
        "train_step_ms",
    );
    crate::output::print(&text)
}

/// `watchlearn bench bc`: one BC training step as `bc train` takes it (a batch of two 64²
/// views, random shift and colour jitter as configured, MSE, Adam) three ways in one run: images
/// channels first with libtorch's convolutions (the baseline), channels last, and channels last
/// with small depthwise convolutions as matrices (how `bc train` runs on a CPU).
pub fn bc(
    config: &watchlearn_policy::BcConfig,
    size: i64,
    iters: usize,
    threads: usize,
) -> anyhow::Result<()> {
    use tch::{Kind, Tensor, nn};
    use watchlearn_policy::augment::{colour_jitter, random_shift};
    use watchlearn_policy::bc::ImageLayout;
    tch::set_num_threads(threads as i32);
    let device = tch::Device::Cpu;
    let batch = config.batch_size;
    let time_layout = |layout: ImageLayout, dense: bool| -> f64 {
        tch::manual_seed(0);
        let vs = nn::VarStore::new(device);
        let mut policy = watchlearn_policy::BcPolicy::new(&vs.root(), config.clone(), 2, 4);
        policy.layout = layout;
        policy.set_dense_depthwise(dense);
        let mut opt = watchlearn_nn::Adam::new(&vs, config.learning_rate);
        let images: Vec<Tensor> = (0..2)
            .map(|_| Tensor::rand([batch, 3, size, size], (Kind::Float, device)))
            .collect();
        let target = Tensor::rand([batch, 4], (Kind::Float, device)) * 2.0 - 1.0;
        let width = config.proprio_width(4);
        let proprio =
            (width > 0).then(|| Tensor::rand([batch, width], (Kind::Float, device)) * 2.0 - 1.0);
        let pad = (config.shift_fraction * size as f64).round() as i64;
        mean_ms(2, iters, || {
            let views: Vec<Tensor> = images
                .iter()
                .map(|v| colour_jitter(&random_shift(v, pad), config.colour_jitter))
                .collect();
            let loss = policy
                .forward_t(&views, proprio.as_ref(), true)
                .mse_loss(&target, tch::Reduction::Mean);
            opt.backward_step(&loss);
        })
    };
    let first = time_layout(ImageLayout::ChannelsFirst, false);
    let last = time_layout(ImageLayout::ChannelsLast, false);
    let dense = time_layout(ImageLayout::ChannelsLast, true);
    let text = format!(
        "BC training step, {:?} encoders × 2 views of {size}², batch {batch}, {threads} threads\n\
         | layout | ms per step | ms per sample | speed-up |\n|---|---|---|---|\n\
         | channels first, convolutions (baseline) | {first:.1} | {:.2} | 1.00 |\n\
         | channels last, convolutions | {last:.1} | {:.2} | {:.2} |\n\
         | channels last, small depthwise as matrices (`bc train`) | {dense:.1} | {:.2} | {:.2} |\n",
        config.backbone,
        first / batch as f64,
        last / batch as f64,
        first / last,
        dense / batch as f64,
        first / dense
    );
    crate::output::print(&text)
}

/// `watchlearn bench translate`: one CycleGAN training step at `size`² (generators, then
/// discriminators, image pools, Adam), against the same step in PyTorch.
pub fn translate(
    config: &watchlearn_translate::CycleGanConfig,
    size: i64,
    batch: i64,
    iters: usize,
    threads: usize,
    python: Option<&Path>,
) -> anyhow::Result<()> {
    use tch::{Kind, Tensor};
    tch::set_num_threads(threads as i32);
    tch::manual_seed(0);
    let mut gan = watchlearn_translate::CycleGan::new(config.clone(), size, tch::Device::Cpu, 0);
    let a = Tensor::rand([batch, 3, size, size], (Kind::Float, tch::Device::Cpu)) * 2.0 - 1.0;
    let b = Tensor::rand([batch, 3, size, size], (Kind::Float, tch::Device::Cpu)) * 2.0 - 1.0;
    let ours = mean_ms(2, iters, || {
        gan.step(&a, &b);
    });
    let n = &config.network;
    let blocks = n.blocks_for(size);
    let reference = python
        .map(|py| -> anyhow::Result<serde_json::Value> {
            let script = Path::new("bench/reference/cyclegan.py");
            run_reference(
                py,
                script,
                &[
                    "--size",
                    &size.to_string(),
                    "--batch",
                    &batch.to_string(),
                    "--ngf",
                    &n.generator_filters.to_string(),
                    "--ndf",
                    &n.discriminator_filters.to_string(),
                    "--blocks",
                    &blocks.to_string(),
                    "--threads",
                    &threads.to_string(),
                    "--iters",
                    &iters.to_string(),
                ],
            )
        })
        .transpose()?;
    let theirs = reference.as_ref().and_then(|r| r["train_step_ms"].as_f64());
    crate::output::print(&format!(
        "CycleGAN ngf {} ndf {}, {blocks} residual blocks, {threads} threads\n| | watchlearn (tch) | PyTorch | ratio |\n|---|---|---|---|\n| training step {size}², batch {batch} | {ours:.0} ms | {} | {} |\n",
        n.generator_filters,
        n.discriminator_filters,
        theirs.map_or("not run".into(), |t| format!("{t:.0} ms")),
        theirs.map_or("-".into(), |t| format!("{:.2}", ours / t)),
    ))
}

/// Mean wall time of `f` in milliseconds over `iters` calls, after `warmup` calls that are not
/// timed (libtorch allocates its buffers and picks its kernels on the first calls).
fn mean_ms(warmup: usize, iters: usize, mut f: impl FnMut()) -> f64 {
    for _ in 0..warmup {
        f();
    }
    let start = Instant::now();
    for _ in 0..iters {
        f();
    }
    start.elapsed().as_secs_f64() * 1000.0 / iters.max(1) as f64
}

/// Runs a reference script with `args` and parses the one JSON line it prints.
fn run_reference(py: &Path, script: &Path, args: &[&str]) -> anyhow::Result<serde_json::Value> {
    let output = Command::new(py)
        .arg(script)
        .args(args)
        .output()
        .with_context(|| format!("cannot run {} {}", py.display(), script.display()))?;
    if !output.status.success() {
        let stderr = String::from_utf8_lossy(&output.stderr);
        anyhow::bail!(
            "{} failed: {}",
            script.display(),
            stderr.lines().last().unwrap_or("")
        );
    }
    Ok(serde_json::from_slice(&output.stdout)?)
}

/// `watchlearn bench overlay`: the robot overlay's time per frame at `size`² on a simulated
/// human placement (one camera; the true person mask, so that the segmenter is timed on its
/// own), by step, against CycleGAN's generator translating the same frame (the paper's
/// translator at [translate.network]).
pub fn overlay(
    segment: &watchlearn_keypoints::segment::SegmentConfig,
    translate: &watchlearn_translate::CycleGanConfig,
    size: u32,
    segmenter_size: u32,
    frames: usize,
    threads: usize,
) -> anyhow::Result<()> {
    use tch::{Kind, Tensor, nn};
    use watchlearn_overlay::align::HandAligner;
    use watchlearn_overlay::{CleanPlate, PersonFrame, RobotPainter, composite, remove_person};
    use watchlearn_sim::render::Camera;
    tch::set_num_threads(threads as i32);
    let mut config = EnvConfig {
        task: TaskKind::Place,
        embodiment: Embodiment::Human,
        ..Default::default()
    };
    config.cameras.size = size;
    let mut env = Env::new(config)?;
    let mut obs = env.reset(0);
    let plate = env.observe_clean_plate().swap_remove(0);
    let plate = CleanPlate::full(plate.rgb, plate.depth_mm);
    let camera: Camera = env.cameras()[0].camera;
    let mut demo = Demonstrator::new(
        DemonstratorKind::Human,
        env.task(),
        HumanMotionConfig::default(),
        0,
    );
    let (mut painter, mut aligner) = (RobotPainter::new(), HandAligner::new());
    let mut ms = [0.0f64; 5];
    let mut out = Vec::new();
    let mut done = 0;
    while done < frames {
        let view = &obs.views[0];
        let mask: Vec<bool> = view
            .labels
            .iter()
            .map(|&l| l == watchlearn_sim::scene::labels::EFFECTOR)
            .collect();
        let frame = PersonFrame {
            width: view.width,
            height: view.height,
            rgb: &view.rgb,
            depth_mm: &view.depth_mm,
            person: &mask,
        };
        let mut lap = Instant::now();
        let mut tick = |i: usize, ms: &mut [f64; 5]| {
            ms[i] += lap.elapsed().as_secs_f64() * 1000.0;
            lap = Instant::now();
        };
        let cleaned = remove_person(&frame, &plate)?;
        tick(0, &mut ms);
        let _ = aligner.offset(&frame, &camera, &obs.state.tcp, obs.state.opening);
        tick(1, &mut ms);
        painter.pose(&obs.state.tcp);
        tick(2, &mut ms);
        let robot = painter.render(&camera, obs.state.opening);
        tick(3, &mut ms);
        composite(&cleaned, robot, &mut out);
        tick(4, &mut ms);
        done += 1;
        if obs.state.done || demo.finished() {
            obs = env.reset(done as u64);
            painter.reset();
            demo = Demonstrator::new(
                DemonstratorKind::Human,
                env.task(),
                HumanMotionConfig::default(),
                done as u64,
            );
        } else {
            let action = demo.act(env.task());
            obs = env.step(&action)?.obs;
        }
    }
    let per = ms.map(|v| v / frames as f64);
    let overlay_ms: f64 = per.iter().sum();
    let side = i64::from(size);
    let image = Tensor::rand([1, 3, side, side], (Kind::Float, tch::Device::Cpu));
    let vs = nn::VarStore::new(tch::Device::Cpu);
    let segmenter = watchlearn_keypoints::segment::PersonSegmenter::new(
        &vs.root(),
        segment.model.clone(),
        segment.clean_plate,
    );
    // With `[segment] clean_plate` the plate's entry is timed too (on a stand-in of the
    // plate's size: the time does not depend on what it shows).
    let plate = segment.clean_plate.then(|| image.zeros_like());
    let segment_ms = mean_ms(2, 10, || {
        let _ = segmenter.probabilities(&image, plate.as_ref(), 1);
    });
    let small = i64::from(segmenter_size);
    let segment_small_ms = mean_ms(2, 10, || {
        let _ = segmenter
            .probabilities_at(&image, plate.as_ref(), [small, small], 1)
            .ge(0.5);
    });
    let gan_vs = nn::VarStore::new(tch::Device::Cpu);
    let n = &translate.network;
    let generator = watchlearn_translate::model::Generator::new(
        &gan_vs.root(),
        n.generator_filters,
        n.blocks_for(side),
    );
    let signed = &image * 2.0 - 1.0;
    let cyclegan_ms = mean_ms(2, 10, || {
        tch::no_grad(|| {
            let _ = tch::nn::Module::forward(&generator, &signed);
        });
    });
    let text = format!(
        "Robot overlay at {size}², one camera, {frames} frames of simulated human placement, \
         {threads} thread(s)\n\
         | step | ms per frame |\n|---|---|\n\
         | person removal (clean plate, inpainting) | {:.2} |\n\
         | hand model aligned to the depth | {:.2} |\n\
         | IK from the previous frame | {:.2} |\n\
         | robot render | {:.2} |\n\
         | depth composite | {:.2} |\n\
         | **overlay, all of the above** | **{overlay_ms:.2}** |\n\
         | person segmenter ({:?} backbone, batch 1) at {size}² | {segment_ms:.2} |\n\
         | **overlay + segmenter at {size}²** | **{:.2}** |\n\
         | person segmenter at {segmenter_size}², resized in and out | {segment_small_ms:.2} |\n\
         | **overlay + segmenter at {segmenter_size}²** | **{:.2}** |\n\
         | CycleGAN generator ({} filters, {} blocks; the baseline) | {cyclegan_ms:.2} |\n\
         | ratio CycleGAN / (overlay + segmenter at {size}²) | {:.2} |\n\
         | ratio CycleGAN / (overlay + segmenter at {segmenter_size}²) | {:.2} |\n",
        per[0],
        per[1],
        per[2],
        per[3],
        per[4],
        segment.model.backbone,
        overlay_ms + segment_ms,
        overlay_ms + segment_small_ms,
        n.generator_filters,
        n.blocks_for(side),
        cyclegan_ms / (overlay_ms + segment_ms),
        cyclegan_ms / (overlay_ms + segment_small_ms),
    );
    crate::output::print(&text)
}
