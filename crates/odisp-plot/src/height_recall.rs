//! Recall by the object's height (left box, dataset pixels): 8-pixel bins up to
//! [`TALL_PX`], taller objects in one last bin; each bar says how many objects it counts.

use std::path::Path;

use plotters::prelude::*;

use crate::canvas::{draw_error, font, render};
use crate::Result;

pub const BIN_PX: f32 = 8.0;
pub const TALL_PX: f32 = 128.0;

/// (objects, found) per bin: `TALL_PX / BIN_PX` bins, then one for `>= TALL_PX`.
pub fn bins(objects: &[(f32, bool)]) -> Vec<(usize, usize)> {
    let n = (TALL_PX / BIN_PX) as usize;
    let mut out = vec![(0usize, 0usize); n + 1];
    for &(h, found) in objects {
        let k = if h >= TALL_PX || !h.is_finite() {
            n
        } else {
            ((h.max(0.0) / BIN_PX) as usize).min(n - 1)
        };
        out[k].0 += 1;
        out[k].1 += found as usize;
    }
    out
}

/// `objects`: each ground-truth object's height and whether it was found.
pub fn draw(path: &Path, objects: &[(f32, bool)]) -> Result<()> {
    let what = "the recall-by-height chart";
    let b = bins(objects);
    let n = b.len();
    let found: usize = b.iter().map(|x| x.1).sum();
    let caption = format!(
        "Recall by object height ({found} of {} objects found)",
        objects.len()
    );
    render(path, (640, 420), what, |root| {
        let mut chart = ChartBuilder::on(root)
            .caption(caption, font(18))
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(50)
            .build_cartesian_2d(0f32..(n as f32 * BIN_PX), 0f64..1.1f64)
            .map_err(|e| draw_error(what, e))?;
        chart
            .configure_mesh()
            .disable_x_mesh()
            .x_desc(format!(
                "left-box height (px; the last bar: {TALL_PX} px and taller)"
            ))
            .y_desc("recall")
            .x_label_formatter(&|v| format!("{v:.0}"))
            .y_label_formatter(&|v| format!("{:.0}%", 100.0 * v))
            .x_labels(9)
            .light_line_style(RGBColor(238, 238, 238))
            .label_style(font(13))
            .axis_desc_style(font(15))
            .draw()
            .map_err(|e| draw_error(what, e))?;
        chart
            .draw_series(b.iter().enumerate().filter(|(_, c)| c.0 > 0).map(|(k, c)| {
                let x0 = k as f32 * BIN_PX;
                let r = c.1 as f64 / c.0 as f64;
                Rectangle::new([(x0, 0.0), (x0 + BIN_PX * 0.9, r)], BLUE.mix(0.7).filled())
            }))
            .map_err(|e| draw_error(what, e))?;
        chart
            .draw_series(b.iter().enumerate().filter(|(_, c)| c.0 > 0).map(|(k, c)| {
                let r = c.1 as f64 / c.0 as f64;
                Text::new(
                    format!("{}", c.0),
                    (k as f32 * BIN_PX + 1.0, r + 0.06),
                    font(11),
                )
            }))
            .map_err(|e| draw_error(what, e))?;
        Ok(())
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn eight_pixel_bins_and_one_for_tall_objects() {
        let b = bins(&[
            (3.0, true),
            (7.9, false),
            (8.0, true),
            (130.0, true),
            (500.0, false),
        ]);
        assert_eq!(b.len(), 17);
        assert_eq!(b[0], (2, 1));
        assert_eq!(b[1], (1, 1));
        assert_eq!(b[16], (2, 1));
    }
}
