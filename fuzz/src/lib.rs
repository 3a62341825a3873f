//! Fuzzing multicapture on stable Rust: every reader of the library (npy,
//! sidecar JSON, multi-page TIFF, frame folders, scene images, motion CSVs,
//! EXR/TIFF/PNG/NPY images) and the CLI's argument parsing get generated and
//! mutated inputs; a panic, an abort, an allocation over
//! [`guard::ALLOCATION_CAP_BYTES`] or a hang is a crash.
//!
//! No coverage instrumentation (that needs a nightly compiler or an external
//! fuzzer): inputs start from files the real encoders make
//! ([`generate`]), are damaged by byte-level mutations ([`mutate`]), and are
//! kept when they reach an outcome (an error message) not seen before
//! ([`campaign`]).
//!
//! - `cargo run -p multicapture-fuzz -- run --execs 1000000`
//!   runs a campaign (see `docs/design.md`, "Fuzzing");
//! - `cargo test -p multicapture-fuzz` (part of `cargo test --workspace`)
//!   runs a short campaign of every target and replays every input in
//!   `fuzz/regressions/` (inputs that once crashed).

pub mod campaign;
pub mod generate;
pub mod guard;
pub mod mutate;
pub mod rng;
pub mod targets;

#[global_allocator]
static ALLOC: guard::CappedAlloc = guard::CappedAlloc;

/// Sets up a process for fuzzing: the library's memory limit at
/// [`guard::CAMPAIGN_MEMORY_LIMIT_BYTES`], the watchdog, a quiet panic hook.
pub fn prepare() {
    multicapture::limits::set_max_memory_bytes(guard::CAMPAIGN_MEMORY_LIMIT_BYTES);
    guard::start_watchdog();
    guard::quiet_panics();
}

/// A fresh work folder for `tag` (in `/dev/shm` where it exists: the targets
/// write their inputs as files).
pub fn work_dir(tag: &str) -> std::path::PathBuf {
    let base = std::path::Path::new("/dev/shm");
    let base = if base.is_dir() {
        base.to_path_buf()
    } else {
        std::env::temp_dir()
    };
    let dir = base.join(format!("multicapture-fuzz-{}-{tag}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let _ = std::fs::create_dir_all(&dir);
    dir
}
