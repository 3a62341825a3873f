//! Global parametric motion (camera shake): the model types and a robust,
//! noise-weighted, coarse-to-fine inverse-compositional Lucas-Kanade fit of a
//! translation, rotation + translation or affine warp of one (group) image to a
//! template.
//!
//! This goes past the paper (its conclusion, and DESIGN.md section 4): the
//! paper's block matcher has no global model. The fit minimises
//! `sum_x rho((I(W(x; p)) - T(x)) / sigma(x))` with the Huber `rho`, where
//! `sigma(x)^2` is the shot-plus-read variance the sensor model predicts for
//! the residual at `x` (so the weights, the robust threshold and the damping
//! are all in units of the noise actually in the data), by Gauss-Newton with
//! the template's gradients (inverse compositional, Baker & Matthews 2004) and
//! iteratively reweighted least squares, from the coarsest pyramid level down.

use serde::{Deserialize, Serialize};

use rayon::prelude::*;

use super::plane::{AxisTaps, Plane, bilinear_taps};

/// Which global model is fitted per capture.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum GlobalModelKind {
    /// No global motion is fitted (the identity for every capture).
    None,
    /// Translation (2 parameters).
    Translation,
    /// Rotation plus translation (3 parameters).
    Euclidean,
    /// Affine (6 parameters): shake with rotation, zoom and shear.
    #[default]
    Affine,
}

impl GlobalModelKind {
    /// Number of free parameters.
    pub fn parameters(self) -> usize {
        match self {
            GlobalModelKind::None => 0,
            GlobalModelKind::Translation => 2,
            GlobalModelKind::Euclidean => 3,
            GlobalModelKind::Affine => 6,
        }
    }
}

/// An affine map of sensor coordinates `(row, col)` (pixel centres at integer
/// positions): the scene point seen at `(r, c)` during capture 1 is seen at
/// `matrix * (r, c, 1)` during the capture the model belongs to.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct GlobalModel {
    /// Row-major 2x3 matrix: `row' = m[0][0] r + m[0][1] c + m[0][2]`,
    /// `col' = m[1][0] r + m[1][1] c + m[1][2]`.
    pub matrix: [[f64; 3]; 2],
}

impl Default for GlobalModel {
    fn default() -> Self {
        GlobalModel::identity()
    }
}

impl GlobalModel {
    /// The identity (no motion).
    pub fn identity() -> Self {
        GlobalModel {
            matrix: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]],
        }
    }

    /// A pure translation by `(drow, dcol)` pixels.
    pub fn translation(drow: f64, dcol: f64) -> Self {
        GlobalModel {
            matrix: [[1.0, 0.0, drow], [0.0, 1.0, dcol]],
        }
    }

    /// `(drow, dcol)` where the model is a pure translation, whose `apply`
    /// is then exactly `(r + drow, c + dcol)` (the row-wise fast paths rely
    /// on that); `None` otherwise.
    pub fn as_translation(&self) -> Option<(f64, f64)> {
        let m = &self.matrix;
        (m[0][0] == 1.0 && m[0][1] == 0.0 && m[1][0] == 0.0 && m[1][1] == 1.0)
            .then_some((m[0][2], m[1][2]))
    }

    /// A rotation by `angle_rad` about `(row, col) = centre`: positive angles
    /// turn the +col axis toward +row (clockwise on screen, rows down).
    pub fn rotation(angle_rad: f64, centre: (f64, f64)) -> Self {
        let (s, co) = angle_rad.sin_cos();
        let a = [[co, s], [-s, co]];
        Affine { a, b: [0.0, 0.0] }.to_model(centre)
    }

    /// Where the point `(r, c)` of capture 1 goes.
    #[inline]
    pub fn apply(&self, r: f64, c: f64) -> (f64, f64) {
        let m = &self.matrix;
        (
            m[0][0] * r + m[0][1] * c + m[0][2],
            m[1][0] * r + m[1][1] * c + m[1][2],
        )
    }

    /// The displacement `apply(r, c) - (r, c)`.
    #[inline]
    pub fn displacement(&self, r: f64, c: f64) -> (f64, f64) {
        let (r2, c2) = self.apply(r, c);
        (r2 - r, c2 - c)
    }

    /// `self ∘ other`: apply `other` first.
    pub fn compose(&self, other: &GlobalModel) -> GlobalModel {
        let a = &self.matrix;
        let b = &other.matrix;
        let mut m = [[0.0; 3]; 2];
        for i in 0..2 {
            for j in 0..3 {
                m[i][j] = a[i][0] * b[0][j] + a[i][1] * b[1][j];
            }
            m[i][2] += a[i][2];
        }
        GlobalModel { matrix: m }
    }

    /// The inverse map, or `None` when the linear part is singular.
    pub fn inverse(&self) -> Option<GlobalModel> {
        let m = &self.matrix;
        let det = m[0][0] * m[1][1] - m[0][1] * m[1][0];
        if det.is_nan() || det.abs() <= 1e-12 {
            return None;
        }
        let i00 = m[1][1] / det;
        let i01 = -m[0][1] / det;
        let i10 = -m[1][0] / det;
        let i11 = m[0][0] / det;
        Some(GlobalModel {
            matrix: [
                [i00, i01, -(i00 * m[0][2] + i01 * m[1][2])],
                [i10, i11, -(i10 * m[0][2] + i11 * m[1][2])],
            ],
        })
    }

    /// Element-wise linear interpolation `(1 - t) a + t b` (`t` may lie
    /// outside `[0, 1]`: extrapolation). Exact for translations; for the small
    /// rotations of camera shake the error is second order in the angle step.
    pub fn lerp(a: &GlobalModel, b: &GlobalModel, t: f64) -> GlobalModel {
        let mut m = [[0.0; 3]; 2];
        for (i, row) in m.iter_mut().enumerate() {
            for (j, v) in row.iter_mut().enumerate() {
                *v = (1.0 - t) * a.matrix[i][j] + t * b.matrix[i][j];
            }
        }
        GlobalModel { matrix: m }
    }

    /// The largest displacement over the four corners of a `rows x cols` sensor.
    pub fn max_corner_displacement(&self, rows: usize, cols: usize) -> f64 {
        let (r1, c1) = ((rows - 1) as f64, (cols - 1) as f64);
        [(0.0, 0.0), (0.0, c1), (r1, 0.0), (r1, c1)]
            .iter()
            .map(|&(r, c)| {
                let (dr, dc) = self.displacement(r, c);
                dr.hypot(dc)
            })
            .fold(0.0, f64::max)
    }
}

/// An affine warp in coordinates centred on a level's centre:
/// `x' = a x + b`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Affine {
    pub a: [[f64; 2]; 2],
    pub b: [f64; 2],
}

/// The four corners of a level in units of its half sides (centred
/// coordinates): where a registration measures the size of a step.
const CORNERS: [(f64, f64); 4] = [(-1.0, -1.0), (-1.0, 1.0), (1.0, -1.0), (1.0, 1.0)];

impl Affine {
    /// Every coefficient times `f` (a Gauss-Newton step shortened).
    fn scaled(self, f: f64) -> Affine {
        Affine {
            a: [
                [self.a[0][0] * f, self.a[0][1] * f],
                [self.a[1][0] * f, self.a[1][1] * f],
            ],
            b: [self.b[0] * f, self.b[1] * f],
        }
    }

