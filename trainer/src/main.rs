//! `trainer`: meta-imitation training and evaluation from bricklay datasets.
//!
//! The trainer reads datasets only through `bricklay-schema`. `train` meta-trains
//! a policy (see the library docs); `inspect` shows what the trainer sees of a
//! dataset. Evaluation is being built.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use bricklay_schema::{Dataset, DesignClass, Split};
use bricklay_trainer::{TrainConfig, TrainOptions};
use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(name = "trainer", version, about = "Meta-imitation training and evaluation from bricklay datasets")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Show a dataset's partitions as the trainer sees them: tasks and episodes per
    /// split and design class.
    Inspect {
        /// The dataset folder.
        #[arg(long)]
        dataset: PathBuf,
    },
    /// Meta-train a policy: writes RUN/metrics.csv, RUN/loss.png and a checkpoint
    /// (`.safetensors` + JSON sidecar) per epoch. Threads: RAYON_NUM_THREADS.
    Train {
        /// The dataset folder.
        #[arg(long)]
        dataset: PathBuf,
        /// The run folder.
        #[arg(long)]
        out: PathBuf,
        /// A TOML config (missing keys take the defaults; see `trainer config`).
        #[arg(long)]
        config: Option<PathBuf>,
        /// Override the config's number of epochs.
        #[arg(long)]
        epochs: Option<usize>,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Continue from the last checkpoint in the run folder.
        #[arg(long)]
        resume: bool,
        /// Decoded-frame cache folder [default: $XDG_CACHE_HOME/bricklay/trainer or
        /// ~/.cache/bricklay/trainer, else RUN/cache].
        #[arg(long)]
        cache_dir: Option<PathBuf>,
        /// Train on CUDA device 0 (a build with `--features cuda`).
        #[arg(long)]
        cuda: bool,
    },
    /// Print the default config as TOML.
    Config,
    /// Seconds per meta-step of a config on synthetic data of its shapes, through
    /// the training code path (bench/trainer_compare.sh compares with PyTorch).
    Bench(bricklay_trainer::bench::BenchArgs),
}

fn default_cache_dir(run: &std::path::Path) -> PathBuf {
    let base = std::env::var_os("XDG_CACHE_HOME")
        .map(PathBuf::from)
        .or_else(|| std::env::var_os("HOME").map(|h| PathBuf::from(h).join(".cache")));
    match base {
        Some(b) => b.join("bricklay").join("trainer"),
        None => run.join("cache"),
    }
}

#[allow(clippy::too_many_arguments)]
fn train(
    dataset: PathBuf,
    out: PathBuf,
    config: Option<PathBuf>,
    epochs: Option<usize>,
    seed: u64,
    resume: bool,
    cache_dir: Option<PathBuf>,
    cuda: bool,
) -> anyhow::Result<()> {
    let mut cfg = match &config {
        Some(path) => {
            let text = std::fs::read_to_string(path).with_context(|| format!("reading --config {}", path.display()))?;
            TrainConfig::from_toml(&text).map_err(|e| anyhow::anyhow!("--config {}: {e}", path.display()))?
        }
        None => TrainConfig::default(),
    };
    if let Some(e) = epochs {
        cfg.epochs = e;
    }
    let cache_dir = Some(cache_dir.unwrap_or_else(|| default_cache_dir(&out)));
    let opts = TrainOptions { dataset, out: out.clone(), config: cfg, seed, resume, cache_dir, progress: true, cuda };
    let summary = bricklay_trainer::train(&opts)?;
    if let Some(m) = summary.metrics.last() {
        println!(
            "epoch {}: meta loss {:.5}, support {:.5}, query {:.5}, validation query {:.5}, {:.3} s/meta-step",
            m.epoch, m.meta_loss, m.support_loss, m.query_loss, m.val_query_loss, m.seconds_per_step
        );
    }
    if let Some(c) = summary.last_checkpoint {
        println!("checkpoint {}", c.display());
    }
    println!("metrics {}", out.join("metrics.csv").display());
    Ok(())
}

fn inspect(dir: PathBuf) -> anyhow::Result<()> {
    let ds = Dataset::open(&dir)?;
    println!(
        "{}: {} v{} (schema {}), {} tasks, {} episodes, {} frames at {} fps",
        dir.display(),
        ds.meta.generator.name,
        ds.meta.dataset_version,
        ds.meta.schema_version,
        ds.info.total_tasks,
        ds.info.total_episodes,
        ds.info.total_frames,
        ds.info.fps
    );
    println!("content hash {}", ds.content_hash()?);
    println!("{:<14} {:>6} {:>6} {:>6}", "class", "train", "val", "test");
    for class in DesignClass::ALL {
        let n = |s| ds.tasks_in(s).filter(|t| t.design_class == class).count();
        println!("{:<14} {:>6} {:>6} {:>6}", class.as_str(), n(Split::Train), n(Split::Val), n(Split::Test));
    }
    for split in Split::ALL {
        let episodes: usize = ds.tasks_in(split).map(|t| ds.episodes_of_task(t.task_index).count()).sum();
        println!("{split}: {} tasks, {episodes} episodes", ds.tasks_in(split).count());
    }
    Ok(())
}

fn main() -> ExitCode {
    let result = match Cli::parse().command {
        Command::Inspect { dataset } => inspect(dataset),
        Command::Train { dataset, out, config, epochs, seed, resume, cache_dir, cuda } => {
            train(dataset, out, config, epochs, seed, resume, cache_dir, cuda)
        }
        Command::Bench(args) => bricklay_trainer::bench::main(args),
        Command::Config => {
            print!("{}", TrainConfig::default().to_toml());
            Ok(())
        }
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::from(2)
        }
    }
}
