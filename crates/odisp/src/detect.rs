//! `odisp detect [INPUT...]`: objects, their disparity and distance in stereo pairs.

use crate::pair_check::Reading;
use crate::rig::calibration_beside;
use anyhow::{bail, Context, Result};
use odisp_core::calib::Calibration;
use odisp_core::detection::{Detection, DetectionsFile, ImageDetections};
use odisp_core::draw::{draw_detections, tidy};
use odisp_core::size_check::SizeOutcome;
use odisp_core::stereo::{save_rgb, StereoPair};
use odisp_data::dataset::ground_truth;
use odisp_data::voc;
use odisp_net::Detector;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Duration;

use crate::models;

const MARKER: &str = ".odisp-detect";

#[derive(clap::Args)]
#[command(
    after_help = "Inputs are stacked stereo images (left eye on top), side-by-side frames with --sbs, or one pair \
with --left/--right; a folder means every image in it, sorted by name (the frames of a video exported \
as an image sequence). Without inputs the bundled model runs on the bundled sample pairs (samples/) \
and draws them into ./odisp-detect/.\n\n\
The first pair of each input is checked to look like two views of one scene (its eyes' row \
derivatives matched tile by tile at small offsets); one picture taken for a stacked pair, a \
side-by-side frame without --sbs, or two unrelated images stop with an error that names the \
reading that fits. Flat, textureless pairs are not judged; --no-pair-check skips the check.\n\n\
The network gives each object's class, left box and (dx, dy). Its dx is then refined by matching the \
left box's pixels in the right eye at whole-pixel offsets within dx +- (dx + 4) px (at most 96, never \
below 0), and its dy within +- 2 rows (mean normalised cross-correlation of the box's 3 x 3 cells, sub-pixel \
parabola). A match far from the network's dx must correlate better (--refine-penalty); where nothing \
in that range correlates 0.5, offsets up to a quarter of the width are tried too (--refine-wide); \
where nothing correlates the network's values stay. --no-refine reports the network's \
values alone; --json keeps them as dx_net, dy_net.\n\n\
Boxes, dx and dy are in the input's own per-eye pixels. Distance Z = f * B / dx needs --focal and \
--baseline (f in pixels at the input's width) or --calib: odisp's calibration JSON (written by \
`odisp kitti`), KITTI's calib_cam_to_cam.txt (P_rect_02/P_rect_03) or an object calib file (P2/P3). \
Without them, a calibration beside the image is used: NAME.calib.json next to it or \
../Calibration/NAME.json (as `odisp synth` and `odisp kitti` write them).\n\n\
Examples:\n  odisp detect\n  odisp detect pair.png --focal 721.5 --baseline 0.54\n  odisp detect --sbs frames/ --json dets.json --draw out/\n  odisp detect --left L.png --right R.png --model runs/od320/best.odisp"
)]
pub struct Args {
    /// Stacked images or folders of them (side-by-side frames with --sbs)
    pub inputs: Vec<PathBuf>,
    /// Left-eye image (with --right)
    #[arg(long, requires = "right", conflicts_with = "inputs")]
    pub left: Option<PathBuf>,
    /// Right-eye image (with --left)
    #[arg(long, requires = "left")]
    pub right: Option<PathBuf>,
    /// Inputs are side-by-side frames (left half = left eye)
    #[arg(long)]
    pub sbs: bool,
    /// Model file (default: the bundled models/od320.odisp)
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// Refuse a model of another preset (od320, od640, od640f8)
    #[arg(long)]
    pub preset: Option<String>,
    /// Smallest class score to report (default: the model's operating point, chosen on its
    /// validation images by `odisp train` or `odisp calibrate`; 0.5 for a model without one)
    #[arg(long)]
    pub score_threshold: Option<f32>,
    /// The detections as JSON (docs/FORMAT.md, "Detections file")
    #[command(flatten)]
    pub json: crate::json_report::JsonArg,
    /// Draw each pair with its detections (and ground truth when an annotation is beside it) into DIR
    #[arg(long, value_name = "DIR")]
    pub draw: Option<PathBuf>,
    /// Replace existing files written by --json or --draw
    #[arg(long)]
    pub force: bool,
    #[command(flatten)]
    pub rig: crate::rig::RigArgs,
    /// Worker threads (default: all cores)
    #[arg(long)]
    pub threads: Option<usize>,
    /// Run on inputs whose eyes do not look like two views of one scene (see below)
    #[arg(long)]
    pub no_pair_check: bool,
    #[command(flatten)]
    pub engine: crate::models::EngineArgs,
}

