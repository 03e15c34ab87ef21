//! EfficientNet B0–B7 as torchvision builds it (`torchvision.models.efficientnet_b*`): the same
//! layers under the same parameter names (`features.{stage}.{block}.block.{k}…`), so weights
//! saved from torchvision load unchanged, and the feature map of every stage is available for
//! U-shaped decoders and policy encoders.
//!
//! Written here rather than taken from `tch::vision::efficientnet` because that one pads like
//! TensorFlow ("same", asymmetric), which torchvision weights do not expect, and returns only
//! classifier logits, not the stage features a decoder needs.

use serde::{Deserialize, Serialize};
use tch::nn::{self, ModuleT};
use tch::{TchError, Tensor};

/// Width/depth multipliers of the standard variants, plus a small one for fast CPU runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum EfficientNetVariant {
    /// Width 0.5, depth 0.5: not a torchvision model; for tests and quick runs.
    Small,
    B0,
    B1,
    B2,
    B3,
    B4,
    B5,
    B6,
    B7,
}

impl std::str::FromStr for EfficientNetVariant {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        Ok(match s.to_ascii_lowercase().as_str() {
            "small" => Self::Small,
            "b0" => Self::B0,
            "b1" => Self::B1,
            "b2" => Self::B2,
            "b3" => Self::B3,
            "b4" => Self::B4,
            "b5" => Self::B5,
            "b6" => Self::B6,
            "b7" => Self::B7,
            _ => {
                return Err(format!(
                    "unknown EfficientNet variant '{s}' (small, b0 … b7)"
                ));
            }
        })
    }
}

impl EfficientNetVariant {
    /// (width multiplier, depth multiplier).
    pub fn multipliers(self) -> (f64, f64) {
        match self {
            Self::Small => (0.5, 0.5),
            Self::B0 => (1.0, 1.0),
            Self::B1 => (1.0, 1.1),
            Self::B2 => (1.1, 1.2),
            Self::B3 => (1.2, 1.4),
            Self::B4 => (1.4, 1.8),
            Self::B5 => (1.6, 2.2),
            Self::B6 => (1.8, 2.6),
            Self::B7 => (2.0, 3.1),
        }
    }

    /// torchvision uses BatchNorm2d defaults up to B4 and eps 1e-3, momentum 0.01 from B5 on.
    fn batch_norm(self) -> nn::BatchNormConfig {
        let (eps, momentum) = match self {
            Self::B5 | Self::B6 | Self::B7 => (1e-3, 0.01),
            _ => (1e-5, 0.1),
        };
        nn::BatchNormConfig {
            eps,
            momentum,
            ..Default::default()
        }
    }
}

/// torchvision's `_make_divisible`: round to a multiple of 8, never more than 10 % down.
fn make_divisible(v: f64, divisor: i64) -> i64 {
    let new_v = divisor.max((v + divisor as f64 / 2.0) as i64 / divisor * divisor);
    if (new_v as f64) < 0.9 * v {
        new_v + divisor
    } else {
        new_v
    }
}

#[derive(Debug, Clone, Copy)]
struct StageConfig {
    expand_ratio: f64,
    kernel: i64,
    stride: i64,
    input_channels: i64,
    out_channels: i64,
    layers: usize,
}

fn stage_configs(variant: EfficientNetVariant) -> Vec<StageConfig> {
    let (width, depth) = variant.multipliers();
    // (expand, kernel, stride, in, out, layers) of B0, torchvision's `_efficientnet_conf`.
    [
        (1.0, 3, 1, 32, 16, 1),
        (6.0, 3, 2, 16, 24, 2),
        (6.0, 5, 2, 24, 40, 2),
        (6.0, 3, 2, 40, 80, 3),
        (6.0, 5, 1, 80, 112, 3),
        (6.0, 5, 2, 112, 192, 4),
        (6.0, 3, 1, 192, 320, 1),
    ]
    .into_iter()
    .map(|(e, k, s, i, o, n)| StageConfig {
        expand_ratio: e,
        kernel: k,
        stride: s,
        input_channels: make_divisible(f64::from(i) * width, 8),
        out_channels: make_divisible(f64::from(o) * width, 8),
        layers: (f64::from(n) * depth).ceil() as usize,
    })
    .collect()
}

/// Conv (no bias) + batch norm + optional SiLU: torchvision's `Conv2dNormActivation`, whose
/// children are named `0` (conv) and `1` (norm).
#[derive(Debug)]
struct ConvBnAct {
    conv: nn::Conv2D,
    bn: nn::BatchNorm,
    silu: bool,
}

