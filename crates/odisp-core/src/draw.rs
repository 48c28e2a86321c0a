//! Pictures of detections like the paper's Figure 6: the stacked pair with each detection's left
//! box labelled with class and confidence on the left eye, its right box labelled with dx, dy (and
//! distance) on the right eye, pairs in a shared colour; ground-truth boxes, when given, as thin
//! white outlines ([`draw_detections`]); tracked objects with their id, distance, closing speed
//! and time to collision ([`draw_tracks`]). Text is drawn with the bundled DejaVu Sans Mono Bold (assets/fonts, Bitstream
//! Vera licence).

use ab_glyph::{point, Font, FontRef, PxScale, ScaleFont};
use image::RgbImage;

use crate::detection::Detection;
use crate::geometry::BBox;
use crate::metrics::GtObject;
use crate::stereo::StereoPair;
use crate::tracks::TrackedObject;

/// The bundled DejaVu Sans Mono Bold (Bitstream Vera licence, `assets/fonts/DejaVu-LICENSE.txt`),
/// also the font of the charts of `odisp-plot`.
pub static FONT: &[u8] = include_bytes!("../assets/fonts/DejaVuSansMono-Bold.ttf");

const PALETTE: [[u8; 3]; 8] = [
    [255, 64, 64],
    [64, 200, 64],
    [64, 128, 255],
    [255, 200, 0],
    [255, 64, 255],
    [0, 220, 220],
    [255, 140, 0],
    [160, 100, 255],
];

/// Blend `c` into the pixel at (x, y) with coverage `a` (0..1); outside the image is ignored.
fn blend(img: &mut RgbImage, x: i64, y: i64, c: [u8; 3], a: f32) {
    if x < 0 || y < 0 || x >= img.width() as i64 || y >= img.height() as i64 {
        return;
    }
    let p = img.get_pixel_mut(x as u32, y as u32);
    for k in 0..3 {
        p[k] = (p[k] as f32 * (1.0 - a) + c[k] as f32 * a).round() as u8;
    }
}

/// Draw `text` with its top-left corner at (x, y), `size` px high, on a dark backing box.
pub fn text(img: &mut RgbImage, x: f32, y: f32, size: f32, text: &str, c: [u8; 3]) {
    draw_text(img, x, y, size, text, c, true)
}

/// Draw `text` with its top-left corner at (x, y), `size` px high, straight onto the image.
pub fn label(img: &mut RgbImage, x: f32, y: f32, size: f32, text: &str, c: [u8; 3]) {
    draw_text(img, x, y, size, text, c, false)
}

fn draw_text(img: &mut RgbImage, x: f32, y: f32, size: f32, text: &str, c: [u8; 3], backing: bool) {
    let font = FontRef::try_from_slice(FONT).expect("bundled font parses");
    let scale = PxScale::from(size);
    let sf = font.as_scaled(scale);
    let width: f32 = text.chars().map(|ch| sf.h_advance(font.glyph_id(ch))).sum();
    let (bx0, by0) = (x.floor() as i64 - 1, y.floor() as i64);
    if backing {
        for yy in by0..by0 + size.ceil() as i64 + 1 {
            for xx in bx0..bx0 + width.ceil() as i64 + 2 {
                blend(img, xx, yy, [0, 0, 0], 0.6);
            }
        }
    }
    let mut pen = x;
    for ch in text.chars() {
        let id = font.glyph_id(ch);
        let g = id.with_scale_and_position(scale, point(pen, y + sf.ascent()));
        pen += sf.h_advance(id);
        if let Some(og) = font.outline_glyph(g) {
            let b = og.px_bounds();
            og.draw(|gx, gy, cov| {
                blend(
                    img,
                    b.min.x as i64 + gx as i64,
                    b.min.y as i64 + gy as i64,
                    c,
                    cov,
                );
            });
        }
    }
}

