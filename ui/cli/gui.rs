//! `lcsd gui`: the desktop explorer on a checkpoint and a dataset (the bundled sample data when
//! neither is named and it is found).

use super::explore::preload_lines;
use anyhow::Result;
use clap::Args;
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Args)]
pub struct GuiArgs {
    /// Load this checkpoint first (a run folder or its ckpt/).
    #[arg(long)]
    pub checkpoint: Option<PathBuf>,
    /// Load this dataset first.
    #[arg(long)]
    pub data: Option<PathBuf>,
    /// Start empty, even where sample_data/ is found.
    #[arg(long, conflicts_with_all = ["checkpoint", "data"])]
    pub empty: bool,
    /// A command line to run after loading (repeatable, in order), e.g. `--exec 'step 10'
    /// --exec codebook`.
    #[arg(long = "exec", value_name = "LINE")]
    pub exec: Vec<String>,
}

/// What the window loads first (the named checkpoint and data, else the bundled sample wherever
/// [`lcsd::sample_data::locate`] finds it) and the notes its log starts with (where it looked
/// when nothing was found).
pub fn startup_lines(a: &GuiArgs) -> (Vec<String>, Vec<String>) {
    let (mut lines, notes) = if a.empty {
        (Vec::new(), Vec::new())
    } else if a.checkpoint.is_some() || a.data.is_some() {
        (
            preload_lines(a.checkpoint.as_ref(), a.data.as_ref()),
            Vec::new(),
        )
    } else {
        super::explore::sample_preload(&lcsd::sample_data::locate())
    };
    lines.extend(a.exec.iter().cloned());
    (lines, notes)
}

#[cfg(feature = "gui")]
pub fn run(a: GuiArgs) -> Result<ExitCode> {
    let (lines, notes) = startup_lines(&a);
    lcsd_gui::run(lines, notes)
}

#[cfg(not(feature = "gui"))]
pub fn run(a: GuiArgs) -> Result<ExitCode> {
    let _ = startup_lines(&a);
    anyhow::bail!(
        "this lcsd was built without the GUI (feature `gui`); build it with `cargo build --release --features gui`, or use `lcsd explore` (terminal) or `lcsd serve` (the web explorer)"
    )
}
