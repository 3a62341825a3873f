//! `reproduce motion`: how the motion stage and the tracked estimator fare on
//! motions past the paper's global linear shift (the paper's conclusion and
//! section 4 of `DESIGN.md`), and the paper's dynamic-range argument of the
//! end of section II.2 (a bright point that moves spreads its charge over
//! many pixels, so tracking it recovers more than one pixel's well).
//!
//! # Setup
//!
//! A square sensor (default 100 x 100) on each scene of [`MOTION_SCENES`]
//! (the built-in `chart:dead-leaves`, `DIR/cameraman.png`, `DIR/lena.png`),
//! **no black border**: the scene fills the window and content enters from
//! outside it as in a real camera (a black frame has no texture, so motion
//! there is unobservable and would only dilute the motion errors). The
//! paper's sensor ([`SensorConfig::default`]: 16 captures of 10 ms, read
//! noise 60 e-, 30 photons per level per capture, QE 0.25, 8-bit ADC with
//! automatic gain), seeds `1..=K`. The cases ([`MotionCase`]):
//!
//! | case | motion |
//! |---|---|
//! | `static` | none |
//! | `subpixel` | linear 2.5 px down, 1.5 px left over the exposure, *unrounded* (a `path` of `k (2.5, -1.5) / N`: fractional positions, unlike `createPositionsLin`) |
//! | `shake` | camera shake: `shake:0.35,7`, a Gaussian random walk of 0.35 px per axis per capture |
//! | `rotation` | `rotation:4`, 4 degrees about the window centre (3.5 px at the corners of a 100 px sensor) |
//! | `object` | a 30 % x 30 % patch of the first view moving 6 % down and 10 % right of the sensor size (`object:...`), occluding and uncovering the static background |
//! | `highlight` | the scene at a quarter of its levels (at most 64) with a 3 x 3 highlight of [`HIGHLIGHT_LEVEL`] levels at the window centre, the whole scene moving `linear:0,16` (1 px per capture), full well [`HIGHLIGHT_FULL_WELL_E`] e- |
//!
//! The highlight case is sized so that a static pixel under the highlight
//! would collect `16 * 1200 * 7.5 = 144000` e-, 3.6 wells, while each pixel
//! the moving highlight crosses sees it for 3 captures: `3 * 9000 + 13 *
//! 480 = 33240` e- at most, below the well (less its 4 read-noise sd margin,
//! 39760 e-). One pixel's well is `40000 / (7.5 * 16) = 333` levels at the
//! full exposure.
//!
//! # Rows (methods)
//!
//! [`MOTION_ROWS`]: the single captures `first` and `last` (scaled to the
//! full exposure), `liu` (per pixel, stops at motion or saturation),
//! `none + blue` (the per-pixel BLUE, no motion), `oracle + blue` (the truth
//! motion: the paper's perfect vectors for whole-pixel global motion, else
//! the simulator's dense truth; [`crate::pipeline::truth_displacement`];
//! jump test, which ends a background point's track where the object covers
//! it) and `auto + blue` ([`crate::motion::auto`], jump test, static
//! preference).
//! `best single capture` is, per seed, whichever of `first` and `last` has
//! the higher PSNR.
//!
//! # Metrics
//!
//! RMSE, PSNR (peak 255) and SSIM of each row's image in scene levels
//! against the truth (the scene at the first capture), mean and sample
//! standard deviation over the seeds. Motion: the endpoint error (EPE, px)
//! of the displacement field that `auto + blue` followed against the truth
//! displacement, mean over captures 2..N and over the pixels whose truth
//! point stays on the sensor during every capture (a non-finite estimate is
//! left out and counted in `auto_missing_fraction`); `zero_epe_px` is the EPE
//! of the zero field (the truth's mean displacement), for scale. Highlight
//! case: the mean level of each row over the highlight's 9 pixels in the
//! truth, against [`HIGHLIGHT_LEVEL`] and the well's level.
//!
//! # Targets (PASS / FAIL per case and scene, on the means over seeds)
//!
//! - every case: `auto + blue` PSNR at least `oracle + blue` PSNR - 1 dB;
//! - `static`: `auto + blue` RMSE at most 1.02 x `none + blue` RMSE;
//! - `highlight`: `auto + blue` and `oracle + blue` highlight levels above
//!   one pixel's well.
//!
//! # `table.json`
//!
//! `{case: {scene: {...}}}`, cases and scenes in table order; each scene's
//! object holds, in order: one key per row (`"first"`, `"last"`, `"liu"`,
//! `"none + blue"`, `"oracle + blue"`, `"auto + blue"`) and `"best single
//! capture"`, each `{"rmse", "psnr_db", "ssim"}` of `{"mean", "std"}` (scene
//! levels; dB); `"motion"`: `{"auto_epe_px", "zero_epe_px",
//! "auto_missing_fraction"}` of `{"mean", "std"}`; for the highlight case
//! `"highlight"`: `{"truth_level", "well_level", ROW: {"mean", "std"}...}`;
//! and `"targets"`: `{TARGET: {"pass": bool, "detail": string}}`. A
//! non-finite number is `null`.
//!
//! Every (case, scene, seed) run is deterministic and the runs are
//! independent, so the result does not depend on the thread count.

