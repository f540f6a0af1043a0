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
