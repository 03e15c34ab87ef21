//! ROS 2 bags as today's RealSense SDK writes them (`rs.recorder`, `realsense-viewer` 2.55+):
//! a SQLite database (`.db3`, or a rosbag2 folder with `metadata.yaml` and its `.db3` files)
//! whose `messages` table holds CDR-encoded messages. This module reads the container and the
//! messages; pairing, registration and writing are the v1 path's (`bag.rs`).
//!
//! Topics used (besides the v1 names' structure `/device_D/sensor_S/<Kind>_N/…`):
//!
//! ```text
//! …/Color_N/image/data/compressed       sensor_msgs/msg/CompressedImage  "rgb8; png compressed bgr8"
//! …/Depth_N/image/data/compressedDepth  sensor_msgs/msg/CompressedImage  "16UC1; compressedDepth png"
//! …/<Kind>_N/image/data                 sensor_msgs/msg/Image            (raw, where a recorder wrote it)
//! …/<Kind>_N/image/camera_info          sensor_msgs/msg/CameraInfo
//! …/<Kind>_N/camera_info                std_msgs/msg/String  "width=..;height=..;fx=..;ppx=..;fy=..;ppy=..;model=..;coeffs=.."
//! …/<Kind>_N/image/metadata             std_msgs/msg/String  "Frame number=N;…;timestamp=MS;…"
//! …/<Kind>_N/tf/ref_R                   std_msgs/msg/String  "rotation=9 numbers;translation=3 numbers"
//! …/sensor_S/option/Depth_Units/value   std_msgs/msg/String  "0.001000"
//! ```
//!
//! What the SDK writes, checked on recordings it made (`scripts/reference/realsense_db3.py`):
//! the PNG of a compressed colour image holds true colour (its "rgb8; png compressed bgr8" says
//! image_transport went through bgr8 on the way, which the encoder undoes); `compressedDepth` data is image_transport's
//! 12-byte header (format, two depth parameters) and a 16-bit PNG of the raw depth units; the
//! header stamps of image messages are the writing time, while the camera's own frame time and
//! counter are in the frame's metadata message (same bag timestamp), which is what frames are
//! paired and drops counted by; the `tf` rotation is the SDK's `rs2_extrinsics` array,
//! column-major, from the reference stream to this one.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use byteorder::{BigEndian, LittleEndian};
use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion};
use serde::Deserialize;

use crate::ros1::{CameraInfo as Ros1CameraInfo, Header as Ros1Header, Image as RawImage};
use crate::{InteropError, invalid};

/// The first bytes of every SQLite 3 database.
pub const SQLITE_MAGIC: &[u8; 16] = b"SQLite format 3\0";

/// Whether `path` is a ROS 2 bag: a SQLite file, or a folder with `metadata.yaml`.
pub fn is_ros2_bag(path: &Path) -> bool {
    if path.is_dir() {
        return path.join("metadata.yaml").is_file();
    }
    let mut head = [0u8; 16];
    std::fs::File::open(path)
        .and_then(|mut f| std::io::Read::read_exact(&mut f, &mut head))
        .is_ok_and(|()| &head == SQLITE_MAGIC)
}

/// Every message of a ROS 2 bag by topic: (bag timestamp ns, CDR payload), in time order; and
/// each topic's type.
#[derive(Debug)]
pub struct Ros2Messages {
    pub messages: BTreeMap<String, Vec<(u64, Vec<u8>)>>,
    pub types: BTreeMap<String, String>,
    pub files: Vec<PathBuf>,
}

#[derive(Deserialize)]
struct Metadata {
    rosbag2_bagfile_information: BagInformation,
}

#[derive(Deserialize)]
struct BagInformation {
    storage_identifier: String,
    #[serde(default)]
    relative_file_paths: Vec<String>,
}

/// The `.db3` files of a rosbag2 folder, from its `metadata.yaml`.
fn folder_files(dir: &Path) -> Result<Vec<PathBuf>, InteropError> {
    let path = dir.join("metadata.yaml");
    let text = std::fs::read_to_string(&path).map_err(|e| invalid(&path, e.to_string()))?;
    let meta: Metadata = serde_norway::from_str(&text)
        .map_err(|e| invalid(&path, format!("not a rosbag2 metadata file: {e}")))?;
    let info = meta.rosbag2_bagfile_information;
    if info.storage_identifier != "sqlite3" {
        return Err(invalid(
            &path,
            format!(
                "storage '{}' is not supported (sqlite3 is: convert with `ros2 bag convert`)",
                info.storage_identifier
            ),
        ));
    }
    if info.relative_file_paths.is_empty() {
        return Err(invalid(&path, "lists no storage files"));
    }
    Ok(info
        .relative_file_paths
        .iter()
        .map(|f| dir.join(f))
        .collect())
}

