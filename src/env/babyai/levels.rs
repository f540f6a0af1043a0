//! BabyAI level generators (`minigrid/envs/babyai/*.py`), seed for seed identical to MiniGrid 3.2.0:
//! [`generate`]`(level, seed)` is `gym.make(level.gym_id()).reset(seed=seed)`: same grid, agent
//! pose, mission string and `max_steps`.
//!
//! Each level's `gen_mission` is reproduced draw for draw on top of [`RoomGrid`]; the
//! `RoomGridLevel._gen_grid` loop regenerates from a fresh grid (the RNG is not reset) whenever an
//! attempt raises `RejectSampling` or `RecursionError`, and [`Generated::rejected`] counts those
//! attempts. The `LevelGen` family (GoToSeq, SynthSeq, BossLevel, ...) is driven by a
//! [`LevelGenConfig`].
//!
//! ```
//! use lcsd::env::babyai::{generate, Level};
//! let level: Level = "BabyAI-GoToLocal-v0".parse().unwrap();
//! let g = generate(level, 0);
//! assert_eq!(g.env.world.max_steps, 64);
//! assert!(g.env.mission.starts_with("go to "));
//! ```

use super::env::BabyAiEnv;
use super::instr::{DescSpec, Instr, InstrSpec, Loc, OBJ_TYPES, OBJ_TYPES_NOT_DOOR};
use super::layout::RoomLayout;
use super::roomgrid::{GenError, RoomGrid, RoomId};
use crate::env::grid::{Cell, Color, ObjId, ObjType, Pos, WorldObj, COLOR_NAMES};
use crate::env::rng::NpRng;
use crate::suggest::edit_distance;
use std::fmt;
use std::str::FromStr;

/// `connect_all`'s default `max_itrs`.
const CONNECT_MAX_ITRS: u32 = 5000;
/// `rand_obj`'s default `max_tries`.
const RAND_OBJ_MAX_TRIES: u32 = 100;
/// MiniGrid retries forever; a generator bug should not hang a caller, so give up (panic) after
/// this many rejected attempts for one reset. Real levels need fewer than 20.
const MAX_REJECTIONS: u32 = 1_000_000;

macro_rules! levels {
    ($($(#[$m:meta])* $v:ident => $id:literal,)*) => {
        /// A registered BabyAI level (gym id `BabyAI-<short>-v0`). The strict ("Debug") variants and
        /// `KeyInBox` (a box with contents) are not provided.
        #[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
        pub enum Level {
            $($(#[$m])* $v,)*
        }

        impl Level {
            /// Every level, in MiniGrid's registration order.
            pub const ALL: &'static [Level] = &[$(Level::$v,)*];

            /// The gymnasium id, e.g. `BabyAI-GoToSeq-v0`.
            pub fn gym_id(self) -> &'static str {
                match self {
                    $(Level::$v => $id,)*
                }
            }
        }
    };
}

levels! {
    GoToRedBallGrey => "BabyAI-GoToRedBallGrey-v0",
    GoToRedBall => "BabyAI-GoToRedBall-v0",
    GoToRedBallNoDists => "BabyAI-GoToRedBallNoDists-v0",
    GoToObj => "BabyAI-GoToObj-v0",
    GoToObjS4 => "BabyAI-GoToObjS4-v0",
    GoToObjS6 => "BabyAI-GoToObjS6-v1",
    GoToLocal => "BabyAI-GoToLocal-v0",
    GoToLocalS5N2 => "BabyAI-GoToLocalS5N2-v0",
    GoToLocalS6N2 => "BabyAI-GoToLocalS6N2-v0",
    GoToLocalS6N3 => "BabyAI-GoToLocalS6N3-v0",
    GoToLocalS6N4 => "BabyAI-GoToLocalS6N4-v0",
    GoToLocalS7N4 => "BabyAI-GoToLocalS7N4-v0",
    GoToLocalS7N5 => "BabyAI-GoToLocalS7N5-v0",
    GoToLocalS8N2 => "BabyAI-GoToLocalS8N2-v0",
    GoToLocalS8N3 => "BabyAI-GoToLocalS8N3-v0",
    GoToLocalS8N4 => "BabyAI-GoToLocalS8N4-v0",
    GoToLocalS8N5 => "BabyAI-GoToLocalS8N5-v0",
    GoToLocalS8N6 => "BabyAI-GoToLocalS8N6-v0",
    GoToLocalS8N7 => "BabyAI-GoToLocalS8N7-v0",
    GoTo => "BabyAI-GoTo-v0",
    GoToOpen => "BabyAI-GoToOpen-v0",
    GoToObjMaze => "BabyAI-GoToObjMaze-v0",
    GoToObjMazeOpen => "BabyAI-GoToObjMazeOpen-v0",
    GoToObjMazeS4R2 => "BabyAI-GoToObjMazeS4R2-v0",
    GoToObjMazeS4 => "BabyAI-GoToObjMazeS4-v0",
    GoToObjMazeS5 => "BabyAI-GoToObjMazeS5-v0",
    GoToObjMazeS6 => "BabyAI-GoToObjMazeS6-v0",
    GoToObjMazeS7 => "BabyAI-GoToObjMazeS7-v0",
    GoToImpUnlock => "BabyAI-GoToImpUnlock-v0",
    GoToSeq => "BabyAI-GoToSeq-v0",
    GoToSeqS5R2 => "BabyAI-GoToSeqS5R2-v0",
    GoToRedBlueBall => "BabyAI-GoToRedBlueBall-v0",
    GoToDoor => "BabyAI-GoToDoor-v0",
    GoToObjDoor => "BabyAI-GoToObjDoor-v0",
    Open => "BabyAI-Open-v0",
    OpenRedDoor => "BabyAI-OpenRedDoor-v0",
    OpenDoor => "BabyAI-OpenDoor-v0",
    OpenDoorColor => "BabyAI-OpenDoorColor-v0",
    OpenDoorLoc => "BabyAI-OpenDoorLoc-v0",
    OpenTwoDoors => "BabyAI-OpenTwoDoors-v0",
    OpenRedBlueDoors => "BabyAI-OpenRedBlueDoors-v0",
    OpenDoorsOrderN2 => "BabyAI-OpenDoorsOrderN2-v0",
    OpenDoorsOrderN4 => "BabyAI-OpenDoorsOrderN4-v0",
    Pickup => "BabyAI-Pickup-v0",
    UnblockPickup => "BabyAI-UnblockPickup-v0",
    PickupLoc => "BabyAI-PickupLoc-v0",
    PickupDist => "BabyAI-PickupDist-v0",
    PickupAbove => "BabyAI-PickupAbove-v0",
    PutNextLocal => "BabyAI-PutNextLocal-v0",
    PutNextLocalS5N3 => "BabyAI-PutNextLocalS5N3-v0",
    PutNextLocalS6N4 => "BabyAI-PutNextLocalS6N4-v0",
    PutNextS4N1 => "BabyAI-PutNextS4N1-v0",
    PutNextS5N2 => "BabyAI-PutNextS5N2-v0",
    PutNextS5N1 => "BabyAI-PutNextS5N1-v0",
    PutNextS6N3 => "BabyAI-PutNextS6N3-v0",
    PutNextS7N4 => "BabyAI-PutNextS7N4-v0",
    PutNextS5N2Carrying => "BabyAI-PutNextS5N2Carrying-v0",
    PutNextS6N3Carrying => "BabyAI-PutNextS6N3Carrying-v0",
    PutNextS7N4Carrying => "BabyAI-PutNextS7N4Carrying-v0",
    Unlock => "BabyAI-Unlock-v0",
    UnlockLocal => "BabyAI-UnlockLocal-v0",
    UnlockLocalDist => "BabyAI-UnlockLocalDist-v0",
    UnlockPickup => "BabyAI-UnlockPickup-v0",
    UnlockPickupDist => "BabyAI-UnlockPickupDist-v0",
    BlockedUnlockPickup => "BabyAI-BlockedUnlockPickup-v0",
    UnlockToUnlock => "BabyAI-UnlockToUnlock-v0",
    ActionObjDoor => "BabyAI-ActionObjDoor-v0",
    FindObjS5 => "BabyAI-FindObjS5-v0",
    FindObjS6 => "BabyAI-FindObjS6-v0",
    FindObjS7 => "BabyAI-FindObjS7-v0",
    KeyCorridor => "BabyAI-KeyCorridor-v0",
    KeyCorridorS3R1 => "BabyAI-KeyCorridorS3R1-v0",
    KeyCorridorS3R2 => "BabyAI-KeyCorridorS3R2-v0",
    KeyCorridorS3R3 => "BabyAI-KeyCorridorS3R3-v0",
    KeyCorridorS4R3 => "BabyAI-KeyCorridorS4R3-v0",
    KeyCorridorS5R3 => "BabyAI-KeyCorridorS5R3-v0",
    KeyCorridorS6R3 => "BabyAI-KeyCorridorS6R3-v0",
    OneRoomS8 => "BabyAI-OneRoomS8-v0",
    OneRoomS12 => "BabyAI-OneRoomS12-v0",
    OneRoomS16 => "BabyAI-OneRoomS16-v0",
    OneRoomS20 => "BabyAI-OneRoomS20-v0",
    MoveTwoAcrossS5N2 => "BabyAI-MoveTwoAcrossS5N2-v0",
    MoveTwoAcrossS8N9 => "BabyAI-MoveTwoAcrossS8N9-v0",
    Synth => "BabyAI-Synth-v0",
    SynthS5R2 => "BabyAI-SynthS5R2-v0",
    SynthLoc => "BabyAI-SynthLoc-v0",
    SynthSeq => "BabyAI-SynthSeq-v0",
    MiniBossLevel => "BabyAI-MiniBossLevel-v0",
    BossLevel => "BabyAI-BossLevel-v0",
    BossLevelNoUnlock => "BabyAI-BossLevelNoUnlock-v0",
}

/// An action kind of `LevelGen.rand_instr` (`action_kinds`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum ActionKind {
    GoTo,
    Pickup,
    Open,
    PutNext,
}

/// An instruction kind of `LevelGen.rand_instr` (`instr_kinds`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum InstrKind {
    /// A single action.
    Action,
    /// "A and B" (two actions).
    And,
    /// "A, then B" or "A after you B" (actions or Ands).
    Seq,
}

/// `LevelGen`'s options (`envs/babyai/core/levelgen.py`). `Default` is `LevelGen`'s defaults,
/// which is BossLevel.
#[derive(Clone, Debug, PartialEq)]
pub struct LevelGenConfig {
    /// Room side, walls included.
    pub room_size: i32,
    pub num_rows: i32,
    pub num_cols: i32,
    /// Distractors added in random rooms (`all_unique=False`).
    pub num_dists: usize,
    /// Probability of a locked room (the float is drawn even when this is 0).
    pub locked_room_prob: f64,
    /// Whether descriptions may carry a location ("on your left", ...).
    pub locations: bool,
    /// If false, every object must be reachable without moving another (`check_objs_reachable`);
    /// if true, descriptions of keys that open a locked door are rejected.
    pub unblocking: bool,
    /// If false and there is a locked room, each description must match an object outside it.
    pub implicit_unlock: bool,
    /// `action_kinds`, in the order drawn from.
    pub action_kinds: Vec<ActionKind>,
    /// `instr_kinds`, in the order drawn from.
    pub instr_kinds: Vec<InstrKind>,
}

impl Default for LevelGenConfig {
    fn default() -> Self {
        LevelGenConfig {
            room_size: 8,
            num_rows: 3,
            num_cols: 3,
            num_dists: 18,
            locked_room_prob: 0.5,
            locations: true,
            unblocking: true,
            implicit_unlock: true,
            action_kinds: vec![
                ActionKind::GoTo,
                ActionKind::Pickup,
                ActionKind::Open,
                ActionKind::PutNext,
            ],
            instr_kinds: vec![InstrKind::Action, InstrKind::And, InstrKind::Seq],
        }
    }
}

impl LevelGenConfig {
    pub fn layout(&self) -> RoomLayout {
        RoomLayout::new(self.room_size, self.num_rows, self.num_cols)
    }
}

/// How `OpenDoor` describes its target.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum SelectBy {
    Color,
    Loc,
}

