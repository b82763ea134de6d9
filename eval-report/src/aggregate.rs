//! Results over several training seeds: `trainer aggregate` reads the
//! `eval.json` of N runs of one config (trained with different seeds,
//! evaluated alike) and reports, per policy and tolerance setting, the mean
//! over seeds, each seed's value and a 95 % Student's t interval over seeds
//! (the seeds are independent replicates; the tasks, shots and rollouts are
//! the same in every one), and the same for the paired differences.
//!
//! The reports must describe one experiment: same dataset, partition, loop
//! mode, shots, rollouts, tolerance settings, protocol and policies; anything
//! else is refused naming the file and both values. The output depends only on
//! the reports and their order: the same inputs give the same bytes.

use crate::markdown::text;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use serde::{Deserialize, Serialize};

use crate::interval::{t_interval, Interval};
use crate::report::{pct_interval, points_interval, EvalReport, LoopMode};
use bricklay_schema::files::write_atomic;

/// One seed's run in an aggregate.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AggregateRun {
    /// The `eval.json` as named on the command line (by `trainer seeds`: relative to its `--out`).
    pub report: String,
    /// The training seed of the evaluated checkpoint (its `checkpoint.seed`).
    pub seed: u64,
    /// The epoch of the evaluated checkpoint (its `checkpoint.epoch`).
    pub epoch: usize,
}

/// One value over seeds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct OverSeeds {
    /// The mean of `per_seed` (a fraction, or a difference of fractions).
    pub mean: f64,
    /// In the order of [`SeedAggregate::runs`].
    pub per_seed: Vec<f64>,
    /// 95 % t interval of the mean over seeds (none for one seed).
    pub interval_95: Option<Interval>,
}

impl OverSeeds {
    /// The mean of `per_seed` and its t interval, cut to `[low, high]` (a
    /// success rate cannot leave [0, 1], a difference of two [−1, 1]).
    fn of(per_seed: Vec<f64>, (low, high): (f64, f64)) -> Self {
        let interval_95 =
            t_interval(&per_seed).map(|i| Interval { low: i.low.clamp(low, high), high: i.high.clamp(low, high) });
        Self { mean: per_seed.iter().sum::<f64>() / per_seed.len() as f64, interval_95, per_seed }
    }
}

/// A policy's success at one setting over seeds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AggregateSetting {
    /// The tolerance setting's name (`strict`, `medium`, `relaxed`).
    pub tolerance: String,
    /// The policy's mean success over tasks at this setting (a fraction in
    /// [0, 1]), per seed and over seeds.
    pub success: OverSeeds,
}

/// One policy's success over seeds at every tolerance setting.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AggregatePolicy {
    /// The policy's name in the reports (`maml`, `meta-init`, `multitask-bc`,
    /// `bc-finetuned`, `expert`).
    pub name: String,
    /// One per tolerance setting, in the reports' order.
    pub settings: Vec<AggregateSetting>,
}

/// A paired difference over seeds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AggregatePaired {
    /// The policy whose success is the minuend (the report's first learnt policy).
    pub policy: String,
    /// The policy subtracted.
    pub versus: String,
    /// The tolerance setting's name.
    pub tolerance: String,
    /// `policy − versus` of the mean success over tasks (in [−1, 1]), per seed
    /// and over seeds.
    pub difference: OverSeeds,
}

/// Whole walls (wall mode) over seeds: the fractions of walls completed and of
/// bricks placed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AggregateWalls {
    /// The policy's name.
    pub policy: String,
    /// The tolerance setting's name.
    pub tolerance: String,
    /// The fraction of walls completed (all 15 bricks placed and standing).
    pub walls_completed: OverSeeds,
    /// The fraction of bricks placed, over all walls.
    pub bricks_placed: OverSeeds,
}

