//! Behaviour cloning (paper Fig. 8): one EfficientNet encoder per camera view (global average
//! pool of its last stage), the views' features concatenated, three fully connected layers
//! with ReLU between them and a tanh output, trained with MSE on actions normalised to
//! (−1, 1) — the Gaussian log-likelihood at a fixed variance — and random-shift augmentation.

use serde::{Deserialize, Serialize};
use tch::nn;
use tch::{Kind, Tensor};
use watchlearn_nn::Adam;
use watchlearn_nn::efficientnet::{EfficientNet, EfficientNetVariant, imagenet_normalise};

use crate::augment::{colour_jitter, random_shift};

/// The `[bc]` config.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct BcConfig {
    pub backbone: EfficientNetVariant,
    /// Widths of the first two fully connected layers (the third gives the actions).
    pub hidden: [i64; 2],
    pub learning_rate: f64,
    pub batch_size: i64,
    pub epochs: usize,
    /// Random-shift padding as a fraction of the image side (4 px at 84², as DrQ).
    pub shift_fraction: f64,
    /// Colour-jitter strength (brightness, contrast, saturation factors in 1 ± this); 0 = off.
    pub colour_jitter: f64,
    /// The fraction of the tanh output's (−1, 1) that the demonstrations' action range fills
    /// (`ActionNormaliser::fit_within`); 1 = their extremes at ±1, tanh's asymptotes.
    pub action_range_fraction: f64,
    /// Also feed the head the grasp's displacement since the episode began (its translation and,
    /// for pouring, its rotation: the running sum of the demonstration's actions; on the robot,
    /// its measured TCP minus the TCP it started at). Why: every failing BC rollout looked at
    /// carried the object past the target — the image alone did not tell the policy how far
    /// it had come. Not the paper's (its policy sees images only); off by default. Relative,
    /// so it needs no camera-to-robot calibration.
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub odometry: bool,
    /// Also feed the head where the grasp is in the robot frame (its TCP position and, for
    /// pouring, its tilt; demonstrations: the tracked start plus the running sum of the
    /// actions; the robot: its measured TCP and gripper angle). Why: the start offsets move
    /// the robot, not the target, so "how far have I come" (`odometry`) cannot tell a policy
    /// where the target is from an offset start, and 64² images barely can; the position
    /// can. Needs the camera's pose in the robot frame (the overlay's, or a calibration) for
    /// human demonstrations. Not the paper's; off by default.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub position: bool,
}

impl BcConfig {
    /// Width of the head's non-image input for `action_dim` actions: the displacement since
    /// the start (`odometry`), then the position (`position`), each `action_dim` wide.
    pub fn proprio_width(&self, action_dim: i64) -> i64 {
        action_dim * (i64::from(self.odometry) + i64::from(self.position))
    }
}

impl Default for BcConfig {
    fn default() -> Self {
        Self {
            backbone: EfficientNetVariant::Small,
            hidden: [256, 256],
            learning_rate: 3e-4,
            batch_size: 32,
            epochs: 30,
            shift_fraction: 0.05,
            colour_jitter: 0.0,
            action_range_fraction: 1.0,
            odometry: false,
            position: false,
        }
    }
}

/// How the views' images are laid out in memory on their way into the encoders.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ImageLayout {
    /// N×C×H×W strides, as the images arrive.
    ChannelsFirst,
    /// The same N×C×H×W tensor with N×H×W×C strides ("channels last"). libtorch's CPU
    /// convolutions (oneDNN) then run the depthwise and pointwise convs of every MBConv
    /// block without reordering each activation: a BC training step at 64² is 1.4× faster on
    /// 2 cores (`watchlearn bench bc` times both in one run; docs/benchmarks.md). Same values up to
    /// float rounding (tested).
    ChannelsLast,
}

#[derive(Debug)]
pub struct BcPolicy {
    pub config: BcConfig,
    pub views: usize,
    pub action_dim: i64,
    /// Channels last unless a benchmark asks for the baseline; not part of the config (it
    /// changes the speed, not the model).
    pub layout: ImageLayout,
    encoders: Vec<EfficientNet>,
    fc1: nn::Linear,
    fc2: nn::Linear,
    out: nn::Linear,
}

