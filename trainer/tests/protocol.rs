//! The evaluation protocols on the committed sample (5 tasks, one per class:
//! three train, one validation, one test): the held-out-class partition, the
//! refusal of a checkpoint trained under another protocol, the intervals and
//! paired differences of a report, and the aggregate over seeds.

mod common;

use std::path::{Path, PathBuf};

use bricklay_eval_report::aggregate::{aggregate, write_aggregate};
use bricklay_eval_report::report::EvalReport;
use bricklay_schema::{DesignClass, Split};
use bricklay_trainer::inputs::{FeatureNorm, JOINT_INPUT_MIN_STD_RAD};
use bricklay_trainer::{evaluate, EvalOptions};
use bricklay_trainer::{train, TrainConfig, TrainOptions, TrainingData};
use bricklay_trainer::{Mode, NormaliserStats, PolicyInputs};

use common::{sample, sample_eval, small};

fn train_run(dir: &Path, name: &str, config: TrainConfig, seed: u64) -> PathBuf {
    let run = dir.join(name);
    train(&TrainOptions {
        dataset: sample(),
        out: run.clone(),
        config,
        seed,
        resume: false,
        cache_dir: Some(dir.join("cache")),
        progress: false,
        cuda: false,
    })
    .unwrap();
    run
}

fn eval_opts(run: &Path, out: &Path, cache: &Path) -> EvalOptions {
    EvalOptions { seed: 5, ..sample_eval(run, out, cache) }
}

/// The class of the sample's first train task, held out below.
fn a_train_class(data: &TrainingData) -> DesignClass {
    data.tasks_in(Split::Train)[0].design_class
}

#[test]
fn a_held_out_class_is_in_no_train_or_validation_task_and_is_the_whole_test_partition() {
    let data = TrainingData::load(&sample(), 4, None).unwrap();
    for class in DesignClass::ALL {
        for split in [Split::Train, Split::Val] {
            let tasks = data.partition(split, Some(class));
            assert!(tasks.iter().all(|t| t.design_class != class && t.split == split), "{class:?} {split}");
            // Every other-class task of the dataset's partition stays in it.
            let expected = data.tasks_in(split).iter().filter(|t| t.design_class != class).count();
            assert_eq!(tasks.len(), expected);
        }
        let test = data.partition(Split::Test, Some(class));
        let all_of_class: Vec<u64> =
            data.tasks.iter().filter(|t| t.design_class == class).map(|t| t.task_index).collect();
        assert_eq!(test.iter().map(|t| t.task_index).collect::<Vec<_>>(), all_of_class);
    }
    // Without a held-out class, the dataset's own partitions.
    for split in Split::ALL {
        let a: Vec<u64> = data.partition(split, None).iter().map(|t| t.task_index).collect();
        let b: Vec<u64> = data.tasks_in(split).iter().map(|t| t.task_index).collect();
        assert_eq!(a, b);
    }
}

/// Mean and population std of each component of `rows`, in plain loops (the
/// reference the trainer's statistics are checked against); a std of at most
/// 1e-6 is 1, and each std at least `min`.
fn by_hand(rows: &[Vec<f64>], min: f64) -> (Vec<f64>, Vec<f64>) {
    let (n, width) = (rows.len() as f64, rows[0].len());
    let mut mean = vec![0.0; width];
    let mut std = vec![0.0; width];
    for j in 0..width {
        mean[j] = rows.iter().map(|r| r[j]).sum::<f64>() / n;
        let var = rows.iter().map(|r| (r[j] - mean[j]).powi(2)).sum::<f64>() / n;
        std[j] = if var.sqrt() > 1e-6 { var.sqrt().max(min) } else { 1f64.max(min) };
    }
    (mean, std)
}

fn assert_close(what: &str, got: &FeatureNorm, (mean, std): &(Vec<f64>, Vec<f64>)) {
    for (j, (g, e)) in got.mean.iter().zip(mean).chain(got.std.iter().zip(std)).enumerate() {
        assert!((*g as f64 - e).abs() <= 1e-5 * e.abs().max(1.0), "{what} value {j}: {g} by hand {e}");
    }
}

