//! `multicapture reconstruct`: a stack in, the photocurrent image out.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, anyhow, bail};
use multicapture::colour;
use multicapture::io::image_file;
use multicapture::io::raw::{CameraColour, DngMetadata, write_linear_dng};
use multicapture::io::stack_file::ReadOptions;
use multicapture::pipeline::{self, EstimatorKind, MotionMethod, ReconstructOptions};

use super::batch;
use crate::paths;
use crate::progress::TerminalProgress;

/// Flags of `reconstruct`.
#[derive(clap::Args)]
pub struct Args {
    /// The stack: NAME.npy (sidecar NAME.json beside it), NAME.json, an
    /// up-the-ramp NAME.fits, a multi-page TIFF or a folder of frames (these
    /// two need --meta), or a camera raw burst: a folder of raw files or
    /// several of them (.dng, .kdc, ...; in a build with `--features raw`;
    /// --meta then gives the numbers the files lack, such as gain_e_per_dv
    /// and read_noise_e). With
    /// --out-dir: any number of stacks, each a NAME.npy, a glob of them
    /// ('runs/*.npy', quoted; wildcards * and ? in the file name) or a
    /// folder (its NAME.npy files with a NAME.json beside them).
    #[arg(required = true, num_args = 1.., value_name = "STACK")]
    pub stacks: Vec<PathBuf>,
    /// Sidecar to use instead of the one beside the stack.
    #[arg(long, value_name = "FILE.json")]
    pub meta: Option<PathBuf>,
    /// Estimator: first (the single short capture, scaled to N*tau), last (the
    /// single long capture), liu (per-pixel recursive, stops at motion or
    /// saturation), blue (best linear unbiased, with variance), paper (the
    /// paper's averaging and recursive weights, eq. 2.2.15).
    #[arg(long, default_value = "blue")]
    pub estimator: String,
    /// Motion compensation: auto (ours: accumulated differentials, robust
    /// global model plus local motion, sub-pixel), none, paper (the paper's
    /// 3x3 block matcher), oracle (the truth motion in the sidecar of a
    /// simulated stack). Default: auto, or paper with --estimator paper.
    /// first, last and liu are per-pixel and ignore it.
    #[arg(long)]
    pub motion: Option<String>,
    /// Output image, by extension: .exr or .tif (f32), .npy (f32), .png
    /// (16-bit, clipped). DV at the full exposure N*tau; may exceed the ADC
    /// range. .fits: the rate (DN/s) and its variance (SCI and VAR
    /// extensions), every integration of an up-the-ramp input. A colour
    /// stack (its sidecar names a cfa) gives linear camera RGB: .exr
    /// (channels R, G, B), .tif (3 f32 samples), .npy (rows, cols, 3), .png
    /// (an 8-bit sRGB preview); --variance is then (rows, cols, 3). .dng
    /// (a build with `--features raw`): a linear DNG (16-bit LinearRaw,
    /// the camera's colour matrix) that raw editors open.
    #[arg(long, value_name = "IMAGE", required_unless_present = "out_dir")]
    pub out: Option<PathBuf>,
    /// Batch mode: reconstruct every stack given into DIR/NAME.EXT (EXT
    /// from --format); a stack that fails is reported and the rest are done;
    /// the exit status is 1 if any failed.
    #[arg(long, value_name = "DIR", conflicts_with_all = ["out", "variance", "chi2", "kept", "motion_field", "choice", "preview"])]
    pub out_dir: Option<PathBuf>,
    /// With --out-dir: the image format, exr, tif, npy, png or dng.
    #[arg(long, default_value = "exr", requires = "out_dir")]
    pub format: String,
    /// With --out-dir: diagnostics to write beside each image, comma
    /// separated: variance (NAME.var.npy), chi2 (NAME.chi2.npy), kept
    /// (NAME.kept.npy), motion-field (NAME.motion-field.npy), preview
    /// (NAME.preview.png).
    #[arg(long, value_delimiter = ',', value_name = "LIST", requires = "out_dir")]
    pub write: Vec<String>,
    /// With --out-dir: skip a stack whose image exists already (resume a batch).
    #[arg(long, requires = "out_dir")]
    pub skip_existing: bool,
    /// Write the variance of each estimate (output units squared), .npy.
    #[arg(long, value_name = "FILE.npy")]
    pub variance: Option<PathBuf>,
    /// Write the goodness-of-fit chi-square of each estimate, .npy.
    #[arg(long, value_name = "FILE.npy")]
    pub chi2: Option<PathBuf>,
    /// Write how many reads (increments) each pixel's estimate kept, .npy.
    #[arg(long, value_name = "FILE.npy")]
    pub kept: Option<PathBuf>,
    /// Write the motion the estimator followed, .npy f32 (N, rows, cols, 2):
    /// where the scene point seen at (row, col) during capture 1 is during
    /// capture k, relative to (row, col), as (drow, dcol); NaN = off the sensor.
    #[arg(long, value_name = "FILE.npy")]
    pub motion_field: Option<PathBuf>,
    /// Write which candidate each pixel took, .npy u8 (auto motion only): 0
    /// the track combined with the pixel's own ramp, 1 the own ramp to its
    /// first jump, 2 the static ramp, 3 the first capture, 4 and 5 the early
    /// ramps over 2 and 4 captures.
    #[arg(long, value_name = "FILE.npy")]
    pub choice: Option<PathBuf>,
    /// Write an 8-bit tone-mapped preview, .png.
    #[arg(long, value_name = "FILE.png")]
    pub preview: Option<PathBuf>,
    /// Print the wall-clock time of each stage (load, motion, estimate,
    /// write) to stderr.
    #[arg(long)]
    pub timings: bool,
    /// Where the sidecar leaves gain_e_per_dv or read_noise_e null, measure
    /// them from the stack first (as `multicapture calibrate` does; the
    /// sidecar is not changed). Without it such a stack is an error.
    #[arg(long)]
    pub calibrate: bool,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
}

