//! From per-prior class probabilities and regressions to detections: decode each prior, keep the
//! classes above the score threshold, per-class hard NMS (IoU 0.45, 200 candidates), cap the total.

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
}

impl Default for DecodeConfig {
    fn default() -> Self {
        DecodeConfig {
            score_threshold: 0.5,
            nms_iou: 0.45,
            candidates: 200,
            max_detections: 100,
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
        for k in nms(&boxes, &scores, cfg.nms_iou, cfg.candidates) {
            let (_, dx, dy) = decoded[k];
            if !boxes[k].is_valid() {
                continue;
            }
            let right = right_box_from_disparity(&boxes[k], dx, dy).clip(eye_w, eye_h);
            out.push(Detection {
                class: name.clone(),
                score: scores[k],
                left: boxes[k],
                right: if right.is_valid() { right } else { boxes[k] },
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::encode::encode;
    use crate::preset::Preset;
    use crate::priors::PriorConfig;

    #[test]
    fn decodes_encoded_targets_and_suppresses_duplicates() {
        let priors = PriorConfig::for_preset(&Preset::od320()).priors();
        let v = Variances::default();
        let names = vec!["car".to_string(), "pedestrian".to_string()];
        let nc = 3;
        let mut probs = vec![0f32; priors.len() * nc];
        let mut reg = vec![0f32; priors.len() * 6];
        for i in 0..priors.len() {
            probs[i * nc] = 1.0;
        }
        let gt = BBox::new(100.0, 60.0, 160.0, 100.0);
        // three priors all pointing at the same car, different scores
        let near: Vec<usize> = (0..priors.len())
            .filter(|&i| priors[i].to_box().iou(&gt) > 0.15)
            .take(3)
            .collect();
        assert_eq!(near.len(), 3);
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
}
