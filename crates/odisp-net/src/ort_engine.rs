//! The ONNX Runtime engine: runs a model exported by [`crate::onnx::export`] (FP32 or INT8) through
//! the `ort` crate, with ONNX Runtime loaded at run time from a shared library. Decoding stays the
//! [`Detector`]'s, identical to burn's.
//!
//! The library is looked for in this order: the path given (`--ort-lib`), `ORT_DYLIB_PATH`, the
//! `onnxruntime` pip package of `python3` (`onnxruntime/capi/libonnxruntime.so.*`).

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::{Mutex, OnceLock};

use ort::environment::Environment;
use ort::session::builder::GraphOptimizationLevel;
use ort::session::Session;
use ort::value::TensorRef;

use crate::detector::{Detector, Engine, RawOutputs};
use crate::modelfile::ModelMeta;
use crate::onnx::{conf_name, loc_name, INPUT};

/// How to get ONNX Runtime, for error messages.
pub const HOW_TO_GET: &str = "install it with `pip install onnxruntime` (then it is found through python3), or point ORT_DYLIB_PATH or --ort-lib at libonnxruntime.so";

/// The ONNX Runtime library to load: `explicit` (`--ort-lib`), `ORT_DYLIB_PATH`, or the
/// `onnxruntime` package of `python3`.
pub fn find_library(explicit: Option<&Path>) -> crate::error::Result<PathBuf> {
    locate_library(explicit).map_err(crate::error::NetError::Engine)
}

fn locate_library(explicit: Option<&Path>) -> Result<PathBuf, String> {
    if let Some(p) = explicit {
        return if p.is_file() {
            Ok(p.to_path_buf())
        } else {
            Err(format!("--ort-lib {}: no such file", p.display()))
        };
    }
    if let Some(p) = std::env::var_os("ORT_DYLIB_PATH") {
        let p = PathBuf::from(p);
        return if p.is_file() {
            Ok(p)
        } else {
            Err(format!("ORT_DYLIB_PATH={}: no such file", p.display()))
        };
    }
    let out = Command::new("python3")
        .args([
            "-c",
            "import os, onnxruntime; print(os.path.join(os.path.dirname(onnxruntime.__file__), 'capi'))",
        ])
        .output();
    if let Ok(o) = out {
        if o.status.success() {
            let dir = PathBuf::from(String::from_utf8_lossy(&o.stdout).trim());
            if let Ok(rd) = std::fs::read_dir(&dir) {
                let mut libs: Vec<PathBuf> = rd
                    .filter_map(|e| e.ok().map(|e| e.path()))
                    .filter(|p| {
                        p.file_name().and_then(|n| n.to_str()).is_some_and(|n| {
                            n.starts_with("libonnxruntime.so")
                                || n == "onnxruntime.dll"
                                || n.starts_with("libonnxruntime.") && n.ends_with(".dylib")
                        })
                    })
                    .collect();
                libs.sort();
                if let Some(p) = libs.pop() {
                    return Ok(p);
                }
            }
        }
    }
    Err(format!("ONNX Runtime not found: no --ort-lib, no ORT_DYLIB_PATH, and python3 has no onnxruntime package; {HOW_TO_GET}"))
}

static ENV: OnceLock<Result<(Environment, PathBuf), String>> = OnceLock::new();

fn environment(lib: Option<&Path>) -> Result<&'static Environment, String> {
    let r = ENV.get_or_init(|| {
        let path = locate_library(lib)?;
        let env = ort::init_from(&path)
            .map_err(|e| format!("cannot load ONNX Runtime from {}: {e}", path.display()))?
            .with_name("odisp")
            .build()
            .map_err(|e| format!("cannot start ONNX Runtime from {}: {e}", path.display()))?;
        Ok((env, path))
    });
    r.as_ref().map(|(e, _)| e).map_err(Clone::clone)
}

/// The library the engine was loaded from (after the first [`OrtEngine::load`]).
pub fn library_path() -> Option<PathBuf> {
    ENV.get()
        .and_then(|r| r.as_ref().ok())
        .map(|(_, p)| p.clone())
}

/// How long ONNX Runtime's intra-op workers spin for more work before they sleep, in
/// microseconds. On a 2-core AMD EPYC (Zen 3), `odisp bench --iters 100`, 4-5 alternated rounds,
/// 2 detections: with ONNX Runtime's default its worker spun through the stages after each run
/// (preprocessing 0.61-0.76 ms, refinement 1.27-1.56 ms, FP32); 300 and 400 us gave 0.40-0.52 and
/// 0.79-1.03 ms, the stages' speed beside burn, with inference no slower; 800-1000 us freed
/// preprocessing but not refinement, and 50-200 us neither.
const SPIN_US: u32 = 400;
const SPIN_US_KEY: &str = "session.intra_op.spin_duration_us";

pub struct OrtEngine {
    session: Mutex<Session>,
    outputs: Vec<(String, String)>,
    eye: (usize, usize),
    /// Whether the graph's height and width are free ([`crate::onnx::export_any_size`]).
    any_size: bool,
    label: String,
}

