//! Colour image quality against the simulator's RGB truth (the colour
//! version of [`crate::metrics`]).
//!
//! An RGB estimate is in camera DV at the full exposure; channel `c` is
//! converted to scene levels with its own electrons per level (the sidecar's
//! `truth.colour`): `v * gain / (e_per_level[c] * N)`. [`evaluate_colour`]
//! gives the RMSE and PSNR over all channels (the mean of the three
//! channels' squared errors), per channel, and on luma (the luma weights of
//! [`crate::simulate::scene`] on both images). [`standardized_errors_colour`]
//! gives per channel the spread of `(estimate - truth) / sigma`, over the
//! values measured by their pixel or track and over the interpolated ones
//! (whose variance is the propagated noise only, [`crate::colour`]).

use ndarray::{Array2, Array3, ArrayView2, ArrayView3, Axis};
use serde::{Deserialize, Serialize};

use super::demosaic::INTERPOLATED;
use crate::error::{Error, Result};
use crate::metrics::{PEAK_LEVELS, ZStats, inf_as_null, psnr_from_mse, rmse, ssim};
use crate::stack::StackMeta;

/// The metrics of an RGB image against the RGB truth (`evaluate --json`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ColourMetrics {
    /// RMSE over all channels, scene levels.
    pub rmse: f64,
    /// PSNR over all channels, peak 255 levels, dB (`null` when perfect).
    #[serde(with = "inf_as_null")]
    pub psnr_db: f64,
    /// PSNR of the red channel.
    #[serde(with = "inf_as_null")]
    pub psnr_db_r: f64,
    /// PSNR of the green channel.
    #[serde(with = "inf_as_null")]
    pub psnr_db_g: f64,
    /// PSNR of the blue channel.
    #[serde(with = "inf_as_null")]
    pub psnr_db_b: f64,
    /// RMSE per channel, R G B.
    pub rmse_rgb: [f64; 3],
    /// PSNR of the luma.
    #[serde(with = "inf_as_null")]
    pub psnr_db_luma: f64,
    /// Mean SSIM of the luma, peak 255.
    pub ssim_luma: f64,
}

/// Per channel, the factor from DV at the full exposure to scene levels.
pub(crate) fn level_scales(meta: &StackMeta, captures: usize) -> Result<[f64; 3]> {
    let truth = meta
        .truth
        .as_ref()
        .ok_or_else(|| Error::param("truth", "the stack's sidecar has no truth section"))?;
    let colour = truth.colour.as_ref().ok_or_else(|| {
        Error::param(
            "truth",
            "the sidecar's truth has no colour section (a colour stack simulated with --cfa has one)",
        )
    })?;
    if captures == 0 {
        return Err(Error::param("captures", "0 (must be at least 1)"));
    }
    let gain = truth.gain_e_per_dv.unwrap_or(meta.gain_e_per_dv);
    Ok(colour
        .electrons_per_level_per_capture
        .map(|e| gain / (e * captures as f64)))
}

/// The image in scene levels per channel.
pub(crate) fn to_levels(rgb_dv: ArrayView3<f32>, scales: [f64; 3]) -> Array3<f32> {
    let mut out = rgb_dv.to_owned();
    for (ch, s) in scales.iter().enumerate() {
        out.index_axis_mut(Axis(2), ch)
            .mapv_inplace(|v| (f64::from(v) * s) as f32);
    }
    out
}

/// The luma of a `(rows, cols, 3)` image.
fn luma(rgb: &ArrayView3<f32>) -> Array2<f32> {
    let l = crate::simulate::scene::LUMA;
    let (rows, cols, _) = rgb.dim();
    Array2::from_shape_fn((rows, cols), |(r, c)| {
        (l[0] * f64::from(rgb[[r, c, 0]])
            + l[1] * f64::from(rgb[[r, c, 1]])
            + l[2] * f64::from(rgb[[r, c, 2]])) as f32
    })
}

