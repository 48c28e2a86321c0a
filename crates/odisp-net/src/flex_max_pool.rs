//! Max-pooling (no padding, no dilation, floor or ceiling mode) as a kernel pair on burn's CPU
//! backend (flex).
//!
//! burn flex pools through a generic 3-D loop that computes each window's bounds per output and
//! keeps `i64` indices; on od320's first pool (`[16, 64, 160, 160]`) that was about a tenth of a
//! training step (`cargo run --release -p odisp-net --example layer_costs`). Here each image's
//! channel plane is pooled on its own (in parallel over planes), with `u32` positions inside the
//! plane kept only where a backward pass will read them. The result is burn's: the same output
//! size (PyTorch's ceiling rule: a last window that would start past the input is dropped), the
//! first maximum of a window in row-major order, and NaN winning; the gradient goes to that one
//! position. The unit tests compare output and gradient with burn's `MaxPool2d`.
//!
//! [`MaxPoolOps`] is implemented for `Flex` (inference: values only) and `Autodiff<Flex>`
//! (training: values, positions and a backward step). [`forward`] uses it for `f32` tensors on
//! flex devices and falls back to burn's layer everywhere else.

use std::sync::Arc;

use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::flex::FlexTensor;
use burn::backend::tensor::FloatTensor;
use burn::backend::{backend_extension, Autodiff, Backend, Flex, TensorMetadata};
use burn::nn::pool::MaxPool2d;
use burn::nn::PaddingConfig2d;
use burn::tensor::Tensor;
use rayon::prelude::*;

use crate::flex_tensor::{f32_values, from_values, on_flex_f32};

/// Max-pooling without padding or dilation as a backend operation.
#[backend_extension(Flex, Autodiff)]
pub trait MaxPoolOps: Backend {
    /// `x` `[N, C, H, W]` pooled with windows `kernel` `[kh, kw]` moved by `stride`.
    fn max_pool2d_unpadded(
        x: FloatTensor<Self>,
        kernel: [usize; 2],
        stride: [usize; 2],
        ceil_mode: bool,
    ) -> FloatTensor<Self>;
}

/// `pool` applied to `x`: this module's kernels for `f32` on flex devices when the layer has no
/// padding and no dilation, else burn's layer.
pub fn forward(pool: &MaxPool2d, x: Tensor<4>) -> Tensor<4> {
    let plain = matches!(pool.padding, PaddingConfig2d::Valid) && pool.dilation == [1, 1];
    if !(plain && on_flex_f32(&x, false)) {
        return pool.forward(x);
    }
    Tensor::from_dispatch(burn::backend::Dispatch::max_pool2d_unpadded(
        x.into_dispatch(),
        pool.kernel_size,
        pool.stride,
        pool.ceil_mode,
    ))
}

/// Output length along one axis, as burn (and PyTorch) count it without padding.
pub fn output_size(input: usize, kernel: usize, stride: usize, ceil_mode: bool) -> usize {
    if input < kernel {
        return usize::from(ceil_mode);
    }
    let span = input - kernel;
    if ceil_mode {
        let out = span.div_ceil(stride) + 1;
        if (out - 1) * stride >= input {
            out - 1
        } else {
            out
        }
    } else {
        span / stride + 1
    }
}

/// A pooling's geometry: input plane, output plane, window and step.
#[derive(Clone, Copy, Debug)]
pub struct Geometry {
    pub input: [usize; 2],
    pub output: [usize; 2],
    pub kernel: [usize; 2],
    pub stride: [usize; 2],
}

impl Geometry {
    pub fn new(input: [usize; 2], kernel: [usize; 2], stride: [usize; 2], ceil: bool) -> Self {
        let output = [
            output_size(input[0], kernel[0], stride[0], ceil),
            output_size(input[1], kernel[1], stride[1], ceil),
        ];
        Geometry {
            input,
            output,
            kernel,
            stride,
        }
    }

    fn input_len(&self) -> usize {
        self.input[0] * self.input[1]
    }

    fn output_len(&self) -> usize {
        self.output[0] * self.output[1]
    }
}

