//! Dense convolutions (one group, zero padding, any stride and filter size) as matrix products
//! on burn's CPU backend (flex), for training.
//!
//! burn computes a `Conv2d`'s gradients through its generic paths: the input gradient as a
//! transposed convolution and the weight gradient as a convolution whose filter is the whole
//! output gradient, both with float index arithmetic per element. For conv1 and the Fire
//! modules' 3x3 expands that is two to three times PyTorch's backward
//! (`cargo run --release -p odisp-net --example training_ops`). Here each image's input is
//! unrolled into columns (`im2col`: one row per input channel and filter tap, one column per
//! output position, `K = C_in * kh * kw` rows and `P = H_out * W_out` columns) and every pass is
//! the backend's matrix product:
//!
//! * forward: `Y_n = W cols_n` (`[C_out, K] x [K, P]`);
//! * weight gradient: `dW = sum_n dY_n cols_n^T`;
//! * input gradient: `dcols_n = W^T dY_n`, then each column is added back to the input sample it
//!   came from (`col2im`). It is skipped when the input needs no gradient (conv1's image).
//!
//! The columns are rebuilt in the backward step rather than kept (they are `kh * kw` times the
//! input). [`DenseConvOps`] is implemented for `Flex` and `Autodiff<Flex>`; [`forward`] uses it
//! only on autodiff flex devices, so inference keeps burn's `Conv2d` and its results.

use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::flex::FlexTensor;
use burn::backend::ops::FloatTensorOps;
use burn::backend::tensor::FloatTensor;
use burn::backend::{backend_extension, Autodiff, Backend, Flex, Shape, TensorMetadata};
use burn::nn::conv::Conv2d;
use burn::tensor::Tensor;
use rayon::prelude::*;

use crate::conv_geometry::{add_bias, for_each_tap, symmetric_padding, Geometry};
use crate::flex_tensor::{f32_values, from_values, on_flex_f32};

/// A dense convolution without bias as a backend operation.
#[backend_extension(Flex, Autodiff)]
pub trait DenseConvOps: Backend {
    /// `x` `[N, C_in, H, W]` convolved with `weight` `[C_out, C_in, kh, kw]`, zero `padding`
    /// `[ph, pw]` on both sides, moved by `stride`.
    fn dense_conv2d(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        stride: [usize; 2],
        padding: [usize; 2],
    ) -> FloatTensor<Self>;
}

/// Whether `conv` applied to `x` takes this module's path: one group, a filter larger than 1x1
/// (plain 1x1 layers are matrix products already, `pointwise`), symmetric explicit padding, no
/// dilation, on an autodiff flex device with `f32` values.
pub fn applies(conv: &Conv2d, x: &Tensor<4>) -> bool {
    let [_, _, kh, kw] = conv.weight.dims();
    let symmetric = symmetric_padding(conv).is_some();
    if !(conv.groups == 1 && kh * kw > 1 && symmetric && conv.dilation == [1, 1]) {
        return false;
    }
    on_flex_f32(x, true)
}

/// `conv` applied to `x` with this module's backward step (check [`applies`] first).
pub fn forward(conv: &Conv2d, x: Tensor<4>) -> Tensor<4> {
    let [top, left] = symmetric_padding(conv).expect("applies() checked the padding");
    let y = Tensor::from_dispatch(burn::backend::Dispatch::dense_conv2d(
        x.into_dispatch(),
        conv.weight.val().into_dispatch(),
        conv.stride,
        [top, left],
    ));
    add_bias(conv, y)
}

/// The forward as one matrix product per image: `Y_n = W cols_n` (`[C_out, K] x [K, P]`).
fn flex_forward(
    x: FlexTensor,
    w: FlexTensor,
    stride: [usize; 2],
    padding: [usize; 2],
) -> FlexTensor {
    let (g, n, cin, cout) = geometry(&x, &w, stride, padding);
    let k = cin * g.kernel[0] * g.kernel[1];
    let cols = from_values(im2col(&f32_values(&x), &g), &[n, k, g.output_len()]);
    let w = Flex::float_reshape(w, Shape::from(vec![1, cout, k]));
    let y = Flex::float_matmul(w, cols);
    Flex::float_reshape(y, Shape::from(vec![n, cout, g.output[0], g.output[1]]))
}

/// Each image's columns: `x` `[N, C, H, W]` flattened -> `[N, C * kh * kw, P]`, row
/// `c * kh * kw + tap`, zero where the tap reads the padding.
pub fn im2col(x: &[f32], g: &Geometry) -> Vec<f32> {
    let taps = g.kernel[0] * g.kernel[1];
    let p = g.output_len();
    let sw = g.stride[1];
    let planes = x.len() / g.input_len();
    let mut cols = vec![0.0f32; planes * taps * p];
    cols.par_chunks_mut(taps * p)
        .zip(x.par_chunks(g.input_len()))
        .for_each(|(rows, plane)| {
            for_each_tap(g, |tap, span, row, first| {
                let out = &mut rows[tap * p + row + span.start..tap * p + row + span.end];
                if sw == 1 {
                    out.copy_from_slice(&plane[first..first + out.len()]);
                } else {
                    for (i, o) in out.iter_mut().enumerate() {
                        *o = plane[first + i * sw];
                    }
                }
            });
        });
    cols
}

