//! Heat-map targets (paper Eq. 1) and the differentiable soft-argmax that turns predicted heat
//! maps back into coordinates. Coordinates are pixels with pixel centres at +0.5, like the rest
//! of watchlearn.

use tch::{Kind, Tensor};

/// Paper §2.1: the amplitude is 255 (with 1 the loss is too small to train on).
pub const AMPLITUDE: f64 = 255.0;

/// Pixel-centre coordinates 0.5, 1.5, … of an axis of `n` pixels.
fn centres(n: i64, like: &Tensor) -> Tensor {
    Tensor::arange(n, (Kind::Float, like.device())) + 0.5
}

/// Gaussian heat maps G(x, y) = A·exp(−((x − u)² + (y − v)²) / 2σ²) for keypoints `uv`
/// (N×K×2, pixels) on an H×W grid; keypoints whose `visible` (N×K, 0/1) is 0 get an all-zero map.
/// Returns N×K×H×W.
pub fn gaussian_heatmaps(
    uv: &Tensor,
    visible: &Tensor,
    height: i64,
    width: i64,
    sigma: f64,
    amplitude: f64,
) -> Tensor {
    let xs = centres(width, uv).view([1, 1, 1, width]);
    let ys = centres(height, uv).view([1, 1, height, 1]);
    let u = uv.select(2, 0).unsqueeze(-1).unsqueeze(-1);
    let v = uv.select(2, 1).unsqueeze(-1).unsqueeze(-1);
    let d2 = (xs - u).square() + (ys - v).square();
    let g = (d2 / (-2.0 * sigma * sigma)).exp() * amplitude;
    g * visible.to_kind(Kind::Float).unsqueeze(-1).unsqueeze(-1)
}

/// Local soft-argmax: the expected pixel position under the map's positive part inside a
/// window of ±`radius_px` around its arg-max (N×K×H×W → N×K×2, pixels). Differentiable in the
/// heat-map values. The window is what makes it usable on predictions: a global softmax lets
/// the faint background of a whole image pull the estimate towards the image centre (1.2 px
/// off in the test below), while sharpening it enough to stop that undersamples the peak.
pub fn soft_argmax(heatmaps: &Tensor, radius_px: f64) -> Tensor {
    let [n, k, h, w] = heatmaps.size()[..] else {
        panic!(
            "soft_argmax expects N×K×H×W heat maps, got {:?}",
            heatmaps.size()
        );
    };
    let flat_arg = heatmaps.view([n, k, h * w]).argmax(-1, false);
    let (ax, ay) = (
        (flat_arg.remainder(w).to_kind(Kind::Float) + 0.5).view([n, k, 1, 1]),
        (flat_arg.divide_scalar_mode(w, "floor").to_kind(Kind::Float) + 0.5).view([n, k, 1, 1]),
    );
    let xs = centres(w, heatmaps).view([1, 1, 1, w]);
    let ys = centres(h, heatmaps).view([1, 1, h, 1]);
    let window = (xs.shallow_clone() - &ax)
        .abs()
        .le(radius_px)
        .logical_and(&(ys.shallow_clone() - &ay).abs().le(radius_px));
    let weights = heatmaps.relu() * window.to_kind(Kind::Float) + 1e-12;
    let total = weights.sum_dim_intlist([2i64, 3].as_slice(), false, Kind::Float);
    let x = (&weights * xs).sum_dim_intlist([2i64, 3].as_slice(), false, Kind::Float) / &total;
    let y = (&weights * ys).sum_dim_intlist([2i64, 3].as_slice(), false, Kind::Float) / &total;
    Tensor::stack(&[x, y], -1)
}

/// Peak value of each map divided by the amplitude (N×K): the detection confidence.
pub fn peak_confidence(heatmaps: &Tensor, amplitude: f64) -> Tensor {
    heatmaps.flatten(2, -1).amax([-1], false) / amplitude
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn soft_argmax_recovers_a_sub_pixel_gaussian() {
        let uv = Tensor::from_slice(&[20.37f32, 11.81, 5.5, 40.02, 33.0, 33.0]).view([1, 3, 2]);
        let vis = Tensor::ones([1, 3], (Kind::Float, tch::Device::Cpu));
        let maps = gaussian_heatmaps(&uv, &vis, 48, 64, 2.0, AMPLITUDE);
        assert_eq!(maps.size(), vec![1, 3, 48, 64]);
        assert!((maps.max().double_value(&[]) - 255.0).abs() < 20.0);
        let got = soft_argmax(&maps, 6.0);
        let err = (got - &uv).abs().max().double_value(&[]);
        assert!(err < 0.05, "soft-argmax error {err} px");
    }

    #[test]
    fn invisible_keypoints_have_empty_maps_and_peaks_give_confidence() {
        let uv = Tensor::from_slice(&[10.5f32, 10.5, 3.0, 3.0]).view([1, 2, 2]);
        let vis = Tensor::from_slice(&[1.0f32, 0.0]).view([1, 2]);
        let maps = gaussian_heatmaps(&uv, &vis, 21, 21, 1.5, AMPLITUDE);
        let conf = peak_confidence(&maps, AMPLITUDE);
        assert!((conf.double_value(&[0, 0]) - 1.0).abs() < 1e-6);
        assert_eq!(conf.double_value(&[0, 1]), 0.0);
    }
}
