//! Reproduces the paper's Table 1 and its Figures 6 and 7 (section III,
//! "Results"; the appendix's `main.m` run on each test scene), and compares
//! our estimators with the paper's on the same stacks. The submodule
//! [`motion`] (`reproduce motion`) goes past the paper's motion: rotation,
//! shake, a moving object, sub-pixel motion, a static scene and the moving
//! highlight of the paper's dynamic-range argument.
//!
//! # Setup (the paper's section III)
//!
//! A 100 x 100 sensor window on each scene with the paper's black border of
//! 16 pixels, a global linear motion of 4 pixels down and 4 right over the
//! exposure (`createPositionsLin`), and the simulator's defaults
//! ([`SensorConfig::default`]: 16 captures of 10 ms, read noise 60 e-, 30
//! photons per level per capture, QE 0.25, 8-bit ADC with automatic gain),
//! with `seed` = 1, 2, ..., K. Scenes ([`TABLE1_IMAGES`]): the built-in
//! checkerboard (`chart:checker`, the paper's 512 x 512 board, window at
//! 210, 200), `lena.png` (window 210, 200) and `cameraman.png` (window 25, 97).
//!
//! # Rows
//!
//! Each row of [`TABLE1_ROWS`] is one (estimator, motion) pair run through
//! [`crate::pipeline::reconstruct`] on the same stack. The first four are the
//! paper's ("10 ms", "160 ms", estimated and perfect motion vectors with the
//! paper's estimator); the others are ours.
//!
//! # Metrics
//!
//! For every row: the paper's figure [`crate::metrics::paper_std`] and
//! RMSE, PSNR and SSIM in scene levels ([`crate::metrics::evaluate`]), as
//! mean and standard deviation over the seeds (sample standard deviation,
//! `K - 1` normalisation; 0 for one seed). As in the paper, the paper's
//! figure of the `10 ms` row is taken on the raw first read `Q_1` in DV
//! (*not* scaled to the full exposure) and that of the `160 ms` row on the
//! raw last read `Q_N`; the calibrated metrics use the images scaled to the
//! full exposure (the `first` and `last` estimators). Every other row's
//! paper figure is `paper_std` of its output image in DV.
//!
//! # Figures
//!
//! From seed 1, per image: Figure 7's panels (and one per extra row), every
//! reconstruction in scene levels mapped the same way
//! ([`crate::report::figures::levels_to_gray`]); Figure 6's estimated
//! (paper's block matcher) and perfect (`realMVF`) motion fields as quiver
//! plots. The paper shows the vectors "from the first frame to the second"
//! (interval `t = 0`); with `createPositionsLin`'s rounding the scene does
//! not move in that interval (it moves in intervals 1, 5, 9, 13), so the
//! perfect field is all zero there. We draw `t = 0` as the paper names it and
//! also the first interval in which the perfect field moves.

pub mod motion;
pub mod robustness;

use std::path::{Path, PathBuf};

use ndarray::{Array2, ArrayView2, ArrayView4, Axis};
use rayon::prelude::*;
use serde::Serialize;

use crate::error::{Error, Result};
use crate::metrics::{self, ImageMetrics};
use crate::motion::MotionField;
use crate::pipeline::{self, EstimatorKind, MotionMethod, ReconstructOptions, ReconstructOutput};
use crate::progress::{NoProgress, Progress};
use crate::report::figures::{QuiverStyle, levels_to_gray, quiver};
use crate::report::{OutputSet, slug};
use crate::simulate::{
    Chart, MotionSpec, SensorConfig, Window, load_image, sample_motion, simulate_motion,
};
use crate::stack::CaptureStack;

/// One row of the table: a name and what runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TableRow {
    /// The row's name, as `table.json` spells it.
    pub name: &'static str,
    /// The estimator.
    pub estimator: EstimatorKind,
    /// The motion stage.
    pub motion: MotionMethod,
}

