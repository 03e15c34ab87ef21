//! RealSense recordings → a watchlearn episode with depth registered to the colour camera.
//! Two containers, told apart by their first bytes: rosbag v1 (`.bag`, what the SDK and
//! `realsense-viewer` wrote up to 2.54) and ROS 2 bags in SQLite (`.db3` or a rosbag2 folder,
//! what they write since; `ros2.rs` reads those). Each reader turns its recording into
//! [`Streams`] — the two streams' calibration and their frames — and one implementation pairs,
//! registers and writes them.
//!
//! Topics used in v1 bags (`D`, `S`, `N` are indices; the first colour and first depth stream are taken):
//!
//! ```text
//! /device_D/sensor_S/Color_N/image/data         sensor_msgs/Image     rgb8 | bgr8 | rgba8 | bgra8
//! /device_D/sensor_S/Color_N/info/camera_info   sensor_msgs/CameraInfo
//! /device_D/sensor_S/Color_N/tf/R               geometry_msgs/Transform  reference R → colour
//! /device_D/sensor_S/Depth_N/image/data         sensor_msgs/Image     z16 | 16UC1 | mono16
//! /device_D/sensor_S/Depth_N/info/camera_info   sensor_msgs/CameraInfo
//! /device_D/sensor_S/Depth_N/tf/R               geometry_msgs/Transform  reference R → depth
//! /device_D/sensor_S/option/Depth_Units/value   std_msgs/Float32      metres per depth unit
//! ```
//!
//! The SDK stores each stream's extrinsic as the transform from its reference stream (usually
//! depth itself, so depth's is the identity) to the stream: `p_stream = R p_ref + t`. Depth →
//! colour is then `T_colour ∘ T_depth⁻¹`. CameraInfo's `K` uses pixel indices (the first pixel's
//! centre is 0); watchlearn puts pixel centres at +0.5, so `cx = K[2] + 0.5`, `cy = K[5] + 0.5`.
//!
//! Frames: every colour frame is paired with the depth frame nearest in time (header stamps);
//! a colour frame with no depth frame within half a colour period is left out and reported.
//! Frames the camera dropped are counted from gaps in the header sequence numbers (the SDK writes
//! its frame counter there), or in the stamps when those are all zero.
//!
//! Messages are held in memory until pairing is done (about 1.5 MB per 640×480 frame pair, so a
//! one-minute 30 Hz recording needs ~2.7 GB); demonstrations are seconds long.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::Read;
use std::path::{Path, PathBuf};

use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion};
use rosbag::{ChunkRecord, MessageRecord, RosBag};
use serde::Serialize;
use watchlearn_data::PoseRecord;
use watchlearn_data::{EpisodeWriter, FrameRecord};
use watchlearn_geometry::{CameraIntrinsics, Distortion, StreamModel, align_depth_to_color};

use crate::ros1::{CameraInfo, Image, Transform, decode_float32};
use crate::ros2::Pixels;
use crate::{InteropError, invalid};

/// What the imported episode is of, and how to name its camera.
#[derive(Debug, Clone)]
pub struct BagImportOptions {
    pub camera: String,
    pub task: String,
    pub embodiment: String,
    /// The colour camera's pose in the robot/world frame, when known (identity otherwise:
    /// tracked actions then come out in camera axes).
    pub camera_to_world: Option<PoseRecord>,
}

impl Default for BagImportOptions {
    fn default() -> Self {
        Self {
            camera: "realsense".into(),
            task: "unknown".into(),
            embodiment: "human".into(),
            camera_to_world: None,
        }
    }
}

/// Counts and choices made during import (also stored in the episode's `meta.json` config).
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct BagImportReport {
    /// The container: "rosbag v1" or "rosbag2 sqlite3".
    pub format: String,
    pub color_topic: String,
    pub depth_topic: String,
    /// v1: the chunks' compression (none, lz4, bz2); ROS 2: empty.
    pub chunk_compression: Vec<String>,
    pub color_messages: usize,
    pub depth_messages: usize,
    pub frames_written: usize,
    /// Colour frames left out: no depth frame within half a colour period.
    pub color_without_depth: usize,
    /// Depth frames no colour frame was paired with.
    pub depth_unused: usize,
    /// Frames the camera dropped (sequence or timestamp gaps).
    pub color_dropped: usize,
    pub depth_dropped: usize,
    /// Largest |colour stamp − depth stamp| among the written frames, ms.
    pub max_pair_offset_ms: f64,
    pub fps: f64,
    pub depth_units_m: f64,
    /// Depth-units option found in the bag (the SDK default 0.001 m is used otherwise).
    pub depth_units_recorded: bool,
}

