//! Per-pixel fixed-pattern maps from flat and dark series (EMVA 1288
//! section 8, on the reads of each exposure): the response map (PRNU) from
//! flat fields, the dark-offset map (DSNU) from destructive dark frames.
//!
//! - **Response.** Each pixel's mean charge per capture over the flat
//!   stacks (non-destructive: the mean increment of reads 2..=N, which no
//!   offset reaches; destructive: the mean frame less the dark-offset map),
//!   less its dark charge (the dark series' per-pixel mean, when given), over
//!   the mean of all pixels. The flat's illumination is taken as uniform: a
//!   flat with vignetting puts the vignetting into the map, which then
//!   corrects it as well.
//! - **Dark offset.** Each pixel's mean destructive dark frame (CDS
//!   applied), in electrons. Non-destructive ramps cancel the offset (CDS):
//!   their estimators never need it, and their dark series give none.
//!
//! The spatial spread of a map holds its own noise: EMVA 1288's figures are
//! the spread with the noise's share removed, `PRNU^2 = var(g) - mean(se^2)`
//! (and alike for DSNU), reported with the maps ([`MapsSummary`]).

use ndarray::Array2;

use crate::error::{Error, Result};
use crate::pixel_maps::{PixelMaps, RESPONSE_RANGE};
use crate::stack::{CaptureStack, ReadMode};

/// What [`maps`] found, for people: EMVA 1288's figures with the maps'
/// own noise removed.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct MapsSummary {
    /// PRNU, percent (the response map's spread less its noise).
    pub prnu_pct: Option<f64>,
    /// The median standard error of one pixel's response, percent.
    pub response_se_pct: Option<f64>,
    /// DSNU, electrons.
    pub dsnu_e: Option<f64>,
    /// The median standard error of one pixel's dark offset, electrons.
    pub dark_offset_se_e: Option<f64>,
}

/// Per pixel: the mean and the squared standard error of the mean of one
/// series (values per capture, stored units), accumulated over stacks.
#[derive(Clone, Default)]
struct PixelMeans {
    sum: Array2<f64>,
    sum2: Array2<f64>,
    n: Array2<f64>,
}

impl PixelMeans {
    fn new(rows: usize, cols: usize) -> Self {
        PixelMeans {
            sum: Array2::zeros((rows, cols)),
            sum2: Array2::zeros((rows, cols)),
            n: Array2::zeros((rows, cols)),
        }
    }

    /// Adds a stack's per-capture charges (electrons; see the module docs).
    fn add(&mut self, stack: &CaptureStack, dark_offset: bool) {
        let (n, rows, cols) = (stack.captures(), stack.rows(), stack.cols());
        let (mut d, mut well) = (vec![0.0; n], vec![0.0; n + 1]);
        let destructive = stack.meta().mode == ReadMode::Destructive;
        for r in 0..rows {
            for c in 0..cols {
                stack.pixel_increments_e(r, c, &mut d, &mut well);
                // non-destructive: reads 2..=N only (the first holds the reset)
                let used = if destructive { &d[..] } else { &d[1..] };
                for &x in used {
                    // destructive charge with the offset map back in, for the offset's own map
                    let x = if dark_offset {
                        x + stack.maps().dark_offset_at(r, c)
                    } else {
                        x
                    };
                    self.sum[[r, c]] += x;
                    self.sum2[[r, c]] += x * x;
                    self.n[[r, c]] += 1.0;
                }
            }
        }
    }

    /// Per pixel: mean and squared standard error.
    fn finish(&self) -> (Array2<f64>, Array2<f64>) {
        let mean = &self.sum / &self.n.mapv(|n| n.max(1.0));
        let mut se2 = Array2::zeros(mean.dim());
        ndarray::Zip::from(&mut se2)
            .and(&self.sum2)
            .and(&self.n)
            .and(&mean)
            .for_each(|s, &q, &n, &m| {
                *s = if n > 1.0 {
                    ((q - n * m * m) / (n - 1.0)).max(0.0) / n
                } else {
                    f64::INFINITY
                };
            });
        (mean, se2)
    }
}

/// The spread of `v` less the mean of `se2` (never below 0), and the
/// median standard error.
fn spread_less_noise(v: &Array2<f64>, se2: &Array2<f64>) -> (f64, f64) {
    let n = v.len() as f64;
    let m = v.sum() / n;
    let var = v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (n - 1.0).max(1.0);
    let noise = se2.sum() / n;
    let mut se: Vec<f64> = se2.iter().map(|s| s.sqrt()).collect();
    se.sort_by(f64::total_cmp);
    ((var - noise).max(0.0).sqrt(), se[se.len() / 2])
}

