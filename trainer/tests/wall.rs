//! Whole-wall assembly (`eval --mode wall`) on the tiny preset, generated here
//! (10 tasks × 15 trials; one test task): the expert's replay builds every
//! test wall completely, a missing brick is seen by the bricks above it, and
//! the mode refuses datasets without every brick's trial.

mod common;

use std::path::{Path, PathBuf};

use bricklay_dataset_gen::config::Preset;
use bricklay_dataset_gen::generate::{run, RunOptions};
use bricklay_eval_report::aggregate::aggregate;
use bricklay_eval_report::interval::Interval;
use bricklay_eval_report::report::Fault;
use bricklay_eval_report::report::LoopMode;
use bricklay_schema::kinematics::Joints;
use bricklay_schema::outcome::Ending;
use bricklay_schema::Split;
use bricklay_sim::closed_loop::ClosedLoopWorld;
use bricklay_trainer::rollout::{closed_loop, Controller, ExpertReplay, StepBudget, StepInputs};
use bricklay_trainer::wall::{build_walls, WallRules};
use bricklay_trainer::{evaluate, EvalOptions};
use bricklay_trainer::{train, TrainOptions, TrainingData};

use common::{sample, small};

/// The wall rules with the recorded trials' own step budget.
fn rules(stop_on_failure: bool) -> WallRules {
    WallRules { stop_on_failure, budget: StepBudget::RECORDED }
}

fn tiny(dir: &Path) -> PathBuf {
    let out = dir.join("tiny");
    let opts = RunOptions {
        out: out.clone(),
        jobs: 2,
        shard: None,
        resume: false,
        force: false,
        progress: false,
        report: dir.join("tiny.run.json"),
        stop: None,
    };
    run(&Preset::Tiny.config(), &opts).unwrap();
    out
}

fn trained(dataset: &Path, dir: &Path) -> PathBuf {
    let out = dir.join("run");
    train(&TrainOptions {
        dataset: dataset.to_path_buf(),
        out: out.clone(),
        config: small(1),
        seed: 5,
        resume: false,
        cache_dir: Some(dir.join("cache")),
        progress: false,
        cuda: false,
    })
    .unwrap();
    out
}

fn opts(run: &Path, dataset: &Path, out: &Path, cache: &Path) -> EvalOptions {
    EvalOptions {
        dataset: dataset.to_path_buf(),
        mode: LoopMode::Wall,
        seed: 7,
        ..common::sample_eval(run, out, cache)
    }
}

