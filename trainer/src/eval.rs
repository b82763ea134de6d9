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
//! The choice of support and rollout trials of a task comes from
//! `(seed, task index)`; nothing else is random, so the same run, dataset and
//! seed (and thread count) give an identical `eval.json`.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use bricklay_schema::kinematics::Joints;
use bricklay_schema::meta::Tolerance;
use bricklay_schema::{DesignClass, Split};
use candle_core::{DType, Device, Tensor, Var};
use indicatif::{ProgressBar, ProgressStyle};
use serde::{Deserialize, Serialize};

use crate::checkpoint::{
    check_inputs, checkpoint_paths, last_checkpoint_epoch, load_policy_params, read_checkpoint_meta, CheckpointMeta,
};
use crate::config::{Mode, PolicyInputs};
use crate::data::{Pick, TaskData, TrainingData, CHANNELS, LOW_DIM};
use crate::files::write_atomic;
use crate::fk::TensorFk;
use crate::interval::{task_bootstrap, Interval};
use crate::loss::Loss;
use crate::maml::Learner;
use crate::model::Policy;
use crate::rng::SplitMix64;
use crate::rollout::{closed_loop, open_loop, Controller, ExpertReplay, RolloutResult, SimWorld, StepInputs};
use crate::strip::FrameRecorder;

const TAG_EVAL: u64 = 0xE7A1;

/// How the rollouts see the world.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum LoopMode {
    /// Recorded observations; the policy's own joint state (the paper's).
    OpenLoop,
    /// The simulator renders what the policy's motion produces, with collisions and physics.
    ClosedLoop,
    /// Closed loop, whole walls: each wall built from an empty scene, brick 0 to
    /// 14, every brick kept where it settled ([`crate::wall`]).
    Wall,
}

impl LoopMode {
    pub fn as_str(self) -> &'static str {
        match self {
            LoopMode::OpenLoop => "open-loop",
            LoopMode::ClosedLoop => "closed-loop",
            LoopMode::Wall => "wall",
        }
    }
}

/// What to evaluate, on what, into where.
#[derive(Debug, Clone)]
pub struct EvalOptions {
    /// The run folder (its last checkpoint, or `epoch`).
    pub run: PathBuf,
    pub dataset: PathBuf,
    pub split: Split,
    pub mode: LoopMode,
    pub shots: usize,
    pub rollouts: usize,
    pub seed: u64,
    /// A multi-task behaviour-cloning run to report beside.
    pub baseline: Option<PathBuf>,
    /// The checkpoint epoch (default: the last).
    pub epoch: Option<usize>,
    /// Where `eval.json`, `eval.md` and the plots go (default: the run folder).
    pub out: Option<PathBuf>,
    pub cache_dir: Option<PathBuf>,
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
}

/// Summary of a distribution.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Distribution {
    pub count: usize,
    pub mean: f64,
    pub median: f64,
    pub p90: f64,
    pub max: f64,
}

impl Distribution {
    pub fn of(values: &[f64]) -> Option<Self> {
        let mut v: Vec<f64> = values.iter().copied().filter(|x| x.is_finite()).collect();
        if v.is_empty() {
            return None;
        }
        v.sort_by(f64::total_cmp);
        let q = |p: f64| v[((v.len() - 1) as f64 * p).round() as usize];
        Some(Self {
            count: v.len(),
            mean: v.iter().sum::<f64>() / v.len() as f64,
            median: q(0.5),
            p90: q(0.9),
            max: q(1.0),
        })
    }
}

/// Position and yaw error distributions.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ErrorSummary {
    pub position_mm: Option<Distribution>,
    pub yaw_deg: Option<Distribution>,
}

