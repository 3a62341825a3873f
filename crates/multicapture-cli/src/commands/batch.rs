//! `multicapture reconstruct --out-dir DIR STACK...`: many stacks at once.
//!
//! The stacks given (files, quoted globs, folders) are expanded, in natural
//! order; each is reconstructed as `reconstruct --out` would into
//! `DIR/NAME.EXT` (its diagnostics beside it), all of its outputs or none.
//! A stack that fails is reported on one line and the rest are done; the
//! command fails at the end when any did.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Result, bail};
use multicapture::io::stack_file;
use multicapture::pipeline::ReconstructOptions;

use super::reconstruct::{Args, Job, run_one};

/// The diagnostics `--write` names, and the file-name suffix of each.
const DIAGNOSTICS: [(&str, &str); 5] = [
    ("variance", "var.npy"),
    ("chi2", "chi2.npy"),
    ("kept", "kept.npy"),
    ("motion-field", "motion-field.npy"),
    ("preview", "preview.png"),
];

/// Runs the batch.
pub fn run(args: &Args, dir: &Path, opts: &ReconstructOptions) -> Result<()> {
    let format = args.format.to_ascii_lowercase();
    if !["exr", "tif", "tiff", "npy", "png", "dng"].contains(&format.as_str()) {
        bail!(
            "--format {}: unknown; valid: exr, tif, npy, png, dng",
            args.format
        );
    }
    if format == "dng" && !multicapture::io::raw::WRITES_DNG {
        return Err(multicapture::Error::DngFeatureOff {
            path: dir.join("*.dng"),
        }
        .into());
    }
    for w in &args.write {
        if !DIAGNOSTICS.iter().any(|(name, _)| name == w) {
            bail!(
                "--write {w}: unknown; valid: {}",
                DIAGNOSTICS.map(|(n, _)| n).join(", ")
            );
        }
    }
    if !dir.is_dir() {
        bail!("--out-dir {}: not a folder", dir.display());
    }
    let mut failures: Vec<String> = Vec::new();
    let mut stacks: Vec<PathBuf> = Vec::new();
    for input in &args.stacks {
        match expand(input) {
            Ok(found) => stacks.extend(found),
            Err(e) => report(&mut failures, input, &e),
        }
    }
    let mut seen = std::collections::HashSet::new();
    stacks.retain(|s| seen.insert(s.canonicalize().unwrap_or_else(|_| s.clone())));
    let jobs: Vec<Job> = stacks
        .iter()
        .map(|s| job(s, dir, &format, &args.write))
        .collect();
    check_distinct(&jobs)?;
    let total = jobs.len();
    let (mut done, mut skipped) = (0, 0);
    for (i, job) in jobs.iter().enumerate() {
        if args.skip_existing && job.out.exists() {
            skipped += 1;
            continue;
        }
        let started = Instant::now();
        match run_one(job, args.meta.as_deref(), opts, args.calibrate, true) {
            Ok(warnings) => {
                for w in warnings {
                    eprintln!("warning: {}: {w}", job.stack.display());
                }
                done += 1;
                if !args.quiet {
                    eprintln!(
                        "[{}/{total}] {} -> {} ({:.2} s)",
                        i + 1,
                        job.stack.display(),
                        job.out.display(),
                        started.elapsed().as_secs_f64()
                    );
                }
            }
            Err(e) => report(&mut failures, &job.stack, &e),
        }
    }
    if !args.quiet {
        eprintln!(
            "{done} reconstructed, {skipped} skipped (output exists), {} failed",
            failures.len()
        );
    }
    if !failures.is_empty() {
        bail!(
            "{} of the inputs failed: {}",
            failures.len(),
            failures.join(", ")
        );
    }
    if total == 0 {
        bail!("no stacks found in {}", display_list(&args.stacks));
    }
    Ok(())
}

/// Prints `error: PATH: MESSAGE` for a failed input and remembers it.
fn report(failures: &mut Vec<String>, input: &Path, err: &anyhow::Error) {
    let line = multicapture::error::message_line(err.as_ref());
    let name = input.display().to_string();
    if line.contains(&name) {
        eprintln!("error: {line}");
    } else {
        eprintln!("error: {name}: {line}");
    }
    failures.push(input.display().to_string());
}

