//! The folder being labelled: which images it holds, where each one's annotation lives, and safe,
//! conflict-checked reading and writing of those annotations.
//!
//! Every file the server touches is found through [`Store::entry`] by image id (never by a path
//! taken from a request) and checked to resolve, symlinks followed, to a place inside the folder.
//! Saving is atomic (temporary file, then rename, by [`odisp_data::voc::write`]) and refused when
//! the file on disk is not the version the client loaded ([`version_of`]).

use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex, RwLock};

use odisp_core::disparity::{object_disparity, EdgeTolerance, ObjectDisparity};
use odisp_core::zncc::Luma;
use odisp_core::BBox;
use odisp_data::dataset::{Dataset, Layout};
use odisp_data::voc::{self, Annotation, ObjectPair};

use crate::propose::{self, Proposal, ProposeConfig};

/// Classes offered when neither `--classes` nor existing annotations name any.
pub const DEFAULT_CLASSES: [&str; 4] = ["car", "cyclist", "pedestrian", "truck"];

/// Why a request could not be served; each maps to one HTTP status.
#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    /// The request itself is wrong (400).
    #[error("{0}")]
    BadRequest(String),
    /// No such image (404).
    #[error("{0}")]
    NotFound(String),
    /// A path that resolves outside the folder (403).
    #[error("{0}")]
    Forbidden(String),
    /// The file changed on disk since the client loaded it (409).
    #[error("{message}")]
    Conflict {
        message: String,
        /// What is on disk now, so that the page can show it.
        disk: Box<Option<Annotation>>,
        disk_version: String,
    },
    /// Well-formed but invalid content (422).
    #[error("{0}")]
    Invalid(String),
    /// Reading or writing failed (500).
    #[error("{0}")]
    Io(String),
}

pub type Result<T, E = StoreError> = std::result::Result<T, E>;

/// One image of the folder.
#[derive(Debug, Clone)]
pub struct Entry {
    pub id: String,
    pub image: PathBuf,
    /// Where its annotation is (or will be written).
    pub annotation: PathBuf,
}

/// The labelling state of an image, as the file list shows it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum State {
    /// No annotation file, or one without objects.
    None,
    Labelled,
    Verified,
    /// The annotation file cannot be read.
    Broken,
}

/// A summary line of the file list.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Listed {
    pub id: String,
    pub state: State,
    pub objects: usize,
    /// Objects still waiting for a right box (plain labelImg boxes).
    pub pending: usize,
}

/// An annotation as loaded, with the version to send back when saving.
#[derive(Debug, Clone)]
pub struct LoadedAnnotation {
    pub entry: Entry,
    pub eye_width: u32,
    pub eye_height: u32,
    pub annotation: Annotation,
    /// [`version_of`] the file's bytes, or `"none"` when there is no file yet.
    pub version: String,
    pub warnings: Vec<String>,
}

/// One object as the client sends it for saving (per-eye coordinates; right in the right eye's).
#[derive(Debug, Clone)]
pub struct ObjectInput {
    pub name: String,
    pub pose: Option<String>,
    pub truncated: bool,
    pub difficult: bool,
    pub left: BBox,
    pub right: Option<BBox>,
}

/// The version tag of a file's contents: FNV-1a 64 of the bytes and their length.
pub fn version_of(bytes: &[u8]) -> String {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for &b in bytes {
        h ^= b as u64;
        h = h.wrapping_mul(0x0100_0000_01b3);
    }
    format!("{h:016x}-{}", bytes.len())
}

/// Reject ids that could name anything but a plain file stem.
pub fn check_id(id: &str) -> Result<()> {
    if id.is_empty()
        || id.contains(['/', '\\', '\0'])
        || id.contains("..")
        || id.starts_with('.')
        || Path::new(id).is_absolute()
    {
        return Err(StoreError::BadRequest(format!(
            "`{id}` is not an image id (ids are file names without folder or extension)"
        )));
    }
    Ok(())
}

/// The most classes the page may add (a label set, not an open-ended list: every request that
/// names an unknown class is answered with the list).
pub const MAX_CLASSES: usize = 1000;

/// Labelling settings.
#[derive(Debug, Clone)]
pub struct StoreConfig {
    /// Classes given with `--classes` (others found in the folder's annotations are added).
    pub classes: Vec<String>,
    pub propose: ProposeConfig,
}

