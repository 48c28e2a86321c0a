//! What became of every detection and every ground-truth object in an evaluation: the matching
//! that [`crate::metrics::evaluate`] sums up, kept per item so that pictures (precision-recall
//! curves, error histograms, galleries of misses and false alarms) can be drawn from it.
//!
//! Matching follows Pascal VOC: per image and class, detections are taken by descending score;
//! each is matched to the ground truth of its class with the highest IoU; it is a true positive
//! when that IoU is at least the threshold and the ground truth is not yet matched. A detection
//! matched to ground truth marked `difficult` is ignored. The outcome of a detection depends only
//! on higher-scored ones, so the detections at or above the score threshold match exactly as they
//! would alone: one pass serves both AP (every detection) and the operating point.

use crate::detection::Detection;
use crate::metrics::{EvalConfig, EvalImage, GtObject, NEAR_IOU};

/// What a detection turned out to be; a false positive by the first kind that applies.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DetKind {
    /// Found ground truth `gt` (an index into its image's ground truth).
    TruePositive { gt: usize },
    /// On an object of its class (IoU at the threshold) that a higher-scoring detection found.
    Duplicate,
    /// On an object of another class (IoU at the threshold).
    WrongClass,
    /// On an object of its class at IoU 0.1 up to the threshold.
    Mislocalised,
    /// Overlapping no object by IoU 0.1 or more.
    Background,
    /// On a difficult object: neither right nor wrong.
    Ignored,
}

impl DetKind {
    pub fn is_false_positive(&self) -> bool {
        !matches!(self, DetKind::TruePositive { .. } | DetKind::Ignored)
    }
}

/// One detection's outcome.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DetOutcome {
    /// Index of the image in the evaluated list, and of the detection in that image.
    pub image: usize,
    pub det: usize,
    /// Index into [`Outcomes::classes`].
    pub class: usize,
    pub score: f32,
    pub kind: DetKind,
    /// Whether its score is at or above the score threshold (counted in precision and recall).
    pub at_threshold: bool,
}

/// One (non-difficult) ground-truth object's outcome at the score threshold.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct GtOutcome {
    pub image: usize,
    pub gt: usize,
    /// The detection (index in its image) at or above the threshold that found it, if any.
    pub found_by: Option<usize>,
}

