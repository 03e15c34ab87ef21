//! A minimal rosbag v1 (format 2.0) writer for tests: chunks (none, lz4 or bz2), their
//! index-data records, and the index section (connections, chunk infos), as `rosbag record` and
//! the RealSense SDK lay them out. Plus encoders for the message types a RealSense bag holds.
//! Test-only: the product reads bags, it never writes them.
#![allow(dead_code)]

use std::io::Write;
use std::path::Path;

pub struct Message {
    pub topic: String,
    pub datatype: &'static str,
    pub time_ns: u64,
    pub payload: Vec<u8>,
}

fn field(name: &str, value: &[u8]) -> Vec<u8> {
    let mut f = Vec::new();
    f.extend(((name.len() + 1 + value.len()) as u32).to_le_bytes());
    f.extend(name.as_bytes());
    f.push(b'=');
    f.extend(value);
    f
}

fn record(header_fields: &[Vec<u8>], data: &[u8]) -> Vec<u8> {
    let header: Vec<u8> = header_fields.concat();
    let mut r = Vec::new();
    r.extend((header.len() as u32).to_le_bytes());
    r.extend(header);
    r.extend((data.len() as u32).to_le_bytes());
    r.extend(data);
    r
}

fn time_bytes(ns: u64) -> Vec<u8> {
    let mut b = ((ns / 1_000_000_000) as u32).to_le_bytes().to_vec();
    b.extend(((ns % 1_000_000_000) as u32).to_le_bytes());
    b
}

fn connection_record(id: u32, topic: &str, datatype: &str) -> Vec<u8> {
    let data = [
        field("topic", topic.as_bytes()),
        field("type", datatype.as_bytes()),
        field("md5sum", b"0123456789abcdef0123456789abcdef"),
        field("message_definition", b"# test\n"),
    ]
    .concat();
    record(
        &[
            field("op", &[0x07]),
            field("conn", &id.to_le_bytes()),
            field("topic", topic.as_bytes()),
        ],
        &data,
    )
}

fn compress(compression: &str, data: &[u8]) -> Vec<u8> {
    match compression {
        "none" => data.to_vec(),
        "lz4" => {
            let mut encoder = lz4::EncoderBuilder::new().build(Vec::new()).unwrap();
            encoder.write_all(data).unwrap();
            let (out, result) = encoder.finish();
            result.unwrap();
            out
        }
        "bz2" => {
            let mut encoder =
                bzip2::write::BzEncoder::new(Vec::new(), bzip2::Compression::default());
            encoder.write_all(data).unwrap();
            encoder.finish().unwrap()
        }
        other => panic!("compression {other}"),
    }
}

