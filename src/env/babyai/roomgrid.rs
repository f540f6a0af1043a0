//! RoomGrid level generation (`minigrid/core/roomgrid.py` and the placement helpers of
//! `minigrid_env.py`): a grid of rooms sharing their walls, door positions fixed per wall, and the
//! helpers the BabyAI levels build on (`place_obj`, `place_in_room`, `add_object`, `add_door`,
//! `remove_wall`, `place_agent`, `connect_all`, `add_distractors`, `check_objs_reachable`).
//!
//! Every helper draws from the [`NpRng`] in exactly MiniGrid's order, so that the same seed gives
//! the same level (see `../shared/PORTING_NOTES.md` §6, §10). Failures are typed like MiniGrid's
//! exceptions ([`GenError::Recursion`] = `RecursionError`, [`GenError::Reject`] /
//! [`GenError::Unreachable`] = `RejectSampling`); the level loop regenerates on either.

use super::layout::RoomLayout;
use crate::env::grid::{Cell, Color, MiniGrid, ObjId, ObjType, Pos, WorldObj, COLOR_NAMES};
use crate::env::rng::NpRng;

/// `["key", "ball", "box"]`: what `add_object` and `add_distractors` draw from. Note the order
/// differs from the language's `OBJ_TYPES_NOT_DOOR` (box, ball, key).
pub const OBJECT_KINDS: [ObjType; 3] = [ObjType::Key, ObjType::Ball, ObjType::Box];

/// Why a generation attempt failed; the level loop starts over from a fresh grid on any of them.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum GenError {
    /// MiniGrid's `RecursionError`: a bounded rejection loop ran out of tries.
    #[error("timeout during mission generation: {0}")]
    Recursion(&'static str),
    /// MiniGrid's `RejectSampling`.
    #[error("sampling rejected: {0}")]
    Reject(&'static str),
    /// `RejectSampling` from `check_objs_reachable`.
    #[error("sampling rejected: unreachable object at ({x}, {y})")]
    Unreachable { x: i32, y: i32 },
}

/// Index of a room in [`RoomGrid::rooms`]: `j * num_cols + i` (i = column, j = row).
pub type RoomId = usize;

/// One room: its rectangle (walls included), doors and contents. Sides are indexed like
/// directions: 0 = right, 1 = down, 2 = left, 3 = up.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct Room {
    /// Top-left corner (a wall cell).
    pub top: Pos,
    /// Side length, walls included.
    pub size: i32,
    /// The door on each side, if one was added.
    pub doors: [Option<ObjId>; 4],
    /// Sides whose wall was removed (`remove_wall`; MiniGrid stores `True` in `doors`).
    pub wall_removed: [bool; 4],
    /// Where the door on each side is (or would be); `None` on the outer walls.
    pub door_pos: [Option<Pos>; 4],
    /// The adjacent room on each side.
    pub neighbors: [Option<RoomId>; 4],
    /// Set by `add_door` from the door's `locked` flag (the room behind a locked door).
    pub locked: bool,
    /// Objects added with `place_in_room` (not doors), in insertion order.
    pub objs: Vec<ObjId>,
}

impl Room {
    /// MiniGrid's truthiness of `room.doors[k]`: a door or a removed wall.
    #[inline]
    pub fn connected(&self, k: usize) -> bool {
        self.doors[k].is_some() || self.wall_removed[k]
    }

    /// `Room.pos_inside`: inside the rectangle, walls included.
    #[inline]
    pub fn pos_inside(&self, p: Pos) -> bool {
        p.x >= self.top.x
            && p.y >= self.top.y
            && p.x < self.top.x + self.size
            && p.y < self.top.y + self.size
    }
}

/// `reject_next_to`: rejects positions at Manhattan distance < 2 from the agent's current position.
#[inline]
pub fn reject_next_to(w: &MiniGrid, p: Pos) -> bool {
    w.agent_pos.manhattan(p) < 2
}

