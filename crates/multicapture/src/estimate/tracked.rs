//! The optimal tracked estimator: the best linear unbiased photocurrent of each
//! scene point from every capture along its track (issue 3 section 2, past the
//! paper's section II.2).
//!
//! A scene point seen at pixel `p` in capture 1 is, during capture `k`, at
//! `p + displacement[k-1, p]` (the crate's sign convention, `stack.rs`). The
//! charge it leaves during capture `k` is the increment `Q_k - Q_{k-1}` of the
//! pixel it covers then: every capture is used, none is dropped at a move
//! (the paper's `qModifier` drops the capture during which a move happened).
//!
//! # Fractional positions: [`Sampling`]
//!
//! At a fractional position the point's charge is drawn either from the
//! *nearest* pixel (the default) or as the *bilinear* blend of the (up to)
//! four pixels it covers. A pixel already integrates the scene over its
//! area: at offset `f` from the point it holds `(1 - f) A + f B` of the
//! point's own patch `A` and its neighbour `B`. Interpolating such pixels
//! blends a second time (`(1 - f)^2 A + 2 f (1 - f) B + f^2 C` in one
//! dimension): less noise (sum of squared weights below 1) but twice the
//! blur at every edge. Measured with `reproduce motion` (100x100, the
//! paper's sensor, seeds 1-2), nearest beats bilinear on every moving case
//! and scene but one: sub-pixel linear motion +2.7 to +4.1 dB, camera shake
//! +2.2 to +3.0 dB, rotation +1.8 to +4.1 dB, the bright highlight -0.1 to
//! +0.9 dB, the moving object +0.3 / +0.7 / -0.8 dB (dead-leaves / cameraman
//! / lena), static cases unchanged.
//!
//! # Noise of a track
//!
//! The increments of one pixel have independent shot noise and MA(1) read
//! noise (`stack.rs`): `Var(d_k) = mu + r_k + r_{k-1}`, `Cov(d_k, d_{k+1}) =
//! -r_k`, and increments of different pixels, or of one pixel at non-adjacent
//! captures, are independent. A track's sample `k` is `s_k = sum_j w_kj
//! d_k(pixel_j)`, so the track's covariance is tridiagonal too:
//!
//! ```text
//! Var(s_k)          = sum_j w_kj^2 (mu + r_k + r_{k-1})
//! Cov(s_k, s_{k+1}) = -r_k sum_j w_kj w_{k+1,j}     (pixels covered at both k and k+1)
//! ```
//!
//! With integer positions this is the issue's "every segment at one pixel is an
//! independent ramp with its own read-noise block": the off-diagonal vanishes
//! where the track changes pixel, and the chain splits into independent
//! segments. The estimate is the GLS mean of the samples, computed by one
//! O(N) forward sweep (`sweep`), with its variance `1 / (1' C^-1 1)`.
//!
//! # Shot-noise term
//!
//! The covariance depends on the photocurrent through the shot noise. As for
//! the per-pixel estimator ([`crate::estimate::ramp`]), a first pass with a
//! pilot shot variance gives weights, the second pass uses the first pass's
//! estimate; the variance reported is `1 / (1' C^-1 1)` at the final weights.
//!
//! # Jump test (occlusion, wrong vectors)
//!
//! With [`TrackedOptions::jump_sigma`] set, each sample is tested before it is
//! admitted against the estimate from the samples before it, with the
//! standardized one-step prediction residual of the chain: in the sweep's
//! innovations `y_k = s_k - l_k y_{k-1}` (mean `u_k mu`, variance `D_k`,
//! independent of earlier samples), `z_k = (y_k - u_k mu_{k-1}) / sqrt(D_k +
//! u_k^2 Var(mu_{k-1}))`. Where `|z_k|` exceeds the threshold the track ends
//! there: charge from another surface (an occluder, a wrong vector) is not
//! averaged in, unless the failure is a lone outlier: see `admit_samples`.
//! The test starts at the second sample (against the one-sample estimate),
//! so an occluder that arrives in capture 2 is caught; what the track keeps
//! is always its segment that contains capture 1 (the reference time).
//! This is the jump detection of ramp fitting for cosmic rays.
//!
//! # Fixed-pattern maps
//!
//! With a response map (PRNU) each sample is divided by the response of the
//! pixel it is read from, and its variance follows (the read noise over the
//! response squared, the shot noise over the response); a destructive
//! stack's dark-offset map (DSNU) is subtracted from its frames. See
//! [`crate::pixel_maps`].
//!
//! # Saturation
//!
//! A sample whose read is at or above [`crate::StackMeta::saturation_e`] is
//! dropped and the track goes on at its next pixel, so a bright moving point
//! whose charge is spread over several pixels is recovered above one pixel's
//! well (test `moving_highlight_recovered_above_one_pixels_well`). The cut is
//! a selection on the data: where a *static* pixel's ramp crosses the
//! threshold mid-exposure, its last kept read is conditioned on being below
//! it, which biases the estimate low by about 0.1 of its standard deviation
//! (measured: mean standardized error -0.12 +- 0.02 over 40 seeds of a
//! uniform 1500 e-/capture scene with an 8000 e- well).
//!
//! # Tracks that fail their fit
//!
//! [`own_ramp_where_track_fails`] (used on the local trajectories of
//! estimated motion) replaces a track whose goodness of fit is implausible,
//! also after correcting each sample for its nearest-pixel offset, by the
//! pixel's own ramp where that fits: a point given a moving object's
//! trajectory it is not part of runs over other surfaces in stretches too
//! short for the jump test.
//!
//! # The pixel's own ramp
//!
//! [`reconstruct_own_ramps`] is every pixel's own ramp up to its first jump
//! (the static estimate up to the first change of what the pixel sees), one
//! of the candidates [`crate::estimate::fallback`] combines the track with.

use ndarray::{Array2, ArrayView2, ArrayView3, ArrayView4, Axis};
use rayon::prelude::*;

use crate::error::{Error, Result};
use crate::estimate::Reconstruction;
use crate::estimate::ramp::{BLUE_PASSES, MIN_SHOT_VAR_E2};
use crate::progress::Progress;
use crate::stack::{CaptureStack, ReadMode};

/// Most pixels one sample can draw from (bilinear: 4).
const MAX_TAPS: usize = 4;
/// Positions closer than this to a whole pixel are treated as whole.
const WHOLE_PIXEL_EPS: f32 = 1e-4;

/// How a sample at a fractional position draws from the pixels (see the
/// module docs).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Sampling {
    /// The pixel nearest to the point's position.
    #[default]
    Nearest,
    /// The bilinear blend of the covered pixels, with the covariance of the
    /// pixels two samples share.
    Bilinear,
}

/// Options of [`reconstruct_tracked`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrackedOptions {
    /// How samples at fractional positions draw from the pixels.
    pub sampling: Sampling,
    /// End a track where a sample's standardized prediction residual exceeds
    /// this many standard deviations (`None`: keep every sample).
    pub jump_sigma: Option<f64>,
    /// Samples admitted before the jump test starts (default 1: the second
    /// sample is tested against the first). The residual is standardized
    /// with the variance of the estimate it is tested against, so its
    /// false-alarm rate does not depend on how many samples that estimate
    /// has; waiting longer only lets an occluder that arrives early (capture
    /// 2 or 3) into the average.
    pub jump_min_samples: usize,
}

impl Default for TrackedOptions {
    fn default() -> Self {
        TrackedOptions {
            sampling: Sampling::Nearest,
            jump_sigma: None,
            jump_min_samples: 1,
        }
    }
}

/// One sample of a track: the charge the point left during one capture.
#[derive(Debug, Clone, Copy, Default)]
pub(crate) struct Sample {
    /// Capture index, 1-based.
    pub(crate) capture: usize,
    /// Charge, electrons (weighted sum of the covered pixels' increments).
    pub(crate) value_e: f64,
    /// Covered pixels (flat index) and their weights.
    pub(crate) taps: [(usize, f32); MAX_TAPS],
    /// Number of used entries in `taps`.
    pub(crate) n_taps: usize,
    /// Sum of squared weights, each over the response of its pixel: the
    /// factor of the shot-noise variance (the sum of squared weights
    /// without a response map).
    pub(crate) w2: f64,
    /// Sum of squared weights: the factor of the read-noise variance (each
    /// weight includes its pixel's `1 / response`).
    pub(crate) w2_read: f64,
    /// Where the sample was read relative to the point's position, pixels
    /// (the nearest pixel's offset; 0 for bilinear samples).
    pub(crate) offset_px: [f32; 2],
    /// Variance (electrons^2) that correcting the sample for `offset_px`
    /// adds; 0 except in [`own_ramp_where_track_fails`]'s second test.
    pub(crate) position_var_e2: f64,
}

impl Sample {
    /// The sample of a point at a whole pixel (flat index `pixel`, of
    /// response `response`): that pixel's charge `value_e` (dark removed)
    /// alone, over its response.
    fn whole_pixel(capture: usize, pixel: usize, value_e: f64, response: f64) -> Sample {
        let mut taps = [(0usize, 0f32); MAX_TAPS];
        let w = 1.0 / response;
        taps[0] = (pixel, w as f32);
        Sample {
            capture,
            value_e: value_e * w,
            taps,
            n_taps: 1,
            w2: w,
            w2_read: w * w,
            offset_px: [0.0, 0.0],
            position_var_e2: 0.0,
        }
    }

