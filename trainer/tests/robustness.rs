//! What the trainer does with damaged inputs, concurrent runs, interruptions and
//! diverging runs, on the committed sample: damaged dataset files and
//! checkpoints are refused by name, a shared frame cache is written by one
//! process at a time, no temporary file outlives an error or an interruption,
//! a resumed run is the run it continues, and eval rolls out only trials there are.

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use bricklay_schema::checksums::sha256_file;
use bricklay_trainer::stop::Diverged;
use bricklay_trainer::{evaluate, EvalOptions};
use bricklay_trainer::{train, TrainConfig, TrainOptions, TrainingData};

use common::{copy_dir, relist, sample, sample_eval, small};

fn opts(out: &Path, config: TrainConfig, cache: &Path) -> TrainOptions {
    TrainOptions {
        dataset: sample(),
        out: out.to_path_buf(),
        config,
        seed: 42,
        resume: false,
        cache_dir: Some(cache.to_path_buf()),
        progress: false,
        cuda: false,
    }
}

/// Every file under `dir` (recursively) whose name ends with `suffix`.
fn files_ending(dir: &Path, suffix: &str) -> Vec<PathBuf> {
    let mut out = Vec::new();
    for e in std::fs::read_dir(dir).into_iter().flatten().flatten() {
        let p = e.path();
        if p.is_dir() {
            out.extend(files_ending(&p, suffix));
        } else if p.to_string_lossy().ends_with(suffix) {
            out.push(p);
        }
    }
    out
}

fn flip_byte(path: &Path, at: usize) {
    let mut bytes = std::fs::read(path).unwrap();
    let at = at.min(bytes.len() - 1);
    bytes[at] ^= 0x55;
    std::fs::write(path, bytes).unwrap();
}

fn err(r: anyhow::Result<impl std::fmt::Debug>) -> String {
    format!("{:#}", r.unwrap_err())
}

#[test]
fn a_damaged_dataset_is_refused_naming_the_file_even_from_a_warm_cache() {
    let dir = tempfile::tempdir().unwrap();
    let (data, cache) = (dir.path().join("data"), dir.path().join("cache"));
    copy_dir(&sample(), &data);
    let warm = TrainingData::load(&data, 4, Some(&cache)).unwrap();
    assert!(!warm.from_cache);
    assert!(TrainingData::load(&data, 4, Some(&cache)).unwrap().from_cache);
    for rel in [
        "data/chunk-000/file-000.parquet",
        "videos/observation.images.rgb/chunk-000/file-003.gif",
        "videos/observation.images.depth/chunk-000/file-017.gif",
        "meta/stats.json",
        "meta/episodes/chunk-000/file-000.parquet",
    ] {
        let path = data.join(rel);
        let original = std::fs::read(&path).unwrap();
        flip_byte(&path, original.len() / 2);
        let e = err(TrainingData::load(&data, 4, Some(&cache)));
        assert!(e.contains(rel) && e.contains("SHA-256") && e.contains("SHA256SUMS"), "{rel}: {e}");
        let mut o = opts(&dir.path().join("run"), small(1), &cache);
        o.dataset = data.clone();
        let e = err(train(&o));
        assert!(e.contains(rel), "{rel}: {e}");
        std::fs::write(&path, original).unwrap();
    }
    assert!(!dir.path().join("run").exists(), "nothing is written for a damaged dataset");
    // A file the trainer reads that SHA256SUMS does not list.
    let sums = data.join("SHA256SUMS");
    let text = std::fs::read_to_string(&sums).unwrap();
    let kept: String = text.lines().filter(|l| !l.ends_with("meta/stats.json")).map(|l| format!("{l}\n")).collect();
    std::fs::write(&sums, kept).unwrap();
    let e = err(TrainingData::load(&data, 4, Some(&cache)));
    assert!(e.contains("meta/stats.json") && e.contains("not listed"), "{e}");
    std::fs::write(&sums, text).unwrap();
    let again = TrainingData::load(&data, 4, Some(&cache)).unwrap();
    assert!(again.from_cache);
    assert_eq!(again.content_hash, warm.content_hash);
}

