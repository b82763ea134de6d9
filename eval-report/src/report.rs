//! The evaluation report: what `eval.json` holds (a [`EvalReport`] of
//! [`PolicyResult`]s, each with its per-task results, scores per setting and,
//! in wall mode, its [`WallSummary`]), and `eval.md`, its markdown
//! ([`markdown`]).
//!
//! The types are data only: the trainer's evaluation fills them, its wall mode adds the
//! walls, [`crate::plot`] draws them and [`crate::aggregate`] combines several;
//! none of those is needed to read a report.

use crate::markdown::text;
use bricklay_schema::meta::Tolerance;
use bricklay_schema::Split;
use serde::{Deserialize, Serialize};

use bricklay_schema::outcome::{Ending, GraspRule, PoseError, SettingResult};

use crate::interval::Interval;

/// The training algorithm.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Mode {
    /// MAML with behaviour cloning in the inner loop (the paper's method).
    Maml,
    /// Multi-task behaviour cloning: the same network and sampling, no inner loop.
    MultitaskBc,
    /// A demonstration-conditioned policy: the shots are encoded into a
    /// context vector the policy reads (trained with each task's support set
    /// as the context of its query set); no gradient step at test time.
    Contextual,
}

impl Mode {
    /// The name used in configs, sidecars and on the command line (`maml`,
    /// `multitask-bc`, `contextual`).
    pub fn as_str(self) -> &'static str {
        match self {
            Mode::Maml => "maml",
            Mode::MultitaskBc => "multitask-bc",
            Mode::Contextual => "contextual",
        }
    }
}

/// One rollout.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RolloutResult {
    /// The recorded trial rolled out (its `episode_index` in the dataset).
    pub episode_index: u64,
    /// Steps available: the trial's length − 1.
    pub steps: usize,
    /// The TCP's closest approach to the target while holding the brick (open
    /// loop; in closed loop, of the rollout at the first setting), and its frame.
    pub closest: Option<PoseError>,
    /// The frame (step + 1) of `closest`.
    pub closest_frame: Option<usize>,
    /// Closed loop: the TCP's closest approach to the pick pose before the
    /// grasp (of the rollout at the first setting) — how far a rollout that
    /// never grasped stayed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub closest_to_pick: Option<PoseError>,
    /// The recorded expert's release: its last frame with the gripper closed
    /// (the expert's TCP is at the target there).
    pub expert_release_frame: Option<usize>,
    /// One per tolerance setting, in the dataset's order.
    pub settings: Vec<SettingResult>,
}

/// How the rollouts see the world.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum LoopMode {
    /// Recorded observations; the policy's own joint state (the paper's).
    OpenLoop,
    /// The simulator renders what the policy's motion produces, with collisions and physics.
    ClosedLoop,
    /// Closed loop, whole walls: each wall built from an empty scene, brick 0 to
    /// 14, every brick kept where it settled (the trainer's `wall` module).
    Wall,
}

impl LoopMode {
    /// The name used in `eval.json` and on the command line (`open-loop`,
    /// `closed-loop`, `wall`).
    pub fn as_str(self) -> &'static str {
        match self {
            LoopMode::OpenLoop => "open-loop",
            LoopMode::ClosedLoop => "closed-loop",
            LoopMode::Wall => "wall",
        }
    }
}

/// Summary of a distribution (in the unit of the values summarised).
/// Quantiles are nearest-rank: the sorted value at index `round((count − 1) · p)`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Distribution {
    /// Number of (finite) values.
    pub count: usize,
    /// Their arithmetic mean.
    pub mean: f64,
    /// The 50th percentile.
    pub median: f64,
    /// The 90th percentile.
    pub p90: f64,
    /// The largest value.
    pub max: f64,
}

impl Distribution {
    /// The summary of the finite values of `values` (non-finite ones are
    /// dropped); `None` when none is left.
    pub fn of(values: &[f64]) -> Option<Self> {
        let mut v: Vec<f64> = values.iter().copied().filter(|x| x.is_finite()).collect();
        if v.is_empty() {
            return None;
        }
        v.sort_by(f64::total_cmp);
        let q = |p: f64| v[((v.len() - 1) as f64 * p).round() as usize];
        Some(Self {
            count: v.len(),
            mean: v.iter().sum::<f64>() / v.len() as f64,
            median: q(0.5),
            p90: q(0.9),
            max: q(1.0),
        })
    }
}

