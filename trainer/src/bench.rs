//! `trainer bench`: wall-clock and CPU seconds per meta-step of a training
//! config on synthetic data of its exact shapes, through the same code path as
//! training ([`crate::maml::meta_step`]: sampling, batching, inner loop,
//! meta-gradient, Adam).
//!
//! The synthetic dataset has `2 × meta_batch` train tasks of
//! `support + query` episodes of [`EPISODE_LEN`] frames (random RGB-D bytes at
//! 128 × 72 / `image_downscale`, random low-dimensional rows); the robot is the
//! IRB 2600-12/1.85. `bench/maml_step.py` is the same step in PyTorch and
//! `bench/trainer_compare.sh` runs both.

use std::io::Write;
use std::time::Instant;

use anyhow::{Context, Result};
use bricklay_schema::robot::RobotDescription;
use bricklay_schema::Split;
use candle_core::{DType, Device, Var};
use serde::Serialize;

use crate::config::TrainConfig;
use crate::data::{EpisodeData, Frames, TaskData, TrainingData, CHANNELS};
use crate::fk::TensorFk;
use crate::inputs::{FeatureNorm, Normaliser, LOW_DIM};
use crate::loss::Loss;
use crate::maml::{meta_step, with_second_order_grads, Adam, Learner};
use crate::model::Policy;
use bricklay_schema::splitmix::SplitMix64;

/// Frames per synthetic episode.
pub const EPISODE_LEN: usize = 32;
/// Full image size of the synthetic camera (the paper preset's).
pub const WIDTH: usize = 128;
/// Full image height of the synthetic camera (pixels).
pub const HEIGHT: usize = 72;

/// What to measure.
#[derive(Debug, Clone)]
pub struct BenchOptions {
    /// The training config whose meta-step is timed (validated first).
    pub config: TrainConfig,
    /// Timed meta-steps.
    pub steps: usize,
    /// Untimed meta-steps first.
    pub warmup: usize,
    /// Seed of the synthetic data, the initialisation and the task sampling.
    pub seed: u64,
}

/// What was measured.
#[derive(Debug, Clone, Serialize)]
pub struct BenchReport {
    /// What was measured, e.g. `bricklay-trainer 0.1.0 (candle 0.11, CPU)`.
    pub implementation: String,
    /// Threads of rayon's pool (and candle's `get_num_threads`).
    pub threads: usize,
    /// Timed meta-steps.
    pub steps: usize,
    /// Wall-clock seconds of each timed meta-step.
    pub seconds_per_step: Vec<f64>,
    /// Their median (seconds).
    pub median_s: f64,
    /// Process CPU seconds (user + system) per step, where the OS reports them (Linux).
    pub cpu_seconds_per_step: Option<Vec<f64>>,
    /// The median of `cpu_seconds_per_step` (seconds).
    pub median_cpu_s: Option<f64>,
    /// Peak resident set size of the process (Linux), in MiB despite the name.
    pub peak_rss_mb: Option<f64>,
    /// Number of scalar parameters of the policy.
    pub parameters: usize,
}

fn median(v: &[f64]) -> f64 {
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    let n = s.len();
    if n == 0 {
        f64::NAN
    } else if n % 2 == 1 {
        s[n / 2]
    } else {
        (s[n / 2 - 1] + s[n / 2]) / 2.0
    }
}

/// Process CPU seconds from `/proc/self/stat` (None where there is none).
fn cpu_seconds() -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/self/stat").ok()?;
    // Fields after the parenthesised command name; utime and stime are fields 14 and 15.
    let rest = &stat[stat.rfind(')')? + 2..];
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ticks: f64 = f.get(11)?.parse::<f64>().ok()? + f.get(12)?.parse::<f64>().ok()?;
    // USER_HZ is 100 on every Linux ABI candle supports.
    Some(ticks / 100.0)
}

/// Peak resident set size in MiB from `/proc/self/status`.
pub fn peak_rss_mb() -> Option<f64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb / 1024.0)
}

