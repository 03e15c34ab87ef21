//! A camera's pose from points on a plane (PnP for a flat target): a homography between the
//! board plane and the normalised image gives a first pose, Levenberg–Marquardt on the
//! reprojection error in pixels refines it. Written here rather than taken from a crate
//! because the Rust PnP crates found (`sqpnp`, `arrsac`/`lambda-twist` for P3P) solve the
//! general case without a planar start, and this is ~100 lines of nalgebra.

use nalgebra::{
    Isometry3, Matrix3, Matrix6, Point3, Rotation3, SMatrix, Translation3, UnitQuaternion, Vector3,
    Vector6,
};
use watchlearn_geometry::CameraIntrinsics;

/// A fitted pose: the board frame in the camera frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlaneFit {
    pub camera_from_board: Isometry3<f64>,
    /// Root-mean-square reprojection error over the points, pixels.
    pub rms_px: f64,
    pub points: usize,
}

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum PoseError {
    #[error("{0} points: at least 4 are needed")]
    TooFew(usize),
    #[error("the points are degenerate (collinear or behind the camera)")]
    Degenerate,
}

/// Points on the plane z = 0 of a board frame and where they appear, pixels.
pub fn fit_plane(
    points: &[(Point3<f64>, [f64; 2])],
    k: &CameraIntrinsics,
) -> Result<PlaneFit, PoseError> {
    if points.len() < 4 {
        return Err(PoseError::TooFew(points.len()));
    }
    if collinear(points) {
        return Err(PoseError::Degenerate);
    }
    let start = homography_pose(points, k)?;
    let pose = refine(start, points, k);
    let rms_px = (points
        .iter()
        .map(|(p, uv)| residual(&pose, p, *uv, k).norm_squared())
        .sum::<f64>()
        / points.len() as f64)
        .sqrt();
    if !rms_px.is_finite() {
        return Err(PoseError::Degenerate);
    }
    Ok(PlaneFit {
        camera_from_board: pose,
        rms_px,
        points: points.len(),
    })
}

/// Whether the board points lie (nearly) on one line: their spread's smaller principal axis
/// under a millionth of the larger.
fn collinear(points: &[(Point3<f64>, [f64; 2])]) -> bool {
    let n = points.len() as f64;
    let mean = points.iter().fold(nalgebra::Vector2::zeros(), |m, (p, _)| {
        m + p.xy().coords / n
    });
    let cov = points.iter().fold(nalgebra::Matrix2::zeros(), |c, (p, _)| {
        let d = p.xy().coords - mean;
        c + d * d.transpose()
    });
    let e = cov.symmetric_eigenvalues();
    let (small, large) = (e.min(), e.max());
    large <= 0.0 || small <= 1e-6 * large
}

fn residual(
    pose: &Isometry3<f64>,
    p: &Point3<f64>,
    uv: [f64; 2],
    k: &CameraIntrinsics,
) -> nalgebra::Vector2<f64> {
    let c = pose * p;
    nalgebra::Vector2::new(
        k.fx * c.x / c.z + k.cx - uv[0],
        k.fy * c.y / c.z + k.cy - uv[1],
    )
}

