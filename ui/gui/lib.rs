//! The explorer's GUI (package `lcsd-gui`): the egui app of [`app`], shared by the desktop
//! window ([`run`], `lcsd gui`: eframe drawn with OpenGL through glow, the session on a
//! background thread) and the web page (`ui/web`, the same app built for wasm32, served by
//! `lcsd serve`). The window is native only; for wasm32 this crate is the app alone.

pub mod app;
#[cfg(test)]
mod tests;
#[cfg(test)]
mod tests_emb;
#[cfg(test)]
mod tests_recon;
#[cfg(test)]
mod tests_views;

#[cfg(not(target_arch = "wasm32"))]
pub use window::run;

#[cfg(not(target_arch = "wasm32"))]
mod window;
