//! After every augmentation the boxes, the disparity and the pixels still agree: the left-box
//! patch of the left eye matches the right eye at the annotated disparity better than at a
//! disparity 2 px off, and the disparity changes exactly as the transformation says.

use odisp_core::BBox;
use odisp_data::synth::{generate, SynthConfig};
use odisp_ssd::augment::*;
use rand::SeedableRng;

fn sample(i: usize) -> AugSample {
    let cfg = SynthConfig {
        eye_width: 320,
        eye_height: 160,
        supersample: 1,
        seed: 21,
        ..SynthConfig::default()
    };
    let s = generate(&cfg, i);
    let objects = s
        .annotation
        .objects
        .iter()
        .zip(&s.objects)
        // clean objects: fully visible, not cut by an edge, big enough to match
        .filter(|(a, o)| {
            a.right.is_some() && !a.truncated && o.visible_fraction > 0.97 && a.left.width() > 12.0
        })
        .map(|(a, _)| AugObject {
            class: 0,
            left: a.left,
            right: a.right,
            disparity: a.delta,
        })
        .collect();
    AugSample {
        pair: s.pair,
        objects,
    }
}

fn bilinear(img: &image::RgbImage, x: f32, y: f32) -> Option<[f32; 3]> {
    let (x, y) = (x - 0.5, y - 0.5);
    if x < 0.0 || y < 0.0 || x >= (img.width() - 1) as f32 || y >= (img.height() - 1) as f32 {
        return None;
    }
    let (x0, y0) = (x.floor() as u32, y.floor() as u32);
    let (fx, fy) = (x - x0 as f32, y - y0 as f32);
    let p = |a, b| img.get_pixel(a, b).0.map(|v| v as f32);
    let (a, b, c, d) = (p(x0, y0), p(x0 + 1, y0), p(x0, y0 + 1), p(x0 + 1, y0 + 1));
    Some([0, 1, 2].map(|k| {
        (a[k] * (1.0 - fx) + b[k] * fx) * (1.0 - fy) + (c[k] * (1.0 - fx) + d[k] * fx) * fy
    }))
}

/// Mean absolute difference between the left patch and the right eye shifted by (dx, dy).
fn match_error(s: &AugSample, l: &BBox, dx: f32, dy: f32) -> Option<f32> {
    let (x0, y0, x1, y1) = l.pixel_range(s.pair.width(), s.pair.height());
    let (mut sum, mut n) = (0.0, 0usize);
    for y in y0..y1 {
        for x in x0..x1 {
            let lp = s.pair.left.get_pixel(x, y).0;
            let rp = bilinear(&s.pair.right, x as f32 + 0.5 - dx, y as f32 + 0.5 - dy)?;
            sum += (0..3).map(|k| (lp[k] as f32 - rp[k]).abs()).sum::<f32>();
            n += 3;
        }
    }
    (n > 0).then(|| sum / n as f32)
}

/// Share of objects whose annotated disparity matches the pixels better than +-2 px.
fn consistent_share(s: &AugSample) -> (usize, usize) {
    let mut good = 0;
    let mut total = 0;
    for o in &s.objects {
        let Some((dx, dy)) = o.disparity else {
            continue;
        };
        let (Some(e), Some(a), Some(b)) = (
            match_error(s, &o.left, dx, dy),
            match_error(s, &o.left, dx + 2.0, dy),
            match_error(s, &o.left, dx - 2.0, dy),
        ) else {
            continue;
        };
        total += 1;
        good += (e < a && e < b) as usize;
    }
    (good, total)
}

fn check(samples: &[AugSample], what: &str) {
    let (mut g, mut t) = (0, 0);
    for s in samples {
        let (a, b) = consistent_share(s);
        g += a;
        t += b;
    }
    assert!(t >= 15, "{what}: only {t} objects could be checked");
    assert!(
        g as f32 >= 0.9 * t as f32,
        "{what}: {g} of {t} objects consistent with the pixels"
    );
}

