//! `dataset-gen`: write, validate and inspect bricklay datasets.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{bail, Context};
use clap::{Parser, Subcommand};

use bricklay_dataset_gen::synthetic::{write_synthetic, SyntheticOptions};

#[derive(Parser)]
#[command(name = "dataset-gen", version, about = "Generate, validate and inspect bricklay datasets")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Check a dataset folder against the bricklay/LeRobot v3.0 contract.
    Validate {
        /// The dataset folder.
        dir: PathBuf,
    },
    /// Write the small synthetic sample dataset (made-up motion, real layout).
    Sample {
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

fn run(cli: Cli) -> anyhow::Result<ExitCode> {
    match cli.command {
        Command::Validate { dir } => {
            let report = bricklay_schema::validate(&dir);
            for p in &report.problems {
                eprintln!("problem: {}: {}", dir.join(&p.file).display(), p.reason);
            }
            if report.is_valid() {
                println!(
                    "{}: valid ({} episodes, {} frames, {} files checked)",
                    dir.display(),
                    report.episodes,
                    report.frames,
                    report.files_checked
                );
                Ok(ExitCode::SUCCESS)
            } else {
                eprintln!("{}: {} problem(s) found", dir.display(), report.problems.len());
                Ok(ExitCode::FAILURE)
            }
        }
        Command::Sample { out, tasks, trials, frames, data_file_bytes } => {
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
    }
}

fn main() -> ExitCode {
    match run(Cli::parse()) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::from(2)
        }
    }
}
