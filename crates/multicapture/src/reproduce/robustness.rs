//! `reproduce robustness`: is the default (`auto + blue`) safe where the
//! paper's model of motion does not hold? Real video used as a scene that
//! changes (people walking, a face turning, a cube on a turntable, camera
//! shake over a flat wall) at the paper's light and at 5 photons per level,
//! and synthetic motions at 5 photons per level (`DESIGN.md` section 6).
//!
//! # Cases
//!
//! - **video**: each sequence of [`VIDEO_SEQUENCES`] under `DATA/video/`
//!   (frame PNGs `frame_NNN.png`), through [`crate::simulate::simulate_frames`]:
//!   frame `k` is the scene during capture `k + 1`, as many captures as the
//!   sequence has frames (4 to 32), the truth is the first frame. At each of
//!   [`RobustnessConfig::video_photons`] (default 30 and 5 photons per level
//!   per capture). The two sequences with ground-truth flow also give an
//!   endpoint error over the interval their flow covers.
//! - **synthetic**: each [`SyntheticCase`] on each scene of
//!   [`SYNTHETIC_SCENES`] ([`SYNTHETIC_SENSOR_PX`] square, no border) at
//!   [`RobustnessConfig::synthetic_photons`] (default 5), 16 captures.
//!
//! The rest of the sensor is the paper's ([`SensorConfig::default`]: read
//! noise 60 e-, QE 0.25, 8-bit ADC with automatic gain), seeds `1..=K`.
//!
//! # Rows
//!
//! [`ROBUSTNESS_ROWS`]: `auto + blue` (the default), `oracle + blue` (where a
//! truth motion exists: synthetic cases), `liu`, `first`, `last`, `none +
//! blue`; and, when its results are given ([`PeerResults`]), the peer: a
//! dense-optical-flow warp-and-sum merge (`bench/flow_merge.py`, OpenCV's
//! Farneback flow on accumulated differentials, interpolated in time,
//! warped, summed), run on the stacks this report writes with `--stacks`.
//!
//! # Metrics (per row, mean and sample std over seeds)
//!
//! - PSNR (peak 255) and RMSE in scene levels against the truth;
//! - `z-std`: the standard deviation over pixels of `z = (image - truth) /
//!   sigma`, with `sigma` the row's reported standard deviation (rows that
//!   report a variance); 1 when the variance is honest;
//! - `changing MSE`: the MSE over the pixels whose scene changes during the
//!   exposure: where the noise-free charge of some capture differs from
//!   that of capture 1 by more than [`CHANGE_LEVELS`] levels (from a
//!   noise-free run of the same simulation);
//! - `EPE`: the endpoint error of the field `auto + blue` followed, px
//!   (synthetic: against the truth displacement over captures 2..N,
//!   [`super::motion::endpoint_errors`]; video with flow: over the flow's
//!   interval, [`interval_endpoint_error`]); the zero field's for scale;
//! - the time of `auto + blue`'s motion stage over its estimator's.
//!
//! # Targets (PASS / FAIL per cell, on the means over seeds)
//!
//! - every cell: `auto + blue` PSNR at least the best of `liu`, `first`,
//!   `last` and `none + blue` less [`TARGET_PER_PIXEL_MARGIN_DB`];
//! - every cell with changing pixels: `auto + blue` changing MSE at most the
//!   smallest of those rows' (within the same margin, as a ratio);
//! - every cell: `auto + blue` z-std within [`TARGET_Z_STD`];
//! - synthetic: `auto + blue` PSNR at least `oracle + blue` less
//!   [`TARGET_ORACLE_GAP_DB`], its seed spread (std of PSNR) at most
//!   [`TARGET_SEED_SPREAD_DB`], and, with peer results, at least the peer's.
//!
//! Every (cell, seed) run is deterministic and the runs are independent, so
//! the result does not depend on the thread count (the timings do).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use ndarray::{Array2, Array3, ArrayView2, ArrayView4};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::motion::endpoint_errors;
use super::{SceneSource, Stat, TableRow};
use crate::error::{Error, Result};
use crate::io::stack_file::write_stack_with_motion;
use crate::metrics;
use crate::pipeline::{self, EstimatorKind, MotionMethod, ReconstructOptions};
use crate::progress::{NoProgress, Progress};
use crate::report::OutputSet;
use crate::simulate::{
    Chart, MotionSpec, SensorConfig, Simulation, Window, load_image, sample_motion,
    simulate_frames, simulate_motion,
};
use crate::stack::CaptureStack;

/// A pixel "changes" when its noise-free charge in some capture differs from
/// capture 1's by more than this many scene levels: a visible change, above
/// the level noise of the real sequences' codecs (1 to 2 levels).
pub const CHANGE_LEVELS: f64 = 8.0;

/// `auto + blue` may fall this far below the best per-pixel row, dB.
pub const TARGET_PER_PIXEL_MARGIN_DB: f64 = 0.1;

/// `auto + blue` may fall this far below `oracle + blue`, dB (synthetic).
pub const TARGET_ORACLE_GAP_DB: f64 = 1.0;

/// Largest seed spread (std of PSNR over seeds) of `auto + blue`, dB
/// (synthetic).
pub const TARGET_SEED_SPREAD_DB: f64 = 0.3;

/// The honest range of `z-std`.
pub const TARGET_Z_STD: (f64, f64) = (0.9, 1.2);

/// Side of the synthetic cases' square sensor, pixels.
pub const SYNTHETIC_SENSOR_PX: usize = 192;

/// Side of the low-texture object, pixels.
pub const OBJECT_SIDE_PX: usize = 80;

/// Ground-truth flow of a video sequence.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct GroundTruthFlow {
    /// `flow_gt.npy` in the sequence's folder: f32 `(rows, cols, 2)`, `(u,
    /// v)` = (right, down): the point at `(x, y)` of frame `from_frame` is at
    /// `(x + u, y + v)` in the next frame (NaN: unknown).
    pub file: &'static str,
    /// 0-based frame the flow starts from.
    pub from_frame: usize,
    /// Masks of pixels to leave out (0/255 PNGs, nonzero = left out:
    /// occluded or invalid).
    pub masks: &'static [&'static str],
}

