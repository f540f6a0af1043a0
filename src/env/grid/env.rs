//! `MiniGridEnv`'s state and step semantics (`minigrid/minigrid_env.py`): the agent's pose, what it
//! carries, the 7 actions exactly as MiniGrid applies them, and the partial observation with
//! MiniGrid's visibility propagation (`Grid.process_vis`).

use super::cells::Grid;
use super::constants::{Action, ObjType, DIR_TO_VEC, IMAGE_LEN, VIEW_SIZE};
use super::object::{Cell, ObjId, Pos, WorldObj, EMPTY_ENC, WALL_ENC};

/// An observation image: MiniGrid's `obs["image"]` as the 147 bytes of the uint8 `(7, 7, 3)` array in
/// C order, `[vx][vy][c]` (byte index `(vx * 7 + vy) * 3 + c`).
pub type Image = [u8; IMAGE_LEN];

/// What the agent sees: the 7x7 view (indexed `vx * 7 + vy`) and which cells are visible.
#[derive(Clone, Debug)]
pub struct ViewGrid {
    pub cells: [Cell; 49],
    pub mask: [bool; 49],
}

/// The outcome of the base `MiniGridEnv.step` (BabyAI adds verification on top).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BaseStep {
    pub truncated: bool,
}

/// The MiniGrid world: grid, objects, agent.
#[derive(Clone, Debug)]
pub struct MiniGrid {
    pub grid: Grid,
    /// Object arena; grid cells and `carrying` refer to it by [`ObjId`].
    pub objs: Vec<WorldObj>,
    pub agent_pos: Pos,
    /// 0..3, see [`DIR_TO_VEC`].
    pub agent_dir: u8,
    pub carrying: Option<ObjId>,
    pub step_count: u32,
    pub max_steps: u32,
}

impl MiniGrid {
    pub fn new(width: i32, height: i32) -> MiniGrid {
        MiniGrid {
            grid: Grid::new(width, height),
            objs: Vec::new(),
            agent_pos: Pos::NOWHERE,
            agent_dir: 0,
            carrying: None,
            step_count: 0,
            max_steps: 0,
        }
    }

    pub fn obj(&self, id: ObjId) -> &WorldObj {
        &self.objs[id.0 as usize]
    }

    pub fn obj_mut(&mut self, id: ObjId) -> &mut WorldObj {
        &mut self.objs[id.0 as usize]
    }

    /// Adds an object to the arena without placing it.
    pub fn new_obj(&mut self, obj: WorldObj) -> ObjId {
        let id = ObjId(self.objs.len() as u16);
        self.objs.push(obj);
        id
    }

    /// `put_obj`: places an object at `p`, setting `init_pos` and `cur_pos`.
    pub fn put_obj(&mut self, id: ObjId, p: Pos) {
        self.grid.set(p, Cell::Obj(id));
        let o = self.obj_mut(id);
        o.init_pos = p;
        o.cur_pos = p;
    }

    /// The object at `p`, if any (walls are not objects).
    pub fn obj_at(&self, p: Pos) -> Option<&WorldObj> {
        self.grid.get(p).obj().map(|id| self.obj(id))
    }

    #[inline]
    pub fn dir_vec(&self) -> Pos {
        let (x, y) = DIR_TO_VEC[(self.agent_dir & 3) as usize];
        Pos::new(x, y)
    }

    /// `right_vec = (-dy, dx)`.
    #[inline]
    pub fn right_vec(&self) -> Pos {
        let d = self.dir_vec();
        Pos::new(-d.y, d.x)
    }

    #[inline]
    pub fn front_pos(&self) -> Pos {
        self.agent_pos + self.dir_vec()
    }

    /// Empty, or an open door.
    pub fn cell_can_overlap(&self, c: Cell) -> bool {
        match c {
            Cell::Empty => true,
            Cell::Wall => false,
            Cell::Obj(id) => self.obj(id).can_overlap(),
        }
    }

    /// Walls and closed doors are opaque.
    #[inline]
    pub fn cell_see_behind(&self, c: Cell) -> bool {
        match c {
            Cell::Empty => true,
            Cell::Wall => false,
            Cell::Obj(id) => self.obj(id).see_behind(),
        }
    }

    pub fn encode_cell(&self, c: Cell) -> [u8; 3] {
        match c {
            Cell::Empty => EMPTY_ENC,
            Cell::Wall => WALL_ENC,
            Cell::Obj(id) => self.obj(id).encode(),
        }
    }

