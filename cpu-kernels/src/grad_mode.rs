//! Whether a backward pass keeps gradients differentiable: candle's switch,
//! read in one place.
//!
//! candle detaches the gradients it computes (first order) unless the
//! environment variable `CANDLE_GRAD_DO_NOT_DETACH` is set when a thread first
//! runs backward; it reads the variable once per thread. The kernels follow the
//! same switch the same way ([`keeps_graph`]), so that a thread's candle ops
//! and these kernels always agree on the mode.

use candle_core::{Device, Result, Tensor, Var};

/// The environment variable candle reads, once per thread, to keep gradients
/// differentiable.
pub const DO_NOT_DETACH_VAR: &str = "CANDLE_GRAD_DO_NOT_DETACH";

fn set_in_environment() -> bool {
    std::env::var(DO_NOT_DETACH_VAR).map(|s| !s.is_empty() && s != "0").unwrap_or(false)
}

thread_local! {
    /// `CANDLE_GRAD_DO_NOT_DETACH`, as this thread first saw it (as candle reads it).
    static DO_NOT_DETACH: bool = set_in_environment();
}

/// Whether the backward being run keeps gradients differentiable: `grad`
/// itself is part of a graph, or this thread's candle keeps them.
pub(crate) fn keeps_graph(grad: &Tensor) -> bool {
    grad.track_op() || DO_NOT_DETACH.with(|b| *b)
}

/// Whether backward in this thread keeps gradients in the graph (so that they
/// can be differentiated again): a probe of candle itself.
pub fn second_order_grads_enabled() -> bool {
    let probe = || -> Result<bool> {
        // (3x)²: the gradient passes an intermediate node, which is where candle
        // detaches unless told not to.
        let x = Var::new(2f64, &Device::Cpu)?;
        let g = (x.as_tensor() * 3.0)?.sqr()?.backward()?;
        let Some(g) = g.get(x.as_tensor()) else { return Ok(false) };
        Ok(g.backward()?.get(x.as_tensor()).is_some())
    };
    probe().unwrap_or(false)
}

/// Turns second-order gradients on for this process: sets
/// `CANDLE_GRAD_DO_NOT_DETACH=1`, which candle and these kernels read in each
/// thread when it first runs backward. A binary calls this once, at the start,
/// when its work needs second-order MAML; [`with_second_order_grads`] then has
/// nothing to set. First-order code detaches explicitly, so the setting does
/// not change its results.
///
/// # Safety
///
/// No other thread may be running: changing the environment while another
/// thread may read it is undefined behaviour on most platforms (which is why
/// `std::env::set_var` is `unsafe` from edition 2024 on).
pub unsafe fn enable_second_order_grads_for_process() {
    std::env::set_var(DO_NOT_DETACH_VAR, "1");
}

/// Run `f` where backward keeps gradients differentiable: in this thread if it
/// already does, else in a new thread (which reads the variable afresh). When
/// the process has not been prepared by
/// [`enable_second_order_grads_for_process`] — a library caller, a test — the
/// variable is set here first, while other threads may run: the one remaining
/// `set_var` in threaded code, which the binaries never reach.
pub fn with_second_order_grads<T: Send>(f: impl FnOnce() -> T + Send) -> T {
    if second_order_grads_enabled() {
        return f();
    }
    if !set_in_environment() {
        std::env::set_var(DO_NOT_DETACH_VAR, "1");
    }
    std::thread::scope(|s| s.spawn(f).join().expect("training thread panicked"))
}
