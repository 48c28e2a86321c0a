//! `odisp eval --data DIR [--model FILE | --detections FILE] [--shift-probe K,...] [--plots DIR]`.

use crate::progress::bar;
use crate::size_tally::SizeTally;
use anyhow::{bail, Result};
use odisp_core::detection::{DetectionsFile, ImageDetections};
use odisp_core::metrics::{DisparityReport, EvalConfig, EvalReport};
use odisp_core::stereo::StereoPair;
use odisp_data::dataset::{ground_truth, Dataset};
use odisp_data::scoring::{DetsById, SplitScoring};
use odisp_net::shift_probe::{run_probe, ProbeImage, ProbeShift};
use odisp_net::Detector;
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(clap::Args)]
#[command(
    after_help = "Matches detections (docs/FORMAT.md, 'Detections file') to the split's annotations by image id \
at IoU >= --iou (greedy by score, each ground truth once, difficult objects ignored), and reports \
precision, recall and AP per class, the absolute dx error of matched objects (mean, max, share within \
1/2/3/5 px, 1-px histogram as the paper's Table 2), recall by object height, and, where Disparity/ \
maps exist, the 95th / 97th percentile of ground-truth disparity inside each predicted left box. \
Disparity errors are in the dataset's per-eye pixels: detections made at another size are rescaled.\n\n\
With --model (or neither --model nor --detections: the bundled model) the detector runs over the split \
first. --shift-probe 20,40,60 repeats the paper's Figure 13 test: for each annotated object in turn, its \
right-eye patch is moved k further pixels to the left (the hole it leaves is filled by interpolating \
each row between the pixels beside it), and the report says how far the predicted dx moved: mean \
|change - k| per k. A network that reads disparity from the pair follows the shift; one that guesses \
disparity from the object's size does not.\n\n\
Disparities are refined by matching each box in the right eye (see `odisp detect --help`) unless \
--no-refine is given; the report then also shows the network's own dx error (JSON: network_disparity).\n\n\
Examples:\n  odisp eval --data data/synth-test --split test\n  odisp eval --data data/synth-test --model runs/od320/best.odisp --json\n  odisp eval --data data/synth-test --detections dets.json --split test\n  odisp eval --data data/synth-test --shift-probe 20,40,60"
)]
pub struct Args {
    /// Dataset folder with annotations
    #[arg(long)]
    pub data: PathBuf,
    /// Detections file (JSON, odisp-detections format) to score instead of running a model
    #[arg(long, conflicts_with = "model")]
    pub detections: Option<PathBuf>,
    /// Model to run over the split (default: the bundled models/od320.odisp)
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// Also run the shift probe with these right-eye shifts in dataset pixels, e.g. 20,40,60
    #[arg(long, value_delimiter = ',', conflicts_with = "detections")]
    pub shift_probe: Option<Vec<f32>>,
    /// Worker threads (default: all cores)
    #[arg(long)]
    pub threads: Option<usize>,
    #[command(flatten)]
    pub engine: crate::models::EngineArgs,
    /// Split to evaluate: train, val, test or all
    #[arg(long, default_value = "test")]
    pub split: String,
    /// Score threshold for precision, recall and disparity statistics (AP uses every detection;
    /// default: the model's operating point, or 0.5 for a model without one and for --detections)
    #[arg(long)]
    pub score_threshold: Option<f32>,
    /// IoU threshold for a match
    #[arg(long, default_value_t = 0.5)]
    pub iou: f32,
    #[command(flatten)]
    pub json: crate::json_report::JsonArg,
    /// Replace an existing --json file
    #[arg(long)]
    pub force: bool,
    /// Also draw the evaluation into this folder: pr.png (precision against recall per class),
    /// dx-error.png (|dx error| histogram), recall-by-height.png, misses.png and false-alarms.png
    /// (both eyes around the largest misses and the highest-scoring false alarms). Existing
    /// pictures are not overwritten
    #[arg(long, value_name = "DIR")]
    pub plots: Option<PathBuf>,
}

/// Detections by image id, in any per-eye size (rescaled to the dataset's).

fn pct(v: Option<f64>) -> String {
    v.map_or("-".into(), |x| format!("{:.1}%", 100.0 * x))
}

fn px(v: Option<f64>) -> String {
    v.map_or("-".into(), |x| format!("{x:.2} px"))
}

