//! Decoding with rawler (the `raw` feature): one file's description and
//! pixels, and a burst's stack ([`super`] says what comes from where).

use std::path::{Path, PathBuf};

use ndarray::{Array3, ArrayViewMut2, Axis};
use rawler::RawImage;
use rawler::decoders::{Decoder, RawDecodeParams, WellKnownIFD};
use rawler::formats::tiff::Value;
use rawler::rawimage::{RawImageData, RawPhotometricInterpretation};
use rawler::rawsource::RawSource;
use rawler::tags::DngTag;
use rayon::prelude::*;
use serde_json::{Map, Value as Json};

use super::{CameraColour, NoiseNumbers, NoiseProfile, RawFrameInfo, RawLayout, RawStackInfo};
use crate::colour::Cfa;
use crate::error::{Error, Result};
use crate::io::stack_file::{CALIBRATED_FIELDS, LoadedStack, parse_sidecar_partial};
use crate::stack::{CaptureStack, FORMAT_NAME, FORMAT_VERSION};

/// The decoder's error for `path`, as a format error.
fn decoder_error(path: &Path, e: impl std::fmt::Display) -> Error {
    Error::format(
        path,
        format!("the raw decoder (rawler 0.8) cannot read it: {e}"),
    )
}

/// Decodes `path`; with `dummy` only the metadata, not the pixels. The
/// decoder panics on some inputs it does not handle (rawler 0.8 stops at a
/// `todo!()` on a raw IFD whose photometric interpretation is not CFA,
/// linear raw or black-is-zero); a panic is caught and is the file's
/// format error, so that a bad file never ends the process.
fn decode(path: &Path, dummy: bool) -> Result<(RawImage, RawFrameInfo)> {
    std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        decode_unguarded(path, dummy)
    }))
    .unwrap_or_else(|panic| {
        let why = panic
            .downcast_ref::<&str>()
            .map(|s| s.to_string())
            .or_else(|| panic.downcast_ref::<String>().cloned())
            .unwrap_or_else(|| "an internal error".into());
        Err(decoder_error(path, format!("the decoder failed ({why})")))
    })
}

/// [`decode`] without its guard against the decoder's panics.
fn decode_unguarded(path: &Path, dummy: bool) -> Result<(RawImage, RawFrameInfo)> {
    let source = RawSource::new(path).map_err(|e| Error::io(path, e))?;
    let decoder = rawler::get_decoder(&source).map_err(|e| decoder_error(path, e))?;
    let params = RawDecodeParams::default();
    let image = decoder
        .raw_image(&source, &params, dummy)
        .map_err(|e| decoder_error(path, e))?;
    let exif = decoder
        .raw_metadata(&source, &params)
        .map(|m| m.exif)
        .unwrap_or_default();
    let noise = noise_profile_tag(decoder.as_ref());
    let info = frame_info(path, &image, &exif, noise)?;
    Ok((image, info))
}

/// What `path` holds, without its pixels.
pub(super) fn describe(path: &Path) -> Result<RawFrameInfo> {
    decode(path, true).map(|(_, info)| info)
}

/// A DNG's `NoiseProfile` (S, O pairs, one per plane or one for all), if any.
fn noise_profile_tag(decoder: &dyn Decoder) -> Option<Vec<f64>> {
    let ifd = decoder.ifd(WellKnownIFD::VirtualDngRawTags).ok()??;
    match &ifd.get_entry(DngTag::NoiseProfile)?.value {
        Value::Double(v) => Some(v.clone()),
        _ => None,
    }
}

/// The DNG noise model `var(x) = S x + O` of the signal `x` normalised to
/// the white level (0 at black, 1 at white), in electrons: Poisson charge
/// and Gaussian read noise give `var(DV) = DV / g + (sigma / g)^2`, so with
/// `DV = x (white - black)`, `g = 1 / (S (white - black))` and `sigma =
/// sqrt(O) / S`. Several planes' (S, O) are averaged.
fn noise_from_profile(values: &[f64], range_dv: f64) -> Option<NoiseProfile> {
    if values.len() < 2 || values.len() % 2 != 0 || range_dv <= 0.0 {
        return None;
    }
    let planes = (values.len() / 2) as f64;
    let s = values.iter().step_by(2).sum::<f64>() / planes;
    let o = values.iter().skip(1).step_by(2).sum::<f64>() / planes;
    let gain = 1.0 / (s * range_dv);
    let read = o.sqrt() / s;
    (s > 0.0 && o >= 0.0 && gain.is_finite() && read.is_finite()).then_some(NoiseProfile {
        gain_e_per_dv: gain,
        read_noise_e: read,
    })
}

