//! One module per subcommand.

pub mod batch;
pub mod bench;
pub mod calibrate;
pub mod demo;
pub mod evaluate;
pub mod info;
pub mod reconstruct;
pub mod reproduce;
pub mod simulate;

use std::path::Path;

use multicapture::io::stack_file::{self, LoadedStack};

/// Reads a stack for a command that takes `--meta`: a sidecar missing beside
/// the data gets the hint to pass one. What the stack was read without (a
/// truth file the sidecar names that does not exist) is in
/// [`LoadedStack::warnings`], for the command to print once it has
/// succeeded (a failed command prints one line).
pub fn read_stack_with_meta(stack: &Path, meta: Option<&Path>) -> anyhow::Result<LoadedStack> {
    read_stack_as(stack, meta, false)
}

/// [`read_stack_with_meta`] that, with `uncalibrated`, also reads a stack
/// whose sidecar leaves gain or read noise null
/// ([`stack_file::read_stack_uncalibrated`]).
pub fn read_stack_as(
    stack: &Path,
    meta: Option<&Path>,
    uncalibrated: bool,
) -> anyhow::Result<LoadedStack> {
    let read = if uncalibrated {
        stack_file::read_stack_uncalibrated(stack, meta)
    } else {
        stack_file::read_stack(stack, meta)
    };
    read.map_err(|e| match e {
        multicapture::Error::MissingSidecar { .. } => {
            anyhow::anyhow!("{e}, or pass --meta FILE.json")
        }
        other => other.into(),
    })
}

/// Prints each warning as a `warning: ` line on stderr.
pub fn print_warnings(warnings: &[String]) {
    for w in warnings {
        eprintln!("warning: {w}");
    }
}
