//! KITTI object benchmark import (`training/image_2`, `image_3`, `label_2`, `calib`).
//!
//! Left boxes come from `label_2` (KITTI's 2-D boxes are 0-based pixel coordinates, taken as
//! continuous `[x0, y0, x1, y1]`). Right boxes come from projecting each object's 3-D box
//! (dimensions `h w l`, bottom-centre location `x y z` in the rectified camera frame, `rotation_y`)
//! with `P3` and clipping to the image, as Stereo R-CNN does. `DontCare` is skipped; `truncated > 0`
//! becomes VOC `truncated = 1`; `occluded >= 2` (largely occluded or unknown) becomes `difficult = 1`.
//! Class names are lowercased (`Car` -> `car`).

use super::calib::{project, stereo_calibration, CalibFile, P34};
use super::{left_images, ImportSummary};
use crate::dataset::DatasetWriter;
use crate::error::{invalid, io, Result};
use crate::voc::{Annotation, ObjectPair};
use odisp_core::disparity::EdgeTolerance;
use odisp_core::stereo::{save_rgb, StereoPair};
use odisp_core::BBox;
use rayon::prelude::*;
use std::path::Path;

/// One line of a KITTI `label_2` file.
#[derive(Debug, Clone, PartialEq)]
pub struct KittiLabel {
    pub class: String,
    pub truncated: f64,
    pub occluded: i32,
    pub alpha: f64,
    pub bbox: [f64; 4],
    /// height, width, length in metres
    pub dims: [f64; 3],
    /// bottom-centre x, y, z in the rectified camera frame
    pub location: [f64; 3],
    pub rotation_y: f64,
}

/// Parse a `label_2` file; errors name the line.
pub fn parse_labels(text: &str, path: &Path) -> Result<Vec<KittiLabel>> {
    let mut out = Vec::new();
    for (n, line) in text.lines().enumerate() {
        let f: Vec<&str> = line.split_whitespace().collect();
        if f.is_empty() {
            continue;
        }
        if f.len() < 15 {
            return Err(invalid(path, format!("line {}: {} fields, expected 15 (type truncated occluded alpha x1 y1 x2 y2 h w l x y z rotation_y)", n + 1, f.len())));
        }
        let num = |i: usize| -> Result<f64> {
            f[i].parse::<f64>().map_err(|_| {
                invalid(
                    path,
                    format!(
                        "line {}: field {} is `{}`, expected a number",
                        n + 1,
                        i + 1,
                        f[i]
                    ),
                )
            })
        };
        out.push(KittiLabel {
            class: f[0].to_string(),
            truncated: num(1)?,
            occluded: num(2)? as i32,
            alpha: num(3)?,
            bbox: [num(4)?, num(5)?, num(6)?, num(7)?],
            dims: [num(8)?, num(9)?, num(10)?],
            location: [num(11)?, num(12)?, num(13)?],
            rotation_y: num(14)?,
        });
    }
    Ok(out)
}

/// The eight corners of a label's 3-D box in the camera frame.
pub fn box3d_corners(l: &KittiLabel) -> [[f64; 3]; 8] {
    let [h, w, len] = l.dims;
    let (c, s) = (l.rotation_y.cos(), l.rotation_y.sin());
    let xs = [
        len / 2.0,
        len / 2.0,
        -len / 2.0,
        -len / 2.0,
        len / 2.0,
        len / 2.0,
        -len / 2.0,
        -len / 2.0,
    ];
    let ys = [0.0, 0.0, 0.0, 0.0, -h, -h, -h, -h];
    let zs = [
        w / 2.0,
        -w / 2.0,
        -w / 2.0,
        w / 2.0,
        w / 2.0,
        -w / 2.0,
        -w / 2.0,
        w / 2.0,
    ];
    let mut out = [[0.0; 3]; 8];
    for i in 0..8 {
        out[i] = [
            c * xs[i] + s * zs[i] + l.location[0],
            ys[i] + l.location[1],
            -s * xs[i] + c * zs[i] + l.location[2],
        ];
    }
    out
}

