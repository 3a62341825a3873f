//! Per-pixel fixed-pattern maps: the photo-response non-uniformity (PRNU)
//! and dark-signal non-uniformity (DSNU) of EMVA 1288 (release 4.0,
//! sections 4.6 and 8), as a stack carries them and the estimators use them.
//! The paper's sensor model (section II.1) has none; every real sensor has
//! both.
//!
//! # The model
//!
//! Pixel `p` collects `g_p * mu` photo-electrons per capture where a pixel
//! of mean response collects `mu` ([`PixelMaps::response`], `g` of mean 1;
//! the spatial standard deviation of `g` is EMVA 1288's PRNU, quoted in
//! percent), and every read of it carries a fixed dark offset `o_p`
//! electrons ([`PixelMaps::dark_offset_e`]; its spatial standard deviation
//! is EMVA 1288's DSNU, quoted in electrons):
//!
//! ```text
//! read_k(p) = S_k(p) + o_p + V_k(p),   E[S_k(p) - S_{k-1}(p)] = g_p mu + dark
//! ```
//!
//! # What the estimators do with the maps
//!
//! - **Dark offset.** A fixed offset cancels in every difference of two
//!   reads of a pixel: in non-destructive ramps (CDS, `Q_k - Q_0`) and in
//!   destructive frames from which a bias frame is subtracted
//!   (`cds_applied: false`). It remains only in destructive frames stored
//!   with `cds_applied: true` (a burst of frames with their black level
//!   already removed, as raw files give them), and there the stack's readers
//!   ([`crate::CaptureStack::pixel_increments_e`] and the tracked
//!   estimator's) subtract it from each frame.
//! - **Response.** A pixel's charges are left as they are (saturation is a
//!   property of the well, in collected electrons); each estimate is divided
//!   by `g_p` (flat-fielding). The per-pixel estimators divide the pixel's
//!   estimate and variance by `g_p` and `g_p^2`, which is exact: the
//!   pixel's ramp has the raw mean `g_p mu` and its shot variance. The
//!   tracked estimator divides each sample by the response of the pixel it
//!   is read from, so a track that crosses pixels of different response
//!   sees one mean; the sample's variance is then `mu / g_p + (dark +
//!   read) / g_p^2` (bilinear samples: the weighted sums), of which the
//!   shot-noise part is taken as `(mu + dark) / g_p`: the dark charge's
//!   share is off by a factor `g_p`, within the PRNU (a percent) of a term
//!   that is itself small.
//! - The motion stage reads the raw charges: the response map is a pattern
//!   fixed on the sensor, a few percent of the signal, which the motion
//!   estimators' robust fits treat as noise.

use ndarray::{Array2, ArrayView2};
use rand::rngs::StdRng;
use rand::{RngExt, SeedableRng};
use rand_distr::StandardNormal;

use crate::error::{Error, Result};
use crate::stack::MAX_ELECTRONS;

/// The range of a response map's values: a pixel with a response outside
/// it is dead or hot, not non-uniform, and would make the flat-field
/// correction meaningless.
pub const RESPONSE_RANGE: (f32, f32) = (0.01, 100.0);

/// The per-pixel maps of one sensor, each `(rows, cols)`, either or both
/// absent (see the module docs).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct PixelMaps {
    response: Option<Array2<f32>>,
    dark_offset_e: Option<Array2<f32>>,
}

impl PixelMaps {
    /// No maps: every pixel of unit response and no offset.
    pub fn none() -> Self {
        PixelMaps::default()
    }

