//! Motion paths of the scene: one position per capture (the appendix function
//! `createPositionsLin`, and the `createPositionsCirc` that `main.m` names but
//! does not list), and the continuous path behind them for intra-capture blur.
//!
//! A position is the displacement `(drow, dcol)` in pixels of the scene on the
//! sensor (the sign convention of [`crate::stack`]): positive moves scene
//! content down / right.
//!
//! # Time and the continuous path
//!
//! Time `t` is measured in captures: capture `k + 1` (0-based `k`) integrates
//! over `t` in `[k, k + 1)`, the exposure is `[0, N)`. Each motion kind has a
//! continuous path `p(t)` with `p(0) = (0, 0)`:
//!
//! - `none`: `p(t) = 0`;
//! - `linear:DROW,DCOL`: `p(t) = (DROW, DCOL) * t / N`, i.e. the total shift is
//!   reached at the end of the exposure;
//! - `circular:RADIUS,DEGREES`: the scene runs through `DEGREES` of arc of a
//!   circle of `RADIUS` pixels over the exposure, angle `theta(t) = DEGREES *
//!   t / N` (radians inside), `p = RADIUS * (1 - cos theta, sin theta)`: it
//!   starts at `(0, 0)` moving right (+dcol) and, for positive degrees, turns
//!   down (+drow), i.e. clockwise as an image is displayed; the centre is at
//!   `(RADIUS, 0)`;
//! - `path:FILE.csv`: the listed positions at `t = k`, joined by straight
//!   lines, the last segment's velocity continued through the last capture;
//! - `shake:SIGMA[,SEED]`: a Gaussian random walk, `p(k+1) = p(k) + sigma *
//!   (z1, z2)`, `z ~ Normal(0, 1)` from its own seeded generator, `N + 1`
//!   points joined by straight lines (a translation: global truth).
//!
//! Two motions are not translations of the whole scene ([`sample_motion`],
//! [`SampledMotion`]); their truth is a dense motion field:
//!
//! - `rotation:DEGREES`: the scene turns about the window's centre
//!   `((rows - 1) / 2, (cols - 1) / 2)` (0-based), angle `theta(t) = DEGREES *
//!   t / N`, clockwise as displayed for positive degrees: a point right of the
//!   centre moves down;
//! - `object:ROW,COL,ROWS,COLS,DROW,DCOL`: what the sensor sees at `t = 0` in
//!   that rectangle (1-based, sensor coordinates) is an opaque object moving
//!   like `linear:DROW,DCOL` (same rounding) over the static scene. What it
//!   uncovers is the scene itself (the object is a moving copy of its patch).
//!
//! With `substeps = 1` (the paper's model) the scene stands still during each
//! capture at the capture's start, `p(k)`; for `linear` that position is
//! rounded to whole pixels per axis exactly like `createPositionsLin`
//! ([`positions`]). With `substeps = K > 1` capture `k + 1` averages the scene
//! at the `K` times `t = k + j / K`, `j = 0..K` (the left Riemann sum of the
//! integral over the capture, so `K = 1` is the start-of-capture sample), on
//! the unrounded path ([`sub_positions`]). The truth position of a capture is
//! the mean of its sub-positions.

use std::path::{Path, PathBuf};

use super::scene::Window;
use crate::error::{Error, Result};

