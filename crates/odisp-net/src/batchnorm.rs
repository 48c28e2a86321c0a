//! BatchNorm's training pass written from reductions along contiguous axes.
//!
//! burn's `batch_norm_train` computes the batch statistics of `[N, C, H, W]` by swapping the
//! batch and channel axes and copying the whole activation into `[C, N*H*W]` (twice forward,
//! twice backward), then normalises with broadcasts over the 4-D tensor; on the CPU backend that
//! made BatchNorm the largest single cost of a training step, ahead of every convolution
//! (`cargo run --release -p odisp-net --example layer_costs`). Here the activation is viewed as
//! `[N, C, H*W]` (no copy), reduced over its last axis and then over the batch, and normalised
//! with one per-channel scale and shift, so autodiff differentiates the same function (mean and
//! biased variance of the batch, `gamma`, `beta`, `epsilon`) through cheap ops. The running
//! statistics are updated exactly as burn's `BatchNorm` does, and synced at once, so that a
//! checkpoint saves the statistics of its own step. `examples/training_ops.rs` measures
//! both and their difference (float rounding only).

use burn::nn::BatchNorm;
use burn::tensor::Tensor;

/// `bn` applied to `x` `[N, C, H, W]`: the training pass (batch statistics, running statistics
/// updated) where burn's own layer would take it (an autodiff device and a layer not frozen),
/// else burn's inference pass.
pub fn forward(bn: &BatchNorm, x: Tensor<4>) -> Tensor<4> {
    if !training(bn, &x) {
        return bn.forward(x);
    }
    composed(bn, x)
}

/// `bn` then, when `relu`, a ReLU: on an autodiff flex device the fused kernel pair of
/// [`crate::flex_batchnorm`], elsewhere [`forward`] and burn's ReLU.
pub fn forward_relu(bn: &BatchNorm, x: Tensor<4>, relu: bool) -> Tensor<4> {
    if training(bn, &x) && crate::flex_batchnorm::applies(&x) {
        let (y, mean, var) =
            crate::flex_batchnorm::forward(x, bn.gamma.val(), bn.beta.val(), bn.epsilon, relu);
        update_running(bn, mean, var);
        return y;
    }
    let y = forward(bn, x);
    if relu {
        burn::tensor::activation::relu(y)
    } else {
        y
    }
}

fn training(bn: &BatchNorm, x: &Tensor<4>) -> bool {
    x.device().is_autodiff() && bn.training.is_enabled()
}

/// The training pass from tensor ops (any device).
fn composed(bn: &BatchNorm, x: Tensor<4>) -> Tensor<4> {
    let [n, c, h, w] = x.dims();
    let m = (n * h * w) as f64;
    let x3 = x.reshape([n, c, h * w]);
    // [1, C, 1]: sums over the pixels of each image, then over the batch.
    let mean = x3.clone().sum_dim(2).sum_dim(0) / m;
    let centred = x3 - mean.clone();
    let var = (centred.clone() * centred.clone()).sum_dim(2).sum_dim(0) / m;
    let inv_std = (var.clone() + bn.epsilon).sqrt().recip();
    let scale = inv_std * bn.gamma.val().reshape([1, c, 1]);
    let y = centred * scale + bn.beta.val().reshape([1, c, 1]);
    update_running(bn, mean.reshape([c]), var.reshape([c]));
    y.reshape([n, c, h, w])
}

