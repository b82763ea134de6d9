//! End-to-end behaviour of `tune()` and `trainer tune` on the committed sample
//! (5 tasks × 4 trajectories: three train, one validation, one test task).

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;

use bricklay_trainer::{trial_dir, TuneOptions};
use bricklay_trainer::{tune, SearchSpace, TrainConfig, TrialParams};

fn sample() -> PathBuf {
    common::sample()
}

/// A base config small enough for seconds-long searches: 32×18 images, tiny
/// layers, Table 1's learning rates (the search draws its own).
fn small(epochs: usize) -> TrainConfig {
    let d = TrainConfig::default();
    TrainConfig { inner_lr: d.inner_lr, outer_lr: d.outer_lr, ..common::small(epochs) }
}

fn opts(out: &Path, trials: usize, epochs: usize, cache: &Path) -> TuneOptions {
    TuneOptions {
        dataset: sample(),
        out: out.to_path_buf(),
        base: small(epochs),
        space: SearchSpace::default(),
        trials,
        seed: 5,
        resume: false,
        cache_dir: Some(cache.to_path_buf()),
        progress: false,
        cuda: false,
    }
}

/// One parsed row of results.csv.
#[derive(Debug, PartialEq)]
struct Row {
    rank: usize,
    trial: usize,
    params: TrialParams,
    score: f32,
    val_query_loss: f32,
}

fn read_csv(path: &Path) -> (String, Vec<Row>) {
    let text = std::fs::read_to_string(path).unwrap();
    let mut lines = text.lines();
    let header = lines.next().unwrap().to_string();
    let rows = lines
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            assert_eq!(f.len(), 12, "{l}");
            Row {
                rank: f[0].parse().unwrap(),
                trial: f[1].parse().unwrap(),
                params: TrialParams {
                    meta_batch: f[2].parse().unwrap(),
                    inner_steps: f[3].parse().unwrap(),
                    inner_lr: f[4].parse().unwrap(),
                    outer_lr: f[5].parse().unwrap(),
                    first_order: f[6].parse().unwrap(),
                    position_weight: f[7].parse().unwrap(),
                    orientation_weight: f[8].parse().unwrap(),
                },
                score: f[9].parse().unwrap(),
                val_query_loss: f[10].parse().unwrap(),
            }
        })
        .collect();
    (header, rows)
}

fn config_of(path: &Path) -> TrainConfig {
    TrainConfig::from_toml(&std::fs::read_to_string(path).unwrap()).unwrap()
}

#[test]
fn a_tiny_search_writes_ranked_results_and_the_best_config() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("tune");
    let o = opts(&out, 3, 1, dir.path());
    let summary = tune(&o).unwrap();
    let (header, rows) = read_csv(&out.join("results.csv"));
    assert_eq!(
        header,
        "rank,trial,meta_batch,inner_steps,inner_lr,outer_lr,first_order,position_weight,orientation_weight,\
         score,val_query_loss,seconds"
    );
    assert_eq!(rows.len(), 3);
    assert_eq!(rows.iter().map(|r| r.rank).collect::<Vec<_>>(), [1, 2, 3]);
    let mut trials: Vec<usize> = rows.iter().map(|r| r.trial).collect();
    trials.sort();
    assert_eq!(trials, [0, 1, 2]);
    assert!(rows.windows(2).all(|w| w[0].score <= w[1].score), "{rows:?}");
    for r in &rows {
        assert!(r.score.is_finite() && r.score > 0.0, "{r:?}");
        let p = &r.params;
        assert!((3..=8).contains(&p.meta_batch) && (1..=5).contains(&p.inner_steps), "{p:?}");
        assert!((1e-4..=5e-3).contains(&p.inner_lr) && (1e-4..=1e-3).contains(&p.outer_lr), "{p:?}");
        assert!((0.1..=1.5).contains(&p.position_weight) && (0.1..=1.5).contains(&p.orientation_weight), "{p:?}");
        // The row's values are what the trial trained with (its config and checkpoint).
        let trained = p.apply(&o.base);
        assert_eq!(config_of(&trial_dir(&out, r.trial).join("config.toml")), trained);
        let meta: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(trial_dir(&out, r.trial).join("checkpoint-0001.json")).unwrap(),
        )
        .unwrap();
        assert_eq!(serde_json::from_value::<TrainConfig>(meta["config"].clone()).unwrap(), trained);
        assert_eq!(meta["metrics"][0]["val_query_loss"].as_f64().unwrap() as f32, r.val_query_loss);
    }
    // The score is not the trials' own validation loss (their pose weights differ from Table 1's).
    assert!(rows.iter().all(|r| r.score != r.val_query_loss), "{rows:?}");
    // The summary is the CSV.
    assert_eq!(summary.ranked.len(), 3);
    for (s, r) in summary.ranked.iter().zip(&rows) {
        assert_eq!((s.trial, s.params, s.score, s.val_query_loss), (r.trial, r.params, r.score, r.val_query_loss));
    }
    // best.toml: a full, valid config, the best row's values on the base config.
    let best = config_of(&out.join("best.toml"));
    best.validate().unwrap();
    assert_eq!(best, rows[0].params.apply(&o.base));
    assert_eq!(best, summary.best_config);
    assert_eq!(summary.reused, 0);
}

