//! Two evaluations of one policy on the same tasks, paired: a change (a DAgger
//! round, a lever) against its base, task by task. `trainer compare BASE OTHER`.
//!
//! The two must be of the same experiment but for what changed: the same loop
//! mode, partition, shots, rollouts, evaluation seed and tolerance settings,
//! and the same tasks in the same order with the same number of rollouts each
//! (anything else is refused, naming the field and both values). They may be
//! of different datasets — a relabelled child holds its parent's test tasks
//! unchanged — and of different step budgets (the budget may be the lever);
//! the datasets' hashes and, where they differ, the budgets are shown. Per setting: each
//! evaluation's mean success, the mean per-task difference (other − base) with
//! its 95 % task-level bootstrap interval ([`task_bootstrap`]), and how the
//! rollouts ended in each.

use std::fmt::Write;
use std::path::Path;

use anyhow::{bail, Context, Result};

use crate::interval::{task_bootstrap, Interval};
use crate::markdown::text as escape;
use crate::report::{EvalReport, PolicyResult};

/// One setting of a comparison.
#[derive(Debug, Clone, PartialEq)]
pub struct ComparedSetting {
    /// The setting's name.
    pub tolerance: String,
    /// The base's mean success over tasks (in [0, 1]).
    pub base: f64,
    /// The other's.
    pub other: f64,
    /// The mean per-task difference, other − base (in [−1, 1]).
    pub difference: f64,
    /// Its 95 % task-level bootstrap interval.
    pub interval_95: Option<Interval>,
    /// How the base's rollouts ended: (ending, count).
    pub base_endings: Vec<(String, usize)>,
    /// How the other's ended.
    pub other_endings: Vec<(String, usize)>,
}

/// A paired comparison of one policy.
#[derive(Debug, Clone, PartialEq)]
pub struct Comparison {
    /// The policy compared.
    pub policy: String,
    /// Tasks paired.
    pub tasks: usize,
    /// Rollouts per task.
    pub rollouts: usize,
    /// The datasets' content hashes (base, other).
    pub datasets: (String, String),
    /// The step budgets (base, other): a lever may be the budget itself.
    pub step_budgets: (f64, f64),
    /// The evaluations' inner loops (base, other), `None` where the run's own.
    pub adaptations: (Option<crate::report::Adaptation>, Option<crate::report::Adaptation>),
    /// Per setting, in the tolerances' order.
    pub settings: Vec<ComparedSetting>,
}

fn policy<'a>(r: &'a EvalReport, name: &str, path: &Path) -> Result<&'a PolicyResult> {
    r.policies.iter().find(|p| p.name == name).with_context(|| {
        let names: Vec<&str> = r.policies.iter().map(|p| p.name.as_str()).collect();
        format!("{}: has no policy `{name}` (it has: {})", path.display(), names.join(", "))
    })
}

