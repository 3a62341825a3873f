//! Up-the-ramp stacks in FITS, in and out (issue 20; the layout of JWST's
//! level-1 "uncal" files and level-2 "rate" files, on the [`super::fits`]
//! reader and writer).
//!
//! # A ramp in
//!
//! The ramp is the `SCI` image extension (else the primary HDU's image):
//! 4-D `(integrations, groups, rows, cols)` (FITS `NAXIS1..4` = cols, rows,
//! groups, integrations) or 3-D `(groups, rows, cols)`, any `BITPIX` with
//! `BZERO`/`BSCALE` applied. Each integration is one non-destructive stack:
//! group 1 is its reference read (the reset level plus the charge to the
//! first read, as JWST's groups are) and groups 2..`NGROUPS` its captures,
//! `tau_s` the group time `TGROUP`, `cds_applied` false (group 1 is
//! subtracted). A group that averages `NFRAMES` frames is one read: the
//! read noise a sidecar gives is that of one group.
//!
//! The numbers come from a sidecar `NAME.json` beside the file when there
//! is one (or `--meta`), else from the keywords: `TGROUP` (seconds,
//! required), `BUNIT` (`DN` or `electrons`), `GAIN` (e-/DN) and `RDNOISE`
//! (e- per group), each null without its keyword (then `calibrate`
//! measures them), `ADCBITS` (16 for unsigned 16-bit data), `FULLWELL`
//! (e-), and the ones [`write_ramp`] adds: `CDSDONE` (group 1 already
//! subtracted), `ADCROUND` (`floor` or `round`), `ADCCLIPS`. `NGROUPS`, `NINTS` and `NFRAMES` are checked against the array
//! where present. A group data-quality plane (`GROUPDQ`) is not used yet:
//! saturation is found from the charge as for every stack.
//!
//! # A ramp out, a rate out
//!
//! [`write_ramp`] writes a stack as one integration (`NINTS = 1`, `NGROUPS`
//! = reads including the reference, `NFRAMES = 1`, `TGROUP`, `BUNIT`, and
//! the sidecar's numbers as keywords). [`write_rate`] writes a
//! reconstruction as a rate image: `SCI` the photocurrent in `BUNIT`/s
//! (DN/s or electrons/s: the image in DV at the full exposure divided by
//! `N * tau_s`) and, where the estimator gives one, `VAR` its variance in
//! (`BUNIT`/s)^2, with a primary header that says what they are.

use std::path::Path;

use ndarray::{Array3, ArrayD, Axis, IxDyn};

use super::fits::{Fits, Header, ImageHdu, Value};
use crate::error::{Error, Result};
use crate::estimate::Reconstruction;
use crate::stack::{CaptureStack, FORMAT_NAME, FORMAT_VERSION, StackMeta, Units};

/// The integrations of a ramp file, each `(groups, rows, cols)`, and the
/// primary header merged with the data HDU's (the data HDU's cards win).
pub struct Ramp {
    /// One array per integration.
    pub integrations: Vec<Array3<f32>>,
    /// The keywords.
    pub header: Header,
}

/// Reads the ramp of `path` (see the module docs), checking its size
/// against the memory limit first.
pub fn read_ramp(path: &Path) -> Result<Ramp> {
    let fits = Fits::read(path)?;
    let hdu = fits
        .find("SCI")
        .or_else(|| fits.hdus.first().filter(|h| !h.is_empty()))
        .ok_or_else(|| {
            Error::format(
                path,
                "no ramp: neither a SCI image extension nor a primary image",
            )
        })?;
    let shape = hdu.shape.clone();
    let (ints, groups, rows, cols) = match shape.as_slice() {
        [i, g, r, c] => (*i, *g, *r, *c),
        [g, r, c] => (1, *g, *r, *c),
        other => {
            return Err(Error::format(
                path,
                format!(
                    "the ramp ({}) has shape {other:?}; valid: (integrations, groups, rows, cols) or (groups, rows, cols)",
                    hdu.name
                ),
            ));
        }
    };
    let mut header = fits.hdus[0].header.clone();
    for c in &hdu.header.cards {
        header.set(&c.key, c.value.clone(), &c.comment);
    }
    for (key, have) in [("NINTS", ints), ("NGROUPS", groups)] {
        if let Some(n) = header.number(key)
            && n != have as f64
        {
            return Err(Error::format(
                path,
                format!("{key} = {n} but the ramp has {have}; they must agree"),
            ));
        }
    }
    if groups < 3 {
        return Err(Error::format(
            path,
            format!("{groups} groups: need a reference group plus at least 2 (NGROUPS >= 3)"),
        ));
    }
    let data = fits
        .image_f64(hdu)
        .map_err(|m| Error::format(path, m))?
        .into_shape_with_order(IxDyn(&[ints, groups, rows, cols]))
        .map_err(|e| Error::format(path, e.to_string()))?;
    let integrations = data
        .axis_iter(Axis(0))
        .map(|a| {
            a.mapv(|v| v as f32)
                .into_dimensionality::<ndarray::Ix3>()
                .map_err(|e| Error::format(path, e.to_string()))
        })
        .collect::<Result<_>>()?;
    Ok(Ramp {
        integrations,
        header,
    })
}