/// The columns' gradient `[N, C * kh * kw, P]` added back to the input planes `[N, C, H, W]`.
pub fn col2im(dcols: &[f32], g: &Geometry) -> Vec<f32> {
    let taps = g.kernel[0] * g.kernel[1];
    let p = g.output_len();
    let sw = g.stride[1];
    let planes = dcols.len() / (taps * p);
    let mut dx = vec![0.0f32; planes * g.input_len()];
    dx.par_chunks_mut(g.input_len())
        .zip(dcols.par_chunks(taps * p))
        .for_each(|(plane, rows)| {
            for_each_tap(g, |tap, span, row, first| {
                let d = &rows[tap * p + row + span.start..tap * p + row + span.end];
                if sw == 1 {
                    for (x, &v) in plane[first..first + d.len()].iter_mut().zip(d) {
                        *x += v;
                    }
                } else {
                    for (i, &v) in d.iter().enumerate() {
                        plane[first + i * sw] += v;
                    }
                }
            });
        });
    dx
}

/// `x`'s geometry and shapes: `(geometry, N, C_in, C_out)`.
fn geometry(
    x: &FlexTensor,
    w: &FlexTensor,
    stride: [usize; 2],
    padding: [usize; 2],
) -> (Geometry, usize, usize, usize) {
    let (xs, ws) = (x.shape(), w.shape());
    assert_eq!(xs.len(), 4, "convolution input must be [N, C, H, W]");
    assert_eq!(
        ws[1], xs[1],
        "one group: the filter spans every input channel"
    );
    let g = Geometry::new([xs[2], xs[3]], [ws[2], ws[3]], stride, padding);
    (g, xs[0], xs[1], ws[0])
}

/// The weight gradient `[C_out, C_in, kh, kw]` and, when `want_dx`, the input gradient.
pub fn backward(
    dy: FlexTensor,
    x: &FlexTensor,
    w: &FlexTensor,
    stride: [usize; 2],
    padding: [usize; 2],
    want_dx: bool,
) -> (Option<FlexTensor>, FlexTensor) {
    let (g, n, cin, cout) = geometry(x, w, stride, padding);
    let k = cin * g.kernel[0] * g.kernel[1];
    let p = g.output_len();
    let dy = Flex::float_reshape(dy, Shape::from(vec![n, cout, p]));
    let cols = from_values(im2col(&f32_values(x), &g), &[n, k, p]);
    // dY_n [C_out, P] x cols_n^T [P, K], summed over the images
    let per_image = Flex::float_matmul(dy.clone(), Flex::float_swap_dims(cols, 1, 2));
    let dw = Flex::float_reshape(Flex::float_sum_dim(per_image, 0), w.shape());
    let dx = want_dx.then(|| {
        // W^T [K, C_out] x dY_n [C_out, P], one matrix for every image
        let wt = Flex::float_swap_dims(
            Flex::float_reshape(w.clone(), Shape::from(vec![1, cout, k])),
            1,
            2,
        );
        let dcols = Flex::float_matmul(wt, dy);
        from_values(col2im(&f32_values(&dcols), &g), &x.shape())
    });
    (dx, dw)
}

impl DenseConvOps for Flex {
    fn dense_conv2d(
        x: FlexTensor,
        weight: FlexTensor,
        stride: [usize; 2],
        padding: [usize; 2],
    ) -> FlexTensor {
        flex_forward(x, weight, stride, padding)
    }
}

/// The backward step registered with burn's autodiff graph.
#[derive(Debug)]
struct DenseConvBackward;

impl Backward<Flex, 2> for DenseConvBackward {
    /// Input, weight, stride, padding.
    type State = (FlexTensor, FlexTensor, [usize; 2], [usize; 2]);

    fn backward(self, ops: Ops<Self::State, 2>, grads: &mut Gradients, _: &mut Checkpointer) {
        let [node_x, node_w] = ops.parents;
        let dy = grads.consume::<Flex>(&ops.node);
        let (x, w, stride, padding) = ops.state;
        let (dx, dw) = backward(dy, &x, &w, stride, padding, node_x.is_some());
        if let (Some(node), Some(dx)) = (node_x, dx) {
            grads.register::<Flex>(node.id, dx);
        }
        if let Some(node) = node_w {
            grads.register::<Flex>(node.id, dw);
        }
    }
}

