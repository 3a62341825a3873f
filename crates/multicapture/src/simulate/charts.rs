//! Built-in test charts: scenes that need no image file.
//!
//! - [`Chart::Checker`]: the checkerboard of `main.m` (`scene2`),
//!   `repmat([255 255 0 0; 255 255 0 0; 0 0 255 255; 0 0 255 255], 128, 128)`:
//!   2x2 blocks of 255 / 0, 512 x 512, top-left block 255;
//! - [`Chart::ChirpSquare`], [`Chart::ChirpSmooth`]: the appendix functions
//!   `makePatternREC` and `makePatternSMOOTH`, 100 x 256 (the listing
//!   preallocates 10 rows but its loop writes rows `k = 1..100`, so MATLAB grows
//!   the array to 100 rows);
//! - [`Chart::StepWedge`]: a row of uniform patches, log-spaced over about ten
//!   stops, for dynamic-range measurements (not in the paper);
//! - [`Chart::DeadLeaves`]: the standard dead-leaves texture (not in the
//!   paper), deterministic.
//!
//! Every chart is in scene levels (full scale 255, like an 8-bit image).

use std::f64::consts::PI;
use std::fmt;
use std::str::FromStr;

use ndarray::Array2;
use rand::rngs::StdRng;
use rand::{RngExt, SeedableRng};

use crate::error::{Error, Result};

/// A built-in chart (scene), named on the command line as `chart:NAME`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Chart {
    /// `checker`: 2x2 blocks of 255 / 0, 512 x 512, top-left block 255 (`main.m`).
    Checker,
    /// `chirp-square`: `makePatternREC`, a binary (0 / 255) chirp, 100 x 256.
    ChirpSquare,
    /// `chirp-smooth`: `makePatternSMOOTH`, a sinusoidal chirp 1..255, 100 x 256.
    ChirpSmooth,
    /// `step-wedge`: [`STEP_WEDGE_PATCHES`] uniform patches log-spaced from
    /// [`STEP_WEDGE_MIN_LEVEL`] to 255 levels, on black, 64 x (patches * 32).
    StepWedge,
    /// `dead-leaves`: occluding disks with radius density `~ r^-3`, uniform
    /// random gray levels, 256 x 256, from a fixed internal seed.
    DeadLeaves,
}

/// Number of patches of the step wedge.
pub const STEP_WEDGE_PATCHES: usize = 12;
/// Level of the darkest step-wedge patch (the brightest is 255): 0.25 to 255
/// is a ratio of 1020, i.e. 10 stops.
pub const STEP_WEDGE_MIN_LEVEL: f64 = 0.25;
/// Width of one step-wedge cell (patch plus its gap), pixels.
const STEP_WEDGE_CELL: usize = 32;
/// Black gap around each step-wedge patch, pixels (each side).
const STEP_WEDGE_GAP: usize = 4;
/// Height of the step-wedge chart, pixels (patches are 48 high, 8 px black
/// above and below).
const STEP_WEDGE_ROWS: usize = 64;

/// Side of the dead-leaves chart, pixels.
pub const DEAD_LEAVES_SIZE: usize = 256;
/// Smallest dead-leaves disk radius, pixels.
pub const DEAD_LEAVES_RMIN: f64 = 1.0;
/// Largest dead-leaves disk radius, pixels (half the chart).
pub const DEAD_LEAVES_RMAX: f64 = 128.0;
/// The fixed seed of the dead-leaves chart (independent of `--seed`).
const DEAD_LEAVES_SEED: u64 = 0x00de_ad1e_a7e5;

impl Chart {
    /// Every chart, in the order the help text lists them.
    pub const ALL: [Chart; 5] = [
        Chart::Checker,
        Chart::ChirpSquare,
        Chart::ChirpSmooth,
        Chart::StepWedge,
        Chart::DeadLeaves,
    ];

