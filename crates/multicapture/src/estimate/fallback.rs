//! The estimate a user can trust (`DESIGN.md` section 6; past the paper,
//! whose estimator believes its motion vectors everywhere): at every pixel
//! the track's estimate where the stack supports it, a per-pixel estimate
//! where it does not, and a variance that carries what the noise model
//! leaves out.
//!
//! # Candidates
//!
//! For the point seen at pixel `p` during capture 1 (the truth's time), all
//! in electrons per capture, each a GLS mean of some of the stack's
//! increments:
//!
//! - the **track** `T` along the estimated motion
//!   ([`crate::estimate::tracked`], with its jump test);
//! - the pixel's **own ramp** `O` up to its first jump (Liu & El Gamal's
//!   stop, with our BLUE): unbiased for what `p` saw first wherever the jump
//!   test sees the change, but noisier than `T` where the point moves on;
//! - the pixel's **static ramp** `S` over every capture (`--motion none`);
//! - the **first capture** `d_1` alone and the **early ramps** `E_2`, `E_4`
//!   over the first 2 and 4 captures: the pixel's estimates with the least
//!   time for the scene to change.
//!
//! # Step 1: the track and its own ramp, combined
//!
//! Where the track follows the point it is unbiased and `O` may not be (the
//! jump test misses a slow change). Both are linear in the increments, so
//! `V = Var(O - T) = Var T + Var O - 2 Cov(T, O)` is known exactly (the
//! covariance from the reads both use: the track's samples at `p` and their
//! neighbouring captures' shared reads). The squared bias of `O` is
//! estimated by the mean of `(O - T)^2 - V` over the pixel's neighbourhood
//! ([`FallbackOptions::combine_half_window`], floored at 0), and the two are
//! combined with the weight that minimizes the mean squared error, `lambda =
//! (Var T - Cov) / (V + b^2)` on `O`, in `[0, 1]`: a static pixel whose track
//! is broken into short segments (each a new ramp that cannot share the
//! reads before it) takes its continuous ramp, a pixel whose scene changed
//! keeps its track. Its mean squared error, `Var T - 2 lambda (Var T - Cov) +
//! lambda^2 (V + b^2)`, is what step 3 starts from.
//!
//! # Step 2: cross-validation against the first capture
//!
//! The combination trusts the motion. What does not is the first capture:
//! `d_1` is unbiased for the truth by definition, and every candidate `X`
//! above is a GLS mean that includes it, so `Cov(X, d_1) = Var X` (the GLS
//! weights satisfy `C w = 1 / (1' C^-1 1)`), whatever the bias of `X`. Hence
//!
//! ```text
//! E[(X - d_1)^2 - Var d_1 + 2 Cov(X, d_1)] = bias(X)^2 + Var X = MSE(X)
//! ```
//!
//! an unbiased estimate of each candidate's mean squared error against the
//! truth, from the data alone (for the combination, `Cov = (1 - lambda) Var
//! T + lambda Var O`). Its mean over the pixel's neighbourhood
//! ([`FallbackOptions::select_half_window`]) ranks the candidates; a pixel
//! leaves the combination for another candidate only where that one is
//! better by [`FallbackOptions::select_sigma`] standard errors of the
//! difference (whose noise is `2 (X - Y) (d_1 - mu)`), so that noise alone
//! rarely moves it. Where the motion model fails (non-rigid motion, a motion
//! it cannot follow, an occluder its jump test misses), the per-pixel
//! candidates win; where the scene changes at every capture, the first
//! capture does.
//!
//! # Step 3: the variance
//!
//! The variance reported is the chosen candidate's from the noise model
//! plus:
//!
//! - for the track, its error of reading the point at the nearest pixel:
//!   each sample `k` is read at offset `e_k` from the point, so the mean is
//!   off by `sum_k w_k (f(p + e_k) - f(p))` for the scene `f`; with the
//!   bilinear interpolation of the track's own image for `f` (from the
//!   moments of the offsets, [`OffsetMoments`]), squared, less its noise;
//! - where the neighbourhood's cross-validated squared error exceeds the
//!   candidate's model variance by more than
//!   [`FallbackOptions::bias_sigma`] standard errors, that excess: the bias
//!   the model does not see (misregistration, model error); else the excess
//!   of a neighbourhood four times as wide, where it exceeds
//!   [`FallbackOptions::wide_bias_sigma`] standard errors; else the excess
//!   of all the pixels that no neighbourhood flagged, where significant.
//!   The standard error of a mean of `n` pixels' excess is `sqrt(2 / n)
//!   Var d_1` (the excess's noise is dominated by `(d_1 - mu)^2`, whose
//!   variance is `2 Var(d_1)^2` for Gaussian noise). Each excess is shared
//!   out over the neighbourhood in proportion to the pixel's squared lever
//!   in time (the GLS-weighted mean of `k - 1` over its samples): a drift's
//!   bias grows with how far an estimate reaches from capture 1.
//!
//! Where the bias is concentrated in thin structures (the edges of small
//! moving objects at a few photons per level), no neighbourhood sees it
//! against the first capture's noise, and the variance stays short of it;
//! `reproduce robustness` measures where (`docs/results.md`).

use ndarray::{Array2, ArrayView4, Axis};
use rayon::prelude::*;

