//! The 16-bit depth PNG reader: any bytes give a 128 × 72 image or an error.
#![no_main]
use bricklay_schema::depth_image::decode_png16;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(mm) = decode_png16(data, 128, 72) {
        assert_eq!(mm.len(), 128 * 72);
    }
});
