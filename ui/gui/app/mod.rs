//! The explorer's egui app, shared by the desktop window (`lcsd gui`, eframe + glow) and the web
//! page (`ui/web`, the same code built for wasm32). It depends on `egui`, `egui_plot` and the
//! session core only, so it is tested without a display (egui_kittest, `ui/gui/tests.rs`).
//!
//! Like the terminal UI, it keeps state, input and drawing apart: every button, slider, click and
//! typed line becomes a command line of the session's one command language, submitted to a
//! [`Backend`] that owns the session; what is drawn is the latest [`SessionView`] it sent back.
//! A command typed into the GUI's command line does exactly what it does in a script.

pub mod backend;
mod compare;
mod console;
mod context;
pub mod embedding;
pub mod grid;
pub mod heatmap;
pub mod help;
mod panels;
mod recon;

pub use backend::{Backend, Event};

use egui::{Align, Color32, Key, Layout, RichText, Ui};
use lcsd::env::babyai::Level;
use lcsd::eval::{MapNorm, Outcome as EpisodeOutcome};
use lcsd::frontend::editor::LineEditor;
use lcsd::frontend::keys::{self, Action, Front, Row};
use lcsd::frontend::style;
use lcsd::session::{CodeUsage, Command, FrameView, Outcome, Progress, SessionView, WorkerEvent};

/// Accent colours (shared with the panels).
pub(crate) const ACCENT: Color32 = Color32::from_rgb(95, 175, 255);
pub(crate) const OK: Color32 = Color32::from_rgb(110, 210, 110);
pub(crate) const WARN: Color32 = Color32::from_rgb(240, 190, 60);
pub(crate) const BAD: Color32 = Color32::from_rgb(240, 90, 90);
pub(crate) const DIM: Color32 = Color32::from_rgb(150, 150, 160);

/// A colour per skill code (the kit's palette, repeated beyond 20 codes).
pub fn skill_color(k: u32) -> Color32 {
    grid::rgb(style::skill_rgb(k))
}

/// The egui key and Shift state that press a key of the table (`None`: egui cannot name it).
pub fn egui_key(k: keys::Key) -> Option<(Key, bool)> {
    Some(match k {
        keys::Key::Char(c) if c.is_ascii_alphabetic() => (
            Key::from_name(&c.to_ascii_uppercase().to_string())?,
            c.is_ascii_uppercase(),
        ),
        keys::Key::Char(c) => (Key::from_name(&c.to_string())?, false),
        keys::Key::Left => (Key::ArrowLeft, false),
        keys::Key::Right => (Key::ArrowRight, false),
        keys::Key::Home => (Key::Home, false),
        keys::Key::End => (Key::End, false),
        keys::Key::PageUp => (Key::PageUp, false),
        keys::Key::PageDown => (Key::PageDown, false),
        keys::Key::Enter => (Key::Enter, false),
        keys::Key::Esc => (Key::Escape, false),
        keys::Key::F(n) => (Key::from_name(&format!("F{n}"))?, false),
        keys::Key::Ctrl(_) => return None,
    })
}

/// The GUI's binding of a key press: the exact one, else (Shift held) the unshifted key's, as
/// Shift+r runs what r runs unless the table binds R.
fn gui_binding(key: Key, shift: bool) -> Option<&'static keys::Binding> {
    let find =
        |shift: bool| keys::bindings(Front::Gui).find(|b| egui_key(b.key) == Some((key, shift)));
    find(shift).or_else(|| if shift { find(false) } else { None })
}

