//! Generators of mostly valid inputs, one per kind of file: small `.npy`
//! arrays with honest or lying headers, sidecars, TIFF, PNG and EXR images
//! made by the real encoders, motion CSVs, command lines and small stacks.
//! The mutator then damages them; starting from valid files lets the
//! mutations reach the readers' deeper checks instead of the magic number.

use std::io::Cursor;

use crate::rng::Rng;

/// Dimensions a header may declare: mostly small, sometimes absurd.
fn dim(rng: &mut Rng) -> usize {
    if rng.one_in(8) {
        *rng.pick(&[
            0,
            65_536,
            100_000,
            1 << 31,
            1 << 40,
            usize::MAX / 2,
            usize::MAX,
        ])
    } else {
        rng.range(1, 9)
    }
}

/// A value for an array: codes, fractions, and the floats that break
/// arithmetic.
fn value(rng: &mut Rng) -> f64 {
    match rng.below(12) {
        0 => *rng.pick(&[
            f64::NAN,
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::MAX,
            f64::MIN_POSITIVE,
            3.0e38,
            -3.0e38,
            1e-45,
            -0.0,
            65535.0,
            65536.0,
            256.0,
        ]),
        1..=6 => rng.range(0, 255) as f64,
        _ => rng.unit() * 1000.0 - 100.0,
    }
}

/// A `.npy` file: the header text numpy writes (sometimes lying about the
/// dtype, the shape or the data's length) and data of some length.
pub fn npy(rng: &mut Rng, ndim_hint: Option<usize>) -> Vec<u8> {
    let descr = *rng.pick(&[
        "<f4", "<f4", "<f4", "<f8", "<u2", "|u1", ">f4", ">u2", "<i4", "<c8", "<f2", "|b1", "O",
    ]);
    let ndim = match ndim_hint {
        Some(n) if !rng.one_in(6) => n,
        _ => rng.range(0, 5),
    };
    let shape: Vec<usize> = (0..ndim).map(|_| dim(rng)).collect();
    let fortran = rng.one_in(5);
    let shape_text = match shape.len() {
        1 => format!("({},)", shape[0]),
        _ => format!(
            "({})",
            shape
                .iter()
                .map(usize::to_string)
                .collect::<Vec<_>>()
                .join(", ")
        ),
    };
    let mut dict = format!(
        "{{'descr': '{descr}', 'fortran_order': {}, 'shape': {shape_text}, }}",
        if fortran { "True" } else { "False" }
    );
    if rng.one_in(20) {
        // Nested brackets, an unknown key, a missing key.
        dict = match rng.below(3) {
            0 => format!(
                "{{'descr': '<f4', 'fortran_order': False, 'shape': {}}}",
                "(".repeat(rng.range(1, 400))
            ),
            1 => dict.replace("'shape'", "'shap'"),
            _ => dict.replace("}", ", 'extra': [1, 2, {'a': (3,)}]}"),
        };
    }
    let version: u8 = if rng.one_in(4) { 2 } else { 1 };
    let mut out = npy_header(version, &dict);
    let item = match descr {
        "<f8" => 8,
        "<u2" | ">u2" | "<f2" => 2,
        "|u1" | "|b1" => 1,
        "<c8" => 8,
        _ => 4,
    };
    let elements: usize = shape
        .iter()
        .try_fold(1usize, |a, &d| a.checked_mul(d))
        .unwrap_or(usize::MAX);
    let honest = elements.saturating_mul(item);
    let len = if honest <= 4096 && !rng.one_in(10) {
        honest
    } else {
        rng.range(0, 256)
    };
    for _ in 0..len / item.max(1) {
        let v = value(rng);
        match (descr, item) {
            ("<f8", _) => out.extend(v.to_le_bytes()),
            (">f4", _) => out.extend((v as f32).to_be_bytes()),
            (">u2", _) => out.extend((v as u16).to_be_bytes()),
            (_, 2) => out.extend((v as u16).to_le_bytes()),
            (_, 1) => out.push(v as u8),
            _ => out.extend((v as f32).to_le_bytes()),
        }
    }
    out
}

