//! Dense convolutions (one group, zero padding, any stride and filter size, 1x1 included) as
//! matrix products on burn's CPU backend (flex), for training.
//!
//! burn computes a `Conv2d`'s gradients through its generic paths: the input gradient as a
//! transposed convolution and the weight gradient as a convolution whose filter is the whole
//! output gradient, both with float index arithmetic per element. For conv1 and the Fire
//! modules' 3x3 expands that is two to three times PyTorch's backward, and for the 1x1 layers
//! ten to twenty times their own forward
//! (`cargo run --release -p odisp-net --example training_ops`). Here each image's input is
//! unrolled into columns (`im2col`: one row per input channel and filter tap, one column per
//! output position, `K = C_in * kh * kw` rows and `P = H_out * W_out` columns; a 1x1 filter at
//! stride 1 reads the image as it is) and every pass is a matrix product per image, run on
//! rayon's pool image by image and written straight into the result (`flex_gemm`):
//!
//! * forward: `Y_n = W cols_n` (`[C_out, K] x [K, P]`);
//! * weight gradient: `dW = sum_n dY_n cols_n^T`, summed in a fixed number of shares of the
//!   images and then in order, so it does not depend on the number of threads;
//! * input gradient: `dcols_n = W^T dY_n`, then each column is added back to the input sample it
//!   came from (`col2im`). It is skipped when the input needs no gradient (conv1's image).
//!
//! Only one image's columns exist at a time per thread, and they are rebuilt in the backward
//! step rather than kept. [`DenseConvOps`] is implemented for `Flex` and `Autodiff<Flex>`;
//! [`forward`] uses it only on autodiff flex devices, so inference keeps burn's `Conv2d` and its
//! results.

use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::flex::FlexTensor;
use burn::backend::tensor::FloatTensor;
use burn::backend::{backend_extension, Autodiff, Backend, Flex, TensorMetadata};
use burn::nn::conv::Conv2d;
use burn::nn::PaddingConfig2d;
use burn::tensor::Tensor;
use rayon::prelude::*;

use crate::conv_geometry::{add_bias, for_each_tap, symmetric_padding, Geometry};
use crate::flex_gemm::{filled_in_parallel, matmul, matmul_uninit, MatRef, Write};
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

/// `conv`'s zero padding `[top, left]` when this module can take it: explicit and the same on
/// both sides of each axis, or none (`Valid`).
fn padding(conv: &Conv2d) -> Option<[usize; 2]> {
    match conv.padding {
        PaddingConfig2d::Valid => Some([0, 0]),
        _ => symmetric_padding(conv),
    }
}

/// Whether `conv` applied to `x` takes this module's path: one group, symmetric explicit
/// padding or none, no dilation, on an autodiff flex device with `f32` values.
pub fn applies(conv: &Conv2d, x: &Tensor<4>) -> bool {
    if !(conv.groups == 1 && padding(conv).is_some() && conv.dilation == [1, 1]) {
        return false;
    }
    on_flex_f32(x, true)
}

/// `conv` applied to `x` with this module's backward step (check [`applies`] first).
pub fn forward(conv: &Conv2d, x: Tensor<4>) -> Tensor<4> {
    let pad = padding(conv).expect("applies() checked the padding");
    let y = Tensor::from_dispatch(burn::backend::Dispatch::dense_conv2d(
        x.into_dispatch(),
        conv.weight.val().into_dispatch(),
        conv.stride,
        pad,
    ));
    add_bias(conv, y)
}

/// One convolution's sizes: images, channels and the spatial geometry.
#[derive(Clone, Copy, Debug)]
pub struct ConvShape {
    pub images: usize,
    pub cin: usize,
    pub cout: usize,
    pub g: Geometry,
}

impl ConvShape {
    /// Rows of an image's columns: `C_in * kh * kw`.
    pub fn k(&self) -> usize {
        self.cin * self.g.kernel[0] * self.g.kernel[1]
    }

    /// Output positions per image: `H_out * W_out`.
    pub fn p(&self) -> usize {
        self.g.output_len()
    }

    fn image_len(&self) -> usize {
        self.cin * self.g.input_len()
    }

    /// A 1x1 filter at stride 1 without padding: an image's columns are the image itself.
    fn pointwise(&self) -> bool {
        let g = &self.g;
        g.kernel == [1, 1] && g.stride == [1, 1] && g.padding == [0, 0]
    }

    /// Image `i`'s columns `[K, P]`, built into `scratch` unless the image is its own.
    fn columns<'a>(&self, x: &'a [f32], i: usize, scratch: &'a mut Vec<f32>) -> MatRef<'a> {
        let image = &x[i * self.image_len()..(i + 1) * self.image_len()];
        if self.pointwise() {
            return MatRef::row_major(image, self.k(), self.p());
        }
        im2col_into(image, &self.g, scratch);
        MatRef::row_major(scratch, self.k(), self.p())
    }
}

