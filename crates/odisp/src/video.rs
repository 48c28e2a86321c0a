//! Video files through the `ffmpeg` and `ffprobe` programs (Debian package `ffmpeg`), spawned with
//! pipes: `ffprobe` reads the stream's size and rate, `ffmpeg` decodes to raw RGB frames on its
//! standard output, or encodes raw RGB frames from its standard input. The programs, rather than
//! a binding crate, keep libav out of the build and let the distribution's ffmpeg decode whatever
//! it supports.

use anyhow::{anyhow, bail, Context, Result};
use image::RgbImage;
use std::io::{Read, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdin, ChildStdout, Command, Stdio};

/// File extensions read as video.
pub const VIDEO_EXTENSIONS: [&str; 7] = ["mp4", "mkv", "avi", "mov", "webm", "m4v", "mpg"];

pub fn is_video(p: &Path) -> bool {
    p.extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| VIDEO_EXTENSIONS.contains(&e.to_ascii_lowercase().as_str()))
}

fn missing(program: &str, e: std::io::Error) -> anyhow::Error {
    if e.kind() == std::io::ErrorKind::NotFound {
        anyhow!(
            "`{program}` was not found: video needs the ffmpeg programs (Debian or Ubuntu: `apt-get install ffmpeg`); or give a folder of frames instead"
        )
    } else {
        anyhow!("cannot start `{program}`: {e}")
    }
}

/// What `ffprobe` says about a file's first video stream.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VideoInfo {
    pub width: u32,
    pub height: u32,
    /// Frames per second, when the file states it.
    pub fps: Option<f64>,
    /// Number of frames, when the container's header states it.
    pub frames: Option<u64>,
}

/// `N/D` or a number.
fn parse_rate(s: &str) -> Option<f64> {
    let v = match s.split_once('/') {
        Some((n, d)) => n.trim().parse::<f64>().ok()? / d.trim().parse::<f64>().ok()?,
        None => s.trim().parse().ok()?,
    };
    (v.is_finite() && v > 0.0).then_some(v)
}

pub fn probe(path: &Path) -> Result<VideoInfo> {
    let out = Command::new("ffprobe")
        .args(["-v", "error", "-select_streams", "v:0", "-show_entries"])
        .arg("stream=width,height,avg_frame_rate,r_frame_rate,nb_frames")
        .args(["-of", "default=noprint_wrappers=1"])
        .arg(path)
        .output()
        .map_err(|e| missing("ffprobe", e))?;
    let text = String::from_utf8_lossy(&out.stdout);
    let field = |k: &str| {
        text.lines()
            .find_map(|l| l.strip_prefix(&format!("{k}=")))
            .map(str::to_string)
    };
    let err = String::from_utf8_lossy(&out.stderr);
    let (Some(w), Some(h)) = (field("width"), field("height")) else {
        bail!(
            "{}: frame 0: not a readable video ({})",
            path.display(),
            first_line(&err).unwrap_or("ffprobe found no video stream")
        );
    };
    let (width, height): (u32, u32) = match (w.parse(), h.parse()) {
        (Ok(w), Ok(h)) if w > 0 && h > 0 => (w, h),
        _ => bail!(
            "{}: ffprobe reported a frame size of {w}x{h}",
            path.display()
        ),
    };
    let fps = field("avg_frame_rate")
        .and_then(|r| parse_rate(&r))
        .or_else(|| field("r_frame_rate").and_then(|r| parse_rate(&r)));
    let frames = field("nb_frames")
        .and_then(|n| n.trim().parse().ok())
        .filter(|&n| n > 0);
    Ok(VideoInfo {
        width,
        height,
        fps,
        frames,
    })
}

fn first_line(s: &str) -> Option<&str> {
    s.lines().map(str::trim).find(|l| !l.is_empty())
}

/// Decoded frames of one video file, in order.
pub struct VideoReader {
    path: PathBuf,
    pub info: VideoInfo,
    child: Child,
    stdout: ChildStdout,
    /// ffmpeg's error lines as they come (read by a thread, so that a decoder error is seen at
    /// the frame where it happens).
    errors: std::sync::Arc<std::sync::Mutex<Vec<String>>>,
    stderr_thread: Option<std::thread::JoinHandle<()>>,
    frame: usize,
    done: bool,
}

impl VideoReader {
    pub fn open(path: &Path) -> Result<Self> {
        if !path.is_file() {
            bail!("{}: no such video file", path.display());
        }
        let info = probe(path)?;
        odisp_core::stereo::check_pixels(
            info.width as u64,
            info.height as u64,
            &path.display().to_string(),
        )?;
        let mut child = Command::new("ffmpeg")
            .args(["-nostdin", "-v", "error", "-i"])
            .arg(path)
            .args(["-map", "0:v:0", "-f", "rawvideo", "-pix_fmt", "rgb24", "-"])
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .map_err(|e| missing("ffmpeg", e))?;
        let stdout = child.stdout.take().expect("piped stdout");
        let stderr = child.stderr.take().expect("piped stderr");
        let errors = std::sync::Arc::new(std::sync::Mutex::new(Vec::new()));
        let sink = errors.clone();
        let stderr_thread = std::thread::spawn(move || {
            use std::io::BufRead;
            for line in std::io::BufReader::new(stderr)
                .lines()
                .map_while(|l| l.ok())
            {
                if !line.trim().is_empty() {
                    sink.lock().expect("error list").push(line);
                }
            }
        });
        Ok(VideoReader {
            path: path.to_path_buf(),
            info,
            child,
            stdout,
            errors,
            stderr_thread: Some(stderr_thread),
            frame: 0,
            done: false,
        })
    }

