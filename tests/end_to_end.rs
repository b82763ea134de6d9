//! The workspace end to end, on the tiny preset (10 walls × 15 trials, one test
//! wall): generate → validate → train → evaluate open loop, closed loop and
//! whole walls → report, each stage's output checked, in the work folder
//! layout of `scripts/pipeline.sh`; and the outputs a refactoring must not
//! change, against the hashes committed in `tests/golden/tiny-seed0.sha256`.
//!
//! The golden outputs are the tiny preset generated at seed 0, trained for 2
//! epochs (Table 1's config, seed 0, on one thread and on two: the checkpoints
//! must be identical) and evaluated open- and closed-loop (seed 0, the
//! command line's defaults: 5 shots, 5 rollouts, the test partition): the
//! dataset's `SHA256SUMS` (which covers every file), the checkpoint's tensors,
//! its sidecar without the thread count and wall-clock times, and both
//! `eval.json`. After a change that is meant to change results, write the
//! hashes of this build with `BRICKLAY_UPDATE_GOLDEN=1` (and say so in the
//! commit). The bytes are those of the CPU the file names: candle's and gemm's
//! kernels pick their instructions at run time, and a CPU with other vector
//! units may round differently (README, "Reproducibility").

use std::path::{Path, PathBuf};

use bricklay_dataset_gen::config::Preset;
use bricklay_dataset_gen::generate::{run, RunOptions};
use bricklay_eval_report::report::{EvalReport, LoopMode};
use bricklay_schema::{Dataset, Split};
use bricklay_trainer::EvalOptions;
use bricklay_trainer::{evaluate, train, RunDir, TrainConfig, TrainOptions};

const GOLDEN: &str = "tests/golden/tiny-seed0.sha256";

fn golden_path() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(GOLDEN)
}

/// Stage 1: the tiny preset at seed 0.
fn generate(dir: &Path) -> PathBuf {
    let out = dir.join("dataset");
    let opts = RunOptions {
        out: out.clone(),
        jobs: 2,
        shard: None,
        resume: false,
        force: false,
        progress: false,
        report: dir.join("dataset.run.json"),
        stop: None,
    };
    let mut config = Preset::Tiny.config();
    config.seed = 0;
    let report = run(&config, &opts).expect("generate the tiny preset");
    let ds = Dataset::open(&out).unwrap();
    assert_eq!((ds.tasks.len(), ds.info.total_episodes), (10, 150), "10 walls × 15 trials");
    assert_eq!(ds.tasks_in(Split::Test).count(), 1);
    assert!(ds.episodes.iter().all(|e| e.length > 10), "every trial has a trajectory");
    assert_eq!((report.episodes, report.failures), (150, 0), "the run report counts what was written");
    out
}

/// Stage 3: Table 1's config for 2 epochs at seed 0 on `threads` threads.
fn train_on(dataset: &Path, out: &Path, cache: &Path, threads: usize) {
    let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
    let summary = pool
        .install(|| {
            train(&TrainOptions {
                dataset: dataset.to_path_buf(),
                out: out.to_path_buf(),
                config: TrainConfig { epochs: 2, ..TrainConfig::default() },
                seed: 0,
                resume: false,
                cache_dir: Some(cache.to_path_buf()),
                progress: false,
                cuda: false,
            })
        })
        .expect("train");
    assert_eq!(summary.metrics.len(), 2);
    for m in &summary.metrics {
        for (name, v) in [("meta", m.meta_loss), ("support", m.support_loss), ("query", m.query_loss)] {
            assert!(v.is_finite() && v > 0.0, "epoch {}: {name} loss {v}", m.epoch);
        }
        assert!(m.val_query_loss.is_finite(), "epoch {}: validation loss {}", m.epoch, m.val_query_loss);
    }
    let metrics = std::fs::read_to_string(out.join("metrics.csv")).unwrap();
    assert_eq!(metrics.lines().count(), 3, "a header and one row per epoch:\n{metrics}");
    assert!(out.join("loss.png").is_file());
}