impl Default for StoreConfig {
    fn default() -> Self {
        StoreConfig {
            classes: Vec::new(),
            propose: ProposeConfig::default(),
        }
    }
}

type GreyPair = Arc<(Luma, Luma)>;

/// The folder being labelled.
pub struct Store {
    root: PathBuf,
    layout: Layout,
    classes: RwLock<Vec<String>>,
    propose: ProposeConfig,
    /// Held from the version check to the rename, so that two saves of one file cannot both pass.
    write_lock: Mutex<()>,
    /// The grey eyes of the image proposed on last (proposals come in bursts on one image).
    grey: Mutex<Option<(String, GreyPair)>>,
}

fn io_err(path: &Path, e: impl std::fmt::Display) -> StoreError {
    StoreError::Io(format!("{}: {e}", path.display()))
}

impl Store {
    /// Open a dataset folder (VOC or flat layout, `docs/FORMAT.md`).
    pub fn open(dir: &Path, cfg: StoreConfig) -> Result<Store> {
        let root = dir.canonicalize().map_err(|e| io_err(dir, e))?;
        let ds = Dataset::open(&root).map_err(|e| StoreError::Invalid(e.to_string()))?;
        let store = Store {
            root,
            layout: ds.layout,
            classes: RwLock::new(Vec::new()),
            propose: cfg.propose,
            write_lock: Mutex::new(()),
            grey: Mutex::new(None),
        };
        // classes: the given ones, then any other name used in the folder, else the defaults
        let mut classes: Vec<String> = Vec::new();
        for c in cfg.classes {
            let c = c.trim().to_string();
            if !c.is_empty() && !classes.contains(&c) {
                classes.push(c);
            }
        }
        for e in store.entries()? {
            if let Ok(Some(a)) = store.read_annotation(&e) {
                for o in a.0.objects {
                    if !classes.contains(&o.name) {
                        classes.push(o.name);
                    }
                }
            }
        }
        if classes.is_empty() {
            classes = DEFAULT_CLASSES.iter().map(|s| s.to_string()).collect();
        }
        *store.classes.write().expect("classes lock") = classes;
        Ok(store)
    }

    pub fn root(&self) -> &Path {
        &self.root
    }

    pub fn layout(&self) -> Layout {
        self.layout
    }

    pub fn classes(&self) -> Vec<String> {
        self.classes.read().expect("classes lock").clone()
    }

    pub fn propose_config(&self) -> &ProposeConfig {
        &self.propose
    }

    /// Add a class explicitly (the page's "new class"). Returns the class list.
    pub fn add_class(&self, name: &str) -> Result<Vec<String>> {
        let name = name.trim();
        if name.is_empty() || name.len() > 64 || voc::unwritable_char(name).is_some() {
            return Err(StoreError::Invalid(format!(
                "`{}` is not a usable class name (1 to 64 printable characters)",
                name.escape_debug()
            )));
        }
        let mut c = self.classes.write().expect("classes lock");
        if !c.iter().any(|x| x == name) {
            if c.len() >= MAX_CLASSES {
                return Err(StoreError::Invalid(format!(
                    "the class list is full ({MAX_CLASSES} classes); `{}` was not added",
                    name.escape_debug()
                )));
            }
            c.push(name.to_string());
        }
        Ok(c.clone())
    }

    /// The folder's images, rescanned (images added while the tool runs appear).
    pub fn entries(&self) -> Result<Vec<Entry>> {
        let ds = Dataset::open(&self.root).map_err(|e| StoreError::Invalid(e.to_string()))?;
        Ok(ds
            .items
            .into_iter()
            .map(|it| {
                let annotation = match ds.layout {
                    Layout::Voc => self.root.join("Annotations").join(format!("{}.xml", it.id)),
                    Layout::Flat => it.image.with_extension("xml"),
                };
                Entry {
                    id: it.id,
                    image: it.image,
                    annotation,
                }
            })
            .collect())
    }

    /// The image `id`, its files checked to lie inside the folder.
    pub fn entry(&self, id: &str) -> Result<Entry> {
        check_id(id)?;
        let e = self
            .entries()?
            .into_iter()
            .find(|e| e.id == id)
            .ok_or_else(|| StoreError::NotFound(format!("no image `{id}` in this folder")))?;
        self.check_inside(&e.image)?;
        self.check_inside(&e.annotation)?;
        Ok(e)
    }