    /// From an absolute-coordinate model, centred on `centre`.
    pub fn from_model(m: &GlobalModel, centre: (f64, f64)) -> Affine {
        let a = [
            [m.matrix[0][0], m.matrix[0][1]],
            [m.matrix[1][0], m.matrix[1][1]],
        ];
        let (cr, cc) = centre;
        let (r2, c2) = m.apply(cr, cc);
        Affine {
            a,
            b: [r2 - cr, c2 - cc],
        }
    }

    /// To an absolute-coordinate model (inverse of [`Affine::from_model`]).
    pub fn to_model(self, centre: (f64, f64)) -> GlobalModel {
        let (cr, cc) = centre;
        let a = self.a;
        GlobalModel {
            matrix: [
                [
                    a[0][0],
                    a[0][1],
                    self.b[0] + cr - a[0][0] * cr - a[0][1] * cc,
                ],
                [
                    a[1][0],
                    a[1][1],
                    self.b[1] + cc - a[1][0] * cr - a[1][1] * cc,
                ],
            ],
        }
    }

    #[inline]
    fn apply(&self, r: f64, c: f64) -> (f64, f64) {
        (
            self.a[0][0] * r + self.a[0][1] * c + self.b[0],
            self.a[1][0] * r + self.a[1][1] * c + self.b[1],
        )
    }

    /// The same warp one pyramid level coarser (centred coordinates halve).
    fn coarser(self) -> Affine {
        Affine {
            a: self.a,
            b: [0.5 * self.b[0], 0.5 * self.b[1]],
        }
    }

    /// The same warp one pyramid level finer.
    fn finer(self) -> Affine {
        Affine {
            a: self.a,
            b: [2.0 * self.b[0], 2.0 * self.b[1]],
        }
    }

    /// The model's parameters of this warp, relative to the identity:
    /// translation `(b0, b1)`, Euclidean `(theta, b0, b1)`, affine
    /// `(a00 - 1, a01, b0, a10, a11 - 1, b1)`.
    fn params(&self, kind: GlobalModelKind) -> [f64; 6] {
        match kind {
            GlobalModelKind::None => [0.0; 6],
            GlobalModelKind::Translation => [self.b[0], self.b[1], 0.0, 0.0, 0.0, 0.0],
            GlobalModelKind::Euclidean => {
                let th = (self.a[1][0] - self.a[0][1]).atan2(self.a[0][0] + self.a[1][1]);
                [th, self.b[0], self.b[1], 0.0, 0.0, 0.0]
            }
            GlobalModelKind::Affine => [
                self.a[0][0] - 1.0,
                self.a[0][1],
                self.b[0],
                self.a[1][0],
                self.a[1][1] - 1.0,
                self.b[1],
            ],
        }
    }

    /// Projects the linear part onto the nearest rotation.
    fn project_rotation(self) -> Affine {
        let th = (self.a[1][0] - self.a[0][1]).atan2(self.a[0][0] + self.a[1][1]);
        let (s, c) = th.sin_cos();
        Affine {
            a: [[c, -s], [s, c]],
            b: self.b,
        }
    }
}

/// One level of a template pyramid: the template, its gradients and its
/// centre (the fine centre mapped down, so that centred coordinates halve
/// exactly from level to level).
#[derive(Debug, Clone)]
pub(crate) struct TemplateLevel {
    pub rows: usize,
    pub cols: usize,
    /// `(t, d/drow, d/dcol)` per pixel, interleaved so that one bilinear
    /// lookup of the Gauss-Newton loop reads all three from the same place
    pub tg: Vec<[f32; 3]>,
    pub centre: (f64, f64),
}

impl TemplateLevel {
    /// Bilinear samples of the template and its two gradients at `(r, c)`
    /// (the same arithmetic as [`Plane::sample`] on each), `None` outside
    /// the level or where any of them is NaN.
    #[inline(always)]
    fn sample(&self, r: f64, c: f64) -> Option<[f32; 3]> {
        let row_taps = bilinear_taps(r, self.rows)?;
        let col_taps = bilinear_taps(c, self.cols)?;
        self.sample_at(row_taps, col_taps)
    }

    /// [`TemplateLevel::sample`] from the taps of its two coordinates.
    #[inline(always)]
    fn sample_at(
        &self,
        (r0, r1, fr): (usize, usize, f32),
        (c0, c1, fc): (usize, usize, f32),
    ) -> Option<[f32; 3]> {
        let cols = self.cols;
        let (v00, v01) = (self.tg[r0 * cols + c0], self.tg[r0 * cols + c1]);
        let (v10, v11) = (self.tg[r1 * cols + c0], self.tg[r1 * cols + c1]);
        let mut out = [0.0f32; 3];
        for (k, o) in out.iter_mut().enumerate() {
            let top = v00[k] + (v01[k] - v00[k]) * fc;
            let bottom = v10[k] + (v11[k] - v10[k]) * fc;
            *o = top + (bottom - top) * fr;
        }
        (!(out[0] + out[1] + out[2]).is_nan()).then_some(out)
    }
}

/// Builds the template pyramid of `t` with `levels` levels (finest first;
/// `t` itself is not copied).
pub(crate) fn template_pyramid(t: &Plane, levels: usize) -> Vec<TemplateLevel> {
    let mut centre = ((t.rows as f64 - 1.0) / 2.0, (t.cols as f64 - 1.0) / 2.0);
    let mut out = Vec::with_capacity(levels);
    let mut coarser: Option<Plane> = None;
    for level in 0..levels.max(1) {
        if level > 0 {
            coarser = Some(coarser.as_ref().unwrap_or(t).downsample());
        }
        let p = coarser.as_ref().unwrap_or(t);
        // the values and `Plane::gradient`'s, a row at a time
        let cols = p.cols;
        let mut tg = vec![[0.0f32; 3]; p.rows * cols];
        if cols > 0 {
            tg.par_chunks_mut(cols).enumerate().for_each_init(
                || (vec![0.0f32; cols], vec![0.0f32; cols]),
                |(gr, gc), (r, out)| {
                    p.gradient_row(r, gr, gc);
                    let values = &p.data[r * cols..(r + 1) * cols];
                    for (o, ((&t, &r), &c)) in out
                        .iter_mut()
                        .zip(values.iter().zip(gr.iter()).zip(gc.iter()))
                    {
                        *o = [t, r, c];
                    }
                },
            );
        }
        out.push(TemplateLevel {
            rows: p.rows,
            cols: p.cols,
            tg,
            centre,
        });
        centre = ((centre.0 - 0.5) / 2.0, (centre.1 - 0.5) / 2.0);
    }
    out
}

/// The variance (electrons^2 per capture^2) of the residual `I - T` at a
/// pixel of template value `t`, at full resolution: `alpha * max(t, 0) + beta`
/// (shot noise proportional to the signal, plus read noise). Each pyramid level
/// divides it by 4 (the 2x2 average of independent noise).
#[derive(Debug, Clone, Copy)]
pub(crate) struct NoiseModel {
    pub alpha: f64,
    pub beta: f64,
}

impl NoiseModel {
    #[inline]
    pub fn variance(&self, t: f32, level: usize) -> f64 {
        (self.alpha * f64::from(t.max(0.0)) + self.beta) / f64::from(1u32 << (2 * level))
    }

    /// The model of a sum of independent images: the coefficients add.
    pub fn sum_of(models: &[NoiseModel]) -> NoiseModel {
        NoiseModel {
            alpha: models.iter().map(|m| m.alpha).sum(),
            beta: models.iter().map(|m| m.beta).sum(),
        }
    }

