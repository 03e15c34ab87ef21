//! The episode format: round trip, atomicity, and errors that name the file.

use std::collections::BTreeMap;
use std::path::Path;

use image::{GrayImage, ImageBuffer, Luma, RgbImage};
use watchlearn_data::{
    CameraMeta, Episode, EpisodeMeta, EpisodeWriter, FORMAT_NAME, FORMAT_VERSION, FrameRecord,
    PoseRecord, list_episodes, remove_partial_episodes,
};
use watchlearn_geometry::CameraIntrinsics;

fn meta() -> EpisodeMeta {
    EpisodeMeta {
        format: FORMAT_NAME.into(),
        version: FORMAT_VERSION,
        task: "place".into(),
        embodiment: "human".into(),
        source: "human".into(),
        seed: Some(7),
        fps: 20.0,
        frame_count: 0,
        success: Some(true),
        cameras: vec![CameraMeta {
            name: "side".into(),
            intrinsics: CameraIntrinsics::d435_square(8),
            camera_to_world: PoseRecord {
                pos: [0.5, -0.8, 0.4],
                quat_xyzw: [0.0, 0.0, 0.0, 1.0],
            },
            depth_scale_m: 0.001,
            jitter: None,
            has_labels: true,
            calibration: None,
            true_camera_to_world: None,
        }],
        keypoint_names: vec!["wrist".into(), "thumb_tip".into(), "index_tip".into()],
        action_names: vec!["dx".into(), "dy".into(), "dz".into()],
        labels: BTreeMap::from([(0, "background".into())]),
        units: EpisodeMeta::standard_units(),
        config: serde_json::json!({"place": {"offset_cm": 0.0}}),
        created_by: "test".into(),
    }
}

fn write(dir: &Path, frames: usize) -> std::path::PathBuf {
    let mut w = EpisodeWriter::create(dir).unwrap();
    for i in 0..frames {
        let rgb = RgbImage::from_fn(8, 8, |x, y| image::Rgb([x as u8, y as u8, i as u8]));
        let depth =
            ImageBuffer::<Luma<u16>, Vec<u16>>::from_fn(8, 8, |x, _| Luma([500 + x as u16 * 300]));
        let labels = GrayImage::from_fn(8, 8, |x, _| Luma([(x % 3) as u8]));
        w.write_images("side", &rgb, &depth, Some(&labels)).unwrap();
        w.push_frame(FrameRecord {
            time_s: i as f64 / 20.0,
            action: Some(vec![0.01, 0.0, -0.01]),
            ..Default::default()
        })
        .unwrap();
    }
    w.finish(meta()).unwrap()
}

#[test]
fn written_episode_reads_back_identically() {
    let root = tempfile::tempdir().unwrap();
    let dir = write(&root.path().join("ep0"), 3);
    let ep = Episode::open(&dir).unwrap();
    assert_eq!(ep.len(), 3);
    assert_eq!(ep.meta.frame_count, 3);
    assert_eq!(ep.frames[2].index, 2);
    assert_eq!(ep.frames[1].action, Some(vec![0.01, 0.0, -0.01]));
    assert_eq!(ep.rgb("side", 2).unwrap().get_pixel(3, 5).0, [3, 5, 2]);
    assert_eq!(ep.depth_mm("side", 1).unwrap().get_pixel(7, 0).0, [2600]);
    assert_eq!(ep.labels("side", 0).unwrap().get_pixel(4, 0).0, [1]);
    assert_eq!(list_episodes(root.path()).unwrap(), vec![dir]);
}

#[test]
fn an_unfinished_episode_leaves_nothing_behind() {
    let root = tempfile::tempdir().unwrap();
    {
        let mut w = EpisodeWriter::create(&root.path().join("ep0")).unwrap();
        w.push_frame(FrameRecord::default()).unwrap();
        // dropped without finish, as on an error
    }
    assert!(list_episodes(root.path()).unwrap().is_empty());
    assert_eq!(std::fs::read_dir(root.path()).unwrap().count(), 0);
    // A killed writer leaves its hidden directory: never listed, and removable.
    std::fs::create_dir(root.path().join(".partial-ep1-123")).unwrap();
    std::fs::write(root.path().join(".partial-ep1-123/meta.json"), "{}").unwrap();
    assert!(list_episodes(root.path()).unwrap().is_empty());
    assert_eq!(remove_partial_episodes(root.path()).unwrap(), 1);
}

#[test]
fn errors_name_the_file_and_the_problem() {
    let root = tempfile::tempdir().unwrap();
    let dir = write(&root.path().join("ep0"), 2);
    assert!(
        EpisodeWriter::create(&dir)
            .unwrap_err()
            .to_string()
            .ends_with("ep0: already exists; remove it or choose another --out")
    );
    let frames = dir.join("frames.jsonl");
    let text = std::fs::read_to_string(&frames).unwrap();
    std::fs::write(&frames, text.replacen("\"time_s\"", "\"time\"", 2)).unwrap();
    let err = Episode::open(&dir).unwrap_err().to_string();
    assert!(
        err.contains("frames.jsonl: line 1: unknown field `time`"),
        "{err}"
    );
    std::fs::write(&frames, text).unwrap();
    std::fs::remove_file(dir.join("side/rgb/000001.png")).unwrap();
    let err = Episode::open(&dir).unwrap_err().to_string();
    assert!(err.ends_with("side/rgb/000001.png: missing"), "{err}");
    std::fs::write(dir.join("side/rgb/000001.png"), b"not a png").unwrap();
    let ep = Episode::open(&dir).unwrap();
    let err = ep.rgb("side", 1).unwrap_err().to_string();
    assert!(err.contains("000001.png: "), "{err}");
    assert!(
        ep.rgb("top", 0)
            .unwrap_err()
            .to_string()
            .ends_with("no camera 'top' (has: side)")
    );
    let missing = Episode::open(&root.path().join("nope"))
        .unwrap_err()
        .to_string();
    assert!(missing.contains("nope/meta.json: "), "{missing}");
}