/// The explorer's UI state: the latest session view, what is running, the text being typed and
/// what is selected. Nothing here is session state; that lives in the backend.
pub struct LcsdApp {
    backend: Box<dyn Backend>,
    /// The state to draw (after the last finished command).
    pub view: SessionView,
    /// Every finished command's outcome, in order.
    pub outcomes: Vec<Outcome>,
    /// The command running now, when it started (egui time), its progress and latest grid.
    pub running: Option<String>,
    started: f64,
    pub progress: Option<Progress>,
    live_frame: Option<FrameView>,
    /// The command line, its history and completion.
    pub command: LineEditor,
    /// The instruction box, and whether it holds an edit not yet applied.
    pub instruction: String,
    instruction_edited: bool,
    /// The seed box.
    seed: u64,
    /// The code clicked in the codebook chart or list, and where the dataset uses it.
    pub selected_code: Option<u32>,
    pub code_usage: Option<Result<CodeUsage, String>>,
    /// The word clicked in the heatmap and the codes where it is strongest.
    pub selected_word: Option<String>,
    pub word_codes: Vec<u32>,
    heat_norm: MapNorm,
    /// The export boxes' paths (absolute).
    pub export_path: String,
    pub codebook_export_path: String,
    /// Playing the frames: whether, at how many frames a second, when the last one was sent.
    pub playing: bool,
    pub play_fps: f32,
    play_last: f64,
    /// Scrubber positions waiting to be sent (coalesced while the session is busy).
    frame_target: Option<usize>,
    episode_target: Option<usize>,
    /// Screen rectangles of the codebook bars (code, rect), from the last frame.
    pub bar_rects: Vec<(u32, egui::Rect)>,
    /// What the heatmap drew in the last frame.
    pub heat: Option<heatmap::HeatLayout>,
    /// The timeline's labels (run codes and step numbers) and where they were drawn.
    pub timeline_labels: Vec<(String, egui::Rect)>,
    show_help: bool,
    /// The embedding and comparison windows.
    pub views: embedding::Views,
    /// A note shown in the header (e.g. the web page's loading state).
    pub banner: Option<String>,
    styled: bool,
    quit: bool,
}

impl LcsdApp {
    /// An app drawing the session that `backend` owns.
    pub fn new(mut backend: Box<dyn Backend>) -> LcsdApp {
        let mut view = None;
        for e in backend.poll() {
            if let Event::Session(WorkerEvent::Ready(v)) = e {
                view = Some(*v);
            }
        }
        let view = view.unwrap_or_else(|| lcsd::session::Session::new().view());
        LcsdApp {
            backend,
            seed: view.seed,
            instruction: view.instruction.clone().unwrap_or_default(),
            view,
            outcomes: Vec::new(),
            running: None,
            started: 0.0,
            progress: None,
            live_frame: None,
            command: LineEditor::new(),
            instruction_edited: false,
            selected_code: None,
            code_usage: None,
            selected_word: None,
            word_codes: Vec::new(),
            heat_norm: MapNorm::PerCode,
            export_path: default_export_path("heatmap.png"),
            codebook_export_path: default_export_path("codebook.png"),
            playing: false,
            play_fps: 4.0,
            play_last: 0.0,
            frame_target: None,
            episode_target: None,
            bar_rects: Vec::new(),
            heat: None,
            timeline_labels: Vec::new(),
            show_help: false,
            views: embedding::Views::default(),
            banner: None,
            styled: false,
            quit: false,
        }
    }

    /// Queues a command line on the session.
    pub fn submit(&mut self, line: &str) {
        let line = line.trim();
        if !line.is_empty() {
            self.backend.submit(line.to_string());
        }
    }

    /// Whether commands or questions are queued or running.
    pub fn busy(&self) -> bool {
        self.backend.pending() > 0 || self.frame_target.is_some() || self.episode_target.is_some()
    }

    /// Whether `quit` was applied.
    #[cfg(test)]
    pub fn quit_requested(&self) -> bool {
        self.quit
    }

    /// Handles what the backend reported, then sends a waiting scrubber position.
    pub fn pump(&mut self, now: f64) {
        for e in self.backend.poll() {
            self.on_event(e, now);
        }
        if self.backend.pending() == 0 {
            if let Some(k) = self.episode_target.take() {
                self.submit(&format!("episode {k}"));
            } else if let Some(f) = self.frame_target.take() {
                self.submit(&format!("frame {f}"));
            }
        }
    }

