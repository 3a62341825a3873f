//! The paper's block matcher, exactly as its appendix code does it
//! (`calculateMVFpix` and `FindV`; section II, "block based motion
//! estimation, with a block size of 3 and search range of +/-1 minimizing the
//! sum of squared differences (SSD) ... we add this known value to the SSD
//! values of all search vectors that are not the zero vector").
//!
//! For each capture interval `t` (between differential frames `dQ[t]` and
//! `dQ[t + 1]`) and each pixel `(r, c)` at least `hbs + sr` from every border,
//! the block of side `2 hbs + 1` centred at `(r, c)` in the *current* frame
//! `dQ[t + 1]` is compared with the blocks centred at `(r + dr, c + dc)` of the
//! *previous* frame `dQ[t]`, `dr, dc` in `-sr..=sr`, by
//! `SSD(dr, dc) = sum (C - P)^2 + lambda (dr^2 + dc^2)`. The minimum wins; ties
//! go to the smallest `|(dr, dc)|`, then to the first in column-major order of
//! the SSD array (`dr` varies fastest), as MATLAB's `find` lists them. The
//! content at `(r, c)` now was at `(r + dr, c + dc)` before, so the scene moved
//! by `V = -(dr, dc)`: positive = down / right, the crate's convention. The
//! vector is stored at `(r, c)` of interval `t` (see
//! [`MotionField`]); border pixels keep `(0, 0)`.
//!
//! The SSD is summed in MATLAB's order (`sum(sum(...))`: down each block
//! column, then across the column sums) and the penalty added last, so ties
//! between equal integer SSDs resolve exactly as in the original.
//!
//! # The units of `lambda` (finding)
//!
//! [`paper_lambda`] is the original's `2 sqrt(2) sigma_v / (2 hbs + 1)` with
//! `sigma_v` the read noise in **electrons** (60 e-), i.e. 56.57, added to an
//! SSD of differential images in **DV^2**: the units do not match, and the
//! formula is not the noise SSD in either unit. At the reference runs' gain
//! (`sensorGain` = 0.0088 DV/e- for cameraman, 0.0083 for checker) the read
//! noise is `sigma = 60 x 0.0088 = 0.53 DV`. In the dark, with the 8-bit
//! floor quantizer applied after CDS (error variance 1/12 DV^2 per read), a
//! differential pixel is `dQ_k = Q_{k+1} - Q_k` and the zero-vector residual
//! `C - P = Q_{k+2} - 2 Q_{k+1} + Q_k` has variance
//! `6 sigma^2 + 6/12 = 1.67 + 0.5 = 2.17 DV^2` (the MA(1) read noise of
//! successive differentials makes it 6, not 4, sigma^2). The 3x3 noise SSD
//! therefore has mean `9 x 2.17 = 19.5 DV^2` and standard deviation about
//! `2.17 sqrt(18) = 9.2 DV^2`; measured on the cameraman reference over 15840
//! always-dark blocks: mean 19.54, s.d. 9.25 DV^2 (test
//! `lambda_finding_numbers`). The penalty 56.57 for an axis move is thus about
//! mean + 4 s.d. of the noise SSD, and 113.1 for a diagonal move about
//! mean + 10 s.d.: a strong prior for the zero vector. That the number is of
//! the right order at all is a coincidence of this gain: it scales with
//! `sigma_v` in electrons while the noise SSD scales with
//! `(sigma_v x gain)^2` (at 1 e-/DV the noise SSD would be ~195000 DV^2 and the
//! penalty negligible). The same formula in DV (`2 sqrt(2) 0.53 / 3 = 0.50`)
//! is below the 1-DV^2 spacing of integer SSDs and only breaks ties.
//!
//! How often the zero vector wins (interior pixels, 15 x 96 x 96 vectors):
//!
//! | run | mvf_paper zero | mvf_oracle zero | oracle moves found exactly | false moves |
//! |---|---|---|---|---|
//! | cameraman (noisy) | 94.3 % | 86.2 % | 13.9 % (2655 of 19044) | 628 |
//! | checker (noise-free) | 85.4 % | 86.2 % | 99.96 % | 1088 |
//! | cameraman, lambda 0.50 or 0 | 12.4 % | 86.2 % | 49.3 % | 102223 |
//!
//! So on the noisy cameraman the paper's matcher misses 86 % of the true moves
//! (the patch moves 4 times in 15 intervals; everything else of the oracle's
//! field is zero), while without the penalty noise makes three quarters of all
//! vectors spurious. A dimensionally sound penalty in DV^2 is a multiple of the
//! noise SSD's standard deviation, computed from `read_noise_e x gain`, the
//! quantizer and the running photocurrent; that belongs to the improved
//! matchers, not to this faithful one.