#[derive(Debug, Default)]
struct StreamTopics {
    image: Option<String>,
    info: Option<String>,
    /// ROS 2: the SDK's String-encoded intrinsics, where no CameraInfo message is.
    info_text: Option<String>,
    tf: Option<String>,
    /// ROS 2: per frame, the camera's frame counter and time (String).
    metadata: Option<String>,
}

/// What a topic of a stream (`/device_D/sensor_S/<Kind>_N/<rest>`) carries.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Role {
    Image,
    Info,
    InfoText,
    Tf,
    Metadata,
}

fn v1_role(rest: &str) -> Option<Role> {
    match rest {
        "image/data" => Some(Role::Image),
        "info/camera_info" => Some(Role::Info),
        r if r.starts_with("tf/") => Some(Role::Tf),
        _ => None,
    }
}

fn ros2_role(rest: &str) -> Option<Role> {
    match rest {
        "image/data" | "image/data/compressed" | "image/data/compressedDepth" => Some(Role::Image),
        "image/camera_info" => Some(Role::Info),
        "camera_info" => Some(Role::InfoText),
        "image/metadata" => Some(Role::Metadata),
        r if r.starts_with("tf/") => Some(Role::Tf),
        _ => None,
    }
}

/// The first colour and the first depth stream of a recording's topics, and where its
/// depth units are.
struct TopicIndex {
    color_prefix: String,
    color: StreamTopics,
    depth_prefix: String,
    depth: StreamTopics,
    depth_units_topic: Option<String>,
}

fn index_topics<'a>(
    path: &Path,
    topics: impl Iterator<Item = &'a String>,
    role: fn(&str) -> Option<Role>,
    image_topic: &str,
) -> Result<TopicIndex, InteropError> {
    let mut streams: BTreeMap<(String, String), StreamTopics> = BTreeMap::new();
    let mut depth_units_topics = Vec::new();
    for topic in topics {
        if topic.contains("/option/") {
            let option = topic.split("/option/").nth(1).unwrap_or("");
            if option.replace(' ', "_") == "Depth_Units/value" {
                depth_units_topics.push(topic.clone());
            }
            continue;
        }
        let Some((kind, prefix, rest)) = split_stream_topic(topic) else {
            continue;
        };
        if kind != "Color" && kind != "Depth" {
            continue;
        }
        let Some(role) = role(rest) else {
            continue;
        };
        let entry = streams
            .entry((kind.to_string(), prefix.to_string()))
            .or_default();
        let slot = match role {
            Role::Image => &mut entry.image,
            Role::Info => &mut entry.info,
            Role::InfoText => &mut entry.info_text,
            Role::Tf => &mut entry.tf,
            Role::Metadata => &mut entry.metadata,
        };
        *slot = Some(topic.clone());
    }
    let mut pick = |kind: &str, name: &str| {
        let key = streams
            .iter()
            .find(|((k, _), s)| k == kind && s.image.is_some())
            .map(|(key, _)| key.clone())
            .ok_or_else(|| {
                invalid(
                    path,
                    format!(
                        "no {name} stream (/device_*/sensor_*/{kind}_*/{image_topic}) in the recording"
                    ),
                )
            })?;
        let topics = streams.remove(&key).expect("found above");
        Ok::<_, InteropError>((key.1, topics))
    };
    let (color_prefix, color) = pick("Color", "colour")?;
    let (depth_prefix, depth) = pick("Depth", "depth")?;
    let depth_sensor = sensor_prefix(&depth_prefix);
    let depth_units_topic = depth_units_topics
        .iter()
        .find(|t| t.starts_with(depth_sensor))
        .or(depth_units_topics.first())
        .cloned();
    Ok(TopicIndex {
        color_prefix,
        color,
        depth_prefix,
        depth,
        depth_units_topic,
    })
}

/// How a recording's image payloads decode.
enum Dialect {
    /// `sensor_msgs/Image`, ROS 1 serialisation.
    Ros1,
    /// CDR; each stream's message type (`Image` or `CompressedImage`).
    Ros2 {
        color_type: String,
        depth_type: String,
    },
}

