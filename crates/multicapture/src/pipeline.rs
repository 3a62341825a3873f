//! The whole reconstruction: motion stage, then estimator (the paper's
//! Figure 5 block diagram, with our choices of each stage).
//!
//! [`reconstruct`] is what `multicapture reconstruct` runs. The motion stage
//! gives, for every pixel of the first capture, where its scene point is
//! during each capture (a *displacement field*, `(N, rows, cols, 2)` as
//! `(drow, dcol)`, the crate's sign convention in [`crate::stack`]); the
//! estimator then follows those tracks.
//!
//! | `--estimator` | motion used | what it is |
//! |---|---|---|
//! | `first`, `last`, `liu` | none (per pixel) | single captures; Liu & El Gamal |
//! | `blue` | none, paper, oracle, auto | the optimal tracked estimator ([`crate::estimate::tracked`]), jump test on ([`JUMP_SIGMA`]); with auto, combined with the pixel's own ramp and, where the stack supports it better, replaced by a per-pixel estimate ([`crate::estimate::fallback`]) |
//! | `paper` | none, paper, oracle | the paper's `qModifier` + (2.2.15), faithful |

use ndarray::{Array3, Array4, ArrayView4};
use rayon::prelude::*;

use crate::error::{Error, Result};
use crate::estimate::fallback::{Choice, FallbackOptions, reconstruct_with_fallback};
use crate::estimate::paper::{PaperMotion, paper_pipeline};
use crate::estimate::tracked::{TrackedOptions, reconstruct_tracked};
use crate::estimate::{PixelEstimator, Reconstruction, reconstruct_pixels};
use crate::motion::{MotionField, oracle};
use crate::progress::Progress;
use crate::stack::{CaptureStack, MotionTruth};
use crate::tracks::Track;

/// Threshold of the jump test along every track (estimated, the paper's or
/// the truth motion), standard deviations (see
/// [`crate::estimate::tracked`]): two-sided false-alarm rate 6.3e-5 per
/// sample, about 1e-3 per 16-capture track.
///
/// Truth motion needs it as much as estimated motion: the truth field of a
/// moving object says where each background point is, not that the object
/// hides it from some capture on. On `reproduce motion`'s object case
/// (seeds 1-2) `oracle + blue` without the test averages the object's charge
/// into every background pixel it later covers (98% of its squared error),
/// 27.97 / 29.16 / 33.90 dB on dead-leaves / cameraman / lena; with it
/// (tested from the second sample) 42.56 / 42.74 / 42.06 dB.
pub const JUMP_SIGMA: f64 = 4.0;

/// With estimated motion, a local trajectory's track whose goodness of fit
/// is beyond this many standard deviations of its chi-square (also with its
/// samples corrected for their nearest-pixel offsets) gives way to the
/// pixel's own ramp ([`crate::estimate::tracked::own_ramp_where_track_fails`],
/// run by [`crate::estimate::fallback`]): a false alarm about once per 1000
/// correct 16-capture tracks, and even then only a cost in precision.
///
/// The case it is for: a background point just ahead of a moving object,
/// whose local choice of motion took the object's trajectory (in the motion
/// stage's group means the two are alike there), so that its track runs
/// over the background ahead and crosses its edges: a band too thin for the
/// fallback's windows. Only pixels on local trajectories are tested: on the
/// global model a track that fails is one read between pixels, and the
/// second test is first order only.
pub const TRACK_FIT_SIGMA: f64 = 4.0;

/// Where the motion comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MotionMethod {
    /// No motion compensation: every point stays at its pixel.
    None,
    /// The paper's 3x3 block matcher on single differential frames.
    Paper,
    /// The truth motion from a simulated stack's sidecar.
    Oracle,
    /// Our motion estimator ([`crate::motion::auto`]): accumulated
    /// differentials, robust global model plus local residual motion,
    /// sub-pixel.
    Auto,
}

impl MotionMethod {
    /// All names, for help and errors.
    pub const NAMES: &'static str = "auto, none, paper, oracle";

    /// Parses a name.
    pub fn parse(s: &str) -> Result<Self> {
        match s {
            "none" => Ok(MotionMethod::None),
            "paper" => Ok(MotionMethod::Paper),
            "oracle" => Ok(MotionMethod::Oracle),
            "auto" => Ok(MotionMethod::Auto),
            _ => Err(Error::Unknown {
                what: "motion method",
                name: s.to_string(),
                valid: Self::NAMES.to_string(),
            }),
        }
    }

