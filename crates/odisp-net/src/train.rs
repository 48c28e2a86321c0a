//! Training: data in memory, augmentation and matching on a loader thread, AdamW with warm-up and
//! cosine decay, per-epoch validation (precision, recall, dx error), resumable checkpoints.
//!
//! A run folder holds `config.toml` (the effective configuration), `log.jsonl` (one line per
//! epoch), `steps.jsonl` (loss every few steps), `state.json` naming the current checkpoint
//! `ckpt-STEP.odisp` + `ckpt-STEP.optim` (written every `checkpoint_steps`, what `--resume`
//! continues from), `last.odisp` (a copy of the latest weights), `epoch-NNN.odisp`,
//! `best.odisp` (best validation score) and `curve.png`.

use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::mpsc::{sync_channel, Receiver};
use std::time::Instant;

use crate::error::{bail, invalid, Context, Result};
use burn::optim::ModuleOptimizer;
use burn::tensor::Device;
use odisp_core::metrics::{evaluate, EvalConfig, EvalImage, GtObject};
use odisp_core::operating_point::{self, OperatingPoint};
use odisp_core::stereo::StereoPair;
use odisp_data::dataset::{ground_truth, Dataset, Item as DatasetItem};
use odisp_data::voc::ObjectPair;
use odisp_ssd::augment::{augment, AugObject, AugSample, AugmentConfig, PhotometricConfig};
use odisp_ssd::input::push_normalised;
use odisp_ssd::{match_priors_relative, Prior, Targets, TrainObject};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::class_map::ClassMap;
use crate::config::TrainConfig;
use crate::detector::Detector;
use crate::model::OdSsd;
use crate::modelfile::{self, ModelMeta};

/// A training image in memory.
#[derive(Clone)]
pub struct TrainSample {
    pub pair: StereoPair,
    pub objects: Vec<AugObject>,
}

/// A validation image in memory (dataset pixels).
pub struct ValSample {
    pub id: String,
    pub pair: StereoPair,
    pub gt: Vec<GtObject>,
}

/// Where a run stands; written beside `last.odisp`.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct RunState {
    /// Optimiser steps done.
    pub step: usize,
    pub steps_per_epoch: usize,
    pub best_score: Option<f64>,
    pub best_epoch: Option<usize>,
    pub seconds: f64,
    /// The current checkpoint: `NAME.odisp` and `NAME.optim` in the run folder.
    #[serde(default)]
    pub checkpoint: Option<String>,
    /// The model the run started from (`--init`), if any.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub init: Option<String>,
    /// How the run's classes were taken from the `--init` model's, when they differ
    /// ([`ClassMap::to_json`]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub class_map: Option<serde_json::Value>,
    /// Validations in a row without a better score in the second half of the schedule (early
    /// stopping counts these).
    #[serde(default)]
    pub stale: usize,
    /// The run ended before its schedule: `patience` validations brought no better score.
    #[serde(default)]
    pub stopped_early: bool,
    /// The `--extra-data` folders the run trains on too (a resumed run must name the same).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub extra_data: Vec<String>,
}

/// One line of `log.jsonl`.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct EpochLog {
    pub epoch: usize,
    pub step: usize,
    pub samples: usize,
    pub train_loss: f64,
    pub lr: f64,
    pub val_precision: f64,
    pub val_recall: f64,
    pub val_mean_abs_dx: Option<f64>,
    pub val_within_3px: Option<f64>,
    pub seconds: f64,
}

/// The annotated objects of these items, counted per class (sorted by name).
pub fn class_counts(items: &[&DatasetItem]) -> Result<BTreeMap<String, usize>> {
    Ok(class_counts_and_warnings(items)?.0)
}

/// [`class_counts`] and the warnings met reading the annotations.
pub fn class_counts_and_warnings(
    items: &[&DatasetItem],
) -> Result<(BTreeMap<String, usize>, Vec<String>)> {
    let mut counts = BTreeMap::new();
    let mut warnings = Vec::new();
    for it in items {
        if let Some(l) = it.load_annotation()? {
            for o in &l.annotation.objects {
                *counts.entry(o.name.clone()).or_insert(0) += 1;
            }
            warnings.extend(l.warnings);
        }
    }
    Ok((counts, warnings))
}

/// `car 120, bus 3`.
fn describe_counts(counts: &BTreeMap<String, usize>) -> String {
    let v: Vec<String> = counts.iter().map(|(c, n)| format!("{c} {n}")).collect();
    v.join(", ")
}

/// The classes a run learns: the configuration's, or (when it lists none) every class of the
/// training images. Refuses, before any training, training images without annotated objects and
/// a class list of which no class has an object in them; notes listed classes without objects.
pub fn run_classes(
    cfg: &TrainConfig,
    counts: &BTreeMap<String, usize>,
    n_images: usize,
    data_dir: &Path,
    progress: &dyn Progress,
) -> Result<Vec<String>> {
    if counts.is_empty() {
        bail!(
            "{}: the {n_images} training images hold no annotated object, so there is nothing to learn (label pairs with `odisp label {}`)",
            data_dir.display(),
            data_dir.display()
        );
    }
    if cfg.classes.is_empty() {
        return Ok(counts.keys().cloned().collect());
    }
    let missing: Vec<&str> = cfg
        .classes
        .iter()
        .filter(|c| !counts.contains_key(*c))
        .map(String::as_str)
        .collect();
    if missing.len() == cfg.classes.len() {
        bail!(
            "{}: none of the classes {:?} has an object in the training images (they hold: {}); set `classes` to those of the data, or leave it empty to learn them all",
            data_dir.display(),
            cfg.classes,
            describe_counts(counts)
        );
    }
    if !missing.is_empty() {
        progress.println(format!(
            "note: no training object of class {} (the training images hold: {}); the model learns nothing new about it",
            missing.join(", "),
            describe_counts(counts)
        ));
    }
    Ok(cfg.classes.clone())
}

/// One dataset item as a training image: its pair and the objects of `classes` (difficult ones only
/// with `use_difficult`), with the number of objects of other classes left out.
pub fn train_sample(
    item: &DatasetItem,
    classes: &[String],
    use_difficult: bool,
) -> Result<(TrainSample, usize)> {
    let s = item.load()?;
    let (objects, skipped) = match &s.annotation {
        Some(l) => train_objects(&l.annotation.objects, classes, use_difficult),
        None => (Vec::new(), 0),
    };
    Ok((
        TrainSample {
            pair: s.pair,
            objects,
        },
        skipped,
    ))
}

/// An annotation's objects as training objects: those of `classes` (by label index), difficult
/// ones only with `use_difficult`; with the number of objects of other classes left out.
pub fn train_objects(
    objects: &[ObjectPair],
    classes: &[String],
    use_difficult: bool,
) -> (Vec<AugObject>, usize) {
    let mut skipped = 0;
    let mut out = Vec::new();
    for o in objects {
        let Some(class) = classes.iter().position(|c| *c == o.name) else {
            skipped += 1;
            continue;
        };
        if o.difficult && !use_difficult {
            continue;
        }
        out.push(AugObject {
            class,
            left: o.left,
            right: o.right,
            disparity: o.delta,
        });
    }
    (out, skipped)
}

/// Load a split's images and annotations into memory, in parallel.
pub fn load_train(
    ds: &Dataset,
    split: &str,
    classes: &[String],
    use_difficult: bool,
    tick: &(dyn Fn() + Sync),
) -> Result<(Vec<TrainSample>, usize)> {
    load_train_items(&ds.split(split)?, classes, use_difficult, tick)
}