/// Position and yaw error distributions.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ErrorSummary {
    /// Position errors (mm); `None` when there are none.
    pub position_mm: Option<Distribution>,
    /// Yaw errors (degrees, 0–90); `None` when there are none.
    pub yaw_deg: Option<Distribution>,
}

/// The score at one tolerance setting.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SettingScore {
    /// The setting's name (`strict`, `medium`, `relaxed` for the paper's).
    pub tolerance: String,
    /// The setting's position tolerance (mm).
    pub position_mm: f64,
    /// The setting's yaw tolerance (degrees).
    pub yaw_deg: f64,
    /// Mean over tasks of the per-task success factor.
    pub mean_success: f64,
    /// Its 95 % task-level bootstrap interval (the trainer's `interval::task_bootstrap`).
    #[serde(default)]
    pub interval_95: Option<Interval>,
    /// Errors of the placements that happened (TCP at release, or the settled brick).
    pub placement_errors: ErrorSummary,
    /// How the rollouts ended: (ending, count).
    pub endings: Vec<(String, usize)>,
}

/// One task's result for one policy.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TaskResult {
    /// The task (wall design) as in `meta/tasks.parquet`.
    pub task_index: u64,
    /// Its design class (`straight`, `staggered`, `rotated`, `wave`, `wave-rotated`).
    pub design_class: String,
    /// The `episode_index` of the trials the policy adapted on (none adapt for
    /// `meta-init`, `multitask-bc` and `expert`, but the same are listed).
    pub support_episodes: Vec<u64>,
    /// Success factor (fraction of rollouts placed) per setting, in the tolerances' order.
    pub success: Vec<f64>,
    /// Every rollout of the task (wall mode: one per brick, in brick order).
    pub rollouts: Vec<RolloutResult>,
    /// With `eval --adaptation-loss`, for an adapted policy: its BC loss on
    /// the recorded frames of the task's rollout trials before and after the
    /// adaptation on the shots (the inner loop's effect on this task).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub adaptation_loss: Option<AdaptationLoss>,
}

/// A policy's BC loss on a task's held-out recorded frames at its
/// initialisation and after adapting on the task's shots.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct AdaptationLoss {
    /// At the initialisation (no adaptation).
    pub before: f64,
    /// After adaptation.
    pub after: f64,
}

/// One policy's results.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PolicyResult {
    /// `maml`, `meta-init`, `multitask-bc`, `bc-finetuned` or `expert` (the trainer's `eval`).
    pub name: String,
    /// What the policy is, in words.
    pub description: String,
    /// One score per tolerance setting, in the tolerances' order.
    pub settings: Vec<SettingScore>,
    /// The TCP's closest approach to the target while holding the brick.
    pub closest_approach: ErrorSummary,
    /// Closed loop: the TCP's closest approach to the pick pose before the grasp.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub closest_to_pick: Option<ErrorSummary>,
    /// Per task, in the partition's order.
    pub tasks: Vec<TaskResult>,
    /// Wall mode: the walls, per setting, and their aggregate (the trainer's `wall` module).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub wall: Option<WallSummary>,
}

/// The difference of two policies' mean success at one setting, on the same
/// tasks, shots and rollouts.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PairedDifference {
    /// `policy − versus`.
    pub policy: String,
    /// The policy subtracted.
    pub versus: String,
    /// The tolerance setting's name.
    pub tolerance: String,
    /// The mean over tasks of the per-task difference of success factors (in [−1, 1]).
    pub mean_difference: f64,
    /// The 95 % task-level bootstrap interval of the mean per-task difference.
    pub interval_95: Option<Interval>,
    /// Tasks the differences are over.
    pub tasks: usize,
}

/// The checkpoint evaluated.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CheckpointRef {
    /// Its epoch (1-based: the epochs completed).
    pub epoch: usize,
    /// What the run trained (MAML or multi-task BC).
    pub mode: Mode,
    /// The run's training seed.
    pub seed: u64,
    /// The content hash of the dataset it was trained on.
    pub dataset_content_hash: String,
    /// Inner-loop gradient steps of the run's config.
    pub inner_steps: usize,
    /// Inner-loop learning rate of the run's config.
    pub inner_lr: f64,
    /// The protocol it was trained under (the trainer's `TrainConfig::protocol`).
    #[serde(default)]
    pub protocol: String,
}