fn samples() -> Vec<AugSample> {
    (0..12).map(sample).collect()
}

#[test]
fn originals_are_consistent() {
    check(&samples(), "original");
}

#[test]
fn stereo_flip_keeps_disparity_positive_and_consistent() {
    let mut v = samples();
    for s in &mut v {
        let before: Vec<f32> = s.objects.iter().map(|o| o.disparity.unwrap().0).collect();
        assert!(flip_stereo(s));
        for (o, b) in s.objects.iter().zip(before) {
            let dx = o.disparity.unwrap().0;
            assert!((dx - b).abs() < 1e-3, "flip changed dx {b} -> {dx}");
            assert!(dx > 0.0);
        }
    }
    check(&v, "flip");
}

#[test]
fn crop_and_expand_scale_disparity_with_width() {
    let mut v = samples();
    for (i, s) in v.iter_mut().enumerate() {
        let before: Vec<(BBox, f32)> = s
            .objects
            .iter()
            .map(|o| (o.left, o.disparity.unwrap().0))
            .collect();
        // crop half-way windows on even samples, expand on odd ones; output 240x120
        let win = if i % 2 == 0 {
            BBox::new(40.0, 20.0, 280.0, 140.0)
        } else {
            BBox::new(-80.0, -40.0, 400.0, 200.0)
        };
        crop_window(s, win, 240, 120);
        let sx = 240.0 / win.width();
        for o in &s.objects {
            let inside = before.iter().find(|(l, _)| {
                (l.translate(-win.x0, -win.y0).scale(sx, sx).x0 - o.left.x0).abs() < 1e-3
            });
            if let (Some((l, d)), Some((dx, _))) = (inside, o.disparity) {
                let cut = l.x0 < win.x0 || l.x1 > win.x1 || l.x0 - d < win.x0;
                if !cut {
                    assert!((dx - d * sx).abs() < 0.05, "dx {dx} vs {d} * {sx}");
                }
            }
        }
    }
    check(&v, "crop/expand");
}

#[test]
fn vertical_offset_moves_dy() {
    let mut v = samples();
    for s in &mut v {
        vertical_offset(s, 2);
        for o in &s.objects {
            assert!((o.disparity.unwrap().1 + 2.0).abs() < 1e-3);
        }
    }
    // the pixel check uses dy too
    check(&v, "vertical offset");
}

#[test]
fn disparity_shift_adds_to_dx() {
    let mut v = samples();
    let before: Vec<Vec<Option<(f32, f32)>>> = v
        .iter()
        .map(|s| s.objects.iter().map(|o| o.disparity).collect())
        .collect();
    for s in &mut v {
        disparity_shift(s, 5);
    }
    let mut moved = 0;
    for (s, b) in v.iter().zip(&before) {
        for (o, d) in s.objects.iter().zip(b) {
            // objects clear of the eyes' edges move by exactly the shift
            if let (Some(r), Some((dx, _)), Some((dx0, _))) = (o.right, o.disparity, d) {
                if r.x0 > 1.0 && o.left.x0 > 1.0 && o.left.x1 < s.pair.width() as f32 - 1.0 {
                    assert!((dx - dx0 - 5.0).abs() < 1e-3, "dx {dx} vs {dx0} + 5");
                    moved += 1;
                }
            }
        }
    }
    assert!(moved > 0);
    // and the pixels agree with the new disparities
    check(&v, "disparity shift");
}