/// Load these items' images and annotations into memory, in parallel.
pub fn load_train_items(
    items: &[&DatasetItem],
    classes: &[String],
    use_difficult: bool,
    tick: &(dyn Fn() + Sync),
) -> Result<(Vec<TrainSample>, usize)> {
    let loaded: Vec<Result<(TrainSample, usize)>> = items
        .par_iter()
        .map(|it| {
            let r = train_sample(it, classes, use_difficult);
            tick();
            r
        })
        .collect();
    let mut out = Vec::with_capacity(loaded.len());
    let mut skipped = 0;
    for r in loaded {
        let (s, k) = r?;
        skipped += k;
        out.push(s);
    }
    Ok((out, skipped))
}

pub fn load_val(ds: &Dataset, split: &str, limit: usize) -> Result<Vec<ValSample>> {
    load_val_items(ds.split(split)?, limit)
}

/// Where a run's validation images come from.
#[derive(Debug, PartialEq, Eq)]
pub enum ValSource {
    /// The dataset's own validation split.
    Split,
    /// Carved from the training split, which then leaves them out (the dataset has no
    /// validation split, or an empty one).
    Carved,
    /// The training images themselves (the two splits are the same).
    Training,
}

/// Most images a carved validation split takes.
pub const MAX_CARVED_VAL: usize = 200;

/// The training and validation items of a run. A dataset without split files (a flat folder)
/// trains on all its images when the training split is the default `train`. Without a
/// (non-empty) validation split, every k-th training image (in the dataset's order, so the same
/// images on every run and resume) is set aside for validation: a tenth of the training images,
/// at least 1 and at most [`MAX_CARVED_VAL`]; a training split of under 10 images keeps them all
/// and is validated on.
pub fn train_and_val_items<'a>(
    ds: &'a Dataset,
    train_split: &str,
    val_split: &str,
) -> Result<(Vec<&'a DatasetItem>, Vec<&'a DatasetItem>, ValSource)> {
    let train_split = if ds.splits.is_empty() && train_split == "train" {
        "all"
    } else {
        train_split
    };
    let train = ds.split(train_split)?;
    if val_split == train_split {
        return Ok((train.clone(), train, ValSource::Training));
    }
    let has_val = val_split == "all" || ds.splits.contains_key(val_split);
    if has_val {
        let val = ds.split(val_split)?;
        if !val.is_empty() {
            return Ok((train, val, ValSource::Split));
        }
    }
    if train.len() < 10 {
        return Ok((train.clone(), train, ValSource::Training));
    }
    let (kept, carved) = carve_validation(train);
    Ok((kept, carved, ValSource::Carved))
}

/// Split `items` into (training, validation): every k-th item validates.
pub fn carve_validation(items: Vec<&DatasetItem>) -> (Vec<&DatasetItem>, Vec<&DatasetItem>) {
    let n_val = (items.len() as f64 / 10.0)
        .round()
        .clamp(1.0, MAX_CARVED_VAL as f64) as usize;
    let k = items.len() / n_val;
    let (mut train, mut val) = (Vec::new(), Vec::new());
    for (i, it) in items.into_iter().enumerate() {
        if i % k == k - 1 && val.len() < n_val {
            val.push(it);
        } else {
            train.push(it);
        }
    }
    (train, val)
}

/// Load validation images and their ground truth (the first `limit`, or all when 0).
pub fn load_val_items(mut items: Vec<&DatasetItem>, limit: usize) -> Result<Vec<ValSample>> {
    if limit > 0 {
        items.truncate(limit);
    }
    items
        .par_iter()
        .map(|it| {
            let s = it.load()?;
            let gt = s
                .annotation
                .as_ref()
                .map(|l| ground_truth(&l.annotation))
                .unwrap_or_default();
            Ok(ValSample {
                id: s.id,
                pair: s.pair,
                gt,
            })
        })
        .collect()
}

/// The validation figures of one model.
pub struct ValResult {
    pub precision: f64,
    pub recall: f64,
    pub mean_abs_dx: Option<f64>,
    pub within_3px: Option<f64>,
    /// The threshold with the best F1 on these images ([`odisp_core::operating_point`]), when
    /// the detector reported down to the sweep's lowest threshold and found something.
    pub operating_point: Option<OperatingPoint>,
}

impl ValResult {
    /// One number to pick the best checkpoint: F1 minus a penalty for the dx error. The F1 is
    /// the one at the operating point (the best of the sweep, which includes 0.5) when it was
    /// chosen, so that a checkpoint is judged at the threshold it will be used at; else the F1
    /// at the validation threshold.
    pub fn score(&self) -> f64 {
        let f1 = match &self.operating_point {
            Some(o) => operating_point::f1(o.precision, o.recall),
            None => operating_point::f1(self.precision, self.recall),
        };
        f1 - 0.05 * self.mean_abs_dx.unwrap_or(10.0)
    }
}

/// Precision, recall and dx error at `score_threshold` on the validation images, and the
/// operating point (the detector's own threshold must be at most the sweep's lowest, 0.1, for
/// it to be chosen; see [`validation_detector`]).
pub fn validate(det: &Detector, val: &[ValSample], score_threshold: f32) -> ValResult {
    let dets: Vec<_> = val.iter().map(|v| det.detect(&v.pair).0).collect();
    let images: Vec<EvalImage> = val
        .iter()
        .zip(&dets)
        .map(|(v, d)| EvalImage {
            id: v.id.clone(),
            gt: &v.gt,
            detections: d,
            dense: None,
        })
        .collect();
    let r = evaluate(
        &images,
        &EvalConfig {
            iou_threshold: 0.5,
            score_threshold,
        },
    );
    let sweepable = det.decode.score_threshold <= operating_point::GRID[0];
    ValResult {
        precision: r.precision,
        recall: r.recall,
        mean_abs_dx: r.disparity.mean_abs_error,
        within_3px: r.disparity.within_3px,
        operating_point: sweepable
            .then(|| {
                operating_point::choose(
                    &images,
                    &format!("{} validation images of the training run", val.len()),
                )
            })
            .flatten(),
    }
}

/// The detector validation runs: the training network, reporting down to the operating-point
/// sweep's lowest threshold (what is above `score_threshold` is unchanged by that: decoding and
/// box voting do not depend on the threshold).
pub fn validation_detector(
    meta: &ModelMeta,
    net: &OdSsd,
    device: Device,
    score_threshold: f32,
) -> Detector {
    let mut det = Detector::from_training(meta, net, device);
    det.decode.score_threshold = score_threshold.min(operating_point::GRID[0]);
    det
}

/// A prepared batch: the network input and the matched targets.
#[derive(Clone)]
pub struct Batch {
    pub input: Vec<f32>,
    pub n: usize,
    pub targets: Vec<Targets>,
}

pub fn augment_config(cfg: &TrainConfig, eye_w: u32, eye_h: u32) -> AugmentConfig {
    let a = &cfg.augment;
    AugmentConfig {
        out_width: eye_w,
        out_height: eye_h,
        flip_probability: a.flip,
        crop_probability: a.crop,
        expand_probability: a.expand,
        max_expand: a.max_expand,
        min_crop: a.min_crop,
        max_vertical_offset: a.vertical_offset,
        max_disparity_shift: a.disparity_shift,
        disparity_shift_probability: a.disparity_shift_probability,
        max_object_shift: a.object_shift,
        object_shift_probability: a.object_shift_probability,
        photometric: a.photometric.then(PhotometricConfig::default),
    }
}

/// The images of epoch `epoch` in order: a permutation fixed by the seed and the epoch, so that a
/// resumed run sees the same batches.
pub fn epoch_order(n: usize, seed: u64, epoch: usize) -> Vec<usize> {
    use rand::seq::SliceRandom;
    let mut v: Vec<usize> = (0..n).collect();
    let mut rng =
        ChaCha8Rng::seed_from_u64(seed ^ (0x9E37_79B9_7F4A_7C15u64.wrapping_mul(epoch as u64 + 1)));
    v.shuffle(&mut rng);
    v
}

