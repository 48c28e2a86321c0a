//! Extended Pascal VOC annotations, as labelImg writes them plus the paper's stereo elements.
//!
//! labelImg elements: `folder`, `filename`, `path`, `source/database`, `size` (of the *stacked*
//! image), `segmented`, and per `object`: `name`, `pose`, `truncated`, `difficult`, `bndbox`.
//! Stereo extension per object: `bndbox2`, the right box in the stacked image's coordinates (its y
//! values lie in the bottom half), and `delta` with `dx`, `dy` in per-eye pixels.
//!
//! VOC coordinates are 1-based inclusive pixel indices; internally boxes are continuous 0-based
//! (`x0 = xmin - 1`, `x1 = xmax`). Decimal coordinates are accepted; integral values are written
//! as integers, others with up to two decimals. See `docs/FORMAT.md`.

use crate::error::{invalid, io, DataError, Result};
use odisp_core::disparity::{object_disparity, EdgeTolerance};
use odisp_core::BBox;
use quick_xml::escape::escape;
use serde::Deserialize;
use std::path::Path;

/// Tolerance (px) for a box to be "inside" the image or its half.
const INSIDE_TOL: f32 = 0.01;
/// A `delta` further than this from the boxes' object disparity is reported.
pub const DELTA_TOL: f32 = 0.5;

/// One annotated object: a left box and, for stereo annotations, a right box and its disparity.
#[derive(Debug, Clone, PartialEq)]
pub struct ObjectPair {
    pub name: String,
    pub pose: String,
    pub truncated: bool,
    pub difficult: bool,
    /// Left-eye box, per-eye 0-based continuous coordinates.
    pub left: BBox,
    /// Right-eye box in the right eye's own coordinates; `None` for plain VOC objects.
    pub right: Option<BBox>,
    /// Object disparity `(dx, dy)`; present exactly when `right` is.
    pub delta: Option<(f32, f32)>,
    /// The annotation says the pair cannot show this object's disparity (`<disparity>unknown
    /// </disparity>`: hidden in the right eye, say): no right box on purpose, so reading it warns
    /// of nothing. Only without `right`.
    pub no_disparity: bool,
}

impl ObjectPair {
    /// A stereo object whose delta is computed from its boxes by the paper's definition.
    pub fn stereo(
        name: &str,
        left: BBox,
        right: BBox,
        eye_w: u32,
        eye_h: u32,
        tol: EdgeTolerance,
    ) -> Self {
        let d = object_disparity(&left, &right, eye_w as f32, eye_h as f32, tol);
        ObjectPair {
            name: name.into(),
            pose: "Unspecified".into(),
            truncated: false,
            difficult: false,
            left,
            right: Some(right),
            delta: Some((d.dx, d.dy)),
            no_disparity: false,
        }
    }
}

/// One annotation file.
#[derive(Debug, Clone, PartialEq)]
pub struct Annotation {
    pub folder: String,
    pub filename: String,
    pub path: Option<String>,
    pub database: String,
    /// Size of the stacked image: `height = 2 * eye height`.
    pub width: u32,
    pub height: u32,
    pub depth: u32,
    pub segmented: bool,
    /// labelImg's `verified="yes"` attribute on `<annotation>`: a person checked every box.
    pub verified: bool,
    pub objects: Vec<ObjectPair>,
}

impl Annotation {
    pub fn new(filename: &str, eye_w: u32, eye_h: u32) -> Self {
        Annotation {
            folder: "JPEGImages".into(),
            filename: filename.into(),
            path: None,
            database: "Unknown".into(),
            width: eye_w,
            height: 2 * eye_h,
            depth: 3,
            segmented: false,
            verified: false,
            objects: Vec::new(),
        }
    }
    pub fn eye_width(&self) -> u32 {
        self.width
    }
    pub fn eye_height(&self) -> u32 {
        self.height / 2
    }
    /// True when at least one object has a right box.
    pub fn is_stereo(&self) -> bool {
        self.objects.iter().any(|o| o.right.is_some())
    }
}

/// A parsed annotation and the non-fatal findings made while reading it.
#[derive(Debug, Clone, PartialEq)]
pub struct Loaded {
    pub annotation: Annotation,
    pub warnings: Vec<String>,
}

// ---- raw serde model: everything optional, validated by hand for good messages ----

#[derive(Deserialize)]
struct RawAnnotation {
    #[serde(rename = "@verified")]
    verified: Option<String>,
    folder: Option<String>,
    filename: Option<String>,
    path: Option<String>,
    source: Option<RawSource>,
    size: Option<RawSize>,
    segmented: Option<String>,
    #[serde(rename = "object", default)]
    objects: Vec<RawObject>,
}

#[derive(Deserialize)]
struct RawSource {
    database: Option<String>,
}

#[derive(Deserialize)]
struct RawSize {
    width: Option<String>,
    height: Option<String>,
    depth: Option<String>,
}

#[derive(Deserialize)]
struct RawObject {
    name: Option<String>,
    pose: Option<String>,
    truncated: Option<String>,
    difficult: Option<String>,
    bndbox: Option<RawBox>,
    bndbox2: Option<RawBox>,
    delta: Option<RawDelta>,
    disparity: Option<String>,
}

