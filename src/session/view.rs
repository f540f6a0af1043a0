//! What front ends draw: plain, cloneable, serialisable pictures of the session's state. The
//! session computes them; the terminal UI and the GUI only read them.

use crate::env::grid::{Cell, Color, DoorState, MiniGrid, ObjType, Pos, DIR_TO_VEC};
use serde::Serialize;

/// One cell of a drawn grid.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
pub struct CellView {
    /// `wall`, `door`, `key`, ... (`empty` for floor).
    #[serde(serialize_with = "ser_obj")]
    pub kind: ObjType,
    /// Objects and doors only.
    #[serde(serialize_with = "ser_color")]
    pub color: Option<Color>,
    /// Doors only.
    #[serde(serialize_with = "ser_door")]
    pub door: Option<DoorState>,
}

fn ser_obj<S: serde::Serializer>(k: &ObjType, s: S) -> Result<S::Ok, S::Error> {
    s.serialize_str(k.name())
}

fn ser_color<S: serde::Serializer>(c: &Option<Color>, s: S) -> Result<S::Ok, S::Error> {
    match c {
        Some(c) => s.serialize_str(c.name()),
        None => s.serialize_none(),
    }
}

fn ser_door<S: serde::Serializer>(d: &Option<DoorState>, s: S) -> Result<S::Ok, S::Error> {
    match d {
        Some(d) => s.serialize_str(d.name()),
        None => s.serialize_none(),
    }
}

/// The whole world at one moment: cells row-major (`y * width + x`), the agent and its view.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct FrameView {
    pub width: usize,
    pub height: usize,
    pub cells: Vec<CellView>,
    /// Whether each cell is inside the agent's 7×7 view and visible (MiniGrid's `process_vis`).
    pub visible: Vec<bool>,
    pub agent: (i32, i32),
    /// 0 = right, 1 = down, 2 = left, 3 = up (MiniGrid's `agent_dir`).
    pub agent_dir: u8,
    /// What the agent carries, if anything.
    #[serde(skip)]
    pub carrying: Option<CellView>,
    pub step_count: u32,
    pub max_steps: u32,
}

impl FrameView {
    /// Draws a MiniGrid world.
    pub fn from_world(w: &MiniGrid) -> FrameView {
        let (width, height) = (w.grid.width.max(0) as usize, w.grid.height.max(0) as usize);
        let cell = |c: Cell| -> CellView {
            match c {
                Cell::Empty => CellView {
                    kind: ObjType::Empty,
                    color: None,
                    door: None,
                },
                Cell::Wall => CellView {
                    kind: ObjType::Wall,
                    color: Some(Color::Grey),
                    door: None,
                },
                Cell::Obj(id) => {
                    let o = w.obj(id);
                    CellView {
                        kind: o.kind,
                        color: Some(o.color),
                        door: (o.kind == ObjType::Door).then(|| o.door_state()),
                    }
                }
            }
        };
        let mut cells = Vec::with_capacity(width * height);
        for y in 0..height as i32 {
            for x in 0..width as i32 {
                cells.push(cell(w.grid.get(Pos::new(x, y))));
            }
        }
        let mut visible = vec![false; width * height];
        if w.grid.in_bounds(w.agent_pos) {
            let view = w.gen_obs_grid();
            for vx in 0..7 {
                for vy in 0..7 {
                    if view.mask[vx * 7 + vy] {
                        let p = w.view_to_world(vx as i32, vy as i32);
                        if w.grid.in_bounds(p) {
                            visible[p.y as usize * width + p.x as usize] = true;
                        }
                    }
                }
            }
        }
        FrameView {
            width,
            height,
            cells,
            visible,
            agent: (w.agent_pos.x, w.agent_pos.y),
            agent_dir: w.agent_dir & 3,
            carrying: w.carrying.map(|id| {
                let o = w.obj(id);
                CellView {
                    kind: o.kind,
                    color: Some(o.color),
                    door: None,
                }
            }),
            step_count: w.step_count,
            max_steps: w.max_steps,
        }
    }

    /// The cell at `(x, y)`, if inside the grid.
    pub fn cell(&self, x: usize, y: usize) -> Option<&CellView> {
        (x < self.width && y < self.height).then(|| &self.cells[y * self.width + x])
    }

    /// The agent's heading as an arrow (▶ ▼ ◀ ▲).
    pub fn agent_arrow(&self) -> char {
        heading_arrow(self.agent_dir)
    }

    /// The cell in front of the agent.
    pub fn front(&self) -> (i32, i32) {
        let (dx, dy) = DIR_TO_VEC[(self.agent_dir & 3) as usize];
        (self.agent.0 + dx, self.agent.1 + dy)
    }
}

/// MiniGrid's direction as an arrow: 0 ▶, 1 ▼, 2 ◀, 3 ▲.
pub fn heading_arrow(dir: u8) -> char {
    ['▶', '▼', '◀', '▲'][(dir & 3) as usize]
}

/// A run of one skill in a timeline.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
pub struct SkillRun {
    pub skill: u32,
    /// First step of the run.
    pub start: usize,
    pub len: usize,
}

/// Runs of equal consecutive values (`None` ends a run and starts none).
pub fn skill_runs(per_step: &[Option<u32>]) -> Vec<SkillRun> {
    let mut out: Vec<SkillRun> = Vec::new();
    for (i, s) in per_step.iter().enumerate() {
        let Some(s) = *s else { continue };
        match out.last_mut() {
            Some(r) if r.skill == s && r.start + r.len == i => r.len += 1,
            _ => out.push(SkillRun {
                skill: s,
                start: i,
                len: 1,
            }),
        }
    }
    out
}
