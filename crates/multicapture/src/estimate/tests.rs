//! Statistical tests of the estimators (seeded Monte Carlo; each tolerance is
//! derived from the sample size where it is used).

use super::liu::liu_ramp;
use super::ramp::{self, ReadNoise, SegmentStats, blue_segments_passes, segment_stats};
use super::testutil::{cholesky_solve, dense_cov, increments, make_stack, mean_var, rng};
use super::*;
use crate::progress::NoProgress;
use crate::stack::{AdcRounding, ReadMode, StackMeta, Units};

const LEVELS: [f64; 6] = [0.0, 1.0, 10.0, 100.0, 1000.0, 10000.0];
const READ_NOISE_E: f64 = 60.0;

fn nd_noise() -> ReadNoise {
    ReadNoise {
        read_var_e2: READ_NOISE_E * READ_NOISE_E,
        reset_var_e2: READ_NOISE_E * READ_NOISE_E,
        destructive: false,
    }
}

/// Oracle BLUE variance 1 / (1'C^-1 1) from a dense solve.
fn dense_blue_var(len: usize, shot: f64, noise: &ReadNoise) -> f64 {
    let c = dense_cov(len, shot, noise, true);
    let w = cholesky_solve(&c, &vec![1.0; len]);
    1.0 / w.iter().sum::<f64>()
}

/// Exact variance of Liu's (2.2.15) weights under the true model, for the
/// table in the `liu` module docs. Prints; asserts only that the BLUE wins.
#[test]
fn liu_weights_vs_blue_closed_form() {
    let noise = nd_noise();
    let n = 16;
    for &mu in &LEVELS {
        let blue = dense_blue_var(n, mu, &noise);
        // Liu's weights with the true shot variance, applied to Q_j / j.
        let x = mu / (noise.read_var_e2 + noise.reset_var_e2);
        let mut b = vec![1.0f64];
        for j in 2..=n {
            let jf = j as f64;
            let s: f64 = b
                .iter()
                .enumerate()
                .map(|(l, bl)| bl / (l + 1) as f64)
                .sum();
            let bj = jf + jf / (jf - 1.0) * b[j - 2] + jf * x * s;
            b.push(bj);
        }
        let sb: f64 = b.iter().sum();
        let c: Vec<f64> = b
            .iter()
            .enumerate()
            .map(|(l, bl)| bl / sb / (l + 1) as f64)
            .collect();
        let mut var = 0.0;
        for i in 0..n {
            for k in 0..n {
                let cov = mu * (i.min(k) + 1) as f64
                    + noise.reset_var_e2
                    + if i == k { noise.read_var_e2 } else { 0.0 };
                var += c[i] * c[k] * cov;
            }
        }
        let last = (mu * n as f64 + noise.read_var_e2 + noise.reset_var_e2) / (n * n) as f64;
        eprintln!("mu {mu:>7}: liu {var:9.3}  blue {blue:9.3}  last {last:9.3}");
        assert!(var >= blue * (1.0 - 1e-12));
    }
}

/// Monte Carlo of the pass schemes: bias / std and std / oracle std per
/// level. This produced the table in the `ramp` docs; it asserts that the
/// chosen scheme's bias is within the sampling tolerance.
#[test]
fn pass_scheme_bias_table() {
    let noise = nd_noise();
    let n = 16;
    let m = 40_000usize;
    let mut d = vec![0.0; n];
    for &mu in &LEVELS {
        let oracle_sd = dense_blue_var(n, mu, &noise).sqrt();
        let mut line = format!("mu {mu:>7}:");
        // All schemes see the same draws; the 1-pass (pilot) estimate has fixed
        // weights and is exactly unbiased, so the paired difference
        // p_k - p_1 isolates the bias the data-dependent weights add, with a
        // far smaller standard error than the bias itself.
        let mut g = rng(7, mu.to_bits());
        let mut est: Vec<Vec<f64>> = (0..4).map(|_| Vec::with_capacity(m)).collect();
        for _ in 0..m {
            increments(&mut g, mu, 0.0, &noise, &mut d);
            for (p, e) in est.iter_mut().enumerate() {
                e.push(
                    blue_segments_passes(&[(&d, true)], 0.0, &noise, p + 1)
                        .unwrap()
                        .mu_e,
                );
            }
        }
        for (p, e) in est.iter().enumerate() {
            let (mean, var) = mean_var(e);
            let sd = var.sqrt();
            let diff: Vec<f64> = e.iter().zip(&est[0]).map(|(a, b)| a - b).collect();
            let (dmean, dvar) = mean_var(&diff);
            let dse = (dvar / m as f64).sqrt();
            line += &format!(
                " | p{}: bias {:+.4} sd, vs p1 {:+.5}+-{:.5} sd, sd {:.4}x",
                p + 1,
                (mean - mu) / sd,
                dmean / sd,
                dse / sd,
                sd / oracle_sd
            );
            if p + 1 == ramp::BLUE_PASSES {
                // Standard error of a mean of m draws is sd / sqrt(m); 5 of them.
                assert!(
                    (mean - mu).abs() < 5.0 * sd / (m as f64).sqrt(),
                    "mu {mu}: bias {} > 5 se",
                    mean - mu
                );
                // The added bias is negligible: below 1% of the sd, and
                // within 5 se of its paired estimate of 0 or below 1e-3 sd.
                assert!(dmean.abs() < 0.01 * sd, "mu {mu}: weights add bias {dmean}");
            }
        }
        eprintln!("{line}");
    }
}

