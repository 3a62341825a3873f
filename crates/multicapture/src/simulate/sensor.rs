//! The sensor: photons to electrons to digital values (the appendix function
//! `createChargeDistribution`, model (2.1.2) of section II.1).
//!
//! # Order of operations (the paper's, in electrons)
//!
//! For capture `k = 1..=N` and each pixel, with the scene level `L_k` it sees
//! (mean over the capture's sub-positions when `substeps > 1`):
//!
//! 1. mean charge `mu_k = L_k * photons_per_level * qe + dark_current_e_per_s
//!    * tau_s` electrons (the paper: `epp = (qe * 30 * 100 * scene) * 0.01`);
//! 2. shot noise: `X_k ~ Poisson(mu_k)`, exact, `Poisson(0) = 0`
//!    (`poissrnd`; with `noise = false` `X_k = mu_k`);
//! 3. non-destructive: the well `S_k = min(S_{k-1} + X_k, full_well_e)`
//!    (cumulative sum, clipped at the full well before any read noise);
//!    destructive: `S_k = min(X_k, full_well_e)`;
//! 4. read noise: `V_k ~ Normal(0, read_noise_e^2)` on every read, the reset
//!    read `V_0` included (non-destructive);
//! 5. CDS: `Q_k = (S_k + V_k) - V_0` (non-destructive; `Q_0 = 0`); destructive
//!    frames are `Q_k = S_k + V_k` with one read noise per frame (its own CDS
//!    is inside `read_noise_e`) and `Q_0 = 0`;
//! 6. ADC (see [`AdcGain`]).
//!
//! Fixed-pattern noise ([`SensorConfig::fpn`], [`crate::pixel_maps`]):
//! the photo-electron mean of step 1 is multiplied by the pixel's response
//! (PRNU; dark current is not), and the pixel's dark offset (DSNU) is added
//! to every read of step 4, the reset read included, so CDS cancels it in
//! non-destructive stacks and it stays in destructive frames.
//!
//! The paper multiplies `Q` by `q = 1.6e-19` before `floor(255 * Q /
//! max(Q))`: a common scale factor that cancels, so we stay in electrons; the
//! noise-free checker run reproduces the reference `Q.npy` bit for bit (a
//! test checks it).
//!
//! # Randomness
//!
//! Every (capture, row) has its own generator, [`StdRng`] seeded from
//! `(seed, capture, row)` through SplitMix64, drawing per pixel left to right
//! the shot noise then the read noise. So the bits do not depend on how rayon
//! spreads the rows over threads.

#[cfg(test)]
use ndarray::Array2;
use ndarray::{Array3, ArrayView2, Axis};
use rand::rngs::StdRng;
use rand::{Rng, RngExt, SeedableRng};
use rand_distr::{Distribution, Poisson, StandardNormal};
use rayon::prelude::*;

use super::motion::SampledMotion;
use super::scene::{sample_bilinear, sample_bilinear_row};
use crate::error::{Error, Result};
use crate::pixel_maps::{FixedPatternConfig, PixelMaps};
use crate::progress::Progress;
use crate::stack::{AdcRounding, ReadMode, Units};

/// How the ADC's conversion gain is chosen.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum AdcGain {
    /// The paper's automatic gain: `code = floor(max_code * Q / max(Q))` over
    /// the whole stack, `max_code = 2^bits - 1`, so the gain is `max(Q) /
    /// max_code` e-/DV. Faithful to the paper, codes are *not* clipped:
    /// read noise can make `Q < 0` and then the code is negative; the
    /// brightest read is exactly `max_code` and nothing exceeds it. The
    /// sidecar says `adc_rounding = floor`, `adc_clips = false`.
    Auto,
    /// A fixed gain, like a real ADC: `code = floor(Q / e_per_dv)` clipped to
    /// `[0, max_code]` (no black-level pedestal, so dark pixels' negative read
    /// noise is clipped at 0). The sidecar says `adc_rounding = floor`,
    /// `adc_clips = true`.
    Fixed {
        /// Electrons per DV (the quantization step).
        e_per_dv: f64,
    },
}

/// The sensor and exposure. [`Default`] is the paper's setup.
#[derive(Debug, Clone, PartialEq)]
pub struct SensorConfig {
    /// Number of captures `N` (reads after the reset read), at least 2.
    pub captures: usize,
    /// Duration of one capture, seconds.
    pub tau_s: f64,
    /// Photons per pixel per scene level per capture (the paper's
    /// `ph_10ms_pix`, for its `tau = 10 ms`).
    pub photons_per_level: f64,
    /// Quantum efficiency, in `(0, 1]`.
    pub qe: f64,
    /// Read noise of one read (destructive: of one frame), electrons.
    pub read_noise_e: f64,
    /// Dark current, electrons per second, added to every capture's mean.
    pub dark_current_e_per_s: f64,
    /// Full-well capacity, electrons; `None` = no clipping (the paper).
    pub full_well_e: Option<f64>,
    /// ADC bit depth (1 to 24, since stacks are f32); `None` = no ADC, the
    /// stack is in electrons (`--no-adc`).
    pub adc_bits: Option<u32>,
    /// ADC gain.
    pub adc_gain: AdcGain,
    /// Shot and read noise on (the paper's `noiseflag`). Off, the sidecar
    /// still carries the configured `read_noise_e`, as the paper's noise-free
    /// runs still give `std_v` to the estimator.
    pub noise: bool,
    /// Non-destructive (multi-capture) or destructive (video burst) reads.
    pub mode: ReadMode,
    /// Sub-positions per capture for intra-capture motion blur (1 = the
    /// paper's static scene within a capture).
    pub substeps: usize,
    /// Seed of every random draw.
    pub seed: u64,
    /// Fixed-pattern noise (EMVA 1288's PRNU and DSNU), with its own seed.
    pub fpn: FixedPatternConfig,
}