/// The score at one tolerance setting.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SettingScore {
    pub tolerance: String,
    pub position_mm: f64,
    pub yaw_deg: f64,
    /// Mean over tasks of the per-task success factor.
    pub mean_success: f64,
    /// Its 95 % task-level bootstrap interval ([`crate::interval`]).
    #[serde(default)]
    pub interval_95: Option<Interval>,
    /// Errors of the placements that happened (TCP at release, or the settled brick).
    pub placement_errors: ErrorSummary,
    /// How the rollouts ended: (ending, count).
    pub endings: Vec<(String, usize)>,
}

/// One task's result for one policy.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TaskResult {
    pub task_index: u64,
    pub design_class: String,
    pub support_episodes: Vec<u64>,
    /// Success factor (fraction of rollouts placed) per setting, in the tolerances' order.
    pub success: Vec<f64>,
    pub rollouts: Vec<RolloutResult>,
}

/// One policy's results.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PolicyResult {
    pub name: String,
    pub description: String,
    pub settings: Vec<SettingScore>,
    /// The TCP's closest approach to the target while holding the brick.
    pub closest_approach: ErrorSummary,
    /// Closed loop: the TCP's closest approach to the pick pose before the grasp.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub closest_to_pick: Option<ErrorSummary>,
    pub tasks: Vec<TaskResult>,
    /// Wall mode: the walls, per setting, and their aggregate ([`crate::wall`]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub wall: Option<crate::wall::WallSummary>,
}

/// The difference of two policies' mean success at one setting, on the same
/// tasks, shots and rollouts.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PairedDifference {
    /// `policy − versus`.
    pub policy: String,
    pub versus: String,
    pub tolerance: String,
    pub mean_difference: f64,
    /// The 95 % task-level bootstrap interval of the mean per-task difference.
    pub interval_95: Option<Interval>,
    pub tasks: usize,
}

/// The checkpoint evaluated.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CheckpointRef {
    pub epoch: usize,
    pub mode: Mode,
    pub seed: u64,
    pub dataset_content_hash: String,
    pub inner_steps: usize,
    pub inner_lr: f64,
    /// The protocol it was trained under ([`crate::config::TrainConfig::protocol`]).
    #[serde(default)]
    pub protocol: String,
}

/// `eval.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EvalReport {
    pub format: String,
    pub format_version: u32,
    pub mode: LoopMode,
    pub split: Split,
    pub shots: usize,
    pub rollouts: usize,
    pub seed: u64,
    pub dataset_content_hash: String,
    pub dataset_version: String,
    pub checkpoint: CheckpointRef,
    pub baseline: Option<CheckpointRef>,
    pub tolerances: Vec<Tolerance>,
    /// Closed loop and wall: the tolerance of the pick pose within which the
    /// gripper closes, the same in every setting ([`crate::rollout::grasp_tolerance`]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub grasp_tolerance: Option<Tolerance>,
    /// How the intervals were computed.
    #[serde(default)]
    pub interval_method: String,
    pub policies: Vec<PolicyResult>,
    /// The first policy (the adapted one) minus each other learnt policy.
    #[serde(default)]
    pub paired: Vec<PairedDifference>,
    pub warnings: Vec<String>,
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

/// A loaded checkpoint.
struct Loaded {
    meta: CheckpointMeta,
    learner: Learner,
    params: Vec<Tensor>,
}

