//! Inference with burn: preprocess, forward, raw outputs to per-prior scores, decode + NMS, and
//! boxes and disparities mapped back to the input's own resolution.

use std::time::{Duration, Instant};

use burn::module::Module;
use burn::tensor::{Device, Tensor, TensorData};
use odisp_core::detection::Detection;
use odisp_core::flip;
use odisp_core::refine::{refine_detections, refine_detections_with, RefineConfig};
use odisp_core::size_check::{SizeCheck, SizeOutcome};
use odisp_core::stereo::{Scale, StereoPair};
use odisp_ssd::input::{prepare, prepare_into, push_normalised_rows};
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
    /// Forward prepared inputs of another eye size than the preset's (each `[3, 2 * eye_h,
    /// eye_w]`), for the zoomed pass; `None` where the engine runs one fixed size (an exported
    /// ONNX graph).
    fn raw_at(
        &self,
        _inputs: &[Vec<f32>],
        _eye_w: usize,
        _eye_h: usize,
    ) -> Option<Vec<RawOutputs>> {
        None
    }
    /// Whether [`Engine::raw_at`] runs other sizes.
    fn any_size(&self) -> bool {
        false
    }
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
        format!("burn {} FP32", crate::device::describe(&self.device))
    }

    fn raw(&self, inputs: &[Vec<f32>]) -> Vec<RawOutputs> {
        self.raw_at(inputs, self.eye_width, self.eye_height)
            .expect("burn runs any size")
    }

    fn raw_at(&self, inputs: &[Vec<f32>], eye_w: usize, eye_h: usize) -> Option<Vec<RawOutputs>> {
        let (w, h2) = (eye_w, 2 * eye_h);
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
        Some(per_image)
    }

    fn any_size(&self) -> bool {
        true
    }

    fn burn_net(&self) -> Option<&OdSsd> {
        Some(&self.net)
    }
}

/// Lowest score each pass of the stereo flip keeps (the merged score has its own threshold): a
/// detection missing from a pass counts 0 there, so this bounds that error at half of it.
pub const FLIP_PASS_SCORE: f32 = 0.05;

/// Lowest score of a detection that lends its dx to the other pass's (see [`Zoom`]).
pub const ZOOM_ALT_SCORE: f32 = 0.05;

pub struct Detector {
    pub meta: ModelMeta,
    engine: Box<dyn Engine>,
    priors: Vec<Prior>,
    pub decode: DecodeConfig,
    /// Refine each detection's dx and dy by matching its left box in the right eye
    /// (`odisp_core::refine`); `None` reports the network's own values.
    pub refine: Option<RefineConfig>,
    /// Where the rig's baseline is known ([`detect_at`](Self::detect_at)), check each detection's
    /// height in metres against its class's (`odisp_core::size_check`): an implausible one is
    /// matched again or removed. `None` turns the check off.
    pub size_check: Option<SizeCheck>,
    /// Also run the network on the pair's stereo mirror image and merge the two
    /// (`odisp_core::flip`): twice the inference, better calibrated scores.
    pub flip: bool,
    /// A second pass at a larger input size for small objects (see [`Zoom`]).
    zoom: Option<ZoomPass>,
    /// The prepared inputs of the last frame (first pass, zoomed pass), reused by the next so
    /// that a frame allocates no input buffers (a call finding them in use makes its own).
    inputs: std::sync::Mutex<[Vec<f32>; 2]>,
}

/// Multi-scale inference: the same network also runs over the pair at `factor` times the preset's
/// eye size (a 640x320 pair into od320 at factor 2: the pair's own pixels, no resizing), with
/// priors of the same pixel sizes on the larger maps, so that an object the first pass sees 16-32
/// px tall is seen 32-64 px tall. The zoomed pass's detections within its height range join the
/// first pass's, and per-class NMS runs over the union. Each merged detection's dx is refined from
/// its own estimate and from its best counterpart's in the other pass (same class, IoU >= 0.5,
/// scoring down to [`ZOOM_ALT_SCORE`]), whichever matches better: at factor 2 the zoomed pass sees
/// disparities twice as large in its own pixels, beyond what training showed the network (the
/// shift probe's k = 60 px is 60 of its pixels), where the first pass still follows them.
/// `factor * factor` times the inference of the first pass; on ONNX Runtime it needs a graph of
/// free input size (`odisp export --any-size`, as the bundled one is).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Zoom {
    pub factor: u32,
    /// The zoomed pass keeps detections at least `min_height` and shorter than `max_height` (each
    /// a fraction of the eye height) ...
    pub min_height: f32,
    pub max_height: f32,
    /// ... and the first pass those at least `first_min_height`.
    pub first_min_height: f32,
    /// The rows the zoomed pass covers, fractions of the eye height from the top: `[0, 1]` is
    /// the whole pair; a band (on a road camera, the rows around the horizon where distant
    /// objects are) costs its share of the full zoomed pass. Rounded outwards to whole cells of
    /// the network's fold; detections of the zoomed pass touching an edge of the band inside the
    /// image are dropped (they are cut by it).
    pub rows: [f32; 2],
}

