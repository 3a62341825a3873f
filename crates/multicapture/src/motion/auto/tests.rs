//! Tests of the auto motion estimator on synthetic stacks with known motion.
//!
//! The generator: a scene (smooth random texture, sharp piecewise-constant
//! texture, or the cameraman image) in levels 0..255 with a margin around the
//! sensor window, warped per capture by a known model (or with a moving square
//! object over the background), bilinear resampling, `mu = 7.5` e- per level
//! per capture, Poisson shot noise per capture and N(0, 60^2) read noise per
//! read (reset read included), cumulative non-destructive reads with CDS.

use ndarray::{Array3, Array4};
use rand::SeedableRng;
use rand::rngs::StdRng;
use rand_distr::{Distribution, Normal, Poisson};

use super::*;
use crate::progress::NoProgress;
use crate::stack::StackMeta;

const MU: f64 = 7.5;
const READ_NOISE: f64 = 60.0;
const MARGIN: usize = 24;

fn mix(seed: u64, i: u64) -> u64 {
    let mut z = seed ^ i.wrapping_mul(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// A scene plane (levels) of `rows x cols`.
fn box_blur(p: &Plane, radius: usize) -> Plane {
    let mut out = p.clone();
    let (rows, cols) = (p.rows, p.cols);
    let mut tmp = p.clone();
    for r in 0..rows {
        for c in 0..cols {
            let (c0, c1) = (c.saturating_sub(radius), (c + radius + 1).min(cols));
            tmp.data[r * cols + c] = (c0..c1).map(|x| p.at(r, x)).sum::<f32>() / (c1 - c0) as f32;
        }
    }
    for r in 0..rows {
        for c in 0..cols {
            let (r0, r1) = (r.saturating_sub(radius), (r + radius + 1).min(rows));
            out.data[r * cols + c] = (r0..r1).map(|x| tmp.at(x, c)).sum::<f32>() / (r1 - r0) as f32;
        }
    }
    out
}

fn normalise(mut p: Plane, lo: f32, hi: f32) -> Plane {
    let min = p.data.iter().cloned().fold(f32::INFINITY, f32::min);
    let max = p.data.iter().cloned().fold(f32::NEG_INFINITY, f32::max);
    for v in &mut p.data {
        *v = lo + (hi - lo) * (*v - min) / (max - min).max(1e-6);
    }
    p
}

fn smooth_texture(rows: usize, cols: usize, seed: u64) -> Plane {
    let mut rng = StdRng::seed_from_u64(seed);
    let normal = Normal::new(0.0f32, 1.0).unwrap();
    let mut p = Plane::filled(rows, cols, 0.0);
    for v in &mut p.data {
        *v = normal.sample(&mut rng);
    }
    let p = box_blur(&box_blur(&box_blur(&p, 3), 3), 3);
    normalise(p, 20.0, 235.0)
}

/// Piecewise-constant random rectangles plus a little smooth texture.
fn sharp_texture(rows: usize, cols: usize, seed: u64) -> Plane {
    let mut rng = StdRng::seed_from_u64(seed);
    let mut p = smooth_texture(rows, cols, seed ^ 77);
    for v in &mut p.data {
        *v *= 0.3;
    }
    for _ in 0..(rows * cols / 200) {
        let r0 = rand::RngExt::random_range(&mut rng, 0..rows);
        let c0 = rand::RngExt::random_range(&mut rng, 0..cols);
        let h = rand::RngExt::random_range(&mut rng, 3..20);
        let w = rand::RngExt::random_range(&mut rng, 3..20);
        let level: f32 = rand::RngExt::random_range(&mut rng, 0.0..170.0);
        for r in r0..(r0 + h).min(rows) {
            for c in c0..(c0 + w).min(cols) {
                p.data[r * cols + c] = level + 0.3 * p.data[r * cols + c];
            }
        }
    }
    normalise(p, 10.0, 245.0)
}

/// The cameraman image (levels) from `../shared/data` (the tests that use
/// it are ignored when it is absent).
fn cameraman() -> Plane {
    let path = crate::shared_data::path("data").join("cameraman.png");
    let img = image::open(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let g = img.to_luma8();
    let (w, h) = g.dimensions();
    let mut p = Plane::filled(h as usize, w as usize, 0.0);
    for (x, y, v) in g.enumerate_pixels() {
        p.data[y as usize * w as usize + x as usize] = f32::from(v.0[0]);
    }
    p
}

/// The motion of a synthetic scene.
enum Motion {
    /// per-capture global model (capture-1 coords -> capture-k coords)
    Global(Vec<GlobalModel>),
    /// static background (or `background` motion) plus a square object of
    /// side `size` at `(r0, c0)` in capture 1, offset by `offsets[k]`.
    Object {
        background: Vec<GlobalModel>,
        object: Plane,
        r0: usize,
        c0: usize,
        size: usize,
        offsets: Vec<[f64; 2]>,
    },
}

struct Synthetic {
    stack: CaptureStack<'static>,
    truth: Array4<f32>,
    object_mask: Option<Vec<bool>>,
}

/// Renders `n` captures of a `rows x cols` sensor looking at `scene` (levels;
/// sensor pixel `(r, c)` of capture 1 sees scene pixel `(r, c) + MARGIN`).
fn synthesize(
    scene: &Plane,
    rows: usize,
    cols: usize,
    n: usize,
    motion: &Motion,
    seed: u64,
) -> Synthetic {
    synthesize_at(scene, (rows, cols), n, motion, seed, MU)
}

/// [`synthesize`] at `electrons_per_level` electrons per scene level per
/// capture.
fn synthesize_at(
    scene: &Plane,
    (rows, cols): (usize, usize),
    n: usize,
    motion: &Motion,
    seed: u64,
    electrons_per_level: f64,
) -> Synthetic {
    let m = MARGIN as f64;
    let mut truth = Array4::<f32>::zeros((n, rows, cols, 2));
    let mut mean = Array3::<f64>::zeros((n, rows, cols));
    let mut object_mask = None;
    let background = match motion {
        Motion::Global(g) => g,
        Motion::Object { background, .. } => background,
    };
    for k in 0..n {
        let inv = background[k].inverse().unwrap();
        for r in 0..rows {
            for c in 0..cols {
                let (sr, sc) = inv.apply(r as f64, c as f64);
                let mut level = scene.sample(sr + m, sc + m);
                let (dr, dc) = background[k].displacement(r as f64, c as f64);
                truth[[k, r, c, 0]] = dr as f32;
                truth[[k, r, c, 1]] = dc as f32;
                if let Motion::Object {
                    object,
                    r0,
                    c0,
                    size,
                    offsets,
                    ..
                } = motion
                {
                    let (or, oc) = (r as f64 - offsets[k][0], c as f64 - offsets[k][1]);
                    let inside = |a: f64, lo: usize| a >= lo as f64 && a <= (lo + size - 1) as f64;
                    if inside(or, *r0) && inside(oc, *c0) {
                        level = object.sample(or + m, oc + m);
                    }
                    if inside(r as f64, *r0) && inside(c as f64, *c0) {
                        truth[[k, r, c, 0]] = (offsets[k][0] - offsets[0][0]) as f32;
                        truth[[k, r, c, 1]] = (offsets[k][1] - offsets[0][1]) as f32;
                    }
                }
                assert!(!level.is_nan(), "scene too small for the motion");
                mean[[k, r, c]] = electrons_per_level * f64::from(level);
            }
        }
    }
    if let Motion::Object { r0, c0, size, .. } = motion {
        let mut mask = vec![false; rows * cols];
        for r in *r0..r0 + size {
            for c in *c0..c0 + size {
                mask[r * cols + c] = true;
            }
        }
        object_mask = Some(mask);
    }
    let read = Normal::new(0.0, READ_NOISE).unwrap();
    let mut data = Array3::<f32>::zeros((n + 1, rows, cols));
    for r in 0..rows {
        let mut rng = StdRng::seed_from_u64(mix(seed, r as u64));
        for c in 0..cols {
            let v0: f64 = read.sample(&mut rng);
            let mut charge = 0.0;
            for k in 0..n {
                let lambda = mean[[k, r, c]];
                let x = if lambda > 0.0 {
                    Poisson::new(lambda).unwrap().sample(&mut rng)
                } else {
                    0.0
                };
                charge += x;
                let vk: f64 = read.sample(&mut rng);
                data[[k + 1, r, c]] = (charge + vk - v0) as f32;
            }
        }
    }
    let meta = StackMeta::electrons(ReadMode::Nondestructive, 0.01, READ_NOISE);
    Synthetic {
        stack: CaptureStack::new(data, meta).unwrap(),
        truth,
        object_mask,
    }
}

/// Mean endpoint error over captures 2..N and pixels whose scene point stays
/// on the sensor (optionally only pixels in `only`).
fn epe(est: &Array4<f32>, truth: &Array4<f32>, only: Option<&[bool]>) -> f64 {
    let (n, rows, cols, _) = truth.dim();
    let mut sum = 0.0;
    let mut count = 0usize;
    for r in 0..rows {
        for c in 0..cols {
            if only.is_some_and(|m| !m[r * cols + c]) {
                continue;
            }
            let on_sensor = (0..n).all(|k| {
                let pr = r as f32 + truth[[k, r, c, 0]];
                let pc = c as f32 + truth[[k, r, c, 1]];
                pr >= 0.0 && pc >= 0.0 && pr <= (rows - 1) as f32 && pc <= (cols - 1) as f32
            });
            if !on_sensor {
                continue;
            }
            for k in 1..n {
                let dr = est[[k, r, c, 0]] - truth[[k, r, c, 0]];
                let dc = est[[k, r, c, 1]] - truth[[k, r, c, 1]];
                sum += f64::from(dr.hypot(dc));
                count += 1;
            }
        }
    }
    sum / count.max(1) as f64
}

fn run(name: &str, syn: &Synthetic, opts: &AutoMotionOptions) -> (AutoMotion, f64, f64) {
    let t = std::time::Instant::now();
    let est = estimate_motion(&syn.stack, opts, &NoProgress).unwrap();
    let dt = t.elapsed().as_secs_f64();
    let zero = Array4::<f32>::zeros(syn.truth.dim());
    let e = epe(&est.displacement, &syn.truth, None);
    let z = epe(&zero, &syn.truth, None);
    let mask_frac =
        est.local_mask.iter().filter(|&&m| m).count() as f64 / est.local_mask.len() as f64;
    eprintln!(
        "| {name} | {e:.4} | {z:.3} | local {mask_frac:.3} | g {}/{} tile {} | {:.0} ms |",
        est.global_group,
        est.local_group,
        est.tile_px,
        dt * 1e3
    );
    assert!(
        est.displacement
            .slice(ndarray::s![0, .., .., ..])
            .iter()
            .all(|&v| v == 0.0)
    );
    (est, e, z)
}

fn translations(steps: &[[f64; 2]]) -> Vec<GlobalModel> {
    steps
        .iter()
        .map(|s| GlobalModel::translation(s[0], s[1]))
        .collect()
}

const N: usize = 16;
const SIZE: usize = 112;

#[test]
fn pure_noise_gives_zero_motion() {
    let scene = Plane::filled(SIZE + 2 * MARGIN, SIZE + 2 * MARGIN, 128.0);
    let syn = synthesize(
        &scene,
        SIZE,
        SIZE,
        N,
        &Motion::Global(translations(&[[0.0; 2]; N])),
        1,
    );
    let (est, e, _) = run(
        "static, flat scene (pure noise)",
        &syn,
        &AutoMotionOptions::default(),
    );
    assert!(!est.global_significant);
    assert!(e < 1e-3, "EPE {e}");
    assert!(est.local_mask.iter().filter(|&&m| m).count() < SIZE * SIZE / 100);
}

#[test]
fn static_textured_scene_gives_zero_motion() {
    let scene = sharp_texture(SIZE + 2 * MARGIN, SIZE + 2 * MARGIN, 2);
    let syn = synthesize(
        &scene,
        SIZE,
        SIZE,
        N,
        &Motion::Global(translations(&[[0.0; 2]; N])),
        3,
    );
    let (est, e, _) = run("static, sharp texture", &syn, &AutoMotionOptions::default());
    assert!(e < 0.01, "EPE {e}");
    assert!(est.local_mask.iter().filter(|&&m| m).count() < SIZE * SIZE / 100);
}

#[test]
#[ignore = "needs ../shared/data"]
fn paper_linear_motion() {
    let cm = cameraman();
    let steps = [0, 0, 1, 1, 1, 1, 2, 2, 2, 2, 3, 3, 3, 3, 4, 4];
    let pos: Vec<[f64; 2]> = steps.iter().map(|&s| [s as f64, s as f64]).collect();
    let syn = synthesize(&cm, SIZE, SIZE, N, &Motion::Global(translations(&pos)), 4);
    let (_, e, z) = run(
        "linear 4,4 integer steps (cameraman)",
        &syn,
        &AutoMotionOptions::default(),
    );
    assert!(e < 0.05 && e < z / 20.0, "EPE {e}");
}

/// Regression (lena in the paper's setup): a fine texture stepping by whole
/// pixels. The local stage's capture groups span several positions; warped by
/// one global model at the group centre, their means were blurred and the
/// local likelihood-ratio test "found" motion on a third of the pixels (EPE
/// 0.3 px, rmse of the reconstruction 5x the oracle's). Each capture is now
/// compensated by its own global warp: no local motion may be invented.
#[test]
fn fine_texture_integer_steps_invents_no_local_motion() {
    let mut rng = StdRng::seed_from_u64(11);
    let normal = Normal::new(0.0f32, 1.0).unwrap();
    let side = SIZE + 2 * MARGIN;
    let mut noise = Plane::filled(side, side, 0.0);
    for v in &mut noise.data {
        *v = normal.sample(&mut rng);
    }
    // correlation length of about 2 pixels, like hair or feathers
    let scene = normalise(box_blur(&box_blur(&noise, 1), 1), 30.0, 220.0);
    let steps = [0, 0, 1, 1, 1, 1, 2, 2, 2, 2, 3, 3, 3, 3, 4, 4];
    let pos: Vec<[f64; 2]> = steps.iter().map(|&s| [s as f64, s as f64]).collect();
    let syn = synthesize(
        &scene,
        SIZE,
        SIZE,
        N,
        &Motion::Global(translations(&pos)),
        12,
    );
    // groups of 5 captures as on lena (the SNR chooses them there): each
    // spans a step of the motion
    let opts = AutoMotionOptions {
        local_group: Some(5),
        tile_px: Some(16),
        ..AutoMotionOptions::default()
    };
    let (est, e, z) = run("linear 4,4 integer steps (fine texture)", &syn, &opts);
    let local = est.local_mask.iter().filter(|&&m| m).count() as f64 / est.local_mask.len() as f64;
    // a 5-sigma test per 16 px tile: the chance of even one false tile among
    // the 49 is about 1e-5, so any local pixel is a failure of the model
    assert!(local == 0.0, "local motion on {local:.3} of the pixels");
    assert!(e < 0.05 && e < z / 20.0, "EPE {e}");
}

#[test]
fn subpixel_linear_motion() {
    let scene = smooth_texture(SIZE + 2 * MARGIN, SIZE + 2 * MARGIN, 5);
    let pos: Vec<[f64; 2]> = (0..N)
        .map(|k| {
            let t = k as f64 / (N - 1) as f64;
            [2.5 * t, -1.5 * t]
        })
        .collect();
    let syn = synthesize(
        &scene,
        SIZE,
        SIZE,
        N,
        &Motion::Global(translations(&pos)),
        6,
    );
    let (_, e, _) = run(
        "linear 2.5,-1.5 sub-pixel (smooth)",
        &syn,
        &AutoMotionOptions::default(),
    );
    assert!(e < 0.05, "EPE {e}");
}

#[test]
fn rotation_about_centre() {
    let scene = sharp_texture(SIZE + 2 * MARGIN, SIZE + 2 * MARGIN, 7);
    let centre = ((SIZE - 1) as f64 / 2.0, (SIZE - 1) as f64 / 2.0);
    let models: Vec<GlobalModel> = (0..N)
        .map(|k| GlobalModel::rotation(3f64.to_radians() * k as f64 / (N - 1) as f64, centre))
        .collect();
    let syn = synthesize(&scene, SIZE, SIZE, N, &Motion::Global(models), 8);
    let (_, e, _) = run(
        "rotation 3 deg about centre (sharp)",
        &syn,
        &AutoMotionOptions::default(),
    );
    assert!(e < 0.05, "EPE {e}");
    let euclidean = AutoMotionOptions {
        model: GlobalModelKind::Euclidean,
        ..Default::default()
    };
    let (_, e, _) = run("rotation 3 deg, Euclidean model", &syn, &euclidean);
    assert!(e < 0.05, "EPE {e}");
}

#[test]
fn random_walk_shake() {
    let scene = sharp_texture(SIZE + 2 * MARGIN, SIZE + 2 * MARGIN, 9);
    let mut rng = StdRng::seed_from_u64(10);
    let step = Normal::new(0.0, 0.5).unwrap();
    let mut p = [0.0, 0.0];
    let mut pos = vec![p];
    for _ in 1..N {
        p = [p[0] + step.sample(&mut rng), p[1] + step.sample(&mut rng)];
        pos.push(p);
    }
    let syn = synthesize(
        &scene,
        SIZE,
        SIZE,
        N,
        &Motion::Global(translations(&pos)),
        11,
    );
    let (_, e, z) = run(
        "random-walk shake 0.5 px (sharp)",
        &syn,
        &AutoMotionOptions::default(),
    );
    assert!(e < 0.05 && e < z / 10.0, "EPE {e}");
}

/// A sharp 32 x 32 object (texture seed `seeds.1`) at `at` in capture 1,
/// offset by `offsets[k]` in capture `k + 1`, over a static smooth
/// background (texture seed `seeds.0`); noise seed `seed`.
fn object_over_static_background(
    seeds: (u64, u64),
    at: (usize, usize),
    offsets: Vec<[f64; 2]>,
    seed: u64,
) -> Synthetic {
    let side = SIZE + 2 * MARGIN;
    let motion = Motion::Object {
        background: translations(&[[0.0; 2]; N]),
        object: sharp_texture(side, side, seeds.1),
        r0: at.0,
        c0: at.1,
        size: 32,
        offsets,
    };
    synthesize(
        &smooth_texture(side, side, seeds.0),
        SIZE,
        SIZE,
        N,
        &motion,
        seed,
    )
}

#[test]
fn moving_object_over_static_background() {
    let offsets: Vec<[f64; 2]> = (0..N)
        .map(|k| {
            let t = k as f64 / (N - 1) as f64;
            [4.0 * t, -3.0 * t]
        })
        .collect();
    let syn = object_over_static_background((12, 13), (40, 40), offsets, 14);
    let (est, e, _) = run(
        "moving square 4,-3 (static background)",
        &syn,
        &AutoMotionOptions::default(),
    );
    let mask = syn.object_mask.as_ref().unwrap();
    let (n, rows, cols, _) = syn.truth.dim();
    let obj_e = epe(&est.displacement, &syn.truth, Some(mask));
    // fraction of object pixels whose vector is right (< 0.5 px) at the last capture
    let mut good = 0;
    let mut total = 0;
    for r in 0..rows {
        for c in 0..cols {
            if mask[r * cols + c] {
                total += 1;
                let dr = est.displacement[[n - 1, r, c, 0]] - syn.truth[[n - 1, r, c, 0]];
                let dc = est.displacement[[n - 1, r, c, 1]] - syn.truth[[n - 1, r, c, 1]];
                if dr.hypot(dc) < 0.5 {
                    good += 1;
                }
            }
        }
    }
    let frac = good as f64 / total as f64;
    eprintln!(
        "|   object pixels: EPE {obj_e:.3}, correct at capture N: {frac:.3} | all pixels EPE {e:.3} |"
    );
    // Measured 0.63 (seed 14) with one global warp per local group, 0.47 with
    // each capture compensated by its own warp: the global fit is still
    // pulled ~0.25 px by the sharp object over the smooth background, so the
    // per-capture warps wobble, and the read noise that this wobble leaves in
    // a compensated group (modelled, see `compensated_group_mean`) lowers the
    // local test's power. With the tracked first local pass (`local`
    // module) 0.36: the object's interior tiles were followed (within 0.1 px
    // at capture N), but tiles that straddle its edge kept a compromise
    // trajectory that the later passes' references, built along the field
    // with the group itself included, confirmed; with leave-one-out
    // references in every pass, 0.41. With tiles in capture-1 coordinates,
    // smooth (constant-velocity) tile trajectories, the per-pixel choice by
    // the consistency along each candidate's own trajectory and no read
    // shared between local groups, 0.66 (object EPE 0.57; with the
    // per-capture whole-pixel choice 0.66 and 0.63: this object moves
    // between pixels, interpolated, where the choice mostly keeps the
    // nearest pixel). The assertion guards against regressions.
    assert!(frac > 0.6, "only {frac} of the object's pixels correct");
    assert!(obj_e < 1.0, "object EPE {obj_e}");
}

/// The share of the object's pixels whose field, read at the nearest pixel
/// as the tracked estimator reads it, lands on the truth's pixel at every
/// capture.
fn whole_pixel_hits(est: &AutoMotion, syn: &Synthetic) -> f64 {
    let mask = syn.object_mask.as_ref().unwrap();
    let (n, rows, cols, _) = syn.truth.dim();
    let (mut hits, mut total) = (0, 0);
    for r in 0..rows {
        for c in 0..cols {
            if !mask[r * cols + c] {
                continue;
            }
            total += 1;
            let all = (0..n).all(|k| {
                (0..2).all(|a| est.displacement[[k, r, c, a]].round() == syn.truth[[k, r, c, a]])
            });
            if all {
                hits += 1;
            }
        }
    }
    hits as f64 / total as f64
}

#[test]
fn whole_pixel_object_steps_are_read_at_their_pixels() {
    // The paper's model of motion: the object stands still during each
    // capture at a whole-pixel position, `round(k * rate)` per axis (here
    // 0.5 px down and 0.625 px left per capture, ties away from zero at
    // every other row step and at captures 5 and 13 in columns). A smooth
    // trajectory whose rate is a percent off puts the nearest pixel on the
    // wrong side of every tie; the per-capture choice must find the
    // object's pixels. Measured (seed 15): 0.75 of the object's pixels on
    // their truth pixel at every capture with the choice, none without it.
    let offsets: Vec<[f64; 2]> = (0..N)
        .map(|k| [(0.5 * k as f64).round(), (-0.625 * k as f64).round()])
        .collect();
    let syn = object_over_static_background((16, 17), (40, 44), offsets, 15);
    let (est, _, _) = run(
        "whole-pixel object steps",
        &syn,
        &AutoMotionOptions::default(),
    );
    let hits = whole_pixel_hits(&est, &syn);
    eprintln!("object pixels on their truth pixel at every capture: {hits:.3}");
    assert!(
        hits > 0.6,
        "only {hits} of the object's pixels read at their pixels"
    );
}

/// The global model's per-capture whole pixels: a scene stepping by whole
/// pixels (`round(k * rate)`: 0.3 px down and 0.45 px left per capture),
/// fitted in groups of four captures, has each capture's position
/// interpolated between group centres, off its step by up to half a pixel.
/// The per-capture choice against the global template must put (nearly)
/// every capture at its truth pixel. Measured (seed 21): 16 of 16 captures
/// with the choice, 13 without it.
#[test]
fn whole_pixel_global_steps_are_read_at_their_pixels() {
    let scene = sharp_texture(SIZE + 2 * MARGIN, SIZE + 2 * MARGIN, 6);
    let steps: Vec<[f64; 2]> = (0..N)
        .map(|k| [(0.3 * k as f64).round(), (-0.45 * k as f64).round()])
        .collect();
    let syn = synthesize(
        &scene,
        SIZE,
        SIZE,
        N,
        &Motion::Global(translations(&steps)),
        21,
    );
    let opts = AutoMotionOptions {
        model: GlobalModelKind::Translation,
        global_group: Some(4),
        local: false,
        ..AutoMotionOptions::default()
    };
    let (est, _, _) = run("whole-pixel global steps, groups of 4", &syn, &opts);
    let (r, c) = (SIZE / 2, SIZE / 2);
    let on_pixel = (0..N)
        .filter(|&k| {
            (0..2).all(|a| est.displacement[[k, r, c, a]].round() == syn.truth[[k, r, c, a]])
        })
        .count();
    eprintln!(
        "captures at their truth pixel: {on_pixel} of {N} (significant {}, group {})",
        est.global_significant, est.global_group
    );
    assert_eq!(on_pixel, N);
}

/// The global path's whole pixels in low light: the scene steps by
/// `round(k / 4)` pixels on both axes, so four captures sit exactly half-way
/// along the path that the groups' fits interpolate, and the others a
/// quarter of a pixel from it. At 5 photons per level (1.25 e- per level
/// against 60 e- of read noise) each capture's choice is weak evidence; a
/// reference holding the captures that share a read with the judged one
/// pushes the choice off the pixel the point stays at, and moved a capture
/// a quarter of a pixel from its step to the wrong pixel (seeds 2 and 3 of
/// `reproduce robustness`'s whole-pixel lena). Every capture of every seed
/// must be read at its truth pixel.
#[test]
fn whole_pixel_global_steps_in_low_light_are_read_at_their_pixels() {
    let scene = sharp_texture(SIZE + 2 * MARGIN, SIZE + 2 * MARGIN, 8);
    let steps: Vec<[f64; 2]> = (0..N)
        .map(|k| {
            let s = (k as f64 / 4.0).round();
            [s, s]
        })
        .collect();
    let opts = AutoMotionOptions {
        model: GlobalModelKind::Translation,
        global_group: Some(4),
        local: false,
        ..AutoMotionOptions::default()
    };
    for seed in [31, 32, 33] {
        let motion = Motion::Global(translations(&steps));
        let syn = synthesize_at(&scene, (SIZE, SIZE), N, &motion, seed, 1.25);
        let (est, _, _) = run("whole-pixel global steps, 5 photons", &syn, &opts);
        let (r, c) = (SIZE / 2, SIZE / 2);
        let off: Vec<usize> = (0..N)
            .filter(|&k| {
                (0..2).any(|a| est.displacement[[k, r, c, a]].round() != syn.truth[[k, r, c, a]])
            })
            .collect();
        assert!(
            off.is_empty(),
            "seed {seed}: captures {off:?} off their truth pixel (significant {})",
            est.global_significant
        );
    }
}

#[test]
fn bad_options_are_typed_errors() {
    let scene = Plane::filled(8 + 2 * MARGIN, 8 + 2 * MARGIN, 100.0);
    let syn = synthesize(
        &scene,
        8,
        8,
        4,
        &Motion::Global(translations(&[[0.0; 2]; 4])),
        1,
    );
    let bad = AutoMotionOptions {
        global_group: Some(5),
        ..Default::default()
    };
    assert!(matches!(
        estimate_motion(&syn.stack, &bad, &NoProgress),
        Err(Error::InvalidParameter {
            name: "global_group",
            ..
        })
    ));
    let bad = AutoMotionOptions {
        huber_k: f64::NAN,
        ..Default::default()
    };
    assert!(estimate_motion(&syn.stack, &bad, &NoProgress).is_err());
    // a tiny stack still works
    let est = estimate_motion(&syn.stack, &AutoMotionOptions::default(), &NoProgress).unwrap();
    assert_eq!(est.displacement.dim(), (4, 8, 8, 2));
}

/// Diagnostics on a stack file named by `MC_STACK` (not a test; run with
/// `--ignored --nocapture`).
#[test]
#[ignore]
fn diagnose_stack_file() {
    let Ok(paths) = std::env::var("MC_STACK") else {
        return;
    };
    for path in paths.split(',') {
        diagnose_one(path);
    }
}

fn diagnose_one(path: &str) {
    eprintln!("== {path}");
    let loaded = crate::io::stack_file::read_stack(std::path::Path::new(path), None).unwrap();
    let t = std::time::Instant::now();
    let mut opts = AutoMotionOptions::default();
    if let Ok(m) = std::env::var("MC_MODEL") {
        opts.model = match m.as_str() {
            "translation" => GlobalModelKind::Translation,
            "euclidean" => GlobalModelKind::Euclidean,
            _ => GlobalModelKind::Affine,
        };
    }
    let est = estimate_motion(&loaded.stack, &opts, &StageTimer(t)).unwrap();
    eprintln!("{:.0} ms", t.elapsed().as_secs_f64() * 1e3);
    eprintln!(
        "global sig {} g {} lg {} tile {} local frac {:.3}",
        est.global_significant,
        est.global_group,
        est.local_group,
        est.tile_px,
        est.local_mask.iter().filter(|&&m| m).count() as f64 / est.local_mask.len() as f64
    );
    if std::env::var("MC_VERBOSE").is_ok() {
        for (k, g) in est.global.iter().enumerate() {
            eprintln!("{k}: {:?}", g.matrix);
        }
    }
    let Some(truth) = &loaded.truth else {
        return;
    };
    for motion in [
        crate::pipeline::MotionMethod::None,
        crate::pipeline::MotionMethod::Oracle,
        crate::pipeline::MotionMethod::Auto,
    ] {
        let t = std::time::Instant::now();
        let out = crate::pipeline::reconstruct(
            &loaded.stack,
            loaded.motion_field.as_ref().map(|f| f.view()),
            &crate::pipeline::ReconstructOptions {
                motion,
                estimator: crate::pipeline::EstimatorKind::Blue,
            },
            &NoProgress,
        )
        .unwrap();
        let m = crate::metrics::evaluate(
            out.reconstruction.image_dv.view(),
            truth.view(),
            loaded.stack.meta(),
            loaded.stack.captures(),
        )
        .unwrap();
        eprintln!(
            "blue+{}: rmse {:.4} psnr {:.3} ({:.0} ms)",
            motion.name(),
            m.rmse,
            m.psnr_db,
            t.elapsed().as_secs_f64() * 1e3
        );
    }
    // variants of the auto branch
    use crate::estimate::fallback::{FallbackOptions, reconstruct_with_fallback};
    use crate::estimate::tracked::{TrackedOptions, reconstruct_tracked};
    let d = est.displacement.clone();
    let truth_d = crate::pipeline::truth_displacement(
        &loaded.stack,
        loaded.motion_field.as_ref().map(|f| f.view()),
    )
    .unwrap();
    for (name, disp, jump, fallback) in [
        ("auto nojump plain", &d, None, false),
        ("auto jump plain", &d, Some(4.0), false),
        ("auto jump fallback", &d, Some(4.0), true),
        ("truth nojump plain", &truth_d, None, false),
        ("truth jump fallback", &truth_d, Some(4.0), true),
    ] {
        let opts = TrackedOptions {
            jump_sigma: jump,
            ..TrackedOptions::default()
        };
        let rec = if fallback {
            reconstruct_with_fallback(
                &loaded.stack,
                disp.view(),
                None,
                &opts,
                &FallbackOptions::default(),
                &NoProgress,
            )
            .unwrap()
            .0
        } else {
            reconstruct_tracked(&loaded.stack, disp.view(), &opts, &NoProgress).unwrap()
        };
        let m = crate::metrics::evaluate(
            rec.image_dv.view(),
            truth.view(),
            loaded.stack.meta(),
            loaded.stack.captures(),
        )
        .unwrap();
        eprintln!("  {name}: rmse {:.4}", m.rmse);
    }
    let diff = d
        .iter()
        .zip(truth_d.iter())
        .filter(|(a, b)| (*a - *b).abs() > 0.25)
        .count();
    eprintln!("  displacement components off by > 0.25 px: {diff}");
}

/// Prints the elapsed time at each progress event (stage timing).
struct StageTimer(std::time::Instant);

impl Progress for StageTimer {
    fn start(&self, what: &str, _total: u64) {
        eprintln!(
            "  {:>7.0} ms start {what}",
            self.0.elapsed().as_secs_f64() * 1e3
        );
    }
    fn inc(&self, _n: u64) {
        eprintln!("  {:>7.0} ms step", self.0.elapsed().as_secs_f64() * 1e3);
    }
    fn finish(&self) {
        eprintln!("  {:>7.0} ms finish", self.0.elapsed().as_secs_f64() * 1e3);
    }
}

/// The field is a deterministic function of the stack: every parallel sum
/// is formed over fixed blocks and added in order, so one thread and two
/// give the same bits (here on a sub-pixel translation, which runs the
/// global fit with its tracking and regrouping, the rich-model pre-test and
/// the local stage).
#[test]
fn same_field_bits_whatever_the_thread_count() {
    let scene = sharp_texture(64 + 2 * MARGIN, 64 + 2 * MARGIN, 5);
    let pos: Vec<[f64; 2]> = (0..8).map(|k| [0.3 * k as f64, -0.2 * k as f64]).collect();
    let syn = synthesize(&scene, 64, 64, 8, &Motion::Global(translations(&pos)), 6);
    let in_pool = |threads: usize| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap()
            .install(|| estimate_motion(&syn.stack, &AutoMotionOptions::default(), &NoProgress))
            .unwrap()
    };
    let (one, two) = (in_pool(1), in_pool(2));
    assert!(one.global_significant);
    let bits = |m: &AutoMotion| {
        m.displacement
            .iter()
            .map(|v| v.to_bits())
            .collect::<Vec<_>>()
    };
    assert_eq!(bits(&one), bits(&two));
    assert_eq!(one.local_mask, two.local_mask);
}

/// Regression (Table 1's `auto motion + blue` on the checker, rmse 59
/// instead of 1.5): the paper's setup on its checker chart, whole-pixel
/// steps of a high-contrast periodic texture. A first global pass on
/// groups larger than the SNR needs (a speed-up tried once) averaged the
/// checker out inside groups that straddle a step and locked onto an alias.
#[test]
fn paper_checker_whole_pixel_steps() {
    use crate::simulate::{Chart, SceneSpec, SimConfig, simulate};
    let cfg = SimConfig::paper_setup(SceneSpec::Chart(Chart::Checker), 60, 60, 1);
    let sim = simulate(&cfg, &NoProgress).unwrap();
    let truth = crate::pipeline::truth_displacement(&sim.stack, None).unwrap();
    let est = estimate_motion(&sim.stack, &AutoMotionOptions::default(), &NoProgress).unwrap();
    let e = epe(&est.displacement, &truth, None);
    let z = epe(&Array4::<f32>::zeros(truth.dim()), &truth, None);
    eprintln!("| paper checker, linear 4,4 | {e:.4} | {z:.3} |");
    assert!(e < 0.05 && e < z / 20.0, "EPE {e} (zero field {z})");
}

/// Regression (`reproduce`-style check on a scene outside `../shared`:
/// the built-in checker, 2-pixel squares, a 128x128 window without the
/// paper's border, nothing moving): the pyramid's coarse levels average the
/// checker away, the per-capture fits landed on different aliases of the
/// pattern (up to 30 px off), passed the Wald test, and auto + blue came
/// out 4 dB below `--motion none`. A motion whose template explains the
/// data worse than the static one is now no motion.
#[test]
fn static_periodic_checker_gives_zero_motion() {
    use crate::simulate::{Chart, MotionSpec, SceneSpec, SimConfig, Window, simulate};
    let cfg = SimConfig {
        window: Some(Window {
            row: 1,
            col: 1,
            rows: 128,
            cols: 128,
        }),
        border: None,
        motion: MotionSpec::None,
        ..SimConfig::paper_setup(SceneSpec::Chart(Chart::Checker), 1, 1, 3)
    };
    let sim = simulate(&cfg, &NoProgress).unwrap();
    let est = estimate_motion(&sim.stack, &AutoMotionOptions::default(), &NoProgress).unwrap();
    assert!(!est.global_significant);
    let zero = Array4::<f32>::zeros(est.displacement.dim());
    let e = epe(&est.displacement, &zero, None);
    assert!(e < 0.01, "EPE {e}");
}

#[test]
fn translated_group_means_are_the_per_pixel_samples() {
    // The row/column-tap path of `compensated_group_mean` (all warps
    // translations) must give the per-pixel bilinear samples and variance
    // factors to the bit, off-sensor samples (NaN) included.
    let (n, rows, cols) = (5, 9, 12);
    let mut data = Array3::<f32>::zeros((n + 1, rows, cols));
    for (i, x) in data.iter_mut().enumerate() {
        *x = ((i * 7919) % 997) as f32 * 0.73;
    }
    let stack = CaptureStack::new(
        data,
        StackMeta::electrons(ReadMode::Nondestructive, 0.01, 60.0),
    )
    .unwrap();
    let prepared = Prepared::new(&stack);
    let shifts = [
        (0.0, 0.0),
        (0.25, -0.6),
        (-1.0, 2.0),
        (3.7, -6.5),
        (0.5, 0.5),
    ];
    let global: Vec<GlobalModel> = shifts
        .iter()
        .map(|&(dr, dc)| GlobalModel::translation(dr, dc))
        .collect();
    let group = Group { a: 1, b: 5 };
    let (mean, factor, _) = compensated_group_mean(&prepared, &group, &global);
    let mut checked = 0;
    for r in 0..rows {
        for c in 0..cols {
            let (mut sum, mut f) = (0.0f64, 0.0f64);
            for k in group.a + 1..=group.b {
                let (wr, wc) = global[k - 1].apply(r as f64, c as f64);
                let hi = prepared.q[k].sample(wr, wc);
                let lo = prepared.q[k - 1].sample(wr, wc);
                sum += f64::from(hi) - f64::from(lo);
                f += local::bilinear_variance_factor(wr, wc);
            }
            let size = group.size() as f64;
            let (want, want_f) = ((sum / size) as f32, (f / size) as f32);
            let got = mean.at(r, c);
            assert!(
                got.to_bits() == want.to_bits() || (got.is_nan() && want.is_nan()),
                "({r}, {c}): {got} vs {want}"
            );
            assert_eq!(factor.at(r, c).to_bits(), want_f.to_bits(), "({r}, {c})");
            checked += usize::from(!want.is_nan());
        }
    }
    // some pixels have data, some (off the sensor at the 6.5 px shift) none
    assert!(checked > 0 && checked < rows * cols, "checked {checked}");
}

#[test]
fn warps_referred_to_capture_1_put_capture_1_at_the_identity() {
    // group warps of a translation in the template's frame, groups of 4
    // captures (centres 2.5, 6.5, ...): after referring them to capture 1,
    // the warp interpolated at capture 1 is the identity and the relative
    // motion between groups is kept
    let groups = make_groups(16, 4);
    let centres: Vec<f64> = groups.iter().map(Group::centre).collect();
    let warps: Vec<GlobalModel> = centres
        .iter()
        .map(|&t| GlobalModel::translation(0.3 * t - 2.0, -0.5 * t + 1.0))
        .collect();
    let referred = referred_to_capture_1(&warps, &centres);
    let (s, w) = time_weights(&centres, 1.0);
    let at1 = GlobalModel::lerp(&referred[s], &referred[s + 1], w);
    let (dr, dc) = at1.displacement(10.0, 20.0);
    assert!(
        dr.abs() < 1e-12 && dc.abs() < 1e-12,
        "capture 1 at ({dr}, {dc})"
    );
    let (r0, c0) = referred[0].displacement(10.0, 20.0);
    let (r3, c3) = referred[3].displacement(10.0, 20.0);
    assert!((r3 - r0 - 0.3 * 12.0).abs() < 1e-9 && (c3 - c0 + 0.5 * 12.0).abs() < 1e-9);
}

#[test]
fn tracked_start_lattice_is_as_sparse_as_its_basin_allows() {
    // a bound of 0.005 px over all pixels: 0.5 (0.05 / 0.005)^2 = 50
    assert_eq!(super::tracked_start_stride(0.005, 4, (256, 256)), 50);
    // never denser than the fits' own lattice, never sparser than the cap
    assert_eq!(super::tracked_start_stride(0.04, 4, (256, 256)), 4);
    assert_eq!(super::tracked_start_stride(1e-4, 4, (256, 256)), 64);
    // no bound (the target was not met): the fits' own lattice
    assert_eq!(super::tracked_start_stride(f64::INFINITY, 1, (256, 256)), 1);
    assert_eq!(super::tracked_start_stride(0.0, 3, (256, 256)), 3);
    // a 12-megapixel frame: the cap grows to keep 16384 pixels, and the
    // stride visits every column (none shares a factor with 4000)
    let k = super::tracked_start_stride(1e-5, 4, (3000, 4000));
    assert!(k <= 12_000_000 / 16_384 && k > 700, "{k}");
    assert_eq!(gcd(k, 4000), 1);
}

fn gcd(a: usize, b: usize) -> usize {
    if b == 0 { a } else { gcd(b, a % b) }
}

#[test]
fn fit_lattice_keeps_the_precision_target_and_its_samples() {
    // 0.5 (0.02 / 0.002)^2 = 50, capped at 16 up to a megapixel
    assert_eq!(super::fit_stride(0.002, 0.02, (256, 256)), 16);
    assert_eq!(super::fit_stride(0.002, 0.02, (1024, 1024)), 16);
    assert_eq!(super::fit_stride(0.01, 0.02, (1024, 1024)), 2);
    // beyond, the cap keeps 65536 pixels; a stride prime to the columns
    for (rows, cols) in [(3000, 4000), (4000, 6000), (2048, 2048)] {
        let k = super::fit_stride(1e-5, 0.02, (rows, cols));
        assert!(k > 16 && rows * cols / k >= 65_536, "{rows}x{cols}: {k}");
        assert_eq!(gcd(k, cols), 1, "{rows}x{cols}: {k}");
        // where the bound needs a dense lattice, it keeps it
        assert_eq!(super::fit_stride(0.01, 0.02, (rows, cols)), 2);
    }
}

#[test]
fn outlier_mask_of_translations_is_the_per_pixel_one() {
    // The per-row/per-column tap path of `mask_outlier_tiles` (every warp a
    // translation) must flag the tiles the per-pixel path flags. The
    // per-pixel path is reached with warps whose off-diagonal terms (1e-200)
    // change no coordinate, only `as_translation`. Shifts are not diagonal,
    // so that a row and a column taken for each other would show; a bright
    // patch in two groups makes tiles to flag.
    let (rows, cols) = (48, 56);
    let mut template = Plane::filled(rows, cols, 0.0);
    for r in 0..rows {
        for c in 0..cols {
            template.data[r * cols + c] =
                (500.0 + 300.0 * (0.37 * r as f64).sin() * (0.23 * c as f64).cos()) as f32;
        }
    }
    let shifts = [(0.0, 0.0), (1.25, -2.5), (-0.75, 3.0), (2.5, 0.5)];
    let images: Vec<Vec<Plane>> = shifts
        .iter()
        .enumerate()
        .map(|(j, &(dr, dc))| {
            let mut img = Plane::filled(rows, cols, f32::NAN);
            for r in 0..rows {
                for c in 0..cols {
                    let mut v = template.sample(r as f64 - dr, c as f64 - dc);
                    if j >= 2 && (8..20).contains(&r) && (30..44).contains(&c) {
                        v += 400.0;
                    }
                    img.data[r * cols + c] = v;
                }
            }
            vec![img]
        })
        .collect();
    let noise = vec![
        NoiseModel {
            alpha: 1.0,
            beta: 100.0
        };
        shifts.len()
    ];
    let tnoise = NoiseModel {
        alpha: 0.25,
        beta: 25.0,
    };
    let translations: Vec<GlobalModel> = shifts
        .iter()
        .map(|&(dr, dc)| GlobalModel::translation(dr, dc))
        .collect();
    let general: Vec<GlobalModel> = translations
        .iter()
        .map(|w| {
            let mut m = w.matrix;
            m[0][1] = 1e-200;
            m[1][0] = 1e-200;
            GlobalModel { matrix: m }
        })
        .collect();
    assert!(general.iter().all(|w| w.as_translation().is_none()));
    for stride in [1, 3] {
        let fast = mask_outlier_tiles(&template, &images, &noise, tnoise, &translations, stride);
        let slow = mask_outlier_tiles(&template, &images, &noise, tnoise, &general, stride);
        let flagged = fast.data.iter().filter(|x| x.is_nan()).count();
        assert!(flagged > 0, "stride {stride}: the patch flags no tile");
        for (i, (a, b)) in fast.data.iter().zip(&slow.data).enumerate() {
            assert!(
                a.to_bits() == b.to_bits() || (a.is_nan() && b.is_nan()),
                "stride {stride}, pixel {i}: {a} != {b}"
            );
        }
    }
}
