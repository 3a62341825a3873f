//! `multicapture bench`: how long each stage takes at a sensor's size, and
//! how much memory it holds (issue 18's benchmark).
//!
//! A stack is simulated in memory (a built-in chart at any size,
//! `chart:dead-leaves` by default, or any `--scene`, e.g. a photograph at
//! `IMAGE@ROWSxCOLS`) or read from a file, then each reconstruction asked
//! for is run and its image written to a temporary `.npy`. For every stage
//! (load or simulate, motion, estimate, write) it prints the wall-clock
//! seconds, the throughput in Mpixel-reads per second (pixels times
//! captures over the stage's time) and the process's peak resident memory
//! so far (VmHWM). The timings of motion and estimate are the pipeline's
//! own ([`multicapture::pipeline::ReconstructOutput::timings`]).

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use multicapture::io::image_file;
use multicapture::pipeline::{self, EstimatorKind, MotionMethod, ReconstructOptions};
use multicapture::simulate::{MotionSpec, SceneSpec, SensorConfig, SimConfig, simulate};

use crate::progress::TerminalProgress;

/// Flags of `bench`.
#[derive(clap::Args)]
pub struct Args {
    /// A stack file to time instead of a simulated one (NAME.npy, NAME.json,
    /// NAME.fits; --size, --captures and --scene are then not used).
    #[arg(long, value_name = "STACK")]
    pub stack: Option<PathBuf>,
    /// Size of the simulated stack, ROWSxCOLS.
    #[arg(long, default_value = "3000x4000", value_name = "ROWSxCOLS")]
    pub size: String,
    /// Captures N of the simulated stack (N+1 frames).
    #[arg(long, default_value_t = 16, value_name = "N")]
    pub captures: usize,
    /// The simulated scene, rendered or resampled at --size: chart:NAME or
    /// an image file (see `simulate --scene`).
    #[arg(long, default_value = "chart:dead-leaves")]
    pub scene: String,
    /// The simulated motion (see `simulate --motion`).
    #[arg(long, default_value = "linear:4,4")]
    pub motion: String,
    /// Seed of the simulated noise.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// The reconstructions to time, comma separated, each ESTIMATOR or
    /// ESTIMATOR:MOTION (as `reconstruct --estimator/--motion`).
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "first,blue:none,blue:auto",
        value_name = "LIST"
    )]
    pub run: Vec<String>,
    /// Print one JSON object instead of the table.
    #[arg(long)]
    pub json: bool,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
}

/// One timed stage.
#[derive(serde::Serialize)]
struct Stage {
    /// What ran: `simulate`, `load`, or `RUN motion|estimate|write`.
    stage: String,
    seconds: f64,
    /// Pixels times captures per second, millions.
    mpixel_reads_per_s: f64,
    /// The process's peak resident memory after the stage, bytes (null
    /// where the system does not say).
    peak_rss_bytes: Option<u64>,
}

/// What `bench --json` prints.
#[derive(serde::Serialize)]
struct Report {
    rows: usize,
    cols: usize,
    captures: usize,
    /// The stack's size in memory (f32), bytes.
    stack_bytes: u64,
    threads: usize,
    stages: Vec<Stage>,
}

/// The process's peak resident set size (`VmHWM` of /proc/self/status), bytes.
fn peak_rss_bytes() -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb * 1024)
}

fn parse_size(s: &str) -> Result<(usize, usize)> {
    let parsed = s
        .split_once('x')
        .and_then(|(r, c)| Some((r.parse::<usize>().ok()?, c.parse::<usize>().ok()?)));
    match parsed {
        Some((r, c)) if r > 0 && c > 0 => Ok((r, c)),
        _ => bail!("--size {s}: expected ROWSxCOLS, e.g. 3000x4000"),
    }
}

