//! Where each panel goes, for drawing and for the mouse alike ([`layout`]).
//!
//! The screen is a header row, the panels, the command line and the footer. The panels are the
//! grid (left) beside a column of instruction, codebook and skills, over a row of
//! reconstruction and log. When the terminal is too small for every panel at its natural size,
//! they give up room in a fixed order ([`DEGRADE`]): the reconstruction/log row shrinks, then
//! the codebook, then the skills, then the reconstruction/log row folds to a one-line strip
//! with their titles, then the instruction shrinks, and the codebook, skills and instruction
//! fold in turn. A folded panel keeps its title row, so none vanishes without a trace; Tab (or a
//! click) focuses it and `z` maximises it. At 30 rows and more the command line has a frame;
//! below, it is one row.

use super::app::App;
use ratatui::layout::Rect;

/// A panel of the explorer, in focus order (Tab).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Panel {
    Grid,
    Instruction,
    Codebook,
    Skills,
    Recon,
    Log,
}

impl Panel {
    pub const ALL: [Panel; 6] = [
        Panel::Grid,
        Panel::Instruction,
        Panel::Codebook,
        Panel::Skills,
        Panel::Recon,
        Panel::Log,
    ];

    pub fn title(self) -> &'static str {
        match self {
            Panel::Grid => "Grid",
            Panel::Instruction => "Instruction",
            Panel::Codebook => "Codebook",
            Panel::Skills => "Skills",
            Panel::Recon => "Reconstruction",
            Panel::Log => "Log",
        }
    }

    /// The next panel in focus order (`back`: the previous one).
    pub fn cycle(self, back: bool) -> Panel {
        let i = Panel::ALL.iter().position(|&p| p == self).unwrap_or(0);
        let n = Panel::ALL.len();
        Panel::ALL[if back { (i + n - 1) % n } else { (i + 1) % n }]
    }
}

/// The rows given to the stacked parts of the panels, by index: instruction, codebook, skills,
/// and the reconstruction/log row.
const INSTR: usize = 0;
const CODEBOOK: usize = 1;
const SKILLS: usize = 2;
const BOTTOM: usize = 3;

/// Natural and smallest heights (a part folded to its title takes one row).
const IDEAL: [u16; 4] = [7, 11, 8, 10];
const MIN: [u16; 4] = [6, 7, 4, 5];

/// How room is given up: (part, folded) in order; `false` shrinks the part to [`MIN`], `true`
/// folds it to one row.
pub const DEGRADE: [(usize, bool); 8] = [
    (BOTTOM, false),
    (CODEBOOK, false),
    (SKILLS, false),
    (BOTTOM, true),
    (INSTR, false),
    (CODEBOOK, true),
    (SKILLS, true),
    (INSTR, true),
];

/// Where everything goes on a screen.
#[derive(Clone, Debug, PartialEq, Eq, Default)]
pub struct Areas {
    pub header: Rect,
    pub command: Rect,
    pub footer: Rect,
    /// Each panel's rectangle (empty when it has none, e.g. while another is maximised) and
    /// whether it is folded to its title row.
    pub panels: Vec<(Panel, Rect, bool)>,
}

impl Areas {
    pub fn rect(&self, p: Panel) -> Rect {
        self.panels
            .iter()
            .find(|(q, _, _)| *q == p)
            .map_or(Rect::default(), |&(_, r, _)| r)
    }

    pub fn folded(&self, p: Panel) -> bool {
        self.panels.iter().any(|&(q, _, f)| q == p && f)
    }

    /// The panel under a screen position.
    pub fn panel_at(&self, x: u16, y: u16) -> Option<Panel> {
        self.panels
            .iter()
            .find(|(_, r, _)| r.contains((x, y).into()))
            .map(|&(p, _, _)| p)
    }
}

/// Splits `r` into a top part of `h` rows and the rest.
fn split_v(r: Rect, h: u16) -> (Rect, Rect) {
    let h = h.min(r.height);
    (
        Rect::new(r.x, r.y, r.width, h),
        Rect::new(r.x, r.y + h, r.width, r.height - h),
    )
}

/// Splits `r` into a left part of `w` columns and the rest.
fn split_h(r: Rect, w: u16) -> (Rect, Rect) {
    let w = w.min(r.width);
    (
        Rect::new(r.x, r.y, w, r.height),
        Rect::new(r.x + w, r.y, r.width - w, r.height),
    )
}

