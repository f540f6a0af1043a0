//! BabyAI: the Baby language and its verifiers (`instr`), RoomGrid geometry (`layout`), the
//! episode (`env`).

pub mod bot;
pub mod env;
pub mod instr;
pub mod layout;
pub mod levels;
pub mod record;
pub mod replay;
pub mod roomgrid;
pub mod snapshot;

pub use bot::{Bot, BotError};
pub use env::{BabyAiEnv, StepResult};
pub use instr::{DescSpec, Instr, InstrSpec, Loc, ObjDesc, Status};
pub use layout::RoomLayout;
pub use levels::{generate, Generated, Level, UnknownLevel};
