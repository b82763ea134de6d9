//! `bricklay._bricklay`: the bricklay world as a Python extension module.
//!
//! One class, [`Simulator`]: a dataset's simulated world (or the default
//! preset's) in which one attempt at a time is stepped — the same
//! [`bricklay_sim::closed_loop`] code as the trainer's closed-loop and wall
//! evaluation: renderer and GIF quantisation, edge collision checks, gripper
//! rule, rapier settling. The Gymnasium environment (`bricklay.env`) is
//! written in Python on top of it; this module only converts and checks.
//!
//! * Errors are Python exceptions naming the value and what is allowed
//!   (`ValueError`, `IndexError`); a Rust panic is caught at the boundary and
//!   becomes a `RuntimeError` (the attempt in progress is dropped).
//! * `step` releases the GIL, so environments in threads step in parallel;
//!   [`step_many`] steps several simulators at once, in parallel (what
//!   `bricklay.BricklayVectorEnv` calls).
//! * Images and vectors come back as `bytes` (uint8 pixels, little-endian
//!   float32 vectors) for `numpy.frombuffer`: no copy through Python lists.

#![deny(missing_docs)]

use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::PathBuf;
use std::sync::mpsc::{channel, Sender};
use std::sync::{Arc, Mutex, MutexGuard};

use bricklay_schema::camera::DepthQuantisation;
use bricklay_schema::kinematics::{tcp_pose, to_xyz_quat, Joints};
use bricklay_schema::meta::{default_tolerances, Tolerance};
use bricklay_schema::outcome::{Ending, SettingResult};
use bricklay_schema::robot::RobotDescription;
use bricklay_schema::Dataset;
use bricklay_schema::TaskRow;
use bricklay_schema::{features, paths};
use bricklay_sim::assembly::WallAssembly;
use bricklay_sim::closed_loop::{score, settle_on_design, Attempt, ClosedLoopWorld, Motion};
use bricklay_sim::collision::CollisionWorld;
use bricklay_sim::links::gripper;
use bricklay_sim::physics::SettleConfig;
use bricklay_sim::render::Renderer;
use bricklay_sim::scene::SceneLayout;
use bricklay_sim::snapshot::{brick_frame_at_tcp, SceneSnapshot};
use bricklay_sim::trial::{home_configuration, TrialConfig};
use bricklay_sim::wall::{BrickPose, Param, WallParams, BRICKS};
use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion};
use pyo3::exceptions::{PyIndexError, PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyByteArray, PyDict};

/// The attempt in progress.
struct Current {
    /// The wall's design: brick poses 0..15.
    design: Vec<BrickPose>,
    /// The wall parameters as the dataset stores them (float32).
    params: [f32; 8],
    /// The brick being placed.
    brick: usize,
    /// The TCP target, as the dataset stores it (x, y, z, qx, qy, qz, qw).
    target: [f32; 7],
    attempt: Attempt,
    /// Steps taken.
    steps: usize,
    /// The recorded TCP pose of frame 0, reported until the first step (the
    /// recorded joint state is float32; forward kinematics of it can differ
    /// from the recorded pose in the last bit, or in the quaternion's sign
    /// where w is near 0).
    start_ee_pose: Option<[f32; 7]>,
    /// How it ended, once it has.
    ending: Option<SettingResult>,
    /// Where the released brick came to rest (its brick frame).
    settled: Option<Isometry3<f64>>,
}

/// What changes while stepping.
struct State {
    renderer: Renderer,
    rgb: Vec<u8>,
    depth: Vec<u8>,
    current: Option<Current>,
    /// Whole-wall mode: the wall being built, every brick where it came to rest.
    wall: Option<WallAssembly>,
}

/// A simulated world in which one attempt at a time is stepped.
#[pyclass(module = "bricklay._bricklay", frozen)]
struct Simulator {
    /// The world and its attempt, shared with `step_many`'s worker threads.
    stepper: Arc<Stepper>,
    fps: u32,
    home: Joints,
    dataset: Option<Dataset>,
}

/// What a step needs: the world and the attempt in progress.
struct Stepper {
    world: ClosedLoopWorld,
    state: Mutex<State>,
}

impl std::ops::Deref for Simulator {
    type Target = Stepper;

    fn deref(&self) -> &Stepper {
        &self.stepper
    }
}

fn value_error(e: impl std::fmt::Display) -> PyErr {
    PyValueError::new_err(e.to_string())
}

/// Runs `f`, turning a panic into a `RuntimeError` (and dropping the attempt).
fn guarded<T>(state: &Mutex<State>, what: &str, f: impl FnOnce(&mut State) -> PyResult<T>) -> PyResult<T> {
    let mut guard: MutexGuard<State> = state.lock().unwrap_or_else(|p| p.into_inner());
    match catch_unwind(AssertUnwindSafe(|| f(&mut guard))) {
        Ok(r) => r,
        Err(panic) => {
            guard.current = None;
            guard.wall = None;
            let msg = panic
                .downcast_ref::<String>()
                .cloned()
                .or_else(|| panic.downcast_ref::<&str>().map(|s| s.to_string()))
                .unwrap_or_else(|| "unknown panic".into());
            Err(PyRuntimeError::new_err(format!(
                "bricklay: internal error in {what}: {msg} (the attempt was dropped; call reset)"
            )))
        }
    }
}

