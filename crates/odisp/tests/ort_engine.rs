//! `odisp export` + `odisp detect --engine ort` against burn on the bundled model and samples:
//! the same detections (class, boxes, dx within 1e-3 px, scores within 1e-4), decoded by the same
//! Rust code. Needs ONNX Runtime (`pip install onnxruntime`; `bash .ci/run` installs it); without
//! it the test fails and says so (`ODISP_SKIP_ONNX_TEST=1` skips it explicitly). Also checks the
//! errors: no library, an .odisp file on the ort engine, an existing output; and the INT8 export
//! (`pip install onnx` as well).

use odisp_core::detection::DetectionsFile;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn odisp(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_odisp"))
        .args(args)
        .current_dir(root())
        .output()
        .expect("odisp runs")
}

fn ok(o: &Output) -> String {
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "odisp failed: {err}");
    String::from_utf8_lossy(&o.stdout).into_owned()
}

/// Whether `ODISP_SKIP_ONNX_TEST` asks to skip the ONNX Runtime tests (said on stderr).
fn skipped() -> bool {
    let skip = std::env::var_os("ODISP_SKIP_ONNX_TEST").is_some();
    if skip {
        eprintln!("ODISP_SKIP_ONNX_TEST is set: skipped");
    }
    skip
}

#[test]
fn ort_engine_detects_what_burn_detects() {
    if skipped() {
        return;
    }
    let tmp = tempfile::tempdir().unwrap();
    let onnx = tmp.path().join("od320.onnx");
    let out = ok(&odisp(&[
        "export",
        "--model",
        "models/od320.odisp",
        "--out",
        onnx.to_str().unwrap(),
    ]));
    assert!(out.contains("FP32"), "{out}");
    // the older spelling (positional model, --onnx) still works: refused here only for the
    // existing output
    // an existing output is not replaced without --force
    let o = odisp(&[
        "export",
        "models/od320.odisp",
        "--onnx",
        onnx.to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("--force"));

    let sample = "samples/synth-000000.png";
    let burn: DetectionsFile = serde_json::from_str(&ok(&odisp(&[
        "detect",
        sample,
        "--engine",
        "burn",
        "--json",
        "-",
        "--score-threshold",
        "0.3",
    ])))
    .unwrap();
    let o = odisp(&[
        "detect",
        sample,
        "--model",
        onnx.to_str().unwrap(),
        "--json",
        "-",
        "--score-threshold",
        "0.3",
    ]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        o.status.success(),
        "the ort engine failed ({err}); it needs ONNX Runtime: `pip install onnxruntime` (bash .ci/run installs it) or ODISP_SKIP_ONNX_TEST=1"
    );
    let ort: DetectionsFile = serde_json::from_slice(&o.stdout).unwrap();
    let (a, b) = (&burn.images[0].detections, &ort.images[0].detections);
    assert!(
        !a.is_empty(),
        "the bundled model finds objects in the sample"
    );
    assert_eq!(a.len(), b.len(), "burn {a:?}\nort {b:?}");
    for (x, y) in a.iter().zip(b) {
        assert_eq!(x.class, y.class);
        assert!((x.score - y.score).abs() < 1e-4, "{x:?} vs {y:?}");
        assert!((x.dx - y.dx).abs() < 1e-3, "{x:?} vs {y:?}");
        for (p, q) in [x.left, x.right].iter().zip([y.left, y.right]) {
            let d = [p.x0 - q.x0, p.y0 - q.y0, p.x1 - q.x1, p.y1 - q.y1];
            assert!(d.iter().all(|v| v.abs() < 1e-3), "{x:?} vs {y:?}");
        }
    }

    // clear errors
    let o = odisp(&[
        "detect",
        sample,
        "--engine",
        "ort",
        "--model",
        "models/od320.odisp",
    ]);
    assert!(String::from_utf8_lossy(&o.stderr).contains("odisp export"));
    let o = odisp(&[
        "detect",
        sample,
        "--model",
        onnx.to_str().unwrap(),
        "--ort-lib",
        "/nonexistent/libonnxruntime.so",
    ]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("no such file"));
    let o = odisp(&[
        "detect",
        sample,
        "--engine",
        "burn",
        "--model",
        onnx.to_str().unwrap(),
    ]);
    assert!(String::from_utf8_lossy(&o.stderr).contains("--engine ort"));
    // a graph of the preset's size has no zoomed pass, and says how to get one
    let o = odisp(&[
        "detect",
        sample,
        "--model",
        onnx.to_str().unwrap(),
        "--zoom",
        "2",
    ]);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("--zoom") && err.contains("--any-size") && err.contains("--engine burn"),
        "{err}"
    );
    // a free-size graph runs it, with burn's detections
    let any = tmp.path().join("od320-any.onnx");
    let out = ok(&odisp(&[
        "export",
        "models/od320.odisp",
        "--any-size",
        "--onnx",
        any.to_str().unwrap(),
    ]));
    assert!(out.contains("any size"), "{out}");
    let zoomed = |engine: &[&str]| -> DetectionsFile {
        let mut args = vec![
            "detect",
            sample,
            "--zoom",
            "2",
            "--json",
            "-",
            "--score-threshold",
            "0.3",
        ];
        args.extend_from_slice(engine);
        serde_json::from_str(&ok(&odisp(&args))).unwrap()
    };
    let a = zoomed(&["--engine", "burn"]);
    let b = zoomed(&["--model", any.to_str().unwrap()]);
    let (a, b) = (&a.images[0].detections, &b.images[0].detections);
    assert!(!a.is_empty());
    assert_eq!(a.len(), b.len(), "burn {a:?}\nort {b:?}");
    for (x, y) in a.iter().zip(b) {
        assert_eq!(x.class, y.class);
        assert!((x.score - y.score).abs() < 1e-4, "{x:?} vs {y:?}");
        assert!((x.dx - y.dx).abs() < 1e-3, "{x:?} vs {y:?}");
    }
}

