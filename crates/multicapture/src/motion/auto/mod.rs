//! Motion estimation that survives the noise of a multi-capture stack
//! (`--motion auto`): global parametric motion for camera shake plus dense
//! local residual motion for moving objects, sub-pixel, from accumulated
//! differentials.
//!
//! The paper (section II, appendix `calculateMVFpix`) matches 3x3 blocks of
//! single differential frames `d_k = Q_k - Q_{k-1}`; at its light level a
//! block's signal is drowned in the ~85 e- of a difference's read noise and
//! the matcher returns the zero vector. Its conclusion names the remedies that
//! this module implements (DESIGN.md section 4):
//!
//! 1. **Evidence that is not drowned in noise.** Captures are summed in groups
//!    of `g` consecutive differentials, `S_j = Q_b - Q_a` (in non-destructive
//!    mode the read noise telescopes: `Var = g mu + 2 sigma_r^2`), with `g`
//!    the smallest size whose Cramer-Rao bound on a translation, computed from
//!    the data's own gradients and noise model, meets a target
//!    ([`AutoMotionOptions::target_global_px`]). The local stage always uses
//!    four groups and chooses its tile side from the bound
//!    (`target_local_px`; see `LOCAL_GROUP_COUNT` for why).
//! 2. **Global model** ([`GlobalModelKind`]: translation, rotation +
//!    translation, affine) per group, fitted to a high-SNR template by robust
//!    (Huber, IRLS), noise-weighted, coarse-to-fine inverse-compositional
//!    Lucas-Kanade ([`global`](self) module docs). The template starts as the
//!    mean of all captures `Q_N / N` and is rebuilt from the motion-compensated
//!    groups; template and motion are iterated `passes` times. Because that
//!    first template is blurred by the motion (a fine periodic texture can
//!    average out in it entirely), the first pass is also run by tracking,
//!    each group against the compensated mean of the earlier ones from the
//!    extrapolated motion; the tracked start is kept where its robust loss is
//!    lower by more than chance. The motion is kept only if the groups' fitted
//!    parameters differ by more than their noise (a Wald test with `m (J - 1)`
//!    degrees of freedom) and its compensated template does not fit the data
//!    grossly worse than the static one (fits that landed on aliases of a
//!    periodic texture differ significantly too), so a static scene gives
//!    exactly zero (and its
//!    fit stops refining once neither the translation nor the richer
//!    model's pre-test passes at the pre-test's lowered threshold); a richer
//!    model (rotation, affine) must pass the same test on its extra
//!    parameters *and* lower the robust loss below the translation's by more
//!    than its extra parameters would by chance (a fit that went astray can
//!    jitter "significantly" while fitting worse). The rich fit is only run
//!    when a one-step estimate of its extra parameters (one Gauss-Newton step
//!    per group from the translation) passes the same Wald test at a lower
//!    threshold.
//! 3. **Local residual motion** where the data demand it: tiles matched on the
//!    globally compensated group means, penalised toward the predicted vector,
//!    sub-pixel refined, accepted by a likelihood-ratio test, then assigned per
//!    pixel (see the `local` module). Each capture of a local group is
//!    compensated by its own global warp before the group is averaged (a
//!    scene stepping by whole pixels inside a group would otherwise leave a
//!    blurred mean that the test reads as local motion), with the read noise
//!    that differing warps leave in the sum modelled.
//! 4. **Time**: per-capture motion is interpolated linearly between group
//!    centres and referred to capture 1, so `displacement[0] = 0`. Where a
//!    local trajectory passes near half a pixel, each capture's own
//!    increments choose between the two nearest whole pixels
//!    (`whole_pixel_captures`: a motion sampled once per capture, as in the
//!    paper's model, steps by whole pixels, and the tracked estimator reads
//!    the nearest one). Where the global model is a translation fitted on
//!    groups of several captures, each capture makes the same choice for
//!    all the pixels that follow it, judged against the global template
//!    (`whole_pixel_global_captures`).
//!
//! # Sign convention
//! As in [`crate::stack`]: the scene point seen at `(r, c)` during capture 1
//! is seen at `(r, c) + displacement[k, r, c]` during capture `k + 1`.
//!
//! # Cost
//! The global stage costs, per pass, one Gauss-Newton sum per iteration,
//! pyramid level and group over the pixels it uses, plus a few full-image
//! passes per group (template, outlier mask, losses). Data beyond the
//! precision target buys nothing: each registration uses every `k`-th pixel
//! of a row-scrambled lattice, `k` (1 to 16) chosen so that the Cramer-Rao
//! bound of the subsample still meets the target (`fit_stride`), so on a
//! large or bright image the Gauss-Newton sums grow more slowly than the
//! pixel count. Iterations stop after a step of half a standard deviation
//! on the finest level (a tenth on coarser ones); a
//! refinement pass that another follows takes one step per group (the
//! one-step estimator: its fits only feed the next pass). Global
//! groups are `N / g`, so their cost grows with captures only as fast as
//! the groups the SNR allows. The local stage costs pixels x groups (four) x
//! `(2 radius + 1)^2` per pass (passes end when no tile is accepted) for
//! the tiles whose misfit under the global model could pass its test; where
//! no tile's could (camera shake, rotation, a scene that moves as a whole),
//! it costs a few passes over the pixels x groups. The
//! motion magnitude enters only through the pyramid depth (capture-to-capture
//! motion up to about `2^(levels-1)` pixels is caught by the pyramid; the
//! local search follows an object by `radius` pixels per group beyond its
//! extrapolated velocity). Sums are formed over fixed row blocks and added
//! in order, so the field has the same bits on any thread count.
//!
//! # Saturation
//! A pixel whose well reaches the saturation level has no data from that read
//! on (NaN internally): it is left out of every fit.

mod global;
mod local;
mod plane;
#[cfg(test)]
mod tests;

use ndarray::{Array2, Array4};
use rayon::prelude::*;

pub use global::{GlobalModel, GlobalModelKind};

use crate::error::{Error, Result};
use crate::estimate::tracked::fit_is_plausible;
use crate::pipeline::{StageTime, timed};
use crate::progress::Progress;
use crate::stack::{CaptureStack, ReadMode};
use global::{NoiseModel, RegSettings, template_pyramid};
use plane::{
    Plane, Pull, PulledMean, RowPair, ShiftedTaps, bilinear_taps, pulled_mean, round_nonnegative,
};

/// Settings of [`estimate_motion`]. `None` fields are chosen from the data's SNR.
#[derive(Debug, Clone, PartialEq)]
pub struct AutoMotionOptions {
    /// The global model fitted per capture group.
    pub model: GlobalModelKind,
    /// Whether to estimate local residual motion (moving objects).
    pub local: bool,
    /// Captures per group for the global fit (`None`: from the SNR).
    pub global_group: Option<usize>,
    /// Captures per group for the local fit (`None`: a quarter of the
    /// captures, four groups).
    pub local_group: Option<usize>,
    /// Side of a local tile in pixels (`None`: from the SNR, 8 to 16).
    pub tile_px: Option<usize>,
    /// Pyramid levels of the global fit (`None`: as many as keep the coarsest
    /// level at least 16 pixels, at most 4).
    pub pyramid_levels: Option<usize>,
    /// Template <-> motion iterations (global and local), at least 1. A
    /// global refinement pass (after the first) that another follows takes
    /// one Gauss-Newton step per group (the one-step estimator); the first
    /// and the last converge.
    pub passes: usize,
    /// Target standard deviation (pixels, Cramer-Rao bound) of a group's
    /// global translation, used to choose `global_group`.
    pub target_global_px: f64,
    /// Target standard deviation (pixels) of a median tile's vector, used to
    /// choose `tile_px`.
    pub target_local_px: f64,
    /// Local search radius (pixels) around the predicted vector in the first pass.
    pub search_radius_px: usize,
    /// Strength of the penalty toward the predicted vector, in units of the
    /// standard deviation of a tile's chi-square (`sqrt(2 n)`) per pixel^2.
    pub penalty_scale: f64,
    /// Huber threshold, in standard deviations of the residual.
    pub huber_k: f64,
    /// How far (in standard deviations of the chi-square under "no motion")
    /// a fit must lower the loss to be kept.
    pub significance_sigma: f64,
}

impl Default for AutoMotionOptions {
    fn default() -> Self {
        AutoMotionOptions {
            model: GlobalModelKind::Affine,
            local: true,
            global_group: None,
            local_group: None,
            tile_px: None,
            pyramid_levels: None,
            passes: 3,
            target_global_px: 0.02,
            target_local_px: 0.1,
            search_radius_px: 2,
            penalty_scale: 0.5,
            huber_k: 2.5,
            significance_sigma: 5.0,
        }
    }
}

impl AutoMotionOptions {
    fn validate(&self, captures: usize) -> Result<()> {
        let group_ok = |g: Option<usize>| g.is_none_or(|g| (1..=captures).contains(&g));
        if !group_ok(self.global_group) {
            return Err(Error::param(
                "global_group",
                format!(
                    "{:?} (valid: 1 to {captures} captures, or auto)",
                    self.global_group
                ),
            ));
        }
        if !group_ok(self.local_group) {
            return Err(Error::param(
                "local_group",
                format!(
                    "{:?} (valid: 1 to {captures} captures, or auto)",
                    self.local_group
                ),
            ));
        }
        if self.tile_px.is_some_and(|t| !(2..=256).contains(&t)) {
            return Err(Error::param(
                "tile_px",
                format!("{:?} (valid: 2 to 256 pixels, or auto)", self.tile_px),
            ));
        }
        if self.pyramid_levels.is_some_and(|l| !(1..=8).contains(&l)) {
            return Err(Error::param(
                "pyramid_levels",
                format!("{:?} (valid: 1 to 8, or auto)", self.pyramid_levels),
            ));
        }
        if !(1..=10).contains(&self.passes) {
            return Err(Error::param(
                "passes",
                format!("{} (valid: 1 to 10)", self.passes),
            ));
        }
        for (name, v) in [
            ("target_global_px", self.target_global_px),
            ("target_local_px", self.target_local_px),
            ("huber_k", self.huber_k),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(Error::param(
                    name,
                    format!("{v} (must be a positive number)"),
                ));
            }
        }
        for (name, v) in [
            ("penalty_scale", self.penalty_scale),
            ("significance_sigma", self.significance_sigma),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(Error::param(name, format!("{v} (must be >= 0)")));
            }
        }
        if self.search_radius_px > 16 {
            return Err(Error::param(
                "search_radius_px",
                format!("{} (valid: 0 to 16)", self.search_radius_px),
            ));
        }
        Ok(())
    }
}

/// The estimated motion of a stack.
#[derive(Debug, Clone)]
pub struct AutoMotion {
    /// Where the scene point seen at pixel `(r, c)` during capture 1 is during
    /// capture `k + 1`, relative to `(r, c)`: shape `(N, rows, cols, 2)` as
    /// `(drow, dcol)` in pixels; `[0, ..] = 0`.
    pub displacement: Array4<f32>,
    /// The global model per capture (identity for capture 1).
    pub global: Vec<GlobalModel>,
    /// Per pixel: whether a local residual motion was used.
    pub local_mask: Array2<bool>,
    /// Whether the global fit passed its significance test (else identity).
    pub global_significant: bool,
    /// Captures per group used by the global fit.
    pub global_group: usize,
    /// Captures per group used by the local fit.
    pub local_group: usize,
    /// Tile side (pixels) used by the local fit.
    pub tile_px: usize,
    /// Wall-clock time of each stage, in order (`"motion/prepare"`,
    /// `"motion/global"`, `"motion/local"`, `"motion/displacement"`).
    pub timings: Vec<StageTime>,
}

/// Consecutive captures `a + 1 ..= b` (1-based capture indices), summed.
#[derive(Debug, Clone, Copy)]
struct Group {
    a: usize,
    b: usize,
}

impl Group {
    fn size(&self) -> usize {
        self.b - self.a
    }
    /// Mid-time in capture units (capture `k` is at time `k`).
    fn centre(&self) -> f64 {
        (self.a + 1 + self.b) as f64 / 2.0
    }
}

/// Splits `n` captures into `floor(n / g)` groups of `g` or `g + 1`.
fn make_groups(n: usize, g: usize) -> Vec<Group> {
    let count = (n / g.max(1)).max(1);
    (0..count)
        .map(|j| Group {
            a: (j * n + count / 2) / count,
            b: ((j + 1) * n + count / 2) / count,
        })
        .collect()
}

/// For time `t`, the segment `s` and weight `w` with value
/// `(1 - w) v[s] + w v[s + 1]` (linear extrapolation at the ends).
fn time_weights(centres: &[f64], t: f64) -> (usize, f64) {
    if centres.len() < 2 {
        return (0, 0.0);
    }
    let mut s = 0;
    while s + 2 < centres.len() && t > centres[s + 1] {
        s += 1;
    }
    (s, (t - centres[s]) / (centres[s + 1] - centres[s]))
}

/// The stack in electrons, with what the fits need to know about its noise.
struct Prepared {
    /// Cumulative charge `Q_0 = 0, Q_1, ..., Q_N`, NaN from saturation on.
    q: Vec<Plane>,
    rows: usize,
    cols: usize,
    n: usize,
    mode: ReadMode,
    read_var: f64,
}

