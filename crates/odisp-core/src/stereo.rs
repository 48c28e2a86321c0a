//! Stacked stereo images: the left eye on top, the right eye below, one image of `W x 2H`.
//!
//! Also: splitting side-by-side frames (left half, right half), pairing two separate files, and
//! resizing a pair to a network's per-eye size while reporting the [`Scale`] needed to map boxes and
//! disparities back to the original resolution.

use crate::error::{CoreError, Result};
use crate::geometry::BBox;
use image::{imageops, RgbImage};
use std::path::Path;
use std::sync::atomic::{AtomicU64, Ordering};

/// A left/right pair of images of identical size.
#[derive(Debug, Clone, PartialEq)]
pub struct StereoPair {
    pub left: RgbImage,
    pub right: RgbImage,
}

/// Scale factors from an original per-eye resolution to a resized one: `x_new = x_orig * sx`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Scale {
    pub sx: f32,
    pub sy: f32,
}

impl Default for Scale {
    fn default() -> Self {
        Scale { sx: 1.0, sy: 1.0 }
    }
}

impl Scale {
    /// The scale from `(w, h)` to `(new_w, new_h)`.
    pub fn between(w: u32, h: u32, new_w: u32, new_h: u32) -> Scale {
        Scale {
            sx: new_w as f32 / w as f32,
            sy: new_h as f32 / h as f32,
        }
    }
    /// A box in original coordinates mapped to the resized image.
    pub fn box_forward(&self, b: &BBox) -> BBox {
        b.scale(self.sx, self.sy)
    }
    /// A box measured in the resized image mapped back to the original.
    pub fn box_back(&self, b: &BBox) -> BBox {
        b.scale(1.0 / self.sx, 1.0 / self.sy)
    }
    /// A horizontal disparity measured in the resized image, in original pixels (`dx / sx`).
    pub fn dx_back(&self, dx: f32) -> f32 {
        dx / self.sx
    }
    /// A vertical disparity measured in the resized image, in original pixels (`dy / sy`).
    pub fn dy_back(&self, dy: f32) -> f32 {
        dy / self.sy
    }
    pub fn dx_forward(&self, dx: f32) -> f32 {
        dx * self.sx
    }
    pub fn dy_forward(&self, dy: f32) -> f32 {
        dy * self.sy
    }
}

impl StereoPair {
    /// A pair from two eyes; refuses eyes of different sizes.
    pub fn new(left: RgbImage, right: RgbImage) -> Result<Self> {
        if left.dimensions() != right.dimensions() {
            return Err(CoreError::EyeSizeMismatch {
                lw: left.width(),
                lh: left.height(),
                rw: right.width(),
                rh: right.height(),
            });
        }
        Ok(StereoPair { left, right })
    }

    /// Per-eye width.
    pub fn width(&self) -> u32 {
        self.left.width()
    }
    /// Per-eye height.
    pub fn height(&self) -> u32 {
        self.left.height()
    }

    /// Split a stacked image (left on top). `what` names the source in errors.
    pub fn from_stacked(img: &RgbImage, what: &str) -> Result<Self> {
        let (w, h2) = img.dimensions();
        if h2 % 2 != 0 {
            return Err(CoreError::OddStackHeight {
                what: what.to_string(),
                height: h2,
            });
        }
        if w == 0 || h2 == 0 {
            return Err(CoreError::Invalid(format!("{what}: image is empty")));
        }
        let h = h2 / 2;
        let left = imageops::crop_imm(img, 0, 0, w, h).to_image();
        let right = imageops::crop_imm(img, 0, h, w, h).to_image();
        Ok(StereoPair { left, right })
    }

