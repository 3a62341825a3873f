//! Oracle motion fields from the simulator's known motion ("perfect motion
//! vectors" of the paper's Table 1; appendix `realMVF`).
//!
//! `positions[k]` is the scene shift `(drow, dcol)` during capture `k + 1`
//! (the simulator cuts the window at `pos0 - positions[k]`, so scene content
//! moves by `+positions[k]` on the sensor: the crate's sign convention).
//! Interval `t` of a field (between captures `t + 1` and `t + 2`, 1-based) then
//! carries the move `positions[t + 1] - positions[t]`.
//!
//! - [`real_mvf`] is the original's `realMVF` exactly: it writes the move only
//!   over a rectangle that follows the scene patch (offset by the mask border)
//!   at its position *after* the move, zero elsewhere. Its MATLAB loops are
//!   1-based and inclusive: rows `offset_r + p_r ..= rows - offset_r + p_r`
//!   (1-based, `p` the cumulative shift after the move), i.e. 0-based
//!   `offset_r + p_r - 1 ..= rows - offset_r + p_r - 1`, one row more than the
//!   lit `rows - 2 offset_r` patch (69 rows for the paper's 100-row sensor and
//!   offset 16, against the 68 lit rows). Where the rectangle would leave the
//!   sensor the original errors (index < 1) or silently grows its array (index
//!   > rows); we clip it to the sensor instead.
//! - [`oracle_field_global`] is the clean oracle for our own pipeline: every
//!   pixel of interval `t` moves by `positions[t + 1] - positions[t]`.

use super::MotionField;
use crate::error::{Error, Result};

fn check_positions(positions: &[[f64; 2]]) -> Result<()> {
    if positions.is_empty() {
        return Err(Error::param(
            "positions",
            "empty: need one [drow, dcol] per capture".to_string(),
        ));
    }
    if let Some((k, p)) = positions
        .iter()
        .enumerate()
        .find(|(_, p)| !(p[0].is_finite() && p[1].is_finite()))
    {
        return Err(Error::param(
            "positions",
            format!("position {k} is {p:?}: every shift must be finite"),
        ));
    }
    Ok(())
}

/// The original's `realMVF(offsetx, offsety, positions, [rows cols])`: see the
/// module docs. The result has `positions.len() - 1` intervals.
///
/// Errors: empty or non-finite positions, non-integer positions (the
/// original's loops index with them; fractional shifts need
/// [`oracle_field_global`]).
pub fn real_mvf(
    offset_r: usize,
    offset_c: usize,
    positions: &[[f64; 2]],
    rows: usize,
    cols: usize,
) -> Result<MotionField> {
    check_positions(positions)?;
    if let Some((k, p)) = positions
        .iter()
        .enumerate()
        .find(|(_, p)| p[0].fract() != 0.0 || p[1].fract() != 0.0)
    {
        return Err(Error::param(
            "positions",
            format!("position {k} is {p:?}: realMVF needs whole-pixel shifts"),
        ));
    }
    let intervals = positions.len() - 1;
    let mut field = MotionField::zeros(intervals, rows, cols);
    let mut pos = [0.0f64; 2];
    for t in 0..intervals {
        let mv = [
            positions[t + 1][0] - positions[t][0],
            positions[t + 1][1] - positions[t][1],
        ];
        pos[0] += mv[0];
        pos[1] += mv[1];
        // 1-based inclusive MATLAB ranges, converted to 0-based and clipped.
        let (r0, r1) = clipped_range(
            offset_r as f64 + pos[0],
            rows as f64 - offset_r as f64 + pos[0],
            rows,
        );
        let (c0, c1) = clipped_range(
            offset_c as f64 + pos[1],
            cols as f64 - offset_c as f64 + pos[1],
            cols,
        );
        for r in r0..r1 {
            for c in c0..c1 {
                field.set(t, r, c, [mv[0] as f32, mv[1] as f32]);
            }
        }
    }
    Ok(field)
}

/// The 1-based inclusive range `first..=last` as a 0-based half-open range
/// clipped to `0..len` (empty when it misses the sensor).
fn clipped_range(first: f64, last: f64, len: usize) -> (usize, usize) {
    let start = (first - 1.0).max(0.0);
    let end = last.min(len as f64);
    if end <= start {
        (0, 0)
    } else {
        (start as usize, end as usize)
    }
}

/// The clean oracle: every pixel of interval `t` moves by
/// `positions[t + 1] - positions[t]` (whole or fractional pixels).
///
/// Errors: empty or non-finite positions.
pub fn oracle_field_global(
    positions: &[[f64; 2]],
    rows: usize,
    cols: usize,
) -> Result<MotionField> {
    check_positions(positions)?;
    let intervals = positions.len() - 1;
    let mut field = MotionField::zeros(intervals, rows, cols);
    for t in 0..intervals {
        let mv = [
            (positions[t + 1][0] - positions[t][0]) as f32,
            (positions[t + 1][1] - positions[t][1]) as f32,
        ];
        for r in 0..rows {
            for c in 0..cols {
                field.set(t, r, c, mv);
            }
        }
    }
    Ok(field)
}

#[cfg(test)]
mod tests {
    use super::super::reference;
    use super::*;

    #[test]
    #[ignore = "needs ../shared/reference"]
    fn real_mvf_matches_reference_exactly() {
        for name in reference::FOLDERS {
            let dir = reference::folder(name);
            let positions = reference::positions(&dir);
            let off = reference::param(&dir, "off") as usize;
            let f = real_mvf(off, off, &positions, 100, 100).unwrap();
            assert_eq!(f, reference::field(&dir, "mvf_oracle.npy"), "{name}");
        }
    }

    #[test]
    fn real_mvf_covers_the_shifted_patch_one_based() {
        // Two captures, move (1, 2): the rectangle is 1-based rows
        // 2+1 ..= 10-2+1 = 3..=9, cols 2+2 ..= 10-2+2 = 4..=10.
        let f = real_mvf(2, 2, &[[0.0, 0.0], [1.0, 2.0]], 10, 10).unwrap();
        for r in 0..10 {
            for c in 0..10 {
                let inside = (2..=8).contains(&r) && (3..=9).contains(&c);
                let want = if inside { [1.0, 2.0] } else { [0.0, 0.0] };
                assert_eq!(f.get(0, r, c), want, "({r}, {c})");
            }
        }
        // Clipped instead of failing when the rectangle leaves the sensor.
        let f = real_mvf(0, 0, &[[0.0, 0.0], [-1.0, 3.0]], 4, 4).unwrap();
        assert_eq!(f.get(0, 0, 3), [-1.0, 3.0]);
        assert_eq!(f.get(0, 3, 3), [0.0, 0.0]);
        assert_eq!(f.get(0, 0, 1), [0.0, 0.0]);
    }

    #[test]
    fn rejects_bad_positions() {
        assert!(real_mvf(0, 0, &[], 4, 4).is_err());
        assert!(real_mvf(0, 0, &[[0.0, 0.0], [0.5, 0.0]], 4, 4).is_err());
        assert!(oracle_field_global(&[[0.0, f64::NAN]], 4, 4).is_err());
    }

    #[test]
    fn global_oracle_moves_every_pixel() {
        let f = oracle_field_global(&[[0.0, 0.0], [0.0, 0.0], [0.5, -1.0]], 3, 3).unwrap();
        assert_eq!(f.intervals(), 2);
        assert_eq!(f.get(0, 2, 2), [0.0, 0.0]);
        assert_eq!(f.get(1, 0, 1), [0.5, -1.0]);
    }
}
