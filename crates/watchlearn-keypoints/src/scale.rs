//! Frames of any size seen at the scale a model learnt. A heat-map model learns a hand of a
//! certain size in pixels: the simulator's 64² cameras see it at a focal length of 82 px. A
//! RealSense frame at 640×480 (615 px) shows the same hand 7.5 times larger, and its sides
//! need not be multiples of the backbone's stride (848×480, 1280×720). So each frame is
//! resized by the ratio of focal lengths (the model's over the camera's), padded on the right
//! and bottom to a multiple of 32 by repeating its edge (a mirror could show a second hand),
//! and the detections are mapped back to the frame's own pixels exactly: with pixel centres at
//! +0.5, an antialiased resize from W to W' pixels maps u' = u · W'/W.
//!
//! Owns that geometry and the crop a refine pass reads at its own scale. Must not read files.

use tch::{Kind, Tensor};
use watchlearn_geometry::CameraIntrinsics;

/// How a frame is resampled to a model's scale.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Resample {
    /// Antialiased (each pixel the average of what it covers): what a camera of that
    /// resolution would see.
    #[default]
    Area,
    /// Each pixel the frame's pixel under its centre: what the simulator's point-sampled
    /// rasteriser draws at a lower resolution.
    Nearest,
}

impl Resample {
    /// N×C×H×W to N×C×`size`[1]×`size`[0].
    fn apply(self, frames: &Tensor, size: [i64; 2]) -> Tensor {
        let frames = frames.to_kind(Kind::Float);
        match self {
            // Antialiased: a 7.5× reduction without it aliases fine texture into false edges.
            Self::Area => frames
                .internal_upsample_bilinear2d_aa([size[1], size[0]], false, None, None)
                .clamp(0.0, 1.0),
            // Centre-aligned (libtorch's plain nearest is off by half a pixel).
            Self::Nearest => {
                frames.internal_upsample_nearest_exact2d([size[1], size[0]], None, None)
            }
        }
    }
}

/// The backbone's stride: input sides must be multiples of it.
pub const STRIDE: i64 = 32;

/// The focal length, pixels, of the frames a model trained on `height`-pixel simulator images
/// learnt from (the simulator's cameras are D435-like squares, `CameraIntrinsics::d435_square`).
pub fn learnt_focal_px(height: i64) -> f64 {
    CameraIntrinsics::d435_square(height.max(1) as u32).fy
}

/// How a `width`×`height` frame becomes a model's input, and back.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rescale {
    /// The frame's size, pixels.
    pub frame: [i64; 2],
    /// The resized content's size (before padding), pixels.
    pub content: [i64; 2],
    /// The model's input: `content` padded up to multiples of [`STRIDE`].
    pub input: [i64; 2],
}

impl Rescale {
    /// The frame resized by `model_focal_px / frame_focal_px` (each side rounded to whole
    /// pixels, the exact ratio per axis kept for the way back).
    pub fn for_frame(frame: [i64; 2], frame_focal_px: f64, model_focal_px: f64) -> Self {
        let s = model_focal_px / frame_focal_px;
        let side = |n: i64| {
            let scaled = (n as f64 * s).round() as i64;
            // Within half a pixel of the frame's own side: keep it (no needless resampling).
            if (n as f64 * s - n as f64).abs() < 0.5 {
                n
            } else {
                scaled.max(1)
            }
        };
        let content = [side(frame[0]), side(frame[1])];
        let up = |n: i64| (n.max(1) as u64).div_ceil(STRIDE as u64) as i64 * STRIDE;
        Self {
            frame,
            content,
            input: [up(content[0]), up(content[1])],
        }
    }

    /// Nothing to do: the frame is the input.
    pub fn is_identity(&self) -> bool {
        self.frame == self.content && self.content == self.input
    }

    /// Frames N×3×H×W (the frame's size) as the model's input N×3×H'×W'.
    pub fn apply(&self, frames: &Tensor, resample: Resample) -> Tensor {
        let resized = if self.content == self.frame {
            frames.shallow_clone()
        } else {
            resample.apply(frames, self.content)
        };
        let (pw, ph) = (
            self.input[0] - self.content[0],
            self.input[1] - self.content[1],
        );
        if pw == 0 && ph == 0 {
            resized
        } else {
            resized.replication_pad2d([0, pw, 0, ph])
        }
    }

    /// A point in the model's input, in the frame's pixels.
    pub fn to_frame(&self, uv: [f64; 2]) -> [f64; 2] {
        [
            uv[0] * self.frame[0] as f64 / self.content[0] as f64,
            uv[1] * self.frame[1] as f64 / self.content[1] as f64,
        ]
    }

    /// A point in the frame's pixels, in the model's input.
    pub fn to_input(&self, uv: [f64; 2]) -> [f64; 2] {
        [
            uv[0] * self.content[0] as f64 / self.frame[0] as f64,
            uv[1] * self.content[1] as f64 / self.frame[1] as f64,
        ]
    }

    /// Whether a point of the model's input lies on the frame (not in the padding).
    pub fn on_frame(&self, uv: [f64; 2]) -> bool {
        uv[0] >= 0.0
            && uv[1] >= 0.0
            && uv[0] <= self.content[0] as f64
            && uv[1] <= self.content[1] as f64
    }
}

/// A square window of a frame, read at a model's scale: `side` frame pixels from `origin`,
/// resized to `input` pixels.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ScaledCrop {
    pub origin: [i64; 2],
    pub side: i64,
    pub input: i64,
}

