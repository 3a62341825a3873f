//! The paper's setup end to end, stage by stage: one 100x100 sensor, 16
//! captures, linear motion 4,4, cameraman-like texture (a built-in chart, so
//! no data files are needed). Stages: the paper's block matcher, `convert` +
//! `qModifier`, the paper's estimator, the optimal tracked estimator (oracle
//! tracks), the per-pixel blue estimator and the own ramps with the jump
//! test (the static candidate of auto motion) and the whole `reconstruct`
//! for paper / oracle / auto motion.
//! The paper's code takes about 57 s for one such run on GNU Octave (31.5 s of
//! it in block matching).

use criterion::{Criterion, criterion_group, criterion_main};
use multicapture::NoProgress;
use multicapture::estimate::paper::blur_free_im_const;
use multicapture::estimate::tracked::{TrackedOptions, reconstruct_own_ramps, reconstruct_tracked};
use multicapture::estimate::{PixelEstimator, reconstruct_pixels};
use multicapture::motion::{blockmatch, differential_images};
use multicapture::pipeline::{
    self, EstimatorKind, MotionMethod, ReconstructOptions, stack_in_dv, truth_displacement,
};
use multicapture::simulate::{Chart, SceneSpec, SimConfig, simulate};
use multicapture::tracks;

fn paper_setup() -> multicapture::simulate::Simulation {
    let cfg = SimConfig::paper_setup(SceneSpec::Chart(Chart::DeadLeaves), 60, 60, 1);
    simulate(&cfg, &NoProgress).expect("simulate the paper's setup")
}

fn stages(c: &mut Criterion) {
    let sim = paper_setup();
    let stack = &sim.stack;
    let meta = stack.meta();
    let q = stack_in_dv(stack);
    let dq = differential_images(q.view());
    let lambda = blockmatch::paper_lambda(meta.read_noise_e, 1);
    let field = blockmatch::paper_block_match(dq.view(), 1, 1, lambda, &NoProgress).unwrap();
    let tr = tracks::convert(&field);
    let (modq, num) = tracks::q_modifier(q.view(), &tr).unwrap();
    let truth = truth_displacement(stack, None).unwrap();

    let mut g = c.benchmark_group("paper_setup_100x100x16");
    g.sample_size(20);
    g.bench_function("block_match_paper", |b| {
        b.iter(|| blockmatch::paper_block_match(dq.view(), 1, 1, lambda, &NoProgress).unwrap())
    });
    g.bench_function("tracks_convert_qmodifier", |b| {
        b.iter(|| {
            let t = tracks::convert(&field);
            tracks::q_modifier(q.view(), &t).unwrap()
        })
    });
    g.bench_function("estimator_paper", |b| {
        b.iter(|| {
            blur_free_im_const(
                modq.view(),
                num.view(),
                meta.tau_s,
                meta.read_noise_e,
                1.0 / meta.gain_e_per_dv,
            )
            .unwrap()
        })
    });
    g.bench_function("estimator_tracked_blue", |b| {
        b.iter(|| {
            reconstruct_tracked(stack, truth.view(), &TrackedOptions::default(), &NoProgress)
                .unwrap()
        })
    });
    g.bench_function("estimator_per_pixel_blue", |b| {
        b.iter(|| reconstruct_pixels(stack, PixelEstimator::Blue, &NoProgress).unwrap())
    });
    let jump = TrackedOptions {
        jump_sigma: Some(pipeline::JUMP_SIGMA),
        ..TrackedOptions::default()
    };
    g.bench_function("own_ramps_with_jump_test", |b| {
        b.iter(|| reconstruct_own_ramps(stack, &jump, &NoProgress).unwrap())
    });
    for (name, estimator, motion) in [
        (
            "reconstruct_paper_paper",
            EstimatorKind::Paper,
            MotionMethod::Paper,
        ),
        (
            "reconstruct_blue_oracle",
            EstimatorKind::Blue,
            MotionMethod::Oracle,
        ),
        (
            "reconstruct_blue_auto",
            EstimatorKind::Blue,
            MotionMethod::Auto,
        ),
    ] {
        let opts = ReconstructOptions { motion, estimator };
        g.bench_function(name, |b| {
            b.iter(|| pipeline::reconstruct(stack, None, &opts, &NoProgress).unwrap())
        });
    }
    g.finish();
}

criterion_group!(benches, stages);
criterion_main!(benches);
