//! Whether ONNX Runtime runs the bundled INT8 model faster than the FP32 one on this machine.
//!
//! Measured, not guessed from the CPU's features: on one 2-core AVX2 machine without VNNI INT8 ran
//! slower than FP32 (18.3 against 16.3 ms), on another (AMD Zen 3, also AVX2 without VNNI) 1.4x
//! faster. The first default run on a machine times both models (in alternated blocks, on a blank
//! input at the preset's size, after a warm-up) and keeps the answer in a small cache file keyed by the
//! CPU, the thread count, the ONNX Runtime library and the two model files, so later runs only
//! read it. `ODISP_INT8=1` or `0` skips the check.

use anyhow::Result;
use odisp_net::detector::Detector;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// INT8 is chosen when its median inference time is below this share of FP32's.
pub const INT8_MARGIN: f64 = 0.9;
/// Blocks per model, and timed inferences per block (after [`WARMUP`] untimed ones).
const BLOCKS: usize = 2;
const ROUNDS: usize = 4;
const WARMUP: usize = 2;
/// The cache file's name, in [`cache_dir`].
pub const CACHE_FILE: &str = "int8-check.json";

/// The answer and the reason in words, for the header line.
#[derive(Debug, Clone, PartialEq)]
pub struct Verdict {
    pub int8: bool,
    pub why: String,
}

/// One machine's measurement, as cached.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
struct Measured {
    fp32_ms: f64,
    int8_ms: f64,
}

impl Measured {
    fn int8(&self) -> bool {
        self.int8_ms < INT8_MARGIN * self.fp32_ms
    }

    fn verdict(&self, cached: Option<&Path>) -> Verdict {
        let int8 = self.int8();
        let when = match cached {
            Some(p) => format!("measured on this machine, cached in {}", p.display()),
            None => "measured on this machine just now".to_string(),
        };
        Verdict {
            int8,
            why: format!(
                "{}: INT8 inference {:.1} ms against FP32 {:.1} ms ({when}; ODISP_INT8=0 or 1 decides instead)",
                if int8 { "INT8" } else { "FP32" },
                self.int8_ms,
                self.fp32_ms
            ),
        }
    }
}

/// Decide between the FP32 and INT8 files; `load` opens a model on ONNX Runtime. Falls back to
/// FP32 (and says why) when a model cannot be loaded.
pub fn decide(
    lib: &Path,
    fp32: &Path,
    int8: &Path,
    load: impl Fn(&Path) -> Result<Detector>,
) -> Verdict {
    if let Some(v) = forced() {
        return v;
    }
    let key = cache_key(lib, fp32, int8);
    let file = cache_dir().map(|d| d.join(CACHE_FILE));
    let mut cache = file.as_deref().map(read_cache).unwrap_or_default();
    if let Some(m) = cache.get(&key) {
        return m.verdict(file.as_deref());
    }
    let m = match measure(fp32, int8, &load) {
        Ok(m) => m,
        Err(e) => {
            return Verdict {
                int8: false,
                why: format!("FP32: the INT8 check could not run ({e:#})"),
            }
        }
    };
    cache.insert(key, m.clone());
    let written = file.as_deref().filter(|f| write_cache(f, &cache).is_ok());
    m.verdict(written)
}

/// `ODISP_INT8=1` / `0`.
fn forced() -> Option<Verdict> {
    let v = std::env::var("ODISP_INT8").ok()?;
    let int8 = match v.trim() {
        "1" => true,
        "0" => false,
        _ => return None,
    };
    Some(Verdict {
        int8,
        why: format!(
            "{}: ODISP_INT8={}",
            if int8 { "INT8" } else { "FP32" },
            v.trim()
        ),
    })
}

