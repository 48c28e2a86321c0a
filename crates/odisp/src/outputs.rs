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

/// Whether two paths name the same existing file (through links and `..`).
fn same_file(a: &Path, b: &Path) -> bool {
    match (a.canonicalize(), b.canonicalize()) {
        (Ok(x), Ok(y)) => x == y,
        _ => false,
    }
}

/// Refuse an output that is one of `inputs`.
pub fn refuse_own_input<'a>(
    output: &Path,
    inputs: impl IntoIterator<Item = &'a Path>,
) -> Result<()> {
    for i in inputs {
        if same_file(output, i) {
            bail!(
                "{} is also an input ({}); write the output to another path",
                output.display(),
                i.display()
            );
        }
    }
    Ok(())
}

/// [`refuse_overwrite`], then [`refuse_own_input`].
pub fn check_output<'a>(
    output: &Path,
    force: bool,
    inputs: impl IntoIterator<Item = &'a Path>,
) -> Result<()> {
    refuse_overwrite(output, force)?;
    refuse_own_input(output, inputs)
}
