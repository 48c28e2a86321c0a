//! Refinement time per object: each annotated object of `pairs` default-world pairs (640x320 per
//! eye) is refined from its true disparity + 3.3 px and dy + 0.4 (an estimate a few pixels off,
//! as the network's), 20 times, on a pool of `threads` threads; prints the mean time per object
//! and a checksum of the refined values.

use odisp_core::refine::{refine_disparity, RefineConfig, RgbLuma};
use odisp_data::synth::{generate, SynthConfig};
use std::time::Instant;

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let arg = |i: usize, default: usize| {
        args.get(i)
            .map_or(default, |s| s.parse().expect("a whole number"))
    };
    let (pairs, threads) = (arg(1, 20), arg(2, 1));
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .expect("a thread pool");
    let cfg = SynthConfig {
        eye_width: 640,
        eye_height: 320,
        ..SynthConfig::default()
    };
    let rc = RefineConfig::default();
    let (mut total, mut n, mut checksum) = (0.0, 0, 0.0f64);
    for index in 7..7 + pairs {
        let sample = generate(&cfg, index);
        let (l, r) = (
            RgbLuma::new(&sample.pair.left),
            RgbLuma::new(&sample.pair.right),
        );
        for o in &sample.annotation.objects {
            let Some((dx, dy)) = o.delta else { continue };
            let reps = 20;
            let t = Instant::now();
            let mut out = None;
            pool.install(|| {
                for _ in 0..reps {
                    out = refine_disparity(&l, &r, &o.left, dx + 3.3, dy + 0.4, &rc);
                }
            });
            total += t.elapsed().as_secs_f64() / reps as f64 * 1e3;
            n += 1;
            if let Some(v) = out {
                checksum += v.dx as f64 + v.dy as f64;
            }
        }
    }
    println!(
        "{n} objects, mean {:.4} ms per object ({threads} threads), checksum {checksum:.6}",
        total / n as f64
    );
}
