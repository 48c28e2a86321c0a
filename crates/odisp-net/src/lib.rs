//! `odisp-net`: the OD-SSD network on burn (CPU backend `flex` by default) and everything that
//! needs it. The framework-free parts (priors, encoding, matching, decoding, augmentation) live in
//! `odisp-ssd`.
//!
//! * [`fold`]: the stacked map folded into channels.
//! * [`model`]: SqueezeNet 1.1 base, extras, separable heads; BatchNorm folding.
//! * [`loss`]: MultiBox loss with hard-negative mining and the dx, dy terms.
//! * [`config`]: the TOML training configuration.
//! * [`class_map`]: a model's class-score weights rearranged for another class list.
//! * [`train`]: the training loop, validation, checkpoints and resume.
//! * [`preview`]: one augmented training batch drawn (`odisp train --preview`).
//! * [`modelfile`]: the `.odisp` model file.
//! * [`detector`]: inference on stereo pairs.
//! * [`shift_probe`]: the paper's Figure 13 test that dx follows a moved right-eye patch.

pub mod batchnorm;
pub mod class_map;
pub mod config;
pub mod conv_geometry;
#[cfg(test)]
mod conv_test_support;
pub mod curve;
pub mod detector;
pub mod device;
pub mod dx_unit;
pub mod error;
pub mod flex_batchnorm;
pub mod flex_conv;
pub mod flex_depthwise;
pub mod flex_gemm;
pub mod flex_max_pool;
mod flex_tensor;
pub mod fold;
pub mod loss;
pub mod model;
pub mod modelfile;
pub mod onnx;
pub mod ort_engine;
pub mod pointwise;
pub mod preview;
pub mod shift_probe;
pub mod train;
pub mod train_bench;

pub use detector::{Detector, Engine, Timing};
pub use modelfile::{Model, ModelMeta};