/// burn's running-statistics update with the batch mean and biased variance `[C]`.
fn update_running(bn: &BatchNorm, mean: Tensor<1>, var: Tensor<1>) {
    let device = mean.device();
    let mom = bn.momentum;
    let running_mean = bn.running_mean.value_sync().to_device(&device);
    let running_var = bn.running_var.value_sync().to_device(&device);
    bn.running_mean
        .update((running_mean * (1.0 - mom) + mean.detach() * mom).detach());
    bn.running_var
        .update((running_var * (1.0 - mom) + var.detach() * mom).detach());
    // burn keeps an update in a per-thread slot until the next read syncs it, and a saved record
    // takes the synced value: without this, every checkpoint's statistics would lag one step
    // behind its weights, and a resumed run would continue from statistics one update old.
    let _ = bn.running_mean.value_sync();
    let _ = bn.running_var.value_sync();
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::nn::BatchNormConfig;
    use burn::tensor::{Device, TensorData};

    fn values(t: Tensor<1>) -> Vec<f32> {
        t.into_data().try_to_vec::<f32>().unwrap()
    }

    fn close(a: &[f32], b: &[f32], what: &str) {
        assert_eq!(a.len(), b.len());
        for (i, (p, q)) in a.iter().zip(b).enumerate() {
            assert!(
                (p - q).abs() <= 1e-5 * (1.0 + p.abs()),
                "{what}[{i}]: {p} vs {q}"
            );
        }
    }

    /// Same output, input gradient, gamma and beta gradients and running statistics as burn's
    /// own training pass, on an input with a per-channel offset and a non-trivial gamma (burn's
    /// statistics read synced: its layer leaves the update in a per-thread slot).
    #[test]
    fn training_pass_equals_burns_batch_norm() {
        let dev = Device::flex().autodiff();
        let (n, c, h, w) = (3usize, 4usize, 5usize, 6usize);
        let x: Vec<f32> = (0..n * c * h * w)
            .map(|i| ((i * 7919 % 113) as f32 / 20.0) + (i / (h * w) % c) as f32 * 3.0)
            .collect();
        let up: Vec<f32> = (0..n * c * h * w)
            .map(|i| (i * 104729 % 97) as f32 / 50.0 - 1.0)
            .collect();
        let up = Tensor::<4>::from_data(TensorData::new(up, [n, c, h, w]), &dev);
        let mut results = Vec::new();
        for ours in [false, true] {
            let mut bn = BatchNormConfig::new(c).init(&dev);
            bn.gamma = burn::module::Param::from_tensor(Tensor::from_data(
                TensorData::new(vec![0.5f32, 1.5, -2.0, 1.0], [c]),
                &dev,
            ));
            let xt = Tensor::<4>::from_data(TensorData::new(x.clone(), [n, c, h, w]), &dev)
                .require_grad();
            let y = if ours {
                forward(&bn, xt.clone())
            } else {
                bn.forward(xt.clone())
            };
            let g = (y.clone() * up.clone()).sum().backward();
            let flat = |t: Tensor<4>| values(t.reshape([n * c * h * w]));
            results.push([
                flat(y.detach()),
                flat(xt.grad(&g).unwrap()),
                values(bn.gamma.grad(&g).unwrap()),
                values(bn.beta.grad(&g).unwrap()),
                values(bn.running_mean.value_sync()),
                values(bn.running_var.value_sync()),
            ]);
        }
        let names = [
            "output",
            "input grad",
            "gamma grad",
            "beta grad",
            "running mean",
            "running var",
        ];
        for (k, name) in names.iter().enumerate() {
            close(&results[0][k], &results[1][k], name);
        }
    }

    /// The fused flex kernel pair (BatchNorm and ReLU in one op) computes what the tensor-op
    /// pass and burn's ReLU compute: output, every gradient and the running statistics, with
    /// and without the ReLU, on an input where the ReLU zeroes more than a quarter of the values.
    #[test]
    fn the_fused_flex_pass_equals_the_tensor_op_pass() {
        let dev = Device::flex().autodiff();
        let (n, c, h, w) = (2usize, 3usize, 7usize, 9usize);
        let len = n * c * h * w;
        let x: Vec<f32> = (0..len)
            .map(|i| ((i * 7919 % 211) as f32 / 40.0) - 2.0 + (i / (h * w) % c) as f32)
            .collect();
        let up: Vec<f32> = (0..len)
            .map(|i| (i * 104729 % 89) as f32 / 40.0 - 1.0)
            .collect();
        let up = Tensor::<4>::from_data(TensorData::new(up, [n, c, h, w]), &dev);
        for relu in [false, true] {
            let mut results = Vec::new();
            for fused in [false, true] {
                let mut bn = BatchNormConfig::new(c).init(&dev);
                bn.gamma = burn::module::Param::from_tensor(Tensor::from_data(
                    TensorData::new(vec![0.5f32, 1.5, -2.0], [c]),
                    &dev,
                ));
                bn.beta = burn::module::Param::from_tensor(Tensor::from_data(
                    TensorData::new(vec![0.1f32, -0.3, 0.2], [c]),
                    &dev,
                ));
                let xt = Tensor::<4>::from_data(TensorData::new(x.clone(), [n, c, h, w]), &dev)
                    .require_grad();
                assert!(crate::flex_batchnorm::applies(&xt));
                let y = if fused {
                    forward_relu(&bn, xt.clone(), relu)
                } else {
                    let y = forward(&bn, xt.clone());
                    if relu {
                        burn::tensor::activation::relu(y)
                    } else {
                        y
                    }
                };
                let g = (y.clone() * up.clone()).sum().backward();
                let flat = |t: Tensor<4>| values(t.reshape([len]));
                results.push([
                    flat(y.detach()),
                    flat(xt.grad(&g).unwrap()),
                    values(bn.gamma.grad(&g).unwrap()),
                    values(bn.beta.grad(&g).unwrap()),
                    values(bn.running_mean.value()),
                    values(bn.running_var.value()),
                ]);
            }
            let zeros = results[1][0].iter().filter(|v| **v == 0.0).count();
            assert_eq!(zeros > len / 4, relu, "{zeros} of {len} outputs are 0");
            for (k, name) in [
                "output",
                "input grad",
                "gamma grad",
                "beta grad",
                "mean",
                "var",
            ]
            .iter()
            .enumerate()
            {
                close(
                    &results[0][k],
                    &results[1][k],
                    &format!("{name} (relu {relu})"),
                );
            }
        }
    }

    #[test]
    fn the_fused_pass_is_for_autodiff_flex_only() {
        let x = |dev: &Device| Tensor::<4>::zeros([1, 1, 2, 2], dev);
        assert!(crate::flex_batchnorm::applies(&x(
            &Device::flex().autodiff()
        )));
        assert!(!crate::flex_batchnorm::applies(&x(&Device::flex())));
    }

    /// The statistics are current right after the pass, as a saved record reads them (`value`,
    /// not `value_sync`): checkpoints hold the statistics of their own step.
    #[test]
    fn the_running_statistics_are_current_after_the_pass() {
        let dev = Device::flex().autodiff();
        let bn = BatchNormConfig::new(1).init(&dev);
        let x = Tensor::<4>::from_data(TensorData::new(vec![1.0f32, 5.0], [1, 1, 1, 2]), &dev);
        let _ = forward(&bn, x);
        // momentum 0.1: mean 0 -> 0.1 * 3, variance 1 -> 0.9 + 0.1 * 4 (biased)
        close(&values(bn.running_mean.value()), &[0.3], "running mean");
        close(&values(bn.running_var.value()), &[1.3], "running var");
    }

    #[test]
    fn without_autodiff_it_is_burns_inference_pass() {
        let dev = Device::flex();
        let bn = BatchNormConfig::new(2).init(&dev);
        let x = Tensor::<4>::from_data(
            TensorData::new(vec![1.0f32, 3.0, 5.0, 9.0], [1, 2, 1, 2]),
            &dev,
        );
        let a = values(forward(&bn, x.clone()).reshape([4]));
        let b = values(bn.forward(x).reshape([4]));
        close(&a, &b, "inference output");
    }
}