/// The command line's evaluation defaults (seed 0, the test partition).
fn eval_options(run: &Path, dataset: &Path, out: &Path, cache: &Path, mode: LoopMode) -> EvalOptions {
    EvalOptions {
        run: run.to_path_buf(),
        dataset: dataset.to_path_buf(),
        split: Split::Test,
        mode,
        shots: 5,
        rollouts: 5,
        seed: 0,
        baseline: None,
        epoch: None,
        out: Some(out.to_path_buf()),
        cache_dir: Some(cache.to_path_buf()),
        progress: false,
        expect_holdout: None,
        expect_inputs: None,
        stop_on_failure: false,
        expert_only: false,
        record_states: None,
        step_budget: bricklay_trainer::rollout::StepBudget::RECORDED,
        log_steps: None,
        adapt_steps: None,
        adapt_lr: None,
        adaptation_loss: false,
    }
}

/// Stage 4: evaluation of `run` in `mode` (the command line's defaults, seed 0).
fn eval(run: &Path, dataset: &Path, out: &Path, cache: &Path, mode: LoopMode) -> EvalReport {
    let report = evaluate(&eval_options(run, dataset, out, cache, mode))
        .unwrap_or_else(|e| panic!("evaluate {}: {e:#}", mode.as_str()));
    let names: Vec<&str> = report.policies.iter().map(|p| p.name.as_str()).collect();
    assert_eq!(names, ["maml", "meta-init", "expert"], "{}", mode.as_str());
    let per_task = if mode == LoopMode::Wall { bricklay_sim::wall::BRICKS } else { 5 };
    for p in &report.policies {
        assert_eq!(p.tasks.len(), 1, "{}: the one test wall", p.name);
        assert_eq!(p.tasks[0].rollouts.len(), per_task, "{} {}", mode.as_str(), p.name);
        for s in &p.settings {
            let counted: usize = s.endings.iter().map(|(_, n)| n).sum();
            assert_eq!(counted, per_task, "{} {}: every rollout ends once", p.name, s.tolerance);
            assert!((0.0..=1.0).contains(&s.mean_success));
        }
    }
    // The expert's replay places every brick: in open loop by construction, in
    // closed loop and wall mode if the world is the one it was recorded in.
    let expert = &report.policies[2];
    for s in &expert.settings {
        assert_eq!(s.mean_success, 1.0, "{}: the expert at {}: {:?}", mode.as_str(), s.tolerance, s.endings);
    }
    let json: EvalReport = serde_json::from_str(&std::fs::read_to_string(out.join("eval.json")).unwrap()).unwrap();
    let success = |r: &EvalReport| -> Vec<(String, f64)> {
        r.policies.iter().flat_map(|p| p.settings.iter().map(|s| (p.name.clone(), s.mean_success))).collect()
    };
    assert_eq!(success(&json), success(&report), "eval.json holds the report returned");
    let md = std::fs::read_to_string(out.join("eval.md")).unwrap();
    assert!(names.iter().all(|n| md.contains(&format!("| {n} "))), "eval.md has a row per policy:\n{md}");
    assert!(out.join("eval-success.png").is_file() && out.join("eval-errors.png").is_file());
    report
}

/// `sha256sum`'s line for `text` under `name`.
fn hash_line(name: &str, bytes: &[u8]) -> String {
    format!("{}  {name}", bricklay_schema::checksums::sha256_bytes(bytes))
}