/// The generator of a level, with the options its gym registration passes.
#[derive(Clone, Debug, PartialEq)]
enum Kind {
    LevelGen(LevelGenConfig),
    GoToRedBall {
        num_dists: usize,
        grey: bool,
    },
    GoToObj,
    GoToLocal {
        num_dists: usize,
    },
    GoTo {
        num_dists: usize,
        doors_open: bool,
    },
    GoToImpUnlock,
    GoToRedBlueBall {
        num_dists: usize,
    },
    GoToDoor,
    GoToObjDoor,
    Open,
    OpenRedDoor,
    OpenDoor {
        select_by: Option<SelectBy>,
    },
    OpenTwoDoors {
        first: Option<Color>,
        second: Option<Color>,
    },
    OpenDoorsOrder {
        num_doors: usize,
    },
    Pickup,
    UnblockPickup,
    PickupDist,
    PickupAbove,
    PutNextLocal {
        num_objs: usize,
    },
    PutNext {
        objs_per_room: usize,
        start_carrying: bool,
    },
    Unlock,
    UnlockLocal {
        distractors: bool,
    },
    UnlockPickup {
        distractors: bool,
    },
    BlockedUnlockPickup,
    UnlockToUnlock,
    ActionObjDoor,
    FindObj,
    KeyCorridor,
    OneRoom,
    MoveTwoAcross {
        objs_per_room: usize,
    },
}

/// A level's room layout, fixed step budget (None: computed from the instruction) and generator.
#[derive(Clone, Debug, PartialEq)]
struct Params {
    layout: RoomLayout,
    max_steps: Option<u32>,
    kind: Kind,
}

fn params(level: Level) -> Params {
    use Kind as K;
    use Level as L;
    let p = |rs: i32, rows: i32, cols: i32, max_steps: Option<u32>, kind: Kind| Params {
        layout: RoomLayout::new(rs, rows, cols),
        max_steps,
        kind,
    };
    // Most RoomGridLevels keep RoomGrid's 3x3 default.
    let p33 = |rs: i32, kind: Kind| p(rs, 3, 3, None, kind);
    let p11 = |rs: i32, kind: Kind| p(rs, 1, 1, None, kind);
    let lg = |cfg: LevelGenConfig| {
        p(
            cfg.room_size,
            cfg.num_rows,
            cfg.num_cols,
            None,
            K::LevelGen(cfg),
        )
    };
    let red_ball = |n, grey| p11(8, K::GoToRedBall { num_dists: n, grey });
    let local = |rs, n| p11(rs, K::GoToLocal { num_dists: n });
    let goto = |rs, rows, cols, n, open| {
        p(
            rs,
            rows,
            cols,
            None,
            K::GoTo {
                num_dists: n,
                doors_open: open,
            },
        )
    };
    let put_next = |rs: i32, n, carry| {
        p(
            rs,
            1,
            2,
            Some(8 * (rs * rs) as u32),
            K::PutNext {
                objs_per_room: n,
                start_carrying: carry,
            },
        )
    };
    let corridor = |rs: i32, rows| p(rs, rows, 3, Some(30 * (rs * rs) as u32), K::KeyCorridor);
    let find = |rs: i32| p(rs, 3, 3, Some(20 * (rs * rs) as u32), K::FindObj);
    let across = |rs: i32, n| {
        p(
            rs,
            1,
            2,
            Some(16 * (rs * rs) as u32),
            K::MoveTwoAcross { objs_per_room: n },
        )
    };
    match level {
        L::GoToRedBallGrey => red_ball(7, true),
        L::GoToRedBall => red_ball(7, false),
        L::GoToRedBallNoDists => red_ball(0, false),
        L::GoToObj => p11(8, K::GoToObj),
        L::GoToObjS4 => p11(4, K::GoToObj),
        L::GoToObjS6 => p11(6, K::GoToObj),
        L::GoToLocal => local(8, 8),
        L::GoToLocalS5N2 => local(5, 2),
        L::GoToLocalS6N2 => local(6, 2),
        L::GoToLocalS6N3 => local(6, 3),
        L::GoToLocalS6N4 => local(6, 4),
        L::GoToLocalS7N4 => local(7, 4),
        L::GoToLocalS7N5 => local(7, 5),
        L::GoToLocalS8N2 => local(8, 2),
        L::GoToLocalS8N3 => local(8, 3),
        L::GoToLocalS8N4 => local(8, 4),
        L::GoToLocalS8N5 => local(8, 5),
        L::GoToLocalS8N6 => local(8, 6),
        L::GoToLocalS8N7 => local(8, 7),
        L::GoTo => goto(8, 3, 3, 18, false),
        L::GoToOpen => goto(8, 3, 3, 18, true),
        L::GoToObjMaze => goto(8, 3, 3, 1, false),
        L::GoToObjMazeOpen => goto(8, 3, 3, 1, true),
        L::GoToObjMazeS4R2 => goto(4, 2, 2, 1, false),
        L::GoToObjMazeS4 => goto(4, 3, 3, 1, false),
        L::GoToObjMazeS5 => goto(5, 3, 3, 1, false),
        L::GoToObjMazeS6 => goto(6, 3, 3, 1, false),
        L::GoToObjMazeS7 => goto(7, 3, 3, 1, false),
        L::GoToImpUnlock => p33(8, K::GoToImpUnlock),
        L::GoToSeq | L::GoToSeqS5R2 => lg(level.levelgen_config().unwrap()),
        L::GoToRedBlueBall => p11(8, K::GoToRedBlueBall { num_dists: 7 }),
        L::GoToDoor => p33(7, K::GoToDoor),
        L::GoToObjDoor => p33(8, K::GoToObjDoor),
        L::Open => p33(8, K::Open),
        L::OpenRedDoor => p(5, 1, 2, None, K::OpenRedDoor),
        L::OpenDoor => p33(8, K::OpenDoor { select_by: None }),
        L::OpenDoorColor => p33(
            8,
            K::OpenDoor {
                select_by: Some(SelectBy::Color),
            },
        ),
        L::OpenDoorLoc => p33(
            8,
            K::OpenDoor {
                select_by: Some(SelectBy::Loc),
            },
        ),
        L::OpenTwoDoors => p(
            6,
            3,
            3,
            Some(720),
            K::OpenTwoDoors {
                first: None,
                second: None,
            },
        ),
        L::OpenRedBlueDoors => p(
            6,
            3,
            3,
            Some(720),
            K::OpenTwoDoors {
                first: Some(Color::Red),
                second: Some(Color::Blue),
            },
        ),
        L::OpenDoorsOrderN2 => p(6, 3, 3, Some(720), K::OpenDoorsOrder { num_doors: 2 }),
        L::OpenDoorsOrderN4 => p(6, 3, 3, Some(720), K::OpenDoorsOrder { num_doors: 4 }),
        L::Pickup => p33(8, K::Pickup),
        L::UnblockPickup => p33(8, K::UnblockPickup),
        L::PickupLoc => lg(level.levelgen_config().unwrap()),
        L::PickupDist => p11(7, K::PickupDist),
        L::PickupAbove => p(6, 3, 3, Some(288), K::PickupAbove),
        L::PutNextLocal => p11(8, K::PutNextLocal { num_objs: 8 }),
        L::PutNextLocalS5N3 => p11(5, K::PutNextLocal { num_objs: 3 }),
        L::PutNextLocalS6N4 => p11(6, K::PutNextLocal { num_objs: 4 }),
        L::PutNextS4N1 => put_next(4, 1, false),
        L::PutNextS5N2 => put_next(5, 2, false),
        L::PutNextS5N1 => put_next(5, 1, false),
        L::PutNextS6N3 => put_next(6, 3, false),
        L::PutNextS7N4 => put_next(7, 4, false),
        L::PutNextS5N2Carrying => put_next(5, 2, true),
        L::PutNextS6N3Carrying => put_next(6, 3, true),
        L::PutNextS7N4Carrying => put_next(7, 4, true),
        L::Unlock => p33(8, K::Unlock),
        L::UnlockLocal => p33(8, K::UnlockLocal { distractors: false }),
        L::UnlockLocalDist => p33(8, K::UnlockLocal { distractors: true }),
        // MiniGrid's UnlockPickup tests `max is None` instead of `max_steps`, so its step budget
        // is the computed one.
        L::UnlockPickup => p(6, 1, 2, None, K::UnlockPickup { distractors: false }),
        L::UnlockPickupDist => p(6, 1, 2, None, K::UnlockPickup { distractors: true }),
        L::BlockedUnlockPickup => p(6, 1, 2, Some(16 * 36), K::BlockedUnlockPickup),
        L::UnlockToUnlock => p(6, 1, 3, Some(30 * 36), K::UnlockToUnlock),
        L::ActionObjDoor => p33(7, K::ActionObjDoor),
        L::FindObjS5 => find(5),
        L::FindObjS6 => find(6),
        L::FindObjS7 => find(7),
        L::KeyCorridor => corridor(6, 3),
        L::KeyCorridorS3R1 => corridor(3, 1),
        L::KeyCorridorS3R2 => corridor(3, 2),
        L::KeyCorridorS3R3 => corridor(3, 3),
        L::KeyCorridorS4R3 => corridor(4, 3),
        L::KeyCorridorS5R3 => corridor(5, 3),
        L::KeyCorridorS6R3 => corridor(6, 3),
        L::OneRoomS8 => p11(8, K::OneRoom),
        L::OneRoomS12 => p11(12, K::OneRoom),
        L::OneRoomS16 => p11(16, K::OneRoom),
        L::OneRoomS20 => p11(20, K::OneRoom),
        L::MoveTwoAcrossS5N2 => across(5, 2),
        L::MoveTwoAcrossS8N9 => across(8, 9),
        L::Synth
        | L::SynthS5R2
        | L::SynthLoc
        | L::SynthSeq
        | L::MiniBossLevel
        | L::BossLevel
        | L::BossLevelNoUnlock => lg(level.levelgen_config().unwrap()),
    }
}