    /// Maps from arrays, each checked: finite, a response within
    /// [`RESPONSE_RANGE`], an offset at most [`MAX_ELECTRONS`] in magnitude,
    /// and both of one shape.
    pub fn new(response: Option<Array2<f32>>, dark_offset_e: Option<Array2<f32>>) -> Result<Self> {
        if let (Some(g), Some(o)) = (&response, &dark_offset_e)
            && g.dim() != o.dim()
        {
            return Err(Error::param(
                "pixel_maps",
                format!(
                    "the response map is {:?} and the dark-offset map {:?}; valid: both (rows, cols) of the stack",
                    g.dim(),
                    o.dim()
                ),
            ));
        }
        if let Some(g) = &response {
            let (lo, hi) = RESPONSE_RANGE;
            if let Some((at, v)) = g
                .indexed_iter()
                .find(|(_, v)| !(v.is_finite() && **v >= lo && **v <= hi))
            {
                return Err(Error::param(
                    "pixel_maps.response",
                    format!(
                        "{v} at (row, col) = {at:?}; valid: a relative response from {lo} to {hi} (mean 1)"
                    ),
                ));
            }
        }
        if let Some(o) = &dark_offset_e
            && let Some((at, v)) = o
                .indexed_iter()
                .find(|(_, v)| !(v.is_finite() && f64::from(v.abs()) <= MAX_ELECTRONS))
        {
            return Err(Error::param(
                "pixel_maps.dark_offset_e",
                format!(
                    "{v} at (row, col) = {at:?}; valid: finite electrons, at most {MAX_ELECTRONS:e} in magnitude"
                ),
            ));
        }
        Ok(PixelMaps {
            response,
            dark_offset_e,
        })
    }

    /// Whether there is neither map.
    pub fn is_empty(&self) -> bool {
        self.response.is_none() && self.dark_offset_e.is_none()
    }

    /// The response map (PRNU), mean 1, when known.
    pub fn response(&self) -> Option<ArrayView2<'_, f32>> {
        self.response.as_ref().map(|a| a.view())
    }

    /// The dark-offset map (DSNU), electrons per read, when known.
    pub fn dark_offset_e(&self) -> Option<ArrayView2<'_, f32>> {
        self.dark_offset_e.as_ref().map(|a| a.view())
    }

    /// The `(rows, cols)` of the maps, when there is one.
    pub fn dim(&self) -> Option<(usize, usize)> {
        self.response
            .as_ref()
            .or(self.dark_offset_e.as_ref())
            .map(|a| a.dim())
    }

    /// Pixel `(r, c)`'s response, 1 without a map.
    #[inline]
    pub fn response_at(&self, r: usize, c: usize) -> f64 {
        self.response.as_ref().map_or(1.0, |g| f64::from(g[[r, c]]))
    }

    /// Pixel `(r, c)`'s dark offset, electrons, 0 without a map.
    #[inline]
    pub fn dark_offset_at(&self, r: usize, c: usize) -> f64 {
        self.dark_offset_e
            .as_ref()
            .map_or(0.0, |o| f64::from(o[[r, c]]))
    }
}

/// The fixed-pattern noise the simulator gives its sensor (EMVA 1288's
/// names). [`Default`] is none (the paper's sensor).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct FixedPatternConfig {
    /// PRNU, percent: the spatial standard deviation of the pixels'
    /// response over its mean (0 to [`MAX_PRNU_PCT`]).
    pub prnu_pct: f64,
    /// DSNU, electrons: the spatial standard deviation of the pixels' dark
    /// offset (0 to [`MAX_ELECTRONS`]).
    pub dsnu_e: f64,
    /// Seed of the maps, apart from the noise seed: one sensor (one pair of
    /// maps) for many exposures, as a flat or dark series needs.
    pub seed: u64,
}

/// The largest PRNU the simulator draws, percent: at 10% a response map of
/// Gaussian draws stays positive to 10 standard deviations.
pub const MAX_PRNU_PCT: f64 = 10.0;

impl FixedPatternConfig {
    /// Checks the fields, saying what is valid.
    pub fn validate(&self) -> Result<()> {
        if !(self.prnu_pct.is_finite() && (0.0..=MAX_PRNU_PCT).contains(&self.prnu_pct)) {
            return Err(Error::param(
                "prnu",
                format!("{}; valid: 0 to {MAX_PRNU_PCT} percent", self.prnu_pct),
            ));
        }
        if !(self.dsnu_e.is_finite() && (0.0..=MAX_ELECTRONS).contains(&self.dsnu_e)) {
            return Err(Error::param(
                "dsnu",
                format!("{}; valid: 0 to {MAX_ELECTRONS:e} electrons", self.dsnu_e),
            ));
        }
        Ok(())
    }

