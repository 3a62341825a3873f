//! Tests of the colour pipeline: the pattern, the per-channel tracks, the
//! demosaic's variance, the binned motion stage, and end to end on
//! simulated colour scenes with motion (issue 20 part 4's claims).

use ndarray::{Array2, Array3, Array4};

use super::demosaic::{INTERPOLATED, MEASURED, demosaic};
use super::metrics::{evaluate_colour, standardized_errors_colour};
use super::*;
use crate::pipeline::{EstimatorKind, MotionMethod, ReconstructOptions};
use crate::progress::NoProgress;
use crate::simulate::{MotionSpec, SensorConfig, Window, sample_motion, simulate_colour_motion};
use crate::stack::{ReadMode, StackMeta};

#[test]
fn patterns_name_their_top_left_block() {
    assert_eq!(
        [0, 1, 1, 2],
        [(0, 0), (0, 1), (1, 0), (1, 1)].map(|(r, c)| Cfa::Rggb.channel(r, c))
    );
    assert_eq!(
        [2, 1, 1, 0],
        [(0, 0), (0, 1), (1, 0), (1, 1)].map(|(r, c)| Cfa::Bggr.channel(r, c))
    );
    assert_eq!(
        [1, 0, 2, 1],
        [(0, 0), (0, 1), (1, 0), (1, 1)].map(|(r, c)| Cfa::Grbg.channel(r, c))
    );
    assert_eq!(
        [1, 2, 0, 1],
        [(2, 2), (2, 3), (3, 2), (3, 3)].map(|(r, c)| Cfa::Gbrg.channel(r, c))
    );
    assert_eq!(Cfa::Rggb.channel_at(-1, -1), 2);
    for cfa in Cfa::ALL {
        assert_eq!(cfa.name().to_lowercase().parse::<Cfa>().unwrap(), cfa);
        let json = serde_json::to_string(&cfa).unwrap();
        assert_eq!(json, format!("\"{}\"", cfa.name()));
    }
    let e = "RGBG".parse::<Cfa>().unwrap_err().to_string();
    assert!(e.contains("RGGB, BGGR, GRBG, GBRG"), "{e}");
}

/// A point moving one column per capture alternates R and G on an RGGB
/// row: each channel's field keeps exactly the captures on its colour.
#[test]
fn channel_fields_keep_the_captures_on_their_colour() {
    let (n, rows, cols) = (4, 2, 8);
    let d = Array4::from_shape_fn(
        (n, rows, cols, 2),
        |(k, _, _, a)| if a == 1 { k as f32 } else { 0.0 },
    );
    let red = mask::channel_displacement(d.view(), Cfa::Rggb, Some(0));
    let green = mask::channel_displacement(d.view(), Cfa::Rggb, Some(1));
    let own = mask::channel_displacement(d.view(), Cfa::Rggb, None);
    for k in 0..n {
        // the point seen at (0, 0), an R pixel, is at column k
        assert_eq!(red[[k, 0, 0, 1]].is_finite(), k % 2 == 0, "capture {k}");
        assert_eq!(green[[k, 0, 0, 1]].is_finite(), k % 2 == 1, "capture {k}");
        assert_eq!(own[[k, 0, 0, 1]].is_finite(), k % 2 == 0);
        // on row 1 (G B) no capture is red
        assert!(red[[k, 1, 3, 0]].is_nan());
    }
}

