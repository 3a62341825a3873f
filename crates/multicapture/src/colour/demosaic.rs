//! Stage 3 of [`crate::colour`]: full RGB from the per-channel estimates.
//!
//! Every pixel's own channel is its estimate (the mosaic). A channel the
//! pixel does not measure is the bilinear interpolation of its 3x3
//! neighbours' own-channel estimates of that colour (weight 2 for the four
//! edge neighbours, 1 for the diagonal ones, normalized: on a Bayer grid
//! the classic bilinear demosaic). Where the pixel's own track measured
//! that channel too ([`TrackChannels`]), the two are combined by inverse
//! mean squared error. Neighbours without a finite estimate or variance
//! are left out.
//!
//! # Variance of an interpolated value
//!
//! The neighbours' estimates are independent (their tracks read different
//! pixels at each capture), so the interpolation's noise variance is `sum
//! w_i^2 var_i / (sum w_i)^2`. Its error also holds the scene's own
//! variation between the pixel and its neighbours, which no noise model
//! knows; it is estimated from the data. At every pixel `q` that measures
//! the channel, the same stencil *twice as wide* (its offsets doubled land
//! on pixels of the same colour) predicts `q`'s own estimate; the squared
//! prediction error less both noise variances is unbiased for the squared
//! interpolation error at twice the distance. Its mean over the pixels of
//! that colour in a window ([`BIAS_HALF_WINDOW`]) around the pixel, floored
//! at 0, halved, is added to the variance: halved because the mean squared
//! difference of a scene of edges (piecewise smooth, as natural images and
//! the dead-leaves model are) grows linearly with the distance (the chance
//! that an edge lies between two points), so the error at half the
//! distance is half as large; where the scene is smooth it grows with the
//! distance squared and the term is conservative there, but small.
//!
//! # Variance of a track's other channels
//!
//! A track's samples of another colour carry the motion's errors
//! (misregistration) that their noise variance leaves out, and the
//! fallback that vets the pixel's own channel does not see them. Where a
//! track's estimate `T` and the interpolation `I` of the same channel both
//! exist, `(T - I)^2 - var T - var I` is unbiased for their squared
//! disagreement beyond the noise; its mean over the window
//! ([`BIAS_HALF_WINDOW`]), floored at 0, is added to the track's variance
//! before the two are combined (a disagreement the interpolation's own
//! error term does not explain is put on the track: conservative for it).

use std::collections::HashMap;

use ndarray::{Array2, Array3, ArrayView2, Axis};
use rayon::prelude::*;

use super::Cfa;
use crate::error::{Error, Result};
use crate::estimate::fallback::WindowMeans;

/// [`Planes::source`]: the pixel's own channel.
pub const MEASURED: u8 = 0;
/// [`Planes::source`]: the track's samples of the channel alone.
pub const TRACK: u8 = 1;
/// [`Planes::source`]: interpolated from the neighbours.
pub const INTERPOLATED: u8 = 2;
/// [`Planes::source`]: the track's samples combined with the interpolation.
pub const TRACK_AND_INTERPOLATED: u8 = 3;

/// Half size of the window over which the interpolation error is pooled,
/// pixels (17x17: about 70 pixels of a red or blue channel).
pub const BIAS_HALF_WINDOW: usize = 8;

/// Full-resolution channels.
#[derive(Debug, Clone)]
pub struct Planes {
    /// Values, `(rows, cols, 3)`, R G B.
    pub value: Array3<f32>,
    /// Variances, when the mosaic has them.
    pub variance: Option<Array3<f32>>,
    /// Where each value came from: [`MEASURED`], [`TRACK`],
    /// [`INTERPOLATED`] or [`TRACK_AND_INTERPOLATED`].
    pub source: Array3<u8>,
}

/// Per channel, the estimate from a track's samples of that channel, in
/// the mosaic's units, with its variance (infinite where the track has none
/// or is not trusted).
#[derive(Debug, Clone)]
pub struct TrackChannels {
    /// Values, R G B, each `(rows, cols)`.
    pub value: [Array2<f32>; 3],
    /// Variances, R G B.
    pub variance: [Array2<f32>; 3],
}

/// One pixel's value, variance and source in one channel.
type Entry = (f32, f32, u8);

/// The 3x3 neighbours (offsets) that measure channel `ch` around `(r, c)`
/// on the pattern repeated without end, as a bit set (bit `3 (dr + 1) + dc
/// + 1`).
fn stencil(cfa: Cfa, r: usize, c: usize, ch: usize) -> u16 {
    let mut bits = 0u16;
    for dr in -1i64..=1 {
        for dc in -1i64..=1 {
            if (dr, dc) != (0, 0) && cfa.channel_at(r as i64 + dr, c as i64 + dc) == ch {
                bits |= 1 << (3 * (dr + 1) + dc + 1);
            }
        }
    }
    bits
}