impl Dialect {
    /// A colour frame's size and RGB8 pixels.
    fn color(&self, payload: &[u8]) -> Result<(u32, u32, Vec<u8>), String> {
        match self.pixels(payload, false)? {
            (w, h, Pixels::Rgb8(rgb)) => Ok((w, h, rgb)),
            _ => Err("decoded to depth, not colour".into()),
        }
    }

    /// A depth frame's size and raw 16-bit units.
    fn depth(&self, payload: &[u8]) -> Result<(u32, u32, Vec<u16>), String> {
        match self.pixels(payload, true)? {
            (w, h, Pixels::Depth16(depth)) => Ok((w, h, depth)),
            _ => Err("decoded to colour, not depth".into()),
        }
    }

    /// The frame's pixels: RGB8 for colour, raw units for depth, and the image's size.
    fn pixels(&self, payload: &[u8], depth: bool) -> Result<(u32, u32, Pixels), String> {
        match self {
            Self::Ros1 => {
                let image = Image::decode(payload).map_err(|e| e.to_string())?;
                let pixels = if depth {
                    Pixels::Depth16(image.to_depth_u16()?)
                } else {
                    Pixels::Rgb8(image.to_rgb8()?)
                };
                Ok((image.width, image.height, pixels))
            }
            Self::Ros2 {
                color_type,
                depth_type,
            } => {
                let kind = if depth { depth_type } else { color_type };
                let image = crate::ros2::decode_image(kind, payload, depth)?;
                Ok((image.width, image.height, image.pixels))
            }
        }
    }
}

/// A recording's colour and depth streams: calibration, and the frames in time order with
/// their payloads still encoded.
struct Streams {
    format: &'static str,
    /// `meta.json`'s `import.from`.
    from: &'static str,
    chunk_compression: Vec<String>,
    color_topic: String,
    depth_topic: String,
    color_model: StreamModel,
    depth_model: StreamModel,
    depth_to_color: Isometry3<f64>,
    depth_units_m: f64,
    depth_units_recorded: bool,
    color_frames: Vec<Frame>,
    depth_frames: Vec<Frame>,
    dialect: Dialect,
}

/// One image message's header stamp (ns), sequence number and payload.
struct Frame {
    stamp_ns: u64,
    seq: u32,
    payload: Vec<u8>,
}

/// Reads the bag header's `index_pos` so that a truncated or never-indexed bag is reported
/// instead of reaching the `rosbag` crate, which slices its memory map up to that offset.
fn check_bag_header(path: &Path) -> Result<(), InteropError> {
    let mut file = File::open(path).map_err(|e| invalid(path, e.to_string()))?;
    let len = file
        .metadata()
        .map_err(|e| invalid(path, e.to_string()))?
        .len();
    let mut head = vec![0u8; 4096.min(len as usize)];
    file.read_exact(&mut head)
        .map_err(|e| invalid(path, e.to_string()))?;
    const MAGIC: &[u8] = b"#ROSBAG V2.0\n";
    if !head.starts_with(MAGIC) {
        return Err(invalid(
            path,
            "not a RealSense recording: neither a rosbag v1 file (#ROSBAG V2.0, .bag) nor a \
             ROS 2 bag (SQLite, .db3)",
        ));
    }
    let u32_at = |at: usize| -> Option<usize> {
        head.get(at..at + 4)
            .map(|b| u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as usize)
    };
    let truncated = || invalid(path, "truncated inside the bag header");
    let header_len = u32_at(MAGIC.len()).ok_or_else(truncated)?;
    let mut at = MAGIC.len() + 4;
    let end = at + header_len;
    let mut index_pos = None;
    while at < end {
        let field_len = u32_at(at).ok_or_else(truncated)?;
        let field = head.get(at + 4..at + 4 + field_len).ok_or_else(truncated)?;
        if let Some(value) = field.strip_prefix(b"index_pos=")
            && value.len() == 8
        {
            let mut b = [0u8; 8];
            b.copy_from_slice(value);
            index_pos = Some(u64::from_le_bytes(b));
        }
        at += 4 + field_len;
    }
    let data_len = u32_at(end).ok_or_else(truncated)?;
    let chunks_start = (end + 4 + data_len) as u64;
    match index_pos {
        None => Err(invalid(path, "bag header has no index_pos")),
        Some(0) => Err(invalid(
            path,
            "bag was never indexed (recording interrupted?); `rosbag reindex` can repair it",
        )),
        Some(pos) if pos > len => Err(invalid(
            path,
            format!(
                "truncated: the index starts at byte {pos} but the file has {len} bytes \
                 (copy interrupted?)"
            ),
        )),
        Some(pos) if pos < chunks_start => Err(invalid(
            path,
            format!("bag header: index_pos {pos} lies inside the header (ends at {chunks_start})"),
        )),
        Some(_) => Ok(()),
    }
}