    /// The model of the difference (or sum) of this image and an
    /// independent one with model `other`.
    pub fn plus(self, other: NoiseModel) -> NoiseModel {
        NoiseModel {
            alpha: self.alpha + other.alpha,
            beta: self.beta + other.beta,
        }
    }

    /// The coefficients divided by `d` (an image scaled by `1 / sqrt(d)`,
    /// e.g. a sum of `k` images divided by `k` takes `d = k^2`).
    pub fn divided_by(self, d: f64) -> NoiseModel {
        NoiseModel {
            alpha: self.alpha / d,
            beta: self.beta / d,
        }
    }
}

/// The Huber weight `psi(z)/z` for a residual of `z` standard deviations.
#[inline]
pub(crate) fn huber_weight(z: f64, k: f64) -> f64 {
    let a = z.abs();
    if a <= k {
        1.0
    } else {
        huber_weight_beyond(a, k)
    }
}

/// [`huber_weight`] from `z^2`: the square root only in the tails.
#[inline]
pub(crate) fn huber_weight_z2(z2: f64, k: f64) -> f64 {
    if z2 <= k * k {
        1.0
    } else {
        huber_weight_tail(z2, k)
    }
}

/// [`huber_loss`] from `z^2`: the square root only in the tails.
#[inline]
pub(crate) fn huber_loss_z2(z2: f64, k: f64) -> f64 {
    if z2 <= k * k {
        z2
    } else {
        huber_loss_tail(z2, k)
    }
}

// The tails out of line: inlined, the compiler evaluates them on every
// sample and selects, which puts a square root and a division on the
// critical path of the registration's loop (measured: 36 ns per translation
// sample, 30 out of line); as calls they run only for the few samples in
// the tails.

/// [`huber_weight`] at `|z| = a` beyond `k`.
#[cold]
#[inline(never)]
fn huber_weight_beyond(a: f64, k: f64) -> f64 {
    k / a
}

/// [`huber_weight_z2`] beyond `k`.
#[cold]
#[inline(never)]
fn huber_weight_tail(z2: f64, k: f64) -> f64 {
    k / z2.sqrt()
}

/// [`huber_loss_z2`] beyond `k`.
#[cold]
#[inline(never)]
fn huber_loss_tail(z2: f64, k: f64) -> f64 {
    2.0 * k * z2.sqrt() - k * k
}

/// The Huber loss, scaled to equal `z^2` in the quadratic part (so that sums
/// of it are chi-square like).
#[inline]
pub(crate) fn huber_loss(z: f64, k: f64) -> f64 {
    let a = z.abs();
    if a <= k { a * a } else { 2.0 * k * a - k * k }
}

/// Mean and variance of [`huber_loss`] of a standard normal residual (the
/// per-sample moments of a noise-only sum of Huber losses), by Simpson's
/// rule over `|z| <= 12` (the density beyond is below `1e-31`).
pub(crate) fn huber_loss_moments(k: f64) -> (f64, f64) {
    const STEPS: usize = 2400;
    let h = 12.0 / STEPS as f64;
    let (mut m1, mut m2) = (0.0, 0.0);
    for i in 0..=STEPS {
        let z = i as f64 * h;
        let w = if i == 0 || i == STEPS {
            1.0
        } else if i % 2 == 1 {
            4.0
        } else {
            2.0
        };
        // both halves of the symmetric density
        let density = 2.0 * (-0.5 * z * z).exp() / (2.0 * std::f64::consts::PI).sqrt();
        let l = huber_loss(z, k);
        m1 += w * density * l;
        m2 += w * density * l * l;
    }
    let (m1, m2) = (m1 * h / 3.0, m2 * h / 3.0);
    (m1, m2 - m1 * m1)
}

/// Settings of one registration.
#[derive(Debug, Clone, Copy)]
pub(crate) struct RegSettings {
    pub kind: GlobalModelKind,
    pub huber_k: f64,
    pub max_iterations: usize,
    /// Stop when no corner moves by more than this (pixels of the level).
    pub tolerance_px: f64,
    /// The coarsest pyramid level used (0 = full resolution only, for a
    /// start that is already within a pixel).
    pub coarsest: usize,
    /// The finest pyramid level fitted (0 = full resolution; a larger one
    /// stops the fit early, its warp still in finest-level coordinates).
    pub finest: usize,
    /// Every `k`-th pixel of each row of the finest level is used, and every
    /// `max(1, k / 4^l)`-th of level `l` up to [`COARSE_LEVEL_SAMPLES`]
    /// pixels ([`level_stride`]), from a phase that is scrambled from row to
    /// row ([`lattice_phase`]); 1 uses all.
    pub pixel_stride: usize,
}

