//! The front ends' shared kit, free of any UI toolkit: the one key table ([`keys`]), the one
//! style table ([`style`]) and the one command-line editor ([`editor`]). The TUI (ratatui), the
//! GUI (egui, desktop and web) and the PNG reports turn these plain values into their own types,
//! so that a key, a colour or an editing rule is written once.

pub mod editor;
pub mod keys;
pub mod style;