/// How the scene moves over the exposure.
#[derive(Debug, Clone, PartialEq)]
pub enum MotionSpec {
    /// No motion.
    None,
    /// Constant velocity: the scene moves by `(drow, dcol)` pixels over the
    /// whole exposure (`createPositionsLin` per axis).
    Linear {
        /// Total shift down, pixels.
        drow: f64,
        /// Total shift right, pixels.
        dcol: f64,
    },
    /// Along a circle of `radius` pixels through `degrees` of arc, starting at
    /// `(0, 0)` (see the module docs for its orientation).
    Circular {
        /// Radius, pixels.
        radius: f64,
        /// Arc covered over the exposure, degrees (positive is clockwise on a
        /// displayed image).
        degrees: f64,
    },
    /// An explicit position per capture, `[drow, dcol]`.
    Path(Vec<[f64; 2]>),
    /// Camera shake: a seeded Gaussian random walk of the whole scene, `sigma`
    /// pixels per axis per capture (a pure translation).
    Shake {
        /// Standard deviation of one capture's step, pixels, per axis.
        sigma: f64,
        /// Seed of the walk (part of the motion, independent of the sensor's).
        seed: u64,
    },
    /// The scene rotates about the sensor window's centre through `degrees`
    /// over the exposure (positive is clockwise on a displayed image). Not a
    /// translation: the truth is a dense motion field.
    Rotation {
        /// Angle covered over the exposure, degrees.
        degrees: f64,
    },
    /// A rectangle of the first view (an object) moves by `(drow, dcol)` over
    /// the exposure like `linear`, opaque, over the static scene. Not a
    /// translation of the whole scene: the truth is a dense motion field.
    Object {
        /// The object: a rectangle in sensor coordinates, 1-based top-left.
        rect: Window,
        /// Total shift down, pixels.
        drow: f64,
        /// Total shift right, pixels.
        dcol: f64,
    },
}

/// The motion sampled at the simulator's sub-steps (capture-major, `substeps`
/// entries per capture): what the sensor integrates.
#[derive(Debug, Clone, PartialEq)]
pub enum SampledMotion {
    /// The whole scene translates: one `[drow, dcol]` per sub-step.
    Global(Vec<[f64; 2]>),
    /// The scene rotates about the window centre: one angle per sub-step,
    /// radians, positive clockwise as displayed.
    Rotation(Vec<f64>),
    /// The object `rect` (sensor coordinates, 1-based) is at one `[drow,
    /// dcol]` per sub-step over the static scene.
    Object {
        /// The object's rectangle at position `(0, 0)`.
        rect: Window,
        /// The object's position per sub-step.
        positions: Vec<[f64; 2]>,
    },
}

impl SampledMotion {
    /// Number of sub-steps.
    pub fn len(&self) -> usize {
        match self {
            SampledMotion::Global(p) => p.len(),
            SampledMotion::Rotation(a) => a.len(),
            SampledMotion::Object { positions, .. } => positions.len(),
        }
    }

    /// Whether there are no sub-steps.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Whether the whole scene only translates (truth: [`crate::MotionTruth::Global`]).
    pub fn is_global(&self) -> bool {
        matches!(self, SampledMotion::Global(_))
    }

    /// The mean pose of each capture (one entry per capture): mean position
    /// or mean angle over its `substeps` sub-steps.
    pub fn mean_per_capture(&self, substeps: usize) -> SampledMotion {
        match self {
            SampledMotion::Global(p) => SampledMotion::Global(mean_positions(p, substeps)),
            SampledMotion::Rotation(a) => SampledMotion::Rotation(
                a.chunks(substeps.max(1))
                    .map(|c| c.iter().sum::<f64>() / c.len() as f64)
                    .collect(),
            ),
            SampledMotion::Object { rect, positions } => SampledMotion::Object {
                rect: *rect,
                positions: mean_positions(positions, substeps),
            },
        }
    }
}

/// Samples any motion at `substeps` per capture (see the module docs).
pub fn sample_motion(spec: &MotionSpec, captures: usize, substeps: usize) -> Result<SampledMotion> {
    check_captures(captures)?;
    if substeps == 0 {
        return Err(Error::param("substeps", "0; valid: 1 or more"));
    }
    match spec {
        MotionSpec::Rotation { degrees } => {
            let k_sub = substeps as f64;
            let n = captures as f64;
            Ok(SampledMotion::Rotation(
                (0..captures)
                    .flat_map(|k| (0..substeps).map(move |j| k as f64 + j as f64 / k_sub))
                    .map(|t| degrees.to_radians() * t / n)
                    .collect(),
            ))
        }
        MotionSpec::Object { rect, drow, dcol } => Ok(SampledMotion::Object {
            rect: *rect,
            positions: sub_positions(
                &MotionSpec::Linear {
                    drow: *drow,
                    dcol: *dcol,
                },
                captures,
                substeps,
            )?,
        }),
        _ => Ok(SampledMotion::Global(sub_positions(
            spec, captures, substeps,
        )?)),
    }
}

