//! A small synthetic dataset that exercises the whole contract: real metadata
//! (robot, camera, tolerances, design space), tasks with paper-range wall
//! parameters, and episodes whose joint motion and images are simple closed-form
//! functions. It is clearly marked synthetic in its config.
//!
//! It lives in the contract crate so that the writer, the reader and the
//! validator are tested here against data that needs no simulator (the
//! generator's `dataset-gen synthetic` writes it for the Python reader tests).

use std::path::Path;

use crate::camera::{CameraDescription, DepthQuantisation};
use crate::depth_image::DepthImages;
use crate::design::{paper_wall_parameters, DesignClassSpec};
use crate::meta::{
    default_tolerances, BoxPart, BrickDescription, BricklayMeta, FeasibilityReport, Generator, GripperDescription,
    SCHEMA_VERSION,
};
use crate::robot::{PoseXyzQuat, RobotDescription};
use crate::video::{encode_depth, encode_rgb};
use crate::{
    DatasetSpec, DatasetWriter, DesignClass, EpisodeFrames, EpisodeInput, EpisodeOutcome, PartitionRule, Result, Split,
    TaskRow, WriteSummary,
};

/// Size of the synthetic sample.
#[derive(Debug, Clone, Copy)]
pub struct SyntheticOptions {
    /// Number of tasks (designs cycle through the five classes); the last is test and,
    /// from 3 tasks on, the one before it val.
    pub tasks: usize,
    /// Episodes per task (trial k places brick k, so at most 15 make sense).
    pub trials_per_task: usize,
    /// Frames per episode (at least 2: the gripper opens on the last two frames).
    pub frames_per_trial: usize,
    /// Image width (pixels).
    pub width: u32,
    /// Image height (pixels).
    pub height: u32,
    /// Frames per second; must divide 100.
    pub fps: u32,
    /// Roll over to a new data file past this size (bytes).
    pub data_file_bytes: u64,
    /// Also write the lossless 16-bit depth images.
    pub depth_png16: bool,
}

impl Default for SyntheticOptions {
    fn default() -> Self {
        Self {
            tasks: 3,
            trials_per_task: 2,
            frames_per_trial: 12,
            width: 128,
            height: 72,
            fps: 10,
            data_file_bytes: 100_000_000,
            depth_png16: false,
        }
    }
}

fn design(i: usize) -> (DesignClass, [f64; 8]) {
    let class = DesignClass::ALL[i % DesignClass::ALL.len()];
    let t = (i as f64 + 0.5) / 7.0;
    let mut p = [-0.25 + 0.35 * t, 0.9 + 0.2 * t, -100.0 + 110.0 * t, 0.0, 0.2 + 0.3 * t, 0.0, 0.0, 0.06 + 0.05 * t];
    let sampled = class.sampled_parameters();
    if sampled.contains(&"amplitude") {
        p[3] = -0.15 + 0.3 * t;
    }
    if sampled.contains(&"displacement") {
        p[5] = -0.05 + 0.1 * t;
    }
    if sampled.contains(&"rot_offset") {
        p[6] = -200.0 + 400.0 * t;
    }
    (class, p)
}

/// The dataset metadata the synthetic sample uses.
pub fn synthetic_meta(opts: &SyntheticOptions) -> BricklayMeta {
    let mut config = serde_json::json!({
        "synthetic": true,
        "tasks": opts.tasks,
        "trials_per_task": opts.trials_per_task,
        "frames_per_trial": opts.frames_per_trial,
        "image": [opts.width, opts.height],
        "fps": opts.fps,
    });
    if opts.depth_png16 {
        config["depth_png16"] = true.into();
    }
    let camera_pose = PoseXyzQuat { xyz: [0.3, -0.9, 1.6], quat: [0.9238795, 0.0, 0.0, 0.3826834] };
    BricklayMeta {
        schema_version: SCHEMA_VERSION,
        dataset_version: "0.1.0".into(),
        generator: Generator {
            name: "bricklay dataset-gen (synthetic sample)".into(),
            // The workspace's version (every crate shares it).
            version: env!("CARGO_PKG_VERSION").into(),
        },
        seed: 0,
        config,
        robot: RobotDescription::irb2600_12_185(),
        gripper: GripperDescription {
            model: "two-finger parallel gripper (OnRobot 2FGP20 stand-in)".into(),
            parts: vec![BoxPart {
                name: "body".into(),
                size: [0.10, 0.16, 0.12],
                pose: PoseXyzQuat::translation(0.0, 0.0, 0.06),
            }],
            grip_width_m: 0.113,
        },
        brick: BrickDescription::default(),
        camera: CameraDescription::d456(opts.width, opts.height, camera_pose, DepthQuantisation::linear8(0.3, 3.5)),
        tolerances: default_tolerances(),
        wall_parameters: paper_wall_parameters(),
        design_classes: DesignClass::ALL.into_iter().map(DesignClassSpec::from).collect(),
        partition: PartitionRule::default(),
        feasibility: FeasibilityReport {
            tasks: opts.tasks as u64,
            trials_requested: (opts.tasks * opts.trials_per_task) as u64,
            trials_written: (opts.tasks * opts.trials_per_task) as u64,
            ..FeasibilityReport::default()
        },
        shard: None,
        relabelled: Vec::new(),
    }
}

/// Frame `t`'s lossless depth (mm): a floor sloping away from the camera, with no
/// depth (0) in the top four rows.
pub fn depth_mm_frame(opts: &SyntheticOptions, t: usize) -> Vec<u16> {
    let w = opts.width as usize;
    (0..w * opts.height as usize)
        .map(|i| if i / w < 4 { 0 } else { (900 + (i / w) * 25 + i % w + t * 3) as u16 })
        .collect()
}