/// A real sequence used as a scene that changes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct VideoSequence {
    /// Folder name under `DATA/video/`, and the key in `table.json`.
    pub name: &'static str,
    /// What moves, for `table.md`.
    pub what: &'static str,
    /// Rows at the top that are not image data (left out of the window).
    pub skip_top_rows: usize,
    /// Ground-truth flow, where the sequence has one.
    pub flow: Option<GroundTruthFlow>,
}

/// The sequences of `DATA/video/` (see its `SOURCES.md`).
pub const VIDEO_SEQUENCES: &[VideoSequence] = &[
    VideoSequence {
        name: "middlebury_rubberwhale",
        what: "objects moving independently, up to 4.6 px per frame",
        skip_top_rows: 0,
        flow: Some(GroundTruthFlow {
            file: "flow_gt.npy",
            from_frame: 3,
            masks: &[],
        }),
    },
    VideoSequence {
        name: "sintel_alley1_final",
        what: "a head and hair, non-rigid, slight camera motion (synthetic film)",
        skip_top_rows: 0,
        flow: Some(GroundTruthFlow {
            file: "flow_gt.npy",
            from_frame: 1,
            masks: &["occlusions_frame_001.png", "invalid_frame_001.png"],
        }),
    },
    VideoSequence {
        name: "barron_rubic",
        what: "a cube rotating on a turntable, static background",
        skip_top_rows: 1,
        flow: None,
    },
    VideoSequence {
        name: "davis_tennis",
        what: "a player running, fast limbs, the camera panning",
        skip_top_rows: 0,
        flow: None,
    },
    VideoSequence {
        name: "handheld_shaky_picture",
        what: "hand-held shake over a flat wall",
        skip_top_rows: 0,
        flow: None,
    },
    VideoSequence {
        name: "claire_qcif",
        what: "a talking head, flat background",
        skip_top_rows: 0,
        flow: None,
    },
];

/// A synthetic motion of the robustness report.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SyntheticCase {
    /// No motion.
    Static,
    /// `linear:4,4`, whole-pixel steps (`createPositionsLin` rounding).
    WholePixel,
    /// Linear 2.5 px down, 1.5 px left, unrounded.
    Fractional,
    /// Camera shake, `shake:0.35,7`.
    Shake,
    /// Rotation by 4 degrees about the window centre.
    Rotation,
    /// A smooth, low-texture [`OBJECT_SIDE_PX`] square patch of the scene
    /// moving 8 px down and 12 px right over the static scene (scenes with
    /// [`SyntheticScene::low_texture_patch`] only).
    LowTextureObject,
}

/// Every synthetic case, in table order.
pub const SYNTHETIC_CASES: &[SyntheticCase] = &[
    SyntheticCase::Static,
    SyntheticCase::WholePixel,
    SyntheticCase::Fractional,
    SyntheticCase::Shake,
    SyntheticCase::Rotation,
    SyntheticCase::LowTextureObject,
];

impl SyntheticCase {
    /// The case's key in `table.json`.
    pub fn name(self) -> &'static str {
        match self {
            SyntheticCase::Static => "static",
            SyntheticCase::WholePixel => "whole-pixel",
            SyntheticCase::Fractional => "fractional",
            SyntheticCase::Shake => "shake",
            SyntheticCase::Rotation => "rotation",
            SyntheticCase::LowTextureObject => "low-texture object",
        }
    }

    /// The motion on `scene` with `captures` captures (`None`: the case does
    /// not apply to the scene).
    pub fn motion(self, scene: &SyntheticScene, captures: usize) -> Option<MotionSpec> {
        let n = captures as f64;
        Some(match self {
            SyntheticCase::Static => MotionSpec::None,
            SyntheticCase::WholePixel => MotionSpec::Linear {
                drow: 4.0,
                dcol: 4.0,
            },
            SyntheticCase::Fractional => MotionSpec::Path(
                (0..captures)
                    .map(|k| [2.5 * k as f64 / n, -1.5 * k as f64 / n])
                    .collect(),
            ),
            SyntheticCase::Shake => MotionSpec::Shake {
                sigma: 0.35,
                seed: 7,
            },
            SyntheticCase::Rotation => MotionSpec::Rotation { degrees: 4.0 },
            SyntheticCase::LowTextureObject => {
                let (row, col) = scene.low_texture_patch?;
                MotionSpec::Object {
                    rect: Window {
                        row,
                        col,
                        rows: OBJECT_SIDE_PX,
                        cols: OBJECT_SIDE_PX,
                    },
                    drow: 8.0,
                    dcol: 12.0,
                }
            }
        })
    }
}

/// A scene of the synthetic cases.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SyntheticScene {
    /// The scene's key in `table.json`.
    pub name: &'static str,
    /// The scene.
    pub source: SceneSource,
    /// 1-based top-left row and column of the sensor window in the scene.
    pub origin: (usize, usize),
    /// 1-based top-left corner, in sensor coordinates, of a smooth
    /// [`OBJECT_SIDE_PX`] square patch (skin) for the low-texture object.
    pub low_texture_patch: Option<(usize, usize)>,
}

/// The synthetic scenes.
pub const SYNTHETIC_SCENES: &[SyntheticScene] = &[
    SyntheticScene {
        name: "dead-leaves",
        source: SceneSource::Chart(Chart::DeadLeaves),
        origin: (33, 33),
        low_texture_patch: None,
    },
    SyntheticScene {
        name: "cameraman",
        source: SceneSource::DataFile("cameraman.png"),
        origin: (33, 33),
        low_texture_patch: None,
    },
    SyntheticScene {
        name: "lena",
        source: SceneSource::DataFile("lena.png"),
        origin: (301, 175),
        // the bare shoulder: scene rows 400..480, columns 250..330
        low_texture_patch: Some((101, 77)),
    },
];

/// The rows, in table order.
pub const ROBUSTNESS_ROWS: &[TableRow] = &[
    TableRow {
        name: "auto + blue",
        estimator: EstimatorKind::Blue,
        motion: MotionMethod::Auto,
    },
    TableRow {
        name: "oracle + blue",
        estimator: EstimatorKind::Blue,
        motion: MotionMethod::Oracle,
    },
    TableRow {
        name: "liu",
        estimator: EstimatorKind::Liu,
        motion: MotionMethod::None,
    },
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
        name: "none + blue",
        estimator: EstimatorKind::Blue,
        motion: MotionMethod::None,
    },
];

/// Index of `auto + blue` in [`ROBUSTNESS_ROWS`].
const AUTO: usize = 0;
/// Index of `oracle + blue`.
const ORACLE: usize = 1;
/// Indices of the per-pixel rows (`liu`, `first`, `last`, `none + blue`).
const PER_PIXEL: [usize; 4] = [2, 3, 4, 5];

