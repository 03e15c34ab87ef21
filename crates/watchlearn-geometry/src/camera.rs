//! Pinhole intrinsics and camera poses; the projection `Z·[u v 1]ᵀ = K·[X Y Z]ᵀ` and its
//! inverse (paper Eq. 6).

use nalgebra::{Isometry3, Matrix3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum GeometryError {
    #[error("camera intrinsics: {0}")]
    InvalidIntrinsics(String),
    #[error("look_at: eye and target coincide, or the view direction is parallel to 'up'")]
    DegenerateLookAt,
}

/// Pinhole intrinsics in pixels. Pixel centres are at integer + 0.5 (the image spans
/// `[0, width] × [0, height]`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraIntrinsics {
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    pub width: u32,
    pub height: u32,
}

/// RealSense D435 colour stream at 640×480: fx ≈ fy ≈ 615 px (69°×42° field of view).
const D435_FOCAL_PX_AT_480: f64 = 615.0;

impl CameraIntrinsics {
    /// D435-like intrinsics for a `size × size` image: the central 480×480 crop of the
    /// 640×480 colour stream, scaled to `size` (≈ 42.6° field of view either way).
    pub fn d435_square(size: u32) -> Self {
        Self::d435(size, size)
    }

    /// D435-like intrinsics for a `width × height` image: the colour stream's vertical field
    /// of view (≈ 42.6°), centred; 640×480 is the stream itself (69° wide), 848×480 and
    /// 1280×720 its wide modes.
    pub fn d435(width: u32, height: u32) -> Self {
        let f = D435_FOCAL_PX_AT_480 * f64::from(height) / 480.0;
        Self {
            fx: f,
            fy: f,
            cx: f64::from(width) / 2.0,
            cy: f64::from(height) / 2.0,
            width,
            height,
        }
    }

    pub fn validate(&self) -> Result<(), GeometryError> {
        let bad = |m: &str| Err(GeometryError::InvalidIntrinsics(m.to_string()));
        if self.width == 0 || self.height == 0 {
            return bad("width and height must be positive");
        }
        if !(self.fx > 0.0 && self.fy > 0.0 && self.fx.is_finite() && self.fy.is_finite()) {
            return bad("fx and fy must be positive and finite");
        }
        if !(self.cx.is_finite() && self.cy.is_finite()) {
            return bad("cx and cy must be finite");
        }
        Ok(())
    }

    /// The same camera at another resolution (focal lengths and centre scale with it).
    pub fn scaled_to(&self, width: u32, height: u32) -> Self {
        let sx = f64::from(width) / f64::from(self.width);
        let sy = f64::from(height) / f64::from(self.height);
        Self {
            fx: self.fx * sx,
            fy: self.fy * sy,
            cx: self.cx * sx,
            cy: self.cy * sy,
            width,
            height,
        }
    }

    pub fn matrix(&self) -> Matrix3<f64> {
        Matrix3::new(self.fx, 0.0, self.cx, 0.0, self.fy, self.cy, 0.0, 0.0, 1.0)
    }

    /// Pixel coordinates of a camera-frame point, or `None` behind the camera.
    pub fn project(&self, p_cam: &Point3<f64>) -> Option<[f64; 2]> {
        (p_cam.z > 0.0).then(|| {
            [
                self.fx * p_cam.x / p_cam.z + self.cx,
                self.fy * p_cam.y / p_cam.z + self.cy,
            ]
        })
    }

    /// The camera-frame point at depth `z` (along the optical axis) seen at pixel `(u, v)`.
    pub fn back_project(&self, u: f64, v: f64, z: f64) -> Point3<f64> {
        Point3::new((u - self.cx) * z / self.fx, (v - self.cy) * z / self.fy, z)
    }

    /// Unit ray direction in the camera frame through pixel `(u, v)`.
    pub fn ray(&self, u: f64, v: f64) -> Vector3<f64> {
        self.back_project(u, v, 1.0).coords.normalize()
    }

    pub fn contains(&self, uv: [f64; 2]) -> bool {
        uv[0] >= 0.0
            && uv[1] >= 0.0
            && uv[0] < f64::from(self.width)
            && uv[1] < f64::from(self.height)
    }
}

/// Camera-to-world pose (`p_world = pose · p_cam`), OpenCV camera axes.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(transparent)]
pub struct CameraPose(pub Isometry3<f64>);

