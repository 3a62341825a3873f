//! Capture stacks on disk: `NAME.npy` plus the sidecar `NAME.json`
//! (DESIGN.md section 2 "the on-disk interchange format"; the paper's `Q`
//! array of section II.1 and appendix `createChargeDistribution`).
//!
//! # Format
//!
//! - `NAME.npy`: shape `(N+1, rows, cols)`, axis order (capture, row, col):
//!   the reset read, then the N reads. The format's dtypes are float32 (what
//!   [`write_stack`] writes) and uint16 (raw ADC codes); float64 and uint8 are
//!   also read. All are converted to f32.
//! - `NAME.json`: the [`StackMeta`] serialized with serde (pretty printed):
//!   `format` = `"multicapture-stack"`, `version` = 1, `mode`
//!   (`"nondestructive"` | `"destructive"`), `units` (`"dv"` | `"electrons"`),
//!   `tau_s`, `read_noise_e`, `gain_e_per_dv`, `adc_bits` (null when not
//!   digitized), `full_well_e` (null = no clipping), `cds_applied`, and the
//!   optional fields documented on [`StackMeta`].
//! - A simulated stack's sidecar adds `truth`: `image` (the file name,
//!   relative to the sidecar, of `NAME.truth.npy`, f32 `(rows, cols)` in scene
//!   levels), `electrons_per_level_per_capture` and `motion`. A dense motion
//!   truth (`{"kind": "field", "file": ...}`) names `NAME.motion.npy`, f32
//!   `(N, rows, cols, 2)`.
//! - A stack with fixed-pattern maps ([`crate::pixel_maps`]) has
//!   `pixel_maps` in its sidecar: `response` names `NAME.prnu.npy` and
//!   `dark_offset_e` names `NAME.dsnu.npy`, f32 `(rows, cols)` each.
//!
//! Other sources, each with an explicit sidecar (`--meta FILE.json`):
//! a multi-page TIFF (one page per frame, 8/16-bit unsigned or float pages,
//! all the same size) and a folder of single-frame PNG/TIFF files, taken in
//! natural order of their names (`frame2` before `frame10`, see
//! [`super::natural_cmp`]); other files in the folder (e.g. the sidecar) are
//! ignored.

use std::path::{Path, PathBuf};

use ndarray::{Array2, Array3, Array4, ArrayView2, Axis, Ix2, Ix4};
use rayon::prelude::*;

use super::atomic::{StagedFile, stage};
use super::image_file::{
    extension, map_npy, npy_shape, png_dimensions, read_npy_checked, read_npy_f32_dim, read_png,
    read_tiff_pages, read_tiff_stack, tiff_decoder,
};
use super::mapped::MappedF32;
use crate::error::{Error, Result};
use crate::pixel_maps::PixelMaps;
use crate::stack::{
    CaptureStack, FORMAT_NAME, FORMAT_VERSION, MotionTruth, PixelMapFiles, StackMeta, ValueCheck,
    unflatten,
};

/// A stack read from disk, with the simulator's ground truth when present.
#[derive(Debug, Clone)]
pub struct LoadedStack {
    /// The validated stack.
    pub stack: CaptureStack<'static>,
    /// The truth image (scene levels, `(rows, cols)`), when the sidecar names one.
    pub truth: Option<Array2<f32>>,
    /// The dense motion truth `(N, rows, cols, 2)`, when the sidecar's
    /// `truth.motion` is a field.
    pub motion_field: Option<Array4<f32>>,
    /// The sidecar that was read.
    pub sidecar_path: Option<PathBuf>,
    /// The truth image the sidecar names, where that file does not exist.
    /// Only commands that use the truth fail on it ([`LoadedStack::truth_image`]);
    /// the others read the stack as it is ([`LoadedStack::warnings`]).
    pub missing_truth_image: Option<PathBuf>,
    /// The dense motion truth the sidecar names, where that file does not
    /// exist (see [`LoadedStack::missing_truth_image`]).
    pub missing_motion_field: Option<PathBuf>,
    /// The sidecar fields ([`CALIBRATED_FIELDS`]) that the sidecar leaves
    /// null: only [`read_stack_uncalibrated`] reads such a stack, and the
    /// stack then holds placeholders for them (gain 1, read noise 0) until a
    /// calibration fills them in ([`crate::calibrate`]).
    pub uncalibrated: Vec<&'static str>,
    /// An up-the-ramp FITS file's integrations after the first (which is
    /// [`LoadedStack::stack`]), each a stack with the same sidecar.
    pub other_integrations: Vec<CaptureStack<'static>>,
    /// For a stack read from camera raw files ([`super::raw`]): what each
    /// file held and where the gain and read noise come from.
    pub raw: Option<super::raw::RawStackInfo>,
}

impl LoadedStack {
    /// The truth image, or an error that says why there is none: the
    /// sidecar names a file that does not exist, or the stack has no truth
    /// (only simulated stacks do).
    pub fn truth_image(&self) -> Result<&Array2<f32>> {
        if let Some(t) = &self.truth {
            return Ok(t);
        }
        let sidecar = self.sidecar_path.clone().unwrap_or_default();
        Err(match &self.missing_truth_image {
            Some(p) => Error::format(
                &sidecar,
                format!("truth.image names {}, which does not exist", p.display()),
            ),
            None => Error::format(
                &sidecar,
                "the stack has no truth (only simulated stacks do)",
            ),
        })
    }

    /// Why [`LoadedStack::missing_truth_image`] and
    /// [`LoadedStack::missing_motion_field`] are set, one line each, for a
    /// command that reads the stack without its truth to show as warnings.
    pub fn warnings(&self) -> Vec<String> {
        let sidecar = self.sidecar_path.clone().unwrap_or_default();
        let mut out = Vec::new();
        for (field, p) in [
            ("truth.image", &self.missing_truth_image),
            ("truth.motion.file", &self.missing_motion_field),
        ] {
            if let Some(p) = p {
                out.push(format!(
                    "{}: {field} names {}, which does not exist; the stack is read without it (evaluate and --motion oracle need it)",
                    sidecar.display(),
                    p.display()
                ));
            }
        }
        out
    }
}

/// The sidecar beside a stack's data: `NAME.npy` -> `NAME.json`.
pub fn sidecar_path(npy_path: &Path) -> PathBuf {
    npy_path.with_extension("json")
}

/// `NAME.npy` -> `NAME.<suffix>.npy`.
fn companion_path(npy_path: &Path, suffix: &str) -> PathBuf {
    let stem = npy_path
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    npy_path.with_file_name(format!("{stem}.{suffix}.npy"))
}

/// Where a stack's frames come from.
enum Source {
    Npy(PathBuf),
    Tiff(PathBuf),
    Folder(PathBuf),
    /// An up-the-ramp FITS file ([`super::ramp_fits`]).
    Fits(PathBuf),
}

/// Whether `ext` names a FITS file.
pub fn is_fits_extension(ext: &str) -> bool {
    matches!(ext, "fits" | "fit" | "fts")
}

const STACK_INPUTS: &str = "NAME.npy, NAME.json, an up-the-ramp NAME.fits, a multi-page .tif/.tiff, a folder of .png/.tif/.tiff frames, or camera raw files (.dng, ...; a folder of a burst)";

/// Reads a stack.
///
/// `path` is `NAME.npy` (sidecar `NAME.json` beside it), `NAME.json` (data
/// `NAME.npy` beside it), a multi-page `.tif`/`.tiff`, or a folder of frames.
/// `meta` is an explicit sidecar: required for TIFF and folders, and it
/// overrides the beside-file for `.npy`/`.json`. Relative file names in the
/// sidecar (`truth.image`, `truth.motion.file`) are resolved against the
/// sidecar's folder.
///
/// Every problem is a typed error naming the file: missing or unreadable
/// files ([`Error::Io`], or [`Error::Format`] for a missing sidecar, saying
/// where it was looked for), a sidecar that is not JSON, lacks a field or has
/// a wrong type or value, data of the wrong dtype or number of dimensions,
/// non-finite values or too few captures ([`Error::InvalidStack`]), a truth
/// image or motion field of the wrong shape, TIFF pages or folder frames of
/// different sizes, and an empty folder.
///
/// A `.npy` of f32 in the machine's byte order is memory-mapped, not read
/// ([`ReadOptions::map`]); [`read_stack_with`] reads without the dense
/// motion truth, or into memory.
pub fn read_stack(path: &Path, meta: Option<&Path>) -> Result<LoadedStack> {
    read_stack_with(path, meta, ReadOptions::default())
}

/// [`read_stack`] that also reads a stack whose sidecar leaves its gain or
/// read noise null ([`LoadedStack::uncalibrated`] lists them; the stack
/// holds placeholders for them), for [`crate::calibrate`] to measure.
pub fn read_stack_uncalibrated(path: &Path, meta: Option<&Path>) -> Result<LoadedStack> {
    let opts = ReadOptions {
        uncalibrated: true,
        ..ReadOptions::default()
    };
    read_stack_with(path, meta, opts)
}

