//! The robot-overlay translator end to end with the shipped modules (keypoints-small-64,
//! segment-small-64, segment-plate-128) at 64²: simulated human demonstrations become the
//! robot's frames, scored against the robot's own frames of the same states; the segmenters
//! against unseen scenes; an imported recording with a camera pose
//! and a clean plate from its first frames goes the same way; what the overlay cannot work
//! without (a clean plate, a camera pose, a segmenter) fails on one line with nothing written.

mod common;

use std::path::{Path, PathBuf};

use common::{copy_dir, ok, record_demos, s, stderr_line, watchlearn};
use watchlearn_data::Episode;

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn quick_profile() -> PathBuf {
    repo().join("config/profiles/quick.toml")
}

fn model(name: &str) -> PathBuf {
    repo().join("models").join(name)
}

fn track(episode: &Path, camera: &str) {
    ok(&watchlearn(&[
        "-q",
        "--threads",
        "1",
        "--config",
        s(&quick_profile()),
        "keypoints",
        "track",
        s(episode),
        "--model",
        s(&model("keypoints-small-64")),
        "--camera",
        camera,
    ]));
}

fn overlay(episodes: &Path, extra: &[&str]) -> std::process::Output {
    overlay_with(episodes, &model("segment-small-64"), extra)
}

fn overlay_with(episodes: &Path, segmenter: &Path, extra: &[&str]) -> std::process::Output {
    let profile = quick_profile();
    let mut args = vec![
        "-q",
        "--threads",
        "1",
        "--config",
        s(&profile),
        "translate",
        "apply",
        s(episodes),
        "--method",
        "overlay",
        "--segmenter",
        s(segmenter),
    ];
    args.extend_from_slice(extra);
    watchlearn(&args)
}

#[derive(serde::Deserialize)]
struct Score {
    camera: String,
    frames: usize,
    ssim: f64,
}

#[test]
fn a_persons_demonstrations_become_the_robots_and_score_close_to_its_own_frames() {
    let root = tempfile::tempdir().unwrap();
    let demos = root.path().join("demos");
    record_demos(
        &demos,
        "place",
        "human",
        2,
        64,
        &["--robot-truth", "--camera-jitter", "--seed", "21"],
    );
    for episode in watchlearn_data::list_episodes(&demos).unwrap() {
        track(&episode, "side");
    }
    // The colour segmenter at the frames' 64², then the one that sees the clean plate (its
    // 128² network, frames resized in and the masks back): both overlays score alike.
    for segmenter in ["segment-small-64", "segment-plate-128"] {
        let said = ok(&overlay_with(&demos, &model(segmenter), &[]));
        assert!(said.contains("overlaid"), "{said}");
        let scores: Vec<Score> = serde_json::from_str(&ok(&watchlearn(&[
            "translate",
            "score",
            s(&demos),
            "--json",
        ])))
        .unwrap();
        assert_eq!(scores.len(), 2);
        for score in &scores {
            assert!(
                score.frames > 50,
                "{segmenter} {}: {} frames",
                score.camera,
                score.frames
            );
            // Seen at 64² on 20 demonstrations: SSIM 0.926 (front), 0.950 (side); CycleGAN's
            // shipped translator on the same frames 0.62 / 0.75. Here (2 demonstrations): 0.897
            // / 0.938 with the colour segmenter, 0.895 / 0.941 with the plate one.
            assert!(
                score.ssim > 0.88,
                "{segmenter} {}: SSIM {:.3}",
                score.camera,
                score.ssim
            );
        }
    }
    // The translated frames, the paired truth and the plates are a valid episode's streams.
    let check = ok(&watchlearn(&["data", "check", s(&demos)]));
    assert!(check.contains("0 error(s)"), "{check}");
    let episode = Episode::open(&watchlearn_data::list_episodes(&demos).unwrap()[0]).unwrap();
    let info: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(episode.dir.join("front/translated/translated.json")).unwrap(),
    )
    .unwrap();
    assert_eq!(info["method"], "overlay");
    // IK seeded from the previous frame: no configuration flips.
    assert!(
        info["largest_joint_step_rad"].as_f64().unwrap() < 0.3,
        "{info}"
    );
}