    /// The sample's noise variance at `shot_e2` shot variance per unit
    /// weight, electrons^2: shot noise through the response-scaled weights,
    /// read noise through the plain ones.
    pub(crate) fn noise_var(&self, shot_e2: f64, noise: &TrackNoise) -> f64 {
        let read = noise.increment_read_var(self.capture);
        if self.w2 == self.w2_read {
            self.w2 * (shot_e2 + read)
        } else {
            self.w2 * shot_e2 + self.w2_read * read
        }
    }

    /// Sum over pixels covered by both samples of the product of weights.
    fn shared_weight(&self, other: &Sample) -> f64 {
        let mut s = 0.0;
        for &(p, w) in &self.taps[..self.n_taps] {
            for &(q, v) in &other.taps[..other.n_taps] {
                if p == q {
                    s += f64::from(w) * f64::from(v);
                }
            }
        }
        s
    }
}

/// Sufficient statistics of a tridiagonal chain for its common mean.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct ChainStats {
    /// `1' C^-1 1`.
    pub info: f64,
    /// `1' C^-1 s`.
    pub score: f64,
    /// `s' C^-1 s`.
    pub quad: f64,
    /// Samples used.
    pub len: usize,
    /// The shot variance per unit weight the sweep's covariance used,
    /// electrons^2 (the weights of the mean depend on it).
    pub shot_e2: f64,
}

impl ChainStats {
    /// The GLS mean `score / info` (0 when there is no information).
    pub fn mean(&self) -> f64 {
        if self.info > 0.0 {
            self.score / self.info
        } else {
            0.0
        }
    }

    /// Chi-square of the fit at the GLS mean: `quad - score^2 / info`.
    pub fn chi2(&self) -> f64 {
        if self.info > 0.0 {
            (self.quad - self.score * self.score / self.info).max(0.0)
        } else {
            0.0
        }
    }
}

/// The noise numbers a track's covariance needs, electrons^2.
#[derive(Debug, Clone, Copy)]
pub(crate) struct TrackNoise {
    /// Variance of reads 1..=N.
    pub(crate) read_var_e2: f64,
    /// Variance of the reset read.
    pub(crate) reset_var_e2: f64,
    /// Destructive mode: no read shared between captures.
    pub(crate) destructive: bool,
    /// Dark charge per capture, electrons (subtracted, and in the shot noise).
    pub(crate) dark_e: f64,
}

impl TrackNoise {
    /// Read-noise part of `Var(d_k)` of one pixel.
    pub(crate) fn increment_read_var(&self, capture: usize) -> f64 {
        if self.destructive {
            self.read_var_e2
        } else if capture == 1 {
            self.read_var_e2 + self.reset_var_e2
        } else {
            2.0 * self.read_var_e2
        }
    }
}

/// The chain's state after some samples: the statistics so far and what the
/// next LDL^T step needs (previous pivot, forward-solved data and ones, and
/// the previous sample).
#[derive(Clone, Copy, Default)]
struct Chain<'a> {
    st: ChainStats,
    d_prev: f64,
    y_prev: f64,
    u_prev: f64,
    prev: Option<&'a Sample>,
}

impl<'a> Chain<'a> {
    /// The LDL^T step for sample `s`: its pivot `d`, forward-solved datum `y`
    /// and forward-solved one `u` (innovation `y - u mu` has variance `d`).
    fn step(&self, s: &Sample, shot_e2: f64, noise: &TrackNoise) -> (f64, f64, f64) {
        let (d, y, u, _) = self.factors(s, shot_e2, noise);
        (d, y, u)
    }

    /// [`Chain::step`] with the step's multiplier `l` (`L[k, k-1]` of the
    /// LDL^T factors; 0 where the sample shares no read with the previous).
    fn factors(&self, s: &Sample, shot_e2: f64, noise: &TrackNoise) -> (f64, f64, f64, f64) {
        let diag = s.noise_var(shot_e2, noise) + s.position_var_e2;
        // Covariance with the previous sample: only through a read both use,
        // i.e. adjacent captures on a shared pixel (non-destructive).
        let off = match self.prev {
            Some(p) if !noise.destructive && p.capture + 1 == s.capture => {
                -noise.read_var_e2 * p.shared_weight(s)
            }
            _ => 0.0,
        };
        if off != 0.0 {
            let l = off / self.d_prev;
            (
                diag - l * off,
                s.value_e - l * self.y_prev,
                1.0 - l * self.u_prev,
                l,
            )
        } else {
            (diag, s.value_e, 1.0, 0.0)
        }
    }

    /// Admits sample `s` with its step `(d, y, u)`.
    fn push(&mut self, s: &'a Sample, (d, y, u): (f64, f64, f64)) {
        self.st.info += u * u / d;
        self.st.score += u * y / d;
        self.st.quad += y * y / d;
        self.st.len += 1;
        self.d_prev = d;
        self.y_prev = y;
        self.u_prev = u;
        self.prev = Some(s);
    }

    /// The standardized one-step prediction residual of a step against the
    /// estimate so far (`None` before there is one).
    fn residual(&self, (d, y, u): (f64, f64, f64)) -> Option<f64> {
        (self.st.info > 0.0).then(|| {
            let mu = self.st.score / self.st.info;
            (y - u * mu) / (d + u * u / self.st.info).sqrt()
        })
    }
}

/// One O(L) forward sweep (LDL^T of the tridiagonal covariance) over the
/// samples, for shot variance `shot_e2` per unit weight.
pub(crate) fn sweep(samples: &[Sample], shot_e2: f64, noise: &TrackNoise) -> ChainStats {
    let mut chain = Chain::default();
    for s in samples {
        let step = chain.step(s, shot_e2, noise);
        chain.push(s, step);
    }
    ChainStats {
        shot_e2,
        ..chain.st
    }
}

/// [`sweep`], keeping each step's LDL^T factors `[d, u, l]` (pivot,
/// forward-solved one, multiplier) in `factors` for [`weights_from_factors`].
pub(crate) fn sweep_factored(
    samples: &[Sample],
    shot_e2: f64,
    noise: &TrackNoise,
    factors: &mut Vec<[f64; 3]>,
) -> ChainStats {
    factors.clear();
    let mut chain = Chain::default();
    for s in samples {
        let (d, y, u, l) = chain.factors(s, shot_e2, noise);
        factors.push([d, u, l]);
        chain.push(s, (d, y, u));
    }
    ChainStats {
        shot_e2,
        ..chain.st
    }
}

/// The weights of a chain's GLS mean, `w = C^-1 1 / (1' C^-1 1)`, one per
/// sample into `w`, from the factors [`sweep_factored`] kept and the
/// information `info` it found: the back substitution `L^T x = D^-1 u`.
pub(crate) fn weights_from_factors(factors: &[[f64; 3]], info: f64, w: &mut Vec<f64>) {
    w.clear();
    w.resize(factors.len(), 0.0);
    let mut next: Option<(f64, f64)> = None; // (x_{k+1}, l_{k+1})
    for (k, &[d, u, l]) in factors.iter().enumerate().rev() {
        let x = u / d - next.map_or(0.0, |(x1, l1)| l1 * x1);
        w[k] = x / info;
        next = Some((x, l));
    }
}

/// The weights of a chain's GLS mean for the covariance [`sweep`] uses at
/// `shot_e2` (so `sum_k w_k s_k` is its mean and `sum_k w_k = 1`), one per
/// sample into `w`. `factors` is scratch.
#[cfg(test)]
pub(crate) fn gls_weights(
    samples: &[Sample],
    shot_e2: f64,
    noise: &TrackNoise,
    factors: &mut Vec<[f64; 3]>,
    w: &mut Vec<f64>,
) {
    let st = sweep_factored(samples, shot_e2, noise, factors);
    weights_from_factors(factors, st.info, w);
}

/// How many failures in a row, against one estimate from `k` samples, make
/// a jump ([`admit_samples`]). Residuals tested against the same estimate
/// share its error: with `k` equally weighted samples their correlation is
/// `1 / (k + 1)`, so two same-side 4-sigma failures have probability
/// 4.9e-7 at `k = 1` (correlation 1/2), 9.7e-8 at `k = 2`, 3.8e-8 at
/// `k = 3`, 2.9e-9 at `k = 15` (Gaussian orthant probabilities;
/// independent tails: 1.0e-9). A one-sample estimate therefore needs a
/// third failure (4.2e-8, the level of two failures at `k = 3`): else one
/// first sample that is a 4 to 5 sigma outlier ends its track at that
/// sample (seen: 1 pixel of the 30000 of `reproduce table1`'s lena over
/// seeds 1-3, 57 levels off). An occluder lasts: the extra sample costs it
/// nothing.
fn persistence_needed(k: usize) -> usize {
    if k <= 1 { 3 } else { 2 }
}

