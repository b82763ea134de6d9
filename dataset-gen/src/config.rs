//! Generation configs: the presets (`tiny`, `small`, `paper`), TOML files, and
//! validation that names the field, the value and the allowed range before any
//! file is written. `--print-config` prints the effective config as TOML; that
//! TOML passed back with `--config` gives the same dataset.

use bricklay_schema::design::PartitionRule;
use bricklay_schema::meta::{paper_tolerances, Tolerance};
use bricklay_sim::physics::SettleConfig;
use bricklay_sim::scene::SceneLayout;
use bricklay_sim::trial::TrialConfig;
use serde::{Deserialize, Serialize};

/// Image size of the rendered frames, and which depth encodings are written.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ImageConfig {
    pub width: u32,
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
    pub seed: u64,
    /// Number of tasks (wall designs), balanced over the five design classes.
    pub tasks: usize,
    /// Trials per task; trial k places brick k (1–15).
    pub trials_per_task: usize,
    /// Frames per second; must divide 100 (GIF delays are whole centiseconds).
    pub fps: u32,
    pub image: ImageConfig,
    /// Robot model: `irb2600-12/1.85` or `irb2600-12/1.65`.
    pub robot_model: String,
    /// A data file is closed past this size (MB).
    pub data_file_mb: u64,
    /// Files per chunk folder.
    pub chunks_size: u64,
    pub partition: PartitionRule,
    pub scene: SceneLayout,
    pub tolerances: Vec<Tolerance>,
    /// The expert motion (speeds, approach heights, planner budget, retries).
    pub trial: TrialConfig,
    pub settle: SettleConfig,
}

/// A named preset.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Preset {
    /// 10 tasks × 15 trials (at least one test task): seconds, for tests and CI.
    Tiny,
    /// 40 tasks × 15 trials.
    Small,
    /// The paper's 400 tasks × 15 trials = 6,000 episodes.
    Paper,
}

impl Preset {
    pub fn config(self) -> GenerationConfig {
        let (name, tasks) = match self {
            Preset::Tiny => ("bricklay-tiny", 10),
            Preset::Small => ("bricklay-small", 40),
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
            image: ImageConfig { width: 128, height: 72, depth_png16: false },
            robot_model: "irb2600-12/1.85".into(),
            data_file_mb: 100,
            chunks_size: 1000,
            // 5 % of the tiny preset's 10 tasks would round to no test task.
            partition: if self == Preset::Tiny {
                PartitionRule { test_fraction: 0.1, ..PartitionRule::default() }
            } else {
                PartitionRule::default()
            },
            scene: SceneLayout::default(),
            tolerances: paper_tolerances(),
            trial: TrialConfig::default(),
            settle: SettleConfig::default(),
        }
    }
}

/// A config value that is out of range.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("config field `{field}` = {value}: {allowed}")]
pub struct ConfigError {
    pub field: String,
    pub value: String,
    pub allowed: String,
}

fn bad(field: &str, value: impl std::fmt::Display, allowed: impl Into<String>) -> ConfigError {
    ConfigError { field: field.into(), value: value.to_string(), allowed: allowed.into() }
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

    /// Check every value against its allowed range.
    pub fn validate(&self) -> Result<(), ConfigError> {
        if self.tasks == 0 || self.tasks > 100_000 {
            return Err(bad("tasks", self.tasks, "must be in 1..=100000"));
        }
        if self.trials_per_task == 0 || self.trials_per_task > 15 {
            return Err(bad("trials_per_task", self.trials_per_task, "must be in 1..=15 (a wall has 15 bricks)"));
        }
        if self.fps == 0 || 100 % self.fps != 0 {
            return Err(bad("fps", self.fps, "must divide 100 (1, 2, 4, 5, 10, 20, 25, 50 or 100)"));
        }
        for (field, v) in [("image.width", self.image.width), ("image.height", self.image.height)] {
            if !(8..=1280).contains(&v) {
                return Err(bad(field, v, "must be in 8..=1280 pixels"));
            }
        }
        if self.robot().is_none() {
            return Err(bad("robot_model", &self.robot_model, "must be `irb2600-12/1.85` or `irb2600-12/1.65`"));
        }
        if !bricklay_schema::meta::is_semver(&self.dataset_version) {
            return Err(bad("dataset_version", &self.dataset_version, "must be a semantic version MAJOR.MINOR.PATCH"));
        }
        if self.data_file_mb == 0 {
            return Err(bad("data_file_mb", self.data_file_mb, "must be at least 1"));
        }
        if self.chunks_size == 0 {
            return Err(bad("chunks_size", self.chunks_size, "must be at least 1"));
        }
        let p = &self.partition;
        if !(0.0..1.0).contains(&p.test_fraction) {
            return Err(bad("partition.test_fraction", p.test_fraction, "must be in [0, 1)"));
        }
        if !(0.0..1.0).contains(&p.val_fraction) {
            return Err(bad("partition.val_fraction", p.val_fraction, "must be in [0, 1)"));
        }
        for (i, t) in self.tolerances.iter().enumerate() {
            if !(t.position_mm > 0.0 && t.position_mm.is_finite()) {
                return Err(bad(&format!("tolerances[{i}].position_mm"), t.position_mm, "must be positive"));
            }
            if !(t.yaw_deg > 0.0 && t.yaw_deg <= 180.0) {
                return Err(bad(&format!("tolerances[{i}].yaw_deg"), t.yaw_deg, "must be in (0, 180]"));
            }
        }
        let s = &self.scene;
        if !(s.depth_near_m > 0.0 && s.depth_far_m > s.depth_near_m) {
            return Err(bad(
                "scene.depth_near_m / depth_far_m",
                format!("{} / {}", s.depth_near_m, s.depth_far_m),
                "need 0 < near < far",
            ));
        }
        for (field, v) in [
            ("scene.robot_base", s.robot_base),
            ("scene.feeder_pick", s.feeder_pick),
            ("scene.camera_eye", s.camera_eye),
            ("scene.camera_target", s.camera_target),
        ] {
            if v.iter().any(|x| !x.is_finite() || x.abs() > 20.0) {
                return Err(bad(field, format!("{v:?}"), "coordinates must be finite and within ±20 m"));
            }
        }
        if self.trial.fps != self.fps as f64 {
            return Err(bad("trial.fps", self.trial.fps, format!("must equal fps ({})", self.fps)));
        }
        self.trial.validate().map_err(|e| bad("trial", "(see reason)", e.to_string()))?;
        self.settle.validate().map_err(|e| bad("settle", "(see reason)", e.to_string()))?;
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

    #[test]
    fn presets_are_valid_and_round_trip_through_toml() {
        for preset in [Preset::Tiny, Preset::Small, Preset::Paper] {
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
        assert!(e.to_string().contains("must divide 100"));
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

    #[test]
    fn unknown_keys_are_refused() {
        let text = Preset::Tiny.config().to_toml().replace("fps = 10", "fps = 10\nframes_per_second = 10");
        let e = GenerationConfig::from_toml(&text).unwrap_err();
        assert!(e.contains("frames_per_second"), "{e}");
    }
}
