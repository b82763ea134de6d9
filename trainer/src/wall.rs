//! Whole-wall assembly (`eval --mode wall`): each evaluated wall is built from
//! an empty scene, brick 0 to 14 in the dataset's order, by one controller,
//! every brick kept where physics settled it for the bricks after it
//! ([`bricklay_sim::assembly::WallAssembly`]).
//!
//! Brick k is one closed-loop rollout ([`crate::rollout::simulate`]: the same
//! renderer and quantisation, gripper rule, edge collision checks) of the
//! task's trial of brick k: it starts at that trial's recorded first joint
//! state and sees that trial's recorded low-dimensional inputs (wall
//! parameters, target: the design pose) with its own state. The world differs
//! from closed loop's: the bricks already in it are where earlier releases
//! left them, not at their design poses — rendered there, collision-checked
//! there (with the clearances of the actual footprint gaps), and settled on
//! there with every brick dynamic, so a release that knocks an earlier brick
//! moves it.
//!
//! Every tolerance setting builds its own wall (the gripper rule depends on
//! the setting). A brick that is not grasped, hits something or is never
//! released is not in the world; a released one is wherever it came to rest,
//! and the build goes on (with `stop_on_failure`, a setting's build stops after
//! its first faulty brick and the rest are [`Ending::Skipped`]).
//!
//! Per wall and setting: each brick's ending at its release (as in closed
//! loop), whether it came to rest, its final deviation from the design pose at
//! the end of the build, how far later releases moved it, and its fault, if
//! any; the number of bricks placed (in the world at the end, within the
//! setting's tolerance of their design poses), whether the wall stands (every
//! brick came to rest and none was moved by a later one by 5 mm, 1° or 2° of
//! tilt or more: the dataset's settle thresholds, see
//! [`bricklay_sim::assembly`]) and whether it is complete (all 15 placed and
//! standing).

use anyhow::{bail, Result};
use bricklay_schema::meta::Tolerance;
use bricklay_sim::assembly::WallAssembly;
use bricklay_sim::snapshot::brick_frame_at_tcp;
use bricklay_sim::wall::{BrickPose, WallParams, BRICKS};

use crate::data::{TaskData, TrainingData};
use bricklay_eval_report::report::Distribution;

use crate::rollout::{simulate, Controller, ExpertReplay, RolloutResult, SimRollout, StepBudget};
use bricklay_eval_report::interval::task_bootstrap;
use bricklay_eval_report::report::{Fault, WallBrick, WallSetting, WallSettingScore, WallSummary, WallTask};
use bricklay_schema::outcome::{Ending, PoseError};
use bricklay_sim::closed_loop::Motion;

/// The task's trial of each brick 0..15 (indices into [`TrainingData::episodes`]).
fn trials_by_brick(data: &TrainingData, task: &TaskData) -> Result<Vec<usize>> {
    let mut by_brick: Vec<Option<usize>> = vec![None; BRICKS];
    for &e in &task.episodes {
        let ep = &data.episodes[e];
        let k = ep.brick_index as usize;
        match by_brick.get_mut(k) {
            None => bail!("episode {}: brick_index {k} is not on the wall", ep.episode_index),
            Some(Some(other)) => bail!(
                "task {}: episodes {} and {} both place brick {k}",
                task.task_index,
                data.episodes[*other].episode_index,
                ep.episode_index
            ),
            Some(slot) => *slot = Some(e),
        }
    }
    let missing: Vec<usize> = (0..BRICKS).filter(|&k| by_brick[k].is_none()).collect();
    if !missing.is_empty() {
        bail!(
            "task {}: wall mode builds all {BRICKS} bricks, but the dataset has no trial of brick(s) {missing:?} \
             ({} trials in this task; datasets generated with trials_per_task = 15 have them all)",
            task.task_index,
            task.episodes.len()
        );
    }
    Ok(by_brick.into_iter().flatten().collect())
}

/// How a wall is built: whether a setting's build stops after its first
/// faulty brick, and how many steps each brick's rollout may take.
#[derive(Debug, Clone, Copy)]
pub struct WallRules {
    /// Stop a setting's build after its first faulty brick.
    pub stop_on_failure: bool,
    /// Each brick's rollout's steps.
    pub budget: StepBudget,
}