impl Level {
    /// The level's name without `BabyAI-` and the version, e.g. `GoToSeq`.
    pub fn short_name(self) -> &'static str {
        let id = &self.gym_id()["BabyAI-".len()..];
        &id[..id.rfind('-').unwrap_or(id.len())]
    }

    /// The Python class MiniGrid registers the level with (`type(env.unwrapped).__name__`, the
    /// `env_class` of a snapshot record): the short name, except for the levels registered as
    /// options of another class (`GoToLocalS8N7` is a `GoToLocal`, `GoToOpen` a `GoTo`).
    pub fn python_class(self) -> &'static str {
        use Level as L;
        match self {
            L::GoToObjS4 | L::GoToObjS6 => "GoToObj",
            L::GoToLocalS5N2
            | L::GoToLocalS6N2
            | L::GoToLocalS6N3
            | L::GoToLocalS6N4
            | L::GoToLocalS7N4
            | L::GoToLocalS7N5
            | L::GoToLocalS8N2
            | L::GoToLocalS8N3
            | L::GoToLocalS8N4
            | L::GoToLocalS8N5
            | L::GoToLocalS8N6
            | L::GoToLocalS8N7 => "GoToLocal",
            L::GoToOpen
            | L::GoToObjMaze
            | L::GoToObjMazeOpen
            | L::GoToObjMazeS4R2
            | L::GoToObjMazeS4
            | L::GoToObjMazeS5
            | L::GoToObjMazeS6
            | L::GoToObjMazeS7 => "GoTo",
            L::GoToSeqS5R2 => "GoToSeq",
            L::OpenDoorColor | L::OpenDoorLoc => "OpenDoor",
            L::OpenRedBlueDoors => "OpenTwoDoors",
            L::OpenDoorsOrderN2 | L::OpenDoorsOrderN4 => "OpenDoorsOrder",
            L::PutNextLocalS5N3 | L::PutNextLocalS6N4 => "PutNextLocal",
            L::PutNextS4N1
            | L::PutNextS5N2
            | L::PutNextS5N1
            | L::PutNextS6N3
            | L::PutNextS7N4
            | L::PutNextS5N2Carrying
            | L::PutNextS6N3Carrying
            | L::PutNextS7N4Carrying => "PutNext",
            L::UnlockLocalDist => "UnlockLocal",
            L::UnlockPickupDist => "UnlockPickup",
            L::FindObjS6 | L::FindObjS7 => "FindObjS5",
            L::KeyCorridorS3R1
            | L::KeyCorridorS3R2
            | L::KeyCorridorS3R3
            | L::KeyCorridorS4R3
            | L::KeyCorridorS5R3
            | L::KeyCorridorS6R3 => "KeyCorridor",
            L::OneRoomS12 | L::OneRoomS16 | L::OneRoomS20 => "OneRoomS8",
            L::MoveTwoAcrossS5N2 | L::MoveTwoAcrossS8N9 => "MoveTwoAcross",
            L::SynthS5R2 => "Synth",
            _ => self.short_name(),
        }
    }

    /// Accepts the gym id (`BabyAI-GoToSeq-v0`) or the short name (`GoToSeq`), case-sensitively.
    pub fn from_name(name: &str) -> Result<Level, UnknownLevel> {
        Level::ALL
            .iter()
            .copied()
            .find(|l| l.gym_id() == name || l.short_name() == name)
            .ok_or_else(|| UnknownLevel::new(name))
    }

    /// The room layout (room size and number of rooms).
    pub fn layout(self) -> RoomLayout {
        params(self).layout
    }

    /// The step budget fixed by the level's constructor, if any (otherwise `max_steps` is
    /// `num_navs * room_size^2 * rows * cols`, computed per instruction).
    pub fn fixed_max_steps(self) -> Option<u32> {
        params(self).max_steps
    }

    /// The `LevelGen` options of the levels built on `LevelGen`.
    pub fn levelgen_config(self) -> Option<LevelGenConfig> {
        use Level as L;
        let base = LevelGenConfig::default();
        let synth = |instr_kinds: Vec<InstrKind>, locations| LevelGenConfig {
            instr_kinds,
            locations,
            unblocking: true,
            implicit_unlock: false,
            ..LevelGenConfig::default()
        };
        let goto_seq = LevelGenConfig {
            action_kinds: vec![ActionKind::GoTo],
            locked_room_prob: 0.0,
            locations: false,
            unblocking: false,
            ..LevelGenConfig::default()
        };
        Some(match self {
            L::GoToSeq => goto_seq,
            L::GoToSeqS5R2 => LevelGenConfig {
                room_size: 5,
                num_rows: 2,
                num_cols: 2,
                num_dists: 4,
                ..goto_seq
            },
            L::PickupLoc => LevelGenConfig {
                action_kinds: vec![ActionKind::Pickup],
                instr_kinds: vec![InstrKind::Action],
                num_rows: 1,
                num_cols: 1,
                num_dists: 8,
                locked_room_prob: 0.0,
                locations: true,
                unblocking: false,
                ..base
            },
            L::Synth => synth(vec![InstrKind::Action], false),
            L::SynthS5R2 => LevelGenConfig {
                room_size: 5,
                num_rows: 2,
                ..synth(vec![InstrKind::Action], false)
            },
            L::SynthLoc => synth(vec![InstrKind::Action], true),
            L::SynthSeq => synth(base.instr_kinds.clone(), true),
            L::MiniBossLevel => LevelGenConfig {
                num_cols: 2,
                num_rows: 2,
                room_size: 5,
                num_dists: 7,
                locked_room_prob: 0.25,
                ..base
            },
            L::BossLevel => base,
            L::BossLevelNoUnlock => LevelGenConfig {
                locked_room_prob: 0.0,
                implicit_unlock: false,
                ..base
            },
            _ => return None,
        })
    }
}