/// Demonstrations as tensors: per view N×3×H×W in [0, 1], N×A actions in (−1, 1), and with
/// `BcConfig::odometry` or `position` the head's other input (`BcConfig::proprio_width`
/// columns: the normalised displacement since each episode's start, then the position).
#[derive(Debug)]
pub struct DemoTensors {
    pub views: Vec<Tensor>,
    pub actions: Tensor,
    pub proprio: Option<Tensor>,
}

impl DemoTensors {
    pub fn len(&self) -> i64 {
        self.actions.size()[0]
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

impl BcPolicy {
    /// Encoders live under `encoder<i>.features.*` (torchvision names, so ImageNet weights can
    /// be loaded per view), the head under `head.*`.
    pub fn new(root: &nn::Path, config: BcConfig, views: usize, action_dim: i64) -> Self {
        let encoders: Vec<EfficientNet> = (0..views)
            .map(|i| EfficientNet::new(&(root / format!("encoder{i}")), config.backbone))
            .collect();
        let width: i64 = encoders
            .iter()
            .map(|e| *e.channels.last().expect("stages"))
            .sum::<i64>()
            + config.proprio_width(action_dim);
        let head = root / "head";
        let [h1, h2] = config.hidden;
        Self {
            fc1: nn::linear(&head / "fc1", width, h1, Default::default()),
            fc2: nn::linear(&head / "fc2", h1, h2, Default::default()),
            out: nn::linear(&head / "out", h2, action_dim, Default::default()),
            config,
            views,
            action_dim,
            layout: ImageLayout::ChannelsLast,
            encoders,
        }
    }

    /// See [`EfficientNet::set_dense_depthwise`]: speed only, for benchmarks.
    pub fn set_dense_depthwise(&mut self, on: bool) {
        for e in &mut self.encoders {
            e.set_dense_depthwise(on);
        }
    }

    /// Normalised actions N×A in (−1, 1) for images N×3×H×W per view and, when the policy
    /// takes it (`BcConfig::proprio_width` > 0), its other input: the normalised displacement
    /// since the start and/or position.
    pub fn forward_t(&self, views: &[Tensor], proprio: Option<&Tensor>, train: bool) -> Tensor {
        assert_eq!(views.len(), self.views, "one image batch per view");
        let mut features: Vec<Tensor> = self
            .encoders
            .iter()
            .zip(views)
            .map(|(e, x)| {
                let x = imagenet_normalise(x);
                let x = match self.layout {
                    ImageLayout::ChannelsFirst => x,
                    ImageLayout::ChannelsLast => {
                        x.permute([0, 2, 3, 1]).contiguous().permute([0, 3, 1, 2])
                    }
                };
                let stages = e.features(&x, train);
                stages
                    .last()
                    .expect("stages")
                    .mean_dim([2i64, 3].as_slice(), false, Kind::Float)
            })
            .collect();
        if self.config.proprio_width(self.action_dim) > 0 {
            let proprio = proprio.expect("this policy takes its displacement or position");
            features.push(proprio.to_kind(Kind::Float));
        }
        Tensor::cat(&features, 1)
            .apply(&self.fc1)
            .relu()
            .apply(&self.fc2)
            .relu()
            .apply(&self.out)
            .tanh()
    }

    /// Evaluation-mode actions (normalised), without gradients.
    pub fn act(&self, views: &[Tensor], proprio: Option<&Tensor>) -> Tensor {
        tch::no_grad(|| self.forward_t(views, proprio, false))
    }

    /// MSE of the policy on `data` (normalised units), evaluation mode.
    pub fn loss_on(&self, data: &DemoTensors) -> f64 {
        let n = data.len();
        let mut sum = 0.0;
        let mut start = 0;
        while start < n {
            let len = self.config.batch_size.min(n - start);
            let views: Vec<Tensor> = data.views.iter().map(|v| v.narrow(0, start, len)).collect();
            let proprio = data.proprio.as_ref().map(|o| o.narrow(0, start, len));
            let pred = self.act(&views, proprio.as_ref());
            sum += (pred - data.actions.narrow(0, start, len))
                .square()
                .sum(Kind::Double)
                .double_value(&[]);
            start += len;
        }
        sum / (n * self.action_dim) as f64
    }
}

/// Why a backbone's weights cannot initialise BC's encoders.
#[derive(Debug, thiserror::Error)]
pub enum EncoderInitError {
    #[error(
        "the backbone has no `features.*` weights (expected an EfficientNet, torchvision names)"
    )]
    NoBackbone,
    #[error(
        "encoder weight `{0}` has no counterpart `{1}` in the backbone (another EfficientNet variant?)"
    )]
    Missing(String, String),
    #[error(
        "`{name}`: backbone shape {from:?}, encoder shape {to:?} (another EfficientNet variant?)"
    )]
    Shape {
        name: String,
        from: Vec<i64>,
        to: Vec<i64>,
    },
}

