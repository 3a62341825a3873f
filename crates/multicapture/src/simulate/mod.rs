//! The camera simulator (the paper's section II.1 sensor model and its appendix
//! `main.m`, `createChargeDistribution`, `createPositionsLin`,
//! `makePatternREC` / `makePatternSMOOTH`).
//!
//! A scene ([`scene`], [`charts`]) moves over the sensor along a path
//! ([`motion`]); the sensor ([`sensor`]) turns it into a [`CaptureStack`] of
//! `N + 1` reads with shot noise, read noise, optional full-well clipping,
//! CDS and an ADC, and the simulator returns the ground truth with it.
//!
//! [`simulate`] runs from a [`SimConfig`] (what the CLI's flags fill in);
//! [`simulate_scene`] is the same from an in-memory scene and explicit
//! positions of the whole scene, for tests and other modules, and
//! [`simulate_motion`] from any [`SampledMotion`].
//!
//! Motions (see [`motion`]): the paper's `linear` (`createPositionsLin`),
//! `circular`, a `path` file and `shake` translate the whole scene, and their
//! truth is one position per capture ([`MotionTruth::Global`]); `rotation`
//! and a moving `object` are not translations, so their truth is a dense field
//! ([`Simulation::motion_field`], sidecar [`MotionTruth::Field`]).
//!
//! # A scene that changes: `--scene-frames`
//!
//! [`simulate_frames`] (the CLI's `--scene-frames DIR`, [`SceneSpec::Frames`])
//! takes one scene frame per capture: frame `k` (natural file order) is what
//! the sensor sees during capture `k`, so anything may change between
//! captures (lighting, deformation, objects appearing). Exactly `N` frames of
//! one size are required, and the motion must be `none` (we do not compose a
//! motion with a changing scene: the frames can hold any motion already).
//! [`simulate_colour_frames`] is the same for RGB frames through a Bayer
//! mosaic (the CLI's `--scene-frames DIR --cfa PATTERN`).
//! Window and border apply to each frame alike. The truth image is the first
//! frame (what the estimators reconstruct, the scene "at capture 1"). There
//! is no truth motion: a changing scene is not described by where its points
//! go, and a zero field would wrongly claim a static scene, so the sidecar
//! says [`MotionTruth::SceneFrames`] and `--motion oracle` on such a stack is
//! an error naming the alternatives (`auto`, `paper`, `none`).
//!
//! Reproducible: the same configuration and seed give the same stack, bit
//! for bit, whatever the number of threads.

pub mod charts;
pub mod motion;
pub mod scene;
pub mod sensor;

#[cfg(test)]
mod tests;

use ndarray::{Array2, Array3, Array4, Axis};

pub use crate::pixel_maps::FixedPatternConfig;
pub use charts::Chart;
pub use motion::{
    MotionSpec, SampledMotion, mean_positions, positions, read_path_csv, sample_motion,
    sub_positions,
};
pub use scene::{
    SceneSpec, Window, apply_border, load_image, load_scene, load_scene_frames, sample_window,
};
pub use sensor::{AdcGain, MAX_ADC_BITS, SensorConfig};

use crate::error::{Error, Result};
use crate::progress::Progress;
use crate::stack::{CaptureStack, FORMAT_NAME, FORMAT_VERSION, MotionTruth, StackMeta, Truth};

/// Everything a simulation needs (the CLI maps its flags 1:1 onto this).
#[derive(Debug, Clone, PartialEq)]
pub struct SimConfig {
    /// The scene: an image file or a chart.
    pub scene: SceneSpec,
    /// The sensor's window on the scene; `None` = the whole scene.
    pub window: Option<Window>,
    /// The paper's black border (mask offset `off`) inside the window; `None`
    /// = the scene as it is.
    pub border: Option<usize>,
    /// The scene's motion.
    pub motion: MotionSpec,
    /// Sensor and exposure.
    pub sensor: SensorConfig,
}

impl SimConfig {
    /// The paper's setup (section III): a 100x100 sensor window with its
    /// top-left at the 1-based `(row, col)` of `scene`, the black border of
    /// 16 pixels, linear motion 4,4 over the exposure, and the paper's sensor
    /// ([`SensorConfig::default`]) with noise seed `seed`.
    pub fn paper_setup(scene: SceneSpec, row: usize, col: usize, seed: u64) -> Self {
        SimConfig {
            scene,
            window: Some(Window {
                row,
                col,
                rows: 100,
                cols: 100,
            }),
            border: Some(16),
            motion: MotionSpec::Linear {
                drow: 4.0,
                dcol: 4.0,
            },
            sensor: SensorConfig {
                seed,
                ..SensorConfig::default()
            },
        }
    }
}