/// The layout of `image`'s pixels, seen from the active area's origin
/// `(row, col)`.
fn layout(image: &RawImage, origin: (usize, usize)) -> RawLayout {
    match &image.photometric {
        RawPhotometricInterpretation::LinearRaw => RawLayout::LinearRaw { samples: image.cpp },
        _ if image.cpp != 1 => RawLayout::LinearRaw { samples: image.cpp },
        RawPhotometricInterpretation::BlackIsZero => RawLayout::Monochrome,
        RawPhotometricInterpretation::Cfa(config) => {
            let cfa = &config.cfa;
            let (oy, ox) = origin;
            let colour = |r: usize, c: usize| match cfa.color_at(oy + r, ox + c) {
                0 => 'R',
                1 => 'G',
                2 => 'B',
                3 => 'C',
                4 => 'M',
                5 => 'Y',
                _ => 'E',
            };
            let (h, w) = (cfa.height.max(1), cfa.width.max(1));
            let pattern: String = (0..h)
                .flat_map(|r| (0..w).map(move |c| (r, c)))
                .map(|(r, c)| colour(r, c))
                .collect();
            let period_two =
                (0..h.max(2)).all(|r| (0..w.max(2)).all(|c| colour(r, c) == colour(r % 2, c % 2)));
            let block: String = [(0, 0), (0, 1), (1, 0), (1, 1)]
                .map(|(r, c)| colour(r, c))
                .iter()
                .collect();
            match block.parse::<Cfa>() {
                Ok(bayer) if period_two => RawLayout::Bayer(bayer),
                _ => RawLayout::OtherMosaic {
                    pattern,
                    size: (h, w),
                },
            }
        }
    }
}

/// The camera's colour as the decoder knows it: its XYZ to camera matrices
/// (3 colours; by illuminant code, for the same order every run) and the
/// as-shot white balance as a neutral (none where the file gives none).
fn camera_colour(image: &RawImage) -> Option<CameraColour> {
    let mut matrices: Vec<(u16, [f64; 9])> = image
        .color_matrix
        .iter()
        .filter(|(_, m)| m.len() >= 9 && m.iter().all(|v| v.is_finite()))
        .map(|(&illuminant, m)| {
            (
                u16::from(illuminant),
                std::array::from_fn(|k| f64::from(m[k])),
            )
        })
        .collect();
    matrices.sort_by_key(|&(illuminant, _)| illuminant);
    if matrices.is_empty() {
        return None;
    }
    let wb = image.wb_coeffs.map(f64::from);
    let as_shot_neutral = if wb[..3].iter().all(|&w| w.is_finite() && w > 0.0) {
        [wb[1] / wb[0], 1.0, wb[1] / wb[2]]
    } else {
        [1.0; 3]
    };
    Some(CameraColour {
        matrices,
        as_shot_neutral,
    })
}

/// The description of a decoded file.
fn frame_info(
    path: &Path,
    image: &RawImage,
    exif: &rawler::exif::Exif,
    noise: Option<Vec<f64>>,
) -> Result<RawFrameInfo> {
    let (offset, rows, cols) = match &image.active_area {
        Some(a) => ((a.p.y, a.p.x), a.d.h, a.d.w),
        None => ((0, 0), image.height, image.width),
    };
    if rows == 0 || cols == 0 || offset.0 + rows > image.height || offset.1 + cols > image.width {
        return Err(Error::format(
            path,
            format!(
                "the active area ({rows}x{cols} at {offset:?}) is not inside the {}x{} image",
                image.height, image.width
            ),
        ));
    }
    let bl = &image.blacklevel;
    let (bh, bw, cpp) = (bl.height.max(1), bl.width.max(1), bl.cpp.max(1));
    let black_at = |r: usize, c: usize| {
        let at = |s: usize| {
            bl.levels
                .get((((r + offset.0) % bh) * bw + (c + offset.1) % bw) * cpp + s)
                .map_or(0.0, |v| f64::from(v.as_f32()))
        };
        (0..cpp).map(at).fold(0.0, f64::max)
    };
    let black_dv: Vec<f64> = (0..bh)
        .flat_map(|r| (0..bw).map(move |c| (r, c)))
        .map(|(r, c)| black_at(r, c))
        .collect();
    let white_dv = image
        .whitelevel
        .0
        .iter()
        .copied()
        .min()
        .map_or(f64::from(u16::MAX), f64::from);
    let rational =
        |r: &rawler::formats::tiff::Rational| (r.d != 0).then(|| f64::from(r.n) / f64::from(r.d));
    let mut info = RawFrameInfo {
        path: path.to_path_buf(),
        camera: format!("{} {}", image.make.trim(), image.model.trim())
            .trim()
            .to_string(),
        make: image.make.trim().to_string(),
        model: image.model.trim().to_string(),
        colour: camera_colour(image),
        rows,
        cols,
        offset,
        layout: layout(image, offset),
        black_dv,
        black_pattern: (bh, bw),
        white_dv,
        bits_per_sample: image.bps,
        integer: matches!(image.data, RawImageData::Integer(_)),
        exposure_s: exif.exposure_time.as_ref().and_then(rational),
        iso: exif
            .iso_speed
            .or(exif.iso_speed_ratings.map(u32::from))
            .filter(|&i| i > 0),
        taken: exif.date_time_original.clone(),
        noise_profile: None,
    };
    info.noise_profile = noise.and_then(|v| noise_from_profile(&v, info.range_dv()));
    if info.range_dv() <= 0.0 {
        return Err(Error::format(
            path,
            format!(
                "white level {} is not above the black level {}; valid: white > black",
                info.white_dv,
                info.black_max_dv()
            ),
        ));
    }
    Ok(info)
}