/// The 3-D box projected with `p` and clipped to a `w x h` image; `None` when a corner is behind
/// the camera or nothing of the box is inside the image.
pub fn projected_box(l: &KittiLabel, p: &P34, w: u32, h: u32) -> Option<BBox> {
    let mut b = [f64::MAX, f64::MAX, f64::MIN, f64::MIN];
    for c in box3d_corners(l) {
        let (u, v) = project(p, c[0], c[1], c[2])?;
        b = [b[0].min(u), b[1].min(v), b[2].max(u), b[3].max(v)];
    }
    let bb = BBox::new(b[0] as f32, b[1] as f32, b[2] as f32, b[3] as f32).clip(w as f32, h as f32);
    (bb.width() >= 1.0 && bb.height() >= 1.0).then_some(bb)
}

pub fn import(
    root: &Path,
    out: &Path,
    overwrite: bool,
    tick: &(dyn Fn(usize) + Sync),
) -> Result<ImportSummary> {
    let (t, lefts) = left_images(root, ".png")?;
    tick(lefts.len());
    let writer = DatasetWriter::create(out, overwrite)?;
    let results: Vec<Result<(usize, usize)>> = lefts
        .par_iter()
        .map(|(id, left)| {
            let right = t.join("image_3").join(format!("{id}.png"));
            let pair = StereoPair::load_pair(left, &right)?;
            let (w, h) = (pair.width(), pair.height());
            let cp = t.join("calib").join(format!("{id}.txt"));
            let calib = CalibFile::load(&cp)?;
            let p2 = calib.p34(&["P2"], &cp)?;
            let p3 = calib.p34(&["P3"], &cp)?;
            writer.write_calibration(id, &stereo_calibration(&p2, &p3, w, &cp)?)?;
            let lp = t.join("label_2").join(format!("{id}.txt"));
            let labels = parse_labels(&std::fs::read_to_string(&lp).map_err(io(&lp))?, &lp)?;
            let mut a = Annotation::new(&format!("{id}.png"), w, h);
            a.database = "KITTI object".into();
            let mut skipped = 0;
            for (k, l) in labels.iter().enumerate() {
                if l.class == "DontCare" {
                    continue;
                }
                let left_box = BBox::new(
                    l.bbox[0] as f32,
                    l.bbox[1] as f32,
                    l.bbox[2] as f32,
                    l.bbox[3] as f32,
                )
                .clip(w as f32, h as f32);
                if !left_box.is_valid() {
                    return Err(invalid(
                        &lp,
                        format!("line {}: degenerate 2-D box {:?}", k + 1, l.bbox),
                    ));
                }
                let name = l.class.to_lowercase();
                let mut o = match projected_box(l, &p3, w, h) {
                    Some(rb) => {
                        ObjectPair::stereo(&name, left_box, rb, w, h, EdgeTolerance::default())
                    }
                    None => {
                        skipped += 1;
                        ObjectPair {
                            name,
                            pose: "Unspecified".into(),
                            truncated: false,
                            difficult: false,
                            left: left_box,
                            right: None,
                            delta: None,
                            no_disparity: false,
                        }
                    }
                };
                o.truncated = l.truncated > 0.0;
                o.difficult = l.occluded >= 2;
                a.objects.push(o);
            }
            save_rgb(&pair.stacked(), &writer.image_path(id, "png"))?;
            writer.write_annotation(id, &a)?;
            tick(0);
            Ok((a.objects.len(), skipped))
        })
        .collect();
    let mut s = ImportSummary {
        images: lefts.len(),
        with_calibration: lefts.len(),
        ..Default::default()
    };
    for r in results {
        let (n, k) = r?;
        s.objects += n;
        s.skipped_objects += k;
    }
    let ids: Vec<String> = lefts.into_iter().map(|(id, _)| id).collect();
    s.splits = writer.write_splits(&ids, 0.1, 0.1)?;
    writer.commit()?;
    Ok(s)
}
