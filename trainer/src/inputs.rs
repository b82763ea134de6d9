//! The policy's low-dimensional input: one table of its segments ([`SEGMENTS`]),
//! which every user of the input reads — loading a dataset, perturbing a state
//! in training, rolling out, masking inputs away, checking a checkpoint.
//!
//! Each segment has a name, a width, a source and a scaling, and lists the
//! input protocols ([`PolicyInputs`]) that remove it:
//!
//! | segment | width | source | scaling |
//! |---|---|---|---|
//! | `wall_params` | 8 | recorded `observation.wall_params` | standardised by `meta/stats.json` |
//! | `target_pose` | 9 | recorded `observation.target_pose` | position standardised, two rotation columns |
//! | `tcp_pose` | 9 | state: forward kinematics of the joints | as `observation.ee_pose`'s position, two rotation columns |
//! | `target_from_tcp` | 9 | state: the target in the TCP frame | position in units of [`RELATIVE_UNIT_M`], two rotation columns |
//! | `joints` | 6 | state | standardised, each std at least [`JOINT_INPUT_MIN_STD_RAD`] |
//! | `gripper` | 1 | state | −1 open, +1 closed |
//!
//! A **recorded** segment comes from the dataset's frame and is normalised once,
//! when the dataset is loaded; a rollout copies it from the episode's frame. A
//! **state** segment is a function of the controller's own state (joints,
//! gripper, the brick's target), recomputed at every step of a rollout and for
//! every perturbed state in training — in training as in rollouts, so a policy
//! sees the same function of its state in both.
//!
//! A pose is its normalised position and the first two columns of its rotation
//! matrix (not the stored quaternion: tool-down orientations have w ≈ 0, where
//! the stored quaternion's sign convention flips between frames). The target
//! seen from the TCP is what a controller needs to close the remaining gap, the
//! same function of the gap wherever the wall is.
//!
//! **Adding an input** derived from the state is one row of [`SEGMENTS`] and
//! its function here; [`LOW_DIM`], the network's width, the masks and the
//! checkpoint check follow from the table (a checkpoint of the old width is
//! refused by its `low_dim`).

use std::ops::Range;

use anyhow::{bail, Result};
use bricklay_schema::features::{ACTION, EE_POSE, STATE, TARGET_POSE, WALL_PARAMS};
use bricklay_schema::kinematics::{pose_to_isometry, tcp_pose, Joints};
use bricklay_schema::robot::{PoseXyzQuat, RobotDescription};
use bricklay_schema::stats::FeatureStats;
use bricklay_schema::Dataset;
use bricklay_schema::EpisodeFrames;
use nalgebra::Isometry3;

use crate::config::PolicyInputs;

/// One segment of the low-dimensional input (module docs).
#[derive(Debug, Clone, Copy)]
pub struct Segment {
    /// Its name (in docs, messages and tests).
    pub name: &'static str,
    /// How many values it has.
    pub width: usize,
    /// Where its values come from and how they are computed.
    pub source: Source,
    /// How its values are scaled, in words.
    pub scaling: &'static str,
    /// The input protocols that remove it (hold it at 0, its standardised mean).
    pub removed_by: &'static [PolicyInputs],
}