/// Fits the warp `W` with `I(W(x)) ~ T(x)` from `init` (absolute, finest level)
/// and returns it (absolute, finest level). `img` is the image's pyramid, with
/// as many levels as `tmpl`.
///
/// The fit runs on the inverse map `V = W^{-1}` (sensor pixel of the image to
/// template coordinates) and compares the image at its own integer pixels
/// with the template interpolated at `V(y)`: interpolating the noisy image
/// instead would lower its noise at fractional offsets and bias the estimate
/// toward half-pixel positions by about `sigma^2 / |grad T|^2` (a third of a
/// pixel for one capture at the paper's light level). The template has `1/N`
/// of the variance, so its interpolation costs little. The step is
/// forward-additive Gauss-Newton with IRLS Huber weights.
pub(crate) fn register(
    tmpl: &[TemplateLevel],
    img: &[Plane],
    noise: NoiseModel,
    init: &GlobalModel,
    s: &RegSettings,
) -> Registration {
    let fine_centre = tmpl[0].centre;
    let mut info = [[0.0; 6]; 6];
    let failed = |w: GlobalModel| Registration {
        warp: w,
        params: [0.0; 6],
        information: [[0.0; 6]; 6],
    };
    if s.kind.parameters() == 0 {
        return failed(GlobalModel::identity());
    }
    let Some(init_inv) = init.inverse() else {
        return failed(*init);
    };
    let mut v = Affine::from_model(&init_inv, fine_centre);
    let coarsest = s.coarsest.min(tmpl.len() - 1).min(img.len() - 1);
    for _ in 0..coarsest {
        v = v.coarser();
    }
    for level in (s.finest.min(coarsest)..=coarsest).rev() {
        let tl = &tmpl[level];
        let im = &img[level];
        let half = (
            (tl.rows as f64 / 2.0).max(1.0),
            (tl.cols as f64 / 2.0).max(1.0),
        );
        // a coarse level only has to bring the warp into the next level's
        // basin: where its bilinear loss makes the iterations dither, more
        // of them buy nothing
        let iterations = if level > 0 {
            s.max_iterations.min(MAX_COARSE_ITERATIONS)
        } else {
            s.max_iterations
        };
        // the previous step's motion of the four corners (pixels of the
        // level), as applied and as Gauss-Newton gave it
        let mut previous: Option<[(f64, f64); 4]> = None;
        let mut previous_raw: Option<[(f64, f64); 4]> = None;
        let mut previous_z2: Option<f64> = None;
        for _ in 0..iterations {
            let Some((mut step, h, step_z2)) = gauss_newton_step(tl, im, level, noise, &v, s)
            else {
                break;
            };
            // At most one pixel (of this level) per step: a weakly textured
            // image must not throw the warp far on a noise-driven step.
            let longest = longest_corner_motion(&step, half);
            if longest > 1.0 {
                step = step.scaled(1.0 / longest);
            }
            if level == 0 {
                info = h;
            }
            // A step that undoes the previous one (returns the corners to
            // within a quarter of its motion, `REVERSAL_RATIO`) closes the
            // two-cycle Gauss-Newton falls into at a kink of the bilinear
            // loss, where the optimum usually sits (the template's own
            // pixel lattice): the optimum lies between the two iterates, so
            // take half the step and stop. Left alone, the iterations dither
            // between the two to the iteration limit and end at whichever
            // of them that limit falls on. (Measured on the motion
            // benchmark's 256x256x16 stack: 3% of all registration samples;
            // most such cycles arose in fits that `SAME_BASIN_PX` in the
            // motion module now skips. A looser test, any step turned more
            // than 120 degrees against the previous one, also cut damped
            // oscillations short and moved low-light fits.)
            let corners = CORNERS.map(|(sr, sc)| step.apply(sr * half.0, sc * half.1));
            let reverses = previous.is_some_and(|p| {
                let (back2, p2) = p.iter().zip(&corners).fold((0.0, 0.0), |acc, (p, q)| {
                    let (sr, sc) = (p.0 + q.0, p.1 + q.1);
                    (acc.0 + sr * sr + sc * sc, acc.1 + p.0 * p.0 + p.1 * p.1)
                });
                back2 <= REVERSAL_RATIO * REVERSAL_RATIO * p2
            });
            if reverses {
                step = step.scaled(0.5);
            } else if (level > 0 || steady_finest(step_z2, previous_z2))
                && let (Some(raw0), Some(applied0)) = (previous_raw, previous)
            {
                // A coarse level's template gradients (central differences
                // of a blurred, near-Nyquist level) misjudge the slope of
                // its bilinear loss, and the steps over- or undershoot by
                // a steady factor `kappa` (measured: damped oscillations
                // and slow monotone ones contracting by 0.6-0.7 per step,
                // eight steps to the iteration limit): with steps
                // `q = kappa (x* - x)`, two of them give
                // `kappa = (q0 - q1) . a0 / |a0|^2` for the step `a0`
                // applied between, and `q1 / kappa` is the step to `x*`.
                // (The finest level rescales only steady undershoots,
                // [`FINEST_UNDERSHOOT`]: there the gradients usually match
                // and the fit is the estimate.)
                let (num, den) = (0..4).fold((0.0, 0.0), |(num, den), i| {
                    let (q0, q1, a) = (raw0[i], corners[i], applied0[i]);
                    (
                        num + (q0.0 - q1.0) * a.0 + (q0.1 - q1.1) * a.1,
                        den + a.0 * a.0 + a.1 * a.1,
                    )
                });
                let kappa = num / den;
                let range = if level > 0 {
                    STEP_GAIN_RANGE
                } else {
                    (STEP_GAIN_RANGE.0, FINEST_UNDERSHOOT)
                };
                if (range.0..=range.1).contains(&kappa) {
                    step = step.scaled(1.0 / kappa);
                    let longest = longest_corner_motion(&step, half);
                    if longest > 1.0 {
                        step = step.scaled(1.0 / longest);
                    }
                }
            }
            previous_raw = Some(corners);
            previous_z2 = Some(step_z2).filter(|_| longest <= 1.0);
            previous = Some(CORNERS.map(|(sr, sc)| step.apply(sr * half.0, sc * half.1)));
            let mut next = Affine {
                a: [
                    [v.a[0][0] + step.a[0][0], v.a[0][1] + step.a[0][1]],
                    [v.a[1][0] + step.a[1][0], v.a[1][1] + step.a[1][1]],
                ],
                b: [v.b[0] + step.b[0], v.b[1] + step.b[1]],
            };
            if s.kind == GlobalModelKind::Euclidean {
                next = next.project_rotation();
            }
            // Size of the step: the largest corner motion it causes.
            let moved = CORNERS
                .iter()
                .map(|&(sr, sc)| {
                    let (r, c) = (sr * half.0, sc * half.1);
                    let (r1, c1) = v.apply(r, c);
                    let (r2, c2) = next.apply(r, c);
                    (r2 - r1).hypot(c2 - c1)
                })
                .fold(0.0, f64::max);
            v = next;
            let converged_z2 = if level == 0 {
                FINEST_CONVERGED_STEP_Z2
            } else {
                CONVERGED_STEP_Z2
            };
            if reverses || moved < s.tolerance_px || step_z2 < converged_z2 {
                break;
            }
        }
        if level > 0 {
            v = v.finer();
        }
    }
    Registration {
        warp: v.to_model(fine_centre).inverse().unwrap_or(*init),
        params: v.params(s.kind),
        information: info,
    }
}

/// The result of [`register`].
#[derive(Debug, Clone, Copy)]
pub(crate) struct Registration {
    /// The fitted warp (template coordinates to image coordinates).
    pub warp: GlobalModel,
    /// The fitted parameters of the inverse map, centred, finest level, in
    /// the model's parameter order (the first `kind.parameters()` entries).
    pub params: [f64; 6],
    /// Their Fisher information (the undamped Gauss-Newton matrix in noise
    /// units, robust weights included) at the last finest-level iterate.
    pub information: [[f64; 6]; 6],
}

/// The factors `kappa` by which a coarse level's Gauss-Newton steps may
/// over- or undershoot for [`register`] to rescale them: up to a fourfold
/// extrapolation of steady undershoots, and overshoots short of the
/// two-cycle (`kappa = 2`) that the reversal test closes.
const STEP_GAIN_RANGE: (f64, f64) = (0.25, 1.9);

/// The finest level's Gauss-Newton steps are rescaled by their measured
/// gain (as a coarse level's are, [`register`]) only where they undershoot
/// steadily, `kappa` at most this. On real video only part of the image
/// moves with the model (and the robust weights change as the warp moves),
/// so a step recovers only part of the distance to the optimum and the
/// iterations creep to the iteration limit (steps contracting by 0.5-0.7
/// each on `reproduce robustness`'s davis_tennis). Where the model holds,
/// `kappa` is near 1 and the plain steps are kept.
const FINEST_UNDERSHOOT: f64 = 0.8;

/// ... and only between two unclamped steps of at least this many squared
/// standard deviations (`d' H d`): far from the optimum the steps are the
/// loss's slope, not its noise, so their ratio is the gain.
const FINEST_STEADY_STEP_Z2: f64 = 4.0;

/// Whether two consecutive finest-level steps are large enough to measure
/// their gain ([`FINEST_STEADY_STEP_Z2`]; `previous_z2` is `None` after a
/// clamped step).
fn steady_finest(step_z2: f64, previous_z2: Option<f64>) -> bool {
    step_z2 > FINEST_STEADY_STEP_Z2 && previous_z2.is_some_and(|z2| z2 > FINEST_STEADY_STEP_Z2)
}

/// The largest motion (pixels of the level) that the step `step` gives a
/// corner of a level of half-size `half`.
fn longest_corner_motion(step: &Affine, half: (f64, f64)) -> f64 {
    CORNERS
        .iter()
        .map(|&(sr, sc)| {
            let (dr, dc) = step.apply(sr * half.0, sc * half.1);
            dr.hypot(dc)
        })
        .fold(0.0, f64::max)
}

/// Gauss-Newton iterations at most on a level coarser than the finest.
const MAX_COARSE_ITERATIONS: usize = 8;

/// A Gauss-Newton step whose squared length in the metric of the Fisher
/// information (`d' H d`, in squared standard deviations of the fitted
/// parameters) is below this has converged: a tenth of a standard deviation
/// is far inside the noise, and the iterations of a bilinear-interpolated
/// loss would only dither around the optimum beyond it.
const CONVERGED_STEP_Z2: f64 = 0.01;

