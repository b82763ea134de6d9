//! DAgger's data: the states the evaluated policy visits in closed loop on
//! training or validation tasks, written as a [`bricklay_schema::visited`]
//! table for `dataset-gen relabel`.

use std::path::Path;

use anyhow::{bail, Result};
use bricklay_schema::visited::{self, VisitedHeader, VisitedState, VISITED_VERSION};
use bricklay_schema::Split;
use bricklay_sim::closed_loop::ClosedLoopWorld;

use super::{choose_trials, roster, Evaluation};
use crate::rollout::visit;

/// Refuses what cannot be recorded: another mode than closed loop, the test
/// partition, the expert alone (where the file may go is
/// [`super::check_output_file`]'s).
pub(super) fn check(
    path: &Path,
    mode: bricklay_eval_report::report::LoopMode,
    split: Split,
    expert_only: bool,
) -> Result<()> {
    use bricklay_eval_report::report::LoopMode;
    if mode != LoopMode::ClosedLoop {
        bail!("--record-states {}: records closed-loop rollouts (allowed: with --mode closed-loop)", path.display());
    }
    if split == Split::Test {
        bail!(
            "--record-states {}: the test partition's walls must stay unseen (allowed: --split train or val)",
            path.display()
        );
    }
    if expert_only {
        bail!("--record-states {}: records a learnt policy's states (allowed: without --expert-only)", path.display());
    }
    Ok(())
}

/// Rolls `entry` out again on every task's rollout trials at the first
/// tolerance setting, recording each state before each step, and writes them
/// to `path`; the number of states written.
pub(super) fn record(
    run: &Evaluation<'_>,
    entry: &roster::Entry<'_>,
    sim: &ClosedLoopWorld,
    path: &Path,
    checkpoint_sha256: String,
) -> Result<usize> {
    let (opts, data) = (run.opts, run.data);
    let tol = &run.tolerances[0];
    let mut states: Vec<VisitedState> = Vec::new();
    for task in run.tasks {
        let (support, roll) = choose_trials(task, opts.shots, opts.rollouts, opts.seed);
        let mut ctrl = entry.source.controller(data, &support, run.device)?;
        let mut rollouts: Vec<Vec<VisitedState>> = visit(ctrl.as_mut(), data, sim, task, &roll, tol, opts.step_budget)?;
        rollouts.sort_by_key(|r| r.first().map(|s| s.episode_index));
        states.extend(rollouts.into_iter().flatten());
    }
    let header = VisitedHeader {
        version: VISITED_VERSION,
        dataset_content_hash: data.content_hash.clone(),
        checkpoint_sha256,
        policy: entry.name.to_string(),
        split: opts.split.as_str().to_string(),
        setting: tol.name.clone(),
    };
    visited::write(path, &header, &states)?;
    Ok(states.len())
}