/// The offsets and weights of a stencil bit set, scaled by `scale`.
fn offsets(bits: u16, scale: isize) -> impl Iterator<Item = (isize, isize, f64)> {
    (0..9).filter(move |b| bits & (1 << b) != 0).map(move |b| {
        let (dr, dc) = (b as isize / 3 - 1, b as isize % 3 - 1);
        let w = if dr == 0 || dc == 0 { 2.0 } else { 1.0 };
        (dr * scale, dc * scale, w)
    })
}

/// What every pixel's interpolation reads.
struct Inputs<'a> {
    cfa: Cfa,
    mosaic: ArrayView2<'a, f32>,
    variance: Option<ArrayView2<'a, f32>>,
    tracks: Option<&'a TrackChannels>,
    /// Per channel and stencil, the window means of the squared
    /// interpolation error at twice the distance (with a variance).
    bias: [HashMap<u16, WindowMeans>; 3],
}

impl Inputs<'_> {
    fn var_at(&self, p: (usize, usize)) -> f32 {
        self.variance.map_or(0.0, |v| v[p])
    }

    /// The stencil `bits` (its offsets times `scale`) at `(r, c)`: the
    /// weighted mean of the finite neighbours and its noise variance, if
    /// any neighbour is there.
    fn interpolate(&self, r: usize, c: usize, bits: u16, scale: isize) -> Option<(f64, f64)> {
        let (rows, cols) = self.mosaic.dim();
        let (mut sw, mut sv, mut sw2v) = (0.0f64, 0.0f64, 0.0f64);
        for (dr, dc, w) in offsets(bits, scale) {
            let (rr, cc) = (r as isize + dr, c as isize + dc);
            if rr < 0 || cc < 0 || rr as usize >= rows || cc as usize >= cols {
                continue;
            }
            let q = (rr as usize, cc as usize);
            let (v, s2) = (self.mosaic[q], self.var_at(q));
            if !v.is_finite() || !s2.is_finite() {
                continue;
            }
            sw += w;
            sv += w * f64::from(v);
            sw2v += w * w * f64::from(s2);
        }
        (sw > 0.0).then(|| (sv / sw, sw2v / (sw * sw)))
    }
}

/// Per stencil of channel `ch`, the squared error of predicting each pixel
/// of that colour from the stencil twice as wide, less the noise (NaN
/// elsewhere), as window means.
fn bias_maps(inp: &Inputs, ch: usize) -> HashMap<u16, WindowMeans> {
    let (rows, cols) = inp.mosaic.dim();
    let mut keys: Vec<u16> = (0..2)
        .flat_map(|r| (0..2).map(move |c| (r, c)))
        .filter(|&(r, c)| inp.cfa.channel(r, c) != ch)
        .map(|(r, c)| stencil(inp.cfa, r, c, ch))
        .collect();
    keys.sort_unstable();
    keys.dedup();
    keys.into_iter()
        .map(|bits| {
            let map = Array2::from_shape_fn((rows, cols), |(r, c)| {
                if inp.cfa.channel(r, c) != ch {
                    return f64::NAN;
                }
                let (m, s2) = (f64::from(inp.mosaic[[r, c]]), f64::from(inp.var_at((r, c))));
                match inp.interpolate(r, c, bits, 2) {
                    Some((p, sp)) if m.is_finite() && s2.is_finite() => (p - m).powi(2) - s2 - sp,
                    _ => f64::NAN,
                }
            });
            (bits, WindowMeans::new(&map))
        })
        .collect()
}