/// `/device_D/sensor_S/Color_N/...` → ("Color", "/device_D/sensor_S/Color_N", rest).
fn split_stream_topic(topic: &str) -> Option<(&str, &str, &str)> {
    let mut parts = topic.trim_start_matches('/').splitn(4, '/');
    let (device, sensor, stream) = (parts.next()?, parts.next()?, parts.next()?);
    let rest = parts.next().unwrap_or("");
    if !device.starts_with("device_") || !sensor.starts_with("sensor_") {
        return None;
    }
    let kind = stream.rsplit_once('_').map(|(k, _)| k)?;
    let prefix_len = 1 + device.len() + 1 + sensor.len() + 1 + stream.len();
    Some((kind, &topic[..prefix_len.min(topic.len())], rest))
}

fn sensor_prefix(stream_prefix: &str) -> &str {
    stream_prefix.rsplit_once('/').map_or("", |(p, _)| p)
}

fn pose_from_transform(t: &Transform) -> Result<Isometry3<f64>, String> {
    let [x, y, z, w] = t.rotation_xyzw;
    let norm = (x * x + y * y + z * z + w * w).sqrt();
    if !(norm.is_finite() && (norm - 1.0).abs() < 1e-3)
        || t.translation.iter().any(|v| !v.is_finite())
    {
        return Err(format!(
            "extrinsic is not a rigid transform (quaternion norm {norm})"
        ));
    }
    Ok(Isometry3::from_parts(
        Translation3::new(t.translation[0], t.translation[1], t.translation[2]),
        UnitQuaternion::from_quaternion(Quaternion::new(w, x, y, z)),
    ))
}

fn stream_model(info: &CameraInfo, topic: &str, path: &Path) -> Result<StreamModel, InteropError> {
    let intrinsics = CameraIntrinsics {
        fx: info.k[0],
        fy: info.k[4],
        cx: info.k[2] + 0.5,
        cy: info.k[5] + 0.5,
        width: info.width,
        height: info.height,
    };
    intrinsics
        .validate()
        .map_err(|e| invalid(path, format!("{topic}: {e}")))?;
    let distortion = Distortion::from_camera_info(&info.distortion_model, &info.d)
        .map_err(|e| invalid(path, format!("{topic}: {e}")))?;
    Ok(StreamModel {
        intrinsics,
        distortion,
    })
}

/// Dropped frames: sequence-number gaps, or stamp gaps over 1.5 periods when seqs are unused.
fn dropped(frames: &[Frame]) -> usize {
    if frames.len() < 2 {
        return 0;
    }
    if frames.iter().any(|f| f.seq != 0) {
        return frames
            .windows(2)
            .map(|w| w[1].seq.saturating_sub(w[0].seq).saturating_sub(1) as usize)
            .sum();
    }
    let period = median_period_ns(frames) as f64;
    if period <= 0.0 {
        return 0;
    }
    frames
        .windows(2)
        .map(|w| {
            let gap = (w[1].stamp_ns - w[0].stamp_ns) as f64 / period;
            if gap > 1.5 {
                gap.round() as usize - 1
            } else {
                0
            }
        })
        .sum()
}

fn median_period_ns(frames: &[Frame]) -> u64 {
    let mut gaps: Vec<u64> = frames
        .windows(2)
        .map(|w| w[1].stamp_ns.saturating_sub(w[0].stamp_ns))
        .collect();
    if gaps.is_empty() {
        return 0;
    }
    gaps.sort_unstable();
    gaps[gaps.len() / 2]
}

/// Imports the recording at `bag_path` (a v1 `.bag`, a ROS 2 `.db3` or a rosbag2 folder) into
/// a new episode at `out` (created atomically: nothing appears unless the whole import
/// succeeds). `progress(done, total)` is called once per written frame.
pub fn import_bag(
    bag_path: &Path,
    out: &Path,
    options: &BagImportOptions,
    progress: &mut dyn FnMut(usize, usize),
) -> Result<(PathBuf, BagImportReport), InteropError> {
    let streams = if crate::ros2::is_ros2_bag(bag_path) {
        read_ros2(bag_path)?
    } else {
        read_v1(bag_path)?
    };
    write_episode(bag_path, out, options, streams, progress)
}

