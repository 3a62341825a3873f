//! Up-the-ramp FITS in and out: `simulate --out NAME.fits` writes the 4-D
//! layout, which `reconstruct` reads as the same stack as `.npy` (the same
//! image, byte for byte), and `reconstruct --out NAME.fits` writes the rate.

use crate::util::{command, fails_with, ok};

#[test]
fn a_simulated_fits_ramp_gives_the_npy_stacks_image() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let sim = |out: &str| {
        ok(
            dir,
            &[
                "simulate",
                "--scene",
                "chart:dead-leaves",
                "--window",
                "60,60,40,40",
                "--motion",
                "linear:4,4",
                "--seed",
                "3",
                "--quiet",
                "--out",
                out,
            ],
        )
    };
    sim("s.npy");
    sim("f.fits");
    let bytes = std::fs::read(dir.join("f.fits")).unwrap();
    assert_eq!(bytes.len() % 2880, 0);
    assert!(String::from_utf8_lossy(&bytes[..2880]).contains("NGROUPS =                   17"));
    let info = ok(dir, &["info", "f.fits"]).stdout;
    assert!(info.contains("(17, 40, 40)"), "{info}");
    for s in ["s.npy", "f.fits"] {
        ok(
            dir,
            &["reconstruct", s, "--out", &format!("{s}.npy"), "--quiet"],
        );
    }
    assert_eq!(
        std::fs::read(dir.join("s.npy.npy")).unwrap(),
        std::fs::read(dir.join("f.fits.npy")).unwrap()
    );
    let r = ok(dir, &["reconstruct", "f.fits", "--out", "rate.fits"]);
    assert!(r.stderr.contains("rate.fits"), "{}", r.stderr);
    let rate = std::fs::read(dir.join("rate.fits")).unwrap();
    let head = String::from_utf8_lossy(&rate[..2880]).to_string();
    assert!(
        head.contains("photocurrent rate image") && head.contains("EFFEXPTM"),
        "{head}"
    );
    // bad FITS is one clear line, no output
    std::fs::write(dir.join("bad.fits"), b"SIMPLE  =").unwrap();
    fails_with(
        dir,
        command(dir, &["reconstruct", "bad.fits", "--out", "x.npy"]),
        &["bad.fits", "2880"],
    );
}

/// Two integrations: a .fits output is a rate cube with one plane each;
/// another output holds the first, with a warning.
#[test]
fn every_integration_goes_into_the_rate_cube() {
    use multicapture::io::fits::{Fits, Header, ImageHdu, Value, encode};
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let mut h = Header::default();
    for (k, v) in [
        ("TGROUP", Value::Float(10.0)),
        ("BUNIT", Value::Str("DN".into())),
        ("GAIN", Value::Float(2.0)),
        ("RDNOISE", Value::Float(3.0)),
    ] {
        h.set(k, v, "");
    }
    // integration i: pixel (r, c) collects 10 (i + 1) + r + c DN per group
    let ramp = ndarray::ArrayD::from_shape_fn(ndarray::IxDyn(&[2, 6, 4, 5]), |x| {
        (100 + x[1] * (10 * (x[0] + 1) + x[2] + x[3])) as f32
    });
    let bytes = encode(&[
        ImageHdu {
            name: String::new(),
            header: h,
            data: None,
        },
        ImageHdu {
            name: "SCI".into(),
            header: Header::default(),
            data: Some(ramp),
        },
    ]);
    std::fs::write(dir.join("two.fits"), bytes).unwrap();
    ok(
        dir,
        &[
            "reconstruct",
            "two.fits",
            "--motion",
            "none",
            "--out",
            "r.fits",
            "--quiet",
        ],
    );
    let f = Fits::read(&dir.join("r.fits")).unwrap();
    let sci = f.find("SCI").unwrap();
    assert_eq!(sci.shape, vec![2, 4, 5]);
    let rate = f.image_f64(sci).unwrap();
    // noise-free ramps: the rate is the slope over TGROUP
    for ((i, r, c), want) in [((0, 0, 0), 1.0), ((1, 3, 4), 2.7)] {
        let got = rate[[i, r, c]];
        assert!((got - want).abs() < 1e-3, "{got} {want}");
    }
    let r = ok(
        dir,
        &[
            "reconstruct",
            "two.fits",
            "--motion",
            "none",
            "--out",
            "r.npy",
        ],
    );
    assert!(r.stderr.contains("2 integrations"), "{}", r.stderr);
}

/// A ramp without GAIN and RDNOISE keywords is refused (one line saying how
/// to calibrate); `--calibrate` measures them from all its integrations and
/// every plane of the rate cube gets them (here two copies of one simulated
/// integration: the same plane twice).
#[test]
fn calibrate_measures_every_integration() {
    use multicapture::io::fits::{Header, ImageHdu, Value, encode};
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    ok(
        dir,
        &[
            "simulate",
            "--scene",
            "chart:dead-leaves",
            "--window",
            "1,1,64,64",
            "--captures",
            "24",
            "--read-noise",
            "12",
            "--adc-bits",
            "14",
            "--seed",
            "2",
            "--quiet",
            "--out",
            "s.npy",
        ],
    );
    let l = multicapture::io::stack_file::read_stack(&dir.join("s.npy"), None).unwrap();
    let one = l.stack.data().to_owned().into_dyn();
    let two = ndarray::stack(ndarray::Axis(0), &[one.view(), one.view()]).unwrap();
    let mut h = Header::default();
    for (k, v) in [
        ("TGROUP", Value::Float(0.01)),
        ("ADCBITS", Value::Int(14)),
        ("CDSDONE", Value::Bool(true)),
        ("ADCROUND", Value::Str("floor".into())),
        ("ADCCLIPS", Value::Bool(false)),
    ] {
        h.set(k, v, "");
    }
    let bytes = encode(&[
        ImageHdu {
            name: String::new(),
            header: h,
            data: None,
        },
        ImageHdu {
            name: "SCI".into(),
            header: Header::default(),
            data: Some(two),
        },
    ]);
    std::fs::write(dir.join("u.fits"), bytes).unwrap();
    fails_with(
        dir,
        command(
            dir,
            &[
                "reconstruct",
                "u.fits",
                "--motion",
                "none",
                "--out",
                "x.fits",
            ],
        ),
        &["gain_e_per_dv and read_noise_e null", "calibrate"],
    );
    let r = ok(
        dir,
        &[
            "reconstruct",
            "u.fits",
            "--calibrate",
            "--motion",
            "none",
            "--out",
            "r.fits",
        ],
    );
    assert!(
        r.stderr.contains("--calibrate: gain_e_per_dv"),
        "{}",
        r.stderr
    );
    let f = multicapture::io::fits::Fits::read(&dir.join("r.fits")).unwrap();
    let sci = f.image_f64(f.find("SCI").unwrap()).unwrap();
    let var = f.image_f64(f.find("VAR").unwrap()).unwrap();
    assert_eq!(sci.shape(), &[2, 64, 64]);
    assert_eq!(
        sci.index_axis(ndarray::Axis(0), 0),
        sci.index_axis(ndarray::Axis(0), 1)
    );
    assert_eq!(
        var.index_axis(ndarray::Axis(0), 0),
        var.index_axis(ndarray::Axis(0), 1)
    );
}