impl Zoom {
    /// A zoom over the whole pair.
    pub fn full(factor: u32, min_height: f32, max_height: f32, first_min_height: f32) -> Zoom {
        Zoom {
            factor,
            min_height,
            max_height,
            first_min_height,
            rows: [0.0, 1.0],
        }
    }
}

/// Zoomed-pass detections within this many pixels (pair pixels) of a band edge inside the image
/// are taken as cut by the band and dropped.
const BAND_EDGE_PX: f32 = 1.5;

struct ZoomPass {
    zoom: Zoom,
    /// The share of the eye height the zoomed pass covers (1 for the whole pair).
    band: f32,
    preset: odisp_ssd::Preset,
    maps: Vec<(u32, u32)>,
    priors: Vec<Prior>,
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
            size_check: None,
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
            size_check: Some(SizeCheck::default()),
            flip: false,
            zoom: None,
            inputs: Default::default(),
        }
    }

    /// Turn the zoomed pass on (or off with `None`). Errors when the engine runs one input size
    /// only, or the factor is not 2 to 4.
    pub fn set_zoom(&mut self, zoom: Option<Zoom>) -> crate::error::Result<()> {
        let Some(z) = zoom else {
            self.zoom = None;
            return Ok(());
        };
        if !(2..=4).contains(&z.factor) {
            return Err(crate::error::invalid!(
                "zoom factor {}: expected 2, 3 or 4",
                z.factor
            ));
        }
        let fraction = |v: f32| (0.0..=1.0).contains(&v);
        if !(fraction(z.min_height) && fraction(z.max_height) && fraction(z.first_min_height))
            || z.max_height <= z.min_height
        {
            return Err(crate::error::invalid!(
                "zoom heights {} to {} (first pass from {}): expected fractions of the eye height in [0, 1], the zoomed pass's range not empty",
                z.min_height, z.max_height, z.first_min_height
            ));
        }
        let [top, bottom] = z.rows;
        if !(fraction(top) && fraction(bottom)) || bottom <= top {
            return Err(crate::error::invalid!(
                "zoom rows {top} to {bottom}: expected fractions of the eye height in [0, 1], the top above the bottom"
            ));
        }
        if !self.engine.any_size() {
            return Err(crate::error::invalid!(
                "the zoomed pass needs an engine that runs other input sizes than the model's; {} runs a graph of one size (export one of any size with `odisp export MODEL.odisp --any-size --onnx OUT.onnx`, or use --engine burn with the .odisp model)",
                self.engine.describe()
            ));
        }
        let p = &self.meta.preset;
        let full_height = p.eye_height * z.factor;
        // the band's rows at the zoomed size, a whole number of the fold's cells
        let cell = p.fold_stride.max(1);
        let band_height = if top <= 0.0 && bottom >= 1.0 {
            full_height
        } else {
            (((bottom - top) * full_height as f32).ceil() as u32)
                .div_ceil(cell)
                .max(1)
                .saturating_mul(cell)
                .min(full_height)
        };
        let preset = odisp_ssd::Preset {
            eye_width: p.eye_width * z.factor,
            eye_height: band_height,
            ..p.clone()
        };
        // The network has as many heads as the preset has maps; at a larger input each is
        // larger, halving (rounded up) from the fold's map as at the preset's size.
        let maps = preset.feature_maps_of(self.meta.priors.maps.len());
        let cfg = odisp_ssd::PriorConfig {
            eye_width: preset.eye_width,
            eye_height: preset.eye_height,
            maps: maps.clone(),
            ..self.meta.priors.clone()
        };
        self.zoom = Some(ZoomPass {
            zoom: z,
            band: band_height as f32 / full_height as f32,
            preset,
            maps,
            priors: cfg.priors(),
        });
        Ok(())
    }

    /// The engine and the passes and stages that are on, in words, for reports.
    pub fn settings(&self) -> String {
        let mut s = self.engine.describe();
        s += &match self.decode.vote_iou {
            v if v > 0.0 => format!(", box voting {v}"),
            _ => ", no box voting".into(),
        };
        s += if self.refine.is_some() {
            ", dx refined"
        } else {
            ", network dx"
        };
        if self.size_check.is_some() {
            s += ", size check where the baseline is known";
        }
        if self.flip {
            s += ", stereo flip";
        }
        if let Some(z) = self.zoom() {
            s += &format!(
                ", zoom {} (zoomed pass {}-{}, first pass from {} of the eye height",
                z.factor, z.min_height, z.max_height, z.first_min_height
            );
            if z.rows != [0.0, 1.0] {
                s += &format!("; rows {}-{}", z.rows[0], z.rows[1]);
            }
            s += ")";
        }
        s
    }

    /// How each pass decodes: down to [`ZOOM_ALT_SCORE`] where the zoomed pass's detections and
    /// the first pass's lend each other their dx for the refinement, else at the threshold.
    fn pool_decode(&self) -> DecodeConfig {
        let lend = self.zoom.is_some() && self.refine.is_some();
        DecodeConfig {
            score_threshold: if lend {
                self.decode.score_threshold.min(ZOOM_ALT_SCORE)
            } else {
                self.decode.score_threshold
            },
            ..self.decode
        }
    }

    /// The zoomed pass's settings, when it is on.
    pub fn zoom(&self) -> Option<Zoom> {
        self.zoom.as_ref().map(|z| z.zoom)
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

    /// Forward prepared inputs of another eye size (each `[3, 2 * eye_h, eye_w]`); `None` where
    /// the engine runs the preset's size only.
    pub fn raw_at(
        &self,
        inputs: &[Vec<f32>],
        eye_w: usize,
        eye_h: usize,
    ) -> Option<Vec<RawOutputs>> {
        self.engine.raw_at(inputs, eye_w, eye_h)
    }

    /// Decode one image's raw outputs into detections in network (preset) pixels.
    pub fn decode_raw(&self, raw: &RawOutputs) -> Vec<Detection> {
        self.decode_raw_with(raw, &self.decode)
    }

    fn decode_raw_with(&self, raw: &RawOutputs, cfg: &DecodeConfig) -> Vec<Detection> {
        let p = &self.meta.preset;
        self.decode_on(
            raw,
            &self.meta.priors.maps,
            &self.priors,
            (p.eye_width as f32, p.eye_height as f32),
            cfg,
        )
    }

    /// Decode raw outputs laid out on `maps` with `priors`, for an input of `eye` (w, h) pixels.
    fn decode_on(
        &self,
        raw: &RawOutputs,
        maps: &[(u32, u32)],
        priors: &[Prior],
        eye: (f32, f32),
        cfg: &DecodeConfig,
    ) -> Vec<Detection> {
        assert_eq!(raw.len(), maps.len(), "one raw output per map");
        let maps: Vec<RawMap> = maps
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
        decode_detections(
            priors,
            &probs,
            &reg,
            &self.meta.classes,
            eye.0,
            eye.1,
            &self.meta.variances,
            cfg,
        )
    }

    /// Detect objects in one pair of any size; boxes and disparities in the pair's own pixels,
    /// dx and dy refined by box matching unless `refine` is `None`. The steps: preprocessing of the
    /// pair (and of its stereo mirror image with `--flip`, and the zoomed pass's input with
    /// `--zoom`), inference, decoding (the [`flip_pass`](Self::flip_pass) merged in), the
    /// [`zoom_pass`](Self::zoom_pass) merged in by [`merge_zoom`](Self::merge_zoom), and the
    /// refinement. No size check (no baseline):
    /// see [`detect_at`](Self::detect_at).
    pub fn detect(&self, pair: &StereoPair) -> (Vec<Detection>, Timing) {
        self.detect_at(pair, None)
    }

    /// [`detect`](Self::detect) for a rig of baseline `baseline_m` metres when it is known: then
    /// the size check runs last (its time counted as refinement's).
    pub fn detect_at(
        &self,
        pair: &StereoPair,
        baseline_m: Option<f64>,
    ) -> (Vec<Detection>, Timing) {
        let (dets, t, _) = self.detect_checked(pair, baseline_m);
        (dets, t)
    }

    /// [`detect_at`](Self::detect_at), also saying what the size check did (`None` where it did
    /// not run: no baseline, or the check off).
    pub fn detect_checked(
        &self,
        pair: &StereoPair,
        baseline_m: Option<f64>,
    ) -> (Vec<Detection>, Timing, Option<SizeOutcome>) {
        let t0 = Instant::now();
        let norm = self.meta.normalisation;
        let mut reused = self.inputs.try_lock();
        let mut own: [Vec<f32>; 2] = Default::default();
        let [input, zin] = match reused.as_deref_mut() {
            Ok(bufs) => bufs,
            Err(_) => &mut own,
        };
        let scale = prepare_into(pair, &self.meta.preset, norm.mean, norm.scale, input);
        let flipped = self.flip.then(|| {
            let f = flip::flip_pair(pair);
            let input = prepare(&f, &self.meta.preset, norm.mean, norm.scale).0;
            (f, input)
        });
        let zoom_input = self.zoom.as_ref().map(|z| self.zoom_prepare(pair, z, zin));
        let t1 = Instant::now();
        let mut raw = match &flipped {
            Some((_, f)) => self.raw(&[std::mem::take(input), f.clone()]),
            None => self.raw(std::slice::from_ref(input)),
        };
        let t2 = Instant::now();
        // time spent refining the flipped pass (reported as refinement, not decoding)
        let (mut dets, flip_refine) = match &flipped {
            Some((fpair, _)) => {
                let b = raw.pop().expect("two");
                let a = raw.pop().expect("two");
                self.flip_pass(pair, fpair, &a, &b, &scale)
            }
            // With the zoomed pass and refinement on, the first pass is decoded down to a low
            // score: those under the threshold only lend their dx to the zoomed pass's below.
            None => (
                to_pair_pixels(
                    self.decode_raw_with(&raw.pop().expect("one image"), &self.pool_decode()),
                    &scale,
                ),
                Duration::ZERO,
            ),
        };
        // other estimates of each detection's dx, for the refinement to try (the zoomed pass's)
        let mut alternatives: Vec<Vec<f32>> = Vec::new();
        // the zoomed pass (its input made above): its inference added to that stage's time
        let mut zoom_inference = Duration::ZERO;
        if let (Some(z), Some(prepared)) = (&self.zoom, zoom_input) {
            let zoom_pool;
            (zoom_pool, zoom_inference) =
                self.zoom_pass(pair, z, std::slice::from_ref(&*zin), prepared);
            (dets, alternatives) = self.merge_zoom(dets, zoom_pool, &z.zoom, pair.height() as f32);
        }
        let t3 = Instant::now();
        if let Some(cfg) = &self.refine {
            refine_detections_with(pair, &mut dets, &alternatives, cfg);
        }
        let size = match (&self.size_check, baseline_m) {
            (Some(check), Some(b)) => {
                Some(check.apply(pair, &mut dets, b as f32, self.refine.as_ref()))
            }
            _ => None,
        };
        let t4 = Instant::now();
        (
            dets,
            Timing {
                preprocess: t1 - t0,
                inference: t2 - t1 + zoom_inference,
                decode: (t3 - t2)
                    .saturating_sub(flip_refine)
                    .saturating_sub(zoom_inference),
                refine: t4 - t3 + flip_refine,
            },
            size,
        )
    }

    /// `--flip`: decode the pair's pass (`raw`) and its mirror image's (`flipped_raw`, the pass
    /// over `fpair`), refine the mirror pass in its own pair, map it back and merge the two
    /// (pair pixels). Returns the detections and the time its refinement took.
    fn flip_pass(
        &self,
        pair: &StereoPair,
        fpair: &StereoPair,
        raw: &RawOutputs,
        flipped_raw: &RawOutputs,
        scale: &Scale,
    ) -> (Vec<Detection>, Duration) {
        // Each pass keeps its detections down to a low score, so that a detection one pass
        // scores just under the threshold still counts for its pair in the merge.
        let pass = DecodeConfig {
            score_threshold: self.decode.score_threshold.min(FLIP_PASS_SCORE),
            ..self.decode
        };
        let mut b = to_pair_pixels(self.decode_raw_with(flipped_raw, &pass), scale);
        let a = to_pair_pixels(self.decode_raw_with(raw, &pass), scale);
        // The flipped pass's left boxes map back through its right boxes, which are only as
        // good as its dx: refine them in the flipped pair first, then merge the network's
        // own values (the merged detections are refined later like any others). Only those
        // scoring at least half the threshold: a lower one matters only beside a confident
        // partner, and refining all of them cost 6 ms per frame (bench, od320 INT8).
        let mut flip_refine = Duration::ZERO;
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
        let merged = flip::merge_flipped(
            &a,
            &b,
            &flip::MergeConfig {
                pair_iou: 0.5,
                nms_iou: self.decode.nms_iou,
                score_threshold: self.decode.score_threshold,
                max_detections: self.decode.max_detections,
            },
        );
        (merged, flip_refine)
    }

    /// `--zoom`'s input: the pair (or its band of rows) at the zoomed size, normalised into
    /// `zin`. It does not depend on the first pass, so it is made before the first inference,
    /// while the cores are this thread pool's. Returns the band and the scale to map back.
    fn zoom_prepare(
        &self,
        pair: &StereoPair,
        z: &ZoomPass,
        zin: &mut Vec<f32>,
    ) -> (Option<(u32, u32)>, Scale) {
        let norm = self.meta.normalisation;
        let band = band_rows(pair.height(), z.zoom.rows[0], z.band);
        let zscale = match band {
            // the band's rows already at the zoomed size (a 640x320 pair at factor 2): normalised
            // where they are, no copy
            Some((r0, rows))
                if pair.width() == z.preset.eye_width && rows == z.preset.eye_height =>
            {
                zin.clear();
                push_normalised_rows(pair, r0, rows, norm.mean, norm.scale, zin);
                Scale::default()
            }
            Some((r0, rows)) => {
                let crop = |img: &image::RgbImage| {
                    image::imageops::crop_imm(img, 0, r0, img.width(), rows).to_image()
                };
                let cropped = StereoPair {
                    left: crop(&pair.left),
                    right: crop(&pair.right),
                };
                prepare_into(&cropped, &z.preset, norm.mean, norm.scale, zin)
            }
            None => prepare_into(pair, &z.preset, norm.mean, norm.scale, zin),
        };
        (band, zscale)
    }

    /// `--zoom`: run the network over the zoomed input ([`zoom_prepare`](Self::zoom_prepare))
    /// and decode it down to a low score (pair pixels). Returns them and the inference time.
    fn zoom_pass(
        &self,
        pair: &StereoPair,
        z: &ZoomPass,
        zin: &[Vec<f32>],
        (band, zscale): (Option<(u32, u32)>, Scale),
    ) -> (Vec<Detection>, Duration) {
        let tz1 = Instant::now();
        let mut zraw = self
            .engine
            .raw_at(
                zin,
                z.preset.eye_width as usize,
                z.preset.eye_height as usize,
            )
            .expect("set_zoom checked that the engine runs other sizes");
        let tz2 = Instant::now();
        let eye = (z.preset.eye_width as f32, z.preset.eye_height as f32);
        let mut pool = to_pair_pixels(
            self.decode_on(
                &zraw.pop().expect("one image"),
                &z.maps,
                &z.priors,
                eye,
                &self.pool_decode(),
            ),
            &zscale,
        );
        if let Some((r0, rows)) = band {
            pool = from_band(pool, r0, rows, pair.height());
        }
        (pool, tz2 - tz1)
    }

    /// Merge the first pass's detections (all of `first_pool` at the threshold and at least
    /// `first_min_height` tall) with the zoomed pass's in its height band, per-class NMS over
    /// both; for each, the dx of its best counterpart in the other pass as an alternative start
    /// for the refinement.
    fn merge_zoom(
        &self,
        first_pool: Vec<Detection>,
        zoom_pool: Vec<Detection>,
        zoom: &Zoom,
        eye_h: f32,
    ) -> (Vec<Detection>, Vec<Vec<f32>>) {
        let thr = self.decode.score_threshold;
        let first: Vec<Detection> = first_pool
            .iter()
            .filter(|d| d.score >= thr && d.left.height() >= zoom.first_min_height * eye_h)
            .cloned()
            .collect();
        let zoomed: Vec<Detection> = zoom_pool
            .iter()
            .filter(|d| {
                let h = d.left.height();
                d.score >= thr && h >= zoom.min_height * eye_h && h < zoom.max_height * eye_h
            })
            .cloned()
            .collect();
        let merged = merge_passes(
            first,
            zoomed,
            self.decode.nms_iou,
            self.decode.max_detections,
        );
        // Each detection's best-scoring counterpart in the other pass (same class, IoU >= 0.5,
        // any score down to ZOOM_ALT_SCORE) lends its dx as a second start for the
        // refinement: the zoomed pass sees small objects better, but disparities twice as
        // large in its own pixels as the first pass, beyond what training showed it.
        let alternatives = merged
            .iter()
            .map(|(d, from_zoom)| {
                let pool = if *from_zoom { &first_pool } else { &zoom_pool };
                pool.iter()
                    .filter(|o| o.class == d.class && o.left.iou(&d.left) >= 0.5)
                    .max_by(|a, b| a.score.total_cmp(&b.score))
                    .map(|o| o.dx)
                    .filter(|dx| (dx - d.dx).abs() >= 1.0)
                    .into_iter()
                    .collect()
            })
            .collect();
        (merged.into_iter().map(|(d, _)| d).collect(), alternatives)
    }
}

