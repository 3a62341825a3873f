//! The paper's estimator, faithful mode (section II.2, equations 2.2.7-2.2.15;
//! appendix `blurFreeImConst`), and the whole paper pipeline
//! (`main.m`: differential images, `calculateMVFpix`, `convert`,
//! `qModifier`, `blurFreeImConst`) in [`paper_pipeline`].
//!
//! # What `blurFreeImConst` does
//!
//! Per pixel, from the averaged charges `modQ` (DV) and counts `num` of
//! [`crate::tracks::q_modifier`]:
//!
//! 1. `modQ / sensorGain` converts DV to electrons; the reset entry (index 0)
//!    is dropped from both.
//! 2. `nPix = nPix(find(nPix ~= 0)); qPix = qPix(find(nPix ~= 0));` — the
//!    second line runs on the *already filtered* `nPix`, which has no zeros
//!    left, so it keeps the **first** `count` entries of `qPix`, not those
//!    where `num` was non-zero. `qModifier`'s segments all fill a prefix
//!    `1..=len` of the relative frames, so `num` is non-increasing and its
//!    zeros trail: the two readings coincide on every input `q_modifier` can
//!    produce. We reproduce the original (first `count` entries).
//! 3. `I~_k = qPix_k / (k tau)` (2.2.8), `k = 1..s`, `s` = count.
//! 4. The listing is cut off here; the reference runs use (2.2.15) as printed,
//!    recursively: `b_1 = 1`, `I^_1 = I~_1`, and for `k = 2..s`, with the shot
//!    variance re-estimated from the running estimate,
//!    `sigma_u^2 = I^_{k-1} tau` (electrons),
//!    `b_k = k n_k/n_1 + k/(k-1) n_k/n_{k-1} b_{k-1}
//!    + k n_k sigma_u^2/(2 sigma_v^2) sum_{l<k} b_l/(l sqrt(n_l))`,
//!    `a_l = b_l / sum_{m<=k} b_m`, `I^_k = sum_{l<=k} a_l I~_l`.
//! 5. `im = (T-1) tau I^_s sensorGain` with `T - 1 = N` (DV at the full
//!    exposure), negatives set to 0.
//!
//! # Is (2.2.15) the optimum of (2.2.13)? (finding)
//!
//! **(2.2.13)** is the variance of `sum a_j I~_j` if the shot sums enter each
//! `Q~_k` scaled by `1/sqrt(n_k)` as in (2.2.7) *and* `V_k - V_0` are taken as
//! independent with variance `2 sigma_v^2`, i.e. the reset read `V_0` shared by
//! all reads of a ramp is dropped. Its minimum subject to `sum a = 1` is
//! `a = M^-1 1 / 1' M^-1 1` with
//! `M_lm = [sigma_u^2 min(l, m) / sqrt(n_l n_m) + delta_lm 2 sigma_v^2 / n_l] / (l m tau^2)`.
//! For `n_j = 1` everywhere, (2.2.15) gives exactly this minimum (weights
//! agree to 3e-16 at 10, 100 and 1000 e-/capture); for `sigma_u = 0` it
//! reduces to `a_j ~ j^2 n_j`, exact for any `n`. With unequal `n_j` its shot
//! term is only close (largest weight difference 7e-5 to 5e-3 for `n_1 = 2`,
//! up to 5e-2 for the 4,4 track below).
//!
//! **The true BLUE.** The data `qModifier` produces are averages of
//! independent ramps: a segment of length `L` at some pixel gives
//! `Q_j = sum_{l<=j} X_l + V_j - V_0`, `j = 1..L`, and `Q~_j` averages the
//! `n_j` segments with `L >= j`. Hence
//! `Cov(Q~_j, Q~_k) = n_max(j,k) / (n_j n_k) [sigma_u^2 min(j, k) + sigma_v^2 (1 + delta_jk)]`
//! (`sigma_u^2 = i tau`, electrons). The model (2.2.7) read literally has
//! `1/sqrt(n_j n_k)` in front instead, and the same shared-reset term
//! `sigma_v^2 (1 + delta_jk)`; both differ from (2.2.13). The BLUE is the
//! GLS on these cumulative sums: with `S = Cov(I~)`,
//! `a = S^-1 1 / 1' S^-1 1`, variance `1 / 1' S^-1 1`.
//!
//! Monte Carlo (test `paper_weights_vs_blue_monte_carlo`: N = 16, read noise
//! 60 e-, Poisson shot noise, 20000 trials per row, fixed seeds; standard
//! deviation of the estimate of `i tau` in e- per capture; the linear columns
//! are theory, confirmed by the Monte Carlo to 5 standard errors):
//!
//! | segments (n_j) | i tau | BLUE | min of (2.2.13) | (2.2.15), sigma_u known | (2.2.15) faithful, MC | var (2.2.15) / BLUE |
//! |---|---|---|---|---|---|---|
//! | one of 16 (n_j = 1) | 10 | 3.088 | 5.703 | 5.703 | 5.661 | 3.41 |
//! | | 100 | 3.984 | 6.022 | 6.022 | 6.062 | 2.29 |
//! | | 1000 | 8.745 | 9.378 | 9.378 | 9.356 | 1.15 |
//! | 16 and 1 (n_1 = 2) | 10 | 3.236 | 5.701 | 5.699 | 5.670 | 3.10 |
//! | | 100 | 4.116 | 6.033 | 6.019 | 6.030 | 2.14 |
//! | | 1000 | 8.846 | 9.409 | 9.378 | 9.330 | 1.12 |
//! | 2, 3, 3, 3, 1 (the 4,4 motion; n = 5, 4, 4) | 10 | 15.28 | 16.14 | 16.13 | 16.06 | 1.11 |
//! | | 100 | 15.58 | 16.40 | 16.36 | 16.35 | 1.10 |
//! | | 1000 | 18.29 | 18.86 | 18.63 | 18.71 | 1.04 |
//!
//! So (2.2.15) is (for `n_j = 1` exactly) the optimum of (2.2.13), but
//! (2.2.13) is not the variance of the data: it forgets that `V_0` is common
//! to every read of a ramp. The weights `a_j ~ j^2` fit a line through the
//! origin, so `-V_0` enters the estimate with weight `sum j / sum j^2`, while
//! the BLUE lets the intercept absorb it. The loss is largest where read noise
//! dominates: at 10 e-/capture a static pixel's variance is 3.4 times the
//! BLUE's, at 1000 e- 1.15 times. On the short segments of the paper's moving
//! tracks there is little to gain (at most 1.11 times). Re-estimating
//! `sigma_u^2` from the running estimate, as the faithful mode does, costs
//! nothing measurable against a known `sigma_u^2` (Monte Carlo s.d. within
//! 1 % of the known-`sigma_u` column), and its bias is at most 0.29 e-/capture
//! in these runs (2.5 standard errors; not significant at this sample size).
//! The faithful mode keeps (2.2.15) unchanged.

