//! A 2-D convolution's geometry (input and output sizes, filter, stride, zero padding) and the
//! walk over its filter taps that the CPU convolution kernels (`flex_depthwise`, `flex_conv`)
//! share: for each tap, the output rows and the contiguous run of output columns whose input
//! sample lies inside the input (the padding is never read).

use burn::nn::conv::Conv2d;
use burn::nn::PaddingConfig2d;
use burn::tensor::Tensor;

/// `conv`'s padding `[top, left]` when it is explicit and the same on both sides of each axis,
/// the only padding the kernels take.
pub(crate) fn symmetric_padding(conv: &Conv2d) -> Option<[usize; 2]> {
    match conv.padding {
        PaddingConfig2d::Explicit(t, l, b, r) if t == b && l == r => Some([t, l]),
        _ => None,
    }
}

/// `y` plus `conv`'s bias, if it has one (the kernels convolve without it).
pub(crate) fn add_bias(conv: &Conv2d, y: Tensor<4>) -> Tensor<4> {
    match &conv.bias {
        Some(b) => {
            let c = b.dims()[0];
            y + b.val().reshape([1, c, 1, 1])
        }
        None => y,
    }
}

/// A convolution's geometry along the two spatial axes.
#[derive(Clone, Copy, Debug)]
pub struct Geometry {
    pub input: [usize; 2],
    pub output: [usize; 2],
    pub kernel: [usize; 2],
    pub stride: [usize; 2],
    pub padding: [usize; 2],
}

impl Geometry {
    pub fn new(
        input: [usize; 2],
        kernel: [usize; 2],
        stride: [usize; 2],
        padding: [usize; 2],
    ) -> Self {
        let out = |i: usize| (input[i] + 2 * padding[i] - kernel[i]) / stride[i] + 1;
        Geometry {
            input,
            output: [out(0), out(1)],
            kernel,
            stride,
            padding,
        }
    }

    /// Outputs `o` along axis `axis` whose tap `t` falls inside the input: `o * s + t - p` in
    /// `0..input`.
    pub(crate) fn valid(&self, axis: usize, t: usize) -> std::ops::Range<usize> {
        let (s, p, n) = (self.stride[axis], self.padding[axis], self.input[axis]);
        let first = p.saturating_sub(t).div_ceil(s);
        let last = if n + p > t {
            (n + p - t - 1) / s + 1
        } else {
            0
        };
        first..last.min(self.output[axis]).max(first)
    }

    pub(crate) fn input_len(&self) -> usize {
        self.input[0] * self.input[1]
    }

    pub(crate) fn output_len(&self) -> usize {
        self.output[0] * self.output[1]
    }
}

/// For every tap `(ty, tx)` and every output `(oy, ox)` it reaches inside the input, call
/// `f(tap, output index, input index)` along contiguous output rows.
#[inline(always)]
pub(crate) fn for_each_tap(
    g: &Geometry,
    mut f: impl FnMut(usize, std::ops::Range<usize>, usize, usize),
) {
    let [kh, kw] = g.kernel;
    let [sh, sw] = g.stride;
    let [ph, pw] = g.padding;
    for ty in 0..kh {
        for tx in 0..kw {
            let cols = g.valid(1, tx);
            if cols.is_empty() {
                continue;
            }
            for oy in g.valid(0, ty) {
                let iy = oy * sh + ty - ph;
                let first_input = iy * g.input[1] + cols.start * sw + tx - pw;
                f(ty * kw + tx, cols.clone(), oy * g.output[1], first_input);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn valid_ranges_keep_taps_inside_the_input() {
        let g = Geometry::new([5, 5], [3, 3], [2, 2], [1, 1]);
        assert_eq!(g.output, [3, 3]);
        // tap 0 reaches input -1 from output 0: outputs 1..3 only
        assert_eq!(g.valid(0, 0), 1..3);
        assert_eq!(g.valid(0, 1), 0..3);
        assert_eq!(g.valid(0, 2), 0..2);
        let tiny = Geometry::new([1, 2], [3, 3], [2, 2], [1, 1]);
        assert_eq!(tiny.output, [1, 1]);
        assert_eq!(tiny.valid(0, 0), 1..1);
        assert_eq!(tiny.valid(0, 1), 0..1);
    }
}
