//! Starting a run from a model that knows other classes: each class of the run keeps the class-score
//! weights the model learned for it, a class the model does not know gets freshly initialised
//! weights, and the model's classes the run does not list are dropped. Only the class-score
//! convolutions of the heads change; everything else (base, extras, box and dx regression) is the
//! model's own.

use burn::module::Param;
use burn::tensor::{Device, Tensor, TensorData};

use crate::model::OdSsd;

/// Where each class of a run comes from in the starting model.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ClassMap {
    /// The run's classes, in label order.
    pub classes: Vec<String>,
    /// For each of them, its index among the model's classes, or `None` for a new class.
    pub from: Vec<Option<usize>>,
    /// The model's classes the run leaves out.
    pub dropped: Vec<String>,
}

impl ClassMap {
    pub fn between(model: &[String], run: &[String]) -> ClassMap {
        ClassMap {
            classes: run.to_vec(),
            from: run
                .iter()
                .map(|c| model.iter().position(|m| m == c))
                .collect(),
            dropped: model.iter().filter(|m| !run.contains(m)).cloned().collect(),
        }
    }

    /// Whether the run's classes are the model's, in the same order.
    pub fn is_identity(&self) -> bool {
        self.dropped.is_empty() && self.from.iter().enumerate().all(|(i, f)| *f == Some(i))
    }

    /// The classes the model does not know.
    pub fn new_classes(&self) -> Vec<&str> {
        self.classes
            .iter()
            .zip(&self.from)
            .filter(|(_, f)| f.is_none())
            .map(|(c, _)| c.as_str())
            .collect()
    }

    /// One line: `truck (kept), bus (new), car (kept); dropped: cyclist`.
    pub fn describe(&self) -> String {
        let kept: Vec<String> = self
            .classes
            .iter()
            .zip(&self.from)
            .map(|(c, f)| format!("{c} ({})", if f.is_some() { "kept" } else { "new" }))
            .collect();
        let mut s = kept.join(", ");
        if !self.dropped.is_empty() {
            s.push_str(&format!("; dropped: {}", self.dropped.join(", ")));
        }
        s
    }

    /// The mapping as JSON for a model file's training record.
    pub fn to_json(&self) -> serde_json::Value {
        serde_json::json!({
            "classes": self.classes,
            "new": self.new_classes(),
            "dropped": self.dropped,
        })
    }

    /// `model`'s network with its class-score rows rearranged for the run's classes. A new
    /// class's rows come from `fresh` (a newly initialised network with the run's classes), its
    /// biases set to the mean of the known classes' biases of the same prior, so that it starts
    /// as rare as they are; background keeps its rows.
    pub fn apply(&self, model: OdSsd, fresh: &OdSsd) -> OdSsd {
        let mut net = model;
        let (a, old_nc, new_nc) = (net.anchors, net.num_classes + 1, self.classes.len() + 1);
        assert_eq!(
            fresh.num_classes + 1,
            new_nc,
            "a fresh network of the run's classes"
        );
        // the row of (prior p, class c) of the new layout in the old one, if it has one
        let source = |p: usize, c: usize| -> Option<usize> {
            match c {
                0 => Some(p * old_nc),
                c => self.from[c - 1].map(|m| p * old_nc + m + 1),
            }
        };
        for (h, f) in net.heads.iter_mut().zip(&fresh.heads) {
            let w = h.conf.weight.val();
            let device = w.device();
            let [_, cin, kh, kw] = w.dims();
            let row = cin * kh * kw;
            let old_w = values(w);
            let fresh_w = values(f.conf.weight.val());
            let mut new_w = Vec::with_capacity(a * new_nc * row);
            for p in 0..a {
                for c in 0..new_nc {
                    let o = source(p, c);
                    let o_fresh = p * new_nc + c;
                    new_w.extend_from_slice(match o {
                        Some(o) => &old_w[o * row..(o + 1) * row],
                        None => &fresh_w[o_fresh * row..(o_fresh + 1) * row],
                    });
                }
            }
            h.conf.weight = Param::from_tensor(tensor(new_w, [a * new_nc, cin, kh, kw], &device));
            if let Some(b) = &h.conf.bias {
                let old_b = values(b.val());
                let mut new_b = Vec::with_capacity(a * new_nc);
                for p in 0..a {
                    let known = &old_b[p * old_nc + 1..(p + 1) * old_nc];
                    let mean = known.iter().sum::<f32>() / known.len().max(1) as f32;
                    for c in 0..new_nc {
                        new_b.push(source(p, c).map_or(mean, |o| old_b[o]));
                    }
                }
                h.conf.bias = Some(Param::from_tensor(tensor(new_b, [a * new_nc], &device)));
            }
        }
        net.num_classes = self.classes.len();
        net
    }
}

