//! `odisp-label`: annotation of stereo pairs. [`propose`] finds the right box of a left box by
//! matching the left patch along the same rows of the right eye.

pub mod propose;
