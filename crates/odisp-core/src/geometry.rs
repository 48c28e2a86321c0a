//! Boxes in odisp's internal convention: continuous, 0-based pixel coordinates `[x0, y0, x1, y1]`.
//!
//! Pixel `i` covers the interval `[i, i + 1)`, so a box that covers pixels 10..=19 is `x0 = 10, x1 = 20`
//! and its width is `x1 - x0 = 10`. Pascal VOC files use 1-based inclusive indices; the conversion
//! lives in `odisp-data::voc` (`x0 = xmin - 1`, `x1 = xmax`). See `docs/FORMAT.md`.

use serde::{Deserialize, Serialize};

/// An axis-aligned box `[x0, y0, x1, y1]` in continuous 0-based pixel coordinates.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(from = "[f32; 4]", into = "[f32; 4]")]
pub struct BBox {
    pub x0: f32,
    pub y0: f32,
    pub x1: f32,
    pub y1: f32,
}

impl From<[f32; 4]> for BBox {
    fn from(a: [f32; 4]) -> Self {
        BBox::new(a[0], a[1], a[2], a[3])
    }
}

impl From<BBox> for [f32; 4] {
    fn from(b: BBox) -> Self {
        [b.x0, b.y0, b.x1, b.y1]
    }
}

impl BBox {
    pub const fn new(x0: f32, y0: f32, x1: f32, y1: f32) -> Self {
        BBox { x0, y0, x1, y1 }
    }

    /// A box from its centre and size.
    pub fn from_center(cx: f32, cy: f32, w: f32, h: f32) -> Self {
        BBox::new(cx - w / 2.0, cy - h / 2.0, cx + w / 2.0, cy + h / 2.0)
    }

    pub fn width(&self) -> f32 {
        self.x1 - self.x0
    }
    pub fn height(&self) -> f32 {
        self.y1 - self.y0
    }
    pub fn cx(&self) -> f32 {
        (self.x0 + self.x1) / 2.0
    }
    pub fn cy(&self) -> f32 {
        (self.y0 + self.y1) / 2.0
    }
    /// Area; zero for degenerate boxes.
    pub fn area(&self) -> f32 {
        self.width().max(0.0) * self.height().max(0.0)
    }

    /// True when all coordinates are finite and `x0 < x1`, `y0 < y1`.
    pub fn is_valid(&self) -> bool {
        [self.x0, self.y0, self.x1, self.y1]
            .iter()
            .all(|v| v.is_finite())
            && self.x0 < self.x1
            && self.y0 < self.y1
    }

    /// True when the box lies inside `[0, w] x [0, h]` (with `tol` pixels of slack).
    pub fn is_inside(&self, w: f32, h: f32, tol: f32) -> bool {
        self.x0 >= -tol && self.y0 >= -tol && self.x1 <= w + tol && self.y1 <= h + tol
    }

    pub fn intersection(&self, o: &BBox) -> f32 {
        let w = (self.x1.min(o.x1) - self.x0.max(o.x0)).max(0.0);
        let h = (self.y1.min(o.y1) - self.y0.max(o.y0)).max(0.0);
        w * h
    }

    /// Intersection over union; 0 when both boxes are empty.
    pub fn iou(&self, o: &BBox) -> f32 {
        let inter = self.intersection(o);
        let union = self.area() + o.area() - inter;
        if union <= 0.0 {
            0.0
        } else {
            inter / union
        }
    }

    pub fn translate(&self, dx: f32, dy: f32) -> BBox {
        BBox::new(self.x0 + dx, self.y0 + dy, self.x1 + dx, self.y1 + dy)
    }

    /// Scale x coordinates by `sx` and y coordinates by `sy` (for resizing an image).
    pub fn scale(&self, sx: f32, sy: f32) -> BBox {
        BBox::new(self.x0 * sx, self.y0 * sy, self.x1 * sx, self.y1 * sy)
    }

    /// Clip to `[0, w] x [0, h]`. The result may be degenerate.
    pub fn clip(&self, w: f32, h: f32) -> BBox {
        BBox::new(
            self.x0.clamp(0.0, w),
            self.y0.clamp(0.0, h),
            self.x1.clamp(0.0, w),
            self.y1.clamp(0.0, h),
        )
    }

    /// Mirror horizontally inside an image of width `w`.
    pub fn flip_x(&self, w: f32) -> BBox {
        BBox::new(w - self.x1, self.y0, w - self.x0, self.y1)
    }

    /// The pixel rows/columns the box covers, clamped to the image: `(x0, y0, x1, y1)` with exclusive ends.
    pub fn pixel_range(&self, w: u32, h: u32) -> (u32, u32, u32, u32) {
        let c = |v: f32, m: u32| (v.max(0.0) as u32).min(m);
        let x0 = c(self.x0.floor(), w);
        let y0 = c(self.y0.floor(), h);
        let x1 = c(self.x1.ceil(), w);
        let y1 = c(self.y1.ceil(), h);
        (x0, y0, x1, y1)
    }
}

impl std::fmt::Display for BBox {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "[{:.2}, {:.2}, {:.2}, {:.2}]",
            self.x0, self.y0, self.x1, self.y1
        )
    }
}

/// Parse `WIDTHxHEIGHT` (e.g. `640x320`).
pub fn parse_size(text: &str) -> crate::Result<(u32, u32)> {
    let bad = || crate::CoreError::BadSize {
        text: text.to_string(),
    };
    let (w, h) = text.trim().split_once(['x', 'X']).ok_or_else(bad)?;
    let w: u32 = w.trim().parse().map_err(|_| bad())?;
    let h: u32 = h.trim().parse().map_err(|_| bad())?;
    if w == 0 || h == 0 {
        return Err(bad());
    }
    Ok((w, h))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn iou_of_hand_worked_boxes() {
        let a = BBox::new(0.0, 0.0, 10.0, 10.0);
        let b = BBox::new(5.0, 0.0, 15.0, 10.0);
        // intersection 50, union 150
        assert!((a.iou(&b) - 1.0 / 3.0).abs() < 1e-6);
        assert_eq!(a.iou(&BBox::new(20.0, 20.0, 30.0, 30.0)), 0.0);
        assert_eq!(a.iou(&a), 1.0);
    }

    #[test]
    fn validity_and_clip() {
        assert!(BBox::new(0.0, 0.0, 1.0, 1.0).is_valid());
        assert!(!BBox::new(1.0, 0.0, 1.0, 1.0).is_valid());
        assert!(!BBox::new(0.0, 0.0, f32::NAN, 1.0).is_valid());
        let c = BBox::new(-5.0, 2.0, 50.0, 8.0).clip(40.0, 10.0);
        assert_eq!(c, BBox::new(0.0, 2.0, 40.0, 8.0));
        assert_eq!(
            BBox::new(2.0, 0.0, 5.0, 1.0).flip_x(10.0),
            BBox::new(5.0, 0.0, 8.0, 1.0)
        );
    }

    #[test]
    fn size_parsing() {
        assert_eq!(parse_size("640x320").unwrap(), (640, 320));
        assert_eq!(parse_size("320X160").unwrap(), (320, 160));
        assert!(parse_size("640").is_err());
        assert!(parse_size("0x3").is_err());
        assert!(parse_size("axb").is_err());
    }

    #[test]
    fn serde_as_array() {
        let b = BBox::new(1.0, 2.0, 3.5, 4.0);
        let s = serde_json::to_string(&b).unwrap();
        assert_eq!(s, "[1.0,2.0,3.5,4.0]");
        let back: BBox = serde_json::from_str(&s).unwrap();
        assert_eq!(back, b);
    }
}
