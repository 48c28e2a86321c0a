//! Error type of `odisp-net`. Every message names the file, flag or setting concerned and what
//! was expected; [`Context`] adds that name to an error from below, as `FILE: cause`.

use crate::modelfile::ModelFileError;

#[derive(Debug, thiserror::Error)]
pub enum NetError {
    /// A training configuration, device, run folder, dataset or request that cannot be used.
    #[error("{0}")]
    Invalid(String),
    /// ONNX Runtime could not be found, loaded or run.
    #[error("{0}")]
    Engine(String),
    #[error(transparent)]
    ModelFile(#[from] ModelFileError),
    #[error(transparent)]
    Data(#[from] odisp_data::DataError),
    #[error(transparent)]
    Core(#[from] odisp_core::CoreError),
    #[error(transparent)]
    Plot(#[from] odisp_plot::PlotError),
    #[error(transparent)]
    Json(#[from] serde_json::Error),
    #[error(transparent)]
    Io(#[from] std::io::Error),
    /// An error from below with the file or step it concerns.
    #[error("{context}: {source}")]
    Context {
        context: String,
        #[source]
        source: Box<dyn std::error::Error + Send + Sync>,
    },
}

pub type Result<T, E = NetError> = std::result::Result<T, E>;

/// `return Err(NetError::Invalid(format!(...)))`.
macro_rules! bail {
    ($($arg:tt)*) => {
        return Err($crate::error::NetError::Invalid(format!($($arg)*)))
    };
}
pub(crate) use bail;

/// `NetError::Invalid(format!(...))`.
macro_rules! invalid {
    ($($arg:tt)*) => {
        $crate::error::NetError::Invalid(format!($($arg)*))
    };
}
pub(crate) use invalid;

/// The name of what failed, added to an error from below.
pub trait Context<T> {
    fn with_context<C: Into<String>>(self, context: impl FnOnce() -> C) -> Result<T>;
}

impl<T, E: std::error::Error + Send + Sync + 'static> Context<T> for std::result::Result<T, E> {
    fn with_context<C: Into<String>>(self, context: impl FnOnce() -> C) -> Result<T> {
        self.map_err(|e| NetError::Context {
            context: context().into(),
            source: Box::new(e),
        })
    }
}

impl From<String> for NetError {
    fn from(message: String) -> NetError {
        NetError::Invalid(message)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn refuse(n: i32) -> Result<i32> {
        if n < 0 {
            bail!("n = {n}: expected 0 or more");
        }
        Ok(n)
    }

    #[test]
    fn messages_name_what_failed_in_one_line() {
        assert_eq!(
            refuse(-2).unwrap_err().to_string(),
            "n = -2: expected 0 or more"
        );
        let e = std::fs::read("/nonexistent/x.odisp")
            .with_context(|| "/nonexistent/x.odisp")
            .unwrap_err();
        let text = e.to_string();
        assert!(text.starts_with("/nonexistent/x.odisp: "), "{text}");
        assert!(!text.contains('\n'));
        assert!(std::error::Error::source(&e).is_some(), "the cause is kept");
        assert_eq!(invalid!("a {}", 1).to_string(), "a 1");
    }
}
