//! `odisp kitti stereo2015` and `odisp kitti object`.

use crate::progress::bar;
use anyhow::Result;
use odisp_data::kitti::{object, stereo2015};
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Mutex;

#[derive(clap::Subcommand)]
pub enum Command {
    /// Import KITTI Stereo 2015: stacked images, dense disparity (disp_occ_0 or disp_noc_0), calibration
    #[command(
        after_help = "Reads ROOT/training/{image_2,image_3}/NNNNNN_10.png, disp_occ_0/ (or disp_noc_0/) and calib_cam_to_cam/NNNNNN.txt (f = P_rect_02[0,0], B = (P_rect_02[0,3] - P_rect_03[0,3]) / f). The result has no object annotations: label it with the annotation tool.\n\n\
Example:\n  odisp kitti stereo2015 --root ~/kitti/data_scene_flow --out data/kitti2015"
    )]
    Stereo2015 {
        /// KITTI folder holding training/ (or training/ itself)
        #[arg(long)]
        root: PathBuf,
        /// Output dataset folder (empty or absent)
        #[arg(long)]
        out: PathBuf,
        /// Use disp_noc_0 (non-occluded pixels) instead of disp_occ_0
        #[arg(long)]
        noc: bool,
        /// Write into a non-empty output folder
        #[arg(long)]
        force: bool,
    },
    /// Import the KITTI object benchmark: left boxes from label_2, right boxes by projecting the 3-D boxes with P3
    #[command(
        after_help = "Reads ROOT/training/{image_2,image_3}/NNNNNN.png, label_2/NNNNNN.txt and calib/NNNNNN.txt. DontCare is skipped; truncated > 0 -> <truncated>1, occluded >= 2 -> <difficult>1; class names lowercased.\n\n\
Example:\n  odisp kitti object --root ~/kitti/object --out data/kitti-object"
    )]
    Object {
        /// KITTI object folder holding training/ (or training/ itself)
        #[arg(long)]
        root: PathBuf,
        /// Output dataset folder (empty or absent)
        #[arg(long)]
        out: PathBuf,
        /// Write into a non-empty output folder
        #[arg(long)]
        force: bool,
    },
}

pub fn run(c: Command) -> Result<ExitCode> {
    let pb = Mutex::new(None::<indicatif::ProgressBar>);
    let tick = |n: usize| {
        let mut g = pb.lock().expect("progress lock");
        if n > 0 {
            *g = Some(bar(n as u64, "import"));
        } else if let Some(b) = g.as_ref() {
            b.inc(1);
        }
    };
    let (s, out) = match c {
        Command::Stereo2015 {
            root,
            out,
            noc,
            force,
        } => {
            let kind = if noc {
                stereo2015::DispKind::Noc
            } else {
                stereo2015::DispKind::Occ
            };
            (stereo2015::import(&root, &out, kind, force, &tick)?, out)
        }
        Command::Object { root, out, force } => (object::import(&root, &out, force, &tick)?, out),
    };
    if let Some(b) = pb.lock().expect("progress lock").take() {
        b.finish_and_clear();
    }
    println!(
        "imported {} stereo pairs into {} ({} with dense disparity, {} with calibration, {} objects, {} without a right box); splits train {} / val {} / test {}",
        s.images,
        out.display(),
        s.with_disparity,
        s.with_calibration,
        s.objects,
        s.skipped_objects,
        s.splits[0],
        s.splits[1],
        s.splits[2]
    );
    Ok(ExitCode::SUCCESS)
}
