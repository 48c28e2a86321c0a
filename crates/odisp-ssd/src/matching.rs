//! Matching priors to ground truth, as SSD does: every prior whose IoU with a ground-truth left box
//! is at least the threshold (0.5) is a positive for the best such box, and each ground truth also
//! claims its single best prior (so that no object goes unmatched). Everything else is background.

use crate::encode::{encode, Variances};
use crate::priors::Prior;
use odisp_core::BBox;

/// One ground-truth object as training sees it: class index (0-based, without background),
/// left box and optional disparity.
#[derive(Debug, Clone, PartialEq)]
pub struct TrainObject {
    pub class: usize,
    pub left: BBox,
    pub disparity: Option<(f32, f32)>,
}

/// Targets for every prior.
#[derive(Debug, Clone, PartialEq)]
pub struct Targets {
    /// 0 = background, `c + 1` = class `c`.
    pub labels: Vec<u32>,
    /// Encoded `(cx, cy, w, h, dx, dy)` per prior (zeros for background).
    pub regression: Vec<[f32; 6]>,
    /// Whether the matched object has a disparity (dx, dy count in the loss).
    pub has_disparity: Vec<bool>,
    /// Priors that are neither positive nor negative: unmatched, but overlapping an object by at
    /// least half its best prior's IoU, that floor capped at `ignore_cap` (0.4 in
    /// [`match_priors`]; 0 turns the zone off). Mining must not pick them as negatives:
    /// for small objects they look just like the one matched prior beside them, and teaching them
    /// as background contradicts the positive.
    pub ignore: Vec<bool>,
}

impl Targets {
    pub fn positives(&self) -> usize {
        self.labels.iter().filter(|&&l| l > 0).count()
    }
}

/// The cap of the ignore zone's floor in models trained before it was configurable.
pub const DEFAULT_IGNORE_CAP: f32 = 0.4;

pub fn match_priors(
    priors: &[Prior],
    objects: &[TrainObject],
    iou_threshold: f32,
    v: &Variances,
) -> Targets {
    match_priors_relative(priors, objects, iou_threshold, 1.0, DEFAULT_IGNORE_CAP, v)
}