impl Prepared {
    #[allow(clippy::needless_range_loop)] // one pixel index into all N planes
    fn new(stack: &CaptureStack) -> Prepared {
        let (n, rows, cols) = (stack.captures(), stack.rows(), stack.cols());
        let sat = stack.meta().saturation_e();
        // (separate zeroed allocations, in parallel: cloning one plane
        // would copy it)
        let mut q: Vec<Plane> = (0..=n)
            .into_par_iter()
            .map(|_| Plane::filled(rows, cols, 0.0))
            .collect();
        // row r of every plane Q_1..Q_N, filled in parallel over rows
        let mut row_planes: Vec<Vec<&mut [f32]>> =
            (0..rows).map(|_| Vec::with_capacity(n)).collect();
        for plane in q[1..].iter_mut() {
            for (r, row) in plane.data.chunks_mut(cols.max(1)).enumerate() {
                row_planes[r].push(row);
            }
        }
        let mode = stack.meta().mode;
        row_planes
            .into_par_iter()
            .enumerate()
            .for_each(|(r, mut planes)| {
                // per column: the well at read k and at read k - 1, the sum
                // of the increments so far and whether the well has filled
                // (the arithmetic of `pixel_increments_e`, a row at a time)
                let mut well = vec![0.0; cols];
                let mut previous = vec![0.0; cols];
                let mut cum = vec![0.0f64; cols];
                let mut saturated = vec![false; cols];
                let nondestructive = mode == ReadMode::Nondestructive;
                for (k, plane) in (1..=n).zip(planes.iter_mut()) {
                    stack.row_wells_e(k, r, &mut well);
                    // (slices zipped, the mode tested once per row: a loop
                    // the compiler vectorizes)
                    for ((((q, cum), saturated), &well), &previous) in plane
                        .iter_mut()
                        .zip(cum.iter_mut())
                        .zip(saturated.iter_mut())
                        .zip(well.iter())
                        .zip(previous.iter())
                    {
                        *cum += if nondestructive {
                            well - previous
                        } else {
                            well
                        };
                        *saturated |= sat.is_some_and(|s| well >= s);
                        *q = if *saturated { f32::NAN } else { *cum as f32 };
                    }
                    std::mem::swap(&mut well, &mut previous);
                }
            });
        Prepared {
            q,
            rows,
            cols,
            n,
            mode: stack.meta().mode,
            read_var: stack.meta().read_variance_e2(),
        }
    }

    /// Read variance of a sum of `g` consecutive increments.
    fn group_read_var(&self, g: usize) -> f64 {
        match self.mode {
            ReadMode::Nondestructive => 2.0 * self.read_var,
            ReadMode::Destructive => g as f64 * self.read_var,
        }
    }

    /// Mean charge per capture over the group.
    fn group_mean(&self, g: &Group) -> Plane {
        let s = 1.0 / g.size() as f32;
        // (collected, not written into a zeroed plane: one pass over memory)
        let data = self.q[g.b]
            .data
            .iter()
            .zip(&self.q[g.a].data)
            .map(|(&hi, &lo)| (hi - lo) * s)
            .collect();
        Plane {
            rows: self.rows,
            cols: self.cols,
            data,
        }
    }

    /// Variance model of a group mean (electrons^2 per capture^2).
    fn group_noise(&self, g: &Group) -> NoiseModel {
        let s = g.size() as f64;
        NoiseModel {
            alpha: 1.0 / s,
            beta: self.group_read_var(g.size()) / (s * s),
        }
    }
}

/// Cramer-Rao standard deviation (pixels) of a translation estimated from
/// the pixels of `rect` of the template (gradients `gr, gc`, values `t`), for
/// a residual variance `var(t)`. The template's own noise inflates its squared
/// gradients by `tvar(t) / 2` per component (central differences of
/// independent pixels), which is subtracted so that a noise-only template
/// shows no information.
fn translation_crb(
    t: &Plane,
    gr: &Plane,
    gc: &Plane,
    rect: (usize, usize, usize, usize),
    var: impl Fn(f32) -> f64,
    tvar: impl Fn(f32) -> f64,
) -> f64 {
    let (mut a, mut b, mut d) = (0.0, 0.0, 0.0);
    for r in rect.0..rect.1 {
        for c in rect.2..rect.3 {
            let i = r * t.cols + c;
            let (x, y, v) = (gr.data[i], gc.data[i], t.data[i]);
            if x.is_nan() || y.is_nan() || v.is_nan() {
                continue;
            }
            let w = 1.0 / var(v);
            let (x, y) = (f64::from(x), f64::from(y));
            let bias = 0.5 * tvar(v);
            a += w * (x * x - bias);
            b += w * x * y;
            d += w * (y * y - bias);
        }
    }
    // smallest eigenvalue of [[a, b], [b, d]]
    let lmin = 0.5 * (a + d) - (0.25 * (a - d).powi(2) + b * b).sqrt();
    if lmin > 0.0 {
        1.0 / lmin.sqrt()
    } else {
        f64::INFINITY
    }
}

/// Estimates the motion of the scene over the stack (see the module docs):
/// the stages [`Setup::prepare`] (groups and templates), [`choose_global`]
/// (the global fit and its model), [`global_per_capture`], [`local_stage`]
/// (the local field), [`per_capture_displacement`] (the interpolation in
/// time) and [`choose_whole_pixels`], in that order.
pub fn estimate_motion(
    stack: &CaptureStack,
    opts: &AutoMotionOptions,
    progress: &dyn Progress,
) -> Result<AutoMotion> {
    opts.validate(stack.captures())?;
    let mut timings = Vec::new();
    let setup = timed(&mut timings, "motion/prepare", || {
        Setup::prepare(stack, opts)
    });
    let global = timed(&mut timings, "motion/global", || {
        let chosen = choose_global(&setup, progress);
        global_per_capture(&setup, chosen)
    });
    let local = timed(&mut timings, "motion/local", || {
        local_stage(&setup, &global, progress)
    });
    let displacement = timed(&mut timings, "motion/displacement", || -> Result<_> {
        let mut displacement = per_capture_displacement(&setup, &global.per_capture, &local)?;
        choose_whole_pixels(&setup, &global, &local, &mut displacement);
        Ok(displacement)
    })?;
    let (rows, cols) = (setup.rows, setup.cols);
    let local_mask = match &local.field {
        Some(f) => Array2::from_shape_vec((rows, cols), f.mask.clone())
            .map_err(|e| Error::InvalidStack(format!("internal shape error: {e}")))?,
        None => Array2::from_elem((rows, cols), false),
    };
    Ok(AutoMotion {
        displacement,
        global: global.per_capture,
        local_mask,
        global_significant: global.significant,
        global_group: global.group_size,
        local_group: local.group_size,
        tile_px: local.tile,
        timings,
    })
}

/// What every stage of [`estimate_motion`] reads: the stack's charge per
/// group, the static template, the noise models and the first global
/// groups.
struct Setup<'o> {
    opts: &'o AutoMotionOptions,
    data: Prepared,
    n: usize,
    rows: usize,
    cols: usize,
    /// The static template: mean charge per capture over the whole exposure.
    mean_all: Plane,
    /// The noise of the static template.
    static_noise: NoiseModel,
    /// The noise of a motion-compensated template.
    moving_noise: NoiseModel,
    /// Pyramid levels of the global fits.
    levels: usize,
    /// The first global fit's group size, its fits' lattice stride, and the
    /// stride of its tracked start.
    first_group: usize,
    first_stride: usize,
    tracked_stride: usize,
    /// The rich model's parameters beyond the translation.
    extra: &'static [usize],
}

