//! Every picture of an evaluation, written into one folder: `pr.png`, `dx-error.png`,
//! `recall-by-height.png`, `misses.png` and `false-alarms.png`.

use std::path::{Path, PathBuf};

use odisp_core::metrics::{EvalConfig, EvalImage};
use odisp_core::outcomes::{outcomes, pr_curve, DetKind};
use odisp_core::stereo::StereoPair;

use crate::pr_curve::ClassCurve;
use crate::{dx_histogram, gallery, height_recall, PlotError, Result};

/// The files [`write`] makes, in its folder.
pub const FILES: [&str; 5] = [
    "pr.png",
    "dx-error.png",
    "recall-by-height.png",
    "misses.png",
    "false-alarms.png",
];

/// Tiles per gallery.
pub const GALLERY_TILES: usize = 18;

const MISS: [u8; 3] = [255, 200, 0];
const FALSE_ALARM: [u8; 3] = [255, 60, 60];

fn kind_name(k: DetKind) -> &'static str {
    match k {
        DetKind::Duplicate => "duplicate",
        DetKind::WrongClass => "wrong class",
        DetKind::Mislocalised => "mislocalised",
        DetKind::Background => "background",
        DetKind::TruePositive { .. } => "found",
        DetKind::Ignored => "ignored",
    }
}

/// Refuse a folder that already holds one of the pictures (nothing is overwritten).
pub fn check_free(dir: &Path) -> Result<()> {
    for f in FILES {
        let p = dir.join(f);
        if p.exists() {
            return Err(PlotError::Write {
                path: p.display().to_string(),
                msg: "exists; choose an empty --plots folder".into(),
            });
        }
    }
    Ok(())
}

/// Draw the pictures of `images` scored with `cfg` into `dir` (created if needed). `pair(i)`
/// loads image `i`'s stereo pair (in the same per-eye pixels as its boxes) for the galleries.
pub fn write(
    dir: &Path,
    images: &[EvalImage<'_>],
    cfg: &EvalConfig,
    pair: &dyn Fn(usize) -> std::result::Result<StereoPair, String>,
) -> Result<Vec<PathBuf>> {
    check_free(dir)?;
    std::fs::create_dir_all(dir).map_err(|e| PlotError::Write {
        path: dir.display().to_string(),
        msg: e.to_string(),
    })?;
    let o = outcomes(images, cfg);
    let files: Vec<PathBuf> = FILES.iter().map(|f| dir.join(f)).collect();

    let curves: Vec<ClassCurve> = o
        .classes
        .iter()
        .zip(o.scored_by_class(images))
        .map(|(class, (scored, n_pos))| ClassCurve {
            class: class.clone(),
            ap: odisp_core::metrics::average_precision(scored.clone(), n_pos),
            points: pr_curve(scored, n_pos),
        })
        .collect();
    crate::pr_curve::draw(&files[0], &curves)?;
    dx_histogram::draw(&files[1], &o.dx_errors(images))?;
    let heights: Vec<(f32, bool)> = o
        .gts
        .iter()
        .map(|g| (images[g.image].gt[g.gt].left.height(), g.found_by.is_some()))
        .collect();
    height_recall::draw(&files[2], &heights)?;

    // the largest objects missed at the threshold, then the highest-scoring false alarms
    let mut misses: Vec<_> = o.gts.iter().filter(|g| g.found_by.is_none()).collect();
    misses.sort_by(|a, b| {
        let h = |g: &&odisp_core::outcomes::GtOutcome| images[g.image].gt[g.gt].left.height();
        h(b).total_cmp(&h(a))
    });
    let mut tiles = Vec::new();
    for g in misses.iter().take(GALLERY_TILES) {
        let im = &images[g.image];
        let obj = &im.gt[g.gt];
        let p = pair(g.image).map_err(|msg| PlotError::Draw {
            what: format!("the misses gallery ({})", im.id),
            msg,
        })?;
        let right = obj.right.unwrap_or(obj.left);
        let caption = [
            format!("{} {:.0} px tall", obj.class, obj.left.height()),
            format!("{} dx {:.1}", im.id, obj.dx.unwrap_or(f32::NAN)),
        ];
        tiles.push(gallery::tile(&p, &obj.left, &right, &caption, MISS));
    }
    gallery::draw(
        &files[3],
        &format!(
            "Misses: the {} largest of {} objects not found at score {}",
            tiles.len(),
            misses.len(),
            cfg.score_threshold
        ),
        &tiles,
    )?;

    let mut alarms: Vec<_> = o
        .dets
        .iter()
        .filter(|d| d.at_threshold && d.kind.is_false_positive())
        .collect();
    alarms.sort_by(|a, b| b.score.total_cmp(&a.score));
    let mut tiles = Vec::new();
    for d in alarms.iter().take(GALLERY_TILES) {
        let im = &images[d.image];
        let det = &im.detections[d.det];
        let p = pair(d.image).map_err(|msg| PlotError::Draw {
            what: format!("the false-alarm gallery ({})", im.id),
            msg,
        })?;
        let caption = [
            format!("{} {:.2} {}", det.class, det.score, kind_name(d.kind)),
            format!("{} dx {:.1}", im.id, det.dx),
        ];
        tiles.push(gallery::tile(
            &p,
            &det.left,
            &det.right,
            &caption,
            FALSE_ALARM,
        ));
    }
    gallery::draw(
        &files[4],
        &format!(
            "False alarms: the {} highest-scoring of {} at score {}",
            tiles.len(),
            alarms.len(),
            cfg.score_threshold
        ),
        &tiles,
    )?;
    Ok(files)
}
