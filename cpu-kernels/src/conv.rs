//! 2-D convolution for candle's CPU backend as custom ops: im2col + gemm
//! forward, gemm + col2im backward, with the bias and the activation fused in.
//!
//! candle 0.11's CPU `conv2d` backward goes through `conv_transpose2d` and a
//! batch-transposed `conv2d`, both direct loops; these ops cast all three
//! products (output, input gradient, weight gradient) as matrix products on the
//! `gemm` crate (the kernels candle's own `matmul` uses) and skip the input
//! gradient where the input needs none (the images).
//!
//! [`conv2d`] computes `act(conv(x, w) + b)` for `x` `[B, C, H, W]`, `w`
//! `[O, C, kh, kw]`, `b` `[O]`, zero padding `padding` on every side and stride
//! `stride`: `[B, O, (H + 2p − kh) / s + 1, (W + 2p − kw) / s + 1]`. Any
//! height/width parity works (no padding workaround needed), f32 and f64.
//!
//! Gradients of any order: the backward of the convolution is two more ops,
//! the input gradient (a transposed convolution) and the weight gradient, and
//! the backward of each of the three is made of the other two. Where candle
//! detaches gradients (first order, its default) the backward is computed in
//! one fused pass with no graph; where it keeps them
//! (`CANDLE_GRAD_DO_NOT_DETACH`, second-order MAML) it is composed of these
//! differentiable ops.
//!
//! Determinism: work is split over fixed groups of images (the group size
//! depends on the shapes only), each computed by single-threaded gemm calls,
//! and the weight and bias gradients are summed over the groups in order, so
//! the results do not depend on the number of threads.

use candle_core::backend::BackendStorage;
use candle_core::{bail, CpuStorage, CustomOp2, CustomOp3, Layout, Result, Shape, Tensor, WithDType};
use gemm::{gemm, Parallelism};

use crate::storage::{dims4, on_dtype, slice, with_data};
use rayon::prelude::*;

/// Activation fused after the bias.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Act {
    /// None: `y = x`.
    Identity,
    /// `max(x, 0)`.
    Relu,
    /// `tanh(x)`.
    Tanh,
    /// `1 / (1 + e^−x)`.
    Sigmoid,
}

impl Act {
    #[inline(always)]
    pub(crate) fn apply<T: WithDType>(self, v: T) -> T {
        match self {
            Act::Identity => v,
            Act::Relu => {
                if v > T::zero() {
                    v
                } else {
                    T::zero()
                }
            }
            Act::Tanh => T::from_f64(v.to_f64().tanh()),
            Act::Sigmoid => T::from_f64(1.0 / (1.0 + (-v.to_f64()).exp())),
        }
    }

    /// `row[i] = act(row[i] + bias)`.
    pub(crate) fn add_bias_apply<T: WithDType>(self, row: &mut [T], bias: T) {
        let zero = T::zero();
        match self {
            Act::Identity => row.iter_mut().for_each(|v| *v += bias),
            Act::Relu => row.iter_mut().for_each(|v| {
                let t = *v + bias;
                *v = if t > zero { t } else { zero };
            }),
            Act::Tanh | Act::Sigmoid => row.iter_mut().for_each(|v| *v = self.apply(*v + bias)),
        }
    }

    /// `dst[i] = grad[i] · act'` at the outputs `y`.
    pub(crate) fn times_slope<T: WithDType>(self, dst: &mut [T], grad: &[T], y: &[T]) {
        let (zero, one) = (T::zero(), T::one());
        let it = dst.iter_mut().zip(grad).zip(y);
        match self {
            Act::Identity => dst.copy_from_slice(grad),
            Act::Relu => it.for_each(|((d, &g), &y)| *d = if y > zero { g } else { zero }),
            Act::Tanh => it.for_each(|((d, &g), &y)| *d = g * (one - y * y)),
            Act::Sigmoid => it.for_each(|((d, &g), &y)| *d = g * (y - y * y)),
        }
    }

    /// `grad · act'(pre-activation)` as differentiable tensor ops on the output `y`.
    fn slope_tensor(self, grad: &Tensor, y: &Tensor) -> Result<Tensor> {
        match self {
            Act::Identity => Ok(grad.clone()),
            // The mask is a constant: relu'' = 0 almost everywhere.
            Act::Relu => grad * y.gt(0.0)?.to_dtype(y.dtype())?,
            Act::Tanh => grad * y.sqr()?.affine(-1.0, 1.0)?,
            Act::Sigmoid => grad * (y - y.sqr()?)?,
        }
    }
}

/// `Σ xs`, in eight interleaved partial sums (so that it vectorises; the order
/// depends on the length only).
pub(crate) fn sum<T: WithDType>(xs: &[T]) -> T {
    let mut acc = [T::zero(); 8];
    let chunks = xs.chunks_exact(8);
    let tail = chunks.remainder();
    for c in chunks {
        for (a, &v) in acc.iter_mut().zip(c) {
            *a += v;
        }
    }
    let mut total = ((acc[0] + acc[4]) + (acc[2] + acc[6])) + ((acc[1] + acc[5]) + (acc[3] + acc[7]));
    for &v in tail {
        total += v;
    }
    total
}

/// `Σ a·b`, as [`sum`].
pub(crate) fn dot<T: WithDType>(a: &[T], b: &[T]) -> T {
    let mut acc = [T::zero(); 8];
    let n = a.len().min(b.len());
    let (ca, cb) = (a[..n].chunks_exact(8), b[..n].chunks_exact(8));
    let tail = n - n % 8;
    for (x, y) in ca.zip(cb) {
        for ((s, &x), &y) in acc.iter_mut().zip(x).zip(y) {
            *s += x * y;
        }
    }
    let mut total = ((acc[0] + acc[4]) + (acc[2] + acc[6])) + ((acc[1] + acc[5]) + (acc[3] + acc[7]));
    for (&x, &y) in a[tail..n].iter().zip(&b[tail..n]) {
        total += x * y;
    }
    total
}

