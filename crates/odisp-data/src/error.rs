//! Error type of `odisp-data`. Every message names the file, the object (when one is concerned)
//! and what was expected.

use std::path::PathBuf;

#[derive(Debug, thiserror::Error)]
pub enum DataError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}: {message}")]
    Invalid { path: PathBuf, message: String },
    #[error("{path}: object {index}{name}: {message}")]
    Object {
        path: PathBuf,
        index: usize,
        /// ` (class)` or empty.
        name: String,
        message: String,
    },
    #[error(transparent)]
    Core(#[from] odisp_core::CoreError),
}

pub type Result<T, E = DataError> = std::result::Result<T, E>;

pub(crate) fn io(path: &std::path::Path) -> impl FnOnce(std::io::Error) -> DataError + '_ {
    move |source| DataError::Io {
        path: path.to_path_buf(),
        source,
    }
}

pub(crate) fn invalid(path: &std::path::Path, message: impl Into<String>) -> DataError {
    DataError::Invalid {
        path: path.to_path_buf(),
        message: message.into(),
    }
}