/// [`CONVERGED_STEP_Z2`] on the finest level: a step of half a standard
/// deviation. There the template's gradients match the slope of the loss
/// and Gauss-Newton contracts fast, so the distance left to the optimum
/// after such a step is a small fraction of it, and another step would
/// move the estimate by a fraction of its own noise. (Measured on the
/// motion benchmark's 256x256x16 stack: after first steps of 0.003-0.005 px
/// and 0.25-0.45 standard deviations, the second steps of the last pass
/// moved 0.0001-0.0004 px, against a fit standard deviation near 0.01 px;
/// they were 12 of its 28 steps.)
const FINEST_CONVERGED_STEP_Z2: f64 = 0.25;

/// A step that undoes the previous one to within this fraction of its
/// corner motion closes a two-cycle ([`register`]).
const REVERSAL_RATIO: f64 = 0.25;

/// The first column of row `r` in the `stride` lattice of
/// [`RegSettings::pixel_stride`]: a hash of the row, so that the lattice
/// cannot line up with pixel-aligned structure in the scene (a chart whose
/// period divides the stride would otherwise be seen at one phase only, and
/// the bilinear template, flat on one side of every edge and interpolated
/// across it on the other, would bias the fit).
#[inline]
pub(crate) fn lattice_phase(r: usize, stride: usize) -> usize {
    let h = (r as u64 ^ 0x5851_F42D_4C95_7F2D).wrapping_mul(0x9E37_79B9_7F4A_7C15);
    ((h >> 32) % stride as u64) as usize
}

/// The columns of row `r` (of `cols`) on the lattice of stride `stride`
/// (at least 1) that the registrations use: every `stride`-th from
/// [`lattice_phase`]. The fits, the losses that compare them and the
/// outlier mask of their template all read these pixels.
#[inline]
pub(crate) fn lattice_columns(
    r: usize,
    stride: usize,
    cols: usize,
) -> std::iter::StepBy<std::ops::Range<usize>> {
    let stride = stride.max(1);
    (lattice_phase(r, stride)..cols).step_by(stride)
}

/// The most lattice pixels a level coarser than the finest uses.
///
/// A coarse level only has to bring the warp into the basin of the next
/// finer level, a fraction of its own pixel, while its pixels, each the mean
/// of `4^l` fine ones with `4^l` times less noise, carry about as much
/// information on a translation (in fine pixels) as the whole finest level
/// for smooth content: 2048 of them fix the warp to a few hundredths of a
/// fine pixel where the finest lattice meets the precision target, far
/// inside that basin. (With the finest stride `k` alone, every level got as
/// many pixels as the finest, `N / k`; on a 256x256 image the first coarse
/// level then took more samples than the finest: a third of all
/// registration samples.)
const COARSE_LEVEL_SAMPLES: usize = 2048;

/// The lattice stride at pyramid `level` of `pixels` pixels for a finest
/// stride `finest` ([`RegSettings::pixel_stride`]): `finest / 4^l`, the
/// same pixel count as the finest level, capped at
/// [`COARSE_LEVEL_SAMPLES`] on coarser levels.
fn level_stride(finest: usize, level: usize, pixels: usize) -> usize {
    if level == 0 {
        return finest.max(1);
    }
    let same_count = finest >> (2 * level).min(63);
    same_count.max(pixels / COARSE_LEVEL_SAMPLES).max(1)
}

/// Rows per block of the Gauss-Newton sums: blocks are summed in parallel
/// and then in block order, so the result does not depend on the thread
/// count.
const GN_BLOCK_ROWS: usize = 16;

/// What one block of [`gauss_newton_step`]'s sums reads: the template
/// level, the image level, the inverse map, the noise model of the level,
/// the Huber constant and the lattice stride.
struct NormalSums<'a> {
    tl: &'a TemplateLevel,
    im: &'a Plane,
    v: &'a Affine,
    noise: NoiseModel,
    huber_k: f64,
    stride: usize,
    /// Where `v` is axis-aligned ([`axis_aligned_col_taps`]), the
    /// template's column taps of every image column.
    col_taps: Option<&'a AxisTaps>,
}

/// Where the inverse map `v` is axis-aligned (`a01 = a10 = 0`: every
/// translation), the template taps of the image's columns `0..cols` (the
/// same on every row); `None` for a map that mixes the axes.
fn axis_aligned_col_taps(v: &Affine, tl: &TemplateLevel, cols: usize) -> Option<AxisTaps> {
    if v.a[0][1] != 0.0 || v.a[1][0] != 0.0 {
        return None;
    }
    let cc = tl.centre.1;
    Some(
        (0..cols)
            .map(|c| {
                let yc = c as i64 as f64 - cc;
                bilinear_taps(v.a[1][1] * yc + v.b[1] + cc, tl.cols)
            })
            .collect(),
    )
}

/// The lower triangle of an `M`-parameter normal matrix and its gradient,
/// summed sample by sample through the model's Jacobian `jac(d/drow,
/// d/dcol, yr, yc)` of the template sample (`yr, yc`: the pixel's centred
/// coordinates).
struct BlockSums<const M: usize, J> {
    h: [[f64; M]; M],
    g: [f64; M],
    jac: J,
}

impl<const M: usize, J> BlockSums<M, J> {
    fn new(jac: J) -> Self {
        BlockSums {
            h: [[0.0; M]; M],
            g: [0.0; M],
            jac,
        }
    }

    /// The sums in the leading entries of six-parameter ones.
    #[allow(clippy::needless_range_loop)] // matrix code reads clearer with indices
    fn embedded(&self) -> ([[f64; 6]; 6], [f64; 6]) {
        let mut h = [[0.0f64; 6]; 6];
        let mut g = [0.0f64; 6];
        for a in 0..M {
            g[a] = self.g[a];
            h[a][..M].copy_from_slice(&self.h[a]);
        }
        (h, g)
    }
}

/// What the normal sums of a model accumulate from the weighted samples of
/// [`NormalSums::visit`].
trait SampleSums {
    /// Adds one sample of IRLS weight `wt` (inverse variance included),
    /// residual `e` and template gradients `(gr, gc)` at the centred
    /// coordinates `(yr, yc)`.
    fn add(&mut self, wt: f64, e: f64, gr: f64, gc: f64, yr: f64, yc: f64);
    /// Ends the samples of the row at centred coordinate `yr`.
    fn end_row(&mut self, _yr: f64) {}
}

impl<const M: usize, J: Fn(f64, f64, f64, f64) -> [f64; M]> SampleSums for BlockSums<M, J> {
    #[inline(always)]
    #[allow(clippy::needless_range_loop)] // matrix code reads clearer with indices
    fn add(&mut self, wt: f64, e: f64, gr: f64, gc: f64, yr: f64, yc: f64) {
        let j = (self.jac)(gr, gc, yr, yc);
        for a in 0..M {
            let wa = wt * j[a];
            self.g[a] += wa * e;
            for b in 0..=a {
                self.h[a][b] += wa * j[b];
            }
        }
    }
}

/// The affine model's Jacobian `[gr yr, gr yc, gr, gc yr, gc yc, gc]`,
/// parameter by parameter: which gradient it holds (0: `gr`, 1: `gc`) and
/// the powers of `yr` and `yc` that multiply it.
const AFFINE_JACOBIAN: [(usize, usize, usize); 6] = [
    (0, 1, 0),
    (0, 0, 1),
    (0, 0, 0),
    (1, 1, 0),
    (1, 0, 1),
    (1, 0, 0),
];

