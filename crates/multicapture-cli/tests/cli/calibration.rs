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