fn display_list(paths: &[PathBuf]) -> String {
    paths
        .iter()
        .map(|p| p.display().to_string())
        .collect::<Vec<_>>()
        .join(", ")
}

/// A stack argument as stack files: a folder's stacks, a glob's matches (in
/// natural order), or the path itself.
fn expand(input: &Path) -> Result<Vec<PathBuf>> {
    if input.is_dir() {
        let found = stack_file::stacks_in_folder(input)?;
        if found.is_empty() {
            bail!("the folder holds no stack (NAME.npy with NAME.json beside it)");
        }
        return Ok(found);
    }
    let name = input
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    if !name.contains(['*', '?']) {
        return Ok(vec![input.to_path_buf()]);
    }
    let parent = input.parent().filter(|p| !p.as_os_str().is_empty());
    let folder = parent.unwrap_or(Path::new("."));
    if folder.to_string_lossy().contains(['*', '?']) {
        bail!("wildcards are allowed in the file name only");
    }
    let found: Vec<PathBuf> = stack_file::stacks_in_folder(folder)?
        .into_iter()
        .filter(|p| {
            let n = p.file_name().unwrap_or_default().to_string_lossy();
            wildcard_match(name.as_bytes(), n.as_bytes())
        })
        .map(|p| match parent {
            Some(_) => p,
            None => PathBuf::from(p.file_name().unwrap_or_default()),
        })
        .collect();
    if found.is_empty() {
        bail!("matches no stack (NAME.npy with NAME.json beside it)");
    }
    Ok(found)
}

/// Whether `name` matches `pattern`, where `*` stands for any run of bytes
/// and `?` for any one byte.
fn wildcard_match(pattern: &[u8], name: &[u8]) -> bool {
    match pattern.split_first() {
        None => name.is_empty(),
        Some((b'*', rest)) => (0..=name.len()).any(|i| wildcard_match(rest, &name[i..])),
        Some((&p, rest)) => name
            .split_first()
            .is_some_and(|(&c, tail)| (p == b'?' || p == c) && wildcard_match(rest, tail)),
    }
}

/// The outputs of one stack in `dir`.
fn job(stack: &Path, dir: &Path, format: &str, write: &[String]) -> Job {
    let stem = stack
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    let beside = |what: &str| {
        write.iter().any(|w| w == what).then(|| {
            let suffix = DIAGNOSTICS
                .iter()
                .find(|(n, _)| *n == what)
                .map_or("", |(_, s)| s);
            dir.join(format!("{stem}.{suffix}"))
        })
    };
    Job {
        stack: stack.to_path_buf(),
        burst: Vec::new(),
        out: dir.join(format!("{stem}.{format}")),
        variance: beside("variance"),
        chi2: beside("chi2"),
        kept: beside("kept"),
        motion_field: beside("motion-field"),
        preview: beside("preview"),
        choice: None,
        timings: false,
    }
}

/// Fails before any work when two stacks would write the same image (the
/// same NAME from two folders).
fn check_distinct(jobs: &[Job]) -> Result<()> {
    for (i, a) in jobs.iter().enumerate() {
        if let Some(b) = jobs[..i].iter().find(|b| b.out == a.out) {
            bail!(
                "{} and {} would both write {}; reconstruct them into different --out-dir folders",
                b.stack.display(),
                a.stack.display(),
                a.out.display()
            );
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::wildcard_match;

    #[test]
    fn wildcards_match_as_in_a_shell() {
        let m = |p: &str, n: &str| wildcard_match(p.as_bytes(), n.as_bytes());
        assert!(m("*.npy", "a.npy") && m("*.npy", ".npy") && m("s?.npy", "s1.npy"));
        assert!(m("run*_*.npy", "run12_b.npy") && m("*", "anything"));
        assert!(!m("*.npy", "a.json") && !m("s?.npy", "s12.npy") && !m("a", "ab"));
    }
}
