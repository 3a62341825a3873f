//! Bad input: one line on stderr starting `error: `, exit status 1, and the
//! folder exactly as it was (no output, no partial file, no temporary, the
//! inputs byte-identical). [`fails`] checks all of that for every case.

use std::path::Path;

use serde_json::{Value, json};

use crate::util::{fails, npy_bytes, npy_f32, sidecar, simulate, write_json};

/// A folder with the simulated stack `s` (s.npy, s.json, s.truth.npy).
fn with_stack() -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    simulate(dir.path(), "s", &[]);
    dir
}

/// Writes `NAME.npy` with `bytes` and `NAME.json` with `meta`.
fn write_case(dir: &Path, name: &str, bytes: &[u8], meta: &Value) {
    std::fs::write(dir.join(format!("{name}.npy")), bytes).unwrap();
    write_json(&dir.join(format!("{name}.json")), meta);
}

/// `reconstruct` and `info` both refuse `NAME.npy` with a message containing `expect`.
fn both_refuse(dir: &Path, name: &str, expect: &[&str]) {
    let npy = format!("{name}.npy");
    fails(dir, &["reconstruct", &npy, "--out", "o.npy"], expect);
    fails(dir, &["info", &npy], expect);
}

#[test]
fn data_of_the_wrong_shape_or_dtype() {
    let dir = with_stack();
    let d = dir.path();
    let meta = sidecar(d, "s");
    let n: i32 = 5 * 24 * 24;

    write_case(d, "flat", &npy_f32(&[5, 576], |_| 1.0), &meta);
    both_refuse(
        d,
        "flat",
        &["flat.npy", "[5, 576]", "3 dimensions", "(N+1, rows, cols)"],
    );
    write_case(d, "four", &npy_f32(&[5, 24, 24, 1], |_| 1.0), &meta);
    both_refuse(
        d,
        "four",
        &["four.npy", "[5, 24, 24, 1]", "(N+1, rows, cols)"],
    );

    let int32: Vec<u8> = (0..n).flat_map(|i| i.to_le_bytes()).collect();
    write_case(d, "int", &npy_bytes("<i4", &[5, 24, 24], &int32), &meta);
    both_refuse(d, "int", &["int.npy", "<i4", "float32"]);
    let complex: Vec<u8> = (0..2 * n).flat_map(|i| (i as f32).to_le_bytes()).collect();
    write_case(d, "cplx", &npy_bytes("<c8", &[5, 24, 24], &complex), &meta);
    both_refuse(d, "cplx", &["cplx.npy", "<c8", "float32"]);

    // Not an npy at all, and an npy whose data is cut short.
    write_case(d, "text", b"hello, not an array", &meta);
    both_refuse(d, "text", &["text.npy", ".npy"]);
    let mut short = npy_f32(&[5, 24, 24], |_| 1.0);
    short.truncate(short.len() - 4);
    write_case(d, "short", &short, &meta);
    both_refuse(d, "short", &["short.npy"]);
}

#[test]
fn non_finite_data_and_too_few_captures() {
    let dir = with_stack();
    let d = dir.path();
    let meta = sidecar(d, "s");
    // Element 1000 of (5, 24, 24) is frame 1, row 17, col 16.
    write_case(
        d,
        "nan",
        &npy_f32(&[5, 24, 24], |i| if i == 1000 { f32::NAN } else { 1.0 }),
        &meta,
    );
    both_refuse(d, "nan", &["nan.npy", "NaN", "(1, 17, 16)", "finite"]);
    write_case(
        d,
        "inf",
        &npy_f32(
            &[5, 24, 24],
            |i| if i == 7 { f32::NEG_INFINITY } else { 1.0 },
        ),
        &meta,
    );
    both_refuse(d, "inf", &["inf.npy", "inf", "finite"]);
    // Reset read + 1 capture: nothing to estimate a slope from.
    write_case(d, "one", &npy_f32(&[2, 24, 24], |_| 1.0), &meta);
    both_refuse(d, "one", &["one.npy", "2 frames", "at least 2 captures"]);
}

