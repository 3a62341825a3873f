//! Colour scenes for the simulator: RGB image files and the built-in colour
//! chart `chart:colour-checker` (no data file).
//!
//! The chart is the 24 patches of the X-Rite ColorChecker (4 rows of 6; the
//! published sRGB values of its patches, BabelColor's averages, decoded to
//! linear light and scaled to 255 levels), each 40x40 pixels in a 4-pixel
//! dark gray frame, textured by the dead-leaves chart (each patch's colour
//! times `0.5 + 0.5 * leaves / 255`), so that motion can be measured
//! everywhere, not only at the patches' edges: 180 x 268 pixels.

use ndarray::Array2;

use crate::error::{Error, Result};
use crate::simulate::Chart;

/// The name of the built-in colour chart (`--scene chart:colour-checker`).
pub const COLOUR_CHART: &str = "colour-checker";

/// The ColorChecker's 24 patches, sRGB 8-bit, row by row (dark skin ...
/// black), BabelColor's average of measured charts.
const PATCHES: [[u8; 3]; 24] = [
    [115, 82, 68],
    [194, 150, 130],
    [98, 122, 157],
    [87, 108, 67],
    [133, 128, 177],
    [103, 189, 170],
    [214, 126, 44],
    [80, 91, 166],
    [193, 90, 99],
    [94, 60, 108],
    [157, 188, 64],
    [224, 163, 46],
    [56, 61, 150],
    [70, 148, 73],
    [175, 54, 60],
    [231, 199, 31],
    [187, 86, 149],
    [8, 133, 161],
    [243, 243, 242],
    [200, 200, 200],
    [160, 160, 160],
    [122, 122, 121],
    [85, 85, 85],
    [52, 52, 52],
];

/// Patch side and frame width, pixels.
const PATCH: usize = 40;
const FRAME: usize = 4;
/// Level of the frame between patches.
const FRAME_LEVEL: f64 = 20.0;

/// The sRGB decoding curve (IEC 61966-2-1) of an encoded value in 0..=1.
fn srgb_decode(v: f64) -> f64 {
    if v <= 0.040_45 {
        v / 12.92
    } else {
        ((v + 0.055) / 1.055).powf(2.4)
    }
}

/// The colour chart (see the module docs): R, G, B in linear levels.
pub fn colour_checker() -> [Array2<f64>; 3] {
    let (rows, cols) = (4 * (PATCH + FRAME) + FRAME, 6 * (PATCH + FRAME) + FRAME);
    let leaves = Chart::DeadLeaves.render();
    let (lr, lc) = leaves.dim();
    std::array::from_fn(|ch| {
        Array2::from_shape_fn((rows, cols), |(r, c)| {
            let (pr, pc) = (r.saturating_sub(FRAME), c.saturating_sub(FRAME));
            let (i, j) = (pr / (PATCH + FRAME), pc / (PATCH + FRAME));
            let inside = r >= FRAME
                && c >= FRAME
                && pr % (PATCH + FRAME) < PATCH
                && pc % (PATCH + FRAME) < PATCH
                && i < 4
                && j < 6;
            if !inside {
                return FRAME_LEVEL;
            }
            let level = 255.0 * srgb_decode(f64::from(PATCHES[6 * i + j][ch]) / 255.0);
            level * (0.5 + 0.5 * leaves[[r % lr, c % lc]] / 255.0)
        })
    })
}

/// Loads a colour scene: `chart:colour-checker`, any other `chart:NAME` (a
/// gray chart, the same in every channel), or an image file (PNG, JPEG or
/// TIFF, 8- or 16-bit; RGB channels as they are, gray replicated, 16-bit
/// divided by 257: [`crate::simulate::scene::load_image_rgb`]). Levels are
/// the file's values, as the monochrome simulator takes them.
pub fn load_scene_rgb(spec: &str) -> Result<[Array2<f64>; 3]> {
    if let Some(name) = spec.strip_prefix("chart:") {
        if name == COLOUR_CHART {
            return Ok(colour_checker());
        }
        let chart: Chart = name.parse().map_err(|_| Error::Unknown {
            what: "chart",
            name: name.to_string(),
            valid: format!("{COLOUR_CHART}, {}", Chart::valid_names()),
        })?;
        let g = chart.render();
        return Ok([g.clone(), g.clone(), g]);
    }
    crate::simulate::scene::load_image_rgb(std::path::Path::new(spec))
}
