//! The policy's channel and spatial attention ops as candle custom ops on CPU,
//! each one pass over its input forward and one pass backward (candle's
//! composite ops take several passes, reductions over non-contiguous axes and
//! a temporary per step).
//!
//! With `x` `[B, C, H, W]`:
//!
//! * [`channel_mean`]: `[B, C]`, the mean over `H × W` (Squeeze-and-Excitation's squeeze);
//! * [`channel_scale`]: `x[b, c, ·] · s[b, c]` (its excitation);
//! * [`channel_pool`]: `[B, 2, H, W]`, the mean and the max over `C` (the input of
//!   the spatial attention conv);
//! * [`spatial_scale`]: `x[b, ·, h, w] · a[b, 0, h, w]` (the attention map).
//!
//! Gradients: where candle detaches (first order) the backward is one native
//! pass; where it keeps gradients in the graph (second order) the backward is
//! written in candle's differentiable tensor ops instead, so gradients of
//! gradients are exact. The max's gradient goes to every element equal to the
//! max, as candle's. Work is split over the images only, so results do not
//! depend on the number of threads. CPU, f32 and f64.

use candle_core::backend::BackendStorage;
use candle_core::{bail, CpuStorage, CustomOp1, CustomOp2, Layout, Result, Shape, Tensor, WithDType};
use rayon::prelude::*;

use crate::storage::{dims4, on_dtype, slice, with_data};

use crate::grad_mode::keeps_graph as tracking;

/// Dispatch a generic kernel on the dtype of a CPU storage.

/// One image's slices in the backward of a scale op: ((dx, d(scale)), x), (scale, grad).
type ScaleParts<'a, T> = (((&'a mut [T], &'a mut [T]), &'a [T]), (&'a [T], &'a [T]));

/// A new tensor from a vector on the device of `like`.
fn tensor<T: WithDType>(v: Vec<T>, shape: impl Into<Shape>, like: &Tensor) -> Result<Tensor> {
    Tensor::from_vec(v, shape, like.device())
}

/// `[B, C, H, W]` → `[B, C]` mean over `H × W`.
struct ChannelMean;

impl CustomOp1 for ChannelMean {
    fn name(&self) -> &'static str {
        "bricklay-channel-mean"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let (b, c, h, w) = dims4(l, "attention ops: the input")?;
        let p = h * w;
        fn run<T: WithDType>(x: &[T], p: usize) -> CpuStorage {
            let inv = T::from_f64(1.0 / p as f64);
            let v: Vec<T> = x.chunks(p.max(1)).map(|r| crate::conv::sum(r) * inv).collect();
            T::to_cpu_storage_owned(v)
        }
        let out = on_dtype!(s.dtype(), "attention ops", T => run::<T>(slice(s, l, "attention ops: the input")?, p));
        Ok((out, (b, c).into()))
    }

    fn bwd(&self, x: &Tensor, _m: &Tensor, dm: &Tensor) -> Result<Option<Tensor>> {
        if !x.track_op() {
            return Ok(None);
        }
        let (b, c, h, w) = x.dims4()?;
        let inv = 1.0 / (h * w) as f64;
        if tracking(dm) {
            return Ok(Some((dm * inv)?.reshape((b, c, 1, 1))?.broadcast_as((b, c, h, w))?));
        }
        fn run<T: WithDType>(g: &[T], inv: f64, p: usize) -> Vec<T> {
            let inv = T::from_f64(inv);
            let mut dx = vec![T::zero(); g.len() * p];
            for (row, &g) in dx.chunks_mut(p.max(1)).zip(g) {
                row.fill(g * inv);
            }
            dx
        }
        on_dtype!(dm.dtype(), "attention ops", T => {
            let v = with_data::<T, _>(dm, "attention ops", |g| run(g, inv, h * w))?;
            Ok(Some(tensor(v, (b, c, h, w), x)?))
        })
    }
}

/// `x[b, c, ·] · s[b, c]`.
struct ChannelScale;

