//! The capture stack: the one currency between pipeline stages and the on-disk
//! interchange format (DESIGN.md section 2; the paper's `Q` array of section II.1).
//!
//! A stack holds `N + 1` frames of `rows x cols` pixels, axis order
//! (capture, row, col): frame 0 is the reset read, frames `1..=N` the reads after
//! each capture of `tau_s` seconds. In [`ReadMode::Nondestructive`] mode frame `k`
//! is the charge integrated since reset (equation 2.1.2); in
//! [`ReadMode::Destructive`] mode (a burst of ordinary frames) frame `k` holds
//! only the charge of capture `k`, with its own read noise.
//!
//! # Sign convention for motion
//!
//! Motion is always the displacement of the *scene on the sensor*, in pixels,
//! as `(drow, dcol)`: a scene point seen at sensor pixel `p` during capture 1 is
//! seen at `p + position[k] - position[0]` during capture `k + 1`. Positive
//! `drow` moves scene content down (to larger row index), positive `dcol` to the
//! right. The simulator, the oracle motion field and every estimator use this
//! convention; `tests` check it against each other.
//!
//! # Units
//!
//! Frames are stored in digital values (`Units::Dv`) or electrons. Everything
//! inside the pipeline works in electrons: [`CaptureStack::electrons_per_unit`]
//! converts. Output images are photocurrent estimates in DV at the full exposure
//! `N * tau_s` (see [`crate::estimate`]).

use ndarray::{Array3, ArrayRef3, ArrayView2, ArrayView3, Axis, CowArray, Ix3, s};
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::io::mapped::MappedF32;
use crate::pixel_maps::PixelMaps;

/// The value of the sidecar's `format` field.
pub const FORMAT_NAME: &str = "multicapture-stack";
/// Reads within this many read-noise standard deviations of the full well are
/// treated as saturated ([`StackMeta::saturation_e`]).
pub const SATURATION_MARGIN_SIGMA: f64 = 4.0;
/// The sidecar version this library writes and reads.
pub const FORMAT_VERSION: u32 = 1;
/// The most captures a stack may have: per-pixel read counts (`--kept`,
/// the estimators' degrees of freedom) are 16-bit.
pub const MAX_CAPTURES: usize = u16::MAX as usize;
/// The largest magnitude, in electrons, of any charge a stack holds and of
/// its read noise and full well; dark current is bounded by the same number
/// of electrons per second. Real sensors stay below 1e8 electrons; the bound
/// keeps every square and sum the estimators form finite and exact to far
/// better than an electron in f64, so that an absurd value (a gain or read
/// noise of 1e300, a value near the f32 maximum) is refused instead of
/// giving an image of infinities or zeros.
pub const MAX_ELECTRONS: f64 = 1e15;
/// The range of `gain_e_per_dv` (electrons per DV) a sidecar may give: far
/// beyond real conversion gains (about 0.01 to 1000), and narrow enough that
/// every output in DV stays a normal f32 number.
pub const GAIN_RANGE_E_PER_DV: (f64, f64) = (1e-9, 1e9);
/// The longest capture a sidecar may give, seconds (a year).
pub const MAX_TAU_S: f64 = 3.2e7;

/// How the sensor was read.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ReadMode {
    /// Non-destructive reads of one integration (multi-capture CMOS): frame `k`
    /// is cumulative charge, read noise is independent per read, so frame
    /// differences have MA(1) read noise.
    Nondestructive,
    /// A burst of ordinary frames: frame `k` is the charge of capture `k` alone,
    /// with `read_noise_e` of independent noise per frame.
    Destructive,
}

/// Units of the stored frame values.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Units {
    /// Digital values (ADC codes); multiply by `gain_e_per_dv` for electrons.
    Dv,
    /// Electrons.
    Electrons,
}

/// How the ADC turned charge into a code.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum AdcRounding {
    /// Round to nearest: quantization error has mean 0.
    #[default]
    Round,
    /// Truncate down (the paper's `floor`): error has mean `-step / 2`, which
    /// the estimators undo.
    Floor,
}

/// The scene's motion as the simulator made it (see the module's sign convention).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "lowercase", deny_unknown_fields)]
pub enum MotionTruth {
    /// The whole scene shifts by `positions[k]` during capture `k + 1`.
    Global {
        /// One `[drow, dcol]` per capture, in pixels.
        positions: Vec<[f64; 2]>,
    },
    /// A dense per-pixel displacement: file (next to the sidecar) of an f32
    /// array of shape `(N, rows, cols, 2)`: where the scene point seen at pixel
    /// `(r, c)` of capture 1 is during capture `k + 1`, relative to `(r, c)`.
    Field {
        /// File name of the `.npy`, relative to the sidecar.
        file: String,
    },
    /// The scene itself changed from capture to capture (simulated from a
    /// sequence of frames, `simulate --scene-frames`): no motion describes
    /// it, so there is no truth motion and no oracle; the truth image is the
    /// first frame. Sidecar: `{"kind": "scene-frames", "note": "..."}`.
    #[serde(rename = "scene-frames")]
    SceneFrames {
        /// What the stack is, for people reading the sidecar.
        note: String,
    },
}

/// Ground truth written by the simulator.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Truth {
    /// File name (relative to the sidecar) of the truth image: f32 `(rows, cols)`,
    /// the scene in scene levels at the first capture's position.
    pub image: String,
    /// Mean photo-electrons per scene level per pixel per capture
    /// (`photons_per_level * qe`, plus nothing for dark current).
    pub electrons_per_level_per_capture: f64,
    /// The motion of the scene.
    pub motion: MotionTruth,
    /// The paper's black border (mask offset) the simulator applied, pixels;
    /// the paper's oracle (`realMVF`) takes it as its offset.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub border_px: Option<usize>,
    /// The sensor's true conversion gain, e-/DV, where the sidecar's own
    /// may differ (withheld, or filled in by `calibrate`): what metrics
    /// convert the truth with.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub gain_e_per_dv: Option<f64>,
    /// The sensor's true read noise, electrons rms, where the sidecar's own
    /// may differ.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub read_noise_e: Option<f64>,
    /// A colour (mosaic) stack's truth: the RGB scene and each channel's
    /// electrons per level ([`crate::colour`]); `image` is then its luma.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub colour: Option<crate::colour::ColourTruth>,
}

