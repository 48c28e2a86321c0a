//! The training configuration: every hyperparameter in one TOML file (see `configs/od320.toml`);
//! command-line flags override single fields.

use crate::error::{invalid, Result};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Training images seen in a run whose `epochs` is 0 (automatic): at od320, batch 16, 400 steps,
/// about 6 minutes on a 2-core AVX2 CPU (0.9 s per step), so that a few hundred labelled pairs
/// fine-tune within a quarter of an hour, validation included; early stopping ends it sooner
/// when the validation score stalls. Twice as many (30 epochs for 405 images) and a 2.5 times
/// higher peak learning rate gave no better model (docs/experiments/README.md, dev-cars).
pub const AUTO_EPOCH_IMAGES: usize = 6400;

/// The released fine-tune recipe (`configs/finetune.toml`): what `odisp train --data DIR` runs
/// from the bundled model when no config is given.
pub const FINETUNE_RECIPE: &str = include_str!("../../../configs/finetune.toml");

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrainConfig {
    /// Input preset: od320 (320x160 per eye) or od640 (640x320).
    pub preset: String,
    /// Class names in label order; empty = every class found in the training split, sorted.
    pub classes: Vec<String>,
    pub train_split: String,
    pub val_split: String,
    /// Validation images used after each epoch (0 = all of the split).
    pub val_images: usize,
    pub batch: usize,
    /// Passes over the training images; 0 = chosen from the training set's size
    /// ([`TrainConfig::epochs_for`]: about [`AUTO_EPOCH_IMAGES`] images seen, 3 to 30 epochs).
    pub epochs: usize,
    /// Early stopping: end the run when this many validations in a row bring no better
    /// validation score (0 = train the whole schedule). `best.odisp` holds the best one.
    pub patience: usize,
    /// Optimiser: AdamW with this peak learning rate and decoupled weight decay.
    pub lr: f64,
    pub weight_decay: f32,
    /// Linear warm-up steps, then cosine decay to `min_lr` at the last step.
    pub warmup_steps: usize,
    pub min_lr: f64,
    /// Clip the gradient norm of each parameter at this value (0 = off).
    pub grad_clip: f32,
    pub seed: u64,
    /// Write the resumable checkpoint (and `last.odisp`) every this many steps, and an
    /// `epoch-NNN.odisp` copy every `checkpoint_every` epochs (0 = none: only `best.odisp`,
    /// `last.odisp` and the checkpoint `--resume` needs are kept).
    pub checkpoint_steps: usize,
    pub checkpoint_every: usize,
    /// Matching and loss: priors at IoU >= `iou_threshold`, or at least `relative_positive` times
    /// the object's best prior IoU (1 = only the best), are positives.
    pub iou_threshold: f32,
    pub relative_positive: f32,
    /// Unmatched priors overlapping an object by at least `min(0.5 * its best prior IoU,
    /// ignore_cap)` are left out of the class loss (never mined as negatives); 0 turns that
    /// ignore zone off, so that near misses are taught as background.
    pub ignore_cap: f32,
    pub neg_pos_ratio: f32,
    pub dx_weight: f32,
    /// dx target unit in network-input pixels (0 = relative to the prior's width, SSD-style;
    /// see `odisp_ssd::encode`). Stored in the model file's `variances.dx_unit`.
    pub dx_unit: f32,
    /// IoU-aware class targets: a positive prior's class target is `clamp((IoU - quality_low) /
    /// (quality_high - quality_low), 0, 1)` with the IoU of the box it predicts (background gets
    /// the rest), instead of 1; the score then says how well the box is placed.
    pub quality_target: bool,
    pub quality_low: f32,
    pub quality_high: f32,
    /// Train on objects marked difficult too.
    pub use_difficult: bool,
    pub augment: AugmentSettings,
    /// Score threshold of the validation detections.
    pub val_score_threshold: f32,
    /// Also validate every this many steps (0 = only at the end of each epoch).
    pub val_every_steps: usize,
    /// Initial background probability of every prior (0 = plain initialisation): the class
    /// scores' biases start so that softmax gives this to background, which keeps the first
    /// steps from being spent on thousands of easy negatives.
    pub background_prior: f32,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AugmentSettings {
    pub flip: f64,
    pub crop: f64,
    pub expand: f64,
    pub max_expand: f32,
    pub min_crop: f32,
    pub vertical_offset: i32,
    /// Largest shift (columns at the network's size) of the right eye to the left, which adds
    /// that much to every disparity; 0 = off. Breaks the monocular cue "row and size give dx".
    pub disparity_shift: i32,
    /// How often the disparity shift is applied.
    pub disparity_shift_probability: f64,
    /// Largest shift (network columns) of one object's right-eye patch, which changes that
    /// object's disparity alone (from -dx/2 to this); 0 = off. Breaks "size and row give dx"
    /// within a scene, which the global shift leaves intact.
    pub object_shift: i32,
    /// How often each object is shifted.
    pub object_shift_probability: f64,
    pub photometric: bool,
}

impl Default for AugmentSettings {
    fn default() -> Self {
        AugmentSettings {
            flip: 0.5,
            crop: 0.4,
            expand: 0.2,
            max_expand: 1.6,
            min_crop: 0.5,
            vertical_offset: 2,
            disparity_shift: 24,
            disparity_shift_probability: 0.7,
            object_shift: 0,
            object_shift_probability: 0.0,
            photometric: true,
        }
    }
}

/// The defaults are `configs/od320.toml` (the from-scratch recipe; a test checks that they agree).
impl Default for TrainConfig {
    fn default() -> Self {
        TrainConfig {
            preset: "od320".into(),
            classes: Vec::new(),
            train_split: "train".into(),
            val_split: "val".into(),
            val_images: 50,
            batch: 16,
            epochs: 6,
            patience: 0,
            lr: 1e-3,
            weight_decay: 1e-4,
            warmup_steps: 50,
            min_lr: 1e-5,
            grad_clip: 5.0,
            seed: 1,
            checkpoint_steps: 50,
            checkpoint_every: 0,
            iou_threshold: 0.5,
            relative_positive: 0.7,
            ignore_cap: odisp_ssd::DEFAULT_IGNORE_CAP,
            neg_pos_ratio: 3.0,
            dx_weight: 2.0,
            dx_unit: 0.0,
            quality_target: false,
            quality_low: 0.25,
            quality_high: 0.75,
            use_difficult: false,
            augment: AugmentSettings::default(),
            val_score_threshold: 0.5,
            val_every_steps: 100,
            background_prior: 0.99,
        }
    }
}

impl TrainConfig {
    pub fn load(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
        Self::parse(&text, path)
    }

    /// Parse a configuration's text (not yet validated); `path` only names it in messages.
    pub fn parse(text: &str, path: &Path) -> Result<Self> {
        toml::from_str(text).map_err(|e| {
            // one line: FILE:LINE: message (toml's own text spans several lines)
            let line = e.span().map_or(String::new(), |s| {
                format!(
                    ":{}",
                    text.get(..s.start).unwrap_or(text).matches('\n').count() + 1
                )
            });
            invalid!("{}{line}: {}", path.display(), e.message().trim())
        })
    }

    /// The released fine-tune recipe ([`FINETUNE_RECIPE`]).
    pub fn finetune() -> Self {
        toml::from_str(FINETUNE_RECIPE).expect("configs/finetune.toml parses")
    }

    pub fn to_toml(&self) -> String {
        odisp_core::float_text::tidy_f32_literals(
            &toml::to_string_pretty(self).expect("config serialises"),
        )
    }

    pub fn validate(&self) -> Result<()> {
        if odisp_ssd::Preset::by_name(&self.preset).is_none() {
            return Err(invalid!(
                "preset `{}`: expected {}",
                self.preset,
                odisp_ssd::Preset::NAMES
            ));
        }
        if self.batch == 0 {
            return Err(invalid!("batch = 0: expected at least 1"));
        }
        in_range("epochs", self.epochs as f64, 0.0, 100_000.0)?;
        if !(self.lr > 0.0 && self.lr.is_finite()) || self.min_lr < 0.0 || self.min_lr > self.lr {
            return Err(invalid!(
                "lr {} / min_lr {}: need 0 <= min_lr <= lr, lr > 0",
                self.lr,
                self.min_lr
            ));
        }
        if !(self.relative_positive > 0.0 && self.relative_positive <= 1.0) {
            return Err(invalid!(
                "relative_positive {}: expected a fraction in (0, 1]",
                self.relative_positive
            ));
        }
        if !(0.0..=1.0).contains(&self.ignore_cap) {
            return Err(invalid!(
                "ignore_cap {}: expected an IoU in [0, 1] (0 = no ignore zone)",
                self.ignore_cap
            ));
        }
        if !(0.0..1.0).contains(&self.background_prior) {
            return Err(invalid!(
                "background_prior {}: expected 0 (off) or a probability below 1",
                self.background_prior
            ));
        }
        if !(self.dx_unit >= 0.0 && self.dx_unit.is_finite()) {
            return Err(invalid!(
                "dx_unit {}: expected 0 (relative to the prior width) or a positive number of pixels",
                self.dx_unit
            ));
        }
        if !(0.0 <= self.quality_low
            && self.quality_low < self.quality_high
            && self.quality_high <= 1.0)
        {
            return Err(invalid!(
                "quality_low {} / quality_high {}: need 0 <= quality_low < quality_high <= 1",
                self.quality_low,
                self.quality_high
            ));
        }
        if self.checkpoint_steps == 0 {
            return Err(invalid!("checkpoint_steps = 0: expected at least 1"));
        }
        self.validate_ranges()
    }

    /// Every numeric field inside its range (NaN and infinities refused): the first field out
    /// of range, its value and the range allowed.
    fn validate_ranges(&self) -> Result<()> {
        let a = &self.augment;
        let fraction = [
            ("weight_decay", self.weight_decay as f64),
            ("iou_threshold", self.iou_threshold as f64),
            ("val_score_threshold", self.val_score_threshold as f64),
            ("augment.flip", a.flip),
            ("augment.crop", a.crop),
            ("augment.expand", a.expand),
            (
                "augment.disparity_shift_probability",
                a.disparity_shift_probability,
            ),
            (
                "augment.object_shift_probability",
                a.object_shift_probability,
            ),
        ];
        for (name, v) in fraction {
            in_range(name, v, 0.0, 1.0)?;
        }
        in_range("grad_clip", self.grad_clip as f64, 0.0, 1e6)?;
        in_range("neg_pos_ratio", self.neg_pos_ratio as f64, 0.0, 1000.0)?;
        in_range("dx_weight", self.dx_weight as f64, 0.0, 1000.0)?;
        in_range("augment.max_expand", a.max_expand as f64, 1.0, 4.0)?;
        in_range("augment.min_crop", a.min_crop as f64, 0.05, 1.0)?;
        in_range(
            "augment.vertical_offset",
            a.vertical_offset as f64,
            0.0,
            64.0,
        )?;
        in_range(
            "augment.disparity_shift",
            a.disparity_shift as f64,
            0.0,
            640.0,
        )?;
        in_range("augment.object_shift", a.object_shift as f64, 0.0, 640.0)?;
        in_range("batch", self.batch as f64, 1.0, 1024.0)?;
        if self.iou_threshold <= 0.0 {
            return Err(invalid!(
                "iou_threshold {}: expected an IoU in (0, 1]",
                self.iou_threshold
            ));
        }
        Ok(())
    }

    /// The epochs of a run on `n_train` training images: `epochs` where set, else about
    /// [`AUTO_EPOCH_IMAGES`] images seen in all (`round(AUTO_EPOCH_IMAGES / n_train)`), at least
    /// 3 and at most 30 epochs.
    pub fn epochs_for(&self, n_train: usize) -> usize {
        if self.epochs > 0 {
            return self.epochs;
        }
        let e = (AUTO_EPOCH_IMAGES as f64 / n_train.max(1) as f64).round() as usize;
        e.clamp(3, 30)
    }

    /// The target encoding of this configuration.
    pub fn variances(&self) -> odisp_ssd::Variances {
        odisp_ssd::Variances {
            dx_unit: self.dx_unit,
            ..odisp_ssd::Variances::default()
        }
    }

    /// The loss settings of this configuration.
    pub fn loss(&self) -> crate::loss::LossConfig {
        crate::loss::LossConfig {
            neg_pos_ratio: self.neg_pos_ratio,
            dx_weight: self.dx_weight,
            quality: self.quality(),
            ..crate::loss::LossConfig::default()
        }
    }

    /// The optimiser of this configuration: AdamW with its weight decay, and gradient-norm
    /// clipping where `grad_clip > 0`.
    pub fn optimizer(&self) -> burn::optim::ModuleOptimizer {
        let mut adamw = burn::optim::AdamWConfig::new().with_weight_decay(self.weight_decay);
        if self.grad_clip > 0.0 {
            adamw = adamw.with_grad_clipping(Some(
                burn::grad_clipping::GradientClippingConfig::Norm(self.grad_clip),
            ));
        }
        adamw.init()
    }

    /// The IoU-aware class targets of this configuration, if on.
    pub fn quality(&self) -> Option<crate::loss::Quality> {
        self.quality_target.then(|| crate::loss::Quality {
            low: self.quality_low,
            high: self.quality_high,
            variances: self.variances(),
        })
    }

    /// Learning rate at `step` of `total`.
    pub fn lr_at(&self, step: usize, total: usize) -> f64 {
        if step < self.warmup_steps {
            return self.lr * (step + 1) as f64 / self.warmup_steps as f64;
        }
        let span = total.saturating_sub(self.warmup_steps).max(1) as f64;
        let t = ((step - self.warmup_steps) as f64 / span).min(1.0);
        self.min_lr + 0.5 * (self.lr - self.min_lr) * (1.0 + (std::f64::consts::PI * t).cos())
    }
}

/// `name = v` must lie in `[lo, hi]` (NaN never does).
fn in_range(name: &str, v: f64, lo: f64, hi: f64) -> Result<()> {
    if v >= lo && v <= hi {
        Ok(())
    } else {
        Err(invalid!(
            "{name} = {v}: expected a finite number in [{lo}, {hi}]"
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_toml_error_is_one_line_naming_the_file_and_line() {
        let e = TrainConfig::parse("epochs = 3\nbogus = 1\n", Path::new("c.toml"))
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("c.toml:2: unknown field `bogus`"), "{e}");
        assert!(!e.contains('\n'), "{e}");
        let e = TrainConfig::parse("epochs = \"x\"\n", Path::new("c.toml"))
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("c.toml:1: ") && !e.contains('\n'), "{e}");
    }

    #[test]
    fn the_defaults_are_the_documented_from_scratch_recipe() {
        let file = TrainConfig::parse(
            include_str!("../../../configs/od320.toml"),
            Path::new("configs/od320.toml"),
        )
        .unwrap();
        assert_eq!(file, TrainConfig::default());
        // and the fine-tune recipe names every field too, so no default leaks into it unseen
        let text = FINETUNE_RECIPE;
        for field in toml::to_string(&TrainConfig::default())
            .unwrap()
            .lines()
            .filter_map(|l| l.split_once(" = ").map(|(k, _)| k.to_string()))
        {
            assert!(
                text.lines().any(|l| l.starts_with(&format!("{field} = "))),
                "finetune.toml lacks {field}"
            );
        }
    }

    #[test]
    fn toml_round_trip_and_partial_files() {
        let c = TrainConfig::default();
        assert_eq!(toml::from_str::<TrainConfig>(&c.to_toml()).unwrap(), c);
        let p: TrainConfig = toml::from_str("batch = 4\n[augment]\nflip = 0.0\n").unwrap();
        assert_eq!(p.batch, 4);
        assert_eq!(p.augment.flip, 0.0);
        assert_eq!(p.epochs, c.epochs);
        let e = toml::from_str::<TrainConfig>("bacth = 4\n")
            .unwrap_err()
            .to_string();
        assert!(e.to_string().contains("bacth"), "{e}");
    }

    #[test]
    fn quality_targets_need_an_increasing_iou_range() {
        let on = TrainConfig {
            quality_target: true,
            ..TrainConfig::default()
        };
        assert!(on.validate().is_ok());
        let q = on.quality().expect("on");
        assert_eq!(
            (q.target(0.25), q.target(0.5), q.target(0.9)),
            (0.0, 0.5, 1.0)
        );
        assert!(TrainConfig::default().quality().is_none());
        let bad = TrainConfig {
            quality_low: 0.6,
            quality_high: 0.5,
            ..on
        };
        let e = bad.validate().unwrap_err().to_string();
        assert!(e.contains("quality_low 0.6"), "{e}");
    }

    #[test]
    fn schedule_warms_up_then_decays() {
        let c = TrainConfig {
            warmup_steps: 10,
            lr: 1e-3,
            min_lr: 1e-5,
            ..TrainConfig::default()
        };
        assert!((c.lr_at(0, 100) - 1e-4).abs() < 1e-12);
        assert!((c.lr_at(9, 100) - 1e-3).abs() < 1e-12);
        assert!((c.lr_at(10, 100) - 1e-3).abs() < 1e-9);
        assert!((c.lr_at(100, 100) - 1e-5).abs() < 1e-9);
        assert!(c.lr_at(50, 100) < c.lr_at(30, 100));
    }

    /// Values that passed validation and then panicked or corrupted a run (issue reproductions):
    /// each is refused, naming the field.
    #[test]
    fn out_of_range_values_are_refused_naming_the_field() {
        let cases = [
            ("[augment]\nflip = 1.5", "augment.flip"),
            (
                "[augment]\ndisparity_shift_probability = 2.0",
                "augment.disparity_shift_probability",
            ),
            ("[augment]\ncrop = 1.0\nmin_crop = 1.5", "augment.min_crop"),
            ("[augment]\ncrop = 1.0\nmin_crop = nan", "augment.min_crop"),
            (
                "[augment]\nexpand = 1.0\nmax_expand = 1e30",
                "augment.max_expand",
            ),
            ("weight_decay = nan", "weight_decay"),
            ("dx_weight = nan", "dx_weight"),
            ("grad_clip = inf", "grad_clip"),
            ("batch = 100000", "batch"),
        ];
        for (toml_text, field) in cases {
            let cfg: TrainConfig = toml::from_str(toml_text).expect(toml_text);
            let err = cfg.validate().expect_err(toml_text).to_string();
            assert!(err.starts_with(field), "{toml_text}: {err}");
        }
        assert!(TrainConfig::default().validate().is_ok());
    }

    #[test]
    fn automatic_epochs_follow_the_training_set_size() {
        let auto = TrainConfig::finetune();
        assert_eq!(
            auto.epochs, 0,
            "the fine-tune recipe sizes its own schedule"
        );
        assert!(auto.validate().is_ok());
        assert!(auto.classes.is_empty(), "classes come from the data");
        assert_eq!(auto.epochs_for(400), 16);
        assert_eq!(auto.epochs_for(4000), 3);
        assert_eq!(auto.epochs_for(50), 30);
        assert_eq!(auto.epochs_for(250), 26);
        assert_eq!(auto.epochs_for(0), 30);
        let fixed = TrainConfig { epochs: 5, ..auto };
        assert_eq!(fixed.epochs_for(400), 5);
    }
}