/// The rows of Table 1: the paper's four, then ours.
pub const TABLE1_ROWS: &[TableRow] = &[
    TableRow {
        name: "10 ms",
        estimator: EstimatorKind::First,
        motion: MotionMethod::None,
    },
    TableRow {
        name: "160 ms",
        estimator: EstimatorKind::Last,
        motion: MotionMethod::None,
    },
    TableRow {
        name: "paper motion + paper estimator",
        estimator: EstimatorKind::Paper,
        motion: MotionMethod::Paper,
    },
    TableRow {
        name: "oracle motion + paper estimator",
        estimator: EstimatorKind::Paper,
        motion: MotionMethod::Oracle,
    },
    TableRow {
        name: "paper motion + blue",
        estimator: EstimatorKind::Blue,
        motion: MotionMethod::Paper,
    },
    TableRow {
        name: "oracle motion + blue",
        estimator: EstimatorKind::Blue,
        motion: MotionMethod::Oracle,
    },
    TableRow {
        name: "liu (no motion compensation)",
        estimator: EstimatorKind::Liu,
        motion: MotionMethod::None,
    },
    TableRow {
        name: "auto motion + blue",
        estimator: EstimatorKind::Blue,
        motion: MotionMethod::Auto,
    },
];

/// The name, in `table.md` and `table.json`, of the line that gives the
/// paper's figure of a perfect estimate ([`noise_free_paper_std`]).
pub const NOISE_FREE_ROW: &str = "noise-free estimate (truth in DV)";

/// The rows the paper's published numbers belong to, in the order of
/// [`TableImage::published`]: 10 ms, 160 ms, estimated and perfect motion
/// vectors (both with the paper's estimator).
pub const PAPER_ROWS: [&str; 4] = [
    "10 ms",
    "160 ms",
    "paper motion + paper estimator",
    "oracle motion + paper estimator",
];

/// Where a test scene comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SceneSource {
    /// A built-in chart.
    Chart(Chart),
    /// A file of this name in the data folder.
    DataFile(&'static str),
}

impl SceneSource {
    /// Checks that a data-file scene is in `data_dir`; the error names the
    /// `role` that needs it (e.g. "the 'lena' column").
    pub(crate) fn check_present(&self, data_dir: &Path, role: &str) -> Result<()> {
        if let SceneSource::DataFile(file) = *self {
            let path = data_dir.join(file);
            if !path.is_file() {
                return Err(Error::param(
                    "data",
                    format!(
                        "{} not found: {role} needs {file} in the data folder",
                        path.display()
                    ),
                ));
            }
        }
        Ok(())
    }
}

/// One column of the table: a test scene and the paper's numbers for it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TableImage {
    /// The image's key in `table.json`.
    pub name: &'static str,
    /// The scene.
    pub source: SceneSource,
    /// 1-based top-left row and column of the sensor window (the paper's `pos0`).
    pub origin: (usize, usize),
    /// The paper's Table 1 ([`PAPER_ROWS`] order), digital counts.
    pub published: [f64; 4],
    /// The paper's own MATLAB code run on Octave, mean of seeds 1 to 3.
    pub octave: [f64; 4],
}

/// The paper's three test scenes.
pub const TABLE1_IMAGES: &[TableImage] = &[
    TableImage {
        name: "checker",
        source: SceneSource::Chart(Chart::Checker),
        origin: (210, 200),
        published: [100.9, 70.79, 2.587, 2.576],
        octave: [100.9, 68.0, 2.88, 2.86],
    },
    TableImage {
        name: "lena",
        source: SceneSource::DataFile("lena.png"),
        origin: (210, 200),
        published: [69.43, 33.84, 21.28, 17.22],
        octave: [69.7, 37.3, 21.3, 16.9],
    },
    TableImage {
        name: "cameraman",
        source: SceneSource::DataFile("cameraman.png"),
        origin: (25, 97),
        published: [71.31, 37.41, 12.05, 3.092],
        octave: [71.4, 38.3, 12.6, 4.5],
    },
];

