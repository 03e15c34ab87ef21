//! Inpainting of the pixels no clean plate covers: push-pull (Gortler et al. 1996's pyramid
//! fill). Known pixels are averaged down a pyramid until every cell holds something, and the
//! coarse averages are pulled back up into the unknown pixels only, so a hole takes the colour
//! (or depth) of its surroundings, smoothly, and known pixels never change.
//!
//! Written here rather than taken from a crate: the image-processing crates in reach
//! (`imageproc`, `photon-rs`) have no masked inpainting, and OpenCV's `inpaint` would bring a
//! C++ toolchain for a few dozen lines; holes behind a forearm at 64–256² need no more.

/// One pyramid level: per-pixel sums of values and of weights.
struct Level {
    width: usize,
    height: usize,
    channels: usize,
    values: Vec<f32>,
    weights: Vec<f32>,
}

impl Level {
    fn half(&self) -> Level {
        let (w, h, c) = (
            self.width.div_ceil(2),
            self.height.div_ceil(2),
            self.channels,
        );
        let mut values = vec![0.0; w * h * c];
        let mut weights = vec![0.0; w * h];
        for y in 0..self.height {
            for x in 0..self.width {
                let (i, j) = (y * self.width + x, (y / 2) * w + x / 2);
                let wt = self.weights[i];
                if wt == 0.0 {
                    continue;
                }
                weights[j] += wt;
                for k in 0..c {
                    values[j * c + k] += self.values[i * c + k] * wt;
                }
            }
        }
        for j in 0..w * h {
            if weights[j] > 0.0 {
                for k in 0..c {
                    values[j * c + k] /= weights[j];
                }
                weights[j] = weights[j].min(1.0);
            }
        }
        Level {
            width: w,
            height: h,
            channels: c,
            values,
            weights,
        }
    }

    /// Pixels of weight below 1 take the bilinear pull of `coarse` for the missing part.
    fn pull_from(&mut self, coarse: &Level) {
        let c = self.channels;
        for y in 0..self.height {
            for x in 0..self.width {
                let i = y * self.width + x;
                let wt = self.weights[i];
                if wt >= 1.0 {
                    continue;
                }
                // Centre of this pixel in the coarse level's pixel coordinates.
                let (fx, fy) = (
                    ((x as f32 + 0.5) / 2.0 - 0.5).clamp(0.0, (coarse.width - 1) as f32),
                    ((y as f32 + 0.5) / 2.0 - 0.5).clamp(0.0, (coarse.height - 1) as f32),
                );
                let (x0, y0) = (fx.floor() as usize, fy.floor() as usize);
                let (x1, y1) = (
                    (x0 + 1).min(coarse.width - 1),
                    (y0 + 1).min(coarse.height - 1),
                );
                let (tx, ty) = (fx - x0 as f32, fy - y0 as f32);
                let corners = [
                    (x0, y0, (1.0 - tx) * (1.0 - ty)),
                    (x1, y0, tx * (1.0 - ty)),
                    (x0, y1, (1.0 - tx) * ty),
                    (x1, y1, tx * ty),
                ];
                let mut pulled = [0.0f32; 4];
                let mut total = 0.0;
                for (cx, cy, b) in corners {
                    let j = cy * coarse.width + cx;
                    let b = b * coarse.weights[j];
                    total += b;
                    for (k, p) in pulled.iter_mut().enumerate().take(c) {
                        *p += coarse.values[j * c + k] * b;
                    }
                }
                if total <= 0.0 {
                    continue;
                }
                for (k, p) in pulled.iter().enumerate().take(c) {
                    let v = &mut self.values[i * c + k];
                    *v = *v * wt + p / total * (1.0 - wt);
                }
                self.weights[i] = 1.0;
            }
        }
    }
}