/// `ESTIMATOR[:MOTION]` as reconstruct's options.
fn parse_run(s: &str) -> Result<ReconstructOptions> {
    let (e, m) = match s.split_once(':') {
        Some((e, m)) => (e, Some(m)),
        None => (s, None),
    };
    let estimator = EstimatorKind::parse(e)?;
    let motion = match m {
        Some(m) => MotionMethod::parse(m)?,
        None => MotionMethod::default_for(estimator),
    };
    Ok(ReconstructOptions { motion, estimator })
}

/// Runs `bench`.
pub fn run(args: Args) -> Result<()> {
    let runs: Vec<(String, ReconstructOptions)> = args
        .run
        .iter()
        .map(|r| {
            Ok((
                r.clone(),
                parse_run(r).with_context(|| format!("--run {r}"))?,
            ))
        })
        .collect::<Result<_>>()?;
    let progress = TerminalProgress::new(args.quiet);
    let mut stages = Vec::new();
    let started = Instant::now();
    let stack = match &args.stack {
        Some(path) => {
            // the runs get no truth: the dense field and the image are not read
            let opts = multicapture::io::stack_file::ReadOptions {
                motion_field: false,
                truth_image: false,
                ..Default::default()
            };
            let loaded = super::read_stack_with(path, None, opts)?;
            stages.push(("load".to_string(), started.elapsed().as_secs_f64()));
            loaded.stack
        }
        None => {
            let (rows, cols) = parse_size(&args.size)?;
            let scene = SceneSpec::Sized {
                scene: Box::new(SceneSpec::parse(&args.scene)?),
                rows,
                cols,
            };
            let cfg = SimConfig {
                scene,
                window: None,
                border: None,
                motion: MotionSpec::parse(&args.motion)?,
                sensor: SensorConfig {
                    captures: args.captures,
                    seed: args.seed,
                    ..SensorConfig::default()
                },
            };
            let sim = simulate(&cfg, &progress)?;
            stages.push(("simulate".to_string(), started.elapsed().as_secs_f64()));
            sim.stack
        }
    };
    let (rows, cols, captures) = (stack.rows(), stack.cols(), stack.captures());
    let reads = (rows * cols * captures) as f64;
    let mut report = Report {
        rows,
        cols,
        captures,
        stack_bytes: (stack.data().len() * 4) as u64,
        threads: rayon::current_num_threads(),
        stages: Vec::new(),
    };
    let push = |report: &mut Report, stage: String, seconds: f64| {
        report.stages.push(Stage {
            stage,
            seconds,
            mpixel_reads_per_s: reads / seconds.max(1e-9) / 1e6,
            peak_rss_bytes: peak_rss_bytes(),
        })
    };
    for (name, seconds) in stages {
        push(&mut report, name, seconds);
    }
    let dir = std::env::temp_dir();
    let out = dir.join(format!(".multicapture-bench.{}.npy", std::process::id()));
    for (name, opts) in &runs {
        let rec = pipeline::reconstruct(&stack, None, opts, &progress)?;
        for t in &rec.timings {
            push(&mut report, format!("{name} {}", t.stage), t.seconds);
        }
        let t = Instant::now();
        let written = image_file::write_npy_f32(&out, &rec.reconstruction.image_dv);
        let seconds = t.elapsed().as_secs_f64();
        let _ = std::fs::remove_file(&out);
        written.with_context(|| format!("writing the image to {}", out.display()))?;
        push(&mut report, format!("{name} write"), seconds);
    }
    if args.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
        return Ok(());
    }
    println!(
        "{rows}x{cols} pixels x {captures} captures ({:.0} MB of f32), {} threads",
        report.stack_bytes as f64 / 1e6,
        report.threads
    );
    println!(
        "{:<28} {:>9} {:>16} {:>10}",
        "stage", "seconds", "Mpixel-reads/s", "peak MB"
    );
    for s in &report.stages {
        let peak = s
            .peak_rss_bytes
            .map_or_else(|| "-".to_string(), |b| format!("{:.0}", b as f64 / 1e6));
        println!(
            "{:<28} {:>9.3} {:>16.1} {:>10}",
            s.stage, s.seconds, s.mpixel_reads_per_s, peak
        );
    }
    Ok(())
}