/// Compares `policy` in `other` against `base` (read from the paths named,
/// for messages).
pub fn compare(base: &EvalReport, other: &EvalReport, name: &str, paths: (&Path, &Path)) -> Result<Comparison> {
    let tolerances = crate::aggregate::settings_text;
    let fields: [(&str, String, String); 7] = [
        ("format_version", base.format_version.to_string(), other.format_version.to_string()),
        ("mode", base.mode.as_str().into(), other.mode.as_str().into()),
        ("split", base.split.to_string(), other.split.to_string()),
        ("shots", base.shots.to_string(), other.shots.to_string()),
        ("rollouts", base.rollouts.to_string(), other.rollouts.to_string()),
        ("seed (the evaluation's)", base.seed.to_string(), other.seed.to_string()),
        ("tolerances", tolerances(base), tolerances(other)),
    ];
    for (field, a, b) in fields {
        if a != b {
            bail!(
                "{}: `{field}` is {b}, but {} has {a}: a paired comparison needs the same evaluation",
                paths.1.display(),
                paths.0.display()
            );
        }
    }
    let (a, b) = (policy(base, name, paths.0)?, policy(other, name, paths.1)?);
    let ids = |p: &PolicyResult| p.tasks.iter().map(|t| (t.task_index, t.rollouts.len())).collect::<Vec<_>>();
    if ids(a) != ids(b) {
        let show = |p: &PolicyResult| {
            p.tasks.iter().map(|t| format!("{}×{}", t.task_index, t.rollouts.len())).collect::<Vec<_>>().join(",")
        };
        bail!(
            "{}: `{name}` was rolled out on tasks (× rollouts) {}, but in {} on {}: a paired comparison needs the \
             same tasks",
            paths.1.display(),
            show(b),
            paths.0.display(),
            show(a)
        );
    }
    if a.tasks.is_empty() {
        bail!("{}: `{name}` has no tasks", paths.0.display());
    }
    let settings = base
        .tolerances
        .iter()
        .enumerate()
        .map(|(s, tol)| {
            let value = |p: &PolicyResult| -> Vec<f64> {
                p.tasks.iter().map(|t| t.success.get(s).copied().unwrap_or(f64::NAN)).collect()
            };
            let d: Vec<f64> = value(a).iter().zip(value(b)).map(|(x, y)| y - x).collect();
            let mean = |v: Vec<f64>| v.iter().sum::<f64>() / v.len() as f64;
            let endings = |p: &PolicyResult| p.settings.get(s).map(|x| x.endings.clone()).unwrap_or_default();
            ComparedSetting {
                tolerance: tol.name.clone(),
                base: mean(value(a)),
                other: mean(value(b)),
                difference: mean(d.clone()),
                interval_95: task_bootstrap(&d),
                base_endings: endings(a),
                other_endings: endings(b),
            }
        })
        .collect::<Vec<_>>();
    if settings.iter().any(|s| !(s.base.is_finite() && s.other.is_finite())) {
        bail!("{} or {}: a task lacks a success value for every setting", paths.0.display(), paths.1.display());
    }
    Ok(Comparison {
        policy: name.to_string(),
        tasks: a.tasks.len(),
        rollouts: base.rollouts,
        datasets: (base.dataset_content_hash.clone(), other.dataset_content_hash.clone()),
        step_budgets: (base.step_budget, other.step_budget),
        adaptations: (base.adaptation, other.adaptation),
        settings,
    })
}

/// Reads two `eval.json` files and compares `name` in them.
pub fn compare_files(base: &Path, other: &Path, name: &str) -> Result<Comparison> {
    let read = |path: &Path| -> Result<EvalReport> {
        let text = bricklay_schema::bounded::read_regular_text(path, crate::aggregate::MAX_EVAL_BYTES)?;
        serde_json::from_str(&text).with_context(|| format!("{}: not an eval.json of this trainer", path.display()))
    };
    compare(&read(base)?, &read(other)?, name, (base, other))
}

