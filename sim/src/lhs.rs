//! Seeded Latin Hypercube Sampling of wall designs, per design class.
//!
//! A class with `d` drawn parameters ([`ClassParams::drawn_params`]) and `n`
//! tasks gets an `n`-point Latin hypercube in `d` dimensions: each parameter's
//! range is cut into `n` equal strata and every stratum holds exactly one design.
//!
//! # Algorithm (the exact draw order, for reproducibility)
//!
//! From the stream [`rng::design_stream`]`(seed, class.index())`, for each drawn
//! parameter `j` in storage order:
//!
//! 1. a permutation `π_j` of `0..n`: the identity shuffled by [`rng::shuffle`];
//! 2. for each design `i` in `0..n`: `x_ij = (π_j(i) + uniform01) / n`.
//!
//! The value is `lo + x_ij·(hi − lo)` over the parameter's range, kept inside the
//! range against rounding. Parameters the class does not draw are 0.

use crate::rng::{self, StreamRng};
use crate::wall::{ClassParams, DesignClass, WallParams};

/// `n` points of a Latin hypercube in `[0, 1)^dims`, as `points[i][j]`
/// (draw order in the module documentation). For every dimension `j`,
/// `floor(n · points[i][j])` takes each value `0..n` exactly once.
pub fn latin_hypercube(rng: &mut StreamRng, n: usize, dims: usize) -> Vec<Vec<f64>> {
    let mut points = vec![vec![0.0; dims]; n];
    let mut strata: Vec<usize> = Vec::with_capacity(n);
    let below_one = 1.0 - f64::EPSILON / 2.0;
    for j in 0..dims {
        strata.clear();
        strata.extend(0..n);
        rng::shuffle(rng, &mut strata);
        for (point, &stratum) in points.iter_mut().zip(&strata) {
            let x = (stratum as f64 + rng::uniform01(rng)) / n as f64;
            // (n − 1 + u)/n can round up to 1 for u close to 1.
            point[j] = x.min(below_one);
        }
    }
    points
}

/// `n` designs of one class: a Latin hypercube over the class's drawn
/// parameters, seeded by `(seed, class)`. The same arguments give the same
/// designs on every machine.
pub fn sample_class(seed: u64, class: DesignClass, n: usize) -> Vec<WallParams> {
    let params = class.drawn_params();
    let mut stream = rng::design_stream(seed, class.index() as u64);
    latin_hypercube(&mut stream, n, params.len())
        .into_iter()
        .map(|point| {
            let mut design = WallParams::default();
            for (&param, &x) in params.iter().zip(&point) {
                let range = param.range();
                let value = range.min + x * (range.max - range.min);
                design.set(param, value.clamp(range.min, range.max));
            }
            design
        })
        .collect()
}

/// How many of `n_tasks` tasks each class gets when tasks are dealt round-robin
/// ([`DesignClass::ALL`] order): `n_tasks / 5`, plus one for the first
/// `n_tasks % 5` classes.
pub fn class_counts(n_tasks: usize) -> [usize; 5] {
    let classes = DesignClass::ALL.len();
    std::array::from_fn(|c| n_tasks / classes + usize::from(c < n_tasks % classes))
}