    fn on_event(&mut self, e: Event, now: f64) {
        match e {
            Event::Session(WorkerEvent::Ready(v)) => self.view = *v,
            Event::Session(WorkerEvent::Started { line }) => {
                self.running = Some(line);
                self.started = now;
                self.progress = None;
                self.live_frame = None;
            }
            Event::Session(WorkerEvent::Progress(p)) => {
                if let Some(f) = &p.frame {
                    self.live_frame = Some(f.clone());
                }
                self.progress = Some(p);
            }
            Event::Session(WorkerEvent::Finished { outcome, view, .. }) => {
                self.view = *view;
                self.running = None;
                self.progress = None;
                self.live_frame = None;
                if !self.instruction_edited {
                    self.instruction = self.view.instruction.clone().unwrap_or_default();
                }
                self.seed = self.view.seed;
                if outcome.is_ok() && outcome.command.starts_with("load ") {
                    self.selected_code = None;
                    self.code_usage = None;
                }
                // The report of a `code N` about the code still selected (one about a code no
                // longer selected is stale).
                if let Some(n) = outcome.command.strip_prefix("code ") {
                    // A typed `code N` (nothing queued after it) selects N as a click does.
                    let typed = n.parse().ok().filter(|_| outcome.is_ok() && !self.busy());
                    if typed.is_some() && typed != self.selected_code {
                        self.clear_word();
                        self.selected_code = typed;
                    }
                    if n.parse().ok() == self.selected_code {
                        self.code_usage = Some(match &self.view.code {
                            Some(u) if outcome.is_ok() => Ok(u.clone()),
                            _ => Err(outcome.lines.join(" ")),
                        });
                    }
                }
                if outcome.is_ok() && outcome.command.starts_with("load ") {
                    self.clear_word();
                }
                if self.view.quit {
                    self.quit = true;
                }
                embedding::on_outcome(self, &outcome);
                self.outcomes.push(outcome);
            }
        }
    }

    /// Selects a code: lists the instructions and dataset steps that use it (`code N`, sent to
    /// the session when a dataset is loaded).
    pub fn select_code(&mut self, code: u32) {
        if self.selected_code == Some(code) && self.code_usage.is_some() {
            return;
        }
        self.selected_code = Some(code);
        self.code_usage = None;
        if self.view.data.is_some() {
            self.submit(&Command::Code(code).to_string());
        }
    }

    /// The codes to highlight: the selected one and the selected word's.
    pub fn highlighted_codes(&self) -> Vec<u32> {
        let mut out = self.word_codes.clone();
        if let Some(k) = self.selected_code {
            if !out.contains(&k) {
                out.push(k);
            }
        }
        out
    }

    /// The agent's cells, in the shown rollout or episode, at the steps where a highlighted code
    /// was in force (each once, in step order).
    pub fn lit_cells(&self) -> Vec<(i32, i32)> {
        let lit = self.highlighted_codes();
        if lit.is_empty() {
            return Vec::new();
        }
        let skills: Vec<Option<u32>> = match (&self.view.episode, self.view.focus) {
            (Some(e), lcsd::session::Focus::Episode) => e
                .skills
                .as_ref()
                .map(|s| s.iter().map(|&k| Some(k)).collect())
                .unwrap_or_default(),
            _ => self.view.rollout_steps.iter().map(|s| s.skill).collect(),
        };
        let mut out = Vec::new();
        for (i, s) in skills.iter().enumerate() {
            if let (Some(k), Some(&c)) = (s, self.view.trail.get(i)) {
                if lit.contains(k) && !out.contains(&c) {
                    out.push(c);
                }
            }
        }
        out
    }

    /// Forgets the selected word (a code is being selected instead).
    pub fn clear_word(&mut self) {
        self.selected_word = None;
        self.word_codes.clear();
    }

    /// The step the running rollout has reached, while a command streams its grid.
    pub fn live_step(&self) -> Option<usize> {
        self.running.as_ref()?;
        self.live_frame.as_ref().map(|f| f.step_count as usize)
    }

    /// Plays the frames: one `frame +1` every `1 / play_fps` seconds while the session is idle,
    /// stopping at the last frame.
    fn play(&mut self, ui: &Ui, now: f64) {
        if !self.playing {
            return;
        }
        let period = 1.0 / self.play_fps.clamp(0.5, 30.0) as f64;
        if !self.busy() && self.running.is_none() {
            if self.view.frame_index + 1 >= self.view.frame_count {
                self.playing = false;
                return;
            }
            if now - self.play_last >= period {
                self.play_last = now;
                self.submit("frame +1");
            }
        }
        let wait = (self.play_last + period - now).clamp(0.01, period);
        ui.ctx()
            .request_repaint_after(std::time::Duration::from_secs_f64(wait));
    }

    fn submit_instruction(&mut self) {
        let t = self.instruction.trim().to_string();
        let cmd = Command::Instr((!t.is_empty()).then_some(t));
        self.instruction_edited = false;
        self.submit(&cmd.to_string());
    }

