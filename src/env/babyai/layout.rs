//! RoomGrid geometry (`minigrid/core/roomgrid.py`): rooms of `room_size` cells (walls included) that
//! share their walls, `num_cols x num_rows` of them.

use crate::env::grid::Pos;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct RoomLayout {
    pub room_size: i32,
    pub num_rows: i32,
    pub num_cols: i32,
}

impl RoomLayout {
    pub fn new(room_size: i32, num_rows: i32, num_cols: i32) -> RoomLayout {
        RoomLayout {
            room_size,
            num_rows,
            num_cols,
        }
    }

    /// `(room_size - 1) * num_cols + 1`.
    pub fn width(&self) -> i32 {
        (self.room_size - 1) * self.num_cols + 1
    }

    /// `(room_size - 1) * num_rows + 1`.
    pub fn height(&self) -> i32 {
        (self.room_size - 1) * self.num_rows + 1
    }

    /// Top-left corner (a wall cell) of room `(i, j)` (i = column, j = row).
    pub fn room_top(&self, i: i32, j: i32) -> Pos {
        Pos::new(i * (self.room_size - 1), j * (self.room_size - 1))
    }

    /// `room_from_pos`: the room `(i, j)` whose rectangle starts at or before `p`
    /// (`x // (room_size - 1)`), clamped to the grid of rooms.
    pub fn room_from_pos(&self, p: Pos) -> (i32, i32) {
        let i = (p.x.max(0) / (self.room_size - 1)).min(self.num_cols - 1);
        let j = (p.y.max(0) / (self.room_size - 1)).min(self.num_rows - 1);
        (i, j)
    }

    /// `Room.pos_inside`: inside room `(i, j)`'s rectangle, walls included (so a door on a shared wall
    /// is inside both rooms).
    pub fn pos_inside(&self, room: (i32, i32), p: Pos) -> bool {
        let top = self.room_top(room.0, room.1);
        p.x >= top.x && p.y >= top.y && p.x < top.x + self.room_size && p.y < top.y + self.room_size
    }

    /// The agent's temporary position after `RoomGrid._gen_grid`: the centre of the middle room.
    pub fn centre(&self) -> Pos {
        Pos::new(
            (self.num_cols / 2) * (self.room_size - 1) + self.room_size / 2,
            (self.num_rows / 2) * (self.room_size - 1) + self.room_size / 2,
        )
    }

    /// `room_size**2 * num_rows * num_cols`: the step budget per navigation.
    pub fn nav_time(&self) -> u32 {
        (self.room_size * self.room_size * self.num_rows * self.num_cols) as u32
    }
}
