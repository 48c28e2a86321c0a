//! `odisp synth --frames`, `odisp track` and `odisp eval-track` end to end: sequence folders,
//! frame folders and video (through ffmpeg, which `.ci/run` installs), the JSON lines output, and
//! a broken video that stops with an error naming its frame while every line written stays valid.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn odisp(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_odisp"))
        .args(args)
        .output()
        .expect("odisp runs")
}

fn text(o: &Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// One sequence of `frames` frames at 10 fps, 320x160 per eye, in `dir`/000.
fn sequence(dir: &Path, frames: usize) -> PathBuf {
    let n = frames.to_string();
    let o = odisp(&[
        "synth",
        "--out",
        s(dir),
        "--frames",
        &n,
        "--fps",
        "10",
        "--seed",
        "11",
        "--eye-size",
        "320x160",
        "--supersample",
        "1",
        "--ego-speed",
        "5",
    ]);
    assert!(o.status.success(), "{}", text(&o));
    dir.join("000")
}

/// Every line of a tracks file parses; returns the number of frames.
fn frames_in(p: &Path) -> usize {
    let t = std::fs::read_to_string(p).unwrap();
    assert!(
        t.is_empty() || t.ends_with('\n'),
        "the file ends inside a line"
    );
    for (i, line) in t.lines().enumerate() {
        let v: serde_json::Value =
            serde_json::from_str(line).unwrap_or_else(|e| panic!("line {}: {e}", i + 1));
        assert_eq!(v["frame"].as_u64(), Some(i as u64));
    }
    t.lines().count()
}

#[test]
fn a_synthetic_sequence_is_tracked_drawn_and_scored() {
    let tmp = tempfile::tempdir().unwrap();
    let seq = sequence(&tmp.path().join("seq"), 8);
    let truth = std::fs::read_to_string(seq.join("truth.jsonl")).unwrap();
    assert_eq!(truth.lines().count(), 8);
    let out = tmp.path().join("t.jsonl");
    let draw = tmp.path().join("draw");
    let o = odisp(&["track", s(&seq), "--out", s(&out), "--draw", s(&draw)]);
    assert!(o.status.success(), "{}", text(&o));
    assert!(text(&o).contains("8 frames at 10 fps"), "{}", text(&o));
    assert_eq!(frames_in(&out), 8);
    assert!(draw.join("000007.png").is_file());
    // the sequence's rig is used: distances are present
    let first_with_objects = std::fs::read_to_string(&out)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str::<serde_json::Value>(l).unwrap())
        .find(|v| !v["objects"].as_array().unwrap().is_empty());
    if let Some(v) = first_with_objects {
        assert!(v["objects"][0]["distance_m"].as_f64().is_some(), "{v}");
    }
    // the output is not replaced without --force
    let again = odisp(&["track", s(&seq), "--out", s(&out)]);
    assert!(
        !again.status.success() && text(&again).contains("--force"),
        "{}",
        text(&again)
    );
    // scoring the file written, and the truth against itself
    let e = odisp(&["eval-track", s(&seq), "--tracks", s(&out), "--json", "-"]);
    assert!(e.status.success(), "{}", text(&e));
    let m: serde_json::Value = serde_json::from_slice(&e.stdout).unwrap();
    assert_eq!(m["frames"], 8);
    assert!(m["mota"].as_f64().unwrap() <= 1.0);
    let t = odisp(&[
        "eval-track",
        s(&seq),
        "--tracks",
        s(&seq.join("truth.jsonl")),
        "--json",
        "-",
    ]);
    let m: serde_json::Value = serde_json::from_slice(&t.stdout).unwrap();
    assert_eq!(
        (m["mota"].as_f64(), m["idf1"].as_f64()),
        (Some(1.0), Some(1.0)),
        "{m}"
    );
}

#[test]
fn a_plain_folder_of_frames_needs_its_frame_rate_and_a_single_image_is_refused() {
    let tmp = tempfile::tempdir().unwrap();
    let seq = sequence(&tmp.path().join("seq"), 3);
    let frames = seq.join("JPEGImages");
    let o = odisp(&["track", s(&frames)]);
    assert!(!o.status.success());
    assert!(text(&o).contains("--fps"), "{}", text(&o));
    let o = odisp(&["track", s(&frames.join("000000.png"))]);
    assert!(
        !o.status.success() && text(&o).contains("not a sequence"),
        "{}",
        text(&o)
    );
    // with --fps: one line of text per frame, distances from ../Calibration beside the frames
    let o = odisp(&["track", s(&frames), "--fps", "5"]);
    assert!(o.status.success(), "{}", text(&o));
    let t = text(&o);
    assert!(t.contains("frame 2 (0.40 s)"), "{t}");
    assert!(!t.contains("no calibration"), "{t}");
}

