//! Integration tests of the `multicapture` binary: every subcommand end to
//! end on small simulated sensors, and every kind of bad input the issue
//! "bad input gets one clear line" lists (one line on stderr starting
//! `error: `, exit status 1, and no file created, changed or left behind).
//!
//! One test binary with modules (ripgrep style) so the binary under test is
//! linked once.

mod bad_input;
mod batch;
mod bench;
mod calibration;
mod fits;
mod guards;
mod happy;
mod help;
mod inputs;
mod raw;
mod reproducible;
mod util;
