//! Dense local residual motion (moving objects) on top of the global model.
//!
//! Input: the group means `C_j` of consecutive captures, each already warped
//! into capture-1 coordinates by the global model, so that a static scene (or
//! pure camera shake) gives `C_j(x) ~ T(x)` everywhere. In non-destructive
//! mode the groups share no read (see `local_groups`). Tiles are cut in
//! capture-1 (reference) coordinates; per tile and group we look for the
//! residual displacement `v_j` with `C_j(x + v_j) ~ R(x)`, the residual of a
//! point formed at the group pixel nearest to where it is (`round(x + v_j)`)
//! against the reference interpolated at the remaining fraction:
//!
//! 1. integer search around a predicted vector of the Huber loss of the
//!    noise-normalised residual plus a penalty `lambda |v - v_pred|^2`,
//!    `lambda` in the same chi-square units. Pass 0 tracks each tile from
//!    group to group: group `j` against the mean of groups `0..j` pulled back
//!    along the tile's vectors, around the vector extrapolated from the two
//!    before (a moving object is sharp there; in the mean of all groups it is
//!    smeared along its whole path), and judges the trajectory against the
//!    leave-one-out mean of the other groups pulled along it by whole pixels;
//!    later passes search around the previous pass's vectors;
//! 2. sub-pixel refinement by penalised Gauss-Newton on the bilinear residual;
//! 3. the tile's trajectory in time: the lowest-order polynomial (constant
//!    velocity, then constant acceleration) within half a pixel rms of the
//!    matched vectors (`smooth_trajectory`): group vectors lock to whole
//!    pixels and see a motion that steps by whole pixels as blur, and the
//!    tracked estimator needs the per-capture positions, not the groups';
//! 4. a likelihood-ratio test: the tile keeps its trajectory only if it
//!    lowers the chi-square-like loss by more than chance would (`2 (J - 1)`
//!    degrees of freedom, threshold `dof + s sqrt(2 dof)`);
//! 5. per pixel, a choice among the global model and the accepted
//!    trajectories of the 3x3 neighbouring tiles (`pick_trajectories`): each
//!    candidate judged by the robust consistency of the group samples along
//!    its own trajectory, up to where the point is occluded, summed over the
//!    best 5x5 window that contains the pixel ("shiftable windows": sharp
//!    motion boundaries), biased toward the global model, with the pixel's
//!    own evidence as a veto;
//! 6. new references: per group `j`, the mean of the other groups pulled
//!    back along the field (leave-one-out: a template that contained group
//!    `j` itself would confirm whatever vectors it was built along).
//!
//! Pass 0 tests "no residual motion" against the globally compensated mean
//! of all groups, later passes against the leave-one-out references
//! (template <-> motion iteration; it stops when no tile is accepted).
//! Before pass 0 tracks anything, each tile's loss under "no residual
//! motion" is set against a floor under the loss any trajectory could reach
//! (its noise-only level, from the noise models scaled to the stack's own
//! measured level: `tracking_may_pay`); a tile that could not pass the test
//! is not tracked, and where the global model explains every tile the
//! local stage ends there with a zero field.

use rayon::prelude::*;

use super::global::{NoiseModel, huber_loss, huber_loss_moments, huber_weight};
use super::plane::{Plane, PulledMean, Taps};

/// Settings of the local stage.
#[derive(Debug, Clone)]
pub(crate) struct LocalSettings {
    pub tile: usize,
    pub radius: usize,
    pub passes: usize,
    pub penalty_scale: f64,
    pub huber_k: f64,
    pub significance_sigma: f64,
    /// the groups' mid-times (capture units)
    pub times: Vec<f64>,
}

/// The residual field per group, `(drow, dcol)` planes in capture-1
/// coordinates, which pixels use a local vector, and whose: the tile whose
/// trajectory each pixel follows (`None`: the global model).
#[derive(Debug, Clone)]
pub(crate) struct LocalField {
    pub drow: Vec<Plane>,
    pub dcol: Vec<Plane>,
    pub mask: Vec<bool>,
    pub picks: Vec<Option<usize>>,
}

struct Ctx<'a> {
    comp: &'a [Plane],
    /// per group and pixel: the factor by which the global warp's bilinear
    /// interpolation scaled the noise variance of `comp`
    vscale: &'a [Plane],
    noise: &'a [NoiseModel],
    reference: &'a Plane,
    ref_gr: &'a Plane,
    ref_gc: &'a Plane,
    ref_noise: NoiseModel,
    /// When set, group `j` is compared with `reference_of[j]` instead of
    /// `reference`, with the gradients `grads_of[j]` when those are set.
    reference_of: Option<&'a [Plane]>,
    grads_of: Option<&'a [(Plane, Plane)]>,
    huber_k: f64,
}

/// The factor `sum w^2` by which bilinear interpolation at offset `v` scales
/// the variance of independent pixel noise.
#[inline]
pub(crate) fn bilinear_variance_factor(fr: f64, fc: f64) -> f64 {
    bilinear_axis_factor(fr) * bilinear_axis_factor(fc)
}

/// One axis's part of [`bilinear_variance_factor`]: `(1 - f)^2 + f^2` for
/// the fraction `f` of the coordinate `x`.
#[inline]
pub(crate) fn bilinear_axis_factor(x: f64) -> f64 {
    let f = fraction(x);
    (1.0 - f).powi(2) + f * f
}

/// `x` rounded to the nearest integer (ties away from zero), saturating;
/// 0 for NaN.
#[inline]
fn round_to_i64(x: f64) -> i64 {
    x.round() as i64
}

/// `x - floor(x)`, without the `floor` call (slow on baseline x86-64).
#[inline]
fn fraction(x: f64) -> f64 {
    let f = x - (x as i64) as f64;
    if f < 0.0 { f + 1.0 } else { f }
}

/// The group images `(comp, vscale, noise)` of a [`Ctx`].
type Groups<'a> = (&'a [Plane], &'a [Plane], &'a [NoiseModel]);

impl<'a> Ctx<'a> {
    /// A context comparing every group with `reference` (and its gradients).
    fn new(
        (comp, vscale, noise): Groups<'a>,
        (reference, ref_gr, ref_gc): (&'a Plane, &'a Plane, &'a Plane),
        ref_noise: NoiseModel,
        huber_k: f64,
    ) -> Self {
        Ctx {
            comp,
            vscale,
            noise,
            reference,
            ref_gr,
            ref_gc,
            ref_noise,
            reference_of: None,
            grads_of: None,
            huber_k,
        }
    }
}

impl Ctx<'_> {
    /// Normalised residual `C_j(y) - R(y - v)` of group `j` at pixel
    /// `y = (r, c)`, and its variance; `None` where there is no data. The
    /// noisy group image is used at its own pixels and the (low-noise)
    /// reference is interpolated, so the noise level of the residual hardly
    /// depends on `v` (what remains, the reference's share, is modelled).
    #[inline]
    fn z(&self, j: usize, r: usize, c: usize, v: [f64; 2], ref_factor: f64) -> Option<(f64, f64)> {
        let reference = self.reference_for(j);
        let taps = Taps::at(
            r as f64 - v[0],
            c as f64 - v[1],
            reference.rows,
            reference.cols,
        )?;
        let (e, var) = self.residual(j, r, c, &taps, ref_factor)?;
        Some((e / var.sqrt(), var))
    }

    /// The residual `C_j(y) - R(y - v)` of [`Ctx::z`] (not normalised) and
    /// its variance, the reference read at `taps`, the bilinear taps of
    /// `y - v`; `None` where there is no data.
    #[inline]
    fn residual(
        &self,
        j: usize,
        r: usize,
        c: usize,
        taps: &Taps,
        ref_factor: f64,
    ) -> Option<(f64, f64)> {
        let x = self.comp[j].at(r, c);
        let t = self.reference_for(j).sample_at(taps);
        if x.is_nan() || t.is_nan() {
            return None;
        }
        let var = f64::from(self.vscale[j].at(r, c)) * self.noise[j].variance(t, 0)
            + ref_factor * self.ref_noise.variance(t, 0);
        Some((f64::from(x - t), var))
    }

    /// The reference group `j` is compared with.
    #[inline]
    fn reference_for(&self, j: usize) -> &Plane {
        self.reference_of.map_or(self.reference, |r| &r[j])
    }

    /// The gradients of the reference group `j` is compared with.
    #[inline]
    fn grads_for(&self, j: usize) -> (&Plane, &Plane) {
        self.grads_of
            .map_or((self.ref_gr, self.ref_gc), |g| (&g[j].0, &g[j].1))
    }