impl Default for SensorConfig {
    fn default() -> Self {
        SensorConfig {
            captures: 16,
            tau_s: 0.01,
            photons_per_level: 30.0,
            qe: 0.25,
            read_noise_e: 60.0,
            dark_current_e_per_s: 0.0,
            full_well_e: None,
            adc_bits: Some(8),
            adc_gain: AdcGain::Auto,
            noise: true,
            mode: ReadMode::Nondestructive,
            substeps: 1,
            seed: 0,
            fpn: FixedPatternConfig::default(),
        }
    }
}

/// The most ADC bits: f32 holds every integer code up to 2^24 exactly.
pub const MAX_ADC_BITS: u32 = 24;

impl SensorConfig {
    /// Mean photo-electrons per scene level per pixel per capture.
    pub fn electrons_per_level(&self) -> f64 {
        self.photons_per_level * self.qe
    }

    /// Dark electrons per pixel per capture.
    pub fn dark_electrons(&self) -> f64 {
        self.dark_current_e_per_s * self.tau_s
    }

    /// Checks every field, saying what is valid.
    pub fn validate(&self) -> Result<()> {
        let positive = |name: &'static str, v: f64, unit: &str| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(Error::param(
                    name,
                    format!("{v}; valid: a positive number{unit}"),
                ))
            }
        };
        let non_negative = |name: &'static str, v: f64, unit: &str| {
            if v.is_finite() && v >= 0.0 {
                Ok(())
            } else {
                Err(Error::param(name, format!("{v}; valid: >= 0{unit}")))
            }
        };
        if !(2..=crate::stack::MAX_CAPTURES).contains(&self.captures) {
            return Err(Error::param(
                "captures",
                format!(
                    "{}; valid: 2 to {} (what a stack may hold)",
                    self.captures,
                    crate::stack::MAX_CAPTURES
                ),
            ));
        }
        positive("tau", self.tau_s, " of seconds")?;
        positive("photons-per-level", self.photons_per_level, "")?;
        if !(self.qe.is_finite() && self.qe > 0.0 && self.qe <= 1.0) {
            return Err(Error::param("qe", format!("{}; valid: (0, 1]", self.qe)));
        }
        non_negative("read-noise", self.read_noise_e, " electrons")?;
        non_negative(
            "dark-current",
            self.dark_current_e_per_s,
            " electrons per second",
        )?;
        if let Some(fw) = self.full_well_e {
            positive("full-well", fw, " of electrons")?;
        }
        if let Some(bits) = self.adc_bits
            && !(1..=MAX_ADC_BITS).contains(&bits)
        {
            return Err(Error::param(
                "adc-bits",
                format!("{bits}; valid: 1 to {MAX_ADC_BITS} (stack values are f32)"),
            ));
        }
        if let AdcGain::Fixed { e_per_dv } = self.adc_gain {
            positive("adc-gain", e_per_dv, " of electrons per DV, or auto")?;
        }
        if self.substeps == 0 {
            return Err(Error::param("substeps", "0; valid: 1 or more"));
        }
        self.fpn.validate()
    }
}

