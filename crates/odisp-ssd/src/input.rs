//! Network input: the stereo pair resized to the preset's eye size, stacked (left on top) and
//! normalised as `(x - mean) / scale`, channel-major (`[3, 2H, W]`, RGB).

use image::RgbImage;
use odisp_core::stereo::{Scale, StereoPair};

use crate::preset::Preset;

/// The normalised value of each of the 256 levels, `(l - mean) / scale`, looked up instead of
/// computed per pixel (the same value as the formula, bit for bit).
fn level_table(mean: f32, scale: f32) -> [f32; 256] {
    let inv = 1.0 / scale;
    let mut lut = [0f32; 256];
    for (l, v) in lut.iter_mut().enumerate() {
        *v = (l as f32 - mean) * inv;
    }
    lut
}

/// The channel-major planes of one stacked input of `eye` pixels per eye appended to `out` (each
/// channel the left eye's rows, then the right eye's): the left eye's R, G, B and the right's.
fn eye_planes(out: &mut Vec<f32>, eye: usize) -> ([&mut [f32]; 3], [&mut [f32]; 3]) {
    let start = out.len();
    out.resize(start + 3 * 2 * eye, 0.0);
    let (r, rest) = out[start..].split_at_mut(2 * eye);
    let (g, b) = rest.split_at_mut(2 * eye);
    let ((rl, rr), (gl, gr), (bl, br)) = (
        r.split_at_mut(eye),
        g.split_at_mut(eye),
        b.split_at_mut(eye),
    );
    ([rl, gl, bl], [rr, gr, br])
}

/// Append the normalised stacked image of `pair` (already at network size) to `out`.
pub fn push_normalised(pair: &StereoPair, mean: f32, scale: f32, out: &mut Vec<f32>) {
    push_normalised_rows(pair, 0, pair.height(), mean, scale, out);
}