/// Builds the wall of `task` once per tolerance setting with `ctrl` under `rules`; the
/// bricks of the trials in `shots` (indices into [`TrainingData::episodes`]:
/// the demonstrations a policy was adapted on) are laid by the expert's replay
/// instead, so that no brick is a rollout of a policy's own demonstration.
/// Returns one rollout result per brick (in brick order; setting `s` of brick k
/// is brick k's rollout in setting `s`'s wall) and the walls.
pub fn build_walls(
    ctrl: &mut dyn Controller,
    data: &TrainingData,
    sim: &bricklay_sim::closed_loop::ClosedLoopWorld,
    task: &TaskData,
    tolerances: &[Tolerance],
    shots: &[usize],
    rules: WallRules,
) -> Result<(Vec<RolloutResult>, WallTask)> {
    let WallRules { stop_on_failure, budget } = rules;
    let params = WallParams::try_from_array(task.params)
        .map_err(|e| anyhow::anyhow!("task {}: wall parameters {:?}: {e}", task.task_index, task.params))?;
    let design = params.bricks();
    let trials = trials_by_brick(data, task)?;
    let n = tolerances.len();
    let mut walls: Vec<WallAssembly> = (0..n).map(|_| WallAssembly::new(&design, &sim.settle)).collect();
    let mut stopped: Vec<Option<usize>> = vec![None; n];
    // Per setting, per brick: what its release did (came to rest, pushed mm).
    let mut released: Vec<Vec<Option<(bool, f64)>>> = vec![vec![None; BRICKS]; n];
    let mut rollouts = Vec::with_capacity(BRICKS);
    for (k, &e) in trials.iter().enumerate() {
        let steps = budget.steps(data.episodes[e].len);
        let mut result = crate::rollout::unfinished(data, e, tolerances, Ending::Skipped, steps);
        let active: Vec<usize> = (0..n).filter(|&s| stopped[s].is_none()).collect();
        let mut runs = Vec::with_capacity(active.len());
        for &s in &active {
            runs.push(SimRollout {
                episode: e,
                steps,
                tolerance: tolerances[s].clone(),
                world: walls[s].collision_world(&sim.layout, &data.robot, &sim.gripper, k)?,
                scene: walls[s].snapshot(&sim.layout),
            });
        }
        let mut replay = ExpertReplay(data);
        let by: &mut dyn Controller = if shots.contains(&e) { &mut replay } else { &mut *ctrl };
        let traces = simulate(by, data, sim, runs)?;
        for (&s, trace) in active.iter().zip(&traces) {
            if s == 0 {
                result.closest = trace.closest.map(|(c, _)| c);
                result.closest_frame = trace.closest.map(|(_, f)| f);
                result.closest_to_pick = trace.closest_to_pick;
            }
            let settled = match &trace.motion {
                Motion::Released { held, .. } => Some(walls[s].release(k, &brick_frame_at_tcp(held))),
                _ => None,
            };
            if let Some(Ok(outcome)) = &settled {
                let rest = walls[s].brick(k).is_some_and(|b| b.came_to_rest);
                released[s][k] = Some((rest, outcome.placed_max_displacement * 1000.0));
            }
            let pose = settled.as_ref().map(|r| r.as_ref().map(|o| &o.final_pose).map_err(|e| e.to_string()));
            let setting = bricklay_sim::closed_loop::score(&tolerances[s], &trace.motion, pose, &design[k].isometry());
            let fine = setting.success && released[s][k].is_some_and(|(rest, _)| rest) && walls[s].stands();
            result.settings[s] = setting;
            if stop_on_failure && !fine {
                stopped[s] = Some(k);
            }
        }
        rollouts.push(result);
    }

    let built = Built { data, trials: &trials, design: &design, shots, rollouts: &rollouts, released: &released };
    let settings: Vec<WallSetting> =
        tolerances.iter().enumerate().map(|(s, tol)| built.setting(s, tol, &walls[s], stopped[s])).collect();
    let wall = WallTask { task_index: task.task_index, design_class: task.design_class.as_str().to_string(), settings };
    Ok((rollouts, wall))
}

/// What the builds of one task's walls left, for their summaries.
struct Built<'a> {
    data: &'a TrainingData,
    trials: &'a [usize],
    design: &'a [BrickPose],
    shots: &'a [usize],
    rollouts: &'a [RolloutResult],
    /// Per setting, per brick: what its release did (came to rest, pushed mm).
    released: &'a [Vec<Option<(bool, f64)>>],
}

