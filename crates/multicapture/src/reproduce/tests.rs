use super::*;

/// `../shared/data` (the tests that use it are ignored when it is absent).
fn data_dir() -> PathBuf {
    let p = crate::shared_data::path("data");
    assert!(
        p.join("cameraman.png").is_file() && p.join("lena.png").is_file(),
        "{} lacks cameraman.png or lena.png",
        p.display()
    );
    p
}

#[test]
fn stat_is_mean_and_sample_std() {
    let s = Stat::of(&[1.0, 2.0, 3.0, 6.0]);
    assert_eq!(s.mean, 3.0);
    // sum of squares 4 + 1 + 0 + 9 = 14, over n - 1 = 3.
    assert!((s.std - (14.0f64 / 3.0).sqrt()).abs() < 1e-12);
    assert_eq!(Stat::of(&[2.5]).std, 0.0);
}

#[test]
fn bad_configuration_is_a_clear_error() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = Table1Config::paper(dir.path(), 1);
    let msg = run_table1(&cfg, &NoProgress).unwrap_err().to_string();
    assert!(
        msg.contains("lena.png") && msg.contains("not found"),
        "{msg}"
    );
    let cfg = Table1Config {
        seeds: 0,
        ..Table1Config::paper(dir.path(), 1)
    };
    let msg = run_table1(&cfg, &NoProgress).unwrap_err().to_string();
    assert!(msg.contains("seeds"), "{msg}");
}

#[test]
#[ignore = "needs ../shared/data"]
fn reduced_run_writes_exactly_the_keys() {
    let data = data_dir();
    let cfg = Table1Config {
        sensor_px: 48,
        ..Table1Config::paper(&data, 1)
    };
    let table = run_table1(&cfg, &NoProgress).unwrap();
    let out = tempfile::tempdir().unwrap();
    let dir = out.path().join("t1");
    table.write(&dir).unwrap();
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("table.json")).unwrap()).unwrap();
    let obj = json.as_object().unwrap();
    let mut images: Vec<&str> = obj.keys().map(|k| k.as_str()).collect();
    images.sort();
    assert_eq!(images, ["cameraman", "checker", "lena"]);
    for (_, rows) in obj {
        let rows = rows.as_object().unwrap();
        assert_eq!(rows.len(), TABLE1_ROWS.len() + 1);
        let noise_free = rows[NOISE_FREE_ROW].as_object().unwrap();
        assert_eq!(noise_free.keys().collect::<Vec<_>>(), ["paper_std"]);
        assert!(noise_free["paper_std"]["mean"].as_f64().unwrap() >= 0.0);
        for row in TABLE1_ROWS {
            let metrics = rows[row.name].as_object().unwrap();
            let mut keys: Vec<&str> = metrics.keys().map(|k| k.as_str()).collect();
            keys.sort();
            assert_eq!(keys, ["paper_std", "psnr_db", "rmse", "ssim"]);
            for (_, stat) in metrics {
                let stat = stat.as_object().unwrap();
                assert_eq!(stat.len(), 2);
                assert!(stat["mean"].as_f64().unwrap().is_finite());
                assert_eq!(stat["std"].as_f64().unwrap(), 0.0);
            }
        }
    }
    let md = std::fs::read_to_string(dir.join("table.md")).unwrap();
    assert!(md.contains("paper (published)") && md.contains("paper code (Octave, 3 seeds)"));
    for name in [
        "cameraman_10-ms.png",
        "lena_paper-motion-paper-estimator.png",
        "checker_fig6a_estimated_t0.png",
        "checker_fig6b_perfect_t1.png",
    ] {
        let img = image::open(dir.join(name)).unwrap().to_luma8();
        assert!(img.width() >= 48, "{name}");
    }
}

/// The faithful rows against the paper's own code on Octave (mean of 3
/// seeds). One seed of ours against a 3-seed mean: the tolerances are
/// generous bands (a few times the seed spread the 3-seed runs show), meant
/// to catch a broken setup or metric, not to measure agreement.
#[test]
#[ignore = "needs ../shared/data"]
fn faithful_rows_land_near_the_paper_code() {
    let data = data_dir();
    let cfg = Table1Config {
        images: vec![TABLE1_IMAGES[0], TABLE1_IMAGES[2]],
        rows: TABLE1_ROWS[..4].to_vec(),
        ..Table1Config::paper(&data, 1)
    };
    let table = run_table1(&cfg, &NoProgress).unwrap();
    // Relative tolerance per paper row: 10 ms, 160 ms, estimated, perfect.
    let tol = [0.03, 0.10, 0.25, 0.40];
    for im in &table.images {
        for k in 0..4 {
            let ours = im.stats[k].paper_std.mean;
            let octave = im.image.octave[k];
            assert!(
                (ours - octave).abs() <= tol[k] * octave,
                "{} {}: ours {ours:.3}, Octave {octave}",
                im.image.name,
                PAPER_ROWS[k]
            );
        }
    }
}

