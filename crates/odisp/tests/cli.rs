//! The `odisp` binary end to end: the happy path and the one-line errors on bad input.

use std::path::Path;
use std::process::{Command, Output};

fn odisp(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_odisp"))
        .args(args)
        .output()
        .expect("odisp runs")
}

fn text(o: &Output) -> (String, String) {
    (
        String::from_utf8_lossy(&o.stdout).into_owned(),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    )
}

/// A failure: non-zero exit, exactly one `error:` line naming `file`, no panic.
fn assert_one_line_error(o: &Output, file: &str, cause: &str) {
    let (_, err) = text(o);
    assert!(!o.status.success(), "expected failure, got success: {err}");
    assert!(!err.contains("panicked"), "{err}");
    let lines: Vec<&str> = err.lines().filter(|l| !l.trim().is_empty()).collect();
    assert_eq!(lines.len(), 1, "expected one line, got: {err}");
    assert!(
        lines[0].starts_with("error: ") && lines[0].contains(file) && lines[0].contains(cause),
        "{}",
        lines[0]
    );
}

fn unstack(input: &Path, out: &Path) -> Output {
    odisp(&[
        "unstack",
        input.to_str().unwrap(),
        "-o",
        out.to_str().unwrap(),
    ])
}

fn synth(dir: &Path, count: &str) {
    let o = odisp(&[
        "synth",
        "--out",
        dir.to_str().unwrap(),
        "--count",
        count,
        "--seed",
        "4",
        "--eye-size",
        "160x80",
    ]);
    assert!(o.status.success(), "{:?}", text(&o));
}

/// `count` pairs of the default size into `dir`, with the given validation and test fractions.
fn synth_splits(dir: &str, count: u32, seed: u32, val: &str, test: &str) {
    let (count, seed) = (count.to_string(), seed.to_string());
    let o = odisp(&[
        "synth",
        "--out",
        dir,
        "--count",
        &count,
        "--seed",
        &seed,
        "--val-fraction",
        val,
        "--test-fraction",
        test,
    ]);
    assert!(o.status.success(), "{}", text(&o).1);
}

#[test]
fn synth_then_check_reports_no_problems() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path().join("s");
    synth(&d, "8");
    let o = odisp(&["dataset", "check", d.to_str().unwrap()]);
    let (out, err) = text(&o);
    assert!(o.status.success(), "{out}{err}");
    assert!(
        out.contains("images     8 (8 annotated)") && out.contains("problems   none"),
        "{out}"
    );
    let o = odisp(&["dataset", "check", d.to_str().unwrap(), "--json"]);
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["images"], 8);
    // refusing to overwrite
    let o = odisp(&["synth", "--out", d.to_str().unwrap(), "--count", "2"]);
    assert_one_line_error(&o, d.to_str().unwrap(), "--force");
}

