//! Dataset layouts, `check`, and its reports on bad files.

use odisp_core::dispmap::DispMap;
use odisp_data::dataset::{check, Dataset, Layout};
use odisp_data::synth::{write_dataset, SynthConfig};
use std::path::Path;

fn small(count: usize) -> SynthConfig {
    SynthConfig {
        count,
        seed: 2,
        eye_width: 160,
        eye_height: 80,
        supersample: 1,
        val_fraction: 0.2,
        test_fraction: 0.2,
        ..SynthConfig::default()
    }
}

fn make(dir: &Path, count: usize) {
    write_dataset(&small(count), dir, false, &|| {}).unwrap();
}

#[test]
fn synthetic_dataset_checks_clean() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path().join("s");
    make(&d, 10);
    let ds = Dataset::open(&d).unwrap();
    assert_eq!(ds.layout, Layout::Voc);
    assert_eq!(ds.items.len(), 10);
    assert_eq!(ds.split("train").unwrap().len(), 6);
    assert_eq!(ds.split("test").unwrap().len(), 2);
    assert_eq!(ds.split("all").unwrap().len(), 10);
    assert!(ds
        .split("nope")
        .unwrap_err()
        .to_string()
        .contains("available"));
    let r = check(&ds, &|| {});
    assert!(r.problems.is_empty(), "{:?}", r.problems);
    assert_eq!((r.images, r.annotated, r.dense_maps), (10, 10, 10));
    assert!(r.objects > 20);
    assert_eq!(r.per_class.values().sum::<usize>(), r.objects);
    assert_eq!(r.eye_sizes.get("160x80"), Some(&10));
    // the sample loads with matching sizes
    let s = ds.items[0].load().unwrap();
    assert_eq!(s.dense.unwrap().width, 160);
    // an existing non-empty folder is not overwritten without asking
    let e = write_dataset(&small(2), &d, false, &|| {})
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("--force"), "{e}");
}

fn problems_after(edit: impl FnOnce(&Path)) -> Vec<String> {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path().join("s");
    make(&d, 3);
    edit(&d);
    check(&Dataset::open(&d).unwrap(), &|| {}).problems
}

#[test]
fn truncated_png_is_reported_with_its_file() {
    let p = problems_after(|d| {
        let f = d.join("JPEGImages/000001.png");
        let bytes = std::fs::read(&f).unwrap();
        std::fs::write(&f, &bytes[..bytes.len() / 3]).unwrap();
    });
    assert_eq!(p.len(), 1, "{p:?}");
    assert!(
        p[0].contains("000001.png") && p[0].contains("decode"),
        "{}",
        p[0]
    );
}

#[test]
fn xml_with_missing_xmax_is_reported() {
    let p = problems_after(|d| {
        let f = d.join("Annotations/000002.xml");
        let t = std::fs::read_to_string(&f).unwrap();
        let start = t.find("<xmax>").unwrap();
        let end = t[start..].find("\n").unwrap() + start;
        std::fs::write(&f, format!("{}{}", &t[..start], &t[end..])).unwrap();
    });
    assert_eq!(p.len(), 1, "{p:?}");
    assert!(
        p[0].contains("000002.xml") && p[0].contains("object 0") && p[0].contains("<xmax>"),
        "{}",
        p[0]
    );
}

#[test]
fn bndbox2_in_top_half_is_reported() {
    let p = problems_after(|d| {
        let f = d.join("Annotations/000000.xml");
        let t = std::fs::read_to_string(&f).unwrap();
        let i = t.find("<bndbox2>").unwrap();
        let j = i + t[i..].find("<ymin>").unwrap() + 6;
        let k = j + t[j..].find("</ymin>").unwrap();
        std::fs::write(&f, format!("{}3{}", &t[..j], &t[k..])).unwrap();
    });
    assert_eq!(p.len(), 1, "{p:?}");
    assert!(
        p[0].contains("000000.xml") && p[0].contains("bottom half"),
        "{}",
        p[0]
    );
}

#[test]
fn odd_height_image_and_size_mismatches_are_reported() {
    let p = problems_after(|d| {
        image::RgbImage::new(160, 161)
            .save(d.join("JPEGImages/000001.png"))
            .unwrap();
        DispMap::new(10, 10)
            .save(&d.join("Disparity/000002.png"))
            .unwrap();
    });
    assert!(
        p.iter()
            .any(|m| m.contains("000001.png") && m.contains("odd")),
        "{p:?}"
    );
    assert!(
        p.iter()
            .any(|m| m.contains("Disparity/000002.png") && m.contains("10x10")),
        "{p:?}"
    );
}

