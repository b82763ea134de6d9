//! End-to-end behaviour of `evaluate()` on the committed sample (5 tasks × 4
//! trials; one test task): reproducible reports, the expert's replay as the
//! reference that the rollouts and the simulated world must get right, and the
//! refusal of checkpoints that do not fit the dataset.

mod common;

use std::path::{Path, PathBuf};

use bricklay_eval_report::report::LoopMode;
use bricklay_schema::kinematics::Joints;
use bricklay_sim::closed_loop::ClosedLoopWorld;
use bricklay_sim::snapshot::{BrickState, SceneSnapshot};
use bricklay_sim::wall::WallParams;
use bricklay_trainer::{evaluate, EvalOptions};
use bricklay_trainer::{train, TrainOptions, TrainingData};

use common::{copy_dir, relist, sample, small};

fn trained(dir: &Path) -> PathBuf {
    let run = dir.join("run");
    train(&TrainOptions {
        dataset: sample(),
        out: run.clone(),
        config: small(2),
        seed: 3,
        resume: false,
        cache_dir: Some(dir.join("cache")),
        progress: false,
        cuda: false,
    })
    .unwrap();
    run
}

fn opts(run: &Path, out: &Path, mode: LoopMode, cache: &Path) -> EvalOptions {
    EvalOptions { mode, seed: 11, ..common::sample_eval(run, out, cache) }
}

#[test]
fn open_loop_report_is_reproducible_and_complete() {
    let dir = tempfile::tempdir().unwrap();
    let run = trained(dir.path());
    let cache = dir.path().join("cache");
    let (a, b) = (dir.path().join("a"), dir.path().join("b"));
    let report = evaluate(&opts(&run, &a, LoopMode::OpenLoop, &cache)).unwrap();
    evaluate(&opts(&run, &b, LoopMode::OpenLoop, &cache)).unwrap();
    let bytes = |d: &Path| std::fs::read(d.join("eval.json")).unwrap();
    assert_eq!(bytes(&a), bytes(&b), "same run, dataset and seed give the same eval.json");

    let names: Vec<&str> = report.policies.iter().map(|p| p.name.as_str()).collect();
    assert_eq!(names, ["maml", "meta-init", "expert"]);
    assert!(report.policies.iter().all(|p| p.closest_to_pick.is_none()), "open loop does not grasp");
    assert_eq!(report.tolerances.len(), 4, "the paper's three settings and fine");
    for p in &report.policies {
        assert_eq!(p.tasks.len(), 1, "one test task");
        let t = &p.tasks[0];
        assert_eq!(t.support_episodes.len(), 2);
        assert_eq!(t.rollouts.len(), 2);
        for r in &t.rollouts {
            assert!(!t.support_episodes.contains(&r.episode_index), "rollouts are not shots");
            assert_eq!(r.settings.len(), 4);
        }
    }
    // Adaptation changes the policy: the adapted and the unadapted rollouts differ.
    let closest = |name: &str| -> Vec<Option<f64>> {
        let p = report.policies.iter().find(|p| p.name == name).unwrap();
        p.tasks[0].rollouts.iter().map(|r| r.closest.map(|c| c.position_mm)).collect()
    };
    assert_ne!(closest("maml"), closest("meta-init"), "the shots changed nothing");
    // Replaying the expert reaches the target exactly: every setting succeeds,
    // with a closest approach far inside the tolerance.
    let expert = report.policies.iter().find(|p| p.name == "expert").unwrap();
    for s in &expert.settings {
        assert_eq!(s.mean_success, 1.0, "{}", s.tolerance);
    }
    let closest = expert.closest_approach.position_mm.unwrap();
    assert!(closest.max < 0.1, "expert's closest approach {closest:?} mm");
    // Stricter settings never succeed where looser ones fail.
    for p in &report.policies {
        for r in p.tasks.iter().flat_map(|t| &t.rollouts) {
            let s: Vec<bool> = r.settings.iter().map(|x| x.success).collect();
            assert!(!s[0] || s[1], "strict ⇒ medium");
            assert!(!s[1] || s[2], "medium ⇒ relaxed");
        }
    }
    let md = std::fs::read_to_string(a.join("eval.md")).unwrap();
    assert!(
        md.contains("strict (42.5 mm / 3.5°)")
            && md.contains("| expert | 100.0 % [100.0, 100.0] | 100.0 % [100.0, 100.0] | 100.0 % [100.0, 100.0] |"),
        "{md}"
    );
    // The figures say what they show (their SVGs' text), and are the same bytes
    // when drawn again from the same report.
    let success = bricklay_charts::svg_texts(&std::fs::read_to_string(a.join("eval-success.svg")).unwrap());
    let maml = &report.policies[0].settings[0];
    let legend = format!(
        "maml: {:.1} % [{:.1}, {:.1}]",
        100.0 * maml.mean_success,
        100.0 * maml.interval_95.as_ref().unwrap().low,
        100.0 * maml.interval_95.as_ref().unwrap().high
    );
    let task = report.policies[0].tasks[0].task_index.to_string();
    for want in ["strict (42.5 mm / 3.5°)", "relaxed (57.5 mm / 4.7°)", "test task (task index)", &legend, &task] {
        assert!(success.iter().any(|t| t == want), "{want:?} not in {success:?}");
    }
    let errors = bricklay_charts::svg_texts(&std::fs::read_to_string(a.join("eval-errors.svg")).unwrap());
    for want in
        ["strict, medium 42.5 mm", "relaxed 57.5 mm", "strict 3.5°", "medium, relaxed 4.7°", "rollouts", "expert"]
    {
        assert!(errors.iter().any(|t| t == want), "{want:?} not in {errors:?}");
    }
    let again = bricklay_eval_report::plot::success_figure(&report).render().unwrap();
    assert_eq!(again.png, std::fs::read(a.join("eval-success.png")).unwrap());
    // The seed chooses the shots; another seed may choose others but keeps them apart.
    let other =
        evaluate(&EvalOptions { seed: 12, ..opts(&run, &dir.path().join("c"), LoopMode::OpenLoop, &cache) }).unwrap();
    let t = &other.policies[0].tasks[0];
    assert!(t.rollouts.iter().all(|r| !t.support_episodes.contains(&r.episode_index)));
}