fn load(
    run: &Path,
    epoch: Option<usize>,
    data: &TrainingData,
    device: &Device,
    warnings: &mut Vec<String>,
) -> Result<Loaded> {
    let epoch = match epoch {
        Some(e) => e,
        None => last_checkpoint_epoch(run).with_context(|| format!("--run {}: no checkpoint in it", run.display()))?,
    };
    let meta = read_checkpoint_meta(run, epoch)?;
    let sidecar = checkpoint_paths(run, epoch).1;
    if meta.dataset_schema_version != data.schema_version {
        bail!(
            "{}: the checkpoint was trained on schema_version {} data; the dataset has schema_version {} (allowed: {})",
            sidecar.display(),
            meta.dataset_schema_version,
            data.schema_version,
            meta.dataset_schema_version
        );
    }
    check_inputs(&meta, &sidecar, Some((data.width, data.height)))?;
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
    let (params, _, _) = load_policy_params(run, epoch, &policy, device)?;
    // Gradients are only tracked for variables: without this the inner loop would see
    // zero gradients and "adapt" to the same parameters.
    let params = params
        .iter()
        .map(|p| Var::from_tensor(p).map(|v| v.as_tensor().clone()))
        .collect::<candle_core::Result<Vec<_>>>()?;
    let loss = Loss::new(&meta.config, TensorFk::new(&data.robot), &data.norm.action);
    let learner = Learner::new(policy, loss, &meta.config);
    Ok(Loaded { meta, learner, params })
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
    if opts.shots == 0 || opts.rollouts == 0 {
        bail!("--shots {} --rollouts {}: both must be at least 1", opts.shots, opts.rollouts);
    }
    let epoch_of = |run: &Path| -> Result<usize> {
        match opts.epoch.filter(|_| run == opts.run) {
            Some(e) => Ok(e),
            None => last_checkpoint_epoch(run).with_context(|| format!("{}: no checkpoint in it", run.display())),
        }
    };
    let main_meta = read_checkpoint_meta(&opts.run, epoch_of(&opts.run)?)?;
    check_protocol(opts, &main_meta)?;
    if let Some(run) = &opts.baseline {
        let b = read_checkpoint_meta(run, epoch_of(run)?)?;
        if b.config.protocol() != main_meta.config.protocol() {
            bail!(
                "--baseline {}: trained under {}, but --run {} under {}: a comparison needs one protocol",
                run.display(),
                b.config.protocol(),
                opts.run.display(),
                main_meta.config.protocol()
            );
        }
    }
    let data = TrainingData::load(&opts.dataset, main_meta.config.image_downscale, opts.cache_dir.as_deref())?;
    let holdout = main_meta.config.holdout_class;
    let tasks = data.partition(opts.split, holdout);
    if tasks.is_empty() {
        bail!(
            "dataset {}: the {} partition has no tasks under the run's protocol ({})",
            opts.dataset.display(),
            opts.split,
            main_meta.config.protocol()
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
        check_rollouts(t, opts)?;
    }
    let tolerances = data.dataset_meta()?.tolerances.clone();
    if tolerances.is_empty() {
        bail!("meta/bricklay.json lists no tolerance settings");
    }
    let sim = match opts.mode {
        LoopMode::ClosedLoop | LoopMode::Wall => Some(SimWorld::from_dataset(&data)?),
        LoopMode::OpenLoop => None,
    };
    let device = Device::Cpu;
    let mut warnings = Vec::new();
    let main = load(&opts.run, Some(main_meta.epoch), &data, &device, &mut warnings)?;
    let baseline = match &opts.baseline {
        Some(run) => {
            let b = load(run, Some(epoch_of(run)?), &data, &device, &mut warnings)?;
            if b.meta.config.mode != Mode::MultitaskBc {
                bail!("--baseline {}: its mode is {:?}, expected multitask-bc", run.display(), b.meta.config.mode);
            }
            Some(b)
        }
        None => None,
    };
    let out = opts.out.clone().unwrap_or_else(|| opts.run.clone());
    std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;

    // (name, description, parameters source, adapt?)
    let mut policies: Vec<(&str, String, Option<&Loaded>, bool)> = vec![
        ("maml", format!("the run's initialisation adapted on {} shots", opts.shots), Some(&main), true),
        ("meta-init", "the run's initialisation without adaptation".into(), Some(&main), false),
    ];
    if main.meta.config.mode == Mode::MultitaskBc {
        policies[0].0 = "bc-finetuned";
        policies[1].0 = "multitask-bc";
    }
    if let Some(b) = &baseline {
        policies.push(("multitask-bc", "multi-task behaviour cloning, no adaptation".into(), Some(b), false));
        policies.push((
            "bc-finetuned",
            format!("multi-task behaviour cloning fine-tuned on the {} shots with the run's inner loop", opts.shots),
            Some(b),
            true,
        ));
    }
    policies.push(("expert", "the recorded expert increments replayed".into(), None, false));
    if opts.expert_only {
        policies.retain(|p| p.2.is_none());
    }

    let bar =
        if opts.progress { ProgressBar::new((policies.len() * tasks.len()) as u64) } else { ProgressBar::hidden() };
    bar.set_style(
        ProgressStyle::with_template("{elapsed_precise} [{bar:30}] {pos}/{len} task rollouts {msg}")
            .expect("a valid template")
            .progress_chars("=> "),
    );
    // Closed loop: the frames of the first task's first rollout at the first setting, per policy.
    let strip_episode = (opts.mode == LoopMode::ClosedLoop)
        .then(|| choose_trials(&tasks[0], opts.shots, opts.rollouts, opts.seed).1[0]);
    let run_all = || -> Result<(Vec<PolicyResult>, Vec<(String, Vec<(usize, Vec<u8>)>)>)> {
        let mut results = Vec::new();
        let mut strips = Vec::new();
        for (name, description, source, adapt) in &policies {
            bar.set_message(name.to_string());
            let mut task_results = Vec::new();
            let mut walls = Vec::new();
            for (task_number, task) in tasks.iter().enumerate() {
                let (support, roll) = choose_trials(task, opts.shots, opts.rollouts, opts.seed);
                let (mut expert, mut policy);
                let ctrl: &mut dyn Controller = match source {
                    None => {
                        expert = ExpertReplay(&data);
                        &mut expert
                    }
                    Some(src) => {
                        let params = if *adapt {
                            let picks: Vec<Pick> =
                                support.iter().flat_map(|&e| (0..data.episodes[e].len).map(move |t| (e, t))).collect();
                            let batch = data.batch(&picks, DType::F32, &device)?;
                            // The main run's inner loop (also for fine-tuning the baseline).
                            let mut learner = src.learner.clone();
                            learner.inner_steps = main.learner.inner_steps;
                            learner.inner_lr = main.learner.inner_lr;
                            learner.first_order = true;
                            learner.adapt(&src.params, &batch)?.0.into_iter().map(|t| t.detach()).collect()
                        } else {
                            src.params.iter().map(|t| t.detach()).collect()
                        };
                        policy = PolicyController {
                            policy: &src.learner.policy,
                            loss: &src.learner.loss,
                            params,
                            device: &device,
                        };
                        &mut policy
                    }
                };
                let (rollouts, wall) = if strip_episode.is_some() && task_number == 0 {
                    // Rollout 0 of closed_loop is the first episode at the first setting.
                    let mut recorder = FrameRecorder::new(ctrl, 0);
                    let out = run_rollouts(&mut recorder, &data, sim.as_ref(), task, &roll, &tolerances, opts)?;
                    strips.push((name.to_string(), recorder.frames));
                    out
                } else {
                    run_rollouts(ctrl, &data, sim.as_ref(), task, &roll, &tolerances, opts)?
                };
                walls.extend(wall);
                let success = (0..tolerances.len())
                    .map(|s| rollouts.iter().filter(|r| r.settings[s].success).count() as f64 / rollouts.len() as f64)
                    .collect();
                task_results.push(TaskResult {
                    task_index: task.task_index,
                    design_class: task.design_class.as_str().to_string(),
                    support_episodes: support.iter().map(|&e| data.episodes[e].episode_index).collect(),
                    success,
                    rollouts,
                });
                bar.inc(1);
            }
            let mut result = summarise(name, description, &tolerances, task_results);
            if opts.mode == LoopMode::Wall {
                result.wall = Some(crate::wall::summarise(&tolerances, walls, opts.stop_on_failure));
            }
            results.push(result);
        }
        Ok((results, strips))
    };
    // Adaptation needs the adapted values only, so it is first order whatever the run trained with.
    let (results, strips) = run_all()?;
    bar.finish_and_clear();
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
        rollouts: opts.rollouts,
        seed: opts.seed,
        dataset_content_hash: data.content_hash.clone(),
        dataset_version: data.dataset_version.clone(),
        checkpoint: checkpoint_ref(&main.meta),
        baseline: baseline.as_ref().map(|b| checkpoint_ref(&b.meta)),
        paired: paired_differences(&results, &tolerances),
        tolerances,
        grasp_tolerance: sim.as_ref().map(|w| w.grasp.clone()),
        interval_method: INTERVAL_METHOD.into(),
        policies: results,
        warnings,
    };
    write_outputs(&out, &report)?;
    Ok(report)
}