/// The peer's name in the tables.
pub const PEER_ROW: &str = "flow merge (peer)";

/// The peer's scores per stack name (`bench/flow_merge.py`'s output).
pub type PeerResults = BTreeMap<String, PeerScore>;

/// The peer's scores on one stack.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PeerScore {
    /// PSNR, dB, peak 255, scene levels.
    pub psnr_db: f64,
    /// RMSE, scene levels.
    pub rmse: f64,
    /// MSE over the changing pixels (`NAME.changing.npy`), if any.
    #[serde(default)]
    pub changing_mse: Option<f64>,
}

/// What [`run_robustness`] runs.
#[derive(Debug, Clone, PartialEq)]
pub struct RobustnessConfig {
    /// The data folder: `video/` and the scenes' image files.
    pub data_dir: PathBuf,
    /// Seeds `1..=seeds`, at least 1.
    pub seeds: u64,
    /// The sensor; its seed, captures and photons per level are set per run.
    pub sensor: SensorConfig,
    /// Light levels of the video cases, photons per level per capture.
    pub video_photons: Vec<f64>,
    /// Light level of the synthetic cases.
    pub synthetic_photons: f64,
    /// Captures of the synthetic cases.
    pub synthetic_captures: usize,
    /// The video sequences.
    pub videos: Vec<VideoSequence>,
    /// The synthetic cases.
    pub cases: Vec<SyntheticCase>,
    /// The synthetic scenes.
    pub scenes: Vec<SyntheticScene>,
    /// The peer's results, if any.
    pub peer: Option<PeerResults>,
    /// Where to write every stack (`NAME.npy` with its sidecar, truth and
    /// `NAME.changing.npy`), for the peer; `None`: not written.
    pub stacks_dir: Option<PathBuf>,
}

impl RobustnessConfig {
    /// Every case at the default light levels with the paper's sensor.
    pub fn standard(data_dir: impl Into<PathBuf>, seeds: u64) -> Self {
        RobustnessConfig {
            data_dir: data_dir.into(),
            seeds,
            sensor: SensorConfig::default(),
            video_photons: vec![30.0, 5.0],
            synthetic_photons: 5.0,
            synthetic_captures: 16,
            videos: VIDEO_SEQUENCES.to_vec(),
            cases: SYNTHETIC_CASES.to_vec(),
            scenes: SYNTHETIC_SCENES.to_vec(),
            peer: None,
            stacks_dir: None,
        }
    }

    /// Checks the numbers and that every input exists.
    pub fn validate(&self) -> Result<()> {
        if self.seeds == 0 {
            return Err(Error::param("seeds", "0; valid: 1 or more"));
        }
        let bad_light = |p: &f64| !(p.is_finite() && *p > 0.0);
        if self.video_photons.iter().any(bad_light) || bad_light(&self.synthetic_photons) {
            return Err(Error::param(
                "photons",
                "a light level that is not a positive number; valid: photons per level > 0",
            ));
        }
        if self.videos.is_empty() && (self.cases.is_empty() || self.scenes.is_empty()) {
            return Err(Error::param(
                "cases",
                "no video and no synthetic case; valid: at least one",
            ));
        }
        self.sensor.validate()?;
        for v in &self.videos {
            let dir = self.video_dir(v);
            if !dir.is_dir() {
                return Err(Error::param(
                    "data",
                    format!(
                        "{} not found: the '{}' sequence needs its frames there",
                        dir.display(),
                        v.name
                    ),
                ));
            }
        }
        if !self.cases.is_empty() {
            for s in &self.scenes {
                s.source
                    .check_present(&self.data_dir, &format!("the '{}' scene", s.name))?;
            }
        }
        Ok(())
    }

    fn video_dir(&self, v: &VideoSequence) -> PathBuf {
        self.data_dir.join("video").join(v.name)
    }
}

/// What one cell is: a video at a light level or a synthetic case on a scene.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum CellKind {
    /// A video sequence.
    Video(VideoSequence),
    /// A synthetic case on a scene.
    Synthetic(SyntheticCase, SyntheticScene),
}

/// One row's scores on one stack.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RowScore {
    /// PSNR, dB.
    pub psnr_db: f64,
    /// RMSE, scene levels.
    pub rmse: f64,
    /// Standard deviation of `z` (rows that report a variance).
    pub z_std: Option<f64>,
    /// MSE over the changing pixels (`None` where none change).
    pub changing_mse: Option<f64>,
}

/// One (cell, seed) run.
#[derive(Debug, Clone, PartialEq)]
pub struct SeedRun {
    /// Per row of [`ROBUSTNESS_ROWS`]; `None` where the row does not apply.
    pub rows: Vec<Option<RowScore>>,
    /// The peer's scores, if given for this stack.
    pub peer: Option<PeerScore>,
    /// `auto + blue`'s endpoint error and the zero field's, px (where a
    /// truth exists).
    pub epe_px: Option<(f64, f64)>,
    /// Fraction of the pixels that change.
    pub changing_fraction: f64,
    /// Seconds in `auto + blue`'s motion stage and in its estimator.
    pub auto_seconds: (f64, f64),
}

/// One cell: a case at one light level, over seeds.
#[derive(Debug, Clone, PartialEq)]
pub struct RobustnessCell {
    /// What runs.
    pub kind: CellKind,
    /// Photons per level per capture.
    pub photons: f64,
    /// Captures of its stacks.
    pub captures: usize,
    /// Sensor size.
    pub size: (usize, usize),
    /// Per seed.
    pub per_seed: Vec<SeedRun>,
}

/// One target's outcome.
#[derive(Debug, Clone, PartialEq)]
pub struct Target {
    /// Met.
    pub pass: bool,
    /// The numbers behind it.
    pub detail: String,
}

impl RobustnessCell {
    /// The cell's key: `video/NAME@P` or `CASE/SCENE@P` (P photons).
    pub fn key(&self) -> String {
        match self.kind {
            CellKind::Video(v) => format!("video/{}@{}", v.name, self.photons),
            CellKind::Synthetic(c, s) => format!("{}/{}@{}", c.name(), s.name, self.photons),
        }
    }

    /// The file stem of seed `seed`'s stack.
    pub fn stack_name(&self, seed: u64) -> String {
        stack_name(&self.kind, self.photons, seed)
    }

