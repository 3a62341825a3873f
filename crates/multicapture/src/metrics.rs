//! Image-quality metrics against ground truth (the paper's section III and
//! its Table 1; DESIGN.md section 2 "metrics" and section 5).
//!
//! - [`paper_std`]: the paper's Table 1 figure, the sample standard deviation
//!   of `image - truth` over all pixels, with the image in DV and the truth in
//!   scene levels, exactly as the paper (and its MATLAB code, `std(im(:) -
//!   truth(:))`) computes it. It mixes units on purpose: with the paper's
//!   automatic-gain 8-bit ADC one DV is close to one scene level, and the
//!   figure is only comparable with the paper's when computed the same way.
//! - [`rmse`], [`psnr_db`] and [`ssim`] compare images in the *same* units;
//!   [`evaluate`] first converts the output image to scene levels with
//!   [`to_scene_levels`] and uses a peak of 255 levels.
//!
//! Every function checks shapes and finiteness and returns a typed error
//! rather than a meaningless number.
//!
//! # PSNR of identical images
//!
//! Identical images have MSE 0 and PSNR `+inf`. JSON has no infinity, so
//! [`ImageMetrics`] serializes an infinite `psnr_db` as `null`, and reads
//! `null` back as `+inf`.

use ndarray::{Array2, ArrayView2, Zip};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::stack::StackMeta;

/// Peak value for PSNR and SSIM in scene levels (8-bit scenes).
pub const PEAK_LEVELS: f64 = 255.0;

/// Side of the SSIM window (Wang et al. 2004).
pub const SSIM_WINDOW: usize = 11;
/// Standard deviation of the SSIM window's Gaussian, pixels.
pub const SSIM_SIGMA: f64 = 1.5;
/// SSIM constant `K1` (`C1 = (K1 L)^2`).
pub const SSIM_K1: f64 = 0.01;
/// SSIM constant `K2` (`C2 = (K2 L)^2`).
pub const SSIM_K2: f64 = 0.03;

/// The metrics of one image against the truth (see [`evaluate`]).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ImageMetrics {
    /// The paper's Table 1 figure ([`paper_std`]): image in DV, truth in levels.
    pub paper_std: f64,
    /// Root-mean-square error, scene levels.
    pub rmse: f64,
    /// Peak signal-to-noise ratio for a peak of 255 levels, dB; `+inf` (JSON
    /// `null`) for a perfect image.
    #[serde(with = "inf_as_null")]
    pub psnr_db: f64,
    /// Mean SSIM ([`ssim`]) in scene levels, peak 255.
    pub ssim: f64,
}

/// Serializes a non-finite `f64` as `null` and reads `null` as `+inf`.
pub(crate) mod inf_as_null {
    use serde::{Deserialize, Deserializer, Serializer};

    pub fn serialize<S: Serializer>(v: &f64, s: S) -> Result<S::Ok, S::Error> {
        if v.is_finite() {
            s.serialize_f64(*v)
        } else {
            s.serialize_none()
        }
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
        Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::INFINITY))
    }
}

fn check_pair(a: &ArrayView2<f32>, b: &ArrayView2<f32>, a_name: &str, b_name: &str) -> Result<()> {
    if a.dim() != b.dim() {
        return Err(Error::param(
            "image",
            format!(
                "{a_name} is {}x{} but {b_name} is {}x{}; they must be the same size",
                a.nrows(),
                a.ncols(),
                b.nrows(),
                b.ncols()
            ),
        ));
    }
    for (x, name) in [(a, a_name), (b, b_name)] {
        if let Some(((r, c), v)) = x.indexed_iter().find(|(_, v)| !v.is_finite()) {
            return Err(Error::param(
                "image",
                format!(
                    "{name} has value {v} at (row, col) = ({r}, {c}); every value must be finite"
                ),
            ));
        }
    }
    Ok(())
}

fn check_peak(peak: f64) -> Result<()> {
    if peak.is_finite() && peak > 0.0 {
        Ok(())
    } else {
        Err(Error::param(
            "peak",
            format!("{peak} (must be a positive value in the images' units, e.g. 255)"),
        ))
    }
}