#[test]
fn sidecar_missing_or_inconsistent() {
    let dir = with_stack();
    let d = dir.path();
    let good = std::fs::read(d.join("s.npy")).unwrap();
    let meta = sidecar(d, "s");

    // No sidecar at all: says where it looked and how to give one.
    std::fs::write(d.join("lonely.npy"), &good).unwrap();
    both_refuse(d, "lonely", &["lonely.json", "not found", "--meta"]);
    // --meta naming a file that does not exist.
    fails(
        d,
        &["info", "s.npy", "--meta", "nope.json"],
        &["nope.json", "not found"],
    );

    std::fs::write(d.join("junk.npy"), &good).unwrap();
    std::fs::write(d.join("junk.json"), "{ \"format\": ").unwrap();
    both_refuse(d, "junk", &["junk.json", "not valid JSON"]);

    let set = |key: &str, value: Value| {
        let mut m = meta.clone();
        m[key] = value;
        m
    };
    let mut no_tau = meta.clone();
    no_tau.as_object_mut().unwrap().remove("tau_s");
    let cases: Vec<(&str, Value, Vec<&str>)> = vec![
        ("nofield", no_tau, vec!["missing field `tau_s`"]),
        (
            "format",
            set("format", json!("fits")),
            vec!["format", "\"fits\"", "multicapture-stack"],
        ),
        (
            "version",
            set("version", json!(7)),
            vec!["version", "7", "valid: 1"],
        ),
        (
            "mode",
            set("mode", json!("sideways")),
            vec!["sideways", "nondestructive"],
        ),
        ("tau0", set("tau_s", json!(0.0)), vec!["tau_s", "positive"]),
        ("tauneg", set("tau_s", json!(-0.01)), vec!["tau_s"]),
        (
            "gain0",
            set("gain_e_per_dv", json!(0)),
            vec!["gain_e_per_dv", "positive"],
        ),
        (
            "gainneg",
            set("gain_e_per_dv", json!(-1.5)),
            vec!["gain_e_per_dv"],
        ),
        (
            "type",
            set("read_noise_e", json!("loud")),
            vec!["invalid type"],
        ),
    ];
    for (name, m, expect) in &cases {
        std::fs::write(d.join(format!("{name}.npy")), &good).unwrap();
        write_json(&d.join(format!("{name}.json")), m);
        let mut expect = expect.clone();
        let file = format!("{name}.json");
        expect.push(&file);
        both_refuse(d, name, &expect);
    }

    // A truth image of another shape than the frames.
    let mut m = meta.clone();
    m["truth"]["image"] = json!("small.truth.npy");
    std::fs::write(d.join("small.truth.npy"), npy_f32(&[20, 24], |_| 0.0)).unwrap();
    std::fs::write(d.join("small.npy"), &good).unwrap();
    write_json(&d.join("small.json"), &m);
    both_refuse(d, "small", &["small.truth.npy", "20x24", "24x24"]);
    fails(
        d,
        &["evaluate", "s.truth.npy", "--truth", "small.json"],
        &["small.truth.npy", "20x24"],
    );
    // A truth image that is missing only fails what needs it
    // (`guards::a_missing_truth_file_fails_only_what_needs_it`).
    m["truth"]["image"] = json!("gone.truth.npy");
    write_json(&d.join("small.json"), &m);
    fails(
        d,
        &["evaluate", "s.truth.npy", "--truth", "small.json"],
        &["small.json", "gone.truth.npy", "does not exist"],
    );
}