/// An inner loop set by the evaluation (`trainer eval --adapt-steps`,
/// `--adapt-lr`) for every adapted policy, instead of the run's own: e.g. the
/// fine-tuning budget of `bc-finetuned`, chosen on validation tasks.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Adaptation {
    /// SGD steps on the shots.
    pub inner_steps: usize,
    /// Their learning rate.
    pub inner_lr: f64,
}

impl std::fmt::Display for Adaptation {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let steps = if self.inner_steps == 1 { "step" } else { "steps" };
        write!(f, "{} SGD {steps} at learning rate {:e} on the shots", self.inner_steps, self.inner_lr)
    }
}

/// `eval.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EvalReport {
    /// Always `"bricklay-trainer eval"`.
    pub format: String,
    /// The version of this format (1).
    pub format_version: u32,
    /// How the rollouts saw the world.
    pub mode: LoopMode,
    /// The partition evaluated.
    pub split: Split,
    /// Support trials per task the policies adapted on.
    pub shots: usize,
    /// Rollouts per task (wall mode: the trials of the 15 bricks are used instead).
    pub rollouts: usize,
    /// The evaluation seed: with the task index it chooses each task's
    /// support and rollout trials.
    pub seed: u64,
    /// The content hash of the dataset evaluated on.
    pub dataset_content_hash: String,
    /// The publisher's `dataset_version` (semver) of that dataset.
    pub dataset_version: String,
    /// The run evaluated.
    pub checkpoint: CheckpointRef,
    /// The multi-task behaviour-cloning run reported beside, if any.
    pub baseline: Option<CheckpointRef>,
    /// The dataset's tolerance settings, in its order; every per-setting list
    /// of the report follows it.
    pub tolerances: Vec<Tolerance>,
    /// Reports written before the geometric grasp rule: the tolerance of the
    /// pick pose within which the gripper then closed (a ball, the brick
    /// snapped into the fingers). Absent in new reports ([`Self::grasp_rule`]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub grasp_tolerance: Option<Tolerance>,
    /// Closed loop and wall: the grasp rule the rollouts ran under
    /// (the simulator's `grasp` module), the same in every setting.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub grasp_rule: Option<GraspRule>,
    /// Closed loop and wall: the steps a rollout could take, as a multiple
    /// of its recorded trial's (1, the trial's own length, unless the
    /// evaluation asked for more; absent when 1, as in reports written before
    /// the budget could be set).
    #[serde(default = "recorded_budget", skip_serializing_if = "is_recorded_budget")]
    pub step_budget: f64,
    /// The inner loop the adapted policies (`maml`, `bc-finetuned`) adapted
    /// with when the evaluation set one; absent: the run's own
    /// (`checkpoint.inner_steps`, `checkpoint.inner_lr`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub adaptation: Option<Adaptation>,
    /// How the intervals were computed.
    #[serde(default)]
    pub interval_method: String,
    /// Every policy's results: the run's adapted initialisation first (`maml`,
    /// or `bc-finetuned` for a multi-task BC run), `expert` last.
    pub policies: Vec<PolicyResult>,
    /// The first policy (the adapted one) minus each other learnt policy.
    #[serde(default)]
    pub paired: Vec<PairedDifference>,
    /// Warnings printed while evaluating (e.g. a checkpoint trained on a
    /// dataset with another content hash), repeated in `eval.md`.
    pub warnings: Vec<String>,
}

pub(crate) fn recorded_budget() -> f64 {
    1.0
}

pub(crate) fn is_recorded_budget(factor: &f64) -> bool {
    *factor == 1.0
}

/// What `interval_95` means in a report.
pub const INTERVAL_METHOD: &str = "95 % task-level percentile bootstrap of the mean over tasks (tasks resampled \
     with replacement, 2000 resamples, fixed seed); paired differences resample the per-task differences";

fn pct(v: f64) -> String {
    format!("{:.1} %", 100.0 * v)
}

/// A mean with its interval: `81.0 % [72.0, 89.0]`.
pub fn pct_interval(v: f64, i: &Option<Interval>) -> String {
    match i {
        Some(i) => format!("{} [{:.1}, {:.1}]", pct(v), 100.0 * i.low, 100.0 * i.high),
        None => pct(v),
    }
}

