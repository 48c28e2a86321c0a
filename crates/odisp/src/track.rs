//! `odisp track INPUT`: objects tracked over a stereo sequence, with distance, closing speed and
//! time to collision per object and frame.

use crate::frames::{Frame, FrameSource, Prefetch};
use crate::pair_check::Reading;
use crate::rig::calibration_beside;
use crate::video::VideoWriter;
use anyhow::{bail, Context, Result};
use odisp_core::calib::Calibration;
use odisp_core::draw::draw_tracks;
use odisp_core::plural::count_s;
use odisp_core::stereo::save_rgb;
use odisp_core::tracks::{FrameTracks, TracksWriter};
use odisp_net::Detector;
use odisp_track::{Tracker, TrackerParams};
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::{Duration, Instant};

#[derive(clap::Args)]
#[command(
    after_help = "INPUT is a sequence: a folder of stacked frames (left eye on top; side-by-side \
frames with --sbs), a sequence folder written by `odisp synth --frames` (its frames, fps and rig \
are used), or a video file (mp4, mkv, avi, mov, webm, m4v, mpg; stacked or --sbs) decoded by the \
ffmpeg program (`apt-get install ffmpeg`). Or two folders of left and right frames with --left \
and --right. Frames are taken in file-name order; a folder has no timing, so give --fps.\n\n\
Each frame runs the detector (see `odisp detect --help`), then the tracker: a Kalman filter per \
object on its box and on its disparity (filtered in disparity, with the motion of an object whose \
depth changes at a constant rate), detections assigned to tracks by the Kuhn-Munkres method on box \
overlap and disparity agreement. Detections scoring --score-threshold or more start tracks; weaker \
ones down to --keep-score only continue confirmed tracks. A track is reported (and gets its id) \
after 2 hits and survives 0.5 s without a detection. Every rule of the tracker is listed by \
--print-tracker and can be changed with --tracker FILE.\n\n\
Distance Z = f * B / dx, closing speed -dZ/dt and time to collision Z / closing speed (TTC, only \
while the object closes) come from the filtered disparity and its rate, each with its standard \
deviation. TTC needs no calibration (it equals dx over its rate); distance and speed need --focal \
and --baseline, --calib, a sequence folder's rig, or a calibration beside the input: NAME.calib.json \
next to a video or the first frame, or ../Calibration/NAME.json.\n\n\
--out writes JSON lines, one frame per line (docs/FORMAT.md, \"Tracks file\"), each line whole and \
flushed: a run stopped by a broken frame leaves every line before it valid. --draw writes each frame \
with its tracks as PNG; --video writes them as a video (through ffmpeg).\n\n\
Examples:\n  odisp track samples/street-sequence.mp4 --out tracks.jsonl --video tracks.mp4\n  odisp track frames/ --fps 30 --focal 721.5 --baseline 0.54 --out tracks.jsonl\n  odisp track --sbs clip.mp4 --calib calib.json --draw out/\n  odisp track --left left/ --right right/ --fps 15 --out -"
)]
pub struct Args {
    /// A folder of frames, a sequence folder, or a video file
    #[arg(conflicts_with = "left")]
    pub input: Option<PathBuf>,
    /// Folder of left-eye frames (with --right)
    #[arg(long, requires = "right")]
    pub left: Option<PathBuf>,
    /// Folder of right-eye frames (with --left)
    #[arg(long, requires = "left")]
    pub right: Option<PathBuf>,
    /// Frames are side-by-side (left half = left eye)
    #[arg(long)]
    pub sbs: bool,
    /// Frames per second (required for folders of frames; overrides a video's own rate)
    #[arg(long)]
    pub fps: Option<f64>,
    /// Write the tracks as JSON lines to FILE, or `-` for standard output
    #[arg(long, value_name = "FILE")]
    pub out: Option<PathBuf>,
    /// Draw every frame with its tracks into DIR (PNG)
    #[arg(long, value_name = "DIR")]
    pub draw: Option<PathBuf>,
    /// Write every frame with its tracks as a video file (mp4, mkv, ...)
    #[arg(long, value_name = "FILE")]
    pub video: Option<PathBuf>,
    /// Replace existing output files
    #[arg(long)]
    pub force: bool,
    /// Model file (default: the bundled models/od320.odisp)
    #[arg(long)]
    pub model: Option<PathBuf>,
    #[command(flatten)]
    pub rules: TrackerArgs,
    /// Print the tracker's rules as TOML and exit: the defaults, or those --tracker FILE and the
    /// score flags give
    #[arg(long)]
    pub print_tracker: bool,
    #[command(flatten)]
    pub rig: crate::rig::RigArgs,
    /// Worker threads (default: all cores)
    #[arg(long)]
    pub threads: Option<usize>,
    /// Run on inputs whose eyes do not look like two views of one scene
    #[arg(long)]
    pub no_pair_check: bool,
    #[command(flatten)]
    pub engine: crate::models::EngineArgs,
}