#[derive(Deserialize)]
struct RawBox {
    xmin: Option<String>,
    ymin: Option<String>,
    xmax: Option<String>,
    ymax: Option<String>,
}

#[derive(Deserialize)]
struct RawDelta {
    dx: Option<String>,
    dy: Option<String>,
}

fn flag(v: &Option<String>) -> bool {
    match v.as_deref().map(str::trim) {
        None | Some("") => false,
        Some(s) => s.parse::<f64>().map(|f| f > 0.0).unwrap_or(s == "true"),
    }
}

/// Read an annotation file.
pub fn read(path: &Path) -> Result<Loaded> {
    let text = std::fs::read_to_string(path).map_err(io(path))?;
    parse(&text, path)
}

/// What the element structure holds that the field-by-field reading does not see: the root
/// element's name, a second root element and `<object>`s nested in an `<object>` (both of which
/// that reading would skip without a word, so they are errors), and a `<!DOCTYPE>` inside the
/// document. Syntax errors are left to that reading.
fn check_structure(text: &str, path: &Path, warnings: &mut Vec<String>) -> Result<()> {
    use quick_xml::events::Event;
    let mut reader = quick_xml::Reader::from_str(text);
    let (mut depth, mut roots, mut objects) = (0usize, 0usize, 0usize);
    // the index of each open <object>, innermost last
    let mut open: Vec<usize> = Vec::new();
    loop {
        let (start, empty) = match reader.read_event() {
            Ok(Event::Start(e)) => (e.local_name().as_ref().to_vec(), false),
            Ok(Event::Empty(e)) => (e.local_name().as_ref().to_vec(), true),
            Ok(Event::End(e)) => {
                depth = depth.saturating_sub(1);
                if e.local_name().as_ref() == b"object" {
                    open.pop();
                }
                continue;
            }
            Ok(Event::DocType(_)) if roots > 0 => {
                // only allowed before the root; quick-xml's deserializer (0.37 to 0.39) also
                // panics on text, a DOCTYPE and text inside an element
                return Err(invalid(path, "a <!DOCTYPE> after the root element started: XML allows it only before <annotation>"));
            }
            Ok(Event::Eof) | Err(_) => return Ok(()),
            Ok(_) => continue,
        };
        let name = String::from_utf8_lossy(&start).into_owned();
        if depth == 0 {
            roots += 1;
            if roots == 2 {
                return Err(invalid(path, format!("a second root element <{name}> follows the first: a VOC file holds one <annotation>, and what the second holds would be ignored")));
            }
            if name != "annotation" {
                warnings.push(format!(
                    "{}: the root element is <{name}>, not <annotation>; read as an annotation",
                    path.display()
                ));
            }
        }
        if name == "object" {
            if depth == 1 {
                objects += 1;
            } else if let Some(outer) = open.last() {
                return Err(invalid(path, format!("object {outer} holds a nested <object>, which would be ignored: each <object> is a child of <annotation>")));
            }
            if !empty {
                open.push(objects.saturating_sub(1));
            }
        }
        if !empty {
            depth += 1;
        }
    }
}

/// The first character of a one-line text field (a class name, a pose) that a VOC file cannot
/// carry: a control character (tabs and newlines included) or one XML 1.0 does not allow
/// (U+FFFE, U+FFFF; the writer would leave it out, changing the text).
pub fn unwritable_char(text: &str) -> Option<char> {
    text.chars().find(|&c| c.is_control() || !is_xml_char(c))
}

/// `U+0000 (a control character)` or `U+FFFE (not allowed in XML)`, for messages.
pub fn describe_char(c: char) -> String {
    if c.is_control() {
        format!("the control character U+{:04X}", c as u32)
    } else {
        format!("U+{:04X}, which XML does not allow", c as u32)
    }
}

/// Parse annotation text; `path` only names the source in messages. The steps: the XML's
/// structure, the `<size>`, the `<filename>`, each object ([`read_object`]), and repeated
/// objects read once.
pub fn parse(text: &str, path: &Path) -> Result<Loaded> {
    let mut warnings = Vec::new();
    check_structure(text, path, &mut warnings)?;
    let raw: RawAnnotation = quick_xml::de::from_str(text)
        .map_err(|e| invalid(path, format!("not a valid Pascal VOC XML file: {e}")))?;
    let (width, height, depth) = read_size(raw.size.as_ref(), path)?;
    let frame = Frame {
        path,
        width,
        height,
        eye_h: height / 2,
    };
    let filename = read_filename(raw.filename, path, &mut warnings);
    let mut objects = Vec::with_capacity(raw.objects.len());
    let mut mono = 0usize;
    for (index, o) in raw.objects.into_iter().enumerate() {
        let (object, plain) = read_object(o, index, &frame, &mut warnings)?;
        mono += plain as usize;
        objects.push(object);
    }
    drop_repeats(&mut objects, path, &mut warnings);
    if mono > 0 {
        warnings.push(format!(
            "{}: {mono} of {} objects have no <bndbox2> (outside or hidden in the right eye, or plain VOC): they are trained on and scored without a disparity",
            path.display(),
            objects.len()
        ));
    }
    Ok(Loaded {
        annotation: Annotation {
            folder: raw.folder.unwrap_or_default().trim().to_string(),
            filename,
            path: raw
                .path
                .map(|p| p.trim().to_string())
                .filter(|p| !p.is_empty()),
            database: raw
                .source
                .and_then(|s| s.database)
                .map(|s| s.trim().to_string())
                .unwrap_or_else(|| "Unknown".into()),
            width,
            height,
            depth,
            segmented: flag(&raw.segmented),
            verified: matches!(
                raw.verified.as_deref().map(str::trim),
                Some("yes" | "true" | "1")
            ),
            objects,
        },
        warnings,
    })
}

