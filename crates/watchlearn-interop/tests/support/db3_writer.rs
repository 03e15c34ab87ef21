//! Writes ROS 2 bags (SQLite + CDR) laid out as the RealSense SDK writes them, for tests that
//! must not need the SDK (fuzzing, raw-image topics, rosbag2 folders). The SDK-written file
//! itself is tested in `realsense_db3.rs`.

use std::path::Path;

/// One CDR field, laid out with CDR alignment (relative to the data after the 4-byte
/// encapsulation header).
pub enum Field<'a> {
    U32(u32),
    U8(u8),
    F64(f64),
    Str(&'a str),
    Bytes(&'a [u8]),
    F64s(&'a [f64]),
}

/// A little-endian CDR payload of `fields`.
pub fn cdr(fields: &[Field]) -> Vec<u8> {
    let mut out = vec![0, 1, 0, 0];
    let align = |out: &mut Vec<u8>, n: usize| {
        while !(out.len() - 4).is_multiple_of(n) {
            out.push(0);
        }
    };
    for f in fields {
        match f {
            Field::U32(v) => {
                align(&mut out, 4);
                out.extend(v.to_le_bytes());
            }
            Field::U8(v) => out.push(*v),
            Field::F64(v) => {
                align(&mut out, 8);
                out.extend(v.to_le_bytes());
            }
            Field::Str(s) => {
                align(&mut out, 4);
                out.extend((s.len() as u32 + 1).to_le_bytes());
                out.extend(s.as_bytes());
                out.push(0);
            }
            Field::Bytes(b) => {
                align(&mut out, 4);
                out.extend((b.len() as u32).to_le_bytes());
                out.extend(b.iter());
            }
            Field::F64s(v) => {
                align(&mut out, 4);
                out.extend((v.len() as u32).to_le_bytes());
                for x in *v {
                    align(&mut out, 8);
                    out.extend(x.to_le_bytes());
                }
            }
        }
    }
    out
}

pub fn string(text: &str) -> Vec<u8> {
    cdr(&[Field::Str(text)])
}

/// `sensor_msgs/msg/Image` (raw).
pub fn raw_image(width: u32, height: u32, encoding: &str, bpp: u32, data: &[u8]) -> Vec<u8> {
    cdr(&[
        Field::U32(0),
        Field::U32(0),
        Field::Str("frame"),
        Field::U32(height),
        Field::U32(width),
        Field::Str(encoding),
        Field::U8(0),
        Field::U32(width * bpp),
        Field::Bytes(data),
    ])
}

/// `sensor_msgs/msg/CompressedImage` holding a PNG of RGB8 colour.
pub fn png_color(width: u32, height: u32, rgb: &[u8]) -> Vec<u8> {
    let mut png = Vec::new();
    image::RgbImage::from_raw(width, height, rgb.to_vec())
        .unwrap()
        .write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)
        .unwrap();
    cdr(&[
        Field::U32(0),
        Field::U32(0),
        Field::Str("Color"),
        Field::Str("rgb8; png compressed bgr8"),
        Field::Bytes(&png),
    ])
}

/// `sensor_msgs/msg/CompressedImage` in image_transport's compressedDepth form.
pub fn png_depth(width: u32, height: u32, depth: &[u16]) -> Vec<u8> {
    let mut png = Vec::new();
    image::ImageBuffer::<image::Luma<u16>, _>::from_raw(width, height, depth.to_vec())
        .unwrap()
        .write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)
        .unwrap();
    let mut data = vec![0u8; 12];
    data.extend(png);
    cdr(&[
        Field::U32(0),
        Field::U32(0),
        Field::Str("Depth"),
        Field::Str("16UC1; compressedDepth png"),
        Field::Bytes(&data),
    ])
}

/// `sensor_msgs/msg/CameraInfo` with `K` from fx, fy, cx, cy (pixel-index convention).
pub fn camera_info(width: u32, height: u32, k: [f64; 4]) -> Vec<u8> {
    let [fx, fy, cx, cy] = k;
    let mut fields = vec![
        Field::U32(0),
        Field::U32(0),
        Field::Str("frame"),
        Field::U32(height),
        Field::U32(width),
        Field::Str("plumb_bob"),
        Field::F64s(&[0.0; 5]),
    ];
    for v in [fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0] {
        fields.push(Field::F64(v));
    }
    cdr(&fields)
}

/// One message: topic, its type, the bag timestamp (ns) and the CDR payload.
pub struct Message {
    pub topic: String,
    pub kind: &'static str,
    pub time_ns: i64,
    pub payload: Vec<u8>,
}

