//! Hyper-parameter search over the ranges of the paper's Table 1.
//!
//! [`SearchSpace`] holds the ranges (meta-batch 3–8, inner steps 1–5, inner
//! learning rate 1e-4–5e-3, outer learning rate 1e-4–1e-3, first order on or
//! off, position and orientation weights 0.1–1.5); a TOML file can override
//! them. [`SearchSpace::sample`] draws the trials' values as a Latin hypercube
//! from a stream derived from the seed: each dimension's range is cut into as
//! many equal strata as there are trials and every stratum is used once, learning
//! rates stratified on a log scale, integers inclusive, `first_order` from the
//! allowed choices. Real values are rounded to three significant digits so that
//! the CSV, the TOML and the trained config hold the same numbers.
//!
//! [`tune()`] loads the dataset once and trains every trial from it with
//! [`train_with_data`] into `OUT/trial-NNN/` (a normal run folder: metrics, plot,
//! checkpoints), all with the same seed, so every trial starts from the same
//! initial weights and is validated on the same frames.
//!
//! **Score.** A trial's own `val_query_loss` includes the pose loss with the
//! trial's sampled weights, so it cannot compare trials that differ in those
//! weights. The score is therefore the validation query loss after adaptation
//! (the trial's inner loop on each validation task's support set) under a fixed
//! objective: BC plus the pose loss with Table 1's weights (1.482, 1.054), on the
//! final parameters. Lower is better; a trial that diverged scores NaN and ranks
//! last. With Table 1's weights the score equals the trial's last
//! `val_query_loss`.
//!
//! Outputs: `OUT/tune.json` (seed, trials, space, base config, dataset hash and
//! the sampled values), `OUT/trial-NNN/result.json` when a trial is done,
//! `OUT/results.csv` (ranked, rewritten after every trial) and `OUT/best.toml`
//! (the best trial's full config, usable with `trainer train --config`).
//! `resume` reuses finished trials, continues an interrupted one from its last
//! checkpoint and runs the rest; the results equal an uninterrupted search's.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context, Result};
use candle_core::Device;
use indicatif::{ProgressBar, ProgressStyle};
use serde::{Deserialize, Deserializer, Serialize, Serializer};

use crate::config::{ConfigError, Mode, TrainConfig};
use crate::data::TrainingData;
use crate::fk::TensorFk;
use crate::loss::Loss;
use crate::maml::Learner;
use crate::run::RunDir;
use crate::stop::Diverged;
use crate::train::{check_data, train_with_data, validation_loss, TrainOptions};
use bricklay_schema::files::write_atomic;
use bricklay_schema::splitmix::SplitMix64;

const TAG_TUNE: u64 = 0x7E5EA;
/// The most trials one search runs.
pub const MAX_TRIALS: usize = 10_000;
/// Significant digits of the sampled real values.
const DIGITS: usize = 3;
/// The columns of `results.csv`.
pub const CSV_HEADER: &str = "rank,trial,meta_batch,inner_steps,inner_lr,outer_lr,first_order,position_weight,\
orientation_weight,score,val_query_loss,seconds";

/// The ranges searched (inclusive), Table 1 of the paper by default.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SearchSpace {
    /// Tasks per meta-step, `[lo, hi]`.
    pub meta_batch: [usize; 2],
    /// Inner-loop SGD steps, `[lo, hi]`.
    pub inner_steps: [usize; 2],
    /// Inner-loop learning rate, `[lo, hi]`, sampled log-uniformly.
    pub inner_lr: [f64; 2],
    /// Outer-loop (Adam) learning rate, `[lo, hi]`, sampled log-uniformly.
    pub outer_lr: [f64; 2],
    /// The choices of `first_order` (`[true]` fixes it).
    pub first_order: Vec<bool>,
    /// Weight of the TCP position error, `[lo, hi]`.
    pub position_weight: [f64; 2],
    /// Weight of the TCP orientation error, `[lo, hi]`.
    pub orientation_weight: [f64; 2],
}