/// The stacked image an annotation describes, for checking its objects' boxes.
struct Frame<'a> {
    path: &'a Path,
    width: u32,
    height: u32,
    eye_h: u32,
}

impl Frame<'_> {
    /// The eye's width and height.
    fn eye(&self) -> (f32, f32) {
        (self.width as f32, self.eye_h as f32)
    }
}

/// `<size>`: width and (even) height of the stacked image, and its depth (3 when absent).
fn read_size(size: Option<&RawSize>, path: &Path) -> Result<(u32, u32, u32)> {
    let size = size.ok_or_else(|| {
        invalid(
            path,
            "missing <size> (expected width, height, depth of the stacked image)",
        )
    })?;
    let dim = |v: &Option<String>, what: &str| -> Result<u32> {
        let s = v
            .as_deref()
            .map(str::trim)
            .ok_or_else(|| invalid(path, format!("<size> has no <{what}>")))?;
        s.parse::<f64>()
            .ok()
            .filter(|f| *f >= 1.0 && f.fract() == 0.0)
            .map(|f| f as u32)
            .ok_or_else(|| {
                invalid(
                    path,
                    format!("<size><{what}> is `{s}`, expected a positive integer"),
                )
            })
    };
    let width = dim(&size.width, "width")?;
    let height = dim(&size.height, "height")?;
    let depth = match size.depth.as_deref().map(str::trim) {
        None | Some("") => 3,
        Some(s) => s
            .parse()
            .map_err(|_| invalid(path, format!("<size><depth> is `{s}`, expected an integer")))?,
    };
    if height % 2 != 0 {
        return Err(invalid(
            path,
            format!("<size><height> is {height}, which is odd; a stacked stereo image (left on top, right below) has an even height"),
        ));
    }
    Ok((width, height, depth))
}

/// `<filename>`, or the annotation file's own name (with a warning) when it has none.
fn read_filename(filename: Option<String>, path: &Path, warnings: &mut Vec<String>) -> String {
    match filename.map(|s| s.trim().to_string()) {
        Some(f) if !f.is_empty() => f,
        _ => {
            warnings.push(format!(
                "{}: no <filename>; using the file's own name",
                path.display()
            ));
            path.file_stem()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_default()
        }
    }
}

/// One `<object>`: its class, left box, right box and delta, checked against the frame and
/// reconciled ([`reconcile`]). Also says whether it is a plain VOC object (no right box, no
/// delta).
fn read_object(
    o: RawObject,
    index: usize,
    frame: &Frame,
    warnings: &mut Vec<String>,
) -> Result<(ObjectPair, bool)> {
    let path = frame.path;
    let name = o.name.as_deref().map(str::trim).unwrap_or("").to_string();
    let err = |message: String| DataError::Object {
        path: path.to_path_buf(),
        index,
        name: if name.is_empty() {
            String::new()
        } else {
            format!(" ({name})")
        },
        message,
    };
    if name.is_empty() {
        return Err(err("missing <name> (the class)".into()));
    }
    if let Some(c) = unwritable_char(&name) {
        return Err(err(format!(
            "<name> holds {}; a class name is printable text",
            describe_char(c)
        )));
    }
    let left = read_left(&o, frame, &err)?;
    let right = o
        .bndbox2
        .as_ref()
        .map(|b2| read_right(b2, frame, &err))
        .transpose()?;
    let delta = o.delta.as_ref().map(|d| read_delta(d, &err)).transpose()?;
    let no_disparity = match o.disparity.as_deref().map(str::trim) {
        None => false,
        Some(v) if v.eq_ignore_ascii_case("unknown") => true,
        Some(v) => {
            return Err(err(format!(
                "<disparity> holds `{v}`; the one value it takes is `unknown` (no right box on purpose)"
            )))
        }
    };
    if no_disparity && (right.is_some() || delta.is_some()) {
        return Err(err(
            "<disparity>unknown</disparity> beside a <bndbox2> or <delta>: give the right box or say it is unknown, not both"
                .into(),
        ));
    }
    let plain = right.is_none() && delta.is_none() && !no_disparity;
    let tag = format!("{}: object {index} ({name})", path.display());
    let (right, delta) = reconcile(&left, right, delta, frame, &tag, warnings);
    let object = ObjectPair {
        name,
        pose: o
            .pose
            .map(|s| s.trim().to_string())
            .filter(|s| !s.is_empty())
            .unwrap_or_else(|| "Unspecified".into()),
        truncated: flag(&o.truncated),
        difficult: flag(&o.difficult),
        left,
        right,
        delta,
        no_disparity,
    };
    Ok((object, plain))
}

