//! `detect`, `eval --model`, `info` and `bench` end to end with a model file written by the library
//! (fresh weights: the commands' plumbing, not the model's accuracy, is under test here).

use burn::tensor::Device;
use image::{GrayImage, Luma, Rgb, RgbImage};
use odisp_core::detection::DetectionsFile;
use odisp_net::model::OdSsd;
use odisp_net::{modelfile, ModelMeta};
use odisp_ssd::Preset;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn odisp(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_odisp"))
        .args(args)
        .env("ODISP_HOME", "/nonexistent")
        .output()
        .expect("odisp runs")
}

fn text(o: &Output) -> (String, String) {
    (
        String::from_utf8_lossy(&o.stdout).into_owned(),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    )
}

fn model(dir: &Path) -> PathBuf {
    let p = dir.join("m.odisp");
    let classes = ["car", "cyclist", "pedestrian", "truck"]
        .map(String::from)
        .to_vec();
    let meta = ModelMeta::new(Preset::od320(), classes);
    let net = OdSsd::new(&meta.net_config(), &Device::flex());
    modelfile::save(&p, &meta, net).unwrap();
    p
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// `odisp ARGS` that must succeed, its stdout read as JSON.
fn json_ok(args: &[&str]) -> serde_json::Value {
    let o = odisp(args);
    let (out, err) = text(&o);
    assert!(o.status.success(), "{err}");
    serde_json::from_str(&out).unwrap_or_else(|e| panic!("{e}: {out}"))
}

fn assert_error(o: &Output, needle: &str) {
    let (_, err) = text(o);
    assert!(!o.status.success(), "expected failure: {err}");
    assert!(!err.contains("panicked"), "{err}");
    assert!(err.starts_with("error: ") && err.contains(needle), "{err}");
}

#[test]
fn detect_empty_grey_and_bad_inputs() {
    let tmp = tempfile::tempdir().unwrap();
    let m = model(tmp.path());
    // a flat grey pair: no objects, an empty table, exit 0
    let flat = tmp.path().join("flat.png");
    RgbImage::from_pixel(320, 320, Rgb([128, 128, 128]))
        .save(&flat)
        .unwrap();
    let o = odisp(&["detect", s(&flat), "--model", s(&m)]);
    let (out, err) = text(&o);
    assert!(o.status.success(), "{err}");
    assert!(out.contains("0 objects"), "{out}");
    // a grayscale stacked image is read as RGB
    let grey = tmp.path().join("grey.png");
    GrayImage::from_fn(200, 160, |x, y| Luma([((x * 3 + y) % 256) as u8]))
        .save(&grey)
        .unwrap();
    let o = odisp(&["detect", s(&grey), "--model", s(&m), "--json", "-"]);
    assert!(o.status.success(), "{}", text(&o).1);
    let f: DetectionsFile = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!((f.images[0].eye_width, f.images[0].eye_height), (200, 80));
    // a corrupt image names the file
    let bad = tmp.path().join("bad.png");
    std::fs::write(&bad, b"\x89PNG\r\n\x1a\nnot really").unwrap();
    assert_error(&odisp(&["detect", s(&bad), "--model", s(&m)]), "bad.png");
    // odd height cannot be a stacked pair
    let odd = tmp.path().join("odd.png");
    RgbImage::new(64, 63).save(&odd).unwrap();
    assert_error(&odisp(&["detect", s(&odd), "--model", s(&m)]), "odd.png");
    // a file that is not a model, and a model of the wrong preset
    assert_error(
        &odisp(&["detect", s(&flat), "--model", s(&flat)]),
        "not an odisp model file",
    );
    assert_error(
        &odisp(&["detect", s(&flat), "--model", s(&m), "--preset", "od640"]),
        "od320 model",
    );
    // a truncated model: header intact, weights cut
    let bytes = std::fs::read(&m).unwrap();
    let cut = tmp.path().join("cut.odisp");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    assert_error(
        &odisp(&["detect", s(&flat), "--model", s(&cut)]),
        "cut.odisp",
    );
    // a model file that does not exist
    let missing = tmp.path().join("missing.odisp");
    assert_error(
        &odisp(&["detect", s(&flat), "--model", s(&missing)]),
        "missing.odisp",
    );
}

#[test]
fn detect_json_draw_and_distance() {
    let tmp = tempfile::tempdir().unwrap();
    let m = model(tmp.path());
    let data = tmp.path().join("data");
    let o = odisp(&["synth", "--out", s(&data), "--count", "2", "--seed", "3"]);
    assert!(o.status.success(), "{}", text(&o).1);
    let json = tmp.path().join("d.json");
    let draw = tmp.path().join("draw");
    let imgs = data.join("JPEGImages");
    // a low threshold so that fresh weights report something
    let args = [
        "detect",
        s(&imgs),
        "--model",
        s(&m),
        "--score-threshold",
        "0.01",
        "--json",
        s(&json),
        "--draw",
        s(&draw),
        "--focal",
        "700",
        "--baseline",
        "0.5",
        // the run below without a rig gets no size check: compare like with like
        "--no-size-check",
    ];
    let o = odisp(&args);
    let (out, err) = text(&o);
    assert!(o.status.success(), "{err}");
    assert!(
        out.contains("000000.png") && out.contains("2 pairs"),
        "{out}"
    );
    let f = DetectionsFile::load(&json).unwrap();
    assert_eq!(f.images.len(), 2);
    assert_eq!(f.images[0].id, "000000");
    assert!(!f.images[0].detections.is_empty());
    for d in f.images.iter().flat_map(|i| &i.detections) {
        assert!(
            d.left.x0 >= 0.0 && d.left.x1 <= 640.0 && d.left.y1 <= 320.0,
            "{:?}",
            d.left
        );
        match d.distance_m {
            Some(z) => assert!((z as f64 - 350.0 / d.dx as f64).abs() < 1e-3 * z as f64),
            None => assert!(d.dx <= 0.0),
        }
    }
    assert!(draw.join("000000.png").exists() && draw.join("000001.png").exists());
    let pic = image::open(draw.join("000000.png")).unwrap();
    assert_eq!((pic.width(), pic.height()), (640, 640));
    // nothing is overwritten without --force
    assert_error(&odisp(&args), "--force");
    let mut forced = args.to_vec();
    forced.push("--force");
    assert!(odisp(&forced).status.success());
    // --left/--right gives the same result as the stacked image
    let o = odisp(&[
        "unstack",
        s(&imgs.join("000000.png")),
        "-o",
        s(&tmp.path().join("u")),
    ]);
    assert!(o.status.success(), "{}", text(&o).1);
    let (l, r) = (
        tmp.path().join("u/000000_left.png"),
        tmp.path().join("u/000000_right.png"),
    );
    let o = odisp(&[
        "detect",
        "--left",
        s(&l),
        "--right",
        s(&r),
        "--model",
        s(&m),
        "--score-threshold",
        "0.01",
        "--json",
        "-",
    ]);
    assert!(o.status.success(), "{}", text(&o).1);
    let g: DetectionsFile = serde_json::from_slice(&o.stdout).unwrap();
    // the same detections (distance aside: that run was given no calibration)
    let plain = |v: &[odisp_core::detection::Detection]| {
        v.iter()
            .map(|d| odisp_core::detection::Detection {
                distance_m: None,
                ..d.clone()
            })
            .collect::<Vec<_>>()
    };
    assert!(!g.images[0].detections.is_empty());
    assert_eq!(
        plain(&g.images[0].detections),
        plain(&f.images[0].detections)
    );
}

#[test]
fn eval_with_model_info_and_bench() {
    let tmp = tempfile::tempdir().unwrap();
    let m = model(tmp.path());
    let data = tmp.path().join("data");
    assert!(odisp(&[
        "synth",
        "--out",
        s(&data),
        "--count",
        "3",
        "--seed",
        "4",
        "--test-fraction",
        "0.5"
    ])
    .status
    .success());
    let v = json_ok(&[
        "eval",
        "--data",
        s(&data),
        "--model",
        s(&m),
        "--split",
        "all",
        "--json",
        "--shift-probe",
        "10,20",
    ]);
    assert_eq!(v["images"], 3);
    assert!(v["recall_by_height"]["64+"].is_object(), "{v}");
    assert_eq!(v["shift_probe"].as_array().unwrap().len(), 2);
    let o = odisp(&["info", "--model", s(&m)]);
    let (out, err) = text(&o);
    assert!(o.status.success(), "{err}");
    assert!(
        out.contains("parameters") && out.contains("FP32 size") && out.contains("od320"),
        "{out}"
    );
    let v = json_ok(&[
        "bench",
        "--model",
        s(&m),
        "--iters",
        "2",
        "--warmup",
        "0",
        "--json",
    ]);
    for k in ["preprocess", "inference", "decode_NMS", "total"] {
        assert!(v[k]["median_ms"].as_f64().unwrap() >= 0.0, "{k}: {v}");
    }
    assert_eq!(v["eye_size"], serde_json::json!([640, 320]));
    // a camera's own frame size: the bench pair is drawn at it and resized to the preset
    let v = json_ok(&[
        "bench",
        "--model",
        s(&m),
        "--iters",
        "1",
        "--warmup",
        "0",
        "--eye-size",
        "200x150",
        "--json",
    ]);
    assert_eq!(v["eye_size"], serde_json::json!([200, 150]), "{v}");
    assert_error(
        &odisp(&["bench", "--model", s(&m), "--eye-size", "10x5"]),
        "--eye-size 10x5",
    );
}

#[test]
fn the_main_command_runs_the_bundled_model_on_the_bundled_samples() {
    let tmp = tempfile::tempdir().unwrap();
    let o = Command::new(env!("CARGO_BIN_EXE_odisp"))
        .arg("detect")
        .current_dir(tmp.path())
        .env_remove("ODISP_HOME")
        .output()
        .unwrap();
    let (out, err) = text(&o);
    assert!(o.status.success(), "{err}");
    assert!(
        out.contains("synth-000000.png") && out.contains("pictures in odisp-detect/"),
        "{out}"
    );
    assert!(tmp.path().join("odisp-detect/synth-000000.png").exists());
    // a second run replaces its own pictures
    let o = Command::new(env!("CARGO_BIN_EXE_odisp"))
        .arg("detect")
        .current_dir(tmp.path())
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", text(&o).1);
}

/// `odisp detect` with the bundled model on the bundled sample `synth-000000.png` and `extra`
/// arguments, its --json output read back (written as `name` in `dir`).
fn detect_sample(dir: &Path, extra: &[&str], name: &str) -> DetectionsFile {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let sample = root.join("samples/synth-000000.png");
    let json = dir.join(name);
    let mut args = vec!["detect", s(&sample), "--json", s(&json)];
    args.extend_from_slice(extra);
    let o = Command::new(env!("CARGO_BIN_EXE_odisp"))
        .args(&args)
        .env("ODISP_HOME", &root)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", text(&o).1);
    DetectionsFile::load(&json).unwrap()
}

#[test]
fn dx_refinement_keeps_the_network_value_and_no_refine_reports_it_alone() {
    let tmp = tempfile::tempdir().unwrap();
    let run = |extra: &[&str], name: &str| detect_sample(tmp.path(), extra, name);
    // the sample's calibration beside it would turn the size check on, which judges refined and
    // network disparities differently
    let refined = run(&["--no-size-check"], "refined.json");
    let raw = run(&["--no-refine", "--no-size-check"], "raw.json");
    let (r, n) = (&refined.images[0].detections, &raw.images[0].detections);
    assert!(!n.is_empty() && r.len() == n.len());
    assert!(n.iter().all(|d| d.dx_net.is_none() && d.dy_net.is_none()));
    assert!(r.iter().any(|d| d.dx_net.is_some()), "nothing refined");
    for (a, b) in r.iter().zip(n) {
        // Same network, same boxes; the refined detection remembers the network's dx.
        assert_eq!(a.left, b.left);
        assert_eq!(a.dx_net.unwrap_or(a.dx), b.dx);
        assert_eq!(a.dy_net.unwrap_or(a.dy), b.dy);
        assert!((a.left.x0 - a.right.x0 - a.dx).abs() < 0.01 || a.right.x0 == 0.0);
        assert!((a.left.y0 - a.right.y0 - a.dy).abs() < 0.01 || a.right.y0 == 0.0);
    }
}

#[test]
fn the_size_check_uses_the_calibration_beside_the_sample() {
    use odisp_core::size_check::{Size, SizeCheck};
    let tmp = tempfile::tempdir().unwrap();
    let run = |extra: &[&str], name: &str| detect_sample(tmp.path(), extra, name);
    // a low threshold, so that there are boxes no car or truck could fill
    let checked = run(&["--score-threshold", "0.05"], "checked.json");
    let all = run(
        &["--score-threshold", "0.05", "--no-size-check"],
        "all.json",
    );
    let (c, a) = (&checked.images[0].detections, &all.images[0].detections);
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let calib =
        odisp_core::calib::Calibration::load_json(&root.join("samples/synth-000000.calib.json"))
            .unwrap();
    let check = SizeCheck::default();
    let judge = |d: &odisp_core::detection::Detection| {
        check.judge(
            d,
            calib.baseline_m as f32,
            checked.images[0].eye_height as f32,
        )
    };
    let implausible = a
        .iter()
        .filter(|d| judge(d) != Size::Plausible && judge(d) != Size::Unchecked);
    let n = implausible.count();
    assert!(n > 0, "no implausible detection among {}", a.len());
    assert!(
        c.len() < a.len() && c.len() >= a.len() - n,
        "{} of {}",
        c.len(),
        a.len()
    );
    // the report says what the check did
    let sample = root.join("samples/synth-000000.png");
    let o = Command::new(env!("CARGO_BIN_EXE_odisp"))
        .args(["detect", s(&sample), "--score-threshold", "0.05"])
        .env("ODISP_HOME", &root)
        .output()
        .unwrap();
    let (out, err) = text(&o);
    assert!(o.status.success(), "{err}");
    let removed = a.len() - c.len();
    let word = if removed == 1 {
        "detection"
    } else {
        "detections"
    };
    assert!(
        out.contains(&format!(
            "size check (the rig's baseline known for 1 of 1 pair): {removed} {word} removed"
        )),
        "{out}"
    );
    // every detection kept is plausible, and is one of the unchecked run's (rematched ones with a
    // new disparity)
    for d in c {
        assert!(
            matches!(judge(d), Size::Plausible | Size::Unchecked),
            "{d:?}"
        );
        assert!(a
            .iter()
            .any(|e| e.left == d.left && e.class == d.class && e.score == d.score));
    }
}

#[test]
fn flip_merges_the_pair_with_its_stereo_mirror_image() {
    let tmp = tempfile::tempdir().unwrap();
    let run = |extra: &[&str], name: &str| {
        let mut args = vec!["--no-refine", "--no-size-check"];
        args.extend_from_slice(extra);
        detect_sample(tmp.path(), &args, name)
    };
    let plain = run(&["--score-threshold", "0.05"], "plain.json");
    let flip = run(&["--flip", "--score-threshold", "0.3"], "flip.json");
    let (p, f) = (&plain.images[0].detections, &flip.images[0].detections);
    assert!(!f.is_empty());
    assert!(f.iter().all(|d| d.score >= 0.3));
    // A merged score is the mean of the two passes' (0 where one pass missed the object), so it
    // never exceeds (1 + the plain pass's score) / 2 for the object.
    for d in f {
        let sa = p
            .iter()
            .filter(|q| q.class == d.class && q.left.iou(&d.left) >= 0.5)
            .map(|q| q.score)
            .fold(0f32, f32::max);
        assert!(d.score <= (1.0 + sa) / 2.0 + 1e-4, "{d:?} plain {sa}");
    }
    // Objects the plain pass is sure of are found by the merge too, at about the same place.
    for q in p.iter().filter(|q| q.score >= 0.95) {
        assert!(
            f.iter()
                .any(|d| d.class == q.class && d.left.iou(&q.left) >= 0.7),
            "{q:?} lost"
        );
    }
}

#[test]
fn zoom_adds_small_objects_from_a_larger_pass_and_keeps_the_first_pass_large_ones() {
    let tmp = tempfile::tempdir().unwrap();
    let run = |extra: &[&str], name: &str| detect_sample(tmp.path(), extra, name);
    // At 0.5 the plain pass misses the sample's smallest car (10 px tall), which the zoomed pass
    // finds; at the model's own threshold the plain pass already has every object.
    let plain = run(&["--score-threshold", "0.5"], "plain.json");
    let zoom = run(
        &[
            "--score-threshold",
            "0.5",
            "--zoom",
            "2",
            "--zoom-heights",
            "0,0.2,0.05",
        ],
        "zoom.json",
    );
    let eye_h = plain.images[0].eye_height as f32;
    let (p, z) = (&plain.images[0].detections, &zoom.images[0].detections);
    assert!(
        !p.is_empty() && z.len() > p.len(),
        "plain {p:?}\nzoom {z:?}"
    );
    // Every first-pass detection at least 0.05 of the eye height tall is kept, or replaced by a
    // better-scoring one of its class over it (NMS over both passes).
    for q in p.iter().filter(|q| q.left.height() >= 0.05 * eye_h) {
        assert!(
            z.iter().any(|d| d.class == q.class
                && d.left.iou(&q.left) > 0.45
                && d.score >= q.score - 1e-6),
            "{q:?} lost"
        );
    }
    // What the zoomed pass adds is shorter than 0.2 of the eye height.
    for d in z {
        let first = p
            .iter()
            .any(|q| q.class == d.class && q.left.iou(&d.left) > 0.99);
        assert!(first || d.left.height() < 0.2 * eye_h, "{d:?}");
    }
    // clear errors on bad settings
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let (sample, model) = (
        root.join("samples/synth-000000.png"),
        root.join("models/od320.odisp"),
    );
    let bad = |extra: &[&str], needle: &str| {
        let mut args = vec!["detect", s(&sample), "--model", s(&model), "--zoom"];
        args.extend_from_slice(extra);
        assert_error(&odisp(&args), needle);
    };
    bad(&["1"], "2, 3 or 4");
    bad(&["2", "--zoom-heights", "0.3,0.2"], "range not empty");
    bad(&["2", "--zoom-heights", "0,x"], "MIN,MAX");
}