#[test]
fn generate_validate_train_evaluate_report_and_the_golden_hashes() {
    let dir = tempfile::tempdir().unwrap();
    let cache = dir.path().join("cache");
    let dataset = generate(dir.path());

    // Stage 2: the dataset validates.
    let validated = bricklay_schema::validate(&dataset);
    assert!(validated.is_valid(), "{:?}", validated.problems);

    // The pipeline's layout: the run in train/, its evaluations in it and below.
    let runs = [dir.path().join("train"), dir.path().join("train-2-threads")];
    for (run, threads) in runs.iter().zip([1, 2]) {
        train_on(&dataset, run, &cache, threads);
    }
    let (tensors, sidecar) = RunDir::new(&runs[0]).files(2);
    let tensor_bytes = std::fs::read(&tensors).unwrap();
    assert_eq!(tensor_bytes, std::fs::read(RunDir::new(&runs[1]).files(2).0).unwrap(), "1 and 2 threads");
    let checkpoint = RunDir::new(&runs[0]).open(2).unwrap();
    // The dataset's content hash is the SHA-256 of its SHA256SUMS.
    let content_hash = bricklay_schema::checksums::sha256_file(&dataset.join("SHA256SUMS")).unwrap();
    assert_eq!(checkpoint.meta.dataset_content_hash, content_hash, "the checkpoint names its dataset");
    assert_eq!((checkpoint.meta.epoch, checkpoint.meta.seed), (2, 0));

    let open = eval(&runs[0], &dataset, &runs[0], &cache, LoopMode::OpenLoop);
    let closed = eval(&runs[0], &dataset, &runs[0].join("closed-loop"), &cache, LoopMode::ClosedLoop);
    assert!(closed.grasp_rule.is_some(), "closed loop records its grasp rule");
    assert!(open.grasp_rule.is_none());
    assert!(runs[0].join("closed-loop/frames.md").is_file(), "closed loop draws its frame strips");
    let wall = eval(&runs[0], &dataset, &runs[0].join("wall"), &cache, LoopMode::Wall);
    for p in &wall.policies {
        let summary = p.wall.as_ref().unwrap_or_else(|| panic!("{}: no wall summary", p.name));
        for s in &summary.settings {
            assert_eq!((s.walls, s.bricks), (1, bricklay_sim::wall::BRICKS), "{} {}", p.name, s.tolerance);
            if p.name == "expert" {
                assert_eq!(s.walls_completed, 1, "the expert's replay builds the wall at {}", s.tolerance);
            }
        }
    }

    dagger_round(dir.path(), &dataset, &runs[0], &cache);

    // Stage 5: the main job's report, markdown and one page.
    std::fs::write(dir.path().join("train-config.toml"), TrainConfig { epochs: 2, ..TrainConfig::default() }.to_toml())
        .unwrap();
    std::fs::write(dir.path().join("step-times.tsv"), "generate (preset tiny)\t1.25\n").unwrap();
    let (md, page) = bricklay_eval_report::pipeline::write(dir.path(), 2).expect("the report");
    let md = std::fs::read_to_string(md).unwrap();
    for part in [
        "# bricklay pipeline report (dataset bricklay-tiny, seed 0)",
        "2 epochs",
        "| generate (preset tiny) | 1.2 s |",
        "## Training",
        "![MAML losses](train/loss.png)",
        "## Evaluation",
        "![success per test wall](train/closed-loop/eval-success.png)",
        "](train/closed-loop/frames-",
    ] {
        assert!(md.contains(part), "report.md lacks `{part}`:\n{md}");
    }
    let html = std::fs::read_to_string(&page).unwrap();
    assert!(html.contains("meta-init") && html.matches("data:image/png;base64,").count() >= 5, "figures inlined");
    assert!(!html.contains("<script"), "the page runs no script");
    report_refuses_what_it_should(dir.path());

    // The golden outputs.
    let sidecar_text = std::fs::read_to_string(&sidecar).unwrap();
    let sidecar_kept: String = sidecar_text
        .lines()
        .filter(|l| !l.contains("\"threads\"") && !l.contains("\"seconds"))
        .map(|l| format!("{l}\n"))
        .collect();
    let read = |rel: &str| std::fs::read(dir.path().join(rel)).unwrap();
    let hashes = [
        hash_line("dataset/SHA256SUMS", &read("dataset/SHA256SUMS")),
        // (The names are those of the script this test replaced.)
        hash_line("run-1/checkpoint-0002.safetensors", &tensor_bytes),
        hash_line("sidecar.json", sidecar_kept.as_bytes()),
        hash_line("open-loop/eval.json", &read("train/eval.json")),
        hash_line("closed-loop/eval.json", &read("train/closed-loop/eval.json")),
    ];
    let cpu = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|c| {
            c.lines()
                .find(|l| l.starts_with("model name"))
                .map(|l| l.split(':').nth(1).unwrap_or("").trim().to_string())
        })
        .unwrap_or_else(|| "unknown CPU".into());
    if std::env::var_os("BRICKLAY_UPDATE_GOLDEN").is_some() {
        let text = format!(
            "# BRICKLAY_UPDATE_GOLDEN=1 cargo test --release --test end_to_end, on: {cpu}\n{}\n",
            hashes.join("\n")
        );
        std::fs::write(golden_path(), text).unwrap();
        eprintln!("wrote {GOLDEN}");
        return;
    }
    let committed = std::fs::read_to_string(golden_path()).expect("the committed golden hashes");
    let made_on = committed.lines().next().and_then(|l| l.split("on: ").nth(1)).unwrap_or("?").to_string();
    let expected: Vec<&str> = committed.lines().filter(|l| !l.starts_with('#')).collect();
    let differ: Vec<String> = expected
        .iter()
        .zip(&hashes)
        .filter(|(a, b)| **a != b.as_str())
        .map(|(a, b)| format!("  committed {a}\n  now       {b}"))
        .collect();
    assert!(
        differ.is_empty() && expected.len() == hashes.len(),
        "outputs differ from {GOLDEN} (made on: {made_on}; this CPU: {cpu}):\n{}",
        differ.join("\n")
    );
}