/// Shapes of one convolution.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct Geom {
    pub(crate) b: usize,
    pub(crate) c: usize,
    pub(crate) h: usize,
    pub(crate) w: usize,
    pub(crate) o: usize,
    pub(crate) kh: usize,
    pub(crate) kw: usize,
    pub(crate) oh: usize,
    pub(crate) ow: usize,
    pub(crate) stride: usize,
    pub(crate) pad: usize,
}

/// Columns (output pixels) per gemm at least: smaller outputs are grouped.
const MIN_COLUMNS: usize = 512;

impl Geom {
    pub(crate) fn new(
        b: usize,
        c: usize,
        (h, w): (usize, usize),
        o: usize,
        (kh, kw): (usize, usize),
        stride: usize,
        pad: usize,
    ) -> Result<Self> {
        if stride == 0 || kh == 0 || kw == 0 || h + 2 * pad < kh || w + 2 * pad < kw {
            bail!("conv2d: kernel {kh}×{kw} (stride {stride}, padding {pad}) does not fit a {h}×{w} input");
        }
        let oh = (h + 2 * pad - kh) / stride + 1;
        let ow = (w + 2 * pad - kw) / stride + 1;
        Ok(Self { b, c, h, w, o, kh, kw, oh, ow, stride, pad })
    }

    pub(crate) fn l(&self) -> usize {
        self.oh * self.ow
    }

    fn k(&self) -> usize {
        self.c * self.kh * self.kw
    }

    fn in_size(&self) -> usize {
        self.c * self.h * self.w
    }

    fn out_size(&self) -> usize {
        self.o * self.l()
    }

    /// Images per group.
    fn group(&self) -> usize {
        MIN_COLUMNS.div_ceil(self.l().max(1)).clamp(1, self.b.max(1))
    }

    fn groups(&self) -> usize {
        self.b.div_ceil(self.group())
    }

    fn x_shape(&self) -> Shape {
        (self.b, self.c, self.h, self.w).into()
    }

    fn w_shape(&self) -> Shape {
        (self.o, self.c, self.kh, self.kw).into()
    }

    fn y_shape(&self) -> Shape {
        (self.b, self.o, self.oh, self.ow).into()
    }
}

/// Scratch buffers reused across calls in each thread: large fresh allocations
/// would cost a page fault per 4 KiB on every call.
pub(crate) trait Scratch: WithDType {
    fn pool<R>(f: impl FnOnce(&mut Vec<Vec<Self>>) -> R) -> R;

    /// A buffer of at least `n` elements (contents unspecified).
    fn take(n: usize) -> Vec<Self> {
        let mut v = Self::pool(|p| p.pop()).unwrap_or_default();
        if v.len() < n {
            v.resize(n, Self::zero());
        }
        v
    }

    fn give(v: Vec<Self>) {
        Self::pool(|p| {
            if p.len() < 8 {
                p.push(v)
            }
        })
    }
}

thread_local! {
    static POOL_F32: std::cell::RefCell<Vec<Vec<f32>>> = const { std::cell::RefCell::new(Vec::new()) };
    static POOL_F64: std::cell::RefCell<Vec<Vec<f64>>> = const { std::cell::RefCell::new(Vec::new()) };
}

impl Scratch for f32 {
    fn pool<R>(f: impl FnOnce(&mut Vec<Vec<Self>>) -> R) -> R {
        POOL_F32.with(|p| f(&mut p.borrow_mut()))
    }
}

impl Scratch for f64 {
    fn pool<R>(f: impl FnOnce(&mut Vec<Vec<Self>>) -> R) -> R {
        POOL_F64.with(|p| f(&mut p.borrow_mut()))
    }
}

/// The stride-`s` phase planes of an image: plane `(c, py, px)` holds
/// `x[c, s·i + py, s·j + px]` at row `i + top`, column `j + left`, with zeros
/// around (the conv's zero padding), so that every kernel offset reads whole
/// contiguous rows of one plane: im2col and col2im become row copies and adds.
#[derive(Debug, Clone, Copy)]
struct Phases {
    top: usize,
    left: usize,
    rows: usize,
    cols: usize,
}

impl Phases {
    fn new(g: &Geom) -> Self {
        let (s, p) = (g.stride as i64, g.pad as i64);
        // Kernel offset k reads plane row oy + floor((k − p) / s) (+ top).
        let top = (-(-p).div_euclid(s)) as usize;
        let left = top;
        let span = |n: usize, k: usize, out: usize| -> usize {
            let hi = (k as i64 - 1 - p).div_euclid(s);
            let need = out as i64 + hi + top as i64;
            (top + n.div_ceil(g.stride)).max(need.max(0) as usize)
        };
        Self { top, left, rows: span(g.h, g.kh, g.oh), cols: span(g.w, g.kw, g.ow) }
    }

    fn plane(&self) -> usize {
        self.rows * self.cols
    }

    fn len(&self, g: &Geom) -> usize {
        g.c * g.stride * g.stride * self.plane()
    }

    /// Plane index and the first element of kernel offset (ky, kx) for output (0, 0).
    #[inline(always)]
    fn offset(&self, g: &Geom, c: usize, ky: usize, kx: usize) -> usize {
        let (s, p) = (g.stride as i64, g.pad as i64);
        let (dy, dx) = (ky as i64 - p, kx as i64 - p);
        let plane = (c * g.stride + dy.rem_euclid(s) as usize) * g.stride + dx.rem_euclid(s) as usize;
        let row = (dy.div_euclid(s) + self.top as i64) as usize;
        let col = (dx.div_euclid(s) + self.left as i64) as usize;
        plane * self.plane() + row * self.cols + col
    }

    /// Where `x[c, iy, ix]` lives.
    #[inline(always)]
    fn at(&self, g: &Geom, c: usize, iy: usize, ix: usize) -> usize {
        let s = g.stride;
        let plane = (c * s + iy % s) * s + ix % s;
        plane * self.plane() + (iy / s + self.top) * self.cols + ix / s + self.left
    }
}

