//! `odisp info --model MODEL`: what a model file holds.

use anyhow::Result;
use burn::tensor::Device;
use odisp_net::modelfile;
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(clap::Args)]
pub struct Args {
    /// Model file (default: the bundled models/od320.odisp)
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// The model file as a positional argument (the older spelling of --model)
    #[arg(hide = true, conflicts_with = "model")]
    pub model_positional: Option<PathBuf>,
    #[command(flatten)]
    pub json: crate::json_report::JsonArg,
    /// Replace an existing --json file
    #[arg(long)]
    pub force: bool,
}

pub fn run(a: Args) -> Result<ExitCode> {
    let path = crate::models::model_path(a.model.as_deref().or(a.model_positional.as_deref()))?;
    a.json.check(
        a.force,
        Some(&crate::outputs::Inputs::new([path.as_path()])),
    )?;
    let m = modelfile::load(&path, &Device::flex())?;
    let (params, bytes) = modelfile::size(&m.net);
    let file = std::fs::metadata(&path)?.len();
    let priors = m.meta.priors.priors().len();
    if a.json.json.is_some() {
        let mut v = crate::json_report::to_value(&m.meta)?;
        v["parameters"] = params.into();
        v["fp32_bytes"] = bytes.into();
        v["file_bytes"] = file.into();
        v["prior_count"] = priors.into();
        a.json.write(&v)?;
        if a.json.to_stdout() {
            return Ok(ExitCode::SUCCESS);
        }
    }
    let p = &m.meta.preset;
    println!("model        {}", path.display());
    println!(
        "preset       {} ({}x{} per eye, stacked input 3x{}x{}, fold at stride {})",
        p.name,
        p.eye_width,
        p.eye_height,
        2 * p.eye_height,
        p.eye_width,
        p.fold_stride
    );
    println!("classes      {}", m.meta.classes.join(", "));
    println!(
        "threshold    {}",
        crate::models::describe_score_threshold(None, &m.meta)
    );
    println!("parameters   {params} ({:.2} M)", params as f64 / 1e6);
    println!(
        "FP32 size    {:.2} MB ({bytes} bytes; file {file} bytes, BatchNorm {})",
        bytes as f64 / 1e6,
        if m.meta.batchnorm {
            "separate"
        } else {
            "folded"
        }
    );
    let maps: Vec<String> = m
        .meta
        .priors
        .maps
        .iter()
        .map(|(r, c)| format!("{r}x{c}"))
        .collect();
    println!(
        "maps         {} ({} priors, {} per cell, sizes {})",
        maps.join(", "),
        priors,
        m.meta.anchors,
        m.meta
            .priors
            .sizes
            .iter()
            .map(|s| format!("{s:.0}"))
            .collect::<Vec<_>>()
            .join("/")
    );
    println!(
        "input        (x - {}) / {}",
        m.meta.normalisation.mean, m.meta.normalisation.scale
    );
    if !m.meta.training.is_null() {
        println!("training     {}", m.meta.training);
    }
    Ok(ExitCode::SUCCESS)
}