/// Default of `--keep-score`: the smallest score of a detection that continues a track, and the
/// detector's threshold while tracking.
pub const DEFAULT_KEEP_SCORE: f32 = 0.3;

/// The tracker flags `track` and `eval-track` share.
#[derive(clap::Args)]
pub struct TrackerArgs {
    /// Smallest score of a detection that starts a track [default: 0.5, or the --tracker file's
    /// birth_score]
    #[arg(long)]
    pub score_threshold: Option<f32>,
    /// Smallest score of a detection that continues a confirmed track
    #[arg(long, default_value_t = DEFAULT_KEEP_SCORE)]
    pub keep_score: f32,
    /// Tracker rules from a TOML file (any field of `odisp track --print-tracker`; the rest keep
    /// their defaults)
    #[arg(long, value_name = "FILE")]
    pub tracker: Option<PathBuf>,
}

impl TrackerArgs {
    pub fn params(&self) -> Result<TrackerParams> {
        params(
            self.tracker.as_deref(),
            self.score_threshold,
            self.keep_score,
        )
    }

    /// Whether any flag differs from its default.
    pub fn given(&self) -> bool {
        self.score_threshold.is_some()
            || self.tracker.is_some()
            || self.keep_score != DEFAULT_KEEP_SCORE
    }
}

/// Time spent per stage over a sequence.
#[derive(Debug, Clone, Copy, Default)]
pub struct StageTimes {
    pub frames: usize,
    pub detect: Duration,
    pub track: Duration,
}

impl StageTimes {
    pub fn per_frame_ms(&self, d: Duration) -> f64 {
        d.as_secs_f64() * 1e3 / self.frames.max(1) as f64
    }
}

/// Focal length times baseline at the frames' width.
pub fn fb_at(calib: &Calibration, eye_width: u32) -> f64 {
    let c = calib.at_width(eye_width);
    c.focal_px * c.baseline_m
}

/// Run the detector and the tracker over every frame of `src`; `each` sees every frame and its
/// tracks as they come.
pub fn track_source(
    det: &Detector,
    src: FrameSource,
    calib: Option<&Calibration>,
    params: TrackerParams,
    pair_check: Option<(Reading, &[PathBuf])>,
    mut each: impl FnMut(&Frame, &FrameTracks) -> Result<()>,
) -> Result<StageTimes> {
    let mut tracker = Tracker::new(params);
    let mut times = StageTimes::default();
    let mut frames = Prefetch::new(src, 2);
    while let Some(frame) = frames.next_frame()? {
        if frame.index == 0 {
            if let Some((reading, inputs)) = pair_check {
                let p = frame
                    .path
                    .clone()
                    .unwrap_or_else(|| PathBuf::from(&frame.name));
                crate::pair_check::check(&frame.pair, &p, reading, inputs)?;
            }
        }
        let t0 = Instant::now();
        let (dets, _) = det.detect_at(&frame.pair, calib.map(|c| c.baseline_m));
        let t1 = Instant::now();
        let fb = calib.map(|c| fb_at(c, frame.pair.width()));
        let objects = tracker.update(frame.time_s, &dets, fb);
        times.track += t1.elapsed();
        times.detect += t1 - t0;
        times.frames += 1;
        let record = FrameTracks {
            frame: frame.index as u64,
            time_s: frame.time_s,
            image: Some(frame.name.clone()),
            objects,
        };
        each(&frame, &record)?;
    }
    Ok(times)
}