/// A synthetic dataset of the config's shapes (see the module docs).
pub fn synthetic_data(cfg: &TrainConfig, seed: u64) -> TrainingData {
    let (width, height) = (WIDTH / cfg.image_downscale, HEIGHT / cfg.image_downscale);
    let mut rng = SplitMix64::derive(seed, &[0xBE4C]);
    let mut uniform =
        |n: usize, lo: f64, hi: f64| -> Vec<f32> { (0..n).map(|_| (lo + (hi - lo) * rng.next_f64()) as f32).collect() };
    let tasks_n = 2 * cfg.meta_batch;
    let per_task = cfg.support + cfg.query;
    let mut episodes = Vec::new();
    let mut tasks = Vec::new();
    for t in 0..tasks_n {
        let mut ids = Vec::new();
        for _ in 0..per_task {
            let len = EPISODE_LEN;
            ids.push(episodes.len());
            let bytes = uniform(len * CHANNELS * width * height, 0.0, 256.0);
            episodes.push(EpisodeData {
                episode_index: episodes.len() as u64,
                task_index: t as u64,
                len,
                low_dim: uniform(len * LOW_DIM, -1.7, 1.7),
                q: uniform(len * 6, -1.0, 1.0),
                action: uniform(len * 6, -0.02, 0.02),
                action_norm: uniform(len * 6, -1.7, 1.7),
                pixels: Frames::Memory(bytes.into_iter().map(|b| b as u8).collect()),
                brick_index: 0,
                target_pose: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0],
                gripper_closed: vec![false; len],
            });
        }
        tasks.push(TaskData {
            task_index: t as u64,
            split: Split::Train,
            design_class: bricklay_schema::DesignClass::Straight,
            params: [0.0; 8],
            episodes: ids,
        });
    }
    let norm = |n: usize| FeatureNorm { mean: vec![0.0; n], std: vec![1.0; n] };
    TrainingData {
        episodes,
        tasks,
        width,
        height,
        downscale: cfg.image_downscale,
        norm: Normaliser {
            wall_params: norm(8),
            ee_pose: norm(7),
            target_pose: norm(7),
            state: norm(6),
            action: FeatureNorm { mean: vec![0.0; 6], std: vec![0.01; 6] },
        },
        normalised_over: crate::data::NormalisedOver::of(cfg),
        robot: RobotDescription::irb2600_12_185(),
        schema_version: bricklay_schema::meta::SCHEMA_VERSION,
        meta: None,
        content_hash: "synthetic".into(),
        dataset_version: "synthetic".into(),
        from_cache: false,
    }
}

/// The environment `trainer bench` runs under, to be set by a binary while it
/// has one thread (setting variables once threads run is unsound): with
/// `--threads N`, `RAYON_NUM_THREADS=N`, which candle reads for its own loops.
///
/// With a `--config` that asks for second-order MAML it also turns
/// second-order gradients on for the process (the config is read again, with
/// its errors, by [`main`]).
pub fn set_process_env(args: &BenchArgs) {
    if let Some(n) = args.threads.filter(|n| (1..=1024).contains(n)) {
        std::env::set_var("RAYON_NUM_THREADS", n.to_string());
    }
    let second_order = args
        .config
        .as_ref()
        .and_then(|path| std::fs::read_to_string(path).ok())
        .and_then(|text| TrainConfig::from_toml(&text).ok())
        .is_some_and(|c| !c.first_order);
    if second_order {
        // SAFETY: the binary calls this while it has one thread (above).
        unsafe { crate::maml::enable_second_order_grads_for_process() };
    }
}

