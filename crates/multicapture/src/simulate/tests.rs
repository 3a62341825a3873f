//! Tests of the whole simulator: statistics against the sensor model, the
//! paper's reference run, geometry and errors.

use std::path::PathBuf;
use std::sync::atomic::{AtomicU64, Ordering};

use ndarray::{Array2, Array3, Axis};
use ndarray_npy::read_npy;

use super::*;
use crate::progress::NoProgress;
use crate::stack::{AdcRounding, ReadMode, Units};

/// `../shared` (the tests that use it are ignored when it is absent).
fn shared() -> PathBuf {
    crate::shared_data::path("")
}

/// A number from a reference run's `params.txt` (`KEY VALUE` lines).
fn param(dir: &std::path::Path, key: &str) -> f64 {
    let text = std::fs::read_to_string(dir.join("params.txt")).unwrap();
    text.lines()
        .find_map(|l| l.strip_prefix(key)?.strip_prefix(' ')?.trim().parse().ok())
        .unwrap_or_else(|| panic!("{key} not in params.txt"))
}

/// A sensor in electrons (no ADC), 10 e- per scene level per capture.
fn electron_sensor(captures: usize, read_noise_e: f64, mode: ReadMode) -> SensorConfig {
    SensorConfig {
        captures,
        photons_per_level: 40.0, // 10 e- per level per capture
        qe: 0.25,
        read_noise_e,
        adc_bits: None,
        mode,
        seed: 12345,
        ..SensorConfig::default()
    }
}

fn run(scene: &Array2<f64>, positions: &[[f64; 2]], sensor: &SensorConfig) -> Simulation {
    let (h, w) = scene.dim();
    simulate_scene(
        scene,
        Window::whole(h, w),
        None,
        positions,
        sensor,
        &NoProgress,
    )
    .unwrap()
}

/// Frames as f64 pixel samples: `out[k]` holds frame k's values.
fn frames(stack: &ndarray::ArrayRef3<f32>) -> Vec<Vec<f64>> {
    stack
        .axis_iter(Axis(0))
        .map(|f| f.iter().map(|&v| f64::from(v)).collect())
        .collect()
}

fn mean(x: &[f64]) -> f64 {
    x.iter().sum::<f64>() / x.len() as f64
}

/// Unbiased sample covariance.
fn cov(x: &[f64], y: &[f64]) -> f64 {
    let (mx, my) = (mean(x), mean(y));
    x.iter()
        .zip(y)
        .map(|(a, b)| (a - mx) * (b - my))
        .sum::<f64>()
        / (x.len() - 1) as f64
}

/// Checks `|got - want| <= 5 sd`, saying what was compared.
fn within_5_sigma(what: &str, got: f64, want: f64, sd: f64) {
    assert!(
        (got - want).abs() <= 5.0 * sd,
        "{what}: got {got}, theory {want}, 5 sd = {}",
        5.0 * sd
    );
}

/// Non-destructive reads in electrons after CDS (equation 2.1.2):
/// `E Q_k = k mu`, `Var Q_k = k mu + 2 sigma^2`, `Cov(Q_j, Q_k) = min(j, k) mu
/// + sigma^2` (the shared reset read), pixels independent.
///
/// Tolerances (n = 16384 independent pixels, 5 sd of each estimator's
/// sampling distribution):
/// - mean: `sd = sqrt(Var / n)`;
/// - variance: `Var(s^2) = (2 Var^2 + kappa4) / n`, with the fourth cumulant
///   `kappa4 = k mu` of the Poisson part (the Gaussian read noise has none);
/// - covariance: `Var(c_jk) = (Var_j Var_k + Cov_jk^2 + kappa22) / n` with the
///   joint cumulant `kappa22 = min(j, k) mu` of the shared shot noise.
///
/// A missing reset read (Cov off by sigma^2 = 400, Var by 400) would be 40+
/// sd away.
#[test]
fn nondestructive_moments_match_the_model() {
    let (n_cap, sigma, level) = (8, 20.0, 10.0);
    let sensor = electron_sensor(n_cap, sigma, ReadMode::Nondestructive);
    let mu = level * sensor.electrons_per_level(); // 100 e-
    let scene = Array2::from_elem((128, 128), level);
    let sim = run(&scene, &vec![[0.0, 0.0]; n_cap], &sensor);
    assert_eq!(sim.stack.meta().units, Units::Electrons);
    let f = frames(sim.stack.data());
    let n = f[0].len() as f64;
    assert!(f[0].iter().all(|&v| v == 0.0), "frame 0 is the CDS reset");
    let s2 = sigma * sigma;
    let var = |k: usize| k as f64 * mu + 2.0 * s2;
    for k in 1..=n_cap {
        let kf = k as f64;
        within_5_sigma(
            &format!("mean Q_{k}"),
            mean(&f[k]),
            kf * mu,
            (var(k) / n).sqrt(),
        );
        let sd_var = ((2.0 * var(k).powi(2) + kf * mu) / n).sqrt();
        within_5_sigma(&format!("var Q_{k}"), cov(&f[k], &f[k]), var(k), sd_var);
        for j in 1..k {
            let want = j as f64 * mu + s2;
            let sd = ((var(j) * var(k) + want * want + j as f64 * mu) / n).sqrt();
            within_5_sigma(&format!("cov Q_{j},Q_{k}"), cov(&f[j], &f[k]), want, sd);
        }
    }
}

/// Destructive frames: `E F_k = mu`, `Var F_k = mu + sigma^2`, independent
/// (`Cov = 0`); tolerances as in the non-destructive test (`kappa4 = mu`,
/// `Var(c_jk) = Var^2 / n` for independent frames).
#[test]
fn destructive_moments_match_the_model() {
    let (n_cap, sigma, level) = (6, 15.0, 30.0);
    let sensor = electron_sensor(n_cap, sigma, ReadMode::Destructive);
    let mu = level * sensor.electrons_per_level(); // 300 e-
    let scene = Array2::from_elem((128, 128), level);
    let sim = run(&scene, &vec![[0.0, 0.0]; n_cap], &sensor);
    assert_eq!(sim.stack.meta().mode, ReadMode::Destructive);
    assert!(sim.stack.meta().cds_applied);
    let f = frames(sim.stack.data());
    let n = f[0].len() as f64;
    assert!(f[0].iter().all(|&v| v == 0.0));
    let var = mu + sigma * sigma;
    for k in 1..=n_cap {
        within_5_sigma(&format!("mean F_{k}"), mean(&f[k]), mu, (var / n).sqrt());
        let sd_var = ((2.0 * var * var + mu) / n).sqrt();
        within_5_sigma(&format!("var F_{k}"), cov(&f[k], &f[k]), var, sd_var);
        for j in 1..k {
            within_5_sigma(
                &format!("cov F_{j},F_{k}"),
                cov(&f[j], &f[k]),
                0.0,
                (var * var / n).sqrt(),
            );
        }
    }
}