/// A box's four corners, 1-based inclusive in the file, as 0-based continuous coordinates.
fn read_box(b: &RawBox, tag: &str, err: &dyn Fn(String) -> DataError) -> Result<[f32; 4]> {
    let mut v = [0f32; 4];
    for (i, (field, val)) in [
        ("xmin", &b.xmin),
        ("ymin", &b.ymin),
        ("xmax", &b.xmax),
        ("ymax", &b.ymax),
    ]
    .into_iter()
    .enumerate()
    {
        let s = val
            .as_deref()
            .map(str::trim)
            .ok_or_else(|| err(format!("<{tag}> has no <{field}>")))?;
        v[i] = s
            .parse::<f32>()
            .ok()
            .filter(|f| f.is_finite())
            .ok_or_else(|| err(format!("<{tag}><{field}> is `{s}`, expected a number")))?;
    }
    Ok([v[0] - 1.0, v[1] - 1.0, v[2], v[3]])
}

/// `<bndbox>`: the left box, inside the top half.
fn read_left(o: &RawObject, frame: &Frame, err: &dyn Fn(String) -> DataError) -> Result<BBox> {
    let (wf, hf) = frame.eye();
    let (width, eye_h) = (frame.width, frame.eye_h);
    let bnd = o
        .bndbox
        .as_ref()
        .ok_or_else(|| err("missing <bndbox> (the left box)".into()))?;
    let l = read_box(bnd, "bndbox", err)?;
    let left = BBox::from(l);
    if !left.is_valid() {
        return Err(err(format!(
            "<bndbox> is degenerate (xmin {} xmax {}, ymin {} ymax {}): expected xmin <= xmax and ymin <= ymax with a positive area",
            l[0] + 1.0, l[2], l[1] + 1.0, l[3]
        )));
    }
    if !left.is_inside(wf, hf, INSIDE_TOL) {
        let msg = if left.y1 > hf + INSIDE_TOL && left.y0 < hf {
            format!(
                "<bndbox> reaches row {} but the left eye is the top half (rows 1..={eye_h})",
                left.y1
            )
        } else if left.y0 >= hf {
            format!("<bndbox> lies in the bottom half (ymin {}); the left box must be in the top half (rows 1..={eye_h})", left.y0 + 1.0)
        } else {
            format!(
                "<bndbox> {} is outside the {width}x{eye_h} left eye",
                fmt_box(&l)
            )
        };
        return Err(err(msg));
    }
    Ok(left)
}

/// `<bndbox2>`: the right box in stacked coordinates, inside the bottom half; returned in the
/// right eye's own coordinates.
fn read_right(b2: &RawBox, frame: &Frame, err: &dyn Fn(String) -> DataError) -> Result<BBox> {
    let (wf, hf) = frame.eye();
    let (width, height, eye_h) = (frame.width, frame.height, frame.eye_h);
    let r = read_box(b2, "bndbox2", err)?;
    let rs = BBox::from(r);
    if !rs.is_valid() {
        return Err(err(format!(
            "<bndbox2> is degenerate (xmin {} xmax {}, ymin {} ymax {}): expected a positive area",
            r[0] + 1.0,
            r[2],
            r[1] + 1.0,
            r[3]
        )));
    }
    if rs.y0 < hf - INSIDE_TOL {
        return Err(err(format!(
            "<bndbox2> starts at row {} in the top half; the right box is given in stacked coordinates and must lie in the bottom half (rows {}..={height})",
            rs.y0 + 1.0, eye_h + 1
        )));
    }
    let per_eye = rs.translate(0.0, -hf);
    if !per_eye.is_inside(wf, hf, INSIDE_TOL) {
        return Err(err(format!(
            "<bndbox2> {} is outside the stacked image's bottom half ({width}x{height})",
            fmt_box(&r)
        )));
    }
    Ok(per_eye)
}

/// `<delta>`: the written (dx, dy).
fn read_delta(d: &RawDelta, err: &dyn Fn(String) -> DataError) -> Result<(f32, f32)> {
    let num = |v: &Option<String>, f: &str| -> Result<f32> {
        let s = v
            .as_deref()
            .map(str::trim)
            .ok_or_else(|| err(format!("<delta> has no <{f}>")))?;
        s.parse::<f32>()
            .ok()
            .filter(|x| x.is_finite())
            .ok_or_else(|| err(format!("<delta><{f}> is `{s}`, expected a number")))
    };
    Ok((num(&d.dx, "dx")?, num(&d.dy, "dy")?))
}

