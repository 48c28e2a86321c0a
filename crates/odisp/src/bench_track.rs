//! `odisp bench --track INPUT`: the whole tracking pipeline's time per frame, stage by stage, as
//! `odisp track` runs it: frames are read and decoded one ahead on their own thread, so "wait for
//! frame" is only the part of decoding that detection did not hide; then detection
//! (preprocessing, network, decode, refinement) and the tracker.

use crate::bench::{stats, Args};
use crate::frames::{FrameSource, Prefetch};
use anyhow::{bail, Result};
use odisp_core::plural::{count, count_s};
use odisp_track::Tracker;
use std::path::Path;
use std::process::ExitCode;
use std::time::{Duration, Instant};

pub fn run(a: &Args, input: &Path) -> Result<ExitCode> {
    let (mut det, choice) =
        crate::models::detector_chosen(a.model.as_deref(), a.preset.as_deref(), &a.engine)?;
    let params = crate::track::TrackerArgs {
        score_threshold: None,
        keep_score: crate::track::DEFAULT_KEEP_SCORE,
        tracker: a.tracker.clone(),
    }
    .params()?;
    // the detector's threshold is the tracker's keep score, as in `odisp track`
    det.decode.score_threshold = crate::track::DEFAULT_KEEP_SCORE;
    let mut read = Vec::new();
    let mut detect = Vec::new();
    let mut track = Vec::new();
    let mut total = Vec::new();
    let mut seen = 0usize;
    let mut passes = 0usize;
    while total.len() < a.iters {
        let src = FrameSource::open(Some(input), None, None, false, a.fps)?;
        let fb = src
            .sequence
            .as_ref()
            .map(|i| crate::track::fb_at(&i.calibration, i.eye_width));
        let mut src = Prefetch::new(src, 2);
        let mut tracker = Tracker::new(params.clone());
        passes += 1;
        let mut frames_this_pass = 0;
        loop {
            let t0 = Instant::now();
            let Some(frame) = src.next_frame()? else {
                break;
            };
            let t1 = Instant::now();
            let (dets, _) = det.detect(&frame.pair);
            let t2 = Instant::now();
            let objects = tracker.update(frame.time_s, &dets, fb);
            let t3 = Instant::now();
            std::hint::black_box(objects);
            frames_this_pass += 1;
            seen += 1;
            if seen > a.warmup {
                read.push(t1 - t0);
                detect.push(t2 - t1);
                track.push(t3 - t2);
                total.push(t3 - t0);
            }
            if total.len() >= a.iters {
                break;
            }
        }
        if frames_this_pass == 0 {
            bail!("{}: the sequence has no frames", input.display());
        }
    }
    let mean =
        |v: &[Duration]| v.iter().map(|d| d.as_secs_f64()).sum::<f64>() * 1e3 / v.len() as f64;
    let rows = [
        ("wait for frame", &read),
        ("detect", &detect),
        ("track", &track),
        ("total", &total),
    ];
    if a.json.json.is_some() {
        let mut m = serde_json::Map::new();
        m.insert("engine".into(), choice.describe(&det).into());
        m.insert("frames".into(), total.len().into());
        for (name, v) in rows {
            let (p50, p90) = stats(v.clone());
            m.insert(
                name.replace(' ', "_"),
                serde_json::json!({"median_ms": p50, "p90_ms": p90, "mean_ms": mean(v)}),
            );
        }
        m.insert("frames_per_s".into(), (1e3 / mean(&total)).into());
        a.json.write(&m)?;
        if a.json.to_stdout() {
            return Ok(ExitCode::SUCCESS);
        }
    }
    println!("model {}", choice.describe(&det));
    println!(
        "{} timed ({} over {}, {} untimed), {}",
        count_s(total.len(), "frame"),
        count(passes, "pass", "passes"),
        input.display(),
        count_s(a.warmup, "warm-up frame"),
        count_s(rayon::current_num_threads(), "thread")
    );
    println!(
        "  {:<14} {:>9} {:>9} {:>9}",
        "stage", "median", "p90", "mean"
    );
    for (name, v) in rows {
        let (p50, p90) = stats(v.clone());
        println!(
            "  {name:<14} {p50:>6.3} ms {p90:>6.3} ms {:>6.3} ms",
            mean(v)
        );
    }
    println!("  {:.1} frames/s (from the mean total)", 1e3 / mean(&total));
    Ok(ExitCode::SUCCESS)
}
