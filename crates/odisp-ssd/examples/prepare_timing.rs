//! Time the network-input preparation of a 640x320 pair for od320 (a 2x downscale): the resize
//! alone, the normalisation alone, and `prepare` as detection runs it. A measurement, not a test:
//! `cargo run --release -p odisp-ssd --example prepare_timing`.

use std::time::Instant;

use image::{Rgb, RgbImage};
use odisp_core::stereo::StereoPair;
use odisp_ssd::input::{half, prepare, push_normalised};
use odisp_ssd::Preset;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() {
    let eye = |seed: u32| {
        RgbImage::from_fn(640, 320, |x, y| {
            let v = (x.wrapping_mul(2654435761u32.wrapping_add(seed)) ^ y.wrapping_mul(40503)) >> 7;
            Rgb([v as u8, (v >> 8) as u8, (v >> 16) as u8])
        })
    };
    let pair = StereoPair::new(eye(1), eye(2)).unwrap();
    let preset = Preset::od320();
    let iters = 200;
    let time = |f: &mut dyn FnMut()| {
        let mut t = Vec::with_capacity(iters);
        for _ in 0..iters {
            let s = Instant::now();
            f();
            t.push(s.elapsed().as_secs_f64() * 1e3);
        }
        median(t)
    };
    let small = StereoPair::new(half(&pair.left), half(&pair.right)).unwrap();
    let resize = time(&mut || {
        std::hint::black_box(pair.resize(320, 160));
    });
    let halves = time(&mut || {
        std::hint::black_box((half(&pair.left), half(&pair.right)));
    });
    let norm = time(&mut || {
        let mut v = Vec::new();
        push_normalised(&small, 127.0, 128.0, &mut v);
        std::hint::black_box(v);
    });
    let full = time(&mut || {
        std::hint::black_box(prepare(&pair, &preset, 127.0, 128.0));
    });
    println!(
        "median of {iters}, ms: image Triangle resize (both eyes) {resize:.3}, input::half (both eyes) {halves:.3}, normalise {norm:.3}, prepare {full:.3}"
    );
}
