//! Evaluation on unseen walls (DESIGN §4): for each task of a partition, adapt
//! on `shots` trials with the run's inner loop, then roll out `rollouts` of the
//! remaining trials open-loop or closed-loop ([`crate::rollout`]) and score them
//! at every tolerance setting of the dataset.
//!
//! Policies reported, each on the same support and rollout trials:
//!
//! * `maml` — the run's meta-learned initialisation adapted on the shots;
//! * `meta-init` — the same initialisation without adaptation;
//! * with a baseline run (multi-task behaviour cloning, `mode = "multitask-bc"`):
//!   `multitask-bc` (as trained) and `bc-finetuned` (fine-tuned on the same
//!   shots with the main run's inner loop: same steps and learning rate);
//! * `expert` — the recorded expert increments replayed, the upper bound (in
//!   open loop it succeeds by construction; in closed loop it checks the world).
//!
//! The roster of policies and where each one's controller comes from is
//! [`roster`]'s; the loop modes (open loop, closed loop, whole walls) are one
//! interface in [`modes`]. This module opens the checkpoints, chooses the
//! tasks and trials, runs every policy of the roster through the mode, and
//! writes the report.
//!
//! The choice of support and rollout trials of a task comes from
//! `(seed, task index)`; nothing else is random, so the same run, dataset and
//! seed (and thread count) give an identical `eval.json`.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use bricklay_schema::meta::Tolerance;
use bricklay_schema::{DesignClass, Split};
use candle_core::{Device, Tensor, Var};
use indicatif::{ProgressBar, ProgressStyle};

use crate::config::{Mode, PolicyInputs};

mod modes;
mod roster;
mod visits;
use crate::data::{TaskData, TrainingData};
use crate::fk::TensorFk;
use crate::loss::Loss;
use crate::maml::Learner;
use crate::model::Policy;
use crate::rollout::{Controller, RolloutResult, StepBudget};
use crate::run::{Checkpoint, CheckpointMeta, RunDir};
use crate::steplog::{LogScope, StepLog, StepLogger};
use crate::strip::FrameRecorder;
use crate::wall::WallRules;
use bricklay_eval_report::interval::task_bootstrap;
use bricklay_schema::files::write_atomic;
use bricklay_schema::splitmix::SplitMix64;
use bricklay_sim::closed_loop::ClosedLoopWorld;
use nalgebra::Isometry3;
use std::cell::RefCell;

use bricklay_eval_report::report::{
    markdown, Adaptation, CheckpointRef, Distribution, ErrorSummary, EvalReport, LoopMode, PairedDifference,
    PolicyResult, SettingScore, TaskResult, INTERVAL_METHOD,
};

const TAG_EVAL: u64 = 0xE7A1;

