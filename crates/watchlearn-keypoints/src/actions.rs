//! From keypoint tracks to robot actions (paper §3.3, Table 2): translation a_t = k_{t+1} − k_t
//! of the wrist, expressed in the robot's frame, and the gripper rotation from the thumb→index
//! direction in the image — an atan2, which is what Table 2's quadrant rule computes — unwrapped
//! across ±π and taken as the change between consecutive detections.

use nalgebra::{Matrix3, Vector3};

/// Angle of the thumb→index line in the image, radians in (−π, π].
pub fn finger_angle(thumb_uv: [f64; 2], index_uv: [f64; 2]) -> f64 {
    (index_uv[1] - thumb_uv[1]).atan2(index_uv[0] - thumb_uv[0])
}

/// Unwraps a sequence of angles so that consecutive values never jump by more than π.
pub fn unwrap_angles(angles: &[f64]) -> Vec<f64> {
    let mut out = Vec::with_capacity(angles.len());
    let mut offset = 0.0;
    for (i, &a) in angles.iter().enumerate() {
        if i > 0 {
            let d = a + offset - out[i - 1];
            if d > std::f64::consts::PI {
                offset -= std::f64::consts::TAU;
            } else if d < -std::f64::consts::PI {
                offset += std::f64::consts::TAU;
            }
        }
        out.push(a + offset);
    }
    out
}

/// Actions of a demonstration: for each t < T−1, the wrist displacement (robot frame:
/// `robot_from_camera` applied to camera-frame differences) and, when `rotation_sign` is given,
/// the change of the finger angle times that sign (the image angle turns opposite to the wrist
/// roll when the camera faces the hand).
pub fn actions(
    wrist_cam: &[[f64; 3]],
    finger_angles: Option<&[f64]>,
    robot_from_camera: &Matrix3<f64>,
    rotation_sign: f64,
) -> Vec<Vec<f64>> {
    let unwrapped = finger_angles.map(unwrap_angles);
    (0..wrist_cam.len().saturating_sub(1))
        .map(|t| {
            let d = Vector3::from(wrist_cam[t + 1]) - Vector3::from(wrist_cam[t]);
            let r = robot_from_camera * d;
            let mut a = vec![r.x, r.y, r.z];
            if let Some(theta) = &unwrapped {
                a.push(rotation_sign * (theta[t + 1] - theta[t]));
            }
            a
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn angles_unwrap_across_pi_and_follow_table_2s_quadrants() {
        // Table 2's quadrants: index right of thumb → 0, below → +π/2 (image v down), left → π.
        assert!((finger_angle([0.0, 0.0], [1.0, 0.0])).abs() < 1e-12);
        assert!((finger_angle([0.0, 0.0], [0.0, 1.0]) - std::f64::consts::FRAC_PI_2).abs() < 1e-12);
        assert!(
            (finger_angle([0.0, 0.0], [-1.0, -1e-9]).abs() - std::f64::consts::PI).abs() < 1e-6
        );
        let raw = [3.0, 3.1, -3.1, -3.0, 3.1];
        let u = unwrap_angles(&raw);
        for w in u.windows(2) {
            assert!((w[1] - w[0]).abs() < 0.3, "{u:?}");
        }
    }

    #[test]
    fn wrist_differences_become_robot_frame_actions() {
        // Camera looking along robot −x (front camera): robot x = −z_cam, y = −x_cam... any
        // rotation must map camera differences, not positions.
        let r = Matrix3::new(0.0, 0.0, -1.0, -1.0, 0.0, 0.0, 0.0, -1.0, 0.0);
        let track = [[0.0, 0.0, 1.0], [0.01, 0.0, 0.98], [0.01, -0.02, 0.98]];
        let a = actions(&track, Some(&[0.0, 0.1, 0.3]), &r, -1.0);
        assert_eq!(a.len(), 2);
        let close = |x: &[f64], y: &[f64]| x.iter().zip(y).all(|(p, q)| (p - q).abs() < 1e-12);
        assert!(close(&a[0], &[0.02, -0.01, 0.0, -0.1]), "{:?}", a[0]);
        assert!(close(&a[1], &[0.0, 0.0, 0.02, -0.2]), "{:?}", a[1]);
    }
}