impl CustomOp2 for ChannelScale {
    fn name(&self) -> &'static str {
        "bricklay-channel-scale"
    }

    fn cpu_fwd(&self, xs: &CpuStorage, xl: &Layout, ss: &CpuStorage, sl: &Layout) -> Result<(CpuStorage, Shape)> {
        let (b, c, h, w) = dims4(xl, "attention ops: the input")?;
        if sl.dims() != [b, c] {
            bail!("channel scale: scale {:?} for input {:?}", sl.dims(), xl.dims());
        }
        let p = (h * w).max(1);
        fn run<T: WithDType>(x: &[T], s: &[T], c: usize, p: usize) -> CpuStorage {
            let mut y = vec![T::zero(); x.len()];
            y.par_chunks_mut(c * p).zip(x.par_chunks(c * p)).zip(s.par_chunks(c.max(1))).for_each(|((y, x), s)| {
                for ((y, x), &s) in y.chunks_mut(p).zip(x.chunks(p)).zip(s) {
                    y.iter_mut().zip(x).for_each(|(y, &x)| *y = x * s);
                }
            });
            T::to_cpu_storage_owned(y)
        }
        let out = on_dtype!(xs.dtype(), "attention ops", T => run::<T>(slice(xs, xl, "attention ops: the input")?, slice(ss, sl, "attention ops: the input")?, c, p));
        Ok((out, xl.shape().clone()))
    }

    fn bwd(&self, x: &Tensor, s: &Tensor, _y: &Tensor, g: &Tensor) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let (b, c, h, w) = x.dims4()?;
        let (want_x, want_s) = (x.track_op(), s.track_op());
        if tracking(g) {
            let dx = want_x.then(|| g.broadcast_mul(&s.reshape((b, c, 1, 1))?)).transpose()?;
            let ds = want_s.then(|| (g * x)?.sum((2, 3))).transpose()?;
            return Ok((dx, ds));
        }
        fn run<T: WithDType>(
            x: &[T],
            s: &[T],
            g: &[T],
            (b, c, p): (usize, usize, usize),
            want_x: bool,
        ) -> (Vec<T>, Vec<T>) {
            let mut dx = vec![T::zero(); if want_x { x.len() } else { 0 }];
            let mut ds = vec![T::zero(); b * c];
            let per_image = |(((dx, ds), x), (s, g)): ScaleParts<T>| {
                for k in 0..c {
                    let (xr, gr) = (&x[k * p..(k + 1) * p], &g[k * p..(k + 1) * p]);
                    if want_x {
                        dx[k * p..(k + 1) * p].iter_mut().zip(gr).for_each(|(d, &g)| *d = g * s[k]);
                    }
                    ds[k] = crate::conv::dot(xr, gr);
                }
            };
            let dx_parts: Vec<&mut [T]> =
                if want_x { dx.chunks_mut(c * p).collect() } else { (0..b).map(|_| <&mut [T]>::default()).collect() };
            dx_parts
                .into_par_iter()
                .zip(ds.par_chunks_mut(c.max(1)))
                .zip(x.par_chunks(c * p))
                .zip(s.par_chunks(c.max(1)).zip(g.par_chunks(c * p)))
                .for_each(per_image);
            (dx, ds)
        }
        let p = (h * w).max(1);
        on_dtype!(x.dtype(), "attention ops", T => {
            let (dx, ds) = with_data::<T, _>(x, "attention ops", |xd| {
                with_data::<T, _>(s, "attention ops", |sd| with_data::<T, _>(g, "attention ops", |gd| run(xd, sd, gd, (b, c, p), want_x)))
            })???;
            let dx = want_x.then(|| tensor(dx, (b, c, h, w), x)).transpose()?;
            let ds = want_s.then(|| tensor(ds, (b, c), x)).transpose()?;
            Ok((dx, ds))
        })
    }
}

/// `[B, C, P]` → `[B, 2, P]` (`c` ≥ 1): each image's mean and max over its
/// channels, summed in channel order (the forward of [`channel_pool`], and the
/// fused trunk's).
pub(crate) fn pool_channels<T: WithDType>(x: &[T], (b, c, p): (usize, usize, usize)) -> Vec<T> {
    let inv = T::from_f64(1.0 / c as f64);
    let mut y = vec![T::zero(); b * 2 * p];
    y.par_chunks_mut(2 * p).zip(x.par_chunks(c * p)).for_each(|(y, x)| {
        let (mean, max) = y.split_at_mut(p);
        mean.copy_from_slice(&x[..p]);
        max.copy_from_slice(&x[..p]);
        for xr in x.chunks(p).skip(1) {
            for ((m, mx), &v) in mean.iter_mut().zip(max.iter_mut()).zip(xr) {
                *m += v;
                if v > *mx {
                    *mx = v;
                }
            }
        }
        mean.iter_mut().for_each(|m| *m *= inv);
    });
    y
}

/// `[B, C, H, W]` → `[B, 2, H, W]`: mean and max over the channels.
struct ChannelPool;