#[test]
fn simulate_refuses_bad_parameters() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let sim = |extra: &[&str], expect: &[&str]| {
        let mut args = vec!["simulate"];
        if !extra.contains(&"--scene") {
            args.extend(["--scene", "chart:checker"]);
        }
        if !extra.contains(&"--window") {
            args.extend(["--window", "1,1,24,24"]);
        }
        if !extra.contains(&"--captures") {
            args.extend(["--captures", "4"]);
        }
        args.extend(["--out", "s.npy"]);
        args.extend(extra);
        fails(d, &args, expect);
    };
    sim(&["--tau", "0"], &["tau", "positive", "seconds"]);
    sim(&["--tau", "-1"], &["tau", "-1", "positive"]);
    sim(&["--tau", "fast"], &["'fast'", "--tau"]);
    sim(&["--adc-gain", "-1"], &["--adc-gain", "'-1'", "positive"]);
    sim(&["--adc-gain", "0"], &["--adc-gain", "positive"]);
    sim(&["--adc-gain", "lots"], &["--adc-gain", "auto"]);
    sim(&["--read-noise", "-5"], &["read"]);
    sim(&["--qe", "1.5"], &["qe"]);
    sim(&["--captures", "1"], &["captures", "2 to 65535"]);
    // Absurd sizes are refused at once, not after minutes or an abort.
    sim(
        &["--captures", "1000000000000"],
        &["captures", "2 to 65535"],
    );
    sim(
        &["--captures", "18446744073709551615"],
        &["captures", "2 to 65535"],
    );
    sim(
        &["--captures", "2", "--substeps", "18446744073709551615"],
        &["sub-steps", "memory"],
    );
    sim(
        &["--scene", "chart:nope"],
        &["unknown chart 'nope'", "checker"],
    );
    sim(
        &["--motion", "wiggle"],
        &["unknown motion 'wiggle'", "linear"],
    );
    sim(&["--motion", "linear:a,b"], &["linear"]);
    sim(&["--window", "500,500,24,24"], &["window", "512x512"]);
    sim(&["--window", "0,1,24,24"], &["window"]);
    sim(&["--window", "1,1"], &["window"]);
    sim(
        &["--mode", "sideways"],
        &["'sideways'", "nondestructive", "destructive"],
    );
    sim(&["--no-such-flag"], &["--no-such-flag"]);
    // Missing required flag.
    fails(d, &["simulate", "--out", "s.npy"], &["--scene"]);
    fails(d, &["frobnicate"], &["frobnicate"]);
}

#[test]
fn reconstruct_refuses_unknown_choices() {
    let dir = with_stack();
    let d = dir.path();
    let rec = |extra: &[&str], expect: &[&str]| {
        let mut args = vec!["reconstruct", "s.npy", "--quiet", "--out", "o.tif"];
        args.extend(extra);
        fails(d, &args, expect);
    };
    rec(
        &["--estimator", "magic"],
        &["unknown estimator 'magic'", "first, last, liu, blue, paper"],
    );
    rec(
        &["--motion", "psychic"],
        &["unknown motion method 'psychic'", "none, paper, oracle"],
    );
    rec(
        &["--estimator", "first", "--variance", "v.npy"],
        &["--variance", "first"],
    );
    rec(
        &["--estimator", "liu", "--chi2", "c.npy"],
        &["--chi2", "liu"],
    );
    rec(
        &["--motion", "none", "--motion-field", "m.npy"],
        &["--motion-field", "--motion none"],
    );

    // The paper's estimator follows only whole-pixel global oracle motion.
    simulate(d, "frac", &["--motion", "circular:2,90"]);
    simulate(d, "rot", &["--motion", "rotation:10"]);
    let paper_oracle = |npy: &str, expect: &[&str]| {
        let args = [
            "reconstruct",
            npy,
            "--estimator",
            "paper",
            "--motion",
            "oracle",
            "--out",
            "o.npy",
        ];
        fails(d, &args, expect);
    };
    paper_oracle("frac.npy", &["whole-pixel", "--estimator blue"]);
    paper_oracle(
        "rot.npy",
        &["only global oracle motion", "--estimator blue"],
    );

    // Oracle motion needs a truth motion in the sidecar.
    let mut meta = sidecar(d, "s");
    meta.as_object_mut().unwrap().remove("truth");
    std::fs::copy(d.join("s.npy"), d.join("real.npy")).unwrap();
    write_json(&d.join("real.json"), &meta);
    fails(
        d,
        &[
            "reconstruct",
            "real.npy",
            "--motion",
            "oracle",
            "--out",
            "o.npy",
        ],
        &["oracle"],
    );
    fails(
        d,
        &["evaluate", "s.truth.npy", "--truth", "real.json"],
        &["no truth"],
    );
}

