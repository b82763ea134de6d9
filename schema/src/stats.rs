//! `meta/stats.json`: per feature min, max, mean, std, count and the quantiles
//! q01, q10, q50, q90, q99.
//!
//! Numeric features: exact statistics per episode, aggregated over episodes as
//! LeRobot does (min of minima, max of maxima, count-weighted mean, pooled
//! variance, count-weighted mean of the per-episode quantiles). Image features: per
//! channel over every pixel of every frame, scaled to [0, 1], computed exactly
//! from 256-bin histograms; the 16-bit depth images stay in millimetres, as LeRobot
//! keeps depth maps in their stored unit (65,536 bins). Quantiles use linear interpolation between order
//! statistics (NumPy's default). Memory stays bounded: only running sums are kept.

use serde_json::{json, Map, Value};

/// The quantiles recorded, with their JSON keys.
pub const QUANTILES: [(f64, &str); 5] = [(0.01, "q01"), (0.10, "q10"), (0.50, "q50"), (0.90, "q90"), (0.99, "q99")];

/// Statistics of one feature, one entry per vector component (or image channel).
#[derive(Debug, Clone, PartialEq)]
pub struct FeatureStats {
    /// Smallest value per entry.
    pub min: Vec<f64>,
    /// Largest value per entry.
    pub max: Vec<f64>,
    /// Mean per entry.
    pub mean: Vec<f64>,
    /// Population standard deviation per entry (divided by `count`, NumPy's default).
    pub std: Vec<f64>,
    /// Number of values each entry was computed over (frames; pixels for images).
    pub count: u64,
    /// One vector per entry of [`QUANTILES`].
    pub quantiles: [Vec<f64>; 5],
}

/// Linear-interpolation quantile of sorted values.
fn quantile_sorted(sorted: &[f64], q: f64) -> f64 {
    let pos = q * (sorted.len() - 1) as f64;
    let lo = pos.floor() as usize;
    let hi = pos.ceil() as usize;
    sorted[lo] + (sorted[hi] - sorted[lo]) * (pos - lo as f64)
}

impl FeatureStats {
    /// Exact statistics of `rows` (each of the same width). `rows` must not be empty.
    pub fn of_rows(rows: &[&[f64]]) -> Self {
        let n = rows.len();
        let d = rows[0].len();
        let mut s = Self::empty(d);
        s.count = n as u64;
        let mut column = vec![0.0; n];
        for j in 0..d {
            for (i, r) in rows.iter().enumerate() {
                column[i] = r[j];
            }
            let mean = column.iter().sum::<f64>() / n as f64;
            let var = column.iter().map(|x| (x - mean) * (x - mean)).sum::<f64>() / n as f64;
            column.sort_by(f64::total_cmp);
            s.min[j] = column[0];
            s.max[j] = column[n - 1];
            s.mean[j] = mean;
            s.std[j] = var.sqrt();
            for (k, (q, _)) in QUANTILES.iter().enumerate() {
                s.quantiles[k][j] = quantile_sorted(&column, *q);
            }
        }
        s
    }

    fn empty(d: usize) -> Self {
        Self {
            min: vec![0.0; d],
            max: vec![0.0; d],
            mean: vec![0.0; d],
            std: vec![0.0; d],
            count: 0,
            quantiles: std::array::from_fn(|_| vec![0.0; d]),
        }
    }

    /// The JSON object of this feature in `meta/stats.json`. `image` nests each
    /// channel's value as `[[v]]` (shape (3, 1, 1)), as LeRobot does.
    pub fn to_json(&self, image: bool) -> Value {
        let wrap = |v: &[f64]| -> Value {
            if image {
                Value::Array(v.iter().map(|x| json!([[x]])).collect())
            } else {
                json!(v)
            }
        };
        let mut m = Map::new();
        m.insert("min".into(), wrap(&self.min));
        m.insert("max".into(), wrap(&self.max));
        m.insert("mean".into(), wrap(&self.mean));
        m.insert("std".into(), wrap(&self.std));
        m.insert("count".into(), json!([self.count]));
        for (k, (_, key)) in QUANTILES.iter().enumerate() {
            m.insert((*key).into(), wrap(&self.quantiles[k]));
        }
        Value::Object(m)
    }
}

