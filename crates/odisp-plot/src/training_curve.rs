//! A training run's curve: the smoothed training loss over steps (top panel, log scale) and each
//! validation (bottom panel: precision and recall on the left axis, mean |dx error| in pixels on
//! the right). A run that has not validated yet says so in the bottom panel.

use std::path::Path;

use plotters::coord::Shift;
use plotters::prelude::*;

use crate::canvas::{draw_error, font, render};
use crate::Result;

/// One validation of a run.
#[derive(Debug, Clone, PartialEq)]
pub struct ValidationPoint {
    pub step: f64,
    pub precision: f64,
    pub recall: f64,
    /// Mean |dx error| of the objects found, pixels; `None` when none was found.
    pub mean_abs_dx: Option<f64>,
}

/// What a run logged: `(step, loss)` and its validations.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct TrainingCurve {
    pub loss: Vec<(f64, f64)>,
    pub validations: Vec<ValidationPoint>,
}

const WHAT: &str = "the training curve";
const PRECISION: RGBColor = RGBColor(0, 150, 0);
const RECALL: RGBColor = RGBColor(0, 60, 220);
const DX: RGBColor = RGBColor(220, 0, 0);

impl TrainingCurve {
    /// The last step either series reaches (at least 1).
    pub fn max_step(&self) -> f64 {
        self.loss
            .iter()
            .map(|p| p.0)
            .chain(self.validations.iter().map(|v| v.step))
            .fold(1.0, f64::max)
    }

    /// The loss axis: whole decades around the positive losses.
    pub fn loss_range(&self) -> Option<(f64, f64)> {
        let pos: Vec<f64> = self
            .loss
            .iter()
            .map(|p| p.1)
            .filter(|v| *v > 0.0 && v.is_finite())
            .collect();
        if pos.is_empty() {
            return None;
        }
        let lo = pos
            .iter()
            .copied()
            .fold(f64::INFINITY, f64::min)
            .log10()
            .floor();
        let hi = pos
            .iter()
            .copied()
            .fold(0.0, f64::max)
            .log10()
            .ceil()
            .max(lo + 1.0);
        Some((10f64.powf(lo), 10f64.powf(hi)))
    }

    /// The dx axis: 0 to 4 px, or to the largest error.
    pub fn dx_top(&self) -> f64 {
        self.validations
            .iter()
            .filter_map(|v| v.mean_abs_dx)
            .fold(4.0, f64::max)
    }
}

/// Draw the curve as a PNG at `path`.
pub fn draw(path: &Path, curve: &TrainingCurve) -> Result<()> {
    render(path, (800, 640), WHAT, |root| {
        let (top, bottom) = root.split_vertically(300);
        loss_panel(&top, curve)?;
        validation_panel(&bottom, curve)
    })
}

fn loss_panel(area: &DrawingArea<BitMapBackend<'_>, Shift>, curve: &TrainingCurve) -> Result<()> {
    let max_step = curve.max_step();
    let (lo, hi) = curve.loss_range().unwrap_or((0.1, 10.0));
    let mut chart = ChartBuilder::on(area)
        .caption("training loss (smoothed, log scale)", font(16))
        .margin(10)
        .x_label_area_size(28)
        .y_label_area_size(56)
        .build_cartesian_2d(0f64..max_step, (lo..hi).log_scale())
        .map_err(|e| draw_error(WHAT, e))?;
    chart
        .configure_mesh()
        .x_desc("step")
        .x_label_formatter(&|v| format!("{v:.0}"))
        .y_label_formatter(&|v| format!("{v:.0e}"))
        .light_line_style(RGBColor(238, 238, 238))
        .label_style(font(12))
        .axis_desc_style(font(13))
        .draw()
        .map_err(|e| draw_error(WHAT, e))?;
    let points = curve.loss.iter().copied().filter(|p| p.1 > 0.0);
    chart
        .draw_series(LineSeries::new(
            points,
            RGBColor(40, 40, 40).stroke_width(2),
        ))
        .map_err(|e| draw_error(WHAT, e))?;
    Ok(())
}