/// What to evaluate, on what, into where.
#[derive(Debug, Clone)]
pub struct EvalOptions {
    /// The run folder (its last checkpoint, or `epoch`).
    pub run: PathBuf,
    /// The dataset folder to evaluate on.
    pub dataset: PathBuf,
    /// The partition whose tasks are evaluated (under the run's protocol).
    pub split: Split,
    /// Open loop, closed loop or whole walls.
    pub mode: LoopMode,
    /// Support trials per task to adapt on (at least 1).
    pub shots: usize,
    /// Rollouts per task, of its trials that are not shots (at least 1).
    pub rollouts: usize,
    /// With the task index, chooses each task's support and rollout trials.
    pub seed: u64,
    /// A multi-task behaviour-cloning run to report beside.
    pub baseline: Option<PathBuf>,
    /// The checkpoint epoch (default: the last).
    pub epoch: Option<usize>,
    /// Where `eval.json`, `eval.md` and the plots go (default: the run folder).
    pub out: Option<PathBuf>,
    /// Where decoded frames are cached (none: decode every run).
    pub cache_dir: Option<PathBuf>,
    /// Show a progress bar on stderr.
    pub progress: bool,
    /// The protocol the caller expects the checkpoint to have been trained
    /// under (`--holdout-class`: a class, or `Some(None)` for none); another
    /// one is refused. `None`: the checkpoint's own.
    pub expect_holdout: Option<Option<DesignClass>>,
    /// Likewise for the policy's inputs (`--policy-inputs`).
    pub expect_inputs: Option<PolicyInputs>,
    /// Wall mode: stop a setting's build after its first faulty brick.
    pub stop_on_failure: bool,
    /// Evaluate the expert's replay only (a check of the world; the run's
    /// checkpoint still sets the image size).
    pub expert_only: bool,
    /// Closed loop on train or val tasks: also write the states the run's
    /// own policy (`maml`, or `bc-finetuned` for a behaviour-cloning run)
    /// visits at the first setting to this file, for `dataset-gen relabel`.
    pub record_states: Option<PathBuf>,
    /// Closed loop and wall: how many steps a rollout may take.
    pub step_budget: StepBudget,
    /// Closed loop: write every step of every rollout at the first setting,
    /// as each policy saw it, to this CSV file (`steplog`).
    pub log_steps: Option<PathBuf>,
    /// Adapt with this many inner steps instead of the run's (`--adapt-steps`).
    pub adapt_steps: Option<usize>,
    /// Adapt with this inner learning rate instead of the run's (`--adapt-lr`).
    pub adapt_lr: Option<f64>,
    /// Record each adapted policy's BC loss on each task's rollout trials
    /// before and after adaptation (`--adaptation-loss`).
    pub adaptation_loss: bool,
}

/// A loaded checkpoint.
struct Loaded {
    meta: CheckpointMeta,
    learner: Learner,
    params: Vec<Tensor>,
}

fn load(checkpoint: Checkpoint, data: &TrainingData, device: &Device, warnings: &mut Vec<String>) -> Result<Loaded> {
    let sidecar = &checkpoint.sidecar;
    let meta = &checkpoint.meta;
    if meta.dataset_schema_version != data.schema_version {
        bail!(
            "{}: the checkpoint was trained on schema_version {} data; the dataset has schema_version {} (allowed: {})",
            sidecar.display(),
            meta.dataset_schema_version,
            data.schema_version,
            meta.dataset_schema_version
        );
    }
    checkpoint.check_inputs(Some((data.width, data.height)))?;
    if meta.dataset_content_hash != data.content_hash {
        let w = format!(
            "warning: {} was trained on a dataset with content hash {}; this dataset's is {}",
            sidecar.display(),
            meta.dataset_content_hash,
            data.content_hash
        );
        eprintln!("{w}");
        warnings.push(w);
    }
    let policy = Policy::new(&meta.config.policy, data.width, data.height)
        .map_err(|e| anyhow::anyhow!("{}: {e}", sidecar.display()))?;
    let params = checkpoint.load(&policy, device)?.policy;
    // Gradients are only tracked for variables: without this the inner loop would see
    // zero gradients and "adapt" to the same parameters.
    let params = params
        .iter()
        .map(|p| Var::from_tensor(p).map(|v| v.as_tensor().clone()))
        .collect::<candle_core::Result<Vec<_>>>()?;
    let loss = Loss::new(&meta.config, TensorFk::new(&data.robot), &data.norm.action);
    let learner = Learner::new(policy, loss, &meta.config);
    Ok(Loaded { meta: checkpoint.meta, learner, params })
}

fn checkpoint_ref(m: &CheckpointMeta) -> CheckpointRef {
    CheckpointRef {
        epoch: m.epoch,
        mode: m.config.mode,
        seed: m.seed,
        dataset_content_hash: m.dataset_content_hash.clone(),
        inner_steps: m.config.inner_steps,
        inner_lr: m.config.inner_lr,
        protocol: m.config.protocol(),
    }
}

