//! Images in and out of tensors: how every stage reads a frame for a network.

use std::path::Path;

use anyhow::Context;
use tch::{Kind, Tensor};

/// An RGB8 image as a 3×H×W float tensor in [0, 1], the model's input.
pub fn rgb_tensor(rgb: &image::RgbImage) -> Tensor {
    let (w, h) = rgb.dimensions();
    Tensor::from_slice(rgb.as_raw())
        .view([i64::from(h), i64::from(w), 3])
        .permute([2, 0, 1])
        .to_kind(Kind::Float)
        / 255.0
}

pub fn load_image_rgb(path: &Path) -> anyhow::Result<image::RgbImage> {
    Ok(image::open(path)
        .with_context(|| format!("cannot read image {}", path.display()))?
        .to_rgb8())
}