impl Default for SearchSpace {
    fn default() -> Self {
        Self {
            meta_batch: [3, 8],
            inner_steps: [1, 5],
            inner_lr: [1e-4, 5e-3],
            outer_lr: [1e-4, 1e-3],
            first_order: vec![true, false],
            position_weight: [0.1, 1.5],
            orientation_weight: [0.1, 1.5],
        }
    }
}

/// The values of one trial (the rest of its config is the base config's).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrialParams {
    /// Tasks per meta-step ([`TrainConfig::meta_batch`]).
    pub meta_batch: usize,
    /// Inner-loop SGD steps ([`TrainConfig::inner_steps`]).
    pub inner_steps: usize,
    /// Inner-loop learning rate ([`TrainConfig::inner_lr`]).
    pub inner_lr: f64,
    /// Outer-loop Adam learning rate ([`TrainConfig::outer_lr`]).
    pub outer_lr: f64,
    /// First-order MAML or second order ([`TrainConfig::first_order`]).
    pub first_order: bool,
    /// Weight of the TCP position error ([`TrainConfig::position_weight`]).
    pub position_weight: f64,
    /// Weight of the TCP orientation error ([`TrainConfig::orientation_weight`]).
    pub orientation_weight: f64,
}

impl TrialParams {
    /// `base` with this trial's values.
    pub fn apply(&self, base: &TrainConfig) -> TrainConfig {
        TrainConfig {
            meta_batch: self.meta_batch,
            inner_steps: self.inner_steps,
            inner_lr: self.inner_lr,
            outer_lr: self.outer_lr,
            first_order: self.first_order,
            position_weight: self.position_weight,
            orientation_weight: self.orientation_weight,
            ..base.clone()
        }
    }
}

fn int_range(field: &str, r: [usize; 2], lo: usize, hi: usize) -> Result<(), ConfigError> {
    if !(lo <= r[0] && r[0] <= r[1] && r[1] <= hi) {
        return Err(ConfigError::new(
            format!("search.{field}"),
            format!("[{}, {}]", r[0], r[1]),
            format!("[lo, hi] with {lo} <= lo <= hi <= {hi}"),
        ));
    }
    Ok(())
}

fn real_range(field: &str, r: [f64; 2], lo_open: bool, lo: f64, hi: f64) -> Result<(), ConfigError> {
    let above = |v: f64| if lo_open { v > lo } else { v >= lo };
    if !(r.iter().all(|v| v.is_finite()) && above(r[0]) && r[0] <= r[1] && r[1] <= hi) {
        let op = if lo_open { "<" } else { "<=" };
        return Err(ConfigError::new(
            format!("search.{field}"),
            format!("[{}, {}]", r[0], r[1]),
            format!("[lo, hi] with {lo} {op} lo <= hi <= {hi}"),
        ));
    }
    Ok(())
}

/// `v` rounded to [`DIGITS`] significant digits, kept within `[lo, hi]`.
fn round_sig(v: f64, lo: f64, hi: f64) -> f64 {
    let r: f64 = format!("{:.*e}", DIGITS - 1, v).parse().unwrap_or(v);
    r.clamp(lo, hi)
}

/// One stratified draw per trial in `[0, 1)`: stratum `perm[i]` for trial `i`.
fn strata(n: usize, rng: &mut SplitMix64) -> Vec<f64> {
    let mut perm: Vec<usize> = (0..n).collect();
    rng.shuffle(&mut perm);
    perm.into_iter().map(|s| (s as f64 + rng.next_f64()) / n as f64).collect()
}

impl SearchSpace {
    /// Parse a TOML space; missing keys keep the defaults, unknown keys are refused.
    pub fn from_toml(text: &str) -> Result<Self, String> {
        toml::from_str(text).map_err(|e| e.to_string())
    }

    /// The space as TOML, every range written (what [`Self::from_toml`] reads back).
    pub fn to_toml(&self) -> String {
        toml::to_string(self).expect("a search space serialises")
    }

