//! `odisp synth`: a synthetic stereo dataset.

use crate::progress::bar;
use anyhow::{bail, Result};
use odisp_core::geometry::parse_size;
use odisp_data::synth::sequence::{write_sequences, SequenceConfig};
use odisp_data::synth::{write_dataset, SynthConfig, SynthStyle, CLASSES};
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

#[derive(clap::Args)]
#[command(
    after_help = "Writes DIR/JPEGImages (stacked images), DIR/Annotations (extended VOC), DIR/Disparity (exact dense \
left disparity, KITTI 16-bit encoding), DIR/Calibration (focal length and baseline of each scene's rig, for distances) \
and DIR/ImageSets/Main/{train,val,test}.txt, and DIR/synth-style.toml (the style used, every knob). The same \
seed and style give the same images. Objects: cars, pedestrians, cyclists, trucks, at disparities of about 1 \
to 60 px at 640 px width, occluding each other and cut by all four image edges.\n\n\
Styles (--style): `street` (default) is a road under sky and buildings. `broad` randomises the world for \
pretraining a detector that transfers to real cameras: streets, parking lots, yards and rooms, real \
photographs as backdrops and floors, unlabelled distractors (boxes, poles, signs, fences, blobs, lone wheels, \
window rows, tables), greyscale frames, JPEG artefacts, vignetting, focal lengths and camera heights over a \
wide range. `heldout` is a world no training style draws from (greyscale rooms and yards over photographs \
kept apart), for measuring transfer. A TOML file changes any knob of a built-in style; see docs/SYNTH.md.\n\n\
With --frames N, writes --count sequences (default 1) as folders DIR/000, DIR/001, ...: each is \
a dataset of its N frames (all in the test split) with truth.jsonl (per frame: track id, boxes, \
disparity, distance, closing speed and time to collision; the format `odisp track` writes) and \
sequence.json (fps, rig, camera speed). Parked, leading, braking, overtaking, oncoming and crossing \
objects, a camera moving at --ego-speed, and objects arriving over time (docs/FORMAT.md, \
\"Sequences\").\n\n\
Examples:\n  odisp synth --out data/train --count 2000 --seed 1\n  odisp synth --out data/broad --count 4000 --seed 21 --style broad\n  odisp synth --out data/test --count 200 --seed 1001 --eye-size 640x320 --dy-max 2\n  odisp synth --out data/rigs --count 240 --seed 1002 --rig rectified:0 --rig misaligned:2\n  odisp synth --print-style broad > my-style.toml\n  odisp synth --out data/seq-test --frames 60 --fps 10 --count 5 --seed 3001"
)]
pub struct Args {
    /// Output dataset folder (must be empty or absent, unless --force)
    #[arg(long, required_unless_present = "print_style")]
    pub out: Option<PathBuf>,
    /// The world to draw: street (default), broad, heldout, or a TOML style file
    #[arg(long, default_value = "street", value_name = "NAME|FILE")]
    pub style: String,
    /// A named rig, NAME or NAME:DY_MAX (its own largest vertical misalignment in pixels);
    /// repeat for a set that mixes rigs: image i is taken with rig i mod n, and `odisp eval`
    /// reports each rig apart
    #[arg(long = "rig", value_name = "NAME[:DY_MAX]")]
    pub rigs: Vec<String>,
    /// Print a style's every knob as TOML (a starting point for a style file) and exit
    #[arg(long, value_name = "NAME|FILE")]
    pub print_style: Option<String>,
    /// Number of stereo pairs (default 50), or of sequences with --frames (default 1)
    #[arg(long)]
    pub count: Option<usize>,
    /// Write sequences of this many frames instead of unrelated pairs: moving objects and a moving
    /// camera, with ground-truth tracks (see below)
    #[arg(long, value_name = "N")]
    pub frames: Option<usize>,
    /// Frames per second of a sequence (with --frames)
    #[arg(long, default_value_t = 10.0, requires = "frames")]
    pub fps: f64,
    /// The camera's forward speed in metres per second, SPEED or LO:HI (one draw per sequence;
    /// with --frames)
    #[arg(
        long,
        default_value = "0:10",
        value_name = "SPEED|LO:HI",
        requires = "frames"
    )]
    pub ego_speed: String,
    /// Random seed; the same seed and settings give identical files
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Size of each eye, WIDTHxHEIGHT (the stacked image is WIDTH x 2*HEIGHT)
    #[arg(long, default_value = "640x320", value_name = "WxH")]
    pub eye_size: String,
    /// Largest vertical misalignment between the eyes in pixels (uncalibrated rigs); 0 = rectified
    #[arg(long, default_value_t = 0.0)]
    pub dy_max: f32,
    /// Classes to draw, comma-separated (from: car, pedestrian, cyclist, truck, bus)
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "car,pedestrian,cyclist,truck"
    )]
    pub classes: Vec<String>,
    /// Most objects per image
    #[arg(long, default_value_t = 10)]
    pub max_objects: usize,
    /// Image format: png (lossless) or jpg (smaller, quality 75)
    #[arg(long, default_value = "png")]
    pub format: String,
    /// Supersampling per axis for anti-aliasing (1 = none, 2 = 4 samples per pixel)
    #[arg(long, default_value_t = 2)]
    pub supersample: u32,
    /// Share of images in the validation split
    #[arg(long, default_value_t = 0.1)]
    pub val_fraction: f64,
    /// Share of images in the test split
    #[arg(long, default_value_t = 0.1)]
    pub test_fraction: f64,
    /// Write into a non-empty output folder (existing files of the same names are replaced)
    #[arg(long)]
    pub force: bool,
}

