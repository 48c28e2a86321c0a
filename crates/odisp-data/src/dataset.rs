//! Dataset folders.
//!
//! **VOC layout** (what odisp writes):
//! ```text
//! DIR/JPEGImages/NAME.png|jpg     stacked stereo images (left on top)
//! DIR/Annotations/NAME.xml        extended Pascal VOC
//! DIR/ImageSets/Main/{train,val,test}.txt   one NAME per line
//! DIR/Disparity/NAME.png          optional dense left-eye disparity, KITTI 16-bit encoding
//! DIR/Calibration/NAME.json       optional {"focal_px", "baseline_m"} for distance
//! ```
//! **Flat layout** (labelImg's default): each image beside its same-named `.xml`, and optionally
//! `NAME.calib.json` (its rig, as in `Calibration/`).

use crate::error::{invalid, io, Result};
use crate::voc::{self, Annotation, Loaded};
use odisp_core::calib::Calibration;
use odisp_core::dispmap::DispMap;
use odisp_core::metrics::GtObject;
use odisp_core::stereo::is_image_file;
use odisp_core::stereo::{load_rgb, StereoPair};
use rayon::prelude::*;
use serde::Serialize;
use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

pub use odisp_core::stereo::IMAGE_EXTENSIONS;
pub const SPLITS: [&str; 3] = ["train", "val", "test"];

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Layout {
    Voc,
    Flat,
}

/// One image of a dataset and the files that belong to it.
#[derive(Debug, Clone, PartialEq)]
pub struct Item {
    pub id: String,
    pub image: PathBuf,
    pub annotation: Option<PathBuf>,
    pub disparity: Option<PathBuf>,
    pub calibration: Option<PathBuf>,
}

/// A dataset folder in either layout.
#[derive(Debug, Clone)]
pub struct Dataset {
    pub root: PathBuf,
    pub layout: Layout,
    pub items: Vec<Item>,
    /// Split name -> ids, as listed in `ImageSets/Main/*.txt` (VOC layout only).
    pub splits: BTreeMap<String, Vec<String>>,
}

/// A loaded sample.
#[derive(Debug, Clone)]
pub struct Sample {
    pub id: String,
    pub pair: StereoPair,
    pub annotation: Option<Loaded>,
    pub dense: Option<DispMap>,
    pub calibration: Option<Calibration>,
}

fn stem(p: &Path) -> String {
    p.file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default()
}

fn existing(p: PathBuf) -> Option<PathBuf> {
    p.is_file().then_some(p)
}

fn sorted_files(dir: &Path) -> Result<Vec<PathBuf>> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(dir)
        .map_err(io(dir))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.is_file())
        .collect();
    v.sort();
    Ok(v)
}