#[test]
fn unreadable_inputs() {
    let dir = with_stack();
    let d = dir.path();
    std::fs::create_dir(d.join("folder")).unwrap();
    std::fs::create_dir(d.join("folder.npy")).unwrap();
    std::fs::create_dir(d.join("folder.png")).unwrap();

    // Missing paths.
    fails(
        d,
        &["reconstruct", "missing.npy", "--out", "o.npy"],
        &["missing.npy", "No such file"],
    );
    fails(
        d,
        &["info", "missing.npy"],
        &["missing.npy", "No such file"],
    );
    fails(d, &["info", "missing.json"], &["missing.json", "not found"]);
    fails(
        d,
        &["evaluate", "missing.tif", "--truth", "s.json"],
        &["missing.tif"],
    );
    fails(
        d,
        &["evaluate", "s.truth.npy", "--truth", "missing.json"],
        &["missing.json"],
    );
    fails(
        d,
        &["simulate", "--scene", "missing.png", "--out", "t.npy"],
        &["missing.png"],
    );
    fails(
        d,
        &[
            "simulate",
            "--scene",
            "chart:checker",
            "--motion",
            "path:missing.csv",
            "--out",
            "t.npy",
        ],
        &["missing.csv"],
    );

    // A folder where a file is expected.
    fails(d, &["info", "s.npy", "--meta", "folder"], &["folder"]);
    fails(
        d,
        &["reconstruct", "folder", "--out", "o.npy"],
        &["folder", "--meta"],
    );
    fails(
        d,
        &[
            "reconstruct",
            "folder",
            "--meta",
            "s.json",
            "--out",
            "o.npy",
        ],
        &["folder", "no frames"],
    );
    fails(d, &["info", "folder.npy"], &["folder.npy"]);
    fails(
        d,
        &["evaluate", "folder.png", "--truth", "s.json"],
        &["folder.png"],
    );
    fails(
        d,
        &["simulate", "--scene", "folder.png", "--out", "t.npy"],
        &["folder.png"],
    );
    // An input kind we do not read.
    std::fs::write(d.join("s.raw"), b"raw").unwrap();
    fails(d, &["info", "s.raw"], &[".raw", "NAME.npy"]);

    // A file the OS will not let us read (skipped when running as root,
    // who can read anything).
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        let locked = d.join("locked.json");
        std::fs::copy(d.join("s.json"), &locked).unwrap();
        std::fs::set_permissions(&locked, std::fs::Permissions::from_mode(0o000)).unwrap();
        if std::fs::read(&locked).is_err() {
            fails(
                d,
                &["info", "s.npy", "--meta", "locked.json"],
                &["locked.json", "denied"],
            );
        } else {
            eprintln!("skipping the unreadable-file case: running with read access to everything");
        }
        std::fs::set_permissions(&locked, std::fs::Permissions::from_mode(0o644)).unwrap();
    }
}

#[test]
fn outputs_that_would_overwrite_an_input() {
    let dir = with_stack();
    let d = dir.path();
    std::fs::create_dir(d.join("sub")).unwrap();
    let same = ["also an input"];
    fails(
        d,
        &["reconstruct", "s.npy", "--out", "s.npy"],
        &["s.npy", "also an input"],
    );
    fails(d, &["reconstruct", "s.json", "--out", "s.npy"], &same);
    fails(d, &["reconstruct", "s.npy", "--out", "s.truth.npy"], &same);
    fails(d, &["reconstruct", "s.npy", "--out", "sub/../s.npy"], &same);
    fails(
        d,
        &[
            "reconstruct",
            "s.npy",
            "--out",
            "o.npy",
            "--variance",
            "s.npy",
        ],
        &same,
    );
    fails(
        d,
        &[
            "reconstruct",
            "s.npy",
            "--out",
            "o.npy",
            "--kept",
            "./s.truth.npy",
        ],
        &same,
    );
    let abs = d.join("s.npy");
    fails(
        d,
        &["reconstruct", "s.npy", "--out", abs.to_str().unwrap()],
        &same,
    );
    // The explicit sidecar is an input too (and the stack's own truth).
    std::fs::copy(d.join("s.json"), d.join("m.json")).unwrap();
    fails(
        d,
        &[
            "reconstruct",
            "s.npy",
            "--meta",
            "m.json",
            "--out",
            "s.truth.npy",
        ],
        &same,
    );
    // A symlink to an input is the input.
    #[cfg(unix)]
    {
        std::os::unix::fs::symlink(d.join("s.npy"), d.join("link.npy")).unwrap();
        fails(d, &["reconstruct", "s.npy", "--out", "link.npy"], &same);
    }
    // simulate: a motion path file that the output would replace.
    std::fs::write(d.join("p.json"), "0,0\n1,1\n2,2\n3,3\n").unwrap();
    fails(
        d,
        &[
            "simulate",
            "--scene",
            "chart:checker",
            "--captures",
            "4",
            "--motion",
            "path:p.json",
            "--out",
            "p.npy",
        ],
        &["p.json", "also an input"],
    );
    // Two outputs that are the same file.
    fails(
        d,
        &[
            "reconstruct",
            "s.npy",
            "--out",
            "o.npy",
            "--variance",
            "o.npy",
        ],
        &["o.npy"],
    );
}