/// Most images one `odisp synth` run writes (a dataset of that size is about 2 TB of PNGs).
const MAX_COUNT: usize = 10_000_000;
/// Longest side of a synthetic eye, in pixels.
const MAX_EYE_SIDE: u32 = 8192;

/// `--eye-size WxH` of a synthetic pair (`odisp synth`, `odisp bench`): parsed and within
/// 32x16 ..= 8192 px a side.
pub fn eye_size(text: &str) -> Result<(u32, u32)> {
    let (w, h) = parse_size(text)?;
    if w < 32 || h < 16 {
        bail!("--eye-size {w}x{h} is too small: each eye must be at least 32x16");
    }
    if w > MAX_EYE_SIDE || h > MAX_EYE_SIDE {
        bail!(
            "--eye-size {w}x{h} is too large: each side of an eye may be at most {MAX_EYE_SIDE} px"
        );
    }
    Ok((w, h))
}

pub fn config(a: &Args) -> Result<SynthConfig> {
    let style = SynthStyle::resolve(&a.style).map_err(anyhow::Error::msg)?;
    let (w, h) = eye_size(&a.eye_size)?;
    for c in &a.classes {
        if !CLASSES.contains(&c.as_str()) {
            bail!(
                "--classes: unknown class `{c}`; choose from {}",
                CLASSES.join(", ")
            );
        }
    }
    if a.classes.is_empty() {
        bail!("--classes: give at least one class");
    }
    if !["png", "jpg"].contains(&a.format.as_str()) {
        bail!("--format `{}`: expected png or jpg", a.format);
    }
    let count = a.count.unwrap_or(if a.frames.is_some() { 1 } else { 50 });
    if count == 0 || count > MAX_COUNT {
        bail!("--count {count}: expected 1 to {MAX_COUNT} images");
    }
    if !(0.0..=1.0).contains(&(a.val_fraction + a.test_fraction))
        || a.val_fraction < 0.0
        || a.test_fraction < 0.0
    {
        bail!("--val-fraction and --test-fraction must be non-negative and sum to at most 1");
    }
    if !(a.dy_max >= 0.0 && a.dy_max.is_finite()) {
        bail!("--dy-max must be a non-negative number of pixels");
    }
    let rigs = a
        .rigs
        .iter()
        .map(|r| parse_rig(r, a.dy_max))
        .collect::<Result<Vec<_>>>()?;
    Ok(SynthConfig {
        rigs,
        count,
        seed: a.seed,
        eye_width: w,
        eye_height: h,
        classes: a.classes.clone(),
        max_objects: a.max_objects.max(2),
        dy_max: a.dy_max,
        supersample: a.supersample.clamp(1, 4),
        format: a.format.clone(),
        val_fraction: a.val_fraction,
        test_fraction: a.test_fraction,
        style,
    })
}

/// Most frames of all sequences of one run together.
const MAX_FRAMES: usize = 10_000_000;

