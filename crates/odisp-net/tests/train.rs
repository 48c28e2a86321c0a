//! Training end to end on a tiny synthetic set: a run killed and resumed ends with the same weights
//! as one that ran straight through; a diverging run stops with the step named; the checkpoints
//! load as detectors.

use burn::tensor::{Device, Tensor, TensorData};
use odisp_data::synth::{write_dataset, SynthConfig};
use odisp_net::config::TrainConfig;
use odisp_net::modelfile;
use odisp_net::train::{train, RunState, Silent, TrainRun};
use std::path::{Path, PathBuf};

/// The tests of this file one at a time: fresh weights (in `train` and in every model load) come
/// from the CPU device's random generator, which `train` seeds and all tests of a process share.
fn one_at_a_time() -> std::sync::MutexGuard<'static, ()> {
    static LOCK: std::sync::Mutex<()> = std::sync::Mutex::new(());
    LOCK.lock().unwrap_or_else(|e| e.into_inner())
}

fn dataset(dir: &Path) -> PathBuf {
    let root = dir.join("data");
    let cfg = SynthConfig {
        count: 4,
        seed: 21,
        ..SynthConfig::default()
    };
    write_dataset(&cfg, &root, false, &|| {}).unwrap();
    root
}

fn config() -> TrainConfig {
    let mut c = TrainConfig {
        batch: 2,
        epochs: 2,
        train_split: "all".into(),
        val_split: "all".into(),
        val_images: 2,
        warmup_steps: 2,
        checkpoint_steps: 1,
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
    c.augment.photometric = true;
    c.augment.disparity_shift = 0;
    c.augment.disparity_shift_probability = 0.0;
    c
}

fn run(
    data: &Path,
    out: &Path,
    cfg: &TrainConfig,
    resume: bool,
    max: Option<usize>,
) -> odisp_net::error::Result<RunState> {
    run_from(data, out, cfg, resume, max, None)
}

fn run_from(
    data: &Path,
    out: &Path,
    cfg: &TrainConfig,
    resume: bool,
    max: Option<usize>,
    init: Option<&Path>,
) -> odisp_net::error::Result<RunState> {
    train(
        &TrainRun {
            data_dir: data.to_path_buf(),
            extra_data: Vec::new(),
            out: out.to_path_buf(),
            cfg: cfg.clone(),
            resume,
            command: "test".into(),
            max_steps: max,
            init: init.map(Path::to_path_buf),
            device: burn::tensor::Device::flex(),
        },
        &Silent,
    )
}

fn distance(a: &[f32], b: &[f32]) -> f32 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0f32, f32::max)
}