    /// Check every range: ordered, and inside what [`TrainConfig::validate`] allows.
    pub fn validate(&self) -> Result<(), ConfigError> {
        int_range("meta_batch", self.meta_batch, 1, 256)?;
        int_range("inner_steps", self.inner_steps, 1, 20)?;
        real_range("inner_lr", self.inner_lr, true, 0.0, 1.0)?;
        real_range("outer_lr", self.outer_lr, true, 0.0, 1.0)?;
        if self.first_order.is_empty() {
            return Err(ConfigError::new("search.first_order", "[]", "one or both of true, false"));
        }
        real_range("position_weight", self.position_weight, false, 0.0, 100.0)?;
        real_range("orientation_weight", self.orientation_weight, false, 0.0, 100.0)?;
        Ok(())
    }

    /// `n` trials as a Latin hypercube, a pure function of `(self, n, seed)`.
    pub fn sample(&self, n: usize, seed: u64) -> Vec<TrialParams> {
        if n == 0 {
            return Vec::new();
        }
        let mut rng = SplitMix64::derive(seed, &[TAG_TUNE]);
        let int = |r: [usize; 2], u: f64| (r[0] + (u * (r[1] - r[0] + 1) as f64) as usize).min(r[1]);
        let lin = |r: [f64; 2], u: f64| round_sig(r[0] + u * (r[1] - r[0]), r[0], r[1]);
        let log = |r: [f64; 2], u: f64| round_sig((r[0].ln() + u * (r[1].ln() - r[0].ln())).exp(), r[0], r[1]);
        let meta_batch = strata(n, &mut rng);
        let inner_steps = strata(n, &mut rng);
        let inner_lr = strata(n, &mut rng);
        let outer_lr = strata(n, &mut rng);
        let first_order = strata(n, &mut rng);
        let position_weight = strata(n, &mut rng);
        let orientation_weight = strata(n, &mut rng);
        let choices = &self.first_order;
        (0..n)
            .map(|i| TrialParams {
                meta_batch: int(self.meta_batch, meta_batch[i]),
                inner_steps: int(self.inner_steps, inner_steps[i]),
                inner_lr: log(self.inner_lr, inner_lr[i]),
                outer_lr: log(self.outer_lr, outer_lr[i]),
                first_order: choices[((first_order[i] * choices.len() as f64) as usize).min(choices.len() - 1)],
                position_weight: lin(self.position_weight, position_weight[i]),
                orientation_weight: lin(self.orientation_weight, orientation_weight[i]),
            })
            .collect()
    }
}

/// What to search, on what, into where.
#[derive(Debug, Clone)]
pub struct TuneOptions {
    /// The dataset folder, loaded once for every trial.
    pub dataset: PathBuf,
    /// The search folder (`tune.json`, `results.csv`, `best.toml`, `trial-NNN/`).
    pub out: PathBuf,
    /// Every trial's config outside the searched values (including `epochs`).
    pub base: TrainConfig,
    /// The ranges searched (validated first).
    pub space: SearchSpace,
    /// Number of trials (1 ..= [`MAX_TRIALS`]).
    pub trials: usize,
    /// Seeds the sampler and every trial's training.
    pub seed: u64,
    /// Continue the search in `out`.
    pub resume: bool,
    /// Where decoded frames are cached (none: decode every search).
    pub cache_dir: Option<PathBuf>,
    /// Show a progress bar over the trials on stderr.
    pub progress: bool,
    /// Train on CUDA device 0.
    pub cuda: bool,
}

fn ser_f32<S: Serializer>(v: &f32, s: S) -> std::result::Result<S::Ok, S::Error> {
    if v.is_finite() {
        s.serialize_some(v)
    } else {
        s.serialize_none()
    }
}

fn de_f32<'de, D: Deserializer<'de>>(d: D) -> std::result::Result<f32, D::Error> {
    Ok(Option::<f32>::deserialize(d)?.unwrap_or(f32::NAN))
}

/// The outcome of one trial (`trial-NNN/result.json`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TrialResult {
    /// The trial's number (0-based: the `NNN` of `trial-NNN`).
    pub trial: usize,
    /// The trial's sampled values.
    pub params: TrialParams,
    /// Validation query loss after adaptation under the fixed objective (see the module docs); NaN: diverged.
    #[serde(serialize_with = "ser_f32", deserialize_with = "de_f32")]
    pub score: f32,
    /// The trial's last `val_query_loss` (its own pose weights).
    #[serde(serialize_with = "ser_f32", deserialize_with = "de_f32")]
    pub val_query_loss: f32,
    /// Wall-clock seconds of training and scoring (of the last process that worked on it).
    pub seconds: f64,
}

