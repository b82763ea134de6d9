//! Lossless depth as 16-bit greyscale PNG: the optional image feature
//! `observation.images.depth_mm` (LeRobot's `image` dtype with `is_depth_map`).
//!
//! Each frame's depth is one PNG (greyscale, 16 bits per pixel, the camera's size)
//! stored inside the frame parquet files, as LeRobot stores `image` features: a
//! column of `struct<bytes: binary, path: string>`. A pixel holds the depth along
//! the optical axis in whole millimetres, `round(z · 1000)`; **0 means no depth**:
//! nothing was hit, or the depth rounds to 0 mm or is beyond 65.535 m, the largest
//! value 16 bits hold. Unlike the 8-bit GIF there is no near/far window, so the
//! only error is the rounding to a millimetre (at most 0.5 mm).
//!
//! Statistics (`meta/stats.json`) are those LeRobot keeps for depth maps: per
//! channel (one), in the stored unit (mm, not scaled to [0, 1]), computed exactly
//! over every pixel of every frame (0s included) from a 65,536-bin histogram.

use crate::error::{Result, SchemaError};
use crate::stats::{histogram_stats, FeatureStats};

/// The value of a pixel without depth.
pub const NO_DEPTH: u16 = 0;

/// The largest depth a pixel can hold (m).
pub const MAX_DEPTH_M: f64 = u16::MAX as f64 / 1000.0;

/// The `path` of frame `frame_index`'s image in the parquet column (the bytes are
/// what readers decode; the name says what they are).
pub fn frame_image_name(frame_index: usize) -> String {
    format!("frame-{frame_index:06}.png")
}

/// Metric depth (m) to the stored millimetres: `round(z · 1000)`, or
/// [`NO_DEPTH`] where `z` is not finite or rounds outside 1…65535 mm.
#[inline]
pub fn depth_to_mm(z_m: f32) -> u16 {
    let mm = z_m as f64 * 1000.0;
    // `x.round()` for x >= 0 without the libm call (this runs for every pixel):
    // the fraction `x - trunc(x)` is exact below 2^52.
    if !(0.5..65535.5).contains(&mm) {
        return NO_DEPTH; // also NaN and ±∞
    }
    let whole = mm as u32;
    (if mm - whole as f64 >= 0.5 { whole + 1 } else { whole }) as u16
}

/// Stored millimetres back to metres; `None` for [`NO_DEPTH`].
pub fn mm_to_depth(mm: u16) -> Option<f64> {
    (mm != NO_DEPTH).then(|| mm as f64 / 1000.0)
}

/// Per-value counts of depth pixels (mm), for exact statistics. Only the range
/// of values seen is held (a few thousand bins for a scene a few metres deep).
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct DepthHistogram {
    /// The value counted by `bins[0]`; `bins` spans exactly the smallest to the
    /// largest value seen, so equal counts have equal representations.
    offset: usize,
    bins: Vec<u64>,
}

impl DepthHistogram {
    /// Widen the range to hold `lo..=hi`.
    fn cover(&mut self, lo: usize, hi: usize) {
        if self.bins.is_empty() {
            self.offset = lo;
            self.bins = vec![0; hi - lo + 1];
            return;
        }
        let (old_lo, old_hi) = (self.offset, self.offset + self.bins.len() - 1);
        let (new_lo, new_hi) = (old_lo.min(lo), old_hi.max(hi));
        if (new_lo, new_hi) != (old_lo, old_hi) {
            let mut bins = vec![0; new_hi - new_lo + 1];
            bins[old_lo - new_lo..=old_hi - new_lo].copy_from_slice(&self.bins);
            self.offset = new_lo;
            self.bins = bins;
        }
    }

    /// Count every value of one frame of millimetres ([`NO_DEPTH`] pixels included).
    pub fn add(&mut self, mm: &[u16]) {
        if mm.is_empty() {
            return;
        }
        let (lo, hi) = mm.iter().fold((u16::MAX, 0), |(lo, hi), &v| (lo.min(v), hi.max(v)));
        self.cover(lo as usize, hi as usize);
        let (bins, offset) = (&mut self.bins[..], self.offset);
        for &v in mm {
            bins[v as usize - offset] += 1;
        }
    }

    /// Add the counts of `other` (e.g. another episode's) to these.
    pub fn merge(&mut self, other: &DepthHistogram) {
        if other.bins.is_empty() {
            return;
        }
        self.cover(other.offset, other.offset + other.bins.len() - 1);
        let start = other.offset - self.offset;
        for (a, b) in self.bins[start..].iter_mut().zip(&other.bins) {
            *a += b;
        }
    }

    /// Number of pixels counted.
    pub fn count(&self) -> u64 {
        self.bins.iter().sum()
    }

    /// Exact statistics in millimetres (one channel).
    pub fn stats(&self) -> FeatureStats {
        histogram_stats(&[&self.bins[..]], |v| (self.offset + v) as f64)
    }
}

