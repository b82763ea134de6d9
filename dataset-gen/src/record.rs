//! Recording one episode: plan the expert trial in the simulator, settle the
//! released brick with physics, render every frame and encode the videos (and,
//! where configured, the lossless 16-bit depth images).

use bricklay_schema::depth_image::{depth_to_mm, DepthImages};
use bricklay_schema::kinematics::Joints;
use bricklay_schema::meta::{GripperDescription, TrialFailure};
use bricklay_schema::robot::RobotDescription;
use bricklay_schema::video::{encode_depth, encode_rgb, EncodedVideo};
use bricklay_schema::{DesignClass, EpisodeFrames, EpisodeInput, EpisodeOutcome, Split};
use bricklay_sim::links::gripper;
use bricklay_sim::physics::{settle, SettleOutcome};
use bricklay_sim::render::{Camera, Renderer};
use bricklay_sim::scene::SceneLayout;
use bricklay_sim::snapshot::{brick_frame_at_tcp, BrickState, SceneSnapshot};
use bricklay_sim::trial::{run_trial, Trial, TrialConfig, TrialError};
use bricklay_sim::wall::{Clearance, WallParams};
use nalgebra::{Isometry3, UnitQuaternion};

use crate::config::GenerationConfig;

/// One task of the dataset, as planned before generation.
#[derive(Debug, Clone, PartialEq)]
pub struct PlannedTask {
    /// Position in the dataset (train, then val, then test).
    pub task_index: u64,
    /// Position in sampling order; every random choice of the task derives from
    /// (seed, generation_index, trial), so splits do not change its trials.
    pub generation_index: u64,
    /// The task's design class.
    pub class: DesignClass,
    /// The wall's design parameters.
    pub wall: WallParams,
    /// The partition the task is in.
    pub split: Split,
    /// How close its bricks stand, against the gripper's clearance.
    pub clearance: Clearance,
}

impl PlannedTask {
    /// The task's readable description (its `task` string).
    pub fn description(&self) -> String {
        let w = &self.wall;
        format!(
            "lay a {} wall of 15 bricks: start ({:.4}, {:.4}) m, rotation {:.3} deg, amplitude {:.4} m, \
             frequency {:.4} 1/m, displacement {:.4} m, rot_offset {:.2} mrad, spacing {:.4} m",
            self.class,
            w.start_x,
            w.start_y,
            w.rotation,
            w.amplitude,
            w.frequency,
            w.displacement,
            w.rot_offset,
            w.spacing
        )
    }
}

/// Everything needed to record episodes, shared by all worker threads.
#[derive(Debug, Clone)]
pub struct Recorder {
    /// The run's seed.
    pub seed: u64,
    /// Where the robot, feeder, wall and camera stand.
    pub layout: SceneLayout,
    /// The robot's kinematics.
    pub robot: RobotDescription,
    /// The gripper's geometry.
    pub gripper: GripperDescription,
    /// The expert motion settings.
    pub trial: TrialConfig,
    /// How released bricks are settled.
    pub settle: bricklay_sim::physics::SettleConfig,
    /// The camera that renders the frames.
    pub camera: Camera,
    /// How depth is quantised into 8-bit codes.
    pub depth: bricklay_schema::camera::DepthQuantisation,
    /// Whether episodes carry the lossless depth images.
    pub depth_png16: bool,
    /// Frames per second.
    pub fps: u32,
}

/// The rendered frames of one episode.
#[derive(Debug, Clone, Default)]
pub struct RenderedFrames {
    /// RGB frames, `width × height × 3` bytes each.
    pub rgb: Vec<Vec<u8>>,
    /// 8-bit depth codes (the GIF).
    pub depth: Vec<Vec<u8>>,
    /// Depth in millimetres (the PNGs); empty unless `depth_png16`.
    pub depth_mm: Vec<Vec<u16>>,
}

/// The short name of a failure's cause, for reports.
pub fn failure_kind(e: &TrialError) -> &'static str {
    match e {
        TrialError::NoSuchBrick { .. } => "no-such-brick",
        TrialError::InvalidConfig { .. } => "invalid-config",
        TrialError::Unreachable { .. } => "unreachable",
        TrialError::Discontinuous { .. } => "ik-discontinuous",
        TrialError::Blocked { .. } => "blocked",
        TrialError::NoFreePlacement { .. } => "no-free-placement",
        TrialError::Planning { .. } => "planning-budget",
    }
}

impl Recorder {
    /// The recorder of a validated config.
    pub fn new(config: &GenerationConfig) -> Self {
        let robot = config.robot().expect("validated config");
        let camera = config.scene.camera(config.image.width, config.image.height);
        let description = config.scene.camera_description(config.image.width, config.image.height);
        let mut trial = config.trial;
        trial.fps = config.fps as f64;
        Self {
            seed: config.seed,
            layout: config.scene,
            robot,
            gripper: gripper(),
            trial,
            settle: config.settle,
            camera,
            depth: description.depth_quantisation,
            depth_png16: config.image.depth_png16,
            fps: config.fps,
        }
    }