/// What a search did.
#[derive(Debug, Clone)]
pub struct TuneSummary {
    /// Best first.
    pub ranked: Vec<TrialResult>,
    /// The best trial's full config (`best.toml`).
    pub best_config: TrainConfig,
    /// Trials taken from a previous run (`resume`).
    pub reused: usize,
    /// Warnings (also printed to stderr when they arose).
    pub warnings: Vec<String>,
}

/// The fixed scoring objective for a trial's config: BC + pose loss with Table 1's weights.
pub fn score_config(cfg: &TrainConfig) -> TrainConfig {
    let table1 = TrainConfig::default();
    TrainConfig {
        pose_loss: true,
        position_weight: table1.position_weight,
        orientation_weight: table1.orientation_weight,
        ..cfg.clone()
    }
}

/// `tune.json`.
#[derive(Debug, Clone, Serialize, Deserialize)]
struct Manifest {
    format: String,
    trainer_version: String,
    seed: u64,
    trials: usize,
    space: SearchSpace,
    base: TrainConfig,
    dataset_content_hash: String,
    sampled: Vec<TrialParams>,
}

/// The folder of trial `k`.
pub fn trial_dir(out: &Path, k: usize) -> PathBuf {
    out.join(format!("trial-{k:03}"))
}

/// Best first: lower score, NaN last, ties by trial number.
pub fn rank(results: &mut [TrialResult]) {
    results.sort_by(|a, b| {
        a.score
            .is_nan()
            .cmp(&b.score.is_nan())
            .then(a.score.partial_cmp(&b.score).unwrap_or(std::cmp::Ordering::Equal))
            .then(a.trial.cmp(&b.trial))
    });
}

/// `results.csv` of ranked results.
pub fn results_csv(ranked: &[TrialResult]) -> String {
    let mut s = format!("{CSV_HEADER}\n");
    for (i, r) in ranked.iter().enumerate() {
        let p = &r.params;
        s.push_str(&format!(
            "{},{},{},{},{},{},{},{},{},{},{},{:.2}\n",
            i + 1,
            r.trial,
            p.meta_batch,
            p.inner_steps,
            p.inner_lr,
            p.outer_lr,
            p.first_order,
            p.position_weight,
            p.orientation_weight,
            r.score,
            r.val_query_loss,
            r.seconds
        ));
    }
    s
}

/// The ranked results as a text table (best first).
pub fn results_table(ranked: &[TrialResult]) -> String {
    let mut s = format!(
        "{:>4} {:>5} {:>10} {:>11} {:>9} {:>9} {:>11} {:>8} {:>8} {:>10} {:>10} {:>8}\n",
        "rank",
        "trial",
        "meta_batch",
        "inner_steps",
        "inner_lr",
        "outer_lr",
        "first_order",
        "pos_w",
        "ori_w",
        "score",
        "val_query",
        "seconds"
    );
    for (i, r) in ranked.iter().enumerate() {
        let p = &r.params;
        s.push_str(&format!(
            "{:>4} {:>5} {:>10} {:>11} {:>9} {:>9} {:>11} {:>8} {:>8} {:>10.5} {:>10.5} {:>8.1}\n",
            i + 1,
            r.trial,
            p.meta_batch,
            p.inner_steps,
            p.inner_lr,
            p.outer_lr,
            p.first_order,
            p.position_weight,
            p.orientation_weight,
            r.score,
            r.val_query_loss,
            r.seconds
        ));
    }
    s
}

fn first_difference(a: &str, b: &str) -> String {
    a.lines().zip(b.lines()).find(|(x, y)| x != y).map(|(x, y)| format!("`{y}`, not `{x}`")).unwrap_or_default()
}

