//! MAML with behaviour cloning in the inner loop, the multi-task BC baseline, and
//! Adam for the outer loop.
//!
//! Inner loop: `inner_steps` of SGD (`inner_lr`) on the support set's BC loss,
//! computed functionally: `θ' = θ − α·∇θ L_support(θ)`, the parameters `θ`
//! themselves untouched; `inner_params = "head"` (ANIL) adapts the two fully
//! connected layers only. First-order (the default) detaches the inner
//! gradients, so the meta-gradient is `∇θ' L_query(θ')`; second order keeps
//! them in the graph, which needs candle's `CANDLE_GRAD_DO_NOT_DETACH` in the
//! thread that runs backward ([`with_second_order_grads`] arranges that).
//! Outer loop: Adam (`outer_lr`) on the mean over the meta-batch of the query
//! loss (BC + pose) after adaptation.
//!
//! Gradient clipping (`max_grad_norm`): each inner-loop gradient and the
//! meta-gradient are scaled down to that global L2 norm where they exceed it.
//! Clipping the inner gradient bounds how far one adaptation step can move
//! (`‖θ' − θ‖ ≤ α·max_grad_norm`), so first-order MAML cannot drift into
//! initialisations that are bad in themselves and good only one large step away.

use candle_core::{DType, Device, Result, Tensor, Var};
use rayon::prelude::*;

use crate::config::{InnerParams, Mode, TrainConfig};
use crate::data::{Batch, StateNoise, TaskData, TrainingData};
use crate::loss::Loss;
use crate::model::Policy;
use bricklay_schema::splitmix::SplitMix64;

/// Gradients of `loss` with respect to each of `params` (zeros where it does
/// not depend on one).
pub fn grads(loss: &Tensor, params: &[Tensor]) -> Result<Vec<Tensor>> {
    let store = loss.backward()?;
    params
        .iter()
        .map(|p| match store.get(p) {
            Some(g) => Ok(g.clone()),
            None => p.zeros_like(),
        })
        .collect()
}

/// The global L2 norm of `grads` (all tensors together) and `grads` scaled
/// down to norm `max` if it is larger (`max` ≤ 0: unchanged). The scale is a
/// number, not part of the graph.
pub fn clip_global_norm(grads: Vec<Tensor>, max: f64) -> Result<(Vec<Tensor>, f64)> {
    let mut squares = 0f64;
    for g in &grads {
        squares += g.detach().sqr()?.sum_all()?.to_dtype(candle_core::DType::F64)?.to_scalar::<f64>()?;
    }
    let norm = squares.sqrt();
    if max > 0.0 && norm > max {
        let scale = max / norm;
        let scaled = grads.iter().map(|g| g * scale).collect::<Result<_>>()?;
        return Ok((scaled, norm));
    }
    Ok((grads, norm))
}

pub use bricklay_cpu_kernels::{
    enable_second_order_grads_for_process, second_order_grads_enabled, with_second_order_grads,
};

/// The losses of one task in one meta-step.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct TaskLosses {
    /// Support BC loss before adaptation.
    pub support: f32,
    /// Query BC loss after adaptation.
    pub query: f32,
    /// Query BC + pose loss after adaptation (the meta-objective).
    pub meta: f32,
}

/// The policy, its loss and the run's hyper-parameters.
#[derive(Debug, Clone)]
pub struct Learner {
    /// The policy network (its parameters are passed separately, functionally).
    pub policy: Policy,
    /// The training loss (BC, and the pose loss if the config has it).
    pub loss: Loss,
    /// Inner-loop SGD steps.
    pub inner_steps: usize,
    /// Inner-loop learning rate.
    pub inner_lr: f64,
    /// Whether the inner gradients are detached (first-order MAML).
    pub first_order: bool,
    /// Inner-loop gradients are clipped to this global norm (0: not clipped).
    pub max_grad_norm: f64,
    /// Which parameters the inner loop adapts.
    pub inner_params: InnerParams,
}

impl Learner {
    /// `policy` and `loss` with `cfg`'s inner loop (steps, learning rate,
    /// order) and gradient clipping.
    pub fn new(policy: Policy, loss: Loss, cfg: &TrainConfig) -> Self {
        Self {
            policy,
            loss,
            inner_steps: cfg.inner_steps,
            inner_lr: cfg.inner_lr,
            first_order: cfg.first_order,
            max_grad_norm: cfg.max_grad_norm,
            inner_params: cfg.inner_params,
        }
    }

