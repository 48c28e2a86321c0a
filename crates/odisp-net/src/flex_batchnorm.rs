//! BatchNorm's training pass, with the ReLU that follows it, as one kernel pair on burn's CPU
//! backend (flex).
//!
//! Written from tensor ops (`batchnorm.rs`), the training pass is about a dozen full passes over
//! the activation forward and backward (subtract, square, scale, shift, ReLU, and their
//! gradients), each into a freshly allocated buffer; it was the largest single cost of a training
//! step (`cargo run --release -p odisp-net --example layer_costs`). Here it is three passes
//! forward (mean, variance, the normalised and rectified output) and two backward (the two
//! per-channel gradient sums, then the input gradient), over `[N, C, H*W]` in place, in parallel
//! over channels. The maths is the same function: batch mean and biased variance per channel,
//! `y = max(0, gamma * (x - mean) / sqrt(var + epsilon) + beta)`, and its exact gradient with
//! respect to `x`, `gamma` and `beta` (the unit tests compare both with the tensor-op version).
//!
//! It is a burn backend extension: [`BatchNormReluOps`] is implemented for `Flex` (the forward)
//! and for `Autodiff<Flex>` (the forward, and a backward step registered with burn's autodiff
//! graph). [`forward`] uses it only for `f32` tensors on an autodiff flex device; every other
//! device keeps the tensor-op version.

use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::flex::FlexTensor;
use burn::backend::tensor::FloatTensor;
use burn::backend::{backend_extension, Autodiff, AutodiffBackend, Backend, Flex, TensorMetadata};
use burn::tensor::Tensor;
use rayon::prelude::*;

use crate::flex_gemm::filled_in_parallel;
use crate::flex_tensor::{f32_values, from_values, on_flex_f32};

/// The fused training pass as a backend operation.
#[backend_extension(Flex, Autodiff)]
pub trait BatchNormReluOps: Backend {
    /// BatchNorm with batch statistics over `x` `[N, C, H, W]`, then ReLU when `relu`: returns
    /// the output and the batch mean and biased variance `[C]` (for the running statistics).
    fn batch_norm_relu_train(
        x: FloatTensor<Self>,
        gamma: FloatTensor<Self>,
        beta: FloatTensor<Self>,
        epsilon: f64,
        relu: bool,
    ) -> (FloatTensor<Self>, FloatTensor<Self>, FloatTensor<Self>);
}

/// Whether `x` lives on an autodiff flex device with `f32` values, where the fused pass runs.
pub fn applies(x: &Tensor<4>) -> bool {
    on_flex_f32(x, true)
}

/// The fused training pass on `x` (see [`applies`]): output, batch mean `[C]` and biased
/// batch variance `[C]` (the latter two detached).
pub fn forward(
    x: Tensor<4>,
    gamma: Tensor<1>,
    beta: Tensor<1>,
    epsilon: f64,
    relu: bool,
) -> (Tensor<4>, Tensor<1>, Tensor<1>) {
    let (y, mean, var) = burn::backend::Dispatch::batch_norm_relu_train(
        x.into_dispatch(),
        gamma.into_dispatch(),
        beta.into_dispatch(),
        epsilon,
        relu,
    );
    (
        Tensor::from_dispatch(y),
        Tensor::from_dispatch(mean),
        Tensor::from_dispatch(var),
    )
}

/// `[N, C, H*W]` of a 4-D shape.
fn ncs(shape: &[usize]) -> (usize, usize, usize) {
    assert_eq!(shape.len(), 4, "BatchNorm input must be [N, C, H, W]");
    (shape[0], shape[1], shape[2] * shape[3])
}

/// Sum of `f(v)` over the values `v` of `row`, accumulated in 16 `f32` lanes per block of 1,024
/// values and in `f64` across blocks, so that it vectorises and stays accurate over hundreds of
/// thousands of terms. The lanes are whole arrays of the slice (no index to bounds-check).
#[inline(always)]
fn lane_sum(row: &[f32], f: impl Fn(f32) -> f32) -> f64 {
    const LANES: usize = 16;
    let mut total = 0.0f64;
    for block in row.chunks(1024) {
        let (lanes, tail) = block.as_chunks::<LANES>();
        let mut acc = [0.0f32; LANES];
        for values in lanes {
            for l in 0..LANES {
                acc[l] += f(values[l]);
            }
        }
        let mut sum: f32 = acc.iter().sum();
        for &v in tail {
            sum += f(v);
        }
        total += sum as f64;
    }
    total
}