#[test]
fn a_640x480_recording_is_overlaid_by_the_64_px_segmenter_at_its_learnt_scale() {
    // A RealSense's own frame shape: the square segmenter sees each frame resized by the
    // ratio of focal lengths (85×64, padded to 96×64), not stretched to 64².
    let root = tempfile::tempdir().unwrap();
    let cfg = root.path().join("cameras.toml");
    std::fs::write(&cfg, "[cameras]\nviews = [\"side\"]\nwidth = 640\n").unwrap();
    let demos = root.path().join("demos");
    record_demos(
        &demos,
        "place",
        "human",
        1,
        480,
        &["--robot-truth", "--seed", "21", "--config", s(&cfg)],
    );
    let episode = watchlearn_data::list_episodes(&demos).unwrap().remove(0);
    track(&episode, "side");
    let said = ok(&overlay(&demos, &[]));
    assert!(said.contains("overlaid"), "{said}");
    let scores: Vec<Score> = serde_json::from_str(&ok(&watchlearn(&[
        "translate",
        "score",
        s(&demos),
        "--json",
    ])))
    .unwrap();
    let side = &scores[0];
    eprintln!(
        "640×480 side: {} frames, SSIM {:.3}",
        side.frames, side.ssim
    );
    assert_eq!(side.camera, "side");
    // At 64² the same seed's side camera scores 0.94 (the test above).
    assert!(side.ssim > 0.85, "SSIM {:.3}", side.ssim);
}