#[test]
fn outputs_into_missing_folders_or_with_bad_extensions_are_refused_before_any_work() {
    let dir = with_stack();
    let d = dir.path();
    // A stack that fails to load: an output problem must be reported first,
    // which shows that the check runs before any reading or computing.
    let meta = sidecar(d, "s");
    write_case(d, "nan", &npy_f32(&[5, 24, 24], |_| f32::NAN), &meta);
    for stack in ["s.npy", "nan.npy"] {
        let rec = |extra: &[&str], expect: &[&str]| {
            let mut args = vec!["reconstruct", stack, "--quiet"];
            args.extend(extra);
            fails(d, &args, expect);
        };
        rec(&["--out", "nodir/o.npy"], &["nodir", "does not exist"]);
        rec(
            &["--out", "o.npy", "--preview", "no/dir/p.png"],
            &["no/dir", "does not exist"],
        );
        rec(
            &["--out", "o.npy", "--variance", "gone/v.npy"],
            &["gone", "does not exist"],
        );
        rec(&["--out", "o.jpg"], &["--out", "o.jpg", ".exr", ".png"]);
        rec(&["--out", "o"], &["--out", "extension"]);
        rec(
            &["--out", "o.npy", "--variance", "v.png"],
            &["--variance", ".npy"],
        );
        rec(&["--out", "o.npy", "--chi2", "c.tif"], &["--chi2", ".npy"]);
        rec(&["--out", "o.npy", "--kept", "k.txt"], &["--kept", ".npy"]);
        rec(
            &["--out", "o.npy", "--motion-field", "m"],
            &["--motion-field", ".npy"],
        );
        rec(
            &["--out", "o.npy", "--preview", "p.jpg"],
            &["--preview", ".png"],
        );
    }
    // An output path that is an existing folder.
    std::fs::create_dir(d.join("taken.npy")).unwrap();
    fails(
        d,
        &["reconstruct", "nan.npy", "--out", "taken.npy"],
        &["taken.npy", "folder"],
    );
    fails(
        d,
        &[
            "reconstruct",
            "s.npy",
            "--out",
            "o.npy",
            "--kept",
            "taken.npy",
        ],
        &["taken.npy", "folder"],
    );

    let sim = |out: &str, expect: &[&str]| {
        fails(
            d,
            &["simulate", "--scene", "chart:checker", "--out", out],
            expect,
        );
    };
    sim("nodir/t.npy", &["nodir", "does not exist"]);
    sim("t.dat", &["t.dat", ".npy"]);
    sim("t", &[".npy"]);
    sim("taken.npy", &["taken.npy", "folder"]);
    // Refused before the scene is even loaded.
    fails(
        d,
        &["simulate", "--scene", "missing.png", "--out", "nodir/t.npy"],
        &["nodir"],
    );
}

#[test]
fn a_write_that_fails_midway_leaves_no_output_of_the_run() {
    // /proc accepts no new files, even from root: the preview (written last)
    // fails after the image was written, and the image must be removed.
    let proc_dir = Path::new("/proc");
    if !proc_dir.is_dir() {
        eprintln!("skipping: no /proc to fail a write in");
        return;
    }
    let dir = with_stack();
    let d = dir.path();
    fails(
        d,
        &[
            "reconstruct",
            "s.npy",
            "--quiet",
            "--out",
            "o.npy",
            "--kept",
            "k.npy",
            "--preview",
            "/proc/p.png",
        ],
        &["/proc/p.png"],
    );
    // An output that existed before is replaced by a successful run only;
    // a failed run never removes it.
    std::fs::write(d.join("o.npy"), b"old").unwrap();
    fails(
        d,
        &[
            "reconstruct",
            "s.npy",
            "--quiet",
            "--out",
            "o.npy",
            "--preview",
            "/proc/p.png",
        ],
        &["/proc/p.png"],
    );
}
