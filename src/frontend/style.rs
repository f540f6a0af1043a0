//! The one style table: the skill palette, MiniGrid's object colours and the heatmaps' viridis
//! scale, as RGB triples that the TUI (ratatui `Color::Rgb`), the GUI (`Color32`) and the PNG
//! reports (plotters `RGBColor`) turn into their own colour types.

use crate::env::grid::Color;

/// An sRGB colour.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct Rgb(pub u8, pub u8, pub u8);

/// A colour per skill code: matplotlib's tab20 with its ten strong colours first (Tableau 10),
/// then their light partners, so that the first ten codes (and a report's first ten runs) get
/// the most distinct colours.
pub const SKILL_PALETTE: [Rgb; 20] = [
    Rgb(31, 119, 180),
    Rgb(255, 127, 14),
    Rgb(44, 160, 44),
    Rgb(214, 39, 40),
    Rgb(148, 103, 189),
    Rgb(140, 86, 75),
    Rgb(227, 119, 194),
    Rgb(127, 127, 127),
    Rgb(188, 189, 34),
    Rgb(23, 190, 207),
    Rgb(174, 199, 232),
    Rgb(255, 187, 120),
    Rgb(152, 223, 138),
    Rgb(255, 152, 150),
    Rgb(197, 176, 213),
    Rgb(196, 156, 148),
    Rgb(247, 182, 210),
    Rgb(199, 199, 199),
    Rgb(219, 219, 141),
    Rgb(158, 218, 229),
];

/// Skill code `k`'s colour (the palette repeats beyond 20 codes).
pub fn skill_rgb(k: u32) -> Rgb {
    SKILL_PALETTE[k as usize % SKILL_PALETTE.len()]
}

/// MiniGrid's `COLORS` (`minigrid.core.constants`).
pub fn minigrid_rgb(c: Color) -> Rgb {
    match c {
        Color::Red => Rgb(255, 0, 0),
        Color::Green => Rgb(0, 255, 0),
        Color::Blue => Rgb(0, 0, 255),
        Color::Purple => Rgb(112, 39, 195),
        Color::Yellow => Rgb(255, 255, 0),
        Color::Grey => Rgb(100, 100, 100),
    }
}

/// The goal square (MiniGrid draws it in its green).
pub const GOAL: Rgb = Rgb(0, 255, 0);
/// Lava (MiniGrid's `(255, 128, 0)`).
pub const LAVA: Rgb = Rgb(255, 128, 0);
/// The agent's triangle (MiniGrid's red).
pub const AGENT: Rgb = Rgb(255, 0, 0);
/// Grid lines and walls (MiniGrid's grey).
pub const GRID_LINE: Rgb = Rgb(100, 100, 100);

/// Viridis (matplotlib's perceptually uniform, colour-blind-safe sequential map), sampled at 9
/// evenly spaced points.
const VIRIDIS: [(f64, f64, f64); 9] = [
    (68.0, 1.0, 84.0),
    (71.0, 44.0, 122.0),
    (59.0, 81.0, 139.0),
    (44.0, 113.0, 142.0),
    (33.0, 144.0, 141.0),
    (39.0, 173.0, 129.0),
    (92.0, 200.0, 99.0),
    (170.0, 220.0, 50.0),
    (253.0, 231.0, 37.0),
];

/// Viridis at `t` in [0, 1] (clamped; not finite: 0), interpolated linearly: the colour scale
/// of heatmaps in the GUI and the PNG reports.
pub fn viridis(t: f64) -> Rgb {
    let t = if t.is_finite() {
        t.clamp(0.0, 1.0)
    } else {
        0.0
    };
    let f = t * (VIRIDIS.len() - 1) as f64;
    let i = (f.floor() as usize).min(VIRIDIS.len() - 2);
    let u = f - i as f64;
    let (a, b) = (VIRIDIS[i], VIRIDIS[i + 1]);
    let mix = |p: f64, q: f64| (p + (q - p) * u).round().clamp(0.0, 255.0) as u8;
    Rgb(mix(a.0, b.0), mix(a.1, b.1), mix(a.2, b.2))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn minigrid_colours_are_minigrids_item4() {
        // minigrid 3.2.0, minigrid/core/constants.py: COLORS.
        let want = [
            (Color::Red, (255, 0, 0)),
            (Color::Green, (0, 255, 0)),
            (Color::Blue, (0, 0, 255)),
            (Color::Purple, (112, 39, 195)),
            (Color::Yellow, (255, 255, 0)),
            (Color::Grey, (100, 100, 100)),
        ];
        for (c, (r, g, b)) in want {
            assert_eq!(minigrid_rgb(c), Rgb(r, g, b), "{c:?}");
        }
        assert_eq!(GOAL, minigrid_rgb(Color::Green));
        assert_eq!(AGENT, minigrid_rgb(Color::Red));
        assert_eq!(GRID_LINE, minigrid_rgb(Color::Grey));
    }

    #[test]
    fn viridis_runs_from_purple_to_yellow_item4() {
        assert_eq!(viridis(0.0), Rgb(68, 1, 84));
        assert_eq!(viridis(0.5), Rgb(33, 144, 141));
        assert_eq!(viridis(1.0), Rgb(253, 231, 37));
        assert_eq!(viridis(7.0), viridis(1.0));
        assert_eq!(viridis(f64::NAN), viridis(0.0));
    }

    #[test]
    fn the_palette_starts_with_tableau_10_and_repeats_item4() {
        assert_eq!(skill_rgb(0), Rgb(31, 119, 180));
        assert_eq!(skill_rgb(9), Rgb(23, 190, 207));
        assert_eq!(skill_rgb(20), skill_rgb(0));
        let mut seen = SKILL_PALETTE.to_vec();
        seen.sort_by_key(|c| (c.0, c.1, c.2));
        seen.dedup();
        assert_eq!(seen.len(), 20, "the palette's colours are distinct");
    }
}
