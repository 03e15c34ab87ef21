//! The calibration board: a grid of tag36h11 tags printed on a flat sheet, and where the sheet
//! lies in the robot's frame.
//!
//! Board frame: origin at the centre of the tag grid, x along a row (left to right as printed),
//! y up the page (towards row 0), z out of the printed face. Lying face up on the table with
//! `yaw_deg = 0`, the board's axes are the robot's.

use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use crate::tag36h11;

/// What is printed: `rows × cols` tags, ids from `first_id` row by row (row 0 at the top).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BoardLayout {
    pub rows: u32,
    pub cols: u32,
    /// Edge of a tag's black square, metres (AprilTag's "tag size").
    pub tag_size_m: f64,
    /// Centre-to-centre distance of neighbouring tags, metres (≥ the tag with its white ring,
    /// `tag_size_m · 10/8`).
    pub pitch_m: f64,
    pub first_id: u32,
}

/// Where the board lies: the centre of its printed face in the robot frame (on the table, z is
/// the sheet's thickness) and its turn about the robot's z.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BoardPlacement {
    pub position_m: [f64; 3],
    pub yaw_deg: f64,
}

/// A board file (`config/boards/default.toml`): the layout and where it lies.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Board {
    /// Only `tag36h11` is printed and detected (AprilTag's recommended family).
    pub family: TagFamily,
    pub layout: BoardLayout,
    pub placement: BoardPlacement,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum TagFamily {
    Tag36h11,
}

/// The shipped board: 4 × 3 tags of 56 mm on a 70 mm pitch (280 × 210 mm, an A4 sheet
/// across), flat on the table in front of the robot where both task cameras see it.
pub const DEFAULT_BOARD: Board = Board {
    family: TagFamily::Tag36h11,
    layout: BoardLayout {
        rows: 3,
        cols: 4,
        tag_size_m: 0.056,
        pitch_m: 0.070,
        first_id: 0,
    },
    placement: BoardPlacement {
        position_m: [0.47, -0.15, 0.001],
        yaw_deg: 0.0,
    },
};

impl Default for Board {
    fn default() -> Self {
        DEFAULT_BOARD
    }
}

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum BoardError {
    #[error("rows and cols must be in [1, 24] (got {rows} × {cols})")]
    Grid { rows: u32, cols: u32 },
    #[error("tag_size_m = {0}: must be in [5 mm, 1 m]")]
    TagSize(f64),
    #[error("pitch_m = {pitch}: must be at least the tag with its white ring ({min:.4} m)")]
    Pitch { pitch: f64, min: f64 },
    #[error("first_id = {first}: ids {first}..{end} run past tag36h11's 587 codes")]
    Ids { first: u32, end: u32 },
    #[error("placement: position_m and yaw_deg must be finite")]
    Placement,
}

impl Board {
    pub fn validate(&self) -> Result<(), BoardError> {
        let l = &self.layout;
        if !(1..=24).contains(&l.rows) || !(1..=24).contains(&l.cols) {
            return Err(BoardError::Grid {
                rows: l.rows,
                cols: l.cols,
            });
        }
        if !(0.005..=1.0).contains(&l.tag_size_m) {
            return Err(BoardError::TagSize(l.tag_size_m));
        }
        let min = l.tag_size_m * tag36h11::TOTAL_WIDTH as f64 / tag36h11::WIDTH_AT_BORDER as f64;
        if !(l.pitch_m >= min - 1e-9 && l.pitch_m.is_finite()) {
            return Err(BoardError::Pitch {
                pitch: l.pitch_m,
                min,
            });
        }
        let end = l.first_id + l.rows * l.cols;
        if end as usize > tag36h11::CODES.len() {
            return Err(BoardError::Ids {
                first: l.first_id,
                end,
            });
        }
        let p = &self.placement;
        if !(p.position_m.iter().all(|v| v.is_finite()) && p.yaw_deg.is_finite()) {
            return Err(BoardError::Placement);
        }
        Ok(())
    }

    /// The board frame in the robot frame.
    pub fn world_from_board(&self) -> Isometry3<f64> {
        Isometry3::from_parts(
            Translation3::from(Vector3::from(self.placement.position_m)),
            UnitQuaternion::from_axis_angle(
                &Vector3::z_axis(),
                self.placement.yaw_deg.to_radians(),
            ),
        )
    }

    /// Width (along x) and height (along y) of the printed sheet, metres: the grid with the
    /// outer tags' white rings.
    pub fn sheet_size_m(&self) -> [f64; 2] {
        let l = &self.layout;
        let ring = l.tag_size_m * tag36h11::TOTAL_WIDTH as f64 / tag36h11::WIDTH_AT_BORDER as f64;
        let extent = |n: u32| f64::from(n - 1) * l.pitch_m + ring;
        [extent(l.cols), extent(l.rows)]
    }

    /// Ids on the board, row by row.
    pub fn ids(&self) -> std::ops::Range<u32> {
        let l = &self.layout;
        l.first_id..l.first_id + l.rows * l.cols
    }

    /// The centre of tag `id` in the board frame, if it is on the board.
    fn tag_centre(&self, id: u32) -> Option<[f64; 2]> {
        let l = &self.layout;
        if !self.ids().contains(&id) {
            return None;
        }
        let index = id - l.first_id;
        let (row, col) = (index / l.cols, index % l.cols);
        Some([
            (f64::from(col) - f64::from(l.cols - 1) / 2.0) * l.pitch_m,
            (f64::from(l.rows - 1) / 2.0 - f64::from(row)) * l.pitch_m,
        ])
    }

