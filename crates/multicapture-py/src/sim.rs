//! `simulate`: the paper's camera simulator with `multicapture simulate`'s
//! options by the same names (`--photons-per-level` is `photons_per_level`),
//! the same defaults and the same checks, in memory.

use std::path::PathBuf;

use multicapture::ReadMode;
use multicapture::simulate::{
    AdcGain, MotionSpec, SceneSpec, SensorConfig, SimConfig, Window, simulate as run_simulation,
};
use pyo3::prelude::*;

use crate::progress::CallbackProgress;
use crate::stack::Stack;
use crate::{py_err, py_msg};

/// `--adc-gain`: "auto" or a positive number of electrons per DV (a number
/// here may also be given as a float; the range is checked with the sensor).
fn adc_gain(value: &Bound<'_, PyAny>) -> PyResult<AdcGain> {
    if let Ok(e_per_dv) = value.extract::<f64>() {
        return Ok(AdcGain::Fixed { e_per_dv });
    }
    let s: String = value.extract()?;
    if s == "auto" {
        return Ok(AdcGain::Auto);
    }
    match s.parse::<f64>() {
        Ok(e_per_dv) => Ok(AdcGain::Fixed { e_per_dv }),
        Err(_) => Err(py_msg(format!(
            "adc_gain '{s}': expected 'auto' or a positive number of electrons per DV"
        ))),
    }
}

/// A count option (`captures`, `substeps`, ...) as the CLI parses it.
fn count(name: &str, v: i64) -> PyResult<usize> {
    usize::try_from(v)
        .map_err(|_| py_msg(format!("invalid {name}: {v}; valid: a whole number >= 0")))
}

/// `window`: "ROW,COL,ROWS,COLS" or a sequence of four integers.
fn window(value: &Bound<'_, PyAny>) -> PyResult<Window> {
    let text = match value.extract::<String>() {
        Ok(s) => s,
        Err(_) => {
            let parts: Vec<i64> = value.extract()?;
            parts
                .iter()
                .map(i64::to_string)
                .collect::<Vec<_>>()
                .join(",")
        }
    };
    Window::parse(&text).map_err(py_err)
}

/// Simulates a multi-capture exposure; the options are `multicapture
/// simulate`'s (see its --help), by the same names and defaults.
#[pyfunction]
#[pyo3(signature = (
    scene=None, *, scene_frames=None, window=None, border=None, motion="none", substeps=1,
    captures=16, tau=0.01, photons_per_level=30.0, qe=0.25, read_noise=60.0, dark_current=0.0,
    full_well=None, adc_bits=8, adc_gain=None, no_noise=false, no_adc=false,
    mode="nondestructive", seed=0, progress=None
))]
#[allow(clippy::too_many_arguments)]
pub fn simulate(
    py: Python<'_>,
    scene: Option<&str>,
    scene_frames: Option<PathBuf>,
    window: Option<&Bound<'_, PyAny>>,
    border: Option<i64>,
    motion: &str,
    substeps: i64,
    captures: i64,
    tau: f64,
    photons_per_level: f64,
    qe: f64,
    read_noise: f64,
    dark_current: f64,
    full_well: Option<f64>,
    adc_bits: i64,
    adc_gain: Option<&Bound<'_, PyAny>>,
    no_noise: bool,
    no_adc: bool,
    mode: &str,
    seed: u64,
    progress: Option<Py<PyAny>>,
) -> PyResult<Stack> {
    let scene = match (scene, scene_frames) {
        (Some(_), Some(_)) => {
            return Err(py_msg("give scene or scene_frames, not both"));
        }
        (_, Some(dir)) => {
            if !dir.is_dir() {
                return Err(py_msg(format!(
                    "scene_frames {}: not a folder",
                    dir.display()
                )));
            }
            SceneSpec::Frames(dir)
        }
        (Some(s), None) => SceneSpec::parse(s).map_err(py_err)?,
        (None, None) => return Err(py_msg("give scene or scene_frames")),
    };
    let mode = match mode {
        "nondestructive" => ReadMode::Nondestructive,
        "destructive" => ReadMode::Destructive,
        other => {
            return Err(py_msg(format!(
                "unknown mode '{other}'; valid: nondestructive, destructive"
            )));
        }
    };
    let adc_bits = u32::try_from(adc_bits)
        .map_err(|_| py_msg(format!("invalid adc-bits: {adc_bits}; valid: 1 to 24")))?;
    let sensor = SensorConfig {
        captures: count("captures", captures)?,
        tau_s: tau,
        photons_per_level,
        qe,
        read_noise_e: read_noise,
        dark_current_e_per_s: dark_current,
        full_well_e: full_well,
        adc_bits: (!no_adc).then_some(adc_bits),
        adc_gain: adc_gain
            .map(self::adc_gain)
            .transpose()?
            .unwrap_or(AdcGain::Auto),
        noise: !no_noise,
        mode,
        substeps: count("substeps", substeps)?,
        seed,
        fpn: Default::default(),
    };
    let cfg = SimConfig {
        scene,
        window: window.map(self::window).transpose()?,
        border: border.map(|b| count("border", b)).transpose()?,
        motion: MotionSpec::parse(motion).map_err(py_err)?,
        sensor,
    };
    let progress = CallbackProgress::new(progress);
    let sim = py.detach(|| run_simulation(&cfg, &progress));
    if let Some(e) = progress.take_error() {
        return Err(e);
    }
    let sim = sim.map_err(py_err)?;
    Ok(Stack::from_owned(
        py,
        sim.stack,
        Some(sim.truth),
        sim.motion_field,
        None,
    ))
}