#[test]
fn closed_loop_expert_replay_grasps_carries_and_places() {
    let dir = tempfile::tempdir().unwrap();
    let run = trained(dir.path());
    let cache = dir.path().join("cache");
    let report = evaluate(&opts(&run, &dir.path().join("closed"), LoopMode::ClosedLoop, &cache)).unwrap();
    let expert = report.policies.iter().find(|p| p.name == "expert").unwrap();
    for s in &expert.settings {
        assert_eq!(s.mean_success, 1.0, "{}: {:?}", s.tolerance, s.endings);
        let placed = s.placement_errors.position_mm.unwrap();
        assert!(placed.max < s.position_mm, "{}: settled brick {placed:?} mm", s.tolerance);
    }
    // The grasp rule is the gripper's geometry, the same in every setting, and
    // recorded; the expert reached the pick pose itself (closest approach 0 mm)
    // and grasped there in every rollout.
    let grasp = report.grasp_rule.as_ref().expect("closed loop records its grasp rule");
    assert!(report.grasp_tolerance.is_none(), "no ball tolerance any more");
    assert!((grasp.open_width_m - 0.153).abs() < 1e-12 && (grasp.close_above_m - 0.010).abs() < 1e-12);
    let to_pick = expert.closest_to_pick.as_ref().expect("closed loop reports the approach to the pick pose");
    assert!(to_pick.position_mm.unwrap().max < 1e-3, "{to_pick:?}");
    let md = std::fs::read_to_string(dir.path().join("closed/eval.md")).unwrap();
    assert!(md.contains("holds it only if it lies between the open fingers (153 mm apart"), "{md}");
}