/// A task rolls out only trials it has that are not shots: more is refused
/// (the report would count rollouts that did not run).
fn check_rollouts(task: &TaskData, opts: &EvalOptions) -> Result<()> {
    let most = task.episodes.len().saturating_sub(opts.shots);
    if opts.rollouts > most {
        bail!(
            "--rollouts {}: {} task {} has {} trials, {} of them shots, so at most {most} can be rolled out \
             (allowed: 1 ..= {most})",
            opts.rollouts,
            opts.split,
            task.task_index,
            task.episodes.len(),
            opts.shots
        );
    }
    Ok(())
}

/// Support and rollout episodes of a task (indices into `data.episodes`).
fn choose_trials(task: &TaskData, shots: usize, rollouts: usize, seed: u64) -> (Vec<usize>, Vec<usize>) {
    let mut rng = SplitMix64::derive(seed, &[TAG_EVAL, task.task_index]);
    let chosen = rng.choose(task.episodes.len(), shots + rollouts);
    let pick = |s: &[usize]| {
        let mut v: Vec<usize> = s.iter().map(|&k| task.episodes[k]).collect();
        v.sort_unstable();
        v
    };
    (pick(&chosen[..shots]), pick(&chosen[shots..]))
}

/// Evaluate, write `eval.json`, `eval.md`, `eval-success.png` and
/// `eval-errors.png` (closed loop also the frame strips, [`crate::strip`]),
/// and return the report.
pub fn evaluate(opts: &EvalOptions) -> Result<EvalReport> {
    crate::runtime::prepare();
    let out = opts.out.clone().unwrap_or_else(|| opts.run.clone());
    bricklay_schema::files::refuse_inside_dataset(&out, "the evaluation (--out)")?;
    if opts.shots == 0 || opts.rollouts == 0 {
        bail!("--shots {} --rollouts {}: both must be at least 1", opts.shots, opts.rollouts);
    }
    if let Some(path) = &opts.record_states {
        visits::check(path, opts.mode, opts.split, opts.expert_only)?;
        check_output_file(path, "--record-states", "the visited states", opts, &out)?;
    }
    if opts.step_budget != StepBudget::RECORDED && opts.mode == LoopMode::OpenLoop {
        bail!(
            "--step-budget {:?}: open loop replays the recorded frames, so its rollouts take the trial's own steps \
             (allowed: with --mode closed-loop or wall)",
            opts.step_budget.factor()
        );
    }
    if let Some(n) = opts.adapt_steps.filter(|n| !(1..=1000).contains(n)) {
        bail!("--adapt-steps {n}: out of range (allowed: 1 ..= 1000)");
    }
    if let Some(lr) = opts.adapt_lr.filter(|lr| !(lr.is_finite() && *lr >= 1e-9 && *lr <= 1.0)) {
        bail!("--adapt-lr {lr:e}: out of range (allowed: 1e-9 ..= 1)");
    }
    if opts.expert_only && (opts.adapt_steps.is_some() || opts.adapt_lr.is_some()) {
        bail!("--adapt-steps/--adapt-lr: --expert-only evaluates no adapted policy (allowed: one or the other)");
    }
    if let Some(path) = &opts.log_steps {
        if opts.mode != LoopMode::ClosedLoop {
            bail!(
                "--log-steps: logs closed-loop rollouts, not --mode {} (allowed: --mode closed-loop)",
                opts.mode.as_str()
            );
        }
        check_output_file(path, "--log-steps", "the step log", opts, &out)?;
        if opts.record_states.as_deref().is_some_and(|r| same_place(r, path)) {
            bail!("--log-steps {}: is also the --record-states file; name two files", path.display());
        }
    }
    let (main_checkpoint, baseline_checkpoint) = open_checkpoints(opts)?;
    let main_meta = main_checkpoint.meta.clone();
    if main_meta.config.mode == Mode::Contextual && (opts.adapt_steps.is_some() || opts.adapt_lr.is_some()) {
        bail!(
            "--adapt-steps/--adapt-lr: {} is a contextual run, which takes no gradient step on its shots (allowed: \
             with a maml or multitask-bc run)",
            opts.run.display()
        );
    }
    if let (Some(b), Mode::Contextual) = (&opts.baseline, main_meta.config.mode) {
        bail!(
            "--baseline {}: {} is a contextual run (no adaptation to compare with a fine-tuned baseline); \
             evaluate it alone on the same tasks and seed",
            b.display(),
            opts.run.display()
        );
    }
    let weights_sha256 = match opts.record_states {
        Some(_) => bricklay_schema::checksums::sha256_file(&main_checkpoint.tensors)?,
        None => String::new(),
    };
    let mut data = TrainingData::load_for(&opts.dataset, &main_meta.config, opts.cache_dir.as_deref())?;
    // Shots and rollouts are recorded expert trials, also in a relabelled dataset.
    data.keep_recorded_trials();
    let tasks = evaluated_tasks(opts, &data, &main_meta)?;
    let tolerances = data.dataset_meta()?.tolerances.clone();
    if tolerances.is_empty() {
        bail!("meta/bricklay.json lists no tolerance settings");
    }
    let sim = match modes::needs_world(opts.mode) {
        true => Some(ClosedLoopWorld::from_meta(data.dataset_meta()?)?),
        false => None,
    };
    let rules = WallRules { stop_on_failure: opts.stop_on_failure, budget: opts.step_budget };
    let mode = modes::for_mode(opts.mode, &data, sim.as_ref(), rules)?;
    let device = Device::Cpu;
    let mut warnings = Vec::new();
    let main = load(main_checkpoint, &data, &device, &mut warnings)?;
    let baseline = load_baseline(opts, baseline_checkpoint, &data, &device, &mut warnings)?;
    std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
    // The inner loop every adapted policy adapts with: the run's, or the evaluation's.
    let adaptation = (opts.adapt_steps.is_some() || opts.adapt_lr.is_some()).then(|| Adaptation {
        inner_steps: opts.adapt_steps.unwrap_or(main.learner.inner_steps),
        inner_lr: opts.adapt_lr.unwrap_or(main.learner.inner_lr),
    });
    let mut inner = main.learner.clone();
    if let Some(a) = adaptation {
        (inner.inner_steps, inner.inner_lr) = (a.inner_steps, a.inner_lr);
    }
    let policies = roster::roster(&main, baseline.as_ref(), &inner, adaptation, opts.shots, opts.expert_only);
    // Closed loop: the frames of the first task's first rollout at the first setting, per policy.
    let strip_episode =
        mode.records_strips().then(|| choose_trials(&tasks[0], opts.shots, opts.rollouts, opts.seed).1[0]);
    let step_log = match (&opts.log_steps, sim.as_ref()) {
        (Some(_), Some(world)) => Some(RefCell::new((StepLog::new(), world.layout.pick_pose()))),
        _ => None,
    };
    let run = Evaluation {
        opts,
        data: &data,
        mode: mode.as_ref(),
        tasks: &tasks,
        tolerances: &tolerances,
        device: &device,
        step_log: step_log.as_ref(),
    };
    let (results, strips) = run.all(&policies, strip_episode.is_some())?;
    if let (Some(path), Some(world)) = (&opts.record_states, sim.as_ref()) {
        let n = visits::record(&run, &policies[0], world, path, weights_sha256)?;
        eprintln!("{}: {n} visited states of {} ({} tasks)", path.display(), policies[0].name, opts.split);
    }
    if let Some(e) = strip_episode {
        crate::strip::write_strips(&out, &data, e, &tolerances[0].name, &strips)
            .with_context(|| format!("writing the frame strips in {}", out.display()))?;
    }
    let report = EvalReport {
        format: "bricklay-trainer eval".into(),
        format_version: 1,
        mode: opts.mode,
        split: opts.split,
        shots: opts.shots,
        rollouts: mode.rollouts_per_task(opts.rollouts),
        seed: opts.seed,
        dataset_content_hash: data.content_hash.clone(),
        dataset_version: data.dataset_version.clone(),
        checkpoint: checkpoint_ref(&main.meta),
        baseline: baseline.as_ref().map(|b| checkpoint_ref(&b.meta)),
        paired: paired_differences(&results, &tolerances),
        tolerances,
        grasp_tolerance: None,
        grasp_rule: sim.as_ref().map(|w| w.grasp),
        step_budget: opts.step_budget.factor(),
        adaptation,
        interval_method: INTERVAL_METHOD.into(),
        policies: results,
        warnings,
    };
    write_outputs(&out, &report)?;
    if let (Some(path), Some(log)) = (&opts.log_steps, &step_log) {
        write_atomic(path, log.borrow().0.csv().as_bytes())
            .with_context(|| format!("writing the step log {}", path.display()))?;
        eprintln!("{}: every closed-loop step at the {} setting", path.display(), report.tolerances[0].name);
    }
    Ok(report)
}