impl fmt::Display for Level {
    /// The short name.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.short_name())
    }
}

impl FromStr for Level {
    type Err = UnknownLevel;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Level::from_name(s)
    }
}

/// Written as the gym id (`"BabyAI-GoToSeq-v0"`), the name MiniGrid and the checkpoint and data
/// formats use; [`level_short`] writes the short name instead (experiment rows).
impl serde::Serialize for Level {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(self.gym_id())
    }
}

/// Read from the gym id or the short name; an unknown name is an error that says so (with the
/// closest level, if one is close).
impl<'de> serde::Deserialize<'de> for Level {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let name = <std::borrow::Cow<'de, str> as serde::Deserialize>::deserialize(d)?;
        Level::from_name(&name).map_err(serde::de::Error::custom)
    }
}

/// `#[serde(with = "level_short")]`: a [`Level`] written as its short name (`"GoToSeq"`) and read
/// from either name.
pub mod level_short {
    use super::Level;
    pub fn serialize<S: serde::Serializer>(l: &Level, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(l.short_name())
    }
    pub fn deserialize<'de, D: serde::Deserializer<'de>>(d: D) -> Result<Level, D::Error> {
        serde::Deserialize::deserialize(d)
    }
}

/// A level name that is neither a gym id nor a short name of any [`Level`].
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct UnknownLevel {
    pub name: String,
    /// The closest valid short name, if any is reasonably close.
    pub suggestion: Option<&'static str>,
}

impl UnknownLevel {
    fn new(name: &str) -> UnknownLevel {
        let lower = name.to_lowercase();
        let mut best: Option<(usize, &'static str)> = None;
        for l in Level::ALL {
            for cand in [l.short_name(), l.gym_id()] {
                let d = edit_distance(&lower, &cand.to_lowercase());
                if best.is_none_or(|(bd, _)| d < bd) {
                    best = Some((d, l.short_name()));
                }
            }
        }
        let suggestion = best
            .filter(|&(d, s)| d <= (s.len() / 2).max(3))
            .map(|(_, s)| s);
        UnknownLevel {
            name: name.to_string(),
            suggestion,
        }
    }
}

impl fmt::Display for UnknownLevel {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "unknown BabyAI level '{}'", self.name)?;
        if let Some(s) = self.suggestion {
            write!(f, "; did you mean '{s}'?")?;
        }
        f.write_str(
            " (names are case-sensitive; valid levels, also accepted as 'BabyAI-<name>-v0': ",
        )?;
        for (k, l) in Level::ALL.iter().enumerate() {
            if k > 0 {
                f.write_str(", ")?;
            }
            f.write_str(l.short_name())?;
        }
        f.write_str(")")
    }
}

impl std::error::Error for UnknownLevel {}

/// A generated episode start: the result of `env.reset(seed=seed)`.
#[derive(Clone, Debug)]
pub struct Generated {
    pub env: BabyAiEnv,
    /// Attempts thrown away (`RejectSampling` or `RecursionError`) before this one was accepted.
    pub rejected: u32,
    pub seed: u64,
    pub level: Level,
}

/// `gym.make(level.gym_id()).reset(seed=seed)`: the same level MiniGrid generates for this seed.
pub fn generate(level: Level, seed: u64) -> Generated {
    let mut rng = NpRng::from_seed(seed);
    let (env, rejected) = generate_with_rng(level, &mut rng);
    Generated {
        env,
        rejected,
        seed,
        level,
    }
}

/// Generates from an existing RNG stream (a Python `reset()` without a seed continues the stream
/// of the previous reset). Returns the episode and the number of rejected attempts; `rng` is left
/// where MiniGrid's would be.
pub fn generate_with_rng(level: Level, rng: &mut NpRng) -> (BabyAiEnv, u32) {
    let p = params(level);
    run_level(&p.kind, p.layout, p.max_steps, rng)
}

/// A `LevelGen` level with custom options, from `seed`.
pub fn generate_levelgen(cfg: &LevelGenConfig, seed: u64) -> (BabyAiEnv, u32) {
    let mut rng = NpRng::from_seed(seed);
    run_level(&Kind::LevelGen(cfg.clone()), cfg.layout(), None, &mut rng)
}

/// What a `gen_mission` produced.
struct Mission {
    spec: InstrSpec,
    /// PutNext's `start_carrying`: the object taken out of the grid into the agent's hands after
    /// the reset.
    carry: Option<ObjId>,
}

impl From<InstrSpec> for Mission {
    fn from(spec: InstrSpec) -> Mission {
        Mission { spec, carry: None }
    }
}

/// `RoomGridLevel.reset`: `_gen_grid`'s rejection loop, then the mission string, the verifier and
/// `max_steps`.
fn run_level(
    kind: &Kind,
    layout: RoomLayout,
    max_steps: Option<u32>,
    rng: &mut NpRng,
) -> (BabyAiEnv, u32) {
    let mut rg = RoomGrid::new(layout, rng.clone());
    let unblocking = matches!(kind, Kind::LevelGen(c) if c.unblocking);
    let mut rejected = 0u32;
    let mission = loop {
        rg.gen_grid();
        let attempt = gen_mission(kind, &mut rg)
            .and_then(|m| validate_instrs(&rg, &m.spec, unblocking).map(|()| m));
        match attempt {
            Ok(m) => break m,
            Err(_) => {
                rejected += 1;
                assert!(
                    rejected < MAX_REJECTIONS,
                    "level generation rejected {rejected} attempts in a row"
                );
            }
        }
    };
    *rng = rg.rng.clone();
    let RoomGrid { world, layout, .. } = rg;
    // The mission's article counts the walls a colour-only grey description matches in MiniGrid
    // (`ObjDesc::matching_walls`), here and when a record is replayed.
    let mut env = BabyAiEnv::start(world, layout, mission.spec, max_steps);
    if let Some(id) = mission.carry {
        let p = env.world.obj(id).init_pos;
        env.start_carrying(id, p);
    }
    (env, rejected)
}

fn has_put_next(spec: &InstrSpec) -> bool {
    match spec {
        InstrSpec::PutNext { .. } => true,
        InstrSpec::Before(a, b) | InstrSpec::After(a, b) | InstrSpec::And(a, b) => {
            has_put_next(a) || has_put_next(b)
        }
        _ => false,
    }
}

fn has_key_desc(spec: &InstrSpec) -> bool {
    let key = |d: &DescSpec| d.typ == Some(ObjType::Key) && d.color.is_some();
    match spec {
        InstrSpec::GoTo(d) | InstrSpec::Open(d) | InstrSpec::Pickup(d) => key(d),
        InstrSpec::PutNext { mv, fixed } => key(mv) || key(fixed),
        InstrSpec::Before(a, b) | InstrSpec::After(a, b) | InstrSpec::And(a, b) => {
            has_key_desc(a) || has_key_desc(b)
        }
    }
}

/// `RoomGridLevel.validate_instrs`. Only PutNext and (with `unblocking`) coloured key descriptions
/// can be rejected, so other instructions skip building a verifier.
fn validate_instrs(rg: &RoomGrid, spec: &InstrSpec, unblocking: bool) -> Result<(), GenError> {
    let check_keys = unblocking && has_key_desc(spec);
    if !has_put_next(spec) && !check_keys {
        return Ok(());
    }
    let colors = if check_keys {
        Some(rg.locked_door_colors())
    } else {
        None
    };
    Instr::new(spec.clone())
        .validate(&rg.world, &rg.layout, colors.as_deref())
        .map_err(GenError::Reject)
}

fn desc(o: &WorldObj) -> DescSpec {
    DescSpec::new(Some(o.kind), Some(o.color), None)
}

fn desc_of(rg: &RoomGrid, id: ObjId) -> DescSpec {
    desc(rg.world.obj(id))
}

fn type_desc(t: ObjType) -> DescSpec {
    DescSpec::new(Some(t), None, None)
}

/// `room_from_pos(agent) is locked_room` retry loop around `place_agent()`.
fn place_agent_outside(rg: &mut RoomGrid, locked: Option<RoomId>) -> Result<(), GenError> {
    loop {
        rg.place_agent(None, None, true)?;
        if Some(rg.room_from_pos(rg.world.agent_pos)) != locked {
            return Ok(());
        }
    }
}