    /// The motion stage used when none is named: auto with blue, the
    /// paper's block matcher with the paper's estimator, none with the
    /// per-pixel estimators (which ignore motion).
    pub fn default_for(estimator: EstimatorKind) -> Self {
        match estimator {
            EstimatorKind::Blue => MotionMethod::Auto,
            EstimatorKind::Paper => MotionMethod::Paper,
            EstimatorKind::First | EstimatorKind::Last | EstimatorKind::Liu => MotionMethod::None,
        }
    }

    /// The name.
    pub fn name(self) -> &'static str {
        match self {
            MotionMethod::None => "none",
            MotionMethod::Paper => "paper",
            MotionMethod::Oracle => "oracle",
            MotionMethod::Auto => "auto",
        }
    }
}

/// Which estimator turns charges into photocurrent.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EstimatorKind {
    /// The single short capture, scaled to the full exposure.
    First,
    /// The single long capture.
    Last,
    /// Liu & El Gamal's per-pixel recursive estimator.
    Liu,
    /// The best linear unbiased estimate along each track.
    Blue,
    /// The paper's averaging and recursive weights.
    Paper,
}

impl EstimatorKind {
    /// All names, for help and errors.
    pub const NAMES: &'static str = "first, last, liu, blue, paper";

    /// Parses a name.
    pub fn parse(s: &str) -> Result<Self> {
        match s {
            "first" => Ok(EstimatorKind::First),
            "last" => Ok(EstimatorKind::Last),
            "liu" => Ok(EstimatorKind::Liu),
            "blue" => Ok(EstimatorKind::Blue),
            "paper" => Ok(EstimatorKind::Paper),
            _ => Err(Error::Unknown {
                what: "estimator",
                name: s.to_string(),
                valid: Self::NAMES.to_string(),
            }),
        }
    }

    /// The name.
    pub fn name(self) -> &'static str {
        match self {
            EstimatorKind::First => "first",
            EstimatorKind::Last => "last",
            EstimatorKind::Liu => "liu",
            EstimatorKind::Blue => "blue",
            EstimatorKind::Paper => "paper",
        }
    }
}

/// What to run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReconstructOptions {
    /// The motion stage.
    pub motion: MotionMethod,
    /// The estimator.
    pub estimator: EstimatorKind,
}

/// What [`reconstruct`] returns.
#[derive(Debug, Clone)]
pub struct ReconstructOutput {
    /// The image and its per-pixel statistics.
    pub reconstruction: Reconstruction,
    /// The displacement field the estimator followed, `(N, rows, cols, 2)`,
    /// when motion was used.
    pub displacement: Option<Array4<f32>>,
    /// The paper's interval motion field, when the paper's matcher or its
    /// oracle (`realMVF`) made one.
    pub paper_field: Option<MotionField>,
    /// Wall-clock time of each stage that ran, in order.
    pub timings: Vec<StageTime>,
    /// With auto motion, which candidate each pixel took
    /// ([`crate::estimate::fallback`]).
    pub choice: Option<Choice>,
}

/// Wall-clock time of one stage of [`reconstruct`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StageTime {
    /// `"motion"` (the motion stage), `"estimate"` (the estimator, with its
    /// fallbacks) or, for the paper's estimator, `"motion + estimate"`. A
    /// name with a slash is a part of the stage before it, listed after it
    /// (`"motion/global"`: the global fit of the motion stage).
    pub stage: &'static str,
    /// Seconds.
    pub seconds: f64,
}

/// Runs `f`, appending its wall-clock time to `timings` as `stage`.
pub(crate) fn timed<T>(
    timings: &mut Vec<StageTime>,
    stage: &'static str,
    f: impl FnOnce() -> T,
) -> T {
    let start = std::time::Instant::now();
    let out = f();
    timings.push(StageTime {
        stage,
        seconds: start.elapsed().as_secs_f64(),
    });
    out
}

