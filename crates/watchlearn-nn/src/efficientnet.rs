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
    /// The stride, when this conv is depthwise (one filter per channel).
    depthwise_stride: Option<i64>,
    /// Whether a depthwise conv over a small map runs as matrices on a CPU
    /// ([`EfficientNet::set_dense_depthwise`]).
    dense_small_maps: bool,
}

/// A depthwise convolution over a map of at most this many pixels runs on a CPU as one small
/// matrix per channel ([`depthwise_as_matrices`]).
pub const DENSE_DEPTHWISE_MAX_PIXELS: i64 = 16;

/// A k×k depthwise convolution (padding (k−1)/2, no bias) of a small N×C×H×W map, written as
/// a product with one (Ho·Wo)×(H·W) matrix per channel gathered from its k×k filter. The same
/// values as the convolution up to float rounding (tested, with gradients). Why: on 4×4 and
/// 2×2 maps — the last stages of a 64² EfficientNet — libtorch's CPU backward of a 5×5
/// depthwise conv takes the im2col-and-GEMM path and cost ~26 % of a BC training step (torch
/// profiler, PyTorch 2.11, 1 thread); the matrices' product and its gradients are a batched
/// GEMM and a scatter into the filters (`watchlearn bench bc` times both; docs/benchmarks.md).
/// The output comes back channels last, as the network's activations are.
pub fn depthwise_as_matrices(xs: &Tensor, weight: &Tensor, stride: i64) -> Tensor {
    let size = xs.size();
    let (n, c, h, w) = (size[0], size[1], size[2], size[3]);
    let k = weight.size()[3];
    let pad = (k - 1) / 2;
    let (ho, wo) = (
        (h + 2 * pad - k) / stride + 1,
        (w + 2 * pad - k) / stride + 1,
    );
    let entries = (ho * wo * h * w) as usize;
    let (mut index, mut inside) = (Vec::with_capacity(entries), Vec::with_capacity(entries));
    for oy in 0..ho {
        for ox in 0..wo {
            for iy in 0..h {
                for ix in 0..w {
                    let (ky, kx) = (iy - oy * stride + pad, ix - ox * stride + pad);
                    let within = (0..k).contains(&ky) && (0..k).contains(&kx);
                    index.push(if within { ky * k + kx } else { 0 });
                    inside.push(if within { 1f32 } else { 0.0 });
                }
            }
        }
    }
    let device = xs.device();
    let index = Tensor::from_slice(&index).to_device(device);
    let inside = Tensor::from_slice(&inside)
        .to_device(device)
        .to_kind(weight.kind())
        .view([1, ho * wo, h * w]);
    let matrices = weight
        .reshape([c, k * k])
        .index_select(1, &index)
        .view([c, ho * wo, h * w])
        * inside;
    Tensor::einsum(
        "ncq,cpq->npc",
        &[xs.reshape([n, c, h * w]), matrices],
        None::<&[i64]>,
    )
    .reshape([n, ho, wo, c])
    .permute([0, 3, 1, 2])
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
            depthwise_stride: (groups > 1 && groups == i && i == o).then_some(stride),
            dense_small_maps: true,
        }
    }

    fn convolve(&self, xs: &Tensor) -> Tensor {
        let size = xs.size();
        match self.depthwise_stride {
            Some(stride)
                if self.dense_small_maps
                    && xs.device() == tch::Device::Cpu
                    && size[2] * size[3] <= DENSE_DEPTHWISE_MAX_PIXELS =>
            {
                depthwise_as_matrices(xs, &self.conv.ws, stride)
            }
            _ => xs.apply(&self.conv),
        }
    }
}