#[test]
fn stack_and_unstack_round_trip_and_refuse_overwrite() {
    let tmp = tempfile::tempdir().unwrap();
    let l = tmp.path().join("l.png");
    let r = tmp.path().join("r.png");
    image::RgbImage::from_fn(40, 30, |x, y| image::Rgb([x as u8, y as u8, 1]))
        .save(&l)
        .unwrap();
    image::RgbImage::from_fn(40, 30, |x, y| image::Rgb([x as u8, y as u8, 2]))
        .save(&r)
        .unwrap();
    let s = tmp.path().join("pair.png");
    let o = odisp(&[
        "stack",
        l.to_str().unwrap(),
        r.to_str().unwrap(),
        "-o",
        s.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{:?}", text(&o));
    assert_eq!(image::image_dimensions(&s).unwrap(), (40, 60));
    let eyes = tmp.path().join("eyes");
    let o = odisp(&["unstack", s.to_str().unwrap(), "-o", eyes.to_str().unwrap()]);
    assert!(o.status.success());
    let back = image::open(eyes.join("pair_right.png")).unwrap().to_rgb8();
    assert_eq!(back, image::open(&r).unwrap().to_rgb8());
    let o = odisp(&[
        "stack",
        l.to_str().unwrap(),
        r.to_str().unwrap(),
        "-o",
        s.to_str().unwrap(),
    ]);
    assert_one_line_error(&o, "pair.png", "already exists");
    // resize reports the scale for disparities
    let s2 = tmp.path().join("small.png");
    let o = odisp(&[
        "stack",
        l.to_str().unwrap(),
        r.to_str().unwrap(),
        "-o",
        s2.to_str().unwrap(),
        "--resize",
        "20x15",
    ]);
    assert!(text(&o).0.contains("sx=0.500000"), "{:?}", text(&o));
    // side-by-side frame
    let sbs = tmp.path().join("sbs.png");
    image::RgbImage::new(80, 30).save(&sbs).unwrap();
    let s3 = tmp.path().join("from_sbs.png");
    let o = odisp(&[
        "stack",
        "--sbs",
        sbs.to_str().unwrap(),
        "-o",
        s3.to_str().unwrap(),
    ]);
    assert!(o.status.success());
    assert_eq!(image::image_dimensions(&s3).unwrap(), (40, 60));
}

#[test]
fn bad_inputs_give_one_line_errors() {
    let tmp = tempfile::tempdir().unwrap();
    // truncated PNG
    let good = tmp.path().join("good.png");
    image::RgbImage::from_fn(64, 64, |x, y| image::Rgb([x as u8 * 3, y as u8 * 3, 7]))
        .save(&good)
        .unwrap();
    let bytes = std::fs::read(&good).unwrap();
    let trunc = tmp.path().join("trunc.png");
    std::fs::write(&trunc, &bytes[..bytes.len() / 2]).unwrap();
    let out = tmp.path().join("o");
    assert_one_line_error(&unstack(&trunc, &out), "trunc.png", "decode");
    // odd-height stacked image
    let odd = tmp.path().join("odd.png");
    image::RgbImage::new(64, 63).save(&odd).unwrap();
    assert_one_line_error(&unstack(&odd, &out), "odd.png", "odd");
    // eyes of different sizes
    let small = tmp.path().join("small.png");
    image::RgbImage::new(32, 32).save(&small).unwrap();
    let o = odisp(&[
        "stack",
        good.to_str().unwrap(),
        small.to_str().unwrap(),
        "-o",
        tmp.path().join("x.png").to_str().unwrap(),
    ]);
    assert_one_line_error(&o, "small.png", "same size");
    // missing file
    assert_one_line_error(
        &unstack(Path::new("/nonexistent/a.png"), &out),
        "/nonexistent/a.png",
        "No such file",
    );
    // bad size
    let o = odisp(&["synth", "--out", out.to_str().unwrap(), "--eye-size", "640"]);
    assert_one_line_error(&o, "640", "WIDTHxHEIGHT");
}

#[test]
fn bad_annotations_fail_dataset_check_naming_the_file() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path().join("s");
    synth(&d, "3");
    let f = d.join("Annotations/000001.xml");
    let t = std::fs::read_to_string(&f).unwrap();
    let start = t.find("<xmax>").unwrap();
    let end = start + t[start..].find('\n').unwrap();
    std::fs::write(&f, format!("{}{}", &t[..start], &t[end..])).unwrap();
    let o = odisp(&["dataset", "check", d.to_str().unwrap()]);
    let (out, _) = text(&o);
    assert_eq!(o.status.code(), Some(1));
    let errs: Vec<&str> = out
        .lines()
        .filter(|l| l.trim_start().starts_with("error:"))
        .collect();
    assert_eq!(errs.len(), 1, "{out}");
    assert!(
        errs[0].contains("000001.xml") && errs[0].contains("<xmax>"),
        "{}",
        errs[0]
    );
}

/// Detections equal to the ground truth score perfectly; shifted disparities show up as errors.
#[test]
fn eval_of_ground_truth_detections() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path().join("s");
    synth(&d, "10");
    let ds = odisp_data::dataset::Dataset::open(&d).unwrap();
    let mut images = Vec::new();
    for it in ds.split("all").unwrap() {
        let a = it.load_annotation().unwrap().unwrap().annotation;
        let dets = a
            .objects
            .iter()
            .filter(|o| o.right.is_some() && !o.difficult)
            .map(|o| odisp_core::detection::Detection {
                class: o.name.clone(),
                score: 0.9,
                // detections made at twice the size: eval must rescale them
                left: o.left.scale(2.0, 2.0),
                right: o.right.unwrap().scale(2.0, 2.0),
                dx: 2.0 * (o.delta.unwrap().0 + 1.5),
                dy: 0.0,
                dx_net: None,
                dy_net: None,
                distance_m: None,
            })
            .collect();
        images.push(odisp_core::detection::ImageDetections {
            id: it.id.clone(),
            image: None,
            eye_width: 320,
            eye_height: 160,
            detections: dets,
        });
    }
    let f = tmp.path().join("dets.json");
    odisp_core::detection::DetectionsFile::new(images)
        .save(&f)
        .unwrap();
    let o = odisp(&[
        "eval",
        "--data",
        d.to_str().unwrap(),
        "--detections",
        f.to_str().unwrap(),
        "--json",
        "--split",
        "all",
    ]);
    assert!(o.status.success(), "{:?}", text(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["images"], 10);
    assert_eq!(v["precision"], 1.0);
    let matched = v["disparity"]["matched"].as_u64().unwrap();
    assert!(matched > 0);
    assert_eq!(v["tp"].as_u64().unwrap(), matched);
    assert!((v["disparity"]["mean_abs_error"].as_f64().unwrap() - 1.5).abs() < 1e-4);
    assert_eq!(v["disparity"]["within_1px"], 0.0);
    assert_eq!(v["disparity"]["within_3px"], 1.0);
    assert!(v["dense"]["p95_mean_abs_diff"].is_number());
    for k in ["per_class", "recall", "recall_by_height"] {
        assert!(!v[k].is_null(), "{k}");
    }
    // the table form names the paper's rows
    let o = odisp(&[
        "eval",
        "--data",
        d.to_str().unwrap(),
        "--detections",
        f.to_str().unwrap(),
    ]);
    assert!(text(&o).0.contains("Mean abs obj disparity error"));
    // a corrupt detections file is a one-line error
    std::fs::write(&f, "{\"format\": 3").unwrap();
    let o = odisp(&[
        "eval",
        "--data",
        d.to_str().unwrap(),
        "--detections",
        f.to_str().unwrap(),
    ]);
    assert_one_line_error(&o, "dets.json", "invalid detections file");
}

/// A set that mixes named rigs is scored per rig as well (JSON `per_rig`, and a table).
#[test]
fn eval_reports_each_named_rig_apart() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path().join("rigs");
    let o = odisp(&[
        "synth",
        "--out",
        d.to_str().unwrap(),
        "--count",
        "8",
        "--seed",
        "6",
        "--eye-size",
        "160x80",
        "--rig",
        "calibrated:0",
        "--rig",
        "webcams:2",
    ]);
    assert!(o.status.success(), "{:?}", text(&o));
    let ds = odisp_data::dataset::Dataset::open(&d).unwrap();
    let mut images = Vec::new();
    for it in ds.split("all").unwrap() {
        let rig = odisp_core::calib::rig_name(it.calibration.as_ref().unwrap()).unwrap();
        let a = it.load_annotation().unwrap().unwrap().annotation;
        // the calibrated rig's images get perfect detections, the webcams' none
        let dets = if rig.as_deref() == Some("calibrated") {
            a.objects
                .iter()
                .filter(|o| o.right.is_some() && !o.difficult)
                .map(|o| odisp_core::detection::Detection {
                    class: o.name.clone(),
                    score: 0.9,
                    left: o.left,
                    right: o.right.unwrap(),
                    dx: o.delta.unwrap().0,
                    dy: o.delta.unwrap().1,
                    dx_net: None,
                    dy_net: None,
                    distance_m: None,
                })
                .collect()
        } else {
            Vec::new()
        };
        images.push(odisp_core::detection::ImageDetections {
            id: it.id.clone(),
            image: None,
            eye_width: 160,
            eye_height: 80,
            detections: dets,
        });
    }
    let f = tmp.path().join("dets.json");
    odisp_core::detection::DetectionsFile::new(images)
        .save(&f)
        .unwrap();
    let args = [
        "eval",
        "--data",
        d.to_str().unwrap(),
        "--detections",
        f.to_str().unwrap(),
        "--split",
        "all",
    ];
    let o = odisp(&[&args[..], &["--json"]].concat());
    assert!(o.status.success(), "{:?}", text(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let r = &v["per_rig"];
    assert_eq!(r["calibrated"]["images"], 4);
    assert_eq!(r["webcams"]["images"], 4);
    assert_eq!(r["calibrated"]["precision"], 1.0);
    assert!(r["calibrated"]["tp"].as_u64().unwrap() > 0);
    assert_eq!(r["webcams"]["recall"], 0.0);
    assert_eq!(r["calibrated"]["disparity"]["mean_abs_error"], 0.0);
    let (out, _) = text(&odisp(&args));
    assert!(out.contains("Per rig") && out.contains("webcams"), "{out}");
    // a set of one rig has no per-rig report
    let one = tmp.path().join("one");
    synth(&one, "2");
    let o = odisp(&[
        "eval",
        "--data",
        one.to_str().unwrap(),
        "--detections",
        f.to_str().unwrap(),
        "--json",
        "--split",
        "all",
    ]);
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert!(v["per_rig"].is_null());
}

/// A dataset records its style; that file redraws the same images; bad styles are one-line errors.
#[test]
fn synth_styles_are_recorded_and_replayable() {
    let tmp = tempfile::tempdir().unwrap();
    let (a, b) = (tmp.path().join("a"), tmp.path().join("b"));
    let run = |out: &Path, style: &str| {
        odisp(&[
            "synth",
            "--out",
            out.to_str().unwrap(),
            "--count",
            "3",
            "--seed",
            "8",
            "--eye-size",
            "160x80",
            "--style",
            style,
        ])
    };
    let o = run(&a, "broad");
    assert!(o.status.success(), "{:?}", text(&o));
    let recorded = a.join("synth-style.toml");
    let o = run(&b, recorded.to_str().unwrap());
    assert!(o.status.success(), "{:?}", text(&o));
    for id in ["000000", "000001", "000002"] {
        let f = format!("JPEGImages/{id}.png");
        assert_eq!(
            std::fs::read(a.join(&f)).unwrap(),
            std::fs::read(b.join(&f)).unwrap()
        );
    }
    let (printed, _) = text(&odisp(&["synth", "--print-style", "heldout"]));
    assert!(
        printed.contains("photos = \"heldout\"") && printed.contains("greyscale = 1.0"),
        "{printed}"
    );
    let bad = tmp.path().join("bad.toml");
    std::fs::write(&bad, "base = \"broad\"\ngreyscale = 2.0\n").unwrap();
    assert_one_line_error(
        &run(&tmp.path().join("c"), bad.to_str().unwrap()),
        "bad.toml",
        "greyscale = 2",
    );
    assert_one_line_error(
        &run(&tmp.path().join("c"), "foggy"),
        "foggy",
        "not a built-in style",
    );
}

#[test]
fn help_teaches() {
    let (out, _) = text(&odisp(&["--help"]));
    for c in [
        "demo",
        "stack",
        "unstack",
        "synth",
        "dataset",
        "kitti",
        "eval",
        "train",
        "detect",
        "info",
        "bench",
        "calibrate",
    ] {
        assert!(out.contains(c), "{c} missing from --help");
    }
    let (out, _) = text(&odisp(&["synth", "--help"]));
    assert!(out.contains("--dy-max") && out.contains("Examples"));
}

/// Sizes that used to abort on allocation, overflow or hang are refused in one line before any
/// work starts.
#[test]
fn sizes_beyond_the_limits_are_refused_before_any_work() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("s");
    let out = out.to_str().unwrap();
    let o = odisp(&["synth", "--out", out, "--count", "18446744073709551615"]);
    assert_one_line_error(&o, "--count 18446744073709551615", "expected 1 to 10000000");
    let o = odisp(&["synth", "--out", out, "--count", "1000000000000"]);
    assert_one_line_error(&o, "--count 1000000000000", "expected 1 to");
    let o = odisp(&["synth", "--out", out, "--eye-size", "100000x100000"]);
    assert_one_line_error(&o, "--eye-size 100000x100000", "at most 8192");
    let o = odisp(&["detect", "--threads", "100000"]);
    assert_one_line_error(&o, "--threads 100000", "expected 1 to 1024");
    assert!(!Path::new(out).exists(), "nothing written");
}

/// Training configurations whose values are out of range are refused naming the field, also
/// with --preview (they used to panic at step 0).
#[test]
fn out_of_range_training_configs_are_refused_naming_the_field() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("d");
    synth(&data, "3");
    for (text, field) in [
        ("[augment]\nflip = 1.5\n", "augment.flip"),
        (
            "[augment]\ncrop = 1.0\nmin_crop = nan\n",
            "augment.min_crop",
        ),
        ("weight_decay = nan\n", "weight_decay"),
    ] {
        let cfg = tmp.path().join("bad.toml");
        std::fs::write(&cfg, text).unwrap();
        for extra in [
            &["--out", tmp.path().join("run").to_str().unwrap()][..],
            &["--preview", tmp.path().join("p").to_str().unwrap()][..],
        ] {
            let mut args = vec![
                "train",
                "--data",
                data.to_str().unwrap(),
                "--config",
                cfg.to_str().unwrap(),
                "--train-split",
                "all",
                "--val-split",
                "all",
            ];
            args.extend_from_slice(extra);
            let o = odisp(&args);
            assert_one_line_error(&o, field, "expected a finite number in");
        }
    }
    assert!(
        !tmp.path().join("run").exists(),
        "no run folder for a refused config"
    );
}

