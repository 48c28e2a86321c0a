//! `odisp train --data DIR --out RUN [--config FILE | --from-scratch] [--init MODEL] [--resume]`.

use anyhow::{anyhow, Result};
use indicatif::{ProgressBar, ProgressStyle};
use odisp_net::config::TrainConfig;
use odisp_net::train::{train, Progress, TrainRun};
use std::collections::VecDeque;
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Mutex;
use std::time::{Duration, Instant};

#[derive(clap::Args)]
#[command(
    after_help = "With no --config, `odisp train --data DIR --out RUN` fine-tunes the bundled model (models/od320.odisp, or --init MODEL) with the released fine-tune recipe (configs/finetune.toml): the classes of the training data (known ones keep their weights, a new one starts from the known class the model takes its objects for, the mapping is printed and stored in the model), epochs chosen from the number of training images (about 6,400 images seen, 3 to 30 epochs), early stopping after 3 validations without a better score in the second half of the schedule, and a validation split carved from the training images when the dataset has none (every k-th image, a tenth, at most 200, listed in RUN/val-carved.txt). --from-scratch trains a fresh network with the defaults instead; --config FILE runs any recipe (every field: configs/od320.toml; the flags below override single fields), from fresh weights unless --init MODEL is given (`--config configs/finetune.toml --init models/od320.odisp` is the default run with a field changed).\n\n\
The run folder gets config.toml, log.jsonl (per validation: train loss, validation precision, recall and mean |dx error|), steps.jsonl, state.json + ckpt-STEP.odisp/.optim + last.odisp (every checkpoint_steps steps; `--resume` continues from them, the same batches in the same order), best.odisp (best validation score) and curve.png. A loss that becomes NaN or infinite stops the run with the step named; the last good checkpoint stays. Without a terminal, progress is one line a minute (loss, images/s over the last 100 steps, time per step and ETA over about the last ten minutes).\n\n\
Examples:\n  odisp train --data my-pairs --out runs/mine\n  odisp train --data my-pairs --out runs/mine --resume\n  odisp train --data my-pairs --preview preview/\n  odisp synth --out data/train --count 4000 --seed 1 --val-fraction 0.05 --test-fraction 0\n  odisp train --data data/train --from-scratch --out runs/scratch\n  odisp train --data data/train --config configs/od320.toml --out runs/od320"
)]
pub struct Args {
    /// Dataset folder: VOC layout with ImageSets/Main/{train,val}.txt, or a flat folder of stacked
    /// images beside their .xml files (all of them train; validation is carved when missing)
    #[arg(long)]
    pub data: PathBuf,
    /// More training images: the split `train` of this dataset folder (every image of a folder
    /// without split files) joins --data's; its other splits are not used, and validation comes
    /// from --data.
    /// Repeat for several folders. E.g. synthetic pairs of the classes the model already knows
    /// beside your own, or object-free negatives (`odisp synth` with `empty = 1`)
    #[arg(long, value_name = "DIR")]
    pub extra_data: Vec<PathBuf>,
    /// Run folder for checkpoints, logs and the curve
    #[arg(long, required_unless_present = "preview")]
    pub out: Option<PathBuf>,
    /// TOML configuration; fields not given keep their defaults [default: the fine-tune recipe
    /// configs/finetune.toml from the bundled model; with --resume, the run's own config.toml]
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Train a fresh network (default settings, or --config's) instead of fine-tuning the bundled
    /// model
    #[arg(long, conflicts_with = "init")]
    pub from_scratch: bool,
    /// Continue the run in --out from its last checkpoint
    #[arg(long)]
    pub resume: bool,
    /// Override: input preset (od320, od640 or od640f8)
    #[arg(long)]
    pub preset: Option<String>,
    /// Override: epochs (0 = chosen from the number of training images)
    #[arg(long)]
    pub epochs: Option<usize>,
    /// Override: batch size
    #[arg(long)]
    pub batch: Option<usize>,
    /// Override: peak learning rate
    #[arg(long)]
    pub lr: Option<f64>,
    /// Override: random seed
    #[arg(long)]
    pub seed: Option<u64>,
    /// Override: classes, comma-separated, in label order
    #[arg(long, value_delimiter = ',')]
    pub classes: Option<Vec<String>>,
    /// Override: training split
    #[arg(long)]
    pub train_split: Option<String>,
    /// Override: validation split
    #[arg(long)]
    pub val_split: Option<String>,
    /// Stop after this many steps in this invocation (the run stays resumable)
    #[arg(long)]
    pub max_steps: Option<usize>,
    /// Start this new run from a model's weights (a run's last.odisp, best.odisp or checkpoint of the
    /// same preset, or of one with the same layers: an od320 model starts an od640f8 run, whose
    /// seventh map starts fresh) with a fresh optimiser and schedule [default without --config: the
    /// bundled models/od320.odisp]
    #[arg(long, conflicts_with = "resume")]
    pub init: Option<PathBuf>,
    /// Worker threads (default: all cores)
    #[arg(long)]
    pub threads: Option<usize>,
    /// Do not train: draw the batch of step --preview-step after augmentation (boxes and dx as
    /// the network is taught them) as PNGs into this folder, and exit
    #[arg(long, value_name = "DIR")]
    pub preview: Option<PathBuf>,
    /// The step whose batch --preview draws
    #[arg(long, default_value_t = 0, requires = "preview")]
    pub preview_step: usize,
    /// Device to train on: cpu (burn's flex backend), or in builds with the feature of that name
    /// cuda[:N], wgpu, tch[:cuda:N]
    #[arg(long, default_value = "cpu")]
    pub device: String,
}

struct Bars {
    pb: Mutex<ProgressBar>,
    /// Without a terminal the bar is hidden: a plain progress line instead, every
    /// [`PLAIN_EVERY`] (and at the end of a stage).
    plain: Mutex<Plain>,
}

/// How often a plain progress line is written when no terminal shows the bar.
const PLAIN_EVERY: Duration = Duration::from_secs(60);

/// What the plain lines of one stage need beyond the (hidden) bar's own state.
struct Plain {
    last: Instant,
    /// (seconds into the stage, position) at the stage's start and at each line since, the
    /// oldest about [`RATE_WINDOW`] back: the rate of the lines. The first is the stage's first
    /// position (a resumed run starts past 0), so the rate counts only the steps this process
    /// made.
    marks: VecDeque<(f64, u64)>,
}

/// The plain lines' rate and ETA are those of about the last ten minutes, so that a pause
/// (a suspended process, a machine asleep) or a slow start stops counting once it is that far
/// behind; validation passes inside the window are counted, as they recur.
const RATE_WINDOW: f64 = 600.0;

impl Plain {
    fn new() -> Plain {
        Plain {
            last: Instant::now(),
            marks: VecDeque::new(),
        }
    }
}

/// Seconds per step over the marks (see [`Plain::marks`]) after adding `(now, pos)`: from the
/// newest mark that is at least `window` seconds old (else the oldest) to now. Marks older than
/// that one are dropped.
fn seconds_per_step(marks: &mut VecDeque<(f64, u64)>, now: f64, pos: u64, window: f64) -> f64 {
    marks.push_back((now, pos));
    while marks.len() > 2 && marks[1].0 <= now - window {
        marks.pop_front();
    }
    let (t0, p0) = marks[0];
    (now - t0) / pos.saturating_sub(p0).max(1) as f64
}

impl Bars {
    fn new() -> Bars {
        Bars {
            pb: Mutex::new(ProgressBar::hidden()),
            plain: Mutex::new(Plain::new()),
        }
    }