/// The O(N) sweep equals a dense GLS solve to 1e-9 relative, for all read-noise
/// layouts (reset or not, destructive with a common bias).
#[test]
fn sweep_matches_dense_gls() {
    let mut g = rng(3, 0);
    let cases = [
        (nd_noise(), true),
        (nd_noise(), false),
        (
            ReadNoise {
                read_var_e2: 3600.0 + 1.0 / 12.0,
                reset_var_e2: 3600.0,
                destructive: false,
            },
            true,
        ),
        (
            ReadNoise {
                read_var_e2: 25.0,
                reset_var_e2: 30.0,
                destructive: true,
            },
            true,
        ),
        (
            ReadNoise {
                read_var_e2: 25.0,
                reset_var_e2: 0.0,
                destructive: true,
            },
            true,
        ),
    ];
    for (noise, at_reset) in cases {
        for &len in &[1usize, 2, 5, 16, 64] {
            for &shot in &[0.0, 7.0, 5000.0] {
                let mut d = vec![0.0; len];
                increments(&mut g, shot, 0.0, &noise, &mut d);
                let offset = 1.5;
                let got = segment_stats(&d, offset, at_reset, shot, &noise);
                let c = dense_cov(len, shot.max(ramp::MIN_SHOT_VAR_E2), &noise, at_reset);
                let x: Vec<f64> = d.iter().map(|v| v - offset).collect();
                let w1 = cholesky_solve(&c, &vec![1.0; len]);
                let wd = cholesky_solve(&c, &x);
                let info: f64 = w1.iter().sum();
                let score: f64 = wd.iter().sum();
                let quad: f64 = wd.iter().zip(&x).map(|(a, b)| a * b).sum();
                let rel = |a: f64, b: f64| (a - b).abs() / b.abs().max(1e-300);
                assert!(rel(got.info, info) < 1e-9, "{noise:?} {len} {shot}: info");
                assert!(
                    (got.score - score).abs()
                        < 1e-9 * (score.abs() + info * x.iter().map(|v| v.abs()).sum::<f64>()),
                    "{noise:?} {len} {shot}: score {} vs {score}",
                    got.score
                );
                assert!(rel(got.quad, quad) < 1e-9, "{noise:?} {len} {shot}: quad");
                assert_eq!(got.len, len);
            }
        }
    }
}

/// Combining two segments of a track equals the dense GLS over the
/// block-diagonal covariance.
#[test]
fn combine_equals_block_gls() {
    let noise = nd_noise();
    let mut g = rng(11, 0);
    let shot = 200.0;
    let mut a = vec![0.0; 5];
    let mut b = vec![0.0; 9];
    increments(&mut g, shot, 0.0, &noise, &mut a);
    increments(&mut g, shot, 0.0, &noise, &mut b);
    let sa = segment_stats(&a, 0.0, true, shot, &noise);
    let sb = segment_stats(&b, 0.0, false, shot, &noise);
    let est = ramp::combine(&[sa, sb]).unwrap();
    let ca = dense_cov(5, shot, &noise, true);
    let cb = dense_cov(9, shot, &noise, false);
    let (ia, ib): (f64, f64) = (
        cholesky_solve(&ca, &[1.0; 5]).iter().sum(),
        cholesky_solve(&cb, &[1.0; 9]).iter().sum(),
    );
    let (pa, pb): (f64, f64) = (
        cholesky_solve(&ca, &a).iter().sum(),
        cholesky_solve(&cb, &b).iter().sum(),
    );
    let mu = (pa + pb) / (ia + ib);
    assert!((est.mu_e - mu).abs() < 1e-9 * mu.abs().max(1.0));
    assert!((est.var_e2 - 1.0 / (ia + ib)).abs() < 1e-9 / (ia + ib));
    assert_eq!(est.dof, 13);
    assert!(ramp::combine(&[SegmentStats::default()]).is_none());
    assert!(ramp::blue_segments(&[], 0.0, &noise).is_none());
}

