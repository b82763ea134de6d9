//! The policy's image trunk — conv1, Squeeze-and-Excitation, conv2, spatial
//! attention, conv3, conv4 — as one candle op on CPU, for first-order training.
//!
//! The per-layer ops of [`crate::conv`] and [`crate::ops`] leave one graph
//! node per intermediate image tensor, and candle's backward zero-fills,
//! allocates and adds a gradient buffer for each. This op runs the whole trunk
//! natively (the same kernels), keeps its intermediates for its own backward
//! and returns the gradient of all trunk parameters at once (they enter as one
//! flat tensor, `Tensor::cat` of the flattened parameters, so candle hands each
//! parameter its part).
//!
//! Its gradients are exact, but they are plain values: their own gradients
//! are not tracked: it is for first-order training (the trainer's first-order
//! MAML and multi-task baseline); second order composes the per-layer ops. CPU, f32 and f64; work is split over the
//! images only (the kernels' own reductions are in a fixed order), so results
//! do not depend on the number of threads.

use std::any::Any;
use std::sync::Mutex;

use candle_core::backend::BackendStorage;
use candle_core::{bail, CpuStorage, CustomOp2, Layout, Result, Shape, Tensor, WithDType};
use rayon::prelude::*;

use crate::conv::{self, Act, Geom, Scratch, Want};
use crate::storage::{dims4, on_dtype, slice, with_data};

/// The trunk's sizes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TrunkSpec {
    /// Channels of the input images.
    pub in_channels: usize,
    /// Output channels of conv1 … conv4.
    pub channels: [usize; 4],
    /// Kernel sizes of conv1 … conv4 (square).
    pub kernels: [usize; 4],
    /// Width of the Squeeze-and-Excitation bottleneck.
    pub se_hidden: usize,
    /// Kernel size of the spatial attention conv (square).
    pub attention_kernel: usize,
    /// The activation after every conv.
    pub act: Act,
}

/// The number of the trunk's parameters: conv1 (weight, bias), SE fc1, SE fc2,
/// conv2, attention, conv3, conv4 (weight and bias each), in that order; the
/// index of each layer's weight is its slot below, its bias the next.
pub const TRUNK_PARAMS: usize = 14;

/// The index of each layer's weight among the trunk's parameters (its bias is
/// the next index): the one declaration of the layout, [`TrunkSpec::params`].
pub mod slot {
    /// conv1 (the images → `channels[0]`).
    pub const CONV1: usize = 0;
    /// Squeeze-and-Excitation's first fully connected layer.
    pub const SE_FC1: usize = 2;
    /// Squeeze-and-Excitation's second fully connected layer.
    pub const SE_FC2: usize = 4;
    /// conv2.
    pub const CONV2: usize = 6;
    /// The spatial attention conv (2 channels → 1).
    pub const ATTENTION: usize = 8;
    /// conv3.
    pub const CONV3: usize = 10;
    /// conv4.
    pub const CONV4: usize = 12;
}