/// An `IndexError` unless `brick` is on the wall.
fn check_brick(brick: usize) -> PyResult<()> {
    if brick >= BRICKS {
        return Err(PyIndexError::new_err(format!("brick {brick} is not on the wall (bricks 0..={})", BRICKS - 1)));
    }
    Ok(())
}

fn finite_vector<const N: usize>(name: &str, v: &[f64]) -> PyResult<[f64; N]> {
    if v.len() != N {
        return Err(PyValueError::new_err(format!("{name} has {} entries: it must have {N}", v.len())));
    }
    if let Some((i, x)) = v.iter().enumerate().find(|(_, x)| !x.is_finite()) {
        return Err(PyValueError::new_err(format!("{name}[{i}] = {x}: every entry must be finite")));
    }
    Ok(std::array::from_fn(|i| v[i]))
}

fn pose_f32(iso: &Isometry3<f64>) -> [f32; 7] {
    let (p, q) = to_xyz_quat(iso);
    [p[0], p[1], p[2], q[0], q[1], q[2], q[3]].map(|x| x as f32)
}

fn isometry_of(pose: &[f32; 7]) -> Isometry3<f64> {
    let v = pose.map(|x| x as f64);
    Isometry3::from_parts(
        Translation3::new(v[0], v[1], v[2]),
        UnitQuaternion::from_quaternion(Quaternion::new(v[6], v[3], v[4], v[5])),
    )
}

fn f32_bytes<'py>(py: Python<'py>, values: &[f32]) -> Bound<'py, PyByteArray> {
    let bytes: Vec<u8> = values.iter().flat_map(|v| v.to_le_bytes()).collect();
    PyByteArray::new(py, &bytes)
}

fn tolerance_tuple(t: &Tolerance) -> (String, f64, f64) {
    (t.name.clone(), t.position_mm, t.yaw_deg)
}

impl Simulator {
    fn with_world(world: ClosedLoopWorld, fps: u32, home: Joints, dataset: Option<Dataset>) -> Self {
        let state = State { renderer: world.renderer(), rgb: Vec::new(), depth: Vec::new(), current: None, wall: None };
        Self { stepper: Arc::new(Stepper { world, state: Mutex::new(state) }), fps, home, dataset }
    }

    fn dataset(&self) -> PyResult<&Dataset> {
        self.dataset
            .as_ref()
            .ok_or_else(|| PyValueError::new_err("this world has no dataset (built from wall parameters alone)"))
    }

    /// Task `task` of the dataset, or an `IndexError` naming the tasks there are.
    fn task_row(&self, task: usize) -> PyResult<&TaskRow> {
        let ds = self.dataset()?;
        ds.tasks.get(task).ok_or_else(|| {
            PyIndexError::new_err(format!(
                "task {task} is not in the dataset (it has tasks 0..={})",
                ds.tasks.len().saturating_sub(1)
            ))
        })
    }

    fn tolerance(&self, name: &str) -> PyResult<Tolerance> {
        self.world.tolerances.iter().find(|t| t.name == name).cloned().ok_or_else(|| {
            let names: Vec<&str> = self.world.tolerances.iter().map(|t| t.name.as_str()).collect();
            PyValueError::new_err(format!("tolerance {name:?} is not one of the dataset's settings {names:?}"))
        })
    }
}

#[pymethods]
impl Simulator {
    /// The world a dataset was recorded in: scene, robot, gripper, camera,
    /// depth encoding, physics and tolerance settings from its `meta/`.
    #[staticmethod]
    fn open(path: PathBuf) -> PyResult<Self> {
        // As the trainer does: every file read is the one SHA256SUMS lists.
        let listed = bricklay_schema::checksums::Listed::read(&path).map_err(value_error)?;
        let meta_files = [paths::BRICKLAY, paths::INFO, paths::TASKS, paths::EPISODES, paths::STATS];
        for rel in meta_files {
            listed.verify_one(&path, rel).map_err(value_error)?;
        }
        let ds = Dataset::open(&path).map_err(value_error)?;
        let data_files: std::collections::BTreeSet<String> =
            ds.episodes.iter().map(|e| paths::data_file(e.data_file)).collect();
        for f in &data_files {
            listed.verify_one(&path, f).map_err(value_error)?;
        }
        let fps = ds.info.fps;
        if !(1..=100).contains(&fps) || 100 % fps != 0 {
            return Err(value_error(format!(
                "{}: meta/info.json: `fps` = {fps} (allowed: 1 to 100, dividing 100, as GIF frame delays need)",
                path.display()
            )));
        }
        let world =
            ClosedLoopWorld::from_meta(&ds.meta).map_err(|e| value_error(format!("{}: {e}", path.display())))?;
        let trial: TrialConfig = match ds.meta.config.get("trial") {
            Some(v) => serde_json::from_value(v.clone())
                .map_err(|e| value_error(format!("{}: meta/bricklay.json: `config.trial`: {e}", path.display())))?,
            None => {
                return Err(value_error(format!(
                    "{}: meta/bricklay.json: the recorded config has no `trial` section",
                    path.display()
                )))
            }
        };
        let home = home_configuration(&world.layout, &world.robot, &trial).map_err(value_error)?;
        Ok(Self::with_world(world, fps, home, Some(ds)))
    }