/// A simulated stack and its ground truth.
#[derive(Debug, Clone)]
pub struct Simulation {
    /// The stack; its sidecar's `truth` holds the motion (`image` is left
    /// empty for the writer to fill in with the truth image's file name).
    /// It carries the sensor's fixed-pattern maps, when the configuration
    /// has any ([`CaptureStack::maps`]; [`CaptureStack::without_maps`] to
    /// withhold them).
    pub stack: CaptureStack<'static>,
    /// The (masked) scene seen by the sensor at the first capture's mean
    /// position (mean pose), in scene levels, `(rows, cols)`.
    pub truth: Array2<f32>,
    /// For motions that are not a global translation (`rotation`, `object`;
    /// the sidecar then says [`MotionTruth::Field`] with an empty file name
    /// for the writer to fill): shape `(N, rows, cols, 2)`, where the scene
    /// point seen at pixel `(r, c)` in capture 1 is during capture `k + 1`,
    /// relative to `(r, c)`, as `[drow, dcol]`, from the captures' mean
    /// poses. `None` for global motion.
    pub motion_field: Option<Array4<f32>>,
    /// A colour simulation's truth ([`simulate_colour`]): the RGB scene
    /// seen at the first capture's mean pose, levels, `(rows, cols, 3)`
    /// (then [`Simulation::truth`] is its luma).
    pub truth_rgb: Option<Array3<f32>>,
}

/// Runs the simulator: loads the scene, samples the motion
/// (`sensor.substeps` per capture) and calls [`simulate_motion`].
///
/// A [`SceneSpec::Frames`] scene goes to [`simulate_frames`]; it needs
/// `motion` = [`MotionSpec::None`].
pub fn simulate(cfg: &SimConfig, progress: &dyn Progress) -> Result<Simulation> {
    cfg.sensor.validate()?;
    if let SceneSpec::Frames(dir) = &cfg.scene {
        if cfg.motion != MotionSpec::None {
            return Err(Error::param(
                "motion",
                "scene frames already hold the scene's changes over time, so they take no motion; valid: --motion none with --scene-frames",
            ));
        }
        let frames = load_scene_frames(dir)?;
        let (h, w) = frames[0].dim();
        let window = cfg.window.unwrap_or(Window::whole(h, w));
        check_memory(&cfg.sensor, window)?;
        return simulate_frames(&frames, window, cfg.border, &cfg.sensor, progress);
    }
    let scene = load_scene(&cfg.scene)?;
    let (h, w) = scene.dim();
    let window = cfg.window.unwrap_or(Window::whole(h, w));
    check_memory(&cfg.sensor, window)?;
    let motion = sample_motion(&cfg.motion, cfg.sensor.captures, cfg.sensor.substeps)?;
    simulate_motion(&scene, window, cfg.border, &motion, &cfg.sensor, progress)
}

/// Refuses, before any work, a configuration whose stack (f32, `N + 1`
/// frames of the window) and motion samples (`N * substeps` positions) do
/// not fit in the memory limit ([`crate::limits`]): a size that overflows or
/// is over the limit is a typed error instead of an abort or a very long
/// run. This is a lower bound on the memory used, not an estimate of it.
fn check_memory(sensor: &SensorConfig, window: Window) -> Result<()> {
    use crate::limits::array_bytes;
    let stack_bytes = array_bytes(
        &[sensor.captures.saturating_add(1), window.rows, window.cols],
        std::mem::size_of::<f32>(),
    );
    let motion_bytes = array_bytes(
        &[sensor.captures, sensor.substeps],
        std::mem::size_of::<[f64; 2]>(),
    );
    let bytes = stack_bytes
        .zip(motion_bytes)
        .and_then(|(a, b)| a.checked_add(b));
    crate::limits::check_memory(
        format!(
            "simulating {} captures of {}x{} pixels with {} sub-steps",
            sensor.captures, window.rows, window.cols, sensor.substeps
        ),
        bytes,
    )
}