fn sequence_config(a: &Args, frames: usize, count: usize) -> Result<SequenceConfig> {
    if frames < 2 || frames.saturating_mul(count) > MAX_FRAMES {
        bail!("--frames {frames}: expected 2 or more, and at most {MAX_FRAMES} frames over all --count sequences");
    }
    if !(a.fps.is_finite() && a.fps > 0.0 && a.fps <= 1000.0) {
        bail!(
            "--fps {}: expected a number of frames per second in (0, 1000]",
            a.fps
        );
    }
    let bad = || {
        anyhow::anyhow!(
            "--ego-speed {}: expected SPEED or LO:HI in metres per second, 0 to 60",
            a.ego_speed
        )
    };
    let num = |t: &str| -> Result<f32> {
        let v: f32 = t.trim().parse().map_err(|_| bad())?;
        if !(0.0..=60.0).contains(&v) {
            return Err(bad());
        }
        Ok(v)
    };
    let ego_speed = match a.ego_speed.split_once(':') {
        Some((lo, hi)) => [num(lo)?, num(hi)?],
        None => [num(&a.ego_speed)?; 2],
    };
    if ego_speed[0] > ego_speed[1] {
        return Err(bad());
    }
    Ok(SequenceConfig {
        frames,
        fps: a.fps,
        ego_speed,
        ..Default::default()
    })
}

fn run_sequences(
    a: &Args,
    cfg: &SynthConfig,
    seq: SequenceConfig,
    out: &std::path::Path,
) -> Result<ExitCode> {
    let pb = bar((cfg.count * seq.frames) as u64, "synth");
    let t = Instant::now();
    let s = write_sequences(cfg, &seq, out, a.force, &|| pb.inc(1))?;
    pb.finish_and_clear();
    let secs = t.elapsed().as_secs_f64();
    println!(
        "wrote {} `{}` sequence{} of {} frames at {} fps ({}x{} per eye; {} tracks, {} annotated object-frames) to {} in {:.1} s ({:.1} frames/s)",
        s.sequences,
        a.style,
        if s.sequences == 1 { "" } else { "s" },
        seq.frames,
        seq.fps,
        cfg.eye_width,
        cfg.eye_height,
        s.tracks,
        s.objects,
        out.display(),
        secs,
        s.frames as f64 / secs
    );
    Ok(ExitCode::SUCCESS)
}

/// `NAME` or `NAME:DY_MAX`.
fn parse_rig(spec: &str, default_dy: f32) -> Result<(String, f32)> {
    let (name, dy) = match spec.split_once(':') {
        None => (spec, default_dy),
        Some((n, d)) => {
            let dy: f32 = d
                .parse()
                .map_err(|_| anyhow::anyhow!("--rig {spec}: `{d}` is not a number of pixels"))?;
            (n, dy)
        }
    };
    if name.is_empty() || name.chars().any(|c| c.is_control()) {
        bail!("--rig {spec}: expected NAME or NAME:DY_MAX with a non-empty printable name");
    }
    if !(dy >= 0.0 && dy <= 64.0) {
        bail!("--rig {spec}: DY_MAX must be 0 to 64 pixels");
    }
    Ok((name.to_string(), dy))
}

pub fn run(a: Args) -> Result<ExitCode> {
    if let Some(spec) = &a.print_style {
        let style = SynthStyle::resolve(spec).map_err(anyhow::Error::msg)?;
        print!(
            "# odisp synth style `{spec}`: every knob (see docs/SYNTH.md)\n{}",
            style.to_toml()
        );
        return Ok(ExitCode::SUCCESS);
    }
    let cfg = config(&a)?;
    let out = a
        .out
        .clone()
        .expect("clap requires --out without --print-style");
    if let Some(frames) = a.frames {
        return run_sequences(&a, &cfg, sequence_config(&a, frames, cfg.count)?, &out);
    }
    let pb = bar(cfg.count as u64, "synth");
    let t = Instant::now();
    let s = write_dataset(&cfg, &out, a.force, &|| pb.inc(1))?;
    pb.finish_and_clear();
    let secs = t.elapsed().as_secs_f64();
    let classes: Vec<String> = s
        .per_class
        .iter()
        .map(|(k, v)| format!("{k} {v}"))
        .collect();
    let classes = if classes.is_empty() {
        String::new()
    } else {
        format!(" ({})", classes.join(", "))
    };
    println!(
        "wrote {} `{}` stereo pairs ({}x{} per eye) with {} objects{} to {} in {:.1} s ({:.1} images/s); splits train {} / val {} / test {}",
        s.images,
        a.style,
        cfg.eye_width,
        cfg.eye_height,
        s.objects,
        classes,
        out.display(),
        secs,
        s.images as f64 / secs,
        s.splits[0],
        s.splits[1],
        s.splits[2]
    );
    Ok(ExitCode::SUCCESS)
}
