//! The per-pixel estimators over a run of pixels at once (DESIGN.md
//! section 2, estimators 1-4; the sweep of [`super::ramp`]).
//!
//! [`super::ramp::blue_segments`] walks one pixel's increments at a time.
//! Here the increments of up to [`CHUNK`] neighbouring pixels of one row are
//! laid out capture-major (a structure of arrays: `d[k * CHUNK + j]` is
//! pixel `j`'s increment of capture `k + 1`) and every step of the sweep is
//! applied to all of them together, so that each step is a loop over pixels
//! without branches that the compiler turns into vector instructions
//! ([`blue_chunk`] is compiled twice, for the baseline x86-64 and for AVX2,
//! and the one the processor supports is chosen at run time).
//!
//! The arithmetic is the per-pixel sweep's, operation for operation and in
//! the same order, so the results are the same bits (tested against
//! [`super::ramp::blue_segments`] on every pixel). Two facts make it cheap:
//!
//! - the pilot pass's covariance does not depend on the data (its shot
//!   variance is the dark term), so its pivots and forward-solved ones are
//!   computed once per chunk ([`PilotChain`]) and each pixel only carries
//!   its forward-solved data;
//! - a pixel's saturated reads are a mask: a step leaves a masked pixel's
//!   state as it was (a select, not a branch), which for a non-destructive
//!   ramp is the per-pixel sweep's stop at the first saturated read.

use super::SATURATION_REL_TOL;
use super::ramp::{MIN_SHOT_VAR_E2, ReadNoise};
use crate::stack::CaptureStack;

/// Pixels per chunk: the chunk's increments, masks and sweep state (about
/// `(2 N + 8) * CHUNK * 8` bytes) stay in the core's L2 cache.
pub(crate) const CHUNK: usize = 256;

/// The increments of a run of pixels of one row, capture-major.
pub(crate) struct Chunk {
    /// Captures `N`.
    n: usize,
    /// Pixels in the chunk (at most [`CHUNK`]).
    pub(crate) width: usize,
    /// `d[k * CHUNK + j]`: charge of capture `k + 1` at pixel `j`, electrons
    /// (as [`CaptureStack::pixel_increments_e`] gives it).
    pub(crate) d: Vec<f64>,
    /// `usable[k * CHUNK + j]`: whether the increment enters the estimate
    /// (before the first saturated read of a non-destructive ramp; an
    /// unsaturated frame of a destructive one).
    pub(crate) usable: Vec<bool>,
    /// The charge in the well at read 1 of each pixel (the lower bound given
    /// where no increment is usable).
    pub(crate) well1: Vec<f64>,
    /// Scratch: the previous read's well charge.
    well_prev: Vec<f64>,
}

impl Chunk {
    /// An empty chunk for stacks of `n` captures.
    pub(crate) fn new(n: usize) -> Chunk {
        Chunk {
            n,
            width: 0,
            d: vec![0.0; n * CHUNK],
            usable: vec![false; n * CHUNK],
            well1: vec![0.0; CHUNK],
            well_prev: vec![0.0; CHUNK],
        }
    }

    /// Captures `N`.
    pub(crate) fn captures(&self) -> usize {
        self.n
    }

    /// Pixel `j`'s increment of capture `k + 1`.
    #[inline]
    pub(crate) fn at(&self, k: usize, j: usize) -> f64 {
        self.d[k * CHUNK + j]
    }

    /// Whether pixel `j`'s increment of capture `k + 1` is usable.
    #[inline]
    pub(crate) fn usable_at(&self, k: usize, j: usize) -> bool {
        self.usable[k * CHUNK + j]
    }

    /// Loads pixels `col0..col0 + width` of `row`: the same values as
    /// [`CaptureStack::pixel_increments_e`] (to the bit) and the saturation
    /// test of the per-pixel estimators at `saturation_e`.
    pub(crate) fn load(
        &mut self,
        stack: &CaptureStack,
        row: usize,
        col0: usize,
        width: usize,
        saturation_e: f64,
    ) {
        debug_assert!(width <= CHUNK && self.n == stack.captures());
        self.width = width;
        let threshold = saturation_e * (1.0 - SATURATION_REL_TOL);
        let destructive = stack.meta().mode == crate::ReadMode::Destructive;
        for k in 0..self.n {
            let at = k * CHUNK..k * CHUNK + width;
            let d = &mut self.d[at.clone()];
            stack.chunk_wells_e(k + 1, row, col0, d);
            if k == 0 {
                self.well1[..width].copy_from_slice(d);
            }
            // the saturation test on the well (a non-destructive ramp ends
            // at its first saturated read) and, non-destructive, the
            // increment well_k - well_{k-1} (well_0 = 0), in one pass
            let (before, usable) = self.usable.split_at_mut(k * CHUNK);
            let usable = &mut usable[..width];
            let well_prev = &mut self.well_prev[..width];
            if destructive {
                for (u, &well) in usable.iter_mut().zip(d.iter()) {
                    *u = well < threshold;
                }
            } else if k == 0 {
                for ((u, &well), p) in usable.iter_mut().zip(d.iter()).zip(well_prev) {
                    *u = well < threshold;
                    *p = well;
                }
            } else {
                let was_usable = &before[(k - 1) * CHUNK..(k - 1) * CHUNK + width];
                for (((u, x), p), &was) in usable.iter_mut().zip(d).zip(well_prev).zip(was_usable) {
                    let well = *x;
                    *u = was & (well < threshold);
                    *x = well - *p;
                    *p = well;
                }
            }
        }
    }
}

