//! Why a run stops before its last epoch: a request to stop (the `trainer`
//! binary requests one on SIGINT or SIGTERM) or a loss that is no longer finite.
//!
//! Training checks [`requested`] after every meta-step and while decoding
//! frames; it then stops with [`Interrupted`], keeping the last checkpoint and
//! leaving no temporary file. A non-finite meta loss, validation loss or weight
//! stops it with [`Diverged`], also keeping the last (good) checkpoint. Both
//! are errors, so the binary exits non-zero; `tune` records a diverged trial as
//! such (score NaN) and goes on.

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};

static REQUESTED: AtomicBool = AtomicBool::new(false);

/// Ask the running training (or search) of this process to stop at the next
/// meta-step. Safe to call from a signal handler's thread.
pub fn request() {
    REQUESTED.store(true, Ordering::SeqCst);
}

/// Whether a stop was requested.
pub fn requested() -> bool {
    REQUESTED.load(Ordering::SeqCst)
}

/// A run stopped on request: the work since its last checkpoint is dropped.
#[derive(Debug, Clone, PartialEq)]
pub struct Interrupted {
    /// The epoch that was running (0: the dataset was being loaded).
    pub epoch: usize,
    /// The last checkpoint kept, if any.
    pub last_checkpoint: Option<PathBuf>,
}

impl std::fmt::Display for Interrupted {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        if self.epoch == 0 {
            return write!(
                f,
                "interrupted while loading the dataset; nothing was written (run the same command again)"
            );
        }
        write!(f, "interrupted during epoch {}", self.epoch)?;
        match &self.last_checkpoint {
            Some(c) => write!(f, "; the last checkpoint is {} (continue with --resume)", c.display()),
            None => write!(f, "; no checkpoint was written (run the same command again to start over)"),
        }
    }
}

impl std::error::Error for Interrupted {}

/// A run stopped because a loss or a weight became NaN or infinite.
#[derive(Debug, Clone, PartialEq)]
pub struct Diverged {
    /// The epoch that was running (1-based).
    pub epoch: usize,
    /// What stopped being finite, e.g. "the meta loss of meta-step 3" and its value.
    pub what: String,
    /// The last checkpoint kept (all of whose losses and weights were finite), if any.
    pub last_checkpoint: Option<PathBuf>,
}

impl std::fmt::Display for Diverged {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "epoch {}: {}: the run diverged and was stopped", self.epoch, self.what)?;
        match &self.last_checkpoint {
            Some(c) => write!(f, "; the last good checkpoint is {}", c.display())?,
            None => write!(f, "; no checkpoint was written")?,
        }
        write!(f, " (try a lower outer_lr or inner_lr, or max_grad_norm > 0)")
    }
}

impl std::error::Error for Diverged {}