/// [`push_normalised`] of the rows `r0 .. r0 + rows` of both eyes (the zoomed pass's band),
/// without copying them out first: per channel plane, each eye's rows through a table of the 256
/// normalised levels (the same values, bit for bit), the two eyes on two threads.
pub fn push_normalised_rows(
    pair: &StereoPair,
    r0: u32,
    rows: u32,
    mean: f32,
    scale: f32,
    out: &mut Vec<f32>,
) {
    assert!(r0 + rows <= pair.height(), "rows inside the pair");
    let (w, h) = (pair.width() as usize, rows as usize);
    let eye = h * w;
    let lut = level_table(mean, scale);
    let first = r0 as usize * w * 3;
    let (left, right) = eye_planes(out, eye);
    let fill = |src: &[u8], planes: [&mut [f32]; 3]| {
        let src = &src[first..first + eye * 3];
        let [r, g, b] = planes;
        for (i, px) in src.chunks_exact(3).enumerate() {
            r[i] = lut[px[0] as usize];
            g[i] = lut[px[1] as usize];
            b[i] = lut[px[2] as usize];
        }
    };
    rayon::join(
        || fill(pair.left.as_raw(), left),
        || fill(pair.right.as_raw(), right),
    );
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

/// The vertical pass of [`half`] for output row `o`: the taps' rows summed into `out` (floats, in
/// tap order, as the image crate sums them).
fn half_rows(raw: &[u8], row: usize, h: usize, o: usize, out: &mut [f32]) {
    let (idx, wt, k) = taps(o, h);
    let r = |j: usize| &raw[idx[j] * row..(idx[j] + 1) * row];
    if k == 4 {
        let (a, b, c, d) = (r(0), r(1), r(2), r(3));
        let (w0, w1, w2, w3) = (wt[0], wt[1], wt[2], wt[3]);
        for i in 0..row {
            out[i] =
                0.0 + a[i] as f32 * w0 + b[i] as f32 * w1 + c[i] as f32 * w2 + d[i] as f32 * w3;
        }
    } else {
        out.fill(0.0);
        for j in 0..k {
            let (src, wj) = (r(j), wt[j]);
            for (d, &s) in out.iter_mut().zip(src) {
                *d += s as f32 * wj;
            }
        }
    }
}

/// One output column's taps: input indices, weights, and how many of them are used.
type Taps = ([usize; 4], [f32; 4], usize);

fn column_taps(w: usize) -> Vec<Taps> {
    (0..w / 2).map(|x| taps(x, w)).collect()
}

/// A filtered value as the nearest level (non-negative after the clamp, so adding one half and
/// truncating rounds it, without a call to `roundf`).
#[inline]
fn level(t: f32) -> u8 {
    (t.clamp(0.0, 255.0) + 0.5) as u8
}

/// The horizontal pass of [`half`] on one vertically filtered row: calls `put(x, channel, level)`
/// with each output level, rounded as the image crate rounds it.
fn half_cols(v: &[f32], cols: &[Taps], mut put: impl FnMut(usize, usize, u8)) {
    for (x, &taps) in cols.iter().enumerate() {
        let t = float_cols(v, taps);
        for (c, &t) in t.iter().enumerate() {
            put(x, c, level(t));
        }
    }
}

/// Halve an image's width and height exactly as `image::imageops::resize(.., Triangle)` does
/// (the filter of `StereoPair::resize`, which made the training data), several times faster:
/// the same taps ([`taps`]), first vertically into floats, then horizontally, rounded to the
/// nearest level. Needs even dimensions.
pub fn half(src: &RgbImage) -> RgbImage {
    let (w, h) = (src.width() as usize, src.height() as usize);
    let (w2, h2) = (w / 2, h / 2);
    let (raw, row) = (src.as_raw(), w * 3);
    let mut v = vec![0f32; row];
    let mut out = vec![0u8; h2 * w2 * 3];
    let cols = column_taps(w);
    for y in 0..h2 {
        half_rows(raw, row, h, y, &mut v);
        let o = &mut out[y * w2 * 3..(y + 1) * w2 * 3];
        half_cols(&v, &cols, |x, c, l| o[x * 3 + c] = l);
    }
    RgbImage::from_raw(w2 as u32, h2 as u32, out).expect("buffer size")
}

/// One eye of [`push_half_normalised`]: each output row filtered vertically, then horizontally,
/// and each level's normalised value written to the eye's three channel planes.
///
/// Inside the image the four taps weigh `1/8, 3/8, 3/8, 1/8`, and every partial sum of the float
/// filter is a multiple of 1/64 under 256, which f32 holds exactly: there the filter is integer
/// arithmetic, `(a + 3b + 3c + d)` down the rows, the same along the row, and the level
/// `(s + 32) >> 6`, the float path's value bit for bit, in 16-bit lanes. The first and last rows
/// and columns (three taps, renormalised) keep the float path.
fn half_normalised_eye(raw: &[u8], w: usize, h: usize, lut: &[f32; 256], planes: [&mut [f32]; 3]) {
    let (w2, h2) = (w / 2, h / 2);
    let row = w * 3;
    let mut v = vec![0f32; row];
    let mut vi = vec![0u16; row];
    let mut hi = vec![0u16; row];
    let cols = column_taps(w);
    let [r, g, b] = planes;
    for y in 0..h2 {
        let o = y * w2;
        let (r, g, b) = (&mut r[o..o + w2], &mut g[o..o + w2], &mut b[o..o + w2]);
        let interior_row = y >= 1 && 2 * y + 2 < h;
        if interior_row && w2 >= 3 {
            vertical_int(raw, row, y, &mut vi);
            horizontal_int(&vi, &mut hi);
            // column x's sums start at 6x - 3; a level is at most 255, so a byte indexes the table
            let int_level = |s: u16| ((s + 32) >> 6) as u8 as usize;
            let inner = 1..w2 - 1;
            let planes = r[inner.clone()].iter_mut().zip(&mut g[inner.clone()]);
            for (((r, g), b), s) in planes.zip(&mut b[inner]).zip(hi[3..].chunks_exact(6)) {
                (*r, *g, *b) = (
                    lut[int_level(s[0])],
                    lut[int_level(s[1])],
                    lut[int_level(s[2])],
                );
            }
            // the border columns through the float taps, on the same (exact) vertical sums of
            // the four pixels at either end they read
            let ends = [0..row.min(12), row.saturating_sub(12)..row];
            for i in ends.into_iter().flatten() {
                v[i] = vi[i] as f32 * 0.125;
            }
            for x in [0, w2 - 1] {
                put_float(
                    &mut [&mut *r, &mut *g, &mut *b],
                    x,
                    float_cols(&v, cols[x]),
                    lut,
                );
            }
            continue;
        }
        half_rows(raw, row, h, y, &mut v);
        for (x, &taps) in cols.iter().enumerate() {
            put_float(
                &mut [&mut *r, &mut *g, &mut *b],
                x,
                float_cols(&v, taps),
                lut,
            );
        }
    }
}

/// Output column `x`'s normalised levels of the float filter's three values `t`.
#[inline]
fn put_float(planes: &mut [&mut [f32]; 3], x: usize, t: [f32; 3], lut: &[f32; 256]) {
    for (plane, t) in planes.iter_mut().zip(t) {
        plane[x] = lut[level(t) as usize];
    }
}

/// The three channels' float taps of one output column on a vertically filtered row `v`, summed
/// in tap order as the image crate sums them.
#[inline]
fn float_cols(v: &[f32], (idx, wt, k): Taps) -> [f32; 3] {
    let mut t = [0f32; 3];
    if k == 4 {
        let s = &v[3 * idx[0]..3 * idx[0] + 12];
        for (c, t) in t.iter_mut().enumerate() {
            *t = 0.0 + s[c] * wt[0] + s[3 + c] * wt[1] + s[6 + c] * wt[2] + s[9 + c] * wt[3];
        }
    } else {
        for (c, t) in t.iter_mut().enumerate() {
            for j in 0..k {
                *t += v[idx[j] * 3 + c] * wt[j];
            }
        }
    }
    t
}

/// Output row `y`'s vertical sums `a + 3b + 3c + d` of the rows `2y - 1 ..= 2y + 2` (all inside
/// the image): eight times the float filter's value, exactly.
fn vertical_int(raw: &[u8], row: usize, y: usize, out: &mut [u16]) {
    let r = |i: usize| &raw[i * row..(i + 1) * row];
    let (a, b, c, d) = (r(2 * y - 1), r(2 * y), r(2 * y + 1), r(2 * y + 2));
    for ((((o, &a), &b), &c), &d) in out.iter_mut().zip(a).zip(b).zip(c).zip(d) {
        *o = a as u16 + 3 * (b as u16 + c as u16) + d as u16;
    }
}

/// The horizontal sums `v[j] + 3 v[j + 3] + 3 v[j + 6] + v[j + 9]` of interleaved RGB sums (the
/// four pixels from the one at `j / 3`, channel `j % 3`), at every `j` the row allows: output
/// column `x`'s channel `c` is at `6x - 3 + c`. At most 64 x 255, well inside 16 bits.
fn horizontal_int(v: &[u16], out: &mut [u16]) {
    let n = v.len().saturating_sub(9);
    let (a, b, c, d) = (&v[..n], &v[3..n + 3], &v[6..n + 6], &v[9..n + 9]);
    for ((((o, &a), &b), &c), &d) in out[..n].iter_mut().zip(a).zip(b).zip(c).zip(d) {
        *o = a + 3 * (b + c) + d;
    }
}

/// [`half`] of both eyes and [`push_normalised`] in one pass, without intermediate images, the
/// two eyes on two threads: the same values, bit for bit.
pub fn push_half_normalised(pair: &StereoPair, mean: f32, scale: f32, out: &mut Vec<f32>) {
    let (w, h) = (pair.width() as usize, pair.height() as usize);
    let (w2, h2) = (w / 2, h / 2);
    let lut = level_table(mean, scale);
    let (left, right) = eye_planes(out, h2 * w2);
    rayon::join(
        || half_normalised_eye(pair.left.as_raw(), w, h, &lut, left),
        || half_normalised_eye(pair.right.as_raw(), w, h, &lut, right),
    );
}

/// Resize to the preset (when needed) and normalise. Returns the input and the scale from the
/// original eye size to the network's, for mapping detections back.
pub fn prepare(pair: &StereoPair, preset: &Preset, mean: f32, scale: f32) -> (Vec<f32>, Scale) {
    let mut out = Vec::new();
    let s = prepare_into(pair, preset, mean, scale, &mut out);
    (out, s)
}

/// [`prepare`] into a buffer that is reused from frame to frame (cleared first).
pub fn prepare_into(
    pair: &StereoPair,
    preset: &Preset,
    mean: f32,
    scale: f32,
    out: &mut Vec<f32>,
) -> Scale {
    out.clear();
    if pair.width() == preset.eye_width && pair.height() == preset.eye_height {
        push_normalised(pair, mean, scale, out);
        return Scale::default();
    }
    if pair.width() == 2 * preset.eye_width && pair.height() == 2 * preset.eye_height {
        // the common case (640x320 frames into od320): the same filter, several times faster
        push_half_normalised(pair, mean, scale, out);
        return Scale::between(
            pair.width(),
            pair.height(),
            preset.eye_width,
            preset.eye_height,
        );
    }
    let (small, s) = pair.resize(preset.eye_width, preset.eye_height);
    push_normalised(&small, mean, scale, out);
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use image::Rgb;

    /// A pair of `w` x `h` eyes with patterned, different content.
    fn patterned_pair(w: u32, h: u32) -> StereoPair {
        let eye = |k: u32| {
            RgbImage::from_fn(w, h, |x, y| {
                Rgb([
                    (x * 13 + y * 7 + k) as u8,
                    (x * y + k) as u8,
                    ((x ^ y) * 9) as u8,
                ])
            })
        };
        StereoPair::new(eye(0), eye(50)).unwrap()
    }

    #[test]
    fn normalising_a_band_of_rows_equals_normalising_the_cropped_pair() {
        let pair = patterned_pair(37, 21);
        let crop = |img: &RgbImage| image::imageops::crop_imm(img, 0, 5, 37, 9).to_image();
        let cropped = StereoPair::new(crop(&pair.left), crop(&pair.right)).unwrap();
        // the per-pixel formula, written out, on the cropped pair
        let mut want = vec![0f32; 3 * 2 * 9 * 37];
        for (e, img) in [&cropped.left, &cropped.right].into_iter().enumerate() {
            for (i, p) in img.pixels().enumerate() {
                for c in 0..3 {
                    want[c * 2 * 9 * 37 + e * 9 * 37 + i] = (p[c] as f32 - 127.0) * (1.0 / 128.0);
                }
            }
        }
        let mut band = vec![1.0];
        push_normalised_rows(&pair, 5, 9, 127.0, 128.0, &mut band);
        assert_eq!(band[0], 1.0, "appended after what was there");
        assert_eq!(&band[1..], &want[..]);
        let mut whole = Vec::new();
        push_normalised(&cropped, 127.0, 128.0, &mut whole);
        assert_eq!(whole, want);
    }

    #[test]
    fn fused_half_normalise_equals_the_two_steps() {
        let pair = patterned_pair(40, 22);
        let mut fused = Vec::new();
        push_half_normalised(&pair, 127.0, 128.0, &mut fused);
        let small = StereoPair::new(half(&pair.left), half(&pair.right)).unwrap();
        let mut two = Vec::new();
        push_normalised(&small, 127.0, 128.0, &mut two);
        assert_eq!(fused, two);
        // and prepare takes this path for a 2x input
        let preset = Preset {
            eye_width: 20,
            eye_height: 11,
            ..Preset::od320()
        };
        assert_eq!(prepare(&pair, &preset, 127.0, 128.0).0, two);
    }

    #[test]
    fn the_integer_interior_equals_the_float_filter_at_every_extreme() {
        // saturated and empty stretches (the largest sums), stripes at the Nyquist frequency and
        // a pseudo-random texture over all levels, in eyes whose rows and columns are not
        // multiples of a vector's width
        let eye = |k: u32| {
            RgbImage::from_fn(70, 46, |x, y| {
                let h = (x.wrapping_mul(2_654_435_761) ^ y.wrapping_mul(40_503) ^ k)
                    .wrapping_mul(2_246_822_519);
                let stripe = if (x + y) % 2 == 0 { 255 } else { 0 };
                match (x / 10 + y / 9 + k) % 4 {
                    0 => Rgb([255, 255, 255]),
                    1 => Rgb([stripe, 255 - stripe, 0]),
                    2 => Rgb([(h >> 24) as u8, (h >> 16) as u8, (h >> 8) as u8]),
                    _ => Rgb([0, (h >> 3) as u8, 255]),
                }
            })
        };
        let pair = StereoPair::new(eye(0), eye(1)).unwrap();
        let mut fused = Vec::new();
        push_half_normalised(&pair, 127.0, 128.0, &mut fused);
        let small = StereoPair::new(half(&pair.left), half(&pair.right)).unwrap();
        let mut two = Vec::new();
        push_normalised(&small, 127.0, 128.0, &mut two);
        assert_eq!(fused.len(), two.len());
        for (i, (a, b)) in fused.iter().zip(&two).enumerate() {
            assert_eq!(a.to_bits(), b.to_bits(), "value {i}");
        }
    }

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