/// The paper's Table 1 figure: the sample standard deviation (`N - 1`
/// normalisation, like MATLAB's `std`) of `image - truth` over all pixels.
/// `image` is in DV and `truth` in scene levels, mixed as the paper does (see
/// the module docs). Computed in f64 with a two-pass mean.
///
/// Errors when the shapes differ, a value is not finite, or there are fewer
/// than 2 pixels.
pub fn paper_std(image: ArrayView2<f32>, truth: ArrayView2<f32>) -> Result<f64> {
    check_pair(&image, &truth, "image", "truth")?;
    let n = image.len();
    if n < 2 {
        return Err(Error::param(
            "image",
            format!("{n} pixel(s): the standard deviation needs at least 2"),
        ));
    }
    let diff = |a: &f32, b: &f32| f64::from(*a) - f64::from(*b);
    let mut sum = 0.0;
    Zip::from(&image)
        .and(&truth)
        .for_each(|a, b| sum += diff(a, b));
    let mean = sum / n as f64;
    let mut ss = 0.0;
    Zip::from(&image).and(&truth).for_each(|a, b| {
        let d = diff(a, b) - mean;
        ss += d * d;
    });
    Ok((ss / (n - 1) as f64).sqrt())
}

/// Converts an output image (DV at the full exposure `N * tau` with
/// conversion gain `gain_e_per_dv`) to scene levels:
/// `image_dv * gain_e_per_dv / (electrons_per_level_per_capture * N)`.
///
/// The parameters come from a validated sidecar (positive gain and electrons
/// per level); `captures` is `N`. With `captures == 0` the result is
/// infinite; [`evaluate`] checks.
pub fn to_scene_levels(
    image_dv: ArrayView2<f32>,
    gain_e_per_dv: f64,
    electrons_per_level_per_capture: f64,
    captures: usize,
) -> Array2<f32> {
    let scale = gain_e_per_dv / (electrons_per_level_per_capture * captures as f64);
    image_dv.mapv(|v| (f64::from(v) * scale) as f32)
}

fn mse(a: &ArrayView2<f32>, b: &ArrayView2<f32>) -> f64 {
    let mut ss = 0.0;
    Zip::from(a).and(b).for_each(|x, y| {
        let d = f64::from(*x) - f64::from(*y);
        ss += d * d;
    });
    ss / a.len() as f64
}

/// Root-mean-square difference `sqrt(mean((a - b)^2))`, in the images' units.
/// Errors on different shapes, empty images or non-finite values.
pub fn rmse(a: ArrayView2<f32>, b: ArrayView2<f32>) -> Result<f64> {
    check_pair(&a, &b, "image", "reference")?;
    if a.is_empty() {
        return Err(Error::param("image", "the images are empty"));
    }
    Ok(mse(&a, &b).sqrt())
}

/// PSNR for a known MSE: `10 log10(peak^2 / mse)` dB; `+inf` when `mse == 0`.
pub fn psnr_from_mse(mse: f64, peak: f64) -> f64 {
    if mse == 0.0 {
        f64::INFINITY
    } else {
        10.0 * (peak * peak / mse).log10()
    }
}

/// Peak signal-to-noise ratio `10 log10(peak^2 / MSE)` in dB (the paper's
/// scenes are 8-bit: peak 255). `+inf` for identical images.
pub fn psnr_db(a: ArrayView2<f32>, b: ArrayView2<f32>, peak: f64) -> Result<f64> {
    check_peak(peak)?;
    let r = rmse(a, b)?;
    Ok(psnr_from_mse(r * r, peak))
}

/// The normalized 1-D Gaussian of the SSIM window (its outer product with
/// itself is the 2-D window, which then also sums to 1, like MATLAB's
/// `fspecial('gaussian', 11, 1.5)`).
pub fn ssim_gaussian() -> [f64; SSIM_WINDOW] {
    let mut g = [0.0; SSIM_WINDOW];
    let c = (SSIM_WINDOW / 2) as f64;
    for (i, w) in g.iter_mut().enumerate() {
        let x = i as f64 - c;
        *w = (-x * x / (2.0 * SSIM_SIGMA * SSIM_SIGMA)).exp();
    }
    let s: f64 = g.iter().sum();
    g.iter_mut().for_each(|w| *w /= s);
    g
}