/// `normaliser_stats = train-partition` with a held-out class: every
/// statistic is that of the frames of the train tasks of the other classes
/// (computed here by hand from the parquet frames), not the dataset's; a run
/// records it in its config and protocol, and evaluation normalises the same way.
#[test]
fn train_partition_statistics_exclude_the_held_out_class_and_the_other_partitions() {
    let all = TrainingData::load(&sample(), 4, None).unwrap();
    let class = a_train_class(&all);
    let data = TrainingData::load_normalised(&sample(), 4, None, NormaliserStats::TrainPartition, Some(class)).unwrap();
    let ds = bricklay_schema::Dataset::open(&sample()).unwrap();
    let kept: Vec<u64> =
        ds.tasks.iter().filter(|t| t.split == Split::Train && t.design_class != class).map(|t| t.task_index).collect();
    assert!(!kept.is_empty() && kept.len() < ds.tasks.len());
    let mut rows: [Vec<Vec<f64>>; 5] = Default::default();
    for e in ds.episodes.iter().filter(|e| kept.contains(&e.task_index)) {
        let f = ds.read_frames(e.episode_index).unwrap().frames;
        let wide = |v: &[f32]| v.iter().map(|&x| x as f64).collect::<Vec<_>>();
        rows[0].extend(f.wall_params.iter().map(|r| wide(r)));
        rows[1].extend(f.ee_pose.iter().map(|r| wide(r)));
        rows[2].extend(f.target_pose.iter().map(|r| wide(r)));
        rows[3].extend(f.state.iter().map(|r| wide(r)));
        rows[4].extend(f.action.iter().map(|r| wide(r)));
    }
    let n = &data.norm;
    let got = [&n.wall_params, &n.ee_pose, &n.target_pose, &n.state, &n.action];
    let names = ["wall_params", "ee_pose", "target_pose", "state", "action"];
    for (i, name) in names.iter().enumerate() {
        let min = if i == 3 { JOINT_INPUT_MIN_STD_RAD as f64 } else { 0.0 };
        assert_close(name, got[i], &by_hand(&rows[i], min));
    }
    // The dataset's statistics (every task) are another normaliser.
    assert_ne!(data.norm.target_pose, all.norm.target_pose);
    assert_ne!(data.norm.wall_params, all.norm.wall_params);
    // The episodes' inputs are normalised with it: the first wall parameter
    // of the first frame, standardised by hand.
    let e = &data.episodes[0];
    let raw = ds.read_frames(e.episode_index).unwrap().frames.wall_params[0][0] as f64;
    let (mean, std) = by_hand(&rows[0], 0.0);
    assert!((e.low_dim[0] as f64 - (raw - mean[0]) / std[0]).abs() < 1e-4);

    // A run records it; its evaluation loads the same normaliser (the same
    // protocol), and a baseline normalised over the whole dataset is refused.
    let dir = tempfile::tempdir().unwrap();
    let cache = dir.path().join("cache");
    let mut cfg = small(1);
    cfg.holdout_class = Some(class);
    cfg.normaliser_stats = NormaliserStats::TrainPartition;
    let run = train_run(dir.path(), "run", cfg.clone(), 1);
    // Data in memory normalised over the whole dataset does not train this config.
    let opts = TrainOptions {
        dataset: sample(),
        out: dir.path().join("refused"),
        config: cfg.clone(),
        seed: 1,
        resume: false,
        cache_dir: None,
        progress: false,
        cuda: false,
    };
    let e = bricklay_trainer::train_with_data(&opts, &all).unwrap_err().to_string();
    assert!(e.contains("normaliser_stats") && e.contains("train-partition"), "{e}");
    let sidecar = std::fs::read_to_string(run.join("checkpoint-0001.json")).unwrap();
    assert!(sidecar.contains("train-partition"), "{sidecar}");
    let out = dir.path().join("eval");
    let report = evaluate(&eval_opts(&run, &out, &cache)).unwrap();
    assert!(
        report.checkpoint.protocol.contains("normaliser_stats = train-partition"),
        "{}",
        report.checkpoint.protocol
    );
    let other = train_run(dir.path(), "other", TrainConfig { normaliser_stats: NormaliserStats::Dataset, ..cfg }, 1);
    let e = evaluate(&EvalOptions { baseline: Some(other), ..eval_opts(&run, &out, &cache) }).unwrap_err();
    let msg = format!("{e:#}");
    assert!(msg.contains("normaliser_stats = train-partition"), "{msg}");
}

