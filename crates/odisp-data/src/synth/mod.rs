//! Synthetic stereo street scenes with exact ground truth, deterministic for a seed.
//!
//! Each image is drawn from its own random stream (seed and index), so images can be made in
//! parallel and any one regenerated alone. See [`scene`] for the world model and [`render`] for how
//! both eyes, the dense disparity and the annotations are produced.

pub mod render;
pub mod scene;
pub mod sequence;
pub mod style;
pub mod texture;

use crate::dataset::DatasetWriter;
use crate::error::Result;
use crate::voc::{Annotation, ObjectPair};
use odisp_core::calib::Calibration;
use odisp_core::disparity::EdgeTolerance;
use odisp_core::dispmap::DispMap;
use odisp_core::stereo::{save_rgb, StereoPair};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use std::collections::BTreeMap;
use std::path::Path;

pub use render::SynthObject;
pub use scene::{CLASSES, DEFAULT_CLASSES};
pub use style::{PhotoSet, SynthStyle};

/// Everything `odisp synth` needs.
#[derive(Debug, Clone)]
pub struct SynthConfig {
    pub count: usize,
    pub seed: u64,
    pub eye_width: u32,
    pub eye_height: u32,
    pub classes: Vec<String>,
    pub max_objects: usize,
    pub dy_max: f32,
    /// Supersampling per axis (2 = 4 samples per pixel).
    pub supersample: u32,
    /// `png` (lossless, default) or `jpg`.
    pub format: String,
    pub val_fraction: f64,
    pub test_fraction: f64,
    /// The world drawn from ([`SynthStyle::street`] by default).
    pub style: SynthStyle,
    /// Named rigs, each with its own largest vertical misalignment (overriding `dy_max`): image
    /// `i` is taken with rig `i mod n`, whose name its calibration file records. Empty: one rig,
    /// unnamed.
    pub rigs: Vec<(String, f32)>,
}

impl Default for SynthConfig {
    fn default() -> Self {
        SynthConfig {
            count: 50,
            seed: 1,
            eye_width: 640,
            eye_height: 320,
            classes: DEFAULT_CLASSES.iter().map(|s| s.to_string()).collect(),
            max_objects: 10,
            dy_max: 0.0,
            supersample: 2,
            format: "png".into(),
            val_fraction: 0.1,
            test_fraction: 0.1,
            style: SynthStyle::street(),
            rigs: Vec::new(),
        }
    }
}

/// One generated image.
pub struct SynthSample {
    pub id: String,
    pub pair: StereoPair,
    pub dense: DispMap,
    pub annotation: Annotation,
    pub objects: Vec<SynthObject>,
    /// Per left pixel, the scene index of the visible object (`SynthObject::index`) or -1.
    pub left_ids: Vec<i32>,
    /// Per right pixel: index of the visible object, or -1.
    pub right_ids: Vec<i32>,
    /// The scene's rig: focal length (pixels at this width) and baseline, for distances.
    pub calibration: Calibration,
    /// The rig's name, when the set mixes named rigs ([`SynthConfig::rigs`]).
    pub rig: Option<String>,
}

