//! The photon-transfer statistics of a stack (EMVA 1288 section 6, on the
//! reads of one exposure instead of pairs of images).
//!
//! # Statistics
//!
//! In stored units `u` (DV, or electrons), a pixel of mean charge `mu` per
//! capture (photo and dark electrons, in `u`) has increments `d_k = Q_k -
//! Q_(k-1)` with `Var(d_k) = a mu + 2 r` and `Cov(d_k, d_(k+1)) = -r`, where
//! `a = 1 / K` is the inverse of the conversion gain `K` (electrons per `u`)
//! and `r` the variance of one read in `u^2` (analog read noise plus the
//! quantizer's `step^2 / 12`). Differences of increments remove the pixel's
//! mean (and any offset):
//!
//! ```text
//! adjacent  (d_(k+1) - d_k)^2   mean 2 a mu + 6 r
//! lag-2     (d_(k+2) - d_k)^2   mean 2 a mu + 4 r      (non-destructive)
//! frames    (F_(k+1) - F_k)^2   mean 2 a mu + 2 r      (destructive: independent frames)
//! ```
//!
//! so one non-destructive exposure tells the read noise from the shot noise
//! at every signal level (the two statistics differ by `2 r`), and the slope
//! over signal levels gives the gain: a weighted least-squares fit of `(a, r)`
//! to the binned means.
//!
//! # Binning without a bias
//!
//! Binning pixels by their own estimated mean and regressing on it is the
//! errors-in-variables trap (a flat field binned by its noise has no slope).
//! Each pixel's reads are split in two halves that share no read; the terms
//! of one half go to the bin that the *other* half's mean picks, and the bin's
//! `mu` is the mean of the terms' own half. The bin choice is then independent
//! of the terms' noise, and since the mean of each statistic is linear in
//! `mu`, the bin means obey the same line exactly: `E[T | bin] = 2 a E[mu |
//! bin] + c r`. A moving scene changes `mu` between the halves; that changes
//! which bin a pixel lands in, not the line.
//!
//! # Robustness: trimming
//!
//! A change of what a pixel sees (a moving edge) puts a large difference into
//! one term. Terms beyond [`super::CalibrateOptions::trim_sigma`] standard
//! deviations of their bin (the scale from the bin's median, `median(x^2) =
//! 0.4549 sigma^2` for a normal `x`) are dropped, and the trimmed mean is
//! divided by its expectation for a normal `x`, `1 - 2 c phi(c) / (2 Phi(c) -
//! 1)` (0.9989 at `c = 4`), so clean data stay unbiased. Reads at the ADC's
//! top code (when it clips) and pixels whose ramp flattens (a full well) are
//! left out.

use ndarray::Array3;
use rayon::prelude::*;

use crate::stack::{CaptureStack, ReadMode, Units};

/// Which difference statistic a term is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Statistic {
    /// `(d_(k+1) - d_k)^2` of non-destructive increments: `2 a mu + 6 r`.
    Adjacent,
    /// `(d_(k+2) - d_k)^2` of non-destructive increments: `2 a mu + 4 r`.
    Lag2,
    /// `(F_(k+1) - F_k)^2` of destructive frames: `2 a mu + 2 r`.
    Frames,
}

impl Statistic {
    /// The coefficient of `r` in the statistic's mean.
    pub fn read_coef(self) -> f64 {
        match self {
            Statistic::Adjacent => 6.0,
            Statistic::Lag2 => 4.0,
            Statistic::Frames => 2.0,
        }
    }

    const ALL: [Statistic; 3] = [Statistic::Adjacent, Statistic::Lag2, Statistic::Frames];

    fn index(self) -> usize {
        match self {
            Statistic::Adjacent => 0,
            Statistic::Lag2 => 1,
            Statistic::Frames => 2,
        }
    }
}

/// One binned point of the photon-transfer curve.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct PtcPoint {
    /// The statistic.
    pub statistic: Statistic,
    /// Mean charge per capture of the bin's terms, stored units.
    pub mean_u: f64,
    /// The statistic's trimmed and corrected mean, stored units squared.
    pub value_u2: f64,
    /// Its standard error (pixels are independent; the terms of one pixel
    /// are not, so the error is from the spread of the pixels' sums).
    pub se_u2: f64,
    /// Terms used.
    pub terms: u64,
    /// Terms dropped by the trimming.
    pub trimmed: u64,
}