/// How [`read_stack_with`] reads a stack.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ReadOptions {
    /// Also read a stack whose sidecar leaves its gain or read noise null
    /// (see [`read_stack_uncalibrated`]); default false.
    pub uncalibrated: bool,
    /// Read the dense motion truth the sidecar names into
    /// [`LoadedStack::motion_field`] (default true). It is 2 f32 per pixel
    /// and capture, twice the stack (1.5 GB at 12 MP x 16), and only the
    /// oracle motion and motion metrics use it; when false the field is
    /// `None` ([`LoadedStack::missing_motion_field`] still says whether the
    /// file exists).
    pub motion_field: bool,
    /// Read the truth image the sidecar names into [`LoadedStack::truth`]
    /// (default true). When false, `truth` is `None` and only the image's
    /// header is read (its shape is still checked against the frames; a
    /// missing file is still [`LoadedStack::missing_truth_image`]).
    pub truth_image: bool,
    /// Memory-map a `.npy` stack of f32 in the machine's byte order (C
    /// order) instead of reading it into memory of its own (default true):
    /// the frames are then the file's pages in the page cache, with no
    /// copy ([`CaptureStack::is_mapped`]). The file must not change while
    /// the stack is in use. Other files are read as with false.
    pub map: bool,
}

impl Default for ReadOptions {
    fn default() -> Self {
        ReadOptions {
            uncalibrated: false,
            motion_field: true,
            truth_image: true,
            map: true,
        }
    }
}

/// [`read_stack`] with [`ReadOptions`].
pub fn read_stack_with(path: &Path, meta: Option<&Path>, opts: ReadOptions) -> Result<LoadedStack> {
    Ok(read_stack_stats(path, meta, opts, false)?.0)
}

/// [`read_stack_with`] and the statistics of each frame of the stack
/// ([`frame_stats`]). A mapped stack's are computed in the pass that checks
/// its values (each row visited once), others' after reading.
pub fn read_stack_with_stats(
    path: &Path,
    meta: Option<&Path>,
    opts: ReadOptions,
) -> Result<(LoadedStack, Vec<FrameStats>)> {
    let (loaded, stats) = read_stack_stats(path, meta, opts, true)?;
    let stats = match stats {
        Some(s) => s,
        None => {
            let data = loaded.stack.data();
            (0..data.dim().0)
                .map(|k| frame_stats(data.index_axis(Axis(0), k)))
                .collect()
        }
    };
    Ok((loaded, stats))
}

/// [`read_stack_with`], and with `stats` the frames' statistics where the
/// reader computed them as it checked the values (a mapped stack).
fn read_stack_stats(
    path: &Path,
    meta: Option<&Path>,
    opts: ReadOptions,
    stats: bool,
) -> Result<(LoadedStack, Option<Vec<FrameStats>>)> {
    let uncalibrated = opts.uncalibrated;
    if super::raw::is_raw_input(path) {
        return Ok((super::raw::read_raw_stack(path, meta, uncalibrated)?, None));
    }
    // A missing data file is reported as such, not as a missing sidecar beside it.
    if matches!(
        extension(path).as_str(),
        "npy" | "tif" | "tiff" | "fits" | "fit" | "fts"
    ) {
        std::fs::metadata(path).map_err(|e| Error::io(path, e))?;
    }
    let (source, sidecar) = if path.is_dir() {
        let sidecar = meta.ok_or_else(|| {
            Error::param(
                "meta",
                format!(
                    "the frame folder {} needs a sidecar: pass --meta FILE.json",
                    path.display()
                ),
            )
        })?;
        (Source::Folder(path.to_path_buf()), sidecar.to_path_buf())
    } else {
        match extension(path).as_str() {
            "npy" => (
                Source::Npy(path.to_path_buf()),
                meta.map_or_else(|| sidecar_path(path), Path::to_path_buf),
            ),
            "json" => (
                Source::Npy(path.with_extension("npy")),
                meta.unwrap_or(path).to_path_buf(),
            ),
            ext if is_fits_extension(ext) => (
                Source::Fits(path.to_path_buf()),
                meta.map_or_else(|| sidecar_path(path), Path::to_path_buf),
            ),
            "tif" | "tiff" => {
                let sidecar = meta.ok_or_else(|| {
                    Error::param(
                        "meta",
                        format!(
                            "the TIFF stack {} needs a sidecar: pass --meta FILE.json",
                            path.display()
                        ),
                    )
                })?;
                (Source::Tiff(path.to_path_buf()), sidecar.to_path_buf())
            }
            other => {
                return Err(Error::Unknown {
                    what: "stack input",
                    name: if other.is_empty() {
                        path.display().to_string()
                    } else {
                        format!(".{other}")
                    },
                    valid: STACK_INPUTS.to_string(),
                });
            }
        }
    };
    let data_path = match &source {
        Source::Npy(p) | Source::Tiff(p) | Source::Folder(p) | Source::Fits(p) => p.clone(),
    };
    if let Some(m) = meta
        && !m.exists()
    {
        return Err(Error::format(
            m,
            "sidecar not found (no such file; it was given as the stack's sidecar)",
        ));
    }
    // a ramp file's keywords stand in for a sidecar it does not have
    let mut ramp = match &source {
        Source::Fits(p) => Some(super::ramp_fits::read_ramp(p)?),
        _ => None,
    };
    let (meta, missing) = match &ramp {
        Some(r) if meta.is_none() && !sidecar.exists() => {
            let text = super::ramp_fits::sidecar_from_keywords(&r.header, &data_path)?;
            parse_sidecar_partial(&data_path, &text)?
        }
        _ => read_sidecar_partial(&sidecar, &data_path)?,
    };
    if !missing.is_empty() && !uncalibrated {
        return Err(Error::Uncalibrated {
            path: sidecar,
            fields: missing,
        });
    }
    let mut other_integrations = Vec::new();
    let frames = match &source {
        Source::Npy(p) => read_npy_frames(p, &meta, opts.map, stats)?,
        Source::Tiff(p) => Frames::Unchecked(read_tiff_stack(p)?),
        Source::Folder(p) => Frames::Unchecked(read_folder_frames(p)?),
        Source::Fits(_) => {
            let r = ramp.as_mut().map(|r| std::mem::take(&mut r.integrations));
            let mut ints = r.unwrap_or_default().into_iter();
            let first = ints
                .next()
                .ok_or_else(|| Error::format(&data_path, "no integration"))?;
            other_integrations = ints.collect();
            Frames::Unchecked(first)
        }
    };
    let truth_section = meta.truth.clone();
    let map_files = meta.pixel_maps.clone();
    let meta_for_others = meta.clone();
    let bad_value = |s: CaptureStack<'static>, bad: Option<[usize; 3]>| match bad {
        Some(idx) => {
            let check = ValueCheck::new(s.meta());
            Err(check.error(s.meta(), idx.into(), s.data()[idx]))
        }
        None => Ok(s),
    };
    let mut frame_stats = None;
    let stack = match frames {
        Frames::Read(data, bad) => {
            CaptureStack::values_prechecked(data.into(), meta).and_then(|s| bad_value(s, bad))
        }
        Frames::Mapped(map, dim, bad, stats) => {
            frame_stats = stats;
            CaptureStack::mapped_prechecked(map, dim, meta).and_then(|s| bad_value(s, bad))
        }
        Frames::Unchecked(data) => CaptureStack::new(data, meta),
    }
    .map_err(|e| match e {
        Error::InvalidStack(msg) => Error::InvalidStack(format!("{}: {msg}", data_path.display())),
        other => other,
    })?;
    let (n, rows, cols) = (stack.captures(), stack.rows(), stack.cols());
    let base = sidecar.parent().unwrap_or_else(|| Path::new(""));
    let maps = match map_files {
        Some(files) => read_pixel_maps(base, &files, (rows, cols))?,
        None => crate::pixel_maps::PixelMaps::none(),
    };
    let stack = stack.with_maps(maps.clone())?;
    let other_integrations = other_integrations
        .into_iter()
        .enumerate()
        .map(|(i, d)| {
            CaptureStack::new(d, meta_for_others.clone())
                .map_err(|e| match e {
                    Error::InvalidStack(msg) => Error::InvalidStack(format!(
                        "{} integration {}: {msg}",
                        data_path.display(),
                        i + 2
                    )),
                    other => other,
                })?
                .with_maps(maps.clone())
        })
        .collect::<Result<Vec<_>>>()?;
    let mut loaded = LoadedStack {
        stack,
        truth: None,
        motion_field: None,
        sidecar_path: Some(sidecar.clone()),
        missing_truth_image: None,
        missing_motion_field: None,
        uncalibrated: missing,
        other_integrations,
        raw: None,
    };
    let Some(t) = truth_section else {
        return Ok((loaded, frame_stats));
    };
    let tp = base.join(&t.image);
    if tp.exists() {
        const SHAPE: &str = "(rows, cols)";
        let (img, dim) = if opts.truth_image {
            let img = read_npy_f32_dim::<Ix2>(&tp, SHAPE)?;
            let dim = img.dim();
            (Some(img), dim)
        } else {
            let shape = npy_shape::<Ix2>(&tp, SHAPE)?;
            (None, (shape[0], shape[1]))
        };
        if dim != (rows, cols) {
            return Err(Error::format(
                &tp,
                format!(
                    "truth image is {}x{} but the frames are {rows}x{cols}; they must be the same size",
                    dim.0, dim.1
                ),
            ));
        }
        loaded.truth = img;
    } else {
        loaded.missing_truth_image = Some(tp);
    }
    if let MotionTruth::Field { file } = &t.motion {
        let mp = base.join(file);
        if !mp.exists() {
            loaded.missing_motion_field = Some(mp);
            return Ok((loaded, frame_stats));
        }
        if !opts.motion_field {
            return Ok((loaded, frame_stats));
        }
        let field = read_npy_f32_dim::<Ix4>(&mp, "(N, rows, cols, 2)")?;
        if field.dim() != (n, rows, cols, 2) {
            return Err(Error::format(
                &mp,
                format!(
                    "motion field has shape {:?}; valid: (N, rows, cols, 2) = ({n}, {rows}, {cols}, 2)",
                    field.shape()
                ),
            ));
        }
        loaded.motion_field = Some(field);
    }
    Ok((loaded, frame_stats))
}

