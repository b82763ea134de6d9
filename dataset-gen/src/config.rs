//! Generation configs: the presets (`tiny`, `small`, `paper`), TOML files, and
//! validation that names the field, the value and the allowed range before any
//! file is written. `--print-config` prints the effective config as TOML; that
//! TOML passed back with `--config` gives the same dataset.

use bricklay_schema::meta::{default_tolerances, Tolerance};
use bricklay_schema::PartitionRule;
use bricklay_sim::physics::SettleConfig;
use bricklay_sim::scene::SceneLayout;
use bricklay_sim::trial::TrialConfig;
use serde::{Deserialize, Serialize};

/// Image size of the rendered frames, and which depth encodings are written.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ImageConfig {
    /// Width of the rendered frames (pixels).
    pub width: u32,
    /// Height of the rendered frames (pixels).
    pub height: u32,
    /// Also store every frame's depth losslessly, as a 16-bit PNG in millimetres
    /// (`observation.images.depth_mm`). Off by default; written to configs only
    /// when on, so datasets without it keep their bytes.
    #[serde(default, skip_serializing_if = "is_false")]
    pub depth_png16: bool,
}

fn is_false(b: &bool) -> bool {
    !*b
}

/// Everything that determines a dataset (with the generator version).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GenerationConfig {
    /// Dataset name, used in the dataset card.
    pub name: String,
    /// The publisher's semantic version of the dataset.
    pub dataset_version: String,
    /// Licence identifier written into the dataset card.
    pub license: String,
    /// The random seed every sampled choice derives from (with task and trial).
    pub seed: u64,
    /// Number of tasks (wall designs), balanced over the five design classes.
    pub tasks: usize,
    /// Trials per task; trial k places brick k (1–15).
    pub trials_per_task: usize,
    /// Frames per second; must divide 100 (GIF delays are whole centiseconds).
    pub fps: u32,
    /// Frame size and depth encodings.
    pub image: ImageConfig,
    /// Robot model: `irb2600-12/1.85` or `irb2600-12/1.65`.
    pub robot_model: String,
    /// A data file is closed past this size (MB).
    pub data_file_mb: u64,
    /// Files per chunk folder.
    pub chunks_size: u64,
    /// How tasks are split into train, validation and test.
    pub partition: PartitionRule,
    /// Where the robot, feeder, wall and camera stand.
    pub scene: SceneLayout,
    /// The tolerance settings placements are scored at (the paper's three by default).
    pub tolerances: Vec<Tolerance>,
    /// The expert motion (speeds, approach heights, planner budget, retries).
    pub trial: TrialConfig,
    /// How released bricks are settled (rapier).
    pub settle: SettleConfig,
}

/// Most IK solutions along one straight line of a trial.
pub const MAX_IK_STEPS_PER_LINE: f64 = 1e6;
/// Most bytes of rendered frames one episode holds in memory before encoding.
pub const MAX_EPISODE_MEMORY_BYTES: f64 = 2e9;
/// Most bytes a dataset may be estimated to take (see [`Work::dataset_bytes`]).
pub const MAX_DATASET_BYTES: f64 = 1e13;

/// The work a config implies (upper estimates; the presets' real episodes have
/// about 60 frames where this says 85).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Work {
    /// Frames of the straight Cartesian lines at `trial.cartesian_speed`.
    pub line_frames: f64,
    /// Frames of joint-space motion at `trial.speed_fraction` of the joint speeds.
    pub joint_frames: f64,
    /// Frames held still at the grasp and the release.
    pub dwell_frames: f64,
    /// Frames of one episode: lines, joint motion and dwells together.
    pub frames_per_episode: f64,
    /// IK solutions along the longest straight line (`trial.cartesian_step`).
    pub ik_steps_per_line: f64,
    /// Bytes of rendered frames one episode holds in memory before encoding.
    pub episode_memory_bytes: f64,
    /// The dataset on disk: every frame's row and a quarter of its raw image bytes.
    pub dataset_bytes: f64,
}

