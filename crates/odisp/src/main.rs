//! `odisp`: object disparity from stacked stereo images. The binary only parses arguments and
//! wires the library crates together; each subcommand lives in its own file.

mod bench;
mod bench_track;
mod bench_train;
mod broken_pipe;
mod calibrate;
mod dataset;
mod dataset_rig;
mod demo;
mod detect;
mod eval;
mod eval_track;
mod export;
mod frames;
mod heap;
mod info;
mod int8_check;
mod json_report;
mod kitti;
mod label;
mod models;
mod outputs;
mod pair_check;
mod progress;
mod rig;
mod size_tally;
mod stack;
mod synth;
mod threads;
mod track;
mod train;
mod video;

use clap::{Parser, Subcommand};
use std::process::ExitCode;

#[derive(Parser)]
#[command(
    name = "odisp",
    version,
    about = "Find objects in a stereo pair and measure each object's disparity (and distance) directly",
    long_about = "odisp works on stacked stereo images: the left eye on top, the right eye below, one image of W x 2H. \
Objects are annotated as pairs of boxes (left box, right box) in an extended Pascal VOC file, and their \
object disparity (dx, dy) follows the definition of 'Object Disparity' (Wang, 2021), section 2.\n\n\
Start with `odisp detect` (the bundled model on the bundled samples), then see `odisp <command> --help`.",
    after_help = "Examples:\n  odisp detect\n  odisp detect pair.png --focal 721.5 --baseline 0.54 --draw out/\n  odisp train --data data/train --config configs/od320.toml --out runs/od320\n  odisp eval --data data/test --model runs/od320/best.odisp\n  odisp demo\n  odisp synth --out data/synth --count 500 --seed 1\n  odisp dataset check data/synth\n  odisp stack left.png right.png -o pair.png\n  odisp eval --data data/synth --detections dets.json"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
    /// Largest image, in megapixels, that any command decodes or makes (a guard against
    /// decompression bombs and typos in --resize)
    #[arg(long, global = true, value_name = "N", default_value_t = 100)]
    max_megapixels: u64,
    /// No progress bars or progress lines on long jobs (train, synth, eval, track, ...); results,
    /// warnings and errors are still printed
    #[arg(long, short = 'q', global = true)]
    quiet: bool,
}

#[derive(Subcommand)]
enum Command {
    /// Synthesise a small stereo dataset and check it (a tour of the data side)
    Demo(demo::Args),
    /// Stack a left and a right image (or a side-by-side frame) into one stacked image
    Stack(stack::StackArgs),
    /// Split a stacked image into its left and right eye
    Unstack(stack::UnstackArgs),
    /// Generate a synthetic stereo dataset with exact dense disparity and annotations
    Synth(synth::Args),
    /// Inspect datasets
    #[command(subcommand)]
    Dataset(dataset::Command),
    /// Import the KITTI stereo 2015 or object benchmark into odisp's dataset layout
    #[command(subcommand)]
    Kitti(kitti::Command),
    /// Score detections against a dataset: precision, recall, AP, disparity error, dense comparison
    Eval(eval::Args),
    /// Choose a model's score threshold (its operating point) on a labelled validation split
    Calibrate(calibrate::Args),
    /// Train an OD-SSD detector on a dataset (CPU, resumable)
    Train(train::Args),
    /// Detect objects and measure their disparity and distance in stereo pairs
    Detect(detect::Args),
    /// Label stereo pairs in the browser (pairs of boxes; the right box is proposed)
    Label(label::Args),
    /// Export a model to ONNX (FP32, or INT8 calibrated on a dataset)
    Export(export::Args),
    /// Show a model file's preset, classes, parameter count and size
    Info(info::Args),
    /// Track objects over a stereo sequence or video: ids, distance, closing speed, time to collision
    Track(track::Args),
    /// Score tracks against a synthetic sequence's truth: MOTA, IDF1, distance, speed and TTC errors
    EvalTrack(eval_track::Args),
    /// Time detection per frame: preprocessing, inference, decode + NMS
    Bench(bench::Args),
}

fn main() -> ExitCode {
    broken_pipe::exit_quietly_on_broken_stdout();
    let cli = Cli::parse();
    odisp_core::stereo::set_max_pixels(cli.max_megapixels.saturating_mul(1_000_000));
    progress::set_quiet(cli.quiet);
    let result = match cli.command {
        Command::Demo(a) => demo::run(a),
        Command::Stack(a) => stack::run_stack(a),
        Command::Unstack(a) => stack::run_unstack(a),
        Command::Synth(a) => synth::run(a),
        Command::Dataset(c) => dataset::run(c),
        Command::Kitti(c) => kitti::run(c),
        Command::Eval(a) => eval::run(a),
        Command::Calibrate(a) => calibrate::run(a),
        Command::Train(a) => {
            heap::keep_freed_memory();
            train::run(a)
        }
        Command::Detect(a) => detect::run(a),
        Command::Label(a) => label::run(a),
        Command::Export(a) => export::run(a),
        Command::Info(a) => info::run(a),
        Command::Bench(a) => bench::run(a),
        Command::Track(a) => track::run(a),
        Command::EvalTrack(a) => eval_track::run(a),
    };
    match result {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {}", one_line(&e));
            ExitCode::from(2)
        }
    }
}

/// An error and its causes on one line, each cause once: a cause whose text its parent's message
/// already holds (an I/O error that the message quotes) is not repeated.
fn one_line(e: &anyhow::Error) -> String {
    let mut out = String::new();
    for cause in e.chain() {
        let text = cause.to_string();
        if out.contains(&text) {
            continue;
        }
        if !out.is_empty() {
            out.push_str(": ");
        }
        out.push_str(&text);
    }
    out
}