fn validation_panel(
    area: &DrawingArea<BitMapBackend<'_>, Shift>,
    curve: &TrainingCurve,
) -> Result<()> {
    let max_step = curve.max_step();
    let dx_top = curve.dx_top();
    let mut chart = ChartBuilder::on(area)
        .caption("validation", font(16))
        .margin(10)
        .x_label_area_size(36)
        .y_label_area_size(56)
        .right_y_label_area_size(56)
        .build_cartesian_2d(0f64..max_step, 0f64..1.0)
        .map_err(|e| draw_error(WHAT, e))?
        .set_secondary_coord(0f64..max_step, 0f64..dx_top);
    chart
        .configure_mesh()
        .x_desc("step")
        .x_label_formatter(&|v| format!("{v:.0}"))
        .y_desc("precision, recall")
        .light_line_style(RGBColor(238, 238, 238))
        .label_style(font(12))
        .axis_desc_style(font(13))
        .draw()
        .map_err(|e| draw_error(WHAT, e))?;
    chart
        .configure_secondary_axes()
        .y_desc("mean |dx error| (px)")
        .label_style(font(12))
        .axis_desc_style(font(13))
        .draw()
        .map_err(|e| draw_error(WHAT, e))?;
    if curve.validations.is_empty() {
        area.draw(&Text::new(
            "no validation yet",
            (320, 150),
            font(16).color(&RGBColor(90, 90, 90)),
        ))
        .map_err(|e| draw_error(WHAT, e))?;
        return Ok(());
    }
    let v = &curve.validations;
    for (name, colour, values) in [
        (
            "precision",
            PRECISION,
            v.iter().map(|p| (p.step, p.precision)).collect::<Vec<_>>(),
        ),
        (
            "recall",
            RECALL,
            v.iter().map(|p| (p.step, p.recall)).collect(),
        ),
    ] {
        chart
            .draw_series(LineSeries::new(values.clone(), colour.stroke_width(2)))
            .map_err(|e| draw_error(WHAT, e))?
            .label(name)
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 16, y)], colour.stroke_width(2)));
        chart
            .draw_series(
                values
                    .into_iter()
                    .map(|p| Circle::new(p, 3, colour.filled())),
            )
            .map_err(|e| draw_error(WHAT, e))?;
    }
    let dx: Vec<(f64, f64)> = v
        .iter()
        .filter_map(|p| Some((p.step, p.mean_abs_dx?)))
        .collect();
    chart
        .draw_secondary_series(LineSeries::new(dx.clone(), DX.stroke_width(2)))
        .map_err(|e| draw_error(WHAT, e))?
        .label("mean |dx error| (right axis)")
        .legend(|(x, y)| PathElement::new([(x, y), (x + 16, y)], DX.stroke_width(2)));
    chart
        .draw_secondary_series(dx.into_iter().map(|p| Circle::new(p, 3, DX.filled())))
        .map_err(|e| draw_error(WHAT, e))?;
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperLeft)
        .background_style(WHITE.mix(0.85))
        .border_style(RGBColor(200, 200, 200))
        .label_font(font(12))
        .draw()
        .map_err(|e| draw_error(WHAT, e))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn curve() -> TrainingCurve {
        TrainingCurve {
            loss: (1..=50)
                .map(|s| (s as f64 * 10.0, 20.0 / s as f64))
                .collect(),
            validations: vec![
                ValidationPoint {
                    step: 250.0,
                    precision: 0.5,
                    recall: 0.3,
                    mean_abs_dx: Some(6.0),
                },
                ValidationPoint {
                    step: 500.0,
                    precision: 0.8,
                    recall: 0.6,
                    mean_abs_dx: None,
                },
            ],
        }
    }

    #[test]
    fn the_axes_cover_what_was_logged() {
        let c = curve();
        assert_eq!(c.max_step(), 500.0);
        // losses 0.4 .. 20: decades 0.1 .. 100
        let (lo, hi) = c.loss_range().unwrap();
        assert!(
            (lo - 0.1).abs() < 1e-12 && (hi - 100.0).abs() < 1e-9,
            "{lo} {hi}"
        );
        assert_eq!(c.dx_top(), 6.0);
        assert_eq!(TrainingCurve::default().loss_range(), None);
        assert_eq!(TrainingCurve::default().dx_top(), 4.0);
    }

    #[test]
    fn draws_a_run_and_a_run_not_yet_validated() {
        let tmp = tempfile::tempdir().unwrap();
        let p = tmp.path().join("curve.png");
        draw(&p, &curve()).unwrap();
        let img = image::open(&p).unwrap().to_rgb8();
        assert_eq!(img.dimensions(), (800, 640));
        // the recall line's blue is in the bottom panel
        let blue = img
            .enumerate_pixels()
            .filter(|(_, y, p)| *y > 300 && p.0 == [0, 60, 220])
            .count();
        assert!(blue > 50, "{blue} blue pixels");
        let early = TrainingCurve {
            validations: Vec::new(),
            ..curve()
        };
        draw(&p, &early).unwrap();
        draw(&p, &TrainingCurve::default()).unwrap();
    }
}
