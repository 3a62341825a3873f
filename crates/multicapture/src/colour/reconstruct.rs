//! [`reconstruct_colour`]: the four stages of [`crate::colour`] in order.

use std::time::Instant;

use ndarray::{Array2, Array3, Array4, ArrayView4};

use super::demosaic::{Planes, TrackChannels, demosaic};
use super::{Cfa, bin, mask};
use crate::error::{Error, Result};
use crate::estimate::fallback::{Choice, FallbackOptions, reconstruct_with_fallback};
use crate::estimate::tracked::{TrackedOptions, reconstruct_tracked};
use crate::pipeline::{
    AUTO_MIN_SIDE, EstimatorKind, JUMP_SIGMA, MotionMethod, ReconstructOptions, ReconstructOutput,
    StageTime,
};
use crate::progress::Progress;
use crate::stack::CaptureStack;

/// What [`reconstruct_colour`] returns.
#[derive(Debug, Clone)]
pub struct ColourReconstruction {
    /// Linear camera RGB in DV at the full exposure, `(rows, cols, 3)`.
    pub rgb_dv: Array3<f32>,
    /// Its variance per channel, DV^2 (for the estimators that have one).
    pub variance_dv2: Option<Array3<f32>>,
    /// Where each value came from ([`super::demosaic::MEASURED`] and the
    /// other codes of [`super::demosaic`]).
    pub source: Array3<u8>,
    /// The mosaic (each pixel's own channel) with the motion, choice and
    /// timings of the run, as [`crate::pipeline::reconstruct`] gives them.
    pub mosaic: ReconstructOutput,
}

/// The grid of the luminance that the motion stage runs on (stage 1 of
/// [`crate::colour`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum LuminanceGrid {
    /// The sum of the 2x2 block at every pixel: full resolution (the
    /// default).
    #[default]
    Box,
    /// The sums of disjoint 2x2 blocks: half resolution, independent noise;
    /// its field is interpolated and doubled.
    Binned,
}

/// Reconstructs a mosaic stack (its sidecar names a CFA) in colour (see
/// [`crate::colour`]), motion on the [`LuminanceGrid::Box`] luminance. The
/// paper's estimator has no colour version: an error. `truth_field` as for
/// [`crate::pipeline::reconstruct`].
pub fn reconstruct_colour(
    stack: &CaptureStack,
    truth_field: Option<ArrayView4<f32>>,
    opts: &ReconstructOptions,
    progress: &dyn Progress,
) -> Result<ColourReconstruction> {
    reconstruct_colour_on(stack, truth_field, opts, LuminanceGrid::Box, progress)
}

/// [`reconstruct_colour`] with the motion stage on the luminance `grid`.
pub fn reconstruct_colour_on(
    stack: &CaptureStack,
    truth_field: Option<ArrayView4<f32>>,
    opts: &ReconstructOptions,
    grid: LuminanceGrid,
    progress: &dyn Progress,
) -> Result<ColourReconstruction> {
    let cfa = stack.meta().cfa.ok_or_else(|| {
        Error::param(
            "cfa",
            "the stack's sidecar names no colour filter array; a monochrome stack goes through pipeline::reconstruct",
        )
    })?;
    if opts.estimator == EstimatorKind::Paper {
        return Err(Error::param(
            "estimator",
            "the paper's estimator has no colour version (its tracks ignore the colour pattern); valid for a colour stack: blue, liu, first, last",
        ));
    }
    crate::limits::check_memory(
        format!(
            "reconstructing a {}x{}x{} colour stack with --estimator {} --motion {}",
            stack.captures() + 1,
            stack.rows(),
            stack.cols(),
            opts.estimator.name(),
            opts.motion.name()
        ),
        crate::pipeline::working_memory_bytes(stack, opts),
    )?;
    let mosaic = if opts.estimator == EstimatorKind::Blue && opts.motion != MotionMethod::None {
        tracked_mosaic(stack, cfa, truth_field, opts.motion, grid, progress)?
    } else {
        (
            crate::pipeline::reconstruct(stack, None, opts, progress)?,
            None,
        )
    };
    let (out, tracks) = mosaic;
    let start = Instant::now();
    let rec = &out.reconstruction;
    let planes = demosaic(
        cfa,
        rec.image_dv.view(),
        rec.variance_dv2.as_ref().map(|v| v.view()),
        tracks.as_ref(),
    )?;
    let Planes {
        value,
        variance,
        source,
    } = planes;
    let mut out = out;
    out.timings.push(StageTime {
        stage: "demosaic",
        seconds: start.elapsed().as_secs_f64(),
    });
    Ok(ColourReconstruction {
        rgb_dv: value,
        variance_dv2: variance,
        source,
        mosaic: out,
    })
}