/// The sums of one half of one pixel.
#[derive(Debug, Clone, Copy, Default)]
struct Half {
    mean: f64,
    values: usize,
    /// A read of the half is at an ADC clip (top code, or a floor).
    clipped: bool,
}

/// The accumulators of one (bin, statistic).
#[derive(Debug, Clone, Copy, Default)]
struct Acc {
    n: f64,
    s: f64,
    s2: f64,
    sn: f64,
    n2: f64,
    mu_n: f64,
    trimmed: u64,
}

impl Acc {
    /// One pixel half's kept terms: their sum `s`, count `n`, the sum of
    /// their local means `mu_sum`, and how many were trimmed.
    fn add_pixel(&mut self, s: f64, n: f64, mu_sum: f64, trimmed: u64) {
        self.n += n;
        self.s += s;
        self.s2 += s * s;
        self.sn += s * n;
        self.n2 += n * n;
        self.mu_n += mu_sum;
        self.trimmed += trimmed;
    }
}

/// A stack's usable series per pixel: the increments (non-destructive,
/// reads 2..=N: the first increment holds the reset read and, after CDS,
/// no quantizer of its own) or frames (destructive), in stored units, cut
/// at the first read at the ADC's top code (non-destructive) or without
/// such frames (destructive).
pub(crate) struct Series<'a, 'b> {
    stack: &'a CaptureStack<'b>,
    /// `changed[[k, r, c]]`: what pixel `(r, c)` sees changes between
    /// captures `k - 1` and `k` (from a motion estimate); none: a still scene.
    changed: Option<&'a Array3<bool>>,
    top_code_u: Option<f64>,
    /// The lowest code, where the ADC clips there: a clipping ADC whose
    /// stack holds no value below its lowest one, some at it (noise below
    /// zero clipped, as a camera without a pedestal gives it).
    floor_code_u: Option<f64>,
    /// Reads at or above this charge (stored units, after CDS) may be at
    /// the full well: a non-destructive read there counts as clipped.
    well_u: Option<f64>,
    /// Stored-units offset to add to a destructive frame (quantizer floor,
    /// dark-offset map).
    floor_u: f64,
}

impl<'a, 'b> Series<'a, 'b> {
    /// Whether the pixel's last read is at the ADC's top code (a ramp that
    /// flattens there is clipped by the ADC, not by its well).
    fn ends_at_top_code(&self, r: usize, c: usize) -> bool {
        let n = self.stack.captures();
        self.top_code_u
            .is_some_and(|t| f64::from(self.stack.data()[[n, r, c]]) >= t)
    }

    pub(crate) fn new(stack: &'a CaptureStack<'b>, changed: Option<&'a Array3<bool>>) -> Self {
        let meta = stack.meta();
        // The top code in stored units: DV stacks need no gain for it.
        let top_code_u = match (meta.adc_bits, meta.adc_clips, meta.units) {
            (Some(bits), true, Units::Dv) => Some(((1u64 << bits) - 1) as f64),
            _ => None,
        };
        let floor_u = match (meta.adc_bits, meta.adc_rounding, meta.units) {
            (Some(_), crate::stack::AdcRounding::Floor, Units::Dv) => 0.5,
            _ => 0.0,
        };
        let floor_code_u = if top_code_u.is_some() {
            let data = stack.data();
            let (frames, _, _) = data.dim();
            let low = data
                .slice(ndarray::s![1..frames, .., ..])
                .iter()
                .fold(f32::INFINITY, |m, &v| m.min(v));
            (low >= 0.0 && low.is_finite()).then_some(f64::from(low))
        } else {
            None
        };
        Series {
            stack,
            changed,
            top_code_u,
            floor_code_u,
            well_u: None,
            floor_u,
        }
    }

    fn destructive(&self) -> bool {
        self.stack.meta().mode == ReadMode::Destructive
    }

    /// The mean of a pixel's last three reads after CDS, stored units.
    fn last_reads_mean(&self, r: usize, c: usize) -> f64 {
        let data = self.stack.data();
        let n = self.stack.captures();
        let base = if self.stack.meta().cds_applied {
            0.0
        } else {
            f64::from(data[[0, r, c]])
        };
        (n - 2..=n)
            .map(|k| f64::from(data[[k, r, c]]) - base)
            .sum::<f64>()
            / 3.0
    }

