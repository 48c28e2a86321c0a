//! Inference with burn: preprocess, forward, raw outputs to per-prior scores, decode + NMS, and
//! boxes and disparities mapped back to the input's own resolution.

use std::time::{Duration, Instant};

use burn::module::Module;
use burn::tensor::{Device, Tensor, TensorData};
use odisp_core::detection::Detection;
use odisp_core::flip;
use odisp_core::refine::{refine_detections, RefineConfig};
use odisp_core::stereo::StereoPair;
use odisp_ssd::input::prepare;
use odisp_ssd::raw::{heads_to_priors, RawMap};
use odisp_ssd::{decode_detections, DecodeConfig, Prior};

use crate::model::OdSsd;
use crate::modelfile::{Model, ModelMeta};

/// Time spent in each stage of one frame.
#[derive(Debug, Clone, Copy, Default)]
pub struct Timing {
    pub preprocess: Duration,
    pub inference: Duration,
    pub decode: Duration,
    /// Refining each detection's dx and dy by matching its box in the right eye (zero when off).
    pub refine: Duration,
}

impl Timing {
    pub fn total(&self) -> Duration {
        self.preprocess + self.inference + self.decode + self.refine
    }
}

/// Raw head outputs of one image: per map `(conf, loc)` NCHW without the batch axis.
pub type RawOutputs = Vec<(Vec<f32>, Vec<f32>)>;

/// Something that runs the network: prepared inputs in, raw head outputs out. Decoding is the
/// [`Detector`]'s, shared by every engine.
pub trait Engine: Send + Sync {
    /// Which backend, precision and threads, for reports.
    fn describe(&self) -> String;
    /// Forward prepared inputs (each `[3, 2H, W]`, see `odisp_ssd::input`).
    fn raw(&self, inputs: &[Vec<f32>]) -> Vec<RawOutputs>;
    /// The burn network, when this engine is burn.
    fn burn_net(&self) -> Option<&OdSsd> {
        None
    }
}

/// burn's engine (the default CPU backend flex, or whatever device the network lives on).
pub struct BurnEngine {
    net: OdSsd,
    device: Device,
    eye_width: usize,
    eye_height: usize,
}

impl Engine for BurnEngine {
    fn describe(&self) -> String {
        format!("burn {:?} FP32", self.device)
    }

    fn raw(&self, inputs: &[Vec<f32>]) -> Vec<RawOutputs> {
        let (w, h2) = (self.eye_width, 2 * self.eye_height);
        let n = inputs.len();
        let mut flat = Vec::with_capacity(n * 3 * h2 * w);
        for x in inputs {
            assert_eq!(x.len(), 3 * h2 * w, "prepared input size");
            flat.extend_from_slice(x);
        }
        let x = Tensor::<4>::from_data(TensorData::new(flat, [n, 3, h2, w]), &self.device);
        let outs = self.net.forward(x);
        let mut per_image: Vec<RawOutputs> = (0..n).map(|_| Vec::new()).collect();
        for o in outs {
            let conf: Vec<f32> = o.conf.into_data().try_to_vec::<f32>().expect("f32 scores");
            let loc: Vec<f32> = o
                .loc
                .into_data()
                .try_to_vec::<f32>()
                .expect("f32 regression");
            let (cs, ls) = (conf.len() / n, loc.len() / n);
            for (b, im) in per_image.iter_mut().enumerate() {
                im.push((
                    conf[b * cs..(b + 1) * cs].to_vec(),
                    loc[b * ls..(b + 1) * ls].to_vec(),
                ));
            }
        }
        per_image
    }

    fn burn_net(&self) -> Option<&OdSsd> {
        Some(&self.net)
    }
}

/// Lowest score each pass of the stereo flip keeps (the merged score has its own threshold): a
/// detection missing from a pass counts 0 there, so this bounds that error at half of it.
pub const FLIP_PASS_SCORE: f32 = 0.05;

pub struct Detector {
    pub meta: ModelMeta,
    engine: Box<dyn Engine>,
    priors: Vec<Prior>,
    pub decode: DecodeConfig,
    /// Refine each detection's dx and dy by matching its left box in the right eye
    /// (`odisp_core::refine`); `None` reports the network's own values.
    pub refine: Option<RefineConfig>,
    /// Also run the network on the pair's stereo mirror image and merge the two
    /// (`odisp_core::flip`): twice the inference, better calibrated scores.
    pub flip: bool,
}

impl Detector {
    /// Ready a model for inference: validation mode, BatchNorm folded into the convolutions.
    pub fn new(model: Model, device: Device) -> Self {
        let mut meta = model.meta;
        let mut net = model.net.valid();
        if meta.batchnorm {
            net = net.fuse_batchnorm();
            meta.batchnorm = false;
        }
        let net = net.to_device(&device);
        let engine = BurnEngine {
            net,
            device,
            eye_width: meta.preset.eye_width as usize,
            eye_height: meta.preset.eye_height as usize,
        };
        Detector::with_engine(meta, Box::new(engine))
    }

    /// A detector that shares a training network's weights (validation during training).
    pub fn from_training(meta: &ModelMeta, net: &OdSsd, device: Device) -> Self {
        let engine = BurnEngine {
            net: net.valid(),
            device,
            eye_width: meta.preset.eye_width as usize,
            eye_height: meta.preset.eye_height as usize,
        };
        // Validation during training measures the network itself.
        Detector {
            refine: None,
            ..Detector::with_engine(meta.clone(), Box::new(engine))
        }
    }