/// Writes `messages` (in the given order) into chunks of `per_chunk` messages.
pub fn write_bag(path: &Path, compression: &str, messages: &[Message], per_chunk: usize) {
    let mut topics: Vec<(String, &'static str)> = Vec::new();
    for m in messages {
        if !topics.iter().any(|(t, _)| *t == m.topic) {
            topics.push((m.topic.clone(), m.datatype));
        }
    }
    let conn_of = |topic: &str| topics.iter().position(|(t, _)| t == topic).unwrap() as u32;
    const MAGIC: &[u8] = b"#ROSBAG V2.0\n";
    const HEADER_RECORD_LEN: usize = 4096;
    let mut body = Vec::new();
    let mut chunk_infos = Vec::new();
    for chunk in messages.chunks(per_chunk.max(1)) {
        let chunk_pos = (MAGIC.len() + HEADER_RECORD_LEN + body.len()) as u64;
        let mut plain = Vec::new();
        let mut seen = Vec::new();
        let mut offsets: Vec<(u32, u64, u32)> = Vec::new();
        for m in chunk {
            let conn = conn_of(&m.topic);
            if !seen.contains(&conn) {
                plain.extend(connection_record(conn, &m.topic, m.datatype));
                seen.push(conn);
            }
            offsets.push((conn, m.time_ns, plain.len() as u32));
            plain.extend(record(
                &[
                    field("op", &[0x02]),
                    field("conn", &conn.to_le_bytes()),
                    field("time", &time_bytes(m.time_ns)),
                ],
                &m.payload,
            ));
        }
        body.extend(record(
            &[
                field("op", &[0x05]),
                field("compression", compression.as_bytes()),
                field("size", &(plain.len() as u32).to_le_bytes()),
            ],
            &compress(compression, &plain),
        ));
        let mut counts = Vec::new();
        for &conn in &seen {
            let entries: Vec<_> = offsets.iter().filter(|o| o.0 == conn).collect();
            let mut data = Vec::new();
            for (_, t, off) in &entries {
                data.extend(time_bytes(*t));
                data.extend(off.to_le_bytes());
            }
            body.extend(record(
                &[
                    field("op", &[0x04]),
                    field("ver", &1u32.to_le_bytes()),
                    field("conn", &conn.to_le_bytes()),
                    field("count", &(entries.len() as u32).to_le_bytes()),
                ],
                &data,
            ));
            counts.push((conn, entries.len() as u32));
        }
        let start = chunk.iter().map(|m| m.time_ns).min().unwrap();
        let end = chunk.iter().map(|m| m.time_ns).max().unwrap();
        chunk_infos.push((chunk_pos, start, end, counts));
    }
    let index_pos = (MAGIC.len() + HEADER_RECORD_LEN + body.len()) as u64;
    for (i, (topic, datatype)) in topics.iter().enumerate() {
        body.extend(connection_record(i as u32, topic, datatype));
    }
    for (pos, start, end, counts) in &chunk_infos {
        let data: Vec<u8> = counts
            .iter()
            .flat_map(|(c, n)| [c.to_le_bytes(), n.to_le_bytes()].concat())
            .collect();
        body.extend(record(
            &[
                field("op", &[0x06]),
                field("ver", &1u32.to_le_bytes()),
                field("chunk_pos", &pos.to_le_bytes()),
                field("start_time", &time_bytes(*start)),
                field("end_time", &time_bytes(*end)),
                field("count", &(counts.len() as u32).to_le_bytes()),
            ],
            &data,
        ));
    }
    let header_fields = [
        field("op", &[0x03]),
        field("index_pos", &index_pos.to_le_bytes()),
        field("conn_count", &(topics.len() as u32).to_le_bytes()),
        field("chunk_count", &(chunk_infos.len() as u32).to_le_bytes()),
    ];
    let header_len: usize = header_fields.iter().map(Vec::len).sum();
    // The header record is padded with spaces to 4096 bytes, as rosbag does, so that index_pos
    // can be rewritten in place.
    let padding = vec![b' '; HEADER_RECORD_LEN - 8 - header_len];
    let mut file = MAGIC.to_vec();
    file.extend(record(&header_fields, &padding));
    file.extend(body);
    std::fs::write(path, file).unwrap();
}

fn header(seq: u32, stamp_ns: u64, frame_id: &str) -> Vec<u8> {
    let mut p = seq.to_le_bytes().to_vec();
    p.extend(time_bytes(stamp_ns));
    p.extend((frame_id.len() as u32).to_le_bytes());
    p.extend(frame_id.as_bytes());
    p
}

fn string(s: &str) -> Vec<u8> {
    let mut p = (s.len() as u32).to_le_bytes().to_vec();
    p.extend(s.as_bytes());
    p
}

/// `sensor_msgs/Image` with `step` bytes per row (rows padded with zeros).
pub fn image(
    seq: u32,
    stamp_ns: u64,
    width: u32,
    height: u32,
    encoding: &str,
    step: u32,
    pixels: &[u8],
) -> Vec<u8> {
    let mut p = header(seq, stamp_ns, "0");
    p.extend(height.to_le_bytes());
    p.extend(width.to_le_bytes());
    p.extend(string(encoding));
    p.push(0);
    p.extend(step.to_le_bytes());
    let bytes_per_pixel = match encoding {
        "z16" | "16UC1" | "mono16" => 2,
        "rgba8" | "bgra8" => 4,
        _ => 3,
    };
    let row = width as usize * bytes_per_pixel;
    let mut data = Vec::new();
    for r in pixels.chunks(row) {
        data.extend(r);
        data.resize(data.len() + step as usize - row, 0);
    }
    p.extend((data.len() as u32).to_le_bytes());
    p.extend(data);
    p
}

/// `sensor_msgs/CameraInfo`; `k` = fx, fy, cx, cy with the first pixel's centre at 0.
pub fn camera_info(width: u32, height: u32, k: [f64; 4], model: &str, d: &[f64]) -> Vec<u8> {
    let mut p = header(0, 0, "0");
    p.extend(height.to_le_bytes());
    p.extend(width.to_le_bytes());
    p.extend(string(model));
    p.extend((d.len() as u32).to_le_bytes());
    for v in d {
        p.extend(v.to_le_bytes());
    }
    let [fx, fy, cx, cy] = k;
    let km = [fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0];
    let r = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0];
    let pm = [fx, 0.0, cx, 0.0, 0.0, fy, cy, 0.0, 0.0, 0.0, 1.0, 0.0];
    for v in km.iter().chain(&r).chain(&pm) {
        p.extend(v.to_le_bytes());
    }
    p.extend(0u32.to_le_bytes()); // binning_x
    p.extend(0u32.to_le_bytes()); // binning_y
    for _ in 0..4 {
        p.extend(0u32.to_le_bytes()); // roi x_offset, y_offset, height, width
    }
    p.push(0); // roi.do_rectify
    p
}