    /// The group pixels `y = x + round(v)` of the reference pixels `x` in
    /// `rect`, clipped to the image. A rectangle and its vector describe
    /// scene points in capture-1 coordinates; the residual of a point is
    /// formed at the group pixel nearest to where the point is, against
    /// the reference interpolated at the remaining fraction, so that the
    /// noisy group image is read at its own pixels and the point's field
    /// lands on its capture-1 pixel (not where it is during the group).
    fn group_window(&self, rect: Rect, v: [f64; 2]) -> Rect {
        let (rows, cols) = (self.comp[0].rows as i64, self.comp[0].cols as i64);
        let shift = |a: usize, d: i64, n: i64| (a as i64 + d).clamp(0, n) as usize;
        let (dr, dc) = (round_to_i64(v[0]), round_to_i64(v[1]));
        Rect {
            r0: shift(rect.r0, dr, rows),
            r1: shift(rect.r1, dr, rows),
            c0: shift(rect.c0, dc, cols),
            c1: shift(rect.c1, dc, cols),
        }
    }

    /// Huber loss of group `j` over the rectangle, scaled to the full pixel
    /// count; infinite when under half of it has data.
    fn loss(&self, j: usize, rect: Rect, v: [f64; 2]) -> f64 {
        self.loss_below(j, rect, v, f64::INFINITY)
    }

    /// [`Ctx::loss`], or infinity as soon as a partial sum exceeds `bound`
    /// (the full-count scaling only raises the sum, so such a loss would
    /// exceed `bound` too: the search's early exit changes no result).
    fn loss_below(&self, j: usize, rect: Rect, v: [f64; 2], bound: f64) -> f64 {
        let total = rect.len();
        let rect = self.group_window(rect, v);
        let mut sum = 0.0;
        let mut n = 0usize;
        if v[0].fract() == 0.0 && v[1].fract() == 0.0 && v[0].abs() < 1e9 && v[1].abs() < 1e9 {
            // whole-pixel shift: the reference is read at its own pixels
            // (the same values `z` would interpolate, without the lookups)
            let reference = self.reference_for(j);
            let (rows, cols) = (reference.rows as isize, reference.cols as isize);
            let (vr, vc) = (v[0] as isize, v[1] as isize);
            let (comp, vscale) = (&self.comp[j], &self.vscale[j]);
            let (noise, ref_noise) = (self.noise[j], self.ref_noise);
            // the columns whose reference pixel `c - vc` is on the image
            let c_lo = (rect.c0 as isize).max(vc);
            let c_hi = (rect.c1 as isize).min(cols + vc);
            if c_lo < c_hi {
                let (c_lo, c_hi) = (c_lo as usize, c_hi as usize);
                let ref_c_lo = (c_lo as isize - vc) as usize;
                for r in rect.r0..rect.r1 {
                    let sr = r as isize - vr;
                    if !(0..rows).contains(&sr) {
                        continue;
                    }
                    let at = r * comp.cols;
                    let ref_at = sr as usize * reference.cols + ref_c_lo;
                    let xs = &comp.data[at + c_lo..at + c_hi];
                    let scales = &vscale.data[at + c_lo..at + c_hi];
                    let ts = &reference.data[ref_at..ref_at + (c_hi - c_lo)];
                    // In chunks: each pixel's loss first (a vector loop,
                    // the square roots and divisions two at a time), then
                    // the sum in pixel order (the same bits as one loop).
                    const CHUNK: usize = 32;
                    let mut losses = [0.0f64; CHUNK];
                    let mut known = [false; CHUNK];
                    for ((xs, scales), ts) in xs
                        .chunks(CHUNK)
                        .zip(scales.chunks(CHUNK))
                        .zip(ts.chunks(CHUNK))
                    {
                        for ((l, k), ((&x, &scale), &t)) in losses
                            .iter_mut()
                            .zip(known.iter_mut())
                            .zip(xs.iter().zip(scales).zip(ts))
                        {
                            let var =
                                f64::from(scale) * noise.variance(t, 0) + ref_noise.variance(t, 0);
                            *l = huber_loss(f64::from(x - t) / var.sqrt(), self.huber_k);
                            *k = !(x.is_nan() || t.is_nan());
                        }
                        for (&l, &k) in losses.iter().zip(&known).take(xs.len()) {
                            if !k {
                                continue;
                            }
                            sum += l;
                            n += 1;
                            // (the terms are not negative: a partial sum
                            // past the bound stays past it)
                            if sum > bound {
                                return f64::INFINITY;
                            }
                        }
                    }
                }
            }
        } else {
            let f = bilinear_variance_factor(v[0], v[1]);
            for r in rect.r0..rect.r1 {
                for c in rect.c0..rect.c1 {
                    if let Some((z, _)) = self.z(j, r, c, v, f) {
                        sum += huber_loss(z, self.huber_k);
                        n += 1;
                    }
                }
            }
        }
        if 2 * n < total || n == 0 {
            f64::INFINITY
        } else {
            sum * total as f64 / n as f64
        }
    }

    /// Best vector for group `j` in `rect` near `pred`.
    fn match_group(
        &self,
        j: usize,
        rect: Rect,
        pred: [f64; 2],
        radius: usize,
        lambda: f64,
    ) -> [f64; 2] {
        let pen = |v: [f64; 2]| lambda * ((v[0] - pred[0]).powi(2) + (v[1] - pred[1]).powi(2));
        let centre = [pred[0].round(), pred[1].round()];
        let rad = radius as isize;
        let mut best = (f64::INFINITY, pred);
        // Ring by ring outwards from the prediction: the best cost so far is
        // then low early, and `loss_below` abandons most far candidates
        // after a few rows (the order changes no result: the minimum cost
        // wins, ties to the vector nearest the prediction).
        for ring in 0..=rad {
            for dr in -ring..=ring {
                let edge_row = dr.abs() == ring;
                let step = if edge_row { 1 } else { (2 * ring).max(1) };
                for dc in (-ring..=ring).step_by(step as usize) {
                    let v = [centre[0] + dr as f64, centre[1] + dc as f64];
                    let cost = self.loss_below(j, rect, v, best.0 - pen(v)) + pen(v);
                    // ties go to the vector nearest the prediction
                    if cost < best.0 || (cost == best.0 && pen(v) < pen(best.1)) {
                        best = (cost, v);
                    }
                }
            }
        }
        if !best.0.is_finite() {
            return pred;
        }
        // Penalised Gauss-Newton refinement: R(y - v - d) ~ R(y - v) - grad R . d.
        let mut v = best.1;
        let (grp, gcp) = self.grads_for(j);
        let (rows, cols) = (grp.rows, grp.cols);
        for _ in 0..6 {
            let f = bilinear_variance_factor(v[0], v[1]);
            let mut h = [[lambda, 0.0], [0.0, lambda]];
            let mut g = [lambda * (v[0] - pred[0]), lambda * (v[1] - pred[1])];
            let win = self.group_window(rect, v);
            for r in win.r0..win.r1 {
                for c in win.c0..win.c1 {
                    // the reference and its gradients from one set of taps
                    let Some(taps) = Taps::at(r as f64 - v[0], c as f64 - v[1], rows, cols) else {
                        continue;
                    };
                    let (gr, gc) = (grp.sample_at(&taps), gcp.sample_at(&taps));
                    if gr.is_nan() || gc.is_nan() {
                        continue;
                    }
                    let Some((e, var)) = self.residual(j, r, c, &taps, f) else {
                        continue;
                    };
                    let w = huber_weight(e / var.sqrt(), self.huber_k) / var;
                    let (gr, gc) = (f64::from(gr), f64::from(gc));
                    h[0][0] += w * gr * gr;
                    h[0][1] += w * gr * gc;
                    h[1][1] += w * gc * gc;
                    g[0] += w * gr * e;
                    g[1] += w * gc * e;
                }
            }
            let det = h[0][0] * h[1][1] - h[0][1] * h[0][1];
            if det.is_nan() || det <= 0.0 {
                break;
            }
            let d0 = -(h[1][1] * g[0] - h[0][1] * g[1]) / det;
            let d1 = -(h[0][0] * g[1] - h[0][1] * g[0]) / det;
            let d0 = d0.clamp(-1.0, 1.0);
            let d1 = d1.clamp(-1.0, 1.0);
            v = [v[0] + d0, v[1] + d1];
            if d0.abs().max(d1.abs()) < 0.005 {
                break;
            }
        }
        let refined = self.loss(j, rect, v) + pen(v);
        if refined <= best.0 { v } else { best.1 }
    }
}

