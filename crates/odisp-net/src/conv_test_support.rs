//! What the convolution kernels' unit tests share (`flex_depthwise`, `flex_conv`): a layer run
//! both ways on one input, and every output and gradient compared.

use burn::nn::conv::Conv2d;
use burn::tensor::{Distribution, Tensor};

pub(crate) fn flat(t: Tensor<4>) -> Vec<f32> {
    let n = t.dims().iter().product::<usize>();
    t.reshape([n]).into_data().try_to_vec::<f32>().unwrap()
}

pub(crate) fn close(a: &[f32], b: &[f32], what: &str) {
    assert_eq!(a.len(), b.len(), "{what}: length");
    for (i, (p, q)) in a.iter().zip(b).enumerate() {
        assert!(
            (p - q).abs() <= 1e-5 * (1.0 + p.abs()),
            "{what}[{i}]: {p} vs {q}"
        );
    }
}

/// `a` and `b` within 1e-5 of the tensor's own scale (its largest magnitude): for sums over many
/// terms (a weight's gradient sums over the batch and every position), whose rounding grows with
/// their size and depends on the order the threads add them in, not on each element's size.
pub(crate) fn close_in_scale(a: &[f32], b: &[f32], what: &str) {
    assert_eq!(a.len(), b.len(), "{what}: length");
    let scale = a.iter().fold(0f32, |m, v| m.max(v.abs()));
    for (i, (p, q)) in a.iter().zip(b).enumerate() {
        assert!(
            (p - q).abs() <= 1e-5 * (1.0 + scale),
            "{what}[{i}]: {p} vs {q} (largest magnitude {scale})"
        );
    }
}

/// `ours` and burn's `Conv2d::forward` on `x0` give the same output and input gradient (within
/// 1e-5 relative) and the same weight and bias gradients (within 1e-5 of their scale,
/// [`close_in_scale`]) for a random upstream gradient.
pub(crate) fn assert_matches_burn(
    conv: &Conv2d,
    x0: &Tensor<4>,
    ours: &dyn Fn(&Conv2d, Tensor<4>) -> Tensor<4>,
    what: &str,
) {
    let dims = conv.forward(x0.clone()).dims();
    let up = Tensor::<4>::random(dims, Distribution::Normal(0.0, 1.0), &x0.device());
    let mut results = Vec::new();
    for mine in [false, true] {
        let x = x0.clone().detach().require_grad();
        let y = if mine {
            ours(conv, x.clone())
        } else {
            conv.forward(x.clone())
        };
        let grads = (y.clone() * up.clone()).sum().backward();
        let bias_grad = conv.bias.as_ref().map(|b| {
            b.grad(&grads)
                .unwrap()
                .into_data()
                .try_to_vec::<f32>()
                .unwrap()
        });
        results.push((
            y.dims(),
            flat(y.detach()),
            flat(x.grad(&grads).unwrap()),
            flat(conv.weight.grad(&grads).unwrap()),
            bias_grad,
        ));
    }
    assert_eq!(results[0].0, results[1].0, "{what}: shape");
    close(&results[0].1, &results[1].1, &format!("{what}: output"));
    close(&results[0].2, &results[1].2, &format!("{what}: input grad"));
    close_in_scale(
        &results[0].3,
        &results[1].3,
        &format!("{what}: weight grad"),
    );
    if let (Some(a), Some(b)) = (&results[0].4, &results[1].4) {
        close_in_scale(a, b, &format!("{what}: bias grad"));
    }
}
