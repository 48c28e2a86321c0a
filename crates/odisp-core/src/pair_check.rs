//! Does a pair of eye images look like two views of one scene? A cheap test that catches inputs
//! read the wrong way: one eye image taken as a stacked pair (its top half against its bottom
//! half), a side-by-side frame taken as stacked, or two unrelated pictures given as left and right.
//!
//! Both eyes are reduced to grey at most [`WIDTH`] columns wide and differentiated along the rows
//! (so lighting gradients and exposure differences between the eyes do not count). The left eye
//! is cut into tiles of [`BAND`] rows by [`TILE`] columns; each tile is matched in the right eye at every horizontal
//! offset from [`MIN_SHIFT`] to a quarter of the width (the right-eye content of a stereo pair lies
//! to the left, `x_right = x_left - dx`) and at vertical offsets up to [`MAX_DY`] rows (rigs that are
//! not rectified), scored by zero-normalised cross-correlation. The pair's score is the median of
//! the tiles' best scores. A real stereo pair scores near 1; halves of one picture score low
//! because nothing in one half repeats in the other at a small vertical offset.

use image::RgbImage;

/// Columns of the reduced eyes (wider eyes are averaged down by a whole factor).
pub const WIDTH: u32 = 192;
/// Rows per band of the reduced left eye.
pub const BAND: usize = 6;
/// Columns per tile of a band: each tile finds its own offset (a band crosses near and far things).
pub const TILE: usize = 48;
/// Vertical offsets tried, in reduced rows (either way).
pub const MAX_DY: i32 = 2;
/// The most negative horizontal offset tried (reduced columns): a little slack for rigs whose
/// zero-disparity plane is near.
pub const MIN_SHIFT: i32 = -2;
/// A tile counts only when its derivative's standard deviation reaches this (grey levels).
pub const MIN_TEXTURE: f32 = 1.5;
/// Fewer textured tiles than this: the test cannot tell.
pub const MIN_BANDS: usize = 4;
/// Pairs scoring under this are not taken for two views of one scene. On synthetic pairs of the
/// street, broad and held-out styles (640x320 eyes, 40 each) real pairs scored 0.49-0.96 (median
/// 0.68-0.84), while one eye image taken as a stacked pair, a side-by-side frame taken as stacked
/// and a stacked pair taken as side by side scored 0.16-0.67 (median 0.25), and 24 single photos
/// 0.18-0.38: the threshold sits below the pairs, so a refusal is sure and a few misreadings pass.
pub const THRESHOLD: f32 = 0.4;

/// The outcome of [`pair_score`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PairScore {
    /// Median over the textured tiles of each tile's best correlation, in [-1, 1].
    pub score: f32,
    /// How many tiles had texture enough to be scored.
    pub tiles: usize,
}

impl PairScore {
    /// Whether the pair looks like two views of one scene.
    pub fn looks_like_a_pair(&self) -> bool {
        self.score >= THRESHOLD
    }
}

/// A grey image reduced by a whole factor and differentiated along its rows.
struct Reduced {
    w: usize,
    h: usize,
    /// `w * h` row-major horizontal derivatives (the last column is 0).
    d: Vec<f32>,
}

fn reduce(img: &RgbImage, factor: u32) -> Reduced {
    let f = factor as usize;
    let (w, h) = (img.width() as usize / f, img.height() as usize / f);
    let raw = img.as_raw();
    let stride = img.width() as usize * 3;
    let mut grey = vec![0f32; w * h];
    for y in 0..h {
        for x in 0..w {
            let mut s = 0f32;
            for yy in y * f..(y + 1) * f {
                let row = &raw[yy * stride + x * f * 3..yy * stride + (x + 1) * f * 3];
                for p in row.chunks_exact(3) {
                    s += 0.299 * p[0] as f32 + 0.587 * p[1] as f32 + 0.114 * p[2] as f32;
                }
            }
            grey[y * w + x] = s / (f * f) as f32;
        }
    }
    let mut d = vec![0f32; w * h];
    for y in 0..h {
        for x in 0..w.saturating_sub(1) {
            d[y * w + x] = grey[y * w + x + 1] - grey[y * w + x];
        }
    }
    Reduced { w, h, d }
}

