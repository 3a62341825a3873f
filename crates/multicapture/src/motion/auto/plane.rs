//! Single-channel float images with NaN as "no data", bilinear sampling,
//! central-difference gradients and a 2x2 box pyramid: the image algebra the
//! registration and the local matcher share.
//!
//! Coordinates are `(row, col)` with pixel centres at integer positions. A NaN
//! sample means "no valid data" (outside the sensor, saturated, or not covered
//! by any capture) and propagates through sampling, gradients and pyramids, so
//! callers only have to test `is_nan()` once per use.

/// The bilinear taps of coordinate `x` on an axis of `n` pixels: the two
/// pixels `(i0, i1)` and the weight `f` of `i1`; `None` outside
/// `[0, n - 1]`. Every bilinear lookup here ([`Plane::sample`],
/// [`PulledMean::add_translated`], the registration's template) takes its
/// taps from this, so they all give the same samples to the bit.
#[inline]
pub(crate) fn bilinear_taps(x: f64, n: usize) -> Option<(usize, usize, f32)> {
    // Signed integers throughout: on baseline x86-64 a conversion between
    // `f64` and `i64` is one instruction, one with `usize` a dozen (this
    // lookup is the inner loop of the registration). A plane's size fits
    // an `i64`; the values are those of the unsigned arithmetic.
    let last = n.saturating_sub(1) as i64;
    if !(x >= 0.0 && x <= last as f64) {
        return None;
    }
    // `x >= 0` here, so truncation is the floor (and much cheaper than the
    // `floor` call it replaces on baseline x86-64)
    let i0 = (x as i64).min((last - 1).max(0));
    let i1 = (i0 + 1).min(last);
    Some((i0 as usize, i1 as usize, (x - i0 as f64) as f32))
}

/// The [`bilinear_taps`] of successive positions along one axis.
pub(crate) type AxisTaps = Vec<Option<(usize, usize, f32)>>;

/// The taps of `i + shift` on an axis of `n` pixels, for `i` in
/// `0..count`: a translation's taps are the same on every row (or column),
/// so the row-wise paths find them once per shift.
pub(crate) fn shifted_taps(shift: f64, count: usize, n: usize) -> AxisTaps {
    (0..count)
        .map(|i| bilinear_taps(i as f64 + shift, n))
        .collect()
}

/// [`shifted_taps`] with the stretch `run` of positions whose taps are
/// successive pixel pairs `(first + i, first + i + 1)` found once: there a
/// row's bilinear lookups read contiguous runs of its two rows, which the
/// compiler turns into vector arithmetic ([`RowPair::add_run`]).
pub(crate) struct ShiftedTaps {
    /// The taps of every position, as [`shifted_taps`] gives them.
    taps: AxisTaps,
    /// For `i` in `run`: `taps[i] = Some((first + i - run.start, that + 1,
    /// fractions[i - run.start]))`.
    run: std::ops::Range<usize>,
    first: usize,
    fractions: Vec<f32>,
}

impl ShiftedTaps {
    /// The taps of `i + shift` on an axis of `n` pixels, for `i` in
    /// `0..count`, and their longest stretch of successive pixel pairs.
    pub fn new(shift: f64, count: usize, n: usize) -> ShiftedTaps {
        let taps = shifted_taps(shift, count, n);
        let mut best = (0..0, 0);
        let mut i = 0;
        while i < taps.len() {
            let Some((first, second, _)) = taps[i] else {
                i += 1;
                continue;
            };
            if second != first + 1 {
                i += 1;
                continue;
            }
            let start = i;
            while i < taps.len()
                && taps[i].is_some_and(|(a, b, _)| a == first + (i - start) && b == a + 1)
            {
                i += 1;
            }
            if i - start > best.0.len() {
                best = (start..i, first);
            }
        }
        let (run, first) = best;
        let fractions = taps[run.clone()]
            .iter()
            .map(|t| t.map_or(0.0, |(_, _, f)| f))
            .collect();
        ShiftedTaps {
            taps,
            run,
            first,
            fractions,
        }
    }
}