/// Writes the active area of `image`, less the black level, into `out`
/// (`info.rows x info.cols`).
fn fill_frame(image: &RawImage, info: &RawFrameInfo, mut out: ArrayViewMut2<f32>) {
    let width = image.width;
    let (oy, ox) = info.offset;
    let (bh, bw) = info.black_pattern;
    let black: Vec<f32> = info.black_dv.iter().map(|&b| b as f32).collect();
    for (r, mut row) in out.axis_iter_mut(Axis(0)).enumerate() {
        let start = (r + oy) * width + ox;
        let black_row = &black[(r % bh) * bw..(r % bh + 1) * bw];
        match &image.data {
            RawImageData::Integer(v) => {
                for (c, (o, &x)) in row.iter_mut().zip(&v[start..start + info.cols]).enumerate() {
                    *o = f32::from(x) - black_row[c % bw];
                }
            }
            RawImageData::Float(v) => {
                for (c, (o, &x)) in row.iter_mut().zip(&v[start..start + info.cols]).enumerate() {
                    *o = x - black_row[c % bw];
                }
            }
        }
    }
}

/// The first difference between two files of one burst, as an error.
fn check_same(first: &RawFrameInfo, other: &RawFrameInfo) -> Result<()> {
    let mismatch = |what: &'static str, found: String, expected: String| {
        Err(Error::BurstMismatch {
            path: other.path.clone(),
            first: first.path.clone(),
            what,
            found,
            expected,
        })
    };
    let size = |i: &RawFrameInfo| format!("{}x{} pixels", i.rows, i.cols);
    let seconds = |t: Option<f64>| t.map_or("not given".to_string(), |t| format!("{t} s"));
    let iso = |i: Option<u32>| i.map_or("not given".to_string(), |i| format!("ISO {i}"));
    if (first.rows, first.cols) != (other.rows, other.cols) {
        return mismatch("size", size(other), size(first));
    }
    if first.layout != other.layout {
        return mismatch("layout", other.layout.to_string(), first.layout.to_string());
    }
    if first.camera != other.camera {
        return mismatch("camera", other.camera.clone(), first.camera.clone());
    }
    if first.integer != other.integer {
        let kind = |i: &RawFrameInfo| if i.integer { "integer" } else { "float" }.to_string();
        return mismatch("sample type", kind(other), kind(first));
    }
    if (first.black_pattern, &first.black_dv) != (other.black_pattern, &other.black_dv) {
        return mismatch(
            "black level",
            format!("{:?}", other.black_dv),
            format!("{:?}", first.black_dv),
        );
    }
    if first.white_dv != other.white_dv {
        return mismatch(
            "white level",
            other.white_dv.to_string(),
            first.white_dv.to_string(),
        );
    }
    let same_time = match (first.exposure_s, other.exposure_s) {
        (Some(a), Some(b)) => (a - b).abs() <= 1e-6 * a.abs().max(b.abs()),
        (a, b) => a == b,
    };
    if !same_time {
        return mismatch(
            "exposure time",
            seconds(other.exposure_s),
            seconds(first.exposure_s),
        );
    }
    if first.iso != other.iso {
        return mismatch("ISO speed", iso(other.iso), iso(first.iso));
    }
    Ok(())
}

/// Sidecar fields that say how the files were read: the user's sidecar
/// may repeat them but not change them.
const FROM_THE_FILES: [&str; 5] = ["mode", "units", "cds_applied", "adc_bits", "cfa"];
/// Sidecar fields a raw input does not read.
const NOT_FOR_RAW: [&str; 2] = ["pixel_maps", "truth"];

/// The sidecar a burst of `first`'s files gives, as JSON (null gain and
/// read noise where the files give none).
fn sidecar_from_files(first: &RawFrameInfo, cfa: Option<Cfa>) -> Map<String, Json> {
    let noise = first.noise_profile;
    let mut m = Map::new();
    m.insert("format".into(), FORMAT_NAME.into());
    m.insert("version".into(), FORMAT_VERSION.into());
    m.insert("mode".into(), "destructive".into());
    m.insert("units".into(), "dv".into());
    m.insert("tau_s".into(), first.exposure_s.into());
    m.insert("read_noise_e".into(), noise.map(|n| n.read_noise_e).into());
    m.insert(
        "gain_e_per_dv".into(),
        noise.map(|n| n.gain_e_per_dv).into(),
    );
    let bits = first.integer.then(|| first.adc_bits());
    m.insert("adc_bits".into(), bits.into());
    m.insert("full_well_e".into(), Json::Null);
    m.insert("cds_applied".into(), true.into());
    m.insert("adc_rounding".into(), "round".into());
    // the top code is the white level only without a black offset
    let clips = bits
        .is_some_and(|b| first.black_max_dv() == 0.0 && first.white_dv == ((1u64 << b) - 1) as f64);
    m.insert("adc_clips".into(), clips.into());
    if let Some(cfa) = cfa {
        m.insert("cfa".into(), cfa.name().into());
    }
    m
}

