//! Folding: the stacked feature map `[N, C, 2h, w]` (left eye on top, right eye below) becomes
//! `[N, 2C, h, w]`: the top half's channels first, then the bottom half's. Every layer after the
//! fold sees both eyes at the same position, which is what lets the heads regress disparity.

use burn::tensor::Tensor;

/// Fold a stacked map into channels. Panics if the height is odd (the network's geometry
/// guarantees an even height at the fold point; see `Preset::fold_stride`).
pub fn fold(x: Tensor<4>) -> Tensor<4> {
    let [_, _, h2, _] = x.dims();
    assert!(h2 % 2 == 0, "fold needs an even map height, got {h2}");
    let h = h2 / 2;
    let top = x.clone().narrow(2, 0, h);
    let bottom = x.narrow(2, h, h);
    Tensor::cat(vec![top, bottom], 1)
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::{Device, TensorData};

    #[test]
    fn fold_moves_the_bottom_half_into_channels() {
        // [1, 2, 4, 3]: value = 100*c + 10*y + x, so every element says where it came from.
        let (c, h, w) = (2usize, 4usize, 3usize);
        let mut v = Vec::new();
        for ci in 0..c {
            for y in 0..h {
                for x in 0..w {
                    v.push((100 * ci + 10 * y + x) as f32);
                }
            }
        }
        let t = Tensor::<4>::from_data(TensorData::new(v, [1, c, h, w]), &Device::flex());
        let f = fold(t);
        assert_eq!(f.dims(), [1, 4, 2, 3]);
        let out: Vec<f32> = f.into_data().try_to_vec::<f32>().unwrap();
        // Channel k < C: left eye (rows 0..h/2) of channel k; channel C + k: right eye of k.
        for k in 0..4 {
            for y in 0..2 {
                for x in 0..3 {
                    let (src_c, src_y) = if k < 2 { (k, y) } else { (k - 2, y + 2) };
                    let want = (100 * src_c + 10 * src_y + x) as f32;
                    assert_eq!(out[k * 6 + y * 3 + x], want, "channel {k} row {y} col {x}");
                }
            }
        }
    }
}