#[test]
fn a_failed_decode_leaves_no_temporary_file() {
    let dir = tempfile::tempdir().unwrap();
    let (data, cache) = (dir.path().join("data"), dir.path().join("cache"));
    copy_dir(&sample(), &data);
    // A GIF cut short, listed with its new hash: the checks pass, the decode fails.
    let rel = "videos/observation.images.rgb/chunk-000/file-015.gif";
    let bytes = std::fs::read(data.join(rel)).unwrap();
    std::fs::write(data.join(rel), &bytes[..bytes.len() / 2]).unwrap();
    relist(&data, rel);
    let e = err(TrainingData::load(&data, 4, Some(&cache)));
    assert!(e.contains(rel), "{e}");
    assert!(files_ending(&cache, ".tmp").is_empty(), "{:?}", files_ending(&cache, ".tmp"));
    assert!(files_ending(&cache, ".bin").is_empty(), "no cache file for a failed decode");
}

/// The README's two trainings side by side: two `trainer train` processes
/// sharing a cold frame cache both train on the right frames.
#[test]
fn two_trainings_side_by_side_share_a_cold_cache() {
    let dir = tempfile::tempdir().unwrap();
    let cache = dir.path().join("cache");
    let config = dir.path().join("small.toml");
    std::fs::write(&config, small(1).to_toml()).unwrap();
    let start = |run: &str| {
        Command::new(env!("CARGO_BIN_EXE_trainer"))
            .args(["train", "--seed", "42", "--dataset"])
            .arg(sample())
            .arg("--out")
            .arg(dir.path().join(run))
            .arg("--config")
            .arg(&config)
            .arg("--cache-dir")
            .arg(&cache)
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap()
    };
    let (a, b) = (start("a"), start("b"));
    for p in [a, b] {
        let out = p.wait_with_output().unwrap();
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    }
    train(&TrainOptions { cache_dir: None, ..opts(&dir.path().join("memory"), small(1), &cache) }).unwrap();
    let read = |run: &str| std::fs::read(dir.path().join(run).join("checkpoint-0001.safetensors")).unwrap();
    assert_eq!(read("a"), read("memory"));
    assert_eq!(read("b"), read("memory"));
    assert_eq!(files_ending(&cache, ".bin").len(), 1);
    assert!(files_ending(&cache, ".tmp").is_empty());
}

