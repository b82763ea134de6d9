//! Bad input, as a careless or hostile user gives it: damaged or oversized
//! files, configs that validate field by field but imply absurd work, queries
//! that reach outside the dataset, runs resumed or merged wrongly, two writers
//! on one folder, interruptions. Each is refused with a message naming what and
//! why, and none crashes, hangs or leaves a partial output.

use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

use bricklay_dataset_gen::config::{GenerationConfig, Preset};
use bricklay_schema::synthetic::{write_synthetic, SyntheticOptions};

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_dataset-gen"))
}

fn run(args: &[&str]) -> Output {
    bin().args(args).output().unwrap()
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn ok(out: Output) -> String {
    assert!(out.status.success(), "exit {:?}\nstderr:\n{}", out.status, stderr(&out));
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// A command that must fail with exit 1 or 2 (never a panic's 101 or a
/// signal) and say each of `needles`.
fn refused(out: Output, needles: &[&str]) -> String {
    let err = stderr(&out);
    assert!(matches!(out.status.code(), Some(1) | Some(2)), "exit {:?}\n{err}", out.status);
    for n in needles {
        assert!(err.contains(n), "no `{n}` in:\n{err}");
    }
    assert!(!err.contains("os error"), "{err}");
    err
}

fn small(tasks: usize, trials: usize) -> GenerationConfig {
    let mut c = Preset::Tiny.config();
    c.tasks = tasks;
    c.trials_per_task = trials;
    c
}

fn write_config(dir: &Path, name: &str, c: &GenerationConfig) -> PathBuf {
    let path = dir.join(name);
    std::fs::write(&path, c.to_toml()).unwrap();
    path
}

fn generate(config: &Path, out: &Path, extra: &[&str]) -> Output {
    let mut args = vec!["generate", "--config", config.to_str().unwrap(), "--out", out.to_str().unwrap()];
    args.extend_from_slice(extra);
    run(&args)
}

fn sums(dir: &Path) -> String {
    std::fs::read_to_string(dir.join("SHA256SUMS")).unwrap()
}

fn synthetic() -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    write_synthetic(dir.path(), &SyntheticOptions::default()).unwrap();
    dir
}

fn validate(dir: &Path) -> Output {
    run(&["validate", dir.to_str().unwrap()])
}

/// Issue 1: a GIF header claiming a 65535 × 65535 screen is a problem, not an
/// abort, for `validate` and for the reader the trainer uses.
#[test]
fn a_gif_claiming_a_huge_screen_is_refused_before_allocating() {
    let dir = synthetic();
    let gif = dir.path().join("videos/observation.images.rgb/chunk-000/file-001.gif");
    let mut bytes = std::fs::read(&gif).unwrap();
    bytes[6..10].copy_from_slice(&[0xff; 4]);
    std::fs::write(&gif, bytes).unwrap();
    let out = validate(dir.path());
    assert_eq!(out.status.code(), Some(1), "{}", stderr(&out));
    assert!(stderr(&out).contains("file-001.gif: is 65535x65535, the camera 128x72"), "{}", stderr(&out));
    let ds = bricklay_schema::Dataset::open(dir.path()).unwrap();
    let e = ds.read_video(1, bricklay_schema::features::RGB).unwrap_err().to_string();
    assert!(e.contains("65535x65535"), "{e}");
}

/// Issue 1: a FIFO or a never-ending device in place of a meta file is refused
/// at once, not read forever.
#[cfg(unix)]
#[test]
fn special_files_in_place_of_meta_files_are_refused() {
    for (what, make) in [
        ("a FIFO", (|p: &Path| assert!(Command::new("mkfifo").arg(p).status().unwrap().success())) as fn(&Path)),
        ("a device", |p: &Path| std::os::unix::fs::symlink("/dev/zero", p).unwrap()),
    ] {
        let dir = synthetic();
        let info = dir.path().join("meta/info.json");
        std::fs::remove_file(&info).unwrap();
        make(&info);
        let start = Instant::now();
        let mut child = bin().arg("validate").arg(dir.path()).stderr(Stdio::piped()).spawn().unwrap();
        while child.try_wait().unwrap().is_none() {
            if start.elapsed() > Duration::from_secs(60) {
                child.kill().unwrap();
                panic!("validate hangs on {what} in place of meta/info.json");
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        let out = child.wait_with_output().unwrap();
        let err = refused(out, &["meta/info.json", what, "not a regular file"]);
        assert!(!err.contains("panicked"), "{err}");
    }
}

/// Issues 2 and 14: values that pass their own range but exhaust memory or
/// write `null`s / empty datasets are refused before anything is written,
/// naming the file, the field, the value and what is allowed.
#[test]
fn configs_are_checked_for_the_work_they_imply() {
    let dir = tempfile::tempdir().unwrap();
    let cases: Vec<(&str, Box<dyn Fn(&mut GenerationConfig)>, &[&str])> = vec![
        ("step", Box::new(|c| c.trial.cartesian_step = 1e-12), &["trial.cartesian_step", "1.00e-12", "at least"]),
        ("dwell", Box::new(|c| c.trial.dwell_frames = 100_000_000), &["trial.dwell_frames", "100000000", "at most"]),
        ("speed", Box::new(|c| c.trial.cartesian_speed = 1e-9), &["trial.cartesian_speed", "1.00e-9", "at least"]),
        ("joints", Box::new(|c| c.trial.speed_fraction = 1e-9), &["trial.speed_fraction", "frames per episode"]),
        ("far", Box::new(|c| c.scene.depth_far_m = f64::INFINITY), &["scene.depth_far_m", "inf", "finite"]),
        ("yaw", Box::new(|c| c.scene.feeder_yaw_deg = f64::NAN), &["scene.feeder_yaw_deg", "nan", "finite"]),
        ("eye", Box::new(|c| c.scene.camera_target = c.scene.camera_eye), &["scene.camera_target", "0.1 m"]),
        ("base", Box::new(|c| c.scene.robot_base = [5.0, 5.0, 0.3]), &["scene.robot_base", "cannot reach"]),
        (
            "fractions",
            Box::new(|c| {
                c.partition.test_fraction = 0.9;
                c.partition.val_fraction = 0.9;
            }),
            &["partition.test_fraction / val_fraction", "0.9 / 0.9", "no train task"],
        ),
        ("tolerances", Box::new(|c| c.tolerances.clear()), &["tolerances", "0 settings", "1 to 16"]),
    ];
    for (name, edit, needles) in cases {
        let mut c = small(3, 2);
        edit(&mut c);
        let file = write_config(dir.path(), &format!("{name}.toml"), &c);
        let out = dir.path().join(format!("out-{name}"));
        let start = Instant::now();
        let mut want = vec![file.file_name().unwrap().to_str().unwrap()];
        want.extend_from_slice(needles);
        refused(generate(&file, &out, &[]), &want);
        assert!(start.elapsed() < Duration::from_secs(30), "{name}: refused only after {:?}", start.elapsed());
        assert!(!out.exists(), "{name}: wrote {}", out.display());
    }
}

/// Issue 14: a run whose tasks get no episode fails (with the run report) instead
/// of writing a dataset `validate` would call valid.
#[test]
fn a_run_with_a_task_without_episodes_is_an_error() {
    let dir = tempfile::tempdir().unwrap();
    let mut c = small(2, 1);
    // The feeder is in reach, the walls (about 2.5 m away) are not.
    c.scene.robot_base = [2.2, -0.28, 0.3];
    let file = write_config(dir.path(), "hopeless.toml", &c);
    let out = dir.path().join("d");
    refused(generate(&file, &out, &[]), &["2 of 2 tasks have no feasible trial", "d.run.json"]);
    assert!(!out.join("SHA256SUMS").exists());
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("d.run.json")).unwrap()).unwrap();
    assert_eq!(report["failed_trials"].as_array().unwrap().len(), 2, "{report}");
}

/// Issue 3: `query` reads the dataset's three tables and nothing else, and
/// polars' panics are errors.
#[test]
fn queries_cannot_read_outside_the_dataset() {
    let dir = synthetic();
    let d = dir.path().to_str().unwrap();
    for sql in [
        "SELECT * FROM read_csv('/etc/passwd')",
        "SELECT * FROM read_parquet('/any/path')",
        "SELECT * FROM tasks WHERE task_index IN (SELECT 1 FROM read_ipc('/x'))",
    ] {
        refused(run(&["query", d, sql]), &["table function", "frames, episodes, tasks"]);
    }
    refused(run(&["query", d, "DROP TABLE tasks"]), &["only SELECT"]);
    ok(run(&["query", d, "SELECT COUNT(*) FROM episodes"]));
}

/// Issue 9: `--output` is never inside the dataset, never half-written, and
/// replaces a file only with `--force`.
#[test]
fn query_outputs_are_checked_and_written_whole() {
    let dir = synthetic();
    let d = dir.path().to_str().unwrap();
    let own = dir.path().join("data/chunk-000/file-000.parquet");
    let before = std::fs::read(&own).unwrap();
    let q = "SELECT * FROM tasks";
    refused(
        run(&["query", d, q, "--format", "parquet", "--output", own.to_str().unwrap(), "--force"]),
        &["inside the dataset"],
    );
    assert_eq!(std::fs::read(&own).unwrap(), before);
    let elsewhere = tempfile::tempdir().unwrap();
    let file = elsewhere.path().join("r.csv");
    let f = file.to_str().unwrap();
    ok(run(&["query", d, q, "--format", "csv", "--output", f]));
    let first = std::fs::read_to_string(&file).unwrap();
    refused(
        run(&["query", d, "SELECT task_index FROM tasks", "--format", "csv", "--output", f]),
        &["exists", "--force"],
    );
    // A failing query leaves the existing file as it was, and no temporary.
    refused(run(&["query", d, "SELECT nope FROM tasks", "--format", "csv", "--output", f, "--force"]), &["nope"]);
    assert_eq!(std::fs::read_to_string(&file).unwrap(), first);
    ok(run(&["query", d, "SELECT task_index FROM tasks", "--format", "csv", "--output", f, "--force"]));
    assert_ne!(std::fs::read_to_string(&file).unwrap(), first);
    assert_eq!(std::fs::read_dir(elsewhere.path()).unwrap().count(), 1, "a temporary file was left");
}

/// Kill a generate once its journal has `lines` entries (or it ends).
fn kill_after(config: &Path, out: &Path, lines: usize) {
    let mut child = bin()
        .args(["generate", "--config", config.to_str().unwrap(), "--out", out.to_str().unwrap(), "--jobs", "1"])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let journal = out.join(".journal.jsonl");
    let deadline = Instant::now() + Duration::from_secs(60);
    while Instant::now() < deadline && child.try_wait().unwrap().is_none() {
        let n = std::fs::read(&journal).map(|t| t.iter().filter(|&&b| b == b'\n').count()).unwrap_or(0);
        if n >= lines {
            break;
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    child.kill().unwrap();
    child.wait().unwrap();
}

/// Issues 4 and 5: `--resume` continues only the run that was interrupted, and
/// on a finished dataset only confirms it.
#[test]
fn resume_refuses_another_config_or_seed() {
    let dir = tempfile::tempdir().unwrap();
    let c = small(4, 15);
    let file = write_config(dir.path(), "c.toml", &c);
    let out = dir.path().join("d");
    kill_after(&file, &out, 5);
    assert!(!out.join("SHA256SUMS").exists(), "the run ended before it was killed");
    let mut other = c.clone();
    other.trial.speed_fraction = 0.25;
    let other_file = write_config(dir.path(), "other.toml", &other);
    refused(generate(&other_file, &out, &["--resume"]), &["trial.speed_fraction: 0.5 (started) vs 0.25 (now)"]);
    refused(generate(&file, &out, &["--resume", "--seed", "5"]), &["seed: 0 (started) vs 5 (now)"]);
    refused(generate(&file, &out, &["--resume", "--shard", "0/2"]), &["--shard: none (started) vs 0/2 (now)"]);
    ok(generate(&file, &out, &["--resume"]));
    let finished = sums(&out);
    ok(validate(&out));
    // Finished: another seed is refused and nothing is touched; the same run is complete.
    refused(generate(&file, &out, &["--resume", "--seed", "5"]), &["finished dataset", "seed: 0 (started) vs 5 (now)"]);
    assert_eq!(sums(&out), finished);
    ok(generate(&file, &out, &["--resume"]));
    assert_eq!(sums(&out), finished);
    assert!(!out.join(".bricklay.lock").exists());
}

/// Issue 8: a second writer is refused while the first runs, even with --force.
#[test]
fn a_second_writer_is_refused_while_the_first_runs() {
    let dir = tempfile::tempdir().unwrap();
    let file = write_config(dir.path(), "c.toml", &small(10, 15));
    let out = dir.path().join("d");
    let mut first = bin()
        .args(["generate", "--config", file.to_str().unwrap(), "--out", out.to_str().unwrap(), "--jobs", "1"])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let deadline = Instant::now() + Duration::from_secs(60);
    while !out.join(".journal.jsonl").exists() && Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(2));
    }
    let pid = first.id().to_string();
    for extra in [&["--force"][..], &["--resume"], &[]] {
        let second = generate(&file, &out, extra);
        if first.try_wait().unwrap().is_some() {
            break; // the machine was too fast for this check
        }
        refused(second, &["is writing this folder", &pid]);
    }
    let status = first.wait().unwrap();
    assert!(status.success());
    ok(validate(&out));
}

/// Issue 17: SIGINT stops a run cleanly, says how to resume, and the resumed
/// run gives the same dataset.
#[cfg(unix)]
#[test]
fn an_interrupted_run_says_how_to_resume() {
    let dir = tempfile::tempdir().unwrap();
    let file = write_config(dir.path(), "c.toml", &small(6, 15));
    let reference = dir.path().join("ref");
    ok(generate(&file, &reference, &[]));
    let out = dir.path().join("d");
    let child = bin()
        .args(["generate", "--config", file.to_str().unwrap(), "--out", out.to_str().unwrap(), "--jobs", "1"])
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let journal = out.join(".journal.jsonl");
    let deadline = Instant::now() + Duration::from_secs(60);
    while Instant::now() < deadline {
        let n = std::fs::read(&journal).map(|t| t.iter().filter(|&&b| b == b'\n').count()).unwrap_or(0);
        if n >= 3 {
            break;
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    assert!(Command::new("kill").args(["-INT", &child.id().to_string()]).status().unwrap().success());
    let done = child.wait_with_output().unwrap();
    if done.status.success() {
        return; // finished before the signal landed
    }
    let err = stderr(&done);
    assert_eq!(done.status.code(), Some(130), "{err}");
    assert!(err.contains("stopped after") && err.contains("continue with:") && err.contains("--resume"), "{err}");
    ok(generate(&file, &out, &["--resume"]));
    assert_eq!(sums(&out), sums(&reference));
}

/// Issues 7 and 15: merge needs the complete shard set, and a failed merge
/// leaves nothing behind and suggests only what merge accepts.
#[test]
fn merge_needs_every_shard_and_leaves_nothing_when_it_fails() {
    let dir = tempfile::tempdir().unwrap();
    let file = write_config(dir.path(), "c.toml", &small(6, 1));
    let shard = |k: usize| {
        let out = dir.path().join(format!("s{k}"));
        ok(generate(&file, &out, &["--shard", &format!("{k}/3")]));
        out.display().to_string()
    };
    let (s0, s1, s2) = (shard(0), shard(1), shard(2));
    let merged = dir.path().join("m");
    let m = merged.to_str().unwrap();
    let err = refused(run(&["merge", m, &s0, &s2]), &["missing shard 1/3", "tasks 2..4"]);
    assert!(!err.contains("--resume") && !err.contains("--force"), "{err}");
    assert!(!merged.exists());
    refused(run(&["merge", m, &s0, &s0, &s1, &s2]), &["are both shard 0/3"]);
    // A shard that is damaged half-way through the merge.
    std::fs::remove_file(Path::new(&s2).join("videos/observation.images.rgb/chunk-000/file-000.gif")).unwrap();
    let err = refused(run(&["merge", m, &s0, &s1, &s2]), &["does not validate", "file-000.gif"]);
    assert!(!err.contains("--resume") && !err.contains("--force"), "{err}");
    assert!(!merged.exists(), "a partial merge was left");
    let leftovers: Vec<_> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.contains("merging"))
        .collect();
    assert!(leftovers.is_empty(), "{leftovers:?}");
}

/// Issue 7: `validate` refuses a dataset in which a task has no episodes (here
/// a shard that no longer says it is one).
#[test]
fn validate_refuses_tasks_without_episodes() {
    let dir = tempfile::tempdir().unwrap();
    let file = write_config(dir.path(), "c.toml", &small(6, 1));
    let out = dir.path().join("s1");
    ok(generate(&file, &out, &["--shard", "1/3"]));
    ok(validate(&out));
    let meta = out.join("meta/bricklay.json");
    let mut v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&meta).unwrap()).unwrap();
    v.as_object_mut().unwrap().remove("shard").unwrap();
    std::fs::write(&meta, serde_json::to_string_pretty(&v).unwrap()).unwrap();
    let out = validate(&out);
    assert_eq!(out.status.code(), Some(1));
    assert!(stderr(&out).contains("4 of 6 tasks have no episodes (task 0, 1, 4, 5)"), "{}", stderr(&out));
}

