//! Geometry shared by every stage: rigid poses, pinhole camera models, projection and
//! back-projection (paper Eq. 6), depth-to-colour registration, and an RGB-D depth noise model like an Intel RealSense D435.
//!
//! Units: metres and radians everywhere; millimetres only in `u16` depth images (`depth_mm`).
//! Camera frames follow the OpenCV convention (x right, y down, z forward). Must not know about
//! files, networks or physics.

pub mod align;
pub mod camera;
pub mod depth_noise;

pub use align::{Distortion, StreamModel, align_depth_to_color};
pub use camera::{CameraIntrinsics, CameraPose, GeometryError};
pub use depth_noise::DepthNoiseModel;
pub use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
