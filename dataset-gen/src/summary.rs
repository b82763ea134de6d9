//! `stats`: a human summary of a dataset — counts per class and split, episode
//! lengths, feasibility and settling — and optional PNG plots of the design space
//! and of the episode lengths. Reads only the meta files, never the frames.

use std::fmt::Write;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use bricklay_schema::{Dataset, DesignClass, Split};

fn median(mut v: Vec<f64>) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// The summary as text.
pub fn summary(ds: &Dataset) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "{} {} (schema {}, {} {}), seed {}: {} tasks, {} episodes, {} frames at {} fps",
        ds.root().display(),
        ds.meta.dataset_version,
        ds.meta.schema_version,
        ds.meta.generator.name,
        ds.meta.generator.version,
        ds.meta.seed,
        ds.info.total_tasks,
        ds.info.total_episodes,
        ds.info.total_frames,
        ds.info.fps
    );
    let _ = writeln!(
        s,
        "\n{:<13} {:>5} {:>5} {:>4} {:>4} {:>8} {:>8} {:>4} {:>4} {:>7}",
        "class", "tasks", "train", "val", "test", "episodes", "mean len", "min", "max", "stable"
    );
    for class in DesignClass::ALL {
        let tasks: Vec<_> = ds.tasks.iter().filter(|t| t.design_class == class).collect();
        let eps: Vec<_> = ds.episodes.iter().filter(|e| e.design_class == class).collect();
        let n = |split| tasks.iter().filter(|t| t.split == split).count();
        let lens: Vec<u64> = eps.iter().map(|e| e.length).collect();
        let stable = eps.iter().filter(|e| e.outcome.stable).count();
        let _ = writeln!(
            s,
            "{:<13} {:>5} {:>5} {:>4} {:>4} {:>8} {:>8.1} {:>4} {:>4} {:>6.1}%",
            class.as_str(),
            tasks.len(),
            n(Split::Train),
            n(Split::Val),
            n(Split::Test),
            eps.len(),
            lens.iter().sum::<u64>() as f64 / lens.len().max(1) as f64,
            lens.iter().min().copied().unwrap_or(0),
            lens.iter().max().copied().unwrap_or(0),
            100.0 * stable as f64 / eps.len().max(1) as f64
        );
    }
    let f = &ds.meta.feasibility;
    let _ = writeln!(
        s,
        "\nfeasibility: {} of {} requested trials written, {} failed, {} designs tighter than the clearance",
        f.trials_written,
        f.trials_requested,
        f.failed_trials.len(),
        f.tight_designs.len()
    );
    let mut reasons: std::collections::BTreeMap<&str, usize> = Default::default();
    for t in &f.failed_trials {
        *reasons.entry(t.reason.split(':').next().unwrap_or("other")).or_default() += 1;
    }
    for (r, n) in reasons {
        let _ = writeln!(s, "  {r}: {n}");
    }
    let disp: Vec<f64> = ds.episodes.iter().map(|e| e.outcome.settle_displacement_m as f64 * 1000.0).collect();
    let yaw: Vec<f64> = ds.episodes.iter().map(|e| (e.outcome.settle_yaw_change_deg as f64).abs()).collect();
    let _ = writeln!(
        s,
        "settling: displacement median {:.2} mm, max {:.2} mm; |yaw change| median {:.3}°, max {:.3}°",
        median(disp.clone()),
        disp.iter().copied().fold(0.0, f64::max),
        median(yaw.clone()),
        yaw.iter().copied().fold(0.0, f64::max)
    );
    s
}

/// Class colours of the plots.
fn colour(class: DesignClass) -> [u8; 3] {
    match class {
        DesignClass::Straight => [31, 119, 180],
        DesignClass::Staggered => [255, 127, 14],
        DesignClass::Rotated => [44, 160, 44],
        DesignClass::Wave => [214, 39, 40],
        DesignClass::WaveRotated => [148, 103, 189],
    }
}

struct Canvas {
    img: image::RgbImage,
}