/// The jump test: copies into `kept` the samples to use. A sample whose
/// standardized residual exceeds `sigma` is a *jump* when the next sample
/// (the next two after a one-sample estimate: [`persistence_needed`]) also
/// exceeds it, on the same side, against the same estimate, or when the
/// track ends first: then the track ends before it (another surface covers the point, or the motion
/// is wrong from there on). A lone failure is an outlier: that sample alone
/// is dropped and the track goes on. Requiring persistence makes ending a
/// clean track a rare event (two tail events in a row) while a real change
/// of surface, which lasts, is still caught.
fn admit_samples(
    samples: &[Sample],
    shot_e2: f64,
    noise: &TrackNoise,
    sigma: f64,
    min_samples: usize,
    kept: &mut Vec<Sample>,
) {
    kept.clear();
    let mut chain = Chain::default();
    let mut i = 0;
    while i < samples.len() {
        let s = &samples[i];
        let step = chain.step(s, shot_e2, noise);
        if chain.st.len >= min_samples
            && let Some(z) = chain.residual(step)
            && z.abs() > sigma
        {
            // Test the next samples against the same estimate, each as if
            // the ones before it were skipped (then it has no common read
            // with the previous).
            let skipped = Chain {
                prev: None,
                ..chain
            };
            let later = &samples[i + 1..samples.len().min(i + persistence_needed(chain.st.len))];
            let persists = later.iter().all(|next| {
                skipped
                    .residual(skipped.step(next, shot_e2, noise))
                    .is_some_and(|z2| z2.abs() > sigma && z2.signum() == z.signum())
            });
            if persists {
                break;
            }
            i += 1;
            continue;
        }
        chain.push(s, step);
        kept.push(*s);
        i += 1;
    }
}

/// The shot variance per unit weight of a sample at photocurrent `mu_e`
/// (electrons per capture), dark charge included, floored as the per-pixel
/// estimator floors it.
pub(crate) fn shot_var_e2(mu_e: f64, noise: &TrackNoise) -> f64 {
    (mu_e.max(0.0) + noise.dark_e).max(MIN_SHOT_VAR_E2)
}

/// The final statistics of one track. A pilot sweep with data-independent
/// weights (shot variance = the dark term alone: the read-noise-optimal
/// weights, so the pilot is exactly unbiased); then, with the jump test on,
/// [`admit_samples`] at the pilot's shot variance (the test needs the shot
/// noise in its variance) decides which samples to keep, into `kept`, and a
/// new pilot is taken on them; then [`BLUE_PASSES`]` - 1` re-weighted sweeps
/// of the kept samples with the shot variance from the previous pass, as the per-pixel estimator does (see
/// [`crate::estimate::ramp`] for the bias study behind this).
#[inline(always)] // per pixel: inlined, as it was before it had two callers
pub(crate) fn estimate_track(
    samples: &[Sample],
    noise: &TrackNoise,
    opts: &TrackedOptions,
    kept: &mut Vec<Sample>,
) -> ChainStats {
    let pilot = pilot_sweep(samples, noise);
    estimate_track_from(samples, pilot, noise, opts, kept, None)
}

/// The pilot sweep of [`estimate_track`]: data-independent weights (shot
/// variance = the dark term alone).
pub(crate) fn pilot_sweep(samples: &[Sample], noise: &TrackNoise) -> ChainStats {
    sweep(samples, shot_var_e2(0.0, noise), noise)
}

/// [`estimate_track`] from its pilot sweep ([`pilot_sweep`] of `samples`,
/// which a caller may share between tests of the same samples), keeping
/// the final sweep's factors in `factors` when given ([`sweep_factored`]:
/// the estimate's weights without another sweep).
#[inline(always)]
pub(crate) fn estimate_track_from(
    samples: &[Sample],
    pilot: ChainStats,
    noise: &TrackNoise,
    opts: &TrackedOptions,
    kept: &mut Vec<Sample>,
    mut factors: Option<&mut Vec<[f64; 3]>>,
) -> ChainStats {
    if let Some(f) = factors.as_deref_mut() {
        f.clear();
    }
    if samples.is_empty() {
        return ChainStats::default();
    }
    let shot = |mu: f64| shot_var_e2(mu, noise);
    let (used, mut st): (&[Sample], ChainStats) = match opts.jump_sigma {
        Some(sigma) => {
            admit_samples(
                samples,
                shot(pilot.mean()),
                noise,
                sigma,
                opts.jump_min_samples,
                kept,
            );
            // A fresh pilot on the kept samples: data-independent weights
            // (the first pilot where the test kept every sample: `kept` is
            // then `samples`).
            let pilot = if kept.len() == samples.len() {
                pilot
            } else {
                sweep(kept, shot(0.0), noise)
            };
            (kept.as_slice(), pilot)
        }
        None => (samples, pilot),
    };
    const { assert!(BLUE_PASSES >= 2, "the final sweep is a re-weighted one") };
    for pass in 1..BLUE_PASSES {
        let shot = shot(st.mean());
        st = match factors.as_deref_mut() {
            Some(f) if pass + 1 == BLUE_PASSES => sweep_factored(used, shot, noise, f),
            _ => sweep(used, shot, noise),
        };
    }
    st
}

/// The optimal tracked estimator: for each pixel of the first capture, the
/// BLUE of its scene point's photocurrent from every capture along its track.
///
/// `displacement` has shape `(N, rows, cols, 2)`: `displacement[k-1, r, c]` is
/// where the point seen at `(r, c)` during capture 1 is during capture `k`,
/// relative to `(r, c)`, as `(drow, dcol)` (NaN: unknown, the capture is not
/// used). Fractional positions draw from the covered pixels bilinearly.
/// Samples that fall partly outside the sensor, or on a saturated read, are
/// not used. Output: DV at the full exposure, as every estimator.
pub fn reconstruct_tracked(
    stack: &CaptureStack,
    displacement: ArrayView4<f32>,
    opts: &TrackedOptions,
    progress: &dyn Progress,
) -> Result<Reconstruction> {
    let (n, rows, cols) = (stack.captures(), stack.rows(), stack.cols());
    let want = (n, rows, cols, 2);
    if displacement.dim() != want {
        return Err(Error::param(
            "motion",
            format!(
                "displacement field of shape {:?}: the stack needs {want:?} (captures, rows, cols, 2)",
                displacement.dim()
            ),
        ));
    }
    check_jump_sigma(opts)?;
    let inputs = TrackInputs::new(stack);
    Ok(every_pixel(
        stack,
        "tracked estimate",
        progress,
        |_, _: &mut ()| {},
        |r, c, _, scratch| {
            let at = |k: usize| {
                (
                    displacement[[k - 1, r, c, 0]],
                    displacement[[k - 1, r, c, 1]],
                )
            };
            inputs.output(&inputs.track(r, c, at, opts, scratch))
        },
    ))
}

/// Every pixel's own ramp: the point seen at capture 1 held still, with the
/// jump test and saturation handling of `opts`, so the static estimate up to
/// the first change of what the pixel sees (where the per-pixel `blue`
/// estimator averages over the whole exposure). The same numbers as
/// [`reconstruct_tracked`] along a zero displacement, read a row at a time.
pub fn reconstruct_own_ramps(
    stack: &CaptureStack,
    opts: &TrackedOptions,
    progress: &dyn Progress,
) -> Result<Reconstruction> {
    check_jump_sigma(opts)?;
    let inputs = TrackInputs::new(stack);
    let (n, cols) = (inputs.captures, stack.cols());
    let wells = &inputs.wells;
    Ok(every_pixel(
        stack,
        "own ramps",
        progress,
        // the row's well charges, frame-major: (N + 1) x cols
        |r, row: &mut Vec<f64>| {
            row.clear();
            row.extend((0..=n).flat_map(|k| (0..cols).map(move |c| wells.at(k, r, c))));
        },
        |r, c, row, scratch| {
            scratch.samples.clear();
            for k in 1..=n {
                let well = row[k * cols + c];
                if well >= inputs.saturation_e {
                    continue;
                }
                let charge = if wells.destructive {
                    well
                } else {
                    well - row[(k - 1) * cols + c]
                };
                scratch.samples.push(Sample::whole_pixel(
                    k,
                    r * cols + c,
                    charge - inputs.noise.dark_e,
                    wells.response_at(r, c),
                ));
            }
            inputs.output(&estimate_track(
                &scratch.samples,
                &inputs.noise,
                opts,
                &mut scratch.kept,
            ))
        },
    ))
}

fn check_jump_sigma(opts: &TrackedOptions) -> Result<()> {
    match opts.jump_sigma {
        Some(s) if !(s.is_finite() && s > 0.0) => {
            Err(Error::param("jump_sigma", format!("{s} (must be > 0)")))
        }
        _ => Ok(()),
    }
}

