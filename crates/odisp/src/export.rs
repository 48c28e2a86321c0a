//! `odisp export`: the model as ONNX (FP32, or INT8 QDQ calibrated on real frames).

use std::path::{Path, PathBuf};
use std::process::{Command, ExitCode};

use anyhow::{bail, Context, Result};
use burn::tensor::Device;
use odisp_data::dataset::Dataset;
use odisp_net::{modelfile, onnx, Detector};
use odisp_ssd::input::prepare;

use crate::progress;

/// The INT8 quantiser, embedded so that the command works from any folder.
const QUANTIZE_SCRIPT: &str = include_str!("quantize_int8.py");

#[derive(clap::Args)]
#[command(
    after_help = "Export a model to ONNX for ONNX Runtime, TensorRT (trtexec) or Rockchip's converter.\n\n\
The graph ends at the raw per-map head outputs (conf_K [1, anchors*(classes+1), h, w] and loc_K [1, anchors*6, h, w], NCHW); decoding and NMS stay in odisp (`odisp detect --engine ort`), identical for every engine. The input `image` is the stacked pair [1, 3, 2H, W], normalised as (x - 127) / 128; shapes are static (one file per preset, as NPU toolchains want), or with --any-size the height and width are free (the same file then also runs `detect --zoom 2` on ONNX Runtime; the bundled models/od320*.onnx are made so). The model's preset, classes, priors, variances and normalisation are stored in the ONNX metadata (key `odisp`).\n\n\
--int8 writes QDQ INT8 (u8 activations, per-channel s8 weights) calibrated on real frames of --calib-data DIR with ONNX Runtime's quantiser; it needs python3 with `pip install onnxruntime onnx numpy`.\n\n\
Examples:\n  odisp export --out od320.onnx\n  odisp export --model runs/mine/best.odisp --out mine.onnx --any-size\n  odisp export --out od320-int8.onnx --int8 --calib-data data/train --calib-count 300"
)]
pub struct Args {
    /// Model file (default: the bundled models/od320.odisp)
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// The model file as a positional argument (the older spelling of --model)
    #[arg(hide = true, conflicts_with = "model")]
    pub model_positional: Option<PathBuf>,
    /// Output ONNX file (--onnx is the older spelling)
    #[arg(long, alias = "onnx", value_name = "FILE")]
    pub out: PathBuf,
    /// Refuse unless the model is of this preset (od320, od640 or od640f8)
    #[arg(long)]
    pub preset: Option<String>,
    /// Quantise to INT8 (QDQ, u8 activations, per-channel s8 weights)
    #[arg(long, requires = "calib_data")]
    pub int8: bool,
    /// Dataset whose frames calibrate the INT8 ranges (--calib is the older spelling)
    #[arg(long, alias = "calib", value_name = "DIR")]
    pub calib_data: Option<PathBuf>,
    /// Frames used for calibration (spread evenly over the split)
    #[arg(long, default_value_t = 200)]
    pub calib_count: usize,
    /// Split of --calib-data to take the frames from (`all` for every image)
    #[arg(long, default_value = "train")]
    pub calib_split: String,
    /// Python interpreter with onnxruntime and onnx
    #[arg(long, default_value = "python3")]
    pub python: String,
    /// Leave the input's height and width free (`height`, `width` in the graph): one file runs
    /// the preset's size and the zoomed pass's (`detect --zoom 2` on ONNX Runtime). Sides must be
    /// multiples of 16 at run time
    #[arg(long)]
    pub any_size: bool,
    /// Replace OUT if it exists
    #[arg(long)]
    pub force: bool,
}

fn write_f32(path: &Path, v: &[f32]) -> Result<()> {
    let bytes: Vec<u8> = v.iter().flat_map(|x| x.to_le_bytes()).collect();
    std::fs::write(path, bytes).with_context(|| format!("cannot write {}", path.display()))
}