/// Where a segment's values come from.
#[derive(Debug, Clone, Copy)]
pub enum Source {
    /// The recorded frame: normalised when the dataset is loaded, copied by rollouts.
    Recorded(fn(&Normaliser, &RecordedFrame<'_>, &mut Vec<f32>)),
    /// The controller's own state: recomputed wherever the state is not the recorded one.
    State(fn(&State<'_>, &mut Vec<f32>)),
}

/// The policy's input segments, in the order of the input vector.
pub const SEGMENTS: [Segment; 6] = [
    Segment {
        name: "wall_params",
        width: 8,
        source: Source::Recorded(|norm, frame, out| norm.wall_params.apply(frame.wall_params, out)),
        scaling: "standardised by meta/stats.json",
        removed_by: &[PolicyInputs::NoDesignParams, PolicyInputs::NoDesign],
    },
    Segment {
        name: "target_pose",
        width: POSE_DIM,
        source: Source::Recorded(|norm, frame, out| {
            isometry_input(&norm.target_pose, &stored_pose(frame.target_pose), out)
        }),
        scaling: "position standardised by meta/stats.json, two rotation columns",
        removed_by: &[PolicyInputs::NoDesign],
    },
    Segment {
        name: "tcp_pose",
        width: POSE_DIM,
        source: Source::State(|s, out| isometry_input(&s.norm.ee_pose, &s.tcp, out)),
        scaling: "position standardised as observation.ee_pose, two rotation columns",
        removed_by: &[],
    },
    Segment {
        name: "target_from_tcp",
        width: POSE_DIM,
        source: Source::State(|s, out| {
            let seen = s.tcp.inverse() * s.target;
            out.extend(seen.translation.vector.iter().map(|&v| (v / RELATIVE_UNIT_M) as f32));
            rotation_columns(seen.rotation.to_rotation_matrix().matrix(), out);
        }),
        scaling: "position in units of 0.2 m, two rotation columns",
        removed_by: &[PolicyInputs::NoDesignParams, PolicyInputs::NoDesign],
    },
    Segment {
        name: "joints",
        width: 6,
        source: Source::State(|s, out| s.norm.state.apply_f64(s.q, out)),
        scaling: "standardised by meta/stats.json, each std at least 0.05 rad",
        removed_by: &[],
    },
    Segment {
        name: "gripper",
        width: 1,
        source: Source::State(|s, out| out.push(if s.gripper_closed { 1.0 } else { -1.0 })),
        scaling: "-1 open, +1 closed",
        removed_by: &[],
    },
];

/// Width of a pose in the input: position (3) and two rotation-matrix columns (6).
pub const POSE_DIM: usize = 9;

/// Width of the low-dimensional input: the sum of [`SEGMENTS`]' widths.
pub const LOW_DIM: usize = {
    let mut n = 0;
    let mut i = 0;
    while i < SEGMENTS.len() {
        n += SEGMENTS[i].width;
        i += 1;
    }
    n
};

/// The length unit of the target position seen from the TCP.
pub const RELATIVE_UNIT_M: f64 = 0.2;
/// A joint's state input is scaled by at least this many radians. A joint the
/// expert hardly moves (the IRB 2600's J4 when placing tool-down: std 0.0003
/// rad over the paper preset) would otherwise turn a rollout's small drift of
/// it into inputs tens of standard deviations out, which the policy never saw.
pub const JOINT_INPUT_MIN_STD_RAD: f32 = 0.05;
/// How the low-dimensional inputs are scaled, recorded in checkpoints: 1 —
/// standardised by the dataset's `meta/stats.json`; 2 — the same with each
/// joint's std at least [`JOINT_INPUT_MIN_STD_RAD`]. A policy sees other
/// numbers under another scaling, so checkpoints of another one are refused.
pub const INPUT_SCALING: u32 = 2;

/// What [`INPUT_SCALING`] `v` means, for messages.
pub fn input_scaling_name(v: u32) -> &'static str {
    match v {
        1 => "standardised by meta/stats.json",
        2 => "standardised by meta/stats.json, joint std at least 0.05 rad",
        _ => "unknown to this trainer",
    }
}

/// Where segment `name` lies in the input, if there is one of that name.
pub fn range(name: &str) -> Option<Range<usize>> {
    let mut at = 0;
    for s in &SEGMENTS {
        if s.name == name {
            return Some(at..at + s.width);
        }
        at += s.width;
    }
    None
}

/// The input positions `inputs` removes (held at 0), see [`PolicyInputs`].
pub fn removed(inputs: PolicyInputs) -> Vec<Range<usize>> {
    let mut at = 0;
    let mut out = Vec::new();
    for s in &SEGMENTS {
        if s.removed_by.contains(&inputs) {
            out.push(at..at + s.width);
        }
        at += s.width;
    }
    out
}

/// The recorded values of one dataset frame that recorded segments read (raw,
/// in the dataset's units).
#[derive(Debug, Clone, Copy)]
pub struct RecordedFrame<'a> {
    /// `observation.wall_params` (8).
    pub wall_params: &'a [f32],
    /// `observation.target_pose` (7: xyz, quaternion x, y, z, w).
    pub target_pose: &'a [f32],
}

/// The controller's state that state segments read.
#[derive(Debug, Clone)]
pub struct State<'a> {
    /// The normalisation of the dataset the policy was trained on.
    pub norm: &'a Normaliser,
    /// The joint state (rad).
    pub q: &'a Joints,
    /// The TCP pose at `q` (forward kinematics).
    pub tcp: Isometry3<f64>,
    /// The brick's target TCP pose.
    pub target: &'a Isometry3<f64>,
    /// Whether the gripper is closed.
    pub gripper_closed: bool,
}

impl<'a> State<'a> {
    /// The state at joints `q` of `robot`, the brick's target at `target`.
    pub fn new(
        robot: &RobotDescription,
        norm: &'a Normaliser,
        q: &'a Joints,
        target: &'a Isometry3<f64>,
        gripper_closed: bool,
    ) -> Self {
        Self { norm, q, tcp: tcp_pose(robot, q), target, gripper_closed }
    }
}

/// Append the input of a recorded frame at state `state` to `out` ([`LOW_DIM`] values).
pub fn assemble(norm: &Normaliser, frame: &RecordedFrame<'_>, state: &State<'_>, out: &mut Vec<f32>) {
    for s in &SEGMENTS {
        let before = out.len();
        match s.source {
            Source::Recorded(fill) => fill(norm, frame, out),
            Source::State(fill) => fill(state, out),
        }
        debug_assert_eq!(out.len() - before, s.width, "segment {}", s.name);
    }
}

/// Append the input of a stored input row (`row`, [`LOW_DIM`] values) at
/// another state: its recorded segments copied, its state segments those of
/// `state`.
pub fn restate(row: &[f32], state: &State<'_>, out: &mut Vec<f32>) {
    let mut at = 0;
    for s in &SEGMENTS {
        match s.source {
            Source::Recorded(_) => out.extend_from_slice(&row[at..at + s.width]),
            Source::State(fill) => fill(state, out),
        }
        at += s.width;
    }
}

/// The first two columns of a rotation matrix.
fn rotation_columns(r: &nalgebra::Matrix3<f64>, out: &mut Vec<f32>) {
    out.extend((0..2).flat_map(|c| (0..3).map(move |i| r[(i, c)] as f32)));
}

/// A pose as policy input: its normalised position and two rotation columns.
pub fn isometry_input(norm: &FeatureNorm, pose: &Isometry3<f64>, out: &mut Vec<f32>) {
    let p = pose.translation.vector;
    out.extend((0..3).map(|i| (p[i] as f32 - norm.mean[i]) / norm.std[i]));
    rotation_columns(pose.rotation.to_rotation_matrix().matrix(), out);
}

/// A stored pose (xyz, quaternion x, y, z, w) as policy input; the same for a
/// quaternion and its negative.
pub fn pose_input(norm: &FeatureNorm, pose: &[f32], out: &mut Vec<f32>) {
    isometry_input(norm, &stored_pose(pose), out);
}

/// A stored pose (xyz, quaternion x, y, z, w) as an isometry.
pub fn stored_pose(pose: &[f32]) -> Isometry3<f64> {
    let v = |i: usize| pose[i] as f64;
    pose_to_isometry(&PoseXyzQuat { xyz: [v(0), v(1), v(2)], quat: [v(3), v(4), v(5), v(6)] })
}

/// Mean and standard deviation of one feature (std ≈ 0 replaced by 1).
#[derive(Debug, Clone, PartialEq)]
pub struct FeatureNorm {
    /// Per component, the dataset's mean (in the feature's unit: m, rad).
    pub mean: Vec<f32>,
    /// Per component, the dataset's standard deviation; 1 where that is at
    /// most 1e-6 or not finite, so a constant component is centred but not scaled.
    pub std: Vec<f32>,
}

impl FeatureNorm {
    /// The mean and std of `feature` (`width` components) from the dataset's `meta/stats.json`.
    fn from_stats(ds: &Dataset, feature: &str, width: usize) -> Result<Self> {
        let stats = ds.feature_stats(feature)?;
        if stats.mean.len() != width {
            bail!("meta/stats.json: `{feature}` has {} components, expected {width}", stats.mean.len());
        }
        Ok(Self::of(&stats))
    }