impl Dataset {
    /// Open a dataset folder, detecting its layout.
    pub fn open(root: &Path) -> Result<Dataset> {
        if !root.is_dir() {
            return Err(invalid(root, "not a folder (expected a dataset: JPEGImages/ + Annotations/, or images beside .xml files)"));
        }
        let jpeg = root.join("JPEGImages");
        if jpeg.is_dir() {
            let mut items = Vec::new();
            let mut seen = BTreeSet::new();
            for p in sorted_files(&jpeg)?
                .into_iter()
                .filter(|p| is_image_file(p))
            {
                let id = stem(&p);
                if !seen.insert(id.clone()) {
                    return Err(invalid(
                        &p,
                        format!(
                            "a second image named `{id}` (ids must be unique across extensions)"
                        ),
                    ));
                }
                items.push(Item {
                    annotation: existing(root.join("Annotations").join(format!("{id}.xml"))),
                    disparity: existing(root.join("Disparity").join(format!("{id}.png"))),
                    calibration: existing(root.join("Calibration").join(format!("{id}.json"))),
                    image: p,
                    id,
                });
            }
            let mut splits = BTreeMap::new();
            let sets = root.join("ImageSets").join("Main");
            if sets.is_dir() {
                for p in sorted_files(&sets)? {
                    if p.extension().and_then(|e| e.to_str()) != Some("txt") {
                        continue;
                    }
                    let text = std::fs::read_to_string(&p).map_err(io(&p))?;
                    let ids = text
                        .lines()
                        .filter_map(|l| l.split_whitespace().next())
                        .map(str::to_string)
                        .collect();
                    splits.insert(stem(&p), ids);
                }
            }
            Ok(Dataset {
                root: root.to_path_buf(),
                layout: Layout::Voc,
                items,
                splits,
            })
        } else {
            let items: Vec<Item> = sorted_files(root)?
                .into_iter()
                .filter(|p| is_image_file(p))
                .map(|p| {
                    let id = stem(&p);
                    Item {
                        annotation: existing(p.with_extension("xml")),
                        disparity: None,
                        calibration: existing(root.join(format!("{id}.calib.json"))),
                        image: p,
                        id,
                    }
                })
                .collect();
            if items.is_empty() {
                return Err(invalid(root, "holds no images: expected JPEGImages/ (VOC layout) or .png/.jpg files beside their .xml annotations (flat layout)"));
            }
            Ok(Dataset {
                root: root.to_path_buf(),
                layout: Layout::Flat,
                items,
                splits: BTreeMap::new(),
            })
        }
    }

    /// The splits and their sizes for messages: `train 450, val 0, test 120`, or `none (a flat
    /// folder: `all` is every image)`.
    pub fn describe_splits(&self) -> String {
        if self.splits.is_empty() {
            return "none (a flat folder: `all` is every image)".to_string();
        }
        self.splits
            .iter()
            .map(|(k, v)| format!("{k} {}", v.len()))
            .collect::<Vec<_>>()
            .join(", ")
    }

    /// The items of a split; `all` (or a dataset without split files) gives every item.
    pub fn split(&self, name: &str) -> Result<Vec<&Item>> {
        if name == "all" {
            return Ok(self.items.iter().collect());
        }
        let Some(ids) = self.splits.get(name) else {
            if self.splits.is_empty() {
                return Err(invalid(&self.root, format!("has no split files (ImageSets/Main/{name}.txt); the split `all` takes every image (`--split all` in eval, `--train-split all` in train)")));
            }
            let have: Vec<&str> = self.splits.keys().map(String::as_str).collect();
            return Err(invalid(
                &self.root,
                format!("has no split `{name}`; available: {}, all", have.join(", ")),
            ));
        };
        let by_id: BTreeMap<&str, &Item> = self.items.iter().map(|i| (i.id.as_str(), i)).collect();
        ids.iter()
            .map(|id| {
                by_id.get(id.as_str()).copied().ok_or_else(|| {
                    invalid(
                        &self.root.join("ImageSets/Main").join(format!("{name}.txt")),
                        format!("lists `{id}`, which has no image in JPEGImages/"),
                    )
                })
            })
            .collect()
    }
}

impl Item {
    pub fn load_annotation(&self) -> Result<Option<Loaded>> {
        self.annotation.as_deref().map(voc::read).transpose()
    }

    pub fn load_dense(&self) -> Result<Option<DispMap>> {
        Ok(self.disparity.as_deref().map(DispMap::load).transpose()?)
    }

    /// Load image, annotation, dense map and calibration, checking that their sizes agree.
    /// Error unless the annotation's `<size>` is the stacked size of an eye of `eye_w x eye_h`.
    pub fn check_annotation_size(&self, a: &Annotation, eye_w: u32, eye_h: u32) -> Result<()> {
        match &self.annotation {
            Some(p) if (a.width, a.height) != (eye_w, 2 * eye_h) => Err(invalid(
                p,
                format!(
                    "<size> is {}x{} but the image {} is {eye_w}x{}",
                    a.width,
                    a.height,
                    self.image.display(),
                    2 * eye_h
                ),
            )),
            _ => Ok(()),
        }
    }