/// The closed-loop camera sees what the dataset recorded: at the first frame
/// (before anything moves) the rendered, quantised, downscaled image equals the
/// recorded one byte for byte.
#[test]
fn closed_loop_observation_matches_the_recorded_first_frame() {
    let dir = tempfile::tempdir().unwrap();
    let data = TrainingData::load(&sample(), 2, Some(dir.path())).unwrap();
    let sim = ClosedLoopWorld::from_meta(data.dataset_meta().unwrap()).unwrap();
    let mut renderer = sim.renderer();
    let mut px = Vec::new();
    let frame = 4 * data.width * data.height;
    for task in &data.tasks {
        let bricks = WallParams::try_from_array(task.params).unwrap().bricks();
        for &e in &task.episodes {
            let ep = &data.episodes[e];
            let q: Joints = std::array::from_fn(|j| ep.q[j] as f64);
            let mut snapshot = SceneSnapshot::new(&sim.layout, &bricks[..ep.brick_index as usize]);
            let boxes = snapshot.at(&data.robot, &sim.gripper, &q, BrickState::OnFeeder);
            bricklay_trainer::rollout::observe(&sim, &mut renderer, boxes, data.downscale, &mut px);
            assert_eq!(px, ep.pixels.to_vec(frame).unwrap(), "episode {}", ep.episode_index);
        }
    }
}

/// A rollout's first input is the training input of the recorded first frame:
/// the TCP pose from forward kinematics of the recorded joints (same quaternion
/// convention) and the same normalisation.
#[test]
fn rollout_inputs_at_the_start_equal_the_recorded_training_inputs() {
    let dir = tempfile::tempdir().unwrap();
    let data = TrainingData::load(&sample(), 4, Some(dir.path())).unwrap();
    for (e, ep) in data.episodes.iter().enumerate() {
        for t in [0, ep.len / 2, ep.len - 1] {
            let q: Joints = std::array::from_fn(|j| ep.q[t * 6 + j] as f64);
            let mut low = Vec::new();
            bricklay_trainer::rollout::low_dim_input(&data, e, t, &q, ep.gripper_closed[t], &mut low);
            let recorded = &ep.low_dim[t * low.len()..(t + 1) * low.len()];
            for (i, (a, b)) in low.iter().zip(recorded).enumerate() {
                assert!((a - b).abs() < 1e-3, "episode {} frame {t} input {i}: {a} vs {b}", ep.episode_index);
            }
        }
    }
}

#[test]
fn checkpoints_that_do_not_fit_the_dataset_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let run = trained(dir.path());
    let cache = dir.path().join("cache");
    let sidecar = run.join("checkpoint-0002.json");
    let original = std::fs::read_to_string(&sidecar).unwrap();
    let edit = |from: &str, to: &str| {
        assert!(original.contains(from), "{from}");
        std::fs::write(&sidecar, original.replace(from, to)).unwrap();
    };
    let out = dir.path().join("out");

    edit("\"dataset_schema_version\": 1", "\"dataset_schema_version\": 2");
    let e = format!("{:#}", evaluate(&opts(&run, &out, LoopMode::OpenLoop, &cache)).unwrap_err());
    assert!(
        e.contains("schema_version 2") && e.contains("schema_version 1") && e.contains("checkpoint-0002.json"),
        "{e}"
    );

    edit("\"image_width\": 32", "\"image_width\": 64");
    let e = format!("{:#}", evaluate(&opts(&run, &out, LoopMode::OpenLoop, &cache)).unwrap_err());
    assert!(e.contains("64×18") && e.contains("32×18"), "{e}");
    assert!(!out.join("eval.json").exists(), "nothing is written for a refused checkpoint");

    // A checkpoint from before input_scaling was recorded (its inputs scaled
    // without the joint floor): refused, naming both scalings.
    let field = format!("\"input_scaling\": {},\n", bricklay_trainer::inputs::INPUT_SCALING);
    assert!(original.contains(&format!("  {field}")), "{original}");
    std::fs::write(&sidecar, original.replace(&format!("  {field}"), "")).unwrap();
    let e = format!("{:#}", evaluate(&opts(&run, &out, LoopMode::OpenLoop, &cache)).unwrap_err());
    assert!(e.contains("input_scaling 1") && e.contains("uses 2") && e.contains("checkpoint-0002.json"), "{e}");

    // A run trained on another dataset (the sample with another card, so
    // another content hash): evaluated here, with a warning naming both hashes.
    std::fs::write(&sidecar, &original).unwrap();
    let other = dir.path().join("other");
    copy_dir(&sample(), &other);
    let card = other.join("README.md");
    std::fs::write(&card, std::fs::read_to_string(&card).unwrap() + "\nA copy.\n").unwrap();
    relist(&other, "README.md");
    let other_run = dir.path().join("other-run");
    train(&TrainOptions {
        dataset: other.clone(),
        out: other_run.clone(),
        config: small(2),
        seed: 3,
        resume: false,
        cache_dir: Some(cache.clone()),
        progress: false,
        cuda: false,
    })
    .unwrap();
    let hash = TrainingData::load(&sample(), 4, Some(&cache)).unwrap().content_hash;
    let other_hash = TrainingData::load(&other, 4, Some(&cache)).unwrap().content_hash;
    assert_ne!(hash, other_hash);
    let report = evaluate(&opts(&other_run, &out, LoopMode::OpenLoop, &cache)).unwrap();
    assert!(
        report.warnings.iter().any(|w| w.contains(&other_hash[..16]) && w.contains(&hash[..16])),
        "{:?}",
        report.warnings
    );

    std::fs::write(&sidecar, &original).unwrap();
    let e = format!(
        "{:#}",
        evaluate(&EvalOptions { shots: 4, ..opts(&run, &out, LoopMode::OpenLoop, &cache) }).unwrap_err()
    );
    assert!(e.contains("--shots 4") && e.contains("4 trials"), "{e}");
}