/// Photon transfer in DV with a fixed gain `g`: for each uniform band, `mean =
/// mu / g - 1/2` (floor), `var = (mu + sigma^2) / g^2 + 1/12`; the OLS slope of
/// variance against mean is `1 / g`.
///
/// The slope's standard error comes from the known sampling variance of each
/// band's variance, `Var(v_i) = (2 V_i^2 + kappa4_i) / n` with `kappa4_i = mu_i
/// / g^4`: `Var(b) = sum_i w_i^2 Var(v_i)`, `w_i = (m_i - mean(m)) / Sxx` (the
/// means' own noise is 1e-4 of their spread and is neglected). Tolerance 5 SE.
#[test]
fn photon_transfer_slope_is_one_over_gain() {
    let g = 4.0;
    let sigma = 8.0;
    let levels = [5.0, 20.0, 60.0, 150.0, 300.0, 500.0, 800.0, 1200.0];
    let band = 32;
    let scene = Array2::from_shape_fn((64, levels.len() * band), |(_, c)| levels[c / band]);
    let sensor = SensorConfig {
        captures: 16,
        photons_per_level: 40.0,
        qe: 0.25,
        read_noise_e: sigma,
        adc_bits: Some(12),
        adc_gain: AdcGain::Fixed { e_per_dv: g },
        mode: ReadMode::Destructive,
        seed: 99,
        ..SensorConfig::default()
    };
    let sim = run(&scene, &vec![[0.0, 0.0]; 16], &sensor);
    let meta = sim.stack.meta();
    assert_eq!(
        (
            meta.units,
            meta.gain_e_per_dv,
            meta.adc_bits,
            meta.adc_rounding,
            meta.adc_clips
        ),
        (Units::Dv, g, Some(12), AdcRounding::Floor, true)
    );
    let data = sim.stack.data();
    let (mut m, mut v, mut var_v) = (vec![], vec![], vec![]);
    for (b, &level) in levels.iter().enumerate() {
        let mu = level * sensor.electrons_per_level();
        let x: Vec<f64> = (1..=16)
            .flat_map(|k| {
                let f = data.index_axis(Axis(0), k);
                (0..64)
                    .flat_map(move |r| (b * band..(b + 1) * band).map(move |c| (r, c)))
                    .map(move |(r, c)| f64::from(f[[r, c]]))
            })
            .collect();
        let n = x.len() as f64;
        let var_theory = (mu + sigma * sigma) / (g * g) + 1.0 / 12.0;
        within_5_sigma(
            &format!("band {b} mean DV"),
            mean(&x),
            mu / g - 0.5,
            (var_theory / n).sqrt(),
        );
        m.push(mean(&x));
        v.push(cov(&x, &x));
        var_v.push((2.0 * var_theory.powi(2) + mu / g.powi(4)) / n);
    }
    let mm = mean(&m);
    let vm = mean(&v);
    let sxx: f64 = m.iter().map(|x| (x - mm).powi(2)).sum();
    let slope = m
        .iter()
        .zip(&v)
        .map(|(x, y)| (x - mm) * (y - vm))
        .sum::<f64>()
        / sxx;
    let se = m
        .iter()
        .zip(&var_v)
        .map(|(x, vv)| ((x - mm) / sxx).powi(2) * vv)
        .sum::<f64>()
        .sqrt();
    within_5_sigma("photon-transfer slope", slope, 1.0 / g, se);
    assert!(se < 0.01 / g, "test too weak: SE {se}");
}

/// The noise-free checker run of the paper's code, bit for bit: Q (DV),
/// positions, truth, masked scene and the gain.
#[test]
#[ignore = "needs ../shared/data and ../shared/reference"]
fn reproduces_reference_checker_noisefree() {
    let shared = shared();
    let dir = shared.join("reference/checker_noisefree");
    let cfg = SimConfig {
        scene: SceneSpec::parse("chart:checker").unwrap(),
        window: Some(Window::parse("210,200,100,100").unwrap()),
        border: Some(16),
        motion: MotionSpec::parse("linear:4,4").unwrap(),
        sensor: SensorConfig {
            noise: false,
            ..SensorConfig::default()
        },
    };
    let sim = simulate(&cfg, &NoProgress).unwrap();
    let q_ref: Array3<f64> = read_npy(dir.join("Q.npy")).unwrap();
    assert_eq!(sim.stack.data().dim(), q_ref.dim());
    let mismatches = sim
        .stack
        .data()
        .iter()
        .zip(q_ref.iter())
        .filter(|(a, b)| f64::from(**a) != **b)
        .count();
    assert_eq!(mismatches, 0, "{mismatches} values differ from Q.npy");

    let pos_ref: Array2<f64> = read_npy(dir.join("positions.npy")).unwrap();
    let meta = sim.stack.meta();
    let Some(Truth {
        motion: MotionTruth::Global { positions },
        electrons_per_level_per_capture,
        ..
    }) = &meta.truth
    else {
        panic!("no global truth motion")
    };
    assert_eq!(*electrons_per_level_per_capture, 7.5);
    assert_eq!(positions.len(), pos_ref.nrows());
    for (p, r) in positions.iter().zip(pos_ref.rows()) {
        assert_eq!(*p, [r[0], r[1]]);
    }
    let truth_ref: Array2<f64> = read_npy(dir.join("truth.npy")).unwrap();
    assert_eq!(sim.truth.mapv(f64::from), truth_ref);
    let masked_ref: Array2<f64> = read_npy(dir.join("scene_masked.npy")).unwrap();
    let win = cfg.window.unwrap();
    let masked = apply_border(&Chart::Checker.render(), win, 16).unwrap();
    assert_eq!(masked, masked_ref);
    // sensorGain = 0.008333 DV/e- = 1/120.
    assert!((meta.gain_e_per_dv * param(&dir, "sensorGain") - 1.0).abs() < 1e-12);
    assert_eq!(
        (meta.adc_rounding, meta.adc_clips),
        (AdcRounding::Floor, false)
    );
}