/// The random walk of `shake`: `captures + 1` points from `(0, 0)`, steps
/// `Normal(0, sigma^2)` per axis, from a generator seeded by `seed`.
fn shake_walk(sigma: f64, seed: u64, captures: usize) -> Vec<[f64; 2]> {
    use rand::{RngExt, SeedableRng};
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed ^ 0x5348_414b_4521);
    let mut p = [0.0, 0.0];
    let mut out = vec![p];
    for _ in 0..captures {
        let dy: f64 = rng.sample(rand_distr::StandardNormal);
        let dx: f64 = rng.sample(rand_distr::StandardNormal);
        p = [p[0] + sigma * dy, p[1] + sigma * dx];
        out.push(p);
    }
    out
}

/// Piecewise-linear interpolation through `(k, p[k])`, the last segment
/// continued past the end; whole times give the listed position exactly.
fn interpolate(p: &[[f64; 2]], t: f64) -> [f64; 2] {
    if t.fract() == 0.0 && (t as usize) < p.len() {
        return p[t as usize];
    }
    if p.len() == 1 {
        return p[0];
    }
    let seg = (t.floor() as usize).min(p.len() - 2);
    let f = t - seg as f64;
    let (a, b) = (p[seg], p[seg + 1]);
    [a[0] + f * (b[0] - a[0]), a[1] + f * (b[1] - a[1])]
}

/// The motion forms [`MotionSpec::parse`] accepts.
const VALID_MOTIONS: &str = "none, linear:TOTAL, linear:DROW,DCOL, circular:RADIUS,DEGREES, path:FILE.csv, shake:SIGMA[,SEED], rotation:DEGREES, object:ROW,COL,ROWS,COLS,DROW,DCOL";

