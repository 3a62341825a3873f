//! Motion estimation from the capture stack (the paper's section II, "the
//! camera simulator ... differential images ... block based motion
//! estimation", appendix `calculateDifferentialImages`, `calculateMVFpix`,
//! `FindV`, `realMVF`).
//!
//! The cumulative reads `Q_k` of a multi-capture sensor grow brighter and more
//! blurred with `k`, so motion is estimated on the *differential images*
//! `dQ_k = Q_{k+1} - Q_k` ([`differential_images`]), each one capture of
//! constant small blur and brightness (and high noise). A [`MotionField`] holds
//! one displacement per pixel per capture interval.
//!
//! - [`blockmatch`]: the paper's block matcher, exactly (`calculateMVFpix` +
//!   `FindV`), with its noise penalty `lambda` ([`blockmatch::paper_lambda`]);
//! - [`oracle`]: "perfect motion vectors" from the simulator's known motion
//!   (`realMVF`, and a cleaner whole-sensor variant).
//!
//! # Sign convention
//!
//! As everywhere in the crate (see [`crate::stack`]): a vector `(drow, dcol)`
//! is the displacement of the *scene on the sensor* in pixels, positive = scene
//! content moves down / right.

pub mod auto;
pub mod blockmatch;
pub mod oracle;

use ndarray::{Array3, Array4, ArrayView3, ArrayView4, Axis, s};

use crate::error::{Error, Result};

/// Differential images of a cumulative stack (`calculateDifferentialImages`).
///
/// `q` is `(N + 1, rows, cols)` with frame 0 the reset read (after CDS: zero);
/// the result is `(N, rows, cols)` with `dQ[0] = Q[1]` and
/// `dQ[k] = Q[k + 1] - Q[k]` for `k >= 1`: `dQ[k]` is the charge of capture
/// `k + 1` alone. (The original sets `dQ(:,:,1) = Q(:,:,2)`, ignoring the reset
/// frame, which after CDS is exactly zero; so do we.) A stack with a single
/// frame gives an empty result.
pub fn differential_images(q: ArrayView3<f64>) -> Array3<f64> {
    let (frames, rows, cols) = q.dim();
    let n = frames.saturating_sub(1);
    let mut dq = Array3::<f64>::zeros((n, rows, cols));
    if n == 0 {
        return dq;
    }
    dq.index_axis_mut(Axis(0), 0)
        .assign(&q.index_axis(Axis(0), 1));
    for k in 1..n {
        let mut out = dq.index_axis_mut(Axis(0), k);
        out.assign(&q.index_axis(Axis(0), k + 1));
        out -= &q.index_axis(Axis(0), k);
    }
    dq
}

/// A motion field: one displacement vector per pixel per capture interval.
///
/// The vectors are stored in an `Array4<f32>` of shape `(N - 1, rows, cols, 2)`
/// for a stack of `N` captures:
///
/// - `[t, r, c, 0]` is the row displacement `drow` and `[t, r, c, 1]` the column
///   displacement `dcol` of the scene between capture `t + 1` and capture
///   `t + 2` (1-based captures; equivalently between differential frames
///   `dQ[t]` and `dQ[t + 1]`, see [`differential_images`]);
/// - the vector is stored at the pixel `(r, c)` where the content is *after*
///   the move, i.e. in `dQ[t + 1]` (the paper's `calculateMVFpix` stores the
///   vector of the block centred at `(r, c)` of the current frame `t + 1`;
///   `realMVF` stores it over the patch at its position after the move);
/// - sign: positive `drow` = scene moves down (to larger rows), positive
///   `dcol` = right (the crate's convention, [`crate::stack`]): the content at
///   `(r, c)` in `dQ[t + 1]` was at `(r - drow, c - dcol)` in `dQ[t]`.
///
/// The paper's estimators produce whole pixels; the storage is `f32` so that
/// sub-pixel estimators can use the same type.
#[derive(Debug, Clone, PartialEq)]
pub struct MotionField {
    vectors: Array4<f32>,
}

