//! Root package of the bricklay workspace. It has no code of its own: it owns the
//! end-to-end tests in `tests/` that run across the crates (generate → validate →
//! train → evaluate).
