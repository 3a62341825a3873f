//! The `multicapture` command-line tool: a thin layer over the library.
//!
//! Each subcommand parses its flags, checks its paths, calls the library and
//! writes files. Errors print as one line on stderr with a non-zero exit.
//! The binary (`src/main.rs`) only calls [`main`]; the parser ([`Cli`]) is
//! public so that the fuzzing harness (`fuzz/`) can feed it arguments.

mod commands;
mod paths;
mod progress;

use clap::{Parser, Subcommand};

/// Motion-blur-free, low-noise, high-dynamic-range stills from multi-capture sensors.
#[derive(Parser)]
#[command(
    name = "multicapture",
    version,
    about = "Motion-blur-free, low-noise, high-dynamic-range stills from many fast captures of one exposure: simulate, reconstruct, evaluate, info, calibrate, bench, demo, reproduce table1 | motion | robustness",
    after_help = "Units: electrons inside the pipeline; images in digital values (DV) at the full exposure N*tau. Axis order (capture, row, col). Motion is the scene's displacement on the sensor, (drow, dcol) in pixels, positive = down/right.\n\nStart with `multicapture demo` (needs no data); `multicapture COMMAND --help` lists a command's flags."
)]
pub struct Cli {
    /// The most memory one input or command may allocate, e.g. 16G or 512M
    /// (default 8G, or the environment variable MULTICAPTURE_MAX_MEMORY).
    /// Inputs whose declared size is over it are refused before anything is
    /// allocated.
    #[arg(long, global = true, value_name = "SIZE")]
    pub max_memory: Option<String>,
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
    /// Measure gain, read noise, dark current and full well from stacks (EMVA 1288 photon transfer).
    Calibrate(commands::calibrate::Args),
    /// Time each stage (simulate or load, motion, estimate, write) at a sensor's size: seconds, Mpixel-reads/s, peak memory.
    Bench(commands::bench::Args),
    /// Run every method on a built-in moving chart and write an HTML report (needs no data).
    Demo(commands::demo::Args),
    /// Reproduce the paper's experiments: table1 (Table 1 with Figures 6 and 7) and motion (cases past the paper).
    Reproduce(commands::reproduce::Args),
}

/// Parses `args` (the program name first) as the command line would be,
/// without running anything: what the fuzzing harness calls. Errors are the
/// one line [`main`] would print.
pub fn parse_args<I, T>(args: I) -> Result<Cli, String>
where
    I: IntoIterator<Item = T>,
    T: Into<std::ffi::OsString> + Clone,
{
    Cli::try_parse_from(args).map_err(|e| clap_error_line(&e))
}

/// Runs the command line of this process and exits.
pub fn main() -> ! {
    let cli = match Cli::try_parse() {
        Ok(cli) => cli,
        // --help and --version: clap prints them on stdout and exits 0.
        Err(err) if !err.use_stderr() => err.exit(),
        Err(err) => fail(&clap_error_line(&err)),
    };
    if let Some(size) = &cli.max_memory {
        match multicapture::limits::parse_size(size) {
            Ok(bytes) => multicapture::limits::set_max_memory_bytes(bytes),
            Err(e) => fail(&e.to_string()),
        }
    }
    let result = match cli.command {
        Command::Simulate(a) => commands::simulate::run(a),
        Command::Reconstruct(a) => commands::reconstruct::run(a),
        Command::Evaluate(a) => commands::evaluate::run(a),
        Command::Info(a) => commands::info::run(a),
        Command::Calibrate(a) => commands::calibrate::run(a),
        Command::Bench(a) => commands::bench::run(a),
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
    std::process::exit(0);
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
    use clap::error::ErrorKind;
    let text = err.render().to_string();
    if matches!(
        err.kind(),
        ErrorKind::MissingSubcommand | ErrorKind::DisplayHelpOnMissingArgumentOrSubcommand
    ) {
        return missing_command_line(&text);
    }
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

/// The line for a command line that stops before its (sub)command: which
/// ones are valid there. `text` is clap's rendered error, whose usage line
/// names the command path (`Usage: multicapture reproduce <COMMAND>`).
fn missing_command_line(text: &str) -> String {
    use clap::CommandFactory;
    let path: Vec<&str> = text
        .lines()
        .find_map(|l| l.trim().strip_prefix("Usage:"))
        .map(|u| {
            u.split_whitespace()
                .take_while(|w| !w.starts_with(['<', '[']))
                .collect()
        })
        .unwrap_or_default();
    if path.len() <= 1 {
        return format!("no command given; valid: {} (see --help)", command_list());
    }
    let mut cmd = Cli::command();
    for name in &path[1..] {
        match cmd.find_subcommand(name) {
            Some(sub) => cmd = sub.clone(),
            None => break,
        }
    }
    let names: Vec<&str> = cmd
        .get_subcommands()
        .map(|c| c.get_name())
        .filter(|&n| n != "help")
        .collect();
    format!(
        "{}: no command given; valid: {} (see {} --help)",
        path.join(" "),
        names.join(", "),
        path.join(" ")
    )
}

/// The commands, for the message when none is given: each subcommand, or
/// each of a group's subcommands after the group's name (`reproduce
/// table1`), as the parser defines them.
fn command_list() -> String {
    use clap::CommandFactory;
    let cli = Cli::command();
    let real = |c: &&clap::Command| c.get_name() != "help";
    let mut names = Vec::new();
    for c in cli.get_subcommands().filter(real) {
        let group: Vec<String> = c
            .get_subcommands()
            .filter(real)
            .map(|s| format!("{} {}", c.get_name(), s.get_name()))
            .collect();
        if group.is_empty() {
            names.push(c.get_name().to_string());
        } else {
            names.extend(group);
        }
    }
    names.join(", ")
}

/// Collapses newlines and runs of white space to single spaces.
fn one_line(s: &str) -> String {
    s.split_whitespace().collect::<Vec<_>>().join(" ")
}