/// The rig for a sequence: the flags, else the sequence folder's, else one beside the input (a
/// video, or the first frame).
fn calibration(a: &Args, src: &FrameSource, eye_width: u32) -> Result<Option<Calibration>> {
    if let Some(c) = a.rig.given(eye_width)? {
        return Ok(Some(c));
    }
    if let Some(info) = &src.sequence {
        return Ok(Some(info.calibration));
    }
    match src.files().first().and_then(|p| calibration_beside(p)) {
        Some(c) => Ok(Some(Calibration::load_json(&c)?)),
        None => Ok(None),
    }
}

/// The tracker's rules: defaults, changed by a TOML file (`--tracker`), then by the score flags.
fn params(file: Option<&Path>, birth: Option<f32>, keep: f32) -> Result<TrackerParams> {
    if !birth.is_none_or(|b| (0.0..=1.0).contains(&b)) || !(0.0..=1.0).contains(&keep) {
        bail!("--score-threshold and --keep-score must lie in [0, 1]");
    }
    let mut p = match file {
        Some(f) => {
            let text = std::fs::read_to_string(f).with_context(|| f.display().to_string())?;
            toml::from_str::<TrackerParams>(&text).map_err(|e| {
                let line = e.span().map_or(String::new(), |s| {
                    format!(":{}", text.get(..s.start).unwrap_or(&text).matches('\n').count() + 1)
                });
                anyhow::anyhow!(
                    "{}{line}: {} (expected tracker fields as `odisp track --print-tracker` lists them)",
                    f.display(),
                    e.message().trim()
                )
            })?
        }
        None => TrackerParams::default(),
    };
    if let Some(b) = birth {
        p.birth_score = b as f64;
    }
    if keep as f64 > p.birth_score {
        bail!(
            "--keep-score {keep} is above the score that starts a track ({}); it must be at most that",
            p.birth_score
        );
    }
    p.validate().map_err(|e| {
        anyhow::anyhow!(
            "{}{e}",
            file.map_or(String::new(), |f| format!("{}: ", f.display()))
        )
    })?;
    Ok(p)
}

/// The tracker's rules as TOML, every field with its default.
pub fn tracker_toml(p: &TrackerParams) -> String {
    format!(
        "# odisp tracker rules (odisp track --tracker FILE); see `odisp track --help`\n{}",
        toml::to_string(p).expect("parameters serialise")
    )
}

