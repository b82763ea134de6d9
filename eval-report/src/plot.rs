//! The trainer's figures, drawn with [`bricklay_charts`] (PNG and SVG beside it):
//!
//! * `loss.png` — the paper's Fig. 6: (a) the meta-loss and the validation
//!   query loss per epoch, (b) the inner loop's mean support and query losses;
//!   log scale where the values span more than a factor of 20; the epoch with
//!   the lowest validation query loss marked;
//! * `eval-success.png` — the paper's Fig. 7: per test task, one panel per
//!   tolerance setting, each rollout's success as a marker and the task's
//!   success rate as a curve, one colour per policy, the mean over tasks and its
//!   95 % interval in the legend;
//! * `eval-errors.png` — histograms of the closest approach's position and yaw
//!   errors per policy, with the settings' tolerances as labelled lines.

use std::path::Path;

use bricklay_charts::{ChartError, Figure, Panel, Series};

use crate::report::EvalReport;

/// Log scale when the finite positive values span more than this factor.
const LOG_SPAN: f64 = 20.0;

fn epochs(values: &[f32]) -> Vec<(f64, f64)> {
    values.iter().enumerate().map(|(i, &v)| ((i + 1) as f64, v as f64)).collect()
}

fn wants_log(series: &[&[f32]]) -> bool {
    let (lo, hi) = series
        .iter()
        .flat_map(|s| s.iter())
        .map(|&v| v as f64)
        .filter(|v| v.is_finite() && *v > 0.0)
        .fold((f64::INFINITY, 0.0f64), |(lo, hi), v| (lo.min(v), hi.max(v)));
    lo.is_finite() && hi / lo > LOG_SPAN
}

/// The epoch (1-based) with the lowest finite validation query loss.
pub fn best_epoch(val: &[f32]) -> Option<usize> {
    val.iter().enumerate().filter(|(_, v)| v.is_finite()).min_by(|a, b| a.1.total_cmp(b.1)).map(|(i, _)| i + 1)
}

/// The loss figure (see the module docs) of per-epoch losses.
pub fn loss_figure(meta: &[f32], val: &[f32], support: &[f32], query: &[f32]) -> Figure {
    let unit = "BC loss";
    let mut a = Panel::new("(a) meta-loss and validation query loss", "epoch", unit);
    a.series.push(Series::line_markers("meta-loss (train query)", 0, epochs(meta)));
    a.series.push(Series::line_markers("validation query", 6, epochs(val)));
    let mut b = Panel::new("(b) inner loop: support and query loss", "epoch", unit);
    b.series.push(Series::line_markers("support (before adaptation)", 1, epochs(support)));
    b.series.push(Series::line_markers("query (after adaptation)", 2, epochs(query)));
    let log = wants_log(&[meta, val, support, query]);
    for p in [&mut a, &mut b] {
        p.y.log = log;
        if log {
            p.y_label = format!("{unit}, log scale");
        }
        if let Some(e) = best_epoch(val) {
            p.v_marks.push((e as f64, format!("best validation: epoch {e}")));
            p.marks_in_legend = true;
        }
    }
    Figure::new("Training losses per epoch", vec![a, b], 2)
}

/// Writes `loss.png` and `loss.svg` (see [`loss_figure`]).
pub fn loss_plot(path: &Path, meta: &[f32], val: &[f32], support: &[f32], query: &[f32]) -> Result<(), ChartError> {
    loss_figure(meta, val, support, query).write(path).map(|_| ())
}

fn percent(x: f64) -> String {
    format!("{:.1} %", 100.0 * x)
}

/// The per-task success figure of a report (see the module docs).
pub fn success_figure(report: &EvalReport) -> Figure {
    let tasks: Vec<String> =
        report.policies.first().map(|p| p.tasks.iter().map(|t| t.task_index.to_string()).collect()).unwrap_or_default();
    let policies = report.policies.len().max(1);
    let mut panels = Vec::new();
    for (s, tol) in report.tolerances.iter().enumerate() {
        let mut panel = Panel::new(
            &format!("{} ({} mm / {}°)", tol.name, tol.position_mm, tol.yaw_deg),
            "test task (task index)",
            "success (fraction of rollouts)",
        );
        panel.x.tick_labels = tasks.clone();
        panel.y.range = Some((-0.12, 1.12));
        panel.legend_room = 0.45;
        for (p, policy) in report.policies.iter().enumerate() {
            // Side by side within a task, and rollouts stacked a little apart.
            let dx = (p as f64 - (policies as f64 - 1.0) / 2.0) * 0.8 / policies as f64;
            let mut trials = Vec::new();
            let mut rate = Vec::new();
            for (t, task) in policy.tasks.iter().enumerate() {
                for (r, rollout) in task.rollouts.iter().enumerate() {
                    let ok = rollout.settings.get(s).is_some_and(|x| x.success);
                    let dy = 0.018 * r as f64;
                    trials.push((t as f64 + dx, if ok { 1.0 - dy } else { dy }));
                }
                if let Some(&v) = task.success.get(s) {
                    rate.push((t as f64, v));
                }
            }
            let mut label = policy.name.clone();
            if let Some(score) = policy.settings.get(s) {
                label += &format!(": {}", percent(score.mean_success));
                if let Some(i) = &score.interval_95 {
                    label += &format!(" [{:.1}, {:.1}]", 100.0 * i.low, 100.0 * i.high);
                }
            }
            let mut markers = Series::markers("", p, trials);
            markers.marker_size = 2;
            panel.series.push(markers);
            panel.series.push(Series::line_markers(&label, p, rate));
        }
        panels.push(panel);
    }
    let mut figure = Figure::new(
        &format!(
            "Per-task success, {}, {} partition (dots: rollouts; lines: task means)",
            report.mode.as_str(),
            report.split
        ),
        panels,
        1,
    );
    figure.panel_size = ((20 * tasks.len() as u32 + 420).max(760), 300);
    figure
}

