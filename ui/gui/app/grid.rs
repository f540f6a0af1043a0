//! The grid drawn as MiniGrid draws it (`minigrid.utils.rendering`): its colours, its object
//! shapes in tile coordinates, the agent as a red triangle pointing along its heading, and the
//! cells of the agent's view lightened by 30%.

use egui::{pos2, vec2, Color32, CornerRadius, Painter, Pos2, Rect, Sense, Shape, Stroke, Ui};
use lcsd::env::grid::{Color, DoorState, ObjType};
use lcsd::frontend::style::{self, Rgb};
use lcsd::session::{CellView, FrameView};

/// A colour of the kit's style table.
pub const fn rgb(c: Rgb) -> Color32 {
    Color32::from_rgb(c.0, c.1, c.2)
}

/// MiniGrid's `COLORS`.
pub fn minigrid_rgb(c: Color) -> Color32 {
    rgb(style::minigrid_rgb(c))
}

const GRID_LINE: Color32 = rgb(style::GRID_LINE);
const LAVA: Color32 = rgb(style::LAVA);
const AGENT: Color32 = rgb(style::AGENT);

/// `highlight_img`: 30% of the way to white.
fn lighten(c: Color32) -> Color32 {
    let f = |v: u8| v + ((255 - v) as f32 * 0.3).round() as u8;
    Color32::from_rgb(f(c.r()), f(c.g()), f(c.b()))
}

fn scale(c: Color32, k: f32) -> Color32 {
    let f = |v: u8| (v as f32 * k).round() as u8;
    Color32::from_rgb(f(c.r()), f(c.g()), f(c.b()))
}

/// Paints into one tile with MiniGrid's fractional coordinates, lightening when highlighted.
struct Tile<'a> {
    p: &'a Painter,
    r: Rect,
    lit: bool,
}

impl Tile<'_> {
    fn col(&self, c: Color32) -> Color32 {
        if self.lit {
            lighten(c)
        } else {
            c
        }
    }

    fn at(&self, x: f32, y: f32) -> Pos2 {
        pos2(
            self.r.min.x + x * self.r.width(),
            self.r.min.y + y * self.r.height(),
        )
    }

    /// `point_in_rect(xmin, xmax, ymin, ymax)`.
    fn rect(&self, x0: f32, x1: f32, y0: f32, y1: f32, c: Color32) {
        self.p.rect_filled(
            Rect::from_min_max(self.at(x0, y0), self.at(x1, y1)),
            CornerRadius::ZERO,
            self.col(c),
        );
    }

    /// `point_in_circle(cx, cy, r)`.
    fn circle(&self, cx: f32, cy: f32, r: f32, c: Color32) {
        self.p
            .circle_filled(self.at(cx, cy), r * self.r.width(), self.col(c));
    }
}

fn paint_cell(t: &Tile<'_>, c: &CellView) {
    let color = c.color.map(minigrid_rgb).unwrap_or(Color32::GRAY);
    let black = Color32::BLACK;
    match c.kind {
        ObjType::Wall => t.rect(0.0, 1.0, 0.0, 1.0, color),
        ObjType::Floor => t.rect(0.031, 1.0, 0.031, 1.0, scale(color, 0.5)),
        ObjType::Goal => t.rect(0.0, 1.0, 0.0, 1.0, Color32::from_rgb(0, 255, 0)),
        ObjType::Lava => {
            t.rect(0.0, 1.0, 0.0, 1.0, LAVA);
            for i in 0..3 {
                let y = 0.3 + 0.2 * i as f32;
                let pts: Vec<Pos2> = (0..=4)
                    .map(|k| {
                        let x = 0.1 + 0.2 * k as f32;
                        t.at(x, if k % 2 == 0 { y } else { y + 0.03 })
                    })
                    .collect();
                t.p.add(Shape::line(pts, Stroke::new(t.r.width() * 0.03, black)));
            }
        }
        ObjType::Door => match c.door.unwrap_or(DoorState::Closed) {
            DoorState::Open => {
                t.rect(0.88, 1.0, 0.0, 1.0, color);
                t.rect(0.92, 0.96, 0.04, 0.96, black);
            }
            DoorState::Locked => {
                t.rect(0.0, 1.0, 0.0, 1.0, color);
                t.rect(0.06, 0.94, 0.06, 0.94, scale(color, 0.45));
                t.rect(0.52, 0.75, 0.50, 0.56, color);
            }
            DoorState::Closed => {
                t.rect(0.0, 1.0, 0.0, 1.0, color);
                t.rect(0.04, 0.96, 0.04, 0.96, black);
                t.rect(0.08, 0.92, 0.08, 0.92, color);
                t.rect(0.12, 0.88, 0.12, 0.88, black);
                t.circle(0.75, 0.50, 0.08, color);
            }
        },
        ObjType::Key => {
            t.rect(0.50, 0.63, 0.31, 0.88, color);
            t.rect(0.38, 0.50, 0.59, 0.66, color);
            t.rect(0.38, 0.50, 0.81, 0.88, color);
            t.circle(0.56, 0.28, 0.190, color);
            t.circle(0.56, 0.28, 0.064, black);
        }
        ObjType::Ball => t.circle(0.5, 0.5, 0.31, color),
        ObjType::Box => {
            t.rect(0.12, 0.88, 0.12, 0.88, color);
            t.rect(0.18, 0.82, 0.18, 0.82, black);
            t.rect(0.16, 0.84, 0.47, 0.53, color);
        }
        ObjType::Empty | ObjType::Unseen | ObjType::Agent => {}
    }
}

