//! The main job's report (`trainer report WORK`): what was trained, each step's
//! wall time, the dataset summary and figures, the loss curves, both
//! evaluations with their figures and the frame strips, as `WORK/report.md`
//! and the same as one self-contained page, `WORK/report.html` ([`crate::html`]).
//!
//! It reads the work folder `scripts/pipeline.sh` lays out:
//!
//! | file | what | needed |
//! |---|---|---|
//! | `dataset/meta/bricklay.json` | the dataset's name and seed | yes |
//! | `train-config.toml` | the training config | yes |
//! | `train/metrics.csv`, `train/loss.png` | the MAML run | yes |
//! | `train/eval.json`, `train/eval.md` | the open-loop evaluation | yes |
//! | `train/closed-loop/eval.md`, `frames.md` | the closed-loop evaluation and its strips | if there |
//! | `baseline/metrics.csv`, `baseline/loss.png` | the multi-task BC run | if there |
//! | `step-times.tsv` | `step<TAB>seconds` per line, the pipeline's timings | if there |
//! | `dataset-stats.txt`, `dataset-figures/` | `dataset-gen stats` and its figures | if there |
//!
//! Text from these files goes into the markdown as the files hold it (the
//! evaluations' markdown escapes its own text from data); the page renders
//! raw HTML as text whatever the markdown holds.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use bricklay_schema::bounded;

use crate::report::EvalReport;

/// The largest text file the report reads.
const MAX_TEXT_BYTES: u64 = 16 << 20;

/// A text file of the work folder, if it is there.
fn optional(work: &Path, rel: &str) -> Result<Option<String>> {
    let path = work.join(rel);
    if !path.exists() {
        return Ok(None);
    }
    Ok(Some(bounded::read_regular_text(&path, MAX_TEXT_BYTES)?))
}

/// A text file the report needs.
fn needed(work: &Path, rel: &str) -> Result<String> {
    optional(work, rel)?.with_context(|| {
        format!("{}: missing (a pipeline work folder holds it: scripts/pipeline.sh)", work.join(rel).display())
    })
}

/// The last line of a metrics CSV that is not empty.
fn last_line(text: &str) -> &str {
    text.lines().rev().find(|l| !l.trim().is_empty()).unwrap_or("")
}

/// The report's markdown for the work folder `work` (module docs), on a
/// machine with `cores` cores.
pub fn markdown(work: &Path, cores: usize) -> Result<String> {
    let meta: serde_json::Value = serde_json::from_str(&needed(work, "dataset/meta/bricklay.json")?)
        .with_context(|| format!("{}: not JSON", work.join("dataset/meta/bricklay.json").display()))?;
    let name = meta.pointer("/config/name").and_then(|v| v.as_str()).unwrap_or("?");
    let seed = meta.get("seed").and_then(|v| v.as_u64()).map_or("?".into(), |s| s.to_string());
    let config = needed(work, "train-config.toml")?;
    let metrics = needed(work, "train/metrics.csv")?;
    let epochs = last_line(&metrics).split(',').next().unwrap_or("?").to_string();
    let open: EvalReport = serde_json::from_str(&needed(work, "train/eval.json")?)
        .with_context(|| format!("{}: not an eval.json", work.join("train/eval.json").display()))?;
    let mut s = String::new();
    let escape = crate::markdown::text;
    writeln!(s, "# bricklay pipeline report (dataset {}, seed {seed})\n", escape(name))?;
    writeln!(
        s,
        "MAML ({}-shot, behaviour cloning in the inner loop) and the multi-task BC baseline, each trained\n\
         {epochs} epochs on the train walls of `{}`, then evaluated on its held-out test walls:\n\
         {} rollouts per wall after adapting on {} shots, open loop (recorded images) and closed loop\n\
         (the simulator renders, collision-checks and settles what the policy does). Training config\n\
         (`train-config.toml`; every other key is Table 1's default, the baseline adds `mode = \"multitask-bc\"`):\n",
        open.shots,
        escape(name),
        open.rollouts,
        open.shots
    )?;
    let kept: Vec<&str> = config.lines().filter(|l| !l.starts_with('#') && !l.is_empty()).collect();
    writeln!(s, "```toml\n{}\n```\n", kept.join("\n"))?;
    if let Some(times) = optional(work, "step-times.tsv")? {
        writeln!(s, "On {cores} cores:\n\n| step | wall time |\n|---|---|")?;
        for line in times.lines().filter(|l| !l.trim().is_empty()) {
            let (step, seconds) = line.split_once('\t').with_context(|| {
                format!("{}: `{line}` is not `step<TAB>seconds`", work.join("step-times.tsv").display())
            })?;
            let seconds: f64 = seconds.trim().parse().with_context(|| {
                format!("{}: `{seconds}` is not a number of seconds", work.join("step-times.tsv").display())
            })?;
            writeln!(s, "| {} | {seconds:.1} s |", escape(step))?;
        }
        s.push('\n');
    }
    dataset_section(work, &mut s)?;
    training_section(work, &metrics, &mut s)?;
    for (rel, eval) in [
        ("train", Some(needed(work, "train/eval.md")?)),
        ("train/closed-loop", optional(work, "train/closed-loop/eval.md")?),
    ] {
        let Some(eval) = eval else { continue };
        for line in eval.lines().filter(|l| !l.starts_with("Plots: ") && !l.starts_with("Frames: ")) {
            let line = if line.starts_with('#') { format!("#{line}") } else { line.to_string() };
            writeln!(s, "{line}")?;
        }
        writeln!(s, "\n![success per test wall]({rel}/eval-success.png)\n")?;
        writeln!(s, "![closest-approach errors]({rel}/eval-errors.png)\n")?;
    }
    if let Some(frames) = optional(work, "train/closed-loop/frames.md")? {
        for line in frames.lines() {
            let line = if line.starts_with('#') { format!("#{line}") } else { line.to_string() };
            writeln!(s, "{}", line.replace("](frames-", "](train/closed-loop/frames-"))?;
        }
    }
    Ok(s)
}

