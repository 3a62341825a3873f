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
    /// Dark series (shutter closed), repeatable: non-destructive ramps give
    /// the dark current, destructive frames the dark-offset map (DSNU).
    #[arg(long, value_name = "STACK")]
    pub dark: Vec<PathBuf>,
    /// Flat fields (uniformly lit), repeatable: they join the photon
    /// transfer and give the response map (PRNU), written beside each STACK
    /// as NAME.prnu.npy (and NAME.dsnu.npy from destructive darks) and named
    /// in its sidecar.
    #[arg(long, value_name = "STACK")]
    pub flat: Vec<PathBuf>,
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
    /// Given with --flat.
    flat: bool,
}

/// Reads every stack, calibrates, writes the sidecars and the page.
pub fn run(args: Args) -> Result<()> {
    let mut inputs = Vec::new();
    for (paths, role, flat) in [
        (&args.stacks, Role::Scene, false),
        (&args.flat, Role::Scene, true),
        (&args.dark, Role::Dark, false),
    ] {
        for p in paths {
            let loaded = stack_file::read_stack_uncalibrated(p, None)?;
            inputs.push(Input {
                path: p.clone(),
                loaded,
                role,
                flat,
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
    let wants_maps = !args.flat.is_empty()
        || inputs.iter().any(|i| {
            i.role == Role::Dark
                && i.loaded.stack.meta().mode == multicapture::ReadMode::Destructive
        });
    // the stacks that get the maps: those given as STACK whose sidecar names
    // none (any with --overwrite)
    let takes_maps = |i: &Input| {
        wants_maps
            && !args.no_write
            && i.role == Role::Scene
            && !i.flat
            && (args.overwrite || i.loaded.stack.meta().pixel_maps.is_none())
    };
    let map_paths = |i: &Input| {
        let stem = i.path.with_extension("");
        ["prnu", "dsnu"].map(|m| PathBuf::from(format!("{}.{m}.npy", stem.display())))
    };
    let mut input_files: Vec<PathBuf> = Vec::new();
    let mut outputs = vec![report.clone()];
    for i in &inputs {
        let files = paths::stack_files(&i.path.with_extension("npy"));
        if takes_maps(i) {
            let maps = map_paths(i);
            input_files.extend(files.into_iter().filter(|f| !maps.contains(f)));
            outputs.extend(maps);
        } else {
            input_files.extend(files);
        }
    }
    let input_refs: Vec<&Path> = input_files.iter().map(|p| p.as_path()).collect();
    let output_refs: Vec<&Path> = outputs.iter().map(|p| p.as_path()).collect();
    paths::check_outputs(&input_refs, &output_refs)?;

    let opts = CalibrateOptions {
        bins: args.bins,
        ..CalibrateOptions::default()
    };
    let stacks: Vec<_> = inputs.iter().map(|i| (&i.loaded.stack, i.role)).collect();
    let cal = calibrate::calibrate(&stacks, &opts)?;

    let maps = if wants_maps {
        Some(make_maps(&inputs, &cal)?)
    } else {
        None
    };
    let mut written = Vec::new();
    if !args.no_write {
        for i in &inputs {
            let map_files = match &maps {
                Some((m, _)) if takes_maps(i) => Some(write_maps(&i.path, m)?),
                _ => None,
            };
            if let Some(fields) = write_sidecar(i, &cal, map_files, args.overwrite)? {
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
        let mut v = serde_json::to_value(&cal)?;
        v["maps"] = serde_json::to_value(maps.as_ref().map(|(_, s)| s))?;
        writeln!(out, "{}", serde_json::to_string_pretty(&v)?)?;
    } else {
        print_table(&mut out, &cal)?;
        if let Some((_, s)) = &maps {
            let f = |v: Option<f64>| v.map_or("-".to_string(), |v| format!("{v:.4}"));
            writeln!(
                out,
                "maps: PRNU {}% (pixel se {}%), DSNU {} e- (pixel se {} e-)",
                f(s.prnu_pct),
                f(s.response_se_pct),
                f(s.dsnu_e),
                f(s.dark_offset_se_e)
            )?;
        }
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

/// The stack of `i` with the calibration's numbers in its sidecar, over
/// its frames (no copy).
fn calibrated<'a>(i: &'a Input, cal: &Calibration) -> Result<multicapture::CaptureStack<'a>> {
    let mut meta = i.loaded.stack.meta().clone();
    let fields = cal.apply(&mut meta, &i.loaded.uncalibrated, false);
    if let Some(f) = i.loaded.uncalibrated.iter().find(|f| !fields.contains(f)) {
        bail!(
            "maps: {} has no {f} and the calibration does not tell it",
            i.path.display()
        );
    }
    Ok(
        multicapture::CaptureStack::from_view(i.loaded.stack.data().view(), meta)?
            .with_maps(i.loaded.stack.maps().clone())?,
    )
}

/// The maps of the --flat series and the destructive --dark series, from
/// their frames with the calibrated numbers.
fn make_maps(
    inputs: &[Input],
    cal: &Calibration,
) -> Result<(
    multicapture::PixelMaps,
    multicapture::calibrate::maps::MapsSummary,
)> {
    let calibrated = |i| calibrated(i, cal);
    let flats = inputs
        .iter()
        .filter(|i| i.flat)
        .map(calibrated)
        .collect::<Result<Vec<_>>>()?;
    let darks = inputs
        .iter()
        .filter(|i| i.role == Role::Dark)
        .map(calibrated)
        .collect::<Result<Vec<_>>>()?;
    let f: Vec<_> = flats.iter().collect();
    let d: Vec<_> = darks.iter().collect();
    Ok(calibrate::maps::maps(&f, &d)?)
}

/// Writes `maps` beside the stack `path` (NAME.prnu.npy, NAME.dsnu.npy);
/// returns the sidecar section naming them.
fn write_maps(
    path: &Path,
    maps: &multicapture::PixelMaps,
) -> Result<multicapture::stack::PixelMapFiles> {
    let stem = path.with_extension("");
    let mut files = multicapture::stack::PixelMapFiles::default();
    let name = |p: &Path| {
        p.file_name()
            .unwrap_or_default()
            .to_string_lossy()
            .into_owned()
    };
    if let Some(g) = maps.response() {
        let p = PathBuf::from(format!("{}.prnu.npy", stem.display()));
        multicapture::io::image_file::write_npy_f32(&p, &g)?;
        files.response = Some(name(&p));
    }
    if let Some(o) = maps.dark_offset_e() {
        let p = PathBuf::from(format!("{}.dsnu.npy", stem.display()));
        multicapture::io::image_file::write_npy_f32(&p, &o)?;
        files.dark_offset_e = Some(name(&p));
    }
    Ok(files)
}

/// Fills the sidecar of `input` with the calibration (the null numbers, or
/// all with `overwrite`) and the map files, atomically, keeping everything
/// else; returns the fields written (`None` when the stack has no sidecar
/// file).
fn write_sidecar(
    input: &Input,
    cal: &Calibration,
    map_files: Option<multicapture::stack::PixelMapFiles>,
    overwrite: bool,
) -> Result<Option<Vec<&'static str>>> {
    let Some(path) = &input.loaded.sidecar_path else {
        return Ok(None);
    };
    let mut meta = input.loaded.stack.meta().clone();
    let mut fields = cal.apply(&mut meta, &input.loaded.uncalibrated, overwrite);
    if let Some(files) = map_files {
        meta.pixel_maps = Some(files);
        fields.push("pixel_maps");
    }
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