    /// The pixel's values into `px.values`, whether each touches an ADC clip
    /// into `px.clipped` and whether what the pixel sees changed since the
    /// previous value into `px.changed`.
    fn pixel(&self, r: usize, c: usize, px: &mut PixelSeries) {
        let PixelSeries {
            values: out,
            clipped,
            changed,
        } = px;
        out.clear();
        clipped.clear();
        changed.clear();
        let moved = |k: usize| self.changed.is_some_and(|m| m[[k, r, c]]);
        let data = self.stack.data();
        let n = self.stack.captures();
        let meta = self.stack.meta();
        let base = if meta.cds_applied {
            0.0
        } else {
            f64::from(data[[0, r, c]])
        };
        let at_clip = |v: f64| {
            self.top_code_u.is_some_and(|t| v >= t)
                || self.floor_code_u.is_some_and(|f| v <= f)
                || self.well_u.is_some_and(|w| v - base >= w)
        };
        if self.destructive() {
            let offset = if meta.cds_applied {
                self.stack.maps().dark_offset_at(r, c) / self.stack.electrons_per_unit()
            } else {
                0.0
            };
            for k in 1..=n {
                let raw = f64::from(data[[k, r, c]]);
                out.push(raw - base + self.floor_u - offset);
                clipped.push(at_clip(raw));
                changed.push(moved(k));
            }
        } else {
            for k in 2..=n {
                let (a, b) = (f64::from(data[[k - 1, r, c]]), f64::from(data[[k, r, c]]));
                out.push(b - a);
                clipped.push(at_clip(a) || at_clip(b));
                changed.push(moved(k));
            }
        }
    }
}

/// One pixel's series and its flags (see [`Series::pixel`]).
#[derive(Default)]
struct PixelSeries {
    values: Vec<f64>,
    clipped: Vec<bool>,
    changed: Vec<bool>,
}

/// The two halves of a pixel's values that share no read: non-destructive
/// increments skip the one between them (`d_j` and `d_(j+1)` share a read),
/// destructive frames are independent.
fn halves(values: &[f64], destructive: bool) -> (&[f64], &[f64]) {
    halves_of(values, destructive)
}

fn halves_of<T>(values: &[T], destructive: bool) -> (&[T], &[T]) {
    let m = values.len();
    let first = m / 2;
    let second = if destructive {
        first
    } else {
        (first + 1).min(m)
    };
    (&values[..first], &values[second..])
}

/// Whether a non-destructive pixel's ramp flattens: the mean of its last
/// third of increments is within 3 of its standard errors of 0 while the
/// first third's is above 10 of its own (a full well reached during the
/// exposure). Destructive frames are never judged so.
pub(crate) fn flattens(values: &[f64]) -> bool {
    let m = values.len();
    if m < 6 {
        return false;
    }
    let third = m / 3;
    let stats = |x: &[f64]| {
        let n = x.len() as f64;
        let mean = x.iter().sum::<f64>() / n;
        let var = x.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0);
        (mean, (var / n).sqrt())
    };
    let (m0, s0) = stats(&values[..third]);
    let (m1, s1) = stats(&values[m - third..]);
    m0 > 10.0 * s0.max(1e-12) && m1.abs() < 3.0 * s1.max(1e-12) + 1e-3 * m0
}

fn mean(x: &[f64]) -> f64 {
    x.iter().sum::<f64>() / x.len() as f64
}

/// The terms of one half, per statistic, each passed to `f(statistic,
/// term, local mean)` with the mean of the values it spans; a term across a
/// change of what the pixel sees (`changed[i]`: between values `i - 1` and
/// `i`) is skipped.
fn terms(x: &[f64], changed: &[bool], destructive: bool, mut f: impl FnMut(Statistic, f64, f64)) {
    let still = |i: usize, m: usize| !changed[i + 1..=i + m].iter().any(|&c| c);
    let first = if destructive {
        Statistic::Frames
    } else {
        Statistic::Adjacent
    };
    for i in 0..x.len().saturating_sub(1) {
        if still(i, 1) {
            f(first, (x[i + 1] - x[i]).powi(2), 0.5 * (x[i] + x[i + 1]));
        }
    }
    if !destructive {
        for i in 0..x.len().saturating_sub(2) {
            if still(i, 2) {
                f(
                    Statistic::Lag2,
                    (x[i + 2] - x[i]).powi(2),
                    (x[i] + x[i + 1] + x[i + 2]) / 3.0,
                );
            }
        }
    }
}

/// Median of `chi^2_1`: `median(x^2) = MEDIAN_CHI2_1 sigma^2` for normal `x`.
const MEDIAN_CHI2_1: f64 = 0.454_936_423_119_572_7;

/// The largest sample of terms per (bin, statistic) for its median.
const MEDIAN_SAMPLE: usize = 20_000;

