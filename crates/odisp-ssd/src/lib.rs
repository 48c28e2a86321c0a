//! `odisp-ssd`: everything of OD-SSD that is not the neural network itself, so that it compiles and
//! tests without a framework.
//!
//! * [`preset`]: the input presets `od320`, `od640` and `od640f8` and their feature-map sizes.
//! * [`priors`]: prior (anchor) boxes on the left eye's image plane, non-square maps.
//! * [`encode`]: SSD centre/size encoding plus the disparity encoding, and its inverse.
//! * [`matching`]: priors to ground truth (IoU >= 0.5 plus each ground truth's best prior).
//! * [`raw`]: raw per-map head outputs (NCHW) to per-prior probabilities and regressions.
//! * [`decode`]: network outputs to detections (per-class NMS).
//! * [`input`]: the normalised stacked input of the network.
//! * [`augment`]: stereo-aware augmentation that keeps the object-disparity definition true.

pub mod augment;
pub mod decode;
pub mod encode;
pub mod input;
pub mod matching;
pub mod preset;
pub mod priors;
pub mod raw;

pub use decode::{decode_detections, DecodeConfig};
pub use encode::{encoded_iou, Variances};
pub use matching::{match_priors, match_priors_relative, Targets, TrainObject, DEFAULT_IGNORE_CAP};
pub use preset::Preset;
pub use priors::{Prior, PriorConfig};