#[test]
fn with_no_model_the_bundled_onnx_model_runs_on_onnx_runtime_and_the_header_says_so() {
    if skipped() {
        return;
    }
    let sample = "samples/synth-000000.png";
    // the header is the first line of the output
    let header = |o: &Output| -> String { ok(o).lines().next().unwrap_or_default().to_string() };
    let h = header(&odisp(&["detect", sample]));
    assert!(
        h.starts_with("model ")
            && h.contains("models/od320")
            && h.contains(".onnx on onnxruntime")
            && h.contains("ONNX Runtime found"),
        "{h}"
    );
    // FP32 or INT8: measured once per machine and cached; ODISP_INT8 decides instead
    let cache = tempfile::tempdir().unwrap();
    let run_with = |k: &str, v: &str| {
        Command::new(env!("CARGO_BIN_EXE_odisp"))
            .args(["detect", sample])
            .env(k, v)
            .current_dir(root())
            .output()
            .unwrap()
    };
    let cache_dir = cache.path().to_str().unwrap();
    let first = header(&run_with("ODISP_CACHE_DIR", cache_dir));
    let file = cache.path().join("int8-check.json");
    assert!(
        first.contains("INT8 inference")
            && first.contains(&format!("cached in {}", file.display())),
        "{first}"
    );
    let cached: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&file).unwrap()).unwrap();
    let entry = cached.as_object().unwrap().values().next().unwrap().clone();
    assert!(entry["fp32_ms"].as_f64().unwrap() > 0.0, "{cached}");
    // the second run reads the same answer back
    let second = header(&run_with("ODISP_CACHE_DIR", cache_dir));
    assert_eq!(first, second);
    let h = header(&run_with("ODISP_INT8", "1"));
    assert!(
        h.contains("od320-int8.onnx on onnxruntime") && h.contains("INT8: ODISP_INT8=1"),
        "{h}"
    );
    let h = header(&run_with("ODISP_INT8", "0"));
    assert!(
        h.contains("od320.onnx on onnxruntime") && h.contains("FP32: ODISP_INT8=0"),
        "{h}"
    );
    // --engine burn and a .odisp model choose burn, each saying why
    for (args, why) in [
        (["--engine", "burn"], "--engine"),
        (["--model", "models/od320.odisp"], "a .odisp model file"),
    ] {
        let mut all = vec!["detect", sample];
        all.extend(args);
        let h = header(&odisp(&all));
        assert!(h.contains("on burn") && h.contains(why), "{h}");
    }
    // without ONNX Runtime, burn, saying what to install
    let o = Command::new(env!("CARGO_BIN_EXE_odisp"))
        .args(["detect", sample])
        .env("ORT_DYLIB_PATH", "/nonexistent/libonnxruntime.so")
        .current_dir(root())
        .output()
        .unwrap();
    let h = header(&o);
    assert!(
        h.contains("on burn")
            && h.contains("ONNX Runtime not found")
            && h.contains("pip install onnxruntime"),
        "{h}"
    );
    // eval's Detector line says the same
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("data");
    ok(&odisp(&[
        "synth",
        "--out",
        data.to_str().unwrap(),
        "--count",
        "2",
        "--seed",
        "3",
    ]));
    let v: serde_json::Value = serde_json::from_str(&ok(&odisp(&[
        "eval",
        "--data",
        data.to_str().unwrap(),
        "--split",
        "all",
        "--json",
    ])))
    .unwrap();
    let d = v["detector"].as_str().unwrap();
    assert!(
        d.contains(".onnx: onnxruntime") && d.contains("ONNX Runtime found"),
        "{d}"
    );
}

