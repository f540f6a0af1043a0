//! World objects and grid cells. Objects live in an arena (`Vec<WorldObj>`) and cells refer to them by
//! [`ObjId`], because MiniGrid's logic depends on object identity (`is` comparisons: what is carried,
//! which objects a description tracks, `preCarrying`).

use super::constants::{Color, DoorState, ObjType};
use std::ops::{Add, Mul, Neg, Sub};

/// A grid position or offset: `x` = column (0 = left), `y` = row (0 = top).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Default)]
pub struct Pos {
    pub x: i32,
    pub y: i32,
}

impl Pos {
    pub const fn new(x: i32, y: i32) -> Pos {
        Pos { x, y }
    }
    /// MiniGrid's "not in the grid" position of a carried object.
    pub const NOWHERE: Pos = Pos { x: -1, y: -1 };

    pub fn manhattan(self, other: Pos) -> i32 {
        (self.x - other.x).abs() + (self.y - other.y).abs()
    }
    pub fn dot(self, other: Pos) -> i32 {
        self.x * other.x + self.y * other.y
    }
}

impl From<(i32, i32)> for Pos {
    fn from((x, y): (i32, i32)) -> Pos {
        Pos { x, y }
    }
}

impl Add for Pos {
    type Output = Pos;
    fn add(self, o: Pos) -> Pos {
        Pos::new(self.x + o.x, self.y + o.y)
    }
}
impl Sub for Pos {
    type Output = Pos;
    fn sub(self, o: Pos) -> Pos {
        Pos::new(self.x - o.x, self.y - o.y)
    }
}
impl Neg for Pos {
    type Output = Pos;
    fn neg(self) -> Pos {
        Pos::new(-self.x, -self.y)
    }
}
impl Mul<i32> for Pos {
    type Output = Pos;
    fn mul(self, k: i32) -> Pos {
        Pos::new(self.x * k, self.y * k)
    }
}

/// Index of an object in the environment's object arena.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct ObjId(pub u16);

/// A movable or openable object: door, key, ball or box (walls are [`Cell::Wall`]).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct WorldObj {
    pub kind: ObjType,
    pub color: Color,
    /// Doors only.
    pub is_open: bool,
    /// Doors only.
    pub is_locked: bool,
    pub init_pos: Pos,
    /// [`Pos::NOWHERE`] while carried.
    pub cur_pos: Pos,
}

impl WorldObj {
    pub fn new(kind: ObjType, color: Color) -> WorldObj {
        WorldObj {
            kind,
            color,
            is_open: false,
            is_locked: false,
            init_pos: Pos::NOWHERE,
            cur_pos: Pos::NOWHERE,
        }
    }

    pub fn door(color: Color, state: DoorState) -> WorldObj {
        WorldObj {
            is_open: state == DoorState::Open,
            is_locked: state == DoorState::Locked,
            ..WorldObj::new(ObjType::Door, color)
        }
    }

    pub fn door_state(&self) -> DoorState {
        if self.is_open {
            DoorState::Open
        } else if self.is_locked {
            DoorState::Locked
        } else {
            DoorState::Closed
        }
    }

    /// `WorldObj.encode()`: (type, colour, state); state is 0 except for doors.
    pub fn encode(&self) -> [u8; 3] {
        let state = if self.kind == ObjType::Door {
            self.door_state() as u8
        } else {
            0
        };
        [self.kind.index(), self.color.index(), state]
    }

    /// Only open doors can be walked through.
    pub fn can_overlap(&self) -> bool {
        self.kind == ObjType::Door && self.is_open
    }

    /// Walls and closed doors block sight; everything else is see-through.
    pub fn see_behind(&self) -> bool {
        self.kind != ObjType::Door || self.is_open
    }
}

/// One grid cell. Walls carry no identity (MiniGrid never tracks them), and are always grey.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Default)]
pub enum Cell {
    #[default]
    Empty,
    Wall,
    Obj(ObjId),
}

impl Cell {
    pub fn is_empty(self) -> bool {
        self == Cell::Empty
    }
    pub fn obj(self) -> Option<ObjId> {
        match self {
            Cell::Obj(id) => Some(id),
            _ => None,
        }
    }
}

/// Encoding of a wall cell (also what MiniGrid shows for cells outside the grid).
pub const WALL_ENC: [u8; 3] = [ObjType::Wall as u8, Color::Grey as u8, 0];
/// Encoding of a visible empty cell.
pub const EMPTY_ENC: [u8; 3] = [ObjType::Empty as u8, 0, 0];
