//! The policy network (paper §2), written functionally: [`Policy::forward`]
//! takes the parameters as a slice of tensors, so MAML can evaluate the network
//! at adapted parameters `θ' = θ − α∇L` without mutating `θ`.
//!
//! ```text
//! RGB-D [B,4,H,W] ─ conv1 (stride 2) ─ act ─ Squeeze-and-Excitation
//!                 ─ conv2 (stride 2) ─ act ─ spatial attention
//!                 ─ conv3 (stride 2) ─ act ─ conv4 (stride 2) ─ act ─ flatten ─┐
//! wall params (8), target pose (9), TCP pose (9), target from the TCP (9),     │
//! joint state (6), gripper (1): the low-dimensional input (42) ────────────────┴ concat
//!                 ─ fc1 ─ act ─ fc2 ─ normalised joint increment (6)
//! ```
//!
//! The paper fuses wall parameters and the current and target poses; the current
//! joint state is added because the increment that moves the TCP depends on it,
//! and the gripper state because descending to the grasp and lifting off pass
//! through the same poses in opposite directions (as do the place descent and
//! the retreat).
//! Squeeze-and-Excitation: channel means → fc (C→C/r) → act → fc (C/r→C) →
//! sigmoid → per-channel scale. Spatial attention (as in CBAM): channel mean and
//! max → conv (2→1, k×k) → sigmoid → per-pixel scale. Only ops whose gradients
//! candle tracks are used (sigmoid is written as `1 / (1 + e^−x)`; there is no
//! normalisation layer with in-place running statistics).

use candle_core::{DType, Device, Result, Tensor, D};

use crate::config::{Activation, PickInputs, PolicyConfig, PolicyInputs};
use crate::data::CHANNELS;
use crate::inputs::{self, LOW_DIM};
use bricklay_cpu_kernels::{self as kernels, slot, Act, TRUNK_PARAMS};
use bricklay_schema::splitmix::SplitMix64;

/// Output width: the six joint increments.
pub const ACTION_DIM: usize = 6;

/// The shapes of the policy for one input size.
#[derive(Debug, Clone, PartialEq)]
pub struct Policy {
    /// The network's sizes and inputs.
    pub config: PolicyConfig,
    /// Width of the input images (pixels).
    pub width: usize,
    /// Height of the input images (pixels).
    pub height: usize,
    /// Parameter names and shapes, in the order [`Policy::forward`] expects.
    pub params: Vec<(String, Vec<usize>)>,
    feature_hw: (usize, usize),
}

/// Output size of a stride-2 conv with padding `k / 2` (`k` odd) on an input of size `n`.
fn conv_out(n: usize, k: usize) -> usize {
    (n + 2 * (k / 2)).saturating_sub(k) / 2 + 1
}

fn sigmoid(x: &Tensor) -> Result<Tensor> {
    (x.neg()?.exp()? + 1.0)?.recip()
}

fn linear(x: &Tensor, w: &Tensor, b: &Tensor) -> Result<Tensor> {
    x.matmul(&w.t()?)?.broadcast_add(b)
}

impl Policy {
    /// The policy for `width × height` inputs. Fails if the image is too small for
    /// four stride-2 convolutions.
    pub fn new(config: &PolicyConfig, width: usize, height: usize) -> std::result::Result<Self, String> {
        let (mut h, mut w) = (height, width);
        for &k in &config.kernels {
            if h < 2 || w < 2 || h + 2 * (k / 2) < k || w + 2 * (k / 2) < k {
                return Err(format!("a {width}×{height} image is too small for the conv kernels {:?}", config.kernels));
            }
            h = conv_out(h, k);
            w = conv_out(w, k);
        }
        let feat = config.channels[3] * h * w;
        let mut params: Vec<(String, Vec<usize>)> =
            trunk_spec(config).params().into_iter().map(|(n, s)| (n.to_string(), s)).collect();
        let p = |n: &str, s: &[usize]| (n.to_string(), s.to_vec());
        // The head after the trunk: slots FC1 and FC2 (weight, then bias).
        let bt = config.bias_transformation + config.context;
        params.push(p("fc1.weight", &[config.hidden, feat + LOW_DIM + bt]));
        params.push(p("fc1.bias", &[config.hidden]));
        params.push(p("fc2.weight", &[ACTION_DIM, config.hidden]));
        params.push(p("fc2.bias", &[ACTION_DIM]));
        if config.bias_transformation > 0 {
            // Slot BIAS_TRANSFORMATION: fc1's extra input.
            params.push(p("fc1.bias_transformation", &[bt]));
        }
        if config.context > 0 {
            // The shots' encoder (`Policy::with_context`).
            params.push(p("context.weight", &[config.context, LOW_DIM + ACTION_DIM]));
            params.push(p("context.bias", &[config.context]));
        }
        Ok(Self { config: config.clone(), width, height, params, feature_hw: (h, w) })
    }

