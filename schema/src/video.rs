//! GIF encoding and decoding of the RGB and depth videos. Frames use a fixed
//! palette (a 6 × 7 × 6 colour cube for RGB, 256 grey levels for depth), so
//! encoding is fast, exactly reproducible, and the per-channel statistics of what a
//! decoder will see are known at encoding time. The frame delay is `100 / fps`
//! centiseconds, so fps must divide 100. After the first frame, each frame stores
//! only the rectangle that changed since the previous one (drawn over it, GIF
//! disposal "keep"), which decoders compose back into full frames; only the robot
//! and the brick move, so this keeps the files small.

use std::borrow::Cow;

use crate::error::{Result, SchemaError};
use crate::stats::ImageHistogram;

const R_LEVELS: usize = 6;
const G_LEVELS: usize = 7;
const B_LEVELS: usize = 6;

/// One encoded video: the GIF file's bytes, its frame count and the histogram of
/// the decoded pixel values.
#[derive(Debug, Clone)]
pub struct EncodedVideo {
    /// The complete GIF file.
    pub bytes: Vec<u8>,
    /// Number of frames encoded.
    pub frames: usize,
    /// Per-channel counts of the pixel values a decoder will see (after palette
    /// quantisation), for `meta/stats.json`.
    pub histogram: ImageHistogram,
}

/// The GIF frame delay for `fps`, or an error if fps does not divide 100.
pub fn frame_delay_cs(fps: u32) -> Result<u16> {
    if fps == 0 || 100 % fps != 0 {
        return Err(SchemaError::input(
            "fps",
            format!("{fps} does not divide 100 (GIF delays are whole centiseconds)"),
        ));
    }
    Ok((100 / fps) as u16)
}

fn level(v: u8, levels: usize) -> usize {
    (v as usize * (levels - 1) + 127) / 255
}

fn level_value(i: usize, levels: usize) -> u8 {
    ((i * 255 + (levels - 1) / 2) / (levels - 1)) as u8
}

fn rgb_palette() -> Vec<u8> {
    let mut palette = Vec::with_capacity(256 * 3);
    for r in 0..R_LEVELS {
        for g in 0..G_LEVELS {
            for b in 0..B_LEVELS {
                palette.extend_from_slice(&[
                    level_value(r, R_LEVELS),
                    level_value(g, G_LEVELS),
                    level_value(b, B_LEVELS),
                ]);
            }
        }
    }
    palette
}

fn grey_palette() -> Vec<u8> {
    (0..=255u8).flat_map(|v| [v, v, v]).collect()
}

/// The colour an RGB pixel becomes in the GIF.
pub fn quantise_rgb(rgb: [u8; 3]) -> [u8; 3] {
    [
        level_value(level(rgb[0], R_LEVELS), R_LEVELS),
        level_value(level(rgb[1], G_LEVELS), G_LEVELS),
        level_value(level(rgb[2], B_LEVELS), B_LEVELS),
    ]
}

fn encode(
    width: u32,
    height: u32,
    fps: u32,
    palette: &[u8],
    frames: usize,
    mut indices_of: impl FnMut(usize, &mut Vec<u8>),
) -> Result<Vec<u8>> {
    let delay = frame_delay_cs(fps)?;
    let gif_err = |e: gif::EncodingError| SchemaError::input("GIF encoding", e.to_string());
    if width > u16::MAX as u32 || height > u16::MAX as u32 || width == 0 || height == 0 {
        return Err(SchemaError::input("image size", format!("{width}x{height} is outside 1..=65535")));
    }
    let mut out = Vec::new();
    {
        let mut enc = gif::Encoder::new(&mut out, width as u16, height as u16, palette).map_err(gif_err)?;
        enc.set_repeat(gif::Repeat::Infinite).map_err(gif_err)?;
        let (w, h) = (width as usize, height as usize);
        let mut indices = Vec::with_capacity(w * h);
        let mut previous: Vec<u8> = Vec::with_capacity(w * h);
        let mut rect = Vec::with_capacity(w * h);
        for f in 0..frames {
            indices.clear();
            indices_of(f, &mut indices);
            // The bounding box of the pixels that changed (the whole frame first).
            let (mut x0, mut y0, mut x1, mut y1) = (0, 0, w, h);
            if f > 0 {
                (x0, y0, x1, y1) = (w, h, 0, 0);
                for y in 0..h {
                    let row = y * w;
                    for x in 0..w {
                        if indices[row + x] != previous[row + x] {
                            x0 = x0.min(x);
                            x1 = x1.max(x + 1);
                            y0 = y0.min(y);
                            y1 = y1.max(y + 1);
                        }
                    }
                }
                if x0 >= x1 {
                    // Nothing changed: a one-pixel frame keeps the timing.
                    (x0, y0, x1, y1) = (0, 0, 1, 1);
                }
            }
            rect.clear();
            for y in y0..y1 {
                rect.extend_from_slice(&indices[y * w + x0..y * w + x1]);
            }
            let frame = gif::Frame {
                left: x0 as u16,
                top: y0 as u16,
                width: (x1 - x0) as u16,
                height: (y1 - y0) as u16,
                delay,
                dispose: gif::DisposalMethod::Keep,
                buffer: Cow::Borrowed(&rect),
                ..gif::Frame::default()
            };
            enc.write_frame(&frame).map_err(gif_err)?;
            std::mem::swap(&mut previous, &mut indices);
        }
    }
    Ok(out)
}