/// A checkpoint's tensors file must have the SHA-256 its sidecar records, and
/// finite values; a sidecar from before the field loads with a warning.
#[test]
fn damaged_or_non_finite_checkpoints_are_refused_on_resume_and_eval() {
    let dir = tempfile::tempdir().unwrap();
    let (run, cache) = (dir.path().join("run"), dir.path().join("cache"));
    train(&opts(&run, small(1), &cache)).unwrap();
    let tensors = run.join("checkpoint-0001.safetensors");
    let sidecar = run.join("checkpoint-0001.json");
    let (good_tensors, good_sidecar) = (std::fs::read(&tensors).unwrap(), std::fs::read_to_string(&sidecar).unwrap());
    let meta: serde_json::Value = serde_json::from_str(&good_sidecar).unwrap();
    assert_eq!(meta["tensors_sha256"].as_str().unwrap(), sha256_file(&tensors).unwrap());
    let resume = || {
        let mut o = opts(&run, small(2), &cache);
        o.resume = true;
        train(&o)
    };
    let eval = || evaluate(&sample_eval(&run, &dir.path().join("eval"), &cache));
    // A flipped byte in the tensor data.
    flip_byte(&tensors, good_tensors.len() - 100);
    for e in [err(resume()), err(eval())] {
        assert!(e.contains("checkpoint-0001.safetensors") && e.contains("SHA-256") && e.contains("damaged"), "{e}");
    }
    // A NaN weight, with the sidecar's hash updated to match: refused, naming the tensor.
    let mut map = candle_core::safetensors::load_buffer(&good_tensors, &candle_core::Device::Cpu).unwrap();
    let name = "policy.fc2.bias";
    let t = map.get(name).unwrap_or_else(|| panic!("{name} in {:?}", map.keys()));
    let nan = (t.ones_like().unwrap() * f64::NAN).unwrap();
    map.insert(name.to_string(), nan);
    candle_core::safetensors::save(&map, &tensors).unwrap();
    let rehash = |text: &str| {
        let mut meta: serde_json::Value = serde_json::from_str(text).unwrap();
        meta["tensors_sha256"] = sha256_file(&tensors).unwrap().into();
        std::fs::write(&sidecar, serde_json::to_string_pretty(&meta).unwrap()).unwrap();
    };
    rehash(&good_sidecar);
    for e in [err(resume()), err(eval())] {
        assert!(e.contains(&format!("`{name}`")) && e.contains("NaN") && e.contains("non-finite"), "{e}");
    }
    assert!(!run.join("checkpoint-0002.json").exists());
    // A sidecar without the tensors' hash: refused, not loaded unverified.
    std::fs::write(&tensors, &good_tensors).unwrap();
    let mut old: serde_json::Value = serde_json::from_str(&good_sidecar).unwrap();
    old.as_object_mut().unwrap().remove("tensors_sha256");
    std::fs::write(&sidecar, serde_json::to_string_pretty(&old).unwrap()).unwrap();
    for e in [err(resume()), err(eval())] {
        assert!(e.contains("records no `tensors_sha256`") && e.contains("not loaded"), "{e}");
    }
    // An edited sidecar (its config, seed or protocol), the tensors untouched:
    // refused by resume and eval alike, as the tensors file carries the sidecar's hash.
    for (key, value) in [
        ("/config/inner_lr", serde_json::json!(0.5)),
        ("/config/mode", serde_json::json!("multitask-bc")),
        ("/seed", serde_json::json!(7)),
        ("/metrics/0/meta_loss", serde_json::json!(0.125)),
    ] {
        let mut edited: serde_json::Value = serde_json::from_str(&good_sidecar).unwrap();
        *edited.pointer_mut(key).unwrap_or_else(|| panic!("{key} in the sidecar")) = value;
        std::fs::write(&sidecar, serde_json::to_string_pretty(&edited).unwrap()).unwrap();
        // As the CLI's --resume does: the checkpoint's own (edited) config and seed.
        let mut o = opts(&run, serde_json::from_value(edited["config"].clone()).unwrap(), &cache);
        o.config.epochs = 2;
        o.seed = edited["seed"].as_u64().unwrap();
        o.resume = true;
        for e in [err(train(&o)), err(eval())] {
            assert!(e.contains("the sidecar was edited after training"), "{key}: {e}");
        }
    }
    // The sidecar as written, reformatted: the same values, accepted.
    let same: serde_json::Value = serde_json::from_str(&good_sidecar).unwrap();
    std::fs::write(&sidecar, serde_json::to_string(&same).unwrap()).unwrap();
    eval().unwrap();
    assert_eq!(resume().unwrap().metrics.len(), 2);
}

/// A run whose loss stops being finite stops with an error, keeping the last
/// good checkpoint (here: a resumed checkpoint whose weights are so large that
/// the forward pass overflows).
#[test]
fn a_diverging_run_stops_and_keeps_its_last_good_checkpoint() {
    let dir = tempfile::tempdir().unwrap();
    let (run, cache) = (dir.path().join("run"), dir.path().join("cache"));
    train(&opts(&run, small(1), &cache)).unwrap();
    let tensors = run.join("checkpoint-0001.safetensors");
    let sidecar = run.join("checkpoint-0001.json");
    let mut map = candle_core::safetensors::load(&tensors, &candle_core::Device::Cpu).unwrap();
    for (k, t) in map.iter_mut() {
        if k.starts_with("policy.") {
            *t = (&*t * 1e30).unwrap();
        }
    }
    candle_core::safetensors::save(&map, &tensors).unwrap();
    let mut meta: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&sidecar).unwrap()).unwrap();
    meta["tensors_sha256"] = sha256_file(&tensors).unwrap().into();
    std::fs::write(&sidecar, serde_json::to_string_pretty(&meta).unwrap()).unwrap();
    let kept = (std::fs::read(&tensors).unwrap(), std::fs::read(&sidecar).unwrap());

    let mut o = opts(&run, small(3), &cache);
    o.resume = true;
    let e = train(&o).unwrap_err();
    let d = e.downcast_ref::<Diverged>().unwrap_or_else(|| panic!("{e:#}"));
    assert_eq!(d.epoch, 2);
    assert_eq!(d.last_checkpoint.as_deref(), Some(sidecar.as_path()));
    let msg = format!("{e:#}");
    assert!(msg.contains("meta loss") && msg.contains("diverged") && msg.contains("checkpoint-0001.json"), "{msg}");
    assert!(!run.join("checkpoint-0002.json").exists() && !run.join("checkpoint-0002.safetensors").exists());
    assert_eq!((std::fs::read(&tensors).unwrap(), std::fs::read(&sidecar).unwrap()), kept);
    assert!(files_ending(&run, ".partial").is_empty() && files_ending(&run, ".tmp").is_empty());
    // The binary exits non-zero with the same message.
    let out = Command::new(env!("CARGO_BIN_EXE_trainer"))
        .args(["train", "--resume", "--epochs", "3", "--dataset"])
        .arg(sample())
        .arg("--out")
        .arg(&run)
        .arg("--cache-dir")
        .arg(&cache)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert!(stderr.contains("diverged") && stderr.contains("checkpoint-0001.json"), "{stderr}");
}

