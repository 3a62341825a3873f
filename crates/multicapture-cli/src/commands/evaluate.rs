//! `multicapture evaluate`: an image against a simulated stack's ground truth.

use std::path::PathBuf;

use std::io::Write;

use anyhow::{Result, bail};
use multicapture::io::{image_file, stack_file};
use multicapture::metrics;

/// Flags of `evaluate`.
#[derive(clap::Args)]
pub struct Args {
    /// The image to score (.exr, .tif, .npy or .png), in DV at the full exposure.
    pub image: PathBuf,
    /// The simulated stack whose truth to compare with (its NAME.json or NAME.npy).
    #[arg(long, value_name = "STACK.json")]
    pub truth: PathBuf,
    /// Print one JSON object {paper_std, rmse, psnr_db, ssim} instead of a table.
    #[arg(long)]
    pub json: bool,
}

/// Runs `evaluate`.
pub fn run(args: Args) -> Result<()> {
    let mut out = std::io::stdout().lock();
    let ext = args
        .truth
        .extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase);
    if !matches!(ext.as_deref(), Some("json" | "npy")) {
        bail!(
            "--truth {}: give the simulated stack's NAME.json or NAME.npy",
            args.truth.display()
        );
    }
    let image = image_file::read_image(&args.image)?;
    let loaded = stack_file::read_stack(&args.truth, None)?;
    let truth = loaded.truth_image()?;
    let m = metrics::evaluate(
        image.view(),
        truth.view(),
        loaded.stack.meta(),
        loaded.stack.captures(),
    )?;
    if args.json {
        writeln!(out, "{}", serde_json::to_string(&m)?)?;
    } else {
        writeln!(
            out,
            "paper_std {:>12.4}   (std of image - truth, DV vs scene levels, as the paper)",
            m.paper_std
        )?;
        writeln!(out, "rmse      {:>12.4}   (scene levels)", m.rmse)?;
        writeln!(out, "psnr_db   {:>12.4}   (peak 255)", m.psnr_db)?;
        writeln!(out, "ssim      {:>12.4}", m.ssim)?;
    }
    Ok(())
}