use super::Reconstruction;
use super::tracked::{
    ChainStats, Sample, TrackInputs, TrackNoise, TrackScratch, TrackedOptions, estimate_track_from,
    own_ramp_where_track_fails, pilot_sweep, shot_var_e2, weights_from_factors,
};
use crate::error::{Error, Result};
use crate::pipeline::{StageTime, TRACK_FIT_SIGMA, timed};
use crate::progress::Progress;
use crate::stack::CaptureStack;

/// How [`reconstruct_with_fallback`] chooses (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FallbackOptions {
    /// Half size of the square neighbourhood over which the own ramp's
    /// squared bias against the track is pooled (step 1).
    pub combine_half_window: usize,
    /// Half size of the neighbourhood over which the cross-validated squared
    /// errors are pooled (steps 2 and 3).
    pub select_half_window: usize,
    /// A pixel leaves the combination only for a candidate better by this
    /// many standard errors over the large window...
    pub select_sigma: f64,
    /// ... or by this many over the small one
    /// ([`FallbackOptions::combine_half_window`]), which sees thin regions
    /// (a band of background whose tracks took a moving object's path) and
    /// has a stricter bound: its 25 pixels are five candidates' worth of
    /// chances for noise.
    pub fine_select_sigma: f64,
    /// The cross-validated excess of the selection's window enters the
    /// variance where it exceeds this many standard errors...
    pub bias_sigma: f64,
    /// ... else that of a window four times as wide where it exceeds this
    /// many; so is the excess that no window flags, over the whole image.
    pub wide_bias_sigma: f64,
    /// Distance in pixels to the nearest neighbour that measures the same
    /// thing, for the track's nearest-pixel error (step 3): 1 on a
    /// monochrome sensor, 2 on a Bayer mosaic, whose neighbours at 1 are of
    /// another colour ([`crate::colour`]). The image's differences over
    /// that distance are divided by it (first order).
    pub same_colour_step_px: usize,
}

impl Default for FallbackOptions {
    fn default() -> Self {
        FallbackOptions {
            combine_half_window: 2,
            select_half_window: 8,
            select_sigma: 2.0,
            fine_select_sigma: 3.0,
            bias_sigma: 1.0,
            wide_bias_sigma: 2.0,
            same_colour_step_px: 1,
        }
    }
}

/// The candidates, in the order of [`Choice::candidate`]'s codes.
pub const CANDIDATES: [&str; 6] = [
    "track with own ramp",
    "own ramp",
    "static ramp",
    "first capture",
    "early ramp (2 captures)",
    "early ramp (4 captures)",
];

/// Captures of the two early ramps.
const EARLY_CAPTURES: [usize; 2] = [2, 4];

/// Which candidate each pixel took.
#[derive(Debug, Clone)]
pub struct Choice {
    /// Index into [`CANDIDATES`].
    pub candidate: Array2<u8>,
    /// Weight of the track in the result (0 where a per-pixel candidate was
    /// taken; `1 - lambda` in the combination).
    pub track_weight: Array2<f32>,
    /// Wall-clock time of each step, in order (`"estimate/candidates"`,
    /// `"estimate/combine"`, `"estimate/choose"`, `"estimate/variance"`).
    pub timings: Vec<StageTime>,
}

/// The GLS-weighted moments of a track's sample offsets `e_k` (nearest
/// pixel minus the point's position) that the bilinear interpolation of an
/// image `f` around the pixel needs: `sum_k w_k (f(p + e_k) - f(p))` is
/// `sum_{axis, side} first[axis][side] * step(axis, side) + sum_{quadrant}
/// cross[quadrant] * twist(quadrant)`, with `step` the one-sided difference
/// towards `side` and `twist` the quadrant's mixed difference.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct OffsetMoments {
    /// `sum w_k |e_k[axis]|` over the samples whose offset on `axis` points
    /// to side 0 (negative) or 1 (positive).
    pub first: [[f32; 2]; 2],
    /// `sum w_k |e_k[0] e_k[1]|` over the samples in quadrant `(side_row,
    /// side_col)`, index `2 side_row + side_col`.
    pub cross: [f32; 4],
}

impl OffsetMoments {
    /// The moments of samples `s` with weights `w`.
    fn of(s: &[Sample], w: &[f64]) -> OffsetMoments {
        let (mut first, mut cross) = ([[0.0f64; 2]; 2], [0.0f64; 4]);
        for (s, &w) in s.iter().zip(w) {
            let (er, ec) = (f64::from(s.offset_px[0]), f64::from(s.offset_px[1]));
            let (sr, sc) = (usize::from(er > 0.0), usize::from(ec > 0.0));
            first[0][sr] += w * er.abs();
            first[1][sc] += w * ec.abs();
            cross[2 * sr + sc] += w * (er * ec).abs();
        }
        OffsetMoments {
            first: first.map(|a| a.map(|v| v as f32)),
            cross: cross.map(|v| v as f32),
        }
    }

