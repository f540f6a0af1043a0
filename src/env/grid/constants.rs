//! MiniGrid's encoding tables (`minigrid/core/constants.py`, `core/actions.py`), one table per
//! encoding, used everywhere so that our observations are bit-identical to MiniGrid's.

use std::fmt;
use std::str::FromStr;

/// `OBJECT_TO_IDX`: the first channel of a cell encoding.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
#[repr(u8)]
pub enum ObjType {
    Unseen = 0,
    Empty = 1,
    Wall = 2,
    Floor = 3,
    Door = 4,
    Key = 5,
    Ball = 6,
    Box = 7,
    Goal = 8,
    Lava = 9,
    Agent = 10,
}

impl ObjType {
    pub const ALL: [ObjType; 11] = [
        ObjType::Unseen,
        ObjType::Empty,
        ObjType::Wall,
        ObjType::Floor,
        ObjType::Door,
        ObjType::Key,
        ObjType::Ball,
        ObjType::Box,
        ObjType::Goal,
        ObjType::Lava,
        ObjType::Agent,
    ];

    /// The MiniGrid type name (`"ball"`, `"door"`, ...).
    pub fn name(self) -> &'static str {
        match self {
            ObjType::Unseen => "unseen",
            ObjType::Empty => "empty",
            ObjType::Wall => "wall",
            ObjType::Floor => "floor",
            ObjType::Door => "door",
            ObjType::Key => "key",
            ObjType::Ball => "ball",
            ObjType::Box => "box",
            ObjType::Goal => "goal",
            ObjType::Lava => "lava",
            ObjType::Agent => "agent",
        }
    }

    pub fn from_index(i: u8) -> Option<ObjType> {
        ObjType::ALL.get(i as usize).copied()
    }

    pub fn index(self) -> u8 {
        self as u8
    }

    /// Key, ball and box can be picked up.
    pub fn can_pickup(self) -> bool {
        matches!(self, ObjType::Key | ObjType::Ball | ObjType::Box)
    }
}

impl fmt::Display for ObjType {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for ObjType {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        ObjType::ALL
            .iter()
            .copied()
            .find(|t| t.name() == s)
            .ok_or_else(|| format!("unknown object type '{s}' (expected one of: unseen, empty, wall, floor, door, key, ball, box, goal, lava, agent)"))
    }
}

/// `COLOR_TO_IDX`: the second channel of a cell encoding.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
#[repr(u8)]
pub enum Color {
    Red = 0,
    Green = 1,
    Blue = 2,
    Purple = 3,
    Yellow = 4,
    Grey = 5,
}

/// `COLOR_NAMES = sorted(COLORS)`: alphabetical, NOT index order. Every random colour choice in
/// MiniGrid indexes this list, so generators must use it to draw the same colours.
pub const COLOR_NAMES: [Color; 6] = [
    Color::Blue,
    Color::Green,
    Color::Grey,
    Color::Purple,
    Color::Red,
    Color::Yellow,
];

impl Color {
    /// In index order (`COLOR_TO_IDX`).
    pub const ALL: [Color; 6] = [
        Color::Red,
        Color::Green,
        Color::Blue,
        Color::Purple,
        Color::Yellow,
        Color::Grey,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Color::Red => "red",
            Color::Green => "green",
            Color::Blue => "blue",
            Color::Purple => "purple",
            Color::Yellow => "yellow",
            Color::Grey => "grey",
        }
    }

    pub fn from_index(i: u8) -> Option<Color> {
        Color::ALL.get(i as usize).copied()
    }

    pub fn index(self) -> u8 {
        self as u8
    }
}

impl fmt::Display for Color {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Color {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Color::ALL.iter().copied().find(|c| c.name() == s).ok_or_else(|| {
            format!("unknown colour '{s}' (expected one of: red, green, blue, purple, yellow, grey)")
        })
    }
}

/// `STATE_TO_IDX`: the third channel of a door's encoding.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum DoorState {
    Open = 0,
    Closed = 1,
    Locked = 2,
}

impl DoorState {
    pub fn name(self) -> &'static str {
        match self {
            DoorState::Open => "open",
            DoorState::Closed => "closed",
            DoorState::Locked => "locked",
        }
    }
    pub fn from_index(i: u8) -> Option<DoorState> {
        match i {
            0 => Some(DoorState::Open),
            1 => Some(DoorState::Closed),
            2 => Some(DoorState::Locked),
            _ => None,
        }
    }
}

impl FromStr for DoorState {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "open" => Ok(DoorState::Open),
            "closed" => Ok(DoorState::Closed),
            "locked" => Ok(DoorState::Locked),
            _ => Err(format!(
                "unknown door state '{s}' (expected open, closed or locked)"
            )),
        }
    }
}

/// MiniGrid's `Actions` (`Discrete(7)`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
#[repr(u8)]
pub enum Action {
    Left = 0,
    Right = 1,
    Forward = 2,
    Pickup = 3,
    Drop = 4,
    Toggle = 5,
    Done = 6,
}

impl Action {
    pub const ALL: [Action; 7] = [
        Action::Left,
        Action::Right,
        Action::Forward,
        Action::Pickup,
        Action::Drop,
        Action::Toggle,
        Action::Done,
    ];
    pub const COUNT: usize = 7;

    pub fn from_index(i: u8) -> Option<Action> {
        Action::ALL.get(i as usize).copied()
    }
    pub fn index(self) -> u8 {
        self as u8
    }
    pub fn name(self) -> &'static str {
        match self {
            Action::Left => "left",
            Action::Right => "right",
            Action::Forward => "forward",
            Action::Pickup => "pickup",
            Action::Drop => "drop",
            Action::Toggle => "toggle",
            Action::Done => "done",
        }
    }
}

impl fmt::Display for Action {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Action {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Action::ALL
            .iter()
            .copied()
            .find(|a| a.name() == s)
            .ok_or_else(|| format!("unknown action '{s}' (expected one of: left, right, forward, pickup, drop, toggle, done)"))
    }
}

/// `DIR_TO_VEC`: 0 = +x (right), 1 = +y (down), 2 = -x (left), 3 = -y (up).
pub const DIR_TO_VEC: [(i32, i32); 4] = [(1, 0), (0, 1), (-1, 0), (0, -1)];

/// The agent's square view is 7 cells wide (`agent_view_size`).
pub const VIEW_SIZE: usize = 7;
/// Bytes in one observation image: 7 x 7 x 3.
pub const IMAGE_LEN: usize = VIEW_SIZE * VIEW_SIZE * 3;