/// Demosaics `mosaic` (one channel per pixel as `cfa` says) with its
/// variance, combining where given the tracks' own estimates of the other
/// channels (see the module docs). An error when the shapes disagree or the
/// image is smaller than 2x2 (a Bayer block).
pub fn demosaic(
    cfa: Cfa,
    mosaic: ArrayView2<f32>,
    variance: Option<ArrayView2<f32>>,
    tracks: Option<&TrackChannels>,
) -> Result<Planes> {
    let (rows, cols) = mosaic.dim();
    if rows < 2 || cols < 2 {
        return Err(Error::param(
            "cfa",
            format!("a {rows}x{cols} image; valid: at least 2x2 pixels (one Bayer block)"),
        ));
    }
    let shapes_ok = variance.is_none_or(|v| v.dim() == (rows, cols))
        && tracks.is_none_or(|t| {
            t.value
                .iter()
                .chain(&t.variance)
                .all(|a| a.dim() == (rows, cols))
        });
    if !shapes_ok {
        return Err(Error::param(
            "image",
            "the mosaic, its variance and the track channels differ in size",
        ));
    }
    let mut inp = Inputs {
        cfa,
        mosaic,
        variance,
        tracks,
        bias: Default::default(),
    };
    if variance.is_some() {
        inp.bias = std::array::from_fn(|ch| bias_maps(&inp, ch));
    }
    let excess: [Option<WindowMeans>; 3] =
        std::array::from_fn(|ch| tracks.map(|_| track_excess(&inp, ch)));
    let entries: Vec<[Entry; 3]> = (0..rows)
        .into_par_iter()
        .flat_map_iter(|r| {
            let (inp, excess) = (&inp, &excess);
            (0..cols)
                .map(move |c| std::array::from_fn(|ch| entry(inp, excess[ch].as_ref(), r, c, ch)))
                .collect::<Vec<_>>()
        })
        .collect();
    let mut value = Array3::<f32>::zeros((rows, cols, 3));
    let mut var = Array3::<f32>::zeros((rows, cols, 3));
    let mut source = Array3::<u8>::zeros((rows, cols, 3));
    for (i, e) in entries.iter().enumerate() {
        for (ch, &(v, s2, src)) in e.iter().enumerate() {
            value[[i / cols, i % cols, ch]] = v;
            var[[i / cols, i % cols, ch]] = s2;
            source[[i / cols, i % cols, ch]] = src;
        }
    }
    Ok(Planes {
        value,
        variance: variance.is_some().then_some(var),
        source,
    })
}

/// The interpolation of channel `ch` at `(r, c)`, a pixel of another
/// colour: value and variance with its interpolation error term.
fn interpolated(inp: &Inputs, r: usize, c: usize, ch: usize) -> Option<(f64, f64)> {
    let bits = stencil(inp.cfa, r, c, ch);
    inp.interpolate(r, c, bits, 1).map(|(v, s2)| {
        let b2 = inp.bias[ch]
            .get(&bits)
            .map_or(0.0, |w| w.at(r, c, BIAS_HALF_WINDOW).0);
        let b2 = if b2.is_finite() {
            b2.max(0.0) / 2.0
        } else {
            0.0
        };
        (v, s2 + b2)
    })
}

/// The track's own estimate of channel `ch` at `(r, c)`, if it has one.
fn tracked(inp: &Inputs, r: usize, c: usize, ch: usize) -> Option<(f64, f64)> {
    inp.tracks.and_then(|t| {
        let (v, s2) = (t.value[ch][[r, c]], t.variance[ch][[r, c]]);
        (v.is_finite() && s2.is_finite() && s2 > 0.0).then(|| (f64::from(v), f64::from(s2)))
    })
}

/// Window means of the squared disagreement of the tracks' estimates of
/// channel `ch` with its interpolation, beyond their noise (see the module
/// docs), where both exist.
fn track_excess(inp: &Inputs, ch: usize) -> WindowMeans {
    let (rows, cols) = inp.mosaic.dim();
    let map = Array2::from_shape_fn((rows, cols), |(r, c)| {
        if inp.cfa.channel(r, c) == ch {
            return f64::NAN;
        }
        match (interpolated(inp, r, c, ch), tracked(inp, r, c, ch)) {
            (Some((vi, si)), Some((vt, st))) => (vt - vi).powi(2) - st - si,
            _ => f64::NAN,
        }
    });
    WindowMeans::new(&map)
}

/// The value of channel `ch` at `(r, c)` (see the module docs); `excess`
/// from [`track_excess`].
fn entry(inp: &Inputs, excess: Option<&WindowMeans>, r: usize, c: usize, ch: usize) -> Entry {
    if inp.cfa.channel(r, c) == ch {
        return (inp.mosaic[[r, c]], inp.var_at((r, c)), MEASURED);
    }
    let interp = interpolated(inp, r, c, ch);
    let track = tracked(inp, r, c, ch).map(|(v, s2)| {
        let e = excess.map_or(0.0, |w| w.at(r, c, BIAS_HALF_WINDOW).0);
        (v, if e.is_finite() { s2 + e.max(0.0) } else { s2 })
    });
    match (interp, track) {
        (Some((vi, si)), Some((vt, st))) if si > 0.0 => {
            let (wi, wt) = (1.0 / si, 1.0 / st);
            (
                ((vi * wi + vt * wt) / (wi + wt)) as f32,
                (1.0 / (wi + wt)) as f32,
                TRACK_AND_INTERPOLATED,
            )
        }
        (Some((vi, si)), _) => (vi as f32, si as f32, INTERPOLATED),
        (None, Some((vt, st))) => (vt as f32, st as f32, TRACK),
        (None, None) => (f32::NAN, f32::INFINITY, INTERPOLATED),
    }
}

/// The channel `ch` of a `(rows, cols, 3)` array.
pub fn channel(planes: &Array3<f32>, ch: usize) -> ArrayView2<'_, f32> {
    planes.index_axis(Axis(2), ch)
}