    /// The default preset's world (scene layout, IRB 2600-12/1.85, physics,
    /// the paper's three tolerance settings, 10 fps) at `width × height`.
    #[staticmethod]
    fn default_world(width: u32, height: u32) -> PyResult<Self> {
        if !(16..=4096).contains(&width) || !(16..=4096).contains(&height) {
            return Err(PyValueError::new_err(format!(
                "image size {width} × {height}: each side must be 16–4096 pixels"
            )));
        }
        let layout = SceneLayout::default();
        let robot = layout.robot(RobotDescription::irb2600_12_185());
        let camera = layout.camera(width, height);
        let depth = DepthQuantisation::linear8(layout.depth_near_m, layout.depth_far_m);
        let trial = TrialConfig::default();
        let home = home_configuration(&layout, &robot, &trial).map_err(value_error)?;
        let world = ClosedLoopWorld::new(
            layout,
            robot,
            SettleConfig::default(),
            gripper(),
            camera,
            depth,
            default_tolerances(),
        )
        .map_err(value_error)?;
        Ok(Self::with_world(world, trial.fps as u32, home, None))
    }

    /// Image width (pixels).
    #[getter]
    fn width(&self) -> usize {
        self.world.width
    }

    /// Image height (pixels).
    #[getter]
    fn height(&self) -> usize {
        self.world.height
    }

    /// Frames (steps) per second.
    #[getter]
    fn fps(&self) -> u32 {
        self.fps
    }

    /// The tolerance settings: (name, position mm, yaw deg).
    #[getter]
    fn tolerances(&self) -> Vec<(String, f64, f64)> {
        self.world.tolerances.iter().map(tolerance_tuple).collect()
    }

