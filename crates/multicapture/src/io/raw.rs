//! Camera raw files as stacks (issue 20, "raw bursts"; past the paper,
//! whose sensor is read non-destructively: DESIGN.md section 4, "real data
//! in").
//!
//! A burst of raw frames of one scene is a destructive stack
//! ([`crate::ReadMode::Destructive`]): each file is one capture, with its
//! own read noise. The files are decoded by [rawler] (LGPL-2.1), only in a
//! build with the `raw` cargo feature; without it a raw file is the error
//! [`Error::RawFeatureOff`], which says how to rebuild. `docs/raw.md`
//! describes what is read and why.
//!
//! What the stack gets from the files:
//!
//! - the pixels of the active area (masked border pixels dropped), in DV,
//!   with the **black level subtracted** (per position of its repeat
//!   pattern) at the ADC edge: frame 0 (the reset read) is zero and the
//!   sidecar says `cds_applied`;
//! - the colour filter array, as a [`crate::colour::Cfa`] shifted to the
//!   active area's origin (2x2 Bayer patterns; a monochrome sensor gives
//!   none), so the colour pipeline demosaics the result;
//! - the **white level** as the saturation: `full_well_e = (white - black)
//!   x gain` (the largest black of the pattern; at the placeholder gain 1
//!   while the gain is unknown), `adc_bits` the bits that hold the white
//!   level, and `adc_clips` where the top code of those bits is the white
//!   level (black 0, white `2^bits - 1`: then calibration also knows the
//!   clipped reads);
//! - `tau_s` from the exposure time in the metadata;
//! - gain and read noise from a DNG's `NoiseProfile` tag where the file has
//!   one ([`NoiseNumbers::NoiseProfile`]); otherwise from the user's
//!   calibration (`--meta FILE.json`, [`NoiseNumbers::Sidecar`]); otherwise
//!   they are unknown, as a sidecar with null numbers is
//!   ([`crate::io::stack_file::read_stack_uncalibrated`],
//!   `reconstruct --calibrate`).
//!
//! `--meta FILE.json` for a raw input is a JSON object of sidecar fields
//! laid over what the files give (any field of [`crate::StackMeta`]; those
//! that describe how the files were read, `mode`, `units`, `cds_applied`,
//! `adc_bits` and `cfa`, must agree with the files).
//!
//! Out: [`write_linear_dng`] writes a reconstruction as a linear DNG
//! (LinearRaw, 16-bit, the camera's colour matrix) that raw editors open,
//! with the same feature (rawler's DNG writer); without it,
//! [`Error::DngFeatureOff`].
//!
//! Not stacks: one file alone (one capture; a stack needs at least two),
//! a LinearRaw DNG (already demosaicked: three samples per pixel, not a
//! mosaic), and mosaics other than 2x2 Bayer (X-Trans, four-colour). Each
//! is described ([`describe`]) and refused as a stack with an error that
//! says why.

use std::fmt;
use std::path::{Path, PathBuf};

use ndarray::ArrayView3;

use crate::colour::Cfa;
use crate::error::{Error, Result};

#[cfg(feature = "raw")]
mod decode;
#[cfg(feature = "raw")]
mod dng;

/// File extensions (lower case) taken for camera raw files: DNG and the
/// vendor formats rawler 0.8 decodes.
pub const RAW_EXTENSIONS: &[&str] = &[
    "dng", "3fr", "ari", "arw", "srf", "sr2", "cr2", "cr3", "crw", "dcr", "dcs", "erf", "fff",
    "iiq", "kdc", "mef", "mos", "mrw", "nef", "nrw", "orf", "pef", "qtk", "raf", "rw2", "rwl",
    "srw", "x3f",
];

/// Whether `ext` (lower case, no dot) names a camera raw file.
pub fn is_raw_extension(ext: &str) -> bool {
    RAW_EXTENSIONS.contains(&ext)
}

/// Whether `path`'s name ends in a raw extension (any case).
pub fn has_raw_extension(path: &Path) -> bool {
    is_raw_extension(&super::image_file::extension(path))
}

