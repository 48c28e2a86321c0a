//! `odisp bench`: per-frame cost of detection, stage by stage.

use anyhow::{bail, Result};
use odisp_data::synth::{generate, SynthConfig};
use odisp_net::model::OdSsd;
use odisp_net::{modelfile, Detector, Model, ModelMeta};
use odisp_ssd::Preset;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

#[derive(clap::Args)]
#[command(
    after_help = "Runs the detector on a synthetic pair (seed 7; 640x320 per eye, or --eye-size) --iters times after --warmup \
untimed runs and prints median and 90th percentile per frame of: preprocessing (resize to the preset, \
normalise), inference (the network), decode + NMS, dx refinement (matching each detection's box in the \
right eye; 0 with --no-refine), and the total; with the backend, thread count, \
whether --flip runs a second pass on the stereo mirror image (inference and refinement then cover both), \
parameter count and model size. With no --model it uses the bundled model when its preset matches, \
else freshly initialised weights of the preset (same cost for preprocessing and inference; decode + \
NMS then sees few candidates, so say so when quoting it).\n\n\
Examples:\n  odisp bench\n  odisp bench --preset od640 --iters 20 --threads 2\n  odisp bench --eye-size 1280x720   # a camera's frame size: its resize is part of preprocessing"
)]
pub struct Args {
    /// Preset to measure: od320, od640 or od640f8 (default: the model's)
    #[arg(long)]
    pub preset: Option<String>,
    /// Model file
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// Timed iterations
    #[arg(long, default_value_t = 30)]
    pub iters: usize,
    /// Untimed warm-up iterations
    #[arg(long, default_value_t = 3)]
    pub warmup: usize,
    /// Worker threads (default: all cores)
    #[arg(long)]
    pub threads: Option<usize>,
    /// Size of each eye of the synthetic bench pair, WIDTHxHEIGHT: a camera's frame size times
    /// its resize to the preset too (640x320 needs none at od640 and an exact halving at od320)
    #[arg(long, default_value = "640x320", value_name = "WxH", conflicts_with_all = ["train", "track"])]
    pub eye_size: String,
    #[command(flatten)]
    pub engine: crate::models::EngineArgs,
    #[command(flatten)]
    pub json: crate::json_report::JsonArg,
    /// Replace an existing --json file
    #[arg(long)]
    pub force: bool,
    /// Time a training step instead of detection: upload, forward, loss (with hard-negative
    /// mining), backward and the AdamW update, on batches of synthetic pairs augmented and
    /// matched as `odisp train` does (the recipe of --config, default configs/od320.toml's
    /// defaults); reports images/s
    #[arg(long)]
    pub train: bool,
    /// With --train: images per batch
    #[arg(long, default_value_t = 16)]
    pub batch: usize,
    /// With --train: training configuration whose recipe (augmentation, matching, loss,
    /// optimiser) is timed
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Time the whole tracking pipeline over a sequence instead (a sequence folder, a folder of
    /// stacked frames with --fps, or a video): reading and decoding each frame, detection and
    /// tracking; reports per-frame medians and frames/s over at least --iters frames
    #[arg(long, value_name = "INPUT", conflicts_with = "train")]
    pub track: Option<PathBuf>,
    /// With --track: frame rate of a folder of frames
    #[arg(long, requires = "track")]
    pub fps: Option<f64>,
    /// With --track: tracker rules from a TOML file, as `odisp track --tracker` (default: the
    /// built-in rules)
    #[arg(long, value_name = "FILE", requires = "track")]
    pub tracker: Option<PathBuf>,
}

/// The synthetic pair every detection bench runs on: seed 7 at `eye_size` (`WxH`).
fn bench_pair(eye_size: &str) -> Result<odisp_core::stereo::StereoPair> {
    let (w, h) = crate::synth::eye_size(eye_size)?;
    let cfg = SynthConfig {
        eye_width: w,
        eye_height: h,
        ..SynthConfig::default()
    };
    Ok(generate(&cfg, 7).pair)
}

pub fn stats(mut v: Vec<Duration>) -> (f64, f64) {
    v.sort();
    let q = |p: f64| {
        let i = ((v.len() - 1) as f64 * p).round() as usize;
        v[i].as_secs_f64() * 1e3
    };
    (q(0.5), q(0.9))
}

pub fn run(a: Args) -> Result<ExitCode> {
    crate::threads::init(a.threads)?;
    if a.iters == 0 {
        bail!("--iters must be at least 1");
    }
    a.json.check(a.force, None)?;
    if a.train {
        return crate::bench_train::run(&a);
    }
    if let Some(input) = &a.track {
        return crate::bench_track::run(&a, input);
    }
    let device = a.engine.device()?;
    // The model and engine detect would use (the bundled model on ONNX Runtime when found), or
    // fresh weights of a preset the bundled model is not.
    let other_preset = a.model.is_none()
        && a.preset.as_deref().is_some_and(|p| {
            crate::models::model_path(None)
                .ok()
                .and_then(|path| modelfile::load(&path, &device).ok())
                .is_some_and(|m| m.meta.preset.name != p)
        });
    let (det, source, model_file) =
        if !other_preset && (a.model.is_some() || crate::models::model_path(None).is_ok()) {
            let (det, choice) =
                crate::models::detector_chosen(a.model.as_deref(), a.preset.as_deref(), &a.engine)?;
            let source = choice.describe(&det);
            let file = choice
                .model
                .clone()
                .or_else(|| crate::models::model_path(None).ok());
            (det, source, file)
        } else {
            let name = a.preset.clone().unwrap_or_else(|| "od320".into());
            let Some(preset) = Preset::by_name(&name) else {
                bail!("--preset `{name}`: expected {}", Preset::NAMES);
            };
            let classes: Vec<String> = ["car", "cyclist", "pedestrian", "truck"]
                .map(String::from)
                .to_vec();
            let meta = ModelMeta::new(preset, classes);
            let net = OdSsd::new(&meta.net_config(), &device);
            let mut det = Detector::new(Model { meta, net }, device.clone());
            a.engine.apply_refine(&mut det)?;
            (det, "freshly initialised weights on burn".to_string(), None)
        };

    let pair = bench_pair(&a.eye_size)?;
    for _ in 0..a.warmup {
        det.detect(&pair);
    }
    let mut t = (Vec::new(), Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let mut n_dets = 0;
    for _ in 0..a.iters {
        let (d, tm) = det.detect(&pair);
        n_dets = d.len();
        t.0.push(tm.preprocess);
        t.1.push(tm.inference);
        t.2.push(tm.decode);
        t.3.push(tm.refine);
        t.4.push(tm.total());
    }
    let file_bytes = model_file
        .as_ref()
        .and_then(|m| std::fs::metadata(m).ok())
        .map(|m| m.len());
    let (params, bytes) = det.net().map(modelfile::size).unwrap_or((0, 0));
    let backend = det.engine();
    let rows = [
        ("preprocess", stats(t.0)),
        ("inference", stats(t.1)),
        ("decode + NMS", stats(t.2)),
        ("dx refinement", stats(t.3)),
        ("total", stats(t.4)),
    ];
    let threads = rayon::current_num_threads();
    if a.json.json.is_some() {
        let mut v = serde_json::json!({
            "preset": det.meta.preset.name, "model": source, "backend": backend,
            "threads": threads, "iters": a.iters, "parameters": params, "fp32_bytes": bytes,
            "file_bytes": file_bytes, "detections": n_dets,
            "eye_size": [pair.width(), pair.height()],
        });
        for (k, (m, p)) in rows {
            v[k.replace(" + ", "_").replace(' ', "_")] =
                serde_json::json!({"median_ms": m, "p90_ms": p});
        }
        a.json.write(&v)?;
        if a.json.to_stdout() {
            return Ok(ExitCode::SUCCESS);
        }
    }
    println!(
        "preset {} ({}x{} per eye), model {source}",
        det.meta.preset.name, det.meta.preset.eye_width, det.meta.preset.eye_height
    );
    let size = match (det.net(), file_bytes) {
        (Some(_), _) => format!("{params} parameters ({:.2} MB FP32)", bytes as f64 / 1e6),
        (None, Some(f)) => format!("model file {:.2} MB", f as f64 / 1e6),
        (None, None) => String::new(),
    };
    println!(
        "backend {backend}, {threads} thread{}, {size}, input {}x{} per eye, {} iterations, {n_dets} detections{}{}",
        if threads == 1 { "" } else { "s" },
        pair.width(),
        pair.height(),
        a.iters,
        if det.flip { ", --flip (two passes)" } else { "" },
        match det.zoom() {
            Some(z) => format!(", --zoom {} (a second pass at {}x the input)", z.factor, z.factor),
            None => String::new(),
        }
    );
    println!("{:<14} {:>10} {:>10}", "stage", "median ms", "p90 ms");
    for (k, (m, p)) in rows {
        println!("{k:<14} {m:>10.2} {p:>10.2}");
    }
    Ok(ExitCode::SUCCESS)
}