/// What `interval_95` means in a report.
pub const INTERVAL_METHOD: &str = "95 % task-level percentile bootstrap of the mean over tasks (tasks resampled \
     with replacement, 2000 resamples, fixed seed); paired differences resample the per-task differences";

/// Refuse a checkpoint trained under another protocol than the caller expects.
fn check_protocol(opts: &EvalOptions, meta: &CheckpointMeta) -> Result<()> {
    let sidecar = checkpoint_paths(&opts.run, meta.epoch).1;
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

/// The rollouts of a task (wall mode: one per brick) and, in wall mode, its walls.
fn run_rollouts(
    ctrl: &mut dyn Controller,
    data: &TrainingData,
    sim: Option<&SimWorld>,
    task: &TaskData,
    episodes: &[usize],
    tolerances: &[Tolerance],
    opts: &EvalOptions,
) -> Result<(Vec<RolloutResult>, Option<crate::wall::WallTask>)> {
    match (sim, opts.mode) {
        (Some(sim), LoopMode::Wall) => {
            let (rollouts, wall) = crate::wall::build_walls(ctrl, data, sim, task, tolerances, opts.stop_on_failure)?;
            Ok((rollouts, Some(wall)))
        }
        (Some(sim), _) => Ok((closed_loop(ctrl, data, sim, task, episodes, tolerances)?, None)),
        (None, _) => Ok((open_loop(ctrl, data, episodes, tolerances)?, None)),
    }
}

fn summarise(name: &str, description: &str, tolerances: &[Tolerance], tasks: Vec<TaskResult>) -> PolicyResult {
    let rollouts: Vec<&RolloutResult> = tasks.iter().flat_map(|t| t.rollouts.iter()).collect();
    let errors = |v: Vec<crate::rollout::PoseError>| ErrorSummary {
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
            let to_pick: Vec<crate::rollout::PoseError> = rollouts.iter().filter_map(|r| r.closest_to_pick).collect();
            (!to_pick.is_empty()).then(|| errors(to_pick))
        },
        tasks,
        wall: None,
    }
}