/// The right box and delta an object keeps: with a right box, the delta the paper's definition
/// gives for the two boxes (a written one that disagrees is warned about); with a delta only, the
/// right box it implies where that stays inside the eye.
fn reconcile(
    left: &BBox,
    right: Option<BBox>,
    delta: Option<(f32, f32)>,
    frame: &Frame,
    tag: &str,
    warnings: &mut Vec<String>,
) -> (Option<BBox>, Option<(f32, f32)>) {
    let (wf, hf) = frame.eye();
    match (right, delta) {
        (Some(r), written) => {
            let od = object_disparity(left, &r, wf, hf, EdgeTolerance::default());
            if let Some((dx, dy)) = written {
                if (dx - od.dx).abs() > DELTA_TOL || (dy - od.dy).abs() > DELTA_TOL {
                    warnings.push(format!(
                        "{tag}: <delta> says dx {dx}, dy {dy} but the boxes give dx {}, dy {}; trusting the boxes (the delta is derived from them)",
                        od.dx, od.dy
                    ));
                }
            } else {
                warnings.push(format!(
                    "{tag}: has <bndbox2> but no <delta>; computed it from the boxes"
                ));
            }
            (Some(r), Some((od.dx, od.dy)))
        }
        (None, Some((dx, dy))) => {
            let r = left.translate(-dx, -dy);
            if r.is_valid() && r.is_inside(wf, hf, INSIDE_TOL) {
                warnings.push(format!(
                    "{tag}: has <delta> but no <bndbox2>; derived the right box from the delta"
                ));
                (Some(r), Some((dx, dy)))
            } else {
                warnings.push(format!("{tag}: has <delta> but no <bndbox2>, and the shifted left box leaves the image; object kept without disparity"));
                (None, None)
            }
        }
        (None, None) => (None, None),
    }
}

/// Objects that repeat an earlier one (same class and boxes) are read once, with a warning.
fn drop_repeats(objects: &mut Vec<ObjectPair>, path: &Path, warnings: &mut Vec<String>) {
    let before = objects.len();
    let mut seen = std::collections::HashSet::new();
    objects.retain(|o| {
        let bits = |b: &BBox| [b.x0, b.y0, b.x1, b.y1].map(f32::to_bits);
        seen.insert((o.name.clone(), bits(&o.left), o.right.as_ref().map(bits)))
    });
    if objects.len() < before {
        warnings.push(format!(
            "{}: {} objects repeat an earlier object (same class and boxes) and were read once",
            path.display(),
            before - objects.len()
        ));
    }
}

fn fmt_box(v: &[f32; 4]) -> String {
    format!(
        "(xmin {}, ymin {}, xmax {}, ymax {})",
        fmt_num(v[0] + 1.0),
        fmt_num(v[1] + 1.0),
        fmt_num(v[2]),
        fmt_num(v[3])
    )
}

/// Integers as integers, other values with at most two decimals (trailing zeros dropped).
pub fn fmt_num(v: f32) -> String {
    let r = (v as f64 * 100.0).round() / 100.0;
    if r == 0.0 {
        "0".to_string() // and not `-0`
    } else if r.fract() == 0.0 {
        format!("{r}") // the whole number, however large (no cast to a bounded integer)
    } else {
        let s = format!("{r:.2}");
        s.trim_end_matches('0').to_string()
    }
}

fn push_box(out: &mut String, tag: &str, b: &BBox, y_off: f32) {
    out.push_str(&format!(
        "\t\t<{tag}>\n\t\t\t<xmin>{}</xmin>\n\t\t\t<ymin>{}</ymin>\n\t\t\t<xmax>{}</xmax>\n\t\t\t<ymax>{}</ymax>\n\t\t</{tag}>\n",
        fmt_num(b.x0 + 1.0),
        fmt_num(b.y0 + y_off + 1.0),
        fmt_num(b.x1),
        fmt_num(b.y1 + y_off)
    ));
}

/// Whether XML 1.0 allows `c` in text: tab, newline, carriage return, and everything from space
/// on except the surrogates (which a `char` cannot be) and U+FFFE, U+FFFF.
pub fn is_xml_char(c: char) -> bool {
    matches!(c, '\t' | '\n' | '\r') || (c >= ' ' && c != '\u{FFFE}' && c != '\u{FFFF}')
}

/// `s` without the characters XML 1.0 does not allow (NUL and the other control characters), so
/// that every XML reader can read what odisp writes.
pub fn xml_text(s: &str) -> std::borrow::Cow<'_, str> {
    if s.chars().all(is_xml_char) {
        std::borrow::Cow::Borrowed(s)
    } else {
        std::borrow::Cow::Owned(s.chars().filter(|&c| is_xml_char(c)).collect())
    }
}