/// The maps a sidecar's `pixel_maps` names (relative to `base`), each f32
/// `(rows, cols)` of the frames' size. A named file that does not exist is
/// an error: the estimators would give other numbers without it.
fn read_pixel_maps(
    base: &Path,
    files: &PixelMapFiles,
    (rows, cols): (usize, usize),
) -> Result<PixelMaps> {
    let read = |name: &Option<String>, field: &str| -> Result<Option<Array2<f32>>> {
        let Some(name) = name else {
            return Ok(None);
        };
        let p = base.join(name);
        if !p.exists() {
            return Err(Error::format(
                &p,
                format!(
                    "the sidecar's pixel_maps.{field} names this file, which does not exist (remove the field to read the stack without the map)"
                ),
            ));
        }
        let map = read_npy_f32_dim::<Ix2>(&p, "(rows, cols)")?;
        if map.dim() != (rows, cols) {
            return Err(Error::format(
                &p,
                format!(
                    "pixel map is {}x{} but the frames are {rows}x{cols}; they must be the same size",
                    map.nrows(),
                    map.ncols()
                ),
            ));
        }
        Ok(Some(map))
    };
    let response = read(&files.response, "response")?;
    let offset = read(&files.dark_offset_e, "dark_offset_e")?;
    PixelMaps::new(response, offset).map_err(|e| {
        Error::format(
            base.join(
                files
                    .response
                    .as_deref()
                    .or(files.dark_offset_e.as_deref())
                    .unwrap_or_default(),
            ),
            e.to_string(),
        )
    })
}

/// The longest sidecar we read, bytes: a sidecar with a truth path of one
/// position per capture for [`crate::stack::MAX_CAPTURES`] captures is
/// under 4 MB.
const MAX_SIDECAR_BYTES: u64 = 16 << 20;

/// Reads and checks a sidecar; `data_path` is only for the message when the
/// sidecar is missing.
pub fn read_sidecar(sidecar: &Path, data_path: &Path) -> Result<StackMeta> {
    let (meta, missing) = read_sidecar_partial(sidecar, data_path)?;
    if !missing.is_empty() {
        return Err(Error::Uncalibrated {
            path: sidecar.to_path_buf(),
            fields: missing,
        });
    }
    Ok(meta)
}

/// The sidecar fields that may be null until a calibration fills them, and
/// the placeholder a stack read by [`read_stack_uncalibrated`] holds.
pub const CALIBRATED_FIELDS: [(&str, f64); 2] = [("gain_e_per_dv", 1.0), ("read_noise_e", 0.0)];

/// [`read_sidecar`] that accepts null [`CALIBRATED_FIELDS`]: the sidecar
/// with placeholders for them, and their names.
pub fn read_sidecar_partial(
    sidecar: &Path,
    data_path: &Path,
) -> Result<(StackMeta, Vec<&'static str>)> {
    if !sidecar.exists() {
        return Err(Error::MissingSidecar {
            path: sidecar.to_path_buf(),
            data: data_path.to_path_buf(),
        });
    }
    let text = super::read_capped_text(
        sidecar,
        MAX_SIDECAR_BYTES,
        "a sidecar (a short JSON object)",
    )?;
    parse_sidecar_partial(sidecar, &text)
}

/// Parses and checks sidecar JSON text; `path` names it in errors. A null
/// gain or read noise is an [`Error::Uncalibrated`].
pub fn parse_sidecar(path: &Path, text: &str) -> Result<StackMeta> {
    let (meta, missing) = parse_sidecar_partial(path, text)?;
    if !missing.is_empty() {
        return Err(Error::Uncalibrated {
            path: path.to_path_buf(),
            fields: missing,
        });
    }
    Ok(meta)
}

/// [`parse_sidecar`] that accepts null [`CALIBRATED_FIELDS`] (see
/// [`read_sidecar_partial`]).
pub fn parse_sidecar_partial(path: &Path, text: &str) -> Result<(StackMeta, Vec<&'static str>)> {
    let mut value: serde_json::Value = serde_json::from_str(text)
        .map_err(|e| Error::format(path, format!("sidecar is not valid JSON: {e}")))?;
    let obj = value.as_object().ok_or_else(|| {
        Error::format(
            path,
            "sidecar must be a JSON object with the stack's fields (format, version, mode, ...)",
        )
    })?;
    // Check format and version first, so a JSON file of some other kind gets
    // a message about that rather than about a missing field.
    match obj.get("format") {
        Some(serde_json::Value::String(s)) if s == FORMAT_NAME => {}
        other => {
            return Err(Error::format(
                path,
                format!(
                    "sidecar field 'format' is {}; valid: \"{FORMAT_NAME}\"",
                    other.map_or("missing".to_string(), |v| v.to_string())
                ),
            ));
        }
    }
    match obj.get("version") {
        Some(v) if v.as_u64() == Some(u64::from(FORMAT_VERSION)) => {}
        other => {
            return Err(Error::format(
                path,
                format!(
                    "sidecar field 'version' is {}; valid: {FORMAT_VERSION}",
                    other.map_or("missing".to_string(), |v| v.to_string())
                ),
            ));
        }
    }
    let mut missing = Vec::new();
    if let Some(obj) = value.as_object_mut() {
        for (field, placeholder) in CALIBRATED_FIELDS {
            if obj.get(field).is_some_and(serde_json::Value::is_null) {
                obj.insert(field.to_string(), serde_json::json!(placeholder));
                missing.push(field);
            }
        }
    }
    let meta: StackMeta = serde_json::from_value(value)
        .map_err(|e| Error::format(path, format!("invalid stack sidecar: {e}")))?;
    meta.validate()
        .map_err(|e| Error::format(path, format!("sidecar: {e}")))?;
    Ok((meta, missing))
}

/// A stack's frames as read. A `.npy` is checked as it is read: the
/// (frame, row, col) of its first bad value, if any, is reported after the
/// sidecar and the shape are checked (as [`CaptureStack::new`] does).
enum Frames {
    /// Read into memory.
    Read(Array3<f32>, Option<[usize; 3]>),
    /// Mapped, C order, of this (frames, rows, cols), with the frames'
    /// statistics where they were asked for.
    Mapped(
        MappedF32,
        (usize, usize, usize),
        Option<[usize; 3]>,
        Option<Vec<FrameStats>>,
    ),
    /// Read, values not checked yet.
    Unchecked(Array3<f32>),
}

/// The frames of a `.npy` stack, mapped where `map` and the file allow it
/// ([`map_npy`]), each value checked for `meta` as it is read
/// ([`ValueCheck`]); a mapped stack's frame statistics with `stats`.
fn read_npy_frames(path: &Path, meta: &StackMeta, map: bool, stats: bool) -> Result<Frames> {
    const SHAPE: &str = "(N+1, rows, cols)";
    let check = ValueCheck::new(meta);
    let first_bad = move |values: &[f32]| check.first_bad(values);
    let mapped = match map {
        true => map_npy::<ndarray::Ix3>(path, SHAPE)?,
        false => None,
    };
    let at = |flat: Option<usize>, dim| flat.map(|f| unflatten(f, dim).into());
    Ok(match mapped {
        Some((map, shape)) => {
            let dim = (shape[0], shape[1], shape[2]);
            let (bad, stats) = check_mapped(map.as_slice(), dim, &check, stats);
            Frames::Mapped(map, dim, at(bad, dim), stats)
        }
        None => {
            let (data, bad) = read_npy_checked::<ndarray::Ix3>(path, SHAPE, Some(&first_bad))?;
            let dim = data.dim();
            Frames::Read(data, at(bad, dim))
        }
    })
}

/// Values per parallel task of [`check_mapped`]'s check.
const CHECK_TASK: usize = 1 << 16;

/// The (C-order, flat) index of the first value of a mapped stack of `dim`
/// that `check` refuses, checked in parallel; with `stats`, each frame's
/// [`FrameStats`] too, computed on each row in the same visit (while it is
/// in cache; the same numbers as [`frame_stats`]).
fn check_mapped(
    values: &[f32],
    dim: (usize, usize, usize),
    check: &ValueCheck,
    stats: bool,
) -> (Option<usize>, Option<Vec<FrameStats>>) {
    let (frames, rows, cols) = dim;
    if !stats {
        let bad = values
            .par_chunks(CHECK_TASK)
            .enumerate()
            .find_map_first(|(t, c)| check.first_bad(c).map(|i| t * CHECK_TASK + i));
        return (bad, None);
    }
    let per_row: Vec<(FrameStats, Option<usize>)> = values
        .par_chunks(cols)
        .with_min_len(16)
        .map(|row| (row_stats(row), check.first_bad(row)))
        .collect();
    let bad = per_row
        .iter()
        .enumerate()
        .find_map(|(r, (_, b))| b.map(|i| r * cols + i));
    let stats = (0..frames)
        .map(|k| FrameStats::fold(per_row[k * rows..(k + 1) * rows].iter().map(|(s, _)| *s)))
        .collect();
    (bad, Some(stats))
}