/// One synthetic episode: trial `trial` of `task`.
pub fn episode(opts: &SyntheticOptions, task: &TaskRow, trial: usize) -> Result<EpisodeInput> {
    let n = opts.frames_per_trial;
    let phase = task.task_index as f32 * 0.7 + trial as f32 * 0.3;
    let q = |t: usize| -> [f32; 6] {
        let s = t as f32 / (n.max(2) - 1) as f32;
        std::array::from_fn(|j| 0.4 * ((j as f32 + 1.0) * 0.5 * s + phase).sin())
    };
    let mut frames = EpisodeFrames::default();
    let params = task.params.map(|p| p as f32);
    for t in 0..n {
        let qt = q(t);
        let next = if t + 1 < n { q(t + 1) } else { qt };
        frames.state.push(qt);
        frames.action.push(std::array::from_fn(|j| next[j] - qt[j]));
        frames.ee_pose.push([1.0 + 0.1 * qt[0], 0.2 * qt[1], 0.5 + 0.1 * qt[2], 1.0, 0.0, 0.0, 0.0]);
        frames.target_pose.push([params[0], params[1], 0.0295 + 0.059 * (trial / 5) as f32, 1.0, 0.0, 0.0, 0.0]);
        frames.wall_params.push(params);
        frames.gripper.push(if t < n - 2 { 1.0 } else { 0.0 });
    }
    let (w, h) = (opts.width as usize, opts.height as usize);
    let rgb: Vec<Vec<u8>> = (0..n)
        .map(|t| {
            let bx = (t * w / n) as isize;
            (0..w * h)
                .flat_map(|i| {
                    let (x, y) = ((i % w) as isize, (i / w) as isize);
                    if (x - bx).abs() < 8 && (y - h as isize / 2).abs() < 5 {
                        [178, 74, 52]
                    } else {
                        [(40 + y * 2) as u8, (60 + y) as u8, (90 + x / 2) as u8]
                    }
                })
                .collect()
        })
        .collect();
    let depth: Vec<Vec<u8>> = (0..n).map(|t| (0..w * h).map(|i| (1 + (i / w) * 200 / h + t) as u8).collect()).collect();
    let rgb_refs: Vec<&[u8]> = rgb.iter().map(|f| f.as_slice()).collect();
    let depth_refs: Vec<&[u8]> = depth.iter().map(|f| f.as_slice()).collect();
    let depth_mm = if opts.depth_png16 {
        let frames: Vec<Vec<u16>> = (0..n).map(|t| depth_mm_frame(opts, t)).collect();
        let refs: Vec<&[u16]> = frames.iter().map(|f| f.as_slice()).collect();
        Some(DepthImages::encode(opts.width, opts.height, &refs)?)
    } else {
        None
    };
    Ok(EpisodeInput {
        task_index: task.task_index,
        brick_index: trial as u32,
        course: (trial / 5) as u32,
        column: (trial % 5) as u32,
        outcome: EpisodeOutcome {
            plan_attempts: 1,
            plan_iterations: 10 + trial as u32,
            path_length_rad: 1.5,
            settle_displacement_m: 0.0,
            settle_yaw_change_deg: 0.0,
            stable: true,
        },
        frames,
        rgb: encode_rgb(opts.width, opts.height, opts.fps, &rgb_refs)?,
        depth: encode_depth(opts.width, opts.height, opts.fps, &depth_refs)?,
        depth_mm,
    })
}

/// The dataset spec of the synthetic sample.
pub fn spec(opts: &SyntheticOptions) -> DatasetSpec {
    let designs: Vec<(DesignClass, [f64; 8])> = (0..opts.tasks).map(design).collect();
    // The last task is the test task, the one before it validation: a sample
    // small enough to commit still has all three partitions.
    let splits: Vec<Split> = (0..opts.tasks)
        .map(|i| match opts.tasks - i {
            1 => Split::Test,
            2 if opts.tasks >= 3 => Split::Val,
            _ => Split::Train,
        })
        .collect();
    let order = PartitionRule::order(&splits);
    let tasks: Vec<TaskRow> = order
        .iter()
        .enumerate()
        .map(|(k, &i)| {
            let (class, params) = designs[i];
            TaskRow {
                task_index: k as u64,
                task: format!(
                    "lay a {class} wall of 15 bricks starting at ({:.3}, {:.3}) m, rotated {:.1} deg",
                    params[0], params[1], params[2]
                ),
                design_class: class,
                split: splits[i],
                params,
            }
        })
        .collect();
    DatasetSpec {
        name: "bricklay-sample".into(),
        license: "apache-2.0".into(),
        robot_type: "abb_irb2600".into(),
        fps: opts.fps,
        chunks_size: 1000,
        data_file_bytes: opts.data_file_bytes,
        meta: synthetic_meta(opts),
        tasks,
        depth_png16: opts.depth_png16,
    }
}

/// Write the synthetic dataset into `out`.
pub fn write_synthetic(out: &Path, opts: &SyntheticOptions) -> Result<WriteSummary> {
    let spec = spec(opts);
    let tasks = spec.tasks.clone();
    let mut writer = DatasetWriter::create(out, spec)?;
    for task in &tasks {
        for trial in 0..opts.trials_per_task {
            writer.add_episode(episode(opts, task, trial)?)?;
        }
    }
    writer.finish()
}
