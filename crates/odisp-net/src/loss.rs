//! The MultiBox loss of SSD with the object-disparity terms: softmax cross-entropy with
//! hard-negative mining (3 negatives per positive) plus smooth-L1 on the six regression values
//! (`dx`, `dy` only where the object has a right box), both normalised by the number of positives.
//! A batch with no positives is normalised by 1 and still learns background from a few mined
//! negatives per image, so it never divides by zero.
//!
//! With [`Quality`] set, a positive prior's class target is soft: the matched class gets
//! `clamp((IoU - low) / (high - low), 0, 1)` and background the rest, where IoU is that of the
//! box the network predicts at this step against the object (off the graph). The score then
//! estimates how well the box is placed, so a small box that misses its object by a pixel or two
//! scores low instead of as high as a well-placed one; with `low + high = 1` a score of 0.5 means
//! an expected IoU of 0.5, the evaluation's match criterion.

use burn::tensor::activation::log_softmax;
use burn::tensor::{Device, Tensor, TensorData};
use odisp_ssd::{encoded_iou, Targets, Variances};

use crate::model::HeadOutput;

#[derive(Debug, Clone)]
pub struct LossConfig {
    /// Mined negatives per positive.
    pub neg_pos_ratio: f32,
    /// Negatives mined in an image without positives.
    pub min_negatives: usize,
    /// Weight of the dx term relative to the box terms.
    pub dx_weight: f32,
    /// Weight of the dy term.
    pub dy_weight: f32,
    /// IoU-aware class targets for positives (`None` = one-hot, SSD's original).
    pub quality: Option<Quality>,
}

/// Soft class targets from the predicted box's IoU: `clamp((iou - low) / (high - low), 0, 1)`.
#[derive(Debug, Clone)]
pub struct Quality {
    pub low: f32,
    pub high: f32,
    /// The encoding the regression outputs use (to decode them into boxes).
    pub variances: Variances,
}

impl Quality {
    pub fn target(&self, iou: f32) -> f32 {
        ((iou - self.low) / (self.high - self.low)).clamp(0.0, 1.0)
    }
}

impl Default for LossConfig {
    fn default() -> Self {
        LossConfig {
            neg_pos_ratio: 3.0,
            min_negatives: 8,
            dx_weight: 1.0,
            dy_weight: 1.0,
            quality: None,
        }
    }
}

pub struct Loss {
    /// The scalar to back-propagate.
    pub total: Tensor<1>,
    pub positives: usize,
    /// Mean IoU of the positives' predicted boxes (only computed with [`Quality`] targets).
    pub positive_iou: Option<f32>,
}

/// Per-prior scores `[N, P, classes]` and regressions `[N, P, 6]` from the raw NCHW head outputs,
/// in the prior order of `PriorConfig::priors` (map, row, column, anchor).
pub fn flatten_heads(outs: &[HeadOutput], anchors: usize) -> (Tensor<3>, Tensor<3>) {
    let mut confs = Vec::with_capacity(outs.len());
    let mut locs = Vec::with_capacity(outs.len());
    for o in outs {
        let [n, cc, h, w] = o.conf.dims();
        let classes = cc / anchors;
        confs.push(
            o.conf
                .clone()
                .permute([0, 2, 3, 1])
                .reshape([n, h * w * anchors, classes]),
        );
        locs.push(
            o.loc
                .clone()
                .permute([0, 2, 3, 1])
                .reshape([n, h * w * anchors, 6]),
        );
    }
    (Tensor::cat(confs, 1), Tensor::cat(locs, 1))
}

/// Smooth-L1 with beta 1: `0.5 d^2` below 1, `|d| - 0.5` above.
fn smooth_l1(d: Tensor<3>) -> Tensor<3> {
    let a = d.abs();
    let m = a.clone().clamp_max(1.0);
    m.clone() * m.clone() * 0.5 + (a - m)
}

/// Which priors enter the classification loss: every positive and the hardest negatives (by
/// background loss), `ratio * positives` of them per image (or `min_negatives` without positives);
/// priors the matcher marked `ignore` are never negatives.
pub fn mine_negatives(bg_loss: &[f32], targets: &[Targets], cfg: &LossConfig) -> Vec<f32> {
    let p = targets.first().map_or(0, |t| t.labels.len());
    let mut mask = vec![0f32; bg_loss.len()];
    for (b, t) in targets.iter().enumerate() {
        let off = b * p;
        let pos = t.positives();
        let mut neg: Vec<usize> = (0..p)
            .filter(|&i| t.labels[i] == 0 && !t.ignore.get(i).copied().unwrap_or(false))
            .collect();
        let k = if pos == 0 {
            cfg.min_negatives
        } else {
            (cfg.neg_pos_ratio * pos as f32).ceil() as usize
        }
        .min(neg.len());
        if k < neg.len() {
            neg.select_nth_unstable_by(k, |&x, &y| bg_loss[off + y].total_cmp(&bg_loss[off + x]));
        }
        for &i in &neg[..k] {
            mask[off + i] = 1.0;
        }
        for i in 0..p {
            if t.labels[i] > 0 {
                mask[off + i] = 1.0;
            }
        }
    }
    mask
}