/// SplitMix64's finalizer: a bijective 64-bit mixer.
fn splitmix64(z: u64) -> u64 {
    let z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    let z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    let z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The generator of one (capture, row): capture 0 is the reset read.
fn stream(seed: u64, capture: usize, row: usize) -> StdRng {
    let s = splitmix64(splitmix64(splitmix64(seed) ^ capture as u64) ^ row as u64);
    StdRng::seed_from_u64(s)
}

/// An exact Poisson draw with mean `mu >= 0`; `mu = 0` gives 0 (which
/// `rand_distr::Poisson` rejects). `mu` must be below `Poisson::MAX_LAMBDA`
/// (checked by the caller); otherwise the result is NaN, which
/// [`crate::stack::CaptureStack::new`] then rejects.
#[cfg(test)]
pub(crate) fn poisson<R: Rng + ?Sized>(rng: &mut R, mu: f64) -> f64 {
    if mu == 0.0 {
        return 0.0;
    }
    match Poisson::new(mu) {
        Ok(d) => d.sample(rng),
        Err(_) => f64::NAN,
    }
}

/// An exact Poisson draw (0 for a mean of 0, NaN beyond the sampler's
/// range, which [`crate::stack::CaptureStack::new`] then rejects) that keeps
/// the last distribution it built: neighbouring pixels of flat regions share
/// their mean, and building the sampler is a good part of a draw. The same
/// draws as building `Poisson::new(mu)` for each.
struct PoissonCache {
    mu: f64,
    dist: Option<Poisson<f64>>,
}

impl PoissonCache {
    fn new() -> Self {
        PoissonCache {
            mu: f64::NAN,
            dist: None,
        }
    }

    #[inline]
    fn sample<R: Rng + ?Sized>(&mut self, rng: &mut R, mu: f64) -> f64 {
        if mu == 0.0 {
            return 0.0;
        }
        if mu.to_bits() != self.mu.to_bits() {
            self.mu = mu;
            self.dist = Poisson::new(mu).ok();
        }
        match &self.dist {
            Some(d) => d.sample(rng),
            None => f64::NAN,
        }
    }
}

/// What the sensor sees: the (masked) scene, the window's 0-based origin and
/// the motion (capture-major, `substeps` sub-steps per capture). When
/// `frames` is not empty the scene changes over time: 0-based capture `k`
/// sees `frames[k]` (moved by the motion) instead of `scene`.
pub(crate) struct Exposure<'a> {
    pub scene: ArrayView2<'a, f64>,
    pub frames: &'a [ArrayView2<'a, f64>],
    pub origin: [f64; 2],
    pub rows: usize,
    pub cols: usize,
    pub motion: &'a SampledMotion,
    pub substeps: usize,
    /// A colour sensor: each pixel sees its channel's scene through its
    /// channel's quantum efficiency (`scene` is then only the truth's luma).
    pub colour: Option<&'a ColourScene<'a>>,
}

/// What a colour sensor sees ([`crate::colour`]): the scene per channel
/// (R, G, B, in levels), one set for a still scene or one per capture for a
/// scene that changes (0-based capture `k` sees `frames[k]`), and, per
/// channel, the quantum efficiency relative to [`SensorConfig::qe`].
pub(crate) struct ColourScene<'a> {
    pub cfa: crate::colour::Cfa,
    pub frames: Vec<[&'a ndarray::Array2<f64>; 3]>,
    pub relative_qe: [f64; 3],
}

impl ColourScene<'_> {
    /// Channel `ch` during sub-step `s` (of `substeps` per capture).
    #[inline]
    fn channel(&self, ch: usize, s: usize, substeps: usize) -> &ndarray::Array2<f64> {
        let k = if self.frames.len() == 1 {
            0
        } else {
            s / substeps.max(1)
        };
        self.frames[k][ch]
    }
}

/// The 1-D indicator of `[lo, hi)` on the integer grid, linearly interpolated
/// at `y` (so a 2-D rectangle's bilinear indicator is the product of two).
#[inline]
fn interval_cover(y: f64, lo: f64, hi: f64) -> f64 {
    let inside = |v: f64| if v >= lo && v < hi { 1.0 } else { 0.0 };
    let y0 = y.floor();
    let f = y - y0;
    if f == 0.0 {
        inside(y0)
    } else {
        (1.0 - f) * inside(y0) + f * inside(y0 + 1.0)
    }
}

