//! Benchmarks of `--motion auto` ([`multicapture::motion::auto::estimate_motion`])
//! against the estimators that use its field, on the same stacks and in the
//! same run (compare the ratios, not absolute times, on a noisy machine).
//!
//! Stacks: a textured scene (a sum of sinusoids, levels 20..235) shifted
//! linearly over the exposure, Poisson shot noise at 7.5 e- per level per
//! capture and 60 e- read noise per read, non-destructive reads. Criterion's
//! throughput is in pixel-reads (rows x cols x captures).
//!
//! Groups:
//! - `motion_vs_estimators/256x256x16`: auto motion, the per-pixel BLUE
//!   ramp fit, and the tracked BLUE along the auto field;
//! - `motion_scaling`: auto motion over image size (128, 256, 512 at 16
//!   captures), captures (8, 32 at 128x128) and motion magnitude (0, 4 and
//!   16 px over the exposure at 128x128x16).

use criterion::{BenchmarkId, Criterion, Throughput, criterion_group, criterion_main};
use ndarray::Array3;
use rand::SeedableRng;
use rand::rngs::StdRng;
use rand_distr::{Distribution, Normal, Poisson};

use multicapture::estimate::tracked::{TrackedOptions, reconstruct_tracked};
use multicapture::estimate::{PixelEstimator, reconstruct_pixels};
use multicapture::motion::auto::{AutoMotionOptions, estimate_motion};
use multicapture::{CaptureStack, NoProgress, ReadMode, StackMeta};

/// A `size x size x n` stack whose scene moves `shift_px` pixels down and
/// right over the exposure.
fn stack(size: usize, n: usize, shift_px: f64) -> CaptureStack<'static> {
    let scene = |r: f64, c: f64| -> f64 {
        let v = (r * 0.31).sin() * (c * 0.23).cos()
            + (r * 0.11 + c * 0.07).sin()
            + (c * 0.53).sin() * 0.5;
        127.5 + 43.0 * v
    };
    let mut rng = StdRng::seed_from_u64(1);
    let read = Normal::new(0.0, 60.0).unwrap();
    let mut data = Array3::<f32>::zeros((n + 1, size, size));
    for r in 0..size {
        for c in 0..size {
            let v0: f64 = read.sample(&mut rng);
            let mut q = 0.0;
            for k in 0..n {
                let s = shift_px * k as f64 / (n - 1) as f64;
                let mean = 7.5 * scene(r as f64 - s, c as f64 - s);
                q += Poisson::new(mean.max(1e-9)).unwrap().sample(&mut rng);
                let vk: f64 = read.sample(&mut rng);
                data[[k + 1, r, c]] = (q + vk - v0) as f32;
            }
        }
    }
    CaptureStack::new(
        data,
        StackMeta::electrons(ReadMode::Nondestructive, 0.01, 60.0),
    )
    .unwrap()
}

fn versus_estimators(c: &mut Criterion) {
    let (size, n) = (256, 16);
    let s = stack(size, n, 4.0);
    let field = estimate_motion(&s, &AutoMotionOptions::default(), &NoProgress)
        .unwrap()
        .displacement;
    let mut g = c.benchmark_group("motion_vs_estimators");
    g.sample_size(10);
    g.throughput(Throughput::Elements((size * size * n) as u64));
    let id = format!("{size}x{size}x{n}");
    g.bench_function(BenchmarkId::new("auto_motion", &id), |b| {
        b.iter(|| estimate_motion(&s, &AutoMotionOptions::default(), &NoProgress).unwrap())
    });
    g.bench_function(BenchmarkId::new("blue_per_pixel", &id), |b| {
        b.iter(|| reconstruct_pixels(&s, PixelEstimator::Blue, &NoProgress).unwrap())
    });
    g.bench_function(BenchmarkId::new("blue_tracked", &id), |b| {
        b.iter(|| {
            reconstruct_tracked(&s, field.view(), &TrackedOptions::default(), &NoProgress).unwrap()
        })
    });
    g.finish();
}

fn scaling(c: &mut Criterion) {
    let mut g = c.benchmark_group("motion_scaling");
    g.sample_size(10);
    let cases: [(usize, usize, f64); 7] = [
        (128, 16, 4.0),
        (256, 16, 4.0),
        (512, 16, 4.0),
        (128, 8, 4.0),
        (128, 32, 4.0),
        (128, 16, 0.0),
        (128, 16, 16.0),
    ];
    for (size, n, shift) in cases {
        let s = stack(size, n, shift);
        g.throughput(Throughput::Elements((size * size * n) as u64));
        let id = format!("{size}x{size}x{n}_shift{shift}");
        g.bench_function(BenchmarkId::new("auto_motion", id), |b| {
            b.iter(|| estimate_motion(&s, &AutoMotionOptions::default(), &NoProgress).unwrap())
        });
    }
    g.finish();
}

criterion_group!(benches, versus_estimators, scaling);
criterion_main!(benches);