#[test]
fn resume_refuses_another_config_or_seed_naming_both_values() {
    let dir = tempfile::tempdir().unwrap();
    let (run, cache) = (dir.path().join("run"), dir.path().join("cache"));
    train(&opts(&run, small(2), &cache)).unwrap();
    let resume = |cfg: TrainConfig, seed: u64| {
        let mut o = opts(&run, cfg, &cache);
        o.resume = true;
        o.seed = seed;
        err(train(&o))
    };
    let e = resume(small(3), 999);
    assert!(e.contains("seed 42, not 999") && e.contains("checkpoint 2"), "{e}");
    let e = resume(TrainConfig { outer_lr: 0.001, ..small(3) }, 42);
    assert!(e.contains("`outer_lr` = 0.003") && e.contains("has 0.001"), "{e}");
    let mut cfg = small(3);
    cfg.policy.hidden = 32;
    let e = resume(cfg, 42);
    assert!(e.contains("`policy.hidden` = 16") && e.contains("has 32"), "{e}");
    let e = resume(small(1), 42);
    assert!(e.contains("`epochs` = 1") && e.contains("at least 2"), "{e}");
    assert!(!run.join("checkpoint-0003.json").exists());
}

/// `trainer train --resume` without `--config` and `--seed` continues the
/// checkpoint's own config and seed, epochs included.
#[test]
fn the_cli_resumes_with_the_checkpoints_config_and_seed() {
    let dir = tempfile::tempdir().unwrap();
    let (run, cache) = (dir.path().join("run"), dir.path().join("cache"));
    let config = dir.path().join("small.toml");
    std::fs::write(&config, small(3).to_toml()).unwrap();
    let trainer = |args: &[&str]| {
        let mut c = Command::new(env!("CARGO_BIN_EXE_trainer"));
        c.args(["train", "--dataset"]).arg(sample()).arg("--out").arg(&run).arg("--cache-dir").arg(&cache);
        let out = c.args(args).output().unwrap();
        (out.status.code(), String::from_utf8_lossy(&out.stderr).into_owned())
    };
    let (code, stderr) = trainer(&["--config", config.to_str().unwrap(), "--seed", "5"]);
    assert_eq!(code, Some(0), "{stderr}");
    // As if stopped after epoch 2.
    let uninterrupted = std::fs::read(run.join("checkpoint-0003.safetensors")).unwrap();
    std::fs::remove_file(run.join("checkpoint-0003.safetensors")).unwrap();
    std::fs::remove_file(run.join("checkpoint-0003.json")).unwrap();
    let (code, stderr) = trainer(&["--resume", "--seed", "6"]);
    assert_eq!(code, Some(2), "{stderr}");
    assert!(stderr.contains("seed 5, not 6"), "{stderr}");
    // Continues to the config's 3 epochs (not the default 60) with seed 5.
    let (code, stderr) = trainer(&["--resume"]);
    assert_eq!(code, Some(0), "{stderr}");
    assert!(run.join("checkpoint-0003.json").exists() && !run.join("checkpoint-0004.json").exists());
    let whole = dir.path().join("whole");
    train(&TrainOptions { seed: 5, ..opts(&whole, small(3), &cache) }).unwrap();
    let read = |r: &Path| std::fs::read(r.join("checkpoint-0003.safetensors")).unwrap();
    assert_eq!(read(&run), uninterrupted);
    assert_eq!(read(&run), read(&whole));
    let (code, stderr) = trainer(&["--resume", "--epochs", "4"]);
    assert_eq!(code, Some(0), "{stderr}");
    assert!(run.join("checkpoint-0004.json").exists());
}