/// All colour metrics of `rgb_dv` (DV at the full exposure of `captures`
/// captures, `(rows, cols, 3)`) against `truth_rgb` (scene levels) with the
/// stack's sidecar `meta` (see the module docs).
pub fn evaluate_colour(
    rgb_dv: ArrayView3<f32>,
    truth_rgb: ArrayView3<f32>,
    meta: &StackMeta,
    captures: usize,
) -> Result<ColourMetrics> {
    if rgb_dv.dim() != truth_rgb.dim() || rgb_dv.dim().2 != 3 {
        return Err(Error::param(
            "image",
            format!(
                "the image has shape {:?} and the truth {:?}; valid: both (rows, cols, 3), the same",
                rgb_dv.shape(),
                truth_rgb.shape()
            ),
        ));
    }
    let levels = to_levels(rgb_dv, level_scales(meta, captures)?);
    let ch = |a: &Array3<f32>, c: usize| a.index_axis(Axis(2), c).to_owned();
    let truth = truth_rgb.to_owned();
    let mut rmse_rgb = [0.0; 3];
    for (c, slot) in rmse_rgb.iter_mut().enumerate() {
        *slot = rmse(ch(&levels, c).view(), ch(&truth, c).view())?;
    }
    let mse = rmse_rgb.iter().map(|r| r * r).sum::<f64>() / 3.0;
    let psnr = |r: f64| psnr_from_mse(r * r, PEAK_LEVELS);
    let (ly, ty) = (luma(&levels.view()), luma(&truth_rgb));
    let luma_rmse = rmse(ly.view(), ty.view())?;
    Ok(ColourMetrics {
        rmse: mse.sqrt(),
        psnr_db: psnr_from_mse(mse, PEAK_LEVELS),
        psnr_db_r: psnr(rmse_rgb[0]),
        psnr_db_g: psnr(rmse_rgb[1]),
        psnr_db_b: psnr(rmse_rgb[2]),
        rmse_rgb,
        psnr_db_luma: psnr(luma_rmse),
        ssim_luma: ssim(ly.view(), ty.view(), PEAK_LEVELS)?,
    })
}

/// Per channel `[measured, interpolated]` [`ZStats`] of an RGB estimate with
/// its variance against the RGB truth: "measured" are the values from their
/// own pixel or track (every source but [`INTERPOLATED`]), "interpolated"
/// the others. Pixels within `margin` of the border and without a finite
/// positive variance are left out; a group with fewer than 2 pixels has
/// `count` < 2 and NaN spreads.
pub fn standardized_errors_colour(
    rgb_dv: ArrayView3<f32>,
    variance_dv2: ArrayView3<f32>,
    source: ArrayView3<u8>,
    truth_rgb: ArrayView3<f32>,
    meta: &StackMeta,
    captures: usize,
    margin: usize,
) -> Result<[[ZStats; 2]; 3]> {
    let dims = rgb_dv.dim();
    if variance_dv2.dim() != dims || source.dim() != dims || truth_rgb.dim() != dims {
        return Err(Error::param(
            "image",
            "the image, its variance, its source map and the truth differ in shape",
        ));
    }
    let scales = level_scales(meta, captures)?;
    Ok(std::array::from_fn(|ch| {
        let z = |measured: bool| {
            z_stats(
                rgb_dv.index_axis(Axis(2), ch),
                variance_dv2.index_axis(Axis(2), ch),
                truth_rgb.index_axis(Axis(2), ch),
                1.0 / scales[ch],
                margin,
                |r, c| (source[[r, c, ch]] != INTERPOLATED) == measured,
            )
        };
        [z(true), z(false)]
    }))
}

/// [`ZStats`] of one channel over the pixels `keep` selects, the truth in
/// DV being `truth * dv_per_level`.
fn z_stats(
    image: ArrayView2<f32>,
    var: ArrayView2<f32>,
    truth: ArrayView2<f32>,
    dv_per_level: f64,
    margin: usize,
    keep: impl Fn(usize, usize) -> bool,
) -> ZStats {
    let (rows, cols) = image.dim();
    let (mut n, mut s, mut s2) = (0usize, 0.0, 0.0);
    for r in margin..rows.saturating_sub(margin) {
        for c in margin..cols.saturating_sub(margin) {
            let v = f64::from(var[[r, c]]);
            if !(v.is_finite() && v > 0.0 && keep(r, c)) {
                continue;
            }
            let z = (f64::from(image[[r, c]]) - f64::from(truth[[r, c]]) * dv_per_level) / v.sqrt();
            n += 1;
            s += z;
            s2 += z * z;
        }
    }
    let mean = s / n as f64;
    let std = if n >= 2 {
        ((s2 - n as f64 * mean * mean) / (n - 1) as f64)
            .max(0.0)
            .sqrt()
    } else {
        f64::NAN
    };
    ZStats {
        mean,
        std,
        count: n,
    }
}