/// An annotation whose `<size>` is not its image's would silently shift every box: `eval` refuses
/// it naming the file, and an empty split is an error rather than a report of zeros.
#[test]
fn eval_refuses_a_wrong_size_and_an_empty_split() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("d");
    let d = data.to_str().unwrap();
    synth_splits(d, 2, 3, "0", "1");
    let o = odisp(&["eval", "--data", d, "--split", "val"]);
    assert_one_line_error(&o, d, "split `val` has no images");
    let xml = data.join("Annotations/000001.xml");
    let t = std::fs::read_to_string(&xml).unwrap();
    assert!(t.contains("<width>640</width>"));
    std::fs::write(&xml, t.replace("<width>640</width>", "<width>700</width>")).unwrap();
    let o = odisp(&["eval", "--data", d, "--split", "test"]);
    assert_one_line_error(&o, "000001.xml", "<size> says 700x640");
}

/// `odisp calibrate` chooses a threshold on one split and writes a copy of the model that carries
/// it; `info` shows it and `eval` applies it unless --score-threshold is given. Its output follows
/// the usual rules: no overwrite without --force, never onto its input.
#[test]
fn calibrate_writes_an_operating_point_that_eval_applies() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("d");
    let d = data.to_str().unwrap();
    synth_splits(d, 6, 5, "0.5", "0.5");
    // the bundled model's weights without its operating point
    let bundled = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models/od320.odisp");
    let m = odisp_net::modelfile::load(&bundled, &burn::tensor::Device::flex()).unwrap();
    let mut meta = m.meta.clone();
    meta.operating_point = None;
    let plain = tmp.path().join("plain.odisp");
    odisp_net::modelfile::save(&plain, &meta, m.net).unwrap();
    let bundled = plain.to_str().unwrap();
    let cal = tmp.path().join("cal.odisp");
    let c = cal.to_str().unwrap();
    let args = [
        "calibrate",
        "--model",
        bundled,
        "--data",
        d,
        "--split",
        "val",
        "--out",
        c,
    ];
    let o = odisp(&args);
    let (out, err) = text(&o);
    assert!(o.status.success(), "{err}");
    // the sweep's 17 rows and the choice
    assert_eq!(
        out.lines().filter(|l| l.starts_with("0.")).count(),
        17,
        "{out}"
    );
    let chosen: f32 = out
        .lines()
        .find_map(|l| l.strip_prefix("operating point: score "))
        .and_then(|l| l.split_whitespace().next())
        .and_then(|v| v.parse().ok())
        .unwrap_or_else(|| panic!("no operating point in {out}"));
    assert!((0.1..=0.9).contains(&chosen), "{chosen}");

    let (info, _) = text(&odisp(&["info", "--model", c]));
    assert!(info.contains("the model's operating point"), "{info}");
    let (info, _) = text(&odisp(&["info", "--model", bundled]));
    assert!(info.contains("records no operating point"), "{info}");

    let o = odisp(&["eval", "--data", d, "--split", "test", "--model", c]);
    let (out, err) = text(&o);
    assert!(o.status.success(), "{err}");
    assert!(
        out.contains(&format!("Score threshold / IoU               {chosen} /")),
        "{out}"
    );
    let o = odisp(&[
        "eval",
        "--data",
        d,
        "--split",
        "test",
        "--model",
        c,
        "--score-threshold",
        "0.7",
    ]);
    let (out, _) = text(&o);
    assert!(out.contains("0.7 (--score-threshold)"), "{out}");
    assert!(
        out.contains("Score threshold / IoU               0.7 /"),
        "{out}"
    );

    // the output exists now; and it may not be the input, even with --force
    assert_one_line_error(&odisp(&args), c, "already exists");
    let o = odisp(&[
        "calibrate",
        "--model",
        c,
        "--data",
        d,
        "--out",
        c,
        "--force",
    ]);
    assert_one_line_error(&o, c, "is also an input");
    let o = odisp(&[
        "calibrate",
        "--model",
        bundled,
        "--data",
        d,
        "--split",
        "train",
    ]);
    assert_one_line_error(&o, d, "split `train` has no images");
}