/// `x.round() as usize` (ties away from zero) for `0 <= x < 2^52`, without
/// the `round` call (a library call on baseline x86-64): `x - trunc(x)` is
/// exact there.
#[inline]
pub(crate) fn round_nonnegative(x: f64) -> usize {
    let whole = x as i64;
    let up = x - whole as f64 >= 0.5;
    (whole + i64::from(up)) as usize
}

/// The four pixels and two weights of a bilinear lookup at one position of
/// a `rows x cols` plane ([`bilinear_taps`] on each axis).
#[derive(Debug, Clone, Copy)]
pub(crate) struct Taps {
    r0: usize,
    r1: usize,
    fr: f32,
    c0: usize,
    c1: usize,
    fc: f32,
}

impl Taps {
    /// From the taps of each axis ([`bilinear_taps`] of the row, then of
    /// the column).
    #[inline]
    pub fn from_axes(row: (usize, usize, f32), col: (usize, usize, f32)) -> Taps {
        Taps {
            r0: row.0,
            r1: row.1,
            fr: row.2,
            c0: col.0,
            c1: col.1,
            fc: col.2,
        }
    }

    /// The taps at `(r, c)`; `None` outside `[0, rows-1] x [0, cols-1]`.
    #[inline]
    pub fn at(r: f64, c: f64, rows: usize, cols: usize) -> Option<Taps> {
        Some(Taps::from_axes(
            bilinear_taps(r, rows)?,
            bilinear_taps(c, cols)?,
        ))
    }
}

/// The two rows of a plane that bilinear lookups on one row read: the rows
/// of the taps `(r0, r1, fr)` of [`bilinear_taps`], for lookups with the
/// arithmetic of [`Plane::sample_at`] (the same value to the bit).
#[derive(Clone, Copy)]
pub(crate) struct RowPair<'a> {
    top: &'a [f32],
    bottom: &'a [f32],
    fr: f32,
}

