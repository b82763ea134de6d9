//! 95 % intervals of evaluation results: the interval type every report
//! carries, and the two ways of computing one.
//!
//! Rollouts of one task share its wall, its shots and its adapted policy, so
//! they are not independent: a task is the unit of resampling.
//!
//! * [`task_bootstrap`] — a **task-level percentile bootstrap** of a mean over
//!   tasks: the tasks are resampled with replacement [`BOOTSTRAP_RESAMPLES`]
//!   times from a fixed seed, the statistic is the mean of the resampled
//!   per-task values, and the interval is the 2.5th and 97.5th percentile of
//!   those means. For a paired difference the per-task values are the
//!   differences of two policies on the same tasks, shots and rollouts, so the
//!   task-to-task variation they share cancels. The same resampling (seed and
//!   task count) is used for every policy and setting of a report, so the
//!   intervals are deterministic and comparable.
//! * [`t_interval`] — Student's t interval of a mean over independent
//!   replicates (training seeds): `mean ± t₀.₉₇₅,ₙ₋₁ · s / √n`.

use bricklay_schema::splitmix::SplitMix64;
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

/// Resamples of a task-level bootstrap.
pub const BOOTSTRAP_RESAMPLES: usize = 2000;
/// The bootstrap's seed: fixed, so a report's intervals are a function of its results.
pub const BOOTSTRAP_SEED: u64 = 0xB007_57A9;

/// The task-level percentile bootstrap interval (95 %) of the mean of
/// `per_task` (one value per task). `None` for no tasks.
pub fn task_bootstrap(per_task: &[f64]) -> Option<Interval> {
    let n = per_task.len();
    if n == 0 || per_task.iter().any(|v| !v.is_finite()) {
        return None;
    }
    let mut rng = SplitMix64::derive(BOOTSTRAP_SEED, &[n as u64]);
    let mut means: Vec<f64> =
        (0..BOOTSTRAP_RESAMPLES).map(|_| (0..n).map(|_| per_task[rng.below(n)]).sum::<f64>() / n as f64).collect();
    means.sort_by(f64::total_cmp);
    // Percentiles by the nearest rank on the sorted resample means.
    let at = |p: f64| means[((BOOTSTRAP_RESAMPLES as f64 * p).ceil() as usize).clamp(1, BOOTSTRAP_RESAMPLES) - 1];
    Some(Interval { low: at(0.025), high: at(0.975) })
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

    #[test]
    fn bootstrap_is_deterministic_and_brackets_the_mean() {
        let v: Vec<f64> = (0..20).map(|k| [1.0, 0.8, 0.6, 1.0, 0.4][k % 5]).collect();
        let a = task_bootstrap(&v).unwrap();
        assert_eq!(Some(a), task_bootstrap(&v));
        let m = mean(&v);
        assert!(a.low < m && m < a.high, "{a:?} around {m}");
        // The standard error of this mean is about 0.051: a 95 % interval is about ±0.1.
        assert!((a.high - a.low) > 0.12 && (a.high - a.low) < 0.28, "{a:?}");
        // Identical tasks: no spread, whatever the resampling.
        assert_eq!(task_bootstrap(&[0.6; 7]), Some(Interval { low: 0.6, high: 0.6 }));
        assert_eq!(task_bootstrap(&[]), None);
        assert_eq!(task_bootstrap(&[f64::NAN, 1.0]), None);
    }

    #[test]
    fn bootstrap_of_a_paired_difference_cancels_shared_task_effects() {
        // Two policies whose per-task success varies a lot between tasks, one
        // always 0.2 better: the unpaired intervals overlap, the paired one is
        // exactly the shift.
        let a: Vec<f64> = (0..20).map(|k| [0.0, 0.2, 0.4, 0.6, 0.8][k % 5]).collect();
        let b: Vec<f64> = a.iter().map(|x| x + 0.2).collect();
        let (ia, ib) = (task_bootstrap(&a).unwrap(), task_bootstrap(&b).unwrap());
        assert!(ia.high > ib.low, "unpaired intervals overlap: {ia:?} {ib:?}");
        let d: Vec<f64> = b.iter().zip(&a).map(|(x, y)| x - y).collect();
        let id = task_bootstrap(&d).unwrap();
        assert!((id.low - 0.2).abs() < 1e-12 && (id.high - 0.2).abs() < 1e-12, "{id:?}");
        assert!(id.excludes(0.0));
    }
}
