//! Seeded, portable random streams.
//!
//! Every random choice in bricklay comes from a stream named by the run's seed and
//! by what it is for, so a dataset is a pure function of (generator version,
//! config, seed) and any shard can recompute any task's randomness on its own.
//!
//! # Generator
//!
//! The generator is ChaCha20 ([`rand_chacha::ChaCha20Rng`]). Its output is the
//! ChaCha20 key stream, fixed by the cipher's definition and checked by the crate
//! against reference vectors, so it is the same on every platform and in every
//! version. `next_u64` joins two consecutive 32-bit words, low word first.
//!
//! # Streams: key derivation
//!
//! A stream is named by four 64-bit numbers `(seed, domain, a, b)`. Its ChaCha20 key
//! is their little-endian bytes concatenated (32 bytes) and its nonce (stream id)
//! is 0:
//!
//! ```text
//! key = le64(seed) ‖ le64(domain) ‖ le64(a) ‖ le64(b)
//! ```
//!
//! The map from names to keys is injective, so distinct names never share a
//! stream, and the ChaCha20 block function (a pseudo-random function of its key)
//! is the mixing function: streams of neighbouring names are unrelated. The domain
//! is an ASCII tag read as a little-endian integer, see [`Domain`].
//!
//! # Numbers from a stream
//!
//! Only the raw 64-bit outputs of ChaCha20 are used; the conversions are defined
//! here rather than taken from `rand`'s distributions (whose algorithms may change
//! between versions):
//!
//! * [`uniform01`]: `(next_u64 >> 11) · 2⁻⁵³`, in `[0, 1)`;
//! * [`below`]: the integer in `0..n` by rejection: draw `x = next_u64` until
//!   `x < 2⁶⁴ − (2⁶⁴ mod n)`, return `x mod n`;
//! * [`shuffle`]: Fisher–Yates from the last index down, swapping `i` with
//!   `below(i + 1)`.

use rand_chacha::rand_core::{Rng, SeedableRng};
use rand_chacha::ChaCha20Rng;

/// The generator behind every stream.
pub type StreamRng = ChaCha20Rng;

/// What a stream is for. The tag is the ASCII name, zero-padded to 8 bytes, read
/// as a little-endian `u64`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Domain {
    /// Per trial (`a` = task index, `b` = trial index): planning, settling noise.
    Trial,
    /// Per task, shared by its trials (`a` = task index, `b` = 0).
    Task,
    /// Latin Hypercube design of one class (`a` = class index, `b` = 0).
    Design,
    /// Motion planning of one trial (`a` = task index, `b` = trial index · 2³²
    /// + planning attempt), see [`plan_stream`].
    Plan,
    /// Plans of the expert's corrections at visited states (DAgger relabelling).
    Relabel,
}

impl Domain {
    /// The tag used in the key.
    pub const fn tag(self) -> u64 {
        let name: &[u8; 8] = match self {
            Domain::Trial => b"trial\0\0\0",
            Domain::Task => b"task\0\0\0\0",
            Domain::Design => b"design\0\0",
            Domain::Plan => b"plan\0\0\0\0",
            Domain::Relabel => b"relabel\0",
        };
        u64::from_le_bytes(*name)
    }
}

/// The stream named `(seed, domain, a, b)` (see the module documentation).
pub fn keyed_stream(seed: u64, domain: Domain, a: u64, b: u64) -> StreamRng {
    let mut key = [0u8; 32];
    for (chunk, word) in key.chunks_exact_mut(8).zip([seed, domain.tag(), a, b]) {
        chunk.copy_from_slice(&word.to_le_bytes());
    }
    ChaCha20Rng::from_seed(key)
}

/// The stream of one trial of one task.
pub fn stream(seed: u64, task: u64, trial: u64) -> StreamRng {
    keyed_stream(seed, Domain::Trial, task, trial)
}

/// The stream of one task, for choices shared by all its trials.
pub fn task_stream(seed: u64, task: u64) -> StreamRng {
    keyed_stream(seed, Domain::Task, task, 0)
}

/// The stream of the Latin Hypercube design of one design class.
pub fn design_stream(seed: u64, class_index: u64) -> StreamRng {
    keyed_stream(seed, Domain::Design, class_index, 0)
}