use ndarray::{Array2, Array3, ArrayView3, Axis};
use rayon::prelude::*;

use crate::error::{Error, Result};
use crate::motion::{MotionField, blockmatch, differential_images};
use crate::progress::Progress;
use crate::tracks::{self, Track};

/// The original's `blurFreeImConst(modQ, num, singleExpTime, sigma_v,
/// sensorGain)`: the photocurrent per pixel by the recursion (2.2.15) and the
/// image `N tau I^ sensorGain` in DV, negatives set to 0 (see the module
/// docs).
///
/// `modq` (DV) and `num` are `(N + 1, rows, cols)` from
/// [`tracks::q_modifier`]; `tau_s` is one capture's duration, `sigma_v_e` the
/// read noise in electrons, `sensor_gain_dv_per_e` the conversion gain in DV
/// per electron (the original's `sensorGain = convgain * q`; for a stack in DV
/// with `gain_e_per_dv`, `1 / gain_e_per_dv`).
///
/// Errors: shapes differ, fewer than 2 frames, non-positive `tau_s`,
/// `sigma_v_e` or gain, a pixel whose `num` is all zero (no data: the original
/// would fail indexing `I_tilda(1)`).
pub fn blur_free_im_const(
    modq: ArrayView3<f64>,
    num: ArrayView3<f64>,
    tau_s: f64,
    sigma_v_e: f64,
    sensor_gain_dv_per_e: f64,
) -> Result<Array2<f64>> {
    let (frames, rows, cols) = modq.dim();
    if num.dim() != modq.dim() {
        return Err(Error::param(
            "num",
            format!(
                "shape {:?} differs from modQ's {:?}: they must match",
                num.dim(),
                modq.dim()
            ),
        ));
    }
    if frames < 2 {
        return Err(Error::param(
            "modQ",
            format!("{frames} frames: need the reset entry plus at least one capture"),
        ));
    }
    for (name, v) in [
        ("tau_s", tau_s),
        ("read_noise_e", sigma_v_e),
        ("sensor gain", sensor_gain_dv_per_e),
    ] {
        if !(v.is_finite() && v > 0.0) {
            return Err(Error::param(
                name,
                format!("{v} (must be a finite number > 0)"),
            ));
        }
    }
    let n_captures = frames - 1;
    let mut image = Array2::<f64>::zeros((rows, cols));
    let empty = std::sync::atomic::AtomicUsize::new(usize::MAX);
    image
        .axis_iter_mut(Axis(0))
        .into_par_iter()
        .enumerate()
        .for_each(|(r, mut out)| {
            let mut q_pix = vec![0.0; n_captures];
            let mut n_pix = vec![0.0; n_captures];
            let mut b = vec![0.0; n_captures];
            for c in 0..cols {
                let mut count = 0;
                for k in 0..n_captures {
                    q_pix[k] = modq[[k + 1, r, c]] / sensor_gain_dv_per_e;
                    let n = num[[k + 1, r, c]];
                    if n != 0.0 {
                        n_pix[count] = n;
                        count += 1;
                    }
                }
                if count == 0 {
                    empty.fetch_min(r * cols + c, std::sync::atomic::Ordering::Relaxed);
                    continue;
                }
                // qPix = qPix(find(nPix ~= 0)) after nPix was filtered: the
                // first `count` entries.
                let i_hat =
                    paper_recursion(&q_pix[..count], &n_pix[..count], tau_s, sigma_v_e, &mut b);
                let im = n_captures as f64 * tau_s * i_hat * sensor_gain_dv_per_e;
                out[c] = if im < 0.0 { 0.0 } else { im };
            }
        });
    let first_empty = empty.into_inner();
    if first_empty != usize::MAX {
        return Err(Error::param(
            "num",
            format!(
                "pixel ({}, {}) has no averaged capture (num is all zero): every pixel needs at least one",
                first_empty / cols,
                first_empty % cols
            ),
        ));
    }
    Ok(image)
}