/// Reads every message of the bag at `path` (a `.db3` file or a rosbag2 folder).
pub fn read_messages(path: &Path) -> Result<Ros2Messages, InteropError> {
    let files = if path.is_dir() {
        folder_files(path)?
    } else {
        vec![path.to_path_buf()]
    };
    let mut out = Ros2Messages {
        messages: BTreeMap::new(),
        types: BTreeMap::new(),
        files: files.clone(),
    };
    for file in &files {
        read_db3(file, &mut out)?;
    }
    for list in out.messages.values_mut() {
        list.sort_by_key(|(t, _)| *t);
    }
    Ok(out)
}

fn read_db3(path: &Path, out: &mut Ros2Messages) -> Result<(), InteropError> {
    let fail = |e: rusqlite::Error| invalid(path, format!("not a readable ROS 2 bag: {e}"));
    if !is_ros2_bag(path) {
        return Err(invalid(path, "not a SQLite file (a ROS 2 bag's .db3)"));
    }
    let db = rusqlite::Connection::open_with_flags(
        path,
        rusqlite::OpenFlags::SQLITE_OPEN_READ_ONLY | rusqlite::OpenFlags::SQLITE_OPEN_NO_MUTEX,
    )
    .map_err(fail)?;
    let mut topics: BTreeMap<i64, (String, String)> = BTreeMap::new();
    {
        let mut statement = db
            .prepare("SELECT id, name, type, serialization_format FROM topics")
            .map_err(fail)?;
        let rows = statement
            .query_map([], |r| {
                Ok((
                    r.get::<_, i64>(0)?,
                    r.get::<_, String>(1)?,
                    r.get::<_, String>(2)?,
                    r.get::<_, String>(3)?,
                ))
            })
            .map_err(fail)?;
        for row in rows {
            let (id, name, kind, format) = row.map_err(fail)?;
            if format != "cdr" {
                return Err(invalid(
                    path,
                    format!("topic {name}: serialization '{format}' (only cdr is read)"),
                ));
            }
            out.types.insert(name.clone(), kind.clone());
            topics.insert(id, (name, kind));
        }
    }
    let mut statement = db
        .prepare("SELECT topic_id, timestamp, data FROM messages ORDER BY timestamp, id")
        .map_err(fail)?;
    let rows = statement
        .query_map([], |r| {
            Ok((
                r.get::<_, i64>(0)?,
                r.get::<_, i64>(1)?,
                r.get::<_, Vec<u8>>(2)?,
            ))
        })
        .map_err(fail)?;
    for row in rows {
        let (topic_id, stamp, data) = row.map_err(fail)?;
        let (name, _) = topics.get(&topic_id).ok_or_else(|| {
            invalid(
                path,
                format!("a message of topic id {topic_id}, which the topics table lacks"),
            )
        })?;
        out.messages
            .entry(name.clone())
            .or_default()
            .push((u64::try_from(stamp).unwrap_or(0), data));
    }
    Ok(())
}

/// Why a CDR payload could not be decoded: the message type and the reason.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{message}: {reason}")]
pub struct CdrError {
    pub message: &'static str,
    pub reason: String,
}

/// A CDR payload (4-byte encapsulation header, then the data) as `T`.
fn decode<'a, T: Deserialize<'a>>(message: &'static str, payload: &'a [u8]) -> Result<T, CdrError> {
    let fail = |reason: String| CdrError { message, reason };
    let Some((header, data)) = payload.split_first_chunk::<4>() else {
        return Err(fail(format!(
            "{} bytes: shorter than the CDR encapsulation header",
            payload.len()
        )));
    };
    let decoded = match header[..2] {
        [0, 1] => cdr_encoding::from_bytes::<T, LittleEndian>(data),
        [0, 0] => cdr_encoding::from_bytes::<T, BigEndian>(data),
        _ => {
            return Err(fail(format!(
                "encapsulation {:02x}{:02x} is not plain CDR",
                header[0], header[1]
            )));
        }
    };
    decoded.map(|(t, _)| t).map_err(|e| fail(e.to_string()))
}

