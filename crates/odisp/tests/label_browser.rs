//! `odisp label` end to end in a real headless browser: Debian's chromium driven by npm
//! `playwright-core` (tests/e2e/label.mjs). On a synthetic pair the script draws a box around a
//! known object with the mouse, checks the proposed right box against the true disparity (2 px),
//! nudges it with the keys, picks the class by number key, saves with Ctrl+S, marks it verified with
//! Space and moves on with d (autosave). This test then reads the XML with the Rust reader.
//!
//! Needs `node`, `tests/e2e/node_modules` (`npm ci --prefix tests/e2e`) and `/usr/bin/chromium`
//! (`apt-get install chromium`); `.ci/run` installs them. Without them the test fails and says so;
//! `ODISP_SKIP_BROWSER_TEST=1` skips it explicitly.

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

use odisp_core::stereo::save_rgb;
use odisp_data::synth::{generate, SynthConfig};
use odisp_data::voc;

fn workspace() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

struct Server(std::process::Child);
impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

#[test]
fn label_a_pair_in_headless_chromium() {
    if std::env::var_os("ODISP_SKIP_BROWSER_TEST").is_some() {
        eprintln!("ODISP_SKIP_BROWSER_TEST is set: browser test skipped");
        return;
    }
    let root = workspace();
    let chromium = std::env::var("CHROMIUM").unwrap_or_else(|_| "/usr/bin/chromium".into());
    let missing: Vec<&str> = [
        (
            Command::new("node").arg("--version").output().is_err(),
            "node (Node.js 18 or newer)",
        ),
        (
            !root.join("tests/e2e/node_modules/playwright-core").is_dir(),
            "tests/e2e/node_modules (run `npm ci --prefix tests/e2e`)",
        ),
        (
            !Path::new(&chromium).exists(),
            "chromium (`apt-get install chromium`, or set CHROMIUM)",
        ),
    ]
    .into_iter()
    .filter_map(|(m, what)| m.then_some(what))
    .collect();
    assert!(
        missing.is_empty(),
        "the browser test needs {}; `bash .ci/run` installs them (or set ODISP_SKIP_BROWSER_TEST=1 to skip)",
        missing.join(", ")
    );

    // a flat folder of three unlabelled synthetic pairs (640x320 eyes)
    let dir = tempfile::tempdir().unwrap();
    let cfg = SynthConfig {
        seed: 31337,
        eye_width: 640,
        eye_height: 320,
        ..SynthConfig::default()
    };
    let samples: Vec<_> = (0..3).map(|i| generate(&cfg, i)).collect();
    for s in &samples {
        save_rgb(&s.pair.stacked(), &dir.path().join(format!("{}.png", s.id))).unwrap();
    }
    // the object to label: the largest fully visible, untruncated one with a clear disparity
    let (o, _) = samples[0]
        .annotation
        .objects
        .iter()
        .zip(&samples[0].objects)
        .filter(|(a, so)| {
            !a.truncated && so.visible_fraction > 0.9 && a.delta.is_some_and(|d| d.0 > 3.0)
        })
        .max_by(|a, b| a.0.left.area().total_cmp(&b.0.left.area()))
        .expect("a visible object in the first image");
    let classes = ["car", "cyclist", "pedestrian", "truck"];
    let class_key = classes.iter().position(|c| *c == o.name).unwrap() + 1;

    let mut child = Command::new(env!("CARGO_BIN_EXE_odisp"))
        .args([
            "label",
            dir.path().to_str().unwrap(),
            "--port",
            "0",
            "--classes",
        ])
        .arg(classes.join(","))
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .unwrap();
    let stdout = child.stdout.take().unwrap();
    let server = Server(child);
    let mut url = None;
    for line in BufReader::new(stdout).lines() {
        let line = line.unwrap();
        println!("server: {line}");
        if let Some(rest) = line.strip_prefix("open ") {
            url = rest.split_whitespace().next().map(str::to_string);
            break;
        }
    }
    let url = url.expect("the server printed its URL");

    let shot = root.join("target/label-e2e.png");
    let task = dir.path().join("task.json");
    std::fs::write(
        &task,
        serde_json::json!({
            "left": o.left,
            "dx": o.delta.unwrap().0,
            "class_key": class_key.to_string(),
            "screenshot": shot,
        })
        .to_string(),
    )
    .unwrap();
    let out = Command::new("node")
        .arg(root.join("tests/e2e/label.mjs"))
        .arg(&url)
        .arg(&task)
        .env("CHROMIUM", &chromium)
        .current_dir(root.join("tests/e2e"))
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        out.status.success(),
        "browser script failed:\n{stdout}\n{stderr}"
    );
    println!("page: {stdout}");
    let result: serde_json::Value =
        serde_json::from_str(stdout.trim().lines().last().unwrap()).unwrap();
    drop(server);

    // what the page saved, read back by the Rust reader
    let xml = dir.path().join(format!("{}.xml", samples[0].id));
    let a = voc::read(&xml).unwrap().annotation;
    assert!(
        a.verified,
        "Space + d (autosave) should have saved the image verified"
    );
    assert_eq!(a.objects.len(), 1);
    let saved = &a.objects[0];
    assert_eq!(saved.name, o.name);
    let drawn: [f32; 4] = serde_json::from_value(result["left"].clone()).unwrap();
    let l = saved.left;
    for (got, want) in [l.x0, l.y0, l.x1, l.y1].iter().zip(drawn) {
        assert!(
            (got - want).abs() < 0.011,
            "left box {l:?} vs drawn {drawn:?}"
        );
    }
    // the drawn box is the true box to within a screen pixel
    assert!(l.iou(&o.left) > 0.9, "drawn {l:?} vs true {:?}", o.left);
    let (dx, _) = saved.delta.unwrap();
    let proposed = result["proposed_dx"].as_f64().unwrap() as f32;
    assert!(
        (dx - (proposed + 1.0)).abs() < 0.02,
        "saved dx {dx}, proposed {proposed} + 1 nudge"
    );
    assert!(
        (proposed - o.delta.unwrap().0).abs() <= 2.0,
        "proposal {proposed} vs true {}",
        o.delta.unwrap().0
    );
    println!(
        "true dx {:.2}, proposed {proposed:.2}, saved {dx:.2} after a 1-px nudge; screenshot {}",
        o.delta.unwrap().0,
        shot.display()
    );
}