/// The acceptance test of the mode: replaying the recorded expert through wall
/// mode completes every test wall at every setting (all 15 bricks within
/// strict tolerance of their design poses at the end, the wall standing), and
/// the report is deterministic.
#[test]
fn expert_replay_completes_every_test_wall_of_the_tiny_preset() {
    let dir = tempfile::tempdir().unwrap();
    let dataset = tiny(dir.path());
    let run = trained(&dataset, dir.path());
    let cache = dir.path().join("cache");
    let report = evaluate(&opts(&run, &dataset, &dir.path().join("all"), &cache)).unwrap();
    assert_eq!(report.mode, LoopMode::Wall);
    let names: Vec<&str> = report.policies.iter().map(|p| p.name.as_str()).collect();
    assert_eq!(names, ["maml", "meta-init", "expert"]);
    for p in &report.policies {
        let w = p.wall.as_ref().expect("wall mode reports the walls");
        assert_eq!(w.walls.len(), p.tasks.len());
        for t in &p.tasks {
            assert_eq!(t.rollouts.len(), 15, "one rollout per brick");
        }
    }
    let expert = report.policies.iter().find(|p| p.name == "expert").unwrap();
    let w = expert.wall.as_ref().unwrap();
    assert!(!w.walls.is_empty());
    for (s, tol) in report.tolerances.iter().enumerate() {
        let score = &w.settings[s];
        assert_eq!(score.walls_completed, score.walls, "{}: {score:?}", tol.name);
        assert_eq!(score.bricks_placed, 15 * score.walls);
        let all = Some(Interval { low: 1.0, high: 1.0 });
        assert_eq!((score.walls_completed_interval_95, score.bricks_placed_interval_95), (all, all));
        assert!(score.faults.is_empty(), "{:?}", score.faults);
        let dev = score.final_position_mm.unwrap();
        assert!(dev.max < tol.position_mm && score.final_yaw_deg.unwrap().max < tol.yaw_deg, "{score:?}");
        for wall in &w.walls {
            let x = &wall.settings[s];
            assert!(x.complete && x.stands && x.placed == 15, "task {} {}: {x:?}", wall.task_index, tol.name);
            for b in &x.bricks {
                assert_eq!(b.ending, Ending::Placed, "brick {}", b.brick_index);
                assert_eq!(b.came_to_rest, Some(true), "brick {}", b.brick_index);
                let e = b.final_error.unwrap();
                // The strict setting, whatever the wall's own setting.
                assert!(e.within(&report.tolerances[0]), "brick {}: {e:?}", b.brick_index);
                assert!(b.moved_mm.unwrap() < 5.0, "brick {}: moved {:?} mm", b.brick_index, b.moved_mm);
            }
            let bricks: Vec<usize> = x.bricks.iter().map(|b| b.brick_index).collect();
            assert_eq!(bricks, (0..15).collect::<Vec<_>>());
            // The shots' bricks are laid by replay, the others by the policy (here the expert too).
            assert_eq!(x.bricks.iter().filter(|b| b.by_replay).count(), report.shots, "task {}", wall.task_index);
            assert_eq!((x.policy_bricks, x.policy_placed), (15 - report.shots, 15 - report.shots));
        }
    }
    for s in &expert.settings {
        assert_eq!(s.mean_success, 1.0, "{}: {:?}", s.tolerance, s.endings);
    }
    // `trainer failures` counts the policy's own bricks: 15 less the shots, per wall.
    let ds = bricklay_schema::Dataset::open(&dataset).unwrap();
    let bricks = |e: u64| ds.episode(e).ok().map(|r| (r.task_index, r.course));
    for p in &report.policies {
        let t = bricklay_eval_report::failures::by_course(&report, &p.name, "strict", bricks).unwrap();
        let own: usize = t.rows.iter().filter(|r| r.design_class == "all").map(|r| r.rollouts).sum();
        assert_eq!(own, (15 - report.shots) * p.tasks.len(), "{}: {t:?}", p.name);
    }
    // A wall has no rollouts to count: 12 shots of 15 trials build, whatever
    // `rollouts` says (12 + 5 > 15 was refused as too many rollouts).
    let many = EvalOptions { shots: 12, rollouts: 5, ..opts(&run, &dataset, &dir.path().join("many"), &cache) };
    let r = evaluate(&many).unwrap();
    let x = &r.policies[0].wall.as_ref().unwrap().walls[0].settings[0];
    assert_eq!((r.shots, r.rollouts, x.policy_bricks), (12, 15, 3));
    let md = std::fs::read_to_string(dir.path().join("all/eval.md")).unwrap();
    assert!(
        md.contains("## Whole walls")
            && md.contains("| expert | strict | 1 / 1 [100–100 %] | 1 | 15 / 15 [100–100 %] |"),
        "{md}"
    );

    // The expert alone gives the same walls, and the same bytes every time.
    let (a, b) = (dir.path().join("a"), dir.path().join("b"));
    let alone = evaluate(&EvalOptions { expert_only: true, ..opts(&run, &dataset, &a, &cache) }).unwrap();
    evaluate(&EvalOptions { expert_only: true, ..opts(&run, &dataset, &b, &cache) }).unwrap();
    assert_eq!(alone.policies.len(), 1);
    assert_eq!(&alone.policies[0], expert);
    let bytes = |d: &Path| std::fs::read(d.join("eval.json")).unwrap();
    assert_eq!(bytes(&a), bytes(&b));
    let json: serde_json::Value = serde_json::from_slice(&bytes(&a)).unwrap();
    assert_eq!(json["mode"], "wall");
    assert!(
        json["policies"][0]["wall"]["walls"][0]["settings"][0]["bricks"][14]["final_error"]["position_mm"].is_number()
    );
    // The same numbers under two training seeds aggregate to each: every wall completed, no spread.
    let mut twin: bricklay_eval_report::report::EvalReport = serde_json::from_slice(&bytes(&b)).unwrap();
    twin.checkpoint.seed += 1;
    std::fs::write(b.join("eval.json"), serde_json::to_string(&twin).unwrap()).unwrap();
    let agg = aggregate(&[a.join("eval.json"), b.join("eval.json")]).unwrap();
    assert_eq!(agg.walls.len(), report.tolerances.len());
    for w in &agg.walls {
        assert_eq!(w.policy, "expert");
        for o in [&w.walls_completed, &w.bricks_placed] {
            assert_eq!(
                (o.mean, &o.per_seed, o.interval_95),
                (1.0, &vec![1.0, 1.0], Some(Interval { low: 1.0, high: 1.0 }))
            );
        }
    }
}

/// The expert's increments, except for brick `skip`, where it does not move.
struct ExpertSkipping<'a> {
    data: &'a TrainingData,
    skip: u32,
}