/// Whether `path` is a raw input: a file with a raw extension, or a folder
/// holding at least one.
pub fn is_raw_input(path: &Path) -> bool {
    if path.is_dir() {
        raw_files_in(path).is_ok_and(|f| !f.is_empty())
    } else {
        has_raw_extension(path)
    }
}

/// The raw files in `dir` (by extension, any case; hidden files skipped),
/// in natural order of their names ([`super::natural_cmp`]): the frames of
/// a burst. Other files in the folder are ignored.
pub fn raw_files_in(dir: &Path) -> Result<Vec<PathBuf>> {
    super::stack_file::files_in_natural_order(dir, has_raw_extension)
}

/// The files of a raw input: the file itself, or a folder's raw files.
pub fn raw_files(path: &Path) -> Result<Vec<PathBuf>> {
    if path.is_dir() {
        let files = raw_files_in(path)?;
        if files.is_empty() {
            return Err(Error::format(
                path,
                format!(
                    "no raw files in the folder (valid: files ending in .{})",
                    RAW_EXTENSIONS.join(", .")
                ),
            ));
        }
        Ok(files)
    } else {
        Ok(vec![path.to_path_buf()])
    }
}

/// How the pixels of a raw file are laid out.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum RawLayout {
    /// A 2x2 Bayer mosaic, as seen from the active area's top-left pixel.
    Bayer(Cfa),
    /// One sample per pixel with no colour filter.
    Monochrome,
    /// A LinearRaw DNG: `samples` values per pixel, already demosaicked.
    LinearRaw {
        /// Samples per pixel.
        samples: usize,
    },
    /// A colour filter array other than 2x2 Bayer (X-Trans, four-colour
    /// CYGM/RGBE): its pattern, row by row.
    OtherMosaic {
        /// The pattern's colours row by row (`R`, `G`, `B`, `C`, `M`, `Y`, `E`).
        pattern: String,
        /// Its size, (rows, cols).
        size: (usize, usize),
    },
}

impl RawLayout {
    /// The CFA of a stack of such frames (`None`: monochrome), or why such
    /// frames make no stack.
    pub fn stack_cfa(&self) -> std::result::Result<Option<Cfa>, String> {
        match self {
            RawLayout::Bayer(cfa) => Ok(Some(*cfa)),
            RawLayout::Monochrome => Ok(None),
            RawLayout::LinearRaw { samples } => Err(format!(
                "a LinearRaw DNG ({samples} samples per pixel): the image is already demosaicked (interpolated across pixels), so its samples are not one capture's charge per pixel; valid: a Bayer mosaic (CFA) raw or a monochrome raw"
            )),
            RawLayout::OtherMosaic { pattern, size } => Err(format!(
                "its colour filter array is {pattern} ({}x{}); valid: a 2x2 Bayer pattern (RGGB, BGGR, GRBG, GBRG) or a monochrome sensor",
                size.0, size.1
            )),
        }
    }
}

impl fmt::Display for RawLayout {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            RawLayout::Bayer(cfa) => write!(f, "Bayer mosaic {cfa}"),
            RawLayout::Monochrome => f.write_str("monochrome"),
            RawLayout::LinearRaw { samples } => {
                write!(f, "LinearRaw, {samples} samples per pixel (not a mosaic)")
            }
            RawLayout::OtherMosaic { pattern, size } => {
                write!(f, "mosaic {pattern} ({}x{})", size.0, size.1)
            }
        }
    }
}

/// Conversion gain and read noise read from a file.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NoiseProfile {
    /// Electrons per DV.
    pub gain_e_per_dv: f64,
    /// Read noise, electrons rms.
    pub read_noise_e: f64,
}

