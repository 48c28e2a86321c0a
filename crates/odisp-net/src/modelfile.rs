//! The model file (`*.odisp`): one file that says what the network is and holds its weights.
//!
//! Layout: the 8 bytes `ODISPMDL`, a little-endian `u32` header length, the JSON header
//! ([`ModelMeta`]: preset, classes, priors, encoding variances, input normalisation, training
//! record), then burn's burnpack record of the parameters. See docs/FORMAT.md.

use std::path::{Path, PathBuf};

use burn::module::Module;
use burn::store::ModuleRecord;
use burn::tensor::{Bytes, Device};
use odisp_core::operating_point::{OperatingPoint, DEFAULT_SCORE_THRESHOLD};
use odisp_ssd::{Preset, PriorConfig, Variances};
use serde::{Deserialize, Serialize};

use crate::model::{NetConfig, OdSsd};

const MAGIC: &[u8; 8] = b"ODISPMDL";
pub const FORMAT: &str = "odisp-model";
pub const VERSION: u32 = 1;

#[derive(Debug, thiserror::Error)]
pub enum ModelFileError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: not an odisp model file (expected it to start with `ODISPMDL`; models are written by `odisp train`)")]
    NotAModel { path: PathBuf },
    #[error("{path}: bad model header: {msg}")]
    Header { path: PathBuf, msg: String },
    #[error("{path}: weights do not fit the {preset} network described in the header: {msg}")]
    Weights {
        path: PathBuf,
        preset: String,
        msg: String,
    },
}

/// How the input image is normalised: `(x - mean) / scale`, x in 0..=255.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Normalisation {
    pub mean: f32,
    pub scale: f32,
}

impl Default for Normalisation {
    fn default() -> Self {
        Normalisation {
            mean: 127.0,
            scale: 128.0,
        }
    }
}

/// The header of a model file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ModelMeta {
    pub format: String,
    pub version: u32,
    pub preset: Preset,
    pub classes: Vec<String>,
    pub anchors: usize,
    /// Whether the weights still carry BatchNorm layers (training checkpoints) or have them folded
    /// into the convolutions.
    pub batchnorm: bool,
    pub priors: PriorConfig,
    pub variances: Variances,
    pub normalisation: Normalisation,
    /// What produced these weights (command, epochs, samples seen, hardware, ...); free form.
    #[serde(default)]
    pub training: serde_json::Value,
    /// The score threshold chosen on validation images ([`odisp_core::operating_point`]); a
    /// model without one runs at [`DEFAULT_SCORE_THRESHOLD`].
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub operating_point: Option<OperatingPoint>,
}

impl ModelMeta {
    pub fn new(preset: Preset, classes: Vec<String>) -> Self {
        ModelMeta {
            format: FORMAT.into(),
            version: VERSION,
            priors: PriorConfig::for_preset(&preset),
            preset,
            classes,
            anchors: 6,
            batchnorm: true,
            variances: Variances::default(),
            normalisation: Normalisation::default(),
            training: serde_json::Value::Null,
            operating_point: None,
        }
    }

    /// The score threshold detections are reported at unless the user names one: the model's
    /// operating point, or [`DEFAULT_SCORE_THRESHOLD`].
    pub fn score_threshold(&self) -> f32 {
        self.operating_point
            .as_ref()
            .map_or(DEFAULT_SCORE_THRESHOLD, |o| o.score_threshold)
    }

    pub fn net_config(&self) -> NetConfig {
        NetConfig {
            preset: self.preset.clone(),
            num_classes: self.classes.len(),
            anchors: self.anchors,
            batchnorm: self.batchnorm,
        }
    }
}

/// A network and its header.
pub struct Model {
    pub meta: ModelMeta,
    pub net: OdSsd,
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> ModelFileError + '_ {
    move |source| ModelFileError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// Encode a model file in memory.
pub fn to_bytes(meta: &ModelMeta, net: OdSsd) -> Result<Vec<u8>, String> {
    let header = serde_json::to_vec(meta).map_err(|e| e.to_string())?;
    let record = net.into_record().into_bytes().map_err(|e| e.to_string())?;
    let mut out = Vec::with_capacity(12 + header.len() + record.len());
    out.extend_from_slice(MAGIC);
    out.extend_from_slice(&(header.len() as u32).to_le_bytes());
    out.extend_from_slice(&header);
    out.extend_from_slice(&record);
    Ok(out)
}

/// Write a model file atomically (temporary file in the same folder, then rename).
pub fn save(path: &Path, meta: &ModelMeta, net: OdSsd) -> Result<(), ModelFileError> {
    let bytes = to_bytes(meta, net).map_err(|msg| ModelFileError::Header {
        path: path.to_path_buf(),
        msg,
    })?;
    let tmp = path.with_extension("odisp.tmp");
    std::fs::write(&tmp, &bytes).map_err(io(&tmp))?;
    std::fs::rename(&tmp, path).map_err(io(path))
}

/// Read only the header.
pub fn read_meta(path: &Path) -> Result<(ModelMeta, Vec<u8>), ModelFileError> {
    let bytes = std::fs::read(path).map_err(io(path))?;
    if bytes.len() < 12 || &bytes[..8] != MAGIC {
        return Err(ModelFileError::NotAModel {
            path: path.to_path_buf(),
        });
    }
    let n = u32::from_le_bytes(bytes[8..12].try_into().expect("4 bytes")) as usize;
    let header = bytes
        .get(12..12 + n)
        .ok_or_else(|| ModelFileError::Header {
            path: path.to_path_buf(),
            msg: format!(
                "header of {n} bytes, but the file has {} bytes",
                bytes.len()
            ),
        })?;
    let meta: ModelMeta = serde_json::from_slice(header).map_err(|e| ModelFileError::Header {
        path: path.to_path_buf(),
        msg: e.to_string(),
    })?;
    if meta.format != FORMAT || meta.version != VERSION {
        return Err(ModelFileError::Header {
            path: path.to_path_buf(),
            msg: format!(
                "format `{}` version {}, this odisp reads `{FORMAT}` version {VERSION}",
                meta.format, meta.version
            ),
        });
    }
    if let Err(msg) = meta.priors.check(&meta.preset, meta.anchors) {
        return Err(ModelFileError::Header {
            path: path.to_path_buf(),
            msg,
        });
    }
    let weights = bytes[12 + n..].to_vec();
    Ok((meta, weights))
}

/// Load a model file onto `device`.
pub fn load(path: &Path, device: &Device) -> Result<Model, ModelFileError> {
    let (meta, weights) = read_meta(path)?;
    let net = OdSsd::new(&meta.net_config(), device);
    let record = ModuleRecord::from_bytes(Bytes::from_bytes_vec(weights)).map_err(|e| {
        ModelFileError::Weights {
            path: path.to_path_buf(),
            preset: meta.preset.name.clone(),
            msg: e.to_string(),
        }
    })?;
    let net = net
        .try_load_record(record)
        .map_err(|e| ModelFileError::Weights {
            path: path.to_path_buf(),
            preset: meta.preset.name.clone(),
            msg: e.to_string(),
        })?;
    Ok(Model { meta, net })
}

/// Parameter count and FP32 size in bytes.
pub fn size(net: &OdSsd) -> (usize, usize) {
    let n = net.num_params();
    (n, 4 * n)
}