/// One episode's depth images: a PNG per frame and the histogram of their values.
#[derive(Debug, Clone)]
pub struct DepthImages {
    /// Image width (pixels).
    pub width: u32,
    /// Image height (pixels).
    pub height: u32,
    /// One 16-bit greyscale PNG per frame, in frame order.
    pub pngs: Vec<Vec<u8>>,
    /// Counts of the millimetre values of every pixel of every frame.
    pub histogram: DepthHistogram,
}

impl DepthImages {
    /// Encode frames of millimetres (`width · height` values each, row-major).
    pub fn encode(width: u32, height: u32, frames: &[&[u16]]) -> Result<Self> {
        if frames.is_empty() {
            return Err(SchemaError::input("depth images", "an episode needs at least one frame"));
        }
        let mut histogram = DepthHistogram::default();
        let pngs = frames
            .iter()
            .enumerate()
            .map(|(i, f)| {
                histogram.add(f);
                encode_png16(width, height, f).map_err(|e| SchemaError::input(format!("depth image {i}"), e))
            })
            .collect::<Result<_>>()?;
        Ok(Self { width, height, pngs, histogram })
    }

    /// Take PNGs read back from a dataset, checking each and counting its values.
    pub fn from_pngs(width: u32, height: u32, pngs: Vec<Vec<u8>>) -> std::result::Result<Self, String> {
        let mut histogram = DepthHistogram::default();
        for (i, png) in pngs.iter().enumerate() {
            histogram.add(&decode_png16(png, width, height).map_err(|e| format!("frame {i}: {e}"))?);
        }
        Ok(Self { width, height, pngs, histogram })
    }

    /// Number of frames (PNGs).
    pub fn frames(&self) -> usize {
        self.pngs.len()
    }
}

/// One frame of millimetres as a 16-bit greyscale PNG. Encoding is fast and
/// deterministic: the same values give the same bytes (for the locked `png`
/// crate version). The "Sub" filter with fast deflate measured best on rendered
/// depth: about 1.2 kB a 128 × 72 frame (raw: 18 kB), where "Up" gives 13 kB.
pub fn encode_png16(width: u32, height: u32, mm: &[u16]) -> std::result::Result<Vec<u8>, String> {
    use image::codecs::png::{CompressionType, FilterType, PngEncoder};
    use image::ImageEncoder;
    let pixels = width as usize * height as usize;
    if width == 0 || height == 0 || mm.len() != pixels {
        return Err(format!("{} values for a {width}x{height} image", mm.len()));
    }
    let mut raw = Vec::with_capacity(pixels * 2);
    for v in mm {
        raw.extend_from_slice(&v.to_ne_bytes());
    }
    let mut out = Vec::with_capacity(pixels);
    PngEncoder::new_with_quality(&mut out, CompressionType::Fast, FilterType::Sub)
        .write_image(&raw, width, height, image::ExtendedColorType::L16)
        .map_err(|e| e.to_string())?;
    // Episodes wait in memory for the writer: keep only the compressed bytes.
    out.shrink_to_fit();
    Ok(out)
}

