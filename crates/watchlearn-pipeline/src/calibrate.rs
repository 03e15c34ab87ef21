//! `watchlearn calibrate`: the calibration board as a file to print; how a board fix is
//! recorded in an episode.

use std::path::Path;

use anyhow::Context;

/// The board of `board_file` (default the shipped one) as a PNG at `dpi`; returns a one-line
/// account with the sizes to check on the print.
pub fn print_command(board_file: Option<&Path>, out: &Path, dpi: f64) -> anyhow::Result<String> {
    anyhow::ensure!(
        (72.0..=1200.0).contains(&dpi),
        "--dpi {dpi}: must be in [72, 1200]"
    );
    let board = match board_file {
        Some(path) => watchlearn_calibrate::read_board(path).map_err(anyhow::Error::msg)?,
        None => watchlearn_calibrate::DEFAULT_BOARD,
    };
    let px_per_m = dpi / 0.0254;
    let picture = watchlearn_calibrate::board::print(&board, px_per_m);
    crate::io::write_atomically(out, |temp| {
        picture
            .save_with_format(temp, image::ImageFormat::Png)
            .with_context(|| format!("cannot write {}", out.display()))
    })?;
    let [w, h] = board.sheet_size_m();
    let l = &board.layout;
    Ok(format!(
        "{}: {} × {} tag36h11 tags (ids {}..{}), {}×{} px at {dpi} dpi: print at 100 % and \
         check the sheet is {:.0} × {:.0} mm and a tag's black square {:.1} mm; lay it at \
         ({:.3}, {:.3}, {:.3}) m, turned {}° about z",
        out.display(),
        l.cols,
        l.rows,
        l.first_id,
        l.first_id + l.rows * l.cols - 1,
        picture.width(),
        picture.height(),
        w * 1000.0,
        h * 1000.0,
        l.tag_size_m * 1000.0,
        board.placement.position_m[0],
        board.placement.position_m[1],
        board.placement.position_m[2],
        board.placement.yaw_deg
    ))
}

/// What an episode's camera records of a pose found from `board` (`cameras[].calibration`).
pub(crate) fn calibration_record(
    board: &watchlearn_calibrate::Board,
    fix: &watchlearn_calibrate::CameraFix,
) -> watchlearn_data::CalibrationRecord {
    watchlearn_data::CalibrationRecord {
        board: serde_json::to_value(board).expect("a board is plain numbers"),
        tags: fix.tags.clone(),
        frames: fix.frames,
        frames_with_board: fix.frames_with_board,
        rms_px: fix.rms_px,
    }
}