impl<C: CheckpointStrategy> DenseConvOps for Autodiff<Flex, C> {
    fn dense_conv2d(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        stride: [usize; 2],
        padding: [usize; 2],
    ) -> FloatTensor<Self> {
        let nodes = [x.node(), weight.node()];
        let y = flex_forward(
            x.primitive().clone(),
            weight.primitive().clone(),
            stride,
            padding,
        );
        match DenseConvBackward
            .prepare::<C>(nodes)
            .compute_bound()
            .stateful()
        {
            OpsKind::Tracked(prep) => {
                let state = (x.into_primitive(), weight.into_primitive(), stride, padding);
                prep.finish(state, y)
            }
            OpsKind::UnTracked(prep) => prep.finish(y),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::conv_test_support::{assert_matches_burn, close, flat};
    use burn::nn::conv::Conv2dConfig;
    use burn::nn::PaddingConfig2d;
    use burn::tensor::{Device, Distribution};

    /// Output, input, weight and bias gradients equal burn's `Conv2d` for conv1's 3x3 stride 2,
    /// the Fire expands' 3x3 stride 1, a 5x3 filter with 2x1 padding, an unpadded filter and a
    /// plane smaller than the filter's reach.
    #[test]
    fn equals_burns_conv2d() {
        let dev = Device::flex().autodiff();
        dev.seed(5);
        let cases = [
            (
                [3usize, 3usize],
                [2usize, 2usize],
                (1usize, 1usize),
                false,
                [9usize, 8usize],
            ),
            ([3, 3], [1, 1], (1, 1), true, [7, 9]),
            ([5, 3], [1, 2], (2, 1), false, [6, 7]),
            ([3, 3], [1, 1], (0, 0), false, [5, 6]),
            ([3, 3], [2, 2], (1, 1), false, [1, 2]),
        ];
        for (kernel, stride, (ph, pw), bias, [h, w]) in cases {
            let (cin, cout) = (3, 5);
            let conv = Conv2dConfig::new([cin, cout], kernel)
                .with_stride(stride)
                .with_padding(PaddingConfig2d::Explicit(ph, pw, ph, pw))
                .with_bias(bias)
                .init(&dev);
            let x0 = Tensor::<4>::random([2, cin, h, w], Distribution::Normal(0.0, 1.0), &dev);
            assert!(applies(&conv, &x0.clone().require_grad()));
            let what = format!("kernel {kernel:?} stride {stride:?} pad {ph}x{pw} on {h}x{w}");
            assert_matches_burn(&conv, &x0, &|conv, x| forward(conv, x), &what);
        }
    }

    /// An input that needs no gradient (conv1's image) gets none, and the weight gradient is the
    /// same as with one.
    #[test]
    fn untracked_input_gets_no_gradient() {
        let dev = Device::flex().autodiff();
        dev.seed(6);
        let conv = Conv2dConfig::new([2, 3], [3, 3])
            .with_stride([2, 2])
            .with_padding(PaddingConfig2d::Explicit(1, 1, 1, 1))
            .init(&dev);
        let x = Tensor::<4>::random([2, 2, 7, 6], Distribution::Normal(0.0, 1.0), &dev);
        let grads = forward(&conv, x.clone()).sum().backward();
        assert!(x.grad(&grads).is_none());
        let ours = flat(conv.weight.grad(&grads).unwrap());
        let grads = conv.forward(x).sum().backward();
        close(
            &flat(conv.weight.grad(&grads).unwrap()),
            &ours,
            "weight grad",
        );
    }

    /// im2col and col2im are adjoint: `<col2im(c), x> == <c, im2col(x)>` for any `x` and `c`,
    /// the identity the input gradient rests on; and a column reads the sample it names.
    #[test]
    fn im2col_and_col2im_are_adjoint() {
        let g = Geometry::new([5, 4], [3, 3], [2, 1], [1, 1]);
        let (planes, taps, p) = (3, 9, g.output_len());
        let x: Vec<f32> = (0..planes * 20)
            .map(|i| ((i * 37) % 11) as f32 - 5.0)
            .collect();
        let c: Vec<f32> = (0..planes * taps * p)
            .map(|i| ((i * 13) % 7) as f32 - 3.0)
            .collect();
        let cols = im2col(&x, &g);
        let back = col2im(&c, &g);
        let lhs: f64 = back.iter().zip(&x).map(|(a, b)| (a * b) as f64).sum();
        let rhs: f64 = c.iter().zip(&cols).map(|(a, b)| (a * b) as f64).sum();
        assert_eq!(lhs, rhs);
        // plane 1, tap (ty 2, tx 0), output (oy 1, ox 1) reads input (1*2+2-1, 1+0-1) = (3, 0)
        let [_, wo] = g.output;
        assert_eq!(cols[(taps + 6) * p + wo + 1], x[20 + 3 * 4]);
        // tap (0, 0) at output (0, 0) reads the padding
        assert_eq!(cols[0], 0.0);
    }
}