fn check_frames(frames: &[&[u8]], expected: usize, what: &str) -> Result<()> {
    if frames.is_empty() {
        return Err(SchemaError::input(what, "an episode needs at least one frame"));
    }
    if let Some((i, f)) = frames.iter().enumerate().find(|(_, f)| f.len() != expected) {
        return Err(SchemaError::input(what, format!("frame {i} has {} bytes, expected {expected}", f.len())));
    }
    Ok(())
}

/// Encode RGB frames (`width · height · 3` bytes each, row-major) as a GIF.
pub fn encode_rgb(width: u32, height: u32, fps: u32, frames: &[&[u8]]) -> Result<EncodedVideo> {
    let pixels = (width * height) as usize;
    check_frames(frames, pixels * 3, "RGB video")?;
    let palette = rgb_palette();
    let mut histogram = ImageHistogram::default();
    let bytes = encode(width, height, fps, &palette, frames.len(), |f, out| {
        for px in frames[f].chunks_exact(3) {
            let idx = (level(px[0], R_LEVELS) * G_LEVELS + level(px[1], G_LEVELS)) * B_LEVELS + level(px[2], B_LEVELS);
            histogram.add_rgb([palette[idx * 3], palette[idx * 3 + 1], palette[idx * 3 + 2]]);
            out.push(idx as u8);
        }
    })?;
    Ok(EncodedVideo { bytes, frames: frames.len(), histogram })
}

/// Encode 8-bit depth codes (`width · height` bytes each) as a grey GIF.
pub fn encode_depth(width: u32, height: u32, fps: u32, frames: &[&[u8]]) -> Result<EncodedVideo> {
    let pixels = (width * height) as usize;
    check_frames(frames, pixels, "depth video")?;
    let mut histogram = ImageHistogram::default();
    let bytes = encode(width, height, fps, &grey_palette(), frames.len(), |f, out| {
        for &v in frames[f] {
            histogram.add_rgb([v, v, v]);
        }
        out.extend_from_slice(frames[f]);
    })?;
    Ok(EncodedVideo { bytes, frames: frames.len(), histogram })
}

/// A decoded GIF: its size, the RGB bytes of each frame and each frame's delay.
#[derive(Debug, Clone)]
pub struct DecodedVideo {
    /// Frame width (pixels).
    pub width: u32,
    /// Frame height (pixels).
    pub height: u32,
    /// Each frame composed to full size as RGB bytes (`width · height · 3`, row-major).
    pub frames: Vec<Vec<u8>>,
    /// Each frame's delay (centiseconds; `100 / fps` in a valid dataset).
    pub delays_cs: Vec<u16>,
}

/// What a GIF must be before memory is set aside for it: its logical screen
/// exactly `width × height` (the camera's size), every frame inside the
/// screen, at most `max_frames` frames (the episode's length).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DecodeLimits {
    /// Required logical screen width (pixels).
    pub width: u32,
    /// Required logical screen height (pixels).
    pub height: u32,
    /// Most frames allowed; decoding fails on the next one.
    pub max_frames: u64,
}