#[test]
fn object_shift_changes_one_disparity() {
    let (mut accepted, mut refused) = (0, 0);
    let mut shifted = Vec::new();
    for s0 in samples() {
        for i in 0..s0.objects.len() {
            for k in [6, -3] {
                let mut s = s0.clone();
                if !object_shift(&mut s, i, k) {
                    assert_eq!(s.objects, s0.objects);
                    assert_eq!(s.pair.right, s0.pair.right);
                    refused += 1;
                    continue;
                }
                accepted += 1;
                for (j, (o, o0)) in s.objects.iter().zip(&s0.objects).enumerate() {
                    let (dx, dx0) = (o.disparity.unwrap().0, o0.disparity.unwrap().0);
                    if j == i {
                        assert!((dx - dx0 - k as f32).abs() < 1e-3, "dx {dx} vs {dx0} + {k}");
                    } else {
                        assert_eq!(o, o0);
                    }
                }
                shifted.push(s);
            }
        }
    }
    // the moved objects (and every other) still match at their labels
    check(&shifted, "object shift");
    assert!(
        accepted > 5 && refused > 0,
        "{accepted} accepted, {refused} refused"
    );
}

#[test]
fn object_shift_mirrors_the_background_into_the_hole() {
    use image::{Rgb, RgbImage};
    let left = RgbImage::from_pixel(40, 10, Rgb([0, 0, 0]));
    let mut right = RgbImage::new(40, 10);
    for (x, _, p) in right.enumerate_pixels_mut() {
        *p = Rgb([x as u8, 0, 0]);
    }
    for y in 2..6 {
        for x in 20..26 {
            right.put_pixel(x, y, Rgb([200, x as u8, 0]));
        }
    }
    let obj = |l: BBox, r: BBox| AugObject {
        class: 0,
        left: l,
        right: Some(r),
        disparity: None,
    };
    let mut s = AugSample {
        pair: odisp_core::stereo::StereoPair::new(left, right).unwrap(),
        objects: vec![obj(
            BBox::new(24.0, 2.0, 30.0, 6.0),
            BBox::new(20.0, 2.0, 26.0, 6.0),
        )],
    };
    recompute_disparity(&mut s);
    assert!(object_shift(&mut s, 0, 4));
    assert_eq!(s.objects[0].right, Some(BBox::new(16.0, 2.0, 22.0, 6.0)));
    assert!((s.objects[0].disparity.unwrap().0 - 8.0).abs() < 1e-4);
    for x in 16..22 {
        assert_eq!(s.pair.right.get_pixel(x, 3).0, [200, x as u8 + 4, 0]);
    }
    // hole [22, 26): the background right of x = 26 mirrored: 22 <- 29, ..., 25 <- 26
    for x in 22..26u32 {
        assert_eq!(s.pair.right.get_pixel(x, 3).0, [(51 - x) as u8, 0, 0]);
    }
    // rows outside the box untouched
    assert_eq!(s.pair.right.get_pixel(17, 7).0, [17, 0, 0]);
    // a second object inside the swept span refuses the shift and changes nothing
    s.objects.push(obj(
        BBox::new(16.0, 4.0, 19.0, 8.0),
        BBox::new(13.0, 4.0, 16.5, 8.0),
    ));
    let before = s.clone();
    assert!(!object_shift(&mut s, 0, 2));
    assert_eq!(s.pair.right, before.pair.right);
    assert_eq!(s.objects, before.objects);
    // leaving the image is refused too
    assert!(!object_shift(&mut s, 1, 20));
}

#[test]
fn random_pipeline_keeps_labels_true() {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
    let mut cfg = AugmentConfig::training(320, 160);
    cfg.max_disparity_shift = 12;
    cfg.disparity_shift_probability = 0.5;
    cfg.max_object_shift = 10;
    cfg.object_shift_probability = 0.5;
    cfg.photometric = Some(PhotometricConfig {
        eye_noise_sigma: 1.0,
        ..PhotometricConfig::default()
    });
    let mut v = samples();
    for s in &mut v {
        augment(s, &cfg, &mut rng);
        assert_eq!((s.pair.width(), s.pair.height()), (320, 160));
        for o in &s.objects {
            assert!(o.left.is_valid() && o.left.is_inside(320.0, 160.0, 1e-3));
        }
    }
    check(&v, "random pipeline");
}