/// Mean structural similarity (Wang, Bovik, Sheikh, Simoncelli 2004, "Image
/// quality assessment: from error visibility to structural similarity"):
///
/// `SSIM = (2 mu_a mu_b + C1)(2 s_ab + C2) / ((mu_a^2 + mu_b^2 + C1)(s_a^2 + s_b^2 + C2))`
///
/// with local means, variances and covariance weighted by an 11x11 Gaussian
/// window of sigma 1.5 (sum 1; variances as `E[x^2] - mu^2`), `C1 = (0.01 L)^2`,
/// `C2 = (0.03 L)^2`, `L = peak` (255 for 8-bit scenes). The mean is over the
/// "valid" region, the `(rows - 10) x (cols - 10)` window positions that lie
/// fully inside the image (the reference implementation's `filter2(...,
/// 'valid')`); no downsampling. Rows run in parallel, and the row sums are
/// added in order, so the result does not depend on the thread count.
///
/// Errors on different shapes, non-finite values, a bad peak, or images
/// smaller than 11x11.
pub fn ssim(a: ArrayView2<f32>, b: ArrayView2<f32>, peak: f64) -> Result<f64> {
    check_pair(&a, &b, "image", "reference")?;
    check_peak(peak)?;
    let (rows, cols) = a.dim();
    if rows < SSIM_WINDOW || cols < SSIM_WINDOW {
        return Err(Error::param(
            "image",
            format!(
                "{rows}x{cols}: SSIM needs at least {SSIM_WINDOW}x{SSIM_WINDOW} pixels (its window size)"
            ),
        ));
    }
    let g = ssim_gaussian();
    let c1 = (SSIM_K1 * peak).powi(2);
    let c2 = (SSIM_K2 * peak).powi(2);
    let (out_rows, out_cols) = (rows - SSIM_WINDOW + 1, cols - SSIM_WINDOW + 1);
    let row_sums: Vec<f64> = (0..out_rows)
        .into_par_iter()
        .map_init(
            || vec![[0.0f64; 5]; cols],
            |vert, r| {
                // Vertical pass: per column, the window-weighted sums of
                // a, b, a^2, b^2, a*b over rows r .. r + 10.
                for (c, v) in vert.iter_mut().enumerate() {
                    let mut s = [0.0; 5];
                    for (i, w) in g.iter().enumerate() {
                        let x = f64::from(a[[r + i, c]]);
                        let y = f64::from(b[[r + i, c]]);
                        s[0] += w * x;
                        s[1] += w * y;
                        s[2] += w * x * x;
                        s[3] += w * y * y;
                        s[4] += w * x * y;
                    }
                    *v = s;
                }
                // Horizontal pass and the SSIM of each window position.
                let mut row_sum = 0.0;
                for c in 0..out_cols {
                    let mut s = [0.0; 5];
                    for (j, w) in g.iter().enumerate() {
                        let v = &vert[c + j];
                        for k in 0..5 {
                            s[k] += w * v[k];
                        }
                    }
                    row_sum += ssim_of_moments(s, c1, c2);
                }
                row_sum
            },
        )
        .collect();
    let total: f64 = row_sums.iter().sum();
    Ok(total / (out_rows * out_cols) as f64)
}

/// SSIM of one window from its weighted moments `[E a, E b, E a^2, E b^2, E ab]`.
fn ssim_of_moments(m: [f64; 5], c1: f64, c2: f64) -> f64 {
    let (mu_a, mu_b) = (m[0], m[1]);
    let var_a = m[2] - mu_a * mu_a;
    let var_b = m[3] - mu_b * mu_b;
    let cov = m[4] - mu_a * mu_b;
    ((2.0 * mu_a * mu_b + c1) * (2.0 * cov + c2))
        / ((mu_a * mu_a + mu_b * mu_b + c1) * (var_a + var_b + c2))
}

