//! `multicapture-fuzz`: runs fuzzing campaigns and replays inputs.
//!
//! ```text
//! multicapture-fuzz run [--execs N] [--target NAME] [--seed S] [--jobs J] [--crashes DIR]
//! multicapture-fuzz replay FILE...      (the target is the file name's prefix)
//! multicapture-fuzz list
//! ```
//!
//! `run` shares N executions (default one million) among the targets by
//! their weights and runs each share in a child process, so that an abort
//! or a hang (which end a process) is caught too: the child writes each
//! input to its work folder before running it, and when a child dies the
//! parent saves that input as a crash and starts a new child for the rest.
//! Panics are caught in the child. Crashing inputs go to `--crashes`
//! (default `fuzz/crashes`); copy them to `fuzz/regressions/` once fixed.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use multicapture_fuzz::campaign::{self, Journal, crash_file_name};
use multicapture_fuzz::targets::{TARGETS, Target, target};

struct Options {
    execs: u64,
    only: Option<String>,
    seed: u64,
    jobs: usize,
    crashes: PathBuf,
}

fn usage() -> ! {
    eprintln!(
        "usage: multicapture-fuzz run [--execs N] [--target NAME] [--seed S] [--jobs J] [--crashes DIR]\n       multicapture-fuzz replay FILE...\n       multicapture-fuzz list"
    );
    std::process::exit(2);
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    match args.first().map(String::as_str) {
        Some("run") => run(parse_options(&args[1..])),
        Some("child") => child(&args[1..]),
        Some("replay") => replay(&args[1..]),
        Some("list") => {
            for t in TARGETS {
                println!("{:<14} weight {}  {}", t.name, t.weight, t.about);
            }
        }
        _ => usage(),
    }
}

fn parse_options(args: &[String]) -> Options {
    let mut o = Options {
        execs: 1_000_000,
        only: None,
        seed: 1,
        jobs: 1,
        crashes: PathBuf::from("fuzz/crashes"),
    };
    let mut it = args.iter();
    while let Some(flag) = it.next() {
        let value = it.next().unwrap_or_else(|| usage());
        match flag.as_str() {
            "--execs" => o.execs = value.parse().unwrap_or_else(|_| usage()),
            "--target" => o.only = Some(value.clone()),
            "--seed" => o.seed = value.parse().unwrap_or_else(|_| usage()),
            "--jobs" => o.jobs = value.parse::<usize>().unwrap_or_else(|_| usage()).max(1),
            "--crashes" => o.crashes = PathBuf::from(value),
            _ => usage(),
        }
    }
    if let Some(name) = &o.only
        && target(name).is_none()
    {
        eprintln!("unknown target {name}; `multicapture-fuzz list` shows them");
        std::process::exit(2);
    }
    o
}

/// One share of the campaign: a target, its executions and its seed.
struct Share {
    target: &'static Target,
    execs: u64,
    seed: u64,
}

/// What the children of one share reported.
#[derive(Default)]
struct Tally {
    execs: u64,
    outcomes: usize,
    panics: u64,
    aborts: u64,
    seconds: f64,
}

fn run(o: Options) {
    let chosen: Vec<&'static Target> = TARGETS
        .iter()
        .filter(|t| o.only.as_deref().is_none_or(|n| n == t.name))
        .collect();
    let total_weight: usize = chosen.iter().map(|t| t.weight).sum();
    let mut shares: Vec<Share> = chosen
        .iter()
        .enumerate()
        .map(|(i, t)| Share {
            target: t,
            execs: o.execs * t.weight as u64 / total_weight as u64,
            seed: o.seed.wrapping_mul(1000).wrapping_add(i as u64),
        })
        .collect();
    // What the division left over goes to the first shares, one each, so
    // that the shares add up to --execs.
    let given: u64 = shares.iter().map(|s| s.execs).sum();
    for s in shares.iter_mut().take((o.execs - given) as usize) {
        s.execs += 1;
    }
    let _ = std::fs::create_dir_all(&o.crashes);
    let start = Instant::now();
    let queue = std::sync::Mutex::new(shares.iter().collect::<Vec<_>>());
    let results = std::sync::Mutex::new(Vec::new());
    std::thread::scope(|s| {
        for _ in 0..o.jobs {
            s.spawn(|| {
                while let Some(share) = queue.lock().unwrap().pop() {
                    let tally = run_share(share, &o.crashes);
                    results.lock().unwrap().push((share.target.name, tally));
                }
            });
        }
    });
    let mut results = results.into_inner().unwrap();
    results.sort_by_key(|(name, _)| TARGETS.iter().position(|t| t.name == *name));
    println!("| target | executions | outcomes | panics | aborts or hangs | seconds |");
    println!("|---|---:|---:|---:|---:|---:|");
    let mut sum = Tally::default();
    for (name, t) in &results {
        println!(
            "| {name} | {} | {} | {} | {} | {:.0} |",
            t.execs, t.outcomes, t.panics, t.aborts, t.seconds
        );
        sum.execs += t.execs;
        sum.panics += t.panics;
        sum.aborts += t.aborts;
    }
    println!(
        "| all | {} | | {} | {} | {:.0} wall |",
        sum.execs,
        sum.panics,
        sum.aborts,
        start.elapsed().as_secs_f64()
    );
    if sum.panics + sum.aborts > 0 {
        println!("crashing inputs are in {}", o.crashes.display());
        std::process::exit(1);
    }
}

