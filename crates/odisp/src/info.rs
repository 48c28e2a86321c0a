//! `odisp info MODEL`: what a model file holds.

use anyhow::Result;
use burn::tensor::Device;
use odisp_net::modelfile;
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(clap::Args)]
pub struct Args {
    /// Model file (default: the bundled models/od320.odisp)
    pub model: Option<PathBuf>,
    /// Print the header as JSON
    #[arg(long)]
    pub json: bool,
}

pub fn run(a: Args) -> Result<ExitCode> {
    let path = crate::models::model_path(a.model.as_deref())?;
    let m = modelfile::load(&path, &Device::flex())?;
    let (params, bytes) = modelfile::size(&m.net);
    let file = std::fs::metadata(&path)?.len();
    let priors = m.meta.priors.priors().len();
    if a.json {
        let mut v = serde_json::to_value(&m.meta)?;
        v["parameters"] = params.into();
        v["fp32_bytes"] = bytes.into();
        v["file_bytes"] = file.into();
        v["prior_count"] = priors.into();
        println!("{}", serde_json::to_string_pretty(&v)?);
        return Ok(ExitCode::SUCCESS);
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