/// Every detection's and every ground-truth object's outcome.
#[derive(Debug, Clone, PartialEq)]
pub struct Outcomes {
    /// Classes of the ground truth and the detections, sorted.
    pub classes: Vec<String>,
    /// Class by class, image by image, by descending score within an image.
    pub dets: Vec<DetOutcome>,
    /// Image by image, in ground-truth order; difficult objects left out.
    pub gts: Vec<GtOutcome>,
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Match {
    Tp(usize),
    /// `duplicate`: the best same-class ground truth is at the IoU threshold but already taken;
    /// `best_iou`: that ground truth's IoU (`f32::MIN` without any of the class).
    Fp {
        duplicate: bool,
        best_iou: f32,
    },
    Ignored,
}

/// Match one image's detections of one class (indices into `dets`, any order) to its ground truth.
fn match_image(
    gt: &[GtObject],
    dets: &[Detection],
    class: &str,
    det_idx: &mut [usize],
    iou_thr: f32,
) -> Vec<(usize, Match)> {
    det_idx.sort_by(|&a, &b| dets[b].score.total_cmp(&dets[a].score));
    let gts: Vec<usize> = (0..gt.len()).filter(|&g| gt[g].class == class).collect();
    let mut used = vec![false; gt.len()];
    let mut out = Vec::with_capacity(det_idx.len());
    for &d in det_idx.iter() {
        let mut best = None;
        let mut best_iou = f32::MIN;
        for &g in &gts {
            let iou = dets[d].left.iou(&gt[g].left);
            if iou > best_iou {
                best_iou = iou;
                best = Some(g);
            }
        }
        let outcome = match best {
            Some(g) if best_iou >= iou_thr => {
                if gt[g].difficult {
                    Match::Ignored
                } else if !used[g] {
                    used[g] = true;
                    Match::Tp(g)
                } else {
                    Match::Fp {
                        duplicate: true,
                        best_iou,
                    }
                }
            }
            _ => Match::Fp {
                duplicate: false,
                best_iou,
            },
        };
        out.push((d, outcome));
    }
    out
}

/// The kind of a false positive `det` with the given match.
fn false_positive_kind(
    gt: &[GtObject],
    det: &Detection,
    duplicate: bool,
    best_iou: f32,
    iou_thr: f32,
) -> DetKind {
    let other_class = gt
        .iter()
        .any(|g| g.class != det.class && det.left.iou(&g.left) >= iou_thr);
    if duplicate {
        DetKind::Duplicate
    } else if other_class {
        DetKind::WrongClass
    } else if best_iou >= NEAR_IOU {
        DetKind::Mislocalised
    } else {
        DetKind::Background
    }
}

/// The classes of these images' ground truth and detections, sorted.
pub fn classes_of(images: &[EvalImage<'_>]) -> Vec<String> {
    let mut classes: Vec<String> = images
        .iter()
        .flat_map(|im| {
            im.gt
                .iter()
                .map(|g| g.class.clone())
                .chain(im.detections.iter().map(|d| d.class.clone()))
        })
        .collect();
    classes.sort();
    classes.dedup();
    classes
}

/// Match every image's detections to its ground truth.
pub fn outcomes(images: &[EvalImage<'_>], cfg: &EvalConfig) -> Outcomes {
    let classes = classes_of(images);
    let mut found: Vec<Vec<Option<usize>>> =
        images.iter().map(|im| vec![None; im.gt.len()]).collect();
    let mut dets = Vec::new();
    for (ci, class) in classes.iter().enumerate() {
        for (ii, im) in images.iter().enumerate() {
            let mut all: Vec<usize> = (0..im.detections.len())
                .filter(|&d| &im.detections[d].class == class)
                .collect();
            for (d, m) in match_image(im.gt, im.detections, class, &mut all, cfg.iou_threshold) {
                let det = &im.detections[d];
                let at_threshold = det.score >= cfg.score_threshold;
                let kind = match m {
                    Match::Tp(g) => {
                        if at_threshold {
                            found[ii][g] = Some(d);
                        }
                        DetKind::TruePositive { gt: g }
                    }
                    Match::Ignored => DetKind::Ignored,
                    Match::Fp {
                        duplicate,
                        best_iou,
                    } => false_positive_kind(im.gt, det, duplicate, best_iou, cfg.iou_threshold),
                };
                dets.push(DetOutcome {
                    image: ii,
                    det: d,
                    class: ci,
                    score: det.score,
                    kind,
                    at_threshold,
                });
            }
        }
    }
    let gts = images
        .iter()
        .enumerate()
        .flat_map(|(ii, im)| {
            let found = &found[ii];
            im.gt
                .iter()
                .enumerate()
                .filter(|(_, g)| !g.difficult)
                .map(move |(g, _)| GtOutcome {
                    image: ii,
                    gt: g,
                    found_by: found[g],
                })
        })
        .collect();
    Outcomes { classes, dets, gts }
}

/// A class's precision-recall curve: (recall, precision) after each detection in descending score
/// order (ignored ones left out), starting from recall 0; empty without ground truth.
pub fn pr_curve(mut scored: Vec<(f32, bool)>, n_pos: usize) -> Vec<(f64, f64)> {
    if n_pos == 0 {
        return Vec::new();
    }
    scored.sort_by(|a, b| b.0.total_cmp(&a.0));
    let (mut tp, mut fp) = (0usize, 0usize);
    let mut out = Vec::with_capacity(scored.len());
    for (_, is_tp) in scored {
        if is_tp {
            tp += 1
        } else {
            fp += 1
        }
        out.push((tp as f64 / n_pos as f64, tp as f64 / (tp + fp) as f64));
    }
    out
}

impl Outcomes {
    /// Each class's (score, true positive) pairs over every detection, and its number of
    /// (non-difficult) ground-truth objects, in the order of `classes`.
    pub fn scored_by_class(&self, images: &[EvalImage<'_>]) -> Vec<(Vec<(f32, bool)>, usize)> {
        let mut out: Vec<(Vec<(f32, bool)>, usize)> = vec![(Vec::new(), 0); self.classes.len()];
        for d in &self.dets {
            match d.kind {
                DetKind::Ignored => {}
                k => out[d.class]
                    .0
                    .push((d.score, matches!(k, DetKind::TruePositive { .. }))),
            }
        }
        for g in &self.gts {
            let class = &images[g.image].gt[g.gt].class;
            let c = self
                .classes
                .iter()
                .position(|x| x == class)
                .expect("ground-truth classes are listed");
            out[c].1 += 1;
        }
        out
    }

    /// |dx error| of every true positive at the threshold whose ground truth has a disparity.
    pub fn dx_errors(&self, images: &[EvalImage<'_>]) -> Vec<f64> {
        self.dets
            .iter()
            .filter(|d| d.at_threshold)
            .filter_map(|d| match d.kind {
                DetKind::TruePositive { gt } => {
                    let im = &images[d.image];
                    im.gt[gt]
                        .dx
                        .map(|g| (im.detections[d.det].dx as f64 - g as f64).abs())
                }
                _ => None,
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::metrics::tests::{det, gt};

    #[test]
    fn every_detection_and_object_has_its_outcome() {
        let mut g = vec![
            gt("car", [0.0, 0.0, 10.0, 10.0], 10.0),
            gt("car", [50.0, 0.0, 60.0, 40.0], 20.0),
            gt("truck", [100.0, 0.0, 140.0, 40.0], 8.0),
            gt("car", [300.0, 0.0, 310.0, 10.0], 2.0),
        ];
        g[3].difficult = true;
        let d = vec![
            det("car", 0.9, [0.0, 0.0, 10.0, 10.0], 10.5), // TP of gt 0
            det("car", 0.8, [0.5, 0.0, 10.0, 10.0], 10.0), // duplicate
            det("car", 0.3, [51.0, 0.0, 61.0, 40.0], 23.0), // TP of gt 1, below the threshold
            det("car", 0.7, [101.0, 0.0, 140.0, 40.0], 8.0), // on the truck
            det("car", 0.6, [300.0, 0.0, 310.0, 10.0], 2.0), // on the difficult car
            det("truck", 0.6, [500.0, 0.0, 540.0, 9.0], 1.0), // background
        ];
        let images = [EvalImage {
            id: "a".into(),
            gt: &g,
            detections: &d,
            dense: None,
        }];
        let o = outcomes(&images, &EvalConfig::default());
        assert_eq!(o.classes, vec!["car", "truck"]);
        let kinds: Vec<(usize, DetKind, bool)> = o
            .dets
            .iter()
            .map(|x| (x.det, x.kind, x.at_threshold))
            .collect();
        assert_eq!(
            kinds,
            vec![
                (0, DetKind::TruePositive { gt: 0 }, true),
                (1, DetKind::Duplicate, true),
                (3, DetKind::WrongClass, true),
                (4, DetKind::Ignored, true),
                (2, DetKind::TruePositive { gt: 1 }, false),
                (5, DetKind::Background, true),
            ]
        );
        // the difficult car is not listed; the car found below the threshold is a miss
        let found: Vec<(usize, Option<usize>)> = o.gts.iter().map(|x| (x.gt, x.found_by)).collect();
        assert_eq!(found, vec![(0, Some(0)), (1, None), (2, None)]);
        assert_eq!(o.dx_errors(&images), vec![0.5]);
        let s = o.scored_by_class(&images);
        assert_eq!(s[0].1, 2, "two non-difficult cars");
        assert_eq!(s[1].1, 1);
        // car: 0.9 TP, 0.8 FP, 0.7 FP, 0.3 TP
        assert_eq!(
            pr_curve(s[0].0.clone(), s[0].1),
            vec![(0.5, 1.0), (0.5, 0.5), (0.5, 1.0 / 3.0), (1.0, 0.5)]
        );
        assert!(pr_curve(vec![(0.5, false)], 0).is_empty());
    }
}
