//! `multicapture simulate`: the paper's camera simulator.

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use multicapture::ReadMode;
use multicapture::io::stack_file;
use multicapture::simulate::{
    AdcGain, FixedPatternConfig, MotionSpec, SceneSpec, SensorConfig, SimConfig, Window, simulate,
};

use crate::paths;
use crate::progress::TerminalProgress;

/// Read mode of the simulated sensor.
#[derive(Clone, Copy, Debug, clap::ValueEnum)]
pub enum Mode {
    /// Non-destructive reads of one integration (multi-capture CMOS).
    Nondestructive,
    /// A burst of ordinary frames, each with its own read noise.
    Destructive,
}

/// What `simulate --withhold` leaves out of the sidecar.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Withheld {
    /// The fixed-pattern maps (PRNU, DSNU).
    Maps,
    /// The conversion gain (`gain_e_per_dv: null`).
    Gain,
    /// The read noise (`read_noise_e: null`).
    ReadNoise,
}

/// Flags of `simulate`. Defaults reproduce the paper's setup.
#[derive(clap::Args)]
pub struct Args {
    /// Scene: an image file (8/16-bit gray PNG or TIFF; color is converted to
    /// luma; 16-bit is scaled to 0..255 levels) or a built-in chart:NAME
    /// (checker, chirp-square, chirp-smooth, step-wedge, dead-leaves).
    /// Either may end in @ROWSxCOLS for another size: a chart rendered at
    /// that size (chart:dead-leaves@3000x4000), an image resampled to it
    /// (photo.png@3000x4000, bilinear).
    #[arg(
        long,
        required_unless_present = "scene_frames",
        conflicts_with = "scene_frames"
    )]
    pub scene: Option<String>,
    /// A scene that changes over time instead of --scene: a folder of exactly
    /// N same-size frames (PNG/TIFF, natural order: frame2 before frame10);
    /// frame k is the scene during capture k and frame 1 is the truth.
    /// --motion must be none; window and border apply to every frame. The
    /// stack has no truth motion (--motion oracle refuses it).
    #[arg(long, value_name = "DIR")]
    pub scene_frames: Option<PathBuf>,
    /// Sensor window in the scene: 1-based top-left row and column (the
    /// paper's pos0) and the sensor size in pixels. Default: the whole scene.
    #[arg(long, value_name = "ROW,COL,ROWS,COLS")]
    pub window: Option<String>,
    /// The paper's black border, pixels: the scene is zero outside the
    /// window's central part (the paper uses 16).
    #[arg(long, value_name = "PIXELS")]
    pub border: Option<usize>,
    /// Motion of the scene on the sensor over the exposure, in pixels,
    /// positive = down/right: none, linear:DROW,DCOL (total shift, the paper's
    /// createPositionsLin rounding), circular:RADIUS,DEGREES, path:FILE.csv
    /// (one drow,dcol per capture, fractional allowed), shake:SIGMA[,SEED]
    /// (a seeded random walk, SIGMA px per capture), rotation:DEGREES (about
    /// the window centre), object:ROW,COL,ROWS,COLS,DROW,DCOL (that patch
    /// moves over the static scene by DROW,DCOL, occluding it).
    #[arg(long, default_value = "none")]
    pub motion: String,
    /// Sub-steps per capture to integrate motion within a capture (intra-capture blur).
    #[arg(long, default_value_t = 1, value_name = "K")]
    pub substeps: usize,
    /// Number of captures N (the stack has N+1 frames with the reset read).
    #[arg(long, default_value_t = 16, value_name = "N")]
    pub captures: usize,
    // The numeric flags accept a leading '-' so that e.g. `--tau -1` gets the
    // library's range message instead of clap's "unexpected argument".
    /// Duration of one capture, seconds.
    #[arg(
        long,
        allow_negative_numbers = true,
        default_value_t = 0.01,
        value_name = "SECONDS"
    )]
    pub tau: f64,
    /// Photons per pixel per scene level per capture.
    #[arg(
        long,
        allow_negative_numbers = true,
        default_value_t = 30.0,
        value_name = "PHOTONS"
    )]
    pub photons_per_level: f64,
    /// Quantum efficiency (electrons per photon), 0 < qe <= 1.
    #[arg(long, allow_negative_numbers = true, default_value_t = 0.25)]
    pub qe: f64,
    /// Read noise of one read, electrons rms (also on the reset read).
    #[arg(
        long,
        allow_negative_numbers = true,
        default_value_t = 60.0,
        value_name = "ELECTRONS"
    )]
    pub read_noise: f64,
    /// Dark current, electrons per second per pixel.
    #[arg(
        long,
        allow_negative_numbers = true,
        default_value_t = 0.0,
        value_name = "E_PER_S"
    )]
    pub dark_current: f64,
    /// Full-well capacity, electrons (default: no clipping).
    #[arg(long, allow_negative_numbers = true, value_name = "ELECTRONS")]
    pub full_well: Option<f64>,
    /// ADC bit depth.
    #[arg(long, default_value_t = 8, value_name = "BITS")]
    pub adc_bits: u32,
    /// ADC gain: auto (the paper's floor(max_code*Q/max(Q))) or a fixed
    /// number of electrons per DV (codes clip to 0..2^bits-1).
    #[arg(
        long,
        allow_negative_numbers = true,
        default_value = "auto",
        value_name = "auto|E_PER_DV"
    )]
    pub adc_gain: String,
    /// No shot or read noise (the paper's noiseflag = 0).
    #[arg(long)]
    pub no_noise: bool,
    /// No ADC: write the stack in electrons.
    #[arg(long)]
    pub no_adc: bool,
    /// Read mode.
    #[arg(long, value_enum, default_value = "nondestructive")]
    pub mode: Mode,
    /// Seed of the noise (the same seed gives the same stack on any thread count).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Photo-response non-uniformity (EMVA 1288's PRNU), percent: the
    /// spatial standard deviation of the pixels' response over its mean.
    /// The map goes to NAME.prnu.npy, named in the sidecar, and the
    /// estimators flat-field with it (unless --withhold maps).
    #[arg(
        long,
        allow_negative_numbers = true,
        default_value_t = 0.0,
        value_name = "PERCENT"
    )]
    pub prnu: f64,
    /// Dark-signal non-uniformity (EMVA 1288's DSNU), electrons: the spatial
    /// standard deviation of the pixels' dark offset, in every read (CDS
    /// cancels it in non-destructive stacks). The map goes to NAME.dsnu.npy.
    #[arg(
        long,
        allow_negative_numbers = true,
        default_value_t = 0.0,
        value_name = "ELECTRONS"
    )]
    pub dsnu: f64,
    /// Seed of the PRNU and DSNU maps (the sensor), apart from the noise
    /// seed: stacks with one --fpn-seed come from one sensor.
    #[arg(long, default_value_t = 0)]
    pub fpn_seed: u64,
    /// What the sidecar leaves out, comma separated: maps (the PRNU and
    /// DSNU maps, which the estimators then do without), gain and
    /// read-noise (written as null, for `calibrate` to measure; the truth
    /// section keeps the true numbers).
    #[arg(long, value_name = "LIST", value_delimiter = ',')]
    pub withhold: Vec<Withheld>,
    /// Output: writes NAME.npy (or NAME.fits: the up-the-ramp FITS layout,
    /// one integration, with TGROUP/NGROUPS/NFRAMES keywords), NAME.json and
    /// NAME.truth.npy.
    #[arg(long, value_name = "NAME.npy|NAME.fits")]
    pub out: PathBuf,
    /// A colour sensor: the Bayer pattern over the pixels (RGGB, BGGR,
    /// GRBG, GBRG). The scene is then taken in colour (PNG/JPEG/TIFF RGB, gray
    /// replicated, or chart:colour-checker, the built-in ColorChecker on a
    /// dead-leaves texture), as are --scene-frames (RGB frames); each pixel
    /// sees its channel with that channel's --qe-rgb. Writes the mosaic stack with "cfa" in its
    /// sidecar, the RGB truth NAME.truth_rgb.npy (rows, cols, 3) and its
    /// luma as NAME.truth.npy.
    #[arg(long, value_name = "PATTERN")]
    pub cfa: Option<String>,
    /// With --cfa: the quantum efficiency of the R, G and B pixels
    /// (electrons per photon, each in (0, 1]); --qe is then the reference
    /// of the luma truth.
    #[arg(long, value_name = "R,G,B", value_delimiter = ',', num_args = 3, requires = "cfa", default_values_t = multicapture::colour::DEFAULT_QE_RGB)]
    pub qe_rgb: Vec<f64>,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
}