/// The files' sidecar with the user's (`meta`) laid over it, where the
/// gain and read noise come from, and whether the full well is the white
/// level's (at the gain, or at the placeholder gain 1 while it is unknown).
fn merged_sidecar(
    first: &RawFrameInfo,
    cfa: Option<Cfa>,
    meta: Option<&Path>,
) -> Result<(Map<String, Json>, NoiseNumbers, bool)> {
    let mut m = sidecar_from_files(first, cfa);
    let mut numbers = if first.noise_profile.is_some() {
        NoiseNumbers::NoiseProfile
    } else {
        NoiseNumbers::Unknown
    };
    if let Some(p) = meta {
        let text = super::super::read_capped_text(p, 1 << 20, "a JSON sidecar")?;
        let user: Json =
            serde_json::from_str(&text).map_err(|e| Error::format(p, format!("not JSON: {e}")))?;
        let Json::Object(user) = user else {
            return Err(Error::format(
                p,
                "valid: a JSON object of sidecar fields laid over the raw files' numbers",
            ));
        };
        for (k, v) in user {
            if NOT_FOR_RAW.contains(&k.as_str()) {
                return Err(Error::format(
                    p,
                    format!("{k}: not read for raw inputs; leave it out"),
                ));
            }
            if FROM_THE_FILES.contains(&k.as_str()) && m.get(&k).unwrap_or(&Json::Null) != &v {
                return Err(Error::format(
                    p,
                    format!(
                        "{k} is {v}, but the raw files give {}; leave it out (it says how the files are read)",
                        m.get(&k).unwrap_or(&Json::Null)
                    ),
                ));
            }
            if matches!(k.as_str(), "gain_e_per_dv" | "read_noise_e") && !v.is_null() {
                numbers = NoiseNumbers::Sidecar(p.to_path_buf());
            }
            m.insert(k, v);
        }
    }
    let from_white = m.get("full_well_e").is_none_or(Json::is_null);
    if from_white {
        // an unknown gain reads as its placeholder (stack_file::CALIBRATED_FIELDS)
        let placeholder = CALIBRATED_FIELDS
            .iter()
            .find(|(f, _)| *f == "gain_e_per_dv")
            .map_or(1.0, |&(_, v)| v);
        let gain = m
            .get("gain_e_per_dv")
            .and_then(Json::as_f64)
            .unwrap_or(placeholder);
        m.insert("full_well_e".into(), (first.range_dv() * gain).into());
    }
    if m.get("tau_s").is_none_or(Json::is_null) {
        return Err(Error::format(
            &first.path,
            "the metadata gives no exposure time; give tau_s (seconds) in --meta FILE.json",
        ));
    }
    Ok((m, numbers, from_white))
}