/// The magic string, version, header length and header of an `.npy` file
/// whose header dict is `dict`, padded as numpy pads it.
fn npy_header(version: u8, dict: &str) -> Vec<u8> {
    let prefix = 6 + 2 + if version == 1 { 2 } else { 4 };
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
    out
}

/// A valid `.npy` of f32 with the given shape and values from `f`.
pub fn npy_f32(shape: &[usize], mut f: impl FnMut(usize) -> f32) -> Vec<u8> {
    let dims: Vec<String> = shape.iter().map(usize::to_string).collect();
    let comma = if shape.len() == 1 { "," } else { "" };
    let dict = format!(
        "{{'descr': '<f4', 'fortran_order': False, 'shape': ({}{comma}), }}",
        dims.join(", ")
    );
    let mut out = npy_header(1, &dict);
    for i in 0..shape.iter().product() {
        out.extend(f(i).to_le_bytes());
    }
    out
}

/// A JSON number, string or structure that a sidecar field might hold.
fn json_value(rng: &mut Rng) -> String {
    match rng.below(14) {
        0 => "null".into(),
        1 => "true".into(),
        2 => "\"fast\"".into(),
        3 => "[]".into(),
        4 => "{}".into(),
        5 => "-1".into(),
        6 => "0".into(),
        7 => (*rng.pick(&["1e300", "-1e300", "1e-300", "1e400", "3.4e38", "18446744073709551616", "65536", "4294967297"])).into(),
        8 => format!("{}", rng.range(0, 70)),
        9 => format!("{}", rng.unit() * 200.0),
        10 => "[[0, 0], [1, 1]]".into(),
        11 => format!("\"{}\"", rng.pick(&["dv", "electrons", "nondestructive", "destructive", "floor", "round", "global", "field"])),
        12 => "[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[".into(),
        _ => "1.5".into(),
    }
}

/// The fields of a sidecar, as (key, JSON value) pairs.
fn sidecar_fields(rng: &mut Rng, captures: usize, truth: bool) -> Vec<(String, String)> {
    let mut f: Vec<(String, String)> = vec![
        ("format".into(), "\"multicapture-stack\"".into()),
        ("version".into(), "1".into()),
        (
            "mode".into(),
            format!("\"{}\"", rng.pick(&["nondestructive", "destructive"])),
        ),
        (
            "units".into(),
            format!("\"{}\"", rng.pick(&["dv", "electrons"])),
        ),
        ("tau_s".into(), "0.01".into()),
        // null: not yet calibrated (only `calibrate` and `info` accept it).
        (
            "read_noise_e".into(),
            if rng.one_in(8) {
                "null".into()
            } else {
                format!("{}", rng.range(0, 60))
            },
        ),
        (
            "gain_e_per_dv".into(),
            if rng.one_in(8) {
                "null".into()
            } else {
                format!("{}", 0.5 + rng.unit() * 100.0)
            },
        ),
        (
            "adc_bits".into(),
            if rng.one_in(2) {
                "null".into()
            } else {
                format!("{}", rng.range(1, 16))
            },
        ),
        (
            "full_well_e".into(),
            if rng.one_in(2) {
                "null".into()
            } else {
                format!("{}", rng.range(1, 100_000))
            },
        ),
        ("cds_applied".into(), format!("{}", rng.one_in(2))),
    ];
    if rng.one_in(3) {
        // Files that `stack_files` in the targets writes, or not.
        let files = [
            "s.prnu.npy",
            "s.dsnu.npy",
            "s.wrong-size.npy",
            "s.truth.npy",
            "gone.npy",
            "s.npy",
            "/dev/zero",
            "",
        ];
        let mut maps = Vec::new();
        if rng.one_in(2) {
            maps.push(format!("\"response\": \"{}\"", rng.pick(&files)));
        }
        if rng.one_in(2) {
            maps.push(format!("\"dark_offset_e\": \"{}\"", rng.pick(&files)));
        }
        if rng.one_in(8) {
            maps.push("\"gain\": 1".into());
        }
        f.push(("pixel_maps".into(), format!("{{{}}}", maps.join(", "))));
    }
    if rng.one_in(2) {
        f.push((
            "adc_rounding".into(),
            format!("\"{}\"", rng.pick(&["floor", "round"])),
        ));
    }
    if rng.one_in(3) {
        f.push(("adc_clips".into(), format!("{}", rng.one_in(2))));
    }
    if truth {
        let n = if rng.one_in(4) {
            rng.range(0, captures + 3)
        } else {
            captures
        };
        let positions: Vec<String> = (0..n)
            .map(|k| {
                format!(
                    "[{}, {}]",
                    k,
                    if rng.one_in(20) {
                        1e300
                    } else {
                        k as f64 * 0.5
                    }
                )
            })
            .collect();
        let motion = match rng.below(4) {
            0 => format!(
                "{{\"kind\": \"field\", \"file\": \"{}\"}}",
                rng.pick(&["s.motion.npy", "gone.npy", "/dev/zero", "", "s.npy"])
            ),
            1 => "{\"kind\": \"scene-frames\", \"note\": \"x\"}".into(),
            _ => format!(
                "{{\"kind\": \"global\", \"positions\": [{}]}}",
                positions.join(", ")
            ),
        };
        f.push((
            "truth".into(),
            format!(
                "{{\"image\": \"{}\", \"electrons_per_level_per_capture\": 7.5, \"motion\": {motion}{}}}",
                rng.pick(&["s.truth.npy", "s.truth.npy", "gone.truth.npy", "s.npy", "/dev/zero", ""]),
                if rng.one_in(3) { ", \"border_px\": 2" } else { "" }
            ),
        ));
    }
    f
}

