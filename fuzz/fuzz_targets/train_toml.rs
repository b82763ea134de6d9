//! The training TOML config: parsing and validation give a config or an error,
//! never a panic; an accepted config survives a write and a read unchanged, and
//! its policy's shapes are computed (or refused for a too small image) without
//! a panic.
#![no_main]
use bricklay_trainer::TrainConfig;
use bricklay_trainer::Policy;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else { return };
    let Ok(config) = TrainConfig::from_toml(text) else { return };
    if config.validate().is_ok() {
        assert_eq!(TrainConfig::from_toml(&config.to_toml()).as_ref(), Ok(&config));
        for (w, h) in [(128, 72), (16, 9), (2, 2)] {
            if let Ok(p) = Policy::new(&config.policy, w, h) {
                assert!(p.num_parameters() > 0);
            }
        }
    }
});