/// Check that a resumed search is the one in `tune.json` (the dataset aside).
fn check_manifest(m: &Manifest, new: &Manifest, path: &Path) -> Result<()> {
    let p = path.display();
    if m.trials != new.trials {
        bail!("--resume: {p} was started with --trials {}, not {}", m.trials, new.trials);
    }
    if m.seed != new.seed {
        bail!("--resume: {p} was started with --seed {}, not {}", m.seed, new.seed);
    }
    if m.space != new.space {
        bail!(
            "--resume: {p} was started with another search space: {}",
            first_difference(&new.space.to_toml(), &m.space.to_toml())
        );
    }
    if m.base != new.base {
        bail!(
            "--resume: {p} was started with another base config: {}",
            first_difference(&new.base.to_toml(), &m.base.to_toml())
        );
    }
    if m.sampled != new.sampled {
        bail!("--resume: {p} holds other sampled trials than this trainer version samples");
    }
    Ok(())
}

fn read_result(dir: &Path) -> Option<TrialResult> {
    serde_json::from_str(&std::fs::read_to_string(dir.join("result.json")).ok()?).ok()
}

/// The search's progress bar over its trials (hidden without `progress`).
fn trials_bar(opts: &TuneOptions) -> ProgressBar {
    let bar = if opts.progress { ProgressBar::new(opts.trials as u64) } else { ProgressBar::hidden() };
    bar.set_style(
        ProgressStyle::with_template("{elapsed_precise} [{bar:30}] {pos}/{len} trials (eta {eta}) {msg}")
            .expect("a valid template")
            .progress_chars("=> "),
    );
    bar.tick();
    bar
}

/// The warnings a search starts with, each also printed: a resumed search on a
/// dataset of another content hash, pose weights sampled without the pose loss.
fn start_warnings(opts: &TuneOptions, previous: Option<&Manifest>, data: &TrainingData) -> Vec<String> {
    let mut warnings = Vec::new();
    if let Some(m) = previous.filter(|m| m.dataset_content_hash != data.content_hash) {
        let w = format!(
            "warning: the dataset's content hash {} differs from the search's {} (resuming anyway)",
            data.content_hash, m.dataset_content_hash
        );
        eprintln!("{w}");
        warnings.push(w);
    }
    if !opts.base.pose_loss {
        let w = "warning: pose_loss = false: the sampled pose weights do not change training".to_string();
        eprintln!("{w}");
        warnings.push(w);
    }
    warnings
}

/// Run a search. Every check of the inputs happens before the first trial.
pub fn tune(opts: &TuneOptions) -> Result<TuneSummary> {
    let (sampled, configs) = check_options(opts)?;
    let manifest_path = opts.out.join("tune.json");
    let previous = previous_search(opts, &manifest_path)?;
    let mut manifest = Manifest {
        format: "bricklay-trainer tune".into(),
        trainer_version: env!("CARGO_PKG_VERSION").into(),
        seed: opts.seed,
        trials: opts.trials,
        space: opts.space.clone(),
        base: opts.base.clone(),
        dataset_content_hash: String::new(),
        sampled: sampled.clone(),
    };
    if let Some(m) = &previous {
        check_manifest(m, &manifest, &manifest_path)?;
    }
    let data = TrainingData::load_for(&opts.dataset, &opts.base, opts.cache_dir.as_deref())?;
    let policy = check_data(&data, &opts.base)?;
    manifest.dataset_content_hash = data.content_hash.clone();
    let mut warnings = start_warnings(opts, previous.as_ref(), &data);
    let device = if opts.cuda { Device::new_cuda(0).context("--cuda")? } else { Device::Cpu };
    std::fs::create_dir_all(&opts.out).with_context(|| format!("creating {}", opts.out.display()))?;
    write_atomic(&manifest_path, &(serde_json::to_string_pretty(&manifest)? + "\n"))?;

    let bar = trials_bar(opts);
    let trials = Trials { opts, data: &data, policy: &policy, device: &device, bar: &bar };
    let mut results: Vec<TrialResult> = Vec::new();
    let mut reused = 0;
    for (k, (params, cfg)) in sampled.iter().zip(&configs).enumerate() {
        let dir = trial_dir(&opts.out, k);
        let done = read_result(&dir).filter(|r| opts.resume && r.trial == k && r.params == *params);
        let result = match done {
            Some(r) => {
                reused += 1;
                r
            }
            None => trials.run(k, params, cfg, &dir, &mut warnings)?,
        };
        results.push(result);
        let mut ranked = results.clone();
        rank(&mut ranked);
        write_atomic(&opts.out.join("results.csv"), results_csv(&ranked))?;
        bar.set_message(format!("best {:.5} (trial {})", ranked[0].score, ranked[0].trial));
        bar.inc(1);
    }
    bar.finish_and_clear();
    rank(&mut results);
    let best = results[0];
    if best.score.is_nan() {
        let w = "warning: every trial diverged (score NaN); best.toml is trial 0's config".to_string();
        eprintln!("{w}");
        warnings.push(w);
    }
    let best_config = best.params.apply(&opts.base);
    let header = format!(
        "# The best of {} trials of `trainer tune` (seed {}): trial {}, score {} (validation query loss \
         after adaptation, BC + pose loss with Table 1's weights).\n",
        opts.trials, opts.seed, best.trial, best.score
    );
    write_atomic(&opts.out.join("best.toml"), &(header + &best_config.to_toml()))?;
    Ok(TuneSummary { ranked: results, best_config, reused, warnings })
}

