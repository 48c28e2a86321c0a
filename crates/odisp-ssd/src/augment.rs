//! Stereo-aware augmentation. Every geometric operation is applied identically to both eyes
//! (or, for the vertical offset, to the right eye only by design), and every object's disparity
//! is recomputed from its transformed boxes with the paper's definition, so that labels stay true:
//!
//! * [`crop_window`]: the same crop / expand window in both eyes, resized to the output size;
//!   disparity scales with the width.
//! * [`flip_stereo`]: mirror both eyes **and swap them**, so disparities stay positive; the new
//!   left box is the mirrored old right box and vice versa.
//! * [`vertical_offset`]: shift the right eye by whole rows (uncalibrated rigs).
//! * [`disparity_shift`]: shift the right eye left by whole columns, adding the same amount to
//!   every disparity (a rig with other convergence). In a fixed street geometry an object's image
//!   row and size predict its disparity; this shift breaks that monocular shortcut, so only
//!   comparing the eyes tells the network dx.
//! * [`object_shift`]: move one object's right-eye patch sideways by whole columns, changing that
//!   object's disparity alone. Within a scene the objects' sizes and rows still predict their
//!   disparities relative to each other; this breaks the per-object link, the one the shift probe
//!   (paper, Figure 13) tests. The hole is filled by mirroring the background beside it, unlike
//!   the probe's interpolation, so the network cannot learn the probe's own seam.
//! * [`photometric`]: shared brightness / contrast / saturation, plus a small gain and noise per eye.

use image::{imageops, Rgb, RgbImage};
use odisp_core::disparity::{object_disparity, EdgeTolerance};
use odisp_core::stereo::StereoPair;
use odisp_core::BBox;
use rand::Rng;

#[derive(Debug, Clone, PartialEq)]
pub struct AugObject {
    pub class: usize,
    pub left: BBox,
    pub right: Option<BBox>,
    pub disparity: Option<(f32, f32)>,
}

#[derive(Debug, Clone)]
pub struct AugSample {
    pub pair: StereoPair,
    pub objects: Vec<AugObject>,
}

/// Recompute every disparity from the boxes (per-eye size of the pair).
pub fn recompute_disparity(s: &mut AugSample) {
    let (w, h) = (s.pair.width() as f32, s.pair.height() as f32);
    for o in &mut s.objects {
        o.disparity = o.right.map(|r| {
            let d = object_disparity(&o.left, &r, w, h, EdgeTolerance::default());
            (d.dx, d.dy)
        });
    }
}

/// Mirror both eyes and swap them. Returns `false` (and changes nothing) when an object has no
/// right box, since its mirrored left box would be unknown.
pub fn flip_stereo(s: &mut AugSample) -> bool {
    if s.objects.iter().any(|o| o.right.is_none()) {
        return false;
    }
    let w = s.pair.width() as f32;
    let left = imageops::flip_horizontal(&s.pair.right);
    let right = imageops::flip_horizontal(&s.pair.left);
    s.pair = StereoPair { left, right };
    for o in &mut s.objects {
        let r = o.right.expect("checked above");
        let new_left = r.flip_x(w);
        o.right = Some(o.left.flip_x(w));
        o.left = new_left;
    }
    recompute_disparity(s);
    true
}

fn crop_eye(img: &RgbImage, win: &BBox, out_w: u32, out_h: u32, fill: [u8; 3]) -> RgbImage {
    // place the window (which may extend beyond the image) onto a canvas, then resize
    let (ww, wh) = (
        win.width().round().max(1.0) as u32,
        win.height().round().max(1.0) as u32,
    );
    let (x0, y0) = (win.x0.round() as i64, win.y0.round() as i64);
    let whole = (x0, y0, ww, wh) == (0, 0, img.width(), img.height());
    let canvas = if whole {
        std::borrow::Cow::Borrowed(img)
    } else {
        let mut canvas = RgbImage::from_pixel(ww, wh, Rgb(fill));
        imageops::replace(&mut canvas, img, -x0, -y0);
        std::borrow::Cow::Owned(canvas)
    };
    if (ww, wh) == (out_w, out_h) {
        canvas.into_owned()
    } else if (ww, wh) == (2 * out_w, 2 * out_h) {
        // the commonest case (no crop, a pair at twice the preset's size): the exact halving,
        // the same pixels as the generic filter below several times faster
        crate::input::half(&canvas)
    } else {
        imageops::resize(&*canvas, out_w, out_h, imageops::FilterType::Triangle)
    }
}