fn default_true() -> bool {
    true
}

/// The sidecar's `pixel_maps` section: files (relative to the sidecar) of
/// per-pixel fixed-pattern maps that the estimators use ([`PixelMaps`]).
/// Each is an f32 `.npy` of shape `(rows, cols)`.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PixelMapFiles {
    /// The photo-response map (EMVA 1288's PRNU): each pixel's response
    /// relative to the mean pixel, mean 1 (`NAME.prnu.npy`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub response: Option<String>,
    /// The dark-offset map (EMVA 1288's DSNU): each pixel's dark signal
    /// offset, electrons, added to every read (`NAME.dsnu.npy`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub dark_offset_e: Option<String>,
}

/// The sidecar (`NAME.json`) of a stack: what an estimator must know.
///
/// A field the format does not know is an error when the sidecar is read
/// (a misspelt optional field, `adc_rouding`, would otherwise be ignored
/// and its default used in silence).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StackMeta {
    /// Always [`FORMAT_NAME`].
    pub format: String,
    /// Always [`FORMAT_VERSION`].
    pub version: u32,
    /// How the sensor was read.
    pub mode: ReadMode,
    /// Units of the stored values.
    pub units: Units,
    /// Duration of one capture, seconds.
    pub tau_s: f64,
    /// Standard deviation of the read noise of one read, electrons
    /// (destructive mode: of one whole frame).
    pub read_noise_e: f64,
    /// Conversion gain, electrons per DV (also the quantization step in electrons).
    pub gain_e_per_dv: f64,
    /// ADC bit depth; `None` when the values were not digitized.
    pub adc_bits: Option<u32>,
    /// Full-well capacity in electrons; `None` means no clipping.
    pub full_well_e: Option<f64>,
    /// Whether frame 0 has already been subtracted from every frame.
    pub cds_applied: bool,
    /// Quantizer rounding (absent means `round`).
    #[serde(default)]
    pub adc_rounding: AdcRounding,
    /// Whether the top ADC code means "clipped" (absent means true). The
    /// paper's automatic gain maps the brightest read to the top code without
    /// clipping, so the simulator writes false there.
    #[serde(default = "default_true")]
    pub adc_clips: bool,
    /// Dark current, electrons per second, if known (absent means 0).
    #[serde(default)]
    pub dark_current_e_per_s: f64,
    /// Per-pixel fixed-pattern maps, when known ([`PixelMaps`]): file names
    /// relative to the sidecar. A stack in memory carries the maps
    /// themselves ([`CaptureStack::maps`]); the writer fills these names in.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pixel_maps: Option<PixelMapFiles>,
    /// What `calibrate` measured, with standard errors and its method,
    /// when it filled in this sidecar's numbers.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub calibration: Option<crate::calibrate::CalibrationSummary>,
    /// The colour filter array over the pixels (`"RGGB"`, `"BGGR"`,
    /// `"GRBG"`, `"GBRG"`), absent for a monochrome sensor: each pixel then
    /// measures one channel ([`crate::colour`]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cfa: Option<crate::colour::Cfa>,
    /// Ground truth, for simulated stacks.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub truth: Option<Truth>,
}

impl StackMeta {
    /// A sidecar with the paper's sensor (read noise 60 e-, tau 10 ms) and no
    /// ADC, in electrons, CDS applied; adjust fields as needed.
    pub fn electrons(mode: ReadMode, tau_s: f64, read_noise_e: f64) -> Self {
        StackMeta {
            format: FORMAT_NAME.to_string(),
            version: FORMAT_VERSION,
            mode,
            units: Units::Electrons,
            tau_s,
            read_noise_e,
            gain_e_per_dv: 1.0,
            adc_bits: None,
            full_well_e: None,
            cds_applied: true,
            adc_rounding: AdcRounding::Round,
            adc_clips: true,
            dark_current_e_per_s: 0.0,
            pixel_maps: None,
            calibration: None,
            cfa: None,
            truth: None,
        }
    }

