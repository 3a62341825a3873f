//! The bad inputs of issue 19, end to end: each gives one `error:` line and
//! exit status 1 with the folder unchanged, or, where the input is valid
//! but suspicious, a `warning:` line and a result. Each test failed before
//! its fix (the first aborted the process).

use serde_json::json;

use crate::util::{
    command, fails, fails_with, npy_bytes, npy_f32, ok, run, sidecar, simulate, write_json,
};

/// A folder with the simulated stack `s` (s.npy, s.json, s.truth.npy).
fn with_stack() -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    simulate(dir.path(), "s", &[]);
    dir
}

/// The header of an f32 `.npy` of `shape` with only `data_bytes` of data.
fn lying_npy(shape: &[usize], data_bytes: usize) -> Vec<u8> {
    npy_bytes("<f4", shape, &vec![0; data_bytes])
}

/// Item 1: A header that declares 680 GB in a 1 KB file: refused before anything
/// of that size is allocated, by every command that reads it (the stack,
/// the image to score and the truth image).
#[test]
fn a_declared_size_the_file_cannot_hold_is_refused() {
    let dir = with_stack();
    let d = dir.path();
    let huge = lying_npy(&[17, 100_000, 100_000], 900);
    std::fs::write(d.join("huge.npy"), &huge).unwrap();
    std::fs::copy(d.join("s.json"), d.join("huge.json")).unwrap();
    let expect = ["huge.npy", "(17, 100000, 100000)", "633.3 GiB", "900 bytes"];
    fails(d, &["info", "huge.npy"], &expect);
    fails(d, &["reconstruct", "huge.npy", "--out", "o.npy"], &expect);
    std::fs::write(d.join("img.npy"), lying_npy(&[100_000, 100_000], 900)).unwrap();
    fails(
        d,
        &["evaluate", "img.npy", "--truth", "s.json"],
        &["img.npy", "(100000, 100000)"],
    );
    let mut m = sidecar(d, "s");
    m["truth"]["image"] = json!("img.npy");
    write_json(&d.join("t.json"), &m);
    std::fs::copy(d.join("s.npy"), d.join("t.npy")).unwrap();
    fails(
        d,
        &["evaluate", "s.truth.npy", "--truth", "t.json"],
        &["img.npy", "(100000, 100000)"],
    );
}

/// Item 1: The memory limit: under it a stack reads; over it every command
/// refuses with a message that says how to raise it; `--max-memory` and
/// `MULTICAPTURE_MAX_MEMORY` set it, and a size that is not one is refused.
#[test]
fn the_memory_limit_can_be_lowered_and_raised() {
    let dir = with_stack();
    let d = dir.path();
    // The stack: 5 frames of 24x24 f32, 11.25 KiB.
    let expect = [
        "s.npy",
        "over the limit of 10.0 KiB",
        "--max-memory",
        "MULTICAPTURE_MAX_MEMORY",
    ];
    fails(d, &["--max-memory", "10k", "info", "s.npy"], &expect);
    fails(d, &["info", "s.npy", "--max-memory", "10k"], &expect);
    let mut cmd = command(d, &["info", "s.npy"]);
    cmd.env("MULTICAPTURE_MAX_MEMORY", "10k");
    fails_with(d, cmd, &expect);
    ok(d, &["--max-memory", "12k", "info", "s.npy"]);
    // The flag wins over the variable.
    let mut cmd = command(d, &["--max-memory", "1G", "info", "s.npy"]);
    cmd.env("MULTICAPTURE_MAX_MEMORY", "10k");
    assert_eq!(cmd.output().unwrap().status.code(), Some(0));
    // reconstruct checks its working memory too (blue + auto: 8 stacks).
    fails(
        d,
        &[
            "--max-memory",
            "40k",
            "reconstruct",
            "s.npy",
            "--out",
            "o.npy",
        ],
        &[
            "reconstructing",
            "--estimator blue --motion auto",
            "over the limit",
        ],
    );
    fails(
        d,
        &["--max-memory", "lots", "info", "s.npy"],
        &["--max-memory", "'lots'", "16G"],
    );
    let mut cmd = command(d, &["info", "s.npy"]);
    cmd.env("MULTICAPTURE_MAX_MEMORY", "-3");
    fails_with(d, cmd, &["MULTICAPTURE_MAX_MEMORY", "'-3'"]);
    fails(
        d,
        &[
            "--max-memory",
            "1k",
            "simulate",
            "--scene",
            "chart:checker",
            "--out",
            "x.npy",
        ],
        &["simulating", "16 captures of 512x512", "over the limit"],
    );
}

