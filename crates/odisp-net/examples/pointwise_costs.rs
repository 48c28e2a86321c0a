//! 1x1 convolutions in training: burn's `Conv2d` against odisp's `pointwise::forward` (the same
//! maths as one batched matrix product), forward and backward, and how far they differ.
//!
//! cargo run --release -p odisp-net --example pointwise_costs

use std::time::Instant;

use burn::nn::conv::Conv2dConfig;
use burn::tensor::{Device, Distribution, Tensor};

fn main() {
    let dev = Device::flex().autodiff();
    for &(n, cin, cout, h, w) in &[
        (16usize, 128usize, 16usize, 80usize, 80usize),
        (16, 16, 64, 80, 80),
        (16, 512, 30, 20, 40),
        (16, 384, 48, 10, 20),
    ] {
        let conv = Conv2dConfig::new([cin, cout], [1, 1]).init(&dev);
        let x0 = Tensor::<4>::random([n, cin, h, w], Distribution::Normal(0.0, 1.0), &dev);
        let up = Tensor::<4>::random([n, cout, h, w], Distribution::Normal(0.0, 1.0), &dev);
        let mut best = [f64::MAX; 4];
        let mut outs = Vec::new();
        for rep in 0..3 {
            for (k, ours) in [false, true].into_iter().enumerate() {
                let x = x0.clone().detach().require_grad();
                let t0 = Instant::now();
                let y = if ours {
                    odisp_net::pointwise::forward(&conv, x.clone())
                } else {
                    conv.forward(x.clone())
                };
                let t1 = Instant::now();
                let g = (y.clone() * up.clone()).sum().backward();
                let gx = x.grad(&g).unwrap();
                let gw = conv.weight.grad(&g).unwrap();
                let t2 = Instant::now();
                best[2 * k] = best[2 * k].min((t1 - t0).as_secs_f64() * 1e3);
                best[2 * k + 1] = best[2 * k + 1].min((t2 - t1).as_secs_f64() * 1e3);
                if rep == 0 {
                    let v = |t: Tensor<4>| t.into_data().try_to_vec::<f32>().unwrap();
                    outs.push((v(y.detach()), v(gx), v(gw)));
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
            "[{n},{cin},{h},{w}]->{cout} burn fwd {:.1} bwd {:.1} ms | odisp fwd {:.1} bwd {:.1} ms | max rel diff out {:.1e} dx {:.1e} dw {:.1e}",
            best[0], best[1], best[2], best[3],
            diff(&outs[0].0, &outs[1].0), diff(&outs[0].1, &outs[1].1), diff(&outs[0].2, &outs[1].2)
        );
    }
}