/// `## Dataset`: the statistics and figures, where the folder has them.
fn dataset_section(work: &Path, s: &mut String) -> Result<()> {
    writeln!(s, "## Dataset\n")?;
    if let Some(stats) = optional(work, "dataset-stats.txt")? {
        writeln!(s, "```\n{}\n```\n", stats.trim_end())?;
    }
    for (alt, rel) in [
        ("design space", "dataset-figures/design-space.png"),
        ("episode lengths", "dataset-figures/episode-lengths.png"),
    ] {
        if work.join(rel).is_file() {
            writeln!(s, "![{alt}]({rel})\n")?;
        }
    }
    Ok(())
}

/// `## Training`: the last epoch of each run and its loss curves.
fn training_section(work: &Path, metrics: &str, s: &mut String) -> Result<()> {
    let baseline = optional(work, "baseline/metrics.csv")?;
    writeln!(s, "## Training\n")?;
    match &baseline {
        Some(_) => writeln!(s, "Last epoch of `train/metrics.csv` (MAML) and `baseline/metrics.csv` (BC):\n")?,
        None => writeln!(s, "Last epoch of `train/metrics.csv` (MAML):\n")?,
    }
    writeln!(s, "```\n{}\n{}", metrics.lines().next().unwrap_or(""), last_line(metrics))?;
    if let Some(b) = &baseline {
        writeln!(s, "{}", last_line(b))?;
    }
    writeln!(s, "```\n\n![MAML losses](train/loss.png)\n")?;
    if baseline.is_some() {
        writeln!(s, "![BC losses](baseline/loss.png)\n")?;
    }
    Ok(())
}

/// Write `WORK/report.md` and `WORK/report.html` (module docs); returns both paths.
pub fn write(work: &Path, cores: usize) -> Result<(PathBuf, PathBuf)> {
    if !work.is_dir() {
        bail!("{}: not a folder (the pipeline's work folder: scripts/pipeline.sh WORK)", work.display());
    }
    let md = work.join("report.md");
    let html = work.join("report.html");
    bricklay_schema::files::refuse_non_regular(&md)?;
    bricklay_schema::files::write_atomic(&md, markdown(work, cores)?.as_bytes())?;
    crate::html::write_page(&md, &html, None)?;
    Ok((md, html))
}