/// Files of the inputs: folders expand to their images, sorted.
pub fn expand_inputs(inputs: &[PathBuf]) -> Result<Vec<PathBuf>> {
    let mut out = Vec::new();
    for p in inputs {
        if p.is_dir() {
            let mut v: Vec<PathBuf> = std::fs::read_dir(p)
                .with_context(|| p.display().to_string())?
                .filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|f| f.is_file() && odisp_core::stereo::is_image_file(f))
                .collect();
            if v.is_empty() {
                bail!("{}: folder has no images (png, jpg, bmp)", p.display());
            }
            v.sort();
            out.extend(v);
        } else if p.is_file() {
            out.push(p.clone());
        } else if p.exists() {
            bail!(
                "{}: not a regular file or folder (a pipe, device or socket); give an image file or a folder of them",
                p.display()
            );
        } else {
            bail!("{}: no such file or folder", p.display());
        }
    }
    Ok(out)
}

/// The ground truth beside an image: `stem.xml` next to it, or `../Annotations/stem.xml`.
fn annotation_beside(img: &Path) -> Option<PathBuf> {
    let stem = img.file_stem()?;
    let dir = img.parent()?;
    let a = dir.join(stem).with_extension("xml");
    if a.is_file() {
        return Some(a);
    }
    let b = dir
        .parent()?
        .join("Annotations")
        .join(stem)
        .with_extension("xml");
    b.is_file().then_some(b)
}

fn apply_distance(dets: &mut [Detection], calib: Option<&Calibration>, eye_width: u32) {
    let Some(c) = calib else { return };
    let c = c.at_width(eye_width);
    for d in dets {
        d.distance_m = c.distance(d.dx as f64).map(|z| z as f32);
    }
}

fn ms(d: Duration) -> f64 {
    d.as_secs_f64() * 1e3
}

pub fn print_table(name: &str, pair: &StereoPair, dets: &[Detection], time: Duration) {
    println!(
        "{name}  ({}x{} per eye, {} object{}, {:.1} ms)",
        pair.width(),
        pair.height(),
        dets.len(),
        if dets.len() == 1 { "" } else { "s" },
        ms(time)
    );
    if dets.is_empty() {
        return;
    }
    println!(
        "  {:>2}  {:<11} {:>5} {:>7} {:>6} {:>9}  left box [x0, y0, x1, y1]",
        "#", "class", "score", "dx", "dy", "distance"
    );
    for (i, d) in dets.iter().enumerate() {
        println!(
            "  {:>2}  {:<11} {:>5.2} {:>7.2} {:>6.2} {:>9}  [{:.0}, {:.0}, {:.0}, {:.0}]",
            i + 1,
            d.class,
            d.score,
            tidy(d.dx, 0.005),
            tidy(d.dy, 0.005),
            d.distance_m.map_or("-".into(), |z| format!("{z:.1} m")),
            d.left.x0,
            d.left.y0,
            d.left.x1,
            d.left.y1
        );
    }
}

/// One pair to detect in: its name in the table, its file, how to load it, and whether it is the
/// first of its input (the one the pair check looks at).
struct Job {
    name: String,
    path: PathBuf,
    load: Box<dyn Fn() -> Result<StereoPair>>,
    first: bool,
}