impl FeatureStats {
    /// The inverse of [`FeatureStats::to_json`]: one feature's object of
    /// `meta/stats.json`, vector entries as numbers or (images) as `[[v]]`.
    /// The error names the key and what is wrong with it.
    pub fn from_json(v: &Value) -> Result<Self, String> {
        let numbers = |key: &str| -> Result<Vec<f64>, String> {
            let entry = v.get(key).ok_or_else(|| format!("no `{key}`"))?;
            let list = entry.as_array().ok_or_else(|| format!("`{key}` is not a list"))?;
            list.iter()
                .map(|x| {
                    // An image channel's value is nested as [[v]].
                    let mut x = x;
                    while let Some([inner]) = x.as_array().map(Vec::as_slice) {
                        x = inner;
                    }
                    x.as_f64().ok_or_else(|| format!("`{key}` holds {x}, not a number"))
                })
                .collect()
        };
        let (mean, std, min, max) = (numbers("mean")?, numbers("std")?, numbers("min")?, numbers("max")?);
        let width = mean.len();
        for (key, list) in [("std", &std), ("min", &min), ("max", &max)] {
            if list.len() != width {
                return Err(format!("`{key}` has {} entries and `mean` {width}", list.len()));
            }
        }
        let count = match numbers("count")?.as_slice() {
            [c] if *c >= 0.0 && c.fract() == 0.0 => *c as u64,
            c => return Err(format!("`count` is {c:?}, expected one whole number")),
        };
        let mut quantiles: [Vec<f64>; 5] = std::array::from_fn(|_| Vec::new());
        for (k, (_, key)) in QUANTILES.iter().enumerate() {
            quantiles[k] = numbers(key)?;
        }
        Ok(Self { min, max, mean, std, count, quantiles })
    }
}

/// Running aggregate of per-episode [`FeatureStats`].
#[derive(Debug, Clone)]
pub struct StatsAggregator {
    min: Vec<f64>,
    max: Vec<f64>,
    sum_mean: Vec<f64>,
    sum_second_moment: Vec<f64>,
    sum_quantiles: [Vec<f64>; 5],
    count: u64,
}

impl StatsAggregator {
    /// An empty aggregate of features with `width` entries.
    pub fn new(width: usize) -> Self {
        Self {
            min: vec![f64::INFINITY; width],
            max: vec![f64::NEG_INFINITY; width],
            sum_mean: vec![0.0; width],
            sum_second_moment: vec![0.0; width],
            sum_quantiles: std::array::from_fn(|_| vec![0.0; width]),
            count: 0,
        }
    }

    /// Add one episode's statistics (of the aggregate's width), weighted by its `count`.
    pub fn add(&mut self, s: &FeatureStats) {
        let n = s.count as f64;
        for j in 0..self.min.len() {
            self.min[j] = self.min[j].min(s.min[j]);
            self.max[j] = self.max[j].max(s.max[j]);
            self.sum_mean[j] += n * s.mean[j];
            self.sum_second_moment[j] += n * (s.std[j] * s.std[j] + s.mean[j] * s.mean[j]);
            for k in 0..QUANTILES.len() {
                self.sum_quantiles[k][j] += n * s.quantiles[k][j];
            }
        }
        self.count += s.count;
    }

