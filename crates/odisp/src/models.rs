//! Finding and loading models: `--model FILE`, or the bundled `models/od320.odisp` (looked up in
//! `$ODISP_HOME`, the current folder, and the folders above the executable, so that
//! `cargo run --release -- detect` works from a fresh clone).

use anyhow::{bail, Result};
use burn::tensor::Device;
use odisp_net::{modelfile, Detector};
use std::path::{Path, PathBuf};

pub const BUNDLED_MODEL: &str = "models/od320.odisp";
pub const BUNDLED_SAMPLES: &str = "samples";

/// A bundled file or folder of the repository, by its path relative to the repository root.
pub fn bundled(rel: &str) -> Option<PathBuf> {
    let mut roots: Vec<PathBuf> = Vec::new();
    if let Some(h) = std::env::var_os("ODISP_HOME") {
        roots.push(PathBuf::from(h));
    }
    if let Ok(cwd) = std::env::current_dir() {
        roots.push(cwd);
    }
    if let Ok(exe) = std::env::current_exe() {
        roots.extend(exe.ancestors().skip(1).take(4).map(Path::to_path_buf));
    }
    roots.into_iter().map(|r| r.join(rel)).find(|p| p.exists())
}

pub fn model_path(model: Option<&Path>) -> Result<PathBuf> {
    match model {
        Some(p) => Ok(p.to_path_buf()),
        None => match bundled(BUNDLED_MODEL) {
            Some(p) => Ok(p),
            None => bail!(
                "no --model given and the bundled {BUNDLED_MODEL} was not found (looked in $ODISP_HOME, the current folder and above the executable); run from the repository root or pass --model FILE"
            ),
        },
    }
}