/// A difference in points, `+4.0` (never `-0.0`: a zero difference prints as `+0.0`).
pub fn points(v: f64) -> String {
    let x = 100.0 * v;
    format!("{:+.1}", if x.abs() < 0.05 { 0.0 } else { x })
}

/// A difference in points with its interval: `+4.0 [-2.0, +10.0]`.
pub fn points_interval(v: f64, i: &Option<Interval>) -> String {
    let p = points;
    match i {
        Some(i) => format!("{} [{}, {}]", p(v), p(i.low), p(i.high)),
        None => p(v),
    }
}

fn dist(d: &Option<Distribution>) -> String {
    match d {
        Some(d) => format!("{:.1} / {:.1}", d.median, d.p90),
        None => "–".into(),
    }
}

/// `eval.md`: the tables of a report.
pub fn markdown(r: &EvalReport) -> String {
    let head: Vec<String> =
        r.tolerances.iter().map(|t| format!("{} ({} mm / {}°)", text(&t.name), t.position_mm, t.yaw_deg)).collect();
    let mut s = success_section(r, &head);
    s += &paired_section(r, &head);
    s += &errors_section(r);
    s += &grasp_section(r);
    s += &endings_section(r);
    s += &per_task_section(r);
    s += &wall_markdown(r);
    s += &footer(r);
    s
}

/// The heading, the run's facts and the success table.
fn success_section(r: &EvalReport, head: &[String]) -> String {
    let mut s = format!(
        "# Evaluation: {} on the {} partition\n\n\
         Checkpoint epoch {} ({:?}, seed {}; {}), {} shots, {} rollouts per task, seed {}; dataset {} (content hash {}).\n\n",
        r.mode.as_str(),
        r.split,
        r.checkpoint.epoch,
        r.checkpoint.mode,
        r.checkpoint.seed,
        text(&r.checkpoint.protocol),
        r.shots,
        r.rollouts,
        r.seed,
        text(&r.dataset_version),
        text(&r.dataset_content_hash.chars().take(16).collect::<String>())
    );
    if !is_recorded_budget(&r.step_budget) {
        s += &format!(
            "Step budget: a rollout could take {} × its recorded trial's steps (rounded up), not the trial's own \
             length.\n\n",
            r.step_budget
        );
    }
    if let Some(a) = r.adaptation {
        s += &format!("Adaptation: {a}, not the run's own inner loop.\n\n");
    }
    for p in &r.policies {
        let losses: Vec<AdaptationLoss> = p.tasks.iter().filter_map(|t| t.adaptation_loss).collect();
        if !losses.is_empty() {
            let mean = |f: fn(&AdaptationLoss) -> f64| losses.iter().map(f).sum::<f64>() / losses.len() as f64;
            s += &format!(
                "The inner loop's effect, {}: BC loss on the rollout trials' recorded frames {:.4} before and {:.4} \
                 after adaptation (mean over {} tasks; lower after on {}).\n\n",
                text(&p.name),
                mean(|l| l.before),
                mean(|l| l.after),
                losses.len(),
                losses.iter().filter(|l| l.after < l.before).count()
            );
        }
    }
    let tasks = r.policies.first().map_or(0, |p| p.tasks.len());
    s += &format!(
        "## Success (mean over {tasks} tasks of the fraction of rollouts placed, [95 % interval])\n\n\
         Intervals: {}.\n\n",
        r.interval_method
    );
    s += &format!("| policy | {} |\n|---|{}\n", head.join(" | "), "---|".repeat(head.len()));
    for p in &r.policies {
        let v: Vec<String> = p.settings.iter().map(|x| pct_interval(x.mean_success, &x.interval_95)).collect();
        s += &format!("| {} | {} |\n", text(&p.name), v.join(" | "));
    }
    s
}