impl MotionField {
    /// A field of zero vectors for `intervals` capture intervals (`N - 1`).
    pub fn zeros(intervals: usize, rows: usize, cols: usize) -> Self {
        MotionField {
            vectors: Array4::zeros((intervals, rows, cols, 2)),
        }
    }

    /// Wraps an array of shape `(intervals, rows, cols, 2)`, checking that the
    /// last axis has length 2 and that every value is finite.
    pub fn from_array(vectors: Array4<f32>) -> Result<Self> {
        let shape = vectors.dim();
        if shape.3 != 2 {
            return Err(Error::param(
                "motion field",
                format!("shape {shape:?}: the last axis must have length 2 (drow, dcol)"),
            ));
        }
        if let Some((idx, v)) = vectors.indexed_iter().find(|(_, v)| !v.is_finite()) {
            return Err(Error::param(
                "motion field",
                format!("value {v} at {idx:?}: every vector must be finite"),
            ));
        }
        Ok(MotionField { vectors })
    }

    /// Number of capture intervals (`N - 1`).
    pub fn intervals(&self) -> usize {
        self.vectors.dim().0
    }

    /// Rows of the sensor.
    pub fn rows(&self) -> usize {
        self.vectors.dim().1
    }

    /// Columns of the sensor.
    pub fn cols(&self) -> usize {
        self.vectors.dim().2
    }

    /// The vector `[drow, dcol]` of interval `t` stored at pixel `(r, c)`.
    /// Panics if out of range, like ndarray indexing.
    pub fn get(&self, t: usize, r: usize, c: usize) -> [f32; 2] {
        [self.vectors[[t, r, c, 0]], self.vectors[[t, r, c, 1]]]
    }

    /// Sets the vector of interval `t` at pixel `(r, c)`.
    /// Panics if out of range, like ndarray indexing.
    pub fn set(&mut self, t: usize, r: usize, c: usize, v: [f32; 2]) {
        self.vectors[[t, r, c, 0]] = v[0];
        self.vectors[[t, r, c, 1]] = v[1];
    }

    /// The raw array `(intervals, rows, cols, 2)`.
    pub fn vectors(&self) -> ArrayView4<'_, f32> {
        self.vectors.view()
    }

    /// Takes the raw array out.
    pub fn into_array(self) -> Array4<f32> {
        self.vectors
    }

    /// Fraction of vectors that are exactly zero (both components), over the
    /// pixels at distance `>= margin` from every border (the block matcher
    /// leaves a border of `hbs + sr` at zero; pass that to exclude it).
    pub fn zero_fraction(&self, margin: usize) -> f64 {
        let (t, rows, cols, _) = self.vectors.dim();
        if t == 0 || rows <= 2 * margin || cols <= 2 * margin {
            return 0.0;
        }
        let inner = self
            .vectors
            .slice(s![.., margin..rows - margin, margin..cols - margin, ..]);
        let total = t * (rows - 2 * margin) * (cols - 2 * margin);
        let zeros = inner
            .lanes(Axis(3))
            .into_iter()
            .filter(|v| v[0] == 0.0 && v[1] == 0.0)
            .count();
        zeros as f64 / total as f64
    }
}

/// Loading the original code's reference outputs (tests only).
#[cfg(test)]
pub(crate) mod reference {
    use std::path::PathBuf;

    use ndarray::{Array2, Array3, Array4};

    use super::MotionField;

    /// The two reference runs.
    pub const FOLDERS: [&str; 2] = ["cameraman_seed1", "checker_noisefree"];

    /// The reference folder `name` (`../shared/reference/NAME`); panics
    /// with a message naming it when it is absent. The tests that call it
    /// are `#[ignore = "needs ../shared/reference"]`: run them with
    /// `cargo test --workspace -- --ignored` where `../shared` exists.
    pub fn folder(name: &str) -> PathBuf {
        let dir = crate::shared_data::path("reference").join(name);
        assert!(
            dir.join("Q.npy").is_file(),
            "{}/Q.npy not found: the reference runs of the paper's code are incomplete",
            dir.display()
        );
        dir
    }