/// The phase planes of image `x` `[C, H, W]` into `buf`.
fn to_phases<T: WithDType>(g: &Geom, ph: &Phases, x: &[T], buf: &mut [T]) {
    buf[..ph.len(g)].fill(T::zero());
    for c in 0..g.c {
        for iy in 0..g.h {
            let row = &x[(c * g.h + iy) * g.w..(c * g.h + iy + 1) * g.w];
            match g.stride {
                1 => {
                    let at = ph.at(g, c, iy, 0);
                    buf[at..at + g.w].copy_from_slice(row);
                }
                // One pass over the row, even and odd columns to their planes
                // (a strided gather per phase is several times slower).
                2 if g.w > 1 => {
                    let (even, odd) = two_planes(buf, ph.at(g, c, iy, 0), ph.at(g, c, iy, 1), g.w);
                    for ((e, o), pair) in even.iter_mut().zip(odd.iter_mut()).zip(row.chunks_exact(2)) {
                        *e = pair[0];
                        *o = pair[1];
                    }
                    if g.w % 2 == 1 {
                        even[g.w / 2] = row[g.w - 1];
                    }
                }
                s => {
                    for px in 0..s.min(g.w) {
                        let at = ph.at(g, c, iy, px);
                        let n = (g.w - px).div_ceil(s);
                        for (d, &v) in buf[at..at + n].iter_mut().zip(row[px..].iter().step_by(s)) {
                            *d = v;
                        }
                    }
                }
            }
        }
    }
}

/// The even- and odd-column parts of one image row in the stride-2 phase
/// planes: `ceil(w / 2)` elements at `even`, `floor(w / 2)` at `odd` (`odd > even`).
#[inline(always)]
fn two_planes<T>(buf: &mut [T], even: usize, odd: usize, w: usize) -> (&mut [T], &mut [T]) {
    let (lo, hi) = buf.split_at_mut(odd);
    (&mut lo[even..even + w.div_ceil(2)], &mut hi[..w / 2])
}

/// Adds the image part of phase planes `buf` into `dx` `[C, H, W]`.
fn add_from_phases<T: WithDType>(g: &Geom, ph: &Phases, buf: &[T], dx: &mut [T]) {
    for c in 0..g.c {
        for iy in 0..g.h {
            let row = &mut dx[(c * g.h + iy) * g.w..(c * g.h + iy + 1) * g.w];
            match g.stride {
                1 => {
                    let at = ph.at(g, c, iy, 0);
                    row.iter_mut().zip(&buf[at..at + g.w]).for_each(|(d, &v)| *d += v);
                }
                2 if g.w > 1 => {
                    let (at_even, at_odd) = (ph.at(g, c, iy, 0), ph.at(g, c, iy, 1));
                    let even = &buf[at_even..at_even + g.w.div_ceil(2)];
                    let odd = &buf[at_odd..at_odd + g.w / 2];
                    for ((&e, &o), pair) in even.iter().zip(odd).zip(row.chunks_exact_mut(2)) {
                        pair[0] += e;
                        pair[1] += o;
                    }
                    if g.w % 2 == 1 {
                        row[g.w - 1] += even[g.w / 2];
                    }
                }
                s => {
                    for px in 0..s.min(g.w) {
                        let at = ph.at(g, c, iy, px);
                        let n = (g.w - px).div_ceil(s);
                        for (d, &v) in row[px..].iter_mut().step_by(s).zip(&buf[at..at + n]) {
                            *d += v;
                        }
                    }
                }
            }
        }
    }
}

/// im2col of one image `x` `[C, H, W]` into `cols` `[K, ld]` at column offset
/// `col0`: row `(c, ky, kx)`, column `col0 + oy·ow + ox`.
fn im2col<T: Scratch>(g: &Geom, x: &[T], cols: &mut [T], ld: usize, col0: usize) {
    let ph = Phases::new(g);
    let mut buf = T::take(ph.len(g));
    to_phases(g, &ph, x, &mut buf);
    let ow = g.ow;
    for c in 0..g.c {
        for ky in 0..g.kh {
            for kx in 0..g.kw {
                let row = (c * g.kh + ky) * g.kw + kx;
                let dst = &mut cols[row * ld + col0..row * ld + col0 + g.l()];
                let src = &buf[ph.offset(g, c, ky, kx)..];
                for (oy, out) in dst.chunks_exact_mut(ow).enumerate() {
                    out.copy_from_slice(&src[oy * ph.cols..oy * ph.cols + ow]);
                }
            }
        }
    }
    T::give(buf);
}

/// The adjoint of [`im2col`]: adds `cols` `[K, ld]` (from column `col0`) into
/// the image `dx` `[C, H, W]`.
fn col2im<T: Scratch>(g: &Geom, cols: &[T], ld: usize, col0: usize, dx: &mut [T]) {
    let ph = Phases::new(g);
    let mut buf = T::take(ph.len(g));
    buf[..ph.len(g)].fill(T::zero());
    let ow = g.ow;
    for c in 0..g.c {
        for ky in 0..g.kh {
            for kx in 0..g.kw {
                let row = (c * g.kh + ky) * g.kw + kx;
                let src = &cols[row * ld + col0..row * ld + col0 + g.l()];
                let at = ph.offset(g, c, ky, kx);
                for (oy, v) in src.chunks_exact(ow).enumerate() {
                    let dst = &mut buf[at + oy * ph.cols..at + oy * ph.cols + ow];
                    for (d, &v) in dst.iter_mut().zip(v) {
                        *d += v;
                    }
                }
            }
        }
    }
    add_from_phases(g, &ph, &buf, dx);
    T::give(buf);
}

