//! burn's layers against odisp's training passes of the same maths, forward and backward at this
//! network's shapes, and how far their outputs and gradients differ: BatchNorm
//! (`odisp_net::batchnorm`, from tensor ops), BatchNorm + ReLU from tensor ops against the fused
//! flex kernels (`odisp_net::flex_batchnorm`), max-pooling (`odisp_net::flex_max_pool`), depthwise
//! 3x3 convolutions (`odisp_net::flex_depthwise`) and dense 3x3 and 1x1 convolutions
//! (`odisp_net::flex_conv`).
//!
//! cargo run --release -p odisp-net --example training_ops

use std::time::Instant;

use burn::nn::conv::Conv2dConfig;
use burn::nn::BatchNormConfig;
use burn::tensor::{Device, Distribution, Gradients, Tensor};

type Layer<'a> = &'a dyn Fn(Tensor<4>) -> Tensor<4>;

fn values<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data().try_to_vec::<f32>().unwrap()
}

fn max_rel_diff(a: &[f32], b: &[f32]) -> f32 {
    a.iter()
        .zip(b)
        .map(|(p, q)| (p - q).abs() / (1.0 + p.abs()))
        .fold(0f32, f32::max)
}

/// How many values differ by more than 1e-4 relative (with a ReLU in the layer, the few whose
/// pre-activation rounds to the other side of zero in one of the two passes).
fn count_over(a: &[f32], b: &[f32]) -> usize {
    a.iter()
        .zip(b)
        .filter(|(p, q)| (*p - *q).abs() / (1.0 + p.abs()) > 1e-4)
        .count()
}

/// Best of three forward and backward times of `burn_layer` and `odisp_layer` on `x0`, with the
/// upstream gradient `up`, and the largest relative difference of output, input gradient and the
/// parameter gradient `param_grad` reads.
fn compare(
    label: &str,
    x0: &Tensor<4>,
    up: &Tensor<4>,
    burn_layer: Layer,
    odisp_layer: Layer,
    param_grad: &dyn Fn(&Gradients) -> Vec<f32>,
) {
    let mut best = [f64::MAX; 4];
    let mut outs = Vec::new();
    for rep in 0..3 {
        for (k, layer) in [burn_layer, odisp_layer].into_iter().enumerate() {
            let x = x0.clone().detach().require_grad();
            let t0 = Instant::now();
            let y = layer(x.clone());
            let t1 = Instant::now();
            let g = (y.clone() * up.clone()).sum().backward();
            let gx = x.grad(&g).unwrap();
            let gp = param_grad(&g);
            let t2 = Instant::now();
            best[2 * k] = best[2 * k].min((t1 - t0).as_secs_f64() * 1e3);
            best[2 * k + 1] = best[2 * k + 1].min((t2 - t1).as_secs_f64() * 1e3);
            if rep == 0 {
                outs.push((values(y.detach()), values(gx), gp));
            }
        }
    }
    println!(
        "{label:<34} burn fwd {:6.1} bwd {:6.1} ms | odisp fwd {:6.1} bwd {:6.1} ms | max rel diff out {:.1e} input grad {:.1e} ({} of {} over 1e-4) param grad {:.1e}",
        best[0],
        best[1],
        best[2],
        best[3],
        max_rel_diff(&outs[0].0, &outs[1].0),
        max_rel_diff(&outs[0].1, &outs[1].1),
        count_over(&outs[0].1, &outs[1].1),
        outs[0].1.len(),
        max_rel_diff(&outs[0].2, &outs[1].2)
    );
}

