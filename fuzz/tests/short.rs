//! The fuzzing harness in CI: a short campaign of every target (a few
//! seconds in all) and every input that ever crashed a target, replayed.
//! An abort or an allocation over the cap ends this test process, which
//! fails the test run as surely as a panic.

use multicapture_fuzz::campaign::{self, Journal};
use multicapture_fuzz::targets::{TARGETS, target};

/// Executions per unit of a target's weight: about 3 s on the whole set,
/// on one core of the development machine.
const EXECS_PER_WEIGHT: u64 = 400;

#[test]
fn every_target_survives_a_short_campaign() {
    multicapture_fuzz::prepare();
    let work = multicapture_fuzz::work_dir("ci");
    let mut crashes = Vec::new();
    for (i, t) in TARGETS.iter().enumerate() {
        let stats = campaign::run(
            t,
            0xC1 + i as u64,
            EXECS_PER_WEIGHT * t.weight as u64,
            &work,
            &Journal::default(),
        );
        assert!(
            stats.outcomes > 1,
            "{}: only one outcome in {} executions",
            t.name,
            stats.execs
        );
        crashes.extend(stats.crashes);
    }
    let _ = std::fs::remove_dir_all(&work);
    assert!(
        crashes.is_empty(),
        "{} crashes: {:?}",
        crashes.len(),
        crashes
            .iter()
            .map(|c| (c.target, &c.message))
            .collect::<Vec<_>>()
    );
}

#[test]
fn every_input_that_once_crashed_is_answered() {
    multicapture_fuzz::prepare();
    let work = multicapture_fuzz::work_dir("regressions");
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("regressions");
    let mut files: Vec<_> = std::fs::read_dir(&dir)
        .map(|d| d.filter_map(|e| e.ok().map(|e| e.path())).collect())
        .unwrap_or_default();
    files.sort();
    let mut replayed = 0;
    for f in &files {
        let name = f.file_name().unwrap().to_string_lossy().into_owned();
        if !name.ends_with(".bin") {
            continue;
        }
        let t = TARGETS
            .iter()
            .find(|t| name.starts_with(&format!("{}-", t.name)))
            .unwrap_or_else(|| panic!("{name}: no target of that name"));
        let input = std::fs::read(f).unwrap();
        if let Err(msg) = campaign::replay(target(t.name).unwrap(), &input, &work) {
            panic!("{name} crashes again: {msg}");
        }
        replayed += 1;
    }
    let _ = std::fs::remove_dir_all(&work);
    eprintln!("replayed {replayed} regression inputs");
}