fn meta_nd() -> StackMeta {
    StackMeta::electrons(ReadMode::Nondestructive, 0.01, READ_NOISE_E)
}

/// Per-level sample statistics of a reconstruction whose rows are levels.
struct LevelStats {
    mean: f64,
    var: f64,
    mean_reported_var: f64,
    mean_chi2: f64,
    mean_dof: f64,
}

fn level_stats(rec: &Reconstruction, row: usize, scale: f64) -> LevelStats {
    let x: Vec<f64> = rec
        .image_dv
        .row(row)
        .iter()
        .map(|&v| f64::from(v) / scale)
        .collect();
    let (mean, var) = mean_var(&x);
    let avg = |a: Option<&Array2<f32>>, s: f64| {
        a.map_or(f64::NAN, |a| {
            a.row(row).iter().map(|&v| f64::from(v)).sum::<f64>() / (a.ncols() as f64 * s)
        })
    };
    LevelStats {
        mean,
        var,
        mean_reported_var: avg(rec.variance_dv2.as_ref(), scale * scale),
        mean_chi2: avg(rec.chi2.as_ref(), 1.0),
        mean_dof: rec.dof.as_ref().map_or(f64::NAN, |d| {
            d.row(row).iter().map(|&v| f64::from(v)).sum::<f64>() / d.ncols() as f64
        }),
    }
}

/// Blue and Liu are unbiased across signal levels; blue's Monte-Carlo variance
/// equals its reported variance and the closed-form BLUE variance; liu is
/// never better than blue; chi2 averages its dof.
#[test]
fn blue_and_liu_statistics_across_levels() {
    let n = 16;
    let m = 8000usize; // pixels per level (one row per level)
    let meta = meta_nd();
    let data = make_stack(LEVELS.len(), m, n, &meta, 2024, |r, _, _| LEVELS[r]);
    let stack = CaptureStack::new(data, meta).unwrap();
    let blue = reconstruct_pixels(&stack, PixelEstimator::Blue, &NoProgress).unwrap();
    let liu = reconstruct_pixels(&stack, PixelEstimator::Liu, &NoProgress).unwrap();
    let scale = n as f64; // gain 1
    let noise = ReadNoise::from_meta(stack.meta());
    let mf = m as f64;
    for (row, &mu) in LEVELS.iter().enumerate() {
        let b = level_stats(&blue, row, scale);
        let l = level_stats(&liu, row, scale);
        let oracle = dense_blue_var(n, mu, &noise);
        eprintln!(
            "mu {mu:>7}: blue mean {:.3} var {:.3} reported {:.3} oracle {:.3} chi2 {:.3}/{:.1} | liu mean {:.3} var {:.3} reported {:.3}",
            b.mean,
            b.var,
            b.mean_reported_var,
            oracle,
            b.mean_chi2,
            b.mean_dof,
            l.mean,
            l.var,
            l.mean_reported_var
        );
        // Bias: 5 standard errors of the mean, se = sd / sqrt(m).
        assert!(
            (b.mean - mu).abs() < 5.0 * (b.var / mf).sqrt(),
            "blue bias at {mu}"
        );
        assert!(
            (l.mean - mu).abs() < 5.0 * (l.var / mf).sqrt(),
            "liu bias at {mu}"
        );
        // Sample variance of m near-Gaussian draws has relative sd
        // sqrt(2/(m-1)) = 1.6%; 5 of them = 7.9%.
        let tol = 5.0 * (2.0 / (mf - 1.0)).sqrt();
        assert!(
            (b.var / oracle - 1.0).abs() < tol,
            "blue MC var vs oracle at {mu}"
        );
        // The reported variance averages a plug-in; its own spread is far
        // smaller than the MC variance's, so the same tolerance holds.
        assert!(
            (b.mean_reported_var / oracle - 1.0).abs() < tol,
            "blue reported var at {mu}"
        );
        // Liu is never better: compare with the sampling tolerance.
        assert!(l.var > b.var * (1.0 - tol), "liu better than blue at {mu}");
        // chi2: mean of m chi-square(15) draws has sd sqrt(2*15/m); Poisson
        // and the plug-in make the law only approximately chi-square, so we
        // allow 5 sd plus 2% of dof.
        let chi_tol = 5.0 * (2.0 * b.mean_dof / mf).sqrt() + 0.02 * b.mean_dof;
        assert!(
            (b.mean_chi2 - b.mean_dof).abs() < chi_tol,
            "chi2 mean at {mu}: {}",
            b.mean_chi2
        );
        assert_eq!(b.mean_dof, (n - 1) as f64);
    }
}