use ndarray::{ArrayView2, ArrayView3, Axis};
use rayon::prelude::*;

use super::MotionField;
use crate::error::{Error, Result};
use crate::progress::Progress;

/// The original's noise penalty `2 sqrt(2) sigma_v / (2 hbs + 1)`.
///
/// `read_noise_e` is the read noise in electrons, as the original passes it
/// (`std_v = 60`); the result is added unchanged to an SSD of differential
/// images in DV, which mixes units (see the module docs). Computed in the
/// original's order: `2 * sqrt(2) * sigma_v / (2 hbs + 1)`.
pub fn paper_lambda(read_noise_e: f64, hbs: usize) -> f64 {
    2.0 * 2f64.sqrt() * read_noise_e / (2 * hbs + 1) as f64
}

/// The original's `calculateMVFpix`: block matching of each differential frame
/// `dq[t + 1]` against the previous one `dq[t]` (see the module docs).
///
/// `dq` is `(N, rows, cols)` (from [`super::differential_images`]); the field
/// has `N - 1` intervals. `hbs` is the half block size (block `2 hbs + 1`),
/// `sr` the search range, `lambda` the penalty per squared pixel of
/// displacement (in the units of the SSD, whatever the caller's are; the
/// original uses [`paper_lambda`]). Rows are processed in parallel; the result
/// does not depend on the thread count.
///
/// Errors: fewer than 2 differential frames, a negative or non-finite
/// `lambda`, non-finite data.
pub fn paper_block_match(
    dq: ArrayView3<f64>,
    hbs: usize,
    sr: usize,
    lambda: f64,
    progress: &dyn Progress,
) -> Result<MotionField> {
    let (n, rows, cols) = dq.dim();
    if n < 2 {
        return Err(Error::param(
            "differential images",
            format!("{n} frames: block matching needs at least 2 (N >= 2 captures)"),
        ));
    }
    if !(lambda.is_finite() && lambda >= 0.0) {
        return Err(Error::param(
            "lambda",
            format!("{lambda} (must be a finite number >= 0)"),
        ));
    }
    if dq.iter().any(|v| !v.is_finite()) {
        return Err(Error::param(
            "differential images",
            "contain a non-finite value: every value must be finite".to_string(),
        ));
    }
    let intervals = n - 1;
    let mut field = MotionField::zeros(intervals, rows, cols);
    let marg = hbs + sr;
    progress.start("block matching (paper)", (intervals * rows) as u64);
    if rows > 2 * marg && cols > 2 * marg {
        for t in 0..intervals {
            let prev = dq.index_axis(Axis(0), t);
            let cur = dq.index_axis(Axis(0), t + 1);
            let mut out = field.vectors.index_axis_mut(Axis(0), t);
            out.axis_iter_mut(Axis(0))
                .into_par_iter()
                .enumerate()
                .for_each(|(r, mut row_out)| {
                    if r >= marg && r < rows - marg {
                        for c in marg..cols - marg {
                            let v = find_v(cur, prev, r, c, hbs, sr, lambda);
                            row_out[[c, 0]] = v[0];
                            row_out[[c, 1]] = v[1];
                        }
                    }
                    progress.inc(1);
                });
        }
    } else {
        progress.inc((intervals * rows) as u64);
    }
    progress.finish();
    Ok(field)
}

/// The original's `FindV` for the block centred at `(r, c)`: returns the scene
/// displacement `-(dr, dc)` of the best match. The caller guarantees that every
/// searched block lies inside the frames.
fn find_v(
    cur: ArrayView2<f64>,
    prev: ArrayView2<f64>,
    r: usize,
    c: usize,
    hbs: usize,
    sr: usize,
    lambda: f64,
) -> [f32; 2] {
    let sr_i = sr as isize;
    let mut best_ssd = f64::INFINITY;
    let mut best_d2 = isize::MAX;
    let mut best = (0isize, 0isize);
    // Column-major order of the SSD array: dc outer, dr inner (fastest).
    for dc in -sr_i..=sr_i {
        for dr in -sr_i..=sr_i {
            let pr = (r as isize + dr) as usize;
            let pc = (c as isize + dc) as usize;
            let mut total = 0.0;
            for bc in 0..=2 * hbs {
                let mut column = 0.0;
                for br in 0..=2 * hbs {
                    let d =
                        cur[[r + br - hbs, c + bc - hbs]] - prev[[pr + br - hbs, pc + bc - hbs]];
                    column += d * d;
                }
                total += column;
            }
            let d2 = dr * dr + dc * dc;
            let ssd = total + lambda * d2 as f64;
            // Minimum SSD; among equal SSDs the smallest distance; among
            // those the first visited (strict comparisons keep the first).
            if ssd < best_ssd || (ssd == best_ssd && d2 < best_d2) {
                best_ssd = ssd;
                best_d2 = d2;
                best = (dr, dc);
            }
        }
    }
    [-best.0 as f32, -best.1 as f32]
}

