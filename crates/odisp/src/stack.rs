//! `odisp stack` and `odisp unstack`.

use crate::outputs::check_output;
use anyhow::{bail, Context, Result};
use odisp_core::geometry::parse_size;
use odisp_core::stereo::{save_rgb, StereoPair};
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(clap::Args)]
#[command(
    after_help = "Examples:\n  odisp stack left.png right.png -o pair.png\n  odisp stack --sbs frame.jpg -o pair.png --resize 640x320"
)]
pub struct StackArgs {
    /// Left-eye image (or, with --sbs, the side-by-side frame)
    pub left: PathBuf,
    /// Right-eye image (not with --sbs)
    pub right: Option<PathBuf>,
    /// Output stacked image (png or jpg, by extension)
    #[arg(short = 'o', long = "out", alias = "output", value_name = "FILE")]
    pub output: PathBuf,
    /// The input is one side-by-side frame: left eye in the left half, right eye in the right half
    #[arg(long)]
    pub sbs: bool,
    /// Resize each eye to WIDTHxHEIGHT (e.g. 640x320); prints the scale factors for disparities
    #[arg(long, value_name = "WxH")]
    pub resize: Option<String>,
    /// Overwrite the output if it exists
    #[arg(long)]
    pub force: bool,
}

#[derive(clap::Args)]
#[command(
    after_help = "Example:\n  odisp unstack pair.png -o eyes/   # writes eyes/pair_left.png and eyes/pair_right.png"
)]
pub struct UnstackArgs {
    /// Stacked image (left on top, right below; even height)
    pub stacked: PathBuf,
    /// Output folder for NAME_left.png and NAME_right.png
    #[arg(short = 'o', long = "out", alias = "output", value_name = "DIR")]
    pub output: PathBuf,
    /// Overwrite existing files
    #[arg(long)]
    pub force: bool,
}

pub fn run_stack(a: StackArgs) -> Result<ExitCode> {
    let pair = match (a.sbs, &a.right) {
        (true, None) => StereoPair::load_sbs(&a.left)?,
        (true, Some(_)) => {
            bail!("--sbs takes one side-by-side frame; do not give a right image too")
        }
        (false, Some(r)) => StereoPair::load_pair(&a.left, r)?,
        (false, None) => {
            bail!("give a LEFT and a RIGHT image, or one side-by-side frame with --sbs")
        }
    };
    let inputs = [Some(a.left.as_path()), a.right.as_deref()];
    check_output(&a.output, a.force, inputs.into_iter().flatten())?;
    let (orig_w, orig_h) = (pair.width(), pair.height());
    let (pair, scale) = match &a.resize {
        Some(s) => {
            let (w, h) = parse_size(s)?;
            odisp_core::stereo::check_pixels(
                w as u64,
                2 * h as u64,
                &format!("--resize {s} (stacked)"),
            )?;
            pair.resize(w, h)
        }
        None => (pair.clone(), odisp_core::stereo::Scale::default()),
    };
    let stacked = pair.stacked();
    save_rgb(&stacked, &a.output).with_context(|| format!("writing {}", a.output.display()))?;
    println!(
        "wrote {} ({}x{} stacked; eyes {}x{} from {}x{}; scale sx={:.6} sy={:.6}: a disparity d measured here is d / sx = d * {:.6} original pixels)",
        a.output.display(),
        stacked.width(),
        stacked.height(),
        pair.width(),
        pair.height(),
        orig_w,
        orig_h,
        scale.sx,
        scale.sy,
        1.0 / scale.sx
    );
    if (scale.sy / scale.sx - 1.0).abs() > 0.02 {
        println!(
            "note: the eyes changed aspect ratio: heights in metres from a box and its disparity \
             come out sy/sx = {:.3} times the true ones here, so detect, eval and track need \
             --no-size-check on this image",
            scale.sy / scale.sx
        );
    }
    Ok(ExitCode::SUCCESS)
}

pub fn run_unstack(a: UnstackArgs) -> Result<ExitCode> {
    let pair = StereoPair::load_stacked(&a.stacked)?;
    std::fs::create_dir_all(&a.output)
        .with_context(|| format!("creating {}", a.output.display()))?;
    let stem = a
        .stacked
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| "pair".into());
    let l = a.output.join(format!("{stem}_left.png"));
    let r = a.output.join(format!("{stem}_right.png"));
    check_output(&l, a.force, [a.stacked.as_path()])?;
    check_output(&r, a.force, [a.stacked.as_path()])?;
    save_rgb(&pair.left, &l)?;
    save_rgb(&pair.right, &r)?;
    println!(
        "wrote {} and {} ({}x{} each)",
        l.display(),
        r.display(),
        pair.width(),
        pair.height()
    );
    Ok(ExitCode::SUCCESS)
}
