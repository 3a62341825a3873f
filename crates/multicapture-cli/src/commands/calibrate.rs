//! `multicapture calibrate`: gain, read noise, dark current and full well
//! from the stacks themselves (EMVA 1288 photon transfer), written into
//! their sidecars, with an HTML page of the photon-transfer plot.

use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use multicapture::calibrate::{self, CalibrateOptions, Calibration, Role};
use multicapture::io::atomic::write_atomic;
use multicapture::io::stack_file::{self, LoadedStack};

use crate::paths;

/// Flags of `calibrate`.
#[derive(clap::Args)]
pub struct Args {
    /// Stacks of one sensor: a scene (static or moving) or flat fields at
    /// several levels, each NAME.npy (or NAME.json) with its sidecar, whose
    /// gain_e_per_dv and read_noise_e may be null.
    #[arg(required = true, num_args = 1.., value_name = "STACK")]
    pub stacks: Vec<PathBuf>,
    /// Dark series (non-destructive ramps with the shutter closed), for the
    /// dark current; repeatable.
    #[arg(long, value_name = "STACK")]
    pub dark: Vec<PathBuf>,
    /// Print one JSON object (the numbers, their standard errors `*_se`,
    /// null where the input cannot tell, the notes and the fit) instead of
    /// the table.
    #[arg(long)]
    pub json: bool,
    /// Do not write the numbers into the sidecars (by default the null ones
    /// are filled in, with a `calibration` section recording what was
    /// measured).
    #[arg(long)]
    pub no_write: bool,
    /// Replace the numbers the sidecars give as well.
    #[arg(long, conflicts_with = "no_write")]
    pub overwrite: bool,
    /// The HTML page with the photon-transfer plot (default:
    /// NAME.calibration.html beside the first stack).
    #[arg(long, value_name = "FILE.html")]
    pub report: Option<PathBuf>,
    /// Signal bins of the photon-transfer curve.
    #[arg(long, default_value_t = CalibrateOptions::default().bins)]
    pub bins: usize,
}

/// A stack to calibrate, with the path of its sidecar.
struct Input {
    path: PathBuf,
    loaded: LoadedStack,
    role: Role,
}

/// Reads every stack, calibrates, writes the sidecars and the page.
pub fn run(args: Args) -> Result<()> {
    let mut inputs = Vec::new();
    for (paths, role) in [(&args.stacks, Role::Scene), (&args.dark, Role::Dark)] {
        for p in paths {
            let loaded = stack_file::read_stack_uncalibrated(p, None)?;
            inputs.push(Input {
                path: p.clone(),
                loaded,
                role,
            });
        }
    }
    let report = args.report.clone().unwrap_or_else(|| {
        let first = &args.stacks[0];
        let stem = first.with_extension("");
        PathBuf::from(format!("{}.calibration.html", stem.display()))
    });
    if report.extension().and_then(|e| e.to_str()) != Some("html") {
        bail!("--report {}: must end in .html", report.display());
    }
    let mut input_files: Vec<PathBuf> = Vec::new();
    for i in &inputs {
        input_files.extend(paths::stack_files(&i.path.with_extension("npy")));
    }
    let input_refs: Vec<&Path> = input_files.iter().map(|p| p.as_path()).collect();
    paths::check_outputs(&input_refs, &[report.as_path()])?;

    let opts = CalibrateOptions {
        bins: args.bins,
        ..CalibrateOptions::default()
    };
    let stacks: Vec<_> = inputs.iter().map(|i| (&i.loaded.stack, i.role)).collect();
    let cal = calibrate::calibrate(&stacks, &opts)?;

    let mut written = Vec::new();
    if !args.no_write {
        for i in &inputs {
            if let Some(fields) = write_sidecar(i, &cal, args.overwrite)? {
                written.push((i.loaded.sidecar_path.clone().unwrap_or_default(), fields));
            }
        }
    }
    let names: Vec<String> = inputs
        .iter()
        .map(|i| i.path.display().to_string())
        .collect();
    write_atomic(&report, |w| {
        w.write_all(calibrate::report::html(&cal, &names).as_bytes())
            .map_err(|e| multicapture::Error::io(&report, e))
    })?;

    let mut out = std::io::stdout().lock();
    if args.json {
        writeln!(out, "{}", serde_json::to_string_pretty(&cal)?)?;
    } else {
        print_table(&mut out, &cal)?;
        for (sidecar, fields) in &written {
            writeln!(
                out,
                "wrote {} into {}",
                fields.join(", "),
                sidecar.display()
            )?;
        }
        writeln!(out, "photon-transfer plot: {}", report.display())?;
    }
    Ok(())
}

fn print_table(out: &mut impl Write, cal: &Calibration) -> Result<()> {
    let s = &cal.summary;
    for (name, v, se) in [
        ("gain_e_per_dv", s.gain_e_per_dv, s.gain_e_per_dv_se),
        ("read_noise_e", s.read_noise_e, s.read_noise_e_se),
        (
            "dark_current_e_per_s",
            s.dark_current_e_per_s,
            s.dark_current_e_per_s_se,
        ),
        ("full_well_e", s.full_well_e, s.full_well_e_se),
    ] {
        match (v, se) {
            (Some(v), Some(se)) => writeln!(out, "{name:<22} {v:>12.4} +- {se:.3e}")?,
            _ => writeln!(out, "{name:<22} {:>12}", "null")?,
        }
    }
    for n in &cal.notes {
        writeln!(out, "note: {n}")?;
    }
    Ok(())
}

/// Fills the sidecar of `input` with the calibration (the null numbers, or
/// all with `overwrite`), atomically, keeping everything else; returns the
/// fields written (`None` when the stack has no sidecar file).
fn write_sidecar(
    input: &Input,
    cal: &Calibration,
    overwrite: bool,
) -> Result<Option<Vec<&'static str>>> {
    let Some(path) = &input.loaded.sidecar_path else {
        return Ok(None);
    };
    let mut meta = input.loaded.stack.meta().clone();
    let fields = cal.apply(&mut meta, &input.loaded.uncalibrated, overwrite);
    // the sidecar as read, with the fields replaced: file names and the
    // truth stay as the file has them
    let text = std::fs::read_to_string(path).with_context(|| format!("{}", path.display()))?;
    let mut value: serde_json::Value =
        serde_json::from_str(&text).with_context(|| format!("{}: not JSON", path.display()))?;
    let new = serde_json::to_value(&meta)?;
    for field in fields.iter().copied().chain(["calibration"]) {
        value[field] = new[field].clone();
    }
    let json = serde_json::to_string_pretty(&value)?;
    // what is written must read back
    stack_file::parse_sidecar(path, &json)?;
    write_atomic(path, |w| {
        w.write_all(json.as_bytes())
            .and_then(|()| w.write_all(b"\n"))
            .map_err(|e| multicapture::Error::io(path, e))
    })?;
    Ok(Some(fields))
}