impl Controller for ExpertSkipping<'_> {
    fn increments(&mut self, inputs: &StepInputs) -> anyhow::Result<Vec<Joints>> {
        let mut a = ExpertReplay(self.data).increments(inputs)?;
        for (i, &(e, _)) in inputs.rows.iter().enumerate() {
            if self.data.episodes[e].brick_index == self.skip {
                a[i] = [0.0; 6];
            }
        }
        Ok(a)
    }
}

/// The first brick of a wall sees the world of closed loop's trial 0 (an empty
/// wall): the same rollout. A brick that is never grasped is not in the world,
/// so the brick above it is released over a gap and falls; the build goes on
/// from the world as it is, or, with `stop_on_failure`, stops there.
#[test]
fn a_missing_brick_lets_the_one_above_it_fall() {
    let dir = tempfile::tempdir().unwrap();
    let dataset = tiny(dir.path());
    let data = TrainingData::load(&dataset, 4, Some(dir.path())).unwrap();
    let sim = ClosedLoopWorld::from_meta(data.dataset_meta().unwrap()).unwrap();
    let tolerances = data.dataset_meta().unwrap().tolerances.clone();
    let task = data.tasks_in(Split::Test)[0];
    let (rollouts, _) =
        build_walls(&mut ExpertReplay(&data), &data, &sim, task, &tolerances, &[], rules(false)).unwrap();
    let first = task.episodes.iter().copied().find(|&e| data.episodes[e].brick_index == 0).unwrap();
    let closed =
        closed_loop(&mut ExpertReplay(&data), &data, &sim, task, &[first], &tolerances, StepBudget::RECORDED).unwrap();
    assert_eq!(rollouts[0], closed[0]);

    // Brick 2 (course 0) is never grasped; brick 7 sits on it.
    let mut ctrl = ExpertSkipping { data: &data, skip: 2 };
    let (rollouts, wall) = build_walls(&mut ctrl, &data, &sim, task, &tolerances, &[], rules(false)).unwrap();
    let strict = &wall.settings[0];
    let fault = |k: usize| strict.bricks[k].fault;
    assert_eq!(fault(2), Some(Fault::NotGrasped));
    assert_eq!(strict.bricks[2].final_error, None, "a brick never released is not in the world");
    assert_eq!(rollouts[2].settings[0].ending, Ending::NotGrasped);
    assert!(matches!(fault(7), Some(Fault::Misplaced | Fault::Fell)), "{:?}", strict.bricks[7]);
    let dropped = strict.bricks[7].final_error.unwrap();
    assert!(dropped.height_mm < -40.0, "brick 7 fell into the gap: {dropped:?}");
    for k in [0, 1, 3, 4, 5, 6] {
        assert_eq!(fault(k), None, "brick {k}: {:?}", strict.bricks[k]);
    }
    assert!(!strict.complete && strict.placed < 15 && strict.stopped_after.is_none());
    assert!(strict.bricks.iter().all(|b| !b.by_replay) && strict.policy_bricks == 15);

    // With brick 2's trial among the shots, the replay lays it: the wall is whole again.
    let shot = task.episodes.iter().copied().find(|&e| data.episodes[e].brick_index == 2).unwrap();
    let (_, wall) = build_walls(&mut ctrl, &data, &sim, task, &tolerances, &[shot], rules(false)).unwrap();
    for x in &wall.settings {
        let replayed: Vec<usize> = x.bricks.iter().filter(|b| b.by_replay).map(|b| b.brick_index).collect();
        assert_eq!(replayed, [2], "{}", x.tolerance);
        assert_eq!(x.bricks[2].fault, None, "{}: {:?}", x.tolerance, x.bricks[2]);
        assert_eq!((x.policy_bricks, x.placed - x.policy_placed), (14, 1), "{}", x.tolerance);
    }
    assert!(wall.settings[0].complete, "{:?}", wall.settings[0]);

    let (rollouts, wall) = build_walls(&mut ctrl, &data, &sim, task, &tolerances, &[], rules(true)).unwrap();
    for x in &wall.settings {
        assert_eq!(x.stopped_after, Some(2));
        assert_eq!(x.placed, 2);
        assert!(x.bricks[3..].iter().all(|b| b.fault == Some(Fault::Skipped) && b.ending == Ending::Skipped));
    }
    assert!(rollouts[3..].iter().all(|r| r.settings.iter().all(|s| s.ending == Ending::Skipped)));
}

