//! Sensor calibration from the data (DESIGN.md section 4, "a photon-transfer
//! calibration that measures read noise and gain from the data itself"):
//! EMVA 1288's photon-transfer method (release 4.0, section 6) on the reads
//! of the stacks themselves, a scene stack as well as flat and dark series.
//!
//! [`calibrate`] measures, with standard errors:
//!
//! - the conversion gain `gain_e_per_dv` and the read noise `read_noise_e`
//!   from the photon-transfer fit of [`ptc`] (the shot-noise slope over
//!   signal levels, and the read-noise term that the covariance of
//!   non-destructive increments separates at every level);
//! - the dark current `dark_current_e_per_s` from non-destructive dark
//!   series (a scene's dark current cannot be told from its signal);
//! - the full well `full_well_e` from pixels whose ramp flattens during the
//!   exposure (the level they stop at);
//!
//! and says why where a number is `None` ([`Calibration::notes`]);
//! [`maps`] makes the per-pixel response (PRNU) and dark-offset (DSNU) maps
//! from flat and dark series.
//! [`Calibration::apply`] writes the numbers into a sidecar, with a
//! [`CalibrationSummary`] of what was measured; [`report`] draws the
//! photon-transfer plot in an HTML page.
//!
//! # Standard errors
//!
//! Each binned point's error comes from the spread of its pixels' sums
//! (pixels are independent, the terms of one pixel are not); the fit's
//! covariance is the weighted least-squares one, inflated by the reduced
//! chi-square where that exceeds 1 (a model that does not fit every bin
//! says so in its errors); gain and read noise errors follow by the delta
//! method. Measured against Monte Carlo in the tests (`calibrate::tests`).

pub mod maps;
pub mod ptc;
pub mod report;

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::stack::{CaptureStack, ReadMode, StackMeta, Units};
use ptc::{PtcPoint, Statistic, ptc_points};

/// What a stack is to the calibration.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Role {
    /// An exposure of a scene or a flat field: photon transfer.
    Scene,
    /// A dark exposure: photon transfer at low signal, and the dark current.
    Dark,
}

/// Options of [`calibrate`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CalibrateOptions {
    /// Bins of signal level (equal pixel counts).
    pub bins: usize,
    /// Terms beyond this many standard deviations of their bin are dropped
    /// (see [`ptc`]).
    pub trim_sigma: f64,
    /// Estimate the motion of scene stacks (auto motion, with the numbers
    /// of a first fit) and use only terms over which what a pixel sees does
    /// not move ([`MOVED_PX`]).
    pub motion: bool,
}

/// A term is used only where the estimated displacement of its pixel moves
/// less than this (pixels, either axis) over the captures it spans.
pub const MOVED_PX: f32 = 0.1;

impl Default for CalibrateOptions {
    fn default() -> Self {
        CalibrateOptions {
            bins: 24,
            trim_sigma: 4.0,
            motion: true,
        }
    }
}

/// A gain whose relative standard error is above this is not reported: the
/// stacks' signal range does not tell it.
pub const MAX_GAIN_REL_SE: f64 = 0.25;

/// The numbers a calibration measured, with their standard errors (`None`
/// where the input cannot tell; [`Calibration::notes`] says why). What the
/// sidecar's `calibration` section records.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CalibrationSummary {
    /// Conversion gain, electrons per DV.
    pub gain_e_per_dv: Option<f64>,
    /// Its standard error.
    pub gain_e_per_dv_se: Option<f64>,
    /// Read noise of one read, electrons rms (without the quantizer's
    /// `step^2 / 12`, which the estimators add).
    pub read_noise_e: Option<f64>,
    /// Its standard error.
    pub read_noise_e_se: Option<f64>,
    /// Dark current, electrons per second.
    pub dark_current_e_per_s: Option<f64>,
    /// Its standard error.
    pub dark_current_e_per_s_se: Option<f64>,
    /// Full well, electrons.
    pub full_well_e: Option<f64>,
    /// Its standard error.
    pub full_well_e_se: Option<f64>,
    /// How the numbers were found.
    pub method: String,
}

