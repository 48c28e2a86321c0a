//! Stereo sequences as frames in time order: a folder of stacked (or side-by-side) frames, two
//! folders of left and right frames, a sequence folder written by `odisp synth --frames`, or a
//! video file (stacked or side by side, decoded by ffmpeg, see [`crate::video`]).

use crate::detect::expand_inputs;
use crate::video::{is_video, VideoReader};
use anyhow::{bail, Result};
use odisp_core::stereo::StereoPair;
use odisp_data::synth::sequence::{read_info, SequenceInfo, SEQUENCE_FILE};
use std::path::{Path, PathBuf};

/// One frame.
pub struct Frame {
    pub index: usize,
    pub time_s: f64,
    /// The frame's file, or `video.mp4#N`.
    pub name: String,
    /// The frame's image file, when it has one (for a calibration beside it).
    pub path: Option<PathBuf>,
    pub pair: StereoPair,
}

enum Kind {
    Files(Vec<PathBuf>),
    Eyes(Vec<PathBuf>, Vec<PathBuf>),
    Video(Box<VideoReader>, PathBuf),
}

/// Where the frames come from and how their eyes are laid out.
pub struct FrameSource {
    kind: Kind,
    sbs: bool,
    fps: f64,
    next: usize,
    /// Set when the input is a sequence folder of `odisp synth --frames`.
    pub sequence: Option<SequenceInfo>,
    /// The sequence folder, when the input is one.
    pub sequence_dir: Option<PathBuf>,
}

impl FrameSource {
    /// `input` (a folder, a sequence folder or a video), or `left`/`right` folders; `fps` is
    /// required where the input has no timing of its own.
    pub fn open(
        input: Option<&Path>,
        left: Option<&Path>,
        right: Option<&Path>,
        sbs: bool,
        fps: Option<f64>,
    ) -> Result<FrameSource> {
        if let Some(f) = fps {
            if !(f.is_finite() && f > 0.0 && f <= 1000.0) {
                bail!("--fps {f}: expected a number of frames per second in (0, 1000]");
            }
        }
        let need_fps = |what: &str| -> Result<f64> {
            fps.ok_or_else(|| {
                anyhow::anyhow!(
                    "{what} has no timing: give its frame rate with --fps (e.g. --fps 10)"
                )
            })
        };
        if let (Some(l), Some(r)) = (left, right) {
            let (lf, rf) = (frames_of(l)?, frames_of(r)?);
            if lf.len() != rf.len() {
                bail!(
                    "--left {} has {} frames but --right {} has {}; both folders must hold the same frames",
                    l.display(),
                    lf.len(),
                    r.display(),
                    rf.len()
                );
            }
            let fps = need_fps("a pair of frame folders")?;
            return Ok(FrameSource::new(Kind::Eyes(lf, rf), false, fps));
        }
        let Some(input) = input else {
            bail!("give a sequence: a folder of frames, a video file, or --left DIR --right DIR");
        };
        if input.is_file() && is_video(input) {
            let reader = VideoReader::open(input)?;
            let fps = match (fps, reader.info.fps) {
                (Some(f), _) | (None, Some(f)) => f,
                (None, None) => need_fps(&input.display().to_string())?,
            };
            return Ok(FrameSource::new(
                Kind::Video(Box::new(reader), input.to_path_buf()),
                sbs,
                fps,
            ));
        }
        if input.is_file() {
            bail!(
                "{}: a single image is not a sequence; give a folder of frames or a video ({}), or use `odisp detect` for one pair",
                input.display(),
                crate::video::VIDEO_EXTENSIONS.join(", ")
            );
        }
        if input.join(SEQUENCE_FILE).is_file() {
            let info = read_info(input)?;
            let files = frames_of(&input.join("JPEGImages"))?;
            let mut s = FrameSource::new(Kind::Files(files), false, fps.unwrap_or(info.fps));
            s.sequence = Some(info);
            s.sequence_dir = Some(input.to_path_buf());
            return Ok(s);
        }
        let files = frames_of(input)?;
        let fps = need_fps(&format!("the folder {}", input.display()))?;
        Ok(FrameSource::new(Kind::Files(files), sbs, fps))
    }

    fn new(kind: Kind, sbs: bool, fps: f64) -> Self {
        FrameSource {
            kind,
            sbs,
            fps,
            next: 0,
            sequence: None,
            sequence_dir: None,
        }
    }

    pub fn fps(&self) -> f64 {
        self.fps
    }