/// On a mosaic of constant channels the demosaic gives the constants, and
/// its variance is `sum w^2 var / (sum w)^2`: 1/4, 1/2 and 1/4 of the
/// pixels' for G at R (4 edges), R at G (2 edges) and R at B (4 corners).
#[test]
fn bilinear_demosaic_interpolates_and_propagates_variance() {
    let (rows, cols) = (6, 6);
    let level = [10.0f32, 20.0, 30.0];
    let mosaic = Array2::from_shape_fn((rows, cols), |(r, c)| level[Cfa::Rggb.channel(r, c)]);
    let var = Array2::from_elem((rows, cols), 4.0f32);
    let p = demosaic(Cfa::Rggb, mosaic.view(), Some(var.view()), None).unwrap();
    let v = p.variance.unwrap();
    for r in 0..rows {
        for c in 0..cols {
            for (ch, l) in level.iter().enumerate() {
                assert_eq!(p.value[[r, c, ch]], *l, "({r}, {c}) channel {ch}");
            }
        }
    }
    assert_eq!(p.source[[2, 2, 0]], MEASURED);
    assert_eq!(p.source[[2, 2, 1]], INTERPOLATED);
    assert_eq!(v[[2, 2, 1]], 1.0); // G at R
    assert_eq!(v[[2, 3, 0]], 2.0); // R at G (row of R)
    assert_eq!(v[[3, 3, 0]], 1.0); // R at B
    assert_eq!(v[[2, 2, 0]], 4.0);
    assert!(demosaic(Cfa::Rggb, Array2::<f32>::zeros((1, 5)).view(), None, None).is_err());
}

/// The binned stack holds the sums of the 2x2 blocks, and a binned
/// displacement comes back doubled at full resolution.
#[test]
fn binned_luminance_sums_blocks_and_motion_scales_back() {
    let data = Array3::from_shape_fn((3, 4, 6), |(k, r, c)| (k * (1 + r * 6 + c)) as f32);
    let mut meta = StackMeta::electrons(ReadMode::Nondestructive, 0.01, 3.0);
    meta.cfa = Some(Cfa::Rggb);
    let stack = crate::CaptureStack::new(data, meta).unwrap();
    let b = bin::binned_luminance(&stack).unwrap();
    assert_eq!(b.data().dim(), (3, 2, 3));
    // block (1, 2): pixels (2..4, 4..6) = 17, 18, 23, 24 (times k)
    assert_eq!(b.data()[[2, 1, 2]], 2.0 * (17.0 + 18.0 + 23.0 + 24.0));
    assert_eq!(b.meta().read_noise_e, 6.0);
    let d = Array4::from_elem((2, 2, 3, 2), 0.75f32);
    let up = bin::upscale_displacement(d.view(), 4, 6);
    assert!(up.iter().all(|&v| v == 1.5));
}

/// The paper's sensor (8-bit ADC with automatic gain, read noise 60 e-).
fn colour_sensor(seed: u64, captures: usize) -> SensorConfig {
    SensorConfig {
        captures,
        seed,
        ..SensorConfig::default()
    }
}

/// A colour simulation of a window of `scene` moving by `(drow, dcol)`
/// over 16 captures.
fn colour_sim(
    scene: &[Array2<f64>; 3],
    window: Window,
    shift: [f64; 2],
    seed: u64,
) -> crate::simulate::Simulation {
    let sensor = colour_sensor(seed, 16);
    let spec = MotionSpec::Linear {
        drow: shift[0],
        dcol: shift[1],
    };
    let motion = sample_motion(&spec, sensor.captures, 1).unwrap();
    simulate_colour_motion(
        scene,
        window,
        None,
        &motion,
        &sensor,
        Cfa::Rggb,
        DEFAULT_QE_RGB,
        &NoProgress,
    )
    .unwrap()
}

/// The PSNR per channel and the measured-pixel z spreads of one estimator.
fn score(
    sim: &crate::simulate::Simulation,
    estimator: EstimatorKind,
    motion: MotionMethod,
) -> ([f64; 3], Option<[f64; 3]>) {
    let opts = ReconstructOptions { motion, estimator };
    let out = reconstruct_colour(&sim.stack, None, &opts, &NoProgress).unwrap();
    let truth = sim.truth_rgb.as_ref().unwrap();
    let n = sim.stack.captures();
    let m = evaluate_colour(out.rgb_dv.view(), truth.view(), sim.stack.meta(), n).unwrap();
    let z = out.variance_dv2.as_ref().map(|v| {
        let z = standardized_errors_colour(
            out.rgb_dv.view(),
            v.view(),
            out.source.view(),
            truth.view(),
            sim.stack.meta(),
            n,
            4,
        )
        .unwrap();
        z.map(|c| c[0].std)
    });
    ([m.psnr_db_r, m.psnr_db_g, m.psnr_db_b], z)
}