/// Which engine runs the network (`--engine`, `--ort-lib`), shared by detect, eval and bench.
#[derive(clap::Args, Debug, Clone, Default)]
pub struct EngineArgs {
    /// Inference engine: burn (odisp's own, `.odisp` files) or ort (ONNX Runtime, `.onnx` files from
    /// `odisp export`) [default: with no --model, ort on the bundled models/od320.onnx when ONNX
    /// Runtime is found (INT8 models/od320-int8.onnx where it measured faster on this machine: a
    /// check on the first run, cached; ODISP_INT8=0 or 1 decides instead), else burn on
    /// models/od320.odisp; ort for a .onnx --model, burn for a .odisp one]
    #[arg(long, value_enum)]
    pub engine: Option<EngineKind>,
    /// ONNX Runtime shared library (default: $ORT_DYLIB_PATH, else the onnxruntime pip package of python3)
    #[arg(long)]
    pub ort_lib: Option<PathBuf>,
    /// Device for the burn engine: cpu (burn's flex backend), or in builds with the feature of that
    /// name cuda[:N], wgpu, tch[:cuda:N]
    #[arg(long, default_value = "cpu")]
    pub device: String,
    /// Report the network's own dx and dy. By default each detection's dx is refined by matching
    /// its left box in the right eye at whole-pixel offsets within dx ± (dx + 4) px (at most 96,
    /// never below 0; further where nothing there matches, see --refine-wide), then dy within ± 2
    /// rows, each with a sub-pixel parabola fit; the network's values are kept as `dx_net`,
    /// `dy_net` in --json output
    #[arg(long)]
    pub no_refine: bool,
    /// Keep detections whatever size they imply. By default, where the rig's baseline B is known
    /// (--baseline, --calib or a calibration beside the input), a detection h px tall at disparity
    /// dx must be h * B / dx metres tall as its class can be: at least half and at most 1.6 times
    /// a typical one (car 1.5 m, van 2 m, truck and bus 3 m, pedestrian and cyclist 1.7 m, person
    /// sitting 1.3 m; other classes are not checked), with 1 px + 10 % of dx allowed for the
    /// disparity's error, and only the upper bound for a box cut by the top or bottom edge. One
    /// that is not is matched in the right eye once more from the disparity at which it would be
    /// typical, and kept at that match if it correlates at least 0.5 and makes the size plausible;
    /// otherwise it is removed. It assumes square pixels: for a pair resized to another aspect
    /// ratio (`odisp stack --resize`), pass this flag
    #[arg(long)]
    pub no_size_check: bool,
    /// Also run the network on the pair's stereo mirror image (both eyes mirrored and swapped)
    /// and merge the two passes: an object both passes find keeps the mean score, one found by
    /// one pass only half its score. Twice the inference time
    #[arg(long)]
    pub flip: bool,
    /// Box voting: after NMS, each detection's left box becomes the score-weighted mean over its
    /// class's priors that overlap it by at least this IoU and score at least 0.1 (the network
    /// usually predicts one object from several priors); dx and dy stay the best prior's.
    /// 0 = off [default: 0.5]
    #[arg(long, value_name = "IOU")]
    pub box_vote: Option<f32>,
    /// Refinement: choose the offset of highest correlation minus P times its distance from the
    /// network's dx over the search radius, so that a match at the edge of the search must
    /// correlate P better than one at the network's estimate (0: highest correlation wins)
    /// [default: 0.4]
    #[arg(long, value_name = "P")]
    pub refine_penalty: Option<f32>,
    /// Refinement's wide search: where the box correlates less than CORR at every offset within
    /// the radius (the network's dx did not verify), the offsets beyond it up to a quarter of the
    /// image width are tried too, and a match there correlating at least 0.6, and 0.3 better, is
    /// taken (0 = off) [default: 0.5]
    #[arg(long, value_name = "CORR")]
    pub refine_wide: Option<f32>,
    /// Multi-scale: also run the network at F times the model's input size (2: a 640x320 pair
    /// into od320 at its own pixels), so that small objects are seen F times larger; the zoomed
    /// pass's detections in --zoom-heights join the first pass's (per-class NMS over both), and
    /// each detection's dx is refined from both passes' estimates. F x F times the first pass's
    /// inference; on ONNX Runtime it needs a graph of free input size (`odisp export --any-size`,
    /// as the bundled models/od320*.onnx are)
    #[arg(long, value_name = "F")]
    pub zoom: Option<u32>,
    /// With --zoom: heights as fractions of the eye height, MIN,MAX[,FIRST]: the zoomed pass keeps
    /// detections at least MIN and shorter than MAX tall, the first pass those at least FIRST
    /// (default 0). The default zooms on 16-64 px at 320 rows; 0,0.2,0.05 also takes the tiny
    /// objects from the zoomed pass (more recall under 16 px, a worse shift probe: models/README.md)
    #[arg(
        long,
        value_name = "MIN,MAX[,FIRST]",
        default_value = "0.05,0.2,0",
        requires = "zoom"
    )]
    pub zoom_heights: String,
    /// With --zoom: the rows the zoomed pass covers, TOP,BOTTOM as fractions of the eye height
    /// (0,1: all of them). On a road camera distant objects sit in a band around the horizon;
    /// zooming on that band costs its share of the full zoomed pass (0.3,0.7: 0.4 of it).
    /// Objects outside the band are found by the first pass alone
    #[arg(
        long,
        value_name = "TOP,BOTTOM",
        default_value = "0,1",
        requires = "zoom"
    )]
    pub zoom_rows: String,
}

#[derive(clap::ValueEnum, Debug, Clone, Copy, PartialEq, Eq)]
pub enum EngineKind {
    Burn,
    Ort,
}

impl EngineArgs {
    /// The burn device named by `--device`.
    pub fn device(&self) -> Result<Device> {
        odisp_net::device::parse_device(&self.device).map_err(anyhow::Error::msg)
    }