    /// `MiniGridEnv.step` without BabyAI's verification: applies `action` exactly as MiniGrid does.
    pub fn step_base(&mut self, action: Action) -> BaseStep {
        self.step_count += 1;
        let fwd_pos = self.front_pos();
        let fwd_cell = self.grid.get(fwd_pos);
        match action {
            Action::Left => self.agent_dir = (self.agent_dir + 3) % 4,
            Action::Right => self.agent_dir = (self.agent_dir + 1) % 4,
            Action::Forward => {
                if self.grid.in_bounds(fwd_pos) && self.cell_can_overlap(fwd_cell) {
                    self.agent_pos = fwd_pos;
                }
            }
            Action::Pickup => {
                if let Cell::Obj(id) = fwd_cell {
                    if self.obj(id).kind.can_pickup() && self.carrying.is_none() {
                        self.carrying = Some(id);
                        self.obj_mut(id).cur_pos = Pos::NOWHERE;
                        self.grid.set(fwd_pos, Cell::Empty);
                    }
                }
            }
            Action::Drop => {
                if fwd_cell == Cell::Empty && self.grid.in_bounds(fwd_pos) {
                    if let Some(id) = self.carrying.take() {
                        self.grid.set(fwd_pos, Cell::Obj(id));
                        self.obj_mut(id).cur_pos = fwd_pos;
                    }
                }
            }
            Action::Toggle => {
                if let Cell::Obj(id) = fwd_cell {
                    self.toggle(id, fwd_pos);
                }
            }
            Action::Done => {}
        }
        BaseStep {
            truncated: self.step_count >= self.max_steps,
        }
    }

    /// `WorldObj.toggle`: doors open/close (a locked door unlocks and opens in one action when the
    /// agent carries a key of the same colour); a box is replaced by its (always empty) contents.
    fn toggle(&mut self, id: ObjId, pos: Pos) {
        let carrying = self.carrying.map(|c| self.obj(c).clone());
        let obj = self.obj_mut(id);
        match obj.kind {
            ObjType::Door => {
                if obj.is_locked {
                    if let Some(k) = carrying {
                        if k.kind == ObjType::Key && k.color == obj.color {
                            obj.is_locked = false;
                            obj.is_open = true;
                        }
                    }
                } else {
                    obj.is_open = !obj.is_open;
                }
            }
            ObjType::Box => {
                self.grid.set(pos, Cell::Empty);
            }
            _ => {}
        }
    }

    /// World cell shown at view cell `(vx, vy)`: `agent_pos + (6 - vy) f + (vx - 3) r`.
    #[inline]
    pub fn view_to_world(&self, vx: i32, vy: i32) -> Pos {
        let f = self.dir_vec();
        let r = self.right_vec();
        self.agent_pos + f * (VIEW_SIZE as i32 - 1 - vy) + r * (vx - VIEW_SIZE as i32 / 2)
    }

    /// `gen_obs_grid`: the rotated 7x7 view, `process_vis`, then the carried object (or nothing)
    /// drawn in the agent's cell `(3, 6)`.
    pub fn gen_obs_grid(&self) -> ViewGrid {
        let mut cells = [Cell::Wall; 49];
        for vx in 0..7 {
            for vy in 0..7 {
                cells[vx * 7 + vy] = self.grid.get(self.view_to_world(vx as i32, vy as i32));
            }
        }
        let mut opaque = [false; 49];
        for k in 0..49 {
            opaque[k] = !self.cell_see_behind(cells[k]);
        }
        let mask = process_vis(&opaque);
        for k in 0..49 {
            if !mask[k] {
                cells[k] = Cell::Empty;
            }
        }
        cells[3 * 7 + 6] = match self.carrying {
            Some(id) => Cell::Obj(id),
            None => Cell::Empty,
        };
        ViewGrid { cells, mask }
    }

    /// `gen_obs()["image"]`.
    pub fn gen_obs(&self) -> Image {
        let view = self.gen_obs_grid();
        let mut img = [0u8; IMAGE_LEN];
        for k in 0..49 {
            if view.mask[k] {
                img[k * 3..k * 3 + 3].copy_from_slice(&self.encode_cell(view.cells[k]));
            }
        }
        img
    }