/// A number readably: integers as they are up to a million, otherwise three
/// significant digits (`1.00e-12`, `2.50e6`).
pub fn readable(v: f64) -> String {
    if v == v.trunc() && v.abs() < 1e6 {
        format!("{v}")
    } else if (1e-3..1e6).contains(&v.abs()) {
        let s = format!("{v:.4}");
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    } else {
        format!("{v:.2e}")
    }
}

/// The dotted path of the first non-finite number (`null` once serialised).
fn non_finite(v: &serde_json::Value, path: &str) -> Option<String> {
    let join = |k: &str| if path.is_empty() { k.to_string() } else { format!("{path}.{k}") };
    match v {
        serde_json::Value::Null => Some(path.to_string()),
        serde_json::Value::Object(m) => m.iter().find_map(|(k, x)| non_finite(x, &join(k))),
        serde_json::Value::Array(a) => a.iter().enumerate().find_map(|(i, x)| non_finite(x, &format!("{path}[{i}]"))),
        _ => None,
    }
}

/// The TOML text of one field (`scene.depth_far_m` → `inf`), for messages.
fn toml_value(config: &GenerationConfig, field: &str) -> Option<String> {
    let value = toml::Value::try_from(config).ok()?;
    let mut v = &value;
    for part in field.split('.') {
        let (name, index) = match part.split_once('[') {
            Some((n, i)) => (n, i.trim_end_matches(']').parse::<usize>().ok()),
            None => (part, None),
        };
        v = v.get(name)?;
        if let Some(i) = index {
            v = v.get(i)?;
        }
    }
    Some(v.to_string())
}

/// A named preset.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Preset {
    /// 10 tasks × 15 trials (at least one test task): seconds, for tests and CI.
    Tiny,
    /// 40 tasks × 15 trials.
    Small,
    /// 100 tasks × 15 trials at 64 × 36 pixels, 10 test walls: the main job's
    /// preset (`scripts/pipeline.sh`). It generates in seconds, and a policy
    /// trained on it for a few minutes on 2 cores places bricks on its unseen
    /// walls (README, "The main job").
    Quick,
    /// The paper's 400 tasks × 15 trials = 6,000 episodes.
    Paper,
}

impl Preset {
    /// The preset's full generation config.
    pub fn config(self) -> GenerationConfig {
        let (name, tasks) = match self {
            Preset::Tiny => ("bricklay-tiny", 10),
            Preset::Small => ("bricklay-small", 40),
            Preset::Quick => ("bricklay-quick", 100),
            Preset::Paper => ("bricklay-paper", 400),
        };
        GenerationConfig {
            name: name.into(),
            dataset_version: "1.0.0".into(),
            license: "apache-2.0".into(),
            seed: 0,
            tasks,
            trials_per_task: 15,
            fps: 10,
            image: if self == Preset::Quick {
                ImageConfig { width: 64, height: 36, depth_png16: false }
            } else {
                ImageConfig { width: 128, height: 72, depth_png16: false }
            },
            robot_model: "irb2600-12/1.85".into(),
            data_file_mb: 100,
            chunks_size: 1000,
            // 5 % of the tiny preset's 10 tasks would round to no test task.
            // The quick preset's 10 test walls × 10 rollouts make 100 rollouts a setting.
            partition: if matches!(self, Preset::Tiny | Preset::Quick) {
                PartitionRule { test_fraction: 0.1, ..PartitionRule::default() }
            } else {
                PartitionRule::default()
            },
            scene: SceneLayout::default(),
            tolerances: default_tolerances(),
            trial: TrialConfig::default(),
            settle: SettleConfig::default(),
        }
    }
}

/// A config value that is out of range: the workspace's one config-error
/// type, shared with the trainer.
pub use bricklay_schema::ConfigError;

fn bad(field: &str, value: impl std::fmt::Display, allowed: impl Into<String>) -> ConfigError {
    ConfigError::new(field, value, allowed)
}