/// The committed sample has 4 trials per task: wall mode names the missing bricks.
#[test]
fn wall_mode_refuses_a_dataset_without_every_bricks_trial() {
    let dir = tempfile::tempdir().unwrap();
    let run = trained(&sample(), dir.path());
    let cache = dir.path().join("cache");
    let e = format!("{:#}", evaluate(&opts(&run, &sample(), &dir.path().join("out"), &cache)).unwrap_err());
    assert!(e.contains("wall mode builds all 15 bricks") && e.contains("no trial of brick"), "{e}");
}

/// The expert's replay started `delay` steps late: it holds still at the
/// recorded start, then plays the recording.
struct ExpertLate<'a> {
    data: &'a TrainingData,
    delay: usize,
}

impl Controller for ExpertLate<'_> {
    fn increments(&mut self, inputs: &StepInputs) -> anyhow::Result<Vec<Joints>> {
        let rows: Vec<(usize, usize)> = inputs.rows.iter().map(|&(e, t)| (e, t.saturating_sub(self.delay))).collect();
        let mut a = ExpertReplay(self.data).increments(&StepInputs { rows: &rows, ..*inputs })?;
        for (i, &(_, t)) in inputs.rows.iter().enumerate() {
            if t < self.delay {
                a[i] = [0.0; 6];
            }
        }
        Ok(a)
    }
}

/// A rollout takes its recorded trial's steps unless the step budget allows
/// more: the expert's replay 15 steps late runs out of steps under the
/// recorded budget and places under 1.5 ×, 15 steps after the recording's
/// release; the replay on time is the same under either budget (it releases
/// within the recording, and past it would hold still).
#[test]
fn the_step_budget_lets_a_late_rollout_finish() {
    let dir = tempfile::tempdir().unwrap();
    let dataset = tiny(dir.path());
    let data = TrainingData::load(&dataset, 4, Some(dir.path())).unwrap();
    let sim = ClosedLoopWorld::from_meta(data.dataset_meta().unwrap()).unwrap();
    let tolerances = data.dataset_meta().unwrap().tolerances.clone();
    let task = data.tasks_in(Split::Test)[0];
    let e = task.episodes[0];
    let len = data.episodes[e].len;
    let longer = StepBudget::new(1.5).unwrap();
    assert_eq!(
        (StepBudget::RECORDED.steps(len), longer.steps(len)),
        (len - 1, ((len - 1) as f64 * 1.5).ceil() as usize)
    );

    let on_time =
        closed_loop(&mut ExpertReplay(&data), &data, &sim, task, &[e], &tolerances, StepBudget::RECORDED).unwrap();
    let release = on_time[0].settings[0].frame.expect("the expert's replay releases");
    assert_eq!(on_time[0].settings[0].ending, Ending::Placed);
    assert!(release + 15 > len - 1, "the recording releases at {release} of {} steps: 15 late must not fit", len - 1);
    let mut on_time_longer =
        closed_loop(&mut ExpertReplay(&data), &data, &sim, task, &[e], &tolerances, longer).unwrap();
    assert_eq!(on_time_longer[0].steps, longer.steps(len));
    on_time_longer[0].steps = on_time[0].steps;
    assert_eq!(on_time_longer, on_time);

    let mut late = ExpertLate { data: &data, delay: 15 };
    let short = closed_loop(&mut late, &data, &sim, task, &[e], &tolerances, StepBudget::RECORDED).unwrap();
    assert_eq!((short[0].settings[0].ending, short[0].settings[0].success), (Ending::NoRelease, false));
    let long = closed_loop(&mut late, &data, &sim, task, &[e], &tolerances, longer).unwrap();
    let strict = &long[0].settings[0];
    assert_eq!((strict.ending, strict.frame), (Ending::Placed, Some(release + 15)));

    // Whole products are not rounded up past themselves.
    assert_eq!((StepBudget::new(2.2).unwrap().steps(56), StepBudget::new(1.1).unwrap().steps(51)), (121, 55));
    for bad in [0.5, 0.0, 4.5, f64::NAN] {
        let err = StepBudget::new(bad).unwrap_err().to_string();
        assert!(err.contains("allowed: 1 ..= 4"), "{err}");
    }
}

