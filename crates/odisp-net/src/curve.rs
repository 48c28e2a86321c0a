//! The training-curve picture of a run folder (`curve.png`): its `steps.jsonl` and `log.jsonl`
//! drawn by [`odisp_plot::training_curve`].

use std::path::Path;

use crate::error::{Context, Result};
use crate::train::EpochLog;
use odisp_plot::training_curve::{TrainingCurve, ValidationPoint};

fn read_lines(path: &Path) -> Result<Vec<serde_json::Value>> {
    if !path.exists() {
        return Ok(Vec::new());
    }
    let text = std::fs::read_to_string(path).with_context(|| path.display().to_string())?;
    text.lines()
        .filter(|l| !l.trim().is_empty())
        .enumerate()
        .map(|(i, l)| {
            serde_json::from_str(l).with_context(|| format!("{}:{}", path.display(), i + 1))
        })
        .collect()
}

/// The run in `dir` as a curve: the smoothed loss of `steps.jsonl` and the validations of
/// `log.jsonl`.
pub fn read(dir: &Path) -> Result<TrainingCurve> {
    let loss = read_lines(&dir.join("steps.jsonl"))?
        .iter()
        .filter_map(|v| Some((v["step"].as_f64()?, v["loss"].as_f64()?)))
        .collect();
    let log = dir.join("log.jsonl");
    let validations = read_lines(&log)?
        .into_iter()
        .map(|v| serde_json::from_value::<EpochLog>(v).with_context(|| log.display().to_string()))
        .map(|e| {
            e.map(|e| ValidationPoint {
                step: e.step as f64,
                precision: e.val_precision,
                recall: e.val_recall,
                mean_abs_dx: e.val_mean_abs_dx,
            })
        })
        .collect::<Result<_>>()?;
    Ok(TrainingCurve { loss, validations })
}

/// Draw `curve.png` (at `out`) for the run in `dir`.
pub fn draw(dir: &Path, out: &Path) -> Result<()> {
    odisp_plot::training_curve::draw(out, &read(dir)?)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_run_folder_is_read_as_its_losses_and_validations() {
        let tmp = tempfile::tempdir().unwrap();
        std::fs::write(
            tmp.path().join("steps.jsonl"),
            "{\"step\":10,\"loss\":5.0,\"lr\":0.001}\n{\"step\":20,\"loss\":4.0,\"lr\":0.001}\n",
        )
        .unwrap();
        let c = read(tmp.path()).unwrap();
        assert_eq!(c.loss, [(10.0, 5.0), (20.0, 4.0)]);
        assert!(c.validations.is_empty(), "no log.jsonl yet");
        std::fs::write(
            tmp.path().join("log.jsonl"),
            "{\"epoch\":1,\"step\":20,\"samples\":320,\"train_loss\":4.5,\"lr\":0.001,\"val_precision\":0.5,\"val_recall\":0.25,\"val_mean_abs_dx\":3.0,\"val_within_3px\":0.5,\"seconds\":12.0}\n",
        )
        .unwrap();
        let c = read(tmp.path()).unwrap();
        assert_eq!(
            c.validations,
            [ValidationPoint {
                step: 20.0,
                precision: 0.5,
                recall: 0.25,
                mean_abs_dx: Some(3.0)
            }]
        );
        let out = tmp.path().join("curve.png");
        draw(tmp.path(), &out).unwrap();
        assert!(out.exists());
        std::fs::write(tmp.path().join("log.jsonl"), "{\"epoch\": \"x\"}\n").unwrap();
        let e = read(tmp.path()).unwrap_err().to_string();
        assert!(e.contains("log.jsonl"), "{e}");
    }
}
