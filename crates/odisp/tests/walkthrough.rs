//! The README's own-data walkthrough end to end, as a user runs it: a flat folder of stacked pairs
//! labelled through `odisp label`'s HTTP API (the browser's calls), its rig recorded by `odisp
//! dataset rig`, `odisp train --data` with no other flag than a step limit (fine-tuning the bundled
//! model; `person`, a class it does not know, is added and `truck` dropped), `odisp eval --plots`,
//! `odisp export`, and `odisp detect --engine ort` on the export. Needs ONNX Runtime for the last
//! step (`pip install onnxruntime`; `bash .ci/run` installs it); `ODISP_SKIP_ONNX_TEST=1` skips that
//! step explicitly.

use std::io::{BufRead, BufReader, Read, Write};
use std::net::TcpStream;
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};

use odisp_core::detection::DetectionsFile;
use odisp_core::stereo::save_rgb;
use odisp_data::synth::{generate, SynthConfig};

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

fn ok(o: &Output) -> (String, String) {
    let (out, err) = (
        String::from_utf8_lossy(&o.stdout).into_owned(),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    );
    assert!(o.status.success(), "odisp failed:\n{out}\n{err}");
    (out, err)
}

struct Server(std::process::Child);
impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// One HTTP/1.1 request to the label server; (status, body).
fn http(port: u16, method: &str, path: &str, body: &str) -> (u16, String) {
    let mut s = TcpStream::connect(("127.0.0.1", port)).expect("server reachable");
    write!(
        s,
        "{method} {path} HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nOrigin: http://127.0.0.1:{port}\r\nContent-Type: application/json\r\nContent-Length: {}\r\nConnection: close\r\n\r\n{body}",
        body.len()
    )
    .unwrap();
    let mut text = String::new();
    s.read_to_string(&mut text).unwrap();
    let status = text
        .split_whitespace()
        .nth(1)
        .and_then(|c| c.parse().ok())
        .unwrap_or(0);
    let body = text.split("\r\n\r\n").nth(1).unwrap_or("").to_string();
    (status, body)
}

