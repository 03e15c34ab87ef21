//! Demonstrations on disk: the episode format (see `docs/formats.md`), an atomic writer and a
//! validating reader that every later stage uses.
//!
//! Owns file layout, serialisation and image encoding. Must not depend on the simulator or on
//! libtorch: real recordings (RealSense bags, image folders) become episodes here too, so the
//! format names tasks, embodiments and cameras as plain strings.

pub mod check;
pub mod coco;
pub mod coco_mask;
pub mod episode;
pub mod labelled;
pub mod streams;

pub use coco::{
    CocoCheck, CocoKeypoints, check_coco_keypoints, read_coco_keypoints, to_coco_keypoints,
    write_coco_keypoints,
};
pub use coco_mask::{CocoMask, read_coco_masks};
pub use episode::{
    CalibrationRecord, CameraMeta, DataError, Episode, EpisodeMeta, EpisodeWriter, FORMAT_NAME,
    FORMAT_VERSION, FULL_SIZE_SUFFIX, FrameRecord, KEYPOINT_NAMES, Keypoint2dRecord, PoseRecord,
    full_size_camera_name, is_full_size_camera, list_episodes, remove_partial_episodes,
};
pub use labelled::{LabelledImage, LabelledKeypoint, read_labelled_images};
pub use streams::{ActionStream, ImageStream};
