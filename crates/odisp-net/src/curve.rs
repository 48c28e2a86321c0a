//! The training-curve picture of a run folder: training loss per step (top panel, log scale) and
//! the validation figures per epoch (bottom panel: precision green, recall blue, mean |dx error|
//! red on a 0..4 px scale; a run that has not validated yet says so). Light grey lines mark
//! decades of the loss and quarters of the bottom scale.

use std::path::Path;

use crate::error::{Context, Result};
use image::{Rgb, RgbImage};
use odisp_core::draw::label;

use crate::train::EpochLog;

fn read_lines(path: &Path) -> Result<Vec<serde_json::Value>> {
    if !path.exists() {
        return Ok(Vec::new());
    }
    let text = std::fs::read_to_string(path).with_context(|| path.display().to_string())?;
    text.lines()
        .filter(|l| !l.trim().is_empty())
        .enumerate()
        .map(|(i, l)| {
            serde_json::from_str(l).with_context(|| format!("{}:{}", path.display(), i + 1))
        })
        .collect()
}

fn line(img: &mut RgbImage, a: (f32, f32), b: (f32, f32), c: Rgb<u8>) {
    let n = ((b.0 - a.0).abs().max((b.1 - a.1).abs()).ceil() as usize).max(1);
    for k in 0..=n {
        let t = k as f32 / n as f32;
        let (x, y) = (a.0 + (b.0 - a.0) * t, a.1 + (b.1 - a.1) * t);
        for (dx, dy) in [(0, 0), (1, 0), (0, 1)] {
            let (px, py) = (x.round() as i64 + dx, y.round() as i64 + dy);
            if px >= 0 && py >= 0 && (px as u32) < img.width() && (py as u32) < img.height() {
                img.put_pixel(px as u32, py as u32, c);
            }
        }
    }
}

fn polyline(img: &mut RgbImage, pts: &[(f32, f32)], c: Rgb<u8>) {
    for w in pts.windows(2) {
        line(img, w[0], w[1], c);
    }
    if pts.len() == 1 {
        line(img, pts[0], pts[0], c);
    }
}

/// Draw `curve.png` for the run in `dir`.
pub fn draw(dir: &Path, out: &Path) -> Result<()> {
    let steps = read_lines(&dir.join("steps.jsonl"))?;
    let epochs: Vec<EpochLog> = read_lines(&dir.join("log.jsonl"))?
        .into_iter()
        .map(serde_json::from_value)
        .collect::<std::result::Result<_, _>>()?;
    let (w, h) = (800u32, 620u32);
    let mut img = RgbImage::from_pixel(w, h, Rgb([255, 255, 255]));
    let (l, r) = (40.0f32, w as f32 - 20.0);
    let top = (24.0f32, 280.0f32);
    let bot = (330.0f32, 590.0f32);
    let grey = Rgb([220, 220, 220]);
    let pts: Vec<(f64, f64)> = steps
        .iter()
        .filter_map(|v| Some((v["step"].as_f64()?, v["loss"].as_f64()?)))
        .filter(|p| p.1 > 0.0)
        .collect();
    let max_step = pts
        .iter()
        .map(|p| p.0)
        .chain(epochs.iter().map(|e| e.step as f64))
        .fold(1.0, f64::max);
    let xs = |s: f64| l + (r - l) * (s / max_step) as f32;
    if !pts.is_empty() {
        let lo = pts
            .iter()
            .map(|p| p.1)
            .fold(f64::INFINITY, f64::min)
            .log10()
            .floor();
        let hi = pts
            .iter()
            .map(|p| p.1)
            .fold(0.0, f64::max)
            .log10()
            .ceil()
            .max(lo + 1.0);
        let ys = |v: f64| top.1 - (top.1 - top.0) * ((v.log10() - lo) / (hi - lo)) as f32;
        let mut d = lo;
        while d <= hi {
            let y = ys(10f64.powf(d));
            line(&mut img, (l, y), (r, y), grey);
            d += 1.0;
        }
        let p: Vec<(f32, f32)> = pts.iter().map(|&(s, v)| (xs(s), ys(v))).collect();
        polyline(&mut img, &p, Rgb([40, 40, 40]));
        let mut d = lo;
        while d <= hi {
            label(
                &mut img,
                2.0,
                ys(10f64.powf(d)) - 6.0,
                11.0,
                &format!("1e{d}"),
                [90, 90, 90],
            );
            d += 1.0;
        }
    }
    for q in 0..=4 {
        let y = bot.1 - (bot.1 - bot.0) * q as f32 / 4.0;
        line(&mut img, (l, y), (r, y), grey);
    }
    let yb = |v: f64, full: f64| bot.1 - (bot.1 - bot.0) * (v / full).clamp(0.0, 1.0) as f32;
    let series: [(Box<dyn Fn(&EpochLog) -> Option<f64>>, f64, Rgb<u8>); 3] = [
        (Box::new(|e| Some(e.val_precision)), 1.0, Rgb([0, 150, 0])),
        (Box::new(|e| Some(e.val_recall)), 1.0, Rgb([0, 60, 220])),
        (Box::new(|e| e.val_mean_abs_dx), 4.0, Rgb([220, 0, 0])),
    ];
    for (f, full, c) in &series {
        let p: Vec<(f32, f32)> = epochs
            .iter()
            .filter_map(|e| Some((xs(e.step as f64), yb(f(e)?, *full))))
            .collect();
        polyline(&mut img, &p, *c);
    }
    for (a, b) in [
        ((l, top.0), (l, top.1)),
        ((l, bot.0), (l, bot.1)),
        ((l, top.1), (r, top.1)),
        ((l, bot.1), (r, bot.1)),
    ] {
        line(&mut img, a, b, Rgb([0, 0, 0]));
    }
    let ink = [0, 0, 0];
    label(
        &mut img,
        l + 8.0,
        top.0 - 16.0,
        13.0,
        "training loss (log scale) over steps",
        ink,
    );
    label(
        &mut img,
        l + 8.0,
        bot.0 - 18.0,
        13.0,
        "validation per epoch:",
        ink,
    );
    label(
        &mut img,
        l + 190.0,
        bot.0 - 18.0,
        13.0,
        "precision",
        [0, 150, 0],
    );
    label(
        &mut img,
        l + 280.0,
        bot.0 - 18.0,
        13.0,
        "recall",
        [0, 60, 220],
    );
    label(
        &mut img,
        l + 345.0,
        bot.0 - 18.0,
        13.0,
        "mean |dx err| (top = 4 px)",
        [220, 0, 0],
    );
    if epochs.is_empty() {
        label(
            &mut img,
            l + 40.0,
            (bot.0 + bot.1) / 2.0 - 8.0,
            14.0,
            "no validation yet (it runs at the end of each epoch)",
            [90, 90, 90],
        );
    }
    label(&mut img, 2.0, bot.0 - 6.0, 11.0, "1.0", [90, 90, 90]);
    label(&mut img, 2.0, bot.1 - 6.0, 11.0, "0", [90, 90, 90]);
    label(
        &mut img,
        r - 120.0,
        bot.1 + 4.0,
        11.0,
        &format!("step {max_step:.0}"),
        [90, 90, 90],
    );
    img.save(out).with_context(|| out.display().to_string())
}
