//! From per-prior class probabilities and regressions to detections: decode each prior, keep the
//! classes above the score threshold, per-class hard NMS (IoU 0.45, 200 candidates), cap the total.
//!
//! Box voting (`vote_iou > 0`): after NMS each kept detection's left box becomes the
//! score-weighted mean over the same class's decoded priors that overlap it by IoU >= `vote_iou`
//! and score at least `vote_floor` (itself included). Several priors usually predict one object;
//! their mean is less noisy than the single best, which matters most for small boxes, where a
//! pixel decides IoU 0.5. dx and dy stay the kept prior's own: a low-scoring voter's dx may never
//! have been trained (priors beside an object that the matcher left out), and averaging dx that
//! way cost the two-image overfit test 0.03 -> 0.76 px. The voters do not depend on the score
//! threshold (a fixed floor), so a detection is the same whatever threshold it is reported at.

use crate::encode::{decode as decode_one, Variances};
use crate::priors::Prior;
use odisp_core::detection::Detection;
use odisp_core::disparity::right_box_from_disparity;
use odisp_core::nms::nms;
use odisp_core::BBox;

#[derive(Debug, Clone)]
pub struct DecodeConfig {
    pub score_threshold: f32,
    pub nms_iou: f32,
    pub candidates: usize,
    pub max_detections: usize,
    /// Box voting's overlap (0 = off; default 0.5, chosen on the validation split).
    pub vote_iou: f32,
    /// Smallest score of a voter.
    pub vote_floor: f32,
}

impl Default for DecodeConfig {
    fn default() -> Self {
        DecodeConfig {
            score_threshold: 0.5,
            nms_iou: 0.45,
            candidates: 200,
            max_detections: 100,
            vote_iou: 0.5,
            vote_floor: 0.1,
        }
    }
}

/// `probs`: `priors.len() x (classes + 1)` softmax probabilities, background first.
/// `regression`: `priors.len() x 6`. Boxes are in left-eye pixels of the network input, clipped.
pub fn decode_detections(
    priors: &[Prior],
    probs: &[f32],
    regression: &[f32],
    class_names: &[String],
    eye_w: f32,
    eye_h: f32,
    v: &Variances,
    cfg: &DecodeConfig,
) -> Vec<Detection> {
    let nc = class_names.len() + 1;
    assert_eq!(probs.len(), priors.len() * nc, "probabilities per prior");
    assert_eq!(regression.len(), priors.len() * 6, "regressions per prior");
    let mut out = Vec::new();
    for (c, name) in class_names.iter().enumerate() {
        let mut idx: Vec<usize> = (0..priors.len())
            .filter(|&i| probs[i * nc + c + 1] >= cfg.score_threshold)
            .collect();
        if idx.is_empty() {
            continue;
        }
        idx.sort_by(|&a, &b| probs[b * nc + c + 1].total_cmp(&probs[a * nc + c + 1]));
        idx.truncate(cfg.candidates);
        let decoded: Vec<(BBox, f32, f32)> = idx
            .iter()
            .map(|&i| {
                let t: [f32; 6] = regression[i * 6..i * 6 + 6].try_into().expect("six values");
                decode_one(&priors[i], &t, v)
            })
            .collect();
        let boxes: Vec<BBox> = decoded.iter().map(|d| d.0.clip(eye_w, eye_h)).collect();
        let scores: Vec<f32> = idx.iter().map(|&i| probs[i * nc + c + 1]).collect();
        let voters: Vec<(BBox, f32)> = if cfg.vote_iou > 0.0 {
            (0..priors.len())
                .filter(|&i| probs[i * nc + c + 1] >= cfg.vote_floor)
                .map(|i| {
                    let t: [f32; 6] = regression[i * 6..i * 6 + 6].try_into().expect("six values");
                    (
                        decode_one(&priors[i], &t, v).0.clip(eye_w, eye_h),
                        probs[i * nc + c + 1],
                    )
                })
                .filter(|v| v.0.is_valid())
                .collect()
        } else {
            Vec::new()
        };
        for k in nms(&boxes, &scores, cfg.nms_iou, cfg.candidates) {
            let (_, dx, dy) = decoded[k];
            if !boxes[k].is_valid() {
                continue;
            }
            let left = if cfg.vote_iou > 0.0 {
                vote((boxes[k], scores[k]), &voters, cfg.vote_iou, cfg.vote_floor)
            } else {
                boxes[k]
            };
            let right = right_box_from_disparity(&left, dx, dy).clip(eye_w, eye_h);
            out.push(Detection {
                class: name.clone(),
                score: scores[k],
                left,
                right: if right.is_valid() { right } else { left },
                dx,
                dy,
                dx_net: None,
                dy_net: None,
                distance_m: None,
            });
        }
    }
    out.sort_by(|a, b| b.score.total_cmp(&a.score));
    out.truncate(cfg.max_detections);
    out
}