    /// Error unless the dense map has the left eye's size `eye_w x eye_h`.
    pub fn check_dense_size(&self, d: &DispMap, eye_w: u32, eye_h: u32) -> Result<()> {
        match &self.disparity {
            Some(p) if (d.width, d.height) != (eye_w, eye_h) => Err(invalid(
                p,
                format!(
                    "disparity map is {}x{}, expected the left eye's size {eye_w}x{eye_h}",
                    d.width, d.height
                ),
            )),
            _ => Ok(()),
        }
    }

    pub fn load(&self) -> Result<Sample> {
        let pair = StereoPair::load_stacked(&self.image)?;
        let (w, h) = (pair.width(), pair.height());
        let annotation = self.load_annotation()?;
        if let Some(a) = &annotation {
            self.check_annotation_size(&a.annotation, w, h)?;
        }
        let dense = self.load_dense()?;
        if let Some(d) = &dense {
            self.check_dense_size(d, w, h)?;
        }
        let calibration = self
            .calibration
            .as_deref()
            .map(Calibration::load_json)
            .transpose()?;
        Ok(Sample {
            id: self.id.clone(),
            pair,
            annotation,
            dense,
            calibration,
        })
    }
}

/// Ground truth of an annotation, as the metrics need it.
pub fn ground_truth(a: &Annotation) -> Vec<GtObject> {
    a.objects
        .iter()
        .map(|o| GtObject {
            class: o.name.clone(),
            left: o.left,
            right: o.right,
            dx: o.delta.map(|d| d.0),
            dy: o.delta.map(|d| d.1),
            difficult: o.difficult,
        })
        .collect()
}

/// What `odisp dataset check` found.
#[derive(Debug, Clone, Default, Serialize)]
pub struct CheckReport {
    pub root: PathBuf,
    pub layout: Option<Layout>,
    pub images: usize,
    pub annotated: usize,
    pub objects: usize,
    pub objects_with_disparity: usize,
    pub difficult: usize,
    pub per_class: BTreeMap<String, usize>,
    pub eye_sizes: BTreeMap<String, usize>,
    pub dx_range: Option<(f32, f32)>,
    pub dy_range: Option<(f32, f32)>,
    pub dense_maps: usize,
    pub dense_range: Option<(f32, f32)>,
    pub splits: BTreeMap<String, usize>,
    /// Errors: a file that cannot be used as it is. Each names the file.
    pub problems: Vec<String>,
    /// Findings that do not stop the data from being used.
    pub warnings: Vec<String>,
}

fn widen(r: &mut Option<(f32, f32)>, lo: f32, hi: f32) {
    *r = Some(match *r {
        None => (lo, hi),
        Some((a, b)) => (a.min(lo), b.max(hi)),
    });
}

struct ItemFindings {
    eye: Option<(u32, u32)>,
    annotation: Option<Annotation>,
    dense_range: Option<Option<(f32, f32)>>,
    problems: Vec<String>,
    warnings: Vec<String>,
}

fn check_item(item: &Item) -> ItemFindings {
    let mut f = ItemFindings {
        eye: None,
        annotation: None,
        dense_range: None,
        problems: vec![],
        warnings: vec![],
    };
    match load_rgb(&item.image) {
        Err(e) => f.problems.push(e.to_string()),
        Ok(img) => {
            if img.height() % 2 != 0 {
                f.problems.push(format!("{}: stacked image height {} is odd (expected left eye on top of right eye, even height)", item.image.display(), img.height()));
            } else {
                f.eye = Some((img.width(), img.height() / 2));
            }
        }
    }
    match item.load_annotation() {
        Err(e) => f.problems.push(e.to_string()),
        Ok(None) => {}
        Ok(Some(l)) => {
            f.warnings.extend(l.warnings);
            if let Some((w, h)) = f.eye {
                if let Err(e) = item.check_annotation_size(&l.annotation, w, h) {
                    f.problems.push(e.to_string());
                }
            }
            f.annotation = Some(l.annotation);
        }
    }
    if let Some(p) = &item.disparity {
        match DispMap::load(p) {
            Err(e) => f.problems.push(e.to_string()),
            Ok(d) => {
                if let Some((w, h)) = f.eye {
                    if let Err(e) = item.check_dense_size(&d, w, h) {
                        f.problems.push(e.to_string());
                    }
                }
                f.dense_range = Some(d.range());
            }
        }
    }
    if let Some(p) = &item.calibration {
        if let Err(e) = Calibration::load_json(p) {
            f.problems.push(e.to_string());
        }
    }
    f
}