/// The forward, one matrix product per image in parallel: `Y_n = W cols_n` (`[C_out, K] x [K,
/// P]`), written straight into the output `[N, C_out, P]`.
pub fn forward_values(x: &[f32], w: &[f32], s: &ConvShape) -> Vec<f32> {
    let w = MatRef::row_major(w, s.cout, s.k());
    let out = s.cout * s.p();
    filled_in_parallel(s.images * out, out.max(1), |i, y| {
        COLUMNS.with(|scratch| matmul_uninit(y, w, s.columns(x, i, &mut scratch.borrow_mut())));
    })
}

thread_local! {
    /// Each worker thread's columns buffer for the forward, kept between images and layers (the
    /// product it feeds is single-threaded, so one image's columns at a time per thread).
    static COLUMNS: std::cell::RefCell<Vec<f32>> = const { std::cell::RefCell::new(Vec::new()) };
}

/// Images per share of the weight gradient. The images are cut into at most this many shares,
/// each summed on one thread, and the shares are then added in order, so the weight gradient
/// does not depend on the number of threads.
const WEIGHT_GRADIENT_SHARES: usize = 8;

/// The weight gradient `[C_out, K]` and, when `want_dx`, the input gradient `[N, C_in, H, W]`:
/// `dW = sum_n dY_n cols_n^T` and `dX_n = col2im(W^T dY_n)`, image by image in parallel.
pub fn backward_values(
    dy: &[f32],
    x: &[f32],
    w: &[f32],
    s: &ConvShape,
    want_dx: bool,
) -> (Option<Vec<f32>>, Vec<f32>) {
    let (k, p) = (s.k(), s.p());
    let w = MatRef::row_major(w, s.cout, k);
    let per_share = s.images.div_ceil(WEIGHT_GRADIENT_SHARES).max(1);
    let mut dx = if want_dx {
        vec![0.0f32; s.images * s.image_len()]
    } else {
        Vec::new()
    };
    let shares = s.images.div_ceil(per_share);
    let dx_shares: Vec<&mut [f32]> = if want_dx {
        dx.chunks_mut(per_share * s.image_len()).collect()
    } else {
        (0..shares).map(|_| &mut [][..]).collect()
    };
    let partial: Vec<Vec<f32>> = dx_shares
        .into_par_iter()
        .enumerate()
        .map(|(share, dx_share)| {
            let mut dw = vec![0.0f32; s.cout * k];
            let (mut scratch, mut dcols) = (Vec::new(), Vec::new());
            let images = share * per_share..((share + 1) * per_share).min(s.images);
            for (j, i) in images.enumerate() {
                let dy_i = MatRef::row_major(&dy[i * s.cout * p..], s.cout, p);
                let cols = s.columns(x, i, &mut scratch);
                matmul(&mut dw, dy_i, cols.t(), Write::Accumulate);
                if !want_dx {
                    continue;
                }
                let dx_i = &mut dx_share[j * s.image_len()..(j + 1) * s.image_len()];
                if s.pointwise() {
                    matmul(dx_i, w.t(), dy_i, Write::Overwrite);
                } else {
                    dcols.resize(k * p, 0.0);
                    matmul(&mut dcols, w.t(), dy_i, Write::Overwrite);
                    col2im_add(&dcols, &s.g, dx_i);
                }
            }
            dw
        })
        .collect();
    let mut shares_in_order = partial.into_iter();
    let mut dw = shares_in_order
        .next()
        .unwrap_or_else(|| vec![0.0; s.cout * k]);
    for share in shares_in_order {
        for (a, b) in dw.iter_mut().zip(&share) {
            *a += b;
        }
    }
    (want_dx.then_some(dx), dw)
}

/// The columns of the planes in `x` (`[C, H, W]` flattened, any number of planes): `[C * kh *
/// kw, P]`, row `c * kh * kw + tap`, zero where the tap reads the padding.
pub fn im2col(x: &[f32], g: &Geometry) -> Vec<f32> {
    let mut cols = Vec::new();
    im2col_into(x, g, &mut cols);
    cols
}

/// [`im2col`] into `cols`, reusing its allocation: the taps' values copied along the shared
/// tap walk, and zeros written where a tap reads the padding, so that a buffer from an earlier
/// image needs no clearing.
pub fn im2col_into(x: &[f32], g: &Geometry, cols: &mut Vec<f32>) {
    let taps = g.kernel[0] * g.kernel[1];
    let p = g.output_len();
    let sw = g.stride[1];
    cols.resize(x.len() / g.input_len() * taps * p, 0.0);
    for (rows, plane) in cols.chunks_mut(taps * p).zip(x.chunks(g.input_len())) {
        zero_padding_reads(g, rows);
        for_each_tap(g, |tap, span, row, first| {
            let out = &mut rows[tap * p + row + span.start..tap * p + row + span.end];
            if sw == 1 {
                out.copy_from_slice(&plane[first..first + out.len()]);
            } else {
                let reach = &plane[first..first + (out.len() - 1) * sw + 1];
                for (o, &v) in out.iter_mut().zip(reach.iter().step_by(sw)) {
                    *o = v;
                }
            }
        });
    }
}