/// The error histograms of a report: the closest approach's position and yaw
/// error per policy, the tolerances marked.
pub fn errors_figure(report: &EvalReport) -> Figure {
    let errors = |f: fn(&bricklay_schema::outcome::PoseError) -> f64| -> Vec<Vec<f64>> {
        report
            .policies
            .iter()
            .map(|p| p.tasks.iter().flat_map(|t| t.rollouts.iter()).filter_map(|r| r.closest.as_ref().map(f)).collect())
            .collect()
    };
    let panel = |title: &str, unit: &str, values: Vec<Vec<f64>>, marks: Vec<(f64, String)>| {
        // Up to twice the widest tolerance: what is near the tolerances is what
        // matters; misses far away are counted in the last bin.
        let max = (2.0 * marks.iter().map(|m| m.0).fold(0.0, f64::max)).max(1e-9);
        let mut panel = Panel::new(title, &format!("{unit}; the last bin: {} and more", max), "rollouts");
        for (p, (v, policy)) in values.iter().zip(&report.policies).enumerate() {
            panel.series.push(Series::histogram(&policy.name, p, v, (0.0, max), 30));
        }
        panel.v_marks = marks;
        panel
    };
    // One mark per distinct value, naming every setting that has it.
    let marks = |f: fn(&bricklay_schema::meta::Tolerance) -> f64, unit: &str| -> Vec<(f64, String)> {
        let mut out: Vec<(f64, Vec<&str>)> = Vec::new();
        for t in &report.tolerances {
            match out.iter_mut().find(|(v, _)| *v == f(t)) {
                Some((_, names)) => names.push(&t.name),
                None => out.push((f(t), vec![&t.name])),
            }
        }
        out.into_iter().map(|(v, names)| (v, format!("{} {v}{unit}", names.join(", ")))).collect()
    };
    let a = panel(
        "(a) position error at the closest approach",
        "position error (mm)",
        errors(|e| e.position_mm),
        marks(|t| t.position_mm, " mm"),
    );
    let b = panel(
        "(b) yaw error at the closest approach",
        "yaw error (°)",
        errors(|e| e.yaw_deg),
        marks(|t| t.yaw_deg, "°"),
    );
    Figure::new(
        &format!("Errors while holding the brick, {} on the {} partition", report.mode.as_str(), report.split),
        vec![a, b],
        2,
    )
}

/// `eval-success.png` and `eval-errors.png` of a report (each with its `.svg`).
pub fn eval_plots(dir: &Path, report: &EvalReport) -> Result<(), ChartError> {
    success_figure(report).write(&dir.join("eval-success.png"))?;
    errors_figure(report).write(&dir.join("eval-errors.png"))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use bricklay_charts::svg_texts;

    #[test]
    fn the_loss_figure_names_its_axes_series_and_best_epoch() {
        let meta = [1.0, 0.6, 0.5, 0.45];
        let val = [1.1, 0.7, 0.55, 0.6];
        let f = loss_figure(&meta, &val, &[0.9, 0.5, 0.45, 0.4], &[0.8, 0.45, 0.4, 0.38]);
        let drawn = f.render().unwrap();
        let texts = svg_texts(&drawn.svg);
        for want in [
            "Training losses per epoch",
            "(a) meta-loss and validation query loss",
            "(b) inner loop: support and query loss",
            "epoch",
            "BC loss",
            "meta-loss (train query)",
            "validation query",
            "support (before adaptation)",
            "query (after adaptation)",
            "best validation: epoch 3",
            "0.6",
            "4",
        ] {
            assert!(texts.iter().any(|t| t == want), "{want:?} not in {texts:?}");
        }
        assert_eq!(f.render().unwrap().png, drawn.png, "the same input gives the same PNG bytes");
        // A range of more than 20× goes to a log scale, and says so.
        let f = loss_figure(&[10.0, 0.1], &[12.0, 0.2], &[9.0, 0.1], &[8.0, 0.1]);
        let texts = svg_texts(&f.render().unwrap().svg);
        assert!(texts.iter().any(|t| t == "BC loss, log scale"), "{texts:?}");
        assert_eq!(best_epoch(&[f32::NAN, 2.0, 1.0, f32::NAN]), Some(3));
        assert_eq!(best_epoch(&[f32::NAN]), None);
    }
}