#[test]
fn split_problems_are_reported() {
    let p = problems_after(|d| {
        std::fs::write(d.join("ImageSets/Main/test.txt"), "000000\nghost\n").unwrap();
    });
    assert!(p.iter().any(|m| m.contains("ghost")), "{p:?}");
    assert!(
        p.iter()
            .any(|m| m.contains("000000") && m.contains("also in split")),
        "{p:?}"
    );
}

#[test]
fn flat_labelimg_folder() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path().join("s");
    make(&d, 2);
    let flat = tmp.path().join("flat");
    std::fs::create_dir(&flat).unwrap();
    for id in ["000000", "000001"] {
        std::fs::copy(
            d.join(format!("JPEGImages/{id}.png")),
            flat.join(format!("{id}.png")),
        )
        .unwrap();
        std::fs::copy(
            d.join(format!("Annotations/{id}.xml")),
            flat.join(format!("{id}.xml")),
        )
        .unwrap();
    }
    image::RgbImage::new(16, 16)
        .save(flat.join("unlabelled.png"))
        .unwrap();
    let ds = Dataset::open(&flat).unwrap();
    assert_eq!(ds.layout, Layout::Flat);
    assert_eq!(ds.items.len(), 3);
    assert!(ds.items[2].annotation.is_none());
    let r = check(&ds, &|| {});
    assert!(r.problems.is_empty(), "{:?}", r.problems);
    assert_eq!(r.annotated, 2);
    let empty = tmp.path().join("empty");
    std::fs::create_dir(&empty).unwrap();
    assert!(Dataset::open(&empty)
        .unwrap_err()
        .to_string()
        .contains("no images"));
}

#[test]
fn a_voc_folder_whose_split_files_are_missing_is_a_problem_and_one_without_imagesets_a_warning() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path().join("s");
    make(&d, 3);
    for s in ["train", "val", "test"] {
        std::fs::remove_file(d.join(format!("ImageSets/Main/{s}.txt"))).unwrap();
    }
    let r = check(&Dataset::open(&d).unwrap(), &|| {});
    assert!(
        r.problems
            .iter()
            .any(|m| m.contains("ImageSets/Main") && m.contains("no split files")),
        "{:?}",
        r.problems
    );
    std::fs::remove_dir_all(d.join("ImageSets")).unwrap();
    let r = check(&Dataset::open(&d).unwrap(), &|| {});
    assert!(r.problems.is_empty(), "{:?}", r.problems);
    assert!(
        r.warnings.iter().any(|m| m.contains("--split all")),
        "{:?}",
        r.warnings
    );
}

#[test]
fn images_without_annotations_beside_annotated_ones_are_a_warning() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path().join("s");
    make(&d, 3);
    std::fs::remove_file(d.join("Annotations/000001.xml")).unwrap();
    let r = check(&Dataset::open(&d).unwrap(), &|| {});
    assert!(
        r.warnings
            .iter()
            .any(|m| m.contains("1 of 3 images have no annotation") && m.contains("000001")),
        "{:?}",
        r.warnings
    );
}

/// The folders in `dir` (names), sorted.
fn entries(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    v.sort();
    v
}

#[test]
fn a_dataset_appears_only_when_complete_and_a_forced_rewrite_keeps_other_files() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path().join("s");
    // a failing write (an uncommitted writer dropped) leaves nothing, not even its staging folder
    {
        let w = odisp_data::dataset::DatasetWriter::create(&d, false).unwrap();
        w.write_split("train", &["x".into()]).unwrap();
        assert!(!d.exists(), "files are staged, not written in place");
    }
    assert!(!d.exists());
    assert!(entries(tmp.path()).is_empty(), "{:?}", entries(tmp.path()));
    // a finished write moves everything into place
    make(&d, 2);
    assert_eq!(entries(tmp.path()), ["s"]);
    assert!(d.join("ImageSets/Main/train.txt").is_file());
    // --force over an existing dataset: same-named files replaced, the user's own kept
    std::fs::write(d.join("notes.txt"), "mine").unwrap();
    std::fs::write(d.join("Annotations/000000.xml"), "stale").unwrap();
    write_dataset(&small(2), &d, true, &|| {}).unwrap();
    assert_eq!(
        std::fs::read_to_string(d.join("notes.txt")).unwrap(),
        "mine"
    );
    assert!(std::fs::read_to_string(d.join("Annotations/000000.xml"))
        .unwrap()
        .contains("<annotation>"));
    assert_eq!(entries(tmp.path()), ["s"]);
    let r = check(&Dataset::open(&d).unwrap(), &|| {});
    assert!(r.problems.is_empty(), "{:?}", r.problems);
}
