//! Property-based fuzzing of the untrusted-input parsers: the RealSense bag importer (rosbag v1
//! and ROS 2 `.db3`: mutated SQLite pages, and mutated CDR payloads inside an intact
//! database), the episode meta/frames parser and the folder intrinsics parser. Every mutated input must give a
//! result or an error (one line, naming the file), never a panic, and a failed import must leave
//! nothing behind. `PROPTEST_CASES=N` sets the number of cases (default 64 here; the ≥ 1 minute
//! runs and their case counts are in docs/benchmarks.md).

mod support;

use std::path::Path;

use proptest::prelude::*;
use support::bag_writer::{Message, camera_info, float32, image, transform, write_bag};
use support::db3_writer::sdk_like_recording;
use watchlearn_interop::folder::FolderIntrinsics;
use watchlearn_interop::{BagImportOptions, import_bag};

fn seed_bag(path: &Path, compression: &str) -> Vec<u8> {
    let (w, h) = (6u32, 4u32);
    let mut m = vec![
        Message {
            topic: "/device_0/sensor_0/option/Depth_Units/value".into(),
            datatype: "std_msgs/Float32",
            time_ns: 0,
            payload: float32(0.001),
        },
        Message {
            topic: "/device_0/sensor_0/Depth_0/info/camera_info".into(),
            datatype: "sensor_msgs/CameraInfo",
            time_ns: 0,
            payload: camera_info(w, h, [5.0, 5.0, 2.5, 1.5], "plumb_bob", &[0.0; 5]),
        },
        Message {
            topic: "/device_0/sensor_1/Color_0/info/camera_info".into(),
            datatype: "sensor_msgs/CameraInfo",
            time_ns: 0,
            payload: camera_info(
                w,
                h,
                [5.0, 5.0, 2.5, 1.5],
                "plumb_bob",
                &[0.01, 0.0, 0.0, 0.0, 0.0],
            ),
        },
        Message {
            topic: "/device_0/sensor_0/Depth_0/tf/0".into(),
            datatype: "geometry_msgs/Transform",
            time_ns: 0,
            payload: transform([0.0; 3], [0.0, 0.0, 0.0, 1.0]),
        },
        Message {
            topic: "/device_0/sensor_1/Color_0/tf/0".into(),
            datatype: "geometry_msgs/Transform",
            time_ns: 0,
            payload: transform([0.01, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]),
        },
    ];
    for i in 0..3u32 {
        let t = 1_000_000_000 + u64::from(i) * 50_000_000;
        m.push(Message {
            topic: "/device_0/sensor_1/Color_0/image/data".into(),
            datatype: "sensor_msgs/Image",
            time_ns: t,
            payload: image(
                i + 1,
                t,
                w,
                h,
                "bgr8",
                w * 3,
                &vec![7; (w * h * 3) as usize],
            ),
        });
        let depth: Vec<u8> = (0..w * h)
            .flat_map(|k| (500 + k as u16).to_le_bytes())
            .collect();
        m.push(Message {
            topic: "/device_0/sensor_0/Depth_0/image/data".into(),
            datatype: "sensor_msgs/Image",
            time_ns: t,
            payload: image(i + 1, t, w, h, "z16", w * 2, &depth),
        });
    }
    write_bag(path, compression, &m, 3);
    std::fs::read(path).unwrap()
}

#[derive(Debug, Clone)]
enum Mutation {
    Flip { at: usize, mask: u8 },
    Truncate { at: usize },
    Insert { at: usize, bytes: Vec<u8> },
    Overwrite { at: usize, value: u32 },
}

fn mutation() -> impl Strategy<Value = Mutation> {
    prop_oneof![
        4 => (any::<usize>(), 1u8..).prop_map(|(at, mask)| Mutation::Flip { at, mask }),
        1 => any::<usize>().prop_map(|at| Mutation::Truncate { at }),
        1 => (any::<usize>(), prop::collection::vec(any::<u8>(), 1..16))
            .prop_map(|(at, bytes)| Mutation::Insert { at, bytes }),
        // Length fields are u32: overwrite four bytes with a boundary value.
        2 => (any::<usize>(), prop_oneof![Just(0u32), Just(1), Just(u32::MAX), Just(0x7fff_ffff), any::<u32>()])
            .prop_map(|(at, value)| Mutation::Overwrite { at, value }),
    ]
}

fn apply(mut data: Vec<u8>, mutations: &[Mutation]) -> Vec<u8> {
    for m in mutations {
        if data.is_empty() {
            break;
        }
        match m {
            Mutation::Flip { at, mask } => {
                let i = at % data.len();
                data[i] ^= mask;
            }
            Mutation::Truncate { at } => data.truncate(at % data.len()),
            Mutation::Insert { at, bytes } => {
                let i = at % data.len();
                data.splice(i..i, bytes.iter().copied());
            }
            Mutation::Overwrite { at, value } => {
                let i = at % data.len();
                for (k, b) in value.to_le_bytes().iter().enumerate() {
                    if let Some(slot) = data.get_mut(i + k) {
                        *slot = *b;
                    }
                }
            }
        }
    }
    data
}

/// Mutations biased to the first 5 kB (the header, first chunk and its records) where the
/// structure is, as well as anywhere.
fn mutations() -> impl Strategy<Value = Vec<Mutation>> {
    prop::collection::vec(mutation(), 1..6)
}