/// The first row and the number of rows of the zoomed pass's band in a pair `height` rows tall,
/// starting at fraction `top` and covering `share` of the height; `None` for the whole pair.
fn band_rows(height: u32, top: f32, share: f32) -> Option<(u32, u32)> {
    if share >= 1.0 {
        return None;
    }
    let rows = ((share * height as f32).round() as u32).clamp(1, height);
    let r0 = ((top * height as f32).round() as u32).min(height - rows);
    Some((r0, rows))
}

/// A band's detections (band pixels) moved to the pair's rows, those touching an edge of the band
/// that lies inside the pair dropped: the band cuts them.
fn from_band(dets: Vec<Detection>, r0: u32, rows: u32, height: u32) -> Vec<Detection> {
    let (top_cut, bottom_cut) = (r0 > 0, r0 + rows < height);
    let band_h = rows as f32;
    dets.into_iter()
        .filter(|d| {
            !(top_cut && d.left.y0 < BAND_EDGE_PX
                || bottom_cut && d.left.y1 > band_h - BAND_EDGE_PX)
        })
        .map(|mut d| {
            let dy = r0 as f32;
            for b in [&mut d.left, &mut d.right] {
                b.y0 += dy;
                b.y1 += dy;
            }
            d
        })
        .collect()
}