impl CustomOp1 for ChannelPool {
    fn name(&self) -> &'static str {
        "bricklay-channel-pool"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let (b, c, h, w) = dims4(l, "attention ops: the input")?;
        if c == 0 {
            bail!("channel pool: no channels");
        }
        let p = (h * w).max(1);
        fn run<T: WithDType>(x: &[T], shape: (usize, usize, usize)) -> CpuStorage {
            T::to_cpu_storage_owned(pool_channels(x, shape))
        }
        let out =
            on_dtype!(s.dtype(), "attention ops", T => run::<T>(slice(s, l, "attention ops: the input")?, (b, c, p)));
        Ok((out, (b, 2, h, w).into()))
    }

    fn bwd(&self, x: &Tensor, y: &Tensor, g: &Tensor) -> Result<Option<Tensor>> {
        if !x.track_op() {
            return Ok(None);
        }
        let (b, c, h, w) = x.dims4()?;
        if tracking(g) {
            let shape = (b, c, h, w);
            let mean = (g.narrow(1, 0, 1)? * (1.0 / c as f64))?.broadcast_as(shape)?;
            let max = y.narrow(1, 1, 1)?.detach().broadcast_as(shape)?;
            let mask = x.detach().eq(&max)?.to_dtype(x.dtype())?;
            let dmax = g.narrow(1, 1, 1)?.broadcast_as(shape)?;
            return Ok(Some((mean + (mask * dmax)?)?));
        }
        fn run<T: WithDType>(x: &[T], y: &[T], g: &[T], (c, p): (usize, usize)) -> Vec<T> {
            let inv = T::from_f64(1.0 / c as f64);
            let mut dx = vec![T::zero(); x.len()];
            dx.par_chunks_mut(c * p)
                .zip(x.par_chunks(c * p))
                .zip(y.par_chunks(2 * p).zip(g.par_chunks(2 * p)))
                .for_each(|((dx, x), (y, g))| {
                    let (max, gmean, gmax) = (&y[p..], &g[..p], &g[p..]);
                    for (dr, xr) in dx.chunks_mut(p).zip(x.chunks(p)) {
                        for (i, (d, &v)) in dr.iter_mut().zip(xr).enumerate() {
                            *d = gmean[i] * inv + if v == max[i] { gmax[i] } else { T::zero() };
                        }
                    }
                });
            dx
        }
        let p = (h * w).max(1);
        on_dtype!(x.dtype(), "attention ops", T => {
            let dx = with_data::<T, _>(x, "attention ops", |xd| {
                with_data::<T, _>(y, "attention ops", |yd| with_data::<T, _>(g, "attention ops", |gd| run(xd, yd, gd, (c, p))))
            })???;
            Ok(Some(tensor(dx, (b, c, h, w), x)?))
        })
    }
}

/// `x[b, ·, h, w] · a[b, 0, h, w]`.
struct SpatialScale;

impl CustomOp2 for SpatialScale {
    fn name(&self) -> &'static str {
        "bricklay-spatial-scale"
    }

    fn cpu_fwd(&self, xs: &CpuStorage, xl: &Layout, as_: &CpuStorage, al: &Layout) -> Result<(CpuStorage, Shape)> {
        let (b, c, h, w) = dims4(xl, "attention ops: the input")?;
        if al.dims() != [b, 1, h, w] {
            bail!("spatial scale: map {:?} for input {:?}", al.dims(), xl.dims());
        }
        let p = (h * w).max(1);
        fn run<T: WithDType>(x: &[T], a: &[T], c: usize, p: usize) -> CpuStorage {
            let mut y = vec![T::zero(); x.len()];
            y.par_chunks_mut(c * p).zip(x.par_chunks(c * p)).zip(a.par_chunks(p)).for_each(|((y, x), a)| {
                for (yr, xr) in y.chunks_mut(p).zip(x.chunks(p)) {
                    yr.iter_mut().zip(xr).zip(a).for_each(|((y, &x), &a)| *y = x * a);
                }
            });
            T::to_cpu_storage_owned(y)
        }
        let out = on_dtype!(xs.dtype(), "attention ops", T => run::<T>(slice(xs, xl, "attention ops: the input")?, slice(as_, al, "attention ops: the input")?, c, p));
        Ok((out, xl.shape().clone()))
    }

    fn bwd(&self, x: &Tensor, a: &Tensor, _y: &Tensor, g: &Tensor) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let (b, c, h, w) = x.dims4()?;
        let (want_x, want_a) = (x.track_op(), a.track_op());
        if tracking(g) {
            let dx = want_x.then(|| g.broadcast_mul(a)).transpose()?;
            let da = want_a.then(|| (g * x)?.sum_keepdim(1)).transpose()?;
            return Ok((dx, da));
        }
        fn run<T: WithDType>(
            x: &[T],
            a: &[T],
            g: &[T],
            (b, c, p): (usize, usize, usize),
            want_x: bool,
        ) -> (Vec<T>, Vec<T>) {
            let mut dx = vec![T::zero(); if want_x { x.len() } else { 0 }];
            let mut da = vec![T::zero(); b * p];
            let per_image = |(((dx, da), x), (a, g)): ScaleParts<T>| {
                for k in 0..c {
                    let (xr, gr) = (&x[k * p..(k + 1) * p], &g[k * p..(k + 1) * p]);
                    if want_x {
                        let dr = &mut dx[k * p..(k + 1) * p];
                        dr.iter_mut().zip(gr).zip(a).for_each(|((d, &g), &a)| *d = g * a);
                    }
                    da.iter_mut().zip(xr).zip(gr).for_each(|((d, &x), &g)| *d += x * g);
                }
            };
            let dx_parts: Vec<&mut [T]> =
                if want_x { dx.chunks_mut(c * p).collect() } else { (0..b).map(|_| <&mut [T]>::default()).collect() };
            dx_parts
                .into_par_iter()
                .zip(da.par_chunks_mut(p))
                .zip(x.par_chunks(c * p))
                .zip(a.par_chunks(p).zip(g.par_chunks(c * p)))
                .for_each(per_image);
            (dx, da)
        }
        let p = (h * w).max(1);
        on_dtype!(x.dtype(), "attention ops", T => {
            let (dx, da) = with_data::<T, _>(x, "attention ops", |xd| {
                with_data::<T, _>(a, "attention ops", |ad| with_data::<T, _>(g, "attention ops", |gd| run(xd, ad, gd, (b, c, p), want_x)))
            })???;
            let dx = want_x.then(|| tensor(dx, (b, c, h, w), x)).transpose()?;
            let da = want_a.then(|| tensor(da, (b, 1, h, w), x)).transpose()?;
            Ok((dx, da))
        })
    }
}