#[test]
fn with_table_1_weights_the_score_is_the_validation_loss() {
    let dir = tempfile::tempdir().unwrap();
    let mut o = opts(&dir.path().join("tune"), 2, 1, dir.path());
    let t1 = TrainConfig::default();
    o.space.position_weight = [t1.position_weight; 2];
    o.space.orientation_weight = [t1.orientation_weight; 2];
    let s = tune(&o).unwrap();
    // Two strata of the Latin hypercube: one first-order trial and one second-order.
    assert_eq!(s.ranked.iter().filter(|r| r.params.first_order).count(), 1);
    for r in &s.ranked {
        assert!(r.score.is_finite());
        assert_eq!(r.score.to_bits(), r.val_query_loss.to_bits(), "{r:?}");
    }
}

#[test]
fn same_seed_same_results_and_resume_finishes_an_interrupted_search() {
    let dir = tempfile::tempdir().unwrap();
    let without_seconds = |out: &Path| -> Vec<String> {
        let text = std::fs::read_to_string(out.join("results.csv")).unwrap();
        text.lines().map(|l| l.rsplit_once(',').unwrap().0.to_string()).collect()
    };
    let a = dir.path().join("a");
    tune(&opts(&a, 3, 2, dir.path())).unwrap();
    let b = dir.path().join("b");
    tune(&opts(&b, 3, 2, dir.path())).unwrap();
    assert_eq!(without_seconds(&a), without_seconds(&b));
    assert_eq!(std::fs::read(a.join("best.toml")).unwrap(), std::fs::read(b.join("best.toml")).unwrap());
    let mut other = opts(&dir.path().join("c"), 3, 2, dir.path());
    other.seed = 6;
    tune(&other).unwrap();
    assert_ne!(without_seconds(&a), without_seconds(&dir.path().join("c")));

    // Interrupt b: trial 1 stopped after its first epoch, trial 2 never started.
    std::fs::remove_file(trial_dir(&b, 1).join("result.json")).unwrap();
    std::fs::remove_file(trial_dir(&b, 1).join("checkpoint-0002.json")).unwrap();
    std::fs::remove_file(trial_dir(&b, 1).join("checkpoint-0002.safetensors")).unwrap();
    std::fs::remove_dir_all(trial_dir(&b, 2)).unwrap();
    std::fs::remove_file(b.join("best.toml")).unwrap();
    // Without --resume the folder is refused; with other settings too.
    let err = format!("{:#}", tune(&opts(&b, 3, 2, dir.path())).unwrap_err());
    assert!(err.contains("--resume"), "{err}");
    let mut o = opts(&b, 4, 2, dir.path());
    o.resume = true;
    let err = format!("{:#}", tune(&o).unwrap_err());
    assert!(err.contains("--trials 3, not 4"), "{err}");
    let mut o = opts(&b, 3, 2, dir.path());
    o.resume = true;
    o.space.inner_steps = [1, 2];
    let err = format!("{:#}", tune(&o).unwrap_err());
    assert!(err.contains("search space") && err.contains("inner_steps = [1, 5]"), "{err}");
    let mut o = opts(&b, 3, 3, dir.path());
    o.resume = true;
    let err = format!("{:#}", tune(&o).unwrap_err());
    assert!(err.contains("base config") && err.contains("`epochs = 2`, not `epochs = 3`"), "{err}");
    let mut o = opts(&b, 3, 2, dir.path());
    o.resume = true;
    let s = tune(&o).unwrap();
    assert_eq!(s.reused, 1);
    assert_eq!(without_seconds(&a), without_seconds(&b));
    assert_eq!(std::fs::read(a.join("best.toml")).unwrap(), std::fs::read(b.join("best.toml")).unwrap());
    // Resuming a finished search reuses everything.
    assert_eq!(tune(&o).unwrap().reused, 3);
}