/// `(v, i)` where `v` beats `best` (greater, or NaN), else `(best, at)`: with bit masks, not a
/// branch, which the compiler would otherwise emit and the CPU mispredict on activations.
#[inline(always)]
fn select_if_better(v: f32, i: u32, best: f32, at: u32) -> (f32, u32) {
    let mask = ((v > best) | v.is_nan()) as u32;
    let mask = mask.wrapping_neg();
    let value = (v.to_bits() & mask) | (best.to_bits() & !mask);
    (f32::from_bits(value), (i & mask) | (at & !mask))
}

/// A row's columns q, q + sw, q + 2 sw, ... written to the start of phase q (`phases` holds
/// `sw` phases of `phase_len` slots). The stride-2 case (every pool of SqueezeNet) splits pairs
/// of columns with no index arithmetic, so that it vectorises; the general case is a strided copy
/// per phase.
#[inline(always)]
fn split_into_phases(row: &[f32], sw: usize, phase_len: usize, phases: &mut [f32]) {
    if sw == 2 {
        let (even, odd) = phases.split_at_mut(phase_len);
        let (pairs, tail) = row.as_chunks::<2>();
        for ((e, o), p) in even.iter_mut().zip(odd.iter_mut()).zip(pairs) {
            *e = p[0];
            *o = p[1];
        }
        if let [last] = tail {
            even[pairs.len()] = *last;
        }
    } else {
        for (q, phase) in phases.chunks_mut(phase_len).enumerate() {
            for (slot, &v) in phase.iter_mut().zip(row.iter().skip(q).step_by(sw)) {
                *slot = v;
            }
        }
    }
}

/// One plane pooled: each output's maximum, and with `positions` its position in the plane.
///
/// Rows first: each input row's maximum over each window's columns (and that column), then
/// each window's maximum over its rows of those, contiguous along the output row so that it
/// vectorises. Taking the first strictly greater value in both passes finds the first maximum in
/// row-major order, as burn does; a NaN replaces any value, so the last NaN wins, as in burn.
fn pool_plane(plane: &[f32], g: &Geometry, out: &mut [f32], positions: Option<&mut [u32]>) {
    let [h, w] = g.input;
    let [oh_n, ow_n] = g.output;
    let [kh, kw] = g.kernel;
    let [sh, sw] = g.stride;
    // Row pass: [h, ow_n] maxima and their columns. Each row is split into its `sw` phases
    // (columns q, q + sw, q + 2 sw, ...), padded with -inf (which never wins), so that a window's
    // t-th column is one contiguous array shifted by t / sw and the pass vectorises.
    let phase_len = (ow_n + (kw - 1) / sw + 1).max(w.div_ceil(sw));
    // Every row writes the same leading slots of each phase, so the -inf padding after them is
    // laid once per plane.
    let mut phases = vec![f32::NEG_INFINITY; sw * phase_len];
    let mut row_max = vec![0.0f32; h * ow_n];
    let mut row_col = vec![0u32; h * ow_n];
    for r in 0..h {
        split_into_phases(&plane[r * w..(r + 1) * w], sw, phase_len, &mut phases);
        let maxima = &mut row_max[r * ow_n..(r + 1) * ow_n];
        let cols = &mut row_col[r * ow_n..(r + 1) * ow_n];
        maxima.copy_from_slice(&phases[..ow_n]);
        for (ow, c) in cols.iter_mut().enumerate() {
            *c = (ow * sw) as u32;
        }
        for t in 1..kw {
            let start = (t % sw) * phase_len + t / sw;
            let candidates = &phases[start..start + ow_n];
            for (ow, ((m, c), &v)) in maxima
                .iter_mut()
                .zip(cols.iter_mut())
                .zip(candidates)
                .enumerate()
            {
                (*m, *c) = select_if_better(v, (ow * sw + t) as u32, *m, *c);
            }
        }
    }
    // Column pass over each window's rows.
    let mut best_row = vec![0u32; ow_n];
    let mut positions = positions;
    for oh in 0..oh_n {
        let h0 = oh * sh;
        let h1 = (h0 + kh).min(h);
        let best = &mut out[oh * ow_n..(oh + 1) * ow_n];
        best.copy_from_slice(&row_max[h0 * ow_n..(h0 + 1) * ow_n]);
        best_row.fill(h0 as u32);
        for r in h0 + 1..h1 {
            let candidates = &row_max[r * ow_n..(r + 1) * ow_n];
            for ((b, at), &v) in best.iter_mut().zip(best_row.iter_mut()).zip(candidates) {
                (*b, *at) = select_if_better(v, r as u32, *b, *at);
            }
        }
        if let Some(p) = positions.as_deref_mut() {
            let p = &mut p[oh * ow_n..(oh + 1) * ow_n];
            for (ow, (slot, &r)) in p.iter_mut().zip(&best_row).enumerate() {
                *slot = r * w as u32 + row_col[r as usize * ow_n + ow];
            }
        }
    }
}