use std::path::{Path, PathBuf};

use ndarray::{Array2, ArrayView4};
use rayon::prelude::*;
use serde::Serialize;
use serde_json::Value;

use super::{RowResult, SceneSource, Stat, TableRow, run_row};
use crate::error::{Error, Result};
use crate::pipeline::{self, EstimatorKind, MotionMethod};
use crate::progress::{NoProgress, Progress};
use crate::report::figures::levels_to_gray;
use crate::report::{OutputSet, slug};
use crate::simulate::{
    Chart, MotionSpec, SensorConfig, Simulation, Window, load_image, sample_motion, simulate_motion,
};

/// The level of the moving highlight (scene levels; white is 255).
pub const HIGHLIGHT_LEVEL: f64 = 1200.0;

/// The full well of the highlight case, electrons.
pub const HIGHLIGHT_FULL_WELL_E: f64 = 40_000.0;

/// Side of the square highlight, pixels.
pub const HIGHLIGHT_SIDE_PX: usize = 3;

/// The background of the highlight case: the scene times this.
pub const HIGHLIGHT_BACKGROUND_SCALE: f64 = 0.25;

/// One test case: a motion of the scene (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MotionCase {
    /// No motion.
    Static,
    /// Unrounded linear motion 2.5 px down, 1.5 px left.
    Subpixel,
    /// Camera shake: a seeded random walk.
    Shake,
    /// Rotation about the window centre.
    Rotation,
    /// A moving object over a static background.
    Object,
    /// A bright highlight moving over a darker background, full well set.
    Highlight,
}

/// Every case, in table order.
pub const MOTION_CASES: &[MotionCase] = &[
    MotionCase::Static,
    MotionCase::Subpixel,
    MotionCase::Shake,
    MotionCase::Rotation,
    MotionCase::Object,
    MotionCase::Highlight,
];

impl MotionCase {
    /// The case's key in `table.json`.
    pub fn name(self) -> &'static str {
        match self {
            MotionCase::Static => "static",
            MotionCase::Subpixel => "subpixel",
            MotionCase::Shake => "shake",
            MotionCase::Rotation => "rotation",
            MotionCase::Object => "object",
            MotionCase::Highlight => "highlight",
        }
    }

    /// The motion on a `sensor_px` square sensor with `captures` captures.
    pub fn motion(self, sensor_px: usize, captures: usize) -> MotionSpec {
        let frac = |f: f64| (f * sensor_px as f64).round().max(1.0);
        match self {
            MotionCase::Static => MotionSpec::None,
            MotionCase::Subpixel => {
                let n = captures as f64;
                MotionSpec::Path(
                    (0..captures)
                        .map(|k| [2.5 * k as f64 / n, -1.5 * k as f64 / n])
                        .collect(),
                )
            }
            MotionCase::Shake => MotionSpec::Shake {
                sigma: 0.35,
                seed: 7,
            },
            MotionCase::Rotation => MotionSpec::Rotation { degrees: 4.0 },
            MotionCase::Object => MotionSpec::Object {
                rect: Window {
                    row: frac(0.35) as usize,
                    col: frac(0.30) as usize,
                    rows: frac(0.30) as usize,
                    cols: frac(0.30) as usize,
                },
                drow: frac(0.06),
                dcol: frac(0.10),
            },
            MotionCase::Highlight => MotionSpec::Linear {
                drow: 0.0,
                dcol: captures as f64,
            },
        }
    }

    /// What the motion is, for `table.md`.
    pub fn describe(self, sensor_px: usize, captures: usize) -> String {
        match self.motion(sensor_px, captures) {
            MotionSpec::None => "no motion".to_string(),
            MotionSpec::Path(_) => {
                "linear 2.5 px down, 1.5 px left over the exposure, unrounded (fractional positions)"
                    .to_string()
            }
            MotionSpec::Shake { sigma, seed } => {
                format!("camera shake: random walk, {sigma} px per axis per capture (walk seed {seed})")
            }
            MotionSpec::Rotation { degrees } => {
                format!("rotation by {degrees} degrees about the window centre")
            }
            MotionSpec::Object { rect, drow, dcol } => format!(
                "object: the {}x{} patch at ({}, {}) moves {drow},{dcol} px over the static background",
                rect.rows, rect.cols, rect.row, rect.col
            ),
            MotionSpec::Linear { drow, dcol } => format!(
                "a {s}x{s} highlight of {HIGHLIGHT_LEVEL} levels on the scene at {HIGHLIGHT_BACKGROUND_SCALE} of its levels, all moving linear:{drow},{dcol}; full well {HIGHLIGHT_FULL_WELL_E} e-",
                s = HIGHLIGHT_SIDE_PX
            ),
            other => format!("{other:?}"),
        }
    }
}

