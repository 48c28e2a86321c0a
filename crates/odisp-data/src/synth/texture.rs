//! Textures for synthetic scenes: value noise, and real photos embedded in the binary.
//!
//! Every texture is a function of a surface's own coordinates, so a surface seen by both eyes
//! carries the same pattern, shifted by exactly its disparity.

use super::style::PhotoSet;
use image::RgbImage;
use std::sync::OnceLock;

/// Deterministic 2-D integer hash to [0, 1).
fn hash(x: i32, y: i32, seed: u32) -> f32 {
    let mut h = (x as u32).wrapping_mul(0x27d4_eb2d)
        ^ (y as u32).wrapping_mul(0x1656_67b1)
        ^ seed.wrapping_mul(0x9e37_79b9);
    h ^= h >> 15;
    h = h.wrapping_mul(0x85eb_ca6b);
    h ^= h >> 13;
    h = h.wrapping_mul(0xc2b2_ae35);
    h ^= h >> 16;
    (h & 0x00ff_ffff) as f32 / 16_777_216.0
}

/// Smooth value noise in [0, 1).
pub fn value_noise(x: f32, y: f32, seed: u32) -> f32 {
    let xi = x.floor();
    let yi = y.floor();
    let (fx, fy) = (x - xi, y - yi);
    let (sx, sy) = (fx * fx * (3.0 - 2.0 * fx), fy * fy * (3.0 - 2.0 * fy));
    let (xi, yi) = (xi as i32, yi as i32);
    let a = hash(xi, yi, seed);
    let b = hash(xi + 1, yi, seed);
    let c = hash(xi, yi + 1, seed);
    let d = hash(xi + 1, yi + 1, seed);
    let top = a + (b - a) * sx;
    let bottom = c + (d - c) * sx;
    top + (bottom - top) * sy
}

/// Fractal (3-octave) value noise in [0, 1).
pub fn fbm(x: f32, y: f32, seed: u32) -> f32 {
    (value_noise(x, y, seed) * 0.57
        + value_noise(x * 2.03, y * 2.03, seed ^ 0x51) * 0.29
        + value_noise(x * 4.1, y * 4.1, seed ^ 0xa3) * 0.14)
        .min(0.9999)
}

/// Per-pixel white noise in [0, 1) (for fine grain such as asphalt).
pub fn grain(x: f32, y: f32, seed: u32) -> f32 {
    hash(x.floor() as i32, y.floor() as i32, seed)
}

static PHOTOS: OnceLock<Vec<RgbImage>> = OnceLock::new();

macro_rules! photo {
    ($name:literal) => {
        include_bytes!(concat!("../../assets/photos/", $name)).as_slice()
    };
}

/// Photos 0 and 1: object and facade textures of the `street` style.
const TEXTURES: [&[u8]; 2] = [
    photo!("darknet_dog.jpg"),
    photo!("opencv_licenseplate_motion.jpg"),
];

/// Backdrops and floors of training styles (no vehicle or person in any of them).
const BACKDROPS: [&[u8]; 16] = [
    photo!("backdrops/opencv_fruits.jpg"),
    photo!("backdrops/opencv_baboon.jpg"),
    photo!("backdrops/opencv_home.jpg"),
    photo!("backdrops/opencv_leuvenA.jpg"),
    photo!("backdrops/opencv_board.jpg"),
    photo!("backdrops/opencv_building.jpg"),
    photo!("backdrops/opencv_orange.jpg"),
    photo!("backdrops/opencv_butterfly.jpg"),
    photo!("backdrops/opencv_aero1.jpg"),
    photo!("backdrops/opencv_text_defocus.jpg"),
    photo!("backdrops/opencv_ela_original.jpg"),
    photo!("backdrops/opencv_squirrel_cls.jpg"),
    photo!("backdrops/skimage_rocket.jpg"),
    photo!("backdrops/skimage_brick.jpg"),
    photo!("backdrops/skimage_grass.jpg"),
    photo!("backdrops/skimage_gravel.jpg"),
];

/// Photos of the held-out style only.
const HELDOUT: [&[u8]; 6] = [
    photo!("heldout/opencv_apple.jpg"),
    photo!("heldout/opencv_aero3.jpg"),
    photo!("heldout/opencv_graf1.jpg"),
    photo!("heldout/skimage_coffee.jpg"),
    photo!("heldout/skimage_chelsea.jpg"),
    photo!("heldout/skimage_coins.jpg"),
];

/// Indices into [`photos`] of a style's photo set.
pub fn photo_range(set: PhotoSet) -> std::ops::Range<usize> {
    let b = TEXTURES.len();
    match set {
        PhotoSet::Train => b..b + BACKDROPS.len(),
        PhotoSet::Heldout => b + BACKDROPS.len()..b + BACKDROPS.len() + HELDOUT.len(),
    }
}

/// The embedded photos (see `assets/photos/README.md`), decoded once: the two textures, then the
/// training backdrops, then the held-out ones ([`photo_range`]).
pub fn photos() -> &'static [RgbImage] {
    PHOTOS.get_or_init(|| {
        TEXTURES
            .iter()
            .chain(BACKDROPS.iter())
            .chain(HELDOUT.iter())
            .map(|b| {
                image::load_from_memory(b)
                    .expect("embedded photo decodes")
                    .to_rgb8()
            })
            .collect()
    })
}

/// A photo sampled with bilinear interpolation and mirrored tiling, at continuous coordinates.
pub fn photo_sample(img: &RgbImage, x: f32, y: f32) -> [f32; 3] {
    let (w, h) = (img.width() as i64, img.height() as i64);
    let wrap = |v: i64, n: i64| {
        let p = v.rem_euclid(2 * n);
        if p < n {
            p
        } else {
            2 * n - 1 - p
        }
    };
    let x = x - 0.5;
    let y = y - 0.5;
    let (x0, y0) = (x.floor(), y.floor());
    let (fx, fy) = (x - x0, y - y0);
    let (x0, y0) = (x0 as i64, y0 as i64);
    let px = |xx: i64, yy: i64| {
        let p = img.get_pixel(wrap(xx, w) as u32, wrap(yy, h) as u32);
        [p[0] as f32, p[1] as f32, p[2] as f32]
    };
    let (a, b, c, d) = (
        px(x0, y0),
        px(x0 + 1, y0),
        px(x0, y0 + 1),
        px(x0 + 1, y0 + 1),
    );
    let mut out = [0.0; 3];
    for i in 0..3 {
        let top = a[i] + (b[i] - a[i]) * fx;
        let bot = c[i] + (d[i] - c[i]) * fx;
        out[i] = top + (bot - top) * fy;
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn noise_is_deterministic_and_bounded() {
        for i in 0..1000 {
            let (x, y) = (i as f32 * 0.37, i as f32 * 0.11);
            let v = fbm(x, y, 7);
            assert!((0.0..1.0).contains(&v));
            assert_eq!(v, fbm(x, y, 7));
        }
        assert_ne!(value_noise(3.3, 1.2, 1), value_noise(3.3, 1.2, 2));
    }

    #[test]
    fn photos_decode() {
        let p = photos();
        assert_eq!(p.len(), 24);
        assert_eq!(p[0].dimensions(), (768, 576));
        let (train, held) = (photo_range(PhotoSet::Train), photo_range(PhotoSet::Heldout));
        assert_eq!(
            (train.start, train.end, held.start, held.end),
            (2, 18, 18, 24)
        );
        let s = photo_sample(&p[0], -10.0, 5000.0); // tiled, never out of range
        assert!(s.iter().all(|v| (0.0..=255.0).contains(v)));
    }
}
