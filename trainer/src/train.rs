//! The training run: checks, the epoch loop, metrics, plot, and resuming
//! (the checkpoint files themselves are [`crate::checkpoint`]'s).
//!
//! An epoch is one pass over the train tasks in a seeded random order, cut into
//! meta-batches of `meta_batch` tasks (the last one may be smaller); each
//! meta-batch is one meta-step (one Adam update). Every random choice of epoch
//! `e` comes from a stream derived from `(seed, e)`, and the validation sample
//! from `(seed)` alone (the same frames every epoch, so its curve is
//! comparable), so a resumed run continues exactly as an uninterrupted one.

use std::collections::HashMap;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context, Result};
use bricklay_schema::{DesignClass, Split};
use candle_core::{DType, Device, Tensor, Var};
use indicatif::{ProgressBar, ProgressStyle};

use crate::config::{ConfigError, Mode, TaskSampling, TrainConfig};
use crate::data::{NormalisedOver, TaskData, TrainingData};
use crate::fk::TensorFk;
use crate::loss::Loss;
use crate::maml::{meta_step, with_second_order_grads, Adam, Learner, TaskLosses};
use crate::model::Policy;
use crate::run::{first_non_finite, AdamState, Checkpoint, CheckpointMeta, EpochMetrics, RunDir};
use crate::stop::{Diverged, Interrupted};
use bricklay_schema::files::write_atomic;
use bricklay_schema::splitmix::SplitMix64;

const TAG_EPOCH: u64 = 0xE90C;
const TAG_VAL: u64 = 0x7A1;

/// What to train, from what, into where.
#[derive(Debug, Clone)]
pub struct TrainOptions {
    /// The dataset folder (LeRobot v3.0 layout with `meta/bricklay.json`).
    pub dataset: PathBuf,
    /// The run folder: metrics, plot and checkpoints.
    pub out: PathBuf,
    /// The run's hyper-parameters (validated before anything is trained).
    pub config: TrainConfig,
    /// The training seed: initialisation, task order and frame sampling
    /// derive from it.
    pub seed: u64,
    /// Continue from the last checkpoint in `out`: `config` and `seed` must be
    /// the checkpoint's (only `epochs` may differ, not below the epochs done);
    /// anything else is refused, naming the field and both values.
    pub resume: bool,
    /// Where decoded frames are cached (none: decode every run).
    pub cache_dir: Option<PathBuf>,
    /// Show a progress bar on stderr.
    pub progress: bool,
    /// Train on CUDA device 0 (needs the `cuda` feature; bytes are reproducible on CPU only).
    pub cuda: bool,
}

/// What a run did.
#[derive(Debug, Clone)]
pub struct TrainSummary {
    /// Every epoch's metrics, those of a resumed run's earlier epochs included.
    pub metrics: Vec<EpochMetrics>,
    /// The sidecar (`checkpoint-EEEE.json`) of the last checkpoint this run
    /// wrote; `None` if it wrote none (a resumed run with no epoch left).
    pub last_checkpoint: Option<PathBuf>,
    /// Warnings printed on the way (e.g. a resumed run's dataset content hash
    /// differing from its checkpoint's).
    pub warnings: Vec<String>,
    /// Whether the decoded frames came from the frame cache.
    pub frames_from_cache: bool,
}

fn check_partitions(data: &TrainingData, cfg: &TrainConfig) -> Result<(), ConfigError> {
    if let Some(shard) = data.dataset_meta().ok().and_then(|m| m.shard) {
        return Err(ConfigError::new(
            "--dataset",
            format!("shard {shard} of a sharded run (it holds only its own tasks' episodes)"),
            "a whole dataset: join the shards with `dataset-gen merge` first",
        ));
    }
    if let Some(c) = cfg.holdout_class {
        if data.partition(Split::Test, Some(c)).is_empty() {
            return Err(ConfigError::new(
                "holdout_class",
                c.as_str(),
                "a design class with tasks in this dataset (it has none of this one)",
            ));
        }
    }
    let need = cfg.support + cfg.query;
    for split in [Split::Train, Split::Val] {
        let tasks = data.partition(split, cfg.holdout_class);
        if tasks.is_empty() {
            return Err(ConfigError::new(
                format!("dataset {split} partition ({})", cfg.protocol()),
                "0 tasks",
                "at least 1 task",
            ));
        }
        for t in tasks {
            if t.episodes.is_empty() {
                return Err(ConfigError::new(
                    format!("dataset {split} task {}", t.task_index),
                    "0 trajectories",
                    format!("at least support + query = {need}"),
                ));
            }
            if t.episodes.len() < need {
                return Err(ConfigError::new(
                    "support + query",
                    format!("{} + {} = {need}", cfg.support, cfg.query),
                    format!("at most {} (the trajectories of {split} task {})", t.episodes.len(), t.task_index),
                ));
            }
        }
    }
    Ok(())
}