/// `odisp ... | head`: a closed stdout ends the command quietly with status 141 (as SIGPIPE
/// would), not with a panic and its backtrace.
#[test]
fn a_closed_stdout_ends_quietly() {
    let (reader, writer) = std::io::pipe().unwrap();
    drop(reader); // every write to `writer` now fails with EPIPE
    let o = Command::new(env!("CARGO_BIN_EXE_odisp"))
        .args(["synth", "--print-style", "heldout"])
        .stdout(writer)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(141), "{err}");
    assert!(!err.contains("panicked"), "{err}");
}

#[test]
fn dataset_rig_records_the_rig_beside_every_image() {
    let tmp = tempfile::tempdir().unwrap();
    let voc = tmp.path().join("s");
    synth(&voc, "3");
    let v = voc.to_str().unwrap();
    // the synthetic set has its rig already: not replaced without --force
    let o = odisp(&["dataset", "rig", v, "--focal", "300", "--baseline", "0.2"]);
    assert_one_line_error(&o, "Calibration", "--force");
    assert_one_line_error(
        &odisp(&["dataset", "rig", v]),
        "odisp dataset rig",
        "--focal",
    );
    let o = odisp(&[
        "dataset",
        "rig",
        v,
        "--focal",
        "300",
        "--baseline",
        "0.2",
        "--name",
        "mine",
        "--force",
    ]);
    assert!(o.status.success(), "{:?}", text(&o));
    assert!(
        text(&o).0.contains("wrote 3 calibration files"),
        "{:?}",
        text(&o)
    );
    let c: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(voc.join("Calibration/000002.json")).unwrap(),
    )
    .unwrap();
    assert_eq!(
        (c["focal_px"].as_f64(), c["baseline_m"].as_f64()),
        (Some(300.0), Some(0.2))
    );
    assert_eq!(
        (c["image_width"].as_u64(), c["rig"].as_str()),
        (Some(160), Some("mine"))
    );
    // a flat folder (images beside their annotations) gets NAME.calib.json, which its loader reads
    let flat = tmp.path().join("f");
    std::fs::create_dir(&flat).unwrap();
    for sub in ["JPEGImages", "Annotations"] {
        for e in std::fs::read_dir(voc.join(sub)).unwrap() {
            let p = e.unwrap().path();
            std::fs::copy(&p, flat.join(p.file_name().unwrap())).unwrap();
        }
    }
    let f = flat.to_str().unwrap();
    let o = odisp(&["dataset", "rig", f, "--focal", "300", "--baseline", "0.2"]);
    assert!(o.status.success(), "{:?}", text(&o));
    assert!(flat.join("000000.calib.json").is_file());
    let o = odisp(&[
        "eval", "--data", f, "--split", "all", "-q", "--engine", "burn",
    ]);
    let (out, err) = text(&o);
    assert!(o.status.success(), "{err}");
    assert!(
        out.contains("size check (the rig's baseline known for 3 of 3 pairs)"),
        "{out}"
    );
}
