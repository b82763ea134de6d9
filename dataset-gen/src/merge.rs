//! `merge`: join the shards of a sharded run into exactly the dataset a single run
//! writes (same `SHA256SUMS`). Each shard is itself a valid dataset holding the
//! episodes of its tasks; the merge re-feeds every episode, in task order, to the
//! writer with the full spec.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use bricklay_schema::bounded;
use bricklay_schema::depth_image::DepthImages;
use bricklay_schema::features::{DEPTH, DEPTH_MM, RGB};
use bricklay_schema::meta::ShardInfo;
use bricklay_schema::meta::TrialFailure;
use bricklay_schema::stats::ImageHistogram;
use bricklay_schema::video::{decode_each, EncodedVideo};
use bricklay_schema::{paths, Dataset, DatasetWriter, EpisodeInput, WriteSummary};

use crate::config::GenerationConfig;
use crate::generate::{feasibility, non_empty, plan, spec};
use crate::lock::{self, RunLock, LOCK};

fn video(ds: &Dataset, episode: u64, key: &str) -> Result<EncodedVideo> {
    let row = ds.episode(episode)?;
    let path = ds.root().join(paths::video_file(key, row.video_file));
    let bytes = bounded::read_regular(&path, bounded::MAX_VIDEO_BYTES)?;
    let mut histogram = ImageHistogram::default();
    let frames = decode_each(&bytes, &ds.video_limits(row), |f, _| {
        for p in f.chunks_exact(3) {
            histogram.add_rgb([p[0], p[1], p[2]]);
        }
    })
    .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
    Ok(EncodedVideo { bytes, frames: frames as usize, histogram })
}

/// The folder a merge into `out` is written in before it is renamed to `out`.
pub fn staging_dir(out: &Path) -> PathBuf {
    let name = out.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_else(|| "merged".into());
    out.with_file_name(format!(".{name}.merging"))
}

/// Check that `datasets` are every shard of one sharded run, each once.
fn check_complete(datasets: &[Dataset], shards: &[PathBuf]) -> Result<()> {
    let infos: Vec<Option<ShardInfo>> = datasets.iter().map(|d| d.meta.shard).collect();
    if infos.iter().all(Option::is_none) && datasets.len() == 1 {
        return Ok(()); // a whole dataset, copied
    }
    let mut count = None;
    let mut seen: BTreeMap<u64, &PathBuf> = BTreeMap::new();
    for (info, path) in infos.iter().zip(shards) {
        let Some(info) = info else {
            bail!(
                "{}: is not the output of a `generate --shard k/n` run (meta/bricklay.json has no `shard`); \
                 merge joins the shards of one sharded run",
                path.display()
            );
        };
        match count {
            None => count = Some(info.count),
            Some(n) if n != info.count => bail!(
                "{}: is shard {info}, {} is one of {n} shards; shards of one run must agree on n",
                path.display(),
                shards[0].display()
            ),
            Some(_) => {}
        }
        if let Some(other) = seen.insert(info.index, path) {
            bail!("{} and {} are both shard {info}", other.display(), path.display());
        }
    }
    let n = count.expect("at least one shard");
    let missing: Vec<String> = (0..n).filter(|i| !seen.contains_key(i)).map(|i| format!("{i}/{n}")).collect();
    if !missing.is_empty() {
        let tasks = datasets[0].tasks.len() as u64;
        let ranges: Vec<String> = (0..n)
            .filter(|i| !seen.contains_key(i))
            .map(|i| {
                let r = ShardInfo { index: i, count: n }.task_range(tasks);
                format!("tasks {}..{}", r.start, r.end)
            })
            .collect();
        bail!(
            "the shard set is incomplete: missing shard {} ({}); {} of {n} shards given",
            missing.join(", "),
            ranges.join(", "),
            seen.len()
        );
    }
    Ok(())
}

