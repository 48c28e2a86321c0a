//! Starting a run from a model that knows other classes: each class of the run keeps the class-score
//! weights the model learned for it, and the model's classes the run does not list are dropped. A
//! class the model does not know starts from the known class the model mistakes its training
//! objects for most often (its rows copied: the new class starts as likely as that one, and
//! training tells the two apart), or from freshly initialised rows when the model sees too few of
//! them. Only the class-score convolutions of the heads change; everything else (base, extras, box
//! and dx regression) is the model's own.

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
    /// For a new class, the model's class whose rows it starts from (see [`nearest_known`]);
    /// `None`: fresh rows. Always `None` for known classes.
    pub start: Vec<Option<usize>>,
}

/// The known class a new class starts from: the one most of `votes` name (one vote per training
/// object of the new class: the model's class of its best-overlapping detection, if any), with at
/// least `min_votes` votes and a fifth of the objects; with its vote count.
pub fn nearest_known(
    votes: &[Option<usize>],
    n_known: usize,
    min_votes: usize,
) -> Option<(usize, usize)> {
    let mut counts = vec![0usize; n_known];
    for v in votes.iter().flatten() {
        counts[*v] += 1;
    }
    let (best, n) = counts
        .iter()
        .enumerate()
        .max_by_key(|(i, n)| (**n, std::cmp::Reverse(*i)))?;
    (*n >= min_votes && *n * 5 >= votes.len()).then_some((best, *n))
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
            start: vec![None; run.len()],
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

    /// One line: `truck (kept), bus (new, from truck), car (kept); dropped: cyclist`, with the
    /// model's class names `model`.
    pub fn describe(&self, model: &[String]) -> String {
        let kept: Vec<String> = self
            .classes
            .iter()
            .zip(self.from.iter().zip(&self.start))
            .map(|(c, (f, s))| match (f, s) {
                (Some(_), _) => format!("{c} (kept)"),
                (None, Some(s)) => format!("{c} (new, from {})", model[*s]),
                (None, None) => format!("{c} (new)"),
            })
            .collect();
        let mut s = kept.join(", ");
        if !self.dropped.is_empty() {
            s.push_str(&format!("; dropped: {}", self.dropped.join(", ")));
        }
        s
    }

    /// The mapping as JSON for a model file's training record.
    pub fn to_json(&self, model: &[String]) -> serde_json::Value {
        let starts: serde_json::Map<String, serde_json::Value> = self
            .classes
            .iter()
            .zip(&self.start)
            .filter_map(|(c, s)| s.map(|s| (c.clone(), serde_json::json!(model[s]))))
            .collect();
        serde_json::json!({
            "classes": self.classes,
            "new": self.new_classes(),
            "dropped": self.dropped,
            "new_started_from": starts,
        })
    }

    /// `model`'s network with its class-score rows rearranged for the run's classes. A new
    /// class's rows are those of its `start` class, or else come from `fresh` (a newly
    /// initialised network with the run's classes) with biases set to the mean of the known
    /// classes' biases of the same prior, so that it starts as rare as they are; background keeps
    /// its rows.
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
                c => self.from[c - 1]
                    .or(self.start[c - 1])
                    .map(|m| p * old_nc + m + 1),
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

/// A weight tensor's values (model weights are `f32`).
pub(crate) fn values<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data().try_to_vec::<f32>().expect("f32 weights")
}

/// A tensor of `shape` holding `v` on `device`.
pub(crate) fn tensor<const D: usize>(v: Vec<f32>, shape: [usize; D], device: &Device) -> Tensor<D> {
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
        let model = names(&["car", "cyclist", "pedestrian", "truck"]);
        assert_eq!(
            m.describe(&model),
            "truck (kept), bus (new), car (kept); dropped: cyclist, pedestrian"
        );
        let mut started = m.clone();
        started.start[1] = Some(3);
        assert_eq!(
            started.describe(&model),
            "truck (kept), bus (new, from truck), car (kept); dropped: cyclist, pedestrian"
        );
        assert_eq!(started.to_json(&model)["new_started_from"]["bus"], "truck");
        assert!(!m.is_identity());
        assert!(ClassMap::between(&names(&["a", "b"]), &names(&["a", "b"])).is_identity());
        assert!(!ClassMap::between(&names(&["a", "b"]), &names(&["b", "a"])).is_identity());
    }

    #[test]
    fn a_new_class_starts_from_the_class_most_of_its_objects_are_taken_for() {
        // 10 buses: 6 detected as truck (3), 2 as car (0), 2 not at all
        let mut votes = vec![Some(3); 6];
        votes.extend([Some(0), Some(0), None, None]);
        assert_eq!(nearest_known(&votes, 4, 3), Some((3, 6)));
        // too few votes, too small a share, or none: fresh rows
        assert_eq!(nearest_known(&votes[..2], 4, 3), None);
        let mut spread = vec![None; 40];
        spread.extend([Some(1); 5]);
        assert_eq!(nearest_known(&spread, 4, 3), None);
        assert_eq!(nearest_known(&[], 4, 3), None);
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
        // started from truck instead: the bus logits are the truck's
        let old = OdSsd::new(&NetConfig::new(Preset::od320(), 4), &device);
        let before2 = logits(&old, 5);
        let mut from_truck = map.clone();
        from_truck.start[1] = Some(3);
        let started = from_truck.apply(old, &fresh);
        for (b, a) in before2.iter().zip(&logits(&started, 4)) {
            assert!((a[2] - b[4]).abs() < 1e-4, "{a:?} {b:?}");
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
