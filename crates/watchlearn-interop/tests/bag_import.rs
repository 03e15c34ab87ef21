//! RealSense bag import against generated bags: frames reproduced exactly, depth registered to
//! the colour camera as a ray-traced reference says, and corrupt bags refused on one line.

mod support;

use std::path::{Path, PathBuf};

use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use support::bag_writer::{Message, camera_info, float32, image, transform, write_bag};
use watchlearn_data::Episode;
use watchlearn_interop::{BagImportOptions, import_bag};

const DEPTH_UNITS_M: f64 = 0.00025;
const FRAMES: u32 = 6;
/// Colour frame 3 never arrives (seq jumps from 3 to 5).
const DROPPED_COLOR_SEQ: u32 = 4;
const DW: u32 = 48;
const DH: u32 = 36;
const CW: u32 = 64;
const CH: u32 = 48;
/// fx, fy, cx, cy with pixel centres at +0.5 (watchlearn's convention).
const DEPTH_K: [f64; 4] = [40.0, 40.0, 24.0, 18.0];
const COLOR_K: [f64; 4] = [55.0, 55.0, 32.2, 23.7];

/// Reference → colour (the depth stream is the reference): a wide 8 cm baseline (a D435 has
/// 1.5 cm) so that the plate hides a strip of wall several pixels wide from the depth camera.
fn depth_to_color() -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(-0.08, 0.002, 0.001),
        UnitQuaternion::from_scaled_axis(Vector3::new(0.01, -0.03, 0.005)),
    )
}

/// The scene in the depth camera's frame: a wall at z = 1 m and a 20 cm plate at z = 0.5 m.
/// Returns the first hit of the ray `o + t d` (t > 0).
fn trace(o: &Point3<f64>, d: &Vector3<f64>) -> Option<Point3<f64>> {
    let mut best: Option<(f64, Point3<f64>)> = None;
    for (z, half) in [(0.5, Some(0.1)), (1.0, None)] {
        let t = (z - o.z) / d.z;
        if t <= 1e-9 {
            continue;
        }
        let p = o + d * t;
        if let Some(h) = half
            && (p.x.abs() > h || p.y.abs() > h)
        {
            continue;
        }
        if best.is_none_or(|(bt, _)| t < bt) {
            best = Some((t, p));
        }
    }
    best.map(|(_, p)| p)
}

fn depth_raw(frame: u32) -> Vec<u16> {
    let mut out = Vec::new();
    for v in 0..DH {
        for u in 0..DW {
            let d = Vector3::new(
                (f64::from(u) + 0.5 - DEPTH_K[2]) / DEPTH_K[0],
                (f64::from(v) + 0.5 - DEPTH_K[3]) / DEPTH_K[1],
                1.0,
            );
            // A few pixels without a reading, as a real sensor has; differs per frame.
            if (u * 7 + v * 3 + frame).is_multiple_of(97) {
                out.push(0);
                continue;
            }
            let z = trace(&Point3::origin(), &d).map_or(0.0, |p| p.z);
            out.push((z / DEPTH_UNITS_M).round() as u16);
        }
    }
    out
}

fn color_bgr(frame: u32) -> Vec<u8> {
    (0..CW * CH)
        .flat_map(|i| {
            let (u, v) = (i % CW, i / CW);
            [
                (u * 4 + frame) as u8,
                (v * 5) as u8,
                ((u ^ v) * 3 + 17 * frame) as u8,
            ]
        })
        .collect()
}

/// Where the colour camera sees the scene: Some(z in colour frame) if the depth camera also sees
/// that point, None if the point is hidden from the depth camera (or nothing is hit).
fn reference_color_depth(u: u32, v: u32) -> (Option<f64>, bool) {
    let (z, seen, _) = reference_color_point(u, v);
    (z, seen)
}

