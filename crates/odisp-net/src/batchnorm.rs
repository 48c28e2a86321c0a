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
    if !(x.device().is_autodiff() && bn.training.is_enabled()) {
        return bn.forward(x);
    }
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

    let device = y.device();
    let mom = bn.momentum;
    let running_mean = bn.running_mean.value_sync().to_device(&device);
    let running_var = bn.running_var.value_sync().to_device(&device);
    bn.running_mean
        .update((running_mean * (1.0 - mom) + mean.detach().reshape([c]) * mom).detach());
    bn.running_var
        .update((running_var * (1.0 - mom) + var.detach().reshape([c]) * mom).detach());
    // burn keeps an update in a per-thread slot until the next read syncs it, and a saved record
    // takes the synced value: without this, every checkpoint's statistics would lag one step
    // behind its weights, and a resumed run would continue from statistics one update old.
    let _ = bn.running_mean.value_sync();
    let _ = bn.running_var.value_sync();
    y.reshape([n, c, h, w])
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
