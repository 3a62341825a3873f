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

use multicapture::io::stack_file::{self, LoadedStack, ReadOptions};

/// Reads a stack for a command that takes `--meta` ([`ReadOptions`]: e.g.
/// without the dense motion truth, or a stack whose sidecar leaves gain or
/// read noise null): a sidecar missing beside the data gets the hint to
/// pass one. What the stack was read without (a truth file the sidecar
/// names that does not exist) is in [`LoadedStack::warnings`], for the
/// command to print once it has succeeded (a failed command prints one
/// line).
pub fn read_stack_with(
    stack: &Path,
    meta: Option<&Path>,
    opts: ReadOptions,
) -> anyhow::Result<LoadedStack> {
    stack_file::read_stack_with(stack, meta, opts).map_err(hint_meta)
}

/// [`read_stack_with`] and the statistics of each frame
/// ([`stack_file::read_stack_with_stats`]).
pub fn read_stack_with_stats(
    stack: &Path,
    meta: Option<&Path>,
    opts: ReadOptions,
) -> anyhow::Result<(LoadedStack, Vec<stack_file::FrameStats>)> {
    stack_file::read_stack_with_stats(stack, meta, opts).map_err(hint_meta)
}

/// A missing sidecar's error with the hint to pass one.
fn hint_meta(e: multicapture::Error) -> anyhow::Error {
    match e {
        multicapture::Error::MissingSidecar { .. } => {
            anyhow::anyhow!("{e}, or pass --meta FILE.json")
        }
        other => other.into(),
    }
}

/// Prints each warning as a `warning: ` line on stderr.
pub fn print_warnings(warnings: &[String]) {
    for w in warnings {
        eprintln!("warning: {w}");
    }
}
