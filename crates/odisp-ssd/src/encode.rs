//! Regression targets: SSD's centre/size encoding with variances 0.1 / 0.2, plus the disparity.
//!
//! For a prior `(pcx, pcy, pw, ph)` and a ground truth left box `(cx, cy, w, h)` with disparity
//! `(dx, dy)`, all in left-eye pixels:
//!
//! ```text
//! t_cx = (cx - pcx) / (0.1 * pw)       t_cy = (cy - pcy) / (0.1 * ph)
//! t_w  = ln(w / pw) / 0.2              t_h  = ln(h / ph) / 0.2
//! t_dx = dx / (0.2 * pw)               t_dy = dy / (0.1 * ph)
//! ```
//!
//! Disparity is relative to the prior's width because, for one kind of object, disparity grows
//! with apparent size (both are proportional to 1 / depth): `dx / w` stays in about 0.05..0.8 for
//! street objects, so `t_dx` is of order 1 like the other targets.
//!
//! That also means a pixel of dx error costs a large prior little: at `pw` = 140 px a 5 px error
//! is `t` 0.18 and a smooth-L1 loss of 0.016. With `dx_unit > 0` the dx target is in fixed pixels
//! instead, `t_dx = dx / dx_unit`, so every object pays the same for the same pixel error
//! (`dx_unit = 0`, the default and what older model files mean, keeps the prior-width encoding).

use crate::priors::Prior;
use odisp_core::BBox;
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Variances {
    pub center: f32,
    pub size: f32,
    pub dx: f32,
    pub dy: f32,
    /// When above 0, `t_dx = dx / dx_unit` (network-input pixels) instead of `dx / (dx * pw)`.
    #[serde(default)]
    pub dx_unit: f32,
}

impl Default for Variances {
    fn default() -> Self {
        Variances {
            center: 0.1,
            size: 0.2,
            dx: 0.2,
            dy: 0.1,
            dx_unit: 0.0,
        }
    }
}

/// Encode a left box and disparity against a prior.
pub fn encode(p: &Prior, b: &BBox, dx: f32, dy: f32, v: &Variances) -> [f32; 6] {
    [
        (b.cx() - p.cx) / (v.center * p.w),
        (b.cy() - p.cy) / (v.center * p.h),
        (b.width() / p.w).ln() / v.size,
        (b.height() / p.h).ln() / v.size,
        dx / dx_scale(p, v),
        dy / (v.dy * p.h),
    ]
}

/// Pixels of dx per unit of `t_dx` for prior `p`.
pub fn dx_scale(p: &Prior, v: &Variances) -> f32 {
    if v.dx_unit > 0.0 {
        v.dx_unit
    } else {
        v.dx * p.w
    }
}

/// Decode regression outputs against a prior: the left box and `(dx, dy)`.
pub fn decode(p: &Prior, t: &[f32; 6], v: &Variances) -> (BBox, f32, f32) {
    let cx = p.cx + t[0] * v.center * p.w;
    let cy = p.cy + t[1] * v.center * p.h;
    // clamp the exponent so an untrained network cannot produce infinite boxes
    let w = p.w * (t[2] * v.size).clamp(-10.0, 10.0).exp();
    let h = p.h * (t[3] * v.size).clamp(-10.0, 10.0).exp();
    (
        BBox::from_center(cx, cy, w, h),
        t[4] * dx_scale(p, v),
        t[5] * v.dy * p.h,
    )
}