/// What [`ptc_points`] found.
pub(crate) struct PtcData {
    pub points: Vec<PtcPoint>,
    /// Pixels used (of every stack).
    pub pixels: u64,
    /// Pixels left out because their ramp flattens, and the mean of their
    /// last reads (stored units, after CDS), for the full well.
    pub flat_levels_u: Vec<f64>,
    /// Signal bins left out because their reads touch an ADC clip.
    pub clipped_bins: usize,
}

/// Bins in which more than this fraction of pixel halves touch an ADC clip
/// are left out whole: dropping only the halves that touch it would select
/// the rest on their noise (a bin of dark pixels clipped at 0 would keep the
/// ones whose noise happened to stay above it).
const MAX_CLIPPED_FRACTION: f64 = 1e-3;

/// The photon-transfer points of `stacks` (all of one sensor), `bins`
/// equal-count bins of the other half's mean, terms trimmed at `trim_sigma`.
pub(crate) fn ptc_points(
    stacks: &[&CaptureStack],
    changed: &[Option<Array3<bool>>],
    model: Option<(f64, f64)>,
    well_u: Option<f64>,
    bins: usize,
    trim_sigma: f64,
) -> PtcData {
    let series: Vec<Series> = stacks
        .iter()
        .zip(changed)
        .map(|(s, m)| Series {
            well_u,
            ..Series::new(s, m.as_ref())
        })
        .collect();
    let (halves_all, flat_levels_u) = pixel_halves(&series);
    // bin edges: equal-count quantiles of the proxies (the other half's mean)
    let pairs = || {
        halves_all.iter().flatten().flat_map(|h| {
            [(h[0], h[1]), (h[1], h[0])]
                .into_iter()
                .filter(|(own, other)| own.values >= 2 && other.values >= 1)
        })
    };
    let mut proxies: Vec<f64> = pairs().map(|(_, other)| other.mean).collect();
    proxies.sort_by(f64::total_cmp);
    let bins = bins.max(1);
    let edges: Vec<f64> = (1..bins)
        .map(|i| {
            proxies
                .get(i * proxies.len() / bins)
                .copied()
                .unwrap_or(0.0)
        })
        .collect();
    let bin_of = |proxy: f64| edges.partition_point(|&e| e <= proxy);
    let mut clipped = vec![(0u64, 0u64); bins];
    for (own, other) in pairs() {
        let b = &mut clipped[bin_of(other.mean)];
        b.0 += u64::from(own.clipped);
        b.1 += 1;
    }
    let dropped: Vec<bool> = clipped
        .iter()
        .map(|&(c, n)| c as f64 > MAX_CLIPPED_FRACTION * n as f64)
        .collect();
    let usable = |own: &Half, other: &Half| {
        own.values >= 2 && other.values >= 1 && !own.clipped && !dropped[bin_of(other.mean)]
    };
    let pixels = pairs().filter(|(o, t)| usable(o, t)).count() as u64 / 2;

    // pass 2a: each (bin, statistic)'s median from a strided sample of its
    // terms (without a model)
    let stats = Statistic::ALL.len();
    let cuts = match model {
        Some(_) => vec![f64::INFINITY; bins * stats],
        None => median_cuts(&series, &halves_all, &usable, &bin_of, bins, trim_sigma),
    };
    // the model's cut: each term against its own expected value, from its
    // local mean (independent of the difference for normal reads)
    let model_cut = |st: Statistic, local: f64| {
        model.map_or(f64::INFINITY, |(a, r)| {
            trim_sigma * trim_sigma * (2.0 * a * local + st.read_coef() * r).max(0.0)
        })
    };

    // pass 2b: trimmed sums, per pixel half
    let mut accs = vec![Acc::default(); bins * stats];
    visit_halves(&series, &halves_all, &usable, |s, _, other, x, ch| {
        let bin = bin_of(other.mean);
        // per statistic: sum of kept terms, their count, sum of their local means, trimmed
        let mut sums = [(0.0f64, 0.0f64, 0.0f64, 0u64); 3];
        terms(x, ch, s.destructive(), |st, t, local| {
            let j = st.index();
            if t > cuts[bin * stats + j] || t > model_cut(st, local) {
                sums[j].3 += 1;
            } else {
                sums[j].0 += t;
                sums[j].1 += 1.0;
                sums[j].2 += local;
            }
        });
        for st in Statistic::ALL {
            let (sum, n, mu_sum, trimmed) = sums[st.index()];
            if n > 0.0 || trimmed > 0 {
                accs[bin * stats + st.index()].add_pixel(sum, n, mu_sum, trimmed);
            }
        }
    });
    let keep = 1.0 - truncation_loss(trim_sigma);
    let mut points = Vec::new();
    for bin in 0..bins {
        for st in Statistic::ALL {
            let a = accs[bin * stats + st.index()];
            if a.n < 10.0 {
                continue;
            }
            let mean_t = a.s / a.n;
            let var = (a.s2 - 2.0 * mean_t * a.sn + mean_t * mean_t * a.n2).max(0.0) / (a.n * a.n);
            points.push(PtcPoint {
                statistic: st,
                mean_u: a.mu_n / a.n,
                value_u2: mean_t / keep,
                se_u2: var.sqrt() / keep,
                terms: a.n as u64,
                trimmed: a.trimmed,
            });
        }
    }
    PtcData {
        points,
        pixels,
        flat_levels_u,
        clipped_bins: dropped.iter().filter(|&&d| d).count(),
    }
}