    /// Number of scalar parameters.
    pub fn num_parameters(&self) -> usize {
        self.params.iter().map(|(_, s)| s.iter().product::<usize>()).sum()
    }

    /// Seeded initialisation: weights uniform in ±√(3·gain²/fan_in) (variance
    /// preserving; gain √2 before ReLU, 1 otherwise and on the output layer),
    /// biases zero.
    pub fn init(&self, seed: u64, dtype: DType, device: &Device) -> Result<Vec<Tensor>> {
        let mut rng = SplitMix64::derive(seed, &[0x1417]);
        let gain: f64 = match self.config.activation {
            Activation::Relu => 2f64.sqrt(),
            Activation::Tanh => 1.0,
        };
        self.params
            .iter()
            .map(|(name, shape)| {
                let n: usize = shape.iter().product();
                let values: Vec<f64> = if name.ends_with(".bias") || name.ends_with(".bias_transformation") {
                    vec![0.0; n]
                } else {
                    let fan_in: usize = shape[1..].iter().product();
                    let linear_out = ["fc2", "attention", "se.fc2", "context"];
                    let g = if linear_out.iter().any(|l| name.starts_with(l)) { 1.0 } else { gain };
                    let bound = g * (3.0 / fan_in as f64).sqrt();
                    (0..n).map(|_| (2.0 * rng.next_f64() - 1.0) * bound).collect()
                };
                Tensor::from_vec(values, shape.as_slice(), &Device::Cpu)?.to_dtype(dtype)?.to_device(device)
            })
            .collect()
    }

    fn act(&self, x: &Tensor) -> Result<Tensor> {
        match self.config.activation {
            Activation::Relu => x.relu(),
            Activation::Tanh => x.tanh(),
        }
    }

    /// The fused activation of the conv layers.
    fn conv_act(&self) -> Act {
        trunk_spec(&self.config).act
    }

    /// `act(conv(x, w) + b)` with padding `k / 2`: [`kernels::conv2d`] if
    /// `fused`, else candle's conv2d, where an odd height or width first gets
    /// one more zero row or column at the end before a stride-2 conv: candle
    /// 0.11's conv2d backward derives the transposed conv's output padding from
    /// the height alone, so it fails unless height and width have the same
    /// parity (for odd kernels the extra zeros change neither the output size
    /// nor its values).
    fn conv(x: &Tensor, w: &Tensor, b: &Tensor, stride: usize, act: Act, fused: bool) -> Result<Tensor> {
        let k = w.dim(2)?;
        if fused {
            return kernels::conv2d(x, w, b, stride, k / 2, act);
        }
        let c = w.dim(0)?;
        let mut x = x.clone();
        if stride == 2 {
            for d in [2, 3] {
                if x.dim(d)? % 2 == 1 {
                    x = x.pad_with_zeros(d, 0, 1)?;
                }
            }
        }
        let y = x.conv2d(w, k / 2, stride, 1, 1)?.broadcast_add(&b.reshape((1, c, 1, 1))?)?;
        match act {
            Act::Identity => Ok(y),
            Act::Relu => y.relu(),
            Act::Tanh => y.tanh(),
            Act::Sigmoid => sigmoid(&y),
        }
    }

    /// Normalised joint increments `[B, 6]` for images `[B, 4, H, W]` and
    /// low-dimensional inputs `[B, LOW_DIM]`, at parameters `p`. On CPU the conv
    /// layers and the attention blocks are the `bricklay-cpu-kernels` ops ([`kernels::conv2d`],
    /// [`kernels::channel_mean`] …); elsewhere candle's (the same function, see
    /// [`Policy::forward_with`]).
    pub fn forward(&self, p: &[Tensor], images: &Tensor, low_dim: &Tensor) -> Result<Tensor> {
        self.forward_with(p, images, low_dim, images.device().is_cpu())
    }