#[test]
fn a_new_run_can_start_from_a_models_weights() {
    let _turn = one_at_a_time();
    let tmp = tempfile::tempdir().unwrap();
    let data = dataset(tmp.path());
    let cfg = config();
    let first = tmp.path().join("first");
    run(&data, &first, &cfg, false, Some(2)).unwrap();
    let start = first.join("last.odisp");
    // a second run from those weights with a negligible learning rate keeps them, while a fresh
    // run is elsewhere entirely
    let mut still = cfg.clone();
    still.lr = 1e-12;
    still.min_lr = 1e-12;
    still.weight_decay = 0.0;
    let second = tmp.path().join("second");
    let s = run_from(&data, &second, &still, false, Some(1), Some(&start)).unwrap();
    assert_eq!(s.step, 1, "the schedule starts anew");
    assert_eq!(s.init.as_deref(), Some(start.to_str().unwrap()));
    // (another seed: with the first run's, fresh weights would be the first run's own start)
    let fresh = tmp.path().join("fresh");
    let other_seed = TrainConfig {
        seed: still.seed + 1,
        ..still.clone()
    };
    run(&data, &fresh, &other_seed, false, Some(1)).unwrap();
    let a = weights(&start);
    let near = distance(&weights(&second.join("last.odisp")), &a);
    let far = distance(&weights(&fresh.join("last.odisp")), &a);
    assert!(near < 1e-6 * far, "from the weights {near}, fresh {far}");
    let header = modelfile::read_meta(&second.join("last.odisp")).unwrap().0;
    assert_eq!(header.training["init"], start.to_str().unwrap());
    // not with --resume
    let e = run_from(&data, &second, &still, true, None, Some(&start))
        .unwrap_err()
        .to_string();
    assert!(e.contains("--init") && e.contains("--resume"), "{e}");
    // another class list: the classes it knows keep their weights, the mapping is recorded
    let mut other = still.clone();
    other.classes = vec!["car".into(), "bus".into()];
    let mapped = tmp.path().join("mapped");
    let s = run_from(&data, &mapped, &other, false, Some(1), Some(&start)).unwrap();
    let map = s.class_map.expect("a mapping");
    assert_eq!(map["new"], serde_json::json!(["bus"]));
    assert_eq!(
        map["dropped"],
        serde_json::json!(["cyclist", "pedestrian", "truck"])
    );
    let header = modelfile::read_meta(&mapped.join("last.odisp")).unwrap().0;
    assert_eq!(header.classes, vec!["car", "bus"]);
    assert_eq!(header.training["class_map"]["new"][0], "bus");
    // another dx encoding starts from these weights with the dx outputs rescaled to it
    let mut recoded = cfg.clone();
    recoded.dx_unit = 1.0;
    let pixels = tmp.path().join("pixels");
    run_from(&data, &pixels, &recoded, false, Some(1), Some(&start)).unwrap();
    let header = modelfile::read_meta(&pixels.join("last.odisp")).unwrap().0;
    assert_eq!(header.variances.dx_unit, 1.0);
    // od320 weights start an od640f8 run (the same layers, a seventh map), not an od640 one
    let large = TrainConfig {
        preset: "od640f8".into(),
        ..still.clone()
    };
    let f8 = tmp.path().join("f8");
    run_from(&data, &f8, &large, false, Some(1), Some(&start)).unwrap();
    let header = modelfile::read_meta(&f8.join("last.odisp")).unwrap().0;
    assert_eq!(header.preset.name, "od640f8");
    assert_eq!(header.priors.maps.len(), 7);
    let paper = TrainConfig {
        preset: "od640".into(),
        ..still.clone()
    };
    let e = run_from(
        &data,
        &tmp.path().join("paper"),
        &paper,
        false,
        Some(1),
        Some(&start),
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("layers differ") && e.contains("od640f8"), "{e}");
}

/// Bad data is refused in one line before anything is written: no annotated objects, an empty
/// training split, a class list none of whose classes has an object.
#[test]
fn bad_data_is_refused_before_training() {
    let _turn = one_at_a_time();
    let tmp = tempfile::tempdir().unwrap();
    let data = dataset(tmp.path());
    let cfg = config();
    let out = tmp.path().join("run");
    let mut unknown = cfg.clone();
    unknown.classes = vec!["bus".into(), "tram".into()];
    let e = run(&data, &out, &unknown, false, Some(1))
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("none of the classes") && e.contains("car"),
        "{e}"
    );
    let mut empty = cfg.clone();
    empty.train_split = "test".into();
    std::fs::create_dir_all(data.join("ImageSets/Main")).unwrap();
    std::fs::write(data.join("ImageSets/Main/test.txt"), "").unwrap();
    let e = run(&data, &out, &empty, false, Some(1))
        .unwrap_err()
        .to_string();
    assert!(e.contains("has no images"), "{e}");
    // a folder of pairs with no annotation
    let bare = tmp.path().join("bare");
    std::fs::create_dir_all(&bare).unwrap();
    for entry in std::fs::read_dir(data.join("JPEGImages")).unwrap() {
        let p = entry.unwrap().path();
        std::fs::copy(&p, bare.join(p.file_name().unwrap())).unwrap();
    }
    let mut flat = cfg.clone();
    flat.classes.clear();
    let e = run(&bare, &out, &flat, false, Some(1))
        .unwrap_err()
        .to_string();
    assert!(e.contains("no annotated object"), "{e}");
    assert!(!out.exists(), "nothing written for refused data");
}