/// The photon-transfer fit: `E[T] = 2 a mu + c r` in stored units (see
/// [`ptc`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PtcFit {
    /// `a`: the inverse conversion gain, per stored unit (stored units per
    /// electron).
    pub inverse_gain: f64,
    /// `r`: the variance of one read, stored units squared (analog read
    /// noise plus the quantizer's `step^2 / 12`).
    pub read_var_u2: f64,
    /// Covariance of `(a, r)`.
    pub cov: [[f64; 2]; 2],
    /// Weighted residual sum of squares.
    pub chi2: f64,
    /// Its degrees of freedom (points - 2).
    pub dof: usize,
    /// The quantizer's step in stored units (0 without an ADC).
    pub step_u: f64,
    /// The stored units.
    pub units: Units,
    /// The binned points.
    pub points: Vec<PtcPoint>,
    /// Pixel halves that gave terms, over all stacks, halved.
    pub pixels: u64,
}

/// What [`calibrate`] returns.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Calibration {
    /// The numbers.
    #[serde(flatten)]
    pub summary: CalibrationSummary,
    /// Why a number is `None`, or what to know about one.
    pub notes: Vec<String>,
    /// The photon-transfer fit behind gain and read noise.
    pub fit: PtcFit,
}

/// Calibrates a sensor from stacks of it (their gain and read noise
/// in the sidecar are not used and may be placeholders: see
/// [`crate::io::stack_file::read_stack_uncalibrated`]). All stacks must be
/// in one kind of units with one ADC.
pub fn calibrate(inputs: &[(&CaptureStack, Role)], opts: &CalibrateOptions) -> Result<Calibration> {
    let Some((first, _)) = inputs.first() else {
        return Err(Error::param("stacks", "none given; valid: one or more"));
    };
    if opts.bins < 2 || !(opts.trim_sigma.is_finite() && opts.trim_sigma >= 1.0) {
        return Err(Error::param(
            "calibrate",
            format!(
                "bins {} and trim sigma {}; valid: at least 2 bins, a trim of at least 1 sigma",
                opts.bins, opts.trim_sigma
            ),
        ));
    }
    let meta0 = first.meta();
    for (s, _) in inputs {
        let m = s.meta();
        if m.units != meta0.units || m.adc_bits != meta0.adc_bits {
            return Err(Error::param(
                "stacks",
                "stacks in different units or with different ADCs; valid: stacks of one sensor, stored alike",
            ));
        }
    }
    let stacks: Vec<&CaptureStack> = inputs.iter().map(|(s, _)| *s).collect();
    let still: Vec<Option<ndarray::Array3<bool>>> = vec![None; inputs.len()];
    let step_u = match (meta0.adc_bits, meta0.units) {
        (Some(_), Units::Dv) => 1.0,
        _ => 0.0,
    };
    // a first fit, each bin's terms trimmed at its median's scale
    let first = ptc_points(&stacks, &still, None, None, opts.bins, opts.trim_sigma);
    let rough = fit_line(&first.points, step_u, meta0.units, first.pixels)?;
    let mut notes = Vec::new();
    // the well, where ramps flatten at one level: reads within 4 read-noise
    // sd of it are left out of the final fit (a ramp that reaches it late
    // has its last increments cut short)
    let well_u = one_well_u(&first.flat_levels_u).map(|w| {
        let sd = (2.0 * rough.read_var_u2.max(0.0)).sqrt();
        w - crate::stack::SATURATION_MARGIN_SIGMA * sd
    });
    let moving = if opts.motion {
        moving_terms(inputs, &rough, well_u, &mut notes)
    } else {
        still
    };
    // the final fit: terms over a move left out, each term trimmed at the
    // first fit's scale for its own level (a bin of a moving scene mixes
    // levels, and its median's scale would trim the brighter ones)
    let model = (rough.inverse_gain > 0.0 && rough.read_var_u2 > 0.0)
        .then_some((rough.inverse_gain, rough.read_var_u2));
    let data = ptc_points(&stacks, &moving, model, well_u, opts.bins, opts.trim_sigma);
    let fit = fit_line(&data.points, step_u, meta0.units, data.pixels)?;
    let mut summary = CalibrationSummary {
        gain_e_per_dv: None,
        gain_e_per_dv_se: None,
        read_noise_e: None,
        read_noise_e_se: None,
        dark_current_e_per_s: None,
        dark_current_e_per_s_se: None,
        full_well_e: None,
        full_well_e_se: None,
        method: METHOD.to_string(),
    };
    let a = fit.inverse_gain;
    let a_se = fit.cov[0][0].sqrt();
    // electrons per stored unit: measured for DV, 1 by definition for electrons
    let k = match meta0.units {
        Units::Dv if a > 0.0 && a_se / a <= MAX_GAIN_REL_SE => {
            summary.gain_e_per_dv = Some(1.0 / a);
            summary.gain_e_per_dv_se = Some(a_se / (a * a));
            Some((1.0 / a, a_se / a))
        }
        Units::Dv => {
            notes.push(format!(
                "gain: the stacks' signal levels do not tell it (shot-noise slope {a:.4e} +- {a_se:.1e} DV per electron); give stacks with a range of bright and dark pixels, or flat fields at several levels"
            ));
            None
        }
        Units::Electrons => {
            notes.push(format!(
                "gain: the stack is in electrons already; the shot noise says {:.4} +- {:.4} electrons per stored electron (1 if the conversion was right)",
                1.0 / a,
                a_se / (a * a)
            ));
            Some((1.0, 0.0))
        }
    };
    if let Some((k, k_rel)) = k {
        read_noise(&fit, k, k_rel, &mut summary, &mut notes);
        dark_current(inputs, &fit, k, k_rel, &mut summary, &mut notes);
        full_well(
            &data.flat_levels_u,
            meta0,
            k,
            k_rel,
            &mut summary,
            &mut notes,
        );
    } else {
        notes.push("read noise, dark current and full well in electrons need the gain".into());
    }
    if data.clipped_bins > 0 {
        notes.push(format!(
            "{} of {} signal bins were left out: their reads touch the ADC's lowest or top code or the full well (clipped noise)",
            data.clipped_bins, opts.bins
        ));
    }
    let trimmed: u64 = fit.points.iter().map(|p| p.trimmed).sum();
    let terms: u64 = fit.points.iter().map(|p| p.terms).sum();
    if trimmed * 100 > terms {
        notes.push(format!(
            "{trimmed} of {} terms ({:.1}%) were trimmed as outliers (a moving scene, hot pixels): more than a clean exposure's 0.006%",
            terms + trimmed,
            100.0 * trimmed as f64 / (terms + trimmed) as f64
        ));
    }
    Ok(Calibration {
        summary,
        notes,
        fit,
    })
}

