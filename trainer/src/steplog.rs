//! `trainer eval --log-steps FILE`: every step of every closed-loop rollout at
//! the first tolerance setting, as the policy saw it and what it did — one CSV
//! row per step, for diagnosing where and why rollouts fail (for example, where
//! the TCP was when the fingers closed beside the brick).
//!
//! [`StepLogger`] wraps any [`Controller`] (as the frame strips'
//! recorder does) and writes, for each step it passes on:
//!
//! | column | meaning |
//! |---|---|
//! | `policy`, `task_index`, `episode_index`, `brick_index`, `step` | which rollout, which step (0-based: the state before step `step + 1`) |
//! | `gripper_closed` | 0 or 1: the gripper input the policy saw |
//! | `tcp_x_mm`, `tcp_y_mm`, `tcp_z_mm` | the TCP's position (world frame) |
//! | `pick_across_mm`, `pick_along_mm`, `pick_height_mm` | the pick pose (the brick on the feeder until the grasp) in the tool frame, as the grasp rule measures it (across the fingers, along them, down); after the grasp still the feeder's pick pose |
//! | `target_mm` | the TCP's distance from the place target |
//! | `move_across_mm`, `move_along_mm`, `move_down_mm` | the TCP's move by the policy's increment, in the same tool frame (joint limits and collisions aside): the last row of a rollout plus its move is where it ended |
//! | `a0` … `a5` | the policy's joint increment (rad) |
//! | one column per input value | the low-dimensional input as it was given to the policy, normalised, named `SEGMENT_k` ([`crate::inputs::SEGMENTS`]); the inputs a protocol removes (`policy.inputs`, `policy.pick_inputs`) are held at 0 inside the network, so they show here as given, not as 0 |
//!
//! Rows are in the order the rollouts ran: per policy, per task, per step,
//! per rollout (sort by `policy, episode_index, step` for one rollout's rows
//! together). Nothing is random and nothing is timed: the same evaluation
//! writes the same file.

use std::fmt::Write as _;

use anyhow::Result;
use bricklay_schema::kinematics::{tcp_pose, Joints};
use nalgebra::{Isometry3, Vector3};

use crate::data::TrainingData;
use crate::inputs::{LOW_DIM, SEGMENTS};
use crate::rollout::{Controller, StepInputs};

/// The CSV being written: its header, then rows.
#[derive(Debug, Clone)]
pub struct StepLog {
    text: String,
}

impl Default for StepLog {
    fn default() -> Self {
        Self::new()
    }
}

impl StepLog {
    /// An empty log with its header row.
    pub fn new() -> Self {
        let mut cols: Vec<String> = [
            "policy",
            "task_index",
            "episode_index",
            "brick_index",
            "step",
            "gripper_closed",
            "tcp_x_mm",
            "tcp_y_mm",
            "tcp_z_mm",
            "pick_across_mm",
            "pick_along_mm",
            "pick_height_mm",
            "target_mm",
            "move_across_mm",
            "move_along_mm",
            "move_down_mm",
        ]
        .map(String::from)
        .into();
        cols.extend((0..6).map(|j| format!("a{j}")));
        for s in SEGMENTS {
            cols.extend((0..s.width).map(|k| format!("{}_{k}", s.name)));
        }
        debug_assert_eq!(cols.len(), 22 + LOW_DIM);
        Self { text: cols.join(",") + "\n" }
    }

    /// The CSV so far.
    pub fn csv(&self) -> &str {
        &self.text
    }
}

/// Which rollouts of a call to log, and what they are.
pub struct LogScope<'a> {
    /// The policy's name.
    pub policy: &'a str,
    /// The task's index.
    pub task_index: u64,
    /// Whether the rollout of this index (in the list given to the rollout
    /// function) is logged: closed loop steps one rollout per episode and
    /// setting, the first setting's every `settings`-th.
    pub settings: usize,
}

/// A controller that passes every call to `inner` and logs each step of the
/// rollouts in scope (module docs).
pub struct StepLogger<'a> {
    inner: &'a mut dyn Controller,
    log: &'a mut StepLog,
    scope: LogScope<'a>,
    data: &'a TrainingData,
    pick: Isometry3<f64>,
}

impl<'a> StepLogger<'a> {
    /// Wrap `inner`, logging into `log` the rollouts in `scope` of episodes of
    /// `data`; `pick` is the pick pose (the brick on the feeder).
    pub fn new(
        inner: &'a mut dyn Controller,
        log: &'a mut StepLog,
        scope: LogScope<'a>,
        data: &'a TrainingData,
        pick: Isometry3<f64>,
    ) -> Self {
        Self { inner, log, scope, data, pick }
    }
}

/// `,` and `v` with `digits` decimals (a value that rounds to zero is `0…`, never `-0…`).
fn push_fixed(s: &mut String, v: f64, digits: usize) {
    let text = format!("{v:.digits$}");
    let zero = text.trim_start_matches('-').chars().all(|c| c == '0' || c == '.');
    s.push(',');
    s.push_str(if zero { text.trim_start_matches('-') } else { &text });
}

/// The brick at `pick` seen from the TCP at `tcp` (mm: across, along, down),
/// as the grasp rule measures it.
fn in_tool(tcp: &Isometry3<f64>, pick: &Isometry3<f64>) -> Vector3<f64> {
    (tcp.inverse() * pick).translation.vector * 1e3
}

impl Controller for StepLogger<'_> {
    fn increments(&mut self, inputs: &StepInputs) -> Result<Vec<Joints>> {
        let a = self.inner.increments(inputs)?;
        let gripper = crate::inputs::range("gripper").map_or(0, |r| r.start);
        let robot = &self.data.robot;
        for (k, (&(e, t), &rollout)) in inputs.rows.iter().zip(inputs.rollouts).enumerate() {
            if rollout % self.scope.settings.max(1) != 0 {
                continue;
            }
            let q = &inputs.joints[k];
            let next: Joints = std::array::from_fn(|j| q[j] + a[k][j]);
            let (tcp, after) = (tcp_pose(robot, q), tcp_pose(robot, &next));
            let here = in_tool(&tcp, &self.pick);
            // The move in the tool frame at `tcp`: the brick's offset shrinks by it.
            let moved = tcp.inverse_transform_vector(&(after.translation.vector - tcp.translation.vector)) * 1e3;
            let ep = &self.data.episodes[e];
            let (episode_index, brick_index) = (ep.episode_index, ep.brick_index);
            let low = &inputs.low_dim[k * LOW_DIM..(k + 1) * LOW_DIM];
            let p = tcp.translation.vector * 1e3;
            let target_mm = (tcp.translation.vector - ep.target().translation.vector).norm() * 1e3;
            let s = &mut self.log.text;
            let _ = write!(
                s,
                "{},{},{episode_index},{brick_index},{t},{}",
                self.scope.policy,
                self.scope.task_index,
                u8::from(low[gripper] > 0.0)
            );
            for v in [p.x, p.y, p.z, here.x, here.y, here.z, target_mm, moved.x, moved.y, moved.z] {
                push_fixed(s, v, 3);
            }
            for v in a[k] {
                push_fixed(s, v, 7);
            }
            for &v in low {
                push_fixed(s, v as f64, 5);
            }
            s.push('\n');
        }
        Ok(a)
    }
}
