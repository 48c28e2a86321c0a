//! `odisp bench --train`: where a training step's time goes, stage by stage, and images/s.

use anyhow::{bail, Context, Result};
use odisp_data::synth::{generate, SynthConfig};
use odisp_net::config::TrainConfig;
use odisp_net::model::OdSsd;
use odisp_net::train::{augment_config, make_batch, train_objects, Batch, TrainSample};
use odisp_net::train_bench::{timed_step, StepTimes};
use odisp_net::{modelfile, ModelMeta};
use odisp_ssd::Preset;
use std::process::ExitCode;
use std::time::{Duration, Instant};

use crate::bench::{stats, Args};

/// Synthetic training images (the generator's default 640x320 eyes) with the objects `odisp train`
/// would take from them under `cfg` (its classes, difficult ones per `use_difficult`).
fn synthetic_samples(n: usize, cfg: &TrainConfig) -> Vec<TrainSample> {
    let synth = SynthConfig::default();
    (0..n)
        .map(|i| {
            let s = generate(&synth, 1000 + i);
            let (objects, _) =
                train_objects(&s.annotation.objects, &cfg.classes, cfg.use_difficult);
            TrainSample {
                pair: s.pair,
                objects,
            }
        })
        .collect()
}

/// `count` batches as `odisp train`'s loader makes them, and the mean time to make one (augment,
/// normalise, match; the synthetic images are rendered before the clock starts).
fn prepared_batches(
    cfg: &TrainConfig,
    preset: &Preset,
    meta: &ModelMeta,
    count: usize,
) -> (Vec<Batch>, Duration) {
    let data = synthetic_samples(cfg.batch * 2, cfg);
    let aug = augment_config(cfg, preset.eye_width, preset.eye_height);
    let priors = meta.priors.priors();
    let t0 = Instant::now();
    let batches = (0..count)
        .map(|step| {
            let idx: Vec<usize> = (0..cfg.batch)
                .map(|k| (step * cfg.batch + k) % data.len())
                .collect();
            make_batch(&data, &idx, &aug, &priors, cfg, step)
        })
        .collect();
    (batches, t0.elapsed() / count as u32)
}

pub fn run(a: &Args) -> Result<ExitCode> {
    // as `odisp train` does, so the step is timed as training runs it
    crate::heap::keep_freed_memory();
    let mut cfg = match &a.config {
        Some(p) => TrainConfig::load(p).map_err(anyhow::Error::msg)?,
        None => TrainConfig::default(),
    };
    cfg.batch = a.batch;
    // the checks `odisp train` makes (ranges of every field, --batch included)
    cfg.validate().map_err(anyhow::Error::msg)?;
    let device = a.engine.device()?.autodiff();
    let (mut net, meta, source) = match &a.model {
        Some(m) => {
            let model = modelfile::load(m, &device).with_context(|| m.display().to_string())?;
            if !model.meta.batchnorm {
                bail!("--model {}: an inference model (BatchNorm folded) cannot be trained; use a training checkpoint", m.display());
            }
            (model.net, model.meta, m.display().to_string())
        }
        None => {
            let name = a.preset.clone().unwrap_or_else(|| cfg.preset.clone());
            let Some(preset) = Preset::by_name(&name) else {
                bail!("--preset `{name}`: expected {}", Preset::NAMES);
            };
            let classes = if cfg.classes.is_empty() {
                ["car", "cyclist", "pedestrian", "truck"]
                    .map(String::from)
                    .to_vec()
            } else {
                cfg.classes.clone()
            };
            let mut meta = ModelMeta::new(preset, classes);
            meta.variances = cfg.variances();
            // Fresh weights drawn from the config's seed: the same losses run after run on one
            // device (devices have random generators of their own).
            device.seed(cfg.seed);
            let net = OdSsd::new(&meta.net_config(), &device);
            (net, meta, "freshly initialised weights".to_string())
        }
    };
    cfg.classes = meta.classes.clone();
    cfg.preset = meta.preset.name.clone();
    let preset = meta.preset.clone();
    let stacked = (2 * preset.eye_height as usize, preset.eye_width as usize);
    let n_batches = (a.warmup + a.iters).clamp(1, 8);
    let (batches, prep) = prepared_batches(&cfg, &preset, &meta, n_batches);
    let loss_cfg = cfg.loss();
    let mut optim = cfg.optimizer();
    let mut times: Vec<StepTimes> = Vec::new();
    for i in 0..a.warmup + a.iters {
        let b = &batches[i % batches.len()];
        let (n, t) = timed_step(
            net,
            &mut optim,
            b.clone(),
            stacked,
            meta.anchors,
            &loss_cfg,
            cfg.lr,
            &device,
        );
        net = n;
        if i >= a.warmup {
            times.push(t);
        }
    }
    let col = |f: fn(&StepTimes) -> Duration| stats(times.iter().map(f).collect());
    let rows = [
        ("upload", col(|t| t.upload)),
        ("forward", col(|t| t.forward)),
        ("loss", col(|t| t.loss)),
        ("backward", col(|t| t.backward)),
        ("optimizer", col(|t| t.optimizer)),
        ("step", col(|t| t.total())),
    ];
    let step_ms = rows[5].1 .0;
    let images_per_s = cfg.batch as f64 / (step_ms / 1e3);
    let threads = rayon::current_num_threads();
    let backend = match a.engine.device.trim() {
        "cpu" | "flex" => "burn flex (CPU), autodiff".to_string(),
        d => format!("burn on --device {d}, autodiff"),
    };
    let losses: Vec<f32> = times.iter().map(|t| t.loss_value).collect();
    if a.json.json.is_some() {
        let mut v = serde_json::json!({
            "mode": "train", "preset": preset.name, "model": source, "backend": backend,
            "threads": threads, "batch": cfg.batch, "iters": a.iters,
            "images_per_s": images_per_s, "batch_preparation_ms": prep.as_secs_f64() * 1e3,
            "losses": losses,
        });
        for (k, (m, p)) in rows {
            v[k] = serde_json::json!({"median_ms": m, "p90_ms": p});
        }
        a.json.write(&v)?;
        if a.json.to_stdout() {
            return Ok(ExitCode::SUCCESS);
        }
    }
    println!(
        "training step, preset {} ({}x{} per eye), batch {}, model {source}",
        preset.name, preset.eye_width, preset.eye_height, cfg.batch
    );
    println!(
        "backend {backend}, {threads} thread{}, {} timed step{} after {} warm-up",
        if threads == 1 { "" } else { "s" },
        a.iters,
        if a.iters == 1 { "" } else { "s" },
        a.warmup
    );
    println!("{:<14} {:>10} {:>10}", "stage", "median ms", "p90 ms");
    for (k, (m, p)) in rows {
        println!("{k:<14} {m:>10.1} {p:>10.1}");
    }
    println!(
        "{images_per_s:.2} images/s; batch preparation (augment, normalise, match; on the loader thread in `odisp train`) {:.1} ms per batch",
        prep.as_secs_f64() * 1e3
    );
    Ok(ExitCode::SUCCESS)
}
