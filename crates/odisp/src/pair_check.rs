//! `detect`'s refusal of inputs read the wrong way: a pair whose eyes do not look like two views
//! of one scene (see `odisp_core::pair_check`), with the reading that would fit suggested.

use anyhow::{bail, Result};
use odisp_core::pair_check::{pair_score, PairScore};
use odisp_core::stereo::StereoPair;
use std::path::{Path, PathBuf};

/// How `detect` read an input.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Reading {
    /// A stacked image, left eye on top.
    Stacked,
    /// A side-by-side frame (`--sbs`).
    SideBySide,
    /// Two eye images (`--left`, `--right`).
    Eyes,
}

fn looks_like_a_pair(p: &StereoPair) -> Option<PairScore> {
    pair_score(&p.left, &p.right)
}

/// The same pixels read the other way (stacked <-> side by side), where their size allows.
fn other_reading(p: &StereoPair, reading: Reading) -> Option<StereoPair> {
    match reading {
        Reading::Stacked => StereoPair::from_sbs(&p.stacked(), "").ok(),
        Reading::SideBySide => {
            let mut sbs = image::RgbImage::new(2 * p.width(), p.height());
            image::imageops::replace(&mut sbs, &p.left, 0, 0);
            image::imageops::replace(&mut sbs, &p.right, p.width() as i64, 0);
            StereoPair::from_stacked(&sbs, "").ok()
        }
        Reading::Eyes => None,
    }
}

/// Refuse `pair` (read from `path` as `reading`) when its eyes do not look like two views of one
/// scene; `inputs` are the command's positional inputs (two files suggest `--left/--right`).
pub fn check(pair: &StereoPair, path: &Path, reading: Reading, inputs: &[PathBuf]) -> Result<()> {
    let Some(s) = looks_like_a_pair(pair) else {
        return Ok(()); // too little texture to tell
    };
    if s.looks_like_a_pair() {
        return Ok(());
    }
    let score = format!(
        "match {:.2} over {} tiles, a pair scores >= {:.2}",
        s.score,
        s.tiles,
        odisp_core::pair_check::THRESHOLD
    );
    let other = other_reading(pair, reading)
        .and_then(|o| looks_like_a_pair(&o))
        .filter(PairScore::looks_like_a_pair);
    let two_files = || match inputs {
        [a, b] if a.is_file() && b.is_file() => format!(
            "for two eye images use `--left {} --right {}`",
            a.display(),
            b.display()
        ),
        _ => "for two eye images use --left LEFT --right RIGHT".to_string(),
    };
    let advice = match (reading, other) {
        (Reading::Stacked, Some(_)) => {
            "it looks side by side (left half, right half): add --sbs".to_string()
        }
        (Reading::Stacked, None) => format!(
            "it looks like one picture, not a stacked pair; {}",
            two_files()
        ),
        (Reading::SideBySide, Some(_)) => {
            "it looks stacked (left eye on top): leave out --sbs".to_string()
        }
        (Reading::SideBySide, None) => format!(
            "it looks like one picture, not a side-by-side pair; {}",
            two_files()
        ),
        (Reading::Eyes, _) => {
            "check that --left and --right are the two eyes of one pair".to_string()
        }
    };
    let what = match reading {
        Reading::Stacked => "its top and bottom halves",
        Reading::SideBySide => "its left and right halves",
        Reading::Eyes => "the two images",
    };
    bail!(
        "{}: {what} do not look like two views of one scene ({score}); {advice} (or --no-pair-check to run anyway)",
        path.display()
    )
}