#[derive(Deserialize)]
struct Time {
    sec: i32,
    nanosec: u32,
}

#[derive(Deserialize)]
struct Header {
    stamp: Time,
    frame_id: String,
}

impl Header {
    fn to_ros1(&self) -> Ros1Header {
        Ros1Header {
            seq: 0,
            stamp_ns: u64::try_from(self.stamp.sec).unwrap_or(0) * 1_000_000_000
                + u64::from(self.stamp.nanosec),
            frame_id: self.frame_id.clone(),
        }
    }
}

#[derive(Deserialize)]
struct CompressedImage<'a> {
    header: Header,
    format: String,
    #[serde(borrow)]
    data: &'a [u8],
}

#[derive(Deserialize)]
struct Image<'a> {
    header: Header,
    height: u32,
    width: u32,
    encoding: String,
    is_bigendian: u8,
    step: u32,
    #[serde(borrow)]
    data: &'a [u8],
}

#[derive(Deserialize)]
struct CameraInfo {
    header: Header,
    height: u32,
    width: u32,
    distortion_model: String,
    d: Vec<f64>,
    k: [f64; 9],
}

#[derive(Deserialize)]
struct StringMessage {
    data: String,
}

/// `std_msgs/msg/String`'s text.
pub fn decode_string(payload: &[u8]) -> Result<String, CdrError> {
    Ok(decode::<StringMessage>("std_msgs/msg/String", payload)?.data)
}

/// `sensor_msgs/msg/CameraInfo`, in the v1 decoder's type (the fields after `K` unread).
pub fn decode_camera_info(payload: &[u8]) -> Result<Ros1CameraInfo, CdrError> {
    let info: CameraInfo = decode("sensor_msgs/msg/CameraInfo", payload)?;
    Ok(Ros1CameraInfo {
        header: info.header.to_ros1(),
        height: info.height,
        width: info.width,
        distortion_model: info.distortion_model,
        d: info.d,
        k: info.k,
    })
}

/// The SDK's String-encoded intrinsics ("width=64;height=48;fx=…;ppx=…;fy=…;ppy=…;model=Brown
/// Conrady;coeffs=0,0,0,0,0"), as a CameraInfo (`K` with `ppx`, `ppy` as the principal point).
pub fn parse_intrinsics_text(text: &str) -> Result<Ros1CameraInfo, String> {
    let fields = key_values(text);
    let number = |key: &str| -> Result<f64, String> {
        fields
            .get(key)
            .ok_or_else(|| format!("no {key}= in \"{text}\""))?
            .parse::<f64>()
            .map_err(|_| format!("{key}= is not a number in \"{text}\""))
    };
    let whole = |key: &str| -> Result<u32, String> {
        let v = number(key)?;
        if v.fract() != 0.0 || !(1.0..=65535.0).contains(&v) {
            return Err(format!("{key}={v}: not an image size"));
        }
        Ok(v as u32)
    };
    let model = fields.get("model").copied().unwrap_or("None");
    let d: Vec<f64> = match fields.get("coeffs") {
        Some(list) => list
            .split(',')
            .map(|c| c.trim().parse::<f64>())
            .collect::<Result<_, _>>()
            .map_err(|_| format!("coeffs= is not a list of numbers in \"{text}\""))?,
        None => Vec::new(),
    };
    // The SDK's model names, as CameraInfo's distortion_model names them.
    let distortion_model = match model {
        "Brown Conrady" | "Modified Brown Conrady" | "Inverse Brown Conrady" => "plumb_bob",
        "None" => "",
        "Kannala Brandt4" | "Ftheta" => "equidistant",
        other => other,
    };
    let (fx, fy) = (number("fx")?, number("fy")?);
    Ok(Ros1CameraInfo {
        header: Ros1Header {
            seq: 0,
            stamp_ns: 0,
            frame_id: String::new(),
        },
        width: whole("width")?,
        height: whole("height")?,
        distortion_model: distortion_model.into(),
        d,
        k: [
            fx,
            0.0,
            number("ppx")?,
            0.0,
            fy,
            number("ppy")?,
            0.0,
            0.0,
            1.0,
        ],
    })
}

