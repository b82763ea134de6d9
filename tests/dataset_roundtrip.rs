//! Writer → reader round trip across crates: what the writer is given is what the
//! reader returns, episode by episode, and the files it writes validate.

use bricklay_schema::features::{DEPTH, RGB};
use bricklay_schema::synthetic::{write_synthetic, SyntheticOptions};
use bricklay_schema::video::quantise_rgb;
use bricklay_schema::{validate, Dataset, SchemaError, Split};

fn write(opts: &SyntheticOptions) -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    write_synthetic(dir.path(), opts).unwrap();
    dir
}

#[test]
fn reader_returns_what_the_writer_wrote() {
    let opts = SyntheticOptions { tasks: 4, trials_per_task: 3, frames_per_trial: 9, ..Default::default() };
    let dir = write(&opts);
    let ds = Dataset::open(dir.path()).unwrap();
    assert_eq!(ds.info.total_episodes, 12);
    assert_eq!(ds.info.total_frames, 12 * 9);
    assert_eq!(ds.tasks.len(), 4);
    // Partitions: test last, as contiguous episode ranges.
    assert_eq!(ds.tasks_in(Split::Test).count(), 1);
    assert_eq!(ds.tasks_in(Split::Val).count(), 1);
    assert_eq!(ds.info.splits["train"], "0:6");
    assert_eq!(ds.info.splits["val"], "6:9");
    assert_eq!(ds.info.splits["test"], "9:12");
    for ep in &ds.episodes {
        let rows = ds.read_frames(ep.episode_index).unwrap();
        assert_eq!(rows.frames.len() as u64, ep.length);
        assert!(rows.episode_index.iter().all(|&e| e as u64 == ep.episode_index));
        let first = ep.dataset_from_index as i64;
        assert_eq!(rows.index, (first..first + ep.length as i64).collect::<Vec<_>>());
        // Actions are the joint increments, 0 on the last frame.
        for t in 0..rows.frames.len() - 1 {
            for j in 0..6 {
                let d = rows.frames.state[t + 1][j] - rows.frames.state[t][j];
                assert!((rows.frames.action[t][j] - d).abs() < 1e-6);
            }
        }
        assert_eq!(*rows.frames.action.last().unwrap(), [0.0; 6]);
        let task = &ds.tasks[ep.task_index as usize];
        assert_eq!(task.task, ep.task);
        let params = task.params.map(|p| p as f32);
        assert!(rows.frames.wall_params.iter().all(|w| *w == params));
        for key in [RGB, DEPTH] {
            let v = ds.read_video(ep.episode_index, key).unwrap();
            assert_eq!(v.frames.len() as u64, ep.length);
            assert_eq!((v.width, v.height), (opts.width, opts.height));
        }
        // RGB frames decode to exactly the palette colours.
        let v = ds.read_video(ep.episode_index, RGB).unwrap();
        for p in v.frames[0].chunks_exact(3) {
            assert_eq!(quantise_rgb([p[0], p[1], p[2]]), [p[0], p[1], p[2]]);
        }
    }
    assert!(ds.read_frames(12).is_err());
    let report = validate(dir.path());
    assert!(report.is_valid(), "{:?}", report.problems);
}

#[test]
fn data_files_roll_over_at_the_size_limit_with_one_row_group_per_episode() {
    let opts = SyntheticOptions {
        tasks: 3,
        trials_per_task: 4,
        frames_per_trial: 20,
        data_file_bytes: 6_000,
        ..Default::default()
    };
    let dir = write(&opts);
    let ds = Dataset::open(dir.path()).unwrap();
    let files: std::collections::BTreeSet<_> = ds.episodes.iter().map(|e| e.data_file).collect();
    assert!(files.len() > 1, "expected several data files, got {files:?}");
    for ep in &ds.episodes {
        assert_eq!(ds.read_frames(ep.episode_index).unwrap().frames.len() as u64, ep.length);
    }
    let report = validate(dir.path());
    assert!(report.is_valid(), "{:?}", report.problems);
}

