//! A model's dx regression moved to another encoding (`Variances::dx_unit`), exactly.
//!
//! The network regresses `t_dx = dx / scale`, where `scale` is `0.2 * prior width` (`dx_unit =
//! 0`) or a fixed number of pixels (`dx_unit > 0`; `odisp_ssd::encode`). A from-scratch stage
//! trains with the first (an untrained network's dx errors in pixels swamp its class terms), the
//! fine-tune stages with the second. The dx output of anchor `a` on head `k` is one row of that
//! head's last 1x1 convolution, and every prior of that head and anchor has the same width, so
//! multiplying the row (weights and bias) by `old scale / new scale` makes the network predict the
//! same disparity in the new encoding: nothing else changes.

use burn::module::Param;
use odisp_ssd::encode::dx_scale;
use odisp_ssd::priors::PriorConfig;
use odisp_ssd::Variances;

use crate::class_map::{tensor, values};
use crate::model::OdSsd;

/// Position of dx among the six regression outputs of a prior (`cx, cy, w, h, dx, dy`).
const DX: usize = 4;

/// For each head and anchor, pixels of dx per unit of `t_dx` under `v` (every cell of a head has
/// the same priors, so the first cell's stand for all).
fn scales(priors: &PriorConfig, v: &Variances) -> Vec<Vec<f32>> {
    let all = priors.priors();
    let per_cell = priors.per_cell();
    let mut out = Vec::with_capacity(priors.maps.len());
    let mut first = 0;
    for &(rows, cols) in &priors.maps {
        out.push(
            all[first..first + per_cell]
                .iter()
                .map(|p| dx_scale(p, v))
                .collect(),
        );
        first += (rows * cols) as usize * per_cell;
    }
    out
}

/// `net` (trained with `from` on the prior layout `priors`) predicting the same disparities with
/// targets encoded as `to`.
///
/// # Errors
/// When the two encodings differ in more than `dx_unit`, or the layout does not match the
/// network's heads and anchors.
pub fn convert(
    mut net: OdSsd,
    priors: &PriorConfig,
    from: &Variances,
    to: &Variances,
) -> Result<OdSsd, String> {
    let same_but_dx_unit = Variances {
        dx_unit: to.dx_unit,
        ..*from
    };
    if same_but_dx_unit != *to {
        return Err(format!(
            "the box and dy encodings differ ({from:?} against {to:?}); only dx_unit can be converted"
        ));
    }
    if priors.maps.len() != net.heads.len() || priors.per_cell() != net.anchors {
        return Err(format!(
            "the prior layout has {} maps of {} priors per cell, the network {} heads of {} anchors",
            priors.maps.len(),
            priors.per_cell(),
            net.heads.len(),
            net.anchors
        ));
    }
    let (old, new) = (scales(priors, from), scales(priors, to));
    for (k, head) in net.heads.iter_mut().enumerate() {
        let factor: Vec<f32> = old[k].iter().zip(&new[k]).map(|(o, n)| o / n).collect();
        let w = head.loc.weight.val();
        let device = w.device();
        let dims = w.dims();
        let row = dims[1] * dims[2] * dims[3];
        let mut weights = values(w);
        for (a, f) in factor.iter().enumerate() {
            let r = a * 6 + DX;
            weights[r * row..(r + 1) * row]
                .iter_mut()
                .for_each(|v| *v *= f);
        }
        head.loc.weight = Param::from_tensor(tensor(weights, dims, &device));
        if let Some(b) = &head.loc.bias {
            let mut bias = values(b.val());
            for (a, f) in factor.iter().enumerate() {
                bias[a * 6 + DX] *= f;
            }
            let n = bias.len();
            head.loc.bias = Some(Param::from_tensor(tensor(bias, [n], &device)));
        }
    }
    Ok(net)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::loss::flatten_heads;
    use crate::model::NetConfig;
    use burn::tensor::{Device, Distribution, Tensor};
    use odisp_ssd::encode::decode;
    use odisp_ssd::preset::Preset;

    /// Decoded disparities, boxes and dy of every prior are the same before and after the
    /// conversion, both ways, and the dx outputs themselves did change.
    #[test]
    fn a_converted_network_predicts_the_same_disparities() {
        let preset = Preset::od320();
        let device = Device::flex();
        device.seed(11);
        let net = OdSsd::new(&NetConfig::new(preset.clone(), 2), &device);
        let priors = PriorConfig::for_preset(&preset);
        let relative = Variances::default();
        let pixels = Variances {
            dx_unit: 1.0,
            ..relative
        };
        let x = Tensor::<4>::random(
            [
                1,
                3,
                2 * preset.eye_height as usize,
                preset.eye_width as usize,
            ],
            Distribution::Normal(0.0, 1.0),
            &device,
        );
        let outputs = |net: &OdSsd| -> Vec<f32> {
            let (_, loc) = flatten_heads(&net.forward(x.clone()), net.anchors);
            loc.into_data().try_to_vec::<f32>().unwrap()
        };
        let before = outputs(&net);
        let converted = convert(net.clone(), &priors, &relative, &pixels).unwrap();
        let after = outputs(&converted);
        let back = outputs(&convert(converted, &priors, &pixels, &relative).unwrap());
        let all = priors.priors();
        assert_eq!(before.len(), all.len() * 6);
        let mut changed = 0;
        for (i, p) in all.iter().enumerate() {
            let t = |v: &[f32]| -> [f32; 6] { v[i * 6..i * 6 + 6].try_into().unwrap() };
            let (b0, dx0, dy0) = decode(p, &t(&before), &relative);
            let (b1, dx1, dy1) = decode(p, &t(&after), &pixels);
            let (_, dx2, _) = decode(p, &t(&back), &relative);
            let tol = |a: f32| 1e-4 * (1.0 + a.abs());
            assert!(
                (dx0 - dx1).abs() <= tol(dx0),
                "prior {i}: dx {dx0} -> {dx1}"
            );
            assert!(
                (dx0 - dx2).abs() <= tol(dx0),
                "prior {i}: dx {dx0} -> back {dx2}"
            );
            assert!((dy0 - dy1).abs() <= tol(dy0) && (b0.x1 - b1.x1).abs() <= tol(b0.x1));
            if (t(&before)[DX] - t(&after)[DX]).abs() > 1e-3 {
                changed += 1;
            }
        }
        assert!(changed > all.len() / 2, "only {changed} dx outputs changed");
    }

    #[test]
    fn other_encodings_are_refused() {
        let preset = Preset::od320();
        let net = OdSsd::new(&NetConfig::new(preset.clone(), 2), &Device::flex());
        let priors = PriorConfig::for_preset(&preset);
        let from = Variances::default();
        let to = Variances {
            center: 0.2,
            dx_unit: 1.0,
            ..from
        };
        let err = convert(net, &priors, &from, &to).unwrap_err();
        assert!(err.contains("only dx_unit"), "{err}");
    }
}
