//! Photocurrent estimators (the paper's section II.2; DESIGN.md section 2,
//! "estimate").
//!
//! Per-pixel estimators (no motion compensation) live here; the segment-level
//! BLUE core that the motion-tracked estimator reuses is [`ramp`].
//!
//! # Output convention
//!
//! Every output image is the photocurrent estimate in DV at the full exposure
//! `N * tau` at the stack's gain: `image_dv = mu_hat * N / gain_e_per_dv`,
//! `mu_hat` in electrons per capture with the known dark charge
//! (`dark_current_e_per_s * tau_s`) removed. Variances are in DV^2 at the same
//! scale. The baselines are `first` = `(d_1 - dark) * N / gain` (the single
//! short capture scaled by N) and `last` = `(Q_N - N dark) / gain` (the single
//! long capture; destructive mode: the sum of the frames).
//!
//! # Fixed-pattern maps
//!
//! With a response map (PRNU) every estimate, the baselines included, is
//! divided by the pixel's response and its variance by the square; a
//! destructive stack's dark-offset map (DSNU) is subtracted where the charges
//! are read (see [`crate::pixel_maps`]).
//!
//! # Saturation
//!
//! A read is saturated when its well charge is at or above
//! [`crate::StackMeta::saturation_e`]. Non-destructive: the ramp ends before
//! the first saturated read (charge only grows, later reads are excluded).
//! Destructive: each saturated frame is dropped alone. A pixel with no
//! unsaturated increment (`kept_reads == 0`) gets the lower bound
//! `(well_1 - dark) * N / gain` (its first read), variance `+inf`, chi2 0,
//! dof 0. The `first` and `last` baselines ignore saturation (they are what a
//! camera would deliver).

pub mod fallback;
pub mod liu;
pub mod paper;
pub mod ramp;
mod rows;
#[cfg(test)]
mod tests;
#[cfg(test)]
mod testutil;
pub mod tracked;

use ndarray::{Array2, Zip};

use crate::error::{Error, Result};
use crate::progress::Progress;
use crate::stack::CaptureStack;
use liu::LIU_THRESHOLD_SIGMA;
use ramp::ReadNoise;

/// A per-pixel photocurrent estimator.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum PixelEstimator {
    /// The first capture alone, scaled by `N` (the "10 ms" baseline).
    First,
    /// The last read (the whole exposure, the "160 ms" baseline).
    Last,
    /// Liu & El Gamal's recursive estimator with saturation and motion
    /// detection ([`liu`]).
    Liu,
    /// The iterated best linear unbiased estimate from all unsaturated
    /// increments ([`ramp`]).
    Blue,
}

impl PixelEstimator {
    /// Every estimator, in the order of [`PixelEstimator::name`]'s list.
    pub const ALL: [PixelEstimator; 4] = [
        PixelEstimator::First,
        PixelEstimator::Last,
        PixelEstimator::Liu,
        PixelEstimator::Blue,
    ];

    /// The estimator's name (as the CLI spells it).
    pub fn name(self) -> &'static str {
        match self {
            PixelEstimator::First => "first",
            PixelEstimator::Last => "last",
            PixelEstimator::Liu => "liu",
            PixelEstimator::Blue => "blue",
        }
    }

    /// The estimator called `name` (case-insensitive).
    pub fn parse(name: &str) -> Result<Self> {
        Self::ALL
            .into_iter()
            .find(|e| e.name().eq_ignore_ascii_case(name.trim()))
            .ok_or_else(|| Error::Unknown {
                what: "pixel estimator",
                name: name.to_string(),
                valid: Self::ALL.map(|e| e.name()).join(", "),
            })
    }
}

impl std::fmt::Display for PixelEstimator {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for PixelEstimator {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        Self::parse(s)
    }
}