    /// Whether the inner loop adapts parameter `i` (of [`Policy::params`]).
    pub fn adapts(&self, i: usize) -> bool {
        match self.inner_params {
            InnerParams::All => true,
            InnerParams::Head => self.policy.params[i].0.starts_with("fc"),
        }
    }

    /// The policy's output; first order needs no gradients of gradients, so it
    /// takes the faster [`Policy::forward_first_order`].
    fn predict(&self, params: &[Tensor], batch: &Batch, first_order: bool) -> Result<Tensor> {
        if first_order {
            self.policy.forward_first_order(params, &batch.images, &batch.low_dim)
        } else {
            self.policy.forward(params, &batch.images, &batch.low_dim)
        }
    }

    /// Adapted parameters after the inner loop on `support`, and the support BC
    /// loss before adaptation (NaN with no inner step). `params` are untouched;
    /// so is every parameter the inner loop does not adapt (`inner_params`),
    /// whose gradient is neither clipped with the others nor applied.
    pub fn adapt(&self, params: &[Tensor], support: &Batch) -> Result<(Vec<Tensor>, f32)> {
        let mut current = params.to_vec();
        let mut before = f32::NAN;
        let adapted: Vec<usize> = (0..params.len()).filter(|&i| self.adapts(i)).collect();
        for step in 0..self.inner_steps {
            let pred = self.predict(&current, support, self.first_order)?;
            let loss = self.loss.bc(&pred, support)?;
            if step == 0 {
                before = loss.to_dtype(candle_core::DType::F32)?.to_scalar::<f32>()?;
            }
            let all = grads(&loss, &current)?;
            let (g, _) = clip_global_norm(adapted.iter().map(|&i| all[i].clone()).collect(), self.max_grad_norm)?;
            for (&i, g) in adapted.iter().zip(g) {
                let g = if self.first_order { g.detach() } else { g };
                current[i] = (&current[i] - (g * self.inner_lr)?)?;
            }
        }
        Ok((current, before))
    }

    /// The meta-objective of one task: query loss (BC + pose) at the parameters
    /// adapted on `support`. Returns the loss tensor (differentiable in `params`)
    /// and the task's losses as numbers.
    pub fn task_objective(&self, params: &[Tensor], support: &Batch, query: &Batch) -> Result<(Tensor, TaskLosses)> {
        let (adapted, support_loss) = self.adapt(params, support)?;
        let pred = self.predict(&adapted, query, self.first_order)?;
        let parts = self.loss.parts(&pred, query)?;
        let num = |t: &Tensor| -> Result<f32> { t.to_dtype(candle_core::DType::F32)?.to_scalar::<f32>() };
        let losses = TaskLosses { support: support_loss, query: num(&parts.bc)?, meta: num(&parts.total)? };
        Ok((parts.total, losses))
    }

    /// The baseline's objective for one task: BC + pose loss on support and
    /// query frames together, without adaptation.
    pub fn multitask_objective(
        &self,
        params: &[Tensor],
        support: &Batch,
        query: &Batch,
    ) -> Result<(Tensor, TaskLosses)> {
        let ps = self.loss.parts(&self.predict(params, support, true)?, support)?;
        let pq = self.loss.parts(&self.predict(params, query, true)?, query)?;
        let total = ((&ps.total + &pq.total)? * 0.5)?;
        let num = |t: &Tensor| -> Result<f32> { t.to_dtype(candle_core::DType::F32)?.to_scalar::<f32>() };
        let losses = TaskLosses { support: num(&ps.bc)?, query: num(&pq.bc)?, meta: num(&total)? };
        Ok((total, losses))
    }
}

impl Learner {
    /// The contextual policy's objective for one task: the query loss (BC +
    /// pose) with the support set's frames as the context
    /// ([`Policy::with_context`]); the support loss is that of the support
    /// frames under the same context.
    pub fn contextual_objective(
        &self,
        params: &[Tensor],
        support: &Batch,
        query: &Batch,
    ) -> Result<(Tensor, TaskLosses)> {
        let p = self.policy.with_context(params, &support.low_dim, &support.action_norm)?;
        let ps = self.loss.bc(&self.predict(&p, support, true)?, support)?;
        let pq = self.loss.parts(&self.predict(&p, query, true)?, query)?;
        let num = |t: &Tensor| -> Result<f32> { t.to_dtype(candle_core::DType::F32)?.to_scalar::<f32>() };
        let losses = TaskLosses { support: num(&ps)?, query: num(&pq.bc)?, meta: num(&pq.total)? };
        Ok((pq.total, losses))
    }

