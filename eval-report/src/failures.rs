//! Where an evaluation's rollouts end, brick by brick: one policy's endings
//! at one setting per design class and course (row of the wall, 0 at the
//! bottom), with how close the rollouts that failed at the grasp (never closed,
//! or closed without the brick between the fingers) came to the pick — the
//! table a failure analysis starts from (`trainer failures`).
//!
//! The course of a rollout comes from its dataset (the episode's brick), so
//! the caller passes the map from `episode_index` to course.

use std::collections::BTreeMap;
use std::fmt::Write as _;

use anyhow::{bail, Result};
use bricklay_schema::outcome::{Ending, PoseError};
use serde::Serialize;

use crate::markdown::text;
use crate::report::{EvalReport, LoopMode};

/// One policy's endings at one setting, per design class and course.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FailureTable {
    /// The policy (as in `eval.json`).
    pub policy: String,
    /// The setting (tolerance name).
    pub setting: String,
    /// The evaluation's loop mode.
    pub mode: String,
    /// One row per (design class, course) that has rollouts, classes in name
    /// order, then one row per course over all classes (`design_class` "all").
    pub rows: Vec<FailureRow>,
}

/// The rollouts of one design class (or "all") and one course.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FailureRow {
    /// The design class, or "all".
    pub design_class: String,
    /// The course (row of the wall), 0 at the bottom.
    pub course: u32,
    /// Rollouts of the row.
    pub rollouts: usize,
    /// How many ended each way (`eval.json`'s names; only endings that occur).
    pub endings: BTreeMap<String, usize>,
    /// Of the rollouts that failed at the grasp (`not-grasped`,
    /// `missed-grasp`), the median of their closest approach to the pick
    /// before the grasp (mm), if any.
    pub grasp_failure_median_mm: Option<f64>,
    /// The same approaches split: the median height above the pick (mm) and
    /// the median horizontal offset (mm, `√(distance² − height²)`).
    pub grasp_failure_median_height_mm: Option<f64>,
    /// See `grasp_failure_median_height_mm`.
    pub grasp_failure_median_horizontal_mm: Option<f64>,
}