/// `n_tasks` designs balanced across the classes: task `t` is of class
/// `DesignClass::ALL[t % 5]` and is design `t / 5` of that class's
/// [`sample_class`]`(seed, class, class_counts(n_tasks)[class])`.
pub fn sample_balanced(seed: u64, n_tasks: usize) -> Vec<(DesignClass, WallParams)> {
    let counts = class_counts(n_tasks);
    let per_class: Vec<Vec<WallParams>> =
        DesignClass::ALL.iter().zip(counts).map(|(&class, n)| sample_class(seed, class, n)).collect();
    let classes = DesignClass::ALL.len();
    (0..n_tasks)
        .map(|t| {
            let c = t % classes;
            (DesignClass::ALL[c], per_class[c][t / classes])
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::wall::Param;

    /// The Latin property: in every drawn dimension each of the n strata of the
    /// range holds exactly one design.
    #[test]
    fn every_stratum_is_hit_once_per_dimension() {
        for class in DesignClass::ALL {
            for n in [1, 2, 7, 80, 400] {
                let designs = sample_class(42, class, n);
                assert_eq!(designs.len(), n);
                for &param in class.drawn_params() {
                    let r = param.range();
                    let mut hits = vec![0usize; n];
                    for d in &designs {
                        let x = (d.get(param) - r.min) / (r.max - r.min);
                        let stratum = ((x * n as f64).floor() as usize).min(n - 1);
                        hits[stratum] += 1;
                    }
                    assert!(hits.iter().all(|&h| h == 1), "{class} {param} n={n}: {hits:?}");
                }
            }
        }
    }

    #[test]
    fn unsampled_parameters_are_zero_and_designs_validate() {
        for class in DesignClass::ALL {
            for d in sample_class(3, class, 50) {
                d.validate_for(class).unwrap();
                for param in Param::ALL {
                    if !class.draws(param) {
                        assert_eq!(d.get(param), 0.0, "{class} {param}");
                    }
                }
                assert!(Param::Frequency.range().contains(d.frequency));
            }
        }
    }

    #[test]
    fn sampling_is_deterministic_and_seed_dependent() {
        let a = sample_class(11, DesignClass::Wave, 30);
        assert_eq!(a, sample_class(11, DesignClass::Wave, 30));
        assert_ne!(a, sample_class(12, DesignClass::Wave, 30));
        // Classes draw from distinct streams: same seed, different designs.
        let straight = sample_class(11, DesignClass::Straight, 30);
        assert_ne!(a[0].start_x, straight[0].start_x);
    }

    #[test]
    fn points_fill_the_unit_cube() {
        let mut r = rng::design_stream(0, 0);
        let points = latin_hypercube(&mut r, 1000, 3);
        for j in 0..3 {
            let mean = points.iter().map(|p| p[j]).sum::<f64>() / 1000.0;
            assert!((mean - 0.5).abs() < 0.01, "{mean}");
            assert!(points.iter().all(|p| (0.0..1.0).contains(&p[j])));
        }
        // Dimensions are shuffled independently: they are not all equal.
        assert!(points.iter().any(|p| (p[0] * 1000.0).floor() != (p[1] * 1000.0).floor()));
    }

    #[test]
    fn tasks_are_balanced_round_robin() {
        assert_eq!(class_counts(400), [80; 5]);
        assert_eq!(class_counts(12), [3, 3, 2, 2, 2]);
        assert_eq!(class_counts(0), [0; 5]);
        let tasks = sample_balanced(5, 12);
        assert_eq!(tasks.len(), 12);
        for (t, (class, design)) in tasks.iter().enumerate() {
            assert_eq!(*class, DesignClass::ALL[t % 5]);
            assert_eq!(*design, sample_class(5, *class, class_counts(12)[class.index()])[t / 5]);
        }
    }

    /// DESIGN §2: 20,000 sampled designs have no overlapping neighbours, and only
    /// a rare `wave-rotated` design comes under the 1 cm clearance.
    #[test]
    fn sampled_designs_never_overlap() {
        use crate::wall::REQUIRED_CLEARANCE;
        let mut tight = Vec::new();
        let mut smallest = f64::INFINITY;
        for class in DesignClass::ALL {
            for design in sample_class(2024, class, 4000) {
                let c = design.clearance();
                assert!(!c.overlaps(), "{class}: {design:?} overlaps: {c:?}");
                smallest = smallest.min(c.min_gap);
                if c.is_tighter_than(REQUIRED_CLEARANCE) {
                    tight.push(class);
                }
            }
        }
        eprintln!("20,000 designs: smallest gap {smallest:.4} m, {} under {REQUIRED_CLEARANCE} m", tight.len());
        assert!(tight.iter().all(|c| *c == DesignClass::WaveRotated), "{tight:?}");
        assert!(tight.len() < 20, "{} tight designs", tight.len());
    }
}
