//! `odisp dataset rig`: one calibration file per image of a dataset, from the rig flags.

use crate::rig::RigArgs;
use anyhow::{bail, Context, Result};
use odisp_data::dataset::{Dataset, Item, Layout};
use std::path::{Path, PathBuf};
use std::process::ExitCode;

/// Where an item's calibration goes: `Calibration/ID.json` in the VOC layout, `ID.calib.json`
/// beside the image in a flat folder (where `Dataset::open` and `odisp detect` read it).
pub fn calibration_path(ds: &Dataset, item: &Item) -> PathBuf {
    match ds.layout {
        Layout::Voc => ds
            .root
            .join("Calibration")
            .join(format!("{}.json", item.id)),
        Layout::Flat => ds.root.join(format!("{}.calib.json", item.id)),
    }
}

/// The steps: the dataset and the flags checked, the files that exist refused (unless `force`),
/// then one file per image at that image's eye width.
pub fn run(dir: &Path, rig: &RigArgs, name: Option<&str>, force: bool) -> Result<ExitCode> {
    rig.check()?;
    if rig.calib.is_none() && rig.focal.is_none() {
        bail!("odisp dataset rig needs the rig: --focal F --baseline B (F in pixels at the images' per-eye width, B in metres), or --calib FILE");
    }
    if name.is_some_and(|n| n.trim().is_empty()) {
        bail!("--name: expected a rig name, got an empty one");
    }
    let ds = Dataset::open(dir)?;
    let paths: Vec<PathBuf> = ds
        .items
        .iter()
        .map(|it| calibration_path(&ds, it))
        .collect();
    let existing: Vec<&PathBuf> = paths.iter().filter(|p| p.exists()).collect();
    if !existing.is_empty() && !force {
        bail!(
            "{} of {} images already have a calibration file (e.g. {}); --force replaces them",
            existing.len(),
            paths.len(),
            existing[0].display()
        );
    }
    if ds.layout == Layout::Voc {
        let d = ds.root.join("Calibration");
        std::fs::create_dir_all(&d).with_context(|| d.display().to_string())?;
    }
    let mut first = None;
    for (it, path) in ds.items.iter().zip(&paths) {
        let (w, _) = image::image_dimensions(&it.image)
            .with_context(|| format!("{}: reading its size", it.image.display()))?;
        let mut c = rig.given(w)?.expect("the flags give a rig (checked above)");
        c.image_width = Some(w);
        c.save_json_of_rig(path, name)?;
        first.get_or_insert((c, w));
    }
    if let Some((c, w)) = first {
        println!(
            "wrote {} calibration file{} ({}: focal {:.2} px at {w} px per eye, baseline {} m{})",
            paths.len(),
            if paths.len() == 1 { "" } else { "s" },
            match ds.layout {
                Layout::Voc => "Calibration/NAME.json",
                Layout::Flat => "NAME.calib.json beside each image",
            },
            c.focal_px,
            c.baseline_m,
            name.map_or(String::new(), |n| format!(", rig {n}"))
        );
    }
    Ok(ExitCode::SUCCESS)
}