impl ConvBnAct {
    #[allow(clippy::too_many_arguments)]
    fn new(
        p: nn::Path,
        i: i64,
        o: i64,
        k: i64,
        stride: i64,
        groups: i64,
        silu: bool,
        bn: nn::BatchNormConfig,
    ) -> Self {
        let conv = nn::conv2d(
            &p / 0,
            i,
            o,
            k,
            nn::ConvConfig {
                stride,
                padding: (k - 1) / 2,
                groups,
                bias: false,
                ..Default::default()
            },
        );
        Self {
            conv,
            bn: nn::batch_norm2d(&p / 1, o, bn),
            silu,
        }
    }
}

impl ModuleT for ConvBnAct {
    fn forward_t(&self, xs: &Tensor, train: bool) -> Tensor {
        let ys = xs.apply(&self.conv).apply_t(&self.bn, train);
        if self.silu { ys.silu() } else { ys }
    }
}

#[derive(Debug)]
struct SqueezeExcitation {
    fc1: nn::Conv2D,
    fc2: nn::Conv2D,
}

impl ModuleT for SqueezeExcitation {
    fn forward_t(&self, xs: &Tensor, _train: bool) -> Tensor {
        let scale = xs
            .adaptive_avg_pool2d([1, 1])
            .apply(&self.fc1)
            .silu()
            .apply(&self.fc2)
            .sigmoid();
        xs * scale
    }
}

/// Mobile inverted bottleneck: 1×1 expand, depthwise k×k, squeeze-excitation, 1×1 project,
/// residual when the shapes match. (Stochastic depth drops whole residual branches in training;
/// torchvision uses it for ImageNet, we do not: our datasets are small and dropout is in heads.)
#[derive(Debug)]
struct MbConv {
    expand: Option<ConvBnAct>,
    depthwise: ConvBnAct,
    se: SqueezeExcitation,
    project: ConvBnAct,
    residual: bool,
}

impl MbConv {
    fn new(p: nn::Path, c: StageConfig, bn: nn::BatchNormConfig) -> Self {
        let p = &p / "block";
        let expanded = make_divisible(c.input_channels as f64 * c.expand_ratio, 8);
        let mut index = 0;
        let expand = (expanded != c.input_channels).then(|| {
            index += 1;
            ConvBnAct::new(&p / 0, c.input_channels, expanded, 1, 1, 1, true, bn)
        });
        let depthwise = ConvBnAct::new(
            &p / index,
            expanded,
            expanded,
            c.kernel,
            c.stride,
            expanded,
            true,
            bn,
        );
        let squeeze = (c.input_channels / 4).max(1);
        let se_path = &p / (index + 1);
        let se = SqueezeExcitation {
            fc1: nn::conv2d(&se_path / "fc1", expanded, squeeze, 1, Default::default()),
            fc2: nn::conv2d(&se_path / "fc2", squeeze, expanded, 1, Default::default()),
        };
        let project = ConvBnAct::new(
            &p / (index + 2),
            expanded,
            c.out_channels,
            1,
            1,
            1,
            false,
            bn,
        );
        Self {
            expand,
            depthwise,
            se,
            project,
            residual: c.stride == 1 && c.input_channels == c.out_channels,
        }
    }
}

impl ModuleT for MbConv {
    fn forward_t(&self, xs: &Tensor, train: bool) -> Tensor {
        let ys = match &self.expand {
            Some(e) => xs.apply_t(e, train),
            None => xs.shallow_clone(),
        };
        let ys = ys
            .apply_t(&self.depthwise, train)
            .apply_t(&self.se, train)
            .apply_t(&self.project, train);
        if self.residual { ys + xs } else { ys }
    }
}

/// The feature extractor (`features` in torchvision): stem, seven MBConv stages, final 1×1 conv.
#[derive(Debug)]
pub struct EfficientNet {
    pub variant: EfficientNetVariant,
    stem: ConvBnAct,
    stages: Vec<Vec<MbConv>>,
    head: ConvBnAct,
    /// Output channels of `features.0` … `features.8`.
    pub channels: Vec<i64>,
}

/// Output stride of `features.0` … `features.8` relative to the input.
pub const FEATURE_STRIDES: [i64; 9] = [2, 2, 4, 8, 16, 16, 32, 32, 32];

