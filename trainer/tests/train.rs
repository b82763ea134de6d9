//! End-to-end behaviour of `train()` on the committed sample
//! (5 tasks × 4 trajectories: three train, one validation, one test task).

mod common;

use std::path::Path;

use bricklay_trainer::{train, TrainConfig, TrainOptions, TrainingData};

use common::{copy_dir, sample, small};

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

#[test]
fn a_few_epochs_lower_the_query_loss() {
    let dir = tempfile::tempdir().unwrap();
    let s = train(&opts(&dir.path().join("run"), small(12), dir.path())).unwrap();
    let m = &s.metrics;
    assert_eq!(m.len(), 12);
    let first = (m[0].meta_loss + m[1].meta_loss) / 2.0;
    let last = (m[10].meta_loss + m[11].meta_loss) / 2.0;
    assert!(last < 0.8 * first, "meta loss {first} -> {last}");
    assert!(m[11].query_loss < m[0].query_loss, "query loss {} -> {}", m[0].query_loss, m[11].query_loss);
    // The validation query loss before adaptation is recorded beside the one
    // after; the inner step moves it.
    for r in m {
        assert!(r.val_query_loss_unadapted.is_finite(), "{r:?}");
        assert_ne!(r.val_query_loss_unadapted, r.val_query_loss, "{r:?}");
    }
    // metrics.csv: a header and one row per epoch; the plot and checkpoints exist.
    let csv = std::fs::read_to_string(dir.path().join("run/metrics.csv")).unwrap();
    assert_eq!(csv.lines().count(), 13);
    assert!(csv.starts_with(
        "epoch,meta_loss,support_loss,query_loss,val_query_loss,seconds_per_meta_step,meta_grad_norm,\
             val_query_loss_unadapted\n"
    ));
    let png = image::open(dir.path().join("run/loss.png")).unwrap();
    assert!(png.width() > 100);
    assert!(dir.path().join("run/checkpoint-0012.safetensors").is_file());
    // Every file was written under a temporary name and renamed when complete.
    let leftovers: Vec<_> = std::fs::read_dir(dir.path().join("run"))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.ends_with(".partial") || n.ends_with(".tmp"))
        .collect();
    assert!(leftovers.is_empty(), "{leftovers:?}");
}

#[test]
fn same_inputs_give_identical_checkpoint_bytes() {
    let dir = tempfile::tempdir().unwrap();
    let read =
        |run: &str, ext: &str| std::fs::read(dir.path().join(run).join(format!("checkpoint-0002.{ext}"))).unwrap();
    train(&opts(&dir.path().join("a"), small(2), dir.path())).unwrap();
    train(&opts(&dir.path().join("b"), small(2), dir.path())).unwrap();
    assert_eq!(read("a", "safetensors"), read("b", "safetensors"));
    assert_eq!(read("a", "json"), read("b", "json"));
    let mut other = opts(&dir.path().join("c"), small(2), dir.path());
    other.seed = 43;
    train(&other).unwrap();
    assert_ne!(read("a", "safetensors"), read("c", "safetensors"));
}

#[test]
fn the_thread_count_does_not_change_the_checkpoint() {
    let dir = tempfile::tempdir().unwrap();
    let run = |name: &str, threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
        pool.install(|| train(&opts(&dir.path().join(name), small(2), dir.path())).unwrap());
        std::fs::read(dir.path().join(name).join("checkpoint-0002.safetensors")).unwrap()
    };
    assert_eq!(run("one", 1), run("three", 3));
}

#[test]
fn resume_continues_exactly_where_it_stopped() {
    let dir = tempfile::tempdir().unwrap();
    train(&opts(&dir.path().join("full"), small(3), dir.path())).unwrap();
    train(&opts(&dir.path().join("split"), small(2), dir.path())).unwrap();
    let mut more = opts(&dir.path().join("split"), small(3), dir.path());
    more.resume = true;
    let s = train(&more).unwrap();
    assert_eq!(s.metrics.len(), 3);
    assert!(s.warnings.is_empty());
    let read = |run: &str| std::fs::read(dir.path().join(run).join("checkpoint-0003.safetensors")).unwrap();
    assert_eq!(read("full"), read("split"));
    let csv = std::fs::read_to_string(dir.path().join("split/metrics.csv")).unwrap();
    assert_eq!(csv.lines().count(), 4);
    // Without --resume an existing run is refused.
    let err = train(&opts(&dir.path().join("split"), small(4), dir.path())).unwrap_err();
    assert!(format!("{err:#}").contains("--resume"), "{err:#}");
}