/// The images of training step `step`: its slice of its epoch's order (`epoch_order`).
pub fn step_indices(
    order: &[usize],
    step: usize,
    steps_per_epoch: usize,
    batch: usize,
) -> &[usize] {
    let k = step % steps_per_epoch;
    &order[k * batch..((k + 1) * batch).min(order.len())]
}

/// Slot `k` of step `step`'s batch after augmentation, exactly as the network sees it: the random
/// stream is fixed by (seed, step, k).
pub fn augmented_sample(
    sample: &TrainSample,
    aug: &AugmentConfig,
    cfg: &TrainConfig,
    step: usize,
    k: usize,
) -> AugSample {
    let mut rng = ChaCha8Rng::seed_from_u64(
        cfg.seed
            .wrapping_mul(1_000_003)
            .wrapping_add((step * 4096 + k) as u64),
    );
    let mut s = AugSample {
        pair: sample.pair.clone(),
        objects: sample.objects.clone(),
    };
    augment(&mut s, aug, &mut rng);
    s
}

/// Augment, normalise and match one batch. Deterministic in (seed, step).
pub fn make_batch(
    data: &[TrainSample],
    idx: &[usize],
    aug: &AugmentConfig,
    priors: &[Prior],
    cfg: &TrainConfig,
    step: usize,
) -> Batch {
    let v = cfg.variances();
    let mut input = Vec::new();
    let mut targets = Vec::with_capacity(idx.len());
    for (k, &i) in idx.iter().enumerate() {
        let s = augmented_sample(&data[i], aug, cfg, step, k);
        push_normalised(&s.pair, 127.0, 128.0, &mut input);
        let objs: Vec<TrainObject> = s
            .objects
            .iter()
            .map(|o| TrainObject {
                class: o.class,
                left: o.left,
                disparity: o.disparity,
            })
            .collect();
        targets.push(match_priors_relative(
            priors,
            &objs,
            cfg.iou_threshold,
            cfg.relative_positive,
            cfg.ignore_cap,
            &v,
        ));
    }
    Batch {
        input,
        n: idx.len(),
        targets,
    }
}

fn spawn_loader(
    data: std::sync::Arc<Vec<TrainSample>>,
    cfg: TrainConfig,
    aug: AugmentConfig,
    priors: Vec<Prior>,
    start_step: usize,
    total_steps: usize,
    steps_per_epoch: usize,
) -> Receiver<(usize, Batch)> {
    let (tx, rx) = sync_channel(3);
    std::thread::spawn(move || {
        let mut order_epoch = usize::MAX;
        let mut order = Vec::new();
        for step in start_step..total_steps {
            let epoch = step / steps_per_epoch;
            if epoch != order_epoch {
                order = epoch_order(data.len(), cfg.seed, epoch);
                order_epoch = epoch;
            }
            let idx = step_indices(&order, step, steps_per_epoch, cfg.batch);
            let b = make_batch(&data, idx, &aug, &priors, &cfg, step);
            if tx.send((step, b)).is_err() {
                return;
            }
        }
    });
    rx
}

/// Everything `train` needs besides the data.
pub struct TrainRun {
    pub data_dir: PathBuf,
    /// More training images: each folder's split `train` (every image of a folder without split
    /// files) joins `data_dir`'s; their other splits are not used, and validation comes from
    /// `data_dir` alone.
    pub extra_data: Vec<PathBuf>,
    pub out: PathBuf,
    pub cfg: TrainConfig,
    pub resume: bool,
    /// Record of the command line, for the model header.
    pub command: String,
    /// Stop after this many steps in this invocation (for short test runs).
    pub max_steps: Option<usize>,
    /// Start a new run from these weights (a model file of the same preset and classes) instead
    /// of a fresh initialisation; the optimiser and the schedule start anew.
    pub init: Option<PathBuf>,
    /// Where the network trains and validates (`crate::device::parse_device`; CPU by default).
    pub device: Device,
}

/// Progress callbacks so the binary can draw bars.
pub trait Progress: Sync {
    fn stage(&self, msg: &str, len: u64);
    fn tick(&self);
    fn set_position(&self, pos: u64);
    fn message(&self, msg: String);
    fn println(&self, msg: String);
    fn finish(&self);
}

/// No progress output (tests, library callers).
pub struct Silent;

impl Progress for Silent {
    fn stage(&self, _: &str, _: u64) {}
    fn tick(&self) {}
    fn set_position(&self, _: u64) {}
    fn message(&self, _: String) {}
    fn println(&self, _: String) {}
    fn finish(&self) {}
}

/// Say where validation comes from; a carved split is listed in the run folder.
fn report_val_source(
    run: &TrainRun,
    source: &ValSource,
    val: &[&DatasetItem],
    progress: &dyn Progress,
) -> Result<()> {
    let cfg = &run.cfg;
    match source {
        ValSource::Split => {}
        ValSource::Training => progress.println(
            "note: validating on the training images: the validation score says how well the model fits them, not how it does on new images".to_string(),
        ),
        ValSource::Carved => {
            let list = run.out.join(CARVED_VAL_FILE);
            let ids: Vec<&str> = val.iter().map(|it| it.id.as_str()).collect();
            std::fs::write(&list, ids.join("\n") + "\n")
                .with_context(|| list.display().to_string())?;
            progress.println(format!(
                "note: {} has no validation split `{}` with images: validating on {} training image{} set aside (not trained on; listed in {})",
                run.data_dir.display(),
                cfg.val_split,
                val.len(),
                if val.len() == 1 { "" } else { "s" },
                list.display()
            ));
        }
    }
    Ok(())
}

/// The file in a run folder that lists a carved validation split's ids.
pub const CARVED_VAL_FILE: &str = "val-carved.txt";

fn write_json_line<T: Serialize>(path: &Path, v: &T) -> Result<()> {
    let mut f = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(path)
        .with_context(|| path.display().to_string())?;
    writeln!(f, "{}", serde_json::to_string(v)?).with_context(|| path.display().to_string())
}

/// Keep only the lines of a JSONL log whose `step` is at most `step`.
fn truncate_log(path: &Path, step: usize) -> Result<()> {
    if !path.exists() {
        return Ok(());
    }
    let text = std::fs::read_to_string(path).with_context(|| path.display().to_string())?;
    let kept: Vec<&str> = text
        .lines()
        .filter(|l| {
            serde_json::from_str::<serde_json::Value>(l)
                .ok()
                .and_then(|v| v["step"].as_u64())
                .is_some_and(|s| s as usize <= step)
        })
        .collect();
    let mut out = kept.join("\n");
    if !out.is_empty() {
        out.push('\n');
    }
    let tmp = path.with_extension("jsonl.tmp");
    std::fs::write(&tmp, out).with_context(|| tmp.display().to_string())?;
    std::fs::rename(&tmp, path).with_context(|| path.display().to_string())
}

fn save_json<T: Serialize>(path: &Path, v: &T) -> Result<()> {
    let tmp = path.with_extension("tmp");
    std::fs::write(&tmp, serde_json::to_string_pretty(v)?)
        .with_context(|| tmp.display().to_string())?;
    std::fs::rename(&tmp, path).with_context(|| path.display().to_string())
}

fn training_record(run: &TrainRun, state: &RunState, epoch: usize) -> serde_json::Value {
    serde_json::json!({
        "command": run.command,
        "data": run.data_dir.display().to_string(),
        "extra_data": extra_data_names(run),
        "steps": state.step,
        "epochs_completed": epoch,
        "samples_seen": state.step * run.cfg.batch,
        "training_seconds": state.seconds.round(),
        "threads": rayon::current_num_threads(),
        "device": if run.device == Device::flex() { "cpu (burn flex)".to_string() } else { crate::device::describe(&run.device) },
        "init": state.init,
        "class_map": state.class_map,
        "stopped_early": state.stopped_early,
    })
}

