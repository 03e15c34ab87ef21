//! ROS 2 bags (SQLite + CDR) in the RealSense SDK's layout, written here without the SDK:
//! compressed and raw image topics, a `.db3` file and a rosbag2 folder, and bad input refused
//! on one line without output. (The SDK-written file is `realsense_db3.rs`.)

mod support;

use std::path::Path;

use support::db3_writer::{Message, sdk_like_recording, string, write_db3};
use watchlearn_data::Episode;
use watchlearn_interop::{BagImportOptions, import_bag};

fn import(path: &Path, out: &Path) -> Result<watchlearn_interop::BagImportReport, String> {
    import_bag(path, out, &BagImportOptions::default(), &mut |_, _| {})
        .map(|(_, report)| report)
        .map_err(|e| e.to_string())
}

#[test]
fn compressed_and_raw_topics_import_to_the_recorded_frames() {
    let t = tempfile::tempdir().unwrap();
    for raw in [false, true] {
        let db3 = t.path().join(format!("rec-{raw}.db3"));
        let colors = sdk_like_recording(&db3, 5, raw);
        let out = t.path().join(format!("episode-{raw}"));
        let report = import(&db3, &out).unwrap();
        assert_eq!(report.format, "rosbag2 sqlite3");
        assert_eq!(report.frames_written, 5, "{report:?}");
        assert_eq!((report.color_dropped, report.depth_dropped), (0, 0));
        assert!((report.fps - 30.0).abs() < 0.01, "{report:?}");
        // Paired by the camera's frame times (metadata), not the writing times 0.5 ms apart.
        assert_eq!(report.max_pair_offset_ms, 0.0);
        assert!(report.depth_units_recorded);
        let episode = Episode::open(&out).unwrap();
        for (i, rgb) in colors.iter().enumerate() {
            assert_eq!(&episode.rgb("realsense", i).unwrap().into_raw(), rgb);
        }
        let depth = episode.depth_mm("realsense", 0).unwrap().into_raw();
        let valid = depth.iter().filter(|d| **d > 0).count();
        assert!(valid * 10 >= depth.len() * 8, "{valid} of {}", depth.len());
        assert!(
            depth
                .iter()
                .filter(|d| **d > 0)
                .all(|d| (690..=730).contains(d))
        );
    }
}

#[test]
fn a_rosbag2_folder_is_read_through_its_metadata() {
    let t = tempfile::tempdir().unwrap();
    let folder = t.path().join("rec");
    std::fs::create_dir(&folder).unwrap();
    sdk_like_recording(&folder.join("rec_0.db3"), 3, false);
    let metadata = |storage: &str| {
        format!(
            "rosbag2_bagfile_information:\n  version: 5\n  storage_identifier: {storage}\n  \
             relative_file_paths:\n    - rec_0.db3\n"
        )
    };
    std::fs::write(folder.join("metadata.yaml"), metadata("sqlite3")).unwrap();
    let report = import(&folder, &t.path().join("ep")).unwrap();
    assert_eq!(report.frames_written, 3);

    std::fs::write(folder.join("metadata.yaml"), metadata("mcap")).unwrap();
    let err = import(&folder, &t.path().join("ep2")).unwrap_err();
    assert!(
        err.contains("metadata.yaml: storage 'mcap' is not supported"),
        "{err}"
    );
    assert!(!t.path().join("ep2").exists());
}

#[test]
fn bad_ros2_bags_are_refused_on_one_line_without_output() {
    let t = tempfile::tempdir().unwrap();
    let good = t.path().join("good.db3");
    sdk_like_recording(&good, 3, false);
    let bytes = std::fs::read(&good).unwrap();

    // SQLite's header, then garbage pages.
    let garbage = t.path().join("garbage.db3");
    let mut g = bytes[..100].to_vec();
    g.extend(std::iter::repeat_n(0xa5, 4096));
    std::fs::write(&garbage, g).unwrap();
    // No colour stream at all.
    let no_color = t.path().join("no-color.db3");
    write_db3(
        &no_color,
        &[Message {
            topic: "/device_0/sensor_0/option/Depth_Units/value".into(),
            kind: "std_msgs/msg/String",
            time_ns: 0,
            payload: string("0.001000"),
        }],
    );
    // A depth units string that is not a number.
    let bad_units = t.path().join("bad-units.db3");
    std::fs::copy(&good, &bad_units).unwrap();
    rusqlite::Connection::open(&bad_units)
        .unwrap()
        .execute(
            "UPDATE messages SET data = ?1 WHERE topic_id = (SELECT id FROM topics WHERE name \
             LIKE '%Depth_Units/value')",
            [string("one millimetre")],
        )
        .unwrap();
    // Neither container.
    let neither = t.path().join("neither.db3");
    std::fs::write(&neither, b"not a recording at all").unwrap();

    for (path, expected) in [
        (&garbage, "not a readable ROS 2 bag"),
        (&no_color, "no colour stream"),
        (&bad_units, "depth units \"one millimetre\" is not a number"),
        (&neither, "neither a rosbag v1 file"),
    ] {
        let out = t.path().join("out");
        let err = import(path, &out).unwrap_err();
        assert!(!err.contains('\n'), "{err}");
        let name = path.file_name().unwrap().to_string_lossy();
        assert!(err.contains(&*name) && err.contains(expected), "{err}");
        assert!(!out.exists());
    }
}