/// Item 2: Oracle motion with a positions count that is not the number of
/// captures: refused with either estimator (blue used to accept it).
#[test]
fn oracle_refuses_a_wrong_positions_count() {
    let dir = with_stack();
    let d = dir.path();
    for (name, count) in [("three", 3), ("eight", 8)] {
        let mut m = sidecar(d, "s");
        m["truth"]["motion"]["positions"] = json!(vec![[0.0, 0.0]; count]);
        write_json(&d.join(format!("{name}.json")), &m);
        std::fs::copy(d.join("s.npy"), d.join(format!("{name}.npy"))).unwrap();
        let npy = format!("{name}.npy");
        for estimator in ["blue", "paper"] {
            fails(
                d,
                &[
                    "reconstruct",
                    &npy,
                    "--estimator",
                    estimator,
                    "--motion",
                    "oracle",
                    "--out",
                    "o.npy",
                ],
                &[&format!("{count} positions for 4 captures")],
            );
        }
    }
}

/// Item 3: simulate and reconstruct agree on the most captures: simulate refuses
/// more than 65535 before any work, and a 65535-capture stack reconstructs.
#[test]
fn simulate_and_reconstruct_agree_on_the_capture_limit() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    fails(
        d,
        &[
            "simulate",
            "--scene",
            "chart:checker",
            "--window",
            "1,1,1,1",
            "--captures",
            "100000",
            "--out",
            "big.npy",
        ],
        &["captures", "100000", "2 to 65535"],
    );
    ok(
        d,
        &[
            "simulate",
            "--scene",
            "chart:checker",
            "--window",
            "1,1,1,1",
            "--captures",
            "65535",
            "--quiet",
            "--out",
            "most.npy",
        ],
    );
    ok(
        d,
        &[
            "reconstruct",
            "most.npy",
            "--estimator",
            "blue",
            "--motion",
            "none",
            "--quiet",
            "--out",
            "o.npy",
        ],
    );
    // One capture more, written by hand: refused by every reader.
    std::fs::write(d.join("more.npy"), npy_f32(&[65537, 1, 1], |_| 0.0)).unwrap();
    std::fs::copy(d.join("most.json"), d.join("more.json")).unwrap();
    fails(d, &["info", "more.npy"], &["65536 captures", "2 to 65535"]);
}

/// Item 4: A sidecar naming a truth file that does not exist: `info` and
/// `reconstruct` work (with a warning), what needs the truth fails naming
/// the file.
#[test]
fn a_missing_truth_file_fails_only_what_needs_it() {
    let dir = with_stack();
    let d = dir.path();
    std::fs::remove_file(d.join("s.truth.npy")).unwrap();
    let r = ok(d, &["info", "s.npy"]);
    assert!(r.stdout.contains("s.truth.npy (missing)"), "{}", r.stdout);
    assert!(
        r.stderr.starts_with("warning: ") && r.stderr.contains("s.truth.npy"),
        "{}",
        r.stderr
    );
    for estimator in ["first", "liu", "blue"] {
        let r = ok(
            d,
            &[
                "reconstruct",
                "s.npy",
                "--estimator",
                estimator,
                "--out",
                &format!("{estimator}.npy"),
            ],
        );
        assert!(
            r.stderr.contains("warning: ") && r.stderr.contains("does not exist"),
            "{}",
            r.stderr
        );
    }
    // The global oracle needs only the positions in the sidecar.
    ok(
        d,
        &[
            "reconstruct",
            "s.npy",
            "--motion",
            "oracle",
            "--quiet",
            "--out",
            "oracle.npy",
        ],
    );
    fails(
        d,
        &["evaluate", "first.npy", "--truth", "s.json"],
        &["s.json", "truth.image", "s.truth.npy", "does not exist"],
    );
    // A dense truth field that is missing fails the oracle, and only it.
    simulate(d, "rot", &["--motion", "rotation:3"]);
    std::fs::remove_file(d.join("rot.motion.npy")).unwrap();
    fails(
        d,
        &[
            "reconstruct",
            "rot.npy",
            "--motion",
            "oracle",
            "--out",
            "o.npy",
        ],
        &["--motion oracle", "rot.motion.npy", "does not exist"],
    );
    ok(
        d,
        &[
            "reconstruct",
            "rot.npy",
            "--motion",
            "none",
            "--quiet",
            "--out",
            "rot.npy.out.npy",
        ],
    );
}