/// Refuse a search that cannot run; the trials' sampled values and configs.
fn check_options(opts: &TuneOptions) -> Result<(Vec<TrialParams>, Vec<TrainConfig>)> {
    bricklay_schema::files::refuse_inside_dataset(&opts.out, "the tune folder (--out)")?;
    if opts.trials == 0 || opts.trials > MAX_TRIALS {
        return Err(ConfigError::new("--trials", opts.trials, format!("1 ..= {MAX_TRIALS}")).into());
    }
    opts.space.validate()?;
    opts.base.validate()?;
    if opts.base.mode != Mode::Maml {
        return Err(ConfigError::new(
            "mode",
            format!("\"{}\"", opts.base.mode.as_str()),
            "\"maml\" (the searched values are MAML's)",
        )
        .into());
    }
    let sampled = opts.space.sample(opts.trials, opts.seed);
    let configs: Vec<TrainConfig> = sampled.iter().map(|p| p.apply(&opts.base)).collect();
    for (k, c) in configs.iter().enumerate() {
        c.validate().with_context(|| format!("trial {k}"))?;
    }
    Ok((sampled, configs))
}

/// With `--resume`, the manifest of the search being continued; without it,
/// `--out` must be empty.
fn previous_search(opts: &TuneOptions, manifest_path: &Path) -> Result<Option<Manifest>> {
    if opts.resume {
        let text = bricklay_schema::bounded::read_regular_text(manifest_path, crate::config::MAX_CONFIG_BYTES)
            .with_context(|| {
                format!("--resume: no search in {} (reading {})", opts.out.display(), manifest_path.display())
            })?;
        let m: Manifest =
            serde_json::from_str(&text).with_context(|| format!("parsing {}", manifest_path.display()))?;
        return Ok(Some(m));
    }
    if std::fs::read_dir(&opts.out).map(|mut d| d.next().is_some()).unwrap_or(false) {
        bail!("{} is not empty: pass --resume to continue a search, or choose another --out", opts.out.display());
    }
    Ok(None)
}

/// What every trial of a search shares.
struct Trials<'a> {
    opts: &'a TuneOptions,
    data: &'a TrainingData,
    policy: &'a crate::model::Policy,
    device: &'a Device,
    bar: &'a ProgressBar,
}

