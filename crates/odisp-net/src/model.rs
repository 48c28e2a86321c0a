//! The OD-SSD network: a SqueezeNet 1.1 base on the stacked image, folded into channels at the
//! preset's fold stride, SSD-lite extras down to a one-cell-high map, and separable heads that
//! regress `cx, cy, w, h, dx, dy` and class scores for six priors per cell.
//!
//! Geometry for `od320` (stacked input 3 x 320 x 320, eyes 320 x 160):
//! conv1 3x3/2 pad 1 -> 160, pool 3/2 ceil -> 80, fire2-3, pool -> 40 (stride 8), fire4-5 (256 ch),
//! **fold** -> [512, 20, 40] (head 0), pool -> 10x20, fire6-9 (256 ch, head 1), extras -> 5x10,
//! 3x5, 2x3, 1x2 (heads 2-5). `od640` folds at stride 16 instead: fire9's [256, 40, 40] map
//! becomes [512, 20, 40] as in the paper's Figure 3, then five extras.
//!
//! The forward pass returns the raw head outputs per map, NCHW, exactly what an exported ONNX
//! graph returns; [`odisp_ssd::raw`] turns them into per-prior scores and regressions.

use burn::module::{Module, Param};
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::nn::pool::{MaxPool2d, MaxPool2dConfig};
use burn::nn::{BatchNorm, BatchNormConfig, PaddingConfig2d};
use burn::tensor::activation::relu;
use burn::tensor::{Device, Tensor};
use odisp_ssd::Preset;

use crate::fold::fold;

/// What the network is built from: the preset's geometry and the number of object classes.
#[derive(Debug, Clone, PartialEq)]
pub struct NetConfig {
    pub preset: Preset,
    pub num_classes: usize,
    /// Priors per cell (6: two squares and aspect ratios 2, 1/2, 3, 1/3).
    pub anchors: usize,
    /// BatchNorm after every convolution (folded into the weights by [`OdSsd::fuse_batchnorm`]).
    pub batchnorm: bool,
}

impl NetConfig {
    pub fn new(preset: Preset, num_classes: usize) -> Self {
        NetConfig {
            preset,
            num_classes,
            anchors: 6,
            batchnorm: true,
        }
    }
}

/// Convolution, optional BatchNorm, optional ReLU.
#[derive(Module, Debug)]
pub struct ConvBn {
    pub conv: Conv2d,
    pub bn: Option<BatchNorm>,
    pub relu: bool,
}

impl ConvBn {
    #[allow(clippy::too_many_arguments)]
    fn new(
        cin: usize,
        cout: usize,
        k: usize,
        stride: usize,
        pad: usize,
        groups: usize,
        bn: bool,
        relu: bool,
        device: &Device,
    ) -> Self {
        let conv = Conv2dConfig::new([cin, cout], [k, k])
            .with_stride([stride, stride])
            .with_padding(PaddingConfig2d::Explicit(pad, pad, pad, pad))
            .with_groups(groups)
            .with_bias(!bn)
            .init(device);
        ConvBn {
            conv,
            bn: bn.then(|| BatchNormConfig::new(cout).init(device)),
            relu,
        }
    }

    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let y = self.conv_forward(x);
        match &self.bn {
            Some(bn) => crate::batchnorm::forward_relu(bn, y, self.relu),
            None if self.relu => relu(y),
            None => y,
        }
    }

    /// The convolution alone, on the fastest path for the device ([`convolve`]).
    pub fn conv_forward(&self, x: Tensor<4>) -> Tensor<4> {
        convolve(&self.conv, x)
    }

    /// Fold the BatchNorm's running statistics and affine parameters into the convolution:
    /// `w' = w * g / sqrt(var + eps)`, `b' = (b - mean) * g / sqrt(var + eps) + beta`.
    pub fn fuse_batchnorm(self) -> Self {
        let Some(bn) = self.bn else { return self };
        let conv = self.conv;
        let scale = bn.gamma.val() / (bn.running_var.value() + bn.epsilon).sqrt();
        let cout = scale.dims()[0];
        let w = conv.weight.val() * scale.clone().reshape([cout, 1, 1, 1]);
        let b0 = match &conv.bias {
            Some(b) => b.val(),
            None => Tensor::zeros([cout], &w.device()),
        };
        let b = (b0 - bn.running_mean.value()) * scale + bn.beta.val();
        ConvBn {
            conv: Conv2d {
                weight: Param::from_tensor(w),
                bias: Some(Param::from_tensor(b)),
                ..conv
            },
            bn: None,
            relu: self.relu,
        }
    }
}