/// Item 5: Extreme values that used to give silent garbage: refused, or warned
/// about where the input is valid but has pixels with no information.
#[test]
fn extreme_values_are_refused_or_warned_about() {
    let dir = with_stack();
    let d = dir.path();
    let meta = sidecar(d, "s");
    let case = |name: &str, data: Vec<u8>, m: &serde_json::Value| {
        std::fs::write(d.join(format!("{name}.npy")), data).unwrap();
        write_json(&d.join(format!("{name}.json")), m);
    };
    let good = std::fs::read(d.join("s.npy")).unwrap();
    // Values near the f32 maximum.
    case("fmax", npy_f32(&[5, 24, 24], |_| 3.0e38), &meta);
    fails(
        d,
        &["reconstruct", "fmax.npy", "--out", "o.npy"],
        &["fmax.npy", "3e38", "1e15 electrons"],
    );
    // A gain or read noise of 1e300.
    for field in ["gain_e_per_dv", "read_noise_e"] {
        let mut m = meta.clone();
        m[field] = json!(1e300);
        case(field, good.clone(), &m);
        let npy = format!("{field}.npy");
        fails(
            d,
            &["reconstruct", &npy, "--out", "o.npy"],
            &[field, "1e300", "valid"],
        );
    }
    // Codes above the ADC's top code.
    let mut m = meta.clone();
    m["cds_applied"] = json!(false);
    case(
        "code",
        npy_f32(&[5, 24, 24], |i| if i == 700 { 256.0 } else { 10.0 }),
        &m,
    );
    fails(
        d,
        &["info", "code.npy"],
        &["code.npy", "256", "8-bit ADC", "0 to 255", "adc_bits"],
    );
    // A misspelt optional field.
    let mut m = meta.clone();
    m["adc_rouding"] = json!("floor");
    case("typo", good.clone(), &m);
    fails(
        d,
        &["info", "typo.npy"],
        &["typo.json", "unknown field `adc_rouding`", "adc_rounding"],
    );
    // Every pixel saturated from its first read: nothing to estimate.
    let mut m = meta.clone();
    m["adc_clips"] = json!(true);
    case(
        "sat",
        npy_f32(&[5, 24, 24], |i| if i < 576 { 0.0 } else { 255.0 }),
        &m,
    );
    fails(
        d,
        &["reconstruct", "sat.npy", "--out", "o.npy"],
        &["sat.npy", "no pixel has an unsaturated read"],
    );
    fails(
        d,
        &[
            "reconstruct",
            "sat.npy",
            "--estimator",
            "liu",
            "--out",
            "o.npy",
        ],
        &["no pixel has an unsaturated read"],
    );
    // Some pixels saturated from their first read: a result and a warning.
    case(
        "some",
        npy_f32(&[5, 24, 24], |i| {
            if i < 576 {
                0.0
            } else if i % 576 < 10 {
                255.0
            } else {
                (i / 576) as f32 * 20.0
            }
        }),
        &m,
    );
    let r = run(
        d,
        &[
            "reconstruct",
            "some.npy",
            "--estimator",
            "blue",
            "--motion",
            "none",
            "--out",
            "some.out.npy",
        ],
    );
    assert_eq!(r.code, Some(0), "{}", r.stderr);
    assert!(
        r.stderr
            .contains("warning: 10 of 576 pixels have no unsaturated read"),
        "{}",
        r.stderr
    );
}

/// Item 6: Messages: no command, a missing sidecar for `evaluate` (which has no
/// `--meta`), a missing explicit `--meta`, the top-level help, and which
/// files `reconstruct` wrote.
#[test]
fn messages_say_what_to_do() {
    let dir = with_stack();
    let d = dir.path();
    let line = fails(
        d,
        &[],
        &[
            "no command given",
            "simulate",
            "info",
            "calibrate",
            "demo",
            "reproduce motion",
            "reproduce robustness",
            "--help",
        ],
    );
    assert!(!line.contains("Usage"), "{line}");
    fails(
        d,
        &["reproduce"],
        &["reproduce: no command given", "table1, motion, robustness"],
    );
    std::fs::copy(d.join("s.npy"), d.join("lonely.npy")).unwrap();
    let line = fails(
        d,
        &["evaluate", "s.truth.npy", "--truth", "lonely.npy"],
        &["lonely.json", "not found"],
    );
    assert!(!line.contains("--meta"), "{line}");
    fails(
        d,
        &["reconstruct", "lonely.npy", "--out", "o.npy"],
        &["lonely.json", "not found", "--meta"],
    );
    let line = fails(
        d,
        &["info", "s.npy", "--meta", "nope.json"],
        &["nope.json", "not found"],
    );
    assert!(!line.contains("pass --meta"), "{line}");
    fails(
        d,
        &["evaluate", "s.truth.npy", "--truth", "s.tif"],
        &["--truth", "NAME.json or NAME.npy"],
    );
    let help = ok(d, &["--help"]).stdout;
    for word in [
        "simulate",
        "reconstruct",
        "evaluate",
        "info",
        "calibrate",
        "demo",
        "reproduce",
        "table1",
        "motion",
        "robustness",
        "--max-memory",
    ] {
        assert!(help.contains(word), "--help lacks {word}:\n{help}");
    }
    let r = ok(
        d,
        &[
            "reconstruct",
            "s.npy",
            "--out",
            "o.exr",
            "--variance",
            "v.npy",
            "--kept",
            "k.npy",
            "--preview",
            "p.png",
        ],
    );
    assert!(
        r.stderr.contains("wrote o.exr, v.npy, k.npy, p.png"),
        "{}",
        r.stderr
    );
}
