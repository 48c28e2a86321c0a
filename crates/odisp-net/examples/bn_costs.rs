//! BatchNorm in training mode: burn's `batch_norm_train` against odisp's `batchnorm::train_forward`
//! (the same maths from reductions along contiguous axes), forward and backward, and how far
//! their outputs and gradients differ.
//!
//! cargo run --release -p odisp-net --example bn_costs

use std::time::Instant;

use burn::nn::BatchNormConfig;
use burn::tensor::{Device, Distribution, Tensor};

fn main() {
    let dev = Device::flex().autodiff();
    for &(n, c, h, w) in &[
        (16usize, 64usize, 160usize, 160usize),
        (16, 16, 80, 80),
        (16, 128, 40, 40),
        (16, 512, 20, 40),
    ] {
        let bn = BatchNormConfig::new(c).init(&dev);
        let x0 = Tensor::<4>::random([n, c, h, w], Distribution::Normal(0.5, 2.0), &dev);
        let upstream = Tensor::<4>::random([n, c, h, w], Distribution::Normal(0.0, 1.0), &dev);
        let mut best = [f64::MAX; 4];
        let mut outs = Vec::new();
        for rep in 0..3 {
            for (k, fast) in [false, true].into_iter().enumerate() {
                let x = x0.clone().detach().require_grad();
                let t0 = Instant::now();
                let y = if fast {
                    odisp_net::batchnorm::forward(&bn, x.clone())
                } else {
                    bn.forward(x.clone())
                };
                let t1 = Instant::now();
                let g = (y.clone() * upstream.clone()).sum().backward();
                let gx = x.grad(&g).unwrap();
                let gg = bn.gamma.grad(&g).unwrap();
                let t2 = Instant::now();
                best[2 * k] = best[2 * k].min((t1 - t0).as_secs_f64() * 1e3);
                best[2 * k + 1] = best[2 * k + 1].min((t2 - t1).as_secs_f64() * 1e3);
                if rep == 0 {
                    outs.push((
                        y.detach().into_data().to_vec::<f32>().unwrap(),
                        gx.into_data().to_vec::<f32>().unwrap(),
                        gg.into_data().to_vec::<f32>().unwrap(),
                    ));
                }
            }
        }
        let diff = |a: &[f32], b: &[f32]| {
            a.iter()
                .zip(b)
                .map(|(p, q)| (p - q).abs() / (1.0 + p.abs()))
                .fold(0f32, f32::max)
        };
        println!(
            "[{n},{c},{h},{w}] burn fwd {:.1} bwd {:.1} ms | odisp fwd {:.1} bwd {:.1} ms | max rel diff out {:.1e} dx {:.1e} dgamma {:.1e}",
            best[0], best[1], best[2], best[3],
            diff(&outs[0].0, &outs[1].0), diff(&outs[0].1, &outs[1].1), diff(&outs[0].2, &outs[1].2)
        );
    }
}
