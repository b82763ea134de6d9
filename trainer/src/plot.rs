//! A tiny PNG line plot of the losses per epoch, laid out like the paper's
//! Fig. 6: (a) the meta-loss (and the validation query loss), (b) the mean
//! support and query losses. No text is drawn (no font dependency); colours:
//! meta-loss blue, validation query loss grey, support orange, query green.
//! Each panel's y axis runs from 0 to its largest finite value.

use std::path::Path;

use image::{Rgb, RgbImage};

/// Colours of the series.
pub const BLUE: [u8; 3] = [31, 119, 180];
pub const ORANGE: [u8; 3] = [255, 127, 14];
pub const GREEN: [u8; 3] = [44, 160, 44];
pub const GREY: [u8; 3] = [127, 127, 127];

const PANEL_W: u32 = 420;
const PANEL_H: u32 = 300;
const MARGIN: u32 = 30;

fn line(img: &mut RgbImage, (x0, y0): (i64, i64), (x1, y1): (i64, i64), c: [u8; 3]) {
    let (dx, dy) = ((x1 - x0).abs(), -(y1 - y0).abs());
    let (sx, sy) = (if x0 < x1 { 1 } else { -1 }, if y0 < y1 { 1 } else { -1 });
    let (mut x, mut y, mut err) = (x0, y0, dx + dy);
    loop {
        for (ox, oy) in [(0, 0), (1, 0), (0, 1)] {
            let (px, py) = (x + ox, y + oy);
            if px >= 0 && py >= 0 && (px as u32) < img.width() && (py as u32) < img.height() {
                img.put_pixel(px as u32, py as u32, Rgb(c));
            }
        }
        if x == x1 && y == y1 {
            break;
        }
        let e2 = 2 * err;
        if e2 >= dy {
            err += dy;
            x += sx;
        }
        if e2 <= dx {
            err += dx;
            y += sy;
        }
    }
}

fn panel(img: &mut RgbImage, x_off: u32, series: &[([u8; 3], &[f32])]) {
    let (left, top) = ((x_off + MARGIN) as i64, MARGIN as i64);
    let (w, h) = ((PANEL_W - 2 * MARGIN) as i64, (PANEL_H - 2 * MARGIN) as i64);
    line(img, (left, top), (left, top + h), [0, 0, 0]);
    line(img, (left, top + h), (left + w, top + h), [0, 0, 0]);
    let n = series.iter().map(|(_, s)| s.len()).max().unwrap_or(0);
    let ymax = series.iter().flat_map(|(_, s)| s.iter()).copied().filter(|v| v.is_finite()).fold(0f32, f32::max);
    if n == 0 || ymax <= 0.0 {
        return;
    }
    for k in 1..4 {
        let y = top + h * k / 4;
        for x in (left..left + w).step_by(6) {
            img.put_pixel(x as u32, y as u32, Rgb([210, 210, 210]));
        }
    }
    let at = |i: usize, v: f32| -> (i64, i64) {
        let x = if n > 1 { left + (i as i64 * w) / (n as i64 - 1) } else { left + w / 2 };
        (x, top + h - ((v / ymax).clamp(0.0, 1.0) as f64 * h as f64).round() as i64)
    };
    for (c, s) in series {
        let pts: Vec<(i64, i64)> =
            s.iter().enumerate().filter(|(_, v)| v.is_finite()).map(|(i, &v)| at(i, v)).collect();
        for p in &pts {
            line(img, (p.0 - 2, p.1), (p.0 + 2, p.1), *c);
        }
        for w in pts.windows(2) {
            line(img, w[0], w[1], *c);
        }
    }
}

/// Write the two-panel loss plot.
pub fn loss_plot(
    path: &Path,
    meta: &[f32],
    val: &[f32],
    support: &[f32],
    query: &[f32],
) -> Result<(), image::ImageError> {
    let mut img = RgbImage::from_pixel(2 * PANEL_W, PANEL_H, Rgb([255, 255, 255]));
    panel(&mut img, 0, &[(GREY, val), (BLUE, meta)]);
    panel(&mut img, PANEL_W, &[(ORANGE, support), (GREEN, query)]);
    img.save(path)
}