/// Blue along tracks: motion from the binned luminance, each pixel's own
/// channel through the estimator (auto: with its fallback), and the other
/// channels from the same tracks.
fn tracked_mosaic(
    stack: &CaptureStack,
    cfa: Cfa,
    truth_field: Option<ArrayView4<f32>>,
    motion: MotionMethod,
    grid: LuminanceGrid,
    progress: &dyn Progress,
) -> Result<(ReconstructOutput, Option<TrackChannels>)> {
    let mut timings = Vec::new();
    let start = Instant::now();
    let (displacement, local) = colour_motion(stack, truth_field, motion, grid, progress)?;
    timings.push(StageTime {
        stage: "motion",
        seconds: start.elapsed().as_secs_f64(),
    });
    let start = Instant::now();
    let tracked = TrackedOptions {
        jump_sigma: Some(JUMP_SIGMA),
        ..TrackedOptions::default()
    };
    let own = mask::channel_displacement(displacement.view(), cfa, None);
    let (reconstruction, choice) = if motion == MotionMethod::Auto {
        let fopts = FallbackOptions {
            same_colour_step_px: 2,
            ..FallbackOptions::default()
        };
        let (rec, choice) = reconstruct_with_fallback(
            stack,
            own.view(),
            local.as_ref(),
            &tracked,
            &fopts,
            progress,
        )?;
        (rec, Some(choice))
    } else {
        (
            reconstruct_tracked(stack, own.view(), &tracked, progress)?,
            None,
        )
    };
    drop(own);
    let mut tracks = other_channels(
        stack,
        cfa,
        displacement.view(),
        &tracked,
        choice.as_ref().zip(local.as_ref()),
        progress,
    )?;
    if motion == MotionMethod::Auto {
        inflate_like_own_channel(&mut tracks, &reconstruction, cfa);
    }
    timings.push(StageTime {
        stage: "estimate",
        seconds: start.elapsed().as_secs_f64(),
    });
    let out = ReconstructOutput {
        reconstruction,
        displacement: Some(displacement),
        paper_field: None,
        timings,
        choice,
    };
    Ok((out, Some(tracks)))
}

/// The full-resolution displacement field and, with auto motion, where it
/// chose local trajectories: the truth (oracle) at full resolution, the
/// motion stage (auto, or the paper's matcher) on the luminance `grid`.
fn colour_motion(
    stack: &CaptureStack,
    truth_field: Option<ArrayView4<f32>>,
    motion: MotionMethod,
    grid: LuminanceGrid,
    progress: &dyn Progress,
) -> Result<(Array4<f32>, Option<Array2<bool>>)> {
    let (rows, cols) = (stack.rows(), stack.cols());
    match motion {
        MotionMethod::Oracle => Ok((
            crate::pipeline::truth_displacement(stack, truth_field)?,
            None,
        )),
        MotionMethod::Auto if grid == LuminanceGrid::Box => {
            let lum = bin::box_luminance(stack)?;
            check_auto_size(&lum, rows, cols)?;
            let auto = crate::motion::auto::estimate_motion(
                &lum,
                &crate::motion::auto::AutoMotionOptions::default(),
                progress,
            )?;
            Ok((auto.displacement, Some(auto.local_mask)))
        }
        MotionMethod::Paper if grid == LuminanceGrid::Box => {
            let lum = bin::box_luminance(stack)?;
            let field = crate::pipeline::paper_block_match_stack(&lum, progress)?;
            let tracks = crate::tracks::convert(&field);
            Ok((
                crate::pipeline::displacement_from_tracks(&tracks, lum.captures(), rows, cols),
                None,
            ))
        }
        MotionMethod::Auto => {
            let binned = bin::binned_luminance(stack)?;
            check_auto_size(&binned, rows, cols)?;
            let auto = crate::motion::auto::estimate_motion(
                &binned,
                &crate::motion::auto::AutoMotionOptions::default(),
                progress,
            )?;
            Ok((
                bin::upscale_displacement(auto.displacement.view(), rows, cols),
                Some(bin::upscale_mask(&auto.local_mask, rows, cols)),
            ))
        }
        MotionMethod::Paper => {
            let binned = bin::binned_luminance(stack)?;
            let field = crate::pipeline::paper_block_match_stack(&binned, progress)?;
            let tracks = crate::tracks::convert(&field);
            let d = crate::pipeline::displacement_from_tracks(
                &tracks,
                binned.captures(),
                binned.rows(),
                binned.cols(),
            );
            Ok((bin::upscale_displacement(d.view(), rows, cols), None))
        }
        MotionMethod::None => Err(Error::param(
            "motion",
            "none: the per-pixel estimators need no motion stage",
        )),
    }
}