    fn submit_command_line(&mut self) {
        if let Some(t) = self.command.submit() {
            self.submit(&t);
        }
    }

    /// Draws the whole app into `ui` (the window's root), handling events first.
    pub fn ui(&mut self, ui: &mut Ui) {
        if !self.styled {
            // The colours are chosen for a dark background, whatever the system prefers, so
            // that the desktop window and the web page look the same.
            ui.ctx().set_theme(egui::Theme::Dark);
            self.styled = true;
        }
        let now = ui.input(|i| i.time);
        self.pump(now);
        if self.busy() || self.running.is_some() {
            // Keep the spinner and live frames moving; inline backends run one job per frame.
            ui.ctx()
                .request_repaint_after(std::time::Duration::from_millis(40));
        }
        self.shortcuts(ui);
        self.play(ui, now);

        egui::Panel::top("header").show(ui, |ui| self.header(ui, now));
        egui::Panel::left("world")
            .resizable(true)
            .default_size(430.0)
            .min_size(300.0)
            .show(ui, |ui| {
                egui::ScrollArea::vertical()
                    .id_salt("world-scroll")
                    .auto_shrink([false, false])
                    .show(ui, |ui| self.world(ui));
            });
        // After the left panel, so that the world panel has the window's whole height.
        egui::Panel::bottom("console")
            .resizable(true)
            .default_size(200.0)
            .min_size(110.0)
            .show(ui, |ui| self.console(ui));
        egui::CentralPanel::default().show(ui, |ui| {
            ui.columns(2, |cols| {
                egui::ScrollArea::vertical()
                    .id_salt("analysis-left")
                    .auto_shrink([false, false])
                    .show(&mut cols[0], |ui| {
                        panels::codebook(self, ui);
                        ui.add_space(8.0);
                        panels::code_details(self, ui);
                    });
                egui::ScrollArea::vertical()
                    .id_salt("analysis-right")
                    .auto_shrink([false, false])
                    .show(&mut cols[1], |ui| {
                        panels::timeline(self, ui);
                        ui.add_space(8.0);
                        recon::panel(self, ui);
                        if self.view.context.is_some() {
                            ui.add_space(8.0);
                            context::panel(self, ui);
                        }
                        ui.add_space(8.0);
                        heatmap::heatmap(self, ui);
                    });
            });
        });

        if self.show_help {
            help::window(ui.ctx(), &mut self.show_help);
        }
        embedding::windows(self, ui.ctx());
        if self.quit {
            ui.ctx().send_viewport_cmd(egui::ViewportCommand::Close);
        }
    }

    /// The key table's GUI keys, when no text box has the keyboard.
    fn shortcuts(&mut self, ui: &Ui) {
        if ui.ctx().egui_wants_keyboard_input() {
            return;
        }
        let pressed: Vec<&keys::Binding> = ui.input(|i| {
            i.events
                .iter()
                .filter_map(|e| match e {
                    egui::Event::Key {
                        key,
                        pressed: true,
                        modifiers,
                        ..
                    } if !modifiers.ctrl && !modifiers.alt && !modifiers.command => {
                        gui_binding(*key, modifiers.shift)
                    }
                    _ => None,
                })
                .collect()
        });
        for b in pressed {
            self.perform(b.action);
        }
    }

    /// Does what a key or button of the table does.
    fn perform(&mut self, a: Action) {
        match a {
            Action::Line(line) => self.submit(line),
            Action::Edit(text) => self.command.set(text),
            Action::Cancel => self.backend.cancel(),
            Action::Help => self.show_help = true,
            Action::PlayPause => {
                self.playing = !self.playing;
                self.play_last = f64::NEG_INFINITY;
            }
            Action::Quit => self.submit("quit"),
            // The log scrolls with the wheel and its scroll bar.
            Action::ScrollBack | Action::ScrollForward => {}
        }
    }

