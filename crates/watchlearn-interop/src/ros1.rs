//! Decoding of the ROS 1 messages a RealSense bag holds, from their wire format (little-endian
//! primitives, `u32`-length-prefixed strings and arrays, fixed arrays inline).
//!
//! The `rosbag` crate reads records and chunks but leaves message payloads as bytes; the few
//! message types needed here are small and fixed, so they are decoded by hand rather than
//! through a message-generation framework. Every read is bounds-checked: a corrupt payload is an
//! error naming the field, never a panic.

/// Why a payload could not be decoded.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{message}: {reason}")]
pub struct DecodeError {
    pub message: &'static str,
    pub reason: String,
}

struct Reader<'a> {
    message: &'static str,
    data: &'a [u8],
    pos: usize,
}

impl<'a> Reader<'a> {
    fn new(message: &'static str, data: &'a [u8]) -> Self {
        Self {
            message,
            data,
            pos: 0,
        }
    }

    fn fail(&self, reason: impl Into<String>) -> DecodeError {
        DecodeError {
            message: self.message,
            reason: reason.into(),
        }
    }

    fn bytes(&mut self, n: usize, field: &str) -> Result<&'a [u8], DecodeError> {
        let end = self.pos.checked_add(n).filter(|&e| e <= self.data.len());
        let Some(end) = end else {
            return Err(self.fail(format!(
                "truncated in '{field}' (needs {n} bytes at offset {}, payload has {})",
                self.pos,
                self.data.len()
            )));
        };
        let out = &self.data[self.pos..end];
        self.pos = end;
        Ok(out)
    }

    fn array<const N: usize>(&mut self, field: &str) -> Result<[u8; N], DecodeError> {
        let mut out = [0u8; N];
        out.copy_from_slice(self.bytes(N, field)?);
        Ok(out)
    }

    fn u8(&mut self, field: &str) -> Result<u8, DecodeError> {
        Ok(self.array::<1>(field)?[0])
    }

    fn u32(&mut self, field: &str) -> Result<u32, DecodeError> {
        Ok(u32::from_le_bytes(self.array(field)?))
    }

    fn f32(&mut self, field: &str) -> Result<f32, DecodeError> {
        Ok(f32::from_le_bytes(self.array(field)?))
    }

    fn f64(&mut self, field: &str) -> Result<f64, DecodeError> {
        Ok(f64::from_le_bytes(self.array(field)?))
    }

    fn f64s<const N: usize>(&mut self, field: &str) -> Result<[f64; N], DecodeError> {
        let mut out = [0.0; N];
        for v in &mut out {
            *v = self.f64(field)?;
        }
        Ok(out)
    }

    fn len_prefixed(&mut self, field: &str) -> Result<&'a [u8], DecodeError> {
        let n = self.u32(field)? as usize;
        self.bytes(n, field)
    }

    fn string(&mut self, field: &str) -> Result<String, DecodeError> {
        let raw = self.len_prefixed(field)?;
        String::from_utf8(raw.to_vec()).map_err(|_| self.fail(format!("'{field}' is not UTF-8")))
    }

    fn header(&mut self) -> Result<Header, DecodeError> {
        let seq = self.u32("header.seq")?;
        let secs = self.u32("header.stamp")?;
        let nsecs = self.u32("header.stamp")?;
        let frame_id = self.string("header.frame_id")?;
        Ok(Header {
            seq,
            stamp_ns: u64::from(secs) * 1_000_000_000 + u64::from(nsecs),
            frame_id,
        })
    }
}

/// `std_msgs/Header`.
#[derive(Debug, Clone, PartialEq)]
pub struct Header {
    pub seq: u32,
    /// `stamp` in nanoseconds since the epoch of the recording clock.
    pub stamp_ns: u64,
    pub frame_id: String,
}

/// `sensor_msgs/Image`, borrowing its pixel bytes.
#[derive(Debug, Clone, PartialEq)]
pub struct Image<'a> {
    pub header: Header,
    pub height: u32,
    pub width: u32,
    pub encoding: String,
    pub is_bigendian: bool,
    /// Bytes per row.
    pub step: u32,
    pub data: &'a [u8],
}