impl Exposure<'_> {
    /// The scene during sub-step `s` at pixel `(i, j)`, and the factor of
    /// its level (a colour pixel's relative quantum efficiency, else 1).
    #[inline]
    fn scene_at(&self, s: usize, i: usize, j: usize) -> (ArrayView2<'_, f64>, f64) {
        match self.colour {
            Some(c) => {
                let ch = c.cfa.channel(i, j);
                (c.channel(ch, s, self.substeps).view(), c.relative_qe[ch])
            }
            None => (self.plain_scene_at(s).view(), 1.0),
        }
    }

    /// The (monochrome) scene during sub-step `s`.
    #[inline]
    fn plain_scene_at(&self, s: usize) -> &ArrayView2<'_, f64> {
        if self.frames.is_empty() {
            &self.scene
        } else {
            &self.frames[s / self.substeps.max(1)]
        }
    }

    /// The largest level any capture sees (of the scene or of every frame).
    fn max_level(&self) -> f64 {
        if let Some(c) = self.colour {
            return c
                .frames
                .iter()
                .flat_map(|f| {
                    (0..3)
                        .map(|ch| f[ch].iter().fold(0.0, |m: f64, &v| m.max(v)) * c.relative_qe[ch])
                })
                .fold(0.0, f64::max);
        }
        std::iter::once(&self.scene)
            .chain(self.frames)
            .flat_map(|f| f.iter().copied())
            .fold(0.0, f64::max)
    }

    /// The scene level that sensor pixel `(i, j)` sees at sub-step `s`.
    #[inline]
    pub(crate) fn level_at(&self, s: usize, i: usize, j: usize) -> f64 {
        let (y, x) = (i as f64, j as f64);
        let (scene, factor) = self.scene_at(s, i, j);
        factor * self.level_in(&scene, s, y, x)
    }

    /// The level of channel `ch` of a colour scene (not scaled by its
    /// quantum efficiency) that sensor pixel `(i, j)` sees at sub-step `s`:
    /// the colour truth. 0 for a monochrome exposure.
    pub(crate) fn channel_level_at(&self, ch: usize, s: usize, i: usize, j: usize) -> f64 {
        self.colour.map_or(0.0, |c| {
            self.level_in(
                &c.channel(ch, s, self.substeps).view(),
                s,
                i as f64,
                j as f64,
            )
        })
    }

    /// The level of `scene` that the sensor point `(y, x)` sees at sub-step `s`.
    #[inline]
    fn level_in(&self, scene: &ArrayView2<'_, f64>, s: usize, y: f64, x: f64) -> f64 {
        let [oy, ox] = self.origin;
        match self.motion {
            SampledMotion::Global(p) => sample_bilinear(scene, oy + y - p[s][0], ox + x - p[s][1]),
            SampledMotion::Rotation(angles) => {
                // The point seen at (y, x) was at c + R(-theta) ((y, x) - c) at t = 0.
                let cy = (self.rows as f64 - 1.0) / 2.0;
                let cx = (self.cols as f64 - 1.0) / 2.0;
                let theta = angles[s];
                if theta == 0.0 {
                    return sample_bilinear(scene, oy + y, ox + x);
                }
                let (sn, cs) = theta.sin_cos();
                let (dy, dx) = (y - cy, x - cx);
                let sy = cy + dy * cs - dx * sn;
                let sx = cx + dx * cs + dy * sn;
                sample_bilinear(scene, oy + sy, ox + sx)
            }
            SampledMotion::Object { rect, positions } => {
                let p = positions[s];
                let (oy_r, ox_r) = ((rect.row - 1) as f64, (rect.col - 1) as f64);
                let alpha = interval_cover(y - p[0], oy_r, oy_r + rect.rows as f64)
                    * interval_cover(x - p[1], ox_r, ox_r + rect.cols as f64);
                let background = || sample_bilinear(scene, oy + y, ox + x);
                let object = || sample_bilinear(scene, oy + y - p[0], ox + x - p[1]);
                if alpha == 0.0 {
                    background()
                } else if alpha == 1.0 {
                    object()
                } else {
                    alpha * object() + (1.0 - alpha) * background()
                }
            }
        }
    }

    /// [`Exposure::level`] of every pixel of row `i` during 0-based capture
    /// `k`, to the bit; a monochrome translation without sub-steps (the
    /// common case) samples the row at once ([`sample_bilinear_row`]; a
    /// monochrome level's factor is 1, which changes no bit).
    fn row_levels(&self, k: usize, i: usize, out: &mut [f64]) {
        if let (1, SampledMotion::Global(p), None) = (self.substeps, self.motion, self.colour) {
            let [oy, ox] = self.origin;
            let y = oy + i as f64 - p[k][0];
            sample_bilinear_row(self.plain_scene_at(k), y, |j| ox + j as f64 - p[k][1], out);
        } else {
            for (j, o) in out.iter_mut().enumerate() {
                *o = self.level(k, i, j);
            }
        }
    }

    /// Mean scene level that pixel `(i, j)` sees during 0-based capture `k`.
    #[inline]
    fn level(&self, k: usize, i: usize, j: usize) -> f64 {
        if self.substeps == 1 {
            return self.level_at(k, i, j);
        }
        let sum: f64 = (k * self.substeps..(k + 1) * self.substeps)
            .map(|s| self.level_at(s, i, j))
            .sum();
        sum / self.substeps as f64
    }
}

