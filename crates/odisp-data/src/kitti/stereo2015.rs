//! KITTI Stereo 2015 import: `training/image_2/NNNNNN_10.png` (left) and `image_3` (right) become
//! stacked images; `disp_occ_0` (default) or `disp_noc_0` become `Disparity/`; `calib_cam_to_cam/NNNNNN.txt`
//! gives focal length and baseline, written to `Calibration/NNNNNN.json`.
//! Only the `_10` frames have ground truth; `_11` frames are not imported.

use super::calib::{stereo_calibration, CalibFile};
use super::{left_images, ImportSummary};
use crate::dataset::DatasetWriter;
use crate::error::{invalid, Result};
use odisp_core::dispmap::DispMap;
use odisp_core::stereo::{save_rgb, StereoPair};
use rayon::prelude::*;
use std::path::Path;

/// Which KITTI disparity maps to import.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DispKind {
    /// `disp_occ_0`: all pixels with ground truth, occluded ones included.
    Occ,
    /// `disp_noc_0`: non-occluded pixels only.
    Noc,
}

pub fn import(
    root: &Path,
    out: &Path,
    disp: DispKind,
    overwrite: bool,
    tick: &(dyn Fn(usize) + Sync),
) -> Result<ImportSummary> {
    let (t, lefts) = left_images(root, "_10.png")?;
    tick(lefts.len());
    let writer = DatasetWriter::create(out, overwrite)?;
    let disp_dir = t.join(match disp {
        DispKind::Occ => "disp_occ_0",
        DispKind::Noc => "disp_noc_0",
    });
    let results: Vec<Result<(bool, bool)>> = lefts
        .par_iter()
        .map(|(id, left)| {
            let right = t.join("image_3").join(format!("{id}_10.png"));
            let pair = StereoPair::load_pair(left, &right)?;
            save_rgb(&pair.stacked(), &writer.image_path(id, "png"))?;
            let dp = disp_dir.join(format!("{id}_10.png"));
            let has_disp = dp.is_file();
            if has_disp {
                let d = DispMap::load(&dp)?;
                if (d.width, d.height) != (pair.width(), pair.height()) {
                    return Err(invalid(
                        &dp,
                        format!(
                            "is {}x{}, expected the image size {}x{}",
                            d.width,
                            d.height,
                            pair.width(),
                            pair.height()
                        ),
                    ));
                }
                writer.write_dense(id, &d)?;
            }
            let cp = t.join("calib_cam_to_cam").join(format!("{id}.txt"));
            let has_calib = cp.is_file();
            if has_calib {
                let c = CalibFile::load(&cp)?;
                let p2 = c.p34(&["P_rect_02"], &cp)?;
                let p3 = c.p34(&["P_rect_03"], &cp)?;
                writer.write_calibration(id, &stereo_calibration(&p2, &p3, pair.width(), &cp)?)?;
            }
            tick(0);
            Ok((has_disp, has_calib))
        })
        .collect();
    let mut s = ImportSummary {
        images: lefts.len(),
        ..Default::default()
    };
    for r in results {
        let (d, c) = r?;
        s.with_disparity += d as usize;
        s.with_calibration += c as usize;
    }
    let ids: Vec<String> = lefts.into_iter().map(|(id, _)| id).collect();
    s.splits = writer.write_splits(&ids, 0.1, 0.1)?;
    writer.commit()?;
    Ok(s)
}