/// `dst[m×n] = lhs[m×k] · rhs[k×n]` (or `+=` with `accumulate`), single-threaded;
/// each operand given by its row and column strides.
#[allow(clippy::too_many_arguments)]
#[inline]
fn matmul<T: WithDType>(
    (m, n, k): (usize, usize, usize),
    dst: &mut [T],
    (dst_rs, dst_cs): (usize, usize),
    accumulate: bool,
    lhs: &[T],
    (lhs_rs, lhs_cs): (usize, usize),
    rhs: &[T],
    (rhs_rs, rhs_cs): (usize, usize),
) {
    if m == 0 || n == 0 {
        return;
    }
    let last = |rs: usize, cs: usize, r: usize, c: usize| (r - 1) * rs + (c - 1) * cs;
    assert!(dst.len() > last(dst_rs, dst_cs, m, n));
    if k == 0 {
        if !accumulate {
            for i in 0..m {
                for j in 0..n {
                    dst[i * dst_rs + j * dst_cs] = T::zero();
                }
            }
        }
        return;
    }
    assert!(lhs.len() > last(lhs_rs, lhs_cs, m, k) && rhs.len() > last(rhs_rs, rhs_cs, k, n));
    // SAFETY: the asserts above keep every index gemm touches inside the slices;
    // `dst` is borrowed mutably, so it overlaps neither operand.
    unsafe {
        gemm(
            m,
            n,
            k,
            dst.as_mut_ptr(),
            dst_cs as isize,
            dst_rs as isize,
            accumulate,
            lhs.as_ptr(),
            lhs_cs as isize,
            lhs_rs as isize,
            rhs.as_ptr(),
            rhs_cs as isize,
            rhs_rs as isize,
            T::one(),
            T::one(),
            false,
            false,
            false,
            Parallelism::None,
        )
    }
}

/// `act(conv(x, w) + bias)`, `[B, O, oh, ow]`.
pub(crate) fn forward<T: Scratch>(g: &Geom, x: &[T], w: &[T], bias: Option<&[T]>, act: Act) -> Vec<T> {
    let (l, k, o) = (g.l(), g.k(), g.o);
    let mut y = vec![T::zero(); g.b * g.out_size()];
    if y.is_empty() {
        return y;
    }
    let group = g.group();
    y.par_chunks_mut(group * g.out_size()).enumerate().for_each(|(gi, yg)| {
        let n = yg.len() / g.out_size();
        let ld = n * l;
        let mut cols = T::take(k * ld);
        for j in 0..n {
            let b = gi * group + j;
            im2col(g, &x[b * g.in_size()..(b + 1) * g.in_size()], &mut cols, ld, j * l);
        }
        if n == 1 {
            matmul((o, l, k), yg, (l, 1), false, w, (k, 1), &cols, (ld, 1));
        } else {
            let mut tmp = T::take(o * ld);
            matmul((o, ld, k), &mut tmp, (ld, 1), false, w, (k, 1), &cols, (ld, 1));
            for j in 0..n {
                for oc in 0..o {
                    yg[(j * o + oc) * l..(j * o + oc + 1) * l]
                        .copy_from_slice(&tmp[oc * ld + j * l..oc * ld + (j + 1) * l]);
                }
            }
            T::give(tmp);
        }
        T::give(cols);
        for (r, row) in yg.chunks_mut(l).enumerate() {
            act.add_bias_apply(row, bias.map_or(T::zero(), |b| b[r % o]));
        }
    });
    y
}

/// What [`backward`] computes.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Want {
    pub(crate) dx: bool,
    pub(crate) dw: bool,
    pub(crate) db: bool,
}

/// Gradients of `act(conv(x, w) + b)` for the output gradient `grad`, `y` the
/// output (needed unless `act` is the identity), `x` the input (needed for
/// `dw`): `(dx [B,C,H,W], dw [O,C,kh,kw], db [O])` as asked for.
#[allow(clippy::type_complexity)]
pub(crate) fn backward<T: Scratch>(
    g: &Geom,
    x: Option<&[T]>,
    w: &[T],
    grad: &[T],
    y: Option<&[T]>,
    act: Act,
    want: Want,
) -> (Option<Vec<T>>, Option<Vec<T>>, Option<Vec<T>>) {
    let (l, k, o) = (g.l(), g.k(), g.o);
    let group = g.group();
    let groups = g.groups();
    let mut dx = vec![T::zero(); if want.dx { g.b * g.in_size() } else { 0 }];
    let mut dx_parts: Vec<&mut [T]> = if want.dx && !dx.is_empty() {
        dx.chunks_mut(group * g.in_size()).collect()
    } else {
        (0..groups).map(|_| <&mut [T]>::default()).collect()
    };
    dx_parts.truncate(groups);
    let partials: Vec<(Vec<T>, Vec<T>)> = dx_parts
        .into_par_iter()
        .enumerate()
        .map(|(gi, dxg)| {
            let b0 = gi * group;
            let n = group.min(g.b - b0);
            let ld = n * l;
            // The gradient at the pre-activation, images side by side: [O, n·l].
            let mut gb = T::take(o * ld);
            for j in 0..n {
                for oc in 0..o {
                    let at = ((b0 + j) * o + oc) * l;
                    let dst = &mut gb[oc * ld + j * l..oc * ld + (j + 1) * l];
                    match y {
                        Some(y) => act.times_slope(dst, &grad[at..at + l], &y[at..at + l]),
                        None => dst.copy_from_slice(&grad[at..at + l]),
                    }
                }
            }
            let db = if want.db { gb[..o * ld].chunks(ld).map(sum).collect() } else { Vec::new() };
            let dw = if want.dw {
                weight_gradient(g, x.expect("the input is needed for the weight gradient"), &gb, b0, n)
            } else {
                Vec::new()
            };
            if want.dx {
                let mut dcols = T::take(k * ld);
                // dcols [K, ld] = wᵀ [K, O] · gb [O, ld]
                matmul((k, ld, o), &mut dcols, (ld, 1), false, w, (1, k), &gb, (ld, 1));
                for j in 0..n {
                    col2im(g, &dcols, ld, j * l, &mut dxg[j * g.in_size()..(j + 1) * g.in_size()]);
                }
                T::give(dcols);
            }
            T::give(gb);
            (dw, db)
        })
        .collect();
    let sum = |pick: fn(&(Vec<T>, Vec<T>)) -> &Vec<T>, len: usize| -> Vec<T> {
        let mut acc = vec![T::zero(); len];
        for p in &partials {
            for (a, &v) in acc.iter_mut().zip(pick(p)) {
                *a += v;
            }
        }
        acc
    };
    let dw = want.dw.then(|| sum(|p| &p.0, o * k));
    let db = want.db.then(|| sum(|p| &p.1, o));
    (want.dx.then_some(dx), dw, db)
}