/// The sidecar a ramp's keywords give (see the module docs), as JSON text
/// for [`super::stack_file::parse_sidecar_partial`]; `path` names the file
/// in errors.
pub fn sidecar_from_keywords(header: &Header, path: &Path) -> Result<String> {
    let tau = header.number("TGROUP").ok_or_else(|| {
        Error::format(
            path,
            "no TGROUP keyword (the group time, seconds) and no sidecar NAME.json beside the file",
        )
    })?;
    let units = match header
        .string("BUNIT")
        .map(|s| s.trim().to_ascii_lowercase())
    {
        None => "dv",
        Some(u) if u == "dn" || u == "adu" || u == "counts" => "dv",
        Some(u) if u.starts_with("electron") || u == "e-" || u == "e" => "electrons",
        Some(u) => {
            return Err(Error::format(
                path,
                format!("BUNIT '{u}'; valid: DN (or ADU, counts) or electrons"),
            ));
        }
    };
    let num = |k: &str| {
        header
            .number(k)
            .map_or(serde_json::Value::Null, |v| serde_json::json!(v))
    };
    let adc_bits = header.number("ADCBITS").map(|b| b as u32).or_else(|| {
        (header.number("BITPIX") == Some(16.0) && header.number("BZERO") == Some(32768.0))
            .then_some(16)
    });
    let v = serde_json::json!({
        "format": FORMAT_NAME,
        "version": FORMAT_VERSION,
        "mode": "nondestructive",
        "units": units,
        "tau_s": tau,
        "read_noise_e": num("RDNOISE"),
        "gain_e_per_dv": if units == "electrons" { serde_json::json!(1.0) } else { num("GAIN") },
        "adc_bits": adc_bits,
        "full_well_e": num("FULLWELL"),
        "cds_applied": matches!(header.get("CDSDONE"), Some(Value::Bool(true))),
        "adc_rounding": match header.string("ADCROUND").map(str::trim) {
            Some("floor") => "floor",
            _ => "round",
        },
        "adc_clips": !matches!(header.get("ADCCLIPS"), Some(Value::Bool(false))),
    });
    Ok(v.to_string())
}

/// Writes `stack` as a one-integration ramp (see the module docs).
pub fn write_ramp(path: &Path, stack: &CaptureStack) -> Result<()> {
    let bytes = encode_ramp(path, stack)?;
    super::atomic::write_atomic(path, |w| {
        use std::io::Write;
        w.write_all(&bytes).map_err(|e| Error::io(path, e))
    })
}