/// `aggregate.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SeedAggregate {
    /// Always `"bricklay-trainer seed aggregate"`.
    pub format: String,
    /// The version of this format (1).
    pub format_version: u32,
    /// The loop mode the reports were evaluated in.
    pub mode: LoopMode,
    /// The partition evaluated (`train`, `val` or `test`).
    pub split: String,
    /// Support trials per task the policies adapted on.
    pub shots: usize,
    /// Rollouts per task.
    pub rollouts: usize,
    /// Tasks evaluated (the same in every report).
    pub tasks: usize,
    /// The protocol the checkpoints were trained under
    /// (the trainer's `TrainConfig::protocol`).
    pub protocol: String,
    /// The content hash of the dataset evaluated on.
    pub dataset_content_hash: String,
    /// The reports' step budget ([`EvalReport::step_budget`]; absent when 1).
    #[serde(default = "crate::report::recorded_budget", skip_serializing_if = "crate::report::is_recorded_budget")]
    pub step_budget: f64,
    /// The reports' inner loop, when the evaluations set one ([`EvalReport::adaptation`]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub adaptation: Option<crate::report::Adaptation>,
    /// What `interval_95` means here ([`SEED_INTERVAL_METHOD`]).
    pub interval_method: String,
    /// The reports aggregated, one per seed, in the command line's order.
    pub runs: Vec<AggregateRun>,
    /// Each policy's success over seeds, in the reports' order.
    pub policies: Vec<AggregatePolicy>,
    /// The paired differences of the first report, over seeds.
    pub paired: Vec<AggregatePaired>,
    /// Wall mode only.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub walls: Vec<AggregateWalls>,
}

/// What `interval_95` means in an aggregate.
pub const SEED_INTERVAL_METHOD: &str = "95 % Student's t interval of the mean over training seeds \
     (mean ± t(0.975, n−1) · s / √n), cut to [0, 100] % for success rates";

fn read_report(path: &Path) -> Result<EvalReport> {
    let text = bricklay_schema::bounded::read_regular_text(path, MAX_EVAL_BYTES)?;
    serde_json::from_str(&text).with_context(|| format!("{}: not an eval.json of this trainer", path.display()))
}

/// A report's tolerance settings as one line (`strict 42.5/3.5, …`), for
/// comparing two reports and naming both in a refusal.
pub(crate) fn settings_text(r: &EvalReport) -> String {
    r.tolerances.iter().map(|t| format!("{} {}/{}", t.name, t.position_mm, t.yaw_deg)).collect::<Vec<_>>().join(", ")
}

/// Refuse `r` (read from `path`) unless it describes the same experiment as `first`.
fn check_same(first: &EvalReport, r: &EvalReport, first_path: &Path, path: &Path) -> Result<()> {
    let names = |r: &EvalReport| r.policies.iter().map(|p| p.name.clone()).collect::<Vec<_>>().join(", ");
    let tolerances = settings_text;
    let tasks = |r: &EvalReport| {
        r.policies.first().map(|p| p.tasks.iter().map(|t| t.task_index.to_string()).collect::<Vec<_>>().join(","))
    };
    let adaptation = |r: &EvalReport| r.adaptation.map_or("the run's own".to_string(), |a| a.to_string());
    let fields: [(&str, String, String); 17] = [
        ("format", first.format.clone(), r.format.clone()),
        ("format_version", first.format_version.to_string(), r.format_version.to_string()),
        ("mode", first.mode.as_str().into(), r.mode.as_str().into()),
        ("checkpoint.mode", format!("{:?}", first.checkpoint.mode), format!("{:?}", r.checkpoint.mode)),
        ("checkpoint.inner_steps", first.checkpoint.inner_steps.to_string(), r.checkpoint.inner_steps.to_string()),
        ("checkpoint.inner_lr", first.checkpoint.inner_lr.to_string(), r.checkpoint.inner_lr.to_string()),
        ("seed (the evaluation's)", first.seed.to_string(), r.seed.to_string()),
        ("split", first.split.to_string(), r.split.to_string()),
        ("shots", first.shots.to_string(), r.shots.to_string()),
        ("rollouts", first.rollouts.to_string(), r.rollouts.to_string()),
        ("tolerances", tolerances(first), tolerances(r)),
        ("step_budget", first.step_budget.to_string(), r.step_budget.to_string()),
        ("adaptation", adaptation(first), adaptation(r)),
        ("protocol", first.checkpoint.protocol.clone(), r.checkpoint.protocol.clone()),
        ("dataset_content_hash", first.dataset_content_hash.clone(), r.dataset_content_hash.clone()),
        ("policies", names(first), names(r)),
        ("tasks", tasks(first).unwrap_or_default(), tasks(r).unwrap_or_default()),
    ];
    for (field, a, b) in fields {
        if a != b {
            bail!(
                "{}: `{field}` is {b}, but {} has {a}: an aggregate is over seeds of one experiment",
                path.display(),
                first_path.display()
            );
        }
    }
    Ok(())
}

