//! The grid: `width x height` cells, stored row-major (`j * width + i`) like MiniGrid's `Grid`.

use super::object::{Cell, Pos};

#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Grid {
    pub width: i32,
    pub height: i32,
    cells: Vec<Cell>,
}

impl Grid {
    pub fn new(width: i32, height: i32) -> Grid {
        Grid {
            width,
            height,
            cells: vec![Cell::Empty; (width.max(0) * height.max(0)) as usize],
        }
    }

    #[inline]
    pub fn in_bounds(&self, p: Pos) -> bool {
        p.x >= 0 && p.y >= 0 && p.x < self.width && p.y < self.height
    }

    /// The cell at `p`; outside the grid reads as a wall (as `Grid.slice` does for the view).
    #[inline]
    pub fn get(&self, p: Pos) -> Cell {
        if self.in_bounds(p) {
            self.cells[(p.y * self.width + p.x) as usize]
        } else {
            Cell::Wall
        }
    }

    /// Sets the cell at `p`; writes outside the grid are ignored.
    #[inline]
    pub fn set(&mut self, p: Pos, c: Cell) {
        if self.in_bounds(p) {
            let w = self.width;
            self.cells[(p.y * w + p.x) as usize] = c;
        }
    }

    /// `Grid.horz_wall`.
    pub fn horz_wall(&mut self, x: i32, y: i32, len: i32) {
        for i in 0..len {
            self.set(Pos::new(x + i, y), Cell::Wall);
        }
    }

    /// `Grid.vert_wall`.
    pub fn vert_wall(&mut self, x: i32, y: i32, len: i32) {
        for j in 0..len {
            self.set(Pos::new(x, y + j), Cell::Wall);
        }
    }

    /// `Grid.wall_rect`: the four sides of a rectangle.
    pub fn wall_rect(&mut self, x: i32, y: i32, w: i32, h: i32) {
        self.horz_wall(x, y, w);
        self.horz_wall(x, y + h - 1, w);
        self.vert_wall(x, y, h);
        self.vert_wall(x + w - 1, y, h);
    }

    /// All cells in row-major order (y outer, x inner).
    pub fn cells(&self) -> &[Cell] {
        &self.cells
    }
}