#[test]
fn resuming_on_a_different_dataset_warns_with_both_hashes() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    train(&opts(&run, small(1), dir.path())).unwrap();
    let copy = dir.path().join("changed");
    copy_dir(&sample(), &copy);
    let sums = copy.join("SHA256SUMS");
    let mut text = std::fs::read_to_string(&sums).unwrap();
    text.push('\n');
    std::fs::write(&sums, text).unwrap();
    let old = TrainingData::load(&sample(), 4, None).unwrap().content_hash;
    let mut o = opts(&run, small(2), dir.path());
    o.dataset = copy;
    o.resume = true;
    let s = train(&o).unwrap();
    assert_eq!(s.warnings.len(), 1, "{:?}", s.warnings);
    let w = &s.warnings[0];
    assert!(w.contains(&old), "{w}");
    let new = TrainingData::load(&o.dataset, 4, None).unwrap().content_hash;
    assert_ne!(old, new);
    assert!(w.contains(&new), "{w}");
}

/// A checkpoint written by a trainer with other policy inputs (their number or
/// their scaling) cannot be resumed.
#[test]
fn resuming_a_checkpoint_with_other_inputs_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    train(&opts(&run, small(1), dir.path())).unwrap();
    let sidecar = run.join("checkpoint-0001.json");
    let text = std::fs::read_to_string(&sidecar).unwrap();
    let field = format!("\"low_dim\": {}", bricklay_trainer::inputs::LOW_DIM);
    assert!(text.contains(&field), "{text}");
    std::fs::write(&sidecar, text.replace(&field, "\"low_dim\": 33")).unwrap();
    let mut o = opts(&run, small(2), dir.path());
    o.resume = true;
    let e = format!("{:#}", train(&o).unwrap_err());
    assert!(
        e.contains("33") && e.contains(&bricklay_trainer::inputs::LOW_DIM.to_string()) && e.contains("checkpoint 1"),
        "{e}"
    );
    // Inputs scaled another way (input_scaling 1: before the joint floor).
    let scaling = format!("\"input_scaling\": {}", bricklay_trainer::inputs::INPUT_SCALING);
    assert!(text.contains(&scaling), "{text}");
    std::fs::write(&sidecar, text.replace(&scaling, "\"input_scaling\": 1")).unwrap();
    let e = format!("{:#}", train(&o).unwrap_err());
    assert!(e.contains("input_scaling 1") && e.contains("uses 2") && e.contains("checkpoint 1"), "{e}");
}

#[test]
fn bad_inputs_are_refused_before_training_with_field_value_and_range() {
    let dir = tempfile::tempdir().unwrap();
    let msg = |o: TrainOptions| format!("{:#}", train(&o).unwrap_err());
    // The sample's tasks have fewer than 10 trajectories; the default 5 + 5 does not fit.
    let ds = bricklay_schema::Dataset::open(sample()).unwrap();
    let fewest =
        ds.tasks_in(bricklay_schema::Split::Train).map(|t| ds.episodes_of_task(t.task_index).count()).min().unwrap();
    assert!(fewest < 10);
    let m = msg(opts(&dir.path().join("a"), TrainConfig { epochs: 1, ..TrainConfig::default() }, dir.path()));
    assert!(m.contains("support + query") && m.contains("10") && m.contains(&format!("at most {fewest}")), "{m}");
    let mut o = opts(&dir.path().join("b"), small(1), dir.path());
    o.dataset = dir.path().join("no-such-dataset");
    let m = msg(o);
    assert!(m.contains("no-such-dataset"), "{m}");
    let m = msg(opts(&dir.path().join("c"), TrainConfig { meta_batch: 0, ..small(1) }, dir.path()));
    assert!(m.contains("meta_batch") && m.contains("0") && m.contains("1 ..= 256"), "{m}");
    let m = msg(opts(&dir.path().join("d"), TrainConfig { image_downscale: 16, ..small(1) }, dir.path()));
    assert!(m.contains("image_downscale"), "{m}");
    assert!(!dir.path().join("c/metrics.csv").exists());
}