    /// Refuse a path that resolves (symlinks followed) outside the folder. A path that does not
    /// exist yet is judged by its folder.
    pub fn check_inside(&self, p: &Path) -> Result<()> {
        let resolved = if p.symlink_metadata().is_ok() {
            p.canonicalize().map_err(|e| {
                StoreError::Forbidden(format!("{}: cannot be resolved ({e})", p.display()))
            })?
        } else {
            match p.parent() {
                Some(dir) if dir.exists() => dir.canonicalize().map_err(|e| io_err(dir, e))?,
                // a folder still to be created (Annotations/) inside the root
                Some(dir) if dir.parent().is_some_and(|d| d == self.root) => self.root.clone(),
                _ => {
                    return Err(StoreError::Forbidden(format!(
                        "{}: outside the folder",
                        p.display()
                    )))
                }
            }
        };
        if resolved.starts_with(&self.root) {
            Ok(())
        } else {
            Err(StoreError::Forbidden(format!(
                "{} resolves outside the folder being labelled",
                p.display()
            )))
        }
    }

    /// The bytes of an image and its media type.
    pub fn image_bytes(&self, id: &str) -> Result<(Vec<u8>, &'static str)> {
        let e = self.entry(id)?;
        let bytes = std::fs::read(&e.image).map_err(|x| io_err(&e.image, x))?;
        let ext = e
            .image
            .extension()
            .and_then(|x| x.to_str())
            .unwrap_or("")
            .to_ascii_lowercase();
        let mime = match ext.as_str() {
            "png" => "image/png",
            "jpg" | "jpeg" => "image/jpeg",
            "bmp" => "image/bmp",
            "webp" => "image/webp",
            _ => "application/octet-stream",
        };
        Ok((bytes, mime))
    }

    fn eye_size(&self, e: &Entry) -> Result<(u32, u32)> {
        let (w, h) = image::image_dimensions(&e.image)
            .map_err(|x| StoreError::Invalid(format!("{}: {x}", e.image.display())))?;
        if h % 2 != 0 {
            return Err(StoreError::Invalid(format!(
                "{}: height {h} is odd; a stacked stereo image (left on top, right below) has an even height",
                e.image.display()
            )));
        }
        Ok((w, h / 2))
    }

    /// The annotation on disk, its version and reader warnings (`None`: no file).
    fn read_annotation(&self, e: &Entry) -> Result<Option<(Annotation, String, Vec<String>)>> {
        let bytes = match std::fs::read(&e.annotation) {
            Ok(b) => b,
            Err(x) if x.kind() == std::io::ErrorKind::NotFound => return Ok(None),
            Err(x) => return Err(io_err(&e.annotation, x)),
        };
        let version = version_of(&bytes);
        let text = String::from_utf8(bytes).map_err(|_| {
            StoreError::Invalid(format!("{}: not UTF-8 text", e.annotation.display()))
        })?;
        let loaded =
            voc::parse(&text, &e.annotation).map_err(|x| StoreError::Invalid(x.to_string()))?;
        Ok(Some((loaded.annotation, version, loaded.warnings)))
    }

    fn disk_version(&self, e: &Entry) -> Result<String> {
        match std::fs::read(&e.annotation) {
            Ok(b) => Ok(version_of(&b)),
            Err(x) if x.kind() == std::io::ErrorKind::NotFound => Ok("none".into()),
            Err(x) => Err(io_err(&e.annotation, x)),
        }
    }

    /// The file list with each image's state.
    pub fn list(&self) -> Result<Vec<Listed>> {
        Ok(self
            .entries()?
            .into_iter()
            .map(|e| match self.read_annotation(&e) {
                Ok(None) => Listed {
                    id: e.id,
                    state: State::None,
                    objects: 0,
                    pending: 0,
                },
                Ok(Some((a, _, _))) => Listed {
                    id: e.id,
                    state: if a.verified {
                        State::Verified
                    } else if a.objects.is_empty() {
                        State::None
                    } else {
                        State::Labelled
                    },
                    objects: a.objects.len(),
                    pending: a.objects.iter().filter(|o| o.right.is_none()).count(),
                },
                Err(_) => Listed {
                    id: e.id,
                    state: State::Broken,
                    objects: 0,
                    pending: 0,
                },
            })
            .collect())
    }