/// Zero-normalised cross-correlation of the left tile (rows `y0..y0 + BAND`, columns `cols`)
/// against the right eye at offset (`shift`, `dy`): left (x, y) against right (x - shift, y + dy),
/// over the columns both cover. `None` where the overlap is empty or flat.
fn zncc(
    l: &Reduced,
    r: &Reduced,
    y0: usize,
    cols: (usize, usize),
    shift: i32,
    dy: i32,
) -> Option<f32> {
    let x_lo = (shift.max(0) as usize).max(cols.0);
    let x_hi = ((l.w as i32 - 1).min(r.w as i32 - 1 + shift).max(0) as usize).min(cols.1);
    if x_hi <= x_lo + 2 {
        return None;
    }
    let (mut n, mut sa, mut sb, mut saa, mut sbb, mut sab) = (0f64, 0f64, 0f64, 0f64, 0f64, 0f64);
    for y in y0..y0 + BAND {
        let yr = y as i32 + dy;
        if yr < 0 || yr >= r.h as i32 {
            continue;
        }
        let lrow = &l.d[y * l.w..(y + 1) * l.w];
        let rrow = &r.d[yr as usize * r.w..(yr as usize + 1) * r.w];
        for x in x_lo..x_hi {
            let a = lrow[x] as f64;
            let b = rrow[(x as i32 - shift) as usize] as f64;
            n += 1.0;
            sa += a;
            sb += b;
            saa += a * a;
            sbb += b * b;
            sab += a * b;
        }
    }
    if n < 8.0 {
        return None;
    }
    let va = saa - sa * sa / n;
    let vb = sbb - sb * sb / n;
    if va <= 1e-9 || vb <= 1e-9 {
        return None;
    }
    Some(((sab - sa * sb / n) / (va * vb).sqrt()) as f32)
}

/// How well `right` matches `left` as the other eye of a stereo pair; `None` when the eyes hold
/// too little texture to tell (fewer than [`MIN_BANDS`] textured tiles), or differ in size.
pub fn pair_score(left: &RgbImage, right: &RgbImage) -> Option<PairScore> {
    if left.dimensions() != right.dimensions() || left.width() == 0 {
        return None;
    }
    let factor = left.width().div_ceil(WIDTH).max(1);
    let (l, r) = (reduce(left, factor), reduce(right, factor));
    if l.w < 8 || l.h < BAND {
        return None;
    }
    let max_shift = (l.w / 4) as i32;
    let mut best_per_tile = Vec::new();
    let tw = TILE.min(l.w);
    for y0 in (0..=l.h - BAND).step_by(BAND) {
        for x0 in (0..=l.w - tw).step_by(tw) {
            let cols = (x0, x0 + tw);
            let band: Vec<f32> = (y0..y0 + BAND)
                .flat_map(|y| l.d[y * l.w + cols.0..y * l.w + cols.1].iter().copied())
                .collect();
            let mean = band.iter().sum::<f32>() / band.len() as f32;
            let var = band.iter().map(|v| (v - mean) * (v - mean)).sum::<f32>() / band.len() as f32;
            if var.sqrt() < MIN_TEXTURE {
                continue;
            }
            let best = (-MAX_DY..=MAX_DY)
                .flat_map(|dy| (MIN_SHIFT..=max_shift).map(move |s| (s, dy)))
                .filter_map(|(s, dy)| zncc(&l, &r, y0, cols, s, dy))
                .fold(f32::MIN, f32::max);
            if best > f32::MIN {
                best_per_tile.push(best);
            }
        }
    }
    if best_per_tile.len() < MIN_BANDS {
        return None;
    }
    best_per_tile.sort_by(f32::total_cmp);
    Some(PairScore {
        score: best_per_tile[best_per_tile.len() / 2],
        tiles: best_per_tile.len(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use image::Rgb;

    /// A textured scene (a hash of coarse cells, so every band has edges) seen from `x0`.
    fn scene(w: u32, h: u32, x0: i64, seed: u32) -> RgbImage {
        RgbImage::from_fn(w, h, |x, y| {
            let cx = ((x as i64 + x0).rem_euclid(100_000) / 3) as u32;
            let cy = y / 3;
            let v = (cx.wrapping_mul(2_654_435_761) ^ cy.wrapping_mul(40_503) ^ seed)
                .wrapping_mul(2_246_822_519)
                >> 24;
            Rgb([v as u8, v as u8, (v / 2) as u8])
        })
    }

    #[test]
    fn two_views_of_one_scene_score_high_and_unrelated_halves_low() {
        // the right eye sees the scene 20 px further right: content shifted left by 20
        let left = scene(320, 160, 0, 1);
        let right = scene(320, 160, 20, 1);
        let s = pair_score(&left, &right).unwrap();
        assert!(s.score > 0.9 && s.looks_like_a_pair(), "{s:?}");
        let other = scene(320, 160, 0, 2);
        let s = pair_score(&left, &other).unwrap();
        assert!(s.score < 0.3 && !s.looks_like_a_pair(), "{s:?}");
    }

    #[test]
    fn a_vertical_misalignment_within_the_search_still_matches() {
        let left = scene(192, 96, 0, 3);
        let full = scene(192, 98, 8, 3);
        // the right eye one row lower: its row y shows the left eye's row y - 1
        let right = image::imageops::crop_imm(&full, 0, 0, 192, 96).to_image();
        let shifted = RgbImage::from_fn(192, 96, |x, y| *right.get_pixel(x, y.saturating_sub(1)));
        assert!(pair_score(&left, &shifted).unwrap().looks_like_a_pair());
    }

    #[test]
    fn flat_eyes_cannot_be_told() {
        let flat = RgbImage::from_pixel(64, 32, Rgb([90, 90, 90]));
        assert_eq!(pair_score(&flat, &flat), None);
        assert_eq!(pair_score(&flat, &RgbImage::new(32, 32)), None);
    }
}