/// Stage 4b, one DAgger round: the run's visited states on the training walls
/// (closed loop, 2 rollouts a wall), relabelled by the planner into a child
/// dataset — twice, on 2 threads and on 1, byte-identical — which validates,
/// names its parent, checkpoint and round, and trains.
fn dagger_round(dir: &Path, dataset: &Path, run: &Path, cache: &Path) {
    let states = dir.join("visited.parquet");
    let opts = EvalOptions {
        split: Split::Train,
        rollouts: 2,
        record_states: Some(states.clone()),
        ..eval_options(run, dataset, &dir.join("train-walls"), cache, LoopMode::ClosedLoop)
    };
    evaluate(&opts).expect("closed loop on the training walls, recording the states");
    let (header, visited) = bricklay_schema::visited::read(&states).unwrap();
    let parent = Dataset::open(dataset).unwrap();
    assert_eq!(header.dataset_content_hash, parent.content_hash().unwrap());
    let tensors = RunDir::new(run).files(2).0;
    assert_eq!(header.checkpoint_sha256, bricklay_schema::checksums::sha256_file(&tensors).unwrap());
    assert_eq!((header.policy.as_str(), header.split.as_str()), ("maml", "train"));
    let rollouts: Vec<_> = bricklay_schema::visited::rollouts(&visited).collect();
    let train_tasks = parent.tasks_in(Split::Train).count();
    assert_eq!(rollouts.len(), 2 * train_tasks, "two rollouts a training wall");
    for r in &rollouts {
        let recorded = parent.read_frames(r[0].episode_index).unwrap().frames;
        assert_eq!(r[0].joints, recorded.state[0], "a rollout starts at its trial's recorded start");
        assert_eq!(parent.tasks[r[0].task_index as usize].split, Split::Train);
        assert!(r.iter().enumerate().all(|(t, s)| s.frame_index == t as u64));
    }
    // The test partition and other modes are refused before anything runs.
    for (split, mode, says) in
        [(Split::Test, LoopMode::ClosedLoop, "stay unseen"), (Split::Train, LoopMode::OpenLoop, "closed-loop")]
    {
        let refused = EvalOptions { split, mode, ..opts.clone() };
        let e = evaluate(&refused).unwrap_err().to_string();
        assert!(e.contains(says), "{e}");
    }

    let relabel = |out: &Path, jobs: usize| {
        bricklay_dataset_gen::relabel::relabel(&bricklay_dataset_gen::relabel::RelabelOptions {
            states: states.clone(),
            dataset: dataset.to_path_buf(),
            out: out.to_path_buf(),
            jobs,
            progress: false,
            column_radius_mm: 20.0,
        })
        .expect("relabel")
    };
    let (child, again) = (dir.join("dataset-1"), dir.join("dataset-1-again"));
    let summary = relabel(&child, 2);
    relabel(&again, 1);
    let sums = |d: &Path| std::fs::read_to_string(d.join("SHA256SUMS")).unwrap();
    assert_eq!(sums(&child), sums(&again), "a round is byte-identical on 1 and 2 threads");
    let validated = bricklay_schema::validate(&child);
    assert!(validated.is_valid(), "{:?}", validated.problems);
    let ds = Dataset::open(&child).unwrap();
    let round = &ds.meta.relabelled[0];
    assert_eq!((ds.meta.relabelled.len(), round.round), (1, 1));
    assert_eq!(round.checkpoint_sha256, header.checkpoint_sha256);
    assert_eq!(round.states, visited.len() as u64);
    assert_eq!(summary.states, visited.len() as u64);
    assert_eq!(summary.unrecoverable, round.unrecoverable.len());
    assert_eq!(ds.episodes.len(), parent.episodes.len() + round.episodes.len());
    let labelled: u64 = round.episodes.iter().map(|&e| ds.episode(e).unwrap().length).sum();
    assert_eq!(labelled, summary.labelled, "every labelled state is a frame of the round's episodes");
    assert!(labelled <= visited.len() as u64 && labelled > 0);
    for &e in &round.episodes {
        let row = ds.episode(e).unwrap();
        assert_eq!(ds.tasks[row.task_index as usize].split, Split::Train, "relabelled episodes are training data");
    }
    // The child trains like any dataset.
    let next = dir.join("train-round-1");
    train_on(&child, &next, &dir.join("cache-1"), 1);
    // Evaluated on the child's training walls, it adapts on and rolls out
    // recorded trials only, never the round's relabelled episodes.
    let report = evaluate(&EvalOptions {
        split: Split::Train,
        rollouts: 2,
        ..eval_options(&next, &child, &dir.join("train-walls-1"), &dir.join("cache-1"), LoopMode::OpenLoop)
    })
    .expect("open loop on the child's training walls");
    for t in &report.policies[0].tasks {
        let used = t.support_episodes.iter().chain(t.rollouts.iter().map(|r| &r.episode_index));
        for e in used {
            assert!(!round.episodes.contains(e), "task {}: episode {e} was relabelled", t.task_index);
        }
    }
}