/// The affine model's normal sums, a row at a time: along a row `yr` is
/// fixed, so every entry is `yr^p` times a row sum of a gradient product
/// times `yc^q` ([`AFFINE_JACOBIAN`]). Thirteen such row sums replace the
/// per-sample update of the 27 entries (the same sums up to rounding).
#[derive(Default)]
struct AffineSums {
    h: [[f64; 6]; 6],
    g: [f64; 6],
    /// this row's `sum w g_k g_l yc^q`, for the gradient pairs `(0, 0),
    /// (0, 1), (1, 1)` (indexed by `k + l`) and `q = 0, 1, 2`
    row_hh: [[f64; 3]; 3],
    /// this row's `sum w g_k e yc^q`, for `k = 0, 1` and `q = 0, 1`
    row_he: [[f64; 2]; 2],
}

impl SampleSums for AffineSums {
    #[inline(always)]
    fn add(&mut self, wt: f64, e: f64, gr: f64, gc: f64, _yr: f64, yc: f64) {
        let (wgr, wgc) = (wt * gr, wt * gc);
        let powers = [1.0, yc, yc * yc];
        for (sums, product) in self.row_hh.iter_mut().zip([wgr * gr, wgr * gc, wgc * gc]) {
            for (s, p) in sums.iter_mut().zip(powers) {
                *s += product * p;
            }
        }
        for (sums, product) in self.row_he.iter_mut().zip([wgr * e, wgc * e]) {
            for (s, p) in sums.iter_mut().zip(powers) {
                *s += product * p;
            }
        }
    }

    #[allow(clippy::needless_range_loop)] // matrix code reads clearer with indices
    fn end_row(&mut self, yr: f64) {
        let yr_power = [1.0, yr, yr * yr];
        for a in 0..6 {
            let (ka, pa, qa) = AFFINE_JACOBIAN[a];
            self.g[a] += yr_power[pa] * self.row_he[ka][qa];
            for b in 0..=a {
                let (kb, pb, qb) = AFFINE_JACOBIAN[b];
                self.h[a][b] += yr_power[pa + pb] * self.row_hh[ka + kb][qa + qb];
            }
        }
        self.row_hh = [[0.0; 3]; 3];
        self.row_he = [[0.0; 2]; 2];
    }
}

impl NormalSums<'_> {
    /// Feeds `sums` the IRLS-weighted samples of the lattice pixels of
    /// `rows`: a sample's weight is its Huber weight over the variance of
    /// its residual.
    #[inline(always)]
    fn visit(&self, rows: std::ops::Range<usize>, sums: &mut impl SampleSums) {
        let (tl, im, v) = (self.tl, self.im, self.v);
        let (cr, cc) = tl.centre;
        for r in rows {
            let yr = r as f64 - cr;
            let image_row = &im.data[r * im.cols..(r + 1) * im.cols];
            if let Some(col_taps) = self.col_taps {
                // An axis-aligned map (`a01 = a10 = 0`, every translation):
                // the row's template row is the same for all its pixels
                // and a column's taps the same on every row. `v.apply`'s
                // terms `a01 yc` and `a10 yr` are then zeros, so these are
                // the values (and bits) of the general branch below.
                if let Some(row_taps) = bilinear_taps(v.a[0][0] * yr + v.b[0] + cr, tl.rows) {
                    for c in lattice_columns(r, self.stride, im.cols) {
                        let x = image_row[c];
                        let Some(taps) = col_taps[c].filter(|_| !x.is_nan()) else {
                            continue;
                        };
                        if let Some(t) = tl.sample_at(row_taps, taps) {
                            self.add_weighted(sums, x, t, yr, c as i64 as f64 - cc);
                        }
                    }
                }
            } else {
                for c in lattice_columns(r, self.stride, im.cols) {
                    let x = image_row[c];
                    if x.is_nan() {
                        continue;
                    }
                    // (through `i64`: one instruction on baseline x86-64)
                    let yc = c as i64 as f64 - cc;
                    let (tr, tc) = v.apply(yr, yc);
                    if let Some(t) = tl.sample(tr + cr, tc + cc) {
                        self.add_weighted(sums, x, t, yr, yc);
                    }
                }
            }
            sums.end_row(yr);
        }
    }

    /// Adds the pixel of image value `x` and template sample `t` (value
    /// and gradients) at the centred coordinates `(yr, yc)` to `sums`, with
    /// its IRLS weight.
    #[inline(always)]
    fn add_weighted(
        &self,
        sums: &mut impl SampleSums,
        x: f32,
        [t, gr, gc]: [f32; 3],
        yr: f64,
        yc: f64,
    ) {
        let e = f64::from(x - t);
        let inv_var = 1.0 / self.noise.variance(t, 0);
        let wt = huber_weight_z2(e * e * inv_var, self.huber_k) * inv_var;
        sums.add(wt, e, f64::from(gr), f64::from(gc), yr, yc);
    }

    /// The normal sums of `rows` through the Jacobian `jac` (see
    /// [`BlockSums`]), in the leading entries of six-parameter ones.
    #[inline(always)]
    fn block<const M: usize>(
        &self,
        rows: std::ops::Range<usize>,
        jac: impl Fn(f64, f64, f64, f64) -> [f64; M],
    ) -> ([[f64; 6]; 6], [f64; 6]) {
        let mut sums = BlockSums::new(jac);
        self.visit(rows, &mut sums);
        sums.embedded()
    }
}

/// One IRLS Gauss-Newton step for the inverse map `v` (an additive increment
/// of its parameters, as an [`Affine`] whose `a` holds the linear-part
/// increment), the undamped normal matrix and the step's squared length in
/// its metric (`d' H d`); `None` when the normal equations are singular.
#[allow(clippy::needless_range_loop)] // matrix code reads clearer with indices
fn gauss_newton_step(
    tl: &TemplateLevel,
    im: &Plane,
    level: usize,
    noise: NoiseModel,
    v: &Affine,
    s: &RegSettings,
) -> Option<(Affine, [[f64; 6]; 6], f64)> {
    const M: usize = 6;
    let m = s.kind.parameters();
    let stride = level_stride(s.pixel_stride, level, im.rows * im.cols);
    // The noise model at this level: scaling by the power of two `4^-l`
    // is exact, so `alpha_l t + beta_l` has the bits of
    // `noise.variance(t, level)` with one division fewer per pixel.
    let level_scale = 1.0 / f64::from(1u32 << (2 * level));
    let level_noise = NoiseModel {
        alpha: noise.alpha * level_scale,
        beta: noise.beta * level_scale,
    };
    let col_taps = axis_aligned_col_taps(v, tl, im.cols);
    let sums = NormalSums {
        tl,
        im,
        v,
        noise: level_noise,
        huber_k: s.huber_k,
        stride,
        col_taps: col_taps.as_ref(),
    };
    let blocks: Vec<([[f64; M]; M], [f64; M])> = (0..im.rows.div_ceil(GN_BLOCK_ROWS))
        .into_par_iter()
        .map(|b| {
            let rows = b * GN_BLOCK_ROWS..((b + 1) * GN_BLOCK_ROWS).min(im.rows);
            // one loop per model, so that each accumulates only its own
            // entries, in registers
            match s.kind {
                GlobalModelKind::Translation => sums.block::<2>(rows, |gr, gc, _, _| [gr, gc]),
                // rotation generator: dr = -theta * c, dc = theta * r
                GlobalModelKind::Euclidean => {
                    sums.block::<3>(rows, |gr, gc, yr, yc| [gc * yr - gr * yc, gr, gc])
                }
                _ => {
                    let mut affine = AffineSums::default();
                    sums.visit(rows, &mut affine);
                    (affine.h, affine.g)
                }
            }
        })
        .collect();
    let mut h = [[0.0f64; M]; M];
    let mut g = [0.0f64; M];
    for (bh, bg) in &blocks {
        for a in 0..m {
            g[a] += bg[a];
            for b in 0..=a {
                h[a][b] += bh[a][b];
            }
        }
    }
    for a in 0..m {
        for b in 0..a {
            h[b][a] = h[a][b];
        }
    }
    let information = h;
    // Levenberg damping in noise units: a prior of 1 px on a translation
    // step and 1e-3 on a linear-part step (so a featureless image gives
    // a vanishing step instead of a singular system).
    for (a, row) in h.iter_mut().enumerate().take(m) {
        let translation = match s.kind {
            GlobalModelKind::Translation => true,
            GlobalModelKind::Euclidean => a > 0,
            _ => a == 2 || a == 5,
        };
        row[a] += if translation { 1.0 } else { 1e6 };
    }
    let d = solve(&mut h, &mut g, m)?;
    let step_z2: f64 = (0..m)
        .map(|a| (0..m).map(|b| d[a] * information[a][b] * d[b]).sum::<f64>())
        .sum();
    let step = match s.kind {
        GlobalModelKind::Translation => Affine {
            a: [[0.0, 0.0], [0.0, 0.0]],
            b: [d[0], d[1]],
        },
        GlobalModelKind::Euclidean => Affine {
            a: [[0.0, -d[0]], [d[0], 0.0]],
            b: [d[1], d[2]],
        },
        _ => Affine {
            a: [[d[0], d[1]], [d[3], d[4]]],
            b: [d[2], d[5]],
        },
    };
    Some((step, information, step_z2))
}