/// The result of a per-pixel reconstruction (see the module's output
/// convention).
#[derive(Debug, Clone)]
pub struct Reconstruction {
    /// Photocurrent estimate in DV at the full exposure `N * tau`.
    pub image_dv: Array2<f32>,
    /// Variance of `image_dv`, DV^2 (blue: `1 / (1'C^-1 1)` at the final
    /// weights; liu: the exact variance of its weights under the CDS model at
    /// the plug-in shot variance); `None` for first and last.
    pub variance_dv2: Option<Array2<f32>>,
    /// Blue only: goodness of fit `(d - mu)'C^-1 (d - mu)`, approximately
    /// chi-square with `dof` degrees of freedom under the model.
    pub chi2: Option<Array2<f32>>,
    /// Blue only: degrees of freedom of `chi2`, `kept_reads - 1` (0 when
    /// `kept_reads` is 0).
    pub dof: Option<Array2<u16>>,
    /// How many increments each pixel's estimate used.
    pub kept_reads: Array2<u16>,
}

/// Estimates every pixel of `stack` with `estimator`, in parallel over rows.
/// Fails when the stack has more captures than the `u16` read counts hold.
pub fn reconstruct_pixels(
    stack: &CaptureStack,
    estimator: PixelEstimator,
    progress: &dyn Progress,
) -> Result<Reconstruction> {
    let n = stack.captures();
    if n > usize::from(u16::MAX) {
        return Err(Error::InvalidStack(format!(
            "{n} captures: per-pixel read counts are u16, so at most {} captures are supported",
            u16::MAX
        )));
    }
    let meta = stack.meta();
    let (rows, cols) = (stack.rows(), stack.cols());
    let noise = ReadNoise::from_meta(meta);
    let dark_e = meta.dark_current_e_per_s * meta.tau_s;
    let saturation_e = meta.saturation_e().unwrap_or(f64::INFINITY);
    let scale = n as f64 / meta.gain_e_per_dv;
    let response = stack.maps().response();

    // the maps an estimator does not report are allocated empty (rows of
    // no pixels)
    let has_variance = matches!(estimator, PixelEstimator::Liu | PixelEstimator::Blue);
    let has_fit = estimator == PixelEstimator::Blue;
    let width_if = |has: bool| if has { cols } else { 0 };
    let mut image = Array2::<f32>::zeros((rows, cols));
    let mut variance = Array2::<f32>::zeros((rows, width_if(has_variance)));
    let mut chi2 = Array2::<f32>::zeros((rows, width_if(has_fit)));
    let mut dof = Array2::<u16>::zeros((rows, width_if(has_fit)));
    let mut kept = Array2::<u16>::zeros((rows, cols));

    progress.start(&format!("estimate ({})", estimator.name()), rows as u64);
    Zip::indexed(image.rows_mut())
        .and(variance.rows_mut())
        .and(chi2.rows_mut())
        .and(dof.rows_mut())
        .and(kept.rows_mut())
        .par_for_each(|row, img, var, c2, df, kp| {
            // the rows of standard-layout arrays are contiguous
            let slice = "a row of a standard-layout array";
            let img = img.into_slice().expect(slice);
            let var = var.into_slice().expect(slice);
            let c2 = c2.into_slice().expect(slice);
            let df = df.into_slice().expect(slice);
            let kp = kp.into_slice().expect(slice);
            // Per-row scratch: a chunk of increments, its estimates, and one
            // pixel's usable increments (liu)
            let mut chunk = rows::Chunk::new(n);
            let mut blue = rows::BlueScratch::new();
            let mut outs = vec![rows::PixelBlue::default(); rows::CHUNK];
            let mut used = Vec::with_capacity(n);
            for col0 in (0..cols).step_by(rows::CHUNK) {
                let width = rows::CHUNK.min(cols - col0);
                if estimator == PixelEstimator::First {
                    chunk.load_first(stack, row, col0, width);
                } else {
                    chunk.load(stack, row, col0, width, saturation_e);
                }
                match estimator {
                    PixelEstimator::First => chunk_first(&chunk, dark_e, &mut outs),
                    PixelEstimator::Last => chunk_last(&chunk, dark_e, &mut outs),
                    PixelEstimator::Liu => chunk_liu(&chunk, dark_e, &noise, &mut used, &mut outs),
                    PixelEstimator::Blue => {
                        rows::blue_chunk(&chunk, dark_e, &noise, &mut blue, &mut outs)
                    }
                }
                let at = col0..col0 + width;
                let outs = &outs[..width];
                // flat-fielding: exact for one pixel's ramp (crate::pixel_maps)
                let g = |j: usize| {
                    response
                        .as_ref()
                        .map_or(1.0, |g| f64::from(g[[row, col0 + j]]))
                };
                for (j, (o, out)) in img[at.clone()].iter_mut().zip(outs).enumerate() {
                    *o = (out.mu_e / g(j) * scale) as f32;
                }
                if has_variance {
                    for (j, (o, out)) in var[at.clone()].iter_mut().zip(outs).enumerate() {
                        let g = g(j);
                        *o = (out.var_e2 / (g * g) * scale * scale) as f32;
                    }
                }
                if has_fit {
                    for ((c, d), out) in
                        c2[at.clone()].iter_mut().zip(&mut df[at.clone()]).zip(outs)
                    {
                        *c = out.chi2 as f32;
                        // dof < kept <= n <= u16::MAX, checked above.
                        *d = out.dof as u16;
                    }
                }
                for (k, out) in kp[at].iter_mut().zip(outs) {
                    *k = out.kept as u16;
                }
            }
            progress.inc(1);
        });
    progress.finish();

    let (variance_dv2, chi2, dof) = match estimator {
        PixelEstimator::First | PixelEstimator::Last => (None, None, None),
        PixelEstimator::Liu => (Some(variance), None, None),
        PixelEstimator::Blue => (Some(variance), Some(chi2), Some(dof)),
    };
    Ok(Reconstruction {
        image_dv: image,
        variance_dv2,
        chi2,
        dof,
        kept_reads: kept,
    })
}