/// Replays the expert `delay` frames late (standing still first) and records the
/// gripper input it is given.
struct LateExpert<'a> {
    data: &'a TrainingData,
    delay: usize,
    gripper_inputs: Vec<(usize, usize, f32)>,
}

impl bricklay_trainer::rollout::Controller for LateExpert<'_> {
    fn increments(&mut self, inputs: &bricklay_trainer::rollout::StepInputs) -> anyhow::Result<Vec<Joints>> {
        let dim = bricklay_trainer::inputs::LOW_DIM;
        Ok(inputs
            .rows
            .iter()
            .enumerate()
            .map(|(k, &(e, t))| {
                self.gripper_inputs.push((e, t, inputs.low_dim[k * dim + dim - 1]));
                match t.checked_sub(self.delay) {
                    Some(s) => std::array::from_fn(|j| self.data.episodes[e].action[s * 6 + j] as f64),
                    None => [0.0; 6],
                }
            })
            .collect())
    }
}

/// Open loop, the gripper is the rollout's own from the recorded grasp on: a
/// policy three frames behind the expert places three frames after the on-time
/// replay, also after the expert's release, the gripper input stays closed
/// after the recorded release, and the on-time replay places no later than the
/// expert released.
#[test]
fn open_loop_places_a_late_policy_and_keeps_its_gripper_closed() {
    use bricklay_trainer::rollout::open_loop;
    let dir = tempfile::tempdir().unwrap();
    let data = TrainingData::load(&sample(), 4, Some(dir.path())).unwrap();
    let tolerances = data.dataset_meta().unwrap().tolerances.clone();
    let episodes: Vec<usize> = (0..data.episodes.len()).collect();
    let grasp = |e: usize| data.episodes[e].gripper_closed.iter().position(|&c| c).unwrap();
    let mut frames = Vec::new();
    for delay in [0, 3] {
        let mut late = LateExpert { data: &data, delay, gripper_inputs: Vec::new() };
        let results = open_loop(&mut late, &data, &episodes, &tolerances).unwrap();
        let mut placed = Vec::new();
        for (r, &e) in results.iter().zip(&episodes) {
            let ep = &data.episodes[e];
            let release = ep.gripper_closed.iter().rposition(|&c| c).unwrap();
            assert_eq!(r.expert_release_frame, Some(release));
            for s in &r.settings {
                assert!(s.success, "episode {} delay {delay}: {:?}", ep.episode_index, s.ending);
                let frame = s.frame.unwrap();
                if delay == 0 {
                    assert!(frame <= release, "on time: placed at {frame}, the expert released at {release}");
                }
                placed.push((frame, release));
            }
        }
        for &(e, t, g) in &late.gripper_inputs {
            assert_eq!(g, if t >= grasp(e) { 1.0 } else { -1.0 }, "episode {e} frame {t}");
        }
        assert!(late.gripper_inputs.iter().any(|&(e, t, _)| !data.episodes[e].gripper_closed[t] && t > grasp(e)));
        frames.push(placed);
    }
    for (&(on_time, _), &(late, release)) in frames[0].iter().zip(&frames[1]) {
        assert_eq!(late, on_time + 3);
        assert!(late > release, "three frames late: placed at {late}, the expert released at {release}");
    }
}