    /// The plain line for the bar's position, when one is due.
    fn plain_line(&self, pb: &ProgressBar) {
        if !pb.is_hidden() || crate::progress::quiet() {
            return;
        }
        let (pos, len) = (pb.position(), pb.length().unwrap_or(0));
        let mut p = self.plain.lock().expect("plain");
        if p.marks.is_empty() {
            p.marks.push_back((0.0, pos.saturating_sub(1)));
        }
        let now = Instant::now();
        if now.duration_since(p.last) < PLAIN_EVERY && pos < len {
            return;
        }
        p.last = now;
        let per = seconds_per_step(&mut p.marks, pb.elapsed().as_secs_f64(), pos, RATE_WINDOW);
        let eta = per * len.saturating_sub(pos) as f64;
        eprintln!(
            "{} {pos}/{len} {} ({per:.1} s each, eta {})",
            pb.prefix(),
            pb.message(),
            clock(eta)
        );
    }
}

/// `1 h 05 min`, `12 min`, `40 s`.
fn clock(secs: f64) -> String {
    let s = secs.round() as u64;
    if s >= 3600 {
        format!("{} h {:02} min", s / 3600, (s % 3600) / 60)
    } else if s >= 60 {
        format!("{} min", s / 60)
    } else {
        format!("{s} s")
    }
}

impl Progress for Bars {
    fn stage(&self, msg: &str, len: u64) {
        *self.plain.lock().expect("plain") = Plain::new();
        let pb = crate::progress::new_bar(len);
        pb.set_style(
            ProgressStyle::with_template(
                "{prefix} [{bar:30}] {pos}/{len} {msg} ({per_sec}, eta {eta})",
            )
            .expect("template")
            .progress_chars("=> "),
        );
        pb.set_prefix(msg.to_string());
        *self.pb.lock().expect("bar") = pb;
    }
    fn tick(&self) {
        let pb = self.pb.lock().expect("bar");
        pb.inc(1);
        self.plain_line(&pb);
    }
    fn set_position(&self, pos: u64) {
        let pb = self.pb.lock().expect("bar");
        pb.set_position(pos);
        self.plain_line(&pb);
    }
    fn message(&self, msg: String) {
        self.pb.lock().expect("bar").set_message(msg);
    }
    fn println(&self, msg: String) {
        let pb = self.pb.lock().expect("bar");
        if pb.is_hidden() {
            eprintln!("{msg}");
        } else {
            pb.println(msg);
        }
    }
    fn finish(&self) {
        self.pb.lock().expect("bar").finish_and_clear();
    }
}

/// Where a run's recipe comes from.
enum Recipe {
    /// `--config FILE`.
    File(PathBuf),
    /// The run's own `config.toml` (`--resume` without `--config`).
    Run(PathBuf),
    /// `--from-scratch` without a config: the defaults.
    Defaults,
    /// The released fine-tune recipe.
    Finetune,
}

fn recipe(a: &Args) -> Recipe {
    match (&a.config, &a.out) {
        (Some(p), _) => Recipe::File(p.clone()),
        (None, Some(out)) if a.resume => Recipe::Run(out.join("config.toml")),
        _ if a.from_scratch => Recipe::Defaults,
        _ => Recipe::Finetune,
    }
}

pub fn config(a: &Args) -> Result<TrainConfig> {
    let mut cfg = match recipe(a) {
        Recipe::File(p) => TrainConfig::load(&p).map_err(|e| anyhow!(e))?,
        Recipe::Run(p) => TrainConfig::load(&p).map_err(|e| anyhow!("--resume: {e}"))?,
        Recipe::Defaults => TrainConfig::default(),
        Recipe::Finetune => TrainConfig::finetune(),
    };
    if let Some(v) = &a.preset {
        cfg.preset = v.clone();
    }
    if let Some(v) = a.epochs {
        cfg.epochs = v;
    }
    if let Some(v) = a.batch {
        cfg.batch = v;
    }
    if let Some(v) = a.lr {
        cfg.lr = v;
    }
    if let Some(v) = a.seed {
        cfg.seed = v;
    }
    if let Some(v) = &a.classes {
        cfg.classes = v.clone();
    }
    if let Some(v) = &a.train_split {
        cfg.train_split = v.clone();
    }
    if let Some(v) = &a.val_split {
        cfg.val_split = v.clone();
    }
    cfg.validate().map_err(|e| anyhow!(e))?;
    Ok(cfg)
}

pub fn run(a: Args) -> Result<ExitCode> {
    crate::threads::init(a.threads)?;
    let cfg = config(&a)?;
    if let Some(dir) = &a.preview {
        let files = odisp_net::preview::preview(&a.data, &cfg, a.preview_step, dir)?;
        println!(
            "drew {} augmented images of step {} into {}",
            files.len(),
            a.preview_step,
            dir.display()
        );
        return Ok(ExitCode::SUCCESS);
    }
    let out = a
        .out
        .clone()
        .expect("clap requires --out without --preview");
    let command = std::env::args().collect::<Vec<_>>().join(" ");
    let init = match (&a.init, recipe(&a)) {
        (Some(p), _) => Some(p.clone()),
        (None, Recipe::Finetune) => {
            let p = crate::models::bundled(crate::models::BUNDLED_MODEL).ok_or_else(|| {
                anyhow!(
                    "no --config given, so this run fine-tunes the bundled {}, which was not found (looked in $ODISP_HOME, the current folder and above the executable); pass --init MODEL, --from-scratch or --config FILE",
                    crate::models::BUNDLED_MODEL
                )
            })?;
            eprintln!(
                "fine-tuning {} with the fine-tune recipe (configs/finetune.toml); --from-scratch or --config FILE for another",
                p.display()
            );
            Some(p)
        }
        (None, _) => None,
    };
    let run = TrainRun {
        data_dir: a.data.clone(),
        extra_data: a.extra_data.clone(),
        out: out.clone(),
        cfg,
        resume: a.resume,
        command,
        max_steps: a.max_steps,
        init,
        device: odisp_net::device::parse_device(&a.device).map_err(anyhow::Error::msg)?,
    };
    let bars = Bars::new();
    let state = train(&run, &bars)?;
    let curve = out.join("curve.png");
    odisp_net::curve::draw(&out, &curve)?;
    println!(
        "trained {} ({:.0} s); best epoch {}; models in {} (best.odisp, last.odisp); curve {}",
        odisp_core::plural::count_s(state.step, "step"),
        state.seconds,
        state.best_epoch.map_or("-".into(), |e| e.to_string()),
        out.display(),
        curve.display()
    );
    let best = out.join("best.odisp");
    if let Ok((meta, _)) = odisp_net::modelfile::read_meta(&best) {
        println!(
            "best.odisp reports detections at score {}",
            crate::models::describe_score_threshold(None, &meta)
        );
    }
    Ok(ExitCode::SUCCESS)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The plain lines' seconds per step cover about the last window: a pause long behind stops
    /// counting, one inside it still counts.
    #[test]
    fn the_plain_lines_rate_forgets_what_is_a_window_behind() {
        let mut marks: VecDeque<(f64, u64)> = [(0.0, 0)].into();
        // a line a minute at 60 steps a minute, a 20-minute pause after the third
        assert_eq!(seconds_per_step(&mut marks, 60.0, 60, 600.0), 1.0);
        assert_eq!(seconds_per_step(&mut marks, 120.0, 120, 600.0), 1.0);
        assert_eq!(seconds_per_step(&mut marks, 180.0, 180, 600.0), 1.0);
        // after the pause: the line that follows it counts it
        let after = seconds_per_step(&mut marks, 1440.0, 240, 600.0);
        assert!(after > 5.0, "{after}");
        // ten minutes later, from the first line past the pause on: one second a step again
        let mut t = 1440.0;
        let mut pos = 240;
        let mut per = 0.0;
        for _ in 0..11 {
            (t, pos) = (t + 60.0, pos + 60);
            per = seconds_per_step(&mut marks, t, pos, 600.0);
        }
        assert_eq!(per, 1.0);
        assert!(marks.len() <= 12, "{} marks kept", marks.len());
    }
}