    /// Record trial `k` of `task`: an episode, or why there is none.
    pub fn record(&self, task: &PlannedTask, k: usize, renderer: &mut Renderer) -> Result<EpisodeInput, TrialFailure> {
        let fail = |reason: String, attempts: u32| TrialFailure {
            task_index: task.task_index,
            trial: k as u32,
            reason,
            attempts,
        };
        let trial = run_trial(&self.layout, &self.robot, &task.wall, k, self.seed, task.generation_index, &self.trial)
            .map_err(|e| {
                let attempts = if let TrialError::Planning { attempts, .. } = &e { *attempts } else { 1 };
                fail(format!("{}: {e}", failure_kind(&e)), attempts)
            })?;
        let release = trial.release_frame().ok_or_else(|| fail("no release frame in the trial".into(), 1))?;
        let bricks = task.wall.bricks();
        let placed = &bricks[..k];
        // The brick leaves the gripper at the last closed frame's TCP pose; the
        // brick frame has z up where the tool's points down.
        let release_pose = brick_frame_at_tcp(&frame_tcp(&trial, release - 1));
        let settled = settle(placed, &release_pose, &self.settle).map_err(|e| fail(format!("physics: {e}"), 1))?;

        let frames = self.frames(task, &trial);
        let rendered = self.render(&trial, placed, release, &settled, renderer);
        let (rgb, depth, depth_mm) = self.encode(&rendered).map_err(|e| fail(format!("encoding: {e}"), 1))?;
        Ok(EpisodeInput {
            task_index: task.task_index,
            brick_index: k as u32,
            course: bricks[k].course as u32,
            column: bricks[k].column as u32,
            outcome: EpisodeOutcome {
                plan_attempts: trial.stats.attempts,
                plan_iterations: trial.stats.plan.iterations as u32,
                path_length_rad: trial.stats.plan.length as f32,
                settle_displacement_m: settled.displacement as f32,
                settle_yaw_change_deg: settled.yaw_change_deg as f32,
                stable: settled.stable,
            },
            frames,
            rgb,
            depth,
            depth_mm,
        })
    }

    /// The videos (RGB and 8-bit depth GIFs) and, where configured, the
    /// lossless depth images of rendered frames.
    pub fn encode(
        &self,
        rendered: &RenderedFrames,
    ) -> Result<(EncodedVideo, EncodedVideo, Option<DepthImages>), bricklay_schema::SchemaError> {
        let (w, h) = (self.camera.intrinsics.width, self.camera.intrinsics.height);
        let rgb_refs: Vec<&[u8]> = rendered.rgb.iter().map(|f| f.as_slice()).collect();
        let depth_refs: Vec<&[u8]> = rendered.depth.iter().map(|f| f.as_slice()).collect();
        let depth_mm = if self.depth_png16 {
            let refs: Vec<&[u16]> = rendered.depth_mm.iter().map(|f| f.as_slice()).collect();
            Some(DepthImages::encode(w, h, &refs)?)
        } else {
            None
        };
        Ok((encode_rgb(w, h, self.fps, &rgb_refs)?, encode_depth(w, h, self.fps, &depth_refs)?, depth_mm))
    }

    /// Renders the robot at each of `states` (joints and where the brick is),
    /// with `placed` on the wall, as the recorded frames are rendered.
    pub fn render_states(
        &self,
        placed: &[bricklay_sim::wall::BrickPose],
        states: &[(Joints, BrickState)],
        renderer: &mut Renderer,
    ) -> RenderedFrames {
        let mut snapshot = SceneSnapshot::new(&self.layout, placed);
        let mut out = RenderedFrames::default();
        for (q, brick) in states {
            renderer.render(&self.camera, snapshot.at(&self.robot, &self.gripper, q, *brick));
            out.rgb.push(renderer.rgb().to_vec());
            out.depth.push(renderer.depth_codes(&self.depth));
            if self.depth_png16 {
                out.depth_mm.push(renderer.depth().iter().map(|&z| depth_to_mm(z)).collect());
            }
        }
        out
    }

    fn frames(&self, task: &PlannedTask, trial: &Trial) -> EpisodeFrames {
        let params = task.wall.to_array().map(|p| p as f32);
        let mut out = EpisodeFrames::default();
        let f32s = |v: &[f64]| -> Vec<f32> { v.iter().map(|&x| x as f32).collect() };
        for (t, f) in trial.frames.iter().enumerate() {
            let next: &Joints = trial.frames.get(t + 1).map(|n| &n.joints).unwrap_or(&f.joints);
            out.state.push(f.joints.map(|q| q as f32));
            out.action.push(std::array::from_fn(|j| (next[j] - f.joints[j]) as f32));
            let pose = |xyz: &[f64; 3], quat: &[f64; 4]| -> [f32; 7] {
                let v = f32s(&[xyz[0], xyz[1], xyz[2], quat[0], quat[1], quat[2], quat[3]]);
                std::array::from_fn(|i| v[i])
            };
            out.ee_pose.push(pose(&f.tcp_xyz, &f.tcp_quat));
            out.target_pose.push(pose(&f.target_xyz, &f.target_quat));
            out.wall_params.push(params);
            out.gripper.push(if f.gripper_closed { 1.0 } else { 0.0 });
        }
        out
    }

    fn render(
        &self,
        trial: &Trial,
        placed: &[bricklay_sim::wall::BrickPose],
        release: usize,
        settled: &SettleOutcome,
        renderer: &mut Renderer,
    ) -> RenderedFrames {
        let states: Vec<(Joints, BrickState)> = trial
            .frames
            .iter()
            .enumerate()
            .map(|(t, f)| {
                let brick = if f.gripper_closed {
                    BrickState::Carried(frame_tcp(trial, t))
                } else if t >= release {
                    BrickState::Resting(settled.final_pose)
                } else {
                    BrickState::OnFeeder
                };
                (f.joints, brick)
            })
            .collect();
        self.render_states(placed, &states, renderer)
    }
}

fn frame_tcp(trial: &Trial, t: usize) -> Isometry3<f64> {
    let f = &trial.frames[t];
    let [x, y, z, w] = f.tcp_quat;
    Isometry3::from_parts(
        nalgebra::Translation3::new(f.tcp_xyz[0], f.tcp_xyz[1], f.tcp_xyz[2]),
        UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(w, x, y, z)),
    )
}
