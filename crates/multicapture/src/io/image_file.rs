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
use std::io::{BufReader, Cursor, Read, Seek, Write};
use std::path::Path;

use ndarray::{Array2, ArrayBase, ArrayD, ArrayView2, Data, Dimension};
use ndarray_npy::{ReadNpyExt, WritableElement, WriteNpyExt};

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

/// Reads a `.npy` file of any shape whose dtype is float32, float64, uint16
/// or uint8 (either byte order), converting to f32 (float64 is rounded to
/// the nearest f32; the integer types convert exactly). The project's own
/// formats are float32 and uint16; the others are accepted for convenience.
pub fn read_npy_f32(path: &Path) -> Result<ArrayD<f32>> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    let header = ndarray_npy::npy::header::Header::from_reader(&mut bytes.as_slice())
        .map_err(|e| Error::format(path, format!("not a valid .npy file: {e}")))?;
    let descr = header.type_descriptor.to_string();
    let npy_err = |e: ndarray_npy::ReadNpyError| Error::format(path, format!("bad .npy data: {e}"));
    let is_wrong_type =
        |e: &ndarray_npy::ReadNpyError| matches!(e, ndarray_npy::ReadNpyError::WrongDescriptor(_));
    match ArrayD::<f32>::read_npy(Cursor::new(&bytes)) {
        Ok(a) => return Ok(a),
        Err(e) if !is_wrong_type(&e) => return Err(npy_err(e)),
        Err(_) => {}
    }
    match ArrayD::<f64>::read_npy(Cursor::new(&bytes)) {
        Ok(a) => return Ok(a.mapv(|v| v as f32)),
        Err(e) if !is_wrong_type(&e) => return Err(npy_err(e)),
        Err(_) => {}
    }
    match ArrayD::<u16>::read_npy(Cursor::new(&bytes)) {
        Ok(a) => return Ok(a.mapv(f32::from)),
        Err(e) if !is_wrong_type(&e) => return Err(npy_err(e)),
        Err(_) => {}
    }
    match ArrayD::<u8>::read_npy(Cursor::new(&bytes)) {
        Ok(a) => Ok(a.mapv(f32::from)),
        Err(e) if !is_wrong_type(&e) => Err(npy_err(e)),
        Err(_) => Err(Error::format(
            path,
            format!("dtype {descr} is not supported; valid: float32, float64, uint16, uint8"),
        )),
    }
}

/// Reads a `.npy` file as f32 (see [`read_npy_f32`]) and checks that it has
/// `D`'s number of dimensions; `what` names the expected shape for the
/// error message, e.g. `"(rows, cols)"`.
pub fn read_npy_f32_dim<D: Dimension>(path: &Path, what: &str) -> Result<ndarray::Array<f32, D>> {
    let a = read_npy_f32(path)?;
    let shape = a.shape().to_vec();
    a.into_dimensionality::<D>()
        .map(|a| a.as_standard_layout().into_owned())
        .map_err(|_| {
            Error::format(
                path,
                format!(
                    "array has shape {shape:?} ({} dimensions); valid: {} dimensions, {what}",
                    shape.len(),
                    D::NDIM.map_or("a fixed number of".to_string(), |n| n.to_string()),
                ),
            )
        })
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

/// Decodes an 8- or 16-bit grayscale PNG to f32 code values (0..255 or 0..65535).
pub(crate) fn read_png(path: &Path) -> Result<Array2<f32>> {
    let file = File::open(path).map_err(|e| Error::io(path, e))?;
    let img = image::ImageReader::with_format(BufReader::new(file), image::ImageFormat::Png)
        .decode()
        .map_err(|e| image_err(path, e))?;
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
        other => Error::format(path, format!("TIFF: {other}")),
    }
}

/// Decodes every page of a TIFF: 8/16-bit unsigned or 32/64-bit float
/// grayscale, one sample per pixel. Pages may differ in size here; callers
/// that need equal sizes check.
pub(crate) fn read_tiff_pages(path: &Path) -> Result<Vec<Array2<f32>>> {
    read_tiff_up_to(path, usize::MAX)
}

/// Decodes the first `max_pages` pages (at least one) of a TIFF.
fn read_tiff_up_to(path: &Path, max_pages: usize) -> Result<Vec<Array2<f32>>> {
    let file = File::open(path).map_err(|e| Error::io(path, e))?;
    let mut dec =
        tiff::decoder::Decoder::new(BufReader::new(file)).map_err(|e| tiff_err(path, e))?;
    let mut pages = Vec::new();
    loop {
        let page = pages.len();
        pages.push(read_tiff_page(path, page, &mut dec)?);
        if !dec.more_images() || pages.len() >= max_pages {
            break;
        }
        dec.next_image().map_err(|e| tiff_err(path, e))?;
    }
    Ok(pages)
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
    let data: Vec<f32> = image.iter().copied().collect();
    write_atomic(path, |wr| {
        let mut enc = tiff::encoder::TiffEncoder::new(wr).map_err(|e| tiff_err(path, e))?;
        enc.write_image::<tiff::encoder::colortype::Gray32Float>(w, h, &data)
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

/// Reads an OpenEXR image: the channel named `Y`, or the only channel.
fn read_exr(path: &Path) -> Result<Array2<f32>> {
    use exr::prelude::*;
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
    let list = &layer.channel_data.list;
    let channel = list
        .iter()
        .find(|c| c.name == *"Y")
        .or(if list.len() == 1 { list.first() } else { None })
        .ok_or_else(|| {
            let names: Vec<String> = list.iter().map(|c| c.name.to_string()).collect();
            crate::Error::format(
                path,
                format!("EXR channels {names:?}: valid: a channel named \"Y\" or a single channel"),
            )
        })?;
    let values: Vec<f32> = channel.sample_data.values_as_f32().collect();
    to_array(path, h, w, values)
}

fn write_exr(path: &Path, image: &Array2<f32>) -> Result<()> {
    use exr::prelude::*;
    image_dims(path, image.nrows(), image.ncols())?;
    let data: Vec<f32> = image.iter().copied().collect();
    let channel = AnyChannel::new("Y", FlatSamples::F32(data));
    let layer = Layer::new(
        (image.ncols(), image.nrows()),
        LayerAttributes::default(),
        // Tiles in increasing order: the crate compresses them in parallel
        // and, with the default unspecified order, writes them as they
        // finish, so the same image gave different bytes from run to run.
        Encoding {
            line_order: LineOrder::Increasing,
            ..Encoding::FAST_LOSSLESS
        },
        AnyChannels::sort(SmallVec::from_vec(vec![channel])),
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
            let mut pages = read_tiff_up_to(path, 1)?;
            Ok(pages.swap_remove(0))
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
    fn reads_the_shared_8_bit_images() {
        let data = concat!(env!("CARGO_MANIFEST_DIR"), "/../../../shared/data");
        let data = Path::new(data);
        if !data.is_dir() {
            eprintln!("skipping: {} not found", data.display());
            return;
        }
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