impl MotionSpec {
    /// Parses `none`, `linear:DROW,DCOL` (or `linear:TOTAL` for the paper's
    /// diagonal `createPositionsLin(N, TOTAL)`), `circular:RADIUS,DEGREES`, or
    /// `path:FILE.csv` (the file is read now; see [`read_path_csv`]),
    /// `shake:SIGMA[,SEED]` (seed 0 by default), `rotation:DEGREES`, or
    /// `object:ROW,COL,ROWS,COLS,DROW,DCOL` (a 1-based rectangle of the sensor
    /// and its total shift).
    pub fn parse(s: &str) -> Result<Self> {
        let (kind, args) = match s.split_once(':') {
            Some((k, a)) => (k.trim(), Some(a)),
            None => (s.trim(), None),
        };
        let numbers = |want: &[usize], form: &str| -> Result<Vec<f64>> {
            let args = args.unwrap_or("");
            let v: Vec<f64> = args
                .split(',')
                .map(|p| {
                    let p = p.trim();
                    p.parse::<f64>()
                        .ok()
                        .filter(|x| x.is_finite())
                        .ok_or_else(|| {
                            Error::param(
                                "motion",
                                format!("'{s}': '{p}' is not a finite number; valid: {form}"),
                            )
                        })
                })
                .collect::<Result<_>>()?;
            if !want.contains(&v.len()) {
                return Err(Error::param(
                    "motion",
                    format!("'{s}': {} numbers; valid: {form}", v.len()),
                ));
            }
            Ok(v)
        };
        match kind {
            "none" if args.is_none() => Ok(MotionSpec::None),
            "linear" => {
                let v = numbers(&[1, 2], "linear:TOTAL or linear:DROW,DCOL (pixels)")?;
                let (drow, dcol) = if v.len() == 1 {
                    (v[0], v[0])
                } else {
                    (v[0], v[1])
                };
                Ok(MotionSpec::Linear { drow, dcol })
            }
            "circular" => {
                let v = numbers(&[2], "circular:RADIUS,DEGREES with RADIUS >= 0 pixels")?;
                if v[0] < 0.0 {
                    return Err(Error::param(
                        "motion",
                        format!("'{s}': radius {} < 0; valid: RADIUS >= 0 pixels", v[0]),
                    ));
                }
                Ok(MotionSpec::Circular {
                    radius: v[0],
                    degrees: v[1],
                })
            }
            "path" => match args.map(str::trim) {
                Some(file) if !file.is_empty() => {
                    Ok(MotionSpec::Path(read_path_csv(&PathBuf::from(file))?))
                }
                _ => Err(Error::param(
                    "motion",
                    format!("'{s}': no file; valid: path:FILE.csv"),
                )),
            },
            "shake" => {
                let v = numbers(
                    &[1, 2],
                    "shake:SIGMA or shake:SIGMA,SEED, SIGMA >= 0 pixels, SEED a whole number",
                )?;
                if v[0] < 0.0 {
                    return Err(Error::param(
                        "motion",
                        format!("'{s}': sigma {} < 0; valid: SIGMA >= 0 pixels", v[0]),
                    ));
                }
                let seed = match v.get(1) {
                    None => 0,
                    Some(&x) if x >= 0.0 && x.fract() == 0.0 && x < 2f64.powi(53) => x as u64,
                    Some(x) => {
                        return Err(Error::param(
                            "motion",
                            format!("'{s}': seed {x}; valid: a whole number 0 to 2^53"),
                        ));
                    }
                };
                Ok(MotionSpec::Shake { sigma: v[0], seed })
            }
            "rotation" => {
                let v = numbers(&[1], "rotation:DEGREES")?;
                Ok(MotionSpec::Rotation { degrees: v[0] })
            }
            "object" => {
                let form = "object:ROW,COL,ROWS,COLS,DROW,DCOL (1-based rectangle of the sensor, then its total shift in pixels)";
                let v = numbers(&[6], form)?;
                let whole = |x: f64| x >= 1.0 && x.fract() == 0.0 && x < 1e9;
                if !v[..4].iter().all(|&x| whole(x)) {
                    return Err(Error::param(
                        "motion",
                        format!(
                            "'{s}': ROW, COL, ROWS, COLS must be whole numbers >= 1; valid: {form}"
                        ),
                    ));
                }
                Ok(MotionSpec::Object {
                    rect: Window {
                        row: v[0] as usize,
                        col: v[1] as usize,
                        rows: v[2] as usize,
                        cols: v[3] as usize,
                    },
                    drow: v[4],
                    dcol: v[5],
                })
            }
            _ => Err(Error::Unknown {
                what: "motion",
                name: s.to_string(),
                valid: VALID_MOTIONS.to_string(),
            }),
        }
    }
}

/// The longest motion path file we read, bytes (far more than one line per
/// capture for [`crate::stack::MAX_CAPTURES`] captures needs).
const MAX_PATH_CSV_BYTES: u64 = 64 << 20;

