//! The command-line subcommands of `lcsd`, one file each: the clap arguments of a subcommand and
//! the function that runs it. `ui/main.rs` holds the top-level parser and dispatches here.

pub mod babyai;
pub mod bench;
pub mod data;
pub mod eval;
pub mod experiment;
pub mod explore;
pub mod gui;
pub mod report;
pub mod serve;
pub mod train;

use lcsd::env::babyai::Level;

/// `value_parser` of a `--level` argument: the short name or the gym id, parsed once at the edge
/// (an unknown name is a usage error, with the closest level).
pub fn level_arg(s: &str) -> Result<Level, String> {
    Level::from_name(s).map_err(|e| e.to_string())
}
