//! Rendering of the workcell: a z-buffer rasterizer of tessellated primitives (Lambert +
//! ambient, near-plane clipping) producing RGB, metric depth and per-object labels, and a
//! ray-cast reference renderer over the exact shapes, used by tests to prove the rasterizer.
//!
//! Written by hand because the crates measured for this (`euc`; wgpu on lavapipe) were slower
//! on CPU and `euc` lacks near-plane clipping, which a camera inside the workcell needs.

mod mesh;
mod raster;
mod raycast;

pub use mesh::{Mesh, Triangle};
pub use raster::Rasterizer;
pub use raycast::raycast_depth;

use nalgebra::Isometry3;
use watchlearn_geometry::{CameraIntrinsics, CameraPose};

use crate::robot::ShapeKind;

/// Label of pixels where nothing was hit.
pub const BACKGROUND_LABEL: u16 = 0;

/// One primitive placed in the world.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SceneItem {
    pub shape: ShapeKind,
    /// Shape frame in the world.
    pub pose: Isometry3<f64>,
    pub rgb: [f32; 3],
    /// Object id written to the label image (masks); 0 is reserved for the background.
    pub label: u16,
}

/// Everything visible, with lighting.
#[derive(Debug, Clone, PartialEq)]
pub struct Scene {
    pub items: Vec<SceneItem>,
    pub background_rgb: [f32; 3],
    /// Direction *towards* the light, world frame (normalised when used).
    pub light_direction: [f64; 3],
    pub ambient: f32,
    pub diffuse: f32,
}

impl Default for Scene {
    fn default() -> Self {
        Self {
            items: Vec::new(),
            background_rgb: [0.55, 0.6, 0.65],
            light_direction: [0.4, 0.3, 1.0],
            ambient: 0.45,
            diffuse: 0.6,
        }
    }
}

/// One camera's view of a scene: RGB8, metric depth along the optical axis (0 = nothing),
/// and object labels, each row-major `width × height`.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Frame {
    pub width: usize,
    pub height: usize,
    pub rgb: Vec<u8>,
    pub depth_m: Vec<f32>,
    pub labels: Vec<u16>,
}

impl Frame {
    /// Resizes the buffers (reusing their allocations) and clears them to the background.
    pub fn reset(&mut self, width: usize, height: usize, background: [f32; 3]) {
        self.width = width;
        self.height = height;
        let bg = background.map(to_u8);
        self.rgb.resize(width * height * 3, 0);
        for pixel in self.rgb.chunks_exact_mut(3) {
            pixel.copy_from_slice(&bg);
        }
        self.depth_m.resize(width * height, 0.0);
        self.depth_m.fill(0.0);
        self.labels.resize(width * height, BACKGROUND_LABEL);
        self.labels.fill(BACKGROUND_LABEL);
    }
}

/// A camera: intrinsics and its pose in the world.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Camera {
    pub intrinsics: CameraIntrinsics,
    pub pose: CameraPose,
}

pub(crate) fn to_u8(v: f32) -> u8 {
    (v.clamp(0.0, 1.0) * 255.0 + 0.5) as u8
}