/// Refuse a model (`--init` or a `--resume` checkpoint) whose preset or classes differ from the
/// configuration's.
fn check_fits(
    flag: &str,
    path: &Path,
    meta: &ModelMeta,
    cfg: &TrainConfig,
    preset: &odisp_ssd::Preset,
) -> Result<()> {
    if meta.classes != cfg.classes || meta.preset != *preset {
        bail!(
            "{flag}: {} is a {} model of {:?}, but the config asks for {} of {:?}",
            path.display(),
            meta.preset.name,
            meta.classes,
            preset.name,
            cfg.classes
        );
    }
    Ok(())
}

/// Refuse `--init` with `--resume`, a `--resume` whose configuration is not the run's, and a new
/// run into a folder that holds one.
fn check_run_folder(run: &TrainRun) -> Result<()> {
    if run.init.is_some() && run.resume {
        bail!(
            "--init starts a new run from a model's weights; it cannot be combined with --resume"
        );
    }
    if run.resume {
        let saved = run.out.join("config.toml");
        let prev = TrainConfig::load(&saved).map_err(|e| invalid!("--resume: {e}"))?;
        if prev != run.cfg {
            bail!(
                "--resume: the configuration differs from the run's {} (resume with the same config and flags, or start a new --out)",
                saved.display()
            );
        }
    } else if run.out.join("state.json").exists() || run.out.join("last.odisp").exists() {
        bail!(
            "{} already holds a training run; pass --resume to continue it or choose another --out",
            run.out.display()
        );
    } else if run.out.exists() && !run.out.is_dir() {
        bail!("--out {}: exists and is not a folder", run.out.display());
    } else if run.out.is_dir() && std::fs::read_dir(&run.out)?.next().is_some() {
        bail!(
            "--out {}: the folder is not empty and holds no training run; a run writes its own folder, so choose a new or empty --out",
            run.out.display()
        );
    }
    Ok(())
}

/// What a run trains and validates on, checked before anything is written.
struct RunData<'a> {
    train_items: Vec<&'a DatasetItem>,
    val_items: Vec<&'a DatasetItem>,
    val_source: ValSource,
    classes: Vec<String>,
}

fn run_data<'a>(
    ds: &'a Dataset,
    extras: &'a [Dataset],
    run: &TrainRun,
    progress: &dyn Progress,
) -> Result<RunData<'a>> {
    let cfg = &run.cfg;
    let (mut train_items, val_items, val_source) =
        train_and_val_items(ds, &cfg.train_split, &cfg.val_split)?;
    if train_items.is_empty() {
        bail!(
            "{}: the training split `{}` has no images (splits: {})",
            run.data_dir.display(),
            cfg.train_split,
            ds.describe_splits()
        );
    }
    if !extras.is_empty() {
        let own = train_items.len();
        let mut parts = Vec::new();
        for x in extras {
            let split = if x.splits.is_empty() { "all" } else { "train" };
            let items = x.split(split).map_err(|e| invalid!("--extra-data: {e}"))?;
            if items.is_empty() {
                bail!(
                    "{} (--extra-data): the training split `{split}` has no images (splits: {})",
                    x.root.display(),
                    x.describe_splits()
                );
            }
            parts.push(format!(
                "{} of {} (`{split}`)",
                items.len(),
                x.root.display()
            ));
            train_items.extend(items);
        }
        progress.println(format!(
            "training on {} images: {own} of {} and {}",
            train_items.len(),
            run.data_dir.display(),
            parts.join(", ")
        ));
    }
    let (counts, warnings) = class_counts_and_warnings(&train_items)?;
    if let Some(note) = odisp_data::dataset::warnings_note(&warnings, &run.data_dir) {
        progress.println(format!("note: {note}"));
    }
    let classes = run_classes(cfg, &counts, train_items.len(), &run.data_dir, progress)?;
    Ok(RunData {
        train_items,
        val_items,
        val_source,
        classes,
    })
}

/// The network a new run starts from: fresh weights, or `--init`'s with its class-score rows
/// mapped to the run's classes (`ClassMap`), whose record is returned when it changed anything.
fn initial_net(
    run: &TrainRun,
    cfg: &TrainConfig,
    meta: &ModelMeta,
    data: &[TrainSample],
    device: &Device,
    progress: &dyn Progress,
) -> Result<(OdSsd, Option<serde_json::Value>)> {
    // The fresh weights follow the run's seed, so two runs of one config start alike.
    device.seed(cfg.seed);
    let mut fresh = OdSsd::new(&meta.net_config(), device);
    if cfg.background_prior > 0.0 {
        fresh = fresh.with_background_prior(cfg.background_prior);
    }
    let Some(init) = &run.init else {
        progress.println(format!(
            "starting from freshly initialised weights (seed {}): a run from scratch; --init MODEL starts from a model's weights instead",
            cfg.seed
        ));
        return Ok((fresh, None));
    };
    let mut m =
        modelfile::load(init, device).with_context(|| format!("--init {}", init.display()))?;
    if !m.meta.batchnorm {
        bail!(
            "--init {}: its BatchNorm layers are folded (an exported or inference model); use a training checkpoint or last.odisp/best.odisp of a run",
            init.display()
        );
    }
    // Presets folded at the same stride share their layers' shapes (od320 and od640f8): the
    // maps both have start from the model, the others fresh.
    if m.meta.preset.fold_stride != meta.preset.fold_stride {
        bail!(
            "--init {}: a {} model, but the config's preset is {}, whose layers differ (set preset = \"{}\"{})",
            init.display(),
            m.meta.preset.name,
            meta.preset.name,
            m.meta.preset.name,
            if m.meta.preset.fold_stride == 8 { ", or od640f8 for its network on 640x320 eyes" } else { "" }
        );
    }
    progress.println(format!("starting from the weights of {}", init.display()));
    let (had, has) = (m.net.heads.len(), fresh.heads.len());
    if m.meta.preset != meta.preset {
        progress.println(format!(
            "note: that model is {} ({} maps), this run {} ({} maps): {}",
            m.meta.preset.name,
            had,
            meta.preset.name,
            has,
            match had.cmp(&has) {
                std::cmp::Ordering::Less => format!(
                    "the last {} map(s) start from fresh weights, the rest from the model's",
                    has - had
                ),
                std::cmp::Ordering::Greater =>
                    format!("its last {} map(s) are left out", had - has),
                std::cmp::Ordering::Equal => "every layer starts from the model's weights".into(),
            }
        ));
    }
    if m.meta.variances != meta.variances {
        m.net = crate::dx_unit::convert(m.net, &m.meta.priors, &m.meta.variances, &meta.variances)
            .map_err(|e| invalid!("--init {}: {e}", init.display()))?;
        progress.println(format!(
            "note: that model encodes dx with dx_unit = {}, this run with dx_unit = {}; its dx outputs were rescaled to the run's encoding (the same disparities)",
            m.meta.variances.dx_unit, meta.variances.dx_unit
        ));
    }
    if m.meta.preset == meta.preset && m.meta.priors != meta.priors {
        progress.println(
            "note: that model was trained with another prior layout; this run uses the current one (the heads relearn it)"
                .to_string(),
        );
    }
    let mut map = ClassMap::between(&m.meta.classes, &meta.classes);
    if map.is_identity() {
        return Ok((with_maps_of(m.net, fresh), None));
    }
    if !map.new_classes().is_empty() {
        choose_starts(&mut map, &m, data, run.device.clone(), progress);
    }
    progress.println(format!(
        "classes: {} (the model knew {:?})",
        map.describe(&m.meta.classes),
        m.meta.classes
    ));
    let record = map.to_json(&m.meta.classes);
    let net = map.apply(m.net, &fresh);
    Ok((with_maps_of(net, fresh), Some(record)))
}