/// What one raw file holds.
#[derive(Debug, Clone, PartialEq)]
pub struct RawFrameInfo {
    /// The file.
    pub path: PathBuf,
    /// The camera's make and model as the file gives them.
    pub camera: String,
    /// The camera's make alone (for a DNG written from the stack).
    pub make: String,
    /// The camera's model alone.
    pub model: String,
    /// The camera's colour (matrices from the file or the decoder's
    /// camera list, the as-shot white balance), where known.
    pub colour: Option<CameraColour>,
    /// The active area (what the stack holds), pixels.
    pub rows: usize,
    /// The active area's width, pixels.
    pub cols: usize,
    /// The active area's offset in the sensor's full image, (row, col).
    pub offset: (usize, usize),
    /// The layout of the pixels.
    pub layout: RawLayout,
    /// The black level, DV, for each position of its repeat pattern
    /// (`black_pattern` rows x cols, relative to the active area).
    pub black_dv: Vec<f64>,
    /// The size of the black level's repeat pattern, (rows, cols).
    pub black_pattern: (usize, usize),
    /// The white level, DV (the smallest over the channels): the code at
    /// which the sensor clips.
    pub white_dv: f64,
    /// Bits per sample as the file declares them.
    pub bits_per_sample: usize,
    /// Whether the samples are integer codes (not floating point).
    pub integer: bool,
    /// The exposure time, seconds, where the metadata gives it.
    pub exposure_s: Option<f64>,
    /// The ISO speed, where the metadata gives it.
    pub iso: Option<u32>,
    /// When the picture was taken, as the metadata writes it.
    pub taken: Option<String>,
    /// Gain and read noise from the file (a DNG's `NoiseProfile`).
    pub noise_profile: Option<NoiseProfile>,
}

impl RawFrameInfo {
    /// The largest black level, DV.
    pub fn black_max_dv(&self) -> f64 {
        self.black_dv.iter().copied().fold(0.0, f64::max)
    }

    /// The usable range above the black level, DV: white less the largest
    /// black.
    pub fn range_dv(&self) -> f64 {
        self.white_dv - self.black_max_dv()
    }

    /// The bits an ADC needs to give the white level (at least 1).
    pub fn adc_bits(&self) -> u32 {
        (u64::BITS - (self.white_dv.max(1.0) as u64).leading_zeros()).max(1)
    }
}

/// Where a raw stack's gain and read noise come from.
#[derive(Debug, Clone, PartialEq)]
pub enum NoiseNumbers {
    /// The first file's DNG `NoiseProfile` tag.
    NoiseProfile,
    /// The user's sidecar (`--meta FILE.json`).
    Sidecar(PathBuf),
    /// Neither: the stack is uncalibrated ([`crate::io::stack_file::LoadedStack::uncalibrated`]).
    Unknown,
}

impl fmt::Display for NoiseNumbers {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            NoiseNumbers::NoiseProfile => f.write_str("the DNG NoiseProfile tag of the first file"),
            NoiseNumbers::Sidecar(p) => write!(f, "{}", p.display()),
            NoiseNumbers::Unknown => f.write_str(
                "not known: the files give none; pass --meta FILE.json with gain_e_per_dv and read_noise_e, or reconstruct --calibrate",
            ),
        }
    }
}

/// What a stack read from raw files was made of
/// ([`crate::io::stack_file::LoadedStack::raw`]).
#[derive(Debug, Clone, PartialEq)]
pub struct RawStackInfo {
    /// Each file, in capture order.
    pub frames: Vec<RawFrameInfo>,
    /// Where the gain and read noise come from.
    pub noise_numbers: NoiseNumbers,
    /// Whether the sidecar's `full_well_e` is the white level at the
    /// sidecar's gain (not a number the user gave): a calibration that
    /// changes the gain must set it again ([`RawStackInfo::full_well_e`]).
    pub full_well_from_white: bool,
}

impl RawStackInfo {
    /// The full well the white level means at conversion gain `gain_e_per_dv`:
    /// `(white - black) x gain` electrons (for a gain found only after
    /// reading, by calibration).
    pub fn full_well_e(&self, gain_e_per_dv: f64) -> f64 {
        self.frames[0].range_dv() * gain_e_per_dv
    }
}