/// What [`run_table1`] runs.
#[derive(Debug, Clone, PartialEq)]
pub struct Table1Config {
    /// The folder holding the scenes' image files.
    pub data_dir: PathBuf,
    /// Seeds `1..=seeds`, at least 1.
    pub seeds: u64,
    /// Side of the square sensor, pixels (the paper: 100).
    pub sensor_px: usize,
    /// The black border, pixels (the paper: 16).
    pub border_px: usize,
    /// Total shift of the scene over the exposure, `(drow, dcol)` pixels
    /// (the paper: 4, 4).
    pub shift_px: [f64; 2],
    /// The sensor; its `seed` is replaced by each run's seed.
    pub sensor: SensorConfig,
    /// The columns.
    pub images: Vec<TableImage>,
    /// The rows.
    pub rows: Vec<TableRow>,
}

impl Table1Config {
    /// The paper's setup on all three scenes and all rows, seeds `1..=seeds`.
    pub fn paper(data_dir: impl Into<PathBuf>, seeds: u64) -> Self {
        Table1Config {
            data_dir: data_dir.into(),
            seeds,
            sensor_px: 100,
            border_px: 16,
            shift_px: [4.0, 4.0],
            sensor: SensorConfig::default(),
            images: TABLE1_IMAGES.to_vec(),
            rows: TABLE1_ROWS.to_vec(),
        }
    }

    /// Checks the seeds and the sensor, and that every scene file exists.
    pub fn validate(&self) -> Result<()> {
        if self.seeds == 0 {
            return Err(Error::param("seeds", "0; valid: 1 or more"));
        }
        if self.rows.is_empty() || self.images.is_empty() {
            return Err(Error::param(
                "table",
                "no rows or no images; valid: at least one of each",
            ));
        }
        self.sensor.validate()?;
        for image in &self.images {
            image
                .source
                .check_present(&self.data_dir, &format!("the '{}' column", image.name))?;
        }
        Ok(())
    }
}

/// Mean and spread of a metric over seeds.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Stat {
    /// Mean over the seeds.
    pub mean: f64,
    /// Sample standard deviation over the seeds (`K - 1` normalisation; 0
    /// for a single seed).
    pub std: f64,
}

impl Stat {
    /// The mean and sample standard deviation of `samples` (NaN when empty).
    pub fn of(samples: &[f64]) -> Stat {
        let n = samples.len() as f64;
        let mean = samples.iter().sum::<f64>() / n;
        let std = if samples.len() > 1 {
            (samples.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt()
        } else {
            0.0
        };
        Stat { mean, std }
    }
}

/// The four metrics of one cell, over seeds (`table.json`'s innermost object).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct MetricStats {
    /// The paper's figure (digital counts; see the module docs).
    pub paper_std: Stat,
    /// RMSE, scene levels.
    pub rmse: Stat,
    /// PSNR, dB, peak 255.
    pub psnr_db: Stat,
    /// Mean SSIM.
    pub ssim: Stat,
}

impl MetricStats {
    /// Statistics of per-seed metrics.
    pub fn of(per_seed: &[ImageMetrics]) -> MetricStats {
        let col =
            |f: fn(&ImageMetrics) -> f64| Stat::of(&per_seed.iter().map(f).collect::<Vec<_>>());
        MetricStats {
            paper_std: col(|m| m.paper_std),
            rmse: col(|m| m.rmse),
            psnr_db: col(|m| m.psnr_db),
            ssim: col(|m| m.ssim),
        }
    }
}

