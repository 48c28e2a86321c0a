//! A model's operating point: the score threshold at which its detections are reported.
//!
//! A score's meaning depends on how the model was trained. With plain class targets a found
//! object scores near 1; with IoU-aware targets (`quality_target`) a score is the box's expected
//! overlap, so the same detector reports lower scores and a fixed 0.5 cuts real objects. The
//! operating point is therefore measured, not assumed: on a validation split (images the model was
//! not trained on), every threshold of [`GRID`] is scored at IoU 0.5 and the one with the highest
//! F1 (the harmonic mean of precision and recall) is kept; ties go to the higher threshold, the
//! one with fewer false alarms. `odisp train` stores it in `best.odisp`, `odisp calibrate` in any
//! model, and `odisp detect` and `odisp eval` use it when no `--score-threshold` is given.

use crate::metrics::{evaluate, EvalConfig, EvalImage};
use serde::{Deserialize, Serialize};

/// The thresholds tried: 0.10, 0.15, ..., 0.90.
pub const GRID: [f32; 17] = [
    0.10, 0.15, 0.20, 0.25, 0.30, 0.35, 0.40, 0.45, 0.50, 0.55, 0.60, 0.65, 0.70, 0.75, 0.80, 0.85,
    0.90,
];

/// The threshold used for a model that carries no operating point.
pub const DEFAULT_SCORE_THRESHOLD: f32 = 0.5;

/// The chosen threshold and what it measured where it was chosen.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct OperatingPoint {
    pub score_threshold: f32,
    /// Precision and recall at that threshold (IoU 0.5) on the images it was chosen on.
    pub precision: f64,
    pub recall: f64,
    /// How many images, and which (a dataset folder and split, or a training run's validation).
    pub images: usize,
    pub chosen_on: String,
}

/// Precision, recall and F1 at one threshold of the sweep.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SweepRow {
    pub score_threshold: f32,
    pub precision: f64,
    pub recall: f64,
    pub f1: f64,
}

/// The harmonic mean of precision and recall (0 when both are 0).
pub fn f1(precision: f64, recall: f64) -> f64 {
    if precision + recall > 0.0 {
        2.0 * precision * recall / (precision + recall)
    } else {
        0.0
    }
}

/// Score every threshold of [`GRID`] (the detections must reach down to its lowest value).
pub fn sweep(images: &[EvalImage<'_>]) -> Vec<SweepRow> {
    GRID.iter()
        .map(|&t| {
            let r = evaluate(
                images,
                &EvalConfig {
                    iou_threshold: 0.5,
                    score_threshold: t,
                },
            );
            SweepRow {
                score_threshold: t,
                precision: r.precision,
                recall: r.recall,
                f1: f1(r.precision, r.recall),
            }
        })
        .collect()
}

/// The row with the highest F1 (the higher threshold on a tie); `None` when no threshold finds
/// anything (F1 0 everywhere: no objects, or none found).
pub fn best(rows: &[SweepRow]) -> Option<SweepRow> {
    rows.iter()
        .filter(|r| r.f1 > 0.0)
        .fold(None, |b: Option<SweepRow>, r| match b {
            Some(b) if b.f1 > r.f1 => Some(b),
            _ => Some(*r),
        })
}

/// Choose the operating point on `images`, described by `chosen_on`.
pub fn choose(images: &[EvalImage<'_>], chosen_on: &str) -> Option<OperatingPoint> {
    choose_from(&sweep(images), images.len(), chosen_on)
}

/// The operating point of an already computed sweep over `images` images.
pub fn choose_from(rows: &[SweepRow], images: usize, chosen_on: &str) -> Option<OperatingPoint> {
    best(rows).map(|r| OperatingPoint {
        score_threshold: r.score_threshold,
        precision: r.precision,
        recall: r.recall,
        images,
        chosen_on: chosen_on.to_string(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::detection::Detection;
    use crate::geometry::BBox;
    use crate::metrics::GtObject;

    fn gt(x: f32) -> GtObject {
        GtObject {
            class: "car".into(),
            left: BBox::new(x, 10.0, x + 40.0, 50.0),
            right: None,
            dx: None,
            dy: None,
            difficult: false,
        }
    }

    fn det(x: f32, score: f32) -> Detection {
        Detection::from_disparity("car", score, BBox::new(x, 10.0, x + 40.0, 50.0), 0.0, 0.0)
    }

    /// Four objects; found at scores 0.62, 0.42, 0.33 and 0.12, false alarms at 0.38 and 0.22.
    /// By hand: at 0.35 TP 2 FP 1 FN 2, F1 = 4/7 = 0.571; at 0.30 TP 3 FP 1, F1 = 0.75; at 0.20 TP
    /// 3 FP 2, F1 = 6/9 = 0.667; at 0.10 TP 4 FP 2, F1 = 0.8. So 0.10 is the best of the grid, and
    /// 0.30 the best above it.
    fn scene() -> (Vec<GtObject>, Vec<Detection>) {
        let g = vec![gt(0.0), gt(100.0), gt(200.0), gt(300.0)];
        let d = vec![
            det(0.0, 0.62),
            det(100.0, 0.42),
            det(200.0, 0.33),
            det(300.0, 0.12),
            det(400.0, 0.38),
            det(500.0, 0.22),
        ];
        (g, d)
    }

    fn images<'a>(g: &'a [GtObject], d: &'a [Detection]) -> Vec<EvalImage<'a>> {
        vec![EvalImage {
            id: "a".into(),
            gt: g,
            detections: d,
            dense: None,
        }]
    }

    #[test]
    fn sweep_matches_hand_counts() {
        let (g, d) = scene();
        let rows = sweep(&images(&g, &d));
        let at = |t: f32| *rows.iter().find(|r| r.score_threshold == t).unwrap();
        assert!((at(0.35).f1 - 4.0 / 7.0).abs() < 1e-9);
        assert!((at(0.30).f1 - 0.75).abs() < 1e-9);
        assert!((at(0.20).f1 - 6.0 / 9.0).abs() < 1e-9);
        assert!((at(0.10).f1 - 0.8).abs() < 1e-9);
        assert_eq!(at(0.10).precision, 4.0 / 6.0);
        assert_eq!(at(0.65).recall, 0.0);
    }

    #[test]
    fn best_takes_highest_f1() {
        let (g, d) = scene();
        let op = choose(&images(&g, &d), "test").unwrap();
        assert_eq!(op.score_threshold, 0.10);
        assert_eq!(op.recall, 1.0);
        // without the lowest-scoring object the best threshold moves up to 0.30
        let op = choose(&images(&g[..3], &d[..3]), "test").unwrap();
        assert_eq!(op.score_threshold, 0.30);
        assert_eq!((op.precision, op.recall), (1.0, 1.0));
    }

    #[test]
    fn ties_go_to_the_higher_threshold() {
        // one object at 0.9: every threshold finds it with no false alarm, F1 1 throughout
        let g = vec![gt(0.0)];
        let d = vec![det(0.0, 0.95)];
        let op = choose(&images(&g, &d), "test").unwrap();
        assert_eq!(op.score_threshold, 0.90);
    }

    #[test]
    fn nothing_found_is_none() {
        let g = vec![gt(0.0)];
        assert_eq!(choose(&images(&g, &[]), "test"), None);
        assert_eq!(choose(&images(&[], &[det(0.0, 0.9)]), "test"), None);
    }
}