/// A sidecar as JSON text: valid fields, then field-level damage (a field
/// dropped, a value replaced, an unknown field added).
pub fn sidecar(rng: &mut Rng, captures: usize) -> Vec<u8> {
    let truth = rng.one_in(2);
    let mut fields = sidecar_fields(rng, captures, truth);
    for _ in 0..rng.below(3) {
        match rng.below(3) {
            0 if !fields.is_empty() => {
                let i = rng.below(fields.len());
                fields.remove(i);
            }
            1 if !fields.is_empty() => {
                let i = rng.below(fields.len());
                fields[i].1 = json_value(rng);
            }
            _ => fields.push((
                rng.pick(&[
                    "adc_rouding",
                    "comment",
                    "truth",
                    "format",
                    "pixel_maps",
                    "",
                ])
                .to_string(),
                json_value(rng),
            )),
        }
    }
    let body: Vec<String> = fields
        .iter()
        .map(|(k, v)| format!("\"{k}\": {v}"))
        .collect();
    format!("{{{}}}", body.join(", ")).into_bytes()
}

/// A TIFF made by the `tiff` encoder: 1 to 4 pages (sometimes of different
/// sizes), gray 8/16/32f/64f or colour, with or without compression.
pub fn tiff(rng: &mut Rng) -> Vec<u8> {
    use tiff::encoder::{Compression, TiffEncoder, colortype};
    let mut buf = Cursor::new(Vec::new());
    let compression = *rng.pick(&[
        Compression::Uncompressed,
        Compression::Uncompressed,
        Compression::Lzw,
        Compression::Deflate(tiff::encoder::DeflateLevel::Fast),
        Compression::Packbits,
    ]);
    let Ok(enc) = TiffEncoder::new(&mut buf) else {
        return Vec::new();
    };
    let mut enc = enc.with_compression(compression);
    let pages = rng.range(1, 4);
    let (w0, h0) = (rng.range(1, 6) as u32, rng.range(1, 6) as u32);
    let kind = rng.below(6);
    for _ in 0..pages {
        let (w, h) = if rng.one_in(6) {
            (rng.range(1, 6) as u32, rng.range(1, 6) as u32)
        } else {
            (w0, h0)
        };
        let n = (w * h) as usize;
        let ok = match kind {
            0 => enc
                .write_image::<colortype::Gray8>(
                    w,
                    h,
                    &(0..n).map(|_| value(rng) as u8).collect::<Vec<_>>(),
                )
                .is_ok(),
            1 => enc
                .write_image::<colortype::Gray16>(
                    w,
                    h,
                    &(0..n).map(|_| value(rng) as u16).collect::<Vec<_>>(),
                )
                .is_ok(),
            2 => enc
                .write_image::<colortype::Gray32Float>(
                    w,
                    h,
                    &(0..n).map(|_| value(rng) as f32).collect::<Vec<_>>(),
                )
                .is_ok(),
            3 => enc
                .write_image::<colortype::Gray64Float>(
                    w,
                    h,
                    &(0..n).map(|_| value(rng)).collect::<Vec<_>>(),
                )
                .is_ok(),
            4 => enc
                .write_image::<colortype::RGB8>(
                    w,
                    h,
                    &(0..3 * n).map(|_| value(rng) as u8).collect::<Vec<_>>(),
                )
                .is_ok(),
            _ => enc
                .write_image::<colortype::RGBA16>(
                    w,
                    h,
                    &(0..4 * n).map(|_| value(rng) as u16).collect::<Vec<_>>(),
                )
                .is_ok(),
        };
        if !ok {
            break;
        }
    }
    buf.into_inner()
}

