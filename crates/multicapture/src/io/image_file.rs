//! Output images and raw arrays: writing the estimator's image (EXR, TIFF,
//! NPY, 16-bit PNG), 8-bit previews and figure panels, and reading single
//! images back (also the frames of a folder stack, see [`super::stack_file`]).
//!
//! Output images are photocurrent estimates in DV at the full exposure
//! (DESIGN.md section 2, the paper's `blurFreeImConst` output), stored as
//! one-channel f32 wherever the format allows. All writes are atomic
//! ([`super::atomic`]).
//!
//! Array axis order is (row, col) for images; `.npy` files are C order.

use std::fs::File;
use std::io::{BufReader, Read, Seek, Write};
use std::path::Path;

use ndarray::{Array2, ArrayBase, ArrayD, ArrayView2, Data, Dimension};
use ndarray_npy::{WritableElement, WriteNpyExt};

use super::atomic::write_atomic;
use crate::error::{Error, Result};

/// Output extensions [`write_image`] knows, for error messages.
const OUTPUT_EXTENSIONS: &str = ".exr, .tif, .tiff, .npy, .png";

/// Lower-cased extension of `path`, or "" when it has none.
pub(crate) fn extension(path: &Path) -> String {
    path.extension()
        .map(|e| e.to_string_lossy().to_ascii_lowercase())
        .unwrap_or_default()
}

// ---------------------------------------------------------------- npy ----

/// The longest `.npy` header we read, bytes. numpy writes headers of 64 to a
/// few hundred bytes and itself refuses more than 10000 by default.
const MAX_NPY_HEADER_BYTES: usize = 1 << 16;

/// The deepest nesting of brackets we let the header's parser see (a header
/// is a flat dict with one tuple; the parser recurses per level).
const MAX_NPY_HEADER_NESTING: usize = 16;

/// The header of a `.npy` file and where its data starts, read without
/// trusting any length it declares: the header must fit in the file and in
/// [`MAX_NPY_HEADER_BYTES`], and be shallow enough to parse safely.
fn read_npy_header(
    path: &Path,
    file: &mut File,
    file_len: u64,
) -> Result<(ndarray_npy::npy::header::Header, u64)> {
    let bad = |msg: String| Error::format(path, format!("not a valid .npy file: {msg}"));
    let mut prefix = [0u8; 12];
    let got = read_up_to(file, &mut prefix).map_err(|e| Error::io(path, e))?;
    if got < 10 || &prefix[..6] != b"\x93NUMPY" {
        return Err(bad("it does not start with the .npy magic string".into()));
    }
    let (len_bytes, header_len) = match prefix[6] {
        1 => (2, usize::from(u16::from_le_bytes([prefix[8], prefix[9]]))),
        2 | 3 if got == 12 => (
            4,
            u32::from_le_bytes([prefix[8], prefix[9], prefix[10], prefix[11]]) as usize,
        ),
        major => {
            return Err(bad(format!(
                "version {major}.{} is not 1, 2 or 3",
                prefix[7]
            )));
        }
    };
    let data_start = (8 + len_bytes + header_len) as u64;
    if data_start > file_len {
        return Err(bad(format!(
            "the header declares {header_len} bytes but the file has {file_len} bytes in all"
        )));
    }
    if header_len > MAX_NPY_HEADER_BYTES {
        return Err(bad(format!(
            "a header of {header_len} bytes; valid: at most {MAX_NPY_HEADER_BYTES}"
        )));
    }
    let mut bytes = prefix[..8 + len_bytes].to_vec();
    bytes.resize(8 + len_bytes + header_len, 0);
    file.seek(std::io::SeekFrom::Start((8 + len_bytes) as u64))
        .and_then(|_| file.read_exact(&mut bytes[8 + len_bytes..]))
        .map_err(|e| Error::io(path, e))?;
    let mut depth = 0usize;
    for &b in &bytes[8 + len_bytes..] {
        match b {
            b'(' | b'[' | b'{' => depth += 1,
            b')' | b']' | b'}' => depth = depth.saturating_sub(1),
            _ => {}
        }
        if depth > MAX_NPY_HEADER_NESTING {
            return Err(bad(format!(
                "the header nests brackets deeper than {MAX_NPY_HEADER_NESTING}"
            )));
        }
    }
    let header = ndarray_npy::npy::header::Header::from_reader(&mut bytes.as_slice())
        .map_err(|e| bad(e.to_string()))?;
    Ok((header, data_start))
}

/// Reads into `buf` until it is full or the reader ends; returns the count.
fn read_up_to(r: &mut impl Read, buf: &mut [u8]) -> std::io::Result<usize> {
    let mut got = 0;
    while got < buf.len() {
        match r.read(&mut buf[got..]) {
            Ok(0) => break,
            Ok(n) => got += n,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(e),
        }
    }
    Ok(got)
}

/// The element types of `.npy` files we read, and their byte order.
#[derive(Debug, Clone, Copy, PartialEq)]
enum NpyDtype {
    F32 { big_endian: bool },
    F64 { big_endian: bool },
    U16 { big_endian: bool },
    U8,
}

impl NpyDtype {
    /// float32, float64, uint16, uint8 in either byte order (`=` is the
    /// machine's), or `None` for any other descriptor.
    fn parse(descr: &str) -> Option<Self> {
        let d = descr.trim_matches(|c| c == '\'' || c == '"');
        let (order, kind) = d.split_at_checked(1)?;
        let big_endian = match order {
            "<" => false,
            ">" => true,
            "=" => cfg!(target_endian = "big"),
            "|" => return (kind == "u1").then_some(NpyDtype::U8),
            _ => return None,
        };
        match kind {
            "f4" => Some(NpyDtype::F32 { big_endian }),
            "f8" => Some(NpyDtype::F64 { big_endian }),
            "u2" => Some(NpyDtype::U16 { big_endian }),
            "u1" => Some(NpyDtype::U8),
            _ => None,
        }
    }

    /// Bytes per element.
    fn size(self) -> usize {
        match self {
            NpyDtype::F32 { .. } => 4,
            NpyDtype::F64 { .. } => 8,
            NpyDtype::U16 { .. } => 2,
            NpyDtype::U8 => 1,
        }
    }

    /// Whether the elements are f32 in the machine's byte order: their
    /// bytes are the values, read with no conversion.
    fn is_native_f32(self) -> bool {
        self == NpyDtype::F32 {
            big_endian: cfg!(target_endian = "big"),
        }
    }

