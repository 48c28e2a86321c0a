//! The stereo patch matcher's pieces, shared by the dx refinement (`refine`) and the label tool's
//! right-box proposer: one grey conversion, of a whole eye ([`Luma`]) or of the pixels a matcher
//! reads ([`RgbLuma`], both read through [`LumaSource`]), zero-mean normalised cross-correlation
//! from running sums ([`Sums`]), and the sub-pixel vertex of a correlation peak
//! ([`parabola_vertex`]).

use image::RgbImage;
use std::ops::Range;

/// One eye as luma (`0.299 R + 0.587 G + 0.114 B`), row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct Luma {
    pub width: usize,
    pub height: usize,
    pub data: Vec<f32>,
}

/// Each channel's 256 weighted levels (`0.299 l`, `0.587 l`, `0.114 l`): a pixel's luma is the sum
/// of its three entries, in that order, the formula's value bit for bit.
fn level_tables() -> &'static [[f32; 256]; 3] {
    static TABLES: std::sync::OnceLock<[[f32; 256]; 3]> = std::sync::OnceLock::new();
    TABLES.get_or_init(|| {
        let table = |k: f32| -> [f32; 256] { std::array::from_fn(|l| k * l as f32) };
        [table(0.299), table(0.587), table(0.114)]
    })
}

#[inline]
fn luma_of(t: &[[f32; 256]; 3], p: &[u8]) -> f32 {
    t[0][p[0] as usize] + t[1][p[1] as usize] + t[2][p[2] as usize]
}

impl Luma {
    pub fn from_rgb(img: &RgbImage) -> Luma {
        let t = level_tables();
        Luma {
            width: img.width() as usize,
            height: img.height() as usize,
            data: img
                .as_raw()
                .chunks_exact(3)
                .map(|p| luma_of(t, p))
                .collect(),
        }
    }
}

/// One eye's luma as a matcher reads it: a pixel or a row at a time, from a converted [`Luma`] or
/// straight from the RGB image ([`RgbLuma`]), the same values bit for bit.
pub trait LumaSource: Sync {
    fn width(&self) -> usize;
    fn height(&self) -> usize;
    /// The luma of pixel `(x, y)` (inside the image).
    fn at(&self, x: usize, y: usize) -> f32;
    /// The columns `cols` of row `y` (inside the image), borrowed, or converted into `buf`.
    fn row<'s>(&'s self, y: usize, cols: Range<usize>, buf: &'s mut Vec<f32>) -> &'s [f32];
}

impl LumaSource for Luma {
    fn width(&self) -> usize {
        self.width
    }
    fn height(&self) -> usize {
        self.height
    }
    #[inline]
    fn at(&self, x: usize, y: usize) -> f32 {
        self.data[y * self.width + x]
    }
    fn row<'s>(&'s self, y: usize, cols: Range<usize>, _: &'s mut Vec<f32>) -> &'s [f32] {
        &self.data[y * self.width + cols.start..y * self.width + cols.end]
    }
}

/// An RGB eye read as luma where it is read: a matcher that samples a few rows and pixels of a
/// box converts only those, not the image.
#[derive(Clone, Copy)]
pub struct RgbLuma<'a> {
    img: &'a RgbImage,
    tables: &'static [[f32; 256]; 3],
}

impl<'a> RgbLuma<'a> {
    pub fn new(img: &'a RgbImage) -> Self {
        RgbLuma {
            img,
            tables: level_tables(),
        }
    }
}

impl LumaSource for RgbLuma<'_> {
    fn width(&self) -> usize {
        self.img.width() as usize
    }
    fn height(&self) -> usize {
        self.img.height() as usize
    }
    #[inline]
    fn at(&self, x: usize, y: usize) -> f32 {
        let i = (y * self.width() + x) * 3;
        luma_of(self.tables, &self.img.as_raw()[i..i + 3])
    }
    fn row<'s>(&'s self, y: usize, cols: Range<usize>, buf: &'s mut Vec<f32>) -> &'s [f32] {
        let at = y * self.width();
        let src = &self.img.as_raw()[(at + cols.start) * 3..(at + cols.end) * 3];
        buf.clear();
        buf.extend(src.chunks_exact(3).map(|p| luma_of(self.tables, p)));
        buf
    }
}

/// Running sums for a zero-mean normalised cross-correlation.
#[derive(Debug, Clone, Copy, Default)]
pub struct Sums {
    pub n: f64,
    pub sa: f64,
    pub sb: f64,
    pub saa: f64,
    pub sbb: f64,
    pub sab: f64,
}