/// The stream of planning attempt `attempt` of trial `trial` of task `task`.
pub fn plan_stream(seed: u64, task: u64, trial: u64, attempt: u32) -> StreamRng {
    keyed_stream(seed, Domain::Plan, task, (trial << 32) | attempt as u64)
}

/// The stream of the expert's correction at step `frame` of a rollout of
/// trial `trial` of task `task`.
pub fn relabel_stream(seed: u64, task: u64, trial: u64, frame: u64) -> StreamRng {
    keyed_stream(seed, Domain::Relabel, task, (trial << 32) | (frame & 0xFFFF_FFFF))
}

/// A uniform number in `[0, 1)` with 53 random bits.
pub fn uniform01(rng: &mut StreamRng) -> f64 {
    (rng.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
}

/// A uniform number in `[lo, hi)` (`lo` when `lo == hi`).
pub fn uniform(rng: &mut StreamRng, lo: f64, hi: f64) -> f64 {
    lo + (hi - lo) * uniform01(rng)
}

/// A uniform integer in `0..n`, without modulo bias. Returns 0 for `n == 0`
/// without drawing.
pub fn below(rng: &mut StreamRng, n: u64) -> u64 {
    if n == 0 {
        return 0;
    }
    // 2^64 mod n, computed without overflow.
    let excess = (u64::MAX % n + 1) % n;
    let limit = u64::MAX - excess; // accept x <= limit: (limit + 1) is a multiple of n
    loop {
        let x = rng.next_u64();
        if x <= limit {
            return x % n;
        }
    }
}

/// Shuffles `items` in place (Fisher–Yates, see the module documentation).
pub fn shuffle<T>(rng: &mut StreamRng, items: &mut [T]) {
    for i in (1..items.len()).rev() {
        let j = below(rng, i as u64 + 1) as usize;
        items.swap(i, j);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn streams_are_reproducible_and_distinct() {
        let draw = |mut r: StreamRng| -> Vec<u64> { (0..4).map(|_| r.next_u64()).collect() };
        assert_eq!(draw(stream(7, 3, 2)), draw(stream(7, 3, 2)));
        let reference = draw(stream(7, 3, 2));
        for other in [stream(8, 3, 2), stream(7, 2, 3), stream(7, 3, 3), task_stream(7, 3), design_stream(7, 3)] {
            assert_ne!(draw(other), reference);
        }
    }

    /// The generator is the ChaCha20 cipher itself: with an all-zero key and nonce
    /// its key stream starts `76 b8 e0 ad a0 f1 3d 90 …` (RFC 7539, appendix A.1,
    /// test vector 1).
    #[test]
    fn zero_key_matches_the_chacha20_reference_stream() {
        let mut key_stream = ChaCha20Rng::from_seed([0; 32]);
        assert_eq!(key_stream.next_u32(), u32::from_le_bytes([0x76, 0xb8, 0xe0, 0xad]));
        assert_eq!(key_stream.next_u32(), u32::from_le_bytes([0xa0, 0xf1, 0x3d, 0x90]));
        assert_eq!(Domain::Trial.tag(), u64::from_le_bytes(*b"trial\0\0\0"));
    }

    #[test]
    fn uniform_and_below_stay_in_range() {
        let mut rng = stream(1, 0, 0);
        let mut counts = [0usize; 7];
        for _ in 0..7000 {
            let u = uniform01(&mut rng);
            assert!((0.0..1.0).contains(&u));
            counts[below(&mut rng, 7) as usize] += 1;
        }
        // Each bucket expects 1000; 5 σ ≈ 150.
        assert!(counts.iter().all(|&c| (850..=1150).contains(&c)), "{counts:?}");
        assert_eq!(below(&mut rng, 1), 0);
        assert_eq!(below(&mut rng, 0), 0);
    }

    #[test]
    fn shuffle_is_a_permutation() {
        let mut rng = stream(5, 1, 1);
        let mut v: Vec<usize> = (0..100).collect();
        shuffle(&mut rng, &mut v);
        let mut sorted = v.clone();
        sorted.sort_unstable();
        assert_eq!(sorted, (0..100).collect::<Vec<_>>());
        assert_ne!(v, sorted);
    }
}