/// The z spread of grayscale auto + blue on the green channel of `scene`
/// as a monochrome scene, the same window, motion and noise.
fn grayscale_z(scene: &[Array2<f64>; 3], window: Window, shift: [f64; 2], seed: u64) -> f64 {
    let spec = MotionSpec::Linear {
        drow: shift[0],
        dcol: shift[1],
    };
    let motion = sample_motion(&spec, 16, 1).unwrap();
    let gray = crate::simulate::simulate_motion(
        &scene[1],
        window,
        None,
        &motion,
        &colour_sensor(seed, 16),
        &NoProgress,
    )
    .unwrap();
    let opts = ReconstructOptions {
        motion: MotionMethod::Auto,
        estimator: EstimatorKind::Blue,
    };
    let out = crate::pipeline::reconstruct(&gray.stack, None, &opts, &NoProgress).unwrap();
    let rec = &out.reconstruction;
    crate::metrics::standardized_errors(
        rec.image_dv.view(),
        rec.variance_dv2.as_ref().unwrap().view(),
        gray.truth.view(),
        gray.stack.meta(),
        16,
        4,
    )
    .unwrap()
    .std
}

/// Scores auto + blue and the per-pixel estimators (liu, first, last) on
/// `sim` and checks that auto + blue is at or above each on every channel;
/// returns auto + blue's PSNR and measured z spreads.
fn assert_auto_blue_beats_per_pixel(sim: &crate::simulate::Simulation) -> ([f64; 3], [f64; 3]) {
    let (blue, z) = score(sim, EstimatorKind::Blue, MotionMethod::Auto);
    for (name, e) in [
        ("liu", EstimatorKind::Liu),
        ("first", EstimatorKind::First),
        ("last", EstimatorKind::Last),
    ] {
        let (other, _) = score(sim, e, MotionMethod::None);
        eprintln!("{name}: {other:?}, auto + blue {blue:?}");
        for ch in 0..3 {
            assert!(
                blue[ch] >= other[ch],
                "channel {ch}: auto + blue {} dB, {name} {} dB",
                blue[ch],
                other[ch]
            );
        }
    }
    (blue, z.expect("blue has a variance"))
}

/// Issue 20 part 4's claim on the built-in colour chart moving 4 pixels
/// diagonally: auto + blue at or above liu and either single capture on
/// every channel, and a variance on the measured values as honest as
/// grayscale auto + blue's on the same scene (whose fallback variance is
/// conservative on this chart: z std about 0.8).
#[test]
fn auto_blue_beats_liu_and_single_captures_on_every_channel() {
    let scene = chart::colour_checker();
    let window = Window {
        row: 20,
        col: 30,
        rows: 72,
        cols: 72,
    };
    let sim = colour_sim(&scene, window, [4.0, 4.0], 3);
    let (_, z) = assert_auto_blue_beats_per_pixel(&sim);
    let gray = grayscale_z(&scene, window, [4.0, 4.0], 3);
    eprintln!("auto + blue measured z std {z:?}, grayscale {gray:.3}");
    // about 1300 measured values per R or B channel: the std's standard
    // error is about 0.02; 0.1 is 5 of them
    for (ch, s) in z.iter().enumerate() {
        assert!(
            *s > gray - 0.1 && *s < 1.1,
            "channel {ch}: z std {s}, grayscale {gray}"
        );
    }
}