/// The bytes [`write_ramp`] writes; `path` names the file in errors.
pub fn encode_ramp(path: &Path, stack: &CaptureStack) -> Result<Vec<u8>> {
    let meta = stack.meta();
    let mut h = Header::default();
    let (n, rows, cols) = (stack.captures(), stack.rows(), stack.cols());
    h.set("ORIGIN", Value::Str("multicapture".into()), "written by");
    h.set("NINTS", Value::Int(1), "integrations");
    h.set(
        "NGROUPS",
        Value::Int((n + 1) as i64),
        "groups per integration, the reference read included",
    );
    h.set("NFRAMES", Value::Int(1), "frames averaged per group");
    h.set(
        "TGROUP",
        Value::Float(meta.tau_s),
        "[s] time between groups",
    );
    h.set(
        "EFFINTTM",
        Value::Float(meta.tau_s * n as f64),
        "[s] from the reference read to the last",
    );
    h.set(
        "BUNIT",
        Value::Str(match meta.units {
            Units::Dv => "DN".into(),
            Units::Electrons => "electrons".into(),
        }),
        "units of the ramp",
    );
    h.set(
        "GAIN",
        Value::Float(meta.gain_e_per_dv),
        "[e-/DN] conversion gain",
    );
    h.set(
        "RDNOISE",
        Value::Float(meta.read_noise_e),
        "[e-] read noise of one group",
    );
    if let Some(b) = meta.adc_bits {
        h.set("ADCBITS", Value::Int(i64::from(b)), "ADC bit depth");
    }
    if let Some(fw) = meta.full_well_e {
        h.set("FULLWELL", Value::Float(fw), "[e-] full well");
    }
    h.set(
        "CDSDONE",
        Value::Bool(meta.cds_applied),
        "group 1 already subtracted from every group",
    );
    h.set(
        "ADCROUND",
        Value::Str(match meta.adc_rounding {
            crate::stack::AdcRounding::Floor => "floor".into(),
            crate::stack::AdcRounding::Round => "round".into(),
        }),
        "ADC quantizer: floor or round",
    );
    h.set(
        "ADCCLIPS",
        Value::Bool(meta.adc_clips),
        "top ADC code means clipped",
    );
    let data = stack
        .data()
        .as_standard_layout()
        .into_owned()
        .into_shape_with_order(IxDyn(&[1, n + 1, rows, cols]))
        .map_err(|e| Error::format(path, e.to_string()))?;
    Ok(super::fits::encode(&[
        ImageHdu {
            name: String::new(),
            header: h,
            data: None,
        },
        ImageHdu {
            name: "SCI".into(),
            header: Header::default(),
            data: Some(data),
        },
    ]))
}

/// Writes a reconstruction of `stack` as a rate image (see the module
/// docs); `what` says how it was made (estimator and motion), for the
/// header.
pub fn write_rate(
    path: &Path,
    recs: &[&Reconstruction],
    meta: &StackMeta,
    captures: usize,
    what: &str,
) -> Result<()> {
    let bytes = encode_rate(recs, meta, captures, what)?;
    super::atomic::write_atomic(path, |w| {
        use std::io::Write;
        w.write_all(&bytes).map_err(|e| Error::io(path, e))
    })
}

/// The bytes [`write_rate`] writes: one integration a `(rows, cols)` image,
/// several a `(integrations, rows, cols)` cube.
pub fn encode_rate(
    recs: &[&Reconstruction],
    meta: &StackMeta,
    captures: usize,
    what: &str,
) -> Result<Vec<u8>> {
    let Some(first) = recs.first() else {
        return Err(Error::param("integrations", "none to write"));
    };
    let exposure = meta.tau_s * captures as f64;
    let unit = match meta.units {
        Units::Dv => "DN/s",
        Units::Electrons => "electrons/s",
    };
    let mut h = Header::default();
    h.set("ORIGIN", Value::Str("multicapture".into()), "written by");
    h.set(
        "CONTENT",
        Value::Str("photocurrent rate image".into()),
        "SCI rate, VAR its variance",
    );
    h.set("METHOD", Value::Str(what.into()), "estimator and motion");
    h.set(
        "TGROUP",
        Value::Float(meta.tau_s),
        "[s] time between groups",
    );
    h.set(
        "NGROUPS",
        Value::Int((captures + 1) as i64),
        "groups of the ramp",
    );
    h.set(
        "EFFEXPTM",
        Value::Float(exposure),
        "[s] exposure the rate is over",
    );
    h.set(
        "GAIN",
        Value::Float(meta.gain_e_per_dv),
        "[e-/DN] conversion gain",
    );
    h.set(
        "NINTS",
        Value::Int(recs.len() as i64),
        "integrations (planes of SCI and VAR)",
    );
    // image_dv is DV at the full exposure: to stored units per second
    let scale = meta.gain_e_per_dv / meta.electrons_per_unit() / exposure;
    let cube =
        |plane: &dyn Fn(&Reconstruction) -> Option<ndarray::ArrayD<f32>>| -> Option<ArrayD<f32>> {
            let planes: Vec<ArrayD<f32>> = recs.iter().map(|r| plane(r)).collect::<Option<_>>()?;
            if planes.len() == 1 {
                return planes.into_iter().next();
            }
            let views: Vec<_> = planes.iter().map(|p| p.view()).collect();
            ndarray::stack(Axis(0), &views).ok()
        };
    let sci = cube(&|r| {
        Some(
            r.image_dv
                .mapv(|v| (f64::from(v) * scale) as f32)
                .into_dyn(),
        )
    })
    .ok_or_else(|| Error::param("integrations", "of different sizes"))?;
    let var = cube(&|r| {
        r.variance_dv2
            .as_ref()
            .map(|v| v.mapv(|v| (f64::from(v) * scale * scale) as f32).into_dyn())
    });
    let _ = first;
    let mut sci_h = Header::default();
    sci_h.set("BUNIT", Value::Str(unit.into()), "photocurrent rate");
    let mut hdus = vec![
        ImageHdu {
            name: String::new(),
            header: h,
            data: None,
        },
        ImageHdu {
            name: "SCI".into(),
            header: sci_h,
            data: Some(sci),
        },
    ];
    if let Some(var) = var {
        let mut var_h = Header::default();
        var_h.set(
            "BUNIT",
            Value::Str(format!("({unit})^2")),
            "variance of the rate",
        );
        hdus.push(ImageHdu {
            name: "VAR".into(),
            header: var_h,
            data: Some(var),
        });
    }
    Ok(super::fits::encode(&hdus))
}