pub fn run(a: Args) -> Result<ExitCode> {
    let params = a.rules.params()?;
    if a.print_tracker {
        print!("{}", tracker_toml(&params));
        return Ok(ExitCode::SUCCESS);
    }
    crate::threads::init(a.threads)?;
    a.rig.check()?;
    let src = FrameSource::open(
        a.input.as_deref(),
        a.left.as_deref(),
        a.right.as_deref(),
        a.sbs,
        a.fps,
    )?;
    let stdout_json = a.out.as_deref() == Some(Path::new("-"));
    let (mut det, choice) = crate::models::detector_chosen(a.model.as_deref(), None, &a.engine)?;
    det.decode.score_threshold = a.rules.keep_score.max(1e-4);
    let say = |s: String| {
        if stdout_json {
            eprintln!("{s}")
        } else {
            println!("{s}")
        }
    };
    say(format!("model {}", choice.describe(&det)));
    // outputs: never an input, never replaced without --force
    let inputs = crate::outputs::Inputs::new(src.files());
    let mut writer = match &a.out {
        Some(p) if p == Path::new("-") => Some(TracksWriter::to_stream(
            Box::new(std::io::stdout()),
            "standard output",
        )),
        Some(p) => {
            inputs.check_output(p, a.force)?;
            Some(TracksWriter::create(p)?)
        }
        None => None,
    };
    if let Some(d) = &a.draw {
        std::fs::create_dir_all(d).with_context(|| d.display().to_string())?;
    }
    if let Some(v) = &a.video {
        inputs.check_output(v, a.force)?;
    }
    let reading = match (&a.left, a.sbs) {
        (Some(_), _) => Reading::Eyes,
        (None, true) => Reading::SideBySide,
        (None, false) => Reading::Stacked,
    };
    let given: Vec<PathBuf> = a.input.iter().cloned().collect();
    let mut video: Option<VideoWriter> = None;
    let mut ids = std::collections::BTreeSet::new();
    let mut with_ttc = 0usize;
    let fps = src.fps();
    let pb = crate::progress::bar(src.len().unwrap_or(0) as u64, "track");
    let rig = calibration(&a, &src, src.eye_width()?)?;
    if rig.is_none() {
        say("no calibration (--focal/--baseline, --calib): distances and speeds are left out; TTC needs none".into());
    }
    let check = (!a.no_pair_check).then_some((reading, given.as_slice()));
    let times = track_source(&det, src, rig.as_ref(), params, check, |frame, record| {
        pb.inc(1);
        ids.extend(record.objects.iter().map(|o| o.track));
        with_ttc += record.objects.iter().filter(|o| o.ttc_s.is_some()).count();
        if let Some(w) = writer.as_mut() {
            w.write(record)?;
        }
        if a.draw.is_some() || a.video.is_some() {
            let caption = format!("frame {}  {:.2} s", frame.index, frame.time_s);
            let img = draw_tracks(&frame.pair, &record.objects, &caption);
            if let Some(d) = &a.draw {
                let out = d.join(format!("{:06}.png", frame.index));
                inputs.check_output(&out, a.force)?;
                save_rgb(&img, &out)?;
            }
            if let Some(v) = &a.video {
                if video.is_none() {
                    video = Some(VideoWriter::create(v, img.width(), img.height(), fps)?);
                }
                video.as_mut().expect("opened").write(&img)?;
            }
        }
        if writer.is_none() && a.draw.is_none() && a.video.is_none() {
            println!("{}", frame_line(record));
        }
        Ok(())
    });
    pb.finish_and_clear();
    // a video is finished even when a frame failed, so that what was written plays
    if let Some(v) = video.take() {
        v.finish()?;
    }
    let times = times?;
    say(format!(
        "{} at {fps} fps: {}, {} with a time to collision; detection {:.1} ms, tracking {:.3} ms per frame",
        count_s(times.frames, "frame"),
        count_s(ids.len(), "track"),
        count_s(with_ttc, "object"),
        times.per_frame_ms(times.detect),
        times.per_frame_ms(times.track)
    ));
    for (what, p) in [
        ("tracks", &a.out),
        ("pictures", &a.draw),
        ("video", &a.video),
    ] {
        if let Some(p) = p.as_ref().filter(|p| p.as_path() != Path::new("-")) {
            say(format!("{what}: {}", p.display()));
        }
    }
    Ok(ExitCode::SUCCESS)
}

/// One frame as a line of text: `frame 12 (1.20 s): #3 car 14.2 m +2.1 m/s TTC 6.8 s; ...`.
fn frame_line(r: &FrameTracks) -> String {
    let objs: Vec<String> = r
        .objects
        .iter()
        .map(|o| {
            let mut s = format!("#{} {} dx {:.1}", o.track, o.class, o.dx);
            if let Some(z) = o.distance_m {
                s.push_str(&format!(" {z:.1} m"));
            }
            if let Some(v) = o.closing_speed_mps {
                s.push_str(&format!(" {v:+.1} m/s"));
            }
            if let Some(t) = o.ttc_s {
                s.push_str(&format!(" TTC {t:.1} s"));
            }
            s
        })
        .collect();
    format!(
        "frame {} ({:.2} s): {}",
        r.frame,
        r.time_s,
        if objs.is_empty() {
            "-".into()
        } else {
            objs.join("; ")
        }
    )
}
