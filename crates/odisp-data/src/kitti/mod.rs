//! Import of the KITTI benchmarks from their published formats.
//!
//! * [`stereo2015`]: KITTI Stereo 2015 (`training/image_2`, `image_3`, `disp_occ_0` / `disp_noc_0`,
//!   `calib_cam_to_cam`) into stacked images with dense disparity and calibration.
//! * [`object`]: the KITTI object benchmark (`image_2`, `image_3`, `label_2`, `calib`), with right
//!   boxes from projecting each object's 3-D box with `P3`.
//!
//! Calibration files are `key: v1 v2 ...` lines ([`calib`]).

pub mod calib;
pub mod object;
pub mod stereo2015;

use crate::error::{invalid, io, Result};
use std::path::{Path, PathBuf};

/// The sorted files of `dir` whose names end with `suffix`, as (stem without suffix, path).
pub(crate) fn files_with_suffix(dir: &Path, suffix: &str) -> Result<Vec<(String, PathBuf)>> {
    if !dir.is_dir() {
        return Err(invalid(
            dir,
            "folder not found (check --root: it must hold the KITTI `training/` folder)",
        ));
    }
    let mut v: Vec<(String, PathBuf)> = std::fs::read_dir(dir)
        .map_err(io(dir))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter_map(|p| {
            let name = p.file_name()?.to_str()?.to_string();
            name.strip_suffix(suffix)
                .map(|s| (s.to_string(), p.clone()))
        })
        .collect();
    v.sort();
    Ok(v)
}

/// What an import wrote.
#[derive(Debug, Clone, Default)]
pub struct ImportSummary {
    pub images: usize,
    pub with_disparity: usize,
    pub with_calibration: usize,
    pub objects: usize,
    pub skipped_objects: usize,
    pub splits: [usize; 3],
}

/// The `training` folder under `root` and its left images `image_2/NNNNNN{suffix}`, as
/// (id, path); an error when there are none.
pub(crate) fn left_images(root: &Path, suffix: &str) -> Result<(PathBuf, Vec<(String, PathBuf)>)> {
    let t = training_dir(root);
    let dir = t.join("image_2");
    let lefts = files_with_suffix(&dir, suffix)?;
    if lefts.is_empty() {
        return Err(invalid(&dir, format!("holds no NNNNNN{suffix} images")));
    }
    Ok((t, lefts))
}

/// Find the `training` folder: `root/training` or `root` itself.
pub(crate) fn training_dir(root: &Path) -> PathBuf {
    let t = root.join("training");
    if t.is_dir() {
        t
    } else {
        root.to_path_buf()
    }
}
