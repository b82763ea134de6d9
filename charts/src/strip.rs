//! Frame strips: camera frames of one trial side by side in one PNG, at evenly
//! spaced steps ([`strip_steps`]), so that the strips of several policies and
//! of the recording line up column by column.

use crate::ChartError;

/// Columns of a strip.
pub const STRIP_COLUMNS: usize = 8;

/// Strips are scaled up by a whole factor to at least this width (pixels).
const MIN_STRIP_WIDTH: usize = 640;

/// Pixels between two frames of a strip.
const GAP: usize = 2;

/// The steps a strip shows for a trial of `len` frames: [`STRIP_COLUMNS`]
/// evenly spaced from the first to the last (fewer for a shorter trial).
pub fn strip_steps(len: usize) -> Vec<usize> {
    if len <= STRIP_COLUMNS {
        return (0..len).collect();
    }
    (0..STRIP_COLUMNS).map(|j| (j * (len - 1) + (STRIP_COLUMNS - 1) / 2) / (STRIP_COLUMNS - 1)).collect()
}

/// A PNG of the RGB channels of `frames` (`(step, planar bytes)`, at least
/// three `width × height` planes: R, G, B, then any others) at `steps`, left
/// to right; a step with no frame (the rollout had ended) is a grey cell. The
/// strip is scaled up (nearest neighbour) by a whole factor to at least 640
/// pixels, so that small frames stay readable. A frame shorter than three
/// planes is refused.
pub fn frame_strip_png(
    frames: &[(usize, Vec<u8>)],
    steps: &[usize],
    width: usize,
    height: usize,
) -> Result<Vec<u8>, ChartError> {
    let plane = width * height;
    if let Some((step, f)) = frames.iter().find(|(_, f)| f.len() < 3 * plane) {
        return Err(ChartError::Draw(format!(
            "the frame at step {step} has {} bytes, fewer than three {width} × {height} planes",
            f.len()
        )));
    }
    let cols = steps.len().max(1);
    let native = cols * width + (cols - 1) * GAP;
    let scale = MIN_STRIP_WIDTH.div_ceil(native.max(1)).max(1);
    let (w, h) = (native * scale, height * scale);
    let mut img = image::RgbImage::from_pixel(w as u32, h as u32, image::Rgb([255, 255, 255]));
    for (c, &t) in steps.iter().enumerate() {
        let x0 = c * (width + GAP) * scale;
        let frame = frames.iter().find(|(s, _)| *s == t).map(|(_, f)| f);
        for y in 0..h {
            for x in 0..width * scale {
                let px = match frame {
                    Some(f) => {
                        let i = (y / scale) * width + x / scale;
                        [f[i], f[plane + i], f[2 * plane + i]]
                    }
                    None => [200, 200, 200],
                };
                img.put_pixel((x0 + x) as u32, y as u32, image::Rgb(px));
            }
        }
    }
    let mut png = Vec::new();
    img.write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)
        .map_err(|e| ChartError::Draw(format!("encoding the strip: {e}")))?;
    Ok(png)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn strip_steps_span_the_trial_evenly() {
        assert_eq!(strip_steps(3), vec![0, 1, 2]);
        assert_eq!(strip_steps(8), (0..8).collect::<Vec<_>>());
        assert_eq!(strip_steps(57), vec![0, 8, 16, 24, 32, 40, 48, 56]);
        let s = strip_steps(30);
        assert_eq!((s[0], s[7], s.len()), (0, 29, 8));
        assert!(s.windows(2).all(|w| w[1] > w[0]), "{s:?}");
    }

    #[test]
    fn a_strip_shows_each_frame_scaled_and_grey_where_the_rollout_had_ended() {
        // 2 × 1 frames, channels R, G, B, depth.
        let red = vec![255, 0, 0, 0, 0, 255, 9, 9];
        let png = frame_strip_png(&[(0, red.clone())], &[0, 5], 2, 1).unwrap();
        let img = image::load_from_memory(&png).unwrap().to_rgb8();
        // native width 2 + 2 + 2 = 6 → scale 107 (≥ 640 px)
        let scale = 640usize.div_ceil(6) as u32;
        assert_eq!(img.dimensions(), (6 * scale, scale));
        assert_eq!(img.get_pixel(0, 0).0, [255, 0, 0]);
        assert_eq!(img.get_pixel(scale, scale - 1).0, [0, 0, 255]);
        assert_eq!(img.get_pixel(2 * scale, 0).0, [255, 255, 255], "the gap");
        assert_eq!(img.get_pixel(4 * scale, 0).0, [200, 200, 200], "no frame at step 5");
        assert_eq!(png, frame_strip_png(&[(0, red)], &[0, 5], 2, 1).unwrap(), "the same bytes again");
    }

    #[test]
    fn a_frame_too_short_for_its_size_is_refused() {
        let e = frame_strip_png(&[(3, vec![1, 2, 3, 4, 5])], &[3], 2, 1).unwrap_err();
        assert!(e.to_string().contains("step 3 has 5 bytes"), "{e}");
    }
}
