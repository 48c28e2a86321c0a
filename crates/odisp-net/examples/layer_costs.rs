//! Forward and backward cost of every layer kind of the od320 network at a training batch, on the
//! autodiff CPU backend: where a training step's time goes, op by op.
//!
//! cargo run --release -p odisp-net --example layer_costs -- [BATCH] [REPEATS] [--tensor-ops]
//!
//! Every layer runs as in training: convolutions through `ConvBn::conv_forward` (odisp's flex
//! kernels or matrix products), BatchNorm (+ ReLU) and max-pooling as odisp's flex kernels
//! (`flex_batchnorm`, `flex_max_pool`); `--tensor-ops` times BatchNorm written from tensor ops,
//! burn's ReLU and burn's `MaxPool2d` instead. Each layer's input takes a gradient, conv1's too
//! (training computes none for the image).

use std::collections::BTreeMap;
use std::time::Instant;

use burn::tensor::activation::relu;
use burn::tensor::{Device, Distribution, Tensor};
use odisp_net::fold::fold;
use odisp_net::model::{ConvBn, NetConfig, OdSsd};
use odisp_ssd::Preset;

type Acc = BTreeMap<String, (f64, f64, usize)>;

fn timed(acc: &mut Acc, name: &str, x: Tensor<4>, f: &dyn Fn(Tensor<4>) -> Tensor<4>) -> Tensor<4> {
    let x = x.detach().require_grad();
    let t0 = Instant::now();
    let y = f(x.clone());
    let _ = y.device().sync();
    let t1 = Instant::now();
    let g = y.clone().sum().backward();
    let _ = x.grad(&g);
    let t2 = Instant::now();
    let e = acc.entry(name.to_string()).or_default();
    e.0 += (t1 - t0).as_secs_f64() * 1e3;
    e.1 += (t2 - t1).as_secs_f64() * 1e3;
    e.2 += 1;
    y.detach()
}

fn convbn(acc: &mut Acc, tag: &str, m: &ConvBn, x: Tensor<4>, tensor_ops: bool) -> Tensor<4> {
    let w = m.conv.weight.dims();
    let kind = if w[2] == 1 {
        "1x1"
    } else if w[1] == 1 {
        "dw3x3"
    } else {
        "3x3"
    };
    let d = x.dims();
    let y = timed(
        acc,
        &format!("conv {kind} {tag} [{}x{}x{}]->{}", d[1], d[2], d[3], w[0]),
        x,
        &|x| m.conv_forward(x),
    );
    if let (Some(bn), false) = (&m.bn, tensor_ops) {
        return timed(acc, "batchnorm + relu (all)", y, &|x| {
            odisp_net::batchnorm::forward_relu(bn, x, m.relu)
        });
    }
    let y = match &m.bn {
        Some(bn) => timed(acc, "batchnorm (all)", y, &|x| {
            odisp_net::batchnorm::forward(bn, x)
        }),
        None => y,
    };
    if m.relu {
        timed(acc, "relu (all)", y, &|x| relu(x))
    } else {
        y
    }
}

fn main() {
    let args: Vec<usize> = std::env::args()
        .skip(1)
        .filter_map(|a| a.parse().ok())
        .collect();
    let n = args.first().copied().unwrap_or(16);
    let repeats = args.get(1).copied().unwrap_or(2);
    let tensor_ops = std::env::args().any(|a| a == "--tensor-ops");
    let dev = Device::flex().autodiff();
    let preset = Preset::od320();
    let net = OdSsd::new(&NetConfig::new(preset.clone(), 4), &dev);
    let pool = |x: Tensor<4>| {
        if tensor_ops {
            net.pool.forward(x)
        } else {
            odisp_net::flex_max_pool::forward(&net.pool, x)
        }
    };
    let input = Tensor::<4>::random(
        [
            n,
            3,
            2 * preset.eye_height as usize,
            preset.eye_width as usize,
        ],
        Distribution::Normal(0.0, 1.0),
        &dev,
    );
    let mut acc = Acc::new();
    for _ in 0..repeats {
        let mut x = convbn(&mut acc, "conv1", &net.conv1, input.clone(), tensor_ops);
        x = timed(&mut acc, "maxpool (all)", x, &pool);
        let fire = |acc: &mut Acc, x: Tensor<4>, f: &odisp_net::model::Fire, tag: &str| {
            let s = convbn(acc, tag, &f.squeeze, x, tensor_ops);
            let a = convbn(acc, tag, &f.expand1, s.clone(), tensor_ops);
            let b = convbn(acc, tag, &f.expand3, s, tensor_ops);
            let a = a.detach().require_grad();
            let b = b.detach().require_grad();
            let t0 = Instant::now();
            let y = Tensor::cat(vec![a.clone(), b.clone()], 1);
            let t1 = Instant::now();
            let g = y.clone().sum().backward();
            let _ = (a.grad(&g), b.grad(&g));
            let t2 = Instant::now();
            let e = acc.entry("cat (fires)".into()).or_default();
            e.0 += (t1 - t0).as_secs_f64() * 1e3;
            e.1 += (t2 - t1).as_secs_f64() * 1e3;
            e.2 += 1;
            y.detach()
        };
        for f in &net.fires_s4 {
            x = fire(&mut acc, x, f, "s4");
        }
        x = timed(&mut acc, "maxpool (all)", x, &pool);
        for f in &net.fires_s8 {
            x = fire(&mut acc, x, f, "s8");
        }
        x = timed(&mut acc, "fold", x, &fold);
        let mut maps = vec![x.clone()];
        x = timed(&mut acc, "maxpool (all)", x, &pool);
        for f in &net.fires_s16 {
            x = fire(&mut acc, x, f, "s16");
        }
        maps.push(x.clone());
        for e in &net.extras {
            x = convbn(&mut acc, "extra", &e.reduce, x, tensor_ops);
            x = convbn(&mut acc, "extra", &e.depthwise, x, tensor_ops);
            x = convbn(&mut acc, "extra", &e.pointwise, x, tensor_ops);
            maps.push(x.clone());
        }
        for (k, (m, h)) in maps.into_iter().zip(&net.heads).enumerate() {
            let tag = format!("head{k}");
            let c = convbn(&mut acc, &tag, &h.conf_dw, m.clone(), tensor_ops);
            timed(&mut acc, &format!("conv 1x1 {tag} conf"), c, &|x| {
                h.conf.forward(x)
            });
            let l = convbn(&mut acc, &tag, &h.loc_dw, m, tensor_ops);
            timed(&mut acc, &format!("conv 1x1 {tag} loc"), l, &|x| {
                h.loc.forward(x)
            });
        }
    }
    let mut rows: Vec<_> = acc.into_iter().collect();
    rows.sort_by(|a, b| (b.1 .0 + b.1 .1).total_cmp(&(a.1 .0 + a.1 .1)));
    let (mut tf, mut tb) = (0.0, 0.0);
    println!("batch {n}, {repeats} repeats; ms per forward pass of the whole net (summed over layers of that name)");
    println!(
        "{:<44} {:>9} {:>9} {:>9}",
        "layer", "forward", "backward", "sum"
    );
    for (name, (f, b, _)) in &rows {
        let (f, b) = (f / repeats as f64, b / repeats as f64);
        tf += f;
        tb += b;
        println!("{name:<44} {f:>9.1} {b:>9.1} {:>9.1}", f + b);
    }
    println!("{:<44} {tf:>9.1} {tb:>9.1} {:>9.1}", "total", tf + tb);
}
