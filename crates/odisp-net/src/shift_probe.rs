//! The shift probe (paper, Figure 13): move one object's right-eye patch `k` pixels further left,
//! so that its true disparity grows by exactly `k`, and measure how far the predicted dx follows.
//! A detector that reads disparity from the pair moves by `k`; one that guesses it from the
//! object's size or position does not move at all.

use image::RgbImage;
use odisp_core::metrics::GtObject;
use odisp_core::stereo::StereoPair;
use odisp_core::BBox;
use serde::Serialize;

use crate::detector::Detector;

/// Move the right-eye pixels inside `right` (right-eye coordinates) `k` pixels to the left. The
/// pixels the patch leaves are filled, row by row, by interpolating between the pixels just left
/// of the new patch and just right of the old box. Returns `None` if the moved patch would leave
/// the image.
pub fn shift_patch(pair: &StereoPair, right: &BBox, k: u32) -> Option<StereoPair> {
    let (w, h) = (pair.width() as i64, pair.height() as i64);
    let x0 = right.x0.floor() as i64;
    let x1 = right.x1.ceil() as i64;
    let y0 = right.y0.floor().max(0.0) as i64;
    let y1 = (right.y1.ceil() as i64).min(h);
    let k = k as i64;
    if x0 - k < 1 || x1 >= w || x1 <= x0 || y1 <= y0 {
        return None;
    }
    let src: &RgbImage = &pair.right;
    let mut out = src.clone();
    for y in y0..y1 {
        // hole: [x0 - k + (x1 - x0), x1) when k < width, else [x0, x1)
        let hole_start = (x1 - k).max(x0);
        let a = *src.get_pixel((x0 - k - 1) as u32, y as u32);
        let b = *src.get_pixel(x1 as u32, y as u32);
        for x in hole_start..x1 {
            let t = (x - (x0 - k - 1)) as f32 / (x1 - (x0 - k - 1)) as f32;
            let p = out.get_pixel_mut(x as u32, y as u32);
            for c in 0..3 {
                p[c] = (a[c] as f32 * (1.0 - t) + b[c] as f32 * t).round() as u8;
            }
        }
        for x in x0..x1 {
            let v = *src.get_pixel(x as u32, y as u32);
            out.put_pixel((x - k) as u32, y as u32, v);
        }
    }
    Some(StereoPair {
        left: pair.left.clone(),
        right: out,
    })
}

#[derive(Debug, Clone, Serialize)]
pub struct ProbeShift {
    pub k: f32,
    /// Objects probed (detected in both the original and the shifted pair).
    pub objects: usize,
    /// Objects skipped: the moved patch would leave the image, or no detection matched.
    pub skipped: usize,
    /// Mean of |(dx shifted - dx original) - k|, in dataset pixels.
    pub mean_abs_deviation: Option<f64>,
    /// Median of the same.
    pub median_abs_deviation: Option<f64>,
    /// Share of the probed objects whose dx followed to within 2 px.
    pub within_2px: Option<f64>,
    /// Mean of (dx shifted - dx original).
    pub mean_change: Option<f64>,
    /// The objects that followed worst, largest deviation first (at most [`WORST_KEPT`]).
    pub worst: Vec<ProbeObject>,
}

/// How many of the worst-following objects a [`ProbeShift`] lists.
pub const WORST_KEPT: usize = 10;

/// One probed object.
#[derive(Debug, Clone, Serialize)]
pub struct ProbeObject {
    /// The image's name as given to [`run_probe`].
    pub image: String,
    pub class: String,
    pub left: BBox,
    /// Annotated disparity before the shift.
    pub dx_true: Option<f32>,
    /// Predicted dx before and after the shift.
    pub dx_before: f32,
    pub dx_after: f32,
    /// |(dx_after - dx_before) - k|.
    pub deviation: f32,
}

/// The detection that best overlaps `b` (IoU >= 0.5) of class `class`.
fn matching(dets: &[odisp_core::detection::Detection], b: &BBox, class: &str) -> Option<f32> {
    dets.iter()
        .filter(|d| d.class == class)
        .map(|d| (d.left.iou(b), d.dx))
        .filter(|p| p.0 >= 0.5)
        .max_by(|p, q| p.0.total_cmp(&q.0))
        .map(|p| p.1)
}

/// One image to probe: its name (for [`ProbeObject::image`]), pair and ground truth.
pub struct ProbeImage {
    pub name: String,
    pub pair: StereoPair,
    pub gt: Vec<GtObject>,
}

