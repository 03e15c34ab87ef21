//! The ROS 2 messages of a RealSense `.db3` decoded from CDR payloads (written by the tests'
//! own CDR writer, `support/db3_writer.rs`): alignment, compressed colour (PNG, JPEG) and
//! compressedDepth, truncation refused without a panic.

mod support;

use support::db3_writer::{Field, cdr};
use watchlearn_interop::ros2::{Pixels, decode_image, decode_string};

#[test]
fn strings_and_compressed_images_decode_with_cdr_alignment() {
    let text = cdr(&[Field::Str("0.001000")]);
    assert_eq!(decode_string(&text).unwrap(), "0.001000");
    let mut png = Vec::new();
    image::RgbImage::from_fn(3, 2, |x, y| image::Rgb([x as u8, y as u8, 9]))
        .write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)
        .unwrap();
    // A frame id of odd length puts the format's length off a 4-byte boundary.
    let message = cdr(&[
        Field::U32(1),
        Field::U32(500),
        Field::Str("Color"),
        Field::Str("rgb8; png compressed bgr8"),
        Field::Bytes(&png),
    ]);
    let image = decode_image("sensor_msgs/msg/CompressedImage", &message, false).unwrap();
    assert_eq!(image.header.stamp_ns, 1_000_000_500);
    assert_eq!((image.width, image.height), (3, 2));
    let Pixels::Rgb8(rgb) = image.pixels else {
        panic!("colour expected")
    };
    assert_eq!(&rgb[3..6], &[1, 0, 9]);
    // A colour image on a depth stream is refused, by its format.
    let err = decode_image("sensor_msgs/msg/CompressedImage", &message, true)
        .err()
        .unwrap();
    assert!(err.contains("a colour image where a depth stream"), "{err}");
    // Truncated anywhere: an error, never a panic.
    for end in 0..message.len() {
        assert!(decode_image("sensor_msgs/msg/CompressedImage", &message[..end], false).is_err());
    }
}

#[test]
fn jpeg_colour_decodes_to_its_true_colours_whatever_the_original_encoding() {
    let mut jpeg = Vec::new();
    image::RgbImage::from_pixel(8, 8, image::Rgb([200, 90, 30]))
        .write_to(
            &mut std::io::Cursor::new(&mut jpeg),
            image::ImageFormat::Jpeg,
        )
        .unwrap();
    let expected = [200u8, 90, 30];
    for format in [
        "rgb8; jpeg compressed bgr8",
        "bgr8; jpeg compressed bgr8",
        "jpeg",
    ] {
        let message = cdr(&[
            Field::U32(0),
            Field::U32(0),
            Field::Str("Color"),
            Field::Str(format),
            Field::Bytes(&jpeg),
        ]);
        let image = decode_image("sensor_msgs/msg/CompressedImage", &message, false).unwrap();
        let Pixels::Rgb8(rgb) = image.pixels else {
            panic!("colour expected")
        };
        for (got, want) in rgb[..3].iter().zip(expected) {
            assert!(got.abs_diff(want) <= 3, "{format}: {:?}", &rgb[..3]);
        }
    }
}

#[test]
fn compressed_depth_skips_its_config_header_and_keeps_sixteen_bits() {
    let depth = image::ImageBuffer::<image::Luma<u16>, _>::from_fn(4, 3, |x, y| {
        image::Luma([1000 + 10 * x as u16 + y as u16])
    });
    let mut png = Vec::new();
    depth
        .write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)
        .unwrap();
    // image_transport's 12-byte ConfigHeader (format, two depth parameters), then the PNG.
    let mut data = vec![0u8; 12];
    data.extend(&png);
    let message = cdr(&[
        Field::U32(0),
        Field::U32(0),
        Field::Str("Depth"),
        Field::Str("16UC1; compressedDepth png"),
        Field::Bytes(&data),
    ]);
    let image = decode_image("sensor_msgs/msg/CompressedImage", &message, true).unwrap();
    let Pixels::Depth16(d) = image.pixels else {
        panic!("depth expected")
    };
    assert_eq!(d[4 + 1], 1011);
}