/// `net` with `fresh`'s number of maps: the extras and heads it lacks taken from `fresh`, those
/// beyond `fresh`'s count dropped (a model of another preset with the same layers, e.g. od320
/// weights for an od640f8 run, which has one map more).
fn with_maps_of(mut net: OdSsd, fresh: OdSsd) -> OdSsd {
    let (extras, heads) = (fresh.extras.len(), fresh.heads.len());
    net.extras.truncate(extras);
    net.heads.truncate(heads);
    let start = (net.extras.len(), net.heads.len());
    net.extras.extend(fresh.extras.into_iter().skip(start.0));
    net.heads.extend(fresh.heads.into_iter().skip(start.1));
    net
}

/// Training images the starting model looks at to choose where new classes start.
const START_IMAGES: usize = 100;
/// Score from which a detection of the starting model votes (IoU 0.5 with the object).
const START_SCORE: f32 = 0.3;

/// For each new class: the known class the starting model takes most of its training objects for
/// (its best detection at IoU >= 0.5 and score >= [`START_SCORE`], in the first
/// [`START_IMAGES`] training images holding the class), set as the class's `start`.
fn choose_starts(
    map: &mut ClassMap,
    model: &modelfile::Model,
    data: &[TrainSample],
    device: Device,
    progress: &dyn Progress,
) {
    let new: Vec<usize> = (0..map.classes.len())
        .filter(|&c| map.from[c].is_none())
        .collect();
    let images: Vec<&TrainSample> = data
        .iter()
        .filter(|s| s.objects.iter().any(|o| new.contains(&o.class)))
        .take(START_IMAGES)
        .collect();
    let mut det = Detector::from_training(&model.meta, &model.net, device);
    det.decode.score_threshold = START_SCORE;
    let mut votes: Vec<Vec<Option<usize>>> = vec![Vec::new(); map.classes.len()];
    progress.stage("where new classes start", images.len() as u64);
    for s in &images {
        let dets = det.detect(&s.pair).0;
        for o in s.objects.iter().filter(|o| new.contains(&o.class)) {
            let best = dets
                .iter()
                .filter(|d| d.left.iou(&o.left) >= 0.5)
                .max_by(|a, b| a.score.total_cmp(&b.score));
            votes[o.class]
                .push(best.and_then(|d| model.meta.classes.iter().position(|c| *c == d.class)));
        }
        progress.tick();
    }
    progress.finish();
    for &c in &new {
        let v = &votes[c];
        let found = crate::class_map::nearest_known(v, model.meta.classes.len(), 3);
        map.start[c] = found.map(|(k, _)| k);
        progress.println(match found {
            Some((k, n)) => format!(
                "new class {}: the starting model detects {n} of its {} training objects (first {} images) as {}; it starts from {}'s class scores",
                map.classes[c],
                v.len(),
                images.len(),
                model.meta.classes[k],
                model.meta.classes[k]
            ),
            None => format!(
                "new class {}: the starting model takes too few of its {} training objects for one known class; it starts from fresh class scores",
                map.classes[c],
                v.len()
            ),
        });
    }
}

/// What [`prepare`] makes ready: the run's configuration (classes filled in), the model's
/// header, the images in memory and the schedule.
struct Prepared {
    cfg: TrainConfig,
    preset: odisp_ssd::Preset,
    meta: ModelMeta,
    data: Vec<TrainSample>,
    val: Vec<ValSample>,
    steps_per_epoch: usize,
    total_steps: usize,
}

/// Train (or, with `run.resume`, continue) a run: [`prepare`] the data, [`start`] or restore the
/// network and optimiser, then per step of the loader: the optimiser step, its logs, a
/// [`Checkpoints::save`] when due and a validation ([`Validation::after`]) when due.
pub fn train(run: &TrainRun, progress: &dyn Progress) -> Result<RunState> {
    let mut p = prepare(run, progress)?;
    let device = run.device.clone().autodiff();
    let checkpoints = Checkpoints::new(&run.out);
    let (mut net, mut optim, mut state) = match start(run, &mut p, &checkpoints, &device, progress)?
    {
        Start::Train(net, optim, state) => (net, optim, state),
        Start::Finished(state) => return Ok(state),
    };
    let (cfg, meta) = (&p.cfg, &mut p.meta);
    let end_step = run
        .max_steps
        .map_or(p.total_steps, |m| (state.step + m).min(p.total_steps));
    let rx = spawn_loader(
        std::sync::Arc::new(std::mem::take(&mut p.data)),
        cfg.clone(),
        augment_config(cfg, p.preset.eye_width, p.preset.eye_height),
        meta.priors.priors(),
        state.step,
        end_step,
        p.steps_per_epoch,
    );
    let loss_cfg = cfg.loss();
    // the bar (and its ETA) covers what this invocation trains: to --max-steps where given
    progress.stage("training", end_step as u64);
    progress.set_position(state.step as u64);
    let input = (
        2 * p.preset.eye_height as usize,
        p.preset.eye_width as usize,
    );
    let mut steps = StepLog::new(run, state.step, state.seconds);
    let validation = Validation::new(run, &p.val);
    for (step, batch) in rx {
        let lr = cfg.lr_at(step, p.total_steps);
        let (next, t) = crate::train_bench::timed_step(
            net,
            &mut optim,
            batch,
            input,
            meta.anchors,
            &loss_cfg,
            lr,
            &device,
        );
        net = next;
        if !t.loss_value.is_finite() {
            bail!(
                "loss became {} at step {step} (lr {lr:.2e}); stopped. The last good checkpoint (step {}) is named in {}; lower lr or set grad_clip and --resume",
                t.loss_value,
                state.step,
                checkpoints.state_path().display()
            );
        }
        state.step = step + 1;
        steps.record(&mut state, &t, lr, end_step, progress)?;
        let epoch_done = state.step % p.steps_per_epoch == 0;
        if state.step % cfg.checkpoint_steps == 0 || epoch_done || state.step == end_step {
            meta.training = training_record(run, &state, state.step / p.steps_per_epoch);
            checkpoints.save(&net, &optim, &mut state, meta)?;
        }
        let val_now =
            epoch_done || (cfg.val_every_steps > 0 && state.step % cfg.val_every_steps == 0);
        if val_now {
            let train_loss = steps.take_epoch_loss();
            // early stopping counts only the second half of the schedule: in the first, at a
            // high learning rate, the scores of a small validation set wander while the model
            // still improves
            let counts = 2 * state.step > p.total_steps;
            let stop =
                validation.after(&net, meta, &mut state, (train_loss, lr), counts, progress)?;
            if stop && state.step < p.total_steps {
                state.stopped_early = true;
                meta.training = training_record(run, &state, state.step / p.steps_per_epoch);
                checkpoints.save(&net, &optim, &mut state, meta)?;
                progress.println(format!(
                    "stopping early at step {} of {}: {} validations without a better score (patience {}); best.odisp is epoch {}",
                    state.step,
                    p.total_steps,
                    state.stale,
                    cfg.patience,
                    state.best_epoch.map_or("-".into(), |e| e.to_string())
                ));
                break;
            }
            save_json(&checkpoints.state_path(), &state)?;
        }
    }
    progress.finish();
    if state.step < end_step && !state.stopped_early {
        bail!("the data loader stopped early at step {}", state.step);
    }
    Ok(state)
}