/// The maps that `flats` and `darks` (stacks of one sensor, of one size,
/// with calibrated numbers) give: a response map when there are flats, a
/// dark-offset map when there are destructive darks stored with CDS.
pub fn maps<'a>(
    flats: &[&CaptureStack<'a>],
    darks: &[&CaptureStack<'a>],
) -> Result<(PixelMaps, MapsSummary)> {
    let Some(first) = flats.first().or(darks.first()) else {
        return Err(Error::param("maps", "no flat or dark series given"));
    };
    let (rows, cols) = (first.rows(), first.cols());
    if let Some(s) = flats
        .iter()
        .chain(darks)
        .find(|s| (s.rows(), s.cols()) != (rows, cols))
    {
        return Err(Error::param(
            "maps",
            format!(
                "series of {}x{} and {}x{} pixels; valid: one sensor's frames, all one size",
                rows,
                cols,
                s.rows(),
                s.cols()
            ),
        ));
    }
    let mut summary = MapsSummary {
        prnu_pct: None,
        response_se_pct: None,
        dsnu_e: None,
        dark_offset_se_e: None,
    };
    // dark offset: destructive CDS'd dark frames, the stacks' own offset map put back
    let offset_darks: Vec<&&CaptureStack> = darks
        .iter()
        .filter(|s| s.meta().mode == ReadMode::Destructive && s.meta().cds_applied)
        .collect();
    let offset = if offset_darks.is_empty() {
        None
    } else {
        let mut acc = PixelMeans::new(rows, cols);
        for s in &offset_darks {
            acc.add(s, true);
        }
        let (mean, se2) = acc.finish();
        // the dark charge per frame is the same for every pixel of one
        // exposure time: the offset is each pixel's mean less the global one
        let global = mean.sum() / mean.len() as f64;
        let map = mean.mapv(|v| v - global);
        let (dsnu, se) = spread_less_noise(&map, &se2);
        summary.dsnu_e = Some(dsnu);
        summary.dark_offset_se_e = Some(se);
        Some(map)
    };
    // dark charge per capture per pixel, for the flats
    let dark_charge = if darks.is_empty() {
        None
    } else {
        let mut acc = PixelMeans::new(rows, cols);
        for s in darks {
            acc.add(s, false);
        }
        Some(acc.finish().0)
    };
    let response = if flats.is_empty() {
        None
    } else {
        let mut acc = PixelMeans::new(rows, cols);
        for s in flats {
            acc.add(s, false);
        }
        let (mut mean, se2) = acc.finish();
        if let Some(d) = &dark_charge {
            mean -= d;
        }
        let global = mean.sum() / mean.len() as f64;
        if !(global > 0.0 && global.is_finite()) {
            return Err(Error::param(
                "flat",
                format!(
                    "the flats' mean signal is {global} e- per capture (above their darks); valid: lit flat fields"
                ),
            ));
        }
        let g = mean.mapv(|v| v / global);
        let se2 = se2.mapv(|s| s / (global * global));
        let (prnu, se) = spread_less_noise(&g, &se2);
        summary.prnu_pct = Some(100.0 * prnu);
        summary.response_se_pct = Some(100.0 * se);
        let (lo, hi) = RESPONSE_RANGE;
        Some(g.mapv(|v| (v as f32).clamp(lo, hi)))
    };
    let maps = PixelMaps::new(response, offset.map(|o| o.mapv(|v| v as f32)))?;
    Ok((maps, summary))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::NoProgress;
    use crate::calibrate::{CalibrateOptions, Role, calibrate};
    use crate::simulate::{AdcGain, FixedPatternConfig, SensorConfig, Window, simulate_scene};

    const SIZE: usize = 48;

    fn sensor(seed: u64, mode: ReadMode) -> SensorConfig {
        SensorConfig {
            captures: 32,
            read_noise_e: 12.0,
            adc_bits: Some(22),
            adc_gain: AdcGain::Fixed { e_per_dv: 4.0 },
            mode,
            seed,
            fpn: FixedPatternConfig {
                prnu_pct: 2.0,
                dsnu_e: 20.0,
                seed: 7,
            },
            ..SensorConfig::default()
        }
    }

    /// A stack of `scene` levels from the test sensor (with its maps).
    fn exposure(scene: &Array2<f64>, seed: u64, mode: ReadMode) -> crate::simulate::Simulation {
        let mut sensor = sensor(seed, mode);
        if mode == ReadMode::Destructive {
            // in electrons: the fixed ADC has no pedestal, and would clip
            // the dark frames' noise at 0
            sensor.adc_bits = None;
        }
        simulate_scene(
            scene,
            Window::whole(SIZE, SIZE),
            None,
            &[[0.0, 0.0]; 32],
            &sensor,
            &NoProgress,
        )
        .unwrap()
    }

    fn rms(a: &Array2<f64>) -> f64 {
        (a.iter().map(|v| v * v).sum::<f64>() / a.len() as f64).sqrt()
    }

    /// Eight bright flats give the response map to within its own standard
    /// error (rms error within 15% of the median se: 2304 pixels), EMVA's
    /// PRNU within 10% of the 2% drawn, and with that map a scene's `blue`
    /// has an honest variance again (z std within 5 / sqrt(2 n) of 1 with
    /// the map, above 1.5 without). Destructive dark frames give the
    /// dark-offset map alike (DSNU 20 e-).
    #[test]
    fn flats_and_darks_give_the_maps() {
        // bright flats, long exposures: 8 x 64 captures x 7650 e-, 45 times
        // the charge of the scene's brightest pixel below, so that the map's
        // own noise (not in the estimators' variance) stays small
        let flat_scene = Array2::from_elem((SIZE, SIZE), 255.0);
        let flats: Vec<_> = (1..9)
            .map(|s| {
                let mut sensor = sensor(s, ReadMode::Nondestructive);
                sensor.captures = 64;
                sensor.photons_per_level = 120.0;
                simulate_scene(
                    &flat_scene,
                    Window::whole(SIZE, SIZE),
                    None,
                    &[[0.0, 0.0]; 64],
                    &sensor,
                    &NoProgress,
                )
                .unwrap()
            })
            .collect();
        // the estimate has mean 1 over these pixels; the drawn map, 1 +- 4e-4
        let truth_g = flats[0].stack.maps().response().unwrap().mapv(f64::from);
        let truth_g = &truth_g / (truth_g.sum() / truth_g.len() as f64);
        let withheld: Vec<CaptureStack> = flats
            .iter()
            .map(|f| f.stack.clone().without_maps())
            .collect();
        let inputs: Vec<_> = withheld.iter().map(|s| (s, Role::Scene)).collect();
        let opts = CalibrateOptions {
            motion: false,
            ..CalibrateOptions::default()
        };
        let cal = calibrate(&inputs, &opts).unwrap();
        let calibrated: Vec<CaptureStack> = withheld
            .iter()
            .map(|s| {
                let mut m = s.meta().clone();
                cal.apply(&mut m, &["gain_e_per_dv", "read_noise_e"], false);
                let mut s = s.clone();
                s.set_meta(m).unwrap();
                s
            })
            .collect();
        let refs: Vec<&CaptureStack> = calibrated.iter().collect();
        let (estimated, summary) = maps(&refs, &[]).unwrap();
        let g = estimated.response().unwrap().mapv(f64::from);
        let err = rms(&(&g - &truth_g));
        let se = summary.response_se_pct.unwrap() / 100.0;
        eprintln!("response: rms error {err:.5}, median se {se:.5}; {summary:?}");
        assert!((err / se - 1.0).abs() < 0.15, "{err} vs {se}");
        assert!((summary.prnu_pct.unwrap() / 2.0 - 1.0).abs() < 0.1);

        // a scene with the estimated map
        let scene = crate::simulate::Chart::DeadLeaves
            .render()
            .slice(ndarray::s![..SIZE, ..SIZE])
            .mapv(|v| v + 100.0);
        let sim = exposure(&scene, 11, ReadMode::Nondestructive);
        let z = |s: &CaptureStack| {
            let r = crate::estimate::reconstruct_pixels(
                s,
                crate::estimate::PixelEstimator::Blue,
                &NoProgress,
            )
            .unwrap();
            crate::metrics::standardized_errors(
                r.image_dv.view(),
                r.variance_dv2.as_ref().unwrap().view(),
                sim.truth.view(),
                s.meta(),
                32,
                0,
            )
            .unwrap()
        };
        let bare = sim.stack.clone().without_maps();
        let with = bare.clone().with_maps(estimated).unwrap();
        let (zw, zb) = (z(&with), z(&bare));
        eprintln!(
            "scene z std {:.4} with the estimated map, {:.4} without",
            zw.std, zb.std
        );
        assert!((zw.std - 1.0).abs() < 5.0 / (2.0 * zw.count as f64).sqrt());
        assert!(zb.std > 1.5);

        // destructive dark frames: the offset map
        let dark = Array2::zeros((SIZE, SIZE));
        let darks: Vec<_> = (1..5)
            .map(|s| exposure(&dark, 20 + s, ReadMode::Destructive))
            .collect();
        let truth_o = darks[0]
            .stack
            .maps()
            .dark_offset_e()
            .unwrap()
            .mapv(f64::from);
        let truth_o = &truth_o - truth_o.sum() / truth_o.len() as f64;
        let bare: Vec<CaptureStack> = darks
            .iter()
            .map(|d| d.stack.clone().without_maps())
            .collect();
        let refs: Vec<&CaptureStack> = bare.iter().collect();
        let (estimated, summary) = maps(&[], &refs).unwrap();
        let o = estimated.dark_offset_e().unwrap().mapv(f64::from);
        let err = rms(&(&o - &truth_o));
        let se = summary.dark_offset_se_e.unwrap();
        eprintln!("dark offset: rms error {err:.3} e-, median se {se:.3}; {summary:?}");
        assert!((err / se - 1.0).abs() < 0.15, "{err} vs {se}");
        assert!((summary.dsnu_e.unwrap() / 20.0 - 1.0).abs() < 0.1);
        assert!(estimated.response().is_none());
    }
}