/// The paper's noisy cameraman run, compared statistically (Octave's
/// generator is not ours): per frame k, the pixel-wise difference `d` of the
/// two stacks in electrons (each with its own gain) has mean 0 and variance
/// `2 (k mu_p + 2 sigma^2)` averaged over pixels, plus `(g1^2 + g2^2) / 12` of
/// quantization. Tolerances over n = 10000 pixels: 5 sd of the mean
/// (`sqrt(var / n)`) and of the variance (`var * sqrt(2 / n)`, d being
/// near-Gaussian). Also the masked scene and the truth exactly.
#[test]
#[ignore = "needs ../shared/data and ../shared/reference"]
fn matches_reference_cameraman_statistically() {
    let shared = shared();
    let dir = shared.join("reference/cameraman_seed1");
    let scene =
        load_scene(&SceneSpec::parse(shared.join("data/cameraman.png").to_str().unwrap()).unwrap())
            .unwrap();
    let win = Window::parse("60,80,100,100").unwrap();
    let masked_ref: Array2<f64> = read_npy(dir.join("scene_masked.npy")).unwrap();
    let masked = apply_border(&scene, win, 16).unwrap();
    assert_eq!(masked, masked_ref);
    let sensor = SensorConfig {
        seed: 1,
        ..SensorConfig::default()
    };
    let pos = positions(
        &MotionSpec::Linear {
            drow: 4.0,
            dcol: 4.0,
        },
        16,
    )
    .unwrap();
    let sim = simulate_scene(&scene, win, Some(16), &pos, &sensor, &NoProgress).unwrap();
    let truth_ref: Array2<f64> = read_npy(dir.join("truth.npy")).unwrap();
    assert_eq!(sim.truth.mapv(f64::from), truth_ref);

    let q_ref: Array3<f64> = read_npy(dir.join("Q.npy")).unwrap();
    let g_ref = 1.0 / param(&dir, "sensorGain");
    let g = sim.stack.meta().gain_e_per_dv;
    // The auto gain is max(Q) / 255: both maxima are of the same distribution.
    assert!((g / g_ref - 1.0).abs() < 0.02, "gain {g} vs {g_ref}");
    let sigma2 = 60.0f64 * 60.0;
    for k in 1..=16 {
        let ours = sim.stack.frame(k);
        let theirs = q_ref.index_axis(Axis(0), k);
        let d: Vec<f64> = ours
            .iter()
            .zip(theirs.iter())
            .map(|(a, b)| f64::from(*a) * g - b * g_ref)
            .collect();
        let n = d.len() as f64;
        // mu_p per capture at each pixel, averaged over the k captures' positions
        let shot: f64 = (0..k)
            .map(|c| sample_window(&masked, win, pos[c]).sum() * sensor.electrons_per_level())
            .sum::<f64>()
            / n;
        let var = 2.0 * (shot + 2.0 * sigma2) + (g * g + g_ref * g_ref) / 12.0;
        within_5_sigma(
            &format!("mean diff frame {k}"),
            mean(&d),
            0.0,
            (var / n).sqrt(),
        );
        within_5_sigma(
            &format!("var diff frame {k}"),
            cov(&d, &d),
            var,
            var * (2.0 / n).sqrt(),
        );
    }
}

/// A bright dot at scene (10, 12) moves down / right with positive motion:
/// the charge of capture k + 1 is at (10, 12) + positions[k].
#[test]
fn sign_convention_dot_moves_down_right() {
    let mut scene = Array2::zeros((40, 40));
    scene[[10, 12]] = 100.0;
    let pos = positions(
        &MotionSpec::Linear {
            drow: 6.0,
            dcol: 9.0,
        },
        4,
    )
    .unwrap();
    assert_eq!(pos, vec![[0.0, 0.0], [2.0, 2.0], [3.0, 5.0], [5.0, 7.0]]);
    let sensor = SensorConfig {
        captures: 4,
        noise: false,
        adc_bits: None,
        ..SensorConfig::default()
    };
    let sim = run(&scene, &pos, &sensor);
    let data = sim.stack.data();
    for k in 1..=4 {
        let inc = &data.index_axis(Axis(0), k) - &data.index_axis(Axis(0), k - 1);
        let want = (10 + pos[k - 1][0] as usize, 12 + pos[k - 1][1] as usize);
        for ((r, c), &v) in inc.indexed_iter() {
            let expect = if (r, c) == want { 100.0 * 7.5 } else { 0.0 };
            assert_eq!(v, expect, "capture {k} at ({r}, {c})");
        }
    }
    assert_eq!(sim.truth[[10, 12]], 100.0);
}

/// Sub-steps smear the dot within a capture (bilinear between pixels) and
/// conserve its flux; the truth positions are the capture means.
#[test]
fn substeps_blur_within_a_capture() {
    let mut scene = Array2::zeros((20, 20));
    scene[[5, 5]] = 100.0;
    let sensor = SensorConfig {
        captures: 2,
        noise: false,
        adc_bits: None,
        substeps: 4,
        ..SensorConfig::default()
    };
    let spec = MotionSpec::Linear {
        drow: 0.0,
        dcol: 4.0,
    };
    let path = sub_positions(&spec, 2, 4).unwrap();
    let sim = run(&scene, &path, &sensor);
    let f1 = sim.stack.frame(1);
    // Sub-positions dcol = 0, 0.5, 1, 1.5: pixel (5,5) sees 1 + 0.5 of 4,
    // (5,6) 0.5 + 1 + 0.5, (5,7) 0.5.
    let e = 100.0 * 7.5 / 4.0;
    assert_eq!(f1[[5, 5]], (1.5 * e) as f32);
    assert_eq!(f1[[5, 6]], (2.0 * e) as f32);
    assert_eq!(f1[[5, 7]], (0.5 * e) as f32);
    assert_eq!(f1.sum(), 750.0);
    let Some(Truth {
        motion: MotionTruth::Global { positions },
        ..
    }) = &sim.stack.meta().truth
    else {
        panic!()
    };
    assert_eq!(positions, &vec![[0.0, 0.75], [0.0, 2.75]]);
    // Truth at the mean position 0.75: 0.25 at col 5 and 0.75 at col 6.
    assert_eq!(sim.truth[[5, 5]], 25.0);
    assert_eq!(sim.truth[[5, 6]], 75.0);
    let e = simulate_scene(
        &scene,
        Window::whole(20, 20),
        None,
        &path[..4],
        &sensor,
        &NoProgress,
    );
    assert!(matches!(
        e,
        Err(crate::Error::InvalidParameter { name: "motion", .. })
    ));
}