#[test]
fn decoded_frames_are_cached_by_content_hash() {
    let dir = tempfile::tempdir().unwrap();
    let a = TrainingData::load(&sample(), 2, Some(dir.path())).unwrap();
    assert!(!a.from_cache);
    let b = TrainingData::load(&sample(), 2, Some(dir.path())).unwrap();
    assert!(b.from_cache);
    assert_eq!((a.width, a.height), (64, 36));
    assert_eq!(a.episodes.len() as u64, bricklay_schema::Dataset::open(sample()).unwrap().info.total_episodes);
    let uncached = TrainingData::load(&sample(), 2, None).unwrap();
    for ((x, y), z) in a.episodes.iter().zip(&b.episodes).zip(&uncached.episodes) {
        let n = x.len * 4 * 64 * 36;
        let bytes = x.pixels.to_vec(n).unwrap();
        assert_eq!(bytes, y.pixels.to_vec(n).unwrap());
        assert_eq!(bytes, z.pixels.to_vec(n).unwrap());
        // Exactly n bytes per episode.
        assert!(x.pixels.read(n - 1, &mut [0]).is_ok() && z.pixels.read(n, &mut [0]).is_err());
    }
    // A damaged cache file is not used (it is decoded and written again).
    let file = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().path())
        .find(|p| p.to_string_lossy().ends_with("64x36.bin"))
        .unwrap();
    let bytes = std::fs::read(&file).unwrap();
    std::fs::write(&file, &bytes[..bytes.len() - 1]).unwrap();
    let c = TrainingData::load(&sample(), 2, Some(dir.path())).unwrap();
    assert!(!c.from_cache);
    assert_eq!(std::fs::read(&file).unwrap(), bytes);
    let full = TrainingData::load(&sample(), 1, Some(dir.path())).unwrap();
    assert!(!full.from_cache, "another image size is another cache file");
    assert_eq!((full.width, full.height), (128, 72));
}

#[test]
fn multitask_bc_baseline_trains() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = TrainConfig { mode: bricklay_trainer::Mode::MultitaskBc, ..small(6) };
    let s = train(&opts(&dir.path().join("bc"), cfg, dir.path())).unwrap();
    assert!(s.metrics[5].meta_loss < s.metrics[0].meta_loss, "{:?}", s.metrics);
    // No adaptation: the validation loss before it is the one after.
    assert!(s.metrics.iter().all(|m| m.val_query_loss_unadapted == m.val_query_loss), "{:?}", s.metrics);
}

/// The TCP pose the trainer computes from the recorded joints (forward kinematics
/// of the dataset's robot description) is the recorded `observation.ee_pose`, and
/// at the expert's release the target seen from the TCP is (almost) zero.
#[test]
fn own_state_inputs_agree_with_the_recorded_poses() {
    use bricklay_trainer::inputs::{pose_input, range, LOW_DIM as dim, RELATIVE_UNIT_M};
    let dir = tempfile::tempdir().unwrap();
    let data = TrainingData::load(&sample(), 4, Some(dir.path())).unwrap();
    let ds = bricklay_schema::Dataset::open(sample()).unwrap();
    let (tcp, seen_at) = (range("tcp_pose").unwrap(), range("target_from_tcp").unwrap().start);
    for ep in &data.episodes {
        let rows = ds.read_frames(ep.episode_index).unwrap().frames;
        for t in 0..ep.len {
            let mut recorded = Vec::new();
            pose_input(&data.norm.ee_pose, &rows.ee_pose[t], &mut recorded);
            let own = &ep.low_dim[t * dim + tcp.start..t * dim + tcp.end];
            for (i, (a, b)) in own.iter().zip(&recorded).enumerate() {
                assert!((a - b).abs() < 1e-3, "episode {} frame {t} pose input {i}: {a} vs {b}", ep.episode_index);
            }
        }
        // The last frame with the gripper closed is the release, at the target.
        let release = ep.gripper_closed.iter().rposition(|&c| c).expect("the expert grasps");
        let seen = &ep.low_dim[release * dim + seen_at..][..3];
        let gap_mm = seen.iter().map(|v| (v * RELATIVE_UNIT_M as f32).powi(2)).sum::<f32>().sqrt() * 1000.0;
        assert!(gap_mm < 2.0, "episode {}: the release is {gap_mm} mm from the target", ep.episode_index);
        // Twenty frames before, it is not.
        let early = &ep.low_dim[release.saturating_sub(20) * dim + seen_at..][..3];
        let early_mm = early.iter().map(|v| (v * RELATIVE_UNIT_M as f32).powi(2)).sum::<f32>().sqrt() * 1000.0;
        assert!(early_mm > 50.0, "episode {}: {early_mm} mm twenty frames before the release", ep.episode_index);
    }
}

