//! KITTI import against fixture files in the published formats (tests/fixtures/kitti).

use odisp_core::calib::Calibration;
use odisp_core::dispmap::DispMap;
use odisp_data::dataset::{check, Dataset};
use odisp_data::kitti::{object, stereo2015};
use odisp_data::voc;
use std::path::{Path, PathBuf};

fn fixtures() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../tests/fixtures/kitti")
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        let t = to.join(e.file_name());
        if e.path().is_dir() {
            copy_dir(&e.path(), &t);
        } else {
            std::fs::copy(e.path(), t).unwrap();
        }
    }
}

fn eye(seed: u8) -> image::RgbImage {
    image::RgbImage::from_fn(1242, 375, |x, y| {
        image::Rgb([(x / 5) as u8 ^ seed, (y / 3) as u8, seed])
    })
}

#[test]
fn stereo2015_import() {
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path().join("kitti2015");
    copy_dir(&fixtures().join("stereo2015"), &root);
    let t = root.join("training");
    for d in ["image_2", "image_3", "disp_occ_0", "disp_noc_0"] {
        std::fs::create_dir_all(t.join(d)).unwrap();
    }
    eye(1).save(t.join("image_2/000000_10.png")).unwrap();
    eye(2).save(t.join("image_3/000000_10.png")).unwrap();
    eye(3).save(t.join("image_2/000000_11.png")).unwrap(); // _11 frames have no ground truth
    let mut occ = DispMap::new(1242, 375);
    occ.set(10, 20, 33.5);
    occ.save(&t.join("disp_occ_0/000000_10.png")).unwrap();
    let mut noc = DispMap::new(1242, 375);
    noc.set(10, 20, 12.0);
    noc.save(&t.join("disp_noc_0/000000_10.png")).unwrap();

    let out = tmp.path().join("out");
    let s = stereo2015::import(&root, &out, stereo2015::DispKind::Occ, false, &|_| {}).unwrap();
    assert_eq!((s.images, s.with_disparity, s.with_calibration), (1, 1, 1));
    let ds = Dataset::open(&out).unwrap();
    assert_eq!(ds.items.len(), 1);
    let sample = ds.items[0].load().unwrap();
    assert_eq!(sample.pair.left, eye(1));
    assert_eq!(sample.pair.right, eye(2));
    assert_eq!(sample.dense.as_ref().unwrap().get(10, 20), 33.5);
    let c: Calibration = sample.calibration.unwrap();
    // f = P_rect_02[0,0], B = (P_rect_02[0,3] - P_rect_03[0,3]) / f
    assert!((c.focal_px - 721.5377).abs() < 1e-9);
    assert!((c.baseline_m - (44.85728 + 339.5242) / 721.5377).abs() < 1e-9);
    assert_eq!(c.image_width, Some(1242));
    let r = check(&ds, &|| {});
    assert!(r.problems.is_empty(), "{:?}", r.problems);

    // --noc picks the other maps; an existing output is refused
    assert!(stereo2015::import(&root, &out, stereo2015::DispKind::Noc, false, &|_| {}).is_err());
    stereo2015::import(&root, &out, stereo2015::DispKind::Noc, true, &|_| {}).unwrap();
    assert_eq!(
        DispMap::load(&out.join("Disparity/000000.png"))
            .unwrap()
            .get(10, 20),
        12.0
    );
}

#[derive(serde::Deserialize)]
struct Expected {
    focal_px: f64,
    baseline_m: f64,
    objects: Vec<ExpectedObject>,
}
#[derive(serde::Deserialize)]
struct ExpectedObject {
    class: String,
    right: [f32; 4],
}

/// A KITTI object tree under `dir/object` whose images `ids` all have the fixture's labels and
/// calibration, with two synthetic eyes each.
fn object_tree(dir: &Path, ids: &[&str]) -> PathBuf {
    let root = dir.join("object");
    copy_dir(&fixtures().join("object"), &root);
    let t = root.join("training");
    std::fs::create_dir_all(t.join("image_2")).unwrap();
    std::fs::create_dir_all(t.join("image_3")).unwrap();
    for id in ids {
        eye(1).save(t.join(format!("image_2/{id}.png"))).unwrap();
        eye(2).save(t.join(format!("image_3/{id}.png"))).unwrap();
        for (sub, from) in [
            ("calib", "calib/000000.txt"),
            ("label_2", "label_2/000000.txt"),
        ] {
            let to = t.join(format!("{sub}/{id}.txt"));
            if !to.exists() {
                std::fs::copy(t.join(from), to).unwrap();
            }
        }
    }
    root
}