/// One test scene: where it comes from and where the sensor looks.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct MotionScene {
    /// The scene's key in `table.json`.
    pub name: &'static str,
    /// The scene.
    pub source: SceneSource,
    /// 1-based top-left row and column of a 100-pixel window, moved to keep
    /// the window's centre for other sizes.
    pub origin: (usize, usize),
}

/// The test scenes.
pub const MOTION_SCENES: &[MotionScene] = &[
    MotionScene {
        name: "dead-leaves",
        source: SceneSource::Chart(Chart::DeadLeaves),
        origin: (79, 79),
    },
    MotionScene {
        name: "cameraman",
        source: SceneSource::DataFile("cameraman.png"),
        origin: (40, 70),
    },
    MotionScene {
        name: "lena",
        source: SceneSource::DataFile("lena.png"),
        origin: (210, 200),
    },
];

/// The rows, in table order (see the module docs).
pub const MOTION_ROWS: &[TableRow] = &[
    TableRow {
        name: "first",
        estimator: EstimatorKind::First,
        motion: MotionMethod::None,
    },
    TableRow {
        name: "last",
        estimator: EstimatorKind::Last,
        motion: MotionMethod::None,
    },
    TableRow {
        name: "liu",
        estimator: EstimatorKind::Liu,
        motion: MotionMethod::None,
    },
    TableRow {
        name: "none + blue",
        estimator: EstimatorKind::Blue,
        motion: MotionMethod::None,
    },
    TableRow {
        name: "oracle + blue",
        estimator: EstimatorKind::Blue,
        motion: MotionMethod::Oracle,
    },
    TableRow {
        name: "auto + blue",
        estimator: EstimatorKind::Blue,
        motion: MotionMethod::Auto,
    },
];

/// Indices into [`MOTION_ROWS`].
const FIRST: usize = 0;
const LAST: usize = 1;
const NONE_BLUE: usize = 3;
const ORACLE_BLUE: usize = 4;
const AUTO_BLUE: usize = 5;

/// Largest PSNR deficit of `auto + blue` against `oracle + blue`, dB.
pub const TARGET_PSNR_GAP_DB: f64 = 1.0;

/// Largest RMSE ratio of `auto + blue` to `none + blue` on a static scene.
pub const TARGET_STATIC_RMSE_RATIO: f64 = 1.02;

/// What [`run_motion`] runs.
#[derive(Debug, Clone, PartialEq)]
pub struct MotionConfig {
    /// The folder holding the scenes' image files.
    pub data_dir: PathBuf,
    /// Seeds `1..=seeds`, at least 1.
    pub seeds: u64,
    /// Side of the square sensor, pixels, 32 to 200.
    pub sensor_px: usize,
    /// The sensor; its `seed` is replaced by each run's seed, its full well
    /// by [`HIGHLIGHT_FULL_WELL_E`] in the highlight case.
    pub sensor: SensorConfig,
    /// The cases.
    pub cases: Vec<MotionCase>,
    /// The scenes.
    pub scenes: Vec<MotionScene>,
}

impl MotionConfig {
    /// Every case on every scene, 100 x 100 sensor, the paper's sensor.
    pub fn standard(data_dir: impl Into<PathBuf>, seeds: u64) -> Self {
        MotionConfig {
            data_dir: data_dir.into(),
            seeds,
            sensor_px: 100,
            sensor: SensorConfig::default(),
            cases: MOTION_CASES.to_vec(),
            scenes: MOTION_SCENES.to_vec(),
        }
    }

    /// Checks seeds, size, sensor and that every scene file exists.
    pub fn validate(&self) -> Result<()> {
        if self.seeds == 0 {
            return Err(Error::param("seeds", "0; valid: 1 or more"));
        }
        if !(32..=200).contains(&self.sensor_px) {
            return Err(Error::param(
                "sensor",
                format!("{} px; valid: 32 to 200", self.sensor_px),
            ));
        }
        if self.cases.is_empty() || self.scenes.is_empty() {
            return Err(Error::param(
                "cases",
                "no cases or no scenes; valid: at least one of each",
            ));
        }
        self.sensor.validate()?;
        for scene in &self.scenes {
            scene
                .source
                .check_present(&self.data_dir, &format!("the '{}' scene", scene.name))?;
        }
        Ok(())
    }