    /// Converts the raw elements in `bytes` into `out` (as many as `out`
    /// holds): float64 rounded to the nearest f32, the integers exactly.
    fn convert(self, bytes: &[u8], out: &mut [f32]) {
        fn each<const N: usize>(bytes: &[u8], out: &mut [f32], f: impl Fn([u8; N]) -> f32) {
            for (o, b) in out.iter_mut().zip(bytes.chunks_exact(N)) {
                *o = f(b.try_into().expect("chunks_exact gives N bytes"));
            }
        }
        match self {
            NpyDtype::F32 { big_endian: false } => each(bytes, out, f32::from_le_bytes),
            NpyDtype::F32 { big_endian: true } => each(bytes, out, f32::from_be_bytes),
            NpyDtype::F64 { big_endian: false } => {
                each(bytes, out, |b| f64::from_le_bytes(b) as f32)
            }
            NpyDtype::F64 { big_endian: true } => {
                each(bytes, out, |b| f64::from_be_bytes(b) as f32)
            }
            NpyDtype::U16 { big_endian: false } => {
                each(bytes, out, |b| f32::from(u16::from_le_bytes(b)))
            }
            NpyDtype::U16 { big_endian: true } => {
                each(bytes, out, |b| f32::from(u16::from_be_bytes(b)))
            }
            NpyDtype::U8 => each(bytes, out, |[b]: [u8; 1]| f32::from(b)),
        }
    }
}

/// An open `.npy` file whose header has been read and checked against the
/// file and the memory limit: what [`read_npy_values`] reads from.
struct NpyFile {
    file: File,
    dtype: NpyDtype,
    shape: Vec<usize>,
    fortran: bool,
    data_start: u64,
}

/// Opens a `.npy` file and checks its header (see [`read_npy_f32`]).
fn open_npy(path: &Path) -> Result<NpyFile> {
    let mut file = File::open(path).map_err(|e| Error::io(path, e))?;
    let file_len = file.metadata().map_err(|e| Error::io(path, e))?.len();
    let (header, data_start) = read_npy_header(path, &mut file, file_len)?;
    let descr = header.type_descriptor.to_string();
    let dtype = NpyDtype::parse(&descr).ok_or_else(|| {
        Error::format(
            path,
            format!("dtype {descr} is not supported; valid: float32, float64, uint16, uint8"),
        )
    })?;
    let item = dtype.size();
    let shape = header.shape;
    let shape_text = shape_text(&shape);
    // ndarray needs the product of the non-zero axis lengths, in bytes, to
    // fit in an isize even where a zero axis makes the array empty.
    let nonzero: Vec<usize> = shape.iter().copied().filter(|&d| d != 0).collect();
    if crate::limits::array_bytes(&nonzero, 4.max(item)).is_none_or(|b| b > isize::MAX as u128) {
        return Err(Error::format(
            path,
            format!(
                "the header declares shape {shape_text}, which no array can have (its axis lengths multiply past the address space)"
            ),
        ));
    }
    let data_bytes = crate::limits::array_bytes(&shape, item);
    let in_file = u128::from(file_len - data_start);
    if data_bytes.is_none_or(|b| b > in_file) {
        return Err(Error::format(
            path,
            format!(
                "the header declares shape {shape_text} of {descr}, {} of data, but the file holds {} after its header (truncated or not a .npy file)",
                data_bytes.map_or_else(
                    || "more than 2^128 bytes".into(),
                    crate::limits::format_size
                ),
                crate::limits::format_size(in_file)
            ),
        ));
    }
    // The f32 array, and a copy where a Fortran-order array is made C
    // order (other types are converted a block at a time, in place).
    let fortran = header.layout.is_fortran();
    let f32_bytes = crate::limits::array_bytes(&shape, 4);
    let copies = 1 + u128::from(fortran);
    let needed = f32_bytes.and_then(|b| b.checked_mul(copies));
    crate::limits::check_memory(
        format!("{}: an array of shape {shape_text}", path.display()),
        needed,
    )?;
    Ok(NpyFile {
        file,
        dtype,
        shape,
        fortran,
        data_start,
    })
}

fn shape_text(shape: &[usize]) -> String {
    format!(
        "({})",
        shape
            .iter()
            .map(usize::to_string)
            .collect::<Vec<_>>()
            .join(", ")
    )
}

/// A check of a block of values: the index of the first bad one, if any.
pub(crate) type BlockCheck = dyn Fn(&[f32]) -> Option<usize> + Sync;

/// Elements per block that [`read_npy_values`] reads, converts and checks
/// while it is in the core's cache (256 KiB of f32).
const NPY_BLOCK: usize = 1 << 16;

/// Fills `buf` from `file` at `offset`.
#[cfg(unix)]
fn read_exact_at(file: &File, buf: &mut [u8], offset: u64) -> std::io::Result<()> {
    std::os::unix::fs::FileExt::read_exact_at(file, buf, offset)
}

/// Fills `buf` from `file` at `offset`.
#[cfg(windows)]
fn read_exact_at(file: &File, mut buf: &mut [u8], mut offset: u64) -> std::io::Result<()> {
    while !buf.is_empty() {
        match std::os::windows::fs::FileExt::seek_read(file, buf, offset) {
            Ok(0) => return Err(std::io::ErrorKind::UnexpectedEof.into()),
            Ok(n) => {
                buf = &mut buf[n..];
                offset += n as u64;
            }
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(e),
        }
    }
    Ok(())
}

/// The bytes of `values`, to read into.
fn f32_bytes_mut(values: &mut [f32]) -> &mut [u8] {
    let len = std::mem::size_of_val(values);
    // SAFETY: the bytes are those of `values` (same pointer, `len` bytes,
    // borrowed mutably for as long as `values` is); u8 has alignment 1; an
    // f32 has no padding and every bit pattern is a valid f32, so whatever
    // is written to the bytes leaves valid values.
    unsafe { std::slice::from_raw_parts_mut(values.as_mut_ptr().cast::<u8>(), len) }
}

/// Reads the data of an opened `.npy` straight into the f32 array's own
/// buffer, blocks in parallel, each converted from the file's type (f32 in
/// the machine's byte order is read as it is) and
/// handed to `check` (which returns the index of a bad value in the
/// block, if any) while it is in cache. Returns the array in C order and
/// the C-order index of the first value `check` refused. A Fortran-order
/// file is made C order after reading (one copy) and is not checked here.
fn read_npy_values(
    path: &Path,
    npy: NpyFile,
    check: Option<&BlockCheck>,
) -> Result<(ArrayD<f32>, Option<usize>)> {
    use ndarray::ShapeBuilder;
    use rayon::prelude::*;
    let n: usize = npy.shape.iter().product();
    let item = npy.dtype.size();
    let check = if npy.fortran { None } else { check };
    let mut values = vec![0.0f32; n];
    let bad = values
        .par_chunks_mut(NPY_BLOCK)
        .enumerate()
        .map_init(Vec::new, |bytes: &mut Vec<u8>, (b, out)| {
            let offset = npy.data_start + (b * NPY_BLOCK * item) as u64;
            if npy.dtype.is_native_f32() {
                // no conversion: the file's bytes go straight into the array
                read_exact_at(&npy.file, f32_bytes_mut(out), offset)
                    .map_err(|e| Error::io(path, e))?;
            } else {
                bytes.resize(out.len() * item, 0);
                read_exact_at(&npy.file, bytes, offset).map_err(|e| Error::io(path, e))?;
                npy.dtype.convert(bytes, out);
            }
            Ok(check.and_then(|c| c(out)).map(|i| b * NPY_BLOCK + i))
        })
        .collect::<Result<Vec<Option<usize>>>>()?
        .into_iter()
        .flatten()
        .next();
    let shape = ndarray::IxDyn(&npy.shape);
    let bad_shape = |e: ndarray::ShapeError| Error::format(path, format!("bad .npy data: {e}"));
    let array = if npy.fortran {
        ArrayD::from_shape_vec(shape.f(), values)
            .map_err(bad_shape)?
            .as_standard_layout()
            .into_owned()
    } else {
        ArrayD::from_shape_vec(shape, values).map_err(bad_shape)?
    };
    Ok((array, bad))
}

