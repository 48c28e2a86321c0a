//! The tracks file (`odisp-tracks`, JSON lines): one line per frame with every tracked object's
//! id, boxes, disparity, distance, closing speed and time to collision. `odisp track` writes it;
//! `odisp synth --frames` writes the same records as a sequence's ground truth (`truth.jsonl`,
//! exact values, no uncertainties); `odisp eval-track` reads both. See `docs/FORMAT.md`.
//!
//! Each line is written whole with one write and flushed, so a file cut short by a crash or a
//! broken input ends after the last complete frame, never inside a line.

use crate::error::{CoreError, Result};
use crate::geometry::BBox;
use serde::{Deserialize, Serialize};
use std::io::Write;
use std::path::{Path, PathBuf};

/// One object of one frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrackedObject {
    /// Track id, stable over the sequence (ground truth: the object's id).
    pub track: u64,
    pub class: String,
    /// The latest detection's class score (ground truth: 1).
    pub score: f32,
    /// Left-eye box `[x0, y0, x1, y1]` in per-eye pixels.
    pub left: BBox,
    /// Right-eye box in the right eye's own coordinates.
    pub right: BBox,
    /// Object disparity (pixels) and its standard deviation.
    pub dx: f32,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub dx_sd: Option<f32>,
    pub dy: f32,
    /// Distance along the optical axis, `Z = f * B / dx` (metres), when the rig is known.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub distance_m: Option<f32>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub distance_sd_m: Option<f32>,
    /// Rate at which the distance shrinks (metres per second; negative when receding).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub closing_speed_mps: Option<f32>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub closing_speed_sd_mps: Option<f32>,
    /// Time to collision, distance over closing speed (seconds), only while the object closes.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ttc_s: Option<f32>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ttc_sd_s: Option<f32>,
    /// Ground truth only: an object too occluded or small to be required (neither a miss when
    /// not found nor a false alarm when found).
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub difficult: bool,
}

/// One frame: its index, its time, and its objects.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FrameTracks {
    pub frame: u64,
    /// Seconds since the first frame.
    pub time_s: f64,
    /// The frame's image (or `video.mp4#N`), as given.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub image: Option<String>,
    pub objects: Vec<TrackedObject>,
}

impl FrameTracks {
    fn check(&self) -> std::result::Result<(), String> {
        if !self.time_s.is_finite() {
            return Err(format!("time_s {} is not a finite number", self.time_s));
        }
        for (i, o) in self.objects.iter().enumerate() {
            if !o.left.is_valid() || !o.right.is_valid() {
                return Err(format!(
                    "object {i} (track {}): degenerate box (expected x0 < x1 and y0 < y1)",
                    o.track
                ));
            }
            if !(0.0..=1.0).contains(&o.score) {
                return Err(format!(
                    "object {i} (track {}): score {} is outside [0, 1]",
                    o.track, o.score
                ));
            }
            if !o.dx.is_finite() || !o.dy.is_finite() {
                return Err(format!(
                    "object {i} (track {}): dx and dy must be finite numbers",
                    o.track
                ));
            }
        }
        Ok(())
    }
}

fn bad(path: &Path, line: usize, message: String) -> CoreError {
    CoreError::Invalid(format!(
        "{}:{line}: invalid tracks line: {message}",
        path.display()
    ))
}

/// Parse a tracks file's text; `path` only names the source in messages. Frames must come in
/// increasing frame and time order; blank lines are skipped.
pub fn parse(text: &str, path: &Path) -> Result<Vec<FrameTracks>> {
    let mut frames: Vec<FrameTracks> = Vec::new();
    for (i, line) in text.lines().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        let f: FrameTracks = serde_json::from_str(line).map_err(|e| {
            bad(
                path,
                i + 1,
                format!("{e} (expected one JSON object per line: {{\"frame\": N, \"time_s\": T, \"objects\": [...]}})"),
            )
        })?;
        f.check().map_err(|m| bad(path, i + 1, m))?;
        if let Some(p) = frames.last() {
            if f.frame <= p.frame || f.time_s < p.time_s {
                return Err(bad(
                    path,
                    i + 1,
                    format!(
                        "frame {} at {} s follows frame {} at {} s; frames must increase",
                        f.frame, f.time_s, p.frame, p.time_s
                    ),
                ));
            }
        }
        frames.push(f);
    }
    Ok(frames)
}