/// Runs one share in child processes until its executions are done.
fn run_share(share: &Share, crashes: &Path) -> Tally {
    let exe = std::env::current_exe().expect("the fuzzer's own path");
    let mut tally = Tally::default();
    let mut seed = share.seed;
    let start = Instant::now();
    while tally.execs < share.execs {
        let work = multicapture_fuzz::work_dir(&format!("{}-{seed}", share.target.name));
        let left = share.execs - tally.execs;
        let out = Command::new(&exe)
            .args([
                "child",
                share.target.name,
                &seed.to_string(),
                &left.to_string(),
            ])
            .arg(&work)
            .arg(crashes)
            .output()
            .expect("starting a child");
        let stdout = String::from_utf8_lossy(&out.stdout);
        let stderr = String::from_utf8_lossy(&out.stderr);
        if out.status.success() {
            if !stderr.trim().is_empty() {
                eprintln!("{}", stderr.trim());
            }
            // "execs N outcomes K panics P"
            let nums: Vec<u64> = stdout
                .split_whitespace()
                .filter_map(|w| w.parse().ok())
                .collect();
            if let [execs, outcomes, panics] = nums[..] {
                tally.execs += execs;
                tally.outcomes = tally.outcomes.max(outcomes as usize);
                tally.panics += panics;
            }
        } else {
            // An abort or a hang: the input it was running is in the work folder.
            let done: u64 = std::fs::read_to_string(work.join("done"))
                .ok()
                .and_then(|s| s.trim().parse().ok())
                .unwrap_or(0);
            tally.execs += done + 1;
            tally.aborts += 1;
            if let Ok(input) = std::fs::read(work.join("current")) {
                let name = crash_file_name(share.target.name, &input);
                let _ = std::fs::write(crashes.join(&name), &input);
                eprintln!(
                    "{}: the child died ({}) on the input saved as {name}: {}",
                    share.target.name,
                    out.status,
                    stderr.trim()
                );
            }
        }
        let _ = std::fs::remove_dir_all(&work);
        seed = seed.wrapping_add(1_000_003);
    }
    tally.seconds = start.elapsed().as_secs_f64();
    tally
}

/// `child TARGET SEED EXECS WORK CRASHES`: one in-process campaign.
fn child(args: &[String]) {
    let [name, seed, execs, work, crashes] = args else {
        usage()
    };
    let t = target(name).unwrap_or_else(|| usage());
    multicapture_fuzz::prepare();
    let work = PathBuf::from(work);
    let journal = Journal {
        current: Some(work.join("current")),
        done: Some(work.join("done")),
    };
    let stats = campaign::run(
        t,
        seed.parse().unwrap_or_else(|_| usage()),
        execs.parse().unwrap_or_else(|_| usage()),
        &work,
        &journal,
    );
    for c in &stats.crashes {
        let file = crash_file_name(c.target, &c.input);
        let _ = std::fs::write(Path::new(crashes).join(&file), &c.input);
        eprintln!(
            "{}: panic on the input saved as {file}: {}",
            c.target, c.message
        );
    }
    println!(
        "execs {} outcomes {} panics {}",
        stats.execs,
        stats.outcomes,
        stats.crashes.len()
    );
}

/// `replay FILE...`: runs each file through the target its name starts with.
fn replay(files: &[String]) {
    multicapture_fuzz::prepare();
    let work = multicapture_fuzz::work_dir("replay");
    let mut failed = false;
    for f in files {
        let name = Path::new(f)
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        let Some(t) = TARGETS
            .iter()
            .find(|t| name.starts_with(&format!("{}-", t.name)))
        else {
            eprintln!("{f}: the file name does not start with a target's name");
            failed = true;
            continue;
        };
        let input = std::fs::read(f).unwrap_or_default();
        match campaign::replay(t, &input, &work) {
            Ok(outcome) => println!("{f}: {outcome}"),
            Err(msg) => {
                println!("{f}: PANIC {msg}");
                failed = true;
            }
        }
    }
    let _ = std::fs::remove_dir_all(&work);
    if failed {
        std::process::exit(1);
    }
}