    /// The mean and std of `stats`.
    fn of(stats: &FeatureStats) -> Self {
        let mean = stats.mean.iter().map(|&x| x as f32).collect();
        // A constant component (e.g. an inactive wall parameter) is centred but not scaled.
        let std =
            stats.std.iter().map(|&s| s as f32).map(|s| if s.is_finite() && s > 1e-6 { s } else { 1.0 }).collect();
        Self { mean, std }
    }

    /// The mean and std of one feature over `rows` (its value per frame;
    /// computed as the generator computes `meta/stats.json`). `rows` must not be empty.
    fn of_rows<const N: usize>(rows: &[[f32; N]]) -> Self {
        let wide: Vec<[f64; N]> = rows.iter().map(|r| r.map(f64::from)).collect();
        let refs: Vec<&[f64]> = wide.iter().map(|r| &r[..]).collect();
        Self::of(&FeatureStats::of_rows(&refs))
    }

    /// The same, with every std at least `min`.
    fn with_min_std(mut self, min: f32) -> Self {
        self.std.iter_mut().for_each(|s| *s = s.max(min));
        self
    }

    /// Append `values` standardised to `out`.
    pub fn apply(&self, values: &[f32], out: &mut Vec<f32>) {
        out.extend(values.iter().zip(self.mean.iter().zip(&self.std)).map(|(v, (m, s))| (v - m) / s));
    }

