//! `reconstruct --out-dir`: many stacks at once, each failure reported and
//! the rest done, each output the bytes `reconstruct --out` writes.

use std::path::Path;

use crate::util::{ok, run, simulate};

fn bytes(p: &Path) -> Vec<u8> {
    std::fs::read(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

#[test]
fn a_batch_writes_what_single_runs_write_and_survives_bad_stacks() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    std::fs::create_dir(d.join("in")).unwrap();
    std::fs::create_dir(d.join("out")).unwrap();
    let inp = d.join("in");
    for (name, seed) in [("a1", "1"), ("a2", "2"), ("b10", "3")] {
        simulate(&inp, name, &["--motion", "linear:2,1", "--seed", seed]);
    }
    // a broken stack among them: its sidecar has a bad tau_s
    simulate(&inp, "bad", &[]);
    let meta = std::fs::read_to_string(inp.join("bad.json")).unwrap();
    std::fs::write(
        inp.join("bad.json"),
        meta.replace("\"tau_s\": 0.01", "\"tau_s\": -1"),
    )
    .unwrap();

    let r = run(
        d,
        &[
            "reconstruct",
            "in",
            "--out-dir",
            "out",
            "--write",
            "variance,kept",
        ],
    );
    assert_eq!(r.code, Some(1), "{}", r.stderr);
    let errors: Vec<&str> = r
        .stderr
        .lines()
        .filter(|l| l.starts_with("error: "))
        .collect();
    assert_eq!(errors.len(), 2, "{}", r.stderr);
    assert!(
        errors[0].contains("bad.json") && errors[0].contains("tau_s"),
        "{}",
        errors[0]
    );
    assert!(
        errors[1].contains("1 of the inputs failed"),
        "{}",
        errors[1]
    );
    assert!(
        r.stderr.contains("3 reconstructed, 0 skipped"),
        "{}",
        r.stderr
    );
    assert!(!d.join("out/bad.exr").exists());

    for name in ["a1", "a2", "b10"] {
        let stack = format!("in/{name}.npy");
        ok(
            d,
            &[
                "reconstruct",
                &stack,
                "--out",
                "single.exr",
                "--variance",
                "single.var.npy",
                "--kept",
                "single.kept.npy",
                "--quiet",
            ],
        );
        assert_eq!(
            bytes(&d.join(format!("out/{name}.exr"))),
            bytes(&d.join("single.exr")),
            "{name}"
        );
        assert_eq!(
            bytes(&d.join(format!("out/{name}.var.npy"))),
            bytes(&d.join("single.var.npy"))
        );
        assert_eq!(
            bytes(&d.join(format!("out/{name}.kept.npy"))),
            bytes(&d.join("single.kept.npy"))
        );
    }
    let leftovers: Vec<_> = std::fs::read_dir(d.join("out"))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with('.'))
        .collect();
    assert!(leftovers.is_empty(), "{leftovers:?}");

    // a glob (quoted: the program expands it), in natural order, resuming
    std::fs::remove_file(d.join("out/a2.exr")).unwrap();
    let r = ok(
        d,
        &[
            "reconstruct",
            "in/a*.npy",
            "--out-dir",
            "out",
            "--skip-existing",
            "--format",
            "tif",
        ],
    );
    assert!(
        r.stderr.contains("2 reconstructed, 0 skipped"),
        "{}",
        r.stderr
    );
    let r = ok(
        d,
        &[
            "reconstruct",
            "in/a*.npy",
            "in/b10.npy",
            "--out-dir",
            "out",
            "--skip-existing",
        ],
    );
    assert!(
        r.stderr.contains("1 reconstructed, 2 skipped"),
        "{}",
        r.stderr
    );
    let order: Vec<&str> = r.stderr.lines().filter(|l| l.starts_with('[')).collect();
    assert!(order[0].contains("a2.npy"), "{order:?}");

    // a pattern that matches nothing is a failure like a bad stack, the rest done
    let r = run(
        d,
        &[
            "reconstruct",
            "in/zz*.npy",
            "in/a1.npy",
            "--out-dir",
            "out",
            "--quiet",
        ],
    );
    assert_eq!(r.code, Some(1));
    assert!(
        r.stderr.contains("in/zz*.npy: matches no stack"),
        "{}",
        r.stderr
    );
}

#[test]
fn batch_flags_are_checked_before_any_work() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    simulate(d, "s", &[]);
    for (args, expect) in [
        (
            vec!["reconstruct", "s.npy", "--out-dir", "nowhere"],
            "not a folder",
        ),
        (
            vec!["reconstruct", "s.npy", "--out-dir", ".", "--format", "jpg"],
            "--format jpg",
        ),
        (
            vec!["reconstruct", "s.npy", "--out-dir", ".", "--write", "noise"],
            "--write noise",
        ),
        (
            vec!["reconstruct", "s.npy", "s.npy", "--out", "x.exr"],
            "2 stacks given with --out",
        ),
    ] {
        let r = run(d, &args);
        assert_eq!(r.code, Some(1), "{args:?}");
        assert!(r.stderr.contains(expect), "{args:?}: {}", r.stderr);
    }
}