    /// ffmpeg's first error line so far.
    fn first_error(&self) -> Option<String> {
        self.errors.lock().expect("error list").first().cloned()
    }

    fn fail(&mut self, message: String) -> anyhow::Error {
        self.done = true;
        let _ = self.child.kill();
        anyhow!("{}: frame {}: {message}", self.path.display(), self.frame)
    }

    /// The next frame, `None` at the end. A decoder error or a frame cut short is an error that
    /// names the frame.
    pub fn next_frame(&mut self) -> Result<Option<RgbImage>> {
        if self.done {
            return Ok(None);
        }
        let n = self.info.width as usize * self.info.height as usize * 3;
        let mut buf = vec![0u8; n];
        let mut got = 0;
        while got < n {
            match self.stdout.read(&mut buf[got..]) {
                Ok(0) => break,
                Ok(k) => got += k,
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
                Err(e) => bail!(
                    "{}: frame {}: cannot read from ffmpeg: {e}",
                    self.path.display(),
                    self.frame
                ),
            }
        }
        if got < n {
            self.done = true;
            let _ = self.child.wait();
            if let Some(t) = self.stderr_thread.take() {
                let _ = t.join();
            }
            let err = self.first_error();
            if got > 0 {
                return Err(self.fail(format!(
                    "the frame is cut short ({got} of {n} bytes){}",
                    err.map_or(String::new(), |l| format!("; ffmpeg: {l}"))
                )));
            }
            if let Some(l) = err {
                return Err(self.fail(format!("the video is corrupt or truncated (ffmpeg: {l})")));
            }
            if let Some(declared) = self.info.frames {
                // one frame of slack: some containers count one more than they hold
                if (self.frame as u64) + 1 < declared {
                    let k = self.frame;
                    return Err(self.fail(format!(
                        "the video ends after {k} of the {declared} frames its header declares (truncated?)"
                    )));
                }
            }
            return Ok(None);
        }
        if let Some(l) = self.first_error() {
            return Err(self.fail(format!("the video is corrupt (ffmpeg: {l})")));
        }
        self.frame += 1;
        Ok(Some(
            RgbImage::from_raw(self.info.width, self.info.height, buf)
                .expect("buffer of the frame's size"),
        ))
    }
}

impl Drop for VideoReader {
    fn drop(&mut self) {
        if !self.done {
            let _ = self.child.kill();
        }
        let _ = self.child.wait();
        if let Some(t) = self.stderr_thread.take() {
            let _ = t.join();
        }
    }
}

/// A video file written frame by frame (H.264 in MP4 by default, as ffmpeg chooses for the
/// file's extension, pixel format yuv420p for players; odd sizes padded by one pixel).
pub struct VideoWriter {
    path: PathBuf,
    child: Child,
    stdin: Option<ChildStdin>,
    size: (u32, u32),
}

impl VideoWriter {
    pub fn create(path: &Path, width: u32, height: u32, fps: f64) -> Result<Self> {
        let mut child = Command::new("ffmpeg")
            .args([
                "-nostdin", "-v", "error", "-y", "-f", "rawvideo", "-pix_fmt", "rgb24",
            ])
            .args([
                "-s",
                &format!("{width}x{height}"),
                "-r",
                &format!("{fps}"),
                "-i",
                "-",
            ])
            .args([
                "-vf",
                "pad=ceil(iw/2)*2:ceil(ih/2)*2",
                "-pix_fmt",
                "yuv420p",
            ])
            .arg(path)
            .stdin(Stdio::piped())
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .map_err(|e| missing("ffmpeg", e))?;
        let stdin = child.stdin.take();
        Ok(VideoWriter {
            path: path.to_path_buf(),
            child,
            stdin,
            size: (width, height),
        })
    }

    pub fn write(&mut self, img: &RgbImage) -> Result<()> {
        if img.dimensions() != self.size {
            bail!(
                "{}: frame of {}x{} in a video of {}x{}",
                self.path.display(),
                img.width(),
                img.height(),
                self.size.0,
                self.size.1
            );
        }
        let stdin = self.stdin.as_mut().expect("open until finish");
        if let Err(e) = stdin.write_all(img.as_raw()) {
            let mut err = String::new();
            if let Some(mut s) = self.child.stderr.take() {
                let _ = s.read_to_string(&mut err);
            }
            bail!(
                "{}: ffmpeg stopped taking frames ({})",
                self.path.display(),
                first_line(&err).map_or(e.to_string(), str::to_string)
            );
        }
        Ok(())
    }

    /// Close the stream and wait for ffmpeg to write the file.
    pub fn finish(mut self) -> Result<()> {
        drop(self.stdin.take());
        let mut err = String::new();
        if let Some(mut s) = self.child.stderr.take() {
            let _ = s.read_to_string(&mut err);
        }
        let status = self.child.wait().context("waiting for ffmpeg")?;
        if !status.success() {
            bail!(
                "{}: ffmpeg could not write the video ({})",
                self.path.display(),
                first_line(&err).unwrap_or("exited with an error")
            );
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frame_rates_as_ffprobe_writes_them() {
        assert_eq!(
            parse_rate("30000/1001").map(|v| (v * 1000.0).round()),
            Some(29970.0)
        );
        assert_eq!(parse_rate("10/1"), Some(10.0));
        assert_eq!(parse_rate("0/0"), None);
        assert_eq!(parse_rate("25"), Some(25.0));
        assert_eq!(parse_rate("x"), None);
    }
}
