//! Dense local residual motion (moving objects) on top of the global model.
//!
//! Input: the group means `C_j` of consecutive captures, each already warped
//! into capture-1 coordinates by the global model, so that a static scene (or
//! pure camera shake) gives `C_j(x) ~ T(x)` everywhere. Per tile and group
//! we look for the residual displacement `v_j` with `C_j(x + v_j) ~ R(x)`:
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
//! 3. a likelihood-ratio test: the tile keeps its vectors only if they lower
//!    the chi-square-like loss by more than chance would (`2 (J - 1)` degrees
//!    of freedom, threshold `dof + s sqrt(2 dof)`);
//! 4. per pixel, a choice among the global model and the accepted trajectories
//!    of the 3x3 neighbouring tiles, by the loss in a 5x5 window (sharp motion
//!    boundaries, occlusions), biased toward the global model;
//! 5. new references: per group `j`, the mean of the other groups pulled
//!    back along the field (leave-one-out: a template that contained group
//!    `j` itself would confirm whatever vectors it was built along).
//!
//! Pass 0 tests "no residual motion" against the globally compensated mean
//! of all groups, later passes against the leave-one-out references
//! (template <-> motion iteration; it stops when no tile is accepted); the
//! residuals compare each group image at its own pixels with the
//! interpolated reference, so that interpolation does not change their noise.

use rayon::prelude::*;

use super::global::{NoiseModel, huber_loss, huber_weight};
use super::plane::{Plane, PulledMean};

/// Settings of the local stage.
#[derive(Debug, Clone, Copy)]
pub(crate) struct LocalSettings {
    pub tile: usize,
    pub radius: usize,
    pub passes: usize,
    pub penalty_scale: f64,
    pub huber_k: f64,
    pub significance_sigma: f64,
}

/// The residual field per group, `(drow, dcol)` planes in capture-1
/// coordinates, and which pixels use a local vector.
#[derive(Debug, Clone)]
pub(crate) struct LocalField {
    pub drow: Vec<Plane>,
    pub dcol: Vec<Plane>,
    pub mask: Vec<bool>,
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
    let fr = fraction(fr);
    let fc = fraction(fc);
    ((1.0 - fr).powi(2) + fr * fr) * ((1.0 - fc).powi(2) + fc * fc)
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
        let x = self.comp[j].at(r, c);
        if x.is_nan() {
            return None;
        }
        let t = self
            .reference_for(j)
            .sample(r as f64 - v[0], c as f64 - v[1]);
        if t.is_nan() {
            return None;
        }
        let var = f64::from(self.vscale[j].at(r, c)) * self.noise[j].variance(t, 0)
            + ref_factor * self.ref_noise.variance(t, 0);
        let e = f64::from(x - t);
        Some((e / var.sqrt(), var))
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

    /// Huber loss of group `j` over the rectangle, scaled to the full pixel
    /// count; infinite when under half of it has data.
    fn loss(&self, j: usize, rect: Rect, v: [f64; 2]) -> f64 {
        self.loss_below(j, rect, v, f64::INFINITY)
    }