    /// `sum_k w_k (f(p + e_k) - f(p))` for the bilinear interpolation of
    /// `at` (the image around the pixel: `at(dr, dc)`, `dr, dc` in -1..=1),
    /// and its variance from `var_at`, each neighbour independent.
    fn interpolation_error(
        &self,
        at: impl Fn(isize, isize) -> f64,
        var_at: impl Fn(isize, isize) -> f64,
    ) -> (f64, f64) {
        let side = |s: usize| if s == 1 { 1isize } else { -1 };
        let f0 = at(0, 0);
        let (mut err, mut own, mut var) = (0.0, 0.0, 0.0);
        for s in 0..2 {
            let mr = f64::from(self.first[0][s]);
            let mc = f64::from(self.first[1][s]);
            err += mr * (at(side(s), 0) - f0) + mc * (at(0, side(s)) - f0);
            own -= mr + mc;
            var += mr * mr * var_at(side(s), 0) + mc * mc * var_at(0, side(s));
        }
        for q in 0..4 {
            let m = f64::from(self.cross[q]);
            if m == 0.0 {
                continue;
            }
            let (dr, dc) = (side(q / 2), side(q % 2));
            err += m * (at(dr, dc) - at(dr, 0) - at(0, dc) + f0);
            own += m;
            var += m * m * (var_at(dr, dc) + var_at(dr, 0) + var_at(0, dc));
        }
        (err, var + own * own * var_at(0, 0))
    }
}

/// One candidate at one pixel: GLS mean (electrons per capture), variance,
/// samples kept and the fit's chi-square.
#[derive(Debug, Clone, Copy, Default)]
struct Est {
    mu: f64,
    var: f64,
    kept: u16,
    chi2: f32,
    /// How far in time the estimate reaches from the truth's: the
    /// GLS-weighted mean of its samples' `capture - 1`.
    lever: f64,
}

impl Est {
    fn of(st: &ChainStats) -> Est {
        if st.len == 0 || st.info <= 0.0 {
            return Est {
                mu: f64::NAN,
                var: f64::INFINITY,
                kept: 0,
                chi2: 0.0,
                lever: 0.0,
            };
        }
        Est {
            mu: st.mean(),
            var: 1.0 / st.info,
            kept: st.len as u16,
            chi2: st.chi2() as f32,
            lever: 0.0,
        }
    }

    /// With the lever of samples `s` at GLS weights `w`.
    fn with_lever(self, s: &[Sample], w: &[f64]) -> Est {
        let lever = s
            .iter()
            .zip(w)
            .map(|(s, w)| w * (s.capture - 1) as f64)
            .sum();
        Est { lever, ..self }
    }

    fn usable(&self) -> bool {
        self.mu.is_finite() && self.var.is_finite()
    }
}

/// Every candidate of one pixel.
#[derive(Debug, Clone, Copy, Default)]
struct PixelCandidates {
    track: Est,
    own: Est,
    static_ramp: Est,
    first: Est,
    early: [Est; 2],
    /// `Cov(T, O)`.
    cov_track_own: f64,
    /// `Cov(T, S)`.
    cov_track_static: f64,
    moments: OffsetMoments,
}

/// `Cov(T, O)` of a track `t` (weights `wt`) and the own ramp `o` (weights
/// `wo`) of flat pixel `pixel`: the track's samples that read `pixel` share
/// that capture's increment with `o`, and (non-destructive) a read with its
/// neighbouring captures' increments.
fn cross_covariance(
    t: &[Sample],
    wt: &[f64],
    o: &[Sample],
    wo: &[f64],
    pixel: usize,
    shot_e2: f64,
    noise: &TrackNoise,
) -> f64 {
    let mut cov = 0.0;
    let mut j0 = 0;
    for (s, &a) in t.iter().zip(wt) {
        let Some(&(_, tap)) = s.taps[..s.n_taps].iter().find(|(q, _)| *q == pixel) else {
            continue;
        };
        while j0 < o.len() && o[j0].capture + 1 < s.capture {
            j0 += 1;
        }
        for (so, &b) in o[j0..].iter().zip(&wo[j0..]) {
            if so.capture > s.capture + 1 {
                break;
            }
            // the own sample's one tap is the pixel's 1 / response: the
            // shared raw increment's read noise reaches both through it
            let own_tap = f64::from(so.taps[0].1);
            let c = if so.capture == s.capture {
                shot_e2 + own_tap * noise.increment_read_var(s.capture)
            } else if noise.destructive {
                0.0
            } else {
                -own_tap * noise.read_var_e2
            };
            cov += a * f64::from(tap) * b * c;
        }
    }
    cov
}

/// Per-thread scratch of [`pixel_candidates`].
struct Scratch {
    track: TrackScratch,
    own: TrackScratch,
    own_kept: Vec<Sample>,
    unused: Vec<Sample>,
    factors: Vec<[f64; 3]>,
    wt: Vec<f64>,
    wo: Vec<f64>,
    ws: Vec<f64>,
    we: Vec<f64>,
}

impl Scratch {
    fn new(captures: usize) -> Scratch {
        Scratch {
            track: TrackScratch::new(captures),
            own: TrackScratch::new(captures),
            own_kept: Vec::with_capacity(captures),
            unused: Vec::new(),
            factors: Vec::with_capacity(captures),
            wt: Vec::with_capacity(captures),
            wo: Vec::with_capacity(captures),
            ws: Vec::with_capacity(captures),
            we: Vec::with_capacity(captures),
        }
    }
}