    /// The grasp rule's figures (mm): the open fingers' gap, how far above the
    /// pick height the gripper closes, how far from the pick point
    /// horizontally, the least height of the brick the fingers must cover;
    /// and the largest tool tilt (deg). See the README's gripper rules.
    #[getter]
    fn grasp(&self) -> std::collections::BTreeMap<&'static str, f64> {
        let g = &self.world.grasp;
        [
            ("open_width_mm", g.open_width_m * 1e3),
            ("close_above_mm", g.close_above_m * 1e3),
            ("reach_mm", g.reach_m * 1e3),
            ("min_contact_mm", g.min_contact_m * 1e3),
            ("max_tilt_deg", g.max_tilt_deg),
        ]
        .into_iter()
        .collect()
    }

    /// The largest joint increment per step (rad): each joint's maximum speed over the frame rate.
    #[getter]
    fn max_increment(&self) -> Vec<f64> {
        self.world.robot.max_joint_speeds.iter().map(|s| s / self.fps as f64).collect()
    }

    /// Joint limits (rad), (min, max) per joint.
    #[getter]
    fn joint_limits(&self) -> Vec<(f64, f64)> {
        self.world.robot.joint_limits.iter().map(|r| (r.min, r.max)).collect()
    }

    /// The home configuration every recorded trial starts from (rad).
    #[getter]
    fn home(&self) -> Vec<f64> {
        self.home.to_vec()
    }

    /// The allowed range of each wall parameter: (name, min, max).
    #[staticmethod]
    fn wall_parameter_ranges() -> Vec<(String, f64, f64)> {
        Param::ALL.iter().map(|p| (p.name().to_string(), p.range().min, p.range().max)).collect()
    }

    /// Number of tasks (wall designs) of the dataset; 0 without one.
    #[getter]
    fn task_count(&self) -> usize {
        self.dataset.as_ref().map_or(0, |d| d.tasks.len())
    }

    /// The dataset's schema version, if built from one.
    #[getter]
    fn schema_version(&self) -> Option<u64> {
        self.dataset.as_ref().map(|d| d.meta.schema_version)
    }

    /// The partition of a task: "train", "val" or "test".
    fn task_split(&self, task: usize) -> PyResult<String> {
        Ok(self.task_row(task)?.split.as_str().to_string())
    }

    /// The 8 wall parameters of a task.
    fn task_params(&self, task: usize) -> PyResult<Vec<f64>> {
        Ok(self.task_row(task)?.params.to_vec())
    }

    /// The recorded episodes as (episode_index, task_index, brick_index, length).
    fn episodes(&self) -> PyResult<Vec<(u64, u64, u32, u64)>> {
        Ok(self.dataset()?.episodes.iter().map(|e| (e.episode_index, e.task_index, e.brick_index, e.length)).collect())
    }

    /// The recorded episode of brick `brick` of task `task` (the first if there
    /// are several): a dict with `episode_index`, `length`, `start` (joint
    /// state of frame 0, float32 values), `target` (the TCP target pose) and
    /// `ee_pose` (the TCP pose of frame 0).
    /// None when the dataset has no such episode.
    fn recorded<'py>(&self, py: Python<'py>, task: usize, brick: usize) -> PyResult<Option<Bound<'py, PyDict>>> {
        let ds = self.dataset()?;
        self.task_row(task)?;
        check_brick(brick)?;
        let Some(row) = ds.episodes.iter().find(|e| e.task_index == task as u64 && e.brick_index as usize == brick)
        else {
            return Ok(None);
        };
        let frames = ds.read_frames(row.episode_index).map_err(value_error)?.frames;
        let (Some(start), Some(target), Some(ee_pose)) =
            (frames.state.first(), frames.target_pose.first(), frames.ee_pose.first())
        else {
            return Err(value_error(format!("episode {} has no frames", row.episode_index)));
        };
        let out = PyDict::new(py);
        out.set_item("episode_index", row.episode_index)?;
        out.set_item("length", row.length)?;
        out.set_item("start", start.map(|x| x as f64).to_vec())?;
        out.set_item("target", target.map(|x| x as f64).to_vec())?;
        out.set_item("ee_pose", ee_pose.map(|x| x as f64).to_vec())?;
        Ok(Some(out))
    }

    /// Starts an attempt at brick `brick` of the wall `params`, from joint
    /// state `start`, aiming the TCP at `target` (x, y, z, qx, qy, qz, qw; by
    /// default the design's place pose), released at the tolerance setting
    /// `tolerance`.
    ///
    /// `wall = False`: bricks 0..brick stand at their design poses (as in the
    /// dataset and the trainer's closed loop). `wall = True`: whole-wall mode —
    /// brick 0 starts a new wall from an empty scene; brick k > 0 continues the
    /// wall being built (it must be the next brick), with every earlier
    /// released brick where it came to rest.
    ///
    /// `start_ee_pose` (the recorded frame 0's `observation.ee_pose`) is what
    /// `observe` reports as the TCP pose until the first step.
    #[pyo3(signature = (params, brick, start, tolerance, target=None, wall=false, start_ee_pose=None))]
    #[allow(clippy::too_many_arguments)]
    fn begin(
        &self,
        params: Vec<f64>,
        brick: usize,
        start: Vec<f64>,
        tolerance: &str,
        target: Option<Vec<f64>>,
        wall: bool,
        start_ee_pose: Option<Vec<f64>>,
    ) -> PyResult<()> {
        let start_ee_pose = checked_pose("start_ee_pose", start_ee_pose)?;
        let target_checked = checked_pose("target", target)?;
        let p: [f64; 8] = finite_vector("wall parameters", &params)?;
        let design_params =
            WallParams::try_from_array(p).map_err(|e| value_error(format!("wall parameters {params:?}: {e}")))?;
        check_brick(brick)?;
        let start: Joints = finite_vector("start", &start)?;
        for (j, (q, r)) in start.iter().zip(&self.world.robot.joint_limits).enumerate() {
            if !(r.min - 1e-6..=r.max + 1e-6).contains(q) {
                return Err(value_error(format!(
                    "start[{j}] = {q} rad: outside joint {}'s limits (allowed: {} to {} rad)",
                    j + 1,
                    r.min,
                    r.max
                )));
            }
        }
        let tolerance = self.tolerance(tolerance)?;
        let design: Vec<BrickPose> = design_params.bricks().to_vec();
        let target: [f32; 7] = match target_checked {
            Some(t) => t,
            None => pose_f32(&SceneLayout::place_pose(&design[brick])),
        };
        let w = &self.world;
        guarded(&self.state, "begin", |state| {
            let (collision, scene): (CollisionWorld, SceneSnapshot) = if wall {
                wall_world(w, state, &design, brick)?
            } else {
                state.wall = None;
                (
                    CollisionWorld::for_trial(&w.layout, &w.robot, &w.gripper, &design, brick),
                    SceneSnapshot::new(&w.layout, &design[..brick]),
                )
            };
            let attempt = Attempt::new(collision, scene, tolerance, start, isometry_of(&target));
            state.current = Some(Current {
                design,
                params: p.map(|x| x as f32),
                brick,
                target,
                attempt,
                steps: 0,
                start_ee_pose,
                ending: None,
                settled: None,
            });
            Ok(())
        })
    }

    /// What the camera and the robot's sensors see now: `(rgb, depth,
    /// vectors)` as `bytearray`s (writable, for `numpy.frombuffer` without a
    /// copy) — rgb `height × width × 3` bytes quantised as the dataset's GIF,
    /// depth `height × width × 3` (the 8-bit code in every channel, as the depth
    /// video decodes), and 29 little-endian float32 values: state (6), ee_pose
    /// (7), target_pose (7), wall_params (8), gripper (1).
    fn observe<'py>(&self, py: Python<'py>) -> PyResult<Observation<'py>> {
        let (w, state) = (&self.world, &self.state);
        let frame = py.detach(|| {
            let mut frame = Frame::for_world(w);
            guarded(state, "observe", |state| observe_into(w, state, frame.out()))?;
            PyResult::Ok(frame)
        })?;
        Ok(frame.into_py(py))
    }

    /// One step by the joint increment `action` (rad, 6 entries, finite),
    /// clipped to ±`max_increment`. Returns None while the attempt goes on, or
    /// how it ended: a dict with `ending` (placed, misplaced, collision,
    /// physics-failed), `success`, `frame`, `error_mm`, `error_yaw_deg`,
    /// `height_mm`, `contact`, `settled_pose` and `clipped`. Releases the GIL.
    fn step<'py>(&self, py: Python<'py>, action: Vec<f64>) -> PyResult<Option<Bound<'py, PyDict>>> {
        let (ended, clipped, _) = self.advance(py, action, false)?;
        ended.map(|r| self.ending_dict(py, &r, clipped)).transpose()
    }

    /// `step` and then `observe` in one call (the GIL released for both):
    /// `(ending or None, rgb, depth, vectors)`.
    #[allow(clippy::type_complexity)]
    fn step_observe<'py>(
        &self,
        py: Python<'py>,
        action: Vec<f64>,
    ) -> PyResult<(Option<Bound<'py, PyDict>>, Bound<'py, PyByteArray>, Bound<'py, PyByteArray>, Bound<'py, PyByteArray>)>
    {
        let (ended, clipped, frame) = self.advance(py, action, true)?;
        let ended = ended.map(|r| self.ending_dict(py, &r, clipped)).transpose()?;
        let (rgb, depth, vectors) = frame.expect("advance observes when asked").into_py(py);
        Ok((ended, rgb, depth, vectors))
    }

    /// How the attempt in progress would be scored if it stopped now without a
    /// release (for truncation): a dict as `step` returns, `ending`
    /// not-grasped or no-release.
    fn unfinished<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let result = guarded(&self.state, "unfinished", |state| {
            let c = state
                .current
                .as_ref()
                .ok_or_else(|| PyRuntimeError::new_err("no attempt in progress: call begin first"))?;
            if let Some(r) = &c.ending {
                return Ok(r.clone());
            }
            let ending = if c.attempt.gripper_closed() { Ending::NoRelease } else { Ending::NotGrasped };
            Ok(SettingResult::unfinished(c.attempt.tolerance(), ending))
        })?;
        self.ending_dict(py, &result, false)
    }

    /// The TCP's closest approach to the target while holding the brick
    /// (mm), and to the pick pose before the grasp (mm), so far.
    fn closest(&self) -> PyResult<(Option<f64>, Option<f64>)> {
        guarded(&self.state, "closest", |state| {
            let c = state
                .current
                .as_ref()
                .ok_or_else(|| PyRuntimeError::new_err("no attempt in progress: call begin first"))?;
            let t = c.attempt.trace();
            Ok((t.closest.map(|(e, _)| e.position_mm), t.closest_to_pick.map(|e| e.position_mm)))
        })
    }

    /// Whole-wall mode: per brick placed so far, (index, settled pose as
    /// x, y, z, qx, qy, qz, qw, came to rest); and whether the wall stands.
    fn wall_state(&self) -> PyResult<(Vec<(usize, Vec<f64>, bool)>, bool)> {
        guarded(&self.state, "wall_state", |state| {
            let Some(wall) = &state.wall else { return Ok((Vec::new(), true)) };
            let bricks = wall
                .bricks()
                .iter()
                .map(|b| (b.index, pose_f32(&b.pose).map(|x| x as f64).to_vec(), b.came_to_rest))
                .collect();
            Ok((bricks, wall.stands()))
        })
    }
}