/// One line on the annotation warnings met while reading a dataset's files for a run: how many,
/// the first, and the command that lists them all; `None` without warnings.
pub fn warnings_note(warnings: &[String], root: &Path) -> Option<String> {
    let first = warnings.first()?;
    let n = warnings.len();
    Some(format!(
        "{n} annotation warning{} (first: {first}); `odisp dataset check {}` lists {}",
        if n == 1 { "" } else { "s" },
        root.display(),
        if n == 1 { "it" } else { "them all" }
    ))
}

/// Validate every file of a dataset. `tick` is called once per image (for a progress bar).
pub fn check(ds: &Dataset, tick: &(dyn Fn() + Sync)) -> CheckReport {
    let mut r = CheckReport {
        root: ds.root.clone(),
        layout: Some(ds.layout),
        images: ds.items.len(),
        ..Default::default()
    };
    let findings: Vec<ItemFindings> = ds
        .items
        .par_iter()
        .map(|it| {
            let f = check_item(it);
            tick();
            f
        })
        .collect();
    for f in findings {
        r.problems.extend(f.problems);
        r.warnings.extend(f.warnings);
        if let Some((w, h)) = f.eye {
            *r.eye_sizes.entry(format!("{w}x{h}")).or_default() += 1;
        }
        if let Some(dr) = f.dense_range {
            r.dense_maps += 1;
            if let Some((lo, hi)) = dr {
                widen(&mut r.dense_range, lo, hi);
            }
        }
        if let Some(a) = f.annotation {
            r.annotated += 1;
            for o in &a.objects {
                r.objects += 1;
                r.difficult += o.difficult as usize;
                *r.per_class.entry(o.name.clone()).or_default() += 1;
                if let Some((dx, dy)) = o.delta {
                    r.objects_with_disparity += 1;
                    widen(&mut r.dx_range, dx, dx);
                    widen(&mut r.dy_range, dy, dy);
                }
            }
        }
    }
    let ids: BTreeSet<&str> = ds.items.iter().map(|i| i.id.as_str()).collect();
    if ds.layout == Layout::Flat {
        let xmls = std::fs::read_dir(&ds.root)
            .map(|rd| {
                rd.filter_map(|e| e.ok().map(|e| e.path()))
                    .filter(|p| p.extension().and_then(|e| e.to_str()) == Some("xml"))
                    .filter(|p| !ids.contains(stem(p).as_str()))
                    .count()
            })
            .unwrap_or(0);
        if xmls > 0 {
            r.warnings.push(format!(
                "{}: {xmls} .xml files have no image beside them",
                ds.root.display()
            ));
        }
    } else {
        let ann = ds.root.join("Annotations");
        if let Ok(files) = sorted_files(&ann) {
            for p in files
                .iter()
                .filter(|p| p.extension().and_then(|e| e.to_str()) == Some("xml"))
            {
                if !ids.contains(stem(p).as_str()) {
                    r.problems.push(format!(
                        "{}: annotation without an image in JPEGImages/",
                        p.display()
                    ));
                }
            }
        }
        let mut seen: BTreeMap<&str, &str> = BTreeMap::new();
        for (name, list) in &ds.splits {
            r.splits.insert(name.clone(), list.len());
            let file = ds.root.join("ImageSets/Main").join(format!("{name}.txt"));
            for id in list {
                if !ids.contains(id.as_str()) {
                    r.problems.push(format!(
                        "{}: lists `{id}`, which has no image in JPEGImages/",
                        file.display()
                    ));
                }
                if SPLITS.contains(&name.as_str()) {
                    if let Some(other) = seen.insert(id, name) {
                        if other != name {
                            r.problems.push(format!("{}: `{id}` is also in split `{other}` (train, val and test must not overlap)", file.display()));
                        }
                    }
                }
            }
        }
        if ds.splits.is_empty() {
            let sets = ds.root.join("ImageSets/Main");
            if sets.is_dir() {
                // the folder the writers create first and fill last: a run that stopped halfway
                r.problems.push(format!(
                    "{}: holds no split files (train.txt, val.txt, test.txt): an import or synth run that wrote this dataset stopped before its end; run it again, or remove ImageSets/ to use every image",
                    sets.display()
                ));
            } else {
                r.warnings.push(format!(
                    "{}: no ImageSets/Main/*.txt split files (`--split all` in eval and `--train-split all` in train take every image)",
                    ds.root.display()
                ));
            }
        }
        let unannotated = ds.items.iter().filter(|i| i.annotation.is_none()).count();
        if unannotated > 0 && unannotated < ds.items.len() {
            let first = ds.items.iter().find(|i| i.annotation.is_none()).unwrap();
            r.warnings.push(format!(
                "{}: {unannotated} of {} images have no annotation in Annotations/ (first: {}); they count as images without objects",
                ds.root.display(),
                ds.items.len(),
                first.image.display()
            ));
        }
    }
    r
}