/// The run folder is never written inside a dataset (nor is the frame cache:
/// [`TrainingData::load`] refuses that).
fn refuse_outputs_in_datasets(opts: &TrainOptions) -> Result<()> {
    Ok(bricklay_schema::files::refuse_inside_dataset(&opts.out, "the run folder (--out)")?)
}

/// The order in which an epoch visits the train tasks (indices into `tasks`;
/// consecutive runs of `meta_batch` are the meta-batches), see [`TaskSampling`].
///
/// Class-balanced, with `meta_batch` at least the number of classes present:
/// each meta-batch takes one task of every class that has tasks left (the
/// classes in a random order), then fills its other places from the classes
/// with the most tasks left (ties broken at random), so that classes run out
/// together and every full meta-batch holds every class as long as the
/// classes' sizes allow it (always, when the largest class has at most
/// `meta_batch − classes + 1` times as many meta-batches' worth as the smallest
/// has left; e.g. 15/15/14/14/14 tasks in batches of 7). With fewer places
/// than classes, the classes are dealt in turn across meta-batches.
pub fn epoch_order(tasks: &[&TaskData], sampling: TaskSampling, meta_batch: usize, rng: &mut SplitMix64) -> Vec<usize> {
    let mut order: Vec<usize> = (0..tasks.len()).collect();
    match sampling {
        TaskSampling::Shuffled => rng.shuffle(&mut order),
        TaskSampling::ClassBalanced => {
            let mut classes: Vec<Vec<usize>> = DesignClass::ALL
                .iter()
                .map(|&c| (0..tasks.len()).filter(|&k| tasks[k].design_class == c).collect::<Vec<_>>())
                .filter(|v| !v.is_empty())
                .collect();
            for v in &mut classes {
                rng.shuffle(v);
                v.reverse(); // dealt from the end
            }
            order.clear();
            let left = |classes: &[Vec<usize>]| -> Vec<usize> {
                (0..classes.len()).filter(|&c| !classes[c].is_empty()).collect()
            };
            if meta_batch < classes.len() {
                while classes.iter().any(|v| !v.is_empty()) {
                    let mut round = left(&classes);
                    rng.shuffle(&mut round);
                    order.extend(round.into_iter().filter_map(|c| classes[c].pop()));
                }
                return order;
            }
            while classes.iter().any(|v| !v.is_empty()) {
                let mut round = left(&classes);
                rng.shuffle(&mut round);
                let mut placed = 0;
                for c in round {
                    order.extend(classes[c].pop());
                    placed += 1;
                }
                while placed < meta_batch {
                    let most = classes.iter().map(Vec::len).max().unwrap_or(0);
                    if most == 0 {
                        break;
                    }
                    let largest: Vec<usize> = (0..classes.len()).filter(|&c| classes[c].len() == most).collect();
                    let c = largest[rng.below(largest.len())];
                    order.extend(classes[c].pop());
                    placed += 1;
                }
            }
        }
    }
    order
}

fn write_metrics(run: &Path, rows: &[EpochMetrics]) -> Result<()> {
    let mut s =
        String::from("epoch,meta_loss,support_loss,query_loss,val_query_loss,seconds_per_meta_step,meta_grad_norm,val_query_loss_unadapted\n");
    for r in rows {
        s.push_str(&format!(
            "{},{},{},{},{},{:.6},{},{}\n",
            r.epoch,
            r.meta_loss,
            r.support_loss,
            r.query_loss,
            r.val_query_loss,
            r.seconds_per_step,
            r.meta_grad_norm,
            r.val_query_loss_unadapted
        ));
    }
    Ok(write_atomic(&run.join("metrics.csv"), s)?)
}

fn read_metric_times(run: &Path) -> HashMap<usize, f64> {
    let text = std::fs::read_to_string(run.join("metrics.csv")).unwrap_or_default();
    text.lines()
        .skip(1)
        .filter_map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            Some((f.first()?.parse().ok()?, f.get(5)?.parse().ok()?))
        })
        .collect()
}

/// The state of a run between epochs.
struct State {
    vars: Vec<Var>,
    adam: Adam,
    metrics: Vec<EpochMetrics>,
    epoch: usize,
}