    /// The aggregate so far: min of minima, max of maxima, count-weighted means and
    /// quantiles, pooled standard deviation. With nothing added, min and max are ±∞.
    pub fn finish(&self) -> FeatureStats {
        let n = self.count.max(1) as f64;
        let mean: Vec<f64> = self.sum_mean.iter().map(|s| s / n).collect();
        let std = self.sum_second_moment.iter().zip(&mean).map(|(m2, m)| (m2 / n - m * m).max(0.0).sqrt()).collect();
        FeatureStats {
            min: self.min.clone(),
            max: self.max.clone(),
            mean,
            std,
            count: self.count,
            quantiles: std::array::from_fn(|k| self.sum_quantiles[k].iter().map(|s| s / n).collect()),
        }
    }
}

/// Per-channel 256-bin histogram of RGB pixel values.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ImageHistogram {
    /// `bins[channel][value]`: how many pixels have `value` in `channel` (R, G, B).
    pub bins: [[u64; 256]; 3],
}

impl Default for ImageHistogram {
    fn default() -> Self {
        Self { bins: [[0; 256]; 3] }
    }
}

impl ImageHistogram {
    /// Count one pixel's three channel values.
    pub fn add_rgb(&mut self, px: [u8; 3]) {
        for (bins, &v) in self.bins.iter_mut().zip(&px) {
            bins[v as usize] += 1;
        }
    }

    /// Non-zero bins as `(channel, value, count)`, a compact form for journals.
    pub fn to_sparse(&self) -> Vec<(u8, u8, u64)> {
        let mut out = Vec::new();
        for c in 0..3 {
            for v in 0..256 {
                if self.bins[c][v] != 0 {
                    out.push((c as u8, v as u8, self.bins[c][v]));
                }
            }
        }
        out
    }

    /// The inverse of [`ImageHistogram::to_sparse`]; `None` for a bad channel.
    pub fn from_sparse(entries: &[(u8, u8, u64)]) -> Option<Self> {
        let mut h = Self::default();
        for &(c, v, n) in entries {
            *h.bins.get_mut(c as usize)?.get_mut(v as usize)? += n;
        }
        Some(h)
    }

    /// Add the counts of `other` to these.
    pub fn merge(&mut self, other: &ImageHistogram) {
        for c in 0..3 {
            for v in 0..256 {
                self.bins[c][v] += other.bins[c][v];
            }
        }
    }

    /// Exact statistics of the pixel values scaled to [0, 1].
    pub fn stats(&self) -> FeatureStats {
        let channels: Vec<&[u64]> = self.bins.iter().map(|b| &b[..]).collect();
        histogram_stats(&channels, |v| v as f64 / 255.0)
    }
}