impl Trials<'_> {
    /// Train and score trial `k` (`params`, config `cfg`) in `dir`. A trial
    /// that diverged scores NaN (with a warning) and ranks last.
    fn run(
        &self,
        k: usize,
        params: &TrialParams,
        cfg: &TrainConfig,
        dir: &Path,
        warnings: &mut Vec<String>,
    ) -> Result<TrialResult> {
        let (opts, data) = (self.opts, self.data);
        let started = Instant::now();
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        write_atomic(&dir.join("config.toml"), cfg.to_toml())?;
        let train_opts = TrainOptions {
            dataset: opts.dataset.clone(),
            out: dir.to_path_buf(),
            config: cfg.clone(),
            seed: opts.seed,
            resume: opts.resume && RunDir::new(dir).latest().is_some(),
            cache_dir: None,
            progress: false,
            cuda: opts.cuda,
        };
        let (score, val_query_loss) = match train_with_data(&train_opts, data) {
            Ok(summary) => (
                score_trial(data, cfg, opts.seed, self.policy, dir, self.device)
                    .with_context(|| format!("scoring trial {k}"))?,
                summary.metrics.last().map_or(f32::NAN, |m| m.val_query_loss),
            ),
            // A diverged trial stopped at its last good checkpoint; it scores NaN and ranks last.
            Err(e) if e.downcast_ref::<Diverged>().is_some() => {
                let w = format!("warning: trial {k}: {e}");
                self.bar.suspend(|| eprintln!("{w}"));
                warnings.push(w);
                (f32::NAN, f32::NAN)
            }
            Err(e) => return Err(e.context(format!("trial {k}"))),
        };
        let r =
            TrialResult { trial: k, params: *params, score, val_query_loss, seconds: started.elapsed().as_secs_f64() };
        write_atomic(&dir.join("result.json"), &(serde_json::to_string_pretty(&r)? + "\n"))?;
        Ok(r)
    }
}

