//! Figures as PNG (plotters): training curves like the paper's Figs. 4–5, tracked trajectories,
//! and keypoint overlays on frames. Drawing only; the numbers come from the libraries.

use std::path::Path;

use anyhow::Context;
use image::{Rgb, RgbImage};
use plotters::prelude::*;

/// The numeric rows of a CSV file with a header line (unparsable cells become NaN).
pub fn read_csv_rows(path: &Path) -> anyhow::Result<Vec<Vec<f64>>> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    Ok(text
        .lines()
        .skip(1)
        .map(|l| {
            l.split(',')
                .map(|v| v.parse().unwrap_or(f64::NAN))
                .collect()
        })
        .collect())
}

/// One curve of a panel.
#[derive(Debug)]
pub struct Series<'a> {
    pub label: &'a str,
    pub points: Vec<(f64, f64)>,
}

/// A row of panels (title, y label, curves) sharing the x axis, saved as one PNG.
pub fn line_panels(
    path: &Path,
    x_label: &str,
    panels: &[(&str, &str, Vec<Series>)],
) -> anyhow::Result<()> {
    let width = 420 * panels.len() as u32;
    let root = BitMapBackend::new(path, (width, 340)).into_drawing_area();
    root.fill(&WHITE)?;
    let areas = root.split_evenly((1, panels.len()));
    let colours = [BLUE, RED, GREEN, MAGENTA];
    for ((title, y_label, series), area) in panels.iter().zip(areas) {
        let xs = series.iter().flat_map(|s| s.points.iter().map(|p| p.0));
        let ys = series.iter().flat_map(|s| s.points.iter().map(|p| p.1));
        let (x0, x1) = xs.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), x| {
            (a.min(x), b.max(x))
        });
        let (y0, y1) = ys
            .filter(|y| y.is_finite())
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), y| {
                (a.min(y), b.max(y))
            });
        if !(x0.is_finite() && y0.is_finite()) {
            continue;
        }
        let pad = ((y1 - y0) * 0.05).max(1e-6);
        let mut chart = ChartBuilder::on(&area)
            .caption(*title, ("sans-serif", 18))
            .margin(8)
            .x_label_area_size(32)
            .y_label_area_size(52)
            .build_cartesian_2d(x0..x1.max(x0 + 1.0), (y0 - pad)..(y1 + pad))?;
        chart
            .configure_mesh()
            .x_desc(x_label)
            .y_desc(*y_label)
            .draw()?;
        for (i, s) in series.iter().enumerate() {
            let colour = colours[i % colours.len()];
            chart
                .draw_series(LineSeries::new(
                    s.points.iter().copied(),
                    colour.stroke_width(2),
                ))?
                .label(s.label)
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], colour));
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .draw()?;
    }
    root.present()
        .with_context(|| format!("cannot write {}", path.display()))?;
    Ok(())
}

/// Draws a cross per keypoint (wrist red, thumb green, index blue) onto `image`.
pub fn draw_keypoints(image: &mut RgbImage, uv: &[[f64; 2]]) {
    let colours = [Rgb([230, 30, 30]), Rgb([30, 200, 30]), Rgb([40, 80, 255])];
    let (w, h) = (image.width() as i64, image.height() as i64);
    let arm = (image.width() / 40).max(2) as i64;
    for (k, p) in uv.iter().enumerate() {
        if !(p[0].is_finite() && p[1].is_finite()) {
            continue;
        }
        let (cx, cy) = (p[0].floor() as i64, p[1].floor() as i64);
        for d in -arm..=arm {
            for (x, y) in [(cx + d, cy), (cx, cy + d)] {
                if (0..w).contains(&x) && (0..h).contains(&y) {
                    image.put_pixel(x as u32, y as u32, colours[k % colours.len()]);
                }
            }
        }
    }
}