/// The generation state of a RoomGrid level: the world being built, its rooms and the RNG.
#[derive(Clone, Debug)]
pub struct RoomGrid {
    pub layout: RoomLayout,
    pub world: MiniGrid,
    /// Row-major: `rooms[j * num_cols + i]`.
    pub rooms: Vec<Room>,
    pub rng: NpRng,
    /// Scratch for `check_objs_reachable`.
    reach: Vec<bool>,
    stack: Vec<Pos>,
}

impl RoomGrid {
    /// An empty generator for `layout`; call [`RoomGrid::gen_grid`] to start an attempt.
    pub fn new(layout: RoomLayout, rng: NpRng) -> RoomGrid {
        assert!(layout.room_size >= 3 && layout.num_rows > 0 && layout.num_cols > 0);
        let (w, h) = (layout.width(), layout.height());
        let (cols, rows) = (layout.num_cols, layout.num_rows);
        let mut rooms = Vec::with_capacity((cols * rows) as usize);
        for j in 0..rows {
            for i in 0..cols {
                let id = |i: i32, j: i32| (j * cols + i) as usize;
                let mut neighbors = [None; 4];
                if i < cols - 1 {
                    neighbors[0] = Some(id(i + 1, j));
                }
                if j < rows - 1 {
                    neighbors[1] = Some(id(i, j + 1));
                }
                if i > 0 {
                    neighbors[2] = Some(id(i - 1, j));
                }
                if j > 0 {
                    neighbors[3] = Some(id(i, j - 1));
                }
                rooms.push(Room {
                    top: layout.room_top(i, j),
                    size: layout.room_size,
                    neighbors,
                    ..Room::default()
                });
            }
        }
        RoomGrid {
            layout,
            world: MiniGrid::new(w, h),
            rooms,
            rng,
            reach: vec![false; (w * h) as usize],
            stack: Vec::with_capacity(64),
        }
    }

    /// Room `(i, j)`'s index.
    #[inline]
    pub fn room_id(&self, i: i32, j: i32) -> RoomId {
        assert!(i >= 0 && j >= 0 && i < self.layout.num_cols && j < self.layout.num_rows);
        (j * self.layout.num_cols + i) as usize
    }

    /// `get_room(i, j)`.
    #[inline]
    pub fn room(&self, i: i32, j: i32) -> &Room {
        &self.rooms[self.room_id(i, j)]
    }

    /// `room_from_pos`.
    #[inline]
    pub fn room_from_pos(&self, p: Pos) -> RoomId {
        let (i, j) = self.layout.room_from_pos(p);
        self.room_id(i, j)
    }

    /// `(i, j)` of a room index.
    #[inline]
    pub fn room_coords(&self, id: RoomId) -> (i32, i32) {
        let c = self.layout.num_cols as usize;
        ((id % c) as i32, (id / c) as i32)
    }

    /// `RoomGrid._gen_grid`: a fresh grid with every room's walls, door positions drawn per wall
    /// (right wall then bottom wall, rooms row by row), the agent at the centre of the middle room
    /// facing right. The RNG is not reset.
    pub fn gen_grid(&mut self) {
        let w = &mut self.world;
        for y in 0..w.grid.height {
            for x in 0..w.grid.width {
                w.grid.set(Pos::new(x, y), Cell::Empty);
            }
        }
        w.objs.clear();
        w.carrying = None;
        w.step_count = 0;
        for room in &mut self.rooms {
            room.doors = [None; 4];
            room.wall_removed = [false; 4];
            room.door_pos = [None; 4];
            room.locked = false;
            room.objs.clear();
            w.grid
                .wall_rect(room.top.x, room.top.y, room.size, room.size);
        }
        let (cols, rows) = (self.layout.num_cols, self.layout.num_rows);
        for j in 0..rows {
            for i in 0..cols {
                let id = (j * cols + i) as usize;
                let room = &self.rooms[id];
                let (x_l, y_l) = (room.top.x + 1, room.top.y + 1);
                let (x_m, y_m) = (room.top.x + room.size - 1, room.top.y + room.size - 1);
                let mut dp = [None; 4];
                if i < cols - 1 {
                    dp[0] = Some(Pos::new(
                        x_m,
                        self.rng.rand_int(y_l as i64, y_m as i64) as i32,
                    ));
                }
                if j < rows - 1 {
                    dp[1] = Some(Pos::new(
                        self.rng.rand_int(x_l as i64, x_m as i64) as i32,
                        y_m,
                    ));
                }
                if i > 0 {
                    dp[2] = self.rooms[id - 1].door_pos[0];
                }
                if j > 0 {
                    dp[3] = self.rooms[id - cols as usize].door_pos[1];
                }
                self.rooms[id].door_pos = dp;
            }
        }
        self.world.agent_pos = self.layout.centre();
        self.world.agent_dir = 0;
    }