/// The weight gradient `dw [O, K]` of the `n` images from `b0` on (one group),
/// from the pre-activation gradient `gb [O, n·l]`.
fn weight_gradient<T: Scratch>(g: &Geom, x: &[T], gb: &[T], b0: usize, n: usize) -> Vec<T> {
    let (l, k, o) = (g.l(), g.k(), g.o);
    let ld = n * l;
    let mut cols = T::take(k * ld);
    for j in 0..n {
        let b = b0 + j;
        im2col(g, &x[b * g.in_size()..(b + 1) * g.in_size()], &mut cols, ld, j * l);
    }
    // dw [O, K] = gb [O, ld] · colsᵀ [ld, K], computed into dwᵀ
    // [K, O]: with that destination gemm packs gb (O rows), not the
    // columns (K rows, the larger operand by K / O).
    let mut dwt = T::take(k * o);
    matmul((o, k, ld), &mut dwt, (1, o), false, gb, (ld, 1), &cols, (1, ld));
    T::give(cols);
    let mut dw = vec![T::zero(); o * k];
    for (kk, row) in dwt[..k * o].chunks_exact(o).enumerate() {
        for (oc, &v) in row.iter().enumerate() {
            dw[oc * k + kk] = v;
        }
    }
    T::give(dwt);
    dw
}

fn storage<T: WithDType>(v: Vec<T>) -> CpuStorage {
    T::to_cpu_storage_owned(v)
}

use crate::grad_mode::keeps_graph as tracking;

fn apply2(a: &Tensor, b: &Tensor, op: impl CustomOp2 + Send + Sync + 'static, track: bool) -> Result<Tensor> {
    if track {
        a.apply_op2(b, op)
    } else {
        a.apply_op2_no_bwd(b, &op)
    }
}

/// `act(conv(x, w) + b)`.
#[derive(Debug, Clone, Copy)]
struct ConvAct {
    stride: usize,
    pad: usize,
    act: Act,
}

impl ConvAct {
    fn geom(&self, xl: &Layout, wl: &Layout) -> Result<Geom> {
        let (b, c, h, w) = dims4(xl, "conv2d: the input")?;
        let (o, c2, kh, kw) = dims4(wl, "conv2d: the weight")?;
        if c != c2 {
            bail!("conv2d: input has {c} channels, weight expects {c2}");
        }
        Geom::new(b, c, (h, w), o, (kh, kw), self.stride, self.pad)
    }
}

impl CustomOp3 for ConvAct {
    fn name(&self) -> &'static str {
        "bricklay-conv2d"
    }

    fn cpu_fwd(
        &self,
        xs: &CpuStorage,
        xl: &Layout,
        ws: &CpuStorage,
        wl: &Layout,
        bs: &CpuStorage,
        bl: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let g = self.geom(xl, wl)?;
        if bl.dims() != [g.o] {
            bail!("conv2d: bias has shape {:?}, expected [{}]", bl.dims(), g.o);
        }
        let out = on_dtype!(xs.dtype(), "conv2d", T => storage(forward::<T>(
            &g,
            slice(xs, xl, "conv2d: the input")?,
            slice(ws, wl, "conv2d: the weight")?,
            Some(slice(bs, bl, "conv2d: the bias")?),
            self.act,
        )));
        Ok((out, g.y_shape()))
    }

    fn bwd(
        &self,
        x: &Tensor,
        w: &Tensor,
        b: &Tensor,
        y: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let want = Want { dx: x.track_op(), dw: w.track_op(), db: b.track_op() };
        if tracking(grad) {
            let gp = self.act.slope_tensor(grad, y)?.contiguous()?;
            let (_, _, h, wd) = x.dims4()?;
            let (_, _, kh, kw) = w.dims4()?;
            let dx = want
                .dx
                .then(|| gp.apply_op2(w, InputGrad { stride: self.stride, pad: self.pad, hw: (h, wd) }))
                .transpose()?;
            let dw = want
                .dw
                .then(|| x.apply_op2(&gp, WeightGrad { stride: self.stride, pad: self.pad, k: (kh, kw) }))
                .transpose()?;
            let db = want.db.then(|| gp.sum((0, 2, 3))).transpose()?;
            return Ok((dx, dw, db));
        }
        let (xs, xl) = (x.contiguous()?, x.layout().clone());
        let g = self.geom(&xl, w.layout())?;
        let dev = x.device();
        macro_rules! run {
            ($t:ty) => {{
                let (dx, dw, db) = with_data::<$t, _>(&xs, "conv2d", |xd| {
                    with_data::<$t, _>(w, "conv2d", |wd| {
                        with_data::<$t, _>(grad, "conv2d", |gd| {
                            with_data::<$t, _>(y, "conv2d", |yd| {
                                backward(&g, Some(xd), wd, gd, Some(yd), self.act, want)
                            })
                        })
                    })
                })????;
                (
                    dx.map(|v| Tensor::from_vec(v, g.x_shape(), dev)).transpose()?,
                    dw.map(|v| Tensor::from_vec(v, g.w_shape(), dev)).transpose()?,
                    db.map(|v| Tensor::from_vec(v, g.o, dev)).transpose()?,
                )
            }};
        }
        Ok(on_dtype!(x.dtype(), "conv2d", T => run!(T)))
    }
}

/// `conv(x, w)`, no bias, no activation (in the backward of the gradient ops).
#[derive(Debug, Clone, Copy)]
struct Conv {
    stride: usize,
    pad: usize,
}

