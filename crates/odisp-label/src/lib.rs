//! `odisp-label`: annotation of stereo pairs, the browser successor of labelImg.
//!
//! - [`propose`]: finds the right box of a left box by matching the left patch along the same
//!   rows of the right eye (ZNCC, sub-pixel).
//! - [`store`]: the folder being labelled: listing, path safety, conflict-checked atomic saves.
//! - [`server`]: the HTTP API (axum) and [`page`], the embedded single-page app.

pub mod page;
pub mod propose;
pub mod server;
pub mod store;