    /// The window on `scene` (`scene_dims` = its size): the 100-pixel
    /// window's centre kept, clamped inside the scene.
    fn window(&self, scene: &MotionScene, scene_dims: (usize, usize)) -> Result<Window> {
        let px = self.sensor_px;
        let place = |origin: usize, size: usize| -> Option<usize> {
            let centre = origin as i64 - 1 + 50;
            let top = (centre - px as i64 / 2).max(0) as usize;
            (size >= px).then(|| top.min(size - px) + 1)
        };
        match (
            place(scene.origin.0, scene_dims.0),
            place(scene.origin.1, scene_dims.1),
        ) {
            (Some(row), Some(col)) => Ok(Window {
                row,
                col,
                rows: px,
                cols: px,
            }),
            _ => Err(Error::param(
                "sensor",
                format!(
                    "{px} px does not fit the {}x{} scene '{}'",
                    scene_dims.0, scene_dims.1, scene.name
                ),
            )),
        }
    }
}

/// One (case, scene, seed) run.
#[derive(Debug, Clone)]
pub struct SeedResult {
    /// Per row: RMSE, PSNR, SSIM (scene levels).
    pub metrics: Vec<[f64; 3]>,
    /// EPE of the auto field, px.
    pub auto_epe_px: f64,
    /// EPE of the zero field, px.
    pub zero_epe_px: f64,
    /// Fraction of the scored (pixel, capture) pairs where the auto field
    /// is not finite.
    pub auto_missing_fraction: f64,
    /// Highlight case: each row's mean level over the highlight.
    pub highlight_levels: Option<Vec<f64>>,
}

/// A target and whether it holds.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Target {
    /// Whether it holds.
    pub pass: bool,
    /// The numbers behind it.
    pub detail: String,
}

/// One (case, scene) cell.
#[derive(Debug, Clone)]
pub struct CellResult {
    /// The case.
    pub case: MotionCase,
    /// The scene.
    pub scene: MotionScene,
    /// Per seed.
    pub per_seed: Vec<SeedResult>,
    /// Seed 1's truth and images (scene levels), for the panels.
    pub truth: Array2<f32>,
    /// Seed 1's images, in row order.
    pub levels: Vec<Array2<f32>>,
}

/// The metric names of [`SeedResult::metrics`].
const METRICS: [&str; 3] = ["rmse", "psnr_db", "ssim"];

impl CellResult {
    /// Over the seeds: metric `m` (index into `["rmse", "psnr_db", "ssim"]`) of row `r`.
    pub fn stat(&self, r: usize, m: usize) -> Stat {
        Stat::of(
            &self
                .per_seed
                .iter()
                .map(|s| s.metrics[r][m])
                .collect::<Vec<_>>(),
        )
    }

    /// Over the seeds: metric `m` of the best single capture (per seed, the
    /// one of first and last with the higher PSNR).
    pub fn best_single(&self, m: usize) -> Stat {
        Stat::of(
            &self
                .per_seed
                .iter()
                .map(|s| {
                    let best = if s.metrics[FIRST][1] >= s.metrics[LAST][1] {
                        FIRST
                    } else {
                        LAST
                    };
                    s.metrics[best][m]
                })
                .collect::<Vec<_>>(),
        )
    }

    fn stat_of(&self, f: impl Fn(&SeedResult) -> f64) -> Stat {
        Stat::of(&self.per_seed.iter().map(f).collect::<Vec<_>>())
    }

    /// Over the seeds: the highlight level of row `r` (highlight case only).
    pub fn highlight(&self, r: usize) -> Option<Stat> {
        let v: Option<Vec<f64>> = self
            .per_seed
            .iter()
            .map(|s| s.highlight_levels.as_ref().map(|h| h[r]))
            .collect();
        v.map(|v| Stat::of(&v))
    }

    /// The targets of this cell, by name (see the module docs).
    pub fn targets(&self, sensor: &SensorConfig) -> Vec<(&'static str, Target)> {
        let mut t = Vec::new();
        let auto = self.stat(AUTO_BLUE, 1).mean;
        let oracle = self.stat(ORACLE_BLUE, 1).mean;
        t.push((
            "auto within 1 dB of oracle",
            Target {
                pass: auto >= oracle - TARGET_PSNR_GAP_DB,
                detail: format!("auto + blue {auto:.2} dB, oracle + blue {oracle:.2} dB"),
            },
        ));
        if self.case == MotionCase::Static {
            let a = self.stat(AUTO_BLUE, 0).mean;
            let n = self.stat(NONE_BLUE, 0).mean;
            t.push((
                "static: auto rmse within 2% of none",
                Target {
                    pass: a <= TARGET_STATIC_RMSE_RATIO * n,
                    detail: format!(
                        "auto + blue rmse {a:.3}, none + blue {n:.3} (ratio {:.4})",
                        a / n
                    ),
                },
            ));
        }
        if let (Some(a), Some(o)) = (self.highlight(AUTO_BLUE), self.highlight(ORACLE_BLUE)) {
            let well = well_level(sensor);
            t.push((
                "highlight: oracle and auto above one well",
                Target {
                    pass: a.mean > well && o.mean > well,
                    detail: format!(
                        "auto + blue {:.0}, oracle + blue {:.0} levels; well {well:.0}, truth {HIGHLIGHT_LEVEL}",
                        a.mean, o.mean
                    ),
                },
            ));
        }
        t
    }
}