impl<'a> Image<'a> {
    pub fn decode(payload: &'a [u8]) -> Result<Self, DecodeError> {
        let mut r = Reader::new("sensor_msgs/Image", payload);
        let header = r.header()?;
        let height = r.u32("height")?;
        let width = r.u32("width")?;
        let encoding = r.string("encoding")?;
        let is_bigendian = r.u8("is_bigendian")? != 0;
        let step = r.u32("step")?;
        let data = r.len_prefixed("data")?;
        let image = Self {
            header,
            height,
            width,
            encoding,
            is_bigendian,
            step,
            data,
        };
        image.check_layout().map_err(|reason| r.fail(reason))?;
        Ok(image)
    }

    pub(crate) fn check_layout(&self) -> Result<(), String> {
        let Some(bpp) = bytes_per_pixel(&self.encoding) else {
            return Ok(()); // unknown encodings are refused by whoever needs the pixels
        };
        let row = u64::from(self.width) * bpp;
        if u64::from(self.step) < row {
            return Err(format!(
                "step {} is shorter than a {}-pixel row of {} ({row} bytes)",
                self.step, self.width, self.encoding
            ));
        }
        let needed = u64::from(self.step) * u64::from(self.height);
        if (self.data.len() as u64) < needed {
            return Err(format!(
                "{} pixel bytes for {}×{} with step {} (needs {needed})",
                self.data.len(),
                self.width,
                self.height,
                self.step
            ));
        }
        Ok(())
    }

    /// Row `y`'s pixel bytes (without the row padding).
    fn row(&self, y: u32, bpp: usize) -> &'a [u8] {
        let start = y as usize * self.step as usize;
        &self.data[start..start + self.width as usize * bpp]
    }

    /// RGB8 pixels, row-major, from `rgb8`, `bgr8`, `rgba8` or `bgra8`.
    pub fn to_rgb8(&self) -> Result<Vec<u8>, String> {
        let (bpp, order): (usize, [usize; 3]) = match self.encoding.as_str() {
            "rgb8" => (3, [0, 1, 2]),
            "bgr8" => (3, [2, 1, 0]),
            "rgba8" => (4, [0, 1, 2]),
            "bgra8" => (4, [2, 1, 0]),
            other => {
                return Err(format!(
                    "colour encoding '{other}' is not supported (rgb8, bgr8, rgba8, bgra8 are)"
                ));
            }
        };
        let mut out = Vec::with_capacity(self.width as usize * self.height as usize * 3);
        for y in 0..self.height {
            for px in self.row(y, bpp).chunks_exact(bpp) {
                out.extend(order.iter().map(|&c| px[c]));
            }
        }
        Ok(out)
    }

    /// Raw 16-bit depth, row-major, from `z16`, `16UC1` or `mono16`.
    pub fn to_depth_u16(&self) -> Result<Vec<u16>, String> {
        if !matches!(self.encoding.as_str(), "z16" | "16UC1" | "mono16") {
            return Err(format!(
                "depth encoding '{}' is not supported (z16, 16UC1, mono16 are)",
                self.encoding
            ));
        }
        let mut out = Vec::with_capacity(self.width as usize * self.height as usize);
        for y in 0..self.height {
            out.extend(self.row(y, 2).chunks_exact(2).map(|b| {
                let b = [b[0], b[1]];
                if self.is_bigendian {
                    u16::from_be_bytes(b)
                } else {
                    u16::from_le_bytes(b)
                }
            }));
        }
        Ok(out)
    }
}

fn bytes_per_pixel(encoding: &str) -> Option<u64> {
    match encoding {
        "rgb8" | "bgr8" => Some(3),
        "rgba8" | "bgra8" => Some(4),
        "z16" | "16UC1" | "mono16" => Some(2),
        "mono8" | "8UC1" => Some(1),
        _ => None,
    }
}