/// The levels' `gen_mission`, draw for draw.
fn gen_mission(kind: &Kind, rg: &mut RoomGrid) -> Result<Mission, GenError> {
    use InstrSpec as I;
    let cols = rg.layout.num_cols;
    let rows = rg.layout.num_rows;
    Ok(match *kind {
        Kind::LevelGen(ref cfg) => level_gen(cfg, rg)?.into(),
        Kind::GoToRedBall { num_dists, grey } => {
            rg.place_agent(None, None, true)?;
            let obj = rg.add_object(0, 0, Some(ObjType::Ball), Some(Color::Red))?;
            let dists = rg.add_distractors(None, None, num_dists, false)?;
            if grey {
                for d in dists {
                    rg.world.obj_mut(d).color = Color::Grey;
                }
            }
            rg.check_objs_reachable()?;
            I::GoTo(desc_of(rg, obj)).into()
        }
        Kind::GoToObj => {
            rg.place_agent(None, None, true)?;
            let objs = rg.add_distractors(None, None, 1, true)?;
            I::GoTo(desc_of(rg, objs[0])).into()
        }
        Kind::GoToLocal { num_dists } => {
            rg.place_agent(None, None, true)?;
            let objs = rg.add_distractors(None, None, num_dists, false)?;
            rg.check_objs_reachable()?;
            let obj = *rg.rng.rand_elem(&objs);
            I::GoTo(desc_of(rg, obj)).into()
        }
        Kind::GoTo {
            num_dists,
            doors_open,
        } => {
            rg.place_agent(None, None, true)?;
            rg.connect_all(&COLOR_NAMES, CONNECT_MAX_ITRS)?;
            let objs = rg.add_distractors(None, None, num_dists, false)?;
            rg.check_objs_reachable()?;
            let obj = *rg.rng.rand_elem(&objs);
            let spec = I::GoTo(desc_of(rg, obj));
            if doors_open {
                rg.open_all_doors();
            }
            spec.into()
        }
        Kind::GoToImpUnlock | Kind::Unlock => {
            let id = rg.rng.rand_int(0, cols as i64) as i32;
            let jd = rg.rng.rand_int(0, rows as i64) as i32;
            let door = rg.add_door(id, jd, None, None, Some(true));
            let locked_room = rg.room_id(id, jd);
            let door_color = rg.world.obj(door).color;
            // MiniGrid retries `if ik is id and jk is jd`, comparing numpy integers by identity,
            // which is never true: the key goes in the first room drawn, possibly the locked one.
            let ik = rg.rng.rand_int(0, cols as i64) as i32;
            let jk = rg.rng.rand_int(0, rows as i64) as i32;
            rg.add_object(ik, jk, Some(ObjType::Key), Some(door_color))?;
            let imp_unlock = matches!(kind, Kind::GoToImpUnlock);
            if !imp_unlock && rg.rng.rand_bool() {
                let colors: Vec<Color> = COLOR_NAMES
                    .iter()
                    .copied()
                    .filter(|&c| c != door_color)
                    .collect();
                rg.connect_all(&colors, CONNECT_MAX_ITRS)?;
            } else {
                rg.connect_all(&COLOR_NAMES, CONNECT_MAX_ITRS)?;
            }
            // Likewise `if i is not id or j is not jd` is always true: every room, the locked one
            // included, gets distractors.
            let n = if imp_unlock { 2 } else { 3 };
            for i in 0..cols {
                for j in 0..rows {
                    rg.add_distractors(Some(i), Some(j), n, false)?;
                }
            }
            place_agent_outside(rg, Some(locked_room))?;
            rg.check_objs_reachable()?;
            if imp_unlock {
                let objs = rg.add_distractors(Some(id), Some(jd), 1, false)?;
                I::GoTo(desc_of(rg, objs[0])).into()
            } else {
                I::Open(desc_of(rg, door)).into()
            }
        }
        Kind::GoToRedBlueBall { num_dists } => {
            rg.place_agent(None, None, true)?;
            let dists = rg.add_distractors(None, None, num_dists, false)?;
            for d in dists {
                let o = rg.world.obj(d);
                if o.kind == ObjType::Ball && matches!(o.color, Color::Blue | Color::Red) {
                    return Err(GenError::Reject("can only have one blue or red ball"));
                }
            }
            let color = *rg.rng.rand_elem(&[Color::Red, Color::Blue]);
            let obj = rg.add_object(0, 0, Some(ObjType::Ball), Some(color))?;
            rg.check_objs_reachable()?;
            I::GoTo(desc_of(rg, obj)).into()
        }
        Kind::GoToDoor => {
            let mut objs = [ObjId(0); 4];
            for o in &mut objs {
                *o = rg.add_door(1, 1, None, None, None);
            }
            rg.place_agent(Some(1), Some(1), true)?;
            let obj = *rg.rng.rand_elem(&objs);
            I::GoTo(DescSpec::new(
                Some(ObjType::Door),
                Some(rg.world.obj(obj).color),
                None,
            ))
            .into()
        }
        Kind::GoToObjDoor => {
            rg.place_agent(Some(1), Some(1), true)?;
            let mut objs = rg.add_distractors(Some(1), Some(1), 8, false)?;
            for _ in 0..4 {
                objs.push(rg.add_door(1, 1, None, None, None));
            }
            rg.check_objs_reachable()?;
            let obj = *rg.rng.rand_elem(&objs);
            I::GoTo(desc_of(rg, obj)).into()
        }
        Kind::Open => {
            rg.place_agent(None, None, true)?;
            rg.connect_all(&COLOR_NAMES, CONNECT_MAX_ITRS)?;
            rg.add_distractors(None, None, 18, false)?;
            rg.check_objs_reachable()?;
            let doors = rg.doors_by_room();
            let door = *rg.rng.rand_elem(&doors);
            I::Open(desc_of(rg, door)).into()
        }
        Kind::OpenRedDoor => {
            rg.add_door(0, 0, Some(0), Some(Color::Red), Some(false));
            rg.place_agent(Some(0), Some(0), true)?;
            I::Open(DescSpec::new(Some(ObjType::Door), Some(Color::Red), None)).into()
        }
        Kind::OpenDoor { select_by } => {
            let colors = rg.rng.rand_subset(&COLOR_NAMES, 4);
            let mut first = None;
            for (k, &c) in colors.iter().enumerate() {
                let d = rg.add_door(1, 1, Some(k), Some(c), Some(false));
                first.get_or_insert(d);
            }
            let first = rg.world.obj(first.unwrap()).color;
            let select_by = match select_by {
                Some(s) => s,
                None => *rg.rng.rand_elem(&[SelectBy::Color, SelectBy::Loc]),
            };
            let d = match select_by {
                SelectBy::Color => DescSpec::new(Some(ObjType::Door), Some(first), None),
                SelectBy::Loc => {
                    let loc = *rg.rng.rand_elem(&Loc::ALL);
                    DescSpec::new(Some(ObjType::Door), None, Some(loc))
                }
            };
            rg.place_agent(Some(1), Some(1), true)?;
            I::Open(d).into()
        }
        Kind::OpenTwoDoors { first, second } => {
            let colors = rg.rng.rand_subset(&COLOR_NAMES, 2);
            let first = first.unwrap_or(colors[0]);
            let second = second.unwrap_or(colors[1]);
            let d1 = rg.add_door(1, 1, Some(2), Some(first), Some(false));
            let d2 = rg.add_door(1, 1, Some(0), Some(second), Some(false));
            rg.place_agent(Some(1), Some(1), true)?;
            I::Before(
                Box::new(I::Open(desc_of(rg, d1))),
                Box::new(I::Open(desc_of(rg, d2))),
            )
            .into()
        }
        Kind::OpenDoorsOrder { num_doors } => {
            let colors = rg.rng.rand_subset(&COLOR_NAMES, num_doors);
            let mut doors = Vec::with_capacity(num_doors);
            for &c in &colors {
                doors.push(rg.add_door(1, 1, None, Some(c), Some(false)));
            }
            rg.place_agent(Some(1), Some(1), true)?;
            let pick = rg.rng.rand_subset(&doors, 2);
            let (d1, d2) = (desc_of(rg, pick[0]), desc_of(rg, pick[1]));
            match rg.rng.rand_int(0, 3) {
                0 => I::Open(d1),
                1 => I::Before(Box::new(I::Open(d1)), Box::new(I::Open(d2))),
                _ => I::After(Box::new(I::Open(d1)), Box::new(I::Open(d2))),
            }
            .into()
        }
        Kind::Pickup | Kind::UnblockPickup => {
            let unblock = matches!(kind, Kind::UnblockPickup);
            rg.place_agent(None, None, true)?;
            rg.connect_all(&COLOR_NAMES, CONNECT_MAX_ITRS)?;
            let n = if unblock { 20 } else { 18 };
            let objs = rg.add_distractors(None, None, n, false)?;
            if unblock {
                if rg.objs_reachable() {
                    return Err(GenError::Reject("all objects reachable"));
                }
            } else {
                rg.check_objs_reachable()?;
            }
            let obj = *rg.rng.rand_elem(&objs);
            I::Pickup(desc_of(rg, obj)).into()
        }
        Kind::PickupDist => {
            let objs = rg.add_distractors(None, None, 5, true)?;
            rg.place_agent(Some(0), Some(0), true)?;
            let obj = *rg.rng.rand_elem(&objs);
            let mut d = desc_of(rg, obj);
            match rg.rng.rand_int(0, 3) {
                0 => d.color = None, // "type"
                1 => d.typ = None,   // "color"
                _ => {}              // "both"
            }
            I::Pickup(d).into()
        }
        Kind::PickupAbove => {
            let obj = rg.add_object(1, 0, None, None)?;
            rg.add_door(1, 1, Some(3), None, Some(false));
            rg.place_agent(Some(1), Some(1), true)?;
            rg.connect_all(&COLOR_NAMES, CONNECT_MAX_ITRS)?;
            I::Pickup(desc_of(rg, obj)).into()
        }
        Kind::PutNextLocal { num_objs } => {
            rg.place_agent(None, None, true)?;
            let objs = rg.add_distractors(None, None, num_objs, true)?;
            rg.check_objs_reachable()?;
            let pick = rg.rng.rand_subset(&objs, 2);
            I::PutNext {
                mv: desc_of(rg, pick[0]),
                fixed: desc_of(rg, pick[1]),
            }
            .into()
        }
        Kind::PutNext {
            objs_per_room,
            start_carrying,
        } => {
            rg.place_agent(Some(0), Some(0), true)?;
            let objs_l = rg.add_distractors(Some(0), Some(0), objs_per_room, true)?;
            let objs_r = rg.add_distractors(Some(1), Some(0), objs_per_room, true)?;
            rg.remove_wall(0, 0, 0);
            let mut a = *rg.rng.rand_elem(&objs_l);
            let mut b = *rg.rng.rand_elem(&objs_r);
            if rg.rng.rand_bool() {
                std::mem::swap(&mut a, &mut b);
            }
            Mission {
                spec: I::PutNext {
                    mv: desc_of(rg, a),
                    fixed: desc_of(rg, b),
                },
                carry: start_carrying.then_some(a),
            }
        }
        Kind::UnlockLocal { distractors } => {
            let door = rg.add_door(1, 1, None, None, Some(true));
            let c = rg.world.obj(door).color;
            rg.add_object(1, 1, Some(ObjType::Key), Some(c))?;
            if distractors {
                rg.add_distractors(Some(1), Some(1), 3, true)?;
            }
            rg.place_agent(Some(1), Some(1), true)?;
            I::Open(type_desc(ObjType::Door)).into()
        }
        Kind::UnlockPickup { distractors } => {
            let obj = rg.add_object(1, 0, Some(ObjType::Box), None)?;
            let door = rg.add_door(0, 0, Some(0), None, Some(true));
            let c = rg.world.obj(door).color;
            rg.add_object(0, 0, Some(ObjType::Key), Some(c))?;
            if distractors {
                rg.add_distractors(None, None, 4, true)?;
            }
            rg.place_agent(Some(0), Some(0), true)?;
            I::Pickup(desc_of(rg, obj)).into()
        }
        Kind::BlockedUnlockPickup => {
            rg.add_object(1, 0, Some(ObjType::Box), None)?;
            let door = rg.add_door(0, 0, Some(0), None, Some(true));
            let pos = rg.world.obj(door).cur_pos;
            let color = *rg.rng.rand_elem(&COLOR_NAMES);
            // `grid.set` without `put_obj`: the ball's positions stay unset, as in MiniGrid.
            let ball = rg.world.new_obj(WorldObj::new(ObjType::Ball, color));
            rg.world
                .grid
                .set(Pos::new(pos.x - 1, pos.y), Cell::Obj(ball));
            let c = rg.world.obj(door).color;
            rg.add_object(0, 0, Some(ObjType::Key), Some(c))?;
            rg.place_agent(Some(0), Some(0), true)?;
            I::Pickup(type_desc(ObjType::Box)).into()
        }
        Kind::UnlockToUnlock => {
            let colors = rg.rng.rand_subset(&COLOR_NAMES, 2);
            rg.add_door(0, 0, Some(0), Some(colors[0]), Some(true));
            rg.add_object(2, 0, Some(ObjType::Key), Some(colors[0]))?;
            rg.add_door(1, 0, Some(0), Some(colors[1]), Some(true));
            rg.add_object(1, 0, Some(ObjType::Key), Some(colors[1]))?;
            rg.add_object(0, 0, Some(ObjType::Ball), None)?;
            rg.place_agent(Some(1), Some(0), true)?;
            I::Pickup(type_desc(ObjType::Ball)).into()
        }
        Kind::ActionObjDoor => {
            let mut objs = rg.add_distractors(Some(1), Some(1), 5, true)?;
            for _ in 0..4 {
                objs.push(rg.add_door(1, 1, None, None, Some(false)));
            }
            rg.place_agent(Some(1), Some(1), true)?;
            let obj = *rg.rng.rand_elem(&objs);
            let d = desc_of(rg, obj);
            let goto = rg.rng.rand_bool();
            if goto {
                I::GoTo(d)
            } else if d.typ == Some(ObjType::Door) {
                I::Open(d)
            } else {
                I::Pickup(d)
            }
            .into()
        }
        Kind::FindObj => {
            // MiniGrid draws i from num_rows and j from num_cols (the levels are square).
            let i = rg.rng.rand_int(0, rows as i64) as i32;
            let j = rg.rng.rand_int(0, cols as i64) as i32;
            let obj = rg.add_object(i, j, None, None)?;
            rg.place_agent(Some(1), Some(1), true)?;
            rg.connect_all(&COLOR_NAMES, CONNECT_MAX_ITRS)?;
            I::Pickup(type_desc(rg.world.obj(obj).kind)).into()
        }
        Kind::KeyCorridor => {
            for j in 1..rows {
                rg.remove_wall(1, j, 3);
            }
            let room_idx = rg.rng.rand_int(0, rows as i64) as i32;
            let door = rg.add_door(2, room_idx, Some(2), None, Some(true));
            let obj = rg.add_object(2, room_idx, Some(ObjType::Ball), None)?;
            let kj = rg.rng.rand_int(0, rows as i64) as i32;
            let c = rg.world.obj(door).color;
            rg.add_object(0, kj, Some(ObjType::Key), Some(c))?;
            rg.place_agent(Some(1), Some(rows / 2), true)?;
            rg.connect_all(&COLOR_NAMES, CONNECT_MAX_ITRS)?;
            I::Pickup(type_desc(rg.world.obj(obj).kind)).into()
        }
        Kind::OneRoom => {
            rg.add_object(0, 0, Some(ObjType::Ball), None)?;
            rg.place_agent(None, None, true)?;
            I::Pickup(type_desc(ObjType::Ball)).into()
        }
        Kind::MoveTwoAcross { objs_per_room } => {
            rg.place_agent(Some(0), Some(0), true)?;
            let objs_l = rg.add_distractors(Some(0), Some(0), objs_per_room, true)?;
            let objs_r = rg.add_distractors(Some(1), Some(0), objs_per_room, true)?;
            rg.remove_wall(0, 0, 0);
            let l = rg.rng.rand_subset(&objs_l, 2);
            let r = rg.rng.rand_subset(&objs_r, 2);
            let (a, b, c, d) = (l[0], r[0], r[1], l[1]);
            I::Before(
                Box::new(I::PutNext {
                    mv: desc_of(rg, a),
                    fixed: desc_of(rg, b),
                }),
                Box::new(I::PutNext {
                    mv: desc_of(rg, c),
                    fixed: desc_of(rg, d),
                }),
            )
            .into()
        }
    })
}