impl Stepper {
    /// One step by the checked increment `a` and, given `out`, the
    /// observation after it written there; under the state's lock, a panic
    /// caught. Needs no GIL.
    fn step_into(&self, a: &Joints, out: Option<FrameOut<'_>>) -> PyResult<Option<SettingResult>> {
        guarded(&self.state, "step", |state| {
            let ended = step_attempt(&self.world, state, a)?;
            if let Some(out) = out {
                observe_into(&self.world, state, out)?;
            }
            Ok(ended)
        })
    }
}

impl Simulator {
    /// `action` checked (6 finite entries) and clipped to ±`max_increment`:
    /// the increment to take and whether it was clipped.
    fn checked_action(&self, action: &[f64]) -> PyResult<(Joints, bool)> {
        let a: Joints = finite_vector("action", action)?;
        let limits = self.max_increment();
        let clipped = a.iter().zip(&limits).any(|(x, l)| x.abs() > *l);
        Ok((std::array::from_fn(|j| a[j].clamp(-limits[j], limits[j])), clipped))
    }

    /// One step (module docs of `step`), and the observation after it when
    /// `observe`; the GIL is released throughout.
    fn advance(
        &self,
        py: Python<'_>,
        action: Vec<f64>,
        observe: bool,
    ) -> PyResult<(Option<SettingResult>, bool, Option<Frame>)> {
        let (a, clipped) = self.checked_action(&action)?;
        py.detach(|| {
            let mut frame = observe.then(|| Frame::for_world(&self.world));
            let ended = self.step_into(&a, frame.as_mut().map(Frame::out))?;
            Ok((ended, clipped, frame))
        })
    }

    fn ending_dict<'py>(&self, py: Python<'py>, r: &SettingResult, clipped: bool) -> PyResult<Bound<'py, PyDict>> {
        let settled = guarded(&self.state, "ending", |state| {
            Ok(state.current.as_ref().and_then(|c| c.settled).map(|p| pose_f32(&p).map(|x| x as f64).to_vec()))
        })?;
        let d = PyDict::new(py);
        d.set_item("ending", r.ending.as_str())?;
        d.set_item("success", r.success)?;
        d.set_item("tolerance", &r.tolerance)?;
        d.set_item("frame", r.frame)?;
        d.set_item("error_mm", r.error.map(|e| e.position_mm))?;
        d.set_item("error_yaw_deg", r.error.map(|e| e.yaw_deg))?;
        d.set_item("height_mm", r.error.map(|e| e.height_mm))?;
        d.set_item("contact", r.contact.clone())?;
        d.set_item("settled_pose", settled)?;
        d.set_item("clipped", clipped)?;
        Ok(d)
    }
}