/// Perturbed training frames: the joint state moves by δ, the own-state input is
/// recomputed there, the label becomes a − δ (so q + a, the expert's next state, is
/// still where it leads), δ has the configured spread, and the same stream gives the
/// same batch.
#[test]
fn state_noise_moves_the_input_and_leads_the_label_back() {
    use bricklay_schema::kinematics::Joints;
    use bricklay_schema::splitmix::SplitMix64;
    use bricklay_trainer::inputs::{range, restate, State, LOW_DIM};
    use bricklay_trainer::StateNoise;
    let recorded = range("target_pose").unwrap().end;
    use candle_core::{DType, Device};
    let dir = tempfile::tempdir().unwrap();
    let data = TrainingData::load(&sample(), 4, Some(dir.path())).unwrap();
    let picks: Vec<(usize, usize)> =
        data.episodes.iter().enumerate().flat_map(|(e, ep)| (0..ep.len).map(move |t| (e, t))).collect();
    let rows = |t: &candle_core::Tensor| t.to_vec2::<f32>().unwrap();
    let clean = data.batch(&picks, DType::F32, &Device::Cpu).unwrap();
    let noise = StateNoise { std_rad: 0.03, fraction: 1.0 };
    let batch = |seed| {
        let mut rng = SplitMix64::new(seed);
        data.batch_with(&picks, Some((&noise, &mut rng)), DType::F32, &Device::Cpu).unwrap()
    };
    let noisy = batch(7);
    assert_eq!(rows(&noisy.low_dim), rows(&batch(7).low_dim));
    assert_ne!(rows(&noisy.low_dim), rows(&batch(8).low_dim));
    let (q0, a0, q1, a1) = (rows(&clean.q), rows(&clean.action), rows(&noisy.q), rows(&noisy.action));
    let (low0, low1) = (rows(&clean.low_dim), rows(&noisy.low_dim));
    let mut deltas = Vec::new();
    for (i, &(e, _)) in picks.iter().enumerate() {
        for j in 0..6 {
            let d = q1[i][j] - q0[i][j];
            deltas.push(d as f64);
            assert!((q1[i][j] + a1[i][j] - q0[i][j] - a0[i][j]).abs() < 1e-5, "row {i} joint {j}");
        }
        assert_eq!(low1[i][..recorded], low0[i][..recorded], "row {i}: the recorded part is kept");
        assert_eq!(low1[i][LOW_DIM - 1], low0[i][LOW_DIM - 1], "row {i}: the gripper is kept");
        let moved: Joints = std::array::from_fn(|j| q1[i][j] as f64);
        let (target, closed) = (data.episodes[e].target(), low0[i][LOW_DIM - 1] > 0.0);
        let mut own = Vec::new();
        restate(&low0[i], &State::new(&data.robot, &data.norm, &moved, &target, closed), &mut own);
        for (k, (a, b)) in own.iter().zip(&low1[i]).enumerate().skip(recorded) {
            assert!((a - b).abs() < 1e-4, "row {i} own-state input {k}: {a} vs {b}");
        }
        assert_ne!(low1[i][range("joints").unwrap()], low0[i][range("joints").unwrap()], "row {i}: the joints moved");
    }
    // Joint j's δ has spread min(0.03, the spread of the expert's increments of j).
    let n = picks.len() as f64;
    for j in 0..6 {
        let d: Vec<f64> = deltas.iter().skip(j).step_by(6).copied().collect();
        let mean = d.iter().sum::<f64>() / n;
        let std = (d.iter().map(|d| (d - mean).powi(2)).sum::<f64>() / n).sqrt();
        let want = noise.joint_std(&data.norm.action, j);
        assert!(want > 0.0 && want <= 0.03);
        assert!(
            mean.abs() < 0.15 * want && (std / want - 1.0).abs() < 0.15,
            "joint {j}: δ mean {mean}, std {std}, want {want}"
        );
    }
    // Fraction 0 (or spread 0): the clean batch.
    let mut rng = SplitMix64::new(7);
    let off = StateNoise { std_rad: 0.03, fraction: 0.0 };
    let unperturbed = data.batch_with(&picks, Some((&off, &mut rng)), DType::F32, &Device::Cpu).unwrap();
    assert_eq!(rows(&unperturbed.low_dim), low0);
    assert_eq!(rows(&unperturbed.action_norm), rows(&clean.action_norm));
}