/// Pass-0 trajectories of the tiles, found by tracking: group 0 defines the
/// coordinates (its vectors are 0), and group `j` is matched against the
/// mean of groups `0..j` pulled back along their tiles' vectors, around the
/// vector extrapolated from the two before (for group 1, around 0 with twice
/// the radius). A moving object is sharp in that running mean, while the
/// mean of all groups blurs it along its whole path (half the path away
/// from the first group's position, and smeared). Tiles that are not
/// `active` keep the zero vector (they cannot be accepted, see
/// [`tracking_may_pay`]).
fn track_tiles(
    (comp, vscale, noise): Groups<'_>,
    rects: &[Rect],
    active: &[bool],
    tile: usize,
    tcols: usize,
    s: &LocalSettings,
) -> Vec<Vec<[f64; 2]>> {
    let groups = comp.len();
    let (rows, cols) = (comp[0].rows, comp[0].cols);
    let mut traj = vec![vec![[0.0f64, 0.0]; groups]; rects.len()];
    // R(x) = mean_i C_i(x + v_i(tile of x)) over the groups tracked so far
    let mut sum = PulledMean::new(rows, cols);
    sum.add_translated(&comp[0], 1.0, 0.0, 0.0);
    for j in 1..groups {
        let reference = sum.mean();
        let (ref_gr, ref_gc) = reference.gradient();
        // the mean of `j` group means: variances add with weight 1 / j^2
        let jf = j as f64;
        let ref_noise = NoiseModel::sum_of(&noise[..j]).divided_by(jf * jf);
        let ctx = Ctx::new(
            (comp, vscale, noise),
            (&reference, &ref_gr, &ref_gc),
            ref_noise,
            s.huber_k,
        );
        let found: Vec<[f64; 2]> = rects
            .par_iter()
            .enumerate()
            .map(|(t, &rect)| {
                if !active[t] {
                    return [0.0, 0.0];
                }
                let lambda = s.penalty_scale * (2.0 * rect.len() as f64).sqrt();
                let v = &traj[t];
                let (pred, radius) = if j == 1 {
                    ([0.0, 0.0], 2 * s.radius)
                } else {
                    let (a, b) = (v[j - 1], v[j - 2]);
                    ([2.0 * a[0] - b[0], 2.0 * a[1] - b[1]], s.radius)
                };
                ctx.match_group(j, rect, pred, radius, lambda)
            })
            .collect();
        for (t, v) in found.into_iter().enumerate() {
            traj[t][j] = v;
        }
        let traj = &traj;
        sum.add(&comp[j], 1.0, |r, c| {
            let v = traj[(r / tile) * tcols + c / tile][j];
            (r as f64 + v[0], c as f64 + v[1])
        });
    }
    traj
}

/// For each group `j`, the mean of the other groups `i` pulled back to the
/// reference coordinates, `C_i(x + vector(i, x))`: the template group `j`
/// is judged against. Leaving group `j` out keeps its own noise out of the
/// template it is compared with. Pass 0 pulls by its tiles' vectors rounded
/// to whole pixels, which keeps the template's noise that of a plain mean of
/// `J - 1` groups (interpolating at its noisy fractional vectors would
/// smooth the noise below the model and flatter every trajectory on a flat
/// scene); later passes pull along the refined field.
fn leave_one_out_references(
    comp: &[Plane],
    vector: impl Fn(usize, usize, usize) -> [f64; 2] + Sync,
) -> Vec<Plane> {
    let groups = comp.len();
    let (rows, cols) = (comp[0].rows, comp[0].cols);
    let pulled: Vec<Plane> = (0..groups)
        .into_par_iter()
        .map(|j| {
            let mut p = Plane::filled(rows, cols, f32::NAN);
            for r in 0..rows {
                for c in 0..cols {
                    let v = vector(j, r, c);
                    p.data[r * cols + c] = comp[j].sample(r as f64 + v[0], c as f64 + v[1]);
                }
            }
            p
        })
        .collect();
    leave_one_out_means(&pulled)
}

/// Per image `j`, the mean of the other images, pixel by pixel, over those
/// with data there (NaN where none has).
fn leave_one_out_means(pulled: &[Plane]) -> Vec<Plane> {
    let (rows, cols) = (pulled[0].rows, pulled[0].cols);
    let mut sum = vec![0.0f64; rows * cols];
    let mut count = vec![0u32; rows * cols];
    // rows in parallel, each pixel's sum over the images in their order
    let width = cols.max(1);
    sum.par_chunks_mut(width)
        .zip(count.par_chunks_mut(width))
        .enumerate()
        .for_each(|(r, (srow, nrow))| {
            for p in pulled {
                let row = &p.data[r * width..(r + 1) * width];
                for ((s, n), &x) in srow.iter_mut().zip(nrow.iter_mut()).zip(row) {
                    if !x.is_nan() {
                        *s += f64::from(x);
                        *n += 1;
                    }
                }
            }
        });
    pulled
        .par_iter()
        .map(|p| {
            let mut out = Plane::filled(rows, cols, f32::NAN);
            for (i, o) in out.data.iter_mut().enumerate() {
                let (s, n) = if p.data[i].is_nan() {
                    (sum[i], count[i])
                } else {
                    (sum[i] - f64::from(p.data[i]), count[i] - 1)
                };
                if n > 0 {
                    *o = (s / f64::from(n)) as f32;
                }
            }
            out
        })
        .collect()
}

/// The rms distance (pixels) by which a smooth trajectory may miss the
/// matched group vectors and still replace them. A group vector locates a
/// group's blurred image, which pixel-integration and a motion that steps
/// by whole pixels from capture to capture move by up to half a pixel from
/// the smooth path; deviations below that are not motion the tracked
/// estimator (nearest-pixel tracks) could use, while the fit averages the
/// vectors' noise and locking out of the per-capture positions.
const TRAJECTORY_TOLERANCE_PX: f64 = 0.5;

/// The trajectory a tile follows: the least-squares polynomial in time of
/// the lowest order (constant velocity, then constant acceleration) whose
/// rms distance to the matched vectors `v` is within
/// [`TRAJECTORY_TOLERANCE_PX`]; else `v` itself.
fn smooth_trajectory(v: &[[f64; 2]], times: &[f64]) -> Vec<[f64; 2]> {
    for degree in 1..=2 {
        if v.len() <= degree + 1 {
            break;
        }
        let fit = polynomial_fit(v, times, degree);
        let ms = v
            .iter()
            .zip(&fit)
            .map(|(a, b)| (a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2))
            .sum::<f64>()
            / v.len() as f64;
        if ms <= TRAJECTORY_TOLERANCE_PX * TRAJECTORY_TOLERANCE_PX {
            return fit;
        }
    }
    v.to_vec()
}

/// Least-squares fit of a polynomial of `degree` (1 or 2) in time to each
/// component of `v`, evaluated at `times`.
fn polynomial_fit(v: &[[f64; 2]], times: &[f64], degree: usize) -> Vec<[f64; 2]> {
    let n = v.len() as f64;
    let tm = times.iter().sum::<f64>() / n;
    // orthogonal basis on the sample times: 1, p1 = t - tm, p2 = p1^2 - c p1 - d
    let p1: Vec<f64> = times.iter().map(|t| t - tm).collect();
    let s11: f64 = p1.iter().map(|x| x * x).sum();
    let p2: Vec<f64> = if degree >= 2 && s11 > 0.0 {
        let q: Vec<f64> = p1.iter().map(|x| x * x).collect();
        let qm = q.iter().sum::<f64>() / n;
        let c = q.iter().zip(&p1).map(|(a, b)| a * b).sum::<f64>() / s11;
        q.iter().zip(&p1).map(|(a, b)| a - qm - c * b).collect()
    } else {
        vec![0.0; v.len()]
    };
    let s22: f64 = p2.iter().map(|x| x * x).sum();
    let mut out = vec![[0.0; 2]; v.len()];
    for k in 0..2 {
        let m = v.iter().map(|x| x[k]).sum::<f64>() / n;
        let coef = |p: &[f64], spp: f64| {
            if spp > 0.0 {
                v.iter().zip(p).map(|(x, b)| x[k] * b).sum::<f64>() / spp
            } else {
                0.0
            }
        };
        let (b1, b2) = (coef(&p1, s11), coef(&p2, s22));
        for (i, o) in out.iter_mut().enumerate() {
            o[k] = m + b1 * p1[i] + b2 * p2[i];
        }
    }
    out
}

/// Half side of the windows over which the per-pixel choice adds its costs
/// (5 x 5 windows).
const PICK_WINDOW_RADIUS: usize = 2;

/// The position error (pixels, rms) that the consistency of a trajectory
/// tolerates on top of the noise: the motion inside one group (a jerky
/// motion blurs some groups and not others) and the error of a tile's
/// vectors. It enters as the variance `TRACK_TOLERANCE_PX^2 |grad C|^2`.
const TRACK_TOLERANCE_PX: f64 = 0.25;

/// The price, in the chi-square units of [`consistency_cost`], of leaving
/// out a group at the end of a trajectory (the point occluded from there
/// on): the cost of a sample two standard deviations off. A correct
/// trajectory pays it rarely (a group's samples average one unit), an
/// occluded one saves the large costs of the groups it no longer sees.
const DROP_PRICE: f64 = 1.5;

