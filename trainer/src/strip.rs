//! Frame strips: what a policy saw in one closed-loop rollout, beside the
//! recorded frames of the same trial.
//!
//! [`FrameRecorder`] wraps any [`Controller`] and keeps the images of one of
//! the rollouts it steps (as the policy saw them: the simulator's rendering,
//! quantised and downscaled like the dataset's frames). [`write_strips`] lays
//! them out beside the recording, as figures of the charts crate
//! ([`bricklay_charts::strip`]).

use std::path::Path;

use anyhow::{Context, Result};
use bricklay_schema::kinematics::Joints;

use crate::data::{TrainingData, CHANNELS};
use crate::rollout::{Controller, StepInputs};
use bricklay_schema::files::write_atomic;

use bricklay_charts::strip::strip_steps;

/// A controller that passes every call to `inner` and keeps, step by step,
/// the image of rollout `rollout` (its index in the list the rollout function
/// was given) while it runs.
pub struct FrameRecorder<'a> {
    inner: &'a mut dyn Controller,
    rollout: usize,
    /// `(step, CHANNELS × h × w bytes)`.
    pub frames: Vec<(usize, Vec<u8>)>,
}

impl<'a> FrameRecorder<'a> {
    /// Wrap `inner`, keeping the images of rollout `rollout`.
    pub fn new(inner: &'a mut dyn Controller, rollout: usize) -> Self {
        Self { inner, rollout, frames: Vec::new() }
    }
}

impl Controller for FrameRecorder<'_> {
    fn increments(&mut self, inputs: &StepInputs) -> Result<Vec<Joints>> {
        if let Some(k) = inputs.rollouts.iter().position(|&r| r == self.rollout) {
            let len = inputs.images.len() / inputs.rows.len().max(1);
            // The images are bytes / 255 in f32: rounding gives the bytes back exactly.
            let bytes = inputs.images[k * len..(k + 1) * len].iter().map(|&p| (p * 255.0).round() as u8).collect();
            self.frames.push((inputs.rows[k].1, bytes));
        }
        self.inner.increments(inputs)
    }
}

/// The recorded frames of episode `e` at `steps`.
fn recorded_frames(data: &TrainingData, e: usize, steps: &[usize]) -> Result<Vec<(usize, Vec<u8>)>> {
    let frame = CHANNELS * data.width * data.height;
    let ep = &data.episodes[e];
    steps
        .iter()
        .filter(|&&t| t < ep.len)
        .map(|&t| {
            let mut bytes = vec![0u8; frame];
            ep.pixels
                .read(t * frame, &mut bytes)
                .with_context(|| format!("reading frame {t} of episode {}", ep.episode_index))?;
            Ok((t, bytes))
        })
        .collect()
}

/// A PNG of the RGB channels of `frames` at `steps` (`width × height` each),
/// left to right ([`bricklay_charts::strip::frame_strip_png`]), written atomically.
fn write_strip(path: &Path, frames: &[(usize, Vec<u8>)], steps: &[usize], width: usize, height: usize) -> Result<()> {
    let png = bricklay_charts::strip::frame_strip_png(frames, steps, width, height)
        .with_context(|| format!("drawing {}", path.display()))?;
    Ok(write_atomic(path, &png)?)
}

/// Write the strips of one closed-loop rollout into `out`: `frames-recorded.png`
/// (the dataset's frames of episode `e`), `frames-POLICY.png` for each of
/// `rendered` (what each policy saw), and `frames.md`, a table of them that
/// names the trial, the setting and the steps.
pub fn write_strips(
    out: &Path,
    data: &TrainingData,
    e: usize,
    setting: &str,
    rendered: &[(String, Vec<(usize, Vec<u8>)>)],
) -> Result<()> {
    let ep = &data.episodes[e];
    // A rollout is stepped from frame 0 to T − 2 (its last step leads to frame T − 1).
    let steps = strip_steps(ep.len.saturating_sub(1));
    let (w, h) = (data.width, data.height);
    let setting = bricklay_eval_report::markdown::text(setting);
    let mut md = format!(
        "# Frames of one closed-loop rollout\n\nEpisode {} (task {}, brick {}) at the {setting} setting, {w} × {h} \
         pixels as the policy sees them, at steps {}; grey: the rollout had ended.\n\n| | frames |\n|---|---|\n",
        ep.episode_index,
        ep.task_index,
        ep.brick_index,
        steps.iter().map(|t| t.to_string()).collect::<Vec<_>>().join(", "),
    );
    write_strip(&out.join("frames-recorded.png"), &recorded_frames(data, e, &steps)?, &steps, w, h)?;
    md.push_str("| recorded (dataset) | ![recorded](frames-recorded.png) |\n");
    for (name, frames) in rendered {
        let file = format!("frames-{name}.png");
        write_strip(&out.join(&file), frames, &steps, w, h)?;
        md.push_str(&format!("| {name} (rendered) | ![{name}]({file}) |\n"));
    }
    Ok(write_atomic(&out.join("frames.md"), md.as_bytes())?)
}

#[cfg(test)]
mod tests {
    use super::*;

    struct Zero;
    impl Controller for Zero {
        fn increments(&mut self, inputs: &StepInputs) -> Result<Vec<Joints>> {
            Ok(vec![[0.0; 6]; inputs.rows.len()])
        }
    }

    #[test]
    fn the_recorder_keeps_the_chosen_rollout_only_and_passes_every_call_on() {
        let mut inner = Zero;
        let mut rec = FrameRecorder::new(&mut inner, 1);
        // Two rows of one-pixel 4-channel images: rollouts 0 and 1, then 1 alone, then 0 alone.
        let calls: [(&[f32], &[(usize, usize)], &[usize]); 3] = [
            (&[0.0, 0.0, 0.0, 0.0, 1.0, 0.5, 0.2, 0.0], &[(7, 0), (9, 0)], &[0, 1]),
            (&[10.0 / 255.0, 20.0 / 255.0, 30.0 / 255.0, 0.0], &[(9, 1)], &[1]),
            (&[1.0, 1.0, 1.0, 1.0], &[(7, 2)], &[0]),
        ];
        for (images, rows, rollouts) in calls {
            let (low, joints) = (vec![0.0; rows.len()], vec![[0.0; 6]; rows.len()]);
            let a = rec.increments(&StepInputs { images, low_dim: &low, rows, rollouts, joints: &joints }).unwrap();
            assert_eq!(a.len(), rows.len());
        }
        assert_eq!(rec.frames, vec![(0, vec![255, 128, 51, 0]), (1, vec![10, 20, 30, 0])]);
    }
}