/// The first message of `topic`, or an error naming what is missing.
fn first_payload<'m>(
    path: &Path,
    messages: &'m BTreeMap<String, Vec<(u64, Vec<u8>)>>,
    topic: &Option<String>,
    what: &str,
    stream: &str,
) -> Result<&'m [u8], InteropError> {
    topic
        .as_ref()
        .and_then(|t| messages.get(t))
        .and_then(|m| m.first())
        .map(|(_, p)| p.as_slice())
        .ok_or_else(|| invalid(path, format!("no {what} for {stream}")))
}

fn decode_err(path: &Path, topic: &str, e: &dyn std::fmt::Display) -> InteropError {
    invalid(path, format!("{topic}: {e}"))
}

fn check_depth_units(path: &Path, topic: &str, units: f64) -> Result<f64, InteropError> {
    if !(units.is_finite() && units > 0.0 && units < 1.0) {
        return Err(invalid(path, format!("{topic}: depth units {units} m")));
    }
    Ok(units)
}

/// A header stamp, or the bag's record time where the recorder left the stamp zero.
fn stamp_or(stamp_ns: u64, record_time: u64) -> u64 {
    if stamp_ns != 0 { stamp_ns } else { record_time }
}

/// One stream's image messages as frames sorted by stamp; `seq_and_stamp(record time,
/// payload)` reads a frame's sequence number and stamp (ns) without decoding its pixels.
fn frames_in_time_order(
    records: Vec<(u64, Vec<u8>)>,
    seq_and_stamp: impl Fn(u64, &[u8]) -> Result<(u32, u64), InteropError>,
) -> Result<Vec<Frame>, InteropError> {
    let mut frames = Vec::with_capacity(records.len());
    for (record_time, payload) in records {
        let (seq, stamp_ns) = seq_and_stamp(record_time, &payload)?;
        frames.push(Frame {
            stamp_ns,
            seq,
            payload,
        });
    }
    frames.sort_by_key(|f| f.stamp_ns);
    Ok(frames)
}

/// A rosbag v1 recording.
fn read_v1(bag_path: &Path) -> Result<Streams, InteropError> {
    check_bag_header(bag_path)?;
    let bag = RosBag::new(bag_path).map_err(|e| invalid(bag_path, e.to_string()))?;

    // One pass over the chunks: connections, then every message of the topics we need.
    let mut topic_of: BTreeMap<u32, String> = BTreeMap::new();
    let mut messages: BTreeMap<String, Vec<(u64, Vec<u8>)>> = BTreeMap::new();
    let mut compression = Vec::new();
    for (chunk_index, record) in bag.chunk_records().enumerate() {
        let record =
            record.map_err(|e| invalid(bag_path, format!("chunk record {chunk_index}: {e}")))?;
        let ChunkRecord::Chunk(chunk) = record else {
            continue;
        };
        let name = format!("{:?}", chunk.compression).to_lowercase();
        if !compression.contains(&name) {
            compression.push(name);
        }
        for message in chunk.messages() {
            match message
                .map_err(|e| invalid(bag_path, format!("chunk record {chunk_index}: {e}")))?
            {
                MessageRecord::Connection(c) => {
                    topic_of.insert(c.id, c.topic.to_string());
                }
                MessageRecord::MessageData(m) => {
                    let topic = topic_of.get(&m.conn_id).ok_or_else(|| {
                        invalid(
                            bag_path,
                            format!("message on connection {} before its definition", m.conn_id),
                        )
                    })?;
                    messages
                        .entry(topic.clone())
                        .or_default()
                        .push((m.time, m.data.to_vec()));
                }
            }
        }
    }

    let index = index_topics(bag_path, messages.keys(), v1_role, "image/data")?;
    let (color, depth) = (&index.color, &index.depth);
    let (color_prefix, depth_prefix) = (&index.color_prefix, &index.depth_prefix);
    let info = |s: &StreamTopics, prefix: &str| -> Result<StreamModel, InteropError> {
        let payload = first_payload(bag_path, &messages, &s.info, "camera_info", prefix)?;
        let info = CameraInfo::decode(payload)
            .map_err(|e| decode_err(bag_path, s.info.as_deref().unwrap_or(""), &e))?;
        stream_model(&info, prefix, bag_path)
    };
    let color_model = info(color, color_prefix)?;
    let depth_model = info(depth, depth_prefix)?;
    let extrinsic = |s: &StreamTopics, prefix: &str| -> Result<Isometry3<f64>, InteropError> {
        let payload = first_payload(bag_path, &messages, &s.tf, "extrinsics (tf)", prefix)?;
        let tf = Transform::decode(payload).map_err(|e| decode_err(bag_path, prefix, &e))?;
        pose_from_transform(&tf).map_err(|e| decode_err(bag_path, prefix, &e))
    };
    let depth_to_color =
        extrinsic(color, color_prefix)? * extrinsic(depth, depth_prefix)?.inverse();
    let (depth_units_m, depth_units_recorded) = match &index.depth_units_topic {
        Some(topic) => {
            let payload = &messages[topic][0].1;
            let units = decode_float32(payload).map_err(|e| decode_err(bag_path, topic, &e))?;
            (check_depth_units(bag_path, topic, f64::from(units))?, true)
        }
        None => (0.001, false),
    };

    // Image headers (stamp, seq) in time order; payloads kept for decoding at write time.
    let frames_of = |topic: &str, records| {
        frames_in_time_order(records, |record_time, payload| {
            let header = Image::decode(payload)
                .map_err(|e| decode_err(bag_path, topic, &e))?
                .header;
            Ok((header.seq, stamp_or(header.stamp_ns, record_time)))
        })
    };
    let color_topic = color.image.clone().unwrap_or_default();
    let depth_topic = depth.image.clone().unwrap_or_default();
    let color_records = messages.remove(&color_topic).unwrap_or_default();
    let depth_records = messages.remove(&depth_topic).unwrap_or_default();
    drop(messages);
    Ok(Streams {
        format: "rosbag v1",
        from: "realsense_bag",
        chunk_compression: compression,
        color_frames: frames_of(&color_topic, color_records)?,
        depth_frames: frames_of(&depth_topic, depth_records)?,
        color_topic,
        depth_topic,
        color_model,
        depth_model,
        depth_to_color,
        depth_units_m,
        depth_units_recorded,
        dialect: Dialect::Ros1,
    })
}