/// `reference_color_depth` and the depth pixel that sees the point.
fn reference_color_point(u: u32, v: u32) -> (Option<f64>, bool, Option<(u32, u32)>) {
    let to_depth = depth_to_color().inverse();
    let ray_c = Vector3::new(
        (f64::from(u) + 0.5 - COLOR_K[2]) / COLOR_K[0],
        (f64::from(v) + 0.5 - COLOR_K[3]) / COLOR_K[1],
        1.0,
    );
    let o = to_depth * Point3::origin();
    let d = to_depth * ray_c;
    let Some(p) = trace(&o, &d) else {
        return (None, false, None);
    };
    let from_depth = trace(&Point3::origin(), &p.coords);
    let seen_by_depth = from_depth.is_some_and(|q| (q - p).norm() < 1e-6);
    let du = (DEPTH_K[0] * p.x / p.z + DEPTH_K[2]).floor();
    let dv = (DEPTH_K[1] * p.y / p.z + DEPTH_K[3]).floor();
    let depth_px = (du >= 0.0 && dv >= 0.0 && du < f64::from(DW) && dv < f64::from(DH))
        .then_some((du as u32, dv as u32));
    ((depth_to_color() * p).z.into(), seen_by_depth, depth_px)
}

fn realsense_bag(path: &Path, compression: &str) {
    let iso = depth_to_color();
    let q = iso.rotation.quaternion();
    let mut messages = vec![
        Message {
            topic: "/file_version".into(),
            datatype: "std_msgs/UInt32",
            time_ns: 0,
            payload: 3u32.to_le_bytes().to_vec(),
        },
        Message {
            topic: "/device_0/sensor_0/option/Depth_Units/value".into(),
            datatype: "std_msgs/Float32",
            time_ns: 0,
            payload: float32(DEPTH_UNITS_M as f32),
        },
        Message {
            topic: "/device_0/sensor_0/Depth_0/info/camera_info".into(),
            datatype: "sensor_msgs/CameraInfo",
            time_ns: 0,
            payload: camera_info(
                DW,
                DH,
                [DEPTH_K[0], DEPTH_K[1], DEPTH_K[2] - 0.5, DEPTH_K[3] - 0.5],
                "plumb_bob",
                &[0.0; 5],
            ),
        },
        Message {
            topic: "/device_0/sensor_0/Depth_0/tf/0".into(),
            datatype: "geometry_msgs/Transform",
            time_ns: 0,
            payload: transform([0.0; 3], [0.0, 0.0, 0.0, 1.0]),
        },
        Message {
            topic: "/device_0/sensor_1/Color_0/info/camera_info".into(),
            datatype: "sensor_msgs/CameraInfo",
            time_ns: 0,
            payload: camera_info(
                CW,
                CH,
                [COLOR_K[0], COLOR_K[1], COLOR_K[2] - 0.5, COLOR_K[3] - 0.5],
                "plumb_bob",
                &[0.0; 5],
            ),
        },
        Message {
            topic: "/device_0/sensor_1/Color_0/tf/0".into(),
            datatype: "geometry_msgs/Transform",
            time_ns: 0,
            payload: transform(
                [iso.translation.x, iso.translation.y, iso.translation.z],
                [q.i, q.j, q.k, q.w],
            ),
        },
    ];
    let t0 = 1_700_000_000_000_000_000u64;
    let period = 50_000_000u64; // 20 Hz
    for i in 0..=FRAMES {
        let stamp = t0 + u64::from(i) * period;
        if i != DROPPED_COLOR_SEQ - 1 && i < FRAMES {
            messages.push(Message {
                topic: "/device_0/sensor_1/Color_0/image/data".into(),
                datatype: "sensor_msgs/Image",
                time_ns: stamp + 1_000_000,
                payload: image(i + 1, stamp, CW, CH, "bgr8", CW * 3 + 4, &color_bgr(i)),
            });
        }
        // Depth runs 3 ms behind colour and has one frame more than colour at the end.
        let raw: Vec<u8> = depth_raw(i).iter().flat_map(|d| d.to_le_bytes()).collect();
        messages.push(Message {
            topic: "/device_0/sensor_0/Depth_0/image/data".into(),
            datatype: "sensor_msgs/Image",
            time_ns: stamp + 4_000_000,
            payload: image(i + 1, stamp + 3_000_000, DW, DH, "z16", DW * 2, &raw),
        });
    }
    write_bag(path, compression, &messages, 5);
}

fn import(bag: &Path, out: &Path) -> Result<PathBuf, String> {
    import_bag(bag, out, &BagImportOptions::default(), &mut |_, _| {})
        .map(|(dir, _)| dir)
        .map_err(|e| e.to_string())
}

