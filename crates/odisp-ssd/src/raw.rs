//! From the network's raw per-map head outputs (NCHW, as burn's forward pass and an exported
//! ONNX graph both return them) to per-prior class probabilities and regressions, in the prior
//! order of [`crate::priors::PriorConfig::priors`]: map, row, column, anchor. Every engine decodes
//! through this one function, so that they decode identically.

/// One map's raw outputs for one image: `conf` is `[anchors * classes, h, w]` (classes including
/// background, first), `loc` is `[anchors * 6, h, w]`, both row-major.
pub struct RawMap<'a> {
    pub rows: usize,
    pub cols: usize,
    pub conf: &'a [f32],
    pub loc: &'a [f32],
}

/// Returns `(probs, regression)`: `priors x classes` softmax probabilities and `priors x 6`.
pub fn heads_to_priors(
    maps: &[RawMap<'_>],
    anchors: usize,
    classes: usize,
) -> (Vec<f32>, Vec<f32>) {
    let total: usize = maps.iter().map(|m| m.rows * m.cols * anchors).sum();
    let mut probs = Vec::with_capacity(total * classes);
    let mut reg = Vec::with_capacity(total * 6);
    let mut logits = vec![0f32; classes];
    for m in maps {
        let hw = m.rows * m.cols;
        assert_eq!(m.conf.len(), anchors * classes * hw, "conf map size");
        assert_eq!(m.loc.len(), anchors * 6 * hw, "loc map size");
        for cell in 0..hw {
            for a in 0..anchors {
                for (j, l) in logits.iter_mut().enumerate() {
                    *l = m.conf[(a * classes + j) * hw + cell];
                }
                let max = logits.iter().copied().fold(f32::NEG_INFINITY, f32::max);
                let mut sum = 0.0;
                for l in logits.iter_mut() {
                    *l = (*l - max).exp();
                    sum += *l;
                }
                probs.extend(logits.iter().map(|e| e / sum));
                for t in 0..6 {
                    reg.push(m.loc[(a * 6 + t) * hw + cell]);
                }
            }
        }
    }
    (probs, reg)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn layout_is_map_row_col_anchor() {
        // One 2x3 map, 2 anchors, 3 classes. conf value encodes (anchor, class, cell).
        let (rows, cols, anchors, classes) = (2, 3, 2, 3);
        let hw = rows * cols;
        let conf: Vec<f32> = (0..anchors * classes * hw)
            .map(|i| {
                let (ch, cell) = (i / hw, i % hw);
                let (a, j) = (ch / classes, ch % classes);
                // class 2 wins by a margin that depends on the cell and anchor
                if j == 2 {
                    (cell * 2 + a) as f32 * 0.1
                } else {
                    0.0
                }
            })
            .collect();
        let loc: Vec<f32> = (0..anchors * 6 * hw)
            .map(|i| (i / hw * 100 + i % hw) as f32)
            .collect();
        let (p, r) = heads_to_priors(
            &[RawMap {
                rows,
                cols,
                conf: &conf,
                loc: &loc,
            }],
            anchors,
            classes,
        );
        assert_eq!(p.len(), hw * anchors * classes);
        for cell in 0..hw {
            for a in 0..anchors {
                let k = cell * anchors + a;
                let s: f32 = p[k * 3..k * 3 + 3].iter().sum();
                assert!((s - 1.0).abs() < 1e-6);
                let z = (cell * 2 + a) as f32 * 0.1;
                let want = z.exp() / (2.0 + z.exp());
                assert!((p[k * 3 + 2] - want).abs() < 1e-6);
                for t in 0..6 {
                    assert_eq!(r[k * 6 + t], ((a * 6 + t) * 100 + cell) as f32);
                }
            }
        }
    }
}