/// The largest Cramer-Rao standard deviation (pixels, in the tile's worst
/// direction, one group against the reference) of a tile whose trajectory
/// the local stage may accept.
const MAX_TILE_CRB_PX: f64 = 0.25;

/// How many model standard deviations below the stack's own noise-only
/// level a tile's best pass-0 trajectory loss may lie
/// ([`tracking_may_pay`]).
const NULL_GATE_SIGMA: f64 = 2.0;

/// Bound on the factor by which the spatial correlation that bilinear
/// interpolation leaves in the noise raises the variance of a sum of
/// squared residuals. At a fraction of 1/2 on both axes neighbours
/// correlate by 1/2 along an axis and 1/4 diagonally; each pair of samples
/// adds `2 rho^2` to the covariance of their squares, so a sample's share of
/// the variance grows from 2 by `2 (4 / 4 + 4 / 16) = 2.5`, a factor 2.25.
const INTERPOLATION_VARIANCE_FACTOR: f64 = 2.25;

/// Mean and standard deviation, by the noise models, of the pass-0 loss
/// `sum_j loss(j, rect, v_j)` of tile `rect` along its true trajectory,
/// against leave-one-out references modelled with noise `loo_noise`.
///
/// A residual is then group noise against the mean of the other `J - 1`
/// groups. Its variance is modelled as `a_j + loo_noise` (`a_j`: the
/// group's model times its interpolation factor `vscale`) but is
/// `a_j + sum_{i != j} a_i / (J - 1)^2` (the leave-one-out model leaves out
/// the interpolation's smoothing), so the standard residual has a variance
/// `s^2 <= 1`. Its Huber loss has mean `s^2 mean_k(k / s) >= s^2 mean_k(k)`
/// and variance at most `2 s^4` (those of `s^2 z^2`). The sum's variance
/// is raised by `J / (J - 1)` (a pixel's `J` residuals against
/// leave-one-out means correlate by `-1 / (J - 1)`, and squares of
/// residuals correlated by `rho` covary by `2 rho^2`) and at most by
/// [`INTERPOLATION_VARIANCE_FACTOR`]. Scaled to the full count as
/// [`Ctx::loss`] is; infinite mean where the tile has no data.
fn noise_only_trajectory_loss(
    (comp, vscale, noise): Groups<'_>,
    reference: &Plane,
    loo_noise: NoiseModel,
    rect: Rect,
    huber_mean: f64,
) -> (f64, f64) {
    let groups = comp.len();
    let jf = groups as f64;
    let share = 1.0 / ((jf - 1.0) * (jf - 1.0)).max(1.0);
    let cols = reference.cols;
    // per pixel of a row: the sum over the groups of their variance `a_j`
    let mut total = vec![0.0f64; rect.c1 - rect.c0];
    // Sums of `s^2` and `s^4` over the samples, a row and group at a time
    // in chunks: each sample's `s^2` first (a vector loop; 0 for a sample
    // without data), then the chunk added in `LANES` partial sums (the
    // terms in another order than the samples', a rounding difference).
    const CHUNK: usize = 32;
    const LANES: usize = 4;
    let (mut s2_sums, mut s4_sums) = ([0.0f64; LANES], [0.0f64; LANES]);
    let mut samples = 0usize;
    let mut s2 = [0.0f64; CHUNK];
    for r in rect.r0..rect.r1 {
        let span = r * cols + rect.c0..r * cols + rect.c1;
        let ts = &reference.data[span.clone()];
        total.fill(0.0);
        for (vs, m) in vscale.iter().zip(noise) {
            for ((sum, &v), &t) in total.iter_mut().zip(&vs.data[span.clone()]).zip(ts) {
                *sum += f64::from(v) * m.variance(t, 0);
            }
        }
        for ((xs, vs), m) in comp.iter().zip(vscale).zip(noise) {
            let (xs, vs) = (&xs.data[span.clone()], &vs.data[span.clone()]);
            for (((xs, vs), ts), total) in xs
                .chunks(CHUNK)
                .zip(vs.chunks(CHUNK))
                .zip(ts.chunks(CHUNK))
                .zip(total.chunks(CHUNK))
            {
                let mut known = 0usize;
                for ((s2, ((&x, &v), &t)), &total) in
                    s2.iter_mut().zip(xs.iter().zip(vs).zip(ts)).zip(total)
                {
                    let a = f64::from(v) * m.variance(t, 0);
                    let lv = loo_noise.variance(t, 0);
                    let ok = !(x.is_nan() || t.is_nan());
                    let q = (a + (total - a) * share) / (a + lv);
                    *s2 = if ok { q } else { 0.0 };
                    known += usize::from(ok);
                }
                for (i, &q) in s2.iter().enumerate().take(xs.len()) {
                    s2_sums[i % LANES] += q;
                    s4_sums[i % LANES] += q * q;
                }
                samples += known;
            }
        }
    }
    let mean = huber_mean * s2_sums.iter().sum::<f64>();
    let var = 2.0 * s4_sums.iter().sum::<f64>();
    if samples == 0 {
        return (f64::INFINITY, 0.0);
    }
    let scale = (rect.len() * groups) as f64 / samples as f64;
    let sd = (var * jf / (jf - 1.0).max(1.0) * INTERPOLATION_VARIANCE_FACTOR).sqrt();
    (scale * mean, scale * sd)
}

/// Per tile, whether tracking it in pass 0 may pay: whether its loss under
/// "no residual motion", `null_losses` (summed over its groups), exceeds by
/// the test's `threshold` a floor under the loss of any trajectory it could
/// be given; a tile that does not could not be accepted, and is not
/// tracked.
///
/// The floor: the noise-only mean of the tile's loss along its true
/// trajectory ([`noise_only_trajectory_loss`]), less [`NULL_GATE_SIGMA`]
/// standard deviations and the `dof` that fitted vectors absorb, scaled by
/// the stack's own noise level: the smallest ratio over the tiles of the
/// measured loss of the zero trajectory (leave-one-out references,
/// `zero_losses`) to that mean, at most 1. The noise models are upper
/// bounds in places (the read noise that differing warps leave in a
/// compensated group, the interpolation's smoothing of the references), and
/// the measured loss of the zero trajectory is that of the true one on
/// every static tile: the smallest ratio is a low quantile of the
/// noise-only level (a moving tile only raises its ratio). Where the
/// global model explains the data, the null loss sits far under the floor
/// (the compensated mean it is compared with holds the group itself); where
/// a local motion adds misfit, far above it.
fn tracking_may_pay(
    null_losses: &[f64],
    zero_losses: &[f64],
    noise_only: &[(f64, f64)],
    dof: f64,
    threshold: f64,
) -> Vec<bool> {
    let level = zero_losses
        .iter()
        .zip(noise_only)
        .filter(|(z, (m, _))| z.is_finite() && m.is_finite() && *m > 0.0)
        .map(|(z, (m, _))| z / m)
        .fold(1.0, f64::min);
    null_losses
        .iter()
        .zip(noise_only)
        .map(|(&null, &(mean, sd))| {
            let floor = level * (mean - NULL_GATE_SIGMA * sd) - dof;
            null.is_finite() && null - floor > threshold
        })
        .collect()
}

/// How the image is cut into tiles.
#[derive(Debug, Clone, Copy)]
struct TileGrid {
    tile: usize,
    trows: usize,
    tcols: usize,
}