#[test]
fn lz4_uncompressed_and_bz2_bags_import_to_the_written_frames_and_registered_depth() {
    let tmp = tempfile::tempdir().unwrap();
    let mut episodes = Vec::new();
    for compression in ["none", "lz4", "bz2"] {
        let bag = tmp.path().join(format!("{compression}.bag"));
        realsense_bag(&bag, compression);
        let out = tmp.path().join(format!("ep-{compression}"));
        let (dir, report) =
            import_bag(&bag, &out, &BagImportOptions::default(), &mut |_, _| {}).unwrap();
        assert_eq!(
            report.chunk_compression,
            vec![compression.replace("bz2", "bzip2")]
        );
        assert_eq!(report.color_messages, (FRAMES - 1) as usize);
        assert_eq!(report.depth_messages, (FRAMES + 1) as usize);
        assert_eq!(report.frames_written, (FRAMES - 1) as usize);
        assert_eq!(report.color_dropped, 1);
        assert_eq!(report.depth_dropped, 0);
        assert_eq!(
            report.depth_unused, 2,
            "the missing colour frame's and the extra one"
        );
        assert!((report.max_pair_offset_ms - 3.0).abs() < 1e-9);
        assert_eq!(report.fps, 20.0);
        assert!(report.depth_units_recorded && (report.depth_units_m - DEPTH_UNITS_M).abs() < 1e-9);
        episodes.push(Episode::open(&dir).unwrap());
    }
    let episode = &episodes[0];
    let camera = &episode.meta.cameras[0];
    assert_eq!(camera.name, "realsense");
    assert_eq!(
        [
            camera.intrinsics.fx,
            camera.intrinsics.fy,
            camera.intrinsics.cx,
            camera.intrinsics.cy
        ],
        COLOR_K
    );
    assert_eq!(episode.meta.source, "recording");

    // Colour: byte-exact, BGR → RGB, row padding removed; frames keep their stamps.
    let colour_seqs: Vec<u32> = (0..FRAMES)
        .filter(|&i| i != DROPPED_COLOR_SEQ - 1)
        .collect();
    for (n, &i) in colour_seqs.iter().enumerate() {
        let bgr = color_bgr(i);
        let rgb: Vec<u8> = bgr.chunks(3).flat_map(|p| [p[2], p[1], p[0]]).collect();
        for e in &episodes {
            assert_eq!(e.rgb("realsense", n).unwrap().into_raw(), rgb, "frame {n}");
        }
        let stamp = 1_700_000_000_000_000_000u64 + u64::from(i) * 50_000_000;
        assert_eq!(episode.frames[n].stamps_ns["color"], stamp);
        assert_eq!(episode.frames[n].stamps_ns["depth"], stamp + 3_000_000);
        assert!((episode.frames[n].time_s - f64::from(i) * 0.05).abs() < 1e-9);
    }

    // Registered depth against the ray-traced colour view.
    let first_depth = depth_raw(0);
    let (mut checked, mut covered, mut hidden_ok, mut hidden) = (0, 0, 0, 0);
    let mut max_err: f64 = 0.0;
    for e in &episodes {
        let aligned = e.depth_mm("realsense", 0).unwrap();
        let surface = |u: i64, v: i64| -> i64 {
            if u < 0 || v < 0 || u >= i64::from(CW) || v >= i64::from(CH) {
                return -1;
            }
            match reference_color_depth(u as u32, v as u32) {
                (Some(z), true) => (z * 10.0).round() as i64 / 3, // plate vs wall
                (Some(_), false) => -2,
                (None, _) => -3,
            }
        };
        for v in 0..CH {
            for u in 0..CW {
                let (iu, iv) = (i64::from(u), i64::from(v));
                let s = surface(iu, iv);
                let uniform =
                    |r: i64| (-r..=r).all(|dv| (-r..=r).all(|du| surface(iu + du, iv + dv) == s));
                if !uniform(1) || (s >= 0 && !uniform(2)) {
                    continue;
                }
                let got = aligned.get_pixel(u, v)[0];
                match reference_color_point(u, v) {
                    (Some(z), true, Some((du, dv))) => {
                        if first_depth[(dv * DW + du) as usize] == 0 {
                            continue; // the sensor had no reading there
                        }
                        checked += 1;
                        if got != 0 {
                            covered += 1;
                            let err = (f64::from(got) - z * 1000.0).abs();
                            max_err = max_err.max(err);
                            // Budget: 0.5 mm rounding to mm, 0.125 mm depth quantisation, and
                            // the depth of the footprint's pixel centre rather than this pixel's
                            // own point on the plane tilted by the rotation (~0.8 mm here).
                            assert!(
                                err <= 1.5,
                                "pixel ({u}, {v}): {got} mm, reference {:.2}",
                                z * 1000.0
                            );
                        }
                    }
                    (Some(_), false, _) => {
                        hidden += 1;
                        hidden_ok += usize::from(got == 0);
                    }
                    _ => {}
                }
            }
        }
    }
    eprintln!(
        "registered depth: {covered} of {checked} interior pixels covered, largest error \
         {max_err:.3} mm against the ray-traced reference; {hidden_ok} of {hidden} pixels hidden \
         from the depth camera empty"
    );
    assert!(checked > 3 * 1500, "only {checked} interior pixels");
    // Every colour pixel whose point the depth camera measured receives a depth.
    assert!(
        covered as f64 >= 0.995 * checked as f64,
        "{covered} of {checked} covered"
    );
    assert!(
        hidden > 0 && hidden_ok == hidden,
        "{hidden_ok} of {hidden} disoccluded pixels empty"
    );
}