/// Every candidate of the point seen at `(r, c)` during capture 1.
fn pixel_candidates(
    inputs: &TrackInputs,
    displacement: ArrayView4<f32>,
    opts: &TrackedOptions,
    (r, c): (usize, usize),
    cols: usize,
    sc: &mut Scratch,
) -> PixelCandidates {
    let noise = inputs.noise;
    let plain = TrackedOptions {
        jump_sigma: None,
        ..*opts
    };
    let along = |k: usize| {
        (
            displacement[[k - 1, r, c, 0]],
            displacement[[k - 1, r, c, 1]],
        )
    };
    let t = inputs.track(r, c, along, opts, &mut sc.track);
    // every own sample (the static ramp), then the own ramp to its first
    // jump (from the same pilot) and the early ramps from the same samples
    let s = inputs.track(r, c, |_| (0.0, 0.0), &plain, &mut sc.own);
    let own = &sc.own.samples;
    let o = estimate_track_from(
        own,
        sc.own.pilot,
        &noise,
        opts,
        &mut sc.own_kept,
        Some(&mut sc.factors),
    );
    // the estimates' weights, from their final sweeps' factors
    weights_from_factors(&sc.factors, o.info, &mut sc.wo);
    weights_from_factors(&sc.track.factors, t.info, &mut sc.wt);
    weights_from_factors(&sc.own.factors, s.info, &mut sc.ws);
    let o_samples: &[Sample] = if opts.jump_sigma.is_some() {
        &sc.own_kept
    } else {
        own
    };
    let t_samples: &[Sample] = if opts.jump_sigma.is_some() {
        &sc.track.kept
    } else {
        &sc.track.samples
    };
    let first_is_d1 = own.first().is_some_and(|s| s.capture == 1);
    let first = if first_is_d1 {
        Est {
            mu: own[0].value_e,
            var: own[0].noise_var(shot_var_e2(o.mean(), &noise), &noise),
            kept: 1,
            chi2: 0.0,
            lever: 0.0,
        }
    } else {
        Est::of(&ChainStats::default())
    };
    let early = EARLY_CAPTURES.map(|k| {
        let m = own.iter().take_while(|s| s.capture <= k).count();
        if first_is_d1 && m == k {
            let early = &own[..m];
            let pilot = pilot_sweep(early, &noise);
            let st = estimate_track_from(
                early,
                pilot,
                &noise,
                &plain,
                &mut sc.unused,
                Some(&mut sc.factors),
            );
            weights_from_factors(&sc.factors, st.info, &mut sc.we);
            Est::of(&st).with_lever(early, &sc.we)
        } else {
            Est::of(&ChainStats::default())
        }
    });
    let cov_track_own = cross_covariance(
        t_samples,
        &sc.wt,
        o_samples,
        &sc.wo,
        r * cols + c,
        shot_var_e2(o.mean(), &noise),
        &noise,
    );
    let cov_track_static = cross_covariance(
        t_samples,
        &sc.wt,
        own,
        &sc.ws,
        r * cols + c,
        shot_var_e2(s.mean(), &noise),
        &noise,
    );
    PixelCandidates {
        track: Est::of(&t).with_lever(t_samples, &sc.wt),
        own: Est::of(&o).with_lever(o_samples, &sc.wo),
        static_ramp: Est::of(&s).with_lever(own, &sc.ws),
        first,
        early,
        cov_track_own,
        cov_track_static,
        moments: OffsetMoments::of(t_samples, &sc.wt),
    }
}

/// Means over square windows of half size `h` of the finite entries of a
/// map, from a summed-area table (`O(1)` per pixel).
pub(crate) struct WindowMeans {
    rows: usize,
    cols: usize,
    sum: Vec<f64>,
    count: Vec<u32>,
}

impl WindowMeans {
    /// The table of `map`.
    pub(crate) fn new(map: &Array2<f64>) -> WindowMeans {
        let (rows, cols) = map.dim();
        WindowMeans::from_fn(rows, cols, |i| map[[i / cols, i % cols]])
    }

    /// The table of the map whose entry at flat index `i = r * cols + c` is
    /// `value(i)`. Each row's running sums are formed in parallel, then the
    /// rows are added down the columns: the same additions in the same
    /// order as one raster pass, so the same bits.
    fn from_fn(rows: usize, cols: usize, value: impl Fn(usize) -> f64 + Sync) -> WindowMeans {
        let w = cols + 1;
        let mut sum = vec![0.0; (rows + 1) * w];
        let mut count = vec![0u32; (rows + 1) * w];
        sum[w..]
            .par_chunks_mut(w)
            .zip(count[w..].par_chunks_mut(w))
            .enumerate()
            .for_each(|(r, (srow, crow))| {
                let (mut s, mut n) = (0.0, 0u32);
                for c in 0..cols {
                    let v = value(r * cols + c);
                    if v.is_finite() {
                        s += v;
                        n += 1;
                    }
                    srow[c + 1] = s;
                    crow[c + 1] = n;
                }
            });
        for r in 1..rows {
            let (above, below) = sum.split_at_mut((r + 1) * w);
            for (b, &a) in below[..w].iter_mut().zip(&above[r * w..]) {
                *b += a;
            }
            let (above, below) = count.split_at_mut((r + 1) * w);
            for (b, &a) in below[..w].iter_mut().zip(&above[r * w..]) {
                *b += a;
            }
        }
        WindowMeans {
            rows,
            cols,
            sum,
            count,
        }
    }

    /// The mean and the number of finite entries over the window at `(r, c)`.
    pub(crate) fn at(&self, r: usize, c: usize, h: usize) -> (f64, u32) {
        let w = self.cols + 1;
        let (r0, c0) = (r.saturating_sub(h), c.saturating_sub(h));
        let (r1, c1) = ((r + h + 1).min(self.rows), (c + h + 1).min(self.cols));
        let s = (self.sum[r1 * w + c1] + self.sum[r0 * w + c0])
            - (self.sum[r0 * w + c1] + self.sum[r1 * w + c0]);
        let n = (self.count[r1 * w + c1] + self.count[r0 * w + c0])
            - (self.count[r0 * w + c1] + self.count[r1 * w + c0]);
        (if n > 0 { s / f64::from(n) } else { f64::NAN }, n)
    }
}

