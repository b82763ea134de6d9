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
//! evaluations' markdown escapes its own text from data) or, where it is shown
//! verbatim (the config, the statistics, the metrics rows), in a code block
//! whose fence is longer than any run of backticks in it; names and step
//! labels are escaped; the page renders raw HTML as text whatever the markdown
//! holds. Every file read must lie in the work folder once links are resolved
//! (as the page's images must), and nothing is written until both the markdown
//! and the page are made.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use bricklay_schema::bounded;

use crate::report::EvalReport;

/// The largest text file the report reads.
const MAX_TEXT_BYTES: u64 = 16 << 20;

/// A text file of the work folder, if it is there; one that resolves outside
/// the folder (through a link) is refused.
fn optional(work: &Path, rel: &str) -> Result<Option<String>> {
    let path = work.join(rel);
    if std::fs::symlink_metadata(&path).is_err() {
        return Ok(None);
    }
    let (inside, folder) = (path.canonicalize(), work.canonicalize());
    match (inside, folder) {
        (Ok(p), Ok(w)) if p.starts_with(&w) => {}
        _ => bail!(
            "{}: resolves outside the work folder {} (a report reads only its own files)",
            path.display(),
            work.display()
        ),
    }
    Ok(Some(bounded::read_regular_text(&path, MAX_TEXT_BYTES)?))
}

/// `text` as a fenced code block (language `lang`) that nothing in it can close.
fn fenced(lang: &str, text: &str) -> String {
    let longest = text.split(|c| c != '`').map(str::len).max().unwrap_or(0);
    let fence = "`".repeat(longest.max(2) + 1);
    format!("{fence}{lang}\n{}\n{fence}\n", text.trim_end_matches('\n'))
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
    let (name, seed) = dataset_facts(work)?;
    let config = needed(work, "train-config.toml")?;
    let metrics = needed(work, "train/metrics.csv")?;
    let epochs = last_epoch(work, "train/metrics.csv", &metrics)?;
    let open: EvalReport = serde_json::from_str(&needed(work, "train/eval.json")?)
        .with_context(|| format!("{}: not an eval.json", work.join("train/eval.json").display()))?;
    let mut s = String::new();
    let escape = crate::markdown::text;
    writeln!(s, "# bricklay pipeline report (dataset {}, seed {seed})\n", escape(&name))?;
    writeln!(
        s,
        "MAML ({}-shot, behaviour cloning in the inner loop) and the multi-task BC baseline, each trained\n\
         {epochs} epochs on the train walls of {}, then evaluated on its held-out test walls:\n\
         {} rollouts per wall after adapting on {} shots, open loop (recorded images) and closed loop\n\
         (the simulator renders, collision-checks and settles what the policy does). Training config\n\
         (`train-config.toml`; every other key is Table 1's default, the baseline adds `mode = \"multitask-bc\"`):\n",
        open.shots,
        escape(&name),
        open.rollouts,
        open.shots
    )?;
    let kept: Vec<&str> = config.lines().filter(|l| !l.starts_with('#') && !l.is_empty()).collect();
    writeln!(s, "{}", fenced("toml", &kept.join("\n")))?;
    if let Some(times) = optional(work, "step-times.tsv")? {
        writeln!(s, "On {cores} cores:\n\n| step | wall time |\n|---|---|")?;
        for (step, seconds) in step_times(work, &times)? {
            writeln!(s, "| {} | {seconds:.1} s |", escape(&step))?;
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

/// The dataset's name and seed, from `dataset/meta/bricklay.json`.
fn dataset_facts(work: &Path) -> Result<(String, u64)> {
    let path = work.join("dataset/meta/bricklay.json");
    let meta: serde_json::Value = serde_json::from_str(&needed(work, "dataset/meta/bricklay.json")?)
        .with_context(|| format!("{}: not JSON", path.display()))?;
    let name = meta.pointer("/config/name").and_then(|v| v.as_str());
    let seed = meta.get("seed").and_then(|v| v.as_u64());
    match (name, seed) {
        (Some(name), Some(seed)) => Ok((name.to_string(), seed)),
        (None, _) => bail!("{}: `config.name` is not a string (the dataset's name)", path.display()),
        (_, None) => bail!("{}: `seed` is not a whole number ≥ 0", path.display()),
    }
}

/// The epoch of the last row of a `metrics.csv` (`rel` in `work`).
fn last_epoch(work: &Path, rel: &str, metrics: &str) -> Result<u64> {
    let rows = metrics.lines().skip(1).filter(|l| !l.trim().is_empty()).count();
    let field = last_line(metrics).split(',').next().unwrap_or("");
    match field.trim().parse::<u64>() {
        Ok(epoch) if rows > 0 => Ok(epoch),
        _ => bail!(
            "{}: its last row does not start with an epoch number (found `{field}`; {rows} rows after the header)",
            work.join(rel).display()
        ),
    }
}

/// The lines of `step-times.tsv`: a step's name and its seconds (finite, ≥ 0).
fn step_times(work: &Path, times: &str) -> Result<Vec<(String, f64)>> {
    let path = work.join("step-times.tsv");
    let mut out = Vec::new();
    for (i, line) in times.lines().enumerate().filter(|(_, l)| !l.trim().is_empty()) {
        let at = || format!("{} line {}", path.display(), i + 1);
        let (step, seconds) =
            line.split_once('\t').with_context(|| format!("{}: `{line}` is not `step<TAB>seconds`", at()))?;
        let seconds: f64 =
            seconds.trim().parse().ok().filter(|s: &f64| s.is_finite() && *s >= 0.0).with_context(|| {
                format!("{}: `{}` is not a number of seconds (allowed: finite, at least 0)", at(), seconds.trim())
            })?;
        if step.trim().is_empty() {
            bail!("{}: the step has no name", at());
        }
        out.push((step.trim().to_string(), seconds));
    }
    Ok(out)
}

/// `## Dataset`: the statistics and figures, where the folder has them.
fn dataset_section(work: &Path, s: &mut String) -> Result<()> {
    writeln!(s, "## Dataset\n")?;
    if let Some(stats) = optional(work, "dataset-stats.txt")? {
        writeln!(s, "{}", fenced("", &stats))?;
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
    let mut rows = vec![metrics.lines().next().unwrap_or(""), last_line(metrics)];
    if let Some(b) = &baseline {
        rows.push(last_line(b));
    }
    writeln!(s, "{}\n![MAML losses](train/loss.png)\n", fenced("", &rows.join("\n")))?;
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
    for out in [&md, &html] {
        bricklay_schema::files::refuse_non_regular(out)?;
    }
    // Both made before either is written: a failure leaves the old pair as it was.
    let text = markdown(work, cores)?;
    let (name, seed) = dataset_facts(work)?;
    let page = crate::html::render(&text, work, &format!("bricklay pipeline report (dataset {name}, seed {seed})"))
        .with_context(|| format!("{} (the report of {})", md.display(), work.display()))?;
    bricklay_schema::files::write_atomic(&md, text.as_bytes())?;
    bricklay_schema::files::write_atomic(&html, page.as_bytes())?;
    Ok((md, html))
}
