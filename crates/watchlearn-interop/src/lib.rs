//! Other tools' formats at watchlearn's edges: real recordings in (RealSense `.bag` files, plain
//! colour + depth image folders) and converted demonstrations out (LeRobotDataset v3).
//!
//! Owns the translation between foreign layouts and the episode format of `watchlearn-data`;
//! every import writes through `EpisodeWriter` (atomic: a failed import leaves nothing behind).
//! Must not depend on the simulator, the learners or libtorch: these are file conversions.

pub mod bag;
pub mod folder;
pub mod lerobot;
pub mod ros1;

use std::path::{Path, PathBuf};

pub use bag::{BagImportOptions, BagImportReport, import_bag};

/// A conversion failure: the file and what is wrong with it, on one line.
#[derive(Debug, thiserror::Error)]
pub enum InteropError {
    #[error("{path}: {reason}")]
    Invalid { path: PathBuf, reason: String },
    #[error(transparent)]
    Data(#[from] watchlearn_data::DataError),
}

/// The reason is kept on one line: it can quote bytes of a corrupt file (a topic name, an
/// encoding), whose control characters are escaped.
pub(crate) fn invalid(path: &Path, reason: impl Into<String>) -> InteropError {
    let reason: String = reason.into();
    let reason = if reason.chars().any(char::is_control) {
        reason
            .chars()
            .map(|c| {
                if c.is_control() {
                    c.escape_default().to_string()
                } else {
                    c.to_string()
                }
            })
            .collect()
    } else {
        reason
    };
    InteropError::Invalid {
        path: path.to_path_buf(),
        reason,
    }
}