/// Issue 17: an absolute path in SHA256SUMS is named as such; an unwritable
/// report path is refused before generating; I/O errors are said once.
#[test]
fn small_messages_say_what_is_wrong() {
    let dir = synthetic();
    let sums_path = dir.path().join("SHA256SUMS");
    let mut text = std::fs::read_to_string(&sums_path).unwrap();
    text.push_str(&format!("{}  /etc/hostname\n", "0".repeat(64)));
    std::fs::write(&sums_path, text).unwrap();
    let out = validate(dir.path());
    assert!(stderr(&out).contains("lists `/etc/hostname`, which is an absolute path"), "{}", stderr(&out));

    let tmp = tempfile::tempdir().unwrap();
    let file = write_config(tmp.path(), "c.toml", &small(1, 1));
    let out = tmp.path().join("d");
    let report = tmp.path().join("no/such/folder/r.json");
    refused(generate(&file, &out, &["--report", report.to_str().unwrap()]), &["r.json", "cannot be written"]);
    assert!(!out.exists());

    let err = refused(run(&["generate", "--config", "/no/such.toml", "--out", "x"]), &["/no/such.toml"]);
    assert_eq!(err.matches("No such file").count(), 1, "{err}");
}

/// Re-list `rel` in the dataset's SHA256SUMS with the file's present hash.
fn relist(dataset: &Path, rel: &str) {
    let sums = dataset.join("SHA256SUMS");
    let hash = bricklay_schema::checksums::sha256_file(&dataset.join(rel)).unwrap();
    let text: String = std::fs::read_to_string(&sums)
        .unwrap()
        .lines()
        .map(|l| if l.ends_with(&format!("  {rel}")) { format!("{hash}  {rel}\n") } else { format!("{l}\n") })
        .collect();
    std::fs::write(&sums, text).unwrap();
}

