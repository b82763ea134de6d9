//! `dataset-gen`: write, validate and inspect bricklay datasets.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{bail, Context};
use clap::{Parser, Subcommand};

use bricklay_dataset_gen::config::{GenerationConfig, Preset};
use bricklay_dataset_gen::generate::{self, RunOptions};
use bricklay_dataset_gen::scheduler::{self, ShardChoice};
use bricklay_schema::synthetic::{write_synthetic, SyntheticOptions};

#[derive(Parser)]
#[command(name = "dataset-gen", version, about = "Generate, validate and inspect bricklay datasets")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

/// `dataset-gen generate`.
#[derive(clap::Args)]
struct GenerateArgs {
    /// A named preset (default: tiny).
    #[arg(long, value_enum, conflicts_with = "config")]
    preset: Option<Preset>,
    /// A TOML config (see --print-config for every key).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Output folder.
    #[arg(long, required_unless_present = "print_config")]
    out: Option<PathBuf>,
    /// Random seed (overrides the config's).
    #[arg(long)]
    seed: Option<u64>,
    /// Worker threads (default: all cores). The output does not depend on it.
    #[arg(long)]
    jobs: Option<usize>,
    /// Generate only shard k of n (e.g. 0/4); join shards with `merge`.
    /// `auto`: the shard of the Slurm job array task (SLURM_ARRAY_TASK_ID,
    /// _MIN, _COUNT) or Kubernetes Indexed Job (JOB_COMPLETION_INDEX, with
    /// --shard-count) this runs in.
    #[arg(long)]
    shard: Option<ShardChoice>,
    /// With --shard auto: the number of shards (a Kubernetes Indexed Job's
    /// completions; under Slurm it must equal the array's task count).
    #[arg(long, requires = "shard")]
    shard_count: Option<usize>,
    /// Also store every frame's depth losslessly: a 16-bit PNG in millimetres
    /// (`observation.images.depth_mm`, config `image.depth_png16`).
    #[arg(long)]
    depth_png16: bool,
    /// Continue an interrupted run in --out.
    #[arg(long)]
    resume: bool,
    /// Replace a non-empty --out.
    #[arg(long)]
    force: bool,
    /// Print the effective config as TOML and exit.
    #[arg(long)]
    print_config: bool,
    /// Where to write the run report (default: beside --out, <name>.run.json).
    #[arg(long)]
    report: Option<PathBuf>,
}

