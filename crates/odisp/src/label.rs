//! `odisp label`: the browser-based pair annotation tool.

use std::net::{IpAddr, SocketAddr};
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;

use anyhow::{bail, Context, Result};
use clap::Parser;
use odisp_label::propose::ProposeConfig;
use odisp_label::server::{serve, PageSettings};
use odisp_label::store::{Store, StoreConfig};

#[derive(Parser, Debug)]
#[command(
    after_help = "Label stereo pairs in the browser: each object is a pair of boxes, left and right eye.\n\n\
Starts a local web server for DIR (a dataset in the VOC layout, JPEGImages/ + Annotations/, or a flat folder of stacked images beside their .xml files; docs/FORMAT.md) and prints its address. Open it in a browser: draw a box on the left eye (the top half) and the right box is proposed by matching the patch along the same rows of the right eye; drag or nudge either box. Files are written as extended Pascal VOC (labelImg-compatible; plain labelImg files open too, their boxes waiting for a right box), atomically, and never over a file that changed on disk since the page loaded it.\n\n\
Keys (labelImg's): w new box, d / a next / previous image, Del delete pair, Ctrl+S save, Space verified, Ctrl+D duplicate, arrows nudge 1 px (Shift 10), Tab next box, p propose again, Ctrl+Z undo, 1-9 class, Ctrl+wheel zoom.\n\n\
Examples:\n  odisp synth --out data/new --count 20 --seed 5 && odisp label data/new\n  odisp label photos/ --classes car,person,bike --port 8080"
)]
pub struct Args {
    /// Dataset folder to label (VOC layout or a flat folder of stacked images)
    pub dir: PathBuf,
    /// Classes, comma-separated, in key order (1-9); names already used in DIR are added after them
    /// [default: the names used in DIR, else car,cyclist,pedestrian,truck]
    #[arg(long, value_delimiter = ',')]
    pub classes: Vec<String>,
    /// Port to listen on (0: any free port)
    #[arg(long, default_value_t = 8321)]
    pub port: u16,
    /// Address to bind; anything but 127.0.0.1 exposes the folder to the network
    #[arg(long, default_value = "127.0.0.1")]
    pub host: IpAddr,
    /// Largest disparity (px, per eye) the right-box proposer searches
    #[arg(long, default_value_t = 128)]
    pub max_disparity: u32,
    /// Rows searched above and below for uncalibrated rigs
    #[arg(long, default_value_t = 3)]
    pub dy_search: u32,
    /// Do not save automatically when moving to another image (the page asks instead)
    #[arg(long)]
    pub no_autosave: bool,
}

pub fn run(a: Args) -> Result<ExitCode> {
    if !a.dir.is_dir() {
        bail!(
            "{}: not a folder (expected a dataset folder: JPEGImages/ + Annotations/, or stacked images beside .xml files)",
            a.dir.display()
        );
    }
    let store = Store::open(
        &a.dir,
        StoreConfig {
            classes: a.classes.clone(),
            propose: ProposeConfig {
                max_disparity: a.max_disparity,
                dy_search: a.dy_search,
                ..ProposeConfig::default()
            },
        },
    )
    .with_context(|| format!("cannot label {}", a.dir.display()))?;
    let n = store.entries()?.len();
    let classes = store.classes();
    let store = Arc::new(store);
    let settings = PageSettings {
        autosave: !a.no_autosave,
    };
    let addr = SocketAddr::new(a.host, a.port);
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .context("cannot start the async runtime")?;
    let dir = a.dir.display().to_string();
    rt.block_on(serve(store, settings, addr, |bound| {
        let host = if bound.ip().is_unspecified() {
            "127.0.0.1".to_string()
        } else {
            bound.ip().to_string()
        };
        println!(
            "odisp label: {n} images in {dir}; classes {}",
            classes.join(", ")
        );
        println!("open http://{host}:{}/  (Ctrl+C stops)", bound.port());
        if !bound.ip().is_loopback() {
            eprintln!(
                "warning: listening on {}, reachable from other machines",
                bound.ip()
            );
        }
    }))
    .with_context(|| {
        format!("cannot serve on {addr} (is the port in use? try --port 0 for any free port)")
    })?;
    Ok(ExitCode::SUCCESS)
}