/// Writes `messages` as a rosbag2 SQLite database at `path`, in the SDK's schema.
pub fn write_db3(path: &Path, messages: &[Message]) {
    let db = rusqlite::Connection::open(path).unwrap();
    db.execute_batch(
        "CREATE TABLE topics(id INTEGER PRIMARY KEY,name TEXT NOT NULL,type TEXT NOT NULL,\
         serialization_format TEXT NOT NULL,offered_qos_profiles TEXT NOT NULL);\
         CREATE TABLE messages(id INTEGER PRIMARY KEY,topic_id INTEGER NOT NULL,\
         timestamp INTEGER NOT NULL, data BLOB NOT NULL);\
         CREATE INDEX timestamp_idx ON messages (timestamp ASC);",
    )
    .unwrap();
    let mut ids = std::collections::BTreeMap::new();
    for m in messages {
        let next = ids.len() as i64 + 1;
        let id = *ids.entry(m.topic.clone()).or_insert_with(|| {
            db.execute(
                "INSERT INTO topics VALUES (?1, ?2, ?3, 'cdr', '')",
                rusqlite::params![next, m.topic, m.kind],
            )
            .unwrap();
            next
        });
        db.execute(
            "INSERT INTO messages (topic_id, timestamp, data) VALUES (?1, ?2, ?3)",
            rusqlite::params![id, m.time_ns, m.payload],
        )
        .unwrap();
    }
}

/// A small recording in the SDK's topics: `frames` colour (compressed PNG) and depth
/// (compressedDepth) frames at 30 Hz with metadata, intrinsics, extrinsics and depth units;
/// with `raw`, plain `Image` topics instead of compressed ones. Returns the colour frames.
pub fn sdk_like_recording(path: &Path, frames: u32, raw: bool) -> Vec<Vec<u8>> {
    let (w, h) = (8u32, 6u32);
    let s = |t: &str| format!("/device_0/sensor_{t}");
    let mut m = vec![
        Message {
            topic: s("0/option/Depth_Units/value"),
            kind: "std_msgs/msg/String",
            time_ns: 0,
            payload: string("0.001000"),
        },
        Message {
            topic: s("0/Depth_0/camera_info"),
            kind: "std_msgs/msg/String",
            time_ns: 0,
            payload: string(
                "width=8;height=6;fx=6;ppx=3.5;fy=6;ppy=2.5;model=Brown Conrady;coeffs=0,0,0,0,0",
            ),
        },
        Message {
            topic: s("0/Depth_0/tf/ref_1"),
            kind: "std_msgs/msg/String",
            time_ns: 0,
            payload: string("rotation=1,0,0,0,1,0,0,0,1;translation=0,0,0"),
        },
        Message {
            topic: s("1/Color_0/tf/ref_1"),
            kind: "std_msgs/msg/String",
            time_ns: 0,
            payload: string("rotation=1,0,0,0,1,0,0,0,1;translation=0.015,0,0"),
        },
    ];
    let mut colors = Vec::new();
    for n in 0..frames {
        let t = i64::from(n) * 33_333_333 + 1000;
        let rgb: Vec<u8> = (0..w * h * 3).map(|i| (i * 7 + n * 13) as u8).collect();
        let depth: Vec<u16> = (0..w * h).map(|i| 700 + (i % w) as u16 * 3).collect();
        let (color_kind, color_topic, color) = if raw {
            (
                "sensor_msgs/msg/Image",
                "image/data",
                raw_image(w, h, "rgb8", 3, &rgb),
            )
        } else {
            (
                "sensor_msgs/msg/CompressedImage",
                "image/data/compressed",
                png_color(w, h, &rgb),
            )
        };
        let depth_bytes: Vec<u8> = depth.iter().flat_map(|d| d.to_le_bytes()).collect();
        let (depth_kind, depth_topic, depth_message) = if raw {
            (
                "sensor_msgs/msg/Image",
                "image/data",
                raw_image(w, h, "16UC1", 2, &depth_bytes),
            )
        } else {
            (
                "sensor_msgs/msg/CompressedImage",
                "image/data/compressedDepth",
                png_depth(w, h, &depth),
            )
        };
        let metadata = |extra: &str| {
            string(&format!(
                "Frame number={n};timestamp_domain=Hardware Clock;system_time=0.000000;timestamp={:.6};{extra}",
                f64::from(n) * 1000.0 / 30.0
            ))
        };
        m.extend([
            Message {
                topic: s(&format!("0/Depth_0/{depth_topic}")),
                kind: depth_kind,
                time_ns: t,
                payload: depth_message,
            },
            Message {
                topic: s("0/Depth_0/image/metadata"),
                kind: "std_msgs/msg/String",
                time_ns: t,
                payload: metadata("depth_units=0.001000;"),
            },
            Message {
                topic: s("0/Depth_0/image/camera_info"),
                kind: "sensor_msgs/msg/CameraInfo",
                time_ns: t,
                payload: camera_info(w, h, [6.0, 6.0, 3.5, 2.5]),
            },
            Message {
                topic: s(&format!("1/Color_0/{color_topic}")),
                kind: color_kind,
                time_ns: t + 500_000,
                payload: color,
            },
            Message {
                topic: s("1/Color_0/image/metadata"),
                kind: "std_msgs/msg/String",
                time_ns: t + 500_000,
                payload: metadata(""),
            },
            Message {
                topic: s("1/Color_0/image/camera_info"),
                kind: "sensor_msgs/msg/CameraInfo",
                time_ns: t + 500_000,
                payload: camera_info(w, h, [7.0, 7.0, 3.6, 2.4]),
            },
        ]);
        colors.push(rgb);
    }
    write_db3(path, &m);
    colors
}