    /// The chart's name as `chart:NAME` spells it.
    pub fn name(self) -> &'static str {
        match self {
            Chart::Checker => "checker",
            Chart::ChirpSquare => "chirp-square",
            Chart::ChirpSmooth => "chirp-smooth",
            Chart::StepWedge => "step-wedge",
            Chart::DeadLeaves => "dead-leaves",
        }
    }

    /// The valid chart names, comma separated.
    pub fn valid_names() -> String {
        Chart::ALL.map(Chart::name).join(", ")
    }

    /// The chart's own size, `(rows, cols)`.
    pub fn size(self) -> (usize, usize) {
        match self {
            Chart::Checker => (512, 512),
            Chart::ChirpSquare | Chart::ChirpSmooth => (100, 256),
            Chart::StepWedge => (STEP_WEDGE_ROWS, STEP_WEDGE_PATCHES * STEP_WEDGE_CELL),
            Chart::DeadLeaves => (DEAD_LEAVES_SIZE, DEAD_LEAVES_SIZE),
        }
    }

    /// Renders the chart at its own size ([`Chart::size`]) in scene levels
    /// (0..=255), axis order (row, col).
    pub fn render(self) -> Array2<f64> {
        let (rows, cols) = self.size();
        self.render_at(rows, cols)
    }

    /// Renders the chart at `rows x cols` (`chart:NAME@ROWSxCOLS`); at its
    /// own size this is [`Chart::render`]. The checker keeps its 2x2 blocks
    /// and dead leaves its 1-pixel smallest disk (the largest is half the
    /// shorter side): more of the same texture. The chirps are stretched
    /// (the same frequencies across the chart) and the step wedge is
    /// stretched by nearest neighbour (the same patches, larger).
    pub fn render_at(self, rows: usize, cols: usize) -> Array2<f64> {
        match self {
            Chart::Checker => checker(rows, cols),
            Chart::ChirpSquare => chirp(true, rows, cols),
            Chart::ChirpSmooth => chirp(false, rows, cols),
            Chart::StepWedge => step_wedge(rows, cols),
            Chart::DeadLeaves => dead_leaves(rows, cols),
        }
    }

    /// The levels of the step-wedge patches, darkest first:
    /// `STEP_WEDGE_MIN_LEVEL * (255 / STEP_WEDGE_MIN_LEVEL)^(i / (patches - 1))`.
    pub fn step_wedge_levels() -> [f64; STEP_WEDGE_PATCHES] {
        let ratio = 255.0 / STEP_WEDGE_MIN_LEVEL;
        std::array::from_fn(|i| {
            STEP_WEDGE_MIN_LEVEL * ratio.powf(i as f64 / (STEP_WEDGE_PATCHES - 1) as f64)
        })
    }
}

impl fmt::Display for Chart {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Chart {
    type Err = Error;

