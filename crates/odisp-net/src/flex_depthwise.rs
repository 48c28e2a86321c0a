//! Depthwise convolutions (one filter per channel, zero padding, any stride) as a kernel pair on
//! burn's CPU backend (flex), for training.
//!
//! burn flex runs a depthwise `Conv2d`'s forward through a fast path but its backward through
//! the generic transposed and grouped convolution code, which computes index bounds with float
//! `floor` per element: the heads' depthwise 3x3 convolutions cost ten times their forward in
//! backward (`cargo run --release -p odisp-net --example layer_costs`). Here each image's channel
//! plane is convolved on its own, in parallel over planes (over channels for the weight
//! gradient), one filter tap at a time along contiguous rows. The maths is `Conv2d`'s with
//! `groups = channels` (the unit tests compare output, input and weight gradients).
//!
//! [`DepthwiseOps`] is implemented for `Flex` and `Autodiff<Flex>`; [`forward`] uses it only on
//! autodiff flex devices (inference keeps burn's forward, so detection results are unchanged).

use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::flex::FlexTensor;
use burn::backend::tensor::FloatTensor;
use burn::backend::{backend_extension, Autodiff, Backend, Flex, TensorMetadata};
use burn::nn::conv::Conv2d;
use burn::tensor::Tensor;
use rayon::prelude::*;

use crate::conv_geometry::{add_bias, for_each_tap, symmetric_padding, Geometry};
use crate::flex_tensor::{f32_values, from_values, on_flex_f32};

/// A depthwise convolution without bias as a backend operation.
#[backend_extension(Flex, Autodiff)]
pub trait DepthwiseOps: Backend {
    /// `x` `[N, C, H, W]` convolved per channel with `weight` `[C, 1, kh, kw]`, zero `padding`
    /// `[ph, pw]` on both sides, moved by `stride`.
    fn depthwise_conv2d(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        stride: [usize; 2],
        padding: [usize; 2],
    ) -> FloatTensor<Self>;
}

/// Whether `conv` applied to `x` takes this module's path: a depthwise layer (one input channel
/// per group, as many outputs as inputs) with symmetric explicit padding and no dilation, on an
/// autodiff flex device with `f32` values.
pub fn applies(conv: &Conv2d, x: &Tensor<4>) -> bool {
    let [cout, per_group, _, _] = conv.weight.dims();
    let symmetric = symmetric_padding(conv).is_some();
    let depthwise = per_group == 1 && conv.groups == cout && x.dims()[1] == cout;
    if !(depthwise && symmetric && conv.dilation == [1, 1]) {
        return false;
    }
    on_flex_f32(x, true)
}

/// `conv` applied to `x` with this module's kernels (check [`applies`] first).
pub fn forward(conv: &Conv2d, x: Tensor<4>) -> Tensor<4> {
    let [top, left] = symmetric_padding(conv).expect("applies() checked the padding");
    let y = Tensor::from_dispatch(burn::backend::Dispatch::depthwise_conv2d(
        x.into_dispatch(),
        conv.weight.val().into_dispatch(),
        conv.stride,
        [top, left],
    ));
    add_bias(conv, y)
}

/// One plane convolved with its filter `w` (`kh * kw` taps), added into `out`.
fn plane_forward(x: &[f32], w: &[f32], g: &Geometry, out: &mut [f32]) {
    let sw = g.stride[1];
    for_each_tap(g, |tap, cols, row, first| {
        let k = w[tap];
        let o = &mut out[row + cols.start..row + cols.end];
        if sw == 1 {
            let len = o.len();
            for (o, &v) in o.iter_mut().zip(&x[first..first + len]) {
                *o += k * v;
            }
        } else {
            for (i, o) in o.iter_mut().enumerate() {
                *o += k * x[first + i * sw];
            }
        }
    });
}

/// One plane's input gradient from its output gradient `dy`, added into `dx`.
fn plane_input_grad(dy: &[f32], w: &[f32], g: &Geometry, dx: &mut [f32]) {
    let sw = g.stride[1];
    for_each_tap(g, |tap, cols, row, first| {
        let k = w[tap];
        let d = &dy[row + cols.start..row + cols.end];
        if sw == 1 {
            for (x, &v) in dx[first..first + d.len()].iter_mut().zip(d) {
                *x += k * v;
            }
        } else {
            for (i, &v) in d.iter().enumerate() {
                dx[first + i * sw] += k * v;
            }
        }
    });
}

