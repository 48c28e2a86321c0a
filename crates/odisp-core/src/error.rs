//! Error type of `odisp-core`. Every variant names the file (when there is one) and what was expected.

use std::path::PathBuf;

/// Errors raised by the core crate.
#[derive(Debug, thiserror::Error)]
pub enum CoreError {
    #[error("{path}: cannot read file: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}: cannot decode image: {message}")]
    Decode { path: PathBuf, message: String },
    #[error("{path}: cannot write image: {message}")]
    Encode { path: PathBuf, message: String },
    #[error("{what}: stacked image height {height} is odd; a stacked stereo image is the left eye on top of the right eye, so its height must be even")]
    OddStackHeight { what: String, height: u32 },
    #[error("{what}: side-by-side frame width {width} is odd; expected the left eye in the left half and the right eye in the right half")]
    OddSbsWidth { what: String, width: u32 },
    #[error("left eye is {lw}x{lh} but right eye is {rw}x{rh}; both eyes must have the same size")]
    EyeSizeMismatch { lw: u32, lh: u32, rw: u32, rh: u32 },
    #[error("{path}: disparity map is {found}; expected {expected}")]
    DispMapFormat {
        path: PathBuf,
        found: String,
        expected: String,
    },
    #[error("{path}: invalid detections file: {message}")]
    Detections { path: PathBuf, message: String },
    #[error("invalid size `{text}`: expected WIDTHxHEIGHT with positive integers, e.g. 640x320")]
    BadSize { text: String },
    #[error("{0}")]
    Invalid(String),
}

pub type Result<T, E = CoreError> = std::result::Result<T, E>;
