//! `dataset-gen relabel` as a user runs it, on a small tiny-preset dataset:
//! relabelling a recorded expert episode at its own states gives back its
//! recorded increments and frames; the child validates, names its parent,
//! checkpoint and round, and is byte-identical across runs and thread counts;
//! states of a test task are refused, naming the task; a second round
//! renumbers the first round's episodes.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use bricklay_dataset_gen::config::Preset;
use bricklay_schema::features::RGB;
use bricklay_schema::visited::{self, Stage, VisitedHeader, VisitedState, VISITED_VERSION};
use bricklay_schema::{Dataset, Split};

fn run(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_dataset-gen")).args(args).output().unwrap()
}

fn ok(out: Output) -> String {
    assert!(
        out.status.success(),
        "exit {:?}\nstdout:\n{}\nstderr:\n{}",
        out.status,
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// The tiny preset, 10 tasks × 2 trials.
fn parent(dir: &Path) -> PathBuf {
    let mut c = Preset::Tiny.config();
    c.trials_per_task = 2;
    let config = dir.join("small.toml");
    std::fs::write(&config, c.to_toml()).unwrap();
    let out = dir.join("parent");
    ok(run(&["generate", "--config", s(&config), "--out", s(&out), "--jobs", "2"]));
    out
}

/// The recorded states of `episode` as a rollout visiting them.
fn recorded_states(ds: &Dataset, episode: u64) -> Vec<VisitedState> {
    let row = ds.episode(episode).unwrap();
    let frames = ds.read_frames(episode).unwrap().frames;
    let mut out: Vec<VisitedState> = Vec::new();
    let mut grasped = false;
    for (t, q) in frames.state.iter().enumerate() {
        let closed = frames.gripper[t] > 0.5;
        grasped |= closed;
        let stage = match (closed, grasped) {
            (true, _) => Stage::Carry,
            (false, true) => Stage::Released,
            (false, false) => Stage::Pick,
        };
        let stage_frames = out.last().filter(|p| p.stage == stage).map_or(1, |p| p.stage_frames + 1);
        out.push(VisitedState {
            episode_index: episode,
            task_index: row.task_index,
            brick_index: row.brick_index,
            frame_index: t as u64,
            joints: *q,
            stage,
            stage_frames,
            grip: [0.0; 2],
        });
    }
    out
}

fn write_states(path: &Path, ds: &Dataset, states: &[VisitedState]) {
    write_states_of(path, &ds.content_hash().unwrap(), states);
}

/// `states` as visited in the dataset of content hash `hash`.
fn write_states_of(path: &Path, hash: &str, states: &[VisitedState]) {
    let header = VisitedHeader {
        version: VISITED_VERSION,
        dataset_content_hash: hash.to_string(),
        checkpoint_sha256: "c".repeat(64),
        policy: "expert".into(),
        split: "train".into(),
        setting: "strict".into(),
    };
    visited::write(path, &header, states).unwrap();
}

fn first_episode_in(ds: &Dataset, split: Split) -> u64 {
    let task = ds.tasks_in(split).next().unwrap().task_index;
    ds.episodes_of_task(task).next().unwrap().episode_index
}

#[test]
fn relabelling_recorded_expert_states_gives_back_the_episode() {
    let dir = tempfile::tempdir().unwrap();
    let parent_dir = parent(dir.path());
    let ds = Dataset::open(&parent_dir).unwrap();
    let episode = first_episode_in(&ds, Split::Train);
    let states = recorded_states(&ds, episode);
    let file = dir.path().join("visited.parquet");
    write_states(&file, &ds, &states);

    let child_dir = dir.path().join("child");
    let said = ok(run(&["relabel", "--states", s(&file), "--dataset", s(&parent_dir), "--out", s(&child_dir)]));
    assert!(said.contains("round 1") && said.contains("0 unrecoverable"), "{said}");
    let report = bricklay_schema::validate(&child_dir);
    assert!(report.is_valid(), "{:?}", report.problems);
    let child = Dataset::open(&child_dir).unwrap();
    assert_eq!(child.episodes.len(), ds.episodes.len() + 1);
    let round = &child.meta.relabelled[..];
    assert_eq!(round.len(), 1);
    let round = &round[0];
    assert_eq!(round.round, 1);
    assert_eq!(round.parent_content_hash, ds.content_hash().unwrap());
    assert_eq!(round.parent_dataset_version, ds.meta.dataset_version);
    assert_eq!(round.checkpoint_sha256, "c".repeat(64));
    assert_eq!(round.states, states.len() as u64);
    assert!(round.unrecoverable.is_empty());
    assert_eq!(
        child.meta.dataset_version,
        bricklay_dataset_gen::relabel::child_version(&ds.meta.dataset_version).unwrap()
    );
    assert_ne!(child.meta.dataset_version, ds.meta.dataset_version);
    let card = std::fs::read_to_string(child_dir.join("README.md")).unwrap();
    assert!(card.contains("## Lineage") && card.contains(&ds.content_hash().unwrap()), "{card}");

    // The new episode follows its task's own, and holds the recorded states
    // with the expert's labels: the recorded increments within 10⁻⁴ rad.
    let new = round.episodes[0];
    let row = child.episode(new).unwrap();
    let recorded_row = ds.episode(episode).unwrap();
    assert_eq!((row.task_index, row.brick_index), (recorded_row.task_index, recorded_row.brick_index));
    let (a, b) = (child.read_frames(new).unwrap().frames, ds.read_frames(episode).unwrap().frames);
    assert_eq!(a.state, b.state);
    assert_eq!(a.gripper, b.gripper);
    let worst = a
        .action
        .iter()
        .zip(&b.action)
        .flat_map(|(x, y)| x.iter().zip(y).map(|(u, v)| (u - v).abs()))
        .fold(0.0f32, f32::max);
    eprintln!("{} frames relabelled: largest difference from the recorded increments {worst:.2e} rad", a.len());
    assert!(worst < 1e-4, "{worst}");
    // Every frame before the release is rendered as the recorded one was.
    let release = b.gripper.iter().rposition(|g| *g > 0.5).unwrap();
    let (va, vb) = (child.read_video(new, RGB).unwrap(), ds.read_video(episode, RGB).unwrap());
    for t in 0..=release {
        assert!(va.frames[t] == vb.frames[t], "frame {t} differs");
    }
    // The parent's episodes are carried over unchanged.
    let kept: Vec<u64> =
        child.episodes.iter().map(|r| r.episode_index).filter(|e| !round.episodes.contains(e)).collect();
    assert_eq!(kept.len(), ds.episodes.len());
    for (p, c) in ds.episodes.iter().zip(kept) {
        let (p, c) = (p.episode_index, c);
        assert_eq!(ds.read_frames(p).unwrap().frames.action, child.read_frames(c).unwrap().frames.action);
        assert_eq!(ds.read_video(p, RGB).unwrap().frames, child.read_video(c, RGB).unwrap().frames);
    }

    // Byte-identical again, on one thread.
    let again = dir.path().join("again");
    ok(run(&["relabel", "--states", s(&file), "--dataset", s(&parent_dir), "--out", s(&again), "--jobs", "1"]));
    let sums = |d: &Path| std::fs::read_to_string(d.join("SHA256SUMS")).unwrap();
    assert_eq!(sums(&child_dir), sums(&again));

    // A second round, from the child: round 2, the first round's episode
    // renumbered to where it is now.
    let child_states = recorded_states(&child, new);
    let second_file = dir.path().join("visited-2.parquet");
    write_states(&second_file, &child, &child_states);
    let grandchild_dir = dir.path().join("grandchild");
    ok(run(&["relabel", "--states", s(&second_file), "--dataset", s(&child_dir), "--out", s(&grandchild_dir)]));
    let grandchild = Dataset::open(&grandchild_dir).unwrap();
    let rounds = &grandchild.meta.relabelled;
    assert_eq!(rounds.iter().map(|r| r.round).collect::<Vec<_>>(), [1, 2]);
    let moved = rounds[0].episodes[0];
    assert_eq!(grandchild.read_frames(moved).unwrap().frames.action, a.action);
    assert_eq!(rounds[1].parent_content_hash, child.content_hash().unwrap());

    // A tampered lineage does not validate: markup for a policy name, a test
    // split, an episode added twice.
    let meta_path = grandchild_dir.join("meta/bricklay.json");
    let mut meta: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&meta_path).unwrap()).unwrap();
    meta["relabelled"][0]["policy"] = "<script>x</script>".into();
    meta["relabelled"][1]["split"] = "test".into();
    meta["relabelled"][1]["episodes"] = serde_json::json!([moved, moved]);
    std::fs::write(&meta_path, serde_json::to_string_pretty(&meta).unwrap()).unwrap();
    let problems: Vec<String> =
        bricklay_schema::validate(&grandchild_dir).problems.iter().map(|p| p.to_string()).collect();
    for says in ["relabelled[0].policy", "relabelled[1].split is not train or val", "was added twice"] {
        assert!(problems.iter().any(|p| p.contains(says)), "{says}: {problems:?}");
    }
}

