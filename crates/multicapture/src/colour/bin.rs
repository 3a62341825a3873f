//! Stage 1 of [`crate::colour`]: the luminance a Bayer mosaic supports, and
//! motion on it brought back to full resolution.
//!
//! [`box_luminance`] sums the 2x2 block at every pixel (one R, two G, one B
//! pixel wherever the block sits) into a full-resolution stack in
//! electrons, the one the motion stage runs on; [`binned_luminance`] sums
//! disjoint blocks into a half-resolution stack, and
//! [`upscale_displacement`] and [`upscale_mask`] carry the motion stage's
//! output on it back to the full-resolution pixels (the alternative
//! [`super::LuminanceGrid::Binned`], see [`crate::colour`] for why it is
//! not the default).

use ndarray::{Array2, Array3, Array4, ArrayView4, Axis};
use rayon::prelude::*;

use crate::error::{Error, Result};
use crate::stack::{CaptureStack, ReadMode, SATURATION_MARGIN_SIGMA, StackMeta};

/// The stack of 2x2 block sums, `(N + 1, rows / 2, cols / 2)` in electrons
/// with CDS applied (frame 0 zero), the quantizer's mean offset and a
/// destructive stack's dark-offset map removed. A sum of Poisson charges is
/// Poisson, so the binned stack has the same noise model with four times
/// the read variance (quantization included) and dark current. A block
/// with a saturated read is saturated in the binned stack (its sum is set
/// to four times the saturation level, which is the binned stack's).
/// An odd last row or column is left out.
pub fn binned_luminance(stack: &CaptureStack) -> Result<CaptureStack<'static>> {
    let (rows, cols) = (stack.rows() / 2, stack.cols() / 2);
    block_sums(stack, rows, cols, |r, c| (2 * r, 2 * c))
}

/// The stack of 2x2 box sums at every pixel, `(N + 1, rows, cols)` in
/// electrons: pixel `(r, c)` holds the sum of the block whose top-left is
/// `(r, c)` (the last row and column use the block before them), so every
/// value is again one R, two G and one B pixel, at full resolution (the
/// luminance's grid is shifted by half a pixel, which a translation does
/// not see). Neighbouring values share pixels, so their noise is
/// correlated, which the motion stage's noise model does not know; the
/// values are otherwise as [`binned_luminance`]'s.
pub fn box_luminance(stack: &CaptureStack) -> Result<CaptureStack<'static>> {
    let (rows, cols) = (stack.rows(), stack.cols());
    let last = (rows.saturating_sub(2), cols.saturating_sub(2));
    block_sums(stack, rows, cols, |r, c| (r.min(last.0), c.min(last.1)))
}

/// The `(N + 1, rows, cols)` stack whose pixel `(r, c)` is the sum of the
/// 2x2 block of `stack` with top-left `origin(r, c)`, with the sidecar of
/// such sums ([`luminance_meta`]); a block with a saturated read is
/// saturated. An error for a mosaic without a 2x2 block.
fn block_sums(
    stack: &CaptureStack,
    rows: usize,
    cols: usize,
    origin: impl Fn(usize, usize) -> (usize, usize) + Sync,
) -> Result<CaptureStack<'static>> {
    if stack.rows() < 2 || stack.cols() < 2 {
        return Err(Error::param(
            "cfa",
            format!(
                "a {}x{} mosaic has no 2x2 block; valid: at least 2x2 pixels",
                stack.rows(),
                stack.cols()
            ),
        ));
    }
    let meta = stack.meta();
    let charge = well_charge(stack);
    let sat = meta.saturation_e();
    let mut data = Array3::<f32>::zeros((stack.captures() + 1, rows, cols));
    data.axis_iter_mut(Axis(0))
        .into_par_iter()
        .enumerate()
        .skip(1)
        .for_each(|(k, mut frame)| {
            for ((r, c), v) in frame.indexed_iter_mut() {
                let (r0, c0) = origin(r, c);
                let (mut sum, mut saturated) = (0.0, false);
                for (dr, dc) in [(0, 0), (0, 1), (1, 0), (1, 1)] {
                    let q = charge(k, r0 + dr, c0 + dc);
                    saturated |= sat.is_some_and(|s| q >= s);
                    sum += q;
                }
                *v = match sat {
                    Some(s) if saturated => (4.0 * s) as f32,
                    _ => sum as f32,
                };
            }
        });
    CaptureStack::new(data, luminance_meta(meta))
}

