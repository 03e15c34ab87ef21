//! The camera located: a board of AprilTags lying at a known place on the table, seen in a
//! recording's first frames, gives the camera's pose in the robot frame.
//!
//! Owns the board (its layout, where it lies, what it looks like printed: [`board`]), finding
//! its tags in an image ([`detect`], AprilTag 3 through the `apriltag` crate) and the pose
//! solve ([`pose`]). Must not know episodes, recordings, the simulator or learning: pixels and
//! intrinsics in, a pose out.

pub mod board;
pub mod detect;
pub mod pose;
pub mod tag36h11;

use std::path::Path;

use nalgebra::{Isometry3, Point3};
use serde::{Deserialize, Serialize};
use watchlearn_geometry::CameraIntrinsics;

pub use board::{Board, BoardLayout, BoardPlacement, DEFAULT_BOARD};
pub use detect::{DetectOptions, TagSighting, detect_tags};

/// Fewest of the board's tags a fix needs: one tag's four corners fix a pose, but so close
/// together that its tilt is loose; two spread apart do not.
pub const MIN_TAGS: usize = 2;

/// A fit worse than this (root-mean-square over the corners, pixels) means a tag was
/// misplaced on the board, the board moved between frames, or the intrinsics are wrong.
pub const MAX_RMS_PX: f64 = 2.0;

/// The camera's pose found from the board, and how well it was seen.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraFix {
    /// Camera-to-robot pose, OpenCV axes.
    #[serde(skip)]
    pub camera_to_world: Isometry3<f64>,
    /// The board's tags seen (in any frame), by id.
    pub tags: Vec<u32>,
    /// Frames looked at, and in how many the board was seen.
    pub frames: usize,
    pub frames_with_board: usize,
    /// Reprojection error over every corner used, pixels.
    pub rms_px: f64,
}

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum CalibrationError {
    #[error("no tag of the board (ids {first}..{end}) in {frames} frame(s){others}")]
    NoBoard {
        frames: usize,
        first: u32,
        end: u32,
        others: String,
    },
    #[error("only {found} of the board's tags seen ({ids:?}); at least {MIN_TAGS} are needed")]
    TooFewTags { found: usize, ids: Vec<u32> },
    #[error(
        "the board fits badly ({rms_px:.2} px rms over {points} corners, at most {MAX_RMS_PX}): \
         did it move, or does the board file not match the print?"
    )]
    PoorFit { rms_px: f64, points: usize },
    #[error(transparent)]
    Detect(#[from] detect::DetectError),
    #[error(transparent)]
    Pose(#[from] pose::PoseError),
    #[error(transparent)]
    Board(#[from] board::BoardError),
}

/// The camera's pose from the board's tags seen in `sightings` (one list per frame of a
/// still camera: every frame's corners enter one fit).
pub fn locate_camera(
    board: &Board,
    intrinsics: &CameraIntrinsics,
    sightings: &[Vec<TagSighting>],
) -> Result<CameraFix, CalibrationError> {
    board.validate()?;
    let mut points: Vec<(Point3<f64>, [f64; 2])> = Vec::new();
    let mut tags = std::collections::BTreeSet::new();
    let mut others = std::collections::BTreeSet::new();
    let mut frames_with_board = 0;
    for frame in sightings {
        let mut seen = false;
        for tag in frame {
            match board.tag_corners(tag.id) {
                Some(corners) => {
                    points.extend(corners.into_iter().zip(tag.corners));
                    tags.insert(tag.id);
                    seen = true;
                }
                None => {
                    others.insert(tag.id);
                }
            }
        }
        frames_with_board += usize::from(seen);
    }
    let ids = board.ids();
    if tags.is_empty() {
        return Err(CalibrationError::NoBoard {
            frames: sightings.len(),
            first: ids.start,
            end: ids.end,
            others: if others.is_empty() {
                String::new()
            } else {
                format!(" (other tags seen: {others:?}: is it another board's file?)")
            },
        });
    }
    if tags.len() < MIN_TAGS {
        return Err(CalibrationError::TooFewTags {
            found: tags.len(),
            ids: tags.into_iter().collect(),
        });
    }
    let fit = pose::fit_plane(&points, intrinsics)?;
    if fit.rms_px > MAX_RMS_PX {
        return Err(CalibrationError::PoorFit {
            rms_px: fit.rms_px,
            points: fit.points,
        });
    }
    Ok(CameraFix {
        camera_to_world: board.world_from_board() * fit.camera_from_board.inverse(),
        tags: tags.into_iter().collect(),
        frames: sightings.len(),
        frames_with_board,
        rms_px: fit.rms_px,
    })
}

/// Reads a board file (TOML, the fields of [`Board`]); one line naming the file on error.
pub fn read_board(path: &Path) -> Result<Board, String> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| format!("{}: cannot read the board file: {e}", path.display()))?;
    let board: Board = toml::from_str(&text).map_err(|e| {
        format!(
            "{}: not a board file: {}",
            path.display(),
            e.message().replace('\n', " ")
        )
    })?;
    board
        .validate()
        .map_err(|e| format!("{}: {e}", path.display()))?;
    Ok(board)
}

/// How far a pose is from another: translation (m) and rotation (degrees).
pub fn pose_error(estimate: &Isometry3<f64>, truth: &Isometry3<f64>) -> (f64, f64) {
    let moved = (estimate.translation.vector - truth.translation.vector).norm();
    let turned = (estimate.rotation.inverse() * truth.rotation)
        .angle()
        .to_degrees();
    (moved, turned)
}
