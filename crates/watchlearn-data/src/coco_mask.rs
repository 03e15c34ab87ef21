//! Instance masks in the COCO format (`segmentation` of an annotation: polygons, or run-length
//! encoded — uncompressed `counts` as a list, or the compressed string labelling tools and
//! pycocotools write), decoded to pixel masks; and a reader of a COCO file's masks for the
//! robot overlay's person segmenter (`segment train --data FILE.json`).
//!
//! Written here rather than taken from a crate: no maintained Rust crate decodes COCO's RLE
//! (the format is pycocotools' C code, `maskApi.c`); the decoder and the encoder are the
//! same few lines as that reference, and the tests pin them to strings pycocotools 2.0.11
//! wrote. Polygons are filled by the pixel-centre rule (pixel (c, r) is inside when the point
//! (c + 0.5, r + 0.5) is, even-odd per polygon, polygons united), which gives pycocotools'
//! masks on axis-aligned shapes and differs from its edge walk by at most a pixel along
//! slanted edges (tested).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::episode::DataError;

/// An annotation's `segmentation`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum CocoSegmentation {
    /// One or more polygons, each x0, y0, x1, y1, … in pixels.
    Polygons(Vec<Vec<f64>>),
    Rle(CocoRle),
}

/// Run lengths over the image in column-major order, starting with a run of background.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CocoRle {
    /// Height, width.
    pub size: [u32; 2],
    pub counts: RleCounts,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum RleCounts {
    Uncompressed(Vec<u64>),
    /// pycocotools' compressed form (`rleToString`).
    Compressed(String),
}

/// A mask of `width`×`height` pixels, row-major.
pub fn decode(
    segmentation: &CocoSegmentation,
    width: u32,
    height: u32,
) -> Result<Vec<bool>, String> {
    match segmentation {
        CocoSegmentation::Polygons(polygons) => fill_polygons(polygons, width, height),
        CocoSegmentation::Rle(rle) => {
            if rle.size != [height, width] {
                return Err(format!(
                    "run-length mask of {}×{} for a {width}×{height} image",
                    rle.size[1], rle.size[0]
                ));
            }
            let counts = match &rle.counts {
                RleCounts::Uncompressed(c) => c.clone(),
                RleCounts::Compressed(s) => decompress_counts(s)?,
            };
            let n = width as usize * height as usize;
            let total: u64 = counts.iter().sum();
            if total != n as u64 {
                return Err(format!(
                    "run lengths sum to {total}, the image has {n} pixels"
                ));
            }
            let mut mask = vec![false; n];
            let (mut i, mut on) = (0usize, false);
            for &run in &counts {
                if on {
                    for k in i..i + run as usize {
                        // Column-major index k → row k mod h, column k div h.
                        let (r, c) = (k % height as usize, k / height as usize);
                        mask[r * width as usize + c] = true;
                    }
                }
                i += run as usize;
                on = !on;
            }
            Ok(mask)
        }
    }
}

/// pycocotools' `rleFrString`: each count in 5-bit groups, low first, as characters from 48
/// on, bit 0x20 "more follows", the last group's bit 0x10 its sign; from the third count on,
/// each is stored as the difference to the count two before.
pub fn decompress_counts(s: &str) -> Result<Vec<u64>, String> {
    let bytes = s.as_bytes();
    let mut counts: Vec<i64> = Vec::new();
    let mut p = 0;
    while p < bytes.len() {
        let (mut x, mut k, mut more) = (0i64, 0u32, true);
        while more {
            let Some(&b) = bytes.get(p) else {
                return Err("compressed run lengths end inside a number".into());
            };
            if !(48..48 + 64).contains(&b) {
                return Err(format!("byte {b} in compressed run lengths"));
            }
            if k > 12 {
                return Err("a run length in compressed form is too long".into());
            }
            let c = i64::from(b - 48);
            x |= (c & 0x1f) << (5 * k);
            more = c & 0x20 != 0;
            p += 1;
            k += 1;
            if !more && c & 0x10 != 0 {
                x |= -1i64 << (5 * k);
            }
        }
        if counts.len() > 2 {
            x += counts[counts.len() - 2];
        }
        counts.push(x);
    }
    counts
        .into_iter()
        .map(|c| u64::try_from(c).map_err(|_| format!("negative run length {c}")))
        .collect()
}

/// pycocotools' `rleToString`, the inverse of [`decompress_counts`].
pub fn compress_counts(counts: &[u64]) -> String {
    let mut s = String::new();
    for (i, &count) in counts.iter().enumerate() {
        let mut x = count as i64;
        if i > 2 {
            x -= counts[i - 2] as i64;
        }
        let mut more = true;
        while more {
            let mut c = x & 0x1f;
            x >>= 5;
            more = if c & 0x10 != 0 { x != -1 } else { x != 0 };
            if more {
                c |= 0x20;
            }
            s.push(char::from(c as u8 + 48));
        }
    }
    s
}