fn mean(v: &[f32]) -> f32 {
    if v.is_empty() {
        f32::NAN
    } else {
        (v.iter().map(|&x| x as f64).sum::<f64>() / v.len() as f64) as f32
    }
}

/// The config, seed and checkpoint a run starts from: `opts.config` and
/// `opts.seed`, which with `resume` must be the last checkpoint's (`epochs`
/// aside, see [`check_resume`]). The config is validated.
fn resolve(opts: &TrainOptions) -> Result<(TrainConfig, u64, Option<Checkpoint>)> {
    let mut cfg = opts.config.clone();
    let mut seed = opts.seed;
    let run = RunDir::new(&opts.out);
    let resume_from = if opts.resume {
        let epoch = run.latest().with_context(|| format!("--resume: no checkpoint in {}", opts.out.display()))?;
        let checkpoint = run.open(epoch)?;
        checkpoint.check_inputs(None).context("--resume")?;
        let meta = &checkpoint.meta;
        check_resume(&opts.config, opts.seed, meta, &opts.out)?;
        let epochs = cfg.epochs;
        cfg = meta.config.clone();
        cfg.epochs = epochs;
        seed = meta.seed;
        Some(checkpoint)
    } else {
        if run.latest().is_some() {
            bail!(
                "{} already holds checkpoints: pass --resume to continue, or choose another --out",
                opts.out.display()
            );
        }
        None
    };
    cfg.validate()?;
    Ok((cfg, seed, resume_from))
}

/// Check that a resumed run asks for what its checkpoint can continue: the
/// same seed and the same config but for `epochs`, which may not be fewer than
/// the epochs done. The first difference is named, with both values.
pub fn check_resume(cfg: &TrainConfig, seed: u64, meta: &CheckpointMeta, run: &Path) -> Result<()> {
    let at = format!("--resume: checkpoint {} in {}", meta.epoch, run.display());
    if seed != meta.seed {
        bail!(
            "{at} was trained with seed {}, not {seed} (a resumed run keeps its seed: leave out --seed, or pass \
             --seed {})",
            meta.seed,
            meta.seed
        );
    }
    if cfg.epochs < meta.epoch {
        return Err(ConfigError::new(
            "epochs",
            cfg.epochs,
            format!("at least {} (the epochs {at} has done)", meta.epoch),
        )
        .into());
    }
    let ours = serde_json::to_value(TrainConfig { epochs: meta.config.epochs, ..cfg.clone() })?;
    let theirs = serde_json::to_value(&meta.config)?;
    if let Some((field, was, now)) = json_difference(&theirs, &ours, "") {
        bail!(
            "{at} was trained with `{field}` = {was}, this config has {now} (a resumed run keeps its config: \
             leave out --config, change only epochs, or start a new run in another --out)"
        );
    }
    Ok(())
}

/// The first field (dotted path) where two JSON values differ, and its values.
fn json_difference(a: &serde_json::Value, b: &serde_json::Value, at: &str) -> Option<(String, String, String)> {
    use serde_json::Value;
    let key = |k: &str| if at.is_empty() { k.to_string() } else { format!("{at}.{k}") };
    match (a, b) {
        (Value::Object(x), Value::Object(y)) => x
            .iter()
            .find_map(|(k, va)| match y.get(k) {
                Some(vb) => json_difference(va, vb, &key(k)),
                None => Some((key(k), va.to_string(), "none".into())),
            })
            .or_else(|| {
                y.iter().find(|(k, _)| !x.contains_key(*k)).map(|(k, v)| (key(k), "none".into(), v.to_string()))
            }),
        _ => (a != b).then(|| (at.to_string(), a.to_string(), b.to_string())),
    }
}

/// Check a valid config against a loaded dataset (every partition it trains or
/// validates on has tasks with enough trajectories; the images are large enough
/// for the policy) and build the policy.
pub fn check_data(data: &TrainingData, cfg: &TrainConfig) -> Result<Policy, ConfigError> {
    check_partitions(data, cfg)?;
    Policy::new(&cfg.policy, data.width, data.height).map_err(|e| {
        ConfigError::new(
            "image_downscale",
            cfg.image_downscale,
            format!("a factor that leaves a large enough image: {e}"),
        )
    })
}