/// The MultiBox loss for one batch. `targets[b]` holds the matched priors of image `b`.
pub fn multibox_loss(
    outs: &[HeadOutput],
    targets: &[Targets],
    anchors: usize,
    cfg: &LossConfig,
    device: &Device,
) -> Loss {
    let (conf, loc) = flatten_heads(outs, anchors);
    let [n, p, classes] = conf.dims();
    assert_eq!(targets.len(), n, "one target set per image");
    let logp = log_softmax(conf, 2);

    // Background loss for mining, off the graph.
    let bg: Vec<f32> = logp
        .clone()
        .detach()
        .narrow(2, 0, 1)
        .neg()
        .into_data()
        .try_to_vec::<f32>()
        .expect("f32 background loss");
    let mask = mine_negatives(&bg, targets, cfg);
    let pred: Option<Vec<f32>> = cfg.quality.as_ref().map(|_| {
        loc.clone()
            .detach()
            .into_data()
            .try_to_vec::<f32>()
            .expect("f32 regressions")
    });
    let mut iou_sum = 0f64;

    let mut onehot = vec![0f32; n * p * classes];
    let mut weights = vec![0f32; n * p * 6];
    let mut target_reg = vec![0f32; n * p * 6];
    let mut positives = 0;
    for (b, t) in targets.iter().enumerate() {
        assert_eq!(t.labels.len(), p, "targets cover every prior");
        for i in 0..p {
            let k = b * p + i;
            let label = t.labels[i] as usize;
            onehot[k * classes + label] = 1.0;
            if label > 0 {
                positives += 1;
                if let (Some(q), Some(pred)) = (&cfg.quality, &pred) {
                    let a: [f32; 6] = pred[k * 6..k * 6 + 6].try_into().expect("six values");
                    let iou = encoded_iou(&a, &t.regression[i], &q.variances);
                    iou_sum += iou as f64;
                    let soft = q.target(iou);
                    onehot[k * classes + label] = soft;
                    onehot[k * classes] = 1.0 - soft;
                }
                weights[k * 6..k * 6 + 4].fill(1.0);
                if t.has_disparity[i] {
                    weights[k * 6 + 4] = cfg.dx_weight;
                    weights[k * 6 + 5] = cfg.dy_weight;
                }
                target_reg[k * 6..k * 6 + 6].copy_from_slice(&t.regression[i]);
            }
        }
    }
    let norm = positives.max(1) as f32;
    let onehot = Tensor::<3>::from_data(TensorData::new(onehot, [n, p, classes]), device);
    let mask = Tensor::<2>::from_data(TensorData::new(mask, [n, p]), device);
    let ce = (logp * onehot).sum_dim(2).reshape([n, p]).neg();
    let conf_loss = (ce * mask).sum() / norm;

    let weights = Tensor::<3>::from_data(TensorData::new(weights, [n, p, 6]), device);
    let target_reg = Tensor::<3>::from_data(TensorData::new(target_reg, [n, p, 6]), device);
    let loc_loss = (smooth_l1(loc - target_reg) * weights).sum() / norm;
    Loss {
        total: conf_loss + loc_loss,
        positives,
        positive_iou: cfg
            .quality
            .as_ref()
            .map(|_| (iou_sum / positives.max(1) as f64) as f32),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn t(labels: Vec<u32>) -> Targets {
        let n = labels.len();
        Targets {
            labels,
            regression: vec![[0.0; 6]; n],
            has_disparity: vec![true; n],
            ignore: vec![false; n],
        }
    }

    #[test]
    fn mining_keeps_positives_and_the_hardest_negatives() {
        let bg = vec![
            0.1, 0.9, 0.5, 0.2, 0.8, 0.3, /* image 2 */ 0.1, 0.2, 0.3, 0.4, 0.5, 0.6,
        ];
        let cfg = LossConfig {
            neg_pos_ratio: 2.0,
            min_negatives: 1,
            ..LossConfig::default()
        };
        let m = mine_negatives(&bg, &[t(vec![0, 0, 1, 0, 0, 0]), t(vec![0; 6])], &cfg);
        // image 1: positive at 2, hardest two negatives 1 (0.9) and 4 (0.8)
        assert_eq!(&m[..6], &[0.0, 1.0, 1.0, 0.0, 1.0, 0.0]);
        // image 2: no positives -> min_negatives = 1 -> the hardest (index 5)
        assert_eq!(&m[6..], &[0.0, 0.0, 0.0, 0.0, 0.0, 1.0]);
    }

    #[test]
    fn ignored_priors_are_never_mined() {
        let bg = vec![0.1, 0.9, 0.5, 0.2, 0.8, 0.3];
        let mut targets = t(vec![0, 0, 1, 0, 0, 0]);
        targets.ignore[1] = true; // the hardest negative is a near-miss of the object
        let cfg = LossConfig {
            neg_pos_ratio: 2.0,
            ..LossConfig::default()
        };
        let m = mine_negatives(&bg, &[targets], &cfg);
        assert_eq!(m, vec![0.0, 0.0, 1.0, 0.0, 1.0, 1.0]);
    }

    #[test]
    fn smooth_l1_matches_its_definition() {
        let d = Tensor::<3>::from_data(
            TensorData::new(vec![-3.0f32, -0.5, 0.0, 0.25, 1.0, 2.5], [1, 1, 6]),
            &Device::flex(),
        );
        let v: Vec<f32> = smooth_l1(d).into_data().try_to_vec::<f32>().unwrap();
        let want = [2.5, 0.125, 0.0, 0.03125, 0.5, 2.0];
        for (a, b) in v.iter().zip(want) {
            assert!((a - b).abs() < 1e-6, "{v:?}");
        }
    }

    /// One image, one map of 1x1 cells with one anchor, two classes + background: prior 0 is a
    /// positive of class 1, prior 1 a negative (mined: ratio 1).
    fn two_prior_loss(pred_cx: f32, quality: Option<Quality>) -> (f32, Option<f32>) {
        let dev = Device::flex();
        // conf [1, 3, 1, 2]: logits per prior (bg, class 1, class 2)
        let logits = [0.2f32, 1.0, -0.5, /* prior 1 */ 2.0, 0.1, 0.3];
        let mut conf = vec![0f32; 6];
        let mut loc = vec![0f32; 12];
        for prior in 0..2 {
            for c in 0..3 {
                conf[c * 2 + prior] = logits[prior * 3 + c];
            }
        }
        loc[0] = pred_cx; // prior 0, t_cx
        let outs = [HeadOutput {
            conf: Tensor::<4>::from_data(TensorData::new(conf, [1, 3, 1, 2]), &dev),
            loc: Tensor::<4>::from_data(TensorData::new(loc, [1, 6, 1, 2]), &dev),
        }];
        let mut targets = t(vec![1, 0]);
        targets.has_disparity = vec![false; 2];
        let cfg = LossConfig {
            neg_pos_ratio: 1.0,
            quality,
            ..LossConfig::default()
        };
        let l = multibox_loss(&outs, &[targets], 1, &cfg, &dev);
        (l.total.into_scalar(), l.positive_iou)
    }

    fn log_softmax_of(x: [f32; 3]) -> [f32; 3] {
        let m = x.iter().cloned().fold(f32::MIN, f32::max);
        let z: f32 = x.iter().map(|v| (v - m).exp()).sum::<f32>().ln() + m;
        [x[0] - z, x[1] - z, x[2] - z]
    }

    #[test]
    fn quality_targets_soften_the_class_target_of_a_misplaced_box() {
        let q = || Quality {
            low: 0.25,
            high: 0.75,
            variances: Variances::default(),
        };
        let p0 = log_softmax_of([0.2, 1.0, -0.5]);
        let p1 = log_softmax_of([2.0, 0.1, 0.3]);
        // t_cx = 5: the box is half a prior width off, IoU 1/3, smooth-L1 5 - 0.5 = 4.5
        let soft = (1.0f32 / 3.0 - 0.25) / 0.5;
        let want = -(soft * p0[1] + (1.0 - soft) * p0[0]) - p1[0] + 4.5;
        let (got, iou) = two_prior_loss(5.0, Some(q()));
        assert!((got - want).abs() < 1e-4, "{got} vs {want}");
        assert!((iou.unwrap() - 1.0 / 3.0).abs() < 1e-5);
        // one-hot (no quality): the full class-1 target whatever the box
        let (plain, iou) = two_prior_loss(5.0, None);
        assert!((plain - (-p0[1] - p1[0] + 4.5)).abs() < 1e-4 && iou.is_none());
        // a perfectly placed box keeps the one-hot target
        let (exact, iou) = two_prior_loss(0.0, Some(q()));
        assert!((exact - (-p0[1] - p1[0])).abs() < 1e-4 && iou == Some(1.0));
    }
}
