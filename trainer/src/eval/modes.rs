//! The loop modes of an evaluation behind one interface ([`RolloutMode`]):
//! open loop, closed loop and whole walls each roll a task's trials out with a
//! controller and score them at every tolerance setting.
//!
//! **Adding a loop mode** is one implementation here and its arm in
//! [`for_mode`] (and the mode's name in `bricklay-eval-report`'s `LoopMode`).

use anyhow::Result;
use bricklay_eval_report::report::{LoopMode, WallSummary, WallTask};
use bricklay_schema::meta::Tolerance;
use bricklay_sim::closed_loop::ClosedLoopWorld;

use crate::data::{TaskData, TrainingData};
use crate::rollout::{closed_loop, open_loop, Controller, RolloutResult, StepBudget};
use crate::wall::WallRules;

/// A task's trials: the shots the policy adapted on and the trials rolled out.
#[derive(Debug, Clone, Copy)]
pub(super) struct Trials<'a> {
    /// The shots (episode indices).
    pub shots: &'a [usize],
    /// The trials to roll out (episode indices).
    pub rollouts: &'a [usize],
}

/// One way of rolling a task out.
pub(super) trait RolloutMode {
    /// The rollouts of `task` by `ctrl` (wall mode: one per brick) and, in wall
    /// mode, its walls.
    fn roll_out(
        &self,
        ctrl: &mut dyn Controller,
        task: &TaskData,
        trials: Trials<'_>,
        tolerances: &[Tolerance],
    ) -> Result<(Vec<RolloutResult>, Option<WallTask>)>;

    /// The rollouts each task reports when `asked` are asked for.
    fn rollouts_per_task(&self, asked: usize) -> usize {
        asked
    }

    /// Whether the frames of a rollout are recorded for the report's strips.
    fn records_strips(&self) -> bool {
        false
    }

    /// The summary of a policy's walls (wall mode only).
    fn wall_summary(&self, _tolerances: &[Tolerance], _walls: Vec<WallTask>) -> Option<WallSummary> {
        None
    }
}

/// Recorded observations, the policy's own joint state.
struct OpenLoop<'a> {
    data: &'a TrainingData,
}

impl RolloutMode for OpenLoop<'_> {
    fn roll_out(
        &self,
        ctrl: &mut dyn Controller,
        _task: &TaskData,
        trials: Trials<'_>,
        tolerances: &[Tolerance],
    ) -> Result<(Vec<RolloutResult>, Option<WallTask>)> {
        Ok((open_loop(ctrl, self.data, trials.rollouts, tolerances)?, None))
    }
}

/// The simulator renders what the policy's motion produces.
struct ClosedLoop<'a> {
    data: &'a TrainingData,
    sim: &'a ClosedLoopWorld,
    budget: StepBudget,
}

impl RolloutMode for ClosedLoop<'_> {
    fn roll_out(
        &self,
        ctrl: &mut dyn Controller,
        task: &TaskData,
        trials: Trials<'_>,
        tolerances: &[Tolerance],
    ) -> Result<(Vec<RolloutResult>, Option<WallTask>)> {
        Ok((closed_loop(ctrl, self.data, self.sim, task, trials.rollouts, tolerances, self.budget)?, None))
    }

    fn records_strips(&self) -> bool {
        true
    }
}

/// Whole walls, closed loop ([`crate::wall`]).
struct Wall<'a> {
    data: &'a TrainingData,
    sim: &'a ClosedLoopWorld,
    rules: WallRules,
}

impl RolloutMode for Wall<'_> {
    fn roll_out(
        &self,
        ctrl: &mut dyn Controller,
        task: &TaskData,
        trials: Trials<'_>,
        tolerances: &[Tolerance],
    ) -> Result<(Vec<RolloutResult>, Option<WallTask>)> {
        let (rollouts, wall) =
            crate::wall::build_walls(ctrl, self.data, self.sim, task, tolerances, trials.shots, self.rules)?;
        Ok((rollouts, Some(wall)))
    }

    fn rollouts_per_task(&self, _asked: usize) -> usize {
        bricklay_sim::wall::BRICKS
    }

    fn wall_summary(&self, tolerances: &[Tolerance], walls: Vec<WallTask>) -> Option<WallSummary> {
        Some(crate::wall::summarise(tolerances, walls, self.rules.stop_on_failure))
    }
}

/// The implementation of `mode` (`sim`: the dataset's world, needed by every
/// mode but open loop; `rules`: a wall's, whose step budget closed loop keeps too).
pub(super) fn for_mode<'a>(
    mode: LoopMode,
    data: &'a TrainingData,
    sim: Option<&'a ClosedLoopWorld>,
    rules: WallRules,
) -> Result<Box<dyn RolloutMode + 'a>> {
    let world = || sim.ok_or_else(|| anyhow::anyhow!("--mode {}: needs the dataset's simulated world", mode.as_str()));
    Ok(match mode {
        LoopMode::OpenLoop => Box::new(OpenLoop { data }),
        LoopMode::ClosedLoop => Box::new(ClosedLoop { data, sim: world()?, budget: rules.budget }),
        LoopMode::Wall => Box::new(Wall { data, sim: world()?, rules }),
    })
}

/// Whether `mode` rolls out in the simulated world.
pub(super) fn needs_world(mode: LoopMode) -> bool {
    mode != LoopMode::OpenLoop
}