/// For each scene stack that moves, where what a pixel sees changes
/// between consecutive captures (`[[k, r, c]]` between captures `k - 1` and
/// `k`), from auto motion run with the first fit's gain and read noise.
fn moving_terms(
    inputs: &[(&CaptureStack, Role)],
    fit: &PtcFit,
    well_u: Option<f64>,
    notes: &mut Vec<String>,
) -> Vec<Option<ndarray::Array3<bool>>> {
    use crate::motion::auto::{AutoMotionOptions, estimate_motion};
    let a = fit.inverse_gain;
    let analog = fit.read_var_u2 - fit.step_u * fit.step_u / 12.0;
    let mut out = vec![None; inputs.len()];
    if !(a > 0.0 && analog > 0.0) {
        notes.push(
            "motion: not estimated (the first fit gives no usable gain and read noise)".into(),
        );
        return out;
    }
    for (i, (stack, role)) in inputs.iter().enumerate() {
        if *role != Role::Scene || stack.rows() < 3 || stack.cols() < 3 {
            continue;
        }
        let mut meta = stack.meta().clone();
        let k = match meta.units {
            Units::Dv => 1.0 / a,
            Units::Electrons => 1.0,
        };
        meta.gain_e_per_dv = if meta.units == Units::Dv {
            k
        } else {
            meta.gain_e_per_dv
        };
        meta.read_noise_e = k * analog.sqrt();
        // saturated reads are not motion
        if let Some(w) = well_u {
            meta.full_well_e = Some(w * k);
        }
        let motion = CaptureStack::from_view(stack.data().view(), meta)
            .and_then(|s| estimate_motion(&s, &AutoMotionOptions::default(), &crate::NoProgress));
        let motion = match motion {
            Ok(m) => m,
            Err(e) => {
                notes.push(format!(
                    "motion: not estimated for stack {} ({e}); every term used",
                    i + 1
                ));
                continue;
            }
        };
        let d = &motion.displacement;
        let (n, rows, cols) = (stack.captures(), stack.rows(), stack.cols());
        let mut changed = ndarray::Array3::<bool>::from_elem((n + 1, rows, cols), false);
        let mut count = 0usize;
        for k in 2..=n {
            for r in 0..rows {
                for c in 0..cols {
                    let moved = (0..2).any(|x| {
                        let step = d[[k - 1, r, c, x]] - d[[k - 2, r, c, x]];
                        step.is_nan() || step.abs() >= MOVED_PX
                    });
                    changed[[k, r, c]] = moved;
                    count += usize::from(moved);
                }
            }
        }
        if count > 0 {
            notes.push(format!(
                "motion: stack {} moves ({:.1}% of capture steps); terms over a move are left out",
                i + 1,
                100.0 * count as f64 / ((n - 1) * rows * cols) as f64
            ));
            out[i] = Some(changed);
        }
    }
    out
}