fn values<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data().try_to_vec::<f32>().expect("f32 weights")
}

fn tensor<const D: usize>(v: Vec<f32>, shape: [usize; D], device: &Device) -> Tensor<D> {
    Tensor::from_data(TensorData::new(v, shape), device)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::NetConfig;
    use odisp_ssd::Preset;

    fn names(v: &[&str]) -> Vec<String> {
        v.iter().map(|s| s.to_string()).collect()
    }

    #[test]
    fn the_mapping_names_kept_new_and_dropped_classes() {
        let m = ClassMap::between(
            &names(&["car", "cyclist", "pedestrian", "truck"]),
            &names(&["truck", "bus", "car"]),
        );
        assert_eq!(m.from, vec![Some(3), None, Some(0)]);
        assert_eq!(m.dropped, names(&["cyclist", "pedestrian"]));
        assert_eq!(m.new_classes(), vec!["bus"]);
        assert_eq!(
            m.describe(),
            "truck (kept), bus (new), car (kept); dropped: cyclist, pedestrian"
        );
        assert!(!m.is_identity());
        assert!(ClassMap::between(&names(&["a", "b"]), &names(&["a", "b"])).is_identity());
        assert!(!ClassMap::between(&names(&["a", "b"]), &names(&["b", "a"])).is_identity());
    }

    /// The class logits of every (prior, cell) of every map for one input, `nc` per entry.
    fn logits(net: &OdSsd, nc: usize) -> Vec<Vec<f32>> {
        let preset = Preset::od320();
        let (w, h) = (preset.eye_width as usize, 2 * preset.eye_height as usize);
        let v: Vec<f32> = (0..3 * h * w)
            .map(|i| ((i * 7919) % 255) as f32 / 128.0 - 1.0)
            .collect();
        let x = tensor(v, [1, 3, h, w], &Device::flex());
        let mut out = Vec::new();
        for o in net.forward(x) {
            let [_, ch, mh, mw] = o.conf.dims();
            let c = values(o.conf);
            for p in 0..ch / nc {
                for cell in 0..mh * mw {
                    out.push((0..nc).map(|k| c[(p * nc + k) * mh * mw + cell]).collect());
                }
            }
        }
        out
    }

    #[test]
    fn known_classes_keep_their_scores_and_new_ones_take_the_fresh_weights() {
        let device = Device::flex();
        let old = OdSsd::new(&NetConfig::new(Preset::od320(), 4), &device);
        let fresh = OdSsd::new(&NetConfig::new(Preset::od320(), 3), &device);
        let before = logits(&old, 5);
        let map = ClassMap::between(
            &names(&["car", "cyclist", "pedestrian", "truck"]),
            &names(&["truck", "bus", "car"]),
        );
        let net = map.apply(old, &fresh);
        assert_eq!(net.num_classes, 3);
        let after = logits(&net, 4);
        assert_eq!(before.len(), after.len());
        assert!(after.len() > 1000);
        for (b, a) in before.iter().zip(&after) {
            // background, truck and car: the model's own logits
            for (new_k, old_k) in [(0, 0), (1, 4), (3, 1)] {
                assert!((a[new_k] - b[old_k]).abs() < 1e-4, "{a:?} {b:?}");
            }
            assert!(a[2].is_finite());
        }
        // the bus rows are the fresh network's weights
        for (h, f) in net.heads.iter().zip(&fresh.heads) {
            let (w, fw) = (values(h.conf.weight.val()), values(f.conf.weight.val()));
            let row = w.len() / (net.anchors * 4);
            for p in 0..net.anchors {
                let o = (p * 4 + 2) * row;
                assert_eq!(&w[o..o + row], &fw[o..o + row]);
            }
        }
    }
}