/// Simulates from a scene in memory (levels, `(rows, cols)`, finite and >= 0)
/// moving as a whole.
///
/// `positions` are the scene's sub-positions, capture-major, `sensor.substeps`
/// per capture (so one per capture when `substeps = 1`), e.g. from
/// [`sub_positions`]. The window must lie inside the scene; `border` applies
/// the paper's mask (see [`apply_border`]).
pub fn simulate_scene(
    scene: &Array2<f64>,
    window: Window,
    border: Option<usize>,
    positions: &[[f64; 2]],
    sensor: &SensorConfig,
    progress: &dyn Progress,
) -> Result<Simulation> {
    let motion = SampledMotion::Global(positions.to_vec());
    simulate_motion(scene, window, border, &motion, sensor, progress)
}

/// Simulates from a scene in memory with any sampled motion (from
/// [`sample_motion`]; `sensor.substeps` sub-steps per capture). Otherwise as
/// [`simulate_scene`].
pub fn simulate_motion(
    scene: &Array2<f64>,
    window: Window,
    border: Option<usize>,
    motion: &SampledMotion,
    sensor: &SensorConfig,
    progress: &dyn Progress,
) -> Result<Simulation> {
    sensor.validate()?;
    check_scene(scene, "scene")?;
    let (h, w) = scene.dim();
    window.check_inside(h, w)?;
    check_motion(motion, window, sensor)?;
    let masked;
    let scene = match border {
        Some(b) => {
            masked = apply_border(scene, window, b)?;
            &masked
        }
        None => scene,
    };
    expose(scene, &[], window, border, motion, sensor, None, progress)
}

/// Simulates a colour sensor ([`crate::colour`]): a mosaic stack whose
/// pixel `(r, c)` sees channel `cfa.channel(r, c)` of the scene (`channels`:
/// R, G, B in levels, each `(rows, cols)`, finite and >= 0) with that
/// channel's quantum efficiency `qe_rgb` (electrons per photon, each in
/// `(0, 1]`). The sidecar carries the CFA and, in its truth, each channel's
/// electrons per level; [`Simulation::truth_rgb`] is the RGB truth and
/// [`Simulation::truth`] its luma (in levels at `sensor.qe`). Otherwise as
/// [`simulate_motion`].
#[allow(clippy::too_many_arguments)]
pub fn simulate_colour_motion(
    channels: &[Array2<f64>; 3],
    window: Window,
    border: Option<usize>,
    motion: &SampledMotion,
    sensor: &SensorConfig,
    cfa: crate::colour::Cfa,
    qe_rgb: [f64; 3],
    progress: &dyn Progress,
) -> Result<Simulation> {
    sensor.validate()?;
    check_qe_rgb(qe_rgb)?;
    let (h, w) = check_rgb_scene(channels, "")?;
    window.check_inside(h, w)?;
    check_motion(motion, window, sensor)?;
    let masked = mask_rgb(channels, window, border)?;
    let luma = luma_of(&masked);
    let colour = sensor::ColourScene {
        cfa,
        frames: vec![[&masked[0], &masked[1], &masked[2]]],
        relative_qe: qe_rgb.map(|q| q / sensor.qe),
    };
    expose(
        &luma,
        &[],
        window,
        border,
        motion,
        sensor,
        Some(&colour),
        progress,
    )
}

/// A colour scene that changes over time ([`simulate_frames`] in colour,
/// through a Bayer mosaic as [`simulate_colour_motion`]): `frames`, exactly
/// one per capture, each R, G, B in levels of one size, frame `k` seen
/// during capture `k + 1`, no motion. The truth is frame 1 (RGB and luma).
pub fn simulate_colour_frames(
    frames: &[[Array2<f64>; 3]],
    window: Window,
    border: Option<usize>,
    sensor: &SensorConfig,
    cfa: crate::colour::Cfa,
    qe_rgb: [f64; 3],
    progress: &dyn Progress,
) -> Result<Simulation> {
    sensor.validate()?;
    check_qe_rgb(qe_rgb)?;
    let dims = frames
        .iter()
        .enumerate()
        .map(|(k, f)| check_rgb_scene(f, &format!("frame {} ", k + 1)))
        .collect::<Result<Vec<_>>>()?;
    check_frame_count_and_sizes(&dims, sensor)?;
    window.check_inside(dims[0].0, dims[0].1)?;
    let masked: Vec<[Array2<f64>; 3]> = frames
        .iter()
        .map(|f| mask_rgb(f, window, border))
        .collect::<Result<_>>()?;
    let luma: Vec<Array2<f64>> = masked.iter().map(luma_of).collect();
    let colour = sensor::ColourScene {
        cfa,
        frames: masked.iter().map(|m| [&m[0], &m[1], &m[2]]).collect(),
        relative_qe: qe_rgb.map(|q| q / sensor.qe),
    };
    let motion = SampledMotion::Global(vec![[0.0, 0.0]; sensor.captures * sensor.substeps]);
    expose(
        &luma[0],
        &luma,
        window,
        border,
        &motion,
        sensor,
        Some(&colour),
        progress,
    )
}

