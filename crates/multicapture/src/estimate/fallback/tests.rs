use ndarray::{Array2, Array4};

use super::*;
use crate::estimate::testutil::{cholesky_solve, rng};
use crate::estimate::tracked::{TrackNoise, gls_weights, sweep};
use crate::estimate::{PixelEstimator, reconstruct_pixels};
use crate::metrics;
use crate::progress::NoProgress;
use crate::simulate::{SensorConfig, Window, simulate_scene};

/// A sensor in electrons (no ADC), the paper's noise, `photons` per level.
fn sensor(seed: u64, captures: usize, photons: f64) -> SensorConfig {
    SensorConfig {
        captures,
        adc_bits: None,
        photons_per_level: photons,
        seed,
        ..SensorConfig::default()
    }
}

/// A seeded smooth-plus-edges texture of `n x n` levels in 20..235.
fn texture(n: usize, seed: u64) -> Array2<f64> {
    let mut g = rng(seed, 0);
    let blobs: Vec<(f64, f64, f64, f64)> = (0..12)
        .map(|_| {
            use rand::RngExt;
            (
                g.random_range(0.0..n as f64),
                g.random_range(0.0..n as f64),
                g.random_range(2.0..(n as f64 / 4.0)),
                g.random_range(-90.0..90.0),
            )
        })
        .collect();
    Array2::from_shape_fn((n, n), |(r, c)| {
        let mut v = 128.0;
        for &(br, bc, rad, amp) in &blobs {
            if ((r as f64 - br).powi(2) + (c as f64 - bc).powi(2)).sqrt() < rad {
                v += amp;
            }
        }
        v.clamp(20.0, 235.0)
    })
}

fn global_displacement(positions: &[[f64; 2]], rows: usize, cols: usize) -> Array4<f32> {
    Array4::from_shape_fn((positions.len(), rows, cols, 2), |(k, _, _, a)| {
        (positions[k][a] - positions[0][a]) as f32
    })
}

/// Linear motion of `(dr, dc)` pixels per capture, unrounded.
fn linear(n: usize, dr: f64, dc: f64) -> Vec<[f64; 2]> {
    (0..n).map(|k| [dr * k as f64, dc * k as f64]).collect()
}

fn jump() -> TrackedOptions {
    TrackedOptions {
        jump_sigma: Some(crate::pipeline::JUMP_SIGMA),
        ..TrackedOptions::default()
    }
}

fn noise() -> TrackNoise {
    TrackNoise {
        read_var_e2: 3600.0,
        reset_var_e2: 3600.0,
        destructive: false,
        dark_e: 0.0,
    }
}

fn sample(capture: usize, taps: &[(usize, f32)], value_e: f64) -> Sample {
    let mut s = Sample {
        capture,
        value_e,
        n_taps: taps.len(),
        ..Sample::default()
    };
    // no response map: the shot and read factors are the same
    s.w2 = taps.iter().map(|(_, w)| f64::from(*w).powi(2)).sum();
    s.w2_read = s.w2;
    s.taps[..taps.len()].copy_from_slice(taps);
    s
}

/// The dense covariance of a chain of samples, as [`sweep`] models it.
fn dense(samples: &[Sample], shot: f64, noise: &TrackNoise) -> Vec<Vec<f64>> {
    let n = samples.len();
    let mut c = vec![vec![0.0; n]; n];
    for i in 0..n {
        let s = &samples[i];
        c[i][i] = s.w2 * (shot + noise.increment_read_var(s.capture));
        if i + 1 < n && samples[i + 1].capture == s.capture + 1 {
            let mut shared = 0.0;
            for &(p, w) in &s.taps[..s.n_taps] {
                for &(q, v) in &samples[i + 1].taps[..samples[i + 1].n_taps] {
                    if p == q {
                        shared += f64::from(w) * f64::from(v);
                    }
                }
            }
            c[i][i + 1] = -noise.read_var_e2 * shared;
            c[i + 1][i] = c[i][i + 1];
        }
    }
    c
}