/// Second hardening pass: merge verifies every shard before it re-signs the
/// checksums — a flipped byte in a GIF, a missing `stats.json`, a stray file,
/// an edited `dataset_version` (re-signed, so the shard validates alone) are
/// each refused, and nothing is written.
#[test]
fn merge_verifies_every_shard_before_it_signs() {
    let dir = tempfile::tempdir().unwrap();
    let file = write_config(dir.path(), "c.toml", &small(4, 1));
    let mut shards = Vec::new();
    for k in 0..2 {
        let out = dir.path().join(format!("s{k}"));
        ok(generate(&file, &out, &["--shard", &format!("{k}/2")]));
        shards.push(out);
    }
    let merged = dir.path().join("m");
    let m = merged.to_str().unwrap();
    let pristine = dir.path().join("pristine");
    let copy =
        |from: &Path, to: &Path| assert!(Command::new("cp").arg("-r").arg(from).arg(to).status().unwrap().success());
    copy(&shards[1], &pristine);
    let restore = || {
        std::fs::remove_dir_all(&shards[1]).unwrap();
        copy(&pristine, &shards[1]);
    };
    let merge = || run(&["merge", m, shards[0].to_str().unwrap(), shards[1].to_str().unwrap()]);
    let gif = shards[1].join("videos/observation.images.rgb/chunk-000/file-000.gif");
    let mut bytes = std::fs::read(&gif).unwrap();
    let at = bytes.len() / 2;
    bytes[at] ^= 0x01;
    std::fs::write(&gif, bytes).unwrap();
    refused(merge(), &["s1", "does not validate", "file-000.gif"]);
    restore();
    std::fs::remove_file(shards[1].join("meta/stats.json")).unwrap();
    refused(merge(), &["does not validate", "stats.json"]);
    restore();
    std::fs::write(shards[1].join("extra.txt"), b"x").unwrap();
    refused(merge(), &["does not validate", "extra.txt"]);
    restore();
    let meta = shards[1].join("meta/bricklay.json");
    let text = std::fs::read_to_string(&meta).unwrap();
    let mut v: serde_json::Value = serde_json::from_str(&text).unwrap();
    v["dataset_version"] = "9.9.9".into();
    std::fs::write(&meta, serde_json::to_string_pretty(&v).unwrap()).unwrap();
    relist(&shards[1], "meta/bricklay.json");
    ok(validate(&shards[1]));
    refused(merge(), &["dataset_version", "9.9.9"]);
    assert!(!merged.exists(), "a refused merge wrote its output");
    restore();
    ok(merge());
    ok(validate(&merged));
}