#[test]
fn without_a_clean_plate_a_camera_pose_or_a_segmenter_nothing_is_written() {
    let root = tempfile::tempdir().unwrap();
    let demos = root.path().join("demos");
    record_demos(&demos, "place", "human", 1, 64, &["--seed", "22"]);
    let episode = watchlearn_data::list_episodes(&demos).unwrap()[0].clone();
    track(&episode, "side");

    // No clean plate in one camera: refused before any camera is translated.
    let no_plate = root.path().join("no-plate");
    copy_dir(&demos, &no_plate);
    let ep = no_plate.join(episode.file_name().unwrap());
    std::fs::remove_dir_all(ep.join("side/clean_plate")).unwrap();
    let out = overlay(&no_plate, &[]);
    assert!(!out.status.success());
    let line = stderr_line(&out);
    assert!(
        line.contains("side/clean_plate") && line.contains("no clean plate"),
        "{line}"
    );
    assert!(!ep.join("front/translated").exists() && !ep.join("side/translated").exists());

    // No keypoint track.
    let untracked = root.path().join("untracked");
    copy_dir(&demos, &untracked);
    let ep = untracked.join(episode.file_name().unwrap());
    std::fs::remove_file(ep.join("keypoints_side.jsonl")).unwrap();
    let line = stderr_line(&overlay(&untracked, &[]));
    assert!(line.contains("no keypoint track"), "{line}");

    // No segmenter run where one is named; none named at all.
    let line = stderr_line(&watchlearn(&[
        "translate",
        "apply",
        s(&demos),
        "--method",
        "overlay",
        "--segmenter",
        s(&root.path().join("nothing")),
    ]));
    assert!(line.contains("nothing"), "{line}");
    let out = watchlearn(&["translate", "apply", s(&demos), "--method", "overlay"]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--segmenter"));

    // Scoring needs paired robot frames.
    let line = stderr_line(&watchlearn(&["translate", "score", s(&demos)]));
    assert!(line.contains("robot_truth"), "{line}");
}

/// The front camera of a simulated episode as an image folder a real camera would have left:
/// `plate_frames` copies of the clean plate first, then the demonstration.
fn as_folder(episode: &Episode, plate_frames: usize, dir: &Path) {
    std::fs::create_dir_all(dir.join("rgb")).unwrap();
    std::fs::create_dir_all(dir.join("depth")).unwrap();
    let (plate_rgb, plate_depth) = episode.clean_plate("front").unwrap().unwrap();
    let mut n = 0;
    let mut put = |rgb: &image::RgbImage,
                   depth: &image::ImageBuffer<image::Luma<u16>, Vec<u16>>| {
        rgb.save(dir.join(format!("rgb/{n:05}.png"))).unwrap();
        depth.save(dir.join(format!("depth/{n:05}.png"))).unwrap();
        n += 1;
    };
    for _ in 0..plate_frames {
        put(&plate_rgb, &plate_depth);
    }
    for t in 0..episode.len() {
        put(
            &episode.rgb("front", t).unwrap(),
            &episode.depth_mm("front", t).unwrap(),
        );
    }
    let k = episode.meta.camera("front").unwrap().intrinsics;
    let intrinsics = serde_json::json!({
        "fx": k.fx, "fy": k.fy, "cx": k.cx - 0.5, "cy": k.cy - 0.5,
        "width": k.width, "height": k.height, "depth_scale": 0.001,
    });
    std::fs::write(dir.join("intrinsics.json"), intrinsics.to_string()).unwrap();
}

#[test]
fn a_recording_with_a_camera_pose_and_its_first_frames_as_the_plate_is_overlaid() {
    let root = tempfile::tempdir().unwrap();
    let r = root.path();
    let demos = r.join("demos");
    record_demos(&demos, "place", "human", 1, 64, &["--seed", "23"]);
    let episode = Episode::open(&watchlearn_data::list_episodes(&demos).unwrap()[0]).unwrap();
    as_folder(&episode, 3, &r.join("folder"));
    let pose = r.join("pose.json");
    std::fs::write(
        &pose,
        serde_json::to_string(&episode.meta.camera("front").unwrap().camera_to_world).unwrap(),
    )
    .unwrap();
    let folder = r.join("folder");
    let import = |out: &Path, extra: &[&str]| {
        let mut args = vec![
            "-q",
            "import",
            "folder",
            s(&folder),
            "--out",
            s(out),
            "--task",
            "place",
            "--camera",
            "front",
            "--fps",
            "20",
        ];
        args.extend_from_slice(extra);
        watchlearn(&args)
    };
    let recorded = r.join("recorded/ep");
    let said = ok(&import(
        &recorded,
        &["--camera-pose", s(&pose), "--clean-plate-frames", "3"],
    ));
    assert!(
        said.contains("clean plate from the first 3 frames"),
        "{said}"
    );
    let imported = Episode::open(&recorded).unwrap();
    assert_eq!(imported.len(), episode.len());
    let (plate, _) = imported.clean_plate("front").unwrap().unwrap();
    assert_eq!(plate, episode.clean_plate("front").unwrap().unwrap().0);
    assert_eq!(
        imported.rgb("front", 0).unwrap(),
        episode.rgb("front", 0).unwrap()
    );
    // No staging folder is left beside it.
    assert_eq!(std::fs::read_dir(r.join("recorded")).unwrap().count(), 1);
    track(&recorded, "front");
    ok(&overlay(&recorded, &[]));
    assert_eq!(
        std::fs::read_dir(recorded.join("front/translated"))
            .unwrap()
            .count(),
        episode.len() + 1
    );

    // Imported without a camera pose: the overlay cannot place the robot.
    let unposed = r.join("unposed");
    ok(&import(&unposed, &["--clean-plate-frames", "3"]));
    track(&unposed, "front");
    let out = overlay(&unposed, &[]);
    let line = stderr_line(&out);
    assert!(line.contains("--camera-pose"), "{line}");
    assert!(!unposed.join("front/translated").exists());
    // More plate frames than the recording has: refused, nothing left.
    let line = stderr_line(&import(
        &r.join("too-many"),
        &["--clean-plate-frames", "1000"],
    ));
    assert!(line.contains("--clean-plate-frames 1000"), "{line}");
    assert!(!r.join("too-many").exists());
}

/// `segment eval --model MODEL --data DATA EXTRA…`: what it printed, and the IoU in it.
fn segment_eval(model: &Path, data: &Path, extra: &[&str]) -> (String, f64) {
    let mut args = vec!["segment", "eval", "--model", s(model), "--data", s(data)];
    args.extend_from_slice(extra);
    let said = ok(&watchlearn(&args));
    let iou = said
        .split_whitespace()
        .nth(2)
        .and_then(|v| v.parse().ok())
        .unwrap_or_else(|| panic!("{said}"));
    (said, iou)
}

#[test]
fn the_segmenter_trains_resumes_and_the_shipped_one_finds_the_person_in_unseen_scenes() {
    let root = tempfile::tempdir().unwrap();
    let r = root.path();
    let images = |out: &Path, seed: &str, count: &str| {
        ok(&watchlearn(&[
            "-q",
            "--seed",
            seed,
            "sim",
            "images",
            "--task",
            "place",
            "--count",
            count,
            "--size",
            "64",
            "--variety",
            "--camera-jitter",
            "--out",
            s(out),
        ]))
    };
    images(&r.join("train"), "31", "12");
    images(&r.join("unseen"), "9300", "15");
    let config = r.join("tiny.toml");
    std::fs::write(
        &config,
        "[segment.model]\nbackbone = \"small\"\n[segment.train]\nepochs = 1\nbatch_size = 8\n",
    )
    .unwrap();
    let (data, out, init) = (r.join("train"), r.join("seg"), model("keypoints-small-64"));
    let train = |extra: &[&str]| {
        let mut args = vec![
            "-q",
            "--threads",
            "1",
            "--config",
            s(&config),
            "segment",
            "train",
            "--data",
            s(&data),
            "--out",
            s(&out),
            "--init-model",
            s(&init),
        ];
        args.extend_from_slice(extra);
        watchlearn(&args)
    };
    let said = ok(&train(&[]));
    assert!(said.contains("trained 1 epochs"), "{said}");
    let line = stderr_line(&train(&[]));
    assert!(line.contains("--resume"), "{line}");
    let said = ok(&train(&["--resume", "--epochs", "2"]));
    assert!(said.contains("trained 1 epochs (2 to 2)"), "{said}");
    let metrics = std::fs::read_to_string(r.join("seg/metrics.csv")).unwrap();
    assert_eq!(metrics.lines().count(), 3, "{metrics}");

    // The shipped segmenter on scenes (backgrounds, colours, distractors, camera poses) it
    // never saw. Seen: IoU 0.80 over 200 such images per task.
    let (said, iou) = segment_eval(&model("segment-small-64"), &r.join("unseen"), &[]);
    assert!(iou > 0.7, "{said}");
    // The same images with their masks as a COCO file, as a labelling tool writes them for a
    // real recording: half run-length encoded as pycocotools compresses them, half as plain
    // counts. The masks decode to the label images' person pixels exactly: the same IoU.
    use watchlearn_data::coco_mask::{
        CocoRle, CocoSegmentation, RleCounts, compress_counts, mask_counts,
    };
    let unseen = watchlearn_data::read_labelled_images(&r.join("unseen")).unwrap();
    let mut coco = watchlearn_data::CocoKeypoints {
        images: Vec::new(),
        annotations: Vec::new(),
        categories: vec![watchlearn_data::coco::CocoCategory {
            id: 1,
            name: "person".into(),
            supercategory: String::new(),
            keypoints: Vec::new(),
            skeleton: Vec::new(),
        }],
    };
    for (i, item) in unseen.iter().enumerate() {
        let labels = image::open(item.mask.as_ref().unwrap()).unwrap().to_luma8();
        let (w, h) = labels.dimensions();
        let mask: Vec<bool> = labels
            .as_raw()
            .iter()
            .map(|&l| u16::from(l) == watchlearn_sim::scene::labels::EFFECTOR)
            .collect();
        let counts = mask_counts(&mask, w, h);
        let id = i as u64 + 1;
        coco.images.push(watchlearn_data::coco::CocoImage {
            id,
            file_name: s(&item.rgb).to_string(),
            width: w,
            height: h,
        });
        coco.annotations
            .push(watchlearn_data::coco::CocoAnnotation {
                id,
                image_id: id,
                category_id: 1,
                keypoints: Vec::new(),
                num_keypoints: 0,
                bbox: Vec::new(),
                area: 0.0,
                iscrowd: 0,
                segmentation: Some(CocoSegmentation::Rle(CocoRle {
                    size: [h, w],
                    counts: if i % 2 == 0 {
                        RleCounts::Compressed(compress_counts(&counts))
                    } else {
                        RleCounts::Uncompressed(counts)
                    },
                })),
            });
    }
    let coco_file = r.join("unseen-masks.json");
    std::fs::write(&coco_file, serde_json::to_string(&coco).unwrap()).unwrap();
    let from_coco = ok(&watchlearn(&[
        "segment",
        "eval",
        "--model",
        s(&model("segment-small-64")),
        "--data",
        s(&coco_file),
    ]));
    assert_eq!(
        from_coco.split_whitespace().nth(2),
        said.split_whitespace().nth(2),
        "{from_coco} against {said}"
    );
    // Masks are what it learns from: images without them are refused on one line.
    let line = stderr_line(&watchlearn(&[
        "segment",
        "eval",
        "--model",
        s(&model("segment-small-64")),
        "--data",
        s(&r.join("nothing")),
    ]));
    assert!(line.contains("nothing"), "{line}");

    // Fine-tuning at twice the size starts from every weight of the shipped segmenter (it is
    // fully convolutional): at a learning rate too small to move the weights, its first test
    // IoU is the shipped network's run at 128², far above a new head's on the keypoint
    // backbone.
    let images = |out: &Path, seed: &str| {
        ok(&watchlearn(&[
            "-q",
            "--seed",
            seed,
            "sim",
            "images",
            "--task",
            "place",
            "--count",
            "6",
            "--size",
            "128",
            "--variety",
            "--camera-jitter",
            "--out",
            s(out),
        ]))
    };
    images(&r.join("train-128"), "32");
    images(&r.join("unseen-128"), "9301");
    // The shipped segmenter on 128² frames, segmented at its 64² and resized back (what the
    // overlay does with larger frames).
    let errors = r.join("worst.png");
    let (said, resized) = segment_eval(
        &model("segment-small-64"),
        &r.join("unseen-128"),
        &["--errors", s(&errors), "--worst", "3"],
    );
    // The 3 worst images, each beside its error map.
    let drawn = image::open(&errors).unwrap();
    assert_eq!((drawn.width(), drawn.height()), (256, 3 * 128));
    assert!(
        said.contains("128×128") && said.contains("segmented at 64×64"),
        "{said}"
    );
    assert!(resized > 0.6, "{said}");
    // The shipped 128² segmenter (the 64² one fine-tuned at 128²) on the same frames.
    let (said, native) = segment_eval(&model("segment-small-128"), &r.join("unseen-128"), &[]);
    // Seen: 0.897 against 0.802 resized (over 200 unseen scenes: 0.857 against 0.763).
    assert!(native > 0.8 && native > resized, "{said} against {resized}");
    let fine = r.join("fine.toml");
    std::fs::write(
        &fine,
        "[segment.model]\nbackbone = \"small\"\n[segment.train]\nepochs = 1\nbatch_size = 4\n\
         learning_rate = 1e-7\n",
    )
    .unwrap();
    let tune = |config: &Path, init: &Path, out: &Path| {
        watchlearn(&[
            "-q",
            "--threads",
            "1",
            "--config",
            s(config),
            "segment",
            "train",
            "--data",
            s(&r.join("train-128")),
            "--out",
            s(out),
            "--init-model",
            s(init),
        ])
    };
    let first_test_iou = |out: &Path| -> f64 {
        let metrics = std::fs::read_to_string(out.join("metrics.csv")).unwrap();
        let header: Vec<&str> = metrics.lines().next().unwrap().split(',').collect();
        let row: Vec<&str> = metrics.lines().nth(1).unwrap().split(',').collect();
        row[header.iter().position(|c| *c == "test_iou").unwrap()]
            .parse()
            .unwrap_or_else(|_| panic!("{metrics}"))
    };
    ok(&tune(&fine, &model("segment-small-64"), &r.join("seg-128")));
    ok(&tune(
        &fine,
        &model("keypoints-small-64"),
        &r.join("head-128"),
    ));
    let (tuned, new_head) = (
        first_test_iou(&r.join("seg-128")),
        first_test_iou(&r.join("head-128")),
    );
    // Seen: 0.51 against 0.07.
    assert!(
        tuned > 0.3 && tuned > new_head + 0.2,
        "{tuned} against {new_head}"
    );
    let (said, _) = segment_eval(&r.join("seg-128"), &r.join("unseen-128"), &[]);
    assert!(said.contains("BCE"), "{said}");
    // Another network cannot take its weights: refused on one line, nothing written.
    let other = r.join("other.toml");
    std::fs::write(
        &other,
        "[segment.model]\nbackbone = \"b0\"\n[segment.train]\nepochs = 1\n",
    )
    .unwrap();
    let line = stderr_line(&tune(&other, &model("segment-small-64"), &r.join("seg-b0")));
    assert!(
        line.contains("segment-small-64") && line.contains("B0"),
        "{line}"
    );
    assert!(!r.join("seg-b0/checkpoint.safetensors").exists());
}

#[test]
fn a_segmenter_that_sees_the_clean_plate_starts_from_the_colour_one_and_finds_more_of_the_person() {
    let root = tempfile::tempdir().unwrap();
    let r = root.path();
    let images = |out: &Path, seed: &str, size: &str, plates: bool| {
        let mut args = vec![
            "-q",
            "--seed",
            seed,
            "sim",
            "images",
            "--task",
            "place",
            "--count",
            "6",
            "--size",
            size,
            "--variety",
            "--camera-jitter",
            "--out",
            s(out),
        ];
        if plates {
            args.push("--clean-plates");
        }
        ok(&watchlearn(&args))
    };
    // Plates come from their own noise stream: the images are the same with or without them.
    images(&r.join("plated"), "33", "64", true);
    images(&r.join("plain"), "33", "64", false);
    for name in ["000002_front.png", "000004_side.png"] {
        assert_eq!(
            std::fs::read(r.join("plated/rgb").join(name)).unwrap(),
            std::fs::read(r.join("plain/rgb").join(name)).unwrap(),
            "{name}"
        );
        assert!(r.join("plated/plate").join(name).is_file());
        assert!(r.join("plated/plate_labels").join(name).is_file());
    }
    let config = |name: &str, plate: bool| {
        let path = r.join(name);
        std::fs::write(
            &path,
            format!(
                "[segment]\nclean_plate = {plate}\n[segment.model]\nbackbone = \"small\"\n\
                 [segment.train]\nepochs = 1\nbatch_size = 4\nlearning_rate = 1e-7\n"
            ),
        )
        .unwrap();
        path
    };
    let (with_plate, colour) = (config("plate.toml", true), config("colour.toml", false));
    let tune = |config: &Path, data: &Path, out: &Path, init: &Path| {
        watchlearn(&[
            "-q",
            "--threads",
            "1",
            "--config",
            s(config),
            "segment",
            "train",
            "--data",
            s(data),
            "--out",
            s(out),
            "--init-model",
            s(init),
        ])
    };
    let colour_module = model("segment-small-64");
    // Images without plates are refused on one line naming one, nothing written.
    let line = stderr_line(&tune(
        &with_plate,
        &r.join("plain"),
        &r.join("refused"),
        &colour_module,
    ));
    assert!(
        line.contains("no clean plate") && line.contains("plain/rgb/"),
        "{line}"
    );
    assert!(!r.join("refused").exists());
    // Its plate entry starts at zero and every other weight is the colour segmenter's: at a
    // learning rate too small to move them, its first test IoU is the colour one's.
    ok(&tune(
        &with_plate,
        &r.join("plated"),
        &r.join("seg-plate"),
        &colour_module,
    ));
    ok(&tune(
        &colour,
        &r.join("plated"),
        &r.join("seg-colour"),
        &colour_module,
    ));
    let first_test_iou = |out: &Path| -> f64 {
        let metrics = std::fs::read_to_string(out.join("metrics.csv")).unwrap();
        let row: Vec<&str> = metrics.lines().nth(1).unwrap().split(',').collect();
        row[4].parse().unwrap_or_else(|_| panic!("{metrics}"))
    };
    let (plate_iou, colour_iou) = (
        first_test_iou(&r.join("seg-plate")),
        first_test_iou(&r.join("seg-colour")),
    );
    // Seen: 0.745 against 0.743.
    assert!(
        colour_iou > 0.3 && (plate_iou - colour_iou).abs() < 0.01,
        "{plate_iou} against {colour_iou}"
    );
    // A colour segmenter cannot start from a plate one (its plate entry would be dropped).
    let line = stderr_line(&tune(
        &colour,
        &r.join("plated"),
        &r.join("seg-back"),
        &r.join("seg-plate"),
    ));
    assert!(line.contains("clean_plate"), "{line}");

    // The shipped plate segmenter against the shipped colour one on unseen 128² scenes.
    images(&r.join("unseen-128"), "9302", "128", true);
    let (_, plate) = segment_eval(&model("segment-plate-128"), &r.join("unseen-128"), &[]);
    let (_, colour) = segment_eval(&model("segment-small-128"), &r.join("unseen-128"), &[]);
    // Seen: 0.940 against 0.909 (over 200 unseen scenes per task: 0.918 / 0.907 against
    // 0.857 / 0.827).
    assert!(plate > 0.85 && plate > colour, "{plate} against {colour}");
    let line = stderr_line(&watchlearn(&[
        "segment",
        "eval",
        "--model",
        s(&model("segment-plate-128")),
        "--data",
        s(&r.join("plain")),
    ]));
    assert!(line.contains("no clean plate"), "{line}");
}
