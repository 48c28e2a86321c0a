//! Detection and disparity metrics: precision and recall at an IoU and score threshold, VOC
//! all-points average precision, absolute dx error statistics and histogram (the paper's Table 2),
//! recall by object height, and the paper's dense comparison (95th / 97th percentile of valid
//! ground-truth disparity inside each predicted left box).
//!
//! Matching follows Pascal VOC ([`crate::outcomes`]): detections are taken by descending score;
//! each is matched to the ground truth of the same class with the highest IoU; it is a true
//! positive when that IoU is at least the threshold and the ground truth is not yet matched,
//! otherwise a false positive. Ground truth marked `difficult` is neither counted as missed nor
//! as found: a detection matched to it is ignored.
//!
//! False positives at the score threshold are sorted by kind (see [`FalsePositives`]), the first
//! that applies: a duplicate of an object already found, the wrong class on an object, a poorly
//! placed box on an object of its class, or background.

use crate::detection::Detection;
use crate::dispmap::DispMap;
use crate::geometry::BBox;
use crate::outcomes::{outcomes, DetKind, Outcomes};
use serde::Serialize;
use std::collections::BTreeMap;

/// One ground-truth object as the metrics see it (per-eye coordinates).
#[derive(Debug, Clone, PartialEq)]
pub struct GtObject {
    pub class: String,
    pub left: BBox,
    pub right: Option<BBox>,
    /// Annotated disparity; `None` for objects without a right box.
    pub dx: Option<f32>,
    pub dy: Option<f32>,
    pub difficult: bool,
}

/// One image's ground truth, detections (in the same per-eye pixels) and optional dense map.
#[derive(Debug, Clone)]
pub struct EvalImage<'a> {
    pub id: String,
    pub gt: &'a [GtObject],
    pub detections: &'a [Detection],
    pub dense: Option<&'a DispMap>,
}

#[derive(Debug, Clone, Copy)]
pub struct EvalConfig {
    pub iou_threshold: f32,
    pub score_threshold: f32,
}

impl Default for EvalConfig {
    fn default() -> Self {
        EvalConfig {
            iou_threshold: 0.5,
            score_threshold: 0.5,
        }
    }
}

#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct ClassReport {
    pub precision: f64,
    pub recall: f64,
    /// VOC all-points AP over all detections; `null` when the class has no (non-difficult) ground truth.
    pub ap: Option<f64>,
    pub tp: usize,
    pub fp: usize,
    #[serde(rename = "fn")]
    pub fn_: usize,
    pub gt: usize,
}

#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct DisparityReport {
    /// True positives whose ground truth has a disparity.
    pub matched: usize,
    pub mean_abs_error: Option<f64>,
    pub max_abs_error: Option<f64>,
    pub within_1px: Option<f64>,
    pub within_2px: Option<f64>,
    pub within_3px: Option<f64>,
    pub within_5px: Option<f64>,
    pub mean_abs_dy_error: Option<f64>,
    /// Counts of |dx error| in 1 px bins: `histogram[k]` counts errors in `[k, k + 1)`.
    pub histogram: Vec<usize>,
}

#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct DenseReport {
    /// Detections (above the score threshold) whose box held valid ground-truth disparity.
    pub boxes: usize,
    /// Mean |predicted dx - 95th percentile of ground-truth disparity in the predicted left box|.
    pub p95_mean_abs_diff: f64,
    pub p97_mean_abs_diff: f64,
    /// Share of boxes whose predicted dx is within 2 px of the 95th percentile.
    pub p95_within_2px: f64,
}

#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct BandRecall {
    pub gt: usize,
    pub tp: usize,
    pub recall: Option<f64>,
}

#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct EvalReport {
    pub images: usize,
    pub iou_threshold: f32,
    pub score_threshold: f32,
    pub precision: f64,
    pub recall: f64,
    pub tp: usize,
    pub fp: usize,
    #[serde(rename = "fn")]
    pub fn_: usize,
    /// Mean of the per-class APs that are defined.
    pub map: Option<f64>,
    pub per_class: BTreeMap<String, ClassReport>,
    pub disparity: DisparityReport,
    pub dense: Option<DenseReport>,
    /// Recall by ground-truth left-box height in per-eye pixels: "0-16", "16-32", "32-64", "64+".
    pub recall_by_height: BTreeMap<String, BandRecall>,
    /// The false positives at the score threshold by kind; they add up to `fp`.
    pub false_positives: FalsePositives,
}