    /// A detector over any engine that produces the raw outputs `meta` describes.
    pub fn with_engine(meta: ModelMeta, engine: Box<dyn Engine>) -> Self {
        Detector {
            priors: meta.priors.priors(),
            meta,
            engine,
            decode: DecodeConfig::default(),
            refine: Some(RefineConfig::default()),
            flip: false,
        }
    }

    /// The burn network (BatchNorm folded), when the engine is burn.
    pub fn net(&self) -> Option<&OdSsd> {
        self.engine.burn_net()
    }

    /// Which engine runs the network.
    pub fn engine(&self) -> String {
        self.engine.describe()
    }

    /// Forward a batch of prepared inputs (each `[3, 2H, W]`, see `odisp_ssd::input`).
    pub fn raw(&self, inputs: &[Vec<f32>]) -> Vec<RawOutputs> {
        self.engine.raw(inputs)
    }

    /// Decode one image's raw outputs into detections in network (preset) pixels.
    pub fn decode_raw(&self, raw: &RawOutputs) -> Vec<Detection> {
        self.decode_raw_with(raw, &self.decode)
    }

    fn decode_raw_with(&self, raw: &RawOutputs, cfg: &DecodeConfig) -> Vec<Detection> {
        let maps: Vec<RawMap> = self
            .meta
            .priors
            .maps
            .iter()
            .zip(raw)
            .map(|(&(r, c), (conf, loc))| RawMap {
                rows: r as usize,
                cols: c as usize,
                conf,
                loc,
            })
            .collect();
        let nc = self.meta.classes.len() + 1;
        let (probs, reg) = heads_to_priors(&maps, self.meta.anchors, nc);
        let p = &self.meta.preset;
        decode_detections(
            &self.priors,
            &probs,
            &reg,
            &self.meta.classes,
            p.eye_width as f32,
            p.eye_height as f32,
            &self.meta.variances,
            cfg,
        )
    }

    /// Detect objects in one pair of any size; boxes and disparities in the pair's own pixels,
    /// dx and dy refined by box matching unless `refine` is `None`.
    pub fn detect(&self, pair: &StereoPair) -> (Vec<Detection>, Timing) {
        let t0 = Instant::now();
        let norm = self.meta.normalisation;
        let (input, scale) = prepare(pair, &self.meta.preset, norm.mean, norm.scale);
        let flipped = self.flip.then(|| {
            let f = flip::flip_pair(pair);
            let input = prepare(&f, &self.meta.preset, norm.mean, norm.scale).0;
            (f, input)
        });
        let t1 = Instant::now();
        let mut raw = match &flipped {
            Some((_, f)) => self.raw(&[input, f.clone()]),
            None => self.raw(std::slice::from_ref(&input)),
        };
        let t2 = Instant::now();
        let back = |mut dets: Vec<Detection>| {
            for d in &mut dets {
                d.left = scale.box_back(&d.left);
                d.right = scale.box_back(&d.right);
                d.dx = scale.dx_back(d.dx);
                d.dy = scale.dy_back(d.dy);
            }
            dets
        };
        // time spent refining the flipped pass (reported as refinement, not decoding)
        let mut flip_refine = Duration::ZERO;
        let dets = if let Some((fpair, _)) = &flipped {
            // Each pass keeps its detections down to a low score, so that a detection one pass
            // scores just under the threshold still counts for its pair in the merge.
            let pass = DecodeConfig {
                score_threshold: self.decode.score_threshold.min(FLIP_PASS_SCORE),
                ..self.decode
            };
            let mut b = back(self.decode_raw_with(&raw.pop().expect("two"), &pass));
            let a = back(self.decode_raw_with(&raw.pop().expect("two"), &pass));
            // The flipped pass's left boxes map back through its right boxes, which are only as
            // good as its dx: refine them in the flipped pair first, then merge the network's
            // own values (the merged detections are refined below like any others). Only those
            // scoring at least half the threshold: a lower one matters only beside a confident
            // partner, and refining all of them cost 6 ms per frame (bench, od320 INT8).
            if let Some(cfg) = &self.refine {
                let cfg = RefineConfig {
                    min_score: cfg.min_score.max(self.decode.score_threshold / 2.0),
                    ..*cfg
                };
                let t = Instant::now();
                refine_detections(fpair, &mut b, &cfg);
                flip_refine = t.elapsed();
            }
            let (w, h) = (pair.width() as f32, pair.height() as f32);
            let b: Vec<Detection> = b.iter().map(|d| flip::unflip(d, w, h)).collect();
            flip::merge_flipped(
                &a,
                &b,
                &flip::MergeConfig {
                    pair_iou: 0.5,
                    nms_iou: self.decode.nms_iou,
                    score_threshold: self.decode.score_threshold,
                    max_detections: self.decode.max_detections,
                },
            )
        } else {
            back(self.decode_raw(&raw.pop().expect("one image")))
        };
        let mut dets = dets;
        let t3 = Instant::now();
        if let Some(cfg) = &self.refine {
            refine_detections(pair, &mut dets, cfg);
        }
        let t4 = Instant::now();
        (
            dets,
            Timing {
                preprocess: t1 - t0,
                inference: t2 - t1,
                decode: (t3 - t2).saturating_sub(flip_refine),
                refine: t4 - t3 + flip_refine,
            },
        )
    }
}