    /// Turn dx refinement off when `--no-refine` was given, the stereo flip on with `--flip`,
    /// box voting on or off with `--box-vote`.
    pub fn apply_refine(&self, det: &mut Detector) -> Result<()> {
        if self.no_refine {
            det.refine = None;
        }
        if self.no_size_check {
            det.size_check = None;
        }
        det.flip = self.flip;
        if let Some(iou) = self.box_vote {
            if !(0.0..=1.0).contains(&iou) {
                anyhow::bail!("--box-vote {iou}: expected an IoU in [0, 1] (0 = off)");
            }
            det.decode.vote_iou = iou;
        }
        if let Some(p) = self.refine_penalty {
            if !(0.0..=2.0).contains(&p) {
                anyhow::bail!("--refine-penalty {p}: expected a correlation margin in [0, 2]");
            }
            if let Some(r) = det.refine.as_mut() {
                r.distance_penalty = p;
            }
        }
        if let Some(c) = self.refine_wide {
            if !(0.0..=1.0).contains(&c) {
                anyhow::bail!("--refine-wide {c}: expected a correlation in [0, 1] (0 = off)");
            }
            if let Some(r) = det.refine.as_mut() {
                r.wide_below = c;
            }
        }
        let zoom = match self.zoom {
            None => None,
            Some(factor) => {
                let v = fractions(
                    "--zoom-heights",
                    &self.zoom_heights,
                    &[2, 3],
                    "MIN,MAX or MIN,MAX,FIRST",
                    "0.05,0.2,0",
                )?;
                let rows = fractions(
                    "--zoom-rows",
                    &self.zoom_rows,
                    &[2],
                    "TOP,BOTTOM",
                    "0.3,0.7",
                )?;
                Some(odisp_net::detector::Zoom {
                    factor,
                    min_height: v[0],
                    max_height: v[1],
                    first_min_height: v.get(2).copied().unwrap_or(0.0),
                    rows: [rows[0], rows[1]],
                })
            }
        };
        det.set_zoom(zoom)
            .map_err(|e| anyhow::anyhow!("--zoom: {e}"))?;

        Ok(())
    }

    /// The engine for `model` (see `--engine`), with the reason in words for the header line.
    pub fn choose(&self, model: Option<&Path>) -> Choice {
        let onnx_file = model.is_some_and(|m| m.extension().is_some_and(|e| e == "onnx"));
        let given = |kind, why: &str| Choice {
            kind,
            model: model.map(Path::to_path_buf),
            why: why.to_string(),
        };
        if let Some(kind) = self.engine {
            return given(kind, "--engine");
        }
        if onnx_file {
            return given(EngineKind::Ort, "an ONNX model file");
        }
        if model.is_some() {
            return given(
                EngineKind::Burn,
                "a .odisp model file; `odisp export` makes an ONNX file for ONNX Runtime, several times faster",
            );
        }
        if self.device != "cpu" {
            return given(EngineKind::Burn, "--device");
        }
        let lib = match odisp_net::ort_engine::find_library(self.ort_lib.as_deref()) {
            Ok(lib) => lib,
            Err(_) => {
                return given(
                    EngineKind::Burn,
                    "ONNX Runtime not found; `pip install onnxruntime` gives a faster engine (--engine ort)",
                )
            }
        };
        let Some(fp32) = bundled(BUNDLED_ONNX) else {
            return given(
                EngineKind::Burn,
                &format!("the bundled {BUNDLED_ONNX} was not found"),
            );
        };
        let int8 = bundled(BUNDLED_INT8);
        let verdict = match &int8 {
            Some(int8) => crate::int8_check::decide(&lib, &fp32, int8, |p| {
                load_on(EngineKind::Ort, Some(p), None, self)
            }),
            None => crate::int8_check::Verdict {
                int8: false,
                why: format!("FP32: the bundled {BUNDLED_INT8} was not found"),
            },
        };
        let path = match int8 {
            Some(int8) if verdict.int8 => int8,
            _ => fp32,
        };
        Choice {
            kind: EngineKind::Ort,
            model: Some(path),
            why: format!("ONNX Runtime found ({}); {}", lib.display(), verdict.why),
        }
    }
}

/// A flag's comma-separated numbers (`lens`: the counts allowed), or a one-line error naming the
/// flag, the expected `form` and an `example`.
fn fractions(
    flag: &str,
    text: &str,
    lens: &[usize],
    form: &str,
    example: &str,
) -> Result<Vec<f32>> {
    text.split(',')
        .map(|t| t.trim().parse::<f32>())
        .collect::<Result<Vec<f32>, _>>()
        .ok()
        .filter(|v| lens.contains(&v.len()))
        .ok_or_else(|| {
            anyhow::anyhow!(
                "{flag} {text}: expected {form}, fractions of the eye height such as {example}"
            )
        })
}

/// Which engine runs which file, and why (the header line of detect, eval and bench).
#[derive(Debug, Clone)]
pub struct Choice {
    pub kind: EngineKind,
    /// The model file; `None`: the bundled default of that engine.
    pub model: Option<PathBuf>,
    pub why: String,
}