/// The files an evaluation writes into its `--out` folder (and `frames-*.png`).
const REPORT_FILES: [&str; 7] =
    ["eval.json", "eval.md", "eval-success.png", "eval-success.svg", "eval-errors.png", "eval-errors.svg", "frames.md"];

/// `path` made absolute with its folder's links resolved (the folder must exist).
fn resolved(path: &Path) -> Option<PathBuf> {
    let dir = path.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
    Some(dir.canonicalize().ok()?.join(path.file_name()?))
}

/// Whether two paths name the same file (their folders resolved).
fn same_place(a: &Path, b: &Path) -> bool {
    resolved(a).is_some_and(|a| resolved(b).is_some_and(|b| a == b))
}

/// Refuses, before anything runs, a file an evaluation option (`flag`, writing
/// `what`) may not write: one inside a dataset, a run's own file (`--run`,
/// `--baseline`: a checkpoint, its metrics, its loss plot), one of the
/// report's own files in `out`, something that
/// exists and is not a regular file (a folder, a device, a link), or one whose
/// folder does not exist.
fn check_output_file(path: &Path, flag: &str, what: &str, opts: &EvalOptions, out: &Path) -> Result<()> {
    let at = path.display();
    bricklay_schema::files::refuse_inside_dataset(path, &format!("{what} ({flag})"))?;
    if let Ok(meta) = std::fs::symlink_metadata(path) {
        if !meta.file_type().is_file() {
            bail!("{flag} {at}: exists and is not a regular file (a folder, link, device or FIFO); name a file");
        }
    }
    let Some(file) = resolved(path) else {
        let dir = path.parent().map_or_else(|| ".".into(), |d| d.display().to_string());
        bail!("{flag} {at}: its folder {dir} does not exist (or the path names no file)");
    };
    let name = file.file_name().and_then(|n| n.to_str()).unwrap_or("");
    let run_file = name.starts_with("checkpoint-") || ["metrics.csv", "loss.png", "loss.svg"].contains(&name);
    for run in std::iter::once(&opts.run).chain(opts.baseline.as_ref()) {
        if run_file && run.canonicalize().is_ok_and(|r| file.parent() == Some(r.as_path())) {
            bail!("{flag} {at}: is one of the run {}'s own files (a checkpoint, its metrics or loss plot); name another file", run.display());
        }
    }
    let in_out = resolved(&out.join("x")).is_some_and(|o| file.parent() == o.parent());
    if in_out && (REPORT_FILES.contains(&name) || name.starts_with("frames-")) {
        bail!("{flag} {at}: is one of the evaluation's own report files in {}; name another file", out.display());
    }
    Ok(())
}

