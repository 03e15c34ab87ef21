//! The keypoint network (paper Fig. 1): EfficientNet backbone; a U-shaped head that goes back up
//! through the stages, concatenating each stage's features (skip connections), with
//! depthwise-separable convolutions at the bottom of the U (where plain convolutions would hold
//! most of the parameters), batch norm and dropout; one heat-map channel per keypoint at the
//! input resolution.

use serde::{Deserialize, Serialize};
use tch::nn::{self, ModuleT};
use tch::{Kind, Tensor};
use watchlearn_nn::efficientnet::{EfficientNet, EfficientNetVariant, imagenet_normalise};

use crate::heatmap::{AMPLITUDE, gaussian_heatmaps, soft_argmax};

/// The `[keypoints.model]` config.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct KeypointModelConfig {
    pub backbone: EfficientNetVariant,
    pub keypoints: i64,
    /// Channels of the head at strides 32 (bottom), 16, 8, 4, 2 and 1.
    pub head_channels: [i64; 6],
    pub dropout: f64,
    /// Heat-map Gaussian σ, pixels of the input image.
    pub sigma_px: f64,
    /// Half side of the soft-argmax window, in units of σ (see `soft_argmax`).
    pub soft_argmax_window_sigmas: f64,
    /// Weight of the coordinate MSE (px²) against the heat-map MSE.
    pub coordinate_loss_weight: f64,
    /// Resolution of the head's last 3×3 block (see [`HeadResolution`]).
    pub last_block: HeadResolution,
}

/// Where the head's last 3×3 block runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum HeadResolution {
    /// At the input resolution.
    Full,
    /// At half of it, after which only the K heat maps are upsampled bilinearly: at 256² the
    /// full-resolution block is the head's most expensive layer (`docs/benchmarks.md`).
    Half,
}

impl Default for KeypointModelConfig {
    fn default() -> Self {
        Self {
            backbone: EfficientNetVariant::B2,
            keypoints: 3,
            head_channels: [192, 128, 64, 48, 32, 24],
            dropout: 0.2,
            sigma_px: 2.0,
            soft_argmax_window_sigmas: 3.0,
            coordinate_loss_weight: 1.0,
            last_block: HeadResolution::Full,
        }
    }
}

/// Depthwise 3×3 + pointwise 1×1, each with batch norm and SiLU.
#[derive(Debug)]
struct SeparableBlock {
    depthwise: nn::Conv2D,
    bn1: nn::BatchNorm,
    pointwise: nn::Conv2D,
    bn2: nn::BatchNorm,
}

impl SeparableBlock {
    fn new(p: nn::Path, i: i64, o: i64) -> Self {
        let dw = nn::ConvConfig {
            padding: 1,
            groups: i,
            bias: false,
            ..Default::default()
        };
        let pw = nn::ConvConfig {
            bias: false,
            ..Default::default()
        };
        Self {
            depthwise: nn::conv2d(&p / "depthwise", i, i, 3, dw),
            bn1: nn::batch_norm2d(&p / "bn1", i, Default::default()),
            pointwise: nn::conv2d(&p / "pointwise", i, o, 1, pw),
            bn2: nn::batch_norm2d(&p / "bn2", o, Default::default()),
        }
    }
}

impl ModuleT for SeparableBlock {
    fn forward_t(&self, xs: &Tensor, train: bool) -> Tensor {
        xs.apply(&self.depthwise)
            .apply_t(&self.bn1, train)
            .silu()
            .apply(&self.pointwise)
            .apply_t(&self.bn2, train)
            .silu()
    }
}

/// 3×3 conv + batch norm + SiLU.
#[derive(Debug)]
struct ConvBlock {
    conv: nn::Conv2D,
    bn: nn::BatchNorm,
}

impl ConvBlock {
    fn new(p: nn::Path, i: i64, o: i64) -> Self {
        let c = nn::ConvConfig {
            padding: 1,
            bias: false,
            ..Default::default()
        };
        Self {
            conv: nn::conv2d(&p / "conv", i, o, 3, c),
            bn: nn::batch_norm2d(&p / "bn", o, Default::default()),
        }
    }
}