/// One plane's contribution to its filter's gradient, added into `dw` (`f64` per tap): per tap
/// and output row, the `f32` sum of `dy * x` along the row, added to the tap's `f64` total.
///
/// Each row's sum is one chain of dependent additions, so a tap at a time runs at the adder's
/// latency; at stride 1 with three columns of taps (every depthwise layer of the network) the
/// three taps of a kernel row are summed together, three independent chains in one pass, each in
/// its own order: the same bits as a tap at a time.
fn plane_weight_grad(dy: &[f32], x: &[f32], g: &Geometry, dw: &mut [f64]) {
    if g.stride[1] == 1 && g.kernel[1] == 3 {
        plane_weight_grad_3(dy, x, g, dw);
    } else {
        plane_weight_grad_by_tap(dy, x, g, dw);
    }
}

/// [`plane_weight_grad`] with the three taps of each kernel row summed in one pass (stride 1
/// along the row). A tap whose columns start before the others' common range adds those first,
/// one whose columns end after it adds them last, so that every tap's sum adds its terms in
/// column order, as [`plane_weight_grad_by_tap`] does (from `-0.0`, as `Iterator::sum` does).
fn plane_weight_grad_3(dy: &[f32], x: &[f32], g: &Geometry, dw: &mut [f64]) {
    let kh = g.kernel[0];
    debug_assert!(g.kernel[1] == 3 && g.stride[1] == 1);
    let (sh, [ph, pw]) = (g.stride[0], g.padding);
    let (ow, iw) = (g.output[1], g.input[1]);
    let spans: [std::ops::Range<usize>; 3] = std::array::from_fn(|tx| g.valid(1, tx));
    let lo = spans.iter().map(|r| r.start).max().unwrap_or(0);
    let hi = spans.iter().map(|r| r.end).min().unwrap_or(0);
    if spans.iter().any(|r| r.is_empty()) || lo >= hi {
        // a plane narrower than the taps' reach: no common columns
        return plane_weight_grad_by_tap(dy, x, g, dw);
    }
    for ty in 0..kh {
        for oy in g.valid(0, ty) {
            let iy = oy * sh + ty - ph;
            let d = &dy[oy * ow..(oy + 1) * ow];
            let row = &x[iy * iw..(iy + 1) * iw];
            // column ox of tap tx reads input column ox + tx - pw
            let term = |tx: usize, ox: usize| d[ox] * row[ox + tx - pw];
            let mut acc = [-0.0f32; 3];
            for (tx, a) in acc.iter_mut().enumerate() {
                for ox in spans[tx].start..lo {
                    *a += term(tx, ox);
                }
            }
            // the common columns, as zipped slices (no index to check)
            let tap = |tx: usize| &row[lo + tx - pw..hi + tx - pw];
            let cols = d[lo..hi].iter().zip(tap(0)).zip(tap(1)).zip(tap(2));
            let [mut a0, mut a1, mut a2] = acc;
            for (((&dv, &x0), &x1), &x2) in cols {
                a0 += dv * x0;
                a1 += dv * x1;
                a2 += dv * x2;
            }
            acc = [a0, a1, a2];
            for (tx, a) in acc.iter_mut().enumerate() {
                for ox in hi..spans[tx].end {
                    *a += term(tx, ox);
                }
            }
            for (tx, a) in acc.iter().enumerate() {
                dw[ty * 3 + tx] += *a as f64;
            }
        }
    }
}

/// [`plane_weight_grad`] a tap at a time, for any kernel and stride.
fn plane_weight_grad_by_tap(dy: &[f32], x: &[f32], g: &Geometry, dw: &mut [f64]) {
    let sw = g.stride[1];
    for_each_tap(g, |tap, cols, row, first| {
        let d = &dy[row + cols.start..row + cols.end];
        let sum: f32 = if sw == 1 {
            d.iter()
                .zip(&x[first..first + d.len()])
                .map(|(a, b)| a * b)
                .sum()
        } else {
            d.iter()
                .enumerate()
                .map(|(i, a)| a * x[first + i * sw])
                .sum()
        };
        dw[tap] += sum as f64;
    });
}

/// The forward kernel: `x` `[N, C, H, W]` flattened, `w` `[C, kh*kw]`.
pub fn forward_values(x: &[f32], w: &[f32], channels: usize, g: &Geometry) -> Vec<f32> {
    let taps = g.kernel[0] * g.kernel[1];
    let mut y = vec![0.0f32; x.len() / g.input_len() * g.output_len()];
    y.par_chunks_mut(g.output_len())
        .zip(x.par_chunks(g.input_len()))
        .enumerate()
        .for_each(|(plane, (out, inp))| {
            let c = plane % channels;
            plane_forward(inp, &w[c * taps..(c + 1) * taps], g, out);
        });
    y
}