/// The largest `eval.json` read (a paper-preset wall evaluation is a few MB).
pub const MAX_EVAL_BYTES: u64 = 256 << 20;

/// The `format` and `format_version` of the `eval.json` files this reads.
const EVAL_FORMAT: (&str, u32) = ("bricklay-trainer eval", 1);

/// Refuse a report that is not one this trainer writes, or whose numbers do
/// not agree with themselves: success factors outside [0, 1], a task's
/// success that is not the fraction of its rollouts placed, a policy's mean
/// that is not the mean over its tasks, or no task at all.
fn check_consistent(r: &EvalReport, path: &Path) -> Result<()> {
    let at = path.display();
    if (r.format.as_str(), r.format_version) != EVAL_FORMAT {
        bail!(
            "{at}: `format` {:?} version {} (allowed: {:?} version {})",
            r.format,
            r.format_version,
            EVAL_FORMAT.0,
            EVAL_FORMAT.1
        );
    }
    if !(1.0..=4.0).contains(&r.step_budget) {
        bail!("{at}: `step_budget` {:?} (allowed: 1 ..= 4)", r.step_budget);
    }
    let close = |a: f64, b: f64| (a - b).abs() <= 1e-9;
    for p in &r.policies {
        if p.tasks.is_empty() {
            bail!("{at}: policy {} has no task (allowed: at least one)", p.name);
        }
        if p.settings.len() != r.tolerances.len() {
            bail!("{at}: policy {} has {} settings for {} tolerances", p.name, p.settings.len(), r.tolerances.len());
        }
        for (s, x) in p.settings.iter().enumerate() {
            let mean = p.tasks.iter().map(|t| t.success.get(s).copied().unwrap_or(f64::NAN)).sum::<f64>()
                / p.tasks.len() as f64;
            if let Some(i) = &x.interval_95 {
                if !(i.low <= i.high && (0.0..=1.0).contains(&i.low) && (0.0..=1.0).contains(&i.high)) {
                    bail!(
                        "{at}: policy {} at {}: `interval_95` [{}, {}] (allowed: low <= high, both in [0, 1])",
                        p.name,
                        x.tolerance,
                        i.low,
                        i.high
                    );
                }
            }
            if !(0.0..=1.0).contains(&x.mean_success) || !close(mean, x.mean_success) {
                bail!(
                    "{at}: policy {} at {}: `mean_success` {} (allowed: in [0, 1], the mean of its tasks' success, {mean})",
                    p.name,
                    x.tolerance,
                    x.mean_success
                );
            }
        }
        for t in &p.tasks {
            for (s, &v) in t.success.iter().enumerate() {
                let placed = t.rollouts.iter().filter(|o| o.settings.get(s).is_some_and(|x| x.success)).count();
                let fraction = placed as f64 / t.rollouts.len().max(1) as f64;
                if !(0.0..=1.0).contains(&v) || !close(v, fraction) {
                    bail!(
                        "{at}: policy {} task {}: `success[{s}]` {v} (allowed: the fraction of its rollouts placed, \
                         {placed} of {} = {fraction})",
                        p.name,
                        t.task_index,
                        t.rollouts.len()
                    );
                }
            }
        }
    }
    Ok(())
}