/// `pixel(r, c, row, scratch)` for every pixel, rows in parallel, into a
/// reconstruction; `prepare(r, row)` first fills a per-row buffer.
fn every_pixel<R: Default>(
    stack: &CaptureStack,
    label: &str,
    progress: &dyn Progress,
    prepare: impl Fn(usize, &mut R) + Sync,
    pixel: impl Fn(usize, usize, &R, &mut TrackScratch) -> TrackOutput + Sync,
) -> Reconstruction {
    let (n, rows, cols) = (stack.captures(), stack.rows(), stack.cols());
    progress.start(label, rows as u64);
    let mut image = Array2::<f32>::zeros((rows, cols));
    let mut variance = Array2::<f32>::zeros((rows, cols));
    let mut chi2 = Array2::<f32>::zeros((rows, cols));
    let mut dof = Array2::<u16>::zeros((rows, cols));
    let mut kept = Array2::<u16>::zeros((rows, cols));
    image
        .axis_iter_mut(Axis(0))
        .into_par_iter()
        .zip(variance.axis_iter_mut(Axis(0)))
        .zip(chi2.axis_iter_mut(Axis(0)))
        .zip(dof.axis_iter_mut(Axis(0)))
        .zip(kept.axis_iter_mut(Axis(0)))
        .enumerate()
        .for_each(|(r, ((((mut im, mut var), mut ch), mut df), mut kp))| {
            let mut scratch = TrackScratch::new(n);
            let mut row = R::default();
            prepare(r, &mut row);
            for c in 0..cols {
                let out = pixel(r, c, &row, &mut scratch);
                im[c] = out.image_dv;
                var[c] = out.variance_dv2;
                ch[c] = out.chi2;
                df[c] = out.dof;
                kp[c] = out.kept;
            }
            progress.inc(1);
        });
    progress.finish();
    Reconstruction {
        image_dv: image,
        variance_dv2: Some(variance),
        chi2: Some(chi2),
        dof: Some(dof),
        kept_reads: kept,
    }
}

/// What every pixel's track reads: the wells, their noise and saturation,
/// and the scale from electrons per capture to the output's DV at the full
/// exposure.
pub(crate) struct TrackInputs<'a> {
    wells: Wells<'a>,
    pub(crate) noise: TrackNoise,
    saturation_e: f64,
    pub(crate) out_scale: f64,
    pub(crate) captures: usize,
}

/// The per-pixel buffers of [`TrackInputs::track`] (reused along a row).
pub(crate) struct TrackScratch {
    pub(crate) samples: Vec<Sample>,
    pub(crate) kept: Vec<Sample>,
    /// The pilot sweep of `samples` ([`pilot_sweep`]).
    pub(crate) pilot: ChainStats,
    /// The final sweep's factors ([`sweep_factored`]) of the samples used.
    pub(crate) factors: Vec<[f64; 3]>,
}

impl TrackScratch {
    pub(crate) fn new(captures: usize) -> TrackScratch {
        TrackScratch {
            samples: Vec::with_capacity(captures),
            kept: Vec::with_capacity(captures),
            pilot: ChainStats::default(),
            factors: Vec::with_capacity(captures),
        }
    }
}

/// One pixel's entries of a [`Reconstruction`].
struct TrackOutput {
    image_dv: f32,
    variance_dv2: f32,
    chi2: f32,
    dof: u16,
    kept: u16,
}

impl<'a> TrackInputs<'a> {
    pub(crate) fn new(stack: &'a CaptureStack) -> TrackInputs<'a> {
        let meta = stack.meta();
        TrackInputs {
            wells: Wells::new(stack),
            noise: TrackNoise {
                read_var_e2: meta.read_variance_e2(),
                reset_var_e2: meta.reset_read_variance_e2(),
                destructive: meta.mode == ReadMode::Destructive,
                dark_e: meta.dark_current_e_per_s * meta.tau_s,
            },
            saturation_e: meta.saturation_e().unwrap_or(f64::INFINITY),
            out_scale: stack.captures() as f64 / meta.gain_e_per_dv,
            captures: stack.captures(),
        }
    }

    /// The track of the point seen at `(r, c)` during capture 1, at the
    /// position `at(k)` relative to `(r, c)` during capture `k` (1-based).
    pub(crate) fn track(
        &self,
        r: usize,
        c: usize,
        at: impl Fn(usize) -> (f32, f32),
        opts: &TrackedOptions,
        scratch: &mut TrackScratch,
    ) -> ChainStats {
        scratch.samples.clear();
        for k in 1..=self.captures {
            let (dr, dc) = at(k);
            if let Some(s) = make_sample(
                &self.wells,
                k,
                (r as f32 + dr, c as f32 + dc),
                opts.sampling,
                self.saturation_e,
                &self.noise,
            ) {
                scratch.samples.push(s);
            }
        }
        scratch.pilot = pilot_sweep(&scratch.samples, &self.noise);
        estimate_track_from(
            &scratch.samples,
            scratch.pilot,
            &self.noise,
            opts,
            &mut scratch.kept,
            Some(&mut scratch.factors),
        )
    }

    /// A track's entries in the output's units.
    fn output(&self, st: &ChainStats) -> TrackOutput {
        if st.len == 0 || st.info <= 0.0 {
            return TrackOutput {
                image_dv: 0.0,
                variance_dv2: f32::INFINITY,
                chi2: 0.0,
                dof: 0,
                kept: 0,
            };
        }
        TrackOutput {
            image_dv: (st.mean() * self.out_scale) as f32,
            variance_dv2: (self.out_scale * self.out_scale / st.info) as f32,
            chi2: st.chi2() as f32,
            dof: (st.len - 1) as u16,
            kept: st.len as u16,
        }
    }
}

/// The gradient `(d/drow, d/dcol)` of a reconstruction at `(r, c)` in
/// electrons per capture (`image_dv / out_scale`) and the variance of each
/// component from the estimates' own variances: central differences,
/// one-sided at the border; 0 (with variance 0) across a non-finite
/// neighbour or along an axis of one pixel.
fn image_gradient_e(rec: &Reconstruction, r: usize, c: usize, out_scale: f64) -> [(f64, f64); 2] {
    let (rows, cols) = rec.image_dv.dim();
    let at = |p: (usize, usize)| f64::from(rec.image_dv[p]) / out_scale;
    let var = |p: (usize, usize)| {
        rec.variance_dv2
            .as_ref()
            .map_or(0.0, |v| f64::from(v[p]) / (out_scale * out_scale))
    };
    let along = |i: usize, n: usize, pick: &dyn Fn(usize) -> (usize, usize)| {
        if n < 2 {
            return (0.0, 0.0);
        }
        let (lo, hi) = (i.saturating_sub(1), (i + 1).min(n - 1));
        let span = (hi - lo) as f64;
        let g = (at(pick(hi)) - at(pick(lo))) / span;
        let v = (var(pick(hi)) + var(pick(lo))) / (span * span);
        if g.is_finite() && v.is_finite() {
            (g, v)
        } else {
            (0.0, 0.0)
        }
    };
    [along(r, rows, &|i| (i, c)), along(c, cols, &|j| (r, j))]
}

/// Whether a fit's `chi2` on `dof` degrees of freedom is within `sigma`
/// standard deviations of its mean under the model (`dof + sigma sqrt(2
/// dof)`, the normal approximation of the chi-square); a fit without
/// degrees of freedom is.
pub fn fit_is_plausible(chi2: f64, dof: usize, sigma: f64) -> bool {
    let dof = dof as f64;
    chi2 <= dof + sigma * (2.0 * dof).sqrt()
}

/// Replaces the tracked estimate by the pixel's own ramp where the track
/// fails its goodness of fit and the ramp does not; returns how many pixels
/// it replaced. `displacement` is the field `tracked` was made along.
///
/// A track that follows one scene point gives samples of one photocurrent,
/// and its `chi2` is chi-square with `dof` degrees of freedom under the
/// noise model (measured: mean `chi2 / dof` 1.00 to 1.02 over the
/// background of `reproduce motion`'s object scenes). The jump test ends a
/// track at a change of surface that lasts, but a track that wanders over
/// several surfaces in short stretches (a point placed on a moving object it
/// is not part of, its samples running over the background ahead of it)
/// passes step by step and fails as a whole: `chi2` beyond `dof + sigma
/// sqrt(2 dof)` ([`fit_is_plausible`]; at `sigma = 4` and 15 degrees of
/// freedom a correct track lands there with probability 1e-3).
///
/// A track also fails that way when it follows its point but reads each
/// sample at the nearest pixel to a position between pixels (a continuous
/// motion): each sample is then off by about `e . grad`, its offset `e`
/// from the point times the image gradient there. Such a track still beats
/// a ramp that ends at the first edge the motion slides across (measured on
/// an object moving continuously: 3575 against 22042 squared error over the
/// 40 object pixels that failed), so the test is run again on the samples
/// less `e . grad` (the gradient of `tracked` at the pixel, central
/// differences, whose variance from the estimates' own enters each
/// sample's variance as `e_r^2 var(g_r) + e_c^2 var(g_c)`), and a track that
/// passes it stays. The gradient at the pixel is the gradient along a
/// correct track (the texture moves with the point); a track that runs over
/// other surfaces meets edges that it does not explain.
///
/// Where the track fails, the pixel's own ramp (`(r, c)` at every capture,
/// with the jump test of `opts`) follows the point seen at capture 1 up to
/// the first change of surface; it is taken when its own fit is plausible.
/// Where neither fits, the track stays (the ramp is no better founded).
/// Only the pixels where `candidates` is true are tested.
pub fn own_ramp_where_track_fails(
    stack: &CaptureStack,
    tracked: &mut Reconstruction,
    displacement: ArrayView4<f32>,
    opts: &TrackedOptions,
    sigma: f64,
    candidates: &Array2<bool>,
) -> Result<usize> {
    if !(sigma.is_finite() && sigma > 0.0) {
        return Err(Error::param("fit_sigma", format!("{sigma} (must be > 0)")));
    }
    let (rows, cols) = tracked.image_dv.dim();
    if (rows, cols) != (stack.rows(), stack.cols())
        || candidates.dim() != (rows, cols)
        || displacement.dim() != (stack.captures(), rows, cols, 2)
    {
        return Err(Error::param(
            "tracked",
            format!(
                "reconstruction of {rows}x{cols}, candidate mask of {:?} and displacement of {:?}: the stack needs {}x{} and {:?}",
                candidates.dim(),
                displacement.dim(),
                stack.rows(),
                stack.cols(),
                (stack.captures(), rows, cols, 2)
            ),
        ));
    }
    let (Some(chi2), Some(dof)) = (&tracked.chi2, &tracked.dof) else {
        return Ok(0);
    };
    let inputs = TrackInputs::new(stack);
    let replaced: Vec<((usize, usize), TrackOutput)> = (0..rows)
        .into_par_iter()
        .flat_map_iter(|r| {
            let mut scratch = TrackScratch::new(inputs.captures);
            let mut out = Vec::new();
            for c in 0..cols {
                let (x, d) = (f64::from(chi2[[r, c]]), usize::from(dof[[r, c]]));
                if !candidates[[r, c]]
                    || tracked.kept_reads[[r, c]] == 0
                    || fit_is_plausible(x, d, sigma)
                {
                    continue;
                }
                // the test again on the samples corrected for their
                // nearest-pixel offsets (first order in the gradient, whose
                // own noise enters their variance)
                let along = |k: usize| {
                    (
                        displacement[[k - 1, r, c, 0]],
                        displacement[[k - 1, r, c, 1]],
                    )
                };
                let st = inputs.track(r, c, along, opts, &mut scratch);
                let [(gr, vr), (gc, vc)] = image_gradient_e(tracked, r, c, inputs.out_scale);
                let used = if opts.jump_sigma.is_some() {
                    &mut scratch.kept
                } else {
                    &mut scratch.samples
                };
                for s in used.iter_mut() {
                    let (er, ec) = (f64::from(s.offset_px[0]), f64::from(s.offset_px[1]));
                    s.value_e -= er * gr + ec * gc;
                    s.position_var_e2 = er * er * vr + ec * ec * vc;
                }
                let corrected = sweep(used, shot_var_e2(st.mean(), &inputs.noise), &inputs.noise);
                if st.len > 0 && fit_is_plausible(corrected.chi2(), st.len - 1, sigma) {
                    continue;
                }
                let ramp = inputs.track(r, c, |_| (0.0, 0.0), opts, &mut scratch);
                if ramp.len > 0 && fit_is_plausible(ramp.chi2(), ramp.len - 1, sigma) {
                    out.push(((r, c), inputs.output(&ramp)));
                }
            }
            out
        })
        .collect();
    for (at, o) in &replaced {
        tracked.image_dv[*at] = o.image_dv;
        tracked.kept_reads[*at] = o.kept;
        if let Some(v) = tracked.variance_dv2.as_mut() {
            v[*at] = o.variance_dv2;
        }
        if let Some(x) = tracked.chi2.as_mut() {
            x[*at] = o.chi2;
        }
        if let Some(d) = tracked.dof.as_mut() {
            d[*at] = o.dof;
        }
    }
    Ok(replaced.len())
}

/// The well charge of every read in electrons, read on demand from the stack
/// (no copy): CDS applied, quantizer offset removed (non-destructive: the
/// cumulative charge, `Q_0 = 0`; destructive: each frame's own charge).
struct Wells<'a> {
    data: ArrayView3<'a, f32>,
    /// The response map (PRNU), when the stack has one.
    response: Option<ArrayView2<'a, f32>>,
    /// The dark-offset map (DSNU), where the frames need it subtracted.
    dark_offset_e: Option<ArrayView2<'a, f32>>,
    electrons_per_unit: f64,
    /// Quantizer mean offset of reads 1..=N, electrons.
    offset_e: f64,
    /// Whether frame 0 must be subtracted (CDS not applied yet).
    subtract_reset: bool,
    rows: usize,
    cols: usize,
    destructive: bool,
}