/// A rectangle outline of `t` pixels; `y_off` shifts it (the right eye sits below the left).
pub fn rect(img: &mut RgbImage, b: &BBox, y_off: f32, t: i64, c: [u8; 3]) {
    let (x0, y0) = (b.x0.round() as i64, (b.y0 + y_off).round() as i64);
    let (x1, y1) = (b.x1.round() as i64 - 1, (b.y1 + y_off).round() as i64 - 1);
    for k in 0..t {
        for x in x0..=x1 {
            blend(img, x, y0 + k, c, 1.0);
            blend(img, x, y1 - k, c, 1.0);
        }
        for y in y0..=y1 {
            blend(img, x0 + k, y, c, 1.0);
            blend(img, x1 - k, y, c, 1.0);
        }
    }
}

/// `v`, with values that would print as "-0.0" at this precision made plain zero.
pub fn tidy(v: f32, half_unit: f32) -> f32 {
    if v.abs() < half_unit {
        0.0
    } else {
        v
    }
}

/// The stacked pair with detections (and ground truth) drawn on it.
pub fn draw_detections(pair: &StereoPair, dets: &[Detection], gt: Option<&[GtObject]>) -> RgbImage {
    let mut img = pair.stacked();
    let h = pair.height() as f32;
    let size = (pair.width() as f32 / 50.0).clamp(10.0, 18.0);
    let t = if pair.width() >= 600 { 2 } else { 1 };
    if let Some(gt) = gt {
        for g in gt {
            rect(&mut img, &g.left, 0.0, 1, [255, 255, 255]);
            if let Some(r) = &g.right {
                rect(&mut img, r, h, 1, [255, 255, 255]);
            }
        }
    }
    for (i, d) in dets.iter().enumerate() {
        let c = PALETTE[i % PALETTE.len()];
        rect(&mut img, &d.left, 0.0, t, c);
        rect(&mut img, &d.right, h, t, c);
        let above = |b: &BBox, off: f32| {
            let y = b.y0 + off - size - 1.0;
            if y < off {
                b.y1 + off + 1.0
            } else {
                y
            }
        };
        text(
            &mut img,
            d.left.x0,
            above(&d.left, 0.0),
            size,
            &format!("{} {:.2}", d.class, d.score),
            c,
        );
        let mut label = format!("dx {:.1} dy {:.1}", tidy(d.dx, 0.05), tidy(d.dy, 0.05));
        if let Some(z) = d.distance_m {
            label.push_str(&format!(" {z:.1}m"));
        }
        text(&mut img, d.right.x0, above(&d.right, h), size, &label, c);
    }
    // the seam between the eyes
    for x in 0..img.width() {
        blend(&mut img, x as i64, h as i64, [255, 255, 255], 0.8);
    }
    img
}

/// The stacked pair with tracked objects: each track in its own colour (by id), its left box
/// labelled `#id class`, then distance, closing speed and time to collision when known; its
/// right box labelled with dx. `caption` is written in the top-left corner (frame and time).
pub fn draw_tracks(pair: &StereoPair, objects: &[TrackedObject], caption: &str) -> RgbImage {
    let mut img = pair.stacked();
    let h = pair.height() as f32;
    let size = (pair.width() as f32 / 50.0).clamp(10.0, 18.0);
    let t = if pair.width() >= 600 { 2 } else { 1 };
    for o in objects {
        let c = PALETTE[(o.track as usize) % PALETTE.len()];
        rect(&mut img, &o.left, 0.0, t, c);
        rect(&mut img, &o.right, h, t, c);
        let mut motion = Vec::new();
        if let Some(z) = o.distance_m {
            motion.push(format!("{z:.1}m"));
        }
        if let Some(v) = o.closing_speed_mps {
            motion.push(format!("{:+.1}m/s", tidy(v, 0.05)));
        }
        if let Some(ttc) = o.ttc_s {
            motion.push(format!("TTC {ttc:.1}s"));
        }
        let lines = 1 + usize::from(!motion.is_empty());
        let block = lines as f32 * (size + 1.0);
        let y = if o.left.y0 - block < 0.0 {
            o.left.y1 + 1.0
        } else {
            o.left.y0 - block
        };
        text(
            &mut img,
            o.left.x0,
            y,
            size,
            &format!("#{} {}", o.track, o.class),
            c,
        );
        if !motion.is_empty() {
            text(
                &mut img,
                o.left.x0,
                y + size + 1.0,
                size,
                &motion.join(" "),
                c,
            );
        }
        let yr = if o.right.y0 + h - size - 1.0 < h {
            o.right.y1 + h + 1.0
        } else {
            o.right.y0 + h - size - 1.0
        };
        text(
            &mut img,
            o.right.x0,
            yr,
            size,
            &format!("dx {:.1}", tidy(o.dx, 0.05)),
            c,
        );
    }
    if !caption.is_empty() {
        text(&mut img, 2.0, 2.0, size, caption, [255, 255, 255]);
    }
    for x in 0..img.width() {
        blend(&mut img, x as i64, h as i64, [255, 255, 255], 0.8);
    }
    img
}

