//! Galleries of the worst misses and false alarms: for each object, the left eye cropped around
//! its left box (with a margin) above the right eye cropped around its right box, both boxes
//! drawn, a caption below; tiles in rows under a title.

use std::path::Path;

use image::imageops::{self, FilterType};
use image::{Rgb, RgbImage};
use odisp_core::draw::{label, rect};
use odisp_core::geometry::BBox;
use odisp_core::stereo::StereoPair;

use crate::canvas::save;
use crate::Result;

/// Height of each eye's crop in a tile, and the widest a tile gets.
pub const EYE_H: u32 = 80;
pub const TILE_W: u32 = 160;
const CAPTION_H: u32 = 30;
const GAP: u32 = 6;
const COLUMNS: u32 = 6;
const TITLE_H: u32 = 28;

/// The crop window around `b` in an eye of `w` x `h`: the box with half its size again on every
/// side, at least 24 px, inside the eye.
fn window(b: &BBox, w: u32, h: u32) -> (u32, u32, u32, u32) {
    let mw = (b.width() * 0.5).max(12.0);
    let mh = (b.height() * 0.5).max(12.0);
    let x0 = (b.x0 - mw).floor().clamp(0.0, w.saturating_sub(1) as f32) as u32;
    let y0 = (b.y0 - mh).floor().clamp(0.0, h.saturating_sub(1) as f32) as u32;
    let x1 = ((b.x1 + mw).ceil() as u32).clamp(x0 + 1, w.max(x0 + 1));
    let y1 = ((b.y1 + mh).ceil() as u32).clamp(y0 + 1, h.max(y0 + 1));
    (x0, y0, x1 - x0, y1 - y0)
}

/// One eye cropped around `b` with `b` drawn, scaled to [`EYE_H`] rows (at most [`TILE_W`] wide).
fn eye_crop(eye: &RgbImage, b: &BBox, colour: [u8; 3]) -> RgbImage {
    let (x, y, w, h) = window(b, eye.width(), eye.height());
    let mut crop = imageops::crop_imm(eye, x, y, w, h).to_image();
    rect(
        &mut crop,
        &b.translate(-(x as f32), -(y as f32)),
        0.0,
        1,
        colour,
    );
    let s = (EYE_H as f32 / h as f32).min(TILE_W as f32 / w as f32);
    let (nw, nh) = (
        ((w as f32 * s).round() as u32).max(1),
        ((h as f32 * s).round() as u32).max(1),
    );
    imageops::resize(&crop, nw, nh, FilterType::Triangle)
}

/// A tile: the left eye around `left`, the right eye around `right`, and up to two caption lines.
pub fn tile(
    pair: &StereoPair,
    left: &BBox,
    right: &BBox,
    caption: &[String],
    colour: [u8; 3],
) -> RgbImage {
    let l = eye_crop(&pair.left, left, colour);
    let r = eye_crop(&pair.right, right, colour);
    let mut t = RgbImage::from_pixel(TILE_W, 2 * EYE_H + CAPTION_H, Rgb([32, 32, 32]));
    imageops::replace(&mut t, &l, ((TILE_W - l.width()) / 2) as i64, 0);
    imageops::replace(&mut t, &r, ((TILE_W - r.width()) / 2) as i64, EYE_H as i64);
    for (k, line) in caption.iter().take(2).enumerate() {
        label(
            &mut t,
            3.0,
            (2 * EYE_H + 2 + 14 * k as u32) as f32,
            12.0,
            line,
            [255, 255, 255],
        );
    }
    t
}

/// Lay `tiles` out in rows of six under `title` and save the picture; with no tiles, the title
/// and a line saying so.
pub fn draw(path: &Path, title: &str, tiles: &[RgbImage]) -> Result<()> {
    let cols = COLUMNS.min(tiles.len().max(1) as u32);
    let rows = (tiles.len() as u32).div_ceil(COLUMNS).max(1);
    let tile_h = 2 * EYE_H + CAPTION_H;
    let w = (cols * (TILE_W + GAP) + GAP).max(480);
    let h = TITLE_H + rows * (tile_h + GAP) + GAP;
    let mut img = RgbImage::from_pixel(w, h, Rgb([255, 255, 255]));
    label(&mut img, GAP as f32, 6.0, 16.0, title, [0, 0, 0]);
    if tiles.is_empty() {
        label(
            &mut img,
            GAP as f32,
            (TITLE_H + 8) as f32,
            14.0,
            "(none)",
            [80, 80, 80],
        );
    }
    for (i, t) in tiles.iter().enumerate() {
        let (c, r) = (i as u32 % COLUMNS, i as u32 / COLUMNS);
        let x = GAP + c * (TILE_W + GAP);
        let y = TITLE_H + r * (tile_h + GAP);
        imageops::replace(&mut img, t, x as i64, y as i64);
    }
    save(path, img)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_tile_shows_both_eyes_around_their_boxes() {
        // a white square at x 100..120 in the left eye and 90..110 in the right (dx 10)
        let mut pair = StereoPair {
            left: RgbImage::new(200, 100),
            right: RgbImage::new(200, 100),
        };
        for y in 40..60 {
            for x in 100..120 {
                pair.left.put_pixel(x, y, Rgb([255, 255, 255]));
                pair.right.put_pixel(x - 10, y, Rgb([255, 255, 255]));
            }
        }
        let l = BBox::new(100.0, 40.0, 120.0, 60.0);
        let r = l.translate(-10.0, 0.0);
        let t = tile(&pair, &l, &r, &["car 0.91".into()], [255, 0, 0]);
        assert_eq!((t.width(), t.height()), (TILE_W, 2 * EYE_H + CAPTION_H));
        // the middle of each eye's crop is the white square, in both halves
        let mid_x = TILE_W / 2;
        assert_eq!(t.get_pixel(mid_x, EYE_H / 2).0, [255, 255, 255]);
        assert_eq!(t.get_pixel(mid_x, EYE_H + EYE_H / 2).0, [255, 255, 255]);
        // the crop's corner is the black background, not the square
        let tmp = tempfile::tempdir().unwrap();
        let p = tmp.path().join("g.png");
        draw(&p, "misses", &[t.clone(), t]).unwrap();
        let g = image::open(&p).unwrap().to_rgb8();
        assert_eq!(g.height(), TITLE_H + 2 * EYE_H + CAPTION_H + 2 * GAP);
        draw(&p, "none", &[]).unwrap();
    }
}