/// Reads a burst ([`super::read_raw_burst`]).
pub(super) fn read_burst(
    files: &[PathBuf],
    meta: Option<&Path>,
    uncalibrated: bool,
) -> Result<LoadedStack> {
    let first = describe(&files[0])?;
    let cfa = first
        .layout
        .stack_cfa()
        .map_err(|why| Error::format(&files[0], format!("not a stack: {why}")))?;
    if files.len() < 2 {
        return Err(Error::format(
            &files[0],
            "one raw file is one capture, and a stack needs at least 2 (the estimators combine captures); give the files of a burst (a folder of them, or several files); `multicapture info FILE` describes one file",
        ));
    }
    let (sidecar, noise_numbers, full_well_from_white) = merged_sidecar(&first, cfa, meta)?;
    let sidecar_name = meta.unwrap_or(&files[0]);
    let (stack_meta, missing) =
        parse_sidecar_partial(sidecar_name, &Json::Object(sidecar).to_string())?;
    if !missing.is_empty() && !uncalibrated {
        return Err(Error::format(
            &files[0],
            format!(
                "the raw files give no {} (no DNG NoiseProfile); pass --meta FILE.json with them (from `multicapture calibrate` on flats and darks of this camera), or reconstruct with --calibrate",
                missing.join(" or ")
            ),
        ));
    }
    let (n, rows, cols) = (files.len(), first.rows, first.cols);
    crate::limits::check_memory(
        format!("the raw burst of {n} files from {}", files[0].display()),
        crate::limits::array_bytes(&[n + 1, rows, cols], 4),
    )?;
    let mut data = Array3::<f32>::zeros((n + 1, rows, cols));
    let frames: Vec<Result<RawFrameInfo>> = data
        .axis_iter_mut(Axis(0))
        .into_par_iter()
        .skip(1)
        .zip(files.par_iter())
        .map(|(out, path)| {
            let (image, info) = decode(path, false)?;
            check_same(&first, &info)?;
            fill_frame(&image, &info, out);
            Ok(info)
        })
        .collect();
    let frames = frames.into_iter().collect::<Result<Vec<_>>>()?;
    let stack = CaptureStack::new(data, stack_meta).map_err(|e| match e {
        Error::InvalidStack(msg) => {
            Error::InvalidStack(format!("raw burst from {}: {msg}", files[0].display()))
        }
        other => other,
    })?;
    Ok(LoadedStack {
        stack,
        truth: None,
        motion_field: None,
        sidecar_path: meta.map(Path::to_path_buf),
        missing_truth_image: None,
        missing_motion_field: None,
        uncalibrated: missing,
        other_integrations: Vec::new(),
        raw: Some(RawStackInfo {
            frames,
            noise_numbers,
            full_well_from_white,
        }),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn noise_profile_gives_gain_and_read_noise() {
        // g = 2 e-/DV, sigma = 3 e-, range 1000 DV: S = 1/(g range), O = (sigma S)^2
        let s = 1.0 / 2000.0;
        let o = (3.0 * s) * (3.0 * s);
        let n = noise_from_profile(&[s, o, s, o, s, o], 1000.0).unwrap();
        assert!((n.gain_e_per_dv - 2.0).abs() < 1e-12, "{n:?}");
        assert!((n.read_noise_e - 3.0).abs() < 1e-12, "{n:?}");
        assert_eq!(noise_from_profile(&[s], 1000.0), None);
        assert_eq!(noise_from_profile(&[0.0, o], 1000.0), None);
        assert_eq!(noise_from_profile(&[s, -1.0], 1000.0), None);
    }

    fn frame(path: &str, exposure_s: Option<f64>, iso: Option<u32>) -> RawFrameInfo {
        RawFrameInfo {
            path: PathBuf::from(path),
            camera: "Test Camera".into(),
            make: "Test".into(),
            model: "Camera".into(),
            colour: None,
            rows: 4,
            cols: 6,
            offset: (0, 0),
            layout: RawLayout::Bayer(Cfa::Rggb),
            black_dv: vec![64.0],
            black_pattern: (1, 1),
            white_dv: 4095.0,
            bits_per_sample: 12,
            integer: true,
            exposure_s,
            iso,
            taken: None,
            noise_profile: None,
        }
    }

    /// A bracketed burst (exposure times that differ) is a typed error that
    /// names both times and says why; a time equal to 1 part in 10^6 is
    /// the same time.
    #[test]
    fn bracketed_bursts_are_refused_with_the_reason() {
        let first = frame("f1.dng", Some(0.01), Some(100));
        assert!(
            check_same(
                &first,
                &frame("f2.dng", Some(0.01 * (1.0 + 1e-7)), Some(100))
            )
            .is_ok()
        );
        let e = check_same(&first, &frame("f2.dng", Some(0.04), Some(100))).unwrap_err();
        match &e {
            Error::BurstMismatch {
                what,
                found,
                expected,
                ..
            } => {
                assert_eq!(
                    (*what, found.as_str(), expected.as_str()),
                    ("exposure time", "0.04 s", "0.01 s")
                );
            }
            other => panic!("{other}"),
        }
        let msg = e.to_string();
        assert!(
            msg.contains("bracketed burst") && msg.contains("one capture time tau_s"),
            "{msg}"
        );
        let e = check_same(&first, &frame("f2.dng", None, Some(100))).unwrap_err();
        assert!(e.to_string().contains("not given"), "{e}");
        let e = check_same(&first, &frame("f2.dng", Some(0.01), Some(400))).unwrap_err();
        assert!(e.to_string().contains("conversion gain"), "{e}");
    }

    fn kdc() -> PathBuf {
        crate::shared_data::path("data/raw/kodak_dc50/RAW_KODAK_DC50.KDC")
    }

    fn dng() -> PathBuf {
        crate::shared_data::path("data/raw/lg_h815_linear_dng/sample_1mp.dng")
    }

    /// `n` copies of the Kodak DC50 frame in a temporary folder.
    fn kdc_burst(n: usize) -> (tempfile::TempDir, Vec<PathBuf>) {
        let dir = tempfile::tempdir().unwrap();
        let files = (1..=n)
            .map(|k| {
                let p = dir.path().join(format!("f{k}.kdc"));
                std::fs::copy(kdc(), &p).unwrap();
                p
            })
            .collect();
        (dir, files)
    }

    fn calibration(dir: &Path, json: &str) -> PathBuf {
        let p = dir.join("cal.json");
        std::fs::write(&p, json).unwrap();
        p
    }

    #[test]
    #[ignore = "needs ../shared/data/raw"]
    fn the_kodak_dc50_is_a_grbg_mosaic_with_libraws_numbers() {
        let info = describe(&kdc()).unwrap();
        assert_eq!((info.rows, info.cols), (512, 768));
        assert_eq!(info.layout, RawLayout::Bayer(Cfa::Grbg));
        assert_eq!(info.black_max_dv(), 0.0);
        assert_eq!(info.white_dv, 16383.0);
        assert_eq!(info.adc_bits(), 14);
        assert!(info.camera.contains("DC50"), "{}", info.camera);
        assert!(info.integer && info.noise_profile.is_none());
        // SOURCES.md: 1/230 s (LibRaw's ISO 84 is not in the EXIF rawler reads)
        let t = info.exposure_s.unwrap();
        assert!((t - 1.0 / 230.0).abs() < 1e-4, "{t}");
    }

    #[test]
    #[ignore = "needs ../shared/data/raw"]
    fn a_burst_of_kdc_frames_is_a_destructive_mosaic_stack() {
        let (dir, files) = kdc_burst(3);
        let cal = calibration(dir.path(), r#"{"gain_e_per_dv": 2.5, "read_noise_e": 4.0}"#);
        let loaded = super::super::read_raw_burst(&files, Some(&cal), false).unwrap();
        let s = &loaded.stack;
        let m = s.meta();
        assert_eq!(s.data().dim(), (4, 512, 768));
        assert_eq!(m.mode, crate::ReadMode::Destructive);
        assert_eq!(m.cfa, Some(Cfa::Grbg));
        assert!(m.cds_applied && m.adc_clips);
        assert_eq!(
            (m.adc_bits, m.gain_e_per_dv, m.read_noise_e),
            (Some(14), 2.5, 4.0)
        );
        assert_eq!(m.full_well_e, Some(16383.0 * 2.5));
        assert!((m.tau_s - 1.0 / 230.0).abs() < 1e-4);
        assert!(s.frame(0).iter().all(|&v| v == 0.0));
        // LibRaw: mean 2768.9, data 23..16383 (rawler's linearisation of
        // the 8-bit companded codes gives 22 for the lowest)
        for k in 1..=3 {
            let f = s.frame(k);
            let mean = f.iter().map(|&v| f64::from(v)).sum::<f64>() / f.len() as f64;
            assert!((mean - 2768.9).abs() < 0.1, "{mean}");
            let lo = f.iter().copied().fold(f32::INFINITY, f32::min);
            let hi = f.iter().copied().fold(0.0f32, f32::max);
            assert_eq!((lo, hi), (22.0, 16383.0));
        }
        let raw = loaded.raw.unwrap();
        assert_eq!(raw.noise_numbers, NoiseNumbers::Sidecar(cal));
        assert!(raw.full_well_from_white && raw.frames.len() == 3);
    }

    #[test]
    #[ignore = "needs ../shared/data/raw"]
    fn unknown_numbers_one_file_and_contradicting_sidecars_are_errors() {
        let (dir, files) = kdc_burst(2);
        let e = super::super::read_raw_burst(&files, None, false).unwrap_err();
        assert!(
            e.to_string()
                .contains("give no gain_e_per_dv or read_noise_e"),
            "{e}"
        );
        let loaded = super::super::read_raw_burst(&files, None, true).unwrap();
        assert_eq!(loaded.uncalibrated, ["gain_e_per_dv", "read_noise_e"]);
        assert_eq!(loaded.stack.meta().full_well_e, Some(16383.0));
        let e = super::super::read_raw_burst(&files[..1], None, true).unwrap_err();
        assert!(e.to_string().contains("one raw file is one capture"), "{e}");
        for (json, want) in [
            (
                r#"{"cfa": "RGGB"}"#,
                "cfa is \"RGGB\", but the raw files give \"GRBG\"",
            ),
            (r#"{"mode": "nondestructive"}"#, "mode is"),
            (r#"{"truth": null}"#, "truth: not read for raw inputs"),
            (
                r#"{"gain_e_per_dv": 2.0, "read_noise_e": 1.0, "tau_s": -1}"#,
                "tau_s",
            ),
            (
                r#"{"gain_e_per_dv": 2.0, "read_noise_e": 1.0, "adc_rouding": "floor"}"#,
                "adc_rouding",
            ),
            ("[1]", "a JSON object"),
        ] {
            let cal = calibration(dir.path(), json);
            let e = super::super::read_raw_burst(&files, Some(&cal), false).unwrap_err();
            assert!(e.to_string().contains(want), "{json}: {e}");
        }
        // the user's tau_s and full well replace the files'
        let cal = calibration(
            dir.path(),
            r#"{"gain_e_per_dv": 2.0, "read_noise_e": 1.0, "tau_s": 0.01, "full_well_e": 9000}"#,
        );
        let loaded = super::super::read_raw_burst(&files, Some(&cal), false).unwrap();
        let m = loaded.stack.meta();
        assert_eq!((m.tau_s, m.full_well_e), (0.01, Some(9000.0)));
        assert!(!loaded.raw.unwrap().full_well_from_white);
    }

    #[test]
    #[ignore = "needs ../shared/data/raw"]
    fn the_linear_dng_is_described_and_refused_as_a_stack() {
        let info = describe(&dng()).unwrap();
        assert_eq!((info.rows, info.cols), (338, 600));
        assert_eq!(info.layout, RawLayout::LinearRaw { samples: 3 });
        assert_eq!(info.white_dv, 255.0);
        let e = super::super::read_raw_burst(&[dng(), dng()], None, true).unwrap_err();
        assert!(matches!(e, Error::Format { .. }), "{e}");
        assert!(
            e.to_string().contains("LinearRaw") && e.to_string().contains("valid:"),
            "{e}"
        );
    }

    #[test]
    #[ignore = "needs ../shared/data/raw"]
    fn files_that_differ_or_do_not_decode_are_typed_errors() {
        let (dir, mut files) = kdc_burst(2);
        let other = dir.path().join("f3.dng");
        std::fs::copy(dng(), &other).unwrap();
        files.push(other.clone());
        let cal = calibration(dir.path(), r#"{"gain_e_per_dv": 2.0, "read_noise_e": 1.0}"#);
        let e = super::super::read_raw_burst(&files, Some(&cal), false).unwrap_err();
        match &e {
            Error::BurstMismatch { path, what, .. } => {
                assert_eq!((path, *what), (&other, "size"), "{e}");
            }
            _ => panic!("{e}"),
        }
        let bad = dir.path().join("bad.dng");
        std::fs::write(&bad, b"II*\0 not a raw file").unwrap();
        let e = describe(&bad).unwrap_err();
        assert!(
            matches!(e, Error::Format { .. }) && e.to_string().contains("rawler"),
            "{e}"
        );
        let e = describe(&dir.path().join("missing.dng")).unwrap_err();
        assert!(matches!(e, Error::Io { .. }), "{e}");
    }

    /// The DC50 frame decoded, and its integer samples.
    fn kdc_image() -> (RawImage, Vec<u16>) {
        let (image, _) = decode(&kdc(), false).unwrap();
        let RawImageData::Integer(samples) = &image.data else {
            panic!("the DC50 decodes to integers")
        };
        let samples = samples.clone();
        (image, samples)
    }

    /// A fuzz-style regression: a CFA DNG whose raw IFD claims an RGB
    /// photometric interpretation made rawler 0.8 panic (`todo!()`); it is
    /// a typed format error.
    #[test]
    #[ignore = "needs ../shared/data/raw"]
    fn a_raw_ifd_the_decoder_does_not_handle_is_an_error_not_a_panic() {
        let (template, scene) = kdc_image();
        let dir = tempfile::tempdir().unwrap();
        let good = dir.path().join("good.dng");
        write_dng(&good, &template, scene, 0, [1e-4, 1e-6]);
        describe(&good).unwrap();
        // PhotometricInterpretation (262), SHORT, count 1, CFA (32803) -> RGB (2)
        let mut bytes = std::fs::read(&good).unwrap();
        let cfa_entry = [6u8, 1, 3, 0, 1, 0, 0, 0, 0x23, 0x80];
        let at = bytes
            .windows(cfa_entry.len())
            .position(|w| w == cfa_entry)
            .expect("the raw IFD's photometric interpretation");
        bytes[at + 8] = 2;
        bytes[at + 9] = 0;
        let bad = dir.path().join("bad.dng");
        std::fs::write(&bad, &bytes).unwrap();
        for r in [describe(&bad), decode(&bad, false).map(|(_, i)| i)] {
            let e = r.unwrap_err();
            assert!(
                matches!(e, Error::Format { .. }) && e.to_string().contains("rawler"),
                "{e}"
            );
        }
    }

    /// Writes `data` (the template's size and pattern) as an uncompressed
    /// CFA DNG with black level `black`, exposure `tau` (1/100 s) and the
    /// NoiseProfile `(s, o)`, with rawler's DNG writer.
    fn write_dng(path: &Path, template: &RawImage, data: Vec<u16>, black: u16, noise: [f64; 2]) {
        use rawler::dng::writer::DngWriter;
        use rawler::dng::{CropMode, DNG_VERSION_V1_4, DngCompression, DngPhotometricConversion};
        use rawler::formats::tiff::Rational;
        use rawler::rawimage::BlackLevel;
        use rawler::tags::ExifTag;
        let mut image = template.clone();
        image.data = RawImageData::Integer(data);
        image.blacklevel = BlackLevel::new(&[black], 1, 1, 1);
        let file = std::io::BufWriter::new(std::fs::File::create(path).unwrap());
        let mut dng = DngWriter::new(file, DNG_VERSION_V1_4).unwrap();
        dng.load_base_tags(&image).unwrap();
        dng.exif_ifd_mut()
            .add_tag(ExifTag::ExposureTime, Rational::new(1, 100));
        let mut raw = dng.subframe(0);
        raw.raw_image(
            &image,
            CropMode::None,
            DngCompression::Uncompressed,
            DngPhotometricConversion::Original,
            1,
        )
        .unwrap();
        raw.ifd_mut().add_tag(DngTag::NoiseProfile, &noise[..]);
        raw.finalize().unwrap();
        dng.close().unwrap();
    }

    /// A static burst of the DC50 scene through a sensor of known gain and
    /// read noise, written as DNGs with the matching NoiseProfile: the
    /// stack takes the numbers from the tag, subtracts the black level,
    /// and a photon-transfer calibration of the frames finds the same
    /// numbers.
    #[test]
    #[ignore = "needs ../shared/data/raw"]
    fn dngs_with_a_noise_profile_give_their_gain_and_read_noise() {
        use rand::SeedableRng;
        use rand_distr::{Distribution, Normal, Poisson};
        let (template, scene) = kdc_image();
        let (gain, read, black, white) = (0.5f64, 4.0f64, 64u16, 16383u16);
        let range = f64::from(white - black);
        let s = 1.0 / (gain * range);
        let noise = [s, (read * s) * (read * s)];
        let dir = tempfile::tempdir().unwrap();
        let mut rng = rand::rngs::StdRng::seed_from_u64(20);
        let normal = Normal::new(0.0, read).unwrap();
        let files: Vec<PathBuf> = (1..=6)
            .map(|k| {
                // the scene at 60% of its level, so little of it clips
                let data = scene
                    .iter()
                    .map(|&v| {
                        let mean_e = 0.6 * f64::from(v) * gain + 1.0;
                        let e = Poisson::new(mean_e).unwrap().sample(&mut rng)
                            + normal.sample(&mut rng);
                        (e / gain + f64::from(black))
                            .round()
                            .clamp(0.0, f64::from(white)) as u16
                    })
                    .collect();
                let p = dir.path().join(format!("f{k}.dng"));
                write_dng(&p, &template, data, black, noise);
                p
            })
            .collect();
        let loaded = super::super::read_raw_burst(&files, None, false).unwrap();
        let m = loaded.stack.meta();
        assert!(
            (m.gain_e_per_dv / gain - 1.0).abs() < 1e-9,
            "{}",
            m.gain_e_per_dv
        );
        assert!(
            (m.read_noise_e / read - 1.0).abs() < 1e-9,
            "{}",
            m.read_noise_e
        );
        assert_eq!(m.tau_s, 0.01);
        assert_eq!(m.full_well_e, Some(range * gain));
        assert_eq!(m.cfa, Some(Cfa::Grbg));
        assert!(
            !m.adc_clips,
            "black 64: the top code is not the white level"
        );
        let raw = loaded.raw.as_ref().unwrap();
        assert_eq!(raw.noise_numbers, NoiseNumbers::NoiseProfile);
        // the black level is subtracted: the frames' mean is the scene's
        let f = loaded.stack.frame(1);
        let mean = f.iter().map(|&v| f64::from(v)).sum::<f64>() / f.len() as f64;
        let want = 0.6 * 2768.9 + 1.0 / gain;
        assert!((mean / want - 1.0).abs() < 0.01, "{mean} vs {want}");
        // the photon transfer of the burst itself
        let cal = crate::calibrate::calibrate(
            &[(&loaded.stack, crate::calibrate::Role::Scene)],
            &crate::calibrate::CalibrateOptions::default(),
        )
        .unwrap();
        let g = cal.summary.gain_e_per_dv.unwrap();
        let r = cal.summary.read_noise_e.unwrap();
        eprintln!("photon transfer of the DNG burst: gain {g} e-/DV, read noise {r} e-");
        assert!((g / gain - 1.0).abs() < 0.03, "gain {g} for {gain}");
        assert!((r / read - 1.0).abs() < 0.15, "read noise {r} for {read}");
    }

    /// A linear DNG written by [`super::super::write_linear_dng`] reads back
    /// (with rawler's DNG decoder, the one dnglab uses) as the same numbers
    /// within half a quantization step, with its black and white levels,
    /// colour matrix, neutral, exposure and camera; negative values keep
    /// their sign.
    #[test]
    fn a_linear_dng_round_trips_within_its_quantization() {
        use super::super::{CameraColour, DngMetadata, write_linear_dng};
        let dir = tempfile::tempdir().unwrap();
        let (rows, cols) = (37, 53);
        let rgb = ndarray::Array3::from_shape_fn((rows, cols, 3), |(r, c, ch)| {
            // a ramp with a dark corner below zero (noise about black)
            (r * cols + c) as f32 * (1.0 + ch as f32) * 0.73 - 40.0
        });
        let mut rgb = rgb;
        rgb[[5, 7, 1]] = f32::NAN; // no estimate
        let colour = CameraColour::linear_srgb([0.20, 0.25, 0.175]);
        let meta = DngMetadata {
            make: "Test".into(),
            model: "Sensor 1".into(),
            exposure_s: Some(0.16),
            iso: Some(100),
            colour: Some(colour.clone()),
            description: "a test".into(),
        };
        let p = dir.path().join("o.dng");
        let q = write_linear_dng(&p, rgb.view(), &meta).unwrap();
        assert!(q.black_code > 0, "{q:?}");
        let (image, info) = decode(&p, false).unwrap();
        assert_eq!((info.rows, info.cols), (rows, cols));
        assert_eq!(info.layout, RawLayout::LinearRaw { samples: 3 });
        assert_eq!(info.black_dv, vec![f64::from(q.black_code)]);
        assert_eq!(info.white_dv, 65535.0);
        assert_eq!(info.exposure_s, Some(0.16));
        assert_eq!(info.iso, Some(100));
        assert_eq!(
            (info.make.as_str(), info.model.as_str()),
            ("Test", "Sensor 1")
        );
        let RawImageData::Integer(codes) = &image.data else {
            panic!("16-bit integer samples")
        };
        assert_eq!(codes.len(), rows * cols * 3);
        assert_eq!(codes[(5 * cols + 7) * 3 + 1], q.white_code, "NaN: clipped");
        let worst = rgb
            .iter()
            .zip(codes)
            .filter(|(v, _)| v.is_finite())
            .map(|(&v, &c)| (q.value(c) - f64::from(v)).abs())
            .fold(0.0, f64::max);
        assert!(
            worst <= 0.5 * q.value_per_code * (1.0 + 1e-9),
            "{worst} for step {}",
            q.value_per_code
        );
        let back = info
            .colour
            .expect("the colour matrix and neutral read back");
        assert_eq!(back.matrices.len(), 1);
        assert_eq!(back.matrices[0].0, colour.matrices[0].0);
        for (a, b) in back.matrices[0].1.iter().zip(&colour.matrices[0].1) {
            assert!((a - b).abs() < 1e-4, "{a} vs {b}");
        }
        for (a, b) in back.as_shot_neutral.iter().zip(&colour.as_shot_neutral) {
            assert!((a - b).abs() < 1e-5, "{a} vs {b}");
        }

        // one channel: monochrome, no colour needed
        let gray = rgb.slice(ndarray::s![.., .., 1..2]).to_owned();
        let p1 = dir.path().join("g.dng");
        let q1 = write_linear_dng(&p1, gray.view(), &DngMetadata::default()).unwrap();
        let (image, info) = decode(&p1, false).unwrap();
        assert_eq!(info.layout, RawLayout::LinearRaw { samples: 1 });
        assert!(info.camera.contains("multicapture"), "{}", info.camera);
        let RawImageData::Integer(codes) = &image.data else {
            panic!("16-bit integer samples")
        };
        for (&v, &c) in gray.iter().zip(codes).filter(|(v, _)| v.is_finite()) {
            assert!((q1.value(c) - f64::from(v)).abs() <= 0.5 * q1.value_per_code * (1.0 + 1e-9));
        }
    }
}