    fn stat(&self, f: impl Fn(&SeedRun) -> Option<f64>) -> Option<Stat> {
        let v: Option<Vec<f64>> = self.per_seed.iter().map(f).collect();
        v.map(|v| Stat::of(&v))
    }

    /// Row `r`'s PSNR over seeds.
    pub fn psnr(&self, r: usize) -> Option<Stat> {
        self.stat(|s| s.rows[r].map(|x| x.psnr_db))
    }

    /// Row `r`'s RMSE over seeds.
    pub fn rmse(&self, r: usize) -> Option<Stat> {
        self.stat(|s| s.rows[r].map(|x| x.rmse))
    }

    /// Row `r`'s z-std over seeds.
    pub fn z_std(&self, r: usize) -> Option<Stat> {
        self.stat(|s| s.rows[r].and_then(|x| x.z_std))
    }

    /// Row `r`'s changing MSE over seeds.
    pub fn changing_mse(&self, r: usize) -> Option<Stat> {
        self.stat(|s| s.rows[r].and_then(|x| x.changing_mse))
    }

    /// The peer's PSNR over seeds, where every seed has one.
    pub fn peer_psnr(&self) -> Option<Stat> {
        self.stat(|s| s.peer.map(|p| p.psnr_db))
    }

    /// The peer's RMSE over seeds.
    pub fn peer_rmse(&self) -> Option<Stat> {
        self.stat(|s| s.peer.map(|p| p.rmse))
    }

    /// The endpoint errors over seeds (auto, zero field).
    pub fn epe(&self) -> Option<(Stat, Stat)> {
        Some((
            self.stat(|s| s.epe_px.map(|e| e.0))?,
            self.stat(|s| s.epe_px.map(|e| e.1))?,
        ))
    }

    /// The targets (see the module docs).
    pub fn targets(&self) -> Vec<(&'static str, Target)> {
        let mut out = Vec::new();
        let auto = self.psnr(AUTO).expect("auto + blue runs on every cell");
        let best = PER_PIXEL
            .iter()
            .filter_map(|&r| self.psnr(r).map(|s| (r, s)))
            .max_by(|a, b| a.1.mean.total_cmp(&b.1.mean))
            .expect("per-pixel rows run on every cell");
        out.push((
            "auto + blue at or above the best per-pixel row",
            Target {
                pass: auto.mean >= best.1.mean - TARGET_PER_PIXEL_MARGIN_DB,
                detail: format!(
                    "{:.2} dB against {} {:.2} dB (margin {TARGET_PER_PIXEL_MARGIN_DB} dB)",
                    auto.mean, ROBUSTNESS_ROWS[best.0].name, best.1.mean
                ),
            },
        ));
        if let Some(a) = self.changing_mse(AUTO) {
            let best = PER_PIXEL
                .iter()
                .filter_map(|&r| self.changing_mse(r).map(|s| (r, s)))
                .min_by(|a, b| a.1.mean.total_cmp(&b.1.mean))
                .expect("per-pixel rows run on every cell");
            let ratio = 10f64.powf(TARGET_PER_PIXEL_MARGIN_DB / 10.0);
            out.push((
                "changing pixels no worse than the best per-pixel row",
                Target {
                    pass: a.mean <= best.1.mean * ratio,
                    detail: format!(
                        "MSE {:.2} against {} {:.2} over {:.1}% of the pixels",
                        a.mean,
                        ROBUSTNESS_ROWS[best.0].name,
                        best.1.mean,
                        100.0
                            * self
                                .stat(|s| Some(s.changing_fraction))
                                .map_or(0.0, |s| s.mean)
                    ),
                },
            ));
        }
        if let Some(z) = self.z_std(AUTO) {
            out.push((
                "auto + blue z-std in range",
                Target {
                    pass: (TARGET_Z_STD.0..=TARGET_Z_STD.1).contains(&z.mean),
                    detail: format!(
                        "{:.2} (valid {}..{})",
                        z.mean, TARGET_Z_STD.0, TARGET_Z_STD.1
                    ),
                },
            ));
        }
        if let CellKind::Synthetic(..) = self.kind {
            if let Some(o) = self.psnr(ORACLE) {
                out.push((
                    "auto + blue within 1 dB of oracle + blue",
                    Target {
                        pass: auto.mean >= o.mean - TARGET_ORACLE_GAP_DB,
                        detail: format!("{:.2} dB against {:.2} dB", auto.mean, o.mean),
                    },
                ));
            }
            if self.per_seed.len() > 1 {
                out.push((
                    "auto + blue seed spread",
                    Target {
                        pass: auto.std <= TARGET_SEED_SPREAD_DB,
                        detail: format!(
                            "std {:.2} dB over {} seeds (at most {TARGET_SEED_SPREAD_DB})",
                            auto.std,
                            self.per_seed.len()
                        ),
                    },
                ));
            }
            if let Some(p) = self.peer_psnr() {
                out.push((
                    "auto + blue at or above the flow merge",
                    Target {
                        pass: auto.mean >= p.mean,
                        detail: format!("{:.2} dB against {:.2} dB", auto.mean, p.mean),
                    },
                ));
            }
        }
        out
    }
}

fn stack_name(kind: &CellKind, photons: f64, seed: u64) -> String {
    let base = match kind {
        CellKind::Video(v) => format!("video-{}", v.name),
        CellKind::Synthetic(c, s) => format!(
            "{}-{}",
            crate::report::slug(c.name()),
            crate::report::slug(s.name)
        ),
    };
    format!("{base}-{photons}ph-s{seed}")
}

/// The report: every cell.
#[derive(Debug, Clone)]
pub struct RobustnessReport {
    /// What ran.
    pub config: RobustnessConfig,
    /// Video cells first (by light level, then sequence), then synthetic
    /// (by case, then scene).
    pub cells: Vec<RobustnessCell>,
}

/// A video's frames and flow, loaded once.
struct LoadedVideo {
    frames: Vec<Array2<f64>>,
    window: Window,
    flow: Option<(Array3<f32>, Array2<bool>, usize)>,
}