/// The robust consistency cost at capture-1 pixel `(r, c)` of a trajectory
/// `v(j)`: the group samples `C_j((r, c) + v(j))` (bilinear; the variance
/// factor of the interpolation is in their variance), each compared with the
/// mean of the others, `sum_j huber((s_j - m_{-j}) / sd)` scaled to all `J`
/// groups. A scene point followed along its own trajectory gives `J`
/// samples of one photocurrent, and a chi-square of `J` terms of mean about
/// `J - 1`; a trajectory that crosses other surfaces does not. NaN where
/// under half the groups have data. `scratch` holds the samples.
fn consistency_cost(
    (comp, vscale, noise): Groups<'_>,
    v: &[[f64; 2]],
    r: usize,
    c: usize,
    huber_k: f64,
    scratch: &mut Vec<TrackSample>,
) -> f32 {
    scratch.clear();
    let (mut sum, mut grad2, mut ngrad) = (0.0, 0.0, 0usize);
    for (j, vj) in v.iter().enumerate() {
        let (sr, sc) = (r as f64 + vj[0], c as f64 + vj[1]);
        let x = comp[j].sample(sr, sc);
        if x.is_nan() {
            continue;
        }
        let p = &comp[j];
        let (nr, nc) = (
            (sr.round() as usize).min(p.rows - 1),
            (sc.round() as usize).min(p.cols - 1),
        );
        scratch.push(TrackSample {
            value: f64::from(x),
            var: 0.0,
            // the global warp's variance factor at the nearest pixel
            pixel_factor: f64::from(vscale[j].at(nr, nc)),
            group: j,
        });
        sum += f64::from(x);
        // squared central-difference gradient at the nearest pixel (noisy:
        // its noise share is taken off below)
        let (nr, nc) = (
            nr.clamp(1, p.rows.saturating_sub(2)),
            nc.clamp(1, p.cols.saturating_sub(2)),
        );
        let gr = 0.5 * f64::from(p.at(nr + 1, nc) - p.at(nr - 1, nc));
        let gc = 0.5 * f64::from(p.at(nr, nc + 1) - p.at(nr, nc - 1));
        let g2 = gr * gr + gc * gc;
        if g2.is_finite() {
            grad2 += g2;
            ngrad += 1;
        }
    }
    let n = scratch.len();
    if n < 2 || 2 * n < v.len() {
        return f32::NAN;
    }
    let level = (sum / n as f64) as f32;
    // per sample: the pixel noise, times the factor of this interpolation;
    // a central difference carries half a pixel's noise variance per axis
    let mut pixel_var_sum = 0.0;
    for t in scratch.iter_mut() {
        let pixel_var = t.pixel_factor * noise[t.group].variance(level, 0);
        let [dr, dc] = v[t.group];
        t.var = pixel_var * bilinear_variance_factor(dr, dc);
        pixel_var_sum += pixel_var;
    }
    let model_var = if ngrad > 0 {
        let signal_grad2 = grad2 / ngrad as f64 - pixel_var_sum / n as f64;
        TRACK_TOLERANCE_PX * TRACK_TOLERANCE_PX * signal_grad2.max(0.0)
    } else {
        0.0
    };
    let mut var_sum = 0.0;
    for t in scratch.iter_mut() {
        t.var += model_var;
        var_sum += t.var;
    }
    // the trajectory as seen up to its `len`-th sample (a point occluded
    // later is seen only so far), each dropped group at `DROP_PRICE`
    let mut best = f64::INFINITY;
    let (mut prefix_sum, mut prefix_var) = (sum, var_sum);
    for len in (2..=n).rev() {
        let m = (len - 1) as f64;
        let mut cost = (n - len) as f64 * DROP_PRICE;
        for t in &scratch[..len] {
            let others = (prefix_sum - t.value) / m;
            let others_var = (prefix_var - t.var) / (m * m);
            cost += huber_loss((t.value - others) / (t.var + others_var).sqrt(), huber_k);
        }
        best = best.min(cost);
        prefix_sum -= scratch[len - 1].value;
        prefix_var -= scratch[len - 1].var;
        // a shorter prefix pays at least its dropped groups
        if (n - len + 1) as f64 * DROP_PRICE >= best {
            break;
        }
    }
    (best * v.len() as f64 / n as f64) as f32
}

/// One group's sample along a trajectory, in [`consistency_cost`].
#[derive(Debug, Clone, Copy)]
struct TrackSample {
    /// the interpolated group mean (electrons per capture)
    value: f64,
    /// its noise variance, the trajectory tolerance included
    var: f64,
    /// the global warp's variance factor at the nearest pixel
    pixel_factor: f64,
    /// the group
    group: usize,
}

/// The aggregated cost of trajectory `v` at the pixels of `core`: per pixel,
/// the least over the `5 x 5` windows that contain it of the window's summed
/// [`consistency_cost`] (the mean over its pixels with data, times the
/// window's size; NaN under half of it with data). Taking the best window
/// that contains a pixel ("shiftable windows") keeps a motion boundary
/// where it is: a window centred on a pixel near the boundary would mix
/// both surfaces and let the larger one win. Row-major over `core`.
fn aggregated_cost(
    groups: Groups<'_>,
    v: &[[f64; 2]],
    core: Rect,
    huber_k: f64,
) -> Vec<(f32, f32)> {
    let (rows, cols) = (groups.0[0].rows, groups.0[0].cols);
    let w = PICK_WINDOW_RADIUS;
    let grow = |rect: Rect, by: usize| Rect {
        r0: rect.r0.saturating_sub(by),
        r1: (rect.r1 + by).min(rows),
        c0: rect.c0.saturating_sub(by),
        c1: (rect.c1 + by).min(cols),
    };
    // per-pixel costs on the core grown by two window radii, window scores
    // on the core grown by one
    let outer = grow(core, 2 * w);
    let mid = grow(core, w);
    let ow = outer.c1 - outer.c0;
    let pixel_cost: Vec<f32> = (outer.r0..outer.r1)
        .into_par_iter()
        .flat_map_iter(|r| {
            let mut scratch = Vec::with_capacity(v.len());
            (outer.c0..outer.c1)
                .map(move |c| consistency_cost(groups, v, r, c, huber_k, &mut scratch))
                .collect::<Vec<f32>>()
        })
        .collect();
    let full = ((2 * w + 1) * (2 * w + 1)) as f32;
    let window_of = |r: usize, c: usize, rect: Rect| Rect {
        r0: r.saturating_sub(w).max(rect.r0),
        r1: (r + w + 1).min(rect.r1),
        c0: c.saturating_sub(w).max(rect.c0),
        c1: (c + w + 1).min(rect.c1),
    };
    let mw = mid.c1 - mid.c0;
    let window_score: Vec<f32> = (mid.r0..mid.r1)
        .into_par_iter()
        .flat_map_iter(|r| {
            let pixel_cost = &pixel_cost;
            (mid.c0..mid.c1).map(move |c| {
                let win = window_of(r, c, outer);
                let (mut sum, mut n) = (0.0f32, 0usize);
                for rr in win.r0..win.r1 {
                    for cc in win.c0..win.c1 {
                        let x = pixel_cost[(rr - outer.r0) * ow + cc - outer.c0];
                        if !x.is_nan() {
                            sum += x;
                            n += 1;
                        }
                    }
                }
                if 2 * n < win.len() || n == 0 {
                    f32::NAN
                } else {
                    sum / n as f32 * full
                }
            })
        })
        .collect();
    let mut out = Vec::with_capacity(core.len());
    for r in core.r0..core.r1 {
        for c in core.c0..core.c1 {
            let win = window_of(r, c, mid);
            let mut best = f32::NAN;
            for rr in win.r0..win.r1 {
                for cc in win.c0..win.c1 {
                    let x = window_score[(rr - mid.r0) * mw + cc - mid.c0];
                    if x.is_finite() && (best.is_nan() || x < best) {
                        best = x;
                    }
                }
            }
            out.push((best, pixel_cost[(r - outer.r0) * ow + c - outer.c0]));
        }
    }
    out
}

/// Per pixel, the accepted tile (among the pixel's own and its eight
/// neighbours) whose trajectory the pixel follows, or `None` for the global
/// model: the candidate of least [`aggregated_cost`], kept only when it
/// beats the global model's (the zero residual trajectory) by `margin`.
/// Each candidate is judged by the consistency of the samples along its
/// own trajectory, not against a template built along the current field
/// (which would favour whichever field built it).
fn pick_trajectories(
    groups: Groups<'_>,
    traj: &[Vec<[f64; 2]>],
    accepted: &[bool],
    grid: TileGrid,
    huber_k: f64,
    margin: f64,
) -> Vec<Option<usize>> {
    let (rows, cols) = (groups.0[0].rows, groups.0[0].cols);
    let TileGrid { tile, trows, tcols } = grid;
    if !accepted.contains(&true) {
        return vec![None; rows * cols];
    }
    let whole = Rect {
        r0: 0,
        r1: rows,
        c0: 0,
        c1: cols,
    };
    let zero = vec![[0.0, 0.0]; traj.first().map_or(0, Vec::len)];
    // a pixel's own evidence vetoes a trajectory that its window chose when
    // the samples along it are implausible at the pixel itself: a
    // chi-square of `J - 1` degrees of freedom three standard deviations
    // high (a background point beside a moving object, whose window reaches
    // into the object)
    let own_dof = margin / 2.0;
    let own_bound = own_dof + 3.0 * (2.0 * own_dof).sqrt();
    let base = aggregated_cost(groups, &zero, whole, huber_k);
    // each accepted tile's cost over the 3 x 3 tiles around it (the pixels
    // that may choose it)
    let near = |t: usize| {
        let (tr, tc) = (t / tcols, t % tcols);
        Rect {
            r0: tr.saturating_sub(1) * tile,
            r1: ((tr + 2).min(trows) * tile).min(rows),
            c0: tc.saturating_sub(1) * tile,
            c1: ((tc + 2).min(tcols) * tile).min(cols),
        }
    };
    let cand_cost: Vec<Option<Vec<(f32, f32)>>> = (0..trows * tcols)
        .into_par_iter()
        .map(|t| accepted[t].then(|| aggregated_cost(groups, &traj[t], near(t), huber_k)))
        .collect();
    (0..rows * cols)
        .into_par_iter()
        .map(|i| {
            let (r, c) = (i / cols, i % cols);
            let (tr, tc) = (r / tile, c / tile);
            let mut best: Option<(f32, f32, usize)> = None;
            for ntr in tr.saturating_sub(1)..(tr + 2).min(trows) {
                for ntc in tc.saturating_sub(1)..(tc + 2).min(tcols) {
                    let t = ntr * tcols + ntc;
                    let Some(costs) = &cand_cost[t] else {
                        continue;
                    };
                    let n = near(t);
                    let (cst, own) = costs[(r - n.r0) * (n.c1 - n.c0) + c - n.c0];
                    if cst.is_finite() && best.is_none_or(|b| cst < b.0) {
                        best = Some((cst, own, t));
                    }
                }
            }
            let (b, _) = base[i];
            let (cst, own, t) = best?;
            let window_prefers = !b.is_finite() || f64::from(cst) < f64::from(b) - margin;
            let own_vetoes = f64::from(own) > own_bound;
            (window_prefers && !own_vetoes).then_some(t)
        })
        .collect()
}