pub fn print_report(r: &EvalReport) {
    println!("Total test stereo images            {}", r.images);
    println!(
        "Score threshold / IoU               {} / {}",
        r.score_threshold, r.iou_threshold
    );
    println!(
        "Precision (all classes)             {}",
        pct(Some(r.precision))
    );
    println!(
        "Recall (all classes)                {}",
        pct(Some(r.recall))
    );
    println!("mAP (VOC all points)                {}", pct(r.map));
    println!();
    println!(
        "{:<12} {:>9} {:>9} {:>9} {:>6} {:>6} {:>6}",
        "class", "precision", "recall", "AP", "tp", "fp", "fn"
    );
    for (c, k) in &r.per_class {
        println!(
            "{:<12} {:>9} {:>9} {:>9} {:>6} {:>6} {:>6}",
            c,
            pct(Some(k.precision)),
            pct(Some(k.recall)),
            pct(k.ap),
            k.tp,
            k.fp,
            k.fn_
        );
    }
    let f = &r.false_positives;
    println!(
        "False positives: {} duplicate, {} wrong class, {} mislocalised (IoU 0.1-{}), {} background",
        f.duplicate, f.wrong_class, f.mislocalised, r.iou_threshold, f.background
    );
    println!();
    let d = &r.disparity;
    println!("Matched objects with disparity      {}", d.matched);
    println!(
        "Mean abs obj disparity error        {}",
        px(d.mean_abs_error)
    );
    println!(
        "Max abs obj disparity error         {}",
        px(d.max_abs_error)
    );
    println!(
        "Within 1 / 2 / 3 / 5 px             {} / {} / {} / {}",
        pct(d.within_1px),
        pct(d.within_2px),
        pct(d.within_3px),
        pct(d.within_5px)
    );
    println!(
        "Mean abs dy error                   {}",
        px(d.mean_abs_dy_error)
    );
    if !d.histogram.is_empty() {
        println!("Abs obj disparity error histogram (pixel)   Number of objects");
        for (bin, n) in histogram_rows(&d.histogram) {
            println!("  {bin:<36}{n}");
        }
    }
    println!();
    println!("Recall by object height (px):");
    for (band, b) in &r.recall_by_height {
        println!("  {band:<6} {:>7}  ({} of {})", pct(b.recall), b.tp, b.gt);
    }
    match &r.dense {
        None => println!("\nDense comparison                    - (no Disparity/ maps)"),
        Some(x) => {
            println!();
            println!("Dense comparison over {} predicted boxes:", x.boxes);
            println!(
                "  mean |dx - GT 95th percentile|    {:.2} px ({:.1}% within 2 px)",
                x.p95_mean_abs_diff,
                100.0 * x.p95_within_2px
            );
            println!(
                "  mean |dx - GT 97th percentile|    {:.2} px",
                x.p97_mean_abs_diff
            );
        }
    }
}

/// Rows of the text histogram: 1-px bins up to [`HISTOGRAM_ROWS`] px, then one row for the rest.
pub const HISTOGRAM_ROWS: usize = 10;

fn histogram_rows(h: &[usize]) -> Vec<(String, usize)> {
    let mut rows: Vec<(String, usize)> = h
        .iter()
        .take(HISTOGRAM_ROWS)
        .enumerate()
        .map(|(k, &n)| (format!("[{k}, {})", k + 1), n))
        .collect();
    if h.len() > HISTOGRAM_ROWS {
        rows.push((
            format!("[{HISTOGRAM_ROWS}, {})", h.len()),
            h[HISTOGRAM_ROWS..].iter().sum(),
        ));
    }
    rows
}

fn load_detections(path: &std::path::Path) -> Result<DetsById> {
    let dets = DetectionsFile::load(path)?;
    let mut by_id = DetsById::new();
    for im in dets.images {
        let id = im.id.clone();
        if by_id.insert(id.clone(), im).is_some() {
            bail!("{}: image `{id}` appears twice", path.display());
        }
    }
    Ok(by_id)
}

/// Run the detector over the split; also what the size check did there.
pub(crate) fn run_model(
    det: &Detector,
    items: &[&odisp_data::dataset::Item],
) -> Result<(DetsById, SizeTally)> {
    let pb = bar(items.len() as u64, "detect");
    let mut out = DetsById::new();
    let mut sizes = SizeTally::default();
    for it in items {
        let pair = StereoPair::load_stacked(&it.image)?;
        // the rig's baseline, read only where the size check will use it
        let baseline = match (&det.size_check, &it.calibration) {
            (Some(_), Some(c)) => Some(odisp_core::calib::Calibration::load_json(c)?.baseline_m),
            _ => None,
        };
        let (dets, _, size) = det.detect_checked(&pair, baseline);
        sizes.add(size);
        out.insert(
            it.id.clone(),
            ImageDetections {
                id: it.id.clone(),
                image: Some(it.image.display().to_string()),
                eye_width: pair.width(),
                eye_height: pair.height(),
                detections: dets,
            },
        );
        pb.inc(1);
    }
    pb.finish_and_clear();
    Ok((out, sizes))
}

