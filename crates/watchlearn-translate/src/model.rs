//! CycleGAN's networks as in the reference implementation (Zhu et al. 2017,
//! `pytorch-CycleGAN-and-pix2pix`): the ResNet generator (c7s1-64, d128, d256, R256 × n,
//! u128, u64, c7s1-3 + tanh) with reflection padding and instance norm, and the 70×70 PatchGAN
//! discriminator (C64-C128-C256-C512, then a 1-channel map) with LeakyReLU 0.2. Instance norm is
//! the reference's `InstanceNorm2d` default: no affine parameters, no running statistics, so
//! convolutions before it keep their bias (the reference's `use_bias`). Weights start from
//! N(0, 0.02), biases from 0.

use serde::{Deserialize, Serialize};
use tch::nn::{self, Module};
use tch::{Kind, Tensor};

/// The `[translate.network]` config.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct NetworkConfig {
    /// Generator filters in the first layer (the reference's ngf).
    pub generator_filters: i64,
    /// Residual blocks; `None` picks the reference's choice: 9 at 256² and above, 6 below.
    pub residual_blocks: Option<i64>,
    /// Discriminator filters in the first layer (ndf).
    pub discriminator_filters: i64,
    /// Discriminator stride-2 layers (n_layers; 3 gives the 70×70 receptive field).
    pub discriminator_layers: i64,
}

impl Default for NetworkConfig {
    fn default() -> Self {
        Self {
            generator_filters: 64,
            residual_blocks: None,
            discriminator_filters: 64,
            discriminator_layers: 3,
        }
    }
}

impl NetworkConfig {
    /// Residual blocks for images of side `size`.
    pub fn blocks_for(&self, size: i64) -> i64 {
        self.residual_blocks
            .unwrap_or(if size >= 256 { 9 } else { 6 })
    }
}

const INIT_STD: f64 = 0.02;

fn conv(p: nn::Path, i: i64, o: i64, k: i64, stride: i64, padding: i64) -> nn::Conv2D {
    nn::conv2d(
        p,
        i,
        o,
        k,
        nn::ConvConfig {
            stride,
            padding,
            ws_init: nn::Init::Randn {
                mean: 0.0,
                stdev: INIT_STD,
            },
            bs_init: nn::Init::Const(0.0),
            ..Default::default()
        },
    )
}

fn instance_norm(x: &Tensor) -> Tensor {
    x.instance_norm(
        None::<Tensor>,
        None::<Tensor>,
        None::<Tensor>,
        None::<Tensor>,
        true,
        0.1,
        1e-5,
        false,
    )
}

#[derive(Debug)]
struct ResidualBlock {
    conv1: nn::Conv2D,
    conv2: nn::Conv2D,
}

impl ResidualBlock {
    fn forward(&self, x: &Tensor) -> Tensor {
        let y = instance_norm(&x.reflection_pad2d([1, 1, 1, 1]).apply(&self.conv1)).relu();
        let y = instance_norm(&y.reflection_pad2d([1, 1, 1, 1]).apply(&self.conv2));
        x + y
    }
}

/// The ResNet generator: images N×3×H×W in [-1, 1] to images of the same size in [-1, 1];
/// H and W multiples of 4.
#[derive(Debug)]
pub struct Generator {
    first: nn::Conv2D,
    down: [nn::Conv2D; 2],
    blocks: Vec<ResidualBlock>,
    up: [nn::ConvTranspose2D; 2],
    last: nn::Conv2D,
}

impl Generator {
    pub fn new(p: &nn::Path, filters: i64, residual_blocks: i64) -> Self {
        let f = filters;
        let up = |name: &str, i: i64, o: i64| {
            nn::conv_transpose2d(
                p / name,
                i,
                o,
                3,
                nn::ConvTransposeConfig {
                    stride: 2,
                    padding: 1,
                    output_padding: 1,
                    ws_init: nn::Init::Randn {
                        mean: 0.0,
                        stdev: INIT_STD,
                    },
                    bs_init: nn::Init::Const(0.0),
                    ..Default::default()
                },
            )
        };
        Self {
            first: conv(p / "first", 3, f, 7, 1, 0),
            down: [
                conv(p / "down1", f, 2 * f, 3, 2, 1),
                conv(p / "down2", 2 * f, 4 * f, 3, 2, 1),
            ],
            blocks: (0..residual_blocks)
                .map(|i| ResidualBlock {
                    conv1: conv(p / format!("block{i}") / "conv1", 4 * f, 4 * f, 3, 1, 0),
                    conv2: conv(p / format!("block{i}") / "conv2", 4 * f, 4 * f, 3, 1, 0),
                })
                .collect(),
            up: [up("up1", 4 * f, 2 * f), up("up2", 2 * f, f)],
            last: conv(p / "last", f, 3, 7, 1, 0),
        }
    }
}