#[derive(Debug, Clone, Copy)]
struct Rect {
    r0: usize,
    r1: usize,
    c0: usize,
    c1: usize,
}

impl Rect {
    fn len(&self) -> usize {
        (self.r1 - self.r0) * (self.c1 - self.c0)
    }
}

/// Per group, the leave-one-out reference and its `(d/drow, d/dcol)`.
type LeaveOneOut = (Vec<Plane>, Vec<(Plane, Plane)>);

/// Runs the local stage. `comp[j]` are the globally compensated group means
/// (electrons per capture), `vscale[j]` the variance factor of that
/// compensation, `noise[j]` their variance models, `reference` their
/// compensated mean (the pass-0 reference) and `ref_noise` its variance model.
/// `None` where no pixel follows a local vector (the global model holds
/// everywhere; no all-zero field is built for that).
#[allow(clippy::needless_range_loop)] // per-group arrays indexed in step
pub(crate) fn estimate(
    comp: &[Plane],
    vscale: &[Plane],
    noise: &[NoiseModel],
    reference: Plane,
    ref_noise: NoiseModel,
    s: &LocalSettings,
) -> Option<LocalField> {
    let groups = comp.len();
    let (rows, cols) = (comp[0].rows, comp[0].cols);
    let zero_field = || LocalField {
        drow: vec![Plane::filled(rows, cols, 0.0); groups],
        dcol: vec![Plane::filled(rows, cols, 0.0); groups],
        mask: vec![false; rows * cols],
        picks: vec![None; rows * cols],
    };
    if groups < 2 {
        return None;
    }
    let tile = s.tile.max(2);
    let (trows, tcols) = (rows.div_ceil(tile), cols.div_ceil(tile));
    let rect_of = |t: usize| {
        let (tr, tc) = (t / tcols, t % tcols);
        Rect {
            r0: tr * tile,
            r1: ((tr + 1) * tile).min(rows),
            c0: tc * tile,
            c1: ((tc + 1) * tile).min(cols),
        }
    };
    let dof = 2.0 * (groups as f64 - 1.0);
    let threshold = dof + s.significance_sigma * (2.0 * dof).sqrt();

    let rects: Vec<Rect> = (0..trows * tcols).map(rect_of).collect();
    // the pass-0 reference's gradients (it does not change from pass to pass)
    let (ref_gr, ref_gc) = reference.gradient();
    // the mean of the group models (one group's noise, on average)
    let group_noise = NoiseModel::sum_of(noise).divided_by(groups as f64);
    // Tiles whose content cannot fix a vector (flat, or one straight
    // edge) are never accepted: a search over such a tile finds whichever
    // shift the noise favours, and the likelihood-ratio test, whose
    // chi-square assumes a determined vector, passes it.
    let determined: Vec<bool> = rects
        .par_iter()
        .map(|r| {
            super::translation_crb(
                &reference,
                &ref_gr,
                &ref_gc,
                (r.r0, r.r1, r.c0, r.c1),
                |t| group_noise.variance(t, 0) + ref_noise.variance(t, 0),
                |t| ref_noise.variance(t, 0),
            ) <= MAX_TILE_CRB_PX
        })
        .collect();
    // the mean of `J - 1` groups
    let loo_noise = group_noise.divided_by((groups as f64 - 1.0).max(1.0));
    // Pass 0's losses under "no residual motion", per tile and group, and
    // the tiles that could pass the test at all: only those are tracked
    // (where none could, the field is zero, as it would be after tracking).
    let null_ctx = Ctx::new(
        (comp, vscale, noise),
        (&reference, &ref_gr, &ref_gc),
        ref_noise,
        s.huber_k,
    );
    let null_losses: Vec<Vec<f64>> = rects
        .par_iter()
        .map(|&rect| {
            (0..groups)
                .map(|j| null_ctx.loss(j, rect, [0.0, 0.0]))
                .collect()
        })
        .collect();
    let active = {
        let zero_refs = leave_one_out_means(comp);
        let zero_ctx = Ctx {
            ref_noise: loo_noise,
            reference_of: Some(&zero_refs),
            grads_of: None,
            ..null_ctx
        };
        let huber_mean = huber_loss_moments(s.huber_k).0;
        let (zero_losses, noise_only): (Vec<f64>, Vec<(f64, f64)>) = rects
            .par_iter()
            .map(|&rect| {
                let zero: f64 = (0..groups)
                    .map(|j| zero_ctx.loss(j, rect, [0.0, 0.0]))
                    .sum();
                let expected = noise_only_trajectory_loss(
                    (comp, vscale, noise),
                    &reference,
                    loo_noise,
                    rect,
                    huber_mean,
                );
                (zero, expected)
            })
            .unzip();
        let nulls: Vec<f64> = null_losses.iter().map(|l| l.iter().sum()).collect();
        tracking_may_pay(&nulls, &zero_losses, &noise_only, dof, threshold)
    };
    if !active.contains(&true) {
        return None;
    }
    // After pass 0: per group, the leave-one-out mean of the other groups
    // pulled back along the field, and its gradients.
    let mut loo: Option<LeaveOneOut> = None;
    let mut traj: Vec<Vec<[f64; 2]>> = vec![vec![[0.0, 0.0]; groups]; trows * tcols];
    let mut field: Option<LocalField> = None;
    for pass in 0..s.passes.max(1) {
        let ctx = Ctx {
            ref_noise: if loo.is_some() { loo_noise } else { ref_noise },
            reference_of: loo.as_ref().map(|l| l.0.as_slice()),
            grads_of: loo.as_ref().map(|l| l.1.as_slice()),
            ..Ctx::new(
                (comp, vscale, noise),
                (&reference, &ref_gr, &ref_gc),
                ref_noise,
                s.huber_k,
            )
        };
        // Pass 0: every tile tracked from group to group (`track_tiles`);
        // a trajectory is then judged against the groups' mean compensated
        // along it (`tracked_ctx`), "no residual motion" against the
        // globally compensated reference (`ctx`): each model with its own
        // template, as in the likelihood-ratio test of the later passes.
        let tracked = (pass == 0).then(|| {
            let t = track_tiles((comp, vscale, noise), &rects, &active, tile, tcols, s);
            // each tile's vectors to whole pixels, once per tile
            let whole: Vec<Vec<[f64; 2]>> = t
                .iter()
                .map(|tv| tv.iter().map(|v| [v[0].round(), v[1].round()]).collect())
                .collect();
            let loo =
                leave_one_out_references(comp, |j, r, c| whole[(r / tile) * tcols + c / tile][j]);
            (t, loo)
        });
        let tracked_ctx = tracked.as_ref().map(|(_, loo)| Ctx {
            ref_noise: loo_noise,
            reference_of: Some(loo),
            // only `loss` is used with this context
            grads_of: None,
            ..ctx
        });
        let cand_ctx = tracked_ctx.as_ref().unwrap_or(&ctx);
        // (trajectory, accepted) per tile
        let fitted: Vec<(Vec<[f64; 2]>, bool)> = (0..trows * tcols)
            .into_par_iter()
            .map(|t| {
                if pass == 0 && !active[t] {
                    return (vec![[0.0f64, 0.0]; groups], false);
                }
                let rect = rect_of(t);
                let lambda = s.penalty_scale * (2.0 * rect.len() as f64).sqrt();
                let mut v = vec![[0.0f64, 0.0]; groups];
                if let Some((t_traj, _)) = &tracked {
                    v.clone_from(&t_traj[t]);
                } else {
                    for (j, vj) in v.iter_mut().enumerate() {
                        *vj = ctx.match_group(j, rect, traj[t][j], 1, lambda);
                    }
                }
                // the lowest-order polynomial in time within the tolerance
                // of the matched vectors
                v = smooth_trajectory(&v, &s.times);
                // likelihood-ratio test against "no residual motion"
                let mut gain = 0.0;
                for (j, &vj) in v.iter().enumerate() {
                    let null = if pass == 0 {
                        null_losses[t][j]
                    } else {
                        ctx.loss(j, rect, [0.0, 0.0])
                    };
                    gain += null - cand_ctx.loss(j, rect, vj);
                }
                let accepted = determined[t] && gain.is_finite() && gain > threshold;
                (v, accepted)
            })
            .collect();
        let accepted: Vec<bool> = fitted.iter().map(|f| f.1).collect();
        traj = fitted
            .into_iter()
            .map(|(v, a)| if a { v } else { vec![[0.0, 0.0]; groups] })
            .collect();

        // Per-pixel choice among the global model and neighbouring tiles.
        let mut next = zero_field();
        let picks = pick_trajectories(
            (comp, vscale, noise),
            &traj,
            &accepted,
            TileGrid { tile, trows, tcols },
            s.huber_k,
            dof,
        );
        for (i, p) in picks.iter().enumerate() {
            next.picks[i] = *p;
            if let Some(t) = *p {
                next.mask[i] = true;
                for j in 0..groups {
                    next.drow[j].data[i] = traj[t][j][0] as f32;
                    next.dcol[j].data[i] = traj[t][j][1] as f32;
                }
            }
        }
        let field = field.insert(next);
        // Nothing accepted: the field is zero and stays zero (the next
        // reference is this one), so the iteration has reached its fixed point.
        if !accepted.contains(&true) {
            break;
        }

        // New references: per group, the mean of the other groups
        // compensated along the field. Leaving the group out keeps the
        // iteration from confirming its own vectors (a template built along
        // a wrong trajectory contains the group it is then compared with).
        let refs = leave_one_out_references(comp, |j, r, c| {
            let i = r * cols + c;
            [
                f64::from(field.drow[j].data[i]),
                f64::from(field.dcol[j].data[i]),
            ]
        });
        let grads = refs.par_iter().map(Plane::gradient).collect();
        loo = Some((refs, grads));
    }
    field.filter(|f| f.mask.contains(&true))
}