/// The extremes and sums of a frame's values, in the stored units
/// ([`read_stack_with_stats`]; `multicapture info` prints them).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrameStats {
    /// The smallest value.
    pub min: f64,
    /// The largest value.
    pub max: f64,
    /// The sum of the values.
    pub sum: f64,
    /// The sum of their squares.
    pub sum2: f64,
    /// How many values.
    pub count: usize,
}

impl FrameStats {
    /// The statistics of no value.
    const EMPTY: FrameStats = FrameStats {
        min: f64::INFINITY,
        max: f64::NEG_INFINITY,
        sum: 0.0,
        sum2: 0.0,
        count: 0,
    };

    /// Parts' statistics combined, in their order.
    fn fold(parts: impl Iterator<Item = FrameStats>) -> FrameStats {
        parts.fold(FrameStats::EMPTY, |a, r| FrameStats {
            min: a.min.min(r.min),
            max: a.max.max(r.max),
            sum: a.sum + r.sum,
            sum2: a.sum2 + r.sum2,
            count: a.count + r.count,
        })
    }

    /// The mean.
    pub fn mean(&self) -> f64 {
        self.sum / self.count as f64
    }

    /// The sample standard deviation (0 for one value).
    pub fn std(&self) -> f64 {
        let n = self.count as f64;
        if n > 1.0 {
            let mean = self.mean();
            ((self.sum2 - n * mean * mean) / (n - 1.0)).max(0.0).sqrt()
        } else {
            0.0
        }
    }
}

/// Lanes of [`row_stats`]'s sums (independent accumulators the compiler
/// vectorises).
const LANES: usize = 8;

/// [`FrameStats`] of one row's (finite) values, summed in f64 over
/// [`LANES`] lanes.
fn row_stats(values: &[f32]) -> FrameStats {
    let (mut lo, mut hi) = ([f32::INFINITY; LANES], [f32::NEG_INFINITY; LANES]);
    let (mut s, mut s2) = ([0.0f64; LANES], [0.0f64; LANES]);
    let mut blocks = values.chunks_exact(LANES);
    for block in &mut blocks {
        let b: [f32; LANES] = block.try_into().expect("chunks_exact gives LANES");
        // whole-array updates: the compiler keeps each in vector registers
        // (a loop over the lanes it shuffled, 1.6x slower)
        lo = std::array::from_fn(|l| lo[l].min(b[l]));
        hi = std::array::from_fn(|l| hi[l].max(b[l]));
        let x: [f64; LANES] = std::array::from_fn(|l| f64::from(b[l]));
        s = std::array::from_fn(|l| s[l] + x[l]);
        s2 = std::array::from_fn(|l| s2[l] + x[l] * x[l]);
    }
    for &v in blocks.remainder() {
        lo[0] = lo[0].min(v);
        hi[0] = hi[0].max(v);
        let x = f64::from(v);
        s[0] += x;
        s2[0] += x * x;
    }
    FrameStats {
        min: f64::from(lo.into_iter().fold(f32::INFINITY, f32::min)),
        max: f64::from(hi.into_iter().fold(f32::NEG_INFINITY, f32::max)),
        sum: s.iter().sum(),
        sum2: s2.iter().sum(),
        count: values.len(),
    }
}

/// [`FrameStats`] of a frame: rows in parallel ([`row_stats`]), combined in
/// row order (the same numbers whatever the threads).
pub fn frame_stats(frame: ArrayView2<f32>) -> FrameStats {
    let rows: Vec<FrameStats> = frame
        .axis_iter(Axis(0))
        .into_par_iter()
        .map(|row| match row.as_slice() {
            Some(v) => row_stats(v),
            None => row_stats(&row.to_vec()),
        })
        .collect();
    FrameStats::fold(rows.into_iter())
}

fn stage_npy<S, D>(path: &Path, array: &ndarray::ArrayBase<S, D>) -> Result<StagedFile>
where
    S: ndarray::Data<Elem = f32>,
    D: ndarray::Dimension,
{
    use ndarray_npy::WriteNpyExt;
    stage(path, |w| {
        array
            .write_npy(w)
            .map_err(|e| Error::format(path, format!("writing .npy: {e}")))
    })
}

fn check_same_size(
    path: &Path,
    what: &str,
    first: (usize, usize),
    this: (usize, usize),
) -> Result<()> {
    if this != first {
        return Err(Error::format(
            path,
            format!(
                "{what} is {}x{} but the first frame is {}x{}; every frame must be the same size",
                this.0, this.1, first.0, first.1
            ),
        ));
    }
    Ok(())
}

/// The frame files of a folder in natural order (`.png`, `.tif`, `.tiff`,
/// any case; hidden files skipped).
pub fn frame_files(dir: &Path) -> Result<Vec<PathBuf>> {
    files_in_natural_order(dir, |p| {
        matches!(extension(p).as_str(), "png" | "tif" | "tiff")
    })
}

/// The stacks of a folder in natural order: every `NAME.npy` (any case of
/// the extension; hidden files skipped) with its sidecar `NAME.json` beside
/// it, so a stack's `NAME.truth.npy` and `NAME.motion.npy` and any other
/// array are left out. What `multicapture reconstruct --out-dir` takes from
/// a folder.
pub fn stacks_in_folder(dir: &Path) -> Result<Vec<PathBuf>> {
    files_in_natural_order(dir, |p| extension(p) == "npy" && sidecar_path(p).is_file())
}

/// The files of `dir` that `keep` accepts, hidden ones skipped, in natural
/// order of their names.
pub(crate) fn files_in_natural_order(
    dir: &Path,
    keep: impl Fn(&Path) -> bool,
) -> Result<Vec<PathBuf>> {
    let mut files = Vec::new();
    for entry in std::fs::read_dir(dir).map_err(|e| Error::io(dir, e))? {
        let entry = entry.map_err(|e| Error::io(dir, e))?;
        let p = entry.path();
        let hidden = entry.file_name().to_string_lossy().starts_with('.');
        if !hidden && p.is_file() && keep(&p) {
            files.push(p);
        }
    }
    files.sort_by(|a, b| {
        let name = |p: &PathBuf| {
            p.file_name()
                .unwrap_or_default()
                .to_string_lossy()
                .into_owned()
        };
        super::natural_cmp(&name(a), &name(b))
    });
    Ok(files)
}

/// The `(width, height)` a frame file declares, from its header.
fn frame_dimensions(p: &Path) -> Result<(u32, u32)> {
    if extension(p) == "png" {
        png_dimensions(p)
    } else {
        let file = std::fs::File::open(p).map_err(|e| Error::io(p, e))?;
        let mut dec = tiff_decoder(p, std::io::BufReader::new(file))?;
        dec.dimensions()
            .map_err(|e| Error::format(p, format!("TIFF: {e}")))
    }
}

fn read_folder_frames(dir: &Path) -> Result<Array3<f32>> {
    let files = frame_files(dir)?;
    if files.is_empty() {
        return Err(Error::format(
            dir,
            "no frames: the folder holds no .png, .tif or .tiff files (one file per frame: reset read first)",
        ));
    }
    let max_frames = crate::stack::MAX_CAPTURES + 1;
    if files.len() > max_frames {
        return Err(Error::format(
            dir,
            format!(
                "{} frames; valid: the reset read plus at most {} captures",
                files.len(),
                crate::stack::MAX_CAPTURES
            ),
        ));
    }
    // What the headers declare, before any frame is decoded: every frame
    // the first one's size, and the stack (f32) with a frame being decoded
    // per thread.
    let mut dims = Vec::with_capacity(files.len());
    for p in &files {
        let (w, h) = frame_dimensions(p)?;
        dims.push((h as usize, w as usize));
    }
    let first = dims[0];
    for (p, &d) in files.iter().zip(&dims) {
        check_same_size(p, "frame", first, d)?;
    }
    let frame_bytes = crate::limits::array_bytes(&[first.0, first.1], 4);
    let bytes = frame_bytes.and_then(|b| {
        b.checked_mul(files.len() as u128 + 2 * rayon::current_num_threads() as u128)
    });
    crate::limits::check_memory(format!("{}: {} frames", dir.display(), files.len()), bytes)?;
    let mut data = Array3::<f32>::zeros((files.len(), first.0, first.1));
    data.axis_iter_mut(Axis(0))
        .into_par_iter()
        .zip(files.par_iter())
        .try_for_each(|(mut slot, p)| {
            let frame = if extension(p) == "png" {
                read_png(p)?
            } else {
                let mut pages = read_tiff_pages(p)?;
                if pages.len() != 1 {
                    return Err(Error::format(
                        p,
                        format!(
                            "has {} pages; a frame in a folder must be a single-page image",
                            pages.len()
                        ),
                    ));
                }
                pages.swap_remove(0)
            };
            check_same_size(p, "frame", first, frame.dim())?;
            slot.assign(&frame);
            Ok(())
        })?;
    Ok(data)
}

/// Writes `NAME.npy` (f32, C order), `NAME.json` and, when `truth` is given,
/// `NAME.truth.npy` (f32 `(rows, cols)`), setting the sidecar's
/// `truth.image` to that file name. See [`write_stack_with_motion`].
pub fn write_stack(
    npy_path: &Path,
    stack: &CaptureStack,
    truth: Option<&Array2<f32>>,
) -> Result<()> {
    write_stack_with_motion(npy_path, stack, truth, None)
}