/// Zeros in one plane's columns (`[kh * kw, P]`) wherever [`for_each_tap`] does not reach: the
/// output rows and columns whose tap reads the padding.
fn zero_padding_reads(g: &Geometry, rows: &mut [f32]) {
    let [kh, kw] = g.kernel;
    let [oh, ow] = g.output;
    let p = g.output_len();
    for ty in 0..kh {
        let valid_rows = g.valid(0, ty);
        for tx in 0..kw {
            let span = g.valid(1, tx);
            let tap_rows = &mut rows[(ty * kw + tx) * p..(ty * kw + tx + 1) * p];
            for (oy, out) in tap_rows.chunks_mut(ow.max(1)).take(oh).enumerate() {
                if valid_rows.contains(&oy) && !span.is_empty() {
                    out[..span.start].fill(0.0);
                    out[span.end..].fill(0.0);
                } else {
                    out.fill(0.0);
                }
            }
        }
    }
}

/// The columns' gradient `[C * kh * kw, P]` added back to the planes `dx` (`[C, H, W]`).
pub fn col2im_add(dcols: &[f32], g: &Geometry, dx: &mut [f32]) {
    let taps = g.kernel[0] * g.kernel[1];
    let p = g.output_len();
    let sw = g.stride[1];
    for (plane, rows) in dx.chunks_mut(g.input_len()).zip(dcols.chunks(taps * p)) {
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
    }
}

/// The sizes of `x` convolved with `w`.
fn shape_of(x: &FlexTensor, w: &FlexTensor, stride: [usize; 2], padding: [usize; 2]) -> ConvShape {
    let (xs, ws) = (x.shape(), w.shape());
    assert_eq!(xs.len(), 4, "convolution input must be [N, C, H, W]");
    assert_eq!(
        ws[1], xs[1],
        "one group: the filter spans every input channel"
    );
    ConvShape {
        images: xs[0],
        cin: xs[1],
        cout: ws[0],
        g: Geometry::new([xs[2], xs[3]], [ws[2], ws[3]], stride, padding),
    }
}

/// The forward on flex tensors.
fn flex_forward(
    x: FlexTensor,
    w: FlexTensor,
    stride: [usize; 2],
    padding: [usize; 2],
) -> FlexTensor {
    let s = shape_of(&x, &w, stride, padding);
    let y = forward_values(&f32_values(&x), &f32_values(&w), &s);
    from_values(y, &[s.images, s.cout, s.g.output[0], s.g.output[1]])
}