    /// A 2-D f64 array.
    pub fn a2(dir: &std::path::Path, file: &str) -> Array2<f64> {
        ndarray_npy::read_npy(dir.join(file)).expect(file)
    }

    /// A 3-D f64 array.
    pub fn a3(dir: &std::path::Path, file: &str) -> Array3<f64> {
        ndarray_npy::read_npy(dir.join(file)).expect(file)
    }

    /// A motion field stored as i8 `(T, rows, cols, 2)`.
    pub fn field(dir: &std::path::Path, file: &str) -> MotionField {
        let a: Array4<i8> = ndarray_npy::read_npy(dir.join(file)).expect(file);
        MotionField::from_array(a.mapv(f32::from)).unwrap()
    }

    /// The scene shift per capture.
    pub fn positions(dir: &std::path::Path) -> Vec<[f64; 2]> {
        let p = a2(dir, "positions.npy");
        p.outer_iter().map(|r| [r[0], r[1]]).collect()
    }

    /// A number from `params.txt`.
    pub fn param(dir: &std::path::Path, key: &str) -> f64 {
        let text = std::fs::read_to_string(dir.join("params.txt")).unwrap();
        text.lines()
            .find_map(|l| {
                let mut it = l.split_whitespace();
                (it.next() == Some(key)).then(|| it.next().unwrap().parse().unwrap())
            })
            .unwrap_or_else(|| panic!("{key} missing from params.txt"))
    }

    /// One line of a tracks file: 1-based start `(i, j)` and rows `(r, c, f)`.
    pub type RefTrack = ((usize, usize), Vec<[usize; 3]>);

    /// Tracks file: per line `i j nrows r1 c1 f1 ...` (1-based), as
    /// `((i, j), rows of (r, c, f))`, all 1-based.
    pub fn tracks(dir: &std::path::Path, file: &str) -> Vec<RefTrack> {
        let text = std::fs::read_to_string(dir.join(file)).unwrap();
        text.lines()
            .filter(|l| !l.trim().is_empty())
            .map(|l| {
                let v: Vec<usize> = l.split_whitespace().map(|x| x.parse().unwrap()).collect();
                let n = v[2];
                assert_eq!(v.len(), 3 + 3 * n, "line '{l}'");
                let rows = (0..n)
                    .map(|k| [v[3 + 3 * k], v[4 + 3 * k], v[5 + 3 * k]])
                    .collect();
                ((v[0], v[1]), rows)
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn differential_images_of_a_ramp() {
        // Q = [0, 1, 3, 6] at one pixel: captures of 1, 2, 3.
        let q = Array3::from_shape_vec((4, 1, 1), vec![0.0, 1.0, 3.0, 6.0]).unwrap();
        let dq = differential_images(q.view());
        assert_eq!(dq.into_raw_vec_and_offset().0, vec![1.0, 2.0, 3.0]);
    }

    #[test]
    #[ignore = "needs ../shared/reference"]
    fn differential_images_match_reference() {
        for name in reference::FOLDERS {
            let dir = reference::folder(name);
            let q = reference::a3(&dir, "Q.npy");
            let dq = reference::a3(&dir, "dQ.npy");
            assert_eq!(differential_images(q.view()), dq, "{name}");
        }
    }

    #[test]
    fn field_checks_shape_and_counts_zeros() {
        assert!(MotionField::from_array(Array4::zeros((1, 2, 2, 3))).is_err());
        let mut a = Array4::<f32>::zeros((1, 3, 3, 2));
        a[[0, 1, 1, 0]] = f32::NAN;
        assert!(MotionField::from_array(a).is_err());
        let mut f = MotionField::zeros(2, 3, 3);
        f.set(0, 1, 1, [1.0, 0.0]);
        assert_eq!(f.get(0, 1, 1), [1.0, 0.0]);
        assert_eq!(f.zero_fraction(1), 0.5);
        assert_eq!(f.zero_fraction(0), 17.0 / 18.0);
    }
}