/// Probe every eligible object (not difficult, with a right box, at least 8 px wide) of `images`.
pub fn run_probe(
    det: &Detector,
    images: &[ProbeImage],
    ks: &[f32],
    tick: &dyn Fn(),
) -> Vec<ProbeShift> {
    let mut probed: Vec<Vec<ProbeObject>> = vec![Vec::new(); ks.len()];
    let mut skipped = vec![0usize; ks.len()];
    for img in images {
        let (base, _) = det.detect(&img.pair);
        for g in &img.gt {
            let Some(r) = g.right.filter(|_| !g.difficult && g.left.width() >= 8.0) else {
                continue;
            };
            let Some(dx0) = matching(&base, &g.left, &g.class) else {
                skipped.iter_mut().for_each(|s| *s += 1);
                continue;
            };
            for (i, &k) in ks.iter().enumerate() {
                let shifted = shift_patch(&img.pair, &r, k.round() as u32)
                    .map(|p| det.detect(&p).0)
                    .and_then(|d| matching(&d, &g.left, &g.class));
                match shifted {
                    Some(dx1) => probed[i].push(ProbeObject {
                        image: img.name.clone(),
                        class: g.class.clone(),
                        left: g.left,
                        dx_true: g.dx,
                        dx_before: dx0,
                        dx_after: dx1,
                        deviation: ((dx1 - dx0) - k).abs(),
                    }),
                    None => skipped[i] += 1,
                }
            }
        }
        tick();
    }
    ks.iter()
        .zip(probed)
        .zip(skipped)
        .map(|((&k, objs), skipped)| summarise(k, objs, skipped))
        .collect()
}

/// The statistics of one shift's probed objects.
fn summarise(k: f32, mut objs: Vec<ProbeObject>, skipped: usize) -> ProbeShift {
    let n = objs.len();
    let mean = |f: &dyn Fn(&ProbeObject) -> f64| {
        (n > 0).then(|| objs.iter().map(f).sum::<f64>() / n as f64)
    };
    let mean_abs_deviation = mean(&|o| o.deviation as f64);
    let mean_change = mean(&|o| (o.dx_after - o.dx_before) as f64);
    let within_2px = mean(&|o| if o.deviation <= 2.0 { 1.0 } else { 0.0 });
    objs.sort_by(|a, b| b.deviation.total_cmp(&a.deviation));
    let median_abs_deviation = (n > 0).then(|| {
        if n % 2 == 1 {
            objs[n / 2].deviation as f64
        } else {
            (objs[n / 2 - 1].deviation as f64 + objs[n / 2].deviation as f64) / 2.0
        }
    });
    objs.truncate(WORST_KEPT);
    ProbeShift {
        k,
        objects: n,
        skipped,
        mean_abs_deviation,
        median_abs_deviation,
        within_2px,
        mean_change,
        worst: objs,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use image::Rgb;

    #[test]
    fn patch_moves_left_and_the_hole_is_interpolated() {
        let left = RgbImage::from_pixel(40, 10, Rgb([0, 0, 0]));
        let mut right = RgbImage::from_pixel(40, 10, Rgb([10, 10, 10]));
        for y in 2..6 {
            for x in 20..26 {
                right.put_pixel(x, y, Rgb([200, (x * 5) as u8, 0]));
            }
        }
        right.put_pixel(26, 3, Rgb([50, 50, 50]));
        let pair = StereoPair::new(left, right).unwrap();
        let s = shift_patch(&pair, &BBox::new(20.0, 2.0, 26.0, 6.0), 4).unwrap();
        // the patch now starts at x = 16
        for x in 16..22 {
            assert_eq!(s.right.get_pixel(x, 3).0, [200, ((x + 4) * 5) as u8, 0]);
        }
        // hole [22, 26) interpolates between x = 15 (10) and x = 26 (50) on row 3
        let v = s.right.get_pixel(24, 3).0[0];
        assert!(v > 10 && v < 50, "{v}");
        // rows outside the box untouched
        assert_eq!(s.right.get_pixel(17, 7).0, [10, 10, 10]);
        assert!(shift_patch(&pair, &BBox::new(20.0, 2.0, 26.0, 6.0), 20).is_none());
    }

    fn object(deviation: f32) -> ProbeObject {
        ProbeObject {
            image: format!("{deviation}"),
            class: "car".into(),
            left: BBox::new(0.0, 0.0, 10.0, 10.0),
            dx_true: Some(5.0),
            dx_before: 5.0,
            dx_after: 5.0 + 20.0 + deviation,
            deviation,
        }
    }

    #[test]
    fn summary_orders_the_worst_and_takes_the_median() {
        let objs: Vec<ProbeObject> = [0.5, 3.0, 0.0, 12.0].into_iter().map(object).collect();
        let s = summarise(20.0, objs, 2);
        assert_eq!((s.objects, s.skipped), (4, 2));
        assert!((s.mean_abs_deviation.unwrap() - 15.5 / 4.0).abs() < 1e-9);
        assert!((s.median_abs_deviation.unwrap() - 1.75).abs() < 1e-9);
        assert!((s.within_2px.unwrap() - 0.5).abs() < 1e-9);
        assert!((s.mean_change.unwrap() - (80.0 + 15.5) / 4.0).abs() < 1e-9);
        let order: Vec<f32> = s.worst.iter().map(|o| o.deviation).collect();
        assert_eq!(order, vec![12.0, 3.0, 0.5, 0.0]);
        let many = summarise(20.0, (0..30).map(|i| object(i as f32)).collect(), 0);
        assert_eq!(many.worst.len(), WORST_KEPT);
        assert_eq!(many.median_abs_deviation, Some(14.5));
        let none = summarise(20.0, Vec::new(), 3);
        assert!(none.mean_abs_deviation.is_none() && none.median_abs_deviation.is_none());
    }
}