impl Choice {
    /// `models/od320.odisp on burn ... FP32: why`, for the header line.
    pub fn describe(&self, det: &Detector) -> String {
        let file = match &self.model {
            Some(m) => m.display().to_string(),
            None => BUNDLED_MODEL.to_string(),
        };
        format!("{file} on {}: {}", det.engine(), self.why)
    }
}

pub const BUNDLED_ONNX: &str = "models/od320.onnx";
pub const BUNDLED_INT8: &str = "models/od320-int8.onnx";

/// Load a model on the engine `engine` chooses (see [`EngineArgs::choose`]); `preset`, when given,
/// must match the file's. Returns the choice too, for the header line.
pub fn detector_chosen(
    model: Option<&Path>,
    preset: Option<&str>,
    engine: &EngineArgs,
) -> Result<(Detector, Choice)> {
    let choice = engine.choose(model);
    let model = choice.model.as_deref();
    let det = load_on(choice.kind, model, preset, engine)?;
    Ok((det, choice))
}

fn load_on(
    kind: EngineKind,
    model: Option<&Path>,
    preset: Option<&str>,
    engine: &EngineArgs,
) -> Result<Detector> {
    if kind == EngineKind::Burn {
        if model.is_some_and(|m| m.extension().is_some_and(|e| e == "onnx")) {
            bail!("--engine burn runs .odisp model files; for an ONNX file use --engine ort");
        }
        let mut det = detector(model, preset, engine.device()?)?;
        engine.apply_refine(&mut det)?;
        return Ok(det);
    }
    let path = match model {
        Some(p) => p.to_path_buf(),
        None => bundled(BUNDLED_ONNX).ok_or_else(|| {
            anyhow::anyhow!("no --model given and the bundled {BUNDLED_ONNX} was not found; pass --model FILE.onnx (made by `odisp export`)")
        })?,
    };
    if path.extension().is_some_and(|e| e == "odisp") {
        bail!(
            "{}: --engine ort runs ONNX files; make one with `odisp export {} --onnx OUT.onnx`",
            path.display(),
            path.display()
        );
    }
    let det = odisp_net::ort_engine::detector(
        &path,
        engine.ort_lib.as_deref(),
        rayon::current_num_threads(),
    )
    .map_err(anyhow::Error::msg)?;
    check_preset(&path, &det.meta, preset)?;
    let mut det = det;
    engine.apply_refine(&mut det)?;
    Ok(det)
}

fn check_preset(path: &Path, meta: &odisp_net::ModelMeta, preset: Option<&str>) -> Result<()> {
    if let Some(p) = preset {
        if p != meta.preset.name {
            bail!(
                "{}: this is an {} model ({}x{} per eye), but --preset {p} was asked for; pass a model trained for {p} or drop --preset",
                path.display(),
                meta.preset.name,
                meta.preset.eye_width,
                meta.preset.eye_height
            );
        }
    }
    Ok(())
}

/// Load a model for inference on `device`; `preset`, when given, must match the file's.
pub fn detector(model: Option<&Path>, preset: Option<&str>, device: Device) -> Result<Detector> {
    let path = model_path(model)?;
    let m = modelfile::load(&path, &device)?;
    check_preset(&path, &m.meta, preset)?;
    Ok(Detector::new(m, device))
}

/// `--score-threshold`, when given, must lie in [0, 1].
pub fn check_score_threshold(t: Option<f32>) -> Result<()> {
    match t {
        Some(t) if !(0.0..=1.0).contains(&t) => {
            bail!("--score-threshold {t}: must lie in [0, 1]")
        }
        _ => Ok(()),
    }
}

/// Which score threshold applies and where it comes from: `--score-threshold`, the model's
/// operating point, or the default for a model without one.
pub fn describe_score_threshold(given: Option<f32>, meta: &odisp_net::ModelMeta) -> String {
    match (given, &meta.operating_point) {
        (Some(t), _) => format!("{t} (--score-threshold)"),
        (None, Some(o)) => format!(
            "{} (the model's operating point: best F1 on {}, precision {:.1} % recall {:.1} % there)",
            o.score_threshold,
            o.chosen_on,
            100.0 * o.precision,
            100.0 * o.recall
        ),
        (None, None) => format!(
            "{} (the model records no operating point; `odisp calibrate` chooses one)",
            odisp_core::operating_point::DEFAULT_SCORE_THRESHOLD
        ),
    }
}