/// Each (bin, statistic)'s cut at `trim_sigma` from its median (a sample
/// of at most [`MEDIAN_SAMPLE`] of its terms, strided).
fn median_cuts(
    series: &[Series<'_, '_>],
    halves_all: &[Vec<[Half; 2]>],
    usable: &impl Fn(&Half, &Half) -> bool,
    bin_of: &impl Fn(f64) -> usize,
    bins: usize,
    trim_sigma: f64,
) -> Vec<f64> {
    let stats = Statistic::ALL.len();
    let mut counts = vec![0u64; bins * stats];
    visit_halves(series, halves_all, usable, |s, _, other, x, ch| {
        let bin = bin_of(other.mean);
        terms(x, ch, s.destructive(), |st, _, _| {
            counts[bin * stats + st.index()] += 1
        });
    });
    let strides: Vec<u64> = counts
        .iter()
        .map(|&n| n.div_ceil(MEDIAN_SAMPLE as u64).max(1))
        .collect();
    let mut seen = vec![0u64; bins * stats];
    let mut samples: Vec<Vec<f64>> = vec![Vec::new(); bins * stats];
    visit_halves(series, halves_all, usable, |s, _, other, x, ch| {
        let bin = bin_of(other.mean);
        terms(x, ch, s.destructive(), |st, t, _| {
            let i = bin * stats + st.index();
            if seen[i] % strides[i] == 0 {
                samples[i].push(t);
            }
            seen[i] += 1;
        });
    });
    samples
        .iter_mut()
        .map(|s| {
            if s.is_empty() {
                return f64::INFINITY;
            }
            s.sort_by(f64::total_cmp);
            let sigma2 = s[s.len() / 2] / MEDIAN_CHI2_1;
            if sigma2 > 0.0 {
                trim_sigma * trim_sigma * sigma2
            } else {
                f64::INFINITY
            }
        })
        .collect()
}

/// Pass 1: every pixel's two halves (their means, lengths and whether they
/// touch a clip), and the last-read level of the pixels whose ramp
/// flattens (left out: their halves are empty).
fn pixel_halves(series: &[Series<'_, '_>]) -> (Vec<Vec<[Half; 2]>>, Vec<f64>) {
    let mut halves_all = Vec::with_capacity(series.len());
    let mut flat_levels_u = Vec::new();
    for s in series {
        let (rows, cols) = (s.stack.rows(), s.stack.cols());
        let per_row: Vec<(Vec<[Half; 2]>, Vec<f64>)> = (0..rows)
            .into_par_iter()
            .map(|r| {
                let mut px = PixelSeries::default();
                let mut out = Vec::with_capacity(cols);
                let mut flat = Vec::new();
                for c in 0..cols {
                    s.pixel(r, c, &mut px);
                    let (v, clip) = (&px.values, &px.clipped);
                    if !s.destructive() && flattens(v) {
                        if !s.ends_at_top_code(r, c) {
                            flat.push(s.last_reads_mean(r, c));
                        }
                        out.push([Half::default(); 2]);
                        continue;
                    }
                    let (a, b) = halves(v, s.destructive());
                    let (ca, cb) = halves_of(clip, s.destructive());
                    let half = |x: &[f64], cl: &[bool]| Half {
                        mean: if x.is_empty() { 0.0 } else { mean(x) },
                        values: x.len(),
                        clipped: cl.iter().any(|&b| b),
                    };
                    out.push([half(a, ca), half(b, cb)]);
                }
                (out, flat)
            })
            .collect();
        let mut all = Vec::with_capacity(rows * cols);
        for (row, flat) in per_row {
            all.extend(row);
            flat_levels_u.extend(flat);
        }
        halves_all.push(all);
    }
    (halves_all, flat_levels_u)
}