/// The paired differences, if the report has any.
fn paired_section(r: &EvalReport, head: &[String]) -> String {
    let mut s = String::new();
    if !r.paired.is_empty() {
        s += "\n## Paired differences (points, same tasks, shots and rollouts, [95 % interval])\n\n";
        s += &format!("| difference | {} |\n|---|{}\n", head.join(" | "), "---|".repeat(head.len()));
        let mut pairs: Vec<(&str, &str)> = Vec::new();
        for d in &r.paired {
            if !pairs.contains(&(d.policy.as_str(), d.versus.as_str())) {
                pairs.push((&d.policy, &d.versus));
            }
        }
        for (a, b) in pairs {
            let v: Vec<String> = r
                .tolerances
                .iter()
                .map(|t| {
                    r.paired
                        .iter()
                        .find(|d| d.policy == a && d.versus == b && d.tolerance == t.name)
                        .map_or("–".into(), |d| points_interval(d.mean_difference, &d.interval_95))
                })
                .collect();
            s += &format!("| {} − {} | {} |\n", text(a), text(b), v.join(" | "));
        }
    }
    s
}

/// The closest-approach and placement errors.
fn errors_section(r: &EvalReport) -> String {
    let mut s = String::new();
    s += "\n## Errors (median / 90th percentile)\n\n";
    s += "Closest approach: the TCP's smallest distance to the target while holding the brick, and its yaw \
          error there. Placement: at the release (open loop: the TCP; closed loop: the brick at rest), \
          at the last setting.\n\n";
    s += "| policy | closest: position mm | closest: yaw ° | placement: position mm | placement: yaw ° |\n\
          |---|---|---|---|---|\n";
    for p in &r.policies {
        let last = p.settings.last();
        s += &format!(
            "| {} | {} | {} | {} | {} |\n",
            text(&p.name),
            dist(&p.closest_approach.position_mm),
            dist(&p.closest_approach.yaw_deg),
            last.map_or("–".into(), |x| dist(&x.placement_errors.position_mm)),
            last.map_or("–".into(), |x| dist(&x.placement_errors.yaw_deg)),
        );
    }
    s
}

/// Closed loop: the closest approach to the pick pose before the grasp.
fn grasp_section(r: &EvalReport) -> String {
    let mut s = String::new();
    if r.policies.iter().any(|p| p.closest_to_pick.is_some()) {
        s += &match (&r.grasp_rule, &r.grasp_tolerance) {
            (Some(g), _) => format!(
                "\nClosed loop, before the grasp: the TCP's closest approach to the pick pose. The gripper closes at \
                 most {:.0} mm above the pick height over the brick and holds it only if it lies between the open \
                 fingers ({:.0} mm apart; else `missed-grasp`), keeping its offset along the fingers and in height.\n\n",
                g.close_above_m * 1e3,
                g.open_width_m * 1e3
            ),
            (None, Some(g)) => format!(
                "\nClosed loop, before the grasp: the TCP's closest approach to the pick pose (the gripper closes \
                 within {} mm / {}° of it, in every setting).\n\n",
                g.position_mm, g.yaw_deg
            ),
            (None, None) => "\nClosed loop, before the grasp: the TCP's closest approach to the pick pose.\n\n".into(),
        };
        s += "| policy | to pick: position mm | to pick: yaw ° |\n|---|---|---|\n";
        for p in &r.policies {
            let (pos, yaw) = p
                .closest_to_pick
                .as_ref()
                .map_or(("–".into(), "–".into()), |c| (dist(&c.position_mm), dist(&c.yaw_deg)));
            s += &format!("| {} | {pos} | {yaw} |\n", text(&p.name));
        }
        if let (Some(first), Some(grasp)) = (r.tolerances.first(), &r.grasp_tolerance) {
            s += &format!(
                "\nRollouts that never grasped at the {} setting, by what their closest approach to the pick \
                 missed ({} mm / {}°):\n\n| policy | never grasped | position only | yaw only | both |\n\
                 |---|---|---|---|---|\n",
                text(&first.name),
                grasp.position_mm,
                grasp.yaw_deg
            );
            for p in &r.policies {
                let missed: Vec<(bool, bool)> = p
                    .tasks
                    .iter()
                    .flat_map(|t| &t.rollouts)
                    .filter(|o| o.settings.first().is_some_and(|x| x.ending == Ending::NotGrasped))
                    .filter_map(|o| o.closest_to_pick)
                    .map(|c| (c.position_mm > grasp.position_mm, c.yaw_deg > grasp.yaw_deg))
                    .collect();
                let n = |want: (bool, bool)| missed.iter().filter(|&&m| m == want).count();
                s += &format!(
                    "| {} | {} | {} | {} | {} |\n",
                    text(&p.name),
                    missed.len(),
                    n((true, false)),
                    n((false, true)),
                    n((true, true))
                );
            }
        }
    }
    s
}