#[test]
fn results_do_not_depend_on_the_thread_count() {
    // Built-in checker only: needs no data files.
    let cfg = Table1Config {
        sensor_px: 40,
        images: vec![TABLE1_IMAGES[0]],
        ..Table1Config::paper("/nonexistent", 2)
    };
    let run = |threads: usize| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap()
            .install(|| run_table1(&cfg, &NoProgress).unwrap())
    };
    let (one, three) = (run(1), run(3));
    assert_eq!(one.images[0].per_seed, three.images[0].per_seed);
    assert_eq!(one.to_json().unwrap(), three.to_json().unwrap());
    // Two seeds differ, so the spread is a real one.
    assert!(one.images[0].stats[0].paper_std.std > 0.0);
}

#[test]
fn noise_free_line_is_c_minus_one_times_the_truth_spread() {
    // Built-in checker, small: needs no data files.
    let sensor = SensorConfig {
        seed: 3,
        ..SensorConfig::default()
    };
    let motion = sample_motion(
        &MotionSpec::Linear {
            drow: 4.0,
            dcol: 4.0,
        },
        sensor.captures,
        sensor.substeps,
    )
    .unwrap();
    let window = Window {
        row: 210,
        col: 200,
        rows: 40,
        cols: 40,
    };
    let scene = Chart::Checker.render();
    let sim = simulate_motion(&scene, window, Some(8), &motion, &sensor, &NoProgress).unwrap();
    let meta = sim.stack.meta();
    let e_per_level = meta.truth.as_ref().unwrap().electrons_per_level_per_capture;
    let c = e_per_level * sim.stack.captures() as f64 / meta.gain_e_per_dv;
    // The auto gain maps the brightest noisy read to 255, so c is near 1
    // but not 1 (below 1 on the checker, whose brightest level is 255).
    assert!((c - 1.0).abs() > 1e-3, "c = {c}");
    let t = sim.truth.mapv(f64::from);
    let n = t.len() as f64;
    let mean = t.sum() / n;
    let spread = (t.mapv(|v| (v - mean).powi(2)).sum() / (n - 1.0)).sqrt();
    let got = noise_free_paper_std(&sim.stack, sim.truth.view()).unwrap();
    let want = (c - 1.0).abs() * spread;
    // f32 rounding of the scaled image only.
    assert!((got - want).abs() <= 1e-5 * want, "{got} vs {want}");
}

/// The claim the noise-free line rests on, by Monte Carlo: for an image
/// `c * (truth + e)` with zero-mean errors, the mean of the figure's square
/// is the noise-free square plus `c^2 sigma^2`; clamping the same estimates
/// at 0 (biased, where the truth is 0) brings the figure below the
/// noise-free line.
#[test]
fn only_a_biased_estimate_goes_below_the_noise_free_line() {
    use ndarray::Zip;
    use rand::{RngExt, SeedableRng};
    let (rows, cols) = (50, 100);
    // Half black (the paper's border), half a ramp of levels 50..=199.
    let truth = Array2::from_shape_fn((rows, cols), |(_, c)| {
        if c < cols / 2 {
            0.0f32
        } else {
            (50 + (c - cols / 2) * 3) as f32
        }
    });
    let (c, sigma) = (1.2f64, 2.0f64);
    let ideal = truth.mapv(|v| (f64::from(v) * c) as f32);
    let f0 = metrics::paper_std(ideal.view(), truth.view()).unwrap();
    let trials = 400;
    let mut rng = rand::rngs::StdRng::seed_from_u64(41);
    let (mut excess, mut excess_clamped) = (Vec::new(), Vec::new());
    for _ in 0..trials {
        let e = Array2::from_shape_simple_fn((rows, cols), || {
            sigma * rng.sample::<f64, _>(rand_distr::StandardNormal)
        });
        let noisy = Zip::from(&truth)
            .and(&e)
            .map_collect(|&t, &e| (c * (f64::from(t) + e)) as f32);
        let clamped = noisy.mapv(|v| v.max(0.0));
        let f = metrics::paper_std(noisy.view(), truth.view()).unwrap();
        let fc = metrics::paper_std(clamped.view(), truth.view()).unwrap();
        excess.push(f * f - f0 * f0);
        excess_clamped.push(fc * fc - f0 * f0);
    }
    let excess = Stat::of(&excess);
    let expected = c * c * sigma * sigma;
    // Five standard errors of the mean over the trials.
    let tol = 5.0 * excess.std / (trials as f64).sqrt();
    assert!(
        (excess.mean - expected).abs() <= tol,
        "unbiased: mean excess {} vs c^2 sigma^2 = {expected} (tolerance {tol})",
        excess.mean
    );
    let clamped = Stat::of(&excess_clamped);
    assert!(
        clamped.mean + 5.0 * clamped.std / (trials as f64).sqrt() < 0.0,
        "clamped: mean excess {} should be below 0",
        clamped.mean
    );
}
