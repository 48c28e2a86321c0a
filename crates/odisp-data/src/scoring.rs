//! Detections scored against a dataset split: the ground truth, dense maps and rigs of the
//! split's images, the detections rescaled to each annotation's own size, and the metrics of
//! `odisp_core::metrics` over them (all images, per rig, and with the network's own disparities).

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

use odisp_core::detection::{Detection, ImageDetections};
use odisp_core::dispmap::DispMap;
use odisp_core::metrics::{evaluate, DisparityReport, EvalConfig, EvalImage, EvalReport, GtObject};

use crate::dataset::{ground_truth, warnings_note, Dataset, Item};
use crate::error::{invalid, Result};

/// Detections by image id.
pub type DetsById = BTreeMap<String, ImageDetections>;

/// A split with its truth and the detections to score, image by image.
pub struct SplitScoring<'a> {
    pub items: Vec<&'a Item>,
    gts: Vec<Vec<GtObject>>,
    dets: Vec<Vec<Detection>>,
    dense: Vec<Option<DispMap>>,
    rigs: Vec<Option<String>>,
    /// What the caller should hear: annotation warnings, images without detections, detections
    /// of images outside the split.
    pub notes: Vec<String>,
}

impl<'a> SplitScoring<'a> {
    /// Load the truth of `split` and match `by_id`'s detections to its images (an image without
    /// an entry has no detections). `source` names the detections in notes. `measured`: the
    /// detections' eye sizes are the images' own (a model ran on them), so each annotation's
    /// `<size>` is checked against them.
    pub fn load(
        ds: &'a Dataset,
        split: &str,
        by_id: &DetsById,
        source: &str,
        measured: bool,
    ) -> Result<SplitScoring<'a>> {
        let items = ds.split(split)?;
        if items.is_empty() {
            return Err(invalid(
                &ds.root,
                format!(
                    "split `{split}` has no images (splits: {}); choose one with --split",
                    ds.describe_splits()
                ),
            ));
        }
        let mut s = SplitScoring {
            items: Vec::new(),
            gts: Vec::new(),
            dets: Vec::new(),
            dense: Vec::new(),
            rigs: Vec::new(),
            notes: Vec::new(),
        };
        let (mut missing, mut warnings) = (0, Vec::new());
        for it in &items {
            let Some(l) = it.load_annotation()? else {
                return Err(invalid(
                    &it.image,
                    format!(
                        "image has no annotation ({}); eval needs ground truth for every image of the split",
                        it.id
                    ),
                ));
            };
            warnings.extend(l.warnings);
            let (ew, eh) = (l.annotation.eye_width(), l.annotation.eye_height());
            s.gts.push(ground_truth(&l.annotation));
            s.dets.push(match by_id.get(it.id.as_str()) {
                None => {
                    missing += 1;
                    Vec::new()
                }
                Some(im) => {
                    if measured && (im.eye_width, im.eye_height) != (ew, eh) {
                        return Err(invalid(
                            it.annotation.as_deref().unwrap_or(&it.image),
                            format!(
                                "its <size> says {}x{} ({ew}x{eh} per eye), but the image {} is {}x{} ({}x{} per eye); fix the <size> (or re-save the file with `odisp label`)",
                                l.annotation.width,
                                l.annotation.height,
                                it.image.display(),
                                im.eye_width,
                                2 * im.eye_height,
                                im.eye_width,
                                im.eye_height
                            ),
                        ));
                    }
                    rescaled(im, ew, eh)
                }
            });
            let m = it.load_dense()?;
            if let Some(m) = &m {
                it.check_dense_size(m, ew, eh)?;
            }
            s.dense.push(m);
            s.rigs.push(rig_of(it)?);
        }
        s.notes.extend(warnings_note(&warnings, &ds.root));
        if missing > 0 {
            s.notes.push(format!(
                "{missing} of {} images have no entry in {source} (counted as no detections)",
                items.len(),
            ));
        }
        let ids: BTreeSet<&str> = items.iter().map(|i| i.id.as_str()).collect();
        let extra = by_id.keys().filter(|i| !ids.contains(i.as_str())).count();
        if extra > 0 {
            s.notes.push(format!(
                "{extra} images of {source} are not in split `{split}` and were ignored"
            ));
        }
        s.items = items;
        Ok(s)
    }

    /// The split's images as the metrics (and the evaluation pictures) see them.
    pub fn images(&self) -> Vec<EvalImage<'_>> {
        self.images_where(&self.dets, &|_| true)
    }

    fn images_where<'s>(
        &'s self,
        dets: &'s [Vec<Detection>],
        keep: &dyn Fn(usize) -> bool,
    ) -> Vec<EvalImage<'s>> {
        self.items
            .iter()
            .enumerate()
            .filter(|(i, _)| keep(*i))
            .map(|(i, it)| EvalImage {
                id: it.id.clone(),
                gt: &self.gts[i],
                detections: &dets[i],
                dense: self.dense[i].as_ref(),
            })
            .collect()
    }

    /// The metrics over every image.
    pub fn report(&self, cfg: &EvalConfig) -> EvalReport {
        evaluate(&self.images(), cfg)
    }

    /// The metrics per rig (the calibration files' `rig` names), when the split mixes two or
    /// more; a note when some images name no rig.
    pub fn per_rig(&self, cfg: &EvalConfig) -> (BTreeMap<String, EvalReport>, Option<String>) {
        let names: BTreeSet<&String> = self.rigs.iter().flatten().collect();
        if names.len() < 2 {
            return (BTreeMap::new(), None);
        }
        let per_rig = names
            .into_iter()
            .map(|name| {
                let keep = |i: usize| self.rigs[i].as_ref() == Some(name);
                (
                    name.clone(),
                    evaluate(&self.images_where(&self.dets, &keep), cfg),
                )
            })
            .collect();
        let unnamed = self.rigs.iter().filter(|r| r.is_none()).count();
        let note = (unnamed > 0).then(|| {
            format!("{unnamed} images name no rig in their calibration and are in no per-rig row")
        });
        (per_rig, note)
    }

    /// The disparity metrics of the network's own dx and dy, where the detections were refined
    /// (they carry `dx_net`); `None` otherwise.
    pub fn network_disparity(&self, cfg: &EvalConfig) -> Option<DisparityReport> {
        let refined = self.dets.iter().flatten().any(|d| d.dx_net.is_some());
        refined.then(|| {
            let raw: Vec<Vec<Detection>> = self
                .dets
                .iter()
                .map(|im| {
                    im.iter()
                        .map(|d| Detection {
                            dx: d.dx_net.unwrap_or(d.dx),
                            dy: d.dy_net.unwrap_or(d.dy),
                            ..d.clone()
                        })
                        .collect()
                })
                .collect();
            evaluate(&self.images_where(&raw, &|_| true), cfg).disparity
        })
    }

    /// The image file of the `i`-th image.
    pub fn image_path(&self, i: usize) -> &Path {
        &self.items[i].image
    }
}