/// Why the files of a raw burst must agree in `what` (the name an
/// [`Error::BurstMismatch`] gives).
pub(crate) fn burst_mismatch_reason(what: &str) -> &'static str {
    match what {
        "exposure time" => {
            "a stack has one capture time tau_s: the estimators and the motion stage weigh every capture as the same exposure, so a bracketed burst (exposures that differ) is not read; give the frames of one exposure time"
        }
        "ISO speed" => "one ISO is one conversion gain and read noise, and a stack has one of each",
        "black level" | "white level" => "a stack has one black offset and one saturation level",
        _ => "a stack is one sensor's frames, pixel for pixel",
    }
}

/// What each raw file of `path` (a file or a folder of them) holds, without
/// decoding the pixels: for `info`, and for inputs that make no stack.
pub fn describe(path: &Path) -> Result<Vec<RawFrameInfo>> {
    let files = raw_files(path)?;
    files.iter().map(|p| describe_file(p)).collect()
}

#[cfg(feature = "raw")]
fn describe_file(path: &Path) -> Result<RawFrameInfo> {
    decode::describe(path)
}

#[cfg(not(feature = "raw"))]
fn describe_file(path: &Path) -> Result<RawFrameInfo> {
    Err(Error::RawFeatureOff {
        path: path.to_path_buf(),
    })
}

/// Reads a raw input (one file, or a folder of a burst's files) as a stack;
/// see [`read_raw_burst`].
pub fn read_raw_stack(
    path: &Path,
    meta: Option<&Path>,
    uncalibrated: bool,
) -> Result<super::stack_file::LoadedStack> {
    read_raw_burst(&raw_files(path)?, meta, uncalibrated)
}

/// Reads raw files of one burst, in the order given, as a destructive stack
/// (see the module's documentation for what comes from where). `meta` is
/// the user's sidecar laid over the files' numbers; with `uncalibrated`
/// a stack whose gain or read noise is unknown is read with placeholders
/// (as [`crate::io::stack_file::read_stack_uncalibrated`] reads one).
///
/// Errors: [`Error::RawFeatureOff`] in a build without the `raw` feature;
/// [`Error::BurstMismatch`] for files that differ in size, layout, black or
/// white level, exposure time, ISO or camera; [`Error::Format`] for a file
/// the decoder cannot read, one file alone, or frames that make no stack
/// ([`RawLayout::stack_cfa`]); [`Error::Uncalibrated`] for unknown gain or
/// read noise without `uncalibrated`.
pub fn read_raw_burst(
    files: &[PathBuf],
    meta: Option<&Path>,
    uncalibrated: bool,
) -> Result<super::stack_file::LoadedStack> {
    let Some(first) = files.first() else {
        return Err(Error::param(
            "raw files",
            "none given (valid: one or more raw files of one burst)".to_string(),
        ));
    };
    read_burst_impl(first, files, meta, uncalibrated)
}

#[cfg(feature = "raw")]
fn read_burst_impl(
    _first: &Path,
    files: &[PathBuf],
    meta: Option<&Path>,
    uncalibrated: bool,
) -> Result<super::stack_file::LoadedStack> {
    decode::read_burst(files, meta, uncalibrated)
}

#[cfg(not(feature = "raw"))]
fn read_burst_impl(
    first: &Path,
    _files: &[PathBuf],
    _meta: Option<&Path>,
    _uncalibrated: bool,
) -> Result<super::stack_file::LoadedStack> {
    Err(Error::RawFeatureOff {
        path: first.to_path_buf(),
    })
}

/// The XYZ (D65) to linear sRGB matrix of IEC 61966-2-1, row major.
const XYZ_TO_LINEAR_SRGB: [f64; 9] = [
    3.240_454_2,
    -1.537_138_5,
    -0.498_531_4,
    -0.969_266_0,
    1.876_010_8,
    0.041_556_0,
    0.055_643_4,
    -0.204_025_9,
    1.057_225_2,
];

/// The EXIF `LightSource` code of CIE D65 (a DNG's `CalibrationIlluminant`).
pub const ILLUMINANT_D65: u16 = 21;