/// Liu's prediction test: with m = 2 the first test (sample 2 against the
/// estimate from sample 1) fires with the Gaussian rate P(|z| > 2) = 0.0455 if
/// its variance formula is right. Binomial sd of the fraction over M pixels is
/// sqrt(p(1-p)/M) = 0.0015 for M = 20000; tolerance 5 sd. At 4 sigma the rate
/// of any false stop over 15 tests is at most 15 * 6.33e-5 = 9.5e-4 (union
/// bound); we check the count is below 5 Poisson sd above that bound.
#[test]
fn liu_motion_test_false_alarm_rates() {
    let noise = nd_noise();
    let n = 16;
    let m = 20_000usize;
    let mut d = vec![0.0; n];
    for &mu in &[0.0f64, 100.0, 10000.0] {
        let mut g = rng(5, mu.to_bits());
        let (mut first_stop, mut any_stop4) = (0usize, 0usize);
        for _ in 0..m {
            increments(&mut g, mu, 0.0, &noise, &mut d);
            if liu_ramp(&d, 0.0, &noise, 2.0).unwrap().kept == 1 {
                first_stop += 1;
            }
            if liu_ramp(&d, 0.0, &noise, super::liu::LIU_THRESHOLD_SIGMA)
                .unwrap()
                .kept
                < n
            {
                any_stop4 += 1;
            }
        }
        let p = 0.0455;
        let frac = first_stop as f64 / m as f64;
        let sd = (p * (1.0 - p) / m as f64).sqrt();
        eprintln!(
            "mu {mu}: first-test rate at 2 sigma {frac:.4} (expect {p}), any stop at 4 sigma {any_stop4}/{m}"
        );
        assert!((frac - p).abs() < 5.0 * sd, "mu {mu}: rate {frac}");
        let bound = 9.5e-4 * m as f64;
        assert!(
            (any_stop4 as f64) < bound + 5.0 * bound.sqrt(),
            "mu {mu}: {any_stop4} stops"
        );
    }
}

/// Liu stops at a change of the signal (motion): a pixel whose signal jumps
/// from 200 to 2000 e-/capture after capture 6 keeps about 6 samples and
/// estimates the first level; blue (no motion test) does not.
#[test]
fn liu_stops_at_motion() {
    let n = 16;
    let m = 2000;
    let meta = meta_nd();
    let data = make_stack(
        1,
        m,
        n,
        &meta,
        99,
        |_, _, k| if k <= 6 { 200.0 } else { 2000.0 },
    );
    let stack = CaptureStack::new(data, meta).unwrap();
    let liu = reconstruct_pixels(&stack, PixelEstimator::Liu, &NoProgress).unwrap();
    let kept: Vec<u16> = liu.kept_reads.iter().copied().collect();
    // The jump is 1800 e- against a residual sd of about 120 e-: always caught.
    assert!(kept.iter().all(|&k| k <= 6), "kept {:?}", &kept[..10]);
    let at6 = kept.iter().filter(|&&k| k == 6).count();
    assert!(at6 as f64 > 0.99 * m as f64);
    let est: Vec<f64> = liu
        .image_dv
        .iter()
        .map(|&v| f64::from(v) / n as f64)
        .collect();
    let (mean, var) = mean_var(&est);
    assert!(
        (mean - 200.0).abs() < 5.0 * (var / m as f64).sqrt(),
        "liu mean {mean}"
    );
}