/// Integrates and reads the sensor: the stack in electrons after CDS, shape
/// `(N + 1, rows, cols)`, frame 0 all zeros. Steps 1 to 5 of the module docs.
/// The reference that [`read_out`] must match to the bit (it holds the
/// whole stack in f64, and then [`digitize`] a copy in f32).
#[cfg(test)]
pub(crate) fn integrate(
    exp: &Exposure<'_>,
    cfg: &SensorConfig,
    maps: &PixelMaps,
    progress: &dyn Progress,
) -> Result<Array3<f64>> {
    let n = cfg.captures;
    let (rows, cols) = (exp.rows, exp.cols);
    let e_per_level = cfg.electrons_per_level();
    let dark = cfg.dark_electrons();
    let max_level = exp.max_level();
    let max_response = maps
        .response()
        .map_or(1.0, |g| g.iter().fold(1.0f64, |m, &v| m.max(f64::from(v))));
    let max_mu = max_level * e_per_level * max_response + dark;
    if max_mu >= Poisson::<f64>::MAX_LAMBDA {
        return Err(Error::param(
            "photons-per-level",
            format!(
                "a mean of {max_mu:e} electrons per capture is beyond the Poisson sampler's {:e}; lower photons-per-level, qe or dark-current",
                Poisson::<f64>::MAX_LAMBDA
            ),
        ));
    }
    let sigma = cfg.read_noise_e;
    let noise = cfg.noise;
    let nondestructive = cfg.mode == ReadMode::Nondestructive;
    let clip = |s: f64| cfg.full_well_e.map_or(s, |fw| s.min(fw));

    let mut data = Array3::<f64>::zeros((n + 1, rows, cols));
    let mut well = Array2::<f64>::zeros((rows, cols));
    let mut reset = Array2::<f64>::zeros((rows, cols));
    if noise && nondestructive {
        reset
            .axis_iter_mut(Axis(0))
            .into_par_iter()
            .enumerate()
            .for_each(|(i, mut row)| {
                let mut rng = stream(cfg.seed, 0, i);
                for v in row.iter_mut() {
                    let z: f64 = rng.sample(StandardNormal);
                    *v = sigma * z;
                }
            });
    }
    // The dark offset is in every read, the reset read included, so CDS
    // cancels it in non-destructive reads (crate::pixel_maps).
    let offset = maps.dark_offset_e();
    if nondestructive && let Some(o) = offset {
        reset.zip_mut_with(&o, |v, &o| *v += f64::from(o));
    }
    progress.start("simulating", n as u64);
    for k in 1..=n {
        let mut frame = data.index_axis_mut(Axis(0), k);
        frame
            .axis_iter_mut(Axis(0))
            .into_par_iter()
            .zip(well.axis_iter_mut(Axis(0)))
            .zip(reset.axis_iter(Axis(0)))
            .enumerate()
            .for_each(|(i, ((mut out, mut well_row), reset_row))| {
                let mut rng = noise.then(|| stream(cfg.seed, k, i));
                for j in 0..cols {
                    let photo = exp.level(k - 1, i, j) * e_per_level;
                    let mu = match maps.response() {
                        Some(g) => photo * f64::from(g[[i, j]]) + dark,
                        None => photo + dark,
                    };
                    let o = offset.map_or(0.0, |o| f64::from(o[[i, j]]));
                    let (x, v) = match rng.as_mut() {
                        Some(rng) => {
                            let x = poisson(rng, mu);
                            let z: f64 = rng.sample(StandardNormal);
                            (x, sigma * z)
                        }
                        None => (mu, 0.0),
                    };
                    out[j] = if nondestructive {
                        let s = clip(well_row[j] + x);
                        well_row[j] = s;
                        if offset.is_some() {
                            (s + o + v) - reset_row[j]
                        } else {
                            (s + v) - reset_row[j]
                        }
                    } else if offset.is_some() {
                        clip(x) + o + v
                    } else {
                        clip(x) + v
                    };
                }
            });
        progress.inc(1);
    }
    progress.finish();
    Ok(data)
}

/// What [`read_out`] needs of the sensor for one row, fixed for the stack.
struct RowModel<'a, 'e> {
    exp: &'a Exposure<'e>,
    cfg: &'a SensorConfig,
    maps: &'a PixelMaps,
    e_per_level: f64,
    dark: f64,
}

impl RowModel<'_, '_> {
    /// The charges (electrons, after CDS) of every read `1..=N` of sensor
    /// row `i`: `out[(k - 1) * cols + j]` for read `k`, column `j`; `well`
    /// and `reset` are scratch of `cols` values. The same arithmetic, and
    /// the same random streams (one per capture and row), as
    /// [`integrate`]'s, a row at a time instead of a frame at a time.
    fn charges(&self, i: usize, scratch: &mut RowScratch) {
        let RowScratch {
            charges: out,
            well,
            reset,
            levels,
        } = scratch;
        let (cfg, exp) = (self.cfg, self.exp);
        let (n, cols) = (cfg.captures, exp.cols);
        let sigma = cfg.read_noise_e;
        let nondestructive = cfg.mode == ReadMode::Nondestructive;
        let clip = |s: f64| cfg.full_well_e.map_or(s, |fw| s.min(fw));
        let offset = self.maps.dark_offset_e();
        let response = self.maps.response();
        well.fill(0.0);
        reset.fill(0.0);
        if cfg.noise && nondestructive {
            let mut rng = stream(cfg.seed, 0, i);
            for v in reset.iter_mut() {
                let z: f64 = rng.sample(StandardNormal);
                *v = sigma * z;
            }
        }
        if nondestructive && let Some(o) = offset {
            for (v, &o) in reset.iter_mut().zip(o.row(i)) {
                *v += f64::from(o);
            }
        }
        let mut sampler = PoissonCache::new();
        for k in 1..=n {
            let mut rng = cfg.noise.then(|| stream(cfg.seed, k, i));
            let row = &mut out[(k - 1) * cols..k * cols];
            exp.row_levels(k - 1, i, levels);
            for j in 0..cols {
                let photo = levels[j] * self.e_per_level;
                let mu = match response {
                    Some(g) => photo * f64::from(g[[i, j]]) + self.dark,
                    None => photo + self.dark,
                };
                let o = offset.map_or(0.0, |o| f64::from(o[[i, j]]));
                let (x, v) = match rng.as_mut() {
                    Some(rng) => {
                        let x = sampler.sample(rng, mu);
                        let z: f64 = rng.sample(StandardNormal);
                        (x, sigma * z)
                    }
                    None => (mu, 0.0),
                };
                row[j] = if nondestructive {
                    let s = clip(well[j] + x);
                    well[j] = s;
                    if offset.is_some() {
                        (s + o + v) - reset[j]
                    } else {
                        (s + v) - reset[j]
                    }
                } else if offset.is_some() {
                    clip(x) + o + v
                } else {
                    clip(x) + v
                };
            }
        }
    }
}