#[test]
fn window_and_border_cut_the_scene() {
    let scene = Array2::from_elem((50, 60), 10.0);
    let win = Window::parse("11,21,20,30").unwrap();
    let sensor = SensorConfig {
        captures: 2,
        noise: false,
        adc_bits: None,
        ..SensorConfig::default()
    };
    let sim = simulate_scene(
        &scene,
        win,
        Some(3),
        &[[0.0, 0.0], [2.0, -1.0]],
        &sensor,
        &NoProgress,
    )
    .unwrap();
    assert_eq!(sim.truth.dim(), (20, 30));
    for ((r, c), &v) in sim.truth.indexed_iter() {
        let inside = (3..17).contains(&r) && (3..27).contains(&c);
        assert_eq!(v, if inside { 10.0 } else { 0.0 });
    }
    // Capture 2: the lit block moved by (2, -1).
    let inc = &sim.stack.frame(2) - &sim.stack.frame(1);
    for ((r, c), &v) in inc.indexed_iter() {
        let inside = (5..19).contains(&r) && (2..26).contains(&c);
        assert_eq!(v, if inside { 75.0 } else { 0.0 }, "({r}, {c})");
    }
    let outside = Window::parse("40,21,20,30").unwrap();
    let e = simulate_scene(&scene, outside, None, &[[0.0; 2]; 2], &sensor, &NoProgress)
        .unwrap_err()
        .to_string();
    assert!(e.contains("50x60"), "{e}");
    // No window: the whole scene.
    let cfg = SimConfig {
        scene: SceneSpec::Chart(Chart::StepWedge),
        window: None,
        border: None,
        motion: MotionSpec::None,
        sensor: sensor.clone(),
    };
    let sim = simulate(&cfg, &NoProgress).unwrap();
    assert_eq!((sim.stack.rows(), sim.stack.cols()), (64, 384));
    let bad = SimConfig {
        border: Some(200),
        ..cfg
    };
    assert!(simulate(&bad, &NoProgress).is_err());
}

/// Poisson(0) = 0: black pixels stay exactly 0 with shot noise on.
#[test]
fn black_pixels_collect_nothing() {
    let mut scene = Array2::zeros((16, 16));
    scene.slice_mut(ndarray::s![.., 8..]).fill(50.0);
    let sensor = SensorConfig {
        captures: 4,
        read_noise_e: 0.0,
        adc_bits: None,
        ..SensorConfig::default()
    };
    let sim = run(&scene, &[[0.0; 2]; 4], &sensor);
    let d = sim.stack.data();
    assert!(d.slice(ndarray::s![.., .., ..8]).iter().all(|&v| v == 0.0));
    assert!(d.slice(ndarray::s![4, .., 8..]).iter().all(|&v| v > 0.0));
}

#[test]
fn same_seed_same_bits_whatever_the_threads() {
    let scene = Chart::DeadLeaves.render();
    let win = Window::parse("20,30,64,48").unwrap();
    let path = sub_positions(&MotionSpec::parse("circular:3,90").unwrap(), 5, 2).unwrap();
    let sensor = SensorConfig {
        captures: 5,
        substeps: 2,
        full_well_e: Some(5000.0),
        seed: 77,
        ..SensorConfig::default()
    };
    let go = |threads: usize, seed: u64| {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        let s = SensorConfig {
            seed,
            ..sensor.clone()
        };
        pool.install(|| simulate_scene(&scene, win, Some(4), &path, &s, &NoProgress).unwrap())
    };
    let a = go(1, 77);
    let b = go(2, 77);
    let bits = |s: &Simulation| {
        s.stack
            .data()
            .iter()
            .map(|v| v.to_bits())
            .collect::<Vec<_>>()
    };
    assert_eq!(bits(&a), bits(&b));
    assert_eq!(a.stack.meta(), b.stack.meta());
    assert_ne!(bits(&a), bits(&go(2, 78)));
}

#[test]
fn full_well_clips_the_integrated_charge() {
    let scene = Array2::from_elem((32, 32), 100.0); // 1000 e- per capture
    let sensor = SensorConfig {
        captures: 8,
        read_noise_e: 0.0,
        full_well_e: Some(3500.0),
        adc_bits: None,
        seed: 5,
        ..SensorConfig::default()
    };
    let sensor = SensorConfig {
        photons_per_level: 40.0,
        ..sensor
    };
    let sim = run(&scene, &[[0.0; 2]; 8], &sensor);
    let d = sim.stack.data();
    assert!(d.iter().all(|&v| v <= 3500.0));
    // S_5 has mean 5000, sd 71: 21 sd above the well, so every pixel is full.
    for k in 5..=8 {
        assert!(d.index_axis(Axis(0), k).iter().all(|&v| v == 3500.0));
    }
    for k in 1..=8 {
        let up = &d.index_axis(Axis(0), k) - &d.index_axis(Axis(0), k - 1);
        assert!(up.iter().all(|&v| v >= 0.0), "the well never loses charge");
    }
    assert_eq!(sim.stack.meta().full_well_e, Some(3500.0));
    // Destructive: each frame clipped on its own (X_k >= 700 is 9.5 sd below its mean).
    let dest = SensorConfig {
        mode: ReadMode::Destructive,
        full_well_e: Some(700.0),
        ..sensor
    };
    let sim = run(&scene, &[[0.0; 2]; 8], &dest);
    let d = sim.stack.data();
    for k in 1..=8 {
        assert!(d.index_axis(Axis(0), k).iter().all(|&v| v == 700.0));
    }
}