    /// [`Policy::forward`] for first-order training: on CPU the image trunk is
    /// one op ([`kernels::trunk`]) whose parameter gradients are exact but not
    /// themselves differentiable; elsewhere the same as [`Policy::forward`].
    pub fn forward_first_order(&self, p: &[Tensor], images: &Tensor, low_dim: &Tensor) -> Result<Tensor> {
        if !images.device().is_cpu() {
            return self.forward(p, images, low_dim);
        }
        assert_eq!(p.len(), self.forward_inputs(), "parameter count");
        let x = kernels::trunk(&self.trunk_spec(), images, &p[..TRUNK_PARAMS])?;
        debug_assert_eq!((x.dim(2)?, x.dim(3)?), self.feature_hw);
        let fused = self.fuse(p, &x, low_dim)?;
        let h = self.act(&linear(&fused, &p[FC1], &p[FC1 + 1])?)?;
        linear(&h, &p[FC2], &p[FC2 + 1])
    }

    /// The head's input: the image features `[B, C, h, w]` flattened beside
    /// the low-dimensional inputs the policy sees ([`Self::seen_inputs`]) and
    /// the bias transformation, if any, the same for every row; with
    /// [`PolicyConfig::pick_inputs`] `state-only`, the image features of the
    /// rows whose gripper is open are held at 0.
    fn fuse(&self, p: &[Tensor], features: &Tensor, low_dim: &Tensor) -> Result<Tensor> {
        let mut features = features.flatten_from(1)?;
        if self.config.pick_inputs == PickInputs::StateOnly {
            features = features.broadcast_mul(&gripper_closed(low_dim)?)?;
        }
        let mut parts = vec![features, self.seen_inputs(low_dim)?];
        let extra = match (self.config.bias_transformation, self.config.context) {
            (0, 0) => None,
            (0, _) => Some(&p[self.params.len()]),
            _ => Some(&p[BIAS_TRANSFORMATION]),
        };
        if let Some(v) = extra {
            parts.push(v.unsqueeze(0)?.broadcast_as((low_dim.dim(0)?, v.dim(0)?))?.contiguous()?);
        }
        Tensor::cat(&parts, D::Minus1)
    }

    /// How many tensors a forward pass takes: the parameters, and for a
    /// contextual policy its context vector after them ([`Self::with_context`]).
    pub fn forward_inputs(&self) -> usize {
        self.params.len() + usize::from(self.config.context > 0)
    }

    /// A contextual policy's forward inputs for a task whose shots' frames are
    /// `shots_low_dim` `[N, LOW_DIM]` (as recorded) with the expert's
    /// normalised increments `shots_action` `[N, 6]`: `p` and the context
    /// vector, a linear map of the mean over the frames of the inputs the
    /// policy sees and the increments (differentiable in `p`).
    pub fn with_context(&self, p: &[Tensor], shots_low_dim: &Tensor, shots_action: &Tensor) -> Result<Vec<Tensor>> {
        assert!(self.config.context > 0, "with_context: the policy has no context");
        let n = self.params.len();
        let summary =
            Tensor::cat(&[self.seen_inputs(shots_low_dim)?, shots_action.clone()], D::Minus1)?.mean_keepdim(0)?;
        let context = linear(&summary, &p[n - 2], &p[n - 1])?.squeeze(0)?;
        Ok(p[..n].iter().cloned().chain(std::iter::once(context)).collect())
    }

    /// The low-dimensional inputs the policy sees: those that
    /// [`PolicyConfig::inputs`] removes are held at 0, and, while the gripper
    /// is open, those that [`PolicyConfig::pick_inputs`] removes (the same
    /// tensor when neither removes any).
    fn seen_inputs(&self, low_dim: &Tensor) -> Result<Tensor> {
        let removed = inputs::removed(self.config.inputs);
        let mask = |ranges: Vec<std::ops::Range<usize>>| -> Result<Tensor> {
            let mut mask = vec![1f32; LOW_DIM];
            for r in ranges {
                mask[r].fill(0.0);
            }
            Tensor::from_vec(mask, (1, LOW_DIM), &Device::Cpu)?.to_dtype(low_dim.dtype())?.to_device(low_dim.device())
        };
        let seen = if removed.is_empty() { low_dim.clone() } else { low_dim.broadcast_mul(&mask(removed)?)? };
        if self.config.pick_inputs == PickInputs::All {
            return Ok(seen);
        }
        // Kept always: 1 where the design is not removed; the design's segments
        // only where the gripper is closed.
        let always = mask(inputs::removed(PolicyInputs::NoDesign))?;
        let design = always.affine(-1.0, 1.0)?;
        let rows = always.broadcast_add(&gripper_closed(low_dim)?.broadcast_mul(&design)?)?;
        seen.mul(&rows)
    }

