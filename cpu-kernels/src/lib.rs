//! # bricklay-cpu-kernels — the policy network's CPU ops for candle
//!
//! candle 0.11's CPU backend runs a small convolutional policy correctly but
//! slowly: its `conv2d` backward is two direct loops, its attention blocks are
//! composites of several passes with a temporary each, and every intermediate
//! image tensor of the trunk is a graph node whose gradient buffer backward
//! zero-fills, allocates and adds. This crate replaces those hot paths with
//! candle custom ops (`CustomOp1/2/3`), so that the trainer keeps candle's
//! tensors, autodiff and devices and changes nothing but the speed:
//!
//! * [`conv2d`]: `act(conv(x, w) + b)` as im2col + gemm forward, gemm + col2im
//!   backward, bias and activation fused, the images' input gradient skipped;
//!   gradients of any order (the backward of each of its three ops is made of
//!   the other two);
//! * [`channel_mean`], [`channel_scale`], [`channel_pool`], [`spatial_scale`]:
//!   Squeeze-and-Excitation and spatial attention, one pass forward and one
//!   backward each;
//! * [`trunk`]: the whole image trunk (conv1, SE, conv2, spatial attention,
//!   conv3, conv4; [`TrunkSpec`], [`TRUNK_PARAMS`] parameters) as one op for
//!   first-order training.
//!
//! Two properties are the crate's contract, and its tests check both against
//! candle's own ops: the values and gradients (first and second order) are
//! candle's to rounding, and results do not depend on the number of threads
//! (work is split over images, reductions run in an order fixed by the
//! shapes). Where candle keeps gradients in the graph (second-order MAML,
//! [`with_second_order_grads`]) the backward is composed of differentiable ops;
//! where it detaches (first order) it is one native pass. CPU tensors, f32 and
//! f64; other devices use candle's ops (the trainer chooses).
//!
//! The crate depends on candle-core, gemm (the matrix kernels candle's matmul
//! uses) and rayon only; everything but the ops and their specs is private.

#![deny(missing_docs)]

mod conv;
mod grad_mode;
mod ops;
mod storage;
#[cfg(test)]
mod test_support;
mod trunk;

pub use conv::{conv2d, Act};
pub use grad_mode::{
    enable_second_order_grads_for_process, second_order_grads_enabled, with_second_order_grads, DO_NOT_DETACH_VAR,
};
pub use ops::{channel_mean, channel_pool, channel_scale, spatial_scale};
pub use trunk::{slot, trunk, TrunkSpec, TRUNK_PARAMS};