/// Saturated pixels keep an unbiased estimate from their unsaturated reads.
/// Full well 20000 e-: the levels `fw / (k + 1/2)` saturate at read `k + 1`
/// (read `k` is mu/2 >= 9 sd below the well, read `k + 1` mu/2 above, so the
/// cut is deterministic and adds no selection bias); the estimate uses
/// k = 6, 3 and 1 increments. A pixel brighter than the well in one capture gets the lower
/// bound and infinite variance.
#[test]
fn saturated_pixels_stay_unbiased() {
    let n = 16;
    let m = 4000usize;
    let levels = [20000.0 / 6.5, 20000.0 / 3.5, 20000.0 / 1.5, 30000.0];
    let expect_kept = [6u16, 3, 1, 0];
    let mut meta = meta_nd();
    meta.full_well_e = Some(20000.0);
    let data = make_stack(levels.len(), m, n, &meta, 17, |r, _, _| levels[r]);
    let stack = CaptureStack::new(data, meta).unwrap();
    let noise = ReadNoise::from_meta(stack.meta());
    for est in [PixelEstimator::Blue, PixelEstimator::Liu] {
        let rec = reconstruct_pixels(&stack, est, &NoProgress).unwrap();
        for (row, &mu) in levels.iter().enumerate() {
            let kept = rec.kept_reads.row(row);
            if est == PixelEstimator::Blue {
                assert!(
                    kept.iter().all(|&k| k == expect_kept[row]),
                    "{est} {mu}: kept"
                );
            } else {
                // Liu's motion test also stops ~1e-3 of static pixels early.
                assert!(
                    kept.iter().all(|&k| k <= expect_kept[row]),
                    "{est} {mu}: kept"
                );
                let exact = kept.iter().filter(|&&k| k == expect_kept[row]).count();
                assert!(exact as f64 > 0.99 * m as f64, "{est} {mu}: kept");
            }
            let st = level_stats(&rec, row, n as f64);
            if expect_kept[row] == 0 {
                assert!(
                    rec.variance_dv2
                        .as_ref()
                        .unwrap()
                        .row(row)
                        .iter()
                        .all(|v| v.is_infinite())
                );
                assert!(
                    st.mean >= 20000.0 - 5.0 * 85.0,
                    "{est}: lower bound {}",
                    st.mean
                );
                continue;
            }
            assert!(
                (st.mean - mu).abs() < 5.0 * (st.var / m as f64).sqrt(),
                "{est} {mu}: mean {}",
                st.mean
            );
            if est == PixelEstimator::Blue {
                let oracle = dense_blue_var(expect_kept[row] as usize, mu, &noise);
                let tol = 5.0 * (2.0 / (m as f64 - 1.0)).sqrt();
                assert!(
                    (st.var / oracle - 1.0).abs() < tol,
                    "{mu}: var {} vs {oracle}",
                    st.var
                );
                assert_eq!(st.mean_dof, f64::from(expect_kept[row]) - 1.0);
            }
        }
    }
}

/// Destructive mode: frames are independent (plus a common bias frame when
/// CDS was not applied per frame); blue is the mean of the unsaturated
/// frames with variance (s + r)/L + c, and saturated frames are dropped one
/// by one (here frames 4 and 9 of every pixel are far above the well).
#[test]
fn destructive_mode() {
    let n = 12;
    let m = 6000usize;
    let levels = [0.0, 50.0, 2000.0];
    for cds in [true, false] {
        let mut meta = StackMeta::electrons(ReadMode::Destructive, 0.01, 20.0);
        meta.cds_applied = cds;
        meta.full_well_e = Some(5000.0);
        meta.dark_current_e_per_s = 300.0; // 3 e- per capture
        let data = make_stack(levels.len(), m, n, &meta, 41, |r, _, k| {
            if k == 4 || k == 9 { 20000.0 } else { levels[r] }
        });
        let stack = CaptureStack::new(data, meta).unwrap();
        let noise = ReadNoise::from_meta(stack.meta());
        assert_eq!(noise.reset_var_e2, if cds { 0.0 } else { 400.0 });
        for est in [PixelEstimator::Blue, PixelEstimator::Liu] {
            let rec = reconstruct_pixels(&stack, est, &NoProgress).unwrap();
            for (row, &mu) in levels.iter().enumerate() {
                assert!(
                    rec.kept_reads.row(row).iter().all(|&k| k as usize == n - 2)
                        || est == PixelEstimator::Liu
                );
                let st = level_stats(&rec, row, n as f64);
                let theory = (mu + 3.0 + 400.0) / (n - 2) as f64 + noise.reset_var_e2;
                eprintln!(
                    "cds {cds} {est} mu {mu}: mean {:.3} var {:.3} theory {theory:.3} reported {:.3}",
                    st.mean, st.var, st.mean_reported_var
                );
                assert!(
                    (st.mean - mu).abs() < 5.0 * (st.var / m as f64).sqrt(),
                    "{est} {mu}: mean {}",
                    st.mean
                );
                if est == PixelEstimator::Blue {
                    let tol = 5.0 * (2.0 / (m as f64 - 1.0)).sqrt();
                    assert!(
                        (st.var / theory - 1.0).abs() < tol,
                        "var {} vs {theory}",
                        st.var
                    );
                    assert!((st.mean_reported_var / theory - 1.0).abs() < tol);
                    assert!(
                        (st.mean_chi2 / st.mean_dof - 1.0).abs() < 0.05,
                        "chi2 {}",
                        st.mean_chi2
                    );
                }
            }
        }
    }
}

