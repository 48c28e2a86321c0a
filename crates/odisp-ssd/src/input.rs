//! Network input: the stereo pair resized to the preset's eye size, stacked (left on top) and
//! normalised as `(x - mean) / scale`, channel-major (`[3, 2H, W]`, RGB).

use image::{Rgb, RgbImage};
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

/// The taps of `image::imageops::resize(.., Triangle)` for output `o` of a factor-2 reduction of
/// `n` samples: inputs `2o-1 ..= 2o+2` weighted `1, 3, 3, 1` (centre `2o + 0.5`), those outside
/// `0..n` dropped and the rest renormalised.
fn taps(o: usize, n: usize) -> ([usize; 4], [f32; 4], usize) {
    let mut idx = [0usize; 4];
    let mut w = [0f32; 4];
    let mut k = 0;
    for (j, wt) in [0.25f32, 0.75, 0.75, 0.25].into_iter().enumerate() {
        let i = 2 * o as i64 - 1 + j as i64;
        if i >= 0 && (i as usize) < n {
            idx[k] = i as usize;
            w[k] = wt;
            k += 1;
        }
    }
    let sum: f32 = w[..k].iter().sum();
    for x in &mut w[..k] {
        *x /= sum;
    }
    (idx, w, k)
}

/// Halve an image's width and height exactly as `image::imageops::resize(.., Triangle)` does
/// (the filter of `StereoPair::resize`, which made the training data), several times faster:
/// the same taps ([`taps`]), first vertically into floats, then horizontally, rounded to the
/// nearest level. Needs even dimensions.
pub fn half(src: &RgbImage) -> RgbImage {
    let (w, h) = src.dimensions();
    let (w, h) = (w as usize, h as usize);
    let (w2, h2) = (w / 2, h / 2);
    let raw = src.as_raw();
    let row = w * 3;
    let mut v = vec![0f32; h2 * row];
    for o in 0..h2 {
        let (idx, wt, k) = taps(o, h);
        let out = &mut v[o * row..(o + 1) * row];
        for j in 0..k {
            let src_row = &raw[idx[j] * row..(idx[j] + 1) * row];
            let wj = wt[j];
            for (d, &s) in out.iter_mut().zip(src_row) {
                *d += s as f32 * wj;
            }
        }
    }
    let cols: Vec<_> = (0..w2).map(|x| taps(x, w)).collect();
    let mut out = vec![0u8; h2 * w2 * 3];
    for y in 0..h2 {
        let vr = &v[y * row..(y + 1) * row];
        for (x, (idx, wt, k)) in cols.iter().enumerate() {
            for c in 0..3 {
                let mut t = 0f32;
                for j in 0..*k {
                    t += vr[idx[j] * 3 + c] * wt[j];
                }
                out[(y * w2 + x) * 3 + c] = t.clamp(0.0, 255.0).round() as u8;
            }
        }
    }
    RgbImage::from_raw(w2 as u32, h2 as u32, out).expect("buffer size")
}

/// Resize to the preset (when needed) and normalise. Returns the input and the scale from the
/// original eye size to the network's, for mapping detections back.
pub fn prepare(pair: &StereoPair, preset: &Preset, mean: f32, scale: f32) -> (Vec<f32>, Scale) {
    let mut out = Vec::new();
    if pair.width() == preset.eye_width && pair.height() == preset.eye_height {
        push_normalised(pair, mean, scale, &mut out);
        return (out, Scale::default());
    }
    let (small, s) =
        if pair.width() == 2 * preset.eye_width && pair.height() == 2 * preset.eye_height {
            // the common case (640x320 frames into od320): the same filter, 5-10x faster
            let s = Scale::between(
                pair.width(),
                pair.height(),
                preset.eye_width,
                preset.eye_height,
            );
            (
                StereoPair {
                    left: half(&pair.left),
                    right: half(&pair.right),
                },
                s,
            )
        } else {
            pair.resize(preset.eye_width, preset.eye_height)
        };
    push_normalised(&small, mean, scale, &mut out);
    (out, s)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn half_is_the_triangle_resize() {
        // a textured image with sharp edges: every tap weight matters
        let img = RgbImage::from_fn(64, 38, |x, y| {
            let v = (x * 37 + y * 91 + (x * y) % 17) as u8;
            Rgb([
                v,
                v.wrapping_mul(3),
                if (x / 3 + y / 5) % 2 == 0 { 255 } else { 0 },
            ])
        });
        let want = image::imageops::resize(&img, 32, 19, image::imageops::FilterType::Triangle);
        let got = half(&img);
        assert_eq!(got.dimensions(), want.dimensions());
        let mut max = 0i32;
        let mut differ = 0;
        for (a, b) in got.as_raw().iter().zip(want.as_raw()) {
            let d = (*a as i32 - *b as i32).abs();
            max = max.max(d);
            differ += (d > 0) as usize;
        }
        // rounding of float sums at .5 may differ by one level, rarely
        assert!(max <= 1, "max difference {max} levels");
        assert!(differ * 100 < got.as_raw().len(), "{differ} values differ");
    }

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