/// The weight gradient `[C_out, C_in, kh, kw]` and, when `want_dx`, the input gradient, on flex
/// tensors.
pub fn backward(
    dy: FlexTensor,
    x: &FlexTensor,
    w: &FlexTensor,
    stride: [usize; 2],
    padding: [usize; 2],
    want_dx: bool,
) -> (Option<FlexTensor>, FlexTensor) {
    let s = shape_of(x, w, stride, padding);
    let (dx, dw) = backward_values(
        &f32_values(&dy),
        &f32_values(x),
        &f32_values(w),
        &s,
        want_dx,
    );
    (
        dx.map(|dx| from_values(dx, &x.shape())),
        from_values(dw, &w.shape()),
    )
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
    /// the Fire expands' 3x3 stride 1, a 5x3 filter with 2x1 padding, an unpadded filter, a
    /// plane smaller than the filter's reach and 1x1 filters, over 17 images (more than one per
    /// share of the weight gradient).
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
            ([1, 1], [1, 1], (0, 0), true, [4, 5]),
            ([1, 1], [2, 2], (0, 0), false, [5, 6]),
        ];
        for (kernel, stride, (ph, pw), bias, [h, w]) in cases {
            let (cin, cout) = (3, 5);
            let conv = Conv2dConfig::new([cin, cout], kernel)
                .with_stride(stride)
                .with_padding(PaddingConfig2d::Explicit(ph, pw, ph, pw))
                .with_bias(bias)
                .init(&dev);
            let x0 = Tensor::<4>::random([17, cin, h, w], Distribution::Normal(0.0, 1.0), &dev);
            assert!(applies(&conv, &x0.clone().require_grad()));
            let what = format!("kernel {kernel:?} stride {stride:?} pad {ph}x{pw} on {h}x{w}");
            assert_matches_burn(&conv, &x0, &|conv, x| forward(conv, x), &what);
        }
    }

    /// A 1x1 layer as the heads build it (`Valid` padding, a bias) takes this path and trains as
    /// burn's `Conv2d`.
    #[test]
    fn a_head_layer_equals_burns_conv2d() {
        let dev = Device::flex().autodiff();
        dev.seed(8);
        let conv = Conv2dConfig::new([6, 4], [1, 1]).init(&dev);
        let x0 = Tensor::<4>::random([3, 6, 4, 5], Distribution::Normal(0.0, 1.0), &dev);
        assert!(applies(&conv, &x0.clone().require_grad()));
        assert_matches_burn(&conv, &x0, &|conv, x| forward(conv, x), "1x1 head layer");
    }

    /// The gradients are the same bit for bit on one thread and on three, with more images than
    /// the weight gradient has shares.
    #[test]
    fn gradients_do_not_depend_on_the_thread_count() {
        let s = ConvShape {
            images: 19,
            cin: 3,
            cout: 4,
            g: Geometry::new([6, 5], [3, 3], [1, 1], [1, 1]),
        };
        let wave =
            |len: usize, f: f32| -> Vec<f32> { (0..len).map(|i| (i as f32 * f).sin()).collect() };
        let x = wave(s.images * s.cin * 30, 0.37);
        let w = wave(s.cout * s.k(), 0.91);
        let dy = wave(s.images * s.cout * s.p(), 0.13);
        let on = |threads: usize| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap()
                .install(|| {
                    (
                        forward_values(&x, &w, &s),
                        backward_values(&dy, &x, &w, &s, true),
                    )
                })
        };
        let (one, three) = (on(1), on(3));
        assert_eq!(one.0, three.0);
        assert_eq!(one.1 .0, three.1 .0);
        assert_eq!(one.1 .1, three.1 .1);
        assert!(one.1 .1.iter().any(|&v| v != 0.0));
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
        let mut back = vec![0.0; x.len()];
        col2im_add(&c, &g, &mut back);
        let lhs: f64 = back.iter().zip(&x).map(|(a, b)| (a * b) as f64).sum();
        let rhs: f64 = c.iter().zip(&cols).map(|(a, b)| (a * b) as f64).sum();
        assert_eq!(lhs, rhs);
        // plane 1, tap (ty 2, tx 0), output (oy 1, ox 1) reads input (1*2+2-1, 1+0-1) = (3, 0)
        let [_, wo] = g.output;
        assert_eq!(cols[(taps + 6) * p + wo + 1], x[20 + 3 * 4]);
        // tap (0, 0) at output (0, 0) reads the padding
        assert_eq!(cols[0], 0.0);
    }

    /// Columns written into a reused buffer full of stale values equal a direct per-element
    /// definition (zero where a tap reads the padding), on strided, padded and unpadded
    /// geometries, a 5x3 filter and a plane smaller than the filter's reach.
    #[test]
    fn im2col_into_a_used_buffer_equals_the_definition() {
        let cases = [
            (
                [7usize, 6usize],
                [3usize, 3usize],
                [2usize, 2usize],
                [1usize, 1usize],
            ),
            ([6, 5], [3, 3], [1, 1], [1, 1]),
            ([5, 8], [5, 3], [1, 2], [2, 1]),
            ([4, 4], [3, 3], [1, 1], [0, 0]),
            ([2, 1], [3, 3], [2, 2], [1, 1]),
        ];
        for (input, kernel, stride, padding) in cases {
            let g = Geometry::new(input, kernel, stride, padding);
            let planes = 3;
            let x: Vec<f32> = (0..planes * g.input_len())
                .map(|i| i as f32 + 0.5)
                .collect();
            let (taps, p) = (kernel[0] * kernel[1], g.output_len());
            let mut want = vec![0.0f32; planes * taps * p];
            for c in 0..planes {
                for (ty, tx) in (0..kernel[0]).flat_map(|a| (0..kernel[1]).map(move |b| (a, b))) {
                    for (oy, ox) in
                        (0..g.output[0]).flat_map(|a| (0..g.output[1]).map(move |b| (a, b)))
                    {
                        let iy = (oy * stride[0] + ty) as i64 - padding[0] as i64;
                        let ix = (ox * stride[1] + tx) as i64 - padding[1] as i64;
                        if iy >= 0
                            && ix >= 0
                            && (iy as usize) < input[0]
                            && (ix as usize) < input[1]
                        {
                            let v = x[c * g.input_len() + iy as usize * input[1] + ix as usize];
                            want[(c * taps + ty * kernel[1] + tx) * p + oy * g.output[1] + ox] = v;
                        }
                    }
                }
            }
            let mut cols = vec![f32::NAN; want.len() + 7];
            im2col_into(&x, &g, &mut cols);
            assert_eq!(cols, want, "{input:?} {kernel:?} {stride:?} {padding:?}");
        }
    }
}
