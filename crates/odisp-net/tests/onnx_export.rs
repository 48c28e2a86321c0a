//! The exported ONNX model against burn: the bundled model is exported (fixed size, and free size
//! at the preset's size and at twice it), burn's raw head outputs for a fixed input (a synthetic
//! pair) are written beside it, and ONNX Runtime (PyPI
//! `onnxruntime`, run by `tests/onnx_check.py`, an independent implementation of every layer)
//! must reproduce them within 1e-4 (absolute, on values scaled by max(1, |burn|)).
//! `.ci/run` installs onnxruntime; without it the test fails and says how to get it
//! (`ODISP_SKIP_ONNX_TEST=1` skips it explicitly).

use std::path::Path;
use std::process::Command;

use burn::tensor::Device;
use odisp_data::synth::{generate, SynthConfig};
use odisp_net::{modelfile, onnx, Detector};
use odisp_ssd::input::prepare;

fn f32_file(path: &Path, v: &[f32]) {
    let bytes: Vec<u8> = v.iter().flat_map(|x| x.to_le_bytes()).collect();
    std::fs::write(path, bytes).unwrap();
}

#[test]
fn onnx_export_matches_burn_in_onnx_runtime() {
    if std::env::var_os("ODISP_SKIP_ONNX_TEST").is_some() {
        eprintln!("ODISP_SKIP_ONNX_TEST is set: skipped");
        return;
    }
    let probe = Command::new("python3")
        .args([
            "-c",
            "import onnxruntime, numpy; print(onnxruntime.__version__)",
        ])
        .output();
    let ok = probe.as_ref().is_ok_and(|o| o.status.success());
    assert!(
        ok,
        "this test needs python3 with onnxruntime and numpy (`pip install onnxruntime numpy`; `bash .ci/run` installs them), or ODISP_SKIP_ONNX_TEST=1"
    );
    println!(
        "onnxruntime {}",
        String::from_utf8_lossy(&probe.unwrap().stdout).trim()
    );

    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let model = modelfile::load(&root.join("models/od320.odisp"), &Device::flex()).unwrap();
    let det = Detector::new(model, Device::flex());
    let s = generate(
        &SynthConfig {
            seed: 77,
            eye_width: 640,
            eye_height: 320,
            ..SynthConfig::default()
        },
        0,
    );
    let n = &det.meta.normalisation;
    let preset = det.meta.preset.clone();
    let fixed = onnx::export(det.net().unwrap(), &det.meta);
    let any = onnx::export_any_size(det.net().unwrap(), &det.meta);
    // the fixed graph at the preset's size; the free-size graph at that size and at twice it (the
    // zoomed pass: the 640x320 pair at its own pixels)
    check(
        &root,
        &det,
        &fixed,
        &prepare(&s.pair, &preset, n.mean, n.scale).0,
        None,
    );
    check(
        &root,
        &det,
        &any,
        &prepare(&s.pair, &preset, n.mean, n.scale).0,
        None,
    );
    let zoomed = odisp_ssd::Preset {
        eye_width: 2 * preset.eye_width,
        eye_height: 2 * preset.eye_height,
        ..preset.clone()
    };
    let input = prepare(&s.pair, &zoomed, n.mean, n.scale).0;
    check(&root, &det, &any, &input, Some((640, 320)));
}

/// Run `bytes` on `input` in ONNX Runtime and compare with burn's raw outputs (at `eye` (w, h),
/// or the preset's size).
fn check(root: &Path, det: &Detector, bytes: &[u8], input: &[f32], eye: Option<(usize, usize)>) {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("od320.onnx");
    std::fs::write(&path, bytes).unwrap();
    f32_file(&dir.path().join("input.f32"), input);
    let inputs = [input.to_vec()];
    let p = &det.meta.preset;
    let (w, h) = eye.unwrap_or((p.eye_width as usize, p.eye_height as usize));
    // the input's shape, for a graph whose own is free
    std::fs::write(dir.path().join("input.shape"), format!("1 3 {} {w}", 2 * h)).unwrap();
    let raw = match eye {
        Some(_) => det
            .raw_at(&inputs, w, h)
            .expect("burn runs any size")
            .remove(0),
        None => det.raw(&inputs).remove(0),
    };
    for (k, (conf, loc)) in raw.iter().enumerate() {
        f32_file(
            &dir.path().join(format!("{}.f32", onnx::conf_name(k))),
            conf,
        );
        f32_file(&dir.path().join(format!("{}.f32", onnx::loc_name(k))), loc);
    }
    let out = Command::new("python3")
        .arg(root.join("crates/odisp-net/tests/onnx_check.py"))
        .arg(&path)
        .arg(dir.path())
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    println!("{stdout}{}", String::from_utf8_lossy(&out.stderr));
    assert!(
        out.status.success(),
        "ONNX Runtime disagrees with burn: {stdout}"
    );
    let report: serde_json::Value = serde_json::from_str(stdout.trim()).unwrap();
    assert_eq!(report["outputs"].as_object().unwrap().len(), 2 * raw.len());
    let keys: Vec<&str> = report["metadata"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_str().unwrap())
        .collect();
    assert!(
        keys.contains(&"odisp") && keys.contains(&"classes") && keys.contains(&"input_size"),
        "{keys:?}"
    );
    println!(
        "ONNX file {} bytes, eye {eye:?}; max |onnxruntime - burn| {}",
        bytes.len(),
        report["max_abs"]
    );
}