/// About how much memory [`reconstruct`] needs for `stack` with `opts`,
/// bytes: the stack's own size (f32) times a factor per kind of work, from
/// peak resident sizes measured on a 65x256x256 stack (17 MB): 2.3x for the
/// per-pixel estimators, 6.0x for blue along tracks, 12x for the paper's
/// estimator (which works on f64 copies), rounded up to 3, 8 and 14.
pub fn working_memory_bytes(stack: &CaptureStack, opts: &ReconstructOptions) -> Option<u128> {
    let factor = match (opts.estimator, opts.motion) {
        (EstimatorKind::Paper, _) => 14,
        (EstimatorKind::Blue, m) if m != MotionMethod::None => 8,
        _ => 3,
    };
    crate::limits::array_bytes(stack.data().shape(), std::mem::size_of::<f32>())
        .and_then(|b| b.checked_mul(factor))
}

/// Runs the motion stage and the estimator. `truth_field` is the dense truth
/// displacement of a simulated stack whose sidecar says `"kind": "field"`.
///
/// Before any work, [`working_memory_bytes`] is checked against the memory
/// limit ([`crate::limits`]). An image with a non-finite value is an error,
/// never a result (the sidecar's ranges, [`crate::stack::MAX_ELECTRONS`],
/// are meant to make that impossible).
pub fn reconstruct(
    stack: &CaptureStack,
    truth_field: Option<ArrayView4<f32>>,
    opts: &ReconstructOptions,
    progress: &dyn Progress,
) -> Result<ReconstructOutput> {
    crate::limits::check_memory(
        format!(
            "reconstructing a {}x{}x{} stack with --estimator {} --motion {}",
            stack.captures() + 1,
            stack.rows(),
            stack.cols(),
            opts.estimator.name(),
            opts.motion.name()
        ),
        working_memory_bytes(stack, opts),
    )?;
    let out = reconstruct_unchecked(stack, truth_field, opts, progress)?;
    let image = &out.reconstruction.image_dv;
    let first_bad_row = image
        .axis_iter(ndarray::Axis(0))
        .into_par_iter()
        .position_first(|row| row.iter().any(|v| !v.is_finite()));
    if let Some((idx, v)) = first_bad_row.and_then(|r| {
        let row = image.row(r);
        let c = row.iter().position(|v| !v.is_finite())?;
        Some(((r, c), row[c]))
    }) {
        return Err(Error::InvalidStack(format!(
            "the estimate at (row, col) = {idx:?} is {v}: the stack's values and its sidecar's gain_e_per_dv give an image f32 cannot hold"
        )));
    }
    Ok(out)
}