/// The frame files `frame_NNN.png` of a sequence folder, in order (the
/// folder also holds masks and flow files).
fn video_frame_files(dir: &Path) -> Result<Vec<PathBuf>> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .map_err(|e| Error::io(dir, e))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.file_name()
                .and_then(|n| n.to_str())
                .is_some_and(|n| n.starts_with("frame_") && n.ends_with(".png"))
        })
        .collect();
    files.sort_by(|a, b| crate::io::natural_cmp(&a.to_string_lossy(), &b.to_string_lossy()));
    if files.len() < 2 {
        return Err(Error::format(
            dir,
            "fewer than 2 frame_NNN.png files; a sequence needs at least 2 frames",
        ));
    }
    Ok(files)
}

fn load_video(cfg: &RobustnessConfig, v: &VideoSequence) -> Result<LoadedVideo> {
    let dir = cfg.video_dir(v);
    let frames: Vec<Array2<f64>> = video_frame_files(&dir)?
        .iter()
        .map(|f| load_image(f))
        .collect::<Result<_>>()?;
    let (h, w) = frames[0].dim();
    if h <= v.skip_top_rows {
        return Err(Error::format(&dir, "frames too small"));
    }
    let window = Window {
        row: v.skip_top_rows + 1,
        col: 1,
        rows: h - v.skip_top_rows,
        cols: w,
    };
    let flow = match v.flow {
        None => None,
        Some(gt) => {
            let path = dir.join(gt.file);
            let flow: Array3<f32> =
                crate::io::image_file::read_npy_f32_dim(&path, "ground-truth flow")?;
            if flow.dim() != (h, w, 2) {
                return Err(Error::format(
                    &path,
                    format!(
                        "flow of shape {:?}; the frames need ({h}, {w}, 2)",
                        flow.dim()
                    ),
                ));
            }
            let mut excluded = Array2::from_elem((h, w), false);
            for m in gt.masks {
                let mask = load_image(&dir.join(m))?;
                if mask.dim() != (h, w) {
                    return Err(Error::format(
                        dir.join(m),
                        "mask size differs from the frames",
                    ));
                }
                excluded.zip_mut_with(&mask, |e, &v| *e |= v > 0.0);
            }
            let rows = ndarray::s![v.skip_top_rows.., ..];
            Some((
                flow.slice(ndarray::s![v.skip_top_rows.., .., ..])
                    .to_owned(),
                excluded.slice(rows).to_owned(),
                gt.from_frame,
            ))
        }
    };
    Ok(LoadedVideo {
        frames,
        window,
        flow,
    })
}

/// The endpoint error of `displacement` (`(N, rows, cols, 2)`, capture-1
/// coordinates) over the interval from capture `from_frame + 1` to the
/// next, against a flow `(rows, cols, 2)` of `(right, down)` defined at
/// the positions of capture `from_frame + 1`: for every capture-1 pixel
/// whose point is at `x` (nearest pixel) during the first capture of the
/// interval, not `excluded` there and with a finite flow, the distance
/// between its estimated step and the flow at `x`. Returns (EPE, the zero
/// step's EPE), NaN where nothing is scored.
pub fn interval_endpoint_error(
    displacement: ArrayView4<f32>,
    flow: &Array3<f32>,
    excluded: &Array2<bool>,
    from_frame: usize,
) -> (f64, f64) {
    let (n, rows, cols, _) = displacement.dim();
    if from_frame + 1 >= n {
        return (f64::NAN, f64::NAN);
    }
    let (mut sum, mut zero, mut count) = (0.0, 0.0, 0usize);
    for r in 0..rows {
        for c in 0..cols {
            let a = [
                displacement[[from_frame, r, c, 0]],
                displacement[[from_frame, r, c, 1]],
            ];
            let b = [
                displacement[[from_frame + 1, r, c, 0]],
                displacement[[from_frame + 1, r, c, 1]],
            ];
            if !a.iter().chain(&b).all(|v| v.is_finite()) {
                continue;
            }
            let (y, x) = (r as f32 + a[0], c as f32 + a[1]);
            let (yi, xi) = (y.round(), x.round());
            if yi < 0.0 || xi < 0.0 || yi >= rows as f32 || xi >= cols as f32 {
                continue;
            }
            let (yi, xi) = (yi as usize, xi as usize);
            let (u, v) = (flow[[yi, xi, 0]], flow[[yi, xi, 1]]);
            if excluded[[yi, xi]] || !(u.is_finite() && v.is_finite()) {
                continue;
            }
            let (dy, dx) = (f64::from(b[0] - a[0]), f64::from(b[1] - a[1]));
            sum += (dy - f64::from(v)).hypot(dx - f64::from(u));
            zero += f64::from(v).hypot(f64::from(u));
            count += 1;
        }
    }
    if count == 0 {
        return (f64::NAN, f64::NAN);
    }
    (sum / count as f64, zero / count as f64)
}

/// The pixels whose noise-free charge changes by more than
/// [`CHANGE_LEVELS`] from capture 1's in some capture.
fn changing_pixels(noise_free: &CaptureStack, electrons_per_level: f64) -> Array2<bool> {
    let (n, rows, cols) = (noise_free.captures(), noise_free.rows(), noise_free.cols());
    let bound = CHANGE_LEVELS * electrons_per_level;
    let (mut inc, mut wells) = (vec![0.0; n], vec![0.0; n + 1]);
    Array2::from_shape_fn((rows, cols), |(r, c)| {
        noise_free.pixel_increments_e(r, c, &mut inc, &mut wells);
        inc[1..].iter().any(|d| (d - inc[0]).abs() > bound)
    })
}

/// z = (image - truth) / sigma over the pixels with a finite, positive
/// variance: its standard deviation.
fn z_std(levels: ArrayView2<f32>, truth: ArrayView2<f32>, var_levels2: ArrayView2<f32>) -> f64 {
    let (mut s, mut s2, mut m) = (0.0, 0.0, 0usize);
    ndarray::Zip::from(levels)
        .and(truth)
        .and(var_levels2)
        .for_each(|&x, &t, &v| {
            if v.is_finite() && v > 0.0 && x.is_finite() {
                let z = f64::from(x - t) / f64::from(v).sqrt();
                s += z;
                s2 += z * z;
                m += 1;
            }
        });
    if m < 2 {
        return f64::NAN;
    }
    let mean = s / m as f64;
    ((s2 - m as f64 * mean * mean) / (m - 1) as f64)
        .max(0.0)
        .sqrt()
}