/// How the rollouts ended, per policy and setting.
fn endings_section(r: &EvalReport) -> String {
    let mut s = String::new();
    s += "\n## How rollouts ended\n\nLater than the expert: placements at a frame after the recorded expert's \
          release frame.\n\n| policy | setting | endings | later than the expert |\n|---|---|---|---|\n";
    for p in &r.policies {
        for (i, x) in p.settings.iter().enumerate() {
            let e: Vec<String> = x.endings.iter().map(|(k, n)| format!("{} {n}", text(k))).collect();
            let late = p
                .tasks
                .iter()
                .flat_map(|t| &t.rollouts)
                .filter(|o| {
                    let placed = o.settings.get(i).filter(|s| s.success).and_then(|s| s.frame);
                    matches!((placed, o.expert_release_frame), (Some(f), Some(x)) if f > x)
                })
                .count();
            s += &format!("| {} | {} | {} | {late} |\n", text(&p.name), text(&x.tolerance), e.join(", "));
        }
    }
    s
}

/// The first policy's success per task.
fn per_task_section(r: &EvalReport) -> String {
    let mut s = String::new();
    if let Some(p) = r.policies.first() {
        s += &format!(
            "\n## Per task ({})\n\n| task | class | {} |\n|---|---|{}\n",
            text(&p.name),
            r.tolerances.iter().map(|t| text(&t.name)).collect::<Vec<_>>().join(" | "),
            "---|".repeat(r.tolerances.len())
        );
        for t in &p.tasks {
            let v: Vec<String> = t.success.iter().map(|&x| pct(x)).collect();
            s += &format!("| {} | {} | {} |\n", t.task_index, text(&t.design_class), v.join(" | "));
        }
    }
    s
}

/// What the figures and frames beside the report show, and the warnings.
fn footer(r: &EvalReport) -> String {
    let mut s = String::new();
    s += "\nPlots: `eval-success.png` (per test task, one panel per setting: each rollout's success as a marker \
          and the task's success rate as a curve, one colour per policy) and `eval-errors.png` (histograms of the closest-approach \
          position and yaw errors, tolerances as vertical lines).\n";
    if r.mode == LoopMode::ClosedLoop {
        s += "\nFrames: `frames.md` (the first rollout of the first task at the first setting, each policy's \
              rendered frames beside the recorded trial's).\n";
    }
    for w in &r.warnings {
        s += &format!("\n> {}\n", text(w));
    }
    s
}

/// Why a brick is not placed in a finished wall (the first that applies).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Fault {
    /// The gripper never closed on the brick.
    NotGrasped,
    /// The gripper closed, but the brick was not between its fingers.
    MissedGrasp,
    /// Hit something; the brick is not in the world.
    Collision,
    /// Never within tolerance of the target; the brick is not in the world.
    NoRelease,
    /// The release could not be simulated; the brick is not in the world.
    PhysicsFailed,
    /// Came to rest outside the tolerance of its design pose.
    Misplaced,
    /// Did not come to rest, or came to rest tilted (it fell).
    Fell,
    /// A later release moved it by the stability thresholds or more.
    Moved,
    /// Placed, then pushed (less than the thresholds) out of tolerance.
    OutOfTolerance,
    /// Not attempted: the build stopped after an earlier fault.
    Skipped,
}

impl Fault {
    /// The name used in `eval.json` (kebab-case, e.g. `out-of-tolerance`).
    pub fn as_str(self) -> &'static str {
        match self {
            Fault::NotGrasped => "not-grasped",
            Fault::MissedGrasp => "missed-grasp",
            Fault::Collision => "collision",
            Fault::NoRelease => "no-release",
            Fault::PhysicsFailed => "physics-failed",
            Fault::Misplaced => "misplaced",
            Fault::Fell => "fell",
            Fault::Moved => "moved",
            Fault::OutOfTolerance => "out-of-tolerance",
            Fault::Skipped => "skipped",
        }
    }
}