/// Aggregate the reports at `paths` (in that order): seeds of one experiment,
/// each once (same dataset, protocol, config but the training seed, evaluation
/// seed, mode and format; every report consistent in itself).
pub fn aggregate(paths: &[PathBuf]) -> Result<SeedAggregate> {
    let Some(first_path) = paths.first() else { bail!("aggregate: give at least one eval.json") };
    let reports = paths.iter().map(|p| read_report(p)).collect::<Result<Vec<_>>>()?;
    for (r, p) in reports.iter().zip(paths) {
        check_consistent(r, p)?;
    }
    let first = &reports[0];
    for (r, p) in reports.iter().zip(paths).skip(1) {
        check_same(first, r, first_path, p)?;
    }
    for i in 1..reports.len() {
        if let Some(j) = (0..i).find(|&j| reports[j].checkpoint.seed == reports[i].checkpoint.seed) {
            bail!(
                "{}: training seed {} again (as {}): an aggregate is over different seeds of one experiment",
                paths[i].display(),
                reports[i].checkpoint.seed,
                paths[j].display()
            );
        }
    }
    let policies = aggregate_policies(&reports);
    let paired = aggregate_paired(&reports, paths)?;
    let walls = aggregate_walls(&reports, paths)?;
    Ok(SeedAggregate {
        format: "bricklay-trainer seed aggregate".into(),
        format_version: 1,
        mode: first.mode,
        split: first.split.to_string(),
        shots: first.shots,
        rollouts: first.rollouts,
        tasks: first.policies.first().map_or(0, |p| p.tasks.len()),
        protocol: first.checkpoint.protocol.clone(),
        dataset_content_hash: first.dataset_content_hash.clone(),
        step_budget: first.step_budget,
        adaptation: first.adaptation,
        interval_method: SEED_INTERVAL_METHOD.into(),
        runs: reports
            .iter()
            .zip(paths)
            .map(|(r, p)| AggregateRun {
                report: p.display().to_string(),
                seed: r.checkpoint.seed,
                epoch: r.checkpoint.epoch,
            })
            .collect(),
        policies,
        paired,
        walls,
    })
}

/// Each policy's success per setting over the seeds.
fn aggregate_policies(reports: &[EvalReport]) -> Vec<AggregatePolicy> {
    let first = &reports[0];
    first
        .policies
        .iter()
        .enumerate()
        .map(|(i, p)| AggregatePolicy {
            name: p.name.clone(),
            settings: p
                .settings
                .iter()
                .enumerate()
                .map(|(s, x)| AggregateSetting {
                    tolerance: x.tolerance.clone(),
                    success: OverSeeds::of(
                        reports.iter().map(|r| r.policies[i].settings[s].mean_success).collect(),
                        (0.0, 1.0),
                    ),
                })
                .collect(),
        })
        .collect()
}

/// Each paired difference over the seeds; every report must have it.
fn aggregate_paired(reports: &[EvalReport], paths: &[PathBuf]) -> Result<Vec<AggregatePaired>> {
    let first = &reports[0];
    first
        .paired
        .iter()
        .map(|d| {
            let per_seed = reports
                .iter()
                .zip(paths)
                .map(|(r, p)| {
                    r.paired
                        .iter()
                        .find(|x| x.policy == d.policy && x.versus == d.versus && x.tolerance == d.tolerance)
                        .map(|x| x.mean_difference)
                        .with_context(|| {
                            format!(
                                "{}: no paired difference {} − {} at {}",
                                p.display(),
                                d.policy,
                                d.versus,
                                d.tolerance
                            )
                        })
                })
                .collect::<Result<Vec<_>>>()?;
            Ok(AggregatePaired {
                policy: d.policy.clone(),
                versus: d.versus.clone(),
                tolerance: d.tolerance.clone(),
                difference: OverSeeds::of(per_seed, (-1.0, 1.0)),
            })
        })
        .collect::<Result<Vec<_>>>()
}