/// Outputs inside a dataset are refused by every command that writes them,
/// wherever the path leads (`..`, links), and the dataset stays valid.
#[test]
fn nothing_is_written_inside_a_dataset() {
    let dir = tempfile::tempdir().unwrap();
    let ds = dir.path().join("ds");
    write_synthetic(&ds, &SyntheticOptions::default()).unwrap();
    let file = write_config(dir.path(), "c.toml", &small(2, 1));
    let d = ds.to_str().unwrap();
    for out in [ds.join("data"), ds.join("meta/sub"), dir.path().join("x/../ds/videos/y")] {
        refused(generate(&file, &out, &["--force"]), &["inside the dataset"]);
    }
    refused(run(&["stats", d, "--plots", ds.join("figures").to_str().unwrap()]), &["inside the dataset"]);
    #[cfg(unix)]
    {
        std::os::unix::fs::symlink(ds.join("meta"), dir.path().join("link")).unwrap();
        refused(generate(&file, &dir.path().join("link/new"), &[]), &["inside the dataset"]);
    }
    // A merge output inside one of its shards.
    let s0 = dir.path().join("s0");
    ok(generate(&file, &s0, &["--shard", "0/1"]));
    refused(run(&["merge", s0.join("merged").to_str().unwrap(), s0.to_str().unwrap()]), &["inside the dataset"]);
    ok(validate(&ds));
    ok(validate(&s0));
}

