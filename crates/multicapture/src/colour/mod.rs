//! Colour: stacks from a sensor under a Bayer colour filter array (issue 20,
//! part 4; past the paper, whose sensor is monochrome).
//!
//! A mosaic stack's sidecar names its CFA ([`Cfa`]); each pixel measures one
//! channel. The reconstruction ([`reconstruct_colour`]) runs in four stages:
//!
//! 1. **Motion from a luminance the mosaic supports** ([`bin`]): every 2x2
//!    block of a Bayer mosaic holds one R, two G and one B pixel, so the sum
//!    of a block is the same weighted luminance (`R + 2G + B` through the
//!    channels' quantum efficiencies) wherever the block sits, and a sum of
//!    Poisson charges is Poisson: a stack like any other (read noise `2
//!    sigma`). On the mosaic itself the fixed colour pattern, which does not
//!    move with the scene, would pull every match towards zero motion. The
//!    motion stage runs on the sum of the block at *every* pixel
//!    ([`LuminanceGrid::Box`], full resolution), not on disjoint blocks
//!    ([`LuminanceGrid::Binned`], half resolution, whose field is
//!    interpolated and doubled): measured on the paper's motion (whole-pixel
//!    steps, 4 px over 16 captures, `docs/colour.md`), the binned field
//!    follows the average velocity (0.31 px rms off at the last capture: its
//!    whole-pixel stage settles half-resolution pixels, and the steps are
//!    half of one) and the box field is exact, 1-3 dB better per channel.
//!    The box sums of neighbouring pixels share reads, so their noise is
//!    correlated, which the motion stage's noise model does not know (it
//!    makes its tests less strict than they say); the estimators never see
//!    the luminance, only the motion.
//! 2. **Each channel from its own samples along the track** ([`mask`]): the
//!    track of the point seen at pixel `p` reads, at capture `k`, the pixel
//!    nearest to its position, which may be of another colour. For channel
//!    `c` the track keeps only the captures whose pixel measures `c`
//!    (the others' displacement becomes NaN: not used). The pixel's own
//!    channel goes through the full estimator (with auto motion the
//!    fallback of [`crate::estimate::fallback`], whose per-pixel candidates
//!    are the pixel's own ramps, all of its own colour; its neighbourhood
//!    terms that read the image's spatial structure step over two pixels, to
//!    the nearest pixel of the same colour); the two other channels come
//!    from the same tracks ([`crate::estimate::tracked`]) where the track
//!    visits pixels of that colour, and are trusted only where the fallback
//!    kept the track for the pixel's own channel.
//! 3. **Demosaic on the estimates** ([`demosaic`]): every channel a pixel's
//!    track did not measure is the bilinear interpolation of the own-channel
//!    estimates of its neighbours of that colour (edge neighbours weight 2,
//!    diagonal ones 1, as bilinear demosaicking weighs them on a Bayer
//!    grid); where the track did measure it, the two are combined by inverse
//!    variance. Bilinear, not Malvar-He-Cutler: it is a positive-weight
//!    average of independent estimates, so its variance is exactly
//!    `sum w_i^2 var_i`, and it does not mix channels, so a channel's error
//!    never leaks into another; Malvar-He-Cutler's cross-channel Laplacian
//!    correction sharpens edges but amplifies the (here large) per-pixel
//!    noise and makes each channel depend on the others' errors.
//! 4. **Output**: linear camera RGB at full resolution in DV at the full
//!    exposure, `(rows, cols, 3)`, with its per-channel variance
//!    ([`image`]: EXR and TIFF with three channels, `.npy` `(rows, cols, 3)`,
//!    an sRGB preview PNG).
//!
//! The variance at an interpolated channel is the propagated noise only: the
//! interpolation error (the scene's variation between a pixel and its
//! neighbours) is not in it. [`ColourReconstruction::source`] says which
//! channels were measured and which interpolated, and [`metrics`] scores
//! both.
//!
//! The per-pixel estimators (`first`, `last`, `liu`, `blue --motion none`)
//! give one channel per pixel, demosaicked the same way. The paper's
//! estimator has no colour version (its tracks ignore the pattern).