/// A ROS 2 recording (`ros2.rs` has the topics and what the SDK writes in them).
fn read_ros2(bag_path: &Path) -> Result<Streams, InteropError> {
    use crate::ros2;
    let ros2::Ros2Messages {
        mut messages,
        types,
        ..
    } = ros2::read_messages(bag_path)?;
    let index = index_topics(
        bag_path,
        messages.keys(),
        ros2_role,
        "image/data[/compressed|/compressedDepth]",
    )?;
    let (color, depth) = (&index.color, &index.depth);
    let (color_prefix, depth_prefix) = (&index.color_prefix, &index.depth_prefix);
    let text = |topic: &str, payload: &[u8]| {
        ros2::decode_string(payload).map_err(|e| decode_err(bag_path, topic, &e))
    };
    let info = |s: &StreamTopics, prefix: &str| -> Result<StreamModel, InteropError> {
        let info = if s.info.is_some() {
            let payload = first_payload(bag_path, &messages, &s.info, "camera_info", prefix)?;
            ros2::decode_camera_info(payload)
                .map_err(|e| decode_err(bag_path, s.info.as_deref().unwrap_or(""), &e))?
        } else {
            let topic = s.info_text.as_deref().unwrap_or("");
            let payload = first_payload(bag_path, &messages, &s.info_text, "camera_info", prefix)?;
            ros2::parse_intrinsics_text(&text(topic, payload)?)
                .map_err(|e| decode_err(bag_path, topic, &e))?
        };
        stream_model(&info, prefix, bag_path)
    };
    let color_model = info(color, color_prefix)?;
    let depth_model = info(depth, depth_prefix)?;
    let extrinsic = |s: &StreamTopics, prefix: &str| -> Result<Isometry3<f64>, InteropError> {
        let topic = s.tf.as_deref().unwrap_or("");
        let payload = first_payload(bag_path, &messages, &s.tf, "extrinsics (tf)", prefix)?;
        ros2::parse_extrinsic_text(&text(topic, payload)?)
            .map_err(|e| decode_err(bag_path, topic, &e))
    };
    let depth_to_color =
        extrinsic(color, color_prefix)? * extrinsic(depth, depth_prefix)?.inverse();
    let (depth_units_m, depth_units_recorded) = match &index.depth_units_topic {
        Some(topic) => {
            let value = text(topic, &messages[topic][0].1)?;
            let units = value.trim().parse::<f64>().map_err(|_| {
                invalid(
                    bag_path,
                    format!("{topic}: depth units \"{value}\" is not a number"),
                )
            })?;
            (check_depth_units(bag_path, topic, units)?, true)
        }
        None => (0.001, false),
    };

    // The camera's frame time and counter from each frame's metadata (same bag timestamp);
    // the header stamp (the writing time) where a frame has none.
    let metadata_of = |s: &StreamTopics| -> BTreeMap<u64, (u32, u64)> {
        s.metadata
            .as_ref()
            .and_then(|t| messages.get(t))
            .into_iter()
            .flatten()
            .filter_map(|(time, payload)| {
                let text = ros2::decode_string(payload).ok()?;
                Some((*time, ros2::parse_frame_metadata(&text)?))
            })
            .collect()
    };
    let (color_metadata, depth_metadata) = (metadata_of(color), metadata_of(depth));
    let color_topic = color.image.clone().unwrap_or_default();
    let depth_topic = depth.image.clone().unwrap_or_default();
    let kind_of = |topic: &str| types.get(topic).cloned().unwrap_or_default();
    let (color_type, depth_type) = (kind_of(&color_topic), kind_of(&depth_topic));
    let frames_of = |topic: &str, kind: &str, metadata: &BTreeMap<u64, (u32, u64)>, records| {
        frames_in_time_order(records, |record_time, payload| {
            match metadata.get(&record_time) {
                Some(&(number, stamp)) => Ok((number, stamp)),
                None => {
                    let header = ros2::image_header(kind, payload)
                        .map_err(|e| decode_err(bag_path, topic, &e))?;
                    Ok((0, stamp_or(header.stamp_ns, record_time)))
                }
            }
        })
    };
    let color_records = messages.remove(&color_topic).unwrap_or_default();
    let depth_records = messages.remove(&depth_topic).unwrap_or_default();
    drop(messages);
    Ok(Streams {
        format: "rosbag2 sqlite3",
        from: "realsense_ros2_bag",
        chunk_compression: Vec::new(),
        color_frames: frames_of(&color_topic, &color_type, &color_metadata, color_records)?,
        depth_frames: frames_of(&depth_topic, &depth_type, &depth_metadata, depth_records)?,
        color_topic,
        depth_topic,
        color_model,
        depth_model,
        depth_to_color,
        depth_units_m,
        depth_units_recorded,
        dialect: Dialect::Ros2 {
            color_type,
            depth_type,
        },
    })
}