/// Copies a trained EfficientNet backbone (`features.*`, as the keypoint model and torchvision
/// name it; batch-norm statistics included) into every view's encoder of a BC policy built on
/// `vs`, leaving the head at its random initialisation. Every encoder weight must be covered,
/// so that a variant mismatch is an error and not a half-initialised network. Returns the
/// number of tensors copied. Why: the keypoint model has learnt to find the hand in these
/// cameras' images, the feature BC's actions depend on, while a random encoder learns it from
/// BC's few thousand frames, differently for every initialisation.
pub fn init_encoders_from(
    vs: &nn::VarStore,
    backbone: &[(String, Tensor)],
) -> Result<usize, EncoderInitError> {
    let source: std::collections::HashMap<&str, &Tensor> = backbone
        .iter()
        .filter(|(name, _)| name.starts_with("features."))
        .map(|(name, t)| (name.as_str(), t))
        .collect();
    if source.is_empty() {
        return Err(EncoderInitError::NoBackbone);
    }
    let mut copied = 0;
    let mut variables: Vec<(String, Tensor)> = vs.variables().into_iter().collect();
    variables.sort_by(|a, b| a.0.cmp(&b.0));
    tch::no_grad(|| {
        for (name, mut target) in variables {
            let Some(rest) = name.strip_prefix("encoder") else {
                continue;
            };
            let Some((_, inner)) = rest.split_once('.') else {
                continue;
            };
            let from = source
                .get(inner)
                .ok_or_else(|| EncoderInitError::Missing(name.clone(), inner.to_string()))?;
            if from.size() != target.size() {
                return Err(EncoderInitError::Shape {
                    name,
                    from: from.size(),
                    to: target.size(),
                });
            }
            target.copy_(&from.to_device(target.device()).to_kind(target.kind()));
            copied += 1;
        }
        Ok(copied)
    })
}

/// Re-estimates batch norm's running statistics for the current weights ("precise BN", Wu &
/// Johnson 2021): `passes` passes over `data` in random minibatches, training-mode forward
/// without gradients. The running averages kept during training mix statistics of many past
/// weights; after fast-changing training they can be far from the final network's, and acting
/// (evaluation mode) uses them. Measured on 8 images, batch 8, 30 epochs: acting-mode MSE 0.52
/// before, 0.026 after, against 1e-4 in training mode.
pub fn recalibrate_batch_norm(policy: &BcPolicy, data: &DemoTensors, passes: usize) {
    let n = data.len();
    let batch = policy.config.batch_size;
    tch::no_grad(|| {
        for _ in 0..passes {
            let order = Tensor::randperm(n, (Kind::Int64, data.actions.device()));
            let mut i = 0;
            while i < n {
                let len = batch.min(n - i);
                let idx = order.narrow(0, i, len);
                let views: Vec<Tensor> =
                    data.views.iter().map(|v| v.index_select(0, &idx)).collect();
                // Batch norm lives in the encoders only: the head's inputs do not change the
                // statistics, so images without a displacement (`bc adapt`) get zeros.
                let width = policy.config.proprio_width(policy.action_dim);
                let proprio = match &data.proprio {
                    Some(o) => Some(o.index_select(0, &idx)),
                    None if width > 0 => Some(Tensor::zeros(
                        [len, width],
                        (Kind::Float, data.actions.device()),
                    )),
                    None => None,
                };
                let _ = policy.forward_t(&views, proprio.as_ref(), true);
                i += len;
            }
        }
    });
}

