use burn::nn::pool::MaxPool2dConfig;
use burn::tensor::{Device, Tensor, TensorData};

fn main() {
    let dev = Device::flex().autodiff();
    for (h, w) in [(7usize, 7usize), (8, 8), (9, 6), (40, 40), (20, 40)] {
        let n = h * w * 2;
        let xv: Vec<f32> = (0..n)
            .map(|i| (((i * 7919 + 13) % 1009) as f32) / 100.0 - 5.0)
            .collect();
        let x =
            Tensor::<4>::from_data(TensorData::new(xv.clone(), [1, 2, h, w]), &dev).require_grad();
        let pool = MaxPool2dConfig::new([3, 3])
            .with_strides([2, 2])
            .with_ceil_mode(true)
            .init();
        let y = pool.forward(x.clone());
        let [_, _, oh, ow] = y.dims();
        let cv: Vec<f32> = (0..2 * oh * ow)
            .map(|i| ((i * 31 % 17) as f32) / 10.0 - 0.8)
            .collect();
        let c = Tensor::<4>::from_data(TensorData::new(cv.clone(), [1, 2, oh, ow]), &dev);
        let yv: Vec<f32> = y.clone().into_data().try_to_vec::<f32>().unwrap();
        let loss = (y * c).sum();
        let grads = loss.backward();
        let g: Vec<f32> = x
            .grad(&grads)
            .unwrap()
            .into_data()
            .try_to_vec::<f32>()
            .unwrap();
        // manual
        let mut gm = vec![0f32; n];
        let mut fwd_err = 0f32;
        for ch in 0..2 {
            for oy in 0..oh {
                for ox in 0..ow {
                    let mut best = (f32::NEG_INFINITY, 0usize);
                    for ky in 0..3 {
                        for kx in 0..3 {
                            let (iy, ix) = (oy * 2 + ky, ox * 2 + kx);
                            if iy < h && ix < w {
                                let idx = ch * h * w + iy * w + ix;
                                if xv[idx] > best.0 {
                                    best = (xv[idx], idx);
                                }
                            }
                        }
                    }
                    let o = ch * oh * ow + oy * ow + ox;
                    fwd_err = fwd_err.max((yv[o] - best.0).abs());
                    gm[best.1] += cv[o];
                }
            }
        }
        let gerr = g
            .iter()
            .zip(&gm)
            .map(|(a, b)| (a - b).abs())
            .fold(0f32, f32::max);
        println!("{h}x{w} -> {oh}x{ow}: forward max err {fwd_err}, grad max err {gerr}");
    }
}