/// Whole-wall results over the seeds: walls completed and bricks placed, per
/// policy and setting; every report must have them.
fn aggregate_walls(reports: &[EvalReport], paths: &[PathBuf]) -> Result<Vec<AggregateWalls>> {
    let first = &reports[0];
    let mut walls = Vec::new();
    for (i, p) in first.policies.iter().enumerate() {
        let Some(w) = &p.wall else { continue };
        for (s, x) in w.settings.iter().enumerate() {
            let of = |f: &dyn Fn(&crate::report::WallSettingScore) -> f64| -> Result<OverSeeds> {
                let per_seed = reports
                    .iter()
                    .zip(paths)
                    .map(|(r, path)| {
                        r.policies[i].wall.as_ref().and_then(|w| w.settings.get(s)).map(f).with_context(|| {
                            format!("{}: no whole-wall result of {} at {}", path.display(), p.name, x.tolerance)
                        })
                    })
                    .collect::<Result<Vec<_>>>()?;
                Ok(OverSeeds::of(per_seed, (0.0, 1.0)))
            };
            walls.push(AggregateWalls {
                policy: p.name.clone(),
                tolerance: x.tolerance.clone(),
                walls_completed: of(&|w| w.walls_completed as f64 / w.walls.max(1) as f64)?,
                bricks_placed: of(&|w| w.bricks_placed as f64 / w.bricks.max(1) as f64)?,
            });
        }
    }
    Ok(walls)
}

/// `aggregate.md`.
pub fn markdown(a: &SeedAggregate) -> String {
    let seeds: Vec<String> = a.runs.iter().map(|r| r.seed.to_string()).collect();
    let mut s = format!(
        "# {} seeds: {} on the {} partition\n\n\
         Training seeds {} (checkpoint epochs {}); {} tasks, {} shots, {} rollouts per task; {}; dataset content \
         hash {}.\n\nMean over seeds [{}]; per seed in the order {}.\n\n",
        a.runs.len(),
        a.mode.as_str(),
        a.split,
        seeds.join(", "),
        a.runs.iter().map(|r| r.epoch.to_string()).collect::<Vec<_>>().join(", "),
        a.tasks,
        a.shots,
        a.rollouts,
        text(&a.protocol),
        text(&a.dataset_content_hash.chars().take(16).collect::<String>()),
        a.interval_method,
        seeds.join(", "),
    );
    if !crate::report::is_recorded_budget(&a.step_budget) {
        s += &format!("Step budget: {} × each recorded trial's steps.\n\n", a.step_budget);
    }
    if let Some(x) = a.adaptation {
        s += &format!("Adaptation: {x}, not the runs' own inner loop.\n\n");
    }
    let tolerances: Vec<&str> =
        a.policies.first().map(|p| p.settings.iter().map(|x| x.tolerance.as_str()).collect()).unwrap_or_default();
    let names: Vec<String> = tolerances.iter().map(|t| text(t)).collect();
    s += &success_table(a, &names);
    s += &paired_table(a, &tolerances, &names);
    s += &walls_table(a);
    s
}

/// Per-seed values, `/`-separated: success in percent, or differences in points.
fn per_seed(v: &[f64], points: bool) -> String {
    v.iter()
        .map(|&x| if points { crate::report::points(x) } else { format!("{:.1}", 100.0 * x) })
        .collect::<Vec<_>>()
        .join(" / ")
}