#[cfg(test)]
mod tests {
    use rand::SeedableRng;
    use rand::rngs::StdRng;
    use rand_distr::{Distribution, Normal};

    use super::*;

    /// Group times of 16 captures in groups of 2, each after the first one
    /// read shorter (as `local_groups` cuts them).
    fn gapped_times() -> Vec<f64> {
        let mut t = vec![1.5];
        t.extend((2..=8).map(|j| 2.0 * j as f64));
        t
    }

    #[test]
    fn smooth_trajectory_keeps_a_line_and_smooths_whole_pixel_steps() {
        let times = gapped_times();
        // a line comes back as it is
        let line: Vec<[f64; 2]> = times.iter().map(|t| [0.4 * t - 0.6, -0.7 * t]).collect();
        for (a, b) in smooth_trajectory(&line, &times).iter().zip(&line) {
            assert!((a[0] - b[0]).abs() < 1e-9 && (a[1] - b[1]).abs() < 1e-9);
        }
        // a motion of 0.625 px per capture that steps by whole pixels: the
        // fit recovers the rate (the group vectors alone are up to half a
        // pixel off it)
        let steps: Vec<[f64; 2]> = times.iter().map(|t| [0.0, (0.625 * t).round()]).collect();
        let smooth = smooth_trajectory(&steps, &times);
        let slope = (smooth[7][1] - smooth[0][1]) / (times[7] - times[0]);
        assert!((slope - 0.625).abs() < 0.03, "slope {slope}");
        // a jump of 4 px halfway is no polynomial of low order: kept
        let jump: Vec<[f64; 2]> = (0..8)
            .map(|j| [0.0, if j < 4 { 0.0 } else { 4.0 }])
            .collect();
        assert_eq!(smooth_trajectory(&jump, &times), jump);
    }

    /// `J` flat group images of `rows x cols` with independent Gaussian
    /// noise of variance `var`, and their noise model.
    fn noisy_flat_groups(
        groups: usize,
        rows: usize,
        cols: usize,
        var: f64,
        seed: u64,
    ) -> (Vec<Plane>, Vec<Plane>, Vec<NoiseModel>) {
        let mut rng = StdRng::seed_from_u64(seed);
        let normal = Normal::new(0.0, var.sqrt()).unwrap();
        let comp = (0..groups)
            .map(|_| {
                let mut p = Plane::filled(rows, cols, 0.0);
                for x in &mut p.data {
                    *x = (1000.0 + normal.sample(&mut rng)) as f32;
                }
                p
            })
            .collect();
        let vscale = vec![Plane::filled(rows, cols, 1.0); groups];
        let noise = vec![
            NoiseModel {
                alpha: 0.0,
                beta: var
            };
            groups
        ];
        (comp, vscale, noise)
    }

    /// Mean consistency cost over the interior pixels.
    fn mean_cost(g: Groups<'_>, v: &[[f64; 2]], rows: usize, cols: usize) -> f64 {
        let mut scratch = Vec::new();
        let (mut sum, mut n) = (0.0, 0usize);
        for r in 8..rows - 8 {
            for c in 8..cols - 8 {
                let x = consistency_cost(g, v, r, c, 2.5, &mut scratch);
                if !x.is_nan() {
                    sum += f64::from(x);
                    n += 1;
                }
            }
        }
        sum / n as f64
    }

    #[test]
    fn consistency_cost_does_not_favour_fractional_trajectories() {
        // On pure noise every trajectory is as consistent as any other: the
        // interpolation's lower noise must be in the samples' variance. Per
        // pixel the cost has a standard deviation of about
        // sqrt(2 (J - 1)) = 3.7; over 48 x 48 pixels, with neighbouring
        // costs of a fractional trajectory sharing source pixels (at most 4
        // per sample, so at least 2304 / 4 independent), the standard error
        // of a mean is below 3.7 / 24 = 0.16 and of the difference below
        // 0.22: 5 of those is 1.1. Leaving the factor out would lower the
        // fractional mean by about half (variance factors 0.5 to 0.3).
        let (rows, cols, groups) = (64, 64, 8);
        let (comp, vscale, noise) = noisy_flat_groups(groups, rows, cols, 900.0, 3);
        let g = (comp.as_slice(), vscale.as_slice(), noise.as_slice());
        let zero = vec![[0.0, 0.0]; groups];
        let fractional: Vec<[f64; 2]> = (0..groups)
            .map(|j| [0.37 * j as f64, -0.21 * j as f64])
            .collect();
        let (a, b) = (
            mean_cost(g, &zero, rows, cols),
            mean_cost(g, &fractional, rows, cols),
        );
        eprintln!("mean consistency cost: null {a:.3}, fractional {b:.3}");
        assert!((a - b).abs() < 1.1, "null {a}, fractional {b}");
        // and both near what 7 chi-square degrees of freedom give, less the
        // truncation's savings
        assert!(a > 4.0 && a < 7.5, "null {a}");
    }

    /// The pixel-by-pixel mean of equal-sized planes.
    fn mean_plane(planes: &[Plane]) -> Plane {
        let mut out = Plane::filled(planes[0].rows, planes[0].cols, 0.0);
        for p in planes {
            for (o, &x) in out.data.iter_mut().zip(&p.data) {
                *o += x / planes.len() as f32;
            }
        }
        out
    }

    /// The tiles of side `tile` that lie inside a `rows x cols` image.
    fn tiles_of(rows: usize, cols: usize, tile: usize) -> Vec<Rect> {
        let mut out = Vec::new();
        for r0 in (0..rows - tile + 1).step_by(tile) {
            for c0 in (0..cols - tile + 1).step_by(tile) {
                out.push(Rect {
                    r0,
                    r1: r0 + tile,
                    c0,
                    c1: c0 + tile,
                });
            }
        }
        out
    }

