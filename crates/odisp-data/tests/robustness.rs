//! Every file reader of odisp-data (and the detections and tracks files of odisp-core) on mutated copies of
//! valid files: bytes replaced, inserted, deleted and repeated, and tokens that broke readers
//! before (numbers out of range, NaN, entities, nested and repeated elements) spliced in. No input
//! may panic; what a reader accepts must hold its invariants. Cases per reader: `PROPTEST_CASES`
//! (256 by default; `tests/fuzz.sh` runs a million each in release). A failing case is saved under
//! `tests/robustness.proptest-regressions` and replayed first on every later run.

use odisp_core::detection::{Detection, DetectionsFile, ImageDetections};
use odisp_core::BBox;
use odisp_data::kitti::calib::{stereo_calibration, CalibFile};
use odisp_data::kitti::object::{parse_labels, projected_box};
use odisp_data::synth::style::SynthStyle;
use odisp_data::synth::{generate, SynthConfig};
use odisp_data::voc::{self, Annotation, ObjectPair};
use proptest::prelude::*;
use std::path::Path;

/// Tokens spliced into the inputs.
const TOKENS: &[&str] = &[
    "<object>",
    "</object>",
    "<annotation>",
    "</annotation>",
    "<bndbox2>",
    "</bndbox2>",
    "<delta>",
    "<dx>",
    "</dx>",
    "<name>",
    "</name>",
    "&#0;",
    "&#1;",
    "&amp;",
    "&lt;",
    "<!--",
    "-->",
    "<![CDATA[",
    "]]>",
    "<!DOCTYPE a [<!ENTITY e \"x\">]>",
    "&e;",
    "\u{0}",
    "\u{FFFE}",
    "\n",
    " ",
    "nan",
    "NaN",
    "inf",
    "-inf",
    "1e30",
    "-1e30",
    "1e400",
    "0",
    "-0",
    "-1",
    "18446744073709551615",
    "9999999999",
    "0.5",
    "\"",
    "'",
    ":",
    "=",
    "[",
    "]",
    "{",
    "}",
    ",",
    "true",
    "null",
    "#",
    "[[a]]",
];

/// Edits of a seed text: (kind, position, byte, length).
fn mutated(seed: String) -> impl Strategy<Value = String> {
    prop::collection::vec((0u8..5, any::<usize>(), any::<u8>(), 0usize..24), 0..10).prop_map(
        move |edits| {
            let mut b = seed.clone().into_bytes();
            for (kind, pos, byte, len) in edits {
                let p = pos % (b.len() + 1);
                let end = (p + len).min(b.len());
                match kind {
                    0 if p < b.len() => b[p] = byte,
                    1 => b.insert(p, byte),
                    2 => {
                        b.drain(p..end);
                    }
                    3 => {
                        let chunk = b[p..end].to_vec();
                        let q = (pos / 7) % (b.len() + 1);
                        for _ in 0..(byte % 4 + 1) {
                            b.splice(q..q, chunk.iter().copied());
                        }
                    }
                    _ => {
                        let t = TOKENS[byte as usize % TOKENS.len()].as_bytes();
                        b.splice(p..p, t.iter().copied());
                    }
                }
            }
            String::from_utf8_lossy(&b).into_owned()
        },
    )
}

fn stereo_annotation() -> Annotation {
    let mut a = Annotation::new("000001.png", 320, 160);
    a.objects.push(ObjectPair::stereo(
        "car",
        BBox::new(40.0, 50.0, 120.5, 110.0),
        BBox::new(28.0, 50.0, 108.5, 110.0),
        320,
        160,
        Default::default(),
    ));
    let mut plain = a.objects[0].clone();
    plain.name = "person".into();
    plain.left = BBox::new(200.0, 20.0, 230.0, 90.0);
    plain.right = None;
    plain.delta = None;
    a.objects.push(plain);
    a
}

fn fixture(rel: &str) -> String {
    let p = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../tests/fixtures")
        .join(rel);
    std::fs::read_to_string(p).unwrap()
}

fn detections_seed() -> String {
    let d = Detection::from_disparity("car", 0.9, BBox::new(10.0, 20.0, 50.0, 40.0), 8.0, 0.5);
    let f = DetectionsFile::new(vec![ImageDetections {
        id: "000001".into(),
        image: Some("JPEGImages/000001.png".into()),
        eye_width: 640,
        eye_height: 320,
        detections: vec![d],
    }]);
    serde_json::to_string_pretty(&f).unwrap()
}