fn require_ext(flag: &str, path: &Path, valid: &[&str]) -> Result<()> {
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .map(|e| e.to_ascii_lowercase());
    match ext {
        Some(e) if valid.contains(&e.as_str()) => Ok(()),
        _ => bail!(
            "{flag} {}: unsupported extension (valid: {})",
            path.display(),
            valid
                .iter()
                .map(|e| format!(".{e}"))
                .collect::<Vec<_>>()
                .join(", ")
        ),
    }
}

/// Runs `reconstruct`: one stack, or with `--out-dir` a batch.
pub fn run(args: Args) -> Result<()> {
    let estimator = EstimatorKind::parse(&args.estimator)?;
    let motion = match &args.motion {
        Some(m) => MotionMethod::parse(m)?,
        None => MotionMethod::default_for(estimator),
    };
    let opts = ReconstructOptions { motion, estimator };
    if let Some(dir) = &args.out_dir {
        return batch::run(&args, dir, &opts);
    }
    // several raw files with --out: the frames of one burst
    let is_raw_file = |p: &PathBuf| !p.is_dir() && multicapture::io::raw::has_raw_extension(p);
    let (stack, burst) = match args.stacks.as_slice() {
        [one] => (one, Vec::new()),
        many if many.iter().all(is_raw_file) => (&many[0], many.to_vec()),
        many => bail!(
            "{} stacks given with --out; give one (or the raw files of one burst), or several with --out-dir DIR",
            many.len()
        ),
    };
    let job = Job {
        stack: stack.clone(),
        burst,
        out: args.out.clone().context("--out or --out-dir is required")?,
        variance: args.variance.clone(),
        chi2: args.chi2.clone(),
        kept: args.kept.clone(),
        motion_field: args.motion_field.clone(),
        preview: args.preview.clone(),
        choice: args.choice.clone(),
        timings: args.timings,
    };
    let warnings = run_one(
        &job,
        args.meta.as_deref(),
        &opts,
        args.calibrate,
        args.quiet,
    )?;
    super::print_warnings(&warnings);
    if !args.quiet {
        let outputs = [
            Some(&job.out),
            job.variance.as_ref(),
            job.chi2.as_ref(),
            job.kept.as_ref(),
            job.motion_field.as_ref(),
            job.preview.as_ref(),
        ];
        let names: Vec<String> = outputs
            .into_iter()
            .flatten()
            .map(|p| p.display().to_string())
            .collect();
        eprintln!("wrote {}", names.join(", "));
    }
    Ok(())
}