/// One row run on one stack.
#[derive(Debug, Clone)]
pub struct RowResult {
    /// What the pipeline returned.
    pub output: ReconstructOutput,
    /// [`metrics::evaluate`] of the output image (what `multicapture
    /// evaluate` prints for it).
    pub metrics: ImageMetrics,
    /// The paper's figure as Table 1 takes it: on the raw `Q_1` for the
    /// `first` estimator, on the raw `Q_N` for `last`, else `metrics.paper_std`.
    pub table_paper_std: f64,
    /// The output image in scene levels ([`metrics::to_scene_levels`]).
    pub levels: Array2<f32>,
}

/// Runs `row` on a simulated stack and scores it against `truth` (scene
/// levels). `truth_field` is the dense truth motion of a `"kind": "field"`
/// stack, if any.
pub fn run_row(
    stack: &CaptureStack,
    truth: ArrayView2<f32>,
    truth_field: Option<ArrayView4<f32>>,
    row: &TableRow,
    progress: &dyn Progress,
) -> Result<RowResult> {
    let opts = ReconstructOptions {
        motion: row.motion,
        estimator: row.estimator,
    };
    let output = pipeline::reconstruct(stack, truth_field, &opts, progress)?;
    let meta = stack.meta();
    let n = stack.captures();
    let image = output.reconstruction.image_dv.view();
    let m = metrics::evaluate(image, truth, meta, n)?;
    let raw_read = match row.estimator {
        EstimatorKind::First => Some(1),
        EstimatorKind::Last => Some(n),
        _ => None,
    };
    let table_paper_std = match raw_read {
        Some(k) => {
            let q = pipeline::stack_in_dv(stack);
            let frame = q.index_axis(Axis(0), k).mapv(|v| v as f32);
            metrics::paper_std(frame.view(), truth)?
        }
        None => m.paper_std,
    };
    let electrons_per_level = electrons_per_level(stack)?;
    let levels = metrics::to_scene_levels(image, meta.gain_e_per_dv, electrons_per_level, n);
    Ok(RowResult {
        output,
        metrics: m,
        table_paper_std,
        levels,
    })
}

/// The simulated stack's electrons per scene level per capture (from its
/// sidecar's truth section).
fn electrons_per_level(stack: &CaptureStack) -> Result<f64> {
    stack
        .meta()
        .truth
        .as_ref()
        .map(|t| t.electrons_per_level_per_capture)
        .ok_or_else(|| Error::param("truth", "the stack has no truth section"))
}

/// Figure material of one image, from seed 1.
#[derive(Debug, Clone)]
pub struct Figures {
    /// The truth in scene levels.
    pub truth: Array2<f32>,
    /// Each row's image in scene levels, in row order.
    pub levels: Vec<Array2<f32>>,
    /// Each row's paper interval field ([`ReconstructOutput::paper_field`]).
    pub fields: Vec<Option<MotionField>>,
}

/// One column of the results.
#[derive(Debug, Clone)]
pub struct ImageResult {
    /// The scene.
    pub image: TableImage,
    /// `per_seed[s][r]`: metrics of row `r` for seed `s + 1`, with
    /// `paper_std` as Table 1 takes it ([`RowResult::table_paper_std`]).
    pub per_seed: Vec<Vec<ImageMetrics>>,
    /// Per row, over the seeds.
    pub stats: Vec<MetricStats>,
    /// The paper's figure of a perfect, noise-free estimate
    /// ([`noise_free_paper_std`]), over the seeds: what no unbiased
    /// estimator is expected to go below.
    pub noise_free_paper_std: Stat,
    /// Seed 1's images and fields.
    pub figures: Figures,
}

/// The reproduced table.
#[derive(Debug, Clone)]
pub struct Table1 {
    /// What ran.
    pub config: Table1Config,
    /// One per image, in the configuration's order.
    pub images: Vec<ImageResult>,
}

/// Per (image, seed): table metrics per row, the noise-free figure
/// ([`noise_free_paper_std`]), and the figure material when asked for (seed 1).
type SeedRun = (Vec<ImageMetrics>, f64, Option<Figures>);