/// A pose given from Python (x, y, z, qx, qy, qz, qw) as float32, if given:
/// finite, with a unit quaternion (norm 1 ± 0.01).
fn checked_pose(name: &str, pose: Option<Vec<f64>>) -> PyResult<Option<[f32; 7]>> {
    let Some(p) = pose else { return Ok(None) };
    let p = finite_vector::<7>(name, &p)?.map(|x| x as f32);
    let q = &p[3..];
    let norm = q.iter().map(|x| (*x as f64).powi(2)).sum::<f64>().sqrt();
    if !(0.99..=1.01).contains(&norm) {
        return Err(value_error(format!(
            "{name}: the quaternion {q:?} has norm {norm} (allowed: a unit quaternion, norm 1 ± 0.01)"
        )));
    }
    Ok(Some(p))
}

/// Whole-wall mode: the collision world and scene of brick `brick` of the
/// wall being built (brick 0 starts a new one from `design`); refused unless
/// `brick` is the next brick of that wall.
fn wall_world(
    w: &ClosedLoopWorld,
    state: &mut State,
    design: &[BrickPose],
    brick: usize,
) -> PyResult<(CollisionWorld, SceneSnapshot)> {
    if brick == 0 {
        state.wall = Some(WallAssembly::new(design, &w.settle));
    }
    let assembly = state.wall.as_ref().ok_or_else(|| {
        PyValueError::new_err(format!("brick {brick}: whole-wall mode starts at brick 0 (no wall is being built)"))
    })?;
    if assembly.design() != design {
        return Err(PyValueError::new_err("whole-wall mode: the wall parameters differ from the wall being built"));
    }
    let next = state.current.as_ref().map_or(0, |c| c.brick + 1);
    if brick != 0 && brick != next {
        return Err(PyValueError::new_err(format!("whole-wall mode: brick {brick} is not the next brick ({next})")));
    }
    let collision = assembly.collision_world(&w.layout, &w.robot, &w.gripper, brick).map_err(value_error)?;
    Ok((collision, assembly.snapshot(&w.layout)))
}

/// Rendered RGB (quantised), depth codes (in three channels) and the 29 float32 vector values.
struct Frame(Vec<u8>, Vec<u8>, Vec<f32>);

/// `Simulator.observe`'s return: rgb, depth and vectors as bytes.
type Observation<'py> = (Bound<'py, PyByteArray>, Bound<'py, PyByteArray>, Bound<'py, PyByteArray>);

/// The vector part of an observation: the dataset's features in the order
/// [`observe_into`] writes them, with their widths. Exported to Python as
/// `VECTOR_FEATURES` (the environment splits the vectors by it).
const VECTOR_FEATURES: [(&str, usize); 5] = [
    (features::STATE, 6),
    (features::EE_POSE, 7),
    (features::TARGET_POSE, 7),
    (features::WALL_PARAMS, 8),
    (features::GRIPPER, 1),
];

/// Observation values of one frame: rgb and depth codes `height × width × 3`
/// bytes each, then [`VECTOR_VALUES`] float32 (the widths of [`VECTOR_FEATURES`]).
const VECTOR_VALUES: usize = {
    let mut n = 0;
    let mut i = 0;
    while i < VECTOR_FEATURES.len() {
        n += VECTOR_FEATURES[i].1;
        i += 1;
    }
    n
};

impl Frame {
    /// A zeroed frame of `w`'s image size.
    fn for_world(w: &ClosedLoopWorld) -> Self {
        let pixels = w.width * w.height * 3;
        Frame(vec![0; pixels], vec![0; pixels], vec![0.0; VECTOR_VALUES])
    }

    fn out(&mut self) -> FrameOut<'_> {
        FrameOut { rgb: &mut self.0, depth: &mut self.1, vectors: &mut self.2 }
    }

    fn into_py(self, py: Python<'_>) -> Observation<'_> {
        (PyByteArray::new(py, &self.0), PyByteArray::new(py, &self.1), f32_bytes(py, &self.2))
    }
}

/// Where one observation is written: slices of a [`Frame`], or one
/// environment's rows of a batch (`step_many`).
struct FrameOut<'a> {
    rgb: &'a mut [u8],
    depth: &'a mut [u8],
    vectors: &'a mut [f32],
}

/// What the camera and sensors see of the attempt in progress, written into `out`.
fn observe_into(w: &ClosedLoopWorld, state: &mut State, out: FrameOut<'_>) -> PyResult<()> {
    let State { renderer, rgb, depth, current, .. } = state;
    let c = current.as_mut().ok_or_else(|| PyRuntimeError::new_err("no attempt in progress: call begin first"))?;
    w.observe(renderer, c.attempt.boxes(w), rgb, depth);
    out.rgb.copy_from_slice(rgb);
    // Depth as the dataset's video decodes it: the code in all three channels.
    for (px, &code) in out.depth.chunks_exact_mut(3).zip(depth.iter()) {
        px.fill(code);
    }
    let q = *c.attempt.joints();
    let ee_pose = match c.start_ee_pose.filter(|_| c.steps == 0) {
        Some(recorded) => recorded,
        None => pose_f32(&tcp_pose(&w.robot, &q)),
    };
    let gripper = if c.attempt.gripper_closed() { 1.0 } else { 0.0 };
    // In the order of VECTOR_FEATURES.
    let values = q.iter().map(|&x| x as f32).chain(ee_pose).chain(c.target).chain(c.params).chain([gripper]);
    for (slot, v) in out.vectors.iter_mut().zip(values) {
        *slot = v;
    }
    Ok(())
}