impl GenerationConfig {
    /// Parse a TOML config. Unknown keys and missing keys are errors.
    pub fn from_toml(text: &str) -> Result<Self, String> {
        toml::from_str(text).map_err(|e| e.to_string())
    }

    /// The config as TOML.
    pub fn to_toml(&self) -> String {
        toml::to_string(self).expect("configs serialise to TOML")
    }

    /// Check every value against its allowed range, then the work the values
    /// imply together ([`GenerationConfig::check_work`]).
    pub fn validate(&self) -> Result<(), ConfigError> {
        self.validate_fields()?;
        self.check_work()
    }

    fn validate_fields(&self) -> Result<(), ConfigError> {
        self.validate_sizes()?;
        self.validate_partition()?;
        self.validate_tolerances()?;
        self.validate_scene()?;
        self.validate_trial()?;
        self.validate_reach()
    }

    /// Finite numbers; counts, frame rate, image size, robot, version and file sizes in range.
    fn validate_sizes(&self) -> Result<(), ConfigError> {
        // NaN and ±∞ would be written as `null` into meta/bricklay.json.
        let value = serde_json::to_value(self).expect("configs serialise");
        if let Some(field) = non_finite(&value, "") {
            let v = toml_value(self, &field).unwrap_or_else(|| "nan or inf".into());
            return Err(bad(&field, v, "a finite number"));
        }
        if self.tasks == 0 || self.tasks > 100_000 {
            return Err(bad("tasks", self.tasks, "1 ..= 100000"));
        }
        if self.trials_per_task == 0 || self.trials_per_task > 15 {
            return Err(bad("trials_per_task", self.trials_per_task, "1 ..= 15 (a wall has 15 bricks)"));
        }
        if self.fps == 0 || 100 % self.fps != 0 {
            return Err(bad("fps", self.fps, "a divisor of 100: 1, 2, 4, 5, 10, 20, 25, 50 or 100"));
        }
        for (field, v) in [("image.width", self.image.width), ("image.height", self.image.height)] {
            if !(8..=1280).contains(&v) {
                return Err(bad(field, v, "8 ..= 1280 pixels"));
            }
        }
        if self.robot().is_none() {
            return Err(bad("robot_model", &self.robot_model, "`irb2600-12/1.85` or `irb2600-12/1.65`"));
        }
        if !bricklay_schema::meta::is_semver(&self.dataset_version) {
            return Err(bad("dataset_version", &self.dataset_version, "a semantic version MAJOR.MINOR.PATCH"));
        }
        if self.data_file_mb == 0 {
            return Err(bad("data_file_mb", self.data_file_mb, "at least 1"));
        }
        if self.chunks_size == 0 {
            return Err(bad("chunks_size", self.chunks_size, "at least 1"));
        }
        Ok(())
    }

    /// Fractions in range, and at least one train task.
    fn validate_partition(&self) -> Result<(), ConfigError> {
        let p = &self.partition;
        if !(0.0..1.0).contains(&p.test_fraction) {
            return Err(bad("partition.test_fraction", p.test_fraction, "[0, 1)"));
        }
        if !(0.0..1.0).contains(&p.val_fraction) {
            return Err(bad("partition.val_fraction", p.val_fraction, "[0, 1)"));
        }
        // The trainer meta-trains on the train tasks: there must be one.
        let splits = p.assign(&vec![bricklay_schema::DesignClass::Straight; self.tasks]);
        let count = |s: bricklay_schema::Split| splits.iter().filter(|x| **x == s).count();
        let (train, val, test) = (
            count(bricklay_schema::Split::Train),
            count(bricklay_schema::Split::Val),
            count(bricklay_schema::Split::Test),
        );
        if train == 0 {
            return Err(bad(
                "partition.test_fraction / val_fraction",
                format!("{} / {}", p.test_fraction, p.val_fraction),
                format!(
                    "lower fractions, so that at least one of the {} tasks trains (these leave no train task: \
                     {test} test, {val} val; val_fraction is a share of the non-test tasks)",
                    self.tasks
                ),
            ));
        }
        Ok(())
    }