    #[test]
    fn noise_only_trajectory_loss_bounds_the_measured_one() {
        // Noise-only groups, as they are (vscale 1) and interpolated half a
        // pixel on both axes (vscale 1/4, the strongest smoothing and spatial
        // correlation): the zero trajectory is the true one, and its measured
        // loss against the leave-one-out means must not lie below the model's
        // mean, nor spread more than the model's standard deviation. Over
        // the T = 64 tiles the mean's standard error is the measured spread
        // over sqrt(T), and a spread estimated from T tiles is off by about
        // 1 / sqrt(2 (T - 1)) = 9% of itself: 5 of each.
        let (rows, cols, groups, tile, var) = (96, 96, 4, 12, 900.0);
        let (raw, _, noise) = noisy_flat_groups(groups, rows + 1, cols + 1, var, 11);
        let loo_noise = noise[0].divided_by(groups as f64 - 1.0);
        let huber_mean = huber_loss_moments(2.5).0;
        for (shift, factor) in [(0.0, 1.0f32), (0.5, 0.25)] {
            let comp: Vec<Plane> = raw
                .iter()
                .map(|p| {
                    let mut out = Plane::filled(rows, cols, 0.0);
                    for r in 0..rows {
                        for c in 0..cols {
                            out.data[r * cols + c] = p.sample(r as f64 + shift, c as f64 + shift);
                        }
                    }
                    out
                })
                .collect();
            let vscale = vec![Plane::filled(rows, cols, factor); groups];
            let g = (comp.as_slice(), vscale.as_slice(), noise.as_slice());
            let refs = leave_one_out_means(&comp);
            let reference = mean_plane(&comp);
            let (gr, gc) = reference.gradient();
            let ctx = Ctx {
                reference_of: Some(&refs),
                ..Ctx::new(g, (&reference, &gr, &gc), loo_noise, 2.5)
            };
            let rects = tiles_of(rows, cols, tile);
            let measured: Vec<f64> = rects
                .iter()
                .map(|&rect| (0..groups).map(|j| ctx.loss(j, rect, [0.0, 0.0])).sum())
                .collect();
            let model: Vec<(f64, f64)> = rects
                .iter()
                .map(|&rect| noise_only_trajectory_loss(g, &reference, loo_noise, rect, huber_mean))
                .collect();
            let t = rects.len() as f64;
            let m_mean = measured.iter().sum::<f64>() / t;
            let m_sd =
                (measured.iter().map(|x| (x - m_mean).powi(2)).sum::<f64>() / (t - 1.0)).sqrt();
            let model_mean = model.iter().map(|m| m.0).sum::<f64>() / t;
            let model_sd = model[0].1;
            eprintln!(
                "shift {shift}: measured {m_mean:.1} +- {m_sd:.1}, model {model_mean:.1} +- {model_sd:.1}"
            );
            assert!(
                m_mean > model_mean - 5.0 * m_sd / t.sqrt(),
                "mean below the model's"
            );
            assert!(
                m_sd < model_sd * (1.0 + 5.0 / (2.0 * (t - 1.0)).sqrt()),
                "spread above the model's"
            );
        }
    }

    #[test]
    fn tracking_may_pay_where_a_tile_moves_and_not_where_it_stands() {
        // Four textured groups, one 16 x 16 tile of which moves by a pixel
        // per group; compared with the mean of all groups (as the pass-0
        // test does), the moving tile's null loss is far above its floor
        // and every static tile's below it.
        let (rows, cols, groups, tile, var) = (64, 64, 4, 16, 400.0);
        let mut rng = StdRng::seed_from_u64(5);
        let texture = Normal::new(0.0, 300.0).unwrap();
        let scene: Vec<f64> = (0..(rows + 8) * (cols + 8))
            .map(|_| 1000.0 + texture.sample(&mut rng))
            .collect();
        let (mut comp, vscale, noise) = noisy_flat_groups(groups, rows, cols, var, 6);
        let moving = Rect {
            r0: 16,
            r1: 32,
            c0: 32,
            c1: 48,
        };
        for (j, p) in comp.iter_mut().enumerate() {
            for r in 0..rows {
                for c in 0..cols {
                    let inside =
                        (moving.r0..moving.r1).contains(&r) && (moving.c0..moving.c1).contains(&c);
                    let sc = if inside { c + j } else { c };
                    p.data[r * cols + c] += (scene[r * (cols + 8) + sc] - 1000.0) as f32;
                }
            }
        }
        let g = (comp.as_slice(), vscale.as_slice(), noise.as_slice());
        let reference = mean_plane(&comp);
        let (gr, gc) = reference.gradient();
        let ref_noise = noise[0].divided_by(groups as f64);
        let loo_noise = noise[0].divided_by(groups as f64 - 1.0);
        let null_ctx = Ctx::new(g, (&reference, &gr, &gc), ref_noise, 2.5);
        let refs = leave_one_out_means(&comp);
        let zero_ctx = Ctx {
            ref_noise: loo_noise,
            reference_of: Some(&refs),
            ..null_ctx
        };
        let rects = tiles_of(rows, cols, tile);
        let sum_over = |ctx: &Ctx<'_>, rect: Rect| -> f64 {
            (0..groups).map(|j| ctx.loss(j, rect, [0.0, 0.0])).sum()
        };
        let nulls: Vec<f64> = rects.iter().map(|&r| sum_over(&null_ctx, r)).collect();
        let zeros: Vec<f64> = rects.iter().map(|&r| sum_over(&zero_ctx, r)).collect();
        let huber_mean = huber_loss_moments(2.5).0;
        let model: Vec<(f64, f64)> = rects
            .iter()
            .map(|&r| noise_only_trajectory_loss(g, &reference, loo_noise, r, huber_mean))
            .collect();
        let dof = 2.0 * (groups as f64 - 1.0);
        let threshold = dof + 5.0 * (2.0 * dof).sqrt();
        let active = tracking_may_pay(&nulls, &zeros, &model, dof, threshold);
        for (t, rect) in rects.iter().enumerate() {
            let is_moving = rect.r0 == moving.r0 && rect.c0 == moving.c0;
            assert_eq!(
                active[t], is_moving,
                "tile {t} at ({}, {})",
                rect.r0, rect.c0
            );
        }
    }

    #[test]
    fn local_groups_share_no_read() {
        for g in 2..=8 {
            let groups = super::super::local_groups_for_tests(16, g, true);
            for w in groups.windows(2) {
                assert!(
                    w[1].0 > w[0].1,
                    "g {g}: groups {:?} and {:?} share a read",
                    w[0],
                    w[1]
                );
            }
            // destructive reads share nothing: the groups stay whole
            let whole = super::super::local_groups_for_tests(16, g, false);
            for w in whole.windows(2) {
                assert_eq!(w[1].0, w[0].1);
            }
        }
    }

    #[test]
    fn pick_keeps_a_motion_boundary_where_it_is() {
        // A textured object fills columns >= 32 at group 0 and moves right
        // by 1 px per group over a textured static background, uncovering
        // it. Every tile that starts at column >= 32 is accepted with the
        // object's trajectory. The choice must follow the object's edge at
        // capture-1 coordinates to within a pixel on both sides.
        let (rows, cols, groups, edge) = (48, 64, 6, 32usize);
        let texture = |seed: u64| {
            let mut rng = StdRng::seed_from_u64(seed);
            let normal = Normal::new(0.0, 1.0).unwrap();
            (0..rows * (cols + groups))
                .map(|_| 1000.0 + 300.0 * normal.sample(&mut rng))
                .collect::<Vec<f64>>()
        };
        let (background, object) = (texture(1), texture(2));
        let w = cols + groups;
        let (mut comp, vscale, noise) = noisy_flat_groups(groups, rows, cols, 400.0, 4);
        for (j, p) in comp.iter_mut().enumerate() {
            for r in 0..rows {
                for c in 0..cols {
                    let truth = if c >= edge + j {
                        object[r * w + c - j]
                    } else {
                        background[r * w + c]
                    };
                    let i = r * cols + c;
                    p.data[i] += (truth - 1000.0) as f32;
                }
            }
        }
        let tile = 8;
        let (trows, tcols) = (rows / tile, cols / tile);
        let moving: Vec<[f64; 2]> = (0..groups).map(|j| [0.0, j as f64]).collect();
        let accepted: Vec<bool> = (0..trows * tcols)
            .map(|t| (t % tcols) * tile >= edge)
            .collect();
        let traj: Vec<Vec<[f64; 2]>> = accepted
            .iter()
            .map(|&a| {
                if a {
                    moving.clone()
                } else {
                    vec![[0.0, 0.0]; groups]
                }
            })
            .collect();
        let picks = pick_trajectories(
            (&comp, &vscale, &noise),
            &traj,
            &accepted,
            TileGrid { tile, trows, tcols },
            2.5,
            2.0 * (groups as f64 - 1.0),
        );
        let mut wrong = 0;
        for r in 0..rows {
            for c in 0..cols {
                let moving_here = picks[r * cols + c].is_some();
                if (c + 1 < edge && moving_here) || (c > edge && !moving_here) {
                    wrong += 1;
                }
            }
        }
        eprintln!("wrong {wrong}");
        // measured 0; with centred windows instead of the best window that
        // holds the pixel, 48 (a column too many)
        assert!(
            wrong <= rows / 4,
            "{wrong} pixels more than a pixel off the edge"
        );
    }
}
