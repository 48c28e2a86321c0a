//! `odisp eval-track DATA...`: tracking scored against the ground truth of synthetic sequences.

use crate::frames::FrameSource;
use crate::track::{track_source, StageTimes, TrackerArgs};
use anyhow::{bail, Result};
use odisp_core::tracks::{self, FrameTracks};
use odisp_data::synth::sequence::TRUTH_FILE;
use odisp_track::evaluate::{evaluate_sequences, EvalParams, TrackMetrics};
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(clap::Args)]
#[command(
    after_help = "DATA is a sequence folder (with truth.jsonl, as `odisp synth --frames` writes it) or a \
folder of them. The model and tracker run over every sequence (as `odisp track` does), or --tracks \
scores a tracks file already written (one sequence only).\n\n\
A predicted and a true object match in a frame when their classes agree and their left boxes overlap \
with IoU >= --iou. CLEAR MOT: pairs matched in the previous frame are kept while they still match, \
the rest are assigned by the Kuhn-Munkres method; an id switch is a true object matched to another \
track than before; MOTA = 1 - (misses + false positives + id switches) / true objects. IDF1 matches \
whole true tracks to whole predicted tracks, one to one, maximising shared frames. Objects marked \
difficult (mostly occluded or tiny) are not required and a prediction on one is not counted. \
Distance error is reported by true distance (0-10, 10-20, 20-30, 30+ m), closing-speed error over \
matched objects, TTC error (relative) where the true TTC is under 5 s.\n\n\
Examples:\n  odisp synth --out data/seq-test --frames 60 --fps 10 --count 5 --seed 3001\n  odisp eval-track data/seq-test\n  odisp eval-track data/seq-test/000 --tracks tracks.jsonl --json -"
)]
pub struct Args {
    /// Sequence folders, or folders of them
    #[arg(required = true)]
    pub data: Vec<PathBuf>,
    /// Score this tracks file (JSON lines) instead of running the model (one sequence only)
    #[arg(long, conflicts_with = "model")]
    pub tracks: Option<PathBuf>,
    /// Model file (default: the bundled models/od320.odisp)
    #[arg(long)]
    pub model: Option<PathBuf>,
    #[command(flatten)]
    pub rules: TrackerArgs,
    /// Smallest left-box IoU of a match
    #[arg(long, default_value_t = 0.5)]
    pub iou: f32,
    #[command(flatten)]
    pub json: crate::json_report::JsonArg,
    /// Replace an existing --json file
    #[arg(long)]
    pub force: bool,
    /// Worker threads (default: all cores)
    #[arg(long)]
    pub threads: Option<usize>,
    #[command(flatten)]
    pub engine: crate::models::EngineArgs,
}

/// The sequence folders under the given paths, sorted.
pub fn sequences(data: &[PathBuf]) -> Result<Vec<PathBuf>> {
    let mut out = Vec::new();
    for d in data {
        if d.join(TRUTH_FILE).is_file() {
            out.push(d.clone());
            continue;
        }
        if !d.is_dir() {
            bail!("{}: no such folder", d.display());
        }
        let mut subs: Vec<PathBuf> = std::fs::read_dir(d)?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.join(TRUTH_FILE).is_file())
            .collect();
        if subs.is_empty() {
            bail!(
                "{}: neither a sequence folder (with {TRUTH_FILE}) nor a folder of them; make one with `odisp synth --frames N --out DIR`",
                d.display()
            );
        }
        subs.sort();
        out.extend(subs);
    }
    Ok(out)
}

#[derive(serde::Serialize)]
struct Report<'a> {
    sequences: usize,
    #[serde(flatten)]
    metrics: &'a TrackMetrics,
    detection_ms_per_frame: Option<f64>,
    tracking_ms_per_frame: Option<f64>,
}