/// Per-channel `sum over (n, s) of f(channel, value)` over image n's plane of each channel.
fn channel_sums(
    x: &[f32],
    (n, c, s): (usize, usize, usize),
    f: impl Fn(usize, f32) -> f32 + Sync,
) -> Vec<f64> {
    (0..c)
        .into_par_iter()
        .map(|ch| {
            (0..n)
                .map(|img| {
                    let start = (img * c + ch) * s;
                    lane_sum(&x[start..start + s], |v| f(ch, v))
                })
                .sum()
        })
        .collect()
}

/// The forward kernel: `(y, mean, biased variance)`.
pub fn forward_values(
    x: &[f32],
    dims: (usize, usize, usize),
    gamma: &[f32],
    beta: &[f32],
    epsilon: f64,
    relu: bool,
) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
    let (_, c, s) = dims;
    let m = (x.len() / c) as f64;
    let mean: Vec<f32> = channel_sums(x, dims, |_, v| v)
        .into_iter()
        .map(|t| (t / m) as f32)
        .collect();
    let var: Vec<f32> = channel_sums(x, dims, |ch, v| {
        let d = v - mean[ch];
        d * d
    })
    .into_iter()
    .map(|t| (t / m) as f32)
    .collect();
    let scale: Vec<f32> = (0..c)
        .map(|ch| gamma[ch] / (var[ch] as f64 + epsilon).sqrt() as f32)
        .collect();
    // every value is written below, so the buffer is not zero-filled first
    let y = filled_in_parallel(x.len(), s.max(1), |plane, out| {
        let ch = plane % c;
        let inp = &x[plane * s..(plane + 1) * s];
        let (k, mu, b) = (scale[ch], mean[ch], beta[ch]);
        if relu {
            for (o, &v) in out.iter_mut().zip(inp) {
                o.write(((v - mu) * k + b).max(0.0));
            }
        } else {
            for (o, &v) in out.iter_mut().zip(inp) {
                o.write((v - mu) * k + b);
            }
        }
    });
    (y, mean, var)
}

/// What the backward kernel needs from the forward pass.
#[derive(Clone, Debug)]
pub struct Saved {
    x: FlexTensor,
    /// The output, whose sign is the ReLU's mask (only read when `relu`).
    y: FlexTensor,
    mean: Vec<f32>,
    var: Vec<f32>,
    gamma: Vec<f32>,
    epsilon: f64,
    relu: bool,
}

/// The backward kernel: gradients with respect to `x`, `gamma` and `beta`, from the output's
/// gradient `dy`; `want_dx` false skips the input gradient (an input that needs none).
pub fn backward_values(
    dy: &[f32],
    x: &[f32],
    y: &[f32],
    dims: (usize, usize, usize),
    saved: (&[f32], &[f32], &[f32], f64, bool),
    want_dx: bool,
) -> (Option<Vec<f32>>, Vec<f32>, Vec<f32>) {
    let (mean, var, gamma, epsilon, relu) = saved;
    let (n, c, s) = dims;
    let m = (x.len() / c) as f64;
    let inv_std: Vec<f32> = var
        .iter()
        .map(|&v| (1.0 / (v as f64 + epsilon).sqrt()) as f32)
        .collect();
    // Per channel: the sums of the gradient reaching BatchNorm's output (through the ReLU's mask
    // where there is one), and of that gradient times the normalised input, in one pass.
    let sums: Vec<(f64, f64)> = (0..c)
        .into_par_iter()
        .map(|ch| {
            let (mu, is) = (mean[ch], inv_std[ch]);
            let mut total = (0.0f64, 0.0f64);
            for img in 0..n {
                let at = (img * c + ch) * s;
                let rows = (&dy[at..at + s], &x[at..at + s], &y[at..at + s]);
                let (g, gx) = masked_sums(rows, mu, is, relu);
                total.0 += g;
                total.1 += gx;
            }
            total
        })
        .collect();
    let dx = want_dx.then(|| {
        filled_in_parallel(x.len(), s.max(1), |plane, out| {
            let ch = plane % c;
            let at = plane * s;
            let (mu, is) = (mean[ch], inv_std[ch]);
            let k = gamma[ch] * is;
            let mean_g = (sums[ch].0 / m) as f32;
            let mean_gx = (sums[ch].1 / m) as f32;
            let rows = dy[at..at + s]
                .iter()
                .zip(&x[at..at + s])
                .zip(&y[at..at + s]);
            for (o, ((&d, &v), &z)) in out.iter_mut().zip(rows) {
                let g = if relu { through_relu::<true>(d, z) } else { d };
                o.write(k * (g - mean_g - (v - mu) * is * mean_gx));
            }
        })
    });
    (
        dx,
        sums.iter().map(|t| t.1 as f32).collect(),
        sums.iter().map(|t| t.0 as f32).collect(),
    )
}