/// Run lengths of a row-major mask, column-major from a run of background (possibly 0 long).
pub fn mask_counts(mask: &[bool], width: u32, height: u32) -> Vec<u64> {
    let (w, h) = (width as usize, height as usize);
    let mut counts = Vec::new();
    let (mut run, mut current) = (0u64, false);
    for c in 0..w {
        for r in 0..h {
            let v = mask[r * w + c];
            if v != current {
                counts.push(run);
                run = 0;
                current = v;
            }
            run += 1;
        }
    }
    counts.push(run);
    counts
}

fn fill_polygons(polygons: &[Vec<f64>], width: u32, height: u32) -> Result<Vec<bool>, String> {
    let (w, h) = (width as usize, height as usize);
    let mut mask = vec![false; w * h];
    for (i, polygon) in polygons.iter().enumerate() {
        if polygon.len() < 6 || polygon.len() % 2 != 0 || polygon.iter().any(|v| !v.is_finite()) {
            return Err(format!(
                "polygon {i} has {} coordinates (needs x, y pairs, at least three points, finite)",
                polygon.len()
            ));
        }
        let points: Vec<(f64, f64)> = polygon.chunks(2).map(|p| (p[0], p[1])).collect();
        // Scanline per pixel row: the crossings of the row's centre line, sorted; pixels whose
        // centres lie between pairs of crossings are inside (even-odd).
        for r in 0..h {
            let y = r as f64 + 0.5;
            let mut xs: Vec<f64> = Vec::new();
            for (k, &(x0, y0)) in points.iter().enumerate() {
                let (x1, y1) = points[(k + 1) % points.len()];
                if (y0 <= y) != (y1 <= y) {
                    xs.push(x0 + (y - y0) / (y1 - y0) * (x1 - x0));
                }
            }
            xs.sort_by(f64::total_cmp);
            for pair in xs.chunks(2) {
                let [a, b] = pair else { continue };
                // Centres c + 0.5 in [a, b].
                let first = (a - 0.5).ceil().max(0.0) as usize;
                let last = (b - 0.5).floor();
                if last < 0.0 {
                    continue;
                }
                for c in first..=(last as usize).min(w.saturating_sub(1)) {
                    mask[r * w + c] = true;
                }
            }
        }
    }
    Ok(mask)
}

/// One image of a COCO file with the union of its annotations' masks.
#[derive(Debug, Clone)]
pub struct CocoMask {
    pub rgb: PathBuf,
    /// The split's group (`<file>#image<id>`, as the keypoint reader names it).
    pub group: String,
    pub width: u32,
    pub height: u32,
    /// Row-major, `true` on the person.
    pub mask: Vec<bool>,
}