/// The steps: the model, the pairs to run on ([`jobs`]), the outputs checked, each pair
/// detected ([`detect_one`]) and drawn ([`draw_one`]), then the detections file and the summary.
pub fn run(a: Args) -> Result<ExitCode> {
    crate::threads::init(a.threads)?;
    models::check_score_threshold(a.score_threshold)?;
    let (mut det, choice): (Detector, _) =
        models::detector_chosen(a.model.as_deref(), a.preset.as_deref(), &a.engine)?;
    let score_threshold = a
        .score_threshold
        .unwrap_or_else(|| det.meta.score_threshold());
    // the header: which file runs on which engine, and why (not with --json -: stdout is JSON)
    if !a.json.to_stdout() {
        println!("model {}", choice.describe(&det));
        println!(
            "score threshold {}",
            models::describe_score_threshold(a.score_threshold, &det.meta)
        );
    }
    det.decode.score_threshold = score_threshold.max(1e-4);
    let mut draw = a.draw.clone();
    let mut force = a.force;
    let default_run = a.inputs.is_empty() && a.left.is_none();
    let jobs = jobs(&a, default_run)?;
    if default_run && draw.is_none() {
        draw = Some(default_drawing_folder()?);
        force = true;
    }
    if let Some(d) = &draw {
        std::fs::create_dir_all(d).with_context(|| d.display().to_string())?;
    }
    // every input file, resolved once: no output (--json, a drawing) may be one of them
    let inputs = crate::outputs::Inputs::new(
        jobs.iter()
            .map(|j| j.path.as_path())
            .chain(a.right.as_deref()),
    );
    a.json.check(a.force, Some(&inputs))?;
    a.rig.check()?;
    let quiet = a.json.to_stdout();
    let mut images = Vec::new();
    let mut total = Duration::ZERO;
    let mut sizes = crate::size_tally::SizeTally::default();
    for job in &jobs {
        let (pair, dets, time, size) = detect_one(&det, &a, job)?;
        total += time;
        sizes.add(size);
        if !quiet {
            print_table(&job.name, &pair, &dets, time);
        }
        if let Some(d) = &draw {
            draw_one(d, &job.path, &pair, &dets, &inputs, force)?;
        }
        images.push(ImageDetections {
            id: job
                .path
                .file_stem()
                .map_or_else(String::new, |s| s.to_string_lossy().into_owned()),
            image: Some(job.path.display().to_string()),
            eye_width: pair.width(),
            eye_height: pair.height(),
            detections: dets,
        });
    }
    let summary = detection_summary(&images, score_threshold);
    if a.json.json.is_some() {
        a.json.write(&DetectionsFile::new(images))?;
    }
    if !quiet {
        if let Some(d) = &draw {
            println!("pictures in {}/", d.display());
        }
        if jobs.len() > 1 {
            println!(
                "{} pairs, mean {:.1} ms per pair (model {})",
                jobs.len(),
                ms(total) / jobs.len() as f64,
                det.meta.preset.name
            );
            println!("{summary}");
        }
        if let Some(line) = sizes.line(jobs.len()) {
            println!("{line}");
        }
    }
    Ok(ExitCode::SUCCESS)
}

/// `./odisp-detect`, where a run without inputs draws the bundled samples: made (and marked) by
/// `odisp detect`, refused when it holds something else.
fn default_drawing_folder() -> Result<PathBuf> {
    let d = PathBuf::from("odisp-detect");
    if d.exists() && !d.join(MARKER).exists() && std::fs::read_dir(&d)?.next().is_some() {
        bail!("./odisp-detect exists and was not made by `odisp detect`; pass --draw DIR");
    }
    std::fs::create_dir_all(&d)?;
    std::fs::write(d.join(MARKER), "made by odisp detect\n")?;
    Ok(d)
}