    /// The same for values in `f64` (rounded to `f32` first).
    fn apply_f64(&self, values: &[f64], out: &mut Vec<f32>) {
        out.extend(values.iter().zip(self.mean.iter().zip(&self.std)).map(|(&v, (m, s))| (v as f32 - m) / s));
    }
}

/// Normalisation of every low-dimensional feature the policy reads or predicts.
#[derive(Debug, Clone, PartialEq)]
pub struct Normaliser {
    /// `observation.wall_params` (8 components).
    pub wall_params: FeatureNorm,
    /// `observation.ee_pose` (7: xyz, quaternion); its position part scales
    /// the TCP position input.
    pub ee_pose: FeatureNorm,
    /// `observation.target_pose` (7); its position part scales the target
    /// position input.
    pub target_pose: FeatureNorm,
    /// `observation.state` (6 joint angles, rad), each std at least
    /// [`JOINT_INPUT_MIN_STD_RAD`].
    pub state: FeatureNorm,
    /// `action` (6 joint increments, rad): the scale of the policy's output.
    pub action: FeatureNorm,
}

impl Normaliser {
    /// Read `meta/stats.json` of a dataset.
    pub fn from_dataset(ds: &Dataset) -> Result<Self> {
        Ok(Self {
            wall_params: FeatureNorm::from_stats(ds, WALL_PARAMS, 8)?,
            ee_pose: FeatureNorm::from_stats(ds, EE_POSE, 7)?,
            target_pose: FeatureNorm::from_stats(ds, TARGET_POSE, 7)?,
            state: FeatureNorm::from_stats(ds, STATE, 6)?.with_min_std(JOINT_INPUT_MIN_STD_RAD),
            action: FeatureNorm::from_stats(ds, ACTION, 6)?,
        })
    }