/// Run the benchmark on rayon's global pool (its size is the thread count).
pub fn run(opts: &BenchOptions) -> Result<BenchReport> {
    crate::runtime::prepare();
    let cfg = &opts.config;
    cfg.validate()?;
    if !(1..=100_000).contains(&opts.steps) {
        anyhow::bail!("--steps {} is out of range (allowed: 1 ..= 100000)", opts.steps);
    }
    if opts.warmup > 100_000 {
        anyhow::bail!("--warmup {} is out of range (allowed: 0 ..= 100000)", opts.warmup);
    }
    let data = synthetic_data(cfg, opts.seed);
    let policy = Policy::new(&cfg.policy, data.width, data.height)
        .map_err(|e| anyhow::anyhow!("`image_downscale` = {}: {e}", cfg.image_downscale))?;
    let learner = Learner::new(policy.clone(), Loss::new(cfg, TensorFk::new(&data.robot), &data.norm.action), cfg);
    let device = Device::Cpu;
    let go = || -> Result<(Vec<f64>, Option<Vec<f64>>)> {
        let mut vars = policy
            .init(opts.seed, DType::F32, &device)?
            .iter()
            .map(Var::from_tensor)
            .collect::<candle_core::Result<Vec<_>>>()?;
        let mut adam = Adam::new(cfg.outer_lr, &vars)?;
        let train = data.tasks_in(Split::Train);
        let mut rng = SplitMix64::derive(opts.seed, &[0xBE4C, 1]);
        let (mut wall, mut cpu) = (Vec::new(), Vec::new());
        for step in 0..opts.warmup + opts.steps {
            let first = (step * cfg.meta_batch) % train.len();
            let tasks: Vec<&TaskData> = (0..cfg.meta_batch).map(|i| train[(first + i) % train.len()]).collect();
            let (t0, c0) = (Instant::now(), cpu_seconds());
            meta_step(&learner, cfg, &data, &tasks, &mut vars, &mut adam, &mut rng, &device)
                .with_context(|| format!("meta-step {step}"))?;
            if step >= opts.warmup {
                wall.push(t0.elapsed().as_secs_f64());
                cpu.push(c0.zip(cpu_seconds()).map(|(a, b)| b - a));
            }
        }
        Ok((wall, cpu.into_iter().collect()))
    };
    let (wall, cpu) = if cfg.first_order { go()? } else { with_second_order_grads(go)? };
    Ok(BenchReport {
        implementation: format!("bricklay-trainer {} (candle 0.11, CPU)", env!("CARGO_PKG_VERSION")),
        threads: rayon::current_num_threads(),
        steps: opts.steps,
        median_s: median(&wall),
        median_cpu_s: cpu.as_deref().map(median),
        seconds_per_step: wall,
        cpu_seconds_per_step: cpu,
        peak_rss_mb: peak_rss_mb(),
        parameters: policy.num_parameters(),
    })
}

/// `trainer bench` arguments.
#[derive(Debug, Clone, clap::Args)]
pub struct BenchArgs {
    /// A TOML config (missing keys take the defaults); default: the default config.
    #[arg(long)]
    pub config: Option<std::path::PathBuf>,
    /// Timed meta-steps.
    #[arg(long, default_value_t = 5)]
    pub steps: usize,
    /// Untimed meta-steps before them.
    #[arg(long, default_value_t = 1)]
    pub warmup: usize,
    /// Threads [default: RAYON_NUM_THREADS, else the number of cores].
    #[arg(long)]
    pub threads: Option<usize>,
    /// Seed of the synthetic data, the initialisation and the task sampling.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Print only the JSON report.
    #[arg(long)]
    pub json: bool,
}

/// `trainer bench`: run, print a summary and the JSON report (last line).
pub fn main(args: BenchArgs) -> Result<()> {
    let config = match &args.config {
        Some(path) => {
            let text = bricklay_schema::bounded::read_regular_text(path, crate::config::MAX_CONFIG_BYTES)
                .with_context(|| format!("reading --config {}", path.display()))?;
            TrainConfig::from_toml(&text).map_err(|e| anyhow::anyhow!("--config {}: {e}", path.display()))?
        }
        None => TrainConfig::default(),
    };
    if let Some(n) = args.threads {
        if !(1..=1024).contains(&n) {
            anyhow::bail!("--threads {n} is out of range (allowed: 1 ..= 1024)");
        }
        // candle sizes its own parallel loops from RAYON_NUM_THREADS, which the
        // binary sets from --threads before any thread starts
        // (`set_process_env`); rayon's pool comes from the builder.
        rayon::ThreadPoolBuilder::new().num_threads(n).build_global().context("--threads: starting the pool")?;
    }
    let report = run(&BenchOptions { config, steps: args.steps, warmup: args.warmup, seed: args.seed })?;
    let mut out = std::io::stdout().lock();
    if !args.json {
        let cpu = report.median_cpu_s.map(|c| format!(", {c:.3} CPU s")).unwrap_or_default();
        let rss = report.peak_rss_mb.map(|m| format!(", peak RSS {m:.0} MiB")).unwrap_or_default();
        writeln!(
            out,
            "{}: {} threads, median of {} meta-steps {:.3} s{cpu}{rss} (steps: {})",
            report.implementation,
            report.threads,
            report.steps,
            report.median_s,
            report.seconds_per_step.iter().map(|s| format!("{s:.3}")).collect::<Vec<_>>().join(" ")
        )
        .context("writing to stdout")?;
    }
    writeln!(out, "{}", serde_json::to_string(&report)?).context("writing to stdout")?;
    Ok(())
}