/// Check the run folder, choose the classes, write the config (a new run), and load the training
/// and validation images; the schedule follows from the number of training images.
fn prepare(run: &TrainRun, progress: &dyn Progress) -> Result<Prepared> {
    let mut cfg = run.cfg.clone();
    cfg.validate()?;
    check_run_folder(run)?;
    let ds = Dataset::open(&run.data_dir)?;
    let extras = run
        .extra_data
        .iter()
        .map(|d| Dataset::open(d))
        .collect::<odisp_data::error::Result<Vec<_>>>()?;
    let RunData {
        train_items,
        val_items,
        val_source,
        classes,
    } = run_data(&ds, &extras, run, progress)?;
    cfg.classes = classes;

    std::fs::create_dir_all(&run.out).with_context(|| run.out.display().to_string())?;
    if !run.resume {
        std::fs::write(run.out.join("config.toml"), run.cfg.to_toml())?;
    }
    let preset = odisp_ssd::Preset::by_name(&cfg.preset).expect("validated");
    let mut meta = ModelMeta::new(preset.clone(), cfg.classes.clone());
    meta.variances = cfg.variances();

    report_val_source(run, &val_source, &val_items, progress)?;
    progress.stage("loading training images", train_items.len() as u64);
    let (data, skipped) = load_train_items(&train_items, &cfg.classes, cfg.use_difficult, &|| {
        progress.tick()
    })?;
    progress.finish();
    if skipped > 0 {
        progress.println(format!(
            "note: {skipped} objects of classes outside {:?} were left out",
            cfg.classes
        ));
    }
    let val = load_val_items(val_items, cfg.val_images)?;
    let steps_per_epoch = data.len().div_ceil(cfg.batch);
    let epochs = cfg.epochs_for(data.len());
    if cfg.epochs == 0 {
        progress.println(format!(
            "{epochs} epochs ({} steps), chosen for {} training images (about {} images seen, 3 to 30 epochs)",
            epochs * steps_per_epoch,
            data.len(),
            crate::config::AUTO_EPOCH_IMAGES
        ));
    }
    Ok(Prepared {
        cfg,
        preset,
        meta,
        data,
        val,
        steps_per_epoch,
        total_steps: steps_per_epoch * epochs,
    })
}

/// The run's `--extra-data` folders as they are recorded.
fn extra_data_names(run: &TrainRun) -> Vec<String> {
    run.extra_data
        .iter()
        .map(|d| d.display().to_string())
        .collect()
}

/// Where [`start`] leaves a run.
enum Start {
    /// The network, optimiser and run state to train from.
    Train(OdSsd, ModuleOptimizer, RunState),
    /// A resumed run that had already stopped early: nothing to train.
    Finished(RunState),
}

/// The network, optimiser and run state to train from: fresh (or from `--init`) for a new run,
/// the current checkpoint's for `--resume`.
fn start(
    run: &TrainRun,
    p: &mut Prepared,
    checkpoints: &Checkpoints,
    device: &Device,
    progress: &dyn Progress,
) -> Result<Start> {
    let optim: ModuleOptimizer = p.cfg.optimizer();
    if !run.resume {
        let (net, class_map) = initial_net(run, &p.cfg, &p.meta, &p.data, device, progress)?;
        let state = RunState {
            step: 0,
            steps_per_epoch: p.steps_per_epoch,
            best_score: None,
            best_epoch: None,
            seconds: 0.0,
            checkpoint: None,
            init: run.init.as_ref().map(|p| p.display().to_string()),
            class_map,
            stale: 0,
            stopped_early: false,
            extra_data: extra_data_names(run),
        };
        return Ok(Start::Train(net, optim, state));
    }
    let state = checkpoints.state()?;
    if state.extra_data != extra_data_names(run) {
        let list = |v: &[String]| {
            if v.is_empty() {
                "none".to_string()
            } else {
                v.join(", ")
            }
        };
        bail!(
            "--resume: the run trained on --extra-data {}, this command names {}: give the same folders",
            list(&state.extra_data),
            list(&extra_data_names(run))
        );
    }
    if state.steps_per_epoch != p.steps_per_epoch {
        bail!(
            "--resume: the training split changed ({} steps per epoch, the run had {})",
            p.steps_per_epoch,
            state.steps_per_epoch
        );
    }
    if state.stopped_early {
        progress.println(format!(
            "the run stopped early at step {} ({} validations without a better score); nothing to resume",
            state.step, p.cfg.patience
        ));
        return Ok(Start::Finished(state));
    }
    let (ck_model, ck_optim) = checkpoints.current(&state);
    let m = modelfile::load(&ck_model, device)?;
    check_fits("--resume", &ck_model, &m.meta, &p.cfg, &p.preset)?;
    // A run keeps the prior layout it started with, also across a change of the default.
    p.meta.priors = m.meta.priors;
    if m.meta.variances != p.meta.variances {
        bail!(
            "--resume: {} encodes its targets with {:?}, the config asks for {:?}",
            ck_model.display(),
            m.meta.variances,
            p.meta.variances
        );
    }
    let optim = optim
        .load(&ck_optim)
        .map_err(|e| invalid!("--resume: {}: {e}", ck_optim.display()))?;
    // Lines a killed run logged after its last checkpoint are logged again on the way back.
    for f in ["steps.jsonl", "log.jsonl"] {
        truncate_log(&run.out.join(f), state.step)?;
    }
    progress.println(format!(
        "resuming at step {} of {} (epoch {})",
        state.step,
        p.total_steps,
        state.step / p.steps_per_epoch + 1
    ));
    Ok(Start::Train(m.net, optim, state))
}

/// A run's checkpoints. A checkpoint is the pair `ckpt-STEP.odisp` + `ckpt-STEP.optim`, made
/// current by the atomic rewrite of `state.json` that names it; only then is the previous pair
/// removed, so a kill at any point leaves `state.json` naming a complete pair. `last.odisp` is a
/// convenience copy of the current model.
struct Checkpoints {
    out: PathBuf,
}

impl Checkpoints {
    fn new(out: &Path) -> Checkpoints {
        Checkpoints {
            out: out.to_path_buf(),
        }
    }

    fn state_path(&self) -> PathBuf {
        self.out.join("state.json")
    }

    /// The run's `state.json`.
    fn state(&self) -> Result<RunState> {
        let path = self.state_path();
        let text = std::fs::read_to_string(&path)
            .with_context(|| format!("--resume: {}", path.display()))?;
        serde_json::from_str(&text).with_context(|| format!("--resume: {}", path.display()))
    }

    /// The current checkpoint's model and optimiser files (runs from before named checkpoints
    /// kept one `last.odisp` + `last.optim` pair).
    fn current(&self, state: &RunState) -> (PathBuf, PathBuf) {
        let ck = state.checkpoint.clone().unwrap_or_else(|| "last".into());
        (
            self.out.join(format!("{ck}.odisp")),
            self.out.join(format!("{ck}.optim")),
        )
    }

    fn save(
        &self,
        net: &OdSsd,
        optim: &ModuleOptimizer,
        state: &mut RunState,
        meta: &ModelMeta,
    ) -> Result<()> {
        let name = format!("ckpt-{:06}", state.step);
        let model = self.out.join(format!("{name}.odisp"));
        let opt = self.out.join(format!("{name}.optim"));
        modelfile::save(&model, meta, net.clone())?;
        let tmp = self.out.join(format!("{name}.optim.tmp"));
        optim
            .save(&tmp)
            .map_err(|e| invalid!("{}: {e}", tmp.display()))?;
        std::fs::rename(&tmp, &opt)?;
        let previous = state.checkpoint.replace(name.clone());
        save_json(&self.state_path(), state)?;
        if let Some(p) = previous.filter(|p| *p != name) {
            let _ = std::fs::remove_file(self.out.join(format!("{p}.odisp")));
            let _ = std::fs::remove_file(self.out.join(format!("{p}.optim")));
        }
        let tmp = self.out.join("last.odisp.tmp");
        std::fs::copy(&model, &tmp)?;
        std::fs::rename(&tmp, self.out.join("last.odisp"))?;
        Ok(())
    }
}