fn main() {
    let dev = Device::flex().autodiff();
    dev.seed(1);
    let normal = |shape: [usize; 4], mean: f64, std: f64| {
        Tensor::<4>::random(shape, Distribution::Normal(mean, std), &dev)
    };
    for (n, c, h, w) in [
        (16, 64, 160, 160),
        (16, 16, 80, 80),
        (16, 128, 40, 40),
        (16, 512, 20, 40),
    ] {
        let bn = BatchNormConfig::new(c).init(&dev);
        compare(
            &format!("batchnorm [{n},{c},{h},{w}]"),
            &normal([n, c, h, w], 0.5, 2.0),
            &normal([n, c, h, w], 0.0, 1.0),
            &|x| bn.forward(x),
            &|x| odisp_net::batchnorm::forward(&bn, x),
            &|g| values(bn.gamma.grad(g).unwrap()),
        );
    }
    for (n, c, h, w) in [(16, 64, 160, 160), (16, 16, 80, 80), (16, 512, 20, 40)] {
        let bn = BatchNormConfig::new(c).init(&dev);
        compare(
            &format!("bn+relu fused [{n},{c},{h},{w}]"),
            &normal([n, c, h, w], 0.5, 2.0),
            &normal([n, c, h, w], 0.0, 1.0),
            &|x| burn::tensor::activation::relu(odisp_net::batchnorm::forward(&bn, x)),
            &|x| odisp_net::batchnorm::forward_relu(&bn, x, true),
            &|g| values(bn.gamma.grad(g).unwrap()),
        );
    }
    let pool = burn::nn::pool::MaxPool2dConfig::new([3, 3])
        .with_strides([2, 2])
        .with_ceil_mode(true)
        .init();
    for (n, c, h, w) in [(16, 64, 160, 160), (16, 128, 80, 80), (16, 256, 40, 40)] {
        let up = normal([n, c, h / 2, w / 2], 0.0, 1.0);
        compare(
            &format!("max pool 3/2 [{n},{c},{h},{w}]"),
            &normal([n, c, h, w], 0.0, 1.0),
            &up,
            &|x| pool.forward(x),
            &|x| odisp_net::flex_max_pool::forward(&pool, x),
            &|_| vec![0.0],
        );
    }
    for (n, c, h, w, stride) in [
        (16, 512, 20, 40, 1),
        (16, 256, 10, 20, 1),
        (16, 128, 10, 20, 2),
    ] {
        let conv = Conv2dConfig::new([c, c], [3, 3])
            .with_groups(c)
            .with_stride([stride, stride])
            .with_padding(burn::nn::PaddingConfig2d::Explicit(1, 1, 1, 1))
            .with_bias(false)
            .init(&dev);
        let probe = conv.forward(normal([n, c, h, w], 0.0, 1.0));
        compare(
            &format!("depthwise 3x3/{stride} [{n},{c},{h},{w}]"),
            &normal([n, c, h, w], 0.0, 1.0),
            &normal(probe.dims(), 0.0, 1.0),
            &|x| conv.forward(x),
            &|x| odisp_net::flex_depthwise::forward(&conv, x),
            &|g| values(conv.weight.grad(g).unwrap()),
        );
    }
    for (n, cin, cout, h, w, stride) in [
        (16, 3, 64, 320, 320, 2),
        (16, 16, 64, 80, 80, 1),
        (16, 32, 128, 40, 40, 1),
        (16, 48, 192, 10, 20, 1),
    ] {
        let conv = Conv2dConfig::new([cin, cout], [3, 3])
            .with_stride([stride, stride])
            .with_padding(burn::nn::PaddingConfig2d::Explicit(1, 1, 1, 1))
            .with_bias(false)
            .init(&dev);
        let probe = conv.forward(normal([1, cin, h, w], 0.0, 1.0));
        let [_, _, ho, wo] = probe.dims();
        compare(
            &format!("3x3/{stride} conv [{n},{cin},{h},{w}]->{cout}"),
            &normal([n, cin, h, w], 0.0, 1.0),
            &normal([n, cout, ho, wo], 0.0, 1.0),
            &|x| conv.forward(x),
            &|x| odisp_net::flex_conv::forward(&conv, x),
            &|g| values(conv.weight.grad(g).unwrap()),
        );
    }
    for (n, cin, cout, h, w) in [
        (16, 128, 16, 80, 80),
        (16, 16, 64, 80, 80),
        (16, 512, 30, 20, 40),
        (16, 384, 48, 10, 20),
    ] {
        let conv = Conv2dConfig::new([cin, cout], [1, 1]).init(&dev);
        compare(
            &format!("1x1 conv [{n},{cin},{h},{w}]->{cout}"),
            &normal([n, cin, h, w], 0.0, 1.0),
            &normal([n, cout, h, w], 0.0, 1.0),
            &|x| conv.forward(x),
            &|x| odisp_net::flex_conv::forward(&conv, x),
            &|g| values(conv.weight.grad(g).unwrap()),
        );
    }
}
