//! `odisp-plot`: the pictures of an evaluation (`odisp eval --plots DIR`).
//!
//! * [`pr_curve`]: precision against recall per class.
//! * [`dx_histogram`]: the |dx error| of the objects found, in quarter-pixel bins, outliers in one.
//! * [`height_recall`]: recall by the object's height in pixels.
//! * [`gallery`]: crops of both eyes around the worst misses and false alarms.
//! * [`report`]: all of them for one evaluation, into one folder.
//! * [`training_curve`]: a training run's loss and validations (`odisp train`'s curve.png).
//!
//! Charts are drawn with plotters into an RGB buffer and saved as PNG by the image crate; text
//! uses odisp-core's bundled font (no system fonts needed).

pub mod canvas;
pub mod dx_histogram;
pub mod gallery;
pub mod height_recall;
pub mod pr_curve;
pub mod report;
pub mod training_curve;

/// Why a picture could not be made.
#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    #[error("{path}: {msg}")]
    Write { path: String, msg: String },
    #[error("drawing {what}: {msg}")]
    Draw { what: String, msg: String },
}

pub type Result<T> = std::result::Result<T, PlotError>;
