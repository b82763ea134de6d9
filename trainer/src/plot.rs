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

/// Colours of the evaluated policies, in report order.
pub const POLICY_COLOURS: [[u8; 3]; 6] = [BLUE, GREY, ORANGE, GREEN, [148, 103, 189], [214, 39, 40]];

fn fill(img: &mut RgbImage, x0: i64, y0: i64, x1: i64, y1: i64, c: [u8; 3]) {
    for y in y0.max(0)..y1.min(img.height() as i64) {
        for x in x0.max(0)..x1.min(img.width() as i64) {
            img.put_pixel(x as u32, y as u32, Rgb(c));
        }
    }
}

fn axes(img: &mut RgbImage, left: i64, top: i64, w: i64, h: i64) {
    line(img, (left, top), (left, top + h), [0, 0, 0]);
    line(img, (left, top + h), (left + w, top + h), [0, 0, 0]);
    for k in 1..=4 {
        let y = top + h - h * k / 4;
        for x in (left..left + w).step_by(6) {
            img.put_pixel(x as u32, y as u32, Rgb([210, 210, 210]));
        }
    }
}

/// Per-task success like the paper's Fig. 7: one panel per tolerance setting
/// (top to bottom), one group of bars per task, one bar per policy (colours
/// [`POLICY_COLOURS`]); the y axis runs from 0 to 1 with grid lines at quarters.
/// `success[policy][task][setting]`.
pub fn success_bars(path: &Path, success: &[Vec<Vec<f64>>], settings: usize) -> Result<(), image::ImageError> {
    let tasks = success.iter().map(|p| p.len()).max().unwrap_or(0).max(1);
    let policies = success.len().max(1);
    let bar = (560 / (tasks * (policies + 1)) as u32).clamp(1, 12);
    let panel_w = (bar * (tasks * (policies + 1)) as u32).max(200) + 2 * MARGIN;
    let panel_h = 180;
    let mut img = RgbImage::from_pixel(panel_w, panel_h * settings.max(1) as u32, Rgb([255, 255, 255]));
    for s in 0..settings {
        let (left, top) = (MARGIN as i64, (s as u32 * panel_h + 15) as i64);
        let (w, h) = ((panel_w - 2 * MARGIN) as i64, (panel_h - 30) as i64);
        axes(&mut img, left, top, w, h);
        for (p, per_task) in success.iter().enumerate() {
            let c = POLICY_COLOURS[p % POLICY_COLOURS.len()];
            for (t, v) in per_task.iter().enumerate() {
                let v = v.get(s).copied().unwrap_or(0.0).clamp(0.0, 1.0);
                let x = left + 1 + ((t * (policies + 1) + p) as u32 * bar) as i64;
                let y = top + h - (v * h as f64).round() as i64;
                fill(&mut img, x, y, x + bar as i64, top + h, c);
            }
        }
    }
    img.save(path)
}

/// Outline histograms of `series` (one per policy, colours [`POLICY_COLOURS`])
/// over `[0, max]` in 30 bins, with vertical red lines at `marks`.
fn histogram_panel(img: &mut RgbImage, x_off: u32, series: &[Vec<f64>], max: f64, marks: &[f64]) {
    const BINS: usize = 30;
    let (left, top) = ((x_off + MARGIN) as i64, MARGIN as i64);
    let (w, h) = ((PANEL_W - 2 * MARGIN) as i64, (PANEL_H - 2 * MARGIN) as i64);
    axes(img, left, top, w, h);
    let counts: Vec<[usize; BINS]> = series
        .iter()
        .map(|v| {
            let mut c = [0usize; BINS];
            for &x in v.iter().filter(|x| x.is_finite()) {
                c[((x / max * BINS as f64) as usize).min(BINS - 1)] += 1;
            }
            c
        })
        .collect();
    let ymax = counts.iter().flat_map(|c| c.iter()).copied().max().unwrap_or(0).max(1);
    for &m in marks {
        let x = left + ((m / max).clamp(0.0, 1.0) * w as f64).round() as i64;
        for y in (top..top + h).step_by(3) {
            img.put_pixel(x as u32, y as u32, Rgb([214, 39, 40]));
        }
    }
    for (p, c) in counts.iter().enumerate() {
        let colour = POLICY_COLOURS[p % POLICY_COLOURS.len()];
        let mut prev = (left, top + h);
        for (b, &n) in c.iter().enumerate() {
            let y = top + h - (n as i64 * h) / ymax as i64;
            let (x0, x1) = (left + (b as i64 * w) / BINS as i64, left + ((b as i64 + 1) * w) / BINS as i64);
            line(img, prev, (x0, y), colour);
            line(img, (x0, y), (x1, y), colour);
            prev = (x1, y);
        }
        line(img, prev, (left + w, top + h), colour);
    }
}

/// The error histograms: (a) position error (mm), (b) yaw error (degrees).
pub fn error_histograms(
    path: &Path,
    position_mm: &[Vec<f64>],
    yaw_deg: &[Vec<f64>],
    position_marks: &[f64],
    yaw_marks: &[f64],
) -> Result<(), image::ImageError> {
    let range = |series: &[Vec<f64>], marks: &[f64]| {
        let tol = marks.iter().copied().fold(0.0, f64::max);
        let mut all: Vec<f64> = series.iter().flatten().copied().filter(|x| x.is_finite()).collect();
        all.sort_by(f64::total_cmp);
        let p95 = all.get(((all.len() as f64 - 1.0) * 0.95).max(0.0) as usize).copied().unwrap_or(0.0);
        (2.0 * tol).max(p95).max(1e-9)
    };
    let mut img = RgbImage::from_pixel(2 * PANEL_W, PANEL_H, Rgb([255, 255, 255]));
    histogram_panel(&mut img, 0, position_mm, range(position_mm, position_marks), position_marks);
    histogram_panel(&mut img, PANEL_W, yaw_deg, range(yaw_deg, yaw_marks), yaw_marks);
    img.save(path)
}

/// `eval-success.png` and `eval-errors.png` of a report.
pub fn eval_plots(dir: &Path, report: &crate::eval::EvalReport) -> Result<(), image::ImageError> {
    let success: Vec<Vec<Vec<f64>>> =
        report.policies.iter().map(|p| p.tasks.iter().map(|t| t.success.clone()).collect()).collect();
    success_bars(&dir.join("eval-success.png"), &success, report.tolerances.len())?;
    let errors = |f: fn(&crate::rollout::PoseError) -> f64| -> Vec<Vec<f64>> {
        report
            .policies
            .iter()
            .map(|p| p.tasks.iter().flat_map(|t| t.rollouts.iter()).filter_map(|r| r.closest.as_ref().map(f)).collect())
            .collect()
    };
    let pos_marks: Vec<f64> = report.tolerances.iter().map(|t| t.position_mm).collect();
    let yaw_marks: Vec<f64> = report.tolerances.iter().map(|t| t.yaw_deg).collect();
    error_histograms(
        &dir.join("eval-errors.png"),
        &errors(|e| e.position_mm),
        &errors(|e| e.yaw_deg),
        &pos_marks,
        &yaw_marks,
    )
}
