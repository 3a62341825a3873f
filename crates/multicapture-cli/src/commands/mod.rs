//! One module per subcommand.

pub mod batch;
pub mod demo;
pub mod evaluate;
pub mod info;
pub mod reconstruct;
pub mod reproduce;
pub mod simulate;