/// The forward kernel over `planes` planes: outputs, and positions when `keep_positions`.
pub fn forward_values(x: &[f32], g: &Geometry, keep_positions: bool) -> (Vec<f32>, Vec<u32>) {
    let planes = x.len() / g.input_len();
    let mut out = vec![0.0f32; planes * g.output_len()];
    let mut positions = vec![0u32; if keep_positions { out.len() } else { 0 }];
    if keep_positions {
        out.par_chunks_mut(g.output_len())
            .zip(positions.par_chunks_mut(g.output_len()))
            .zip(x.par_chunks(g.input_len()))
            .for_each(|((o, p), plane)| pool_plane(plane, g, o, Some(p)));
    } else {
        out.par_chunks_mut(g.output_len())
            .zip(x.par_chunks(g.input_len()))
            .for_each(|(o, plane)| pool_plane(plane, g, o, None));
    }
    (out, positions)
}

/// The backward kernel: each output's gradient added at its maximum's position.
pub fn backward_values(dy: &[f32], positions: &[u32], g: &Geometry) -> Vec<f32> {
    let planes = dy.len() / g.output_len();
    let mut dx = vec![0.0f32; planes * g.input_len()];
    dx.par_chunks_mut(g.input_len())
        .zip(dy.par_chunks(g.output_len()))
        .zip(positions.par_chunks(g.output_len()))
        .for_each(|((plane, grads), at)| {
            for (&d, &p) in grads.iter().zip(at) {
                plane[p as usize] += d;
            }
        });
    dx
}

/// `x`'s geometry and the shape of the pooled tensor.
fn geometry(
    x: &FlexTensor,
    kernel: [usize; 2],
    stride: [usize; 2],
    ceil: bool,
) -> (Geometry, Vec<usize>) {
    let shape = x.shape();
    assert_eq!(shape.len(), 4, "max-pooling input must be [N, C, H, W]");
    let g = Geometry::new([shape[2], shape[3]], kernel, stride, ceil);
    (g, vec![shape[0], shape[1], g.output[0], g.output[1]])
}

impl MaxPoolOps for Flex {
    fn max_pool2d_unpadded(
        x: FlexTensor,
        kernel: [usize; 2],
        stride: [usize; 2],
        ceil_mode: bool,
    ) -> FlexTensor {
        let (g, shape) = geometry(&x, kernel, stride, ceil_mode);
        let (out, _) = forward_values(&f32_values(&x), &g, false);
        from_values(out, &shape)
    }
}

/// The backward step registered with burn's autodiff graph.
#[derive(Debug)]
struct MaxPoolBackward;

impl Backward<Flex, 1> for MaxPoolBackward {
    /// The geometry, the input's shape and each output's position in its plane.
    type State = (Geometry, Vec<usize>, Arc<Vec<u32>>);

    fn backward(self, ops: Ops<Self::State, 1>, grads: &mut Gradients, _: &mut Checkpointer) {
        let [node_x] = ops.parents;
        let dy = grads.consume::<Flex>(&ops.node);
        let (g, in_shape, positions) = ops.state;
        if let Some(node) = node_x {
            let dx = backward_values(&f32_values(&dy), &positions, &g);
            grads.register::<Flex>(node.id, from_values(dx, &in_shape));
        }
    }
}

