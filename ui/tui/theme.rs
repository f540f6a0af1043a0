//! The terminal explorer's colours and its panel frame: the kit's style table
//! ([`lcsd::frontend::style`]) as ratatui colours, and the accents of the TUI itself.

use lcsd::env::grid::Color as GColor;
use lcsd::frontend::style::{self, Rgb};
use ratatui::style::{Color, Modifier, Style};
use ratatui::text::Span;
use ratatui::widgets::{Block, BorderType};

pub const ACCENT: Color = Color::Rgb(95, 175, 255);
pub const DIM: Color = Color::Rgb(130, 130, 140);
pub const OK: Color = Color::Rgb(110, 210, 110);
pub const WARN: Color = Color::Rgb(240, 190, 60);
pub const BAD: Color = Color::Rgb(240, 90, 90);
/// Floor inside the agent's view, and outside it.
pub const SEEN_BG: Color = Color::Rgb(48, 48, 62);
pub const UNSEEN_BG: Color = Color::Rgb(16, 16, 20);

/// A colour of the kit's style table.
pub fn rgb(c: Rgb) -> Color {
    Color::Rgb(c.0, c.1, c.2)
}

/// MiniGrid's `COLORS` table.
pub fn minigrid_color(c: GColor) -> Color {
    rgb(style::minigrid_rgb(c))
}

/// A colour per skill code (the kit's palette, repeated beyond 20).
pub fn skill_color(k: u32) -> Color {
    rgb(style::skill_rgb(k))
}

/// A panel's frame and title; the focused panel's is bright, its title marked ▶.
pub fn panel(title: impl Into<String>, focused: bool) -> Block<'static> {
    let title = title.into();
    let (border, text) = if focused {
        (
            Style::new().fg(ACCENT).add_modifier(Modifier::BOLD),
            format!(" ▶ {title} "),
        )
    } else {
        (Style::new().fg(DIM), format!(" {title} "))
    };
    Block::bordered()
        .border_type(if focused {
            BorderType::Thick
        } else {
            BorderType::Rounded
        })
        .border_style(border)
        .title(Span::styled(
            text,
            Style::new().fg(ACCENT).add_modifier(Modifier::BOLD),
        ))
}