/// The per-step record: the smoothed loss and positive IoU (the mean of the last 20 steps) on
/// the progress bar and in `steps.jsonl` every 10 steps, the epoch's mean loss, and the run's time.
struct StepLog {
    path: PathBuf,
    batch: usize,
    seconds_before: f64,
    t_run: Instant,
    epoch_loss: (f64, usize),
    recent: std::collections::VecDeque<f32>,
    recent_iou: std::collections::VecDeque<f32>,
    /// (seconds into this process's run, step) of the last [`RATE_STEPS`] steps and the one
    /// before them: the images/s on the progress bar.
    recent_steps: std::collections::VecDeque<(f64, usize)>,
}

/// The images/s on the progress bar count the last this many steps (with the validations among
/// them), not the whole run, so that a pause or a slow start stops counting soon after.
const RATE_STEPS: usize = 100;

/// Images per second over `marks` after adding `(now, step)`: from the oldest of the last
/// `window` steps' marks to now, `batch` images per step.
fn images_per_second(
    marks: &mut std::collections::VecDeque<(f64, usize)>,
    now: f64,
    step: usize,
    batch: usize,
    window: usize,
) -> f64 {
    marks.push_back((now, step));
    while marks.len() > window + 1 {
        marks.pop_front();
    }
    let (t0, s0) = marks[0];
    step.saturating_sub(s0) as f64 * batch as f64 / (now - t0).max(1e-9)
}

impl StepLog {
    fn new(run: &TrainRun, start_step: usize, seconds_before: f64) -> StepLog {
        StepLog {
            path: run.out.join("steps.jsonl"),
            batch: run.cfg.batch,
            seconds_before,
            t_run: Instant::now(),
            epoch_loss: (0.0, 0),
            recent: Default::default(),
            recent_iou: Default::default(),
            recent_steps: [(0.0, start_step)].into(),
        }
    }

    /// Mean of the last 20 values pushed.
    fn window_mean(w: &mut std::collections::VecDeque<f32>, v: f32) -> f32 {
        w.push_back(v);
        if w.len() > 20 {
            w.pop_front();
        }
        w.iter().sum::<f32>() / w.len() as f32
    }

    fn record(
        &mut self,
        state: &mut RunState,
        t: &crate::train_bench::StepTimes,
        lr: f64,
        end_step: usize,
        progress: &dyn Progress,
    ) -> Result<()> {
        state.seconds = self.seconds_before + self.t_run.elapsed().as_secs_f64();
        self.epoch_loss.0 += t.loss_value as f64;
        self.epoch_loss.1 += 1;
        let avg = Self::window_mean(&mut self.recent, t.loss_value);
        progress.set_position(state.step as u64);
        let avg_iou = t
            .positive_iou
            .map(|iou| Self::window_mean(&mut self.recent_iou, iou));
        let rate = images_per_second(
            &mut self.recent_steps,
            self.t_run.elapsed().as_secs_f64(),
            state.step,
            self.batch,
            RATE_STEPS,
        );
        progress.message(match avg_iou {
            Some(iou) => format!(
                "loss {avg:.3} lr {lr:.1e} pos {} iou {iou:.3}, {rate:.1} img/s",
                t.positives
            ),
            None => format!(
                "loss {avg:.3} lr {lr:.1e} pos {}, {rate:.1} img/s",
                t.positives
            ),
        });
        if state.step % 10 == 0 || state.step == end_step {
            let mut line = serde_json::json!({"step": state.step, "loss": avg, "lr": lr});
            if let Some(iou) = avg_iou {
                line["positive_iou"] = serde_json::json!(iou);
            }
            write_json_line(&self.path, &line)?;
        }
        Ok(())
    }

    /// The mean training loss since the last call, and a fresh start for the next.
    fn take_epoch_loss(&mut self) -> f64 {
        let (sum, n) = std::mem::take(&mut self.epoch_loss);
        sum / n.max(1) as f64
    }
}

/// A validation and what follows from it: the `log.jsonl` line, an `epoch-NNN.odisp` copy where
/// the config asks for one, `best.odisp` on a better score, and the early-stopping count.
struct Validation<'a> {
    run: &'a TrainRun,
    val: &'a [ValSample],
}

impl Validation<'_> {
    fn new<'a>(run: &'a TrainRun, val: &'a [ValSample]) -> Validation<'a> {
        Validation { run, val }
    }

    /// Validate the network as it stands; true when the run should stop early. A validation
    /// without a better score counts towards `patience` only where `counts` (the second half of
    /// the schedule).
    fn after(
        &self,
        net: &OdSsd,
        meta: &ModelMeta,
        state: &mut RunState,
        (train_loss, lr): (f64, f64),
        counts: bool,
        progress: &dyn Progress,
    ) -> Result<bool> {
        let cfg = &self.run.cfg;
        let out = &self.run.out;
        let epoch = state.step / state.steps_per_epoch;
        let epoch_done = state.step % state.steps_per_epoch == 0;
        let det = validation_detector(meta, net, self.run.device.clone(), cfg.val_score_threshold);
        let v = validate(&det, self.val, cfg.val_score_threshold);
        let log = EpochLog {
            epoch,
            step: state.step,
            samples: state.step * cfg.batch,
            train_loss,
            lr,
            val_precision: v.precision,
            val_recall: v.recall,
            val_mean_abs_dx: v.mean_abs_dx,
            val_within_3px: v.within_3px,
            seconds: state.seconds,
        };
        write_json_line(&out.join("log.jsonl"), &log)?;
        let op = v.operating_point.as_ref().map_or(String::new(), |o| {
            format!(
                "; best F1 at score {:.2} (precision {:.3} recall {:.3})",
                o.score_threshold, o.precision, o.recall
            )
        });
        progress.println(format!(
            "epoch {epoch} step {}: loss {:.3}, val precision {:.3} recall {:.3} mean |dx err| {}{op}",
            state.step,
            log.train_loss,
            v.precision,
            v.recall,
            v.mean_abs_dx.map_or("-".into(), |x| format!("{x:.2} px"))
        ));
        if epoch_done && cfg.checkpoint_every > 0 && epoch % cfg.checkpoint_every == 0 {
            modelfile::save(
                &out.join(format!("epoch-{epoch:03}.odisp")),
                meta,
                net.clone(),
            )?;
        }
        let score = v.score();
        let better = state.best_score.map_or(true, |b| score > b);
        if better {
            state.best_score = Some(score);
            state.best_epoch = Some(epoch);
            let best = ModelMeta {
                operating_point: v.operating_point.clone(),
                ..meta.clone()
            };
            modelfile::save(&out.join("best.odisp"), &best, net.clone())?;
        }
        Ok(early_stop(&mut state.stale, better, counts, cfg.patience))
    }
}

/// Early stopping's count after one validation: a better score resets it, one that is not
/// better adds to it where `counts` (the second half of the schedule); true once it reaches
/// `patience` (0: never).
fn early_stop(stale: &mut usize, better: bool, counts: bool, patience: usize) -> bool {
    if better {
        *stale = 0;
    } else if counts {
        *stale += 1;
    }
    patience > 0 && *stale >= patience
}

#[cfg(test)]
mod tests {
    use super::*;