/// Reads a motion path: one `drow,dcol` line per capture (pixels), blank lines
/// ignored, the first line may be a header (any line whose fields are not
/// numbers).
pub fn read_path_csv(path: &Path) -> Result<Vec<[f64; 2]>> {
    let text = crate::io::read_capped_text(path, MAX_PATH_CSV_BYTES, "a motion path CSV")?;
    let mut out = Vec::new();
    let mut seen_line = false;
    for (n, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() {
            continue;
        }
        let first = !seen_line;
        seen_line = true;
        let fields: Vec<&str> = line.split(',').map(str::trim).collect();
        let nums: Vec<Option<f64>> = fields
            .iter()
            .map(|f| f.parse::<f64>().ok().filter(|x| x.is_finite()))
            .collect();
        if first && nums.iter().all(Option::is_none) {
            continue; // header
        }
        match nums.as_slice() {
            [Some(r), Some(c)] => out.push([*r, *c]),
            _ => {
                return Err(Error::format(
                    path,
                    format!(
                        "line {}: '{line}'; valid: two finite numbers 'drow,dcol' per line (a header line allowed first)",
                        n + 1
                    ),
                ));
            }
        }
    }
    if out.is_empty() {
        return Err(Error::format(
            path,
            "no positions; valid: one 'drow,dcol' line per capture",
        ));
    }
    Ok(out)
}

/// MATLAB's `round`: half away from zero (Rust's `f64::round` does the same).
fn matlab_round(x: f64) -> f64 {
    x.round()
}

/// `createPositionsLin` for one axis: `round(0:step:total)` with `step =
/// total / N`, first `N` entries, i.e. `round(k * total / N)` for `k = 0..N`.
/// `k * total` is computed first, so for integer totals the quotient is the
/// correctly rounded `k * total / N` and exact halves (e.g. `0.5` for 16
/// captures and 4 px) round away from zero as in MATLAB. A total of 0 gives
/// zeros (MATLAB itself would fail: `0:Inf:0` has one entry).
fn linear_axis(total: f64, captures: usize, k: usize) -> f64 {
    matlab_round(k as f64 * total / captures as f64)
}

/// One position per capture (`captures` of them) for the paper's model, where
/// the scene stands still during each capture at its start (see the module
/// docs); `linear` is `createPositionsLin` (whole pixels), the others exact.
/// A `path` must have exactly `captures` rows.
pub fn positions(spec: &MotionSpec, captures: usize) -> Result<Vec<[f64; 2]>> {
    check_captures(captures)?;
    match spec {
        MotionSpec::Linear { drow, dcol } => Ok((0..captures)
            .map(|k| {
                [
                    linear_axis(*drow, captures, k),
                    linear_axis(*dcol, captures, k),
                ]
            })
            .collect()),
        _ => sub_positions(spec, captures, 1),
    }
}

/// The continuous path sampled `substeps` times per capture, capture-major
/// (`captures * substeps` positions): capture `k` uses entries `k * substeps ..
/// (k + 1) * substeps` at times `t = k + j / substeps`. With `substeps = 1`
/// this is [`positions`].
pub fn sub_positions(spec: &MotionSpec, captures: usize, substeps: usize) -> Result<Vec<[f64; 2]>> {
    check_captures(captures)?;
    if substeps == 0 {
        return Err(Error::param("substeps", "0; valid: 1 or more"));
    }
    if matches!(
        spec,
        MotionSpec::Rotation { .. } | MotionSpec::Object { .. }
    ) {
        return Err(Error::param(
            "motion",
            "rotation and object motions are not translations of the whole scene; use sample_motion",
        ));
    }
    if substeps == 1 && matches!(spec, MotionSpec::Linear { .. }) {
        return positions(spec, captures);
    }
    if let MotionSpec::Path(p) = spec
        && p.len() != captures
    {
        return Err(Error::param(
            "motion",
            format!(
                "the path has {} positions but there are {captures} captures; valid: one 'drow,dcol' line per capture",
                p.len()
            ),
        ));
    }
    let n = captures as f64;
    let walk = match spec {
        MotionSpec::Shake { sigma, seed } => shake_walk(*sigma, *seed, captures),
        _ => Vec::new(),
    };
    let at = |t: f64| -> [f64; 2] {
        match spec {
            MotionSpec::None => [0.0, 0.0],
            MotionSpec::Linear { drow, dcol } => [drow * t / n, dcol * t / n],
            MotionSpec::Circular { radius, degrees } => {
                let theta = degrees.to_radians() * t / n;
                [radius * (1.0 - theta.cos()), radius * theta.sin()]
            }
            MotionSpec::Path(p) => interpolate(p, t),
            MotionSpec::Shake { .. } => interpolate(&walk, t),
            // Refused above.
            MotionSpec::Rotation { .. } | MotionSpec::Object { .. } => [0.0, 0.0],
        }
    };
    let k_sub = substeps as f64;
    Ok((0..captures)
        .flat_map(|k| (0..substeps).map(move |j| k as f64 + j as f64 / k_sub))
        .map(at)
        .collect())
}

