//! A small seeded random number generator (SplitMix64): the trainer's and the
//! evaluation's.
//!
//! candle's CPU RNG cannot be seeded, so initialisation and every sampling
//! decision of the trainer draw from this generator, and so do the bootstrap
//! resamples of an evaluation's intervals. SplitMix64 is a fixed,
//! portable function of its state: the same seed gives the same stream on every
//! machine. Independent streams are derived from `(seed, tags…)` so that, e.g.,
//! epoch 7's sampling does not depend on how many numbers epochs 0–6 drew (which
//! is what makes `--resume` reproduce an uninterrupted run).

/// SplitMix64 (Steele, Lea and Flood, 2014).
#[derive(Debug, Clone)]
pub struct SplitMix64 {
    state: u64,
}

fn mix(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

impl SplitMix64 {
    /// The generator whose state is `seed` (use [`SplitMix64::derive`] for a
    /// stream of a purpose).
    pub fn new(seed: u64) -> Self {
        Self { state: seed }
    }

    /// A stream derived from a seed and a path of tags (purpose, epoch, …).
    pub fn derive(seed: u64, tags: &[u64]) -> Self {
        let mut s = mix(seed ^ 0x5EED_B41C_u64);
        for &t in tags {
            s = mix(s ^ mix(t.wrapping_add(0x9E37_79B9_7F4A_7C15)));
        }
        Self::new(s)
    }

    /// The next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.state = self.state.wrapping_add(0x9E37_79B9_7F4A_7C15);
        mix(self.state)
    }

    /// Uniform in [0, 1) with 53 random bits.
    pub fn next_f64(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// Standard normal (Box–Muller).
    pub fn normal(&mut self) -> f64 {
        let u = 1.0 - self.next_f64(); // (0, 1]
        let v = self.next_f64();
        (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
    }

    /// Uniform integer in `0..n` (`n > 0`), without modulo bias.
    pub fn below(&mut self, n: usize) -> usize {
        assert!(n > 0, "below(0)");
        let n = n as u64;
        let zone = u64::MAX - u64::MAX % n;
        loop {
            let v = self.next_u64();
            if v < zone {
                return (v % n) as usize;
            }
        }
    }

    /// Fisher–Yates shuffle.
    pub fn shuffle<T>(&mut self, items: &mut [T]) {
        for i in (1..items.len()).rev() {
            let j = self.below(i + 1);
            items.swap(i, j);
        }
    }

    /// `k` distinct indices of `0..n` in random order (all of them, shuffled, if `k ≥ n`).
    pub fn choose(&mut self, n: usize, k: usize) -> Vec<usize> {
        let mut all: Vec<usize> = (0..n).collect();
        let k = k.min(n);
        for i in 0..k {
            let j = i + self.below(n - i);
            all.swap(i, j);
        }
        all.truncate(k);
        all
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn streams_are_reproducible_and_distinct() {
        let a: Vec<u64> = (0..4).map(|_| SplitMix64::derive(7, &[1, 2]).next_u64()).collect();
        assert!(a.windows(2).all(|w| w[0] == w[1]));
        assert_ne!(SplitMix64::derive(7, &[1, 2]).next_u64(), SplitMix64::derive(7, &[1, 3]).next_u64());
        assert_ne!(SplitMix64::derive(7, &[1]).next_u64(), SplitMix64::derive(8, &[1]).next_u64());
    }

    #[test]
    fn choose_gives_distinct_indices_in_range() {
        let mut r = SplitMix64::new(3);
        for _ in 0..100 {
            let mut c = r.choose(15, 10);
            assert_eq!(c.len(), 10);
            c.sort();
            c.dedup();
            assert_eq!(c.len(), 10);
            assert!(c.iter().all(|&i| i < 15));
        }
        let u = r.next_f64();
        assert!((0.0..1.0).contains(&u));
    }
}