    /// The objective of one task for `mode`.
    pub fn objective(
        &self,
        mode: Mode,
        params: &[Tensor],
        support: &Batch,
        query: &Batch,
    ) -> Result<(Tensor, TaskLosses)> {
        match mode {
            Mode::Maml => self.task_objective(params, support, query),
            Mode::MultitaskBc => self.multitask_objective(params, support, query),
            Mode::Contextual => self.contextual_objective(params, support, query),
        }
    }

    /// The meta-gradient of one meta-step: the gradient of the mean over `tasks`
    /// (support, query) of their objectives, detached, one per parameter, and each
    /// task's losses.
    ///
    /// Where no gradient of a gradient is needed (first order, the baseline) the
    /// tasks run in parallel on rayon's pool; each task's gradient is computed as
    /// it would be alone and the sum is taken in task order, so the result does
    /// not depend on how the tasks were scheduled. Second order runs them in
    /// turn in the calling thread (which [`with_second_order_grads`] prepared).
    pub fn meta_gradient(
        &self,
        mode: Mode,
        params: &[Tensor],
        tasks: &[(Batch, Batch)],
    ) -> Result<(Vec<Tensor>, Vec<TaskLosses>)> {
        let n = tasks.len();
        if n == 0 {
            candle_core::bail!("a meta-batch needs at least one task");
        }
        let one = |(s, q): &(Batch, Batch)| -> Result<(Vec<Tensor>, TaskLosses)> {
            let (obj, losses) = self.objective(mode, params, s, q)?;
            let g = grads(&(obj * (1.0 / n as f64))?, params)?;
            Ok((g.into_iter().map(|g| g.detach()).collect(), losses))
        };
        let per_task: Vec<(Vec<Tensor>, TaskLosses)> = if self.first_order || mode != Mode::Maml {
            tasks.par_iter().map(one).collect::<Result<_>>()?
        } else {
            tasks.iter().map(one).collect::<Result<_>>()?
        };
        let mut it = per_task.into_iter();
        let (mut total, first) = it.next().expect("at least one task");
        let mut losses = vec![first];
        for (g, l) in it {
            total = total.iter().zip(g).map(|(a, g)| a + g).collect::<Result<_>>()?;
            losses.push(l);
        }
        Ok((total, losses))
    }
}

/// Adam (Kingma and Ba, 2015) with bias correction; its state is plain tensors
/// so that checkpoints can store it.
#[derive(Debug, Clone)]
pub struct Adam {
    /// Learning rate (`outer_lr`).
    pub lr: f64,
    /// Decay rate of the first-moment estimate (0.9).
    pub beta1: f64,
    /// Decay rate of the second-moment estimate (0.999).
    pub beta2: f64,
    /// Added to the square root of the second moment in the denominator (1e-8).
    pub eps: f64,
    /// Updates taken so far.
    pub step: u64,
    /// First-moment estimates, one per parameter (biased, before correction).
    pub m: Vec<Tensor>,
    /// Second-moment estimates, one per parameter (biased, before correction).
    pub v: Vec<Tensor>,
}

impl Adam {
    /// A fresh optimiser for `params` at learning rate `lr`: β₁ = 0.9,
    /// β₂ = 0.999, ε = 1e-8, moments zero.
    pub fn new(lr: f64, params: &[Var]) -> Result<Self> {
        let zeros = params.iter().map(|p| p.as_tensor().zeros_like()).collect::<Result<Vec<_>>>()?;
        Ok(Self { lr, beta1: 0.9, beta2: 0.999, eps: 1e-8, step: 0, m: zeros.clone(), v: zeros })
    }

    /// One update of `params` with `grads` (one per parameter).
    pub fn update(&mut self, params: &[Var], grads: &[Tensor]) -> Result<()> {
        self.step += 1;
        let t = self.step as i32;
        let c1 = 1.0 - self.beta1.powi(t);
        let c2 = 1.0 - self.beta2.powi(t);
        for (i, (p, g)) in params.iter().zip(grads).enumerate() {
            let g = g.detach();
            let m = ((&self.m[i] * self.beta1)? + (&g * (1.0 - self.beta1))?)?;
            let v = ((&self.v[i] * self.beta2)? + (g.sqr()? * (1.0 - self.beta2))?)?;
            let denom = ((&v * (1.0 / c2))?.sqrt()? + self.eps)?;
            let delta = ((&m * (self.lr / c1))? / denom)?;
            p.set(&(p.as_tensor().detach() - delta)?)?;
            self.m[i] = m;
            self.v[i] = v;
        }
        Ok(())
    }
}