    /// Checks every field for a valid value.
    pub fn validate(&self) -> Result<()> {
        if self.format != FORMAT_NAME {
            return Err(Error::param(
                "format",
                format!("'{}' (valid: '{FORMAT_NAME}')", self.format),
            ));
        }
        if self.version != FORMAT_VERSION {
            return Err(Error::param(
                "version",
                format!("{} (valid: {FORMAT_VERSION})", self.version),
            ));
        }
        let in_range =
            |name: &'static str, v: f64, lo: f64, lo_open: bool, hi: f64, valid: &str| {
                let above = if lo_open { v > lo } else { v >= lo };
                if v.is_finite() && above && v <= hi {
                    Ok(())
                } else {
                    Err(Error::param(
                        name,
                        format!("{} (valid: {valid})", number(v)),
                    ))
                }
            };
        in_range(
            "tau_s",
            self.tau_s,
            0.0,
            true,
            MAX_TAU_S,
            &format!("a positive number of seconds, at most {MAX_TAU_S:e}"),
        )?;
        let electrons = format!("at most {MAX_ELECTRONS:e}");
        in_range(
            "read_noise_e",
            self.read_noise_e,
            0.0,
            false,
            MAX_ELECTRONS,
            &format!(">= 0 electrons, {electrons}"),
        )?;
        let (g_lo, g_hi) = GAIN_RANGE_E_PER_DV;
        in_range(
            "gain_e_per_dv",
            self.gain_e_per_dv,
            g_lo,
            false,
            g_hi,
            &format!("a positive number of electrons per DV, {g_lo:e} to {g_hi:e}"),
        )?;
        if let Some(bits) = self.adc_bits
            && !(1..=32).contains(&bits)
        {
            return Err(Error::param(
                "adc_bits",
                format!("{bits} (valid: 1 to 32, or null)"),
            ));
        }
        if let Some(fw) = self.full_well_e {
            in_range(
                "full_well_e",
                fw,
                0.0,
                true,
                MAX_ELECTRONS,
                &format!("a positive number of electrons, {electrons}, or null"),
            )?;
        }
        in_range(
            "dark_current_e_per_s",
            self.dark_current_e_per_s,
            0.0,
            false,
            MAX_ELECTRONS,
            &format!(">= 0 electrons per second, {electrons}"),
        )?;
        if let Some(t) = &self.truth {
            in_range(
                "truth.electrons_per_level_per_capture",
                t.electrons_per_level_per_capture,
                0.0,
                true,
                MAX_ELECTRONS,
                &format!("> 0, {electrons}"),
            )?;
            for &e in t
                .colour
                .iter()
                .flat_map(|c| &c.electrons_per_level_per_capture)
            {
                in_range(
                    "truth.colour.electrons_per_level_per_capture",
                    e,
                    0.0,
                    true,
                    MAX_ELECTRONS,
                    &format!("> 0, {electrons}"),
                )?;
            }
        }
        Ok(())
    }

    /// Electrons per stored unit.
    pub fn electrons_per_unit(&self) -> f64 {
        match self.units {
            Units::Dv => self.gain_e_per_dv,
            Units::Electrons => 1.0,
        }
    }

    /// Quantization step of the ADC in electrons, when digitized.
    pub fn adc_step_e(&self) -> Option<f64> {
        self.adc_bits.map(|_| self.gain_e_per_dv)
    }

    /// Variance (electrons^2) of one read after CDS, quantization included
    /// (`step^2 / 12`). This is the `sigma_r^2` of the per-read noise model.
    pub fn read_variance_e2(&self) -> f64 {
        let q = self.adc_step_e().unwrap_or(0.0);
        self.read_noise_e * self.read_noise_e + q * q / 12.0
    }

    /// Variance (electrons^2) of the reset read: `read_noise_e^2`, plus the
    /// quantization term only when the reset frame was digitized on its own
    /// (CDS not applied before the ADC).
    pub fn reset_read_variance_e2(&self) -> f64 {
        if self.cds_applied {
            self.read_noise_e * self.read_noise_e
        } else {
            self.read_variance_e2()
        }
    }

    /// Mean error (electrons) that the quantizer adds to each read: `-step/2`
    /// for floor, 0 for round. Estimators subtract it.
    pub fn adc_offset_e(&self) -> f64 {
        match (self.adc_step_e(), self.adc_rounding) {
            (Some(q), AdcRounding::Floor) => -0.5 * q,
            _ => 0.0,
        }
    }

    /// The charge (electrons, after CDS) at or above which a read is treated as
    /// saturated, if any: the full well less [`SATURATION_MARGIN_SIGMA`] read-noise
    /// standard deviations, and the top ADC code when it clips.
    ///
    /// The well clips the *charge*; the read noise is added after it, so a
    /// saturated read scatters around the full well, half of it below. A read
    /// within the margin of the well may be saturated and is not trusted; a
    /// clipping ADC's top code is exact.
    pub fn saturation_e(&self) -> Option<f64> {
        let well = self
            .full_well_e
            .map(|fw| (fw - SATURATION_MARGIN_SIGMA * self.read_noise_e).max(0.0));
        let adc = match (self.adc_bits, self.adc_clips) {
            (Some(bits), true) => Some(((1u64 << bits) - 1) as f64 * self.gain_e_per_dv),
            _ => None,
        };
        match (well, adc) {
            (Some(a), Some(b)) => Some(a.min(b)),
            (a, b) => a.or(b),
        }
    }
}

/// A number for a message: plain, or in exponent form where plain would be
/// a long run of digits (`1e300`, `3.4e38`, `1e-12`).
fn number(v: f64) -> String {
    if v != 0.0 && v.is_finite() && !(1e-4..1e9).contains(&v.abs()) {
        format!("{v:e}")
    } else {
        format!("{v}")
    }
}

/// [`number`] for a stored f32 value, at f32 precision.
fn number_f32(v: f32) -> String {
    if v != 0.0 && v.is_finite() && !(1e-4..1e9).contains(&v.abs()) {
        format!("{v:e}")
    } else {
        format!("{v}")
    }
}

/// The value checks of [`CaptureStack::new`] for one sidecar: finite, at
/// most [`MAX_ELECTRONS`] in magnitude once in electrons, and within the
/// ADC's codes where the sidecar gives `adc_bits`. The readers run it on
/// each block of values as they read it ([`crate::io`]), in parallel, so a
/// stack from a file is checked in the pass that loads it.
#[derive(Debug, Clone, Copy)]
pub(crate) struct ValueCheck {
    e_per_unit: f64,
    /// [`MAX_ELECTRONS`] in stored units.
    max_stored: f64,
    /// The largest f32 at most `max_stored`, and the ADC's code range in
    /// stored units, widened by half a code (infinite without an ADC), as
    /// the f32 bounds that give the f64 comparisons' answer for every f32
    /// (so the scan runs on f32 lanes, with no conversion).
    max32: f32,
    lo32: f32,
    hi32: f32,
}

/// The largest f32 at most `t` (`t` not NaN).
fn f32_at_most(t: f64) -> f32 {
    let f = t as f32;
    if f64::from(f) <= t {
        f
    } else if f == f32::INFINITY {
        f32::MAX
    } else if f == 0.0 {
        -f32::from_bits(1)
    } else if f > 0.0 {
        f32::from_bits(f.to_bits() - 1)
    } else {
        f32::from_bits(f.to_bits() + 1)
    }
}

