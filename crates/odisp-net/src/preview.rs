//! `odisp train --preview DIR`: one training batch after augmentation, drawn, so that what goes
//! into the network can be looked at before a long run. Each picture is the stacked pair at the
//! network's input size with every object's left box (class) and right box (dx, dy) as training
//! sees them, from the same random stream as the run's step (see [`augmented_sample`]).

use std::path::{Path, PathBuf};

use crate::error::{bail, Context, Result};
use odisp_core::detection::Detection;
use odisp_core::draw::draw_detections;
use odisp_core::metrics::GtObject;
use odisp_data::dataset::Dataset;

use crate::config::TrainConfig;
use crate::train::{
    augment_config, augmented_sample, class_counts, epoch_order, step_indices, train_and_val_items,
    train_sample,
};

/// Draw step `step`'s batch of the run `cfg` would make from `data_dir` into `out` as
/// `step-STEP-K.png`; returns the files written. Existing files are not overwritten.
pub fn preview(
    data_dir: &Path,
    cfg: &TrainConfig,
    step: usize,
    out: &Path,
) -> Result<Vec<PathBuf>> {
    let mut cfg = cfg.clone();
    let ds = Dataset::open(data_dir)?;
    // the training images exactly as the run takes them (a flat folder whole, a carved
    // validation split left out)
    let (items, _, _) = train_and_val_items(&ds, &cfg.train_split, &cfg.val_split)?;
    if items.is_empty() {
        bail!(
            "{}: split `{}` is empty",
            data_dir.display(),
            cfg.train_split
        );
    }
    if cfg.classes.is_empty() {
        cfg.classes = class_counts(&items)?.into_keys().collect();
    }
    let preset = odisp_ssd::Preset::by_name(&cfg.preset).expect("validated");
    let aug = augment_config(&cfg, preset.eye_width, preset.eye_height);
    let steps_per_epoch = items.len().div_ceil(cfg.batch);
    let order = epoch_order(items.len(), cfg.seed, step / steps_per_epoch);
    let idx = step_indices(&order, step, steps_per_epoch, cfg.batch);
    let paths: Vec<PathBuf> = (0..idx.len())
        .map(|k| out.join(format!("step-{step:06}-{k:02}.png")))
        .collect();
    // refuse before writing anything, so that a refusal leaves no partial batch behind
    if let Some(p) = paths.iter().find(|p| p.exists()) {
        bail!("{} exists; choose an empty --preview folder", p.display());
    }
    std::fs::create_dir_all(out).with_context(|| out.display().to_string())?;
    let mut written = Vec::new();
    for ((k, &i), path) in idx.iter().enumerate().zip(paths) {
        let (sample, _) = train_sample(items[i], &cfg.classes, cfg.use_difficult)?;
        let s = augmented_sample(&sample, &aug, &cfg, step, k);
        let name = |c: usize| cfg.classes[c].clone();
        let dets: Vec<Detection> = s
            .objects
            .iter()
            .filter_map(|o| {
                let (r, (dx, dy)) = (o.right?, o.disparity?);
                Some(Detection {
                    class: name(o.class),
                    score: 1.0,
                    left: o.left,
                    right: r,
                    dx,
                    dy,
                    dx_net: None,
                    dy_net: None,
                    distance_m: None,
                })
            })
            .collect();
        // objects without a right box show as outlines only
        let gt: Vec<GtObject> = s
            .objects
            .iter()
            .map(|o| GtObject {
                class: name(o.class),
                left: o.left,
                right: o.right,
                dx: o.disparity.map(|d| d.0),
                dy: o.disparity.map(|d| d.1),
                difficult: false,
            })
            .collect();
        draw_detections(&s.pair, &dets, Some(&gt))
            .save(&path)
            .with_context(|| path.display().to_string())?;
        written.push(path);
    }
    Ok(written)
}