fn write_outputs(out: &Path, report: &EvalReport) -> Result<()> {
    write_atomic(&out.join("eval.json"), (serde_json::to_string_pretty(report)? + "\n").as_bytes())?;
    write_atomic(&out.join("eval.md"), markdown(report).as_bytes())?;
    crate::plot::eval_plots(out, report).with_context(|| format!("writing the plots in {}", out.display()))?;
    Ok(())
}

fn pct(v: f64) -> String {
    format!("{:.1} %", 100.0 * v)
}

/// A mean with its interval: `81.0 % [72.0, 89.0]`.
pub fn pct_interval(v: f64, i: &Option<Interval>) -> String {
    match i {
        Some(i) => format!("{} [{:.1}, {:.1}]", pct(v), 100.0 * i.low, 100.0 * i.high),
        None => pct(v),
    }
}

/// A difference in points, `+4.0` (never `-0.0`: a zero difference prints as `+0.0`).
pub fn points(v: f64) -> String {
    let x = 100.0 * v;
    format!("{:+.1}", if x.abs() < 0.05 { 0.0 } else { x })
}

/// A difference in points with its interval: `+4.0 [-2.0, +10.0]`.
pub fn points_interval(v: f64, i: &Option<Interval>) -> String {
    let p = points;
    match i {
        Some(i) => format!("{} [{}, {}]", p(v), p(i.low), p(i.high)),
        None => p(v),
    }
}