impl EfficientNet {
    /// Builds the network under `p` (pass the path that should hold `features`).
    pub fn new(p: &nn::Path, variant: EfficientNetVariant) -> Self {
        let bn = variant.batch_norm();
        let configs = stage_configs(variant);
        let f = p / "features";
        let stem_out = configs[0].input_channels;
        let stem = ConvBnAct::new(&f / 0, 3, stem_out, 3, 2, 1, true, bn);
        let mut channels = vec![stem_out];
        let stages = configs
            .iter()
            .enumerate()
            .map(|(s, c)| {
                channels.push(c.out_channels);
                (0..c.layers)
                    .map(|b| {
                        let block = if b == 0 {
                            *c
                        } else {
                            StageConfig {
                                input_channels: c.out_channels,
                                stride: 1,
                                ..*c
                            }
                        };
                        MbConv::new(&f / (s + 1) / b, block, bn)
                    })
                    .collect()
            })
            .collect();
        let last = configs[configs.len() - 1].out_channels;
        let head = ConvBnAct::new(&f / 8, last, 4 * last, 1, 1, 1, true, bn);
        channels.push(4 * last);
        Self {
            variant,
            stem,
            stages,
            head,
            channels,
        }
    }

    /// The outputs of `features.0` … `features.8` for `xs` (N×3×H×W, ImageNet-normalised).
    pub fn features(&self, xs: &Tensor, train: bool) -> Vec<Tensor> {
        let mut out = Vec::with_capacity(9);
        let mut x = xs.apply_t(&self.stem, train);
        out.push(x.shallow_clone());
        for stage in &self.stages {
            for block in stage {
                x = x.apply_t(block, train);
            }
            out.push(x.shallow_clone());
        }
        out.push(x.apply_t(&self.head, train));
        out
    }
}

/// Loads torchvision-named weights (a `.safetensors` file) into the `features.*` variables of
/// `vs` (other variables, e.g. a head, are left alone); tensors the model lacks (a classifier,
/// `num_batches_tracked`) are ignored. Errors name the file and the first missing or
/// mis-shaped tensor.
pub fn load_torchvision_weights(
    vs: &mut nn::VarStore,
    path: &std::path::Path,
) -> Result<(), TchError> {
    let file: std::collections::HashMap<String, Tensor> =
        Tensor::read_safetensors(path)?.into_iter().collect();
    let variables = vs.variables();
    for (name, mut var) in variables {
        if !name.starts_with("features.") {
            continue;
        }
        let Some(src) = file.get(&name) else {
            return Err(TchError::TensorNameNotFound(
                name,
                path.display().to_string(),
            ));
        };
        if src.size() != var.size() {
            return Err(TchError::Shape(format!(
                "{}: {name} has shape {:?}, the model expects {:?}",
                path.display(),
                src.size(),
                var.size()
            )));
        }
        tch::no_grad(|| var.copy_(src));
    }
    Ok(())
}

/// ImageNet normalisation of an N×3×H×W tensor with values in [0, 1], as torchvision expects.
pub fn imagenet_normalise(xs: &Tensor) -> Tensor {
    let device = xs.device();
    let mean = Tensor::from_slice(&[0.485f32, 0.456, 0.406])
        .view([1, 3, 1, 1])
        .to_device(device);
    let std = Tensor::from_slice(&[0.229f32, 0.224, 0.225])
        .view([1, 3, 1, 1])
        .to_device(device);
    (xs - mean) / std
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn b2_has_torchvisions_channel_plan() {
        let vs = nn::VarStore::new(tch::Device::Cpu);
        let net = EfficientNet::new(&vs.root(), EfficientNetVariant::B2);
        // torchvision efficientnet_b2: 32 → 16, 24, 48, 88, 120, 208, 352 → 1408.
        assert_eq!(net.channels, vec![32, 16, 24, 48, 88, 120, 208, 352, 1408]);
        let blocks: Vec<usize> = net.stages.iter().map(Vec::len).collect();
        assert_eq!(blocks, vec![2, 3, 3, 4, 4, 5, 2]);
        let x = Tensor::zeros([1, 3, 64, 64], (tch::Kind::Float, tch::Device::Cpu));
        let f = net.features(&x, false);
        for (i, t) in f.iter().enumerate() {
            assert_eq!(t.size()[1], net.channels[i]);
            assert_eq!(t.size()[2], 64 / FEATURE_STRIDES[i], "stage {i}");
        }
    }
}