/// The pairs to detect in: `--left`/`--right`, every image of the inputs (folders sorted), or
/// the bundled samples.
fn jobs(a: &Args, default_run: bool) -> Result<Vec<Job>> {
    if let (Some(l), Some(r)) = (&a.left, &a.right) {
        let (l2, r2) = (l.clone(), r.clone());
        return Ok(vec![Job {
            name: l.display().to_string(),
            path: l.clone(),
            load: Box::new(move || Ok(StereoPair::load_pair(&l2, &r2)?)),
            first: true,
        }]);
    }
    let inputs = if default_run {
        let Some(s) = models::bundled(models::BUNDLED_SAMPLES) else {
            bail!("no inputs given and the bundled samples/ folder was not found; run from the repository root or give images");
        };
        vec![s]
    } else {
        a.inputs.clone()
    };
    let mut jobs = Vec::new();
    for input in &inputs {
        // the first pair of each input (a file, or a folder's first image) is checked
        for (k, p) in expand_inputs(std::slice::from_ref(input))?
            .into_iter()
            .enumerate()
        {
            let q = p.clone();
            let sbs = a.sbs;
            jobs.push(Job {
                name: p.display().to_string(),
                path: p,
                load: Box::new(move || {
                    Ok(if sbs {
                        StereoPair::load_sbs(&q)?
                    } else {
                        StereoPair::load_stacked(&q)?
                    })
                }),
                first: k == 0,
            });
        }
    }
    Ok(jobs)
}

/// Load one pair (checking the first of each input looks like a stereo pair), detect in it, and
/// add distances from the rig (the flags, or a calibration beside the file).
fn detect_one(
    det: &Detector,
    a: &Args,
    job: &Job,
) -> Result<(StereoPair, Vec<Detection>, Duration, Option<SizeOutcome>)> {
    let pair = (job.load)()?;
    if job.first && !a.no_pair_check {
        let reading = match (&a.left, a.sbs) {
            (Some(_), _) => Reading::Eyes,
            (None, true) => Reading::SideBySide,
            (None, false) => Reading::Stacked,
        };
        crate::pair_check::check(&pair, &job.path, reading, &a.inputs)?;
    }
    let calib = match a.rig.given(pair.width())? {
        Some(c) => Some(c),
        None => match calibration_beside(&job.path) {
            Some(c) => Some(Calibration::load_json(&c)?),
            None => None,
        },
    };
    let (mut dets, t, size) = det.detect_checked(&pair, calib.map(|c| c.baseline_m));
    apply_distance(&mut dets, calib.as_ref(), pair.width());
    Ok((pair, dets, t.total(), size))
}

/// The pair drawn with its detections (and the annotation beside it, when there is one) into
/// `dir` as `STEM.png`.
fn draw_one(
    dir: &Path,
    path: &Path,
    pair: &StereoPair,
    dets: &[Detection],
    inputs: &crate::outputs::Inputs,
    force: bool,
) -> Result<()> {
    let gt = annotation_beside(path)
        .and_then(|x| voc::read(&x).ok())
        .map(|l| ground_truth(&l.annotation));
    let img = draw_detections(pair, dets, gt.as_deref());
    let stem = path
        .file_stem()
        .map_or("pair".into(), |s| s.to_string_lossy().into_owned());
    let out = dir.join(format!("{stem}.png"));
    inputs.check_output(&out, force)?;
    save_rgb(&img, &out)?;
    Ok(())
}

/// One line: how many detections at the threshold, per class, and in how many pairs (on pictures
/// with no object of the model's classes, these are the false alarms).
fn detection_summary(images: &[ImageDetections], threshold: f32) -> String {
    let mut per_class = std::collections::BTreeMap::<&str, usize>::new();
    for d in images.iter().flat_map(|i| &i.detections) {
        *per_class.entry(d.class.as_str()).or_default() += 1;
    }
    let total: usize = per_class.values().sum();
    let with = images.iter().filter(|i| !i.detections.is_empty()).count();
    let classes: Vec<String> = per_class.iter().map(|(k, v)| format!("{k} {v}")).collect();
    format!(
        "{total} detection{} at score >= {threshold}{}; {with} of {} pairs with at least one",
        if total == 1 { "" } else { "s" },
        if classes.is_empty() {
            String::new()
        } else {
            format!(" ({})", classes.join(", "))
        },
        images.len()
    )
}