/// Runs `f` on every pixel, rows in parallel, into a map.
fn per_pixel(rows: usize, cols: usize, f: impl Fn(usize, usize) -> f64 + Sync) -> Array2<f64> {
    let mut map = Array2::<f64>::zeros((rows, cols));
    map.axis_iter_mut(Axis(0))
        .into_par_iter()
        .enumerate()
        .for_each(|(r, mut row)| {
            for (c, v) in row.iter_mut().enumerate() {
                *v = f(r, c);
            }
        });
    map
}

/// The combination's maps for steps 2 and 3 (flat index `r * cols + c`):
/// value, model variance (mean squared error), covariance with the first
/// capture, and the square of its lever in time ([`Est`]), where the bias
/// that the model does not see is put (step 3).
struct CandidateMaps {
    mu: Vec<f64>,
    var: Vec<f64>,
    cov_first: Vec<f64>,
    lever2: Vec<f64>,
}

/// One candidate's values at a pixel (flat index) for steps 2 and 3: the
/// combination's maps, or a per-pixel candidate read from the pixels'
/// candidates (a GLS mean including the first capture: its covariance with
/// it is its variance), NaN where it is unusable.
#[derive(Clone, Copy)]
enum Candidate<'a> {
    Combined(&'a CandidateMaps),
    Own(&'a [PixelCandidates], fn(&PixelCandidates) -> Est),
}

impl Candidate<'_> {
    fn mu(&self, i: usize) -> f64 {
        match self {
            Candidate::Combined(m) => m.mu[i],
            Candidate::Own(px, pick) => {
                let e = pick(&px[i]);
                if e.usable() { e.mu } else { f64::NAN }
            }
        }
    }

    fn var(&self, i: usize) -> f64 {
        match self {
            Candidate::Combined(m) => m.var[i],
            Candidate::Own(px, pick) => {
                let e = pick(&px[i]);
                if e.usable() { e.var } else { f64::NAN }
            }
        }
    }

    fn cov_first(&self, i: usize) -> f64 {
        match self {
            Candidate::Combined(m) => m.cov_first[i],
            Candidate::Own(..) => self.var(i),
        }
    }

    fn lever2(&self, i: usize) -> f64 {
        match self {
            Candidate::Combined(m) => m.lever2[i],
            Candidate::Own(px, pick) => pick(&px[i]).lever.powi(2),
        }
    }

    /// `(X - d_1)^2 - Var d_1 + 2 Cov(X, d_1)`: unbiased for the mean
    /// squared error of `X` (NaN where either is missing).
    fn cross_validated(&self, first: &Candidate, i: usize) -> f64 {
        let e = self.mu(i) - first.mu(i);
        e * e - first.var(i) + 2.0 * self.cov_first(i)
    }
}

/// The squared sampling error of each pixel's track (less its noise), from
/// the bilinear interpolation of the track's own image around it, read at
/// the neighbours `step` pixels away (those of the pixel's own colour),
/// their differences divided by `step`. A neighbour off the image or
/// without a usable track counts as the pixel itself (no difference).
fn sampling_error(px: &[PixelCandidates], rows: usize, cols: usize, step: usize) -> Array2<f64> {
    let at = |r: usize, c: usize| &px[r * cols + c];
    let s = step as f64;
    per_pixel(rows, cols, |r, c| {
        let p = at(r, c);
        if !p.track.usable() {
            return 0.0;
        }
        let near = |dr: isize, dc: isize| {
            let (rr, cc) = (
                r as isize + dr * step as isize,
                c as isize + dc * step as isize,
            );
            let inside = rr >= 0 && cc >= 0 && (rr as usize) < rows && (cc as usize) < cols;
            let t = if inside {
                at(rr as usize, cc as usize).track
            } else {
                p.track
            };
            if t.usable() { t } else { p.track }
        };
        let (e, v) = p.moments.interpolation_error(
            |dr, dc| {
                let m = near(dr, dc).mu;
                // step 1: the neighbour itself (the same bits as before)
                if step == 1 {
                    m
                } else {
                    p.track.mu + (m - p.track.mu) / s
                }
            },
            |dr, dc| near(dr, dc).var / (s * s),
        );
        (e * e - v).max(0.0)
    })
}

/// A partner of the track in step 1: its estimate and covariance with the
/// track.
type Partner = fn(&PixelCandidates) -> (Est, f64);