    /// 1 to 16 settings with unique names and positive tolerances.
    fn validate_tolerances(&self) -> Result<(), ConfigError> {
        if self.tolerances.is_empty() || self.tolerances.len() > 16 {
            return Err(bad(
                "tolerances",
                format!("{} settings", self.tolerances.len()),
                "1 to 16 tolerance settings (the default: the paper's strict, medium, relaxed, and fine)",
            ));
        }
        for (i, t) in self.tolerances.iter().enumerate() {
            if !bricklay_schema::meta::is_setting_name(&t.name) || self.tolerances[..i].iter().any(|u| u.name == t.name)
            {
                return Err(bad(
                    &format!("tolerances[{i}].name"),
                    format!("{:?}", t.name),
                    "1 to 32 ASCII letters, digits, `-` or `_`, unique among the settings",
                ));
            }
            if !(t.position_mm > 0.0 && t.position_mm.is_finite()) {
                return Err(bad(&format!("tolerances[{i}].position_mm"), t.position_mm, "a positive number (mm)"));
            }
            if !(t.yaw_deg > 0.0 && t.yaw_deg <= 180.0) {
                return Err(bad(&format!("tolerances[{i}].yaw_deg"), t.yaw_deg, "(0, 180] degrees"));
            }
        }
        Ok(())
    }

    /// The depth range, the feeder's yaw, coordinates within ±20 m and a camera that looks somewhere.
    fn validate_scene(&self) -> Result<(), ConfigError> {
        let s = &self.scene;
        if !(s.depth_near_m > 0.0 && s.depth_far_m > s.depth_near_m && s.depth_far_m <= 100.0) {
            return Err(bad(
                "scene.depth_near_m / depth_far_m",
                format!("{} / {}", s.depth_near_m, s.depth_far_m),
                "0 < near < far <= 100 (m)",
            ));
        }
        if s.feeder_yaw_deg.abs() > 360.0 {
            return Err(bad("scene.feeder_yaw_deg", s.feeder_yaw_deg, "-360 ..= 360 degrees"));
        }
        for (field, v) in [
            ("scene.robot_base", s.robot_base),
            ("scene.feeder_pick", s.feeder_pick),
            ("scene.camera_eye", s.camera_eye),
            ("scene.camera_target", s.camera_target),
        ] {
            if v.iter().any(|x| !x.is_finite() || x.abs() > 20.0) {
                return Err(bad(field, format!("{v:?}"), "finite coordinates within ±20 m"));
            }
        }
        let sight = nalgebra::Vector3::from(s.camera_target) - nalgebra::Vector3::from(s.camera_eye);
        if sight.norm() < 0.1 {
            return Err(bad(
                "scene.camera_target",
                format!("{:?}", s.camera_target),
                format!("a point at least 0.1 m from scene.camera_eye {:?} (the camera looks at it)", s.camera_eye),
            ));
        }
        if sight.normalize().z.abs() > 0.999 {
            return Err(bad(
                "scene.camera_target",
                format!("{:?}", s.camera_target),
                format!(
                    "a point not straight above or below scene.camera_eye {:?} (there the image's up direction is \
                     undefined)",
                    s.camera_eye
                ),
            ));
        }
        Ok(())
    }