/// `query --output F --force` never replaces what is not a regular file (a
/// FIFO, a link); an 8,000-term expression is refused before it is planned
/// (it used to overflow the stack); `--jobs` is capped.
#[test]
fn special_outputs_huge_queries_and_thread_counts_are_refused() {
    let dir = synthetic();
    let d = dir.path().to_str().unwrap();
    let elsewhere = tempfile::tempdir().unwrap();
    #[cfg(unix)]
    {
        let fifo = elsewhere.path().join("fifo");
        assert!(Command::new("mkfifo").arg(&fifo).status().unwrap().success());
        refused(
            run(&["query", d, "SELECT * FROM tasks", "--format", "csv", "--output", fifo.to_str().unwrap(), "--force"]),
            &["not a regular file"],
        );
        let target = elsewhere.path().join("target.csv");
        std::fs::write(&target, b"keep").unwrap();
        let link = elsewhere.path().join("link.csv");
        std::os::unix::fs::symlink(&target, &link).unwrap();
        refused(
            run(&["query", d, "SELECT * FROM tasks", "--format", "csv", "--output", link.to_str().unwrap(), "--force"]),
            &["symbolic link"],
        );
        assert_eq!(std::fs::read(&target).unwrap(), b"keep");
    }
    let terms = vec!["task_index"; 8000].join(" + ");
    refused(run(&["query", d, &format!("SELECT {terms} FROM tasks")]), &["bytes long", "allowed: at most"]);
    let terms = vec!["1"; 3000].join("+");
    refused(run(&["query", d, &format!("SELECT {terms} FROM tasks")]), &["tokens", "allowed: at most 1000"]);
    // Nesting that polars plans too slowly (CAST in CAST, 48 deep, hung).
    let casts = format!("SELECT {}1{} FROM tasks", "CAST(".repeat(48), " AS INT)".repeat(48));
    refused(run(&["query", d, &casts]), &["nests 48 levels", "at most 32"]);
    // A query result inside another dataset.
    let other = synthetic();
    let inside = other.path().join("meta/x.csv");
    refused(
        run(&["query", d, "SELECT * FROM tasks", "--format", "csv", "--output", inside.to_str().unwrap()]),
        &["inside the dataset"],
    );
    let file = write_config(elsewhere.path(), "c.toml", &small(2, 1));
    refused(generate(&file, &elsewhere.path().join("o"), &["--jobs", "100000"]), &["--jobs 100000", "at most"]);
    // The run report inside the dataset it reports on, or a FIFO in its place.
    let o = elsewhere.path().join("o2");
    refused(generate(&file, &o, &["--report", o.to_str().unwrap()]), &["--report", "lies in --out"]);
    assert!(!o.exists(), "nothing generated");
    #[cfg(unix)]
    {
        let fifo = elsewhere.path().join("report-fifo");
        assert!(Command::new("mkfifo").arg(&fifo).status().unwrap().success());
        refused(
            generate(&file, &elsewhere.path().join("o3"), &["--report", fifo.to_str().unwrap()]),
            &["not a regular file"],
        );
    }
}