/// Step 1: the track combined with the pixel's own ramp or its static ramp,
/// whichever gives the lower mean squared error (see the module docs), and
/// the track's weight `1 - lambda`.
fn combine_track_and_own(
    px: &[PixelCandidates],
    rows: usize,
    cols: usize,
    fopts: &FallbackOptions,
) -> (CandidateMaps, Vec<(f64, u8)>) {
    let h = fopts.combine_half_window;
    let sampling2 = sampling_error(px, rows, cols, fopts.same_colour_step_px.max(1));
    // each partner's squared bias against the track, pooled
    let partners: [Partner; 2] = [
        |p| (p.own, p.cov_track_own),
        |p| (p.static_ramp, p.cov_track_static),
    ];
    let excess: Vec<WindowMeans> = partners
        .iter()
        .map(|partner| {
            WindowMeans::from_fn(rows, cols, |i| {
                let p = &px[i];
                let (o, cov) = partner(p);
                let v = p.track.var + o.var - 2.0 * cov;
                if p.track.usable() && o.usable() && v.is_finite() {
                    let d = o.mu - p.track.mu;
                    d * d - v.max(0.0)
                } else {
                    f64::NAN
                }
            })
        })
        .collect();
    // per pixel: (estimate, mse, covariance with d_1, track weight,
    // partner, lever)
    let combined: Vec<(f64, f64, f64, f64, u8, f64)> = (0..rows * cols)
        .into_par_iter()
        .map(|i| {
            let (r, c) = (i / cols, i % cols);
            let p = &px[i];
            let t = p.track;
            let mut best = if t.usable() {
                (t.mu, t.var + sampling2[[r, c]], t.var, 1.0, 0, t.lever)
            } else {
                (p.own.mu, p.own.var, p.own.var, 0.0, 0, p.own.lever)
            };
            if t.usable() {
                for (k, (partner, excess)) in partners.iter().zip(&excess).enumerate() {
                    let (o, cov) = partner(p);
                    if !o.usable() {
                        continue;
                    }
                    let v = (t.var + o.var - 2.0 * cov).max(0.0);
                    if v <= 1e-12 * o.var {
                        continue; // the same samples (a static track)
                    }
                    let b2 = excess.at(r, c, h).0.max(0.0);
                    let lambda = ((t.var - cov) / (v + b2)).clamp(0.0, 1.0);
                    let mse = t.var - 2.0 * lambda * (t.var - cov)
                        + lambda * lambda * (v + b2)
                        + (1.0 - lambda).powi(2) * sampling2[[r, c]];
                    if mse < best.1 {
                        best = (
                            t.mu + lambda * (o.mu - t.mu),
                            mse,
                            (1.0 - lambda) * t.var + lambda * o.var,
                            1.0 - lambda,
                            k as u8,
                            (1.0 - lambda) * t.lever + lambda * o.lever,
                        );
                    }
                }
            }
            best
        })
        .collect();
    let maps = CandidateMaps {
        mu: combined.iter().map(|b| b.0).collect(),
        var: combined.iter().map(|b| b.1).collect(),
        cov_first: combined.iter().map(|b| b.2).collect(),
        lever2: combined.iter().map(|b| b.5 * b.5).collect(),
    };
    let weight = combined.iter().map(|b| (b.3, b.4)).collect();
    (maps, weight)
}

/// `Cov(O, S)`: the static ramp is the GLS mean of a superset of the own
/// ramp's samples, so the covariance is the static ramp's variance.
fn own_static_covariance(p: &PixelCandidates) -> f64 {
    p.static_ramp.var
}

/// The best candidate found so far at one pixel at one window scale.
#[derive(Clone, Copy)]
struct Leader {
    candidate: u8,
    cv: f64,
}

/// Step 2 (see the module docs): the candidate each pixel takes. The
/// candidates are compared with the combination one at a time (two
/// summed-area tables each, not all of them at once), at both window scales
/// together; a pixel takes the large window's choice where it made one,
/// else the small window's.
fn choose(
    cands: &[Candidate],
    first: &Candidate,
    (rows, cols): (usize, usize),
    fopts: &FallbackOptions,
) -> Vec<u8> {
    let cv0 = WindowMeans::from_fn(rows, cols, |i| cands[0].cross_validated(first, i));
    let scales = [
        (fopts.select_half_window, fopts.select_sigma),
        (fopts.combine_half_window, fopts.fine_select_sigma),
    ];
    let mut leaders: Vec<[Leader; 2]> = (0..rows * cols)
        .into_par_iter()
        .map(|i| {
            let (r, c) = (i / cols, i % cols);
            scales.map(|(h, _)| Leader {
                candidate: 0,
                cv: cv0.at(r, c, h).0,
            })
        })
        .collect();
    for (k, x) in cands.iter().enumerate().skip(1) {
        let cv = WindowMeans::from_fn(rows, cols, |i| x.cross_validated(first, i));
        // the noise of a difference of two candidates' errors: 2 (X - Y)(d_1 - mu)
        let diff_noise = WindowMeans::from_fn(rows, cols, |i| {
            let d = cands[0].mu(i) - x.mu(i);
            4.0 * d * d * first.var(i)
        });
        leaders.par_iter_mut().enumerate().for_each(|(i, lead)| {
            if !first.mu(i).is_finite() || !x.mu(i).is_finite() {
                return;
            }
            let (r, c) = (i / cols, i % cols);
            for ((h, sigma), lead) in scales.into_iter().zip(lead.iter_mut()) {
                let (m0, _) = cv0.at(r, c, h);
                let (mi, n) = cv.at(r, c, h);
                let (noise, _) = diff_noise.at(r, c, h);
                let se = (noise.max(0.0) / f64::from(n.max(1))).sqrt();
                if m0 - mi > sigma * se && mi < lead.cv {
                    *lead = Leader {
                        candidate: k as u8,
                        cv: mi,
                    };
                }
            }
        });
    }
    leaders
        .into_par_iter()
        .enumerate()
        .map(|(i, lead)| {
            let usable = |k: usize| cands[k].mu(i).is_finite();
            let mut best = lead
                .iter()
                .map(|l| usize::from(l.candidate))
                .find(|&k| k != 0)
                .unwrap_or(0);
            if !usable(best) {
                best = (0..cands.len()).find(|&k| usable(k)).unwrap_or(0);
            }
            best as u8
        })
        .collect()
}

