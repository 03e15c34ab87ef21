//! The camera located from the board, as a user with a RealSense does it: print the board,
//! record it in the first frames, import; the pose lands in the episode without --camera-pose.

mod common;

use std::path::Path;

use common::{ok, s, stderr_line, watchlearn};
use watchlearn_data::Episode;
use watchlearn_sim::cameras::CameraJitter;
use watchlearn_sim::embodiment::Embodiment;
use watchlearn_sim::env::{CameraView, Env, EnvConfig};
use watchlearn_sim::task::TaskKind;

#[test]
fn the_printed_board_is_the_shipped_board_file_and_its_tags_read_back() {
    let root = tempfile::tempdir().unwrap();
    let png = root.path().join("board.png");
    let said = ok(&watchlearn(&["calibrate", "print", "--out", s(&png)]));
    assert!(
        said.contains("280 × 210 mm") && said.contains("56.0 mm"),
        "{said}"
    );
    let picture = image::open(&png).unwrap().to_rgb8();
    // 280 mm at 300 dpi.
    assert_eq!(picture.dimensions(), (3307, 2480));
    // The shipped file describes the board the binary prints by default.
    let shipped = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/boards/default.toml");
    let from_file = root.path().join("from-file.png");
    ok(&watchlearn(&[
        "calibrate",
        "print",
        "--board",
        s(&shipped),
        "--out",
        s(&from_file),
        "--dpi",
        "150",
    ]));
    let small = image::open(&from_file).unwrap().to_rgb8();
    let (w, h) = small.dimensions();
    // White page around it: the detector needs white beyond the outer tags' rings.
    let mut page = image::RgbImage::from_pixel(w + 40, h + 40, image::Rgb([255; 3]));
    image::imageops::overlay(&mut page, &small, 20, 20);
    let tags = watchlearn_calibrate::detect_tags(
        page.as_raw(),
        page.width() as usize,
        page.height() as usize,
        &Default::default(),
    )
    .unwrap();
    let ids: Vec<u32> = tags.iter().map(|t| t.id).collect();
    assert_eq!(ids, (0..12).collect::<Vec<_>>());
    let bad = watchlearn(&[
        "calibrate",
        "print",
        "--board",
        "no-such.toml",
        "--out",
        s(&png),
    ]);
    assert_eq!(
        stderr_line(&bad),
        "error: no-such.toml: cannot read the board file: No such file or directory (os error 2)"
    );
}

/// A 1280×720 recording of `frames` frames by a camera set up by eye: the first
/// `board_frames` show the board on the empty table, the rest the scene (a person's start).
fn record_folder(dir: &Path, seed: u64, board_frames: usize) -> nalgebra::Isometry3<f64> {
    let mut config = EnvConfig {
        task: TaskKind::Place,
        embodiment: Embodiment::Human,
        ..EnvConfig::default()
    };
    config.cameras.size = 720;
    config.cameras.width = 1280;
    config.cameras.calibration.width = 1280;
    config.cameras.calibration.height = 720;
    config.cameras.jitter = CameraJitter {
        enabled: true,
        ..CameraJitter::default()
    };
    let mut env = Env::new(config).unwrap();
    let obs = env.reset(seed);
    let side =
        |views: Vec<CameraView>| views.into_iter().find(|v| v.name.name() == "side").unwrap();
    let board = side(env.observe_calibration(&watchlearn_calibrate::DEFAULT_BOARD));
    let scene = side(obs.views);
    std::fs::create_dir_all(dir.join("rgb")).unwrap();
    std::fs::create_dir_all(dir.join("depth")).unwrap();
    for t in 0..board_frames + 3 {
        let view = if t < board_frames { &board } else { &scene };
        let (w, h) = (view.width as u32, view.height as u32);
        image::RgbImage::from_raw(w, h, view.rgb.clone())
            .unwrap()
            .save(dir.join(format!("rgb/{t:05}.png")))
            .unwrap();
        image::ImageBuffer::<image::Luma<u16>, _>::from_raw(w, h, view.depth_mm.clone())
            .unwrap()
            .save(dir.join(format!("depth/{t:05}.png")))
            .unwrap();
    }
    let k = watchlearn_sim::geometry::CameraIntrinsics::d435(1280, 720);
    let intrinsics = serde_json::json!({
        "fx": k.fx, "fy": k.fy, "cx": k.cx - 0.5, "cy": k.cy - 0.5,
        "width": k.width, "height": k.height, "depth_scale": 0.001,
    });
    std::fs::write(dir.join("intrinsics.json"), intrinsics.to_string()).unwrap();
    env.cameras()
        .iter()
        .find(|c| c.name.name() == "side")
        .unwrap()
        .camera
        .pose
        .0
}

#[test]
fn an_imported_recording_showing_the_board_gets_its_camera_pose_from_it() {
    let root = tempfile::tempdir().unwrap();
    let r = root.path();
    let truth = record_folder(&r.join("folder"), 31, 2);
    let out = r.join("episode");
    let said = ok(&watchlearn(&[
        "import",
        "folder",
        s(&r.join("folder")),
        "--out",
        s(&out),
        "--task",
        "place",
    ]));
    assert!(
        said.contains("camera located from the board (12 tags in 2 of"),
        "{said}"
    );
    let episode = Episode::open(&out).unwrap();
    let camera = &episode.meta.cameras[0];
    let (moved, turned) =
        watchlearn_calibrate::pose_error(&camera.camera_to_world.to_isometry(), &truth);
    eprintln!("imported: {:.2} mm, {:.3}°", moved * 1000.0, turned);
    assert!(moved <= 0.01 && turned <= 1.0, "{moved} m, {turned}°");
    let record = camera.calibration.as_ref().unwrap();
    assert_eq!(record.tags.len(), 12);
    assert!(record.rms_px < 1.0, "{}", record.rms_px);
}

#[test]
fn no_board_leaves_the_pose_unknown_unless_a_board_was_asked_for() {
    let root = tempfile::tempdir().unwrap();
    let r = root.path();
    record_folder(&r.join("folder"), 32, 0);
    let said = ok(&watchlearn(&[
        "import",
        "folder",
        s(&r.join("folder")),
        "--out",
        s(&r.join("a")),
    ]));
    assert!(
        said.contains("; camera pose unknown: no tag of the board"),
        "{said}"
    );
    assert!(
        Episode::open(&r.join("a")).unwrap().meta.cameras[0]
            .calibration
            .is_none()
    );
    // Asked for, the board must show: refused, nothing left behind.
    let shipped = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/boards/default.toml");
    let refused = watchlearn(&[
        "import",
        "folder",
        s(&r.join("folder")),
        "--out",
        s(&r.join("b")),
        "--board",
        s(&shipped),
    ]);
    let line = stderr_line(&refused);
    assert!(
        line.contains(
            "locating the camera from the board: no tag of the board (ids 0..12) in 3 frame(s)"
        ),
        "{line}"
    );
    assert!(!r.join("b").exists());
    // A board file that is not one: one line naming it.
    let broken = r.join("broken.toml");
    std::fs::write(&broken, "family = \"tag36h11\"\n[layout]\nrows = 3\n").unwrap();
    let refused = watchlearn(&[
        "import",
        "folder",
        s(&r.join("folder")),
        "--out",
        s(&r.join("c")),
        "--board",
        s(&broken),
    ]);
    let line = stderr_line(&refused);
    assert!(
        line.starts_with(&format!("error: {}: not a board file:", broken.display())),
        "{line}"
    );
    assert!(!r.join("c").exists());
}