    fn from_str(s: &str) -> Result<Self> {
        Chart::ALL
            .into_iter()
            .find(|c| c.name() == s)
            .ok_or_else(|| Error::Unknown {
                what: "chart",
                name: s.to_string(),
                valid: Chart::valid_names(),
            })
    }
}

/// `main.m`'s `scene2`: 2x2 blocks, 255 where `(row/2 + col/2)` is even.
fn checker(rows: usize, cols: usize) -> Array2<f64> {
    Array2::from_shape_fn((rows, cols), |(r, c)| {
        if (r / 2 + c / 2) % 2 == 0 { 255.0 } else { 0.0 }
    })
}

/// `makePatternREC` (`square`) and `makePatternSMOOTH`, evaluated in the
/// listing's order of operations: `2*pi*k^1.5/20*j/256` with 1-based `k`, `j`
/// (at another size, `k` and `j` run over the same range, `k = (row + 1) *
/// 100 / rows`, `j = (col + 1) * 256 / cols`).
fn chirp(square: bool, rows: usize, cols: usize) -> Array2<f64> {
    Array2::from_shape_fn((rows, cols), |(r, c)| {
        let k = (r + 1) as f64 * 100.0 / rows as f64;
        let j = (c + 1) as f64 * 256.0 / cols as f64;
        let smooth = 128.0 + 127.0 * (2.0 * PI * k.powf(1.5) / 20.0 * j / 256.0).sin();
        if square {
            // MATLAB's round is half away from zero, like f64::round.
            (smooth / 255.0).round() * 255.0
        } else {
            smooth
        }
    })
}

/// The step wedge: each 32-column cell holds one patch with a 4-pixel black
/// gap left and right, 8 black rows above and below; at another size, the
/// pixel of the chart at its own size that `(row, col)` falls in.
fn step_wedge(rows: usize, cols: usize) -> Array2<f64> {
    let levels = Chart::step_wedge_levels();
    let vgap = 8;
    let (own_rows, own_cols) = Chart::StepWedge.size();
    Array2::from_shape_fn((rows, cols), |(r, c)| {
        let (r, c) = (r * own_rows / rows, c * own_cols / cols);
        let within = c % STEP_WEDGE_CELL;
        let inside_cols = (STEP_WEDGE_GAP..STEP_WEDGE_CELL - STEP_WEDGE_GAP).contains(&within);
        let inside_rows = (vgap..STEP_WEDGE_ROWS - vgap).contains(&r);
        if inside_cols && inside_rows {
            levels[c / STEP_WEDGE_CELL]
        } else {
            0.0
        }
    })
}

/// The dead-leaves model, painted front to back: each new disk lies *behind*
/// all earlier ones, so it only paints pixels still uncovered; painting stops
/// when every pixel is covered. This is the exact dead-leaves image (the
/// first-fallen leaf on top) without simulating the infinite past.
///
/// Radii have density `r^-3` on `[RMIN, rmax]` (scale invariance; `rmax` is
/// half the shorter side, [`DEAD_LEAVES_RMAX`] at the chart's own size),
/// drawn by inverting the CDF `F(r) = (rmin^-2 - r^-2) / (rmin^-2 - rmax^-2)`;
/// centres are uniform over the chart widened by `rmax` on every side so the
/// borders are as covered as the middle; levels are uniform on `[0, 255]`. A
/// pixel belongs to a disk when its centre is within the radius.
///
/// Each row keeps the range of columns that may still be uncovered, and a
/// disk scans only that part of its box: the late, large disks behind
/// everything would otherwise scan millions of covered pixels each at a
/// sensor's size. Pixels outside the range are covered, so the image is the
/// same.
fn dead_leaves(rows: usize, cols: usize) -> Array2<f64> {
    let mut img = Array2::<f64>::from_elem((rows, cols), f64::NAN);
    let mut uncovered = rows * cols;
    // per row: every pixel outside `open_from[r]..open_to[r]` is covered
    let mut open_from = vec![0usize; rows];
    let mut open_to = vec![cols; rows];
    let mut rng = StdRng::seed_from_u64(DEAD_LEAVES_SEED);
    let rmax = (rows.min(cols) as f64 / 2.0).max(DEAD_LEAVES_RMIN);
    let a = DEAD_LEAVES_RMIN.powi(-2);
    let b = rmax.powi(-2);
    let (lo_r, hi_r) = (-rmax, rows as f64 + rmax);
    let (lo_c, hi_c) = (-rmax, cols as f64 + rmax);
    while uncovered > 0 {
        let u: f64 = rng.random();
        let radius = (a - u * (a - b)).powf(-0.5);
        let cy: f64 = rng.random_range(lo_r..hi_r);
        let cx: f64 = rng.random_range(lo_c..hi_c);
        let level: f64 = rng.random_range(0.0..=255.0);
        let r0 = (cy - radius - 0.5).floor().max(0.0) as usize;
        let r1 = ((cy + radius - 0.5).ceil().min(rows as f64 - 1.0)).max(-1.0);
        let c0 = (cx - radius - 0.5).floor().max(0.0) as usize;
        let c1 = ((cx + radius - 0.5).ceil().min(cols as f64 - 1.0)).max(-1.0);
        if r1 < 0.0 || c1 < 0.0 {
            continue;
        }
        let (r1, c1) = (r1 as usize, c1 as usize);
        for r in r0..=r1 {
            let (from, to) = (open_from[r].max(c0), open_to[r].min(c1 + 1));
            if from >= to {
                continue;
            }
            let dy = r as f64 + 0.5 - cy;
            let mut row = img.row_mut(r);
            for c in from..to {
                let dx = c as f64 + 0.5 - cx;
                let px = &mut row[c];
                if px.is_nan() && dy * dy + dx * dx <= radius * radius {
                    *px = level;
                    uncovered -= 1;
                }
            }
            let (f, t) = (&mut open_from[r], &mut open_to[r]);
            while *f < *t && !row[*f].is_nan() {
                *f += 1;
            }
            while *t > *f && !row[*t - 1].is_nan() {
                *t -= 1;
            }
        }
    }
    img
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip_and_unknown_lists_valid() {
        for c in Chart::ALL {
            assert_eq!(c.name().parse::<Chart>().unwrap(), c);
        }
        match "checkers".parse::<Chart>() {
            Err(Error::Unknown { what, name, valid }) => {
                assert_eq!(what, "chart");
                assert_eq!(name, "checkers");
                assert!(valid.contains("checker") && valid.contains("dead-leaves"));
            }
            other => panic!("expected Unknown, got {other:?}"),
        }
    }

    #[test]
    fn checker_is_the_papers_repmat() {
        let c = Chart::Checker.render();
        assert_eq!(c.dim(), (512, 512));
        let tile = [
            [255.0, 255.0, 0.0, 0.0],
            [255.0, 255.0, 0.0, 0.0],
            [0.0, 0.0, 255.0, 255.0],
            [0.0, 0.0, 255.0, 255.0],
        ];
        for ((r, col), &v) in c.indexed_iter() {
            assert_eq!(v, tile[r % 4][col % 4], "at ({r}, {col})");
        }
    }

    #[test]
    fn chirps_follow_make_pattern() {
        let sq = Chart::ChirpSquare.render();
        let sm = Chart::ChirpSmooth.render();
        assert_eq!(sq.dim(), (100, 256));
        assert_eq!(sm.dim(), (100, 256));
        // Row k = 1, column j = 1: 128 + 127 sin(2 pi / 20 / 256).
        let expect = 128.0 + 127.0 * (2.0 * PI / 20.0 / 256.0).sin();
        assert!((sm[[0, 0]] - expect).abs() < 1e-12);
        for (&a, &b) in sq.iter().zip(sm.iter()) {
            assert!((1.0..=255.0).contains(&b));
            // The square chirp thresholds the smooth one at 127.5.
            assert_eq!(a, if b >= 127.5 { 255.0 } else { 0.0 });
        }
        // The chirp's frequency grows with the row: more sign changes at the bottom.
        let changes = |r: usize| (1..256).filter(|&c| sq[[r, c]] != sq[[r, c - 1]]).count();
        assert!(changes(99) > 10 * changes(4).max(1));
    }

    #[test]
    fn step_wedge_patches_are_log_spaced() {
        let w = Chart::StepWedge.render();
        assert_eq!(w.dim(), (64, STEP_WEDGE_PATCHES * 32));
        let levels = Chart::step_wedge_levels();
        assert!((levels[0] - 0.25).abs() < 1e-12);
        assert!((levels[STEP_WEDGE_PATCHES - 1] - 255.0).abs() < 1e-9);
        for i in 1..STEP_WEDGE_PATCHES {
            let ratio = levels[i] / levels[i - 1];
            assert!((ratio - levels[1] / levels[0]).abs() < 1e-9);
            // centre of patch i
            assert_eq!(w[[32, i * 32 + 16]], levels[i]);
            // the gap between patches is black
            assert_eq!(w[[32, i * 32]], 0.0);
        }
        assert_eq!(w[[0, 16]], 0.0);
    }

    #[test]
    fn charts_render_at_any_size() {
        for c in Chart::ALL {
            assert_eq!(c.render_at(c.size().0, c.size().1), c.render());
            for (rows, cols) in [(37, 91), (300, 200)] {
                let img = c.render_at(rows, cols);
                assert_eq!(img.dim(), (rows, cols), "{c}");
                assert!(img.iter().all(|v| (0.0..=255.0).contains(v)), "{c}");
            }
        }
        // more dead leaves, of the same kind
        let big = Chart::DeadLeaves.render_at(600, 800);
        let mean = big.mean().unwrap();
        assert!((60.0..195.0).contains(&mean), "mean level {mean}");
    }

    /// The dead-leaves painting without the rows' open ranges: every disk
    /// scans its whole box.
    fn dead_leaves_scanning_whole_boxes(rows: usize, cols: usize) -> Array2<f64> {
        let mut img = Array2::<f64>::from_elem((rows, cols), f64::NAN);
        let mut uncovered = rows * cols;
        let mut rng = StdRng::seed_from_u64(DEAD_LEAVES_SEED);
        let rmax = (rows.min(cols) as f64 / 2.0).max(DEAD_LEAVES_RMIN);
        let (a, b) = (DEAD_LEAVES_RMIN.powi(-2), rmax.powi(-2));
        while uncovered > 0 {
            let u: f64 = rng.random();
            let radius = (a - u * (a - b)).powf(-0.5);
            let cy: f64 = rng.random_range(-rmax..rows as f64 + rmax);
            let cx: f64 = rng.random_range(-rmax..cols as f64 + rmax);
            let level: f64 = rng.random_range(0.0..=255.0);
            for r in 0..rows {
                for c in 0..cols {
                    let (dy, dx) = (r as f64 + 0.5 - cy, c as f64 + 0.5 - cx);
                    let px = &mut img[[r, c]];
                    if px.is_nan() && dy * dy + dx * dx <= radius * radius {
                        *px = level;
                        uncovered -= 1;
                    }
                }
            }
        }
        img
    }

    #[test]
    fn dead_leaves_is_the_whole_box_painting() {
        for (rows, cols) in [(1, 1), (7, 3), (40, 90), (150, 120)] {
            let fast = dead_leaves(rows, cols);
            let slow = dead_leaves_scanning_whole_boxes(rows, cols);
            assert!(
                fast.iter()
                    .zip(&slow)
                    .all(|(a, b)| a.to_bits() == b.to_bits()),
                "{rows}x{cols}"
            );
        }
    }

    #[test]
    fn dead_leaves_covers_and_is_deterministic() {
        let a = Chart::DeadLeaves.render();
        let b = Chart::DeadLeaves.render();
        assert_eq!(a.dim(), (DEAD_LEAVES_SIZE, DEAD_LEAVES_SIZE));
        assert!(a.iter().all(|v| (0.0..=255.0).contains(v)));
        assert_eq!(a, b);
        // Many leaves, of many sizes: count distinct levels and the mean.
        let mut distinct: Vec<u64> = a.iter().map(|v| v.to_bits()).collect();
        distinct.sort_unstable();
        distinct.dedup();
        assert!(
            distinct.len() > 200,
            "only {} leaves visible",
            distinct.len()
        );
        let mean = a.mean().unwrap();
        assert!((60.0..195.0).contains(&mean), "mean level {mean}");
    }
}