#[test]
fn object_import_projects_right_boxes_with_p3() {
    let tmp = tempfile::tempdir().unwrap();
    let root = object_tree(tmp.path(), &["000000"]);
    let out = tmp.path().join("out");
    let s = object::import(&root, &out, false, &|_| {}).unwrap();
    assert_eq!((s.images, s.objects, s.skipped_objects), (1, 3, 0));

    let exp: Expected = serde_json::from_str(
        &std::fs::read_to_string(fixtures().join("expected_right_boxes.json")).unwrap(),
    )
    .unwrap();
    let a = voc::read(&out.join("Annotations/000000.xml"))
        .unwrap()
        .annotation;
    assert_eq!((a.width, a.height), (1242, 750));
    assert_eq!(a.objects.len(), exp.objects.len()); // DontCare skipped
    for (o, e) in a.objects.iter().zip(&exp.objects) {
        assert_eq!(o.name, e.class.to_lowercase());
        let r = o.right.unwrap();
        for (got, want) in [r.x0, r.y0, r.x1, r.y1].iter().zip(e.right) {
            // the XML keeps two decimals
            assert!((got - want).abs() < 0.006, "{}: {got} vs {want}", o.name);
        }
    }
    // label 0: 2-D box as given; truncated/occluded mapping on label 2
    assert_eq!(
        a.objects[0].left,
        odisp_core::BBox::new(712.4, 143.0, 810.73, 307.92)
    );
    assert!(!a.objects[0].truncated && !a.objects[0].difficult);
    assert!(a.objects[2].truncated && a.objects[2].difficult);
    // label 2 touches the left edge: dx from the right sides
    let (dx, _) = a.objects[2].delta.unwrap();
    assert!((dx - (402.31 - 325.98)).abs() < 0.02, "{dx}");

    let c = Calibration::load_json(&out.join("Calibration/000000.json")).unwrap();
    assert!((c.focal_px - exp.focal_px).abs() < 1e-9);
    assert!((c.baseline_m - exp.baseline_m).abs() < 1e-9);
    let r = check(&Dataset::open(&out).unwrap(), &|| {});
    assert!(r.problems.is_empty(), "{:?}", r.problems);
}

#[test]
fn bad_label_line_names_file_and_line() {
    let e = object::parse_labels("Car 0 0 0 1 2 3\n", Path::new("label_2/000007.txt"))
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("000007.txt") && e.contains("line 1") && e.contains("15"),
        "{e}"
    );
    let e = object::parse_labels(
        "Car 0.00 0 1.85 x 181 423 203 1.67 1.87 3.69 -16.53 2.39 58.49 1.57",
        Path::new("l.txt"),
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("field 5") && e.contains("`x`"), "{e}");
}

#[test]
fn missing_root_is_a_clear_error() {
    let tmp = tempfile::tempdir().unwrap();
    let e = object::import(
        &tmp.path().join("nope"),
        &tmp.path().join("o"),
        false,
        &|_| {},
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("image_2") && e.contains("not found"), "{e}");
}

#[test]
fn a_failed_import_leaves_no_half_dataset_and_a_forced_one_leaves_the_old_dataset_as_it_was() {
    let tmp = tempfile::tempdir().unwrap();
    let root = object_tree(tmp.path(), &["000000", "000001", "000002"]);
    let t = root.join("training");
    // the last image's label file is broken: the import fails after writing the others
    std::fs::write(t.join("label_2/000002.txt"), "Car 0 0 0 1 2 3\n").unwrap();
    let out = tmp.path().join("out");
    let e = object::import(&root, &out, false, &|_| {})
        .unwrap_err()
        .to_string();
    assert!(e.contains("000002.txt") && e.contains("line 1"), "{e}");
    assert!(!out.exists(), "a failed import left {}", out.display());
    let mut left: Vec<String> = std::fs::read_dir(tmp.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    left.sort();
    assert_eq!(left, ["object"], "a staging folder was left behind");

    // a good import, then a failing forced re-import: the good dataset stays whole
    std::fs::copy(t.join("label_2/000000.txt"), t.join("label_2/000002.txt")).unwrap();
    let s = object::import(&root, &out, false, &|_| {}).unwrap();
    assert_eq!(s.images, 3);
    let before = std::fs::read(out.join("Annotations/000002.xml")).unwrap();
    std::fs::write(t.join("label_2/000002.txt"), "Car 0 0 0 1 2 3\n").unwrap();
    assert!(object::import(&root, &out, true, &|_| {}).is_err());
    assert_eq!(
        std::fs::read(out.join("Annotations/000002.xml")).unwrap(),
        before
    );
    let r = check(&Dataset::open(&out).unwrap(), &|| {});
    assert!(r.problems.is_empty(), "{:?}", r.problems);
    assert_eq!(r.images, 3);
}

#[test]
fn a_projection_line_holding_text_is_named_with_its_line_not_reported_missing() {
    let tmp = tempfile::tempdir().unwrap();
    let p = tmp.path().join("calib.txt");
    std::fs::write(
        &p,
        "P2: 1 0 0 0 0 1 0 0 0 0 1 0\nP3: 1 0 0 x 0 1 0 0 0 0 1 0\nP4: 1 0 0 nan 0 1 0 0 0 0 1 0\n",
    )
    .unwrap();
    let c = odisp_data::kitti::calib::CalibFile::load(&p).unwrap();
    let e = c.p34(&["P3"], &p).unwrap_err().to_string();
    assert!(
        e.contains("line 2") && e.contains("`P3` holds `x`") && !e.contains("no `P3`"),
        "{e}"
    );
    let e = c.p34(&["P4"], &p).unwrap_err().to_string();
    assert!(e.contains("NaN") && e.contains("finite"), "{e}");
    let e = c.p34(&["P5"], &p).unwrap_err().to_string();
    assert!(e.contains("no `P5` line"), "{e}");
}