    /// Number of frames, when known before reading (not for video).
    pub fn len(&self) -> Option<usize> {
        match &self.kind {
            Kind::Files(f) | Kind::Eyes(f, _) => Some(f.len()),
            Kind::Video(..) => None,
        }
    }

    /// Per-eye width of the frames (from the first file's header or the video's size).
    pub fn eye_width(&self) -> Result<u32> {
        let (w, halve) = match &self.kind {
            Kind::Files(f) => (dims(&f[0])?, self.sbs),
            Kind::Eyes(l, _) => (dims(&l[0])?, false),
            Kind::Video(r, _) => (r.info.width, self.sbs),
        };
        Ok(if halve { w / 2 } else { w })
    }

    /// Input files, for the check that no output overwrites one.
    pub fn files(&self) -> Vec<&Path> {
        match &self.kind {
            Kind::Files(f) => f.iter().map(|p| p.as_path()).collect(),
            Kind::Eyes(l, r) => l.iter().chain(r).map(|p| p.as_path()).collect(),
            Kind::Video(_, p) => vec![p.as_path()],
        }
    }

    /// The next frame, `None` after the last.
    pub fn next_frame(&mut self) -> Result<Option<Frame>> {
        let k = self.next;
        let time_s = k as f64 / self.fps;
        let sbs = self.sbs;
        let frame = match &mut self.kind {
            Kind::Files(files) => {
                let Some(p) = files.get(k) else {
                    return Ok(None);
                };
                let pair = if sbs {
                    StereoPair::load_sbs(p)?
                } else {
                    StereoPair::load_stacked(p)?
                };
                Frame {
                    index: k,
                    time_s,
                    name: p.display().to_string(),
                    path: Some(p.clone()),
                    pair,
                }
            }
            Kind::Eyes(l, r) => {
                let (Some(a), Some(b)) = (l.get(k), r.get(k)) else {
                    return Ok(None);
                };
                Frame {
                    index: k,
                    time_s,
                    name: a.display().to_string(),
                    path: Some(a.clone()),
                    pair: StereoPair::load_pair(a, b)?,
                }
            }
            Kind::Video(reader, path) => {
                let Some(img) = reader.next_frame()? else {
                    return Ok(None);
                };
                let name = format!("{}#{k}", path.display());
                let pair = if sbs {
                    StereoPair::from_sbs(&img, &name)?
                } else {
                    StereoPair::from_stacked(&img, &name)?
                };
                Frame {
                    index: k,
                    time_s,
                    name,
                    path: None,
                    pair,
                }
            }
        };
        self.next += 1;
        Ok(Some(frame))
    }
}

fn dims(p: &Path) -> Result<u32> {
    let (w, _) = image::image_dimensions(p)
        .map_err(|e| anyhow::anyhow!("{}: cannot read the image's size: {e}", p.display()))?;
    Ok(w)
}

fn frames_of(dir: &Path) -> Result<Vec<PathBuf>> {
    if !dir.is_dir() {
        if dir.exists() {
            bail!("{}: expected a folder of frames", dir.display());
        }
        bail!("{}: no such folder", dir.display());
    }
    expand_inputs(&[dir.to_path_buf()])
}

/// Frames read one ahead on a thread of their own, so that decoding the next frame overlaps
/// detecting this one.
pub struct Prefetch {
    rx: std::sync::mpsc::Receiver<Result<Option<Frame>>>,
    worker: Option<std::thread::JoinHandle<()>>,
}

impl Prefetch {
    /// Start reading `src` ahead (at most `depth` frames waiting).
    pub fn new(mut src: FrameSource, depth: usize) -> Self {
        let (tx, rx) = std::sync::mpsc::sync_channel(depth.max(1));
        let worker = std::thread::spawn(move || loop {
            let r = src.next_frame();
            let end = !matches!(r, Ok(Some(_)));
            if tx.send(r).is_err() || end {
                break;
            }
        });
        Prefetch {
            rx,
            worker: Some(worker),
        }
    }

    /// The next frame, `None` after the last (or an error, after which there are no more).
    pub fn next_frame(&mut self) -> Result<Option<Frame>> {
        match self.rx.recv() {
            Ok(r) => r,
            Err(_) => Ok(None),
        }
    }
}

impl Drop for Prefetch {
    fn drop(&mut self) {
        // unblock the reader (its send fails once the receiver is gone), then wait for it
        let (_, dead) = std::sync::mpsc::sync_channel(1);
        drop(std::mem::replace(&mut self.rx, dead));
        if let Some(w) = self.worker.take() {
            let _ = w.join();
        }
    }
}
