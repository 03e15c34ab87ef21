//! A ROS 2 bag written by the RealSense SDK itself (pyrealsense2's software device and
//! `rs.recorder`, `scripts/reference/realsense_db3.py`) imports: the colour frames are the ones
//! recorded, the depth registered to colour agrees with the SDK's own `rs.align` on the same
//! file, and `data check` passes. Needs the SDK in the repository's `.venv`
//! (`scripts/setup-realsense`); without it the test fails unless WATCHLEARN_SKIP_REALSENSE=1.

use std::path::{Path, PathBuf};
use std::process::Command;

use watchlearn_data::Episode;
use watchlearn_interop::{BagImportOptions, import_bag};

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// The venv's Python if it has pyrealsense2.
fn sdk_python() -> Option<PathBuf> {
    let python = repo().join(".venv/bin/python");
    let ok = Command::new(&python)
        .args(["-c", "import pyrealsense2"])
        .output()
        .is_ok_and(|o| o.status.success());
    ok.then_some(python)
}

#[derive(serde::Deserialize)]
struct Reference {
    frames: usize,
    played_frame_numbers: Vec<usize>,
    width: usize,
    height: usize,
    depth_units: f64,
}

#[test]
fn an_sdk_written_db3_imports_with_the_sdks_colour_and_registered_depth() {
    if std::env::var("WATCHLEARN_SKIP_REALSENSE").as_deref() == Ok("1") {
        eprintln!("SKIPPED the RealSense SDK check: WATCHLEARN_SKIP_REALSENSE=1");
        return;
    }
    let Some(python) = sdk_python() else {
        panic!(
            "pyrealsense2 is not in .venv: run scripts/setup-realsense, or set \
             WATCHLEARN_SKIP_REALSENSE=1 to skip this one check on purpose"
        );
    };
    let t = tempfile::tempdir().unwrap();
    let sdk = t.path().join("sdk");
    let output = Command::new(&python)
        .arg(repo().join("scripts/reference/realsense_db3.py"))
        .arg(&sdk)
        // Small, but with pixels no coarser than a 640×480 camera's a few times over: rs.align
        // lets the nearer of two overlapping depth pixels win, which shifts a slope by up to a
        // pixel towards the camera (watchlearn takes the pixel under the footprint's centre).
        .args(["--frames", "8", "--width", "128", "--height", "96"])
        .output()
        .unwrap();
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    let reference: Reference =
        serde_json::from_str(&std::fs::read_to_string(sdk.join("reference.json")).unwrap())
            .unwrap();
    let (w, h, n) = (reference.width, reference.height, reference.frames);
    let played = &reference.played_frame_numbers;
    // The pipeline's syncer may leave a frameset out; most must come back.
    assert!(
        played.len() * 2 >= n,
        "the SDK played back only frames {played:?} of {n}"
    );
    let recorded = std::fs::read(sdk.join("recorded_color.bin")).unwrap();
    let aligned: Vec<u16> = std::fs::read(sdk.join("aligned_depth.bin"))
        .unwrap()
        .chunks_exact(2)
        .map(|b| u16::from_le_bytes([b[0], b[1]]))
        .collect();
    assert_eq!(
        (recorded.len(), aligned.len()),
        (n * h * w * 3, played.len() * h * w)
    );

    let (dir, report) = import_bag(
        &sdk.join("recording.db3"),
        &t.path().join("episode"),
        &BagImportOptions::default(),
        &mut |_, _| {},
    )
    .unwrap();
    assert_eq!(report.format, "rosbag2 sqlite3");
    assert_eq!(report.frames_written, n, "{report:?}");
    assert_eq!((report.color_dropped, report.depth_dropped), (0, 0));
    assert!(report.depth_units_recorded);
    assert!((report.depth_units_m - reference.depth_units).abs() < 1e-9);
    assert!((report.fps - 30.0).abs() < 0.1, "{report:?}");
    let episode = Episode::open(&dir).unwrap();

    let (mut compared, mut sdk_valid, mut covered) = (0usize, 0usize, 0usize);
    let mut differences_mm = Vec::new();
    let mut signed_sum = 0.0;
    for frame in 0..n {
        let rgb = episode.rgb("realsense", frame).unwrap().into_raw();
        let expected = &recorded[frame * h * w * 3..(frame + 1) * h * w * 3];
        assert!(
            rgb == expected,
            "frame {frame}: colour differs from the recorded frame"
        );
    }
    // The SDK numbers frames as the recorder got them (0, 1, …), as the episode's frames are.
    for (k, &frame) in played.iter().enumerate() {
        let ours = episode.depth_mm("realsense", frame).unwrap().into_raw();
        for (i, &theirs) in aligned[k * h * w..(k + 1) * h * w].iter().enumerate() {
            if theirs == 0 {
                continue;
            }
            sdk_valid += 1;
            let theirs_mm = f64::from(theirs) * reference.depth_units * 1000.0;
            if ours[i] > 0 {
                covered += 1;
                compared += 1;
                differences_mm.push((f64::from(ours[i]) - theirs_mm).abs());
                signed_sum += f64::from(ours[i]) - theirs_mm;
            }
        }
    }
    differences_mm.sort_by(f64::total_cmp);
    let median = differences_mm[differences_mm.len() / 2];
    let coverage = covered as f64 / sdk_valid as f64;
    eprintln!(
        "registered depth vs rs.align: {compared} pixels, median |difference| {median:.2} mm, \
         p95 {:.2} mm, mean signed {:+.2} mm; {:.1} % of the SDK's valid pixels covered",
        differences_mm[differences_mm.len() * 95 / 100],
        signed_sum / compared as f64,
        100.0 * coverage
    );
    assert!(median <= 2.0, "median |difference| {median} mm");
    assert!(coverage >= 0.9, "coverage {coverage}");

    let check = watchlearn_data::check::check_episode(&dir);
    assert!(
        check
            .findings
            .iter()
            .all(|f| f.severity != watchlearn_data::check::Severity::Error),
        "{:?}",
        check.findings
    );
}