/// `conv` applied to `x` on the fastest path for the device: in training on flex, odisp's
/// depthwise and dense kernels (`flex_depthwise`, `flex_conv`, the 1x1 layers included); on other
/// autodiff backends a matrix product for 1x1 layers (`pointwise`); burn's `Conv2d` otherwise.
pub fn convolve(conv: &Conv2d, x: Tensor<4>) -> Tensor<4> {
    if crate::flex_depthwise::applies(conv, &x) {
        crate::flex_depthwise::forward(conv, x)
    } else if crate::flex_conv::applies(conv, &x) {
        crate::flex_conv::forward(conv, x)
    } else {
        crate::pointwise::forward(conv, x)
    }
}

/// SqueezeNet's Fire module: 1x1 squeeze, then 1x1 and 3x3 expands concatenated.
#[derive(Module, Debug)]
pub struct Fire {
    pub squeeze: ConvBn,
    pub expand1: ConvBn,
    pub expand3: ConvBn,
}

impl Fire {
    fn new(cin: usize, s: usize, e1: usize, e3: usize, bn: bool, device: &Device) -> Self {
        Fire {
            squeeze: ConvBn::new(cin, s, 1, 1, 0, 1, bn, true, device),
            expand1: ConvBn::new(s, e1, 1, 1, 0, 1, bn, true, device),
            expand3: ConvBn::new(s, e3, 3, 1, 1, 1, bn, true, device),
        }
    }
    fn out_channels(&self) -> usize {
        self.expand1.conv.weight.dims()[0] + self.expand3.conv.weight.dims()[0]
    }
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let s = self.squeeze.forward(x);
        Tensor::cat(
            vec![self.expand1.forward(s.clone()), self.expand3.forward(s)],
            1,
        )
    }
    fn fuse_batchnorm(self) -> Self {
        Fire {
            squeeze: self.squeeze.fuse_batchnorm(),
            expand1: self.expand1.fuse_batchnorm(),
            expand3: self.expand3.fuse_batchnorm(),
        }
    }
}

/// SSD-lite extra layer: 1x1 reduce, depthwise 3x3 stride 2, 1x1 expand.
#[derive(Module, Debug)]
pub struct Extra {
    pub reduce: ConvBn,
    pub depthwise: ConvBn,
    pub pointwise: ConvBn,
}

impl Extra {
    fn new(cin: usize, cout: usize, bn: bool, device: &Device) -> Self {
        let mid = cout / 2;
        Extra {
            reduce: ConvBn::new(cin, mid, 1, 1, 0, 1, bn, true, device),
            depthwise: ConvBn::new(mid, mid, 3, 2, 1, mid, bn, true, device),
            pointwise: ConvBn::new(mid, cout, 1, 1, 0, 1, bn, true, device),
        }
    }
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        self.pointwise
            .forward(self.depthwise.forward(self.reduce.forward(x)))
    }
    fn fuse_batchnorm(self) -> Self {
        Extra {
            reduce: self.reduce.fuse_batchnorm(),
            depthwise: self.depthwise.fuse_batchnorm(),
            pointwise: self.pointwise.fuse_batchnorm(),
        }
    }
}

/// Separable head on one map: depthwise 3x3 (+BN, ReLU), then a 1x1 convolution, for the class
/// scores (`anchors * (classes + 1)` channels) and the regression (`anchors * 6`).
#[derive(Module, Debug)]
pub struct Head {
    pub conf_dw: ConvBn,
    pub conf: Conv2d,
    pub loc_dw: ConvBn,
    pub loc: Conv2d,
}

impl Head {
    fn new(cin: usize, anchors: usize, classes: usize, bn: bool, device: &Device) -> Self {
        let pw = |cout: usize| Conv2dConfig::new([cin, cout], [1, 1]).init(device);
        Head {
            conf_dw: ConvBn::new(cin, cin, 3, 1, 1, cin, bn, true, device),
            conf: pw(anchors * (classes + 1)),
            loc_dw: ConvBn::new(cin, cin, 3, 1, 1, cin, bn, true, device),
            loc: pw(anchors * 6),
        }
    }
    pub fn forward(&self, x: Tensor<4>) -> (Tensor<4>, Tensor<4>) {
        let c = convolve(&self.conf, self.conf_dw.forward(x.clone()));
        let l = convolve(&self.loc, self.loc_dw.forward(x));
        (c, l)
    }
    fn fuse_batchnorm(self) -> Self {
        Head {
            conf_dw: self.conf_dw.fuse_batchnorm(),
            conf: self.conf,
            loc_dw: self.loc_dw.fuse_batchnorm(),
            loc: self.loc,
        }
    }
}