/// IoU of two boxes encoded against the same prior (a prediction and its target), computed from
/// the encodings alone: in units of the prior's width and height both boxes keep their IoU (a
/// per-axis scale changes every area by the same factor), so the prior itself is not needed.
pub fn encoded_iou(a: &[f32; 6], b: &[f32; 6], v: &Variances) -> f32 {
    let unit = Prior {
        cx: 0.0,
        cy: 0.0,
        w: 1.0,
        h: 1.0,
    };
    let (ba, _, _) = decode(&unit, a, v);
    let (bb, _, _) = decode(&unit, b, v);
    ba.iou(&bb)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A 20 x 10 prior centred at (100, 50).
    fn prior_20x10() -> Prior {
        Prior {
            cx: 100.0,
            cy: 50.0,
            w: 20.0,
            h: 10.0,
        }
    }

    #[test]
    fn round_trip() {
        let v = Variances::default();
        let p = prior_20x10();
        for (b, dx, dy) in [
            (BBox::new(80.0, 40.0, 130.0, 70.0), 12.5, -1.0),
            (BBox::new(99.0, 49.0, 101.0, 51.0), 0.3, 0.0),
            (BBox::new(0.0, 0.0, 300.0, 160.0), 59.0, 2.0),
        ] {
            let t = encode(&p, &b, dx, dy, &v);
            let (b2, dx2, dy2) = decode(&p, &t, &v);
            for (a, c) in [
                (b.x0, b2.x0),
                (b.y0, b2.y0),
                (b.x1, b2.x1),
                (b.y1, b2.y1),
                (dx, dx2),
                (dy, dy2),
            ] {
                assert!((a - c).abs() < 1e-3, "{a} vs {c}");
            }
        }
        // a box equal to the prior with zero disparity encodes to zeros
        let t = encode(&p, &p.to_box(), 0.0, 0.0, &v);
        assert!(t.iter().all(|x| x.abs() < 1e-6));
        // hand-worked: centre 10 px right of a 20 px prior -> 10 / (0.1 * 20) = 5; dx 8 -> 8 / (0.2 * 20) = 2
        let t = encode(
            &p,
            &BBox::from_center(110.0, 50.0, 20.0, 10.0),
            8.0,
            0.0,
            &v,
        );
        assert!((t[0] - 5.0).abs() < 1e-5 && (t[4] - 2.0).abs() < 1e-5);
    }

    #[test]
    fn fixed_pixel_dx_unit_round_trips_and_ignores_the_prior_size() {
        let v = Variances {
            dx_unit: 2.0,
            ..Variances::default()
        };
        for w in [16.0, 140.0] {
            let p = Prior {
                cx: 100.0,
                cy: 50.0,
                w,
                h: w,
            };
            let b = BBox::from_center(103.0, 52.0, 30.0, 20.0);
            let t = encode(&p, &b, 9.0, 1.0, &v);
            assert!((t[4] - 4.5).abs() < 1e-6, "{t:?}");
            let (_, dx, dy) = decode(&p, &t, &v);
            assert!((dx - 9.0).abs() < 1e-4 && (dy - 1.0).abs() < 1e-4);
        }
        // model files written before the field existed mean the prior-width encoding
        let old: Variances =
            serde_json::from_str(r#"{"center":0.1,"size":0.2,"dx":0.2,"dy":0.1}"#).unwrap();
        assert_eq!(old, Variances::default());
    }

    #[test]
    fn encoded_iou_equals_the_iou_of_the_decoded_boxes() {
        let v = Variances::default();
        let p = prior_20x10();
        let truth = BBox::new(90.0, 44.0, 112.0, 58.0);
        for pred in [
            BBox::new(90.0, 44.0, 112.0, 58.0),
            BBox::new(92.0, 45.0, 113.0, 57.0),
            BBox::new(80.0, 40.0, 100.0, 50.0),
            BBox::new(200.0, 40.0, 220.0, 50.0),
        ] {
            let ta = encode(&p, &pred, 3.0, 0.0, &v);
            let tb = encode(&p, &truth, 5.0, 0.0, &v);
            let want = pred.iou(&truth);
            let got = encoded_iou(&ta, &tb, &v);
            assert!((got - want).abs() < 1e-4, "{got} vs {want}");
        }
        // hand-worked: the same box shifted by half its width overlaps by 1/3
        let a = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0];
        let b = [5.0, 0.0, 0.0, 0.0, 0.0, 0.0]; // 5 * 0.1 = half a prior width
        assert!((encoded_iou(&a, &b, &v) - 1.0 / 3.0).abs() < 1e-5);
    }
}