#[derive(Subcommand)]
enum Command {
    /// Generate a dataset: sample wall designs, plan and record the expert trials,
    /// render RGB-D frames, write the LeRobot v3.0 layout.
    Generate(GenerateArgs),
    /// Pictures of one design: the finished wall from the camera and from above
    /// (PNG) and one trial as an animated GIF.
    Preview {
        #[arg(long, value_enum, conflicts_with = "config")]
        preset: Option<Preset>,
        #[arg(long)]
        config: Option<PathBuf>,
        #[arg(long)]
        seed: Option<u64>,
        /// Task index in dataset order.
        #[arg(long, default_value_t = 0)]
        task: usize,
        /// Trial (brick) to animate, 0–14.
        #[arg(long, default_value_t = 7)]
        trial: usize,
        /// Output folder for the pictures.
        #[arg(long, default_value = "preview")]
        out: PathBuf,
    },
    /// Measure IK, trial planning, rendering, settling and end-to-end generation
    /// (medians), as quoted in the README.
    Bench {
        /// Tasks (× 15 trials) of the end-to-end generation workload.
        #[arg(long, default_value_t = 40)]
        tasks: usize,
        /// Worker threads for the generation workload (default: all cores).
        #[arg(long)]
        jobs: Option<usize>,
        /// Print JSON instead of a table.
        #[arg(long)]
        json: bool,
        /// Generate the workload with the lossless 16-bit depth images.
        #[arg(long)]
        depth_png16: bool,
    },
    /// A human summary of a dataset: counts per class and split, episode lengths,
    /// feasibility, settling; optional PNG plots.
    Stats {
        /// The dataset folder.
        dir: PathBuf,
        /// Write design-space.png and episode-lengths.png into this folder.
        #[arg(long)]
        plots: Option<PathBuf>,
    },
    /// Polars SQL over the tables `frames`, `episodes` and `tasks`, e.g.
    /// "SELECT design_class, AVG(length) FROM episodes GROUP BY design_class".
    Query {
        /// The dataset folder.
        dir: PathBuf,
        /// The SQL query.
        sql: String,
        /// Output format.
        #[arg(long, value_enum, default_value = "table")]
        format: bricklay_dataset_gen::query::Format,
        /// Write the result to this file (required for parquet); not inside the
        /// dataset. Written under a temporary name, renamed when complete.
        #[arg(long)]
        output: Option<PathBuf>,
        /// Replace an existing --output file.
        #[arg(long, requires = "output")]
        force: bool,
    },
    /// Join the shards of a sharded run into the single-run dataset.
    Merge {
        /// Output folder; must not exist or be empty. Written beside it under a
        /// temporary name and renamed when complete.
        out: PathBuf,
        /// Shard folders: every shard of one `generate --shard k/n` run.
        #[arg(required = true)]
        shards: Vec<PathBuf>,
    },
    /// One DAgger round: label the states a policy visited in closed loop
    /// (`trainer eval --record-states`) with the expert's corrective increments
    /// and write a child dataset: the parent's episodes plus the relabelled ones.
    Relabel {
        /// The visited-states file (parquet).
        #[arg(long)]
        states: PathBuf,
        /// The dataset the states were visited in (the parent).
        #[arg(long)]
        dataset: PathBuf,
        /// The child dataset's folder; must not exist or be empty. Written
        /// beside it under a temporary name and renamed when complete.
        #[arg(long)]
        out: PathBuf,
        /// Worker threads (default: all cores). The output does not depend on it.
        #[arg(long)]
        jobs: Option<usize>,
        /// How far from the pick's or the target's vertical the expert still
        /// descends straight to it, correcting sideways (mm, 1 ..= 115).
        #[arg(long, default_value_t = 20.0)]
        column_radius_mm: f64,
    },
    /// Check a dataset folder against the bricklay/LeRobot v3.0 contract.
    Validate {
        /// The dataset folder.
        dir: PathBuf,
    },
    /// Write a small synthetic dataset (closed-form motion and images, real layout
    /// and metadata): a fast fixture for tests of readers.
    Synthetic {
        /// Output folder; must not exist or be empty.
        #[arg(long)]
        out: PathBuf,
        /// Number of tasks (at least 1; 3 or more gives train, val and test).
        #[arg(long, default_value_t = 3)]
        tasks: usize,
        /// Trials (episodes) per task.
        #[arg(long, default_value_t = 2)]
        trials: usize,
        /// Frames per episode.
        #[arg(long, default_value_t = 12)]
        frames: usize,
        /// Start a new data file past this many bytes (LeRobot's default: 100 MB).
        #[arg(long, default_value_t = 100_000_000)]
        data_file_bytes: u64,
        /// Also write the lossless 16-bit depth images.
        #[arg(long)]
        depth_png16: bool,
    },
}

fn ensure_empty(dir: &std::path::Path) -> anyhow::Result<()> {
    if dir.exists() {
        let mut entries = std::fs::read_dir(dir).with_context(|| format!("{}: cannot be read", dir.display()))?;
        if entries.next().is_some() {
            bail!("{}: exists and is not empty; choose a new --out folder or remove it", dir.display());
        }
    }
    Ok(())
}

fn load_config(
    preset: Option<Preset>,
    config: Option<&std::path::Path>,
    seed: Option<u64>,
) -> anyhow::Result<GenerationConfig> {
    let mut c = match config {
        Some(path) => {
            let text = bricklay_schema::bounded::read_regular_text(path, MAX_CONFIG_BYTES)?;
            GenerationConfig::from_toml(&text).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?
        }
        None => preset.unwrap_or(Preset::Tiny).config(),
    };
    if let Some(seed) = seed {
        c.seed = seed;
    }
    let origin = config.map(|p| p.display().to_string()).unwrap_or_else(|| "preset".into());
    c.validate().map_err(|e| anyhow::anyhow!("{origin}: {e}"))?;
    Ok(c)
}