#[test]
fn gls_weights_are_the_dense_gls_weights() {
    // a chain that changes pixel, skips a capture and reads between pixels
    let samples = vec![
        sample(1, &[(5, 1.0)], 310.0),
        sample(2, &[(5, 1.0)], 280.0),
        sample(3, &[(5, 0.6), (6, 0.4)], 305.0),
        sample(4, &[(6, 1.0)], 330.0),
        sample(6, &[(7, 1.0)], 290.0),
        sample(7, &[(7, 0.5), (8, 0.5)], 300.0),
    ];
    let shot = 300.0;
    let n = noise();
    let (mut factors, mut w) = (Vec::new(), Vec::new());
    gls_weights(&samples, shot, &n, &mut factors, &mut w);
    let c = dense(&samples, shot, &n);
    let x = cholesky_solve(&c, &vec![1.0; samples.len()]);
    let info: f64 = x.iter().sum();
    for (a, b) in w.iter().zip(&x) {
        assert!((a - b / info).abs() < 1e-12, "{a} vs {}", b / info);
    }
    assert!((w.iter().sum::<f64>() - 1.0).abs() < 1e-12);
    let st = sweep(&samples, shot, &n);
    let mean: f64 = w.iter().zip(&samples).map(|(w, s)| w * s.value_e).sum();
    assert!((mean - st.mean()).abs() < 1e-9, "{mean} vs {}", st.mean());
    // the property step 2 rests on: C w = 1 / info, so a GLS mean has the
    // same covariance, its variance, with every one of its samples
    for row in &c {
        let cw: f64 = row.iter().zip(&w).map(|(a, b)| a * b).sum();
        assert!((cw - 1.0 / st.info).abs() < 1e-9 / st.info);
    }
}

#[test]
fn interpolation_error_is_the_bilinear_interpolation() {
    use rand::RngExt;
    let mut g = rng(11, 0);
    let f: [[f64; 3]; 3] =
        std::array::from_fn(|_| std::array::from_fn(|_| g.random_range(0.0..255.0)));
    let at = |dr: isize, dc: isize| f[(dr + 1) as usize][(dc + 1) as usize];
    let bilinear = |er: f64, ec: f64| {
        let (sr, sc) = (er.signum() as isize, ec.signum() as isize);
        let (a, b) = (er.abs(), ec.abs());
        (1.0 - a) * (1.0 - b) * at(0, 0)
            + a * (1.0 - b) * at(sr, 0)
            + (1.0 - a) * b * at(0, sc)
            + a * b * at(sr, sc)
    };
    let samples: Vec<Sample> = (0..9)
        .map(|k| {
            let mut s = sample(k + 1, &[(0, 1.0)], 0.0);
            s.offset_px = [g.random_range(-0.5..0.5), g.random_range(-0.5..0.5)];
            s
        })
        .collect();
    let raw: Vec<f64> = (0..9).map(|_| g.random_range(0.1..1.0)).collect();
    let total: f64 = raw.iter().sum();
    let w: Vec<f64> = raw.iter().map(|v| v / total).collect();
    let m = OffsetMoments::of(&samples, &w);
    let direct: f64 = samples
        .iter()
        .zip(&w)
        .map(|(s, w)| {
            w * (bilinear(f64::from(s.offset_px[0]), f64::from(s.offset_px[1])) - at(0, 0))
        })
        .sum();
    let (e, _) = m.interpolation_error(at, |_, _| 1.0);
    // moments are stored as f32
    assert!(
        (e - direct).abs() < 1e-4 * (1.0 + direct.abs()),
        "{e} vs {direct}"
    );
}

