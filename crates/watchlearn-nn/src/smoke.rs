//! The learning-stack smoke check: trains a small fully-convolutional net (strided conv,
//! depthwise-separable block, transposed-conv upsampling) to segment a bright disc in noise.
//!
//! It exercises exactly the libtorch pieces the real models rely on — grouped convolutions,
//! transposed convolutions, batch norm, Adam, the chosen device — and fails loudly when the
//! stack cannot learn, so `watchlearn smoke` is a meaningful end-to-end check of a setup.

use serde::{Deserialize, Serialize};
use tch::nn::{self, ModuleT, OptimizerConfig};
use tch::{Device, Kind, Tensor};

/// The `[smoke]` config section.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SmokeConfig {
    /// Optimisation steps.
    pub steps: usize,
    /// Images per step.
    pub batch_size: usize,
    /// Square image side, pixels; must be a multiple of 4 (two stride-2 stages).
    pub image_size: usize,
    pub learning_rate: f64,
    /// Minimum intersection-over-union on fresh images for the check to pass.
    pub min_iou: f64,
}

impl Default for SmokeConfig {
    fn default() -> Self {
        Self {
            steps: 300,
            batch_size: 16,
            image_size: 32,
            learning_rate: 3e-3,
            min_iou: 0.6,
        }
    }
}

#[derive(Debug, Clone, Serialize)]
pub struct SmokeReport {
    pub steps: usize,
    pub initial_loss: f64,
    pub final_loss: f64,
    pub initial_iou: f64,
    pub final_iou: f64,
    pub parameters: i64,
    pub seconds: f64,
}

#[derive(Debug, thiserror::Error)]
pub enum SmokeError {
    #[error("smoke.image_size = {0}: must be a positive multiple of 4")]
    ImageSize(usize),
    #[error("smoke.{0} must be positive")]
    NotPositive(&'static str),
    #[error(
        "the learning stack did not learn: IoU {final_iou:.3} < smoke.min_iou {min_iou} after {steps} steps (loss {initial_loss:.4} -> {final_loss:.4})"
    )]
    DidNotLearn {
        final_iou: f64,
        min_iou: f64,
        steps: usize,
        initial_loss: f64,
        final_loss: f64,
    },
    #[error(transparent)]
    Torch(#[from] tch::TchError),
}

fn conv_config(kernel: i64, stride: i64, groups: i64) -> nn::ConvConfig {
    nn::ConvConfig {
        stride,
        padding: kernel / 2,
        groups,
        bias: false,
        ..Default::default()
    }
}

fn segmenter(p: &nn::Path) -> impl ModuleT + use<> {
    let c = 16;
    nn::seq_t()
        .add(nn::conv2d(p / "stem", 3, c, 3, conv_config(3, 2, 1)))
        .add(nn::batch_norm2d(p / "bn1", c, Default::default()))
        .add_fn(|x| x.silu())
        .add(nn::conv2d(p / "depthwise", c, c, 3, conv_config(3, 2, c)))
        .add(nn::conv2d(p / "pointwise", c, c, 1, conv_config(1, 1, 1)))
        .add(nn::batch_norm2d(p / "bn2", c, Default::default()))
        .add_fn(|x| x.silu())
        .add(nn::conv_transpose2d(
            p / "decode",
            c,
            1,
            4,
            nn::ConvTransposeConfig {
                stride: 4,
                ..Default::default()
            },
        ))
}

/// A batch of RGB noise images in [0, 1] with one brighter disc each, and the disc masks.
fn disc_batch(batch: usize, size: usize, device: Device) -> (Tensor, Tensor) {
    let b = batch as i64;
    let s = size as i64;
    let opts = (Kind::Float, device);
    let centre = Tensor::rand([b, 2, 1, 1], opts) * (s as f64 * 0.6) + s as f64 * 0.2;
    let radius = Tensor::rand([b, 1, 1, 1], opts) * (s as f64 * 0.1) + s as f64 * 0.1;
    let coords = Tensor::arange(s, opts) + 0.5;
    let dy = coords.view([1, 1, s, 1]) - centre.narrow(1, 1, 1);
    let dx = coords.view([1, 1, 1, s]) - centre.narrow(1, 0, 1);
    let mask = (dx.square() + dy.square())
        .le_tensor(&radius.square())
        .to_kind(Kind::Float);
    let background = Tensor::rand([b, 3, 1, 1], opts) * 0.5;
    let noise = Tensor::randn([b, 3, s, s], opts) * 0.15;
    let images = (background + noise + &mask * 0.45).clamp(0.0, 1.0);
    (images, mask)
}