/// `--adapt-steps` / `--adapt-lr`: every adapted policy (maml, bc-finetuned)
/// adapts with the evaluation's inner loop, recorded in the report; the
/// unadapted ones do not change, the run's own inner loop given explicitly
/// changes nothing, an aggregate refuses to mix inner loops, and values out
/// of range are refused.
#[test]
fn an_evaluations_inner_loop_adapts_every_adapted_policy_and_is_recorded() {
    use bricklay_trainer::{Mode, TrainConfig};
    let dir = tempfile::tempdir().unwrap();
    let run = trained(dir.path());
    let cache = dir.path().join("cache");
    let bc = dir.path().join("bc");
    train(&TrainOptions {
        dataset: sample(),
        out: bc.clone(),
        config: TrainConfig { mode: Mode::MultitaskBc, ..small(2) },
        seed: 3,
        resume: false,
        cache_dir: Some(cache.clone()),
        progress: false,
        cuda: false,
    })
    .unwrap();
    let base = |out: &str| EvalOptions {
        baseline: Some(bc.clone()),
        ..opts(&run, &dir.path().join(out), LoopMode::OpenLoop, &cache)
    };
    let own = evaluate(&base("own")).unwrap();
    assert_eq!(own.adaptation, None);
    let (steps, lr) = (small(2).inner_steps, small(2).inner_lr);
    let same = evaluate(&EvalOptions { adapt_steps: Some(steps), adapt_lr: Some(lr), ..base("same") }).unwrap();
    let more = evaluate(&EvalOptions { adapt_steps: Some(5), adapt_lr: Some(0.05), ..base("more") }).unwrap();
    let recorded = more.adaptation.unwrap();
    assert_eq!((recorded.inner_steps, recorded.inner_lr), (5, 0.05));
    assert_eq!(same.adaptation.map(|a| (a.inner_steps, a.inner_lr)), Some((steps, lr)));
    let tasks = |r: &bricklay_eval_report::report::EvalReport, name: &str| {
        serde_json::to_value(&r.policies.iter().find(|p| p.name == name).unwrap().tasks).unwrap()
    };
    for name in ["maml", "meta-init", "multitask-bc", "bc-finetuned", "expert"] {
        assert_eq!(tasks(&own, name), tasks(&same, name), "{name}: the run's own inner loop, given explicitly");
        let adapted = name == "maml" || name == "bc-finetuned";
        assert_eq!(tasks(&own, name) != tasks(&more, name), adapted, "{name}");
    }
    let md = std::fs::read_to_string(dir.path().join("more/eval.md")).unwrap();
    assert!(md.contains("Adaptation: 5 SGD steps at learning rate 5e-2"), "{md}");
    // An aggregate over seeds is one experiment: one inner loop.
    let mut twin = own.clone();
    twin.checkpoint.seed += 1;
    let twin_path = dir.path().join("twin.json");
    std::fs::write(&twin_path, serde_json::to_string(&twin).unwrap()).unwrap();
    let e = bricklay_eval_report::aggregate::aggregate(&[dir.path().join("more/eval.json"), twin_path])
        .unwrap_err()
        .to_string();
    assert!(e.contains("`adaptation`") && e.contains("the run's own") && e.contains("5 SGD steps"), "{e}");
    for (s, l, what) in [
        (Some(0), None, "--adapt-steps 0"),
        (None, Some(0.0), "--adapt-lr 0e0"),
        (None, Some(1e-300), "--adapt-lr 1e-300"),
        (None, Some(f64::NAN), "--adapt-lr NaN"),
    ] {
        let e = evaluate(&EvalOptions { adapt_steps: s, adapt_lr: l, ..base("bad") }).unwrap_err().to_string();
        assert!(e.contains(what) && e.contains("allowed"), "{e}");
    }
}