    /// The trial's frame rate, the simulator's own checks and the planner's limits.
    fn validate_trial(&self) -> Result<(), ConfigError> {
        if self.trial.fps != self.fps as f64 {
            return Err(bad("trial.fps", self.trial.fps, format!("{} (the same as fps)", self.fps)));
        }
        self.trial
            .validate()
            .map_err(|e| bad("trial", "(the table)", format!("what the simulator accepts; it says: {e}")))?;
        self.settle
            .validate()
            .map_err(|e| bad("settle", "(the table)", format!("what the simulator accepts; it says: {e}")))?;
        let pl = &self.trial.planner;
        for (field, v, max) in [
            ("trial.planner.max_iterations", pl.max_iterations, 10_000_000),
            ("trial.planner.max_nodes", pl.max_nodes, 1_000_000),
            ("trial.planner.smoothing_iterations", pl.smoothing_iterations, 100_000),
            ("trial.max_attempts", self.trial.max_attempts as usize, 100),
        ] {
            if v > max {
                return Err(bad(field, v, format!("at most {max}")));
            }
        }
        Ok(())
    }

    /// The feeder must be reachable with the tool down, or no trial can start.
    fn validate_reach(&self) -> Result<(), ConfigError> {
        let s = &self.scene;
        let robot = self.robot().expect("checked above");
        let ik = bricklay_sim::ik::IkSolver::new(&robot);
        if ik.solve_within_limits(&s.pick_pose()).is_err() {
            return Err(bad(
                "scene.robot_base / scene.feeder_pick",
                format!("{:?} / {:?}", s.robot_base, s.feeder_pick),
                format!(
                    "a base and a feeder from which the robot reaches the brick on the feeder with the tool down \
                     (from these it cannot reach it at yaw {} deg; the default layout is robot_base = {:?}, \
                     feeder_pick = {:?})",
                    s.feeder_yaw_deg,
                    SceneLayout::default().robot_base,
                    SceneLayout::default().feeder_pick
                ),
            ));
        }
        Ok(())
    }

    /// An upper estimate of the work this config implies, per episode and for
    /// the whole dataset; see [`Work`].
    pub fn work(&self) -> Work {
        let t = &self.trial;
        let fps = self.fps as f64;
        // Straight lines: home down to the pre-grasp pose, the grasp descent and
        // the lift, the place descent and the retreat.
        let line_m = (t.home_height - t.grasp_approach) + 2.0 * t.grasp_approach + t.place_approach + t.retreat;
        let longest_line_m =
            (t.home_height - t.grasp_approach).max(t.grasp_approach).max(t.place_approach).max(t.retreat);
        // Joint-space motion: at most a full turn of the slowest joint at the
        // configured fraction of its speed (the transit from feeder to wall is
        // well under half a turn).
        let robot = self.robot().unwrap_or_else(bricklay_schema::robot::RobotDescription::irb2600_12_185);
        let slowest = robot.max_joint_speeds.iter().copied().fold(f64::INFINITY, f64::min);
        let line_frames = line_m / t.cartesian_speed * fps;
        let joint_frames = std::f64::consts::TAU / (t.speed_fraction * slowest) * fps;
        let dwell_frames = 2.0 * t.dwell_frames.max(1) as f64;
        let frames_per_episode = line_frames + joint_frames + dwell_frames;
        let pixels = self.image.width as f64 * self.image.height as f64;
        // Rendered frames wait in memory until the episode is encoded: RGB and
        // 8-bit depth, and the millimetres where kept.
        let pixel_bytes = if self.image.depth_png16 { 6.0 } else { 4.0 };
        let episode_memory_bytes = frames_per_episode * pixels * pixel_bytes;
        let episodes = (self.tasks * self.trials_per_task) as f64;
        // On disk: a frame row and, conservatively, a quarter of the raw image bytes.
        let dataset_bytes = episodes * frames_per_episode * (200.0 + pixels * pixel_bytes / 4.0);
        Work {
            line_frames,
            joint_frames,
            dwell_frames,
            frames_per_episode,
            ik_steps_per_line: longest_line_m / t.cartesian_step,
            episode_memory_bytes,
            dataset_bytes,
        }
    }

