//! Set-up shared by the label server's test files.

use std::path::Path;
use std::sync::Arc;

use axum::Router;
use odisp_label::server::{router, PageSettings};
use odisp_label::store::{Store, StoreConfig};

/// The label server's router over the images in `dir`, with the classes car and pedestrian.
pub fn app(dir: &Path) -> Router {
    let store = Store::open(
        dir,
        StoreConfig {
            classes: vec!["car".into(), "pedestrian".into()],
            ..StoreConfig::default()
        },
    )
    .unwrap();
    router(Arc::new(store), PageSettings { autosave: true })
}
