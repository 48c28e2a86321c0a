//! Network input: the stereo pair resized to the preset's eye size, stacked (left on top) and
//! normalised as `(x - mean) / scale`, channel-major (`[3, 2H, W]`, RGB).

use odisp_core::stereo::{Scale, StereoPair};

use crate::preset::Preset;

/// Append the normalised stacked image of `pair` (already at network size) to `out`.
pub fn push_normalised(pair: &StereoPair, mean: f32, scale: f32, out: &mut Vec<f32>) {
    let (w, h) = (pair.width() as usize, pair.height() as usize);
    let start = out.len();
    out.resize(start + 3 * 2 * h * w, 0.0);
    let plane = 2 * h * w;
    let inv = 1.0 / scale;
    for (e, eye) in [&pair.left, &pair.right].into_iter().enumerate() {
        for (i, p) in eye.pixels().enumerate() {
            let at = e * h * w + i;
            for c in 0..3 {
                out[start + c * plane + at] = (p[c] as f32 - mean) * inv;
            }
        }
    }
}

/// Resize to the preset (when needed) and normalise. Returns the input and the scale from the
/// original eye size to the network's, for mapping detections back.
pub fn prepare(pair: &StereoPair, preset: &Preset, mean: f32, scale: f32) -> (Vec<f32>, Scale) {
    let mut out = Vec::new();
    if pair.width() == preset.eye_width && pair.height() == preset.eye_height {
        push_normalised(pair, mean, scale, &mut out);
        return (out, Scale::default());
    }
    let (small, s) = pair.resize(preset.eye_width, preset.eye_height);
    push_normalised(&small, mean, scale, &mut out);
    (out, s)
}

#[cfg(test)]
mod tests {
    use super::*;
    use image::{Rgb, RgbImage};

    #[test]
    fn left_on_top_channel_major() {
        let left = RgbImage::from_fn(4, 2, |x, y| Rgb([x as u8, y as u8, 255]));
        let right = RgbImage::from_fn(4, 2, |x, _| Rgb([100 + x as u8, 0, 127]));
        let pair = StereoPair::new(left, right).unwrap();
        let mut v = Vec::new();
        push_normalised(&pair, 127.0, 128.0, &mut v);
        assert_eq!(v.len(), 3 * 4 * 4);
        let at = |c: usize, y: usize, x: usize| v[c * 16 + y * 4 + x];
        assert_eq!(at(0, 1, 3), (3.0 - 127.0) / 128.0); // left, red = x
        assert_eq!(at(1, 1, 0), (1.0 - 127.0) / 128.0); // left, green = y
        assert_eq!(at(0, 2, 2), (102.0 - 127.0) / 128.0); // right eye starts at row 2
        assert_eq!(at(2, 3, 1), 0.0);
    }
}
