//! `odisp-track`: objects followed over the frames of a stereo sequence, with distance, closing
//! speed and time to collision. Framework-free: it consumes detections (`odisp_core::detection`)
//! and writes the tracks format (`odisp_core::tracks`).
//!
//! * [`kalman`]: a constant-velocity Kalman filter of one quantity.
//! * [`assignment`]: optimal one-to-one assignment (Kuhn-Munkres from `pathfinding`) with gates.
//! * [`motion`]: distance, closing speed and time to collision (with uncertainties) from a
//!   disparity and its rate.
//! * [`tracker`]: the tracker: prediction, association, birth and death of tracks.
//! * [`evaluate`]: CLEAR MOT (MOTA, id switches), IDF1, and distance, speed and TTC errors.

pub mod assignment;
pub mod evaluate;
pub mod kalman;
pub mod motion;
pub mod tracker;

pub use tracker::{Tracker, TrackerParams};