/// The `--baseline` run's policy, which must be a multitask-bc run.
fn load_baseline(
    opts: &EvalOptions,
    checkpoint: Option<Checkpoint>,
    data: &TrainingData,
    device: &Device,
    warnings: &mut Vec<String>,
) -> Result<Option<Loaded>> {
    let (Some(run), Some(checkpoint)) = (&opts.baseline, checkpoint) else { return Ok(None) };
    let b = load(checkpoint, data, device, warnings)?;
    if b.meta.config.mode != Mode::MultitaskBc {
        bail!("--baseline {}: its mode is {:?}, expected multitask-bc", run.display(), b.meta.config.mode);
    }
    Ok(Some(b))
}

/// The main run's checkpoint (`--epoch`, else its last), checked against the
/// protocol the caller expects, and the baseline's (its last, unless it is the
/// main run), which must share the main run's protocol.
fn open_checkpoints(opts: &EvalOptions) -> Result<(Checkpoint, Option<Checkpoint>)> {
    let main_run = RunDir::new(&opts.run);
    let main = main_run.open(main_run.choose(opts.epoch)?)?;
    check_protocol(opts, &main)?;
    let Some(run) = &opts.baseline else { return Ok((main, None)) };
    let epoch = opts.epoch.filter(|_| *run == opts.run);
    let baseline_run = RunDir::new(run);
    let b = baseline_run.open(baseline_run.choose(epoch)?)?;
    if b.meta.config.protocol() != main.meta.config.protocol() {
        bail!(
            "--baseline {}: trained under {}, but --run {} under {}: a comparison needs one protocol",
            run.display(),
            b.meta.config.protocol(),
            opts.run.display(),
            main.meta.config.protocol()
        );
    }
    Ok((main, Some(b)))
}

