//! The `multicapture` command-line tool: a thin layer over the library.
//!
//! Each subcommand parses its flags, checks its paths, calls the library and
//! writes files. Errors print as one line on stderr with a non-zero exit.

mod commands;
mod paths;
mod progress;

use clap::{Parser, Subcommand};

/// Motion-blur-free, low-noise, high-dynamic-range stills from multi-capture sensors.
///
/// Units: electrons inside the pipeline; images in digital values (DV) at the
/// full exposure N*tau. Axis order (capture, row, col). Motion is the scene's
/// displacement on the sensor, (drow, dcol) in pixels, positive = down/right.
#[derive(Parser)]
#[command(name = "multicapture", version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Simulate a multi-capture exposure of a scene (the paper's camera simulator).
    Simulate(commands::simulate::Args),
    /// Estimate the photocurrent image from a capture stack.
    Reconstruct(commands::reconstruct::Args),
    /// Compare an image with a simulated stack's ground truth.
    Evaluate(commands::evaluate::Args),
    /// Print a stack's shape, metadata and per-frame statistics.
    Info(commands::info::Args),
    /// Run every method on a built-in moving chart and write an HTML report (needs no data).
    Demo(commands::demo::Args),
    /// Reproduce the paper's experiments (table1: Table 1 with Figures 6 and 7).
    Reproduce(commands::reproduce::Args),
}

fn main() {
    let cli = match Cli::try_parse() {
        Ok(cli) => cli,
        // --help and --version: clap prints them on stdout and exits 0.
        Err(err) if !err.use_stderr() => err.exit(),
        Err(err) => fail(&clap_error_line(&err)),
    };
    let result = match cli.command {
        Command::Simulate(a) => commands::simulate::run(a),
        Command::Reconstruct(a) => commands::reconstruct::run(a),
        Command::Evaluate(a) => commands::evaluate::run(a),
        Command::Info(a) => commands::info::run(a),
        Command::Demo(a) => commands::demo::run(a),
        Command::Reproduce(a) => commands::reproduce::run(a),
    };
    if let Err(err) = result {
        // A closed stdout (`multicapture info ... | head`) is the reader's
        // choice, not an error of ours.
        let broken_pipe = err.chain().any(|c| {
            c.downcast_ref::<std::io::Error>()
                .is_some_and(|e| e.kind() == std::io::ErrorKind::BrokenPipe)
        });
        if broken_pipe {
            std::process::exit(0);
        }
        fail(&error_line(&err));
    }
}

/// Prints `error: LINE` on stderr and exits with status 1.
fn fail(line: &str) -> ! {
    eprintln!("error: {line}");
    std::process::exit(1);
}

/// The error and its causes on one line (the library's rule, which the
/// Python package shares).
fn error_line(err: &anyhow::Error) -> String {
    multicapture::error::message_line(err.as_ref())
}

/// A command-line parse error (unknown flag, bad number, missing argument) on
/// one line: clap's message and its details, without the usage block.
fn clap_error_line(err: &clap::Error) -> String {
    let text = err.render().to_string();
    let mut line = String::new();
    for part in text.lines().map(str::trim) {
        if part.is_empty() || part.starts_with("Usage:") || part.starts_with("For more information")
        {
            continue;
        }
        let part = part.strip_prefix("error: ").unwrap_or(part);
        if !line.is_empty() {
            line.push_str(if line.ends_with(':') { " " } else { "; " });
        }
        line.push_str(part);
    }
    format!("{} (see --help)", one_line(&line))
}

/// Collapses newlines and runs of white space to single spaces.
fn one_line(s: &str) -> String {
    s.split_whitespace().collect::<Vec<_>>().join(" ")
}