pub fn run(a: Args) -> Result<ExitCode> {
    crate::threads::init(a.threads)?;
    if !(a.iou > 0.0 && a.iou <= 1.0) {
        bail!("--iou {}: expected a number in (0, 1]", a.iou);
    }
    let seqs = sequences(&a.data)?;
    a.json.check(a.force, None)?;
    let quiet = a.json.to_stdout();
    let mut pairs: Vec<(Vec<FrameTracks>, Vec<FrameTracks>)> = Vec::new();
    let mut times = StageTimes::default();
    if let Some(t) = &a.tracks {
        if seqs.len() != 1 {
            bail!(
                "--tracks scores one sequence, but {} were given",
                seqs.len()
            );
        }
        if a.rules.given() {
            bail!("--tracks scores a file already written: --score-threshold, --keep-score and --tracker do not apply");
        }
        pairs.push((tracks::load(&seqs[0].join(TRUTH_FILE))?, tracks::load(t)?));
    } else {
        let params = a.rules.params()?;
        let (mut det, choice) =
            crate::models::detector_chosen(a.model.as_deref(), None, &a.engine)?;
        det.decode.score_threshold = a.rules.keep_score.max(1e-4);
        if !quiet {
            println!("model {}", choice.describe(&det));
        }
        let total: usize = seqs.len();
        for (i, s) in seqs.iter().enumerate() {
            let truth = tracks::load(&s.join(TRUTH_FILE))?;
            let src = FrameSource::open(Some(s), None, None, false, None)?;
            let calib = src.sequence.as_ref().map(|i| i.calibration);
            let pb = crate::progress::bar(
                src.len().unwrap_or(0) as u64,
                &format!("sequence {}/{total}", i + 1),
            );
            let mut pred = Vec::new();
            let t = track_source(&det, src, calib.as_ref(), params.clone(), None, |_, r| {
                pb.inc(1);
                pred.push(r.clone());
                Ok(())
            })?;
            pb.finish_and_clear();
            times.frames += t.frames;
            times.detect += t.detect;
            times.track += t.track;
            pairs.push((truth, pred));
        }
    }
    let refs: Vec<(&[FrameTracks], &[FrameTracks])> = pairs
        .iter()
        .map(|(t, p)| (t.as_slice(), p.as_slice()))
        .collect();
    let ep = EvalParams {
        iou: a.iou,
        ..Default::default()
    };
    let m = evaluate_sequences(&refs, &ep).map_err(anyhow::Error::msg)?;
    let timed = times.frames > 0;
    let report = Report {
        sequences: seqs.len(),
        metrics: &m,
        detection_ms_per_frame: timed.then(|| times.per_frame_ms(times.detect)),
        tracking_ms_per_frame: timed.then(|| times.per_frame_ms(times.track)),
    };
    a.json.write(&report)?;
    if !quiet {
        print_report(&report, &ep);
    }
    Ok(ExitCode::SUCCESS)
}

fn print_report(r: &Report, ep: &EvalParams) {
    let m = r.metrics;
    println!(
        "{} sequence{}, {} frames: {} true objects (difficult ones left out), {} predictions",
        r.sequences,
        if r.sequences == 1 { "" } else { "s" },
        m.frames,
        m.gt,
        m.predictions
    );
    println!(
        "MOTA {:.3}  MOTP {:.3}  IDF1 {:.3} (IDP {:.3}, IDR {:.3})",
        m.mota, m.motp, m.idf1, m.idp, m.idr
    );
    println!(
        "  matched {}, missed {}, false positives {}, id switches {} ({:.2} per 100 object-frames)",
        m.true_positives, m.misses, m.false_positives, m.id_switches, m.id_switches_per_100
    );
    println!(
        "  true tracks {}: mostly tracked (>= 80 %) {}, mostly lost (< 20 %) {}",
        m.gt_tracks, m.mostly_tracked, m.mostly_lost
    );
    println!("distance error of matched objects, by true distance:");
    for b in &m.distance {
        let range = match b.hi_m {
            Some(hi) => format!("{:>2.0}-{:<3.0}m", b.lo_m, hi),
            None => format!("{:>2.0}+    m", b.lo_m),
        };
        if b.count == 0 {
            println!("  {range}  -");
        } else {
            println!(
                "  {range}  n {:>5}  mean |error| {:.2} m ({:.1} %); closing speed |error| mean {:.2}, median {:.2} m/s (n {}: {:.0} % with a speed)",
                b.count,
                b.mean_abs_m,
                100.0 * b.mean_rel,
                b.closing_speed_error_mps.mean,
                b.closing_speed_error_mps.median,
                b.closing_speed_error_mps.count,
                100.0 * b.closing_speed_error_mps.count as f64 / b.count as f64
            );
        }
    }
    let s = &m.closing_speed_error_mps;
    println!(
        "closing speed |error|: mean {:.2} m/s, median {:.2} m/s (n {})",
        s.mean, s.median, s.count
    );
    let t = &m.ttc_rel_error;
    println!(
        "TTC under {} s: {} matched objects, {} with a TTC; |error| / TTC mean {:.1} %, median {:.1} %",
        ep.ttc_max_s,
        m.ttc_true,
        m.ttc_predicted,
        100.0 * t.mean,
        100.0 * t.median
    );
    if let (Some(d), Some(k)) = (r.detection_ms_per_frame, r.tracking_ms_per_frame) {
        println!("time per frame: detection {d:.1} ms, tracking {k:.3} ms");
    }
}