impl Chunk {
    /// Loads only what `first` reads of pixels `col0..col0 + width` of
    /// `row`: the increment of capture 1 (the well at read 1), as
    /// [`Chunk::load`] gives it; the other captures are not read.
    pub(crate) fn load_first(
        &mut self,
        stack: &CaptureStack,
        row: usize,
        col0: usize,
        width: usize,
    ) {
        debug_assert!(width <= CHUNK && self.n == stack.captures());
        self.width = width;
        let d = &mut self.d[..width];
        stack.chunk_wells_e(1, row, col0, d);
        self.well1[..width].copy_from_slice(d);
    }
}

/// One pixel's estimate, electrons (dark removed): the output of a chunk.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub(crate) struct PixelBlue {
    /// Mean signal per capture.
    pub(crate) mu_e: f64,
    /// Its variance (`+inf` where no increment was usable).
    pub(crate) var_e2: f64,
    /// Goodness of fit.
    pub(crate) chi2: f64,
    /// Degrees of freedom of `chi2`.
    pub(crate) dof: usize,
    /// Increments used.
    pub(crate) kept: usize,
}

/// `if keep { new } else { old }` as a bitwise blend. Written as a select,
/// the sweeps' `state = if keep { new } else { state }` lets the compiler
/// drop the store where `keep` is false, and the vectorized loop then uses
/// masked stores (`vmaskmovpd`), which on AMD processors cost about as
/// much as the rest of the step together; the blend keeps every store
/// unconditional. The same bits as the select.
#[inline(always)]
fn pick(keep: bool, new: f64, old: f64) -> f64 {
    let mask = u64::from(keep).wrapping_neg();
    f64::from_bits((new.to_bits() & mask) | (old.to_bits() & !mask))
}

/// The pilot pass's covariance factors, which depend on the captures and
/// the noise only: per capture `k`, the LDL' multiplier `l_k`, the
/// forward-solved one `u_k`, `1 / D_k`, and the information after `k + 1`
/// increments.
struct PilotChain {
    l: Vec<f64>,
    u: Vec<f64>,
    inv: Vec<f64>,
    info: Vec<f64>,
}

/// The floored shot variance of one increment, as
/// [`super::ramp::segment_stats`] floors it.
#[inline(always)]
fn floored_shot(shot_var_e2: f64) -> f64 {
    if shot_var_e2.is_finite() {
        shot_var_e2.max(MIN_SHOT_VAR_E2)
    } else {
        MIN_SHOT_VAR_E2
    }
}

impl PilotChain {
    fn new(n: usize, dark_e: f64, noise: &ReadNoise) -> PilotChain {
        let s = floored_shot(dark_e);
        let r = noise.read_var_e2;
        let mut p = PilotChain {
            l: Vec::with_capacity(n),
            u: Vec::with_capacity(n),
            inv: Vec::with_capacity(n),
            info: Vec::with_capacity(n),
        };
        let (mut inv, mut u, mut info) = (0.0f64, 0.0f64, 0.0f64);
        for k in 0..n {
            let (l, pivot) = if k == 0 {
                u = 1.0;
                (0.0, s + noise.reset_var_e2 + r)
            } else {
                let l = -r * inv;
                u = 1.0 - l * u;
                (l, s + 2.0 * r + l * r)
            };
            inv = 1.0 / pivot;
            info += u * u * inv;
            p.l.push(l);
            p.u.push(u);
            p.inv.push(inv);
            p.info.push(info);
        }
        p
    }
}

/// The sweep state of every pixel of a chunk.
struct SweepState {
    inv: [f64; CHUNK],
    u: [f64; CHUNK],
    z: [f64; CHUNK],
    info: [f64; CHUNK],
    score: [f64; CHUNK],
    quad: [f64; CHUNK],
    shot: [f64; CHUNK],
    len: [u32; CHUNK],
}