/// `first`: the first increment of each pixel of `chunk`, dark removed
/// (saturation ignored: what a camera delivers).
fn chunk_first(chunk: &rows::Chunk, dark_e: f64, out: &mut [rows::PixelBlue]) {
    for (j, o) in out[..chunk.width].iter_mut().enumerate() {
        *o = rows::PixelBlue {
            mu_e: chunk.at(0, j) - dark_e,
            var_e2: f64::NAN,
            chi2: 0.0,
            dof: 0,
            kept: 1,
        };
    }
}

/// `last`: the mean of every increment of each pixel of `chunk` (the whole
/// exposure), dark removed; saturation ignored.
fn chunk_last(chunk: &rows::Chunk, dark_e: f64, out: &mut [rows::PixelBlue]) {
    let n = chunk.captures();
    let w = chunk.width;
    // -0.0: the start of a sum of floats, as `Iterator::sum` starts it
    let mut sum = [-0.0f64; rows::CHUNK];
    for k in 0..n {
        for (j, s) in sum[..w].iter_mut().enumerate() {
            *s += chunk.at(k, j);
        }
    }
    for (o, s) in out[..w].iter_mut().zip(sum) {
        *o = rows::PixelBlue {
            mu_e: s / n as f64 - dark_e,
            var_e2: f64::NAN,
            chi2: 0.0,
            dof: 0,
            kept: n,
        };
    }
}

/// `liu` on the usable increments of each pixel of `chunk` (`used`:
/// scratch), or the first read with variance `+inf` where none is usable.
fn chunk_liu(
    chunk: &rows::Chunk,
    dark_e: f64,
    noise: &ReadNoise,
    used: &mut Vec<f64>,
    out: &mut [rows::PixelBlue],
) {
    for (j, o) in out[..chunk.width].iter_mut().enumerate() {
        used.clear();
        used.extend(
            (0..chunk.captures())
                .filter(|&k| chunk.usable_at(k, j))
                .map(|k| chunk.at(k, j)),
        );
        *o = match liu::liu_ramp(used, dark_e, noise, LIU_THRESHOLD_SIGMA) {
            Some(l) => rows::PixelBlue {
                mu_e: l.mu_e,
                var_e2: l.var_e2,
                chi2: 0.0,
                dof: 0,
                kept: l.kept,
            },
            None => rows::PixelBlue {
                mu_e: chunk.well1[j] - dark_e,
                var_e2: f64::INFINITY,
                chi2: 0.0,
                dof: 0,
                kept: 0,
            },
        };
    }
}

/// Relative tolerance of the saturation test: a read counts as saturated
/// from `saturation_e * (1 - 1e-5)` on, so that a clipped read stored as f32
/// and CDS-subtracted (rounding ~1e-7 relative) is still recognized.
pub const SATURATION_REL_TOL: f64 = 1e-5;