/// Refuses quantum efficiencies outside `(0, 1]`.
fn check_qe_rgb(qe_rgb: [f64; 3]) -> Result<()> {
    match qe_rgb
        .iter()
        .find(|q| !(q.is_finite() && **q > 0.0 && **q <= 1.0))
    {
        Some(q) => Err(Error::param(
            "qe-rgb",
            format!("{q}; valid: three quantum efficiencies in (0, 1]"),
        )),
        None => Ok(()),
    }
}

/// Checks the three channels of a colour scene (`what` prefixes the
/// messages) and returns their size.
fn check_rgb_scene(channels: &[Array2<f64>; 3], what: &str) -> Result<(usize, usize)> {
    for (ch, name) in channels
        .iter()
        .zip(["red channel", "green channel", "blue channel"])
    {
        check_scene(ch, &format!("{what}{name}"))?;
    }
    let (h, w) = channels[0].dim();
    if channels.iter().any(|c| c.dim() != (h, w)) {
        return Err(Error::param(
            "scene",
            format!("{what}the three channels differ in size"),
        ));
    }
    Ok((h, w))
}

/// The channels through the window's border mask.
fn mask_rgb(
    channels: &[Array2<f64>; 3],
    window: Window,
    border: Option<usize>,
) -> Result<[Array2<f64>; 3]> {
    let [r, g, b] = channels;
    let one = |c: &Array2<f64>| match border {
        Some(px) => apply_border(c, window, px),
        None => Ok(c.clone()),
    };
    Ok([one(r)?, one(g)?, one(b)?])
}

/// The luma of R, G, B ([`scene::LUMA`]).
fn luma_of(c: &[Array2<f64>; 3]) -> Array2<f64> {
    let l = scene::LUMA;
    Array2::from_shape_fn(c[0].dim(), |p| {
        l[0] * c[0][p] + l[1] * c[1][p] + l[2] * c[2][p]
    })
}

/// Refuses a frame count other than the captures, or frames of different
/// sizes (`dims`, in order).
fn check_frame_count_and_sizes(dims: &[(usize, usize)], sensor: &SensorConfig) -> Result<()> {
    if dims.len() != sensor.captures {
        return Err(Error::param(
            "scene-frames",
            format!(
                "{} frames for {} captures; valid: exactly one frame per capture ({} frames, or --captures {})",
                dims.len(),
                sensor.captures,
                sensor.captures,
                dims.len().max(2)
            ),
        ));
    }
    let first = dims[0];
    if let Some((k, d)) = dims.iter().enumerate().find(|(_, d)| **d != first) {
        return Err(Error::param(
            "scene-frames",
            format!(
                "frame {} is {}x{} but frame 1 is {}x{}; valid: every frame the same size",
                k + 1,
                d.0,
                d.1,
                first.0,
                first.1
            ),
        ));
    }
    Ok(())
}

/// Simulates a scene that changes over time (see the module docs): `frames`
/// (levels, `(rows, cols)`, all the same size, finite and >= 0), exactly one
/// per capture, frame `k` seen during capture `k + 1` (0-based `k`), with no
/// motion. The truth image is the first frame through the window and border;
/// the sidecar's truth motion is [`MotionTruth::SceneFrames`] and
/// [`Simulation::motion_field`] is `None`.
pub fn simulate_frames(
    frames: &[Array2<f64>],
    window: Window,
    border: Option<usize>,
    sensor: &SensorConfig,
    progress: &dyn Progress,
) -> Result<Simulation> {
    sensor.validate()?;
    let dims: Vec<(usize, usize)> = frames.iter().map(|f| f.dim()).collect();
    check_frame_count_and_sizes(&dims, sensor)?;
    for (k, f) in frames.iter().enumerate() {
        check_scene(f, &format!("frame {}", k + 1))?;
    }
    let first = dims[0];
    window.check_inside(first.0, first.1)?;
    let masked: Vec<Array2<f64>> = match border {
        Some(b) => frames
            .iter()
            .map(|f| apply_border(f, window, b))
            .collect::<Result<_>>()?,
        None => frames.to_vec(),
    };
    let motion = SampledMotion::Global(vec![[0.0, 0.0]; sensor.captures * sensor.substeps]);
    expose(
        &masked[0], &masked, window, border, &motion, sensor, None, progress,
    )
}