#[test]
fn window_means_are_the_means_of_the_finite_entries() {
    let mut g = rng(3, 0);
    let map = Array2::from_shape_fn((9, 13), |(r, c)| {
        use rand::RngExt;
        if (r * 13 + c) % 7 == 0 {
            f64::NAN
        } else {
            g.random_range(-5.0..5.0)
        }
    });
    let w = WindowMeans::new(&map);
    for h in [0, 1, 2, 4] {
        for r in 0..9usize {
            for c in 0..13usize {
                let (mut s, mut n) = (0.0, 0u32);
                for rr in r.saturating_sub(h)..(r + h + 1).min(9) {
                    for cc in c.saturating_sub(h)..(c + h + 1).min(13) {
                        if map[[rr, cc]].is_finite() {
                            s += map[[rr, cc]];
                            n += 1;
                        }
                    }
                }
                let (m, k) = w.at(r, c, h);
                assert_eq!(k, n);
                if n == 0 {
                    assert!(m.is_nan());
                    continue;
                }
                assert!(
                    (m - s / f64::from(n)).abs() < 1e-10,
                    "h {h} at {r},{c}: {m} vs {} (n {n})",
                    s / f64::from(n)
                );
            }
        }
    }
}

/// Monte Carlo over `seeds` noise seeds of one pixel's candidates on a 16x16
/// window moving `dc` px per capture (the displacement given: the truth).
fn candidates_by_seed(seeds: u64, dc: f64) -> (Vec<PixelCandidates>, f64) {
    let scene = texture(40, 5);
    let n = 12;
    let positions = linear(n, 0.0, dc);
    let d = global_displacement(&positions, 16, 16);
    let window = Window {
        row: 9,
        col: 9,
        rows: 16,
        cols: 16,
    };
    let mut out = Vec::new();
    let mut truth_e = 0.0;
    for seed in 1..=seeds {
        let sim = simulate_scene(
            &scene,
            window,
            None,
            &positions,
            &sensor(seed, n, 30.0),
            &NoProgress,
        )
        .unwrap();
        let inputs = TrackInputs::new(&sim.stack);
        let mut sc = Scratch {
            track: TrackScratch::new(n),
            own: TrackScratch::new(n),
            own_kept: Vec::new(),
            unused: Vec::new(),
            factors: Vec::new(),
            wt: Vec::new(),
            wo: Vec::new(),
            ws: Vec::new(),
            we: Vec::new(),
        };
        let plain = TrackedOptions::default();
        out.push(pixel_candidates(
            &inputs,
            d.view(),
            &plain,
            (8, 8),
            16,
            &mut sc,
        ));
        truth_e = f64::from(sim.truth[[8, 8]]) * sensor(1, n, 30.0).electrons_per_level();
    }
    (out, truth_e)
}

/// The sample covariance of two series.
fn sample_cov(a: &[f64], b: &[f64]) -> f64 {
    let n = a.len() as f64;
    let (ma, mb) = (a.iter().sum::<f64>() / n, b.iter().sum::<f64>() / n);
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - ma) * (y - mb))
        .sum::<f64>()
        / (n - 1.0)
}

#[test]
fn covariances_of_the_candidates_match_monte_carlo() {
    // 0.25 px per capture: the track changes pixel every 4 captures, so it
    // shares its first segment's reads with the own ramp
    let n = 600;
    let (px, _) = candidates_by_seed(n as u64, 0.25);
    let t: Vec<f64> = px.iter().map(|p| p.track.mu).collect();
    let o: Vec<f64> = px.iter().map(|p| p.own.mu).collect();
    let s: Vec<f64> = px.iter().map(|p| p.static_ramp.mu).collect();
    let d1: Vec<f64> = px.iter().map(|p| p.first.mu).collect();
    let mean = |f: &dyn Fn(&PixelCandidates) -> f64| px.iter().map(f).sum::<f64>() / n as f64;
    // a sample covariance of n pairs has standard error about sqrt((Va Vb +
    // C^2) / n); 4 of them
    let check = |name: &str, a: &[f64], b: &[f64], model: f64, va: f64, vb: f64| {
        let c = sample_cov(a, b);
        let se = ((va * vb + model * model) / n as f64).sqrt();
        assert!(
            (c - model).abs() < 4.0 * se,
            "{name}: sample {c:.1} model {model:.1} (se {se:.1})"
        );
    };
    let (vt, vo, vs, v1) = (
        mean(&|p| p.track.var),
        mean(&|p| p.own.var),
        mean(&|p| p.static_ramp.var),
        mean(&|p| p.first.var),
    );
    check("Cov(T, O)", &t, &o, mean(&|p| p.cov_track_own), vt, vo);
    check("Cov(T, S)", &t, &s, mean(&|p| p.cov_track_static), vt, vs);
    // the cross-validation's premise: every GLS candidate has its own
    // variance as its covariance with the first capture
    check("Cov(T, d1)", &t, &d1, vt, vt, v1);
    check("Cov(S, d1)", &s, &d1, vs, vs, v1);
    // and the model variances are the sample variances
    check("Var T", &t, &t, vt, vt, vt);
    check("Var S", &s, &s, vs, vs, vs);
    // the covariance is not the Hausman shortcut Var T: the track leaves the
    // pixel after its first segment
    assert!(mean(&|p| p.cov_track_own) < 0.8 * vt);
}