impl<'o> Setup<'o> {
    /// Stage 1, prepare groups: the charge per capture, the static template
    /// and the smallest group whose translation bound meets the target.
    fn prepare(stack: &CaptureStack, opts: &'o AutoMotionOptions) -> Setup<'o> {
        let n = stack.captures();
        let data = Prepared::new(stack);
        let (rows, cols) = (data.rows, data.cols);
        let per_capture_read = data.group_read_var(1);
        let mean_all = data.group_mean(&Group { a: 0, b: n });
        let nf = n as f64;
        let static_noise = NoiseModel {
            alpha: 1.0 / nf,
            beta: data.group_read_var(n) / (nf * nf),
        };
        let moving_noise = NoiseModel {
            alpha: 1.0 / nf,
            beta: per_capture_read / nf,
        };
        let levels = opts.pyramid_levels.unwrap_or_else(|| {
            let mut l = 1;
            while l < 4 && rows.min(cols) >> l >= 16 {
                l += 1;
            }
            l
        });
        let extra: &[usize] = if opts.model == GlobalModelKind::Euclidean {
            &[0]
        } else {
            &[0, 1, 3, 4]
        };
        let mut setup = Setup {
            opts,
            data,
            n,
            rows,
            cols,
            mean_all,
            static_noise,
            moving_noise,
            levels,
            first_group: 0,
            first_stride: 1,
            tracked_stride: 1,
            extra,
        };
        // (A first pass on fewer, larger groups would be cheaper, but a
        // group whose captures straddle a whole-pixel step of a fine
        // periodic texture averages the texture out, and the fit locks onto
        // an alias: measured on the paper's checker, rmse 59 instead of 1.5.
        // The smallest group that meets the target is also the least
        // blurred.)
        let (first_group, first_stride, first_crb) = match opts.global_group {
            Some(g) => (g, 1, f64::INFINITY),
            None => setup.choose_group(&setup.mean_all, static_noise),
        };
        setup.first_group = first_group;
        setup.first_stride = first_stride;
        setup.tracked_stride = tracked_start_stride(first_crb, first_stride, (rows, cols));
        setup
    }

    /// The smallest group whose translation bound against `tmpl` meets the
    /// target: (group size, its fits' lattice stride, its translation bound
    /// in px; see [`fit_stride`]).
    fn choose_group(&self, tmpl: &Plane, tnoise: NoiseModel) -> (usize, usize, f64) {
        let &Setup {
            opts,
            ref data,
            n,
            rows,
            cols,
            ..
        } = self;
        let (gr, gc) = tmpl.gradient();
        let max_g = (n / 2).max(1);
        let crb = |g: usize| {
            let m = data.group_noise(&Group { a: 0, b: g });
            translation_crb(
                tmpl,
                &gr,
                &gc,
                (0, rows, 0, cols),
                |t| m.variance(t, 0) + tnoise.variance(t, 0),
                |t| tnoise.variance(t, 0),
            )
        };
        (1..=max_g)
            .map(|g| (g, crb(g)))
            .find(|&(_, b)| b <= opts.target_global_px)
            .map_or((max_g, 1, f64::INFINITY), |(g, b)| {
                (g, fit_stride(b, opts.target_global_px, (rows, cols)), b)
            })
    }
}

/// Stage 2a, one global fit of model `kind`: `passes` template <-> motion
/// iterations from `init` (one warp per group of `groups`); with
/// `regroup`, the group size is chosen again after the first pass; a
/// translation fit from scratch may stop early (`stopped_motionless`).
#[allow(clippy::too_many_arguments)]
fn global_fit(
    setup: &Setup,
    kind: GlobalModelKind,
    groups: Vec<Group>,
    stride: usize,
    init: Vec<GlobalModel>,
    regroup: bool,
    passes: usize,
    warm: bool,
    progress: &dyn Progress,
) -> GlobalFit {
    let &Setup {
        opts,
        ref data,
        n,
        rows,
        cols,
        ref mean_all,
        static_noise,
        moving_noise,
        levels,
        tracked_stride,
        extra,
        ..
    } = setup;
    let mut stride = stride;
    let stop_if_motionless = kind == GlobalModelKind::Translation && !warm;
    // The first pass of a fit from scratch runs coarse to fine; later
    // passes (and fits that start from an earlier one) start within a
    // fraction of a pixel and use the full resolution only.
    let settings_for = |coarse: bool, pixel_stride: usize| RegSettings {
        kind,
        huber_k: opts.huber_k,
        max_iterations: if coarse { 20 } else { 8 },
        tolerance_px: 2e-3,
        coarsest: if coarse { levels - 1 } else { 0 },
        finest: 0,
        pixel_stride,
    };
    let mut coarse = !warm;
    let pyramids = |groups: &[Group]| -> Vec<Vec<Plane>> {
        groups
            .par_iter()
            .map(|g| data.group_mean(g).pyramid(levels))
            .collect()
    };
    let mut groups = groups;
    let mut centres: Vec<f64> = groups.iter().map(Group::centre).collect();
    let mut warps = init;
    let mut images = pyramids(&groups);
    let mut noise: Vec<NoiseModel> = groups.iter().map(|g| data.group_noise(g)).collect();
    let mut template = mean_all.clone();
    let mut tnoise = static_noise;
    let mut fits = Vec::new();
    let mut passes = passes;
    let mut pass = 0;
    let mut stopped_motionless = false;
    while pass < passes {
        let masked = (pass > 0)
            .then(|| mask_outlier_tiles(&template, &images, &noise, tnoise, &warps, stride));
        let mut settings = settings_for(coarse, stride);
        // A refinement pass that another one follows only feeds that
        // pass its template and its start: from the previous pass's
        // fits (inside the basin of this loss) one Gauss-Newton step is
        // the one-step estimator, as efficient to first order as the
        // converged fit, and the last pass converges anyway.
        if !coarse && pass >= 1 && pass + 1 < passes {
            settings.max_iterations = 1;
        }
        coarse = false;
        let from_scratch = pass == 0 && settings.coarsest > 0;
        let tpyr = template_pyramid(masked.as_ref().unwrap_or(&template), settings.coarsest + 1);
        let fit_all = |settings: &RegSettings, from: &[GlobalModel]| -> Vec<global::Registration> {
            (0..groups.len())
                .into_par_iter()
                .map(|j| {
                    let nm = noise[j].plus(tnoise);
                    global::register(&tpyr, &images[j], nm, &from[j], settings)
                })
                .collect()
        };
        if !from_scratch {
            fits = fit_all(&settings, &warps);
        } else {
            fits = first_pass_from_scratch(
                setup,
                FitView {
                    groups: &groups,
                    means: Vec::new(),
                    stride,
                    warps: &warps,
                    template: &template,
                },
                &images,
                &noise,
                &settings,
                &settings_for(false, tracked_stride),
                &fit_all,
            );
        }
        let previous = std::mem::take(&mut warps);
        let fitted: Vec<GlobalModel> = fits.iter().map(|f| f.warp).collect();
        warps = referred_to_capture_1(&fitted, &centres);
        let change = previous
            .iter()
            .zip(&warps)
            .map(|(a, b)| warp_distance(a, b, rows, cols))
            .fold(0.0, f64::max);
        progress.inc(1);
        pass += 1;
        template = compensated_mean(&images, &groups, |j| warps[j], rows, cols);
        // A refinement pass that moved no group's warp by as much as the
        // precision target has converged: the next one would move them
        // by a fraction of that again (measured: 0.0096 px, then 0.0017,
        // against a target of 0.02 on a 256x256x16 textured stack), far
        // inside the fits' own noise.
        if pass >= 2 && change < opts.target_global_px {
            break;
        }
        // A scene that stands still (at this SNR) need not be refined
        // further: where, after a pass of a translation fit from
        // scratch, neither the translation nor the richer model's
        // pre-test passes at the pre-test's lowered threshold, the next
        // passes would only re-fit noise, and the fit ends as not
        // significant either way. (After the first pass the tracked
        // start's fits, each against a running mean of few groups, can
        // jitter more than their information says; a static scene then
        // stops after the first refinement pass.)
        if stop_if_motionless && pass < passes {
            let lowered = (opts.significance_sigma - PRETEST_MARGIN_SIGMA).max(0.0);
            let may_move = wald_significant(&fits, &[0, 1], lowered)
                || (opts.model != GlobalModelKind::Translation
                    && rich_model_may_help(
                        data,
                        FitView {
                            groups: &groups,
                            means: images.iter().map(|p| &p[0]).collect(),
                            stride,
                            warps: &warps,
                            template: &template,
                        },
                        opts.model,
                        extra,
                        moving_noise,
                        opts,
                    ));
            if !may_move {
                stopped_motionless = true;
                break;
            }
        }
        tnoise = moving_noise;
        // The first template is blurred by the motion itself; with the
        // sharp compensated one a smaller group may meet the target
        // (groups of single captures cannot get smaller).
        if pass == 1 && regroup && groups[0].size() > 1 {
            let (g2, stride2, _) = setup.choose_group(&template, tnoise);
            if g2 < groups[0].size() {
                stride = stride2;
                let new_groups = make_groups(n, g2);
                warps = new_groups
                    .iter()
                    .map(|g| {
                        let (s, w) = time_weights(&centres, g.centre());
                        GlobalModel::lerp(&warps[s], &warps[s + 1], w)
                    })
                    .collect();
                groups = new_groups;
                centres = groups.iter().map(Group::centre).collect();
                images = pyramids(&groups);
                noise = groups.iter().map(|g| data.group_noise(g)).collect();
                passes = passes.max(2);
                coarse = true;
            }
        }
    }
    GlobalFit {
        groups,
        means: images.into_iter().map(|mut p| p.swap_remove(0)).collect(),
        stride,
        warps,
        fits,
        template,
        stopped_motionless,
    }
}

/// The first pass of a global fit from scratch (in [`global_fit`]): the
/// usual start (the static template's coarse levels) and the tracked start
/// (group to group from the previous motion), whichever fits the data
/// better.
fn first_pass_from_scratch(
    setup: &Setup,
    start: FitView,
    images: &[Vec<Plane>],
    noise: &[NoiseModel],
    settings: &RegSettings,
    tracked_settings: &RegSettings,
    fit_all: &(dyn Fn(&RegSettings, &[GlobalModel]) -> Vec<global::Registration> + Sync),
) -> Vec<global::Registration> {
    let &Setup {
        opts,
        ref data,
        rows,
        cols,
        moving_noise,
        tracked_stride,
        ..
    } = setup;
    let (groups, warps, stride) = (start.groups, start.warps, start.stride);
    let centres: Vec<f64> = groups.iter().map(Group::centre).collect();
    let settings = *settings;
    let kind = settings.kind;
    // The mean of all captures is blurred by the motion itself; a
    // fine periodic texture can average out in it (and in coarse
    // pyramid levels) entirely. Tracking group to group from the
    // previous motion does not depend on it: keep whichever start
    // fits the data better. The usual start's coarse levels run
    // beside the tracking (whose group-to-group sequence leaves
    // a core idle at times).
    let (coarse_fits, tracked) = rayon::join(
        || {
            fit_all(
                &RegSettings {
                    finest: 1,
                    ..settings
                },
                warps,
            )
        },
        || {
            track_groups(
                images,
                groups,
                noise,
                data,
                &RegSettings {
                    pixel_stride: tracked_stride,
                    ..settings
                },
                tracked_settings,
                opts.huber_k,
            )
        },
    );
    let mut fits = coarse_fits;
    // Where the usual start's coarse levels already end within
    // `SAME_BASIN_PX` of the tracked fits in every group (both
    // referred to capture 1), the two starts lie in the same
    // basin of the refinement passes that follow, which take
    // either to the same optimum: the tracked fits (finest level
    // done) go on, and the usual start's finest level and the
    // comparison are not run.
    let coarse_warps: Vec<GlobalModel> = fits.iter().map(|f| f.warp).collect();
    let tracked_warps: Vec<GlobalModel> = tracked.iter().map(|f| f.warp).collect();
    let same_basin = referred_to_capture_1(&coarse_warps, &centres)
        .iter()
        .zip(referred_to_capture_1(&tracked_warps, &centres))
        .all(|(a, b)| warp_distance(a, &b, rows, cols) < SAME_BASIN_PX);
    if same_basin {
        fits = tracked;
    } else {
        // the tracked fits on the lattice the comparison is
        // made on (a sparser lattice's fits sit a few of its
        // standard deviations off the optimum of this one)
        let tracked = if tracked_stride > stride {
            let t = compensated_mean(images, groups, |j| tracked_warps[j], rows, cols);
            let tpyr = template_pyramid(&t, 1);
            (0..groups.len())
                .into_par_iter()
                .map(|j| {
                    global::register(
                        &tpyr,
                        &images[j],
                        noise[j].plus(moving_noise),
                        &tracked_warps[j],
                        &RegSettings {
                            coarsest: 0,
                            ..settings
                        },
                    )
                })
                .collect()
        } else {
            tracked
        };
        fits = fit_all(
            &RegSettings {
                coarsest: 0,
                ..settings
            },
            &coarse_warps,
        );
        let loss = |f: &[global::Registration]| {
            let w: Vec<GlobalModel> = f.iter().map(|r| r.warp).collect();
            let t = compensated_mean(images, groups, |j| w[j], rows, cols);
            sum_over_groups(groups.len(), |j| {
                group_loss(
                    &t,
                    moving_noise,
                    &images[j][0],
                    noise[j],
                    &w[j],
                    opts.huber_k,
                    stride,
                )
            })
        };
        // Both are fits of `m` parameters per group to noisy data;
        // the tracked start must win by more than chance would give
        // `m J` extra free parameters (a likelihood-ratio margin), so
        // that on a scene without the information to tell (noise, a
        // flat region) the usual start stands.
        let dof = (kind.parameters() * groups.len()) as f64;
        let margin = dof + opts.significance_sigma * (2.0 * dof).sqrt();
        if loss(&tracked) < loss(&fits) - margin {
            fits = tracked;
        }
    }
    fits
}

/// Stage 2b, the global model: a translation fit first, a richer model only
/// where its extra parameters are significant, and no global motion where
/// neither is or where the fit explains the data worse than the static
/// template.
fn choose_global(setup: &Setup, progress: &dyn Progress) -> Option<GlobalFit> {
    let &Setup {
        opts,
        ref data,
        n,
        rows,
        cols,
        ref mean_all,
        moving_noise,
        extra,
        first_group,
        first_stride,
        ..
    } = setup;
    let first_groups = make_groups(n, first_group);
    let mut chosen: Option<GlobalFit> = None;
    if opts.model != GlobalModelKind::None && first_groups.len() >= 2 {
        progress.start("motion: global fit", 2 * opts.passes as u64);
        // Translation first; a richer model only where its extra parameters
        // are significant (nested Wald test), since each extra parameter
        // costs accuracy when the motion does not need it.
        let m = first_groups.len();
        let translation = global_fit(
            setup,
            GlobalModelKind::Translation,
            first_groups,
            first_stride,
            vec![GlobalModel::identity(); m],
            opts.global_group.is_none(),
            opts.passes,
            false,
            progress,
        );
        let sig_t = wald_significant(&translation.fits, &[0, 1], opts.significance_sigma);
        if opts.model != GlobalModelKind::Translation
            && !translation.stopped_motionless
            && rich_model_may_help(
                data,
                translation.view(),
                opts.model,
                extra,
                moving_noise,
                opts,
            )
        {
            let rich = global_fit(
                setup,
                opts.model,
                translation.groups.clone(),
                translation.stride,
                translation.warps.clone(),
                false,
                opts.passes.min(2),
                true,
                progress,
            );
            // The Wald test assumes noise-limited fits; a rich fit that went
            // astray (a model mismatch such as a static frame around a moving
            // scene) can jitter "significantly" while fitting worse. The rich
            // model nests the translation, so it must also lower the robust
            // loss by more than its extra parameters would by chance.
            if wald_significant(&rich.fits, extra, opts.significance_sigma) {
                let extra_dof = (extra.len() * rich.groups.len()) as f64;
                let rich_loss = fit_loss(data, &rich, moving_noise, opts.huber_k);
                let trans_loss = fit_loss(data, &translation, moving_noise, opts.huber_k);
                if rich_loss
                    < trans_loss - extra_dof - opts.significance_sigma * (2.0 * extra_dof).sqrt()
                {
                    chosen = Some(rich);
                }
            }
        }
        if chosen.is_none() && sig_t {
            chosen = Some(translation);
        }
        // The Wald test asks whether the groups' fits differ. On a texture
        // whose aliases fit alike (a periodic pattern finer than the coarse
        // pyramid levels, which average it away) the fits of a static
        // scene can land on different aliases and differ "significantly"
        // while the motion-compensated template they build explains the
        // data far worse than no motion does. A motion that fits worse
        // than the static template (the mean of all captures) by more than
        // the spread of the loss itself (`sigma sqrt(2 L)` for a
        // chi-square-like loss `L`; a looser bound than a test between
        // nested fits, as the two templates' noise is modelled alike but
        // not exactly: at 1 e- per level the fits of a true motion can
        // come out 0.2% above the static loss) is no motion.
        if let Some(fit) = &chosen {
            let stride = fit.stride.max(rows * cols / GROSS_MISFIT_SAMPLES).max(1);
            let static_loss = sum_over_groups(fit.groups.len(), |j| {
                group_loss(
                    mean_all,
                    moving_noise,
                    &fit.means[j],
                    data.group_noise(&fit.groups[j]),
                    &GlobalModel::identity(),
                    opts.huber_k,
                    stride,
                )
            });
            let fit_l = fit_loss_on(data, fit, moving_noise, opts.huber_k, stride);
            if fit_l > static_loss + opts.significance_sigma * (2.0 * static_loss).sqrt() {
                chosen = None;
            }
        }
        progress.finish();
    }
    chosen
}

/// The global stage's result, per capture.
struct GlobalMotion {
    /// Whether a global motion was found significant.
    significant: bool,
    /// Captures per group of the chosen fit (of the first groups where none
    /// is significant).
    group_size: usize,
    /// Per capture, referred to capture 1 (identity at capture 1).
    per_capture: Vec<GlobalModel>,
    /// The motion-compensated template (the static one where no motion is
    /// significant).
    template: Plane,
}

/// Stage 3, the global motion per capture: the chosen fit's group warps
/// interpolated in time to every capture.
fn global_per_capture(setup: &Setup, chosen: Option<GlobalFit>) -> GlobalMotion {
    let &Setup {
        n,
        ref mean_all,
        first_group,
        ..
    } = setup;
    let global_significant = chosen.is_some();
    let (ggroup, ggroups, warps, global_template) = match chosen {
        Some(f) => (f.groups[0].size(), f.groups, f.warps, f.template),
        None => (
            first_group,
            make_groups(n, first_group),
            vec![GlobalModel::identity(); make_groups(n, first_group).len()],
            mean_all.clone(),
        ),
    };
    let gcentres: Vec<f64> = ggroups.iter().map(Group::centre).collect();
    let global_at = |t: f64| -> GlobalModel {
        if warps.len() < 2 {
            return warps[0];
        }
        let (s, w) = time_weights(&gcentres, t);
        GlobalModel::lerp(&warps[s], &warps[s + 1], w)
    };
    let mut global: Vec<GlobalModel> = (1..=n).map(|k| global_at(k as f64)).collect();
    global[0] = GlobalModel::identity();

    GlobalMotion {
        significant: global_significant,
        group_size: ggroup,
        per_capture: global,
        template: global_template,
    }
}

/// The local stage's result.
struct LocalMotion {
    /// Captures per local group, and the tile size, pixels.
    group_size: usize,
    tile: usize,
    /// The local groups' centres in time (captures).
    centres: Vec<f64>,
    /// The local field, where the local stage ran and found one.
    field: Option<local::LocalField>,
}

/// Stage 4, the local field: tiles whose own trajectory explains their
/// charge better than the global motion does (see `local`), on group means
/// compensated for the global motion.
fn local_stage(setup: &Setup, global: &GlobalMotion, progress: &dyn Progress) -> LocalMotion {
    let &Setup {
        opts,
        ref data,
        n,
        ref mean_all,
        static_noise,
        moving_noise,
        ..
    } = setup;
    let global_significant = global.significant;
    let (lgroup, tile) = if global_significant {
        choose_local(data, &global.template, moving_noise, opts)
    } else {
        choose_local(data, mean_all, static_noise, opts)
    };
    let lgroups = local_groups(n, lgroup, data.mode);
    let lcentres: Vec<f64> = lgroups.iter().map(Group::centre).collect();
    let local_field = if opts.local && lgroups.len() >= 2 {
        progress.start("motion: local fit", 1);
        let compensated: Vec<(Plane, Plane, NoiseModel)> = lgroups
            .par_iter()
            .map(|g| compensated_group_mean(data, g, &global.per_capture))
            .collect();
        let mut comp = Vec::with_capacity(lgroups.len());
        let mut vscale = Vec::with_capacity(lgroups.len());
        let mut noise = Vec::with_capacity(lgroups.len());
        for (c, v, m) in compensated {
            comp.push(c);
            vscale.push(v);
            noise.push(m);
        }
        let reference = if global_significant {
            mean_of(&comp, &lgroups)
        } else {
            mean_all.clone()
        };
        let ref_noise = if global_significant {
            moving_noise
        } else {
            static_noise
        };
        let f = local::estimate(
            &comp,
            &vscale,
            &noise,
            reference,
            ref_noise,
            &local::LocalSettings {
                tile,
                radius: opts.search_radius_px,
                passes: opts.passes,
                penalty_scale: opts.penalty_scale,
                huber_k: opts.huber_k,
                significance_sigma: opts.significance_sigma,
                times: lcentres.clone(),
            },
        );
        progress.inc(1);
        progress.finish();
        f
    } else {
        None
    };
    LocalMotion {
        group_size: lgroup,
        tile,
        centres: lcentres,
        field: local_field,
    }
}

/// Stage 5, the interpolation in time: each capture's displacement, the
/// global warp of its time applied to the local trajectory's position
/// (interpolated between the local groups' centres, referred to capture 1).
fn per_capture_displacement(
    setup: &Setup,
    global: &[GlobalModel],
    local: &LocalMotion,
) -> Result<Array4<f32>> {
    let &Setup { n, rows, cols, .. } = setup;
    let (lcentres, local_field) = (&local.centres, &local.field);
    // (zeroed in parallel: one thread's memset of the whole field was a
    // serial step of the stage)
    let mut zeros = Vec::with_capacity(n * rows * cols * 2);
    zeros.par_extend(rayon::iter::repeat_n(0.0f32, n * rows * cols * 2));
    let mut displacement = Array4::from_shape_vec((n, rows, cols, 2), zeros)
        .map_err(|e| Error::InvalidStack(format!("internal shape error: {e}")))?;
    let (s1, w1) = time_weights(lcentres, 1.0);
    displacement
        .outer_iter_mut()
        .into_par_iter()
        .enumerate()
        .skip(1)
        .for_each(|(k, mut out)| {
            let g = &global[k];
            let (s, w) = time_weights(lcentres, (k + 1) as f64);
            // (a fresh standard-layout array: its captures are contiguous)
            let out = out
                .as_slice_mut()
                .unwrap_or_else(|| unreachable!("a new array is contiguous"));
            for (r, row) in out.chunks_exact_mut(2 * cols.max(1)).enumerate() {
                // A row without local motion is the global warp's alone (the
                // same values as below with `vr = vc = 0`, without the
                // per-pixel test; through `i64`: one instruction per
                // conversion on baseline x86-64).
                let local_in_row = local_field
                    .as_ref()
                    .is_some_and(|f| f.mask[r * cols..(r + 1) * cols].contains(&true));
                if !local_in_row {
                    let rf = r as i64 as f64;
                    for (c, d) in row.chunks_exact_mut(2).enumerate() {
                        let cf = c as i64 as f64;
                        let (pr, pc) = g.apply(rf, cf);
                        d[0] = (pr - rf) as f32;
                        d[1] = (pc - cf) as f32;
                    }
                    continue;
                }
                for (c, d) in row.chunks_exact_mut(2).enumerate() {
                    let i = r * cols + c;
                    let (mut vr, mut vc) = (0.0, 0.0);
                    if let Some(f) = &local_field
                        && f.mask[i]
                    {
                        let at = |s: usize, w: f64, p: &[Plane]| {
                            let a = f64::from(p[s].data[i]);
                            if p.len() < 2 {
                                a
                            } else {
                                (1.0 - w) * a + w * f64::from(p[s + 1].data[i])
                            }
                        };
                        vr = at(s, w, &f.drow) - at(s1, w1, &f.drow);
                        vc = at(s, w, &f.dcol) - at(s1, w1, &f.dcol);
                    }
                    let (pr, pc) = g.apply(r as f64 + vr, c as f64 + vc);
                    d[0] = (pr - r as f64) as f32;
                    d[1] = (pc - c as f64) as f32;
                }
            }
        });
    Ok(displacement)
}

/// Stage 6, the whole-pixel choice: per capture, the nearest or the second
/// nearest pixel where the capture's own increments say which
/// ([`whole_pixel_captures`] for local tiles,
/// [`whole_pixel_global_captures`] for the global motion's groups).
fn choose_whole_pixels(
    setup: &Setup,
    global: &GlobalMotion,
    local: &LocalMotion,
    displacement: &mut Array4<f32>,
) {
    let &Setup { opts, ref data, .. } = setup;
    let local_field = &local.field;
    if let Some(f) = &local_field {
        whole_pixel_captures(data, displacement, &f.picks, opts.huber_k);
    }
    if global.significant && global.group_size > 1 {
        whole_pixel_global_captures(
            data,
            displacement,
            &global.per_capture,
            local_field.as_ref().map(|f| f.mask.as_slice()),
            opts.huber_k,
        );
    }
}

/// A position within this distance (pixels, per axis) of a whole pixel is
/// settled for [`whole_pixel_captures`]: the smooth local trajectory is
/// within a few hundredths of a pixel per capture of a motion's rate, so
/// its nearest pixel is the point's there; nearer half a pixel it is not.
const SETTLED_PX: f64 = 0.25;

/// A candidate of [`whole_pixel_captures`] replaces the nearest pixel when
/// its summed loss is lower by this many standard deviations of a
/// chi-square of the points judged (`s sqrt(2 n)`; differences of that
/// size arise from the noise where the two are equally good, e.g. on
/// flat content) and leaves at most half of the nearest pixel's excess over
/// `n`: a point truly a pixel off loses its misfit at the right pixel, up
/// to what the template's own errors leave, while a motion between pixels
/// (blurred within the capture) or a trajectory off its tile's points
/// leaves both candidates far off.
const WHOLE_PIXEL_SIGMA: f64 = 4.0;

/// Per tile that pixels follow (`picks`, see `local`) and capture: whether
/// the tile's points sit at the second-nearest whole pixel instead of the
/// nearest one to their position, on the axes where that position is not
/// settled ([`SETTLED_PX`]); where the capture's own increments say so,
/// those axes of `displacement` move to that pixel.
///
/// The local trajectories are fitted to four group means and are smooth in
/// time, but a motion sampled once per capture (the paper's model: the
/// scene stands still during each capture, at whole-pixel positions) steps
/// by whole pixels; where the smooth path passes near half a pixel the
/// nearest pixel to it is a coin flip (measured on `reproduce motion`'s
/// object, whose path `round(0.625 k)` has exact ties at captures 5 and 13:
/// a rate 1-3% low put every object pixel one column off there, and on a
/// path of 0.5 px per capture in rows a rate 1.5% low put it one row off at
/// every other capture). The tracked estimator reads the nearest pixel, so
/// the choice is the one it needs. Each point's template is its mean
/// increment over the captures where its position is settled (at least
/// two; nearest pixels); per capture the candidates (nearest or second
/// nearest on each unsettled axis) are scored by the robust squared
/// residual of the capture's increment at the candidate pixel against the
/// template, summed over the tile's points, and the least wins (the
/// nearest wins ties). A template that took every capture at its nearest
/// pixel would hold the wrong pixel wherever the path is off, and judge in
/// favour of both. A continuous motion whose path is near half a pixel has
/// the two about equally far: either serves.
fn whole_pixel_captures(
    data: &Prepared,
    displacement: &mut Array4<f32>,
    picks: &[Option<usize>],
    huber_k: f64,
) {
    let cols = data.cols;
    let tiles = picks.iter().flatten().max().map_or(0, |&t| t + 1);
    let mut members: Vec<Vec<usize>> = vec![Vec::new(); tiles];
    for (i, p) in picks.iter().enumerate() {
        if let Some(t) = *p {
            members[t].push(i);
        }
    }
    let disp = &*displacement;
    let position = |k: usize, i: usize| point_position(disp, k, i);
    // (capture index, pixel, new displacement) per tile
    let moves: Vec<Vec<(usize, usize, [f32; 2])>> = members
        .par_iter()
        .map(|pixels| {
            let mut out = Vec::new();
            for (k, best) in
                second_pixel_captures(data, pixels, &position, WholePixelPrior::Nearest, huber_k)
            {
                // every point of the tile moves (one trajectory), those
                // without a say included
                for &i in pixels {
                    if let Some(d) = moved_to_second(position(k, i), i, best, cols) {
                        out.push((k, i, d));
                    }
                }
            }
            out
        })
        .collect();
    for (k, i, d) in moves.into_iter().flatten() {
        let (r, c) = (i / cols, i % cols);
        displacement[[k, r, c, 0]] = d[0];
        displacement[[k, r, c, 1]] = d[1];
    }
}

/// The global model's counterpart of [`whole_pixel_captures`]: where the
/// global model is a translation and its groups hold several captures, each
/// capture's position is interpolated between group centres, so a motion
/// that steps by whole pixels between captures (the paper's model) is
/// smoothed over the group and some captures land nearer the wrong pixel
/// (measured: lena's window at 60,60 moving 3,-2 in whole-pixel steps, groups
/// of 3, auto + blue 3 dB below the oracle). Per capture, the same choice
/// between the nearest and second-nearest pixel, judged by the points'
/// own settled increments ([`second_pixel_captures`], with the margin
/// that shrinks toward half a pixel) on a lattice of
/// [`GLOBAL_WHOLE_PIXEL_JUDGES`] pixels that follow the global model, moves
/// all of them. Rotation and
/// affine models place the pixels at different fractions of a pixel and are
/// left alone.
fn whole_pixel_global_captures(
    data: &Prepared,
    displacement: &mut Array4<f32>,
    global: &[GlobalModel],
    local_mask: Option<&[bool]>,
    huber_k: f64,
) {
    let (rows, cols) = (data.rows, data.cols);
    // (interpolated translations: the linear part is the identity up to
    // the rounding of the interpolation)
    let translation = |g: &GlobalModel| {
        let m = &g.matrix;
        (m[0][0] - 1.0).abs() < 1e-9
            && m[0][1].abs() < 1e-9
            && m[1][0].abs() < 1e-9
            && (m[1][1] - 1.0).abs() < 1e-9
    };
    if !global.iter().all(translation) {
        return;
    }
    let follows_global = |i: usize| local_mask.is_none_or(|m| !m[i]);
    let stride = (rows * cols / GLOBAL_WHOLE_PIXEL_JUDGES).max(1);
    let judges: Vec<usize> = (0..rows * cols)
        .step_by(stride)
        .filter(|&i| follows_global(i))
        .collect();
    let disp = &*displacement;
    let position = |k: usize, i: usize| point_position(disp, k, i);
    let choices = second_pixel_captures(
        data,
        &judges,
        &position,
        WholePixelPrior::ByDistanceToHalf,
        huber_k,
    );
    let mut choice_of = vec![None; data.n];
    for (k, best) in choices {
        choice_of[k] = Some(best);
    }
    // each chosen capture's plane in place, captures in parallel
    displacement
        .outer_iter_mut()
        .into_par_iter()
        .zip(choice_of)
        .for_each(|(mut plane, choice)| {
            let Some(best) = choice else {
                return;
            };
            for i in (0..rows * cols).filter(|&i| follows_global(i)) {
                let (r, c) = (i / cols, i % cols);
                let at = (
                    r as f64 + f64::from(plane[[r, c, 0]]),
                    c as f64 + f64::from(plane[[r, c, 1]]),
                );
                if let Some(d) = moved_to_second(at, i, best, cols) {
                    plane[[r, c, 0]] = d[0];
                    plane[[r, c, 1]] = d[1];
                }
            }
        });
}

/// Pixels (at most, about) that judge [`whole_pixel_global_captures`]'s
/// choice per capture: a lattice over the image. Near half a pixel the
/// lower loss decides, so the judges must carry the texture's evidence
/// well above the noise: it grows with their number (at 5 photons per level
/// a pixel's increment tells its two candidates apart by about 0.035 in
/// loss against a noise of 2 per pixel, so 4096 judges make the choice
/// about one standard deviation, and a whole 192x192 window over three).
/// Each judge costs four reads per capture.
const GLOBAL_WHOLE_PIXEL_JUDGES: usize = 1 << 18;

/// The second-nearest whole coordinate to `x`.
fn second_whole(x: f64) -> f64 {
    let near = x.round();
    if x >= near { near + 1.0 } else { near - 1.0 }
}

/// The distance of coordinate `x` to its nearest whole pixel where it is
/// not settled ([`SETTLED_PX`]), else 0: the weight of the second-nearest
/// pixel in the bilinear sample at `x`.
fn unsettled_offset(x: f64) -> f64 {
    if settled(x) {
        0.0
    } else {
        (x - x.round()).abs()
    }
}

/// The bilinear sample between the four candidates of
/// [`second_pixel_captures`] (their values `samples`, indexed `row + 2 col`
/// by whether the axis moves to the second-nearest pixel) with the second
/// pixels' weights `off` per axis, and the sum of its squared weights (the
/// factor of one pixel's noise variance it keeps).
fn bilinear_between(samples: [f64; 4], off: [f64; 2]) -> (f64, f64) {
    let weight = |j: usize| {
        let axis = |a: usize| {
            if j & (1 << a) != 0 {
                off[a]
            } else {
                1.0 - off[a]
            }
        };
        axis(0) * axis(1)
    };
    (0..4).fold((0.0, 0.0), |(x, w2), j| {
        let w = weight(j);
        (x + w * samples[j], w2 + w * w)
    })
}

/// Whether coordinate `x` is within [`SETTLED_PX`] of a whole pixel.
fn settled(x: f64) -> bool {
    (x - x.round()).abs() <= SETTLED_PX
}

/// Where point `i` (flat index) is at capture index `k` by `displacement`.
fn point_position(displacement: &Array4<f32>, k: usize, i: usize) -> (f64, f64) {
    let cols = displacement.dim().2;
    let (r, c) = (i / cols, i % cols);
    (
        r as f64 + f64::from(displacement[[k, r, c, 0]]),
        c as f64 + f64::from(displacement[[k, r, c, 1]]),
    )
}

/// The displacement of point `i` (flat index), now at position `(pr, pc)`,
/// moved to the second-nearest pixel on the unsettled axes that choice
/// `best` moves (`row + 2 col`), or `None` where the point is off the sensor.
fn moved_to_second((pr, pc): (f64, f64), i: usize, best: usize, cols: usize) -> Option<[f32; 2]> {
    let (r, c) = (i / cols, i % cols);
    if !(pr.is_finite() && pc.is_finite()) {
        return None;
    }
    let mut d = [(pr - r as f64) as f32, (pc - c as f64) as f32];
    if best & 1 == 1 && !settled(pr) {
        d[0] = (second_whole(pr) - r as f64) as f32;
    }
    if best & 2 == 2 && !settled(pc) {
        d[1] = (second_whole(pc) - c as f64) as f32;
    }
    Some(d)
}

/// How [`second_pixel_captures`] weighs the second-nearest pixel against
/// the nearest.
#[derive(Clone, Copy, PartialEq, Eq)]
enum WholePixelPrior {
    /// A local tile's trajectory, fitted close to its steps: the nearest
    /// pixel stands unless the second is better by [`WHOLE_PIXEL_SIGMA`]
    /// and explains most of the nearest pixel's excess.
    Nearest,
    /// A global path interpolated between group centres (smooth, while the
    /// motion may step by whole pixels): near half a pixel the path says
    /// nothing about which pixel the capture sat at, so the margin that
    /// protects the nearest pixel shrinks linearly from
    /// [`WHOLE_PIXEL_SIGMA`] at [`SETTLED_PX`] to none at half a pixel,
    /// where the lower loss decides.
    ByDistanceToHalf,
}

/// The captures (index, choice) at which the points `pixels`, at
/// `position(k, i)`, sit at the second-nearest whole pixel instead of the
/// nearest on their unsettled axes (choice `row + 2 col`: 1 row, 2 column, 3
/// both), by their own increments (see [`whole_pixel_captures`]).
///
/// A point's reference is its mean increment over the captures where its
/// position is settled, at their nearest pixels. In a non-destructive
/// ramp the increments of captures `k - 1` and `k + 1` share a read with
/// capture `k`'s (`cov = -read_var / 2` each): where the point stays at one
/// pixel, a reference that holds them would make that pixel's residual
/// noisier than another pixel's and push the choice away from it (measured:
/// at 5 photons per level the push outweighed the texture, and captures of a
/// whole-pixel path moved to the wrong pixel), so they are left out of the
/// reference that judges capture `k`.
fn second_pixel_captures(
    data: &Prepared,
    pixels: &[usize],
    position: &impl Fn(usize, usize) -> (f64, f64),
    prior: WholePixelPrior,
    huber_k: f64,
) -> Vec<(usize, usize)> {
    let (n, rows, cols) = (data.n, data.rows, data.cols);
    let read_var = data.group_read_var(1);
    let shares_reads = data.mode == ReadMode::Nondestructive;
    // the increment of capture index `k` (0-based) at whole pixel `(r, c)`
    let increment = |k: usize, r: f64, c: f64| -> Option<f64> {
        // (NaN, off the sensor, fails this too)
        if !(r >= 0.0 && c >= 0.0 && r < rows as f64 && c < cols as f64) {
            return None;
        }
        let (r, c) = (r as usize, c as usize);
        let x = f64::from(data.q[k + 1].at(r, c) - data.q[k].at(r, c));
        x.is_finite().then_some(x)
    };
    // point `i`'s increment at capture index `k` where it is settled there
    let settled_increment = |k: usize, i: usize| -> Option<f64> {
        let (pr, pc) = position(k, i);
        if settled(pr) && settled(pc) {
            increment(k, pr.round(), pc.round())
        } else {
            None
        }
    };
    // the candidate coordinate of `x`: the second-nearest where `moves` and
    // `x` is not settled, else the nearest
    let candidate = |x: f64, moves: bool| {
        if moves && !settled(x) {
            second_whole(x)
        } else {
            x.round()
        }
    };
    // each point's sum and count of settled increments; a point whose
    // settled samples are not one photocurrent is not on this trajectory (a
    // pixel of another surface that chose the tile): it has no say
    let sums: Vec<Option<(f64, usize)>> = pixels
        .iter()
        .map(|&i| {
            let (mut sum, mut sum2, mut count) = (0.0, 0.0, 0usize);
            for k in 0..n {
                if let Some(x) = settled_increment(k, i) {
                    sum += x;
                    sum2 += x * x;
                    count += 1;
                }
            }
            if count < 2 {
                return None;
            }
            let mean = sum / count as f64;
            let chi2 = (sum2 - sum * mean).max(0.0) / (mean.max(0.0) + read_var);
            fit_is_plausible(chi2, count - 1, WHOLE_PIXEL_SIGMA).then_some((sum, count))
        })
        .collect();
    // point `i`'s reference for capture index `k` and the variance of the
    // residual against it
    let reference = |k: usize, i: usize, (mut sum, mut count): (f64, usize)| {
        if shares_reads {
            for j in [k.checked_sub(1), Some(k + 1).filter(|&j| j < n)]
                .into_iter()
                .flatten()
            {
                if let Some(x) = settled_increment(j, i) {
                    sum -= x;
                    count -= 1;
                }
            }
        }
        // (mean, the variance of one increment about it, the count)
        (count >= 2).then(|| {
            let mean = sum / count as f64;
            (mean, mean.max(0.0) + read_var, count)
        })
    };
    let mut out = Vec::new();
    for k in 1..n {
        // loss of (row moves, col moves) as index `row + 2 col`
        let mut loss = [0.0f64; 4];
        let mut judged = 0usize;
        // the points' mean distance of each axis to its nearest pixel
        let mut off_whole = [0.0f64; 2];
        // the loss of the capture's charge between the candidates, at the
        // path's position
        let mut between = 0.0f64;
        for (&i, s) in pixels.iter().zip(&sums) {
            let (pr, pc) = position(k, i);
            if settled(pr) && settled(pc) {
                continue;
            }
            let Some((t, pixel_var, count)) = s.and_then(|s| reference(k, i, s)) else {
                continue;
            };
            // the residual's variance: the increment's and the reference's
            let var = pixel_var * (1.0 + 1.0 / count as f64);
            let mut terms = [0.0f64; 4];
            let mut samples = [0.0f64; 4];
            let mut all = true;
            for (j, (term, sample)) in terms.iter_mut().zip(&mut samples).enumerate() {
                let (r, c) = (candidate(pr, j & 1 == 1), candidate(pc, j & 2 == 2));
                match increment(k, r, c) {
                    Some(x) => {
                        *term = global::huber_loss_z2((x - t).powi(2) / var, huber_k);
                        *sample = x;
                    }
                    None => all = false,
                }
            }
            // every candidate judged on the same points
            if all {
                for (l, t) in loss.iter_mut().zip(terms) {
                    *l += t;
                }
                let off = [unsettled_offset(pr), unsettled_offset(pc)];
                if prior == WholePixelPrior::ByDistanceToHalf {
                    let (x, w2) = bilinear_between(samples, off);
                    let var = pixel_var * (w2 + 1.0 / count as f64);
                    between += global::huber_loss_z2((x - t).powi(2) / var, huber_k);
                }
                off_whole[0] += off[0];
                off_whole[1] += off[1];
                judged += 1;
            }
        }
        let best = (1..4).fold(0, |b, j| if loss[j] < loss[b] { j } else { b });
        if best == 0 {
            continue;
        }
        let points = judged as f64;
        let full_margin = WHOLE_PIXEL_SIGMA * (2.0 * points).sqrt();
        let decisive = match prior {
            // the move must be significant and explain most of the nearest
            // pixel's misfit above what the reference leaves (1 per point):
            // a motion between pixels (continuous, or blurred within the
            // capture) leaves both candidates off alike, and either serves
            WholePixelPrior::Nearest => {
                loss[0] - loss[best] > full_margin && loss[best] - points < 0.5 * (loss[0] - points)
            }
            // the move must win by the margin, and the capture's charge must
            // fit the second pixel better than the charge between the two at
            // the path's position does (a continuous motion, which the
            // nearest pixel serves as well as the second)
            WholePixelPrior::ByDistanceToHalf => {
                // the moved axis nearest a whole pixel sets the margin
                let factor = (0..2)
                    .filter(|&a| best & (1 << a) != 0)
                    .map(|a| {
                        let off = off_whole[a] / points;
                        ((0.5 - off) / (0.5 - SETTLED_PX)).clamp(0.0, 1.0)
                    })
                    .fold(0.0, f64::max);
                loss[0] - loss[best] > factor * full_margin && loss[best] < between
            }
        };
        if decisive {
            out.push((k, best));
        }
    }
    out
}

/// The largest raster stride of the pixels a global registration uses
/// (every `k`-th pixel in raster order; see [`RegSettings::pixel_stride`])
/// on images of up to [`MIN_FIT_SAMPLES`]` * MAX_FIT_STRIDE` pixels.
const MAX_FIT_STRIDE: usize = 16;

/// The fewest pixels a global registration's lattice keeps however far
/// beyond the precision target the image's information reaches: the
/// stride's cap grows with the image past [`MAX_FIT_STRIDE`] so that the
/// fit's cost stops growing with the pixel count (a 12-megapixel frame
/// fits on the lattice a megapixel one does), and the robust fit still has
/// tens of thousands of points.
const MIN_FIT_SAMPLES: usize = 65_536;

/// The largest stride allowed on an image of `pixels` pixels: `max_stride`,
/// or more where that would keep over `min_samples` pixels.
fn stride_cap(max_stride: usize, min_samples: usize, pixels: usize) -> usize {
    max_stride.max(pixels / min_samples)
}

/// The raster stride `k` of the pixels used by a group's registrations when
/// all pixels of a `rows x cols` image would give the translation bound
/// `crb_px` against a target of `target_px`: the information of a fixed
/// lattice subsample falls as `1 / k`, so every `k`-th pixel gives `crb
/// sqrt(k)`; `k` is the largest stride that keeps that within `target /
/// sqrt(2)` (data beyond the precision target buys nothing but cost), at
/// most [`stride_cap`]. The lattice does not depend on the data, so the fit
/// stays unbiased and its information (for the Wald tests) is that of the
/// pixels used. Past [`MAX_FIT_STRIDE`] the stride is also made prime to
/// the column count ([`spread_stride`]).
fn fit_stride(crb_px: f64, target_px: f64, (rows, cols): (usize, usize)) -> usize {
    if !(crb_px > 0.0 && crb_px.is_finite()) {
        return 1;
    }
    let cap = stride_cap(MAX_FIT_STRIDE, MIN_FIT_SAMPLES, rows * cols);
    let k = 0.5 * (target_px / crb_px).powi(2);
    spread_stride((k.floor() as usize).clamp(1, cap), MAX_FIT_STRIDE, cols)
}

/// `k`, or where it exceeds `up_to`, the largest stride at most `k` (and
/// above `up_to`) that shares no factor with `cols`: every `k`-th pixel in
/// raster order then visits every column, not `cols / gcd(k, cols)` of them
/// (a stride of 200 on 4000 columns would sample 20 columns only).
fn spread_stride(k: usize, up_to: usize, cols: usize) -> usize {
    if k <= up_to {
        return k;
    }
    fn gcd(a: usize, b: usize) -> usize {
        if b == 0 { a } else { gcd(b, a % b) }
    }
    (up_to + 1..=k)
        .rev()
        .find(|&s| gcd(s, cols) == 1)
        .unwrap_or(up_to)
}

/// The local stage's groups: [`make_groups`], each after the first starting
/// one read later in non-destructive mode, so that no two groups share a
/// read. Consecutive group means `(Q_b - Q_a) / (b - a)` would otherwise
/// hold the read between them with opposite signs: a reference built from
/// a group's neighbours is then anticorrelated with it at zero motion, the
/// residual of "no motion" is noisier than the model says, and any shift
/// looks better than none (measured: jittering whole-pixel trajectories
/// accepted all over a static background with 3 groups of 5 captures).
fn local_groups(n: usize, g: usize, mode: ReadMode) -> Vec<Group> {
    let mut groups = make_groups(n, g);
    if mode == ReadMode::Nondestructive {
        for grp in groups.iter_mut().skip(1) {
            if grp.b > grp.a + 1 {
                grp.a += 1;
            }
        }
    }
    groups
}

/// [`local_groups`] as `(a, b)` pairs, for the local stage's tests.
#[cfg(test)]
pub(super) fn local_groups_for_tests(
    n: usize,
    g: usize,
    nondestructive: bool,
) -> Vec<(usize, usize)> {
    let mode = if nondestructive {
        ReadMode::Nondestructive
    } else {
        ReadMode::Destructive
    };
    local_groups(n, g, mode)
        .iter()
        .map(|g| (g.a, g.b))
        .collect()
}

/// Side (pixels) of the tiles that the global fit may leave out as outliers.
const OUTLIER_TILE: usize = 8;

/// The template with NaN (left out of the global fit) over tiles whose
/// residual under the current global motion is far above the typical tile's:
/// moving objects, which would otherwise pull the global model (a sharp object
/// over a smooth background dominates the gradient-weighted fit even when it
/// covers few pixels). A tile is an outlier when its mean squared normalised
/// residual exceeds 1.5 times the median tile's plus 6 standard deviations of
/// a noise-only tile's mean (`sqrt(2 / n)` for `n` residuals). The
/// residuals are taken on the registrations' pixel lattice of stride
/// `stride`: those are the pixels the masked template is fitted on.
fn mask_outlier_tiles(
    template: &Plane,
    images: &[Vec<Plane>],
    noise: &[NoiseModel],
    tnoise: NoiseModel,
    warps: &[GlobalModel],
    stride: usize,
) -> Plane {
    let (rows, cols) = (template.rows, template.cols);
    let (trows, tcols) = (rows.div_ceil(OUTLIER_TILE), cols.div_ceil(OUTLIER_TILE));
    let inverses: Vec<GlobalModel> = warps.iter().map(|w| w.inverse().unwrap_or(*w)).collect();
    // per tile (sum of z^2, count), accumulated over groups at image pixels
    // and attributed to the template tile they map to; the groups' sums are
    // added in group order (the same bits on any thread count)
    let per_group: Vec<Vec<(f64, usize)>> = (0..images.len())
        .into_par_iter()
        .map(|j| {
            let mut acc = vec![(0.0f64, 0usize); trows * tcols];
            let mut add = |tile: usize, term: f64| {
                acc[tile].0 += term;
                acc[tile].1 += 1;
            };
            let img = &images[j][0];
            // a sample's squared standard residual
            let z2_term = |x: f32, t: f32| {
                let var = noise[j].variance(t, 0) + tnoise.variance(t, 0);
                f64::from(x - t).powi(2) / var
            };
            // a template position's tile: `tile_row(tr) + tile_col(tc)` (for
            // a sample that is not NaN, whose position lies on the template)
            let tile_row = |tr: f64| (round_nonnegative(tr) / OUTLIER_TILE).min(trows - 1) * tcols;
            let tile_col = |tc: f64| (round_nonnegative(tc) / OUTLIER_TILE).min(tcols - 1);
            // A translation's samples and tiles from taps found once per
            // row and column (`apply` is then exactly `(r + drow, c +
            // dcol)`: the same samples to the bit as `Plane::sample` per
            // pixel).
            if let Some((drow, dcol)) = inverses[j].as_translation() {
                let col_taps: Vec<_> = (0..cols)
                    .map(|c| {
                        let tc = c as f64 + dcol;
                        bilinear_taps(tc, cols).map(|t| (t, tile_col(tc)))
                    })
                    .collect();
                // Per row: the lattice's samples and tiles, their terms in
                // one vector loop, and the terms added in column order (the
                // values and order of a per-sample loop, with the divisions
                // off the critical path of the template lookups).
                let (mut xs, mut ts, mut tiles) =
                    (vec![0.0f32; cols], vec![0.0f32; cols], vec![0usize; cols]);
                let mut terms = vec![0.0f64; cols];
                for r in 0..rows {
                    let tr = r as f64 + drow;
                    let Some(row_taps) = bilinear_taps(tr, rows) else {
                        continue;
                    };
                    let first_tile = tile_row(tr);
                    let template_rows = RowPair::new(template, row_taps);
                    let image_row = &img.data[r * cols..(r + 1) * cols];
                    let mut m = 0;
                    for c in global::lattice_columns(r, stride, cols) {
                        if let Some((taps, column_tile)) = col_taps[c] {
                            xs[m] = image_row[c];
                            ts[m] = template_rows.sample(taps);
                            tiles[m] = first_tile + column_tile;
                            m += 1;
                        }
                    }
                    let (xs, ts, tiles) = (&xs[..m], &ts[..m], &tiles[..m]);
                    let terms = &mut terms[..m];
                    for ((term, &x), &t) in terms.iter_mut().zip(xs).zip(ts) {
                        *term = z2_term(x, t);
                    }
                    for (((&term, &x), &t), &tile) in terms.iter().zip(xs).zip(ts).zip(tiles) {
                        if !(x.is_nan() || t.is_nan()) {
                            add(tile, term);
                        }
                    }
                }
            } else {
                for r in 0..rows {
                    for c in global::lattice_columns(r, stride, cols) {
                        let (tr, tc) = inverses[j].apply(r as f64, c as f64);
                        let (x, t) = (img.data[r * cols + c], template.sample(tr, tc));
                        if !(x.is_nan() || t.is_nan()) {
                            add(tile_row(tr) + tile_col(tc), z2_term(x, t));
                        }
                    }
                }
            }
            acc
        })
        .collect();
    let mut stats = vec![(0.0f64, 0usize); trows * tcols];
    for acc in &per_group {
        for (x, y) in stats.iter_mut().zip(acc) {
            x.0 += y.0;
            x.1 += y.1;
        }
    }
    let means: Vec<Option<f64>> = stats
        .iter()
        .map(|&(s, n)| (n > 0).then(|| s / n as f64))
        .collect();
    let mut sorted: Vec<f64> = means.iter().flatten().copied().collect();
    if sorted.is_empty() {
        return template.clone();
    }
    sorted.sort_by(f64::total_cmp);
    let median = sorted[sorted.len() / 2];
    let mut out = template.clone();
    for (t, (m, &(_, n))) in means.iter().zip(&stats).enumerate() {
        let Some(m) = *m else { continue };
        if m > 1.5 * median + 6.0 * (2.0 / n as f64).sqrt() {
            let (tr, tc) = (t / tcols, t % tcols);
            for r in tr * OUTLIER_TILE..((tr + 1) * OUTLIER_TILE).min(rows) {
                for c in tc * OUTLIER_TILE..((tc + 1) * OUTLIER_TILE).min(cols) {
                    out.data[r * cols + c] = f32::NAN;
                }
            }
        }
    }
    out
}

/// Registrations of the groups by tracking: group `j` against the
/// compensated mean of groups `0..j`, from the motion extrapolated from the
/// two previous groups, at full resolution, and also coarse to fine where
/// that fit had to travel from its start (the one with the lower loss
/// kept). Group 0 defines the coordinates.
fn track_groups(
    images: &[Vec<Plane>],
    groups: &[Group],
    noise: &[NoiseModel],
    data: &Prepared,
    coarse: &RegSettings,
    fine: &RegSettings,
    huber_k: f64,
) -> Vec<global::Registration> {
    let (rows, cols) = (data.rows, data.cols);
    let mut fits: Vec<global::Registration> = Vec::with_capacity(groups.len());
    // the compensated mean of the groups fitted so far, kept as running sums
    let mut running = PulledMean::new(rows, cols);
    for j in 0..groups.len() {
        let (template, captures) = if j == 0 {
            (images[0][0].clone(), groups[0].size())
        } else {
            let warp = fits[j - 1].warp;
            let position = |r: usize, c: usize| warp.apply(r as f64, c as f64);
            let mean = running.add_and_mean(
                &images[j - 1][0],
                groups[j - 1].size() as f64,
                warp_pull(&warp, &position),
            );
            (mean, groups[..j].iter().map(Group::size).sum())
        };
        // noise of a capture-weighted mean of `j` group means
        let c = captures as f64;
        let read = match data.mode {
            ReadMode::Nondestructive => 2.0 * j.max(1) as f64 * data.read_var,
            ReadMode::Destructive => c * data.read_var,
        };
        let tnoise = NoiseModel {
            alpha: 1.0 / c,
            beta: read / (c * c),
        };
        let nm = noise[j].plus(tnoise);
        let init = match j {
            0 | 1 => GlobalModel::identity(),
            _ => GlobalModel::lerp(&fits[j - 2].warp, &fits[j - 1].warp, 2.0),
        };
        let loss = |f: &global::Registration| {
            group_loss(
                &template,
                tnoise,
                &images[j][0],
                noise[j],
                &f.warp,
                huber_k,
                fine.pixel_stride,
            )
        };
        // The full-resolution fit first (its template's finest level is
        // the same whether or not coarser ones are built).
        let finest_template = template_pyramid(&template, 1);
        let from_fine = global::register(&finest_template, &images[j], nm, &init, fine);
        // A full-resolution fit that ends within `SAME_BASIN_PX` of its
        // start (the motion extrapolated from the two groups before) found
        // the start inside a basin of its loss: the motion went on as it
        // had. The coarse-to-fine candidate is for a start outside the
        // basin (the first step from the identity, a jump of a shake, a
        // whole-pixel step), where the fit has to travel. (A start that
        // lay in an alias's basin would need the motion to have jumped by
        // a period of the texture from the extrapolation; measured on the
        // motion benchmark's stack, every such fit moved under 0.22 px
        // and the coarse levels ended within 0.12 px of it, so they cost
        // a third of the motion stage's first pass for nothing.)
        let travelled = warp_distance(&init, &from_fine.warp, rows, cols) >= SAME_BASIN_PX;
        let best = if coarse.coarsest == 0 || j == 0 || (j >= 2 && !travelled) {
            from_fine
        } else {
            let tpyr = template_pyramid(&template, coarse.coarsest + 1);
            // The coarse-to-fine candidate's coarse levels; where they end
            // within `SAME_BASIN_PX` of where the full-resolution fit
            // converged, the finest level's iterations from there would
            // converge to the same optimum of the same loss (measured:
            // they did, to the fits' own dither), so they are not run
            // again, and there is nothing to compare.
            let above_finest = RegSettings {
                finest: 1,
                ..*coarse
            };
            let coarse_levels = global::register(&tpyr, &images[j], nm, &init, &above_finest);
            if warp_distance(&coarse_levels.warp, &from_fine.warp, rows, cols) < SAME_BASIN_PX {
                from_fine
            } else {
                let finest_only = RegSettings {
                    coarsest: 0,
                    ..*coarse
                };
                let from_coarse =
                    global::register(&tpyr, &images[j], nm, &coarse_levels.warp, &finest_only);
                // the coarse-to-fine fit wins ties
                if loss(&from_fine) < loss(&from_coarse) {
                    from_fine
                } else {
                    from_coarse
                }
            }
        };
        fits.push(best);
    }
    fits
}

/// The group warps `warps` (group centres `centres`) composed with the
/// inverse of their interpolation at capture 1, so that capture 1 defines
/// the coordinates (unchanged where that warp is singular).
fn referred_to_capture_1(warps: &[GlobalModel], centres: &[f64]) -> Vec<GlobalModel> {
    let mut out = warps.to_vec();
    let (s, w) = time_weights(centres, 1.0);
    let at1 = GlobalModel::lerp(&warps[s], &warps[s + 1], w);
    if let Some(inv) = at1.inverse() {
        for wj in out.iter_mut() {
            *wj = wj.compose(&inv);
        }
    }
    out
}

/// Pixels per group (about) on the lattice of the check that a significant
/// global motion fits the data no worse than the static template (see
/// `estimate_motion`). It looks for a gross misfit (a motion-compensated
/// template built on aliases of a periodic texture fitted 17 times worse
/// than the static one), which a thousand pixels per group show as well as
/// all of them: on 256x256x16 the check costs 0.8 ms, against 2.2 on every
/// 16th pixel.
const GROSS_MISFIT_SAMPLES: usize = 1024;

/// Two fits whose warps place no sensor corner this far apart (pixels)
/// start in the same basin of the finest level's loss: a quarter of the
/// shortest period a texture can have on the pixel lattice (2 px), so that
/// no alias lies between them. Used where a finest-level fit would only
/// repeat one that already converged there: the tracked start's two
/// candidates ([`track_groups`]) and the usual start against the tracked
/// one (`estimate_motion`'s first pass).
const SAME_BASIN_PX: f64 = 0.25;

/// The precision (pixels) the tracked start of the first global pass is
/// fitted to: it only has to land in the basin of the refinement passes
/// that follow, within [`SAME_BASIN_PX`] of their optimum, so a fifth of
/// that is ample; the refinement passes then fit to the precision target.
const TRACKED_START_TARGET_PX: f64 = 0.05;

/// The sparsest lattice stride of the tracked start's registrations on
/// images of up to [`MIN_TRACKED_SAMPLES`]` * MAX_TRACKED_STRIDE` pixels.
const MAX_TRACKED_STRIDE: usize = 64;

/// The fewest pixels the tracked start's lattice keeps (as
/// [`MIN_FIT_SAMPLES`] for the fits).
const MIN_TRACKED_SAMPLES: usize = 16_384;

/// The lattice stride of the tracked start's registrations for groups
/// whose translation bound over all pixels is `crb_px` and whose fits use
/// stride `stride`: as in [`fit_stride`], the largest that keeps the bound
/// within [`TRACKED_START_TARGET_PX`]` / sqrt(2)`, never denser than
/// `stride` (the group-to-group registrations were a third of the motion
/// stage's time on a 256x256x16 stack at the fits' own stride).
fn tracked_start_stride(crb_px: f64, stride: usize, (rows, cols): (usize, usize)) -> usize {
    if !(crb_px > 0.0 && crb_px.is_finite()) {
        return stride;
    }
    let cap = stride_cap(MAX_TRACKED_STRIDE, MIN_TRACKED_SAMPLES, rows * cols);
    let k = 0.5 * (TRACKED_START_TARGET_PX / crb_px).powi(2);
    let k = (k.floor() as usize).clamp(stride, cap.max(stride));
    spread_stride(k, MAX_TRACKED_STRIDE.max(stride), cols)
}

/// The robust (Huber) loss of one group mean `img` against `template` seen
/// through `warp` (template coordinates to image coordinates), noise models
/// `tnoise` of the template and `noise` of the image, over the pixel lattice
/// of stride `stride` that the registrations use
/// ([`global::RegSettings::pixel_stride`]), scaled to the lattice's full
/// pixel count; infinite for a singular warp or where under half of the
/// lattice overlaps.
///
/// On the lattice, not the whole image: the losses compare fits made on
/// those pixels, so their differences are the likelihood ratios the margins
/// (`dof + sigma sqrt(2 dof)` in the fitted parameters) are made for, at a
/// `stride`-th of the cost (these full-image passes were 18% of the motion
/// stage's time on a 256x256x16 stack at stride 10).
fn group_loss(
    template: &Plane,
    tnoise: NoiseModel,
    img: &Plane,
    noise: NoiseModel,
    warp: &GlobalModel,
    huber_k: f64,
    stride: usize,
) -> f64 {
    let Some(inverse) = warp.inverse() else {
        return f64::INFINITY;
    };
    let cols = img.cols;
    // per row (loss, count), summed in row order: the same bits on any
    // thread count
    let per_row: Vec<(f64, usize, usize)> = (0..img.rows)
        .into_par_iter()
        .map(|r| {
            let mut loss = 0.0;
            let mut count = 0usize;
            let mut lattice = 0usize;
            for c in global::lattice_columns(r, stride, cols) {
                lattice += 1;
                let x = img.data[r * cols + c];
                let (tr, tc) = inverse.apply(r as f64, c as f64);
                let t = template.sample(tr, tc);
                if x.is_nan() || t.is_nan() {
                    continue;
                }
                // the template's noise as scaled by its interpolation: a loss
                // that ignored it would favour fractional positions on noise
                let var = noise.variance(t, 0)
                    + local::bilinear_variance_factor(tr, tc) * tnoise.variance(t, 0);
                loss += global::huber_loss_z2(f64::from(x - t).powi(2) / var, huber_k);
                count += 1;
            }
            (loss, count, lattice)
        })
        .collect();
    let (loss, count, total) = per_row.iter().fold((0.0, 0usize, 0usize), |a, b| {
        (a.0 + b.0, a.1 + b.1, a.2 + b.2)
    });
    // Scaled to the whole lattice: a warp must not lower its loss by moving
    // pixels off the template; under half of them left is no fit.
    if 2 * count < total {
        f64::INFINITY
    } else {
        loss * total as f64 / count as f64
    }
}

/// The robust (Huber) chi-square-like loss of a global fit: every group
/// mean's pixels against the fit's motion-compensated template at the
/// warped position, normalised by the noise of both.
fn fit_loss(data: &Prepared, fit: &GlobalFit, tnoise: NoiseModel, huber_k: f64) -> f64 {
    fit_loss_on(data, fit, tnoise, huber_k, fit.stride)
}

/// [`fit_loss`] on the lattice of every `stride`-th pixel.
fn fit_loss_on(
    data: &Prepared,
    fit: &GlobalFit,
    tnoise: NoiseModel,
    huber_k: f64,
    stride: usize,
) -> f64 {
    sum_over_groups(fit.groups.len(), |j| {
        group_loss(
            &fit.template,
            tnoise,
            &fit.means[j],
            data.group_noise(&fit.groups[j]),
            &fit.warps[j],
            huber_k,
            stride,
        )
    })
}

/// `loss(j)` summed over groups `0..groups`, computed in parallel and added
/// in group order: the same bits on any thread count.
fn sum_over_groups(groups: usize, loss: impl Fn(usize) -> f64 + Sync) -> f64 {
    (0..groups)
        .into_par_iter()
        .map(&loss)
        .collect::<Vec<f64>>()
        .iter()
        .sum()
}

/// Whether the groups' fitted parameters `idx` differ by more than their
/// noise: the Wald statistic `sum_j (p_j - p_mean)' F_j (p_j - p_mean)`, with
/// `F_j` group `j`'s Fisher information about those parameters (the Schur
/// complement of its information matrix, the other parameters marginalised)
/// and `p_mean` the information-weighted mean, is chi-square with
/// `|idx| (J - 1)` degrees of freedom when those parameters do not change
/// over the exposure; the motion is kept when it exceeds
/// `dof + sigma sqrt(2 dof)`. Comparing fits with each other rather than
/// residual losses under two templates keeps the test free of the
/// template's own (interpolated, correlated) noise.
fn wald_significant(fits: &[global::Registration], idx: &[usize], sigma: f64) -> bool {
    let k = idx.len();
    if fits.len() < 2 || k == 0 {
        return false;
    }
    // the model's parameter count is the highest index with information
    let m = (0..6)
        .rev()
        .find(|&a| fits[0].information[a][a] != 0.0)
        .map_or(0, |a| a + 1);
    if idx.iter().any(|&i| i >= m) {
        return false;
    }
    let rest: Vec<usize> = (0..m).filter(|a| !idx.contains(a)).collect();
    // Schur complement F = H_kk - H_kr H_rr^-1 H_rk per fit
    let reduced: Vec<[[f64; 6]; 6]> = fits
        .iter()
        .map(|f| {
            let h = &f.information;
            let mut out = [[0.0; 6]; 6];
            for (a, &ia) in idx.iter().enumerate() {
                for (b, &ib) in idx.iter().enumerate() {
                    out[a][b] = h[ia][ib];
                }
            }
            if !rest.is_empty() {
                for (b, &ib) in idx.iter().enumerate() {
                    let mut hrr = [[0.0; 6]; 6];
                    let mut col = [0.0; 6];
                    for (x, &ix) in rest.iter().enumerate() {
                        for (y, &iy) in rest.iter().enumerate() {
                            hrr[x][y] = h[ix][iy];
                        }
                        col[x] = h[ix][ib];
                    }
                    if let Some(sol) = global::solve(&mut hrr, &mut col, rest.len()) {
                        for (a, &ia) in idx.iter().enumerate() {
                            let s: f64 = rest
                                .iter()
                                .enumerate()
                                .map(|(x, &ix)| h[ia][ix] * sol[x])
                                .sum();
                            out[a][b] -= s;
                        }
                    }
                }
            }
            out
        })
        .collect();
    let mut hsum = [[0.0f64; 6]; 6];
    let mut hp = [0.0f64; 6];
    for (f, h) in fits.iter().zip(&reduced) {
        for a in 0..k {
            for b in 0..k {
                hsum[a][b] += h[a][b];
                hp[a] += h[a][b] * f.params[idx[b]];
            }
        }
    }
    let Some(mean) = global::solve(&mut hsum, &mut hp, k) else {
        return false;
    };
    let mut stat = 0.0;
    for (f, h) in fits.iter().zip(&reduced) {
        for a in 0..k {
            for b in 0..k {
                stat += (f.params[idx[a]] - mean[a]) * h[a][b] * (f.params[idx[b]] - mean[b]);
            }
        }
    }
    let dof = (k * (fits.len() - 1)) as f64;
    stat > dof + sigma * (2.0 * dof).sqrt()
}

/// How far below `significance_sigma` the pre-test of
/// [`rich_model_may_help`] sets its threshold (it may only let through
/// more fits than the full test would keep, never fewer).
const PRETEST_MARGIN_SIGMA: f64 = 2.0;

/// A cheap pre-test of the richer global model: one Gauss-Newton step of
/// `kind` per group from the translation fit, against the translation's
/// compensated template, gives one-step estimates of the extra parameters
/// (asymptotically as efficient as the full fit when the translation fit is
/// consistent); the full fit of `kind` is only worth running when their
/// variation over the groups passes the Wald test of [`wald_significant`]
/// at `significance_sigma - PRETEST_MARGIN_SIGMA`. A rotation that changes
/// over the exposure passes by far; on a scene the translation explains,
/// this costs one iteration per group instead of two passes of the rich fit.
fn rich_model_may_help(
    data: &Prepared,
    translation: FitView<'_>,
    kind: GlobalModelKind,
    extra: &[usize],
    tnoise: NoiseModel,
    opts: &AutoMotionOptions,
) -> bool {
    let settings = RegSettings {
        kind,
        huber_k: opts.huber_k,
        max_iterations: 1,
        tolerance_px: 0.0,
        coarsest: 0,
        finest: 0,
        pixel_stride: translation.stride,
    };
    let tpyr = template_pyramid(translation.template, 1);
    let one_step: Vec<global::Registration> = (0..translation.groups.len())
        .into_par_iter()
        .map(|j| {
            let g = &translation.groups[j];
            let m = data.group_noise(g);
            let nm = m.plus(tnoise);
            let img = std::slice::from_ref(translation.means[j]);
            global::register(&tpyr, img, nm, &translation.warps[j], &settings)
        })
        .collect();
    let sigma = (opts.significance_sigma - PRETEST_MARGIN_SIGMA).max(0.0);
    wald_significant(&one_step, extra, sigma)
}

/// What [`rich_model_may_help`] reads of a translation fit, borrowed (from
/// a finished [`GlobalFit`] or from one between its passes).
struct FitView<'a> {
    groups: &'a [Group],
    /// per group, its mean charge per capture
    means: Vec<&'a Plane>,
    stride: usize,
    /// per group, referred to capture 1
    warps: &'a [GlobalModel],
    template: &'a Plane,
}

