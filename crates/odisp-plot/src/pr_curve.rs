//! Precision against recall per class, each detection in descending score order one step of the
//! curve (the raw curve, not the VOC envelope), the class's AP in the legend.

use std::path::Path;

use plotters::prelude::*;

use crate::canvas::{draw_error, font, render, PALETTE};
use crate::Result;

/// One class's curve: (recall, precision) points in score order, and its AP.
pub struct ClassCurve {
    pub class: String,
    pub points: Vec<(f64, f64)>,
    pub ap: Option<f64>,
}

pub fn draw(path: &Path, curves: &[ClassCurve]) -> Result<()> {
    let what = "the precision-recall curve";
    render(path, (640, 480), what, |root| {
        let mut chart = ChartBuilder::on(root)
            .caption("Precision against recall, per class", font(20))
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(50)
            .build_cartesian_2d(0f64..1f64, 0f64..1.02f64)
            .map_err(|e| draw_error(what, e))?;
        chart
            .configure_mesh()
            .x_desc("recall")
            .x_label_formatter(&|v| format!("{:.0}%", 100.0 * v))
            .y_label_formatter(&|v| format!("{:.0}%", 100.0 * v))
            .y_desc("precision")
            .light_line_style(RGBColor(238, 238, 238))
            .label_style(font(13))
            .axis_desc_style(font(15))
            .draw()
            .map_err(|e| draw_error(what, e))?;
        for (i, c) in curves.iter().enumerate() {
            let colour = PALETTE[i % PALETTE.len()];
            let mut pts = vec![(0.0, c.points.first().map_or(1.0, |p| p.1))];
            pts.extend(c.points.iter().copied());
            let label = match c.ap {
                Some(ap) => format!("{} (AP {:.1} %)", c.class, 100.0 * ap),
                None => format!("{} (no ground truth)", c.class),
            };
            chart
                .draw_series(LineSeries::new(pts, colour.stroke_width(2)))
                .map_err(|e| draw_error(what, e))?
                .label(label)
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 20, y)], colour.stroke_width(2))
                });
        }
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::LowerLeft)
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .label_font(font(14))
            .draw()
            .map_err(|e| draw_error(what, e))?;
        Ok(())
    })
}
