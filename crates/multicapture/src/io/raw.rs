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
//! Not stacks: one file alone (one capture; a stack needs at least two),
//! a LinearRaw DNG (already demosaicked: three samples per pixel, not a
//! mosaic), and mosaics other than 2x2 Bayer (X-Trans, four-colour). Each
//! is described ([`describe`]) and refused as a stack with an error that
//! says why.

use std::fmt;
use std::path::{Path, PathBuf};

use crate::colour::Cfa;
use crate::error::{Error, Result};

#[cfg(feature = "raw")]
mod decode;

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

    #[cfg(not(feature = "raw"))]
    #[test]
    fn without_the_feature_a_raw_file_says_how_to_rebuild() {
        let e = read_raw_stack(Path::new("burst/f1.dng"), None, false).unwrap_err();
        assert!(matches!(e, Error::RawFeatureOff { .. }), "{e}");
        assert!(e.to_string().contains("--features raw"), "{e}");
    }
}