/// Reads a `.npy` file of any shape whose dtype is float32, float64, uint16
/// or uint8 (either byte order), converting to f32 (float64 is rounded to
/// the nearest f32; the integer types convert exactly). The project's own
/// formats are float32 and uint16; the others are accepted for convenience.
/// C-order data is read straight into the array's buffer, in parallel
/// blocks; Fortran order is made C order (one copy).
///
/// Nothing the header declares is trusted before it is checked: the data it
/// declares must be in the file, and the array (with the copy a Fortran
/// layout needs) must fit in the memory limit ([`crate::limits`]); both are
/// checked before anything of that size is allocated.
pub fn read_npy_f32(path: &Path) -> Result<ArrayD<f32>> {
    let npy = open_npy(path)?;
    Ok(read_npy_values(path, npy, None)?.0)
}

/// The error for an array of `shape` where `D`'s number of dimensions is needed.
fn wrong_dimensions<D: Dimension>(path: &Path, shape: &[usize], what: &str) -> Error {
    Error::format(
        path,
        format!(
            "array has shape {shape:?} ({} dimensions); valid: {} dimensions, {what}",
            shape.len(),
            D::NDIM.map_or("a fixed number of".to_string(), |n| n.to_string()),
        ),
    )
}

/// Reads a `.npy` file as f32 (see [`read_npy_f32`]) and checks that it has
/// `D`'s number of dimensions (before reading the data); `what` names the
/// expected shape for the error message, e.g. `"(rows, cols)"`.
pub fn read_npy_f32_dim<D: Dimension>(path: &Path, what: &str) -> Result<ndarray::Array<f32, D>> {
    Ok(read_npy_checked::<D>(path, what, None)?.0)
}

/// [`read_npy_f32_dim`] that hands each block of values to `check` as it
/// is read (see [`read_npy_values`]); returns the array and the
/// (C-order, flat) index of the first value `check` refused. A
/// Fortran-order file's values are checked after it is made C order.
pub(crate) fn read_npy_checked<D: Dimension>(
    path: &Path,
    what: &str,
    check: Option<&BlockCheck>,
) -> Result<(ndarray::Array<f32, D>, Option<usize>)> {
    let npy = open_npy(path)?;
    if D::NDIM.is_some_and(|n| n != npy.shape.len()) {
        return Err(wrong_dimensions::<D>(path, &npy.shape, what));
    }
    let fortran = npy.fortran;
    let (a, mut bad) = read_npy_values(path, npy, check)?;
    if fortran && let Some(c) = check {
        use rayon::prelude::*;
        bad = a.as_slice().and_then(|v| {
            v.par_chunks(NPY_BLOCK)
                .enumerate()
                .find_map_first(|(b, x)| c(x).map(|i| b * NPY_BLOCK + i))
        });
    }
    let shape = a.shape().to_vec();
    let a = a
        .into_dimensionality::<D>()
        .map_err(|_| wrong_dimensions::<D>(path, &shape, what))?;
    Ok((a, bad))
}

/// The shape of a `.npy` file of `D`'s dimensions, from its header (checked
/// as [`read_npy_f32_dim`] checks it); the values are not read.
pub(crate) fn npy_shape<D: Dimension>(path: &Path, what: &str) -> Result<Vec<usize>> {
    let npy = open_npy(path)?;
    if D::NDIM.is_some_and(|n| n != npy.shape.len()) {
        return Err(wrong_dimensions::<D>(path, &npy.shape, what));
    }
    Ok(npy.shape)
}

/// A `.npy` file whose values can be used where they lie, mapped
/// read-only ([`super::mapped`]) instead of read: f32 in the machine's byte
/// order, C order, aligned. Returns the mapping and the shape, or `None`
/// for any other file (read it with [`read_npy_checked`]). The header is
/// checked as [`read_npy_f32_dim`] checks it; the values are not.
pub(crate) fn map_npy<D: Dimension>(
    path: &Path,
    what: &str,
) -> Result<Option<(super::mapped::MappedF32, Vec<usize>)>> {
    let npy = open_npy(path)?;
    if D::NDIM.is_some_and(|n| n != npy.shape.len()) {
        return Err(wrong_dimensions::<D>(path, &npy.shape, what));
    }
    if npy.fortran || !npy.dtype.is_native_f32() {
        return Ok(None);
    }
    let len: usize = npy.shape.iter().product();
    let map = super::mapped::MappedF32::new(path, &npy.file, npy.data_start, len)?;
    Ok(map.map(|m| (m, npy.shape)))
}

fn write_npy<A, S, D>(path: &Path, array: &ArrayBase<S, D>) -> Result<()>
where
    A: WritableElement,
    S: Data<Elem = A>,
    D: Dimension,
{
    write_atomic(path, |w| {
        array
            .write_npy(w)
            .map_err(|e| Error::format(path, format!("writing .npy: {e}")))
    })
}

/// Writes an f32 array of any dimension as `.npy` (C order), atomically.
/// Also for the CLI's `--variance`, `--chi2` and `--motion-field` outputs
/// (a motion field is `(N - 1, rows, cols, 2)` or as its producer documents).
pub fn write_npy_f32<S: Data<Elem = f32>, D: Dimension>(
    path: &Path,
    array: &ArrayBase<S, D>,
) -> Result<()> {
    write_npy(path, array)
}

/// Writes an f64 array of any dimension as `.npy`, atomically.
pub fn write_npy_f64<S: Data<Elem = f64>, D: Dimension>(
    path: &Path,
    array: &ArrayBase<S, D>,
) -> Result<()> {
    write_npy(path, array)
}

/// Writes a u16 array of any dimension as `.npy` (e.g. `--kept` counts), atomically.
pub fn write_npy_u16<S: Data<Elem = u16>, D: Dimension>(
    path: &Path,
    array: &ArrayBase<S, D>,
) -> Result<()> {
    write_npy(path, array)
}

/// Writes a u8 array of any dimension as `.npy` (e.g. masks), atomically.
pub fn write_npy_u8<S: Data<Elem = u8>, D: Dimension>(
    path: &Path,
    array: &ArrayBase<S, D>,
) -> Result<()> {
    write_npy(path, array)
}