impl<'a> Wells<'a> {
    fn new(stack: &'a CaptureStack) -> Self {
        let meta = stack.meta();
        let destructive = meta.mode == ReadMode::Destructive;
        Wells {
            data: stack.data().view(),
            response: stack.maps().response(),
            // see crate::pixel_maps: only destructive frames stored with CDS keep it
            dark_offset_e: stack
                .maps()
                .dark_offset_e()
                .filter(|_| destructive && meta.cds_applied),
            electrons_per_unit: stack.electrons_per_unit(),
            offset_e: if meta.cds_applied {
                meta.adc_offset_e()
            } else {
                0.0
            },
            subtract_reset: !meta.cds_applied,
            rows: stack.rows(),
            cols: stack.cols(),
            destructive: meta.mode == ReadMode::Destructive,
        }
    }

    fn at(&self, frame: usize, r: usize, c: usize) -> f64 {
        if frame == 0 {
            return 0.0;
        }
        let base = if self.subtract_reset {
            f64::from(self.data[[0, r, c]])
        } else {
            0.0
        };
        let dark_offset = self.dark_offset_e.map_or(0.0, |o| f64::from(o[[r, c]]));
        (f64::from(self.data[[frame, r, c]]) - base) * self.electrons_per_unit
            - self.offset_e
            - dark_offset
    }

    /// Pixel `(r, c)`'s response, 1 without a map.
    #[inline]
    fn response_at(&self, r: usize, c: usize) -> f64 {
        self.response.map_or(1.0, |g| f64::from(g[[r, c]]))
    }

    /// The charge a pixel collected during `capture` (1-based).
    fn increment(&self, capture: usize, r: usize, c: usize) -> f64 {
        if self.destructive {
            self.at(capture, r, c)
        } else {
            self.at(capture, r, c) - self.at(capture - 1, r, c)
        }
    }
}

/// The sample of capture `k` for a point at fractional position `(pr, pc)`:
/// `None` where any covered pixel is off the sensor or saturated.
#[inline(always)] // per sample of every track: inlined, as it was before it had two callers
fn make_sample(
    wells: &Wells,
    k: usize,
    (pr, pc): (f32, f32),
    sampling: Sampling,
    saturation_e: f64,
    noise: &TrackNoise,
) -> Option<Sample> {
    if !(pr.is_finite() && pc.is_finite()) {
        return None;
    }
    let (point_r, point_c) = (pr, pc);
    let (pr, pc) = match sampling {
        Sampling::Nearest => (pr.round(), pc.round()),
        Sampling::Bilinear => (pr, pc),
    };
    let (r0, c0) = (pr.floor(), pc.floor());
    let (fr, fc) = (pr - r0, pc - c0);
    let mut taps = [(0usize, 0f32); MAX_TAPS];
    let mut n_taps = 0;
    let row_taps: [(f32, f32); 2] = if fr < WHOLE_PIXEL_EPS {
        [(r0, 1.0), (0.0, 0.0)]
    } else if fr > 1.0 - WHOLE_PIXEL_EPS {
        [(r0 + 1.0, 1.0), (0.0, 0.0)]
    } else {
        [(r0, 1.0 - fr), (r0 + 1.0, fr)]
    };
    let col_taps: [(f32, f32); 2] = if fc < WHOLE_PIXEL_EPS {
        [(c0, 1.0), (0.0, 0.0)]
    } else if fc > 1.0 - WHOLE_PIXEL_EPS {
        [(c0 + 1.0, 1.0), (0.0, 0.0)]
    } else {
        [(c0, 1.0 - fc), (c0 + 1.0, fc)]
    };
    let mut value = 0.0;
    let (mut w2, mut w2_read) = (0.0, 0.0);
    for &(rr, wr) in &row_taps {
        if wr == 0.0 {
            continue;
        }
        for &(cc, wc) in &col_taps {
            if wc == 0.0 {
                continue;
            }
            if rr < 0.0 || cc < 0.0 || rr >= wells.rows as f32 || cc >= wells.cols as f32 {
                return None;
            }
            let (ri, ci) = (rr as usize, cc as usize);
            if wells.at(k, ri, ci) >= saturation_e {
                return None;
            }
            let w = f64::from(wr * wc);
            // over the pixel's response (1 without a map: the same bits)
            let g = wells.response_at(ri, ci);
            let wg = w / g;
            value += wg * (wells.increment(k, ri, ci) - noise.dark_e);
            w2 += w * wg;
            w2_read += wg * wg;
            taps[n_taps] = (ri * wells.cols + ci, wg as f32);
            n_taps += 1;
        }
    }
    Some(Sample {
        capture: k,
        value_e: value,
        taps,
        n_taps,
        w2,
        w2_read,
        offset_px: [pr - point_r, pc - point_c],
        position_var_e2: 0.0,
    })
}

