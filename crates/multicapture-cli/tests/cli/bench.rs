//! `bench` and scenes at any size (issue 18).

use super::util::ok;

/// `bench --json` times every stage of every run asked for, on a chart at
/// the size asked for, and says the peak memory.
#[test]
fn bench_times_each_stage_of_each_run() {
    let dir = tempfile::tempdir().unwrap();
    let r = ok(
        dir.path(),
        &[
            "bench",
            "--size",
            "40x48",
            "--captures",
            "4",
            "--run",
            "first,blue:none",
            "--json",
            "--quiet",
        ],
    );
    let v: serde_json::Value = serde_json::from_str(&r.stdout).unwrap();
    assert_eq!(v["rows"], 40);
    assert_eq!(v["cols"], 48);
    assert_eq!(v["captures"], 4);
    assert_eq!(v["stack_bytes"], 5 * 40 * 48 * 4);
    let stages: Vec<&str> = v["stages"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| s["stage"].as_str().unwrap())
        .collect();
    assert_eq!(
        stages,
        [
            "simulate",
            "first estimate",
            "first write",
            "blue:none estimate",
            "blue:none write"
        ]
    );
    for s in v["stages"].as_array().unwrap() {
        assert!(s["seconds"].as_f64().unwrap() >= 0.0);
        assert!(s["mpixel_reads_per_s"].as_f64().unwrap() > 0.0);
        if cfg!(target_os = "linux") {
            assert!(s["peak_rss_bytes"].as_u64().unwrap() > 40 * 48 * 4);
        }
    }
    // the table names the same stages; nothing is left in the folder
    let t = ok(
        dir.path(),
        &[
            "bench",
            "--size",
            "20x24",
            "--captures",
            "3",
            "--run",
            "last",
            "--quiet",
        ],
    );
    assert!(t.stdout.contains("last estimate") && t.stdout.contains("Mpixel-reads/s"));
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 0);
}

/// A chart at another size simulates a stack of that size, and
/// `reconstruct --timings` names the load and write stages.
#[test]
fn chart_at_any_size_and_timings_of_every_stage() {
    let dir = tempfile::tempdir().unwrap();
    ok(
        dir.path(),
        &[
            "simulate",
            "--scene",
            "chart:dead-leaves@30x70",
            "--captures",
            "3",
            "--out",
            "s.npy",
            "--quiet",
        ],
    );
    let info = ok(dir.path(), &["info", "s.npy"]).stdout;
    assert!(info.contains("(4, 30, 70)"), "{info}");
    let r = ok(
        dir.path(),
        &[
            "reconstruct",
            "s.npy",
            "--motion",
            "none",
            "--out",
            "o.npy",
            "--timings",
            "--quiet",
        ],
    );
    for stage in ["load:", "estimate:", "write:"] {
        assert!(r.stderr.contains(stage), "{stage} missing: {}", r.stderr);
    }
}