/// Read a whole tracks file.
pub fn load(path: &Path) -> Result<Vec<FrameTracks>> {
    let text = std::fs::read_to_string(path).map_err(|e| CoreError::Io {
        path: path.to_path_buf(),
        source: e,
    })?;
    parse(&text, path)
}

/// Writes frames one whole line at a time.
pub struct TracksWriter {
    out: Box<dyn Write>,
    path: PathBuf,
}

impl TracksWriter {
    /// Create (or replace) the file at `path`.
    pub fn create(path: &Path) -> Result<Self> {
        let f = std::fs::File::create(path).map_err(|e| CoreError::Io {
            path: path.to_path_buf(),
            source: e,
        })?;
        Ok(TracksWriter {
            out: Box::new(f),
            path: path.to_path_buf(),
        })
    }

    /// Write to any stream (standard output); `name` names it in messages.
    pub fn to_stream(out: Box<dyn Write>, name: &str) -> Self {
        TracksWriter {
            out,
            path: PathBuf::from(name),
        }
    }

    /// Append one frame as one line, flushed.
    pub fn write(&mut self, frame: &FrameTracks) -> Result<()> {
        let mut line = serde_json::to_string(frame).expect("a frame serialises");
        line.push('\n');
        let io = |e| CoreError::Io {
            path: self.path.clone(),
            source: e,
        };
        self.out.write_all(line.as_bytes()).map_err(io)?;
        self.out.flush().map_err(|e| CoreError::Io {
            path: self.path.clone(),
            source: e,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn object(track: u64) -> TrackedObject {
        TrackedObject {
            track,
            class: "car".into(),
            score: 0.9,
            left: BBox::new(10.0, 20.0, 50.0, 60.0),
            right: BBox::new(0.0, 20.0, 40.0, 60.0),
            dx: 10.0,
            dx_sd: Some(0.2),
            dy: 0.0,
            distance_m: Some(31.1),
            distance_sd_m: Some(0.6),
            closing_speed_mps: None,
            closing_speed_sd_mps: None,
            ttc_s: None,
            ttc_sd_s: None,
            difficult: false,
        }
    }

    fn frame(k: u64, objects: Vec<TrackedObject>) -> FrameTracks {
        FrameTracks {
            frame: k,
            time_s: k as f64 * 0.1,
            image: None,
            objects,
        }
    }

    #[test]
    fn frames_written_line_by_line_read_back_equal() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("t.jsonl");
        let frames = vec![
            FrameTracks {
                frame: 0,
                time_s: 0.0,
                image: Some("a.png".into()),
                objects: vec![object(1), object(2)],
            },
            FrameTracks {
                frame: 1,
                time_s: 0.1,
                image: None,
                objects: vec![],
            },
        ];
        let mut w = TracksWriter::create(&p).unwrap();
        for f in &frames {
            w.write(f).unwrap();
        }
        drop(w);
        let text = std::fs::read_to_string(&p).unwrap();
        assert_eq!(text.lines().count(), 2);
        assert!(text.ends_with('\n'));
        assert!(
            !text.contains("closing_speed"),
            "absent values are left out"
        );
        assert_eq!(load(&p).unwrap(), frames);
    }

    #[test]
    fn a_bad_line_is_named_by_number() {
        let good = serde_json::to_string(&frame(0, vec![object(1)])).unwrap();
        let text =
            format!("{good}\n{{\"frame\": 1, \"time_s\": 0.1, \"objects\": [{{\"track\": 1}}]}}\n");
        let e = parse(&text, Path::new("x.jsonl")).unwrap_err().to_string();
        assert!(e.starts_with("x.jsonl:2: invalid tracks line"), "{e}");
        let back = format!("{good}\n{good}\n");
        let e = parse(&back, Path::new("x.jsonl")).unwrap_err().to_string();
        assert!(
            e.contains("x.jsonl:2") && e.contains("must increase"),
            "{e}"
        );
        let mut o = object(1);
        o.left = BBox::new(5.0, 5.0, 5.0, 9.0);
        let degenerate = serde_json::to_string(&frame(0, vec![o])).unwrap();
        let e = parse(&degenerate, Path::new("x.jsonl"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("x.jsonl:1") && e.contains("degenerate"), "{e}");
    }

    #[test]
    fn a_file_cut_inside_its_last_line_is_refused_at_that_line() {
        let good = serde_json::to_string(&frame(0, vec![object(1)])).unwrap();
        let text = format!("{good}\n{}", &good[..good.len() / 2]);
        let e = parse(&text, Path::new("cut.jsonl"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("cut.jsonl:2"), "{e}");
    }
}