#[test]
fn states_of_a_test_task_or_another_dataset_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let parent_dir = parent(dir.path());
    let ds = Dataset::open(&parent_dir).unwrap();
    let episode = first_episode_in(&ds, Split::Test);
    let task = ds.episode(episode).unwrap().task_index;
    let file = dir.path().join("visited.parquet");
    write_states(&file, &ds, &recorded_states(&ds, episode));
    let out = dir.path().join("child");
    let r = run(&["relabel", "--states", s(&file), "--dataset", s(&parent_dir), "--out", s(&out)]);
    let err = String::from_utf8_lossy(&r.stderr);
    assert!(!r.status.success());
    assert!(err.contains(&format!("task {task}, a test task")), "{err}");
    assert!(!out.exists());

    // States recorded in another dataset (another content hash).
    let train = first_episode_in(&ds, Split::Train);
    write_states_of(&file, &"a".repeat(64), &recorded_states(&ds, train));
    let r = run(&["relabel", "--states", s(&file), "--dataset", s(&parent_dir), "--out", s(&out)]);
    let err = String::from_utf8_lossy(&r.stderr);
    assert!(!r.status.success() && err.contains("content hash"), "{err}");
    assert!(!out.exists());

    // Joints outside the robot's limits, a header whose split is not the
    // rows' tasks', a --jobs out of range and an output that is a link are
    // refused before anything is written, each by name.
    let mut far = recorded_states(&ds, train);
    far[3].joints[1] = 3.0;
    write_states(&file, &ds, &far);
    let refused = |args: &[&str], says: &str| {
        let mut all = vec!["relabel", "--states", s(&file), "--dataset", s(&parent_dir)];
        all.extend_from_slice(args);
        let r = run(&all);
        let err = String::from_utf8_lossy(&r.stderr).into_owned();
        assert!(!r.status.success() && r.status.code() != Some(101) && err.contains(says), "{all:?}: {err}");
    };
    refused(&["--out", s(&out)], "row 3: observation.state joint 2 is 3 rad, outside the robot's limits");
    assert!(!out.exists());
    let val = first_episode_in(&ds, Split::Val);
    write_states(&file, &ds, &recorded_states(&ds, val));
    refused(&["--out", s(&out)], "a val task, but the header says the states are of train tasks");
    write_states(&file, &ds, &recorded_states(&ds, train));
    refused(&["--out", s(&out), "--jobs", "0"], "--jobs 0: allowed 1 ..= 1024");
    refused(&["--out", s(&out), "--column-radius-mm", "500"], "allowed 1 ..= 115");
    let link = dir.path().join("link");
    std::os::unix::fs::symlink(dir.path().join("elsewhere"), &link).unwrap();
    refused(&["--out", s(&link)], "is not a folder");
    assert!(!dir.path().join(".link.merging").exists());
}