#[cfg(test)]
mod tests {
    use ndarray::{Array2, Array4};

    use super::*;
    use crate::estimate::testutil::cholesky_solve;
    use crate::estimate::{PixelEstimator, reconstruct_pixels};
    use crate::progress::NoProgress;
    use crate::simulate::{SensorConfig, Window, simulate_scene};
    use crate::stack::StackMeta;

    /// A sensor in electrons (no ADC), the paper's noise.
    fn sensor(seed: u64, captures: usize) -> SensorConfig {
        SensorConfig {
            captures,
            adc_bits: None,
            seed,
            ..SensorConfig::default()
        }
    }

    /// A seeded random texture of `n x n` levels in 0..255.
    fn texture(n: usize, seed: u64) -> Array2<f64> {
        let mut g = crate::estimate::testutil::rng(seed, 0);
        Array2::from_shape_fn((n, n), |_| {
            crate::estimate::testutil::normal(&mut g, 1.0).abs() * 80.0 % 255.0
        })
    }

    fn global_displacement(positions: &[[f64; 2]], rows: usize, cols: usize) -> Array4<f32> {
        Array4::from_shape_fn((positions.len(), rows, cols, 2), |(k, _, _, a)| {
            (positions[k][a] - positions[0][a]) as f32
        })
    }

    #[test]
    fn static_track_equals_the_per_pixel_blue() {
        let scene = texture(24, 1);
        let sim = simulate_scene(
            &scene,
            Window::whole(24, 24),
            None,
            &vec![[0.0, 0.0]; 16],
            &SensorConfig {
                seed: 3,
                ..SensorConfig::default()
            },
            &NoProgress,
        )
        .unwrap();
        let zero = Array4::<f32>::zeros((16, 24, 24, 2));
        let t = reconstruct_tracked(
            &sim.stack,
            zero.view(),
            &TrackedOptions::default(),
            &NoProgress,
        )
        .unwrap();
        let p = reconstruct_pixels(&sim.stack, PixelEstimator::Blue, &NoProgress).unwrap();
        for (a, b) in t.image_dv.iter().zip(p.image_dv.iter()) {
            assert!((a - b).abs() <= 1e-4 * b.abs().max(1.0), "{a} vs {b}");
        }
        let (tv, pv) = (t.variance_dv2.unwrap(), p.variance_dv2.unwrap());
        for (a, b) in tv.iter().zip(pv.iter()) {
            assert!((a - b).abs() <= 1e-4 * b.abs(), "{a} vs {b}");
        }
        assert_eq!(t.kept_reads, p.kept_reads);
        // Without a jump test the own ramps are the zero-displacement tracks.
        let own =
            reconstruct_own_ramps(&sim.stack, &TrackedOptions::default(), &NoProgress).unwrap();
        assert_eq!(own.image_dv, t.image_dv);
        assert_eq!(own.kept_reads, t.kept_reads);
    }

    /// The row-at-a-time own ramps give the bits of the general tracks along
    /// a zero displacement, with the jump test firing (the scene moves) and
    /// saturated reads dropping out, in both read modes.
    #[test]
    fn own_ramps_are_the_zero_displacement_tracks() {
        let (n, px) = (16, 20);
        let scene = texture(px + 8, 2);
        let positions: Vec<[f64; 2]> = (0..n).map(|k| [0.0, (k / 4) as f64]).collect();
        let opts = TrackedOptions {
            jump_sigma: Some(4.0),
            ..TrackedOptions::default()
        };
        for mode in [ReadMode::Nondestructive, ReadMode::Destructive] {
            let sim = simulate_scene(
                &scene,
                Window {
                    row: 1,
                    col: 1,
                    rows: px,
                    cols: px,
                },
                None,
                &positions,
                &SensorConfig {
                    full_well_e: Some(9000.0),
                    mode,
                    ..sensor(7, n)
                },
                &NoProgress,
            )
            .unwrap();
            let zero = Array4::<f32>::zeros((n, px, px, 2));
            let t = reconstruct_tracked(&sim.stack, zero.view(), &opts, &NoProgress).unwrap();
            let own = reconstruct_own_ramps(&sim.stack, &opts, &NoProgress).unwrap();
            assert_eq!(own.image_dv, t.image_dv, "{mode:?}");
            assert_eq!(own.variance_dv2, t.variance_dv2, "{mode:?}");
            assert_eq!(own.chi2, t.chi2, "{mode:?}");
            assert_eq!(own.kept_reads, t.kept_reads, "{mode:?}");
            // Both the jump test and the well cut some ramps short.
            assert!(
                own.kept_reads.iter().any(|&k| k > 0 && k < n as u16),
                "{mode:?}"
            );
        }
    }

    /// The O(N) sweep against a dense GLS solve of the track covariance built
    /// from the pixel-level model, for a track with whole and fractional
    /// positions, moves, a return to an earlier pixel and a gap.
    #[test]
    fn sweep_equals_dense_gls() {
        let meta = StackMeta::electrons(ReadMode::Nondestructive, 0.01, 60.0);
        let n = 12;
        let data = ndarray::Array3::from_shape_fn((n + 1, 6, 6), |(k, r, c)| {
            (k as f64 * (100.0 + 7.0 * r as f64 + 3.0 * c as f64)
                + ((k * 31 + r * 7 + c) % 13) as f64 * 20.0) as f32
        });
        let stack = CaptureStack::new(data, meta.clone()).unwrap();
        let wells = Wells::new(&stack);
        let noise = TrackNoise {
            read_var_e2: meta.read_variance_e2(),
            reset_var_e2: meta.reset_read_variance_e2() * 1.3,
            destructive: false,
            dark_e: 0.0,
        };
        let path: [(f32, f32); 12] = [
            (1.0, 1.0),
            (1.0, 1.0),
            (1.25, 1.0),
            (1.25, 1.5),
            (2.0, 2.0),
            (2.0, 2.0),
            (f32::NAN, 0.0),
            (2.0, 2.0),
            (2.5, 2.75),
            (1.0, 1.0),
            (1.0, 1.0),
            (3.0, 4.0),
        ];
        let samples: Vec<Sample> = path
            .iter()
            .enumerate()
            .filter_map(|(i, &rc)| {
                make_sample(&wells, i + 1, rc, Sampling::Bilinear, f64::INFINITY, &noise)
            })
            .collect();
        assert_eq!(samples.len(), 11);
        let shot = 150.0;
        let st = sweep(&samples, shot, &noise);
        // Dense covariance: Cov(d_k(p), d_l(q)) = [p == q] * (k == l: shot + r_k + r_{k-1};
        // |k - l| = 1: -r_min(k,l)), r_0 the reset read's variance.
        let r = noise.read_var_e2;
        let read_var = |k: usize| if k == 0 { noise.reset_var_e2 } else { r };
        let m = samples.len();
        let mut cov = vec![vec![0.0; m]; m];
        for (i, a) in samples.iter().enumerate() {
            for (j, b) in samples.iter().enumerate() {
                let (ka, kb) = (a.capture, b.capture);
                let mut v = 0.0;
                for &(p, wp) in &a.taps[..a.n_taps] {
                    for &(q, wq) in &b.taps[..b.n_taps] {
                        if p != q {
                            continue;
                        }
                        let w = f64::from(wp) * f64::from(wq);
                        if ka == kb {
                            v += w * (shot + read_var(ka) + read_var(ka - 1));
                        } else if ka.abs_diff(kb) == 1 {
                            v -= w * read_var(ka.min(kb));
                        }
                    }
                }
                cov[i][j] = v;
            }
        }
        let ones = vec![1.0; m];
        let s: Vec<f64> = samples.iter().map(|x| x.value_e).collect();
        let ci1 = cholesky_solve(&cov, &ones);
        let cis = cholesky_solve(&cov, &s);
        let info: f64 = ci1.iter().sum();
        let score: f64 = cis.iter().sum();
        let quad: f64 = s.iter().zip(&cis).map(|(a, b)| a * b).sum();
        let rel = |a: f64, b: f64| (a - b).abs() / b.abs();
        assert!(rel(st.info, info) < 1e-9, "{} vs {info}", st.info);
        assert!(rel(st.score, score) < 1e-9, "{} vs {score}", st.score);
        assert!(rel(st.quad, quad) < 1e-9, "{} vs {quad}", st.quad);
    }