/// The score of a trained trial: its last checkpoint under the fixed objective.
fn score_trial(
    data: &TrainingData,
    cfg: &TrainConfig,
    seed: u64,
    policy: &crate::model::Policy,
    dir: &Path,
    device: &Device,
) -> Result<f32> {
    let run = RunDir::new(dir);
    let params = run.open(run.choose(None)?)?.load(policy, device)?.policy;
    let fk = || TensorFk::new(&data.robot);
    let mut learner = Learner::new(policy.clone(), Loss::new(cfg, fk(), &data.norm.action), cfg);
    // Scoring takes no meta-gradient: first-order adaptation gives the same adapted values.
    learner.first_order = true;
    let score_loss = Loss::new(&score_config(cfg), fk(), &data.norm.action);
    validation_loss(data, cfg, seed, &learner, &score_loss, &params, device)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn samples_respect_every_range_and_are_deterministic() {
        let space = SearchSpace::default();
        space.validate().unwrap();
        for n in [1, 2, 7, 16, 100] {
            let a = space.sample(n, 3);
            assert_eq!(a.len(), n);
            assert_eq!(a, space.sample(n, 3));
            assert_ne!(a, space.sample(n, 4));
            for p in &a {
                assert!((3..=8).contains(&p.meta_batch), "{p:?}");
                assert!((1..=5).contains(&p.inner_steps), "{p:?}");
                assert!((1e-4..=5e-3).contains(&p.inner_lr), "{p:?}");
                assert!((1e-4..=1e-3).contains(&p.outer_lr), "{p:?}");
                assert!((0.1..=1.5).contains(&p.position_weight), "{p:?}");
                assert!((0.1..=1.5).contains(&p.orientation_weight), "{p:?}");
                // Three significant digits: the decimal text is the value.
                for v in [p.inner_lr, p.outer_lr, p.position_weight, p.orientation_weight] {
                    assert_eq!(format!("{:.2e}", v).parse::<f64>().unwrap(), v);
                }
                p.apply(&TrainConfig::default()).validate().unwrap();
            }
        }
        // A Latin hypercube: with as many trials as values, every integer value
        // appears equally often, and each real range's strata are each hit once.
        let a = space.sample(60, 11);
        for v in 3..=8 {
            assert_eq!(a.iter().filter(|p| p.meta_batch == v).count(), 10, "meta_batch {v}");
        }
        for v in 1..=5 {
            assert_eq!(a.iter().filter(|p| p.inner_steps == v).count(), 12, "inner_steps {v}");
        }
        assert_eq!(a.iter().filter(|p| p.first_order).count(), 30);
        let mut strata: Vec<usize> =
            a.iter().map(|p| ((p.outer_lr / 1e-4).ln() / 10f64.ln() * 60.0).floor() as usize).collect();
        strata.sort();
        // Rounding to three digits can move a value across a stratum edge; allow a few.
        let misses = strata.iter().enumerate().filter(|(i, s)| *i != (**s).min(59)).count();
        assert!(misses <= 6, "log strata of outer_lr: {strata:?}");
        // Log-uniform: about half the inner learning rates lie below the geometric mean.
        let mid = (1e-4f64 * 5e-3).sqrt();
        let below = a.iter().filter(|p| p.inner_lr < mid).count();
        assert!((29..=31).contains(&below), "{below} of 60 below the geometric mean");
    }

    #[test]
    fn fixed_ranges_and_single_choices_are_kept() {
        let space = SearchSpace {
            meta_batch: [4, 4],
            inner_steps: [2, 2],
            inner_lr: [0.002, 0.002],
            outer_lr: [0.0005, 0.0005],
            first_order: vec![false],
            position_weight: [0.0, 0.0],
            orientation_weight: [1.0, 1.0],
        };
        space.validate().unwrap();
        for p in space.sample(5, 0) {
            let want = TrialParams {
                meta_batch: 4,
                inner_steps: 2,
                inner_lr: 0.002,
                outer_lr: 0.0005,
                first_order: false,
                position_weight: 0.0,
                orientation_weight: 1.0,
            };
            assert_eq!(p, want);
        }
    }

    #[test]
    fn bad_ranges_name_field_value_and_allowed() {
        let check = |toml: &str, field: &str, value: &str| {
            let e = SearchSpace::from_toml(toml).unwrap().validate().unwrap_err();
            assert_eq!(e.field, field, "{toml}");
            assert_eq!(e.value, value, "{toml}");
            assert!(e.to_string().contains("lo <= hi") || field == "search.first_order", "{e}");
        };
        check("meta_batch = [8, 3]", "search.meta_batch", "[8, 3]");
        check("meta_batch = [0, 3]", "search.meta_batch", "[0, 3]");
        check("inner_steps = [1, 21]", "search.inner_steps", "[1, 21]");
        check("inner_lr = [0.0, 0.001]", "search.inner_lr", "[0, 0.001]");
        check("outer_lr = [0.01, 0.001]", "search.outer_lr", "[0.01, 0.001]");
        check("first_order = []", "search.first_order", "[]");
        check("position_weight = [-0.1, 1.0]", "search.position_weight", "[-0.1, 1]");
        check("orientation_weight = [0.1, 200.0]", "search.orientation_weight", "[0.1, 200]");
        let e = SearchSpace::from_toml("inner_lr = [0.0, 0.001]").unwrap().validate().unwrap_err();
        assert!(e.to_string().contains("0 < lo <= hi <= 1"), "{e}");
        assert!(SearchSpace::from_toml("batch = [1, 2]").unwrap_err().contains("batch"));
        let d = SearchSpace::default();
        assert_eq!(SearchSpace::from_toml(&d.to_toml()).unwrap(), d);
        assert_eq!(SearchSpace::from_toml("").unwrap(), d);
    }

    #[test]
    fn ranking_puts_nan_last_and_breaks_ties_by_trial() {
        let p = SearchSpace::default().sample(1, 0)[0];
        let r = |trial, score| TrialResult { trial, params: p, score, val_query_loss: score, seconds: 1.0 };
        let mut v = vec![r(0, f32::NAN), r(1, 0.5), r(2, 0.2), r(3, 0.5)];
        rank(&mut v);
        assert_eq!(v.iter().map(|r| r.trial).collect::<Vec<_>>(), [2, 1, 3, 0]);
        let csv = results_csv(&v);
        assert!(csv.starts_with(&format!("{CSV_HEADER}\n1,2,")), "{csv}");
        assert!(csv.lines().nth(4).unwrap().starts_with("4,0,"), "{csv}");
        let json = serde_json::to_string(&v[3]).unwrap();
        assert!(json.contains("\"score\":null"), "{json}");
        assert!(serde_json::from_str::<TrialResult>(&json).unwrap().score.is_nan());
    }
}
