//! Levelling a camera set up by eye: fit the table plane in a depth image with RANSAC, then
//! rotate the assumed camera orientation so that the plane's normal is the world's up. Corrects
//! the camera's tilt (pitch and roll); its heading (yaw about the vertical) cannot be seen in a
//! plane and stays as assumed.

use nalgebra::{Matrix3, Point3, UnitQuaternion, Vector3};
use watchlearn_geometry::CameraIntrinsics;

/// A plane n·p = d in the camera frame, n a unit vector pointing towards the camera.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Plane {
    pub normal: Vector3<f64>,
    pub offset: f64,
    pub inliers: usize,
}

/// A small deterministic generator (SplitMix64) so that levelling needs no RNG plumbing and
/// gives the same answer for the same image.
fn splitmix(state: &mut u64) -> u64 {
    *state = state.wrapping_add(0x9e37_79b9_7f4a_7c15);
    let mut z = *state;
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// The dominant plane of a depth image (mm, 0 = invalid): RANSAC over back-projected pixels
/// (`iterations` triples, inliers within `threshold_m`), refined by least squares on the inliers.
/// `None` with fewer than 50 valid pixels.
pub fn fit_plane(
    depth_mm: &[u16],
    intrinsics: &CameraIntrinsics,
    iterations: usize,
    threshold_m: f64,
) -> Option<Plane> {
    let (w, h) = (intrinsics.width as usize, intrinsics.height as usize);
    let step = (w.max(h) / 96).max(1);
    let points: Vec<Point3<f64>> = (0..h)
        .step_by(step)
        .flat_map(|y| (0..w).step_by(step).map(move |x| (x, y)))
        .filter_map(|(x, y)| {
            let d = depth_mm[y * w + x];
            (d > 0).then(|| {
                intrinsics.back_project(x as f64 + 0.5, y as f64 + 0.5, f64::from(d) / 1000.0)
            })
        })
        .collect();
    if points.len() < 50 {
        return None;
    }
    let mut state = 0x0001_e7e1_u64;
    let mut best: Option<(Vector3<f64>, f64, usize)> = None;
    for _ in 0..iterations {
        let pick = |s: &mut u64| points[(splitmix(s) % points.len() as u64) as usize];
        let (a, b, c) = (pick(&mut state), pick(&mut state), pick(&mut state));
        let n = (b - a).cross(&(c - a));
        if n.norm() < 1e-9 {
            continue;
        }
        let n = n.normalize();
        let d = n.dot(&a.coords);
        let count = points
            .iter()
            .filter(|p| (n.dot(&p.coords) - d).abs() < threshold_m)
            .count();
        if best.is_none_or(|(_, _, c)| count > c) {
            best = Some((n, d, count));
        }
    }
    let (n, d, _) = best?;
    let inliers: Vec<&Point3<f64>> = points
        .iter()
        .filter(|p| (n.dot(&p.coords) - d).abs() < threshold_m)
        .collect();
    // Least squares: the normal is the direction of least spread of the inliers.
    let centre = inliers.iter().fold(Vector3::zeros(), |s, p| s + p.coords) / inliers.len() as f64;
    let scatter = inliers.iter().fold(Matrix3::zeros(), |s, p| {
        let v = p.coords - centre;
        s + v * v.transpose()
    });
    let eig = scatter.symmetric_eigen();
    let (i, _) = eig
        .eigenvalues
        .iter()
        .enumerate()
        .min_by(|a, b| a.1.total_cmp(b.1))
        .expect("three eigenvalues");
    let mut normal: Vector3<f64> = eig.eigenvectors.column(i).into();
    // Towards the camera (the origin): n·(0 − centre) > 0.
    if normal.dot(&centre) > 0.0 {
        normal = -normal;
    }
    Some(Plane {
        normal,
        offset: normal.dot(&centre),
        inliers: inliers.len(),
    })
}

/// `assumed` (camera-to-world rotation as set up by eye) corrected so that the fitted table
/// normal maps to world +z: the smallest rotation that levels the camera.
pub fn level(
    assumed: &UnitQuaternion<f64>,
    table_normal_cam: &Vector3<f64>,
) -> UnitQuaternion<f64> {
    let up_seen = assumed * table_normal_cam;
    let correction = UnitQuaternion::rotation_between(&up_seen, &Vector3::z())
        .unwrap_or_else(UnitQuaternion::identity);
    correction * assumed
}

#[cfg(test)]
mod tests {
    use watchlearn_geometry::CameraPose;

    use super::*;

    /// Depth image of the floor z = 0 seen by `pose`.
    fn floor_depth(pose: &CameraPose, k: &CameraIntrinsics) -> Vec<u16> {
        let (w, h) = (k.width as usize, k.height as usize);
        let mut out = vec![0u16; w * h];
        for y in 0..h {
            for x in 0..w {
                let ray_cam = Vector3::new(
                    (x as f64 + 0.5 - k.cx) / k.fx,
                    (y as f64 + 0.5 - k.cy) / k.fy,
                    1.0,
                );
                let ray = pose.0.rotation * ray_cam;
                let o = pose.0.translation.vector;
                if ray.z < -1e-6 {
                    let t = -o.z / ray.z;
                    out[y * w + x] = (t * 1000.0).round() as u16; // ray_cam.z = 1: t is depth
                }
            }
        }
        out
    }

    #[test]
    fn a_tilted_camera_is_levelled_from_the_floor() {
        let k = CameraIntrinsics::d435_square(96);
        let nominal = CameraPose::look_at(
            Point3::new(1.2, 0.0, 0.5),
            Point3::new(0.5, 0.0, 0.0),
            Vector3::z(),
        )
        .unwrap();
        let actual = nominal.perturbed(Vector3::new(0.04, -0.03, 0.02), Vector3::zeros());
        let depth = floor_depth(&actual, &k);
        let plane = fit_plane(&depth, &k, 200, 0.01).unwrap();
        let levelled = level(&nominal.0.rotation, &plane.normal);
        // The levelled orientation sees the floor normal exactly as the true one does.
        let up_true = actual.0.rotation.inverse() * Vector3::z();
        let up_levelled = levelled.inverse() * Vector3::z();
        let err = up_true.angle(&up_levelled).to_degrees();
        assert!(err < 0.2, "tilt left: {err}°");
        let before = up_true
            .angle(&(nominal.0.rotation.inverse() * Vector3::z()))
            .to_degrees();
        assert!(before > 2.0, "the test camera was not tilted: {before}°");
    }
}
