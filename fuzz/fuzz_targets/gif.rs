//! The GIF reader behind `validate`, `merge` and the trainer's loader: any bytes
//! give frames within the limits or an error, never a panic or an allocation
//! the limits do not allow.
#![no_main]
use bricklay_schema::video::{decode_each, DecodeLimits};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let limits = DecodeLimits { width: 128, height: 72, max_frames: 64 };
    let mut frames = 0u64;
    if let Ok(n) = decode_each(data, &limits, |f, _| {
        assert_eq!(f.len(), 128 * 72 * 3);
        frames += 1;
    }) {
        assert_eq!(n, frames);
        assert!(n <= 64);
    }
});