/// "rotation=r0,…,r8;translation=x,y,z": the SDK's extrinsic from the reference stream to
/// this one (`rs2_extrinsics`, rotation column-major): p_stream = R p_ref + t.
pub fn parse_extrinsic_text(text: &str) -> Result<Isometry3<f64>, String> {
    let fields = key_values(text);
    let numbers = |key: &str, n: usize| -> Result<Vec<f64>, String> {
        let list = fields
            .get(key)
            .ok_or_else(|| format!("no {key}= in \"{text}\""))?;
        let v: Vec<f64> = list
            .split(',')
            .map(|c| c.trim().parse::<f64>())
            .collect::<Result<_, _>>()
            .map_err(|_| format!("{key}= is not a list of numbers in \"{text}\""))?;
        if v.len() != n || v.iter().any(|x| !x.is_finite()) {
            return Err(format!("{key}= needs {n} finite numbers in \"{text}\""));
        }
        Ok(v)
    };
    let r = numbers("rotation", 9)?;
    let t = numbers("translation", 3)?;
    let matrix = Matrix3::from_column_slice(&r);
    // The SDK prints six decimals: a rotation is orthonormal to about 1e-5, not exactly.
    let error = (matrix.transpose() * matrix - Matrix3::identity()).norm();
    if !(error < 1e-3 && (matrix.determinant() - 1.0).abs() < 1e-3) {
        return Err(format!(
            "rotation= is not a rotation (‖RᵀR − I‖ = {error:.2e}) in \"{text}\""
        ));
    }
    let rotation = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix(&matrix));
    Ok(Isometry3::from_parts(
        Translation3::new(t[0], t[1], t[2]),
        rotation,
    ))
}

/// "Frame number=N;…;timestamp=MS;…": the camera's frame counter and its own frame time, ns.
pub fn parse_frame_metadata(text: &str) -> Option<(u32, u64)> {
    let fields = key_values(text);
    let number = fields.get("Frame number")?.parse::<u64>().ok()?;
    let ms = fields.get("timestamp")?.parse::<f64>().ok()?;
    if !(ms.is_finite() && ms >= 0.0) {
        return None;
    }
    Some((
        u32::try_from(number).unwrap_or(u32::MAX),
        (ms * 1e6).round() as u64,
    ))
}

fn key_values(text: &str) -> BTreeMap<&str, &str> {
    text.split(';')
        .filter_map(|pair| pair.split_once('='))
        .map(|(k, v)| (k.trim(), v.trim()))
        .collect()
}

/// One image message, whatever its type: the header and the pixels it decodes to.
#[derive(Debug)]
pub struct DecodedImage {
    pub header: Ros1Header,
    pub width: u32,
    pub height: u32,
    pub pixels: Pixels,
}

#[derive(Debug)]
pub enum Pixels {
    Rgb8(Vec<u8>),
    Depth16(Vec<u16>),
}

/// The header of an image message of type `kind` (cheap: no pixels decoded).
pub fn image_header(kind: &str, payload: &[u8]) -> Result<Ros1Header, CdrError> {
    #[derive(Deserialize)]
    struct HeaderOnly {
        header: Header,
    }
    let message = if kind.ends_with("CompressedImage") {
        "sensor_msgs/msg/CompressedImage"
    } else {
        "sensor_msgs/msg/Image"
    };
    Ok(decode::<HeaderOnly>(message, payload)?.header.to_ros1())
}

/// An image message of type `kind` (`sensor_msgs/msg/Image` or `CompressedImage`) decoded to
/// RGB8 (`depth` false) or raw 16-bit depth (`depth` true).
pub fn decode_image(kind: &str, payload: &[u8], depth: bool) -> Result<DecodedImage, String> {
    if kind.ends_with("CompressedImage") {
        let image: CompressedImage =
            decode("sensor_msgs/msg/CompressedImage", payload).map_err(|e| e.to_string())?;
        return decode_compressed(&image, depth);
    }
    let image: Image = decode("sensor_msgs/msg/Image", payload).map_err(|e| e.to_string())?;
    let raw = RawImage {
        header: image.header.to_ros1(),
        height: image.height,
        width: image.width,
        encoding: image.encoding,
        is_bigendian: image.is_bigendian != 0,
        step: image.step,
        data: image.data,
    };
    raw.check_layout()?;
    let pixels = if depth {
        Pixels::Depth16(raw.to_depth_u16()?)
    } else {
        Pixels::Rgb8(raw.to_rgb8()?)
    };
    Ok(DecodedImage {
        header: raw.header.clone(),
        width: raw.width,
        height: raw.height,
        pixels,
    })
}