#[test]
fn eval_refuses_a_checkpoint_of_another_protocol_naming_both() {
    let dir = tempfile::tempdir().unwrap();
    let cache = dir.path().join("cache");
    let class = a_train_class(&TrainingData::load(&sample(), 4, None).unwrap());
    let mut cfg = small(1);
    cfg.holdout_class = Some(class);
    cfg.policy.inputs = PolicyInputs::NoDesign;
    let held = train_run(dir.path(), "held", cfg.clone(), 1);
    let out = dir.path().join("eval");

    // Under its own protocol: the test partition is every task of the class.
    let report = evaluate(&eval_opts(&held, &out, &cache)).unwrap();
    let tasks = &report.policies[0].tasks;
    assert!(!tasks.is_empty() && tasks.iter().all(|t| t.design_class == class.as_str()));
    assert!(report.checkpoint.protocol.contains(class.as_str()) && report.checkpoint.protocol.contains("no-design"));

    let e = evaluate(&EvalOptions { expect_holdout: Some(None), ..eval_opts(&held, &out, &cache) }).unwrap_err();
    let msg = format!("{e:#}");
    assert!(msg.contains(&format!("holdout_class = {}", class.as_str())) && msg.contains("none"), "{msg}");
    let e = evaluate(&EvalOptions { expect_inputs: Some(PolicyInputs::All), ..eval_opts(&held, &out, &cache) })
        .unwrap_err();
    let msg = format!("{e:#}");
    assert!(msg.contains("no-design") && msg.contains("all"), "{msg}");

    // A baseline trained under another protocol is refused too.
    let bc = train_run(dir.path(), "bc", TrainConfig { mode: Mode::MultitaskBc, ..small(1) }, 1);
    let e = evaluate(&EvalOptions { baseline: Some(bc), ..eval_opts(&held, &out, &cache) }).unwrap_err();
    let msg = format!("{e:#}");
    assert!(msg.contains("holdout_class = none") && msg.contains(&format!("holdout_class = {}", class.as_str())));
}