/// Step 3 (see the module docs): each pixel's variance, its chosen
/// candidate's model variance plus the excess that cross-validation against
/// the first capture finds beyond it. The excess is read at two scales: the
/// window of [`FallbackOptions::select_half_window`] where it is significant
/// at [`FallbackOptions::bias_sigma`], else the window four times as wide
/// at [`FallbackOptions::wide_bias_sigma`]. What neither window flags (a
/// bias too small to show in a window against the first capture's noise)
/// is read once more over all the unflagged pixels that chose the candidate
/// and, where significant, added to them. Each excess is shared out in
/// proportion to the pixel's squared lever in time (a drift's bias grows
/// with how far the estimate reaches from capture 1). The candidates' tables
/// are made one candidate at a time.
fn honest_variance(
    cands: &[Candidate],
    first: &Candidate,
    choice: &[u8],
    (rows, cols): (usize, usize),
    fopts: &FallbackOptions,
) -> Vec<f64> {
    let vd1 = WindowMeans::from_fn(rows, cols, |i| first.var(i));
    let h = fopts.select_half_window;
    // the flagged windows' excess per pixel, NaN where neither flags it
    let mut flagged = vec![f64::NAN; rows * cols];
    for (k, x) in cands.iter().enumerate() {
        let windows = WindowMeans::from_fn(rows, cols, |i| x.cross_validated(first, i) - x.var(i));
        let levers = WindowMeans::from_fn(rows, cols, |i| x.lever2(i));
        flagged.par_iter_mut().enumerate().for_each(|(i, f)| {
            if usize::from(choice[i]) != k {
                return;
            }
            if !first.mu(i).is_finite() {
                *f = 0.0;
                return;
            }
            let (r, c) = (i / cols, i % cols);
            for (scale, sigma) in [(h, fopts.bias_sigma), (4 * h, fopts.wide_bias_sigma)] {
                let (e, n) = windows.at(r, c, scale);
                let se = (2.0 / f64::from(n.max(1))).sqrt() * vd1.at(r, c, scale).0;
                if e > sigma * se {
                    *f = share(e, levers.at(r, c, scale).0, x.lever2(i));
                    return;
                }
            }
        });
    }
    let residual = residual_excess(cands, first, choice, &flagged, fopts);
    (0..rows * cols)
        .into_par_iter()
        .map(|i| {
            let k = usize::from(choice[i]);
            let v = cands[k].var(i);
            let f = flagged[i];
            if f.is_finite() {
                v + f
            } else {
                let (e, mean_lever2) = residual[k];
                v + share(e, mean_lever2, cands[k].lever2(i))
            }
        })
        .collect()
}

/// A pooled excess shared out to a pixel by its squared lever.
fn share(excess: f64, mean_lever2: f64, lever2: f64) -> f64 {
    if mean_lever2 > 0.0 {
        excess * lever2 / mean_lever2
    } else {
        excess
    }
}

/// Per candidate, `(excess, mean squared lever)` over the pixels that chose
/// it and that no window flagged (`flagged` NaN): the mean cross-validated
/// excess where it is significant at [`FallbackOptions::wide_bias_sigma`],
/// else 0.
fn residual_excess(
    cands: &[Candidate],
    first: &Candidate,
    choice: &[u8],
    flagged: &[f64],
    fopts: &FallbackOptions,
) -> Vec<(f64, f64)> {
    (0..cands.len())
        .into_par_iter()
        .map(|k| {
            let x = &cands[k];
            let (mut s, mut l, mut vd1, mut n) = (0.0, 0.0, 0.0, 0usize);
            for (i, (&chosen, &f)) in choice.iter().zip(flagged).enumerate() {
                if usize::from(chosen) != k || !f.is_nan() {
                    continue;
                }
                let (e, v1) = (x.cross_validated(first, i) - x.var(i), first.var(i));
                if e.is_finite() && v1.is_finite() {
                    s += e;
                    l += x.lever2(i);
                    vd1 += v1;
                    n += 1;
                }
            }
            if n == 0 {
                return (0.0, 0.0);
            }
            let n = n as f64;
            let (e, se) = (s / n, (2.0 / n).sqrt() * vd1 / n);
            (
                if e > fopts.wide_bias_sigma * se {
                    e
                } else {
                    0.0
                },
                l / n,
            )
        })
        .collect()
}

