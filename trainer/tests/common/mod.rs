//! Shared by the trainer's integration tests: the committed sample and a config
//! small enough for seconds-long runs on it.

use std::path::{Path, PathBuf};

use bricklay_eval_report::report::LoopMode;
use bricklay_trainer::EvalOptions;
use bricklay_trainer::{PolicyConfig, TrainConfig};

/// The committed sample (5 tasks × 4 trajectories: three train, one validation, one test task).
pub fn sample() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../datasets/sample")
}

/// A config small enough for seconds-long tests: 32×18 images, tiny layers.
pub fn small(epochs: usize) -> TrainConfig {
    TrainConfig {
        epochs,
        support: 1,
        query: 1,
        frames_per_trajectory: 6,
        image_downscale: 4,
        outer_lr: 0.003,
        inner_lr: 0.01,
        policy: PolicyConfig { channels: [4, 8, 8, 8], hidden: 16, se_reduction: 2, ..PolicyConfig::default() },
        ..TrainConfig::default()
    }
}

/// Open-loop evaluation of `run` on the sample's test task: 2 shots, 2
/// rollouts, eval seed 0, no baseline, report in `out`.
#[allow(dead_code)] // not every test crate evaluates
pub fn sample_eval(run: &Path, out: &Path, cache: &Path) -> EvalOptions {
    EvalOptions {
        run: run.to_path_buf(),
        dataset: sample(),
        split: bricklay_schema::Split::Test,
        mode: LoopMode::OpenLoop,
        shots: 2,
        rollouts: 2,
        seed: 0,
        baseline: None,
        epoch: None,
        out: Some(out.to_path_buf()),
        cache_dir: Some(cache.to_path_buf()),
        progress: false,
        expect_holdout: None,
        expect_inputs: None,
        stop_on_failure: false,
        expert_only: false,
        record_states: None,
        step_budget: bricklay_trainer::rollout::StepBudget::RECORDED,
        log_steps: None,
        adapt_steps: None,
        adapt_lr: None,
        adaptation_loss: false,
    }
}

/// A copy of the folder `from` at `to` (for tests that damage or edit a dataset).
#[allow(dead_code)] // not every test crate copies a dataset
pub fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        let target = to.join(e.file_name());
        if e.file_type().unwrap().is_dir() {
            copy_dir(&e.path(), &target);
        } else {
            std::fs::copy(e.path(), target).unwrap();
        }
    }
}

/// Rewrite `rel`'s line of the dataset's SHA256SUMS to the file's present hash
/// (a dataset consistent with its checksums, whatever its files hold).
#[allow(dead_code)] // not every test crate edits a dataset
pub fn relist(dataset: &Path, rel: &str) {
    let sums = dataset.join("SHA256SUMS");
    let text = std::fs::read_to_string(&sums).unwrap();
    let hash = bricklay_schema::checksums::sha256_file(&dataset.join(rel)).unwrap();
    let new: String = text
        .lines()
        .map(|l| if l.ends_with(&format!("  {rel}")) { format!("{hash}  {rel}\n") } else { format!("{l}\n") })
        .collect();
    assert_ne!(new, text, "{rel} is listed");
    std::fs::write(&sums, new).unwrap();
}
