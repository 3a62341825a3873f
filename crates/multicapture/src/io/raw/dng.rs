//! Writing a linear DNG with rawler's DNG writer (the `raw` feature):
//! [`super::write_linear_dng`] says what the file holds.
//!
//! The layout is the one dnglab writes and raw editors expect: IFD 0 holds
//! the camera's identity, colour and an 8-bit sRGB thumbnail
//! (`NewSubFileType` 1); the image is a SubIFD (`NewSubFileType` 0),
//! `PhotometricInterpretation` LinearRaw (34892), 16-bit unsigned samples,
//! uncompressed strips, one `BlackLevel` and `WhiteLevel` per sample.

use std::path::Path;

use ndarray::{ArrayView3, Axis};
use rawler::dng::DNG_VERSION_V1_1;
use rawler::dng::writer::DngWriter;
use rawler::formats::tiff::{
    CompressionMethod, PhotometricInterpretation, Rational, SRational, TiffError,
};
use rawler::tags::{DngTag, ExifTag, TiffCommonTag};

use super::{CameraColour, DngCodes, DngMetadata};
use crate::error::{Error, Result};
use crate::io::atomic::write_atomic;
use crate::io::image_file::{preview_code, preview_white_level};

/// Rows per strip: strips of about 1 MiB.
fn rows_per_strip(cols: usize, channels: usize) -> usize {
    ((1 << 20) / (cols * channels * 2)).max(1)
}

/// A number as a TIFF rational with denominator `d` (nearest numerator).
fn srational(v: f64, d: i32) -> SRational {
    SRational::new((v * f64::from(d)).round() as i32, d)
}

fn rational(v: f64, d: u32) -> Rational {
    Rational::new((v * f64::from(d)).round().max(0.0) as u32, d)
}

/// The 8-bit sRGB thumbnail: each channel divided by the camera's neutral
/// (so that gray looks gray), then the preview mapping of
/// [`preview_code`] (the 99.5th percentile to white).
fn thumbnail(image: ArrayView3<f32>, neutral: [f64; 3]) -> image::DynamicImage {
    let (rows, cols, ch) = image.dim();
    let mut balanced = image.to_owned();
    if ch == 3 {
        for (c, n) in neutral.iter().enumerate() {
            let f = (1.0 / n) as f32;
            balanced.index_axis_mut(Axis(2), c).mapv_inplace(|v| v * f);
        }
    }
    let flat = balanced
        .view()
        .into_shape_with_order((balanced.len(), 1))
        .expect("contiguous");
    let white = preview_white_level(flat);
    let codes: Vec<u8> = balanced
        .outer_iter()
        .flat_map(|row| {
            row.outer_iter()
                .flat_map(|px| (0..3).map(move |c| px[c.min(ch - 1)]))
                .collect::<Vec<f32>>()
        })
        .map(|v| preview_code(v, white))
        .collect();
    let rgb = image::RgbImage::from_raw(cols as u32, rows as u32, codes).expect("rows x cols x 3");
    image::DynamicImage::ImageRgb8(rgb)
}

/// The image's codes, row major, channels interleaved.
fn codes(image: ArrayView3<f32>) -> (Vec<u16>, DngCodes) {
    let (lo, hi) = image
        .iter()
        .filter(|v| v.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &v| {
            (lo.min(f64::from(v)), hi.max(f64::from(v)))
        });
    let q = DngCodes::for_range(lo, hi);
    (image.iter().map(|&v| q.code(v)).collect(), q)
}

/// The root IFD's colour tags: matrices, illuminants, neutral.
fn colour_tags(dng: &mut DngWriter<impl std::io::Write + std::io::Seek>, colour: &CameraColour) {
    let root = dng.root_ifd_mut();
    let slots = [
        (DngTag::ColorMatrix1, DngTag::CalibrationIlluminant1),
        (DngTag::ColorMatrix2, DngTag::CalibrationIlluminant2),
    ];
    for ((matrix_tag, illuminant_tag), (illuminant, m)) in slots.iter().zip(&colour.matrices) {
        let m: Vec<SRational> = m.iter().map(|&v| srational(v, 10_000)).collect();
        root.add_tag(*matrix_tag, &m[..]);
        root.add_tag(*illuminant_tag, *illuminant);
    }
    let neutral: Vec<Rational> = colour
        .as_shot_neutral
        .iter()
        .map(|&v| rational(v, 1_000_000))
        .collect();
    root.add_tag(DngTag::AsShotNeutral, &neutral[..]);
}