/// One pixel's full well in scene levels at the full exposure.
fn well_level(sensor: &SensorConfig) -> f64 {
    HIGHLIGHT_FULL_WELL_E / (sensor.electrons_per_level() * sensor.captures as f64)
}

/// The whole report.
#[derive(Debug, Clone)]
pub struct MotionReport {
    /// What ran.
    pub config: MotionConfig,
    /// Case-major, then scene, in the configuration's order.
    pub cells: Vec<CellResult>,
}

/// The highlight's rectangle in sensor coordinates (0-based top-left, side).
fn highlight_rect(sensor_px: usize) -> (usize, usize) {
    let top = sensor_px / 2 - HIGHLIGHT_SIDE_PX / 2;
    (top, top)
}

/// The scene of a case: as it is, or for the highlight case the scene at a
/// quarter of its levels with the highlight at the window's centre.
fn case_scene(case: MotionCase, scene: &Array2<f64>, window: Window) -> Array2<f64> {
    if case != MotionCase::Highlight {
        return scene.clone();
    }
    let mut s = scene.mapv(|v| v * HIGHLIGHT_BACKGROUND_SCALE);
    let (r0, c0) = highlight_rect(window.rows);
    let (wr, wc) = (window.row - 1, window.col - 1);
    for r in 0..HIGHLIGHT_SIDE_PX {
        for c in 0..HIGHLIGHT_SIDE_PX {
            s[[wr + r0 + r, wc + c0 + c]] = HIGHLIGHT_LEVEL;
        }
    }
    s
}

/// Endpoint errors of `estimate` against `truth` (both `(N, rows, cols,
/// 2)`): mean over captures 2..N and over pixels whose truth point stays on
/// the sensor in every capture. Returns (auto EPE, zero-field EPE, missing
/// fraction).
pub fn endpoint_errors(estimate: ArrayView4<f32>, truth: ArrayView4<f32>) -> (f64, f64, f64) {
    let (n, rows, cols, _) = truth.dim();
    let (mut sum, mut zero, mut count, mut missing, mut scored) =
        (0.0, 0.0, 0usize, 0usize, 0usize);
    for r in 0..rows {
        for c in 0..cols {
            let stays = (0..n).all(|k| {
                let y = r as f64 + f64::from(truth[[k, r, c, 0]]);
                let x = c as f64 + f64::from(truth[[k, r, c, 1]]);
                y >= 0.0 && y <= (rows - 1) as f64 && x >= 0.0 && x <= (cols - 1) as f64
            });
            if !stays {
                continue;
            }
            for k in 1..n {
                let (ty, tx) = (
                    f64::from(truth[[k, r, c, 0]]),
                    f64::from(truth[[k, r, c, 1]]),
                );
                let (ey, ex) = (
                    f64::from(estimate[[k, r, c, 0]]),
                    f64::from(estimate[[k, r, c, 1]]),
                );
                scored += 1;
                zero += ty.hypot(tx);
                if ey.is_finite() && ex.is_finite() {
                    sum += (ey - ty).hypot(ex - tx);
                    count += 1;
                } else {
                    missing += 1;
                }
            }
        }
    }
    let mean = |s: f64, c: usize| if c == 0 { f64::NAN } else { s / c as f64 };
    (
        mean(sum, count),
        mean(zero, scored),
        mean(missing as f64, scored),
    )
}

fn simulate_case(
    cfg: &MotionConfig,
    case: MotionCase,
    scene: &Array2<f64>,
    window: Window,
    seed: u64,
) -> Result<Simulation> {
    let mut sensor = SensorConfig {
        seed,
        ..cfg.sensor.clone()
    };
    if case == MotionCase::Highlight {
        sensor.full_well_e = Some(HIGHLIGHT_FULL_WELL_E);
    }
    let spec = case.motion(cfg.sensor_px, sensor.captures);
    let motion = sample_motion(&spec, sensor.captures, sensor.substeps)?;
    let scene = case_scene(case, scene, window);
    simulate_motion(&scene, window, None, &motion, &sensor, &NoProgress)
}

/// Per (case, scene, seed): the scores and, for seed 1, the images.
type Run = (SeedResult, Option<(Array2<f32>, Vec<Array2<f32>>)>);