/// Serialise to labelImg-style XML (tab-indented, as labelImg writes it). Characters XML 1.0 does
/// not allow are left out ([`xml_text`]).
pub fn to_xml(a: &Annotation) -> String {
    let e = |s: &str| escape(xml_text(s).as_ref()).into_owned();
    let mut out = String::from(if a.verified {
        "<annotation verified=\"yes\">\n"
    } else {
        "<annotation>\n"
    });
    out.push_str(&format!("\t<folder>{}</folder>\n", e(&a.folder)));
    out.push_str(&format!("\t<filename>{}</filename>\n", e(&a.filename)));
    if let Some(p) = &a.path {
        out.push_str(&format!("\t<path>{}</path>\n", e(p)));
    }
    out.push_str(&format!(
        "\t<source>\n\t\t<database>{}</database>\n\t</source>\n",
        e(&a.database)
    ));
    out.push_str(&format!(
        "\t<size>\n\t\t<width>{}</width>\n\t\t<height>{}</height>\n\t\t<depth>{}</depth>\n\t</size>\n",
        a.width, a.height, a.depth
    ));
    out.push_str(&format!("\t<segmented>{}</segmented>\n", a.segmented as u8));
    let eye_h = a.eye_height() as f32;
    for o in &a.objects {
        out.push_str("\t<object>\n");
        out.push_str(&format!("\t\t<name>{}</name>\n", e(&o.name)));
        out.push_str(&format!("\t\t<pose>{}</pose>\n", e(&o.pose)));
        out.push_str(&format!(
            "\t\t<truncated>{}</truncated>\n",
            o.truncated as u8
        ));
        out.push_str(&format!(
            "\t\t<difficult>{}</difficult>\n",
            o.difficult as u8
        ));
        push_box(&mut out, "bndbox", &o.left, 0.0);
        if let Some(r) = &o.right {
            push_box(&mut out, "bndbox2", r, eye_h);
        }
        if let Some((dx, dy)) = o.delta {
            out.push_str(&format!(
                "\t\t<delta>\n\t\t\t<dx>{}</dx>\n\t\t\t<dy>{}</dy>\n\t\t</delta>\n",
                fmt_num(dx),
                fmt_num(dy)
            ));
        }
        if o.no_disparity && o.right.is_none() {
            out.push_str("\t\t<disparity>unknown</disparity>\n");
        }
        out.push_str("\t</object>\n");
    }
    out.push_str("</annotation>\n");
    out
}

/// Write an annotation file atomically (temporary file in the same folder, then rename).
pub fn write(a: &Annotation, path: &Path) -> Result<()> {
    let dir = path
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    // unique per process *and* call, so that two writers in one process never share a temp file
    static NEXT: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
    let tmp = dir.join(format!(
        ".{}.tmp-{}-{}",
        path.file_name()
            .map(|s| s.to_string_lossy())
            .unwrap_or_default(),
        std::process::id(),
        NEXT.fetch_add(1, std::sync::atomic::Ordering::Relaxed)
    ));
    std::fs::write(&tmp, to_xml(a)).map_err(io(&tmp))?;
    std::fs::rename(&tmp, path).map_err(io(path))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> Annotation {
        let mut a = Annotation::new("000001.png", 640, 320);
        a.path = Some("/data/000001.png".into());
        a.database = "odisp-synth".into();
        a.objects.push(ObjectPair::stereo(
            "car",
            BBox::new(100.0, 150.0, 180.0, 200.0),
            BBox::new(80.5, 150.0, 160.5, 200.0),
            640,
            320,
            EdgeTolerance::default(),
        ));
        let mut p = ObjectPair::stereo(
            "person & co",
            BBox::new(0.0, 20.0, 30.25, 90.0),
            BBox::new(0.0, 21.0, 22.25, 91.0),
            640,
            320,
            EdgeTolerance::default(),
        );
        p.truncated = true;
        p.difficult = true;
        a.objects.push(p);
        a.objects.push(ObjectPair {
            name: "sign".into(),
            pose: "Frontal".into(),
            truncated: false,
            difficult: false,
            left: BBox::new(300.0, 10.0, 310.0, 20.0),
            right: None,
            delta: None,
            no_disparity: false,
        });
        a
    }

    #[test]
    fn round_trip() {
        let a = sample();
        let xml = to_xml(&a);
        assert!(xml.contains("<xmin>101</xmin>"), "{xml}");
        assert!(xml.contains("<ymin>471</ymin>")); // 150 + 320 + 1 in stacked coordinates
        assert!(xml.contains("<dx>19.5</dx>"));
        assert!(xml.contains("<xmax>30.25</xmax>"));
        assert!(xml.contains("person &amp; co"));
        let back = parse(&xml, Path::new("t.xml")).unwrap();
        assert_eq!(back.annotation, a);
        // the only warning is the plain object
        assert_eq!(back.warnings.len(), 1, "{:?}", back.warnings);
        assert!(back.warnings[0].contains("no <bndbox2>"));
        // second object: touches the left edge -> dx = lx1 - rx1 = 8; dy by centres = -1
        assert_eq!(back.annotation.objects[1].delta, Some((8.0, -1.0)));
    }

    #[test]
    fn verified_attribute_round_trips_like_labelimg() {
        let mut a = sample();
        a.verified = true;
        let xml = to_xml(&a);
        assert!(xml.starts_with("<annotation verified=\"yes\">"), "{xml}");
        assert_eq!(parse(&xml, Path::new("t.xml")).unwrap().annotation, a);
        let plain = to_xml(&sample());
        assert!(
            !parse(&plain, Path::new("t.xml"))
                .unwrap()
                .annotation
                .verified
        );
        let no = plain.replacen("<annotation>", "<annotation verified=\"no\">", 1);
        assert!(!parse(&no, Path::new("t.xml")).unwrap().annotation.verified);
    }

    #[test]
    fn file_round_trip_is_atomic_and_exact() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("a.xml");
        write(&sample(), &p).unwrap();
        assert_eq!(read(&p).unwrap().annotation, sample());
        let names: Vec<_> = std::fs::read_dir(dir.path()).unwrap().collect();
        assert_eq!(names.len(), 1, "temporary file left behind");
    }

    #[test]
    fn number_formatting() {
        assert_eq!(fmt_num(12.0), "12");
        assert_eq!(fmt_num(12.5), "12.5");
        assert_eq!(fmt_num(12.256), "12.26");
        assert_eq!(fmt_num(-0.0), "0");
        assert_eq!(fmt_num(-3.1), "-3.1");
        // large values are written as themselves, not clamped to an integer type's range
        for v in [1e30f32, -1e30, 3e12] {
            assert_eq!(fmt_num(v).parse::<f32>().unwrap(), v, "{}", fmt_num(v));
        }
    }

    const LABELIMG: &str = r#"<annotation>
	<folder>imgs</folder>
	<filename>pair.jpg</filename>
	<path>/home/u/imgs/pair.jpg</path>
	<source><database>Unknown</database></source>
	<size><width>100</width><height>80</height><depth>3</depth></size>
	<segmented>0</segmented>
	<object>
		<name>car</name><pose>Unspecified</pose><truncated>0</truncated><difficult>0</difficult>
		<bndbox><xmin>11</xmin><ymin>5.5</ymin><xmax>30</xmax><ymax>20</ymax></bndbox>
	</object>