/// One step of the attempt in progress by the (clipped) increment `a`; how it
/// ended, if it did.
fn step_attempt(w: &ClosedLoopWorld, state: &mut State, a: &Joints) -> PyResult<Option<SettingResult>> {
    let State { current, wall, .. } = state;
    let c = current.as_mut().ok_or_else(|| PyRuntimeError::new_err("no attempt in progress: call begin first"))?;
    if c.ending.is_some() {
        return Err(PyRuntimeError::new_err("the attempt has ended: call begin for the next one"));
    }
    c.steps += 1;
    c.attempt.step(w, a, c.steps);
    if !c.attempt.is_done() {
        return Ok(None);
    }
    let motion = c.attempt.trace().motion.clone();
    let settled = match &motion {
        Motion::Released { held, .. } => Some(match wall {
            Some(assembly) => {
                assembly.release(c.brick, &brick_frame_at_tcp(held)).map(|o| o.final_pose).map_err(|e| e.to_string())
            }
            None => settle_on_design(w, &c.design[..c.brick], held).map(|o| o.final_pose),
        }),
        _ => None,
    };
    if let Some(Ok(pose)) = &settled {
        c.attempt.rest_at(*pose);
        c.settled = Some(*pose);
    }
    let design = c.design[c.brick].isometry();
    let result =
        score(c.attempt.tolerance(), &motion, settled.as_ref().map(|r| r.as_ref().map_err(Clone::clone)), &design);
    c.ending = Some(result.clone());
    Ok(Some(result))
}

/// One simulator's step for a worker thread, and where to send its result.
struct Job {
    stepper: Arc<Stepper>,
    action: Joints,
    reply: Sender<PyResult<(Option<SettingResult>, Frame)>>,
}

/// Long-lived threads stepping all but the first simulator of a `step_many`
/// call, one fewer than the cores (the calling thread steps one too). A step
/// takes a fraction of a millisecond: starting threads per call, or a work-
/// stealing pool whose idle workers sleep, costs a good part of that.
struct Workers(Vec<Sender<Job>>);

impl Workers {
    /// Hands `job` to worker `k` (modulo their number).
    fn send(&self, k: usize, job: Job) {
        if let Err(std::sync::mpsc::SendError(job)) = self.0[k % self.0.len()].send(job) {
            let _ = job.reply.send(Err(PyRuntimeError::new_err("bricklay: a stepping thread stopped")));
        }
    }
}

/// How long a waiting thread spins before it sleeps: a vector environment's
/// steps come a fraction of a millisecond apart, and waking a sleeping
/// thread costs tens of microseconds (more in virtual machines).
const SPIN: std::time::Duration = std::time::Duration::from_micros(300);

/// The next message: polled with `poll` for up to [`SPIN`], then waited for
/// with `wait`; None once the other end is gone.
fn spin_then_wait<T>(
    poll: impl Fn() -> Result<T, std::sync::mpsc::TryRecvError>,
    wait: impl FnOnce() -> Option<T>,
) -> Option<T> {
    let start = std::time::Instant::now();
    while start.elapsed() < SPIN {
        match poll() {
            Ok(message) => return Some(message),
            Err(std::sync::mpsc::TryRecvError::Disconnected) => return None,
            Err(std::sync::mpsc::TryRecvError::Empty) => std::hint::spin_loop(),
        }
    }
    wait()
}

/// The worker threads of this process, started on first use — again in a
/// forked child, which has none of its parent's threads.
fn workers() -> Arc<Workers> {
    static WORKERS: Mutex<Option<(u32, Arc<Workers>)>> = Mutex::new(None);
    let mut started = WORKERS.lock().unwrap_or_else(|p| p.into_inner());
    let pid = std::process::id();
    match &*started {
        Some((owner, workers)) if *owner == pid => Arc::clone(workers),
        _ => {
            let workers = Arc::new(start_workers());
            *started = Some((pid, Arc::clone(&workers)));
            workers
        }
    }
}

fn start_workers() -> Workers {
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    Workers(
        (0..cores.saturating_sub(1).max(1))
            .map(|i| {
                let (send, jobs) = channel::<Job>();
                let spawned = std::thread::Builder::new().name(format!("bricklay-step-{i}")).spawn(move || {
                    while let Some(job) = spin_then_wait(|| jobs.try_recv(), || jobs.recv().ok()) {
                        let mut frame = Frame::for_world(&job.stepper.world);
                        let ended = job.stepper.step_into(&job.action, Some(frame.out()));
                        let _ = job.reply.send(ended.map(|e| (e, frame)));
                    }
                });
                // Without the thread, jobs sent to it are answered with an error.
                drop(spawned);
                send
            })
            .collect(),
    )
}

/// `step_many`'s return: per simulator its ending (as `Simulator.step`) or
/// None, and whether its action was clipped; then rgb, depth and vectors of
/// all of them, one after the other.
type BatchStep<'py> = (
    Vec<Option<Bound<'py, PyDict>>>,
    Vec<bool>,
    Bound<'py, PyByteArray>,
    Bound<'py, PyByteArray>,
    Bound<'py, PyByteArray>,
);