/// The masks of a COCO file: for every image with at least one annotation that has a
/// `segmentation`, the union of them (every annotated person or hand). Image paths are taken
/// relative to the file's folder and must exist; a mask that does not decode, or that does
/// not fit its image, is an error naming the annotation.
pub fn read_coco_masks(path: &Path) -> Result<Vec<CocoMask>, DataError> {
    let err = |reason: String| DataError::Format {
        path: path.to_path_buf(),
        reason,
    };
    let coco = crate::coco::read_coco_file(path)?;
    let images: BTreeMap<u64, &crate::coco::CocoImage> =
        coco.images.iter().map(|i| (i.id, i)).collect();
    let mut masks: BTreeMap<u64, Vec<bool>> = BTreeMap::new();
    for a in &coco.annotations {
        let Some(segmentation) = &a.segmentation else {
            continue;
        };
        let Some(image) = images.get(&a.image_id) else {
            return Err(err(format!(
                "annotation {}: unknown image {}",
                a.id, a.image_id
            )));
        };
        let decoded = decode(segmentation, image.width, image.height)
            .map_err(|e| err(format!("annotation {}: {e}", a.id)))?;
        let mask = masks
            .entry(a.image_id)
            .or_insert_with(|| vec![false; decoded.len()]);
        for (m, d) in mask.iter_mut().zip(decoded) {
            *m |= d;
        }
    }
    if masks.is_empty() {
        return Err(err("no annotation has a segmentation (a mask)".into()));
    }
    let root = path.parent().unwrap_or(Path::new("."));
    masks
        .into_iter()
        .map(|(id, mask)| {
            let image = images[&id];
            let rgb = root.join(&image.file_name);
            if !rgb.is_file() {
                return Err(DataError::Format {
                    path: rgb,
                    reason: format!("missing (image {id} of {})", path.display()),
                });
            }
            Ok(CocoMask {
                rgb,
                group: format!("{}#image{id}", path.display()),
                width: image.width,
                height: image.height,
                mask,
            })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The 9×6 mask pycocotools encoded for the fixtures below (rows 1–3 of columns 2–6, and
    /// the pixels (0, 5) and (8, 0)).
    fn fixture() -> Vec<bool> {
        let (w, h) = (9, 6);
        let mut m = vec![false; w * h];
        for r in 1..4 {
            for c in 2..7 {
                m[r * w + c] = true;
            }
        }
        m[5 * w] = true;
        m[8] = true;
        m
    }

    fn rle(counts: RleCounts, h: u32, w: u32) -> CocoSegmentation {
        CocoSegmentation::Rle(CocoRle {
            size: [h, w],
            counts,
        })
    }

    #[test]
    fn compressed_run_lengths_decode_as_pycocotools_wrote_them() {
        // pycocotools 2.0.11: mask.encode(np.asfortranarray(m))["counts"].
        let decoded = decode(
            &rle(RleCounts::Compressed("5172L00000005NM".into()), 6, 9),
            9,
            6,
        )
        .unwrap();
        assert_eq!(decoded, fixture());
        assert_eq!(
            compress_counts(&mask_counts(&fixture(), 9, 6)),
            "5172L00000005NM"
        );
        // Counts above 31 and differences that go negative (multi-character numbers).
        let (w, h) = (50, 40);
        let mut big = vec![false; w * h];
        for r in 0..h {
            for c in 0..w {
                big[r * w + c] =
                    ((3..37).contains(&r) && (5..9).contains(&c)) || (10..12).contains(&r);
            }
        }
        let text = ":2V10000000IP1WO000007POi00000000000000000000000000000000000000000000000000\
                    000000000000000000000000000000F";
        let counts = mask_counts(&big, 50, 40);
        assert_eq!(compress_counts(&counts), text);
        assert_eq!(decompress_counts(text).unwrap(), counts);
        let uncompressed = decode(&rle(RleCounts::Uncompressed(counts), 40, 50), 50, 40).unwrap();
        assert_eq!(uncompressed, big);
    }

    #[test]
    fn polygons_fill_pixel_centres_as_pycocotools_does_on_a_rectangle() {
        let mask = decode(
            &CocoSegmentation::Polygons(vec![vec![1.0, 1.0, 6.0, 1.0, 6.0, 4.0, 1.0, 4.0]]),
            9,
            6,
        )
        .unwrap();
        let expected: Vec<bool> = (0..54)
            .map(|i| {
                let (r, c) = (i / 9, i % 9);
                (1..4).contains(&r) && (1..6).contains(&c)
            })
            .collect();
        assert_eq!(mask, expected);
        // A triangle: pycocotools' mask (frPyObjects + decode) differs by at most one pixel
        // per row along the slanted edges.
        let pycocotools = [
            "000000000",
            "011110000",
            "001111100",
            "001111000",
            "000100000",
            "000000000",
        ];
        let mask = decode(
            &CocoSegmentation::Polygons(vec![vec![0.5, 0.5, 7.5, 2.0, 3.0, 5.5]]),
            9,
            6,
        )
        .unwrap();
        for (r, row) in pycocotools.iter().enumerate() {
            let differ = row
                .chars()
                .enumerate()
                .filter(|&(c, ch)| (ch == '1') != mask[r * 9 + c])
                .count();
            assert!(differ <= 1, "row {r}: {differ} pixels differ");
        }
    }

    #[test]
    fn bad_masks_are_refused_with_what_is_wrong() {
        let wrong_size = decode(&rle(RleCounts::Uncompressed(vec![54]), 6, 9), 8, 6);
        assert!(wrong_size.unwrap_err().contains("for a 8×6 image"));
        let short = decode(&rle(RleCounts::Uncompressed(vec![10, 3]), 6, 9), 9, 6);
        assert!(short.unwrap_err().contains("sum to 13"));
        let garbage = decode(&rle(RleCounts::Compressed("5\u{7f}".into()), 6, 9), 9, 6);
        assert!(garbage.unwrap_err().contains("byte"));
        let open = decode(&rle(RleCounts::Compressed("5g".into()), 6, 9), 9, 6);
        assert!(open.is_err());
        let polygon = decode(&CocoSegmentation::Polygons(vec![vec![1.0, 2.0, 3.0]]), 9, 6);
        assert!(polygon.unwrap_err().contains("polygon 0"));
    }
}
