//! The `multicapture` binary: everything is in the crate's library
//! ([`multicapture_cli::main`]).

fn main() {
    multicapture_cli::main()
}
