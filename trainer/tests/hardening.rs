//! The second hardening pass, on the committed sample: outputs never written
//! into a dataset, derived files (the frame cache) checked against what made
//! them, special files refused instead of read or replaced, closed pipes
//! ending quietly, and flags that do not apply refused instead of ignored.

mod common;

use std::path::Path;
use std::process::{Command, Output, Stdio};

use bricklay_eval_report::report::LoopMode;
use bricklay_trainer::{evaluate, EvalOptions};
use bricklay_trainer::{train, TrainOptions};

use common::{copy_dir, sample, sample_eval, small};

fn trainer(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_trainer")).args(args).output().unwrap()
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// A command that must fail with exit 2 (never a panic's 101) and say each of `needles`.
fn refused(out: Output, needles: &[&str]) -> String {
    let err = stderr(&out);
    assert_eq!(out.status.code(), Some(2), "{err}");
    for n in needles {
        assert!(err.contains(n), "no `{n}` in:\n{err}");
    }
    err
}

fn opts(dataset: &Path, out: &Path, cache: &Path) -> TrainOptions {
    TrainOptions {
        dataset: dataset.to_path_buf(),
        out: out.to_path_buf(),
        config: small(1),
        seed: 3,
        resume: false,
        cache_dir: Some(cache.to_path_buf()),
        progress: false,
        cuda: false,
    }
}

/// `train --out`, `eval --out` and `--cache-dir` inside a dataset (directly,
/// through `..` or through a link) are refused before anything is written,
/// and the dataset still validates.
#[test]
fn runs_evaluations_and_caches_are_never_written_inside_a_dataset() {
    let dir = tempfile::tempdir().unwrap();
    let ds = dir.path().join("ds");
    copy_dir(&sample(), &ds);
    let cache = dir.path().join("cache");
    for (out, cache_dir) in [
        (ds.clone(), cache.clone()),
        (ds.join("meta/run"), cache.clone()),
        (dir.path().join("elsewhere/../ds/data/run"), cache.clone()),
        (dir.path().join("run"), ds.join("meta/cache")),
    ] {
        let e = format!("{:#}", train(&opts(&ds, &out, &cache_dir)).unwrap_err());
        assert!(e.contains("inside the dataset"), "{}: {e}", out.display());
    }
    #[cfg(unix)]
    {
        std::os::unix::fs::symlink(ds.join("meta"), dir.path().join("link")).unwrap();
        let e = format!("{:#}", train(&opts(&ds, &dir.path().join("link/run"), &cache)).unwrap_err());
        assert!(e.contains("inside the dataset"), "{e}");
    }
    let run = dir.path().join("run");
    train(&opts(&ds, &run, &cache)).unwrap();
    let mut eval = sample_eval(&run, &ds.join("meta"), &cache);
    eval.dataset = ds.clone();
    let e = format!("{:#}", evaluate(&eval).unwrap_err());
    assert!(e.contains("inside the dataset"), "{e}");
    assert!(bricklay_schema::validate(&ds).is_valid(), "{:?}", bricklay_schema::validate(&ds).problems);
}

/// Trains a run `name` in `dir` with the frame cache `dir/cache`; the cache file.
fn trained_cache_file(dir: &Path, name: &str) -> std::path::PathBuf {
    train(&opts(&sample(), &dir.join(name), &dir.join("cache"))).unwrap();
    std::fs::read_dir(dir.join("cache"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .find(|p| p.extension().is_some_and(|x| x == "bin"))
        .expect("a cache file")
}

/// Flipped bytes in the frame cache are found by its own hash: the frames are
/// decoded again, and the run trains the checkpoint a clean cache gives.
#[test]
fn a_damaged_frame_cache_is_decoded_again_not_trained_on() {
    let dir = tempfile::tempdir().unwrap();
    let cache = dir.path().join("cache");
    let file = trained_cache_file(dir.path(), "clean");
    let mut bytes = std::fs::read(&file).unwrap();
    let n = bytes.len();
    for i in 0..2000 {
        bytes[n / 2 + i] ^= 0xa5;
    }
    std::fs::write(&file, &bytes).unwrap();
    train(&opts(&sample(), &dir.path().join("again"), &cache)).unwrap();
    let tensors = |run: &str| std::fs::read(dir.path().join(run).join("checkpoint-0001.safetensors")).unwrap();
    assert_eq!(tensors("clean"), tensors("again"), "the damaged cache changed the checkpoint");
    assert_ne!(std::fs::read(&file).unwrap(), bytes, "the damaged cache file was replaced");
}

/// A FIFO where the frame cache goes is refused at once (it used to block the
/// training forever).
#[cfg(unix)]
#[test]
fn a_fifo_in_place_of_the_cache_file_is_refused_not_read() {
    let dir = tempfile::tempdir().unwrap();
    let cache = dir.path().join("cache");
    let file = trained_cache_file(dir.path(), "first");
    std::fs::remove_file(&file).unwrap();
    assert!(Command::new("mkfifo").arg(&file).status().unwrap().success());
    let started = std::time::Instant::now();
    let e = format!("{:#}", train(&opts(&sample(), &dir.path().join("second"), &cache)).unwrap_err());
    assert!(e.contains("not a regular file"), "{e}");
    assert!(started.elapsed().as_secs() < 60);
}

/// Trains a run in `dir` and evaluates it open loop; its eval.json.
fn evaluated_run(dir: &Path) -> std::path::PathBuf {
    let (run, cache) = (dir.join("run"), dir.join("cache"));
    train(&opts(&sample(), &run, &cache)).unwrap();
    evaluate(&sample_eval(&run, &dir.join("e"), &cache)).unwrap();
    dir.join("e/eval.json")
}

/// `trainer inspect | head -1` and `trainer aggregate … | head -1`: the pipe
/// closes before the output is written; the process ends quietly (no panic),
/// with 0 or the conventional 141.
#[test]
fn closed_pipes_end_quietly() {
    let dir = tempfile::tempdir().unwrap();
    let json = evaluated_run(dir.path());
    for args in [
        vec!["inspect".to_string(), "--dataset".into(), sample().display().to_string()],
        vec![
            "aggregate".into(),
            json.display().to_string(),
            "--out".into(),
            dir.path().join("agg").display().to_string(),
        ],
    ] {
        let mut child = Command::new(env!("CARGO_BIN_EXE_trainer"))
            .args(&args)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        drop(child.stdout.take()); // the reader is gone before anything is written
        let out = child.wait_with_output().unwrap();
        let err = stderr(&out);
        assert!(matches!(out.status.code(), Some(0) | Some(141)), "{args:?}: {:?}\n{err}", out.status);
        assert!(!err.contains("panicked"), "{args:?}: {err}");
    }
}

/// Flags that do not apply are refused, not ignored: `--rollouts` with
/// `--mode wall` (which builds every brick), `--stop-on-failure` outside it;
/// `--epoch` of a checkpoint that is not there lists those that are; a shard
/// is not trained on.
#[test]
fn flags_that_do_not_apply_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    let cache = dir.path().join("cache");
    train(&opts(&sample(), &run, &cache)).unwrap();
    let (r, d, c) = (run.to_str().unwrap(), sample(), cache.to_str().unwrap());
    let d = d.to_str().unwrap();
    let base = ["eval", "--run", r, "--dataset", d, "--cache-dir", c];
    let with = |extra: &[&str]| trainer(&[&base[..], extra].concat());
    refused(with(&["--mode", "wall", "--rollouts", "3"]), &["--rollouts 3", "--mode wall"]);
    refused(with(&["--stop-on-failure"]), &["--stop-on-failure", "--mode wall"]);
    refused(with(&["--epoch", "99"]), &["--epoch 99", "allowed: 1"]);
    // A thread count that would never finish starting its pool.
    let out = Command::new(env!("CARGO_BIN_EXE_trainer"))
        .env("RAYON_NUM_THREADS", "100000")
        .args(["inspect", "--dataset", d])
        .output()
        .unwrap();
    refused(out, &["RAYON_NUM_THREADS = 100000", "allowed"]);
    // Plots inside a dataset.
    let ds = dir.path().join("ds");
    copy_dir(&sample(), &ds);
    let figs = ds.join("figs");
    refused(trainer(&["plot", "--run", r, "--out", figs.to_str().unwrap()]), &["inside the dataset"]);
    assert!(!figs.exists());

    // A shard of a sharded run.
    let shard = dir.path().join("shard");
    let config = Path::new(env!("CARGO_MANIFEST_DIR")).join("../datasets/sample.toml");
    let c =
        bricklay_dataset_gen::config::GenerationConfig::from_toml(&std::fs::read_to_string(config).unwrap()).unwrap();
    bricklay_dataset_gen::generate::run(
        &c,
        &bricklay_dataset_gen::generate::RunOptions {
            out: shard.clone(),
            jobs: 2,
            shard: Some(bricklay_dataset_gen::generate::Shard { index: 0, count: 2 }),
            resume: false,
            force: false,
            progress: false,
            report: dir.path().join("shard.run.json"),
            stop: None,
        },
    )
    .unwrap();
    let e = format!("{:#}", train(&opts(&shard, &dir.path().join("on-shard"), &cache)).unwrap_err());
    assert!(e.contains("shard 0/2") && e.contains("dataset-gen merge"), "{e}");
}

/// `aggregate --out` naming a file (here an eval.json itself) is refused as
/// such, not with "File exists".
#[test]
fn aggregate_out_must_be_a_folder() {
    let dir = tempfile::tempdir().unwrap();
    let json = evaluated_run(dir.path());
    let j = json.to_str().unwrap();
    refused(trainer(&["aggregate", j, "--out", j]), &["is not a folder", "allowed: a folder"]);
}

/// `trainer seeds` runs what `trainer train` and `trainer eval` run, seed by
/// seed, and aggregates them; options that an evaluation would refuse are
/// refused before anything trains.
#[test]
fn seeds_trains_evaluates_and_aggregates_each_seed_as_the_single_commands_do() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("small.toml");
    std::fs::write(&cfg, small(1).to_toml()).unwrap();
    let (d, c, cache) = (sample(), cfg.to_str().unwrap().to_string(), dir.path().join("cache"));
    let (d, cache) = (d.to_str().unwrap(), cache.to_str().unwrap());
    let out = dir.path().join("seeds");
    let o = out.to_str().unwrap();
    let common = ["--dataset", d, "--config", &c, "--cache-dir", cache, "--shots", "2"];
    let seeds = |extra: &[&str]| trainer(&[&["seeds", "--out", o], &common[..], extra].concat());
    // What an evaluation would refuse is refused before the first seed trains:
    // more shots and rollouts than a test task has trials, a baseline config
    // that is not multitask-bc, no epochs, no shots.
    refused(seeds(&["--rollouts", "3"]), &["--shots 2 --rollouts 3", "test task 4 has 4 trials"]);
    refused(seeds(&["--baseline-config", &c]), &["--baseline-config", "maml", "multitask-bc"]);
    refused(seeds(&["--epochs", "0"]), &["--epochs 0", "allowed: 1 ..= 100000"]);
    let no_shots = trainer(&["seeds", "--out", o, "--dataset", d, "--config", &c, "--shots", "0"]);
    refused(no_shots, &["--shots 0", "allowed: 1 or more"]);
    assert!(!out.exists(), "nothing trained or written before a refusal");

    // A mode named twice is evaluated once; --rollouts is open and closed loop's.
    let ok = seeds(&["--seeds", "2", "--modes", "open-loop,open-loop", "--rollouts", "2"]);
    assert!(ok.status.success(), "{}", stderr(&ok));
    let printed = String::from_utf8_lossy(&ok.stdout).into_owned();
    assert_eq!(printed.matches("aggregate.json and").count(), 1, "one aggregate for the mode named twice:\n{printed}");
    assert_eq!(printed.matches("eval.json and").count(), 2, "one evaluation a seed:\n{printed}");
    // Seed 0 by hand: the same run and the same evaluation, byte for byte.
    let single = dir.path().join("single");
    let s = single.to_str().unwrap();
    let t = trainer(&["train", "--dataset", d, "--out", s, "--config", &c, "--seed", "0", "--cache-dir", cache]);
    assert!(t.status.success(), "{}", stderr(&t));
    let e = trainer(&["eval", "--run", s, "--dataset", d, "--cache-dir", cache, "--shots", "2", "--rollouts", "2"]);
    assert!(e.status.success(), "{}", stderr(&e));
    let read = |p: &Path| std::fs::read(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
    let ckpt = "checkpoint-0001.safetensors";
    assert_eq!(read(&out.join("seed-0/train").join(ckpt)), read(&single.join(ckpt)));
    assert_ne!(read(&out.join("seed-0/train").join(ckpt)), read(&out.join("seed-1/train").join(ckpt)), "seeds differ");
    assert_eq!(read(&out.join("seed-0/open-loop/eval.json")), read(&single.join("eval.json")));
    let agg: serde_json::Value =
        serde_json::from_slice(&read(&out.join("aggregate-open-loop/aggregate.json"))).unwrap();
    // Each run's report is named relative to --out: the aggregate does not depend on where it is.
    let named: Vec<&str> = agg["runs"].as_array().unwrap().iter().map(|r| r["report"].as_str().unwrap()).collect();
    assert_eq!(named, ["seed-0/open-loop/eval.json", "seed-1/open-loop/eval.json"]);
    assert!(!out.join("aggregate-closed-loop").exists(), "only the modes asked for");

    // Run again: the finished runs are resumed as they are, the results the same.
    let before = read(&out.join("seed-1/open-loop/eval.json"));
    let again = seeds(&["--seeds", "2", "--modes", "open-loop", "--rollouts", "2"]);
    assert!(again.status.success(), "{}", stderr(&again));
    assert_eq!(read(&out.join("seed-1/open-loop/eval.json")), before);
}

/// `trainer failures` counts every rollout of the policy once, in the row of
/// its design class and its brick's course (recounted here from eval.json and
/// the dataset's episodes table), and refuses another dataset, policy or setting.
#[test]
fn failures_tally_each_rollout_by_class_and_course() {
    let dir = tempfile::tempdir().unwrap();
    let (run, cache) = (dir.path().join("run"), dir.path().join("cache"));
    train(&opts(&sample(), &run, &cache)).unwrap();
    let closed = EvalOptions { mode: LoopMode::ClosedLoop, ..sample_eval(&run, &dir.path().join("e"), &cache) };
    let report = evaluate(&closed).unwrap();
    let json = dir.path().join("e/eval.json");
    let (j, d) = (json.to_str().unwrap(), sample());
    let d = d.to_str().unwrap();
    let out = trainer(&["failures", j, "--dataset", d, "--policy", "maml", "--json"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let table: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!((table["policy"].as_str(), table["setting"].as_str()), (Some("maml"), Some("strict")));
    // The recount: (class, course) → ending → rollouts.
    let ds = bricklay_schema::Dataset::open(sample()).unwrap();
    let mut expected = std::collections::BTreeMap::<(String, u64), std::collections::BTreeMap<String, u64>>::new();
    let maml = report.policies.iter().find(|p| p.name == "maml").unwrap();
    for t in &maml.tasks {
        for r in &t.rollouts {
            let course = ds.episode(r.episode_index).unwrap().course as u64;
            for class in [t.design_class.clone(), "all".into()] {
                *expected
                    .entry((class, course))
                    .or_default()
                    .entry(r.settings[0].ending.as_str().into())
                    .or_default() += 1;
            }
        }
    }
    let mut got = std::collections::BTreeMap::new();
    for row in table["rows"].as_array().unwrap() {
        let key = (row["design_class"].as_str().unwrap().to_string(), row["course"].as_u64().unwrap());
        let endings: std::collections::BTreeMap<String, u64> =
            row["endings"].as_object().unwrap().iter().map(|(k, v)| (k.clone(), v.as_u64().unwrap())).collect();
        assert_eq!(row["rollouts"].as_u64().unwrap(), endings.values().sum::<u64>());
        got.insert(key, endings);
    }
    assert_eq!(got, expected);
    let md = trainer(&["failures", j, "--dataset", d]);
    assert!(String::from_utf8_lossy(&md.stdout).contains("| class | course | rollouts |"), "{}", stderr(&md));
    refused(trainer(&["failures", j, "--dataset", d, "--policy", "nobody"]), &["--policy nobody", "maml, meta-init"]);
    refused(trainer(&["failures", j, "--dataset", d, "--setting", "x"]), &["--setting x", "strict"]);
    // The setting is found by name: the report's tolerances listed the other way round change nothing.
    let mut reversed: serde_json::Value = serde_json::from_slice(&std::fs::read(&json).unwrap()).unwrap();
    reversed["tolerances"].as_array_mut().unwrap().reverse();
    let rev = dir.path().join("reversed.json");
    std::fs::write(&rev, serde_json::to_vec(&reversed).unwrap()).unwrap();
    let again = trainer(&["failures", rev.to_str().unwrap(), "--dataset", d, "--setting", "strict", "--json"]);
    assert_eq!(String::from_utf8_lossy(&again.stdout), String::from_utf8_lossy(&out.stdout), "{}", stderr(&again));
    // A tampered episodes table (another brick's course) fails its checksum.
    let tampered = dir.path().join("tampered");
    copy_dir(&sample(), &tampered);
    let episodes = walk_parquet(&tampered.join("meta/episodes"));
    let mut bytes = std::fs::read(&episodes).unwrap();
    let at = bytes.len() / 2;
    bytes[at] ^= 1;
    std::fs::write(&episodes, bytes).unwrap();
    refused(trainer(&["failures", j, "--dataset", tampered.to_str().unwrap()]), &["meta/episodes"]);
    let synthetic = dir.path().join("synthetic");
    bricklay_schema::synthetic::write_synthetic(&synthetic, &Default::default()).unwrap();
    refused(
        trainer(&["failures", j, "--dataset", synthetic.to_str().unwrap()]),
        &["content hash", "the dataset it ran on"],
    );
}

/// The one parquet file under `dir`.
fn walk_parquet(dir: &Path) -> std::path::PathBuf {
    let mut found = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else if p.extension().is_some_and(|x| x == "parquet") {
                found.push(p);
            }
        }
    }
    assert_eq!(found.len(), 1, "{found:?}");
    found.remove(0)
}