fn ffmpeg(args: &[&str]) {
    let o = Command::new("ffmpeg")
        .args(["-nostdin", "-v", "error", "-y"])
        .args(args)
        .output()
        .expect("ffmpeg is installed (.ci/run installs it)");
    assert!(
        o.status.success(),
        "ffmpeg: {}",
        String::from_utf8_lossy(&o.stderr)
    );
}

#[test]
fn a_video_is_tracked_and_a_truncated_one_stops_at_its_broken_frame_with_every_line_valid() {
    let tmp = tempfile::tempdir().unwrap();
    let seq = sequence(&tmp.path().join("seq"), 12);
    let video = tmp.path().join("seq.avi");
    // lossless, one key frame per frame, so a cut loses only the frames after it
    ffmpeg(&[
        "-framerate",
        "10",
        "-i",
        s(&seq.join("JPEGImages/%06d.png")),
        "-c:v",
        "ffv1",
        "-g",
        "1",
        s(&video),
    ]);
    let out = tmp.path().join("v.jsonl");
    let annotated = tmp.path().join("annotated.mp4");
    let o = odisp(&[
        "track",
        s(&video),
        "--calib",
        s(&seq.join("Calibration/000000.json")),
        "--out",
        s(&out),
        "--video",
        s(&annotated),
    ]);
    assert!(o.status.success(), "{}", text(&o));
    assert_eq!(frames_in(&out), 12);
    assert!(std::fs::metadata(&annotated).unwrap().len() > 1000);
    // the annotated video has the stacked size and every frame
    let probe = Command::new("ffprobe")
        .args([
            "-v",
            "error",
            "-count_frames",
            "-select_streams",
            "v:0",
            "-show_entries",
        ])
        .args([
            "stream=width,height,nb_read_frames",
            "-of",
            "csv=p=0",
            s(&annotated),
        ])
        .output()
        .unwrap();
    assert_eq!(String::from_utf8_lossy(&probe.stdout).trim(), "320,320,12");

    // cut the file in the middle of its frames
    let bytes = std::fs::read(&video).unwrap();
    let cut = tmp.path().join("cut.avi");
    std::fs::write(&cut, &bytes[..bytes.len() * 6 / 10]).unwrap();
    let out2 = tmp.path().join("cut.jsonl");
    let o = odisp(&["track", s(&cut), "--out", s(&out2)]);
    let t = text(&o);
    assert!(
        !o.status.success(),
        "a cut video must not pass silently: {t}"
    );
    assert!(!t.contains("panicked"), "{t}");
    assert!(t.contains("cut.avi") && t.contains("frame "), "{t}");
    let n = frames_in(&out2);
    assert!((1..12).contains(&n), "{n} frames before the cut");
    assert!(
        t.contains(&format!("frame {n}")),
        "the error names the first frame not read: {t}"
    );
}

#[test]
fn a_missing_or_unreadable_video_is_a_one_line_error() {
    let tmp = tempfile::tempdir().unwrap();
    let o = odisp(&["track", s(&tmp.path().join("none.mp4"))]);
    assert!(
        !o.status.success() && text(&o).contains("none.mp4"),
        "{}",
        text(&o)
    );
    let junk = tmp.path().join("junk.mp4");
    std::fs::write(&junk, b"not a video at all").unwrap();
    let o = odisp(&["track", s(&junk)]);
    let t = text(&o);
    assert!(
        !o.status.success() && t.contains("junk.mp4") && t.contains("frame 0"),
        "{t}"
    );
    assert_eq!(
        t.lines().filter(|l| l.starts_with("error:")).count(),
        1,
        "{t}"
    );
}

#[test]
fn print_tracker_shows_the_rules_a_tracker_file_gives_and_the_shipped_road_rules_load() {
    let defaults = text(&odisp(&["track", "--print-tracker"]));
    assert!(defaults.contains("min_hits = 2"), "{defaults}");
    assert!(defaults.contains("max_speed_sd_mps = 3.0"), "{defaults}");
    let road = concat!(env!("CARGO_MANIFEST_DIR"), "/../../configs/track/road.toml");
    let o = odisp(&["track", "--print-tracker", "--tracker", road]);
    let t = text(&o);
    assert!(o.status.success(), "{t}");
    for line in ["min_hits = 3", "max_coast_s = 1.5", "iou_pad_px = 2.0"] {
        assert!(t.contains(line), "{line} missing from\n{t}");
    }
    // and what it prints reads back as the same rules
    let dir = tempfile::tempdir().unwrap();
    let copy = dir.path().join("rules.toml");
    std::fs::write(&copy, &o.stdout).unwrap();
    let again = odisp(&["track", "--print-tracker", "--tracker", s(&copy)]);
    assert_eq!(again.stdout, o.stdout);
    // a field out of range is refused with its name
    std::fs::write(&copy, "max_speed_sd_mps = 0\n").unwrap();
    let bad = text(&odisp(&["track", "--print-tracker", "--tracker", s(&copy)]));
    assert!(bad.contains("max_speed_sd_mps"), "{bad}");
}
