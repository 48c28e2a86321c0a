//! Dense disparity maps in the KITTI encoding: a 16-bit grey PNG, `disparity = value / 256`,
//! `0` = unknown. odisp stores the left eye's disparity at the per-eye size of the stacked image.

use crate::error::{CoreError, Result};
use crate::geometry::BBox;
use image::{ImageBuffer, Luma};
use std::path::Path;

/// A dense disparity map; `0.0` marks pixels without ground truth.
#[derive(Debug, Clone, PartialEq)]
pub struct DispMap {
    pub width: u32,
    pub height: u32,
    /// Row-major disparities in pixels.
    pub data: Vec<f32>,
}

impl DispMap {
    pub fn new(width: u32, height: u32) -> Self {
        DispMap {
            width,
            height,
            data: vec![0.0; (width * height) as usize],
        }
    }

    pub fn get(&self, x: u32, y: u32) -> f32 {
        self.data[(y * self.width + x) as usize]
    }

    pub fn set(&mut self, x: u32, y: u32, d: f32) {
        self.data[(y * self.width + x) as usize] = d;
    }

    /// Read a KITTI-encoded 16-bit PNG.
    pub fn load(path: &Path) -> Result<Self> {
        let img = image::ImageReader::open(path)
            .map_err(|e| CoreError::Io {
                path: path.to_path_buf(),
                source: e,
            })?
            .with_guessed_format()
            .map_err(|e| CoreError::Io {
                path: path.to_path_buf(),
                source: e,
            })?
            .decode()
            .map_err(|e| CoreError::Decode {
                path: path.to_path_buf(),
                message: e.to_string(),
            })?;
        let g =
            match img {
                image::DynamicImage::ImageLuma16(g) => g,
                other => return Err(CoreError::DispMapFormat {
                    path: path.to_path_buf(),
                    found: format!("{:?}", other.color()),
                    expected:
                        "a 16-bit grey PNG (KITTI encoding: disparity = value / 256, 0 = unknown)"
                            .into(),
                }),
            };
        let (w, h) = g.dimensions();
        let data = g.into_raw().into_iter().map(|v| v as f32 / 256.0).collect();
        Ok(DispMap {
            width: w,
            height: h,
            data,
        })
    }

    /// Encode to KITTI's 16-bit form (values rounded to 1/256 px, clamped to 255.99 px).
    pub fn to_u16_image(&self) -> ImageBuffer<Luma<u16>, Vec<u16>> {
        let raw: Vec<u16> = self
            .data
            .iter()
            .map(|&d| {
                if d.is_finite() && d > 0.0 {
                    (d * 256.0).round().clamp(1.0, 65535.0) as u16
                } else {
                    0
                }
            })
            .collect();
        ImageBuffer::from_raw(self.width, self.height, raw).expect("buffer size matches")
    }

    pub fn save(&self, path: &Path) -> Result<()> {
        self.to_u16_image()
            .save(path)
            .map_err(|e| CoreError::Encode {
                path: path.to_path_buf(),
                message: e.to_string(),
            })
    }

    /// The valid (non-zero) disparities of the pixels whose centres lie inside `b`.
    pub fn values_in(&self, b: &BBox) -> Vec<f32> {
        let mut out = Vec::new();
        // pixel (x, y) is inside when its centre x + 0.5 lies in [x0, x1)
        let x_start = (b.x0 - 0.5).ceil().max(0.0) as u32;
        let y_start = (b.y0 - 0.5).ceil().max(0.0) as u32;
        let x_end = ((b.x1 - 0.5).ceil().max(0.0) as u32).min(self.width);
        let y_end = ((b.y1 - 0.5).ceil().max(0.0) as u32).min(self.height);
        for y in y_start..y_end {
            for x in x_start..x_end {
                let d = self.get(x, y);
                if d > 0.0 {
                    out.push(d);
                }
            }
        }
        out
    }

    /// The `p`-th percentile (0..=100) of the valid disparities inside `b`, or `None` if none is valid.
    pub fn box_percentile(&self, b: &BBox, p: f64) -> Option<f32> {
        let mut v = self.values_in(b);
        percentile(&mut v, p)
    }

    /// Smallest and largest valid disparity.
    pub fn range(&self) -> Option<(f32, f32)> {
        let mut it = self.data.iter().copied().filter(|d| *d > 0.0);
        let first = it.next()?;
        Some(it.fold((first, first), |(a, b), d| (a.min(d), b.max(d))))
    }
}

/// The `p`-th percentile (0..=100) with linear interpolation between closest ranks, the
/// definition NumPy's `percentile` uses by default. Sorts `values` in place.
pub fn percentile(values: &mut [f32], p: f64) -> Option<f32> {
    if values.is_empty() {
        return None;
    }
    values.sort_by(|a, b| a.total_cmp(b));
    let rank = (p.clamp(0.0, 100.0) / 100.0) * (values.len() - 1) as f64;
    let lo = rank.floor() as usize;
    let hi = rank.ceil() as usize;
    let frac = rank - lo as f64;
    Some((values[lo] as f64 + (values[hi] as f64 - values[lo] as f64) * frac) as f32)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentile_matches_numpy_linear() {
        // numpy.percentile([1,2,3,4], 95) == 3.85 ; [10] -> 10 ; p=0 -> min
        assert!((percentile(&mut [4.0, 1.0, 3.0, 2.0], 95.0).unwrap() - 3.85).abs() < 1e-6);
        assert_eq!(percentile(&mut [10.0], 97.0), Some(10.0));
        assert_eq!(percentile(&mut [5.0, 1.0], 0.0), Some(1.0));
        assert_eq!(percentile(&mut [], 50.0), None);
    }

    #[test]
    fn save_load_round_trip_and_box_values() {
        let mut m = DispMap::new(6, 4);
        m.set(1, 1, 12.25);
        m.set(2, 1, 30.5);
        m.set(5, 3, 0.0039); // rounds to 1/256
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("d.png");
        m.save(&p).unwrap();
        let back = DispMap::load(&p).unwrap();
        assert_eq!(back.get(1, 1), 12.25);
        assert_eq!(back.get(2, 1), 30.5);
        assert_eq!(back.get(5, 3), 1.0 / 256.0);
        assert_eq!(back.get(0, 0), 0.0);
        let v = back.values_in(&BBox::new(1.0, 1.0, 3.0, 2.0));
        assert_eq!(v, vec![12.25, 30.5]);
        assert_eq!(back.range(), Some((1.0 / 256.0, 30.5)));
    }

    #[test]
    fn rejects_8bit_png() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("g.png");
        image::GrayImage::new(4, 4).save(&p).unwrap();
        let e = DispMap::load(&p).unwrap_err().to_string();
        assert!(e.contains("g.png") && e.contains("16-bit"), "{e}");
    }
}