#[test]
fn lossless_depth_reads_back_exactly_with_its_statistics() {
    use bricklay_schema::features::DEPTH_MM;
    use bricklay_schema::synthetic::depth_mm_frame;
    // Several data files, so episodes are read from more than one.
    let opts = SyntheticOptions { depth_png16: true, data_file_bytes: 30_000, ..Default::default() };
    let dir = write(&opts);
    let ds = Dataset::open(dir.path()).unwrap();
    assert!(ds.has_depth_png16());
    assert!(ds.episodes.iter().map(|e| e.data_file).collect::<std::collections::BTreeSet<_>>().len() > 1);
    let mut all: Vec<f64> = Vec::new();
    for ep in &ds.episodes {
        let depth = ds.read_depth_png16(ep.episode_index).unwrap();
        assert_eq!(depth.len() as u64, ep.length);
        for (t, frame) in depth.iter().enumerate() {
            assert_eq!(frame, &depth_mm_frame(&opts, t), "episode {}, frame {t}", ep.episode_index);
        }
        all.extend(depth.iter().flatten().map(|&v| v as f64));
        // The other columns are unaffected.
        assert_eq!(ds.read_frames(ep.episode_index).unwrap().frames.len() as u64, ep.length);
    }
    let stats: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("meta/stats.json")).unwrap()).unwrap();
    let s = &stats[DEPTH_MM];
    let mean = all.iter().sum::<f64>() / all.len() as f64;
    let max = all.iter().copied().fold(0.0, f64::max);
    assert_eq!(s["count"], serde_json::json!([all.len()]));
    assert_eq!(s["min"], serde_json::json!([[[0.0]]]));
    assert_eq!(s["max"], serde_json::json!([[[max]]]));
    assert!((s["mean"][0][0][0].as_f64().unwrap() - mean).abs() < 1e-9 * mean);
    let info = &ds.info.features[DEPTH_MM];
    assert_eq!(info["dtype"], "image");
    assert_eq!(info["shape"], serde_json::json!([opts.height, opts.width, 1]));
    assert_eq!(info["info"], serde_json::json!({"is_depth_map": true, "depth_unit": "mm"}));
    let report = validate(dir.path());
    assert!(report.is_valid(), "{:?}", report.problems);

    // Without the option: no column, no feature, and a clear error from the reader.
    let plain = write(&SyntheticOptions::default());
    let ds = Dataset::open(plain.path()).unwrap();
    assert!(!ds.has_depth_png16() && ds.info.features.get(DEPTH_MM).is_none());
    let e = ds.read_depth_png16(0).unwrap_err().to_string();
    assert!(e.contains(DEPTH_MM) && e.contains("--depth-png16"), "{e}");
}

#[test]
fn same_input_gives_byte_identical_files() {
    let opts = SyntheticOptions::default();
    let (a, b) = (write(&opts), write(&opts));
    let sums = |d: &tempfile::TempDir| std::fs::read_to_string(d.path().join("SHA256SUMS")).unwrap();
    assert_eq!(sums(&a), sums(&b));
    assert!(!sums(&a).is_empty());
}

#[test]
fn no_partial_files_remain() {
    let dir = write(&SyntheticOptions::default());
    let files = bricklay_schema::checksums::list_files(dir.path()).unwrap();
    assert!(files.iter().all(|f| !f.ends_with(".partial")), "{files:?}");
}

#[test]
fn unknown_schema_major_is_refused_with_both_versions_named() {
    let dir = write(&SyntheticOptions::default());
    let path = dir.path().join("meta/bricklay.json");
    let mut meta: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    meta["schema_version"] = serde_json::json!(7);
    std::fs::write(&path, serde_json::to_string(&meta).unwrap()).unwrap();
    match Dataset::open(dir.path()) {
        Err(e @ SchemaError::UnsupportedSchemaVersion { .. }) => {
            let msg = e.to_string();
            assert!(msg.contains("schema_version 7") && msg.contains("reads schema_version 1"), "{msg}");
        }
        other => panic!("expected UnsupportedSchemaVersion, got {other:?}"),
    }
}

