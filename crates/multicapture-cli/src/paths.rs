//! Guards for output paths: never overwrite an input, never write into a
//! missing folder halfway through a run.

use std::path::{Path, PathBuf};

use anyhow::{Result, bail};

/// The absolute, symlink-resolved form of `path` if it exists, else the
/// canonical parent joined with the file name (so not-yet-written outputs
/// compare correctly).
fn resolved(path: &Path) -> PathBuf {
    if let Ok(p) = path.canonicalize() {
        return p;
    }
    let parent = path.parent().filter(|p| !p.as_os_str().is_empty());
    let parent = parent
        .map(|p| p.canonicalize().unwrap_or_else(|_| p.to_path_buf()))
        .unwrap_or_else(|| std::env::current_dir().unwrap_or_default());
    match path.file_name() {
        Some(name) => parent.join(name),
        None => parent,
    }
}

/// Fails when any output would overwrite any input, when two outputs are the
/// same file, when an output is an existing folder, or when an output's folder
/// does not exist. Call before any work starts.
pub fn check_outputs(inputs: &[&Path], outputs: &[&Path]) -> Result<()> {
    let inputs: Vec<PathBuf> = inputs.iter().map(|p| resolved(p)).collect();
    let mut seen: Vec<PathBuf> = Vec::new();
    for out in outputs {
        let r = resolved(out);
        if inputs.contains(&r) {
            bail!(
                "output {} is also an input; choose another output path",
                out.display()
            );
        }
        if seen.contains(&r) {
            bail!(
                "output {} is given twice; give each output its own path",
                out.display()
            );
        }
        if out.is_dir() {
            bail!(
                "output {} is an existing folder; give a file path",
                out.display()
            );
        }
        seen.push(r);
        if let Some(parent) = out.parent().filter(|p| !p.as_os_str().is_empty())
            && !parent.is_dir()
        {
            bail!(
                "output folder {} does not exist (for {})",
                parent.display(),
                out.display()
            );
        }
    }
    Ok(())
}

/// The files a stack occupies: `NAME.npy`, `NAME.json`, `NAME.truth.npy`,
/// `NAME.motion.npy`, `NAME.prnu.npy`, `NAME.dsnu.npy`.
pub fn stack_files(npy: &Path) -> Vec<PathBuf> {
    let stem = npy.with_extension("");
    vec![
        npy.to_path_buf(),
        stem.with_extension("json"),
        PathBuf::from(format!("{}.truth.npy", stem.display())),
        PathBuf::from(format!("{}.truth_rgb.npy", stem.display())),
        PathBuf::from(format!("{}.motion.npy", stem.display())),
        PathBuf::from(format!("{}.prnu.npy", stem.display())),
        PathBuf::from(format!("{}.dsnu.npy", stem.display())),
    ]
}
