//! Image translation (paper §2.2, §3.2): CycleGAN turns images of the human hand into images of
//! the robot, trained on unpaired images of both domains; then the choice of a checkpoint that
//! has not collapsed, by scores rather than by eye.
//!
//! Owns the generator and discriminator, the image pool, the losses and schedules of training,
//! and the image-quality scores (variation ratio, PSNR, SSIM). Must not read files, know actions
//! or the simulator: the CLI feeds it image tensors in [-1, 1] and writes what it returns.

pub mod cyclegan;
pub mod model;
pub mod pool;
pub mod scores;

pub use cyclegan::{CycleGan, CycleGanConfig, StepLosses};
pub use model::{Discriminator, Generator, NetworkConfig};
pub use pool::ImagePool;