impl TrunkSpec {
    /// The parameters' names and shapes, in order ([`slot`]).
    pub fn params(&self) -> [(&'static str, Vec<usize>); TRUNK_PARAMS] {
        let (c, k, r, ka) = (self.channels, self.kernels, self.se_hidden, self.attention_kernel);
        [
            ("conv1.weight", vec![c[0], self.in_channels, k[0], k[0]]),
            ("conv1.bias", vec![c[0]]),
            ("se.fc1.weight", vec![r, c[0]]),
            ("se.fc1.bias", vec![r]),
            ("se.fc2.weight", vec![c[0], r]),
            ("se.fc2.bias", vec![c[0]]),
            ("conv2.weight", vec![c[1], c[0], k[1], k[1]]),
            ("conv2.bias", vec![c[1]]),
            ("attention.weight", vec![1, 2, ka, ka]),
            ("attention.bias", vec![1]),
            ("conv3.weight", vec![c[2], c[1], k[2], k[2]]),
            ("conv3.bias", vec![c[2]]),
            ("conv4.weight", vec![c[3], c[2], k[3], k[3]]),
            ("conv4.bias", vec![c[3]]),
        ]
    }

    /// Shapes of the parameters, in order.
    fn param_shapes(&self) -> [Vec<usize>; TRUNK_PARAMS] {
        self.params().map(|(_, shape)| shape)
    }
}

/// Layer shapes for one batch.
#[derive(Debug, Clone, Copy)]
struct Shapes {
    b: usize,
    g1: Geom,
    g2: Geom,
    ga: Geom,
    g3: Geom,
    g4: Geom,
    se: usize,
    act: Act,
}

impl Shapes {
    fn new(spec: &TrunkSpec, (b, c, h, w): (usize, usize, usize, usize)) -> Result<Self> {
        if c != spec.in_channels {
            bail!("trunk: images have {c} channels, expected {}", spec.in_channels);
        }
        let (ch, k) = (spec.channels, spec.kernels);
        let g1 = Geom::new(b, c, (h, w), ch[0], (k[0], k[0]), 2, k[0] / 2)?;
        let g2 = Geom::new(b, ch[0], (g1.oh, g1.ow), ch[1], (k[1], k[1]), 2, k[1] / 2)?;
        let ka = spec.attention_kernel;
        let ga = Geom::new(b, 2, (g2.oh, g2.ow), 1, (ka, ka), 1, ka / 2)?;
        let g3 = Geom::new(b, ch[1], (g2.oh, g2.ow), ch[2], (k[2], k[2]), 2, k[2] / 2)?;
        let g4 = Geom::new(b, ch[2], (g3.oh, g3.ow), ch[3], (k[3], k[3]), 2, k[3] / 2)?;
        Ok(Self { b, g1, g2, ga, g3, g4, se: spec.se_hidden, act: spec.act })
    }
}

/// The parameters as slices of the flat tensor.
struct Params<'a, T> {
    p: Vec<&'a [T]>,
}

impl<'a, T> Params<'a, T> {
    fn split(flat: &'a [T], spec: &TrunkSpec) -> Result<Self> {
        let mut rest = flat;
        let mut p = Vec::with_capacity(TRUNK_PARAMS);
        for shape in spec.param_shapes() {
            let n: usize = shape.iter().product();
            if rest.len() < n {
                bail!("trunk: the flat parameter tensor is too short");
            }
            let (a, b) = rest.split_at(n);
            p.push(a);
            rest = b;
        }
        if !rest.is_empty() {
            bail!("trunk: the flat parameter tensor is too long");
        }
        Ok(Self { p })
    }
}

/// What the backward needs from the forward.
struct Saved<T> {
    y1: Vec<T>,
    m: Vec<T>,
    e: Vec<T>,
    s: Vec<T>,
    x1: Vec<T>,
    y2: Vec<T>,
    pooled: Vec<T>,
    a: Vec<T>,
    x2: Vec<T>,
    y3: Vec<T>,
}

/// `y[n, o] = act(b[o] + Σ_i w[o, i] x[n, i])`.
fn fc<T: WithDType>(x: &[T], w: &[T], b: &[T], (n, i, o): (usize, usize, usize), act: Act) -> Vec<T> {
    let mut y = vec![T::zero(); n * o];
    for r in 0..n {
        for j in 0..o {
            let z = (0..i).fold(b[j], |acc, k| acc + w[j * i + k] * x[r * i + k]);
            y[r * o + j] = act.apply(z);
        }
    }
    y
}

/// `y[b, c, ·] = x[b, c, ·] · s[b, c]` (channel) or `x[b, c, p] · s[b, p]` (spatial).
fn scale<T: WithDType>(x: &[T], s: &[T], (c, p): (usize, usize), channel: bool) -> Vec<T> {
    let mut y = vec![T::zero(); x.len()];
    let per = if channel { c } else { p };
    y.par_chunks_mut(c * p).zip(x.par_chunks(c * p)).zip(s.par_chunks(per)).for_each(|((y, x), s)| {
        for (k, (yr, xr)) in y.chunks_mut(p).zip(x.chunks(p)).enumerate() {
            if channel {
                yr.iter_mut().zip(xr).for_each(|(y, &x)| *y = x * s[k]);
            } else {
                yr.iter_mut().zip(xr).zip(s).for_each(|((y, &x), &s)| *y = x * s);
            }
        }
    });
    y
}