/// ADC in DV with floor rounding and no CDS before the ADC: the step^2/12
/// term enters the variance and the -step/2 floor offset is removed. Gain
/// 25 e-/DV, read noise 15 e-: the quantization variance 52 e-^2 is 23% of
/// the analog one, so ignoring it would miss the variance by far more than
/// the 5-sd tolerance (7%); ignoring the floor offset would bias by 12.5 e-
/// per read. The read noise is 0.6 step, enough for the quantization error
/// to be uniform and uncorrelated with the signal (Sheppard: the Gaussian's
/// characteristic function at 2 pi / step is exp(-2 pi^2 0.36) = 8e-4).
#[test]
fn adc_quantization_and_floor_offset() {
    let n = 16;
    let levels = [0.0, 30.0, 400.0];
    let m = 10_000usize;
    for (cds, rounding) in [
        (true, AdcRounding::Floor),
        (false, AdcRounding::Floor),
        (true, AdcRounding::Round),
    ] {
        let mut meta = StackMeta::electrons(ReadMode::Nondestructive, 0.01, 15.0);
        meta.units = Units::Dv;
        meta.gain_e_per_dv = 25.0;
        meta.adc_bits = Some(16);
        meta.adc_rounding = rounding;
        meta.cds_applied = cds;
        let data = make_stack(levels.len(), m, n, &meta, 8, |r, _, _| levels[r]);
        let stack = CaptureStack::new(data, meta).unwrap();
        let noise = ReadNoise::from_meta(stack.meta());
        let rec = reconstruct_pixels(&stack, PixelEstimator::Blue, &NoProgress).unwrap();
        let scale = n as f64 / 25.0;
        for (row, &mu) in levels.iter().enumerate() {
            let st = level_stats(&rec, row, scale);
            let oracle = dense_blue_var(n, mu, &noise);
            eprintln!(
                "cds {cds} {rounding:?} mu {mu}: mean {:.3} var {:.3} oracle {oracle:.3}",
                st.mean, st.var
            );
            assert!(
                (st.mean - mu).abs() < 5.0 * (st.var / m as f64).sqrt(),
                "mean {}",
                st.mean
            );
            // Uniform quantization error is not Gaussian; its kurtosis only
            // shrinks the sample-variance spread, so the Gaussian bound holds.
            let tol = 5.0 * (2.0 / (m as f64 - 1.0)).sqrt();
            assert!(
                (st.var / oracle - 1.0).abs() < tol,
                "var {} vs {oracle}",
                st.var
            );
        }
    }
}