fn reconstruct_unchecked(
    stack: &CaptureStack,
    truth_field: Option<ArrayView4<f32>>,
    opts: &ReconstructOptions,
    progress: &dyn Progress,
) -> Result<ReconstructOutput> {
    let mut timings = Vec::new();
    let per_pixel = |e: PixelEstimator| -> Result<ReconstructOutput> {
        let mut timings = Vec::new();
        let reconstruction = timed(&mut timings, "estimate", || {
            reconstruct_pixels(stack, e, progress)
        })?;
        Ok(ReconstructOutput {
            reconstruction,
            displacement: None,
            paper_field: None,
            timings,
            choice: None,
        })
    };
    match (opts.estimator, opts.motion) {
        (EstimatorKind::First, _) => per_pixel(PixelEstimator::First),
        (EstimatorKind::Last, _) => per_pixel(PixelEstimator::Last),
        (EstimatorKind::Liu, _) => per_pixel(PixelEstimator::Liu),
        (EstimatorKind::Blue, MotionMethod::None) => per_pixel(PixelEstimator::Blue),
        (EstimatorKind::Blue, motion) => {
            // with estimated motion, where it chose local trajectories
            let mut local_mask = None;
            let mut choice = None;
            let mut motion_parts = Vec::new();
            let (displacement, paper_field) = timed(&mut timings, "motion", || -> Result<_> {
                Ok(match motion {
                    MotionMethod::Paper => {
                        let field = paper_block_match_stack(stack, progress)?;
                        (field_displacement(&field, stack.captures()), Some(field))
                    }
                    MotionMethod::Oracle => match paper_oracle_field(stack) {
                        // The paper's perfect vectors where they exist (global
                        // whole-pixel motion): the same tracks as the paper's
                        // estimator gets.
                        Ok(field) => (field_displacement(&field, stack.captures()), Some(field)),
                        Err(_) => (truth_displacement(stack, truth_field)?, None),
                    },
                    MotionMethod::Auto => {
                        check_auto_size(stack)?;
                        let auto = crate::motion::auto::estimate_motion(
                            stack,
                            &crate::motion::auto::AutoMotionOptions::default(),
                            progress,
                        )?;
                        local_mask = Some(auto.local_mask);
                        motion_parts = auto.timings;
                        (auto.displacement, None)
                    }
                    MotionMethod::None => unreachable!("handled above"),
                })
            })?;
            // The jump test with every motion, the truth included: true
            // motion says where a point is, not whether it is visible there
            // (a moving object covers the background behind its leading edge).
            let tracked = TrackedOptions {
                jump_sigma: Some(JUMP_SIGMA),
                ..TrackedOptions::default()
            };
            let reconstruction = timed(&mut timings, "estimate", || -> Result<_> {
                // estimated motion: the track where the stack supports it,
                // a per-pixel estimate where it does not
                if motion == MotionMethod::Auto {
                    let (rec, c) = reconstruct_with_fallback(
                        stack,
                        displacement.view(),
                        local_mask.as_ref(),
                        &tracked,
                        &FallbackOptions::default(),
                        progress,
                    )?;
                    choice = Some(c);
                    Ok(rec)
                } else {
                    reconstruct_tracked(stack, displacement.view(), &tracked, progress)
                }
            })?;
            // the parts after their stages, in order
            let estimate_parts = choice
                .as_ref()
                .map_or(Vec::new(), |c: &Choice| c.timings.clone());
            let estimate_at = timings.len() - 1;
            timings.splice(estimate_at..estimate_at, motion_parts);
            timings.extend(estimate_parts);
            Ok(ReconstructOutput {
                reconstruction,
                displacement: Some(displacement),
                paper_field,
                timings,
                choice,
            })
        }
        (EstimatorKind::Paper, motion) => {
            let q = stack_in_dv(stack);
            let meta = stack.meta();
            let (frames, rows, cols) = q.dim();
            let paper_motion = match motion {
                MotionMethod::None => {
                    PaperMotion::Given(MotionField::zeros(frames - 2, rows, cols))
                }
                MotionMethod::Paper => PaperMotion::paper(meta.read_noise_e),
                MotionMethod::Oracle => {
                    PaperMotion::Given(paper_oracle_field(stack).map_err(|e| match e {
                        // Say which flags lead here and what works instead.
                        Error::InvalidParameter {
                            name: "positions",
                            msg,
                        } => Error::param(
                            "motion",
                            format!(
                                "the paper's estimator with oracle motion needs whole-pixel global motion ({msg}); use --estimator blue"
                            ),
                        ),
                        other => other,
                    })?)
                }
                MotionMethod::Auto => {
                    return Err(Error::param(
                        "motion",
                        "the paper's estimator takes --motion none, paper or oracle; auto motion goes with --estimator blue".to_string(),
                    ));
                }
            };
            // the paper's matcher and estimator run as one pipeline
            let out = timed(&mut timings, "motion + estimate", || {
                paper_pipeline(
                    q.view(),
                    paper_motion,
                    meta.tau_s,
                    meta.read_noise_e,
                    1.0 / meta.gain_e_per_dv,
                    progress,
                )
            })?;
            let displacement = (motion != MotionMethod::None)
                .then(|| displacement_from_tracks(&out.tracks, stack.captures(), rows, cols));
            let image_dv = out.image.mapv(|v| v as f32);
            let kept = out
                .num
                .sum_axis(ndarray::Axis(0))
                .mapv(|v| v.min(u16::MAX as f64) as u16);
            Ok(ReconstructOutput {
                reconstruction: Reconstruction {
                    image_dv,
                    variance_dv2: None,
                    chi2: None,
                    dof: None,
                    kept_reads: kept,
                },
                displacement,
                paper_field: (motion != MotionMethod::None).then_some(out.field),
                timings,
                choice: None,
            })
        }
    }
}