/// The recursion (2.2.15) with re-estimated shot variance, on one pixel's
/// averaged charges `q_e` (electrons, `q_e[k-1]` = `Q~_k`) and counts `n`:
/// returns `I^_s` in electrons per second. `b` is scratch of length >= s.
fn paper_recursion(q_e: &[f64], n: &[f64], tau_s: f64, sigma_v_e: f64, b: &mut [f64]) -> f64 {
    let s = q_e.len();
    let i_tilde = |k: usize| q_e[k - 1] / (tau_s * k as f64);
    b[0] = 1.0;
    let mut i_hat = i_tilde(1);
    let two_var_v = 2.0 * sigma_v_e * sigma_v_e;
    for k in 2..=s {
        let kf = k as f64;
        let sigma_u2 = i_hat * tau_s;
        let nk = n[k - 1];
        let mut shot_sum = 0.0;
        for l in 1..k {
            shot_sum += b[l - 1] / (l as f64 * n[l - 1].sqrt());
        }
        b[k - 1] = kf * nk / n[0]
            + kf / (kf - 1.0) * nk / n[k - 2] * b[k - 2]
            + kf * nk * sigma_u2 / two_var_v * shot_sum;
        let b_sum: f64 = b[..k].iter().sum();
        i_hat = (1..=k).map(|l| b[l - 1] / b_sum * i_tilde(l)).sum();
    }
    i_hat
}

/// How [`paper_pipeline`] gets its motion field.
#[derive(Debug, Clone)]
pub enum PaperMotion {
    /// The paper's block matcher ([`blockmatch::paper_block_match`]).
    BlockMatch {
        /// Half block size (the paper: 1, block 3x3).
        hbs: usize,
        /// Search range (the paper: 1).
        sr: usize,
        /// SSD penalty; the paper's is [`blockmatch::paper_lambda`].
        lambda: f64,
    },
    /// A given field, e.g. an oracle ([`crate::motion::oracle`]).
    Given(MotionField),
}