impl<'a> RowPair<'a> {
    /// The rows of `img` at the row taps `taps`.
    #[inline]
    pub fn new(img: &'a Plane, (r0, r1, fr): (usize, usize, f32)) -> RowPair<'a> {
        let cols = img.cols;
        RowPair {
            top: &img.data[r0 * cols..(r0 + 1) * cols],
            bottom: &img.data[r1 * cols..(r1 + 1) * cols],
            fr,
        }
    }

    /// The bilinear sample at the column taps `(c0, c1, fc)`.
    #[inline]
    pub fn sample(&self, (c0, c1, fc): (usize, usize, f32)) -> f32 {
        let (top, bottom) = (self.top, self.bottom);
        let t = top[c0] + (top[c1] - top[c0]) * fc;
        let b = bottom[c0] + (bottom[c1] - bottom[c0]) * fc;
        t + (b - t) * self.fr
    }

    /// The samples at the column taps `cols.taps[i]` for `i` in `range`,
    /// into `out` (NaN where a position has no taps): the values of
    /// [`RowPair::sample`] to the bit, over the run of successive pixel
    /// pairs read as slices (vector arithmetic).
    #[inline]
    pub fn samples_into(&self, cols: &ShiftedTaps, range: std::ops::Range<usize>, out: &mut [f32]) {
        let (lo, hi) = (range.start, range.end);
        let run_start = cols.run.start.clamp(lo, hi);
        let run_end = cols.run.end.clamp(run_start, hi);
        for i in (lo..run_start).chain(run_end..hi) {
            out[i - lo] = cols.taps[i].map_or(f32::NAN, |taps| self.sample(taps));
        }
        let n = run_end - run_start;
        if n == 0 {
            return;
        }
        // (`run_start >= cols.run.start` where the two overlap)
        let a = cols.first + (run_start - cols.run.start);
        let (t0, t1) = (&self.top[a..a + n], &self.top[a + 1..a + 1 + n]);
        let (b0, b1) = (&self.bottom[a..a + n], &self.bottom[a + 1..a + 1 + n]);
        let fractions = &cols.fractions[run_start - cols.run.start..run_end - cols.run.start];
        let fr = self.fr;
        let lookups = t0.iter().zip(t1).zip(b0.iter().zip(b1));
        for ((o, &fc), ((&t0, &t1), (&b0, &b1))) in out[run_start - lo..run_end - lo]
            .iter_mut()
            .zip(fractions)
            .zip(lookups)
        {
            let t = t0 + (t1 - t0) * fc;
            let b = b0 + (b1 - b0) * fc;
            *o = t + (b - t) * fr;
        }
    }

    /// Adds `w` times the samples at the column taps `cols.taps`
    /// ([`RowPair::samples_into`]) to `sum` and `w` to `weight`, where the
    /// sample is not NaN (a skipped NaN adds `0.0`, which leaves a sum that
    /// is never `-0.0` unchanged: the bits of adding only the others).
    #[inline]
    pub fn add_run(&self, sum: &mut [f64], weight: &mut [f64], w: f64, cols: &ShiftedTaps) {
        const CHUNK: usize = 64;
        let mut samples = [0.0f32; CHUNK];
        for start in (0..sum.len()).step_by(CHUNK) {
            let end = (start + CHUNK).min(sum.len());
            let samples = &mut samples[..end - start];
            self.samples_into(cols, start..end, samples);
            for ((s, wt), &v) in sum[start..end]
                .iter_mut()
                .zip(&mut weight[start..end])
                .zip(samples.iter())
            {
                let known = !v.is_nan();
                *s += if known { f64::from(v) * w } else { 0.0 };
                *wt += if known { w } else { 0.0 };
            }
        }
    }
}

/// A `rows x cols` image of `f32`, row-major, NaN where there is no data.
#[derive(Debug, Clone)]
pub(crate) struct Plane {
    pub rows: usize,
    pub cols: usize,
    pub data: Vec<f32>,
}

impl Plane {
    /// An image filled with `value`.
    pub fn filled(rows: usize, cols: usize, value: f32) -> Self {
        Plane {
            rows,
            cols,
            data: vec![value; rows * cols],
        }
    }

    /// The value at integer position `(r, c)` (must be inside).
    #[inline]
    pub fn at(&self, r: usize, c: usize) -> f32 {
        self.data[r * self.cols + c]
    }

    /// Bilinear sample at `(r, c)`; NaN outside `[0, rows-1] x [0, cols-1]` or
    /// where a contributing neighbour is NaN.
    #[inline]
    pub fn sample(&self, r: f64, c: f64) -> f32 {
        match Taps::at(r, c, self.rows, self.cols) {
            Some(taps) => self.sample_at(&taps),
            None => f32::NAN,
        }
    }

    /// The bilinear sample at `taps` (found once for several planes of this
    /// size: the same value as [`Plane::sample`] at their position).
    #[inline]
    pub fn sample_at(&self, taps: &Taps) -> f32 {
        let v00 = self.at(taps.r0, taps.c0);
        let v01 = self.at(taps.r0, taps.c1);
        let v10 = self.at(taps.r1, taps.c0);
        let v11 = self.at(taps.r1, taps.c1);
        let top = v00 + (v01 - v00) * taps.fc;
        let bottom = v10 + (v11 - v10) * taps.fc;
        top + (bottom - top) * taps.fr
    }

    /// Central-difference gradients `(d/drow, d/dcol)`, one-sided at the border;
    /// NaN where a needed neighbour is NaN. (Rows in parallel: every value
    /// is one difference of two pixels, the same on any thread count.)
    pub fn gradient(&self) -> (Plane, Plane) {
        use rayon::prelude::*;
        let (rows, cols) = (self.rows, self.cols);
        let mut gr = Plane::filled(rows, cols, f32::NAN);
        let mut gc = Plane::filled(rows, cols, f32::NAN);
        if rows == 0 || cols == 0 {
            return (gr, gc);
        }
        gr.data
            .par_chunks_mut(cols)
            .zip(gc.data.par_chunks_mut(cols))
            .enumerate()
            .for_each(|(r, (gr_row, gc_row))| self.gradient_row(r, gr_row, gc_row));
        (gr, gc)
    }