/// Direct linear transform of the board plane to the normalised image plane (both sides
/// centred and scaled for conditioning), decomposed as λ[r1 r2 t].
fn homography_pose(
    points: &[(Point3<f64>, [f64; 2])],
    k: &CameraIntrinsics,
) -> Result<Isometry3<f64>, PoseError> {
    let normalised: Vec<([f64; 2], [f64; 2])> = points
        .iter()
        .map(|(p, [u, v])| ([p.x, p.y], [(u - k.cx) / k.fx, (v - k.cy) / k.fy]))
        .collect();
    let board_side: Vec<[f64; 2]> = normalised.iter().map(|q| q.0).collect();
    let image_side: Vec<[f64; 2]> = normalised.iter().map(|q| q.1).collect();
    let board_t = conditioner(&board_side).ok_or(PoseError::Degenerate)?;
    let image_t = conditioner(&image_side).ok_or(PoseError::Degenerate)?;
    let mut ata = SMatrix::<f64, 9, 9>::zeros();
    for (b, m) in &normalised {
        let b = board_t * Vector3::new(b[0], b[1], 1.0);
        let m = image_t * Vector3::new(m[0], m[1], 1.0);
        let rows = [
            [b.x, b.y, 1.0, 0.0, 0.0, 0.0, -m.x * b.x, -m.x * b.y, -m.x],
            [0.0, 0.0, 0.0, b.x, b.y, 1.0, -m.y * b.x, -m.y * b.y, -m.y],
        ];
        for r in rows {
            let r = SMatrix::<f64, 9, 1>::from_row_slice(&r);
            ata += r * r.transpose();
        }
    }
    let eigen = ata.symmetric_eigen();
    let (smallest, _) = eigen
        .eigenvalues
        .iter()
        .enumerate()
        .min_by(|a, b| a.1.total_cmp(b.1))
        .expect("nine eigenvalues");
    let h = eigen.eigenvectors.column(smallest);
    let conditioned = Matrix3::new(h[0], h[1], h[2], h[3], h[4], h[5], h[6], h[7], h[8]);
    let image_inv = image_t.try_inverse().ok_or(PoseError::Degenerate)?;
    let mut hm = image_inv * conditioned * board_t;
    // Scale so the rotation's columns are unit on average; sign so the board is in front.
    let scale = 2.0 / (hm.column(0).norm() + hm.column(1).norm());
    hm *= scale;
    if hm[(2, 2)] < 0.0 {
        hm = -hm;
    }
    let r1 = hm.column(0).into_owned();
    let r2 = hm.column(1).into_owned();
    let t = hm.column(2).into_owned();
    let approx = Matrix3::from_columns(&[r1, r2, r1.cross(&r2)]);
    let svd = approx.svd(true, true);
    let (u, vt) = (
        svd.u.ok_or(PoseError::Degenerate)?,
        svd.v_t.ok_or(PoseError::Degenerate)?,
    );
    let mut r = u * vt;
    if r.determinant() < 0.0 {
        r = -r;
    }
    if !(t.z > 0.0 && r.iter().all(|v| v.is_finite())) {
        return Err(PoseError::Degenerate);
    }
    Ok(Isometry3::from_parts(
        Translation3::from(t),
        UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r)),
    ))
}

/// Hartley's conditioning: the points centred and scaled to a mean distance of √2.
fn conditioner(points: &[[f64; 2]]) -> Option<Matrix3<f64>> {
    let n = points.len() as f64;
    let mean = points
        .iter()
        .fold([0.0; 2], |m, p| [m[0] + p[0] / n, m[1] + p[1] / n]);
    let spread = points
        .iter()
        .map(|p| ((p[0] - mean[0]).powi(2) + (p[1] - mean[1]).powi(2)).sqrt())
        .sum::<f64>()
        / n;
    if spread < 1e-12 {
        return None;
    }
    let s = std::f64::consts::SQRT_2 / spread;
    Some(Matrix3::new(
        s,
        0.0,
        -s * mean[0],
        0.0,
        s,
        -s * mean[1],
        0.0,
        0.0,
        1.0,
    ))
}