proptest! {
    #![proptest_config(ProptestConfig {
        cases: std::env::var("PROPTEST_CASES").ok().and_then(|v| v.parse().ok()).unwrap_or(64),
        failure_persistence: None,
        .. ProptestConfig::default()
    })]

    #[test]
    fn mutated_bags_never_panic_or_leave_partial_output(
        muts in mutations(),
        lz4 in any::<bool>(),
        header_bias in any::<bool>(),
    ) {
        let tmp = tempfile::tempdir().unwrap();
        let seed = seed_bag(&tmp.path().join("seed.bag"), if lz4 { "lz4" } else { "none" });
        let muts: Vec<Mutation> = if header_bias {
            muts.into_iter().map(|m| match m {
                Mutation::Flip { at, mask } => Mutation::Flip { at: at % 5000, mask },
                Mutation::Overwrite { at, value } => Mutation::Overwrite { at: at % 5000, value },
                other => other,
            }).collect()
        } else {
            muts
        };
        let bag = tmp.path().join("fuzzed.bag");
        std::fs::write(&bag, apply(seed, &muts)).unwrap();
        let out = tmp.path().join("episode");
        match import_bag(&bag, &out, &BagImportOptions::default(), &mut |_, _| {}) {
            Ok((dir, _)) => {
                watchlearn_data::Episode::open(&dir).unwrap();
            }
            Err(e) => {
                let msg = e.to_string();
                prop_assert!(!msg.contains('\n'), "{msg}");
                prop_assert!(msg.contains("fuzzed.bag"), "{msg}");
                prop_assert!(!out.exists());
            }
        }
        let partial = std::fs::read_dir(tmp.path()).unwrap()
            .filter(|e| e.as_ref().unwrap().file_name().to_string_lossy().starts_with(".partial"))
            .count();
        prop_assert_eq!(partial, 0);
    }

    #[test]
    fn mutated_db3_files_never_panic_or_leave_partial_output(
        muts in mutations(),
        raw in any::<bool>(),
        // The file's bytes, or one message's CDR payload inside an intact database.
        payload in prop::option::of(any::<prop::sample::Index>()),
    ) {
        let tmp = tempfile::tempdir().unwrap();
        let db3 = tmp.path().join("fuzzed.db3");
        sdk_like_recording(&db3, 3, raw);
        match payload {
            None => {
                let bytes = std::fs::read(&db3).unwrap();
                std::fs::write(&db3, apply(bytes, &muts)).unwrap();
            }
            Some(index) => {
                let db = rusqlite::Connection::open(&db3).unwrap();
                let count: i64 = db.query_row("SELECT count(*) FROM messages", [], |r| r.get(0)).unwrap();
                let id = index.index(count as usize) as i64 + 1;
                let data: Vec<u8> = db.query_row("SELECT data FROM messages WHERE id = ?1", [id], |r| r.get(0)).unwrap();
                db.execute("UPDATE messages SET data = ?1 WHERE id = ?2", rusqlite::params![apply(data, &muts), id]).unwrap();
            }
        }
        let out = tmp.path().join("episode");
        match import_bag(&db3, &out, &BagImportOptions::default(), &mut |_, _| {}) {
            Ok((dir, _)) => {
                watchlearn_data::Episode::open(&dir).unwrap();
            }
            Err(e) => {
                let msg = e.to_string();
                prop_assert!(!msg.contains('\n'), "{msg}");
                prop_assert!(msg.contains("fuzzed.db3"), "{msg}");
                prop_assert!(!out.exists());
            }
        }
        let partial = std::fs::read_dir(tmp.path()).unwrap()
            .filter(|e| e.as_ref().unwrap().file_name().to_string_lossy().starts_with(".partial"))
            .count();
        prop_assert_eq!(partial, 0);
    }

    #[test]
    fn mutated_episode_metadata_never_panics(
        meta_muts in prop::collection::vec(mutation(), 0..4),
        frames_muts in prop::collection::vec(mutation(), 0..4),
    ) {
        let tmp = tempfile::tempdir().unwrap();
        let bag = tmp.path().join("seed.bag");
        seed_bag(&bag, "none");
        let (dir, _) = import_bag(&bag, &tmp.path().join("ep"), &BagImportOptions::default(), &mut |_, _| {}).unwrap();
        for (file, muts) in [("meta.json", &meta_muts), ("frames.jsonl", &frames_muts)] {
            let path = dir.join(file);
            let data = std::fs::read(&path).unwrap();
            std::fs::write(&path, apply(data, muts)).unwrap();
        }
        if let Err(e) = watchlearn_data::Episode::open(&dir) {
            prop_assert!(!e.to_string().contains('\n'), "{e}");
        }
        // The full validator must not panic on whatever opened.
        let _ = watchlearn_data::check::check_episode(&dir);
    }

    #[test]
    fn arbitrary_intrinsics_files_never_panic(text in "\\PC{0,200}", yaml in any::<bool>()) {
        let tmp = tempfile::tempdir().unwrap();
        let path = tmp.path().join(if yaml { "intrinsics.yaml" } else { "intrinsics.json" });
        std::fs::write(&path, &text).unwrap();
        if let Err(e) = FolderIntrinsics::read(&path) {
            prop_assert!(!e.to_string().contains('\n'), "{e}");
        }
    }
}