/// Writes an i8 array of any dimension as `.npy` (integer motion vectors,
/// the layout of the paper's `calculateMVFpix` output), atomically.
pub fn write_npy_i8<S: Data<Elem = i8>, D: Dimension>(
    path: &Path,
    array: &ArrayBase<S, D>,
) -> Result<()> {
    write_npy(path, array)
}

// ---------------------------------------------------------------- PNG ----

fn image_err(path: &Path, e: image::ImageError) -> Error {
    match e {
        image::ImageError::IoError(io) => Error::io(path, io),
        other => Error::format(path, other.to_string()),
    }
}

/// A PNG reader whose allocation limit is the memory limit in force.
fn png_reader(path: &Path) -> Result<image::ImageReader<BufReader<File>>> {
    let file = File::open(path).map_err(|e| Error::io(path, e))?;
    let mut reader = image::ImageReader::with_format(BufReader::new(file), image::ImageFormat::Png);
    let mut limits = image::Limits::default();
    limits.max_alloc = Some(crate::limits::max_memory_bytes()?);
    reader.limits(limits);
    Ok(reader)
}

/// The `(width, height)` a PNG declares, from its header alone.
pub(crate) fn png_dimensions(path: &Path) -> Result<(u32, u32)> {
    png_reader(path)?
        .into_dimensions()
        .map_err(|e| image_err(path, e))
}

/// Decodes an 8- or 16-bit grayscale PNG to f32 code values (0..255 or 0..65535).
pub(crate) fn read_png(path: &Path) -> Result<Array2<f32>> {
    let (w, h) = png_dimensions(path)?;
    crate::limits::check_memory(
        format!("{}: a PNG of {w}x{h} pixels", path.display()),
        crate::limits::array_bytes(&[w as usize, h as usize], 2 + 4),
    )?;
    let img = png_reader(path)?.decode().map_err(|e| image_err(path, e))?;
    let (w, h) = (img.width() as usize, img.height() as usize);
    let values: Vec<f32> = match img {
        image::DynamicImage::ImageLuma8(b) => b.into_raw().into_iter().map(f32::from).collect(),
        image::DynamicImage::ImageLuma16(b) => b.into_raw().into_iter().map(f32::from).collect(),
        other => {
            return Err(Error::format(
                path,
                format!(
                    "PNG color type {:?} is not supported; valid: 8- or 16-bit grayscale (one channel)",
                    other.color()
                ),
            ));
        }
    };
    to_array(path, h, w, values)
}

fn to_array(path: &Path, rows: usize, cols: usize, values: Vec<f32>) -> Result<Array2<f32>> {
    Array2::from_shape_vec((rows, cols), values).map_err(|e| {
        Error::format(
            path,
            format!("decoded data does not fill {rows}x{cols} pixels: {e}"),
        )
    })
}

fn write_png_gray<P>(path: &Path, buf: image::ImageBuffer<P, Vec<P::Subpixel>>) -> Result<()>
where
    P: image::Pixel + image::PixelWithColorType,
    [P::Subpixel]: image::EncodableLayout,
{
    write_atomic(path, |w| {
        buf.write_to(w, image::ImageFormat::Png)
            .map_err(|e| image_err(path, e))
    })
}

fn image_dims(path: &Path, rows: usize, cols: usize) -> Result<(u32, u32)> {
    match (u32::try_from(cols), u32::try_from(rows)) {
        (Ok(w), Ok(h)) if w > 0 && h > 0 => Ok((w, h)),
        _ => Err(Error::format(
            path,
            format!("cannot write a {rows}x{cols} image; valid: 1 to 2^32-1 rows and columns"),
        )),
    }
}

/// Writes an 8-bit grayscale PNG (figure panels), atomically.
pub fn write_png8(path: &Path, image: &Array2<u8>) -> Result<()> {
    let (w, h) = image_dims(path, image.nrows(), image.ncols())?;
    let data: Vec<u8> = image.iter().copied().collect();
    let buf = image::GrayImage::from_raw(w, h, data)
        .ok_or_else(|| Error::format(path, "internal: buffer size mismatch"))?;
    write_png_gray(path, buf)
}

/// Converts to 16-bit codes: rounded to nearest, clipped to 0..=65535; NaN
/// becomes 0.
fn to_u16(v: f32) -> u16 {
    if v.is_nan() {
        0
    } else {
        v.round().clamp(0.0, 65535.0) as u16
    }
}

fn write_png16(path: &Path, image: &Array2<f32>) -> Result<()> {
    let (w, h) = image_dims(path, image.nrows(), image.ncols())?;
    let data: Vec<u16> = image.iter().map(|&v| to_u16(v)).collect();
    let buf = image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_raw(w, h, data)
        .ok_or_else(|| Error::format(path, "internal: buffer size mismatch"))?;
    write_png_gray(path, buf)
}

// --------------------------------------------------------------- TIFF ----

fn tiff_err(path: &Path, e: tiff::TiffError) -> Error {
    match e {
        tiff::TiffError::IoError(io) => Error::io(path, io),
        tiff::TiffError::LimitsExceeded => Error::format(
            path,
            "TIFF: a tag or a compressed strip declares more data than the decoder allows \
             (the larger of its defaults and the file's length, within the memory limit)",
        ),
        other => Error::format(path, format!("TIFF: {other}")),
    }
}

/// Decodes every page of a TIFF: 8/16-bit unsigned or 32/64-bit float
/// grayscale, one sample per pixel. Pages may differ in size here; callers
/// that need equal sizes check.
pub(crate) fn read_tiff_pages(path: &Path) -> Result<Vec<Array2<f32>>> {
    let mut pages = Vec::new();
    read_tiff_each(path, usize::MAX, |_, page| {
        pages.push(page);
        Ok(())
    })?;
    Ok(pages)
}

/// Every page of a TIFF stack appended to one buffer as it is decoded (so
/// the stack is never held twice): the frames `(pages, rows, cols)`. Pages
/// of another size than the first are refused, naming the page.
pub(crate) fn read_tiff_stack(path: &Path) -> Result<ndarray::Array3<f32>> {
    let mut values: Vec<f32> = Vec::new();
    let mut first = (0, 0);
    let mut count = 0;
    read_tiff_each(path, usize::MAX, |i, page| {
        if i == 0 {
            first = page.dim();
        } else if page.dim() != first {
            let this = page.dim();
            return Err(Error::format(
                path,
                format!(
                    "page {i} is {}x{} but the first frame is {}x{}; every frame must be the same size",
                    this.0, this.1, first.0, first.1
                ),
            ));
        }
        values.extend_from_slice(page.as_slice().expect("a decoded page is C order"));
        count += 1;
        Ok(())
    })?;
    ndarray::Array3::from_shape_vec((count, first.0, first.1), values)
        .map_err(|e| Error::format(path, format!("cannot stack the frames: {e}")))
}

/// The most pages a TIFF stack may have: the reset read plus
/// [`crate::stack::MAX_CAPTURES`] reads.
const MAX_TIFF_PAGES: usize = crate::stack::MAX_CAPTURES + 1;