/// Raw outputs of one head, NCHW: scores `[N, anchors*(classes+1), h, w]`, regression
/// `[N, anchors*6, h, w]`.
pub struct HeadOutput {
    pub conf: Tensor<4>,
    pub loc: Tensor<4>,
}

#[derive(Module, Debug)]
pub struct OdSsd {
    pub conv1: ConvBn,
    pub pool: MaxPool2d,
    /// fire2, fire3 (stride 4).
    pub fires_s4: Vec<Fire>,
    /// fire4, fire5 (stride 8).
    pub fires_s8: Vec<Fire>,
    /// fire6 .. fire9 (stride 16).
    pub fires_s16: Vec<Fire>,
    pub extras: Vec<Extra>,
    pub heads: Vec<Head>,
    /// Fold after the stride-8 stage (true) or after the stride-16 stage (false).
    pub fold_at_8: bool,
    pub num_classes: usize,
    pub anchors: usize,
}

impl OdSsd {
    pub fn new(cfg: &NetConfig, device: &Device) -> Self {
        let bn = cfg.batchnorm;
        let fold_at_8 = match cfg.preset.fold_stride {
            8 => true,
            16 => false,
            s => panic!("fold stride {s} is not supported (8 or 16)"),
        };
        let n_maps = cfg.preset.feature_maps().len();
        let conv1 = ConvBn::new(3, 64, 3, 2, 1, 1, bn, true, device);
        let pool = MaxPool2dConfig::new([3, 3])
            .with_strides([2, 2])
            .with_ceil_mode(true)
            .init();
        let fires_s4 = vec![
            Fire::new(64, 16, 64, 64, bn, device),
            Fire::new(128, 16, 64, 64, bn, device),
        ];
        let fires_s8 = vec![
            Fire::new(128, 32, 128, 128, bn, device),
            Fire::new(256, 32, 128, 128, bn, device),
        ];
        let mut map_channels = Vec::new();
        let c8 = 256;
        if fold_at_8 {
            map_channels.push(2 * c8);
        }
        let cin16 = if fold_at_8 { 2 * c8 } else { c8 };
        // fire8 and fire9 narrowed to 128 + 128 so that the map feeding the first head is 256
        // channels before folding (paper Figure 3).
        let fires_s16 = vec![
            Fire::new(cin16, 48, 192, 192, bn, device),
            Fire::new(384, 48, 192, 192, bn, device),
            Fire::new(384, 64, 128, 128, bn, device),
            Fire::new(256, 64, 128, 128, bn, device),
        ];
        let c16 = fires_s16[3].out_channels();
        map_channels.push(if fold_at_8 { c16 } else { 2 * c16 });
        let extra_out = [256usize, 256, 128, 128, 128, 128];
        let mut extras = Vec::new();
        while map_channels.len() < n_maps {
            let cin = *map_channels.last().expect("one map");
            let cout = extra_out[extras.len()];
            extras.push(Extra::new(cin, cout, bn, device));
            map_channels.push(cout);
        }
        let heads = map_channels
            .iter()
            .map(|&c| Head::new(c, cfg.anchors, cfg.num_classes, bn, device))
            .collect();
        OdSsd {
            conv1,
            pool,
            fires_s4,
            fires_s8,
            fires_s16,
            extras,
            heads,
            fold_at_8,
            num_classes: cfg.num_classes,
            anchors: cfg.anchors,
        }
    }

    /// The folded feature maps that feed the heads.
    pub fn feature_maps(&self, x: Tensor<4>) -> Vec<Tensor<4>> {
        let mut maps = Vec::with_capacity(self.heads.len());
        let mut x = crate::flex_max_pool::forward(&self.pool, self.conv1.forward(x));
        for f in &self.fires_s4 {
            x = f.forward(x);
        }
        x = crate::flex_max_pool::forward(&self.pool, x);
        for f in &self.fires_s8 {
            x = f.forward(x);
        }
        if self.fold_at_8 {
            x = fold(x);
            maps.push(x.clone());
        }
        x = crate::flex_max_pool::forward(&self.pool, x);
        for f in &self.fires_s16 {
            x = f.forward(x);
        }
        if !self.fold_at_8 {
            x = fold(x);
        }
        maps.push(x.clone());
        for e in &self.extras {
            x = e.forward(x);
            maps.push(x.clone());
        }
        maps
    }

    /// Input: the normalised stacked image `[N, 3, 2H, W]`. Output: raw head outputs per map.
    pub fn forward(&self, x: Tensor<4>) -> Vec<HeadOutput> {
        self.feature_maps(x)
            .into_iter()
            .zip(&self.heads)
            .map(|(m, h)| {
                let (conf, loc) = h.forward(m);
                HeadOutput { conf, loc }
            })
            .collect()
    }

