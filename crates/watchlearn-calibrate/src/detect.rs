//! Finding the board's tags in a colour image: AprilTag 3's detector (the C library the
//! `apriltag` crate builds and binds), on the image's luma.

use apriltag::{Detector, Family, Image};

/// One tag found in an image.
#[derive(Debug, Clone, PartialEq)]
pub struct TagSighting {
    pub id: u32,
    /// The black square's outer corners, pixels (pixel centres at +0.5, as
    /// `CameraIntrinsics::project`), in [`crate::board::Board::tag_corners`]' order.
    pub corners: [[f64; 2]; 4],
    /// AprilTag's decision margin: the weakest data bit's contrast (higher is surer).
    pub margin: f32,
    /// Bits corrected to decode it.
    pub hamming: u32,
}

/// Below this decision margin a decode is taken for noise (AprilTag's own guidance: real tags
/// score tens to hundreds, false positives a few).
const MIN_MARGIN: f32 = 20.0;

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum DetectError {
    #[error("{got} bytes for a {width}×{height} RGB image (expected {expected})")]
    Shape {
        got: usize,
        width: usize,
        height: usize,
        expected: usize,
    },
    #[error("the AprilTag detector could not be created: {0}")]
    Detector(String),
}

/// How hard the detector looks.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DetectOptions {
    /// Quads are found on an image shrunk by this factor, corners then refined at full
    /// resolution (AprilTag's `quad_decimate`): 1 for small tags, 2 for large frames.
    pub decimate: f32,
}

impl Default for DetectOptions {
    fn default() -> Self {
        Self { decimate: 1.0 }
    }
}

/// Tags in a row-major RGB8 image, sorted by id; weak decodes are left out.
pub fn detect_tags(
    rgb: &[u8],
    width: usize,
    height: usize,
    options: &DetectOptions,
) -> Result<Vec<TagSighting>, DetectError> {
    let expected = width * height * 3;
    if rgb.len() != expected || width == 0 || height == 0 {
        return Err(DetectError::Shape {
            got: rgb.len(),
            width,
            height,
            expected,
        });
    }
    let mut image = Image::zeros_with_alignment(width, height, 96)
        .map_err(|e| DetectError::Detector(e.to_string()))?;
    let stride = image.stride();
    let grey = image.as_slice_mut();
    for (y, row) in rgb.chunks_exact(width * 3).enumerate() {
        for (x, px) in row.chunks_exact(3).enumerate() {
            // Rec. 601 luma, rounded.
            let l = 0.299 * f32::from(px[0]) + 0.587 * f32::from(px[1]) + 0.114 * f32::from(px[2]);
            grey[y * stride + x] = (l + 0.5) as u8;
        }
    }
    let mut detector = Detector::builder()
        .add_family_bits(Family::tag_36h11(), 1)
        .build()
        .map_err(|e| DetectError::Detector(e.to_string()))?;
    detector.set_decimation(options.decimate);
    detector.set_thread_number(1);
    let mut tags: Vec<TagSighting> = detector
        .detect(&image)
        .into_iter()
        .filter(|d| d.decision_margin() >= MIN_MARGIN)
        .map(|d| TagSighting {
            id: d.id() as u32,
            // AprilTag fits quads on pixel edges: its corners already have the first pixel's
            // centre at 0.5 (`tests/board.rs` measures it on a print).
            corners: d.corners(),
            margin: d.decision_margin(),
            hamming: d.hamming() as u32,
        })
        .collect();
    tags.sort_by_key(|t| t.id);
    // The same id twice is a reflection or a second print: neither can be trusted.
    let mut seen = std::collections::BTreeMap::new();
    for t in &tags {
        *seen.entry(t.id).or_insert(0) += 1;
    }
    tags.retain(|t| seen[&t.id] == 1);
    Ok(tags)
}