fn forward<T: Scratch>(sh: &Shapes, images: &[T], p: &Params<T>) -> (Vec<T>, Saved<T>) {
    let p = &p.p;
    let (b, act) = (sh.b, sh.act);
    let (c1, p1) = (sh.g1.o, sh.g1.l());
    let y1 = conv::forward(&sh.g1, images, p[slot::CONV1], Some(p[slot::CONV1 + 1]), act);
    let inv = T::from_f64(1.0 / p1 as f64);
    let m: Vec<T> = y1.chunks(p1.max(1)).map(|r| conv::sum(r) * inv).collect();
    let e = fc(&m, p[slot::SE_FC1], p[slot::SE_FC1 + 1], (b, c1, sh.se), act);
    let s = fc(&e, p[slot::SE_FC2], p[slot::SE_FC2 + 1], (b, sh.se, c1), Act::Sigmoid);
    let x1 = scale(&y1, &s, (c1, p1), true);
    let y2 = conv::forward(&sh.g2, &x1, p[slot::CONV2], Some(p[slot::CONV2 + 1]), act);
    let (c2, p2) = (sh.g2.o, sh.g2.l());
    let pooled = crate::ops::pool_channels(&y2, (b, c2, p2));
    let a = conv::forward(&sh.ga, &pooled, p[slot::ATTENTION], Some(p[slot::ATTENTION + 1]), Act::Sigmoid);
    let x2 = scale(&y2, &a, (c2, p2), false);
    let y3 = conv::forward(&sh.g3, &x2, p[slot::CONV3], Some(p[slot::CONV3 + 1]), act);
    let y4 = conv::forward(&sh.g4, &y3, p[slot::CONV4], Some(p[slot::CONV4 + 1]), act);
    (y4, Saved { y1, m, e, s, x1, y2, pooled, a, x2, y3 })
}

/// Gradients of the images (if `want_images`) and of the flat parameters.
fn backward<T: Scratch>(
    sh: &Shapes,
    images: &[T],
    p: &Params<T>,
    sv: &Saved<T>,
    y4: &[T],
    g4: &[T],
    want_images: bool,
) -> (Option<Vec<T>>, Vec<T>) {
    let p = &p.p;
    let (b, act) = (sh.b, sh.act);
    let all = Want { dx: true, dw: true, db: true };
    let (dy3, dw4, db4) = conv::backward(&sh.g4, Some(&sv.y3), p[slot::CONV4], g4, Some(y4), act, all);
    let (dx2, dw3, db3) = conv::backward(&sh.g3, Some(&sv.x2), p[slot::CONV3], &dy3.unwrap(), Some(&sv.y3), act, all);
    let dx2 = dx2.unwrap();
    let (c2, p2) = (sh.g2.o, sh.g2.l());
    let (mut dy2, da) = attention_scale_backward(sh, sv, &dx2);
    let (dpooled, dwa, dba) =
        conv::backward(&sh.ga, Some(&sv.pooled), p[slot::ATTENTION], &da, Some(&sv.a), Act::Sigmoid, all);
    let dpooled = dpooled.unwrap();
    // pooled = (mean, max) over the channels of y2
    let inv = T::from_f64(1.0 / c2 as f64);
    dy2.par_chunks_mut(c2 * p2)
        .zip(sv.y2.par_chunks(c2 * p2))
        .zip(dpooled.par_chunks(2 * p2).zip(sv.pooled.par_chunks(2 * p2)))
        .for_each(|((dy, y), (g, pool))| {
            let (max, gmean, gmax) = (&pool[p2..], &g[..p2], &g[p2..]);
            for (dr, yr) in dy.chunks_mut(p2).zip(y.chunks(p2)) {
                for ((((d, &y), &mx), &gm), &gx) in dr.iter_mut().zip(yr).zip(max).zip(gmean).zip(gmax) {
                    *d += gm * inv + if y == mx { gx } else { T::zero() };
                }
            }
        });
    let (dx1, dw2, db2) = conv::backward(&sh.g2, Some(&sv.x1), p[slot::CONV2], &dy2, Some(&sv.y2), act, all);
    let dx1 = dx1.unwrap();
    // x1 = y1 · s
    let (c1, p1) = (sh.g1.o, sh.g1.l());
    let mut dy1 = vec![T::zero(); dx1.len()];
    let mut ds = vec![T::zero(); b * c1];
    dy1.par_chunks_mut(c1 * p1)
        .zip(ds.par_chunks_mut(c1))
        .zip(dx1.par_chunks(c1 * p1).zip(sv.y1.par_chunks(c1 * p1)).zip(sv.s.par_chunks(c1)))
        .for_each(|((dy, ds), ((g, y), s))| {
            for (k, ((dr, gr), yr)) in dy.chunks_mut(p1).zip(g.chunks(p1)).zip(y.chunks(p1)).enumerate() {
                dr.iter_mut().zip(gr).for_each(|(d, &g)| *d = g * s[k]);
                ds[k] = conv::dot(gr, yr);
            }
        });
    let (dm, [dw_se1, db_se1, dw_se2, db_se2]) = squeeze_excitation_backward(sh, p, sv, &ds);
    let inv = T::from_f64(1.0 / p1 as f64);
    dy1.par_chunks_mut(p1.max(1)).zip(dm.par_iter()).for_each(|(row, &g)| {
        let g = g * inv;
        row.iter_mut().for_each(|v| *v += g);
    });
    let want = Want { dx: want_images, dw: true, db: true };
    let (dimages, dw1, db1) = conv::backward(&sh.g1, Some(images), p[slot::CONV1], &dy1, Some(&sv.y1), act, want);
    let parts =
        [dw1, db1, Some(dw_se1), Some(db_se1), Some(dw_se2), Some(db_se2), dw2, db2, dwa, dba, dw3, db3, dw4, db4];
    let mut flat = Vec::with_capacity(parts.iter().map(|v| v.as_ref().map_or(0, |v| v.len())).sum());
    for v in parts {
        flat.extend(v.expect("every parameter gradient is computed"));
    }
    (dimages, flat)
}