/// One image's detections in the pixels of an annotation of `ew` x `eh` per eye.
fn rescaled(im: &ImageDetections, ew: u32, eh: u32) -> Vec<Detection> {
    let (sx, sy) = (
        ew as f32 / im.eye_width as f32,
        eh as f32 / im.eye_height as f32,
    );
    im.detections
        .iter()
        .map(|d| Detection {
            left: d.left.scale(sx, sy),
            right: d.right.scale(sx, sy),
            dx: d.dx * sx,
            dy: d.dy * sy,
            dx_net: d.dx_net.map(|v| v * sx),
            dy_net: d.dy_net.map(|v| v * sy),
            ..d.clone()
        })
        .collect()
}

/// The rig an image's calibration names, if any.
fn rig_of(it: &Item) -> Result<Option<String>> {
    Ok(match &it.calibration {
        Some(p) => odisp_core::calib::rig_name(p)?,
        None => None,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synth::{write_dataset, SynthConfig};

    #[test]
    fn perfect_detections_score_one_and_missing_images_are_noted() {
        let tmp = tempfile::tempdir().unwrap();
        let cfg = SynthConfig {
            count: 4,
            seed: 3,
            eye_width: 160,
            eye_height: 80,
            val_fraction: 0.0,
            test_fraction: 0.0,
            ..SynthConfig::default()
        };
        write_dataset(&cfg, tmp.path(), false, &|| {}).unwrap();
        let ds = Dataset::open(tmp.path()).unwrap();
        // the truth itself as detections, at twice the annotation's size, for 3 of the 4 images
        let mut by_id = DetsById::new();
        for it in ds.split("all").unwrap().into_iter().take(3) {
            let a = it.load_annotation().unwrap().unwrap().annotation;
            let dets = ground_truth(&a)
                .iter()
                .filter(|g| !g.difficult && g.right.is_some())
                .map(|g| Detection {
                    class: g.class.clone(),
                    score: 0.9,
                    left: g.left.scale(2.0, 2.0),
                    right: g.right.unwrap().scale(2.0, 2.0),
                    dx: 2.0 * g.dx.unwrap_or(0.0),
                    dy: 2.0 * g.dy.unwrap_or(0.0),
                    dx_net: None,
                    dy_net: None,
                    distance_m: None,
                })
                .collect();
            by_id.insert(
                it.id.clone(),
                ImageDetections {
                    id: it.id.clone(),
                    image: None,
                    eye_width: 2 * a.eye_width(),
                    eye_height: 2 * a.eye_height(),
                    detections: dets,
                },
            );
        }
        let s = SplitScoring::load(&ds, "all", &by_id, "dets.json", false).unwrap();
        assert!(s
            .notes
            .iter()
            .any(|n| n.starts_with("1 of 4 images have no entry in dets.json")));
        let e = EvalConfig {
            iou_threshold: 0.5,
            score_threshold: 0.5,
        };
        let r = s.report(&e);
        assert_eq!(r.images, 4);
        assert_eq!(r.precision, 1.0);
        assert_eq!(r.disparity.mean_abs_error, Some(0.0));
        assert!(r.recall < 1.0, "the fourth image's objects are missed");
        assert!(s.network_disparity(&e).is_none(), "nothing was refined");
        // measured detections must have the annotation's own size
        let err = SplitScoring::load(&ds, "all", &by_id, "dets.json", true)
            .err()
            .unwrap()
            .to_string();
        assert!(err.contains("<size>"), "{err}");
        let err = SplitScoring::load(&ds, "val", &by_id, "x", false)
            .err()
            .unwrap()
            .to_string();
        assert!(err.contains("split `val` has no images"), "{err}");
    }
}
