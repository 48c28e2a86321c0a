//! `odisp eval --data DIR --detections FILE`.

use anyhow::{bail, Result};
use odisp_core::detection::{Detection, DetectionsFile};
use odisp_core::dispmap::DispMap;
use odisp_core::metrics::{evaluate, EvalConfig, EvalImage, EvalReport, GtObject};
use odisp_data::dataset::{ground_truth, Dataset};
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(clap::Args)]
#[command(
    after_help = "Matches detections (docs/FORMAT.md, 'Detections file') to the split's annotations by image id\n\
at IoU >= --iou (greedy by score, each ground truth once, difficult objects ignored), and reports\n\
precision, recall and AP per class, the absolute dx error of matched objects (mean, max, share within\n\
1/2/3/5 px, 1-px histogram as the paper's Table 2), recall by object height, and, where Disparity/\n\
maps exist, the 95th / 97th percentile of ground-truth disparity inside each predicted left box.\n\
Disparity errors are in the dataset's per-eye pixels: detections made at another size are rescaled.\n\n\
Example:\n  odisp eval --data data/synth-test --detections dets.json --split test --json"
)]
pub struct Args {
    /// Dataset folder with annotations
    #[arg(long)]
    pub data: PathBuf,
    /// Detections file (JSON, odisp-detections format)
    #[arg(long)]
    pub detections: PathBuf,
    /// Split to evaluate: train, val, test or all
    #[arg(long, default_value = "test")]
    pub split: String,
    /// Score threshold for precision, recall and disparity statistics (AP uses every detection)
    #[arg(long, default_value_t = 0.5)]
    pub score_threshold: f32,
    /// IoU threshold for a match
    #[arg(long, default_value_t = 0.5)]
    pub iou: f32,
    /// Print one JSON object instead of tables
    #[arg(long)]
    pub json: bool,
}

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
        for (k, n) in d.histogram.iter().enumerate() {
            println!("  [{k}, {})                              {n}", k + 1);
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

/// Evaluate a detections file against a dataset split.
pub fn eval_file(a: &Args) -> Result<(EvalReport, Vec<String>)> {
    let ds = Dataset::open(&a.data)?;
    let items = ds.split(&a.split)?;
    let dets = DetectionsFile::load(&a.detections)?;
    let mut by_id: BTreeMap<&str, &odisp_core::detection::ImageDetections> = BTreeMap::new();
    for im in &dets.images {
        if by_id.insert(im.id.as_str(), im).is_some() {
            bail!(
                "{}: image `{}` appears twice",
                a.detections.display(),
                im.id
            );
        }
    }
    let mut notes = Vec::new();
    let mut gts: Vec<Vec<GtObject>> = Vec::new();
    let mut ds_dets: Vec<Vec<Detection>> = Vec::new();
    let mut dense: Vec<Option<DispMap>> = Vec::new();
    let mut missing = 0;
    for it in &items {
        let Some(l) = it.load_annotation()? else {
            bail!("{}: image has no annotation ({}); eval needs ground truth for every image of the split", it.image.display(), it.id);
        };
        let (ew, eh) = (l.annotation.eye_width(), l.annotation.eye_height());
        gts.push(ground_truth(&l.annotation));
        let d = match by_id.get(it.id.as_str()) {
            None => {
                missing += 1;
                Vec::new()
            }
            Some(im) => {
                let (sx, sy) = (
                    ew as f32 / im.eye_width as f32,
                    eh as f32 / im.eye_height as f32,
                );
                im.detections
                    .iter()
                    .map(|d| Detection {
                        left: d.left.scale(sx, sy),
                        right: d.right.scale(sx, sy),
                        dx: d.dx * sx,
                        dy: d.dy * sy,
                        ..d.clone()
                    })
                    .collect()
            }
        };
        ds_dets.push(d);
        let m = it.load_dense()?;
        if let Some(m) = &m {
            it.check_dense_size(m, ew, eh)?;
        }
        dense.push(m);
    }
    if missing > 0 {
        notes.push(format!(
            "{missing} of {} images have no entry in {} (counted as no detections)",
            items.len(),
            a.detections.display()
        ));
    }
    let ids: std::collections::BTreeSet<&str> = items.iter().map(|i| i.id.as_str()).collect();
    let extra = dets
        .images
        .iter()
        .filter(|i| !ids.contains(i.id.as_str()))
        .count();
    if extra > 0 {
        notes.push(format!(
            "{extra} images of {} are not in split `{}` and were ignored",
            a.detections.display(),
            a.split
        ));
    }
    let images: Vec<EvalImage> = items
        .iter()
        .enumerate()
        .map(|(i, it)| EvalImage {
            id: it.id.clone(),
            gt: &gts[i],
            detections: &ds_dets[i],
            dense: dense[i].as_ref(),
        })
        .collect();
    let cfg = EvalConfig {
        iou_threshold: a.iou,
        score_threshold: a.score_threshold,
    };
    Ok((evaluate(&images, &cfg), notes))
}

pub fn run(a: Args) -> Result<ExitCode> {
    if !(0.0..=1.0).contains(&a.iou) || !(0.0..=1.0).contains(&a.score_threshold) {
        bail!("--iou and --score-threshold must lie in [0, 1]");
    }
    let (r, notes) = eval_file(&a)?;
    for n in &notes {
        eprintln!("note: {n}");
    }
    if a.json {
        println!("{}", serde_json::to_string_pretty(&r)?);
    } else {
        print_report(&r);
    }
    Ok(ExitCode::SUCCESS)
}