/// Writes a dataset in the VOC layout; refuses to touch a non-empty folder unless `overwrite`.
///
/// Everything is written into a hidden staging folder beside the target
/// (`.NAME.writing-PID`) and moved into place by [`DatasetWriter::commit`], so a run that fails
/// (a broken input file, a full disk) leaves no half dataset behind: dropping an uncommitted
/// writer removes the staging folder. With `overwrite`, the new files replace same-named ones in
/// the existing folder and its other files stay.
pub struct DatasetWriter {
    /// Where files are written now: the staging folder until the commit.
    pub root: PathBuf,
    target: PathBuf,
    committed: bool,
}

/// The staging folder of a dataset being written to `target`.
fn staging_dir(target: &Path) -> PathBuf {
    let name = target
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "dataset".into());
    let parent = target.parent().filter(|p| !p.as_os_str().is_empty());
    let dir = format!(".{name}.writing-{}", std::process::id());
    match parent {
        Some(p) => p.join(dir),
        None => PathBuf::from(dir),
    }
}

/// Move every file under `from` into the same place under `to` (replacing same-named files),
/// creating folders as needed.
fn merge_into(from: &Path, to: &Path) -> Result<()> {
    std::fs::create_dir_all(to).map_err(io(to))?;
    for e in std::fs::read_dir(from).map_err(io(from))? {
        let e = e.map_err(io(from))?;
        let (src, dst) = (e.path(), to.join(e.file_name()));
        if e.file_type().map_err(io(&src))?.is_dir() {
            merge_into(&src, &dst)?;
        } else {
            std::fs::rename(&src, &dst).map_err(io(&dst))?;
        }
    }
    Ok(())
}

impl DatasetWriter {
    pub fn create(root: &Path, overwrite: bool) -> Result<Self> {
        if root.exists() {
            if !root.is_dir() {
                return Err(invalid(
                    root,
                    "exists and is not a folder; choose another --out",
                ));
            }
            let non_empty = std::fs::read_dir(root).map_err(io(root))?.next().is_some();
            if non_empty && !overwrite {
                return Err(invalid(root, "exists and is not empty; choose another --out or pass --force to write into it"));
            }
        }
        let staging = staging_dir(root);
        if staging.exists() {
            std::fs::remove_dir_all(&staging).map_err(io(&staging))?;
        }
        for sub in ["JPEGImages", "Annotations", "ImageSets/Main"] {
            let d = staging.join(sub);
            std::fs::create_dir_all(&d).map_err(io(&d))?;
        }
        Ok(DatasetWriter {
            root: staging,
            target: root.to_path_buf(),
            committed: false,
        })
    }