/// One thread's scratch for [`RowModel::charges`]: the row's charges of
/// every read (`N * cols`), and `cols` each of well, reset read and levels.
struct RowScratch {
    charges: Vec<f64>,
    well: Vec<f64>,
    reset: Vec<f64>,
    levels: Vec<f64>,
}

impl RowScratch {
    fn new(captures: usize, cols: usize) -> Self {
        RowScratch {
            charges: vec![0.0; captures * cols],
            well: vec![0.0; cols],
            reset: vec![0.0; cols],
            levels: vec![0.0; cols],
        }
    }
}

/// How [`read_out`] turns a charge (electrons) into the stored value.
#[derive(Clone, Copy)]
enum Adc {
    /// No ADC: the charge as f32.
    None,
    /// The paper's automatic gain: `floor(max_code * q / max_q)`.
    Auto { max_code: f64, max_q: f64 },
    /// A fixed gain: `floor(q / e_per_dv)` clipped to the codes.
    Fixed { max_code: f64, e_per_dv: f64 },
}

impl Adc {
    #[inline]
    fn code(self, q: f64) -> f32 {
        match self {
            Adc::None => q as f32,
            Adc::Auto { max_code, max_q } => ((max_code * q) / max_q).floor() as f32,
            Adc::Fixed { max_code, e_per_dv } => (q / e_per_dv).floor().clamp(0.0, max_code) as f32,
        }
    }
}

/// Integrates, reads and digitizes the sensor (steps 1 to 6 of the module
/// docs) straight into the stack's f32 frames, rows in parallel, each row's
/// reads in a scratch of one row per thread: memory is the stack and a few
/// rows. The same values, to the bit, as [`digitize`] of [`integrate`]
/// (the same arithmetic on the same random streams, which belong to a
/// capture and a row, so the order rows are done in does not matter).
///
/// The automatic gain needs the largest charge of the stack before any
/// code: its rows are read twice, once for that maximum and once for the
/// codes (the same draws both times), instead of holding the stack in f64.
pub(crate) fn read_out(
    exp: &Exposure<'_>,
    cfg: &SensorConfig,
    maps: &PixelMaps,
    progress: &dyn Progress,
) -> Result<Digitized> {
    let n = cfg.captures;
    let (rows, cols) = (exp.rows, exp.cols);
    let e_per_level = cfg.electrons_per_level();
    let dark = cfg.dark_electrons();
    let max_level = exp.max_level();
    let max_response = maps
        .response()
        .map_or(1.0, |g| g.iter().fold(1.0f64, |m, &v| m.max(f64::from(v))));
    let max_mu = max_level * e_per_level * max_response + dark;
    if max_mu >= Poisson::<f64>::MAX_LAMBDA {
        return Err(Error::param(
            "photons-per-level",
            format!(
                "a mean of {max_mu:e} electrons per capture is beyond the Poisson sampler's {:e}; lower photons-per-level, qe or dark-current",
                Poisson::<f64>::MAX_LAMBDA
            ),
        ));
    }
    let model = RowModel {
        exp,
        cfg,
        maps,
        e_per_level,
        dark,
    };
    let scratch = || RowScratch::new(n, cols);
    let (adc, units, gain, bits, rounding, clips) = match cfg.adc_bits {
        None => (
            Adc::None,
            Units::Electrons,
            1.0,
            None,
            AdcRounding::Round,
            true,
        ),
        Some(bits) => {
            let max_code = ((1u64 << bits) - 1) as f64;
            match cfg.adc_gain {
                AdcGain::Fixed { e_per_dv } => (
                    Adc::Fixed { max_code, e_per_dv },
                    Units::Dv,
                    e_per_dv,
                    Some(bits),
                    AdcRounding::Floor,
                    true,
                ),
                AdcGain::Auto => {
                    progress.start("simulating", 2 * rows as u64);
                    // frame 0 (all zeros) is part of the maximum, as in digitize
                    let max_q = (0..rows)
                        .into_par_iter()
                        .map_init(scratch, |scratch, i| {
                            model.charges(i, scratch);
                            progress.inc(1);
                            scratch
                                .charges
                                .iter()
                                .copied()
                                .fold(f64::NEG_INFINITY, f64::max)
                        })
                        .collect::<Vec<f64>>()
                        .into_iter()
                        .fold(0.0f64, f64::max);
                    if max_q.is_nan() || max_q <= 0.0 {
                        return Err(Error::param(
                            "adc-gain",
                            format!(
                                "auto gain needs some positive charge, but the largest read is {max_q} electrons (a black scene without noise?); valid: a fixed gain in electrons per DV, or --no-adc"
                            ),
                        ));
                    }
                    (
                        Adc::Auto { max_code, max_q },
                        Units::Dv,
                        max_q / max_code,
                        Some(bits),
                        AdcRounding::Floor,
                        false,
                    )
                }
            }
        }
    };
    let mut data = Array3::<f32>::zeros((n + 1, rows, cols));
    if !matches!(adc, Adc::Auto { .. }) {
        progress.start("simulating", rows as u64);
    }
    {
        // frames 1..=N, one row of each at a time
        let mut reads = data.slice_mut(ndarray::s![1.., .., ..]);
        reads
            .axis_iter_mut(Axis(1))
            .into_par_iter()
            .enumerate()
            .for_each_init(scratch, |scratch, (i, mut out)| {
                model.charges(i, scratch);
                let q = &scratch.charges;
                for (mut read, charges) in out.axis_iter_mut(Axis(0)).zip(q.chunks_exact(cols)) {
                    for (o, &c) in read.iter_mut().zip(charges) {
                        *o = adc.code(c);
                    }
                }
                progress.inc(1);
            });
    }
    progress.finish();
    Ok(Digitized {
        data,
        units,
        gain_e_per_dv: gain,
        adc_bits: bits,
        rounding,
        clips,
    })
}