/// `LevelGen.gen_mission`.
fn level_gen(cfg: &LevelGenConfig, rg: &mut RoomGrid) -> Result<InstrSpec, GenError> {
    let mut locked_room = None;
    if rg.rng.rand_float(0.0, 1.0) < cfg.locked_room_prob {
        locked_room = Some(add_locked_room(rg)?);
    }
    rg.connect_all(&COLOR_NAMES, CONNECT_MAX_ITRS)?;
    rg.add_distractors(None, None, cfg.num_dists, false)?;
    // The agent is placed after all the objects.
    place_agent_outside(rg, locked_room)?;
    if !cfg.unblocking {
        rg.check_objs_reachable()?;
    }
    let mut g = LevelGenCtx {
        cfg,
        rg,
        locked_room,
    };
    g.rand_instr(&cfg.action_kinds, &cfg.instr_kinds)
}

/// `LevelGen.add_locked_room`: a locked door on a random inner wall of a random room, then its
/// key in another random room. Returns the locked room.
fn add_locked_room(rg: &mut RoomGrid) -> Result<RoomId, GenError> {
    let (cols, rows) = (rg.layout.num_cols as i64, rg.layout.num_rows as i64);
    let (locked, door) = loop {
        let i = rg.rng.rand_int(0, cols) as i32;
        let j = rg.rng.rand_int(0, rows) as i32;
        let k = rg.rng.rand_int(0, 4) as usize;
        let rid = rg.room_id(i, j);
        if rg.rooms[rid].neighbors[k].is_none() {
            continue;
        }
        break (rid, rg.add_door(i, j, Some(k), None, Some(true)));
    };
    let color = rg.world.obj(door).color;
    loop {
        let i = rg.rng.rand_int(0, cols) as i32;
        let j = rg.rng.rand_int(0, rows) as i32;
        if rg.room_id(i, j) == locked {
            continue;
        }
        rg.add_object(i, j, Some(ObjType::Key), Some(color))?;
        return Ok(locked);
    }
}

struct LevelGenCtx<'a> {
    cfg: &'a LevelGenConfig,
    rg: &'a mut RoomGrid,
    locked_room: Option<RoomId>,
}

