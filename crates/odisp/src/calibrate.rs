//! `odisp calibrate`: choose a model's operating point (its default score threshold) on labelled
//! images it was not trained on, and write a copy of the model that carries it.

use anyhow::{bail, Context, Result};
use burn::tensor::Device;
use odisp_core::operating_point;
use odisp_data::dataset::Dataset;
use odisp_data::scoring::SplitScoring;
use odisp_net::{modelfile, Detector};
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(clap::Args)]
#[command(
    long_about = "Choose a model's operating point: the score threshold at which `odisp detect` and \
`odisp eval` report its detections when no --score-threshold is given. Every threshold from 0.10 to \
0.90 in steps of 0.05 is scored on the split (IoU 0.5) and the one with the highest F1 is kept (the \
higher one on a tie). A model trained with IoU-aware class targets scores a found object by its \
expected overlap, so its best threshold usually lies under 0.5.\n\n\
`odisp train` already stores the operating point of its validation images in best.odisp; this \
command does it for any model, on any labelled split. Choose it on a validation split: a threshold \
chosen on the images you then report on makes their figures optimistic.\n\n\
Examples:\n  odisp calibrate --model runs/a/best.odisp --data data/mine --out runs/a/calibrated.odisp\n  \
odisp calibrate --model m.odisp --data data/mine --split val   (print the table, write nothing)"
)]
pub struct Args {
    /// Model file (.odisp) to calibrate
    #[arg(long)]
    pub model: PathBuf,
    /// Dataset holding the labelled images to choose on
    #[arg(long)]
    pub data: PathBuf,
    /// Split to choose on (a validation split; not the one you report on)
    #[arg(long, default_value = "val")]
    pub split: String,
    /// Write the model with its operating point here (without it, only the table is printed)
    #[arg(long, short = 'o')]
    pub out: Option<PathBuf>,
    /// Replace an existing --out file
    #[arg(long)]
    pub force: bool,
    /// Worker threads (default: all cores)
    #[arg(long)]
    pub threads: Option<usize>,
}

/// The steps: the model loaded and its output checked, its detections on the split down to the
/// sweep's lowest threshold, the sweep printed, and the copy written.
pub fn run(a: Args) -> Result<ExitCode> {
    crate::threads::init(a.threads)?;
    if let Some(out) = &a.out {
        crate::outputs::check_output(out, a.force, [a.model.as_path()])?;
    }
    let device = Device::flex();
    let model = modelfile::load(&a.model, &device)?;
    let ds = Dataset::open(&a.data)?;
    let items = ds.split(&a.split)?;
    if items.is_empty() {
        bail!(
            "{}: split `{}` has no images to choose a threshold on",
            a.data.display(),
            a.split
        );
    }
    if a.split == "test" {
        eprintln!("note: choosing the threshold on the test split makes that split's figures optimistic; report on other images");
    }
    let mut det = Detector::new(
        modelfile::Model {
            meta: model.meta.clone(),
            net: model.net.clone(),
        },
        device,
    );
    // the threshold decides which boxes count; dx refinement does not change them, and the size
    // check, which would judge the network's own dx here, is left to `detect` and `eval`
    det.refine = None;
    det.size_check = None;
    det.decode.score_threshold = operating_point::GRID[0];
    let (by_id, _) = crate::eval::run_model(&det, &items)?;
    let source = format!("{} split `{}`", a.data.display(), a.split);
    let scoring = SplitScoring::load(&ds, &a.split, &by_id, &source, true)?;
    let images = scoring.images();
    if images.iter().all(|i| i.gt.iter().all(|g| g.difficult)) {
        bail!("{source}: no annotated objects (other than difficult ones) to score a threshold on");
    }
    let rows = operating_point::sweep(&images);
    print_sweep(&rows);
    let chosen_on = format!("{} images of {source}", images.len());
    let Some(op) = operating_point::choose_from(&rows, images.len(), &chosen_on) else {
        bail!("{source}: the model finds no object at any threshold from 0.10 to 0.90; nothing to choose");
    };
    println!(
        "operating point: score {:.2} (precision {:.1} %, recall {:.1} %)",
        op.score_threshold,
        100.0 * op.precision,
        100.0 * op.recall
    );
    match &a.out {
        Some(out) => {
            let meta = odisp_net::ModelMeta {
                operating_point: Some(op),
                ..model.meta
            };
            modelfile::save(out, &meta, model.net)
                .with_context(|| format!("writing {}", out.display()))?;
            println!("wrote {}", out.display());
        }
        None => println!("(no --out: nothing written)"),
    }
    Ok(ExitCode::SUCCESS)
}

fn print_sweep(rows: &[operating_point::SweepRow]) {
    println!("score  precision  recall  F1");
    for r in rows {
        println!(
            "{:.2}   {:>8.1}  {:>6.1}  {:.3}",
            r.score_threshold,
            100.0 * r.precision,
            100.0 * r.recall,
            r.f1
        );
    }
}
