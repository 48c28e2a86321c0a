//! `odisp dataset check` and `odisp dataset rig`.

use crate::progress::bar;
use anyhow::Result;
use odisp_data::dataset::{check, CheckReport, Dataset};
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(clap::Subcommand)]
pub enum Command {
    /// Validate every file of a dataset and print a summary; exits with 1 if problems were found
    #[command(
        after_help = "Decodes every image, parses every annotation and disparity map, and checks that sizes agree, \
that left boxes lie in the top half and right boxes in the bottom half, that boxes are non-degenerate, \
that each <delta> agrees with its boxes, and that the splits list existing images without overlap.\n\n\
Example:\n  odisp dataset check data/synth"
    )]
    Check {
        /// Dataset folder (VOC layout or flat labelImg folder)
        dir: PathBuf,
        #[command(flatten)]
        json: crate::json_report::JsonArg,
        /// Replace an existing --json file
        #[arg(long)]
        force: bool,
        /// Print every warning (by default the first 10)
        #[arg(long)]
        all_warnings: bool,
    },
    /// Record the stereo rig of every image of a dataset, for distances and the size check
    #[command(
        after_help = "Writes each image's calibration where `odisp eval` and `detect` look for it: \
DIR/Calibration/NAME.json in the VOC layout, NAME.calib.json beside the image in a flat folder (such as \
`odisp label` works on). The focal length is in pixels at the image's per-eye width, which the file \
records. With the baseline known, `odisp eval` and `detect` check each detection's height in metres \
(`odisp detect --help`, --no-size-check) and `detect` reports distances. Existing calibration files are \
kept unless --force is given.\n\n\
Examples:\n  odisp dataset rig data/mine --focal 451 --baseline 0.075\n  odisp dataset rig data/kitti-like --calib calib_cam_to_cam.txt --name kitti"
    )]
    Rig {
        /// Dataset folder (VOC layout or flat labelImg folder)
        dir: PathBuf,
        #[command(flatten)]
        rig: crate::rig::RigArgs,
        /// A name for the rig, written into each file: a dataset whose images name two or more
        /// rigs gets a report per rig from `odisp eval`
        #[arg(long)]
        name: Option<String>,
        /// Replace calibration files that exist
        #[arg(long)]
        force: bool,
    },
}

fn range(r: Option<(f32, f32)>) -> String {
    // round first so that -0.001 prints as 0.00, not -0.00
    let r2 = |v: f32| (v * 100.0).round() / 100.0 + 0.0;
    r.map_or("-".into(), |(a, b)| {
        format!("{:.2} .. {:.2} px", r2(a), r2(b))
    })
}

pub fn print_report(r: &CheckReport, all_warnings: bool) {
    println!("dataset    {}", r.root.display());
    if let Some(l) = r.layout {
        println!("layout     {l:?}");
    }
    println!("images     {} ({} annotated)", r.images, r.annotated);
    let sizes: Vec<String> = r
        .eye_sizes
        .iter()
        .map(|(k, v)| format!("{k} x{v}"))
        .collect();
    println!(
        "eye sizes  {}",
        if sizes.is_empty() {
            "-".into()
        } else {
            sizes.join(", ")
        }
    );
    println!(
        "objects    {} ({} with disparity, {} difficult)",
        r.objects, r.objects_with_disparity, r.difficult
    );
    for (c, n) in &r.per_class {
        println!("  {c:<12} {n}");
    }
    println!("dx range   {}", range(r.dx_range));
    println!("dy range   {}", range(r.dy_range));
    println!(
        "dense maps {} (range {})",
        r.dense_maps,
        range(r.dense_range)
    );
    let splits: Vec<String> = r.splits.iter().map(|(k, v)| format!("{k} {v}")).collect();
    println!(
        "splits     {}",
        if splits.is_empty() {
            "-".into()
        } else {
            splits.join(", ")
        }
    );
    let shown = if all_warnings {
        r.warnings.len()
    } else {
        r.warnings.len().min(10)
    };
    if !r.warnings.is_empty() {
        println!("warnings   {}", r.warnings.len());
        for w in &r.warnings[..shown] {
            println!("  warning: {w}");
        }
        if shown < r.warnings.len() {
            println!("  ... {} more (--all-warnings)", r.warnings.len() - shown);
        }
    }
    if r.problems.is_empty() {
        println!("problems   none");
    } else {
        println!("problems   {}", r.problems.len());
        for p in &r.problems {
            println!("  error: {p}");
        }
    }
}

pub fn run(c: Command) -> Result<ExitCode> {
    match c {
        Command::Rig {
            dir,
            rig,
            name,
            force,
        } => crate::dataset_rig::run(&dir, &rig, name.as_deref(), force),
        Command::Check {
            dir,
            json,
            force,
            all_warnings,
        } => {
            json.check(force, None)?;
            let ds = Dataset::open(&dir)?;
            let pb = bar(ds.items.len() as u64, "check");
            let r = check(&ds, &|| pb.inc(1));
            pb.finish_and_clear();
            json.write(&r)?;
            if !json.to_stdout() {
                print_report(&r, all_warnings);
            }
            Ok(if r.problems.is_empty() {
                ExitCode::SUCCESS
            } else {
                ExitCode::from(1)
            })
        }
    }
}