/// The score-weighted mean of `kept` and the `voters` overlapping it by IoU >= `iou` (`kept`
/// counts once: a voter equal to it with a score above `floor` is itself).
fn vote(kept: (BBox, f32), voters: &[(BBox, f32)], iou: f32, floor: f32) -> BBox {
    let (kb, ks) = kept;
    // the kept box is among the voters when its score reaches the floor; add it otherwise
    let mut acc = [0f64; 5];
    if ks < floor {
        let s = ks as f64;
        acc = [
            s * kb.x0 as f64,
            s * kb.y0 as f64,
            s * kb.x1 as f64,
            s * kb.y1 as f64,
            s,
        ];
    }
    for (b, s) in voters {
        if b.iou(&kb) >= iou {
            let s = *s as f64;
            for (a, x) in acc.iter_mut().zip([b.x0, b.y0, b.x1, b.y1]) {
                *a += s * x as f64;
            }
            acc[4] += s;
        }
    }
    if acc[4] <= 0.0 {
        return kb;
    }
    let m = |i: usize| (acc[i] / acc[4]) as f32;
    BBox::new(m(0), m(1), m(2), m(3))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::encode::encode;
    use crate::preset::Preset;
    use crate::priors::PriorConfig;

    /// Probabilities saying background everywhere and zero regressions, for `nc` outputs per prior.
    fn all_background(priors: &[Prior], nc: usize) -> (Vec<f32>, Vec<f32>) {
        let mut probs = vec![0f32; priors.len() * nc];
        for i in 0..priors.len() {
            probs[i * nc] = 1.0;
        }
        (probs, vec![0f32; priors.len() * 6])
    }

    /// The first `n` priors overlapping `gt` by more than `min_iou` (asserts there are `n`).
    fn priors_near(priors: &[Prior], gt: &BBox, min_iou: f32, n: usize) -> Vec<usize> {
        let near: Vec<usize> = (0..priors.len())
            .filter(|&i| priors[i].to_box().iou(gt) > min_iou)
            .take(n)
            .collect();
        assert_eq!(near.len(), n);
        near
    }

    #[test]
    fn decodes_encoded_targets_and_suppresses_duplicates() {
        let priors = PriorConfig::for_preset(&Preset::od320()).priors();
        let v = Variances::default();
        let names = vec!["car".to_string(), "pedestrian".to_string()];
        let nc = 3;
        let (mut probs, mut reg) = all_background(&priors, nc);
        let gt = BBox::new(100.0, 60.0, 160.0, 100.0);
        // three priors all pointing at the same car, different scores
        let near = priors_near(&priors, &gt, 0.15, 3);
        for (k, &i) in near.iter().enumerate() {
            probs[i * nc] = 0.1;
            probs[i * nc + 1] = 0.9 - 0.1 * k as f32;
            reg[i * 6..i * 6 + 6].copy_from_slice(&encode(&priors[i], &gt, 14.0, 0.0, &v));
        }
        let d = decode_detections(
            &priors,
            &probs,
            &reg,
            &names,
            320.0,
            160.0,
            &v,
            &DecodeConfig::default(),
        );
        assert_eq!(d.len(), 1);
        assert_eq!(d[0].class, "car");
        assert!((d[0].score - 0.9).abs() < 1e-6);
        assert!((d[0].left.x0 - 100.0).abs() < 1e-3 && (d[0].dx - 14.0).abs() < 1e-3);
        assert!((d[0].right.x0 - 86.0).abs() < 1e-3);
    }

    #[test]
    fn box_voting_averages_the_overlapping_priors_by_score() {
        let kept = (BBox::new(10.0, 10.0, 20.0, 20.0), 0.8);
        let voters = [
            kept,
            (BBox::new(12.0, 10.0, 22.0, 20.0), 0.4), // IoU 0.67: votes
            (BBox::new(18.0, 10.0, 28.0, 20.0), 0.9), // IoU 0.11: does not
        ];
        let b = vote(kept, &voters, 0.5, 0.1);
        // (0.8 * 10 + 0.4 * 12) / 1.2 = 10.667
        assert!(
            (b.x0 - 10.6667).abs() < 1e-3 && (b.x1 - 20.6667).abs() < 1e-3,
            "{b:?}"
        );
        assert!((b.y0 - 10.0).abs() < 1e-5 && (b.y1 - 20.0).abs() < 1e-5);
        // a kept box under the floor is not among the voters: it still counts once
        let low = (BBox::new(10.0, 10.0, 20.0, 20.0), 0.05);
        let b = vote(low, &voters[1..], 0.5, 0.1);
        let want = (0.05 * 10.0 + 0.4 * 12.0) / 0.45;
        assert!((b.x0 - want).abs() < 1e-3, "{b:?}");
        // nothing overlapping: unchanged
        assert_eq!(vote(kept, &voters[2..], 0.5, 0.1), kept.0);
    }

    #[test]
    fn decoding_with_votes_does_not_depend_on_the_score_threshold() {
        let priors = PriorConfig::for_preset(&Preset::od320()).priors();
        let v = Variances::default();
        let names = vec!["car".to_string()];
        let nc = 2;
        let (mut probs, mut reg) = all_background(&priors, nc);
        let gt = BBox::new(100.0, 60.0, 160.0, 100.0);
        let near = priors_near(&priors, &gt, 0.3, 4);
        // four priors on the car, boxes off by -3, -1, +1, +3 px in x, scores 0.9 .. 0.3
        for (k, &i) in near.iter().enumerate() {
            let s = 0.9 - 0.2 * k as f32;
            probs[i * nc] = 1.0 - s;
            probs[i * nc + 1] = s;
            let off = [-3.0, 1.0, -1.0, 3.0][k];
            let b = gt.translate(off, 0.0);
            reg[i * 6..i * 6 + 6].copy_from_slice(&encode(&priors[i], &b, 14.0 + off, 0.0, &v));
        }
        let run = |threshold: f32, vote_iou: f32| {
            let cfg = DecodeConfig {
                score_threshold: threshold,
                vote_iou,
                ..DecodeConfig::default()
            };
            decode_detections(&priors, &probs, &reg, &names, 320.0, 160.0, &v, &cfg)
        };
        let plain = run(0.5, 0.0);
        assert_eq!(plain.len(), 1);
        assert!((plain[0].left.x0 - 97.0).abs() < 1e-3); // the best prior's box, 3 px off
        let voted = run(0.5, 0.5);
        // (0.9 * -3 + 0.7 * 1 + 0.5 * -1 + 0.3 * 3) / 2.4 = -0.667 px
        assert_eq!(voted.len(), 1);
        assert!(
            (voted[0].left.x0 - (100.0 - 0.6667)).abs() < 1e-2,
            "{:?}",
            voted[0]
        );
        // dx stays the kept prior's own (14 - 3); the right box follows the voted left box
        assert!((voted[0].dx - 11.0).abs() < 1e-3);
        assert!((voted[0].right.x0 - (voted[0].left.x0 - 11.0)).abs() < 1e-3);
        assert_eq!(voted[0].score, plain[0].score);
        // a threshold low enough to report every prior gives the same top detection
        let low = run(0.05, 0.5);
        assert_eq!(low[0].left, voted[0].left);
    }
}