/// Refuse a shard that does not validate ([`bricklay_schema::validate`]: every
/// file against `SHA256SUMS`, stray and missing files, statistics, videos),
/// naming its first problems.
pub(crate) fn verify_shard(shard: &Path, what: &str) -> Result<()> {
    let report = bricklay_schema::validate(shard);
    if report.is_valid() {
        return Ok(());
    }
    const SHOWN: usize = 5;
    let first: Vec<String> = report.problems.iter().take(SHOWN).map(|p| p.to_string()).collect();
    let more = report.problems.len().saturating_sub(SHOWN);
    bail!(
        "{}: does not validate, so it is not {what}: {}{}",
        shard.display(),
        first.join("; "),
        if more > 0 { format!("; and {more} more (`dataset-gen validate` lists them all)") } else { String::new() }
    )
}

/// Merge `shards` into `out` (which must not exist or be empty). The dataset is
/// written in a staging folder beside `out` and renamed to `out` when complete,
/// so a failed merge leaves no partial `out`.
pub fn merge(out: &Path, shards: &[PathBuf]) -> Result<WriteSummary> {
    if shards.is_empty() {
        bail!("merge needs at least one shard folder");
    }
    refuse_taken_output(out)?;
    // Verify before re-signing: a merge writes new checksums, so a damaged,
    // edited or incomplete shard must be refused here, not laundered.
    for shard in shards {
        verify_shard(shard, "merged (a merge re-signs the checksums)")?;
    }
    let datasets: Vec<Dataset> = shards.iter().map(Dataset::open).collect::<std::result::Result<_, _>>()?;
    check_complete(&datasets, shards)?;
    write_staged(out, "merge", |staging| write_merged(staging, &datasets, shards))
}

/// Refuse an output folder inside another dataset, not empty, or not a plain
/// folder name that can be renamed into place (a symlink, a file, a FIFO, `.`).
pub(crate) fn refuse_taken_output(out: &Path) -> Result<()> {
    if !out.file_name().is_some_and(|n| n != "." && n != "..") {
        bail!("{}: name a new folder (not `.` or `..`)", out.display());
    }
    if let Ok(meta) = std::fs::symlink_metadata(out) {
        if !meta.file_type().is_dir() {
            bail!(
                "{}: exists and is not a folder (a symlink, file or FIFO); choose a new output folder",
                out.display()
            );
        }
    }
    crate::generate::refuse_inside_another_dataset(out)?;
    if non_empty(out)? {
        bail!("{}: exists and is not empty; choose a new output folder or remove it", out.display());
    }
    Ok(())
}

/// Runs `write` into a locked staging folder beside `out` ([`staging_dir`]),
/// then renames it to `out`: a failed `what` leaves no partial `out`.
pub(crate) fn write_staged(
    out: &Path,
    what: &str,
    write: impl FnOnce(&Path) -> Result<WriteSummary>,
) -> Result<WriteSummary> {
    let staging = staging_dir(out);
    // A staging folder nobody holds is what a killed run left: start it over.
    let (lock, _) = RunLock::acquire(&staging)?;
    let clear = |dir: &Path| -> Result<()> {
        for entry in std::fs::read_dir(dir).with_context(|| format!("{}: cannot be read", dir.display()))? {
            let path = entry?.path();
            if path.file_name().is_some_and(|n| n == LOCK) {
                continue;
            }
            let removed = if path.is_dir() { std::fs::remove_dir_all(&path) } else { std::fs::remove_file(&path) };
            removed.with_context(|| format!("{}: cannot be removed", path.display()))?;
        }
        Ok(())
    };
    clear(&staging)?;
    match write(&staging) {
        Ok(summary) => {
            lock.release()?;
            let moved = (|| -> Result<()> {
                if out.exists() {
                    std::fs::remove_dir(out).with_context(|| format!("{}: cannot be replaced", out.display()))?;
                }
                std::fs::rename(&staging, out).with_context(|| {
                    format!("{}: the written dataset in {} cannot be moved there", out.display(), staging.display())
                })
            })();
            if moved.is_err() {
                std::fs::remove_dir_all(&staging).ok();
            }
            moved.map(|()| summary)
        }
        Err(e) => {
            drop(lock);
            std::fs::remove_dir_all(&staging).ok();
            Err(e.context(format!("{}: {what} failed; nothing was written there", out.display())))
        }
    }
}