/// The tasks of the evaluated partition under the run's protocol, each with
/// enough trials for the shots and the rollouts asked for.
fn evaluated_tasks<'a>(opts: &EvalOptions, data: &'a TrainingData, meta: &CheckpointMeta) -> Result<Vec<&'a TaskData>> {
    let holdout = meta.config.holdout_class;
    let tasks = data.partition(opts.split, holdout);
    if tasks.is_empty() {
        bail!(
            "dataset {}: the {} partition has no tasks under the run's protocol ({})",
            opts.dataset.display(),
            opts.split,
            meta.config.protocol()
        );
    }
    for t in &tasks {
        if t.episodes.len() <= opts.shots {
            bail!(
                "--shots {}: {} task {} has {} trials; it needs at least one more than the shots to roll out",
                opts.shots,
                opts.split,
                t.task_index,
                t.episodes.len()
            );
        }
        // A wall builds every brick of its task: there is no number of rollouts to check.
        if opts.mode != LoopMode::Wall {
            check_rollouts(t, opts)?;
        }
    }
    Ok(tasks)
}

/// Frames of one rollout per policy, for the strips: `(policy, frames)`.
type Strips = Vec<(String, Vec<(usize, Vec<u8>)>)>;

/// One evaluation's fixed parts: what every policy of the roster is rolled out on.
struct Evaluation<'a> {
    opts: &'a EvalOptions,
    data: &'a TrainingData,
    mode: &'a dyn modes::RolloutMode,
    tasks: &'a [&'a TaskData],
    tolerances: &'a [Tolerance],
    device: &'a Device,
    /// `--log-steps`: the log being written and the pick pose.
    step_log: Option<&'a RefCell<(StepLog, Isometry3<f64>)>>,
}

