//! `multicapture info`: what a stack holds.

use std::path::PathBuf;

use std::io::Write;

use anyhow::Result;
use multicapture::io::stack_file::{FrameStats, ReadOptions};

/// Flags of `info`.
#[derive(clap::Args)]
pub struct Args {
    /// The stack: NAME.npy (sidecar NAME.json beside it), NAME.json, a
    /// multi-page TIFF or a folder of frames (these two need --meta), or
    /// camera raw files (a .dng, .kdc, ... file or a folder of a burst; in
    /// a build with `--features raw`).
    pub stack: PathBuf,
    /// Sidecar to use instead of the one beside the stack.
    #[arg(long, value_name = "FILE.json")]
    pub meta: Option<PathBuf>,
}

/// Runs `info`.
pub fn run(args: Args) -> Result<()> {
    let mut out = std::io::stdout().lock();
    if multicapture::io::raw::is_raw_input(&args.stack) {
        return raw_info(&mut out, &args);
    }
    let (loaded, stats) =
        super::read_stack_with_stats(&args.stack, args.meta.as_deref(), without_motion())?;
    print_stack(&mut out, &loaded, &stats)
}

/// `info` shows neither the dense motion truth (twice the stack's size) nor
/// the truth image (its shape only, checked against the frames on reading):
/// they are not read.
fn without_motion() -> ReadOptions {
    ReadOptions {
        motion_field: false,
        truth_image: false,
        ..ReadOptions::default()
    }
}

/// `info` of camera raw files: what each holds, then the stack they make
/// (a burst), or why one file alone makes none.
fn raw_info(out: &mut impl Write, args: &Args) -> Result<()> {
    use multicapture::io::raw;
    let frames = raw::describe(&args.stack)?;
    for f in &frames {
        print_raw_frame(out, f)?;
    }
    let why_not = match frames[0].layout.stack_cfa() {
        Err(why) => Some(why),
        Ok(_) if frames.len() == 1 => Some(
            "one raw file is one capture, and a stack needs at least 2: give the files of a burst (a folder of them)".to_string(),
        ),
        Ok(_) => None,
    };
    if let Some(why) = why_not {
        writeln!(out, "not a stack: {why}")?;
        return Ok(());
    }
    let opts = ReadOptions {
        uncalibrated: true,
        ..without_motion()
    };
    let (loaded, stats) = super::read_stack_with_stats(&args.stack, args.meta.as_deref(), opts)?;
    if let Some(info) = &loaded.raw {
        writeln!(
            out,
            "a destructive burst of {} captures; gain and read noise: {}",
            info.frames.len(),
            info.noise_numbers
        )?;
    }
    if !loaded.uncalibrated.is_empty() {
        writeln!(
            out,
            "{} below: placeholders (unknown)",
            loaded.uncalibrated.join(" and ")
        )?;
    }
    print_stack(out, &loaded, &stats)
}

/// One raw file's description.
fn print_raw_frame(out: &mut impl Write, f: &multicapture::io::raw::RawFrameInfo) -> Result<()> {
    let opt = |v: Option<String>| v.unwrap_or_else(|| "not given".to_string());
    writeln!(out, "{}: {}", f.path.display(), f.camera)?;
    writeln!(
        out,
        "  {} x {} pixels (active area at row {}, col {}), {}",
        f.rows, f.cols, f.offset.0, f.offset.1, f.layout
    )?;
    writeln!(
        out,
        "  black level {:?} DV ({}x{} pattern), white level {} DV, {} bits per sample ({})",
        f.black_dv,
        f.black_pattern.0,
        f.black_pattern.1,
        f.white_dv,
        f.bits_per_sample,
        if f.integer { "integer" } else { "float" }
    )?;
    writeln!(
        out,
        "  exposure {}, {}, taken {}",
        opt(f.exposure_s.map(|t| format!("{t} s"))),
        opt(f.iso.map(|i| format!("ISO {i}"))),
        opt(f.taken.clone())
    )?;
    match f.noise_profile {
        Some(n) => writeln!(
            out,
            "  noise profile (DNG NoiseProfile): gain {:.4} e-/DV, read noise {:.3} e-",
            n.gain_e_per_dv, n.read_noise_e
        )?,
        None => writeln!(
            out,
            "  no noise profile (gain and read noise not in the file)"
        )?,
    }
    Ok(())
}

/// `info` of a stack that has been read, and its frames' statistics.
fn print_stack(
    out: &mut impl Write,
    loaded: &multicapture::io::stack_file::LoadedStack,
    stats: &[FrameStats],
) -> Result<()> {
    let stack = &loaded.stack;
    let (frames, rows, cols) = stack.data().dim();
    writeln!(
        out,
        "shape (frames, rows, cols) = ({frames}, {rows}, {cols}): reset read + {} captures",
        stack.captures()
    )?;
    writeln!(out, "metadata:")?;
    writeln!(out, "{}", serde_json::to_string_pretty(stack.meta())?)?;
    if let Some(cfa) = stack.meta().cfa {
        writeln!(
            out,
            "colour filter array: {cfa} (a Bayer mosaic: reconstruct gives linear RGB)"
        )?;
    }
    if let Some(p) = &loaded.missing_truth_image {
        writeln!(out, "truth image: {} (missing)", p.display())?;
    } else if stack.meta().truth.is_some() {
        // read without its values; its shape is the frames' (checked)
        writeln!(out, "truth image: {rows}x{cols}")?;
    }
    let spread = |a: ndarray::ArrayView2<f32>| {
        let n = a.len() as f64;
        let m = a.iter().map(|&v| f64::from(v)).sum::<f64>() / n;
        let v = a.iter().map(|&v| (f64::from(v) - m).powi(2)).sum::<f64>() / (n - 1.0).max(1.0);
        (m, v.sqrt())
    };
    if let Some(g) = stack.maps().response() {
        let (m, sd) = spread(g);
        writeln!(
            out,
            "response map (PRNU): mean {m:.4}, spread {:.3}% (the estimators divide by it)",
            100.0 * sd / m
        )?;
    }
    if let Some(o) = stack.maps().dark_offset_e() {
        let (m, sd) = spread(o);
        writeln!(
            out,
            "dark-offset map (DSNU): mean {m:.3} e-, spread {sd:.3} e- (subtracted from destructive frames stored with CDS)"
        )?;
    }
    let unit = match stack.meta().units {
        multicapture::Units::Dv => "DV",
        multicapture::Units::Electrons => "e-",
    };
    writeln!(out, "per-frame statistics ({unit}):")?;
    writeln!(
        out,
        "{:>6} {:>12} {:>12} {:>12} {:>12}",
        "frame", "min", "max", "mean", "std"
    )?;
    for (k, st) in stats.iter().enumerate() {
        writeln!(
            out,
            "{k:>6} {:>12.3} {:>12.3} {:>12.3} {:>12.3}",
            st.min,
            st.max,
            st.mean(),
            st.std()
        )?;
    }
    super::print_warnings(&loaded.warnings());
    Ok(())
}