/// Fills `values` (`channels` ≤ 4 per pixel, row-major `width × height`) where `unknown` is
/// true. With nothing known at all, the values are left as they are.
fn push_pull(values: &mut [f32], unknown: &[bool], width: usize, height: usize, channels: usize) {
    assert!(channels <= 4, "push_pull fills at most 4 channels");
    if !unknown.iter().any(|&u| u) || unknown.iter().all(|&u| u) {
        return;
    }
    let mut pyramid = vec![Level {
        width,
        height,
        channels,
        values: values.to_vec(),
        weights: unknown.iter().map(|&u| if u { 0.0 } else { 1.0 }).collect(),
    }];
    while pyramid
        .last()
        .is_some_and(|l| (l.width > 1 || l.height > 1) && l.weights.contains(&0.0))
    {
        let next = pyramid.last().expect("not empty").half();
        pyramid.push(next);
    }
    for i in (0..pyramid.len() - 1).rev() {
        let (fine, coarse) = pyramid.split_at_mut(i + 1);
        fine[i].pull_from(&coarse[0]);
    }
    values.copy_from_slice(&pyramid[0].values);
}

/// Fills the unknown pixels of an RGB8 image.
pub fn fill_rgb(rgb: &mut [u8], unknown: &[bool], width: usize, height: usize) {
    if !unknown.iter().any(|&u| u) {
        return;
    }
    let mut values: Vec<f32> = rgb.iter().map(|&v| f32::from(v)).collect();
    push_pull(&mut values, unknown, width, height, 3);
    for (out, v) in rgb.iter_mut().zip(values) {
        *out = v.round().clamp(0.0, 255.0) as u8;
    }
}

/// Fills the unknown pixels of a depth image (mm) from the readings around them; pixels
/// without a reading (0) count as unknown sources but stay 0 unless `unknown` marks them.
pub fn fill_depth(depth_mm: &mut [u16], unknown: &[bool], width: usize, height: usize) {
    if !unknown.iter().any(|&u| u) {
        return;
    }
    let no_source: Vec<bool> = depth_mm
        .iter()
        .zip(unknown)
        .map(|(&d, &u)| u || d == 0)
        .collect();
    let mut values: Vec<f32> = depth_mm.iter().map(|&v| f32::from(v)).collect();
    push_pull(&mut values, &no_source, width, height, 1);
    for ((out, v), &u) in depth_mm.iter_mut().zip(values).zip(unknown) {
        if u {
            *out = v.round().clamp(0.0, f32::from(u16::MAX)) as u16;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn known_pixels_never_change_and_a_hole_in_a_flat_image_takes_its_value() {
        let (w, h) = (17, 11);
        let mut rgb: Vec<u8> = (0..w * h).flat_map(|_| [200, 100, 50]).collect();
        let unknown: Vec<bool> = (0..w * h)
            .map(|i| (3..9).contains(&(i % w)) && (2..7).contains(&(i / w)))
            .collect();
        for (i, u) in unknown.iter().enumerate() {
            if *u {
                rgb[3 * i..3 * i + 3].copy_from_slice(&[0, 0, 0]);
            }
        }
        fill_rgb(&mut rgb, &unknown, w, h);
        assert!(rgb.chunks(3).all(|p| p == [200, 100, 50]), "{rgb:?}");
    }

    #[test]
    fn a_hole_between_two_depths_is_filled_between_them() {
        // Left half 1000 mm, right half 2000 mm, a hole across the middle columns.
        let (w, h) = (32, 8);
        let mut depth: Vec<u16> = (0..w * h)
            .map(|i| if i % w < 16 { 1000 } else { 2000 })
            .collect();
        let unknown: Vec<bool> = (0..w * h).map(|i| (12..20).contains(&(i % w))).collect();
        for (d, u) in depth.iter_mut().zip(&unknown) {
            if *u {
                *d = 0;
            }
        }
        let before = depth.clone();
        fill_depth(&mut depth, &unknown, w, h);
        for y in 0..h {
            let row = &depth[y * w..(y + 1) * w];
            assert!(
                row[12..20].iter().all(|&d| (1000..=2000).contains(&d)),
                "{row:?}"
            );
            // Monotone from the left side's depth to the right's.
            assert!(row[12..20].windows(2).all(|p| p[0] <= p[1]), "{row:?}");
            assert!(row[12] < 1500 && row[19] > 1500, "{row:?}");
        }
        for i in 0..w * h {
            if !unknown[i] {
                assert_eq!(depth[i], before[i]);
            }
        }
    }
}
