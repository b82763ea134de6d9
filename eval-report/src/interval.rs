//! 95 % intervals of evaluation results: the interval type every report
//! carries, and Student's t interval of a mean over independent replicates
//! (training seeds): `mean ± t₀.₉₇₅,ₙ₋₁ · s / √n`. (The task-level bootstrap
//! that fills a report's intervals is the evaluation's, in the trainer.)

use serde::{Deserialize, Serialize};

/// A two-sided 95 % interval.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Interval {
    /// The lower bound (in the unit of the statistic: a fraction for success rates).
    pub low: f64,
    /// The upper bound.
    pub high: f64,
}

impl Interval {
    /// Whether the interval excludes `v`.
    pub fn excludes(&self, v: f64) -> bool {
        v < self.low || v > self.high
    }
}

fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len() as f64
}

/// The 97.5th percentile of Student's t with `df` degrees of freedom (`df ≥ 1`).
pub fn t_quantile_975(df: usize) -> f64 {
    // Exact to three decimals for 1–30; beyond, the Cornish–Fisher expansion
    // around the normal quantile (error below 1e-4 for df > 30).
    const TABLE: [f64; 30] = [
        12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228, 2.201, 2.179, 2.160, 2.145, 2.131,
        2.120, 2.110, 2.101, 2.093, 2.086, 2.080, 2.074, 2.069, 2.064, 2.060, 2.056, 2.052, 2.048, 2.045, 2.042,
    ];
    match df {
        0 => f64::NAN,
        1..=30 => TABLE[df - 1],
        _ => {
            let z: f64 = 1.959_964;
            let n = df as f64;
            z + (z.powi(3) + z) / (4.0 * n) + (5.0 * z.powi(5) + 16.0 * z.powi(3) + 3.0 * z) / (96.0 * n * n)
        }
    }
}

/// Student's t interval (95 %) of the mean of independent `values`; `None`
/// for fewer than two values.
pub fn t_interval(values: &[f64]) -> Option<Interval> {
    let n = values.len();
    if n < 2 || values.iter().any(|v| !v.is_finite()) {
        return None;
    }
    let m = mean(values);
    let var = values.iter().map(|v| (v - m).powi(2)).sum::<f64>() / (n - 1) as f64;
    let half = t_quantile_975(n - 1) * (var / n as f64).sqrt();
    Some(Interval { low: m - half, high: m + half })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn t_interval_matches_a_hand_computation() {
        // mean 0.7, s = 0.1, n = 3: 0.7 ± 4.303 · 0.1 / √3.
        let i = t_interval(&[0.6, 0.7, 0.8]).unwrap();
        let half = 4.303 * 0.1 / 3f64.sqrt();
        assert!((i.low - (0.7 - half)).abs() < 1e-12 && (i.high - (0.7 + half)).abs() < 1e-12, "{i:?}");
        assert_eq!(t_interval(&[0.5, 0.5]), Some(Interval { low: 0.5, high: 0.5 }));
        assert_eq!(t_interval(&[0.5]), None);
        // The expansion continues the table smoothly and tends to the normal quantile.
        assert!((t_quantile_975(31) - 2.040).abs() < 2e-3, "{}", t_quantile_975(31));
        assert!((t_quantile_975(120) - 1.980).abs() < 1e-3, "{}", t_quantile_975(120));
        assert!((t_quantile_975(100_000) - 1.960).abs() < 1e-3);
    }
}