/// The paper's figure of a perfect estimate: the truth itself, put into DV
/// at the full exposure with the stack's own gain
/// (`truth * electrons_per_level_per_capture * N / gain_e_per_dv`), without
/// noise or quantization.
///
/// The figure mixes DV and levels, so it is not 0 for a perfect image: with
/// `c` DV per level it is `|c - 1| * std(truth)`. For any image
/// `c * (truth + e)` whose error `e` has zero mean at every pixel (an
/// unbiased estimate), the expected square of the figure is this value
/// squared plus `c^2` times the expected sample variance of `e`, because the
/// error-truth covariance term has zero mean. So no unbiased estimator is expected to beat it, and
/// one can only beat it by a bias that correlates negatively with the truth
/// (the paper estimator's clamping at 0, say).
pub fn noise_free_paper_std(stack: &CaptureStack, truth: ArrayView2<f32>) -> Result<f64> {
    let dv_per_level =
        electrons_per_level(stack)? * stack.captures() as f64 / stack.meta().gain_e_per_dv;
    let ideal = truth.mapv(|v| (f64::from(v) * dv_per_level) as f32);
    metrics::paper_std(ideal.view(), truth)
}

fn run_one(
    cfg: &Table1Config,
    scene: &Array2<f64>,
    image: &TableImage,
    seed: u64,
) -> Result<SeedRun> {
    let window = Window {
        row: image.origin.0,
        col: image.origin.1,
        rows: cfg.sensor_px,
        cols: cfg.sensor_px,
    };
    let sensor = SensorConfig {
        seed,
        ..cfg.sensor.clone()
    };
    let spec = MotionSpec::Linear {
        drow: cfg.shift_px[0],
        dcol: cfg.shift_px[1],
    };
    let motion = sample_motion(&spec, sensor.captures, sensor.substeps)?;
    let sim = simulate_motion(
        scene,
        window,
        Some(cfg.border_px),
        &motion,
        &sensor,
        &NoProgress,
    )?;
    let keep_figures = seed == 1;
    let mut table = Vec::with_capacity(cfg.rows.len());
    let mut levels = Vec::new();
    let mut fields = Vec::new();
    for row in &cfg.rows {
        let r = run_row(
            &sim.stack,
            sim.truth.view(),
            sim.motion_field.as_ref().map(|f| f.view()),
            row,
            &NoProgress,
        )?;
        table.push(ImageMetrics {
            paper_std: r.table_paper_std,
            ..r.metrics
        });
        if keep_figures {
            levels.push(r.levels);
            fields.push(r.output.paper_field);
        }
    }
    let noise_free = noise_free_paper_std(&sim.stack, sim.truth.view())?;
    let figures = keep_figures.then(|| Figures {
        truth: sim.truth.clone(),
        levels,
        fields,
    });
    Ok((table, noise_free, figures))
}