/// The limits of a TIFF decoder for a file of `file_len` bytes while it
/// reads tags (IFDs): what a tag's declared count may make it allocate
/// before the tag's data is read is the default's 256 MiB, or the file's
/// length where that is larger (a tag's values are in the file), and never
/// more than the memory limit in force. A page is decoded with
/// [`page_limits`] instead.
fn tag_limits(file_len: u64) -> Result<tiff::decoder::Limits> {
    let mut limits = tiff::decoder::Limits::default();
    let cap = crate::limits::max_memory_bytes()?;
    let within = |default: usize| {
        let bytes = (default as u64).max(file_len).min(cap);
        usize::try_from(bytes).unwrap_or(usize::MAX)
    };
    limits.decoding_buffer_size = within(limits.decoding_buffer_size);
    limits.intermediate_buffer_size = within(limits.intermediate_buffer_size);
    Ok(limits)
}

/// The limits while a page is decoded, once its declared size has been
/// checked against the memory limit: the decoded page may be as large as
/// that limit (a compressed page may be far larger than its file).
fn page_limits(file_len: u64) -> Result<tiff::decoder::Limits> {
    let mut limits = tag_limits(file_len)?;
    limits.decoding_buffer_size =
        usize::try_from(crate::limits::max_memory_bytes()?).unwrap_or(usize::MAX);
    Ok(limits)
}

/// A TIFF decoder for the file at `path`, with [`tag_limits`].
pub(crate) fn tiff_decoder<R: Read + Seek>(
    path: &Path,
    reader: R,
) -> Result<tiff::decoder::Decoder<R>> {
    let file_len = std::fs::metadata(path)
        .map_err(|e| Error::io(path, e))?
        .len();
    Ok(tiff::decoder::Decoder::new(reader)
        .map_err(|e| tiff_err(path, e))?
        .with_limits(tag_limits(file_len)?))
}

/// Decodes the first `max_pages` pages (at least one) of a TIFF. Before each
/// page is decoded, the pages so far and this one (as f32, with room for the
/// page's decoding buffers) are checked against the memory limit.
/// Each page goes to `sink` (with its index) as soon as it is decoded.
fn read_tiff_each(
    path: &Path,
    max_pages: usize,
    mut sink: impl FnMut(usize, Array2<f32>) -> Result<()>,
) -> Result<()> {
    let file = File::open(path).map_err(|e| Error::io(path, e))?;
    let file_len = file.metadata().map_err(|e| Error::io(path, e))?.len();
    let mut dec = tiff_decoder(path, BufReader::new(file))?;
    let mut pages = 0;
    let mut total_px: u128 = 0;
    loop {
        let page = pages;
        let (w, h) = dec.dimensions().map_err(|e| tiff_err(path, e))?;
        total_px += u128::from(w) * u128::from(h);
        crate::limits::check_memory(
            format!(
                "{}: {} TIFF pages up to a page of {w}x{h}",
                path.display(),
                page + 1
            ),
            total_px.checked_mul(8),
        )?;
        dec = dec.with_limits(page_limits(file_len)?);
        sink(page, read_tiff_page(path, page, &mut dec)?)?;
        pages += 1;
        if !dec.more_images() || pages >= max_pages {
            break;
        }
        if pages >= MAX_TIFF_PAGES {
            return Err(Error::format(
                path,
                format!(
                    "more than {MAX_TIFF_PAGES} pages; valid: the reset read plus at most {} captures",
                    crate::stack::MAX_CAPTURES
                ),
            ));
        }
        dec = dec.with_limits(tag_limits(file_len)?);
        dec.next_image().map_err(|e| tiff_err(path, e))?;
    }
    Ok(())
}

fn read_tiff_page<R: Read + Seek>(
    path: &Path,
    page: usize,
    dec: &mut tiff::decoder::Decoder<R>,
) -> Result<Array2<f32>> {
    let (w, h) = dec.dimensions().map_err(|e| tiff_err(path, e))?;
    let color = dec.colortype().map_err(|e| tiff_err(path, e))?;
    let unsupported = |what: String| {
        Error::format(
            path,
            format!(
                "page {page}: {what} is not supported; valid: one-sample grayscale, 8- or 16-bit unsigned or 32/64-bit float"
            ),
        )
    };
    if !matches!(color, tiff::ColorType::Gray(_)) {
        return Err(unsupported(format!("color type {color:?}")));
    }
    let values: Vec<f32> = match dec.read_image().map_err(|e| tiff_err(path, e))? {
        tiff::decoder::DecodingResult::U8(v) => v.into_iter().map(f32::from).collect(),
        tiff::decoder::DecodingResult::U16(v) => v.into_iter().map(f32::from).collect(),
        tiff::decoder::DecodingResult::F32(v) => v,
        tiff::decoder::DecodingResult::F64(v) => v.into_iter().map(|x| x as f32).collect(),
        _ => return Err(unsupported(format!("sample type of {color:?}"))),
    };
    to_array(path, h as usize, w as usize, values)
}

fn write_tiff_f32(path: &Path, image: &Array2<f32>) -> Result<()> {
    let (w, h) = image_dims(path, image.nrows(), image.ncols())?;
    let standard = image.as_standard_layout();
    let data = standard.as_slice().expect("standard layout is contiguous");
    write_atomic(path, |wr| {
        let mut enc = tiff::encoder::TiffEncoder::new(wr).map_err(|e| tiff_err(path, e))?;
        enc.write_image::<tiff::encoder::colortype::Gray32Float>(w, h, data)
            .map_err(|e| tiff_err(path, e))
    })
}

// ---------------------------------------------------------------- EXR ----

fn exr_err(path: &Path, e: exr::error::Error) -> Error {
    match e {
        exr::error::Error::Io(io) => Error::io(path, io),
        other => Error::format(path, format!("EXR: {other}")),
    }
}

/// An EXR layer's channels: `(width, height, [(name, values)])`, values
/// in row order.
pub(crate) type ExrChannels = (usize, usize, Vec<(String, Vec<f32>)>);

/// The channels of an OpenEXR image's first valid layer ([`ExrChannels`]). The header is read first, and every layer
/// and channel it declares (as f32) is checked against the memory limit
/// before any pixel is read.
pub(crate) fn read_exr_channels(path: &Path) -> Result<ExrChannels> {
    use exr::prelude::*;
    let file = File::open(path).map_err(|e| crate::Error::io(path, e))?;
    let meta = exr::meta::MetaData::read_from_buffered(BufReader::new(file), false)
        .map_err(|e| exr_err(path, e))?;
    let mut samples: u128 = 0;
    for header in meta.headers.iter() {
        let size = header.layer_size;
        let channels = header.channels.list.len() as u128;
        samples = samples.saturating_add(
            (size.width() as u128)
                .saturating_mul(size.height() as u128)
                .saturating_mul(channels),
        );
    }
    crate::limits::check_memory(
        format!(
            "{}: an EXR of {} layers",
            path.display(),
            meta.headers.len()
        ),
        samples.checked_mul(8),
    )?;
    let file = File::open(path).map_err(|e| crate::Error::io(path, e))?;
    let img = read()
        .no_deep_data()
        .largest_resolution_level()
        .all_channels()
        .first_valid_layer()
        .all_attributes()
        .from_buffered(BufReader::new(file))
        .map_err(|e| exr_err(path, e))?;
    let layer = img.layer_data;
    let (w, h) = (layer.size.width(), layer.size.height());
    let channels = layer
        .channel_data
        .list
        .iter()
        .map(|c| (c.name.to_string(), c.sample_data.values_as_f32().collect()))
        .collect();
    Ok((w, h, channels))
}