impl Canvas {
    fn new(w: u32, h: u32) -> Self {
        Self { img: image::RgbImage::from_pixel(w, h, image::Rgb([255, 255, 255])) }
    }
    fn rect(&mut self, x0: i64, y0: i64, x1: i64, y1: i64, c: [u8; 3]) {
        let (w, h) = (self.img.width() as i64, self.img.height() as i64);
        for y in y0.max(0)..y1.min(h) {
            for x in x0.max(0)..x1.min(w) {
                self.img.put_pixel(x as u32, y as u32, image::Rgb(c));
            }
        }
    }
    /// A panel's frame: axes along the left and bottom.
    fn axes(&mut self, x: i64, y: i64, w: i64, h: i64) {
        self.rect(x, y + h, x + w, y + h + 1, [0, 0, 0]);
        self.rect(x - 1, y, x, y + h + 1, [0, 0, 0]);
    }
    fn save(&self, path: &Path) -> Result<()> {
        let tmp = bricklay_schema::paths::temporary(path);
        self.img
            .save_with_format(&tmp, image::ImageFormat::Png)
            .with_context(|| format!("{}: cannot be written", tmp.display()))?;
        std::fs::rename(&tmp, path).with_context(|| format!("{}: cannot be written", path.display()))?;
        Ok(())
    }
}

/// Write `design-space.png` (four panels of parameter pairs, one dot per task,
/// coloured by class, each axis spanning the parameter's range) and
/// `episode-lengths.png` (a histogram per class, stacked) into `dir`.
pub fn plots(ds: &Dataset, dir: &Path) -> Result<Vec<PathBuf>> {
    std::fs::create_dir_all(dir).with_context(|| format!("{}: cannot be created", dir.display()))?;
    let ranges: Vec<_> = ds.meta.wall_parameters.iter().map(|p| p.range).collect();
    let pairs = [(0, 1), (2, 7), (3, 4), (5, 6)];
    let (pw, ph, pad) = (300i64, 300i64, 30i64);
    let mut c = Canvas::new((pairs.len() as i64 * (pw + pad) + pad) as u32, (ph + 2 * pad) as u32);
    for (i, &(a, b)) in pairs.iter().enumerate() {
        let x0 = pad + i as i64 * (pw + pad);
        c.axes(x0, pad, pw, ph);
        for t in &ds.tasks {
            let fx = (t.params[a] - ranges[a].min) / (ranges[a].max - ranges[a].min);
            let fy = (t.params[b] - ranges[b].min) / (ranges[b].max - ranges[b].min);
            let (px, py) = (x0 + (fx * pw as f64) as i64, pad + ph - (fy * ph as f64) as i64);
            c.rect(px - 2, py - 2, px + 3, py + 3, colour(t.design_class));
        }
    }
    let design = dir.join("design-space.png");
    c.save(&design)?;

    let max_len = ds.episodes.iter().map(|e| e.length).max().unwrap_or(1) as usize;
    let mut counts = vec![[0u32; 5]; max_len + 1];
    for e in &ds.episodes {
        let k = DesignClass::ALL.iter().position(|c| *c == e.design_class).unwrap_or(0);
        counts[e.length as usize][k] += 1;
    }
    let peak = counts.iter().map(|c| c.iter().sum::<u32>()).max().unwrap_or(1).max(1);
    let (w, h) = (600i64, 300i64);
    let bar = (w / (max_len as i64 + 1)).max(1);
    let mut c = Canvas::new((w + 2 * pad) as u32, (h + 2 * pad) as u32);
    c.axes(pad, pad, w, h);
    for (len, per_class) in counts.iter().enumerate() {
        let mut top = pad + h;
        for (k, &n) in per_class.iter().enumerate() {
            let px = (n as i64 * h) / peak as i64;
            let x = pad + len as i64 * bar;
            c.rect(x, top - px, x + bar.max(2) - 1, top, colour(DesignClass::ALL[k]));
            top -= px;
        }
    }
    let lengths = dir.join("episode-lengths.png");
    c.save(&lengths)?;
    Ok(vec![design, lengths])
}