fn masked_mse(a: ArrayView2<f32>, b: ArrayView2<f32>, mask: &Array2<bool>) -> Option<f64> {
    let (mut s, mut m) = (0.0, 0usize);
    ndarray::Zip::from(a)
        .and(b)
        .and(mask)
        .for_each(|&x, &y, &k| {
            if k {
                s += f64::from(x - y).powi(2);
                m += 1;
            }
        });
    (m > 0).then(|| s / m as f64)
}

/// A simulation and its noise-free twin.
struct Simulated {
    sim: Simulation,
    changing: Array2<bool>,
}

fn simulate_cell(
    cfg: &RobustnessConfig,
    kind: &CellKind,
    photons: f64,
    seed: u64,
    video: Option<&LoadedVideo>,
    scene: Option<&Array2<f64>>,
) -> Result<Simulated> {
    let sensor = |noise: bool| {
        let mut s = SensorConfig {
            seed,
            photons_per_level: photons,
            noise,
            ..cfg.sensor.clone()
        };
        if !noise {
            s.adc_bits = None;
        }
        s
    };
    let run = |s: &SensorConfig| -> Result<Simulation> {
        match kind {
            CellKind::Video(_) => {
                let v = video.expect("video cells have their frames");
                let s = SensorConfig {
                    captures: v.frames.len(),
                    ..s.clone()
                };
                simulate_frames(&v.frames, v.window, None, &s, &NoProgress)
            }
            CellKind::Synthetic(case, sc) => {
                let s = SensorConfig {
                    captures: cfg.synthetic_captures,
                    ..s.clone()
                };
                let spec = case.motion(sc, s.captures).ok_or_else(|| {
                    Error::param(
                        "case",
                        format!("{} does not apply to {}", case.name(), sc.name),
                    )
                })?;
                let motion = sample_motion(&spec, s.captures, s.substeps)?;
                let window = Window {
                    row: sc.origin.0,
                    col: sc.origin.1,
                    rows: SYNTHETIC_SENSOR_PX,
                    cols: SYNTHETIC_SENSOR_PX,
                };
                let scene = scene.expect("synthetic cells have their scene");
                simulate_motion(scene, window, None, &motion, &s, &NoProgress)
            }
        }
    };
    let sim = run(&sensor(true))?;
    let clean = run(&sensor(false))?;
    let epl = sensor(true).electrons_per_level();
    let changing = changing_pixels(&clean.stack, epl);
    Ok(Simulated { sim, changing })
}

fn run_seed(
    cfg: &RobustnessConfig,
    kind: &CellKind,
    photons: f64,
    seed: u64,
    video: Option<&LoadedVideo>,
    scene: Option<&Array2<f64>>,
) -> Result<SeedRun> {
    let Simulated { sim, changing } = simulate_cell(cfg, kind, photons, seed, video, scene)?;
    let stack = &sim.stack;
    let name = stack_name(kind, photons, seed);
    if let Some(dir) = &cfg.stacks_dir {
        write_peer_inputs(dir, &name, &sim, &changing)?;
    }
    let field = sim.motion_field.as_ref().map(|f| f.view());
    let has_truth_motion = matches!(kind, CellKind::Synthetic(..));
    let any_changing = changing.iter().any(|&c| c);
    let meta = stack.meta();
    let n = stack.captures();
    let epl = meta
        .truth
        .as_ref()
        .expect("simulated")
        .electrons_per_level_per_capture;
    let scale = meta.gain_e_per_dv / (epl * n as f64);
    let mut rows = Vec::with_capacity(ROBUSTNESS_ROWS.len());
    let mut epe_px = None;
    let mut auto_seconds = (0.0, 0.0);
    for (i, row) in ROBUSTNESS_ROWS.iter().enumerate() {
        if row.motion == MotionMethod::Oracle && !has_truth_motion {
            rows.push(None);
            continue;
        }
        let opts = ReconstructOptions {
            motion: row.motion,
            estimator: row.estimator,
        };
        let out = pipeline::reconstruct(stack, field, &opts, &NoProgress)?;
        let rec = &out.reconstruction;
        let levels = metrics::to_scene_levels(rec.image_dv.view(), meta.gain_e_per_dv, epl, n);
        let truth = sim.truth.view();
        let rmse = metrics::rmse(levels.view(), truth)?;
        let z = rec.variance_dv2.as_ref().map(|v| {
            let v = v.mapv(|x| (f64::from(x) * scale * scale) as f32);
            z_std(levels.view(), truth, v.view())
        });
        let changing_mse = any_changing
            .then(|| masked_mse(levels.view(), truth, &changing))
            .flatten();
        if i == AUTO {
            let seconds = |stage: &str| {
                out.timings
                    .iter()
                    .filter(|t| t.stage == stage)
                    .map(|t| t.seconds)
                    .sum::<f64>()
            };
            auto_seconds = (seconds("motion"), seconds("estimate"));
            let d = out
                .displacement
                .as_ref()
                .ok_or_else(|| Error::param("motion", "auto + blue returned no displacement"))?;
            epe_px = match (kind, video.and_then(|v| v.flow.as_ref())) {
                (CellKind::Synthetic(..), _) => {
                    let truth_d = pipeline::truth_displacement(stack, field)?;
                    let (e, z, _) = endpoint_errors(d.view(), truth_d.view());
                    Some((e, z))
                }
                (CellKind::Video(_), Some((flow, excluded, from))) => {
                    Some(interval_endpoint_error(d.view(), flow, excluded, *from))
                }
                _ => None,
            };
        }
        rows.push(Some(RowScore {
            psnr_db: metrics::psnr_from_mse(rmse * rmse, metrics::PEAK_LEVELS),
            rmse,
            z_std: z,
            changing_mse,
        }));
    }
    Ok(SeedRun {
        rows,
        peer: cfg.peer.as_ref().and_then(|p| p.get(&name).copied()),
        epe_px,
        changing_fraction: changing.iter().filter(|&&c| c).count() as f64 / changing.len() as f64,
        auto_seconds,
    })
}

/// Writes a stack for the peer: `NAME.npy`, its sidecar, truth image and
/// motion field (synthetic), and `NAME.changing.npy` (u8, 1 = changing).
fn write_peer_inputs(
    dir: &Path,
    name: &str,
    sim: &Simulation,
    changing: &Array2<bool>,
) -> Result<()> {
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    write_stack_with_motion(
        &dir.join(format!("{name}.npy")),
        &sim.stack,
        Some(&sim.truth),
        sim.motion_field.as_ref(),
    )?;
    let mask = changing.mapv(u8::from);
    crate::io::image_file::write_npy_u8(&dir.join(format!("{name}.changing.npy")), &mask)
}

