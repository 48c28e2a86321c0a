//! Training configurations mutated from the released recipe (fields renamed, values replaced by
//! out-of-range, NaN, huge or negative numbers, tables repeated): reading and validating never
//! panic, and a configuration that validates augments a training sample without panicking (the
//! augmentation is where accepted-but-broken values used to abort). Cases: `PROPTEST_CASES`.

use odisp_core::stereo::StereoPair;
use odisp_core::BBox;
use odisp_net::config::TrainConfig;
use odisp_net::train::{augment_config, augmented_sample, TrainSample};
use odisp_ssd::augment::AugObject;
use proptest::prelude::*;
use std::path::Path;

const VALUES: &[&str] = &[
    "nan",
    "inf",
    "-inf",
    "1e30",
    "-1e30",
    "0",
    "-0",
    "-1",
    "1.5",
    "2.0",
    "0.0",
    "1",
    "100000",
    "18446744073709551615",
    "9223372036854775807",
    "-9223372036854775808",
    "\"x\"",
    "[]",
    "true",
];

/// The recipe with one field's value replaced per edit (line, value) and raw bytes edited.
fn mutated() -> impl Strategy<Value = String> {
    let seed = TrainConfig::finetune().to_toml();
    let lines: Vec<String> = seed.lines().map(str::to_string).collect();
    (
        prop::collection::vec((any::<usize>(), 0..VALUES.len()), 0..4),
        prop::collection::vec((any::<usize>(), any::<u8>()), 0..3),
    )
        .prop_map(move |(fields, bytes)| {
            let mut ls = lines.clone();
            for (i, v) in fields {
                let k = i % ls.len();
                if let Some((key, _)) = ls[k].split_once(" = ") {
                    ls[k] = format!("{key} = {}", VALUES[v]);
                }
            }
            let mut b = ls.join("\n").into_bytes();
            for (p, byte) in bytes {
                let p = p % (b.len() + 1);
                b.insert(p, byte);
            }
            String::from_utf8_lossy(&b).into_owned()
        })
}

fn sample() -> TrainSample {
    let eye =
        image::RgbImage::from_fn(64, 32, |x, y| image::Rgb([(x * 4) as u8, (y * 8) as u8, 3]));
    TrainSample {
        pair: StereoPair::new(eye.clone(), eye).unwrap(),
        objects: vec![AugObject {
            class: 0,
            left: BBox::new(20.0, 8.0, 40.0, 24.0),
            right: Some(BBox::new(16.0, 8.0, 36.0, 24.0)),
            disparity: Some((4.0, 0.0)),
        }],
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: std::env::var("PROPTEST_CASES").ok().and_then(|v| v.parse().ok()).unwrap_or(128), ..ProptestConfig::default() })]
    #[test]
    fn configs_read_validate_and_augment_without_panicking(text in mutated()) {
        if let Ok(cfg) = TrainConfig::parse(&text, Path::new("m.toml")) {
            if cfg.validate().is_ok() {
                let aug = augment_config(&cfg, 64, 32);
                let s = sample();
                for step in 0..4 {
                    let out = augmented_sample(&s, &aug, &cfg, step, 0);
                    prop_assert_eq!((out.pair.width(), out.pair.height()), (64, 32));
                    for o in &out.objects {
                        prop_assert!(o.left.x0.is_finite() && o.left.x1.is_finite());
                    }
                }
            }
        }
    }
}

/// The mutations reach the augmentation: a fair share of them still validates.
#[test]
fn a_fair_share_of_the_mutated_configs_validates() {
    use proptest::strategy::ValueTree;
    let mut runner = proptest::test_runner::TestRunner::deterministic();
    let strategy = mutated();
    let (mut parsed, mut valid) = (0, 0);
    for _ in 0..400 {
        let text = strategy.new_tree(&mut runner).unwrap().current();
        if let Ok(cfg) = TrainConfig::parse(&text, Path::new("m.toml")) {
            parsed += 1;
            valid += cfg.validate().is_ok() as usize;
        }
    }
    assert!(
        parsed >= 40 && valid >= 20,
        "{parsed} of 400 parse, {valid} validate"
    );
}