proptest! {
    #[test]
    fn voc_reader_never_panics_and_what_it_accepts_is_consistent(
        text in mutated(voc::to_xml(&stereo_annotation()))
    ) {
        if let Ok(l) = voc::parse(&text, Path::new("m.xml")) {
            let a = &l.annotation;
            let (w, h) = (a.eye_width() as f32, a.eye_height() as f32);
            for o in &a.objects {
                prop_assert!(o.left.is_valid() && o.left.is_inside(w, h, 0.02), "{:?}", o);
                prop_assert_eq!(o.right.is_some(), o.delta.is_some());
                prop_assert!(!o.name.chars().any(char::is_control), "{:?}", o.name);
                if let Some(r) = &o.right {
                    prop_assert!(r.is_valid() && r.is_inside(w, h, 0.02), "{:?}", o);
                }
            }
            // what odisp writes it reads back: once normalised, writing is a fixed point
            let once = voc::parse(&voc::to_xml(a), Path::new("w.xml"));
            prop_assert!(once.is_ok(), "{:?}\n{}", once, voc::to_xml(a));
            let once = once.unwrap().annotation;
            let twice = voc::parse(&voc::to_xml(&once), Path::new("w2.xml")).unwrap().annotation;
            prop_assert_eq!(&once, &twice);
            prop_assert_eq!(once.objects.len(), a.objects.len());
        }
    }

    #[test]
    fn kitti_label_reader_never_panics_and_boxes_project(
        text in mutated(fixture("kitti/object/training/label_2/000000.txt"))
    ) {
        let calib = CalibFile::parse(&fixture("kitti/object/training/calib/000000.txt"), Path::new("c.txt")).unwrap();
        let p3 = calib.p34(&["P3"], Path::new("c.txt")).unwrap();
        if let Ok(labels) = parse_labels(&text, Path::new("m.txt")) {
            for l in &labels {
                if let Some(b) = projected_box(l, &p3, 1242, 375) {
                    prop_assert!(b.is_valid() && b.is_inside(1242.0, 375.0, 0.01), "{:?}", b);
                }
            }
        }
    }

    #[test]
    fn kitti_calibration_reader_never_panics(
        text in mutated(fixture("kitti/object/training/calib/000000.txt"))
    ) {
        let path = Path::new("m.txt");
        if let Ok(c) = CalibFile::parse(&text, path) {
            if let (Ok(p2), Ok(p3)) = (c.p34(&["P2"], path), c.p34(&["P3"], path)) {
                if let Ok(k) = stereo_calibration(&p2, &p3, 1242, path) {
                    prop_assert!(k.focal_px.is_finite() && k.focal_px > 0.0);
                    prop_assert!(k.baseline_m.is_finite() && k.baseline_m > 0.0);
                }
            }
        }
    }

    #[test]
    fn detections_reader_never_panics_and_accepts_only_valid_boxes(
        text in mutated(detections_seed())
    ) {
        if let Ok(f) = DetectionsFile::parse(&text, Path::new("m.json")) {
            for im in &f.images {
                prop_assert!(im.eye_width > 0 && im.eye_height > 0);
                for d in &im.detections {
                    prop_assert!(d.left.is_valid() && d.right.is_valid());
                    prop_assert!((0.0..=1.0).contains(&d.score));
                }
            }
        }
    }

    #[test]
    fn synth_style_reader_never_panics(text in mutated(SynthStyle::broad().to_toml())) {
        if let Ok(s) = SynthStyle::from_toml(&text) {
            let _ = s.validate();
        }
    }
}

/// The truth of a small synthetic sequence: a valid tracks file.
fn tracks_seed() -> String {
    use odisp_data::synth::sequence::{draw_sequence, SequenceConfig};
    let cfg = SynthConfig {
        eye_width: 96,
        eye_height: 48,
        supersample: 1,
        ..SynthConfig::default()
    };
    let seq = SequenceConfig {
        frames: 3,
        ego_speed: [4.0, 4.0],
        ..SequenceConfig::default()
    };
    let s = draw_sequence(&cfg, &seq, 2);
    (0..3)
        .map(|k| serde_json::to_string(&s.frame(&cfg, &seq, k).truth).unwrap() + "\n")
        .collect()
}

proptest! {
    #[test]
    fn tracks_reader_never_panics_and_accepts_only_ordered_valid_frames(
        text in mutated(tracks_seed())
    ) {
        if let Ok(frames) = odisp_core::tracks::parse(&text, Path::new("t.jsonl")) {
            for w in frames.windows(2) {
                prop_assert!(w[0].frame < w[1].frame && w[0].time_s <= w[1].time_s);
            }
            for f in &frames {
                prop_assert!(f.time_s.is_finite());
                for o in &f.objects {
                    prop_assert!(o.left.is_valid() && o.right.is_valid(), "{:?}", o);
                    prop_assert!((0.0..=1.0).contains(&o.score) && o.dx.is_finite() && o.dy.is_finite());
                }
            }
        }
    }
}

proptest! {
    // drawing is slow: fewer cases
    #![proptest_config(ProptestConfig::with_cases(24))]
    #[test]
    fn a_style_that_validates_draws_without_panicking(text in mutated(SynthStyle::broad().to_toml())) {
        if let Ok(style) = SynthStyle::from_toml(&text) {
            if style.validate().is_ok() {
                let cfg = SynthConfig { eye_width: 64, eye_height: 32, supersample: 1, style, ..SynthConfig::default() };
                let s = generate(&cfg, 0);
                prop_assert_eq!(s.pair.width(), 64);
            }
        }
    }
}