#[test]
fn committed_sample_is_what_the_generator_writes_today() {
    use bricklay_dataset_gen::config::GenerationConfig;
    use bricklay_dataset_gen::generate::{run, RunOptions};
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let committed = root.join("datasets/sample");
    let config =
        GenerationConfig::from_toml(&std::fs::read_to_string(root.join("datasets/sample.toml")).unwrap()).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let opts = RunOptions {
        out: dir.path().join("sample"),
        jobs: 2,
        shard: None,
        resume: false,
        force: false,
        progress: false,
        report: dir.path().join("sample.run.json"),
        stop: None,
    };
    run(&config, &opts).unwrap();
    let sums = |d: &std::path::Path| std::fs::read_to_string(d.join("SHA256SUMS")).unwrap();
    assert_eq!(
        sums(&committed),
        sums(&opts.out),
        "datasets/sample is stale: regenerate it with \
         `dataset-gen generate --config datasets/sample.toml --out datasets/sample --force`"
    );
    let report = validate(&committed);
    assert!(report.is_valid(), "{:?}", report.problems);
}

/// A writer stopped after any episode (as a kill would leave it: journal, staged
/// frames, maybe a torn journal line and `.partial` files) resumes to exactly the
/// dataset an uninterrupted run writes.
#[test]
fn resume_after_an_interruption_at_any_episode_is_byte_identical() {
    // Small data files, so interruptions fall before, at and after roll-overs.
    let opts = SyntheticOptions {
        tasks: 3,
        trials_per_task: 3,
        frames_per_trial: 15,
        data_file_bytes: 9_000,
        ..Default::default()
    };
    resume_at_any_episode(&opts);
}

#[test]
fn resume_with_lossless_depth_is_byte_identical() {
    let opts = SyntheticOptions {
        tasks: 3,
        trials_per_task: 2,
        frames_per_trial: 10,
        data_file_bytes: 40_000,
        depth_png16: true,
        ..Default::default()
    };
    resume_at_any_episode(&opts);
    // Continuing it with the other setting is refused, naming the column.
    use bricklay_schema::synthetic::{episode, spec};
    let dir = tempfile::tempdir().unwrap();
    let spec = spec(&opts);
    {
        let mut w = bricklay_schema::DatasetWriter::create(dir.path(), spec.clone()).unwrap();
        w.add_episode(episode(&opts, &spec.tasks[0], 0).unwrap()).unwrap();
    }
    let e =
        bricklay_schema::DatasetWriter::resume(dir.path(), bricklay_schema::DatasetSpec { depth_png16: false, ..spec })
            .err()
            .expect("resuming without the depth images must fail")
            .to_string();
    assert!(e.contains("written with observation.images.depth_mm"), "{e}");
}

fn resume_at_any_episode(opts: &SyntheticOptions) {
    use bricklay_schema::synthetic::{episode, spec};
    use bricklay_schema::DatasetWriter;
    let opts = *opts;
    let reference = write(&opts);
    let want = std::fs::read_to_string(reference.path().join("SHA256SUMS")).unwrap();
    let spec = spec(&opts);
    let all: Vec<_> = spec.tasks.iter().flat_map(|t| (0..opts.trials_per_task).map(move |k| (t.clone(), k))).collect();
    for stop_after in 0..all.len() {
        for torn in [false, true] {
            let dir = tempfile::tempdir().unwrap();
            {
                let mut w = DatasetWriter::create(dir.path(), spec.clone()).unwrap();
                for (task, k) in &all[..stop_after] {
                    w.add_episode(episode(&opts, task, *k).unwrap()).unwrap();
                }
                w.add_note(serde_json::json!({"stopped_after": stop_after})).unwrap();
                // Dropped without finish(), as a kill leaves it.
            }
            if torn {
                use std::io::Write;
                let j = dir.path().join(".journal.jsonl");
                let mut f = std::fs::OpenOptions::new().append(true).open(&j).unwrap();
                f.write_all(b"{\"episode\":{\"row\":").unwrap();
                std::fs::write(dir.path().join("meta.json.partial"), b"junk").unwrap();
            }
            let (mut w, notes) = DatasetWriter::resume(dir.path(), spec.clone()).unwrap();
            assert_eq!(w.episodes_written(), stop_after as u64);
            assert_eq!(notes, vec![serde_json::json!({"stopped_after": stop_after})]);
            for (task, k) in &all[stop_after..] {
                w.add_episode(episode(&opts, task, *k).unwrap()).unwrap();
            }
            w.finish().unwrap();
            let got = std::fs::read_to_string(dir.path().join("SHA256SUMS")).unwrap();
            assert_eq!(got, want, "stopped after {stop_after} episodes (torn journal: {torn})");
            let report = validate(dir.path());
            assert!(report.is_valid(), "{:?}", report.problems);
        }
    }
}
