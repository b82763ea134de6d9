//! The dataset TOML config: parsing and validation (ranges and the work a
//! config implies) give a config or an error, never a panic; an accepted
//! config's numbers are finite and its episodes within what `validate` accepts.
#![no_main]
use libfuzzer_sys::fuzz_target;

#[path = "../../dataset-gen/src/config.rs"]
#[allow(dead_code)]
mod config;
use config::GenerationConfig;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else { return };
    let Ok(config) = GenerationConfig::from_toml(text) else { return };
    if config.validate().is_ok() {
        let w = config.work();
        assert!(w.frames_per_episode.is_finite());
        assert!(w.frames_per_episode <= bricklay_schema::bounded::MAX_EPISODE_FRAMES as f64);
        assert!(!serde_json::to_string(&config).unwrap().contains("null"));
    }
});