/// The outcome of one global fit.
struct GlobalFit {
    groups: Vec<Group>,
    /// per group, its mean charge per capture (the finest pyramid level the
    /// fit registered)
    means: Vec<Plane>,
    /// the pixel stride of its registrations (see `fit_stride`)
    stride: usize,
    /// per group, referred to capture 1
    warps: Vec<GlobalModel>,
    /// per group, the last pass's registrations (before the referral)
    fits: Vec<global::Registration>,
    /// the motion-compensated template
    template: Plane,
    /// Whether the fit stopped before its last pass because neither its
    /// translation nor the richer model's pre-test passed at the pre-test's
    /// lowered threshold (see `run` in [`estimate_motion`]); the pre-test
    /// is then not run again.
    stopped_motionless: bool,
}

impl GlobalFit {
    fn view(&self) -> FitView<'_> {
        FitView {
            groups: &self.groups,
            means: self.means.iter().collect(),
            stride: self.stride,
            warps: &self.warps,
            template: &self.template,
        }
    }
}

/// How many groups the local stage splits the exposure into (when the
/// stack has enough captures; fewer captures give one capture per group).
///
/// Fixed, not chosen from the SNR like the global groups, because the
/// local stage needs more from its groups than a precise vector:
/// - *fewer* groups blur a moving object over more of its path inside each
///   group and leave the per-pixel choice (`local::pick_trajectories`) a
///   consistency test of `J - 1` degrees of freedom: with 2 groups, one,
///   too weak to tell an object's pixels from the background it uncovers
///   (measured on `reproduce motion`'s object case, cameraman: 2 groups of
///   8, which the Cramer-Rao rule of the global groups picks there for its
///   flat sky, -3.5 dB from oracle; 4 groups -0.7 dB);
/// - *more* groups each lose a capture in non-destructive mode (the read
///   they would share, `local_groups`: 7 of 16 captures with 8 groups) and
///   are noisier (dead-leaves: 8 groups of 2, -2.3 dB; 4 groups -1.4 dB).
///
/// Measured on the object case over 6 seeds, 16 captures (auto - oracle,
/// dB, dead-leaves / cameraman / lena): 2 groups (`local_group` 8) -5.8 /
/// -3.5 / -2.0, 3 groups -2.8 / -2.5 / -1.1, 4 groups -1.4 / -0.7 / -1.2,
/// 5 groups -3.2 / -2.3 / -1.5; the other cases do not change. Spot checks
/// at 8 and 32 captures (object case, one seed, cameraman and dead-leaves)
/// put 4 groups within 0.7 dB of the best group size tried (1 to 8
/// captures per group).
const LOCAL_GROUP_COUNT: usize = 4;