    fn header(&mut self, ui: &mut Ui, now: f64) {
        ui.horizontal_wrapped(|ui| {
            ui.heading(RichText::new("lcsd explorer").color(ACCENT).strong());
            ui.separator();
            match &self.view.checkpoint {
                Some(c) => {
                    ui.label(RichText::new(format!("{} checkpoint", c.method)).strong())
                        .on_hover_text(format!(
                            "{}\niteration {}, {} codes, text encoder {}, trained on {}, observations {}",
                            c.path, c.iteration, c.num_codes, c.encoder, c.trained_on, c.obs
                        ));
                    ui.label(RichText::new(short_path(&c.path)).color(DIM));
                }
                None => {
                    ui.label(RichText::new("no checkpoint").color(WARN));
                }
            }
            ui.separator();
            match &self.view.data {
                Some(d) => {
                    ui.label(RichText::new(format!("data: {} episodes", d.episodes)).strong())
                        .on_hover_text(format!(
                            "{}\n{}, {} steps, {} distinct instructions",
                            d.path, d.level, d.steps, d.instructions
                        ));
                    ui.label(RichText::new(short_path(&d.path)).color(DIM));
                }
                None => {
                    ui.label(RichText::new("no dataset").color(WARN));
                }
            }
            ui.separator();
            ui.label(format!("sampler {}", self.view.sampler));
            if let Some(b) = &self.banner {
                ui.separator();
                ui.label(RichText::new(b).color(WARN));
            }
            ui.with_layout(Layout::right_to_left(Align::Center), |ui| {
                if ui.button("Help").on_hover_text("every command").clicked() {
                    self.show_help = !self.show_help;
                }
                if let Some(line) = &self.running {
                    if ui.button("Cancel").on_hover_text("stop the running command (Esc)").clicked() {
                        self.backend.cancel();
                    }
                    let p = self.progress.as_ref();
                    let text = match p {
                        Some(p) if p.total > 0 => {
                            format!("{}: {} / {}", p.task, p.done, p.total)
                        }
                        Some(p) => p.task.clone(),
                        None => format!("{line} ({:.1} s)", (now - self.started).max(0.0)),
                    };
                    ui.add(
                        egui::ProgressBar::new(p.map_or(0.0, |p| p.fraction() as f32))
                            .desired_width(260.0)
                            .animate(true)
                            .text(text),
                    );
                    let note = if self.backend.is_inline() {
                        " (the page waits for it)"
                    } else {
                        ""
                    };
                    ui.label(RichText::new(format!("running {line}{note}")).color(WARN));
                } else if self.backend.pending() > 0 {
                    ui.spinner();
                }
            });
        });
    }