/// Refuses an empty scene or one with a level that is not finite and >= 0.
fn check_scene(scene: &Array2<f64>, what: &str) -> Result<()> {
    let (h, w) = scene.dim();
    if h == 0 || w == 0 {
        return Err(Error::param(
            "scene",
            format!("{what}: empty image; valid: at least 1x1 pixels"),
        ));
    }
    if let Some(((r, c), v)) = scene
        .indexed_iter()
        .find(|(_, v)| !(v.is_finite() && **v >= 0.0))
    {
        return Err(Error::param(
            "scene",
            format!("{what}: level {v} at (row, col) = ({r}, {c}); valid: finite levels >= 0"),
        ));
    }
    Ok(())
}

/// The sensor run and the truth, from a checked and masked scene (and, for a
/// changing scene, its checked and masked frames; empty otherwise; for a
/// colour sensor, the masked channels, `scene` being their luma).
#[allow(clippy::too_many_arguments)]
fn expose(
    scene: &Array2<f64>,
    frames: &[Array2<f64>],
    window: Window,
    border: Option<usize>,
    motion: &SampledMotion,
    sensor: &SensorConfig,
    colour: Option<&sensor::ColourScene>,
    progress: &dyn Progress,
) -> Result<Simulation> {
    let frame_views: Vec<ndarray::ArrayView2<f64>> = frames.iter().map(|f| f.view()).collect();
    let exposure = sensor::Exposure {
        scene: scene.view(),
        frames: &frame_views,
        origin: window.origin(),
        rows: window.rows,
        cols: window.cols,
        motion,
        substeps: sensor.substeps,
        colour,
    };
    let maps = sensor.fpn.draw(window.rows, window.cols)?;
    let dig = sensor::read_out(&exposure, sensor, &maps, progress)?;

    // Truth: the scene at the first capture's mean pose.
    let mean = motion.mean_per_capture(sensor.substeps);
    let at_mean = sensor::Exposure {
        motion: &mean,
        substeps: 1,
        ..exposure
    };
    let truth_rgb = colour.map(|_| {
        Array3::from_shape_fn((window.rows, window.cols, 3), |(i, j, ch)| {
            at_mean.channel_level_at(ch, 0, i, j) as f32
        })
    });
    // a colour scene's luma truth: its monochrome scene (the luma)
    let plain = sensor::Exposure {
        colour: None,
        ..at_mean
    };
    let mut truth = Array2::<f32>::zeros((window.rows, window.cols));
    {
        use rayon::prelude::*;
        truth
            .axis_iter_mut(Axis(0))
            .into_par_iter()
            .enumerate()
            .for_each(|(i, mut row)| {
                for (j, t) in row.iter_mut().enumerate() {
                    *t = plain.level_at(0, i, j) as f32;
                }
            });
    }
    let (truth_motion, motion_field) = match &mean {
        _ if !frames.is_empty() => (
            MotionTruth::SceneFrames {
                note: format!(
                    "simulated from {} scene frames (one per capture, the scene changes rather than moves): no truth motion; the truth image is frame 1",
                    frames.len()
                ),
            },
            None,
        ),
        SampledMotion::Global(p) => (
            MotionTruth::Global {
                positions: p.clone(),
            },
            None,
        ),
        other => (
            MotionTruth::Field {
                file: String::new(),
            },
            Some(motion_field(other, window.rows, window.cols)),
        ),
    };
    let meta = StackMeta {
        format: FORMAT_NAME.to_string(),
        version: FORMAT_VERSION,
        mode: sensor.mode,
        units: dig.units,
        tau_s: sensor.tau_s,
        read_noise_e: sensor.read_noise_e,
        gain_e_per_dv: dig.gain_e_per_dv,
        adc_bits: dig.adc_bits,
        full_well_e: sensor.full_well_e,
        cds_applied: true,
        adc_rounding: dig.rounding,
        adc_clips: dig.clips,
        dark_current_e_per_s: sensor.dark_current_e_per_s,
        pixel_maps: None,
        calibration: None,
        cfa: colour.map(|c| c.cfa),
        truth: Some(Truth {
            image: String::new(),
            electrons_per_level_per_capture: sensor.electrons_per_level(),
            motion: truth_motion,
            border_px: border,
            gain_e_per_dv: None,
            read_noise_e: None,
            colour: colour.map(|c| crate::colour::ColourTruth {
                image: String::new(),
                electrons_per_level_per_capture: c
                    .relative_qe
                    .map(|q| q * sensor.electrons_per_level()),
            }),
        }),
    };
    let stack = CaptureStack::new(dig.data, meta)?.with_maps(maps)?;
    Ok(Simulation {
        stack,
        truth,
        motion_field,
        truth_rgb,
    })
}