    /// `MiniGridEnv.place_obj`: draws `x` then `y` in `top .. min(top + size, grid)` until the cell is
    /// empty, not the agent's and not rejected by `reject`; more than `max_tries` tries fail with
    /// [`GenError::Recursion`]. Places `obj` (if any) there, setting `init_pos` and `cur_pos`.
    pub fn place_obj(
        &mut self,
        obj: Option<ObjId>,
        top: Pos,
        size: Pos,
        reject: impl Fn(&MiniGrid, Pos) -> bool,
        max_tries: u32,
    ) -> Result<Pos, GenError> {
        let top = Pos::new(top.x.max(0), top.y.max(0));
        let (gw, gh) = (self.world.grid.width, self.world.grid.height);
        let (x_hi, y_hi) = ((top.x + size.x).min(gw), (top.y + size.y).min(gh));
        let mut num_tries: u32 = 0;
        let pos = loop {
            if num_tries > max_tries {
                return Err(GenError::Recursion(
                    "rejection sampling failed in place_obj",
                ));
            }
            num_tries += 1;
            let x = self.rng.rand_int(top.x as i64, x_hi as i64) as i32;
            let y = self.rng.rand_int(top.y as i64, y_hi as i64) as i32;
            let p = Pos::new(x, y);
            if self.world.grid.get(p) != Cell::Empty {
                continue;
            }
            if p == self.world.agent_pos {
                continue;
            }
            if reject(&self.world, p) {
                continue;
            }
            break p;
        };
        match obj {
            Some(id) => self.world.put_obj(id, pos),
            None => self.world.grid.set(pos, Cell::Empty),
        }
        Ok(pos)
    }

    /// `place_in_room(i, j, obj)`: `place_obj` in the room's rectangle with `reject_next_to` and 1000
    /// tries, then records the object in the room.
    pub fn place_in_room(&mut self, i: i32, j: i32, obj: ObjId) -> Result<Pos, GenError> {
        let id = self.room_id(i, j);
        let (top, s) = (self.rooms[id].top, self.rooms[id].size);
        let pos = self.place_obj(Some(obj), top, Pos::new(s, s), reject_next_to, 1000)?;
        self.rooms[id].objs.push(obj);
        Ok(pos)
    }

    /// `add_object(i, j, kind, color)`: kind drawn from [`OBJECT_KINDS`] and colour from
    /// `COLOR_NAMES` when not given (in that order), then `place_in_room`.
    pub fn add_object(
        &mut self,
        i: i32,
        j: i32,
        kind: Option<ObjType>,
        color: Option<Color>,
    ) -> Result<ObjId, GenError> {
        let kind = match kind {
            Some(k) => k,
            None => *self.rng.rand_elem(&OBJECT_KINDS),
        };
        let color = match color {
            Some(c) => c,
            None => *self.rng.rand_elem(&COLOR_NAMES),
        };
        assert!(
            OBJECT_KINDS.contains(&kind),
            "add_object: {kind} is not a key, ball or box"
        );
        let id = self.world.new_obj(WorldObj::new(kind, color));
        self.place_in_room(i, j, id)?;
        Ok(id)
    }