    /// The folder the dataset will be in once committed.
    pub fn target(&self) -> &Path {
        &self.target
    }

    /// Move the written dataset into place: a rename when the target does not exist or is empty,
    /// else (with `overwrite`) file by file over the existing folder.
    pub fn commit(mut self) -> Result<()> {
        let t = self.target.clone();
        let empty = t.is_dir() && std::fs::read_dir(&t).map_err(io(&t))?.next().is_none();
        if empty {
            std::fs::remove_dir(&t).map_err(io(&t))?;
        }
        if !t.exists() {
            std::fs::rename(&self.root, &t).map_err(io(&t))?;
        } else {
            merge_into(&self.root, &t)?;
            std::fs::remove_dir_all(&self.root).map_err(io(&self.root))?;
        }
        self.committed = true;
        Ok(())
    }

    pub fn image_path(&self, id: &str, ext: &str) -> PathBuf {
        self.root.join("JPEGImages").join(format!("{id}.{ext}"))
    }

    pub fn write_annotation(&self, id: &str, a: &Annotation) -> Result<()> {
        voc::write(a, &self.root.join("Annotations").join(format!("{id}.xml")))
    }

    pub fn write_dense(&self, id: &str, d: &DispMap) -> Result<()> {
        let dir = self.root.join("Disparity");
        std::fs::create_dir_all(&dir).map_err(io(&dir))?;
        Ok(d.save(&dir.join(format!("{id}.png")))?)
    }

    pub fn write_calibration(&self, id: &str, c: &Calibration) -> Result<()> {
        self.write_calibration_of_rig(id, c, None)
    }

    /// The calibration of an image taken with a named rig (see [`Calibration::save_json_of_rig`]).
    pub fn write_calibration_of_rig(
        &self,
        id: &str,
        c: &Calibration,
        rig: Option<&str>,
    ) -> Result<()> {
        let dir = self.root.join("Calibration");
        std::fs::create_dir_all(&dir).map_err(io(&dir))?;
        Ok(c.save_json_of_rig(&dir.join(format!("{id}.json")), rig)?)
    }

    /// Write train/val/test splits of `ids` (in order) with the given fractions; returns the sizes.
    pub fn write_splits(&self, ids: &[String], val: f64, test: f64) -> Result<[usize; 3]> {
        let parts = split_ids(ids, val, test);
        for (name, part) in SPLITS.iter().zip(&parts) {
            self.write_split(name, part)?;
        }
        Ok(parts.map(|p| p.len()))
    }

    pub fn write_split(&self, name: &str, ids: &[String]) -> Result<()> {
        let p = self.root.join("ImageSets/Main").join(format!("{name}.txt"));
        let mut text = ids.join("\n");
        if !text.is_empty() {
            text.push('\n');
        }
        std::fs::write(&p, text).map_err(io(&p))
    }
}

impl Drop for DatasetWriter {
    /// An uncommitted writer (a failed run) removes what it staged.
    fn drop(&mut self) {
        if !self.committed {
            let _ = std::fs::remove_dir_all(&self.root);
        }
    }
}

/// Deterministic split of ids into train/val/test by fractions (`val`, `test`), in the given order.
pub fn split_ids(ids: &[String], val: f64, test: f64) -> [Vec<String>; 3] {
    let n = ids.len();
    let n_test = ((n as f64) * test).round() as usize;
    let n_val = ((n as f64) * val).round() as usize;
    let n_train = n.saturating_sub(n_test + n_val);
    [
        ids[..n_train].to_vec(),
        ids[n_train..(n_train + n_val).min(n)].to_vec(),
        ids[(n_train + n_val).min(n)..].to_vec(),
    ]
}