/// What scoring a split gives.
pub struct Scored {
    pub report: EvalReport,
    /// Where the detections were refined (`dx_net`): the disparity statistics of the network's
    /// own dx and dy, against the same ground truth.
    pub network: Option<DisparityReport>,
    /// Per named rig (calibration `rig`), when the split holds images of two or more rigs: the
    /// report of that rig's images alone (the paper's Table 7).
    pub per_rig: BTreeMap<String, EvalReport>,
    pub notes: Vec<String>,
}

/// The rig name in an item's calibration file, if any.
/// Evaluate detections against a dataset split. `measured`: the detections' eye sizes are the
/// images' own (the model ran on them), so each annotation's `<size>` is checked against them.
pub fn eval_dets(a: &Args, by_id: &DetsById, source: &str, measured: bool) -> Result<Scored> {
    let ds = Dataset::open(&a.data)?;
    let split = SplitScoring::load(&ds, &a.split, by_id, source, measured)?;
    let mut notes = split.notes.clone();
    let cfg = EvalConfig {
        iou_threshold: a.iou,
        score_threshold: a
            .score_threshold
            .unwrap_or(odisp_core::operating_point::DEFAULT_SCORE_THRESHOLD),
    };
    let report = split.report(&cfg);
    if let Some(dir) = &a.plots {
        let load =
            |i: usize| StereoPair::load_stacked(split.image_path(i)).map_err(|e| e.to_string());
        let files = odisp_plot::report::write(dir, &split.images(), &cfg, &load)?;
        notes.push(format!(
            "drew {} pictures into {}",
            files.len(),
            dir.display()
        ));
    }
    let (per_rig, note) = split.per_rig(&cfg);
    notes.extend(note);
    Ok(Scored {
        report,
        network: split.network_disparity(&cfg),
        per_rig,
        notes,
    })
}

pub fn run(mut a: Args) -> Result<ExitCode> {
    if !(0.0..=1.0).contains(&a.iou) {
        bail!("--iou must lie in [0, 1]");
    }
    crate::models::check_score_threshold(a.score_threshold)?;
    crate::threads::init(a.threads)?;
    if let Some(dir) = &a.plots {
        odisp_plot::report::check_free(dir)?;
    }
    let inputs = crate::outputs::Inputs::new(a.detections.iter().map(|p| p.as_path()));
    a.json.check(a.force, Some(&inputs))?;
    // what the size check did (nothing when scoring a detections file)
    let mut sizes = SizeTally::default();
    let (by_id, source, det) = match &a.detections {
        Some(p) => (load_detections(p)?, p.display().to_string(), None),
        None => {
            let (mut det, choice) =
                crate::models::detector_chosen(a.model.as_deref(), None, &a.engine)?;
            if !a.json.to_stdout() {
                println!(
                    "score threshold {}",
                    crate::models::describe_score_threshold(a.score_threshold, &det.meta)
                );
            }
            let threshold = a
                .score_threshold
                .unwrap_or_else(|| det.meta.score_threshold());
            a.score_threshold = Some(threshold);
            // AP needs the low-scoring detections too; the operating point applies the threshold.
            det.decode.score_threshold = 0.01f32.min(threshold);
            // Disparities are scored at the operating point only: refine just those detections.
            if let Some(r) = &mut det.refine {
                r.min_score = threshold;
            }
            if let Some(c) = &mut det.size_check {
                c.min_score = threshold;
            }
            let ds = Dataset::open(&a.data)?;
            let items = ds.split(&a.split)?;
            let by_id;
            (by_id, sizes) = run_model(&det, &items)?;
            (
                by_id,
                "the model's detections".to_string(),
                Some((det, choice)),
            )
        }
    };
    // the Detector line: which file, on which engine and why, and the passes that are on
    let settings = det.as_ref().map(|(d, c)| {
        let file = c
            .model
            .as_ref()
            .map_or(crate::models::BUNDLED_MODEL.into(), |m| {
                m.display().to_string()
            });
        format!("{file}: {} (engine: {})", d.settings(), c.why)
    });
    let det = det.map(|(d, _)| d);
    let Scored {
        report: r,
        network,
        per_rig,
        notes,
    } = eval_dets(&a, &by_id, &source, a.detections.is_none())?;
    for n in &notes {
        eprintln!("note: {n}");
    }
    let probe = match (&a.shift_probe, det) {
        (Some(ks), Some(mut det)) => {
            det.decode.score_threshold = r.score_threshold;
            Some(shift_probe(&det, &a, ks)?)
        }
        _ => None,
    };
    if a.json.json.is_some() {
        let mut v = crate::json_report::to_value(&r)?;
        v["dx_refined"] = serde_json::Value::Bool(network.is_some());
        if let Some(s) = &settings {
            v["detector"] = serde_json::Value::String(s.clone());
        }
        if let Some(n) = &network {
            v["network_disparity"] = crate::json_report::to_value(n)?;
        }
        if let Some(p) = &probe {
            v["shift_probe"] = crate::json_report::to_value(p)?;
        }
        if !per_rig.is_empty() {
            v["per_rig"] = crate::json_report::to_value(&per_rig)?;
        }
        if sizes.pairs > 0 {
            v["size_check"] = crate::json_report::to_value(&sizes)?;
        }
        a.json.write(&v)?;
    }
    if !a.json.to_stdout() {
        if let Some(s) = &settings {
            println!("Detector                            {s}");
        }
        if let Some(line) = sizes.line(r.images) {
            println!("{line}");
        }
        print_report(&r);
        if let Some(n) = &network {
            print_network(n);
        }
        if !per_rig.is_empty() {
            print_per_rig(&per_rig);
        }
        if let Some(p) = &probe {
            print_probe(p);
        }
    }
    Ok(ExitCode::SUCCESS)
}