/// The backward kernels: input gradient (when `want_dx`) and weight gradient `[C, kh*kw]`.
pub fn backward_values(
    dy: &[f32],
    x: &[f32],
    w: &[f32],
    channels: usize,
    g: &Geometry,
    want_dx: bool,
) -> (Option<Vec<f32>>, Vec<f32>) {
    let taps = g.kernel[0] * g.kernel[1];
    let planes = x.len() / g.input_len();
    let dx = want_dx.then(|| {
        let mut dx = vec![0.0f32; x.len()];
        dx.par_chunks_mut(g.input_len())
            .zip(dy.par_chunks(g.output_len()))
            .enumerate()
            .for_each(|(plane, (dx, dy))| {
                let c = plane % channels;
                plane_input_grad(dy, &w[c * taps..(c + 1) * taps], g, dx);
            });
        dx
    });
    let dw: Vec<f32> = (0..channels)
        .into_par_iter()
        .flat_map_iter(|c| {
            let mut acc = vec![0.0f64; taps];
            for plane in (c..planes).step_by(channels) {
                let dy = &dy[plane * g.output_len()..(plane + 1) * g.output_len()];
                let x = &x[plane * g.input_len()..(plane + 1) * g.input_len()];
                plane_weight_grad(dy, x, g, &mut acc);
            }
            acc.into_iter().map(|v| v as f32)
        })
        .collect();
    (dx, dw)
}

/// `x`'s geometry, its channel count and the output shape.
fn geometry(
    x: &FlexTensor,
    w: &FlexTensor,
    stride: [usize; 2],
    padding: [usize; 2],
) -> (Geometry, usize, Vec<usize>) {
    let (xs, ws) = (x.shape(), w.shape());
    assert_eq!(xs.len(), 4, "depthwise input must be [N, C, H, W]");
    assert_eq!(ws[0], xs[1], "one filter per channel");
    let g = Geometry::new([xs[2], xs[3]], [ws[2], ws[3]], stride, padding);
    (g, xs[1], vec![xs[0], xs[1], g.output[0], g.output[1]])
}

fn flex_forward(
    x: &FlexTensor,
    w: &FlexTensor,
    stride: [usize; 2],
    padding: [usize; 2],
) -> FlexTensor {
    let (g, c, shape) = geometry(x, w, stride, padding);
    let y = forward_values(&f32_values(x), &f32_values(w), c, &g);
    from_values(y, &shape)
}

impl DepthwiseOps for Flex {
    fn depthwise_conv2d(
        x: FlexTensor,
        weight: FlexTensor,
        stride: [usize; 2],
        padding: [usize; 2],
    ) -> FlexTensor {
        flex_forward(&x, &weight, stride, padding)
    }
}

/// The backward step registered with burn's autodiff graph.
#[derive(Debug)]
struct DepthwiseBackward;

impl Backward<Flex, 2> for DepthwiseBackward {
    /// Input, weight, stride, padding.
    type State = (FlexTensor, FlexTensor, [usize; 2], [usize; 2]);

    fn backward(self, ops: Ops<Self::State, 2>, grads: &mut Gradients, _: &mut Checkpointer) {
        let [node_x, node_w] = ops.parents;
        let dy = grads.consume::<Flex>(&ops.node);
        let (x, w, stride, padding) = ops.state;
        let (g, c, _) = geometry(&x, &w, stride, padding);
        let (dx, dw) = backward_values(
            &f32_values(&dy),
            &f32_values(&x),
            &f32_values(&w),
            c,
            &g,
            node_x.is_some(),
        );
        if let (Some(node), Some(dx)) = (node_x, dx) {
            grads.register::<Flex>(node.id, from_values(dx, &x.shape()));
        }
        if let Some(node) = node_w {
            grads.register::<Flex>(node.id, from_values(dw, &w.shape()));
        }
    }
}