/// Auto motion needs its luminance stack to be at least
/// [`AUTO_MIN_SIDE`] pixels on each side.
fn check_auto_size(lum: &CaptureStack, rows: usize, cols: usize) -> Result<()> {
    if lum.rows() >= AUTO_MIN_SIDE && lum.cols() >= AUTO_MIN_SIDE {
        return Ok(());
    }
    Err(Error::param(
        "motion",
        format!(
            "auto on a colour stack runs on its 2x2 luminance, which needs a mosaic of at least {0}x{0} pixels ({1}x{1} on the binned grid); this is {rows}x{cols}; valid for smaller frames: --motion none or oracle",
            AUTO_MIN_SIDE,
            2 * AUTO_MIN_SIDE
        ),
    ))
}

/// Where the fallback's variance of the pixel's own channel exceeds its
/// track's noise variance (the bias it found: misregistration, model
/// error), the tracks' other channels, read along the same motion, get the
/// same factor on their variance (at least 1). `tracks` holds every
/// channel's track, the own one included.
fn inflate_like_own_channel(
    tracks: &mut TrackChannels,
    own: &crate::estimate::Reconstruction,
    cfa: Cfa,
) {
    let Some(var) = own.variance_dv2.as_ref() else {
        return;
    };
    let (rows, cols) = var.dim();
    for r in 0..rows {
        for c in 0..cols {
            let mine = cfa.channel(r, c);
            let factor = f64::from(var[[r, c]]) / f64::from(tracks.variance[mine][[r, c]]);
            if !(factor.is_finite() && factor > 1.0) {
                continue;
            }
            for (ch, v) in tracks.variance.iter_mut().enumerate() {
                if ch != mine {
                    v[[r, c]] = (f64::from(v[[r, c]]) * factor) as f32;
                }
            }
        }
    }
}

/// Per channel, the tracks' estimate from their samples of that channel,
/// with an infinite variance where, with auto motion (`choice` and the
/// local mask), the point is on a local trajectory (the motion stage's
/// less certain output) or the fallback did not keep the track for the
/// pixel's own channel (a per-pixel candidate won, or the track weighs
/// less than half in its combination with the own ramp): a track its own
/// channel does not trust is not used for the others.
fn other_channels(
    stack: &CaptureStack,
    cfa: Cfa,
    displacement: ArrayView4<f32>,
    tracked: &TrackedOptions,
    choice: Option<(&Choice, &Array2<bool>)>,
    progress: &dyn Progress,
) -> Result<TrackChannels> {
    let trusted = |r: usize, c: usize| {
        choice.is_none_or(|(ch, local)| {
            !local[[r, c]] && ch.candidate[[r, c]] == 0 && ch.track_weight[[r, c]] >= 0.5
        })
    };
    let mut value: Vec<Array2<f32>> = Vec::with_capacity(3);
    let mut variance: Vec<Array2<f32>> = Vec::with_capacity(3);
    for ch in 0..3 {
        let d = mask::channel_displacement(displacement, cfa, Some(ch));
        let rec = reconstruct_tracked(stack, d.view(), tracked, progress)?;
        let mut var = rec
            .variance_dv2
            .unwrap_or_else(|| Array2::from_elem(rec.image_dv.dim(), f32::INFINITY));
        for ((r, c), v) in var.indexed_iter_mut() {
            if rec.kept_reads[[r, c]] == 0 || !trusted(r, c) {
                *v = f32::INFINITY;
            }
        }
        value.push(rec.image_dv);
        variance.push(var);
    }
    let take = |v: &mut Vec<Array2<f32>>| -> [Array2<f32>; 3] {
        let b = v.pop().expect("3");
        let g = v.pop().expect("3");
        let r = v.pop().expect("3");
        [r, g, b]
    };
    Ok(TrackChannels {
        value: take(&mut value),
        variance: take(&mut variance),
    })
}