/// Chooses the local group size and tile side. The group size gives
/// [`LOCAL_GROUP_COUNT`] groups; the tile side is the smallest of 8, 12
/// and 16 pixels whose median tile's translation bound, one such group
/// against the template, meets the target (else 16): a moving object's
/// boundary is resolved by its tiles (a tile that straddles it keeps a
/// compromise trajectory), and a tile too small for the noise gives noisy
/// trajectories that the background then follows.
fn choose_local(
    data: &Prepared,
    template: &Plane,
    tnoise: NoiseModel,
    opts: &AutoMotionOptions,
) -> (usize, usize) {
    let n = data.n;
    let g = opts.local_group.unwrap_or((n / LOCAL_GROUP_COUNT).max(1));
    let (gr, gc) = template.gradient();
    let median_crb = |tile: usize| -> f64 {
        // a typical local group: one read shorter after the first in
        // non-destructive mode (`local_groups`)
        let grp = local_groups(n, g, data.mode)
            .get(1)
            .copied()
            .unwrap_or(Group { a: 0, b: g });
        let m = data.group_noise(&grp);
        let groups = (n / g).max(1) as f64;
        // (tile by tile, tiles in parallel)
        let corners: Vec<(usize, usize)> = (0..data.rows)
            .step_by(tile)
            .flat_map(|r0| (0..data.cols).step_by(tile).map(move |c0| (r0, c0)))
            .collect();
        let mut crbs: Vec<f64> = corners
            .par_iter()
            .map(|&(r0, c0)| {
                let rect = (
                    r0,
                    (r0 + tile).min(data.rows),
                    c0,
                    (c0 + tile).min(data.cols),
                );
                translation_crb(
                    template,
                    &gr,
                    &gc,
                    rect,
                    |t| m.variance(t, 0) * (1.0 + 1.0 / groups),
                    |t| tnoise.variance(t, 0),
                )
            })
            .collect();
        crbs.sort_by(f64::total_cmp);
        crbs[crbs.len() / 2]
    };
    let tile = match opts.tile_px {
        Some(t) => t,
        None => [8, 12, 16]
            .into_iter()
            .find(|&t| median_crb(t) <= opts.target_local_px)
            .unwrap_or(16),
    };
    (g, tile)
}