/// The sidecar of a stack of 2x2 sums of `meta`'s pixels.
fn luminance_meta(meta: &StackMeta) -> StackMeta {
    let sat = meta.saturation_e();
    let read_noise_e = 2.0 * meta.read_variance_e2().sqrt();
    let mut binned = StackMeta::electrons(meta.mode, meta.tau_s, read_noise_e);
    binned.dark_current_e_per_s = 4.0 * meta.dark_current_e_per_s;
    binned.full_well_e = sat.map(|s| 4.0 * s + SATURATION_MARGIN_SIGMA * read_noise_e);
    binned
}

/// The well charge of read `k` of pixel `(r, c)` in electrons, as the
/// estimators read it (`crate::estimate::tracked`'s wells): CDS applied,
/// quantizer offset removed, a destructive stack's dark offset subtracted.
fn well_charge<'s>(stack: &'s CaptureStack) -> impl Fn(usize, usize, usize) -> f64 + Sync + 's {
    let meta = stack.meta();
    let data = stack.data().view();
    let epu = stack.electrons_per_unit();
    let offset = if meta.cds_applied {
        meta.adc_offset_e()
    } else {
        0.0
    };
    let subtract_reset = !meta.cds_applied;
    let dark = stack
        .maps()
        .dark_offset_e()
        .filter(|_| meta.mode == ReadMode::Destructive && meta.cds_applied);
    move |k, r, c| {
        let base = if subtract_reset {
            f64::from(data[[0, r, c]])
        } else {
            0.0
        };
        let d = dark.map_or(0.0, |o| f64::from(o[[r, c]]));
        (f64::from(data[[k, r, c]]) - base) * epu - offset - d
    }
}

/// The binned coordinate of full-resolution index `i` (block `b` is centred
/// on full-resolution `2 b + 0.5`), clamped to the `n` blocks: the two
/// blocks around it and the weight of the second.
fn binned_taps(i: usize, n: usize) -> (usize, usize, f32) {
    let y = ((i as f32 - 0.5) / 2.0).clamp(0.0, (n - 1) as f32);
    let y0 = y.floor() as usize;
    (y0, (y0 + 1).min(n - 1), y - y0 as f32)
}

/// A displacement field of the binned stack, `(N, rows / 2, cols / 2, 2)`,
/// at full resolution `(N, rows, cols, 2)`: bilinear between the block
/// centres (over the finite values only; NaN where none is), doubled (one
/// binned pixel is two pixels). The point seen at block `b` moves by `d`
/// blocks, so its full-resolution centre `2 b + 0.5` moves by `2 d`.
pub fn upscale_displacement(binned: ArrayView4<f32>, rows: usize, cols: usize) -> Array4<f32> {
    let (n, br, bc, _) = binned.dim();
    let mut out = Array4::<f32>::zeros((n, rows, cols, 2));
    out.axis_iter_mut(Axis(0))
        .into_par_iter()
        .enumerate()
        .for_each(|(k, mut frame)| {
            for r in 0..rows {
                let (r0, r1, fr) = binned_taps(r, br);
                for c in 0..cols {
                    let (c0, c1, fc) = binned_taps(c, bc);
                    let taps = [
                        (r0, c0, (1.0 - fr) * (1.0 - fc)),
                        (r0, c1, (1.0 - fr) * fc),
                        (r1, c0, fr * (1.0 - fc)),
                        (r1, c1, fr * fc),
                    ];
                    for a in 0..2 {
                        let (mut s, mut w) = (0.0f32, 0.0f32);
                        for &(rr, cc, wt) in &taps {
                            let v = binned[[k, rr, cc, a]];
                            if wt > 0.0 && v.is_finite() {
                                s += wt * v;
                                w += wt;
                            }
                        }
                        frame[[r, c, a]] = if w > 0.0 { 2.0 * s / w } else { f32::NAN };
                    }
                }
            }
        });
    out
}

/// A per-block mask at full resolution: each pixel takes its block's value
/// (an odd last row or column its neighbour's).
pub fn upscale_mask(binned: &Array2<bool>, rows: usize, cols: usize) -> Array2<bool> {
    let (br, bc) = binned.dim();
    Array2::from_shape_fn((rows, cols), |(r, c)| {
        binned[[(r / 2).min(br - 1), (c / 2).min(bc - 1)]]
    })
}
