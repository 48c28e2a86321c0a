//! Write training batches exactly as `odisp train` makes them (same config, same seed, same steps),
//! for an independent re-implementation of the training step (docs/experiments/studies/torch_probe.py) to train on.
//! `cargo run --release -p odisp-net --example dump_batches -- DATA CONFIG.toml OUT_DIR FIRST LAST`
//!
//! OUT_DIR/priors.f32: P x 4 (cx, cy, w, h); OUT_DIR/bSTEP.bin per step: u8 input [N,3,2H,W]
//! (the normalised input is (x - 127) / 128 of these bytes, exactly), then u8 labels [N,P], f32
//! regression [N,P,6], u8 has_disparity [N,P], u8 ignore [N,P].
use odisp_data::dataset::Dataset;
use odisp_net::config::TrainConfig;
use odisp_net::modelfile::ModelMeta;
use odisp_net::train::{augment_config, epoch_order, load_train, make_batch, step_indices};
use std::io::Write;

fn main() {
    let a: Vec<String> = std::env::args().collect();
    let ds = Dataset::open(std::path::Path::new(&a[1])).unwrap();
    let cfg = TrainConfig::load(std::path::Path::new(&a[2])).unwrap();
    let out = std::path::PathBuf::from(&a[3]);
    let (first, last): (usize, usize) = (a[4].parse().unwrap(), a[5].parse().unwrap());
    std::fs::create_dir_all(&out).unwrap();
    let preset = odisp_ssd::Preset::by_name(&cfg.preset).unwrap();
    let meta = ModelMeta::new(preset.clone(), cfg.classes.clone());
    let priors = meta.priors.priors();
    let mut f = std::fs::File::create(out.join("priors.f32")).unwrap();
    for p in &priors {
        for v in [p.cx, p.cy, p.w, p.h] {
            f.write_all(&v.to_le_bytes()).unwrap();
        }
    }
    let (data, _) = load_train(
        &ds,
        &cfg.train_split,
        &cfg.classes,
        cfg.use_difficult,
        &|| {},
    )
    .unwrap();
    let aug = augment_config(&cfg, preset.eye_width, preset.eye_height);
    let spe = data.len().div_ceil(cfg.batch);
    eprintln!(
        "{} images, {} steps per epoch, {} priors",
        data.len(),
        spe,
        priors.len()
    );
    for step in first..last {
        let order = epoch_order(data.len(), cfg.seed, step / spe);
        let idx = step_indices(&order, step, spe, cfg.batch);
        let b = make_batch(&data, idx, &aug, &priors, &cfg, step);
        let mut bytes: Vec<u8> = b
            .input
            .iter()
            .map(|x| (x * 128.0 + 127.0).round().clamp(0.0, 255.0) as u8)
            .collect();
        for t in &b.targets {
            bytes.extend(t.labels.iter().map(|&l| l as u8));
        }
        for t in &b.targets {
            for r in &t.regression {
                for v in r {
                    bytes.extend(v.to_le_bytes());
                }
            }
        }
        for t in &b.targets {
            bytes.extend(t.has_disparity.iter().map(|&h| h as u8));
        }
        for t in &b.targets {
            bytes.extend(t.ignore.iter().map(|&h| h as u8));
        }
        std::fs::write(out.join(format!("b{step:05}.bin")), bytes).unwrap();
    }
}