/// Writes the DNG ([`super::write_linear_dng`], whose checks have passed).
pub(super) fn write(path: &Path, image: ArrayView3<f32>, meta: &DngMetadata) -> Result<DngCodes> {
    let (rows, cols, ch) = image.dim();
    let (data, q) = codes(image);
    let dng_err = |e: TiffError| Error::format(path, format!("DNG writer (rawler 0.8): {e}"));
    let make = if meta.make.is_empty() {
        "multicapture"
    } else {
        meta.make.as_str()
    };
    let model = if meta.model.is_empty() {
        "reconstruction"
    } else {
        meta.model.as_str()
    };
    let neutral = meta.colour.as_ref().map_or([1.0; 3], |c| c.as_shot_neutral);
    let thumb = thumbnail(image, neutral);
    write_atomic(path, |file| {
        let mut dng = DngWriter::new(file, DNG_VERSION_V1_1).map_err(dng_err)?;
        let per_strip = rows_per_strip(cols, ch) * cols * ch;
        let mut offsets = Vec::new();
        let mut sizes = Vec::new();
        for strip in data.chunks(per_strip) {
            offsets.push(dng.dng.write_data_u16_le(strip).map_err(dng_err)?);
            sizes.push((strip.len() * 2) as u32);
        }
        let mut raw = dng.subframe(0);
        let ifd = raw.ifd_mut();
        ifd.add_tag(TiffCommonTag::ImageWidth, cols as u32);
        ifd.add_tag(TiffCommonTag::ImageLength, rows as u32);
        ifd.add_tag(TiffCommonTag::BitsPerSample, &vec![16u16; ch]);
        ifd.add_tag(TiffCommonTag::SampleFormat, &vec![1u16; ch]);
        ifd.add_tag(TiffCommonTag::Compression, CompressionMethod::None);
        ifd.add_tag(
            TiffCommonTag::PhotometricInt,
            PhotometricInterpretation::LinearRaw,
        );
        ifd.add_tag(TiffCommonTag::SamplesPerPixel, ch as u16);
        ifd.add_tag(ExifTag::PlanarConfiguration, 1u16);
        ifd.add_tag(
            TiffCommonTag::RowsPerStrip,
            rows_per_strip(cols, ch).min(rows) as u32,
        );
        ifd.add_tag(TiffCommonTag::StripOffsets, &offsets);
        ifd.add_tag(TiffCommonTag::StripByteCounts, &sizes);
        ifd.add_tag(DngTag::BlackLevelRepeatDim, [1u16, 1]);
        ifd.add_tag(DngTag::BlackLevel, &vec![q.black_code; ch]);
        ifd.add_tag(DngTag::WhiteLevel, &vec![q.white_code; ch]);
        ifd.add_tag(DngTag::DefaultCropOrigin, [0u16, 0]);
        ifd.add_tag(DngTag::DefaultCropSize, [cols as u32, rows as u32]);
        raw.finalize().map_err(dng_err)?;
        dng.thumbnail(&thumb).map_err(dng_err)?;
        let root = dng.root_ifd_mut();
        root.add_tag(TiffCommonTag::Make, make);
        root.add_tag(TiffCommonTag::Model, model);
        root.add_tag(
            DngTag::UniqueCameraModel,
            format!("{make} {model}").as_str(),
        );
        root.add_tag(
            TiffCommonTag::Software,
            concat!("multicapture ", env!("CARGO_PKG_VERSION")),
        );
        root.add_tag(TiffCommonTag::Orientation, 1u16);
        // what the codes mean, for any reader
        let scale = format!("value = (code - {}) x {:e}", q.black_code, q.value_per_code);
        let description = if meta.description.is_empty() {
            scale
        } else {
            format!("{}; {scale}", meta.description)
        };
        root.add_tag(ExifTag::ImageDescription, description.as_str());
        if ch == 3
            && let Some(colour) = &meta.colour
        {
            colour_tags(&mut dng, colour);
        }
        let exif = dng.exif_ifd_mut();
        if let Some(t) = meta.exposure_s.filter(|t| t.is_finite() && *t > 0.0) {
            // a rational with a denominator that keeps 6 significant digits
            let d = 10f64.powi((6.0 - t.log10().ceil()).clamp(0.0, 9.0) as i32);
            exif.add_tag(ExifTag::ExposureTime, rational(t, d as u32));
        }
        if let Some(iso) = meta.iso {
            exif.add_tag(ExifTag::ISOSpeedRatings, iso.min(65535) as u16);
        }
        dng.close().map_err(dng_err)
    })?;
    Ok(q)
}