/// Over one row: `(sum of g, sum of g * (x - mu) * is)` with `g` the output gradient masked by
/// the ReLU, in 16 `f32` lanes per block of 1,024 values and `f64` across blocks.
fn masked_sums(rows: (&[f32], &[f32], &[f32]), mu: f32, is: f32, relu: bool) -> (f64, f64) {
    if relu {
        masked_sums_of::<true>(rows, mu, is)
    } else {
        masked_sums_of::<false>(rows, mu, is)
    }
}

/// The gradient `d` through the ReLU whose output is `z`: `0` where `z <= 0`, else `d`, picked
/// with a bit mask rather than a branch (a branch on the sign of activations is mispredicted
/// half the time, and it keeps the lanes below from vectorising).
#[inline(always)]
fn through_relu<const RELU: bool>(d: f32, z: f32) -> f32 {
    if RELU {
        f32::from_bits(d.to_bits() & ((z <= 0.0) as u32).wrapping_sub(1))
    } else {
        d
    }
}

/// [`masked_sums`] for one setting of the ReLU. The two sums run as two loops over each block
/// (the block stays in L1): written as one, the compiler pairs lanes of the two accumulators into
/// shuffled scalar code.
#[inline(always)]
fn masked_sums_of<const RELU: bool>(
    (dy, x, y): (&[f32], &[f32], &[f32]),
    mu: f32,
    is: f32,
) -> (f64, f64) {
    const LANES: usize = 16;
    let mut total = (0.0f64, 0.0f64);
    for ((d, v), z) in dy.chunks(1024).zip(x.chunks(1024)).zip(y.chunks(1024)) {
        let (d_lanes, d_tail) = d.as_chunks::<LANES>();
        let (v_lanes, _) = v.as_chunks::<LANES>();
        let (z_lanes, _) = z.as_chunks::<LANES>();
        let mut acc_g = [0.0f32; LANES];
        for (d, z) in d_lanes.iter().zip(z_lanes) {
            for l in 0..LANES {
                acc_g[l] += through_relu::<RELU>(d[l], z[l]);
            }
        }
        let mut acc_gx = [0.0f32; LANES];
        for ((d, v), z) in d_lanes.iter().zip(v_lanes).zip(z_lanes) {
            for l in 0..LANES {
                acc_gx[l] += through_relu::<RELU>(d[l], z[l]) * ((v[l] - mu) * is);
            }
        }
        let (mut bg, mut bgx): (f32, f32) = (acc_g.iter().sum(), acc_gx.iter().sum());
        for i in d.len() - d_tail.len()..d.len() {
            let g = through_relu::<RELU>(d[i], z[i]);
            bg += g;
            bgx += g * ((v[i] - mu) * is);
        }
        total.0 += bg as f64;
        total.1 += bgx as f64;
    }
    total
}

fn flex_forward(
    x: &FlexTensor,
    gamma: &FlexTensor,
    beta: &FlexTensor,
    epsilon: f64,
    relu: bool,
) -> (FlexTensor, FlexTensor, FlexTensor) {
    let shape = x.shape();
    let dims = ncs(&shape);
    let (y, mean, var) = forward_values(
        &f32_values(x),
        dims,
        &f32_values(gamma),
        &f32_values(beta),
        epsilon,
        relu,
    );
    (
        from_values(y, &shape),
        from_values(mean, &[dims.1]),
        from_values(var, &[dims.1]),
    )
}

impl BatchNormReluOps for Flex {
    fn batch_norm_relu_train(
        x: FlexTensor,
        gamma: FlexTensor,
        beta: FlexTensor,
        epsilon: f64,
        relu: bool,
    ) -> (FlexTensor, FlexTensor, FlexTensor) {
        flex_forward(&x, &gamma, &beta, epsilon, relu)
    }
}

/// The backward step registered with burn's autodiff graph.
#[derive(Debug)]
struct BatchNormReluBackward;

impl Backward<Flex, 3> for BatchNormReluBackward {
    type State = Saved;