/// Median inference times of the two models: each timed in its own session, the other closed
/// (ONNX Runtime's workers spin between runs and would slow the other's), in two blocks per
/// model alternated, so that a change in the machine's speed falls on both.
fn measure(
    fp32: &Path,
    int8: &Path,
    load: &impl Fn(&Path) -> Result<Detector>,
) -> Result<Measured> {
    let mut times = [Vec::new(), Vec::new()];
    for _ in 0..BLOCKS {
        for (model, t) in [fp32, int8].into_iter().zip(times.iter_mut()) {
            let d = load(model)?;
            let p = &d.meta.preset;
            let input = vec![0f32; 3 * 2 * p.eye_height as usize * p.eye_width as usize];
            for k in 0..WARMUP + ROUNDS {
                let start = Instant::now();
                d.raw(std::slice::from_ref(&input));
                if k >= WARMUP {
                    t.push(start.elapsed().as_secs_f64() * 1e3);
                }
            }
        }
    }
    let [mut a, mut b] = times;
    Ok(Measured {
        fp32_ms: median(&mut a),
        int8_ms: median(&mut b),
    })
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// What the answer depends on: the CPU, the threads, the library and the two files.
fn cache_key(lib: &Path, fp32: &Path, int8: &Path) -> String {
    let file = |p: &Path| {
        let m = std::fs::metadata(p).ok();
        let len = m.as_ref().map_or(0, |m| m.len());
        let modified = m
            .and_then(|m| m.modified().ok())
            .and_then(|t| t.duration_since(std::time::UNIX_EPOCH).ok())
            .map_or(0, |d| d.as_secs());
        format!("{} ({len} bytes, modified {modified})", p.display())
    };
    format!(
        "cpu {}; {} threads; onnxruntime {}; {}; {}",
        cpu_name(),
        rayon::current_num_threads(),
        file(lib),
        file(fp32),
        file(int8)
    )
}

fn cpu_name() -> String {
    std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("model name") || l.starts_with("Model"))
                .and_then(|l| l.split_once(':'))
                .map(|(_, v)| v.trim().to_string())
        })
        .unwrap_or_else(|| std::env::consts::ARCH.to_string())
}

/// `$ODISP_CACHE_DIR`, else `$XDG_CACHE_HOME/odisp`, else `$HOME/.cache/odisp`.
pub fn cache_dir() -> Option<PathBuf> {
    let var = |k: &str| {
        std::env::var_os(k)
            .filter(|v| !v.is_empty())
            .map(PathBuf::from)
    };
    var("ODISP_CACHE_DIR")
        .or_else(|| var("XDG_CACHE_HOME").map(|d| d.join("odisp")))
        .or_else(|| var("HOME").map(|h| h.join(".cache").join("odisp")))
}

/// The cache's entries; an unreadable or broken file reads as empty (it is rewritten).
fn read_cache(path: &Path) -> BTreeMap<String, Measured> {
    std::fs::read_to_string(path)
        .ok()
        .and_then(|s| serde_json::from_str(&s).ok())
        .unwrap_or_default()
}

/// Write the cache whole: to a temporary file beside it, then renamed over it, so that two runs
/// at once never leave half a file.
fn write_cache(path: &Path, cache: &BTreeMap<String, Measured>) -> Result<()> {
    let dir = path.parent().unwrap_or(Path::new("."));
    std::fs::create_dir_all(dir)?;
    let tmp = dir.join(format!(".{CACHE_FILE}.{}", std::process::id()));
    std::fs::write(&tmp, serde_json::to_string_pretty(cache)?)?;
    std::fs::rename(&tmp, path)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn int8_needs_a_clear_margin_and_the_reason_names_both_times() {
        let m = |fp32_ms, int8_ms| Measured { fp32_ms, int8_ms };
        assert!(m(7.0, 5.0).int8());
        assert!(!m(7.0, 6.5).int8(), "within the margin: FP32");
        assert!(!m(16.3, 18.3).int8());
        let v = m(7.0, 5.0).verdict(Some(Path::new("/c/int8-check.json")));
        assert!(v.int8);
        assert!(
            v.why
                .starts_with("INT8: INT8 inference 5.0 ms against FP32 7.0 ms"),
            "{}",
            v.why
        );
        assert!(v.why.contains("cached in /c/int8-check.json"), "{}", v.why);
    }

    #[test]
    fn the_cache_is_written_whole_and_read_back_and_a_broken_one_reads_as_empty() {
        let dir = tempfile::tempdir().unwrap();
        let f = dir.path().join("sub").join(CACHE_FILE);
        let mut c = BTreeMap::new();
        c.insert(
            "k".to_string(),
            Measured {
                fp32_ms: 7.0,
                int8_ms: 5.0,
            },
        );
        write_cache(&f, &c).unwrap();
        assert_eq!(read_cache(&f), c);
        // no temporary file left beside it
        assert_eq!(std::fs::read_dir(f.parent().unwrap()).unwrap().count(), 1);
        std::fs::write(&f, "{ half").unwrap();
        assert!(read_cache(&f).is_empty());
        assert!(read_cache(&dir.path().join("missing.json")).is_empty());
    }

    #[test]
    fn the_key_changes_with_a_model_file() {
        let dir = tempfile::tempdir().unwrap();
        let (a, b) = (dir.path().join("a.onnx"), dir.path().join("b.onnx"));
        std::fs::write(&a, "12").unwrap();
        std::fs::write(&b, "34").unwrap();
        let k1 = cache_key(&a, &a, &b);
        std::fs::write(&b, "3456").unwrap();
        assert_ne!(k1, cache_key(&a, &a, &b));
    }
}