/// Reads an OpenEXR image: the channel named `Y`, or the only channel
/// ([`read_exr_channels`]).
fn read_exr(path: &Path) -> Result<Array2<f32>> {
    let (w, h, mut list) = read_exr_channels(path)?;
    let i = list
        .iter()
        .position(|(n, _)| n == "Y")
        .or(if list.len() == 1 { Some(0) } else { None })
        .ok_or_else(|| {
            let names: Vec<&str> = list.iter().map(|(n, _)| n.as_str()).collect();
            crate::Error::format(
                path,
                format!("EXR channels {names:?}: valid: a channel named \"Y\" or a single channel"),
            )
        })?;
    let values = list.swap_remove(i).1;
    to_array(path, h, w, values)
}

fn write_exr(path: &Path, image: &Array2<f32>) -> Result<()> {
    image_dims(path, image.nrows(), image.ncols())?;
    let data: Vec<f32> = image.iter().copied().collect();
    write_exr_channels(path, image.dim(), vec![("Y", data)])
}

/// Writes an f32 EXR of `(rows, cols)` pixels with the named channels
/// (each row-major, `rows * cols` values; the file lists them sorted by
/// name), atomically.
pub(crate) fn write_exr_channels(
    path: &Path,
    (rows, cols): (usize, usize),
    channels: Vec<(&str, Vec<f32>)>,
) -> Result<()> {
    use exr::prelude::*;
    let channels: Vec<AnyChannel<FlatSamples>> = channels
        .into_iter()
        .map(|(name, data)| AnyChannel::new(name, FlatSamples::F32(data)))
        .collect();
    let layer = Layer::new(
        (cols, rows),
        LayerAttributes::default(),
        // Tiles in increasing order: the crate compresses them in parallel
        // and, with the default unspecified order, writes them as they
        // finish, so the same image gave different bytes from run to run.
        Encoding {
            line_order: LineOrder::Increasing,
            ..Encoding::FAST_LOSSLESS
        },
        AnyChannels::sort(SmallVec::from_vec(channels)),
    );
    let exr_image = Image::from_layer(layer);
    write_atomic(path, |w| {
        exr_image
            .write()
            .to_buffered(w)
            .map_err(|e| exr_err(path, e))
    })
}

// ------------------------------------------------------------ public -----

/// Writes an output image, format by extension:
///
/// - `.exr`: OpenEXR, one f32 channel named `Y`, lossless (RLE) compression in
///   64x64 tiles written in increasing order (the same image, the same bytes);
/// - `.tif` / `.tiff`: TIFF, one f32 sample per pixel (`Gray32Float`);
/// - `.npy`: f32 `(rows, cols)`, C order;
/// - `.png`: 16-bit grayscale, values rounded to nearest and clipped to
///   `0..=65535` (NaN written as 0): lossy for values outside that range or
///   with fractions; use one of the float formats for data.
///
/// Atomic. An unknown extension is an [`Error::Unknown`] listing the valid ones.
pub fn write_image(path: &Path, image: &Array2<f32>) -> Result<()> {
    match extension(path).as_str() {
        "exr" => write_exr(path, image),
        "tif" | "tiff" => write_tiff_f32(path, image),
        "npy" => write_npy_f32(path, image),
        "png" => write_png16(path, image),
        other => Err(Error::Unknown {
            what: "image file extension",
            name: format!(".{other}"),
            valid: OUTPUT_EXTENSIONS.to_string(),
        }),
    }
}

/// Reads an image as f32 `(rows, cols)`, format by extension: `.png` (8/16-bit
/// gray), `.tif`/`.tiff` (first page; 8/16-bit unsigned or 32/64-bit float
/// gray), `.exr` (channel `Y` or the only one), `.npy` (2-D; float32,
/// float64, uint16 or uint8). Integer formats give their code values
/// (0..255, 0..65535), unscaled.
pub fn read_image(path: &Path) -> Result<Array2<f32>> {
    match extension(path).as_str() {
        "png" => read_png(path),
        "tif" | "tiff" => {
            let mut first = None;
            read_tiff_each(path, 1, |_, page| {
                first = Some(page);
                Ok(())
            })?;
            first.ok_or_else(|| Error::format(path, "TIFF: no page"))
        }
        "exr" => read_exr(path),
        "npy" => read_npy_f32_dim::<ndarray::Ix2>(path, "(rows, cols)"),
        other => Err(Error::Unknown {
            what: "image file extension",
            name: format!(".{other}"),
            valid: OUTPUT_EXTENSIONS.to_string(),
        }),
    }
}

/// The white level of [`write_preview`] when none is given: the 99.5th
/// percentile of the finite values (nearest rank, `sorted[round(0.995 (n-1))]`),
/// or 1 when that is not positive (an all-black or empty image).
pub fn preview_white_level(image: ArrayView2<f32>) -> f32 {
    let mut v: Vec<f32> = image.iter().copied().filter(|x| x.is_finite()).collect();
    if v.is_empty() {
        return 1.0;
    }
    let k = ((v.len() - 1) as f64 * 0.995).round() as usize;
    let (_, w, _) = v.select_nth_unstable_by(k, f32::total_cmp);
    if *w > 0.0 { *w } else { 1.0 }
}

/// The sRGB transfer curve (IEC 61966-2-1) applied to a linear value in 0..=1.
fn srgb_encode(linear: f64) -> f64 {
    if linear <= 0.003_130_8 {
        12.92 * linear
    } else {
        1.055 * linear.powf(1.0 / 2.4) - 0.055
    }
}

/// The 8-bit code of `value` in a preview with white level `white`:
/// `round(255 * srgb(clamp(value / white, 0, 1)))`; NaN maps to 0.
pub fn preview_code(value: f32, white: f32) -> u8 {
    if value.is_nan() {
        return 0;
    }
    let lin = (f64::from(value) / f64::from(white)).clamp(0.0, 1.0);
    (255.0 * srgb_encode(lin)).round() as u8
}