impl<C: CheckpointStrategy> MaxPoolOps for Autodiff<Flex, C> {
    fn max_pool2d_unpadded(
        x: FloatTensor<Self>,
        kernel: [usize; 2],
        stride: [usize; 2],
        ceil_mode: bool,
    ) -> FloatTensor<Self> {
        let node = x.node();
        let (g, shape) = geometry(x.primitive(), kernel, stride, ceil_mode);
        match MaxPoolBackward
            .prepare::<C>([node])
            .compute_bound()
            .stateful()
        {
            OpsKind::Tracked(prep) => {
                let (out, positions) = forward_values(&f32_values(x.primitive()), &g, true);
                let in_shape = x.primitive().shape().to_vec();
                let y = from_values(out, &shape);
                prep.finish((g, in_shape, Arc::new(positions)), y)
            }
            OpsKind::UnTracked(prep) => {
                let (out, _) = forward_values(&f32_values(x.primitive()), &g, false);
                prep.finish(from_values(out, &shape))
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::nn::pool::MaxPool2dConfig;
    use burn::tensor::Device;
    use burn::tensor::TensorData;

    fn flat(t: Tensor<4>) -> Vec<f32> {
        let n = t.dims().iter().product::<usize>();
        t.reshape([n]).into_data().try_to_vec::<f32>().unwrap()
    }

    /// Output and input gradient equal burn's `MaxPool2d` (odd and even planes, ceiling and
    /// floor, 3/2 and 2/2 windows), with ties (ReLU-like zeros) and a NaN in the input.
    #[test]
    fn equals_burns_max_pool() {
        let dev = Device::flex().autodiff();
        for (h, w) in [(9usize, 8usize), (10, 7), (3, 5)] {
            for (k, s, ceil) in [(3usize, 2usize, true), (3, 2, false), (2, 2, true)] {
                let pool = MaxPool2dConfig::new([k, k])
                    .with_strides([s, s])
                    .with_ceil_mode(ceil)
                    .init();
                let (n, c) = (2usize, 3usize);
                let len = n * c * h * w;
                let x: Vec<f32> = (0..len)
                    .map(|i| ((i * 7919 % 23) as f32 - 9.0).max(0.0))
                    .collect();
                let mut results = Vec::new();
                for ours in [false, true] {
                    let xt = Tensor::<4>::from_data(TensorData::new(x.clone(), [n, c, h, w]), &dev)
                        .require_grad();
                    let y = if ours {
                        forward(&pool, xt.clone())
                    } else {
                        pool.forward(xt.clone())
                    };
                    let dims = y.dims();
                    let up: Vec<f32> = (0..dims.iter().product::<usize>())
                        .map(|i| (i % 7) as f32 - 2.5)
                        .collect();
                    let up = Tensor::<4>::from_data(TensorData::new(up, dims), &dev);
                    let grads = (y.clone() * up).sum().backward();
                    results.push((dims, flat(y.detach()), flat(xt.grad(&grads).unwrap())));
                }
                let what = format!("{h}x{w} pool {k}/{s} ceil {ceil}");
                assert_eq!(results[0].0, results[1].0, "{what}: shape");
                assert_eq!(results[0].1, results[1].1, "{what}: output");
                assert_eq!(results[0].2, results[1].2, "{what}: gradient");
            }
        }
    }

    #[test]
    fn inference_on_flex_equals_burns_and_nan_wins() {
        let dev = Device::flex();
        let pool = MaxPool2dConfig::new([3, 3])
            .with_strides([2, 2])
            .with_ceil_mode(true)
            .init();
        let mut x: Vec<f32> = (0..2 * 11 * 6).map(|i| (i * 31 % 17) as f32).collect();
        x[14] = f32::NAN;
        let xt = Tensor::<4>::from_data(TensorData::new(x, [1, 2, 11, 6]), &dev);
        let a = flat(forward(&pool, xt.clone()));
        let b = flat(pool.forward(xt));
        assert_eq!(a.len(), b.len());
        assert!(a[0].is_nan() && b[0].is_nan());
        let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&a), bits(&b));
    }

    #[test]
    fn output_sizes_follow_the_ceiling_rule() {
        // SqueezeNet 1.1's pools on od320: 160 -> 80 -> 40 -> 20, and on odd inputs.
        assert_eq!(output_size(160, 3, 2, true), 80);
        assert_eq!(output_size(80, 3, 2, true), 40);
        assert_eq!(output_size(40, 3, 2, true), 20);
        assert_eq!(output_size(9, 3, 2, true), 4);
        assert_eq!(output_size(10, 3, 2, true), 5);
        assert_eq!(output_size(10, 3, 2, false), 4);
        assert_eq!(output_size(5, 2, 2, true), 3);
        assert_eq!(output_size(2, 3, 2, true), 1);
        assert_eq!(output_size(2, 3, 2, false), 0);
    }
}