/// A camera's colour as a DNG states it: how its RGB relates to CIE XYZ,
/// and its response to a neutral surface in the scene's light.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraColour {
    /// XYZ to camera RGB matrices (3x3, row major), each with the EXIF
    /// `LightSource` code of the illuminant it was measured under (21 D65,
    /// 17 standard light A): a DNG's `ColorMatrix1`/`2` and
    /// `CalibrationIlluminant1`/`2`. At least one.
    pub matrices: Vec<(u16, [f64; 9])>,
    /// The camera's R, G, B for a neutral (gray) surface in the scene's
    /// light, relative to G (a DNG's `AsShotNeutral`): a raw editor's white
    /// balance divides by it.
    pub as_shot_neutral: [f64; 3],
}

impl CameraColour {
    /// A camera whose RGB is linear sRGB (D65 white) with channel `c`
    /// scaled by `response[c]`: a simulated sensor's scene (linear sRGB)
    /// seen through per-channel quantum efficiencies. A neutral surface
    /// reads `response` (relative to G).
    pub fn linear_srgb(response: [f64; 3]) -> Self {
        let g = if response[1] > 0.0 { response[1] } else { 1.0 };
        let r = response.map(|v| v / g);
        let mut m = XYZ_TO_LINEAR_SRGB;
        for (row, chunk) in m.chunks_mut(3).enumerate() {
            chunk.iter_mut().for_each(|v| *v *= r[row]);
        }
        CameraColour {
            matrices: vec![(ILLUMINANT_D65, m)],
            as_shot_neutral: r,
        }
    }
}

/// Whether this build writes DNG ([`write_linear_dng`]): with the `raw`
/// cargo feature.
pub const WRITES_DNG: bool = cfg!(feature = "raw");

/// What a linear DNG says besides its pixels ([`write_linear_dng`]).
#[derive(Debug, Clone, Default)]
pub struct DngMetadata {
    /// The camera's make (`Make`); empty: `multicapture`.
    pub make: String,
    /// The camera's model (`Model`, and with the make `UniqueCameraModel`).
    pub model: String,
    /// The exposure the values stand for, seconds (EXIF `ExposureTime`).
    pub exposure_s: Option<f64>,
    /// The ISO speed (EXIF `ISOSpeedRatings`).
    pub iso: Option<u32>,
    /// The camera's colour: required for a 3-channel image, ignored for one
    /// channel.
    pub colour: Option<CameraColour>,
    /// A line saying what the image is (`ImageDescription`; the writer
    /// adds what the codes mean, `value = (code - BLACK) x STEP`).
    pub description: String,
}

/// How a linear DNG's 16-bit codes map to the image's values:
/// `value = (code - black_code) * value_per_code`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DngCodes {
    /// The image's units (DV) per code: the quantization step.
    pub value_per_code: f64,
    /// The code of 0 (the DNG's `BlackLevel`, every channel).
    pub black_code: u16,
    /// The DNG's `WhiteLevel` (65535, every channel).
    pub white_code: u16,
}

impl DngCodes {
    /// The codes for values from `lo` to `hi` (any finite numbers): 0 and
    /// `hi` land inside the 16-bit range with one code to spare below the
    /// white level, negative values (noise about a dark level) keep their
    /// sign above the black level, and the step is as small as that allows:
    /// `(max(hi, 0) - min(lo, 0)) / 65533` (the black level is rounded up to
    /// a whole code, which may take one more).
    pub fn for_range(lo: f64, hi: f64) -> Self {
        let lo = lo.min(0.0);
        let hi = hi.max(0.0);
        let span = if hi > lo { hi - lo } else { 1.0 };
        let value_per_code = span / 65533.0;
        DngCodes {
            value_per_code,
            black_code: (-lo / value_per_code).ceil().min(65534.0) as u16,
            white_code: u16::MAX,
        }
    }

    /// The code of `value`: `round(black + value / step)`, within 0..=white;
    /// the white level for a value that is not finite (no estimate: a pixel
    /// saturated from its first capture reads as a clipped pixel does).
    pub fn code(&self, value: f32) -> u16 {
        if !value.is_finite() {
            return self.white_code;
        }
        let c = f64::from(self.black_code) + f64::from(value) / self.value_per_code;
        c.round().clamp(0.0, f64::from(self.white_code)) as u16
    }