pub fn run(a: Args) -> Result<ExitCode> {
    let path = crate::models::model_path(a.model.as_deref().or(a.model_positional.as_deref()))?;
    crate::outputs::check_output(&a.out, a.force, [path.as_path()])?;
    let model = modelfile::load(&path, &Device::flex())
        .with_context(|| format!("cannot load {}", path.display()))?;
    if let Some(p) = &a.preset {
        if *p != model.meta.preset.name {
            bail!(
                "{} is an {} model, but --preset {p} was asked for (export one file per preset, from a model trained for it)",
                path.display(),
                model.meta.preset.name
            );
        }
    }
    let det = Detector::new(model, Device::flex());
    let mut meta = det.meta.clone();
    meta.training["exported_from"] = path.display().to_string().into();
    let net = det.net().expect("a burn model");
    let fp32 = if a.any_size {
        onnx::export_any_size(net, &meta)
    } else {
        onnx::export(net, &meta)
    };
    let (h2, w) = (2 * meta.preset.eye_height, meta.preset.eye_width);
    let input = if a.any_size {
        format!("input image [1, 3, height, width], any size ({h2}x{w} at the preset's)")
    } else {
        format!("input image [1, 3, {h2}, {w}]")
    };
    if !a.int8 {
        std::fs::write(&a.out, &fp32)
            .with_context(|| format!("cannot write {}", a.out.display()))?;
        println!(
            "wrote {} ({} bytes, FP32, preset {}, {input}, {} outputs)",
            a.out.display(),
            fp32.len(),
            meta.preset.name,
            2 * meta.preset.feature_maps().len()
        );
        return Ok(ExitCode::SUCCESS);
    }

    // INT8: FP32 graph + calibration inputs in a temporary folder, then ONNX Runtime's quantiser
    let calib = a
        .calib_data
        .as_ref()
        .expect("clap requires --calib-data with --int8");
    let ds = Dataset::open(calib).with_context(|| format!("cannot open {}", calib.display()))?;
    let items = ds.split(&a.calib_split)?;
    if items.is_empty() {
        bail!("{}: split `{}` is empty", calib.display(), a.calib_split);
    }
    let n = a.calib_count.clamp(1, items.len());
    let tmp = tempfile::tempdir().context("cannot create a temporary folder")?;
    let src = tmp.path().join("fp32.onnx");
    std::fs::write(&src, &fp32)?;
    let frames = tmp.path().join("calib");
    std::fs::create_dir(&frames)?;
    // the frames' shape, for a graph whose own input shape is free
    std::fs::write(frames.join("shape.txt"), format!("1 3 {h2} {w}\n"))?;
    let bar = progress::bar(n as u64, "calibration frames");
    let norm = &meta.normalisation;
    for k in 0..n {
        let it = items[k * items.len() / n];
        let s = it
            .load()
            .with_context(|| format!("cannot load {}", it.image.display()))?;
        let (x, _) = prepare(&s.pair, &meta.preset, norm.mean, norm.scale);
        write_f32(&frames.join(format!("{k:05}.f32")), &x)?;
        bar.inc(1);
    }
    bar.finish_and_clear();
    let script = tmp.path().join("quantize_int8.py");
    std::fs::write(&script, QUANTIZE_SCRIPT)?;
    let out = tmp.path().join("int8.onnx");
    println!(
        "quantising with ONNX Runtime ({n} frames of {} / {})…",
        calib.display(),
        a.calib_split
    );
    let status = Command::new(&a.python)
        .arg(&script)
        .arg(&src)
        .arg(&out)
        .arg(&frames)
        .status()
        .with_context(|| format!("cannot run `{}` (the INT8 quantiser needs python3 with `pip install onnxruntime onnx numpy`)", a.python))?;
    if !status.success() {
        bail!("the INT8 quantiser failed ({status}); it needs python3 with `pip install onnxruntime onnx numpy`");
    }
    std::fs::copy(&out, &a.out).with_context(|| format!("cannot write {}", a.out.display()))?;
    let size = std::fs::metadata(&a.out)?.len();
    println!(
        "wrote {} ({size} bytes, INT8 QDQ: u8 activations, per-channel s8 weights, {input}; FP32 was {} bytes)",
        a.out.display(),
        fp32.len()
    );
    Ok(ExitCode::SUCCESS)
}