/// Crop (or, with a window larger than the image, expand) the same window from both eyes and
/// resize to `out_w x out_h`. Objects whose left-box centre falls outside the window are dropped;
/// boxes are clipped; a right box that vanishes leaves the object without disparity.
pub fn crop_window(s: &mut AugSample, win: BBox, out_w: u32, out_h: u32) {
    let win = BBox::new(
        win.x0.round(),
        win.y0.round(),
        win.x1.round(),
        win.y1.round(),
    );
    let fill = [127, 127, 127];
    let left = crop_eye(&s.pair.left, &win, out_w, out_h, fill);
    let right = crop_eye(&s.pair.right, &win, out_w, out_h, fill);
    s.pair = StereoPair { left, right };
    let sx = out_w as f32 / win.width();
    let sy = out_h as f32 / win.height();
    let (fw, fh) = (out_w as f32, out_h as f32);
    let map = |b: &BBox| b.translate(-win.x0, -win.y0).scale(sx, sy).clip(fw, fh);
    s.objects.retain_mut(|o| {
        let (cx, cy) = (o.left.cx(), o.left.cy());
        if cx < win.x0 || cx >= win.x1 || cy < win.y0 || cy >= win.y1 {
            return false;
        }
        o.left = map(&o.left);
        if o.left.width() < 1.0 || o.left.height() < 1.0 {
            return false;
        }
        o.right = o
            .right
            .map(|r| map(&r))
            .filter(|r| r.width() >= 1.0 && r.height() >= 1.0);
        true
    });
    recompute_disparity(s);
}

/// Shift the right eye down by `k` rows (up for negative `k`), filling with grey.
pub fn vertical_offset(s: &mut AugSample, k: i32) {
    let (w, h) = (s.pair.width(), s.pair.height());
    let mut shifted = RgbImage::from_pixel(w, h, Rgb([127, 127, 127]));
    imageops::replace(&mut shifted, &s.pair.right, 0, k as i64);
    s.pair.right = shifted;
    for o in &mut s.objects {
        o.right = o
            .right
            .map(|r| r.translate(0.0, k as f32).clip(w as f32, h as f32))
            .filter(|r| r.width() >= 1.0 && r.height() >= 1.0);
    }
    recompute_disparity(s);
}

/// Shift the right eye left by `k` columns (right for negative `k`), filling with grey: every
/// disparity grows by `k` (boxes at the image edge follow the edge rules).
pub fn disparity_shift(s: &mut AugSample, k: i32) {
    let (w, h) = (s.pair.width(), s.pair.height());
    let mut shifted = RgbImage::from_pixel(w, h, Rgb([127, 127, 127]));
    imageops::replace(&mut shifted, &s.pair.right, -(k as i64), 0);
    s.pair.right = shifted;
    for o in &mut s.objects {
        o.right = o
            .right
            .map(|r| r.translate(-(k as f32), 0.0).clip(w as f32, h as f32))
            .filter(|r| r.width() >= 1.0 && r.height() >= 1.0);
    }
    recompute_disparity(s);
}

/// Move object `i`'s right-eye patch (its right box, rounded out to whole pixels) `k` columns to
/// the left (right for negative `k`), so that its disparity grows by `k`. The columns the patch
/// uncovers are filled, row by row, with the background mirrored about the hole's outer edge.
/// Refused (returns `false`, nothing changed) when the object has no right box, the patch or its
/// mirror source would leave the image, or the span swept by the patch (old and new place) touches
/// another object's right box, whose pixels and label it would corrupt.
pub fn object_shift(s: &mut AugSample, i: usize, k: i32) -> bool {
    let (w, h) = (s.pair.width() as i64, s.pair.height() as i64);
    let Some(r) = s.objects.get(i).and_then(|o| o.right) else {
        return false;
    };
    let k = k as i64;
    let (x0, x1) = (r.x0.floor() as i64, r.x1.ceil() as i64);
    let (y0, y1) = (r.y0.floor().max(0.0) as i64, (r.y1.ceil() as i64).min(h));
    let bw = x1 - x0;
    if k == 0 || bw <= 0 || y1 <= y0 || x0 - k < 0 || x1 - k > w {
        return false;
    }
    // the uncovered columns and the mirror source beyond their outer edge
    let (hole0, hole1) = if k > 0 {
        ((x1 - k).max(x0), x1)
    } else {
        (x0, (x0 - k).min(x1))
    };
    let n = hole1 - hole0;
    if (k > 0 && x1 + n > w) || (k < 0 && x0 - n < 0) {
        return false;
    }
    let swept = BBox::new(
        (x0.min(x0 - k)) as f32,
        y0 as f32,
        (x1.max(x1 - k)) as f32,
        y1 as f32,
    );
    let touches = s
        .objects
        .iter()
        .enumerate()
        .any(|(j, o)| j != i && o.right.is_some_and(|q| q.intersection(&swept) > 0.0));
    if touches {
        return false;
    }
    let src = s.pair.right.clone();
    let out = &mut s.pair.right;
    for y in y0..y1 {
        let y = y as u32;
        for x in hole0..hole1 {
            // mirror about the hole's outer edge: x1 - 1 + (x1 - x) for k > 0, x0 - (x - x0 + 1) else
            let m = if k > 0 {
                2 * x1 - 1 - x
            } else {
                2 * x0 - 1 - x
            };
            out.put_pixel(x as u32, y, *src.get_pixel(m as u32, y));
        }
        for x in x0..x1 {
            out.put_pixel((x - k) as u32, y, *src.get_pixel(x as u32, y));
        }
    }
    let o = &mut s.objects[i];
    o.right = Some(r.translate(-(k as f32), 0.0));
    recompute_disparity(s);
    true
}