/// The smallest f32 at least `t` (`t` not NaN).
fn f32_at_least(t: f64) -> f32 {
    -f32_at_most(-t)
}

/// Values per block of [`ValueCheck::first_bad`]'s branch-free scan.
const CHECK_BLOCK: usize = 1024;
/// Values per parallel task of [`check_values`].
const CHECK_TASK: usize = 1 << 18;

impl ValueCheck {
    pub(crate) fn new(meta: &StackMeta) -> Self {
        let e_per_unit = meta.electrons_per_unit();
        let (lo, hi) = match meta.adc_bits {
            Some(bits) => {
                let top = ((1u64 << bits) - 1) as f64;
                let lo = if meta.cds_applied { -top } else { 0.0 };
                let dv_per_unit = e_per_unit / meta.gain_e_per_dv;
                ((lo - 0.5) / dv_per_unit, (top + 0.5) / dv_per_unit)
            }
            None => (f64::NEG_INFINITY, f64::INFINITY),
        };
        let max_stored = MAX_ELECTRONS / e_per_unit;
        ValueCheck {
            e_per_unit,
            max_stored,
            max32: f32_at_most(max_stored),
            lo32: f32_at_least(lo),
            hi32: f32_at_most(hi),
        }
    }

    /// Whether `v` fails a check: not finite, `|v| > max_stored`, or
    /// outside `lo..=hi` (NaN fails every comparison, an infinity the first).
    #[inline]
    fn bad(&self, v: f32) -> bool {
        !((v.abs() <= self.max32) & (v >= self.lo32) & (v <= self.hi32))
    }

    /// The index of the first value of `values` that fails, if any: blocks
    /// are scanned without branches (so the loop vectorises) and only a
    /// block with a bad value is searched for it.
    pub(crate) fn first_bad(&self, values: &[f32]) -> Option<usize> {
        values
            .chunks(CHECK_BLOCK)
            .enumerate()
            .find(|(_, block)| {
                // an integer or-reduction of the comparisons: vectorised
                let mut any = 0u32;
                for &v in block.iter() {
                    any |= u32::from(self.bad(v));
                }
                any != 0
            })
            .and_then(|(b, block)| {
                block
                    .iter()
                    .position(|&v| self.bad(v))
                    .map(|i| b * CHECK_BLOCK + i)
            })
    }

    /// The error for the bad value `v` at (frame, row, col) `idx`.
    pub(crate) fn error(&self, meta: &StackMeta, idx: (usize, usize, usize), v: f32) -> Error {
        let unit = match meta.units {
            Units::Dv => "DV",
            Units::Electrons => "electrons",
        };
        let msg = if !v.is_finite() {
            format!("value {v} at (frame, row, col) = {idx:?}: every value must be finite")
        } else if f64::from(v).abs() > self.max_stored {
            format!(
                "value {} {unit} at (frame, row, col) = {idx:?} is {} electrons; valid: at most {MAX_ELECTRONS:e} electrons in magnitude (check units and gain_e_per_dv)",
                number_f32(v),
                number(f64::from(v) * self.e_per_unit)
            )
        } else {
            let bits = meta.adc_bits.unwrap_or_default();
            let top = ((1u64 << bits) - 1) as f64;
            let range = if meta.cds_applied {
                format!("-{top} to {top} with cds_applied")
            } else {
                format!("0 to {top}")
            };
            format!(
                "value {v} {unit} at (frame, row, col) = {idx:?} is not a code of the {bits}-bit ADC the sidecar gives (valid: {range}); if the values are not ADC codes, set adc_bits to null"
            )
        };
        Error::InvalidStack(msg)
    }
}

/// The (frame, row, col) of element `flat` of a C-order array of `dim`.
pub(crate) fn unflatten(flat: usize, dim: (usize, usize, usize)) -> (usize, usize, usize) {
    let (_, rows, cols) = dim;
    (flat / (rows * cols), flat / cols % rows, flat % cols)
}

/// The value checks of [`CaptureStack::new`], in parallel; the first bad
/// value (in (frame, row, col) order, whatever the threads) is named with
/// its (frame, row, col).
fn check_values(data: ArrayView3<f32>, meta: &StackMeta) -> Result<()> {
    use rayon::prelude::*;
    let check = ValueCheck::new(meta);
    let bad = match data.as_slice() {
        Some(values) => values
            .par_chunks(CHECK_TASK)
            .enumerate()
            .find_map_first(|(t, c)| check.first_bad(c).map(|i| t * CHECK_TASK + i))
            .map(|flat| unflatten(flat, data.dim())),
        // any other layout: frame by frame, each in logical order
        None => data
            .axis_iter(Axis(0))
            .into_par_iter()
            .enumerate()
            .find_map_first(|(k, frame)| {
                frame
                    .indexed_iter()
                    .find(|&(_, &v)| check.bad(v))
                    .map(|((r, c), _)| (k, r, c))
            }),
    };
    match bad {
        None => Ok(()),
        Some(idx) => Err(check.error(meta, idx, data[idx])),
    }
}

/// A validated stack: `N + 1` frames (capture, row, col) and their sidecar.
///
/// The frames are owned ([`CaptureStack::new`], a `CaptureStack<'static>`),
/// borrowed from memory the caller keeps ([`CaptureStack::from_view`], e.g. a
/// numpy array read without a copy), or a read-only memory map of a stack
/// file ([`crate::io::stack_file::read_stack`] of a `.npy` of f32, a
/// `CaptureStack<'static>` that holds its mapping); every stage reads them
/// through [`CaptureStack::data`] alike.
#[derive(Debug, Clone)]
pub struct CaptureStack<'a> {
    data: Frames<'a>,
    meta: StackMeta,
    maps: PixelMaps,
}