/// The largest config file read.
const MAX_CONFIG_BYTES: u64 = 1 << 20;

/// Stop `generate` cleanly on the first SIGINT or SIGTERM (the tasks recorded
/// so far are written, the folder stays resumable); a second one exits at once,
/// which the journal also survives.
fn stop_flag() -> Option<std::sync::Arc<std::sync::atomic::AtomicBool>> {
    #[cfg(unix)]
    {
        use signal_hook::consts::{SIGINT, SIGTERM};
        let flag = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        for signal in [SIGINT, SIGTERM] {
            // Registered first, so it sees the flag as it was before this signal.
            signal_hook::flag::register_conditional_shutdown(signal, 130, flag.clone()).ok()?;
            signal_hook::flag::register(signal, flag.clone()).ok()?;
        }
        Some(flag)
    }
    #[cfg(not(unix))]
    None
}

/// The command line that continues an interrupted `generate`.
fn resume_command() -> String {
    let mut args: Vec<String> = std::env::args().collect();
    if !args.iter().any(|a| a == "--resume") {
        args.push("--resume".into());
    }
    args.retain(|a| a != "--force");
    args.iter()
        .map(|a| {
            if a.chars().all(|c| c.is_ascii_alphanumeric() || "-_./=:+,".contains(c)) {
                a.clone()
            } else {
                format!("'{}'", a.replace('\'', "'\\''"))
            }
        })
        .collect::<Vec<_>>()
        .join(" ")
}

/// A fresh scratch folder under the system temp dir.
fn tempfile_dir() -> anyhow::Result<PathBuf> {
    let dir = std::env::temp_dir().join(format!("bricklay-bench-{}", std::process::id()));
    std::fs::create_dir_all(&dir).with_context(|| format!("{}: cannot be created", dir.display()))?;
    Ok(dir)
}

/// `dataset-gen generate`: the config from the preset or file, the shard from
/// the scheduler, the run, and its one-line summary.
fn generate_command(args: GenerateArgs) -> anyhow::Result<ExitCode> {
    let GenerateArgs {
        preset,
        config,
        out,
        seed,
        jobs,
        shard,
        shard_count,
        depth_png16,
        resume,
        force,
        print_config,
        report,
    } = args;
    if shard_count.is_some() && !matches!(shard, Some(ShardChoice::Auto)) {
        bail!("--shard-count is for --shard auto (an explicit --shard k/n gives its count n)");
    }
    let shard = shard.map(|choice| scheduler::resolve(choice, shard_count, |k| std::env::var(k).ok())).transpose()?;
    let mut config = load_config(preset, config.as_deref(), seed)?;
    config.image.depth_png16 |= depth_png16;
    if print_config {
        print!("{}", config.to_toml());
        return Ok(ExitCode::SUCCESS);
    }
    let out = out.expect("clap requires --out");
    let jobs = jobs.unwrap_or_else(|| std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1));
    let report = report.unwrap_or_else(|| generate::default_report_path(&out));
    // --out first (generate::run checks it too), so that its message comes before the report's.
    generate::refuse_inside_another_dataset(&out)?;
    generate::refuse_inside_another_dataset(&report)?;
    let within = |p: &std::path::Path| {
        let abs = |p: &std::path::Path| std::path::absolute(p).unwrap_or_else(|_| p.to_path_buf());
        abs(p).starts_with(abs(&out))
    };
    if within(&report) {
        anyhow::bail!(
            "--report {}: lies in --out {}; the run report goes beside the dataset, not in it",
            report.display(),
            out.display()
        );
    }
    bricklay_schema::files::refuse_non_regular(&report)?;
    let opts = RunOptions {
        out,
        jobs,
        shard,
        resume,
        force,
        progress: std::io::IsTerminal::is_terminal(&std::io::stderr()),
        report: report.clone(),
        stop: stop_flag(),
    };
    let r = match generate::run(&config, &opts) {
        Ok(r) => r,
        Err(e) => {
            if let Some(i) = e.downcast_ref::<generate::Interrupted>() {
                eprintln!("{i}");
                eprintln!("continue with: {}", resume_command());
                return Ok(ExitCode::from(130));
            }
            return Err(e);
        }
    };
    println!(
        "{}: {} episodes, {} frames, {} failed trials{}, {} tight designs, {:.1} MB in {:.1} s ({:.1} episodes/s, {:.0} frames/s); report: {}",
        r.dataset,
        r.episodes,
        r.frames,
        r.failures,
        if r.failures_by_reason.is_empty() { String::new() } else { format!(" {:?}", r.failures_by_reason) },
        r.tight_designs,
        r.bytes as f64 / 1e6,
        r.seconds,
        r.episodes_per_second,
        r.frames_per_second,
        report.display()
    );
    Ok(ExitCode::SUCCESS)
}