/// Episode `row` of `ds` as the writer takes it again: its frames, its
/// videos as they are (not re-encoded) and its lossless depth.
pub(crate) fn refeed(ds: &Dataset, row: &bricklay_schema::EpisodeRow) -> Result<EpisodeInput> {
    let rows = ds.read_frames(row.episode_index)?;
    let depth_mm =
        if ds.has_depth_png16() {
            let k = &ds.meta.camera.intrinsics;
            let pngs = ds.read_depth_png16_bytes(row.episode_index)?;
            Some(DepthImages::from_pngs(k.width, k.height, pngs).map_err(|e| {
                anyhow::anyhow!("{}: episode {}: {DEPTH_MM}: {e}", ds.root().display(), row.episode_index)
            })?)
        } else {
            None
        };
    Ok(EpisodeInput {
        task_index: row.task_index,
        brick_index: row.brick_index,
        course: row.course,
        column: row.column,
        outcome: row.outcome,
        frames: rows.frames,
        rgb: video(ds, row.episode_index, RGB)?,
        depth: video(ds, row.episode_index, DEPTH)?,
        depth_mm,
    })
}

fn write_merged(staging: &Path, datasets: &[Dataset], shards: &[PathBuf]) -> Result<WriteSummary> {
    let first = &datasets[0];
    for (ds, path) in datasets.iter().zip(shards).skip(1) {
        for (field, here, there) in [
            ("dataset_version", &ds.meta.dataset_version, &first.meta.dataset_version),
            ("schema_version", &ds.meta.schema_version.to_string(), &first.meta.schema_version.to_string()),
        ] {
            if here != there {
                bail!(
                    "{}: meta/bricklay.json `{field}` is {here}, {} has {there}; shards of one run must match",
                    path.display(),
                    shards[0].display()
                );
            }
        }
        if ds.meta.config != first.meta.config || ds.meta.generator != first.meta.generator {
            let a = lock::RunIdentity {
                generator: format!("{} {}", first.meta.generator.name, first.meta.generator.version),
                shard: None,
                config: first.meta.config.clone(),
            };
            let b = lock::RunIdentity {
                generator: format!("{} {}", ds.meta.generator.name, ds.meta.generator.version),
                shard: None,
                config: ds.meta.config.clone(),
            };
            let diffs = lock::differences(&a, &b)
                .join("; ")
                .replace("(started)", "(first shard)")
                .replace("(now)", "(this one)");
            bail!(
                "{}: written with another config or generator than {}: {diffs}; shards of one run must match",
                path.display(),
                shards[0].display()
            );
        }
    }
    let config: GenerationConfig = serde_json::from_value(first.meta.config.clone()).with_context(|| {
        format!("{}: meta/bricklay.json has a config this version cannot read", shards[0].display())
    })?;
    let tasks = plan(&config);
    let mut writer = DatasetWriter::create(staging, spec(&config, &tasks))?;
    let mut failures: Vec<TrialFailure> = Vec::new();
    for ds in datasets {
        failures.extend(ds.meta.feasibility.failed_trials.iter().cloned());
    }
    for task in &tasks {
        let holders: Vec<&Dataset> =
            datasets.iter().filter(|d| d.episodes_of_task(task.task_index).next().is_some()).collect();
        if holders.len() > 1 {
            bail!("task {} has episodes in more than one shard", task.task_index);
        }
        let Some(ds) = holders.first() else {
            bail!("task {} has no episodes in any shard; a dataset needs every task", task.task_index);
        };
        for row in ds.episodes_of_task(task.task_index) {
            writer.add_episode(refeed(ds, row)?)?;
        }
    }
    let all: Vec<_> = tasks.iter().collect();
    let written = writer.episodes_written();
    writer.meta_mut().feasibility = feasibility(&config, &all, failures, written);
    Ok(writer.finish()?)
}
