//! The chunked estimators give the per-pixel sweep's bits.

use ndarray::Array2;

use super::super::liu::{LIU_THRESHOLD_SIGMA, liu_ramp};
use super::super::ramp::{ReadNoise, blue_segments};
use super::super::testutil::make_stack;
use super::super::{PixelEstimator, SATURATION_REL_TOL, reconstruct_pixels};
use crate::pixel_maps::PixelMaps;
use crate::progress::NoProgress;
use crate::stack::{CaptureStack, ReadMode, StackMeta, Units};

/// The usable increments of one pixel (the per-pixel estimators' rule):
/// non-destructive, those before the first saturated read; destructive,
/// every unsaturated frame.
fn usable(d: &[f64], well: &[f64], saturation_e: f64, destructive: bool) -> Vec<f64> {
    let mut out = Vec::new();
    for (k, &dk) in d.iter().enumerate() {
        if well[k + 1] >= saturation_e * (1.0 - SATURATION_REL_TOL) {
            if destructive {
                continue;
            }
            break;
        }
        out.push(dk);
    }
    out
}

/// One pixel's `(mu_e, var_e2, chi2, dof, kept)` the per-pixel way.
fn reference_pixel(
    stack: &CaptureStack,
    estimator: PixelEstimator,
    (r, c): (usize, usize),
) -> (f64, f64, f64, usize, usize) {
    let n = stack.captures();
    let meta = stack.meta();
    let noise = ReadNoise::from_meta(meta);
    let dark_e = meta.dark_current_e_per_s * meta.tau_s;
    let saturation_e = meta.saturation_e().unwrap_or(f64::INFINITY);
    let (mut d, mut well) = (vec![0.0; n], vec![0.0; n + 1]);
    stack.pixel_increments_e(r, c, &mut d, &mut well);
    let lower_bound = (well[1] - dark_e, f64::INFINITY, 0.0, 0, 0);
    match estimator {
        PixelEstimator::First => (d[0] - dark_e, f64::NAN, 0.0, 0, 1),
        PixelEstimator::Last => (
            d.iter().sum::<f64>() / n as f64 - dark_e,
            f64::NAN,
            0.0,
            0,
            n,
        ),
        PixelEstimator::Blue | PixelEstimator::Liu => {
            let destructive = meta.mode == ReadMode::Destructive;
            let used = usable(&d, &well, saturation_e, destructive);
            if estimator == PixelEstimator::Blue {
                blue_segments(&[(&used, true)], dark_e, &noise)
                    .map_or(lower_bound, |b| (b.mu_e, b.var_e2, b.chi2, b.dof, b.len))
            } else {
                liu_ramp(&used, dark_e, &noise, LIU_THRESHOLD_SIGMA)
                    .map_or(lower_bound, |l| (l.mu_e, l.var_e2, 0.0, 0, l.kept))
            }
        }
    }
}

/// Every output of [`reconstruct_pixels`] against the per-pixel sweep, bit
/// for bit.
fn assert_same_bits(stack: &CaptureStack, what: &str) {
    let meta = stack.meta();
    let scale = stack.captures() as f64 / meta.gain_e_per_dv;
    for estimator in PixelEstimator::ALL {
        let rec = reconstruct_pixels(stack, estimator, &NoProgress).unwrap();
        let (rows, cols) = rec.image_dv.dim();
        let mut checked_saturated = 0;
        for r in 0..rows {
            for c in 0..cols {
                let (mu, var, chi2, dof, kept) = reference_pixel(stack, estimator, (r, c));
                let g = stack.maps().response_at(r, c);
                let at = |a: &Option<Array2<f32>>| a.as_ref().map(|a| a[[r, c]].to_bits());
                let expect_image = ((mu / g * scale) as f32).to_bits();
                assert_eq!(
                    rec.image_dv[[r, c]].to_bits(),
                    expect_image,
                    "{what} {estimator} ({r}, {c}): image"
                );
                if rec.variance_dv2.is_some() {
                    let v = (var / (g * g) * scale * scale) as f32;
                    assert_eq!(
                        at(&rec.variance_dv2),
                        Some(v.to_bits()),
                        "{what} {estimator} ({r}, {c}): variance"
                    );
                }
                if rec.chi2.is_some() {
                    assert_eq!(
                        at(&rec.chi2),
                        Some((chi2 as f32).to_bits()),
                        "{what} {estimator}: chi2"
                    );
                    assert_eq!(rec.dof.as_ref().unwrap()[[r, c]], dof as u16);
                }
                assert_eq!(
                    rec.kept_reads[[r, c]],
                    kept as u16,
                    "{what} {estimator}: kept"
                );
                checked_saturated += usize::from(kept < stack.captures());
            }
        }
        if matches!(estimator, PixelEstimator::Blue) {
            assert!(checked_saturated > 0, "{what}: no saturated pixel tested");
        }
    }
}

/// A stack of `cols` columns whose signal rises across them to past the
/// full well, so that some pixels saturate at every read.
fn ramp_stack(meta: StackMeta, cols: usize, seed: u64) -> CaptureStack<'static> {
    let n = meta_captures();
    let data = make_stack(3, cols, n, &meta, seed, |r, c, k| {
        // a few very bright pixels, a moving step on row 2
        let base = 40.0 * (c * c) as f64 / cols as f64;
        if r == 2 && k > 5 && c % 7 == 0 {
            base * 3.0
        } else {
            base
        }
    });
    CaptureStack::new(data, meta).unwrap()
}

fn meta_captures() -> usize {
    16
}

#[test]
fn nondestructive_electrons_with_saturation() {
    let mut meta = StackMeta::electrons(ReadMode::Nondestructive, 0.01, 30.0);
    meta.full_well_e = Some(20000.0);
    meta.dark_current_e_per_s = 250.0;
    // 300 columns: a whole chunk and a partial one
    assert_same_bits(&ramp_stack(meta, 300, 1), "nondestructive");
}

#[test]
fn nondestructive_dv_with_maps() {
    let mut meta = StackMeta::electrons(ReadMode::Nondestructive, 0.01, 12.0);
    meta.units = Units::Dv;
    meta.gain_e_per_dv = 2.5;
    meta.adc_bits = Some(16);
    meta.full_well_e = Some(60000.0);
    let stack = ramp_stack(meta, 270, 2);
    let response = Array2::from_shape_fn((3, 270), |(r, c)| 1.0 + 0.01 * ((r * 7 + c) % 5) as f32);
    let maps = PixelMaps::new(Some(response), None).unwrap();
    assert_same_bits(
        &stack.with_maps(maps).unwrap(),
        "nondestructive dv, response map",
    );
}

#[test]
fn destructive_with_and_without_cds() {
    for cds in [true, false] {
        let mut meta = StackMeta::electrons(ReadMode::Destructive, 0.01, 20.0);
        meta.cds_applied = cds;
        meta.full_well_e = Some(5000.0);
        meta.dark_current_e_per_s = 300.0;
        let stack = ramp_stack(meta, 260, 3);
        let offset = Array2::from_shape_fn((3, 260), |(r, c)| ((r + 3 * c) % 11) as f32 - 5.0);
        let response = Array2::from_shape_fn((3, 260), |(_, c)| 0.98 + 0.001 * (c % 40) as f32);
        let maps = PixelMaps::new(Some(response), Some(offset)).unwrap();
        assert_same_bits(&stack, &format!("destructive cds {cds}"));
        assert_same_bits(
            &stack.with_maps(maps).unwrap(),
            &format!("destructive cds {cds}, maps"),
        );
    }
}