impl ScaledCrop {
    /// The window of `input` model pixels centred on `centre` (frame pixels) of a
    /// `frame`-sized frame whose scale is `frame_focal_px` where the model learnt
    /// `model_focal_px`, moved inside the frame; `None` if the frame is smaller than it.
    pub fn centred(
        centre: [f64; 2],
        input: i64,
        frame: [i64; 2],
        frame_focal_px: f64,
        model_focal_px: f64,
    ) -> Option<Self> {
        let exact = input as f64 * frame_focal_px / model_focal_px;
        let side = if (exact - input as f64).abs() < 0.5 {
            input
        } else {
            exact.round() as i64
        };
        if side > frame[0] || side > frame[1] {
            return None;
        }
        Some(Self {
            origin: crate::refine::crop_origin(centre, side, frame[0], frame[1]),
            side,
            input,
        })
    }

    /// Whether the model reads this window at a coarser scale than the frame gives (it would
    /// upsample): the frame is no finer than the model's learnt scale.
    pub fn upsamples(&self) -> bool {
        self.side < self.input
    }

    /// The window of frame `frame` (3×H×W) as the model's input (3×input×input).
    pub fn apply(&self, frame: &Tensor, resample: Resample) -> Tensor {
        let window =
            frame
                .narrow(1, self.origin[1], self.side)
                .narrow(2, self.origin[0], self.side);
        if self.side == self.input {
            window
        } else {
            resample
                .apply(&window.unsqueeze(0), [self.input, self.input])
                .squeeze_dim(0)
        }
    }

    /// A point of the model's input, in the frame's pixels.
    pub fn to_frame(&self, uv: [f64; 2]) -> [f64; 2] {
        let s = self.side as f64 / self.input as f64;
        [
            self.origin[0] as f64 + uv[0] * s,
            self.origin[1] as f64 + uv[1] * s,
        ]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::Device;

    #[test]
    fn frames_of_a_camera_s_own_sizes_become_strided_inputs_at_the_model_s_scale() {
        let model = learnt_focal_px(64);
        for (size, focal) in [
            ([640, 480], 615.0),
            ([848, 480], 615.0),
            ([1280, 720], 922.5),
            ([256, 256], 328.0),
        ] {
            let r = Rescale::for_frame(size, focal, model);
            assert!(r.input.iter().all(|s| s % STRIDE == 0), "{r:?}");
            // The model sees the hand at its learnt scale: 64 px of height at 82 px focal.
            let scale = r.content[1] as f64 / size[1] as f64;
            assert!((scale * focal - model).abs() < 1.0, "{r:?}");
            // Back and forth exactly.
            let p = [size[0] as f64 * 0.37, size[1] as f64 * 0.81];
            let q = r.to_frame(r.to_input(p));
            assert!((p[0] - q[0]).abs() < 1e-9 && (p[1] - q[1]).abs() < 1e-9);
        }
        let same = Rescale::for_frame([64, 64], model, model);
        assert!(same.is_identity());
    }

    #[test]
    fn a_bright_pixel_is_found_where_the_mapping_says_after_resize_and_padding() {
        // A 5×5 bright square centred at (470.5, 130.5) of a 640×480 frame.
        let frame = Tensor::zeros([1, 3, 480, 640], (Kind::Float, Device::Cpu));
        let _ = frame.narrow(2, 128, 5).narrow(3, 468, 5).fill_(1.0);
        let r = Rescale::for_frame([640, 480], 615.0, learnt_focal_px(64));
        let input = r.apply(&frame, Resample::Area);
        assert_eq!(input.size(), [1, 3, r.input[1], r.input[0]]);
        // The brightness-weighted centre of the resized image maps back onto the square.
        let grey = input.get(0).get(0);
        let total = grey.sum(Kind::Double).double_value(&[]);
        let xs = Tensor::arange(r.input[0], (Kind::Double, Device::Cpu)) + 0.5;
        let ys = Tensor::arange(r.input[1], (Kind::Double, Device::Cpu)) + 0.5;
        let u = (&grey.to_kind(Kind::Double) * xs.view([1, -1]))
            .sum(Kind::Double)
            .double_value(&[])
            / total;
        let v = (&grey.to_kind(Kind::Double) * ys.view([-1, 1]))
            .sum(Kind::Double)
            .double_value(&[])
            / total;
        let back = r.to_frame([u, v]);
        assert!(
            (back[0] - 470.5).abs() < 0.5 && (back[1] - 130.5).abs() < 0.5,
            "{back:?}"
        );
        assert!(r.on_frame([u, v]) && !r.on_frame([r.content[0] as f64 + 1.0, 1.0]));
    }

    #[test]
    fn a_scaled_crop_maps_its_pixels_back_into_the_frame() {
        let crop = ScaledCrop::centred([300.0, 200.0], 64, [640, 480], 615.0, 246.0).unwrap();
        assert_eq!(crop.side, 160);
        assert!(!crop.upsamples());
        assert_eq!(crop.to_frame([32.0, 32.0]), [300.0, 200.0]);
        // Too small a frame for the window.
        assert_eq!(
            ScaledCrop::centred([10.0, 10.0], 64, [100, 100], 615.0, 246.0),
            None
        );
        let same = ScaledCrop::centred([96.0, 96.0], 64, [192, 192], 246.0, 246.0).unwrap();
        assert_eq!((same.side, same.origin), (64, [64, 64]));
    }
}