fn dist(d: &Option<Distribution>) -> String {
    match d {
        Some(d) => format!("{:.1} / {:.1}", d.median, d.p90),
        None => "–".into(),
    }
}

/// `eval.md`: the tables of a report.
pub fn markdown(r: &EvalReport) -> String {
    let mut s = format!(
        "# Evaluation: {} on the {} partition\n\n\
         Checkpoint epoch {} ({:?}, seed {}; {}), {} shots, {} rollouts per task, seed {}; dataset {} (content hash {}).\n\n",
        r.mode.as_str(),
        r.split,
        r.checkpoint.epoch,
        r.checkpoint.mode,
        r.checkpoint.seed,
        r.checkpoint.protocol,
        r.shots,
        r.rollouts,
        r.seed,
        r.dataset_version,
        &r.dataset_content_hash[..r.dataset_content_hash.len().min(16)]
    );
    let head: Vec<String> =
        r.tolerances.iter().map(|t| format!("{} ({} mm / {}°)", t.name, t.position_mm, t.yaw_deg)).collect();
    let tasks = r.policies.first().map_or(0, |p| p.tasks.len());
    s += &format!(
        "## Success (mean over {tasks} tasks of the fraction of rollouts placed, [95 % interval])\n\n\
         Intervals: {}.\n\n",
        r.interval_method
    );
    s += &format!("| policy | {} |\n|---|{}\n", head.join(" | "), "---|".repeat(head.len()));
    for p in &r.policies {
        let v: Vec<String> = p.settings.iter().map(|x| pct_interval(x.mean_success, &x.interval_95)).collect();
        s += &format!("| {} | {} |\n", p.name, v.join(" | "));
    }
    if !r.paired.is_empty() {
        s += "\n## Paired differences (points, same tasks, shots and rollouts, [95 % interval])\n\n";
        s += &format!("| difference | {} |\n|---|{}\n", head.join(" | "), "---|".repeat(head.len()));
        let mut pairs: Vec<(&str, &str)> = Vec::new();
        for d in &r.paired {
            if !pairs.contains(&(d.policy.as_str(), d.versus.as_str())) {
                pairs.push((&d.policy, &d.versus));
            }
        }
        for (a, b) in pairs {
            let v: Vec<String> = r
                .tolerances
                .iter()
                .map(|t| {
                    r.paired
                        .iter()
                        .find(|d| d.policy == a && d.versus == b && d.tolerance == t.name)
                        .map_or("–".into(), |d| points_interval(d.mean_difference, &d.interval_95))
                })
                .collect();
            s += &format!("| {a} − {b} | {} |\n", v.join(" | "));
        }
    }
    s += "\n## Errors (median / 90th percentile)\n\n";
    s += "Closest approach: the TCP's smallest distance to the target while holding the brick, and its yaw \
          error there. Placement: at the release (open loop: the TCP; closed loop: the brick at rest), \
          at the last setting.\n\n";
    s += "| policy | closest: position mm | closest: yaw ° | placement: position mm | placement: yaw ° |\n\
          |---|---|---|---|---|\n";
    for p in &r.policies {
        let last = p.settings.last();
        s += &format!(
            "| {} | {} | {} | {} | {} |\n",
            p.name,
            dist(&p.closest_approach.position_mm),
            dist(&p.closest_approach.yaw_deg),
            last.map_or("–".into(), |x| dist(&x.placement_errors.position_mm)),
            last.map_or("–".into(), |x| dist(&x.placement_errors.yaw_deg)),
        );
    }
    if r.policies.iter().any(|p| p.closest_to_pick.is_some()) {
        s += &match &r.grasp_tolerance {
            Some(g) => format!(
                "\nClosed loop, before the grasp: the TCP's closest approach to the pick pose (the gripper closes \
                 within {} mm / {}° of it, in every setting).\n\n",
                g.position_mm, g.yaw_deg
            ),
            None => "\nClosed loop, before the grasp: the TCP's closest approach to the pick pose.\n\n".into(),
        };
        s += "| policy | to pick: position mm | to pick: yaw ° |\n|---|---|---|\n";
        for p in &r.policies {
            let (pos, yaw) = p
                .closest_to_pick
                .as_ref()
                .map_or(("–".into(), "–".into()), |c| (dist(&c.position_mm), dist(&c.yaw_deg)));
            s += &format!("| {} | {pos} | {yaw} |\n", p.name);
        }
        if let (Some(first), Some(grasp)) = (r.tolerances.first(), &r.grasp_tolerance) {
            s += &format!(
                "\nRollouts that never grasped at the {} setting, by what their closest approach to the pick \
                 missed ({} mm / {}°):\n\n| policy | never grasped | position only | yaw only | both |\n\
                 |---|---|---|---|---|\n",
                first.name, grasp.position_mm, grasp.yaw_deg
            );
            for p in &r.policies {
                let missed: Vec<(bool, bool)> = p
                    .tasks
                    .iter()
                    .flat_map(|t| &t.rollouts)
                    .filter(|o| o.settings.first().is_some_and(|x| x.ending == crate::rollout::Ending::NotGrasped))
                    .filter_map(|o| o.closest_to_pick)
                    .map(|c| (c.position_mm > grasp.position_mm, c.yaw_deg > grasp.yaw_deg))
                    .collect();
                let n = |want: (bool, bool)| missed.iter().filter(|&&m| m == want).count();
                s += &format!(
                    "| {} | {} | {} | {} | {} |\n",
                    p.name,
                    missed.len(),
                    n((true, false)),
                    n((false, true)),
                    n((true, true))
                );
            }
        }
    }
    s += "\n## How rollouts ended\n\nLater than the expert: placements at a frame after the recorded expert's \
          release frame.\n\n| policy | setting | endings | later than the expert |\n|---|---|---|---|\n";
    for p in &r.policies {
        for (i, x) in p.settings.iter().enumerate() {
            let e: Vec<String> = x.endings.iter().map(|(k, n)| format!("{k} {n}")).collect();
            let late = p
                .tasks
                .iter()
                .flat_map(|t| &t.rollouts)
                .filter(|o| {
                    let placed = o.settings.get(i).filter(|s| s.success).and_then(|s| s.frame);
                    matches!((placed, o.expert_release_frame), (Some(f), Some(x)) if f > x)
                })
                .count();
            s += &format!("| {} | {} | {} | {late} |\n", p.name, x.tolerance, e.join(", "));
        }
    }
    if let Some(p) = r.policies.first() {
        s += &format!(
            "\n## Per task ({})\n\n| task | class | {} |\n|---|---|{}\n",
            p.name,
            r.tolerances.iter().map(|t| t.name.as_str()).collect::<Vec<_>>().join(" | "),
            "---|".repeat(r.tolerances.len())
        );
        for t in &p.tasks {
            let v: Vec<String> = t.success.iter().map(|&x| pct(x)).collect();
            s += &format!("| {} | {} | {} |\n", t.task_index, t.design_class, v.join(" | "));
        }
    }
    s += &crate::wall::markdown(r);
    s += "\nPlots: `eval-success.png` (per test task, one panel per setting: each rollout's success as a marker \
          and the task's success rate as a curve, one colour per policy) and `eval-errors.png` (histograms of the closest-approach \
          position and yaw errors, tolerances as vertical lines).\n";
    if r.mode == LoopMode::ClosedLoop {
        s += "\nFrames: `frames.md` (the first rollout of the first task at the first setting, each policy's \
              rendered frames beside the recorded trial's).\n";
    }
    for w in &r.warnings {
        s += &format!("\n> {w}\n");
    }
    s
}