    /// Split a side-by-side frame (left half, right half).
    pub fn from_sbs(img: &RgbImage, what: &str) -> Result<Self> {
        let (w2, h) = img.dimensions();
        if w2 % 2 != 0 {
            return Err(CoreError::OddSbsWidth {
                what: what.to_string(),
                width: w2,
            });
        }
        if w2 == 0 || h == 0 {
            return Err(CoreError::Invalid(format!("{what}: image is empty")));
        }
        let w = w2 / 2;
        let left = imageops::crop_imm(img, 0, 0, w, h).to_image();
        let right = imageops::crop_imm(img, w, 0, w, h).to_image();
        Ok(StereoPair { left, right })
    }

    /// The stacked image: left on top, right below.
    pub fn stacked(&self) -> RgbImage {
        let (w, h) = self.left.dimensions();
        let mut out = RgbImage::new(w, 2 * h);
        imageops::replace(&mut out, &self.left, 0, 0);
        imageops::replace(&mut out, &self.right, 0, h as i64);
        out
    }

    /// Load a stacked image file.
    pub fn load_stacked(path: &Path) -> Result<Self> {
        let img = load_rgb(path)?;
        Self::from_stacked(&img, &path.display().to_string())
    }

    /// Load a side-by-side frame file.
    pub fn load_sbs(path: &Path) -> Result<Self> {
        let img = load_rgb(path)?;
        Self::from_sbs(&img, &path.display().to_string())
    }

    /// Load two separate eye files.
    pub fn load_pair(left: &Path, right: &Path) -> Result<Self> {
        let l = load_rgb(left)?;
        let r = load_rgb(right)?;
        Self::new(l, r).map_err(|e| {
            CoreError::Invalid(format!("{} and {}: {e}", left.display(), right.display()))
        })
    }

    /// Resize both eyes to `eye_w x eye_h` (bilinear, see [`resize_rgb`]; the two eyes on two
    /// threads), returning the scale from the original size.
    pub fn resize(&self, eye_w: u32, eye_h: u32) -> (StereoPair, Scale) {
        let scale = Scale::between(self.width(), self.height(), eye_w, eye_h);
        if (eye_w, eye_h) == self.left.dimensions() {
            return (self.clone(), scale);
        }
        let (left, right) = rayon::join(
            || resize_rgb(&self.left, eye_w, eye_h),
            || resize_rgb(&self.right, eye_w, eye_h),
        );
        (StereoPair { left, right }, scale)
    }
}

/// `img` resized to `w x h` with the triangle (bilinear) filter, widened by the reduction factor
/// when shrinking, as `image::imageops::resize(.., FilterType::Triangle)` does; computed by
/// `fast_image_resize`'s SIMD convolution in fixed point (within 1 grey level of `imageops`, whose
/// generic code is about seven times slower).
pub fn resize_rgb(img: &RgbImage, w: u32, h: u32) -> RgbImage {
    use fast_image_resize as fr;
    if w == 0 || h == 0 || img.width() == 0 || img.height() == 0 {
        return RgbImage::new(w, h);
    }
    let src =
        fr::images::ImageRef::new(img.width(), img.height(), img.as_raw(), fr::PixelType::U8x3)
            .expect("an RgbImage's buffer holds width x height RGB pixels");
    let mut dst = fr::images::Image::new(w, h, fr::PixelType::U8x3);
    let filter = fr::ResizeAlg::Convolution(fr::FilterType::Bilinear);
    fr::Resizer::new()
        .resize(&src, &mut dst, &fr::ResizeOptions::new().resize_alg(filter))
        .expect("both images are RGB and non-empty");
    RgbImage::from_raw(w, h, dst.into_vec()).expect("the resized buffer holds w x h RGB pixels")
}

/// Extensions of the image files odisp reads (lower case; matched case-insensitively).
pub const IMAGE_EXTENSIONS: [&str; 4] = ["png", "jpg", "jpeg", "bmp"];

/// Whether `p` names an image file odisp reads, by its extension.
pub fn is_image_file(p: &Path) -> bool {
    p.extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| IMAGE_EXTENSIONS.contains(&e.to_ascii_lowercase().as_str()))
}