    /// od320 weights in an od640f8 network: its six maps' layers are the model's, the seventh
    /// map's extra and head the fresh network's; the other way round the seventh is dropped.
    #[test]
    fn a_model_of_fewer_maps_lends_the_maps_it_has() {
        use crate::class_map::values;
        use crate::model::NetConfig;
        use odisp_ssd::Preset;
        let device = Device::flex();
        device.seed(3);
        let small = OdSsd::new(&NetConfig::new(Preset::od320(), 4), &device);
        device.seed(4);
        let large = OdSsd::new(&NetConfig::new(Preset::od640f8(), 4), &device);
        assert_eq!((small.heads.len(), large.heads.len()), (6, 7));
        let w = |h: &crate::model::Head| values(h.loc.weight.val());
        let (small_heads, large_heads): (Vec<_>, Vec<_>) = (
            small.heads.iter().map(w).collect(),
            large.heads.iter().map(w).collect(),
        );
        let large_extra = values(large.extras[4].pointwise.conv.weight.val());
        let conv1 = values(small.conv1.conv.weight.val());
        assert_ne!(small_heads[0], large_heads[0], "different seeds");
        let grown = with_maps_of(small, large);
        assert_eq!((grown.extras.len(), grown.heads.len()), (5, 7));
        let got: Vec<_> = grown.heads.iter().map(w).collect();
        assert_eq!(got[..6], small_heads[..]);
        assert_eq!(got[6], large_heads[6]);
        assert_eq!(
            values(grown.extras[4].pointwise.conv.weight.val()),
            large_extra
        );
        assert_eq!(values(grown.conv1.conv.weight.val()), conv1);
        // and it runs at the larger size, with one output per map
        let x = burn::tensor::Tensor::<4>::zeros([1, 3, 640, 640], &device);
        assert_eq!(grown.forward(x).len(), 7);
        device.seed(5);
        let small2 = OdSsd::new(&NetConfig::new(Preset::od320(), 4), &device);
        let shrunk = with_maps_of(grown, small2);
        assert_eq!((shrunk.extras.len(), shrunk.heads.len()), (4, 6));
        assert_eq!(
            shrunk.heads.iter().map(w).collect::<Vec<_>>()[..],
            small_heads[..]
        );
    }

    /// The bar's images/s is that of the last `window` steps: a long pause stops counting once
    /// that many steps are past it.
    #[test]
    fn the_image_rate_forgets_a_pause_after_its_window() {
        let mut marks: std::collections::VecDeque<(f64, usize)> = [(0.0, 0)].into();
        // steps 1-10 at 0.5 s each, then a 100 s pause before step 11, then 0.5 s each again
        let mut t = 0.0;
        let mut rates = Vec::new();
        for step in 1..=30 {
            t += if step == 11 { 100.5 } else { 0.5 };
            rates.push(images_per_second(&mut marks, t, step, 16, 5));
        }
        assert_eq!(rates[9], 32.0, "before the pause: 16 images per 0.5 s");
        assert!(
            rates[10] < 1.0,
            "the pause counts while in the window: {}",
            rates[10]
        );
        assert!(rates[14] < 1.0, "still in the last 5 steps: {}", rates[14]);
        assert_eq!(rates[15], 32.0, "five steps after it, gone");
        assert_eq!(rates[29], 32.0);
        assert_eq!(marks.len(), 6);
    }

    /// Validations that bring nothing better stop the run after `patience` of them, counted in
    /// the second half of the schedule only; a better one starts the count again; 0 never stops.
    #[test]
    fn early_stopping_counts_the_second_half_only() {
        // (better, second half) per validation, and whether the run stops after it
        let run = [
            (true, false, false),
            (false, false, false),
            (false, false, false),
            (false, false, false),
            (false, true, false),
            (true, true, false),
            (false, true, false),
            (false, true, false),
            (false, true, true),
        ];
        let mut stale = 0;
        for (i, &(better, counts, stops)) in run.iter().enumerate() {
            assert_eq!(
                early_stop(&mut stale, better, counts, 3),
                stops,
                "validation {i}"
            );
        }
        let mut stale = 0;
        assert!((0..20).all(|_| !early_stop(&mut stale, false, true, 0)));
    }

    #[test]
    fn checkpoints_are_scored_at_their_operating_point() {
        let at_half = ValResult {
            precision: 0.9,
            recall: 0.5,
            mean_abs_dx: Some(1.0),
            within_3px: None,
            operating_point: None,
        };
        // F1 at 0.5: 2 * 0.9 * 0.5 / 1.4
        assert!((at_half.score() - (0.9 / 1.4 - 0.05)).abs() < 1e-12);
        let with_op = ValResult {
            operating_point: Some(OperatingPoint {
                score_threshold: 0.3,
                precision: 0.8,
                recall: 0.8,
                images: 10,
                chosen_on: "test".into(),
            }),
            ..at_half
        };
        assert!((with_op.score() - (0.8 - 0.05)).abs() < 1e-12);
    }
    use odisp_data::dataset::Layout;
    use std::collections::BTreeMap;

    fn dataset(n: usize, splits: &[(&str, std::ops::Range<usize>)]) -> Dataset {
        let id = |i: usize| format!("{i:06}");
        Dataset {
            root: PathBuf::from("/nowhere"),
            layout: Layout::Voc,
            items: (0..n)
                .map(|i| DatasetItem {
                    id: id(i),
                    image: PathBuf::from(format!("/nowhere/{}.png", id(i))),
                    annotation: None,
                    disparity: None,
                    calibration: None,
                })
                .collect(),
            splits: splits
                .iter()
                .map(|(name, r)| (name.to_string(), r.clone().map(id).collect()))
                .collect::<BTreeMap<_, _>>(),
        }
    }

    fn ids(items: &[&DatasetItem]) -> Vec<String> {
        items.iter().map(|i| i.id.clone()).collect()
    }

    #[test]
    fn a_validation_split_is_used_as_it_is() {
        let ds = dataset(30, &[("train", 0..25), ("val", 25..30)]);
        let (t, v, src) = train_and_val_items(&ds, "train", "val").unwrap();
        assert_eq!((t.len(), v.len(), src), (25, 5, ValSource::Split));
    }

    #[test]
    fn without_a_validation_split_a_tenth_of_training_is_set_aside_the_same_way_every_time() {
        // no val split, and an empty one
        for ds in [
            dataset(95, &[("train", 0..95)]),
            dataset(95, &[("train", 0..95), ("val", 0..0)]),
        ] {
            let (t, v, src) = train_and_val_items(&ds, "train", "val").unwrap();
            assert_eq!(src, ValSource::Carved);
            assert_eq!((t.len(), v.len()), (85, 10));
            let (tv, vv) = (ids(&t), ids(&v));
            assert!(
                vv.iter().all(|i| !tv.contains(i)),
                "validation images also train"
            );
            assert_eq!(vv[0], "000008", "every 9th image, from the 9th");
            let again = train_and_val_items(&ds, "train", "val").unwrap();
            assert_eq!(ids(&again.1), vv);
        }
        // capped for large sets
        let ds = dataset(5000, &[("train", 0..5000)]);
        let (t, v, _) = train_and_val_items(&ds, "train", "val").unwrap();
        assert_eq!((t.len(), v.len()), (4800, MAX_CARVED_VAL));
    }

    #[test]
    fn a_flat_folder_trains_on_everything_and_carves_its_validation() {
        let ds = dataset(20, &[]);
        let (t, v, src) = train_and_val_items(&ds, "train", "val").unwrap();
        assert_eq!((t.len(), v.len(), src), (18, 2, ValSource::Carved));
        // a tiny set is validated on its training images, and says so
        let ds = dataset(4, &[]);
        let (t, v, src) = train_and_val_items(&ds, "train", "val").unwrap();
        assert_eq!((t.len(), v.len(), src), (4, 4, ValSource::Training));
        // the same split named twice
        let ds = dataset(30, &[("train", 0..30)]);
        let (_, _, src) = train_and_val_items(&ds, "train", "train").unwrap();
        assert_eq!(src, ValSource::Training);
        // a missing training split is still an error
        let ds = dataset(30, &[("val", 0..30)]);
        assert!(train_and_val_items(&ds, "train", "val").is_err());
    }
}
