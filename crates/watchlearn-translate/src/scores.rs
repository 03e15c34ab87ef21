//! Scores for choosing a CycleGAN checkpoint: the variation ratio (needs no labels: a collapsed
//! generator maps different inputs to nearly the same output), and where paired ground truth
//! exists, PSNR and SSIM against the true robot image of the same state. Images are N×3×H×W in
//! [0, 1].

use tch::{Kind, Tensor};

/// Mean pairwise L1 distance (per pixel and channel) between the images of a batch.
fn mean_pairwise_distance(images: &Tensor) -> f64 {
    let n = images.size()[0];
    if n < 2 {
        return 0.0;
    }
    let flat = images.to_kind(Kind::Float).flatten(1, -1);
    let per_value = flat.size()[1] as f64;
    let d = Tensor::cdist(&flat.unsqueeze(0), &flat.unsqueeze(0), 1.0, None::<i64>);
    // The diagonal is zero; average over the n(n-1) ordered pairs.
    d.sum(Kind::Double).double_value(&[]) / (n * (n - 1)) as f64 / per_value
}

/// How much the outputs differ from one another relative to how much their inputs do: about
/// 1 for a generator that keeps the input's content, near 0 for one that has collapsed to a
/// fixed image.
pub fn variation_ratio(inputs: &Tensor, outputs: &Tensor) -> f64 {
    let d_in = mean_pairwise_distance(inputs);
    if d_in == 0.0 {
        return f64::NAN;
    }
    mean_pairwise_distance(outputs) / d_in
}

/// Peak signal-to-noise ratio in dB per image pair, averaged (identical pairs count as 100 dB).
pub fn psnr(a: &Tensor, b: &Tensor) -> f64 {
    let mse = (a.to_kind(Kind::Float) - b.to_kind(Kind::Float))
        .square()
        .flatten(1, -1)
        .mean_dim(1, false, Kind::Float);
    let values = Vec::<f32>::try_from(mse).expect("a float vector");
    let db: f64 = values
        .iter()
        .map(|&m| {
            if m > 0.0 {
                -10.0 * f64::from(m).log10()
            } else {
                100.0
            }
        })
        .sum();
    db / values.len() as f64
}

/// Structural similarity (Wang et al. 2004: 11×11 Gaussian window, σ = 1.5, K1 = 0.01,
/// K2 = 0.03, dynamic range 1), per channel over the fully covered windows, averaged.
pub fn ssim(a: &Tensor, b: &Tensor) -> f64 {
    let (a, b) = (a.to_kind(Kind::Float), b.to_kind(Kind::Float));
    let channels = a.size()[1];
    let size = 11i64;
    let sigma = 1.5f64;
    let g: Vec<f32> = (0..size)
        .map(|i| {
            let x = (i - size / 2) as f64;
            (-x * x / (2.0 * sigma * sigma)).exp() as f32
        })
        .collect();
    let g = Tensor::from_slice(&g).to_device(a.device());
    let g = &g / g.sum(Kind::Float);
    let window = g
        .unsqueeze(1)
        .matmul(&g.unsqueeze(0))
        .expand([channels, 1, size, size], false)
        .contiguous();
    let blur = |x: &Tensor| x.conv2d(&window, None::<Tensor>, [1, 1], [0, 0], [1, 1], channels);
    let (mu_a, mu_b) = (blur(&a), blur(&b));
    let var_a = blur(&(&a * &a)) - &mu_a * &mu_a;
    let var_b = blur(&(&b * &b)) - &mu_b * &mu_b;
    let cov = blur(&(&a * &b)) - &mu_a * &mu_b;
    let (c1, c2) = (0.01f64.powi(2), 0.03f64.powi(2));
    let map = ((&mu_a * &mu_b * 2.0 + c1) * (cov * 2.0 + c2))
        / ((mu_a.square() + mu_b.square() + c1) * (var_a + var_b + c2));
    map.mean(Kind::Double).double_value(&[])
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::Device;

    fn images(seed: i64) -> Tensor {
        tch::manual_seed(seed);
        // Smooth random images (noise upsampled), like scenes rather than static.
        Tensor::rand([6, 3, 8, 8], (Kind::Float, Device::Cpu)).upsample_bilinear2d(
            [32, 32],
            false,
            None,
            None,
        )
    }

    #[test]
    fn variation_ratio_tells_a_collapsed_map_from_a_faithful_one() {
        let x = images(1);
        assert!((variation_ratio(&x, &x) - 1.0).abs() < 1e-9);
        // A colour change keeps the content: ratio near 1.
        let recoloured = (&x * 0.8 + 0.1).clamp(0.0, 1.0);
        let r = variation_ratio(&x, &recoloured);
        assert!((0.7..=0.9).contains(&r), "recoloured: {r}");
        // Collapse: one fixed image plus a trace of the input.
        let fixed = images(2).get(0).unsqueeze(0).expand_as(&x);
        let collapsed = &fixed * 0.98 + &x * 0.02;
        assert!(variation_ratio(&x, &collapsed) < 0.05);
    }

    #[test]
    fn psnr_and_ssim_are_highest_for_identical_images_and_fall_with_noise() {
        let x = images(3);
        assert!((ssim(&x, &x) - 1.0).abs() < 1e-6);
        assert_eq!(psnr(&x, &x), 100.0);
        tch::manual_seed(4);
        let noise = Tensor::randn_like(&x);
        let a = (&x + &noise * 0.02).clamp(0.0, 1.0);
        let b = (&x + &noise * 0.2).clamp(0.0, 1.0);
        assert!(ssim(&x, &a) > ssim(&x, &b));
        assert!(psnr(&x, &a) > psnr(&x, &b) + 15.0);
        // PSNR of a uniform error of 0.1: 20 dB exactly.
        let shifted = (&x * 0.5) + 0.1;
        assert!((psnr(&(&x * 0.5), &shifted) - 20.0).abs() < 1e-3);
        // SSIM is symmetric.
        assert!((ssim(&x, &b) - ssim(&b, &x)).abs() < 1e-9);
    }
}
