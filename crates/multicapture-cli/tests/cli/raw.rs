//! Camera raw files (`docs/raw.md`): without the `raw` feature one clear
//! line says how to rebuild; with it, `info` describes the real files in
//! `../shared/data/raw` and a burst of them reconstructs in colour. The
//! tests that need `../shared` are ignored (`cargo test --features raw --
//! --ignored` runs them).

use crate::util::fails;
#[cfg(feature = "raw")]
use crate::util::ok;

#[cfg(not(feature = "raw"))]
#[test]
fn without_the_feature_a_raw_file_says_to_rebuild() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    std::fs::write(dir.join("frame.DNG"), b"not read").unwrap();
    for cmd in ["info", "reconstruct"] {
        let mut args = vec![cmd, "frame.DNG"];
        if cmd == "reconstruct" {
            args.extend(["--out", "out.exr"]);
        }
        fails(dir, &args, &["frame.DNG", "--features raw"]);
    }
    std::fs::create_dir(dir.join("burst")).unwrap();
    std::fs::write(dir.join("burst/f1.kdc"), b"x").unwrap();
    fails(
        dir,
        &["reconstruct", "burst", "--out", "out.exr"],
        &["f1.kdc", "--features raw"],
    );
}

#[cfg(feature = "raw")]
fn shared_raw(name: &str) -> std::path::PathBuf {
    let p = std::path::PathBuf::from(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../../shared/data/raw"
    ))
    .join(name);
    assert!(
        p.exists(),
        "this test needs {} (../shared/data/raw beside the checkout), which is absent",
        p.display()
    );
    p
}

/// A folder `burst` in `dir` of `n` copies of the Kodak DC50 frame.
#[cfg(feature = "raw")]
fn kdc_burst(dir: &std::path::Path, n: usize) -> std::path::PathBuf {
    let kdc = shared_raw("kodak_dc50/RAW_KODAK_DC50.KDC");
    let burst = dir.join("burst");
    std::fs::create_dir(&burst).unwrap();
    for k in 1..=n {
        std::fs::copy(&kdc, burst.join(format!("f{k}.KDC"))).unwrap();
    }
    burst
}

#[cfg(feature = "raw")]
#[test]
#[ignore = "needs ../shared/data/raw"]
fn info_describes_the_real_raw_files() {
    let tmp = tempfile::tempdir().unwrap();
    let kdc = shared_raw("kodak_dc50/RAW_KODAK_DC50.KDC");
    let out = ok(tmp.path(), &["info", kdc.to_str().unwrap()]).stdout;
    for want in [
        "512 x 768 pixels",
        "Bayer mosaic GRBG",
        "white level 16383",
        "not a stack: one raw file is one capture",
    ] {
        assert!(out.contains(want), "lacks '{want}':\n{out}");
    }
    let dng = shared_raw("lg_h815_linear_dng/sample_1mp.dng");
    let out = ok(tmp.path(), &["info", dng.to_str().unwrap()]).stdout;
    for want in ["338 x 600 pixels", "LinearRaw, 3 samples", "not a stack:"] {
        assert!(out.contains(want), "lacks '{want}':\n{out}");
    }
    let burst = kdc_burst(tmp.path(), 3);
    let out = ok(tmp.path(), &["info", burst.to_str().unwrap()]).stdout;
    for want in [
        "a destructive burst of 3 captures",
        "gain and read noise: not known",
        "(4, 512, 768)",
        "colour filter array: GRBG",
    ] {
        assert!(out.contains(want), "lacks '{want}':\n{out}");
    }
}