/// The default of [`max_pixels`]: 100 megapixels (a 10000 x 10000 image, 300 MB as RGB).
pub const DEFAULT_MAX_PIXELS: u64 = 100_000_000;

static MAX_PIXELS: AtomicU64 = AtomicU64::new(DEFAULT_MAX_PIXELS);

/// The most pixels an image may have to be decoded or made (`odisp --max-megapixels`).
pub fn max_pixels() -> u64 {
    MAX_PIXELS.load(Ordering::Relaxed)
}

/// Set [`max_pixels`] for this process.
pub fn set_max_pixels(n: u64) {
    MAX_PIXELS.store(n, Ordering::Relaxed);
}

/// Refuse a `w x h` image beyond [`max_pixels`]; `what` names it (a file, a flag).
pub fn check_pixels(w: u64, h: u64, what: &str) -> Result<()> {
    let n = w.saturating_mul(h);
    if n > max_pixels() {
        return Err(CoreError::Invalid(format!(
            "{what}: {w}x{h} is {:.1} megapixels, more than the limit of {:.0} (`odisp --max-megapixels N` raises it)",
            n as f64 / 1e6,
            max_pixels() as f64 / 1e6
        )));
    }
    Ok(())
}

fn image_reader(path: &Path) -> Result<image::ImageReader<std::io::BufReader<std::fs::File>>> {
    let io = |e| CoreError::Io {
        path: path.to_path_buf(),
        source: e,
    };
    image::ImageReader::open(path)
        .map_err(io)?
        .with_guessed_format()
        .map_err(io)
}

/// Decode any supported image file (png, jpg, bmp) into RGB8; grey images are expanded to RGB.
/// Images beyond [`max_pixels`] are refused from their header, before any pixel is decoded.
pub fn load_rgb(path: &Path) -> Result<RgbImage> {
    use image::ImageDecoder;
    let decode_error = |e: image::ImageError| CoreError::Decode {
        path: path.to_path_buf(),
        message: e.to_string(),
    };
    let mut reader = image_reader(path)?;
    // the header first, under no limit, so that the refusal below is the one that names the flag
    reader.no_limits();
    let mut decoder = reader.into_decoder().map_err(decode_error)?;
    let (w, h) = decoder.dimensions();
    check_pixels(w as u64, h as u64, &path.display().to_string())?;
    // the decoder's own allocation limit follows the pixel limit (RGBA16 at most, plus slack)
    let mut limits = image::Limits::default();
    limits.max_alloc = Some(max_pixels().saturating_mul(8).saturating_add(64 << 20));
    decoder.set_limits(limits).map_err(decode_error)?;
    let img = image::DynamicImage::from_decoder(decoder).map_err(decode_error)?;
    Ok(img.to_rgb8())
}