    /// The grid, its scrubber, the mission and instruction, the frequent commands.
    fn world(&mut self, ui: &mut Ui) {
        let focus_episode = self.view.focus == lcsd::session::Focus::Episode;
        ui.horizontal(|ui| {
            ui.label(
                RichText::new(if focus_episode {
                    "Dataset episode"
                } else {
                    "Rollout"
                })
                .strong(),
            );
            if focus_episode {
                if let Some(e) = &self.view.episode {
                    ui.label(
                        RichText::new(format!("{} of {}, seed {}", e.index, e.of, e.seed))
                            .color(DIM),
                    );
                }
            } else {
                ui.label(
                    RichText::new(format!("{} seed {}", self.view.level, self.view.seed))
                        .color(DIM),
                );
            }
        });
        let frame = self
            .live_frame
            .as_ref()
            .or(self.view.frame.as_ref())
            .cloned();
        match &frame {
            Some(f) => {
                // Leave room below the grid for the controls in the window's height.
                let side = (ui.ctx().content_rect().height() - 470.0).clamp(220.0, 460.0);
                let lit = self.lit_cells();
                let color = match self.highlighted_codes().as_slice() {
                    [k] => skill_color(*k),
                    _ => Color32::WHITE,
                };
                grid::show(ui, f, side, &lit, color);
            }
            None => {
                ui.label("(no grid: the dataset's level cannot be generated here)");
            }
        }
        // The frame scrubber; while a run streams its grid, it follows the live step.
        let count = self.view.frame_count.max(1);
        let live = if focus_episode {
            None
        } else {
            self.live_step()
        };
        ui.horizontal_wrapped(|ui| {
            for (button, b) in keys::buttons(Row::Frames) {
                let tip = format!("{} ({})", b.help, b.key.label());
                if ui.button(button.label).on_hover_text(tip).clicked() {
                    self.perform(b.action);
                }
            }
            match live {
                Some(n) => {
                    let mut f = n;
                    ui.add_enabled(false, egui::Slider::new(&mut f, 0..=n.max(1)).text("frame"));
                }
                None => {
                    let mut f = self.frame_target.unwrap_or(self.view.frame_index);
                    let r = ui.add(
                        egui::Slider::new(&mut f, 0..=count - 1)
                            .text("frame")
                            .clamping(egui::SliderClamping::Always),
                    );
                    if r.changed() && f != self.view.frame_index {
                        self.playing = false;
                        self.frame_target = Some(f);
                    }
                }
            }
        });
        ui.horizontal(|ui| {
            let at_end = self.view.frame_index + 1 >= count;
            let (label, tip) = if self.playing {
                ("Pause", "stop playing the frames")
            } else {
                (
                    "Play",
                    "show the frames one after another (from the first when at the last)",
                )
            };
            if ui
                .add_enabled(live.is_none() && count > 1, egui::Button::new(label))
                .on_hover_text(tip)
                .clicked()
            {
                self.playing = !self.playing;
                if self.playing {
                    self.play_last = f64::NEG_INFINITY;
                    if at_end {
                        self.submit("frame first");
                    }
                }
            }
            let speed = ui.label("speed");
            ui.add(
                egui::Slider::new(&mut self.play_fps, 0.5..=30.0)
                    .logarithmic(true)
                    .suffix(" frames/s")
                    .max_decimals(1),
            )
            .labelled_by(speed.id);
        });
        // The frequent commands.
        ui.horizontal_wrapped(|ui| {
            for (button, b) in keys::buttons(Row::Commands) {
                let tip = format!("{} (key {})", b.action.command(), b.key.label());
                if ui.button(button.label).on_hover_text(tip).clicked() {
                    self.perform(b.action);
                }
            }
        });
        let mut status = match live {
            Some(n) => format!("step {n} (running)"),
            None if count == 1 => "frame 0, the start (no steps yet)".to_string(),
            None => format!("frame {} of {}", self.view.frame_index, count - 1),
        };
        if live.is_none() {
            if let Some(a) = &self.view.frame_action {
                status.push_str(&format!(" · next action {a}"));
            }
            if let Some(k) = self.view.frame_skill {
                status.push_str(&format!(" · skill z{k}"));
            }
        }
        if let Some(f) = &frame {
            status.push_str(&format!(
                " · agent ({}, {}) facing {}",
                f.agent.0,
                f.agent.1,
                grid::heading_name(f.agent_dir)
            ));
        }
        ui.horizontal_wrapped(|ui| {
            ui.label(RichText::new(status).color(DIM));
            if let Some(f) = &frame {
                if let Some(c) = &f.carrying {
                    ui.label(RichText::new("carrying").color(DIM));
                    grid::show_object(ui, c, 16.0);
                    ui.label(RichText::new(grid::describe(c)).color(DIM));
                }
            }
        });
        ui.horizontal(|ui| {
            let (text, color) = match self.view.rollout_outcome {
                None => (
                    format!(
                        "running · step {} of at most {}",
                        self.live_step().unwrap_or(self.view.rollout_steps.len()),
                        self.view.max_steps
                    ),
                    DIM,
                ),
                Some(EpisodeOutcome::Success) => (
                    format!(
                        "SUCCESS after {} steps · reward {:.3}",
                        self.view.rollout_steps.len(),
                        self.view.rollout_reward
                    ),
                    OK,
                ),
                Some(EpisodeOutcome::Failure) => (
                    format!("FAILURE after {} steps", self.view.rollout_steps.len()),
                    BAD,
                ),
                Some(EpisodeOutcome::Truncated) => (
                    format!("TRUNCATED at the step limit {}", self.view.max_steps),
                    WARN,
                ),
            };
            ui.label(RichText::new("rollout").strong());
            ui.label(RichText::new(text).color(color));
        });
        if focus_episode || self.view.episode.is_some() {
            ui.horizontal(|ui| {
                let mut rollout = !focus_episode;
                if ui
                    .selectable_value(&mut rollout, true, "show rollout")
                    .clicked()
                    && focus_episode
                {
                    self.submit("show rollout");
                }
                if ui
                    .selectable_value(&mut rollout, false, "show episode")
                    .clicked()
                    && !focus_episode
                {
                    self.submit("show episode");
                }
            });
        }
        ui.separator();

        // Mission and instruction.
        ui.label(RichText::new("Mission").strong())
            .on_hover_text("the level's own mission: success is judged on it");
        ui.label(RichText::new(&self.view.mission).color(ACCENT));
        let label = ui
            .label(RichText::new("Instruction").strong())
            .on_hover_text("what the policy is conditioned on (empty: the mission)");
        let mut submit = false;
        ui.horizontal(|ui| {
            let r = ui
                .add(
                    egui::TextEdit::singleline(&mut self.instruction)
                        .id_salt("instruction")
                        .hint_text("type an instruction (empty: the mission)")
                        .desired_width(ui.available_width() - 60.0),
                )
                .labelled_by(label.id);
            if r.changed() {
                self.instruction_edited = true;
            }
            if r.lost_focus() && ui.input(|i| i.key_pressed(Key::Enter)) {
                submit = true;
            }
            if ui
                .button("Use")
                .on_hover_text("instr \"TEXT\": condition on it and reset")
                .clicked()
            {
                submit = true;
            }
        });
        if submit {
            self.submit_instruction();
        }
        match &self.view.instruction {
            Some(t) => ui.label(RichText::new(format!("conditioned on: {t}")).color(DIM)),
            None => ui.label(RichText::new("conditioned on the mission").color(DIM)),
        };
        ui.separator();

        ui.horizontal_wrapped(|ui| {
            let current = self.view.level.clone();
            egui::ComboBox::from_label("level")
                .selected_text(current.as_str())
                .width(150.0)
                .show_ui(ui, |ui| {
                    for l in Level::ALL {
                        let name = l.short_name();
                        if ui.selectable_label(name == current, name).clicked() && name != current {
                            self.submit(&format!("level {name}"));
                        }
                    }
                });
            let seed_label = ui.label("seed");
            let r = ui
                .add(egui::DragValue::new(&mut self.seed).range(0..=u32::MAX as u64))
                .labelled_by(seed_label.id);
            if (r.drag_stopped() || (r.changed() && !r.dragged())) && self.seed != self.view.seed {
                self.submit(&format!("seed {}", self.seed));
            }
            egui::ComboBox::from_label("sampler")
                .selected_text(self.view.sampler.as_str())
                .show_ui(ui, |ui| {
                    for (label, line) in [
                        ("checkpoint default", "sampler default"),
                        ("DDIM 5", "sampler ddim 5"),
                        ("DDIM 10", "sampler ddim 10"),
                        ("DDIM 25", "sampler ddim 25"),
                        ("DDPM", "sampler ddpm"),
                    ] {
                        if ui.selectable_label(false, label).clicked() {
                            self.submit(line);
                        }
                    }
                });
        });
        // The dataset episode scrubber.
        if let Some(d) = &self.view.data {
            let n = d.episodes.max(1);
            ui.horizontal(|ui| {
                let shown = self.view.episode.as_ref().map_or(0, |e| e.index);
                let mut k = self.episode_target.unwrap_or(shown);
                let r = ui.add(
                    egui::Slider::new(&mut k, 0..=n - 1)
                        .text("dataset episode")
                        .clamping(egui::SliderClamping::Always),
                );
                if r.changed() && (self.view.episode.is_none() || k != shown) {
                    self.episode_target = Some(k);
                }
            });
            if let Some(e) = &self.view.episode {
                ui.label(
                    RichText::new(format!(
                        "episode {}: {} ({} steps, {})",
                        e.index,
                        e.instruction,
                        e.actions.len(),
                        if e.success {
                            "success"
                        } else {
                            "not successful"
                        }
                    ))
                    .color(DIM),
                );
            }
        }
    }
}

/// `p` made absolute against the current folder (as typed where that fails, e.g. on the web).
pub fn absolute_path(p: &str) -> String {
    let p = p.trim();
    std::path::absolute(p)
        .map(|a| a.display().to_string())
        .unwrap_or_else(|_| p.to_string())
}

/// An export box's first path: `name` in the current folder, absolute.
fn default_export_path(name: &str) -> String {
    absolute_path(name)
}

/// The last two components of a path, for the header.
fn short_path(p: &str) -> String {
    let parts: Vec<&str> = p.trim_end_matches('/').rsplit('/').take(2).collect();
    parts.into_iter().rev().collect::<Vec<_>>().join("/")
}
