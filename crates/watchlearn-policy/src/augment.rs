//! Random shift (DrQ, Kostrikov et al. 2020; used by SAC-AE follow-ups): pad each image by
//! `pad` pixels replicating the border, crop back at a random offset. Cheap, and the most
//! effective augmentation for image-based control. Colour jitter for policies that train on
//! one domain's images and act on another's.

use tch::{Kind, Tensor};

/// Shifts each image of N×C×H×W by an integer offset in [−pad, pad]², independently.
pub fn random_shift(images: &Tensor, pad: i64) -> Tensor {
    if pad == 0 {
        return images.shallow_clone();
    }
    let size = images.size();
    let (n, h, w) = (size[0], size[2], size[3]);
    let padded = images.replication_pad2d([pad, pad, pad, pad]);
    let offsets = Vec::<i64>::try_from(Tensor::randint(
        2 * pad + 1,
        [2 * n],
        (Kind::Int64, tch::Device::Cpu),
    ))
    .expect("int64 offsets");
    let crops: Vec<Tensor> = (0..n)
        .map(|i| {
            let (dy, dx) = (offsets[2 * i as usize], offsets[2 * i as usize + 1]);
            padded.get(i).narrow(1, dy, h).narrow(2, dx, w)
        })
        .collect();
    Tensor::stack(&crops, 0)
}

/// Random brightness, contrast and saturation per image, each factor drawn from
/// U(1 − strength, 1 + strength) (torchvision's `ColorJitter` without hue), clamped to [0, 1].
/// A policy trained on CycleGAN's translations acts on the robot's own images, whose colours
/// and contrast the translator only approximates; jitter keeps the policy from keying on them.
pub fn colour_jitter(images: &Tensor, strength: f64) -> Tensor {
    if strength <= 0.0 {
        return images.shallow_clone();
    }
    colour_jitter_frames(&images.unsqueeze(1), strength, 1.0).squeeze_dim(1)
}

/// [`colour_jitter`] of stacked observations N×(3·G)×H×W with values in [0, `scale`] (255 for
/// SAC-AE's uint8 frames): every RGB group of one sample — its stacked frames and camera
/// views — gets that sample's factors, so the jitter changes the appearance of the scene
/// rather than making its frames flicker against each other.
pub fn colour_jitter_stacked(images: &Tensor, strength: f64, scale: f64) -> Tensor {
    if strength <= 0.0 {
        return images.shallow_clone();
    }
    let size = images.size();
    let (n, c, h, w) = (size[0], size[1], size[2], size[3]);
    assert_eq!(c % 3, 0, "stacked RGB frames: {c} channels");
    colour_jitter_frames(&images.view([n, c / 3, 3, h, w]), strength, scale).view([n, c, h, w])
}

/// The jitter of N×G×3×H×W frames in [0, `scale`], one set of factors per sample.
fn colour_jitter_frames(frames: &Tensor, strength: f64, scale: f64) -> Tensor {
    let n = frames.size()[0];
    let options = (frames.kind(), frames.device());
    let factor = || Tensor::rand([n, 1, 1, 1, 1], options) * (2.0 * strength) + (1.0 - strength);
    let grey = |x: &Tensor| {
        let weights = Tensor::from_slice(&[0.299f32, 0.587, 0.114])
            .view([1, 1, 3, 1, 1])
            .to_kind(frames.kind())
            .to_device(frames.device());
        (x * weights).sum_dim_intlist([2i64].as_slice(), true, frames.kind())
    };
    let bright = (frames * factor()).clamp(0.0, scale);
    let mean = grey(&bright).mean_dim([2i64, 3, 4].as_slice(), true, frames.kind());
    let contrast = ((&bright - &mean) * factor() + &mean).clamp(0.0, scale);
    let luma = grey(&contrast);
    ((&contrast - &luma) * factor() + &luma).clamp(0.0, scale)
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::Device;

    #[test]
    fn shifts_are_integer_translations_within_the_pad() {
        tch::manual_seed(2);
        let (h, w) = (16, 16);
        let images = Tensor::zeros([8, 1, h, w], (Kind::Float, Device::Cpu));
        let _ = images.narrow(2, 8, 1).narrow(3, 8, 1).fill_(1.0);
        let out = random_shift(&images, 3);
        assert_eq!(out.size(), images.size());
        let mut moved = 0;
        for i in 0..8 {
            let idx = out.get(i).flatten(0, -1).argmax(0, false).int64_value(&[]);
            let (y, x) = (idx / w, idx % w);
            assert!((y - 8).abs() <= 3 && (x - 8).abs() <= 3, "({y}, {x})");
            assert_eq!(out.get(i).sum(Kind::Float).double_value(&[]), 1.0);
            moved += i64::from((y, x) != (8, 8));
        }
        assert!(moved >= 6, "only {moved} of 8 moved");
    }

    #[test]
    fn colour_jitter_keeps_range_and_grey_and_varies_per_image() {
        tch::manual_seed(3);
        let images = Tensor::rand([16, 3, 8, 8], (Kind::Float, Device::Cpu));
        let out = colour_jitter(&images, 0.4);
        assert_eq!(out.size(), images.size());
        let (lo, hi) = (out.min().double_value(&[]), out.max().double_value(&[]));
        assert!((0.0..=1.0).contains(&lo) && hi <= 1.0, "range [{lo}, {hi}]");
        // Per image one brightness/contrast/saturation draw: the mean changes by different
        // factors, so the images' means are not all moved alike.
        let ratio = out.mean_dim([1i64, 2, 3].as_slice(), false, Kind::Float)
            / images.mean_dim([1i64, 2, 3].as_slice(), false, Kind::Float);
        assert!(ratio.std(true).double_value(&[]) > 0.02, "{ratio}");
        // A grey image stays grey: saturation and contrast act on luma, not on hue.
        let grey = Tensor::full([4, 3, 8, 8], 0.5, (Kind::Float, Device::Cpu));
        let out = colour_jitter(&grey, 0.4);
        let spread = (out.narrow(1, 0, 1) - out.narrow(1, 2, 1)).abs().max();
        assert!(spread.double_value(&[]) < 1e-6);
        assert!(colour_jitter(&images, 0.0).equal(&images));
    }

    #[test]
    fn stacked_frames_of_one_sample_share_their_jitter() {
        tch::manual_seed(4);
        // Two samples, each three identical RGB frames in 0..255 (a stack of 3).
        let frame = Tensor::rand([2, 3, 8, 8], (Kind::Float, Device::Cpu)) * 255.0;
        let stacked = Tensor::cat(&[&frame, &frame, &frame], 1);
        let out = colour_jitter_stacked(&stacked, 0.4, 255.0);
        assert_eq!(out.size(), stacked.size());
        let (lo, hi) = (out.min().double_value(&[]), out.max().double_value(&[]));
        assert!(lo >= 0.0 && hi <= 255.0, "range [{lo}, {hi}]");
        for g in 1..3 {
            let diff = (out.narrow(1, 3 * g, 3) - out.narrow(1, 0, 3)).abs().max();
            assert!(
                diff.double_value(&[]) < 1e-3,
                "frame {g} jittered apart from frame 0"
            );
        }
        assert!(
            (out.narrow(1, 0, 3) - &frame).abs().max().double_value(&[]) > 1.0,
            "nothing changed"
        );
        assert!(colour_jitter_stacked(&stacked, 0.0, 255.0).equal(&stacked));
    }
}