/// Save an RGB image; the format follows the extension (png or jpg).
pub fn save_rgb(img: &RgbImage, path: &Path) -> Result<()> {
    img.save(path).map_err(|e| CoreError::Encode {
        path: path.to_path_buf(),
        message: e.to_string(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use image::Rgb;

    fn eye(w: u32, h: u32, v: u8) -> RgbImage {
        RgbImage::from_fn(w, h, |x, y| Rgb([v, x as u8, y as u8]))
    }

    #[test]
    fn stack_unstack_round_trip() {
        let p = StereoPair::new(eye(8, 5, 10), eye(8, 5, 200)).unwrap();
        let s = p.stacked();
        assert_eq!(s.dimensions(), (8, 10));
        assert_eq!(s.get_pixel(3, 2), &Rgb([10, 3, 2]));
        assert_eq!(s.get_pixel(3, 7), &Rgb([200, 3, 2]));
        let back = StereoPair::from_stacked(&s, "t").unwrap();
        assert_eq!(back, p);
    }

    #[test]
    fn sbs_split() {
        let mut f = RgbImage::new(8, 3);
        for (x, _, p) in f.enumerate_pixels_mut() {
            *p = Rgb([if x < 4 { 1 } else { 2 }, 0, 0]);
        }
        let p = StereoPair::from_sbs(&f, "t").unwrap();
        assert_eq!(p.left.dimensions(), (4, 3));
        assert!(p.left.pixels().all(|q| q[0] == 1));
        assert!(p.right.pixels().all(|q| q[0] == 2));
    }

    #[test]
    fn refuses_odd_height_and_mismatched_eyes() {
        let e = StereoPair::from_stacked(&eye(8, 7, 0), "x.png").unwrap_err();
        let msg = e.to_string();
        assert!(msg.contains("x.png") && msg.contains("odd"), "{msg}");
        let e = StereoPair::new(eye(8, 5, 0), eye(8, 6, 0)).unwrap_err();
        assert!(e.to_string().contains("8x5"));
        assert!(StereoPair::from_sbs(&eye(7, 4, 0), "y").is_err());
    }

    /// A textured eye: gradients, a checkerboard and sharp-edged blocks, so that a wrong filter
    /// width, phase or rounding shows.
    fn textured(w: u32, h: u32) -> RgbImage {
        RgbImage::from_fn(w, h, |x, y| {
            let check = if (x / 7 + y / 5) % 2 == 0 { 200u32 } else { 30 };
            let block = if (x / 40 + y / 23) % 3 == 0 { 90 } else { 0 };
            image::Rgb([
                ((x * 255) / w.max(1)) as u8,
                ((check + block) % 256) as u8,
                ((x * 3 + y * 11) % 256) as u8,
            ])
        })
    }

    #[test]
    fn resize_matches_the_image_crates_triangle_filter() {
        // down by non-integer factors (a camera's frames into a preset), up (the zoomed pass at
        // od640), and one axis each way
        for ((w, h), (nw, nh)) in [
            ((640, 480), (320, 160)),
            ((1280, 720), (640, 320)),
            ((1242, 375), (320, 160)),
            ((640, 320), (1280, 640)),
            ((333, 200), (640, 101)),
        ] {
            let img = textured(w, h);
            let ours = resize_rgb(&img, nw, nh);
            let reference = imageops::resize(&img, nw, nh, imageops::FilterType::Triangle);
            assert_eq!(ours.dimensions(), (nw, nh));
            let diffs: Vec<i32> = ours
                .as_raw()
                .iter()
                .zip(reference.as_raw())
                .map(|(&a, &b)| (a as i32 - b as i32).abs())
                .collect();
            let max = diffs.iter().copied().max().unwrap();
            let mean = diffs.iter().sum::<i32>() as f64 / diffs.len() as f64;
            assert!(
                max <= 1,
                "{w}x{h} -> {nw}x{nh}: max difference {max} levels"
            );
            assert!(mean < 0.5, "{w}x{h} -> {nw}x{nh}: mean difference {mean}");
        }
        assert_eq!(resize_rgb(&textured(8, 8), 0, 4).dimensions(), (0, 4));
    }

    #[test]
    fn resize_reports_scale_and_maps_disparity_back() {
        let p = StereoPair::new(eye(1242, 375, 0), eye(1242, 375, 0)).unwrap();
        let (r, s) = p.resize(640, 320);
        assert_eq!(r.left.dimensions(), (640, 320));
        assert!((s.sx - 640.0 / 1242.0).abs() < 1e-6);
        // a 33 px disparity at full size is 17.0 px at network size and back again
        let dn = s.dx_forward(33.0);
        assert!((dn - 33.0 * 640.0 / 1242.0).abs() < 1e-4);
        assert!((s.dx_back(dn) - 33.0).abs() < 1e-4);
        let b = BBox::new(100.0, 50.0, 300.0, 150.0);
        let back = s.box_back(&s.box_forward(&b));
        assert!((back.x1 - 300.0).abs() < 1e-3 && (back.y1 - 150.0).abs() < 1e-3);
    }
}