/// Through `x2 = y2 · a` (the spatial attention map `a` [B, 1, h, w] scaling
/// every channel of `y2`): the gradients of `y2` and of `a`, from that of `x2`.
fn attention_scale_backward<T: Scratch>(sh: &Shapes, sv: &Saved<T>, dx2: &[T]) -> (Vec<T>, Vec<T>) {
    let (b, c2, p2) = (sh.b, sh.g2.o, sh.g2.l());
    let mut dy2 = vec![T::zero(); dx2.len()];
    let mut da = vec![T::zero(); b * p2];
    dy2.par_chunks_mut(c2 * p2)
        .zip(da.par_chunks_mut(p2))
        .zip(dx2.par_chunks(c2 * p2).zip(sv.y2.par_chunks(c2 * p2)).zip(sv.a.par_chunks(p2)))
        .for_each(|((dy, da), ((g, y), a))| {
            for ((dr, gr), yr) in dy.chunks_mut(p2).zip(g.chunks(p2)).zip(y.chunks(p2)) {
                for ((((d, da), &g), &y), &a) in dr.iter_mut().zip(da.iter_mut()).zip(gr).zip(yr).zip(a) {
                    *d = g * a;
                    *da += g * y;
                }
            }
        });
    (dy2, da)
}

/// Through the Squeeze-and-Excitation gate, `s = σ(e W₂ᵀ + b₂)`,
/// `e = act(m W₁ᵀ + b₁)`, `m = mean(y1)`: from the gradient of `s`, that of
/// `m` and the gate's parameter gradients `[dW₁, db₁, dW₂, db₂]`.
fn squeeze_excitation_backward<T: Scratch>(sh: &Shapes, p: &[&[T]], sv: &Saved<T>, ds: &[T]) -> (Vec<T>, [Vec<T>; 4]) {
    let (b, act, r, c1) = (sh.b, sh.act, sh.se, sh.g1.o);
    let mut dz2 = vec![T::zero(); b * c1];
    Act::Sigmoid.times_slope(&mut dz2, ds, &sv.s);
    let (mut dw_se2, mut db_se2) = (vec![T::zero(); c1 * r], vec![T::zero(); c1]);
    let mut de = vec![T::zero(); b * r];
    for n in 0..b {
        for c in 0..c1 {
            let g = dz2[n * c1 + c];
            db_se2[c] += g;
            for j in 0..r {
                dw_se2[c * r + j] += g * sv.e[n * r + j];
                de[n * r + j] += g * p[slot::SE_FC2][c * r + j];
            }
        }
    }
    let mut dz1 = vec![T::zero(); b * r];
    act.times_slope(&mut dz1, &de, &sv.e);
    let (mut dw_se1, mut db_se1) = (vec![T::zero(); r * c1], vec![T::zero(); r]);
    let mut dm = vec![T::zero(); b * c1];
    for n in 0..b {
        for j in 0..r {
            let g = dz1[n * r + j];
            db_se1[j] += g;
            for c in 0..c1 {
                dw_se1[j * c1 + c] += g * sv.m[n * c1 + c];
                dm[n * c1 + c] += g * p[slot::SE_FC1][j * c1 + c];
            }
        }
    }
    (dm, [dw_se1, db_se1, dw_se2, db_se2])
}