impl PaperMotion {
    /// The paper's matcher with its parameters (hbs = sr = 1, lambda from the
    /// read noise in electrons, as the original).
    pub fn paper(read_noise_e: f64) -> Self {
        PaperMotion::BlockMatch {
            hbs: 1,
            sr: 1,
            lambda: blockmatch::paper_lambda(read_noise_e, 1),
        }
    }
}

/// Everything the paper pipeline computes.
#[derive(Debug, Clone)]
pub struct PaperOutput {
    /// The motion field used.
    pub field: MotionField,
    /// The tracks (`convert`), row-major pixel order.
    pub tracks: Vec<Track>,
    /// Averaged charges (`qModifier`), DV, `(N + 1, rows, cols)`.
    pub modq: Array3<f64>,
    /// Averaging counts, `(N + 1, rows, cols)`.
    pub num: Array3<f64>,
    /// The image (`blurFreeImConst`), DV at the full exposure.
    pub image: Array2<f64>,
}

/// The whole faithful pipeline of the paper's `main.m` from the cumulative
/// stack `q_dv` (`(N + 1, rows, cols)`, DV, frame 0 the reset read after CDS):
/// motion field (estimated or given), tracks, averaging, estimate.
///
/// `tau_s`, `read_noise_e` and `sensor_gain_dv_per_e` as in
/// [`blur_free_im_const`]. Errors: a given field whose shape does not fit
/// the stack, and the errors of the stages.
pub fn paper_pipeline(
    q_dv: ArrayView3<f64>,
    motion: PaperMotion,
    tau_s: f64,
    read_noise_e: f64,
    sensor_gain_dv_per_e: f64,
    progress: &dyn Progress,
) -> Result<PaperOutput> {
    let (frames, rows, cols) = q_dv.dim();
    if frames < 3 {
        return Err(Error::param(
            "stack",
            format!("{frames} frames: need the reset read plus at least 2 captures"),
        ));
    }
    let field = match motion {
        PaperMotion::BlockMatch { hbs, sr, lambda } => {
            let dq = differential_images(q_dv);
            blockmatch::paper_block_match(dq.view(), hbs, sr, lambda, progress)?
        }
        PaperMotion::Given(field) => {
            let want = (frames - 2, rows, cols);
            let got = (field.intervals(), field.rows(), field.cols());
            if got != want {
                return Err(Error::param(
                    "motion field",
                    format!("(intervals, rows, cols) = {got:?}: the stack needs {want:?}"),
                ));
            }
            field
        }
    };
    let tracks = tracks::convert(&field);
    let (modq, num) = tracks::q_modifier(q_dv, &tracks)?;
    let image = blur_free_im_const(
        modq.view(),
        num.view(),
        tau_s,
        read_noise_e,
        sensor_gain_dv_per_e,
    )?;
    Ok(PaperOutput {
        field,
        tracks,
        modq,
        num,
        image,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::motion::{oracle, reference};
    use crate::progress::NoProgress;

    /// `std(x)` with N - 1 normalisation, as MATLAB's `std(x(:))`.
    fn std_n1(x: impl Iterator<Item = f64> + Clone) -> f64 {
        let n = x.clone().count() as f64;
        let mean = x.clone().sum::<f64>() / n;
        (x.map(|v| (v - mean) * (v - mean)).sum::<f64>() / (n - 1.0)).sqrt()
    }

    fn std_err(a: &Array2<f64>, truth: &Array2<f64>) -> f64 {
        std_n1(a.iter().zip(truth.iter()).map(|(a, t)| a - t))
    }

    fn assert_rel(got: f64, want: f64, tol: f64, what: &str) {
        let rel = (got - want).abs() / want.abs().max(1e-300);
        assert!(
            rel <= tol || (got - want).abs() <= 1e-12,
            "{what}: got {got}, want {want} (rel {rel:e})"
        );
    }

    #[test]
    #[ignore = "needs ../shared/reference"]
    fn images_and_table1_match_reference() {
        for name in reference::FOLDERS {
            let dir = reference::folder(name);
            let q = reference::a3(&dir, "Q.npy");
            let tau = reference::param(&dir, "dExpTime");
            let sigma = reference::param(&dir, "std_v");
            let gain = reference::param(&dir, "sensorGain");
            let off = reference::param(&dir, "off") as usize;
            let truth = reference::a2(&dir, "truth.npy");
            let positions = reference::positions(&dir);
            let orc = oracle::real_mvf(off, off, &positions, 100, 100).unwrap();
            for (kind, motion, std_key) in [
                ("paper", PaperMotion::paper(sigma), "stdEst"),
                ("oracle", PaperMotion::Given(orc), "stdPerf"),
            ] {
                let out = paper_pipeline(q.view(), motion, tau, sigma, gain, &NoProgress).unwrap();
                let want = reference::a2(&dir, &format!("image_{kind}_motion.npy"));
                // Relative error where the reference is non-zero, absolute
                // (against 1e-9) where it is 0 (clipped negatives).
                let (mut worst, mut exact) = (0.0f64, 0usize);
                for (g, w) in out.image.iter().zip(want.iter()) {
                    let err = if *w == 0.0 {
                        g.abs()
                    } else {
                        (g - w).abs() / w.abs()
                    };
                    worst = worst.max(err);
                    exact += usize::from(g == w);
                }
                eprintln!(
                    "{name} {kind}: worst relative image error {worst:e}, {exact} of 10000 bit-equal"
                );
                assert!(
                    worst <= 1e-9,
                    "{name} {kind}: worst relative error {worst:e}"
                );
                assert_rel(
                    std_err(&out.image, &truth),
                    reference::param(&dir, std_key),
                    1e-9,
                    std_key,
                );
            }
            let q1 = q.index_axis(Axis(0), 1).to_owned();
            let q16 = q.index_axis(Axis(0), 16).to_owned();
            assert_eq!(q1, reference::a2(&dir, "image_10ms.npy"));
            assert_eq!(q16, reference::a2(&dir, "image_160ms.npy"));
            assert_rel(
                std_err(&q1, &truth),
                reference::param(&dir, "std10"),
                1e-12,
                "std10",
            );
            assert_rel(
                std_err(&q16, &truth),
                reference::param(&dir, "std160"),
                1e-12,
                "std160",
            );
        }
    }
    #[test]
    fn noiseless_ramp_is_recovered_and_negatives_clip() {
        // 4 captures, gain 0.5 DV/e-, tau 0.01 s, 100 e- per capture at
        // pixel (0,0) and -10 e- at (0,1). Any weights summing to 1 give the
        // slope back exactly on a noiseless ramp.
        let (n, gain, tau) = (4, 0.5, 0.01);
        let mut modq = Array3::<f64>::zeros((n + 1, 1, 2));
        let mut num = Array3::<f64>::zeros((n + 1, 1, 2));
        for k in 1..=n {
            modq[[k, 0, 0]] = 100.0 * k as f64 * gain;
            modq[[k, 0, 1]] = -10.0 * k as f64 * gain;
            num[[k, 0, 0]] = 1.0;
            num[[k, 0, 1]] = 1.0;
        }
        let im = blur_free_im_const(modq.view(), num.view(), tau, 60.0, gain).unwrap();
        // N tau I gain = 4 x 100 e- x 0.5 DV/e- = 200 DV.
        assert!((im[[0, 0]] - 200.0).abs() < 1e-9, "{}", im[[0, 0]]);
        assert_eq!(im[[0, 1]], 0.0);
    }

    #[test]
    fn zero_counts_take_the_first_entries_like_the_original() {
        // num = [_, 1, 0, 1]: nPix keeps the two non-zero counts, and
        // qPix(find(nPix ~= 0)) then keeps qPix's FIRST two entries, i.e.
        // modQ[1] and modQ[2] (the latter has count 0), not modQ[1], modQ[3].
        let (tau, sigma, gain) = (0.01, 60.0, 1.0);
        let mut modq = Array3::<f64>::zeros((4, 1, 1));
        let mut num = Array3::<f64>::zeros((4, 1, 1));
        modq[[1, 0, 0]] = 100.0;
        modq[[2, 0, 0]] = 500.0;
        modq[[3, 0, 0]] = 300.0;
        num[[1, 0, 0]] = 1.0;
        num[[3, 0, 0]] = 1.0;
        let im = blur_free_im_const(modq.view(), num.view(), tau, sigma, gain).unwrap();
        let mut b = [0.0; 2];
        let want =
            3.0 * tau * paper_recursion(&[100.0, 500.0], &[1.0, 1.0], tau, sigma, &mut b) * gain;
        let other =
            3.0 * tau * paper_recursion(&[100.0, 300.0], &[1.0, 1.0], tau, sigma, &mut b) * gain;
        assert_eq!(im[[0, 0]], want);
        assert_ne!(want, other);
    }

    #[test]
    fn estimator_rejects_bad_input() {
        let modq = Array3::<f64>::zeros((3, 2, 2));
        let mut num = Array3::<f64>::ones((3, 2, 2));
        assert!(blur_free_im_const(modq.view(), num.view(), 0.0, 60.0, 1.0).is_err());
        assert!(blur_free_im_const(modq.view(), num.view(), 0.01, f64::NAN, 1.0).is_err());
        assert!(blur_free_im_const(modq.view(), num.view(), 0.01, 60.0, -1.0).is_err());
        let short = Array3::<f64>::ones((2, 2, 2));
        assert!(blur_free_im_const(modq.view(), short.view(), 0.01, 60.0, 1.0).is_err());
        num[[1, 1, 0]] = 0.0;
        num[[2, 1, 0]] = 0.0;
        let err = blur_free_im_const(modq.view(), num.view(), 0.01, 60.0, 1.0).unwrap_err();
        assert!(err.to_string().contains("(1, 0)"), "{err}");
        let q = Array3::<f64>::zeros((2, 4, 4));
        assert!(
            paper_pipeline(
                q.view(),
                PaperMotion::paper(60.0),
                0.01,
                60.0,
                1.0,
                &NoProgress
            )
            .is_err()
        );
        let q = Array3::<f64>::zeros((4, 4, 4));
        let wrong = MotionField::zeros(3, 4, 4);
        assert!(
            paper_pipeline(
                q.view(),
                PaperMotion::Given(wrong),
                0.01,
                60.0,
                1.0,
                &NoProgress
            )
            .is_err()
        );
    }

    // ---- Finding: (2.2.15) against the true minimum-variance weights ----

    /// Solves `A x = b` for a symmetric positive-definite `A` (Cholesky).
    fn spd_solve(a: &[Vec<f64>], b: &[f64]) -> Vec<f64> {
        let n = b.len();
        let mut l = vec![vec![0.0; n]; n];
        for i in 0..n {
            for j in 0..=i {
                let dot: f64 = l[i][..j].iter().zip(&l[j][..j]).map(|(x, y)| x * y).sum();
                let sum = a[i][j] - dot;
                if i == j {
                    assert!(sum > 0.0, "matrix not positive definite");
                    l[i][i] = sum.sqrt();
                } else {
                    l[i][j] = sum / l[j][j];
                }
            }
        }
        let mut y = vec![0.0; n];
        for i in 0..n {
            y[i] = (b[i] - (0..i).map(|k| l[i][k] * y[k]).sum::<f64>()) / l[i][i];
        }
        let mut x = vec![0.0; n];
        for i in (0..n).rev() {
            x[i] = (y[i] - (i + 1..n).map(|k| l[k][i] * x[k]).sum::<f64>()) / l[i][i];
        }
        x
    }

    /// Weights `a` minimising `a' S a` subject to `sum a = 1`: `S^-1 1 / 1' S^-1 1`.
    fn min_var_weights(s: &[Vec<f64>]) -> Vec<f64> {
        let x = spd_solve(s, &vec![1.0; s.len()]);
        let total: f64 = x.iter().sum();
        x.iter().map(|v| v / total).collect()
    }

    fn quad(a: &[f64], s: &[Vec<f64>]) -> f64 {
        (0..a.len())
            .map(|i| (0..a.len()).map(|j| a[i] * s[i][j] * a[j]).sum::<f64>())
            .sum()
    }

    /// (2.2.15) weights with a fixed, known shot variance (per capture units).
    fn paper_weights_known(n: &[f64], sigma_u2: f64, sigma_v2: f64) -> Vec<f64> {
        let s = n.len();
        let mut b = vec![0.0; s];
        b[0] = 1.0;
        for k in 2..=s {
            let kf = k as f64;
            let shot_sum: f64 = (1..k)
                .map(|l| b[l - 1] / (l as f64 * n[l - 1].sqrt()))
                .sum();
            b[k - 1] = kf * n[k - 1] / n[0]
                + kf / (kf - 1.0) * n[k - 1] / n[k - 2] * b[k - 2]
                + kf * n[k - 1] * sigma_u2 / (2.0 * sigma_v2) * shot_sum;
        }
        let total: f64 = b.iter().sum();
        b.iter().map(|v| v / total).collect()
    }

    /// Covariance of `I~_j = Q~_j / j` (electrons per capture) for the data
    /// `qModifier` really produces: independent ramp segments of lengths
    /// `lens` (each `Q_k = sum X + V_k - V_0`, own reads), averaged per
    /// relative frame. Segments with `L >= max(j, k)` share both entries:
    /// `Cov = n_max(j,k) / (n_j n_k) [mu min(j,k) + sigma_v^2 (1 + delta_jk)] / (j k)`.
    fn cov_physical(n: &[f64], mu: f64, sigma_v2: f64) -> Vec<Vec<f64>> {
        let s = n.len();
        (0..s)
            .map(|j| {
                (0..s)
                    .map(|k| {
                        let (jj, kk) = ((j + 1) as f64, (k + 1) as f64);
                        let ramp = mu * jj.min(kk) + sigma_v2 * (1.0 + f64::from(u8::from(j == k)));
                        n[j.max(k)] / (n[j] * n[k]) * ramp / (jj * kk)
                    })
                    .collect()
            })
            .collect()
    }

    /// The covariance of `I~` that (2.2.13) assumes: the model (2.2.7) with
    /// the shot sums scaled by `1/sqrt(n)` and `V_k - V_0` taken as
    /// independent of variance `2 sigma_v^2` (the shared reset read dropped).
    fn cov_2213(n: &[f64], mu: f64, sigma_v2: f64) -> Vec<Vec<f64>> {
        let s = n.len();
        (0..s)
            .map(|j| {
                (0..s)
                    .map(|k| {
                        let (jj, kk) = ((j + 1) as f64, (k + 1) as f64);
                        let read = if j == k { 2.0 * sigma_v2 / n[j] } else { 0.0 };
                        (mu * jj.min(kk) / (n[j] * n[k]).sqrt() + read) / (jj * kk)
                    })
                    .collect()
            })
            .collect()
    }

    /// Per-relative-frame counts of segments of lengths `lens`.
    fn counts(lens: &[usize]) -> Vec<f64> {
        let s = *lens.iter().max().unwrap();
        (1..=s)
            .map(|j| lens.iter().filter(|&&l| l >= j).count() as f64)
            .collect()
    }

    /// Sample mean, variance (N - 1) and the standard error of the variance
    /// (from the sample fourth central moment: `Var(s^2) ~ (m4 - s^4 (M-3)/(M-1)) / M`).
    fn moments(x: &[f64]) -> (f64, f64, f64) {
        let m = x.len() as f64;
        let mean = x.iter().sum::<f64>() / m;
        let var = x.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (m - 1.0);
        let m4 = x.iter().map(|v| (v - mean).powi(4)).sum::<f64>() / m;
        let var_se = ((m4 - var * var * (m - 3.0) / (m - 1.0)) / m).sqrt();
        (mean, var, var_se)
    }

    /// Monte Carlo of the paper's estimator against the true BLUE on the
    /// averaged data of `qModifier` (N = 16, read noise 60 e-). Prints the
    /// table quoted in the module docs and checks every linear estimator's
    /// Monte Carlo mean and variance against theory (5 standard errors; with
    /// M = 20000 trials the relative standard error of a variance is about
    /// sqrt(2 / M) = 1 %), and that the BLUE is never beaten in theory.
    #[test]
    fn paper_weights_vs_blue_monte_carlo() {
        use rand::{SeedableRng, rngs::StdRng};
        use rand_distr::{Distribution, Poisson, StandardNormal};
        let sigma_v = 60.0f64;
        let sigma_v2 = sigma_v * sigma_v;
        let tau = 0.01;
        let trials = 20_000;
        let cases: [(&str, Vec<usize>); 3] = [
            ("n_j = 1", vec![16]),
            ("n_1 = 2", vec![16, 1]),
            ("4,4 track", vec![2, 3, 3, 3, 1]),
        ];
        eprintln!(
            "case | mu e-/cap | sd: BLUE, min(2.2.13), (2.2.15) known su, (2.2.15) faithful [MC] | var ratio (2.2.15)/BLUE | max|a15 - a13| | faithful bias"
        );
        for (ci, (case, lens)) in cases.iter().enumerate() {
            let n = counts(lens);
            let s = n.len();
            for (li, mu) in [10.0f64, 100.0, 1000.0].into_iter().enumerate() {
                let cov = cov_physical(&n, mu, sigma_v2);
                let a_blue = min_var_weights(&cov);
                let a_13 = min_var_weights(&cov_2213(&n, mu, sigma_v2));
                let a_15 = paper_weights_known(&n, mu, sigma_v2);
                let weight_gap = a_15
                    .iter()
                    .zip(&a_13)
                    .map(|(x, y)| (x - y).abs())
                    .fold(0.0, f64::max);
                let theory = [quad(&a_blue, &cov), quad(&a_13, &cov), quad(&a_15, &cov)];
                assert!(
                    theory[0] <= theory[1] * (1.0 + 1e-12)
                        && theory[0] <= theory[2] * (1.0 + 1e-12)
                );
                // Monte Carlo, one seed per configuration.
                let mut rng = StdRng::seed_from_u64(0x5EED_0000 + (ci * 10 + li) as u64);
                let shot = Poisson::new(mu).unwrap();
                let mut est: [Vec<f64>; 4] = Default::default();
                let mut qsum = vec![0.0; s];
                let mut b = vec![0.0; s];
                for _ in 0..trials {
                    qsum.iter_mut().for_each(|v| *v = 0.0);
                    for &len in lens {
                        let v0: f64 = StandardNormal.sample(&mut rng);
                        let mut charge = 0.0;
                        for slot in qsum.iter_mut().take(len) {
                            charge += shot.sample(&mut rng);
                            let vk: f64 = StandardNormal.sample(&mut rng);
                            *slot += charge + sigma_v * (vk - v0);
                        }
                    }
                    let q_avg: Vec<f64> = (0..s).map(|j| qsum[j] / n[j]).collect();
                    let i_tilde: Vec<f64> = (0..s).map(|j| q_avg[j] / (j + 1) as f64).collect();
                    for (e, a) in est.iter_mut().zip([&a_blue, &a_13, &a_15]) {
                        e.push(a.iter().zip(&i_tilde).map(|(w, x)| w * x).sum());
                    }
                    est[3].push(paper_recursion(&q_avg, &n, tau, sigma_v, &mut b) * tau);
                }
                let m = trials as f64;
                let mut sd = [0.0; 4];
                for (k, e) in est.iter().enumerate() {
                    let (mean, var, var_se) = moments(e);
                    sd[k] = var.sqrt();
                    if k < 3 {
                        assert!(
                            (mean - mu).abs() < 5.0 * (theory[k] / m).sqrt(),
                            "{case} mu {mu} est {k}: biased mean {mean}"
                        );
                        assert!(
                            (var - theory[k]).abs() < 5.0 * var_se,
                            "{case} mu {mu} est {k}: var {var} vs theory {}",
                            theory[k]
                        );
                    }
                }
                let (faith_mean, _, _) = moments(&est[3]);
                eprintln!(
                    "{case} | {mu} | {:.3}, {:.3}, {:.3}, {:.3} | {:.4} (MC faithful {:.4}) | {weight_gap:.2e} | {:+.3}",
                    theory[0].sqrt(),
                    theory[1].sqrt(),
                    theory[2].sqrt(),
                    sd[3],
                    theory[2] / theory[0],
                    sd[3] * sd[3] / theory[0],
                    faith_mean - mu
                );
            }
        }
    }
}