/// Runs the table: every image x seed in parallel (each run is
/// deterministic, so the result does not depend on the thread count).
/// `progress` counts (image, seed) runs.
pub fn run_table1(cfg: &Table1Config, progress: &dyn Progress) -> Result<Table1> {
    cfg.validate()?;
    let scenes: Vec<Array2<f64>> = cfg
        .images
        .iter()
        .map(|im| match im.source {
            SceneSource::Chart(c) => Ok(c.render()),
            SceneSource::DataFile(f) => load_image(&cfg.data_dir.join(f)),
        })
        .collect::<Result<_>>()?;
    let jobs: Vec<(usize, u64)> = (0..cfg.images.len())
        .flat_map(|i| (1..=cfg.seeds).map(move |s| (i, s)))
        .collect();
    progress.start("table1", jobs.len() as u64);
    let runs: Vec<Result<SeedRun>> = jobs
        .par_iter()
        .map(|&(i, seed)| {
            let r = run_one(cfg, &scenes[i], &cfg.images[i], seed).map_err(|e| {
                Error::param("table1", format!("{} seed {seed}: {e}", cfg.images[i].name))
            });
            progress.inc(1);
            r
        })
        .collect();
    progress.finish();
    let mut runs = runs.into_iter();
    let mut images = Vec::with_capacity(cfg.images.len());
    for image in &cfg.images {
        let mut per_seed = Vec::new();
        let mut noise_free = Vec::new();
        let mut figures = None;
        for _ in 0..cfg.seeds {
            let (m, nf, f) = runs.next().expect("one run per (image, seed)")?;
            per_seed.push(m);
            noise_free.push(nf);
            figures = figures.or(f);
        }
        let stats = (0..cfg.rows.len())
            .map(|r| MetricStats::of(&per_seed.iter().map(|s| s[r]).collect::<Vec<_>>()))
            .collect();
        images.push(ImageResult {
            image: *image,
            per_seed,
            stats,
            noise_free_paper_std: Stat::of(&noise_free),
            figures: figures.expect("seed 1 keeps its figures"),
        });
    }
    Ok(Table1 {
        config: cfg.clone(),
        images,
    })
}

/// A JSON object with its keys in the given order.
struct Ordered<'a, T: Serialize>(Vec<(&'a str, T)>);

impl<T: Serialize> Serialize for Ordered<'_, T> {
    fn serialize<S: serde::Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
        use serde::ser::SerializeMap;
        let mut map = s.serialize_map(Some(self.0.len()))?;
        for (k, v) in &self.0 {
            map.serialize_entry(k, v)?;
        }
        map.end()
    }
}

/// Formats a mean and spread: `mean ± std` with `digits` decimals.
fn pm(s: &Stat, digits: usize) -> String {
    format!("{:.*} ± {:.*}", digits, s.mean, digits, s.std)
}

impl Table1 {
    /// `table.json`: `{image: {row: {metric: {"mean", "std"}}}}`, images,
    /// rows and metrics in table order (a non-finite value is `null`), then
    /// per image the line [`NOISE_FREE_ROW`] with its `paper_std` alone.
    pub fn to_json(&self) -> Result<String> {
        #[derive(Serialize)]
        #[serde(untagged)]
        enum Line {
            Row(MetricStats),
            NoiseFree { paper_std: Stat },
        }
        let doc = Ordered(
            self.images
                .iter()
                .map(|im| {
                    let mut lines: Vec<(&str, Line)> = self
                        .config
                        .rows
                        .iter()
                        .zip(&im.stats)
                        .map(|(r, s)| (r.name, Line::Row(*s)))
                        .collect();
                    lines.push((
                        NOISE_FREE_ROW,
                        Line::NoiseFree {
                            paper_std: im.noise_free_paper_std,
                        },
                    ));
                    (im.image.name, Ordered(lines))
                })
                .collect(),
        );
        serde_json::to_string_pretty(&doc)
            .map_err(|e| Error::format("table.json", format!("serializing: {e}")))
    }

    /// The figure files: `(file name, what it shows)` per image, in order.
    fn figure_names(&self, im: &ImageResult) -> Vec<(String, String)> {
        let mut v = vec![(
            format!("{}_truth.png", im.image.name),
            "truth (scene levels)".to_string(),
        )];
        for row in &self.config.rows {
            let fig = PAPER_ROWS
                .iter()
                .position(|p| *p == row.name)
                .map(|k| format!("Figure 7{}: ", ['a', 'b', 'c', 'd'][k]))
                .unwrap_or_default();
            v.push((
                format!("{}_{}.png", im.image.name, slug(row.name)),
                format!("{fig}{}", row.name),
            ));
        }
        for (t, label) in self.fig6_intervals(im) {
            for (which, letter) in [("estimated", 'a'), ("perfect", 'b')] {
                v.push((
                    format!("{}_fig6{letter}_{which}_t{t}.png", im.image.name),
                    format!("Figure 6{letter}: {which} motion vectors, interval t = {t} ({label})"),
                ));
            }
        }
        v
    }

