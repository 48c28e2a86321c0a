//! 1x1 convolutions (stride 1, no padding, one group) as one batched matrix product.
//!
//! `y[n] = W x[n] + b` with `x[n]` viewed as `[C_in, H*W]` (no copy) and `W` as `[C_out, C_in]`:
//! the same maths as `Conv2d`, and the same parameters (the layer keeps its `Conv2d`, so model
//! files, BatchNorm folding and the ONNX export are unchanged). On burn's CPU backend a 1x1
//! `Conv2d`'s backward runs through the generic transposed-convolution path at about ten times its
//! forward cost; a matrix product's backward is two more matrix products, 3-5x faster at this
//! network's shapes. On flex the 1x1 layers take odisp's dense convolution kernels instead
//! (`flex_conv`, one product per image straight into the result); this path serves the other
//! autodiff backends (libtorch, CUDA, wgpu).

use burn::nn::conv::Conv2d;
use burn::nn::PaddingConfig2d;
use burn::tensor::Tensor;

/// Whether `conv` is a plain 1x1 convolution this module can compute.
pub fn applies(conv: &Conv2d) -> bool {
    let [_, _, kh, kw] = conv.weight.dims();
    let unpadded = matches!(
        conv.padding,
        PaddingConfig2d::Valid | PaddingConfig2d::Same | PaddingConfig2d::Explicit(0, 0, 0, 0)
    );
    kh == 1
        && kw == 1
        && conv.stride == [1, 1]
        && conv.dilation == [1, 1]
        && conv.groups == 1
        && unpadded
}

/// `conv` applied to `x` `[N, C_in, H, W]`. Only where a backward can follow (an autodiff
/// device): inference keeps `Conv2d::forward`, whose forward is the faster one, and other layers
/// than plain 1x1 convolutions always do.
pub fn forward(conv: &Conv2d, x: Tensor<4>) -> Tensor<4> {
    if !(x.device().is_autodiff() && applies(conv)) {
        return conv.forward(x);
    }
    let [n, cin, h, w] = x.dims();
    let [cout, _, _, _] = conv.weight.dims();
    let wt = conv.weight.val().reshape([1, cout, cin]);
    let mut y = wt.matmul(x.reshape([n, cin, h * w]));
    if let Some(b) = &conv.bias {
        y = y + b.val().reshape([1, cout, 1]);
    }
    y.reshape([n, cout, h, w])
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::nn::conv::Conv2dConfig;
    use burn::tensor::{Device, Distribution};

    fn values<const D: usize>(t: Tensor<D>) -> Vec<f32> {
        t.into_data().try_to_vec::<f32>().unwrap()
    }

    /// Output, input gradient, weight and bias gradients equal `Conv2d`'s.
    #[test]
    fn a_pointwise_layer_trains_exactly_as_conv2d() {
        let dev = Device::flex().autodiff();
        dev.seed(3);
        let conv = Conv2dConfig::new([5, 7], [1, 1]).init(&dev);
        assert!(applies(&conv));
        let x0 = Tensor::<4>::random([2, 5, 3, 4], Distribution::Normal(0.0, 1.0), &dev);
        let up = Tensor::<4>::random([2, 7, 3, 4], Distribution::Normal(0.0, 1.0), &dev);
        let mut got = Vec::new();
        for ours in [false, true] {
            let x = x0.clone().detach().require_grad();
            let y = if ours {
                forward(&conv, x.clone())
            } else {
                conv.forward(x.clone())
            };
            let g = (y.clone() * up.clone()).sum().backward();
            got.push([
                values(y.detach()),
                values(x.grad(&g).unwrap()),
                values(conv.weight.grad(&g).unwrap()),
                values(conv.bias.as_ref().unwrap().grad(&g).unwrap()),
            ]);
        }
        for k in 0..4 {
            for (p, q) in got[0][k].iter().zip(&got[1][k]) {
                assert!(
                    (p - q).abs() <= 1e-5 * (1.0 + p.abs()),
                    "term {k}: {p} vs {q}"
                );
            }
        }
    }

    #[test]
    fn only_plain_one_by_one_layers_take_the_matrix_product() {
        let dev = Device::flex();
        assert!(!applies(&Conv2dConfig::new([4, 4], [3, 3]).init(&dev)));
        assert!(!applies(
            &Conv2dConfig::new([4, 4], [1, 1])
                .with_stride([2, 2])
                .init(&dev)
        ));
        assert!(!applies(
            &Conv2dConfig::new([4, 4], [1, 1]).with_groups(2).init(&dev)
        ));
        assert!(!applies(
            &Conv2dConfig::new([4, 4], [1, 1])
                .with_padding(PaddingConfig2d::Explicit(1, 1, 1, 1))
                .init(&dev)
        ));
    }
}