impl CustomOp2 for Conv {
    fn name(&self) -> &'static str {
        "bricklay-conv2d-plain"
    }

    fn cpu_fwd(&self, xs: &CpuStorage, xl: &Layout, ws: &CpuStorage, wl: &Layout) -> Result<(CpuStorage, Shape)> {
        let g = ConvAct { stride: self.stride, pad: self.pad, act: Act::Identity }.geom(xl, wl)?;
        let out = on_dtype!(xs.dtype(), "conv2d", T => storage(forward::<T>(
            &g,
            slice(xs, xl, "conv2d: x")?,
            slice(ws, wl, "conv2d: w")?,
            None,
            Act::Identity,
        )));
        Ok((out, g.y_shape()))
    }

    fn bwd(&self, x: &Tensor, w: &Tensor, _y: &Tensor, grad: &Tensor) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let track = tracking(grad);
        let grad = grad.contiguous()?;
        let (_, _, h, wd) = x.dims4()?;
        let (_, _, kh, kw) = w.dims4()?;
        let (stride, pad) = (self.stride, self.pad);
        let dx = x.track_op().then(|| apply2(&grad, w, InputGrad { stride, pad, hw: (h, wd) }, track)).transpose()?;
        let dw = w.track_op().then(|| apply2(x, &grad, WeightGrad { stride, pad, k: (kh, kw) }, track)).transpose()?;
        Ok((dx, dw))
    }
}

/// The input gradient `convᵀ(g, w)` `[B, C, H, W]` of a convolution, for the
/// output gradient `g` `[B, O, oh, ow]` (a transposed convolution).
#[derive(Debug, Clone, Copy)]
struct InputGrad {
    stride: usize,
    pad: usize,
    /// The input's height and width (not implied by the output's for stride > 1).
    hw: (usize, usize),
}

impl InputGrad {
    fn geom(&self, gl: &Layout, wl: &Layout) -> Result<Geom> {
        let (b, o, oh, ow) = dims4(gl, "conv2d: the output gradient")?;
        let (o2, c, kh, kw) = dims4(wl, "conv2d: the weight")?;
        let g = Geom::new(b, c, self.hw, o, (kh, kw), self.stride, self.pad)?;
        if o != o2 || (oh, ow) != (g.oh, g.ow) {
            bail!("conv2d input gradient: gradient {:?} does not match weight {:?}", gl.dims(), wl.dims());
        }
        Ok(g)
    }
}

impl CustomOp2 for InputGrad {
    fn name(&self) -> &'static str {
        "bricklay-conv2d-input-grad"
    }

    fn cpu_fwd(&self, gs: &CpuStorage, gl: &Layout, ws: &CpuStorage, wl: &Layout) -> Result<(CpuStorage, Shape)> {
        let g = self.geom(gl, wl)?;
        let want = Want { dx: true, dw: false, db: false };
        let out = on_dtype!(gs.dtype(), "conv2d", T => storage(backward::<T>(
                    &g,
                    None,
                    slice(ws, wl, "conv2d: w")?,
                    slice(gs, gl, "conv2d: g")?,
                    None,
                    Act::Identity,
                    want,
                ).0.unwrap()));
        Ok((out, g.x_shape()))
    }

    /// `z = convᵀ(g, w)`: `∂/∂g = conv(dz, w)`, `∂/∂w = weight-grad(dz, g)`.
    fn bwd(&self, g: &Tensor, w: &Tensor, _z: &Tensor, dz: &Tensor) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let track = tracking(dz);
        let dz = dz.contiguous()?;
        let (_, _, kh, kw) = w.dims4()?;
        let (stride, pad) = (self.stride, self.pad);
        let dg = g.track_op().then(|| apply2(&dz, w, Conv { stride, pad }, track)).transpose()?;
        let dw = w.track_op().then(|| apply2(&dz, g, WeightGrad { stride, pad, k: (kh, kw) }, track)).transpose()?;
        Ok((dg, dw))
    }
}

/// The weight gradient `[O, C, kh, kw]` of a convolution of `x` `[B, C, H, W]`
/// for the output gradient `g` `[B, O, oh, ow]`.
#[derive(Debug, Clone, Copy)]
struct WeightGrad {
    stride: usize,
    pad: usize,
    k: (usize, usize),
}

impl WeightGrad {
    fn geom(&self, xl: &Layout, gl: &Layout) -> Result<Geom> {
        let (b, c, h, w) = dims4(xl, "conv2d: the input")?;
        let (b2, o, oh, ow) = dims4(gl, "conv2d: the output gradient")?;
        let g = Geom::new(b, c, (h, w), o, self.k, self.stride, self.pad)?;
        if b != b2 || (oh, ow) != (g.oh, g.ow) {
            bail!("conv2d weight gradient: input {:?} does not match gradient {:?}", xl.dims(), gl.dims());
        }
        Ok(g)
    }
}

impl CustomOp2 for WeightGrad {
    fn name(&self) -> &'static str {
        "bricklay-conv2d-weight-grad"
    }

    fn cpu_fwd(&self, xs: &CpuStorage, xl: &Layout, gs: &CpuStorage, gl: &Layout) -> Result<(CpuStorage, Shape)> {
        let g = self.geom(xl, gl)?;
        let want = Want { dx: false, dw: true, db: false };
        let out = on_dtype!(xs.dtype(), "conv2d", T => storage(backward::<T>(
                    &g,
                    Some(slice(xs, xl, "conv2d: x")?),
                    &[],
                    slice(gs, gl, "conv2d: g")?,
                    None,
                    Act::Identity,
                    want,
                ).1.unwrap()));
        Ok((out, g.w_shape()))
    }

    /// `v = weight-grad(x, g)`: `∂/∂x = convᵀ(g, dv)`, `∂/∂g = conv(x, dv)`.
    fn bwd(&self, x: &Tensor, g: &Tensor, _v: &Tensor, dv: &Tensor) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let track = tracking(dv);
        let dv = dv.contiguous()?;
        let (_, _, h, w) = x.dims4()?;
        let (stride, pad) = (self.stride, self.pad);
        let dx = x.track_op().then(|| apply2(g, &dv, InputGrad { stride, pad, hw: (h, w) }, track)).transpose()?;
        let dg = g.track_op().then(|| apply2(x, &dv, Conv { stride, pad }, track)).transpose()?;
        Ok((dx, dg))
    }
}