/// `dataset-gen validate`: every problem named, one line of counts when valid.
fn validate_command(dir: &std::path::Path) -> anyhow::Result<ExitCode> {
    let report = bricklay_schema::validate(&dir);
    for p in &report.problems {
        let file = if p.file == "." { dir.to_path_buf() } else { dir.join(&p.file) };
        eprintln!("problem: {}: {}", file.display(), p.reason);
    }
    if report.is_valid() {
        println!(
            "{}: valid ({} episodes, {} frames; {} files checked against SHA256SUMS, {} videos decoded)",
            dir.display(),
            report.episodes,
            report.frames,
            report.files_checked,
            report.videos_decoded
        );
        Ok(ExitCode::SUCCESS)
    } else {
        eprintln!("{}: {} problem(s) found", dir.display(), report.problems.len());
        Ok(ExitCode::FAILURE)
    }
}

fn run(cli: Cli) -> anyhow::Result<ExitCode> {
    match cli.command {
        Command::Generate(args) => generate_command(args),
        Command::Preview { preset, config, seed, task, trial, out } => {
            let config = load_config(preset, config.as_deref(), seed)?;
            for f in bricklay_dataset_gen::preview::preview(&config, task, trial, &out)? {
                println!("{}", f.display());
            }
            Ok(ExitCode::SUCCESS)
        }
        Command::Bench { tasks, jobs, json, depth_png16 } => bench_command(tasks, jobs, json, depth_png16),
        Command::Stats { dir, plots } => {
            if let Some(plots) = &plots {
                bricklay_schema::files::refuse_inside_dataset(plots, "the plots (--plots)")?;
            }
            let ds = bricklay_schema::Dataset::open(&dir)?;
            print!("{}", bricklay_dataset_gen::summary::summary(&ds));
            if let Some(plots) = plots {
                for f in bricklay_dataset_gen::summary::plots(&ds, &plots)? {
                    println!("wrote {}", f.display());
                }
            }
            Ok(ExitCode::SUCCESS)
        }
        Command::Query { dir, sql, format, output, force } => {
            if let Some(out) = &output {
                bricklay_dataset_gen::query::check_output(&dir, out, force)?;
            }
            let mut df = bricklay_dataset_gen::query::run_query(&dir, &sql)?;
            bricklay_dataset_gen::query::write(&mut df, format, output.as_ref())?;
            Ok(ExitCode::SUCCESS)
        }
        Command::Merge { out, shards } => {
            let s = bricklay_dataset_gen::merge::merge(&out, &shards)?;
            println!(
                "{}: merged {} shards: {} episodes, {} frames, {} files",
                out.display(),
                shards.len(),
                s.episodes,
                s.frames,
                s.files
            );
            Ok(ExitCode::SUCCESS)
        }
        Command::Relabel { states, dataset, out, jobs, column_radius_mm } => {
            relabel_command(states, dataset, out, jobs, column_radius_mm)
        }
        Command::Validate { dir } => validate_command(&dir),
        Command::Synthetic { out, tasks, trials, frames, data_file_bytes, depth_png16 } => {
            synthetic_command(out, tasks, trials, frames, data_file_bytes, depth_png16)
        }
    }
}