/// Where a stack's frames are.
#[derive(Debug, Clone)]
enum Frames<'a> {
    /// Owned or borrowed.
    Array(CowArray<'a, f32, Ix3>),
    /// A mapped file's values, and a view of them in C order. The view's
    /// lifetime is a stand-in: the values live as long as the mapping beside
    /// it, and the view is only handed out reborrowed ([`Frames::view`]).
    Mapped {
        _map: MappedF32,
        view: ArrayView3<'static, f32>,
    },
}

impl Frames<'_> {
    fn array(&self) -> &ArrayRef3<f32> {
        match self {
            Frames::Array(a) => a,
            Frames::Mapped { view, .. } => view,
        }
    }

    fn view(&self) -> ArrayView3<'_, f32> {
        self.array().view()
    }
}

impl CaptureStack<'static> {
    /// Builds a stack, checking the sidecar ([`StackMeta::validate`]), the
    /// shape (the reset read plus 2 to [`MAX_CAPTURES`] captures, at least
    /// 1x1 pixels) and every value: finite, at most [`MAX_ELECTRONS`] in
    /// magnitude once in electrons, and, where the sidecar gives `adc_bits`,
    /// a code the ADC can produce (0 to `2^adc_bits - 1`, or down to
    /// `-(2^adc_bits - 1)` once the reset read is subtracted, to within half
    /// a code).
    pub fn new(data: Array3<f32>, meta: StackMeta) -> Result<Self> {
        Self::checked(Frames::Array(CowArray::from(data)), meta)
    }

    /// A stack over a mapped file's values (C order, `dim`) that the reader
    /// has checked for `meta` ([`CaptureStack::values_prechecked`]).
    pub(crate) fn mapped_prechecked(
        map: MappedF32,
        dim: (usize, usize, usize),
        meta: StackMeta,
    ) -> Result<Self> {
        let values = map.as_slice();
        // SAFETY: the values are in the mapping, which `Frames::Mapped`
        // holds beside the view (clones share it), so they live as long as
        // the view; the view is never handed out with this lifetime.
        let values: &'static [f32] =
            unsafe { std::slice::from_raw_parts(values.as_ptr(), values.len()) };
        let view = ArrayView3::from_shape(dim, values).map_err(|_| {
            Error::InvalidStack(format!(
                "a mapping of {} values for frames of {dim:?}",
                values.len()
            ))
        })?;
        Self::prechecked(Frames::Mapped { _map: map, view }, meta)
    }
}

impl<'a> CaptureStack<'a> {
    /// Builds a stack over frames the caller owns, without copying them, with
    /// the checks of [`CaptureStack::new`]. Any memory layout is accepted
    /// (strided or not); C order reads fastest.
    pub fn from_view(data: ArrayView3<'a, f32>, meta: StackMeta) -> Result<Self> {
        Self::checked(Frames::Array(CowArray::from(data)), meta)
    }

    fn checked(data: Frames<'a>, meta: StackMeta) -> Result<Self> {
        let stack = Self::prechecked(data, meta)?;
        check_values(stack.data.view(), &stack.meta)?;
        Ok(stack)
    }

    /// [`CaptureStack::new`] for frames whose values a reader has already
    /// checked with [`ValueCheck`] for this `meta` as it read them: the
    /// sidecar and the shape are checked here, the values not again.
    pub(crate) fn values_prechecked(data: CowArray<'a, f32, Ix3>, meta: StackMeta) -> Result<Self> {
        Self::prechecked(Frames::Array(data), meta)
    }

    fn prechecked(data: Frames<'a>, meta: StackMeta) -> Result<Self> {
        meta.validate()?;
        let (frames, rows, cols) = data.view().dim();
        if frames < 3 {
            return Err(Error::InvalidStack(format!(
                "{frames} frames: need the reset read plus at least 2 captures (shape (N+1, rows, cols) with N >= 2)"
            )));
        }
        if frames - 1 > MAX_CAPTURES {
            return Err(Error::InvalidStack(format!(
                "{} captures; valid: 2 to {MAX_CAPTURES} (per-pixel read counts are 16-bit)",
                frames - 1
            )));
        }
        if rows == 0 || cols == 0 {
            return Err(Error::InvalidStack(format!(
                "frames are {rows}x{cols}: need at least one pixel"
            )));
        }
        Ok(CaptureStack {
            data,
            meta,
            maps: PixelMaps::none(),
        })
    }

    /// The stack with per-pixel fixed-pattern maps, which the estimators
    /// then use ([`crate::pixel_maps`]); the maps must be the frames' size.
    pub fn with_maps(mut self, maps: PixelMaps) -> Result<Self> {
        if let Some(dim) = maps.dim()
            && dim != (self.rows(), self.cols())
        {
            return Err(Error::InvalidStack(format!(
                "pixel maps of {}x{} for frames of {}x{}; they must be the same size",
                dim.0,
                dim.1,
                self.rows(),
                self.cols()
            )));
        }
        self.maps = maps;
        Ok(self)
    }

    /// Replaces the sidecar, checked as [`CaptureStack::new`] checks it
    /// (e.g. with calibrated numbers filled in); the frames and maps stay.
    /// On an error the stack is left as it was.
    pub fn set_meta(&mut self, meta: StackMeta) -> Result<()> {
        meta.validate()?;
        check_values(self.data.view(), &meta)?;
        self.meta = meta;
        Ok(())
    }

    /// The per-pixel fixed-pattern maps (none unless given).
    pub fn maps(&self) -> &PixelMaps {
        &self.maps
    }

    /// The stack without its maps (e.g. to withhold them from a simulated
    /// stack's sidecar).
    pub fn without_maps(mut self) -> Self {
        self.maps = PixelMaps::none();
        self
    }

    /// Whether the readers subtract the dark-offset map from each frame:
    /// destructive frames stored with `cds_applied` (elsewhere the offset
    /// cancels in a difference of reads, see [`crate::pixel_maps`]).
    fn subtracts_dark_offset(&self) -> bool {
        self.meta.mode == ReadMode::Destructive
            && self.meta.cds_applied
            && self.maps.dark_offset_e().is_some()
    }