    /// Row `r` of [`Plane::gradient`] (the plane must not be empty; the
    /// slices have its column count).
    pub fn gradient_row(&self, r: usize, gr_row: &mut [f32], gc_row: &mut [f32]) {
        let (rows, cols) = (self.rows, self.cols);
        let row = |r: usize| &self.data[r * cols..(r + 1) * cols];
        let here = row(r);
        if rows < 2 {
            gr_row.fill(0.0);
        } else {
            // one-sided at the first and last row
            let (prev, next, central) = if r == 0 {
                (row(0), row(1), false)
            } else if r == rows - 1 {
                (row(r - 1), here, false)
            } else {
                (row(r - 1), row(r + 1), true)
            };
            for ((g, &n), &p) in gr_row.iter_mut().zip(next).zip(prev) {
                *g = if central { 0.5 * (n - p) } else { n - p };
            }
        }
        if cols < 2 {
            gc_row.fill(0.0);
        } else {
            gc_row[0] = here[1] - here[0];
            gc_row[cols - 1] = here[cols - 1] - here[cols - 2];
            for (g, w) in gc_row[1..cols - 1].iter_mut().zip(here.windows(3)) {
                *g = 0.5 * (w[2] - w[0]);
            }
        }
    }

    /// The 2x2 box average (size halved, rounded down). Coarse pixel `i` sits
    /// at fine coordinate `2 i + 0.5`. NaN if any of the four is NaN.
    pub fn downsample(&self) -> Plane {
        use rayon::prelude::*;
        let rows = (self.rows / 2).max(1);
        let cols = (self.cols / 2).max(1);
        let mut out = Plane::filled(rows, cols, f32::NAN);
        out.data
            .par_chunks_mut(cols)
            .enumerate()
            .for_each(|(r, out_row)| {
                let r0 = 2 * r;
                let r1 = (r0 + 1).min(self.rows - 1);
                for (c, o) in out_row.iter_mut().enumerate() {
                    let c0 = 2 * c;
                    let c1 = (c0 + 1).min(self.cols - 1);
                    *o = 0.25
                        * (self.at(r0, c0) + self.at(r0, c1) + self.at(r1, c0) + self.at(r1, c1));
                }
            });
        out
    }

    /// `levels` images, finest first, each the [`Plane::downsample`] of the one before.
    pub fn pyramid(self, levels: usize) -> Vec<Plane> {
        let mut out = vec![self];
        while out.len() < levels {
            let next = out
                .last()
                .map(Plane::downsample)
                .unwrap_or_else(|| unreachable!());
            out.push(next);
        }
        out
    }
}

/// A weighted mean of images pulled back to common coordinates, built one
/// image at a time: `mean(x) = sum_i w_i I_i(p_i(x)) / sum_i w_i` over the
/// images with data at `p_i(x)` (bilinear samples; NaN where none has).
/// Where all the images are known at once, [`pulled_mean`] gives the same
/// mean to the bit a row at a time.
pub(crate) struct PulledMean {
    cols: usize,
    sum: Vec<f64>,
    weight: Vec<f64>,
}

/// Adds `img` with weight `w` to one row's sums, sampled at `position(c)`
/// for column `c`.
#[inline]
fn add_row(
    srow: &mut [f64],
    wrow: &mut [f64],
    img: &Plane,
    w: f64,
    position: impl Fn(usize) -> (f64, f64),
) {
    for (c, (s, wt)) in srow.iter_mut().zip(wrow.iter_mut()).enumerate() {
        let (pr, pc) = position(c);
        let v = img.sample(pr, pc);
        if !v.is_nan() {
            *s += f64::from(v) * w;
            *wt += w;
        }
    }
}

/// [`add_row`] for row `r` at the position `(r + drow, c + dcol)`, with the
/// column taps `col_taps` of `dcol` ([`ShiftedTaps`]): the same samples to
/// the bit (the taps of [`bilinear_taps`] and `Plane::sample`'s arithmetic).
#[inline]
fn add_translated_row(
    srow: &mut [f64],
    wrow: &mut [f64],
    img: &Plane,
    w: f64,
    r: usize,
    drow: f64,
    col_taps: &ShiftedTaps,
) {
    let Some(row_taps) = bilinear_taps(r as f64 + drow, img.rows) else {
        return;
    };
    RowPair::new(img, row_taps).add_run(srow, wrow, w, col_taps);
}

/// One row of the mean: `sum / weight`, NaN where no image had data.
#[inline]
fn mean_row(out: &mut [f32], srow: &[f64], wrow: &[f64]) {
    for (o, (&s, &w)) in out.iter_mut().zip(srow.iter().zip(wrow)) {
        // (the quotient formed either way, so that the loop is a select)
        let mean = (s / w) as f32;
        *o = if w > 0.0 { mean } else { f32::NAN };
    }
}

impl PulledMean {
    pub fn new(rows: usize, cols: usize) -> Self {
        PulledMean {
            cols,
            sum: vec![0.0; rows * cols],
            weight: vec![0.0; rows * cols],
        }
    }

