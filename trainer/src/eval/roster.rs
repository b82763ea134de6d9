//! The evaluation roster: which policies an evaluation reports, and where each
//! one's controller comes from ([`Source`]).
//!
//! **Adding an evaluation-only baseline** is one entry in [`roster`] and, if
//! its controller is new, one [`Source`] variant with its arm in
//! [`Source::controller`] — this file only.

use anyhow::Result;
use bricklay_eval_report::report::{Adaptation, AdaptationLoss};
use bricklay_schema::kinematics::Joints;
use candle_core::{DType, Device, Tensor};

use super::Loaded;
use crate::config::Mode;
use crate::data::{Pick, TrainingData, CHANNELS};
use crate::inputs::LOW_DIM;
use crate::loss::Loss;
use crate::maml::Learner;
use crate::model::Policy;
use crate::rollout::{Controller, ExpertReplay, StepInputs};

/// Where an evaluated policy's controller comes from.
pub(super) enum Source<'a> {
    /// A trained checkpoint's parameters as they are.
    Trained(&'a Loaded),
    /// A trained checkpoint's parameters adapted on each task's shots with
    /// `inner`'s inner loop (its steps and learning rate; first order: only the
    /// adapted values are needed).
    Adapted {
        /// The checkpoint adapted.
        from: &'a Loaded,
        /// The learner whose inner loop adapts it (the main run's).
        inner: &'a Learner,
    },
    /// A contextual run's parameters with each task's shots as its context
    /// (no gradient step).
    Conditioned(&'a Loaded),
    /// The recorded expert increments replayed.
    Replayed,
}

/// One policy of the roster.
pub(super) struct Entry<'a> {
    /// Its name in the report (`maml`, `meta-init`, …).
    pub name: &'static str,
    /// What it is, in words.
    pub description: String,
    /// Where its controller comes from.
    pub source: Source<'a>,
}

/// The policies reported, in order (module docs of [`super`]): the main run
/// adapted and as trained, the baseline's two if there is one, the expert.
/// `expert_only` keeps the expert alone.
/// `inner` is the inner loop the adapted entries adapt with: the main run's,
/// or the evaluation's `adaptation`, which their descriptions then name.
pub(super) fn roster<'a>(
    main: &'a Loaded,
    baseline: Option<&'a Loaded>,
    inner: &'a Learner,
    adaptation: Option<Adaptation>,
    shots: usize,
    expert_only: bool,
) -> Vec<Entry<'a>> {
    let entry = |name, description: String, source| Entry { name, description, source };
    let with = adaptation.map_or(String::new(), |a| format!(" ({a})"));
    let bc = main.meta.config.mode == Mode::MultitaskBc;
    if main.meta.config.mode == Mode::Contextual {
        let mut out = vec![entry(
            "contextual",
            format!("the run's policy conditioned on the {shots} shots (no gradient step)"),
            Source::Conditioned(main),
        )];
        out.push(entry("expert", "the recorded expert increments replayed".into(), Source::Replayed));
        if expert_only {
            out.retain(|e| matches!(e.source, Source::Replayed));
        }
        return out;
    }
    let mut out = vec![
        entry(
            if bc { "bc-finetuned" } else { "maml" },
            format!("the run's initialisation adapted on {shots} shots{with}"),
            Source::Adapted { from: main, inner },
        ),
        entry(
            if bc { "multitask-bc" } else { "meta-init" },
            "the run's initialisation without adaptation".into(),
            Source::Trained(main),
        ),
    ];
    if let Some(b) = baseline {
        out.push(entry("multitask-bc", "multi-task behaviour cloning, no adaptation".into(), Source::Trained(b)));
        out.push(entry(
            "bc-finetuned",
            match adaptation {
                None => {
                    format!("multi-task behaviour cloning fine-tuned on the {shots} shots with the run's inner loop")
                }
                Some(a) => format!("multi-task behaviour cloning fine-tuned on the {shots} shots ({a})"),
            },
            Source::Adapted { from: b, inner },
        ));
    }
    out.push(entry("expert", "the recorded expert increments replayed".into(), Source::Replayed));
    if expert_only {
        out.retain(|e| matches!(e.source, Source::Replayed));
    }
    out
}

