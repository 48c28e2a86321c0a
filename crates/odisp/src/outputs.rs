//! The rules every command's output files follow: nothing is replaced without --force, and no
//! output may be one of the command's own inputs (not even with --force).

use anyhow::{bail, Result};
use std::path::Path;

/// Refuse an existing `path` unless `force`.
pub fn refuse_overwrite(path: &Path, force: bool) -> Result<()> {
    if path.exists() && !force {
        bail!(
            "{} already exists; pass --force to replace it or choose another path",
            path.display()
        );
    }
    Ok(())
}

/// A command's input files, resolved once (through links and `..`) so that each output is
/// compared with them without touching the file system again for the inputs.
pub struct Inputs(Vec<(std::path::PathBuf, std::path::PathBuf)>);

impl Inputs {
    pub fn new<'a>(paths: impl IntoIterator<Item = &'a Path>) -> Self {
        Inputs(
            paths
                .into_iter()
                .filter_map(|p| p.canonicalize().ok().map(|c| (c, p.to_path_buf())))
                .collect(),
        )
    }

    /// [`refuse_overwrite`], then refuse an output that is one of the inputs.
    pub fn check_output(&self, output: &Path, force: bool) -> Result<()> {
        refuse_overwrite(output, force)?;
        let Ok(out) = output.canonicalize() else {
            return Ok(()); // not there yet: not an input
        };
        if let Some((_, input)) = self.0.iter().find(|(c, _)| *c == out) {
            bail!(
                "{} is also an input ({}); write the output to another path",
                output.display(),
                input.display()
            );
        }
        Ok(())
    }
}

/// [`Inputs::check_output`] for a command whose inputs are few.
pub fn check_output<'a>(
    output: &Path,
    force: bool,
    inputs: impl IntoIterator<Item = &'a Path>,
) -> Result<()> {
    Inputs::new(inputs).check_output(output, force)
}