/// Writes an 8-bit tone-mapped grayscale PNG preview.
///
/// Mapping: linear scaling so that `white` (default: the 99.5th percentile,
/// [`preview_white_level`]) maps to 1, values below 0 clipped to black and
/// above `white` to white, then the sRGB transfer curve, then
/// `round(255 * v)` ([`preview_code`]). The result displays with about the
/// right brightness on an ordinary sRGB monitor; it is for looking at, not
/// for measuring.
pub fn write_preview(path: &Path, image: &Array2<f32>, white: Option<f32>) -> Result<()> {
    let white = match white {
        Some(w) if w.is_finite() && w > 0.0 => w,
        Some(w) => {
            return Err(Error::param(
                "white",
                format!("{w} (must be a positive, finite value in the image's units)"),
            ));
        }
        None => preview_white_level(image.view()),
    };
    let codes = image.mapv(|v| preview_code(v, white));
    write_png8(path, &codes)
}

/// Writes raw bytes atomically (small text outputs: JSON reports and the like).
pub fn write_bytes(path: &Path, bytes: &[u8]) -> Result<()> {
    write_atomic(path, |w| w.write_all(bytes).map_err(|e| Error::io(path, e)))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The EXR writer's tiles are in increasing order whatever the threads
    /// did (the file's bytes are a function of the image alone), and the
    /// image reads back exactly.
    #[test]
    fn exr_tiles_are_written_in_increasing_order() {
        let dir = tempfile::tempdir().unwrap();
        let image = Array2::from_shape_fn((150, 190), |(r, c)| (r * 7 + c * 13) as f32 * 0.37);
        let p = dir.path().join("x.exr");
        write_image(&p, &image).unwrap();
        let meta = exr::meta::MetaData::read_from_file(&p, false).unwrap();
        assert_eq!(
            meta.headers[0].line_order,
            exr::meta::attribute::LineOrder::Increasing
        );
        assert_eq!(read_image(&p).unwrap(), image);
        let q = dir.path().join("y.exr");
        write_image(&q, &image).unwrap();
        assert_eq!(std::fs::read(&p).unwrap(), std::fs::read(&q).unwrap());
    }
    use crate::io::test_support::files_in;
    use ndarray::{Array3, array};

    fn ramp(rows: usize, cols: usize) -> Array2<f32> {
        Array2::from_shape_fn((rows, cols), |(r, c)| {
            r as f32 * 10.5 + c as f32 * 0.25 - 3.0
        })
    }

    #[test]
    fn float_outputs_round_trip_exactly() {
        let dir = tempfile::tempdir().unwrap();
        let img = ramp(7, 9);
        for name in ["a.exr", "a.tif", "a.tiff", "a.npy", "A.EXR"] {
            let p = dir.path().join(name);
            write_image(&p, &img).unwrap();
            assert_eq!(read_image(&p).unwrap(), img, "{name}");
        }
    }

    #[test]
    fn png_output_is_rounded_and_clipped_16_bit() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("a.png");
        let img = array![[-3.0f32, 0.4, 12.6], [65535.4, 70000.0, f32::NAN]];
        write_image(&p, &img).unwrap();
        assert_eq!(
            read_image(&p).unwrap(),
            array![[0.0f32, 0.0, 13.0], [65535.0, 65535.0, 0.0]]
        );
    }

    #[test]
    fn unknown_extension_lists_valid_ones() {
        let dir = tempfile::tempdir().unwrap();
        let e = write_image(&dir.path().join("a.jpg"), &ramp(2, 2)).unwrap_err();
        assert!(matches!(e, Error::Unknown { .. }), "{e}");
        assert!(
            e.to_string().contains(".exr") && e.to_string().contains(".jpg"),
            "{e}"
        );
        assert!(read_image(&dir.path().join("a.bmp")).is_err());
        assert!(files_in(dir.path()).is_empty());
    }

    #[test]
    fn failed_write_leaves_no_file() {
        let dir = tempfile::tempdir().unwrap();
        let empty = Array2::<f32>::zeros((0, 4));
        for name in ["e.png", "e.tif", "e.exr"] {
            assert!(
                write_image(&dir.path().join(name), &empty).is_err(),
                "{name}"
            );
        }
        let e = write_image(&dir.path().join("missing/dir/x.npy"), &ramp(2, 2)).unwrap_err();
        assert!(matches!(e, Error::Io { .. }), "{e}");
        assert!(
            files_in(dir.path()).is_empty(),
            "{:?}",
            files_in(dir.path())
        );
    }

    #[test]
    fn npy_of_every_accepted_dtype_reads_as_f32() {
        use ndarray_npy::write_npy;
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("x.npy");
        write_npy(&p, &array![[1.5f64, -2.0], [3.0, 4.0]]).unwrap();
        assert_eq!(read_image(&p).unwrap(), array![[1.5f32, -2.0], [3.0, 4.0]]);
        write_npy(&p, &array![[1u16, 65535]]).unwrap();
        assert_eq!(read_image(&p).unwrap(), array![[1.0f32, 65535.0]]);
        write_npy(&p, &array![[7u8, 255]]).unwrap();
        assert_eq!(read_image(&p).unwrap(), array![[7.0f32, 255.0]]);

        write_npy(&p, &array![[1i32, 2]]).unwrap();
        let e = read_image(&p).unwrap_err();
        let msg = e.to_string();
        assert!(matches!(e, Error::Format { .. }), "{e}");
        assert!(
            msg.contains("<i4") && msg.contains("float32, float64, uint16, uint8"),
            "{msg}"
        );

        write_npy(&p, &Array3::<f32>::zeros((2, 3, 4))).unwrap();
        let msg = read_image(&p).unwrap_err().to_string();
        assert!(
            msg.contains("[2, 3, 4]") && msg.contains("(rows, cols)"),
            "{msg}"
        );

        std::fs::write(&p, b"not an npy file").unwrap();
        assert!(matches!(read_image(&p), Err(Error::Format { .. })));
        let e = read_image(&dir.path().join("none.npy")).unwrap_err();
        assert!(
            matches!(e, Error::Io { .. }) && e.to_string().contains("none.npy"),
            "{e}"
        );
    }

    /// An `.npy` header of `dict` (version 1 or 2), then `data` bytes.
    fn npy_with_header(version: u8, dict: &str, data: &[u8]) -> Vec<u8> {
        let prefix = if version == 1 { 10 } else { 12 };
        let pad = (64 - (prefix + dict.len() + 1) % 64) % 64;
        let header = format!("{dict}{}\n", " ".repeat(pad));
        let mut out = b"\x93NUMPY".to_vec();
        out.extend([version, 0]);
        if version == 1 {
            out.extend((header.len() as u16).to_le_bytes());
        } else {
            out.extend((header.len() as u32).to_le_bytes());
        }
        out.extend(header.as_bytes());
        out.extend(data);
        out
    }

    /// The case: a 1 KB file whose header declares 680 GB. Before
    /// the check, reading it aborted the process (`memory allocation of
    /// 680000000000 bytes failed`); now it is an error before anything of
    /// that size is allocated. Also a header length past the file's end, an
    /// overflowing shape and a header nested too deep for its parser.
    #[test]
    fn declared_sizes_are_checked_before_allocating() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("huge.npy");
        let dict = "{'descr': '<f4', 'fortran_order': False, 'shape': (17, 100000, 100000), }";
        std::fs::write(&p, npy_with_header(1, dict, &[0; 900])).unwrap();
        let msg = read_npy_f32(&p).unwrap_err().to_string();
        assert!(
            msg.contains("huge.npy")
                && msg.contains("(17, 100000, 100000)")
                && msg.contains("633.3 GiB")
                && msg.contains("900 bytes"),
            "{msg}"
        );
        assert!(read_image(&p).is_err());

        let dict = "{'descr': '<f8', 'fortran_order': False, 'shape': (18446744073709551615, 18446744073709551615, 18446744073709551615), }";
        std::fs::write(&p, npy_with_header(1, dict, &[0; 64])).unwrap();
        assert!(
            read_npy_f32(&p)
                .unwrap_err()
                .to_string()
                .contains("no array can have")
        );
        // An empty array whose other axes overflow (found by the fuzzer:
        // ndarray-npy panicked on it).
        let dict =
            "{'descr': '<u2', 'fortran_order': True, 'shape': (3, 3, 0, 18446744073709551615), }";
        std::fs::write(&p, npy_with_header(1, dict, &[])).unwrap();
        assert!(
            read_npy_f32(&p)
                .unwrap_err()
                .to_string()
                .contains("no array can have")
        );

        let mut lying = npy_with_header(
            2,
            "{'descr': '<f4', 'fortran_order': False, 'shape': (2,), }",
            &[0; 8],
        );
        lying[8..12].copy_from_slice(&0xffff_fff0u32.to_le_bytes());
        std::fs::write(&p, lying).unwrap();
        let msg = read_npy_f32(&p).unwrap_err().to_string();
        assert!(
            msg.contains("4294967280 bytes") && msg.contains("not a valid .npy"),
            "{msg}"
        );

        let deep = format!(
            "{{'descr': '<f4', 'fortran_order': False, 'shape': {}}}",
            "(".repeat(5000)
        );
        std::fs::write(&p, npy_with_header(1, &deep[..deep.len().min(60000)], &[])).unwrap();
        assert!(read_npy_f32(&p).unwrap_err().to_string().contains("nests"));

        // An honest header reads, in either version.
        let dict = "{'descr': '<f4', 'fortran_order': False, 'shape': (1, 2), }";
        for version in [1, 2] {
            let data: Vec<u8> = [1.5f32, -2.0]
                .iter()
                .flat_map(|v| v.to_le_bytes())
                .collect();
            std::fs::write(&p, npy_with_header(version, dict, &data)).unwrap();
            assert_eq!(read_image(&p).unwrap(), array![[1.5f32, -2.0]]);
        }
    }

    /// A Fortran-order array reads in C order like numpy would give it.
    #[test]
    fn fortran_order_npy_reads_in_c_order() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("f.npy");
        let dict = "{'descr': '<f4', 'fortran_order': True, 'shape': (2, 3), }";
        let data: Vec<u8> = [1f32, 4., 2., 5., 3., 6.]
            .iter()
            .flat_map(|v| v.to_le_bytes())
            .collect();
        std::fs::write(&p, npy_with_header(1, dict, &data)).unwrap();
        assert_eq!(
            read_image(&p).unwrap(),
            array![[1f32, 2., 3.], [4., 5., 6.]]
        );
    }

    #[test]
    fn npy_writers_round_trip() {
        use ndarray_npy::read_npy;
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("k.npy");
        let k = array![[1u16, 2], [3, 65535]];
        write_npy_u16(&p, &k).unwrap();
        assert_eq!(read_npy::<_, Array2<u16>>(&p).unwrap(), k);
        let mv =
            ndarray::Array4::from_shape_fn((2, 3, 4, 2), |(t, r, c, d)| (t + r + c + d) as i8 - 3);
        write_npy_i8(&p, &mv).unwrap();
        assert_eq!(read_npy::<_, ndarray::Array4<i8>>(&p).unwrap(), mv);
        let f = mv.mapv(|v| f32::from(v) * 0.5);
        write_npy_f32(&p, &f.view()).unwrap();
        assert_eq!(read_npy::<_, ndarray::Array4<f32>>(&p).unwrap(), f);
        assert_eq!(files_in(dir.path()), vec!["k.npy"]);
    }

    #[test]
    #[ignore = "needs ../shared/data"]
    fn reads_the_shared_8_bit_images() {
        let data = crate::shared_data::path("data");
        // data/SOURCES.md: 256x256, mean 118.7245, I(1,1) = 156, min 7, max 253.
        let png = read_image(&data.join("cameraman.png")).unwrap();
        let tif = read_image(&data.join("cameraman.tif")).unwrap();
        assert_eq!(png.dim(), (256, 256));
        assert_eq!(png, tif);
        assert_eq!(png[[0, 0]], 156.0);
        let mean = png.iter().map(|&v| f64::from(v)).sum::<f64>() / png.len() as f64;
        assert!((mean - 118.7245).abs() < 1e-4, "{mean}");
        let (min, max) = png
            .iter()
            .fold((f32::MAX, f32::MIN), |(a, b), &v| (a.min(v), b.max(v)));
        assert_eq!((min, max), (7.0, 253.0));
        // A colour PNG is refused with what is valid.
        let e = read_image(&data.join("lena_color_512.png")).unwrap_err();
        assert!(e.to_string().contains("grayscale"), "{e}");
    }

    #[test]
    fn png8_and_preview_mapping() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("p.png");
        let codes = array![[0u8, 1, 128], [200, 254, 255]];
        write_png8(&p, &codes).unwrap();
        assert_eq!(read_image(&p).unwrap(), codes.mapv(f32::from));

        // Given white 100: 0 -> 0, 100 and above -> 255, negative -> 0,
        // 50 -> round(255 * (1.055 * 0.5^(1/2.4) - 0.055)) = 188,
        // 0.1 (linear 0.001, in the linear toe) -> round(255 * 12.92e-3) = 3.
        let img = array![[0.0f32, 100.0, 150.0], [-5.0, 50.0, 0.1]];
        write_preview(&p, &img, Some(100.0)).unwrap();
        assert_eq!(
            read_image(&p).unwrap(),
            array![[0.0f32, 255.0, 255.0], [0.0, 188.0, 3.0]]
        );
        assert!(write_preview(&p, &img, Some(0.0)).is_err());

        // Default white: nearest-rank 99.5th percentile of 0..999 is 994.
        let ramp = Array2::from_shape_fn((10, 100), |(r, c)| (r * 100 + c) as f32);
        assert_eq!(preview_white_level(ramp.view()), 994.0);
        assert_eq!(
            preview_white_level(Array2::<f32>::zeros((3, 3)).view()),
            1.0
        );
        write_preview(&p, &ramp, None).unwrap();
        let back = read_image(&p).unwrap();
        assert_eq!(back[[9, 94]], 255.0);
        assert_eq!(back[[5, 0]], f32::from(preview_code(500.0, 994.0)));
        // 500 / 994 = 0.503 linear -> sRGB 0.7373 -> code 188.
        assert_eq!(back[[5, 0]], 188.0);
    }
}
