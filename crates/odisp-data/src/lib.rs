//! `odisp-data`: the data layer of odisp, free of any neural-network framework.
//!
//! * [`voc`]: the extended Pascal VOC annotation (labelImg's elements plus `bndbox2` and `delta`).
//! * [`dataset`]: dataset folders (VOC layout or labelImg's flat folder), splits, `dataset check`.
//! * [`synth`]: deterministic synthetic stereo street scenes with exact dense disparity.
//! * [`kitti`]: import of the KITTI stereo 2015 and object benchmarks from their published formats.

pub mod dataset;
pub mod error;
pub mod kitti;
pub mod scoring;
pub mod synth;
pub mod voc;

pub use error::{DataError, Result};
