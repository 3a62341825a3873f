//! The fuzzing loop of one target: generate or mutate an input, run it,
//! keep it when it reaches an outcome not seen before (a cheap stand-in for
//! coverage: each distinct error message is a distinct path through the
//! reader's checks), and record every panic as a crash.

use std::collections::HashSet;
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use crate::guard;
use crate::mutate::mutate;
use crate::rng::Rng;
use crate::targets::{TARGETS, Target};

/// The longest input the mutator makes, bytes.
pub const MAX_INPUT_BYTES: usize = 64 << 10;

/// The most inputs a target's corpus keeps.
const MAX_CORPUS: usize = 4096;

/// An input that crashed a target.
#[derive(Debug, Clone)]
pub struct Crash {
    /// The target's name.
    pub target: &'static str,
    /// What the panic said.
    pub message: String,
    /// The input.
    pub input: Vec<u8>,
}

/// What a run of one target did.
#[derive(Debug, Clone, Default)]
pub struct Stats {
    /// Executions run.
    pub execs: u64,
    /// Distinct outcomes reached.
    pub outcomes: usize,
    /// Inputs that panicked (aborts and hangs end the process instead; the
    /// driver in `main.rs` catches those).
    pub crashes: Vec<Crash>,
    /// Wall time.
    pub elapsed: Duration,
}

/// Where the campaign writes what it is about to run (so that a process
/// killed by an abort or a hang leaves its input behind), and how often it
/// reports progress.
#[derive(Debug, Clone, Default)]
pub struct Journal {
    /// The running input is written here before each execution.
    pub current: Option<PathBuf>,
    /// The number of executions done is written here every 1000.
    pub done: Option<PathBuf>,
}

/// Runs `target` for `execs` executions from `seed`, in the folder `work`.
pub fn run(
    target: &'static Target,
    seed: u64,
    execs: u64,
    work: &Path,
    journal: &Journal,
) -> Stats {
    let index = TARGETS
        .iter()
        .position(|t| std::ptr::eq(t, target))
        .unwrap_or(0);
    let start = Instant::now();
    let mut rng = Rng::new(seed);
    let mut corpus: Vec<Vec<u8>> = Vec::new();
    let mut seen: HashSet<String> = HashSet::new();
    let mut stats = Stats::default();
    for i in 0..execs {
        let input = if corpus.is_empty() || rng.one_in(3) {
            let mut fresh = (target.generate)(&mut rng);
            if rng.one_in(2) {
                mutate(&mut rng, &mut fresh, &[], MAX_INPUT_BYTES);
            }
            fresh
        } else {
            let mut input = rng.pick(&corpus).clone();
            let other = rng.pick(&corpus).clone();
            mutate(&mut rng, &mut input, &other, MAX_INPUT_BYTES);
            input
        };
        if let Some(p) = &journal.current {
            let _ = std::fs::write(p, &input);
        }
        guard::running(Some(index));
        let result = catch_unwind(AssertUnwindSafe(|| (target.run)(&input, work)));
        guard::running(None);
        stats.execs += 1;
        match result {
            Ok(outcome) => {
                if seen.insert(outcome) && corpus.len() < MAX_CORPUS {
                    corpus.push(input);
                }
            }
            Err(payload) => stats.crashes.push(Crash {
                target: target.name,
                message: panic_message(&payload),
                input,
            }),
        }
        if let Some(p) = &journal.done
            && (i + 1) % 1000 == 0
        {
            let _ = std::fs::write(p, (i + 1).to_string());
        }
    }
    stats.outcomes = seen.len();
    stats.elapsed = start.elapsed();
    stats
}

/// Runs one input: its outcome, or the panic's message.
pub fn replay(target: &'static Target, input: &[u8], work: &Path) -> Result<String, String> {
    let index = TARGETS
        .iter()
        .position(|t| std::ptr::eq(t, target))
        .unwrap_or(0);
    guard::running(Some(index));
    let result = catch_unwind(AssertUnwindSafe(|| (target.run)(input, work)));
    guard::running(None);
    result.map_err(|p| panic_message(&p))
}

fn panic_message(payload: &Box<dyn std::any::Any + Send>) -> String {
    payload
        .downcast_ref::<&str>()
        .map(|s| s.to_string())
        .or_else(|| payload.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "a panic with no message".to_string())
}

/// A name for a crashing input: its target and a hash of its bytes.
pub fn crash_file_name(target: &str, input: &[u8]) -> String {
    // FNV-1a, 64 bits: stable across runs and machines.
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for &b in input {
        h ^= u64::from(b);
        h = h.wrapping_mul(0x0100_0000_01b3);
    }
    format!("{target}-{h:016x}.bin")
}