#[test]
fn auto_adc_is_the_papers_unclipped_floor() {
    let mut scene = Array2::zeros((32, 32));
    scene.slice_mut(ndarray::s![.., 16..]).fill(200.0);
    let sim = run(&scene, &[[0.0; 2]; 16], &SensorConfig::default());
    let d = sim.stack.data();
    let max = d.iter().copied().fold(f32::MIN, f32::max);
    assert_eq!(max, 255.0);
    // Read noise (60 e- ~ 0.5 DV) makes dark codes negative: no clipping.
    assert!(d.iter().any(|&v| v < 0.0));
    assert!(d.iter().all(|&v| v == v.floor()));
    let m = sim.stack.meta();
    assert_eq!(
        (m.units, m.adc_bits, m.adc_clips),
        (Units::Dv, Some(8), false)
    );
    // Gain: brightest read / 255, near 16 * 1500 e- / 255.
    assert!((m.gain_e_per_dv * 255.0 / 24000.0 - 1.0).abs() < 0.05);
    let black = Array2::zeros((8, 8));
    let quiet = SensorConfig {
        noise: false,
        ..SensorConfig::default()
    };
    let e = simulate_scene(
        &black,
        Window::whole(8, 8),
        None,
        &[[0.0; 2]; 16],
        &quiet,
        &NoProgress,
    );
    assert!(matches!(
        e,
        Err(crate::Error::InvalidParameter {
            name: "adc-gain",
            ..
        })
    ));
}

#[test]
fn bad_scenes_and_configs_are_errors() {
    let sensor = SensorConfig::default();
    let mut s = Array2::from_elem((8, 8), 1.0);
    s[[2, 3]] = -1.0;
    let w = Window::whole(8, 8);
    let p = [[0.0; 2]; 16];
    assert!(simulate_scene(&s, w, None, &p, &sensor, &NoProgress).is_err());
    s[[2, 3]] = f64::NAN;
    assert!(simulate_scene(&s, w, None, &p, &sensor, &NoProgress).is_err());
    let s = Array2::from_elem((8, 8), 1.0);
    let mut bad_p = p;
    bad_p[3][1] = f64::INFINITY;
    assert!(simulate_scene(&s, w, None, &bad_p, &sensor, &NoProgress).is_err());
    let huge = SensorConfig {
        photons_per_level: 1e30,
        ..SensorConfig::default()
    };
    assert!(simulate_scene(&s, w, None, &p, &huge, &NoProgress).is_err());
    let cfg = SimConfig {
        scene: SceneSpec::File(PathBuf::from("/nonexistent/scene.png")),
        window: None,
        border: None,
        motion: MotionSpec::None,
        sensor,
    };
    assert!(matches!(
        simulate(&cfg, &NoProgress),
        Err(crate::Error::Io { .. })
    ));
}

#[test]
fn progress_counts_rows() {
    struct Count(AtomicU64, AtomicU64);
    impl Progress for Count {
        fn start(&self, what: &str, total: u64) {
            assert_eq!(what, "simulating");
            self.0.store(total, Ordering::SeqCst);
        }
        fn inc(&self, n: u64) {
            self.1.fetch_add(n, Ordering::SeqCst);
        }
    }
    let c = Count(AtomicU64::new(0), AtomicU64::new(0));
    let scene = Array2::from_elem((8, 8), 1.0);
    let sensor = SensorConfig {
        captures: 7,
        ..SensorConfig::default()
    };
    simulate_scene(
        &scene,
        Window::whole(8, 8),
        None,
        &[[0.0; 2]; 7],
        &sensor,
        &c,
    )
    .unwrap();
    // rows, read twice with the automatic gain (for the maximum, then the codes)
    assert_eq!(c.0.load(Ordering::SeqCst), 16);
    assert_eq!(c.1.load(Ordering::SeqCst), 16);
}

fn quiet_electrons(captures: usize) -> SensorConfig {
    SensorConfig {
        captures,
        noise: false,
        adc_bits: None,
        ..SensorConfig::default()
    }
}

/// Rotation: a dot right of the window centre moves down (clockwise as
/// displayed); the truth field points to where each capture's charge is.
#[test]
fn rotation_moves_points_clockwise_along_the_field() {
    let (rows, cols) = (41, 41); // centre (20, 20)
    // A smooth blob (Gaussian, sd 1.5 px) 15 px right of the centre: a
    // single-pixel dot would alias under the rotated sampling grid.
    let scene = Array2::from_shape_fn((rows, cols), |(r, c)| {
        let d2 = (r as f64 - 20.0).powi(2) + (c as f64 - 35.0).powi(2);
        100.0 * (-d2 / (2.0 * 1.5 * 1.5)).exp()
    });
    let flux = scene.sum() * 7.5;
    let spec = MotionSpec::parse("rotation:90").unwrap();
    let n = 6;
    let motion = sample_motion(&spec, n, 1).unwrap();
    assert!(positions(&spec, n).is_err());
    let sim = simulate_motion(
        &scene,
        Window::whole(rows, cols),
        None,
        &motion,
        &quiet_electrons(n),
        &NoProgress,
    )
    .unwrap();
    assert!(matches!(
        sim.stack.meta().truth,
        Some(Truth {
            motion: MotionTruth::Field { .. },
            ..
        })
    ));
    let field = sim.motion_field.as_ref().unwrap();
    assert_eq!(field.dim(), (n, rows, cols, 2));
    assert_eq!(sim.truth[[20, 35]], 100.0);
    assert_eq!(
        sim.truth.mapv(f64::from),
        scene.mapv(|v| f64::from(v as f32))
    );
    let data = sim.stack.data();
    let mut last_row = 20.0;
    for k in 0..n {
        let inc = &data.index_axis(Axis(0), k + 1) - &data.index_axis(Axis(0), k);
        // Centre of mass of the dot's charge in capture k + 1.
        // Inverse-mapped bilinear sampling conserves flux exactly only for
        // translations; for a rotated grid and a smooth scene nearly.
        let total = f64::from(inc.sum());
        assert!((total - flux).abs() < 0.01 * flux, "flux {total} vs {flux}");
        let (mut cr, mut cc) = (0.0, 0.0);
        for ((r, c), &v) in inc.indexed_iter() {
            cr += r as f64 * f64::from(v) / total;
            cc += c as f64 * f64::from(v) / total;
        }
        let fr = 20.0 + f64::from(field[[k, 20, 35, 0]]);
        let fc = 35.0 + f64::from(field[[k, 20, 35, 1]]);
        // Bilinear sampling of a rotated grid spreads the dot over <= 4
        // pixels around the field's end point.
        assert!(
            (cr - fr).abs() < 0.5 && (cc - fc).abs() < 0.5,
            "capture {k}: ({cr}, {cc}) vs field ({fr}, {fc})"
        );
        // Clockwise: from the right of the centre, moving down.
        assert!(fr >= last_row);
        last_row = fr;
        let radius = ((fr - 20.0).powi(2) + (fc - 20.0).powi(2)).sqrt();
        assert!((radius - 15.0).abs() < 1e-4);
    }
    // Last capture: 75 degrees on: (20 + 15 sin 75, 20 + 15 cos 75).
    let a = 75f64.to_radians();
    assert!((f64::from(field[[5, 20, 35, 0]]) - 15.0 * a.sin()).abs() < 1e-4);
    assert!((f64::from(field[[5, 20, 35, 1]]) - (15.0 * a.cos() - 15.0)).abs() < 1e-4);
}

