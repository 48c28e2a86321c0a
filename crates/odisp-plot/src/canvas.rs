//! A chart canvas: plotters' bitmap backend over an RGB buffer, saved as PNG with the image crate,
//! text in odisp-core's bundled font.

use std::path::Path;
use std::sync::Once;

use image::RgbImage;
use plotters::prelude::*;

use crate::{PlotError, Result};

/// The font family name charts use.
pub const FONT: &str = "odisp-sans";

/// Colours of the classes, in class order.
pub const PALETTE: [RGBColor; 8] = [
    RGBColor(220, 50, 50),
    RGBColor(40, 160, 40),
    RGBColor(50, 100, 230),
    RGBColor(230, 160, 0),
    RGBColor(200, 50, 200),
    RGBColor(0, 170, 170),
    RGBColor(240, 110, 0),
    RGBColor(130, 80, 230),
];

fn register_font() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        // the bundled font parses (odisp-core's drawing tests use it)
        let _ = plotters::style::register_font(FONT, FontStyle::Normal, odisp_core::draw::FONT);
    });
}

pub(crate) fn draw_error(what: &str, e: impl std::fmt::Display) -> PlotError {
    PlotError::Draw {
        what: what.to_string(),
        msg: e.to_string(),
    }
}

/// Draw a `w` x `h` chart with `f` on a white background and save it as a PNG at `path`.
pub fn render<F>(path: &Path, (w, h): (u32, u32), what: &str, f: F) -> Result<()>
where
    F: FnOnce(&DrawingArea<BitMapBackend<'_>, plotters::coord::Shift>) -> Result<()>,
{
    register_font();
    let mut buf = vec![255u8; (w * h * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| draw_error(what, e))?;
        f(&root)?;
        root.present().map_err(|e| draw_error(what, e))?;
    }
    save(
        path,
        RgbImage::from_raw(w, h, buf).expect("buffer of w*h*3"),
    )
}

/// Save a picture as PNG (or the format its extension names).
pub fn save(path: &Path, img: RgbImage) -> Result<()> {
    img.save(path).map_err(|e| PlotError::Write {
        path: path.display().to_string(),
        msg: e.to_string(),
    })
}

/// The chart's text style at `size` px.
pub fn font(size: u32) -> TextStyle<'static> {
    (FONT, size).into_font().color(&BLACK)
}
