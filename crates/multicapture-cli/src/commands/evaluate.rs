//! `multicapture evaluate`: an image against a simulated stack's ground truth.

use std::path::PathBuf;

use std::io::Write;

use anyhow::{Result, bail};
use multicapture::io::{image_file, stack_file};
use multicapture::metrics;

/// Flags of `evaluate`.
#[derive(clap::Args)]
pub struct Args {
    /// The image to score (.exr, .tif, .npy or .png), in DV at the full
    /// exposure; for a colour stack an RGB .npy (rows, cols, 3) or .exr
    /// (channels R, G, B).
    pub image: PathBuf,
    /// The simulated stack whose truth to compare with (its NAME.json or NAME.npy).
    #[arg(long, value_name = "STACK.json")]
    pub truth: PathBuf,
    /// Print one JSON object {paper_std, rmse, psnr_db, ssim} instead of a
    /// table; for a colour stack {rmse, psnr_db, psnr_db_r, psnr_db_g,
    /// psnr_db_b, rmse_rgb, psnr_db_luma, ssim_luma}.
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
    // the metrics need the truth image and the sidecar, not the dense
    // motion truth (twice the stack)
    let opts = stack_file::ReadOptions {
        motion_field: false,
        ..Default::default()
    };
    let loaded = stack_file::read_stack_with(&args.truth, None, opts)?;
    if loaded.stack.meta().cfa.is_some() {
        return evaluate_colour(&args, &loaded, &mut out);
    }
    let image = image_file::read_image(&args.image)?;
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

/// `evaluate` of an RGB image against a colour stack's RGB truth: all
/// channels, each channel and the luma.
fn evaluate_colour(
    args: &Args,
    loaded: &stack_file::LoadedStack,
    out: &mut impl Write,
) -> Result<()> {
    use multicapture::colour;
    let stack = &loaded.stack;
    let sidecar = loaded
        .sidecar_path
        .clone()
        .unwrap_or_else(|| stack_file::sidecar_path(&args.truth));
    let truth = colour::image::read_truth_rgb(&sidecar, stack.meta(), stack.rows(), stack.cols())?;
    let image = colour::image::read_rgb(&args.image)?;
    let m = colour::metrics::evaluate_colour(
        image.view(),
        truth.view(),
        stack.meta(),
        stack.captures(),
    )?;
    if args.json {
        writeln!(out, "{}", serde_json::to_string(&m)?)?;
        return Ok(());
    }
    writeln!(
        out,
        "rmse      {:>12.4}   (scene levels, all channels)",
        m.rmse
    )?;
    writeln!(
        out,
        "psnr_db   {:>12.4}   (peak 255, all channels)",
        m.psnr_db
    )?;
    for (name, p, r) in [
        ("r", m.psnr_db_r, m.rmse_rgb[0]),
        ("g", m.psnr_db_g, m.rmse_rgb[1]),
        ("b", m.psnr_db_b, m.rmse_rgb[2]),
    ] {
        writeln!(out, "psnr_db_{name} {p:>12.4}   (rmse {r:.4})")?;
    }
    writeln!(out, "psnr_luma {:>12.4}", m.psnr_db_luma)?;
    writeln!(out, "ssim_luma {:>12.4}", m.ssim_luma)?;
    Ok(())
}