/// Decode a GIF frame by frame: `on_frame` gets each composed frame's RGB bytes
/// and its delay. Only one frame is held in memory, and nothing is allocated
/// from a size the file claims before it is checked against `limits`. Returns
/// the number of frames. Errors read as the end of a sentence about the file
/// ("is 65535x65535, the camera 128x72").
pub fn decode_each(
    bytes: &[u8],
    limits: &DecodeLimits,
    mut on_frame: impl FnMut(&[u8], u16),
) -> std::result::Result<u64, String> {
    let (width, height) = (limits.width, limits.height);
    let pixels = width as u64 * height as u64;
    if pixels == 0 || width > u16::MAX as u32 || height > u16::MAX as u32 {
        return Err(format!("cannot hold a {width}x{height} video"));
    }
    let mut opts = gif::DecodeOptions::new();
    opts.set_color_output(gif::ColorOutput::RGBA);
    // The decoder's own buffer for one frame: at most a whole RGBA screen.
    opts.set_memory_limit(gif::MemoryLimit::Bytes(std::num::NonZeroU64::new(pixels * 4).expect("pixels > 0")));
    opts.check_frame_consistency(true);
    let unreadable = |e: gif::DecodingError| format!("is not a readable GIF: {e}");
    let mut dec = opts.read_info(bytes).map_err(unreadable)?;
    let (w, h) = (dec.width() as u32, dec.height() as u32);
    if (w, h) != (width, height) {
        return Err(format!("is {w}x{h}, the camera {width}x{height}"));
    }
    // Compose onto a canvas so partial frames decode as a viewer shows them.
    let mut canvas = vec![0u8; (pixels * 4) as usize];
    let mut rgb = vec![0u8; (pixels * 3) as usize];
    let mut buffer = Vec::new();
    let mut count = 0u64;
    loop {
        let frame = match dec.next_frame_info().map_err(unreadable)? {
            Some(f) => f,
            None => break,
        };
        let (fx, fy, fw, fh, delay) =
            (frame.left as u32, frame.top as u32, frame.width as u32, frame.height as u32, frame.delay);
        if fx + fw > width || fy + fh > height {
            return Err(format!("has frame {count} ({fw}x{fh} at {fx},{fy}) outside the {width}x{height} screen"));
        }
        if count >= limits.max_frames {
            return Err(format!("has more than {} frames", limits.max_frames));
        }
        buffer.resize(dec.buffer_size(), 0);
        dec.read_into_buffer(&mut buffer).map_err(unreadable)?;
        if fw > 0 {
            for (row, line) in buffer.chunks_exact((fw * 4) as usize).take(fh as usize).enumerate() {
                let start = (((fy + row as u32) * width + fx) * 4) as usize;
                canvas[start..start + line.len()].copy_from_slice(line);
            }
        }
        for (o, p) in rgb.chunks_exact_mut(3).zip(canvas.chunks_exact(4)) {
            o.copy_from_slice(&p[..3]);
        }
        on_frame(&rgb, delay);
        count += 1;
    }
    Ok(count)
}