    fn trunk_spec(&self) -> kernels::TrunkSpec {
        trunk_spec(&self.config)
    }

    /// [`Policy::forward`] with this crate's CPU ops (`fused`) or candle's
    /// composite ops only.
    pub fn forward_with(&self, p: &[Tensor], images: &Tensor, low_dim: &Tensor, fused: bool) -> Result<Tensor> {
        assert_eq!(p.len(), self.forward_inputs(), "parameter count");
        let b = images.dim(0)?;
        let act = self.conv_act();
        // conv1 + Squeeze-and-Excitation
        let x = Self::conv(images, &p[slot::CONV1], &p[slot::CONV1 + 1], 2, act, fused)?;
        let c1 = x.dim(1)?;
        let squeeze = if fused { kernels::channel_mean(&x)? } else { x.mean_keepdim((2, 3))?.reshape((b, c1))? };
        let e = self.act(&linear(&squeeze, &p[slot::SE_FC1], &p[slot::SE_FC1 + 1])?)?;
        let scale = sigmoid(&linear(&e, &p[slot::SE_FC2], &p[slot::SE_FC2 + 1])?)?;
        let x =
            if fused { kernels::channel_scale(&x, &scale)? } else { x.broadcast_mul(&scale.reshape((b, c1, 1, 1))?)? };
        // conv2 + spatial attention
        let x = Self::conv(&x, &p[slot::CONV2], &p[slot::CONV2 + 1], 2, act, fused)?;
        let pooled =
            if fused { kernels::channel_pool(&x)? } else { Tensor::cat(&[x.mean_keepdim(1)?, x.max_keepdim(1)?], 1)? };
        let attention = Self::conv(&pooled, &p[slot::ATTENTION], &p[slot::ATTENTION + 1], 1, Act::Sigmoid, fused)?;
        let x = if fused { kernels::spatial_scale(&x, &attention)? } else { x.broadcast_mul(&attention)? };
        // conv3, conv4
        let x = Self::conv(&x, &p[slot::CONV3], &p[slot::CONV3 + 1], 2, act, fused)?;
        let x = Self::conv(&x, &p[slot::CONV4], &p[slot::CONV4 + 1], 2, act, fused)?;
        debug_assert_eq!((x.dim(2)?, x.dim(3)?), self.feature_hw);
        // fuse and decode
        let fused = self.fuse(p, &x, low_dim)?;
        let h = self.act(&linear(&fused, &p[FC1], &p[FC1 + 1])?)?;
        linear(&h, &p[FC2], &p[FC2 + 1])
    }
}

/// `[B, 1]`: 1 where a row's gripper input says closed (+1), 0 where open (−1).
fn gripper_closed(low_dim: &Tensor) -> Result<Tensor> {
    let g = inputs::range("gripper").expect("the gripper segment").start;
    low_dim.narrow(1, g, 1)?.affine(0.5, 0.5)?.clamp(0.0, 1.0)
}

/// The image trunk of `config` (the parameter layout's first [`TRUNK_PARAMS`] slots).
fn trunk_spec(config: &PolicyConfig) -> kernels::TrunkSpec {
    kernels::TrunkSpec {
        in_channels: CHANNELS,
        channels: config.channels,
        kernels: config.kernels,
        se_hidden: (config.channels[0] / config.se_reduction).max(1),
        attention_kernel: config.attention_kernel,
        act: match config.activation {
            Activation::Relu => Act::Relu,
            Activation::Tanh => Act::Tanh,
        },
    }
}

/// The head's slots, after the trunk's: fc1 and fc2 (weight; the bias is
/// next), then the bias transformation if the policy has one.
const FC1: usize = TRUNK_PARAMS;
const FC2: usize = TRUNK_PARAMS + 2;
const BIAS_TRANSFORMATION: usize = TRUNK_PARAMS + 4;

#[cfg(test)]
mod tests {
    use super::*;
    use bricklay_schema::splitmix::SplitMix64;
    use candle_core::Var;