#[cfg(test)]
mod tests {
    use super::super::{differential_images, reference};
    use super::*;
    use crate::progress::NoProgress;
    use ndarray::Array3;

    #[test]
    fn lambda_is_the_original_value() {
        // params.txt: lambda 56.568542494923804
        assert_eq!(paper_lambda(60.0, 1), 56.568542494923804);
    }

    #[test]
    fn finds_a_known_shift_with_the_crate_sign() {
        // A bright dot moves from (4, 4) in dQ[0] to (5, 5) in dQ[1]: the
        // scene moved down-right by (1, 1).
        let mut dq = Array3::<f64>::zeros((2, 10, 10));
        dq[[0, 4, 4]] = 100.0;
        dq[[1, 5, 5]] = 100.0;
        let f = paper_block_match(dq.view(), 1, 1, 0.0, &NoProgress).unwrap();
        assert_eq!(f.get(0, 5, 5), [1.0, 1.0]);
        // Border rows/cols < hbs + sr stay zero.
        assert_eq!(f.get(0, 1, 1), [0.0, 0.0]);
    }

    #[test]
    fn ties_go_to_the_zero_vector_then_column_major() {
        // All-zero frames: every SSD equals its penalty 0 -> the zero vector.
        let dq = Array3::<f64>::zeros((2, 7, 7));
        let f = paper_block_match(dq.view(), 1, 1, 0.0, &NoProgress).unwrap();
        assert_eq!(f.zero_fraction(0), 1.0);
        // A vertical stripe that is invariant along rows: dr = -1, 0, 1 tie at
        // dc = 0 (when it does not move) -> zero; if it moves right by one, the
        // three dr tie at dc = -1, zero distance is not among them, the
        // smallest distance is dr = 0 -> V = (0, 1).
        let mut dq = Array3::<f64>::zeros((2, 7, 7));
        for r in 0..7 {
            dq[[0, r, 3]] = 10.0;
            dq[[1, r, 4]] = 10.0;
        }
        let f = paper_block_match(dq.view(), 1, 1, 0.0, &NoProgress).unwrap();
        assert_eq!(f.get(0, 3, 4), [0.0, 1.0]);
        // A uniform offset between frames: every candidate has the same SSD
        // (9 with lambda = 0), the zero vector is the closest and wins.
        let mut dq = Array3::<f64>::zeros((2, 7, 7));
        dq.index_axis_mut(Axis(0), 1).fill(1.0);
        let f = paper_block_match(dq.view(), 1, 1, 0.0, &NoProgress).unwrap();
        assert_eq!(f.zero_fraction(0), 1.0);
    }

    #[test]
    fn equal_distance_ties_take_the_first_in_column_major_order() {
        // Previous frame: dots at (2, 3) and (4, 3) of equal value; the current
        // block at (3, 3) holds the dot at its centre. Candidates dr = -1
        // (block centred at (2, 3)) and dr = +1 (at (4, 3)) both match exactly;
        // column-major order visits dr = -1 first -> V = -(-1, 0) = (1, 0).
        let mut dq = Array3::<f64>::zeros((2, 7, 7));
        dq[[0, 2, 3]] = 5.0;
        dq[[0, 4, 3]] = 5.0;
        dq[[1, 3, 3]] = 5.0;
        // (The other dot lies 2 rows away, outside each 3x3 candidate block;
        // the zero vector sees both dots and loses with SSD 75.)
        let f = paper_block_match(dq.view(), 1, 1, 0.0, &NoProgress).unwrap();
        assert_eq!(f.get(0, 3, 3), [1.0, 0.0]);
    }

    #[test]
    fn rejects_bad_input() {
        let dq = Array3::<f64>::zeros((1, 5, 5));
        assert!(paper_block_match(dq.view(), 1, 1, 1.0, &NoProgress).is_err());
        let dq = Array3::<f64>::zeros((2, 5, 5));
        assert!(paper_block_match(dq.view(), 1, 1, -1.0, &NoProgress).is_err());
        let mut dq = Array3::<f64>::zeros((2, 5, 5));
        dq[[1, 2, 2]] = f64::NAN;
        assert!(paper_block_match(dq.view(), 1, 1, 1.0, &NoProgress).is_err());
        // A sensor smaller than the margins gives an all-zero field.
        let dq = Array3::<f64>::zeros((2, 3, 3));
        let f = paper_block_match(dq.view(), 1, 1, 1.0, &NoProgress).unwrap();
        assert_eq!(f.zero_fraction(0), 1.0);
    }