/// The trunk op: `(images [B, 4, H, W], flat parameters)` → `[B, C4, h4, w4]`.
struct Trunk {
    spec: TrunkSpec,
    /// The forward's intermediates (`Saved<f32>` or `Saved<f64>`), taken by the backward.
    saved: Mutex<Option<Box<dyn Any + Send>>>,
}

impl Trunk {
    fn run_forward<T: Scratch>(&self, sh: &Shapes, x: &[T], flat: &[T], keep: bool) -> Result<Vec<T>> {
        let p = Params::split(flat, &self.spec)?;
        let (y4, saved) = forward(sh, x, &p);
        if keep {
            *self.saved.lock().expect("trunk cache") = Some(Box::new(saved));
        }
        Ok(y4)
    }

    fn run_backward<T: Scratch>(
        &self,
        images: &Tensor,
        flat: &Tensor,
        y4: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let sh = Shapes::new(&self.spec, images.dims4()?)?;
        let saved = self.saved.lock().expect("trunk cache").take().and_then(|s| s.downcast::<Saved<T>>().ok());
        let want_images = images.track_op();
        let (dx, dflat) = with_data::<T, _>(images, "trunk", |x| {
            with_data::<T, _>(flat, "trunk", |f| {
                with_data::<T, _>(y4, "trunk", |y| {
                    with_data::<T, _>(grad, "trunk", |g| -> Result<_> {
                        let p = Params::split(f, &self.spec)?;
                        let saved = match saved {
                            Some(s) => *s,
                            // A second backward over the same graph: recompute.
                            None => forward(&sh, x, &p).1,
                        };
                        Ok(backward(&sh, x, &p, &saved, y, g, want_images))
                    })
                })
            })
        })?????;
        let dev = images.device();
        let dx = dx.map(|v| Tensor::from_vec(v, images.shape(), dev)).transpose()?;
        Ok((dx, Some(Tensor::from_vec(dflat, flat.shape(), dev)?)))
    }
}

impl CustomOp2 for Trunk {
    fn name(&self) -> &'static str {
        "bricklay-policy-trunk"
    }

    fn cpu_fwd(&self, xs: &CpuStorage, xl: &Layout, fs: &CpuStorage, fl: &Layout) -> Result<(CpuStorage, Shape)> {
        let sh = Shapes::new(&self.spec, dims4(xl, "trunk: the images")?)?;
        let out = on_dtype!(xs.dtype(), "trunk", T => T::to_cpu_storage_owned(self.run_forward::<T>(
            &sh,
            slice(xs, xl, "trunk: the images")?,
            slice(fs, fl, "trunk: the parameters")?,
            true,
        )?));
        Ok((out, (sh.b, sh.g4.o, sh.g4.oh, sh.g4.ow).into()))
    }

    fn bwd(
        &self,
        images: &Tensor,
        flat: &Tensor,
        y4: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>)> {
        on_dtype!(images.dtype(), "trunk", T => self.run_backward::<T>(images, flat, y4, grad))
    }
}

/// The trunk's output `[B, C4, h4, w4]` for CPU images `[B, 4, H, W]` and the
/// first [`TRUNK_PARAMS`] policy parameters. Its backward gives exact first
/// gradients that are not themselves differentiable (see the module docs).
pub fn trunk(spec: &TrunkSpec, images: &Tensor, params: &[Tensor]) -> Result<Tensor> {
    if !images.device().is_cpu() {
        bail!("trunk: CPU tensors only");
    }
    if params.len() != TRUNK_PARAMS {
        bail!("trunk: {} parameters, expected {TRUNK_PARAMS}", params.len());
    }
    for (i, (p, shape)) in params.iter().zip(spec.param_shapes()).enumerate() {
        if p.dims() != shape.as_slice() {
            bail!("trunk: parameter {i} has shape {:?}, expected {shape:?}", p.dims());
        }
    }
    let flat = Tensor::cat(&params.iter().map(|p| p.flatten_all()).collect::<Result<Vec<_>>>()?, 0)?;
    images.contiguous()?.apply_op2(&flat, Trunk { spec: *spec, saved: Mutex::new(None) })
}
