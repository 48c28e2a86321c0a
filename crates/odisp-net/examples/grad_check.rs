use burn::module::Param;
use burn::nn::conv::Conv2dConfig;
use burn::nn::{BatchNormConfig, PaddingConfig2d};
use burn::tensor::{Device, Tensor, TensorData};

fn main() {
    let dev = Device::flex().autodiff();
    for (groups, bn) in [(4usize, false), (4, true), (1, true)] {
        let (n, c, h, w) = (2usize, 4usize, 6usize, 6usize);
        let xv: Vec<f32> = (0..n * c * h * w)
            .map(|i| (((i * 7919 + 13) % 1009) as f32) / 500.0 - 1.0)
            .collect();
        let x = Tensor::<4>::from_data(TensorData::new(xv, [n, c, h, w]), &dev);
        let conv = Conv2dConfig::new([c, c], [3, 3])
            .with_stride([2, 2])
            .with_padding(PaddingConfig2d::Explicit(1, 1, 1, 1))
            .with_groups(groups)
            .init(&dev);
        let bnm = BatchNormConfig::new(c).init(&dev);
        let wv: Vec<f32> = conv.weight.val().into_data().try_to_vec::<f32>().unwrap();
        let wshape = conv.weight.dims();
        let f = |wv: &Vec<f32>| -> (f32, Option<Vec<f32>>) {
            let wt =
                Tensor::<4>::from_data(TensorData::new(wv.clone(), wshape), &dev).require_grad();
            let mut cv = conv.clone();
            cv.weight = Param::from_tensor(wt.clone());
            let mut y = cv.forward(x.clone());
            if bn {
                y = bnm.forward(y);
            }
            let [_, _, oh, ow] = y.dims();
            let cc: Vec<f32> = (0..n * c * oh * ow)
                .map(|i| ((i * 31 % 17) as f32) / 10.0 - 0.8)
                .collect();
            let ct = Tensor::<4>::from_data(TensorData::new(cc, [n, c, oh, ow]), &dev);
            let l = (y * ct).sum();
            let lv: f32 = l.clone().into_scalar();
            let g = l.backward();
            (
                lv,
                wt.grad(&g)
                    .map(|t| t.into_data().try_to_vec::<f32>().unwrap()),
            )
        };
        let (_, g) = f(&wv);
        let g = g.unwrap();
        let mut worst = 0f32;
        for k in (0..wv.len()).step_by(5) {
            let eps = 1e-2;
            let mut p = wv.clone();
            p[k] += eps;
            let mut m = wv.clone();
            m[k] -= eps;
            let fd = (f(&p).0 - f(&m).0) / (2.0 * eps);
            worst = worst.max((fd - g[k]).abs() / (1.0 + fd.abs()));
        }
        println!("groups {groups} bn {bn}: worst rel err {worst}");
    }
}