/// Object: an opaque patch moves over the static scene, hiding what it
/// covers; the field moves exactly the object's pixels.
#[test]
fn object_moves_over_the_static_scene() {
    let (rows, cols) = (30, 30);
    // Background: a dim uniform 10, the object's patch rows 6..=10, cols 6..=10 bright.
    let mut scene = Array2::from_elem((rows, cols), 10.0);
    scene.slice_mut(ndarray::s![5..10, 5..10]).fill(200.0);
    let spec = MotionSpec::parse("object:6,6,5,5,8,12").unwrap();
    let n = 4;
    let motion = sample_motion(&spec, n, 1).unwrap();
    // createPositionsLin rounding: rows round(0, 2, 4, 6), cols round(0, 3, 6, 9).
    let SampledMotion::Object { positions: p, .. } = &motion else {
        panic!()
    };
    assert_eq!(p, &vec![[0.0, 0.0], [2.0, 3.0], [4.0, 6.0], [6.0, 9.0]]);
    let sim = simulate_motion(
        &scene,
        Window::whole(rows, cols),
        None,
        &motion,
        &quiet_electrons(n),
        &NoProgress,
    )
    .unwrap();
    let data = sim.stack.data();
    let field = sim.motion_field.as_ref().unwrap();
    for k in 0..n {
        let inc = &data.index_axis(Axis(0), k + 1) - &data.index_axis(Axis(0), k);
        let (dr, dc) = (p[k][0] as usize, p[k][1] as usize);
        for ((r, c), &v) in inc.indexed_iter() {
            let on_object = (5 + dr..10 + dr).contains(&r) && (5 + dc..10 + dc).contains(&c);
            // The uncovered patch shows the scene itself (a copy of the object).
            let uncovered = (5..10).contains(&r) && (5..10).contains(&c);
            let want = if on_object || uncovered { 200.0 } else { 10.0 } * 7.5;
            assert_eq!(v, want as f32, "capture {k} at ({r}, {c})");
        }
        for r in 0..rows {
            for c in 0..cols {
                let inside = (5..10).contains(&r) && (5..10).contains(&c);
                let want = if inside {
                    [p[k][0], p[k][1]]
                } else {
                    [0.0, 0.0]
                };
                assert_eq!(
                    [
                        f64::from(field[[k, r, c, 0]]),
                        f64::from(field[[k, r, c, 1]])
                    ],
                    want
                );
            }
        }
    }
    // Occlusion: a background pixel under the object's later place is hidden.
    let hidden = &data.index_axis(Axis(0), 4) - &data.index_axis(Axis(0), 3);
    assert_eq!(hidden[[12, 16]], 1500.0);
    let outside = MotionSpec::parse("object:28,28,5,5,1,1").unwrap();
    let motion = sample_motion(&outside, n, 1).unwrap();
    let e = simulate_motion(
        &scene,
        Window::whole(rows, cols),
        None,
        &motion,
        &quiet_electrons(n),
        &NoProgress,
    );
    assert!(matches!(
        e,
        Err(crate::Error::InvalidParameter { name: "motion", .. })
    ));
}

/// Shake: a seeded random walk. Steps are Normal(0, sigma^2) per axis: with
/// n = 2 x 4000 steps the sample variance has sd sigma^2 sqrt(2 / n) and the
/// mean sd sigma / sqrt(n); 5 sd each.
#[test]
fn shake_is_a_seeded_gaussian_walk() {
    let spec = MotionSpec::parse("shake:0.7,3").unwrap();
    assert_eq!(
        spec,
        MotionSpec::Shake {
            sigma: 0.7,
            seed: 3
        }
    );
    let n = 4000;
    let p = positions(&spec, n).unwrap();
    assert_eq!(p[0], [0.0, 0.0]);
    assert_eq!(p, positions(&spec, n).unwrap());
    assert_ne!(
        p,
        positions(
            &MotionSpec::Shake {
                sigma: 0.7,
                seed: 4
            },
            n
        )
        .unwrap()
    );
    let steps: Vec<f64> = p
        .windows(2)
        .flat_map(|w| [w[1][0] - w[0][0], w[1][1] - w[0][1]])
        .collect();
    let m = steps.len() as f64;
    let s2 = 0.49;
    within_5_sigma("shake step mean", mean(&steps), 0.0, (s2 / m).sqrt());
    within_5_sigma(
        "shake step var",
        cov(&steps, &steps),
        s2,
        s2 * (2.0 / m).sqrt(),
    );
    // Sub-steps interpolate the walk; the truth stays global.
    let sub = sub_positions(&spec, 4, 2).unwrap();
    assert_eq!(sub[2], positions(&spec, 4).unwrap()[1]);
    let mid = [(sub[0][0] + sub[2][0]) / 2.0, (sub[0][1] + sub[2][1]) / 2.0];
    assert!((sub[1][0] - mid[0]).abs() < 1e-12 && (sub[1][1] - mid[1]).abs() < 1e-12);
    let cfg = SimConfig {
        scene: SceneSpec::Chart(Chart::Checker),
        window: Some(Window::parse("100,100,32,32").unwrap()),
        border: None,
        motion: spec,
        sensor: SensorConfig {
            captures: 4,
            ..SensorConfig::default()
        },
    };
    let sim = simulate(&cfg, &NoProgress).unwrap();
    assert!(sim.motion_field.is_none());
    assert!(matches!(
        sim.stack.meta().truth,
        Some(Truth {
            motion: MotionTruth::Global { .. },
            ..
        })
    ));
    for bad in [
        "shake:-1",
        "shake:1,0.5",
        "rotation:",
        "rotation:1,2",
        "object:1,1,2,2,1",
        "object:0,1,2,2,1,1",
    ] {
        assert!(MotionSpec::parse(bad).is_err(), "{bad}");
    }
}