/// `odisp export --int8` calibrates on a dataset's frames (ONNX Runtime's quantiser, which needs
/// the `onnx` package; `bash .ci/run` installs it) and the INT8 graph finds what burn finds with
/// confidence; an empty calibration split is refused before the quantiser runs.
#[test]
fn int8_export_calibrates_on_a_dataset_and_finds_what_burn_finds() {
    if skipped() {
        return;
    }
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("calib");
    let d = data.to_str().unwrap();
    let o = odisp(&[
        "synth",
        "--out",
        d,
        "--count",
        "4",
        "--seed",
        "77",
        "--val-fraction",
        "0",
        "--test-fraction",
        "0",
        "-q",
    ]);
    ok(&o);
    let int8 = tmp.path().join("int8.onnx");
    let q = int8.to_str().unwrap();
    let out = ok(&odisp(&[
        "export",
        "--model",
        "models/od320.odisp",
        "--out",
        q,
        "--int8",
        "--calib-data",
        d,
        "--calib-count",
        "4",
    ]));
    assert!(out.contains("INT8 QDQ"), "{out}");
    let sample = "samples/synth-000000.png";
    let detect = |extra: &[&str]| -> DetectionsFile {
        let mut args = vec!["detect", sample, "--json", "-"];
        args.extend_from_slice(extra);
        serde_json::from_str(&ok(&odisp(&args))).unwrap()
    };
    let burn = detect(&["--engine", "burn"]);
    let quant = detect(&["--model", q]);
    let (b, i) = (&burn.images[0].detections, &quant.images[0].detections);
    let sure: Vec<_> = b.iter().filter(|d| d.score >= 0.9).collect();
    assert!(!sure.is_empty(), "{b:?}");
    for d in sure {
        assert!(
            i.iter()
                .any(|e| e.class == d.class && e.left.iou(&d.left) >= 0.8),
            "INT8 lost {d:?}\n{i:?}"
        );
    }
    let o = odisp(&[
        "export",
        "--model",
        "models/od320.odisp",
        "--out",
        tmp.path().join("x.onnx").to_str().unwrap(),
        "--int8",
        "--calib-data",
        d,
        "--calib-split",
        "test",
    ]);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("split `test`"), "{err}");
}