pub(crate) fn stream_seed(seed: u64, index: usize) -> u64 {
    // splitmix64 of (seed, index): independent streams per image
    let mut z = seed
        .wrapping_mul(0x9E37_79B9_7F4A_7C15)
        .wrapping_add(index as u64)
        .wrapping_add(0x632B_E59B_D9B4_E019);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The id of image `index`.
pub fn image_id(index: usize) -> String {
    format!("{index:06}")
}

/// Generate image `index` of the set described by `cfg`.
pub fn generate(cfg: &SynthConfig, index: usize) -> SynthSample {
    let mut rng = ChaCha8Rng::seed_from_u64(stream_seed(cfg.seed, index));
    let rig = (!cfg.rigs.is_empty()).then(|| &cfg.rigs[index % cfg.rigs.len()]);
    let scfg = scene::SceneConfig {
        width: cfg.eye_width,
        height: cfg.eye_height,
        classes: cfg.classes.clone(),
        max_objects: cfg.max_objects,
        dy_max: rig.map_or(cfg.dy_max, |r| r.1),
        d_min: 1.0,
        d_max: 60.0,
        min_height: 6.0,
        style: cfg.style.clone(),
    };
    let sc = scene::sample_scene(&scfg, &mut rng);
    let r = render::render(&sc, cfg.supersample, &mut rng);
    let objects = render::annotate(&sc, &r);
    let id = image_id(index);
    let annotation = annotation_of(cfg, &id, &objects);
    SynthSample {
        id,
        pair: StereoPair {
            left: r.left,
            right: r.right,
        },
        dense: r.dense,
        annotation,
        objects,
        left_ids: r.left_ids,
        right_ids: r.right_ids,
        calibration: Calibration {
            focal_px: sc.focal as f64,
            baseline_m: sc.baseline as f64,
            image_width: Some(cfg.eye_width),
        },
        rig: rig.map(|r| r.0.clone()),
    }
}

/// The VOC annotation of one image's annotated objects.
pub fn annotation_of(cfg: &SynthConfig, id: &str, objects: &[SynthObject]) -> Annotation {
    let mut annotation = Annotation::new(
        &format!("{id}.{}", cfg.format),
        cfg.eye_width,
        cfg.eye_height,
    );
    annotation.database = format!("odisp-synth seed {}", cfg.seed);
    for o in objects {
        let mut p = match o.right {
            Some(right) => ObjectPair::stereo(
                &o.class,
                o.left,
                right,
                cfg.eye_width,
                cfg.eye_height,
                EdgeTolerance::default(),
            ),
            None => ObjectPair {
                name: o.class.clone(),
                pose: "Unspecified".into(),
                truncated: false,
                difficult: false,
                left: o.left,
                right: None,
                delta: None,
                no_disparity: true,
            },
        };
        p.truncated = o.truncated;
        p.difficult = o.difficult;
        annotation.objects.push(p);
    }
    annotation
}

/// The file in a synthetic dataset's root that records its style (every knob).
pub const STYLE_FILE: &str = "synth-style.toml";

/// Write `STYLE_FILE` into `root`: the style `cfg` drew `what` from, every knob.
pub(crate) fn write_style_file(root: &Path, cfg: &SynthConfig, what: &str) -> Result<()> {
    let path = root.join(STYLE_FILE);
    std::fs::write(
        &path,
        format!(
            "# the style `odisp synth` drew these {what} from (seed {}); `--style {STYLE_FILE}` redraws it\n{}",
            cfg.seed,
            cfg.style.to_toml()
        ),
    )
    .map_err(crate::error::io(&path))
}

/// What a synth run wrote.
#[derive(Debug, Clone, Default)]
pub struct SynthSummary {
    pub images: usize,
    pub objects: usize,
    pub per_class: BTreeMap<String, usize>,
    pub splits: [usize; 3],
}

/// Write a whole synthetic dataset in the VOC layout. `tick` is called once per image.
pub fn write_dataset(
    cfg: &SynthConfig,
    out: &Path,
    overwrite: bool,
    tick: &(dyn Fn() + Sync),
) -> Result<SynthSummary> {
    let writer = DatasetWriter::create(out, overwrite)?;
    let results: Vec<Result<(usize, Vec<String>)>> = (0..cfg.count)
        .into_par_iter()
        .map(|i| {
            let s = generate(cfg, i);
            save_rgb(&s.pair.stacked(), &writer.image_path(&s.id, &cfg.format))?;
            writer.write_annotation(&s.id, &s.annotation)?;
            writer.write_dense(&s.id, &s.dense)?;
            writer.write_calibration_of_rig(&s.id, &s.calibration, s.rig.as_deref())?;
            tick();
            Ok((
                i,
                s.annotation
                    .objects
                    .iter()
                    .map(|o| o.name.clone())
                    .collect(),
            ))
        })
        .collect();
    let mut summary = SynthSummary {
        images: cfg.count,
        ..Default::default()
    };
    for r in results {
        let (_, names) = r?;
        summary.objects += names.len();
        for n in names {
            *summary.per_class.entry(n).or_default() += 1;
        }
    }
    write_style_file(&writer.root, cfg, "images")?;
    let ids: Vec<String> = (0..cfg.count).map(image_id).collect();
    summary.splits = writer.write_splits(&ids, cfg.val_fraction, cfg.test_fraction)?;
    writer.commit()?;
    Ok(summary)
}