#[test]
fn bad_inputs_are_refused_before_any_trial() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("tune");
    let msg = |o: TuneOptions| format!("{:#}", tune(&o).unwrap_err());
    let m = msg(opts(&out, 0, 1, dir.path()));
    assert!(m.contains("--trials") && m.contains("0") && m.contains("1 ..= 10000"), "{m}");
    let mut o = opts(&out, 2, 1, dir.path());
    o.dataset = dir.path().join("no-such-dataset");
    let m = msg(o);
    assert!(m.contains("no-such-dataset"), "{m}");
    let mut o = opts(&out, 2, 1, dir.path());
    o.space.meta_batch = [9, 3];
    let m = msg(o);
    assert!(m.contains("search.meta_batch") && m.contains("[9, 3]") && m.contains("1 <= lo <= hi <= 256"), "{m}");
    let m = msg(opts(&out, 2, 0, dir.path()));
    assert!(m.contains("epochs") && m.contains("1 ..= 100000"), "{m}");
    let mut o = opts(&out, 2, 1, dir.path());
    o.base.mode = bricklay_trainer::Mode::MultitaskBc;
    let m = msg(o);
    assert!(m.contains("mode") && m.contains("maml"), "{m}");
    // The default 5 + 5 trajectories do not fit the sample's tasks of 4.
    let mut o = opts(&out, 2, 1, dir.path());
    o.base = TrainConfig { epochs: 1, ..TrainConfig::default() };
    let m = msg(o);
    assert!(m.contains("support + query") && m.contains("at most 4"), "{m}");
    let mut o = opts(&out, 2, 1, dir.path());
    o.resume = true;
    let m = msg(o);
    assert!(m.contains("--resume") && m.contains("tune.json"), "{m}");
    assert!(!out.exists(), "nothing is written before the checks pass");
}

#[test]
fn the_cli_prints_the_table_best_first_and_names_bad_files() {
    let dir = tempfile::tempdir().unwrap();
    let trainer = env!("CARGO_BIN_EXE_trainer");
    let base = dir.path().join("base.toml");
    std::fs::write(&base, small(1).to_toml()).unwrap();
    let out = dir.path().join("tune");
    let run = |args: &[&str]| {
        let mut c = Command::new(trainer);
        c.args(["tune", "--dataset"]).arg(sample()).arg("--out").arg(&out).arg("--cache-dir").arg(dir.path());
        c.args(args).output().unwrap()
    };
    let ok = run(&["--trials", "2", "--config", base.to_str().unwrap(), "--seed", "1"]);
    let stdout = String::from_utf8_lossy(&ok.stdout);
    assert!(ok.status.success(), "{stdout}\n{}", String::from_utf8_lossy(&ok.stderr));
    let lines: Vec<&str> = stdout.lines().collect();
    assert!(lines[0]
        .split_whitespace()
        .eq("rank trial meta_batch inner_steps inner_lr outer_lr first_order pos_w ori_w score val_query seconds"
            .split_whitespace()));
    let (_, rows) = read_csv(&out.join("results.csv"));
    for (line, row) in lines[1..3].iter().zip(&rows) {
        let f: Vec<&str> = line.split_whitespace().collect();
        assert_eq!((f[0], f[1]), (row.rank.to_string().as_str(), row.trial.to_string().as_str()), "{stdout}");
    }
    assert!(stdout.contains("best.toml"), "{stdout}");

    let space = dir.path().join("space.toml");
    std::fs::write(&space, "inner_lr = [0.01, 0.001]\n").unwrap();
    let bad = run(&["--trials", "2", "--space", space.to_str().unwrap()]);
    let stderr = String::from_utf8_lossy(&bad.stderr);
    assert_eq!(bad.status.code(), Some(2));
    assert!(stderr.contains("space.toml") && stderr.contains("search.inner_lr") && stderr.contains("[0.01, 0.001]"));
}