/// A static colour scene through the per-pixel blue estimator: each
/// channel's measured values have a z spread of 1 within its standard
/// error (the noise model is exact there).
#[test]
fn static_colour_blue_is_honest_per_channel() {
    let scene = chart::colour_checker();
    let window = Window {
        row: 10,
        col: 10,
        rows: 64,
        cols: 64,
    };
    let sim = colour_sim(&scene, window, [0.0, 0.0], 5);
    let (_, z) = score(&sim, EstimatorKind::Blue, MotionMethod::None);
    let z = z.unwrap();
    // R and B: 28 x 28 measured values inside the margin (784), G twice
    // that; se of a std about 1 / sqrt(2 n) = 0.025: 4 se
    for (ch, s) in z.iter().enumerate() {
        assert!((s - 1.0).abs() < 0.1, "channel {ch}: z std {s}");
    }
}

/// The colour lena of ../shared with the paper's motion: the same claim.
#[test]
#[ignore = "needs ../shared/data/lena_color_512.png"]
fn colour_lena_auto_blue_beats_liu_and_single_captures() {
    let path = crate::shared_data::path("data/lena_color_512.png");
    let scene = chart::load_scene_rgb(path.to_str().unwrap()).unwrap();
    let window = Window {
        row: 200,
        col: 200,
        rows: 100,
        cols: 100,
    };
    let sim = colour_sim(&scene, window, [4.0, 4.0], 1);
    let (blue, z) = assert_auto_blue_beats_per_pixel(&sim);
    eprintln!("lena: auto + blue {blue:?}, measured z std {z:?}");
    // lena is a scene where grayscale auto + blue is honest: so is colour
    for (ch, s) in z.iter().enumerate() {
        assert!((0.9..1.1).contains(s), "channel {ch}: z std {s}");
    }
}

/// Why the motion runs on the box luminance: on the paper's motion
/// (whole-pixel steps) the box field is the truth at the last capture,
/// the binned one follows the average velocity, and the box gives the
/// better image on every channel.
#[test]
fn box_luminance_follows_whole_pixel_steps_that_binning_cannot() {
    let scene = chart::colour_checker();
    let window = Window {
        row: 20,
        col: 30,
        rows: 72,
        cols: 72,
    };
    let sim = colour_sim(&scene, window, [4.0, 4.0], 3);
    let n = sim.stack.captures();
    let opts = ReconstructOptions {
        motion: MotionMethod::Auto,
        estimator: EstimatorKind::Blue,
    };
    let truth = sim.truth_rgb.as_ref().unwrap();
    let run = |grid| {
        let out = reconstruct_colour_on(&sim.stack, None, &opts, grid, &NoProgress).unwrap();
        let d = out.mosaic.displacement.clone().unwrap();
        let m = evaluate_colour(out.rgb_dv.view(), truth.view(), sim.stack.meta(), n).unwrap();
        let err = (8..64)
            .flat_map(|r| (8..64).map(move |c| (r, c)))
            .map(|(r, c)| {
                (f64::from(d[[n - 1, r, c, 0]]) - 4.0).powi(2)
                    + (f64::from(d[[n - 1, r, c, 1]]) - 4.0).powi(2)
            })
            .sum::<f64>()
            / (56.0 * 56.0 * 2.0);
        (err.sqrt(), [m.psnr_db_r, m.psnr_db_g, m.psnr_db_b])
    };
    let (e_box, p_box) = run(LuminanceGrid::Box);
    let (e_bin, p_bin) = run(LuminanceGrid::Binned);
    eprintln!(
        "last-capture rms error: box {e_box:.3} px, binned {e_bin:.3} px; psnr box {p_box:?}, binned {p_bin:?}"
    );
    assert!(e_box < 0.05, "box {e_box}");
    assert!(e_bin > 0.15, "binned {e_bin}");
    for ch in 0..3 {
        assert!(p_box[ch] > p_bin[ch], "channel {ch}");
    }
}
