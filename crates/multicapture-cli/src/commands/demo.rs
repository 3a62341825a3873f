//! `multicapture demo`: the whole method on a built-in chart, as an HTML report.

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use multicapture::report::demo::{DemoConfig, run_demo};

use crate::progress::TerminalProgress;

/// Flags of `demo`.
#[derive(clap::Args)]
pub struct Args {
    /// Output folder (created if missing): index.html with its images, the
    /// simulated stack (stack.npy + stack.json) and each method's image (.npy).
    #[arg(long, default_value = "multicapture-demo", value_name = "DIR")]
    pub out: PathBuf,
    /// The colour version: the built-in colour chart (ColorChecker patches
    /// on a dead-leaves texture) under an RGGB mosaic, every method in
    /// colour, per-channel PSNR and z spreads.
    #[arg(long)]
    pub colour: bool,
    /// Seed of the simulated noise.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
}

/// Runs `demo`.
pub fn run(args: Args) -> Result<()> {
    if args.out.exists() && !args.out.is_dir() {
        bail!("--out {}: exists and is not a folder", args.out.display());
    }
    let progress = TerminalProgress::new(args.quiet);
    if args.colour {
        let demo = multicapture::report::colour_demo::run_colour_demo(args.seed, &progress)?;
        demo.write(&args.out)
            .with_context(|| format!("writing into {}", args.out.display()))?;
    } else {
        let mut cfg = DemoConfig::default();
        cfg.sensor.seed = args.seed;
        let demo = run_demo(&cfg, &progress)?;
        demo.write(&args.out)
            .with_context(|| format!("writing into {}", args.out.display()))?;
    }
    if !args.quiet {
        eprintln!("wrote {}", args.out.join("index.html").display());
    }
    Ok(())
}
