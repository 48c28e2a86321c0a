use burn::module::Module;
use burn::tensor::{activation::softmax, Device, Tensor, TensorData};
use odisp_core::stereo::StereoPair;
use odisp_net::loss::flatten_heads;
use odisp_net::modelfile;
use odisp_ssd::input::prepare;

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let dev = Device::flex().autodiff();
    let m = modelfile::load(std::path::Path::new(&args[1]), &dev).unwrap();
    let mut xs = Vec::new();
    for p in &args[2..] {
        let pair = StereoPair::load_stacked(std::path::Path::new(p)).unwrap();
        let (x, _) = prepare(&pair, &m.meta.preset, 127.0, 128.0);
        xs.extend(x);
    }
    let n = args.len() - 2;
    let x = Tensor::<4>::from_data(TensorData::new(xs, [n, 3, 320, 320]), &dev);
    for (name, net) in [("train-mode", m.net.clone()), ("valid", m.net.valid())] {
        let xx = if name == "valid" {
            x.clone().to_device(&Device::flex())
        } else {
            x.clone()
        };
        let maps = net.feature_maps(xx.clone());
        for (k, m) in maps.iter().enumerate().take(2) {
            let [_, c, h, w] = m.dims();
            let v: Vec<f32> = m.clone().into_data().try_to_vec::<f32>().unwrap();
            let hw = h * w;
            let mut dead = 0;
            let mut sds = 0.0;
            for ch in 0..c {
                let xs = &v[ch * hw..(ch + 1) * hw];
                let mean = xs.iter().sum::<f32>() / hw as f32;
                let sd = (xs.iter().map(|x| (x - mean).powi(2)).sum::<f32>() / hw as f32).sqrt();
                if xs.iter().all(|&x| x == 0.0) {
                    dead += 1;
                }
                sds += sd;
            }
            println!(
                "  {name} feature map {k}: {c} ch, {dead} all-zero, mean sd {:.4}",
                sds / c as f32
            );
        }
        for (k, m) in maps.iter().enumerate().take(2) {
            for (nm, y) in [
                ("conf_dw", net.heads[k].conf_dw.forward(m.clone())),
                ("loc_dw", net.heads[k].loc_dw.forward(m.clone())),
            ] {
                let [_, c, h, w] = y.dims();
                let v: Vec<f32> = y.into_data().try_to_vec::<f32>().unwrap();
                let zeros = v.iter().filter(|&&x| x == 0.0).count() as f32 / v.len() as f32;
                let hw = h * w;
                let mut dead = 0;
                for ch in 0..c {
                    if v[ch * hw..(ch + 1) * hw].iter().all(|&x| x == 0.0) {
                        dead += 1;
                    }
                }
                println!(
                    "  {name} head {k} {nm}: {:.1}% zeros, {dead}/{c} channels all zero",
                    100.0 * zeros
                );
            }
        }
        let w: Vec<f32> = net.heads[0]
            .loc
            .weight
            .val()
            .into_data()
            .try_to_vec::<f32>()
            .unwrap();
        println!(
            "  head0 loc |w| mean {:.5}",
            w.iter().map(|x| x.abs()).sum::<f32>() / w.len() as f32
        );
        let outs = net.forward(xx);
        for (k, o) in outs.iter().enumerate() {
            let v: Vec<f32> = o.conf.clone().into_data().try_to_vec::<f32>().unwrap();
            let [_, cc, h, w] = o.conf.dims();
            let hw = h * w;
            // channel 0 (anchor 0, background) and 1 (anchor 0, class 1): spread over cells
            for ch in [0usize, 1] {
                let xs = &v[ch * hw..(ch + 1) * hw];
                let mean = xs.iter().sum::<f32>() / hw as f32;
                let sd = (xs.iter().map(|x| (x - mean).powi(2)).sum::<f32>() / hw as f32).sqrt();
                println!(
                    "  {name} map {k} ({h}x{w}, {cc} ch) logit ch{ch}: mean {mean:.3} sd {sd:.3}"
                );
            }
        }
        let (conf, _) = flatten_heads(&outs, 6);
        let p = softmax(conf, 2);
        let v: Vec<f32> = p.into_data().try_to_vec::<f32>().unwrap();
        let bg: Vec<f32> = v.chunks(5).map(|c| c[0]).collect();
        let fg_max = v
            .chunks(5)
            .map(|c| c[1..].iter().cloned().fold(0f32, f32::max))
            .fold(0f32, f32::max);
        let mean_bg = bg.iter().sum::<f32>() / bg.len() as f32;
        let min_bg = bg.iter().cloned().fold(1f32, f32::min);
        println!("{name}: mean bg prob {mean_bg:.3}, min bg {min_bg:.3}, max fg {fg_max:.3}");
    }
    let bn = m.net.conv1.bn.as_ref().unwrap();
    let rm: Vec<f32> = bn
        .running_mean
        .value()
        .into_data()
        .try_to_vec::<f32>()
        .unwrap();
    let rv: Vec<f32> = bn
        .running_var
        .value()
        .into_data()
        .try_to_vec::<f32>()
        .unwrap();
    println!(
        "conv1 running mean {:?}\nrunning var {:?}",
        &rm[..6],
        &rv[..6]
    );
    let bn = m.net.heads[0].conf_dw.bn.as_ref().unwrap();
    let rm: Vec<f32> = bn
        .running_mean
        .value()
        .into_data()
        .try_to_vec::<f32>()
        .unwrap();
    let rv: Vec<f32> = bn
        .running_var
        .value()
        .into_data()
        .try_to_vec::<f32>()
        .unwrap();
    println!(
        "head0 conf_dw running mean {:?}\nrunning var {:?}",
        &rm[..6],
        &rv[..6]
    );
    let w: Vec<f32> = m.net.heads[0]
        .conf
        .weight
        .val()
        .into_data()
        .try_to_vec::<f32>()
        .unwrap();
    let b: Vec<f32> = m.net.heads[0]
        .conf
        .bias
        .as_ref()
        .unwrap()
        .val()
        .into_data()
        .try_to_vec::<f32>()
        .unwrap();
    println!(
        "head0 conf |w| mean {:.5}, bias {:?}",
        w.iter().map(|x| x.abs()).sum::<f32>() / w.len() as f32,
        &b[..10]
    );
}
