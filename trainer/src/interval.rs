//! Confidence intervals for evaluation results.
//!
//! Rollouts of one task share its wall, its shots and its adapted policy, so
//! they are not independent: a task is the unit of resampling. Two intervals:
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
//! * [`t_interval`] (from `bricklay-eval-report`, re-exported) — Student's t interval of a mean over independent
//!   replicates (training seeds): `mean ± t₀.₉₇₅,ₙ₋₁ · s / √n`.

pub use bricklay_eval_report::interval::{t_interval, t_quantile_975, Interval};

use crate::rng::SplitMix64;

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

    fn mean(v: &[f64]) -> f64 {
        v.iter().sum::<f64>() / v.len() as f64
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