#[test]
fn label_fine_tune_evaluate_export_detect() {
    let tmp = tempfile::tempdir().unwrap();
    let pairs = tmp.path().join("pairs");
    std::fs::create_dir_all(&pairs).unwrap();
    // 1. a flat folder of stacked pairs, unlabelled
    let cfg = SynthConfig {
        seed: 4242,
        eye_width: 640,
        eye_height: 320,
        ..SynthConfig::default()
    };
    let samples: Vec<_> = (0..3).map(|i| generate(&cfg, i)).collect();
    for s in &samples {
        save_rgb(&s.pair.stacked(), &pairs.join(format!("{}.png", s.id))).unwrap();
    }

    // 2. label them through the label server's API: cars as cars, pedestrians as `person`,
    // nothing else
    let server = Command::new(env!("CARGO_BIN_EXE_odisp"))
        .args([
            "label",
            pairs.to_str().unwrap(),
            "--port",
            "0",
            "--classes",
            "car,person",
        ])
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .expect("odisp label starts");
    let mut server = Server(server);
    let mut lines = BufReader::new(server.0.stdout.take().unwrap()).lines();
    let port: u16 = lines
        .by_ref()
        .map_while(Result::ok)
        .find_map(|l| {
            l.split("http://127.0.0.1:").nth(1).and_then(|r| {
                r.trim_end_matches(|c: char| !c.is_ascii_digit())
                    .parse()
                    .ok()
            })
        })
        .expect("the server prints its address");
    let mut labelled = (0, 0);
    for s in &samples {
        let objects: Vec<serde_json::Value> = s
            .annotation
            .objects
            .iter()
            .filter_map(|o| {
                let name = match o.name.as_str() {
                    "car" => "car",
                    "pedestrian" => "person",
                    _ => return None,
                };
                if name == "car" {
                    labelled.0 += 1;
                } else {
                    labelled.1 += 1;
                }
                Some(serde_json::json!({"name": name, "left": o.left, "right": o.right}))
            })
            .collect();
        let body = serde_json::json!({"version": "none", "objects": objects}).to_string();
        let (status, reply) = http(port, "PUT", &format!("/api/annotation/{}", s.id), &body);
        assert_eq!(status, 200, "{reply}");
    }
    drop(server);
    assert!(
        labelled.0 > 0 && labelled.1 > 0,
        "{labelled:?} cars and persons"
    );

    // the rig, for distances and the size check
    let (out, _) = ok(&odisp(&[
        "dataset",
        "rig",
        pairs.to_str().unwrap(),
        "--focal",
        "451",
        "--baseline",
        "0.075",
    ]));
    assert!(out.contains("NAME.calib.json beside each image"), "{out}");

    // 3. fine-tune the bundled model: no config, two steps
    let run = tmp.path().join("run");
    let (out, err) = ok(&odisp(&[
        "train",
        "--data",
        pairs.to_str().unwrap(),
        "--out",
        run.to_str().unwrap(),
        "--max-steps",
        "2",
    ]));
    assert!(err.contains("fine-tuning"), "{err}");
    // person starts fresh or from the class the bundled model takes its objects for
    assert!(
        err.contains("classes: car (kept), person (new")
            && err.contains("; dropped: cyclist, pedestrian, truck"),
        "{err}"
    );
    assert!(out.contains("trained 2 steps"), "{out}");
    let best = run.join("best.odisp");
    let (meta, _) = odisp_net::modelfile::read_meta(&best).unwrap();
    assert_eq!(meta.classes, vec!["car", "person"]);
    assert_eq!(meta.training["class_map"]["new"][0], "person");
    assert!(
        !std::fs::read_dir(&run).unwrap().any(|e| e
            .unwrap()
            .file_name()
            .to_string_lossy()
            .starts_with("epoch-")),
        "no per-epoch copies by default"
    );

    // 4. evaluate with pictures
    let plots = tmp.path().join("plots");
    let (out, _) = ok(&odisp(&[
        "eval",
        "--data",
        pairs.to_str().unwrap(),
        "--split",
        "all",
        "--model",
        best.to_str().unwrap(),
        "--plots",
        plots.to_str().unwrap(),
    ]));
    assert!(out.contains("Precision (all classes)"), "{out}");
    assert!(
        out.contains("size check (the rig's baseline known for"),
        "{out}"
    );
    for f in odisp_plot::report::FILES {
        let img = image::open(plots.join(f)).unwrap_or_else(|e| panic!("{f}: {e}"));
        assert!(img.width() >= 480, "{f}");
    }

    // 5. export and detect with ONNX Runtime
    let onnx = tmp.path().join("mine.onnx");
    ok(&odisp(&[
        "export",
        "--model",
        best.to_str().unwrap(),
        "--out",
        onnx.to_str().unwrap(),
    ]));
    if std::env::var_os("ODISP_SKIP_ONNX_TEST").is_some() {
        eprintln!("ODISP_SKIP_ONNX_TEST is set: the ONNX Runtime step skipped");
        return;
    }
    let image = pairs.join(format!("{}.png", samples[0].id));
    let (out, _) = ok(&odisp(&[
        "detect",
        image.to_str().unwrap(),
        "--model",
        onnx.to_str().unwrap(),
        "--engine",
        "ort",
        "--score-threshold",
        "0.05",
        "--json",
        "-",
    ]));
    let dets: DetectionsFile = serde_json::from_str(&out).unwrap();
    assert_eq!(dets.images.len(), 1);
    // the rig beside the pair gives each detection with a disparity its distance
    assert!(dets.images[0]
        .detections
        .iter()
        .all(|d| d.distance_m.is_some() == (d.dx > 0.0)));
    assert!(dets.images[0]
        .detections
        .iter()
        .all(|d| d.class == "car" || d.class == "person"));
}