/// A PNG made by the `image` crate: gray or colour, 8 or 16 bit, small.
pub fn png(rng: &mut Rng) -> Vec<u8> {
    let (w, h) = (rng.range(1, 6) as u32, rng.range(1, 6) as u32);
    let n = (w * h) as usize;
    let img: image::DynamicImage = match rng.below(5) {
        0 | 1 => image::GrayImage::from_raw(w, h, (0..n).map(|_| value(rng) as u8).collect())
            .map(Into::into)
            .unwrap_or_default(),
        2 => image::ImageBuffer::<image::Luma<u16>, _>::from_raw(
            w,
            h,
            (0..n).map(|_| value(rng) as u16).collect(),
        )
        .map(Into::into)
        .unwrap_or_default(),
        3 => image::RgbImage::from_raw(w, h, (0..3 * n).map(|_| value(rng) as u8).collect())
            .map(Into::into)
            .unwrap_or_default(),
        _ => image::RgbaImage::from_raw(w, h, (0..4 * n).map(|_| value(rng) as u8).collect())
            .map(Into::into)
            .unwrap_or_default(),
    };
    let mut buf = Cursor::new(Vec::new());
    let _ = img.write_to(&mut buf, image::ImageFormat::Png);
    buf.into_inner()
}

/// An OpenEXR image made by the `exr` crate: one channel `Y` or several, f32
/// or f16 samples, one of several compressions.
pub fn exr(rng: &mut Rng) -> Vec<u8> {
    use exr::prelude::*;
    let (w, h) = (rng.range(1, 6), rng.range(1, 6));
    let n = w * h;
    let mut channels = Vec::new();
    let names = ["Y", "R", "G", "Z"];
    for name in names.iter().take(rng.range(1, 3)) {
        let samples = if rng.one_in(3) {
            FlatSamples::F16((0..n).map(|_| f16::from_f64(value(rng))).collect())
        } else {
            FlatSamples::F32((0..n).map(|_| value(rng) as f32).collect())
        };
        channels.push(AnyChannel::new(*name, samples));
    }
    let encoding = *rng.pick(&[
        Encoding::UNCOMPRESSED,
        Encoding::FAST_LOSSLESS,
        Encoding::SMALL_LOSSLESS,
    ]);
    let layer = Layer::new(
        (w, h),
        LayerAttributes::default(),
        encoding,
        AnyChannels::sort(SmallVec::from_vec(channels)),
    );
    let mut buf = Cursor::new(Vec::new());
    let _ = Image::from_layer(layer).write().to_buffered(&mut buf);
    buf.into_inner()
}