    fn random(shape: &[usize], rng: &mut SplitMix64) -> Tensor {
        let n: usize = shape.iter().product();
        let v: Vec<f64> = (0..n).map(|_| 2.0 * rng.next_f64() - 1.0).collect();
        Tensor::from_vec(v, shape, &Device::Cpu).unwrap()
    }

    /// The network with this crate's CPU ops, and with the one-op trunk, equals
    /// the network in candle's composite ops (output and every parameter's
    /// gradient, f64), on an image size with odd heights and widths along the
    /// way, for both activations.
    #[test]
    fn fused_ops_equal_candle_composite_ops() {
        let mut rng = SplitMix64::new(7);
        for activation in [Activation::Relu, Activation::Tanh] {
            let config =
                PolicyConfig { channels: [4, 6, 5, 3], hidden: 9, se_reduction: 2, activation, ..Default::default() };
            let policy = Policy::new(&config, 27, 14).unwrap();
            let params = policy.init(5, DType::F64, &Device::Cpu).unwrap();
            let images = (random(&[5, CHANNELS, 14, 27], &mut rng) + 1.0).unwrap();
            let low = random(&[5, LOW_DIM], &mut rng);
            let r = random(&[5, ACTION_DIM], &mut rng);
            // 0: candle's ops, 1: per-layer CPU ops, 2: the one-op trunk
            let run = |path: usize| -> (Tensor, Vec<Tensor>) {
                let vars: Vec<Var> = params.iter().map(|p| Var::from_tensor(p).unwrap()).collect();
                let ts: Vec<Tensor> = vars.iter().map(|v| v.as_tensor().clone()).collect();
                let y = match path {
                    2 => policy.forward_first_order(&ts, &images, &low),
                    _ => policy.forward_with(&ts, &images, &low, path == 1),
                }
                .unwrap();
                let store = (&y * &r).unwrap().sum_all().unwrap().backward().unwrap();
                let g: Vec<Tensor> =
                    ts.iter().map(|t| store.get(t).expect("every parameter has a gradient").clone()).collect();
                (y, g)
            };
            let diff = |a: &Tensor, b: &Tensor| -> f64 {
                (a - b).unwrap().abs().unwrap().flatten_all().unwrap().max(0).unwrap().to_scalar().unwrap()
            };
            let (y0, g0) = run(0);
            for path in [1, 2] {
                let (y, g) = run(path);
                assert!(diff(&y, &y0) < 1e-12, "{activation:?} path {path}: output");
                for ((name, _), (a, b)) in policy.params.iter().zip(g.iter().zip(&g0)) {
                    let norm: f64 = b.abs().unwrap().flatten_all().unwrap().max(0).unwrap().to_scalar().unwrap();
                    assert!(norm > 0.0, "{activation:?} {name}: zero gradient");
                    assert!(diff(a, b) <= 1e-10 * (1.0 + norm), "{activation:?} path {path} {name}: gradient");
                }
            }
        }
    }

    /// A removed input carries no information: changing it changes neither the
    /// output (on every forward path) nor any gradient; a kept one does.
    #[test]
    fn removed_inputs_do_not_reach_the_output() {
        use crate::config::PolicyInputs;
        let r = |name| inputs::range(name).unwrap();
        let (wall_params, target_pose, target_from_tcp) = (r("wall_params"), r("target_pose"), r("target_from_tcp"));
        let mut rng = SplitMix64::new(9);
        let images = (random(&[3, CHANNELS, 14, 27], &mut rng) + 1.0).unwrap();
        let low = random(&[3, LOW_DIM], &mut rng);
        let changed = |ranges: &[std::ops::Range<usize>]| {
            let mut v: Vec<Vec<f64>> = low.to_vec2().unwrap();
            for row in &mut v {
                for r in ranges {
                    row[r.clone()].iter_mut().for_each(|x| *x += 3.0);
                }
            }
            Tensor::new(v, &Device::Cpu).unwrap()
        };
        for (inputs, removed, kept) in [
            (PolicyInputs::NoDesignParams, vec![wall_params.clone(), target_from_tcp.clone()], target_pose.clone()),
            (PolicyInputs::NoDesign, vec![wall_params, target_pose, target_from_tcp], r("joints")),
        ] {
            let config =
                PolicyConfig { channels: [4, 6, 5, 3], hidden: 9, se_reduction: 2, inputs, ..Default::default() };
            let policy = Policy::new(&config, 27, 14).unwrap();
            let p = policy.init(5, DType::F64, &Device::Cpu).unwrap();
            for path in 0..3 {
                let y = |low: &Tensor| -> Vec<Vec<f64>> {
                    match path {
                        2 => policy.forward_first_order(&p, &images, low),
                        _ => policy.forward_with(&p, &images, low, path == 1),
                    }
                    .unwrap()
                    .to_vec2()
                    .unwrap()
                };
                assert_eq!(y(&low), y(&changed(&removed)), "{inputs:?} path {path}");
                assert_ne!(y(&low), y(&changed(std::slice::from_ref(&kept))), "{inputs:?} path {path}");
            }
        }
    }

