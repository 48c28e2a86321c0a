//! Inputs read the wrong way and outputs that would destroy inputs: each refused with one line
//! that names the file and the way out.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn odisp(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_odisp"))
        .args(args)
        .env("ORT_DYLIB_PATH", "/nonexistent") // the burn engine: no ONNX Runtime needed
        .output()
        .expect("odisp runs")
}

fn err_line(o: &Output) -> String {
    let err = String::from_utf8_lossy(&o.stderr).into_owned();
    assert!(
        !o.status.success(),
        "expected a refusal, got success: {err}"
    );
    assert!(!err.contains("panicked"), "{err}");
    let lines: Vec<&str> = err.lines().filter(|l| !l.trim().is_empty()).collect();
    assert_eq!(lines.len(), 1, "expected one line, got: {err}");
    assert!(lines[0].starts_with("error: "), "{}", lines[0]);
    lines[0].to_string()
}

fn ok(o: &Output) -> String {
    let (out, err) = (
        String::from_utf8_lossy(&o.stdout).into_owned(),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    );
    assert!(o.status.success(), "{out}{err}");
    out
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// One synthetic stacked pair (320x160 eyes) in `dir`; returns its path.
fn pair(dir: &Path) -> PathBuf {
    let d = dir.join("synth");
    ok(&odisp(&[
        "synth",
        "--out",
        s(&d),
        "--count",
        "1",
        "--seed",
        "11",
        "--eye-size",
        "320x160",
    ]));
    d.join("JPEGImages/000000.png")
}

#[test]
fn two_eye_images_given_as_stacked_pairs_are_refused_naming_left_and_right() {
    let tmp = tempfile::tempdir().unwrap();
    let p = pair(tmp.path());
    let eyes = tmp.path().join("eyes");
    ok(&odisp(&["unstack", s(&p), "-o", s(&eyes)]));
    let (l, r) = (eyes.join("000000_left.png"), eyes.join("000000_right.png"));
    let e = err_line(&odisp(&["detect", s(&l), s(&r)]));
    assert!(
        e.contains("000000_left.png")
            && e.contains("do not look like two views of one scene")
            && e.contains(&format!("--left {} --right {}", s(&l), s(&r))),
        "{e}"
    );
    // the way out works, and so does the stacked pair itself
    ok(&odisp(&["detect", "--left", s(&l), "--right", s(&r)]));
    ok(&odisp(&["detect", s(&p)]));
    // an unrelated right image is refused too, unless the check is turned off
    let other = tmp.path().join("other.png");
    image::RgbImage::from_fn(320, 160, |x, y| {
        let v = (x / 4).wrapping_mul(2_654_435_761) ^ (y / 4).wrapping_mul(40_503);
        image::Rgb([(v >> 24) as u8, (v >> 16) as u8, 9])
    })
    .save(&other)
    .unwrap();
    let e = err_line(&odisp(&["detect", "--left", s(&l), "--right", s(&other)]));
    assert!(e.contains("check that --left and --right"), "{e}");
    ok(&odisp(&[
        "detect",
        "--left",
        s(&l),
        "--right",
        s(&other),
        "--no-pair-check",
    ]));
}

#[test]
fn side_by_side_and_stacked_frames_read_the_wrong_way_name_the_right_flag() {
    let tmp = tempfile::tempdir().unwrap();
    let p = pair(tmp.path());
    let st = image::open(&p).unwrap().to_rgb8();
    let (w, h) = (st.width(), st.height() / 2);
    let mut sbs = image::RgbImage::new(2 * w, h);
    image::imageops::replace(
        &mut sbs,
        &image::imageops::crop_imm(&st, 0, 0, w, h).to_image(),
        0,
        0,
    );
    image::imageops::replace(
        &mut sbs,
        &image::imageops::crop_imm(&st, 0, h, w, h).to_image(),
        w as i64,
        0,
    );
    let f = tmp.path().join("frame.png");
    sbs.save(&f).unwrap();
    let e = err_line(&odisp(&["detect", s(&f)]));
    assert!(e.contains("frame.png") && e.contains("add --sbs"), "{e}");
    ok(&odisp(&["detect", "--sbs", s(&f)]));
    let e = err_line(&odisp(&["detect", "--sbs", s(&p)]));
    assert!(e.contains("leave out --sbs"), "{e}");
}

#[test]
fn a_pipe_is_named_as_such_and_an_os_error_is_said_once() {
    let tmp = tempfile::tempdir().unwrap();
    let fifo = tmp.path().join("pipe.png");
    assert!(Command::new("mkfifo")
        .arg(&fifo)
        .status()
        .unwrap()
        .success());
    let e = err_line(&odisp(&["detect", s(&fifo)]));
    assert!(
        e.contains("pipe.png") && e.contains("not a regular file"),
        "{e}"
    );
    let e = err_line(&odisp(&["detect", s(&tmp.path().join("none.png"))]));
    assert!(e.contains("no such file or folder"), "{e}");
    let e = err_line(&odisp(&["info", s(&tmp.path().join("none.odisp"))]));
    assert_eq!(e.matches("os error 2").count(), 1, "{e}");
    let e = err_line(&odisp(&[
        "unstack",
        s(&tmp.path().join("none.png")),
        "-o",
        s(&tmp.path().join("o")),
    ]));
    assert_eq!(e.matches("os error 2").count(), 1, "{e}");
}

#[test]
fn an_output_that_is_an_input_is_refused_even_with_force() {
    let tmp = tempfile::tempdir().unwrap();
    let p = pair(tmp.path());
    let before = std::fs::read(&p).unwrap();
    let e = err_line(&odisp(&["detect", s(&p), "--json", s(&p), "--force"]));
    assert!(e.contains("is also an input"), "{e}");
    // drawing into the input's own folder would write over the input
    let dir = p.parent().unwrap();
    let e = err_line(&odisp(&["detect", s(&p), "--draw", s(dir), "--force"]));
    assert!(e.contains("is also an input"), "{e}");
    let e = err_line(&odisp(&["stack", "--sbs", s(&p), "-o", s(&p), "--force"]));
    assert!(e.contains("is also an input"), "{e}");
    assert_eq!(std::fs::read(&p).unwrap(), before, "the input was changed");
}

#[test]
fn bmp_images_are_read() {
    let tmp = tempfile::tempdir().unwrap();
    let p = pair(tmp.path());
    let b = tmp.path().join("pair.bmp");
    image::open(&p).unwrap().to_rgb8().save(&b).unwrap();
    let out = ok(&odisp(&["detect", s(&b)]));
    assert!(out.contains("pair.bmp"), "{out}");
}

#[test]
fn train_refuses_an_out_folder_that_holds_files_but_no_run() {
    let tmp = tempfile::tempdir().unwrap();
    pair(tmp.path());
    let out = tmp.path().join("mine");
    std::fs::create_dir(&out).unwrap();
    std::fs::write(out.join("notes.txt"), "keep me").unwrap();
    // train says which recipe it runs before it checks the folder: the refusal is its one error line
    let o = odisp(&[
        "train",
        "--data",
        s(&tmp.path().join("synth")),
        "--out",
        s(&out),
        "--max-steps",
        "1",
    ]);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr).into_owned();
    let errors: Vec<&str> = err.lines().filter(|l| l.starts_with("error:")).collect();
    assert_eq!(errors.len(), 1, "{err}");
    let e = errors[0];
    assert!(
        !err.contains("panicked") && e.contains("mine") && e.contains("not empty"),
        "{e}"
    );
    assert_eq!(
        std::fs::read_to_string(out.join("notes.txt")).unwrap(),
        "keep me"
    );
}