impl Evaluation<'_> {
    /// Every policy's results, with a progress bar; `strips`: the frames of
    /// the first task's first rollout too.
    fn all(&self, policies: &[roster::Entry<'_>], strips: bool) -> Result<(Vec<PolicyResult>, Strips)> {
        let bar = if self.opts.progress {
            ProgressBar::new((policies.len() * self.tasks.len()) as u64)
        } else {
            ProgressBar::hidden()
        };
        bar.set_style(
            ProgressStyle::with_template("{elapsed_precise} [{bar:30}] {pos}/{len} task rollouts {msg}")
                .expect("a valid template")
                .progress_chars("=> "),
        );
        let mut results = Vec::new();
        let mut frames = Vec::new();
        for entry in policies {
            bar.set_message(entry.name);
            let (result, strip) = self.policy(entry, strips, &bar)?;
            results.push(result);
            frames.extend(strip.map(|f| (entry.name.to_string(), f)));
        }
        bar.finish_and_clear();
        Ok((results, frames))
    }

    /// One policy's results over every task (and, with `strip`, the frames of
    /// its first task's first rollout).
    fn policy(
        &self,
        entry: &roster::Entry<'_>,
        strip: bool,
        bar: &ProgressBar,
    ) -> Result<(PolicyResult, Option<Vec<(usize, Vec<u8>)>>)> {
        let (opts, data) = (self.opts, self.data);
        let mut task_results = Vec::new();
        let mut walls = Vec::new();
        let mut frames = None;
        for (task_number, task) in self.tasks.iter().enumerate() {
            let (support, roll) = choose_trials(task, opts.shots, opts.rollouts, opts.seed);
            let mut policy = entry.source.controller(data, &support, self.device)?;
            let mut log = self.step_log.map(|l| l.borrow_mut());
            let mut logger;
            let ctrl: &mut dyn Controller = match log.as_deref_mut() {
                Some((log, pick)) => {
                    let scope =
                        LogScope { policy: entry.name, task_index: task.task_index, settings: self.tolerances.len() };
                    logger = StepLogger::new(policy.as_mut(), log, scope, data, *pick);
                    &mut logger
                }
                None => policy.as_mut(),
            };
            let trials = modes::Trials { shots: &support, rollouts: &roll };
            let (rollouts, wall) = if strip && task_number == 0 {
                // Rollout 0 of closed_loop is the first episode at the first setting.
                let mut recorder = FrameRecorder::new(ctrl, 0);
                let out = self.mode.roll_out(&mut recorder, task, trials, self.tolerances)?;
                frames = Some(recorder.frames);
                out
            } else {
                self.mode.roll_out(ctrl, task, trials, self.tolerances)?
            };
            walls.extend(wall);
            let success = (0..self.tolerances.len())
                .map(|s| rollouts.iter().filter(|r| r.settings[s].success).count() as f64 / rollouts.len() as f64)
                .collect();
            let adaptation_loss = match opts.adaptation_loss {
                true => entry.source.adaptation_loss(data, &support, &roll, self.device)?,
                false => None,
            };
            task_results.push(TaskResult {
                task_index: task.task_index,
                design_class: task.design_class.as_str().to_string(),
                support_episodes: support.iter().map(|&e| data.episodes[e].episode_index).collect(),
                success,
                rollouts,
                adaptation_loss,
            });
            bar.inc(1);
        }
        let mut result = summarise(entry.name, &entry.description, self.tolerances, task_results);
        result.wall = self.mode.wall_summary(self.tolerances, walls);
        Ok((result, frames))
    }
}

/// Refuse a checkpoint trained under another protocol than the caller expects.
fn check_protocol(opts: &EvalOptions, checkpoint: &Checkpoint) -> Result<()> {
    let (sidecar, meta) = (&checkpoint.sidecar, &checkpoint.meta);
    let name = |c: Option<DesignClass>| c.map_or("none", |c| c.as_str());
    if let Some(want) = opts.expect_holdout {
        if want != meta.config.holdout_class {
            bail!(
                "{}: the checkpoint was trained with holdout_class = {}; --holdout-class asks for {} \
                 (evaluate it under its own protocol, or train a run with holdout_class = {})",
                sidecar.display(),
                name(meta.config.holdout_class),
                name(want),
                name(want)
            );
        }
    }
    if let Some(want) = opts.expect_inputs {
        if want != meta.config.policy.inputs {
            bail!(
                "{}: the checkpoint was trained with policy.inputs = {}; --policy-inputs asks for {}",
                sidecar.display(),
                meta.config.policy.inputs.as_str(),
                want.as_str()
            );
        }
    }
    Ok(())
}

