//! Stage 4 of [`crate::colour`]: RGB images in and out, and the colour
//! truth beside a stack.
//!
//! - [`write_rgb`]: `.exr` (f32 channels `R`, `G`, `B`, lossless, tiles in
//!   increasing order), `.tif`/`.tiff` (three f32 samples per pixel,
//!   `RGB32Float`), `.npy` (f32 `(rows, cols, 3)`), `.png` (an 8-bit sRGB
//!   preview, [`write_rgb_preview`]); atomic ([`crate::io::atomic`]).
//! - [`read_rgb`]: `.npy` `(rows, cols, 3)` and `.exr` with channels `R`,
//!   `G`, `B` (what `evaluate` scores).
//! - [`write_truth_rgb`], [`read_truth_rgb`]: `NAME.truth_rgb.npy`, named in
//!   the sidecar's `truth.colour.image`.

use std::path::{Path, PathBuf};

use ndarray::{Array3, ArrayView3, Axis, Ix3};

use crate::error::{Error, Result};
use crate::io::atomic::write_atomic;
use crate::io::image_file::{
    extension, preview_code, preview_white_level, read_npy_f32_dim, write_exr_channels,
    write_npy_f32,
};

/// Output extensions of [`write_rgb`].
const RGB_EXTENSIONS: &str = ".exr, .tif, .tiff, .npy, .png (preview)";

/// `(width, height)` of a `(rows, cols, 3)` image, refusing an empty one or
/// one of another shape.
fn rgb_dims(path: &Path, image: &ArrayView3<f32>) -> Result<(u32, u32)> {
    let (rows, cols, ch) = image.dim();
    match (u32::try_from(cols), u32::try_from(rows)) {
        (Ok(w), Ok(h)) if w > 0 && h > 0 && ch == 3 => Ok((w, h)),
        _ => Err(Error::format(
            path,
            format!(
                "an RGB image of shape ({rows}, {cols}, {ch}); valid: (rows, cols, 3), rows and cols from 1 to 2^32 - 1"
            ),
        )),
    }
}

/// Writes a linear RGB image `(rows, cols, 3)` by extension (see the module
/// docs). `.png` is the sRGB preview with no white balance.
pub fn write_rgb(path: &Path, image: ArrayView3<f32>) -> Result<()> {
    rgb_dims(path, &image)?;
    match extension(path).as_str() {
        "exr" => write_rgb_exr(path, image),
        "tif" | "tiff" => write_rgb_tiff(path, image),
        "npy" => write_npy_f32(path, &image.as_standard_layout()),
        "png" => write_rgb_preview(path, image, [1.0; 3]),
        other => Err(Error::Unknown {
            what: "colour image file extension",
            name: format!(".{other}"),
            valid: RGB_EXTENSIONS.to_string(),
        }),
    }
}

fn write_rgb_tiff(path: &Path, image: ArrayView3<f32>) -> Result<()> {
    let (w, h) = rgb_dims(path, &image)?;
    let data: Vec<f32> = image.iter().copied().collect();
    write_atomic(path, |wr| {
        let err = |e: tiff::TiffError| Error::format(path, format!("TIFF: {e}"));
        let mut enc = tiff::encoder::TiffEncoder::new(wr).map_err(err)?;
        enc.write_image::<tiff::encoder::colortype::RGB32Float>(w, h, &data)
            .map_err(err)
    })
}

fn write_rgb_exr(path: &Path, image: ArrayView3<f32>) -> Result<()> {
    let (rows, cols, _) = image.dim();
    let channels = super::CHANNELS
        .iter()
        .enumerate()
        .map(|(ch, name)| {
            (
                *name,
                image.index_axis(Axis(2), ch).iter().copied().collect(),
            )
        })
        .collect();
    write_exr_channels(path, (rows, cols), channels)
}

/// The white level of a preview: [`preview_white_level`] of all channels
/// after the white balance.
fn rgb_white(image: &Array3<f32>) -> f32 {
    preview_white_level(
        image
            .view()
            .into_shape_with_order((image.len(), 1))
            .expect("contiguous"),
    )
}

/// Writes an 8-bit sRGB preview PNG of a linear RGB image: each channel
/// times its `white_balance` factor, then the grayscale preview's mapping
/// ([`preview_code`]: the 99.5th percentile of all channels to white, the
/// sRGB curve). For looking at, not for measuring.
pub fn write_rgb_preview(
    path: &Path,
    image: ArrayView3<f32>,
    white_balance: [f32; 3],
) -> Result<()> {
    let (w, h) = rgb_dims(path, &image)?;
    let mut balanced = image.to_owned();
    for (ch, f) in white_balance.iter().enumerate() {
        balanced.index_axis_mut(Axis(2), ch).mapv_inplace(|v| v * f);
    }
    let white = rgb_white(&balanced);
    let codes: Vec<u8> = balanced.iter().map(|&v| preview_code(v, white)).collect();
    let buf = image::RgbImage::from_raw(w, h, codes)
        .ok_or_else(|| Error::format(path, "preview buffer size"))?;
    write_atomic(path, |wr| {
        buf.write_to(wr, image::ImageFormat::Png)
            .map_err(|e| Error::format(path, e.to_string()))
    })
}