    /// Refuse values that pass their own ranges but together ask for more work
    /// than is sensible: too many frames per episode (beyond what `validate`
    /// accepts), IK steps per straight line, memory per episode or bytes per
    /// dataset. The error names the field that contributes most and the range
    /// that would fit, the other values kept.
    pub fn check_work(&self) -> Result<(), ConfigError> {
        let w = self.work();
        let t = &self.trial;
        if w.ik_steps_per_line > MAX_IK_STEPS_PER_LINE {
            let longest = w.ik_steps_per_line * t.cartesian_step;
            return Err(bad(
                "trial.cartesian_step",
                readable(t.cartesian_step),
                format!(
                    "at least {} m (this step means {} IK solutions along a {longest:.3} m line; at most {} allowed)",
                    readable(longest / MAX_IK_STEPS_PER_LINE),
                    readable(w.ik_steps_per_line),
                    readable(MAX_IK_STEPS_PER_LINE)
                ),
            ));
        }
        let max_frames = bricklay_schema::bounded::MAX_EPISODE_FRAMES as f64;
        if w.frames_per_episode > max_frames {
            let why = format!(
                "with the rest of this config this value means about {} frames per episode; at most {} allowed",
                readable(w.frames_per_episode),
                readable(max_frames)
            );
            let (others_line, others_joint, others_dwell) =
                (w.joint_frames + w.dwell_frames, w.line_frames + w.dwell_frames, w.line_frames + w.joint_frames);
            let room = |others: f64| (max_frames - others).max(1.0);
            let err = if w.dwell_frames >= w.line_frames && w.dwell_frames >= w.joint_frames {
                bad(
                    "trial.dwell_frames",
                    t.dwell_frames,
                    format!("at most {} ({why})", (room(others_dwell) / 2.0).floor()),
                )
            } else if w.line_frames >= w.joint_frames {
                let speed = w.line_frames * t.cartesian_speed / room(others_line);
                bad(
                    "trial.cartesian_speed",
                    readable(t.cartesian_speed),
                    format!("at least {} m/s ({why})", readable(speed)),
                )
            } else {
                let f = w.joint_frames * t.speed_fraction / room(others_joint);
                bad("trial.speed_fraction", readable(t.speed_fraction), format!("[{}, 1] ({why})", readable(f)))
            };
            return Err(err);
        }
        if w.episode_memory_bytes > MAX_EPISODE_MEMORY_BYTES {
            return Err(bad(
                "image.width x image.height",
                format!("{} x {}", self.image.width, self.image.height),
                format!(
                    "a smaller image (with about {} frames per episode this one means {} of rendered frames in memory \
                     per episode; at most {} allowed)",
                    readable(w.frames_per_episode),
                    bricklay_schema::bounded::human_bytes(w.episode_memory_bytes as u64),
                    bricklay_schema::bounded::human_bytes(MAX_EPISODE_MEMORY_BYTES as u64)
                ),
            ));
        }
        if w.dataset_bytes > MAX_DATASET_BYTES {
            return Err(bad(
                "tasks",
                self.tasks,
                format!(
                    "fewer tasks (with {} trials of about {} frames of {} x {} these mean up to {}; at most {} allowed)",
                    self.trials_per_task,
                    readable(w.frames_per_episode),
                    self.image.width,
                    self.image.height,
                    bricklay_schema::bounded::human_bytes(w.dataset_bytes as u64),
                    bricklay_schema::bounded::human_bytes(MAX_DATASET_BYTES as u64)
                ),
            ));
        }
        Ok(())
    }

