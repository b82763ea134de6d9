//! `merge`: join the shards of a sharded run into exactly the dataset a single run
//! writes (same `SHA256SUMS`). Each shard is itself a valid dataset holding the
//! episodes of its tasks; the merge re-feeds every episode, in task order, to the
//! writer with the full spec.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use bricklay_schema::depth_image::DepthImages;
use bricklay_schema::features::{DEPTH, DEPTH_MM, RGB};
use bricklay_schema::meta::TrialFailure;
use bricklay_schema::stats::ImageHistogram;
use bricklay_schema::video::{decode, EncodedVideo};
use bricklay_schema::{paths, Dataset, DatasetWriter, EpisodeInput, WriteSummary};

use crate::config::GenerationConfig;
use crate::generate::{feasibility, plan, spec};

fn video(ds: &Dataset, episode: u64, key: &str) -> Result<EncodedVideo> {
    let row = ds.episode(episode)?;
    let path = ds.root().join(paths::video_file(key, row.video_file));
    let bytes = std::fs::read(&path).with_context(|| format!("{}: cannot be read", path.display()))?;
    let decoded = decode(&bytes).map_err(|e| anyhow::anyhow!("{}: not a readable GIF: {e}", path.display()))?;
    let mut histogram = ImageHistogram::default();
    for f in &decoded.frames {
        for p in f.chunks_exact(3) {
            histogram.add_rgb([p[0], p[1], p[2]]);
        }
    }
    Ok(EncodedVideo { bytes, frames: decoded.frames.len(), histogram })
}

/// Merge `shards` into `out` (which must not exist or be empty).
pub fn merge(out: &Path, shards: &[PathBuf]) -> Result<WriteSummary> {
    if shards.is_empty() {
        bail!("merge needs at least one shard folder");
    }
    crate::generate::prepare_out(out, false, false)?;
    let datasets: Vec<Dataset> = shards.iter().map(Dataset::open).collect::<std::result::Result<_, _>>()?;
    let first = &datasets[0];
    for (ds, path) in datasets.iter().zip(shards).skip(1) {
        if ds.meta.config != first.meta.config || ds.meta.generator != first.meta.generator {
            bail!(
                "{}: written with another config or generator than {}; shards of one run must match",
                path.display(),
                shards[0].display()
            );
        }
    }
    let config: GenerationConfig = serde_json::from_value(first.meta.config.clone()).with_context(|| {
        format!("{}: meta/bricklay.json has a config this version cannot read", shards[0].display())
    })?;
    let tasks = plan(&config);
    let mut writer = DatasetWriter::create(out, spec(&config, &tasks))?;
    let mut failures: Vec<TrialFailure> = Vec::new();
    for ds in &datasets {
        failures.extend(ds.meta.feasibility.failed_trials.iter().cloned());
    }
    for task in &tasks {
        let holders: Vec<&Dataset> =
            datasets.iter().filter(|d| d.episodes_of_task(task.task_index).next().is_some()).collect();
        if holders.len() > 1 {
            bail!("task {} has episodes in more than one shard", task.task_index);
        }
        let Some(ds) = holders.first() else { continue };
        for row in ds.episodes_of_task(task.task_index) {
            let rows = ds.read_frames(row.episode_index)?;
            let depth_mm = if ds.has_depth_png16() {
                let k = &ds.meta.camera.intrinsics;
                let pngs = ds.read_depth_png16_bytes(row.episode_index)?;
                Some(DepthImages::from_pngs(k.width, k.height, pngs).map_err(|e| {
                    anyhow::anyhow!("{}: episode {}: {DEPTH_MM}: {e}", ds.root().display(), row.episode_index)
                })?)
            } else {
                None
            };
            writer.add_episode(EpisodeInput {
                task_index: row.task_index,
                brick_index: row.brick_index,
                course: row.course,
                column: row.column,
                outcome: row.outcome,
                frames: rows.frames,
                rgb: video(ds, row.episode_index, RGB)?,
                depth: video(ds, row.episode_index, DEPTH)?,
                depth_mm,
            })?;
        }
    }
    let all: Vec<_> = tasks.iter().collect();
    let written = writer.episodes_written();
    writer.meta_mut().feasibility = feasibility(&config, &all, failures, written);
    Ok(writer.finish()?)
}