/// One brick of a wall at one setting.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct WallBrick {
    /// The brick's place in the wall, 0–14 (course `k / 5`, column `k % 5`).
    pub brick_index: usize,
    /// Laid by the expert's replay: its trial was one of the shots a policy
    /// was adapted on (false in reports written before shots were replayed).
    #[serde(default)]
    pub by_replay: bool,
    /// The trial whose start and inputs the rollout used.
    pub episode_index: u64,
    /// How its rollout ended (at the release: placed within tolerance or not).
    pub ending: Ending,
    /// The step of the release or the collision.
    pub frame: Option<usize>,
    /// What was hit, or why the physics failed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub contact: Option<String>,
    /// Released: its own settle came to rest, touching something, level.
    pub came_to_rest: Option<bool>,
    /// Released: the largest displacement its release caused to a brick
    /// already in the world (mm).
    pub pushed_mm: Option<f64>,
    /// In the world: its deviation from the design pose at the end of the build.
    pub final_error: Option<PoseError>,
    /// In the world: how far later releases moved its centre since it settled (mm) …
    pub moved_mm: Option<f64>,
    /// … and turned it (deg).
    pub moved_yaw_deg: Option<f64>,
    /// Why it is not placed at the end of the build; `None`: placed.
    pub fault: Option<Fault>,
}

/// One wall at one setting.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct WallSetting {
    /// The setting's name.
    pub tolerance: String,
    /// Bricks in the world at the end within the setting's tolerance of their design poses.
    pub placed: usize,
    /// Of those, the bricks the policy built (not laid by replay).
    #[serde(default)]
    pub policy_placed: usize,
    /// The bricks the policy built (all but the shots' replayed ones).
    #[serde(default)]
    pub policy_bricks: usize,
    /// All bricks placed and the wall standing.
    pub complete: bool,
    /// Every brick in the world came to rest and none was moved by a later one.
    pub stands: bool,
    /// The largest final position deviation of the bricks in the world (mm);
    /// `None` with no brick in the world.
    pub worst_position_mm: Option<f64>,
    /// The largest final yaw deviation of the bricks in the world (degrees).
    pub worst_yaw_deg: Option<f64>,
    /// With `stop_on_failure`: the brick after which the build stopped.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub stopped_after: Option<usize>,
    /// Every brick, in brick order (15).
    pub bricks: Vec<WallBrick>,
}

/// One task's walls (one per setting) for one policy.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct WallTask {
    /// The task (wall design).
    pub task_index: u64,
    /// Its design class.
    pub design_class: String,
    /// One wall per tolerance setting, in the tolerances' order.
    pub settings: Vec<WallSetting>,
}

/// A policy's walls at one setting, aggregated.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct WallSettingScore {
    /// The setting's name.
    pub tolerance: String,
    /// Walls built (one per task).
    pub walls: usize,
    /// Walls complete: all 15 bricks placed and the wall standing.
    pub walls_completed: usize,
    /// 95 % interval of the fraction of walls completed (a bootstrap over the
    /// walls, as the trainer's `interval::task_bootstrap`: one wall per task).
    #[serde(default)]
    pub walls_completed_interval_95: Option<Interval>,
    /// Walls standing: every brick in the world came to rest and none was
    /// moved by a later one.
    pub walls_standing: usize,
    /// Bricks placed over all walls, of `bricks` (15 per wall).
    pub bricks_placed: usize,
    /// Bricks over all walls (15 per wall).
    pub bricks: usize,
    /// Of `bricks_placed`, those the policy built (not laid by the shots' replay).
    #[serde(default)]
    pub policy_bricks_placed: usize,
    /// The bricks the policy built over all walls.
    #[serde(default)]
    pub policy_bricks: usize,
    /// 95 % interval of the fraction of bricks placed (the same bootstrap over
    /// walls of each wall's placed / 15).
    #[serde(default)]
    pub bricks_placed_interval_95: Option<Interval>,
    /// Final position deviations (mm) of every brick in the world at the end,
    /// over all walls.
    pub final_position_mm: Option<Distribution>,
    /// Final yaw deviations (degrees) of the same bricks.
    pub final_yaw_deg: Option<Distribution>,
    /// (fault, bricks), sorted by fault.
    pub faults: Vec<(String, usize)>,
}

/// A policy's whole-wall results.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct WallSummary {
    /// Whether each setting's build stopped after its first faulty brick
    /// (`--stop-on-failure`).
    pub stop_on_failure: bool,
    /// One per setting, in the tolerances' order.
    pub settings: Vec<WallSettingScore>,
    /// Every wall, one per task, in the partition's order.
    pub walls: Vec<WallTask>,
}