    /// The value of `code`.
    pub fn value(&self, code: u16) -> f64 {
        (f64::from(code) - f64::from(self.black_code)) * self.value_per_code
    }
}

/// Writes a linear image `(rows, cols, channels)` (1 channel: monochrome,
/// 3: camera RGB) as a linear DNG (`PhotometricInterpretation` LinearRaw,
/// 16-bit unsigned, uncompressed, in a SubIFD, with an sRGB thumbnail in
/// IFD 0) that raw editors open: the values quantized by
/// [`DngCodes::for_range`] of the image's finite values (returned: the
/// codes' meaning; values that are not finite, pixels with no estimate, at
/// the white level, as clipped pixels are), black and white level tags, for RGB the camera's colour
/// matrices and as-shot neutral; atomic ([`crate::io::atomic`]).
///
/// Errors: [`Error::DngFeatureOff`] in a build without the `raw` feature;
/// [`Error::Format`] for an image of another channel count, an empty one,
/// one larger than a DNG's 32-bit offsets hold, or RGB without
/// [`DngMetadata::colour`].
pub fn write_linear_dng(
    path: &Path,
    image: ArrayView3<f32>,
    meta: &DngMetadata,
) -> Result<DngCodes> {
    let (rows, cols, ch) = image.dim();
    if rows == 0 || cols == 0 || !(ch == 1 || ch == 3) {
        return Err(Error::format(
            path,
            format!(
                "a DNG of an image of shape ({rows}, {cols}, {ch}); valid: (rows, cols, 1) or (rows, cols, 3), not empty"
            ),
        ));
    }
    if (rows * cols * ch * 2) as u64 + (1 << 20) > u64::from(u32::MAX) {
        return Err(Error::format(
            path,
            format!(
                "{rows}x{cols}x{ch} 16-bit samples do not fit a DNG's 32-bit offsets (4 GiB); valid: a smaller image, or write .exr"
            ),
        ));
    }
    if ch == 3 && meta.colour.as_ref().is_none_or(|c| c.matrices.is_empty()) {
        return Err(Error::format(
            path,
            "an RGB DNG needs the camera's colour matrix (DngMetadata::colour)",
        ));
    }
    write_dng_impl(path, image, meta)
}

#[cfg(feature = "raw")]
fn write_dng_impl(path: &Path, image: ArrayView3<f32>, meta: &DngMetadata) -> Result<DngCodes> {
    dng::write(path, image, meta)
}