/// The largest distance (pixels) by which two warps place a sensor corner
/// apart (for affine maps, the largest over the sensor).
fn warp_distance(a: &GlobalModel, b: &GlobalModel, rows: usize, cols: usize) -> f64 {
    let corners = [
        (0.0, 0.0),
        (0.0, cols as f64),
        (rows as f64, 0.0),
        (rows as f64, cols as f64),
    ];
    corners
        .iter()
        .map(|&(r, c)| {
            let (ar, ac) = a.apply(r, c);
            let (br, bc) = b.apply(r, c);
            (ar - br).hypot(ac - bc)
        })
        .fold(0.0, f64::max)
}

/// The mean charge per capture of group `g` in capture-1 coordinates, each
/// capture's increment `d_k = Q_k - Q_(k-1)` pulled back by its own global
/// warp `global[k - 1]` (so that a group whose captures sit at different
/// positions, e.g. a scene stepping by whole pixels inside the group, is
/// not blurred by a single warp at its centre); per pixel the factor by
/// which the interpolation scaled the shot-noise variance (the mean over the
/// captures of `sum w^2`); and its noise model.
///
/// Noise (non-destructive reads): `sum_k W_k(V_k - V_(k-1))` keeps the two
/// end reads (`2 sigma_r^2`) and, for each pair of consecutive captures, the
/// read between them sampled at two positions `delta` apart,
/// `W_k(V_k) - W_(k+1)(V_k)`. Where the warps agree it telescopes out; for
/// bilinear weights and white read noise its variance is
/// `sigma_r^2 sum_i (w_i(p) - w_i(p + delta))^2`, which is `2 delta^2
/// sigma_r^2` for a small shift along one axis and at most `2 sigma_r^2`
/// (disjoint supports). The bound `2 sigma_r^2 min(1, 2 delta^2)` per pair,
/// `delta` the largest corner distance of the two warps, is exact for whole-pixel
/// steps and slightly conservative otherwise.
/// Destructive reads: `g sigma_r^2` whatever the warps.
fn compensated_group_mean(
    data: &Prepared,
    g: &Group,
    global: &[GlobalModel],
) -> (Plane, Plane, NoiseModel) {
    let (rows, cols) = (data.rows, data.cols);
    let size = g.size() as f64;
    let captures = g.a + 1..=g.b;
    let mut out = Plane::filled(rows, cols, f32::NAN);
    let mut scale = Plane::filled(rows, cols, 1.0);
    // Where every capture's warp is a translation
    // ([`GlobalModel::as_translation`]), a capture's column taps are the
    // same on every row and its row taps on every column: found once, the
    // same samples and factors to the bit as the per-pixel path.
    let translations: Option<Vec<(f64, f64)>> = captures
        .clone()
        .map(|k| global[k - 1].as_translation())
        .collect();
    if let Some(shifts) = translations {
        // per capture of the group, per column: the taps and the factor's
        // column part
        let col_taps: Vec<ShiftedTaps> = shifts
            .iter()
            .map(|&(_, dc)| ShiftedTaps::new(dc, cols, cols))
            .collect();
        let col_factor: Vec<Vec<f64>> = shifts
            .iter()
            .map(|&(_, dc)| {
                (0..cols)
                    .map(|c| local::bilinear_axis_factor(c as f64 + dc))
                    .collect()
            })
            .collect();
        out.data
            .par_chunks_mut(cols)
            .zip(scale.data.par_chunks_mut(cols))
            .enumerate()
            .for_each_init(
                || {
                    (
                        vec![0.0f64; cols],
                        vec![0.0f64; cols],
                        vec![0.0f32; cols],
                        vec![0.0f32; cols],
                    )
                },
                |(sums, factors, his, los), (r, (row, srow))| {
                    // capture by capture along the row (each pixel's terms
                    // still added in capture order: the same bits as pixel
                    // by pixel, with two rows of two planes read at a time)
                    sums.fill(0.0);
                    factors.fill(0.0);
                    for (i, k) in captures.clone().enumerate() {
                        let (drow, _) = shifts[i];
                        let x = r as f64 + drow;
                        let rf = local::bilinear_axis_factor(x);
                        // the samples of `Q_k` and `Q_(k-1)` on row `r`
                        // (NaN off the sensor)
                        if let Some(rt) = bilinear_taps(x, rows) {
                            RowPair::new(&data.q[k], rt).samples_into(&col_taps[i], 0..cols, his);
                            RowPair::new(&data.q[k - 1], rt).samples_into(
                                &col_taps[i],
                                0..cols,
                                los,
                            );
                        } else {
                            his.fill(f32::NAN);
                            los.fill(f32::NAN);
                        }
                        for (((sum, factor), (&hi, &lo)), &cf) in sums
                            .iter_mut()
                            .zip(factors.iter_mut())
                            .zip(his.iter().zip(los.iter()))
                            .zip(&col_factor[i])
                        {
                            *sum += f64::from(hi) - f64::from(lo);
                            *factor += rf * cf;
                        }
                    }
                    for (((o, s), &sum), &factor) in row
                        .iter_mut()
                        .zip(srow.iter_mut())
                        .zip(sums.iter())
                        .zip(factors.iter())
                    {
                        *o = (sum / size) as f32;
                        *s = (factor / size) as f32;
                    }
                },
            );
    } else {
        out.data
            .par_chunks_mut(cols)
            .zip(scale.data.par_chunks_mut(cols))
            .enumerate()
            .for_each(|(r, (row, srow))| {
                for (c, (o, s)) in row.iter_mut().zip(srow.iter_mut()).enumerate() {
                    let mut sum = 0.0f64;
                    let mut factor = 0.0f64;
                    for k in captures.clone() {
                        let (wr, wc) = global[k - 1].apply(r as f64, c as f64);
                        let hi = data.q[k].sample(wr, wc);
                        let lo = data.q[k - 1].sample(wr, wc);
                        sum += f64::from(hi) - f64::from(lo);
                        factor += local::bilinear_variance_factor(wr, wc);
                    }
                    // NaN (off the sensor or saturated) propagates through `sum`
                    *o = (sum / size) as f32;
                    *s = (factor / size) as f32;
                }
            });
    }
    let changes: f64 = (g.a + 1..g.b)
        .map(|k| {
            let d = warp_distance(&global[k - 1], &global[k], rows, cols);
            (2.0 * d * d).min(1.0)
        })
        .sum();
    let read = match data.mode {
        ReadMode::Nondestructive => (2.0 + 2.0 * changes) * data.read_var,
        ReadMode::Destructive => size * data.read_var,
    };
    (
        out,
        scale,
        NoiseModel {
            alpha: 1.0 / size,
            beta: read / (size * size),
        },
    )
}