/// Detections in network pixels mapped back to the pair's own through the input's `scale`.
fn to_pair_pixels(mut dets: Vec<Detection>, scale: &Scale) -> Vec<Detection> {
    for d in &mut dets {
        d.left = scale.box_back(&d.left);
        d.right = scale.box_back(&d.right);
        d.dx = scale.dx_back(d.dx);
        d.dy = scale.dy_back(d.dy);
    }
    dets
}

/// Union of two passes' detections, per-class hard NMS at `nms_iou` over it (the higher score
/// survives an overlap), best first, at most `max` kept; each says whether it came from `b`.
fn merge_passes(
    a: Vec<Detection>,
    b: Vec<Detection>,
    nms_iou: f32,
    max: usize,
) -> Vec<(Detection, bool)> {
    let na = a.len();
    let all: Vec<Detection> = a.into_iter().chain(b).collect();
    odisp_core::nms::nms_detections(&all, nms_iou, max)
        .into_iter()
        .map(|i| (all[i].clone(), i >= na))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::modelfile::ModelMeta;
    use odisp_core::BBox;
    use odisp_ssd::Preset;

    fn detector() -> Detector {
        let meta = ModelMeta::new(Preset::od320(), vec!["car".into(), "pedestrian".into()]);
        let device = Device::flex();
        let net = OdSsd::new(&meta.net_config(), &device);
        Detector::new(Model { meta, net }, device)
    }

    #[test]
    fn the_zoomed_pass_lays_its_priors_on_the_maps_the_network_makes_at_that_size() {
        let mut det = detector();
        det.set_zoom(Some(Zoom::full(2, 0.0, 0.2, 0.0))).unwrap();
        let z = det.zoom.as_ref().unwrap();
        assert_eq!((z.preset.eye_width, z.preset.eye_height), (640, 320));
        // what the network really outputs for a 640x320 pair: one raw output per head, sized
        // rows x cols x anchors x (classes + 1)
        let input = vec![0f32; 3 * 640 * 640];
        let raw = det.engine.raw_at(&[input], 640, 320).unwrap().remove(0);
        assert_eq!(raw.len(), z.maps.len());
        for ((conf, loc), &(r, c)) in raw.iter().zip(&z.maps) {
            assert_eq!(conf.len(), (r * c) as usize * 6 * 3, "map {r}x{c}");
            assert_eq!(loc.len(), (r * c) as usize * 6 * 6, "map {r}x{c}");
        }
        assert_eq!(z.maps[0], (40, 80));
        // the same prior sizes in pixels as the first pass, on twice the cells
        let cells: u32 = z.maps.iter().map(|(r, c)| r * c).sum();
        assert_eq!(z.priors.len(), 6 * cells as usize);
        assert_eq!(
            z.maps,
            vec![(40, 80), (20, 40), (10, 20), (5, 10), (3, 5), (2, 3)]
        );
        assert_eq!(z.priors[0].w, det.priors[0].w);
        assert_eq!((z.priors[6].cx, z.priors[0].cx), (12.0, 4.0));
        // and the zoomed pass decodes on them without a size mismatch
        let dets = det.decode_on(&raw, &z.maps, &z.priors, (640.0, 320.0), &det.decode);
        assert!(dets
            .iter()
            .all(|d| d.left.x1 <= 640.0 && d.left.y1 <= 320.0));
    }

    #[test]
    fn the_size_check_runs_where_the_baseline_is_known() {
        use odisp_core::size_check::Size;
        let mut det = detector();
        // a fresh network scores low: keep what it finds
        det.decode.score_threshold = 0.0;
        // a textured scene at disparity 30 everywhere: the refinement finds 30 for every box
        let tex = |x: u32, y: u32| {
            let mut s = x.wrapping_mul(2_654_435_761) ^ (y / 3).wrapping_mul(40_503);
            s ^= s >> 13;
            (s.wrapping_mul(1_274_126_177) >> 24) as u8
        };
        let left = image::RgbImage::from_fn(320, 160, |x, y| {
            let v = tex(x, y);
            image::Rgb([v, v, v])
        });
        let right = image::RgbImage::from_fn(320, 160, |x, y| {
            let v = tex(x + 30, y);
            image::Rgb([v, v, v])
        });
        let pair = StereoPair::new(left, right).unwrap();
        let (all, _) = det.detect(&pair);
        assert_eq!(det.detect_at(&pair, None).0, all, "no baseline, no check");
        // at a baseline of 1 mm every box not cut by the top or bottom edge is millimetres tall
        let check = det.size_check.unwrap();
        let small = |d: &Detection| check.judge(d, 0.001, 160.0) == Size::TooSmall;
        let n_small = all.iter().filter(|d| small(d)).count();
        assert!(n_small > 0, "{} detections, none too small", all.len());
        let (checked, _) = det.detect_at(&pair, Some(0.001));
        assert_eq!(checked.len(), all.len() - n_small);
        assert!(checked.iter().all(|d| !small(d)));
        // turned off
        det.size_check = None;
        assert_eq!(det.detect_at(&pair, Some(0.001)).0, all);
        assert!(!det.settings().contains("size check"));
    }

    #[test]
    fn a_band_of_rows_zooms_on_whole_cells_and_maps_back_to_the_pair() {
        let mut det = detector();
        let fold = det.meta.preset.fold_stride;
        det.set_zoom(Some(Zoom {
            rows: [0.3, 0.7],
            ..Zoom::full(2, 0.0, 0.2, 0.0)
        }))
        .unwrap();
        let z = det.zoom.as_ref().unwrap();
        // 0.4 of 320 zoomed rows: 128, a whole number of fold cells
        assert_eq!((z.preset.eye_width, z.preset.eye_height), (640, 128));
        assert_eq!(128 % fold, 0);
        assert!((z.band - 0.4).abs() < 1e-6);
        let input = vec![0f32; 3 * 2 * 128 * 640];
        let raw = det.engine.raw_at(&[input], 640, 128).unwrap().remove(0);
        assert_eq!(raw.len(), z.maps.len());
        for ((conf, _), &(r, c)) in raw.iter().zip(&z.maps) {
            assert_eq!(conf.len(), (r * c) as usize * 6 * 3, "map {r}x{c}");
        }
        // an odd band is rounded outwards to whole cells
        det.set_zoom(Some(Zoom {
            rows: [0.31, 0.62],
            ..Zoom::full(2, 0.0, 0.2, 0.0)
        }))
        .unwrap();
        let z = det.zoom.as_ref().unwrap();
        assert!(z.preset.eye_height >= 100 && z.preset.eye_height % fold == 0);
        assert!(det.settings().contains("rows 0.31-0.62"));

        // rows of a 320-row pair
        assert_eq!(band_rows(320, 0.3, 1.0), None);
        assert_eq!(band_rows(320, 0.3, 0.4), Some((96, 128)));
        // a band running past the bottom is moved up, not cut
        assert_eq!(band_rows(320, 0.9, 0.4), Some((192, 128)));

        let d = |y0: f32, y1: f32| {
            let left = BBox {
                x0: 10.0,
                y0,
                x1: 30.0,
                y1,
            };
            Detection::from_disparity("car", 0.9, left, 5.0, 0.0)
        };
        let band = vec![d(0.5, 20.0), d(10.0, 30.0), d(100.0, 127.8)];
        // inside the pair both edges cut: only the middle detection stays, moved down 96 rows
        let kept = from_band(band.clone(), 96, 128, 320);
        assert_eq!(kept.len(), 1);
        assert_eq!((kept[0].left.y0, kept[0].left.y1), (106.0, 126.0));
        assert_eq!((kept[0].right.y0, kept[0].right.y1), (106.0, 126.0));
        assert_eq!(kept[0].right.x0, kept[0].left.x0 - 5.0);
        // a band at the top of the pair: its top edge is the image's, nothing cut there
        assert_eq!(from_band(band.clone(), 0, 128, 320).len(), 2);
        // at the bottom: the bottom edge is the image's
        assert_eq!(from_band(band, 192, 128, 320).len(), 2);
    }

    #[test]
    fn set_zoom_names_what_it_cannot_do() {
        let mut det = detector();
        let z = |factor, max_height| Zoom::full(factor, 0.0, max_height, 0.0);
        assert!(det
            .set_zoom(Some(z(1, 0.2)))
            .unwrap_err()
            .to_string()
            .contains("2, 3 or 4"));
        assert!(det
            .set_zoom(Some(z(2, 0.0)))
            .unwrap_err()
            .to_string()
            .contains("fraction"));
        let rows = |rows| Zoom { rows, ..z(2, 0.2) };
        for bad in [[0.5, 0.5], [0.7, 0.3], [-0.1, 0.5], [0.2, 1.5]] {
            assert!(det
                .set_zoom(Some(rows(bad)))
                .unwrap_err()
                .to_string()
                .contains("zoom rows"));
        }
        assert!(det.set_zoom(Some(z(2, 0.2))).is_ok());
        assert!(det.zoom().is_some());
        det.set_zoom(None).unwrap();
        assert!(det.zoom().is_none());
    }

    #[test]
    fn merging_two_passes_keeps_the_better_of_an_overlap_per_class() {
        let d = |class: &str, score: f32, x0: f32| {
            let left = BBox {
                x0,
                y0: 10.0,
                x1: x0 + 20.0,
                y1: 30.0,
            };
            Detection::from_disparity(class, score, left, 5.0, 0.0)
        };
        let first = vec![d("car", 0.9, 0.0), d("car", 0.6, 100.0)];
        let zoomed = vec![
            d("car", 0.7, 2.0),        // the first pass's car again: suppressed
            d("car", 0.8, 101.0),      // better than the first pass's second car: replaces it
            d("pedestrian", 0.5, 0.0), // another class at the same place: kept
            d("car", 0.55, 300.0),     // only the zoomed pass saw it: kept
        ];
        let m = merge_passes(first, zoomed, 0.45, 100);
        let got: Vec<(&str, f32, bool)> = m
            .iter()
            .map(|(d, z)| (d.class.as_str(), d.score, *z))
            .collect();
        assert_eq!(
            got,
            vec![
                ("car", 0.9, false),
                ("car", 0.8, true),
                ("car", 0.55, true),
                ("pedestrian", 0.5, true)
            ]
        );
        assert_eq!(m[1].0.left.x0, 101.0);
        let capped = merge_passes(
            vec![d("car", 0.9, 0.0)],
            vec![d("car", 0.8, 200.0)],
            0.45,
            1,
        );
        assert_eq!(capped.len(), 1);
    }
}
