//! `multicapture reproduce`: the paper's experiments, end to end.

use std::path::PathBuf;

use anyhow::{Context, Result};
use multicapture::reproduce::motion::{MotionConfig, run_motion};
use multicapture::reproduce::robustness::{RobustnessConfig, read_peer_results, run_robustness};
use multicapture::reproduce::{Table1Config, run_table1};

use crate::progress::TerminalProgress;

/// Flags of `reproduce`.
#[derive(clap::Args)]
pub struct Args {
    /// The experiment.
    #[command(subcommand)]
    pub experiment: Experiment,
}

/// The experiments `reproduce` knows.
#[derive(clap::Subcommand)]
pub enum Experiment {
    /// The paper's Table 1 (checker, lena, cameraman; 100x100 sensor, border
    /// 16, linear motion 4,4) with Figures 6 and 7: writes table.md,
    /// table.json and PNG panels.
    Table1(Table1Args),
    /// Motion cases past the paper (static, sub-pixel linear, camera shake,
    /// rotation, moving object with occlusion, and a bright moving highlight
    /// with a full well) on dead-leaves, cameraman and lena: EPE of the auto
    /// motion, PSNR/RMSE of auto + blue against oracle + blue, liu, the best
    /// single capture and none + blue, PASS/FAIL targets. Writes table.md,
    /// table.json and PNG panels.
    Motion(MotionArgs),
    /// Is the default safe where the model of motion does not hold? Real
    /// video used as a changing scene (DATA/video/, at 30 and 5 photons per
    /// level) and synthetic motions at 5 photons per level: PSNR, RMSE,
    /// z-std, the changing pixels' MSE and EPE of auto + blue against the
    /// oracle, liu, first, last and none + blue (and the optical-flow peer
    /// of bench/flow_merge.py, with --peer), PASS/FAIL targets. Writes
    /// table.md and table.json.
    Robustness(RobustnessArgs),
}

/// Flags of `reproduce robustness`.
#[derive(clap::Args)]
pub struct RobustnessArgs {
    /// The data folder: holds video/ (the sequences), lena.png and cameraman.png.
    #[arg(long, value_name = "DIR")]
    pub data: PathBuf,
    /// Run seeds 1..=K and report mean and std over them.
    #[arg(long, default_value_t = 3, value_name = "K")]
    pub seeds: u64,
    /// Output folder (created if missing).
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    /// Only the video cells or only the synthetic ones.
    #[arg(long, value_parser = ["video", "synthetic"])]
    pub only: Option<String>,
    /// Only these sequences (folder names under DATA/video; repeat or comma-separate).
    #[arg(long, value_name = "NAME", value_delimiter = ',')]
    pub sequence: Vec<String>,
    /// Light levels of the video cells, photons per level per capture.
    #[arg(long, value_name = "P,...", value_delimiter = ',', default_values_t = [30.0, 5.0])]
    pub photons: Vec<f64>,
    /// Also write every stack into OUT/stacks (for bench/flow_merge.py).
    #[arg(long)]
    pub stacks: bool,
    /// The peer's results (bench/flow_merge.py --out FILE), shown beside ours.
    #[arg(long, value_name = "FILE.json")]
    pub peer: Option<PathBuf>,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
}

/// Flags of `reproduce motion`.
#[derive(clap::Args)]
pub struct MotionArgs {
    /// Folder holding lena.png and cameraman.png (dead-leaves is built in).
    #[arg(long, value_name = "DIR")]
    pub data: PathBuf,
    /// Run seeds 1..=K and report mean and std over them.
    #[arg(long, default_value_t = 2, value_name = "K")]
    pub seeds: u64,
    /// Side of the square sensor, pixels (32 to 200).
    #[arg(long, default_value_t = 100, value_name = "PIXELS")]
    pub sensor: usize,
    /// Output folder (created if missing).
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
}

/// Flags of `reproduce table1`.
#[derive(clap::Args)]
pub struct Table1Args {
    /// Folder holding lena.png and cameraman.png (the checkerboard is built in).
    #[arg(long, value_name = "DIR")]
    pub data: PathBuf,
    /// Run seeds 1..=K and report mean and std over them.
    #[arg(long, default_value_t = 3, value_name = "K")]
    pub seeds: u64,
    /// Output folder (created if missing).
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
}

/// Runs `reproduce`.
pub fn run(args: Args) -> Result<()> {
    match args.experiment {
        Experiment::Table1(a) => table1(a),
        Experiment::Motion(a) => motion(a),
        Experiment::Robustness(a) => robustness(a),
    }
}

fn robustness(args: RobustnessArgs) -> Result<()> {
    if args.out.exists() && !args.out.is_dir() {
        anyhow::bail!("--out {}: exists and is not a folder", args.out.display());
    }
    let mut cfg = RobustnessConfig::standard(&args.data, args.seeds);
    cfg.video_photons = args.photons.clone();
    match args.only.as_deref() {
        Some("video") => cfg.cases.clear(),
        Some("synthetic") => cfg.videos.clear(),
        _ => {}
    }
    if !args.sequence.is_empty() {
        let known: Vec<&str> = cfg.videos.iter().map(|v| v.name).collect();
        for s in &args.sequence {
            if !known.contains(&s.as_str()) {
                anyhow::bail!("--sequence {s}: unknown; valid: {}", known.join(", "));
            }
        }
        cfg.videos
            .retain(|v| args.sequence.iter().any(|s| s == v.name));
    }
    if let Some(p) = &args.peer {
        cfg.peer = Some(read_peer_results(p)?);
    }
    if args.stacks {
        cfg.stacks_dir = Some(args.out.join("stacks"));
    }
    let progress = TerminalProgress::new(args.quiet);
    let report = run_robustness(&cfg, &progress)?;
    report
        .write(&args.out)
        .with_context(|| format!("writing into {}", args.out.display()))?;
    if !args.quiet {
        let (pass, total) = report.target_counts();
        eprintln!(
            "wrote {} and {}; targets: {pass} of {total} pass",
            args.out.join("table.md").display(),
            args.out.join("table.json").display()
        );
    }
    Ok(())
}

fn motion(args: MotionArgs) -> Result<()> {
    if args.out.exists() && !args.out.is_dir() {
        anyhow::bail!("--out {}: exists and is not a folder", args.out.display());
    }
    let cfg = MotionConfig {
        sensor_px: args.sensor,
        ..MotionConfig::standard(&args.data, args.seeds)
    };
    let progress = TerminalProgress::new(args.quiet);
    let report = run_motion(&cfg, &progress)?;
    report
        .write(&args.out)
        .with_context(|| format!("writing into {}", args.out.display()))?;
    if !args.quiet {
        let (pass, total) = report.target_counts();
        eprintln!(
            "wrote {} and {} with the panels; targets: {pass} of {total} pass",
            args.out.join("table.md").display(),
            args.out.join("table.json").display()
        );
    }
    Ok(())
}

fn table1(args: Table1Args) -> Result<()> {
    if args.out.exists() && !args.out.is_dir() {
        anyhow::bail!("--out {}: exists and is not a folder", args.out.display());
    }
    let cfg = Table1Config::paper(&args.data, args.seeds);
    let progress = TerminalProgress::new(args.quiet);
    let table = run_table1(&cfg, &progress)?;
    table
        .write(&args.out)
        .with_context(|| format!("writing into {}", args.out.display()))?;
    if !args.quiet {
        eprintln!(
            "wrote {} and {} with the figures",
            args.out.join("table.md").display(),
            args.out.join("table.json").display()
        );
    }
    Ok(())
}
