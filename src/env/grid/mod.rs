//! The MiniGrid core: encoding tables, objects, the grid, and the environment's step and observation.

pub mod cells;
pub mod constants;
pub mod env;
pub mod object;

pub use cells::Grid;
pub use constants::{Action, Color, DoorState, ObjType, COLOR_NAMES, DIR_TO_VEC, IMAGE_LEN};
pub use env::{process_vis, BaseStep, Image, MiniGrid, ViewGrid};
pub use object::{Cell, ObjId, Pos, WorldObj, EMPTY_ENC, WALL_ENC};