</annotation>"#;

    #[test]
    fn plain_labelimg_file_loads_without_disparity() {
        let l = parse(LABELIMG, Path::new("plain.xml")).unwrap();
        let o = &l.annotation.objects[0];
        assert_eq!(o.left, BBox::new(10.0, 4.5, 30.0, 20.0));
        assert_eq!(o.right, None);
        assert_eq!(o.delta, None);
        assert!(!l.annotation.is_stereo());
        assert!(l.warnings.iter().any(|w| w.contains("without a disparity")));
    }

    #[test]
    fn an_object_whose_disparity_is_said_unknown_loads_without_a_warning() {
        let mut a = Annotation::new("000002.png", 100, 40);
        a.objects.push(ObjectPair {
            name: "car".into(),
            pose: "Unspecified".into(),
            truncated: false,
            difficult: false,
            left: BBox::new(10.0, 4.0, 30.0, 20.0),
            right: None,
            delta: None,
            no_disparity: true,
        });
        let xml = to_xml(&a);
        assert!(xml.contains("<disparity>unknown</disparity>"), "{xml}");
        let back = parse(&xml, Path::new("hidden.xml")).unwrap();
        assert_eq!(back.annotation, a);
        assert!(back.warnings.is_empty(), "{:?}", back.warnings);
        // a plain object still warns
        let plain = xml.replace("\t\t<disparity>unknown</disparity>\n", "");
        let l = parse(&plain, Path::new("plain.xml")).unwrap();
        assert!(!l.annotation.objects[0].no_disparity);
        assert!(l.warnings.iter().any(|w| w.contains("no <bndbox2>")));
        // another value, or the marker beside a right box, is refused naming the element
        let e = err_of(&xml.replace(">unknown<", ">maybe<"));
        assert!(e.contains("<disparity>") && e.contains("`maybe`"), "{e}");
        let both = to_xml(&sample()).replace(
            "</bndbox2>",
            "</bndbox2>\n\t\t<disparity>unknown</disparity>",
        );
        let e = err_of(&both);
        assert!(e.contains("not both"), "{e}");
    }

    fn err_of(xml: &str) -> String {
        parse(xml, Path::new("bad.xml")).unwrap_err().to_string()
    }

    #[test]
    fn errors_name_file_object_and_expectation() {
        let e = err_of(&LABELIMG.replace("<xmax>30</xmax>", ""));
        assert!(
            e.starts_with("bad.xml: object 0 (car):") && e.contains("<xmax>"),
            "{e}"
        );
        let e = err_of(&LABELIMG.replace("<xmax>30</xmax>", "<xmax>abc</xmax>"));
        assert!(e.contains("`abc`") && e.contains("number"), "{e}");
        let e = err_of(&LABELIMG.replace("<xmax>30</xmax>", "<xmax>5</xmax>"));
        assert!(e.contains("degenerate"), "{e}");
        let e = err_of(&LABELIMG.replace("<ymax>20</ymax>", "<ymax>60</ymax>"));
        assert!(e.contains("top half"), "{e}");
        let e = err_of(&LABELIMG.replace("<height>80</height>", "<height>81</height>"));
        assert!(e.contains("odd"), "{e}");
        let e = err_of(&LABELIMG.replace("<name>car</name>", ""));
        assert!(e.contains("object 0") && e.contains("<name>"), "{e}");
        let e = err_of("<annotation><size>");
        assert!(e.starts_with("bad.xml: not a valid Pascal VOC XML"), "{e}");
        let two = LABELIMG.replace(
            "</bndbox>",
            "</bndbox><bndbox2><xmin>5</xmin><ymin>10</ymin><xmax>25</xmax><ymax>20</ymax></bndbox2>",
        );
        let e = err_of(&two);
        assert!(e.contains("<bndbox2>") && e.contains("bottom half"), "{e}");
        let out = LABELIMG.replace(
            "</bndbox>",
            "</bndbox><bndbox2><xmin>5</xmin><ymin>45</ymin><xmax>125</xmax><ymax>60</ymax></bndbox2>",
        );
        assert!(err_of(&out).contains("outside"));
    }

    #[test]
    fn inconsistent_delta_warns_and_trusts_boxes() {
        let xml = LABELIMG.replace(
            "</bndbox>",
            "</bndbox><bndbox2><xmin>6</xmin><ymin>45.5</ymin><xmax>25</xmax><ymax>60</ymax></bndbox2><delta><dx>9</dx><dy>0</dy></delta>",
        );
        let l = parse(&xml, Path::new("d.xml")).unwrap();
        assert_eq!(l.annotation.objects[0].delta, Some((5.0, 0.0)));
        assert!(l
            .warnings
            .iter()
            .any(|w| w.contains("object 0") && w.contains("trusting the boxes")));
        // a consistent delta gives no warning
        let ok = xml.replace("<dx>9</dx>", "<dx>5.2</dx>");
        assert!(parse(&ok, Path::new("d.xml")).unwrap().warnings.is_empty());
    }

    const ONE_OBJECT: &str = "<object><name>car</name><bndbox><xmin>10</xmin><ymin>4</ymin><xmax>30</xmax><ymax>20</ymax></bndbox></object>";

    #[test]
    fn a_second_root_element_and_a_nested_object_are_refused_and_another_root_name_warned() {
        let e = err_of(&format!("{LABELIMG}<annotation></annotation>"));
        assert!(
            e.starts_with("bad.xml: a second root element <annotation>"),
            "{e}"
        );
        let nested = LABELIMG.replace("</bndbox>", &format!("</bndbox>{ONE_OBJECT}"));
        let e = err_of(&nested);
        assert!(e.contains("object 0 holds a nested <object>"), "{e}");
        let other = LABELIMG
            .replace("<annotation>", "<labels>")
            .replace("</annotation>", "</labels>");
        let l = parse(&other, Path::new("o.xml")).unwrap();
        assert_eq!(l.annotation.objects.len(), 1);
        assert!(
            l.warnings
                .iter()
                .any(|w| w.contains("root element is <labels>")),
            "{:?}",
            l.warnings
        );
        // a DOCTYPE inside the document is refused (quick-xml's reader would panic on this one)
        let e = err_of(&LABELIMG.replace("<pose>Unspecified", "<pose>U<!DOCTYPE a>nspecified"));
        assert!(e.contains("<!DOCTYPE> after the root"), "{e}");
        // comments and a declaration before the root are not a second root
        let ok = format!("<?xml version=\"1.0\"?><!-- c -->{LABELIMG}<!-- end -->");
        assert!(parse(&ok, Path::new("ok.xml")).is_ok());
    }

    #[test]
    fn control_characters_in_a_class_name_are_refused() {
        for bad in ["car\u{0}", "c&#1;ar", "ca\tr"] {
            let e = err_of(&LABELIMG.replace("<name>car</name>", &format!("<name>{bad}</name>")));
            assert!(
                e.contains("object 0") && e.contains("control character U+00"),
                "{e}"
            );
        }
    }

    #[test]
    fn repeated_objects_are_read_once_with_a_warning() {
        let many = ONE_OBJECT.repeat(500);
        let xml = LABELIMG.replace("</annotation>", &format!("{many}</annotation>"));
        let l = parse(&xml, Path::new("r.xml")).unwrap();
        assert_eq!(
            l.annotation.objects.len(),
            2,
            "the first object and one copy of the other"
        );
        assert!(
            l.warnings
                .iter()
                .any(|w| w.contains("499 objects repeat an earlier object")),
            "{:?}",
            l.warnings
        );
    }

    /// NUL and other control characters in text fields never reach the file: other XML readers
    /// (Python's ElementTree among them) refuse them.
    #[test]
    fn characters_xml_does_not_allow_are_left_out() {
        let mut a = sample();
        a.objects[0].pose = "Left\u{0}ish\u{1b}".into();
        a.folder = "f\u{7}older".into();
        let xml = to_xml(&a);
        assert!(xml.chars().all(is_xml_char), "{xml:?}");
        assert!(xml.contains("<pose>Leftish</pose>") && xml.contains("<folder>folder</folder>"));
        let back = parse(&xml, Path::new("a.xml")).unwrap().annotation;
        assert_eq!(back.objects[0].pose, "Leftish");
        assert!(is_xml_char('\t') && is_xml_char('é') && !is_xml_char('\u{0}'));
        assert!(!is_xml_char('\u{FFFE}'));
    }
}
