//! Process-wide settings for training speed, applied once by [`prepare`]
//! (called by [`crate::train()`], evaluation and `trainer bench`; the `trainer`
//! binary calls it first thing, while it has one thread, so that the variable
//! below is set before any thread could read the environment). Neither
//! changes results.
//!
//! * candle 0.11 runs large elementwise ops on its own spinning thread pool,
//!   one op at a time, which fights with the trainer's parallelism over the
//!   tasks of a meta-batch ([`crate::maml::Learner::meta_gradient`]) for the
//!   same cores: unless the user set `CANDLE_NUM_THREADS`, it is set to 1 (ops
//!   run in the calling thread). Takes effect only before candle's first such op.
//! * glibc's malloc serves large blocks with fresh `mmap`s and returns freed
//!   memory to the system at once, so every step's tensors (a few MB each) would
//!   page-fault and be zeroed by the kernel again: on glibc the mmap and trim
//!   thresholds are raised to 256 MiB, so freed blocks are reused (the peak
//!   resident size is the same, it is just kept).

/// Apply the settings (once per process).
pub fn prepare() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        if std::env::var_os("CANDLE_NUM_THREADS").is_none() {
            std::env::set_var("CANDLE_NUM_THREADS", "1");
        }
        #[cfg(all(target_os = "linux", target_env = "gnu"))]
        {
            const LIMIT: libc::c_int = 256 << 20;
            // SAFETY: mallopt only changes allocator parameters; it is thread-safe in glibc.
            unsafe {
                libc::mallopt(libc::M_MMAP_THRESHOLD, LIMIT);
                libc::mallopt(libc::M_TRIM_THRESHOLD, LIMIT);
            }
        }
    });
}