/// Steps several simulators at once, each by its own action, in parallel
/// (the first on the calling thread, the others on long-lived worker
/// threads, the GIL released), and observes each after its
/// step: what a vector environment does with one call. `sims` must be
/// distinct and of one image size; `actions[i]` is `sims[i]`'s increment
/// (checked and clipped as in `Simulator.step`; an error names the
/// sub-environment). Returns `(endings, clipped, rgb, depth, vectors)`:
/// `endings[i]` as `Simulator.step` returns, `clipped[i]` whether
/// `actions[i]` exceeded the speed limits, and the
/// observations of every simulator in order, each as `Simulator.observe`'s
/// (rgb `n × height × width × 3` bytes, depth the same, vectors `n × 29`
/// float32). Each simulator's result is what `step_observe` would give: it
/// does not depend on the others or on the thread count.
#[pyfunction]
fn step_many<'py>(py: Python<'py>, sims: Vec<Py<Simulator>>, actions: Vec<Vec<f64>>) -> PyResult<BatchStep<'py>> {
    if sims.len() != actions.len() {
        return Err(PyValueError::new_err(format!(
            "{} simulators and {} actions: give one action per simulator",
            sims.len(),
            actions.len()
        )));
    }
    let sims: Vec<&Simulator> = sims.iter().map(Py::get).collect();
    for (i, s) in sims.iter().enumerate() {
        if sims[..i].iter().any(|t| std::ptr::eq(*s, *t)) {
            return Err(PyValueError::new_err(format!("simulator {i} is given twice: each steps once per call")));
        }
    }
    let (width, height) = sims.first().map_or((0, 0), |s| (s.world.width, s.world.height));
    if let Some(i) = sims.iter().position(|s| (s.world.width, s.world.height) != (width, height)) {
        return Err(PyValueError::new_err(format!(
            "simulator {i} renders {} × {} pixels, simulator 0 {width} × {height}: a batch has one image size",
            sims[i].world.width, sims[i].world.height
        )));
    }
    let checked = sims
        .iter()
        .zip(&actions)
        .enumerate()
        .map(|(i, (s, a))| {
            s.checked_action(a).map_err(|e| PyValueError::new_err(format!("sub-environment {i}: {}", e.value(py))))
        })
        .collect::<PyResult<Vec<_>>>()?;
    let pixels = width * height * 3;
    let n = sims.len();
    let (mut rgb, mut depth, mut vectors) =
        (vec![0u8; n * pixels], vec![0u8; n * pixels], vec![0f32; n * VECTOR_VALUES]);
    let endings: Vec<PyResult<Option<SettingResult>>> = py.detach(|| {
        // The others go to the workers, then this thread steps the first.
        let workers = if n > 1 { Some(workers()) } else { None };
        let replies: Vec<_> = sims
            .iter()
            .zip(&checked)
            .skip(1)
            .enumerate()
            .map(|(k, (s, (a, _)))| {
                let (reply, answer) = channel();
                if let Some(workers) = &workers {
                    workers.send(k, Job { stepper: Arc::clone(&s.stepper), action: *a, reply });
                }
                answer
            })
            .collect();
        let mut results = Vec::with_capacity(n);
        let mut rows =
            rgb.chunks_mut(pixels.max(1)).zip(depth.chunks_mut(pixels.max(1))).zip(vectors.chunks_mut(VECTOR_VALUES));
        if let (Some(s), Some(((rgb, depth), vectors))) = (sims.first(), rows.next()) {
            results.push(s.step_into(&checked[0].0, Some(FrameOut { rgb, depth, vectors })));
        }
        for (answer, ((rgb, depth), vectors)) in replies.into_iter().zip(rows) {
            results.push(match spin_then_wait(|| answer.try_recv(), || answer.recv().ok()) {
                Some(Ok((ended, frame))) => {
                    rgb.copy_from_slice(&frame.0);
                    depth.copy_from_slice(&frame.1);
                    vectors.copy_from_slice(&frame.2);
                    Ok(ended)
                }
                Some(Err(e)) => Err(e),
                None => Err(PyRuntimeError::new_err("bricklay: a stepping thread stopped")),
            });
        }
        results
    });
    let mut out = Vec::with_capacity(n);
    for ((s, (_, clipped)), ended) in sims.iter().zip(&checked).zip(endings) {
        out.push(ended?.map(|r| s.ending_dict(py, &r, *clipped)).transpose()?);
    }
    let clipped = checked.iter().map(|(_, c)| *c).collect();
    Ok((out, clipped, PyByteArray::new(py, &rgb), PyByteArray::new(py, &depth), f32_bytes(py, &vectors)))
}

/// The extension module.
#[pymodule]
fn _bricklay(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<Simulator>()?;
    m.add_function(wrap_pyfunction!(step_many, m)?)?;
    m.add("BRICKS", BRICKS)?;
    m.add("VECTOR_FEATURES", VECTOR_FEATURES.to_vec())?;
    m.add("SUPPORTED_SCHEMA_VERSIONS", bricklay_schema::meta::SUPPORTED_SCHEMA_VERSIONS.to_vec())?;
    Ok(())
}