    /// Monte Carlo over `seeds` simulations: the standardized errors
    /// `z = (estimate - truth) / sqrt(reported variance)` of every pixel.
    /// Returns per-seed means of z and of z^2. Pixels of one seed share
    /// sensor pixels at other captures, so they are not quite independent:
    /// the tests compare the mean over seeds with the spread *between*
    /// seeds (a t-test on seed means), which needs no independence inside a
    /// seed.
    fn z_by_seed(
        scene: &Array2<f64>,
        window: Window,
        positions: &[[f64; 2]],
        seeds: u64,
        sampling: Sampling,
    ) -> (Vec<f64>, Vec<f64>) {
        let (mut zm, mut z2m) = (Vec::new(), Vec::new());
        for seed in 0..seeds {
            let s = sensor(seed + 100, positions.len());
            let sim = simulate_scene(scene, window, None, positions, &s, &NoProgress).unwrap();
            let (rows, cols) = (sim.stack.rows(), sim.stack.cols());
            let disp = global_displacement(positions, rows, cols);
            let opts = TrackedOptions {
                sampling,
                ..TrackedOptions::default()
            };
            let rec = reconstruct_tracked(&sim.stack, disp.view(), &opts, &NoProgress).unwrap();
            let var = rec.variance_dv2.unwrap();
            let epl = 7.5;
            let n = positions.len() as f64;
            let (mut sz, mut sz2, mut cnt) = (0.0, 0.0, 0.0);
            for ((idx, &im), &v) in rec.image_dv.indexed_iter().zip(var.iter()) {
                if !v.is_finite() {
                    continue;
                }
                // Truth in DV at the full exposure (gain 1 e-/DV without ADC).
                let truth = f64::from(sim.truth[idx]) * epl * n;
                let z = (f64::from(im) - truth) / f64::from(v).sqrt();
                sz += z;
                sz2 += z * z;
                cnt += 1.0;
            }
            zm.push(sz / cnt);
            z2m.push(sz2 / cnt);
        }
        (zm, z2m)
    }

    /// Mean and standard error of the mean.
    fn mean_se(x: &[f64]) -> (f64, f64) {
        let (m, v) = crate::estimate::testutil::mean_var(x);
        (m, (v / x.len() as f64).sqrt())
    }

    /// Monte Carlo over `seeds` simulations with the true global motion: the
    /// mean standardized error is 0 (no bias) and its mean square 1 (the
    /// reported variance is the true one), each within 5 standard errors of
    /// the seed means.
    fn assert_unbiased_with_true_variance(
        scene: &Array2<f64>,
        window: Window,
        positions: &[[f64; 2]],
        seeds: u64,
        sampling: Sampling,
    ) {
        let (zm, z2m) = z_by_seed(scene, window, positions, seeds, sampling);
        let (m, se) = mean_se(&zm);
        assert!(m.abs() < 5.0 * se + 1e-3, "mean z {m} (se {se})");
        let (m2, se2) = mean_se(&z2m);
        assert!(
            (m2 - 1.0).abs() < 5.0 * se2 + 0.01,
            "mean z^2 {m2} (se {se2})"
        );
    }

    #[test]
    fn unbiased_with_true_variance_along_whole_pixel_tracks() {
        // The paper's motion (linear 4,4 over 16 captures) on a texture.
        let scene = texture(40, 7);
        let positions: Vec<[f64; 2]> = crate::simulate::positions(
            &crate::simulate::MotionSpec::Linear {
                drow: 4.0,
                dcol: 4.0,
            },
            16,
        )
        .unwrap();
        let window = Window {
            row: 9,
            col: 9,
            rows: 20,
            cols: 20,
        };
        assert_unbiased_with_true_variance(&scene, window, &positions, 60, Sampling::Nearest);
    }

    #[test]
    fn fractional_tracks_carry_their_correlation() {
        // A uniform scene: bilinear sampling adds no bias, so only the
        // variance (with the covariances of shared pixels) is tested.
        let scene = Array2::from_elem((40, 40), 60.0);
        let positions: Vec<[f64; 2]> = (0..16)
            .map(|k| [k as f64 * 0.3, -(k as f64) * 0.45])
            .collect();
        let window = Window {
            row: 11,
            col: 11,
            rows: 16,
            cols: 16,
        };
        for sampling in [Sampling::Bilinear, Sampling::Nearest] {
            assert_unbiased_with_true_variance(&scene, window, &positions, 60, sampling);
        }
    }

    #[test]
    fn moving_highlight_recovered_above_one_pixels_well() {
        // A bright 2x2 patch (1500 e- per capture) on a dark ground moves one
        // pixel every 2 captures: each pixel holds it for 4 captures (6000 e-),
        // below the 8000 e- well, while the patch's charge over the exposure is
        // 24000 e-: a static pixel would saturate after 5 captures.
        let mut scene = Array2::from_elem((40, 40), 10.0);
        for r in 19..21 {
            for c in 14..16 {
                scene[[r, c]] = 200.0;
            }
        }
        let positions: Vec<[f64; 2]> = (0..16).map(|k| [0.0, (k / 2) as f64]).collect();
        let window = Window {
            row: 11,
            col: 5,
            rows: 20,
            cols: 24,
        };
        let full_well = 8000.0;
        let mut s = sensor(11, 16);
        s.full_well_e = Some(full_well);
        let mut errs = Vec::new();
        for seed in 0..40 {
            s.seed = seed + 500;
            let sim = simulate_scene(&scene, window, None, &positions, &s, &NoProgress).unwrap();
            let disp = global_displacement(&positions, 20, 24);
            let opts = TrackedOptions::default();
            let rec = reconstruct_tracked(&sim.stack, disp.view(), &opts, &NoProgress).unwrap();
            // The patch's pixels in the first capture: (9..11, 10..12).
            for r in 9..11 {
                for c in 10..12 {
                    assert_eq!(sim.truth[[r, c]], 200.0);
                    assert_eq!(rec.kept_reads[[r, c]], 16, "every capture kept");
                    let est = f64::from(rec.image_dv[[r, c]]) / 16.0;
                    errs.push(est - 1500.0);
                    // Recovered above one pixel's well.
                    assert!(est * 16.0 > full_well);
                }
            }
        }
        let (m, var) = crate::estimate::testutil::mean_var(&errs);
        let se = (var / errs.len() as f64).sqrt();
        assert!(m.abs() < 5.0 * se, "bias {m} e-/capture (se {se})");
    }

    /// One row of `cols` static pixels with mean `mu_of(col, capture)`,
    /// reconstructed as own ramps with the 4-sigma jump test.
    fn static_row_with_jump_test(
        cols: usize,
        seed: u64,
        mu_of: impl Fn(usize, usize) -> f64,
    ) -> Reconstruction {
        let meta = StackMeta::electrons(ReadMode::Nondestructive, 0.01, 60.0);
        let data =
            crate::estimate::testutil::make_stack(1, cols, 16, &meta, seed, |_, c, k| mu_of(c, k));
        let stack = CaptureStack::new(data, meta).unwrap();
        let opts = TrackedOptions {
            jump_sigma: Some(4.0),
            ..TrackedOptions::default()
        };
        reconstruct_own_ramps(&stack, &opts, &NoProgress).unwrap()
    }

    /// From capture `from` on an occluder 4x brighter covers every pixel of a
    /// static row: the track ends there, and what it keeps estimates the
    /// first surface.
    fn assert_track_ends_at_occluder(from: usize, seed: u64) {
        let cols = 4000;
        let rec =
            static_row_with_jump_test(cols, seed, |_, k| if k < from { 400.0 } else { 1600.0 });
        let kept: Vec<u16> = rec.kept_reads.iter().copied().collect();
        // The jump (1200 e- against ~85 e- of noise, or ~120 e- against a
        // one-sample estimate) is caught at capture `from`.
        let before = (from - 1) as u16;
        let at_jump = kept.iter().filter(|&&k| k == before).count() as f64 / cols as f64;
        assert!(at_jump > 0.99, "from {from}: {at_jump}");
        // The estimate is that of the first surface: 400 e- per capture * 16.
        let est: Vec<f64> = rec
            .image_dv
            .iter()
            .zip(&kept)
            .filter(|(_, k)| **k == before)
            .map(|(v, _)| f64::from(*v) / 16.0)
            .collect();
        let (m, var) = crate::estimate::testutil::mean_var(&est);
        let se = (var / est.len() as f64).sqrt();
        // Selection by the test could bias; within 5 se (+0.5 e- slack).
        assert!(
            (m - 400.0).abs() < 5.0 * se + 0.5,
            "from {from}: {m} (se {se})"
        );
    }

    #[test]
    fn jump_test_ends_a_track_at_an_occluder() {
        assert_track_ends_at_occluder(9, 5);
    }

    /// An occluder that arrives during capture 2 (the leading edge of a
    /// moving object) is caught by the very first test, against the
    /// one-sample estimate: the track keeps capture 1 alone.
    #[test]
    fn jump_test_ends_a_track_at_an_occluder_from_capture_2() {
        assert_track_ends_at_occluder(2, 6);
    }