/// `act(conv(x, w) + b)` on CPU tensors (f32 or f64): `x` `[B, C, H, W]`, `w`
/// `[O, C, kh, kw]`, `b` `[O]`, zero padding `padding`, stride `stride`.
pub fn conv2d(x: &Tensor, w: &Tensor, b: &Tensor, stride: usize, padding: usize, act: Act) -> Result<Tensor> {
    if !x.device().is_cpu() {
        bail!("conv2d: CPU tensors only (use candle's conv2d on other devices)");
    }
    x.contiguous()?.apply_op3(&w.contiguous()?, &b.contiguous()?, ConvAct { stride, pad: padding, act })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::grad_mode::with_second_order_grads;
    use crate::test_support::{grads, random, TestRng as SplitMix64};
    use candle_core::DType;
    use candle_core::{Device, Var};

    /// (batch, channels in, height, width, channels out, kernel h, kernel w, stride, padding)
    type Case = (usize, usize, usize, usize, usize, usize, usize, usize, usize);

    const CASES: [Case; 9] = [
        (2, 3, 8, 10, 4, 3, 3, 1, 1),
        (3, 4, 9, 11, 5, 5, 5, 2, 2),
        (2, 2, 7, 7, 1, 7, 7, 1, 3),
        (1, 3, 6, 6, 2, 3, 3, 2, 0),
        (4, 2, 5, 9, 3, 1, 1, 1, 0),
        (2, 3, 10, 6, 2, 3, 5, 3, 1),
        (2, 1, 4, 4, 2, 3, 3, 1, 2),
        // Small outputs: several images per gemm.
        (40, 3, 5, 7, 4, 3, 3, 2, 1),
        (9, 2, 3, 3, 3, 3, 3, 1, 1),
    ];

    /// candle's conv2d + bias + activation: the reference.
    fn reference(x: &Tensor, w: &Tensor, b: &Tensor, stride: usize, pad: usize, act: Act) -> Tensor {
        let y = x
            .conv2d(w, pad, stride, 1, 1)
            .unwrap()
            .broadcast_add(&b.reshape((1, b.dim(0).unwrap(), 1, 1)).unwrap())
            .unwrap();
        match act {
            Act::Identity => y,
            Act::Relu => y.relu().unwrap(),
            Act::Tanh => y.tanh().unwrap(),
            Act::Sigmoid => (y.neg().unwrap().exp().unwrap() + 1.0).unwrap().recip().unwrap(),
        }
    }

    fn max_diff(a: &Tensor, b: &Tensor) -> f64 {
        assert_eq!(a.dims(), b.dims());
        (a - b)
            .unwrap()
            .abs()
            .unwrap()
            .flatten_all()
            .unwrap()
            .max(0)
            .unwrap()
            .to_dtype(DType::F64)
            .unwrap()
            .to_scalar()
            .unwrap()
    }

    fn scale(a: &Tensor) -> f64 {
        a.abs()
            .unwrap()
            .flatten_all()
            .unwrap()
            .max(0)
            .unwrap()
            .to_dtype(DType::F64)
            .unwrap()
            .to_scalar::<f64>()
            .unwrap()
            .max(1.0)
    }

    /// Output and the gradients of Σ y·r for x, w, b.
    fn run(
        f: impl Fn(&Tensor, &Tensor, &Tensor) -> Tensor,
        x: &Tensor,
        w: &Tensor,
        b: &Tensor,
        r: &Tensor,
    ) -> (Tensor, Vec<Tensor>) {
        let vars: Vec<Var> = [x, w, b].iter().map(|t| Var::from_tensor(t).unwrap()).collect();
        let ts: Vec<Tensor> = vars.iter().map(|v| v.as_tensor().clone()).collect();
        let y = f(&ts[0], &ts[1], &ts[2]);
        let g = grads(&(&y * r).unwrap().sum_all().unwrap(), &ts).unwrap();
        (y.detach(), g)
    }

    /// Forward and all three gradients equal candle's conv2d for many shapes,
    /// strides, paddings and activations, f32 and f64. candle's backward needs
    /// height and width of the same parity at stride > 1; where they differ the
    /// reference input gets one more zero row or column (padding k/2, odd k: the
    /// same result).
    #[test]
    fn matches_candle_conv2d() {
        let mut rng = SplitMix64::new(3);
        let mut compared = 0;
        for (dtype, tol) in [(DType::F64, 1e-11), (DType::F32, 2e-5)] {
            for (i, &(b, c, h, w, o, kh, kw, s, p)) in CASES.iter().enumerate() {
                let mixed = s > 1 && h % 2 != w % 2;
                if mixed && (kh % 2 == 0 || kw % 2 == 0 || p != kh / 2 || p != kw / 2) {
                    continue; // no candle reference for this case (the finite differences cover it)
                }
                let pad_h = mixed && h % 2 == 1;
                let pad_w = mixed && w % 2 == 1;
                for act in [Act::Identity, Act::Relu, Act::Tanh, Act::Sigmoid] {
                    let x = random(&[b, c, h, w], &mut rng, dtype);
                    let wt = random(&[o, c, kh, kw], &mut rng, dtype);
                    let bias = random(&[o], &mut rng, dtype);
                    let ours = |xx: &Tensor, ww: &Tensor, bb: &Tensor| conv2d(xx, ww, bb, s, p, act).unwrap();
                    let theirs = |xx: &Tensor, ww: &Tensor, bb: &Tensor| {
                        let xx = if pad_h { xx.pad_with_zeros(2, 0, 1).unwrap() } else { xx.clone() };
                        let xx = if pad_w { xx.pad_with_zeros(3, 0, 1).unwrap() } else { xx };
                        reference(&xx, ww, bb, s, p, act)
                    };
                    let r = random(ours(&x, &wt, &bias).dims(), &mut rng, dtype);
                    let (y, g) = run(ours, &x, &wt, &bias, &r);
                    let (y2, g2) = run(theirs, &x, &wt, &bias, &r);
                    let got = [&y, &g[0], &g[1], &g[2]];
                    let want = [&y2, &g2[0], &g2[1], &g2[2]];
                    for (k, (a, e)) in got.iter().zip(want).enumerate() {
                        let d = max_diff(a, e);
                        let what = ["y", "dx", "dw", "db"][k];
                        assert!(d <= tol * scale(e), "{dtype:?} case {i} {act:?} {what}: max diff {d}");
                    }
                    compared += 1;
                }
            }
        }
        assert!(compared >= 60, "{compared}");
    }

    /// Central differences of Σ y·r agree with the gradients (f64), on shapes
    /// candle's conv2d cannot differentiate (mixed parity, even kernels, more
    /// padding than k/2).
    #[test]
    fn gradients_match_finite_differences() {
        let mut rng = SplitMix64::new(17);
        let cases: [Case; 4] = [
            (2, 2, 5, 8, 3, 3, 3, 2, 1),
            (1, 3, 7, 4, 2, 4, 2, 2, 1),
            (2, 1, 6, 5, 2, 3, 3, 2, 2),
            (45, 1, 3, 4, 2, 3, 3, 2, 1),
        ];
        for (i, &(b, c, h, w, o, kh, kw, s, p)) in cases.iter().enumerate() {
            let act = Act::Tanh;
            let x = random(&[b, c, h, w], &mut rng, DType::F64);
            let wt = random(&[o, c, kh, kw], &mut rng, DType::F64);
            let bias = random(&[o], &mut rng, DType::F64);
            let f = |xx: &Tensor, ww: &Tensor, bb: &Tensor| conv2d(xx, ww, bb, s, p, act).unwrap();
            let r = random(f(&x, &wt, &bias).dims(), &mut rng, DType::F64);
            let (_, g) = run(f, &x, &wt, &bias, &r);
            let objective = |args: &[Tensor]| -> f64 {
                (f(&args[0], &args[1], &args[2]) * &r).unwrap().sum_all().unwrap().to_scalar().unwrap()
            };
            let args = [x, wt, bias];
            for a in 0..3 {
                let n = args[a].elem_count();
                let analytic: Vec<f64> = g[a].flatten_all().unwrap().to_vec1().unwrap();
                for k in [0, n / 3, n / 2, n - 1] {
                    let at = |d: f64| {
                        let mut v: Vec<f64> = args[a].flatten_all().unwrap().to_vec1().unwrap();
                        v[k] += d;
                        let mut moved = args.clone();
                        moved[a] = Tensor::from_vec(v, args[a].dims(), &Device::Cpu).unwrap();
                        objective(&moved)
                    };
                    let eps = 1e-6;
                    let fd = (at(eps) - at(-eps)) / (2.0 * eps);
                    assert!(
                        (fd - analytic[k]).abs() <= 1e-6 * (1.0 + fd.abs()),
                        "case {i} arg {a}[{k}]: finite difference {fd}, gradient {}",
                        analytic[k]
                    );
                }
            }
        }
    }

    /// Gradients of gradients: with gradients kept in the graph, the gradient of
    /// h = Σ r₁·∂L/∂x + Σ r₂·∂L/∂w (L = Σ y·r) matches central differences of h.
    #[test]
    fn second_order_gradients_match_finite_differences() {
        with_second_order_grads(|| {
            let mut rng = SplitMix64::new(23);
            for &(b, c, h, w, o, kh, kw, s, p) in &[(2, 2, 5, 6, 3, 3, 3, 2, 1), (12, 2, 3, 3, 2, 3, 3, 1, 1)] {
                let act = Act::Tanh;
                let x = random(&[b, c, h, w], &mut rng, DType::F64);
                let wt = random(&[o, c, kh, kw], &mut rng, DType::F64);
                let bias = random(&[o], &mut rng, DType::F64);
                let y0 = conv2d(&x, &wt, &bias, s, p, act).unwrap();
                let r = random(y0.dims(), &mut rng, DType::F64);
                let r1 = random(x.dims(), &mut rng, DType::F64);
                let r2 = random(wt.dims(), &mut rng, DType::F64);
                // h and its gradient for x, w, b.
                let h_and_grad = |args: &[Tensor]| -> (f64, Vec<Tensor>) {
                    let vars: Vec<Var> = args.iter().map(|t| Var::from_tensor(t).unwrap()).collect();
                    let ts: Vec<Tensor> = vars.iter().map(|v| v.as_tensor().clone()).collect();
                    let y = conv2d(&ts[0], &ts[1], &ts[2], s, p, act).unwrap();
                    let g = grads(&(&y * &r).unwrap().sum_all().unwrap(), &ts).unwrap();
                    let hv = ((&g[0] * &r1).unwrap().sum_all().unwrap() + (&g[1] * &r2).unwrap().sum_all().unwrap())
                        .unwrap();
                    let gh = grads(&hv, &ts).unwrap();
                    (hv.to_scalar().unwrap(), gh)
                };
                let args = [x, wt, bias];
                let (_, gh) = h_and_grad(&args);
                for a in 0..3 {
                    let n = args[a].elem_count();
                    let analytic: Vec<f64> = gh[a].flatten_all().unwrap().to_vec1().unwrap();
                    for k in [0, n / 2, n - 1] {
                        let at = |d: f64| {
                            let mut v: Vec<f64> = args[a].flatten_all().unwrap().to_vec1().unwrap();
                            v[k] += d;
                            let mut moved = args.clone();
                            moved[a] = Tensor::from_vec(v, args[a].dims(), &Device::Cpu).unwrap();
                            h_and_grad(&moved).0
                        };
                        let eps = 1e-6;
                        let fd = (at(eps) - at(-eps)) / (2.0 * eps);
                        assert!(
                            (fd - analytic[k]).abs() <= 1e-6 * (1.0 + fd.abs()),
                            "arg {a}[{k}]: finite difference {fd}, second-order gradient {}",
                            analytic[k]
                        );
                    }
                }
            }
        });
    }
}