/// The mean position of each capture from `captures * substeps` sub-positions.
pub fn mean_positions(sub: &[[f64; 2]], substeps: usize) -> Vec<[f64; 2]> {
    sub.chunks(substeps.max(1))
        .map(|c| {
            let n = c.len() as f64;
            let s = c
                .iter()
                .fold([0.0, 0.0], |acc, p| [acc[0] + p[0], acc[1] + p[1]]);
            [s[0] / n, s[1] / n]
        })
        .collect()
}

fn check_captures(captures: usize) -> Result<()> {
    if captures == 0 {
        Err(Error::param("captures", "0; valid: 1 or more"))
    } else {
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn axis(p: &[[f64; 2]], a: usize) -> Vec<f64> {
        p.iter().map(|x| x[a]).collect()
    }

    #[test]
    fn create_positions_lin_16_4() {
        let p = positions(&MotionSpec::parse("linear:4,4").unwrap(), 16).unwrap();
        let want = [
            0., 0., 1., 1., 1., 1., 2., 2., 2., 2., 3., 3., 3., 3., 4., 4.,
        ];
        assert_eq!(axis(&p, 0), want);
        assert_eq!(axis(&p, 1), want);
        assert_eq!(
            MotionSpec::parse("linear:4").unwrap(),
            MotionSpec::parse("linear:4,4").unwrap()
        );
    }

    #[test]
    fn create_positions_lin_generalized() {
        // 3 px over 16: k * 0.1875 = 0, .19, .38, .56, .75, .94, 1.13, 1.31, 1.5, ...
        let p = positions(
            &MotionSpec::Linear {
                drow: 3.0,
                dcol: -4.0,
            },
            16,
        )
        .unwrap();
        assert_eq!(
            axis(&p, 0),
            [
                0., 0., 0., 1., 1., 1., 1., 1., 2., 2., 2., 2., 2., 2., 3., 3.
            ]
        );
        // Negative totals round half away from zero, like MATLAB: -0.5 -> -1.
        assert_eq!(
            axis(&p, 1),
            [
                0., 0., -1., -1., -1., -1., -2., -2., -2., -2., -3., -3., -3., -3., -4., -4.
            ]
        );
        // Non-integer total: 2.5 over 4 captures -> round(0, .625, 1.25, 1.875).
        let p = positions(
            &MotionSpec::Linear {
                drow: 2.5,
                dcol: 0.0,
            },
            4,
        )
        .unwrap();
        assert_eq!(axis(&p, 0), [0., 1., 1., 2.]);
        assert_eq!(axis(&p, 1), [0., 0., 0., 0.]);
    }

    #[test]
    fn substeps_sample_the_continuous_path() {
        let lin = MotionSpec::Linear {
            drow: 4.0,
            dcol: 8.0,
        };
        let s = sub_positions(&lin, 4, 2).unwrap();
        assert_eq!(s.len(), 8);
        // v = (1, 2) per capture; times 0, .5, 1, 1.5, ...
        assert_eq!(s[0], [0.0, 0.0]);
        assert_eq!(s[1], [0.5, 1.0]);
        assert_eq!(s[7], [3.5, 7.0]);
        let m = mean_positions(&s, 2);
        assert_eq!(m, vec![[0.25, 0.5], [1.25, 2.5], [2.25, 4.5], [3.25, 6.5]]);
        assert_eq!(
            sub_positions(&lin, 4, 1).unwrap(),
            positions(&lin, 4).unwrap()
        );
        let path = MotionSpec::Path(vec![[0.0, 0.0], [1.0, 2.0], [3.0, 2.0]]);
        let s = sub_positions(&path, 3, 2).unwrap();
        assert_eq!(
            s,
            vec![
                [0.0, 0.0],
                [0.5, 1.0],
                [1.0, 2.0],
                [2.0, 2.0],
                [3.0, 2.0],
                [4.0, 2.0]
            ]
        );
        assert!(sub_positions(&path, 4, 1).is_err());
        assert!(sub_positions(&MotionSpec::None, 3, 0).is_err());
        assert!(positions(&MotionSpec::None, 0).is_err());
    }

    #[test]
    fn circular_starts_at_origin_on_a_circle() {
        let spec = MotionSpec::parse("circular:5,360").unwrap();
        let p = positions(&spec, 8).unwrap();
        assert_eq!(p[0], [0.0, 0.0]);
        for q in &p {
            let d = ((q[0] - 5.0).powi(2) + q[1].powi(2)).sqrt();
            assert!((d - 5.0).abs() < 1e-12);
        }
        // After a quarter of the exposure (90 degrees): (R, R), right then down.
        assert!((p[2][0] - 5.0).abs() < 1e-12 && (p[2][1] - 5.0).abs() < 1e-12);
        // Half way: the far side of the circle.
        assert!((p[4][0] - 10.0).abs() < 1e-12 && p[4][1].abs() < 1e-12);
    }

    #[test]
    fn parse_errors() {
        assert_eq!(MotionSpec::parse("none").unwrap(), MotionSpec::None);
        for bad in [
            "linear:a,b",
            "linear:1,2,3",
            "linear:",
            "circular:-1,90",
            "circular:3",
            "linear:inf,1",
            "path:",
        ] {
            assert!(
                matches!(
                    MotionSpec::parse(bad),
                    Err(Error::InvalidParameter { name: "motion", .. })
                ),
                "{bad}"
            );
        }
        for bad in ["spiral:3", "none:1", "", "lin:1,1"] {
            match MotionSpec::parse(bad) {
                Err(Error::Unknown {
                    what: "motion",
                    valid,
                    ..
                }) => {
                    assert!(valid.contains("circular:RADIUS,DEGREES"))
                }
                other => panic!("{bad}: {other:?}"),
            }
        }
        assert!(matches!(
            MotionSpec::parse("path:/nonexistent/x.csv"),
            Err(Error::Io { .. })
        ));
    }

    #[test]
    fn path_csv() {
        let dir = tempfile::tempdir().unwrap();
        let f = dir.path().join("p.csv");
        std::fs::write(&f, "drow,dcol\n0,0\n\n0.5, -1\n1,2\n").unwrap();
        let spec = MotionSpec::parse(&format!("path:{}", f.display())).unwrap();
        assert_eq!(
            spec,
            MotionSpec::Path(vec![[0.0, 0.0], [0.5, -1.0], [1.0, 2.0]])
        );
        assert_eq!(positions(&spec, 3).unwrap().len(), 3);
        let e = positions(&spec, 4).unwrap_err().to_string();
        assert!(e.contains("3 positions") && e.contains("4 captures"), "{e}");
        for bad in [
            "0,0\n1\n",
            "0,0\nx,1\n",
            "0,0,0\n",
            "drow,dcol\n",
            "a,b\nc,d\n",
        ] {
            std::fs::write(&f, bad).unwrap();
            assert!(
                matches!(read_path_csv(&f), Err(Error::Format { .. })),
                "{bad:?}"
            );
        }
    }
}
