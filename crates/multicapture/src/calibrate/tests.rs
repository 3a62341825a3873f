//! Statistical tests of the calibration: simulated stacks whose sidecar
//! numbers are not used, seeds fixed, tolerances from the fit's own
//! standard errors (checked for honesty over seeds).

use super::*;
use crate::progress::NoProgress;
use crate::simulate::{
    AdcGain, Chart, MotionSpec, SceneSpec, SensorConfig, SimConfig, Simulation, Window, simulate,
};

/// A camera looking at the dead-leaves chart (dark and bright patches: 10
/// to 1900 e- per capture): read noise 12 e-, a 14-bit ADC with the
/// paper's automatic gain (about 3.7 e-/DV), 32 captures, `size` pixels
/// square.
fn camera(seed: u64, size: usize, motion: MotionSpec) -> SimConfig {
    let at = if size > 200 { 1 } else { 20 };
    SimConfig {
        scene: SceneSpec::Chart(Chart::DeadLeaves),
        window: Some(Window {
            row: at,
            col: at,
            rows: size,
            cols: size,
        }),
        border: None,
        motion,
        sensor: SensorConfig {
            captures: 32,
            read_noise_e: 12.0,
            adc_bits: Some(14),
            adc_gain: AdcGain::Auto,
            seed,
            ..SensorConfig::default()
        },
    }
}

fn sim(cfg: &SimConfig) -> Simulation {
    simulate(cfg, &NoProgress).unwrap()
}

fn measure(stack: &CaptureStack) -> Calibration {
    calibrate(&[(stack, Role::Scene)], &CalibrateOptions::default()).unwrap()
}

/// The relative errors of gain and read noise, with their reported
/// relative standard errors, per seed.
fn errors(seeds: std::ops::Range<u64>, size: usize, motion: &MotionSpec) -> Vec<[f64; 4]> {
    seeds
        .map(|seed| {
            let s = sim(&camera(seed, size, motion.clone()));
            let (g0, r0) = (s.stack.meta().gain_e_per_dv, s.stack.meta().read_noise_e);
            let c = measure(&s.stack);
            let sm = &c.summary;
            let (g, gse) = (sm.gain_e_per_dv.unwrap(), sm.gain_e_per_dv_se.unwrap());
            let (r, rse) = (sm.read_noise_e.unwrap(), sm.read_noise_e_se.unwrap());
            let e = [g / g0 - 1.0, gse / g0, r / r0 - 1.0, rse / r0];
            eprintln!(
                "seed {seed}: gain {:+.3}% (se {:.3}%), read noise {:+.3}% (se {:.3}%)",
                100.0 * e[0],
                100.0 * e[1],
                100.0 * e[2],
                100.0 * e[3]
            );
            e
        })
        .collect()
}

/// Static scene (256x256, the whole chart): every seed's gain and read
/// noise within 2% of the truth and within 4 of their own standard errors,
/// which are below 0.5% (so the 2% is 4 of them); over 8 seeds the
/// standardized errors have an rms consistent with 1 (the sd of a sample
/// rms of 8 normals is 0.25: 0.35 to 1.65 is 2.6 of those on either side)
/// -- the errors are honest.
#[test]
fn static_scene_gain_and_read_noise_within_2_percent() {
    let e = errors(1..9, 256, &MotionSpec::None);
    for [g, gse, r, rse] in &e {
        assert!(g.abs() < 0.02 && r.abs() < 0.02);
        assert!(g.abs() < 4.0 * gse && r.abs() < 4.0 * rse);
        assert!(*gse < 0.005 && *rse < 0.005, "se {gse} {rse}");
    }
    for (name, col) in [("gain", 0), ("read noise", 2)] {
        let z: Vec<f64> = e.iter().map(|v| v[col] / v[col + 1]).collect();
        let rms = (z.iter().map(|z| z * z).sum::<f64>() / z.len() as f64).sqrt();
        eprintln!("{name}: rms standardized error {rms:.3}");
        assert!((0.35..1.65).contains(&rms), "{name}: {rms}");
    }
}

/// Moving scene (the chart moving 4,4 pixels over the exposure, 192x192):
/// within 5% and within 4 of their standard errors (below 1.25%, so the 5%
/// is 4 of them).
#[test]
fn moving_scene_gain_and_read_noise_within_5_percent() {
    let motion = MotionSpec::Linear {
        drow: 4.0,
        dcol: 4.0,
    };
    for [g, gse, r, rse] in errors(1..4, 192, &motion) {
        assert!(g.abs() < 0.05 && r.abs() < 0.05);
        assert!(g.abs() < 4.0 * gse && r.abs() < 4.0 * rse);
        assert!(gse < 0.0125 && rse < 0.0125, "se {gse} {rse}");
    }
}