impl SweepState {
    fn new() -> Box<SweepState> {
        Box::new(SweepState {
            inv: [0.0; CHUNK],
            u: [0.0; CHUNK],
            z: [0.0; CHUNK],
            info: [0.0; CHUNK],
            score: [0.0; CHUNK],
            quad: [0.0; CHUNK],
            shot: [0.0; CHUNK],
            len: [0; CHUNK],
        })
    }
}

/// Reusable scratch of [`blue_chunk`] for one thread.
pub(crate) struct BlueScratch {
    pilot: Option<(usize, PilotChain)>,
    state: Box<SweepState>,
}

impl BlueScratch {
    /// Scratch for chunks of any width.
    pub(crate) fn new() -> BlueScratch {
        BlueScratch {
            pilot: None,
            state: SweepState::new(),
        }
    }
}

/// The BLUE of every pixel of `chunk` into `out` (one entry per pixel),
/// the same bits as [`super::ramp::blue_segments`] of each pixel's usable
/// increments as one segment from the reset read, with the same fallback
/// where none is usable (the first read, variance `+inf`).
pub(crate) fn blue_chunk(
    chunk: &Chunk,
    dark_e: f64,
    noise: &ReadNoise,
    scratch: &mut BlueScratch,
    out: &mut [PixelBlue],
) {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the processor has AVX2 (checked just above).
            unsafe { blue_chunk_avx2(chunk, dark_e, noise, scratch, out) };
            return;
        }
    }
    blue_chunk_portable(chunk, dark_e, noise, scratch, out);
}

/// [`blue_chunk`] compiled for AVX2 (4 `f64` lanes).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn blue_chunk_avx2(
    chunk: &Chunk,
    dark_e: f64,
    noise: &ReadNoise,
    scratch: &mut BlueScratch,
    out: &mut [PixelBlue],
) {
    blue_chunk_portable(chunk, dark_e, noise, scratch, out);
}

/// [`blue_chunk`] for the target's baseline instruction set.
#[inline(always)]
fn blue_chunk_portable(
    chunk: &Chunk,
    dark_e: f64,
    noise: &ReadNoise,
    scratch: &mut BlueScratch,
    out: &mut [PixelBlue],
) {
    let n = chunk.n;
    if scratch.pilot.as_ref().is_none_or(|(m, _)| *m != n) {
        scratch.pilot = Some((n, PilotChain::new(n, dark_e, noise)));
    }
    let (_, pilot) = scratch.pilot.as_ref().expect("set above");
    let st = &mut *scratch.state;
    if noise.destructive {
        destructive_passes(chunk, dark_e, noise, st);
    } else {
        pilot_pass(chunk, dark_e, pilot, st);
        final_pass(chunk, dark_e, noise, st);
    }
    for (j, o) in out[..chunk.width].iter_mut().enumerate() {
        let len = st.len[j] as usize;
        *o = if len == 0 || st.info[j] <= 0.0 {
            PixelBlue {
                mu_e: chunk.well1[j] - dark_e,
                var_e2: f64::INFINITY,
                chi2: 0.0,
                dof: 0,
                kept: 0,
            }
        } else {
            let mu = st.score[j] / st.info[j];
            PixelBlue {
                mu_e: mu,
                var_e2: 1.0 / st.info[j],
                chi2: (st.quad[j] - mu * st.score[j]).max(0.0),
                dof: len - 1,
                kept: len,
            }
        };
    }
}

/// The non-destructive pilot sweep (shot variance = the dark term): sets
/// each pixel's shot variance for the final pass, `max(mu_pilot, 0) +
/// dark`, and its number of usable increments.
#[inline(always)]
fn pilot_pass(chunk: &Chunk, dark_e: f64, pilot: &PilotChain, st: &mut SweepState) {
    let w = chunk.width;
    // the first increment: z = x
    for j in 0..w {
        let x = chunk.d[j] - dark_e;
        let ok = chunk.usable[j];
        st.z[j] = if ok { x } else { 0.0 };
        st.score[j] = if ok {
            0.0 + pilot.u[0] * x * pilot.inv[0]
        } else {
            0.0
        };
        st.len[j] = u32::from(ok);
    }
    for k in 1..chunk.n {
        let (l, u, inv) = (pilot.l[k], pilot.u[k], pilot.inv[k]);
        let d = &chunk.d[k * CHUNK..k * CHUNK + w];
        let ok = &chunk.usable[k * CHUNK..k * CHUNK + w];
        for j in 0..w {
            let z = (d[j] - dark_e) - l * st.z[j];
            let score = st.score[j] + u * z * inv;
            st.z[j] = pick(ok[j], z, st.z[j]);
            st.score[j] = pick(ok[j], score, st.score[j]);
            st.len[j] += u32::from(ok[j]);
        }
    }
    for j in 0..w {
        let len = st.len[j] as usize;
        // the pilot's information after `len` increments (its pivots are
        // every pixel's); no increment: no final pass (shot unused)
        let info = if len == 0 { 0.0 } else { pilot.info[len - 1] };
        let mu = st.score[j] / info;
        st.shot[j] = floored_shot(mu.max(0.0) + dark_e);
    }
}