fn run_one(
    cfg: &MotionConfig,
    case: MotionCase,
    scene: &Array2<f64>,
    window: Window,
    seed: u64,
) -> Result<Run> {
    let sim = simulate_case(cfg, case, scene, window, seed)?;
    let field = sim.motion_field.as_ref().map(|f| f.view());
    let results: Vec<RowResult> = MOTION_ROWS
        .iter()
        .map(|row| run_row(&sim.stack, sim.truth.view(), field, row, &NoProgress))
        .collect::<Result<_>>()?;
    let truth_d = pipeline::truth_displacement(&sim.stack, field)?;
    let auto_d = results[AUTO_BLUE]
        .output
        .displacement
        .as_ref()
        .ok_or_else(|| Error::param("motion", "auto + blue returned no displacement"))?;
    let (auto_epe_px, zero_epe_px, auto_missing_fraction) =
        endpoint_errors(auto_d.view(), truth_d.view());
    let highlight_levels = (case == MotionCase::Highlight).then(|| {
        let (r0, c0) = highlight_rect(cfg.sensor_px);
        results
            .iter()
            .map(|r| {
                let patch = r.levels.slice(ndarray::s![
                    r0..r0 + HIGHLIGHT_SIDE_PX,
                    c0..c0 + HIGHLIGHT_SIDE_PX
                ]);
                patch.iter().map(|&v| f64::from(v)).sum::<f64>() / patch.len() as f64
            })
            .collect()
    });
    let metrics = results
        .iter()
        .map(|r| [r.metrics.rmse, r.metrics.psnr_db, r.metrics.ssim])
        .collect();
    let images = (seed == 1).then(|| {
        (
            sim.truth.clone(),
            results.into_iter().map(|r| r.levels).collect(),
        )
    });
    Ok((
        SeedResult {
            metrics,
            auto_epe_px,
            zero_epe_px,
            auto_missing_fraction,
            highlight_levels,
        },
        images,
    ))
}

/// Runs every case x scene x seed in parallel (each run deterministic, so
/// the result does not depend on the thread count). `progress` counts runs.
pub fn run_motion(cfg: &MotionConfig, progress: &dyn Progress) -> Result<MotionReport> {
    cfg.validate()?;
    let scenes: Vec<Array2<f64>> = cfg
        .scenes
        .iter()
        .map(|s| match s.source {
            SceneSource::Chart(c) => Ok(c.render()),
            SceneSource::DataFile(f) => load_image(&cfg.data_dir.join(f)),
        })
        .collect::<Result<_>>()?;
    let windows: Vec<Window> = cfg
        .scenes
        .iter()
        .zip(&scenes)
        .map(|(s, img)| cfg.window(s, img.dim()))
        .collect::<Result<_>>()?;
    let jobs: Vec<(usize, usize, u64)> = (0..cfg.cases.len())
        .flat_map(|c| {
            (0..cfg.scenes.len()).flat_map(move |s| (1..=cfg.seeds).map(move |k| (c, s, k)))
        })
        .collect();
    progress.start("reproduce motion", jobs.len() as u64);
    let runs: Vec<Result<Run>> = jobs
        .par_iter()
        .map(|&(c, s, seed)| {
            let case = cfg.cases[c];
            let r = run_one(cfg, case, &scenes[s], windows[s], seed).map_err(|e| {
                Error::param(
                    "reproduce motion",
                    format!("{} on {} seed {seed}: {e}", case.name(), cfg.scenes[s].name),
                )
            });
            progress.inc(1);
            r
        })
        .collect();
    progress.finish();
    let mut runs = runs.into_iter();
    let mut cells = Vec::new();
    for &case in &cfg.cases {
        for &scene in &cfg.scenes {
            let mut per_seed = Vec::new();
            let mut images = None;
            for _ in 0..cfg.seeds {
                let (r, im) = runs.next().expect("one run per job")?;
                per_seed.push(r);
                images = images.or(im);
            }
            let (truth, levels) = images.expect("seed 1 keeps its images");
            cells.push(CellResult {
                case,
                scene,
                per_seed,
                truth,
                levels,
            });
        }
    }
    Ok(MotionReport {
        config: cfg.clone(),
        cells,
    })
}

/// A JSON node with its keys in insertion order.
enum Node {
    Map(Vec<(String, Node)>),
    Leaf(Value),
}

impl Serialize for Node {
    fn serialize<S: serde::Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
        use serde::ser::SerializeMap;
        match self {
            Node::Leaf(v) => v.serialize(s),
            Node::Map(entries) => {
                let mut map = s.serialize_map(Some(entries.len()))?;
                for (k, v) in entries {
                    map.serialize_entry(k, v)?;
                }
                map.end()
            }
        }
    }
}

fn num(v: f64) -> Node {
    Node::Leaf(serde_json::Number::from_f64(v).map_or(Value::Null, Value::Number))
}

fn stat_node(s: Stat) -> Node {
    Node::Map(vec![
        ("mean".into(), num(s.mean)),
        ("std".into(), num(s.std)),
    ])
}

fn pm(s: &Stat, digits: usize) -> String {
    format!("{:.*} ± {:.*}", digits, s.mean, digits, s.std)
}

impl MotionReport {
    /// How many targets pass, of how many.
    pub fn target_counts(&self) -> (usize, usize) {
        let all: Vec<bool> = self
            .cells
            .iter()
            .flat_map(|c| c.targets(&self.config.sensor))
            .map(|(_, t)| t.pass)
            .collect();
        (all.iter().filter(|&&p| p).count(), all.len())
    }