    /// The estimated and perfect fields (rows paper + paper, oracle + paper)
    /// of seed 1, when both rows ran.
    fn fig6_fields<'a>(&self, im: &'a ImageResult) -> Option<(&'a MotionField, &'a MotionField)> {
        let find = |motion| {
            self.config
                .rows
                .iter()
                .position(|r| r.estimator == EstimatorKind::Paper && r.motion == motion)
                .and_then(|i| im.figures.fields[i].as_ref())
        };
        Some((find(MotionMethod::Paper)?, find(MotionMethod::Oracle)?))
    }

    /// Intervals drawn for Figure 6: 0 (the paper's) and the first in which
    /// the perfect field moves, if another.
    fn fig6_intervals(&self, im: &ImageResult) -> Vec<(usize, &'static str)> {
        let Some((_, perfect)) = self.fig6_fields(im) else {
            return Vec::new();
        };
        let mut v = vec![(0, "first to second capture, as in the paper")];
        let moving = (0..perfect.intervals()).find(|&t| {
            perfect
                .vectors()
                .index_axis(Axis(0), t)
                .iter()
                .any(|&x| x != 0.0)
        });
        if let Some(t) = moving.filter(|&t| t != 0) {
            v.push((t, "the first interval in which the scene moves"));
        }
        v
    }

    /// `table.md`: the paper's figure with the published and Octave numbers
    /// beside ours, then RMSE, PSNR and SSIM, then the list of figure files.
    pub fn to_markdown(&self) -> String {
        let cfg = &self.config;
        let mut s = String::new();
        s.push_str("# Table 1, reproduced\n\n");
        s.push_str(&format!(
            "Setup: {px}x{px} sensor, border {b}, linear motion {dr},{dc} over the exposure, \
             {n} captures of {tau} ms, read noise {rn} e-, {ph} photons per level per capture, \
             QE {qe}, seeds 1..={k}. Ours: mean ± std over the seeds.\n\n",
            px = cfg.sensor_px,
            b = cfg.border_px,
            dr = cfg.shift_px[0],
            dc = cfg.shift_px[1],
            n = cfg.sensor.captures,
            tau = cfg.sensor.tau_s * 1e3,
            rn = cfg.sensor.read_noise_e,
            ph = cfg.sensor.photons_per_level,
            qe = cfg.sensor.qe,
            k = cfg.seeds,
        ));
        s.push_str(
            "## The paper's figure: std of (image - truth), digital counts\n\n\
             `10 ms` on the raw first read Q_1 (unscaled), `160 ms` on Q_N, as the paper.\n\n",
        );
        s.push_str("| row |");
        for im in &self.images {
            s.push_str(&format!(
                " {n} ours | {n} paper (published) | {n} paper code (Octave, 3 seeds) |",
                n = im.image.name
            ));
        }
        s.push_str("\n|---|");
        for _ in &self.images {
            s.push_str("---:|---:|---:|");
        }
        s.push('\n');
        for (r, row) in cfg.rows.iter().enumerate() {
            s.push_str(&format!("| {} |", row.name));
            let paper_idx = PAPER_ROWS.iter().position(|p| *p == row.name);
            for im in &self.images {
                let (published, octave) = match paper_idx {
                    Some(k) => (
                        format!("{}", im.image.published[k]),
                        format!("{}", im.image.octave[k]),
                    ),
                    None => ("–".to_string(), "–".to_string()),
                };
                s.push_str(&format!(
                    " {} | {published} | {octave} |",
                    pm(&im.stats[r].paper_std, 3)
                ));
            }
            s.push('\n');
        }
        s.push_str(&format!("| {NOISE_FREE_ROW} |"));
        for im in &self.images {
            s.push_str(&format!(" {} | – | – |", pm(&im.noise_free_paper_std, 3)));
        }
        s.push_str(
            "\n\nThe figure mixes DV and scene levels, so a perfect image does not score 0: \
             the last line is the figure of the truth itself, put into DV with the stack's \
             gain (c DV per level), which is |c - 1| x std(truth). For an unbiased estimate \
             the expected square of the figure is that line's square plus c^2 times the \
             error's variance (the error-truth covariance has zero mean), so no unbiased \
             estimator is expected to score below it; a lower figure comes from a bias that \
             is negatively correlated with the truth, such as clamping negative estimates \
             to 0 where the truth is 0.\n",
        );
        type Pick = fn(&MetricStats) -> &Stat;
        let others: [(&str, Pick, usize); 3] = [
            ("RMSE, scene levels", |m| &m.rmse, 3),
            ("PSNR, dB (peak 255)", |m| &m.psnr_db, 2),
            ("SSIM", |m| &m.ssim, 4),
        ];
        for (title, pick, digits) in others {
            s.push_str(&format!(
                "\n## {title} (image scaled to the full exposure, in scene levels)\n\n| row |"
            ));
            for im in &self.images {
                s.push_str(&format!(" {} |", im.image.name));
            }
            s.push_str("\n|---|");
            for _ in &self.images {
                s.push_str("---:|");
            }
            s.push('\n');
            for (r, row) in cfg.rows.iter().enumerate() {
                s.push_str(&format!("| {} |", row.name));
                for im in &self.images {
                    s.push_str(&format!(" {} |", pm(pick(&im.stats[r]), digits)));
                }
                s.push('\n');
            }
        }
        s.push_str(
            "\n## Figures (seed 1)\n\nPanels: scene levels, round(clamp(level, 0, 255)), the same \
             mapping for every image (the 10 ms one scaled to the full exposure). Quiver plots: \
             every 4th vector, 6 px per sensor pixel, over the faded truth; gray dots are zero \
             vectors. Figure 6 at t = 0 is the paper's \"first frame to the second\"; the \
             scene does not move in that interval (createPositionsLin), so the first moving \
             interval is drawn too.\n\n",
        );
        for im in &self.images {
            for (file, what) in self.figure_names(im) {
                s.push_str(&format!("- `{file}`: {} {what}\n", im.image.name));
            }
        }
        s
    }

    /// Every output file: `table.md`, `table.json` and the figures.
    pub fn outputs(&self) -> Result<OutputSet> {
        let mut out = OutputSet::new();
        out.add("table.md", self.to_markdown().into_bytes())?;
        out.add("table.json", self.to_json()?.into_bytes())?;
        for im in &self.images {
            let names = self.figure_names(im);
            let mut names = names.into_iter().map(|(f, _)| f);
            let truth = levels_to_gray(im.figures.truth.view());
            out.add_png_gray(names.next().expect("truth"), &truth)?;
            for levels in &im.figures.levels {
                out.add_png_gray(
                    names.next().expect("one per row"),
                    &levels_to_gray(levels.view()),
                )?;
            }
            if let Some((est, perfect)) = self.fig6_fields(im) {
                let style = QuiverStyle {
                    px_per_motion_px: Some(
                        0.6 * (QuiverStyle::default().every * QuiverStyle::default().cell_px)
                            as f64,
                    ),
                    ..QuiverStyle::default()
                };
                for (t, _) in self.fig6_intervals(im) {
                    for field in [est, perfect] {
                        let q = quiver(field, t, &style, Some(truth.view()))?;
                        out.add_png_gray(names.next().expect("fig6"), &q)?;
                    }
                }
            }
        }
        Ok(out)
    }

    /// Writes [`Table1::outputs`] into `dir` (created if missing), all or nothing.
    pub fn write(&self, dir: &Path) -> Result<()> {
        self.outputs()?.write_to(dir)
    }
}

#[cfg(test)]
mod tests;