/// The rows of the stacked parts in `height` rows: [`IDEAL`] given up in [`DEGRADE`] order;
/// rows left over go to the first part still open of reconstruction/log, skills, codebook.
fn heights(height: u16, skills_ideal: u16) -> ([u16; 4], [bool; 4]) {
    let mut h = IDEAL;
    h[SKILLS] = h[SKILLS].max(skills_ideal);
    let mut folded = [false; 4];
    let mut deficit = h.iter().sum::<u16>() as i32 - height as i32;
    for (part, fold) in DEGRADE {
        if deficit <= 0 {
            break;
        }
        let floor = if fold { 1 } else { MIN[part] };
        let cut = (h[part].saturating_sub(floor) as i32).min(if fold { i32::MAX } else { deficit });
        h[part] -= cut as u16;
        folded[part] |= fold;
        deficit -= cut;
    }
    // Rows left over (a fold frees a whole part) go to the first part still open.
    let spare = (-deficit).max(0) as u16;
    match [BOTTOM, SKILLS, CODEBOOK, INSTR]
        .into_iter()
        .find(|&p| !folded[p])
    {
        Some(p) => h[p] += spare,
        None => {
            h[INSTR] += spare;
            // A frame and one line of text fit in three rows.
            folded[INSTR] = h[INSTR] < 3;
        }
    }
    if deficit > 0 {
        // Not even the title rows fit: the parts get what there is, top to bottom.
        let mut left = height;
        for x in h.iter_mut() {
            *x = (*x).min(left);
            left -= *x;
        }
    }
    (h, folded)
}

/// Lays the screen out for `app`.
pub fn layout(area: Rect, app: &App) -> Areas {
    let mut a = Areas::default();
    if area.is_empty() {
        return a;
    }
    let command_h = if area.height >= 30 { 3 } else { 1 };
    let (header, rest) = split_v(area, 1);
    let (body, rest) = split_v(rest, rest.height.saturating_sub(command_h + 1));
    let (command, footer) = split_v(rest, command_h);
    a.header = header;
    a.command = command;
    a.footer = footer;
    if app.maximised {
        a.panels = Panel::ALL
            .iter()
            .map(|&p| {
                (
                    p,
                    if p == app.focus {
                        body
                    } else {
                        Rect::default()
                    },
                    false,
                )
            })
            .collect();
        return a;
    }
    let frame = app.live_frame.as_ref().or(app.view.frame.as_ref());
    // The grid with its frame and two legend rows; the skills take what the grid needs beyond
    // the instruction and codebook.
    let grid_w = frame.map_or(46, |g| (g.width as u16).saturating_mul(2).saturating_add(2));
    let grid_h = frame.map_or(24, |g| (g.height as u16).saturating_add(4));
    let skills_ideal = grid_h.saturating_sub(IDEAL[INSTR] + IDEAL[CODEBOOK]);
    let (h, folded) = heights(body.height, skills_ideal);
    let top_h = h[INSTR] + h[CODEBOOK] + h[SKILLS];
    let (top, bottom) = split_v(body, top_h);
    let (grid, right) = split_h(top, grid_w.min(top.width / 2).max(top.width.min(24)));
    let (instr, right) = split_v(right, h[INSTR]);
    let (codebook, skills) = split_v(right, h[CODEBOOK]);
    let recon_w = if folded[BOTTOM] {
        bottom.width / 2
    } else {
        (bottom.width as u32 * 42 / 100) as u16
    };
    let (recon, log) = split_h(bottom, recon_w);
    a.panels = vec![
        (Panel::Grid, grid, false),
        (Panel::Instruction, instr, folded[INSTR]),
        (Panel::Codebook, codebook, folded[CODEBOOK]),
        (Panel::Skills, skills, folded[SKILLS]),
        (Panel::Recon, recon, folded[BOTTOM]),
        (Panel::Log, log, folded[BOTTOM]),
    ];
    a
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn panels_give_up_room_in_the_stated_order_item3() {
        // Room for all: natural sizes, the rest to the reconstruction/log row.
        assert_eq!(heights(45, 8), ([7, 11, 8, 19], [false; 4]));
        // The log row shrinks first, then the codebook, then the skills.
        assert_eq!(heights(31, 8), ([7, 11, 8, 5], [false; 4]));
        assert_eq!(heights(27, 8), ([7, 7, 8, 5], [false; 4]));
        assert_eq!(heights(25, 8), ([7, 7, 6, 5], [false; 4]));
        // 80x24 (21 body rows): the log row folds to its titles, the skills keep the rest.
        assert_eq!(heights(21, 8), ([7, 7, 6, 1], [false, false, false, true]));
        // Then the instruction shrinks, and the panels fold one by one; never below a row.
        assert_eq!(heights(18, 8), ([6, 7, 4, 1], [false, false, false, true]));
        let (h, f) = heights(8, 8);
        assert_eq!(f, [false, true, true, true]);
        assert_eq!(h.iter().sum::<u16>(), 8);
        let (h, _) = heights(2, 8);
        assert_eq!(h.iter().sum::<u16>(), 2);
    }
}