/// `## Success`: each policy at each setting.
fn success_table(a: &SeedAggregate, names: &[String]) -> String {
    let mut s = String::new();
    s += &format!("## Success\n\n| policy | {} |\n|---|{}\n", names.join(" | "), "---|".repeat(names.len()));
    for p in &a.policies {
        let v: Vec<String> = p
            .settings
            .iter()
            .map(|x| {
                format!(
                    "{} ({})",
                    pct_interval(x.success.mean, &x.success.interval_95),
                    per_seed(&x.success.per_seed, false)
                )
            })
            .collect();
        s += &format!("| {} | {} |\n", text(&p.name), v.join(" | "));
    }
    s
}

/// `## Paired differences`, if any.
fn paired_table(a: &SeedAggregate, tolerances: &[&str], names: &[String]) -> String {
    let mut s = String::new();
    if !a.paired.is_empty() {
        s += &format!(
            "\n## Paired differences (points)\n\n| difference | {} |\n|---|{}\n",
            names.join(" | "),
            "---|".repeat(names.len())
        );
        let mut pairs: Vec<(&str, &str)> = Vec::new();
        for d in &a.paired {
            if !pairs.contains(&(d.policy.as_str(), d.versus.as_str())) {
                pairs.push((&d.policy, &d.versus));
            }
        }
        for (x, y) in pairs {
            let v: Vec<String> = tolerances
                .iter()
                .map(|t| {
                    a.paired.iter().find(|d| d.policy == x && d.versus == y && d.tolerance == *t).map_or(
                        "–".into(),
                        |d| {
                            format!(
                                "{} ({})",
                                points_interval(d.difference.mean, &d.difference.interval_95),
                                per_seed(&d.difference.per_seed, true)
                            )
                        },
                    )
                })
                .collect();
            s += &format!("| {} − {} | {} |\n", text(x), text(y), v.join(" | "));
        }
    }
    s
}

/// `## Whole walls`, if any.
fn walls_table(a: &SeedAggregate) -> String {
    let mut s = String::new();
    if !a.walls.is_empty() {
        s += "\n## Whole walls\n\n| policy | setting | walls completed | bricks placed |\n|---|---|---|---|\n";
        for w in &a.walls {
            let cell =
                |o: &OverSeeds| format!("{} ({})", pct_interval(o.mean, &o.interval_95), per_seed(&o.per_seed, false));
            s += &format!(
                "| {} | {} | {} | {} |\n",
                text(&w.policy),
                text(&w.tolerance),
                cell(&w.walls_completed),
                cell(&w.bricks_placed)
            );
        }
    }
    s
}

/// Aggregate `paths` and write `out/aggregate.json` and `out/aggregate.md`.
pub fn write_aggregate(paths: &[PathBuf], out: &Path) -> Result<SeedAggregate> {
    write_aggregate_within(paths, out, None)
}

/// [`write_aggregate`], each run's `report` named relative to `base` when it
/// lies under it (so that the file does not depend on where `base` is).
pub fn write_aggregate_within(paths: &[PathBuf], out: &Path, base: Option<&Path>) -> Result<SeedAggregate> {
    bricklay_schema::files::refuse_inside_dataset(out, "the aggregate (--out)")?;
    if let Ok(m) = std::fs::symlink_metadata(out) {
        if !std::fs::metadata(out).is_ok_and(|m| m.is_dir()) {
            let what = if m.file_type().is_symlink() { "a symbolic link to no folder" } else { "not a folder" };
            bail!("--out {}: is {what} (allowed: a folder, new or existing)", out.display());
        }
    }
    let mut a = aggregate(paths)?;
    if let Some(base) = base {
        for run in &mut a.runs {
            if let Ok(rel) = Path::new(&run.report).strip_prefix(base) {
                run.report = rel.display().to_string();
            }
        }
    }
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    write_atomic(&out.join("aggregate.json"), (serde_json::to_string_pretty(&a)? + "\n").as_bytes())?;
    write_atomic(&out.join("aggregate.md"), markdown(&a).as_bytes())?;
    Ok(a)
}