/// False positives by kind, each counted once, in this order of precedence.
#[derive(Debug, Clone, Copy, Default, Serialize, PartialEq, Eq)]
pub struct FalsePositives {
    /// On an object of its class (IoU at the threshold) that a higher-scoring detection found.
    pub duplicate: usize,
    /// On an object of another class (IoU at the threshold).
    pub wrong_class: usize,
    /// On an object of its class at IoU 0.1 up to the threshold: the box is poorly placed or
    /// sized (for small objects, a few pixels do it).
    pub mislocalised: usize,
    /// Overlapping no object by IoU 0.1 or more.
    pub background: usize,
}

/// IoU from which a false positive counts as near an object (mislocalised, not background).
pub const NEAR_IOU: f32 = 0.1;

/// Height bands of `recall_by_height`.
pub const HEIGHT_BANDS: [(&str, f32, f32); 4] = [
    ("0-16", 0.0, 16.0),
    ("16-32", 16.0, 32.0),
    ("32-64", 32.0, 64.0),
    ("64+", 64.0, f32::INFINITY),
];

/// VOC 2010+ all-points interpolated average precision.
pub fn average_precision(mut scored: Vec<(f32, bool)>, n_pos: usize) -> Option<f64> {
    if n_pos == 0 {
        return None;
    }
    scored.sort_by(|a, b| b.0.total_cmp(&a.0));
    let mut tp = 0usize;
    let mut fp = 0usize;
    let mut rec = vec![0.0f64];
    let mut prec = vec![1.0f64];
    for (_, is_tp) in scored {
        if is_tp {
            tp += 1
        } else {
            fp += 1
        }
        rec.push(tp as f64 / n_pos as f64);
        prec.push(tp as f64 / (tp + fp) as f64);
    }
    // precision envelope, right to left
    for i in (0..prec.len() - 1).rev() {
        prec[i] = prec[i].max(prec[i + 1]);
    }
    let mut ap = 0.0;
    for i in 1..rec.len() {
        ap += (rec[i] - rec[i - 1]) * prec[i];
    }
    Some(ap)
}

fn ratio(a: usize, b: usize) -> f64 {
    if b == 0 {
        0.0
    } else {
        a as f64 / b as f64
    }
}