/// Checks the sampled motion against the sensor: count, finiteness, and that
/// an object lies on the sensor.
fn check_motion(motion: &SampledMotion, window: Window, sensor: &SensorConfig) -> Result<()> {
    let expected = sensor.captures * sensor.substeps;
    if motion.len() != expected {
        return Err(Error::param(
            "motion",
            format!(
                "{} positions; valid: captures x substeps = {} x {} = {expected}",
                motion.len(),
                sensor.captures,
                sensor.substeps
            ),
        ));
    }
    let finite = match motion {
        SampledMotion::Global(p) | SampledMotion::Object { positions: p, .. } => {
            p.iter().all(|p| p[0].is_finite() && p[1].is_finite())
        }
        SampledMotion::Rotation(a) => a.iter().all(|a| a.is_finite()),
    };
    if !finite {
        return Err(Error::param(
            "motion",
            "a position or angle is not finite; valid: finite pixels and angles",
        ));
    }
    if let SampledMotion::Object { rect, .. } = motion
        && rect.check_inside(window.rows, window.cols).is_err()
    {
        return Err(Error::param(
            "motion",
            format!(
                "the object rectangle at ({}, {}) size {}x{} is not inside the {}x{} sensor; valid: 1-based sensor coordinates",
                rect.row, rect.col, rect.rows, rect.cols, window.rows, window.cols
            ),
        ));
    }
    Ok(())
}

/// The dense truth field from the captures' mean poses (one per capture):
/// `field[k, r, c]` = where the point seen at `(r, c)` in capture 1 is in
/// capture `k + 1`, minus `(r, c)`.
fn motion_field(mean: &SampledMotion, rows: usize, cols: usize) -> Array4<f32> {
    let n = mean.len();
    let mut field = Array4::<f32>::zeros((n, rows, cols, 2));
    match mean {
        SampledMotion::Global(p) => {
            for k in 0..n {
                let d = [p[k][0] - p[0][0], p[k][1] - p[0][1]];
                let mut f = field.index_axis_mut(Axis(0), k);
                f.index_axis_mut(Axis(2), 0).fill(d[0] as f32);
                f.index_axis_mut(Axis(2), 1).fill(d[1] as f32);
            }
        }
        SampledMotion::Rotation(a) => {
            // A point at x in capture 1 is at c + R(theta_k - theta_0) (x - c),
            // R(phi) (dy, dx) = (dy cos + dx sin, dx cos - dy sin), the inverse
            // of the sampling's R(-phi).
            let cy = (rows as f64 - 1.0) / 2.0;
            let cx = (cols as f64 - 1.0) / 2.0;
            for k in 0..n {
                let (sn, cs) = (a[k] - a[0]).sin_cos();
                for r in 0..rows {
                    for c in 0..cols {
                        let (dy, dx) = (r as f64 - cy, c as f64 - cx);
                        let ny = cy + dy * cs + dx * sn;
                        let nx = cx + dx * cs - dy * sn;
                        field[[k, r, c, 0]] = (ny - r as f64) as f32;
                        field[[k, r, c, 1]] = (nx - c as f64) as f32;
                    }
                }
            }
        }
        SampledMotion::Object { rect, positions } => {
            // Pixels whose centre the object covers in capture 1 move with it.
            let p0 = positions[0];
            let (r0, c0) = ((rect.row - 1) as f64, (rect.col - 1) as f64);
            for r in 0..rows {
                for c in 0..cols {
                    let y = r as f64 - p0[0] + 0.5;
                    let x = c as f64 - p0[1] + 0.5;
                    let inside = y >= r0
                        && y < r0 + rect.rows as f64
                        && x >= c0
                        && x < c0 + rect.cols as f64;
                    if inside {
                        for k in 0..n {
                            field[[k, r, c, 0]] = (positions[k][0] - p0[0]) as f32;
                            field[[k, r, c, 1]] = (positions[k][1] - p0[1]) as f32;
                        }
                    }
                }
            }
        }
    }
    field
}
