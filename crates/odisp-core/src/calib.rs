//! Calibration for distance: `Z = f * B / d`, with the focal length `f` in pixels of the image whose
//! disparity `d` is measured and the baseline `B` in metres.

use crate::error::{CoreError, Result};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// The two numbers distance needs, and the image width at which `focal_px` holds.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Calibration {
    pub focal_px: f64,
    pub baseline_m: f64,
    /// Per-eye image width at which `focal_px` is expressed (to rescale it for resized images).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub image_width: Option<u32>,
}

impl Calibration {
    pub fn new(focal_px: f64, baseline_m: f64) -> Result<Self> {
        if !(focal_px.is_finite() && focal_px > 0.0) {
            return Err(CoreError::Invalid(format!(
                "focal length {focal_px} px: expected a positive number of pixels"
            )));
        }
        if !(baseline_m.is_finite() && baseline_m > 0.0) {
            return Err(CoreError::Invalid(format!(
                "baseline {baseline_m} m: expected a positive distance in metres"
            )));
        }
        Ok(Calibration {
            focal_px,
            baseline_m,
            image_width: None,
        })
    }

    /// Distance in metres of a disparity `dx` measured in this calibration's pixels; `None` when
    /// the disparity is not positive (at or beyond infinity).
    pub fn distance(&self, dx: f64) -> Option<f64> {
        (dx > 0.0).then(|| self.focal_px * self.baseline_m / dx)
    }

    /// The calibration for an image resized by `sx` horizontally.
    pub fn scaled(&self, sx: f64) -> Calibration {
        Calibration {
            focal_px: self.focal_px * sx,
            baseline_m: self.baseline_m,
            image_width: self.image_width.map(|w| (w as f64 * sx).round() as u32),
        }
    }

    /// This calibration for images `eye_width` pixels wide per eye (rescaled when it records
    /// another width, unchanged when it records none).
    pub fn at_width(&self, eye_width: u32) -> Calibration {
        match self.image_width {
            Some(w) if w != eye_width => self.scaled(eye_width as f64 / w as f64),
            _ => *self,
        }
    }

    /// Read odisp's calibration JSON (`{"focal_px": .., "baseline_m": .., "image_width": ..}`).
    pub fn load_json(path: &Path) -> Result<Self> {
        let c: Calibration = read_json(path, "expected {\"focal_px\": F, \"baseline_m\": B}")?;
        Calibration::new(c.focal_px, c.baseline_m)
            .map(|mut k| {
                k.image_width = c.image_width;
                k
            })
            .map_err(|e| CoreError::Invalid(format!("{}: {e}", path.display())))
    }

    pub fn save_json(&self, path: &Path) -> Result<()> {
        self.save_json_of_rig(path, None)
    }

    /// Write the calibration, with the rig's name (`"rig"`) when given: datasets that mix rigs
    /// name each image's rig so that `odisp eval` can report each apart.
    pub fn save_json_of_rig(&self, path: &Path, rig: Option<&str>) -> Result<()> {
        let mut v = serde_json::to_value(self).expect("calibration serialises");
        if let Some(r) = rig {
            v["rig"] = serde_json::Value::String(r.to_string());
        }
        let text = serde_json::to_string_pretty(&v).expect("calibration serialises");
        std::fs::write(path, text + "\n").map_err(|e| CoreError::Io {
            path: path.to_path_buf(),
            source: e,
        })
    }
}

/// The rig name a calibration file gives (`"rig": "NAME"`), if any.
pub fn rig_name(path: &Path) -> Result<Option<String>> {
    #[derive(Deserialize)]
    struct Named {
        rig: Option<String>,
    }
    let n: Named = read_json(path, "`rig`, when given, is a name in quotes")?;
    Ok(n.rig)
}

/// A calibration file parsed as `T`; `hint` says what was expected.
fn read_json<T: serde::de::DeserializeOwned>(path: &Path, hint: &str) -> Result<T> {
    let text = std::fs::read_to_string(path).map_err(|e| CoreError::Io {
        path: path.to_path_buf(),
        source: e,
    })?;
    serde_json::from_str(&text).map_err(|e| {
        CoreError::Invalid(format!(
            "{}: invalid calibration JSON: {e} ({hint})",
            path.display()
        ))
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_rig_name_is_written_and_read_back_and_ignored_by_the_distance_reader() {
        let dir = tempfile_dir();
        let p = dir.join("c.json");
        let c = Calibration::new(700.0, 0.5).unwrap();
        c.save_json_of_rig(&p, Some("left rig")).unwrap();
        assert_eq!(rig_name(&p).unwrap().as_deref(), Some("left rig"));
        assert_eq!(Calibration::load_json(&p).unwrap(), c);
        c.save_json(&p).unwrap();
        assert_eq!(rig_name(&p).unwrap(), None);
        std::fs::write(&p, r#"{"focal_px": 700, "baseline_m": 0.5, "rig": 3}"#).unwrap();
        assert!(rig_name(&p).unwrap_err().to_string().contains("rig"));
        std::fs::remove_dir_all(&dir).unwrap();
    }

    fn tempfile_dir() -> std::path::PathBuf {
        let d = std::env::temp_dir().join(format!("odisp-calib-{}", std::process::id()));
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    #[test]
    fn kitti_like_distance() {
        // KITTI: f = 721.5377 px, B = 0.5327 m; 33 px -> 11.65 m
        let c = Calibration::new(721.5377, 0.5327).unwrap();
        assert!((c.distance(33.0).unwrap() - 11.647).abs() < 1e-2);
        assert_eq!(c.distance(0.0), None);
        // at half resolution the same object has half the disparity and the same distance
        let h = c.scaled(0.5);
        assert!((h.distance(16.5).unwrap() - c.distance(33.0).unwrap()).abs() < 1e-9);
        assert!(Calibration::new(-1.0, 0.5).is_err());
        assert!(Calibration::new(700.0, 0.0).is_err());
    }
}