/// Evaluate detections against ground truth (matching: [`crate::outcomes`]): the detections at
/// the threshold tallied ([`tally`]), the per-class figures and AP ([`class_reports`]), recall by
/// object height ([`recall_by_height`]) and the dense comparison.
pub fn evaluate(images: &[EvalImage<'_>], cfg: &EvalConfig) -> EvalReport {
    let o = outcomes(images, cfg);
    let t = tally(images, &o);
    let per_class = class_reports(images, &o, &t.counts);
    let (tp, fp, gt) = per_class.values().fold((0, 0, 0), |(tp, fp, gt), c| {
        (tp + c.tp, fp + c.fp, gt + c.gt)
    });
    let aps: Vec<f64> = per_class.values().filter_map(|c| c.ap).collect();
    let map = (!aps.is_empty()).then(|| aps.iter().sum::<f64>() / aps.len() as f64);
    EvalReport {
        images: images.len(),
        iou_threshold: cfg.iou_threshold,
        score_threshold: cfg.score_threshold,
        precision: ratio(tp, tp + fp),
        recall: ratio(tp, gt),
        tp,
        fp,
        fn_: gt - tp,
        map,
        per_class,
        disparity: disparity_report(&t.abs_dx, &t.abs_dy),
        dense: dense_report(images, cfg.score_threshold),
        recall_by_height: recall_by_height(images, &o),
        false_positives: t.false_positives,
    }
}

/// The detections at the threshold, counted: true and false positives per class, the false ones
/// by kind, and the disparity errors of the true ones.
struct Tally {
    /// (true positives, false positives) per class, in the outcomes' class order.
    counts: Vec<(usize, usize)>,
    false_positives: FalsePositives,
    abs_dx: Vec<f64>,
    abs_dy: Vec<f64>,
}

fn tally(images: &[EvalImage<'_>], o: &Outcomes) -> Tally {
    let mut t = Tally {
        counts: vec![(0, 0); o.classes.len()],
        false_positives: FalsePositives::default(),
        abs_dx: Vec::new(),
        abs_dy: Vec::new(),
    };
    for d in o.dets.iter().filter(|d| d.at_threshold) {
        let im = &images[d.image];
        let det = &im.detections[d.det];
        match d.kind {
            DetKind::TruePositive { gt } => {
                t.counts[d.class].0 += 1;
                let gt = &im.gt[gt];
                if let Some(gdx) = gt.dx {
                    t.abs_dx.push((det.dx as f64 - gdx as f64).abs());
                    if let Some(gdy) = gt.dy {
                        t.abs_dy.push((det.dy as f64 - gdy as f64).abs());
                    }
                }
            }
            DetKind::Ignored => {}
            kind => {
                t.counts[d.class].1 += 1;
                let fps = &mut t.false_positives;
                match kind {
                    DetKind::Duplicate => fps.duplicate += 1,
                    DetKind::WrongClass => fps.wrong_class += 1,
                    DetKind::Mislocalised => fps.mislocalised += 1,
                    _ => fps.background += 1,
                }
            }
        }
    }
    t
}

/// Precision, recall and AP per class from the tally's counts.
fn class_reports(
    images: &[EvalImage<'_>],
    o: &Outcomes,
    counts: &[(usize, usize)],
) -> BTreeMap<String, ClassReport> {
    o.classes
        .iter()
        .zip(o.scored_by_class(images))
        .zip(counts)
        .map(|((class, (scored, n_pos)), &(tp, fp))| {
            let report = ClassReport {
                precision: ratio(tp, tp + fp),
                recall: ratio(tp, n_pos),
                ap: average_precision(scored, n_pos),
                tp,
                fp,
                fn_: n_pos - tp,
                gt: n_pos,
            };
            (class.clone(), report)
        })
        .collect()
}

/// Recall in the [`HEIGHT_BANDS`] of the objects' left-box heights.
fn recall_by_height(images: &[EvalImage<'_>], o: &Outcomes) -> BTreeMap<String, BandRecall> {
    let band_of = |h: f32| {
        HEIGHT_BANDS
            .iter()
            .position(|(_, lo, hi)| h >= *lo && h < *hi)
            .unwrap_or(3)
    };
    let mut band_gt = [0usize; 4];
    let mut band_tp = [0usize; 4];
    for g in &o.gts {
        let b = band_of(images[g.image].gt[g.gt].left.height());
        band_gt[b] += 1;
        if g.found_by.is_some() {
            band_tp[b] += 1;
        }
    }
    HEIGHT_BANDS
        .iter()
        .enumerate()
        .map(|(i, (name, _, _))| {
            (
                name.to_string(),
                BandRecall {
                    gt: band_gt[i],
                    tp: band_tp[i],
                    recall: (band_gt[i] > 0).then(|| band_tp[i] as f64 / band_gt[i] as f64),
                },
            )
        })
        .collect()
}

fn disparity_report(abs_err: &[f64], abs_dy: &[f64]) -> DisparityReport {
    let n = abs_err.len();
    let share =
        |t: f64| (n > 0).then(|| abs_err.iter().filter(|&&e| e < t).count() as f64 / n as f64);
    let max = abs_err
        .iter()
        .copied()
        .fold(None, |m: Option<f64>, e| Some(m.map_or(e, |m| m.max(e))));
    let mut histogram = vec![0usize; max.map_or(0, |m| m.floor() as usize + 1)];
    for &e in abs_err {
        histogram[e.floor() as usize] += 1;
    }
    DisparityReport {
        matched: n,
        mean_abs_error: (n > 0).then(|| abs_err.iter().sum::<f64>() / n as f64),
        max_abs_error: max,
        within_1px: share(1.0),
        within_2px: share(2.0),
        within_3px: share(3.0),
        within_5px: share(5.0),
        mean_abs_dy_error: (!abs_dy.is_empty())
            .then(|| abs_dy.iter().sum::<f64>() / abs_dy.len() as f64),
        histogram,
    }
}

fn dense_report(images: &[EvalImage<'_>], score_thr: f32) -> Option<DenseReport> {
    let mut d95 = Vec::new();
    let mut d97 = Vec::new();
    let mut any_dense = false;
    for im in images {
        let Some(map) = im.dense else { continue };
        any_dense = true;
        for d in im.detections.iter().filter(|d| d.score >= score_thr) {
            let mut v = map.values_in(&d.left);
            let Some(p95) = crate::dispmap::percentile(&mut v, 95.0) else {
                continue;
            };
            let p97 = crate::dispmap::percentile(&mut v, 97.0).expect("non-empty");
            d95.push((d.dx - p95).abs() as f64);
            d97.push((d.dx - p97).abs() as f64);
        }
    }
    if !any_dense {
        return None;
    }
    let n = d95.len();
    let mean = |v: &[f64]| {
        if v.is_empty() {
            0.0
        } else {
            v.iter().sum::<f64>() / v.len() as f64
        }
    };
    Some(DenseReport {
        boxes: n,
        p95_mean_abs_diff: mean(&d95),
        p97_mean_abs_diff: mean(&d97),
        p95_within_2px: ratio(d95.iter().filter(|&&e| e <= 2.0).count(), n),
    })
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// A ground-truth object with its right box `dx` to the left (shared with `outcomes`' tests).
    pub(crate) fn gt(class: &str, b: [f32; 4], dx: f32) -> GtObject {
        GtObject {
            class: class.into(),
            left: b.into(),
            right: Some(BBox::from(b).translate(-dx, 0.0)),
            dx: Some(dx),
            dy: Some(0.0),
            difficult: false,
        }
    }

    pub(crate) fn det(class: &str, score: f32, b: [f32; 4], dx: f32) -> Detection {
        Detection::from_disparity(class, score, b.into(), dx, 0.0)
    }

    /// One image without a dense map, default thresholds.
    fn evaluate_one(g: &[GtObject], d: &[Detection]) -> EvalReport {
        evaluate(
            &[EvalImage {
                id: "a".into(),
                gt: g,
                detections: d,
                dense: None,
            }],
            &EvalConfig::default(),
        )
    }

    #[test]
    fn hand_worked_precision_recall_and_disparity() {
        let g = vec![
            gt("car", [0.0, 0.0, 10.0, 10.0], 10.0),
            gt("car", [50.0, 0.0, 60.0, 40.0], 20.0),
            gt("person", [100.0, 0.0, 110.0, 70.0], 5.0),
        ];
        let d = vec![
            det("car", 0.9, [0.0, 0.0, 10.0, 10.0], 10.5), // TP, err 0.5
            det("car", 0.8, [0.5, 0.0, 10.0, 10.0], 10.0), // duplicate -> FP
            det("car", 0.7, [51.0, 0.0, 61.0, 40.0], 23.5), // TP, err 3.5
            det("car", 0.3, [200.0, 0.0, 210.0, 10.0], 1.0), // below threshold
            det("person", 0.6, [300.0, 0.0, 310.0, 10.0], 1.0), // FP
        ];
        let r = evaluate_one(&g, &d);
        assert_eq!((r.tp, r.fp, r.fn_), (2, 2, 1));
        assert_eq!(r.precision, 0.5);
        assert!((r.recall - 2.0 / 3.0).abs() < 1e-12);
        let car = &r.per_class["car"];
        assert_eq!((car.tp, car.fp, car.fn_), (2, 1, 0));
        // car AP: ranks TP, FP, TP, FP -> recall 0.5@1.0, 1.0@2/3 -> 0.5*1 + 0.5*2/3
        assert!((car.ap.unwrap() - (0.5 + 1.0 / 3.0)).abs() < 1e-12);
        assert_eq!(r.per_class["person"].ap, Some(0.0));
        assert_eq!(r.disparity.matched, 2);
        assert_eq!(r.disparity.mean_abs_error, Some(2.0));
        assert_eq!(r.disparity.max_abs_error, Some(3.5));
        assert_eq!(r.disparity.within_1px, Some(0.5));
        assert_eq!(r.disparity.within_5px, Some(1.0));
        assert_eq!(r.disparity.histogram, vec![1, 0, 0, 1]);
        assert!(r.dense.is_none());
        assert_eq!(r.recall_by_height["0-16"].gt, 1);
        assert_eq!(r.recall_by_height["32-64"].tp, 1);
        assert_eq!(r.recall_by_height["64+"].recall, Some(0.0));
        // the duplicate car and the person on nothing
        assert_eq!(
            r.false_positives,
            FalsePositives {
                duplicate: 1,
                background: 1,
                ..Default::default()
            }
        );
    }

    #[test]
    fn false_positives_by_kind_add_up() {
        let g = vec![
            gt("car", [0.0, 0.0, 20.0, 20.0], 10.0),
            gt("truck", [100.0, 0.0, 140.0, 40.0], 8.0),
        ];
        let d = vec![
            det("car", 0.9, [0.0, 0.0, 20.0, 20.0], 10.0),   // TP
            det("car", 0.8, [1.0, 0.0, 20.0, 20.0], 10.0),   // duplicate
            det("car", 0.7, [101.0, 0.0, 140.0, 40.0], 8.0), // on the truck: wrong class
            det("car", 0.7, [10.0, 0.0, 30.0, 20.0], 10.0),  // car at IoU 1/3: mislocalised
            det("truck", 0.6, [120.0, 20.0, 160.0, 60.0], 8.0), // truck at IoU 1/7: mislocalised
            det("car", 0.6, [200.0, 0.0, 220.0, 20.0], 1.0), // background
            det("car", 0.6, [18.0, 0.0, 38.0, 20.0], 1.0),   // car at IoU 1/19 < 0.1: background
            det("car", 0.4, [300.0, 0.0, 320.0, 20.0], 1.0), // below the threshold: not counted
        ];
        let r = evaluate_one(&g, &d);
        assert_eq!((r.tp, r.fp), (1, 6));
        let f = r.false_positives;
        assert_eq!(
            (f.duplicate, f.wrong_class, f.mislocalised, f.background),
            (1, 1, 2, 2)
        );
        assert_eq!(
            f.duplicate + f.wrong_class + f.mislocalised + f.background,
            r.fp
        );
    }

    #[test]
    fn difficult_ground_truth_is_ignored() {
        let mut g = vec![gt("car", [0.0, 0.0, 10.0, 10.0], 3.0)];
        g[0].difficult = true;
        let d = vec![det("car", 0.9, [0.0, 0.0, 10.0, 10.0], 3.0)];
        let r = evaluate_one(&g, &d);
        assert_eq!((r.tp, r.fp, r.fn_), (0, 0, 0));
        assert_eq!(r.per_class["car"].ap, None);
    }

    #[test]
    fn dense_percentile_comparison() {
        let mut m = DispMap::new(20, 10);
        for y in 0..10 {
            for x in 0..10 {
                m.set(x, y, (x + 1) as f32); // 1..=10 in columns
            }
        }
        let d = vec![det("car", 0.9, [0.0, 0.0, 10.0, 10.0], 10.0)];
        let r = evaluate(
            &[EvalImage {
                id: "a".into(),
                gt: &[],
                detections: &d,
                dense: Some(&m),
            }],
            &EvalConfig::default(),
        );
        let dense = r.dense.unwrap();
        assert_eq!(dense.boxes, 1);
        // 100 values, 10 of each 1..=10: rank 0.95*99 = 94.05 -> 10
        assert!((dense.p95_mean_abs_diff - 0.0).abs() < 1e-6);
        assert_eq!(dense.p95_within_2px, 1.0);
    }
}