/// image_transport's compressedDepth: a 12-byte `ConfigHeader` (format, depth parameters), then
/// the image.
const COMPRESSED_DEPTH_HEADER: usize = 12;

fn decode_compressed(image: &CompressedImage, depth: bool) -> Result<DecodedImage, String> {
    let format = image.format.as_str();
    // "rgb8; png compressed bgr8", "16UC1; compressedDepth png", or a bare "png"/"jpeg".
    let original = format
        .split(';')
        .next()
        .unwrap_or("")
        .trim()
        .to_ascii_lowercase();
    let is_depth = format.contains("compressedDepth");
    if depth != is_depth {
        return Err(format!(
            "format \"{format}\": a {} image where a {} stream was expected",
            if is_depth { "depth" } else { "colour" },
            if depth { "depth" } else { "colour" }
        ));
    }
    let bytes = if is_depth {
        if !matches!(original.as_str(), "16uc1" | "mono16") {
            return Err(format!(
                "format \"{format}\": only 16-bit depth (16UC1) is read, not {original}"
            ));
        }
        image.data.get(COMPRESSED_DEPTH_HEADER..).ok_or_else(|| {
            format!(
                "{} bytes: shorter than compressedDepth's 12-byte header",
                image.data.len()
            )
        })?
    } else {
        image.data
    };
    let decoded =
        image::load_from_memory(bytes).map_err(|e| format!("format \"{format}\": {e}"))?;
    let (width, height) = (decoded.width(), decoded.height());
    let pixels = if is_depth {
        match decoded {
            image::DynamicImage::ImageLuma16(d) => Pixels::Depth16(d.into_raw()),
            other => {
                return Err(format!(
                    "format \"{format}\": a {:?} image, not 16-bit grey",
                    other.color()
                ));
            }
        }
    } else {
        // PNG and JPEG files hold true colour whatever the original encoding: image_transport
        // converts to bgr8 and OpenCV's encoder writes the file's own RGB order (the SDK's
        // "rgb8; png compressed bgr8" frames decode to exactly the frames recorded).
        Pixels::Rgb8(decoded.into_rgb8().into_raw())
    };
    Ok(DecodedImage {
        header: image.header.to_ros1(),
        width,
        height,
        pixels,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_sdks_text_fields_parse() {
        let info = parse_intrinsics_text(
            "width=64;height=48;fx=39.6800003;ppx=31.5;fy=39.6800003;ppy=23.5;model=Brown Conrady;coeffs=0,0,0,0,0",
        )
        .unwrap();
        assert_eq!((info.width, info.height), (64, 48));
        assert_eq!(info.k[2], 31.5);
        assert_eq!(info.distortion_model, "plumb_bob");
        assert_eq!(info.d.len(), 5);
        assert!(parse_intrinsics_text("width=64;height=0;fx=1;ppx=1;fy=1;ppy=1").is_err());

        // Column-major: the third number is R[2][0].
        let pose = parse_extrinsic_text(
            "rotation=0.999800,0.000000,-0.019999,0.000000,1.000000,0.000000,0.019999,0.000000,0.999800;translation=0.015000,0.000500,-0.001000",
        )
        .unwrap();
        let r = pose.rotation.to_rotation_matrix();
        assert!((r[(2, 0)] + 0.019999).abs() < 1e-4, "{r}");
        assert!((pose.translation.vector.x - 0.015).abs() < 1e-12);
        assert!(parse_extrinsic_text("rotation=1,0,0,0,1,0,0,0,2;translation=0,0,0").is_err());
        assert!(parse_extrinsic_text("rotation=1,0,0;translation=0,0,0").is_err());

        assert_eq!(
            parse_frame_metadata(
                "Frame number=3;timestamp_domain=Hardware Clock;system_time=0.000000;timestamp=100.000000;"
            ),
            Some((3, 100_000_000))
        );
        assert_eq!(parse_frame_metadata("timestamp=nan;Frame number=1"), None);
    }
}