/// `sensor_msgs/CameraInfo` (the fields after `P` are read but not kept).
#[derive(Debug, Clone, PartialEq)]
pub struct CameraInfo {
    pub header: Header,
    pub height: u32,
    pub width: u32,
    pub distortion_model: String,
    pub d: Vec<f64>,
    /// Row-major 3×3 camera matrix; pixel coordinates with the first pixel's centre at 0.
    pub k: [f64; 9],
}

impl CameraInfo {
    pub fn decode(payload: &[u8]) -> Result<Self, DecodeError> {
        let mut r = Reader::new("sensor_msgs/CameraInfo", payload);
        let header = r.header()?;
        let height = r.u32("height")?;
        let width = r.u32("width")?;
        let distortion_model = r.string("distortion_model")?;
        let n = r.u32("D")? as usize;
        if n > 64 {
            return Err(r.fail(format!("D has {n} coefficients")));
        }
        let d = (0..n).map(|_| r.f64("D")).collect::<Result<Vec<_>, _>>()?;
        let k = r.f64s::<9>("K")?;
        let _r = r.f64s::<9>("R")?;
        let _p = r.f64s::<12>("P")?;
        Ok(Self {
            header,
            height,
            width,
            distortion_model,
            d,
            k,
        })
    }
}

/// `geometry_msgs/Transform`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Transform {
    pub translation: [f64; 3],
    pub rotation_xyzw: [f64; 4],
}

impl Transform {
    pub fn decode(payload: &[u8]) -> Result<Self, DecodeError> {
        let mut r = Reader::new("geometry_msgs/Transform", payload);
        Ok(Self {
            translation: r.f64s::<3>("translation")?,
            rotation_xyzw: r.f64s::<4>("rotation")?,
        })
    }
}

/// `std_msgs/Float32`.
pub fn decode_float32(payload: &[u8]) -> Result<f32, DecodeError> {
    Reader::new("std_msgs/Float32", payload).f32("data")
}

#[cfg(test)]
mod tests {
    use super::*;

    fn image_payload(encoding: &str, width: u32, height: u32, step: u32, data: &[u8]) -> Vec<u8> {
        let mut p = Vec::new();
        p.extend(7u32.to_le_bytes());
        p.extend(12u32.to_le_bytes());
        p.extend(500_000_000u32.to_le_bytes());
        p.extend(3u32.to_le_bytes());
        p.extend(b"cam");
        p.extend(height.to_le_bytes());
        p.extend(width.to_le_bytes());
        p.extend((encoding.len() as u32).to_le_bytes());
        p.extend(encoding.as_bytes());
        p.push(0);
        p.extend(step.to_le_bytes());
        p.extend((data.len() as u32).to_le_bytes());
        p.extend(data);
        p
    }

    #[test]
    fn bgr8_with_row_padding_becomes_rgb() {
        // 2×2, step 8 (2 bytes of padding per row).
        let data = [1, 2, 3, 4, 5, 6, 0, 0, 7, 8, 9, 10, 11, 12, 0, 0];
        let payload = image_payload("bgr8", 2, 2, 8, &data);
        let image = Image::decode(&payload).unwrap();
        assert_eq!(image.header.seq, 7);
        assert_eq!(image.header.stamp_ns, 12_500_000_000);
        assert_eq!(image.header.frame_id, "cam");
        assert_eq!(
            image.to_rgb8().unwrap(),
            vec![3, 2, 1, 6, 5, 4, 9, 8, 7, 12, 11, 10]
        );
    }

    #[test]
    fn z16_is_little_endian_and_short_data_is_an_error() {
        let payload = image_payload("z16", 2, 1, 4, &[0x34, 0x12, 0xff, 0x00]);
        assert_eq!(
            Image::decode(&payload).unwrap().to_depth_u16().unwrap(),
            vec![0x1234, 0x00ff]
        );
        let short = image_payload("z16", 2, 2, 4, &[0; 6]);
        let err = Image::decode(&short).unwrap_err().to_string();
        assert!(err.contains("6 pixel bytes for 2×2"), "{err}");
        let cut = &payload[..payload.len() - 1];
        assert!(
            Image::decode(cut)
                .unwrap_err()
                .to_string()
                .contains("truncated in 'data'")
        );
    }
}
