//! The rig flags `detect` and `track` share (`--focal` with `--baseline`, or `--calib FILE`) and
//! the calibration files found beside an input.

use anyhow::Result;
use odisp_core::calib::Calibration;
use odisp_data::kitti::calib::{stereo_calibration, CalibFile};
use std::path::{Path, PathBuf};

#[derive(clap::Args)]
pub struct RigArgs {
    /// Focal length in pixels at the input's per-eye width (with --baseline)
    #[arg(long, requires = "baseline")]
    pub focal: Option<f64>,
    /// Stereo baseline in metres (with --focal)
    #[arg(long, requires = "focal")]
    pub baseline: Option<f64>,
    /// Calibration file: odisp JSON, KITTI calib_cam_to_cam.txt, or KITTI object calib
    #[arg(long, conflicts_with = "focal")]
    pub calib: Option<PathBuf>,
}

impl RigArgs {
    /// Refuse a focal length or baseline that is not a positive number, before any work.
    pub fn check(&self) -> Result<()> {
        if let (Some(f), Some(b)) = (self.focal, self.baseline) {
            Calibration::new(f, b)?;
        }
        Ok(())
    }

    /// The rig the flags give, for images `eye_width` pixels wide per eye; `None` without flags.
    pub fn given(&self, eye_width: u32) -> Result<Option<Calibration>> {
        if let Some(c) = &self.calib {
            return Ok(Some(load_calibration(c, eye_width)?));
        }
        Ok(match (self.focal, self.baseline) {
            (Some(f), Some(b)) => Some(Calibration::new(f, b)?),
            _ => None,
        })
    }
}

/// A calibration file: odisp JSON, or KITTI's `calib_cam_to_cam.txt` (`P_rect_02`/`P_rect_03`)
/// or object calib (`P2`/`P3`) at `eye_width`.
pub fn load_calibration(path: &Path, eye_width: u32) -> Result<Calibration> {
    if path.extension().is_some_and(|e| e == "json") {
        return Ok(Calibration::load_json(path)?);
    }
    let f = CalibFile::load(path)?;
    let (l, r) = match f.p34(&["P_rect_02"], path) {
        Ok(l) => (l, f.p34(&["P_rect_03"], path)?),
        Err(_) => (f.p34(&["P2"], path)?, f.p34(&["P3"], path)?),
    };
    Ok(stereo_calibration(&l, &r, eye_width, path)?)
}

/// A calibration beside an input file: `stem.calib.json` next to it, or
/// `../Calibration/stem.json` (as `odisp synth` and `odisp kitti` write them).
pub fn calibration_beside(input: &Path) -> Option<PathBuf> {
    let stem = input.file_stem()?.to_string_lossy().into_owned();
    let dir = input.parent()?;
    let a = dir.join(format!("{stem}.calib.json"));
    if a.is_file() {
        return Some(a);
    }
    let b = dir
        .parent()?
        .join("Calibration")
        .join(format!("{stem}.json"));
    b.is_file().then_some(b)
}