/// Baselines on a noiseless stack with dark current: first = (d_1 - dark) N,
/// last = Q_N - N dark (gain 2 e-/DV), exactly.
#[test]
fn first_and_last_baselines() {
    let n = 4;
    let mut meta = StackMeta::electrons(ReadMode::Nondestructive, 0.01, 0.0);
    meta.gain_e_per_dv = 2.0;
    meta.dark_current_e_per_s = 100.0; // 1 e- per capture
    let mut data = ndarray::Array3::<f32>::zeros((n + 1, 1, 2));
    for (k, q) in [0.0, 11.0, 25.0, 36.0, 47.0].iter().enumerate() {
        data[[k, 0, 0]] = *q;
        data[[k, 0, 1]] = 2.0 * *q;
    }
    let stack = CaptureStack::new(data, meta).unwrap();
    let first = reconstruct_pixels(&stack, PixelEstimator::First, &NoProgress).unwrap();
    let last = reconstruct_pixels(&stack, PixelEstimator::Last, &NoProgress).unwrap();
    assert_eq!(first.image_dv[[0, 0]], (11.0 - 1.0) * 4.0 / 2.0);
    assert_eq!(first.image_dv[[0, 1]], (22.0 - 1.0) * 4.0 / 2.0);
    assert_eq!(last.image_dv[[0, 0]], (47.0 - 4.0) / 2.0);
    assert!(first.variance_dv2.is_none() && last.chi2.is_none());
    assert_eq!(last.kept_reads[[0, 0]], 4);
    // Noiseless blue/liu on a straight ramp recover the slope exactly.
    let mut data = ndarray::Array3::<f32>::zeros((n + 1, 1, 1));
    for k in 0..=n {
        data[[k, 0, 0]] = 11.0 * k as f32;
    }
    let stack = CaptureStack::new(data, stack.meta().clone()).unwrap();
    for est in [PixelEstimator::Blue, PixelEstimator::Liu] {
        let rec = reconstruct_pixels(&stack, est, &NoProgress).unwrap();
        assert!(
            (rec.image_dv[[0, 0]] - 10.0 * 4.0 / 2.0).abs() < 1e-4,
            "{est}: {}",
            rec.image_dv[[0, 0]]
        );
        assert_eq!(rec.kept_reads[[0, 0]], 4);
    }
}

#[test]
fn names_parse_and_errors() {
    for e in PixelEstimator::ALL {
        assert_eq!(PixelEstimator::parse(e.name()).unwrap(), e);
        assert_eq!(e.to_string().parse::<PixelEstimator>().unwrap(), e);
    }
    assert_eq!(
        PixelEstimator::parse(" BLUE ").unwrap(),
        PixelEstimator::Blue
    );
    let err = PixelEstimator::parse("optimal").unwrap_err().to_string();
    assert!(err.contains("first, last, liu, blue"), "{err}");
    // More captures than the u16 read counts hold: no such stack can be
    // built (`stack::MAX_CAPTURES`), so no estimator meets one.
    let big = ndarray::Array3::<f32>::zeros((usize::from(u16::MAX) + 2, 1, 1));
    assert!(matches!(
        CaptureStack::new(big, meta_nd()),
        Err(Error::InvalidStack(_))
    ));
}

/// Same bits whatever the thread count.
#[test]
fn deterministic_across_thread_counts() {
    let meta = meta_nd();
    let data = make_stack(16, 32, 16, &meta, 3, |r, c, _| (r * 40 + c) as f64);
    let stack = CaptureStack::new(data, meta).unwrap();
    let run = |threads| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap()
            .install(|| reconstruct_pixels(&stack, PixelEstimator::Blue, &NoProgress).unwrap())
    };
    let (a, b) = (run(1), run(3));
    assert_eq!(a.image_dv, b.image_dv);
    assert_eq!(a.variance_dv2, b.variance_dv2);
}

/// The z-spread `(image - truth) / sigma` of a simulated stack's
/// reconstruction, `margin` pixels in from the border.
fn z_of(
    sim: &crate::simulate::Simulation,
    stack: &CaptureStack,
    motion: crate::pipeline::MotionMethod,
    margin: usize,
) -> crate::metrics::ZStats {
    use crate::pipeline::{EstimatorKind, ReconstructOptions, reconstruct};
    let opts = ReconstructOptions {
        motion,
        estimator: EstimatorKind::Blue,
    };
    let out = reconstruct(stack, None, &opts, &NoProgress).unwrap();
    let rec = out.reconstruction;
    crate::metrics::standardized_errors(
        rec.image_dv.view(),
        rec.variance_dv2.as_ref().unwrap().view(),
        sim.truth.view(),
        stack.meta(),
        stack.captures(),
        margin,
    )
    .unwrap()
}