/// The white balance of a preview: for a simulated colour stack, each
/// channel's electrons per level relative to green's (the sidecar's
/// `truth.colour`), inverted, so that a gray scene looks gray; else none.
pub fn preview_balance(meta: &crate::StackMeta) -> [f32; 3] {
    match meta.truth.as_ref().and_then(|t| t.colour.as_ref()) {
        Some(c) => {
            let e = c.electrons_per_level_per_capture;
            e.map(|v| (e[1] / v) as f32)
        }
        None => [1.0; 3],
    }
}

/// Reads an RGB image `(rows, cols, 3)`: `.npy` of that shape, or `.exr`
/// with channels `R`, `G` and `B`.
pub fn read_rgb(path: &Path) -> Result<Array3<f32>> {
    match extension(path).as_str() {
        "npy" => {
            let a = read_npy_f32_dim::<Ix3>(path, "(rows, cols, 3)")?;
            if a.dim().2 != 3 {
                return Err(Error::format(
                    path,
                    format!("shape {:?}; valid: (rows, cols, 3)", a.shape()),
                ));
            }
            Ok(a)
        }
        "exr" => read_rgb_exr(path),
        other => Err(Error::Unknown {
            what: "colour image file extension to read",
            name: format!(".{other}"),
            valid: ".npy (rows, cols, 3), .exr (channels R, G, B)".to_string(),
        }),
    }
}

fn read_rgb_exr(path: &Path) -> Result<Array3<f32>> {
    let (w, h, list) = crate::io::image_file::read_exr_channels(path)?;
    let mut out = Array3::<f32>::zeros((h, w, 3));
    for (ch, name) in super::CHANNELS.iter().enumerate() {
        let (_, values) = list.iter().find(|(n, _)| n == name).ok_or_else(|| {
            Error::format(
                path,
                format!("no EXR channel {name}; valid: channels R, G, B"),
            )
        })?;
        if values.len() != w * h {
            return Err(Error::format(
                path,
                format!("channel {name} does not fill {h}x{w} pixels"),
            ));
        }
        for (v, s) in out.index_axis_mut(Axis(2), ch).iter_mut().zip(values) {
            *v = *s;
        }
    }
    Ok(out)
}

/// The file of a stack's colour truth: `NAME.npy` -> `NAME.truth_rgb.npy`.
pub fn truth_rgb_path(stack_path: &Path) -> PathBuf {
    let stem = stack_path
        .file_stem()
        .unwrap_or_default()
        .to_string_lossy()
        .into_owned();
    stack_path.with_file_name(format!("{stem}.truth_rgb.npy"))
}

/// Writes the colour truth `(rows, cols, 3)` beside the stack at
/// `stack_path` ([`truth_rgb_path`]) and returns the file name the
/// sidecar's `truth.colour.image` names. Written (atomically) before the
/// stack and its sidecar, so a sidecar never names a file that is not there.
pub fn write_truth_rgb(stack_path: &Path, truth: &Array3<f32>) -> Result<String> {
    let p = truth_rgb_path(stack_path);
    write_npy_f32(&p, truth)?;
    Ok(p.file_name()
        .unwrap_or_default()
        .to_string_lossy()
        .into_owned())
}

/// Reads the colour truth a stack's sidecar names, relative to the sidecar
/// (`sidecar`), checked against the frames' size.
pub fn read_truth_rgb(
    sidecar: &Path,
    meta: &crate::StackMeta,
    rows: usize,
    cols: usize,
) -> Result<Array3<f32>> {
    let colour = meta
        .truth
        .as_ref()
        .and_then(|t| t.colour.as_ref())
        .ok_or_else(|| {
            Error::format(
                sidecar,
                "the sidecar has no truth.colour (only simulated colour stacks do)",
            )
        })?;
    let p = sidecar
        .parent()
        .unwrap_or_else(|| Path::new(""))
        .join(&colour.image);
    let img = read_rgb(&p)?;
    if img.dim() != (rows, cols, 3) {
        return Err(Error::format(
            &p,
            format!(
                "shape {:?}; the stack needs ({rows}, {cols}, 3)",
                img.shape()
            ),
        ));
    }
    Ok(img)
}