/// Train (or resume) a run. Every check of the inputs happens before the first step.
pub fn train(opts: &TrainOptions) -> Result<TrainSummary> {
    crate::runtime::prepare();
    refuse_outputs_in_datasets(opts)?;
    let (cfg, seed, resume_from) = resolve(opts)?;
    let data = TrainingData::load_for(&opts.dataset, &cfg, opts.cache_dir.as_deref())?;
    train_loaded(opts, cfg, seed, resume_from, &data)
}

/// [`train`] on a dataset already in memory, loaded with the run's
/// `image_downscale` and normaliser ([`TrainingData::load_for`]; `opts.dataset`
/// and `opts.cache_dir` are not read): several
/// runs from one load, e.g. the trials of a hyper-parameter search.
pub fn train_with_data(opts: &TrainOptions, data: &TrainingData) -> Result<TrainSummary> {
    crate::runtime::prepare();
    refuse_outputs_in_datasets(opts)?;
    let (cfg, seed, resume_from) = resolve(opts)?;
    if data.downscale != cfg.image_downscale {
        return Err(ConfigError::new(
            "image_downscale",
            cfg.image_downscale,
            format!("{} (the factor the dataset in memory was loaded with)", data.downscale),
        )
        .into());
    }
    if data.normalised_over != NormalisedOver::of(&cfg) {
        return Err(ConfigError::new(
            "normaliser_stats",
            format!("{} ({})", cfg.normaliser_stats.as_str(), cfg.protocol()),
            format!("the statistics the dataset in memory was normalised with ({:?})", data.normalised_over),
        )
        .into());
    }
    train_loaded(opts, cfg, seed, resume_from, data)
}

fn train_loaded(
    opts: &TrainOptions,
    cfg: TrainConfig,
    seed: u64,
    resume_from: Option<Checkpoint>,
    data: &TrainingData,
) -> Result<TrainSummary> {
    let mut warnings = Vec::new();
    let policy = check_data(data, &cfg)?;
    if let Some(Checkpoint { meta, .. }) = &resume_from {
        if meta.dataset_content_hash != data.content_hash {
            let w = format!(
                "warning: the dataset's content hash {} differs from the checkpoint's {} (resuming anyway)",
                data.content_hash, meta.dataset_content_hash
            );
            eprintln!("{w}");
            warnings.push(w);
        }
    }
    std::fs::create_dir_all(&opts.out).with_context(|| format!("creating {}", opts.out.display()))?;
    let run = || run_epochs(opts, &cfg, seed, data, policy.clone(), resume_from.as_ref(), warnings.clone());
    if cfg.first_order || cfg.mode != Mode::Maml {
        run()
    } else {
        with_second_order_grads(run)
    }
}

/// Mean validation query loss after adaptation: `learner`'s inner loop adapts
/// `params` on each validation task's support set (not in `multitask-bc` mode)
/// and `loss` scores the adapted policy on the task's query set. The frames come
/// from a stream derived from `seed` alone, so every epoch of a run — and every
/// run with the same seed, `support`, `query` and `frames_per_trajectory` — is
/// scored on the same frames. `params` need not be variables (e.g. loaded from
/// a checkpoint): the inner loop differentiates with respect to variables made
/// from them.
pub fn validation_loss(
    data: &TrainingData,
    cfg: &TrainConfig,
    seed: u64,
    learner: &Learner,
    loss: &Loss,
    params: &[Tensor],
    device: &Device,
) -> Result<f32> {
    Ok(validation_losses(data, cfg, seed, learner, loss, params, device, false)?.0)
}

/// [`validation_loss`] after adaptation and, with `unadapted`, the same query
/// sets' loss at `params` themselves (NaN without): what the inner loop changes.
#[allow(clippy::too_many_arguments)]
fn validation_losses(
    data: &TrainingData,
    cfg: &TrainConfig,
    seed: u64,
    learner: &Learner,
    loss: &Loss,
    params: &[Tensor],
    device: &Device,
    unadapted: bool,
) -> Result<(f32, f32)> {
    // Gradients flow only from variables; a tensor that is one already is shared, not copied.
    let vars = params.iter().map(Var::from_tensor).collect::<candle_core::Result<Vec<_>>>()?;
    let params: Vec<Tensor> = vars.iter().map(|v| v.as_tensor().clone()).collect();
    let mut vrng = SplitMix64::derive(seed, &[TAG_VAL]);
    let (mut val, mut before) = (Vec::new(), Vec::new());
    for t in data.partition(Split::Val, cfg.holdout_class) {
        let (s, q) = data.sample_task(t, cfg.support, cfg.query, cfg.frames_per_trajectory, &mut vrng);
        let (sb, qb) = (data.batch(&s, DType::F32, device)?, data.batch(&q, DType::F32, device)?);
        let score = |p: &[Tensor]| -> Result<f32> {
            let pred = learner.policy.forward(p, &qb.images, &qb.low_dim)?;
            Ok(loss.parts(&pred, &qb)?.total.to_scalar::<f32>()?)
        };
        // A contextual policy has no "before": without its shots it has no input.
        let at_init = match cfg.mode {
            Mode::Maml if unadapted => Some(score(&params)?),
            Mode::MultitaskBc => Some(score(&params)?),
            _ => None,
        };
        let after = match cfg.mode {
            Mode::Maml => score(&learner.adapt(&params, &sb)?.0)?,
            Mode::MultitaskBc => at_init.expect("scored above"),
            Mode::Contextual => score(&learner.policy.with_context(&params, &sb.low_dim, &sb.action_norm)?)?,
        };
        val.push(after);
        before.push(at_init.unwrap_or(f32::NAN));
    }
    Ok((mean(&val), if unadapted { mean(&before) } else { f32::NAN }))
}