/// The agent's triangle, `(0.12, 0.19) (0.87, 0.50) (0.12, 0.81)` turned by `dir` quarter turns.
fn paint_agent(t: &Tile<'_>, dir: u8) {
    let c = t.r.center();
    let a = std::f32::consts::FRAC_PI_2 * (dir & 3) as f32;
    let (s, co) = a.sin_cos();
    let pts = [(0.12, 0.19), (0.87, 0.50), (0.12, 0.81)]
        .into_iter()
        .map(|(x, y)| {
            let v = t.at(x, y) - c;
            c + vec2(v.x * co - v.y * s, v.x * s + v.y * co)
        })
        .collect();
    t.p.add(Shape::convex_polygon(pts, t.col(AGENT), Stroke::NONE));
}

/// A short name for a cell's content (`red key`, `open blue door`, `wall`).
pub fn describe(c: &CellView) -> String {
    let color = c.color.map(|c| c.name()).unwrap_or("");
    match c.kind {
        ObjType::Empty => "floor".into(),
        ObjType::Wall => "wall".into(),
        ObjType::Door => format!(
            "{} {color} door",
            c.door.map(|d| d.name()).unwrap_or("closed")
        ),
        k => format!("{color} {}", k.name()).trim().to_string(),
    }
}

/// Draws `frame` in a square area as wide as `ui` allows (at most `max_side` points), the cells
/// `lit` outlined in `lit_color` (the cells where the selected codes were in force); hovering a
/// cell names it. Returns the drawn rectangle.
pub fn show(
    ui: &mut Ui,
    frame: &FrameView,
    max_side: f32,
    lit: &[(i32, i32)],
    lit_color: Color32,
) -> Rect {
    let (w, h) = (frame.width.max(1), frame.height.max(1));
    let side = ui.available_width().min(max_side).max(80.0);
    let tile = (side / w.max(h) as f32).floor().max(4.0);
    let size = vec2(tile * w as f32, tile * h as f32);
    let (resp, painter) = ui.allocate_painter(size, Sense::hover());
    let origin = resp.rect.min;
    painter.rect_filled(resp.rect, CornerRadius::ZERO, Color32::BLACK);
    for y in 0..frame.height {
        for x in 0..frame.width {
            let r = Rect::from_min_size(
                origin + vec2(x as f32 * tile, y as f32 * tile),
                vec2(tile, tile),
            );
            let lit = frame.visible[y * frame.width + x];
            let t = Tile {
                p: &painter,
                r,
                lit,
            };
            t.rect(0.0, 1.0, 0.0, 1.0, Color32::BLACK);
            t.rect(0.0, 0.031, 0.0, 1.0, GRID_LINE);
            t.rect(0.0, 1.0, 0.0, 0.031, GRID_LINE);
            if let Some(c) = frame.cell(x, y) {
                paint_cell(&t, c);
            }
            if (x as i32, y as i32) == frame.agent {
                paint_agent(&t, frame.agent_dir);
            }
        }
    }
    for &(x, y) in lit {
        if x >= 0 && y >= 0 && (x as usize) < frame.width && (y as usize) < frame.height {
            let r = Rect::from_min_size(
                origin + vec2(x as f32 * tile, y as f32 * tile),
                vec2(tile, tile),
            );
            painter.rect_stroke(
                r.shrink(tile * 0.08),
                CornerRadius::ZERO,
                Stroke::new((tile * 0.08).max(1.5), lit_color),
                egui::StrokeKind::Inside,
            );
        }
    }
    if let Some(p) = resp.hover_pos() {
        let x = ((p.x - origin.x) / tile).floor() as usize;
        let y = ((p.y - origin.y) / tile).floor() as usize;
        if let Some(c) = frame.cell(x, y) {
            let mut text = format!("({x}, {y}) {}", describe(c));
            if (x as i32, y as i32) == frame.agent {
                text = format!(
                    "({x}, {y}) the agent, facing {}",
                    heading_name(frame.agent_dir)
                );
            }
            resp.on_hover_text_at_pointer(text);
        }
    }
    Rect::from_min_size(origin, size)
}

/// MiniGrid's direction in words.
pub fn heading_name(dir: u8) -> &'static str {
    ["right", "down", "left", "up"][(dir & 3) as usize]
}

/// A small picture of one object (what the agent carries).
pub fn show_object(ui: &mut Ui, c: &CellView, side: f32) {
    let (resp, painter) = ui.allocate_painter(vec2(side, side), Sense::hover());
    painter.rect_filled(resp.rect, CornerRadius::same(2), Color32::BLACK);
    paint_cell(
        &Tile {
            p: &painter,
            r: resp.rect,
            lit: false,
        },
        c,
    );
}