impl ModuleT for ConvBnAct {
    fn forward_t(&self, xs: &Tensor, train: bool) -> Tensor {
        let ys = self.convolve(xs).apply_t(&self.bn, train);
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

    /// Whether depthwise convolutions over small maps run as matrices on a CPU (on, the
    /// default) or as libtorch's convolution (the baseline `watchlearn bench bc` times).
    pub fn set_dense_depthwise(&mut self, on: bool) {
        for stage in &mut self.stages {
            for block in stage {
                block.depthwise.dense_small_maps = on;
            }
        }
    }

    /// The outputs of `features.0` … `features.8` for `xs` (N×3×H×W, ImageNet-normalised).
    pub fn features(&self, xs: &Tensor, train: bool) -> Vec<Tensor> {
        self.features_with_stem_addition(xs, None, train)
    }

    /// As [`Self::features`], with `addition` (N×C×H/2×W/2, C the stem's channels) added to the
    /// stem's output: a second input (the person segmenter's clean plate) enters the network
    /// there without changing the stem, so weights learnt on colour alone still fit.
    pub fn features_with_stem_addition(
        &self,
        xs: &Tensor,
        addition: Option<&Tensor>,
        train: bool,
    ) -> Vec<Tensor> {
        let mut out = Vec::with_capacity(9);
        let stem = xs.apply_t(&self.stem, train);
        // Not in place: the stem's output may be needed by autograd as it is.
        let mut x = match addition {
            Some(addition) => stem + addition,
            None => stem,
        };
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

    #[test]
    fn depthwise_as_matrices_is_the_convolution_with_its_gradients() {
        tch::manual_seed(3);
        let opts = (tch::Kind::Double, tch::Device::Cpu);
        for (c, side, k, stride) in [
            (6, 4, 5, 1),
            (6, 4, 5, 2),
            (5, 2, 3, 1),
            (4, 3, 5, 2),
            (3, 1, 3, 1),
        ] {
            let x = Tensor::randn([2, c, side, side], opts).set_requires_grad(true);
            let w = Tensor::randn([c, 1, k, k], opts).set_requires_grad(true);
            let conv = x.conv2d(&w, None::<&Tensor>, [stride], [(k - 1) / 2], [1], c);
            let dense = depthwise_as_matrices(&x, &w, stride);
            assert_eq!(
                dense.size(),
                conv.size(),
                "c {c} side {side} k {k} stride {stride}"
            );
            let diff = f64::try_from((&dense - &conv).abs().max()).unwrap();
            assert!(diff < 1e-12, "values differ by {diff}");
            // A weighted sum, so that every output's gradient differs.
            let g = Tensor::randn(conv.size(), opts);
            let grads = |y: &Tensor| {
                let grads = Tensor::run_backward(
                    &[(y * &g).sum(tch::Kind::Double)],
                    &[&x, &w],
                    false,
                    false,
                );
                (grads[0].shallow_clone(), grads[1].shallow_clone())
            };
            let ((gx_conv, gw_conv), (gx_dense, gw_dense)) = (grads(&conv), grads(&dense));
            for (a, b, what) in [(gx_dense, gx_conv, "input"), (gw_dense, gw_conv, "filter")] {
                let diff = f64::try_from((a - b).abs().max()).unwrap();
                assert!(diff < 1e-12, "{what} gradients differ by {diff}");
            }
        }
    }

    #[test]
    fn a_small_network_computes_the_same_with_dense_depthwise_convolutions() {
        // At 64² the last stages' maps are 4×4 and 2×2, which take the dense path; a copy of
        // the network that convolves everywhere must agree.
        tch::manual_seed(5);
        let vs = nn::VarStore::new(tch::Device::Cpu);
        let mut net = EfficientNet::new(&vs.root(), EfficientNetVariant::Small);
        let x = Tensor::rand([2, 3, 64, 64], (tch::Kind::Float, tch::Device::Cpu));
        let dense = net.features(&x, false).pop().unwrap();
        net.set_dense_depthwise(false);
        let conv = net.features(&x, false).pop().unwrap();
        let diff = f64::try_from((&dense - &conv).abs().max()).unwrap();
        assert!(diff < 1e-4, "features differ by {diff}");
    }
}