    /// Set every head's class-score biases so that each prior starts with background probability
    /// `p` (the other classes share the rest equally).
    pub fn with_background_prior(mut self, p: f32) -> Self {
        let nc = self.num_classes + 1;
        let b0 = (p * (nc - 1) as f32 / (1.0 - p)).ln();
        for h in &mut self.heads {
            let Some(bias) = &h.conf.bias else { continue };
            let device = bias.val().device();
            let v: Vec<f32> = (0..self.anchors * nc)
                .map(|i| if i % nc == 0 { b0 } else { 0.0 })
                .collect();
            h.conf.bias = Some(Param::from_tensor(Tensor::from_data(
                burn::tensor::TensorData::new(v, [self.anchors * nc]),
                &device,
            )));
        }
        self
    }

    /// A copy for inference with every BatchNorm folded into its convolution.
    pub fn fuse_batchnorm(self) -> Self {
        let fuse_all = |v: Vec<Fire>| v.into_iter().map(Fire::fuse_batchnorm).collect();
        OdSsd {
            conv1: self.conv1.fuse_batchnorm(),
            pool: self.pool,
            fires_s4: fuse_all(self.fires_s4),
            fires_s8: fuse_all(self.fires_s8),
            fires_s16: fuse_all(self.fires_s16),
            extras: self.extras.into_iter().map(Extra::fuse_batchnorm).collect(),
            heads: self.heads.into_iter().map(Head::fuse_batchnorm).collect(),
            fold_at_8: self.fold_at_8,
            num_classes: self.num_classes,
            anchors: self.anchors,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::TensorData;

    fn input(preset: &Preset, n: usize) -> Tensor<4> {
        let (w, h) = (preset.eye_width as usize, 2 * preset.eye_height as usize);
        let v: Vec<f32> = (0..n * 3 * h * w)
            .map(|i| ((i * 7919) % 255) as f32 / 128.0 - 1.0)
            .collect();
        Tensor::from_data(TensorData::new(v, [n, 3, h, w]), &Device::flex())
    }

    #[test]
    fn od320_maps_match_the_preset_and_priors() {
        let preset = Preset::od320();
        let net = OdSsd::new(&NetConfig::new(preset.clone(), 4), &Device::flex());
        let out = net.forward(input(&preset, 1));
        let maps = preset.feature_maps();
        assert_eq!(out.len(), maps.len());
        for (o, &(h, w)) in out.iter().zip(&maps) {
            assert_eq!(o.conf.dims(), [1, 6 * 5, h as usize, w as usize]);
            assert_eq!(o.loc.dims(), [1, 36, h as usize, w as usize]);
        }
    }

    #[test]
    fn fused_batchnorm_gives_the_same_outputs() {
        let preset = Preset::od320();
        let device = Device::flex();
        let mut net = OdSsd::new(&NetConfig::new(preset.clone(), 2), &device);
        // Non-trivial running statistics so that the fold has something to fold.
        let set = |bn: &mut BatchNorm, k: f32| {
            let c = bn.gamma.dims()[0];
            let ramp = |a: f32, b: f32| {
                Tensor::<1>::from_data(
                    TensorData::new(
                        (0..c).map(|i| a + b * (i % 7) as f32).collect::<Vec<_>>(),
                        [c],
                    ),
                    &device,
                )
            };
            bn.running_mean.update(ramp(0.1 * k, 0.03));
            bn.running_var.update(ramp(0.5, 0.2));
            bn.gamma = Param::from_tensor(ramp(0.8, 0.05));
            bn.beta = Param::from_tensor(ramp(-0.1, 0.02));
        };
        set(net.conv1.bn.as_mut().unwrap(), 1.0);
        set(net.fires_s8[1].expand3.bn.as_mut().unwrap(), 2.0);
        set(net.heads[0].loc_dw.bn.as_mut().unwrap(), 3.0);
        let x = input(&preset, 1);
        let a = net.clone().forward(x.clone());
        let b = net.fuse_batchnorm().forward(x);
        for (oa, ob) in a.into_iter().zip(b) {
            for (ta, tb) in [(oa.conf, ob.conf), (oa.loc, ob.loc)] {
                let va: Vec<f32> = ta.into_data().try_to_vec::<f32>().unwrap();
                let vb: Vec<f32> = tb.into_data().try_to_vec::<f32>().unwrap();
                let worst = va
                    .iter()
                    .zip(&vb)
                    .map(|(p, q)| (p - q).abs() / (1.0 + p.abs()))
                    .fold(0f32, f32::max);
                assert!(worst < 1e-4, "fused differs by {worst}");
            }
        }
    }
}