fn parse_adc_gain(s: &str) -> Result<AdcGain> {
    if s == "auto" {
        return Ok(AdcGain::Auto);
    }
    let e_per_dv: f64 = s
        .parse()
        .ok()
        .filter(|g: &f64| g.is_finite() && *g > 0.0)
        .with_context(|| {
            format!("--adc-gain '{s}': expected 'auto' or a positive number of electrons per DV")
        })?;
    Ok(AdcGain::Fixed { e_per_dv })
}

/// Runs `simulate`.
pub fn run(args: Args) -> Result<()> {
    if !matches!(
        args.out.extension().and_then(|e| e.to_str()),
        Some("npy" | "fits")
    ) {
        bail!(
            "--out {}: must end in .npy or .fits (an up-the-ramp FITS file)",
            args.out.display()
        );
    }
    let scene = match (&args.scene, &args.scene_frames) {
        (_, Some(dir)) => {
            if !dir.is_dir() {
                bail!("--scene-frames {}: not a folder", dir.display());
            }
            SceneSpec::Frames(dir.clone())
        }
        // a colour scene is read by simulate_colour (it knows chart:colour-checker)
        (Some(s), None) if args.cfa.is_some() => SceneSpec::File(PathBuf::from(s)),
        (Some(s), None) => SceneSpec::parse(s)?,
        (None, None) => bail!("give --scene or --scene-frames"),
    };
    let mut inputs = Vec::new();
    match &scene {
        SceneSpec::File(p) if p.to_string_lossy().starts_with("chart:") => {}
        SceneSpec::File(p) => inputs.push(p.clone()),
        SceneSpec::Sized { scene, .. } => {
            if let SceneSpec::File(p) = scene.as_ref() {
                inputs.push(p.clone());
            }
        }
        SceneSpec::Frames(dir) => inputs.extend(multicapture::io::stack_file::frame_files(dir)?),
        SceneSpec::Chart(_) => {}
    }
    let motion = MotionSpec::parse(&args.motion)?;
    if let Some(p) = args.motion.strip_prefix("path:") {
        inputs.push(PathBuf::from(p));
    }
    let outputs = paths::stack_files(&args.out);
    let input_refs: Vec<&std::path::Path> = inputs.iter().map(|p| p.as_path()).collect();
    let output_refs: Vec<&std::path::Path> = outputs.iter().map(|p| p.as_path()).collect();
    paths::check_outputs(&input_refs, &output_refs)?;

    let window = args.window.as_deref().map(Window::parse).transpose()?;
    let sensor = SensorConfig {
        captures: args.captures,
        tau_s: args.tau,
        photons_per_level: args.photons_per_level,
        qe: args.qe,
        read_noise_e: args.read_noise,
        dark_current_e_per_s: args.dark_current,
        full_well_e: args.full_well,
        adc_bits: if args.no_adc {
            None
        } else {
            Some(args.adc_bits)
        },
        adc_gain: parse_adc_gain(&args.adc_gain)?,
        noise: !args.no_noise,
        mode: match args.mode {
            Mode::Nondestructive => ReadMode::Nondestructive,
            Mode::Destructive => ReadMode::Destructive,
        },
        substeps: args.substeps,
        seed: args.seed,
        fpn: FixedPatternConfig {
            prnu_pct: args.prnu,
            dsnu_e: args.dsnu,
            seed: args.fpn_seed,
        },
    };
    let cfg = SimConfig {
        scene,
        window,
        border: args.border,
        motion,
        sensor,
    };
    let progress = TerminalProgress::new(args.quiet);
    let mut sim = match &args.cfa {
        Some(pattern) => simulate_colour(&args, &cfg, pattern, &progress)?,
        None => simulate(&cfg, &progress)?,
    };
    if args.withhold.contains(&Withheld::Maps) {
        sim.stack = sim.stack.without_maps();
    }
    let mut withheld = Vec::new();
    let mut meta = sim.stack.meta().clone();
    if let Some(t) = meta.truth.as_mut() {
        for (w, field) in [
            (Withheld::Gain, "gain_e_per_dv"),
            (Withheld::ReadNoise, "read_noise_e"),
        ] {
            if args.withhold.contains(&w) {
                withheld.push(field);
            }
        }
        if !withheld.is_empty() {
            t.gain_e_per_dv = Some(sim.stack.meta().gain_e_per_dv);
            t.read_noise_e = Some(sim.stack.meta().read_noise_e);
        }
    }
    if let (Some(rgb), Some(t)) = (&sim.truth_rgb, meta.truth.as_mut()) {
        // written first: the sidecar then names a file that is there
        let name = multicapture::colour::image::write_truth_rgb(&args.out, rgb)?;
        if let Some(c) = t.colour.as_mut() {
            c.image = name;
        }
    }
    let mut stack = sim.stack;
    stack.set_meta(meta)?;
    stack_file::write_stack_withholding(
        &args.out,
        &stack,
        Some(&sim.truth),
        sim.motion_field.as_ref(),
        &withheld,
    )?;
    if !args.quiet {
        eprintln!(
            "wrote {} ({} captures of {}x{}) with its sidecar and truth",
            args.out.display(),
            stack.captures(),
            stack.rows(),
            stack.cols()
        );
    }
    Ok(())
}

