//! The board as printed is what the detector reads: every tag36h11 code drawn from our table
//! decodes as its own id, and the corners land on the print's edges in our pixel convention.

use watchlearn_calibrate::board::{Board, BoardLayout, print};
use watchlearn_calibrate::{DEFAULT_BOARD, DetectOptions, detect_tags};

/// The print on a white page (AprilTag needs white around a tag's black square), as RGB.
fn page(board: &Board, px_per_m: f64, margin: u32) -> (Vec<u8>, usize, usize) {
    let sheet = print(board, px_per_m);
    let (w, h) = (sheet.width() + 2 * margin, sheet.height() + 2 * margin);
    let mut rgb = vec![255u8; (w * h * 3) as usize];
    for (x, y, p) in sheet.enumerate_pixels() {
        let i = (((y + margin) * w + x + margin) * 3) as usize;
        rgb[i..i + 3].fill(p[0]);
    }
    (rgb, w as usize, h as usize)
}

#[test]
fn every_code_in_the_table_decodes_as_its_own_id() {
    // 587 codes: a 24 × 24 board and the 11 left on a second one, 4 px per cell.
    for (first_id, rows, cols) in [(0, 24, 24), (576, 1, 11)] {
        let board = Board {
            layout: BoardLayout {
                rows,
                cols,
                tag_size_m: 0.032,
                pitch_m: 0.040,
                first_id,
            },
            ..DEFAULT_BOARD
        };
        board.validate().unwrap();
        let (rgb, w, h) = page(&board, 1000.0, 20);
        let tags = detect_tags(&rgb, w, h, &DetectOptions::default()).unwrap();
        let ids: Vec<u32> = tags.iter().map(|t| t.id).collect();
        let expected: Vec<u32> = board.ids().collect();
        assert_eq!(ids, expected, "ids {first_id}..");
        assert!(
            tags.iter().all(|t| t.hamming == 0),
            "a code needed correcting"
        );
    }
}

#[test]
fn corners_are_the_black_squares_outer_corners_in_the_boards_order() {
    // 2 px per mm: tag 0's square spans print pixels [14, 126) in x; its corners are the
    // pixel edges 14 and 126 (pixel centres at +0.5).
    let (ppm, margin) = (2000.0, 40.0);
    let (rgb, w, h) = page(&DEFAULT_BOARD, ppm, margin as u32);
    let tags = detect_tags(&rgb, w, h, &DetectOptions::default()).unwrap();
    assert_eq!(tags.len(), 12);
    let [sw, sh] = DEFAULT_BOARD.sheet_size_m();
    let mut worst: f64 = 0.0;
    let mut mean = [0.0f64; 2];
    for tag in &tags {
        let corners = DEFAULT_BOARD.tag_corners(tag.id).unwrap();
        for (board_point, [u, v]) in corners.iter().zip(tag.corners) {
            let (eu, ev) = (
                (board_point.x + sw / 2.0) * ppm + margin,
                (sh / 2.0 - board_point.y) * ppm + margin,
            );
            worst = worst.max((u - eu).abs()).max((v - ev).abs());
            mean[0] += (u - eu) / 48.0;
            mean[1] += (v - ev) / 48.0;
        }
    }
    // A corner in the wrong order would be off by a tag (112 px), a pixel convention apart
    // by 0.5 px on average; the detector's edge fit on a hard-edged print is within ~0.2.
    assert!(
        worst < 0.3,
        "corners off the print's edges by up to {worst:.3} px"
    );
    assert!(
        mean.iter().all(|m| m.abs() < 0.15),
        "mean offset {mean:?} px"
    );
}

#[test]
fn a_wrong_image_size_is_one_line() {
    let e = detect_tags(&[0u8; 10], 4, 4, &DetectOptions::default()).unwrap_err();
    assert_eq!(e.to_string(), "10 bytes for a 4×4 RGB image (expected 48)");
}