/// The method, for people reading a sidecar or report.
pub const METHOD: &str = "EMVA 1288 photon transfer on the reads of each exposure: squared differences of consecutive (and every other) non-destructive increments, or of destructive frames, binned by the other half of each pixel's reads, trimmed at 4 sigma and corrected, fitted by weighted least squares to 2 mu / K + c r (K the gain, r the read variance); dark current from dark series, full well from ramps that flatten";

/// The weighted least-squares fit of `(a, r)`.
fn fit_line(points: &[PtcPoint], step_u: f64, units: Units, pixels: u64) -> Result<PtcFit> {
    let usable: Vec<&PtcPoint> = points
        .iter()
        .filter(|p| p.se_u2 > 0.0 && p.se_u2.is_finite())
        .collect();
    if usable.len() < 2 {
        return Err(Error::InvalidStack(
            "too few pixels with usable reads for a photon-transfer fit (need at least 2 signal bins with 10 terms each; is every read saturated?)".into(),
        ));
    }
    let (mut sxx, mut sxy, mut syy, mut bx, mut by) = (0.0, 0.0, 0.0, 0.0, 0.0);
    for p in &usable {
        let w = 1.0 / (p.se_u2 * p.se_u2);
        let (x, y) = (2.0 * p.mean_u, p.statistic.read_coef());
        sxx += w * x * x;
        sxy += w * x * y;
        syy += w * y * y;
        bx += w * x * p.value_u2;
        by += w * y * p.value_u2;
    }
    let det = sxx * syy - sxy * sxy;
    if !(det.is_finite() && det > 0.0) {
        return Err(Error::InvalidStack(
            "the photon-transfer fit is singular: every bin has the same signal and one statistic (destructive frames of one flat level?); give darker and brighter pixels".into(),
        ));
    }
    let inv = [[syy / det, -sxy / det], [-sxy / det, sxx / det]];
    let a = inv[0][0] * bx + inv[0][1] * by;
    let r = inv[1][0] * bx + inv[1][1] * by;
    let chi2: f64 = usable
        .iter()
        .map(|p| {
            let m = 2.0 * a * p.mean_u + p.statistic.read_coef() * r;
            ((p.value_u2 - m) / p.se_u2).powi(2)
        })
        .sum();
    let dof = usable.len() - 2;
    let scale = if dof > 0 {
        (chi2 / dof as f64).max(1.0)
    } else {
        1.0
    };
    let cov = inv.map(|row| row.map(|v| v * scale));
    Ok(PtcFit {
        inverse_gain: a,
        read_var_u2: r,
        cov,
        chi2,
        dof,
        step_u,
        units,
        points: points.to_vec(),
        pixels,
    })
}

