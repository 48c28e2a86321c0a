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
///
/// Each map is read channel by channel along its rows (one contiguous plane per class or
/// regression term), not prior by prior across the planes, and written straight to its place;
/// the arithmetic per prior is the same (max, then the exponentials and their sum in class
/// order), so the values are too, bit for bit.
pub fn heads_to_priors(
    maps: &[RawMap<'_>],
    anchors: usize,
    classes: usize,
) -> (Vec<f32>, Vec<f32>) {
    let total: usize = maps.iter().map(|m| m.rows * m.cols * anchors).sum();
    let mut probs = vec![0f32; total * classes];
    let mut reg = vec![0f32; total * 6];
    let mut first = 0;
    // per cell of one anchor: the running maximum, then the sum of the exponentials
    let mut max = Vec::new();
    let mut sum = Vec::new();
    for m in maps {
        let hw = m.rows * m.cols;
        assert_eq!(m.conf.len(), anchors * classes * hw, "conf map size");
        assert_eq!(m.loc.len(), anchors * 6 * hw, "loc map size");
        let out = |cell: usize, a: usize| first + cell * anchors + a;
        for a in 0..anchors {
            let plane = |j: usize| &m.conf[(a * classes + j) * hw..(a * classes + j + 1) * hw];
            max.clear();
            max.resize(hw, f32::NEG_INFINITY);
            for j in 0..classes {
                for (mx, &l) in max.iter_mut().zip(plane(j)) {
                    *mx = mx.max(l);
                }
            }
            sum.clear();
            sum.resize(hw, 0.0);
            for j in 0..classes {
                for (cell, (&l, s)) in plane(j).iter().zip(sum.iter_mut()).enumerate() {
                    let e = (l - max[cell]).exp();
                    probs[out(cell, a) * classes + j] = e;
                    *s += e;
                }
            }
            for (cell, s) in sum.iter().enumerate() {
                let k = out(cell, a) * classes;
                for p in &mut probs[k..k + classes] {
                    *p /= s;
                }
            }
            for t in 0..6 {
                let plane = &m.loc[(a * 6 + t) * hw..(a * 6 + t + 1) * hw];
                for (cell, &v) in plane.iter().enumerate() {
                    reg[out(cell, a) * 6 + t] = v;
                }
            }
        }
        first += hw * anchors;
    }
    (probs, reg)
}

/// The prior-by-prior reading [`heads_to_priors`] replaces, kept as its reference in the tests.
#[cfg(test)]
fn heads_to_priors_reference(
    maps: &[RawMap<'_>],
    anchors: usize,
    classes: usize,
) -> (Vec<f32>, Vec<f32>) {
    let mut probs = Vec::new();
    let mut reg = Vec::new();
    let mut logits = vec![0f32; classes];
    for m in maps {
        let hw = m.rows * m.cols;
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
    fn equals_the_prior_by_prior_reading_bit_for_bit_on_several_maps() {
        // od320's six head sizes, 6 anchors, 5 classes, pseudo-random logits of a wide range
        let (anchors, classes) = (6, 5);
        let sizes = [(20, 40), (10, 20), (5, 10), (3, 5), (2, 3), (1, 2)];
        let mut x = 12345u32;
        let mut next = || {
            x = x.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
            (x >> 8) as f32 / (1u32 << 24) as f32 * 40.0 - 20.0
        };
        let data: Vec<(usize, usize, Vec<f32>, Vec<f32>)> = sizes
            .iter()
            .map(|&(r, c)| {
                let conf = (0..anchors * classes * r * c).map(|_| next()).collect();
                let loc = (0..anchors * 6 * r * c).map(|_| next()).collect();
                (r, c, conf, loc)
            })
            .collect();
        let maps: Vec<RawMap> = data
            .iter()
            .map(|(r, c, conf, loc)| RawMap {
                rows: *r,
                cols: *c,
                conf,
                loc,
            })
            .collect();
        let (p, r) = heads_to_priors(&maps, anchors, classes);
        let (pr, rr) = heads_to_priors_reference(&maps, anchors, classes);
        assert_eq!(p.len(), pr.len());
        assert!(p.iter().zip(&pr).all(|(a, b)| a.to_bits() == b.to_bits()));
        assert_eq!(r, rr);
    }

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