    /// The frames, axis order (capture, row, col), in the stored units.
    pub fn data(&self) -> &ArrayRef3<f32> {
        self.data.array()
    }

    /// Whether the frames are borrowed ([`CaptureStack::from_view`]) rather
    /// than owned or mapped.
    pub fn is_borrowed(&self) -> bool {
        matches!(&self.data, Frames::Array(a) if a.is_view())
    }

    /// Whether the frames are a memory map of the stack's file rather than
    /// in memory of their own (see [`crate::io::stack_file::ReadOptions::map`]).
    pub fn is_mapped(&self) -> bool {
        matches!(self.data, Frames::Mapped { .. })
    }

    /// The sidecar.
    pub fn meta(&self) -> &StackMeta {
        &self.meta
    }

    /// Mutable sidecar access (for tools that fill in calibration).
    pub fn meta_mut(&mut self) -> &mut StackMeta {
        &mut self.meta
    }

    /// Takes the stack apart (copies borrowed frames; the maps are dropped).
    pub fn into_parts(self) -> (Array3<f32>, StackMeta) {
        let data = match self.data {
            Frames::Array(a) => a.into_owned(),
            Frames::Mapped { view, .. } => view.to_owned(),
        };
        (data, self.meta)
    }

    /// Number of captures `N` (frames minus the reset read).
    pub fn captures(&self) -> usize {
        self.data().dim().0 - 1
    }

    /// Rows of the sensor.
    pub fn rows(&self) -> usize {
        self.data().dim().1
    }

    /// Columns of the sensor.
    pub fn cols(&self) -> usize {
        self.data().dim().2
    }

    /// Electrons per stored unit.
    pub fn electrons_per_unit(&self) -> f64 {
        self.meta.electrons_per_unit()
    }