/// A motion path CSV: a header sometimes, lines of two numbers, and now and
/// then a line that is not.
pub fn csv(rng: &mut Rng) -> Vec<u8> {
    let mut s = String::new();
    if rng.one_in(3) {
        s.push_str("drow,dcol\n");
    }
    for _ in 0..rng.range(0, 20) {
        match rng.below(12) {
            0 => s.push('\n'),
            1 => s.push_str("1,2,3\n"),
            2 => s.push_str("nan,inf\n"),
            3 => s.push_str("1e400,-1e400\n"),
            4 => s.push_str(" ,\n"),
            _ => s.push_str(&format!("{},{}\n", value(rng), value(rng))),
        }
    }
    s.into_bytes()
}

/// Tokens a command line is made of: the commands, every flag, and values
/// that are valid, out of range or malformed.
const CLI_TOKENS: &[&str] = &[
    "simulate",
    "reconstruct",
    "evaluate",
    "info",
    "demo",
    "calibrate",
    "reproduce",
    "table1",
    "motion",
    "robustness",
    "--peer",
    "--dark",
    "--no-write",
    "--overwrite",
    "--report",
    "--bins",
    "--prnu",
    "--dsnu",
    "--fpn-seed",
    "--withhold",
    "maps",
    "gain",
    "--choice",
    "--timings",
    "--out-dir",
    "help",
    "--help",
    "-h",
    "--version",
    "--max-memory",
    "--meta",
    "--estimator",
    "--motion",
    "--out",
    "--variance",
    "--chi2",
    "--kept",
    "--motion-field",
    "--preview",
    "--quiet",
    "--truth",
    "--json",
    "--scene",
    "--scene-frames",
    "--window",
    "--border",
    "--substeps",
    "--captures",
    "--tau",
    "--photons-per-level",
    "--qe",
    "--read-noise",
    "--dark-current",
    "--full-well",
    "--adc-bits",
    "--adc-gain",
    "--no-noise",
    "--no-adc",
    "--mode",
    "--seed",
    "--data",
    "--seeds",
    "--sensor",
    "blue",
    "paper",
    "liu",
    "first",
    "last",
    "auto",
    "none",
    "oracle",
    "s.npy",
    "s.json",
    "o.exr",
    "o.npy",
    "x.png",
    "linear:4,4",
    "linear:1e308,1",
    "circular:3,720",
    "shake:0.35,7",
    "shake:1,-1",
    "rotation:1e300",
    "object:1,1,5,5,3,3",
    "object:0,0,0,0,0,0",
    "object:1,1,1e9,1e9,1,1",
    "chart:checker",
    "chart:dead-leaves",
    "chart:nope",
    "1,1,24,24",
    "0,0,0,0",
    "1,1,18446744073709551615,1",
    "60,60,100,100",
    "16",
    "0",
    "-1",
    "1e300",
    "nan",
    "inf",
    "-inf",
    "18446744073709551615",
    "65536",
    "100000",
    "8G",
    "1k",
    "0.5",
    "lots",
    "nondestructive",
    "destructive",
    "=",
    "--",
    "-",
    "",
    "--estimator=blue",
    "--captures=4",
    "--motion=",
    "\u{1F600}",
    "a,b,c,d",
];

/// A command line, tokens joined with NUL (the target splits on it).
pub fn cli(rng: &mut Rng) -> Vec<u8> {
    let n = rng.range(0, 12);
    let mut out = Vec::new();
    for i in 0..n {
        if i > 0 {
            out.push(0);
        }
        out.extend(rng.pick(CLI_TOKENS).as_bytes());
    }
    out
}