    /// Adds `img` with weight `w`, sampled at `position(r, c)` for the
    /// common pixel `(r, c)` (rows in parallel, each pixel's sum in the
    /// order of the calls: the same bits on any thread count).
    pub fn add(
        &mut self,
        img: &Plane,
        w: f64,
        position: impl Fn(usize, usize) -> (f64, f64) + Sync,
    ) {
        use rayon::prelude::*;
        let cols = self.cols.max(1);
        self.sum
            .par_chunks_mut(cols)
            .zip(self.weight.par_chunks_mut(cols))
            .enumerate()
            .for_each(|(r, (srow, wrow))| add_row(srow, wrow, img, w, |c| position(r, c)));
    }

    /// [`PulledMean::add`] with the position `(r + drow, c + dcol)`, the
    /// same samples (bit for bit), with the row taps found once per row
    /// and the column taps once per call instead of per pixel.
    pub fn add_translated(&mut self, img: &Plane, w: f64, drow: f64, dcol: f64) {
        use rayon::prelude::*;
        let cols = self.cols.max(1);
        // the column taps are the same on every row
        let col_taps = ShiftedTaps::new(dcol, cols, img.cols);
        self.sum
            .par_chunks_mut(cols)
            .zip(self.weight.par_chunks_mut(cols))
            .enumerate()
            .for_each(|(r, (srow, wrow))| {
                add_translated_row(srow, wrow, img, w, r, drow, &col_taps);
            });
    }

    /// Adds `img` with weight `w` through `pull` and returns the mean after
    /// it: the bits of [`PulledMean::add`] (or `add_translated`) and then
    /// [`PulledMean::mean`], in one pass over the sums.
    pub fn add_and_mean(&mut self, img: &Plane, w: f64, pull: Pull<'_>) -> Plane {
        use rayon::prelude::*;
        let cols = self.cols.max(1);
        let rows = self.sum.len() / cols;
        let col_taps = pull.col_taps(cols, img);
        let mut out = Plane::filled(rows, self.cols, f32::NAN);
        out.data
            .par_chunks_mut(cols)
            .zip(self.sum.par_chunks_mut(cols))
            .zip(self.weight.par_chunks_mut(cols))
            .enumerate()
            .for_each(|(r, ((orow, srow), wrow))| {
                pull.add_row(srow, wrow, img, w, r, &col_taps);
                mean_row(orow, srow, wrow);
            });
        out
    }