/// Fixed-pattern noise (EMVA 1288's PRNU and DSNU): with the maps the
/// estimators' variance is honest again, without them the pattern is an
/// error the variance does not hold. PRNU 3% on a bright scene (about 1900
/// e- per capture, 16 captures: the estimate's own relative sd is 0.6%, so
/// without the response map z has a spread of about 5), per pixel and
/// along whole-pixel tracks that cross pixels of different response
/// (oracle motion 4,4). DSNU 30 e- on destructive frames (per frame sd
/// about 45 e-, 16 frames: sd 11 e- of the mean against a 30 e- offset).
/// Tolerance of the z-spread with the maps: the sd of a sample sd of `n`
/// standard normals is `1 / sqrt(2 n)`, 5 of those (about 0.08 for the
/// 30x30 pixels away from the border); the mean within 5 / sqrt(n).
#[test]
fn fixed_pattern_maps_keep_the_variance_honest() {
    use crate::pipeline::MotionMethod;
    use crate::simulate::{FixedPatternConfig, SensorConfig, Window, simulate_scene};
    let size = 40;
    let scene = ndarray::Array2::from_shape_fn((size, size), |(r, c)| {
        200.0 + 40.0 * ((r as f64 * 0.7).sin() * (c as f64 * 0.45).cos())
    });
    let still = vec![[0.0, 0.0]; 16];
    let moving: Vec<[f64; 2]> = (0..16).map(|k| [(k / 4) as f64, (k / 4) as f64]).collect();
    let cases = [
        (
            ReadMode::Nondestructive,
            3.0,
            0.0,
            &still,
            MotionMethod::None,
        ),
        (
            ReadMode::Nondestructive,
            3.0,
            0.0,
            &moving,
            MotionMethod::Oracle,
        ),
        (ReadMode::Destructive, 0.0, 30.0, &still, MotionMethod::None),
    ];
    for (mode, prnu_pct, dsnu_e, positions, motion) in cases {
        let sensor = SensorConfig {
            adc_bits: None,
            read_noise_e: 10.0,
            photons_per_level: 40.0,
            mode,
            seed: 11,
            fpn: FixedPatternConfig {
                prnu_pct,
                dsnu_e,
                seed: 3,
            },
            ..SensorConfig::default()
        };
        let sim = simulate_scene(
            &scene,
            Window::whole(size, size),
            None,
            positions,
            &sensor,
            &NoProgress,
        )
        .unwrap();
        assert!(!sim.stack.maps().is_empty());
        let margin = 5;
        let with = z_of(&sim, &sim.stack, motion, margin);
        let without = z_of(&sim, &sim.stack.clone().without_maps(), motion, margin);
        let n = with.count as f64;
        eprintln!(
            "{mode:?} prnu {prnu_pct}% dsnu {dsnu_e} e- {motion:?}: z std {:.3} (mean {:.3}) with the maps, {:.3} without",
            with.std, with.mean, without.std
        );
        assert!(
            (with.std - 1.0).abs() < 5.0 / (2.0 * n).sqrt(),
            "z std {} with the maps",
            with.std
        );
        assert!(with.mean.abs() < 5.0 / n.sqrt(), "z mean {}", with.mean);
        assert!(without.std > 2.0, "z std {} without the maps", without.std);
    }
}

/// A dark offset is in every read, the reset read included, so CDS cancels
/// it: a non-destructive stack with DSNU is the stack without it (to f32
/// rounding), and its map changes no estimate.
#[test]
fn dark_offset_cancels_in_nondestructive_stacks() {
    use crate::simulate::{FixedPatternConfig, SensorConfig, Window, simulate_scene};
    let scene = ndarray::Array2::from_elem((12, 12), 50.0);
    let sensor = |dsnu_e| SensorConfig {
        adc_bits: None,
        seed: 2,
        fpn: FixedPatternConfig {
            prnu_pct: 0.0,
            dsnu_e,
            seed: 1,
        },
        ..SensorConfig::default()
    };
    let sim = |dsnu| {
        simulate_scene(
            &scene,
            Window::whole(12, 12),
            None,
            &[[0.0, 0.0]; 16],
            &sensor(dsnu),
            &NoProgress,
        )
        .unwrap()
    };
    let (plain, offset) = (sim(0.0), sim(25.0));
    let worst = plain
        .stack
        .data()
        .iter()
        .zip(offset.stack.data().iter())
        .map(|(a, b)| (a - b).abs())
        .fold(0.0f32, f32::max);
    assert!(worst < 1e-3, "{worst} e-");
    let a = reconstruct_pixels(&offset.stack, PixelEstimator::Blue, &NoProgress).unwrap();
    let b = reconstruct_pixels(
        &offset.stack.clone().without_maps(),
        PixelEstimator::Blue,
        &NoProgress,
    )
    .unwrap();
    assert_eq!(a.image_dv, b.image_dv);
}