impl LevelGenCtx<'_> {
    /// `LevelGen.rand_instr`.
    fn rand_instr(
        &mut self,
        action_kinds: &[ActionKind],
        instr_kinds: &[InstrKind],
    ) -> Result<InstrSpec, GenError> {
        use InstrSpec as I;
        Ok(match *self.rg.rng.rand_elem(instr_kinds) {
            InstrKind::Action => match *self.rg.rng.rand_elem(action_kinds) {
                ActionKind::GoTo => I::GoTo(self.rand_obj(&OBJ_TYPES)?),
                ActionKind::Pickup => I::Pickup(self.rand_obj(&OBJ_TYPES_NOT_DOOR)?),
                ActionKind::Open => I::Open(self.rand_obj(&[ObjType::Door])?),
                ActionKind::PutNext => {
                    let mv = self.rand_obj(&OBJ_TYPES_NOT_DOOR)?;
                    let fixed = self.rand_obj(&OBJ_TYPES)?;
                    I::PutNext { mv, fixed }
                }
            },
            InstrKind::And => {
                let a = self.rand_instr(action_kinds, &[InstrKind::Action])?;
                let b = self.rand_instr(action_kinds, &[InstrKind::Action])?;
                I::And(Box::new(a), Box::new(b))
            }
            InstrKind::Seq => {
                let kinds = [InstrKind::Action, InstrKind::And];
                let a = Box::new(self.rand_instr(action_kinds, &kinds)?);
                let b = Box::new(self.rand_instr(action_kinds, &kinds)?);
                if self.rg.rng.rand_int(0, 2) == 0 {
                    I::Before(a, b)
                } else {
                    I::After(a, b)
                }
            }
        })
    }

    /// `LevelGen.rand_obj(types)`: colour from `[None, *COLOR_NAMES]`, type, then (with
    /// `locations`) a coin and maybe a location; retried until it matches an object (outside the
    /// locked room unless `implicit_unlock`); more than 100 tries fail with `RecursionError`.
    fn rand_obj(&mut self, types: &[ObjType]) -> Result<DescSpec, GenError> {
        let rg = &mut *self.rg;
        let mut num_tries = 0u32;
        loop {
            if num_tries > RAND_OBJ_MAX_TRIES {
                return Err(GenError::Recursion("failed to find suitable object"));
            }
            num_tries += 1;
            let c = rg.rng.integers(0, COLOR_NAMES.len() as i64 + 1) as usize;
            let color = c.checked_sub(1).map(|k| COLOR_NAMES[k]);
            let typ = *rg.rng.rand_elem(types);
            let loc = if self.cfg.locations && rg.rng.rand_bool() {
                Some(*rg.rng.rand_elem(&Loc::ALL))
            } else {
                None
            };
            let spec = DescSpec::new(Some(typ), color, loc);
            // `find_matching_objs` only decides here whether some match exists (outside the locked
            // room when `implicit_unlock` is off), so scanning the few objects instead of every
            // cell gives the same answer.
            let w = &rg.world;
            let agent_room = rg.layout.room_from_pos(w.agent_pos);
            let d1 = w.dir_vec();
            let need_outside = !self.cfg.implicit_unlock && self.locked_room.is_some();
            let locked = self.locked_room.map(|r| &rg.rooms[r]);
            let (mut found, mut outside) = (false, false);
            for (k, o) in w.objs.iter().enumerate() {
                let p = o.cur_pos;
                if o.kind != typ
                    || color.is_some_and(|c| c != o.color)
                    || w.grid.get(p) != Cell::Obj(ObjId(k as u16))
                {
                    continue;
                }
                if let Some(loc) = loc {
                    if !rg.layout.pos_inside(agent_room, p) {
                        continue;
                    }
                    if !loc.contains(p - w.agent_pos, d1) {
                        continue;
                    }
                }
                found = true;
                outside |= locked.is_some_and(|r| !r.pos_inside(p));
                if !need_outside || outside {
                    break;
                }
            }
            if !found || (need_outside && !outside) {
                continue;
            }
            return Ok(spec);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use sha2::{Digest, Sha256};
    use std::io::{BufRead, BufReader, Read};
    use std::path::Path;

    /// Issue 11 item 3: a level is a serde value: written as the gym id (or the short name with
    /// `level_short`), read from either, an unknown name refused with the closest level.
    #[test]
    fn level_is_a_serde_enum_item3() {
        assert_eq!(
            serde_json::to_string(&Level::BossLevel).unwrap(),
            "\"BabyAI-BossLevel-v0\""
        );
        for name in ["\"BabyAI-GoToSeq-v0\"", "\"GoToSeq\""] {
            assert_eq!(serde_json::from_str::<Level>(name).unwrap(), Level::GoToSeq);
        }
        let e = serde_json::from_str::<Level>("\"GoToSek\"")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("unknown BabyAI level 'GoToSek'") && e.contains("GoToSeq"),
            "{e}"
        );
        #[derive(serde::Serialize, serde::Deserialize, PartialEq, Debug)]
        struct Row {
            #[serde(with = "level_short")]
            level: Level,
        }
        let r = Row {
            level: Level::SynthSeq,
        };
        let text = serde_json::to_string(&r).unwrap();
        assert_eq!(text, "{\"level\":\"SynthSeq\"}");
        assert_eq!(serde_json::from_str::<Row>(&text).unwrap(), r);
        assert_eq!(
            serde_json::from_str::<Row>("{\"level\":\"BabyAI-SynthSeq-v0\"}").unwrap(),
            r
        );
    }

    fn sha_hex(bytes: &[u8]) -> String {
        Sha256::digest(bytes)
            .iter()
            .map(|b| format!("{b:02x}"))
            .collect()
    }

    /// Compares `generate` against JSON lines `{seed, mission, max_steps, agent_pos, agent_dir,
    /// grid_sha256}`; returns (records, mismatch descriptions).
    fn compare(level: Level, reader: impl Read, limit: usize) -> (usize, Vec<String>) {
        let mut n = 0;
        let mut bad = Vec::new();
        for line in BufReader::new(reader).lines().take(limit) {
            let line = line.unwrap();
            if line.trim().is_empty() {
                continue;
            }
            let v: serde_json::Value = serde_json::from_str(&line).unwrap();
            let seed = v["seed"].as_u64().unwrap();
            let g = generate(level, seed);
            let w = &g.env.world;
            let mut diffs = Vec::new();
            if v["mission"].as_str().unwrap() != g.env.mission {
                diffs.push(format!("mission {:?} vs {:?}", g.env.mission, v["mission"]));
            }
            if v["max_steps"].as_u64().unwrap() != w.max_steps as u64 {
                diffs.push(format!("max_steps {} vs {}", w.max_steps, v["max_steps"]));
            }
            let ap = [w.agent_pos.x as i64, w.agent_pos.y as i64];
            if v["agent_pos"][0].as_i64() != Some(ap[0])
                || v["agent_pos"][1].as_i64() != Some(ap[1])
            {
                diffs.push(format!("agent_pos {ap:?} vs {}", v["agent_pos"]));
            }
            if v["agent_dir"].as_u64() != Some(w.agent_dir as u64) {
                diffs.push(format!("agent_dir {} vs {}", w.agent_dir, v["agent_dir"]));
            }
            if v["grid_sha256"].as_str().unwrap() != sha_hex(&w.encode_grid()) {
                diffs.push("grid differs".to_string());
            }
            if let Some(c) = v.get("carrying") {
                let ours = w.carrying.map(|id| {
                    let o = w.obj(id);
                    serde_json::json!([o.kind.name(), o.color.name()])
                });
                if *c != ours.unwrap_or(serde_json::Value::Null) {
                    diffs.push(format!("carrying {:?} vs {c}", w.carrying));
                }
            }
            if let Some(enc) = v.get("grid_enc") {
                let flat: Vec<u8> = enc
                    .as_array()
                    .unwrap()
                    .iter()
                    .flat_map(|col| col.as_array().unwrap())
                    .flat_map(|cell| cell.as_array().unwrap())
                    .map(|c| c.as_u64().unwrap() as u8)
                    .collect();
                if flat != w.encode_grid() {
                    diffs.push("grid_enc differs".to_string());
                }
            }
            let (mut doors, mut objects, mut locked) = (0u64, 0u64, false);
            for c in w.grid.cells() {
                if let Cell::Obj(id) = *c {
                    let o = w.obj(id);
                    if o.kind == ObjType::Door {
                        doors += 1;
                        locked |= o.is_locked;
                    } else {
                        objects += 1;
                    }
                }
            }
            let stats = [
                ("width", w.grid.width as u64),
                ("height", w.grid.height as u64),
                ("num_doors", doors),
                ("num_objects", objects),
                ("num_subgoal_instrs", g.env.instr.spec.num_leaves() as u64),
            ];
            for (k, ours) in stats {
                if let Some(theirs) = v.get(k).and_then(|x| x.as_u64()) {
                    if theirs != ours {
                        diffs.push(format!("{k} {ours} vs {theirs}"));
                    }
                }
            }
            if let Some(theirs) = v.get("has_locked_door").and_then(|x| x.as_bool()) {
                if theirs != locked {
                    diffs.push(format!("has_locked_door {locked} vs {theirs}"));
                }
            }
            let rejected = v
                .get("rejected")
                .or_else(|| v.get("rejected_during_generation"));
            if let Some(r) = rejected.and_then(|r| r.as_u64()) {
                if r != g.rejected as u64 {
                    diffs.push(format!("rejected {} vs {r}", g.rejected));
                }
            }
            if !diffs.is_empty() {
                bad.push(format!(
                    "{} seed {seed}: {}",
                    level.short_name(),
                    diffs.join("; ")
                ));
            }
            n += 1;
        }
        (n, bad)
    }

    const REQUIRED_FIXTURES: [&str; 12] = [
        "GoToObj",
        "GoToLocal",
        "GoTo",
        "Pickup",
        "PickupLoc",
        "PutNextLocal",
        "Open",
        "Unlock",
        "GoToSeq",
        "SynthSeq",
        "BossLevel",
        "MiniBossLevel",
    ];

    /// The committed fixtures (`tests/fixtures/resets/<Short>.jsonl.gz`, made with MiniGrid 3.2.0).
    #[test]
    fn matches_minigrid_fixtures() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/resets");
        for short in REQUIRED_FIXTURES {
            let path = dir.join(format!("{short}.jsonl.gz"));
            assert!(path.exists(), "missing fixture {}", path.display());
        }
        let mut checked = 0;
        let mut bad = Vec::new();
        for &level in Level::ALL {
            for suffix in ["jsonl.gz", "first5.jsonl.gz"] {
                let path = dir.join(format!("{}.{suffix}", level.short_name()));
                let Ok(f) = std::fs::File::open(&path) else {
                    continue;
                };
                let (n, b) = compare(level, flate2::read::GzDecoder::new(f), usize::MAX);
                assert!(n > 0, "{} holds no records", path.display());
                checked += n;
                bad.extend(b);
            }
        }
        assert!(
            bad.is_empty(),
            "{} mismatches:\n{}",
            bad.len(),
            bad.join("\n")
        );
        eprintln!("{checked} fixture resets identical to MiniGrid");
    }

    /// Uncommitted dumps from the comparison harness: `LCSD_LEVEL_DUMPS=DIR` with
    /// `DIR/<gym id>.jsonl` (optionally `LCSD_LEVEL_DUMPS_LIMIT=N` seeds per level).
    #[test]
    #[ignore = "needs LCSD_LEVEL_DUMPS"]
    fn matches_minigrid_dumps() {
        let dir = std::env::var("LCSD_LEVEL_DUMPS").expect("set LCSD_LEVEL_DUMPS");
        let limit = std::env::var("LCSD_LEVEL_DUMPS_LIMIT")
            .ok()
            .and_then(|s| s.parse().ok())
            .unwrap_or(usize::MAX);
        let mut bad = Vec::new();
        for &level in Level::ALL {
            let path = Path::new(&dir).join(format!("{}.jsonl", level.gym_id()));
            let Ok(f) = std::fs::File::open(&path) else {
                eprintln!("{}: no dump", level.gym_id());
                continue;
            };
            let (n, b) = compare(level, f, limit);
            eprintln!(
                "{:24} {n:5} seeds, {:5} mismatches",
                level.short_name(),
                b.len()
            );
            bad.extend(b.into_iter().take(3));
        }
        assert!(
            bad.is_empty(),
            "mismatches (first 3 per level):\n{}",
            bad.join("\n")
        );
    }

    #[test]
    fn comparison_detects_differences() {
        let path =
            Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/resets/GoTo.jsonl.gz");
        let f = std::fs::File::open(path).unwrap();
        let (n, bad) = compare(Level::Pickup, flate2::read::GzDecoder::new(f), 20);
        assert_eq!(n, 20);
        assert_eq!(bad.len(), 20, "Pickup levels must not pass as GoTo levels");
    }

    #[test]
    fn names() {
        assert_eq!(Level::from_name("BabyAI-GoToSeq-v0"), Ok(Level::GoToSeq));
        assert_eq!(Level::from_name("GoToSeq"), Ok(Level::GoToSeq));
        assert_eq!("BossLevel".parse::<Level>(), Ok(Level::BossLevel));
        assert_eq!(Level::GoToObjS6.gym_id(), "BabyAI-GoToObjS6-v1");
        assert_eq!(Level::GoToObjS6.short_name(), "GoToObjS6");
        assert_eq!(
            Level::from_name("BabyAI-GoToObjS6-v1"),
            Ok(Level::GoToObjS6)
        );
        assert_eq!(Level::SynthSeq.to_string(), "SynthSeq");
        for &l in Level::ALL {
            assert_eq!(Level::from_name(l.short_name()), Ok(l));
            assert_eq!(Level::from_name(l.gym_id()), Ok(l));
        }
        let mut shorts: Vec<_> = Level::ALL.iter().map(|l| l.short_name()).collect();
        shorts.sort();
        shorts.dedup();
        assert_eq!(shorts.len(), Level::ALL.len());

        let e = Level::from_name("gotoseq").unwrap_err();
        assert_eq!(e.suggestion, Some("GoToSeq"));
        let e = Level::from_name("BabyAI-BossLevl-v0").unwrap_err();
        assert_eq!(e.suggestion, Some("BossLevel"));
        let msg = e.to_string();
        assert!(msg.contains("did you mean 'BossLevel'"), "{msg}");
        assert!(
            msg.contains("GoToLocal, ") && msg.contains("MiniBossLevel"),
            "{msg}"
        );
        assert_eq!(
            Level::from_name("xyzzy-frobnicate-quux")
                .unwrap_err()
                .suggestion,
            None
        );
    }

    #[test]
    fn levelgen_configs() {
        assert_eq!(
            Level::BossLevel.levelgen_config(),
            Some(LevelGenConfig::default())
        );
        let seq = Level::SynthSeq.levelgen_config().unwrap();
        assert!(!seq.implicit_unlock && seq.locations && seq.unblocking);
        assert_eq!(Level::GoToLocal.levelgen_config(), None);
        assert_eq!(Level::MiniBossLevel.layout(), RoomLayout::new(5, 2, 2));
        assert_eq!(Level::PickupAbove.fixed_max_steps(), Some(288));
        for seed in 0..20 {
            let (env, rejected) = generate_levelgen(&LevelGenConfig::default(), seed);
            let g = generate(Level::BossLevel, seed);
            assert_eq!((env.mission, rejected), (g.env.mission, g.rejected));
        }
    }

    /// A Python `reset()` without a seed continues the stream: values from MiniGrid 3.2.0
    /// (`reset(seed=s)` then two `reset()`; mission and the first 16 hex digits of the grid hash).
    #[test]
    fn continued_stream_matches_unseeded_resets() {
        let cases = [
            (
                Level::GoToSeq,
                5,
                [
                    ("go to a grey box and go to a grey door, then go to a blue ball and go to a key", "959ce2c83651c71d"),
                    ("go to a door, then go to a door and go to a yellow box", "9ddbf3587c28799f"),
                ],
            ),
            (
                Level::BossLevel,
                7,
                [
                    ("pick up a box after you put the purple key next to the red ball and go to the red ball", "dd51e00a1092d500"),
                    ("pick up a grey ball and go to a key", "8b7910fae0ef5c94"),
                ],
            ),
        ];
        for (level, seed, expected) in cases {
            let mut rng = NpRng::from_seed(seed);
            generate_with_rng(level, &mut rng);
            for (mission, sha) in expected {
                let (env, _) = generate_with_rng(level, &mut rng);
                assert_eq!(env.mission, mission);
                assert_eq!(&sha_hex(&env.world.encode_grid())[..16], sha);
            }
        }
    }

    #[test]
    fn generated_starts_are_valid() {
        for &level in Level::ALL {
            for seed in 0..30 {
                let g = generate(level, seed);
                let w = &g.env.world;
                assert!(w.grid.in_bounds(w.agent_pos));
                assert_eq!(w.grid.get(w.agent_pos), Cell::Empty, "{level} {seed}");
                assert_eq!(w.step_count, 0);
                assert!(w.max_steps > 0);
                for c in w.grid.cells() {
                    if let Cell::Obj(id) = *c {
                        assert!((id.0 as usize) < w.objs.len());
                    }
                }
            }
        }
    }

    /// This thread's CPU time in seconds (Linux), so that timings on a busy machine are
    /// meaningful; falls back to wall time elsewhere.
    fn thread_cpu_secs() -> Option<f64> {
        let s = std::fs::read_to_string("/proc/thread-self/schedstat").ok()?;
        Some(s.split_whitespace().next()?.parse::<f64>().ok()? * 1e-9)
    }

    /// `cargo test --release --lib env::babyai::levels::tests::timing -- --ignored --nocapture`
    #[test]
    #[ignore = "timing"]
    fn timing() {
        for level in [
            Level::GoToLocal,
            Level::GoToSeq,
            Level::SynthSeq,
            Level::BossLevel,
        ] {
            let n = 20_000u64;
            let (t, c) = (std::time::Instant::now(), thread_cpu_secs());
            let mut rejected = 0u64;
            for seed in 0..n {
                rejected += generate(level, seed).rejected as u64;
            }
            let wall = t.elapsed().as_secs_f64();
            let cpu = thread_cpu_secs().zip(c).map_or(wall, |(b, a)| b - a);
            eprintln!(
                "{:12} {:9.0} resets/s CPU ({:.2} us each; {:9.0}/s wall), {:.2} rejected per reset",
                level.short_name(),
                n as f64 / cpu,
                cpu * 1e6 / n as f64,
                n as f64 / wall,
                rejected as f64 / n as f64
            );
        }
    }
}
