//! Times the library's `pipeline::reconstruct` on a stack file, for the
//! Python package's overhead benchmark (`bench/python_overhead.py`).
//!
//! `cargo run --release --example time_reconstruct -- STACK.npy REPS [ESTIMATOR MOTION]`
//! prints one line per repetition, `seconds S`, then `rss_loaded_kib` and
//! `peak_rss_kib` (VmRSS after loading and VmHWM at the end, from
//! /proc/self/status; 0 where that file does not exist).

use std::path::PathBuf;
use std::time::Instant;

use multicapture::NoProgress;
use multicapture::io::stack_file::read_stack;
use multicapture::pipeline::{EstimatorKind, MotionMethod, ReconstructOptions, reconstruct};

fn status_kib(field: &str) -> u64 {
    let text = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    text.lines()
        .find_map(|l| l.strip_prefix(field))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
        .unwrap_or(0)
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let (Some(path), Some(reps)) = (args.first(), args.get(1)) else {
        return Err("usage: time_reconstruct STACK.npy REPS [ESTIMATOR MOTION]".into());
    };
    let estimator = EstimatorKind::parse(args.get(2).map_or("blue", String::as_str))?;
    let motion = match args.get(3) {
        Some(m) => MotionMethod::parse(m)?,
        None => MotionMethod::default_for(estimator),
    };
    let loaded = read_stack(&PathBuf::from(path), None)?;
    println!("rss_loaded_kib {}", status_kib("VmRSS:"));
    let opts = ReconstructOptions { motion, estimator };
    for _ in 0..reps.parse::<usize>()? {
        let t = Instant::now();
        let out = reconstruct(&loaded.stack, None, &opts, &NoProgress)?;
        println!("seconds {:.6}", t.elapsed().as_secs_f64());
        drop(out);
    }
    println!("peak_rss_kib {}", status_kib("VmHWM:"));
    Ok(())
}