impl ModuleT for ConvBlock {
    fn forward_t(&self, xs: &Tensor, train: bool) -> Tensor {
        xs.apply(&self.conv).apply_t(&self.bn, train).silu()
    }
}

/// Stages whose outputs feed the head, deepest first: strides 32, 16, 8, 4, 2.
const SKIPS: [usize; 5] = [8, 5, 3, 2, 1];

#[derive(Debug)]
pub struct KeypointModel {
    pub config: KeypointModelConfig,
    backbone: EfficientNet,
    bottom: [SeparableBlock; 2],
    up: Vec<ConvBlock>,
    full: ConvBlock,
    out: nn::Conv2D,
}

#[derive(Debug)]
pub struct Losses {
    pub total: Tensor,
    /// Heat-map MSE (in amplitude units², amplitude 255).
    pub heatmap: Tensor,
    /// Coordinate MSE over visible keypoints, px².
    pub coordinate: Tensor,
    /// Soft-argmax coordinates of the prediction, N×K×2.
    pub predicted_uv: Tensor,
}

impl KeypointModel {
    /// The backbone lives under `features.*` (torchvision names, see
    /// `watchlearn_nn::efficientnet::load_torchvision_weights`), the head under `head.*`.
    pub fn new(root: &nn::Path, config: KeypointModelConfig) -> Self {
        let backbone = EfficientNet::new(root, config.backbone);
        let head = root / "head";
        let ch = config.head_channels;
        let deepest = backbone.channels[SKIPS[0]];
        let bottom = [
            SeparableBlock::new(&head / "bottom0", deepest, ch[0]),
            SeparableBlock::new(&head / "bottom1", ch[0], ch[0]),
        ];
        let up = (1..5)
            .map(|i| {
                let skip = backbone.channels[SKIPS[i]];
                ConvBlock::new(&head / format!("up{i}"), ch[i - 1] + skip, ch[i])
            })
            .collect();
        let full = ConvBlock::new(&head / "full", ch[4], ch[5]);
        let out = nn::conv2d(
            &head / "out",
            ch[5],
            config.keypoints,
            1,
            Default::default(),
        );
        Self {
            config,
            backbone,
            bottom,
            up,
            full,
            out,
        }
    }

    /// The EfficientNet backbone alone (for timing and feature inspection).
    pub fn backbone(&self) -> &EfficientNet {
        &self.backbone
    }

    /// Heat maps N×K×H×W for images N×3×H×W with values in [0, 1]; H and W multiples of 32.
    pub fn forward_t(&self, images: &Tensor, train: bool) -> Tensor {
        self.unit_maps_t(images, train) * AMPLITUDE
    }

    /// The head's output before the heat-map gain: unit-scale maps, N×K×H×W (the person
    /// segmenter reads them as logits).
    pub fn unit_maps_t(&self, images: &Tensor, train: bool) -> Tensor {
        self.unit_maps_with_stem_addition_t(images, None, train)
    }

    /// Channels of the backbone's stem output (what [`Self::unit_maps_with_stem_addition_t`]
    /// adds to, at half the input's resolution).
    pub fn stem_channels(&self) -> i64 {
        self.backbone.channels[0]
    }

    /// As [`Self::unit_maps_t`], with `addition` added to the backbone's stem output (see
    /// `EfficientNet::features_with_stem_addition`).
    pub fn unit_maps_with_stem_addition_t(
        &self,
        images: &Tensor,
        addition: Option<&Tensor>,
        train: bool,
    ) -> Tensor {
        let size = images.size();
        let (h, w) = (size[2], size[3]);
        let features =
            self.backbone
                .features_with_stem_addition(&imagenet_normalise(images), addition, train);
        let mut x = features[SKIPS[0]].shallow_clone();
        for block in &self.bottom {
            x = x.apply_t(block, train);
        }
        x = x.dropout(self.config.dropout, train);
        for (i, block) in self.up.iter().enumerate() {
            let skip = &features[SKIPS[i + 1]];
            let skip_size = skip.size();
            x = x.upsample_bilinear2d([skip_size[2], skip_size[3]], false, None, None);
            x = Tensor::cat(&[x, skip.shallow_clone()], 1).apply_t(block, train);
        }
        // The net works at unit scale and a fixed gain gives the paper's amplitude-255 maps:
        // the loss keeps the paper's scale, while Adam's steps (of a size independent of the
        // loss scale) do not have to grow weights 255-fold first.
        if self.config.last_block == HeadResolution::Half {
            x.apply_t(&self.full, train)
                .apply(&self.out)
                .upsample_bilinear2d([h, w], false, None, None)
        } else {
            x.upsample_bilinear2d([h, w], false, None, None)
                .apply_t(&self.full, train)
                .apply(&self.out)
        }
    }