    fn cells_of(&self, case: MotionCase) -> impl Iterator<Item = &CellResult> {
        self.cells.iter().filter(move |c| c.case == case)
    }

    fn panel_name(cell: &CellResult, what: &str) -> String {
        format!(
            "{}_{}_{}.png",
            cell.case.name(),
            cell.scene.name,
            slug(what)
        )
    }

    /// `table.json` (schema in the module docs).
    pub fn to_json(&self) -> Result<String> {
        let sensor = &self.config.sensor;
        let cases = self
            .config
            .cases
            .iter()
            .map(|&case| {
                let scenes = self
                    .cells_of(case)
                    .map(|cell| {
                        let metrics = |f: &dyn Fn(usize) -> Stat| {
                            Node::Map(
                                METRICS
                                    .iter()
                                    .enumerate()
                                    .map(|(m, name)| (name.to_string(), stat_node(f(m))))
                                    .collect(),
                            )
                        };
                        let mut v: Vec<(String, Node)> = MOTION_ROWS
                            .iter()
                            .enumerate()
                            .map(|(r, row)| (row.name.to_string(), metrics(&|m| cell.stat(r, m))))
                            .collect();
                        v.push((
                            "best single capture".into(),
                            metrics(&|m| cell.best_single(m)),
                        ));
                        v.push((
                            "motion".into(),
                            Node::Map(vec![
                                (
                                    "auto_epe_px".into(),
                                    stat_node(cell.stat_of(|s| s.auto_epe_px)),
                                ),
                                (
                                    "zero_epe_px".into(),
                                    stat_node(cell.stat_of(|s| s.zero_epe_px)),
                                ),
                                (
                                    "auto_missing_fraction".into(),
                                    stat_node(cell.stat_of(|s| s.auto_missing_fraction)),
                                ),
                            ]),
                        ));
                        if cell.highlight(0).is_some() {
                            let mut h = vec![
                                ("truth_level".to_string(), num(HIGHLIGHT_LEVEL)),
                                ("well_level".to_string(), num(well_level(sensor))),
                            ];
                            for (r, row) in MOTION_ROWS.iter().enumerate() {
                                let s = cell.highlight(r).expect("highlight case");
                                h.push((row.name.to_string(), stat_node(s)));
                            }
                            v.push(("highlight".into(), Node::Map(h)));
                        }
                        let targets = cell
                            .targets(sensor)
                            .into_iter()
                            .map(|(name, t)| {
                                (
                                    name.to_string(),
                                    Node::Map(vec![
                                        ("pass".into(), Node::Leaf(Value::Bool(t.pass))),
                                        ("detail".into(), Node::Leaf(Value::String(t.detail))),
                                    ]),
                                )
                            })
                            .collect();
                        v.push(("targets".into(), Node::Map(targets)));
                        (cell.scene.name.to_string(), Node::Map(v))
                    })
                    .collect();
                (case.name().to_string(), Node::Map(scenes))
            })
            .collect();
        serde_json::to_string_pretty(&Node::Map(cases))
            .map_err(|e| Error::format("table.json", format!("serializing: {e}")))
    }