impl<C: CheckpointStrategy> DepthwiseOps for Autodiff<Flex, C> {
    fn depthwise_conv2d(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        stride: [usize; 2],
        padding: [usize; 2],
    ) -> FloatTensor<Self> {
        let nodes = [x.node(), weight.node()];
        let y = flex_forward(x.primitive(), weight.primitive(), stride, padding);
        match DepthwiseBackward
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
    use crate::conv_test_support::assert_matches_burn;
    use burn::nn::conv::Conv2dConfig;
    use burn::nn::PaddingConfig2d;
    use burn::tensor::{Device, Distribution};

    /// Output, input gradient, weight and bias gradients equal burn's grouped `Conv2d` for 3x3
    /// filters at stride 1 and 2 (the heads and the extras), a 5x3 filter with padding 2x1 and an
    /// unpadded one, on planes smaller than the filter's reach too.
    #[test]
    fn equals_burns_grouped_conv2d() {
        let dev = Device::flex().autodiff();
        dev.seed(3);
        let cases = [
            (
                [3usize, 3usize],
                [1usize, 1usize],
                (1usize, 1usize),
                true,
                [7usize, 9usize],
            ),
            ([3, 3], [2, 2], (1, 1), false, [7, 10]),
            ([5, 3], [1, 2], (2, 1), false, [6, 5]),
            ([3, 3], [1, 1], (0, 0), false, [5, 6]),
            ([3, 3], [2, 2], (1, 1), false, [1, 2]),
        ];
        for (kernel, stride, (ph, pw), bias, [h, w]) in cases {
            let c = 4;
            let conv = Conv2dConfig::new([c, c], kernel)
                .with_stride(stride)
                .with_groups(c)
                .with_padding(PaddingConfig2d::Explicit(ph, pw, ph, pw))
                .with_bias(bias)
                .init(&dev);
            let x0 = Tensor::<4>::random([2, c, h, w], Distribution::Normal(0.0, 1.0), &dev);
            assert!(applies(&conv, &x0.clone().require_grad()));
            let what = format!("kernel {kernel:?} stride {stride:?} pad {ph}x{pw} on {h}x{w}");
            assert_matches_burn(&conv, &x0, &|conv, x| forward(conv, x), &what);
        }
    }

    #[test]
    fn other_layers_and_inference_keep_burns_path() {
        let dev = Device::flex().autodiff();
        let dw = Conv2dConfig::new([4, 4], [3, 3])
            .with_groups(4)
            .with_padding(PaddingConfig2d::Explicit(1, 1, 1, 1))
            .init(&dev);
        let full = Conv2dConfig::new([4, 4], [3, 3])
            .with_padding(PaddingConfig2d::Explicit(1, 1, 1, 1))
            .init(&dev);
        let x = |d: &Device| Tensor::<4>::zeros([1, 4, 5, 5], d);
        assert!(applies(&dw, &x(&dev)));
        assert!(!applies(&full, &x(&dev)));
        assert!(!applies(&dw, &x(&Device::flex())));
    }

    /// The three taps of a kernel row summed in one pass give the tap-at-a-time sums bit for bit
    /// (padding 0, 1 and 2, a vertical stride, planes as narrow as the kernel and narrower, values
    /// with zeros of both signs).
    #[test]
    fn joint_weight_gradient_equals_tap_at_a_time_bit_for_bit() {
        let cases = [
            ([20usize, 40usize], [1usize, 1usize], [1usize, 1usize]),
            ([7, 9], [1, 1], [0, 0]),
            ([6, 5], [2, 1], [2, 2]),
            ([5, 3], [1, 1], [1, 1]),
            ([4, 2], [1, 1], [1, 1]),
            ([3, 1], [1, 1], [1, 1]),
        ];
        for (input, stride, padding) in cases {
            let g = Geometry::new(input, [3, 3], stride, padding);
            let x: Vec<f32> = (0..g.input_len())
                .map(|i| match i % 5 {
                    0 => 0.0,
                    1 => -0.0,
                    _ => ((i * 7919 % 101) as f32 - 50.0) / 7.0,
                })
                .collect();
            let dy: Vec<f32> = (0..g.output_len())
                .map(|i| ((i * 104729 % 89) as f32 - 44.0) / 13.0)
                .collect();
            let (mut joint, mut by_tap) = (vec![0.5f64; 9], vec![0.5f64; 9]);
            plane_weight_grad(&dy, &x, &g, &mut joint);
            plane_weight_grad_by_tap(&dy, &x, &g, &mut by_tap);
            let bits = |v: &[f64]| v.iter().map(|t| t.to_bits()).collect::<Vec<_>>();
            assert_eq!(
                bits(&joint),
                bits(&by_tap),
                "{input:?} {stride:?} {padding:?}"
            );
        }
    }
}