    /// `add_door(i, j, door_idx, color, locked)`: the side is drawn (until it has a neighbour and no
    /// door) when not given, then the colour, then `locked`. The door is closed, placed at the side's
    /// door position (only `cur_pos` is set, as in MiniGrid), registered in both rooms, and the room's
    /// `locked` flag is set to `locked`.
    pub fn add_door(
        &mut self,
        i: i32,
        j: i32,
        door_idx: Option<usize>,
        color: Option<Color>,
        locked: Option<bool>,
    ) -> ObjId {
        let rid = self.room_id(i, j);
        let door_idx = match door_idx {
            Some(k) => k,
            None => loop {
                let k = self.rng.rand_int(0, 4) as usize;
                let r = &self.rooms[rid];
                if r.neighbors[k].is_some() && !r.connected(k) {
                    break k;
                }
            },
        };
        let color = match color {
            Some(c) => c,
            None => *self.rng.rand_elem(&COLOR_NAMES),
        };
        let locked = match locked {
            Some(l) => l,
            None => self.rng.rand_bool(),
        };
        let room = &mut self.rooms[rid];
        assert!(!room.connected(door_idx), "door already exists");
        room.locked = locked;
        let pos = room.door_pos[door_idx].expect("add_door: no door position on this wall");
        let neighbor = room.neighbors[door_idx].expect("add_door: no neighbour on this wall");
        let mut door = WorldObj::new(ObjType::Door, color);
        door.is_locked = locked;
        door.cur_pos = pos;
        let id = self.world.new_obj(door);
        self.world.grid.set(pos, Cell::Obj(id));
        self.rooms[rid].doors[door_idx] = Some(id);
        self.rooms[neighbor].doors[(door_idx + 2) % 4] = Some(id);
        id
    }

    /// `remove_wall(i, j, wall_idx)`: clears the wall's interior cells and marks both rooms as
    /// connected on that side.
    pub fn remove_wall(&mut self, i: i32, j: i32, wall_idx: usize) {
        let rid = self.room_id(i, j);
        let room = &self.rooms[rid];
        assert!(wall_idx < 4);
        assert!(!room.connected(wall_idx), "door exists on this wall");
        let neighbor = room.neighbors[wall_idx].expect("invalid wall");
        let (t, s) = (room.top, room.size);
        for k in 1..s - 1 {
            let p = match wall_idx {
                0 => Pos::new(t.x + s - 1, t.y + k),
                1 => Pos::new(t.x + k, t.y + s - 1),
                2 => Pos::new(t.x, t.y + k),
                _ => Pos::new(t.x + k, t.y),
            };
            self.world.grid.set(p, Cell::Empty);
        }
        self.rooms[rid].wall_removed[wall_idx] = true;
        self.rooms[neighbor].wall_removed[(wall_idx + 2) % 4] = true;
    }

    /// `MiniGridEnv.place_agent(top, size, rand_dir, max_tries)`: the agent is lifted off the grid,
    /// placed with `place_obj` (no reject function), then the direction is drawn.
    pub fn place_agent_in(
        &mut self,
        top: Pos,
        size: Pos,
        rand_dir: bool,
        max_tries: u32,
    ) -> Result<Pos, GenError> {
        self.world.agent_pos = Pos::NOWHERE;
        let pos = self.place_obj(None, top, size, |_, _| false, max_tries)?;
        self.world.agent_pos = pos;
        if rand_dir {
            self.world.agent_dir = self.rng.rand_int(0, 4) as u8;
        }
        Ok(pos)
    }

    /// `RoomGrid.place_agent(i, j, rand_dir)`: room drawn (column, then row) when not given, then
    /// placement repeated until the agent faces an empty cell or a wall.
    pub fn place_agent(
        &mut self,
        i: Option<i32>,
        j: Option<i32>,
        rand_dir: bool,
    ) -> Result<Pos, GenError> {
        let i = match i {
            Some(i) => i,
            None => self.rng.rand_int(0, self.layout.num_cols as i64) as i32,
        };
        let j = match j {
            Some(j) => j,
            None => self.rng.rand_int(0, self.layout.num_rows as i64) as i32,
        };
        let rid = self.room_id(i, j);
        let (top, s) = (self.rooms[rid].top, self.rooms[rid].size);
        loop {
            self.place_agent_in(top, Pos::new(s, s), rand_dir, 1000)?;
            let front = self.world.grid.get(self.world.front_pos());
            if matches!(front, Cell::Empty | Cell::Wall) {
                return Ok(self.world.agent_pos);
            }
        }
    }