/// Like [`match_priors`], and also positive: every prior whose IoU with an object reaches
/// `relative` times that object's best prior IoU (`relative` = 1 keeps only the best). The
/// priors fit the grid coarsely (at od320 a typical object's best IoU is about 0.45 and 65 % of
/// objects over 32 px have no prior at 0.5), so with the fixed threshold alone an object gets one
/// positive; a relative rule gives each object its few nearest priors, as ATSS does.
/// Unmatched priors overlapping an object by at least `min(0.5 * best IoU, ignore_cap)` are
/// ignored (neither positive nor negative); `ignore_cap` 0 makes every unmatched prior a negative.
pub fn match_priors_relative(
    priors: &[Prior],
    objects: &[TrainObject],
    iou_threshold: f32,
    relative: f32,
    ignore_cap: f32,
    v: &Variances,
) -> Targets {
    let n = priors.len();
    let mut labels = vec![0u32; n];
    let mut regression = vec![[0f32; 6]; n];
    let mut has_disparity = vec![false; n];
    let mut ignore = vec![false; n];
    if objects.is_empty() {
        return Targets {
            labels,
            regression,
            has_disparity,
            ignore,
        };
    }
    let pboxes: Vec<BBox> = priors.iter().map(Prior::to_box).collect();
    // best object per prior
    let mut best_obj = vec![(usize::MAX, 0f32); n];
    // best prior per object
    let mut best_prior = vec![(usize::MAX, -1f32); objects.len()];
    for (i, pb) in pboxes.iter().enumerate() {
        for (j, o) in objects.iter().enumerate() {
            let iou = pb.iou(&o.left);
            if iou > best_obj[i].1 {
                best_obj[i] = (j, iou);
            }
            if iou > best_prior[j].1 {
                best_prior[j] = (i, iou);
            }
        }
    }
    let mut assigned: Vec<Option<usize>> = best_obj
        .iter()
        .map(|&(j, iou)| (j != usize::MAX && iou >= iou_threshold).then_some(j))
        .collect();
    if relative < 1.0 {
        for (a, &(j, iou)) in assigned.iter_mut().zip(&best_obj) {
            if a.is_none() && j != usize::MAX && iou > 0.0 && iou >= relative * best_prior[j].1 {
                *a = Some(j);
            }
        }
    }
    for (j, &(i, _)) in best_prior.iter().enumerate() {
        if i != usize::MAX {
            assigned[i] = Some(j);
        }
    }
    for (i, pb) in pboxes.iter().enumerate() {
        if assigned[i].is_some() {
            continue;
        }
        ignore[i] = objects.iter().enumerate().any(|(j, o)| {
            let floor = (0.5 * best_prior[j].1).min(ignore_cap);
            floor > 0.0 && pb.iou(&o.left) >= floor
        });
    }
    for (i, a) in assigned.iter().enumerate() {
        if let Some(j) = *a {
            let o = &objects[j];
            labels[i] = o.class as u32 + 1;
            let (dx, dy) = o.disparity.unwrap_or((0.0, 0.0));
            regression[i] = encode(&priors[i], &o.left, dx, dy, v);
            has_disparity[i] = o.disparity.is_some();
        }
    }
    Targets {
        labels,
        regression,
        has_disparity,
        ignore,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::encode::decode;
    use crate::preset::Preset;
    use crate::priors::PriorConfig;

    #[test]
    fn every_object_gets_a_prior_and_targets_decode_back() {
        let priors = PriorConfig::for_preset(&Preset::od320()).priors();
        let v = Variances::default();
        let objs = vec![
            TrainObject {
                class: 0,
                left: BBox::new(114.0, 60.0, 174.0, 100.0),
                disparity: Some((12.0, 0.5)),
            },
            // tiny and oddly shaped: no prior reaches IoU 0.5, the best prior is forced
            TrainObject {
                class: 2,
                left: BBox::new(10.0, 10.0, 13.0, 30.0),
                disparity: None,
            },
        ];
        let t = match_priors(&priors, &objs, 0.5, &v);
        for (j, o) in objs.iter().enumerate() {
            let mine: Vec<usize> = (0..priors.len())
                .filter(|&i| t.labels[i] == o.class as u32 + 1)
                .collect();
            assert!(!mine.is_empty(), "object {j} unmatched");
            for &i in &mine {
                let (b, dx, _) = decode(&priors[i], &t.regression[i], &v);
                assert!((b.x0 - o.left.x0).abs() < 1e-3 && (b.y1 - o.left.y1).abs() < 1e-3);
                assert_eq!(t.has_disparity[i], o.disparity.is_some());
                if o.disparity.is_some() {
                    assert!((dx - 12.0).abs() < 1e-3);
                }
            }
        }
        // every prior with IoU >= 0.5 is positive, plus the forced best prior of each object
        let over: usize = (0..priors.len())
            .filter(|&i| objs.iter().any(|o| priors[i].to_box().iou(&o.left) >= 0.5))
            .count();
        assert!(over >= 1);
        assert!(
            t.positives() >= over && t.positives() <= over + objs.len(),
            "{} positives, {over} over 0.5",
            t.positives()
        );
        let empty = match_priors(&priors, &[], 0.5, &v);
        assert_eq!(empty.positives(), 0);
        assert!(!empty.ignore.iter().any(|&x| x));
        // the small object's neighbours are ignored, never positive and ignored at once
        let ignored: Vec<usize> = (0..priors.len()).filter(|&i| t.ignore[i]).collect();
        assert!(!ignored.is_empty());
        assert!(ignored.iter().all(|&i| t.labels[i] == 0));
        let small = &objs[1].left;
        assert!(ignored.iter().any(|&i| priors[i].to_box().iou(small) > 0.0));
    }

    #[test]
    fn relative_rule_gives_each_object_its_nearest_priors() {
        let priors = PriorConfig::for_preset(&Preset::od320()).priors();
        let v = Variances::default();
        let objs = vec![
            TrainObject {
                class: 0,
                left: BBox::new(101.0, 52.0, 141.0, 80.0),
                disparity: Some((9.0, 0.0)),
            },
            TrainObject {
                class: 1,
                left: BBox::new(200.0, 60.0, 206.0, 78.0),
                disparity: Some((3.0, 0.0)),
            },
        ];
        let strict = match_priors(&priors, &objs, 0.5, &v);
        let rel = match_priors_relative(&priors, &objs, 0.5, 0.7, DEFAULT_IGNORE_CAP, &v);
        for (j, o) in objs.iter().enumerate() {
            let best = priors
                .iter()
                .map(|p| p.to_box().iou(&o.left))
                .fold(0f32, f32::max);
            let mine: Vec<usize> = (0..priors.len())
                .filter(|&i| rel.labels[i] == o.class as u32 + 1)
                .collect();
            let strict_n = (0..priors.len())
                .filter(|&i| strict.labels[i] == o.class as u32 + 1)
                .count();
            assert!(
                mine.len() > strict_n,
                "object {j}: {} vs {strict_n}",
                mine.len()
            );
            for &i in &mine {
                let iou = priors[i].to_box().iou(&o.left);
                assert!(
                    iou >= 0.7 * best - 1e-6,
                    "object {j}: iou {iou} best {best}"
                );
                let (b, dx, _) = decode(&priors[i], &rel.regression[i], &v);
                assert!(
                    (b.x0 - o.left.x0).abs() < 1e-3 && (dx - o.disparity.unwrap().0).abs() < 1e-3
                );
                assert!(!rel.ignore[i]);
            }
        }
    }

    #[test]
    fn ignore_cap_bounds_the_ignore_zone_and_zero_turns_it_off() {
        let priors = PriorConfig::for_preset(&Preset::od320()).priors();
        let v = Variances::default();
        let objs = vec![TrainObject {
            class: 0,
            left: BBox::new(101.0, 52.0, 141.0, 80.0),
            disparity: Some((9.0, 0.0)),
        }];
        let best = priors
            .iter()
            .map(|p| p.to_box().iou(&objs[0].left))
            .fold(0f32, f32::max);
        let wide = match_priors_relative(&priors, &objs, 0.5, 0.7, DEFAULT_IGNORE_CAP, &v);
        let low = match_priors_relative(&priors, &objs, 0.5, 0.7, 0.2, &v);
        let off = match_priors_relative(&priors, &objs, 0.5, 0.7, 0.0, &v);
        // the positives do not depend on the cap
        assert_eq!(wide.labels, low.labels);
        assert_eq!(wide.labels, off.labels);
        let ignored = |t: &Targets| -> Vec<f32> {
            (0..priors.len())
                .filter(|&i| t.ignore[i])
                .map(|i| priors[i].to_box().iou(&objs[0].left))
                .collect()
        };
        let (w, n) = (ignored(&wide), ignored(&low));
        assert!(
            !w.is_empty() && n.len() > w.len(),
            "{} vs {}",
            n.len(),
            w.len()
        );
        let floor_w = (0.5 * best).min(DEFAULT_IGNORE_CAP);
        assert!(w.iter().all(|&iou| iou >= floor_w - 1e-6));
        assert!(n.iter().all(|&iou| iou >= 0.2 - 1e-6));
        assert!(n.iter().any(|&iou| iou < floor_w));
        assert!(!off.ignore.iter().any(|&x| x));
    }
}