/// The report of a work folder whose files were tampered with: text shown
/// verbatim cannot close its code block, a file read through a link out of the
/// folder or a malformed step time is refused by name, and a failed report
/// leaves the previous report.md and report.html as they were.
fn report_refuses_what_it_should(work: &Path) {
    let write = |rel: &str, text: &str| std::fs::write(work.join(rel), text).unwrap();
    let report = || bricklay_eval_report::pipeline::write(work, 2);
    write("dataset-stats.txt", "stats\n```\n# INJECTED\n[phish](https://evil.example)\n");
    let (_, page) = report().expect("the report");
    let html = std::fs::read_to_string(page).unwrap();
    assert!(!html.contains("<h1>INJECTED") && !html.contains("href=\"https://evil.example"), "fenced text stays text");
    assert!(html.contains("## Training") || html.contains(">Training</h2>"), "the page goes on after the block");
    let before = (std::fs::read(work.join("report.md")).unwrap(), std::fs::read(work.join("report.html")).unwrap());
    let refused = |what: &str, expect: &str| {
        let e = format!("{:#}", report().expect_err(what));
        assert!(e.contains(expect), "{what}: {e}");
        let after = (std::fs::read(work.join("report.md")).unwrap(), std::fs::read(work.join("report.html")).unwrap());
        assert!(after == before, "{what}: the previous report is left as it was");
    };
    write("step-times.tsv", "generate\tNaN\n");
    refused("a step time that is not a number", "step-times.tsv line 1");
    write("step-times.tsv", "generate\t1.0\n");
    let outside = work.parent().unwrap().join("outside-the-work-folder.md");
    std::fs::write(&outside, "# secret\n").unwrap();
    let stats = work.join("dataset-stats.txt");
    std::fs::remove_file(&stats).unwrap();
    std::os::unix::fs::symlink(&outside, &stats).unwrap();
    refused("a link out of the folder", "resolves outside the work folder");
    std::fs::remove_file(&stats).unwrap();
    let loss = work.join("train/loss.png");
    std::fs::rename(&loss, work.join("loss.png.away")).unwrap();
    refused("a missing figure", "loss.png");
    std::fs::rename(work.join("loss.png.away"), &loss).unwrap();
}