    /// The mean so far.
    pub fn mean(&self) -> Plane {
        use rayon::prelude::*;
        let cols = self.cols.max(1);
        let rows = self.sum.len() / cols;
        let mut out = Plane::filled(rows, self.cols, f32::NAN);
        out.data
            .par_chunks_mut(cols)
            .zip(self.sum.par_chunks(cols).zip(self.weight.par_chunks(cols)))
            .for_each(|(o, (s, w))| mean_row(o, s, w));
        out
    }
}

/// Where [`pulled_mean`] samples an image for the common pixel `(r, c)`.
#[derive(Clone, Copy)]
pub(crate) enum Pull<'a> {
    /// At `(r + drow, c + dcol)` (the row-wise taps of
    /// [`PulledMean::add_translated`]).
    Translated(f64, f64),
    /// At `position(r, c)`.
    Mapped(&'a (dyn Fn(usize, usize) -> (f64, f64) + Sync)),
}

impl Pull<'_> {
    /// The column taps of a translation on a grid of `cols` columns (the
    /// same on every row; none for a mapped pull).
    fn col_taps(&self, cols: usize, img: &Plane) -> ShiftedTaps {
        match *self {
            Pull::Translated(_, dcol) => ShiftedTaps::new(dcol, cols, img.cols),
            Pull::Mapped(_) => ShiftedTaps::new(0.0, 0, 0),
        }
    }

    /// Adds `img` with weight `w` to row `r`'s sums through this pull
    /// (`col_taps` from [`Pull::col_taps`]).
    #[inline]
    fn add_row(
        &self,
        srow: &mut [f64],
        wrow: &mut [f64],
        img: &Plane,
        w: f64,
        r: usize,
        col_taps: &ShiftedTaps,
    ) {
        match *self {
            Pull::Translated(drow, _) => add_translated_row(srow, wrow, img, w, r, drow, col_taps),
            Pull::Mapped(position) => add_row(srow, wrow, img, w, |c| position(r, c)),
        }
    }
}