/// All metrics of an output image against the simulator's truth.
///
/// `image_dv` is the estimate in DV at the full exposure of `captures` (N)
/// captures; `truth_levels` the truth image in scene levels; `meta` the
/// stack's sidecar, which must have a `truth` section (for
/// `electrons_per_level_per_capture`). `paper_std` is computed on the raw
/// `image_dv` as the paper does; `rmse`, `psnr_db` and `ssim` on the image
/// converted to scene levels ([`to_scene_levels`]) with peak 255.
pub fn evaluate(
    image_dv: ArrayView2<f32>,
    truth_levels: ArrayView2<f32>,
    meta: &StackMeta,
    captures: usize,
) -> Result<ImageMetrics> {
    let truth = meta.truth.as_ref().ok_or_else(|| {
        Error::param(
            "truth",
            "the stack's sidecar has no truth section; metrics need a simulated stack (or a sidecar with truth)",
        )
    })?;
    if captures == 0 {
        return Err(Error::param("captures", "0 (must be at least 1)"));
    }
    meta.validate()?;
    let paper = paper_std(image_dv, truth_levels)?;
    let levels = to_scene_levels(
        image_dv,
        meta.gain_e_per_dv,
        truth.electrons_per_level_per_capture,
        captures,
    );
    let r = rmse(levels.view(), truth_levels)?;
    Ok(ImageMetrics {
        paper_std: paper,
        rmse: r,
        psnr_db: psnr_from_mse(r * r, PEAK_LEVELS),
        ssim: ssim(levels.view(), truth_levels, PEAK_LEVELS)?,
    })
}

/// The spread of the standardized errors `z = (image - truth) / sigma` of an
/// estimate with its variance: an honest variance gives `std` 1.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ZStats {
    /// Mean of `z`.
    pub mean: f64,
    /// Sample standard deviation of `z`.
    pub std: f64,
    /// Pixels used (finite, positive variance, inside the margin).
    pub count: usize,
}