/// One stack's reconstruction: the stack and where each output goes.
pub struct Job {
    /// The stack (as the positional argument of single mode).
    pub stack: PathBuf,
    /// The raw files of one burst, when several were given (`stack` is the
    /// first); empty otherwise.
    pub burst: Vec<PathBuf>,
    /// The image.
    pub out: PathBuf,
    /// `--variance`.
    pub variance: Option<PathBuf>,
    /// `--chi2`.
    pub chi2: Option<PathBuf>,
    /// `--kept`.
    pub kept: Option<PathBuf>,
    /// `--motion-field`.
    pub motion_field: Option<PathBuf>,
    /// `--preview`.
    pub preview: Option<PathBuf>,
    /// `--choice`.
    pub choice: Option<PathBuf>,
    /// `--timings`: print the stage times.
    pub timings: bool,
}

/// Checks one job's paths, reconstructs and writes its outputs (all of them
/// or none). Returns the warnings for the caller to print once it has
/// succeeded (a truth file the sidecar names that does not exist, pixels
/// with no unsaturated read).
pub fn run_one(
    job: &Job,
    meta: Option<&Path>,
    opts: &ReconstructOptions,
    calibrate: bool,
    quiet: bool,
) -> Result<Vec<String>> {
    let estimator = opts.estimator;
    require_ext(
        "--out",
        &job.out,
        &["exr", "tif", "tiff", "npy", "png", "fits", "dng"],
    )?;
    if is_dng(&job.out) && !multicapture::io::raw::WRITES_DNG {
        return Err(multicapture::Error::DngFeatureOff {
            path: job.out.clone(),
        }
        .into());
    }
    let npy_outputs = [
        ("--variance", &job.variance),
        ("--chi2", &job.chi2),
        ("--kept", &job.kept),
        ("--motion-field", &job.motion_field),
        ("--choice", &job.choice),
    ];
    for (flag, p) in &npy_outputs {
        if let Some(p) = p {
            require_ext(flag, p, &["npy"])?;
        }
    }
    if let Some(p) = &job.preview {
        require_ext("--preview", p, &["png"])?;
    }
    let mut outputs: Vec<&Path> = vec![&job.out];
    outputs.extend(npy_outputs.iter().filter_map(|(_, p)| p.as_deref()));
    outputs.extend(job.preview.as_deref());
    let mut inputs: Vec<PathBuf> = vec![job.stack.clone()];
    if job.stack.is_file() {
        inputs.extend(paths::stack_files(&job.stack.with_extension("npy")));
    }
    inputs.extend(job.burst.iter().cloned());
    inputs.extend(meta.map(Path::to_path_buf));
    let input_refs: Vec<&Path> = inputs.iter().map(|p| p.as_path()).collect();
    paths::check_outputs(&input_refs, &outputs)?;
    if job.stack.is_dir() {
        for out in &outputs {
            if out.parent().and_then(|p| p.canonicalize().ok()) == job.stack.canonicalize().ok() {
                bail!(
                    "output {} is inside the input frame folder; write it elsewhere",
                    out.display()
                );
            }
        }
    }

    let load_started = std::time::Instant::now();
    let mut loaded = if job.burst.is_empty() {
        // only the oracle motion uses the dense truth field (twice the stack);
        // nothing here uses the truth image
        let read = ReadOptions {
            uncalibrated: calibrate,
            motion_field: opts.motion == MotionMethod::Oracle,
            truth_image: false,
            ..ReadOptions::default()
        };
        super::read_stack_with(&job.stack, meta, read)?
    } else {
        multicapture::io::raw::read_raw_burst(&job.burst, meta, calibrate)?
    };
    let load_s = load_started.elapsed().as_secs_f64();
    let mut calibration_notes = Vec::new();
    if !loaded.uncalibrated.is_empty() {
        calibration_notes.push(calibrate_in_place(&mut loaded)?);
    }
    if opts.motion == MotionMethod::Oracle
        && estimator == EstimatorKind::Blue
        && let Some(p) = &loaded.missing_motion_field
    {
        bail!(
            "--motion oracle: the sidecar's truth.motion.file names {}, which does not exist",
            p.display()
        );
    }
    let progress = TerminalProgress::new(quiet);
    let truth_field = loaded.motion_field.as_ref().map(|f| f.view());
    // a mosaic stack (its sidecar names a CFA) is reconstructed in colour
    let colour = match loaded.stack.meta().cfa {
        Some(cfa) => {
            if is_fits(&job.out) {
                bail!(
                    "--out {}: a colour ({cfa}) stack gives an RGB image: .exr, .tif, .npy (rows, cols, 3), .dng or a .png preview",
                    job.out.display()
                );
            }
            Some(colour::reconstruct_colour(
                &loaded.stack,
                truth_field,
                opts,
                &progress,
            )?)
        }
        None => None,
    };
    let plain = match colour {
        Some(_) => None,
        None => Some(pipeline::reconstruct(
            &loaded.stack,
            truth_field,
            opts,
            &progress,
        )?),
    };
    let out = match (&colour, &plain) {
        (Some(c), _) => &c.mosaic,
        (None, Some(p)) => p,
        (None, None) => unreachable!("one of the two ran"),
    };
    let rec = &out.reconstruction;
    let blind = rec.kept_reads.iter().filter(|&&k| k == 0).count();
    if blind == rec.kept_reads.len() {
        bail!(
            "{}: no pixel has an unsaturated read (every pixel is at or above the saturation level, {} electrons, from its first capture); nothing to estimate",
            job.stack.display(),
            loaded
                .stack
                .meta()
                .saturation_e()
                .map_or_else(|| "none".to_string(), |e| format!("{e}"))
        );
    }
    let mut warnings = calibration_notes;
    warnings.extend(loaded.warnings());
    if blind > 0 {
        warnings.push(format!(
            "{blind} of {} pixels have no unsaturated read (saturated from their first capture): their values are not estimates (--kept shows 0 reads there, --variance inf)",
            rec.kept_reads.len()
        ));
    }
    if job.timings {
        eprintln!("load: {load_s:.3} s");
        for t in &out.timings {
            eprintln!("{}: {:.3} s", t.stage, t.seconds);
        }
    }

    if job.variance.is_some() && rec.variance_dv2.is_none() {
        bail!(
            "--variance: the {} estimator reports no variance (blue does)",
            estimator.name()
        );
    }
    if job.chi2.is_some() && rec.chi2.is_none() {
        bail!(
            "--chi2: the {} estimator reports no chi-square (blue does)",
            estimator.name()
        );
    }
    if job.choice.is_some() && out.choice.is_none() {
        bail!("--choice: only auto motion with the blue estimator chooses per pixel");
    }
    if job.motion_field.is_some() && out.displacement.is_none() {
        bail!("--motion-field: no motion field with --motion none or a per-pixel estimator");
    }

    // Every output is first written (each atomically) under a hidden staging
    // name beside its target; only when all are complete are they renamed
    // into place. A failed run leaves no output and replaces no earlier file.
    // an up-the-ramp file's other integrations: into a .fits rate cube
    let mut others = Vec::new();
    if !loaded.other_integrations.is_empty() {
        if is_fits(&job.out) {
            for s in &loaded.other_integrations {
                others.push(pipeline::reconstruct(s, None, opts, &progress)?);
            }
        } else {
            warnings.push(format!(
                "{} has {} integrations; {} holds the first (a .fits output holds them all)",
                job.stack.display(),
                loaded.other_integrations.len() + 1,
                job.out.display()
            ));
        }
    }
    let what = format!(
        "{} estimator, {} motion",
        opts.estimator.name(),
        opts.motion.name()
    );
    let dng = is_dng(&job.out).then(|| dng_metadata(&loaded, &what, &mut warnings));
    let fits = FitsOut {
        meta: loaded.stack.meta(),
        captures: loaded.stack.captures(),
        others: &others,
        what: &what,
        dng: dng.as_ref(),
    };
    let write_started = std::time::Instant::now();
    let written = write_outputs(job, out, &fits, colour.as_ref());
    if written.is_err() {
        for p in &outputs {
            let _ = std::fs::remove_file(staging_path(p));
        }
    }
    written?;
    for p in &outputs {
        let staged = staging_path(p);
        if staged.exists() {
            std::fs::rename(&staged, p).with_context(|| format!("{}", p.display()))?;
        }
    }
    if job.timings {
        eprintln!("write: {:.3} s", write_started.elapsed().as_secs_f64());
    }
    Ok(warnings)
}