    /// Heat-map MSE against Gaussian targets plus the weighted coordinate MSE of the
    /// soft-argmax, for keypoints `uv` (N×K×2 px) with `visible` (N×K, 0/1).
    pub fn losses(&self, heatmaps: &Tensor, uv: &Tensor, visible: &Tensor) -> Losses {
        let size = heatmaps.size();
        let c = &self.config;
        let target = gaussian_heatmaps(uv, visible, size[2], size[3], c.sigma_px, AMPLITUDE);
        let heatmap = heatmaps.mse_loss(&target, tch::Reduction::Mean);
        let predicted_uv = soft_argmax(heatmaps, c.soft_argmax_window_sigmas * c.sigma_px);
        let mask = visible.to_kind(Kind::Float).unsqueeze(-1);
        let count = mask.sum(Kind::Float).clamp_min(1.0) * 2.0;
        let coordinate = ((&predicted_uv - uv).square() * &mask).sum(Kind::Float) / count;
        let total = &heatmap + &coordinate * c.coordinate_loss_weight;
        Losses {
            total,
            heatmap,
            coordinate,
            predicted_uv,
        }
    }
}

#[cfg(test)]
mod tests {
    use tch::Device;

    use super::*;

    fn small() -> KeypointModelConfig {
        KeypointModelConfig {
            backbone: EfficientNetVariant::Small,
            head_channels: [32, 24, 16, 16, 8, 8],
            ..Default::default()
        }
    }

    #[test]
    fn heat_maps_come_out_at_the_input_resolution() {
        let vs = nn::VarStore::new(Device::Cpu);
        let model = KeypointModel::new(&vs.root(), small());
        let x = Tensor::rand([2, 3, 64, 96], (Kind::Float, Device::Cpu));
        assert_eq!(model.forward_t(&x, false).size(), vec![2, 3, 64, 96]);
        let half = KeypointModelConfig {
            last_block: HeadResolution::Half,
            ..small()
        };
        let model = KeypointModel::new(&(vs.root() / "half"), half);
        assert_eq!(model.forward_t(&x, false).size(), vec![2, 3, 64, 96]);
    }

    #[test]
    fn training_steps_lower_the_loss_on_a_fixed_batch() {
        tch::manual_seed(0);
        let vs = nn::VarStore::new(Device::Cpu);
        let model = KeypointModel::new(&vs.root(), small());
        let mut opt = nn::OptimizerConfig::build(nn::Adam::default(), &vs, 2e-3).unwrap();
        let x = Tensor::rand([4, 3, 32, 32], (Kind::Float, Device::Cpu));
        let uv = Tensor::rand([4, 3, 2], (Kind::Float, Device::Cpu)) * 24.0 + 4.0;
        let vis = Tensor::ones([4, 3], (Kind::Float, Device::Cpu));
        let first = model
            .losses(&model.forward_t(&x, true), &uv, &vis)
            .total
            .double_value(&[]);
        for _ in 0..25 {
            let l = model.losses(&model.forward_t(&x, true), &uv, &vis);
            opt.backward_step(&l.total);
        }
        let last = model
            .losses(&model.forward_t(&x, true), &uv, &vis)
            .total
            .double_value(&[]);
        assert!(last < 0.5 * first, "{first} → {last}");
    }
}