#[cfg(not(feature = "raw"))]
fn write_dng_impl(path: &Path, _image: ArrayView3<f32>, _meta: &DngMetadata) -> Result<DngCodes> {
    Err(Error::DngFeatureOff {
        path: path.to_path_buf(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn raw_extensions_and_folders() {
        assert!(is_raw_extension("dng") && is_raw_extension("kdc"));
        assert!(!is_raw_extension("tif") && !is_raw_extension("npy"));
        let dir = tempfile::tempdir().unwrap();
        assert!(!is_raw_input(dir.path()));
        for name in ["f10.DNG", "f2.dng", ".hidden.dng", "notes.txt", "f1.png"] {
            std::fs::write(dir.path().join(name), b"x").unwrap();
        }
        assert!(is_raw_input(dir.path()));
        let names: Vec<String> = raw_files_in(dir.path())
            .unwrap()
            .iter()
            .map(|p| p.file_name().unwrap().to_string_lossy().into_owned())
            .collect();
        assert_eq!(names, ["f2.dng", "f10.DNG"]);
        assert!(is_raw_input(&dir.path().join("x.KDC")));
    }

    #[test]
    fn layouts_that_make_no_stack_say_why() {
        assert_eq!(RawLayout::Bayer(Cfa::Grbg).stack_cfa(), Ok(Some(Cfa::Grbg)));
        assert_eq!(RawLayout::Monochrome.stack_cfa(), Ok(None));
        let e = RawLayout::LinearRaw { samples: 3 }.stack_cfa().unwrap_err();
        assert!(e.contains("demosaicked") && e.contains("valid:"), "{e}");
        let x = RawLayout::OtherMosaic {
            pattern: "GGRGGB".repeat(6),
            size: (6, 6),
        };
        assert!(x.stack_cfa().unwrap_err().contains("2x2 Bayer"));
    }

    #[test]
    fn dng_codes_keep_the_sign_and_the_range() {
        let c = DngCodes::for_range(-50.0, 6553.4);
        assert_eq!(c.white_code, 65535);
        assert!((c.value_per_code - 6603.4 / 65533.0).abs() < 1e-12);
        assert_eq!(c.black_code, (50.0 / c.value_per_code).ceil() as u16);
        for v in [-50.0f32, -0.3, 0.0, 1.0, 3000.25, 6553.4] {
            let back = c.value(c.code(v));
            assert!(
                (back - f64::from(v)).abs() <= 0.5 * c.value_per_code + 1e-9,
                "{v} -> {back}"
            );
        }
        assert!(c.code(6553.4) < c.white_code, "one code below white");
        assert_eq!(c.code(0.0), c.black_code);
        assert_eq!(c.code(f32::NAN), c.white_code, "no estimate: clipped");
        // all positive: black 0, the whole range for the values
        let p = DngCodes::for_range(10.0, 100.0);
        assert_eq!((p.black_code, p.code(0.0)), (0, 0));
        assert_eq!(p.code(100.0), 65533);
        // a constant zero image still has a step
        assert!(DngCodes::for_range(0.0, 0.0).value_per_code > 0.0);
    }

    #[test]
    fn linear_srgb_maps_the_d65_white_to_the_channel_response() {
        let c = CameraColour::linear_srgb([0.2, 0.25, 0.175]);
        let (illuminant, m) = c.matrices[0];
        assert_eq!(illuminant, ILLUMINANT_D65);
        let white = [0.950_47, 1.0, 1.088_83];
        for (row, want) in c.as_shot_neutral.iter().enumerate() {
            let got: f64 = (0..3).map(|k| m[3 * row + k] * white[k]).sum();
            assert!((got - want).abs() < 1e-3, "row {row}: {got} vs {want}");
        }
        assert_eq!(c.as_shot_neutral, [0.8, 1.0, 0.7]);
    }

    #[test]
    fn dng_input_checks_come_before_the_feature() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("o.dng");
        let two = ndarray::Array3::<f32>::zeros((2, 2, 2));
        let e = write_linear_dng(&p, two.view(), &DngMetadata::default()).unwrap_err();
        assert!(e.to_string().contains("valid: (rows, cols, 1)"), "{e}");
        let rgb = ndarray::Array3::<f32>::zeros((2, 2, 3));
        let e = write_linear_dng(&p, rgb.view(), &DngMetadata::default()).unwrap_err();
        assert!(e.to_string().contains("colour matrix"), "{e}");
        assert!(!p.exists());
    }

    #[cfg(not(feature = "raw"))]
    #[test]
    fn without_the_feature_a_dng_output_says_how_to_rebuild() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("o.dng");
        let gray = ndarray::Array3::<f32>::zeros((2, 2, 1));
        let e = write_linear_dng(&p, gray.view(), &DngMetadata::default()).unwrap_err();
        assert!(matches!(e, Error::DngFeatureOff { .. }), "{e}");
        assert!(e.to_string().contains("--features raw"), "{e}");
        assert!(!p.exists());
    }

    #[cfg(not(feature = "raw"))]
    #[test]
    fn without_the_feature_a_raw_file_says_how_to_rebuild() {
        let e = read_raw_stack(Path::new("burst/f1.dng"), None, false).unwrap_err();
        assert!(matches!(e, Error::RawFeatureOff { .. }), "{e}");
        assert!(e.to_string().contains("--features raw"), "{e}");
    }
}