/// `simulate --cfa`: the scene (or `--scene-frames`, a scene that changes)
/// in colour through a Bayer mosaic.
fn simulate_colour(
    args: &Args,
    cfg: &SimConfig,
    pattern: &str,
    progress: &TerminalProgress,
) -> Result<multicapture::simulate::Simulation> {
    use multicapture::colour;
    let cfa: colour::Cfa = pattern.parse()?;
    let qe: [f64; 3] = args
        .qe_rgb
        .as_slice()
        .try_into()
        .context("--qe-rgb: give three values R,G,B")?;
    let Some(spec) = &args.scene else {
        // a colour scene that changes over time
        let Some(dir) = &args.scene_frames else {
            bail!("--cfa needs --scene or --scene-frames");
        };
        if cfg.motion != MotionSpec::None {
            bail!(
                "--motion {}: scene frames already hold the scene's changes over time, so they take no motion; valid: --motion none with --scene-frames",
                args.motion
            );
        }
        let frames = multicapture::simulate::scene::load_scene_frames_rgb(dir)?;
        let (h, w) = frames[0][0].dim();
        let window = cfg.window.unwrap_or(Window::whole(h, w));
        return Ok(multicapture::simulate::simulate_colour_frames(
            &frames,
            window,
            cfg.border,
            &cfg.sensor,
            cfa,
            qe,
            progress,
        )?);
    };
    let channels = colour::chart::load_scene_rgb(spec)?;
    let (h, w) = channels[0].dim();
    let window = cfg.window.unwrap_or(Window::whole(h, w));
    let motion = multicapture::simulate::sample_motion(
        &cfg.motion,
        cfg.sensor.captures,
        cfg.sensor.substeps,
    )?;
    Ok(multicapture::simulate::simulate_colour_motion(
        &channels,
        window,
        cfg.border,
        &motion,
        &cfg.sensor,
        cfa,
        qe,
        progress,
    )?)
}