    /// A new, empty annotation for an image of `eye_w x eye_h` eyes.
    fn blank(&self, e: &Entry, eye_w: u32, eye_h: u32) -> Annotation {
        let name = e
            .image
            .file_name()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_default();
        let mut a = Annotation::new(&name, eye_w, eye_h);
        if self.layout == Layout::Flat {
            a.folder = String::new();
        }
        a
    }

    /// Load the annotation of `id` (an empty one when there is no file yet).
    pub fn load(&self, id: &str) -> Result<LoadedAnnotation> {
        let entry = self.entry(id)?;
        let (eye_width, eye_height) = self.eye_size(&entry)?;
        let (annotation, version, mut warnings) = match self.read_annotation(&entry)? {
            Some(x) => x,
            None => (
                self.blank(&entry, eye_width, eye_height),
                "none".to_string(),
                Vec::new(),
            ),
        };
        if annotation.width != eye_width || annotation.eye_height() != eye_height {
            warnings.push(format!(
                "the annotation says {}x{} (stacked) but the image is {}x{}; saving writes the image's size",
                annotation.width,
                annotation.height,
                eye_width,
                2 * eye_height
            ));
        }
        Ok(LoadedAnnotation {
            entry,
            eye_width,
            eye_height,
            annotation,
            version,
            warnings,
        })
    }

    /// Check one box of an `eye_w x eye_h` eye: finite, non-degenerate, inside the eye.
    fn check_box(b: &BBox, eye_w: u32, eye_h: u32, what: &str) -> Result<()> {
        let tol = 0.51;
        let vals = [b.x0, b.y0, b.x1, b.y1];
        if vals.iter().any(|v| !v.is_finite()) {
            return Err(StoreError::Invalid(format!(
                "{what}: coordinates must be numbers"
            )));
        }
        if b.width() < 1.0 || b.height() < 1.0 {
            return Err(StoreError::Invalid(format!(
                "{what}: [{}, {}, {}, {}] is degenerate (at least 1 px wide and tall, x0 < x1, y0 < y1)",
                b.x0, b.y0, b.x1, b.y1
            )));
        }
        if b.x0 < -tol || b.y0 < -tol || b.x1 > eye_w as f32 + tol || b.y1 > eye_h as f32 + tol {
            return Err(StoreError::Invalid(format!(
                "{what}: [{}, {}, {}, {}] leaves the {eye_w}x{eye_h} eye",
                b.x0, b.y0, b.x1, b.y1
            )));
        }
        Ok(())
    }

    /// Build the annotation to save from the client's objects (validated; disparities by the
    /// library's definition), keeping the other fields of `base`.
    pub fn build(
        &self,
        base: &LoadedAnnotation,
        objects: &[ObjectInput],
        verified: bool,
    ) -> Result<Annotation> {
        let (w, h) = (base.eye_width, base.eye_height);
        let classes = self.classes();
        let mut a = base.annotation.clone();
        a.width = w;
        a.height = 2 * h;
        a.verified = verified;
        a.objects.clear();
        for (i, o) in objects.iter().enumerate() {
            let n = i + 1;
            if !classes.iter().any(|c| *c == o.name) {
                return Err(StoreError::Invalid(format!(
                    "object {n}: class `{}` is not in the class list ({}); add it first",
                    o.name,
                    classes.join(", ")
                )));
            }
            Self::check_box(&o.left, w, h, &format!("object {n} ({}) left box", o.name))?;
            let clip = |b: &BBox| b.clip(w as f32, h as f32);
            let left = clip(&o.left);
            let mut p = match &o.right {
                Some(r) => {
                    Self::check_box(r, w, h, &format!("object {n} ({}) right box", o.name))?;
                    ObjectPair::stereo(&o.name, left, clip(r), w, h, EdgeTolerance::default())
                }
                None => ObjectPair {
                    name: o.name.clone(),
                    pose: "Unspecified".into(),
                    truncated: false,
                    difficult: false,
                    left,
                    right: None,
                    delta: None,
                    no_disparity: false,
                },
            };
            p.pose = o.pose.clone().unwrap_or_else(|| "Unspecified".into());
            if let Some(c) = voc::unwritable_char(&p.pose) {
                return Err(StoreError::Invalid(format!(
                    "object {n} ({}): pose holds {}; XML files cannot hold it",
                    o.name,
                    voc::describe_char(c)
                )));
            }
            p.truncated = o.truncated;
            p.difficult = o.difficult;
            a.objects.push(p);
        }
        Ok(a)
    }