// ---- A scene that changes over time (`--scene-frames`) ----

/// Noise-free, no ADC: each capture's charge difference is exactly its own
/// frame's level times the electrons per level, the truth is frame 1 and the
/// sidecar has no truth motion.
#[test]
fn scene_frames_each_capture_sees_its_frame() {
    let n = 4;
    let frames: Vec<Array2<f64>> = (0..n)
        .map(|k| Array2::from_shape_fn((6, 5), |(r, c)| (10 * k + r + c) as f64))
        .collect();
    let sensor = SensorConfig {
        captures: n,
        noise: false,
        adc_bits: None,
        ..SensorConfig::default()
    };
    let window = Window {
        row: 2,
        col: 1,
        rows: 4,
        cols: 5,
    };
    let sim = simulate_frames(&frames, window, None, &sensor, &NoProgress).unwrap();
    let q = sim.stack.data();
    let e = sensor.electrons_per_level();
    for k in 1..=n {
        for r in 0..4 {
            for c in 0..5 {
                let d = f64::from(q[[k, r, c]]) - f64::from(q[[k - 1, r, c]]);
                let want = frames[k - 1][[r + 1, c]] * e;
                assert!(
                    (d - want).abs() < 1e-3,
                    "capture {k} ({r},{c}): {d} vs {want}"
                );
            }
        }
    }
    for r in 0..4 {
        for c in 0..5 {
            assert_eq!(sim.truth[[r, c]], frames[0][[r + 1, c]] as f32);
        }
    }
    assert!(sim.motion_field.is_none());
    let truth = sim.stack.meta().truth.as_ref().unwrap();
    assert!(matches!(truth.motion, MotionTruth::SceneFrames { .. }));
    // The border applies to every frame alike: the border ring is black in
    // every capture.
    let sim = simulate_frames(&frames, window, Some(1), &sensor, &NoProgress).unwrap();
    let q = sim.stack.data();
    for k in 1..=n {
        assert_eq!(q[[k, 0, 0]], 0.0);
        assert!(q[[k, 1, 1]] > 0.0);
    }
}

#[test]
fn scene_frames_errors_name_the_counts_and_sizes() {
    let frame = Array2::from_elem((8, 8), 50.0);
    let window = Window::whole(8, 8);
    let sensor = SensorConfig::default();
    let three = vec![frame.clone(); 3];
    let e = simulate_frames(&three, window, None, &sensor, &NoProgress)
        .unwrap_err()
        .to_string();
    assert!(e.contains("3 frames") && e.contains("16 captures"), "{e}");
    let mut mixed = vec![frame.clone(); 16];
    mixed[5] = Array2::from_elem((8, 9), 50.0);
    let e = simulate_frames(&mixed, window, None, &sensor, &NoProgress)
        .unwrap_err()
        .to_string();
    assert!(e.contains("frame 6") && e.contains("8x9"), "{e}");
    let mut bad = vec![frame.clone(); 16];
    bad[2][[1, 1]] = f64::NAN;
    let e = simulate_frames(&bad, window, None, &sensor, &NoProgress)
        .unwrap_err()
        .to_string();
    assert!(e.contains("frame 3"), "{e}");
}

/// Writes 8-bit gray PNG frames `name{k}.png` of constant levels.
fn write_frames(dir: &std::path::Path, levels: &[u8], size: (usize, usize)) {
    for (k, &v) in levels.iter().enumerate() {
        let img = Array2::from_elem(size, v);
        crate::io::image_file::write_png8(&dir.join(format!("frame{}.png", k + 1)), &img).unwrap();
    }
}

/// From a folder through [`simulate`]: natural order (frame10 after frame9),
/// the count check, and `--motion` must be none.
#[test]
fn scene_frames_from_a_folder() {
    let dir = tempfile::tempdir().unwrap();
    let levels: Vec<u8> = (0..12).map(|k| 20 + 10 * k as u8).collect();
    write_frames(dir.path(), &levels, (5, 6));
    let cfg = |captures: usize, motion: MotionSpec| SimConfig {
        scene: SceneSpec::Frames(dir.path().to_path_buf()),
        window: None,
        border: None,
        motion,
        sensor: SensorConfig {
            captures,
            noise: false,
            adc_bits: None,
            ..SensorConfig::default()
        },
    };
    let sim = simulate(&cfg(12, MotionSpec::None), &NoProgress).unwrap();
    let q = sim.stack.data();
    let e = 7.5;
    for k in 1..=12 {
        let d = f64::from(q[[k, 2, 3]]) - f64::from(q[[k - 1, 2, 3]]);
        assert!(
            (d - f64::from(levels[k - 1]) * e).abs() < 1e-3,
            "capture {k}: {d}"
        );
    }
    let err = simulate(&cfg(16, MotionSpec::None), &NoProgress)
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("12 frames") && err.contains("16 captures"),
        "{err}"
    );
    let err = simulate(
        &cfg(
            12,
            MotionSpec::Linear {
                drow: 1.0,
                dcol: 0.0,
            },
        ),
        &NoProgress,
    )
    .unwrap_err()
    .to_string();
    assert!(err.contains("--motion none"), "{err}");
    let empty = tempfile::tempdir().unwrap();
    let err = load_scene_frames(empty.path()).unwrap_err().to_string();
    assert!(err.contains("no scene frames"), "{err}");
    crate::io::image_file::write_png8(
        &dir.path().join("frame13.png"),
        &Array2::from_elem((5, 7), 1u8),
    )
    .unwrap();
    let err = load_scene_frames(dir.path()).unwrap_err().to_string();
    assert!(err.contains("frame13.png") && err.contains("5x7"), "{err}");
}

