//! `calibrate`, `reconstruct --calibrate` and `simulate --withhold`: a
//! stack whose sidecar leaves gain and read noise null is refused with a
//! line that says what to do, calibrated from its own reads, and written
//! back with the numbers and their standard errors.

use serde_json::Value;

use crate::util::{command, fails_with, ok};

fn sidecar(dir: &std::path::Path, name: &str) -> Value {
    serde_json::from_str(&std::fs::read_to_string(dir.join(name)).unwrap()).unwrap()
}

#[test]
fn calibrate_fills_a_withheld_sidecar() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    ok(
        dir,
        &[
            "simulate",
            "--scene",
            "chart:dead-leaves",
            "--window",
            "1,1,96,96",
            "--captures",
            "24",
            "--read-noise",
            "12",
            "--adc-bits",
            "14",
            "--withhold",
            "gain,read-noise",
            "--seed",
            "4",
            "--quiet",
            "--out",
            "s.npy",
        ],
    );
    let v = sidecar(dir, "s.json");
    assert!(v["gain_e_per_dv"].is_null() && v["read_noise_e"].is_null());
    let (g0, r0) = (
        v["truth"]["gain_e_per_dv"].as_f64().unwrap(),
        v["truth"]["read_noise_e"].as_f64().unwrap(),
    );
    assert_eq!(r0, 12.0);
    // an uncalibrated stack is refused, saying how to calibrate it
    fails_with(
        dir,
        command(dir, &["reconstruct", "s.npy", "--out", "x.npy", "--quiet"]),
        &["gain_e_per_dv and read_noise_e null", "calibrate"],
    );
    // --no-write changes no sidecar; --json is one object with the numbers
    let before = std::fs::read(dir.join("s.json")).unwrap();
    let r = ok(dir, &["calibrate", "s.npy", "--json", "--no-write"]);
    assert_eq!(std::fs::read(dir.join("s.json")).unwrap(), before);
    let j: Value = serde_json::from_str(&r.stdout).unwrap();
    for f in [
        "gain_e_per_dv",
        "read_noise_e",
        "dark_current_e_per_s",
        "full_well_e",
    ] {
        assert!(
            j.get(f).is_some() && j.get(format!("{f}_se")).is_some(),
            "{f}"
        );
    }
    assert!(j["dark_current_e_per_s"].is_null() && j["full_well_e"].is_null());
    let (g, gse) = (
        j["gain_e_per_dv"].as_f64().unwrap(),
        j["gain_e_per_dv_se"].as_f64().unwrap(),
    );
    let (rn, rse) = (
        j["read_noise_e"].as_f64().unwrap(),
        j["read_noise_e_se"].as_f64().unwrap(),
    );
    assert!(
        (g - g0).abs() < 4.0 * gse && (rn - r0).abs() < 4.0 * rse,
        "{g} {gse} {rn} {rse}"
    );
    let page = std::fs::read_to_string(dir.join("s.calibration.html")).unwrap();
    assert!(page.contains("<svg") && page.contains("Photon transfer"));
    // reconstruct --calibrate works without touching the sidecar
    let r = ok(
        dir,
        &[
            "reconstruct",
            "s.npy",
            "--calibrate",
            "--motion",
            "none",
            "--out",
            "c.npy",
            "--quiet",
        ],
    );
    assert!(
        r.stderr.contains("--calibrate: gain_e_per_dv"),
        "{}",
        r.stderr
    );
    assert_eq!(std::fs::read(dir.join("s.json")).unwrap(), before);
    // calibrate writes the numbers and its record; the stack then reads
    ok(dir, &["calibrate", "s.npy"]);
    let v = sidecar(dir, "s.json");
    assert_eq!(v["gain_e_per_dv"].as_f64().unwrap(), g);
    assert_eq!(v["calibration"]["read_noise_e"].as_f64().unwrap(), rn);
    assert_eq!(v["truth"]["read_noise_e"].as_f64().unwrap(), 12.0);
    ok(
        dir,
        &[
            "reconstruct",
            "s.npy",
            "--motion",
            "none",
            "--out",
            "d.npy",
            "--quiet",
        ],
    );
    // the same numbers give the same image
    assert_eq!(
        std::fs::read(dir.join("c.npy")).unwrap(),
        std::fs::read(dir.join("d.npy")).unwrap()
    );
}

#[test]
fn calibrate_refuses_what_it_cannot_use() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    fails_with(dir, command(dir, &["calibrate", "none.npy"]), &["none.npy"]);
    ok(
        dir,
        &[
            "simulate",
            "--scene",
            "chart:checker",
            "--window",
            "1,1,16,16",
            "--quiet",
            "--out",
            "s.npy",
        ],
    );
    fails_with(
        dir,
        command(dir, &["calibrate", "s.npy", "--report", "p.txt"]),
        &["--report", ".html"],
    );
}

/// `--flat` series give the response map: written beside the stack, named
/// in its sidecar (the numbers filled in too), and used by reconstruct;
/// `--json` reports EMVA's PRNU. A stack whose sidecar names maps keeps
/// them (and its files) without --overwrite.
#[test]
fn flats_give_the_response_map() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    multicapture::io::image_file::write_png8(
        &dir.join("flat.png"),
        &ndarray::Array2::from_elem((32, 32), 250u8),
    )
    .unwrap();
    let common = [
        "--read-noise",
        "12",
        "--adc-bits",
        "22",
        "--adc-gain",
        "4",
        "--prnu",
        "2",
        "--fpn-seed",
        "7",
        "--withhold",
        "maps,gain,read-noise",
        "--quiet",
    ];
    for s in ["1", "2", "3"] {
        let out = format!("f{s}.npy");
        let mut args = vec![
            "simulate",
            "--scene",
            "flat.png",
            "--captures",
            "64",
            "--photons-per-level",
            "120",
            "--seed",
            s,
            "--out",
            &out,
        ];
        args.extend(common);
        ok(dir, &args);
    }
    let mut args = vec![
        "simulate",
        "--scene",
        "chart:dead-leaves",
        "--window",
        "1,1,32,32",
        "--seed",
        "9",
        "--out",
        "s.npy",
    ];
    args.extend(common);
    ok(dir, &args);
    let r = ok(
        dir,
        &[
            "calibrate",
            "s.npy",
            "--flat",
            "f1.npy",
            "--flat",
            "f2.npy",
            "--flat",
            "f3.npy",
            "--json",
        ],
    );
    let j: Value = serde_json::from_str(&r.stdout).unwrap();
    let prnu = j["maps"]["prnu_pct"].as_f64().unwrap();
    assert!((prnu / 2.0 - 1.0).abs() < 0.15, "{prnu}");
    let v = sidecar(dir, "s.json");
    assert_eq!(v["pixel_maps"]["response"], "s.prnu.npy");
    assert!(dir.join("s.prnu.npy").is_file() && !dir.join("f1.prnu.npy").exists());
    ok(
        dir,
        &[
            "reconstruct",
            "s.npy",
            "--motion",
            "none",
            "--out",
            "r.npy",
            "--quiet",
        ],
    );
    // maps named already: kept, file untouched
    let before = std::fs::read(dir.join("s.prnu.npy")).unwrap();
    ok(
        dir,
        &["calibrate", "s.npy", "--flat", "f2.npy", "--flat", "f3.npy"],
    );
    assert_eq!(std::fs::read(dir.join("s.prnu.npy")).unwrap(), before);
}