fn run_epochs(
    opts: &TrainOptions,
    cfg: &TrainConfig,
    seed: u64,
    data: &TrainingData,
    policy: Policy,
    resume_from: Option<&Checkpoint>,
    warnings: Vec<String>,
) -> Result<TrainSummary> {
    let device = if opts.cuda { Device::new_cuda(0).context("--cuda")? } else { Device::Cpu };
    let loss = Loss::new(cfg, TensorFk::new(&data.robot), &data.norm.action);
    let learner = Learner::new(policy.clone(), loss, cfg);
    let mut state = State::start(&policy, cfg, seed, &device, resume_from, &opts.out)?;
    let train_tasks = data.partition(Split::Train, cfg.holdout_class);
    // The meta-batches that really run: a meta_batch above the train tasks takes them all.
    let meta_batch_used = cfg.meta_batch.min(train_tasks.len());
    if meta_batch_used < cfg.meta_batch && opts.progress {
        eprintln!(
            "warning: `meta_batch` = {} exceeds the {} train tasks of this dataset: every meta-step uses all \
             {meta_batch_used} (recorded as `meta_batch_used` in each checkpoint)",
            cfg.meta_batch,
            train_tasks.len(),
        );
    }
    let run = Epochs {
        opts,
        cfg,
        seed,
        data,
        policy: &policy,
        learner: &learner,
        device: &device,
        dir: RunDir::new(&opts.out),
        steps_per_epoch: train_tasks.len().div_ceil(cfg.meta_batch),
        train_tasks,
        meta_batch_used,
    };
    let remaining = cfg.epochs.saturating_sub(state.epoch);
    let bar =
        if opts.progress { ProgressBar::new((remaining * run.steps_per_epoch) as u64) } else { ProgressBar::hidden() };
    bar.set_style(
        ProgressStyle::with_template("{elapsed_precise} [{bar:30}] {pos}/{len} meta-steps {msg}")
            .expect("a valid template")
            .progress_chars("=> "),
    );
    let mut last = None;
    while state.epoch < cfg.epochs {
        let row = run.epoch(&mut state, &bar).inspect_err(|_| bar.finish_and_clear())?;
        state.metrics.push(row);
        state.epoch = row.epoch;
        bar.set_message(format!("epoch {}: meta {:.4} val {:.4}", row.epoch, row.meta_loss, row.val_query_loss));
        last = Some(run.save(&state)?);
    }
    bar.finish_and_clear();
    if opts.progress {
        let _ = std::io::stderr().flush();
    }
    Ok(TrainSummary { metrics: state.metrics, last_checkpoint: last, warnings, frames_from_cache: data.from_cache })
}

impl State {
    /// A fresh run's state (the policy initialised from `seed`), or the state
    /// of the checkpoint resumed from (its epoch times from `out/metrics.csv`).
    fn start(
        policy: &Policy,
        cfg: &TrainConfig,
        seed: u64,
        device: &Device,
        resume_from: Option<&Checkpoint>,
        out: &Path,
    ) -> Result<Self> {
        let Some(checkpoint) = resume_from else {
            let vars = policy
                .init(seed, DType::F32, device)?
                .iter()
                .map(Var::from_tensor)
                .collect::<candle_core::Result<Vec<_>>>()?;
            let adam = Adam::new(cfg.outer_lr, &vars)?;
            return Ok(State { vars, adam, metrics: Vec::new(), epoch: 0 });
        };
        let meta = &checkpoint.meta;
        let loaded = checkpoint.load(policy, device)?;
        let vars = loaded.policy.iter().map(Var::from_tensor).collect::<candle_core::Result<Vec<_>>>()?;
        let mut adam = Adam::new(cfg.outer_lr, &vars)?;
        adam.m = loaded.adam_m;
        adam.v = loaded.adam_v;
        adam.step = meta.optimiser.step;
        let times = read_metric_times(out);
        let metrics = meta
            .metrics
            .iter()
            .map(|m| EpochMetrics { seconds_per_step: times.get(&m.epoch).copied().unwrap_or(f64::NAN), ..*m })
            .collect();
        Ok(State { vars, adam, metrics, epoch: meta.epoch })
    }
}