fn print_per_rig(per_rig: &BTreeMap<String, EvalReport>) {
    println!();
    println!("Per rig (the calibration files' `rig` names):");
    println!(
        "  {:<16} {:>7} {:>10} {:>8} {:>8} {:>14} {:>12}",
        "rig", "images", "precision", "recall", "mAP", "mean |dx err|", "mean |dy err|"
    );
    for (name, r) in per_rig {
        println!(
            "  {:<16} {:>7} {:>10} {:>8} {:>8} {:>14} {:>12}",
            name,
            r.images,
            pct(Some(r.precision)),
            pct(Some(r.recall)),
            pct(r.map),
            px(r.disparity.mean_abs_error),
            px(r.disparity.mean_abs_dy_error)
        );
    }
}

fn print_network(d: &DisparityReport) {
    println!();
    println!(
        "The network's own dx and dy, before refinement by box matching (--no-refine reports them alone):"
    );
    println!(
        "  mean abs dx error {}, within 1 / 2 / 3 / 5 px {} / {} / {} / {}; mean abs dy error {}",
        px(d.mean_abs_error),
        pct(d.within_1px),
        pct(d.within_2px),
        pct(d.within_3px),
        pct(d.within_5px),
        px(d.mean_abs_dy_error)
    );
}

fn shift_probe(det: &Detector, a: &Args, ks: &[f32]) -> Result<Vec<ProbeShift>> {
    if ks.iter().any(|&k| !(k >= 1.0 && k <= 1000.0)) {
        bail!("--shift-probe: shifts must be whole pixels between 1 and 1000");
    }
    let ds = Dataset::open(&a.data)?;
    let items = ds.split(&a.split)?;
    let mut images = Vec::new();
    for it in &items {
        let pair = StereoPair::load_stacked(&it.image)?;
        let gt = it
            .load_annotation()?
            .map(|l| ground_truth(&l.annotation))
            .unwrap_or_default();
        images.push(ProbeImage {
            name: it.id.clone(),
            pair,
            gt,
        });
    }
    let pb = bar(images.len() as u64, "shift probe");
    let r = run_probe(det, &images, ks, &|| pb.inc(1));
    pb.finish_and_clear();
    Ok(r)
}

fn print_probe(p: &[ProbeShift]) {
    println!();
    println!("Shift probe (right-eye patch moved k px further; how far predicted dx followed):");
    println!(
        "  {:>5} {:>8} {:>8} {:>12} {:>18} {:>8} {:>12}",
        "k", "objects", "skipped", "mean change", "mean |change - k|", "median", "within 2 px"
    );
    for s in p {
        println!(
            "  {:>5} {:>8} {:>8} {:>12} {:>18} {:>8} {:>12}",
            s.k,
            s.objects,
            s.skipped,
            px(s.mean_change),
            px(s.mean_abs_deviation),
            px(s.median_abs_deviation),
            pct(s.within_2px)
        );
    }
    if let Some(s) = p.last().filter(|s| !s.worst.is_empty()) {
        println!(
            "  followed worst at k = {} (--json lists them for every k):",
            s.k
        );
        for o in s.worst.iter().take(5) {
            println!(
                "    {} {} {:.0}x{:.0} px at ({:.0}, {:.0}): dx {:.1} -> {:.1}, off by {:.1} px",
                o.image,
                o.class,
                o.left.width(),
                o.left.height(),
                o.left.x0,
                o.left.y0,
                o.dx_before,
                o.dx_after,
                o.deviation
            );
        }
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn the_text_histogram_puts_outliers_in_one_row() {
        let mut h = vec![0usize; 35];
        h[0] = 5;
        h[34] = 1;
        let rows = super::histogram_rows(&h);
        assert_eq!(rows.len(), 11);
        assert_eq!(rows[0], ("[0, 1)".to_string(), 5));
        assert_eq!(rows[10], ("[10, 35)".to_string(), 1));
        assert_eq!(super::histogram_rows(&[1, 2]).len(), 2);
    }
}