    /// [`Ctx::loss`], or infinity as soon as a partial sum exceeds `bound`
    /// (the full-count scaling only raises the sum, so such a loss would
    /// exceed `bound` too: the search's early exit changes no result).
    fn loss_below(&self, j: usize, rect: Rect, v: [f64; 2], bound: f64) -> f64 {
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
            for r in rect.r0..rect.r1 {
                let sr = r as isize - vr;
                if !(0..rows).contains(&sr) {
                    continue;
                }
                for c in rect.c0..rect.c1 {
                    let sc = c as isize - vc;
                    if !(0..cols).contains(&sc) {
                        continue;
                    }
                    let i = r * comp.cols + c;
                    let x = comp.data[i];
                    let t = reference.data[(sr * cols + sc) as usize];
                    if x.is_nan() || t.is_nan() {
                        continue;
                    }
                    let var =
                        f64::from(vscale.data[i]) * noise.variance(t, 0) + ref_noise.variance(t, 0);
                    sum += huber_loss(f64::from(x - t) / var.sqrt(), self.huber_k);
                    n += 1;
                }
                if sum > bound {
                    return f64::INFINITY;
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
        let total = rect.len();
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
        for dr in -rad..=rad {
            for dc in -rad..=rad {
                let v = [centre[0] + dr as f64, centre[1] + dc as f64];
                let cost = self.loss_below(j, rect, v, best.0 - pen(v)) + pen(v);
                // ties go to the vector nearest the prediction
                if cost < best.0 || (cost == best.0 && pen(v) < pen(best.1)) {
                    best = (cost, v);
                }
            }
        }
        if !best.0.is_finite() {
            return pred;
        }
        // Penalised Gauss-Newton refinement: R(y - v - d) ~ R(y - v) - grad R . d.
        let mut v = best.1;
        for _ in 0..6 {
            let f = bilinear_variance_factor(v[0], v[1]);
            let mut h = [[lambda, 0.0], [0.0, lambda]];
            let mut g = [lambda * (v[0] - pred[0]), lambda * (v[1] - pred[1])];
            for r in rect.r0..rect.r1 {
                for c in rect.c0..rect.c1 {
                    let (sr, sc) = (r as f64 - v[0], c as f64 - v[1]);
                    let (grp, gcp) = self.grads_for(j);
                    let (gr, gc) = (grp.sample(sr, sc), gcp.sample(sr, sc));
                    if gr.is_nan() || gc.is_nan() {
                        continue;
                    }
                    let Some((z, var)) = self.z(j, r, c, v, f) else {
                        continue;
                    };
                    let w = huber_weight(z, self.huber_k) / var;
                    let (gr, gc) = (f64::from(gr), f64::from(gc));
                    let e = z * var.sqrt();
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
/// from the first group's position, and smeared).
fn track_tiles(
    comp: &[Plane],
    vscale: &[Plane],
    noise: &[NoiseModel],
    rects: &[Rect],
    tile: usize,
    tcols: usize,
    s: &LocalSettings,
) -> Vec<Vec<[f64; 2]>> {
    let groups = comp.len();
    let (rows, cols) = (comp[0].rows, comp[0].cols);
    let mut traj = vec![vec![[0.0f64, 0.0]; groups]; rects.len()];
    // R(x) = mean_i C_i(x + v_i(tile of x)) over the groups tracked so far
    let mut sum = PulledMean::new(rows, cols);
    sum.add(&comp[0], 1.0, |r, c| (r as f64, c as f64));
    for j in 1..groups {
        let reference = sum.mean();
        let (ref_gr, ref_gc) = reference.gradient();
        // the mean of `j` group means: variances add with weight 1 / j^2
        let jf = j as f64;
        let ref_noise = NoiseModel {
            alpha: noise[..j].iter().map(|m| m.alpha).sum::<f64>() / (jf * jf),
            beta: noise[..j].iter().map(|m| m.beta).sum::<f64>() / (jf * jf),
        };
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
    let mut sum = vec![0.0f64; rows * cols];
    let mut count = vec![0u32; rows * cols];
    for p in &pulled {
        for (i, &x) in p.data.iter().enumerate() {
            if !x.is_nan() {
                sum[i] += f64::from(x);
                count[i] += 1;
            }
        }
    }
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
#[allow(clippy::needless_range_loop)] // per-group arrays indexed in step
pub(crate) fn estimate(
    comp: &[Plane],
    vscale: &[Plane],
    noise: &[NoiseModel],
    reference: Plane,
    ref_noise: NoiseModel,
    s: &LocalSettings,
) -> LocalField {
    let groups = comp.len();
    let (rows, cols) = (comp[0].rows, comp[0].cols);
    let zero_field = || LocalField {
        drow: vec![Plane::filled(rows, cols, 0.0); groups],
        dcol: vec![Plane::filled(rows, cols, 0.0); groups],
        mask: vec![false; rows * cols],
    };
    if groups < 2 {
        return zero_field();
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
    // the mean of `J - 1` groups
    let loo_noise = {
        let jf = groups as f64;
        let m = (jf - 1.0).max(1.0);
        NoiseModel {
            alpha: noise.iter().map(|x| x.alpha).sum::<f64>() / jf / m,
            beta: noise.iter().map(|x| x.beta).sum::<f64>() / jf / m,
        }
    };
    // After pass 0: per group, the leave-one-out mean of the other groups
    // pulled back along the field, and its gradients.
    let mut loo: Option<LeaveOneOut> = None;
    let mut traj: Vec<Vec<[f64; 2]>> = vec![vec![[0.0, 0.0]; groups]; trows * tcols];
    let mut field = zero_field();
    for pass in 0..s.passes.max(1) {
        let (ref_gr, ref_gc) = reference.gradient();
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
            let t = track_tiles(comp, vscale, noise, &rects, tile, tcols, s);
            let loo = leave_one_out_references(comp, |j, r, c| {
                let v = t[(r / tile) * tcols + c / tile][j];
                [v[0].round(), v[1].round()]
            });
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
                // likelihood-ratio test against "no residual motion"
                let mut gain = 0.0;
                for (j, &vj) in v.iter().enumerate() {
                    gain += ctx.loss(j, rect, [0.0, 0.0]) - cand_ctx.loss(j, rect, vj);
                }
                let accepted = gain.is_finite() && gain > threshold;
                (v, accepted)
            })
            .collect();
        let accepted: Vec<bool> = fitted.iter().map(|f| f.1).collect();
        traj = fitted
            .into_iter()
            .map(|(v, a)| if a { v } else { vec![[0.0, 0.0]; groups] })
            .collect();

        // Per-pixel choice among the global model and neighbouring tiles.
        let margin = dof;
        let mut next = zero_field();
        let picks: Vec<Option<usize>> = (0..rows * cols)
            .into_par_iter()
            .map(|i| {
                let (r, c) = (i / cols, i % cols);
                let (tr, tc) = (r / tile, c / tile);
                let win = Rect {
                    r0: r.saturating_sub(2),
                    r1: (r + 3).min(rows),
                    c0: c.saturating_sub(2),
                    c1: (c + 3).min(cols),
                };
                let mut cands = Vec::new();
                for ntr in tr.saturating_sub(1)..(tr + 2).min(trows) {
                    for ntc in tc.saturating_sub(1)..(tc + 2).min(tcols) {
                        let t = ntr * tcols + ntc;
                        if accepted[t] {
                            cands.push(t);
                        }
                    }
                }
                if cands.is_empty() {
                    return None;
                }
                let cost = |cx: &Ctx, v: &dyn Fn(usize) -> [f64; 2]| -> f64 {
                    (0..groups).map(|j| cx.loss(j, win, v(j))).sum()
                };
                let base = cost(&ctx, &|_| [0.0, 0.0]);
                let mut best: Option<(f64, usize)> = None;
                for &t in &cands {
                    let cst = cost(cand_ctx, &|j| traj[t][j]);
                    if cst.is_finite() && best.is_none_or(|b| cst < b.0) {
                        best = Some((cst, t));
                    }
                }
                match best {
                    Some((cst, t)) if !base.is_finite() || cst < base - margin => Some(t),
                    _ => None,
                }
            })
            .collect();
        for (i, p) in picks.iter().enumerate() {
            if let Some(t) = *p {
                next.mask[i] = true;
                for j in 0..groups {
                    next.drow[j].data[i] = traj[t][j][0] as f32;
                    next.dcol[j].data[i] = traj[t][j][1] as f32;
                }
            }
        }
        field = next;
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
    field
}