    /// `bias_transformation = K`: K more parameters, 0 at initialisation and
    /// after the others; moving them moves every row's output on every forward
    /// path, and they get a gradient (so the inner loop adapts them).
    #[test]
    fn the_bias_transformation_is_a_learnt_input_of_fc1() {
        let base = PolicyConfig { channels: [4, 6, 5, 3], hidden: 9, se_reduction: 2, ..Default::default() };
        let plain = Policy::new(&base, 27, 14).unwrap();
        let policy = Policy::new(&PolicyConfig { bias_transformation: 3, ..base }, 27, 14).unwrap();
        assert_eq!(policy.num_parameters(), plain.num_parameters() + 3 + 9 * 3);
        assert_eq!(policy.params.last().unwrap(), &("fc1.bias_transformation".to_string(), vec![3]));
        let mut rng = SplitMix64::new(2);
        let images = (random(&[2, CHANNELS, 14, 27], &mut rng) + 1.0).unwrap();
        let low = random(&[2, LOW_DIM], &mut rng);
        let p = policy.init(5, DType::F64, &Device::Cpu).unwrap();
        assert_eq!(p.last().unwrap().to_vec1::<f64>().unwrap(), [0.0; 3]);
        let mut moved = p.clone();
        *moved.last_mut().unwrap() = Tensor::new(&[1.0, -1.0, 0.5], &Device::Cpu).unwrap();
        for path in 0..3 {
            let y = |p: &[Tensor]| -> Vec<Vec<f64>> {
                match path {
                    2 => policy.forward_first_order(p, &images, &low),
                    _ => policy.forward_with(p, &images, &low, path == 1),
                }
                .unwrap()
                .to_vec2()
                .unwrap()
            };
            let (a, b) = (y(&p), y(&moved));
            assert!(a.iter().zip(&b).all(|(x, y)| x != y), "path {path}: every row moves");
        }
        let vars: Vec<Var> = p.iter().map(|t| Var::from_tensor(t).unwrap()).collect();
        let ts: Vec<Tensor> = vars.iter().map(|v| v.as_tensor().clone()).collect();
        let out = policy.forward(&ts, &images, &low).unwrap().sqr().unwrap().sum_all().unwrap();
        let g = out.backward().unwrap();
        let gb = g.get(ts.last().unwrap()).expect("a gradient for the bias transformation");
        assert!(gb.sqr().unwrap().sum_all().unwrap().to_scalar::<f64>().unwrap() > 0.0);
    }