/// `geometry_msgs/Transform`.
pub fn transform(translation: [f64; 3], rotation_xyzw: [f64; 4]) -> Vec<u8> {
    translation
        .iter()
        .chain(&rotation_xyzw)
        .flat_map(|v| v.to_le_bytes())
        .collect()
}

pub fn float32(v: f32) -> Vec<u8> {
    v.to_le_bytes().to_vec()
}

/// The messages a RealSense recording opens with: depth units (millimetres), both streams'
/// intrinsics (`k` = fx, fy, cx, cy in OpenCV's convention, no distortion) and their identity
/// extrinsics.
pub fn realsense_header(width: u32, height: u32, k: [f64; 4]) -> Vec<Message> {
    let message = |topic: &str, datatype, payload| Message {
        topic: topic.into(),
        datatype,
        time_ns: 0,
        payload,
    };
    let identity = || transform([0.0; 3], [0.0, 0.0, 0.0, 1.0]);
    vec![
        message(
            "/device_0/sensor_0/option/Depth Units/value",
            "std_msgs/Float32",
            float32(0.001),
        ),
        message(
            "/device_0/sensor_0/Depth_0/info/camera_info",
            "sensor_msgs/CameraInfo",
            camera_info(width, height, k, "plumb_bob", &[0.0; 5]),
        ),
        message(
            "/device_0/sensor_1/Color_0/info/camera_info",
            "sensor_msgs/CameraInfo",
            camera_info(width, height, k, "plumb_bob", &[0.0; 5]),
        ),
        message(
            "/device_0/sensor_0/Depth_0/tf/0",
            "geometry_msgs/Transform",
            identity(),
        ),
        message(
            "/device_0/sensor_1/Color_0/tf/0",
            "geometry_msgs/Transform",
            identity(),
        ),
    ]
}

/// One RealSense frame: colour (rgb8) stamped `stamp_ns`, depth (z16, millimetres, little
/// endian bytes) 1 ms after it, both recorded at `stamp_ns`.
pub fn realsense_frame(
    seq: u32,
    stamp_ns: u64,
    width: u32,
    height: u32,
    rgb: &[u8],
    depth_le: &[u8],
) -> [Message; 2] {
    [
        Message {
            topic: "/device_0/sensor_1/Color_0/image/data".into(),
            datatype: "sensor_msgs/Image",
            time_ns: stamp_ns,
            payload: image(seq, stamp_ns, width, height, "rgb8", width * 3, rgb),
        },
        Message {
            topic: "/device_0/sensor_0/Depth_0/image/data".into(),
            datatype: "sensor_msgs/Image",
            time_ns: stamp_ns,
            payload: image(
                seq,
                stamp_ns + 1_000_000,
                width,
                height,
                "z16",
                width * 2,
                depth_le,
            ),
        },
    ]
}