/// Where a local trajectory's track fails its goodness of fit (also with its
/// samples corrected for their nearest-pixel offsets), its own ramp takes
/// its place as the track ([`own_ramp_where_track_fails`], only on the
/// pixels of `local`): a background point given a moving object's
/// trajectory runs over the background ahead of it in stretches too short
/// for the jump test, a band too thin for the cross-validation's windows.
fn own_ramp_where_local_track_fails(
    stack: &CaptureStack,
    displacement: ArrayView4<f32>,
    local: &Array2<bool>,
    opts: &TrackedOptions,
    px: &mut [PixelCandidates],
) -> Result<()> {
    let (rows, cols) = local.dim();
    let s = TrackInputs::new(stack).out_scale;
    let mut t = Reconstruction {
        image_dv: Array2::from_shape_fn((rows, cols), |(r, c)| {
            let e = px[r * cols + c].track;
            if e.usable() { (e.mu * s) as f32 } else { 0.0 }
        }),
        variance_dv2: Some(Array2::from_shape_fn((rows, cols), |(r, c)| {
            (px[r * cols + c].track.var * s * s) as f32
        })),
        chi2: Some(Array2::from_shape_fn((rows, cols), |(r, c)| {
            px[r * cols + c].track.chi2
        })),
        dof: Some(Array2::from_shape_fn((rows, cols), |(r, c)| {
            px[r * cols + c].track.kept.saturating_sub(1)
        })),
        kept_reads: Array2::from_shape_fn((rows, cols), |(r, c)| px[r * cols + c].track.kept),
    };
    let before = t.image_dv.clone();
    own_ramp_where_track_fails(stack, &mut t, displacement, opts, TRACK_FIT_SIGMA, local)?;
    for (i, (a, b)) in before.iter().zip(t.image_dv.iter()).enumerate() {
        if a.to_bits() != b.to_bits() {
            let p = &mut px[i];
            p.track = p.own;
            p.cov_track_own = p.own.var;
            p.cov_track_static = own_static_covariance(p);
            p.moments = OffsetMoments::default();
        }
    }
    Ok(())
}

/// The tracked estimate with its per-pixel fallbacks (see the module docs).
/// Returns the reconstruction (its `kept_reads`, `chi2` and `dof` those of
/// the candidate each pixel took; the combination's those of the track) and
/// the choice maps.
pub fn reconstruct_with_fallback(
    stack: &CaptureStack,
    displacement: ArrayView4<f32>,
    local: Option<&Array2<bool>>,
    opts: &TrackedOptions,
    fopts: &FallbackOptions,
    progress: &dyn Progress,
) -> Result<(Reconstruction, Choice)> {
    let (n, rows, cols) = (stack.captures(), stack.rows(), stack.cols());
    if displacement.dim() != (n, rows, cols, 2) {
        return Err(Error::param(
            "motion",
            format!(
                "displacement field of shape {:?}: the stack needs {:?} (captures, rows, cols, 2)",
                displacement.dim(),
                (n, rows, cols, 2)
            ),
        ));
    }
    let inputs = TrackInputs::new(stack);
    let mut timings = Vec::new();
    let px = timed(&mut timings, "estimate/candidates", || -> Result<_> {
        progress.start("tracks and per-pixel candidates", rows as u64);
        let mut px = vec![PixelCandidates::default(); rows * cols];
        px.par_chunks_mut(cols.max(1)).enumerate().for_each_init(
            || Scratch::new(n),
            |sc, (r, row)| {
                for (c, p) in row.iter_mut().enumerate() {
                    *p = pixel_candidates(&inputs, displacement, opts, (r, c), cols, sc);
                }
                progress.inc(1);
            },
        );
        progress.finish();
        if let Some(local) = local {
            own_ramp_where_local_track_fails(stack, displacement, local, opts, &mut px)?;
        }
        Ok(px)
    })?;
    let (combined, weight) = timed(&mut timings, "estimate/combine", || {
        combine_track_and_own(&px, rows, cols, fopts)
    });
    let own = |pick: fn(&PixelCandidates) -> Est| Candidate::Own(&px, pick);
    let first = own(|p| p.first);
    let cands = [
        Candidate::Combined(&combined),
        own(|p| p.own),
        own(|p| p.static_ramp),
        own(|p| p.first),
        own(|p| p.early[0]),
        own(|p| p.early[1]),
    ];
    let choice = timed(&mut timings, "estimate/choose", || {
        choose(&cands, &first, (rows, cols), fopts)
    });
    let var = timed(&mut timings, "estimate/variance", || {
        honest_variance(&cands, &first, &choice, (rows, cols), fopts)
    });
    let s = inputs.out_scale;
    let mut rec = Reconstruction {
        image_dv: Array2::zeros((rows, cols)),
        variance_dv2: Some(Array2::zeros((rows, cols))),
        chi2: Some(Array2::zeros((rows, cols))),
        dof: Some(Array2::zeros((rows, cols))),
        kept_reads: Array2::zeros((rows, cols)),
    };
    let mut track_weight = Array2::<f32>::zeros((rows, cols));
    for r in 0..rows {
        for c in 0..cols {
            let i = r * cols + c;
            let p = &px[i];
            let k = choice[i];
            let (w, partner) = weight[i];
            let e = match k {
                0 if w >= 0.5 => p.track,
                0 if partner == 1 => p.static_ramp,
                0 | 1 => p.own,
                2 => p.static_ramp,
                3 => p.first,
                4 => p.early[0],
                _ => p.early[1],
            };
            let (m, v) = (cands[usize::from(k)].mu(i), var[i]);
            rec.image_dv[[r, c]] = if m.is_finite() { (m * s) as f32 } else { 0.0 };
            rec.variance_dv2.as_mut().expect("set")[[r, c]] = if m.is_finite() {
                (v * s * s) as f32
            } else {
                f32::INFINITY
            };
            rec.chi2.as_mut().expect("set")[[r, c]] = e.chi2;
            rec.dof.as_mut().expect("set")[[r, c]] = e.kept.saturating_sub(1);
            rec.kept_reads[[r, c]] = e.kept;
            track_weight[[r, c]] = if k == 0 { w as f32 } else { 0.0 };
        }
    }
    Ok((
        rec,
        Choice {
            candidate: Array2::from_shape_vec((rows, cols), choice).expect("rows x cols"),
            track_weight,
            timings,
        },
    ))
}

#[cfg(test)]
mod tests;
