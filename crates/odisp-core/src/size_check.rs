//! The size check: a detection's height in metres, from its box and its disparity, must be one a
//! real object of its class can have.
//!
//! An object `h` pixels tall at disparity `dx` pixels, seen by a rig of baseline `B` metres, is
//! `H = h * B / dx` metres tall (the focal length cancels: `Z = f * B / dx` and `H = h * Z / f`).
//! So once the baseline is known, every detection says how big it is (in an image of square
//! pixels: one resized to another aspect ratio scales `h` and `dx` differently). A box taken for a car that
//! would be 7 cm tall (a wall socket), or a "truck" 80 cm tall (an armchair), is not that object;
//! nor is a box whose refined disparity latched onto a wrong match three times the true one (it
//! would report the object three times nearer than it is).
//!
//! The check compares `H` with the class's typical height ([`typical_height_m`]): a detection is
//! too small when even at `dx - tolerance` it stays under `min_fraction` of it, and too large when
//! even at `dx + tolerance` it exceeds `max_fraction` of it, with `tolerance = dx_tolerance_px +
//! dx_tolerance_rel * dx` (the refined disparity's error). Visible boxes are often shorter than the
//! object (partly hidden behind a nearer one), so the lower bound is lenient; a box touching the top
//! or the bottom edge of the image is cut there and is never too small. Classes without a typical
//! height are not checked.
//!
//! What happens to an implausible detection ([`SizeCheck::apply`]): where refinement is on, its
//! disparity is searched once more around the one at which it would have its typical height, and
//! kept with that match if the match correlates at least `min_correlation` and makes it plausible;
//! otherwise it is removed.
//!
//! The bounds are physical, not fitted: half and 1.6 times the typical height of the class. They
//! were set before any measurement, after seeing real indoor pairs where such boxes appeared (see
//! `docs/TRANSFER.md`), so those pairs' counts under the check are not an independent figure.

use crate::detection::Detection;
use crate::disparity::right_box_from_disparity;
use crate::refine::{refine_disparity, RefineConfig, RgbLuma};
use crate::stereo::StereoPair;
use serde::{Deserialize, Serialize};

/// Typical heights in metres of the classes odisp's models know (and of common others a user may
/// label, KITTI's among them): a car 1.5 m, a van 2.0 m, a truck or bus 3.0 m, a person walking or
/// cycling 1.7 m, a person sitting 1.3 m. `None` for any other class (not checked). Names are
/// compared without regard to case.
pub fn typical_height_m(class: &str) -> Option<f32> {
    match class.to_ascii_lowercase().as_str() {
        "car" => Some(1.5),
        "van" => Some(2.0),
        "truck" | "bus" => Some(3.0),
        "pedestrian" | "person" | "cyclist" => Some(1.7),
        "person_sitting" => Some(1.3),
        _ => None,
    }
}

/// What the check says of one detection.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Size {
    Plausible,
    /// Smaller than any object of its class, even with its disparity's error allowed for.
    TooSmall,
    /// Larger than any object of its class, likewise.
    TooLarge,
    /// No typical height for its class, or no positive disparity to measure it by.
    Unchecked,
}

/// The check's bounds (see the module documentation).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct SizeCheck {
    /// Too small: under this fraction of the class's typical height.
    pub min_fraction: f32,
    /// Too large: over this fraction of it.
    pub max_fraction: f32,
    /// The disparity's error allowed for: this many pixels ...
    pub dx_tolerance_px: f32,
    /// ... plus this fraction of the disparity.
    pub dx_tolerance_rel: f32,
    /// A box within this many pixels of the top or bottom edge is cut there: never too small.
    pub edge_px: f32,
    /// A new match for an implausible detection is taken only if it correlates at least this well.
    pub min_correlation: f32,
    /// Detections scoring below this are not checked (as the refinement's `min_score`: `odisp
    /// eval` keeps low-scoring ones unrefined for AP).
    pub min_score: f32,
}

impl Default for SizeCheck {
    fn default() -> Self {
        SizeCheck {
            min_fraction: 0.5,
            max_fraction: 1.6,
            dx_tolerance_px: 1.0,
            dx_tolerance_rel: 0.1,
            edge_px: 2.0,
            min_correlation: 0.5,
            min_score: 0.0,
        }
    }
}

/// What [`SizeCheck::apply`] did to a pair's detections.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SizeOutcome {
    /// Implausible detections given a new disparity that made them plausible.
    pub rematched: usize,
    /// Implausible detections removed.
    pub removed: usize,
}