fn iou(logits: &Tensor, mask: &Tensor) -> f64 {
    let predicted = logits.gt(0.0);
    let truth = mask.gt(0.5);
    let intersection = predicted
        .logical_and(&truth)
        .sum(Kind::Float)
        .double_value(&[]);
    let union = predicted
        .logical_or(&truth)
        .sum(Kind::Float)
        .double_value(&[]);
    if union == 0.0 {
        1.0
    } else {
        intersection / union
    }
}

/// Runs the check. `on_step(step, loss)` is called after every optimisation step (progress).
/// Randomness comes from libtorch's generator: seed it first (see [`crate::Runtime::init`]).
pub fn run_smoke(
    config: &SmokeConfig,
    device: Device,
    mut on_step: impl FnMut(usize, f64),
) -> Result<SmokeReport, SmokeError> {
    if config.image_size == 0 || !config.image_size.is_multiple_of(4) {
        return Err(SmokeError::ImageSize(config.image_size));
    }
    for (name, value) in [("steps", config.steps), ("batch_size", config.batch_size)] {
        if value == 0 {
            return Err(SmokeError::NotPositive(name));
        }
    }
    let start = std::time::Instant::now();
    let vs = nn::VarStore::new(device);
    let net = segmenter(&vs.root());
    let mut opt = nn::Adam::default().build(&vs, config.learning_rate)?;
    let (eval_images, eval_masks) = disc_batch(64, config.image_size, device);
    let evaluate = |net: &dyn ModuleT| {
        let _guard = tch::no_grad_guard();
        let logits = net.forward_t(&eval_images, false);
        let loss = logits.binary_cross_entropy_with_logits::<Tensor>(
            &eval_masks,
            None,
            None,
            tch::Reduction::Mean,
        );
        (loss.double_value(&[]), iou(&logits, &eval_masks))
    };
    let (initial_loss, initial_iou) = evaluate(&net);
    for step in 0..config.steps {
        let (images, masks) = disc_batch(config.batch_size, config.image_size, device);
        let logits = net.forward_t(&images, true);
        let loss = logits.binary_cross_entropy_with_logits::<Tensor>(
            &masks,
            None,
            None,
            tch::Reduction::Mean,
        );
        opt.backward_step(&loss);
        on_step(step + 1, loss.double_value(&[]));
    }
    let (final_loss, final_iou) = evaluate(&net);
    let parameters = vs
        .trainable_variables()
        .iter()
        .map(Tensor::numel)
        .sum::<usize>() as i64;
    if final_iou < config.min_iou {
        return Err(SmokeError::DidNotLearn {
            final_iou,
            min_iou: config.min_iou,
            steps: config.steps,
            initial_loss,
            final_loss,
        });
    }
    Ok(SmokeReport {
        steps: config.steps,
        initial_loss,
        final_loss,
        initial_iou,
        final_iou,
        parameters,
        seconds: start.elapsed().as_secs_f64(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn smoke_net_learns_to_segment_discs_on_cpu() {
        tch::manual_seed(7);
        let report = run_smoke(&SmokeConfig::default(), Device::Cpu, |_, _| {}).unwrap();
        assert!(report.final_loss < 0.5 * report.initial_loss, "{report:?}");
        assert!(report.final_iou > report.initial_iou + 0.3, "{report:?}");
    }

    #[test]
    fn rejects_image_sizes_the_net_cannot_round_trip() {
        let config = SmokeConfig {
            image_size: 30,
            ..Default::default()
        };
        let err = run_smoke(&config, Device::Cpu, |_, _| {}).unwrap_err();
        assert_eq!(
            err.to_string(),
            "smoke.image_size = 30: must be a positive multiple of 4"
        );
    }
}