/// Runs every cell and seed, in parallel (each run deterministic).
/// `progress` counts runs.
pub fn run_robustness(cfg: &RobustnessConfig, progress: &dyn Progress) -> Result<RobustnessReport> {
    cfg.validate()?;
    let videos: Vec<LoadedVideo> = cfg
        .videos
        .iter()
        .map(|v| load_video(cfg, v))
        .collect::<Result<_>>()?;
    let scenes: Vec<Array2<f64>> = if cfg.cases.is_empty() {
        Vec::new()
    } else {
        cfg.scenes
            .iter()
            .map(|s| match s.source {
                SceneSource::Chart(c) => Ok(c.render()),
                SceneSource::DataFile(f) => load_image(&cfg.data_dir.join(f)),
            })
            .collect::<Result<_>>()?
    };
    // (kind, photons, video index, scene index)
    let mut cells: Vec<(CellKind, f64, Option<usize>, Option<usize>)> = Vec::new();
    for &p in &cfg.video_photons {
        for (i, v) in cfg.videos.iter().enumerate() {
            cells.push((CellKind::Video(*v), p, Some(i), None));
        }
    }
    for &case in &cfg.cases {
        for (i, s) in cfg.scenes.iter().enumerate() {
            if case.motion(s, cfg.synthetic_captures).is_some() {
                cells.push((
                    CellKind::Synthetic(case, *s),
                    cfg.synthetic_photons,
                    None,
                    Some(i),
                ));
            }
        }
    }
    let jobs: Vec<(usize, u64)> = (0..cells.len())
        .flat_map(|c| (1..=cfg.seeds).map(move |k| (c, k)))
        .collect();
    progress.start("reproduce robustness", jobs.len() as u64);
    let runs: Vec<Result<SeedRun>> = jobs
        .par_iter()
        .map(|&(c, seed)| {
            let (kind, photons, v, s) = &cells[c];
            let r = run_seed(
                cfg,
                kind,
                *photons,
                seed,
                v.map(|i| &videos[i]),
                s.map(|i| &scenes[i]),
            )
            .map_err(|e| {
                Error::param(
                    "reproduce robustness",
                    format!("{} seed {seed}: {e}", stack_name(kind, *photons, seed)),
                )
            });
            progress.inc(1);
            r
        })
        .collect();
    progress.finish();
    let mut runs = runs.into_iter();
    let mut out = Vec::with_capacity(cells.len());
    for (kind, photons, v, _) in cells {
        let per_seed = (0..cfg.seeds)
            .map(|_| runs.next().expect("one run per job"))
            .collect::<Result<Vec<_>>>()?;
        let (captures, size) = match v {
            Some(i) => (
                videos[i].frames.len(),
                (videos[i].window.rows, videos[i].window.cols),
            ),
            None => (
                cfg.synthetic_captures,
                (SYNTHETIC_SENSOR_PX, SYNTHETIC_SENSOR_PX),
            ),
        };
        out.push(RobustnessCell {
            kind,
            photons,
            captures,
            size,
            per_seed,
        });
    }
    Ok(RobustnessReport {
        config: cfg.clone(),
        cells: out,
    })
}

fn pm(s: Option<Stat>, digits: usize) -> String {
    match s {
        Some(s) if s.mean.is_finite() => format!("{:.*} ± {:.*}", digits, s.mean, digits, s.std),
        _ => "—".to_string(),
    }
}

fn stat_json(s: Option<Stat>) -> serde_json::Value {
    let num = |v: f64| {
        serde_json::Number::from_f64(v).map_or(serde_json::Value::Null, serde_json::Value::Number)
    };
    match s {
        Some(s) => serde_json::json!({"mean": num(s.mean), "std": num(s.std)}),
        None => serde_json::Value::Null,
    }
}

impl RobustnessReport {
    /// How many targets pass, of how many.
    pub fn target_counts(&self) -> (usize, usize) {
        let all: Vec<bool> = self
            .cells
            .iter()
            .flat_map(|c| c.targets())
            .map(|(_, t)| t.pass)
            .collect();
        (all.iter().filter(|&&p| p).count(), all.len())
    }

    /// `table.json`: `{CELL_KEY: {"rows": {ROW: {"psnr_db", "rmse", "z_std",
    /// "changing_mse"}}, "epe_px", "zero_epe_px", "changing_fraction",
    /// "motion_over_estimate", "targets": {NAME: {"pass", "detail"}}}}`, each
    /// number as `{"mean", "std"}` over seeds (`null`: not applicable).
    pub fn to_json(&self) -> Result<String> {
        let mut root = serde_json::Map::new();
        for cell in &self.cells {
            let mut rows = serde_json::Map::new();
            for (r, row) in ROBUSTNESS_ROWS.iter().enumerate() {
                if cell.psnr(r).is_none() {
                    continue;
                }
                rows.insert(
                    row.name.to_string(),
                    serde_json::json!({
                        "psnr_db": stat_json(cell.psnr(r)),
                        "rmse": stat_json(cell.rmse(r)),
                        "z_std": stat_json(cell.z_std(r)),
                        "changing_mse": stat_json(cell.changing_mse(r)),
                    }),
                );
            }
            if cell.peer_psnr().is_some() {
                rows.insert(
                    PEER_ROW.to_string(),
                    serde_json::json!({
                        "psnr_db": stat_json(cell.peer_psnr()),
                        "rmse": stat_json(cell.peer_rmse()),
                        "changing_mse": stat_json(cell.stat(|s| s.peer.and_then(|p| p.changing_mse))),
                    }),
                );
            }
            let epe = cell.epe();
            let targets: serde_json::Map<String, serde_json::Value> = cell
                .targets()
                .into_iter()
                .map(|(k, t)| {
                    (
                        k.to_string(),
                        serde_json::json!({"pass": t.pass, "detail": t.detail}),
                    )
                })
                .collect();
            root.insert(
                cell.key(),
                serde_json::json!({
                    "photons_per_level": cell.photons,
                    "captures": cell.captures,
                    "size": [cell.size.0, cell.size.1],
                    "rows": rows,
                    "epe_px": stat_json(epe.map(|e| e.0)),
                    "zero_epe_px": stat_json(epe.map(|e| e.1)),
                    "changing_fraction": stat_json(cell.stat(|s| Some(s.changing_fraction))),
                    "motion_over_estimate": stat_json(cell.stat(|s| Some(s.auto_seconds.0 / s.auto_seconds.1))),
                    "targets": targets,
                }),
            );
        }
        serde_json::to_string_pretty(&serde_json::Value::Object(root))
            .map_err(|e| Error::format("table.json", format!("serializing: {e}")))
    }