#[test]
fn corrupt_bags_are_refused_on_one_line_without_output() {
    let tmp = tempfile::tempdir().unwrap();
    let good = tmp.path().join("good.bag");
    realsense_bag(&good, "lz4");
    let bytes = std::fs::read(&good).unwrap();

    let truncated = tmp.path().join("truncated.bag");
    std::fs::write(&truncated, &bytes[..bytes.len() * 2 / 3]).unwrap();
    let not_a_bag = tmp.path().join("notes.bag");
    std::fs::write(&not_a_bag, b"hello").unwrap();
    let cut_header = tmp.path().join("cut-header.bag");
    std::fs::write(&cut_header, &bytes[..40]).unwrap();
    let no_depth = tmp.path().join("no-depth.bag");
    write_no_depth(&no_depth);
    let mut corrupt_chunk = bytes.clone();
    let mid = 4096 + 13 + 200;
    for b in &mut corrupt_chunk[mid..mid + 64] {
        *b ^= 0x5a;
    }
    let corrupt = tmp.path().join("corrupt.bag");
    std::fs::write(&corrupt, &corrupt_chunk).unwrap();

    for (bag, expected) in [
        (&truncated, "truncated"),
        (&not_a_bag, "neither a rosbag v1 file"),
        (&cut_header, "truncated inside the bag header"),
        (&no_depth, "no depth stream"),
        (&corrupt, "chunk record"),
        (&tmp.path().join("missing.bag"), "No such file"),
    ] {
        let out = tmp.path().join("out");
        let err = import(bag, &out).unwrap_err();
        assert!(err.contains(expected), "{}: {err}", bag.display());
        assert!(err.starts_with(&bag.display().to_string()), "{err}");
        assert!(!err.contains('\n'), "{err}");
        assert!(!out.exists(), "partial output for {}", bag.display());
        let leftovers: Vec<_> = std::fs::read_dir(tmp.path())
            .unwrap()
            .filter_map(|e| e.ok())
            .filter(|e| e.file_name().to_string_lossy().starts_with(".partial"))
            .collect();
        assert!(leftovers.is_empty());
    }
}

fn write_no_depth(path: &Path) {
    let messages = vec![
        Message {
            topic: "/device_0/sensor_1/Color_0/info/camera_info".into(),
            datatype: "sensor_msgs/CameraInfo",
            time_ns: 0,
            payload: camera_info(CW, CH, [55.0, 55.0, 31.5, 23.5], "plumb_bob", &[0.0; 5]),
        },
        Message {
            topic: "/device_0/sensor_1/Color_0/image/data".into(),
            datatype: "sensor_msgs/Image",
            time_ns: 10,
            payload: image(1, 10, CW, CH, "rgb8", CW * 3, &color_bgr(0)),
        },
    ];
    write_bag(path, "none", &messages, 10);
}