/// `dataset-gen bench`: the generation workload timed stage by stage.
fn bench_command(tasks: usize, jobs: Option<usize>, json: bool, depth_png16: bool) -> anyhow::Result<ExitCode> {
    if tasks == 0 {
        bail!("--tasks 0: the generation workload needs at least one task");
    }
    let jobs = jobs.unwrap_or_else(|| std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1));
    let scratch = tempfile_dir()?;
    let results = bricklay_dataset_gen::bench::bench(tasks, jobs, depth_png16, &scratch)?;
    std::fs::remove_dir_all(&scratch).ok();
    if json {
        println!("{}", serde_json::to_string_pretty(&results)?);
    } else {
        for r in results {
            println!("{:<60} {:>12.2} {}", r.name, r.value, r.unit);
        }
    }
    Ok(ExitCode::SUCCESS)
}

/// `dataset-gen relabel`: one DAgger round's labels written as a child dataset.
fn relabel_command(
    states: PathBuf,
    dataset: PathBuf,
    out: PathBuf,
    jobs: Option<usize>,
    column_radius_mm: f64,
) -> anyhow::Result<ExitCode> {
    let jobs = jobs.unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
    let opts = bricklay_dataset_gen::relabel::RelabelOptions {
        states,
        dataset,
        out: out.clone(),
        jobs,
        progress: std::io::IsTerminal::is_terminal(&std::io::stderr()),
        column_radius_mm,
    };
    let started = std::time::Instant::now();
    let s = bricklay_dataset_gen::relabel::relabel(&opts)?;
    println!(
        "{}: round {}: {} rollouts, {} of {} states labelled, {} unrecoverable; {} episodes, {} frames, {} files \
         in {:.1} s",
        out.display(),
        s.round,
        s.rollouts,
        s.labelled,
        s.states,
        s.unrecoverable,
        s.written.episodes,
        s.written.frames,
        s.written.files,
        started.elapsed().as_secs_f64()
    );
    Ok(ExitCode::SUCCESS)
}

/// `dataset-gen synthetic`: a dataset of synthetic frames, for tests and benchmarks.
fn synthetic_command(
    out: PathBuf,
    tasks: usize,
    trials: usize,
    frames: usize,
    data_file_bytes: u64,
    depth_png16: bool,
) -> anyhow::Result<ExitCode> {
    for (name, v) in [
        ("--tasks", tasks),
        ("--trials", trials),
        ("--frames", frames),
        ("--data-file-bytes", data_file_bytes as usize),
    ] {
        if v == 0 {
            bail!("{name} is 0; it must be at least 1");
        }
    }
    ensure_empty(&out)?;
    let opts = SyntheticOptions {
        tasks,
        trials_per_task: trials,
        frames_per_trial: frames,
        data_file_bytes,
        depth_png16,
        ..Default::default()
    };
    let s = write_synthetic(&out, &opts)?;
    println!(
        "{}: wrote {} episodes, {} frames, {} files, {} bytes",
        out.display(),
        s.episodes,
        s.frames,
        s.files,
        s.bytes
    );
    Ok(ExitCode::SUCCESS)
}

/// An error and its causes on one line, each said once: an I/O error without
/// its "(os error N)", a cause whose text the message already holds left out.
fn message(e: &anyhow::Error) -> String {
    let mut out = String::new();
    for cause in e.chain() {
        let text = match cause.downcast_ref::<std::io::Error>() {
            Some(io) => bricklay_schema::bounded::io_reason(io),
            None => cause.to_string(),
        };
        if out.contains(&text) {
            continue;
        }
        if !out.is_empty() {
            out.push_str(": ");
        }
        out.push_str(&text);
    }
    out
}

fn main() -> ExitCode {
    bricklay_schema::cli::quiet_broken_pipes();
    match run(Cli::parse()) {
        Ok(code) => code,
        Err(e) if bricklay_schema::cli::caused_by_broken_pipe(e.chain()) => {
            ExitCode::from(bricklay_schema::cli::BROKEN_PIPE_EXIT as u8)
        }
        Err(e) => {
            eprintln!("error: {}", message(&e));
            ExitCode::from(2)
        }
    }
}