    /// `table.md`: one table per light level of the videos and one for the
    /// synthetic cases, then the targets.
    pub fn to_markdown(&self) -> String {
        let cfg = &self.config;
        let mut s = String::from("# Robustness, reproduced\n\n");
        s.push_str(&format!(
            "The paper's sensor (read noise {rn} e-, QE {qe}, 8-bit ADC with automatic gain), \
             seeds 1..={k}; mean ± std over the seeds. PSNR in dB (peak 255) and RMSE in scene \
             levels against the truth (the scene at the first capture). z-std: std of (image - \
             truth) / reported sigma (1 = honest). Changing MSE: over the pixels whose \
             noise-free charge changes by more than {CHANGE_LEVELS} levels from capture 1's. \
             EPE: endpoint error of auto's field, px (the zero field's in brackets). \
             motion/estimate: time of auto's motion stage over its estimator's.\n\n",
            rn = cfg.sensor.read_noise_e,
            qe = cfg.sensor.qe,
            k = cfg.seeds,
        ));
        let mut groups: Vec<(String, Vec<&RobustnessCell>)> = Vec::new();
        for cell in &self.cells {
            let title = match cell.kind {
                CellKind::Video(_) => format!(
                    "Real video as a changing scene, {} photons per level",
                    cell.photons
                ),
                CellKind::Synthetic(..) => format!(
                    "Synthetic motion, {SYNTHETIC_SENSOR_PX}x{SYNTHETIC_SENSOR_PX}x{}, {} photons per level",
                    cell.captures, cell.photons
                ),
            };
            match groups.last_mut() {
                Some((t, v)) if *t == title => v.push(cell),
                _ => groups.push((title, vec![cell])),
            }
        }
        let has_peer = self.cells.iter().any(|c| c.peer_psnr().is_some());
        for (title, cells) in &groups {
            s.push_str(&format!("## {title}\n\n| row |"));
            for c in cells {
                let label = match c.kind {
                    CellKind::Video(v) => {
                        format!("{} ({}x{}x{})", v.name, c.size.1, c.size.0, c.captures)
                    }
                    CellKind::Synthetic(case, sc) => format!("{} / {}", case.name(), sc.name),
                };
                s.push_str(&format!(" {label} |"));
            }
            s.push_str("\n|---|");
            for _ in cells.iter() {
                s.push_str("---:|");
            }
            s.push('\n');
            let line = |s: &mut String, name: &str, f: &dyn Fn(&RobustnessCell) -> String| {
                s.push_str(&format!("| {name} |"));
                for c in cells {
                    s.push_str(&format!(" {} |", f(c)));
                }
                s.push('\n');
            };
            for (r, row) in ROBUSTNESS_ROWS.iter().enumerate() {
                if cells.iter().all(|c| c.psnr(r).is_none()) {
                    continue;
                }
                line(&mut s, &format!("{} PSNR", row.name), &|c| pm(c.psnr(r), 2));
            }
            if has_peer {
                line(&mut s, &format!("{PEER_ROW} PSNR"), &|c| {
                    pm(c.peer_psnr(), 2)
                });
            }
            for (r, row) in ROBUSTNESS_ROWS.iter().enumerate() {
                if [AUTO, ORACLE, PER_PIXEL[0], PER_PIXEL[3]].contains(&r)
                    && cells.iter().any(|c| c.z_std(r).is_some())
                {
                    line(&mut s, &format!("{} z-std", row.name), &|c| {
                        pm(c.z_std(r), 2)
                    });
                }
            }
            line(&mut s, "changing pixels", &|c| {
                format!(
                    "{:.1}%",
                    100.0
                        * c.stat(|x| Some(x.changing_fraction))
                            .map_or(0.0, |x| x.mean)
                )
            });
            for (r, row) in ROBUSTNESS_ROWS.iter().enumerate() {
                if [AUTO, ORACLE, PER_PIXEL[0], PER_PIXEL[1], PER_PIXEL[3]].contains(&r)
                    && cells.iter().any(|c| c.changing_mse(r).is_some())
                {
                    line(&mut s, &format!("{} changing MSE", row.name), &|c| {
                        pm(c.changing_mse(r), 1)
                    });
                }
            }
            line(&mut s, "auto EPE, px", &|c| match c.epe() {
                Some((e, z)) if e.mean.is_finite() => format!("{:.3} ({:.3})", e.mean, z.mean),
                _ => "—".to_string(),
            });
            line(&mut s, "motion / estimate", &|c| {
                pm(c.stat(|x| Some(x.auto_seconds.0 / x.auto_seconds.1)), 2)
            });
            s.push('\n');
            for c in cells {
                for (name, t) in c.targets() {
                    s.push_str(&format!(
                        "- **{}** {} on {}: {}\n",
                        if t.pass { "PASS" } else { "FAIL" },
                        name,
                        c.key(),
                        t.detail
                    ));
                }
            }
            s.push('\n');
        }
        let (pass, total) = self.target_counts();
        s.push_str(&format!("**Targets: {pass} of {total} pass.**\n"));
        s
    }

    /// `table.md` and `table.json`.
    pub fn outputs(&self) -> Result<OutputSet> {
        let mut out = OutputSet::new();
        out.add("table.md", self.to_markdown().into_bytes())?;
        out.add("table.json", self.to_json()?.into_bytes())?;
        Ok(out)
    }

    /// Writes [`RobustnessReport::outputs`] into `dir`, all or nothing.
    pub fn write(&self, dir: &Path) -> Result<()> {
        self.outputs()?.write_to(dir)
    }
}

/// Reads the peer's results (`bench/flow_merge.py --out FILE`): a JSON
/// object of stack names to [`PeerScore`].
pub fn read_peer_results(path: &Path) -> Result<PeerResults> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    serde_json::from_str(&text).map_err(|e| {
        Error::format(
            path,
            format!("not a peer results file ({{NAME: {{\"psnr_db\", \"rmse\"}}}}): {e}"),
        )
    })
}

#[cfg(test)]
mod tests;