impl OrtEngine {
    /// Open an exported model; returns the engine and the odisp metadata stored in it.
    pub fn load(
        model: &Path,
        lib: Option<&Path>,
        threads: usize,
    ) -> Result<(OrtEngine, ModelMeta), String> {
        if !model.is_file() {
            return Err(format!("{}: no such file", model.display()));
        }
        let env = environment(lib)?;
        let err = |e: &dyn std::fmt::Display| format!("{}: {e}", model.display());
        let session = Session::builder(env)
            .map_err(|e| err(&e))?
            .with_optimization_level(GraphOptimizationLevel::Level3)
            .map_err(|e| err(&e))?
            .with_intra_threads(threads.max(1))
            .map_err(|e| err(&e))?
            .with_inter_threads(1)
            .map_err(|e| err(&e))?
            // ONNX Runtime's workers spin for a while after a run ends, each holding a core the
            // stages after the network (decode, refinement) and before the next run
            // (preprocessing) need for their second thread: spin only as long as a run's gaps
            // between operators last.
            .with_config_entry(SPIN_US_KEY, SPIN_US.to_string())
            .map_err(|e| err(&e))?
            .commit_from_file(model)
            .map_err(|e| {
                format!(
                    "{}: not a model ONNX Runtime can load: {e}",
                    model.display()
                )
            })?;
        let md = session.metadata().map_err(|e| err(&e))?;
        let json = md.custom("odisp").ok_or_else(|| {
            format!(
                "{}: an ONNX model without odisp metadata (export it with `odisp export`)",
                model.display()
            )
        })?;
        let meta: ModelMeta = serde_json::from_str(&json)
            .map_err(|e| format!("{}: odisp metadata unreadable: {e}", model.display()))?;
        let maps = meta.priors.maps.len();
        let outputs: Vec<(String, String)> =
            (0..maps).map(|k| (conf_name(k), loc_name(k))).collect();
        for (c, l) in &outputs {
            for n in [c, l] {
                if !session.outputs().iter().any(|o| o.name() == n) {
                    return Err(format!(
                        "{}: no output `{n}` (was it exported by odisp?)",
                        model.display()
                    ));
                }
            }
        }
        let p = &meta.preset;
        // a free height or width shows as a negative dimension
        let any_size = session
            .inputs()
            .iter()
            .find(|i| i.name() == INPUT)
            .and_then(|i| i.dtype().tensor_shape())
            .is_some_and(|s| s.iter().skip(2).any(|&d| d < 0));
        // QDQ models carry QuantizeLinear nodes (the file name is only a hint)
        let int8 = is_quantized(model);
        drop(md);
        Ok((
            OrtEngine {
                session: Mutex::new(session),
                outputs,
                eye: (p.eye_width as usize, p.eye_height as usize),
                any_size,
                label: format!(
                    "onnxruntime CPU {} ({})",
                    if int8 { "INT8" } else { "FP32" },
                    odisp_core::plural::count_s(threads, "thread")
                ),
            },
            meta,
        ))
    }
}

/// Whether an ONNX file holds quantisation nodes (looks for the op type's name in the file).
pub fn is_quantized(path: &Path) -> bool {
    std::fs::read(path)
        .map(|b| b.windows(14).any(|w| w == b"QuantizeLinear"))
        .unwrap_or(false)
}

impl Engine for OrtEngine {
    fn describe(&self) -> String {
        self.label.clone()
    }

    fn raw(&self, inputs: &[Vec<f32>]) -> Vec<RawOutputs> {
        self.run(inputs, self.eye.0, self.eye.1)
    }

    fn raw_at(&self, inputs: &[Vec<f32>], eye_w: usize, eye_h: usize) -> Option<Vec<RawOutputs>> {
        self.any_size.then(|| self.run(inputs, eye_w, eye_h))
    }

    fn any_size(&self) -> bool {
        self.any_size
    }
}

impl OrtEngine {
    fn run(&self, inputs: &[Vec<f32>], eye_w: usize, eye_h: usize) -> Vec<RawOutputs> {
        let shape = [1, 3, 2 * eye_h, eye_w];
        let mut session = self.session.lock().expect("session lock");
        inputs
            .iter()
            .map(|x| {
                assert_eq!(
                    x.len(),
                    shape.iter().product::<usize>(),
                    "prepared input size"
                );
                // a view of the prepared input: no copy
                let t = TensorRef::from_array_view((shape, x.as_slice())).expect("input tensor");
                let out = session
                    .run(ort::inputs![INPUT => t])
                    .expect("ONNX Runtime run");
                self.outputs
                    .iter()
                    .map(|(c, l)| {
                        let (_, cv) = out[c.as_str()]
                            .try_extract_tensor::<f32>()
                            .expect("f32 scores");
                        let (_, lv) = out[l.as_str()]
                            .try_extract_tensor::<f32>()
                            .expect("f32 regression");
                        (cv.to_vec(), lv.to_vec())
                    })
                    .collect()
            })
            .collect()
    }
}

/// A detector on ONNX Runtime for an exported model.
pub fn detector(
    model: &Path,
    lib: Option<&Path>,
    threads: usize,
) -> crate::error::Result<Detector> {
    ort_detector(model, lib, threads).map_err(crate::error::NetError::Engine)
}

fn ort_detector(model: &Path, lib: Option<&Path>, threads: usize) -> Result<Detector, String> {
    let (engine, meta) = OrtEngine::load(model, lib, threads)?;
    Ok(Detector::with_engine(meta, Box::new(engine)))
}