#[test]
fn reports_carry_intervals_and_paired_differences_and_aggregate_over_seeds() {
    let dir = tempfile::tempdir().unwrap();
    let cache = dir.path().join("cache");
    let run = train_run(dir.path(), "run", small(1), 2);
    let bc = train_run(dir.path(), "bc", TrainConfig { mode: Mode::MultitaskBc, ..small(1) }, 2);
    let out = dir.path().join("eval");
    let report = evaluate(&EvalOptions { baseline: Some(bc), ..eval_opts(&run, &out, &cache) }).unwrap();
    for p in &report.policies {
        for s in &p.settings {
            let i = s.interval_95.unwrap_or_else(|| panic!("{} {}: no interval", p.name, s.tolerance));
            assert!(i.low <= s.mean_success && s.mean_success <= i.high, "{} {}: {i:?}", p.name, s.tolerance);
        }
    }
    // maml − each other learnt policy, at every setting, from the per-task values.
    let versus: Vec<&str> = report.paired.iter().map(|d| d.versus.as_str()).collect();
    let n = report.tolerances.len();
    assert_eq!(versus.len(), 3 * n, "{versus:?}");
    for name in ["meta-init", "multitask-bc", "bc-finetuned"] {
        assert_eq!(versus.iter().filter(|v| **v == name).count(), n);
    }
    for d in &report.paired {
        let p = |name: &str| report.policies.iter().find(|p| p.name == name).unwrap();
        let s = report.tolerances.iter().position(|t| t.name == d.tolerance).unwrap();
        let expected = p("maml").settings[s].mean_success - p(&d.versus).settings[s].mean_success;
        assert!((d.mean_difference - expected).abs() < 1e-12, "{d:?}");
        assert!(d.interval_95.is_some());
    }
    let md = std::fs::read_to_string(out.join("eval.md")).unwrap();
    assert!(md.contains("maml − meta-init") && md.contains("bootstrap"), "{md}");

    // The same report twice is refused (one seed is not two); the same numbers
    // under another training seed aggregate to each of them, with a zero-width interval.
    let json = out.join("eval.json");
    let e = aggregate(&[json.clone(), json.clone()]).unwrap_err().to_string();
    assert!(e.contains("training seed") && e.contains("again"), "{e}");
    let mut twin: EvalReport = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    twin.checkpoint.seed += 1;
    let twin_path = dir.path().join("twin.json");
    std::fs::write(&twin_path, serde_json::to_string(&twin).unwrap()).unwrap();
    let a = aggregate(&[json.clone(), twin_path.clone()]).unwrap();
    for (p, q) in a.policies.iter().zip(&report.policies) {
        for (x, y) in p.settings.iter().zip(&q.settings) {
            assert_eq!(x.success.per_seed, vec![y.mean_success; 2]);
            assert_eq!(x.success.mean, y.mean_success);
            let i = x.success.interval_95.unwrap();
            assert_eq!((i.low, i.high), (y.mean_success, y.mean_success));
        }
    }
    assert_eq!(a.paired.len(), report.paired.len());
    // Same inputs, same bytes.
    let (o1, o2) = (dir.path().join("agg1"), dir.path().join("agg2"));
    write_aggregate(&[json.clone(), twin_path.clone()], &o1).unwrap();
    write_aggregate(&[json.clone(), twin_path.clone()], &o2).unwrap();
    assert_eq!(std::fs::read(o1.join("aggregate.json")).unwrap(), std::fs::read(o2.join("aggregate.json")).unwrap());
    assert!(std::fs::read_to_string(o1.join("aggregate.md")).unwrap().contains("maml − meta-init"));

    // A report of another experiment (other shots) is refused, naming the field and both values.
    let other: EvalReport = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let other = EvalReport { shots: 3, ..other };
    let other_path = dir.path().join("other.json");
    std::fs::write(&other_path, serde_json::to_string(&other).unwrap()).unwrap();
    let e = aggregate(&[json.clone(), other_path]).unwrap_err().to_string();
    assert!(e.contains("shots") && e.contains('3') && e.contains('2'), "{e}");

    // Reports that cannot be seeds of one experiment, or that contradict themselves, are refused by name.
    let base: EvalReport = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let refused = |edit: &dyn Fn(&mut EvalReport), says: &str| {
        let mut r = base.clone();
        r.checkpoint.seed += 7;
        edit(&mut r);
        let path = dir.path().join("edited.json");
        std::fs::write(&path, serde_json::to_string(&r).unwrap()).unwrap();
        let e = format!("{:#}", aggregate(&[json.clone(), path]).unwrap_err());
        assert!(e.contains(says), "{says}: {e}");
    };
    refused(&|r| r.format_version = 99, "format");
    refused(&|r| r.seed += 1, "seed (the evaluation's)");
    refused(&|r| r.checkpoint.inner_lr *= 2.0, "inner_lr");
    refused(&|r| r.step_budget = 1.5, "`step_budget` is 1.5");
    refused(&|r| r.mode = bricklay_eval_report::report::LoopMode::ClosedLoop, "mode");
    refused(&|r| r.policies[0].settings[0].mean_success = 5.0, "mean_success");
    refused(&|r| r.policies[0].settings[0].mean_success = -3.0, "mean_success");
    refused(
        &|r| {
            // The task's success and the policy's mean agree, but not with the rollouts.
            let flipped = 1.0 - r.policies[0].tasks[0].success[0];
            r.policies[0].tasks[0].success[0] = flipped;
            r.policies[0].settings[0].mean_success = flipped;
        },
        "success[0]",
    );
    refused(&|r| r.policies[0].tasks.clear(), "no task");
    refused(
        &|r| {
            r.policies[0].settings[0].interval_95 =
                Some(bricklay_eval_report::interval::Interval { low: 0.9, high: 0.1 })
        },
        "interval_95",
    );
}