/// The rate image of a file [`write_rate`] wrote: `SCI` as `(rows, cols)`.
pub fn read_rate(path: &Path) -> Result<ArrayD<f64>> {
    let fits = Fits::read(path)?;
    let sci = fits
        .find("SCI")
        .ok_or_else(|| Error::format(path, "no SCI extension"))?;
    fits.image_f64(sci).map_err(|m| Error::format(path, m))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::io::stack_file::{read_stack, write_stack};
    use crate::pipeline::{EstimatorKind, MotionMethod, ReconstructOptions, reconstruct};
    use crate::simulate::{Chart, SceneSpec, SimConfig, simulate};

    fn simulated() -> crate::simulate::Simulation {
        let mut cfg = SimConfig::paper_setup(SceneSpec::Chart(Chart::DeadLeaves), 60, 60, 4);
        cfg.window = Some(crate::simulate::Window {
            row: 60,
            col: 60,
            rows: 24,
            cols: 20,
        });
        cfg.border = None;
        simulate(&cfg, &crate::NoProgress).unwrap()
    }

    /// A simulated 4-D ramp in FITS reads back as the stack written as
    /// .npy, to the bit and with the same sidecar, with the sidecar beside
    /// it or from its keywords alone, and gives the same rate image.
    #[test]
    fn a_fits_ramp_is_the_npy_stack() {
        let sim = simulated();
        let dir = tempfile::tempdir().unwrap();
        let (npy, fits) = (dir.path().join("s.npy"), dir.path().join("f.fits"));
        write_stack(&npy, &sim.stack, Some(&sim.truth)).unwrap();
        write_stack(&fits, &sim.stack, Some(&sim.truth)).unwrap();
        let a = read_stack(&npy, None).unwrap();
        let b = read_stack(&fits, None).unwrap();
        assert_eq!(a.stack.data(), b.stack.data());
        assert_eq!(a.stack.meta().tau_s, b.stack.meta().tau_s);
        assert!(b.truth.is_some() && b.other_integrations.is_empty());
        // the 4-D layout and the keywords
        let f = Fits::read(&fits).unwrap();
        let sci = f.find("SCI").unwrap();
        assert_eq!(sci.shape, vec![1, 17, 24, 20]);
        let h = &f.hdus[0].header;
        assert_eq!(h.number("NGROUPS"), Some(17.0));
        assert_eq!(h.number("NINTS"), Some(1.0));
        assert_eq!(h.number("NFRAMES"), Some(1.0));
        assert_eq!(h.number("TGROUP"), Some(0.01));
        // without the sidecar, from the keywords
        std::fs::remove_file(dir.path().join("f.json")).unwrap();
        let c = read_stack(&fits, None).unwrap();
        let opts = ReconstructOptions {
            motion: MotionMethod::Auto,
            estimator: EstimatorKind::Blue,
        };
        let ra = reconstruct(&a.stack, None, &opts, &crate::NoProgress).unwrap();
        let rc = reconstruct(&c.stack, None, &opts, &crate::NoProgress).unwrap();
        assert_eq!(ra.reconstruction.image_dv, rc.reconstruction.image_dv);
        // the rate: DV at the full exposure over N tau
        let out = dir.path().join("r.fits");
        write_rate(
            &out,
            &[&ra.reconstruction],
            a.stack.meta(),
            16,
            "blue, auto",
        )
        .unwrap();
        let rate = read_rate(&out).unwrap();
        for (r, i) in rate.iter().zip(ra.reconstruction.image_dv.iter()) {
            let want = f64::from(*i) / 0.16;
            assert!((r - want).abs() <= 1e-6 * want.abs().max(1.0), "{r} {want}");
        }
        let f = Fits::read(&out).unwrap();
        assert_eq!(f.find("SCI").unwrap().header.string("BUNIT"), Some("DN/s"));
        assert_eq!(
            f.find("VAR").unwrap().header.string("BUNIT"),
            Some("(DN/s)^2")
        );
        assert_eq!(
            f.hdus[0].header.string("CONTENT"),
            Some("photocurrent rate image")
        );
    }

    /// Two integrations: each a stack; NGROUPS that disagrees with the
    /// array, too few groups and no TGROUP are errors naming the file.
    #[test]
    fn integrations_and_keyword_checks() {
        let ramp = ArrayD::from_shape_fn(IxDyn(&[2, 4, 3, 5]), |i| {
            (i[0] * 7 + i[1] * 100 + i[2] + i[3]) as f32
        });
        let file = |cards: &[(&str, Value)], data: ArrayD<f32>| {
            let mut header = Header::default();
            for (k, v) in cards {
                header.set(k, v.clone(), "");
            }
            crate::io::fits::encode(&[
                ImageHdu {
                    name: String::new(),
                    header,
                    data: None,
                },
                ImageHdu {
                    name: "SCI".into(),
                    header: Header::default(),
                    data: Some(data),
                },
            ])
        };
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("r.fits");
        let good = [
            ("TGROUP", Value::Float(10.7)),
            ("NGROUPS", Value::Int(4)),
            ("BUNIT", Value::Str("DN".into())),
            ("GAIN", Value::Float(2.0)),
            ("RDNOISE", Value::Float(5.0)),
        ];
        std::fs::write(&p, file(&good, ramp.clone())).unwrap();
        let l = read_stack(&p, None).unwrap();
        assert_eq!(l.other_integrations.len(), 1);
        assert_eq!(l.stack.captures(), 3);
        assert_eq!(l.other_integrations[0].data()[[1, 0, 0]], 107.0);
        assert!(!l.stack.meta().cds_applied);
        // without GAIN and RDNOISE: uncalibrated
        std::fs::write(&p, file(&good[..3], ramp.clone())).unwrap();
        let e = read_stack(&p, None).unwrap_err().to_string();
        assert!(e.contains("null") && e.contains("calibrate"), "{e}");
        let bad_groups = [("TGROUP", Value::Float(1.0)), ("NGROUPS", Value::Int(5))];
        std::fs::write(&p, file(&bad_groups, ramp.clone())).unwrap();
        let e = read_stack(&p, None).unwrap_err().to_string();
        assert!(e.contains("NGROUPS = 5") && e.contains("r.fits"), "{e}");
        std::fs::write(&p, file(&[("NGROUPS", Value::Int(4))], ramp.clone())).unwrap();
        assert!(
            read_stack(&p, None)
                .unwrap_err()
                .to_string()
                .contains("TGROUP")
        );
        let short = ramp.slice_move(ndarray::s![.., ..2, .., ..]).into_dyn();
        std::fs::write(&p, file(&good[..1], short.to_owned())).unwrap();
        assert!(read_stack(&p, None).unwrap_err().to_string().contains("3"));
    }
}