/// Read noise in electrons: `sqrt(r - step^2 / 12) / a` (DV), by the delta
/// method on `(a, r)`; `k` electrons per unit with relative error `k_rel`
/// (electron stacks: `k = 1`, exact).
fn read_noise(
    fit: &PtcFit,
    k: f64,
    k_rel: f64,
    summary: &mut CalibrationSummary,
    notes: &mut Vec<String>,
) {
    let analog = fit.read_var_u2 - fit.step_u * fit.step_u / 12.0;
    let r_se = fit.cov[1][1].sqrt();
    if analog <= 0.0 {
        notes.push(format!(
            "read noise: the read variance {:.4} +- {:.4} units^2 is not above the quantizer's {:.4}: below one step, reported as 0",
            fit.read_var_u2,
            r_se,
            fit.step_u * fit.step_u / 12.0
        ));
        summary.read_noise_e = Some(0.0);
        summary.read_noise_e_se = Some(k * r_se.sqrt());
        return;
    }
    let sigma_u = analog.sqrt();
    let sigma_e = k * sigma_u;
    // d sigma_e = sigma_e (dk / k) + k d r / (2 sigma_u); dk/k = -da/a
    let (a, cov) = (fit.inverse_gain, fit.cov);
    let var = if fit.units == Units::Dv {
        let ga = -sigma_e / a;
        let gr = k / (2.0 * sigma_u);
        ga * ga * cov[0][0] + 2.0 * ga * gr * cov[0][1] + gr * gr * cov[1][1]
    } else {
        let gr = k / (2.0 * sigma_u);
        gr * gr * cov[1][1] + (sigma_e * k_rel).powi(2)
    };
    summary.read_noise_e = Some(sigma_e);
    summary.read_noise_e_se = Some(var.max(0.0).sqrt());
}

/// Dark current from the non-destructive dark series: the mean increment
/// (reads 2..=N) over their pixels, in electrons per second.
fn dark_current(
    inputs: &[(&CaptureStack, Role)],
    _fit: &PtcFit,
    k: f64,
    k_rel: f64,
    summary: &mut CalibrationSummary,
    notes: &mut Vec<String>,
) {
    let darks: Vec<&CaptureStack> = inputs
        .iter()
        .filter(|(_, r)| *r == Role::Dark)
        .map(|(s, _)| *s)
        .collect();
    if darks.is_empty() {
        notes.push("dark current: no dark series given (a scene's dark current cannot be told from its signal)".into());
        return;
    }
    if darks.iter().any(|s| s.meta().mode == ReadMode::Destructive) {
        notes.push("dark current: destructive dark frames hold the dark offset as well as the dark charge, which one exposure time cannot tell apart; give non-destructive dark ramps".into());
        return;
    }
    // per pixel: mean increment per second, in electrons
    let mut rates = Vec::new();
    for s in &darks {
        let (n, rows, cols) = (s.captures(), s.rows(), s.cols());
        let data = s.data();
        let tau = s.meta().tau_s;
        for r in 0..rows {
            for c in 0..cols {
                let q = f64::from(data[[n, r, c]]) - f64::from(data[[1, r, c]]);
                rates.push(q * k / ((n - 1) as f64 * tau));
            }
        }
    }
    let m = rates.len() as f64;
    let mean = rates.iter().sum::<f64>() / m;
    let var = rates.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (m - 1.0).max(1.0);
    summary.dark_current_e_per_s = Some(mean.max(0.0));
    summary.dark_current_e_per_s_se = Some(((var / m) + (mean * k_rel).powi(2)).sqrt());
    if mean < 0.0 {
        notes.push(format!(
            "dark current: the dark series' mean increment is {mean:.3e} e-/s, below 0 (within its error, 0 is reported)"
        ));
    }
}

/// The median and robust sd (1.4826 MAD) of `v`.
fn median_and_spread(v: &[f64]) -> (f64, f64) {
    let mut v = v.to_vec();
    v.sort_by(f64::total_cmp);
    let median = v[v.len() / 2];
    let mut d: Vec<f64> = v.iter().map(|x| (x - median).abs()).collect();
    d.sort_by(f64::total_cmp);
    (median, d[d.len() / 2] * 1.4826)
}

/// The level at which ramps flatten, when enough do and they agree on one
/// (stored units, after CDS).
fn one_well_u(levels: &[f64]) -> Option<f64> {
    if levels.len() < FULL_WELL_MIN_PIXELS {
        return None;
    }
    let (median, spread) = median_and_spread(levels);
    (spread <= MAX_FULL_WELL_SPREAD * median.abs()).then_some(median)
}