/// Measures the gain and read noise the sidecar leaves null from the stack
/// itself (all its integrations) and puts them into the loaded stack and
/// its other integrations; returns the line that says what was found.
fn calibrate_in_place(loaded: &mut multicapture::io::stack_file::LoadedStack) -> Result<String> {
    use multicapture::calibrate::{CalibrateOptions, Role, calibrate};
    // every integration of an up-the-ramp file: one sensor
    let inputs: Vec<_> = std::iter::once(&loaded.stack)
        .chain(&loaded.other_integrations)
        .map(|s| (s, Role::Scene))
        .collect();
    let cal = calibrate(&inputs, &CalibrateOptions::default())?;
    let missing = std::mem::take(&mut loaded.uncalibrated);
    let mut meta = loaded.stack.meta().clone();
    let written = cal.apply(&mut meta, &missing, false);
    if let Some(field) = missing.iter().find(|f| !written.contains(f)) {
        bail!(
            "--calibrate: the stack does not tell its {field} ({}); measure it with `multicapture calibrate` on flat and dark series",
            cal.notes.join("; ")
        );
    }
    // a raw file's white level is the full well at whatever the gain is
    if let Some(raw) = loaded.raw.as_ref().filter(|r| r.full_well_from_white) {
        meta.full_well_e = Some(raw.full_well_e(meta.gain_e_per_dv));
    }
    for other in &mut loaded.other_integrations {
        other.set_meta(meta.clone())?;
    }
    loaded.stack.set_meta(meta)?;
    let s = &cal.summary;
    let pm = |v: Option<f64>, se: Option<f64>| match (v, se) {
        (Some(v), Some(se)) => format!("{v:.4} +- {se:.2e}"),
        _ => "null".to_string(),
    };
    Ok(format!(
        "--calibrate: gain_e_per_dv {}, read_noise_e {} measured from the stack (the sidecar is not changed; `multicapture calibrate` writes them)",
        pm(s.gain_e_per_dv, s.gain_e_per_dv_se),
        pm(s.read_noise_e, s.read_noise_e_se)
    ))
}

