//! `trainer`: meta-imitation training and evaluation from bricklay datasets.
//!
//! The trainer reads datasets only through `bricklay-schema`. Training and
//! evaluation are being built; `inspect` shows what the trainer sees of a dataset.

use std::path::PathBuf;
use std::process::ExitCode;

use bricklay_schema::{Dataset, DesignClass, Split};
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
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::from(2)
        }
    }
}
