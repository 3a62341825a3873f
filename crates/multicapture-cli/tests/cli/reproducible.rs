//! Reproducibility (same seed, same bytes, whatever the thread count) and
//! the destructive read mode end to end.

use std::path::Path;

use crate::util::{SMALL, command, ok, simulate};

/// The files of stack NAME (data, sidecar, truth).
fn stack_bytes(dir: &Path, name: &str) -> Vec<Vec<u8>> {
    ["npy", "json", "truth.npy"]
        .iter()
        .map(|ext| std::fs::read(dir.join(format!("{name}.{ext}"))).unwrap())
        .collect()
}

fn simulate_with_threads(dir: &Path, name: &str, threads: &str, seed: &str) {
    let out = format!("{name}.npy");
    let mut args = vec!["simulate"];
    args.extend(SMALL);
    args.extend([
        "--motion",
        "linear:2,2",
        "--seed",
        seed,
        "--quiet",
        "--out",
        &out,
    ]);
    let mut cmd = command(dir, &args);
    cmd.env("RAYON_NUM_THREADS", threads);
    let status = cmd.status().unwrap();
    assert!(status.success(), "simulate with {threads} threads failed");
}

#[test]
fn same_seed_same_bytes_on_any_thread_count() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    simulate_with_threads(d, "a", "1", "3");
    simulate_with_threads(d, "b", "1", "3");
    simulate_with_threads(d, "c", "2", "3");
    simulate_with_threads(d, "e", "4", "3");
    simulate_with_threads(d, "other", "2", "4");
    let a = stack_bytes(d, "a");
    // The sidecars name their own truth files, so compare them with the
    // names swapped back.
    let same = |name: &str| {
        let mut b = stack_bytes(d, name);
        b[1] = String::from_utf8(b[1].clone())
            .unwrap()
            .replace(&format!("{name}.truth.npy"), "a.truth.npy")
            .into_bytes();
        b
    };
    assert!(a == same("b"), "two runs with seed 3 differ");
    assert!(a == same("c"), "1 and 2 threads differ");
    assert!(a == same("e"), "1 and 4 threads differ");
    // A different seed gives different noise (so the comparison above can fail).
    assert!(
        a[0] != stack_bytes(d, "other")[0],
        "seed 4 gave the same data as seed 3"
    );

    // The reconstructions are deterministic across thread counts too.
    for motion_estimator in [
        ["--motion", "paper"],
        ["--motion", "none"],
        ["--estimator", "first"],
        ["--estimator", "blue"],
    ] {
        let [a, b] =
            ["1", "2"].map(|threads| reconstruct_bytes(d, "a.npy", &motion_estimator, threads));
        assert!(
            a == b,
            "reconstruct {motion_estimator:?} differs between 1 and 2 threads"
        );
    }
    // ... and they are not all the same image (so the comparison can fail)
    let none = reconstruct_bytes(d, "a.npy", &["--motion", "none"], "2");
    let first = reconstruct_bytes(d, "a.npy", &["--estimator", "first"], "2");
    assert!(none.0 != first.0, "blue and first gave the same image");
}

/// The image and variance files `reconstruct STACK ARGS` writes with
/// `threads` threads (variance empty where the estimator reports none).
fn reconstruct_bytes(dir: &Path, stack: &str, args: &[&str], threads: &str) -> (Vec<u8>, Vec<u8>) {
    let (out, var) = (format!("r{threads}.npy"), format!("v{threads}.npy"));
    let _ = std::fs::remove_file(dir.join(&var));
    let mut all = vec!["reconstruct", stack, "--quiet", "--out", &out];
    all.extend(args);
    let first = args.contains(&"first");
    if !first {
        all.extend(["--variance", &var]);
    }
    let mut cmd = command(dir, &all);
    cmd.env("RAYON_NUM_THREADS", threads);
    assert!(
        cmd.status().unwrap().success(),
        "reconstruct {args:?} failed"
    );
    let read = |name: &str| std::fs::read(dir.join(name)).unwrap();
    (read(&out), if first { Vec::new() } else { read(&var) })
}

#[test]
fn destructive_mode_end_to_end() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    simulate(d, "s", &["--mode", "destructive"]);
    let info = ok(d, &["info", "s.npy"]).stdout;
    assert!(info.contains("\"mode\": \"destructive\""), "{info}");

    // rmse (scene levels): paper_std mixes DV and levels as the paper does,
    // which only means something with the non-destructive automatic gain.
    let mut rmse = std::collections::BTreeMap::new();
    for estimator in ["first", "last", "liu", "blue", "paper"] {
        let out = format!("{estimator}.tif");
        ok(
            d,
            &[
                "reconstruct",
                "s.npy",
                "--estimator",
                estimator,
                "--quiet",
                "--out",
                &out,
            ],
        );
        let json = ok(d, &["evaluate", &out, "--truth", "s.json", "--json"]).stdout;
        let v: serde_json::Value = serde_json::from_str(&json).unwrap();
        let r = v["rmse"].as_f64().unwrap();
        assert!(r.is_finite(), "{estimator}: {json}");
        rmse.insert(estimator, r);
    }
    // A static scene: using all 4 independent frames halves the noise of one
    // frame scaled by 4; 1.5x is a loose margin. In destructive mode `last`
    // is the sum of the frames, as good as the others.
    let first = rmse["first"];
    for estimator in ["last", "liu", "blue", "paper"] {
        assert!(rmse[estimator] * 1.5 < first, "{estimator}: {rmse:?}");
    }
    ok(
        d,
        &[
            "reconstruct",
            "s.npy",
            "--quiet",
            "--out",
            "b.npy",
            "--variance",
            "v.npy",
        ],
    );
    let v = crate::util::read_image(&d.join("v.npy"));
    assert!(v.iter().all(|&x| x.is_finite() && x > 0.0));
}