#[cfg(feature = "raw")]
#[test]
#[ignore = "needs ../shared/data/raw"]
fn a_raw_burst_reconstructs_in_colour_and_bad_bursts_fail_cleanly() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    kdc_burst(dir, 2);
    // the files give no gain or read noise: a clear line, then --meta
    fails(
        dir,
        &["reconstruct", "burst", "--out", "o.exr"],
        &["gain_e_per_dv", "--meta", "--calibrate"],
    );
    crate::util::write_json(
        &dir.join("cal.json"),
        &serde_json::json!({"gain_e_per_dv": 2.0, "read_noise_e": 5.0}),
    );
    let args = [
        "reconstruct",
        "burst",
        "--meta",
        "cal.json",
        "--motion",
        "none",
        "--out",
        "o.npy",
        "--quiet",
    ];
    ok(dir, &args);
    let rgb = crate::util::read_npy(&dir.join("o.npy"));
    assert_eq!(rgb.shape(), &[512, 768, 3]);
    // two identical frames: the image is the frame at 2 tau, demosaicked,
    // and bilinear demosaicking keeps each channel's mean, so (R + 2G + B)
    // / 4 is the mosaic's mean, 2768.9 DV (LibRaw's figure), twice; the few
    // pixels at the white level have no estimate (NaN)
    let unknown = rgb.iter().filter(|v| !v.is_finite()).count();
    assert!(unknown <= 10, "{unknown} values not finite");
    let channel_mean = |ch: usize| {
        let c = rgb.index_axis(ndarray::Axis(2), ch);
        let finite: Vec<f64> = c
            .iter()
            .filter(|v| v.is_finite())
            .map(|&v| f64::from(v))
            .collect();
        finite.iter().sum::<f64>() / finite.len() as f64
    };
    let mosaic_mean = (channel_mean(0) + 2.0 * channel_mean(1) + channel_mean(2)) / 4.0;
    assert!(
        (mosaic_mean / 2.0 / 2768.9 - 1.0).abs() < 0.02,
        "{mosaic_mean}"
    );
    // a meta that contradicts the files
    crate::util::write_json(&dir.join("bad.json"), &serde_json::json!({"cfa": "RGGB"}));
    fails(
        dir,
        &[
            "reconstruct",
            "burst",
            "--meta",
            "bad.json",
            "--out",
            "o2.exr",
        ],
        &["bad.json", "cfa", "GRBG"],
    );
    // the files of a burst given one by one: the same image
    let files = ["burst/f1.KDC", "burst/f2.KDC"];
    let mut args2 = vec!["reconstruct"];
    args2.extend(files);
    args2.extend([
        "--meta", "cal.json", "--motion", "none", "--out", "o1.npy", "--quiet",
    ]);
    ok(dir, &args2);
    assert_eq!(
        std::fs::read(dir.join("o1.npy")).unwrap(),
        std::fs::read(dir.join("o.npy")).unwrap()
    );
    // a burst of files that differ
    let dng = shared_raw("lg_h815_linear_dng/sample_1mp.dng");
    std::fs::copy(&dng, dir.join("burst/f3.dng")).unwrap();
    fails(
        dir,
        &[
            "reconstruct",
            "burst",
            "--meta",
            "cal.json",
            "--out",
            "o3.exr",
        ],
        &["f3.dng", "size", "f1.KDC", "same size"],
    );
}

#[cfg(not(feature = "raw"))]
#[test]
fn without_the_feature_a_dng_output_says_to_rebuild() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    crate::util::simulate(dir, "s", &[]);
    // refused before any work, with nothing written
    fails(
        dir,
        &["reconstruct", "s.npy", "--out", "o.dng"],
        &["o.dng", "--features raw", ".exr"],
    );
    fails(
        dir,
        &[
            "reconstruct",
            "s.npy",
            "--out-dir",
            "out",
            "--format",
            "dng",
        ],
        &["--features raw"],
    );
    assert!(!dir.join("o.dng").exists() && !dir.join("out").exists());
}

/// `reconstruct --out NAME.dng`: a colour stack gives a 3-sample linear
/// DNG, a monochrome one a 1-sample one, and `info` reads them back (the
/// numbers' round trip is the library's test
/// `a_linear_dng_round_trips_within_its_quantization`).
#[cfg(feature = "raw")]
#[test]
fn reconstruct_writes_linear_dngs_that_read_back() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    crate::util::simulate(dir, "c", &["--cfa", "RGGB"]);
    crate::util::simulate(dir, "g", &[]);
    for (stack, samples) in [("c", "3 samples"), ("g", "1 samples")] {
        let out = format!("{stack}.dng");
        ok(
            dir,
            &[
                "reconstruct",
                &format!("{stack}.npy"),
                "--out",
                &out,
                "--quiet",
            ],
        );
        let info = ok(dir, &["info", &out]).stdout;
        for want in [
            "24 x 24 pixels",
            &format!("LinearRaw, {samples}"),
            "multicapture reconstruction",
        ] {
            assert!(info.contains(want), "{stack}: lacks '{want}':\n{info}");
        }
    }
}