/// The first learnt policy minus each other learnt policy (not the expert),
/// per setting, on the same tasks.
fn paired_differences(results: &[PolicyResult], tolerances: &[Tolerance]) -> Vec<PairedDifference> {
    let learnt: Vec<&PolicyResult> = results.iter().filter(|p| p.name != "expert").collect();
    let Some((first, others)) = learnt.split_first() else { return Vec::new() };
    let mut out = Vec::new();
    for other in others {
        for (s, tol) in tolerances.iter().enumerate() {
            let d: Vec<f64> = first.tasks.iter().zip(&other.tasks).map(|(a, b)| a.success[s] - b.success[s]).collect();
            out.push(PairedDifference {
                policy: first.name.clone(),
                versus: other.name.clone(),
                tolerance: tol.name.clone(),
                mean_difference: d.iter().sum::<f64>() / d.len().max(1) as f64,
                interval_95: task_bootstrap(&d),
                tasks: d.len(),
            });
        }
    }
    out
}

fn summarise(name: &str, description: &str, tolerances: &[Tolerance], tasks: Vec<TaskResult>) -> PolicyResult {
    let rollouts: Vec<&RolloutResult> = tasks.iter().flat_map(|t| t.rollouts.iter()).collect();
    let errors = |v: Vec<bricklay_schema::outcome::PoseError>| ErrorSummary {
        position_mm: Distribution::of(&v.iter().map(|e| e.position_mm).collect::<Vec<_>>()),
        yaw_deg: Distribution::of(&v.iter().map(|e| e.yaw_deg).collect::<Vec<_>>()),
    };
    let settings = tolerances
        .iter()
        .enumerate()
        .map(|(s, tol)| {
            let mut endings: Vec<(String, usize)> = Vec::new();
            for r in &rollouts {
                let key = serde_json::to_value(r.settings[s].ending)
                    .ok()
                    .and_then(|v| v.as_str().map(str::to_string))
                    .unwrap_or_default();
                match endings.iter_mut().find(|(k, _)| *k == key) {
                    Some((_, n)) => *n += 1,
                    None => endings.push((key, 1)),
                }
            }
            endings.sort();
            let per_task: Vec<f64> = tasks.iter().map(|t| t.success[s]).collect();
            SettingScore {
                tolerance: tol.name.clone(),
                position_mm: tol.position_mm,
                yaw_deg: tol.yaw_deg,
                mean_success: per_task.iter().sum::<f64>() / tasks.len() as f64,
                interval_95: task_bootstrap(&per_task),
                placement_errors: errors(rollouts.iter().filter_map(|r| r.settings[s].error).collect()),
                endings,
            }
        })
        .collect();
    PolicyResult {
        name: name.to_string(),
        description: description.to_string(),
        settings,
        closest_approach: errors(rollouts.iter().filter_map(|r| r.closest).collect()),
        closest_to_pick: {
            let to_pick: Vec<bricklay_schema::outcome::PoseError> =
                rollouts.iter().filter_map(|r| r.closest_to_pick).collect();
            (!to_pick.is_empty()).then(|| errors(to_pick))
        },
        tasks,
        wall: None,
    }
}

fn write_outputs(out: &Path, report: &EvalReport) -> Result<()> {
    write_atomic(&out.join("eval.json"), (serde_json::to_string_pretty(report)? + "\n").as_bytes())?;
    write_atomic(&out.join("eval.md"), markdown(report).as_bytes())?;
    bricklay_eval_report::plot::eval_plots(out, report)
        .with_context(|| format!("writing the plots in {}", out.display()))?;
    Ok(())
}