/// `query … | head -1` with the reader gone: a quiet end (0 or 141), no panic.
#[test]
fn a_closed_pipe_ends_a_query_quietly() {
    let dir = synthetic();
    let mut child = bin()
        .args([
            "query",
            dir.path().to_str().unwrap(),
            "SELECT episode_index, frame_index FROM frames",
            "--format",
            "csv",
        ])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    drop(child.stdout.take());
    let out = child.wait_with_output().unwrap();
    let err = stderr(&out);
    assert!(matches!(out.status.code(), Some(0) | Some(141)), "{:?}\n{err}", out.status);
    assert!(!err.contains("panicked") && !err.contains("error"), "{err}");
}

/// Messages that used to mislead: a missing folder ("X/.: is not a
/// directory"), a dangling output link ("File exists"), a dataset whose
/// `videos/` is a link to another disk ("does not exist"), a tiny `dt`
/// (reported as a `max_time` problem).
#[test]
fn messages_say_what_is_really_wrong() {
    let dir = tempfile::tempdir().unwrap();
    let err = refused(validate(&dir.path().join("nope")), &["does not exist"]);
    assert!(!err.contains("/.:"), "{err}");
    let file = write_config(dir.path(), "c.toml", &small(2, 1));
    #[cfg(unix)]
    {
        let dangling = dir.path().join("dangling");
        std::os::unix::fs::symlink(dir.path().join("gone"), &dangling).unwrap();
        refused(generate(&file, &dangling, &[]), &["symbolic link to nothing"]);
        let ds = synthetic();
        let elsewhere = dir.path().join("videos-elsewhere");
        std::fs::rename(ds.path().join("videos"), &elsewhere).unwrap();
        std::os::unix::fs::symlink(&elsewhere, ds.path().join("videos")).unwrap();
        ok(validate(ds.path()));
    }
    let mut c = small(2, 1);
    c.settle.dt = 1e-12;
    let tiny_dt = write_config(dir.path(), "dt.toml", &c);
    let err = refused(generate(&tiny_dt, &dir.path().join("o"), &[]), &["dt", "at least max_time / 1,000,000"]);
    assert!(!err.contains("`max_time`"), "{err}");
}

/// CSV cannot hold the vector columns: the refusal names them and what to do;
/// `stats --plots` inside a dataset is refused before anything is printed.
#[test]
fn csv_names_its_vector_columns_and_stats_refuses_before_printing() {
    let dir = synthetic();
    let d = dir.path().to_str().unwrap();
    refused(
        run(&["query", d, "SELECT * FROM frames", "--format", "csv"]),
        &["`action`", "--format table, json or parquet"],
    );
    let out = run(&["stats", d, "--plots", dir.path().join("figs").to_str().unwrap()]);
    assert!(out.stdout.is_empty(), "{}", String::from_utf8_lossy(&out.stdout));
    refused(out, &["inside the dataset"]);
}