#[derive(Debug, Clone)]
pub struct PhotometricConfig {
    pub brightness: f32,
    pub contrast: (f32, f32),
    pub saturation: (f32, f32),
    /// Per-eye gain range around 1 (e.g. 0.05 = +-5 %).
    pub eye_gain: f32,
    pub eye_noise_sigma: f32,
}

impl Default for PhotometricConfig {
    fn default() -> Self {
        PhotometricConfig {
            brightness: 32.0,
            contrast: (0.6, 1.4),
            saturation: (0.6, 1.4),
            eye_gain: 0.05,
            eye_noise_sigma: 3.0,
        }
    }
}

/// Photometric distortion shared by both eyes plus a small independent gain and noise per eye.
pub fn photometric<R: Rng>(s: &mut AugSample, cfg: &PhotometricConfig, rng: &mut R) {
    let b = if rng.gen_bool(0.5) {
        rng.gen_range(-cfg.brightness..=cfg.brightness)
    } else {
        0.0
    };
    let c = if rng.gen_bool(0.5) {
        rng.gen_range(cfg.contrast.0..=cfg.contrast.1)
    } else {
        1.0
    };
    let sat = if rng.gen_bool(0.5) {
        rng.gen_range(cfg.saturation.0..=cfg.saturation.1)
    } else {
        1.0
    };
    for eye in [&mut s.pair.left, &mut s.pair.right] {
        let gain = rng.gen_range(1.0 - cfg.eye_gain..=1.0 + cfg.eye_gain);
        let sigma = rng.gen_range(0.0..=cfg.eye_noise_sigma);
        for p in eye.pixels_mut() {
            let grey = 0.299 * p[0] as f32 + 0.587 * p[1] as f32 + 0.114 * p[2] as f32;
            let n: f32 = if sigma > 0.0 {
                (rng.gen::<f32>() + rng.gen::<f32>() + rng.gen::<f32>() - 1.5) * 2.0 * sigma
            } else {
                0.0
            };
            for k in 0..3 {
                let v = p[k] as f32;
                let v = grey + (v - grey) * sat;
                let v = (v - 127.0) * c + 127.0 + b;
                p[k] = round_to_level(v * gain + n);
            }
        }
    }
}

/// `v.round().clamp(0.0, 255.0) as u8` without `round` (a library call on baseline x86-64, in
/// a loop over every pixel of every training sample): clamping first changes nothing, and on
/// `[0, 255]` rounding half away from zero is the truncation plus one where the fraction is at
/// least one half (the fraction `v - trunc(v)` is exact there). NaN gives 0.
#[inline]
fn round_to_level(v: f32) -> u8 {
    let v = v.clamp(0.0, 255.0);
    let t = v as u8;
    t + u8::from(v - t as f32 >= 0.5)
}

/// Settings of the random geometric pipeline.
#[derive(Debug, Clone)]
pub struct AugmentConfig {
    pub out_width: u32,
    pub out_height: u32,
    pub flip_probability: f64,
    pub crop_probability: f64,
    pub expand_probability: f64,
    /// Largest expansion of the canvas (1 = none).
    pub max_expand: f32,
    /// Smallest crop as a share of the image side.
    pub min_crop: f32,
    /// Largest vertical offset of the right eye in rows (0 = off).
    pub max_vertical_offset: i32,
    /// Largest [`disparity_shift`] in columns (0 = off), applied with `disparity_shift_probability`
    /// as a uniform 1..=max shift.
    pub max_disparity_shift: i32,
    pub disparity_shift_probability: f64,
    /// Largest [`object_shift`] in columns (0 = off); each object is shifted with
    /// `object_shift_probability` by a uniform amount from `-dx / 2` to this (never 0).
    pub max_object_shift: i32,
    pub object_shift_probability: f64,
    pub photometric: Option<PhotometricConfig>,
}

impl AugmentConfig {
    pub fn training(out_width: u32, out_height: u32) -> Self {
        AugmentConfig {
            out_width,
            out_height,
            flip_probability: 0.5,
            crop_probability: 0.4,
            expand_probability: 0.2,
            max_expand: 1.6,
            min_crop: 0.5,
            max_vertical_offset: 2,
            max_disparity_shift: 0,
            disparity_shift_probability: 0.0,
            max_object_shift: 0,
            object_shift_probability: 0.0,
            photometric: Some(PhotometricConfig::default()),
        }
    }
}