/// The sidecar survives a write and read, `--motion oracle` is a clear
/// error, and `--motion auto` runs (a scene brightening over time is not a
/// motion: the estimate is close to the mean level over the exposure).
#[test]
fn scene_frames_stack_round_trip_and_oracle_error() {
    use crate::pipeline::{EstimatorKind, MotionMethod, ReconstructOptions, reconstruct};
    let frames: Vec<Array2<f64>> = (0..16)
        .map(|k| Array2::from_elem((24, 24), 60.0 + 2.0 * k as f64))
        .collect();
    let sensor = SensorConfig {
        seed: 3,
        ..SensorConfig::default()
    };
    let sim = simulate_frames(&frames, Window::whole(24, 24), None, &sensor, &NoProgress).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("s.npy");
    crate::io::stack_file::write_stack_with_motion(&path, &sim.stack, Some(&sim.truth), None)
        .unwrap();
    let text = std::fs::read_to_string(dir.path().join("s.json")).unwrap();
    assert!(text.contains("\"scene-frames\""), "{text}");
    let loaded = crate::io::stack_file::read_stack(&path, None).unwrap();
    assert_eq!(
        loaded.stack.meta().truth.as_ref().unwrap().motion,
        sim.stack.meta().truth.as_ref().unwrap().motion
    );
    for est in [EstimatorKind::Blue, EstimatorKind::Paper] {
        let opts = ReconstructOptions {
            motion: MotionMethod::Oracle,
            estimator: est,
        };
        let e = reconstruct(&loaded.stack, None, &opts, &NoProgress)
            .unwrap_err()
            .to_string();
        assert!(e.contains("scene frames") && e.contains("auto"), "{e}");
    }
    let opts = ReconstructOptions {
        motion: MotionMethod::Auto,
        estimator: EstimatorKind::Blue,
    };
    let out = reconstruct(&loaded.stack, None, &opts, &NoProgress).unwrap();
    let levels = crate::metrics::to_scene_levels(
        out.reconstruction.image_dv.view(),
        loaded.stack.meta().gain_e_per_dv,
        sensor.electrons_per_level(),
        16,
    );
    // A brightening scene is not a constant photocurrent, so no single
    // "right" level exists: the frames span 60 to 90 levels (mean 75), and
    // auto's jump test may stop a track once the ramp has bent away from
    // its early rate (a track cut to a capture or two has an sd of ~10
    // levels). Sensible: every value finite and the mean over the 576
    // pixels inside that span.
    let mean = levels.mean().unwrap();
    let (lo, hi) = levels
        .iter()
        .fold((f32::INFINITY, f32::NEG_INFINITY), |(a, b), &v| {
            (a.min(v), b.max(v))
        });
    eprintln!("scene frames 60..90 levels, auto + blue: mean {mean:.2}, {lo:.2} to {hi:.2}");
    assert!(levels.iter().all(|v| v.is_finite()));
    assert!(mean > 60.0 && mean < 90.0, "auto + blue mean level {mean}");
}

/// A colour scene that changes: noise-free, no ADC, each capture's charge
/// difference at pixel (r, c) is its own frame's level of the channel the
/// CFA puts there, times that channel's electrons per level; the RGB truth
/// is frame 1; frame counts and channel sizes are checked.
#[test]
fn colour_scene_frames_each_capture_sees_its_frame_in_its_channel() {
    use crate::colour::Cfa;
    let n = 3;
    let frames: Vec<[Array2<f64>; 3]> = (0..n)
        .map(|k| {
            std::array::from_fn(|ch| {
                Array2::from_shape_fn((4, 6), |(r, c)| (20 * k + 7 * ch + r + c) as f64)
            })
        })
        .collect();
    let sensor = SensorConfig {
        captures: n,
        noise: false,
        adc_bits: None,
        ..SensorConfig::default()
    };
    let qe = [0.2, 0.25, 0.1];
    let window = Window::whole(4, 6);
    let sim = crate::simulate::simulate_colour_frames(
        &frames,
        window,
        None,
        &sensor,
        Cfa::Gbrg,
        qe,
        &NoProgress,
    )
    .unwrap();
    let q = sim.stack.data();
    let per_level = sensor.electrons_per_level() / sensor.qe;
    for k in 1..=n {
        for r in 0..4 {
            for c in 0..6 {
                let ch = Cfa::Gbrg.channel(r, c);
                let d = f64::from(q[[k, r, c]]) - f64::from(q[[k - 1, r, c]]);
                let want = frames[k - 1][ch][[r, c]] * per_level * qe[ch];
                assert!(
                    (d - want).abs() < 1e-3 * want.max(1.0),
                    "capture {k} ({r},{c}) ch {ch}: {d} vs {want}"
                );
            }
        }
    }
    let rgb = sim.truth_rgb.as_ref().unwrap();
    for ((r, c, ch), &v) in rgb.indexed_iter() {
        assert_eq!(v, frames[0][ch][[r, c]] as f32);
    }
    assert_eq!(sim.stack.meta().cfa, Some(Cfa::Gbrg));
    let truth = sim.stack.meta().truth.as_ref().unwrap();
    assert!(matches!(truth.motion, MotionTruth::SceneFrames { .. }));
    let run = |f: &[[Array2<f64>; 3]]| {
        crate::simulate::simulate_colour_frames(
            f,
            window,
            None,
            &sensor,
            Cfa::Gbrg,
            qe,
            &NoProgress,
        )
        .unwrap_err()
        .to_string()
    };
    assert!(run(&frames[..2]).contains("2 frames for 3 captures"));
    let mut odd = frames.clone();
    odd[1][2] = Array2::zeros((4, 5));
    assert!(
        run(&odd).contains("frame 2 the three channels differ in size"),
        "{}",
        run(&odd)
    );
}