fn interval_pct(i: &Option<Interval>) -> String {
    i.map_or("–".into(), |i| format!("{:.0}–{:.0} %", 100.0 * i.low, 100.0 * i.high))
}

fn quantiles(d: &Option<Distribution>) -> String {
    match d {
        Some(d) => format!("{:.1} / {:.1} / {:.1}", d.median, d.p90, d.max),
        None => "–".into(),
    }
}

/// The `eval.md` section of a wall-mode report (empty for other modes).
pub fn wall_markdown(r: &EvalReport) -> String {
    let with: Vec<(&str, &WallSummary)> =
        r.policies.iter().filter_map(|p| p.wall.as_ref().map(|w| (p.name.as_str(), w))).collect();
    if with.is_empty() {
        return String::new();
    }
    let mut s = String::from(
        "\n## Whole walls\n\nEach wall built from an empty scene, brick 0 to 14, one wall per setting; every \
         brick stays where physics settled it (the bricks already in the world dynamic). Placed: in the world \
         at the end within the setting's tolerance of its design pose. Standing: every brick came to rest \
         (level within 2°) and none was moved by a later one by 5 mm, 1° or 2° of tilt or more. Complete: all \
         15 placed and standing. Deviation: of every brick in the world at the end from its design pose \
         (median / p90 / max). In brackets: 95 % intervals of the fractions of walls completed and of bricks \
         placed (bootstrap over walls, 2000 resamples, fixed seed).\n\n",
    );
    if with.iter().any(|(_, w)| w.stop_on_failure) {
        s += "The builds stopped after a setting's first faulty brick (`--stop-on-failure`).\n\n";
    }
    s += "The bricks of the shots' trials (the demonstrations a policy was adapted on) are laid by the expert's \
          replay; the policy builds the others (policy-built).\n\n";
    s += "| policy | setting | walls complete | standing | bricks placed | policy-built placed | deviation mm | deviation ° | faults |\n\
          |---|---|---|---|---|---|---|---|---|\n";
    for (name, w) in &with {
        for x in &w.settings {
            let faults: Vec<String> = x.faults.iter().map(|(k, n)| format!("{} {n}", text(k))).collect();
            s += &format!(
                "| {} | {} | {} / {} [{}] | {} | {} / {} [{}] | {} / {} | {} | {} | {} |\n",
                text(name),
                text(&x.tolerance),
                x.walls_completed,
                x.walls,
                interval_pct(&x.walls_completed_interval_95),
                x.walls_standing,
                x.bricks_placed,
                x.bricks,
                interval_pct(&x.bricks_placed_interval_95),
                x.policy_bricks_placed,
                x.policy_bricks,
                quantiles(&x.final_position_mm),
                quantiles(&x.final_yaw_deg),
                if faults.is_empty() { "–".into() } else { faults.join(", ") }
            );
        }
    }
    let names: Vec<String> = r.tolerances.iter().map(|t| text(&t.name)).collect();
    s += &format!(
        "\nPer wall: bricks placed of 15, complete (✓) or not standing (fallen), worst deviation mm / °, and \
         the first faulty brick.\n\n| policy | task | class | {} |\n|---|---|---|{}\n",
        names.join(" | "),
        "---|".repeat(names.len())
    );
    for (name, w) in &with {
        for t in &w.walls {
            let cells: Vec<String> = t
                .settings
                .iter()
                .map(|x| {
                    let mut c = format!("{}/{}", x.placed, x.bricks.len());
                    if x.complete {
                        c += " ✓";
                    } else if !x.stands {
                        c += " fallen";
                    }
                    if let (Some(p), Some(y)) = (x.worst_position_mm, x.worst_yaw_deg) {
                        c += &format!(", {p:.1} mm / {y:.1}°");
                    }
                    if let Some(b) = x.bricks.iter().find(|b| b.fault.is_some()) {
                        c += &format!(", brick {} {}", b.brick_index, b.fault.map_or("", Fault::as_str));
                    }
                    c
                })
                .collect();
            s +=
                &format!("| {} | {} | {} | {} |\n", text(name), t.task_index, text(&t.design_class), cells.join(" | "));
        }
    }
    s
}
