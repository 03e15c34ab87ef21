//! Image-folder import: frames reproduced, intrinsics converted, bad input refused on one line.

use std::path::Path;

use image::{GrayImage, ImageBuffer, Luma, RgbImage};
use watchlearn_data::Episode;
use watchlearn_interop::folder::{FolderImportOptions, import_folder};

fn rgb(i: u32) -> RgbImage {
    RgbImage::from_fn(12, 8, |x, y| {
        image::Rgb([(x * 20 + i) as u8, (y * 30) as u8, (i * 50) as u8])
    })
}

fn depth(i: u32) -> ImageBuffer<Luma<u16>, Vec<u16>> {
    ImageBuffer::from_fn(12, 8, |x, y| {
        Luma([if x == 0 {
            0
        } else {
            (5000 + x * 10 + y + i) as u16
        }])
    })
}

fn write_folder(dir: &Path, frames: u32, intrinsics: &str, yaml: bool) {
    std::fs::create_dir_all(dir.join("rgb")).unwrap();
    std::fs::create_dir_all(dir.join("depth")).unwrap();
    for i in 0..frames {
        rgb(i)
            .save(dir.join(format!("rgb/frame_{i:03}.png")))
            .unwrap();
        depth(i)
            .save(dir.join(format!("depth/frame_{i:03}.png")))
            .unwrap();
    }
    let name = if yaml {
        "intrinsics.yaml"
    } else {
        "intrinsics.json"
    };
    std::fs::write(dir.join(name), intrinsics).unwrap();
}

const YAML: &str =
    "fx: 10.5\nfy: 10.0\ncx: 5.5\ncy: 3.5\nwidth: 12\nheight: 8\ndepth_scale: 0.0001\n";

#[test]
fn a_folder_imports_with_its_frames_and_millimetre_depth() {
    let tmp = tempfile::tempdir().unwrap();
    let src = tmp.path().join("rec");
    write_folder(&src, 3, YAML, true);
    let opts = FolderImportOptions {
        fps: 30.0,
        ..FolderImportOptions::default()
    };
    let mut calls = 0;
    let dir = import_folder(&src, &tmp.path().join("ep"), &opts, &mut |_, _| calls += 1).unwrap();
    assert_eq!(calls, 3);
    let ep = Episode::open(&dir).unwrap();
    assert_eq!(ep.len(), 3);
    let k = ep.meta.cameras[0].intrinsics;
    assert_eq!((k.fx, k.fy, k.cx, k.cy), (10.5, 10.0, 6.0, 4.0));
    assert_eq!(ep.meta.fps, 30.0);
    for i in 0..3 {
        assert_eq!(ep.rgb("camera", i).unwrap(), rgb(i as u32));
        let mm = ep.depth_mm("camera", i).unwrap();
        let raw = depth(i as u32);
        for (m, r) in mm.pixels().zip(raw.pixels()) {
            assert_eq!(m[0], (f64::from(r[0]) * 0.1).round() as u16);
        }
        assert!((ep.frames[i].time_s - i as f64 / 30.0).abs() < 1e-12);
    }
}

/// Builds a (broken) recording folder.
type MakeFolder = dyn Fn(&Path);

#[test]
fn bad_folders_give_one_line_errors_naming_the_file_and_leave_nothing() {
    let tmp = tempfile::tempdir().unwrap();
    let cases: Vec<(&str, Box<MakeFolder>, &str)> = vec![
        (
            "missing-field",
            Box::new(|d: &Path| {
                write_folder(
                    d,
                    2,
                    r#"{"fx": 10, "cx": 5, "cy": 3, "width": 12, "height": 8, "depth_scale": 0.001}"#,
                    false,
                )
            }),
            "intrinsics.json: missing field `fy`",
        ),
        (
            "yaml-missing",
            Box::new(|d: &Path| {
                write_folder(
                    d,
                    2,
                    "fx: 10\nfy: 10\ncx: 5\ncy: 3\nwidth: 12\nheight: 8\n",
                    true,
                )
            }),
            "intrinsics.yaml: missing field `depth_scale`",
        ),
        (
            "eight-bit-depth",
            Box::new(|d: &Path| {
                write_folder(d, 2, YAML, true);
                GrayImage::new(12, 8)
                    .save(d.join("depth/frame_001.png"))
                    .unwrap();
            }),
            "frame_001.png: depth must be a 16-bit greyscale PNG, found L8",
        ),
        (
            "count-mismatch",
            Box::new(|d: &Path| {
                write_folder(d, 2, YAML, true);
                std::fs::remove_file(d.join("depth/frame_001.png")).unwrap();
            }),
            "2 colour frames in rgb/ but 1 depth frames in depth/",
        ),
        (
            "wrong-size",
            Box::new(|d: &Path| {
                write_folder(d, 2, &YAML.replace("width: 12", "width: 16"), true);
            }),
            "frame_000.png: 12×8 frame",
        ),
        (
            "no-intrinsics",
            Box::new(|d: &Path| {
                write_folder(d, 2, YAML, true);
                std::fs::remove_file(d.join("intrinsics.yaml")).unwrap();
            }),
            "no intrinsics.json",
        ),
        (
            "corrupt-png",
            Box::new(|d: &Path| {
                write_folder(d, 2, YAML, true);
                std::fs::write(d.join("rgb/frame_001.png"), b"\x89PNG\r\n\x1a\nbroken").unwrap();
            }),
            "frame_001.png:",
        ),
    ];
    for (name, make, expected) in cases {
        let src = tmp.path().join(name);
        make(&src);
        let out = tmp.path().join(format!("{name}-ep"));
        let err = import_folder(&src, &out, &FolderImportOptions::default(), &mut |_, _| {})
            .unwrap_err()
            .to_string();
        assert!(err.contains(expected), "{name}: {err}");
        assert!(err.contains(&src.display().to_string()), "{name}: {err}");
        assert!(!err.contains('\n'), "{name}: {err}");
        assert!(!out.exists(), "{name}: partial output");
    }
    let hidden = std::fs::read_dir(tmp.path())
        .unwrap()
        .filter(|e| {
            e.as_ref()
                .unwrap()
                .file_name()
                .to_string_lossy()
                .starts_with('.')
        })
        .count();
    assert_eq!(hidden, 0);
}
