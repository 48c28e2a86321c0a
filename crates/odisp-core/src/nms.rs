//! Hard non-maximum suppression, per class, as SSD uses it.

use crate::detection::Detection;
use crate::geometry::BBox;

/// Indices of the boxes kept by greedy hard NMS, best score first.
///
/// Only the `candidates` highest-scoring boxes are considered (SSD's candidate size, e.g. 200);
/// a box is dropped when its IoU with an already kept box exceeds `iou_threshold`.
pub fn nms(boxes: &[BBox], scores: &[f32], iou_threshold: f32, candidates: usize) -> Vec<usize> {
    assert_eq!(boxes.len(), scores.len());
    let mut order: Vec<usize> = (0..boxes.len()).collect();
    order.sort_by(|&a, &b| scores[b].total_cmp(&scores[a]));
    order.truncate(candidates);
    let mut keep: Vec<usize> = Vec::new();
    for &i in &order {
        if keep
            .iter()
            .all(|&k| boxes[k].iou(&boxes[i]) <= iou_threshold)
        {
            keep.push(i);
        }
    }
    keep
}

/// Per-class NMS: boxes of different classes never suppress each other.
/// Returns kept indices sorted by descending score.
pub fn per_class_nms(
    boxes: &[BBox],
    scores: &[f32],
    classes: &[usize],
    iou_threshold: f32,
    candidates: usize,
) -> Vec<usize> {
    let n_classes = classes.iter().copied().max().map_or(0, |m| m + 1);
    let mut kept = Vec::new();
    for c in 0..n_classes {
        let idx: Vec<usize> = (0..boxes.len()).filter(|&i| classes[i] == c).collect();
        if idx.is_empty() {
            continue;
        }
        let b: Vec<BBox> = idx.iter().map(|&i| boxes[i]).collect();
        let s: Vec<f32> = idx.iter().map(|&i| scores[i]).collect();
        kept.extend(
            nms(&b, &s, iou_threshold, candidates)
                .into_iter()
                .map(|k| idx[k]),
        );
    }
    kept.sort_by(|&a, &b| scores[b].total_cmp(&scores[a]));
    kept
}

/// Per-class NMS over detections, classes told apart by name: indices of those kept, best first,
/// at most `max` (for merging the detections of two passes).
pub fn nms_detections(dets: &[Detection], iou_threshold: f32, max: usize) -> Vec<usize> {
    let mut names: Vec<&str> = dets.iter().map(|d| d.class.as_str()).collect();
    names.sort_unstable();
    names.dedup();
    let classes: Vec<usize> = dets
        .iter()
        .map(|d| names.binary_search(&d.class.as_str()).expect("listed"))
        .collect();
    let boxes: Vec<BBox> = dets.iter().map(|d| d.left).collect();
    let scores: Vec<f32> = dets.iter().map(|d| d.score).collect();
    let mut kept = per_class_nms(&boxes, &scores, &classes, iou_threshold, usize::MAX);
    kept.truncate(max);
    kept
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn detections_are_suppressed_within_their_class_by_name_and_capped() {
        let d = |class: &str, score: f32, x0: f32| {
            let left = BBox::new(x0, 0.0, x0 + 10.0, 10.0);
            Detection::from_disparity(class, score, left, 2.0, 0.0)
        };
        let dets = [
            d("van", 0.6, 1.0),
            d("car", 0.9, 0.0),
            d("car", 0.8, 1.0),
            d("car", 0.7, 50.0),
        ];
        assert_eq!(nms_detections(&dets, 0.45, 10), vec![1, 3, 0]);
        assert_eq!(nms_detections(&dets, 0.45, 2), vec![1, 3]);
        assert!(nms_detections(&[], 0.45, 10).is_empty());
    }

    #[test]
    fn suppresses_overlaps_keeps_separate() {
        let boxes = [
            BBox::new(0.0, 0.0, 10.0, 10.0),
            BBox::new(1.0, 0.0, 11.0, 10.0), // IoU 0.82 with #0
            BBox::new(20.0, 0.0, 30.0, 10.0),
            BBox::new(5.0, 0.0, 15.0, 10.0), // IoU 1/3 with #0
        ];
        let scores = [0.9, 0.95, 0.5, 0.6];
        assert_eq!(nms(&boxes, &scores, 0.45, 200), vec![1, 3, 2]);
        // candidate size limits what is considered
        assert_eq!(nms(&boxes, &scores, 0.45, 2), vec![1]);
    }

    #[test]
    fn classes_do_not_suppress_each_other() {
        let boxes = [
            BBox::new(0.0, 0.0, 10.0, 10.0),
            BBox::new(0.0, 0.0, 10.0, 10.0),
        ];
        let scores = [0.9, 0.8];
        assert_eq!(
            per_class_nms(&boxes, &scores, &[0, 1], 0.45, 200),
            vec![0, 1]
        );
        assert_eq!(per_class_nms(&boxes, &scores, &[0, 0], 0.45, 200), vec![0]);
    }
}