    /// Bit set of the rooms reachable from `start` through doors (any state) and removed walls.
    fn find_reach(&self, start: RoomId) -> u64 {
        let mut reach = 0u64;
        // Each room is expanded once and pushes at most 4 neighbours.
        let mut stack = [0usize; 4 * 64 + 1];
        let mut n = 1;
        stack[0] = start;
        while n > 0 {
            n -= 1;
            let r = stack[n];
            if reach & (1 << r) != 0 {
                continue;
            }
            reach |= 1 << r;
            let room = &self.rooms[r];
            for k in 0..4 {
                if room.connected(k) {
                    if let Some(nb) = room.neighbors[k] {
                        if reach & (1 << nb) == 0 && n < stack.len() {
                            stack[n] = nb;
                            n += 1;
                        }
                    }
                }
            }
        }
        reach
    }

    /// `connect_all(door_colors, max_itrs)`: until every room is reachable from the agent's room,
    /// draw a room (column, row) and a side; skip it if there is no door position or already a
    /// door, or if either room is locked; otherwise add an unlocked door with a colour drawn from
    /// `door_colors`. More than `max_itrs` iterations fail with [`GenError::Recursion`]. Returns the
    /// doors added, in order.
    pub fn connect_all(
        &mut self,
        door_colors: &[Color],
        max_itrs: u32,
    ) -> Result<Vec<ObjId>, GenError> {
        assert!(
            self.rooms.len() <= 64,
            "connect_all supports at most 64 rooms"
        );
        let start = self.room_from_pos(self.world.agent_pos);
        let all: u64 = if self.rooms.len() == 64 {
            u64::MAX
        } else {
            (1u64 << self.rooms.len()) - 1
        };
        let (cols, rows) = (self.layout.num_cols as i64, self.layout.num_rows as i64);
        let mut added = Vec::new();
        let mut num_itrs: u32 = 0;
        // Reachability only changes when a door is added, so it is recomputed only then.
        let mut connected = self.find_reach(start) == all;
        loop {
            if num_itrs > max_itrs {
                return Err(GenError::Recursion("connect_all failed"));
            }
            num_itrs += 1;
            if connected {
                break;
            }
            let i = self.rng.rand_int(0, cols) as i32;
            let j = self.rng.rand_int(0, rows) as i32;
            let k = self.rng.rand_int(0, 4) as usize;
            let rid = self.room_id(i, j);
            let room = &self.rooms[rid];
            if room.door_pos[k].is_none() || room.connected(k) {
                continue;
            }
            let nb = room.neighbors[k].expect("door position without neighbour");
            if room.locked || self.rooms[nb].locked {
                continue;
            }
            let color = *self.rng.rand_elem(door_colors);
            added.push(self.add_door(i, j, Some(k), Some(color), Some(false)));
            connected = self.find_reach(start) == all;
        }
        Ok(added)
    }

    /// `add_distractors(i, j, num_distractors, all_unique)`: repeatedly draw a colour then a kind;
    /// with `all_unique`, skip pairs that already exist among the rooms' objects; draw the room
    /// (column, row) when not given; `add_object` there.
    pub fn add_distractors(
        &mut self,
        i: Option<i32>,
        j: Option<i32>,
        num_distractors: usize,
        all_unique: bool,
    ) -> Result<Vec<ObjId>, GenError> {
        // (type, colour) pairs present, as bits `kind_index * 6 + colour_index`.
        let key = |t: ObjType, c: Color| 1u64 << (t.index() as u32 * 6 + c.index() as u32);
        let mut existing = 0u64;
        for room in &self.rooms {
            for &o in &room.objs {
                let o = self.world.obj(o);
                existing |= key(o.kind, o.color);
            }
        }
        let (cols, rows) = (self.layout.num_cols as i64, self.layout.num_rows as i64);
        let mut dists = Vec::with_capacity(num_distractors);
        while dists.len() < num_distractors {
            let color = *self.rng.rand_elem(&COLOR_NAMES);
            let kind = *self.rng.rand_elem(&OBJECT_KINDS);
            if all_unique && existing & key(kind, color) != 0 {
                continue;
            }
            let ri = match i {
                Some(i) => i,
                None => self.rng.rand_int(0, cols) as i32,
            };
            let rj = match j {
                Some(j) => j,
                None => self.rng.rand_int(0, rows) as i32,
            };
            let id = self.add_object(ri, rj, Some(kind), Some(color))?;
            existing |= key(kind, color);
            dists.push(id);
        }
        Ok(dists)
    }