    /// Save `objects` as the annotation of `id` if the file on disk is still `version` (or
    /// `force`). Returns the saved annotation and its new version.
    pub fn save(
        &self,
        id: &str,
        version: &str,
        objects: &[ObjectInput],
        verified: bool,
        force: bool,
    ) -> Result<(Annotation, String)> {
        let base = match self.load(id) {
            Ok(b) => b,
            // an unreadable file on disk is only replaced when the user says so
            Err(StoreError::Invalid(_)) if force => {
                let entry = self.entry(id)?;
                let (w, h) = self.eye_size(&entry)?;
                LoadedAnnotation {
                    annotation: self.blank(&entry, w, h),
                    entry,
                    eye_width: w,
                    eye_height: h,
                    version: String::new(),
                    warnings: Vec::new(),
                }
            }
            Err(e) => return Err(e),
        };
        let a = self.build(&base, objects, verified)?;
        let _guard = self.write_lock.lock().unwrap_or_else(|p| p.into_inner());
        let now = self.disk_version(&base.entry)?;
        if now != version && !force {
            let disk = self
                .read_annotation(&base.entry)
                .ok()
                .flatten()
                .map(|x| x.0);
            return Err(StoreError::Conflict {
                message: format!(
                    "{} changed on disk since this page loaded it (someone else saved it?); reload it, or overwrite it on purpose",
                    base.entry.annotation.display()
                ),
                disk: Box::new(disk),
                disk_version: now,
            });
        }
        if let Some(dir) = base.entry.annotation.parent() {
            std::fs::create_dir_all(dir).map_err(|e| io_err(dir, e))?;
        }
        self.check_inside(&base.entry.annotation)?;
        voc::write(&a, &base.entry.annotation).map_err(|e| StoreError::Io(e.to_string()))?;
        let v = self.disk_version(&base.entry)?;
        Ok((a, v))
    }

    fn grey_pair(&self, id: &str) -> Result<GreyPair> {
        if let Some((cached, g)) = self.grey.lock().expect("grey cache").as_ref() {
            if cached == id {
                return Ok(g.clone());
            }
        }
        let e = self.entry(id)?;
        let pair = odisp_core::stereo::StereoPair::load_stacked(&e.image)
            .map_err(|x| StoreError::Invalid(x.to_string()))?;
        let g: GreyPair = Arc::new((propose::to_grey(&pair.left), propose::to_grey(&pair.right)));
        *self.grey.lock().expect("grey cache") = Some((id.to_string(), g.clone()));
        Ok(g)
    }

    /// Propose the right box of `left` in image `id`.
    pub fn propose(&self, id: &str, left: &BBox, max_disparity: Option<u32>) -> Result<Proposal> {
        let g = self.grey_pair(id)?;
        let (w, h) = (g.0.width as u32, g.0.height as u32);
        Self::check_box(left, w, h, "left box")?;
        let mut cfg = self.propose.clone();
        if let Some(m) = max_disparity {
            // a disparity beyond the eye's width leaves nothing to match, and the search costs
            // memory and time in proportion to it
            if m > w {
                return Err(StoreError::Invalid(format!(
                    "max_disparity {m}: expected at most the eye width ({w} px)"
                )));
            }
            cfg.max_disparity = m;
        }
        propose::propose(&g.0, &g.1, left, &cfg).ok_or_else(|| {
            StoreError::Invalid(
                "no right box found: the box is too small to match, or no shift keeps half of it inside the right eye".into(),
            )
        })
    }
}

/// The object disparity of a box pair by the library's definition (edge rules included).
pub fn disparity(left: &BBox, right: &BBox, eye_w: u32, eye_h: u32) -> ObjectDisparity {
    object_disparity(
        left,
        right,
        eye_w as f32,
        eye_h as f32,
        EdgeTolerance::default(),
    )
}