/// `extra_data` folders' training images join the run's (validation stays the main folder's);
/// an extra folder without training images is refused before training.
#[test]
fn extra_data_joins_the_training_images() {
    let _turn = one_at_a_time();
    let tmp = tempfile::tempdir().unwrap();
    let data = dataset(tmp.path());
    let extra = tmp.path().join("extra");
    let xcfg = SynthConfig {
        count: 6,
        seed: 22,
        val_fraction: 0.0,
        test_fraction: 0.0,
        ..SynthConfig::default()
    };
    write_dataset(&xcfg, &extra, false, &|| {}).unwrap();
    let mut cfg = config();
    cfg.epochs = 1;
    let go_on = |extra_data: Vec<PathBuf>, out: &str, resume: bool, max_steps: Option<usize>| {
        train(
            &TrainRun {
                data_dir: data.clone(),
                extra_data,
                out: tmp.path().join(out),
                cfg: cfg.clone(),
                resume,
                command: "test".into(),
                max_steps,
                init: None,
                device: burn::tensor::Device::flex(),
            },
            &Silent,
        )
    };
    let go = |extra_data: Vec<PathBuf>, out: &str| go_on(extra_data, out, false, None);
    // 4 images alone: 2 steps of batch 2; with the 6 extra ones: 5
    assert_eq!(go(Vec::new(), "alone").unwrap().steps_per_epoch, 2);
    let both = go(vec![extra.clone()], "both").unwrap();
    assert_eq!(both.steps_per_epoch, 5);
    // the model records where its training images came from
    let (meta, _) = modelfile::read_meta(&tmp.path().join("both/last.odisp")).unwrap();
    assert_eq!(
        meta.training["extra_data"][0].as_str(),
        Some(extra.display().to_string().as_str())
    );
    // a resumed run names the same folders
    go_on(vec![extra.clone()], "stopped", false, Some(2)).unwrap();
    let e = go_on(Vec::new(), "stopped", true, None)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("--extra-data") && e.contains("same folders"),
        "{e}"
    );
    // every image moved to validation: no training images left in the extra folder
    std::fs::write(extra.join("ImageSets/Main/train.txt"), "").unwrap();
    std::fs::write(extra.join("ImageSets/Main/val.txt"), "000000\n000001\n").unwrap();
    let e = go(vec![extra.clone()], "empty").unwrap_err().to_string();
    assert!(e.contains("--extra-data") && e.contains("no images"), "{e}");
}

/// Every convolution weight of a model file, in module order.
fn weights(model: &Path) -> Vec<f32> {
    let m = modelfile::load(model, &Device::flex()).unwrap();
    let n = &m.net;
    let mut convs = vec![&n.conv1.conv];
    for f in n.fires_s4.iter().chain(&n.fires_s8).chain(&n.fires_s16) {
        convs.extend([&f.squeeze.conv, &f.expand1.conv, &f.expand3.conv]);
    }
    for e in &n.extras {
        convs.extend([&e.reduce.conv, &e.depthwise.conv, &e.pointwise.conv]);
    }
    for h in &n.heads {
        convs.extend([&h.conf_dw.conv, &h.conf, &h.loc_dw.conv, &h.loc]);
    }
    convs
        .into_iter()
        .flat_map(|c| c.weight.val().into_data().try_to_vec::<f32>().unwrap())
        .collect()
}

fn outputs(model: &Path) -> Vec<f32> {
    let m = modelfile::load(model, &Device::flex()).unwrap();
    let (w, h) = (320usize, 320usize);
    let x: Vec<f32> = (0..3 * w * h)
        .map(|i| ((i * 31) % 97) as f32 / 50.0 - 1.0)
        .collect();
    let x = Tensor::<4>::from_data(TensorData::new(x, [1, 3, h, w]), &Device::flex());
    let net = burn::module::Module::valid(&m.net);
    net.forward(x)
        .into_iter()
        .flat_map(|o| {
            let mut v: Vec<f32> = o.conf.into_data().try_to_vec::<f32>().unwrap();
            v.extend(o.loc.into_data().try_to_vec::<f32>().unwrap());
            v
        })
        .collect()
}