/// Decode every frame of a GIF to RGB, within `limits` (see [`decode_each`]).
pub fn decode(bytes: &[u8], limits: &DecodeLimits) -> std::result::Result<DecodedVideo, String> {
    let mut frames = Vec::new();
    let mut delays_cs = Vec::new();
    decode_each(bytes, limits, |f, d| {
        frames.push(f.to_vec());
        delays_cs.push(d);
    })?;
    Ok(DecodedVideo { width: limits.width, height: limits.height, frames, delays_cs })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn limits(width: u32, height: u32, max_frames: u64) -> DecodeLimits {
        DecodeLimits { width, height, max_frames }
    }

    #[test]
    fn rgb_round_trips_through_the_palette() {
        let (w, h) = (16u32, 8u32);
        let frames: Vec<Vec<u8>> =
            (0..3u8).map(|f| (0..w * h).flat_map(|i| [(i * 2) as u8, f * 40, 255 - i as u8]).collect()).collect();
        let refs: Vec<&[u8]> = frames.iter().map(|f| f.as_slice()).collect();
        let enc = encode_rgb(w, h, 10, &refs).unwrap();
        assert_eq!(enc.frames, 3);
        let dec = decode(&enc.bytes, &limits(w, h, 3)).unwrap();
        assert_eq!((dec.width, dec.height), (w, h));
        assert_eq!(dec.delays_cs, vec![10; 3]);
        for (orig, got) in frames.iter().zip(&dec.frames) {
            for (p, q) in orig.chunks_exact(3).zip(got.chunks_exact(3)) {
                assert_eq!(quantise_rgb([p[0], p[1], p[2]]), [q[0], q[1], q[2]]);
                // Palette steps are at most 255/5: half a step of error at most.
                assert!(p.iter().zip(q).all(|(a, b)| (*a as i32 - *b as i32).abs() <= 26));
            }
        }
    }

    #[test]
    fn depth_is_lossless() {
        let frame: Vec<u8> = (0..=255u8).collect();
        let enc = encode_depth(16, 16, 20, &[&frame]).unwrap();
        let dec = decode(&enc.bytes, &limits(16, 16, 1)).unwrap();
        assert_eq!(dec.delays_cs, vec![5]);
        let grey: Vec<u8> = dec.frames[0].chunks_exact(3).map(|p| p[0]).collect();
        assert_eq!(grey, frame);
    }

    #[test]
    fn changed_rectangles_decode_to_the_full_frames() {
        let (w, h) = (20u32, 10u32);
        let mut frames: Vec<Vec<u8>> = Vec::new();
        for f in 0..5u8 {
            let mut frame = vec![60u8; (w * h) as usize];
            // A small square that moves; frame 3 repeats frame 2.
            let x = f.min(2) as usize * 4;
            for y in 2..5 {
                for dx in 0..3 {
                    frame[y * w as usize + x + dx] = 200;
                }
            }
            frames.push(frame);
        }
        let refs: Vec<&[u8]> = frames.iter().map(|f| f.as_slice()).collect();
        let enc = encode_depth(w, h, 10, &refs).unwrap();
        let dec = decode(&enc.bytes, &limits(w, h, 5)).unwrap();
        assert_eq!(dec.frames.len(), 5);
        for (orig, got) in frames.iter().zip(&dec.frames) {
            let grey: Vec<u8> = got.chunks_exact(3).map(|p| p[0]).collect();
            assert_eq!(&grey, orig);
        }
    }

    #[test]
    fn fps_must_divide_100() {
        assert!(frame_delay_cs(30).is_err());
        assert!(frame_delay_cs(0).is_err());
        assert_eq!(frame_delay_cs(25).unwrap(), 4);
    }

    /// A GIF whose header claims a 65535 × 65535 screen (bytes 6–9), or a frame
    /// outside the screen, or more frames than the episode, is refused before
    /// anything of that size is allocated.
    #[test]
    fn sizes_the_file_claims_are_checked_before_allocating() {
        let frame = vec![9u8; 16 * 8];
        let enc = encode_depth(16, 8, 10, &[&frame, &frame]).unwrap();
        let mut huge = enc.bytes.clone();
        huge[6..10].copy_from_slice(&[0xff; 4]);
        let e = decode(&huge, &limits(16, 8, 2)).unwrap_err();
        assert!(e.contains("65535x65535") && e.contains("16x8"), "{e}");
        // The screen says 16 x 8 but the limits say another size.
        assert!(decode(&enc.bytes, &limits(128, 72, 2)).unwrap_err().contains("is 16x8, the camera 128x72"));
        // More frames than the episode has.
        assert!(decode(&enc.bytes, &limits(16, 8, 1)).unwrap_err().contains("more than 1 frames"));
        // The first frame descriptor (after its 8-byte graphic control extension
        // 21 f9 04 ..: image separator 2c, then left, top, width, height)
        // claiming a 65535 x 65535 frame on the 16 x 8 screen.
        let mut bytes = enc.bytes.clone();
        let gce = bytes.windows(3).position(|w| w == [0x21, 0xf9, 0x04]).unwrap();
        assert_eq!(bytes[gce + 8], 0x2c);
        bytes[gce + 9 + 4..gce + 9 + 8].copy_from_slice(&[0xff; 4]);
        let e = decode(&bytes, &limits(16, 8, 2)).unwrap_err();
        assert!(!e.is_empty());
        let mut n = 0;
        assert_eq!(decode_each(&enc.bytes, &limits(16, 8, 2), |f, _| n += f.len()).unwrap(), 2);
        assert_eq!(n, 2 * 16 * 8 * 3);
    }
}