impl Source<'_> {
    /// The controller of one task, whose shots are `support` (episode indices).
    pub(super) fn controller<'b>(
        &'b self,
        data: &'b TrainingData,
        support: &[usize],
        device: &'b Device,
    ) -> Result<Box<dyn Controller + 'b>> {
        let shots = || -> Result<crate::data::Batch> {
            let picks: Vec<Pick> =
                support.iter().flat_map(|&e| (0..data.episodes[e].len).map(move |t| (e, t))).collect();
            Ok(data.batch(&picks, DType::F32, device)?)
        };
        let (from, params) = match self {
            Source::Replayed => return Ok(Box::new(ExpertReplay(data))),
            Source::Trained(from) => (from, from.params.iter().map(|t| t.detach()).collect()),
            Source::Conditioned(from) => {
                let batch = shots()?;
                let p = from.learner.policy.with_context(&from.params, &batch.low_dim, &batch.action_norm)?;
                (from, p.into_iter().map(|t| t.detach()).collect())
            }
            Source::Adapted { from, inner } => {
                let batch = shots()?;
                let mut learner = from.learner.clone();
                learner.inner_steps = inner.inner_steps;
                learner.inner_lr = inner.inner_lr;
                learner.inner_params = inner.inner_params;
                learner.first_order = true;
                (from, learner.adapt(&from.params, &batch)?.0.into_iter().map(|t| t.detach()).collect())
            }
        };
        Ok(Box::new(PolicyController { policy: &from.learner.policy, loss: &from.learner.loss, params, device }))
    }
}

impl Source<'_> {
    /// For an adapted policy, its BC loss on every recorded frame of the
    /// `rollouts` trials at its initialisation and after adapting on
    /// `support` (as its controller adapts); `None` for the others.
    pub(super) fn adaptation_loss(
        &self,
        data: &TrainingData,
        support: &[usize],
        rollouts: &[usize],
        device: &Device,
    ) -> Result<Option<AdaptationLoss>> {
        let Source::Adapted { from, inner } = self else { return Ok(None) };
        let frames = |episodes: &[usize]| -> Result<crate::data::Batch> {
            let picks: Vec<Pick> =
                episodes.iter().flat_map(|&e| (0..data.episodes[e].len).map(move |t| (e, t))).collect();
            Ok(data.batch(&picks, DType::F32, device)?)
        };
        let (shots, held_out) = (frames(support)?, frames(rollouts)?);
        let mut learner = from.learner.clone();
        (learner.inner_steps, learner.inner_lr, learner.inner_params) =
            (inner.inner_steps, inner.inner_lr, inner.inner_params);
        learner.first_order = true;
        let adapted = learner.adapt(&from.params, &shots)?.0;
        let loss = |p: &[Tensor]| -> Result<f64> {
            let pred = learner.policy.forward(p, &held_out.images, &held_out.low_dim)?;
            Ok(learner.loss.bc(&pred, &held_out)?.to_dtype(DType::F64)?.to_scalar::<f64>()?)
        };
        Ok(Some(AdaptationLoss { before: loss(&from.params)?, after: loss(&adapted)? }))
    }
}

/// A policy at fixed parameters as a [`Controller`].
struct PolicyController<'a> {
    policy: &'a Policy,
    loss: &'a Loss,
    params: Vec<Tensor>,
    device: &'a Device,
}

impl Controller for PolicyController<'_> {
    fn increments(&mut self, inputs: &StepInputs) -> Result<Vec<Joints>> {
        let n = inputs.rows.len();
        let (h, w) = (self.policy.height, self.policy.width);
        let images = Tensor::from_slice(inputs.images, (n, CHANNELS, h, w), &Device::Cpu)?.to_device(self.device)?;
        let low = Tensor::from_slice(inputs.low_dim, (n, LOW_DIM), &Device::Cpu)?.to_device(self.device)?;
        let pred = self.policy.forward(&self.params, &images, &low)?;
        let a: Vec<Vec<f32>> = self.loss.increments(&pred)?.to_device(&Device::Cpu)?.to_vec2()?;
        Ok(a.into_iter().map(|r| std::array::from_fn(|j| r[j] as f64)).collect())
    }
}