/// What every epoch of a run shares.
struct Epochs<'a> {
    opts: &'a TrainOptions,
    cfg: &'a TrainConfig,
    seed: u64,
    data: &'a TrainingData,
    policy: &'a Policy,
    learner: &'a Learner,
    device: &'a Device,
    dir: RunDir,
    train_tasks: Vec<&'a TaskData>,
    steps_per_epoch: usize,
    meta_batch_used: usize,
}

impl Epochs<'_> {
    /// The next epoch's meta-steps and validation; its metrics row. A loss or
    /// weight that is not finite ends the run ([`Diverged`]), so does a stop
    /// request ([`Interrupted`]), naming the last checkpoint kept.
    fn epoch(&self, state: &mut State, bar: &ProgressBar) -> Result<EpochMetrics> {
        let (cfg, data) = (self.cfg, self.data);
        let epoch = state.epoch + 1;
        let mut rng = SplitMix64::derive(self.seed, &[TAG_EPOCH, epoch as u64]);
        let order = epoch_order(&self.train_tasks, cfg.task_sampling, cfg.meta_batch, &mut rng);
        let mut step_losses: Vec<TaskLosses> = Vec::new();
        let mut meta_losses = Vec::new();
        let mut grad_norms = Vec::new();
        let started = Instant::now();
        let last_kept = (state.epoch > 0).then(|| self.dir.files(state.epoch).1);
        for chunk in order.chunks(cfg.meta_batch) {
            let tasks: Vec<&TaskData> = chunk.iter().map(|&k| self.train_tasks[k]).collect();
            let (losses, norm) =
                meta_step(self.learner, cfg, data, &tasks, &mut state.vars, &mut state.adam, &mut rng, self.device)?;
            grad_norms.push(norm as f32);
            meta_losses.push(mean(&losses.iter().map(|l| l.meta).collect::<Vec<_>>()));
            step_losses.extend(losses);
            bar.inc(1);
            let loss = meta_losses[meta_losses.len() - 1];
            if !loss.is_finite() {
                let what = format!("the meta loss of meta-step {} is {loss}", meta_losses.len());
                return Err(Diverged { epoch, what, last_checkpoint: last_kept }.into());
            }
            if crate::stop::requested() {
                return Err(Interrupted { epoch, last_checkpoint: last_kept }.into());
            }
        }
        let seconds_per_step = started.elapsed().as_secs_f64() / self.steps_per_epoch as f64;
        // Validation: adapt on each validation task's support set, score its query set.
        let params: Vec<Tensor> = state.vars.iter().map(|v| v.as_tensor().clone()).collect();
        let (val_query_loss, val_query_loss_unadapted) =
            validation_losses(data, cfg, self.seed, self.learner, &self.learner.loss, &params, self.device, true)?;
        let mut what = (!val_query_loss.is_finite()).then(|| format!("the validation loss is {val_query_loss}"));
        for (p, (name, _)) in params.iter().zip(&self.policy.params) {
            if let (None, Some(v)) = (&what, first_non_finite(p)?) {
                what = Some(format!("weight `{name}` is {v}"));
            }
        }
        if let Some(what) = what {
            return Err(Diverged { epoch, what, last_checkpoint: last_kept }.into());
        }
        Ok(EpochMetrics {
            epoch,
            meta_loss: mean(&meta_losses),
            support_loss: mean(&step_losses.iter().map(|l| l.support).collect::<Vec<_>>()),
            query_loss: mean(&step_losses.iter().map(|l| l.query).collect::<Vec<_>>()),
            val_query_loss,
            val_query_loss_unadapted,
            meta_grad_norm: mean(&grad_norms),
            seconds_per_step,
        })
    }

    /// The sidecar of the checkpoint of `state`.
    fn sidecar(&self, state: &State) -> CheckpointMeta {
        let data = self.data;
        CheckpointMeta {
            format: "bricklay-trainer checkpoint".into(),
            format_version: 1,
            trainer_version: env!("CARGO_PKG_VERSION").into(),
            epoch: state.epoch,
            seed: self.seed,
            threads: candle_core::utils::get_num_threads(),
            config: self.cfg.clone(),
            dataset_content_hash: data.content_hash.clone(),
            dataset_version: data.dataset_version.clone(),
            dataset_schema_version: data.schema_version,
            low_dim: crate::inputs::LOW_DIM,
            input_scaling: crate::inputs::INPUT_SCALING,
            image_width: data.width,
            image_height: data.height,
            parameters: self.policy.num_parameters(),
            meta_batch_used: Some(self.meta_batch_used),
            optimiser: AdamState::of(&state.adam),
            metrics: state.metrics.clone(),
            // Both set by `save`.
            tensors: String::new(),
            tensors_sha256: None,
        }
    }

    /// Write the checkpoint of `state`, `metrics.csv` and `loss.png`; the sidecar's path.
    fn save(&self, state: &State) -> Result<PathBuf> {
        let out = &self.opts.out;
        let sidecar = self.dir.save(state.epoch, self.policy, &state.vars, &state.adam, &self.sidecar(state))?;
        write_metrics(out, &state.metrics)?;
        let col = |f: fn(&EpochMetrics) -> f32| state.metrics.iter().map(f).collect::<Vec<f32>>();
        bricklay_eval_report::plot::loss_plot(
            &out.join("loss.png"),
            &col(|m| m.meta_loss),
            &col(|m| m.val_query_loss),
            &col(|m| m.support_loss),
            &col(|m| m.query_loss),
        )
        .with_context(|| format!("writing {}", out.join("loss.png").display()))?;
        Ok(sidecar)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tasks_of(classes: &[DesignClass]) -> Vec<TaskData> {
        classes
            .iter()
            .enumerate()
            .map(|(k, &design_class)| TaskData {
                task_index: k as u64,
                split: Split::Train,
                design_class,
                params: [0.0; 8],
                episodes: vec![],
            })
            .collect()
    }

    /// Class-balanced: every task once per epoch, and every full meta-batch
    /// holds every class (tested on the batches themselves, for the paper's
    /// meta-batch of 7 and the main job's 72 train tasks, and for the Table 1
    /// range 5–8); shuffled: one shuffle of all tasks.
    #[test]
    fn class_balanced_meta_batches_hold_every_class() {
        // Listed class by class, as a stratified split need not list them.
        for (sizes, batch) in
            [([15, 15, 14, 14, 14], 7), ([61, 61, 61, 61, 60], 7), ([6; 5], 5), ([13, 12, 12, 12, 12], 8)]
        {
            let classes: Vec<DesignClass> =
                DesignClass::ALL.iter().zip(sizes).flat_map(|(&c, n)| std::iter::repeat_n(c, n)).collect();
            let n = classes.len();
            let tasks = tasks_of(&classes);
            let refs: Vec<&TaskData> = tasks.iter().collect();
            for seed in 0..20 {
                let mut rng = SplitMix64::derive(seed, &[1]);
                let order = epoch_order(&refs, TaskSampling::ClassBalanced, batch, &mut rng);
                let mut sorted = order.clone();
                sorted.sort_unstable();
                assert_eq!(sorted, (0..n).collect::<Vec<_>>(), "every task once");
                for b in order.chunks(batch).filter(|b| b.len() == batch) {
                    let mut c: Vec<DesignClass> = b.iter().map(|&k| tasks[k].design_class).collect();
                    c.sort();
                    c.dedup();
                    assert_eq!(c, DesignClass::ALL.to_vec(), "{sizes:?} / {batch}, seed {seed}: {b:?}");
                }
                let mut rng = SplitMix64::derive(seed, &[1]);
                let mut shuffled: Vec<usize> = (0..n).collect();
                SplitMix64::derive(seed, &[1]).shuffle(&mut shuffled);
                assert_eq!(epoch_order(&refs, TaskSampling::Shuffled, batch, &mut rng), shuffled);
            }
        }
        // Fewer places than classes: the classes in turn across meta-batches.
        let classes: Vec<DesignClass> = DesignClass::ALL.iter().flat_map(|&c| [c; 6]).collect();
        let tasks = tasks_of(&classes);
        let refs: Vec<&TaskData> = tasks.iter().collect();
        let order = epoch_order(&refs, TaskSampling::ClassBalanced, 3, &mut SplitMix64::new(9));
        for round in order.chunks(5) {
            let mut c: Vec<DesignClass> = round.iter().map(|&k| tasks[k].design_class).collect();
            c.sort();
            assert_eq!(c, DesignClass::ALL.to_vec(), "{order:?}");
        }
        // Uneven classes: the smaller ones run out and the rest go on.
        let tasks = tasks_of(&[DesignClass::Wave, DesignClass::Wave, DesignClass::Wave, DesignClass::Straight]);
        let refs: Vec<&TaskData> = tasks.iter().collect();
        let order = epoch_order(&refs, TaskSampling::ClassBalanced, 7, &mut SplitMix64::new(4));
        assert_eq!(order.len(), 4);
        assert!(order[..2].contains(&3), "{order:?}: the straight task is in the first meta-batch's first places");
    }

    /// Training refuses, naming split, task and counts, a partition without
    /// tasks, a task without trajectories and one with fewer than support +
    /// query (instead of sampling from nothing).
    #[test]
    fn partitions_without_tasks_or_trajectories_are_refused() {
        let cfg = TrainConfig { support: 2, query: 1, ..TrainConfig::default() };
        let mut data = crate::bench::synthetic_data(&cfg, 0);
        assert!(data.tasks.len() >= 2 && data.tasks.iter().all(|t| t.split == Split::Train && t.episodes.len() == 3));
        let refused = |data: &TrainingData| {
            let e = check_partitions(data, &cfg).unwrap_err();
            (e.field, e.value, e.allowed)
        };
        // The synthetic tasks are all in the train split: no validation task.
        let (field, value, allowed) = refused(&data);
        assert_eq!(field, format!("dataset {} partition ({})", Split::Val, cfg.protocol()));
        assert_eq!((value.as_str(), allowed.as_str()), ("0 tasks", "at least 1 task"));
        data.tasks[1].split = Split::Val;
        check_partitions(&data, &cfg).unwrap();
        // A held-out class the dataset has no task of.
        let absent = DesignClass::ALL.into_iter().find(|c| data.tasks.iter().all(|t| t.design_class != *c)).unwrap();
        let held = TrainConfig { holdout_class: Some(absent), ..cfg.clone() };
        let e = check_partitions(&data, &held).unwrap_err();
        assert_eq!((e.field.as_str(), e.value.as_str()), ("holdout_class", absent.as_str()));
        let first = data.tasks[0].task_index;
        data.tasks[0].episodes.clear();
        assert_eq!(
            refused(&data),
            (
                format!("dataset {} task {first}", Split::Train),
                "0 trajectories".into(),
                "at least support + query = 3".into()
            )
        );
        data.tasks[0].episodes = vec![0, 1];
        let (field, value, allowed) = refused(&data);
        assert_eq!((field.as_str(), value.as_str()), ("support + query", "2 + 1 = 3"));
        assert_eq!(allowed, format!("at most 2 (the trajectories of {} task {first})", Split::Train));
    }

    /// A diverged epoch's NaN losses are written as null and read back as NaN
    /// (serde_json refuses to read null into an f32 by itself); finite values
    /// round-trip exactly.
    #[test]
    fn non_finite_metrics_round_trip_through_json() {
        let m = EpochMetrics {
            epoch: 49,
            meta_loss: f32::NAN,
            support_loss: 0.4375,
            query_loss: f32::INFINITY,
            val_query_loss: 1.5,
            val_query_loss_unadapted: f32::NAN,
            meta_grad_norm: f32::NAN,
            seconds_per_step: 0.0,
        };
        let text = serde_json::to_string(&m).unwrap();
        assert!(text.contains("\"meta_loss\":null"), "{text}");
        assert!(serde_json::from_str::<f32>("null").is_err());
        let back: EpochMetrics = serde_json::from_str(&text).unwrap();
        assert_eq!(back.epoch, 49);
        assert!(back.meta_loss.is_nan() && back.query_loss.is_nan() && back.meta_grad_norm.is_nan());
        assert!(back.val_query_loss_unadapted.is_nan());
        // A sidecar written before the field reads it as not recorded.
        let old = text.replace(",\"val_query_loss_unadapted\":null", "");
        assert!(!old.contains("unadapted"), "{old}");
        assert!(serde_json::from_str::<EpochMetrics>(&old).unwrap().val_query_loss_unadapted.is_nan());
        assert_eq!((back.support_loss, back.val_query_loss), (0.4375, 1.5));
    }
}
