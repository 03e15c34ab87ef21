//! Random shift (DrQ, Kostrikov et al. 2020; used by SAC-AE follow-ups): pad each image by
//! `pad` pixels replicating the border, crop back at a random offset. Cheap, and the most
//! effective augmentation for image-based control.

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
}