/// The stack as the paper's `Q`: cumulative DV after CDS, f64, with the
/// stack's fixed-pattern maps applied (dark offset subtracted from
/// destructive frames, every charge divided by its pixel's response).
pub fn stack_in_dv(stack: &CaptureStack) -> Array3<f64> {
    let meta = stack.meta();
    let scale = stack.electrons_per_unit() / meta.gain_e_per_dv;
    let data = stack.data();
    let reset = data.index_axis(ndarray::Axis(0), 0).to_owned();
    let cds = !meta.cds_applied;
    let mut q = data.mapv(f64::from);
    if cds {
        for mut f in q.outer_iter_mut() {
            f.zip_mut_with(&reset, |v, &r| *v -= f64::from(r));
        }
    }
    let maps = stack.maps();
    if meta.mode == crate::stack::ReadMode::Destructive
        && meta.cds_applied
        && let Some(offset) = maps.dark_offset_e()
    {
        // the dark offset that CDS did not remove (crate::pixel_maps)
        let offset = offset.mapv(|o| f64::from(o) / stack.electrons_per_unit());
        for mut f in q.outer_iter_mut().skip(1) {
            f -= &offset;
        }
    }
    if meta.mode == crate::stack::ReadMode::Destructive {
        // A burst of frames: the paper's Q is their running sum.
        for k in 1..q.dim().0 {
            let prev = q.index_axis(ndarray::Axis(0), k - 1).to_owned();
            q.index_axis_mut(ndarray::Axis(0), k)
                .zip_mut_with(&prev, |v, &p| *v += p);
        }
    }
    q.mapv_inplace(|v| v * scale);
    if let Some(g) = maps.response() {
        // flat-fielded charges (an approximation for the paper's tracks,
        // which cross pixels; its noise model ignores the response)
        let g = g.mapv(f64::from);
        for mut f in q.outer_iter_mut() {
            f /= &g;
        }
    }
    q
}

/// The paper's block matcher with its parameters on a stack.
pub fn paper_block_match_stack(
    stack: &CaptureStack,
    progress: &dyn Progress,
) -> Result<MotionField> {
    let q = stack_in_dv(stack);
    let dq = crate::motion::differential_images(q.view());
    let lambda = crate::motion::blockmatch::paper_lambda(stack.meta().read_noise_e, 1);
    crate::motion::blockmatch::paper_block_match(dq.view(), 1, 1, lambda, progress)
}

/// The truth displacement of a simulated stack: global positions relative to
/// the first capture's, or the dense field of a `"kind": "field"` sidecar.
pub fn truth_displacement(
    stack: &CaptureStack,
    truth_field: Option<ArrayView4<f32>>,
) -> Result<Array4<f32>> {
    let (n, rows, cols) = (stack.captures(), stack.rows(), stack.cols());
    let truth = stack.meta().truth.as_ref().ok_or_else(|| {
        Error::param(
            "motion",
            "oracle needs a simulated stack (its sidecar has no truth); use --motion paper or none"
                .to_string(),
        )
    })?;
    match &truth.motion {
        MotionTruth::Global { positions } => {
            check_positions_count(positions, n)?;
            let p0 = positions[0];
            let mut d = Array4::<f32>::zeros((n, rows, cols, 2));
            for (k, p) in positions.iter().enumerate() {
                d.slice_mut(ndarray::s![k, .., .., 0])
                    .fill((p[0] - p0[0]) as f32);
                d.slice_mut(ndarray::s![k, .., .., 1])
                    .fill((p[1] - p0[1]) as f32);
            }
            Ok(d)
        }
        MotionTruth::Field { file } => {
            let f = truth_field.ok_or_else(|| {
                Error::InvalidStack(format!("truth motion field '{file}' was not loaded"))
            })?;
            if f.dim() != (n, rows, cols, 2) {
                return Err(Error::InvalidStack(format!(
                    "truth motion field has shape {:?}; the stack needs {:?}",
                    f.dim(),
                    (n, rows, cols, 2)
                )));
            }
            Ok(f.to_owned())
        }
        MotionTruth::SceneFrames { .. } => Err(scene_frames_have_no_oracle()),
    }
}

/// The smallest frames, in rows and columns, that `--motion auto` takes:
/// its gradients are central differences, which need a pixel on each side.
/// (Found by the fuzzing harness: on 1- or 2-pixel frames the motion stage
/// panicked.)
pub const AUTO_MIN_SIDE: usize = 3;

fn check_auto_size(stack: &CaptureStack) -> Result<()> {
    if stack.rows() >= AUTO_MIN_SIDE && stack.cols() >= AUTO_MIN_SIDE {
        return Ok(());
    }
    Err(Error::param(
        "motion",
        format!(
            "auto needs frames of at least {AUTO_MIN_SIDE}x{AUTO_MIN_SIDE} pixels, these are {}x{}; valid for smaller frames: --motion none, paper or oracle",
            stack.rows(),
            stack.cols()
        ),
    ))
}