/// The [`PulledMean`] of `images` (each with its weight and pull), added in
/// order, to the bit, on a `rows x cols` grid: a row at a time (rows in
/// parallel), so that a row's sums stay in cache while every image is
/// added, instead of one pass over the whole sums per image.
pub(crate) fn pulled_mean(rows: usize, cols: usize, images: &[(&Plane, f64, Pull<'_>)]) -> Plane {
    use rayon::prelude::*;
    let cols_1 = cols.max(1);
    // per image, the column taps of a translation (the same on every row)
    let col_taps: Vec<ShiftedTaps> = images
        .iter()
        .map(|(img, _, pull)| pull.col_taps(cols_1, img))
        .collect();
    let mut out = Plane::filled(rows, cols, f32::NAN);
    out.data.par_chunks_mut(cols_1).enumerate().for_each_init(
        || (vec![0.0f64; cols_1], vec![0.0f64; cols_1]),
        |(srow, wrow), (r, orow)| {
            srow.fill(0.0);
            wrow.fill(0.0);
            for ((img, w, pull), taps) in images.iter().zip(&col_taps) {
                pull.add_row(srow, wrow, img, *w, r, taps);
            }
            mean_row(orow, srow, wrow);
        },
    );
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nonnegative_rounding_is_the_library_rounding() {
        // the largest double below `x`
        let below = |x: f64| f64::from_bits(x.to_bits() - 1);
        for x in [
            0.0,
            below(0.5),
            0.5,
            below(1.0),
            1.5,
            2.5,
            below(2.5),
            7.499_999_999_999_999,
            1e12 + 0.5,
            255.49,
            255.5,
        ] {
            assert_eq!(round_nonnegative(x), x.round() as usize, "{x}");
        }
    }

    /// A textured `rows x cols` plane with a NaN hole at (3, 4).
    fn textured_with_hole(rows: usize, cols: usize) -> Plane {
        let mut img = Plane::filled(rows, cols, 0.0);
        for (i, x) in img.data.iter_mut().enumerate() {
            *x = ((i * 7919) % 101) as f32 * 0.37 - 3.0;
        }
        img.data[3 * cols + 4] = f32::NAN;
        img
    }

    #[test]
    fn translated_pull_gives_the_samples_of_the_general_one() {
        // a textured 9 x 11 image with a NaN hole, pulled by whole,
        // fractional, negative and off-image shifts: the row-wise path must
        // give the general path's sums to the bit
        let (rows, cols) = (9, 11);
        let img = textured_with_hole(rows, cols);
        for &(dr, dc) in &[
            (0.0, 0.0),
            (1.0, -2.0),
            (0.25, 0.6),
            (-1.3, 2.75),
            (7.9, -10.2),
            (20.0, 0.5),
            (2.0, 1e-12),
            (0.5, -1e-12),
            (-0.4, 9.9),
            (0.0, 10.0),
            (0.0, -10.5),
        ] {
            let mut fast = PulledMean::new(rows, cols);
            let mut general = PulledMean::new(rows, cols);
            for w in [1.0, 3.0] {
                fast.add_translated(&img, w, dr, dc);
                general.add(&img, w, |r, c| (r as f64 + dr, c as f64 + dc));
            }
            assert_eq!(fast.sum, general.sum, "shift ({dr}, {dc})");
            assert_eq!(fast.weight, general.weight, "shift ({dr}, {dc})");
        }
    }

    #[test]
    fn row_by_row_mean_is_the_image_by_image_one() {
        // translated and mapped pulls (off-image, fractional, a NaN hole),
        // weights that differ: `pulled_mean` must give the bits of adding
        // the images to a `PulledMean` one at a time
        let (rows, cols) = (9, 11);
        let img = textured_with_hole(rows, cols);
        let mut other = img.clone();
        other.data.reverse();
        let rotate = |r: usize, c: usize| (0.2 + 0.9 * r as f64 - 0.1 * c as f64, c as f64 * 1.05);
        let far = |r: usize, c: usize| (r as f64 + 30.0, c as f64);
        let pulls = [
            (&img, 1.0, Pull::Translated(0.25, 0.6)),
            (&other, 3.0, Pull::Mapped(&rotate)),
            (&img, 2.0, Pull::Translated(-1.3, 2.75)),
            (&other, 0.5, Pull::Mapped(&far)),
            (&img, 1.5, Pull::Translated(20.0, 0.5)),
        ];
        let mut one_at_a_time = PulledMean::new(rows, cols);
        for (p, w, pull) in &pulls {
            match *pull {
                Pull::Translated(dr, dc) => one_at_a_time.add_translated(p, *w, dr, dc),
                Pull::Mapped(f) => one_at_a_time.add(p, *w, f),
            }
        }
        let want = one_at_a_time.mean();
        let got = pulled_mean(rows, cols, &pulls);
        let bits = |p: &Plane| p.data.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&got), bits(&want));
        // the running mean after each image, added and averaged in one pass
        let mut running = PulledMean::new(rows, cols);
        let mut reference = PulledMean::new(rows, cols);
        for (p, w, pull) in &pulls {
            let fused = running.add_and_mean(p, *w, *pull);
            match *pull {
                Pull::Translated(dr, dc) => reference.add_translated(p, *w, dr, dc),
                Pull::Mapped(f) => reference.add(p, *w, f),
            }
            assert_eq!(bits(&fused), bits(&reference.mean()));
        }
        // and it is a mean: some pixels have data, the far pull none
        assert!(got.data.iter().any(|v| !v.is_nan()));
    }

    #[test]
    fn translated_pulls_wider_than_a_chunk_are_the_per_pixel_ones() {
        // rows of several of `add_run`'s chunks, with shifts that leave the
        // run starting or ending inside, before or after a chunk (and
        // none at all): the row-wise path against the general one, to the
        // bit
        let (rows, cols) = (5, 150);
        let img = textured_with_hole(rows, cols);
        for dc in [0.3, -70.6, 70.25, -100.0, 149.5, -149.5, 200.0, -0.5] {
            let mut fast = PulledMean::new(rows, cols);
            let mut general = PulledMean::new(rows, cols);
            fast.add_translated(&img, 2.0, 1.5, dc);
            general.add(&img, 2.0, |r, c| (r as f64 + 1.5, c as f64 + dc));
            assert_eq!(fast.sum, general.sum, "{dc}");
            assert_eq!(fast.weight, general.weight, "{dc}");
        }
    }

    #[test]
    fn a_translation_takes_the_run_of_successive_pixel_pairs() {
        // every tap of a translation but a whole shift's last one (which
        // `bilinear_taps` clamps onto the pair before it) lies in the run
        // that `RowPair::add_run` reads as slices
        let cols = 11;
        for dc in [0.6, -2.25, 4.0, -0.0, 1e-12, 9.9, 0.0, 3.0] {
            let t = ShiftedTaps::new(dc, cols, cols);
            let known = t.taps.iter().flatten().count();
            let clamped = usize::from(dc.fract() == 0.0);
            assert_eq!(t.run.len(), known - clamped, "{dc}");
        }
    }

    #[test]
    fn gradients_are_central_inside_one_sided_at_borders_and_nan_beside_nan() {
        // the definition, pixel by pixel, on textured planes of several
        // shapes (single rows and columns included) with a NaN hole
        for (rows, cols) in [(6, 9), (1, 5), (4, 1), (2, 2), (1, 1)] {
            let mut p = Plane::filled(rows, cols, 0.0);
            for (i, x) in p.data.iter_mut().enumerate() {
                *x = ((i * 7919) % 97) as f32 * 0.41 - 7.0;
            }
            if rows * cols > 4 {
                p.data[rows * cols / 2] = f32::NAN;
            }
            let (gr, gc) = p.gradient();
            let same = |a: f32, b: f32| a == b || (a.is_nan() && b.is_nan());
            for r in 0..rows {
                for c in 0..cols {
                    let want_r = if rows < 2 {
                        0.0
                    } else if r == 0 {
                        p.at(1, c) - p.at(0, c)
                    } else if r == rows - 1 {
                        p.at(r, c) - p.at(r - 1, c)
                    } else {
                        0.5 * (p.at(r + 1, c) - p.at(r - 1, c))
                    };
                    let want_c = if cols < 2 {
                        0.0
                    } else if c == 0 {
                        p.at(r, 1) - p.at(r, 0)
                    } else if c == cols - 1 {
                        p.at(r, c) - p.at(r, c - 1)
                    } else {
                        0.5 * (p.at(r, c + 1) - p.at(r, c - 1))
                    };
                    assert!(same(gr.at(r, c), want_r), "{rows}x{cols} ({r}, {c}) d/drow");
                    assert!(same(gc.at(r, c), want_c), "{rows}x{cols} ({r}, {c}) d/dcol");
                }
            }
        }
    }

    #[test]
    fn bilinear_is_exact_on_a_plane_and_nan_outside() {
        let mut p = Plane::filled(5, 7, 0.0);
        for r in 0..5 {
            for c in 0..7 {
                p.data[r * 7 + c] = 2.0 * r as f32 - 3.0 * c as f32 + 1.0;
            }
        }
        let v = p.sample(3.25, 5.5);
        assert!((v - (2.0 * 3.25 - 3.0 * 5.5 + 1.0)).abs() < 1e-5);
        assert!((p.sample(4.0, 6.0) - (8.0 - 18.0 + 1.0)).abs() < 1e-5);
        assert!(p.sample(-0.01, 2.0).is_nan());
        assert!(p.sample(2.0, 6.01).is_nan());
        let (gr, gc) = p.gradient();
        assert!(gr.data.iter().all(|&g| (g - 2.0).abs() < 1e-5));
        assert!(gc.data.iter().all(|&g| (g + 3.0).abs() < 1e-5));
        // coarse pixel (1, 1) is fine (2.5, 2.5)
        let d = p.downsample();
        assert!((d.at(1, 1) - (2.0 * 2.5 - 3.0 * 2.5 + 1.0)).abs() < 1e-5);
    }
}