impl CameraPose {
    /// A camera at `eye` looking at `target`, image "up" towards world `up` (as far as it can).
    pub fn look_at(
        eye: Point3<f64>,
        target: Point3<f64>,
        up: Vector3<f64>,
    ) -> Result<Self, GeometryError> {
        let z = target - eye;
        if z.norm() < 1e-12 {
            return Err(GeometryError::DegenerateLookAt);
        }
        let z = z.normalize();
        // OpenCV: y points down in the image, so x = y × z with y = −up projected.
        let x = z.cross(&up);
        if x.norm() < 1e-9 {
            return Err(GeometryError::DegenerateLookAt);
        }
        let x = x.normalize();
        let y = z.cross(&x);
        let rotation = Rotation3::from_basis_unchecked(&[x, y, z]);
        Ok(Self(Isometry3::from_parts(
            Translation3::from(eye.coords),
            UnitQuaternion::from_rotation_matrix(&rotation),
        )))
    }

    pub fn world_to_camera(&self, p_world: &Point3<f64>) -> Point3<f64> {
        self.0.inverse_transform_point(p_world)
    }

    pub fn camera_to_world(&self, p_cam: &Point3<f64>) -> Point3<f64> {
        self.0.transform_point(p_cam)
    }

    pub fn position(&self) -> Point3<f64> {
        Point3::from(self.0.translation.vector)
    }

    /// Perturbs the pose "set up by eye": rotate by `tilt` (axis-angle, radians, camera frame)
    /// and shift by `offset` (metres, world frame).
    pub fn perturbed(&self, tilt: Vector3<f64>, offset: Vector3<f64>) -> Self {
        let rotation = self.0.rotation * UnitQuaternion::from_scaled_axis(tilt);
        let translation = Translation3::from(self.0.translation.vector + offset);
        Self(Isometry3::from_parts(translation, rotation))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn back_projection_inverts_projection() {
        let k = CameraIntrinsics::d435_square(256);
        for p in [
            Point3::new(0.1, -0.2, 0.9),
            Point3::new(-0.3, 0.05, 2.5),
            Point3::new(0.0, 0.0, 0.3),
        ] {
            let uv = k.project(&p).unwrap();
            let q = k.back_project(uv[0], uv[1], p.z);
            assert!((p - q).norm() < 1e-12, "{p} vs {q}");
        }
        assert_eq!(k.project(&Point3::new(0.0, 0.0, -1.0)), None);
    }

    #[test]
    fn d435_square_has_the_d435_vertical_field_of_view() {
        let k = CameraIntrinsics::d435_square(64);
        let fov = 2.0 * (f64::from(k.height) / 2.0 / k.fy).atan();
        // 480 px at 615 px focal length: 42.6°.
        assert!(
            (fov.to_degrees() - 42.64).abs() < 0.05,
            "{}",
            fov.to_degrees()
        );
        assert_eq!(k.scaled_to(256, 256), CameraIntrinsics::d435_square(256));
    }

    #[test]
    fn look_at_puts_the_target_on_the_optical_axis_with_world_up_at_image_top() {
        let pose = CameraPose::look_at(
            Point3::new(1.0, 0.5, 1.2),
            Point3::new(0.2, 0.0, 0.3),
            Vector3::z(),
        )
        .unwrap();
        let k = CameraIntrinsics::d435_square(128);
        let target_cam = pose.world_to_camera(&Point3::new(0.2, 0.0, 0.3));
        let uv = k.project(&target_cam).unwrap();
        assert!((uv[0] - 64.0).abs() < 1e-9 && (uv[1] - 64.0).abs() < 1e-9);
        let above = k
            .project(&pose.world_to_camera(&Point3::new(0.2, 0.0, 0.4)))
            .unwrap();
        assert!(
            above[1] < 64.0,
            "a point above the target must appear higher in the image"
        );
        assert!(
            CameraPose::look_at(Point3::origin(), Point3::new(0.0, 0.0, 1.0), Vector3::z())
                .is_err()
        );
    }

    #[test]
    fn invalid_intrinsics_are_rejected() {
        let mut k = CameraIntrinsics::d435_square(64);
        k.fx = 0.0;
        assert!(k.validate().is_err());
        assert!(CameraIntrinsics::d435_square(64).validate().is_ok());
    }
}