/// SIGTERM (as SIGINT) stops a training after its current meta-step: exit
/// 130, how to resume, the last checkpoint kept, no temporary file; the resumed
/// run ends where an uninterrupted one does.
#[cfg(unix)]
#[test]
fn a_terminated_training_stops_cleanly_and_resumes() {
    let dir = tempfile::tempdir().unwrap();
    let (run, cache) = (dir.path().join("run"), dir.path().join("cache"));
    let config = dir.path().join("small.toml");
    std::fs::write(&config, small(100_000).to_toml()).unwrap();
    let child = Command::new(env!("CARGO_BIN_EXE_trainer"))
        .args(["train", "--seed", "42", "--dataset"])
        .arg(sample())
        .arg("--out")
        .arg(&run)
        .arg("--config")
        .arg(&config)
        .arg("--cache-dir")
        .arg(&cache)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let started = Instant::now();
    while !run.join("checkpoint-0002.json").exists() {
        assert!(started.elapsed() < Duration::from_secs(120), "no second checkpoint after 2 minutes");
        std::thread::sleep(Duration::from_millis(20));
    }
    let killed = Command::new("kill").arg("-TERM").arg(child.id().to_string()).status().unwrap();
    assert!(killed.success());
    let out = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(130), "{stderr}");
    assert!(stderr.contains("interrupted during epoch") && stderr.contains("--resume"), "{stderr}");
    assert!(files_ending(&run, ".partial").is_empty() && files_ending(&cache, ".tmp").is_empty());
    let last = bricklay_trainer::RunDir::new(&run).latest().unwrap();
    assert!(last >= 2 && last < 100_000);
    let mut more = opts(&run, small(last + 1), &cache);
    more.resume = true;
    train(&more).unwrap();
    let whole = dir.path().join("whole");
    train(&opts(&whole, small(last + 1), &cache)).unwrap();
    let name = format!("checkpoint-{:04}.safetensors", last + 1);
    assert_eq!(std::fs::read(run.join(&name)).unwrap(), std::fs::read(whole.join(&name)).unwrap());
}

#[test]
fn eval_refuses_more_rollouts_than_a_task_has_trials_to_roll_out() {
    let dir = tempfile::tempdir().unwrap();
    let (run, cache) = (dir.path().join("run"), dir.path().join("cache"));
    train(&opts(&run, small(1), &cache)).unwrap();
    let eval = |shots: usize, rollouts: usize| {
        evaluate(&EvalOptions { shots, rollouts, ..sample_eval(&run, &dir.path().join("eval"), &cache) })
    };
    // The sample's test task has 4 trials.
    let e = err(eval(2, 100));
    assert!(e.contains("--rollouts 100") && e.contains("test task") && e.contains("at most 2"), "{e}");
    assert!(!dir.path().join("eval/eval.json").exists());
    let report = eval(1, 3).unwrap();
    assert_eq!(report.rollouts, 3);
    assert!(report.policies.iter().all(|p| p.tasks.iter().all(|t| t.rollouts.len() == 3)));
}

/// `trainer train --config FILE` with a value out of range names the file,
/// the field, the value and the allowed range, and trains nothing.
#[test]
fn the_cli_names_the_config_file_of_a_value_out_of_range() {
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("bad.toml");
    let text = small(3).to_toml();
    let bad: String = text
        .lines()
        .map(|l| if l.starts_with("inner_lr") { "inner_lr = 5.0".to_string() } else { l.to_string() })
        .collect::<Vec<_>>()
        .join("\n");
    assert_ne!(bad, text, "the config has an inner_lr line");
    std::fs::write(&config, bad).unwrap();
    let run = dir.path().join("run");
    let out = Command::new(env!("CARGO_BIN_EXE_trainer"))
        .args(["train", "--dataset"])
        .arg(sample())
        .arg("--out")
        .arg(&run)
        .arg("--config")
        .arg(&config)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{stderr}");
    assert!(stderr.contains(&format!("--config {}", config.display())), "{stderr}");
    assert!(stderr.contains("`inner_lr` = 5") && stderr.contains("out of range (allowed:"), "{stderr}");
    assert!(!run.join("checkpoint-0001.json").exists());
}