/// Exact statistics of values given as per-channel histograms: bin `v` of a
/// channel counts the values `value(v)` (increasing in `v`).
pub(crate) fn histogram_stats(channels: &[&[u64]], value: impl Fn(usize) -> f64) -> FeatureStats {
    let mut s = FeatureStats::empty(channels.len());
    for (c, bins) in channels.iter().enumerate() {
        let n: u64 = bins.iter().sum();
        s.count = n;
        if n == 0 {
            continue;
        }
        let mean = bins.iter().enumerate().map(|(v, &k)| k as f64 * value(v)).sum::<f64>() / n as f64;
        let var = bins.iter().enumerate().map(|(v, &k)| k as f64 * (value(v) - mean).powi(2)).sum::<f64>() / n as f64;
        // The k-th smallest value (0-based) from the cumulative counts.
        let kth = |k: u64| -> f64 {
            let mut seen = 0;
            for (v, &cnt) in bins.iter().enumerate() {
                seen += cnt;
                if seen > k {
                    return value(v);
                }
            }
            value(bins.len() - 1)
        };
        s.min[c] = kth(0);
        s.max[c] = kth(n - 1);
        s.mean[c] = mean;
        s.std[c] = var.sqrt();
        for (k, (q, _)) in QUANTILES.iter().enumerate() {
            let pos = q * (n - 1) as f64;
            let (lo, hi) = (pos.floor() as u64, pos.ceil() as u64);
            let (a, b) = (kth(lo), kth(hi));
            s.quantiles[k][c] = a + (b - a) * (pos - lo as f64);
        }
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stats_read_back_as_written_for_vectors_and_images() {
        let rows: Vec<Vec<f64>> = (0..7).map(|i| vec![i as f64, 2.0 * i as f64 - 3.0, 0.5]).collect();
        let refs: Vec<&[f64]> = rows.iter().map(|r| r.as_slice()).collect();
        let s = FeatureStats::of_rows(&refs);
        for image in [false, true] {
            assert_eq!(FeatureStats::from_json(&s.to_json(image)).unwrap(), s, "image {image}");
        }
        let mut bad = s.to_json(false);
        bad["std"] = json!([1.0]);
        assert!(FeatureStats::from_json(&bad).unwrap_err().contains("`std` has 1 entries"));
        bad = s.to_json(false);
        bad.as_object_mut().unwrap().remove("mean");
        assert_eq!(FeatureStats::from_json(&bad).unwrap_err(), "no `mean`");
    }

    #[test]
    fn row_stats_match_hand_computed_values() {
        let data = [[1.0, 10.0], [2.0, 20.0], [3.0, 30.0], [4.0, 40.0], [5.0, 50.0]];
        let rows: Vec<&[f64]> = data.iter().map(|r| r.as_slice()).collect();
        let s = FeatureStats::of_rows(&rows);
        assert_eq!(s.min, vec![1.0, 10.0]);
        assert_eq!(s.max, vec![5.0, 50.0]);
        assert_eq!(s.mean, vec![3.0, 30.0]);
        assert!((s.std[0] - 2f64.sqrt()).abs() < 1e-12);
        // NumPy: np.quantile([1,2,3,4,5], 0.1) == 1.4
        assert!((s.quantiles[1][0] - 1.4).abs() < 1e-12);
        assert_eq!(s.quantiles[2][1], 30.0);
    }

    #[test]
    fn pooled_aggregate_equals_stats_of_all_rows() {
        let a = [[1.0], [2.0], [3.0]];
        let b = [[10.0], [20.0]];
        let ra: Vec<&[f64]> = a.iter().map(|r| r.as_slice()).collect();
        let rb: Vec<&[f64]> = b.iter().map(|r| r.as_slice()).collect();
        let mut agg = StatsAggregator::new(1);
        agg.add(&FeatureStats::of_rows(&ra));
        agg.add(&FeatureStats::of_rows(&rb));
        let all: Vec<&[f64]> = ra.iter().chain(&rb).copied().collect();
        let exact = FeatureStats::of_rows(&all);
        let got = agg.finish();
        assert_eq!(got.count, 5);
        assert_eq!((got.min[0], got.max[0]), (1.0, 20.0));
        assert!((got.mean[0] - exact.mean[0]).abs() < 1e-12);
        assert!((got.std[0] - exact.std[0]).abs() < 1e-12);
    }

    #[test]
    fn histogram_stats_equal_row_stats_of_the_same_pixels() {
        let mut h = ImageHistogram::default();
        let values: Vec<u8> = (0..1000u32).map(|i| ((i * 37) % 251) as u8).collect();
        for &v in &values {
            h.add_rgb([v, 255 - v, 7]);
        }
        let rows: Vec<[f64; 3]> =
            values.iter().map(|&v| [v as f64 / 255.0, (255 - v) as f64 / 255.0, 7.0 / 255.0]).collect();
        let refs: Vec<&[f64]> = rows.iter().map(|r| r.as_slice()).collect();
        let exact = FeatureStats::of_rows(&refs);
        let got = h.stats();
        for c in 0..3 {
            assert!((got.mean[c] - exact.mean[c]).abs() < 1e-12);
            assert!((got.std[c] - exact.std[c]).abs() < 1e-9);
            assert_eq!(got.min[c], exact.min[c]);
            assert_eq!(got.max[c], exact.max[c]);
            for k in 0..5 {
                assert!((got.quantiles[k][c] - exact.quantiles[k][c]).abs() < 1e-12);
            }
        }
    }
}