/// [`ZStats`] of `image_dv` (DV at the full exposure of `captures`
/// captures) with variance `variance_dv2` against `truth_levels`, the truth
/// in DV being `truth * electrons_per_level_per_capture * N /
/// gain_e_per_dv` (the truth section's gain where it has one, else the
/// sidecar's: a stack whose gain was calibrated is scored against the true
/// one). Pixels within `margin` of the border and pixels without a finite
/// positive variance are left out. An error when no pixel is left or the
/// sidecar has no truth.
pub fn standardized_errors(
    image_dv: ArrayView2<f32>,
    variance_dv2: ArrayView2<f32>,
    truth_levels: ArrayView2<f32>,
    meta: &StackMeta,
    captures: usize,
    margin: usize,
) -> Result<ZStats> {
    let truth = meta
        .truth
        .as_ref()
        .ok_or_else(|| Error::param("truth", "the stack's sidecar has no truth section"))?;
    check_pair(&image_dv, &truth_levels, "image", "truth")?;
    check_pair(&variance_dv2, &truth_levels, "variance", "truth")?;
    let gain = truth.gain_e_per_dv.unwrap_or(meta.gain_e_per_dv);
    let scale = truth.electrons_per_level_per_capture * captures as f64 / gain;
    let (rows, cols) = image_dv.dim();
    let (mut n, mut sum, mut sum2) = (0usize, 0.0, 0.0);
    for r in margin..rows.saturating_sub(margin) {
        for c in margin..cols.saturating_sub(margin) {
            let v = f64::from(variance_dv2[[r, c]]);
            if !(v.is_finite() && v > 0.0) {
                continue;
            }
            let z =
                (f64::from(image_dv[[r, c]]) - f64::from(truth_levels[[r, c]]) * scale) / v.sqrt();
            n += 1;
            sum += z;
            sum2 += z * z;
        }
    }
    if n < 2 {
        return Err(Error::param(
            "variance",
            format!("{n} pixels with a finite positive variance inside the margin; need 2"),
        ));
    }
    let mean = sum / n as f64;
    let var = (sum2 - n as f64 * mean * mean) / (n - 1) as f64;
    Ok(ZStats {
        mean,
        std: var.max(0.0).sqrt(),
        count: n,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::stack::{MotionTruth, ReadMode, Truth};
    use ndarray::{Array2, array};
    use rand::SeedableRng;
    use rand::rngs::StdRng;
    use rand_distr::{Distribution, Normal, Uniform};

    fn random_image(rows: usize, cols: usize, seed: u64) -> Array2<f32> {
        let mut rng = StdRng::seed_from_u64(seed);
        let u = Uniform::new(0.0f32, 255.0).unwrap();
        Array2::from_shape_fn((rows, cols), |_| u.sample(&mut rng))
    }

    /// Direct SSIM: for every valid window position, the 2-D weighted
    /// moments by a double loop over the 11x11 window.
    fn ssim_direct(a: &Array2<f32>, b: &Array2<f32>, peak: f64) -> f64 {
        let g = ssim_gaussian();
        let (c1, c2) = ((0.01 * peak).powi(2), (0.03 * peak).powi(2));
        let (rows, cols) = a.dim();
        let mut total = 0.0;
        let mut count = 0usize;
        for r in 0..=rows - 11 {
            for c in 0..=cols - 11 {
                let (mut ma, mut mb) = (0.0, 0.0);
                for i in 0..11 {
                    for j in 0..11 {
                        let w = g[i] * g[j];
                        ma += w * f64::from(a[[r + i, c + j]]);
                        mb += w * f64::from(b[[r + i, c + j]]);
                    }
                }
                let (mut va, mut vb, mut cab) = (0.0, 0.0, 0.0);
                for i in 0..11 {
                    for j in 0..11 {
                        let w = g[i] * g[j];
                        let da = f64::from(a[[r + i, c + j]]) - ma;
                        let db = f64::from(b[[r + i, c + j]]) - mb;
                        va += w * da * da;
                        vb += w * db * db;
                        cab += w * da * db;
                    }
                }
                total += ((2.0 * ma * mb + c1) * (2.0 * cab + c2))
                    / ((ma * ma + mb * mb + c1) * (va + vb + c2));
                count += 1;
            }
        }
        total / count as f64
    }

    #[test]
    fn identical_images() {
        let a = random_image(20, 23, 1);
        assert_eq!(rmse(a.view(), a.view()).unwrap(), 0.0);
        assert_eq!(psnr_db(a.view(), a.view(), 255.0).unwrap(), f64::INFINITY);
        assert!((ssim(a.view(), a.view(), 255.0).unwrap() - 1.0).abs() < 1e-12);
        assert_eq!(paper_std(a.view(), a.view()).unwrap(), 0.0);
    }

    #[test]
    fn psnr_of_a_known_mse() {
        // Differences of +-5 in a checkerboard: MSE exactly 25.
        let a = Array2::<f32>::from_elem((16, 16), 100.0);
        let b = Array2::from_shape_fn(
            (16, 16),
            |(r, c)| if (r + c) % 2 == 0 { 105.0 } else { 95.0 },
        );
        assert!((rmse(a.view(), b.view()).unwrap() - 5.0).abs() < 1e-12);
        let want = 10.0 * (255.0f64 * 255.0 / 25.0).log10();
        let got = psnr_db(a.view(), b.view(), 255.0).unwrap();
        assert!((got - want).abs() < 1e-12, "{got} vs {want}");
        assert!((want - 34.151_403_521_958_73).abs() < 1e-9);
        assert!(psnr_db(a.view(), b.view(), 0.0).is_err());
    }

    #[test]
    fn paper_std_by_hand() {
        let image = array![[1.0f32, 2.0], [3.0, 4.0]];
        let truth = Array2::<f32>::zeros((2, 2));
        // Differences 1, 2, 3, 4: mean 2.5, squared deviations sum 5, / (4 - 1).
        let want = (5.0f64 / 3.0).sqrt();
        assert!((paper_std(image.view(), truth.view()).unwrap() - want).abs() < 1e-15);
        // A constant offset does not change it (it is a std, not an RMSE).
        let shifted = image.mapv(|v| v + 40.0);
        assert!((paper_std(shifted.view(), truth.view()).unwrap() - want).abs() < 1e-12);
        assert!(paper_std(array![[1.0f32]].view(), array![[0.0f32]].view()).is_err());
    }

    #[test]
    fn ssim_matches_direct_double_loop() {
        let a = random_image(31, 37, 2);
        let offset = a.mapv(|v| v + 10.0);
        let mut rng = StdRng::seed_from_u64(3);
        let n = Normal::new(0.0f32, 20.0).unwrap();
        let noisy = a.mapv(|v| v + n.sample(&mut rng));
        let smooth = Array2::from_shape_fn((31, 37), |(r, c)| (r * 5 + c * 3) as f32);
        for (b, what) in [(&offset, "offset"), (&noisy, "noise"), (&smooth, "smooth")] {
            let fast = ssim(a.view(), b.view(), 255.0).unwrap();
            let direct = ssim_direct(&a, b, 255.0);
            assert!((fast - direct).abs() < 1e-10, "{what}: {fast} vs {direct}");
            assert!(fast < 1.0, "{what}: {fast}");
        }
    }

    #[test]
    fn ssim_of_constant_images_has_closed_form() {
        // Zero variances: SSIM = (2 x y + C1) / (x^2 + y^2 + C1) everywhere.
        let a = Array2::<f32>::from_elem((12, 15), 100.0);
        let b = Array2::<f32>::from_elem((12, 15), 120.0);
        let c1 = (0.01f64 * 255.0).powi(2);
        let want = (2.0 * 100.0 * 120.0 + c1) / (100.0f64 * 100.0 + 120.0 * 120.0 + c1);
        let got = ssim(a.view(), b.view(), 255.0).unwrap();
        assert!((got - want).abs() < 1e-9, "{got} vs {want}");
    }

    #[test]
    fn bad_inputs_are_errors() {
        let a = Array2::<f32>::zeros((12, 12));
        let b = Array2::<f32>::zeros((12, 13));
        assert!(matches!(
            rmse(a.view(), b.view()),
            Err(Error::InvalidParameter { .. })
        ));
        assert!(psnr_db(a.view(), b.view(), 255.0).is_err());
        assert!(ssim(a.view(), b.view(), 255.0).is_err());
        let e = paper_std(a.view(), b.view()).unwrap_err();
        assert!(
            e.to_string().contains("12x12") && e.to_string().contains("12x13"),
            "{e}"
        );
        let small = Array2::<f32>::zeros((10, 30));
        let e = ssim(small.view(), small.view(), 255.0).unwrap_err();
        assert!(e.to_string().contains("11x11"), "{e}");
        let mut nan = a.clone();
        nan[[3, 4]] = f32::NAN;
        let e = rmse(nan.view(), a.view()).unwrap_err();
        assert!(e.to_string().contains("(3, 4)"), "{e}");
        assert!(ssim(a.view(), a.view(), f64::NAN).is_err());
    }

    #[test]
    fn rmse_and_std_of_gaussian_noise_match_sigma() {
        // n iid N(0, s^2) differences: the mean of squares has mean s^2 and
        // standard deviation s^2 sqrt(2 / n); the sample variance (N - 1) has
        // the same to first order. 5 of those sigmas is the tolerance on
        // rmse^2 and paper_std^2 (about 5 * 0.0063 = 3.2 % for n = 50 000).
        let (rows, cols, s) = (200usize, 250usize, 7.0f64);
        let n = (rows * cols) as f64;
        let truth = random_image(rows, cols, 4);
        let mut rng = StdRng::seed_from_u64(5);
        let normal = Normal::new(0.0f64, s).unwrap();
        let image = truth.mapv(|v| (f64::from(v) + normal.sample(&mut rng)) as f32);
        let tol = 5.0 * s * s * (2.0 / n).sqrt();
        let r = rmse(image.view(), truth.view()).unwrap();
        assert!((r * r - s * s).abs() < tol, "rmse^2 {} vs {}", r * r, s * s);
        let p = paper_std(image.view(), truth.view()).unwrap();
        assert!((p * p - s * s).abs() < tol, "std^2 {} vs {}", p * p, s * s);
        // PSNR follows from the same MSE.
        let psnr = psnr_db(image.view(), truth.view(), 255.0).unwrap();
        assert!((psnr - psnr_from_mse(r * r, 255.0)).abs() < 1e-12);
    }

    fn meta_with_truth(epl: f64, gain: f64) -> StackMeta {
        let mut m = StackMeta::electrons(ReadMode::Nondestructive, 0.01, 60.0);
        m.gain_e_per_dv = gain;
        m.truth = Some(Truth {
            image: "x.truth.npy".into(),
            electrons_per_level_per_capture: epl,
            motion: MotionTruth::Global {
                positions: vec![[0.0, 0.0]; 16],
            },
            border_px: None,
            gain_e_per_dv: None,
            read_noise_e: None,
            colour: None,
        });
        m
    }

    #[test]
    fn evaluate_converts_to_levels_and_checks_inputs() {
        let truth = random_image(24, 20, 6);
        let (epl, gain, n) = (7.5, 113.66, 16usize);
        // An image in DV that is exactly the truth in levels.
        let image_dv = truth.mapv(|v| (f64::from(v) * epl * n as f64 / gain) as f32);
        let m = evaluate(
            image_dv.view(),
            truth.view(),
            &meta_with_truth(epl, gain),
            n,
        )
        .unwrap();
        assert!(m.rmse < 1e-3, "{m:?}");
        assert!(m.psnr_db > 100.0, "{m:?}");
        assert!((m.ssim - 1.0).abs() < 1e-9, "{m:?}");
        // paper_std uses the raw DV image: here std(truth * (epl n / gain - 1)).
        let want = paper_std(image_dv.view(), truth.view()).unwrap();
        assert_eq!(m.paper_std, want);
        assert!(m.paper_std > 1.0);

        let no_truth = StackMeta::electrons(ReadMode::Nondestructive, 0.01, 60.0);
        let e = evaluate(image_dv.view(), truth.view(), &no_truth, n).unwrap_err();
        assert!(e.to_string().contains("truth"), "{e}");
        let wrong = Array2::<f32>::zeros((24, 21));
        assert!(evaluate(wrong.view(), truth.view(), &meta_with_truth(epl, gain), n).is_err());
        assert!(
            evaluate(
                image_dv.view(),
                truth.view(),
                &meta_with_truth(epl, gain),
                0
            )
            .is_err()
        );
    }

    #[test]
    fn scene_level_conversion() {
        let img = array![[160.0f32, 0.0], [32.0, 8.0]];
        // gain 2 e-/DV, 5 e- per level per capture, 16 captures: level = dv * 2 / 80.
        let l = to_scene_levels(img.view(), 2.0, 5.0, 16);
        assert_eq!(l, array![[4.0f32, 0.0], [0.8, 0.2]]);
    }

    #[test]
    fn json_keys_and_infinite_psnr() {
        let m = ImageMetrics {
            paper_std: 1.5,
            rmse: 0.0,
            psnr_db: f64::INFINITY,
            ssim: 1.0,
        };
        let j = serde_json::to_string(&m).unwrap();
        assert_eq!(
            j,
            r#"{"paper_std":1.5,"rmse":0.0,"psnr_db":null,"ssim":1.0}"#
        );
        let back: ImageMetrics = serde_json::from_str(&j).unwrap();
        assert_eq!(back, m);
        let finite = ImageMetrics {
            psnr_db: 31.25,
            ..m
        };
        let back: ImageMetrics =
            serde_json::from_str(&serde_json::to_string(&finite).unwrap()).unwrap();
        assert_eq!(back, finite);
    }

    /// The Table-1 figures of the reference runs of the paper's own code
    /// (`params.txt`: std10, std160, stdEst, stdPerf) from its output images.
    #[test]
    #[ignore = "needs ../shared/reference"]
    fn paper_std_reproduces_reference_runs() {
        let root = crate::shared_data::path("reference");
        for run in ["cameraman_seed1", "checker_noisefree"] {
            let dir = root.join(run);
            let params = std::fs::read_to_string(dir.join("params.txt")).unwrap();
            let param = |key: &str| -> f64 {
                params
                    .lines()
                    .find_map(|l| l.strip_prefix(key)?.strip_prefix(' ')?.trim().parse().ok())
                    .unwrap()
            };
            let read = |f: &str| crate::io::image_file::read_image(&dir.join(f)).unwrap();
            let truth = read("truth.npy");
            for (file, key) in [
                ("image_10ms.npy", "std10"),
                ("image_160ms.npy", "std160"),
                ("image_paper_motion.npy", "stdEst"),
                ("image_oracle_motion.npy", "stdPerf"),
            ] {
                let got = paper_std(read(file).view(), truth.view()).unwrap();
                let want = param(key);
                // The images are f64 on disk and f32 here: relative rounding
                // 6e-8 per value, so 1e-5 relative (or 1e-6 absolute) is ample.
                assert!(
                    (got - want).abs() <= 1e-5 * want + 1e-6,
                    "{run} {file}: {got} vs {want}"
                );
            }
        }
    }
}
