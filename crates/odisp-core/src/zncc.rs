//! The stereo patch matcher's pieces, shared by the dx refinement (`refine`) and the label tool's
//! right-box proposer: one grey conversion ([`Luma`]), zero-mean normalised cross-correlation
//! from running sums ([`Sums`]), and the sub-pixel vertex of a correlation peak
//! ([`parabola_vertex`]).

use image::RgbImage;

/// One eye as luma (`0.299 R + 0.587 G + 0.114 B`), row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct Luma {
    pub width: usize,
    pub height: usize,
    pub data: Vec<f32>,
}

impl Luma {
    pub fn from_rgb(img: &RgbImage) -> Luma {
        Luma::from_rgb_rows(img, 0..img.height() as usize)
    }

    /// The luma of `rows` only (clamped to the image), the other rows left 0: the refinement reads
    /// only the rows of the boxes it matches. Each channel's 256 weighted levels come from a
    /// table (the same products, summed in the same order: the formula's value bit for bit), and
    /// only the rows outside `rows` are zero-filled.
    pub fn from_rgb_rows(img: &RgbImage, rows: std::ops::Range<usize>) -> Luma {
        let (width, height) = (img.width() as usize, img.height() as usize);
        let (y0, y1) = (
            rows.start.min(height),
            rows.end.min(height).max(rows.start.min(height)),
        );
        let table = |k: f32| -> [f32; 256] { std::array::from_fn(|l| k * l as f32) };
        let (tr, tg, tb) = (table(0.299), table(0.587), table(0.114));
        let mut data = Vec::with_capacity(width * height);
        data.resize(y0 * width, 0f32);
        let src = &img.as_raw()[y0 * width * 3..y1 * width * 3];
        data.extend(
            src.chunks_exact(3)
                .map(|p| tr[p[0] as usize] + tg[p[1] as usize] + tb[p[2] as usize]),
        );
        data.resize(width * height, 0f32);
        Luma {
            width,
            height,
            data,
        }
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
    fn luma_weights_the_channels_and_converts_only_the_rows_asked() {
        let img = RgbImage::from_fn(2, 3, |x, y| image::Rgb([100 * x as u8, 50, 10 * y as u8]));
        let l = Luma::from_rgb(&img);
        assert_eq!((l.width, l.height), (2, 3));
        let v = 0.299 * 100.0 + 0.587 * 50.0 + 0.114 * 20.0;
        assert!((l.data[2 * 2 + 1] - v).abs() < 1e-4);
        let part = Luma::from_rgb_rows(&img, 1..2);
        assert_eq!(part.data.len(), 6);
        assert_eq!(part.data[0], 0.0);
        assert_eq!(part.data[2], l.data[2]);
        assert_eq!(part.data[4], 0.0);
        // an empty or reversed range converts nothing
        assert!(Luma::from_rgb_rows(&img, 2..1)
            .data
            .iter()
            .all(|&v| v == 0.0));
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
