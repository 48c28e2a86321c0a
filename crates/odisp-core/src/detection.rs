//! The detections file (`odisp-detections`, JSON) written by `odisp detect --json` and read by
//! `odisp eval --detections`. See `docs/FORMAT.md`.

use crate::error::{CoreError, Result};
use crate::geometry::BBox;
use serde::{Deserialize, Serialize};
use std::path::Path;

pub const FORMAT_NAME: &str = "odisp-detections";
pub const FORMAT_VERSION: u32 = 1;

/// One detected object: class, score, left and right boxes in per-eye pixels, and its disparity.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Detection {
    pub class: String,
    pub score: f32,
    /// Left-eye box, `[x0, y0, x1, y1]`, 0-based continuous per-eye pixels.
    pub left: BBox,
    /// Right-eye box in the right eye's own coordinates (not offset by the stacked top half).
    pub right: BBox,
    pub dx: f32,
    pub dy: f32,
    /// The network's own `dx` when `dx` was refined by matching the left box in the right eye
    /// (see `refine`); absent when it was not.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub dx_net: Option<f32>,
    /// The network's own `dy`, likewise.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub dy_net: Option<f32>,
    /// Distance in metres when a calibration was given.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub distance_m: Option<f32>,
}

impl Detection {
    /// A detection whose right box is its left box moved by `(-dx, -dy)` (unclipped), with no
    /// refinement record and no distance.
    pub fn from_disparity(class: &str, score: f32, left: BBox, dx: f32, dy: f32) -> Detection {
        Detection {
            class: class.into(),
            score,
            left,
            right: crate::disparity::right_box_from_disparity(&left, dx, dy),
            dx,
            dy,
            dx_net: None,
            dy_net: None,
            distance_m: None,
        }
    }
}

/// The detections of one image.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ImageDetections {
    /// Image id: the file stem, matching the dataset's annotation name.
    pub id: String,
    /// The image file as given to the detector.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub image: Option<String>,
    /// Per-eye size of the image in which the boxes are expressed.
    pub eye_width: u32,
    pub eye_height: u32,
    pub detections: Vec<Detection>,
}

/// A whole detections file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DetectionsFile {
    pub format: String,
    pub version: u32,
    pub images: Vec<ImageDetections>,
}

impl DetectionsFile {
    pub fn new(images: Vec<ImageDetections>) -> Self {
        DetectionsFile {
            format: FORMAT_NAME.into(),
            version: FORMAT_VERSION,
            images,
        }
    }

    pub fn load(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|e| CoreError::Io {
            path: path.to_path_buf(),
            source: e,
        })?;
        Self::parse(&text, path)
    }

    /// Parse a detections file's text; `path` only names the source in messages.
    pub fn parse(text: &str, path: &Path) -> Result<Self> {
        let bad = |message: String| CoreError::Detections {
            path: path.to_path_buf(),
            message,
        };
        let f: DetectionsFile = serde_json::from_str(text).map_err(|e| bad(e.to_string()))?;
        if f.format != FORMAT_NAME {
            return Err(bad(format!(
                "format is `{}`, expected `{FORMAT_NAME}`",
                f.format
            )));
        }
        if f.version != FORMAT_VERSION {
            return Err(bad(format!(
                "version {} is not supported (this odisp reads version {FORMAT_VERSION})",
                f.version
            )));
        }
        for img in &f.images {
            if img.eye_width == 0 || img.eye_height == 0 {
                return Err(bad(format!(
                    "image `{}`: eye size {}x{}, expected a positive width and height",
                    img.id, img.eye_width, img.eye_height
                )));
            }
            for (i, d) in img.detections.iter().enumerate() {
                if !d.left.is_valid() || !d.right.is_valid() {
                    return Err(bad(format!(
                        "image `{}`, detection {i}: degenerate box (expected x0 < x1 and y0 < y1)",
                        img.id
                    )));
                }
                if !(0.0..=1.0).contains(&d.score) {
                    return Err(bad(format!(
                        "image `{}`, detection {i}: score {} is outside [0, 1]",
                        img.id, d.score
                    )));
                }
            }
        }
        Ok(f)
    }

    pub fn save(&self, path: &Path) -> Result<()> {
        let text = serde_json::to_string_pretty(self).expect("detections serialise");
        std::fs::write(path, text + "\n").map_err(|e| CoreError::Io {
            path: path.to_path_buf(),
            source: e,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_and_validation() {
        let f = DetectionsFile::new(vec![ImageDetections {
            id: "000001".into(),
            image: Some("JPEGImages/000001.png".into()),
            eye_width: 640,
            eye_height: 320,
            detections: vec![Detection {
                class: "car".into(),
                score: 0.9,
                left: BBox::new(10.0, 20.0, 50.0, 40.0),
                right: BBox::new(2.0, 20.0, 42.0, 40.0),
                dx: 8.0,
                dy: 0.0,
                dx_net: None,
                dy_net: None,
                distance_m: Some(12.5),
            }],
        }]);
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("d.json");
        f.save(&p).unwrap();
        assert_eq!(DetectionsFile::load(&p).unwrap(), f);

        let bad = std::fs::read_to_string(&p).unwrap().replace("0.9", "1.5");
        std::fs::write(&p, bad).unwrap();
        let e = DetectionsFile::load(&p).unwrap_err().to_string();
        assert!(e.contains("d.json") && e.contains("score"), "{e}");
    }
}
