//! `--json [FILE]`, with one meaning on every command that prints a report: with no FILE (or `-`)
//! the report goes to stdout as JSON instead of the text; with FILE it is written there and the
//! text report is printed as usual.

use anyhow::{bail, Context, Result};
use serde::Serialize;
use std::path::{Path, PathBuf};

#[derive(clap::Args, Debug, Clone, Default)]
pub struct JsonArg {
    /// Write the report as JSON: to stdout with no FILE (instead of the text report), or into
    /// FILE, a name ending in .json (beside the text report)
    #[arg(
        long = "json",
        value_name = "FILE",
        num_args = 0..=1,
        default_missing_value = "-"
    )]
    pub json: Option<PathBuf>,
}

impl JsonArg {
    /// JSON on stdout: the text report (and any header) stays off stdout.
    pub fn to_stdout(&self) -> bool {
        self.json.as_deref() == Some(Path::new("-"))
    }

    /// The file the JSON report goes to, if one was named.
    pub fn file(&self) -> Option<&Path> {
        self.json.as_deref().filter(|p| *p != Path::new("-"))
    }

    /// Refuse, before any work, a FILE that is one of the inputs, that exists (without
    /// `--force`), or whose name does not end in `.json` (most often an input that followed a
    /// bare `--json`).
    pub fn check(&self, force: bool, inputs: Option<&crate::outputs::Inputs>) -> Result<()> {
        let Some(f) = self.file() else {
            return Ok(());
        };
        match inputs {
            Some(i) => i.check_output(f, force)?,
            None => crate::outputs::refuse_overwrite(f, force)?,
        }
        let json = f
            .extension()
            .is_some_and(|e| e.eq_ignore_ascii_case("json"));
        if !json {
            bail!(
                "--json {}: expected a file name ending in .json for the report (or --json alone, or --json -, for stdout); an input that follows a bare --json is read as its file",
                f.display()
            );
        }
        Ok(())
    }

    /// Write `value` where `--json` says (nothing without `--json`). A file is written whole
    /// (a temporary file beside it, then renamed) and named on stderr.
    pub fn write(&self, value: &impl Serialize) -> Result<()> {
        let Some(dest) = &self.json else {
            return Ok(());
        };
        let text = serde_json::to_string_pretty(value)? + "\n";
        if self.to_stdout() {
            print!("{text}");
            return Ok(());
        }
        let tmp = dest.with_extension("json.partial");
        std::fs::write(&tmp, text).with_context(|| tmp.display().to_string())?;
        std::fs::rename(&tmp, dest).with_context(|| dest.display().to_string())?;
        eprintln!("wrote {}", dest.display());
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn f32_fields_keep_their_short_decimals() {
        #[derive(serde::Serialize)]
        struct S {
            t: f32,
        }
        let v = super::to_value(&S { t: 0.3 }).unwrap();
        assert_eq!(v.to_string(), r#"{"t":0.3}"#);
        // what this replaces
        assert_ne!(
            serde_json::to_value(S { t: 0.3 }).unwrap().to_string(),
            v.to_string()
        );
    }

    use super::*;
    use clap::Parser;

    #[derive(Parser)]
    struct Cli {
        #[command(flatten)]
        json: JsonArg,
        inputs: Vec<PathBuf>,
        #[arg(long)]
        force: bool,
    }

    fn parse(args: &[&str]) -> Cli {
        Cli::try_parse_from([&["t"], args].concat()).unwrap()
    }

    #[test]
    fn bare_json_is_stdout_and_a_value_is_a_file() {
        let c = parse(&["a.png", "--json"]);
        assert!(c.json.to_stdout() && c.json.file().is_none());
        assert_eq!(c.inputs, [PathBuf::from("a.png")]);
        let c = parse(&["--json", "--force", "a.png"]);
        assert!(c.json.to_stdout() && c.force);
        let c = parse(&["--json", "-"]);
        assert!(c.json.to_stdout());
        let c = parse(&["--json", "r.json", "a.png"]);
        assert_eq!(c.json.file(), Some(Path::new("r.json")));
        assert!(!c.json.to_stdout());
        assert!(parse(&["a.png"]).json.json.is_none());
    }

    #[test]
    fn a_file_that_is_not_json_or_exists_is_refused_and_written_whole() {
        let tmp = tempfile::tempdir().unwrap();
        // an input swallowed by a bare --json
        let c = parse(&["--json", "pair.png"]);
        let e = c.json.check(false, None).unwrap_err().to_string();
        assert!(e.contains("--json pair.png") && e.contains(".json"), "{e}");
        let f = tmp.path().join("r.json");
        let arg = JsonArg {
            json: Some(f.clone()),
        };
        arg.check(false, None).unwrap();
        arg.write(&serde_json::json!({"a": 1})).unwrap();
        let v: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&f).unwrap()).unwrap();
        assert_eq!(v["a"], 1);
        assert!(!tmp.path().join("r.json.partial").exists());
        let e = arg.check(false, None).unwrap_err().to_string();
        assert!(e.contains("--force"), "{e}");
        arg.check(true, None).unwrap();
    }
}

/// `value` as a JSON tree whose numbers read as written: an `f32` field becomes the shortest
/// decimal of that `f32` (0.3), not of its widened `f64` (0.30000001192092896), which is what
/// `serde_json::to_value` would store.
pub fn to_value(value: &impl Serialize) -> Result<serde_json::Value> {
    Ok(serde_json::from_str(&serde_json::to_string(value)?)?)
}
