//! Stage 2 of [`crate::colour`]: which captures of a track measure which
//! channel.
//!
//! The tracked estimator reads the pixel nearest to the point's position at
//! each capture ([`crate::estimate::tracked`], nearest sampling) and skips
//! the captures whose displacement is NaN. [`channel_displacement`] turns a
//! displacement field into the field of one channel by making NaN every
//! capture whose nearest pixel is of another colour, so the estimator sees
//! only that channel's samples and needs no change.

use ndarray::{Array4, ArrayView4, Axis};
use rayon::prelude::*;

use super::Cfa;

/// The displacement field that keeps, for the point seen at `(r, c)`, only
/// the captures whose nearest pixel measures `channel` (0 R, 1 G, 2 B), or
/// with `None` the channel of `(r, c)` itself; the others are NaN. The
/// nearest pixel is found exactly as the tracked estimator finds it
/// (`(r as f32 + drow).round()`), and a position off the sensor keeps the
/// pattern's colour there (the estimator drops it anyway).
pub fn channel_displacement(d: ArrayView4<f32>, cfa: Cfa, channel: Option<usize>) -> Array4<f32> {
    let mut out = d.to_owned();
    out.axis_iter_mut(Axis(1))
        .into_par_iter()
        .enumerate()
        .for_each(|(r, mut row)| {
            for k in 0..row.dim().0 {
                for c in 0..row.dim().1 {
                    let (dr, dc) = (row[[k, c, 0]], row[[k, c, 1]]);
                    if !(dr.is_finite() && dc.is_finite()) {
                        continue;
                    }
                    let pr = (r as f32 + dr).round() as i64;
                    let pc = (c as f32 + dc).round() as i64;
                    let want = channel.unwrap_or_else(|| cfa.channel(r, c));
                    if cfa.channel_at(pr, pc) != want {
                        row[[k, c, 0]] = f32::NAN;
                        row[[k, c, 1]] = f32::NAN;
                    }
                }
            }
        });
    out
}