impl SizeCheck {
    /// Judge `det` (boxes and `dx` in pixels of an image `eye_height` rows tall) for a rig of
    /// baseline `baseline_m` metres.
    pub fn judge(&self, det: &Detection, baseline_m: f32, eye_height: f32) -> Size {
        let Some(typical) = typical_height_m(&det.class) else {
            return Size::Unchecked;
        };
        let (h, dx) = (det.left.height(), det.dx);
        if !(dx.is_finite() && dx > 0.0 && h > 0.0 && baseline_m > 0.0) {
            return Size::Unchecked;
        }
        let tol = self.dx_tolerance_px + self.dx_tolerance_rel * dx;
        // tallest it can be (disparity at its smallest) and shortest (at its largest)
        let tallest = if dx > tol {
            h * baseline_m / (dx - tol)
        } else {
            f32::INFINITY
        };
        let shortest = h * baseline_m / (dx + tol);
        let cut = det.left.y0 <= self.edge_px || det.left.y1 >= eye_height - self.edge_px;
        if shortest > self.max_fraction * typical {
            Size::TooLarge
        } else if !cut && tallest < self.min_fraction * typical {
            Size::TooSmall
        } else {
            Size::Plausible
        }
    }

    /// Check every detection of `pair` scoring at least `min_score`: an implausible one is, with
    /// `refine` given, matched once more from the disparity at which it would have its class's
    /// typical height and kept if that match correlates at least `min_correlation` and makes it
    /// plausible (dx, dy and the right box replaced; `dx_net`, `dy_net` as they were); every other
    /// implausible one is removed.
    pub fn apply(
        &self,
        pair: &StereoPair,
        dets: &mut Vec<Detection>,
        baseline_m: f32,
        refine: Option<&RefineConfig>,
    ) -> SizeOutcome {
        let eye_h = pair.height() as f32;
        let judge = |d: &Detection| {
            if d.score < self.min_score {
                Size::Unchecked
            } else {
                self.judge(d, baseline_m, eye_h)
            }
        };
        let bad: Vec<usize> = (0..dets.len())
            .filter(|&i| matches!(judge(&dets[i]), Size::TooSmall | Size::TooLarge))
            .collect();
        let mut out = SizeOutcome::default();
        if bad.is_empty() {
            return out;
        }
        let mut keep = vec![true; dets.len()];
        if let Some(cfg) = refine {
            // every implausible detection is matched, whatever the refinement's own `min_score`
            // (which only `refine_detections` applies)
            let (left, right) = (RgbLuma::new(&pair.left), RgbLuma::new(&pair.right));
            for &i in &bad {
                let d = &dets[i];
                let typical = typical_height_m(&d.class).expect("checked classes have one");
                let seed = d.left.height() * baseline_m / typical;
                let m = refine_disparity(&left, &right, &d.left, seed, d.dy, cfg)
                    .filter(|m| m.correlation >= self.min_correlation);
                let mut moved = d.clone();
                let Some(m) = m else {
                    keep[i] = false;
                    continue;
                };
                moved.dx = m.dx;
                moved.dy = m.dy;
                if judge(&moved) == Size::Plausible {
                    let (w, h) = (pair.width() as f32, pair.height() as f32);
                    let rb = right_box_from_disparity(&moved.left, m.dx, m.dy).clip(w, h);
                    if rb.is_valid() {
                        moved.right = rb;
                    }
                    dets[i] = moved;
                    out.rematched += 1;
                } else {
                    keep[i] = false;
                }
            }
        } else {
            for &i in &bad {
                keep[i] = false;
            }
        }
        let mut k = keep.iter();
        dets.retain(|_| *k.next().expect("one flag per detection"));
        out.removed = bad.len() - out.rematched;
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::BBox;
    use image::{Rgb, RgbImage};

    fn det(class: &str, y0: f32, h: f32, dx: f32) -> Detection {
        Detection::from_disparity(class, 0.9, BBox::new(100.0, y0, 160.0, y0 + h), dx, 0.0)
    }

    /// The default check's verdict on a box 60 px wide from row `y0`, `h` px tall at disparity
    /// `dx`, baseline 0.5 m, in an image 320 rows tall.
    fn size(class: &str, y0: f32, h: f32, dx: f32) -> Size {
        SizeCheck::default().judge(&det(class, y0, h, dx), 0.5, 320.0)
    }

    #[test]
    fn height_in_metres_decides() {
        use Size::*;
        // (class, top row, height, dx, verdict); baseline 0.5 m, so a car 60 px tall at dx 20 is
        // 1.5 m tall
        let cases = [
            ("car", 50.0, 60.0, 20.0, Plausible),
            // at dx 80 it would be 0.375 m; even at dx 71 (80 - 9 px) 0.42 m
            ("car", 50.0, 60.0, 80.0, TooSmall),
            // at dx 5 it would be 6 m; at 6.5 (5 + 1.5 px) still 4.6 m > 2.4 m
            ("car", 50.0, 60.0, 5.0, TooLarge),
            // the tolerance: at dx 50 the car is 0.6 m, at dx 44 (50 - 6) 0.68 m, under 0.75
            ("car", 50.0, 60.0, 50.0, TooSmall),
            // at dx 40 it is 0.75 m, and 0.86 m at dx 35: a car half hidden
            ("car", 50.0, 60.0, 40.0, Plausible),
            // a truck must be taller than a car
            ("truck", 50.0, 60.0, 20.0, Plausible),
            ("truck", 50.0, 60.0, 40.0, TooSmall),
            // cut by the top or the bottom edge: only part of the object is seen ...
            ("car", 0.0, 60.0, 80.0, Plausible),
            ("car", 260.0, 60.0, 80.0, Plausible),
            // ... but a cut box can still be too large
            ("car", 0.0, 60.0, 5.0, TooLarge),
            // classes without a typical height, and no disparity to measure by
            ("dog", 50.0, 60.0, 80.0, Unchecked),
            ("Car", 50.0, 60.0, 80.0, TooSmall),
            ("car", 50.0, 60.0, 0.0, Unchecked),
            ("car", 50.0, 60.0, f32::NAN, Unchecked),
            // tiny disparities: the object may be arbitrarily far, never too small
            ("car", 50.0, 4.0, 0.8, Plausible),
        ];
        for (class, y0, h, dx, want) in cases {
            let got = size(class, y0, h, dx);
            assert_eq!(got, want, "{class} from row {y0}, {h} px tall at dx {dx}");
        }
    }

    /// A 320x160 pair: a textured object (x 100..160, y 50..110 in the left eye) at disparity
    /// `d`, over a flat grey background.
    fn pair(d: u32) -> StereoPair {
        let tex = |x: u32, y: u32| {
            let mut s = x.wrapping_mul(2_654_435_761) ^ (y / 3).wrapping_mul(40_503);
            s ^= s >> 13;
            (s.wrapping_mul(1_274_126_177) >> 24) as u8
        };
        let obj = |x: u32, y: u32| (100..160).contains(&x) && (50..110).contains(&y);
        let left = RgbImage::from_fn(320, 160, |x, y| {
            let v = if obj(x, y) { tex(x, y) } else { 128 };
            Rgb([v, v, v])
        });
        let right = RgbImage::from_fn(320, 160, |x, y| {
            let v = if obj(x + d, y) { tex(x + d, y) } else { 128 };
            Rgb([v, v, v])
        });
        StereoPair::new(left, right).unwrap()
    }

    /// `dets` through the default check on `pair(20)` at baseline 0.5 m: what is left, and the
    /// counts (rematched, removed).
    fn checked(
        dets: Vec<Detection>,
        refine: Option<&RefineConfig>,
    ) -> (Vec<Detection>, [usize; 2]) {
        let mut dets = dets;
        let o = SizeCheck::default().apply(&pair(20), &mut dets, 0.5, refine);
        (dets, [o.rematched, o.removed])
    }

    #[test]
    fn an_implausible_disparity_is_matched_again_or_removed() {
        let cfg = RefineConfig::default();
        let near = |d: &Detection| (d.dx - 20.0).abs() < 0.3;
        // the true disparity 20 makes the 60 px car 1.5 m tall at baseline 0.5 m; given 80
        let (dets, n) = checked(
            vec![
                det("car", 50.0, 60.0, 80.0),
                det("car", 50.0, 60.0, 20.0),
                det("dog", 50.0, 60.0, 80.0),
            ],
            Some(&cfg),
        );
        assert_eq!((n, dets.len()), ([1, 0], 3));
        assert!(near(&dets[0]), "rematched at {}", dets[0].dx);
        assert!((dets[0].right.x0 - 80.0).abs() < 0.3);
        assert_eq!(dets[1].dx, 20.0, "a plausible detection is left alone");
        assert_eq!(dets[2].dx, 80.0, "an unchecked class is left alone");
        // the refinement's own score floor does not keep a detection from being matched again
        let high = RefineConfig {
            min_score: 0.95,
            ..cfg
        };
        let (dets, n) = checked(vec![det("car", 50.0, 60.0, 80.0)], Some(&high));
        assert_eq!(n, [1, 0]);
        assert!(near(&dets[0]), "rematched at {}", dets[0].dx);
        // without refinement the implausible one goes
        let two = vec![det("car", 50.0, 60.0, 80.0), det("car", 50.0, 60.0, 20.0)];
        let (dets, n) = checked(two, None);
        assert_eq!((n, dets.len(), dets[0].dx), ([0, 1], 1, 20.0));
        // a "truck" there would be at most 0.86 m tall at dx 40; the match at its typical height
        // finds the object's true 20, which makes it 1.5 m: it stays, at the new disparity
        let (dets, n) = checked(vec![det("truck", 50.0, 60.0, 40.0)], Some(&cfg));
        assert_eq!(n, [1, 0]);
        assert!(near(&dets[0]), "rematched at {}", dets[0].dx);
        // a car box over the flat background matches nowhere: removed
        let flat =
            Detection::from_disparity("car", 0.9, BBox::new(200.0, 50.0, 260.0, 110.0), 80.0, 0.0);
        let (dets, n) = checked(vec![flat], Some(&cfg));
        assert_eq!(n, [0, 1]);
        assert!(dets.is_empty());
    }

    #[test]
    fn low_scores_are_not_checked() {
        let p = pair(20);
        let c = SizeCheck {
            min_score: 0.95,
            ..SizeCheck::default()
        };
        let mut dets = vec![det("car", 50.0, 60.0, 80.0)];
        assert_eq!(c.apply(&p, &mut dets, 0.5, None), SizeOutcome::default());
        assert_eq!(dets.len(), 1);
    }
}