/// The non-destructive final sweep at each pixel's own shot variance.
#[inline(always)]
fn final_pass(chunk: &Chunk, dark_e: f64, noise: &ReadNoise, st: &mut SweepState) {
    let w = chunk.width;
    let (r, r0) = (noise.read_var_e2, noise.reset_var_e2);
    // the first increment: u = 1, z = x, pivot from the reset read
    for j in 0..w {
        let x = chunk.d[j] - dark_e;
        let inv = 1.0 / (st.shot[j] + r0 + r);
        let ok = chunk.usable[j];
        st.inv[j] = inv;
        st.u[j] = 1.0;
        st.z[j] = x;
        // `0.0 + ...` as the per-pixel sweep's sums start (-0.0 becomes 0.0)
        st.info[j] = if ok { 0.0 + inv } else { 0.0 };
        st.score[j] = if ok { 0.0 + x * inv } else { 0.0 };
        st.quad[j] = if ok { 0.0 + x * x * inv } else { 0.0 };
    }
    for k in 1..chunk.n {
        let d = &chunk.d[k * CHUNK..k * CHUNK + w];
        let ok = &chunk.usable[k * CHUNK..k * CHUNK + w];
        for j in 0..w {
            let x = d[j] - dark_e;
            let l = -r * st.inv[j];
            let u = 1.0 - l * st.u[j];
            let z = x - l * st.z[j];
            let inv = 1.0 / (st.shot[j] + 2.0 * r + l * r);
            let info = st.info[j] + u * u * inv;
            let score = st.score[j] + u * z * inv;
            let quad = st.quad[j] + z * z * inv;
            let keep = ok[j];
            st.inv[j] = pick(keep, inv, st.inv[j]);
            st.u[j] = pick(keep, u, st.u[j]);
            st.z[j] = pick(keep, z, st.z[j]);
            st.info[j] = pick(keep, info, st.info[j]);
            st.score[j] = pick(keep, score, st.score[j]);
            st.quad[j] = pick(keep, quad, st.quad[j]);
        }
    }
}

/// Both passes of the destructive estimate (independent frames plus a
/// common bias term: Sherman-Morrison, as [`super::ramp::segment_stats`]).
#[inline(always)]
fn destructive_passes(chunk: &Chunk, dark_e: f64, noise: &ReadNoise, st: &mut SweepState) {
    let w = chunk.width;
    // the data's sums, shared by both passes (in `z` and `quad` for now)
    for j in 0..w {
        st.z[j] = 0.0;
        st.quad[j] = 0.0;
        st.len[j] = 0;
    }
    for k in 0..chunk.n {
        let d = &chunk.d[k * CHUNK..k * CHUNK + w];
        let ok = &chunk.usable[k * CHUNK..k * CHUNK + w];
        for j in 0..w {
            let x = d[j] - dark_e;
            let (sum, sum2) = (st.z[j] + x, st.quad[j] + x * x);
            st.z[j] = pick(ok[j], sum, st.z[j]);
            st.quad[j] = pick(ok[j], sum2, st.quad[j]);
            st.len[j] += u32::from(ok[j]);
        }
    }
    let (r, c) = (noise.read_var_e2, noise.reset_var_e2);
    let stats = |shot: f64, sum: f64, sum2: f64, len: u32| {
        let v = floored_shot(shot) + r;
        let a = f64::from(len) / v;
        let sr = sum / v;
        let qr = sum2 / v;
        let k = 1.0 + c * a;
        (a / k, sr / k, qr - c * sr * sr / k)
    };
    for j in 0..w {
        let (sum, sum2, len) = (st.z[j], st.quad[j], st.len[j]);
        let (info, score, _) = stats(dark_e, sum, sum2, len);
        let mu = score / info;
        let (info, score, quad) = stats(mu.max(0.0) + dark_e, sum, sum2, len);
        st.info[j] = info;
        st.score[j] = score;
        st.quad[j] = quad;
    }
}

#[cfg(test)]
mod tests;