    /// `table.md`: per case, PSNR / RMSE of every row and scene, the motion
    /// errors, the targets; the highlight levels; the list of panels.
    pub fn to_markdown(&self) -> String {
        let cfg = &self.config;
        let n = cfg.sensor.captures;
        let mut s = String::from("# Motion cases, reproduced\n\n");
        s.push_str(&format!(
            "Setup: {px}x{px} sensor, no border (the scene fills the window), {n} captures of \
             {tau} ms, read noise {rn} e-, {ph} photons per level per capture, QE {qe}, seeds \
             1..={k}. Mean ± std over the seeds; RMSE in scene levels, PSNR in dB (peak 255), \
             both against the truth (the scene at the first capture). EPE: endpoint error of \
             the displacement field auto + blue followed, against the truth displacement, over \
             captures 2..N and the pixels whose point stays on the sensor; the zero field's EPE \
             for scale. Targets: auto + blue PSNR within {gap} dB of oracle + blue; static: \
             auto + blue RMSE at most {ratio} x none + blue.\n\n",
            px = cfg.sensor_px,
            tau = cfg.sensor.tau_s * 1e3,
            rn = cfg.sensor.read_noise_e,
            ph = cfg.sensor.photons_per_level,
            qe = cfg.sensor.qe,
            k = cfg.seeds,
            gap = TARGET_PSNR_GAP_DB,
            ratio = TARGET_STATIC_RMSE_RATIO,
        ));
        let (mut passed, mut total) = (0, 0);
        for &case in &cfg.cases {
            let cells: Vec<&CellResult> = self.cells_of(case).collect();
            s.push_str(&format!(
                "## {}: {}\n\n| row |",
                case.name(),
                case.describe(cfg.sensor_px, n)
            ));
            for c in &cells {
                s.push_str(&format!(" {n} PSNR | {n} RMSE |", n = c.scene.name));
            }
            s.push_str("\n|---|");
            for _ in &cells {
                s.push_str("---:|---:|");
            }
            s.push('\n');
            let mut line = |name: &str,
                            psnr: &dyn Fn(&CellResult) -> Stat,
                            rmse: &dyn Fn(&CellResult) -> Stat| {
                s.push_str(&format!("| {name} |"));
                for c in &cells {
                    s.push_str(&format!(" {} | {} |", pm(&psnr(c), 2), pm(&rmse(c), 3)));
                }
                s.push('\n');
            };
            for (r, row) in MOTION_ROWS.iter().enumerate() {
                line(row.name, &|c| c.stat(r, 1), &|c| c.stat(r, 0));
            }
            line("best single capture", &|c| c.best_single(1), &|c| {
                c.best_single(0)
            });
            s.push_str("\n| motion |");
            for c in &cells {
                s.push_str(&format!(" {} |", c.scene.name));
            }
            s.push_str("\n|---|");
            for _ in &cells {
                s.push_str("---:|");
            }
            s.push_str("\n| auto EPE, px |");
            for c in &cells {
                s.push_str(&format!(" {} |", pm(&c.stat_of(|x| x.auto_epe_px), 3)));
            }
            s.push_str("\n| zero field EPE, px |");
            for c in &cells {
                s.push_str(&format!(" {} |", pm(&c.stat_of(|x| x.zero_epe_px), 3)));
            }
            s.push_str("\n| auto field not finite |");
            for c in &cells {
                s.push_str(&format!(
                    " {:.1}% |",
                    100.0 * c.stat_of(|x| x.auto_missing_fraction).mean
                ));
            }
            s.push_str("\n\n");
            if case == MotionCase::Highlight {
                let well = well_level(&cfg.sensor);
                s.push_str(&format!(
                    "Highlight: mean level over its {side}x{side} pixels in the truth; truth \
                     {HIGHLIGHT_LEVEL} levels, one pixel's well {well:.0} levels (a static pixel \
                     would clip there; each pixel the moving highlight crosses stays below it).\n\n\
                     | row |",
                    side = HIGHLIGHT_SIDE_PX
                ));
                for c in &cells {
                    s.push_str(&format!(" {} |", c.scene.name));
                }
                s.push_str("\n|---|");
                for _ in &cells {
                    s.push_str("---:|");
                }
                s.push('\n');
                for (r, row) in MOTION_ROWS.iter().enumerate() {
                    s.push_str(&format!("| {} |", row.name));
                    for c in &cells {
                        let h = c.highlight(r).expect("highlight case");
                        s.push_str(&format!(" {} |", pm(&h, 0)));
                    }
                    s.push('\n');
                }
                s.push('\n');
            }
            for c in &cells {
                for (name, t) in c.targets(&cfg.sensor) {
                    total += 1;
                    passed += usize::from(t.pass);
                    s.push_str(&format!(
                        "- **{}** {} on {}: {}\n",
                        if t.pass { "PASS" } else { "FAIL" },
                        name,
                        c.scene.name,
                        t.detail
                    ));
                }
            }
            s.push('\n');
        }
        s.push_str(&format!("**Targets: {passed} of {total} pass.**\n\n"));
        s.push_str(
            "## Panels (seed 1)\n\nScene levels, round(clamp(level, 0, 255)), the same mapping \
             for every image (the highlight saturates the display).\n\n",
        );
        for c in &self.cells {
            s.push_str(&format!(
                "- {} on {}: `{}`",
                c.case.name(),
                c.scene.name,
                Self::panel_name(c, "truth")
            ));
            for row in MOTION_ROWS {
                s.push_str(&format!(", `{}`", Self::panel_name(c, row.name)));
            }
            s.push('\n');
        }
        s
    }

    /// Every output file: `table.md`, `table.json` and the panels.
    pub fn outputs(&self) -> Result<OutputSet> {
        let mut out = OutputSet::new();
        out.add("table.md", self.to_markdown().into_bytes())?;
        out.add("table.json", self.to_json()?.into_bytes())?;
        for c in &self.cells {
            out.add_png_gray(
                Self::panel_name(c, "truth"),
                &levels_to_gray(c.truth.view()),
            )?;
            for (row, levels) in MOTION_ROWS.iter().zip(&c.levels) {
                out.add_png_gray(
                    Self::panel_name(c, row.name),
                    &levels_to_gray(levels.view()),
                )?;
            }
        }
        Ok(out)
    }

    /// Writes [`MotionReport::outputs`] into `dir` (created if missing), all
    /// or nothing.
    pub fn write(&self, dir: &Path) -> Result<()> {
        self.outputs()?.write_to(dir)
    }
}

#[cfg(test)]
mod tests;