/// The comparison as a markdown table.
pub fn markdown(c: &Comparison) -> String {
    let pct = |v: f64| format!("{:.1} %", v * 100.0);
    let mut s = String::new();
    let _ = writeln!(
        s,
        "`{}`, {} tasks × {} rollouts, paired by task (other − base, points, 95 % task-level bootstrap interval); \
         datasets {} (base) and {} (other).\n",
        escape(&c.policy),
        c.tasks,
        c.rollouts,
        &c.datasets.0.get(..16).unwrap_or(&c.datasets.0),
        &c.datasets.1.get(..16).unwrap_or(&c.datasets.1)
    );
    if c.step_budgets.0 != c.step_budgets.1 {
        let _ = writeln!(
            s,
            "Step budgets differ: {} × (base) and {} × (other) the recorded trials' steps.\n",
            c.step_budgets.0, c.step_budgets.1
        );
    }
    if c.adaptations.0 != c.adaptations.1 {
        let say =
            |a: Option<crate::report::Adaptation>| a.map_or("the run's own inner loop".to_string(), |a| a.to_string());
        let _ =
            writeln!(s, "Adaptation differs: {} (base) and {} (other).\n", say(c.adaptations.0), say(c.adaptations.1));
    }
    let _ = writeln!(
        s,
        "| setting | base | other | other − base | base endings | other endings |\n|---|---|---|---|---|---|"
    );
    let endings =
        |e: &[(String, usize)]| e.iter().map(|(k, n)| format!("{} {n}", escape(k))).collect::<Vec<_>>().join(", ");
    for x in &c.settings {
        let interval =
            x.interval_95.map_or(String::new(), |i| format!(" [{:+.1}, {:+.1}]", i.low * 100.0, i.high * 100.0));
        let _ = writeln!(
            s,
            "| {} | {} | {} | {:+.1}{interval} | {} | {} |",
            escape(&x.tolerance),
            pct(x.base),
            pct(x.other),
            x.difference * 100.0,
            endings(&x.base_endings),
            endings(&x.other_endings)
        );
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::report::{LoopMode, TaskResult};

    /// An evaluation of `maml` on tasks 3 and 5 with these success factors.
    fn report(success: [f64; 2]) -> EvalReport {
        let mut r: EvalReport = serde_json::from_value(serde_json::json!({
            "format": "bricklay-trainer eval", "format_version": 1, "mode": "closed-loop", "split": "test",
            "shots": 5, "rollouts": 2, "seed": 0, "dataset_content_hash": "ab", "dataset_version": "1.0.0",
            "checkpoint": {"epoch": 1, "mode": "maml", "seed": 0, "dataset_content_hash": "ab", "inner_steps": 1,
                           "inner_lr": 0.01, "protocol": "holdout_class = none, policy.inputs = all"},
            "baseline": null, "paired": [],
            "tolerances": [{"name": "strict", "position_mm": 42.5, "yaw_deg": 3.5}],
            "grasp_tolerance": null, "interval_method": "x", "warnings": [],
            "policies": [{"name": "maml", "description": "d", "settings": [], "closest_approach":
                {"position_mm": null, "yaw_deg": null}, "tasks": []}]
        }))
        .expect("a minimal report");
        r.policies[0].tasks = [3u64, 5]
            .iter()
            .zip(success)
            .map(|(&task_index, s)| TaskResult {
                adaptation_loss: None,
                task_index,
                design_class: "wave".into(),
                support_episodes: vec![],
                success: vec![s],
                rollouts: vec![],
            })
            .collect();
        r
    }

    #[test]
    fn pairs_by_task_and_refuses_another_evaluation() {
        let paths = (Path::new("a.json"), Path::new("b.json"));
        let c = compare(&report([0.5, 1.0]), &report([1.0, 1.0]), "maml", paths).unwrap();
        assert_eq!((c.tasks, c.settings.len()), (2, 1));
        let s = &c.settings[0];
        assert_eq!((s.base, s.other, s.difference), (0.75, 1.0, 0.25));
        let md = markdown(&c);
        assert!(md.contains("| strict | 75.0 % | 100.0 % | +25.0"), "{md}");
        assert!(!md.contains("Step budgets"), "{md}");
        // A longer step budget is a lever like any other: compared, and said.
        let mut longer = report([1.0, 1.0]);
        longer.step_budget = 2.0;
        let c = compare(&report([0.5, 1.0]), &longer, "maml", paths).unwrap();
        assert_eq!(c.step_budgets, (1.0, 2.0));
        assert!(markdown(&c).contains("Step budgets differ: 1 × (base) and 2 × (other)"), "{}", markdown(&c));
        assert!(!markdown(&c).contains("Adaptation differs"));
        // So is another inner loop at test time.
        let mut tuned = report([1.0, 1.0]);
        tuned.adaptation = Some(crate::report::Adaptation { inner_steps: 5, inner_lr: 0.01 });
        let c = compare(&report([0.5, 1.0]), &tuned, "maml", paths).unwrap();
        let md = markdown(&c);
        assert!(
            md.contains("Adaptation differs: the run's own inner loop (base) and 5 SGD steps at learning rate 1e-2"),
            "{md}"
        );
        let mut other = report([1.0, 1.0]);
        other.shots = 4;
        let e = compare(&report([0.5, 1.0]), &other, "maml", paths).unwrap_err().to_string();
        assert!(e.contains("`shots` is 4") && e.contains("has 5"), "{e}");
        let mut other = report([1.0, 1.0]);
        other.policies[0].tasks[1].task_index = 6;
        let e = compare(&report([0.5, 1.0]), &other, "maml", paths).unwrap_err().to_string();
        assert!(e.contains("3×0,6×0") && e.contains("same tasks"), "{e}");
        let e = compare(&report([0.5, 1.0]), &report([1.0, 1.0]), "bc", paths).unwrap_err().to_string();
        assert!(e.contains("no policy `bc`") && e.contains("maml"), "{e}");
        let _ = LoopMode::ClosedLoop;
    }
}