/// The sidecar's global truth motion must give one position per capture.
fn check_positions_count(positions: &[[f64; 2]], captures: usize) -> Result<()> {
    if positions.len() == captures {
        return Ok(());
    }
    Err(Error::InvalidStack(format!(
        "the sidecar's truth.motion.positions has {} positions for {captures} captures; valid: one [drow, dcol] per capture",
        positions.len()
    )))
}

/// Why `--motion oracle` fails on a stack simulated from scene frames.
fn scene_frames_have_no_oracle() -> Error {
    Error::param(
        "motion",
        "oracle: this stack was simulated from a sequence of scene frames (--scene-frames); \
         the scene changes rather than moves, so there is no truth motion; valid: --motion auto, paper or none"
            .to_string(),
    )
}

/// The paper's oracle (`realMVF`) for a simulated stack with global motion,
/// with the simulator's border as its offset (0 without a border).
fn paper_oracle_field(stack: &CaptureStack) -> Result<MotionField> {
    let truth = stack.meta().truth.as_ref().ok_or_else(|| {
        Error::param(
            "motion",
            "oracle needs a simulated stack (its sidecar has no truth)".to_string(),
        )
    })?;
    match &truth.motion {
        MotionTruth::Global { positions } => {
            check_positions_count(positions, stack.captures())?;
            let off = truth.border_px.unwrap_or(0);
            oracle::real_mvf(off, off, positions, stack.rows(), stack.cols())
        }
        MotionTruth::Field { .. } => Err(Error::param(
            "motion",
            "the paper's estimator takes only global oracle motion; use --estimator blue"
                .to_string(),
        )),
        MotionTruth::SceneFrames { .. } => Err(scene_frames_have_no_oracle()),
    }
}

/// The displacement field of the tracks the paper's `convert` builds from an
/// interval motion field.
fn field_displacement(field: &MotionField, captures: usize) -> Array4<f32> {
    let tracks = crate::tracks::convert(field);
    displacement_from_tracks(&tracks, captures, field.rows(), field.cols())
}