impl Built<'_> {
    /// The wall of setting `s` (`tol`), built as `wall` and stopped after
    /// brick `stopped` if it was: each brick's fate and the wall's counts.
    fn setting(&self, s: usize, tol: &Tolerance, wall: &WallAssembly, stopped: Option<usize>) -> WallSetting {
        let bricks: Vec<WallBrick> =
            self.trials.iter().enumerate().map(|(k, &e)| self.brick(s, tol, wall, k, e)).collect();
        let placed_here = |b: &&WallBrick| b.final_error.is_some_and(|f| f.within(tol));
        let placed = bricks.iter().filter(placed_here).count();
        let policy_placed = bricks.iter().filter(|b| !b.by_replay).filter(placed_here).count();
        let policy_bricks = bricks.iter().filter(|b| !b.by_replay).count();
        let stands = wall.stands();
        let worst = |f: fn(&PoseError) -> f64| {
            bricks
                .iter()
                .filter_map(|b| b.final_error.as_ref().map(f))
                .fold(None, |m: Option<f64>, v| Some(m.map_or(v, |m| m.max(v))))
        };
        WallSetting {
            tolerance: tol.name.clone(),
            placed,
            policy_placed,
            policy_bricks,
            complete: placed == BRICKS && stands,
            stands,
            worst_position_mm: worst(|e| e.position_mm),
            worst_yaw_deg: worst(|e| e.yaw_deg),
            stopped_after: stopped.filter(|&k| k + 1 < BRICKS),
            bricks,
        }
    }

    /// Brick `k` (laid by episode `e`) of setting `s`'s wall: where it ended
    /// and its fault (the first that applies).
    fn brick(&self, s: usize, tol: &Tolerance, wall: &WallAssembly, k: usize, e: usize) -> WallBrick {
        let r = &self.rollouts[k].settings[s];
        let here = wall.brick(k);
        let final_error = here.map(|b| PoseError::between(&b.pose, &self.design[k].isometry()));
        let moved = here.map(|b| b.moved());
        let (came_to_rest, pushed_mm) = self.released[s][k].map_or((None, None), |(rest, p)| (Some(rest), Some(p)));
        let fault = match r.ending {
            Ending::NotGrasped => Some(Fault::NotGrasped),
            Ending::MissedGrasp => Some(Fault::MissedGrasp),
            Ending::Collision => Some(Fault::Collision),
            Ending::NoRelease => Some(Fault::NoRelease),
            Ending::PhysicsFailed => Some(Fault::PhysicsFailed),
            Ending::Skipped => Some(Fault::Skipped),
            Ending::Misplaced => Some(Fault::Misplaced),
            Ending::Placed if came_to_rest != Some(true) => Some(Fault::Fell),
            Ending::Placed if moved.is_some_and(|m| m.exceeds(&wall.settle_config().stability)) => Some(Fault::Moved),
            Ending::Placed if !final_error.is_some_and(|f| f.within(tol)) => Some(Fault::OutOfTolerance),
            Ending::Placed => None,
        };
        WallBrick {
            brick_index: k,
            by_replay: self.shots.contains(&e),
            episode_index: self.data.episodes[e].episode_index,
            ending: r.ending,
            frame: r.frame,
            contact: r.contact.clone(),
            came_to_rest,
            pushed_mm,
            final_error,
            moved_mm: moved.map(|m| m.displacement * 1000.0),
            moved_yaw_deg: moved.map(|m| m.yaw_deg),
            fault,
        }
    }
}

/// A policy's walls, aggregated per setting.
pub fn summarise(tolerances: &[Tolerance], walls: Vec<WallTask>, stop_on_failure: bool) -> WallSummary {
    let settings = tolerances
        .iter()
        .enumerate()
        .map(|(s, tol)| {
            let at: Vec<&WallSetting> = walls.iter().filter_map(|w| w.settings.get(s)).collect();
            let bricks: Vec<&WallBrick> = at.iter().flat_map(|w| &w.bricks).collect();
            let errors: Vec<PoseError> = bricks.iter().filter_map(|b| b.final_error).collect();
            let mut faults: Vec<(String, usize)> = Vec::new();
            let mut kinds: Vec<Fault> = bricks.iter().filter_map(|b| b.fault).collect();
            kinds.sort();
            for f in kinds {
                match faults.last_mut() {
                    Some((k, n)) if k == f.as_str() => *n += 1,
                    _ => faults.push((f.as_str().to_string(), 1)),
                }
            }
            let completed: Vec<f64> = at.iter().map(|w| if w.complete { 1.0 } else { 0.0 }).collect();
            let placed: Vec<f64> = at.iter().map(|w| w.placed as f64 / w.bricks.len().max(1) as f64).collect();
            WallSettingScore {
                tolerance: tol.name.clone(),
                walls: at.len(),
                walls_completed: at.iter().filter(|w| w.complete).count(),
                walls_completed_interval_95: task_bootstrap(&completed),
                walls_standing: at.iter().filter(|w| w.stands).count(),
                bricks_placed: at.iter().map(|w| w.placed).sum(),
                bricks: bricks.len(),
                policy_bricks_placed: at.iter().map(|w| w.policy_placed).sum(),
                policy_bricks: at.iter().map(|w| w.policy_bricks).sum(),
                bricks_placed_interval_95: task_bootstrap(&placed),
                final_position_mm: Distribution::of(&errors.iter().map(|e| e.position_mm).collect::<Vec<_>>()),
                final_yaw_deg: Distribution::of(&errors.iter().map(|e| e.yaw_deg).collect::<Vec<_>>()),
                faults,
            }
        })
        .collect();
    WallSummary { stop_on_failure, settings, walls }
}