#[test]
fn killed_and_resumed_continues_from_its_checkpoint() {
    let _turn = one_at_a_time();
    let tmp = tempfile::tempdir().unwrap();
    let data = dataset(tmp.path());
    let cfg = config();
    let straight = tmp.path().join("straight");
    let s = run(&data, &straight, &cfg, false, None).unwrap();
    assert_eq!(s.step, 4);
    assert_eq!(s.best_epoch.is_some(), true);
    for f in [
        "config.toml",
        "log.jsonl",
        "steps.jsonl",
        "state.json",
        "last.odisp",
        "best.odisp",
    ] {
        assert!(straight.join(f).exists(), "{f} missing");
    }
    // by default no per-epoch copies, and only the checkpoint --resume needs
    let names: Vec<String> = std::fs::read_dir(&straight)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert!(!names.iter().any(|n| n.starts_with("epoch-")), "{names:?}");
    let ckpts: Vec<&String> = names.iter().filter(|n| n.starts_with("ckpt-")).collect();
    assert_eq!(ckpts.len(), 2, "one model + optimiser pair: {ckpts:?}");
    let log = std::fs::read_to_string(straight.join("log.jsonl")).unwrap();
    assert_eq!(log.lines().count(), 2, "one line per epoch");

    let split = tmp.path().join("split");
    let a = run(&data, &split, &cfg, false, Some(3)).unwrap();
    assert_eq!(a.step, 3);
    // a second start without --resume refuses to touch the run
    let e = run(&data, &split, &cfg, false, None)
        .unwrap_err()
        .to_string();
    assert!(e.contains("--resume"), "{e}");
    // a different configuration cannot resume it
    let mut other = cfg.clone();
    other.lr *= 2.0;
    let e = run(&data, &split, &other, true, None)
        .unwrap_err()
        .to_string();
    assert!(e.contains("configuration differs"), "{e}");
    let b = run(&data, &split, &cfg, true, None).unwrap();
    assert_eq!(b.step, 4);
    // the logs read as if the run had not stopped
    let lines = |p: &Path| std::fs::read_to_string(p).unwrap().lines().count();
    assert_eq!(
        lines(&split.join("log.jsonl")),
        lines(&straight.join("log.jsonl"))
    );
    // steps.jsonl: each step once, in order, ending at the last step (an invocation that stops
    // early also logs the step it stopped at)
    let steps: Vec<u64> = std::fs::read_to_string(split.join("steps.jsonl"))
        .unwrap()
        .lines()
        .map(|l| {
            serde_json::from_str::<serde_json::Value>(l).unwrap()["step"]
                .as_u64()
                .unwrap()
        })
        .collect();
    assert!(steps.windows(2).all(|w| w[0] < w[1]), "{steps:?}");
    assert_eq!(steps.last(), Some(&4));
    // only the current checkpoint pair is kept
    let ckpts: Vec<_> = std::fs::read_dir(&split)
        .unwrap()
        .filter_map(|e| e.ok())
        .filter(|e| e.file_name().to_string_lossy().starts_with("ckpt-"))
        .collect();
    assert_eq!(ckpts.len(), 2, "{ckpts:?}");

    // That the resumed run ends bit for bit where the straight one does is the next test's; here,
    // what resume restores: the weights and the optimiser state it continues from.
    let p = outputs(&straight.join("last.odisp"));
    // the optimiser state it continued from loads back (AdamW moments for every parameter)
    let state: RunState =
        serde_json::from_str(&std::fs::read_to_string(split.join("state.json")).unwrap()).unwrap();
    let ck = split.join(format!("{}.optim", state.checkpoint.clone().unwrap()));
    burn::optim::AdamWConfig::new().init().load(&ck).unwrap();
    // resuming a finished run trains nothing and keeps the weights
    let before = outputs(&split.join("last.odisp"));
    let c = run(&data, &split, &cfg, true, None).unwrap();
    assert_eq!(c.step, 4);
    assert!(
        before == outputs(&split.join("last.odisp")),
        "weights changed"
    );
    // and training changed the weights at all
    let init = tmp.path().join("init");
    run(&data, &init, &cfg, false, Some(1)).unwrap();
    let r = outputs(&init.join("last.odisp"));
    let moved = p
        .iter()
        .zip(&r)
        .map(|(a, b)| (a - b).abs())
        .fold(0f32, f32::max);
    assert!(moved > 1e-3, "weights did not move: {moved}");
}