    /// The outer corners of tag `id`'s black square in the board frame, in the order AprilTag
    /// reports a detection's corners: bottom-left, bottom-right, top-right, top-left as
    /// printed (counter-clockwise on the page).
    pub fn tag_corners(&self, id: u32) -> Option<[Point3<f64>; 4]> {
        let [cx, cy] = self.tag_centre(id)?;
        let h = self.layout.tag_size_m / 2.0;
        Some([
            Point3::new(cx - h, cy - h, 0.0),
            Point3::new(cx + h, cy - h, 0.0),
            Point3::new(cx + h, cy + h, 0.0),
            Point3::new(cx - h, cy + h, 0.0),
        ])
    }

    /// Whether the printed sheet is black at board-frame point (x, y) (metres, on the face).
    /// Outside the sheet is not black.
    pub fn is_black(&self, x: f64, y: f64) -> bool {
        let l = &self.layout;
        // The nearest tag's grid cell, then the cell within that tag.
        let col = (x / l.pitch_m + f64::from(l.cols - 1) / 2.0).round();
        let row = (f64::from(l.rows - 1) / 2.0 - y / l.pitch_m).round();
        if col < 0.0 || row < 0.0 || col >= f64::from(l.cols) || row >= f64::from(l.rows) {
            return false;
        }
        let id = l.first_id + row as u32 * l.cols + col as u32;
        let [cx, cy] = self.tag_centre(id).expect("row and col are on the board");
        let cell = l.tag_size_m / tag36h11::WIDTH_AT_BORDER as f64;
        // Cell indices within the black square: 0..8, x right and y down as printed.
        let half = tag36h11::WIDTH_AT_BORDER as f64 / 2.0;
        let i = ((x - cx) / cell + half).floor();
        let j = ((cy - y) / cell + half).floor();
        let n = tag36h11::WIDTH_AT_BORDER as f64;
        if !(0.0..n).contains(&i) || !(0.0..n).contains(&j) {
            return false; // the white ring and the gap between tags
        }
        let (i, j) = (i as u8, j as u8);
        if i == 0 || j == 0 || i == 7 || j == 7 {
            return true; // the black ring
        }
        !tag_bit(id, i, j)
    }
}

/// Which code bit sits at data cell (i, j) (`[j][i]`, 1..=6 each), from the family's layout:
/// a lookup, because [`Board::is_black`] runs for every ray the simulator casts on the board.
const BIT_AT: [[u8; 8]; 8] = {
    let mut at = [[u8::MAX; 8]; 8];
    let mut b = 0;
    while b < tag36h11::BITS {
        at[tag36h11::BIT_Y[b] as usize][tag36h11::BIT_X[b] as usize] = b as u8;
        b += 1;
    }
    at
};

/// Whether data cell (i, j) of tag `id` (inside the black ring, 1..=6) is white.
fn tag_bit(id: u32, i: u8, j: u8) -> bool {
    let b = BIT_AT[j as usize][i as usize];
    b != u8::MAX && tag36h11::CODES[id as usize] & (1u64 << (tag36h11::BITS - 1 - b as usize)) != 0
}

/// The board as a printable greyscale picture at `px_per_m` (e.g. 300 dpi ≈ 11811 px/m),
/// each pixel the majority colour of a 4 × 4 grid of samples.
pub fn print(board: &Board, px_per_m: f64) -> image::GrayImage {
    let [w_m, h_m] = board.sheet_size_m();
    let (w, h) = (
        (w_m * px_per_m).round().max(1.0) as u32,
        (h_m * px_per_m).round().max(1.0) as u32,
    );
    image::GrayImage::from_fn(w, h, |px, py| {
        let mut black = 0;
        for s in 0..16 {
            let x = (f64::from(px) + (f64::from(s % 4) + 0.5) / 4.0) / px_per_m - w_m / 2.0;
            let y = h_m / 2.0 - (f64::from(py) + (f64::from(s / 4) + 0.5) / 4.0) / px_per_m;
            black += u32::from(board.is_black(x, y));
        }
        image::Luma([if black >= 8 { 0 } else { 255 }])
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_default_board_is_valid_and_a4_across() {
        DEFAULT_BOARD.validate().unwrap();
        let [w, h] = DEFAULT_BOARD.sheet_size_m();
        assert!(
            (w - 0.280).abs() < 1e-9 && (h - 0.210).abs() < 1e-9,
            "{w} × {h}"
        );
    }

    #[test]
    fn a_tag_has_its_black_ring_and_white_ring() {
        let b = DEFAULT_BOARD;
        let [a, _, c, _] = b.tag_corners(0).unwrap();
        let cell = b.layout.tag_size_m / 8.0;
        // Just inside the square's corner: black ring. Just outside: white ring.
        assert!(b.is_black(a.x + cell / 2.0, a.y + cell / 2.0));
        assert!(!b.is_black(a.x - cell / 2.0, a.y + cell / 2.0));
        assert!(b.is_black(c.x - cell / 2.0, c.y - cell / 2.0));
        assert!(!b.is_black(c.x + cell / 2.0, c.y + cell / 2.0));
        // Tag 0 is the top-left one.
        assert!(a.x < 0.0 && a.y > 0.0);
    }

    #[test]
    fn bad_boards_are_named() {
        let mut b = DEFAULT_BOARD;
        b.layout.pitch_m = 0.06;
        assert!(matches!(b.validate(), Err(BoardError::Pitch { .. })));
        let mut b = DEFAULT_BOARD;
        b.layout.first_id = 580;
        assert!(matches!(b.validate(), Err(BoardError::Ids { .. })));
    }
}