#[test]
fn first_capture_cross_validation_estimates_the_mean_squared_error() {
    // the static ramp of a moving pixel is biased; (S - d1)^2 - Var d1 + 2
    // Var S is unbiased for its mean squared error against the truth
    let n = 600;
    let (px, truth_e) = candidates_by_seed(n as u64, 0.5);
    let cv: Vec<f64> = px
        .iter()
        .map(|p| (p.static_ramp.mu - p.first.mu).powi(2) - p.first.var + 2.0 * p.static_ramp.var)
        .collect();
    let mse: Vec<f64> = px
        .iter()
        .map(|p| (p.static_ramp.mu - truth_e).powi(2))
        .collect();
    let (mcv, mmse) = (
        cv.iter().sum::<f64>() / n as f64,
        mse.iter().sum::<f64>() / n as f64,
    );
    let sd = (sample_cov(&cv, &cv) / n as f64).sqrt();
    assert!(
        (mcv - mmse).abs() < 4.0 * sd,
        "cross-validated {mcv:.1} vs mse {mmse:.1} (se {sd:.1})"
    );
    // and the static ramp is biased here, so the test is not trivial
    let bias = px.iter().map(|p| p.static_ramp.mu).sum::<f64>() / n as f64 - truth_e;
    assert!(bias.powi(2) > 4.0 * mean_var(&px));
}

fn mean_var(px: &[PixelCandidates]) -> f64 {
    px.iter().map(|p| p.static_ramp.var).sum::<f64>() / px.len() as f64
}

/// A textured 48x48 window of a 96x96 scene moving `per_capture` px per
/// capture, 16 captures, 30 photons per level.
fn moving(
    seed: u64,
    per_capture: [f64; 2],
    photons: f64,
) -> (CaptureStack<'static>, Array2<f32>, Array4<f32>) {
    let scene = texture(96, 9);
    let positions = linear(16, per_capture[0], per_capture[1]);
    let sim = simulate_scene(
        &scene,
        Window {
            row: 25,
            col: 25,
            rows: 48,
            cols: 48,
        },
        None,
        &positions,
        &sensor(seed, 16, photons),
        &NoProgress,
    )
    .unwrap();
    let d = global_displacement(&positions, 48, 48);
    (sim.stack, sim.truth, d)
}

fn rmse(stack: &CaptureStack, rec: &Reconstruction, truth: &Array2<f32>) -> f64 {
    metrics::evaluate(
        rec.image_dv.view(),
        truth.view(),
        stack.meta(),
        stack.captures(),
    )
    .unwrap()
    .rmse
}