/// `--log-steps`: one row per step of every closed-loop rollout at the first
/// setting, for every policy, steps 0 … until the step whose frame ended the
/// rollout (its release, miss or collision; all its steps if it never ended);
/// the TCP columns are forward kinematics of the recorded start at step 0, and
/// the expert's row before its grasp, less its move, puts the brick at the
/// TCP: the recording closes at the pick pose.
#[test]
fn the_step_log_has_every_step_and_the_experts_grasp_at_the_pick() {
    let dir = tempfile::tempdir().unwrap();
    let dataset = tiny(dir.path());
    let cache = dir.path().join("cache");
    let run = trained(&dataset, dir.path());
    let log = dir.path().join("steps.csv");
    let eval = EvalOptions {
        mode: LoopMode::ClosedLoop,
        log_steps: Some(log.clone()),
        ..opts(&run, &dataset, &dir.path().join("eval"), &cache)
    };
    let report = evaluate(&eval).unwrap();
    let text = std::fs::read_to_string(&log).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    assert_eq!(header.len(), 22 + bricklay_trainer::inputs::LOW_DIM);
    assert_eq!(header[..5], ["policy", "task_index", "episode_index", "brick_index", "step"]);
    let col = |name: &str| header.iter().position(|h| *h == name).unwrap();
    let rows: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect()).collect();
    assert!(rows.iter().all(|r| r.len() == header.len()));
    let data = TrainingData::load(&dataset, 4, Some(&cache)).unwrap();
    let mut logged = 0;
    for p in &report.policies {
        for task in &p.tasks {
            for r in &task.rollouts {
                let mine: Vec<&Vec<&str>> = rows
                    .iter()
                    .filter(|row| {
                        (row[0], row[1], row[2])
                            == (p.name.as_str(), &*task.task_index.to_string(), &*r.episode_index.to_string())
                    })
                    .collect();
                let steps: Vec<usize> = mine.iter().map(|row| row[4].parse().unwrap()).collect();
                let ended = r.settings[0].frame.unwrap_or(r.steps);
                assert_eq!(steps, (0..ended).collect::<Vec<_>>(), "{} episode {}", p.name, r.episode_index);
                logged += steps.len();
                let e = data.episodes.iter().position(|ep| ep.episode_index == r.episode_index).unwrap();
                let q0: [f64; 6] = std::array::from_fn(|j| data.episodes[e].q[j] as f64);
                let tcp = bricklay_schema::kinematics::tcp_pose(&data.robot, &q0).translation.vector * 1e3;
                let at = |row: &Vec<&str>, name: &str| row[col(name)].parse::<f64>().unwrap();
                for (axis, name) in ["tcp_x_mm", "tcp_y_mm", "tcp_z_mm"].iter().enumerate() {
                    assert!((at(mine[0], name) - tcp[axis]).abs() < 1e-3, "{name}");
                }
                if p.name == "expert" {
                    let closed = mine.iter().position(|row| row[col("gripper_closed")] == "1").expect("it grasps");
                    let before = mine[closed - 1];
                    for axis in ["across", "along"] {
                        let left = at(before, &format!("pick_{axis}_mm")) - at(before, &format!("move_{axis}_mm"));
                        assert!(left.abs() < 1.0, "{axis}: {left} mm off the pick when the expert closed");
                    }
                    let left = at(before, "pick_height_mm") - at(before, "move_down_mm");
                    assert!(left.abs() < 1.0, "height: {left} mm off the pick when the expert closed");
                }
            }
        }
    }
    assert_eq!(logged, rows.len(), "a row of no rollout");
    let e = evaluate(&EvalOptions { mode: LoopMode::Wall, ..eval.clone() }).unwrap_err().to_string();
    assert!(e.contains("--log-steps") && e.contains("allowed: --mode closed-loop"), "{e}");
    // Where the log may not go, refused before anything runs: the dataset, the
    // run folder, the report's own files, a folder, a missing folder, the states file.
    let refused = |path: PathBuf, says: &str| {
        let e = evaluate(&EvalOptions { log_steps: Some(path), split: Split::Val, ..eval.clone() })
            .unwrap_err()
            .to_string();
        assert!(e.contains(says), "{says}: {e}");
    };
    refused(dataset.join("steps.csv"), "step log");
    refused(run.join("checkpoint-0001.json"), "the run");
    refused(run.join("metrics.csv"), "own files");
    refused(dir.path().join("eval/eval.json"), "report files");
    refused(dir.path().join("eval"), "not a regular file");
    refused(dir.path().join("nowhere/steps.csv"), "does not exist");
    let states = dir.path().join("states.parquet");
    let e = evaluate(&EvalOptions {
        log_steps: Some(states.clone()),
        record_states: Some(states),
        split: Split::Val,
        ..eval.clone()
    })
    .unwrap_err()
    .to_string();
    assert!(e.contains("also the --record-states file"), "{e}");
    assert!(run.join("checkpoint-0001.json").is_file());
    let open =
        EvalOptions { mode: LoopMode::OpenLoop, log_steps: None, step_budget: StepBudget::new(2.0).unwrap(), ..eval };
    let e = evaluate(&open).unwrap_err().to_string();
    assert!(e.contains("--step-budget 2") && e.contains("closed-loop or wall"), "{e}");
}
