//! The calibration board on the table, as a camera sees it before a recording: a thin white
//! sheet in the scene, its print (`watchlearn_calibrate::Board::is_black`) painted onto the
//! sheet's pixels by casting each pixel's rays onto the sheet's face. Painted per pixel rather
//! than drawn as ~600 black boxes because the rasterizer has no textures, and 4 × 4 rays a
//! pixel give the soft tag edges a real lens and sensor give (corners to a tenth of a pixel).

use nalgebra::{Isometry3, Point3, Translation3, Vector3};
use watchlearn_calibrate::Board;

use crate::render::{Camera, SceneItem};
use crate::robot::ShapeKind;
use crate::scene::labels;

/// The sheet's thickness, metres: a print on card. The board's placement is its face, so the
/// sheet lies under it.
const SHEET_M: f64 = 0.001;
/// Albedo of the print's white and black.
const WHITE: [f32; 3] = [0.93, 0.93, 0.91];
const BLACK_OVER_WHITE: f32 = 0.07;
const RAYS_PER_AXIS: usize = 4;

/// The board's sheet as a scene item (white, labelled `labels::BOARD`).
pub fn board_item(board: &Board) -> SceneItem {
    let [w, h] = board.sheet_size_m();
    SceneItem {
        shape: ShapeKind::Cuboid {
            half_extents: [w / 2.0, h / 2.0, SHEET_M / 2.0],
        },
        pose: board.world_from_board()
            * Isometry3::from_parts(
                Translation3::new(0.0, 0.0, -SHEET_M / 2.0),
                nalgebra::UnitQuaternion::identity(),
            ),
        rgb: WHITE,
        label: labels::BOARD,
    }
}

/// Darkens the board's pixels of a `width`-wide render (row-major RGB8 and labels, drawn from
/// `camera` with [`board_item`] in the scene) by the share of each pixel's rays that land on
/// black print.
pub fn paint_board(
    rgb: &mut [u8],
    label_image: &[u16],
    width: usize,
    camera: &Camera,
    board: &Board,
) {
    let board_from_camera = board.world_from_board().inverse() * camera.pose.0;
    let origin = board_from_camera * Point3::origin();
    let k = camera.intrinsics;
    let n = RAYS_PER_AXIS as f64;
    for (i, _) in label_image
        .iter()
        .enumerate()
        .filter(|(_, l)| **l == labels::BOARD)
    {
        let (px, py) = ((i % width) as f64, (i / width) as f64);
        let mut black = 0usize;
        for s in 0..RAYS_PER_AXIS * RAYS_PER_AXIS {
            let u = px + ((s % RAYS_PER_AXIS) as f64 + 0.5) / n;
            let v = py + ((s / RAYS_PER_AXIS) as f64 + 0.5) / n;
            let ray = board_from_camera.rotation
                * Vector3::new((u - k.cx) / k.fx, (v - k.cy) / k.fy, 1.0);
            let t = -origin.z / ray.z;
            // Rays along or away from the face miss it (t is then infinite, NaN or negative).
            if t.is_finite() && t > 0.0 {
                let hit = origin + ray * t;
                black += usize::from(board.is_black(hit.x, hit.y));
            }
        }
        let dark = 1.0 - (1.0 - BLACK_OVER_WHITE) * black as f32 / (n * n) as f32;
        for c in &mut rgb[3 * i..3 * i + 3] {
            *c = (f32::from(*c) * dark + 0.5) as u8;
        }
    }
}