    #[test]
    fn jump_test_rarely_fires_without_a_jump() {
        let cols = 20000;
        let rec = static_row_with_jump_test(cols, 9, |c, _| (c % 7) as f64 * 300.0);
        let count = |f: &dyn Fn(u16) -> bool| rec.kept_reads.iter().filter(|&&k| f(k)).count();
        // A lone 4-sigma failure drops one sample: 15 tests per pixel (the
        // second sample on) at a two-sided p = 6.3e-5 give ~9.5e-4 of the
        // pixels; the binomial sd at 20000 pixels is 2.2e-4, so 3e-3 is far
        // above chance.
        let one_dropped = count(&|k| k < 16) as f64 / cols as f64;
        assert!(one_dropped < 3e-3, "false alarms {one_dropped}");
        // Ending a track needs two tail events (a failure and its next
        // sample, or two lone failures). Measured: 2 of 200000 pixels (1e-5,
        // above the 3e-7 of independent tails: the MA(1) read noise couples
        // neighbouring samples), 90x rarer than a lone drop. At most 5 of
        // 20000 bounds the rate at 2.5e-4 (P(> 5) ~ 1e-7 at the measured rate).
        let ended = count(&|k| k < 15);
        eprintln!(
            "no jump: {one_dropped} of the tracks lose a sample, {ended} of {cols} end early"
        );
        assert!(ended <= 5, "{ended} tracks ended without a jump");
    }

    #[test]
    fn correct_tracks_fail_their_fit_as_rarely_as_the_chi_square_says() {
        // Static pixels along their own (correct) tracks: chi2 is
        // chi-square on `dof` degrees of freedom, so its mean over 20000
        // pixels is `dof` to within sqrt(2 dof / 20000) = 0.039 per unit of
        // `dof` at 15 (5 sd: 0.03 in chi2 / dof; the jump test's lone drops
        // lower it a little). Past the 4-sigma bound (36.9 at 15 dof) the
        // exact tail is 1.0e-3: 20.6 expected, sd 4.5; at most 21 + 5 sd.
        let cols = 20000;
        let rec = static_row_with_jump_test(cols, 12, |c, _| 200.0 + (c % 5) as f64 * 300.0);
        let (chi2, dof) = (rec.chi2.as_ref().unwrap(), rec.dof.as_ref().unwrap());
        let ratio: f64 = chi2
            .iter()
            .zip(dof.iter())
            .map(|(&x, &d)| f64::from(x) / f64::from(d.max(1)))
            .sum::<f64>()
            / cols as f64;
        let failed = chi2
            .iter()
            .zip(dof.iter())
            .filter(|&(&x, &d)| !fit_is_plausible(f64::from(x), usize::from(d), 4.0))
            .count();
        eprintln!("mean chi2 / dof {ratio:.4}, {failed} of {cols} implausible");
        assert!((ratio - 1.0).abs() < 0.03, "mean chi2 / dof {ratio}");
        assert!(failed <= 44, "{failed} correct tracks fail their fit");
    }

    #[test]
    fn a_wandering_track_gives_way_to_the_pixels_own_ramp() {
        // A static scene of columns alternating 400 / 800 e- per capture,
        // and a wrong track that steps one column right at every other
        // capture: its samples alternate between the two, each within the
        // jump test's 4 sigma of the running mean (about 2.3 sigma: per
        // sample sd sqrt(800 + 2 * 3600) = 89 e- or less), so the track
        // survives it, but its chi2 (about 16 * 2.3^2 above its dof) does
        // not. The fallback must take the pixels' own ramps for nearly all
        // of them (a few wandering tracks drop the samples of the other
        // column as lone outliers and fit), and those are right: unbiased
        // (mean error within 5 standard errors) and with the variance they
        // report (mean z^2 within 5 sd of 1, sd sqrt(2 / n)).
        let cols = 4000;
        let meta = StackMeta::electrons(ReadMode::Nondestructive, 0.01, 60.0);
        let mu = |c: usize| if c % 2 == 0 { 400.0 } else { 800.0 };
        let data = crate::estimate::testutil::make_stack(1, cols, 16, &meta, 21, |_, c, _| mu(c));
        let stack = CaptureStack::new(data, meta).unwrap();
        let wander =
            Array4::from_shape_fn(
                (16, 1, cols, 2),
                |(k, _, _, a)| {
                    if a == 1 { (k % 2) as f32 } else { 0.0 }
                },
            );
        let opts = TrackedOptions {
            jump_sigma: Some(4.0),
            ..TrackedOptions::default()
        };
        let mut rec = reconstruct_tracked(&stack, wander.view(), &opts, &NoProgress).unwrap();
        let before = rec.clone();
        let everywhere = Array2::from_elem((1, cols), true);
        let replaced =
            own_ramp_where_track_fails(&stack, &mut rec, wander.view(), &opts, 4.0, &everywhere)
                .unwrap();
        // (mean error, its standard error, mean z^2) over the pixels the
        // fallback replaced, before and after it
        let score = |r: &Reconstruction| {
            let (mut err, mut z2) = (Vec::new(), 0.0);
            for c in 0..cols {
                if rec.image_dv[[0, c]] == before.image_dv[[0, c]] {
                    continue;
                }
                let e = f64::from(r.image_dv[[0, c]]) - 16.0 * mu(c);
                z2 += e * e / f64::from(r.variance_dv2.as_ref().unwrap()[[0, c]]);
                err.push(e);
            }
            let n = err.len() as f64;
            let (m, var) = crate::estimate::testutil::mean_var(&err);
            (m, (var / n).sqrt(), z2 / n)
        };
        let ((m0, _, z0), (m, se, z2)) = (score(&before), score(&rec));
        eprintln!(
            "replaced {replaced} of {cols}; along the wandering tracks mean error {m0:.1} e-, \
             mean z^2 {z0:.2}; own ramps {m:.2} e- (se {se:.2}), {z2:.3}"
        );
        let n = replaced as f64;
        assert!(n > 0.9 * cols as f64, "replaced {replaced}");
        assert!(
            z0 > 4.0,
            "the wandering tracks were not wrong: mean z^2 {z0}"
        );
        assert!(m.abs() < 5.0 * se, "mean error {m} (se {se})");
        assert!((z2 - 1.0).abs() < 5.0 * (2.0 / n).sqrt(), "mean z^2 {z2}");
        // every track left that fails its fit has an own ramp that fails too
        let mut again = rec.clone();
        assert_eq!(
            own_ramp_where_track_fails(&stack, &mut again, wander.view(), &opts, 4.0, &everywhere)
                .unwrap(),
            0
        );
        // a bad threshold is a typed error
        assert!(
            own_ramp_where_track_fails(&stack, &mut rec, wander.view(), &opts, 0.0, &everywhere)
                .is_err()
        );
    }

    #[test]
    fn a_track_between_pixels_keeps_its_estimate() {
        // A sinusoid of period 16 px (2000 +- 1500 e- per capture) sliding
        // right by 0.3 px per capture, followed by its true (fractional)
        // tracks: each nearest-pixel sample is read up to half a pixel from
        // its point, up to 295 e- off on the slopes against a noise of
        // 90-110 e-, so many tracks fail their fit. What their offsets times
        // the gradient explain is taken off in the second test, so the
        // tracks stay: at most 1% of them replaced (a ramp cut at the first
        // slope it slides down would replace the estimate of every pixel
        // that fails).
        let (cols, v) = (4000, 0.3);
        let meta = StackMeta::electrons(ReadMode::Nondestructive, 0.01, 60.0);
        let texture = |x: f64| 2000.0 + 1500.0 * (2.0 * std::f64::consts::PI * x / 16.0).sin();
        let data = crate::estimate::testutil::make_stack(1, cols, 16, &meta, 23, |_, c, k| {
            texture(c as f64 - v * (k - 1) as f64)
        });
        let stack = CaptureStack::new(data, meta).unwrap();
        let along = Array4::from_shape_fn((16, 1, cols, 2), |(k, _, _, a)| {
            if a == 1 { (v * k as f64) as f32 } else { 0.0 }
        });
        let opts = TrackedOptions {
            jump_sigma: Some(4.0),
            ..TrackedOptions::default()
        };
        let mut rec = reconstruct_tracked(&stack, along.view(), &opts, &NoProgress).unwrap();
        // the tracks that stay on the sensor
        let inside = Array2::from_shape_fn((1, cols), |(_, c)| c + 6 < cols);
        let failing = {
            let (chi2, dof) = (rec.chi2.as_ref().unwrap(), rec.dof.as_ref().unwrap());
            (0..cols)
                .filter(|&c| {
                    inside[[0, c]]
                        && !fit_is_plausible(f64::from(chi2[[0, c]]), usize::from(dof[[0, c]]), 4.0)
                })
                .count()
        };
        let replaced =
            own_ramp_where_track_fails(&stack, &mut rec, along.view(), &opts, 4.0, &inside)
                .unwrap();
        let n = inside.iter().filter(|&&x| x).count();
        eprintln!("{failing} of {n} sliding tracks fail their fit, {replaced} replaced");
        assert!(failing as f64 > 0.1 * n as f64, "only {failing} fail");
        assert!((replaced as f64) < 0.01 * n as f64, "{replaced} replaced");
    }

    #[test]
    fn wrong_shape_is_an_error() {
        let meta = StackMeta::electrons(ReadMode::Nondestructive, 0.01, 60.0);
        let stack = CaptureStack::new(ndarray::Array3::zeros((5, 3, 3)), meta).unwrap();
        let bad = Array4::<f32>::zeros((3, 3, 3, 2));
        let err = reconstruct_tracked(&stack, bad.view(), &TrackedOptions::default(), &NoProgress);
        assert!(err.is_err());
    }
}