impl Module for Generator {
    fn forward(&self, xs: &Tensor) -> Tensor {
        let mut x = instance_norm(&xs.reflection_pad2d([3, 3, 3, 3]).apply(&self.first)).relu();
        for d in &self.down {
            x = instance_norm(&x.apply(d)).relu();
        }
        for b in &self.blocks {
            x = b.forward(&x);
        }
        for u in &self.up {
            x = instance_norm(&x.apply(u)).relu();
        }
        x.reflection_pad2d([3, 3, 3, 3]).apply(&self.last).tanh()
    }
}

/// The PatchGAN discriminator: one real/fake score per overlapping patch (N×1×h×w).
#[derive(Debug)]
pub struct Discriminator {
    layers: Vec<(nn::Conv2D, bool)>,
    last: nn::Conv2D,
    /// LeakyReLU(0.2) as PReLU with a fixed slope: one fused op, as `F.leaky_relu` is.
    slope: Tensor,
}

impl Discriminator {
    pub fn new(p: &nn::Path, filters: i64, layers: i64) -> Self {
        let f = filters;
        let mut convs = vec![(conv(p / "conv0", 3, f, 4, 2, 1), false)];
        let mut previous = 1;
        for n in 1..=layers {
            let mult = (1 << n).min(8);
            let stride = if n < layers { 2 } else { 1 };
            convs.push((
                conv(p / format!("conv{n}"), f * previous, f * mult, 4, stride, 1),
                true,
            ));
            previous = mult;
        }
        Self {
            layers: convs,
            last: conv(p / "last", f * previous, 1, 4, 1, 1),
            slope: Tensor::from_slice(&[0.2f32]).to_device(p.device()),
        }
    }
}

impl Module for Discriminator {
    fn forward(&self, xs: &Tensor) -> Tensor {
        let mut x = xs.shallow_clone();
        for (c, norm) in &self.layers {
            x = x.apply(c);
            if *norm {
                x = instance_norm(&x);
            }
            x = x.prelu(&self.slope);
        }
        x.apply(&self.last)
    }
}

/// Images N×3×H×W in [0, 1] to the networks' [-1, 1].
pub fn to_signed(images: &Tensor) -> Tensor {
    images.to_kind(Kind::Float) * 2.0 - 1.0
}

/// Back from [-1, 1] to [0, 1].
pub fn to_unit(images: &Tensor) -> Tensor {
    ((images + 1.0) * 0.5).clamp(0.0, 1.0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::Device;

    #[test]
    fn generator_keeps_the_image_size_and_range() {
        let vs = nn::VarStore::new(Device::Cpu);
        let g = Generator::new(&vs.root(), 8, 2);
        let x = Tensor::rand([2, 3, 32, 48], (Kind::Float, Device::Cpu)) * 2.0 - 1.0;
        let y = g.forward(&x);
        assert_eq!(y.size(), vec![2, 3, 32, 48]);
        assert!(y.abs().max().double_value(&[]) <= 1.0);
    }

    #[test]
    fn patchgan_gives_the_reference_patch_map() {
        // The reference's 70×70 PatchGAN maps 256² to 30² (and 64² to 6²).
        let vs = nn::VarStore::new(Device::Cpu);
        let d = Discriminator::new(&vs.root(), 8, 3);
        let y = d.forward(&Tensor::zeros([1, 3, 256, 256], (Kind::Float, Device::Cpu)));
        assert_eq!(y.size(), vec![1, 1, 30, 30]);
        let y = d.forward(&Tensor::zeros([3, 3, 64, 64], (Kind::Float, Device::Cpu)));
        assert_eq!(y.size(), vec![3, 1, 6, 6]);
    }

    #[test]
    fn parameter_counts_match_the_reference() {
        // pytorch-CycleGAN-and-pix2pix prints these for resnet_9blocks / basic (n_layers 3),
        // ngf = ndf = 64: 11.378 M and 2.765 M parameters.
        let count = |vs: &nn::VarStore| -> i64 {
            vs.trainable_variables()
                .iter()
                .map(|t| t.numel() as i64)
                .sum()
        };
        let vs = nn::VarStore::new(Device::Cpu);
        let _g = Generator::new(&vs.root(), 64, 9);
        assert_eq!(count(&vs), 11_378_179);
        let vs = nn::VarStore::new(Device::Cpu);
        let _d = Discriminator::new(&vs.root(), 64, 3);
        assert_eq!(count(&vs), 2_764_737);
    }

    #[test]
    fn leaky_relu_slope_is_0_2() {
        let x = Tensor::from_slice(&[-1.0f32, 2.0]);
        let y = Vec::<f32>::try_from(x.prelu(&Tensor::from_slice(&[0.2f32]))).unwrap();
        assert_eq!(y, vec![-0.2, 2.0]);
    }
}