/// Positions per capture from the paper's tracks: capture `k` (1-based) is
/// at the last track point whose frame is `<= k`, i.e. from the capture in
/// which a move happened on (the paper's `qModifier` drops that capture; we
/// use it). Captures after a track's closing point (a track that left the
/// sensor) are NaN.
pub fn displacement_from_tracks(
    tracks: &[Track],
    captures: usize,
    rows: usize,
    cols: usize,
) -> Array4<f32> {
    let mut d = Array4::<f32>::from_elem((captures, rows, cols, 2), f32::NAN);
    for track in tracks {
        let Some((r0, c0)) = track.start() else {
            continue;
        };
        let last_frame = track.points.last().map(|p| p.frame).unwrap_or(0);
        let mut idx = 0;
        for k in 1..=captures.min(last_frame) {
            while idx + 1 < track.points.len() && track.points[idx + 1].frame <= k {
                idx += 1;
            }
            let p = track.points[idx];
            d[[k - 1, r0, c0, 0]] = p.row as f32 - r0 as f32;
            d[[k - 1, r0, c0, 1]] = p.col as f32 - c0 as f32;
        }
    }
    d
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::progress::NoProgress;
    use crate::simulate::{Chart, SceneSpec, SimConfig, simulate};

    fn paper_setup(seed: u64) -> crate::simulate::Simulation {
        let cfg = SimConfig::paper_setup(SceneSpec::Chart(Chart::DeadLeaves), 60, 60, seed);
        simulate(&cfg, &NoProgress).unwrap()
    }

    /// Auto motion on frames too small for its gradients is an error, not
    /// a panic (the fuzzing harness found `motion::auto` panicking on 3x2).
    #[test]
    fn auto_motion_refuses_frames_too_small_for_it() {
        for (rows, cols) in [(3, 2), (2, 5), (1, 1)] {
            let data = ndarray::Array3::from_shape_fn((5, rows, cols), |(k, _, _)| k as f32 * 10.0);
            let meta =
                crate::stack::StackMeta::electrons(crate::ReadMode::Nondestructive, 0.01, 5.0);
            let stack = CaptureStack::new(data, meta).unwrap();
            let opts = ReconstructOptions {
                motion: MotionMethod::Auto,
                estimator: EstimatorKind::Blue,
            };
            let e = reconstruct(&stack, None, &opts, &NoProgress).unwrap_err();
            assert!(e.to_string().contains("at least 3x3"), "{e}");
        }
    }

    /// A sidecar whose global truth motion does not give one position per
    /// capture is refused by the oracle, with either estimator (blue used
    /// to take the paper's interval field from it and return a degraded
    /// image without a word).
    #[test]
    fn oracle_refuses_a_positions_count_that_is_not_the_captures() {
        let sim = paper_setup(1);
        let n = sim.stack.captures();
        for count in [3, n - 1, n + 1] {
            let mut stack = sim.stack.clone();
            let truth = stack.meta_mut().truth.as_mut().unwrap();
            truth.motion = MotionTruth::Global {
                positions: (0..count).map(|k| [k as f64 * 0.25, 0.0]).collect(),
            };
            for estimator in [EstimatorKind::Blue, EstimatorKind::Paper] {
                let opts = ReconstructOptions {
                    motion: MotionMethod::Oracle,
                    estimator,
                };
                let e = reconstruct(&stack, None, &opts, &NoProgress).unwrap_err();
                let msg = e.to_string();
                assert!(
                    msg.contains(&format!("{count} positions for {n} captures")),
                    "{estimator:?} {count}: {msg}"
                );
            }
        }
    }

    /// Issue 3, section 2: the optimal tracked estimator against the paper's
    /// on the same (oracle) tracks, by Monte Carlo over seeds: per-pixel
    /// variance and bias over the scene patch (rows/cols 20..80, where every
    /// pixel's track stays on the patch), in scene levels.
    #[test]
    fn blue_beats_the_paper_estimator_on_the_same_tracks() {
        let seeds = 24;
        let (rows, cols) = (100, 100);
        let mut sums = [vec![0.0f64; rows * cols], vec![0.0; rows * cols]];
        let mut sq = [vec![0.0f64; rows * cols], vec![0.0; rows * cols]];
        let mut truth = vec![0.0f64; rows * cols];
        let mut scale = 0.0;
        for seed in 0..seeds {
            let sim = paper_setup(seed + 1);
            let meta = sim.stack.meta();
            // DV at full exposure -> scene levels.
            scale = meta.gain_e_per_dv / (7.5 * 16.0);
            for (i, est) in [EstimatorKind::Paper, EstimatorKind::Blue]
                .into_iter()
                .enumerate()
            {
                let opts = ReconstructOptions {
                    motion: MotionMethod::Oracle,
                    estimator: est,
                };
                let out = reconstruct(&sim.stack, None, &opts, &NoProgress).unwrap();
                for (j, v) in out.reconstruction.image_dv.iter().enumerate() {
                    let v = f64::from(*v) * scale;
                    sums[i][j] += v;
                    sq[i][j] += v * v;
                }
            }
            for (j, t) in sim.truth.iter().enumerate() {
                truth[j] = f64::from(*t);
            }
        }
        let m = seeds as f64;
        let mut var = [0.0f64; 2];
        let mut bias = [0.0f64; 2];
        let mut count = 0.0;
        for r in 20..80 {
            for c in 20..80 {
                let j = r * cols + c;
                for i in 0..2 {
                    let mean = sums[i][j] / m;
                    var[i] += (sq[i][j] / m - mean * mean) * m / (m - 1.0);
                    bias[i] += mean - truth[j];
                }
                count += 1.0;
            }
        }
        let (vp, vb) = (var[0] / count, var[1] / count);
        let (bp, bb) = (bias[0] / count, bias[1] / count);
        eprintln!(
            "oracle tracks, {seeds} seeds, patch 60x60: paper estimator var {vp:.3} levels^2 (bias {bp:+.3}), \
             blue var {vb:.3} (bias {bb:+.3}); variance ratio paper/blue {:.2}, scale {scale:.4}",
            vp / vb
        );
        // The mean over 3600 pixels of a per-pixel variance from 24 seeds has
        // a relative sd of about sqrt(2/23/3600) ~ 0.5%; the expected gap is
        // far larger (the paper drops 4 captures and weights sub-optimally).
        assert!(vb < 0.8 * vp, "blue {vb} vs paper {vp}");
        // Blue is unbiased: mean error over the patch within 5 standard
        // errors (sd of a pixel's mean error ~ sqrt(vb / 24); 3600 pixels).
        let se = (vb / m / count).sqrt();
        assert!(bb.abs() < 5.0 * se + 0.01, "blue bias {bb} (se {se})");
    }
}