/// `mode = "contextual"` trains (its validation loss conditioned on the
/// validation shots) and evaluates as one policy, `contextual`, beside the
/// expert; a baseline beside it is refused, and so is a config whose context
/// width does not fit the mode.
#[test]
fn a_contextual_run_trains_and_evaluates_on_its_shots() {
    use bricklay_trainer::{Mode, PolicyConfig, TrainConfig};
    let dir = tempfile::tempdir().unwrap();
    let cache = dir.path().join("cache");
    let cfg = small(3);
    let contextual =
        TrainConfig { mode: Mode::Contextual, policy: PolicyConfig { context: 4, ..cfg.policy.clone() }, ..cfg };
    assert!(TrainConfig { mode: Mode::Maml, ..contextual.clone() }
        .validate()
        .unwrap_err()
        .to_string()
        .contains("policy.context"));
    let bad = TrainConfig { policy: PolicyConfig { context: 0, ..contextual.policy.clone() }, ..contextual.clone() };
    assert!(bad.validate().unwrap_err().to_string().contains("policy.context"));
    let run = dir.path().join("contextual");
    let s = train(&TrainOptions {
        dataset: sample(),
        out: run.clone(),
        config: contextual,
        seed: 3,
        resume: false,
        cache_dir: Some(cache.clone()),
        progress: false,
        cuda: false,
    })
    .unwrap();
    assert!(
        s.metrics.iter().all(|m| m.val_query_loss.is_finite() && m.val_query_loss_unadapted.is_nan()),
        "{:?}",
        s.metrics
    );
    assert!(s.metrics[2].meta_loss < s.metrics[0].meta_loss, "{:?}", s.metrics);
    let report = evaluate(&opts(&run, &dir.path().join("eval"), LoopMode::ClosedLoop, &cache)).unwrap();
    let names: Vec<&str> = report.policies.iter().map(|p| p.name.as_str()).collect();
    assert_eq!(names, ["contextual", "expert"]);
    assert!(report.paired.is_empty());
    let e = evaluate(&EvalOptions {
        baseline: Some(trained(dir.path())),
        ..opts(&run, &dir.path().join("e2"), LoopMode::ClosedLoop, &cache)
    })
    .unwrap_err()
    .to_string();
    assert!(e.contains("contextual run") && e.contains("alone"), "{e}");
    let e = evaluate(&EvalOptions {
        adapt_steps: Some(3),
        ..opts(&run, &dir.path().join("e3"), LoopMode::OpenLoop, &cache)
    })
    .unwrap_err()
    .to_string();
    assert!(e.contains("no gradient step"), "{e}");
}

/// `--adaptation-loss`: each adapted policy's BC loss on each task's rollout
/// trials before and after adaptation, recorded per task and summed up in
/// eval.md; the unadapted policies have none, and without the flag no
/// report carries one.
#[test]
fn the_inner_loops_effect_is_recorded_per_task_on_request() {
    let dir = tempfile::tempdir().unwrap();
    let run = trained(dir.path());
    let cache = dir.path().join("cache");
    let plain = evaluate(&opts(&run, &dir.path().join("plain"), LoopMode::OpenLoop, &cache)).unwrap();
    assert!(plain.policies.iter().flat_map(|p| &p.tasks).all(|t| t.adaptation_loss.is_none()));
    let out = dir.path().join("loss");
    let r = evaluate(&EvalOptions { adaptation_loss: true, ..opts(&run, &out, LoopMode::OpenLoop, &cache) }).unwrap();
    for p in &r.policies {
        for t in &p.tasks {
            match (p.name.as_str(), t.adaptation_loss) {
                ("maml", Some(l)) => {
                    assert!(l.before.is_finite() && l.after.is_finite() && l.before != l.after, "{l:?}")
                }
                ("maml", None) => panic!("maml has no adaptation loss"),
                (name, l) => assert!(l.is_none(), "{name}: {l:?}"),
            }
        }
    }
    // The rollouts themselves do not change.
    let rollouts = |r: &bricklay_eval_report::report::EvalReport| {
        r.policies
            .iter()
            .map(|p| serde_json::to_value(p.tasks.iter().map(|t| &t.rollouts).collect::<Vec<_>>()).unwrap())
            .collect::<Vec<_>>()
    };
    assert_eq!(rollouts(&plain), rollouts(&r));
    let md = std::fs::read_to_string(out.join("eval.md")).unwrap();
    assert!(md.contains("The inner loop's effect, maml"), "{md}");
}