    fn backward(self, ops: Ops<Saved, 3>, grads: &mut Gradients, _: &mut Checkpointer) {
        let [node_x, node_gamma, node_beta] = ops.parents;
        let dy = grads.consume::<Flex>(&ops.node);
        let st = ops.state;
        let shape = st.x.shape();
        let c = shape[1];
        let (dx, dgamma, dbeta) = backward_values(
            &f32_values(&dy),
            &f32_values(&st.x),
            &f32_values(&st.y),
            ncs(&shape),
            (&st.mean, &st.var, &st.gamma, st.epsilon, st.relu),
            node_x.is_some(),
        );
        if let (Some(node), Some(dx)) = (node_x, dx) {
            grads.register::<Flex>(node.id, from_values(dx, &shape));
        }
        if let Some(node) = node_gamma {
            grads.register::<Flex>(node.id, from_values(dgamma, &[c]));
        }
        if let Some(node) = node_beta {
            grads.register::<Flex>(node.id, from_values(dbeta, &[c]));
        }
    }
}

impl<C: CheckpointStrategy> BatchNormReluOps for Autodiff<Flex, C> {
    fn batch_norm_relu_train(
        x: FloatTensor<Self>,
        gamma: FloatTensor<Self>,
        beta: FloatTensor<Self>,
        epsilon: f64,
        relu: bool,
    ) -> (FloatTensor<Self>, FloatTensor<Self>, FloatTensor<Self>) {
        let nodes = [x.node(), gamma.node(), beta.node()];
        let (y, mean, var) = flex_forward(
            x.primitive(),
            gamma.primitive(),
            beta.primitive(),
            epsilon,
            relu,
        );
        let y = match BatchNormReluBackward
            .prepare::<C>(nodes)
            .compute_bound()
            .stateful()
        {
            OpsKind::Tracked(prep) => {
                let saved = Saved {
                    x: x.into_primitive(),
                    y: y.clone(),
                    mean: f32_values(&mean).into_owned(),
                    var: f32_values(&var).into_owned(),
                    gamma: f32_values(gamma.primitive()).into_owned(),
                    epsilon,
                    relu,
                };
                prep.finish(saved, y)
            }
            OpsKind::UnTracked(prep) => prep.finish(y),
        };
        (y, Self::from_inner(mean), Self::from_inner(var))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The sums written plainly, one branch per element: the reference the masked, two-loop
    /// form must match bit for bit (same lanes, same order of additions).
    fn branchy_sums(dy: &[f32], x: &[f32], y: &[f32], mu: f32, is: f32, relu: bool) -> (f64, f64) {
        let mut total = (0.0f64, 0.0f64);
        for ((d, v), z) in dy.chunks(1024).zip(x.chunks(1024)).zip(y.chunks(1024)) {
            let (mut acc_g, mut acc_gx) = ([0.0f32; 16], [0.0f32; 16]);
            let whole = d.len() / 16 * 16;
            for i in 0..whole {
                let g = if relu && z[i] <= 0.0 { 0.0 } else { d[i] };
                acc_g[i % 16] += g;
                acc_gx[i % 16] += g * ((v[i] - mu) * is);
            }
            let (mut bg, mut bgx): (f32, f32) = (acc_g.iter().sum(), acc_gx.iter().sum());
            for i in whole..d.len() {
                let g = if relu && z[i] <= 0.0 { 0.0 } else { d[i] };
                bg += g;
                bgx += g * ((v[i] - mu) * is);
            }
            total.0 += bg as f64;
            total.1 += bgx as f64;
        }
        total
    }

    /// Over lengths with and without a partial block and a lane tail, and outputs that are
    /// positive, negative, zero, negative zero and NaN (which passes the gradient, as `z <= 0`
    /// is false for it).
    #[test]
    fn masked_sums_equal_the_branchy_reference_bit_for_bit() {
        let specials = [0.0f32, -0.0, f32::NAN, 1.5, -2.0];
        for len in [1usize, 15, 16, 17, 1024, 1025, 2100, 3 * 1024 + 7] {
            let dy: Vec<f32> = (0..len)
                .map(|i| ((i * 7919 % 211) as f32 - 105.0) / 37.0)
                .collect();
            let x: Vec<f32> = (0..len).map(|i| (i * 104729 % 97) as f32 / 13.0).collect();
            let y: Vec<f32> = (0..len)
                .map(|i| match i % 7 {
                    0..=4 => specials[i % 5],
                    _ => (i * 31 % 19) as f32 - 9.0,
                })
                .collect();
            for relu in [true, false] {
                let want = branchy_sums(&dy, &x, &y, 0.7, 1.3, relu);
                let got = masked_sums((&dy, &x, &y), 0.7, 1.3, relu);
                assert_eq!(
                    want.0.to_bits(),
                    got.0.to_bits(),
                    "len {len} relu {relu}: sum of g"
                );
                assert_eq!(
                    want.1.to_bits(),
                    got.1.to_bits(),
                    "len {len} relu {relu}: sum of g x"
                );
            }
        }
    }
}