#[test]
fn images_and_sizes_beyond_the_pixel_limit_are_refused_before_decoding() {
    let tmp = tempfile::tempdir().unwrap();
    let big = tmp.path().join("big.png");
    image::RgbImage::new(1600, 1000).save(&big).unwrap();
    let e = err_line(&odisp(&["detect", s(&big), "--max-megapixels", "1"]));
    assert!(
        e.contains("big.png") && e.contains("1.6 megapixels") && e.contains("--max-megapixels"),
        "{e}"
    );
    let e = err_line(&odisp(&[
        "unstack",
        s(&big),
        "-o",
        s(&tmp.path().join("o")),
        "--max-megapixels",
        "1",
    ]));
    assert!(e.contains("megapixels"), "{e}");
    // raised, the same image is read (it is flat, so the pair check cannot judge it)
    ok(&odisp(&[
        "unstack",
        s(&big),
        "-o",
        s(&tmp.path().join("o")),
        "--max-megapixels",
        "2",
    ]));
    let p = pair(tmp.path());
    let e = err_line(&odisp(&[
        "stack",
        "--sbs",
        s(&p),
        "-o",
        s(&tmp.path().join("r.png")),
        "--resize",
        "100000x100000",
    ]));
    assert!(
        e.contains("--resize 100000x100000") && e.contains("megapixels"),
        "{e}"
    );
}