/// [`write_stack`] with a dense motion truth: when `motion_field` (f32
/// `(N, rows, cols, 2)`) is given it is written to `NAME.motion.npy` and the
/// sidecar's `truth.motion` becomes `{"kind": "field", "file": ...}`.
///
/// Rules for the sidecar's `truth` section: with a truth image the stack's
/// sidecar must have one (it carries `electrons_per_level_per_capture` and
/// the motion); without a truth image the section is left out of the written
/// sidecar, since the image it names would not exist. A motion field needs a
/// truth image.
///
/// Atomic as a whole as far as a file system allows: every file is first
/// written to a temporary beside its target and synced; only when all are
/// complete are they renamed, the sidecar last. A failure before that leaves
/// no file (old files of the same names stay as they were).
pub fn write_stack_with_motion(
    npy_path: &Path,
    stack: &CaptureStack,
    truth: Option<&Array2<f32>>,
    motion_field: Option<&Array4<f32>>,
) -> Result<()> {
    write_stack_withholding(npy_path, stack, truth, motion_field, &[])
}

/// [`write_stack_with_motion`] with the sidecar's `withheld` fields (of
/// [`CALIBRATED_FIELDS`]) written as null: a stack whose gain or read noise
/// only a calibration can tell (`simulate --withhold`).
pub fn write_stack_withholding(
    npy_path: &Path,
    stack: &CaptureStack,
    truth: Option<&Array2<f32>>,
    motion_field: Option<&Array4<f32>>,
    withheld: &[&str],
) -> Result<()> {
    if let Some(bad) = withheld
        .iter()
        .find(|f| !CALIBRATED_FIELDS.iter().any(|(c, _)| c == *f))
    {
        return Err(Error::param(
            "withhold",
            format!("'{bad}'; valid: gain_e_per_dv, read_noise_e"),
        ));
    }
    let fits = is_fits_extension(&extension(npy_path));
    if extension(npy_path) != "npy" && !fits {
        return Err(Error::format(
            npy_path,
            "a stack is written as NAME.npy or an up-the-ramp NAME.fits (plus NAME.json); give a path ending in .npy or .fits",
        ));
    }
    let (n, rows, cols) = (stack.captures(), stack.rows(), stack.cols());
    let mut meta = stack.meta().clone();
    let file_name = |p: &Path| {
        p.file_name()
            .unwrap_or_default()
            .to_string_lossy()
            .into_owned()
    };
    let truth_path = companion_path(npy_path, "truth");
    let motion_path = companion_path(npy_path, "motion");
    match (truth, meta.truth.as_mut()) {
        (Some(img), Some(section)) => {
            if img.dim() != (rows, cols) {
                return Err(Error::InvalidStack(format!(
                    "truth image is {}x{} but the frames are {rows}x{cols}; they must be the same size",
                    img.nrows(),
                    img.ncols()
                )));
            }
            section.image = file_name(&truth_path);
            if let Some(field) = motion_field {
                if field.dim() != (n, rows, cols, 2) {
                    return Err(Error::InvalidStack(format!(
                        "motion field has shape {:?}; valid: (N, rows, cols, 2) = ({n}, {rows}, {cols}, 2)",
                        field.shape()
                    )));
                }
                section.motion = MotionTruth::Field {
                    file: file_name(&motion_path),
                };
            } else if matches!(section.motion, MotionTruth::Field { .. }) {
                return Err(Error::InvalidStack(
                    "the sidecar's truth.motion is a field but no motion field was given to write"
                        .to_string(),
                ));
            }
        }
        (Some(_), None) => {
            return Err(Error::InvalidStack(
                "a truth image was given but the stack's sidecar has no truth section (electrons_per_level_per_capture, motion)"
                    .to_string(),
            ));
        }
        (None, _) => {
            if motion_field.is_some() {
                return Err(Error::InvalidStack(
                    "a motion field was given without a truth image; both belong to the truth section"
                        .to_string(),
                ));
            }
            meta.truth = None;
        }
    }
    let maps = stack.maps();
    let response_path = companion_path(npy_path, "prnu");
    let offset_path = companion_path(npy_path, "dsnu");
    meta.pixel_maps = (!maps.is_empty()).then(|| PixelMapFiles {
        response: maps.response().map(|_| file_name(&response_path)),
        dark_offset_e: maps.dark_offset_e().map(|_| file_name(&offset_path)),
    });
    let mut value = serde_json::to_value(&meta)
        .map_err(|e| Error::format(sidecar_path(npy_path), format!("serializing sidecar: {e}")))?;
    for field in withheld {
        value[*field] = serde_json::Value::Null;
    }
    let json = serde_json::to_string_pretty(&value)
        .map_err(|e| Error::format(sidecar_path(npy_path), format!("serializing sidecar: {e}")))?;

    let mut staged: Vec<StagedFile> = Vec::with_capacity(6);
    if fits {
        let bytes = super::ramp_fits::encode_ramp(npy_path, stack)?;
        staged.push(stage(npy_path, |w| {
            use std::io::Write;
            w.write_all(&bytes).map_err(|e| Error::io(npy_path, e))
        })?);
    } else {
        staged.push(stage_npy(npy_path, &stack.data().as_standard_layout())?);
    }
    if let Some(g) = maps.response() {
        staged.push(stage_npy(&response_path, &g)?);
    }
    if let Some(o) = maps.dark_offset_e() {
        staged.push(stage_npy(&offset_path, &o)?);
    }
    if let Some(img) = truth {
        staged.push(stage_npy(&truth_path, img)?);
        if let Some(field) = motion_field {
            staged.push(stage_npy(&motion_path, field)?);
        }
    }
    let sidecar = sidecar_path(npy_path);
    staged.push(stage(&sidecar, |w| {
        use std::io::Write;
        w.write_all(json.as_bytes())
            .and_then(|()| w.write_all(b"\n"))
            .map_err(|e| Error::io(&sidecar, e))
    })?);
    for s in staged {
        s.commit()?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::io::image_file::{write_image, write_png8};
    use crate::io::test_support::files_in;
    use crate::stack::{ReadMode, Truth, Units};
    use ndarray_npy::write_npy;

    /// Frame k, pixel (r, c) = 1000 k + 10 r + c: every value says where it came from.
    fn frames(n_frames: usize, rows: usize, cols: usize) -> Array3<f32> {
        Array3::from_shape_fn((n_frames, rows, cols), |(k, r, c)| {
            (1000 * k + 10 * r + c) as f32
        })
    }

    /// A sidecar in DV with a 16-bit ADC (the test frames hold codes up to
    /// about 11000).
    fn meta() -> StackMeta {
        let mut m = StackMeta::electrons(ReadMode::Nondestructive, 0.01, 60.0);
        m.units = Units::Dv;
        m.gain_e_per_dv = 113.5;
        m.adc_bits = Some(16);
        m
    }

    fn sim_meta(motion: MotionTruth) -> StackMeta {
        let mut m = meta();
        m.truth = Some(Truth {
            image: "ignored.npy".into(),
            electrons_per_level_per_capture: 7.5,
            motion,
            border_px: None,
            gain_e_per_dv: None,
            read_noise_e: None,
            colour: None,
        });
        m
    }

    /// A minimal hand-written sidecar with exactly the required fields.
    const MINIMAL_SIDECAR: &str = r#"{
  "format": "multicapture-stack",
  "version": 1,
  "mode": "destructive",
  "units": "electrons",
  "tau_s": 0.02,
  "read_noise_e": 3.5,
  "gain_e_per_dv": 1.0,
  "adc_bits": null,
  "full_well_e": null,
  "cds_applied": false
}"#;

    fn write_sidecar(path: &Path, text: &str) {
        std::fs::write(path, text).unwrap();
    }

    #[test]
    fn npy_round_trip_by_data_or_sidecar_path() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("s.npy");
        let stack = CaptureStack::new(frames(5, 4, 6), meta()).unwrap();
        write_stack(&p, &stack, None).unwrap();
        assert_eq!(files_in(dir.path()), vec!["s.json", "s.npy"]);
        for path in [p.clone(), dir.path().join("s.json")] {
            let l = read_stack(&path, None).unwrap();
            assert_eq!(l.stack.data(), stack.data());
            assert_eq!(l.stack.meta(), stack.meta());
            assert!(l.truth.is_none() && l.motion_field.is_none());
            assert_eq!(
                l.sidecar_path.as_deref(),
                Some(dir.path().join("s.json").as_path())
            );
        }
        // The sidecar has the issue's fields with the issue's spellings.
        let v: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(dir.path().join("s.json")).unwrap())
                .unwrap();
        assert_eq!(v["format"], "multicapture-stack");
        assert_eq!(v["version"], 1);
        assert_eq!(v["mode"], "nondestructive");
        assert_eq!(v["units"], "dv");
        assert_eq!(v["tau_s"], 0.01);
        assert_eq!(v["read_noise_e"], 60.0);
        assert_eq!(v["gain_e_per_dv"], 113.5);
        assert_eq!(v["adc_bits"], 16);
        assert!(v["full_well_e"].is_null());
        assert_eq!(v["cds_applied"], true);
        assert!(v.get("truth").is_none());
    }

    #[test]
    fn minimal_hand_written_sidecar_and_uint16_data() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("raw.npy");
        let raw = frames(3, 2, 3).mapv(|v| v as u16);
        write_npy(&p, &raw).unwrap();
        write_sidecar(&dir.path().join("raw.json"), MINIMAL_SIDECAR);
        let l = read_stack(&p, None).unwrap();
        assert_eq!(l.stack.data(), &frames(3, 2, 3));
        let m = l.stack.meta();
        assert_eq!(m.mode, ReadMode::Destructive);
        assert_eq!((m.tau_s, m.read_noise_e, m.cds_applied), (0.02, 3.5, false));
        assert_eq!((m.adc_bits, m.full_well_e), (None, None));
    }

    #[test]
    fn explicit_meta_overrides_the_beside_file() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("s.npy");
        write_stack(
            &p,
            &CaptureStack::new(frames(3, 2, 2), meta()).unwrap(),
            None,
        )
        .unwrap();
        let other = dir.path().join("other.json");
        write_sidecar(&other, MINIMAL_SIDECAR);
        let l = read_stack(&p, Some(&other)).unwrap();
        assert_eq!(l.stack.meta().tau_s, 0.02);
        assert_eq!(l.sidecar_path.as_deref(), Some(other.as_path()));
    }

    #[test]
    fn truth_and_motion_field_round_trip() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("sim.npy");
        let global = MotionTruth::Global {
            positions: vec![[0.0, 0.0], [0.5, 1.0], [1.0, 2.0], [1.5, 3.0]],
        };
        let stack = CaptureStack::new(frames(5, 3, 4), sim_meta(global.clone())).unwrap();
        let truth = Array2::from_shape_fn((3, 4), |(r, c)| (r * 4 + c) as f32 * 0.5);
        write_stack(&p, &stack, Some(&truth)).unwrap();
        assert_eq!(
            files_in(dir.path()),
            vec!["sim.json", "sim.npy", "sim.truth.npy"]
        );
        let l = read_stack(&p, None).unwrap();
        assert_eq!(l.truth.as_ref(), Some(&truth));
        let t = l.stack.meta().truth.as_ref().unwrap();
        assert_eq!(t.image, "sim.truth.npy");
        assert_eq!(t.motion, global);
        assert_eq!(t.electrons_per_level_per_capture, 7.5);

        // Dense motion: (N, rows, cols, 2).
        let p2 = dir.path().join("dense.npy");
        let field = Array4::from_shape_fn((4, 3, 4, 2), |(k, r, c, d)| (k + r + c + d) as f32);
        let stack = CaptureStack::new(
            frames(5, 3, 4),
            sim_meta(MotionTruth::Field { file: "x".into() }),
        )
        .unwrap();
        write_stack_with_motion(&p2, &stack, Some(&truth), Some(&field)).unwrap();
        let l = read_stack(&p2, None).unwrap();
        assert_eq!(l.motion_field.as_ref(), Some(&field));
        assert_eq!(
            l.stack.meta().truth.as_ref().unwrap().motion,
            MotionTruth::Field {
                file: "dense.motion.npy".into()
            }
        );
        // Read without it on request: nothing of it, and not missing.
        let opts = ReadOptions {
            motion_field: false,
            ..ReadOptions::default()
        };
        let l = read_stack_with(&p2, None, opts).unwrap();
        assert!(l.motion_field.is_none() && l.missing_motion_field.is_none());
        assert_eq!(l.truth.as_ref(), Some(&truth));
        // and without the truth image: only its shape is checked
        let opts = ReadOptions {
            truth_image: false,
            ..opts
        };
        let l = read_stack_with(&p2, None, opts).unwrap();
        assert!(l.truth.is_none() && l.missing_truth_image.is_none());
        write_npy(
            dir.path().join("dense.truth.npy"),
            &Array2::<f32>::zeros((3, 5)),
        )
        .unwrap();
        let e = read_stack_with(&p2, None, opts).unwrap_err();
        assert!(e.to_string().contains("truth image is 3x5"), "{e}");
        write_npy(dir.path().join("dense.truth.npy"), &truth).unwrap();
        // A field of the wrong shape on disk is refused.
        write_npy(
            dir.path().join("dense.motion.npy"),
            &Array4::<f32>::zeros((3, 3, 4, 2)),
        )
        .unwrap();
        let e = read_stack(&p2, None).unwrap_err();
        assert!(e.to_string().contains("(4, 3, 4, 2)"), "{e}");
    }

    #[test]
    fn truth_section_rules_on_write() {
        let dir = tempfile::tempdir().unwrap();
        let truth = Array2::<f32>::zeros((3, 4));
        // Truth image without a truth section: refused, nothing written.
        let plain = CaptureStack::new(frames(3, 3, 4), meta()).unwrap();
        let e = write_stack(&dir.path().join("a.npy"), &plain, Some(&truth)).unwrap_err();
        assert!(e.to_string().contains("truth section"), "{e}");
        // Truth of the wrong shape: refused, nothing written.
        let sim = CaptureStack::new(
            frames(3, 3, 4),
            sim_meta(MotionTruth::Global {
                positions: vec![[0.0; 2]; 2],
            }),
        )
        .unwrap();
        let e = write_stack(
            &dir.path().join("b.npy"),
            &sim,
            Some(&Array2::zeros((4, 3))),
        )
        .unwrap_err();
        assert!(
            e.to_string().contains("4x3") && e.to_string().contains("3x4"),
            "{e}"
        );
        // Not a .npy name.
        assert!(write_stack(&dir.path().join("c.dat"), &plain, None).is_err());
        assert!(
            files_in(dir.path()).is_empty(),
            "{:?}",
            files_in(dir.path())
        );
        // No truth image: the section (which would name a missing file) is dropped.
        write_stack(&dir.path().join("d.npy"), &sim, None).unwrap();
        let l = read_stack(&dir.path().join("d.npy"), None).unwrap();
        assert!(l.stack.meta().truth.is_none() && l.truth.is_none());
    }

    #[test]
    fn truth_image_of_the_wrong_shape_on_disk_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("sim.npy");
        let sim = CaptureStack::new(
            frames(3, 3, 4),
            sim_meta(MotionTruth::Global {
                positions: vec![[0.0; 2]; 2],
            }),
        )
        .unwrap();
        write_stack(&p, &sim, Some(&Array2::zeros((3, 4)))).unwrap();
        write_npy(
            dir.path().join("sim.truth.npy"),
            &Array2::<f32>::zeros((3, 5)),
        )
        .unwrap();
        let e = read_stack(&p, None).unwrap_err();
        assert!(
            e.to_string().contains("3x5") && e.to_string().contains("sim.truth.npy"),
            "{e}"
        );
        // A truth image that does not exist: the stack reads, without it;
        // only what needs the truth fails, naming the file.
        std::fs::remove_file(dir.path().join("sim.truth.npy")).unwrap();
        let l = read_stack(&p, None).unwrap();
        assert!(l.truth.is_none());
        assert_eq!(
            l.missing_truth_image.as_deref(),
            Some(dir.path().join("sim.truth.npy").as_path())
        );
        let e = l.truth_image().unwrap_err();
        assert!(e.to_string().contains("sim.truth.npy"), "{e}");
        assert!(
            l.warnings()[0].contains("does not exist"),
            "{:?}",
            l.warnings()
        );
    }

    fn write_multipage<C>(path: &Path, pages: &[(u32, u32, Vec<C::Inner>)])
    where
        C: tiff::encoder::colortype::ColorType,
        [C::Inner]: tiff::encoder::TiffValue,
    {
        let f = std::fs::File::create(path).unwrap();
        let mut enc = tiff::encoder::TiffEncoder::new(std::io::BufWriter::new(f)).unwrap();
        for (w, h, data) in pages {
            enc.write_image::<C>(*w, *h, data).unwrap();
        }
    }

    #[test]
    fn multipage_tiff_stacks() {
        let dir = tempfile::tempdir().unwrap();
        let meta_path = dir.path().join("m.json");
        write_sidecar(&meta_path, MINIMAL_SIDECAR);
        let want = frames(4, 3, 5);
        let page = |k: usize| {
            want.index_axis(Axis(0), k)
                .iter()
                .copied()
                .collect::<Vec<f32>>()
        };

        let p16 = dir.path().join("s16.tif");
        let pages: Vec<_> = (0..4)
            .map(|k| {
                (
                    5,
                    3,
                    page(k).iter().map(|&v| v as u16).collect::<Vec<u16>>(),
                )
            })
            .collect();
        write_multipage::<tiff::encoder::colortype::Gray16>(&p16, &pages);
        assert_eq!(
            read_stack(&p16, Some(&meta_path)).unwrap().stack.data(),
            &want
        );

        let pf = dir.path().join("sf.tiff");
        let pages: Vec<_> = (0..4)
            .map(|k| (5, 3, page(k).iter().map(|v| v + 0.25).collect::<Vec<f32>>()))
            .collect();
        write_multipage::<tiff::encoder::colortype::Gray32Float>(&pf, &pages);
        assert_eq!(
            read_stack(&pf, Some(&meta_path)).unwrap().stack.data(),
            &want.mapv(|v| v + 0.25)
        );

        let p8 = dir.path().join("s8.tif");
        let pages: Vec<_> = (0..3).map(|k| (2, 2, vec![k as u8; 4])).collect();
        write_multipage::<tiff::encoder::colortype::Gray8>(&p8, &pages);
        let d = read_stack(&p8, Some(&meta_path)).unwrap();
        assert_eq!(d.stack.data()[[2, 1, 1]], 2.0);

        // Pages of different sizes.
        let bad = dir.path().join("bad.tif");
        write_multipage::<tiff::encoder::colortype::Gray8>(
            &bad,
            &[(2, 2, vec![0; 4]), (2, 2, vec![0; 4]), (3, 2, vec![0; 6])],
        );
        let e = read_stack(&bad, Some(&meta_path)).unwrap_err();
        assert!(
            e.to_string().contains("page 2") && e.to_string().contains("2x3"),
            "{e}"
        );

        // A TIFF needs --meta.
        let e = read_stack(&p16, None).unwrap_err();
        assert!(
            matches!(e, Error::InvalidParameter { name: "meta", .. }),
            "{e}"
        );
        // RGB pages are refused.
        let rgb = dir.path().join("rgb.tif");
        write_multipage::<tiff::encoder::colortype::RGB8>(&rgb, &[(1, 1, vec![1, 2, 3])]);
        let e = read_stack(&rgb, Some(&meta_path)).unwrap_err();
        assert!(e.to_string().contains("grayscale"), "{e}");
    }

    #[test]
    fn folder_of_frames_in_natural_order() {
        let root = tempfile::tempdir().unwrap();
        let meta_path = root.path().join("m.json");
        write_sidecar(&meta_path, MINIMAL_SIDECAR);
        let want = frames(12, 2, 3);

        // 16-bit PNGs frame0 .. frame11: lexicographic order would put frame10 second.
        let png_dir = root.path().join("png");
        std::fs::create_dir(&png_dir).unwrap();
        for k in 0..12 {
            let f = want.index_axis(Axis(0), k).to_owned();
            write_image(&png_dir.join(format!("frame{k}.png")), &f).unwrap();
        }
        std::fs::write(png_dir.join("notes.txt"), "ignored").unwrap();
        write_sidecar(&png_dir.join("stack.json"), MINIMAL_SIDECAR);
        assert_eq!(
            read_stack(&png_dir, Some(&meta_path)).unwrap().stack.data(),
            &want
        );

        // f32 TIFFs with fractions, mixed .tif/.TIFF extensions.
        let tif_dir = root.path().join("tif");
        std::fs::create_dir(&tif_dir).unwrap();
        let wantf = want.mapv(|v| v * 0.5 + 0.125);
        for k in 0..12 {
            let ext = if k % 2 == 0 { "tif" } else { "TIFF" };
            let f = wantf.index_axis(Axis(0), k).to_owned();
            write_image(&tif_dir.join(format!("r_{k}.{ext}")), &f).unwrap();
        }
        assert_eq!(
            read_stack(&tif_dir, Some(&meta_path)).unwrap().stack.data(),
            &wantf
        );

        // 8-bit PNGs.
        let p8 = root.path().join("p8");
        std::fs::create_dir(&p8).unwrap();
        for k in 0..3u8 {
            write_png8(
                &p8.join(format!("{k}.png")),
                &Array2::from_elem((2, 2), k * 100),
            )
            .unwrap();
        }
        assert_eq!(
            read_stack(&p8, Some(&meta_path)).unwrap().stack.data()[[2, 0, 0]],
            200.0
        );

        // Frames of different sizes.
        write_png8(&p8.join("3.png"), &Array2::zeros((3, 2))).unwrap();
        let e = read_stack(&p8, Some(&meta_path)).unwrap_err();
        assert!(
            e.to_string().contains("3.png") && e.to_string().contains("3x2"),
            "{e}"
        );

        // Empty folder, and a folder without --meta.
        let empty = root.path().join("empty");
        std::fs::create_dir(&empty).unwrap();
        std::fs::write(empty.join("readme.txt"), "no frames").unwrap();
        let e = read_stack(&empty, Some(&meta_path)).unwrap_err();
        assert!(e.to_string().contains("no frames"), "{e}");
        let e = read_stack(&png_dir, None).unwrap_err();
        assert!(e.to_string().contains("--meta"), "{e}");
    }

    /// Writes `s.npy` (given data) and `s.json` (given text), returns the npy path.
    fn case(dir: &Path, data: &Array3<f32>, sidecar: &str) -> PathBuf {
        let p = dir.join("s.npy");
        write_npy(&p, data).unwrap();
        write_sidecar(&dir.join("s.json"), sidecar);
        p
    }

    fn err_of(dir: &Path, data: &Array3<f32>, sidecar: &str) -> Error {
        read_stack(&case(dir, data, sidecar), None).unwrap_err()
    }

    #[test]
    fn sidecar_errors_say_what_and_where() {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        let data = frames(3, 2, 2);
        let has = |e: &Error, parts: &[&str]| {
            let msg = e.to_string();
            for p in parts {
                assert!(msg.contains(p), "'{msg}' lacks '{p}'");
            }
        };

        // Missing sidecar: says which path was looked for.
        let p = d.join("lonely.npy");
        write_npy(&p, &data).unwrap();
        let e = read_stack(&p, None).unwrap_err();
        assert!(matches!(e, Error::MissingSidecar { .. }), "{e}");
        has(&e, &["lonely.json", "not found", "lonely.npy"]);
        // An explicit sidecar that does not exist is named as such.
        let e = read_stack(&p, Some(&d.join("nope.json"))).unwrap_err();
        has(&e, &["nope.json", "not found", "given"]);

        let e = err_of(d, &data, "{ not json");
        has(&e, &["s.json", "not valid JSON"]);
        let e = err_of(d, &data, "[1, 2]");
        has(&e, &["s.json", "JSON object"]);
        let e = err_of(
            d,
            &data,
            &MINIMAL_SIDECAR.replace("  \"tau_s\": 0.02,\n", ""),
        );
        has(&e, &["s.json", "missing field `tau_s`"]);
        let e = err_of(d, &data, &MINIMAL_SIDECAR.replace("0.02", "\"fast\""));
        has(&e, &["s.json", "invalid type"]);
        let e = err_of(
            d,
            &data,
            &MINIMAL_SIDECAR.replace("\"destructive\"", "\"sideways\""),
        );
        has(&e, &["s.json", "sideways", "nondestructive"]);
        let e = err_of(
            d,
            &data,
            &MINIMAL_SIDECAR.replace("multicapture-stack", "other"),
        );
        has(
            &e,
            &[
                "s.json",
                "format",
                "\"other\"",
                "valid: \"multicapture-stack\"",
            ],
        );
        let e = err_of(
            d,
            &data,
            &MINIMAL_SIDECAR.replace("\"version\": 1", "\"version\": 2"),
        );
        has(&e, &["s.json", "version", "valid: 1"]);
        let e = err_of(d, &data, &MINIMAL_SIDECAR.replace("0.02", "0"));
        has(&e, &["s.json", "tau_s", "positive"]);
        let e = err_of(d, &data, &MINIMAL_SIDECAR.replace("0.02", "-1"));
        has(&e, &["tau_s"]);
        let e = err_of(
            d,
            &data,
            &MINIMAL_SIDECAR.replace("\"gain_e_per_dv\": 1.0", "\"gain_e_per_dv\": 0"),
        );
        has(&e, &["s.json", "gain_e_per_dv", "positive"]);
        let e = err_of(
            d,
            &data,
            &MINIMAL_SIDECAR.replace("\"gain_e_per_dv\": 1.0", "\"gain_e_per_dv\": -2.5"),
        );
        has(&e, &["gain_e_per_dv"]);
    }

    #[test]
    fn data_errors_say_what_and_where() {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        let has = |e: &Error, parts: &[&str]| {
            let msg = e.to_string();
            for p in parts {
                assert!(msg.contains(p), "'{msg}' lacks '{p}'");
            }
        };

        // NaN / inf: CaptureStack::new's message, prefixed with the file.
        let mut bad = frames(3, 2, 2);
        bad[[2, 1, 0]] = f32::NAN;
        let e = err_of(d, &bad, MINIMAL_SIDECAR);
        assert!(matches!(e, Error::InvalidStack(_)), "{e}");
        has(&e, &["s.npy", "NaN", "(2, 1, 0)", "finite"]);
        bad[[2, 1, 0]] = f32::INFINITY;
        has(&err_of(d, &bad, MINIMAL_SIDECAR), &["inf", "finite"]);

        // Fewer than 2 captures.
        let e = err_of(d, &frames(2, 2, 2), MINIMAL_SIDECAR);
        has(&e, &["s.npy", "2 frames", "at least 2 captures"]);

        // Wrong ndim and dtype.
        let p = case(d, &frames(3, 2, 2), MINIMAL_SIDECAR);
        write_npy(&p, &Array2::<f32>::zeros((3, 4))).unwrap();
        has(
            &read_stack(&p, None).unwrap_err(),
            &["s.npy", "[3, 4]", "(N+1, rows, cols)"],
        );
        write_npy(&p, &Array3::<i16>::zeros((3, 2, 2))).unwrap();
        has(
            &read_stack(&p, None).unwrap_err(),
            &["s.npy", "<i2", "float32, float64, uint16, uint8"],
        );
        // float64 and uint8 are accepted.
        write_npy(&p, &frames(3, 2, 2).mapv(f64::from)).unwrap();
        assert_eq!(read_stack(&p, None).unwrap().stack.data(), &frames(3, 2, 2));
        write_npy(&p, &Array3::<u8>::from_elem((3, 1, 1), 9)).unwrap();
        assert_eq!(read_stack(&p, None).unwrap().stack.data()[[2, 0, 0]], 9.0);

        // Unreadable / missing data file: Io with the path.
        let e = read_stack(&d.join("nothing.json"), Some(&d.join("s.json"))).unwrap_err();
        assert!(matches!(e, Error::Io { .. }), "{e}");
        has(&e, &["nothing.npy"]);
        // Unknown input kind.
        let e = read_stack(&d.join("x.raw"), None).unwrap_err();
        assert!(matches!(e, Error::Unknown { .. }), "{e}");
        has(&e, &[".raw", "NAME.npy"]);
    }

    /// A `.npy` of native f32 is memory-mapped, and the mapped stack is the
    /// stack read into memory: the same values, the same reconstructions to
    /// the bit, the same error for a bad value; clones share the mapping and
    /// outlive the stack they came from. Other files are read.
    #[test]
    fn mapped_stacks_are_the_stacks_read_into_memory() {
        use crate::pipeline::{EstimatorKind, MotionMethod, ReconstructOptions, reconstruct};
        use crate::progress::NoProgress;
        use crate::simulate::{Chart, SceneSpec, SimConfig, simulate};
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("s.npy");
        let cfg = SimConfig::paper_setup(SceneSpec::Chart(Chart::DeadLeaves), 40, 48, 5);
        let sim = simulate(&cfg, &NoProgress).unwrap();
        write_stack(&p, &sim.stack, None).unwrap();
        let read = ReadOptions {
            map: false,
            ..ReadOptions::default()
        };
        let mapped = read_stack(&p, None).unwrap().stack;
        let copied = read_stack_with(&p, None, read).unwrap().stack;
        assert!(mapped.is_mapped() && !copied.is_mapped() && !mapped.is_borrowed());
        assert_eq!(mapped.data(), copied.data());
        assert_eq!(mapped.data(), sim.stack.data());
        let bits = |a: &ndarray::Array2<f32>| a.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
        for (motion, estimator) in [
            (MotionMethod::Auto, EstimatorKind::Blue),
            (MotionMethod::None, EstimatorKind::Blue),
            (MotionMethod::None, EstimatorKind::First),
            (MotionMethod::Paper, EstimatorKind::Paper),
        ] {
            let opts = ReconstructOptions { motion, estimator };
            let a = reconstruct(&mapped, None, &opts, &NoProgress).unwrap();
            let b = reconstruct(&copied, None, &opts, &NoProgress).unwrap();
            let (a, b) = (&a.reconstruction, &b.reconstruction);
            assert_eq!(
                bits(&a.image_dv),
                bits(&b.image_dv),
                "{motion:?} {estimator:?}"
            );
            assert_eq!(a.variance_dv2, b.variance_dv2, "{motion:?} {estimator:?}");
        }
        let clone = mapped.clone();
        drop(mapped);
        assert!(clone.is_mapped());
        assert_eq!(clone.data(), copied.data());
        assert_eq!(clone.into_parts().0.view(), copied.data().view());

        // a bad value: the same error either way
        let mut bad = sim.stack.data().to_owned();
        bad[[3, 7, 11]] = f32::NAN;
        write_npy(&p, &bad).unwrap();
        let e_map = read_stack(&p, None).unwrap_err().to_string();
        let e_read = read_stack_with(&p, None, read).unwrap_err().to_string();
        assert_eq!(e_map, e_read);
        assert!(e_map.contains("(3, 7, 11)"), "{e_map}");
        // u16, f64 and Fortran order are read into memory
        write_npy(&p, &sim.stack.data().mapv(|v| v as u16)).unwrap();
        assert!(!read_stack(&p, None).unwrap().stack.is_mapped());
        write_npy(&p, &sim.stack.data().mapv(f64::from)).unwrap();
        assert!(!read_stack(&p, None).unwrap().stack.is_mapped());
        let f = {
            use ndarray::ShapeBuilder;
            let d = sim.stack.data();
            let mut f = Array3::<f32>::zeros(d.dim().f());
            f.assign(d);
            f
        };
        write_npy(&p, &f).unwrap();
        let l = read_stack(&p, None).unwrap().stack;
        assert!(!l.is_mapped());
        assert_eq!(l.data(), copied.data());
    }

    /// The paper's own charge stack (reference run, f64 DV) reads as a stack
    /// with a hand-written sidecar.
    #[test]
    #[ignore = "needs ../shared/reference"]
    fn reads_the_reference_charge_stack() {
        let dir = crate::shared_data::path("reference/cameraman_seed1");
        let tmp = tempfile::tempdir().unwrap();
        let meta_path = tmp.path().join("q.json");
        // params.txt: sensorGain 0.0087978484006460203 DV per electron.
        let sidecar = MINIMAL_SIDECAR
            .replace("\"destructive\"", "\"nondestructive\"")
            .replace("\"electrons\"", "\"dv\"")
            .replace("\"tau_s\": 0.02", "\"tau_s\": 0.01")
            .replace("3.5", "60.0")
            .replace("\"gain_e_per_dv\": 1.0", "\"gain_e_per_dv\": 113.66")
            .replace("\"adc_bits\": null", "\"adc_bits\": 8")
            .replace("\"cds_applied\": false", "\"cds_applied\": true");
        write_sidecar(&meta_path, &sidecar);
        let l = read_stack(&dir.join("Q.npy"), Some(&meta_path)).unwrap();
        assert_eq!(
            (l.stack.captures(), l.stack.rows(), l.stack.cols()),
            (16, 100, 100)
        );
        assert!(l.stack.frame(0).iter().all(|&v| v == 0.0));
        // The ADC's automatic gain maps the brightest read to 255.
        let max = l.stack.data().iter().fold(0.0f32, |m, &v| m.max(v));
        assert_eq!(max, 255.0);
        assert!(l.stack.data().iter().all(|v| v.fract() == 0.0));
    }

    /// Fixed-pattern maps travel with the stack: written beside it, named in
    /// the sidecar, read back the same; a named map that is missing or of
    /// the wrong size is an error naming the file.
    #[test]
    fn pixel_maps_round_trip() {
        use crate::pixel_maps::PixelMaps;
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("s.npy");
        let g = Array2::from_shape_fn((4, 6), |(r, c)| 1.0 + 0.01 * (r as f32 - c as f32));
        let o = Array2::from_shape_fn((4, 6), |(r, c)| (r * 6 + c) as f32 - 7.5);
        let maps = PixelMaps::new(Some(g.clone()), Some(o.clone())).unwrap();
        let stack = CaptureStack::new(frames(5, 4, 6), meta())
            .unwrap()
            .with_maps(maps.clone())
            .unwrap();
        write_stack(&p, &stack, None).unwrap();
        assert_eq!(
            files_in(dir.path()),
            vec!["s.dsnu.npy", "s.json", "s.npy", "s.prnu.npy"]
        );
        let l = read_stack(&p, None).unwrap();
        assert_eq!(l.stack.maps(), &maps);
        let v: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(dir.path().join("s.json")).unwrap())
                .unwrap();
        assert_eq!(v["pixel_maps"]["response"], "s.prnu.npy");
        assert_eq!(v["pixel_maps"]["dark_offset_e"], "s.dsnu.npy");
        // without maps the sidecar has no section
        let q = dir.path().join("t.npy");
        write_stack(&q, &stack.clone().without_maps(), None).unwrap();
        assert!(read_stack(&q, None).unwrap().stack.maps().is_empty());
        // a wrong size, then a missing file
        ndarray_npy::write_npy(dir.path().join("s.prnu.npy"), &Array2::<f32>::ones((3, 6)))
            .unwrap();
        let e = read_stack(&p, None).unwrap_err().to_string();
        assert!(e.contains("s.prnu.npy") && e.contains("3x6"), "{e}");
        std::fs::remove_file(dir.path().join("s.prnu.npy")).unwrap();
        let e = read_stack(&p, None).unwrap_err().to_string();
        assert!(
            e.contains("s.prnu.npy") && e.contains("pixel_maps.response"),
            "{e}"
        );
    }

    /// A sidecar may leave gain and read noise null (withheld for a
    /// calibration): such a stack is refused by `read_stack` with a line
    /// that names the fields and says how to measure them, and read by
    /// `read_stack_uncalibrated` with the fields listed.
    #[test]
    fn null_gain_and_read_noise_need_a_calibration() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("s.npy");
        let stack = CaptureStack::new(frames(5, 4, 6), meta()).unwrap();
        write_stack_withholding(&p, &stack, None, None, &["gain_e_per_dv", "read_noise_e"])
            .unwrap();
        let v: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(dir.path().join("s.json")).unwrap())
                .unwrap();
        assert!(v["gain_e_per_dv"].is_null() && v["read_noise_e"].is_null());
        let e = read_stack(&p, None).unwrap_err();
        assert!(matches!(e, Error::Uncalibrated { .. }));
        let msg = e.to_string();
        assert!(
            msg.contains("gain_e_per_dv and read_noise_e null") && msg.contains("calibrate"),
            "{msg}"
        );
        let l = read_stack_uncalibrated(&p, None).unwrap();
        assert_eq!(l.uncalibrated, vec!["gain_e_per_dv", "read_noise_e"]);
        assert_eq!(l.stack.data(), stack.data());
        // a stack with its numbers reads the same either way
        let q = dir.path().join("t.npy");
        write_stack(&q, &stack, None).unwrap();
        assert!(
            read_stack_uncalibrated(&q, None)
                .unwrap()
                .uncalibrated
                .is_empty()
        );
        let e = write_stack_withholding(&q, &stack, None, None, &["tau_s"]).unwrap_err();
        assert!(e.to_string().contains("tau_s"), "{e}");
    }
}