/// The digitized stack and how it was digitized.
pub(crate) struct Digitized {
    pub data: Array3<f32>,
    pub units: Units,
    pub gain_e_per_dv: f64,
    pub adc_bits: Option<u32>,
    pub rounding: AdcRounding,
    pub clips: bool,
}

/// Step 6: the ADC (or none), see [`AdcGain`]; the reference for
/// [`read_out`], which digitizes each row as it is read.
#[cfg(test)]
pub(crate) fn digitize(q: Array3<f64>, cfg: &SensorConfig) -> Result<Digitized> {
    let Some(bits) = cfg.adc_bits else {
        return Ok(Digitized {
            data: q.mapv(|v| v as f32),
            units: Units::Electrons,
            gain_e_per_dv: 1.0,
            adc_bits: None,
            rounding: AdcRounding::Round,
            clips: true,
        });
    };
    let max_code = ((1u64 << bits) - 1) as f64;
    let (data, gain, clips) = match cfg.adc_gain {
        AdcGain::Auto => {
            let max_q = q.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            if max_q.is_nan() || max_q <= 0.0 {
                return Err(Error::param(
                    "adc-gain",
                    format!(
                        "auto gain needs some positive charge, but the largest read is {max_q} electrons (a black scene without noise?); valid: a fixed gain in electrons per DV, or --no-adc"
                    ),
                ));
            }
            // The paper's floor(255*Q/max(Q(:))), in its order of operations.
            let data = q.mapv(|v| ((max_code * v) / max_q).floor() as f32);
            (data, max_q / max_code, false)
        }
        AdcGain::Fixed { e_per_dv } => {
            let data = q.mapv(|v| (v / e_per_dv).floor().clamp(0.0, max_code) as f32);
            (data, e_per_dv, true)
        }
    };
    Ok(Digitized {
        data,
        units: Units::Dv,
        gain_e_per_dv: gain,
        adc_bits: Some(bits),
        rounding: AdcRounding::Floor,
        clips,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The row-at-a-time read-out gives the stack of the frame-at-a-time
    /// reference (integrate, then digitize), to the bit, for every ADC,
    /// read mode, motion kind and pixel map, on any number of threads.
    #[test]
    fn read_out_matches_integrate_then_digitize_to_the_bit() {
        use crate::progress::NoProgress;
        use crate::simulate::motion::SampledMotion;
        let scene = Array2::from_shape_fn((40, 50), |(r, c)| ((r * 7 + c * 13) % 97) as f64 * 2.5);
        // (motion, sub-steps): a translation samples rows at once without them
        let shift = |steps: usize, a: f64, b: f64| {
            SampledMotion::Global((0..steps).map(|s| [a * s as f64, b * s as f64]).collect())
        };
        let motions = [
            (shift(12, 0.3, -0.45), 2),
            (shift(6, 0.3, -0.45), 1),
            (shift(6, 1.0, -2.0), 1),
            (
                SampledMotion::Rotation((0..12).map(|s| 0.01 * s as f64).collect()),
                2,
            ),
        ];
        let maps = FixedPatternConfig {
            prnu_pct: 2.0,
            dsnu_e: 3.0,
            seed: 5,
        }
        .draw(20, 30)
        .unwrap();
        let mut case = 0;
        for (motion, substeps) in &motions {
            for (adc_bits, adc_gain) in [
                (Some(8), AdcGain::Auto),
                (Some(12), AdcGain::Fixed { e_per_dv: 3.7 }),
                (None, AdcGain::Auto),
            ] {
                for mode in [ReadMode::Nondestructive, ReadMode::Destructive] {
                    for (noise, full_well_e) in [(true, None), (true, Some(900.0)), (false, None)] {
                        for with_maps in [false, true] {
                            case += 1;
                            let cfg = SensorConfig {
                                captures: 6,
                                substeps: *substeps,
                                adc_bits,
                                adc_gain,
                                mode,
                                noise,
                                full_well_e,
                                dark_current_e_per_s: 40.0,
                                seed: case,
                                ..SensorConfig::default()
                            };
                            let m = if with_maps {
                                maps.clone()
                            } else {
                                PixelMaps::none()
                            };
                            let exp = Exposure {
                                scene: scene.view(),
                                frames: &[],
                                origin: [5.0, 7.0],
                                rows: 20,
                                cols: 30,
                                motion,
                                substeps: *substeps,
                                colour: None,
                            };
                            let want =
                                digitize(integrate(&exp, &cfg, &m, &NoProgress).unwrap(), &cfg)
                                    .unwrap();
                            for threads in [1, 3] {
                                let pool = rayon::ThreadPoolBuilder::new()
                                    .num_threads(threads)
                                    .build()
                                    .unwrap();
                                let got = pool
                                    .install(|| read_out(&exp, &cfg, &m, &NoProgress))
                                    .unwrap();
                                let bits = |a: &Array3<f32>| {
                                    a.iter().map(|v| v.to_bits()).collect::<Vec<_>>()
                                };
                                assert!(
                                    bits(&got.data) == bits(&want.data),
                                    "case {case}, {threads} threads"
                                );
                                assert_eq!(
                                    got.gain_e_per_dv.to_bits(),
                                    want.gain_e_per_dv.to_bits()
                                );
                                assert_eq!(
                                    (got.units, got.adc_bits, got.rounding, got.clips),
                                    (want.units, want.adc_bits, want.rounding, want.clips)
                                );
                            }
                        }
                    }
                }
            }
        }
    }

    #[test]
    fn poisson_lambda_zero_is_zero_and_small_lambda_is_unbiased() {
        let mut rng = stream(7, 1, 2);
        assert!((0..1000).all(|_| poisson(&mut rng, 0.0) == 0.0));
        // n = 200000 draws of Poisson(0.3): mean 0.3, sd of the mean
        // sqrt(0.3 / n) = 1.22e-3; 5 sigma = 6.1e-3.
        let n = 200_000;
        let mean = (0..n).map(|_| poisson(&mut rng, 0.3)).sum::<f64>() / n as f64;
        assert!(
            (mean - 0.3).abs() < 5.0 * (0.3f64 / n as f64).sqrt(),
            "{mean}"
        );
        assert!(poisson(&mut rng, f64::INFINITY).is_nan());
    }

    #[test]
    fn streams_differ() {
        let a: u64 = stream(0, 1, 0).random();
        let b: u64 = stream(0, 0, 1).random();
        let c: u64 = stream(1, 1, 0).random();
        assert!(a != b && a != c && b != c);
    }

    #[test]
    fn validate_rejects_bad_fields() {
        assert!(SensorConfig::default().validate().is_ok());
        let d = SensorConfig::default;
        let bad = [
            SensorConfig { captures: 1, ..d() },
            SensorConfig { tau_s: 0.0, ..d() },
            SensorConfig { qe: 1.5, ..d() },
            SensorConfig {
                read_noise_e: -1.0,
                ..d()
            },
            SensorConfig {
                photons_per_level: f64::NAN,
                ..d()
            },
            SensorConfig {
                dark_current_e_per_s: -1.0,
                ..d()
            },
            SensorConfig {
                full_well_e: Some(0.0),
                ..d()
            },
            SensorConfig {
                adc_bits: Some(0),
                ..d()
            },
            SensorConfig {
                adc_bits: Some(25),
                ..d()
            },
            SensorConfig {
                adc_gain: AdcGain::Fixed { e_per_dv: 0.0 },
                ..d()
            },
            SensorConfig { substeps: 0, ..d() },
        ];
        for b in bad {
            assert!(
                matches!(b.validate(), Err(Error::InvalidParameter { .. })),
                "{b:?}"
            );
        }
    }

    #[test]
    fn fixed_adc_floors_and_clips_auto_does_not_clip() {
        let q = Array3::from_shape_vec((1, 1, 5), vec![-30.0, 0.0, 9.9, 10.0, 1e6]).unwrap();
        let cfg = SensorConfig {
            adc_bits: Some(4),
            adc_gain: AdcGain::Fixed { e_per_dv: 10.0 },
            ..SensorConfig::default()
        };
        let d = digitize(q.clone(), &cfg).unwrap();
        assert_eq!(d.data.as_slice().unwrap(), &[0.0, 0.0, 0.0, 1.0, 15.0]);
        assert!(d.clips);
        let auto = SensorConfig {
            adc_bits: Some(8),
            ..SensorConfig::default()
        };
        let d = digitize(q.clone(), &auto).unwrap();
        assert_eq!(d.data.as_slice().unwrap(), &[-1.0, 0.0, 0.0, 0.0, 255.0]);
        assert_eq!(d.gain_e_per_dv, 1e6 / 255.0);
        assert!(!d.clips);
        assert_eq!(d.rounding, AdcRounding::Floor);
        let zero = Array3::zeros((2, 2, 2));
        assert!(digitize(zero, &auto).is_err());
        let none = SensorConfig {
            adc_bits: None,
            ..SensorConfig::default()
        };
        let d = digitize(q, &none).unwrap();
        assert_eq!(d.units, Units::Electrons);
        assert_eq!(d.data[[0, 0, 2]], 9.9f32);
    }
}
