//! The |dx error| of the objects found: quarter-pixel bins up to [`OUTLIER_PX`], everything
//! beyond in one last bin, so one far miss does not stretch the axis.

use std::path::Path;

use plotters::prelude::*;

use crate::canvas::{draw_error, font, render};
use crate::Result;

/// Bin width in pixels.
pub const BIN_PX: f64 = 0.25;
/// Errors from here on share the last bin.
pub const OUTLIER_PX: f64 = 5.0;

/// Counts per bin: `OUTLIER_PX / BIN_PX` bins of `BIN_PX`, then one for `>= OUTLIER_PX`.
pub fn bins(errors: &[f64]) -> Vec<usize> {
    let n = (OUTLIER_PX / BIN_PX).round() as usize;
    let mut out = vec![0usize; n + 1];
    for &e in errors {
        let k = if e >= OUTLIER_PX || !e.is_finite() {
            n
        } else {
            ((e.max(0.0) / BIN_PX) as usize).min(n - 1)
        };
        out[k] += 1;
    }
    out
}

pub fn draw(path: &Path, errors: &[f64]) -> Result<()> {
    let what = "the dx error histogram";
    let counts = bins(errors);
    let n = counts.len();
    let top = counts.iter().copied().max().unwrap_or(0).max(1);
    let mean = if errors.is_empty() {
        f64::NAN
    } else {
        errors.iter().sum::<f64>() / errors.len() as f64
    };
    let caption = format!(
        "|dx error| of {} objects found (mean {:.2} px)",
        errors.len(),
        mean
    );
    render(path, (640, 420), what, |root| {
        let mut chart = ChartBuilder::on(root)
            .caption(caption, font(18))
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(50)
            .build_cartesian_2d(0f64..(n as f64 * BIN_PX), 0usize..top + top / 10 + 1)
            .map_err(|e| draw_error(what, e))?;
        chart
            .configure_mesh()
            .disable_x_mesh()
            .x_desc(format!(
                "|dx error| (px; the last bar: {OUTLIER_PX} px and more)"
            ))
            .y_desc("objects")
            .x_label_formatter(&|v| format!("{v:.1}"))
            .x_labels(11)
            .light_line_style(RGBColor(238, 238, 238))
            .label_style(font(13))
            .axis_desc_style(font(15))
            .draw()
            .map_err(|e| draw_error(what, e))?;
        chart
            .draw_series(counts.iter().enumerate().map(|(k, &c)| {
                let x0 = k as f64 * BIN_PX;
                let colour = if k + 1 == n { RED } else { BLUE };
                Rectangle::new([(x0, 0), (x0 + BIN_PX * 0.9, c)], colour.mix(0.7).filled())
            }))
            .map_err(|e| draw_error(what, e))?;
        Ok(())
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quarter_pixel_bins_and_one_outlier_bin() {
        let b = bins(&[0.0, 0.1, 0.25, 0.99, 4.99, 5.0, 34.0, f64::NAN]);
        assert_eq!(b.len(), 21);
        assert_eq!((b[0], b[1], b[3], b[19], b[20]), (2, 1, 1, 1, 3));
        assert_eq!(b.iter().sum::<usize>(), 8);
    }
}
