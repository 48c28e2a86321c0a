//! KITTI calibration text files: one `key: numbers...` per line.
//!
//! `calib_cam_to_cam.txt` (raw / stereo 2015) names the rectified projections `P_rect_02`,
//! `P_rect_03`; the object benchmark's `calib/NNNNNN.txt` names them `P2`, `P3`. Focal length
//! `f = P2[0,0]`, baseline `B = (P2[0,3] - P3[0,3]) / f` (P3's fourth column holds `-f * B` relative
//! to the reference camera, as does P2's for its own offset).

use crate::error::{invalid, io, Result};
use odisp_core::calib::Calibration;
use std::collections::BTreeMap;
use std::path::Path;

/// A 3x4 projection matrix, row-major.
pub type P34 = [[f64; 4]; 3];

/// The parsed key/value lines of a calibration file.
#[derive(Debug, Clone)]
pub struct CalibFile {
    pub values: BTreeMap<String, Vec<f64>>,
    /// Lines whose values are not all numbers (`calib_time: 09-Jan-2012 ...`): the key's line
    /// number (1-based) and its first value that is not a number, for messages.
    pub not_numeric: BTreeMap<String, (usize, String)>,
}

impl CalibFile {
    pub fn load(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(io(path))?;
        Self::parse(&text, path)
    }

    /// Parse a calibration file's text; `path` only names the source in messages.
    pub fn parse(text: &str, path: &Path) -> Result<Self> {
        let mut values = BTreeMap::new();
        let mut not_numeric = BTreeMap::new();
        for (n, line) in text.lines().enumerate() {
            let line = line.trim();
            if line.is_empty() {
                continue;
            }
            let Some((k, rest)) = line.split_once(':') else {
                return Err(invalid(
                    path,
                    format!("line {}: expected `key: values`, found `{line}`", n + 1),
                ));
            };
            // non-numeric values (calib_time: 09-Jan-2012 ...) are kept out of `values`
            let nums: std::result::Result<Vec<f64>, _> =
                rest.split_whitespace().map(str::parse).collect();
            match nums {
                Ok(v) => {
                    values.insert(k.trim().to_string(), v);
                }
                Err(_) => {
                    let bad = rest
                        .split_whitespace()
                        .find(|t| t.parse::<f64>().is_err())
                        .unwrap_or_default();
                    not_numeric.insert(k.trim().to_string(), (n + 1, bad.to_string()));
                }
            }
        }
        Ok(CalibFile {
            values,
            not_numeric,
        })
    }

    /// A 3x4 matrix under the first key present.
    pub fn p34(&self, keys: &[&str], path: &Path) -> Result<P34> {
        for k in keys {
            if let Some(v) = self.values.get(*k) {
                if v.len() != 12 {
                    return Err(invalid(
                        path,
                        format!(
                            "`{k}` has {} numbers, expected 12 (a 3x4 projection matrix)",
                            v.len()
                        ),
                    ));
                }
                if let Some(x) = v.iter().find(|x| !x.is_finite()) {
                    return Err(invalid(
                        path,
                        format!("`{k}` holds {x}, expected 12 finite numbers"),
                    ));
                }
                let mut m = [[0.0; 4]; 3];
                for (i, x) in v.iter().enumerate() {
                    m[i / 4][i % 4] = *x;
                }
                return Ok(m);
            }
            if let Some((line, bad)) = self.not_numeric.get(*k) {
                return Err(invalid(
                    path,
                    format!("line {line}: `{k}` holds `{bad}`, which is not a number (expected 12 numbers, a 3x4 projection matrix)"),
                ));
            }
        }
        Err(invalid(
            path,
            format!(
                "no `{}` line (expected the rectified projection matrix)",
                keys.join("` or `")
            ),
        ))
    }
}

/// Focal length and baseline from the left (P2) and right (P3) rectified projections.
pub fn stereo_calibration(
    p2: &P34,
    p3: &P34,
    image_width: u32,
    path: &Path,
) -> Result<Calibration> {
    let f = p2[0][0];
    let b = (p2[0][3] - p3[0][3]) / f;
    let mut c = Calibration::new(f, b).map_err(|e| invalid(path, e.to_string()))?;
    c.image_width = Some(image_width);
    Ok(c)
}

/// Project a camera-frame point with a 3x4 matrix; `None` behind the camera.
pub fn project(p: &P34, x: f64, y: f64, z: f64) -> Option<(f64, f64)> {
    let u = p[0][0] * x + p[0][1] * y + p[0][2] * z + p[0][3];
    let v = p[1][0] * x + p[1][1] * y + p[1][2] * z + p[1][3];
    let w = p[2][0] * x + p[2][1] * y + p[2][2] * z + p[2][3];
    (w > 1e-6).then(|| (u / w, v / w))
}