    /// Computed from the frames of `episodes` alone (e.g. a training
    /// partition's), each feature's mean and std over all their frames, the
    /// joints' std at least [`JOINT_INPUT_MIN_STD_RAD`] as in
    /// [`Self::from_dataset`]. Fails if they have no frame.
    pub fn from_frames<'a>(episodes: impl IntoIterator<Item = &'a EpisodeFrames>) -> Result<Self> {
        let mut all = EpisodeFrames::default();
        for e in episodes {
            all.state.extend_from_slice(&e.state);
            all.ee_pose.extend_from_slice(&e.ee_pose);
            all.target_pose.extend_from_slice(&e.target_pose);
            all.wall_params.extend_from_slice(&e.wall_params);
            all.action.extend_from_slice(&e.action);
        }
        if all.state.is_empty() {
            bail!("the normaliser's statistics need at least one frame (the episodes given have none)");
        }
        Ok(Self {
            wall_params: FeatureNorm::of_rows(&all.wall_params),
            ee_pose: FeatureNorm::of_rows(&all.ee_pose),
            target_pose: FeatureNorm::of_rows(&all.target_pose),
            state: FeatureNorm::of_rows(&all.state).with_min_std(JOINT_INPUT_MIN_STD_RAD),
            action: FeatureNorm::of_rows(&all.action),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use bricklay_schema::robot::RobotDescription;

    fn unit(width: usize) -> FeatureNorm {
        FeatureNorm { mean: vec![0.0; width], std: vec![1.0; width] }
    }

    fn norm() -> Normaliser {
        Normaliser { wall_params: unit(8), ee_pose: unit(7), target_pose: unit(7), state: unit(6), action: unit(6) }
    }

    #[test]
    fn every_segment_writes_its_width_and_the_ranges_tile_the_input() {
        let (norm, robot) = (norm(), RobotDescription::irb2600_12_185());
        let q: Joints = [0.1, -0.2, 0.3, 0.0, 0.5, 0.1];
        let target = stored_pose(&[1.2, 0.3, 0.1, 1.0, 0.0, 0.0, 0.0]);
        let state = State::new(&robot, &norm, &q, &target, true);
        let frame = RecordedFrame { wall_params: &[0.5; 8], target_pose: &[1.2, 0.3, 0.1, 1.0, 0.0, 0.0, 0.0] };
        let mut at = 0;
        for s in &SEGMENTS {
            let mut out = Vec::new();
            match s.source {
                Source::Recorded(fill) => fill(&norm, &frame, &mut out),
                Source::State(fill) => fill(&state, &mut out),
            }
            assert_eq!(out.len(), s.width, "{}", s.name);
            assert_eq!(range(s.name), Some(at..at + s.width));
            at += s.width;
        }
        assert_eq!(at, LOW_DIM);
        assert_eq!(LOW_DIM, 42);
        let mut row = Vec::new();
        assemble(&norm, &frame, &state, &mut row);
        assert_eq!(row.len(), LOW_DIM);
        assert_eq!(row[LOW_DIM - 1], 1.0, "the gripper, closed");
        // The same row at the same state again: restating changes nothing.
        let mut again = Vec::new();
        restate(&row, &state, &mut again);
        assert_eq!(again, row);
        // At another state the recorded segments stay, the state ones move.
        let q2: Joints = [0.2, -0.2, 0.3, 0.0, 0.5, 0.1];
        let mut moved = Vec::new();
        restate(&row, &State::new(&robot, &norm, &q2, &target, false), &mut moved);
        let recorded = range("target_pose").unwrap().end;
        assert_eq!(moved[..recorded], row[..recorded]);
        assert_ne!(moved[range("tcp_pose").unwrap()], row[range("tcp_pose").unwrap()]);
        assert_eq!(moved[LOW_DIM - 1], -1.0);
    }

    #[test]
    fn protocols_remove_the_segments_that_carry_the_design() {
        assert!(removed(PolicyInputs::All).is_empty());
        let names = |inputs| -> Vec<&str> {
            SEGMENTS.iter().filter(|s| s.removed_by.contains(&inputs)).map(|s| s.name).collect()
        };
        assert_eq!(names(PolicyInputs::NoDesignParams), ["wall_params", "target_from_tcp"]);
        assert_eq!(names(PolicyInputs::NoDesign), ["wall_params", "target_pose", "target_from_tcp"]);
        assert_eq!(removed(PolicyInputs::NoDesign), [0..8, 8..17, 26..35]);
    }

    #[test]
    fn pose_input_is_position_and_two_rotation_columns_whatever_the_quaternion_sign() {
        let norm = FeatureNorm { mean: vec![1.0; 7], std: vec![2.0; 7] };
        // Tool down at yaw 30°: Rz(30°)·Rx(180°), whose quaternion has w = 0.
        let (c, s) = (15f32.to_radians().cos(), 15f32.to_radians().sin());
        let mut a = Vec::new();
        let mut b = Vec::new();
        pose_input(&norm, &[3.0, 1.0, -1.0, c, s, 0.0, 1e-9], &mut a);
        pose_input(&norm, &[3.0, 1.0, -1.0, -c, -s, 0.0, -1e-9], &mut b);
        let yaw = 30f32.to_radians();
        let expected = [1.0, 0.0, -1.0, yaw.cos(), yaw.sin(), 0.0, yaw.sin(), -yaw.cos(), 0.0];
        for (i, ((x, y), e)) in a.iter().zip(&b).zip(expected).enumerate() {
            assert!((x - e).abs() < 1e-6 && (y - e).abs() < 1e-6, "component {i}: {x}, {y}, expected {e}");
        }
    }
}