    /// The robot description of `robot_model`, at the scene's base.
    pub fn robot(&self) -> Option<bricklay_schema::robot::RobotDescription> {
        let model = match self.robot_model.as_str() {
            "irb2600-12/1.85" => bricklay_schema::robot::RobotDescription::irb2600_12_185(),
            "irb2600-12/1.65" => bricklay_schema::robot::RobotDescription::irb2600_12_165(),
            _ => return None,
        };
        Some(self.scene.robot(model))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The closed-loop world of a dataset is read back from its recorded
    /// config by `bricklay_sim::closed_loop::RecordedWorld`: the sections must be
    /// there under the names it reads.
    #[test]
    fn the_recorded_config_gives_the_world_back() {
        for preset in [Preset::Tiny, Preset::Quick] {
            let c = preset.config();
            let world =
                bricklay_sim::closed_loop::RecordedWorld::from_config(&serde_json::to_value(&c).unwrap()).unwrap();
            assert_eq!((world.scene, world.settle), (c.scene, c.settle));
        }
    }

    #[test]
    fn presets_are_valid_and_round_trip_through_toml() {
        for preset in [Preset::Tiny, Preset::Small, Preset::Quick, Preset::Paper] {
            let c = preset.config();
            c.validate().unwrap();
            assert_eq!(GenerationConfig::from_toml(&c.to_toml()).unwrap(), c);
        }
        assert_eq!(Preset::Paper.config().tasks * Preset::Paper.config().trials_per_task, 6000);
    }

    #[test]
    fn bad_values_name_the_field_value_and_range() {
        let mut c = Preset::Tiny.config();
        c.fps = 30;
        let e = c.validate().unwrap_err();
        assert_eq!((e.field.as_str(), e.value.as_str()), ("fps", "30"));
        assert_eq!(
            e.to_string(),
            "`fps` = 30 is out of range (allowed: a divisor of 100: 1, 2, 4, 5, 10, 20, 25, 50 or 100)"
        );
        let mut c = Preset::Tiny.config();
        c.tasks = 0;
        assert_eq!(c.validate().unwrap_err().field, "tasks");
        let mut c = Preset::Tiny.config();
        c.trials_per_task = 16;
        assert_eq!(c.validate().unwrap_err().field, "trials_per_task");
    }

    #[test]
    fn depth_png16_round_trips_and_is_absent_when_off() {
        let mut c = Preset::Tiny.config();
        assert!(!c.to_toml().contains("depth_png16"));
        c.image.depth_png16 = true;
        let text = c.to_toml();
        assert!(text.contains("depth_png16 = true"), "{text}");
        assert_eq!(GenerationConfig::from_toml(&text).unwrap(), c);
        let off = text.replace("depth_png16 = true", "depth_png16 = false");
        assert!(!GenerationConfig::from_toml(&off).unwrap().image.depth_png16);
    }

    /// The work estimate is an upper estimate of the presets' real episodes
    /// (about 57 frames), far inside the limits, and grows with each knob.
    #[test]
    fn work_estimates_bound_the_presets_and_name_the_knob() {
        let c = Preset::Paper.config();
        let w = c.work();
        assert!((60.0..120.0).contains(&w.frames_per_episode), "{w:?}");
        assert!(w.dataset_bytes < MAX_DATASET_BYTES && w.episode_memory_bytes < MAX_EPISODE_MEMORY_BYTES);
        let mut slow = c.clone();
        slow.trial.dwell_frames = 10_000;
        let e = slow.validate().unwrap_err();
        assert_eq!((e.field.as_str(), e.value.as_str()), ("trial.dwell_frames", "10000"));
        assert!(e.allowed.starts_with("at most 9961 ("), "{e}");
        assert!(e.allowed.ends_with(" frames per episode; at most 20000 allowed)"), "{e}");
        // The bound given is one that passes.
        slow.trial.dwell_frames = 9_961;
        slow.validate().unwrap();
        let mut big = c.clone();
        big.tasks = 100_000;
        big.image = ImageConfig { width: 1280, height: 720, depth_png16: true };
        assert_eq!(big.validate().unwrap_err().field, "tasks");
        assert_eq!(readable(1e-12), "1.00e-12");
        assert_eq!(readable(0.25), "0.25");
        assert_eq!(readable(60000.0), "60000");
    }

    #[test]
    fn unknown_keys_are_refused() {
        let text = Preset::Tiny.config().to_toml().replace("fps = 10", "fps = 10\nframes_per_second = 10");
        let e = GenerationConfig::from_toml(&text).unwrap_err();
        assert!(e.contains("frames_per_second"), "{e}");
    }
}