/// Pairs each colour frame with the nearest depth frame, registers depth to colour and writes
/// the episode: the same for every container.
fn write_episode(
    bag_path: &Path,
    out: &Path,
    options: &BagImportOptions,
    streams: Streams,
    progress: &mut dyn FnMut(usize, usize),
) -> Result<(PathBuf, BagImportReport), InteropError> {
    let Streams {
        format,
        from,
        chunk_compression,
        color_topic,
        depth_topic,
        color_model,
        depth_model,
        depth_to_color,
        depth_units_m,
        depth_units_recorded,
        color_frames,
        depth_frames,
        dialect,
    } = streams;
    let period_ns = median_period_ns(&color_frames);
    let max_offset_ns = if period_ns > 0 {
        period_ns / 2
    } else {
        u64::MAX
    };
    let mut pairs = Vec::new();
    let mut used_depth = vec![false; depth_frames.len()];
    for (ci, c) in color_frames.iter().enumerate() {
        let nearest = depth_frames
            .iter()
            .enumerate()
            .min_by_key(|(_, d)| d.stamp_ns.abs_diff(c.stamp_ns));
        if let Some((di, d)) = nearest
            && d.stamp_ns.abs_diff(c.stamp_ns) <= max_offset_ns
        {
            pairs.push((ci, di));
            used_depth[di] = true;
        }
    }
    if pairs.is_empty() {
        return Err(invalid(
            bag_path,
            format!(
                "no colour frame has a depth frame within half a frame period ({} colour, {} depth frames)",
                color_frames.len(),
                depth_frames.len()
            ),
        ));
    }

    let fps = if period_ns > 0 {
        (1e9 / period_ns as f64 * 100.0).round() / 100.0
    } else {
        0.0
    };
    let mut report = BagImportReport {
        format: format.into(),
        color_topic: color_topic.clone(),
        depth_topic: depth_topic.clone(),
        chunk_compression,
        color_messages: color_frames.len(),
        depth_messages: depth_frames.len(),
        frames_written: 0,
        color_without_depth: color_frames.len() - pairs.len(),
        depth_unused: used_depth.iter().filter(|u| !**u).count(),
        color_dropped: dropped(&color_frames),
        depth_dropped: dropped(&depth_frames),
        max_pair_offset_ms: 0.0,
        fps,
        depth_units_m,
        depth_units_recorded,
    };

    let (cw, ch) = (color_model.intrinsics.width, color_model.intrinsics.height);
    let (dw, dh) = (depth_model.intrinsics.width, depth_model.intrinsics.height);
    let mut writer = EpisodeWriter::create(out)?;
    let t0 = color_frames[pairs[0].0].stamp_ns;
    for (n, &(ci, di)) in pairs.iter().enumerate() {
        let (c, d) = (&color_frames[ci], &depth_frames[di]);
        let frame_err = |topic: &str, seq: u32, e: String| {
            invalid(bag_path, format!("{topic}: frame seq {seq}: {e}"))
        };
        let (color_w, color_h, rgb) = dialect
            .color(&c.payload)
            .map_err(|e| frame_err(&color_topic, c.seq, e))?;
        let (depth_w, depth_h, raw_depth) = dialect
            .depth(&d.payload)
            .map_err(|e| frame_err(&depth_topic, d.seq, e))?;
        if (color_w, color_h) != (cw, ch) {
            return Err(frame_err(
                &color_topic,
                c.seq,
                format!("{color_w}×{color_h} image, camera_info says {cw}×{ch}"),
            ));
        }
        if (depth_w, depth_h) != (dw, dh) {
            return Err(frame_err(
                &depth_topic,
                d.seq,
                format!("{depth_w}×{depth_h} image, camera_info says {dw}×{dh}"),
            ));
        }
        let aligned = align_depth_to_color(
            &raw_depth,
            &depth_model,
            depth_units_m,
            &color_model,
            &depth_to_color,
        );
        let rgb = image::RgbImage::from_raw(cw, ch, rgb).expect("size checked above");
        let aligned = image::ImageBuffer::from_raw(cw, ch, aligned).expect("colour-sized");
        writer.write_images(&options.camera, &rgb, &aligned, None)?;
        let offset_ms = c.stamp_ns.abs_diff(d.stamp_ns) as f64 / 1e6;
        report.max_pair_offset_ms = report.max_pair_offset_ms.max(offset_ms);
        writer.push_frame(FrameRecord {
            time_s: (c.stamp_ns - t0) as f64 / 1e9,
            stamps_ns: [
                ("color".to_string(), c.stamp_ns),
                ("depth".to_string(), d.stamp_ns),
            ]
            .into_iter()
            .collect(),
            ..FrameRecord::default()
        })?;
        progress(n + 1, pairs.len());
    }
    report.frames_written = pairs.len();

    let meta = crate::recording_meta(
        &options.camera,
        &options.task,
        &options.embodiment,
        options.camera_to_world,
        color_model.intrinsics,
        fps,
        serde_json::json!({
            "import": {
                "from": from,
                "file": bag_path.display().to_string(),
                "color_distortion": color_model.distortion,
                "depth_intrinsics": depth_model.intrinsics,
                "depth_distortion": depth_model.distortion,
                "depth_to_color": PoseRecord::from_isometry(&depth_to_color),
                "depth_registered_to": "color",
                "report": report,
            }
        }),
    );
    let dir = writer.finish(meta)?;
    Ok((dir, report))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stream_topics_split_into_kind_prefix_and_rest() {
        assert_eq!(
            split_stream_topic("/device_0/sensor_1/Color_0/image/data"),
            Some(("Color", "/device_0/sensor_1/Color_0", "image/data"))
        );
        assert_eq!(
            split_stream_topic("/device_0/sensor_0/Depth_0/tf/0"),
            Some(("Depth", "/device_0/sensor_0/Depth_0", "tf/0"))
        );
        assert_eq!(split_stream_topic("/file_version"), None);
        assert_eq!(
            sensor_prefix("/device_0/sensor_0/Depth_0"),
            "/device_0/sensor_0"
        );
    }

    #[test]
    fn drops_come_from_sequence_gaps_or_stamp_gaps() {
        let f = |stamp_ns, seq| Frame {
            stamp_ns,
            seq,
            payload: Vec::new(),
        };
        assert_eq!(dropped(&[f(0, 1), f(50, 2), f(100, 5), f(150, 6)]), 2);
        assert_eq!(dropped(&[f(0, 0), f(50, 0), f(200, 0), f(250, 0)]), 2);
    }
}