/// The endings of `policy` at `setting` in `report`, per design class and
/// course; `brick_of` maps a rollout's `episode_index` to its `(task_index,
/// course)` in the dataset (a rollout it does not know, or of another task, is
/// an error naming it). In wall mode the bricks laid by the replay of the
/// shots are left out: the table counts the policy's own bricks.
pub fn by_course(
    report: &EvalReport,
    policy: &str,
    setting: &str,
    brick_of: impl Fn(u64) -> Option<(u64, u32)>,
) -> Result<FailureTable> {
    if (report.format.as_str(), report.format_version) != ("bricklay-trainer eval", 1) {
        bail!(
            "format `{}` version {}: not an evaluation this build reads (allowed: `bricklay-trainer eval` version 1)",
            report.format,
            report.format_version
        );
    }
    if let Some(twice) =
        report.policies.iter().enumerate().find(|(i, p)| report.policies[..*i].iter().any(|q| q.name == p.name))
    {
        bail!("policy `{}` is listed twice in the report", text(&twice.1.name));
    }
    let Some(p) = report.policies.iter().find(|p| p.name == policy) else {
        let names: Vec<&str> = report.policies.iter().map(|p| p.name.as_str()).collect();
        bail!("--policy {policy}: not in the report (allowed: {})", names.join(", "));
    };
    if !report.tolerances.iter().any(|t| t.name == setting) {
        let names: Vec<&str> = report.tolerances.iter().map(|t| t.name.as_str()).collect();
        bail!("--setting {setting}: not in the report (allowed: {})", names.join(", "));
    }
    // (over all classes, class, course) → (endings, the grasp failures'
    // closest approaches to the pick): the class rows first, then the rows
    // over all classes.
    type Cell = (BTreeMap<&'static str, usize>, Vec<PoseError>);
    let mut cells: BTreeMap<(bool, String, u32), Cell> = BTreeMap::new();
    let mut seen = std::collections::BTreeSet::new();
    for task in &p.tasks {
        if !seen.insert(task.task_index) {
            bail!("policy {policy}: task {} is listed twice", task.task_index);
        }
        if task.design_class == "all" {
            bail!("task {}: design class `all` is the name of the rows over every class", task.task_index);
        }
        let replayed = |e: u64| report.mode == LoopMode::Wall && task.support_episodes.contains(&e);
        for r in task.rollouts.iter().filter(|r| !replayed(r.episode_index)) {
            let course = match brick_of(r.episode_index) {
                Some((t, course)) if t == task.task_index => course,
                Some((t, _)) => bail!(
                    "policy {policy}: episode {} is listed under task {}, but it is of task {t} in the dataset",
                    r.episode_index,
                    task.task_index
                ),
                None => bail!(
                    "policy {policy}: episode {} (task {}) is not in the dataset",
                    r.episode_index,
                    task.task_index
                ),
            };
            let Some(result) = r.settings.iter().find(|x| x.tolerance == setting) else {
                bail!(
                    "policy {policy}: episode {} has no result at the {setting} setting (it has {})",
                    r.episode_index,
                    r.settings.iter().map(|x| x.tolerance.as_str()).collect::<Vec<_>>().join(", ")
                );
            };
            for key in [(false, task.design_class.clone(), course), (true, "all".to_string(), course)] {
                let (endings, distances) = cells.entry(key).or_default();
                *endings.entry(result.ending.as_str()).or_default() += 1;
                if matches!(result.ending, Ending::NotGrasped | Ending::MissedGrasp) {
                    distances.extend(r.closest_to_pick);
                }
            }
        }
    }
    let rows = cells
        .into_iter()
        .map(|((_, class, course), (endings, approaches))| {
            let of = |f: fn(&PoseError) -> f64| median(&mut approaches.iter().map(f).collect::<Vec<_>>());
            FailureRow {
                design_class: class,
                course,
                rollouts: endings.values().sum(),
                endings: endings.into_iter().map(|(e, n)| (e.to_string(), n)).collect(),
                grasp_failure_median_mm: of(|e| e.position_mm),
                grasp_failure_median_height_mm: of(|e| e.height_mm),
                grasp_failure_median_horizontal_mm: of(|e| {
                    (e.position_mm.powi(2) - e.height_mm.powi(2)).max(0.0).sqrt()
                }),
            }
        })
        .collect();
    Ok(FailureTable { policy: policy.into(), setting: setting.into(), mode: report.mode.as_str().into(), rows })
}

fn median(v: &mut [f64]) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    let n = v.len();
    // The mean of the middle two without overflow.
    Some(if n % 2 == 1 { v[n / 2] } else { v[n / 2 - 1] + (v[n / 2] - v[n / 2 - 1]) / 2.0 })
}

/// The table as markdown: one column per ending that occurs anywhere.
pub fn markdown(t: &FailureTable) -> String {
    let used: Vec<&str> =
        Ending::ALL.iter().map(|e| e.as_str()).filter(|e| t.rows.iter().any(|r| r.endings.contains_key(*e))).collect();
    let own = if t.mode == LoopMode::Wall.as_str() { "; the policy's own bricks, not the shots' replay" } else { "" };
    let mut md = format!(
        "# Endings by design class and course: {} at {} ({}{own})\n\n| class | course | rollouts |",
        text(&t.policy),
        text(&t.setting),
        t.mode
    );
    for e in &used {
        let _ = write!(md, " {e} |");
    }
    md.push_str(" grasp failures' closest to pick, median mm: distance / height / horizontal |\n|---|---|---|");
    md.push_str(&"---|".repeat(used.len() + 1));
    md.push('\n');
    for r in &t.rows {
        let _ = write!(md, "| {} | {} | {} |", text(&r.design_class), r.course, r.rollouts);
        for e in &used {
            let _ = write!(md, " {} |", r.endings.get(*e).copied().unwrap_or(0));
        }
        match (r.grasp_failure_median_mm, r.grasp_failure_median_height_mm, r.grasp_failure_median_horizontal_mm) {
            (Some(d), Some(h), Some(x)) => {
                let _ = writeln!(md, " {d:.1} / {h:.1} / {x:.1} |");
            }
            _ => md.push_str(" – |\n"),
        }
    }
    md
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_median_of_odd_and_even_counts() {
        assert_eq!(median(&mut []), None);
        assert_eq!(median(&mut [3.0, 1.0, 2.0]), Some(2.0));
        assert_eq!(median(&mut [4.0, 1.0, 3.0, 2.0]), Some(2.5));
        assert_eq!(median(&mut [1e308, 1e308]), Some(1e308), "no overflow");
    }
}
