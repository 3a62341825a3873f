//! Throughput of the per-pixel estimators (blue, liu) in pixel-reads per
//! second, on 256x256 stacks of 16 and 64 captures, with 1 and 2 rayon threads;
//! `first` measures the cost of reading the increments alone.

use criterion::{BenchmarkId, Criterion, Throughput, criterion_group, criterion_main};
use multicapture::estimate::{PixelEstimator, reconstruct_pixels};
use multicapture::{CaptureStack, NoProgress, ReadMode, StackMeta};
use ndarray::Array3;
use rand::SeedableRng;
use rand::rngs::StdRng;
use rand_distr::{Distribution, Normal, Poisson};

/// A non-destructive stack: a ramp of 0 to 2000 e-/capture across columns,
/// Poisson shot noise and 60 e- Gaussian read noise.
fn stack(rows: usize, cols: usize, n: usize) -> CaptureStack<'static> {
    let mut rng = StdRng::seed_from_u64(1);
    let read = Normal::new(0.0, 60.0).unwrap();
    let mut data = Array3::<f32>::zeros((n + 1, rows, cols));
    for r in 0..rows {
        for c in 0..cols {
            let mu = 2000.0 * c as f64 / cols as f64 + 1.0;
            let shot = Poisson::new(mu).unwrap();
            let v0: f64 = read.sample(&mut rng);
            let mut q = 0.0;
            for k in 1..=n {
                q += shot.sample(&mut rng);
                data[[k, r, c]] = (q + read.sample(&mut rng) - v0) as f32;
            }
        }
    }
    let meta = StackMeta::electrons(ReadMode::Nondestructive, 0.01, 60.0);
    CaptureStack::new(data, meta).unwrap()
}

fn estimators(c: &mut Criterion) {
    let mut group = c.benchmark_group("estimators");
    group.sample_size(10);
    for n in [16usize, 64] {
        let st = stack(256, 256, n);
        group.throughput(Throughput::Elements((256 * 256 * n) as u64));
        for est in [
            PixelEstimator::First,
            PixelEstimator::Blue,
            PixelEstimator::Liu,
        ] {
            for threads in [1usize, 2] {
                let pool = rayon::ThreadPoolBuilder::new()
                    .num_threads(threads)
                    .build()
                    .unwrap();
                let id = BenchmarkId::new(format!("{}/N{n}", est.name()), format!("{threads}t"));
                group.bench_function(id, |b| {
                    b.iter(|| pool.install(|| reconstruct_pixels(&st, est, &NoProgress).unwrap()))
                });
            }
        }
    }
    group.finish();
}

criterion_group!(benches, estimators);
criterion_main!(benches);