/// The z = (estimate - truth) / sigma spread of `blue` with the calibrated
/// gain and read noise in place of the true ones: within 0.95 to 1.05 as
/// with the true ones where the estimator's variance is honest (static,
/// per pixel; moving along the true motion), and within 3% of the true
/// numbers' z spread with auto motion (whose fallback variance is
/// conservative on this scene with the true numbers too). The truth is
/// converted with the true gain (the truth section's). 128x128, seed 5.
#[test]
fn blue_is_as_honest_with_calibrated_numbers() {
    use crate::pipeline::{EstimatorKind, MotionMethod, ReconstructOptions, reconstruct};
    let moving = MotionSpec::Linear {
        drow: 4.0,
        dcol: 4.0,
    };
    let cases = [
        (MotionSpec::None, MotionMethod::None, true),
        (moving.clone(), MotionMethod::Oracle, true),
        (moving, MotionMethod::Auto, false),
    ];
    for (spec, motion, honest) in cases {
        let s = sim(&camera(5, 128, spec));
        let truth = s.stack.meta().clone();
        let c = measure(&s.stack);
        let mut cal = truth.clone();
        c.apply(&mut cal, &["gain_e_per_dv", "read_noise_e"], false);
        let mut spread = Vec::new();
        for (name, mut meta) in [("true", truth.clone()), ("calibrated", cal)] {
            if let Some(t) = meta.truth.as_mut() {
                t.gain_e_per_dv = Some(truth.gain_e_per_dv);
            }
            let mut stack = s.stack.clone();
            stack.set_meta(meta).unwrap();
            let opts = ReconstructOptions {
                motion,
                estimator: EstimatorKind::Blue,
            };
            let out = reconstruct(&stack, None, &opts, &NoProgress).unwrap();
            let rec = out.reconstruction;
            let z = crate::metrics::standardized_errors(
                rec.image_dv.view(),
                rec.variance_dv2.as_ref().unwrap().view(),
                s.truth.view(),
                stack.meta(),
                stack.captures(),
                8,
            )
            .unwrap();
            eprintln!(
                "{motion:?} {name}: z std {:.4} mean {:+.4} over {}",
                z.std, z.mean, z.count
            );
            if honest {
                assert!(
                    (0.95..1.05).contains(&z.std),
                    "{motion:?} {name}: {}",
                    z.std
                );
            }
            spread.push(z.std);
        }
        assert!(
            (spread[1] / spread[0] - 1.0).abs() < 0.03,
            "{motion:?}: {spread:?}"
        );
    }
}

/// A dark series gives the dark current (within 4 of its standard error,
/// which is below 2%: 48x48 dark pixels of a 2000 e-/s sensor, 20 e- per
/// capture); a scene alone cannot tell it (null, with a note).
#[test]
fn dark_series_gives_the_dark_current() {
    use crate::simulate::{SensorConfig, simulate_scene};
    let sensor = |seed| SensorConfig {
        captures: 32,
        read_noise_e: 12.0,
        dark_current_e_per_s: 2000.0,
        adc_bits: Some(14),
        adc_gain: AdcGain::Fixed { e_per_dv: 2.0 },
        seed,
        ..SensorConfig::default()
    };
    let dark = simulate_scene(
        &ndarray::Array2::zeros((48, 48)),
        Window::whole(48, 48),
        None,
        &[[0.0, 0.0]; 32],
        &sensor(8),
        &NoProgress,
    )
    .unwrap();
    let scene = simulate_scene(
        &Chart::DeadLeaves
            .render()
            .slice(ndarray::s![..96, ..96])
            .to_owned(),
        Window::whole(96, 96),
        None,
        &[[0.0, 0.0]; 32],
        &sensor(9),
        &NoProgress,
    )
    .unwrap();
    let both = [(&scene.stack, Role::Scene), (&dark.stack, Role::Dark)];
    let c = calibrate(&both, &CalibrateOptions::default()).unwrap();
    let (d, se) = (
        c.summary.dark_current_e_per_s.unwrap(),
        c.summary.dark_current_e_per_s_se.unwrap(),
    );
    eprintln!(
        "dark current {d:.1} +- {se:.1} e-/s (truth 2000); {:?}",
        c.summary
    );
    assert!((d - 2000.0).abs() < 4.0 * se && se < 0.02 * 2000.0);
    assert!((c.summary.gain_e_per_dv.unwrap() / 2.0 - 1.0).abs() < 0.02);
    let alone = measure(&scene.stack);
    assert!(alone.summary.dark_current_e_per_s.is_none());
    assert!(alone.notes.iter().any(|n| n.contains("no dark series")));
}

