//! `odisp-core`: the parts of odisp that need no neural-network framework.
//!
//! * [`geometry`]: boxes in continuous 0-based pixel coordinates and IoU.
//! * [`disparity`]: the paper's object disparity (section 2) with its edge rules.
//! * [`stereo`]: stacked stereo images (left on top), side-by-side frames, resizing with scale factors.
//! * [`dispmap`]: dense disparity maps in the KITTI 16-bit encoding.
//! * [`detection`]: the detections file format shared by the detector and `odisp eval`.
//! * [`nms`]: per-class hard non-maximum suppression.
//! * [`metrics`]: precision, recall, AP, disparity-error statistics, dense percentile comparison.
//! * [`outcomes`]: the matching behind the metrics, per detection and per object.
//! * [`pair_check`]: whether two eye images look like two views of one scene (inputs read the
//!   wrong way).
//! * [`refine`]: a detection's dx refined by matching its left box in the right eye.
//! * [`size_check`]: a detection's height in metres (box and disparity) against its class's.
//! * [`flip`]: test-time stereo flip, detections of a pair and of its mirror image merged.
//! * [`calib`]: focal length, baseline and distance `Z = f * B / d`.
//! * [`draw`]: pictures of detections (Figure 6 style) with bundled-font labels.
//! * [`float_text`]: numbers in generated TOML that read as written (0.3, not 0.30000001192092896).
//! * [`tracks`]: the tracks file (JSON lines, one frame per line) of `odisp track`.

pub mod calib;
pub mod detection;
pub mod disparity;
pub mod dispmap;
pub mod draw;
pub mod error;
pub mod flip;
pub mod float_text;
pub mod geometry;
pub mod metrics;
pub mod nms;
pub mod operating_point;
pub mod outcomes;
pub mod pair_check;
pub mod plural;
pub mod refine;
pub mod size_check;
pub mod stereo;
pub mod tracks;
pub mod zncc;

pub use error::{CoreError, Result};
pub use geometry::BBox;