/// The whole random pipeline: crop or expand (same window in both eyes, resized to the output
/// size), photometric (pointwise, so done at the smaller output size), stereo flip, vertical offset,
/// disparity shift, object shifts.
pub fn augment<R: Rng>(s: &mut AugSample, cfg: &AugmentConfig, rng: &mut R) {
    let (w, h) = (s.pair.width() as f32, s.pair.height() as f32);
    let r: f64 = rng.gen();
    let win = if r < cfg.crop_probability {
        let k = rng.gen_range(cfg.min_crop..=1.0);
        let (cw, ch) = (w * k, h * k);
        let x0 = rng.gen_range(0.0..=(w - cw));
        let y0 = rng.gen_range(0.0..=(h - ch));
        BBox::new(x0, y0, x0 + cw, y0 + ch)
    } else if r < cfg.crop_probability + cfg.expand_probability && cfg.max_expand > 1.0 {
        let k = rng.gen_range(1.0..=cfg.max_expand);
        let (cw, ch) = (w * k, h * k);
        let x0 = -rng.gen_range(0.0..=(cw - w));
        let y0 = -rng.gen_range(0.0..=(ch - h));
        BBox::new(x0, y0, x0 + cw, y0 + ch)
    } else {
        BBox::new(0.0, 0.0, w, h)
    };
    crop_window(s, win, cfg.out_width, cfg.out_height);
    if let Some(p) = &cfg.photometric {
        photometric(s, p, rng);
    }
    if rng.gen_bool(cfg.flip_probability) {
        flip_stereo(s);
    }
    if cfg.max_vertical_offset > 0 {
        let k = rng.gen_range(-cfg.max_vertical_offset..=cfg.max_vertical_offset);
        if k != 0 {
            vertical_offset(s, k);
        }
    }
    // drawn only when on, so that runs without it keep their random streams
    if cfg.max_disparity_shift > 0 && rng.gen_bool(cfg.disparity_shift_probability) {
        let k = rng.gen_range(1..=cfg.max_disparity_shift);
        disparity_shift(s, k);
    }
    if cfg.max_object_shift > 0 && cfg.object_shift_probability > 0.0 {
        for i in 0..s.objects.len() {
            if !rng.gen_bool(cfg.object_shift_probability) {
                continue;
            }
            let Some((dx, _)) = s.objects[i].disparity else {
                continue;
            };
            let lo = -((dx / 2.0).floor().max(0.0) as i32);
            let k = rng.gen_range(lo..=cfg.max_object_shift - 1);
            // skip 0: draws of lo..=max-1 map 0..max-1 to 1..max
            let k = if k >= 0 { k + 1 } else { k };
            object_shift(s, i, k);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The rounding without `round` gives the old expression's level for every float from -300
    /// to 300 in steps of 1/1024 (all halves included), around each half at one ulp, and NaN.
    #[test]
    fn round_to_level_equals_round_then_clamp() {
        let old = |v: f32| v.round().clamp(0.0, 255.0) as u8;
        let mut values: Vec<f32> = (-300 * 1024..=300 * 1024)
            .map(|i| i as f32 / 1024.0)
            .collect();
        for k in 0..256 {
            let half = k as f32 + 0.5;
            values.extend([half.next_down(), half, half.next_up()]);
        }
        values.extend([f32::NAN, f32::INFINITY, f32::NEG_INFINITY, -0.0, 1e9]);
        for v in values {
            assert_eq!(round_to_level(v), old(v), "{v}");
        }
    }

    /// A window that is the whole image, at half its size, gives the generic triangle filter's
    /// pixels (the exact halving path), and a crop still goes through the generic filter.
    #[test]
    fn crop_eye_halving_equals_the_generic_filter() {
        let img = RgbImage::from_fn(64, 40, |x, y| {
            Rgb([
                (x * 37 + y * 11) as u8,
                (x * x + 3 * y) as u8,
                ((x ^ y) * 5) as u8,
            ])
        });
        let whole = BBox::new(0.0, 0.0, 64.0, 40.0);
        let want = imageops::resize(&img, 32, 20, imageops::FilterType::Triangle);
        assert_eq!(crop_eye(&img, &whole, 32, 20, [0, 0, 0]), want);
        let crop = BBox::new(4.0, 2.0, 52.0, 34.0);
        let mut canvas = RgbImage::from_pixel(48, 32, Rgb([9, 9, 9]));
        imageops::replace(&mut canvas, &img, -4, -2);
        let want = imageops::resize(&canvas, 32, 20, imageops::FilterType::Triangle);
        assert_eq!(crop_eye(&img, &crop, 32, 20, [9, 9, 9]), want);
    }
}