impl Sums {
    pub fn add(&mut self, a: f64, b: f64) {
        self.n += 1.0;
        self.sa += a;
        self.sb += b;
        self.saa += a * a;
        self.sbb += b * b;
        self.sab += a * b;
    }
    pub fn merge(&mut self, o: &Sums) {
        self.n += o.n;
        self.sa += o.sa;
        self.sb += o.sb;
        self.saa += o.saa;
        self.sbb += o.sbb;
        self.sab += o.sab;
    }
    /// `None` where fewer than 4 samples overlap or either side is flat.
    pub fn ncc(&self) -> Option<f64> {
        let n = self.n;
        if n < 4.0 {
            return None;
        }
        let va = self.saa - self.sa * self.sa / n;
        let vb = self.sbb - self.sb * self.sb / n;
        // A flat window (variance under a hundredth of a grey level squared per sample) has no match.
        if va <= 0.01 * n || vb <= 0.01 * n {
            return None;
        }
        Some((self.sab - self.sa * self.sb / n) / (va * vb).sqrt())
    }
}

/// The offset, within half a pixel, of the vertex of the parabola through three scores at
/// consecutive whole-pixel offsets (`left`, `centre`, `right`); 0 where they do not make a peak.
pub fn parabola_vertex(left: f64, centre: f64, right: f64) -> f64 {
    let den = left - 2.0 * centre + right;
    if den < 0.0 {
        (0.5 * (left - right) / den).clamp(-0.5, 0.5)
    } else {
        0.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ncc_of_a_patch_with_itself_is_one_and_with_its_negative_minus_one() {
        let a = [3.0, 9.0, 1.0, 7.0, 4.0, 8.0];
        let (mut same, mut neg, mut flat) = (Sums::default(), Sums::default(), Sums::default());
        for &v in &a {
            same.add(v, 2.0 * v + 5.0);
            neg.add(v, -v);
            flat.add(v, 10.0);
        }
        assert!((same.ncc().unwrap() - 1.0).abs() < 1e-12);
        assert!((neg.ncc().unwrap() + 1.0).abs() < 1e-12);
        assert_eq!(flat.ncc(), None, "a flat side has no match");
        let mut few = Sums::default();
        few.add(1.0, 2.0);
        assert_eq!(few.ncc(), None, "fewer than 4 samples");
        // merging two halves gives the sums of the whole
        let (mut h1, mut h2) = (Sums::default(), Sums::default());
        for (i, &v) in a.iter().enumerate() {
            if i < 3 {
                h1.add(v, 2.0 * v + 5.0)
            } else {
                h2.add(v, 2.0 * v + 5.0)
            }
        }
        h1.merge(&h2);
        assert!((h1.ncc().unwrap() - same.ncc().unwrap()).abs() < 1e-12);
    }

    #[test]
    fn the_vertex_of_a_sampled_parabola_is_found() {
        // scores of -(x - 0.3)^2 at -1, 0, 1
        let f = |x: f64| -(x - 0.3) * (x - 0.3);
        assert!((parabola_vertex(f(-1.0), f(0.0), f(1.0)) - 0.3).abs() < 1e-12);
        assert_eq!(parabola_vertex(1.0, 0.0, 1.0), 0.0, "a valley is no peak");
        assert_eq!(
            parabola_vertex(0.0, 1.0, 1.5),
            0.5,
            "clamped to half a pixel"
        );
    }

    #[test]
    fn luma_weights_the_channels_and_reads_the_same_from_rgb() {
        let img = RgbImage::from_fn(2, 3, |x, y| image::Rgb([100 * x as u8, 50, 10 * y as u8]));
        let l = Luma::from_rgb(&img);
        assert_eq!((l.width, l.height), (2, 3));
        let v = 0.299 * 100.0 + 0.587 * 50.0 + 0.114 * 20.0;
        assert!((l.data[2 * 2 + 1] - v).abs() < 1e-4);
        let direct = RgbLuma::new(&img);
        assert_eq!((direct.width(), direct.height()), (2, 3));
        let mut buf = vec![7.0; 9];
        for y in 0..3 {
            assert_eq!(direct.row(y, 0..2, &mut buf), &l.data[y * 2..y * 2 + 2]);
            assert_eq!(direct.row(y, 1..2, &mut buf), &l.data[y * 2 + 1..y * 2 + 2]);
            let mut none = Vec::new();
            assert_eq!(l.row(y, 0..2, &mut none), &l.data[y * 2..y * 2 + 2]);
            assert_eq!(l.row(y, 1..2, &mut none), &l.data[y * 2 + 1..y * 2 + 2]);
            for x in 0..2 {
                assert_eq!(direct.at(x, y).to_bits(), l.at(x, y).to_bits());
            }
        }
    }

    #[test]
    fn the_level_tables_give_the_formulas_value_bit_for_bit() {
        // every level of each channel, and mixed pixels
        let img = RgbImage::from_fn(256, 4, |x, y| {
            let l = x as u8;
            match y {
                0 => image::Rgb([l, 0, 0]),
                1 => image::Rgb([0, l, 0]),
                2 => image::Rgb([0, 0, l]),
                _ => image::Rgb([l, l.wrapping_mul(7), l.wrapping_mul(31)]),
            }
        });
        let l = Luma::from_rgb(&img);
        for (p, v) in img.pixels().zip(&l.data) {
            let want = 0.299 * p[0] as f32 + 0.587 * p[1] as f32 + 0.114 * p[2] as f32;
            assert_eq!(v.to_bits(), want.to_bits(), "{p:?}");
        }
    }
}