#[cfg(test)]
mod tests {
    use super::*;
    use image::Rgb;

    #[test]
    fn tracks_are_drawn_in_their_id_colour_with_their_motion() {
        let pair = StereoPair::new(
            RgbImage::from_pixel(200, 100, Rgb([0, 0, 0])),
            RgbImage::from_pixel(200, 100, Rgb([0, 0, 0])),
        )
        .unwrap();
        let o = TrackedObject {
            track: 3,
            class: "car".into(),
            score: 0.9,
            left: BBox::new(60.0, 50.0, 100.0, 80.0),
            right: BBox::new(50.0, 50.0, 90.0, 80.0),
            dx: 10.0,
            dx_sd: None,
            dy: 0.0,
            distance_m: Some(12.0),
            distance_sd_m: None,
            closing_speed_mps: Some(3.0),
            closing_speed_sd_mps: None,
            ttc_s: Some(4.0),
            ttc_sd_s: None,
            difficult: false,
        };
        let img = draw_tracks(&pair, &[o], "frame 7");
        assert_eq!(img.get_pixel(60, 65).0, PALETTE[3]);
        assert_eq!(img.get_pixel(50, 165).0, PALETTE[3]);
        // two label lines above the left box (rows 50 - 2 * 11 .. 50), the caption at the top
        let lit = |y0: u32, y1: u32| {
            (0..200)
                .flat_map(|x| (y0..y1).map(move |y| (x, y)))
                .filter(|&(x, y)| img.get_pixel(x, y).0.iter().any(|&v| v > 128))
                .count()
        };
        assert!(lit(28, 38) > 20 && lit(39, 50) > 20, "label lines");
        assert!(lit(2, 13) > 20, "caption");
    }

    #[test]
    fn boxes_and_labels_land_on_the_right_eye() {
        let pair = StereoPair::new(
            RgbImage::from_pixel(200, 100, Rgb([0, 0, 0])),
            RgbImage::from_pixel(200, 100, Rgb([0, 0, 0])),
        )
        .unwrap();
        let d = Detection {
            class: "car".into(),
            score: 0.9,
            left: BBox::new(60.0, 40.0, 100.0, 70.0),
            right: BBox::new(50.0, 40.0, 90.0, 70.0),
            dx: 10.0,
            dy: 0.0,
            dx_net: None,
            dy_net: None,
            distance_m: Some(12.0),
        };
        let img = draw_detections(&pair, &[d], None);
        assert_eq!(img.dimensions(), (200, 200));
        // left box outline in colour 0 at the left eye, right box at y + 100
        assert_eq!(img.get_pixel(60, 55).0, PALETTE[0]);
        assert_eq!(img.get_pixel(50, 155).0, PALETTE[0]);
        // inside the boxes stays black
        assert_eq!(img.get_pixel(80, 55).0, [0, 0, 0]);
        // some label text pixels in the palette colour above the right box
        let lit = (50..150)
            .flat_map(|x| (120..140).map(move |y| (x, y)))
            .filter(|&(x, y)| img.get_pixel(x, y).0[0] > 128)
            .count();
        assert!(lit > 20, "{lit} text pixels");
    }
}