    /// Frame `k` (0 = reset) in stored units.
    pub fn frame(&self, k: usize) -> ArrayView2<'_, f32> {
        self.data.view().index_axis_move(Axis(0), k)
    }

    /// Per-capture charge increments of one pixel in electrons, corrected for the
    /// quantizer's mean offset: `out[k-1]` is the charge collected during capture
    /// `k` (non-destructive: `Q_k - Q_{k-1}` after CDS; destructive: frame `k`
    /// minus the bias frame when CDS is not applied). `well_out[k]` receives the
    /// charge in the well at read `k` (non-destructive: the cumulative `Q_k`
    /// with `Q_0 = 0`; destructive: frame `k`'s own charge), which the
    /// saturation test compares with [`StackMeta::saturation_e`]. Destructive
    /// frames stored with CDS applied have the dark-offset map subtracted
    /// when the stack has one ([`crate::pixel_maps`]). The slices
    /// must have length `N` and `N + 1`.
    pub fn pixel_increments_e(
        &self,
        row: usize,
        col: usize,
        out: &mut [f64],
        well_out: &mut [f64],
    ) {
        let n = self.captures();
        debug_assert_eq!(out.len(), n);
        debug_assert_eq!(well_out.len(), n + 1);
        let data = self.data();
        let e = self.electrons_per_unit();
        // With CDS applied before the ADC, the reset read is exactly 0 and only
        // reads 1..=N carry the quantizer's mean offset; without it, the offsets
        // of frame k and frame 0 cancel in the subtraction.
        let off = if self.meta.cds_applied {
            self.meta.adc_offset_e()
        } else {
            0.0
        };
        let base = if self.meta.cds_applied {
            0.0
        } else {
            f64::from(data[[0, row, col]])
        };
        match self.meta.mode {
            ReadMode::Nondestructive => {
                well_out[0] = 0.0;
                for k in 1..=n {
                    well_out[k] = (f64::from(data[[k, row, col]]) - base) * e - off;
                    out[k - 1] = well_out[k] - well_out[k - 1];
                }
            }
            ReadMode::Destructive => {
                let dark_offset = if self.subtracts_dark_offset() {
                    self.maps.dark_offset_at(row, col)
                } else {
                    0.0
                };
                well_out[0] = 0.0;
                for k in 1..=n {
                    out[k - 1] = (f64::from(data[[k, row, col]]) - base) * e - off - dark_offset;
                    well_out[k] = out[k - 1];
                }
            }
        }
    }

    /// The charge in the well at read `k` (1..=N) of every pixel of row
    /// `row`, in electrons: `out[col]` is [`CaptureStack::pixel_increments_e`]'s
    /// `well_out[k]` for that pixel, to the bit (the same arithmetic), for
    /// callers that walk the stack a row at a time. `out` must have the
    /// stack's column count.
    pub fn row_wells_e(&self, k: usize, row: usize, out: &mut [f64]) {
        debug_assert_eq!(out.len(), self.cols());
        self.chunk_wells_e(k, row, 0, out);
    }

    /// [`CaptureStack::row_wells_e`] for the pixels `col0..col0 +
    /// out.len()` of row `row`.
    pub fn chunk_wells_e(&self, k: usize, row: usize, col0: usize, out: &mut [f64]) {
        debug_assert!((1..=self.captures()).contains(&k));
        debug_assert!(col0 + out.len() <= self.cols());
        let e = self.electrons_per_unit();
        let cols = col0..col0 + out.len();
        let data = self.data();
        let read = data.slice(s![k, row, cols.clone()]);
        if self.meta.cds_applied {
            let off = self.meta.adc_offset_e();
            let to_e = |x: f32| f64::from(x) * e - off;
            match read.as_slice() {
                Some(read) => out.iter_mut().zip(read).for_each(|(o, &x)| *o = to_e(x)),
                None => out
                    .iter_mut()
                    .zip(read.iter())
                    .for_each(|(o, &x)| *o = to_e(x)),
            }
            if self.subtracts_dark_offset() {
                for (c, o) in cols.zip(out.iter_mut()) {
                    *o -= self.maps.dark_offset_at(row, c);
                }
            }
        } else {
            let reset = data.slice(s![0, row, cols]);
            let to_e = |x: f32, b: f32| (f64::from(x) - f64::from(b)) * e;
            match (read.as_slice(), reset.as_slice()) {
                (Some(read), Some(reset)) => {
                    for ((o, &x), &b) in out.iter_mut().zip(read).zip(reset) {
                        *o = to_e(x, b);
                    }
                }
                _ => {
                    for ((o, &x), &b) in out.iter_mut().zip(read.iter()).zip(reset.iter()) {
                        *o = to_e(x, b);
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ndarray::ShapeBuilder;

    /// The f32 bounds of the value check answer as the f64 comparisons do,
    /// for values at, just inside and just outside each bound.
    #[test]
    fn value_check_bounds_in_f32_agree_with_f64() {
        let next = |v: f32, up: bool| {
            let b = v.to_bits();
            match (v >= 0.0, up) {
                _ if v == 0.0 => f32::from_bits(1) * if up { 1.0 } else { -1.0 },
                (true, true) | (false, false) => f32::from_bits(b + 1),
                _ => f32::from_bits(b - 1),
            }
        };
        for t in [
            0.1f64,
            -0.1,
            1e15,
            2.5e-8,
            -3.0e38,
            1e39,
            255.5,
            -255.5,
            0.0,
            1.0 / 3.0,
        ] {
            let lo = f32_at_most(t);
            let hi = f32_at_least(t);
            assert!(f64::from(lo) <= t && f64::from(hi) >= t, "{t}");
            for v in [
                lo,
                hi,
                next(lo, true),
                next(hi, false),
                next(lo, false),
                next(hi, true),
            ] {
                if v.is_finite() {
                    assert_eq!(v <= lo, f64::from(v) <= t, "{v} <= {t}");
                    assert_eq!(v >= hi, f64::from(v) >= t, "{v} >= {t}");
                }
            }
        }
        assert_eq!(f32_at_most(1e300), f32::MAX);
        assert_eq!(f32_at_least(f64::NEG_INFINITY), f32::NEG_INFINITY);
    }

    /// A stack over borrowed frames, in C order or in any other layout,
    /// reconstructs to the bit as the stack that owns them, and borrowing
    /// copies nothing (the view points at the caller's memory).
    #[test]
    fn borrowed_frames_reconstruct_as_owned_ones() {
        use crate::pipeline::{EstimatorKind, MotionMethod, ReconstructOptions, reconstruct};
        use crate::progress::NoProgress;
        use crate::simulate::{Chart, SceneSpec, SimConfig, simulate};
        let mut cfg = SimConfig::paper_setup(SceneSpec::Chart(Chart::DeadLeaves), 60, 60, 3);
        cfg.window = Some(crate::simulate::Window {
            row: 60,
            col: 60,
            rows: 40,
            cols: 48,
        });
        cfg.border = Some(4);
        let sim = simulate(&cfg, &NoProgress).unwrap();
        let owned = &sim.stack;
        let fortran = {
            let d = owned.data();
            let mut f = Array3::<f32>::zeros(d.dim().f());
            f.assign(d);
            f
        };
        for data in [owned.data().view(), fortran.view()] {
            let borrowed = CaptureStack::from_view(data, owned.meta().clone()).unwrap();
            assert!(borrowed.is_borrowed() && !owned.is_borrowed());
            assert_eq!(borrowed.data().as_ptr(), data.as_ptr());
            for (motion, estimator) in [
                (MotionMethod::Auto, EstimatorKind::Blue),
                (MotionMethod::Paper, EstimatorKind::Paper),
                (MotionMethod::None, EstimatorKind::Liu),
            ] {
                let opts = ReconstructOptions { motion, estimator };
                let a = reconstruct(owned, None, &opts, &NoProgress).unwrap();
                let b = reconstruct(&borrowed, None, &opts, &NoProgress).unwrap();
                let bits = |r: &crate::pipeline::ReconstructOutput| -> Vec<u32> {
                    r.reconstruction
                        .image_dv
                        .iter()
                        .map(|v| v.to_bits())
                        .collect()
                };
                assert_eq!(bits(&a), bits(&b), "{motion:?} {estimator:?}");
                assert_eq!(a.reconstruction.variance_dv2, b.reconstruction.variance_dv2);
                assert_eq!(a.displacement, b.displacement);
            }
        }
        // the checks of `new` apply to borrowed frames too
        let mut bad = fortran.clone();
        bad[[1, 2, 3]] = f32::NAN;
        let err = CaptureStack::from_view(bad.view(), owned.meta().clone()).unwrap_err();
        assert!(err.to_string().contains("(1, 2, 3)"), "{err}");
    }

    fn dv_meta(bits: Option<u32>, cds_applied: bool) -> StackMeta {
        let mut m = StackMeta::electrons(ReadMode::Nondestructive, 0.01, 5.0);
        m.units = Units::Dv;
        m.gain_e_per_dv = 2.0;
        m.adc_bits = bits;
        m.cds_applied = cds_applied;
        m
    }

    /// Values the arithmetic cannot hold, and codes the sidecar's ADC cannot
    /// make, are refused with their position; codes at the ADC's edges and
    /// negative differences after CDS are accepted.
    #[test]
    fn values_out_of_range_or_off_the_adc_are_refused() {
        let data = |v: f32| {
            let mut d = Array3::<f32>::from_elem((3, 2, 2), 10.0);
            d[[2, 1, 0]] = v;
            d
        };
        let e = CaptureStack::new(data(3.0e38), dv_meta(None, true)).unwrap_err();
        let msg = e.to_string();
        assert!(
            msg.contains("3e38") && msg.contains("(2, 1, 0)") && msg.contains("1e15"),
            "{msg}"
        );
        let e = CaptureStack::new(data(256.0), dv_meta(Some(8), true)).unwrap_err();
        let msg = e.to_string();
        assert!(
            msg.contains("8-bit ADC") && msg.contains("255") && msg.contains("(2, 1, 0)"),
            "{msg}"
        );
        let e = CaptureStack::new(data(-1.0), dv_meta(Some(8), false)).unwrap_err();
        assert!(e.to_string().contains("0 to 255"), "{e}");
        for (v, bits, cds) in [
            (255.0, 8, true),
            (-255.0, 8, true),
            (0.0, 8, false),
            (4095.0, 12, false),
        ] {
            assert!(
                CaptureStack::new(data(v), dv_meta(Some(bits), cds)).is_ok(),
                "{v} {bits} {cds}"
            );
        }
        // In electrons the code is the value over the gain: 2 e-/DV, 8 bits.
        let mut m = dv_meta(Some(8), false);
        m.units = Units::Electrons;
        assert!(CaptureStack::new(data(510.0), m.clone()).is_ok());
        assert!(CaptureStack::new(data(514.0), m).is_err());
    }

    #[test]
    fn more_captures_than_the_read_counts_hold_are_refused() {
        let d = Array3::<f32>::zeros((MAX_CAPTURES + 2, 1, 1));
        let e = CaptureStack::new(d, dv_meta(None, true)).unwrap_err();
        assert!(
            e.to_string().contains("65536 captures; valid: 2 to 65535"),
            "{e}"
        );
        let d = Array3::<f32>::zeros((MAX_CAPTURES + 1, 1, 1));
        assert!(CaptureStack::new(d, dv_meta(None, true)).is_ok());
    }

    /// Sidecar numbers that would make the arithmetic overflow or vanish
    /// (the gain and read noise of 1e300) are refused.
    #[test]
    fn sidecar_numbers_out_of_range_are_refused() {
        let ok = dv_meta(Some(8), true);
        assert!(ok.validate().is_ok());
        type Set = fn(&mut StackMeta);
        let cases: [(&str, Set); 8] = [
            ("gain_e_per_dv", |m| m.gain_e_per_dv = 1e300),
            ("gain_e_per_dv", |m| m.gain_e_per_dv = 1e-300),
            ("read_noise_e", |m| m.read_noise_e = 1e300),
            ("full_well_e", |m| m.full_well_e = Some(1e300)),
            ("dark_current_e_per_s", |m| m.dark_current_e_per_s = 1e300),
            ("tau_s", |m| m.tau_s = 1e300),
            ("tau_s", |m| m.tau_s = f64::MIN_POSITIVE * 0.0),
            ("read_noise_e", |m| m.read_noise_e = f64::NAN),
        ];
        for (field, set) in cases {
            let mut m = ok.clone();
            set(&mut m);
            let e = m.validate().unwrap_err().to_string();
            assert!(e.contains(field) && e.contains("valid"), "{field}: {e}");
        }
        let mut m = ok.clone();
        m.gain_e_per_dv = 1e300;
        assert!(m.validate().unwrap_err().to_string().contains("1e300"));
    }

    /// A field the format does not know, at the top or in the truth, is an
    /// error that lists the valid ones (a misspelt optional field used to be
    /// ignored and its default used).
    #[test]
    fn unknown_sidecar_fields_are_refused() {
        let mut v = serde_json::to_value(dv_meta(Some(8), true)).unwrap();
        v["adc_rouding"] = serde_json::json!("floor");
        let e = serde_json::from_value::<StackMeta>(v)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("adc_rouding") && e.contains("adc_rounding"),
            "{e}"
        );
        let mut m = dv_meta(Some(8), true);
        m.truth = Some(Truth {
            image: "t.npy".into(),
            electrons_per_level_per_capture: 1.0,
            motion: MotionTruth::Global { positions: vec![] },
            border_px: None,
            gain_e_per_dv: None,
            read_noise_e: None,
            colour: None,
        });
        let mut v = serde_json::to_value(&m).unwrap();
        v["truth"]["border"] = serde_json::json!(3);
        assert!(serde_json::from_value::<StackMeta>(v).is_err());
        let mut v = serde_json::to_value(&m).unwrap();
        v["truth"]["motion"]["position"] = serde_json::json!([]);
        assert!(serde_json::from_value::<StackMeta>(v).is_err());
    }

    /// `row_wells_e` gives `pixel_increments_e`'s wells to the bit, in both
    /// read modes, with and without CDS, with a floor quantizer's offset.
    #[test]
    fn row_wells_are_the_per_pixel_wells() {
        let (n, rows, cols) = (5, 3, 7);
        let data = Array3::from_shape_fn((n + 1, rows, cols), |(k, r, c)| {
            // codes that grow with the read, the reset read away from 0
            (40.0 + 17.0 * k as f32 + 3.0 * r as f32 + (c * c) as f32 * 0.37).floor()
        });
        for mode in [ReadMode::Nondestructive, ReadMode::Destructive] {
            for cds_applied in [true, false] {
                let mut meta = StackMeta::electrons(mode, 0.01, 60.0);
                meta.units = Units::Dv;
                meta.gain_e_per_dv = 2.3;
                meta.adc_bits = Some(12);
                meta.adc_rounding = AdcRounding::Floor;
                meta.cds_applied = cds_applied;
                let stack = CaptureStack::new(data.clone(), meta).unwrap();
                let (mut inc, mut well) = (vec![0.0; n], vec![0.0; n + 1]);
                let mut row = vec![0.0; cols];
                for r in 0..rows {
                    for k in 1..=n {
                        stack.row_wells_e(k, r, &mut row);
                        for (c, &got) in row.iter().enumerate() {
                            stack.pixel_increments_e(r, c, &mut inc, &mut well);
                            assert_eq!(
                                got.to_bits(),
                                well[k].to_bits(),
                                "{mode:?} cds {cds_applied} ({k},{r},{c})"
                            );
                        }
                    }
                }
            }
        }
    }
}