/// Solves the leading `m x m` system `h x = g` by Gaussian elimination with
/// partial pivoting (destroys `h` and `g`).
#[allow(clippy::needless_range_loop)] // matrix code reads clearer with indices
pub(crate) fn solve<const M: usize>(
    h: &mut [[f64; M]; M],
    g: &mut [f64; M],
    m: usize,
) -> Option<[f64; M]> {
    for col in 0..m {
        let p = (col..m).max_by(|&a, &b| h[a][col].abs().total_cmp(&h[b][col].abs()))?;
        if h[p][col].is_nan() || h[p][col].abs() <= 1e-300 {
            return None;
        }
        h.swap(col, p);
        g.swap(col, p);
        for r in col + 1..m {
            let f = h[r][col] / h[col][col];
            for k in col..m {
                h[r][k] -= f * h[col][k];
            }
            g[r] -= f * g[col];
        }
    }
    let mut x = [0.0; M];
    for r in (0..m).rev() {
        let mut s = g[r];
        for k in r + 1..m {
            s -= h[r][k] * x[k];
        }
        x[r] = s / h[r][r];
    }
    x.iter().all(|v| v.is_finite()).then_some(x)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    #[allow(clippy::needless_range_loop)] // matrix code reads clearer with indices
    fn affine_row_sums_are_the_per_sample_sums() {
        // the same weighted samples, rows of a few columns each, through
        // the affine Jacobian sample by sample and through `AffineSums`:
        // equal up to rounding, entry by entry relative to the matrix scale
        let mut per_sample = BlockSums::new(|gr: f64, gc: f64, yr: f64, yc: f64| {
            [gr * yr, gr * yc, gr, gc * yr, gc * yc, gc]
        });
        let mut by_row = AffineSums::default();
        for r in 0..7 {
            let yr = r as f64 * 9.5 - 30.0;
            for c in 0..11 {
                let yc = c as f64 * 6.25 - 33.0;
                let i = (r * 11 + c) as f64;
                let (wt, e) = (0.5 + (i * 0.37).sin().abs(), (i * 1.3).cos() * 40.0);
                let (gr, gc) = ((i * 0.71).sin() * 12.0, (i * 0.23).cos() * 9.0);
                per_sample.add(wt, e, gr, gc, yr, yc);
                by_row.add(wt, e, gr, gc, yr, yc);
            }
            by_row.end_row(yr);
        }
        let (h, g) = per_sample.embedded();
        let scale = h.iter().flatten().fold(0.0f64, |m, v| m.max(v.abs()));
        let gscale = g.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        for a in 0..6 {
            assert!((by_row.g[a] - g[a]).abs() <= 1e-12 * gscale, "g[{a}]");
            for b in 0..=a {
                assert!(
                    (by_row.h[a][b] - h[a][b]).abs() <= 1e-12 * scale,
                    "h[{a}][{b}]: {} vs {}",
                    by_row.h[a][b],
                    h[a][b]
                );
            }
        }
    }

    #[test]
    fn huber_loss_moments_are_those_of_normal_samples() {
        use rand::SeedableRng;
        use rand_distr::{Distribution, StandardNormal};
        // k large: the chi-square with one degree of freedom, mean 1 and
        // variance 2, to the integration's precision
        let (m, v) = huber_loss_moments(50.0);
        assert!((m - 1.0).abs() < 1e-9 && (v - 2.0).abs() < 1e-9, "{m} {v}");
        // k = 2.5 against 10^6 samples: the sample mean's standard error is
        // sqrt(v / n) < 1.5e-3, the sample variance's at most
        // sqrt(E[l^4] / n) <= sqrt(105 / n) = 0.0103 (the loss is at most
        // z^2, whose fourth moment is E[z^8] = 105); 5 of each
        let k = 2.5;
        let (m, v) = huber_loss_moments(k);
        let mut rng = rand::rngs::StdRng::seed_from_u64(7);
        let n = 1_000_000;
        let (mut s1, mut s2) = (0.0, 0.0);
        for _ in 0..n {
            let z: f64 = StandardNormal.sample(&mut rng);
            let l = huber_loss(z, k);
            s1 += l;
            s2 += l * l;
        }
        let sm = s1 / n as f64;
        let sv = s2 / n as f64 - sm * sm;
        assert!((sm - m).abs() < 5.0 * 1.5e-3, "mean {sm} vs {m}");
        assert!((sv - v).abs() < 5.0 * 0.0103, "variance {sv} vs {v}");
        // the tails lower both below the chi-square's
        assert!(m < 1.0 && v < 2.0, "{m} {v}");
    }

    #[test]
    fn model_algebra_round_trips() {
        let a =
            GlobalModel::rotation(0.05, (40.0, 60.0)).compose(&GlobalModel::translation(1.5, -2.0));
        let inv = a.inverse().unwrap();
        let id = a.compose(&inv);
        for i in 0..2 {
            for j in 0..3 {
                let e = if i == j { 1.0 } else { 0.0 };
                assert!((id.matrix[i][j] - e).abs() < 1e-12);
            }
        }
        let c = (40.0, 60.0);
        assert_eq!(a.apply(c.0, c.1).0, a.apply(c.0, c.1).0);
        let back = Affine::from_model(&a, (10.0, 20.0)).to_model((10.0, 20.0));
        for i in 0..2 {
            for j in 0..3 {
                assert!((back.matrix[i][j] - a.matrix[i][j]).abs() < 1e-12);
            }
        }
        // rotation about its centre keeps the centre
        let r = GlobalModel::rotation(0.1, c);
        let (r2, c2) = r.apply(c.0, c.1);
        assert!((r2 - c.0).abs() < 1e-12 && (c2 - c.1).abs() < 1e-12);
        // positive angle turns +col toward +row
        let (dr, _) = r.displacement(c.0, c.1 + 10.0);
        assert!(dr > 0.0);
    }

    #[test]
    fn coarse_levels_take_at_most_their_sample_cap() {
        // the finest level keeps its stride; coarser ones keep the finest
        // pixel count until the cap
        assert_eq!(level_stride(10, 0, 256 * 256), 10);
        assert_eq!(level_stride(10, 1, 128 * 128), 8);
        assert_eq!(level_stride(10, 3, 32 * 32), 1);
        assert_eq!(level_stride(64, 1, 40 * 40), 16);
        assert_eq!(level_stride(1, 2, 16 * 16), 1);
        for (finest, level, pixels) in [(10, 1, 128 * 128), (3, 2, 300 * 300), (1, 1, 4096)] {
            let k = level_stride(finest, level, pixels);
            assert!(
                pixels / k <= 2 * COARSE_LEVEL_SAMPLES,
                "{finest} {level} {pixels}"
            );
        }
    }

    /// A smooth periodic scene `s(r, c)` sampled on a `n x n` grid at
    /// `(r - dr, c - dc)`: the scene moved by `(dr, dc)`.
    fn shifted_scene(n: usize, dr: f64, dc: f64) -> Plane {
        let mut p = Plane::filled(n, n, 0.0);
        for r in 0..n {
            for c in 0..n {
                let (y, x) = (r as f64 - dr, c as f64 - dc);
                let v = 100.0
                    + 40.0 * (0.21 * y).sin() * (0.17 * x).cos()
                    + 25.0 * (0.09 * y + 0.13 * x).sin();
                p.data[r * n + c] = v as f32;
            }
        }
        p
    }

    #[test]
    fn axis_aligned_sums_are_those_of_the_per_sample_map() {
        // the row and column taps of an axis-aligned map against mapping
        // and tapping every sample: the same normal sums to the bit, for
        // translations (whole, fractional, partly off the template) and a
        // scaling, on a lattice and on every pixel, with a NaN in the image
        let n = 40;
        let template = template_pyramid(&shifted_scene(n, 0.0, 0.0), 1);
        let mut image = shifted_scene(n, 1.3, -2.6);
        image.data[5 * n + 7] = f32::NAN;
        let noise = NoiseModel {
            alpha: 1.0,
            beta: 30.0,
        };
        let maps = [
            Affine::from_model(&GlobalModel::translation(1.3, -2.6), template[0].centre),
            Affine::from_model(&GlobalModel::translation(-7.0, 11.5), template[0].centre),
            Affine {
                a: [[1.02, 0.0], [0.0, 0.97]],
                b: [0.4, -0.2],
            },
        ];
        let bits = |(h, g): ([[f64; 6]; 6], [f64; 6])| {
            (h.iter().flatten().chain(&g))
                .map(|v| v.to_bits())
                .collect::<Vec<_>>()
        };
        for v in &maps {
            for stride in [1, 3] {
                let taps = axis_aligned_col_taps(v, &template[0], n);
                assert!(taps.is_some());
                let sums = |col_taps| NormalSums {
                    tl: &template[0],
                    im: &image,
                    v,
                    noise,
                    huber_k: 1.345,
                    stride,
                    col_taps,
                };
                let (fast, general) = (sums(taps.as_ref()), sums(None));
                let translation = |s: &NormalSums| s.block::<2>(0..n, |gr, gc, _, _| [gr, gc]);
                assert_eq!(bits(translation(&fast)), bits(translation(&general)));
                let affine = |s: &NormalSums| {
                    let mut a = AffineSums::default();
                    s.visit(0..n, &mut a);
                    (a.h, a.g)
                };
                assert_eq!(bits(affine(&fast)), bits(affine(&general)));
                assert!(translation(&fast).0[0][0] > 0.0);
            }
        }
        // a map that mixes the axes takes the per-sample path
        let rotation = Affine {
            a: [[1.0, -0.01], [0.01, 1.0]],
            b: [0.0, 0.0],
        };
        assert!(axis_aligned_col_taps(&rotation, &template[0], n).is_none());
    }

    #[test]
    fn finest_level_steps_that_undershoot_steadily_are_rescaled() {
        // An image of which only the left part moves (as on real video,
        // where only part of the scene follows the model), fitted with the
        // robust loss: each plain Gauss-Newton step of a translation then
        // recovers only part of the distance to the fit's optimum.
        // Rescaled by their measured gain, the steps get there sooner.
        let n = 96;
        let template = template_pyramid(&shifted_scene(n, 0.0, 0.0), 1);
        let moved = shifted_scene(n, 0.9, -0.6);
        let mut image = shifted_scene(n, 0.0, 0.0);
        for r in 0..n {
            for c in 0..n * 5 / 8 {
                image.data[r * n + c] = moved.data[r * n + c];
            }
        }
        let image = vec![image];
        let noise = NoiseModel {
            alpha: 0.0,
            beta: 1.0,
        };
        let fit = |iterations: usize| {
            let settings = RegSettings {
                kind: GlobalModelKind::Translation,
                huber_k: 2.5,
                max_iterations: iterations,
                tolerance_px: 1e-6,
                coarsest: 0,
                finest: 0,
                pixel_stride: 1,
            };
            let w = register(
                &template,
                &image,
                noise,
                &GlobalModel::identity(),
                &settings,
            );
            w.warp.displacement(40.0, 50.0)
        };
        let optimum = fit(200);
        // (Noise-free, so deterministic: 4 plain steps end 0.0071 px from
        // the optimum, 4 rescaled ones 0.0023 px.)
        let few = fit(4);
        let err = (few.0 - optimum.0).hypot(few.1 - optimum.1);
        assert!(
            optimum.0.hypot(optimum.1) > 0.2,
            "the fit moves: {optimum:?}"
        );
        assert!(err < 0.004, "after 4 steps {few:?}, optimum {optimum:?}");
    }

    #[test]
    fn registration_recovers_whole_and_fractional_shifts() {
        // Noise-free shifts, coarse to fine from the identity, with the
        // sparse coarse levels and the reversal stop: whole-pixel shifts put
        // the optimum on a kink of the bilinear loss, fractional ones
        // between kinks. (Noise-free cycles are tiny, so this guards the
        // stop against firing early, not the choice of the midpoint.)
        let n = 96;
        let template = template_pyramid(&shifted_scene(n, 0.0, 0.0), 3);
        let settings = RegSettings {
            kind: GlobalModelKind::Translation,
            huber_k: 2.5,
            max_iterations: 20,
            tolerance_px: 2e-3,
            coarsest: 2,
            finest: 0,
            pixel_stride: 1,
        };
        let noise = NoiseModel {
            alpha: 0.0,
            beta: 1.0,
        };
        for (dr, dc) in [(1.0, -2.0), (0.0, 3.0), (0.3, -0.7), (2.5, 1.25)] {
            let image = shifted_scene(n, dr, dc).pyramid(3);
            let fit = register(
                &template,
                &image,
                noise,
                &GlobalModel::identity(),
                &settings,
            );
            let (fr, fc) = fit.warp.displacement(40.0, 50.0);
            let err = (fr - dr).hypot(fc - dc);
            assert!(err < 0.02, "shift ({dr}, {dc}): fitted ({fr:.4}, {fc:.4})");
        }
    }
}