/// Decode a PNG that must be 16-bit greyscale of `width × height` pixels.
///
/// The size in the PNG's header is checked before any pixel is decoded, and the
/// decoder may allocate no more than the image's own bytes (and some slack).
pub fn decode_png16(bytes: &[u8], width: u32, height: u32) -> std::result::Result<Vec<u16>, String> {
    let mut reader = image::ImageReader::with_format(std::io::Cursor::new(bytes), image::ImageFormat::Png);
    let (w, h) = reader.into_dimensions().map_err(|e| format!("is not a readable PNG: {e}"))?;
    if (w, h) != (width, height) {
        return Err(format!("is {w}x{h}, the camera {width}x{height}"));
    }
    reader = image::ImageReader::with_format(std::io::Cursor::new(bytes), image::ImageFormat::Png);
    let mut limits = image::Limits::default();
    limits.max_image_width = Some(width);
    limits.max_image_height = Some(height);
    limits.max_alloc = Some(width as u64 * height as u64 * 8 + (1 << 20));
    reader.limits(limits);
    let img = reader.decode().map_err(|e| format!("is not a readable PNG: {e}"))?;
    let (w, h) = (img.width(), img.height());
    let image::DynamicImage::ImageLuma16(buf) = img else {
        return Err(format!("is {:?}, expected 16-bit greyscale (L16)", img.color()));
    };
    if (w, h) != (width, height) {
        return Err(format!("is {w}x{h}, the camera {width}x{height}"));
    }
    Ok(buf.into_raw())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn millimetres_round_and_zero_marks_no_depth() {
        assert_eq!(depth_to_mm(1.2344), 1234);
        assert_eq!(depth_to_mm(1.2346), 1235);
        assert_eq!(depth_to_mm(f32::INFINITY), NO_DEPTH);
        assert_eq!(depth_to_mm(f32::NAN), NO_DEPTH);
        assert_eq!(depth_to_mm(0.0004), NO_DEPTH);
        assert_eq!(depth_to_mm(-1.0), NO_DEPTH);
        assert_eq!(depth_to_mm(65.535), 65535);
        assert_eq!(depth_to_mm(65.6), NO_DEPTH);
        assert_eq!(mm_to_depth(1234), Some(1.234));
        assert_eq!(mm_to_depth(NO_DEPTH), None);
        // Rounding error at most half a millimetre, over the whole range.
        for i in 0..=20_000 {
            let z = 0.001 + i as f32 * 0.0032;
            let back = mm_to_depth(depth_to_mm(z)).unwrap();
            assert!((back - z as f64).abs() <= 0.0005 + 1e-6, "z={z} back={back}");
        }
    }

    #[test]
    fn png16_is_lossless_over_the_full_range() {
        let (w, h) = (256u32, 256u32);
        let frame: Vec<u16> = (0..w * h).map(|i| i as u16).collect();
        let png = encode_png16(w, h, &frame).unwrap();
        assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
        // IHDR: bit depth 16, colour type 0 (greyscale).
        assert_eq!((png[24], png[25]), (16, 0));
        assert_eq!(decode_png16(&png, w, h).unwrap(), frame);
        assert_eq!(encode_png16(w, h, &frame).unwrap(), png, "encoding is deterministic");
        assert!(decode_png16(&png, w, h + 1).unwrap_err().contains("256x256"));
        assert!(decode_png16(&png[..png.len() / 2], w, h).is_err());
        // A header claiming 65535 x 65535 (IHDR width and height at bytes 16..24)
        // is refused from the header alone.
        // The chunk's CRC (over its type and data, bytes 12..29) is made right.
        let mut huge = png.clone();
        huge[16..24].copy_from_slice(&[0, 0, 0xff, 0xff, 0, 0, 0xff, 0xff]);
        let crc = crc32(&huge[12..29]);
        huge[29..33].copy_from_slice(&crc.to_be_bytes());
        let e = decode_png16(&huge, w, h).unwrap_err();
        assert!(e.contains("65535x65535"), "{e}");
        assert!(encode_png16(w, h, &frame[1..]).is_err());
    }

    fn crc32(bytes: &[u8]) -> u32 {
        let mut c = 0xffff_ffffu32;
        for &b in bytes {
            c ^= b as u32;
            for _ in 0..8 {
                c = if c & 1 != 0 { 0xedb8_8320 ^ (c >> 1) } else { c >> 1 };
            }
        }
        !c
    }

    #[test]
    fn an_8_bit_png_is_refused() {
        let img = image::GrayImage::from_pixel(4, 3, image::Luma([7]));
        let mut png = Vec::new();
        img.write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png).unwrap();
        assert!(decode_png16(&png, 4, 3).unwrap_err().contains("16-bit"));
    }

    #[test]
    fn fast_rounding_equals_f64_round() {
        for i in 0..2_000_000u32 {
            let z = f32::from_bits(0x3a83_126f + i * 67); // every 67th float from 1 mm to 64 m
            let want = (z as f64 * 1000.0).round();
            let want = if (1.0..=65535.0).contains(&want) { want as u16 } else { NO_DEPTH };
            assert_eq!(depth_to_mm(z), want, "z = {z}");
        }
        for mm in [0.4999999, 0.5, 1.5, 2.5, 65535.4999, 65535.5] {
            let z = (mm / 1000.0) as f32;
            let want = (z as f64 * 1000.0).round();
            assert_eq!(depth_to_mm(z) as f64, if (1.0..=65535.0).contains(&want) { want } else { 0.0 }, "{mm}");
        }
    }

    #[test]
    fn histograms_merge_over_disjoint_ranges() {
        let (a, b): (Vec<u16>, Vec<u16>) = ((900..1000).collect(), (3000..3050).chain([0, 0]).collect());
        let mut whole = DepthHistogram::default();
        whole.add(&a.iter().chain(&b).copied().collect::<Vec<_>>());
        let (mut ha, mut hb) = (DepthHistogram::default(), DepthHistogram::default());
        ha.add(&a);
        hb.add(&b);
        let mut merged = DepthHistogram::default();
        merged.merge(&ha);
        merged.merge(&hb);
        assert_eq!(merged, whole);
        hb.merge(&ha);
        assert_eq!(hb, whole);
        assert_eq!(whole.count(), 152);
        assert_eq!(whole.stats().min[0], 0.0);
        assert_eq!(whole.stats().max[0], 3049.0);
    }

    #[test]
    fn histogram_stats_are_in_millimetres() {
        let values: Vec<u16> = vec![0, 1000, 1000, 2000, 4000];
        let images = DepthImages::encode(5, 1, &[&values]).unwrap();
        let s = images.histogram.stats();
        assert_eq!(s.count, 5);
        assert_eq!((s.min[0], s.max[0]), (0.0, 4000.0));
        assert_eq!(s.mean[0], 1600.0);
        // NumPy: np.quantile([0, 1000, 1000, 2000, 4000], 0.9) == 3200
        assert!((s.quantiles[3][0] - 3200.0).abs() < 1e-9);
        let back = DepthImages::from_pngs(5, 1, images.pngs.clone()).unwrap();
        assert_eq!(back.histogram, images.histogram);
    }
}