/// The capture-weighted mean of the planes (NaN where none has data).
fn mean_of(planes: &[Plane], groups: &[Group]) -> Plane {
    let (rows, cols) = (planes[0].rows, planes[0].cols);
    let mut out = Plane::filled(rows, cols, f32::NAN);
    let width = cols.max(1);
    // rows in parallel, each pixel's sum over the planes in their order
    out.data
        .par_chunks_mut(width)
        .enumerate()
        .for_each(|(r, row)| {
            for (c, o) in row.iter_mut().enumerate() {
                let i = r * width + c;
                let mut sum = 0.0f64;
                let mut weight = 0.0f64;
                for (p, g) in planes.iter().zip(groups) {
                    let v = p.data[i];
                    if !v.is_nan() {
                        sum += f64::from(v) * g.size() as f64;
                        weight += g.size() as f64;
                    }
                }
                if weight > 0.0 {
                    *o = (sum / weight) as f32;
                }
            }
        });
    out
}

/// The capture-weighted mean of the group means pulled back to capture-1
/// coordinates by `warp(j)`; NaN where no group has data.
fn compensated_mean(
    images: &[Vec<Plane>],
    groups: &[Group],
    warp: impl Fn(usize) -> GlobalModel + Sync,
    rows: usize,
    cols: usize,
) -> Plane {
    let warps: Vec<GlobalModel> = (0..groups.len()).map(warp).collect();
    let positions: Vec<_> = warps
        .iter()
        .map(|w| move |r: usize, c: usize| w.apply(r as f64, c as f64))
        .collect();
    let pulls: Vec<(&Plane, f64, Pull<'_>)> = groups
        .iter()
        .enumerate()
        .map(|(j, g)| {
            (
                &images[j][0],
                g.size() as f64,
                warp_pull(&warps[j], &positions[j]),
            )
        })
        .collect();
    pulled_mean(rows, cols, &pulls)
}

/// How a mean pulls an image through `warp`, whose `apply` is `position`:
/// a pure translation (whose `apply` is exactly `(r + m02, c + m12)`) by
/// the row-wise taps of [`PulledMean::add_translated`], the same samples.
fn warp_pull<'a>(
    warp: &GlobalModel,
    position: &'a (dyn Fn(usize, usize) -> (f64, f64) + Sync),
) -> Pull<'a> {
    match warp.as_translation() {
        Some((drow, dcol)) => Pull::Translated(drow, dcol),
        None => Pull::Mapped(position),
    }
}
