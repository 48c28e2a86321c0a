//! Finding and loading models: `--model FILE`, or the bundled `models/od320.odisp` (looked up in
//! `$ODISP_HOME`, the current folder, and the folders above the executable, so that
//! `cargo run --release -- detect` works from a fresh clone).

use anyhow::{bail, Result};
use burn::tensor::Device;
use odisp_net::{modelfile, Detector};
use std::path::{Path, PathBuf};

pub const BUNDLED_MODEL: &str = "models/od320.odisp";
pub const BUNDLED_SAMPLES: &str = "samples";

/// A bundled file or folder of the repository, by its path relative to the repository root.
pub fn bundled(rel: &str) -> Option<PathBuf> {
    let mut roots: Vec<PathBuf> = Vec::new();
    if let Some(h) = std::env::var_os("ODISP_HOME") {
        roots.push(PathBuf::from(h));
    }
    if let Ok(cwd) = std::env::current_dir() {
        roots.push(cwd);
    }
    if let Ok(exe) = std::env::current_exe() {
        roots.extend(exe.ancestors().skip(1).take(4).map(Path::to_path_buf));
    }
    roots.into_iter().map(|r| r.join(rel)).find(|p| p.exists())
}

pub fn model_path(model: Option<&Path>) -> Result<PathBuf> {
    match model {
        Some(p) => Ok(p.to_path_buf()),
        None => match bundled(BUNDLED_MODEL) {
            Some(p) => Ok(p),
            None => bail!(
                "no --model given and the bundled {BUNDLED_MODEL} was not found (looked in $ODISP_HOME, the current folder and above the executable); run from the repository root or pass --model FILE"
            ),
        },
    }
}

/// Load a model for inference on the CPU; `preset`, when given, must match the file's.
pub fn detector(model: Option<&Path>, preset: Option<&str>) -> Result<Detector> {
    let path = model_path(model)?;
    let m = modelfile::load(&path, &Device::flex())?;
    if let Some(p) = preset {
        if p != m.meta.preset.name {
            bail!(
                "{}: this is an {} model ({}x{} per eye), but --preset {p} was asked for; pass a model trained for {p} or drop --preset",
                path.display(),
                m.meta.preset.name,
                m.meta.preset.eye_width,
                m.meta.preset.eye_height
            );
        }
    }
    Ok(Detector::new(m, Device::flex()))
}