/// Forward passes of the recalibration: with batch norm's momentum 0.1 the running averages
/// have forgotten the old statistics to < 1 % after 44 batches.
pub fn recalibration_passes(n: i64, batch: i64) -> usize {
    let batches_per_pass = ((n + batch - 1) / batch).max(1);
    (44 + batches_per_pass - 1).div_euclid(batches_per_pass) as usize
}

/// Trains for epochs `first_epoch..config.epochs`, calling `on_epoch(epoch, mean training
/// loss, optimizer)` after each (for checkpoints; an error there stops training). Batch norm's
/// statistics are recalibrated before the last epoch's callback, so the final checkpoint acts
/// as it trained.
pub fn train<E>(
    policy: &BcPolicy,
    optimizer: &mut Adam,
    data: &DemoTensors,
    first_epoch: usize,
    mut on_epoch: impl FnMut(usize, f64, &Adam) -> Result<(), E>,
) -> Result<Vec<f64>, E> {
    let c = &policy.config;
    let n = data.len();
    let device = data.actions.device();
    let mut losses = Vec::new();
    for epoch in first_epoch..c.epochs {
        // Cosine decay towards zero: besides the usual gain, the weights settle at the end, so
        // batch norm's running statistics (averaged over the last steps) describe the final
        // network; at a constant rate the acting-mode error stayed ~1000× the training error.
        let t = epoch as f64 / c.epochs.max(1) as f64;
        optimizer.learning_rate = c.learning_rate * 0.5 * (1.0 + (std::f64::consts::PI * t).cos());
        let order = Tensor::randperm(n, (Kind::Int64, device));
        let (mut sum, mut i) = (0.0, 0);
        while i < n {
            let len = c.batch_size.min(n - i);
            let idx = order.narrow(0, i, len);
            let views: Vec<Tensor> = data
                .views
                .iter()
                .map(|v| {
                    let batch = v.index_select(0, &idx);
                    let pad = (c.shift_fraction * batch.size()[2] as f64).round() as i64;
                    colour_jitter(&random_shift(&batch, pad), c.colour_jitter)
                })
                .collect();
            let target = data.actions.index_select(0, &idx);
            let proprio = data.proprio.as_ref().map(|o| o.index_select(0, &idx));
            let loss = policy
                .forward_t(&views, proprio.as_ref(), true)
                .mse_loss(&target, tch::Reduction::Mean);
            optimizer.backward_step(&loss);
            sum += loss.double_value(&[]) * len as f64;
            i += len;
        }
        let mean = sum / n as f64;
        if epoch + 1 == c.epochs {
            recalibrate_batch_norm(policy, data, recalibration_passes(n, c.batch_size));
        }
        on_epoch(epoch + 1, mean, optimizer)?;
        losses.push(mean);
    }
    Ok(losses)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::normalise::ActionNormaliser;
    use tch::Device;

    #[test]
    fn drives_the_loss_near_zero_and_reproduces_the_demo_actions() {
        tch::manual_seed(0);
        let n = 16;
        // Two views of sixteen distinct "scenes", each with its own action; minibatches of 8,
        // so that the net cannot lean on one fixed batch's statistics.
        let views: Vec<Tensor> = (0..2)
            .map(|_| {
                Tensor::rand([n, 3, 8, 8], (Kind::Float, Device::Cpu)).upsample_nearest2d(
                    [32, 32],
                    None,
                    None,
                )
            })
            .collect();
        let raw: Vec<Vec<f64>> = (0..n)
            .map(|i| {
                let t = i as f64 / (n - 1) as f64;
                vec![0.02 * t - 0.01, 0.01 * (1.0 - t), 0.005 * (t * 6.0).sin()]
            })
            .collect();
        let norm = ActionNormaliser::fit(&raw);
        let flat: Vec<f64> = raw.iter().flatten().copied().collect();
        let actions = norm
            .normalise(&Tensor::from_slice(&flat).view([n, 3]))
            .to_kind(Kind::Float);
        let data = DemoTensors {
            views,
            actions,
            proprio: None,
        };
        let vs = nn::VarStore::new(Device::Cpu);
        let config = BcConfig {
            batch_size: 8,
            epochs: 40,
            learning_rate: 2e-3,
            shift_fraction: 0.0,
            hidden: [64, 64],
            ..Default::default()
        };
        let policy = BcPolicy::new(&vs.root(), config, 2, 3);
        let before = policy.loss_on(&data);
        let mut adam = Adam::new(&vs, 2e-3);
        let losses = train(&policy, &mut adam, &data, 0, |_, _, _| Ok::<(), ()>(())).unwrap();
        let after = policy.loss_on(&data);
        assert!(before > 0.3, "untrained loss {before}");
        // Acting mode (running batch-norm statistics, recalibrated) must have learnt the
        // demonstrations: ≥ 6× below the untrained error (measured 10×: 0.44 → 0.044, with
        // training-mode loss 0.02; 80 epochs reach 0.026 / 0.008).
        assert!(
            after < before / 6.0,
            "loss {before} -> {after} (last train {:?})",
            losses.last()
        );
        let predicted = norm.denormalise(&policy.act(&data.views, None).to_kind(Kind::Double));
        let predicted = Vec::<f64>::try_from(predicted.flatten(0, -1)).unwrap();
        let range = [0.02, 0.01, 0.01];
        let mean_error: f64 = predicted
            .iter()
            .zip(&flat)
            .enumerate()
            .map(|(i, (p, t))| (p - t).abs() / range[i % 3])
            .sum::<f64>()
            / flat.len() as f64;
        assert!(
            mean_error < 0.1,
            "mean action error {mean_error} of the range"
        );
    }

    #[test]
    fn encoders_start_from_the_backbone_and_a_variant_mismatch_is_an_error() {
        tch::manual_seed(1);
        let source = nn::VarStore::new(Device::Cpu);
        let _backbone = EfficientNet::new(&source.root(), EfficientNetVariant::Small);
        // Batch-norm statistics too: a trained backbone's are not the initial 0 / 1.
        for (name, mut t) in source.variables() {
            if name.ends_with("running_mean") {
                tch::no_grad(|| {
                    let _ = t.fill_(0.25);
                });
            }
        }
        let tensors: Vec<(String, Tensor)> = source.variables().into_iter().collect();
        let vs = nn::VarStore::new(Device::Cpu);
        let _policy = BcPolicy::new(&vs.root(), BcConfig::default(), 2, 3);
        let head_before = vs.variables()["head.out.weight"].copy();
        let copied = init_encoders_from(&vs, &tensors).unwrap();
        assert_eq!(
            copied,
            2 * tensors.len(),
            "every backbone tensor, once per view"
        );
        let encoders = vs.variables();
        for (name, t) in &tensors {
            for view in 0..2 {
                let e = &encoders[&format!("encoder{view}.{name}")];
                assert!(e.equal(t), "encoder{view}.{name} differs from the backbone");
            }
        }
        assert!(
            encoders["head.out.weight"].equal(&head_before),
            "head untouched"
        );
        let other = nn::VarStore::new(Device::Cpu);
        let _b0 = EfficientNet::new(&other.root(), EfficientNetVariant::B0);
        let b0: Vec<(String, Tensor)> = other.variables().into_iter().collect();
        assert!(
            init_encoders_from(&vs, &b0).is_err(),
            "B0 into Small must fail"
        );
        assert!(matches!(
            init_encoders_from(&vs, &[]),
            Err(EncoderInitError::NoBackbone)
        ));
    }

    #[test]
    fn with_odometry_one_scene_gets_the_action_its_displacement_calls_for() {
        // Eight scenes, each seen twice: once early (displacement −m, move along +x) and once
        // late (+m, move back), as when the gripper has passed the target in a frame that
        // looks like an earlier one. From the image alone the two cannot be told apart.
        tch::manual_seed(2);
        let n = 16;
        let scenes = Tensor::rand([8, 3, 32, 32], (Kind::Float, Device::Cpu));
        let views = vec![Tensor::cat(&[&scenes, &scenes], 0)];
        let magnitude: Vec<f32> = (0..n).map(|k| 0.3 + 0.1 * (k % 8) as f32).collect();
        let sign: Vec<f32> = (0..n).map(|k| if k < 8 { -1.0 } else { 1.0 }).collect();
        let odometry = (Tensor::from_slice(&magnitude) * Tensor::from_slice(&sign))
            .unsqueeze(1)
            .repeat([1, 3]);
        let actions = &odometry * -0.8;
        let data = DemoTensors {
            views,
            actions,
            proprio: Some(odometry),
        };
        let config = BcConfig {
            batch_size: 8,
            epochs: 60,
            learning_rate: 3e-3,
            shift_fraction: 0.0,
            hidden: [32, 32],
            odometry: true,
            ..Default::default()
        };
        let vs = nn::VarStore::new(Device::Cpu);
        let policy = BcPolicy::new(&vs.root(), config, 1, 3);
        let mut adam = Adam::new(&vs, 3e-3);
        train(&policy, &mut adam, &data, 0, |_, _, _| Ok::<(), ()>(())).unwrap();
        // A policy blind to the displacement can do no better than each scene's mean action,
        // 0: MSE 0.64 · mean(m²) = 0.30.
        let loss = policy.loss_on(&data);
        assert!(loss < 0.05, "MSE {loss} with the displacement as input");
        let predicted = policy.act(&data.views, data.proprio.as_ref());
        let (early, late) = (
            predicted.double_value(&[7, 0]),
            predicted.double_value(&[15, 0]),
        );
        assert!(
            early > 0.5 && late < -0.5,
            "same scene: early {early}, late {late}"
        );
    }

    #[test]
    fn outputs_are_in_the_tanh_range_with_one_row_per_sample() {
        let vs = nn::VarStore::new(Device::Cpu);
        let policy = BcPolicy::new(&vs.root(), BcConfig::default(), 1, 4);
        let x = Tensor::rand([3, 3, 32, 32], (Kind::Float, Device::Cpu)) * 10.0;
        let y = policy.forward_t(&[x], None, false);
        assert_eq!(y.size(), vec![3, 4]);
        assert!(y.abs().max().double_value(&[]) <= 1.0);
    }

    #[test]
    fn channels_last_computes_what_channels_first_does() {
        tch::manual_seed(3);
        let vs = nn::VarStore::new(Device::Cpu);
        let mut policy = BcPolicy::new(&vs.root(), BcConfig::default(), 2, 3);
        let views: Vec<Tensor> = (0..2)
            .map(|_| Tensor::rand([8, 3, 64, 64], (Kind::Float, Device::Cpu)))
            .collect();
        let target = Tensor::rand([8, 3], (Kind::Float, Device::Cpu)) * 2.0 - 1.0;
        // Acting outputs first (a train-mode pass moves batch norm's running statistics), then
        // every parameter's gradient in train mode (batch statistics), per layout.
        let mut acting = Vec::new();
        for layout in [ImageLayout::ChannelsFirst, ImageLayout::ChannelsLast] {
            policy.layout = layout;
            acting.push(policy.act(&views, None));
        }
        let gap = (&acting[0] - &acting[1]).abs().max().double_value(&[]);
        assert!(gap < 1e-5, "outputs differ by {gap}");
        let mut gradients = |layout: ImageLayout| -> Vec<Tensor> {
            policy.layout = layout;
            let mut vars = vs.trainable_variables();
            for v in &mut vars {
                v.zero_grad();
            }
            policy
                .forward_t(&views, None, true)
                .mse_loss(&target, tch::Reduction::Mean)
                .backward();
            vars.iter().map(|v| v.grad().copy()).collect()
        };
        let first_grads = gradients(ImageLayout::ChannelsFirst);
        let last_grads = gradients(ImageLayout::ChannelsLast);
        assert!(first_grads.len() > 50, "{} parameters", first_grads.len());
        // Relative to each gradient's size, with a floor for the ones that are zero but for
        // rounding (a conv's bias ahead of batch norm).
        for (a, b) in first_grads.iter().zip(&last_grads) {
            let scale = a.abs().max().double_value(&[]);
            let gap = (a - b).abs().max().double_value(&[]);
            assert!(
                gap <= 1e-3 * scale + 1e-5,
                "a gradient differs by {gap} (scale {scale})"
            );
        }
    }
}