    /// `check_objs_reachable(raise_exc=False)`: every non-wall object (doors included) can be
    /// reached from the agent through empty cells and doors of any state.
    pub fn objs_reachable(&mut self) -> bool {
        self.first_unreachable().is_none()
    }

    /// `check_objs_reachable()`: [`GenError::Unreachable`] naming the first unreachable object
    /// in MiniGrid's scan order (x outer, y inner).
    pub fn check_objs_reachable(&mut self) -> Result<(), GenError> {
        match self.first_unreachable() {
            None => Ok(()),
            Some(p) => Err(GenError::Unreachable { x: p.x, y: p.y }),
        }
    }

    fn first_unreachable(&mut self) -> Option<Pos> {
        let grid = &self.world.grid;
        let (w, h) = (grid.width, grid.height);
        let cells = grid.cells();
        let objs = &self.world.objs;
        self.reach.clear();
        self.reach.resize((w * h) as usize, false);
        self.stack.clear();
        // Same reachable set as MiniGrid's DFS; cells are marked when pushed instead of popped.
        let start = self.world.agent_pos;
        if grid.in_bounds(start) {
            self.reach[(start.y * w + start.x) as usize] = true;
            self.stack.push(start);
        }
        while let Some(p) = self.stack.pop() {
            let expand = match cells[(p.y * w + p.x) as usize] {
                Cell::Empty => true,
                Cell::Wall => false,
                Cell::Obj(id) => objs[id.0 as usize].kind == ObjType::Door,
            };
            if !expand {
                continue;
            }
            let mut visit = |q: Pos, ok: bool| {
                if ok {
                    let k = (q.y * w + q.x) as usize;
                    if !self.reach[k] {
                        self.reach[k] = true;
                        self.stack.push(q);
                    }
                }
            };
            visit(Pos::new(p.x + 1, p.y), p.x + 1 < w);
            visit(Pos::new(p.x - 1, p.y), p.x > 0);
            visit(Pos::new(p.x, p.y + 1), p.y + 1 < h);
            visit(Pos::new(p.x, p.y - 1), p.y > 0);
        }
        // Unreached cells holding an object, reported in MiniGrid's scan order (x outer).
        let mut first: Option<Pos> = None;
        for (k, c) in cells.iter().enumerate() {
            if matches!(c, Cell::Obj(_)) && !self.reach[k] {
                let p = Pos::new(k as i32 % w, k as i32 / w);
                if first.is_none_or(|f| (p.x, p.y) < (f.x, f.y)) {
                    first = Some(p);
                }
            }
        }
        first
    }

    /// Every door in MiniGrid's `for i in cols: for j in rows: for door in room.doors` order. Each
    /// door between two rooms appears twice, as in MiniGrid's list.
    pub fn doors_by_room(&self) -> Vec<ObjId> {
        let mut out = Vec::new();
        for i in 0..self.layout.num_cols {
            for j in 0..self.layout.num_rows {
                out.extend(self.room(i, j).doors.iter().flatten().copied());
            }
        }
        out
    }

    /// Colours of all locked doors (what `validate_instrs` collects when `unblocking`).
    pub fn locked_door_colors(&self) -> Vec<Color> {
        let mut out = Vec::new();
        for room in &self.rooms {
            for d in room.doors.iter().flatten() {
                let o = self.world.obj(*d);
                if o.is_locked && !out.contains(&o.color) {
                    out.push(o.color);
                }
            }
        }
        out
    }

    /// `open_all_doors`.
    pub fn open_all_doors(&mut self) {
        for r in 0..self.rooms.len() {
            for k in 0..4 {
                if let Some(d) = self.rooms[r].doors[k] {
                    self.world.obj_mut(d).is_open = true;
                }
            }
        }
    }
}