/// Where an output is written before it is renamed to `target`: a hidden
/// name in the same folder that keeps the extension (which picks the format).
fn staging_path(target: &Path) -> PathBuf {
    let name = target.file_name().unwrap_or_default().to_string_lossy();
    let ext = target.extension().unwrap_or_default().to_string_lossy();
    target.with_file_name(format!(".{name}.{}.partial.{ext}", std::process::id()))
}

/// Writes one output to its staging path; errors name the target.
fn stage(target: &Path, write: impl FnOnce(&Path) -> multicapture::Result<()>) -> Result<()> {
    write(&staging_path(target)).map_err(|e| match e {
        multicapture::Error::Io { source, .. } => anyhow!("{}: {source}", target.display()),
        other => anyhow::Error::from(other).context(format!("writing {}", target.display())),
    })
}

/// Writes the image and every diagnostic the flags ask for, each to its
/// staging path.
/// What a `.fits` rate output or a `.dng` needs besides the reconstruction.
struct FitsOut<'a> {
    meta: &'a multicapture::StackMeta,
    captures: usize,
    /// The reconstructions of the other integrations.
    others: &'a [pipeline::ReconstructOutput],
    what: &'a str,
    /// What a `.dng` output says of the camera and the image.
    dng: Option<&'a DngMetadata>,
}

fn has_ext(p: &Path, ext: &str) -> bool {
    p.extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| e.eq_ignore_ascii_case(ext))
}

fn is_fits(p: &Path) -> bool {
    has_ext(p, "fits")
}

fn is_dng(p: &Path) -> bool {
    has_ext(p, "dng")
}

/// What a `.dng` output says: the camera of a raw input (make, model, ISO,
/// colour), the exposure the values stand for (`N x tau`), and for a colour
/// stack the camera's colour: a raw file's, else a simulated sensor's
/// (linear sRGB through its channel responses), else linear sRGB with a
/// warning.
fn dng_metadata(
    loaded: &multicapture::io::stack_file::LoadedStack,
    what: &str,
    warnings: &mut Vec<String>,
) -> DngMetadata {
    let meta = loaded.stack.meta();
    let frame = loaded.raw.as_ref().and_then(|r| r.frames.first());
    let colour = meta.cfa.map(|_| {
        if let Some(c) = frame.and_then(|f| f.colour.clone()) {
            return c;
        }
        match meta.truth.as_ref().and_then(|t| t.colour.as_ref()) {
            Some(c) => CameraColour::linear_srgb(c.electrons_per_level_per_capture),
            None => {
                warnings.push(
                    "the stack says nothing of its camera's colour: the DNG gives linear sRGB primaries and a neutral of 1, 1, 1 (an editor's white balance and colour profile set it right)".to_string(),
                );
                CameraColour::linear_srgb([1.0; 3])
            }
        }
    });
    let captures = loaded.stack.captures();
    DngMetadata {
        make: frame.map(|f| f.make.clone()).unwrap_or_default(),
        model: frame.map(|f| f.model.clone()).unwrap_or_default(),
        exposure_s: Some(meta.tau_s * captures as f64),
        iso: frame.and_then(|f| f.iso),
        description: format!(
            "multicapture reconstruction ({what}): linear {}, DV at the full exposure of {captures} captures of {} s",
            if colour.is_some() {
                "camera RGB"
            } else {
                "monochrome"
            },
            meta.tau_s
        ),
        colour,
    }
}