/// Levenberg–Marquardt over (rotation increment on the left, translation).
fn refine(
    start: Isometry3<f64>,
    points: &[(Point3<f64>, [f64; 2])],
    k: &CameraIntrinsics,
) -> Isometry3<f64> {
    let cost = |pose: &Isometry3<f64>| {
        points
            .iter()
            .map(|(p, uv)| residual(pose, p, *uv, k).norm_squared())
            .sum::<f64>()
    };
    let mut pose = start;
    let mut current = cost(&pose);
    let mut lambda = 1e-3;
    for _ in 0..50 {
        let mut jtj = Matrix6::<f64>::zeros();
        let mut jtr = Vector6::<f64>::zeros();
        for (p, uv) in points {
            let rotated = pose.rotation * p.coords;
            let c = rotated + pose.translation.vector;
            let z2 = c.z * c.z;
            // d(u, v)/d(camera point)
            let du = Vector3::new(k.fx / c.z, 0.0, -k.fx * c.x / z2);
            let dv = Vector3::new(0.0, k.fy / c.z, -k.fy * c.y / z2);
            // d(camera point)/d(rotation increment) = −[R p]×; /d(translation) = I.
            let skew = rotated.cross_matrix();
            let ju =
                Vector6::from_iterator((-skew.transpose() * du).iter().chain(du.iter()).copied());
            let jv =
                Vector6::from_iterator((-skew.transpose() * dv).iter().chain(dv.iter()).copied());
            let r = residual(&pose, p, *uv, k);
            jtj += ju * ju.transpose() + jv * jv.transpose();
            jtr += ju * r.x + jv * r.y;
        }
        let mut improved = false;
        for _ in 0..10 {
            let damped = jtj + Matrix6::from_diagonal(&jtj.diagonal()) * lambda;
            let Some(step) = damped.lu().solve(&(-jtr)) else {
                break;
            };
            let rotation =
                UnitQuaternion::from_scaled_axis(Vector3::new(step[0], step[1], step[2]));
            let candidate = Isometry3::from_parts(
                Translation3::from(
                    pose.translation.vector + Vector3::new(step[3], step[4], step[5]),
                ),
                rotation * pose.rotation,
            );
            let next = cost(&candidate);
            if next < current {
                let gain = current - next;
                pose = candidate;
                current = next;
                lambda = (lambda / 10.0).max(1e-9);
                improved = gain > 1e-12 * (1.0 + current);
                break;
            }
            lambda *= 10.0;
        }
        if !improved {
            break;
        }
    }
    pose
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grid() -> Vec<Point3<f64>> {
        (0..5)
            .flat_map(|i| {
                (0..4).map(move |j| {
                    Point3::new(0.05 * f64::from(i) - 0.1, 0.05 * f64::from(j) - 0.075, 0.0)
                })
            })
            .collect()
    }

    #[test]
    fn an_exact_view_is_recovered_and_noise_stays_small() {
        let k = CameraIntrinsics::d435(1280, 720);
        let truth = Isometry3::from_parts(
            Translation3::new(0.03, -0.02, 0.8),
            UnitQuaternion::from_euler_angles(2.6, 0.2, 0.4),
        );
        let project = |p: &Point3<f64>| k.project(&(truth * p)).unwrap();
        let exact: Vec<_> = grid().iter().map(|p| (*p, project(p))).collect();
        let fit = fit_plane(&exact, &k).unwrap();
        let moved = (fit.camera_from_board.translation.vector - truth.translation.vector).norm();
        assert!(
            moved < 1e-9 && fit.rms_px < 1e-6,
            "{moved} m, {} px",
            fit.rms_px
        );
        // 0.3 px of deterministic "noise": the pose moves by millimetres, not centimetres.
        let noisy: Vec<_> = exact
            .iter()
            .enumerate()
            .map(|(i, (p, [u, v]))| {
                (
                    *p,
                    [
                        u + 0.3 * (i as f64 * 1.7).sin(),
                        v + 0.3 * (i as f64 * 2.3).cos(),
                    ],
                )
            })
            .collect();
        let fit = fit_plane(&noisy, &k).unwrap();
        let moved = (fit.camera_from_board.translation.vector - truth.translation.vector).norm();
        let turned = (fit.camera_from_board.rotation.inverse() * truth.rotation).angle();
        assert!(
            moved < 0.005 && turned.to_degrees() < 0.3,
            "{moved} m, {} deg",
            turned.to_degrees()
        );
        assert!((0.05..0.5).contains(&fit.rms_px), "{}", fit.rms_px);
    }

    #[test]
    fn too_few_or_collinear_points_are_refused() {
        let k = CameraIntrinsics::d435(640, 480);
        let line: Vec<_> = (0..5)
            .map(|i| {
                (
                    Point3::new(0.01 * f64::from(i), 0.0, 0.0),
                    [100.0 + f64::from(i), 100.0],
                )
            })
            .collect();
        assert_eq!(fit_plane(&line[..3], &k), Err(PoseError::TooFew(3)));
        assert_eq!(fit_plane(&line, &k).map(|_| ()), Err(PoseError::Degenerate));
    }
}