pub mod bin;
pub mod chart;
pub mod demosaic;
pub mod image;
pub mod mask;
pub mod metrics;
mod reconstruct;
#[cfg(test)]
mod tests;

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};

pub use reconstruct::{
    ColourReconstruction, LuminanceGrid, reconstruct_colour, reconstruct_colour_on,
};

/// Channel indices: red, green, blue.
pub const CHANNELS: [&str; 3] = ["R", "G", "B"];

/// The default quantum efficiencies of `simulate --cfa` (electrons per
/// photon, R, G, B): green at the paper's monochrome 0.25, red and blue
/// lower, in about the ratio of the peak QE of Bayer CMOS sensors' red and
/// blue filters to their green (0.8 and 0.7).
pub const DEFAULT_QE_RGB: [f64; 3] = [0.20, 0.25, 0.175];

/// A Bayer colour filter array, named by its top-left 2x2 block read row by
/// row (`RGGB`: R at (0, 0), G at (0, 1) and (1, 0), B at (1, 1)).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum Cfa {
    /// R G / G B.
    #[serde(rename = "RGGB")]
    Rggb,
    /// B G / G R.
    #[serde(rename = "BGGR")]
    Bggr,
    /// G R / B G.
    #[serde(rename = "GRBG")]
    Grbg,
    /// G B / R G.
    #[serde(rename = "GBRG")]
    Gbrg,
}

impl Cfa {
    /// Every pattern.
    pub const ALL: [Cfa; 4] = [Cfa::Rggb, Cfa::Bggr, Cfa::Grbg, Cfa::Gbrg];

    /// The name (`RGGB`, ...).
    pub fn name(self) -> &'static str {
        match self {
            Cfa::Rggb => "RGGB",
            Cfa::Bggr => "BGGR",
            Cfa::Grbg => "GRBG",
            Cfa::Gbrg => "GBRG",
        }
    }

    /// The channels of the top-left 2x2 block, row by row (0 R, 1 G, 2 B).
    fn block(self) -> [usize; 4] {
        match self {
            Cfa::Rggb => [0, 1, 1, 2],
            Cfa::Bggr => [2, 1, 1, 0],
            Cfa::Grbg => [1, 0, 2, 1],
            Cfa::Gbrg => [1, 2, 0, 1],
        }
    }

    /// The channel (0 R, 1 G, 2 B) that pixel `(r, c)` measures.
    #[inline]
    pub fn channel(self, r: usize, c: usize) -> usize {
        self.block()[2 * (r % 2) + c % 2]
    }

    /// [`Cfa::channel`] for any integer position (the pattern repeats
    /// beyond the sensor's edges).
    #[inline]
    pub fn channel_at(self, r: i64, c: i64) -> usize {
        self.channel(r.rem_euclid(2) as usize, c.rem_euclid(2) as usize)
    }
}

impl fmt::Display for Cfa {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Cfa {
    type Err = Error;

    fn from_str(s: &str) -> Result<Self> {
        Cfa::ALL
            .into_iter()
            .find(|c| c.name().eq_ignore_ascii_case(s))
            .ok_or_else(|| Error::Unknown {
                what: "colour filter array",
                name: s.to_string(),
                valid: "RGGB, BGGR, GRBG, GBRG".to_string(),
            })
    }
}

/// A colour stack's truth (the sidecar's `truth.colour`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ColourTruth {
    /// File name (relative to the sidecar) of the RGB truth: f32 `(rows,
    /// cols, 3)`, the scene in levels at the first capture's position
    /// (`NAME.truth_rgb.npy`).
    pub image: String,
    /// Mean photo-electrons per level per pixel per capture of each channel
    /// (R, G, B): `photons_per_level * qe` of that channel.
    pub electrons_per_level_per_capture: [f64; 3],
}