/// One meta-step (one Adam update) on `tasks`: samples each task's support and
/// query frames from `rng` (in task order), computes the meta-gradient
/// ([`Learner::meta_gradient`]), clips it to `cfg.max_grad_norm` and updates
/// `vars`. Returns the tasks' losses and the meta-gradient's norm before clipping.
#[allow(clippy::too_many_arguments)]
pub fn meta_step(
    learner: &Learner,
    cfg: &TrainConfig,
    data: &TrainingData,
    tasks: &[&TaskData],
    vars: &mut [Var],
    adam: &mut Adam,
    rng: &mut SplitMix64,
    device: &Device,
) -> Result<(Vec<TaskLosses>, f64)> {
    let batches = tasks
        .iter()
        .map(|t| {
            let (s, q) = data.sample_task(t, cfg.support, cfg.query, cfg.frames_per_trajectory, rng);
            let noise = StateNoise::of(cfg);
            let mut batch =
                |picks: &[_]| data.batch_with(picks, noise.as_ref().map(|n| (n, &mut *rng)), DType::F32, device);
            Ok((batch(&s)?, batch(&q)?))
        })
        .collect::<Result<Vec<_>>>()?;
    let params: Vec<Tensor> = vars.iter().map(|v| v.as_tensor().clone()).collect();
    let (total, losses) = learner.meta_gradient(cfg.mode, &params, &batches)?;
    let (total, norm) = clip_global_norm(total, cfg.max_grad_norm)?;
    adam.update(vars, &total)?;
    Ok((losses, norm))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::{Activation, PolicyConfig};
    use crate::data::CHANNELS;
    use crate::fk::TensorFk;
    use crate::inputs::{FeatureNorm, LOW_DIM};
    use bricklay_schema::robot::RobotDescription;
    use bricklay_schema::splitmix::SplitMix64;
    use candle_core::DType;
    use candle_core::Device;

    fn random(shape: &[usize], scale: f64, rng: &mut SplitMix64) -> Tensor {
        let n: usize = shape.iter().product();
        let v: Vec<f64> = (0..n).map(|_| (2.0 * rng.next_f64() - 1.0) * scale).collect();
        Tensor::from_vec(v, shape, &Device::Cpu).unwrap()
    }

    fn batch(n: usize, h: usize, w: usize, rng: &mut SplitMix64) -> Batch {
        let images = (random(&[n, CHANNELS, h, w], 0.5, rng) + 0.5).unwrap();
        Batch {
            images,
            low_dim: random(&[n, LOW_DIM], 1.0, rng),
            action_norm: random(&[n, 6], 1.0, rng),
            q: random(&[n, 6], 1.0, rng),
            action: random(&[n, 6], 0.02, rng),
        }
    }

    fn learner(cfg: &TrainConfig, w: usize, h: usize) -> Learner {
        let policy = Policy::new(&cfg.policy, w, h).unwrap();
        let norm = FeatureNorm { mean: vec![0.0; 6], std: vec![0.01; 6] };
        let loss = Loss::new(cfg, TensorFk::new(&RobotDescription::irb2600_12_185()), &norm);
        Learner::new(policy, loss, cfg)
    }

    fn tiny(activation: Activation) -> TrainConfig {
        TrainConfig {
            policy: PolicyConfig {
                channels: [3, 4, 4, 3],
                hidden: 8,
                se_reduction: 1,
                activation,
                ..PolicyConfig::default()
            },
            ..TrainConfig::default()
        }
    }

    /// `inner_params = "head"` (ANIL): the inner step moves the two fully
    /// connected layers only, each by what the whole-network step moves it when
    /// clipping is off; the trunk still gets a meta-gradient.
    #[test]
    fn a_head_only_inner_loop_adapts_the_fully_connected_layers_alone() {
        let all = TrainConfig { inner_lr: 0.05, max_grad_norm: 0.0, ..tiny(Activation::Relu) };
        let head = TrainConfig { inner_params: InnerParams::Head, ..all.clone() };
        let (la, lh) = (learner(&all, 24, 16), learner(&head, 24, 16));
        let mut rng = SplitMix64::new(8);
        let init = la.policy.init(2, DType::F64, &Device::Cpu).unwrap();
        // Gradients flow from variables only (as in training).
        let vars: Vec<Var> = init.iter().map(|p| Var::from_tensor(p).unwrap()).collect();
        let params: Vec<Tensor> = vars.iter().map(|v| v.as_tensor().clone()).collect();
        let (s, q) = (batch(6, 16, 24, &mut rng), batch(6, 16, 24, &mut rng));
        let (a, _) = la.adapt(&params, &s).unwrap();
        let (h, _) = lh.adapt(&params, &s).unwrap();
        let v = |t: &Tensor| t.flatten_all().unwrap().to_vec1::<f64>().unwrap();
        let mut fc = 0;
        for (i, (name, _)) in la.policy.params.iter().enumerate() {
            if name.starts_with("fc") {
                fc += 1;
                assert_eq!(v(&h[i]), v(&a[i]), "{name}: the head moves as in the full step");
                if !name.ends_with("bias") {
                    assert_ne!(v(&h[i]), v(&params[i]), "{name} is adapted");
                }
            } else {
                assert_eq!(v(&h[i]), v(&params[i]), "{name} is not adapted");
                assert_ne!(v(&a[i]), v(&params[i]), "{name} is adapted by the full step");
            }
        }
        assert_eq!(fc, 4);
        let (obj, _) = lh.task_objective(&params, &s, &q).unwrap();
        let store = obj.backward().unwrap();
        let conv = store.get(&params[0]).expect("the trunk's first weight has a meta-gradient");
        assert!(conv.sqr().unwrap().sum_all().unwrap().to_scalar::<f64>().unwrap() > 0.0);
    }

    /// Every parameter receives a non-zero meta-gradient (first order, the default).
    #[test]
    fn every_parameter_gets_a_gradient() {
        let cfg = tiny(Activation::Relu);
        let l = learner(&cfg, 24, 16);
        let mut rng = SplitMix64::new(5);
        let params = l.policy.init(1, DType::F64, &Device::Cpu).unwrap();
        let vars: Vec<Var> = params.iter().map(|p| Var::from_tensor(p).unwrap()).collect();
        let ts: Vec<Tensor> = vars.iter().map(|v| v.as_tensor().clone()).collect();
        let (s, q) = (batch(6, 16, 24, &mut rng), batch(6, 16, 24, &mut rng));
        let (obj, _) = l.task_objective(&ts, &s, &q).unwrap();
        let store = obj.backward().unwrap();
        for ((name, _), t) in l.policy.params.iter().zip(&ts) {
            let g = store.get(t).unwrap_or_else(|| panic!("no gradient for {name}"));
            let norm = g.sqr().unwrap().sum_all().unwrap().to_scalar::<f64>().unwrap();
            assert!(norm > 0.0 && norm.is_finite(), "{name}: |g|² = {norm}");
        }
    }

    #[test]
    fn clipping_scales_a_large_gradient_to_the_bound_and_leaves_a_small_one() {
        let g = |v: &[f64]| Tensor::new(v, &Device::Cpu).unwrap();
        let (clipped, norm) = clip_global_norm(vec![g(&[3.0]), g(&[0.0, 4.0])], 1.0).unwrap();
        assert!((norm - 5.0).abs() < 1e-12, "{norm}");
        let flat: Vec<f64> = clipped.iter().flat_map(|t| t.to_vec1::<f64>().unwrap()).collect();
        for (x, e) in flat.iter().zip([0.6, 0.0, 0.8]) {
            assert!((x - e).abs() < 1e-12, "{flat:?}");
        }
        let (kept, _) = clip_global_norm(vec![g(&[0.3, 0.4])], 1.0).unwrap();
        assert_eq!(kept[0].to_vec1::<f64>().unwrap(), vec![0.3, 0.4]);
        let (off, _) = clip_global_norm(vec![g(&[30.0, 40.0])], 0.0).unwrap();
        assert_eq!(off[0].to_vec1::<f64>().unwrap(), vec![30.0, 40.0]);
    }

    /// With clipping, one inner step moves the parameters by at most
    /// `inner_lr · max_grad_norm`; without, by `inner_lr · ‖∇‖`.
    #[test]
    fn clipping_bounds_the_adaptation_step() {
        let cfg = TrainConfig { inner_lr: 0.01, ..tiny(Activation::Relu) };
        let mut rng = SplitMix64::new(11);
        let s = batch(6, 16, 24, &mut rng);
        let step = |max: f64| -> f64 {
            let cfg = TrainConfig { max_grad_norm: max, ..cfg.clone() };
            let l = learner(&cfg, 24, 16);
            let params = l.policy.init(2, DType::F64, &Device::Cpu).unwrap();
            let vars: Vec<Var> = params.iter().map(|p| Var::from_tensor(p).unwrap()).collect();
            let ts: Vec<Tensor> = vars.iter().map(|v| v.as_tensor().clone()).collect();
            let (adapted, _) = l.adapt(&ts, &s).unwrap();
            let d: Vec<Tensor> = adapted.iter().zip(&ts).map(|(a, p)| (a - p).unwrap()).collect();
            clip_global_norm(d, 0.0).unwrap().1
        };
        let free = step(0.0);
        let bound = 0.01 * 1e-3;
        assert!(free > 10.0 * bound, "the unclipped step {free} is too small for the check");
        let clipped = step(1e-3);
        assert!((clipped - bound).abs() <= 1e-9 * bound, "clipped step {clipped}, bound {bound}");
    }

    /// The second-order meta-gradient matches central finite differences of the
    /// meta-objective L_query(θ − α∇L_support(θ)) on a small smooth network (f64).
    #[test]
    fn second_order_meta_gradient_matches_finite_differences() {
        with_second_order_grads(|| {
            let mut cfg = tiny(Activation::Tanh);
            cfg.inner_lr = 0.3;
            cfg.inner_steps = 1;
            cfg.first_order = false;
            // The clipping scale is a constant in the graph; the check is of the unclipped gradient.
            cfg.max_grad_norm = 0.0;
            let l = learner(&cfg, 12, 10);
            let mut rng = SplitMix64::new(9);
            let params = l.policy.init(3, DType::F64, &Device::Cpu).unwrap();
            let (s, q) = (batch(4, 10, 12, &mut rng), batch(4, 10, 12, &mut rng));
            let objective = |p: &[Tensor], first_order: bool| -> (f64, Vec<Tensor>) {
                let mut l2 = l.clone();
                l2.first_order = first_order;
                let vars: Vec<Var> = p.iter().map(|t| Var::from_tensor(t).unwrap()).collect();
                let ts: Vec<Tensor> = vars.iter().map(|v| v.as_tensor().clone()).collect();
                let (obj, _) = l2.task_objective(&ts, &s, &q).unwrap();
                let g = grads(&obj, &ts).unwrap();
                (obj.to_scalar::<f64>().unwrap(), g)
            };
            let (_, second) = objective(&params, false);
            let (_, first) = objective(&params, true);
            let eps = 1e-5;
            let mut gap_second = 0f64;
            let mut gap_first = 0f64;
            let mut scale = 0f64;
            for (i, (name, shape)) in l.policy.params.iter().enumerate() {
                let n: usize = shape.iter().product();
                for k in [0, n / 2, n - 1] {
                    let at = |d: f64| -> f64 {
                        let mut p = params.clone();
                        let mut v: Vec<f64> = p[i].flatten_all().unwrap().to_vec1().unwrap();
                        v[k] += d;
                        p[i] = Tensor::from_vec(v, shape.as_slice(), &Device::Cpu).unwrap();
                        objective(&p, true).0
                    };
                    let fd = (at(eps) - at(-eps)) / (2.0 * eps);
                    let g2: f64 = second[i].flatten_all().unwrap().to_vec1::<f64>().unwrap()[k];
                    let g1: f64 = first[i].flatten_all().unwrap().to_vec1::<f64>().unwrap()[k];
                    assert!(
                        (fd - g2).abs() <= 1e-5 * (1.0 + fd.abs()),
                        "{name}[{k}]: finite difference {fd}, second order {g2}"
                    );
                    gap_second = gap_second.max((fd - g2).abs());
                    gap_first = gap_first.max((fd - g1).abs());
                    scale = scale.max(fd.abs());
                }
            }
            // The check can tell the two apart: first order misses the Hessian term.
            assert!(
                gap_first > 100.0 * gap_second && gap_first > 1e-4 * scale,
                "first {gap_first}, second {gap_second}"
            );
        });
    }
}