    #[test]
    #[ignore = "needs ../shared/reference"]
    fn matches_reference_exactly() {
        for name in reference::FOLDERS {
            let dir = reference::folder(name);
            let q = reference::a3(&dir, "Q.npy");
            let dq = differential_images(q.view());
            let lambda = paper_lambda(reference::param(&dir, "std_v"), 1);
            assert_eq!(lambda, reference::param(&dir, "lambda"));
            let f = paper_block_match(dq.view(), 1, 1, lambda, &NoProgress).unwrap();
            let want = reference::field(&dir, "mvf_paper.npy");
            let diff = f
                .vectors()
                .iter()
                .zip(want.vectors().iter())
                .filter(|(a, b)| a != b)
                .count();
            assert_eq!(diff, 0, "{name}: {diff} components differ from mvf_paper");
        }
    }
    /// The numbers behind the module docs' lambda finding: the noise SSD of a
    /// 3x3 differential block in the dark, in DV^2, and how often the zero
    /// vector wins in the reference fields and with other penalties.
    #[test]
    #[ignore = "needs ../shared/reference"]
    fn lambda_finding_numbers() {
        for name in reference::FOLDERS {
            let dir = reference::folder(name);
            let q = reference::a3(&dir, "Q.npy");
            let dq = differential_images(q.view());
            let gain = reference::param(&dir, "sensorGain");
            let sigma_v = reference::param(&dir, "std_v");
            // Zero-vector SSD of 3x3 blocks in the always-dark top band (the
            // patch starts 16 rows down and moves down): rows 2..=12.
            let mut ssd = Vec::new();
            for t in 0..dq.dim().0 - 1 {
                for r in 2..=12 {
                    for c in 2..98 {
                        let mut total = 0.0;
                        for br in r - 1..=r + 1 {
                            for bc in c - 1..=c + 1 {
                                let d = dq[[t + 1, br, bc]] - dq[[t, br, bc]];
                                total += d * d;
                            }
                        }
                        ssd.push(total);
                    }
                }
            }
            let m = ssd.len() as f64;
            let mean = ssd.iter().sum::<f64>() / m;
            let sd = (ssd.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (m - 1.0)).sqrt();
            let paper = reference::field(&dir, "mvf_paper.npy");
            let orc = reference::field(&dir, "mvf_oracle.npy");
            // Interior only (the matcher leaves a border of 2 at zero).
            let (mut true_moves, mut found, mut false_moves) = (0usize, 0usize, 0usize);
            for t in 0..15 {
                for r in 2..98 {
                    for c in 2..98 {
                        let (p, o) = (paper.get(t, r, c), orc.get(t, r, c));
                        if o != [0.0, 0.0] {
                            true_moves += 1;
                            found += usize::from(p == o);
                        } else if p != [0.0, 0.0] {
                            false_moves += 1;
                        }
                    }
                }
            }
            eprintln!(
                "{name}: read noise {:.3} DV; dark 3x3 zero-vector SSD mean {mean:.3} sd {sd:.3} DV^2 ({} blocks); lambda {:.2}",
                sigma_v * gain,
                ssd.len(),
                paper_lambda(sigma_v, 1)
            );
            eprintln!(
                "  zero vectors (interior): mvf_paper {:.4}, mvf_oracle {:.4}; oracle moves {true_moves}, found exactly {found} ({:.4}); false moves {false_moves}",
                paper.zero_fraction(2),
                orc.zero_fraction(2),
                found as f64 / true_moves as f64
            );
            for lambda in [paper_lambda(sigma_v * gain, 1), 0.0] {
                let f = paper_block_match(dq.view(), 1, 1, lambda, &NoProgress).unwrap();
                let (mut hit, mut false_m) = (0usize, 0usize);
                for t in 0..15 {
                    for r in 2..98 {
                        for c in 2..98 {
                            let (p, o) = (f.get(t, r, c), orc.get(t, r, c));
                            if o != [0.0, 0.0] {
                                hit += usize::from(p == o);
                            } else if p != [0.0, 0.0] {
                                false_m += 1;
                            }
                        }
                    }
                }
                eprintln!(
                    "  lambda {lambda:.3}: zero fraction {:.4}, moves found {:.4}, false moves {false_m}",
                    f.zero_fraction(2),
                    hit as f64 / true_moves as f64
                );
            }
            // The paper's penalty is several times the whole noise SSD.
            assert!(paper_lambda(sigma_v, 1) > 2.0 * mean, "{name}");
            if name == "cameraman_seed1" {
                // With noise the penalty suppresses most true moves.
                assert!(paper.zero_fraction(2) > orc.zero_fraction(2) + 0.05);
                assert!((found as f64) < 0.5 * true_moves as f64);
            }
        }
    }
}