#[test]
fn diverging_loss_stops_with_the_step_named() {
    let _turn = one_at_a_time();
    let tmp = tempfile::tempdir().unwrap();
    let data = dataset(tmp.path());
    let mut cfg = config();
    cfg.lr = 1e8;
    cfg.epochs = 4;
    let out = tmp.path().join("run");
    let e = run(&data, &out, &cfg, false, None).unwrap_err().to_string();
    assert!(e.contains("loss became") && e.contains("at step"), "{e}");
    // the checkpoint named in state.json is complete and loads
    let state: RunState =
        serde_json::from_str(&std::fs::read_to_string(out.join("state.json")).unwrap()).unwrap();
    let ck = state.checkpoint.unwrap();
    modelfile::load(&out.join(format!("{ck}.odisp")), &Device::flex()).unwrap();
}

#[test]
fn preview_draws_one_augmented_batch_and_never_overwrites() {
    let _turn = one_at_a_time();
    let dir = tempfile::tempdir().unwrap();
    let data = dataset(dir.path());
    let mut cfg = config();
    cfg.augment.object_shift = 20;
    cfg.augment.object_shift_probability = 0.5;
    let out = dir.path().join("preview");
    let files = odisp_net::preview::preview(&data, &cfg, 1, &out).unwrap();
    assert_eq!(files.len(), cfg.batch);
    for f in &files {
        let img = image::open(f).unwrap();
        // od320: 320 x 160 per eye, stacked
        assert_eq!((img.width(), img.height()), (320, 320), "{}", f.display());
    }
    let err = odisp_net::preview::preview(&data, &cfg, 1, &out).unwrap_err();
    assert!(err.to_string().contains("exists"), "{err}");
}

/// Two runs of one config (fresh weights drawn from its seed) end with the same weights and log
/// the same losses; a run killed and resumed ends with the weights and BatchNorm statistics of
/// one that ran straight through (bit for bit, on one machine and thread count).
#[test]
fn one_seed_gives_one_run_and_a_resumed_run_continues_bit_identically() {
    let _turn = one_at_a_time();
    let tmp = tempfile::tempdir().unwrap();
    let data = dataset(tmp.path());
    let cfg = config();
    let a = tmp.path().join("a");
    let b = tmp.path().join("b");
    run(&data, &a, &cfg, false, None).unwrap();
    run(&data, &b, &cfg, false, None).unwrap();
    let steps = |p: &Path| std::fs::read_to_string(p.join("steps.jsonl")).unwrap();
    assert_eq!(steps(&a), steps(&b), "same losses step by step");
    let (oa, ob) = (
        outputs(&a.join("last.odisp")),
        outputs(&b.join("last.odisp")),
    );
    assert_eq!(distance(&oa, &ob), 0.0, "same weights");

    let split = tmp.path().join("split");
    run(&data, &split, &cfg, false, Some(3)).unwrap();
    run(&data, &split, &cfg, true, None).unwrap();
    let os = outputs(&split.join("last.odisp"));
    // weights and BatchNorm statistics (the outputs are computed in inference mode)
    assert_eq!(
        distance(&oa, &os),
        0.0,
        "resumed run differs from the straight one"
    );
}