/// The fewest flattening ramps that give a full well.
pub const FULL_WELL_MIN_PIXELS: usize = 5;

/// The largest relative spread (robust sd over median) of the levels at
/// which ramps flatten that is taken as one full well.
pub const MAX_FULL_WELL_SPREAD: f64 = 0.05;

/// Full well from the pixels whose ramps flatten: the median of their last
/// reads, in electrons (the quantizer's floor offset added back).
fn full_well(
    flat_levels_u: &[f64],
    meta: &StackMeta,
    k: f64,
    k_rel: f64,
    summary: &mut CalibrationSummary,
    notes: &mut Vec<String>,
) {
    if flat_levels_u.len() < FULL_WELL_MIN_PIXELS {
        notes.push(format!(
            "full well: {} pixels fill their well during the exposure (need {FULL_WELL_MIN_PIXELS}); give a stack with saturated pixels",
            flat_levels_u.len()
        ));
        return;
    }
    let v = flat_levels_u;
    let (median, mad) = median_and_spread(v);
    let floor = match (meta.adc_bits, meta.adc_rounding, meta.units) {
        (Some(_), crate::stack::AdcRounding::Floor, Units::Dv) => 0.5,
        _ => 0.0,
    };
    // one well: the levels agree (a moving scene's patches that go dark
    // flatten too, at every level)
    if mad > MAX_FULL_WELL_SPREAD * median.abs() {
        notes.push(format!(
            "full well: {} ramps flatten but at levels spread by {:.1}% (more than {:.0}%): not one well (a scene that goes dark?); null",
            v.len(),
            100.0 * mad / median.abs().max(1e-300),
            100.0 * MAX_FULL_WELL_SPREAD
        ));
        return;
    }
    let fw = (median + floor) * k;
    // the median's error: 1.2533 sd / sqrt(n)
    let se_u = 1.2533 * mad / (v.len() as f64).sqrt();
    summary.full_well_e = Some(fw);
    summary.full_well_e_se = Some(((se_u * k).powi(2) + (fw * k_rel).powi(2)).sqrt());
    notes.push(format!(
        "full well: from {} pixels whose ramp flattens (their last reads; spread {:.1} e- across pixels)",
        v.len(),
        mad * k
    ));
}

impl Calibration {
    /// Writes the measured numbers into `meta`: gain and read noise where
    /// measured; dark current and full well where measured and the sidecar
    /// has none (or `overwrite`); and the [`CalibrationSummary`]. With
    /// `overwrite` false a number the sidecar gives (not in `missing`) is
    /// kept. Returns the fields written.
    pub fn apply(
        &self,
        meta: &mut StackMeta,
        missing: &[&str],
        overwrite: bool,
    ) -> Vec<&'static str> {
        let s = &self.summary;
        let mut written = Vec::new();
        let may = |field: &str| overwrite || missing.contains(&field);
        if let Some(g) = s.gain_e_per_dv
            && may("gain_e_per_dv")
        {
            meta.gain_e_per_dv = g;
            written.push("gain_e_per_dv");
        }
        if let Some(r) = s.read_noise_e
            && may("read_noise_e")
        {
            meta.read_noise_e = r;
            written.push("read_noise_e");
        }
        if let Some(d) = s.dark_current_e_per_s
            && (overwrite || meta.dark_current_e_per_s == 0.0)
        {
            meta.dark_current_e_per_s = d;
            written.push("dark_current_e_per_s");
        }
        if let Some(fw) = s.full_well_e
            && (overwrite || meta.full_well_e.is_none())
        {
            meta.full_well_e = Some(fw);
            written.push("full_well_e");
        }
        meta.calibration = Some(s.clone());
        written
    }

    /// The points of one statistic, for plots.
    pub fn points_of(&self, statistic: Statistic) -> impl Iterator<Item = &PtcPoint> {
        self.fit
            .points
            .iter()
            .filter(move |p| p.statistic == statistic)
    }
}

#[cfg(test)]
mod tests;