    /// `Grid.encode()` of the whole grid, `[x][y][c]` C-order bytes (width * height * 3).
    pub fn encode_grid(&self) -> Vec<u8> {
        let (w, h) = (self.grid.width, self.grid.height);
        let mut out = Vec::with_capacity((w * h * 3) as usize);
        for x in 0..w {
            for y in 0..h {
                out.extend_from_slice(&self.encode_cell(self.grid.get(Pos::new(x, y))));
            }
        }
        out
    }
}

/// `Grid.process_vis` on a 7x7 view with the agent at `(3, 6)`: a two-pass row sweep, bottom row
/// first, spreading along rows and diagonally upwards; opaque cells are visible but do not propagate.
/// Arrays are indexed `i * 7 + j` (i = view x, j = view y).
pub fn process_vis(opaque: &[bool; 49]) -> [bool; 49] {
    let mut mask = [false; 49];
    mask[3 * 7 + 6] = true;
    for j in (0..7usize).rev() {
        for i in 0..6usize {
            if !mask[i * 7 + j] || opaque[i * 7 + j] {
                continue;
            }
            mask[(i + 1) * 7 + j] = true;
            if j > 0 {
                mask[(i + 1) * 7 + j - 1] = true;
                mask[i * 7 + j - 1] = true;
            }
        }
        for i in (1..7usize).rev() {
            if !mask[i * 7 + j] || opaque[i * 7 + j] {
                continue;
            }
            mask[(i - 1) * 7 + j] = true;
            if j > 0 {
                mask[(i - 1) * 7 + j - 1] = true;
                mask[i * 7 + j - 1] = true;
            }
        }
    }
    mask
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::grid::{Color, DoorState};
    use proptest::prelude::*;

    /// A 7x7 room with walls around it and the agent at (3, 3) facing right.
    fn room() -> MiniGrid {
        let mut w = MiniGrid::new(7, 7);
        w.grid.wall_rect(0, 0, 7, 7);
        w.agent_pos = Pos::new(3, 3);
        w.agent_dir = 0;
        w.max_steps = 100;
        w
    }

    fn add(w: &mut MiniGrid, obj: WorldObj, p: Pos) -> ObjId {
        let id = w.new_obj(obj);
        w.put_obj(id, p);
        id
    }

    #[test]
    fn turning_wraps_and_forward_is_blocked_by_objects() {
        let mut w = room();
        w.step_base(Action::Left);
        assert_eq!(w.agent_dir, 3);
        w.step_base(Action::Right);
        w.step_base(Action::Right);
        assert_eq!(w.agent_dir, 1);
        w.agent_dir = 0;
        add(
            &mut w,
            WorldObj::new(ObjType::Ball, Color::Red),
            Pos::new(4, 3),
        );
        w.step_base(Action::Forward);
        assert_eq!(w.agent_pos, Pos::new(3, 3), "a ball blocks the way");
        assert_eq!(w.step_count, 4);
    }

    #[test]
    fn pickup_drop_rules() {
        let mut w = room();
        let ball = add(
            &mut w,
            WorldObj::new(ObjType::Ball, Color::Red),
            Pos::new(4, 3),
        );
        w.step_base(Action::Pickup);
        assert_eq!(w.carrying, Some(ball));
        assert_eq!(w.obj(ball).cur_pos, Pos::NOWHERE);
        assert_eq!(w.grid.get(Pos::new(4, 3)), Cell::Empty);
        // A second object cannot be picked up while carrying.
        let key = add(
            &mut w,
            WorldObj::new(ObjType::Key, Color::Blue),
            Pos::new(4, 3),
        );
        w.step_base(Action::Pickup);
        assert_eq!(w.carrying, Some(ball));
        // Cannot drop onto an occupied cell, nor onto an open door.
        w.step_base(Action::Drop);
        assert_eq!(w.carrying, Some(ball));
        w.grid.set(Pos::new(4, 3), Cell::Empty);
        let door = add(
            &mut w,
            WorldObj::door(Color::Green, DoorState::Open),
            Pos::new(4, 3),
        );
        w.step_base(Action::Drop);
        assert_eq!(w.carrying, Some(ball));
        w.grid.set(Pos::new(4, 3), Cell::Empty);
        w.step_base(Action::Drop);
        assert_eq!(w.carrying, None);
        assert_eq!(w.obj(ball).cur_pos, Pos::new(4, 3));
        let _ = (key, door);
    }

    #[test]
    fn locked_door_needs_the_same_colour_key_and_opens_in_one_toggle() {
        let mut w = room();
        let door = add(
            &mut w,
            WorldObj::door(Color::Red, DoorState::Locked),
            Pos::new(4, 3),
        );
        w.step_base(Action::Toggle);
        assert!(w.obj(door).is_locked, "no key: nothing happens");
        let blue = w.new_obj(WorldObj::new(ObjType::Key, Color::Blue));
        w.carrying = Some(blue);
        w.step_base(Action::Toggle);
        assert!(w.obj(door).is_locked, "wrong colour: nothing happens");
        let red = w.new_obj(WorldObj::new(ObjType::Key, Color::Red));
        w.carrying = Some(red);
        w.step_base(Action::Toggle);
        assert!(!w.obj(door).is_locked && w.obj(door).is_open);
        assert_eq!(w.carrying, Some(red), "the key stays carried");
        w.step_base(Action::Toggle);
        assert!(!w.obj(door).is_open, "an unlocked door toggles closed");
    }

    #[test]
    fn toggling_a_box_removes_it() {
        let mut w = room();
        add(
            &mut w,
            WorldObj::new(ObjType::Box, Color::Purple),
            Pos::new(4, 3),
        );
        w.step_base(Action::Toggle);
        assert_eq!(w.grid.get(Pos::new(4, 3)), Cell::Empty);
    }

    #[test]
    fn truncation_at_max_steps() {
        let mut w = room();
        w.max_steps = 2;
        assert!(!w.step_base(Action::Done).truncated);
        assert!(w.step_base(Action::Done).truncated);
    }

    #[test]
    fn observation_layout_carried_object_and_walls() {
        let mut w = room();
        // Facing right from (3,3): view cell (3, 5) is the front cell (4, 3).
        add(
            &mut w,
            WorldObj::new(ObjType::Ball, Color::Yellow),
            Pos::new(4, 3),
        );
        let img = w.gen_obs();
        let at = |vx: usize, vy: usize| &img[(vx * 7 + vy) * 3..(vx * 7 + vy) * 3 + 3];
        assert_eq!(at(3, 5), &[6, 4, 0]);
        assert_eq!(at(3, 6), &EMPTY_ENC, "empty-handed agent cell");
        // The east wall is at x = 6, three cells ahead: view row vy = 3.
        assert_eq!(at(3, 3), &WALL_ENC);
        // Beyond the wall nothing is visible.
        assert_eq!(at(3, 2), &[0, 0, 0]);
        w.step_base(Action::Pickup);
        let img = w.gen_obs();
        assert_eq!(&img[(3 * 7 + 6) * 3..(3 * 7 + 6) * 3 + 3], &[6, 4, 0]);
    }

    #[test]
    fn process_vis_closed_door_blocks_sight_but_is_visible() {
        // A wall row across the view at vy = 4 with a closed door in the middle.
        let mut opaque = [false; 49];
        for i in 0..7 {
            opaque[i * 7 + 4] = true;
        }
        let mask = process_vis(&opaque);
        for i in 0..7 {
            assert!(mask[i * 7 + 4], "the wall row itself is visible");
            for j in 0..4 {
                assert!(!mask[i * 7 + j], "nothing behind the wall ({i}, {j})");
            }
        }
        // Open the middle: sight spreads through it upwards and diagonally.
        opaque[3 * 7 + 4] = false;
        let mask = process_vis(&opaque);
        assert!(mask[3 * 7 + 3] && mask[2 * 7 + 3] && mask[4 * 7 + 3]);
        assert!(
            mask[3],
            "rows spread sideways as far as transparent cells reach"
        );
    }

    proptest! {
        /// Random actions never move the agent into a wall or out of the grid, and the carried
        /// object is always off the grid.
        #[test]
        fn random_rollouts_stay_legal(actions in proptest::collection::vec(0u8..7, 1..200)) {
            let mut w = room();
            add(&mut w, WorldObj::new(ObjType::Ball, Color::Red), Pos::new(1, 1));
            add(&mut w, WorldObj::new(ObjType::Box, Color::Blue), Pos::new(5, 5));
            add(&mut w, WorldObj::new(ObjType::Key, Color::Grey), Pos::new(2, 4));
            w.max_steps = 1000;
            for a in actions {
                w.step_base(Action::from_index(a).unwrap());
                prop_assert!(w.grid.in_bounds(w.agent_pos));
                prop_assert!(w.cell_can_overlap(w.grid.get(w.agent_pos)));
                if let Some(c) = w.carrying {
                    prop_assert_eq!(w.obj(c).cur_pos, Pos::NOWHERE);
                }
            }
        }
    }
}