/// A small stack and its sensor, for the reconstruction target: parameter
/// bytes (read by [`crate::targets`]), the frames' values, then values for
/// a response map and a dark-offset map (the parameters say which are used).
pub fn small_stack(rng: &mut Rng) -> Vec<u8> {
    let params = rng.bytes(17);
    let frames = rng.range(3, 10);
    let rows = rng.range(1, 8);
    let cols = rng.range(1, 8);
    let mut data = vec![frames as u8, rows as u8, cols as u8];
    let step = rng.range(0, 40) as f32;
    for k in 0..frames {
        for _ in 0..rows * cols {
            let v = if rng.one_in(10) {
                value(rng) as f32
            } else {
                (k as f32 * step + rng.unit() as f32 * 10.0).floor()
            };
            data.extend(v.to_le_bytes());
        }
    }
    // Within the valid ranges (a response near 1, an offset of a few tens of
    // electrons), but for one value of any kind in one map of eight.
    for map in 0..2 {
        let wild = rng.one_in(8).then(|| rng.below(rows * cols));
        for i in 0..rows * cols {
            let v = if wild == Some(i) {
                value(rng) as f32
            } else if map == 0 {
                0.8 + 0.4 * rng.unit() as f32
            } else {
                (rng.unit() * 60.0 - 10.0) as f32
            };
            data.extend(v.to_le_bytes());
        }
    }
    crate::mutate::join_parts(&[params, data])
}

/// An up-the-ramp FITS file made by the library's writer: a primary header
/// with ramp keywords (some missing, some absurd) and a 3-D or 4-D `SCI`
/// image, sometimes with a `BITPIX` or `NAXISn` card rewritten to lie.
pub fn fits(rng: &mut Rng) -> Vec<u8> {
    use multicapture::io::fits::{Header, ImageHdu, Value, encode};
    let mut h = Header::default();
    let keys = [
        ("TGROUP", Value::Float(rng.unit() * 20.0)),
        ("NGROUPS", Value::Int(rng.range(0, 8) as i64)),
        ("NINTS", Value::Int(rng.range(0, 3) as i64)),
        ("NFRAMES", Value::Int(1)),
        (
            "BUNIT",
            Value::Str(rng.pick(&["DN", "electrons", "Jy"]).to_string()),
        ),
        ("GAIN", Value::Float(value(rng))),
        ("RDNOISE", Value::Float(value(rng))),
        ("ADCBITS", Value::Int(rng.range(0, 40) as i64)),
        ("CDSDONE", Value::Bool(rng.one_in(2))),
    ];
    for (k, v) in keys {
        if !rng.one_in(5) {
            h.set(k, v, "");
        }
    }
    let ints = rng.range(1, 3);
    let mut shape = vec![rng.range(1, 6), rng.range(1, 5), rng.range(1, 5)];
    if rng.one_in(2) {
        shape.insert(0, ints);
    }
    let n: usize = shape.iter().product();
    let data: Vec<f32> = (0..n).map(|_| value(rng) as f32).collect();
    let data = ndarray::ArrayD::from_shape_vec(ndarray::IxDyn(&shape), data).ok();
    let mut bytes = encode(&[
        ImageHdu {
            name: String::new(),
            header: h,
            data: None,
        },
        ImageHdu {
            name: "SCI".into(),
            header: Header::default(),
            data,
        },
    ]);
    if rng.one_in(4) {
        // a structural card of the SCI header rewritten
        let card = format!(
            "{:<8}= {:>20}",
            rng.pick(&[
                "BITPIX", "NAXIS", "NAXIS1", "NAXIS3", "NAXIS4", "PCOUNT", "GCOUNT"
            ]),
            rng.pick(&[
                "8",
                "16",
                "-16",
                "0",
                "999",
                "9223372036854775807",
                "-1",
                "'x'"
            ])
        );
        let at = 2880 + 80 * rng.range(1, 8);
        if at + card.len() <= bytes.len() {
            bytes[at..at + card.len()].copy_from_slice(card.as_bytes());
        }
    }
    bytes
}