    /// A contextual policy's output changes when its shots change and not
    /// otherwise: the same shots (in another order) give the same output, and
    /// so do shots that differ only in inputs the protocol removes; other
    /// shots' frames or increments give another.
    #[test]
    fn a_contextual_policy_reads_its_shots_and_nothing_the_protocol_removes() {
        use crate::config::PolicyInputs;
        let config = PolicyConfig {
            channels: [4, 6, 5, 3],
            hidden: 9,
            se_reduction: 2,
            context: 4,
            inputs: PolicyInputs::NoDesign,
            ..Default::default()
        };
        let policy = Policy::new(&config, 27, 14).unwrap();
        assert_eq!(policy.forward_inputs(), policy.params.len() + 1);
        let mut rng = SplitMix64::new(6);
        let images = (random(&[2, CHANNELS, 14, 27], &mut rng) + 1.0).unwrap();
        let low = random(&[2, LOW_DIM], &mut rng);
        let p = policy.init(3, DType::F64, &Device::Cpu).unwrap();
        let shots: Vec<Vec<f64>> = random(&[5, LOW_DIM], &mut rng).to_vec2().unwrap();
        let actions: Vec<Vec<f64>> = random(&[5, ACTION_DIM], &mut rng).to_vec2().unwrap();
        let y = |shots: &[Vec<f64>], actions: &[Vec<f64>]| -> Vec<Vec<f64>> {
            let s = Tensor::new(shots.to_vec(), &Device::Cpu).unwrap();
            let a = Tensor::new(actions.to_vec(), &Device::Cpu).unwrap();
            let q = policy.with_context(&p, &s, &a).unwrap();
            policy.forward(&q, &images, &low).unwrap().to_vec2().unwrap()
        };
        let base = y(&shots, &actions);
        let (mut rs, mut ra) = (shots.clone(), actions.clone());
        rs.reverse();
        ra.reverse();
        let reordered = y(&rs, &ra);
        for (a, b) in base.iter().flatten().zip(reordered.iter().flatten()) {
            assert!((a - b).abs() < 1e-12, "the shots' order: {a} vs {b}");
        }
        let mut removed = shots.clone();
        for row in &mut removed {
            for r in inputs::removed(PolicyInputs::NoDesign) {
                row[r].iter_mut().for_each(|x| *x += 3.0);
            }
        }
        assert_eq!(y(&removed, &actions), base, "inputs the protocol removes");
        let mut joints = shots.clone();
        joints[0][inputs::range("joints").unwrap().start] += 1.0;
        assert_ne!(y(&joints, &actions), base, "another shot state");
        let mut moved = actions.clone();
        moved[2][0] += 1.0;
        assert_ne!(y(&shots, &moved), base, "another shot increment");
    }

    /// With `pick_inputs`, a row whose gripper is open does not see the design
    /// and target inputs (and, `state-only`, its image), on every forward path;
    /// a row whose gripper is closed sees them all, as does every row under `all`.
    #[test]
    fn pick_inputs_are_hidden_while_the_gripper_is_open_only() {
        let r = |name| inputs::range(name).unwrap();
        let design = [r("wall_params"), r("target_pose"), r("target_from_tcp")];
        let g = r("gripper").start;
        let mut rng = SplitMix64::new(4);
        let images = (random(&[2, CHANNELS, 14, 27], &mut rng) + 1.0).unwrap();
        let other = (random(&[2, CHANNELS, 14, 27], &mut rng) + 1.0).unwrap();
        let mut rows: Vec<Vec<f64>> = random(&[2, LOW_DIM], &mut rng).to_vec2().unwrap();
        rows[0][g] = -1.0; // open
        rows[1][g] = 1.0; // closed
        let low = Tensor::new(rows.clone(), &Device::Cpu).unwrap();
        let mut moved = rows;
        for row in &mut moved {
            for d in &design {
                row[d.clone()].iter_mut().for_each(|x| *x += 3.0);
            }
        }
        let moved = Tensor::new(moved, &Device::Cpu).unwrap();
        for pick_inputs in [PickInputs::All, PickInputs::NoDesign, PickInputs::StateOnly] {
            let config =
                PolicyConfig { channels: [4, 6, 5, 3], hidden: 9, se_reduction: 2, pick_inputs, ..Default::default() };
            let policy = Policy::new(&config, 27, 14).unwrap();
            let p = policy.init(5, DType::F64, &Device::Cpu).unwrap();
            for path in 0..3 {
                let y = |images: &Tensor, low: &Tensor| -> Vec<Vec<f64>> {
                    match path {
                        2 => policy.forward_first_order(&p, images, low),
                        _ => policy.forward_with(&p, images, low, path == 1),
                    }
                    .unwrap()
                    .to_vec2()
                    .unwrap()
                };
                let (base, design_moved, image_moved) = (y(&images, &low), y(&images, &moved), y(&other, &low));
                let hidden = pick_inputs != PickInputs::All;
                assert_eq!(base[0] == design_moved[0], hidden, "{pick_inputs:?} path {path}: open row, design");
                assert_ne!(base[1], design_moved[1], "{pick_inputs:?} path {path}: closed row, design");
                let blind = pick_inputs == PickInputs::StateOnly;
                assert_eq!(base[0] == image_moved[0], blind, "{pick_inputs:?} path {path}: open row, image");
                assert_ne!(base[1], image_moved[1], "{pick_inputs:?} path {path}: closed row, image");
            }
        }
    }
}