/// Calls `f(series, own half, other half, own values, own changed flags)`
/// for every usable pixel half, in a fixed order (stacks, pixels, halves).
fn visit_halves(
    series: &[Series<'_, '_>],
    halves_all: &[Vec<[Half; 2]>],
    usable: &impl Fn(&Half, &Half) -> bool,
    mut f: impl FnMut(&Series<'_, '_>, &Half, &Half, &[f64], &[bool]),
) {
    let mut px = PixelSeries::default();
    for (s, halves_px) in series.iter().zip(halves_all) {
        let cols = s.stack.cols();
        for (i, h) in halves_px.iter().enumerate() {
            if !(usable(&h[0], &h[1]) || usable(&h[1], &h[0])) {
                continue;
            }
            s.pixel(i / cols, i % cols, &mut px);
            let (a, b) = halves(&px.values, s.destructive());
            let (ca, cb) = halves_of(&px.changed, s.destructive());
            for (own, other, x, ch) in [(&h[0], &h[1], a, ca), (&h[1], &h[0], b, cb)] {
                if usable(own, other) {
                    f(s, own, other, x, ch);
                }
            }
        }
    }
}

/// The fraction of `E[x^2]` that trimming a normal `x` at `c` standard
/// deviations removes: `2 c phi(c) / (2 Phi(c) - 1)`.
pub fn truncation_loss(c: f64) -> f64 {
    if !c.is_finite() {
        return 0.0;
    }
    let phi = (-0.5 * c * c).exp() / (2.0 * std::f64::consts::PI).sqrt();
    let inside = 1.0 - erfc(c / std::f64::consts::SQRT_2);
    2.0 * c * phi / inside
}

/// The complementary error function, fractional error below 1.2e-7
/// (Numerical Recipes' Chebyshev fit `erfcc`).
fn erfc(x: f64) -> f64 {
    let z = x.abs();
    let t = 1.0 / (1.0 + 0.5 * z);
    let ans = t
        * (-z * z - 1.265_512_23
            + t * (1.000_023_68
                + t * (0.374_091_96
                    + t * (0.096_784_18
                        + t * (-0.186_288_06
                            + t * (0.278_868_07
                                + t * (-1.135_203_98
                                    + t * (1.488_515_87
                                        + t * (-0.822_152_23 + t * 0.170_872_77)))))))))
            .exp();
    if x >= 0.0 { ans } else { 2.0 - ans }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn truncation_loss_matches_the_normal_moments() {
        // c = 4: 2 * 4 * phi(4) / (1 - 6.334e-5) = 1.0705e-3
        assert!((truncation_loss(4.0) - 1.070_6e-3).abs() < 1e-6);
        // c = 1: 2 phi(1) / (2 Phi(1) - 1) = 0.48394 / 0.68269 = 0.70890
        assert!((truncation_loss(1.0) - 0.708_9).abs() < 1e-4);
        assert_eq!(truncation_loss(f64::INFINITY), 0.0);
        assert!((erfc(0.0) - 1.0).abs() < 1e-7 && (erfc(-1.0) - 1.842_700_79).abs() < 1e-6);
    }

    #[test]
    fn halves_share_no_read() {
        let v: Vec<f64> = (0..15).map(f64::from).collect();
        let (a, b) = halves(&v, false);
        assert_eq!((a.len(), b.len()), (7, 7));
        assert_eq!((a[6], b[0]), (6.0, 8.0));
        let v: Vec<f64> = (0..16).map(f64::from).collect();
        let (a, b) = halves(&v, false);
        assert_eq!((a.len(), b.len()), (8, 7));
        assert_eq!(b[0], 9.0);
        let (a, b) = halves(&v, true);
        assert_eq!((a.len(), b.len()), (8, 8));
    }

    #[test]
    fn a_flattening_ramp_is_found() {
        let rising: Vec<f64> = (0..15).map(|k| 100.0 + (k % 3) as f64).collect();
        assert!(!flattens(&rising));
        let mut full = rising.clone();
        for v in &mut full[8..] {
            *v = if (*v as i64) % 2 == 0 { 0.5 } else { -0.5 };
        }
        assert!(flattens(&full));
    }
}