/// Pixels that fill their well mid-exposure give the full well (within
/// 1%), and are left out of the photon transfer (gain and read noise stay
/// within 2%); without a well the full well is null.
#[test]
fn saturating_pixels_give_the_full_well() {
    let mut cfg = camera(3, 128, MotionSpec::None);
    cfg.sensor.full_well_e = Some(30_000.0);
    let s = sim(&cfg);
    let c = measure(&s.stack);
    let fw = c.summary.full_well_e.unwrap();
    eprintln!(
        "full well {fw:.0} +- {:.0}; {:?}",
        c.summary.full_well_e_se.unwrap(),
        c.notes
    );
    assert!((fw / 30_000.0 - 1.0).abs() < 0.01, "{fw}");
    let (g0, r0) = (s.stack.meta().gain_e_per_dv, s.stack.meta().read_noise_e);
    assert!((c.summary.gain_e_per_dv.unwrap() / g0 - 1.0).abs() < 0.02);
    assert!((c.summary.read_noise_e.unwrap() / r0 - 1.0).abs() < 0.02);
    let none = measure(&sim(&camera(3, 64, MotionSpec::None)).stack);
    assert!(none.summary.full_well_e.is_none() && none.summary.full_well_e_se.is_none());
}

/// Input that cannot tell the gain (a flat field of one level, destructive
/// frames: one point on one line) is an error or a null, never a number.
#[test]
fn input_without_signal_range_gives_no_gain() {
    use crate::simulate::{SensorConfig, simulate_scene};
    let sensor = SensorConfig {
        captures: 16,
        mode: crate::stack::ReadMode::Destructive,
        adc_bits: Some(14),
        adc_gain: AdcGain::Fixed { e_per_dv: 2.0 },
        read_noise_e: 5.0,
        seed: 1,
        ..SensorConfig::default()
    };
    let flat = simulate_scene(
        &ndarray::Array2::from_elem((32, 32), 100.0),
        Window::whole(32, 32),
        None,
        &[[0.0, 0.0]; 16],
        &sensor,
        &NoProgress,
    )
    .unwrap();
    match calibrate(&[(&flat.stack, Role::Scene)], &CalibrateOptions::default()) {
        Err(e) => eprintln!("refused: {e}"),
        Ok(c) => {
            eprintln!("{:?} {:?}", c.summary, c.notes);
            assert!(c.summary.gain_e_per_dv.is_none() && c.summary.read_noise_e.is_none());
        }
    }
}

#[test]
#[ignore = "prints the photon-transfer points"]
fn print_points() {
    let env = |k: &str, d: f64| {
        std::env::var(k)
            .ok()
            .and_then(|s| s.parse().ok())
            .unwrap_or(d)
    };
    let size = env("SIZE", 96.0) as usize;
    let mut cfg = camera(env("SEED", 1.0) as u64, 96, MotionSpec::None);
    if env("MOVE", 0.0) > 0.0 {
        cfg.motion = MotionSpec::Linear {
            drow: env("MOVE", 0.0),
            dcol: env("MOVE", 0.0),
        };
    }
    let at = if size > 200 { 1 } else { 20 };
    cfg.window = Some(Window {
        row: at,
        col: at,
        rows: size,
        cols: size,
    });
    cfg.sensor.captures = env("CAPTURES", 16.0) as usize;
    cfg.border = (env("BORDER", 0.0) > 0.0).then(|| env("BORDER", 0.0) as usize);
    cfg.sensor.photons_per_level = env("PHOTONS", 30.0);
    cfg.sensor.adc_bits = Some(env("BITS", 12.0) as u32);
    cfg.sensor.adc_gain = AdcGain::Fixed {
        e_per_dv: env("GAIN", 10.0),
    };
    cfg.sensor.read_noise_e = env("RN", 20.0);
    if env("AUTO", 0.0) > 0.0 {
        cfg.sensor.adc_gain = AdcGain::Auto;
    }
    let s = sim(&cfg);
    let c = measure(&s.stack);
    for p in &c.fit.points {
        let model =
            2.0 * c.fit.inverse_gain * p.mean_u + p.statistic.read_coef() * c.fit.read_var_u2;
        eprintln!(
            "{:?} mu {:9.3} value {:9.4} se {:7.4} model {:9.4} z {:+.2} terms {} trimmed {}",
            p.statistic,
            p.mean_u,
            p.value_u2,
            p.se_u2,
            model,
            (p.value_u2 - model) / p.se_u2,
            p.terms,
            p.trimmed
        );
    }
    let g = s.stack.meta().gain_e_per_dv;
    let rn = env("RN", 20.0);
    let sm = &c.summary;
    eprintln!(
        "gain {:+.3}% (se {:.3}%) read noise {:+.3}% (se {:.3}%) chi2 {:.1}/{}  notes {:?}",
        100.0 * (sm.gain_e_per_dv.unwrap() / g - 1.0),
        100.0 * sm.gain_e_per_dv_se.unwrap() / g,
        100.0 * (sm.read_noise_e.unwrap() / rn - 1.0),
        100.0 * sm.read_noise_e_se.unwrap() / rn,
        c.fit.chi2,
        c.fit.dof,
        c.notes
    );
}
