//! The pipeline can learn: trained on two synthetic pairs without augmentation, the network
//! finds their objects again and measures their disparity to well under a pixel. If matching,
//! encoding, the loss, the optimiser or decoding were wrong, this would not converge.

use burn::tensor::Device;
use odisp_data::dataset::Dataset;
use odisp_data::synth::{write_dataset, SynthConfig};
use odisp_net::config::TrainConfig;
use odisp_net::modelfile;
use odisp_net::train::{load_val, train, validate, Silent, TrainRun};
use odisp_net::Detector;

#[test]
fn two_pairs_are_learned_to_sub_pixel_disparity() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("data");
    let synth = SynthConfig {
        count: 2,
        seed: 11,
        ..SynthConfig::default()
    };
    write_dataset(&synth, &data, false, &|| {}).unwrap();
    let mut cfg = TrainConfig {
        batch: 2,
        epochs: 160,
        lr: 3e-3,
        warmup_steps: 10,
        min_lr: 1e-4,
        train_split: "all".into(),
        val_split: "all".into(),
        val_images: 2,
        checkpoint_steps: 1000,
        checkpoint_every: 1000,
        // the recipe this test was written for, not the from-scratch defaults
        grad_clip: 0.0,
        dx_weight: 1.0,
        val_every_steps: 0,
        background_prior: 0.0,
        classes: vec![
            "car".into(),
            "cyclist".into(),
            "pedestrian".into(),
            "truck".into(),
        ],
        ..TrainConfig::default()
    };
    cfg.augment.flip = 0.0;
    cfg.augment.crop = 0.0;
    cfg.augment.expand = 0.0;
    cfg.augment.vertical_offset = 0;
    cfg.augment.disparity_shift = 0;
    cfg.augment.disparity_shift_probability = 0.0;
    cfg.augment.photometric = false;
    let out = tmp.path().join("run");
    let run = TrainRun {
        data_dir: data.clone(),
        extra_data: Vec::new(),
        out: out.clone(),
        cfg,
        resume: false,
        command: "overfit test".into(),
        max_steps: None,
        init: None,
        device: burn::tensor::Device::flex(),
    };
    train(&run, &Silent).unwrap();
    let losses: Vec<f64> = std::fs::read_to_string(out.join("steps.jsonl"))
        .unwrap()
        .lines()
        .map(|l| {
            serde_json::from_str::<serde_json::Value>(l).unwrap()["loss"]
                .as_f64()
                .unwrap()
        })
        .collect();
    let (first, last) = (losses[0], *losses.last().unwrap());
    assert!(last < 0.1 * first && last < 0.5, "loss {first} -> {last}");

    let m = modelfile::load(&out.join("last.odisp"), &Device::flex()).unwrap();
    let mut det = Detector::new(m, Device::flex());
    det.decode.score_threshold = 0.3;
    // The network's own dx is under test, not the box-matching refinement (which, from exact
    // estimates, moves some partly covered objects to their occluder's disparity: 1.12 px mean
    // here against the network's 0.03 px when this was written).
    det.refine = None;
    let ds = Dataset::open(&data).unwrap();
    let val = load_val(&ds, "all", 0).unwrap();
    let r = validate(&det, &val, 0.3);
    eprintln!(
        "overfit: loss {first:.2} -> {last:.3}, precision {:.3}, recall {:.3}, mean |dx err| {:?} px",
        r.precision, r.recall, r.mean_abs_dx
    );
    // Capacity, not calibration, is under test: nearly every object found with its disparity,
    // and the confident detections are the objects. At 0.3 precision is lower (0.64, 0.78 and
    // 0.47 in three runs): priors the matcher ignores get no background signal from two images,
    // and some of them fire at 0.3-0.8 on shifted boxes; the objects themselves score about 1.
    let confident = validate(&det, &val, 0.9);
    eprintln!(
        "at score 0.9: precision {:.3}, recall {:.3}",
        confident.precision, confident.recall
    );
    assert!(
        r.recall >= 0.75 && confident.precision >= 0.8 && confident.recall >= 0.6,
        "recall {} at 0.3; precision {} recall {} at 0.9",
        r.recall,
        confident.precision,
        confident.recall
    );
    let dx = r.mean_abs_dx.unwrap();
    assert!(dx < 0.5, "mean |dx err| {dx} px");

    // best.odisp carries the operating point its validation chose (here the training images)
    let (meta, _) = modelfile::read_meta(&out.join("best.odisp")).unwrap();
    let op = meta
        .operating_point
        .clone()
        .expect("best.odisp has an operating point");
    assert!(
        odisp_core::operating_point::GRID.contains(&op.score_threshold),
        "{op:?}"
    );
    assert!(op.recall >= 0.75 && op.images == 2, "{op:?}");
    assert_eq!(meta.score_threshold(), op.score_threshold);
}