fn cpu(x: &Tensor) -> Result<Tensor> {
    if !x.device().is_cpu() {
        bail!("attention ops: CPU tensors only");
    }
    x.contiguous()
}

/// `[B, C, H, W]` → `[B, C]`: the mean over `H × W`.
pub fn channel_mean(x: &Tensor) -> Result<Tensor> {
    cpu(x)?.apply_op1(ChannelMean)
}

/// `x[b, c, ·, ·] · s[b, c]` for `x` `[B, C, H, W]`, `s` `[B, C]`.
pub fn channel_scale(x: &Tensor, s: &Tensor) -> Result<Tensor> {
    cpu(x)?.apply_op2(&cpu(s)?, ChannelScale)
}

/// `[B, C, H, W]` → `[B, 2, H, W]`: the mean and the max over the channels.
pub fn channel_pool(x: &Tensor) -> Result<Tensor> {
    cpu(x)?.apply_op1(ChannelPool)
}

/// `x[b, ·, h, w] · a[b, 0, h, w]` for `x` `[B, C, H, W]`, `a` `[B, 1, H, W]`.
pub fn spatial_scale(x: &Tensor, a: &Tensor) -> Result<Tensor> {
    cpu(x)?.apply_op2(&cpu(a)?, SpatialScale)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::grad_mode::with_second_order_grads;
    use crate::test_support::{grads, random, TestRng as SplitMix64};
    use candle_core::DType;
    use candle_core::Var;

    type Op = fn(&Tensor, &Tensor) -> Tensor;
    /// The shape of an op's second input for x's dims (None: one input).
    type Second = fn(&[usize]) -> Option<Vec<usize>>;

    /// (ours, candle's composite, shape of the second input given x's dims; None: one input)
    fn ops() -> Vec<(&'static str, Op, Op, Second)> {
        vec![
            (
                "channel_mean",
                |x, _| channel_mean(x).unwrap(),
                |x, _| x.mean_keepdim((2, 3)).unwrap().flatten_from(1).unwrap(),
                |_| None,
            ),
            (
                "channel_scale",
                |x, s| channel_scale(x, s).unwrap(),
                |x, s| x.broadcast_mul(&s.unsqueeze(2).unwrap().unsqueeze(3).unwrap()).unwrap(),
                |d| Some(vec![d[0], d[1]]),
            ),
            (
                "channel_pool",
                |x, _| channel_pool(x).unwrap(),
                |x, _| Tensor::cat(&[x.mean_keepdim(1).unwrap(), x.max_keepdim(1).unwrap()], 1).unwrap(),
                |_| None,
            ),
            (
                "spatial_scale",
                |x, a| spatial_scale(x, a).unwrap(),
                |x, a| x.broadcast_mul(a).unwrap(),
                |d| Some(vec![d[0], 1, d[2], d[3]]),
            ),
        ]
    }

    /// The output and the gradients of Σ y·r.
    fn run(op: Op, x: &Tensor, other: Option<&Tensor>, r: Option<&Tensor>) -> (Tensor, Vec<Tensor>) {
        let vx = Var::from_tensor(x).unwrap();
        let vo = other.map(|o| Var::from_tensor(o).unwrap());
        let dummy = x.zeros_like().unwrap();
        let o = vo.as_ref().map(|v| v.as_tensor().clone()).unwrap_or(dummy);
        let y = op(vx.as_tensor(), &o);
        let r = match r {
            Some(r) => r.clone(),
            None => y.ones_like().unwrap(),
        };
        let mut params = vec![vx.as_tensor().clone()];
        if vo.is_some() {
            params.push(o.clone());
        }
        let g = grads(&(&y * &r).unwrap().sum_all().unwrap(), &params).unwrap();
        (y.detach(), g)
    }

    fn max_diff(a: &Tensor, b: &Tensor) -> f64 {
        assert_eq!(a.dims(), b.dims());
        let d = (a - b).unwrap().abs().unwrap().flatten_all().unwrap().max(0).unwrap();
        d.to_dtype(DType::F64).unwrap().to_scalar().unwrap()
    }

    /// Each op and both its gradients equal candle's composite ops (f32, f64,
    /// several shapes), in candle's detached (first-order) backward.
    #[test]
    fn match_candle_composite_ops() {
        let mut rng = SplitMix64::new(41);
        for (dtype, tol) in [(DType::F64, 1e-12), (DType::F32, 1e-5)] {
            for dims in [[3usize, 5, 4, 6], [1, 1, 1, 1], [2, 16, 9, 7], [40, 3, 2, 5]] {
                for (name, ours, theirs, other_shape) in ops() {
                    let x = random(&dims, &mut rng, dtype);
                    let other = other_shape(&dims).map(|s| random(&s, &mut rng, dtype));
                    let r = random(ours(&x, other.as_ref().unwrap_or(&x)).dims(), &mut rng, dtype);
                    let (y1, g1) = run(ours, &x, other.as_ref(), Some(&r));
                    let (y2, g2) = run(theirs, &x, other.as_ref(), Some(&r));
                    assert!(max_diff(&y1, &y2) <= tol, "{name} {dims:?} {dtype:?}: output");
                    for (k, (a, b)) in g1.iter().zip(&g2).enumerate() {
                        assert!(max_diff(a, b) <= tol, "{name} {dims:?} {dtype:?}: gradient {k}");
                    }
                }
            }
        }
    }

    /// With gradients kept in the graph the ops' backward is differentiable:
    /// the gradient of h = Σ r₁·∂L/∂x (L = Σ (y·r)², so that ∂L/∂x depends on the
    /// inputs) equals that of candle's composite ops.
    #[test]
    fn second_order_matches_candle_composite_ops() {
        with_second_order_grads(|| {
            let mut rng = SplitMix64::new(43);
            let dims = [2usize, 3, 4, 5];
            for (name, ours, theirs, other_shape) in ops() {
                let x = random(&dims, &mut rng, DType::F64);
                let other = other_shape(&dims).map(|s| random(&s, &mut rng, DType::F64));
                let r = random(ours(&x, other.as_ref().unwrap_or(&x)).dims(), &mut rng, DType::F64);
                let r1 = random(&dims, &mut rng, DType::F64);
                let second = |op: Op| -> Vec<Tensor> {
                    let vx = Var::from_tensor(&x).unwrap();
                    let vo = other.as_ref().map(|o| Var::from_tensor(o).unwrap());
                    let o = vo.as_ref().map(|v| v.as_tensor().clone()).unwrap_or_else(|| x.zeros_like().unwrap());
                    let mut params = vec![vx.as_tensor().clone()];
                    if vo.is_some() {
                        params.push(o.clone());
                    }
                    let y = op(vx.as_tensor(), &o);
                    let l = (&y * &r).unwrap().sqr().unwrap().sum_all().unwrap();
                    let g = grads(&l, &params).unwrap();
                    let h = (&g[0] * &r1).unwrap().sum_all().unwrap();
                    grads(&h, &params).unwrap()
                };
                let (a, b) = (second(ours), second(theirs));
                for (k, (a, b)) in a.iter().zip(&b).enumerate() {
                    let scale = 1.0 + b.abs().unwrap().max_all().unwrap().to_scalar::<f64>().unwrap();
                    assert!(max_diff(a, b) <= 1e-12 * scale, "{name}: second-order gradient {k}");
                }
            }
        });
    }
}