fn write_outputs(
    job: &Job,
    out: &pipeline::ReconstructOutput,
    fits: &FitsOut,
    colour: Option<&colour::ColourReconstruction>,
) -> Result<()> {
    let rec = &out.reconstruction;
    if let Some(c) = colour {
        return write_colour_outputs(job, out, fits, c);
    }
    if let Some(dng) = fits.dng {
        let image = rec.image_dv.view().insert_axis(ndarray::Axis(2));
        stage(&job.out, |p| write_linear_dng(p, image, dng).map(|_| ()))?;
    } else if is_fits(&job.out) {
        let mut recs = vec![rec];
        recs.extend(fits.others.iter().map(|o| &o.reconstruction));
        stage(&job.out, |p| {
            multicapture::io::ramp_fits::write_rate(p, &recs, fits.meta, fits.captures, fits.what)
        })?;
    } else {
        stage(&job.out, |p| image_file::write_image(p, &rec.image_dv))?;
    }
    if let (Some(t), Some(v)) = (&job.variance, &rec.variance_dv2) {
        stage(t, |p| image_file::write_npy_f32(p, v))?;
    }
    if let (Some(t), Some(c)) = (&job.chi2, &rec.chi2) {
        stage(t, |p| image_file::write_npy_f32(p, c))?;
    }
    if let Some(t) = &job.kept {
        stage(t, |p| image_file::write_npy_u16(p, &rec.kept_reads))?;
    }
    if let (Some(t), Some(d)) = (&job.motion_field, &out.displacement) {
        stage(t, |p| image_file::write_npy_f32(p, d))?;
    }
    if let (Some(t), Some(c)) = (&job.choice, &out.choice) {
        stage(t, |p| image_file::write_npy_u8(p, &c.candidate))?;
    }
    if let Some(t) = &job.preview {
        stage(t, |p| image_file::write_preview(p, &rec.image_dv, None))?;
    }
    Ok(())
}

/// [`write_outputs`] for a colour stack: the RGB image, its variance
/// `(rows, cols, 3)` and an sRGB preview white-balanced by the sidecar's
/// channel responses; the other diagnostics are the mosaic's (each pixel's
/// own channel).
fn write_colour_outputs(
    job: &Job,
    out: &pipeline::ReconstructOutput,
    fits: &FitsOut,
    c: &colour::ColourReconstruction,
) -> Result<()> {
    let rec = &out.reconstruction;
    match fits.dng {
        Some(dng) => stage(&job.out, |p| {
            write_linear_dng(p, c.rgb_dv.view(), dng).map(|_| ())
        })?,
        None => stage(&job.out, |p| colour::image::write_rgb(p, c.rgb_dv.view()))?,
    }
    if let (Some(t), Some(v)) = (&job.variance, &c.variance_dv2) {
        stage(t, |p| image_file::write_npy_f32(p, v))?;
    }
    if let (Some(t), Some(x)) = (&job.chi2, &rec.chi2) {
        stage(t, |p| image_file::write_npy_f32(p, x))?;
    }
    if let Some(t) = &job.kept {
        stage(t, |p| image_file::write_npy_u16(p, &rec.kept_reads))?;
    }
    if let (Some(t), Some(d)) = (&job.motion_field, &out.displacement) {
        stage(t, |p| image_file::write_npy_f32(p, d))?;
    }
    if let (Some(t), Some(x)) = (&job.choice, &out.choice) {
        stage(t, |p| image_file::write_npy_u8(p, &x.candidate))?;
    }
    if let Some(t) = &job.preview {
        let balance = colour::image::preview_balance(fits.meta);
        stage(t, |p| {
            colour::image::write_rgb_preview(p, c.rgb_dv.view(), balance)
        })?;
    }
    Ok(())
}