#[test]
fn a_wrong_motion_gives_way_to_the_per_pixel_estimates() {
    // the scene moves right; the motion given says left
    let (stack, truth, d) = moving(2, [0.0, 0.5], 30.0);
    let wrong = d.mapv(|v| -v);
    let plain = reconstruct_tracked_for_test(&stack, &wrong);
    let (safe, choice) = reconstruct_with_fallback(
        &stack,
        wrong.view(),
        None,
        &jump(),
        &FallbackOptions::default(),
        &NoProgress,
    )
    .unwrap();
    let best_pixel = [
        PixelEstimator::Liu,
        PixelEstimator::Blue,
        PixelEstimator::First,
    ]
    .into_iter()
    .map(|e| {
        rmse(
            &stack,
            &reconstruct_pixels(&stack, e, &NoProgress).unwrap(),
            &truth,
        )
    })
    .fold(f64::INFINITY, f64::min);
    let (plain, safe) = (rmse(&stack, &plain, &truth), rmse(&stack, &safe, &truth));
    assert!(
        plain > 1.5 * best_pixel,
        "the wrong track is bad: {plain} vs {best_pixel}"
    );
    assert!(
        safe <= 1.02 * best_pixel,
        "fallback {safe} against the best per-pixel estimate {best_pixel}"
    );
    let left = choice.candidate.iter().filter(|&&k| k != 0).count();
    assert!(
        left > choice.candidate.len() / 2,
        "{left} pixels left the track"
    );
}

fn reconstruct_tracked_for_test(stack: &CaptureStack, d: &Array4<f32>) -> Reconstruction {
    crate::estimate::tracked::reconstruct_tracked(stack, d.view(), &jump(), &NoProgress).unwrap()
}

#[test]
fn the_true_motion_keeps_the_track_with_an_honest_variance() {
    // a fractional motion: the track reads between pixels
    let mut z2 = Vec::new();
    for seed in 1..=3 {
        let (stack, truth, d) = moving(seed, [0.15, 0.3], 30.0);
        let tracked = reconstruct_tracked_for_test(&stack, &d);
        let (safe, choice) = reconstruct_with_fallback(
            &stack,
            d.view(),
            None,
            &jump(),
            &FallbackOptions::default(),
            &NoProgress,
        )
        .unwrap();
        let (t, s) = (rmse(&stack, &tracked, &truth), rmse(&stack, &safe, &truth));
        assert!(
            s <= 1.02 * t,
            "seed {seed}: fallback {s} against the track {t}"
        );
        let kept = choice.candidate.iter().filter(|&&k| k == 0).count();
        assert!(
            kept > choice.candidate.len() * 9 / 10,
            "{kept} pixels kept the track"
        );
        // z of the result against the truth, in DV
        let scale = stack.captures() as f64 * sensor(1, 16, 30.0).electrons_per_level()
            / stack.meta().gain_e_per_dv;
        let var = safe.variance_dv2.as_ref().unwrap();
        for ((img, t), v) in safe.image_dv.iter().zip(truth.iter()).zip(var.iter()) {
            let e = f64::from(*img) - f64::from(*t) * scale;
            z2.push(e * e / f64::from(*v));
        }
    }
    let z = (z2.iter().sum::<f64>() / z2.len() as f64).sqrt();
    assert!((0.9..=1.2).contains(&z), "rms z {z}");
}

#[test]
fn a_static_scene_keeps_the_static_ramp() {
    let (stack, truth, d) = moving(4, [0.0, 0.0], 5.0);
    let (safe, _) = reconstruct_with_fallback(
        &stack,
        d.view(),
        None,
        &jump(),
        &FallbackOptions::default(),
        &NoProgress,
    )
    .unwrap();
    let blue = reconstruct_pixels(&stack, PixelEstimator::Blue, &NoProgress).unwrap();
    let (s, b) = (rmse(&stack, &safe, &truth), rmse(&stack, &blue, &truth));
    assert!(
        s <= 1.01 * b,
        "static: fallback {s} against none + blue {b}"
    );
}

#[test]
fn wrong_shape_is_an_error() {
    let (stack, _, d) = moving(1, [0.0, 0.0], 30.0);
    let small = d.slice(ndarray::s![..8, .., .., ..]).to_owned();
    let err = reconstruct_with_fallback(
        &stack,
        small.view(),
        None,
        &jump(),
        &FallbackOptions::default(),
        &NoProgress,
    )
    .unwrap_err()
    .to_string();
    assert!(err.contains("displacement"), "{err}");
}