    /// Draws the maps of a `rows x cols` sensor: response `1 + PRNU z` and
    /// offset `DSNU z'` with independent standard normal `z, z'` per pixel,
    /// each row from its own generator (so the maps do not depend on the
    /// thread count), stored as f32 (the simulator uses the stored values).
    /// A map whose figure is 0 is absent.
    pub fn draw(&self, rows: usize, cols: usize) -> Result<PixelMaps> {
        self.validate()?;
        let map = |which: u64, scale: f64, base: f64| {
            let mut out = Array2::<f32>::zeros((rows, cols));
            for (r, mut row) in out.rows_mut().into_iter().enumerate() {
                let mut rng = map_stream(self.seed, which, r);
                for v in row.iter_mut() {
                    let z: f64 = rng.sample(StandardNormal);
                    *v = (base + scale * z) as f32;
                }
            }
            out
        };
        let response = (self.prnu_pct > 0.0).then(|| {
            let mut g = map(1, self.prnu_pct / 100.0, 1.0);
            // beyond 10 sigma at 10%: never in practice, but never <= 0
            g.mapv_inplace(|v| v.max(RESPONSE_RANGE.0));
            g
        });
        let offset = (self.dsnu_e > 0.0).then(|| map(2, self.dsnu_e, 0.0));
        PixelMaps::new(response, offset)
    }
}

/// The generator of row `row` of map `which`: SplitMix64 over the seed,
/// apart from the noise streams (whose seeds mix in a capture index).
fn map_stream(seed: u64, which: u64, row: usize) -> StdRng {
    let mix = |z: u64| {
        let z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        let z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    };
    // "FPN" in the top bits keeps these streams off the noise streams'.
    StdRng::seed_from_u64(mix(
        mix(mix(seed ^ 0x4650_4E00_0000_0000) ^ which) ^ row as u64
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The drawn maps have the configured spatial spread (within the
    /// sampling error of 4096 pixels: the sd of a sample sd is sd /
    /// sqrt(2 n) = 1.1% of it; 5 of those), mean 1 and 0, and are the same
    /// for the same seed, different for another.
    #[test]
    fn drawn_maps_have_the_emva_spreads() {
        let cfg = FixedPatternConfig {
            prnu_pct: 2.0,
            dsnu_e: 7.0,
            seed: 5,
        };
        let maps = cfg.draw(64, 64).unwrap();
        let stats = |a: ArrayView2<f32>| {
            let n = a.len() as f64;
            let m = a.iter().map(|&v| f64::from(v)).sum::<f64>() / n;
            let v = a.iter().map(|&v| (f64::from(v) - m).powi(2)).sum::<f64>() / (n - 1.0);
            (m, v.sqrt())
        };
        let tol = 5.0 / (2.0 * 4096.0f64).sqrt();
        let (m, sd) = stats(maps.response().unwrap());
        assert!((sd / 0.02 - 1.0).abs() < tol, "prnu {sd}");
        assert!((m - 1.0).abs() < 5.0 * 0.02 / 64.0, "mean response {m}");
        let (m, sd) = stats(maps.dark_offset_e().unwrap());
        assert!((sd / 7.0 - 1.0).abs() < tol, "dsnu {sd}");
        assert!(m.abs() < 5.0 * 7.0 / 64.0, "mean offset {m}");
        assert_eq!(cfg.draw(64, 64).unwrap(), maps);
        let other = FixedPatternConfig { seed: 6, ..cfg };
        assert_ne!(other.draw(64, 64).unwrap(), maps);
        let none = FixedPatternConfig::default().draw(8, 8).unwrap();
        assert!(none.is_empty());
    }

    #[test]
    fn bad_maps_and_figures_are_refused() {
        let g = Array2::<f32>::from_elem((2, 3), 1.0);
        assert!(PixelMaps::new(Some(g.clone()), Some(Array2::zeros((3, 2)))).is_err());
        let mut bad = g.clone();
        bad[[1, 2]] = 0.0;
        let e = PixelMaps::new(Some(bad), None).unwrap_err().to_string();
        assert!(e.contains("(1, 2)") && e.contains("valid"), "{e}");
        let mut nan = Array2::<f32>::zeros((2, 3));
        nan[[0, 1]] = f32::NAN;
        assert!(PixelMaps::new(None, Some(nan)).is_err());
        for (p, d) in [(-1.0, 0.0), (11.0, 0.0), (f64::NAN, 0.0), (0.0, -1.0)] {
            let c = FixedPatternConfig {
                prnu_pct: p,
                dsnu_e: d,
                seed: 0,
            };
            assert!(c.validate().is_err(), "{p} {d}");
        }
    }
}
