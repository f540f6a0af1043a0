//! The BabyAI expert bot (`minigrid/utils/baby_ai_bot.py: BabyAIBot`, minigrid 3.2.0), ported so
//! that from the same start state it takes exactly the actions MiniGrid's bot takes.
//!
//! The bot keeps a stack of subgoals (top = last) built from the instruction, plans only through
//! cells it has seen (its own visibility mask) and replans after every step. Everything that decides
//! an action is reproduced from the Python source: the BFS visiting order (neighbour order
//! `(dx,dy), (dy,dx), (-dy,-dx), (-dx,-dy)`, first visit wins), the blocker search seeded from every
//! cell the first search visited (all facing `(1, 0)`), `_find_obj_pos` pairing `obj_set[k]` with
//! `obj_poss[k]` by index, `_find_drop_pos`'s ring classification and the stack discipline
//! (exploratory subgoals popped at the start of every replan; subgoals that change the stack return no
//! action and the loop goes on in the same call).
//!
//! Speed: within one `replan` neither the world nor the visibility mask changes, and a BFS that stops
//! at the first accepted cell visits cells in the same order as one that runs on. So each replan
//! keeps one plain search and (only when a query needs it) one blocker search, over flat arrays
//! indexed by cell, grown lazily as far as the queries of that replan need, and answers every
//! `_shortest_path(accept)` as "the first cell in visiting order that `accept` takes" (the many BFS
//! runs of `_find_obj_pos`, `_find_drop_pos` and exploration become scans of one visiting order). A
//! queue entry whose cell is already queued would be skipped at dequeue (FIFO: the earlier entry
//! is dequeued first), so marking cells when queued is the same as Python's visited-at-dequeue rule.
//!
//! Instruction descriptions are referred to by [`DescId`] into `env.instr.descs` and read fresh at
//! every replan, because MiniGrid's bot shares those `ObjDesc` objects with the verifier, which
//! refreshes their positions after drops. Descriptions the bot makes itself (the key for a locked
//! door) are resolved when made and owned by their subgoal, never updated afterwards, as in Python.

use super::env::{BabyAiEnv, StepResult};
use super::instr::{DescId, DescSpec, LeafKind, Loc, Node, ObjDesc, SeqKind, Status};
use crate::env::grid::{
    process_vis, Action, Cell, Color, MiniGrid, ObjId, ObjType, Pos, DIR_TO_VEC,
};
use std::fmt;
use thiserror::Error;

/// At most this many `replan_before_action` calls in one `replan` (Python would loop forever).
const MAX_REPLAN_ITERS: usize = 10_000;

/// `agent_view_size`.
const VIEW: i32 = 7;

/// "No cell" in the flat search arrays.
const NONE: u32 = u32::MAX;

/// BFS neighbour order per heading (indices into [`DIR_TO_VEC`]): for heading `(dx, dy)` the offsets
/// `(dx,dy), (dy,dx), (-dy,-dx), (-dx,-dy)`, each becoming the new heading. A reflection, not a
/// rotation: east → E, S, N, W; south → S, E, W, N; west → W, N, S, E; north → N, W, E, S.
const NEIGHBOURS: [[u8; 4]; 4] = [[0, 1, 3, 2], [1, 0, 2, 3], [2, 3, 1, 0], [3, 2, 0, 1]];

/// `_find_drop_pos`'s ring around a candidate cell, in Python's order.
const RING: [(i32, i32); 8] = [
    (-1, -1),
    (0, -1),
    (1, -1),
    (1, 0),
    (1, 1),
    (0, 1),
    (-1, 1),
    (-1, 0),
];

/// What went wrong while the bot planned; each message says at which step and in which subgoal.
#[derive(Clone, Debug, Error, PartialEq, Eq)]
pub enum BotError {
    /// A Python `assert` inside a subgoal (or the bot) failed.
    #[error("bot assertion failed after {step} steps, in subgoal {subgoal}: {what}")]
    Assertion {
        step: u32,
        subgoal: String,
        what: String,
    },
    /// `DisappearedBoxError`: the last action toggled a box, which removes it from the grid.
    #[error("a box was opened (toggle while facing a box) at step {step}; the bot assumes the mission can no longer be solved (DisappearedBoxError)")]
    DisappearedBox { step: u32 },
    /// `ExploreSubgoal`'s `assert False, "0nothing left to explore"`.
    #[error("nothing left to explore after {step} steps, in subgoal {subgoal}: no unseen cell and no closed door is reachable")]
    NothingToExplore { step: u32, subgoal: String },
    /// A `GoNextTo` whose target position is `None` (Python: `tuple(None)` raises `TypeError`); this
    /// happens when `_find_drop_pos` found no drop position.
    #[error("subgoal {subgoal} has no target after {step} steps: no free cell to drop an object was found when it was planned")]
    NoTarget { step: u32, subgoal: String },
    /// A `replan(Some(action))` whose undo logic needs the state remembered by an earlier `replan`
    /// (Python: `AttributeError` on `prev_agent_pos` / `prev_carrying` / `prev_fwd_cell` /
    /// `fwd_door_was_open`).
    #[error("replan after action '{action}' at step {step} needs the bot's previous state ({what}), but no earlier replan recorded it")]
    NoPreviousState {
        step: u32,
        action: Action,
        what: &'static str,
    },
    /// The subgoals kept changing the stack without suggesting an action (Python would hang).
    #[error("replanning did not settle after {iters} subgoal changes at step {step} (top subgoal {subgoal})")]
    ReplanLoop {
        step: u32,
        iters: usize,
        subgoal: String,
    },
}

/// The subgoal classes of the Python bot.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum SubgoalKind {
    GoNextTo,
    Open,
    Close,
    Pickup,
    Drop,
    Explore,
}

impl SubgoalKind {
    /// The class name without `Subgoal` (as in the `bot_stack` field of snapshot records).
    pub fn name(self) -> &'static str {
        match self {
            SubgoalKind::GoNextTo => "GoNextTo",
            SubgoalKind::Open => "Open",
            SubgoalKind::Close => "Close",
            SubgoalKind::Pickup => "Pickup",
            SubgoalKind::Drop => "Drop",
            SubgoalKind::Explore => "Explore",
        }
    }

    pub fn from_name(s: &str) -> Option<SubgoalKind> {
        [
            SubgoalKind::GoNextTo,
            SubgoalKind::Open,
            SubgoalKind::Close,
            SubgoalKind::Pickup,
            SubgoalKind::Drop,
            SubgoalKind::Explore,
        ]
        .into_iter()
        .find(|k| k.name() == s)
    }
}

/// A subgoal's `reason`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Reason {
    /// GoNextTo: face an empty cell next to the object.
    PutNext,
    /// GoNextTo: going to a door in order to open it.
    Open,
    /// GoNextTo: exploration target (popped at every replan).
    Explore,
    /// Open: drop the key after unlocking.
    Unlock,
    /// Open: keep the key after unlocking.
    KeepKey,
}

impl Reason {
    pub fn name(self) -> &'static str {
        match self {
            Reason::PutNext => "PutNext",
            Reason::Open => "Open",
            Reason::Explore => "Explore",
            Reason::Unlock => "Unlock",
            Reason::KeepKey => "KeepKey",
        }
    }

    pub fn from_name(s: &str) -> Option<Reason> {
        [
            Reason::PutNext,
            Reason::Open,
            Reason::Explore,
            Reason::Unlock,
            Reason::KeepKey,
        ]
        .into_iter()
        .find(|r| r.name() == s)
    }
}

/// A subgoal's `datum`.
#[derive(Clone, Debug, PartialEq, Eq)]
enum Datum {
    /// No datum; also a GoNextTo planned with `_find_drop_pos() == None`.
    None,
    /// One of the instruction's descriptions (shared with the verifier).
    InstrDesc(DescId),
    /// A description made by the bot, resolved when made.
    OwnDesc(Box<ObjDesc>),
    /// A world object (always a door).
    Obj(ObjId),
    Pos(Pos),
}

#[derive(Clone, Debug, PartialEq, Eq)]
struct Subgoal {
    kind: SubgoalKind,
    datum: Datum,
    reason: Option<Reason>,
}

impl Subgoal {
    fn new(kind: SubgoalKind) -> Subgoal {
        Subgoal {
            kind,
            datum: Datum::None,
            reason: None,
        }
    }

    fn open(reason: Option<Reason>) -> Subgoal {
        Subgoal {
            kind: SubgoalKind::Open,
            datum: Datum::None,
            reason,
        }
    }

    fn go(datum: Datum, reason: Option<Reason>) -> Subgoal {
        Subgoal {
            kind: SubgoalKind::GoNextTo,
            datum,
            reason,
        }
    }

    fn go_pos(p: Option<Pos>) -> Subgoal {
        Subgoal::go(p.map_or(Datum::None, Datum::Pos), None)
    }

    fn is_exploratory(&self) -> bool {
        match self.kind {
            SubgoalKind::Explore => true,
            SubgoalKind::GoNextTo => self.reason == Some(Reason::Explore),
            _ => false,
        }
    }

    fn summary(&self, env: &BabyAiEnv) -> SubgoalSummary {
        let datum = match &self.datum {
            Datum::None => SummaryDatum::None,
            Datum::InstrDesc(id) => SummaryDatum::Desc(env.instr.descs[*id].spec),
            Datum::OwnDesc(d) => SummaryDatum::Desc(d.spec),
            Datum::Obj(id) => {
                let o = env.world.obj(*id);
                SummaryDatum::Obj {
                    typ: o.kind,
                    color: o.color,
                    pos: o.cur_pos,
                }
            }
            Datum::Pos(p) => SummaryDatum::Pos(*p),
        };
        SubgoalSummary {
            kind: self.kind,
            datum,
            reason: self.reason,
        }
    }
}

/// A subgoal's datum as the `bot_stack` field of snapshot records shows it.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum SummaryDatum {
    None,
    /// `{"desc": [type, color, loc]}`.
    Desc(DescSpec),
    /// `{"obj": [type, color, [x, y]]}`: a door and its current position.
    Obj {
        typ: ObjType,
        color: Color,
        pos: Pos,
    },
    /// `{"pos": [x, y]}`.
    Pos(Pos),
}

/// One entry of the subgoal stack: `[kind, datum, reason]` in snapshot records.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct SubgoalSummary {
    pub kind: SubgoalKind,
    pub datum: SummaryDatum,
    pub reason: Option<Reason>,
}

impl SubgoalSummary {
    /// `[kind, datum, reason]` exactly as in the `bot_stack` field of `babyai-snapshot.md`.
    pub fn to_json(&self) -> serde_json::Value {
        use serde_json::{json, Value};
        let opt = |s: Option<&'static str>| s.map_or(Value::Null, |s| Value::String(s.into()));
        let datum = match &self.datum {
            SummaryDatum::None => Value::Null,
            SummaryDatum::Desc(d) => json!({"desc": [
                opt(d.typ.map(|t| t.name())),
                opt(d.color.map(|c| c.name())),
                opt(d.loc.map(|l| l.name())),
            ]}),
            SummaryDatum::Obj { typ, color, pos } => {
                json!({"obj": [typ.name(), color.name(), [pos.x, pos.y]]})
            }
            SummaryDatum::Pos(p) => json!({"pos": [p.x, p.y]}),
        };
        json!([self.kind.name(), datum, opt(self.reason.map(|r| r.name()))])
    }

    /// Parses one `bot_stack` entry (the inverse of [`SubgoalSummary::to_json`]).
    pub fn from_json(v: &serde_json::Value) -> Result<SubgoalSummary, String> {
        use serde_json::Value;
        let bad = || format!("bad bot_stack entry {v}: expected [kind, datum, reason]");
        let arr = v.as_array().filter(|a| a.len() == 3).ok_or_else(bad)?;
        let kind = arr[0]
            .as_str()
            .and_then(SubgoalKind::from_name)
            .ok_or_else(|| format!("bad subgoal kind {} in {v}", arr[0]))?;
        let reason = match &arr[2] {
            Value::Null => None,
            Value::String(s) => {
                Some(Reason::from_name(s).ok_or_else(|| format!("bad reason '{s}' in {v}"))?)
            }
            _ => return Err(bad()),
        };
        let xy = |p: &Value| -> Result<Pos, String> {
            let a = p.as_array().filter(|a| a.len() == 2).ok_or_else(bad)?;
            let c = |k: usize| a[k].as_i64().map(|x| x as i32).ok_or_else(bad);
            Ok(Pos::new(c(0)?, c(1)?))
        };
        fn parse<T: std::str::FromStr<Err = String>>(v: &Value) -> Result<Option<T>, String> {
            match v {
                Value::Null => Ok(None),
                Value::String(s) => s.parse().map(Some),
                _ => Err(format!("expected a string or null, got {v}")),
            }
        }
        let datum = match &arr[1] {
            Value::Null => SummaryDatum::None,
            Value::Object(m) if m.len() == 1 => {
                let (k, d) = m.iter().next().ok_or_else(bad)?;
                let d3 = d.as_array().filter(|a| a.len() == 3);
                match k.as_str() {
                    "desc" => {
                        let d3 = d3.ok_or_else(bad)?;
                        SummaryDatum::Desc(DescSpec {
                            typ: parse::<ObjType>(&d3[0])?,
                            color: parse::<Color>(&d3[1])?,
                            loc: parse::<Loc>(&d3[2])?,
                        })
                    }
                    "obj" => {
                        let d3 = d3.ok_or_else(bad)?;
                        SummaryDatum::Obj {
                            typ: parse::<ObjType>(&d3[0])?.ok_or_else(bad)?,
                            color: parse::<Color>(&d3[1])?.ok_or_else(bad)?,
                            pos: xy(&d3[2])?,
                        }
                    }
                    "pos" => SummaryDatum::Pos(xy(d)?),
                    _ => return Err(bad()),
                }
            }
            _ => return Err(bad()),
        };
        Ok(SubgoalSummary {
            kind,
            datum,
            reason,
        })
    }
}

impl fmt::Display for SubgoalSummary {
    /// Like Python's `Subgoal.__repr__`: `(GoNextTo: red key None, reason: PutNext)`.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let o = |s: Option<&'static str>| s.unwrap_or("None");
        write!(f, "({}", self.kind.name())?;
        match &self.datum {
            SummaryDatum::None => {}
            SummaryDatum::Desc(d) => write!(
                f,
                ": {} {} {}",
                o(d.color.map(|c| c.name())),
                o(d.typ.map(|t| t.name())),
                o(d.loc.map(|l| l.name()))
            )?,
            SummaryDatum::Obj { typ, color, pos } => {
                write!(f, ": {color} {typ} at ({}, {})", pos.x, pos.y)?
            }
            SummaryDatum::Pos(p) => write!(f, ": ({}, {})", p.x, p.y)?,
        }
        if let Some(r) = self.reason {
            write!(f, ", reason: {}", r.name())?;
        }
        f.write_str(")")
    }
}

/// `Subgoal.update_agent_attributes()`: the agent's pose as every subgoal sees it during a replan
/// (the world does not change within a replan, so one snapshot serves all subgoals).
#[derive(Clone, Copy, Debug)]
struct Ctx {
    pos: Pos,
    dir_vec: Pos,
    right_vec: Pos,
    fwd_pos: Pos,
    fwd_cell: Cell,
    carrying: Option<ObjId>,
    step: u32,
}

impl Ctx {
    fn new(w: &MiniGrid) -> Ctx {
        let fwd_pos = w.front_pos();
        Ctx {
            pos: w.agent_pos,
            dir_vec: w.dir_vec(),
            right_vec: w.right_vec(),
            fwd_pos,
            fwd_cell: w.grid.get(fwd_pos),
            carrying: w.carrying,
            step: w.step_count,
        }
    }
}

/// A found path: `(path, finish, with_blockers)` of `_shortest_path`, with `path` (start excluded)
/// reduced to its length and first cell.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct Hit {
    finish: Pos,
    /// `len(path)`; 0 when the agent stands on the accepted cell (Python's falsy `[]`).
    len: u32,
    /// `path[0]`.
    first: Option<Pos>,
    with_blockers: bool,
}

/// One BFS in visiting order, over flat arrays indexed `y * width + x`, grown lazily: cells are
/// expanded only as far as the queries need, which does not change the order.
#[derive(Clone, Debug, Default)]
struct Search {
    /// Cell visited iff `stamp[c] == gen`.
    stamp: Vec<u32>,
    gen: u32,
    /// Cells in the order they are visited (= queued, = Python's `previous_pos` insertion order).
    order: Vec<u32>,
    /// Heading (index into `DIR_TO_VEC`) each cell in `order` was reached with.
    dirs: Vec<u8>,
    /// Next cell of `order` to expand.
    head: usize,
    /// Path length from the agent (start excluded), through the plain search's tree for blocker paths.
    len: Vec<u32>,
    /// First cell of the path from the agent; `NONE` for the agent's cell.
    first: Vec<u32>,
}

impl Search {
    fn reset(&mut self, n: usize) {
        if self.stamp.len() != n {
            self.stamp = vec![0; n];
            self.len = vec![0; n];
            self.first = vec![NONE; n];
            self.gen = 0;
        }
        self.gen = self.gen.wrapping_add(1);
        if self.gen == 0 {
            self.stamp.fill(0);
            self.gen = 1;
        }
        self.order.clear();
        self.dirs.clear();
        self.head = 0;
    }

    #[inline]
    fn seen(&self, c: usize) -> bool {
        self.stamp[c] == self.gen
    }

    #[inline]
    fn exhausted(&self) -> bool {
        self.head == self.order.len()
    }

    #[inline]
    fn push(&mut self, c: usize, dir: u8, len: u32, first: u32) {
        self.stamp[c] = self.gen;
        self.order.push(c as u32);
        self.dirs.push(dir);
        self.len[c] = len;
        self.first[c] = first;
    }

    /// Expands the next queued cell (`_breadth_first_search` without the acceptance test): a cell
    /// is expanded if it was seen, is not a wall, is not a closed door, and (unless
    /// `ignore_blockers`) is not another object.
    #[inline(always)]
    fn expand_one(&mut self, w: &MiniGrid, vis: &[bool], ignore_blockers: bool) {
        let c = self.order[self.head] as usize;
        let d = self.dirs[self.head];
        self.head += 1;
        if !vis[c] {
            return;
        }
        match w.grid.cells()[c] {
            Cell::Empty => {}
            Cell::Wall => return,
            Cell::Obj(id) => {
                let o = w.obj(id);
                if o.kind == ObjType::Door {
                    if !o.is_open {
                        return;
                    }
                } else if !ignore_blockers {
                    return;
                }
            }
        }
        let width = w.grid.width;
        let height = w.grid.height;
        let x = c as i32 % width;
        let y = c as i32 / width;
        let len = self.len[c] + 1;
        let first = self.first[c];
        for &nd in &NEIGHBOURS[d as usize] {
            let (dx, dy) = DIR_TO_VEC[nd as usize];
            let (nx, ny) = (x + dx, y + dy);
            // Python would fail on `grid.get` outside the grid; BabyAI grids are walled in.
            if nx < 0 || ny < 0 || nx >= width || ny >= height {
                continue;
            }
            let n = (ny * width + nx) as usize;
            if self.seen(n) {
                continue;
            }
            self.push(n, nd, len, if first == NONE { n as u32 } else { first });
        }
    }

    /// Expands until at least one more cell is queued; false once the queue is exhausted.
    fn grow(&mut self, w: &MiniGrid, vis: &[bool], ignore_blockers: bool) -> bool {
        let before = self.order.len();
        while !self.exhausted() {
            self.expand_one(w, vis, ignore_blockers);
            if self.order.len() > before {
                return true;
            }
        }
        false
    }

    fn complete(&mut self, w: &MiniGrid, vis: &[bool], ignore_blockers: bool) {
        while !self.exhausted() {
            self.expand_one(w, vis, ignore_blockers);
        }
    }

    /// The first cell from `order[from..]` on (growing the search as needed) that `accept` takes.
    fn first_accepted(
        &mut self,
        from: usize,
        w: &MiniGrid,
        vis: &[bool],
        ignore_blockers: bool,
        mut accept: impl FnMut(&[bool], usize) -> bool,
    ) -> Option<usize> {
        let mut k = from;
        loop {
            while k < self.order.len() {
                if accept(vis, self.order[k] as usize) {
                    return Some(k);
                }
                k += 1;
            }
            if !self.grow(w, vis, ignore_blockers) {
                return None;
            }
        }
    }

    /// Grows the search until cell `t` is queued; false if it never is.
    fn reach(&mut self, t: usize, w: &MiniGrid, vis: &[bool], ignore_blockers: bool) -> bool {
        while !self.seen(t) {
            if !self.grow(w, vis, ignore_blockers) {
                return false;
            }
        }
        true
    }
}

/// The bot's map (visibility mask) and path finding, valid for one replan.
#[derive(Clone, Debug)]
struct Planner {
    width: i32,
    height: i32,
    /// `vis_mask`, indexed `y * width + x`.
    vis: Vec<bool>,
    /// The search without blockers, from the agent's pose.
    plain: Search,
    /// The search through blockers, seeded with every cell of the complete `plain` search, all
    /// facing `(1, 0)`.
    blocker: Search,
    plain_ok: bool,
    blocker_ok: bool,
    start: usize,
    /// Searches started (both kinds), for statistics.
    searches: u64,
}

impl Planner {
    fn new(width: i32, height: i32) -> Planner {
        Planner {
            width,
            height,
            vis: vec![false; (width.max(0) * height.max(0)) as usize],
            plain: Search::default(),
            blocker: Search::default(),
            plain_ok: false,
            blocker_ok: false,
            start: 0,
            searches: 0,
        }
    }

    #[inline]
    fn idx(&self, p: Pos) -> Option<usize> {
        (p.x >= 0 && p.y >= 0 && p.x < self.width && p.y < self.height)
            .then(|| (p.y * self.width + p.x) as usize)
    }

    #[inline]
    fn pos(&self, c: usize) -> Pos {
        Pos::new(c as i32 % self.width, c as i32 / self.width)
    }

    #[inline]
    fn visible(&self, p: Pos) -> bool {
        self.idx(p).is_some_and(|c| self.vis[c])
    }

    /// The world or the mask changed: searches must be redone.
    fn invalidate(&mut self) {
        self.plain_ok = false;
        self.blocker_ok = false;
    }

    /// `_process_obs`: OR the cells visible in the agent's view into the mask.
    fn process_obs(&mut self, w: &MiniGrid) {
        // `gen_obs_grid`'s visibility mask, computed from the world cells in view.
        let mut cells = [NONE; 49];
        let mut opaque = [false; 49];
        for vx in 0..VIEW {
            for vy in 0..VIEW {
                let k = (vx * VIEW + vy) as usize;
                let p = w.view_to_world(vx, vy);
                if let Some(c) = self.idx(p) {
                    cells[k] = c as u32;
                }
                opaque[k] = !w.cell_see_behind(w.grid.get(p));
            }
        }
        let mask = process_vis(&opaque);
        for k in 0..49 {
            if mask[k] && cells[k] != NONE {
                self.vis[cells[k] as usize] = true;
            }
        }
        self.invalidate();
    }

    /// Starts the plain search from the agent's pose (once per replan).
    fn plain(&mut self, w: &MiniGrid) -> &mut Search {
        if !self.plain_ok {
            self.plain.reset(self.vis.len());
            self.start = self.idx(w.agent_pos).expect("the agent is inside the grid");
            self.plain.push(self.start, w.agent_dir & 3, 0, NONE);
            self.plain_ok = true;
            self.searches += 1;
        }
        &mut self.plain
    }

    /// Completes the plain search and starts the blocker search seeded with all its cells.
    fn start_blocker(&mut self, w: &MiniGrid) {
        self.plain(w);
        if self.blocker_ok {
            return;
        }
        self.plain.complete(w, &self.vis, false);
        self.blocker.reset(self.vis.len());
        for &c in &self.plain.order {
            let c = c as usize;
            self.blocker
                .push(c, 0, self.plain.len[c], self.plain.first[c]);
        }
        self.blocker_ok = true;
        self.searches += 1;
    }

    fn hit(&self, s: &Search, c: usize, with_blockers: bool) -> Hit {
        let f = s.first[c];
        Hit {
            finish: self.pos(c),
            len: s.len[c],
            first: (f != NONE).then(|| self.pos(f as usize)),
            with_blockers,
        }
    }

    /// `_shortest_path(accept_fn, try_with_blockers)`. `accept(vis, cell index)`.
    fn find(
        &mut self,
        w: &MiniGrid,
        try_with_blockers: bool,
        mut accept: impl FnMut(&[bool], usize) -> bool,
    ) -> Option<Hit> {
        self.plain(w);
        if let Some(k) = self
            .plain
            .first_accepted(0, w, &self.vis, false, &mut accept)
        {
            // Accepting the agent's own cell gives the path `[]` (the BFS path `[start]` is truthy,
            // so `_shortest_path` does not retry with blockers).
            let c = self.plain.order[k] as usize;
            return Some(self.hit(&self.plain, c, false));
        }
        if !try_with_blockers {
            return None;
        }
        self.start_blocker(w);
        // The seeds (every cell of the plain search) were all rejected already.
        let seeds = self.plain.order.len();
        let k = self
            .blocker
            .first_accepted(seeds, w, &self.vis, true, &mut accept)?;
        let c = self.blocker.order[k] as usize;
        Some(self.hit(&self.blocker, c, true))
    }

    /// `_shortest_path(lambda pos, cell: pos == target, try_with_blockers)`.
    fn find_pos(&mut self, w: &MiniGrid, target: Pos, try_with_blockers: bool) -> Option<Hit> {
        let t = self.idx(target)?;
        self.plain(w);
        if self.plain.reach(t, w, &self.vis, false) {
            return Some(self.hit(&self.plain, t, false));
        }
        if !try_with_blockers {
            return None;
        }
        self.start_blocker(w);
        self.blocker
            .reach(t, w, &self.vis, true)
            .then(|| self.hit(&self.blocker, t, true))
    }

    /// `_find_obj_pos(desc, adjacent)`: the closest visible object of the description, as
    /// `(obj_set[k], obj_poss[k])` (paired by index even when the lists are misaligned).
    fn find_obj_pos(
        &mut self,
        w: &MiniGrid,
        desc: &ObjDesc,
        adjacent: bool,
    ) -> Result<Option<(ObjId, Pos)>, String> {
        if desc.obj_set.is_empty() {
            return Err(format!(
                "assert len(obj_desc.obj_set) > 0 (no object matches the description {})",
                super::instr::describe(&desc.spec)
            ));
        }
        let mut best_distance = 999;
        let mut best = None;
        for (k, &obj) in desc.obj_set.iter().enumerate() {
            if Some(obj) == w.carrying {
                continue;
            }
            // Python: an IndexError on a shorter `obj_poss` is silently skipped.
            let Some(&pos) = desc.obj_poss.get(k) else {
                continue;
            };
            if !self.visible(pos) {
                continue;
            }
            let Some(hit) = self.find_pos(w, pos, true) else {
                return Err(format!(
                    "assert shortest_path_to_obj is not None (the visible object at ({}, {}) is unreachable)",
                    pos.x, pos.y
                ));
            };
            let mut distance = hit.len;
            if hit.with_blockers {
                distance += if w.carrying.is_some() { 7 } else { 4 };
            }
            if distance == 0 {
                distance = if adjacent { 3 } else { 2 };
            }
            if adjacent && distance == 1 {
                distance = 3;
            }
            if distance < best_distance {
                best_distance = distance;
                best = Some((obj, pos));
            }
        }
        Ok(best)
    }

    /// `_find_drop_pos(except_pos)`: a seen empty cell where dropping blocks nothing if possible.
    fn find_drop_pos(&mut self, w: &MiniGrid, except: Option<Pos>) -> Option<Pos> {
        let width = self.width;
        let height = self.height;
        let agent = w.agent_pos;
        let empty = |vis: &[bool], c: usize| {
            let p = Pos::new(c as i32 % width, c as i32 / width);
            p != agent && Some(p) != except && vis[c] && w.grid.get(p) == Cell::Empty
        };
        let unblock =
            |vis: &[bool], c: usize| empty(vis, c) && ring_ok(w, vis, width, height, c, except);
        self.find(w, false, unblock)
            .or_else(|| self.find(w, false, empty))
            .or_else(|| self.find(w, true, unblock))
            .or_else(|| self.find(w, true, empty))
            .map(|h| h.finish)
    }

    /// `_closest_wall_or_door_given_dir(position, direction)`.
    fn closest_wall_or_door(w: &MiniGrid, position: Pos, direction: Pos) -> i32 {
        let mut distance = 1;
        loop {
            let p = position + direction * distance;
            if !in_view(w, p) {
                return distance - 1;
            }
            match w.grid.get(p) {
                Cell::Wall => return distance,
                Cell::Obj(id) if w.obj(id).kind == ObjType::Door => return distance,
                _ => {}
            }
            distance += 1;
        }
    }
}

/// `match_unblock`'s ring test for an empty candidate cell `c`: classify the 8 neighbours (1 = seen
/// wall; 0 = seen and empty, an open door or the agent's cell, and not `except`; 2 = anything else),
/// reject if an object-class cell has no empty cell on either side, accept iff the ring changes
/// between empty and non-empty at most twice.
fn ring_ok(
    w: &MiniGrid,
    vis: &[bool],
    width: i32,
    height: i32,
    c: usize,
    except: Option<Pos>,
) -> bool {
    let p = Pos::new(c as i32 % width, c as i32 / width);
    let mut class = [0u8; 8];
    for (k, &(dx, dy)) in RING.iter().enumerate() {
        let nb = Pos::new(p.x + dx, p.y + dy);
        let seen = nb.x >= 0
            && nb.y >= 0
            && nb.x < width
            && nb.y < height
            && vis[(nb.y * width + nb.x) as usize];
        let cell = w.grid.get(nb);
        class[k] = if seen && cell == Cell::Wall {
            1
        } else if seen
            && (cell == Cell::Empty || w.cell_can_overlap(cell) || nb == w.agent_pos)
            && Some(nb) != except
        {
            0
        } else {
            2
        };
    }
    let mut changes = 0;
    for i in 0..8 {
        if (class[(i + 1) % 8] != 0) != (class[i] != 0) {
            changes += 1;
        }
    }
    for i in 0..8 {
        if class[i] == 2 && class[(i + 7) % 8] != 0 && class[(i + 1) % 8] != 0 {
            return false;
        }
    }
    changes <= 2
}

/// `MiniGridEnv.in_view(x, y)`: inside the agent's 7x7 view square.
fn in_view(w: &MiniGrid, p: Pos) -> bool {
    let d = w.dir_vec();
    let r = w.right_vec();
    let top = w.agent_pos + d * (VIEW - 1) - r * (VIEW / 2);
    let l = p - top;
    let vx = r.dot(l);
    let vy = -d.dot(l);
    (0..VIEW).contains(&vx) && (0..VIEW).contains(&vy)
}

/// `steppable(cell)` in GoNextTo: empty or an open door.
fn steppable(w: &MiniGrid, c: Cell) -> bool {
    c == Cell::Empty || w.cell_can_overlap(c)
}

/// The BabyAI expert bot. Create it right after the episode starts, then call
/// [`Bot::replan`] once per step with the action actually taken.
///
/// ```
/// use lcsd::env::babyai::bot::{solve, Bot};
/// use lcsd::env::babyai::levels::{generate, Level};
///
/// let mut env = generate(Level::from_name("BabyAI-GoToLocal-v0").unwrap(), 0).env;
/// // By hand: a = bot.replan(last); env.step(a); last = a (what `solve` does).
/// let mut bot = Bot::new(&env);
/// let first = bot.replan(&env, None).unwrap();
/// println!("{first}: {:?}", bot.stack_summary(&env));
/// let run = solve(&mut env).unwrap();
/// assert!(run.success);
/// ```
#[derive(Clone, Debug)]
pub struct Bot {
    planner: Planner,
    /// Subgoals, bottom first; the last one is active.
    stack: Vec<Subgoal>,
    prev_agent_pos: Option<Pos>,
    prev_carrying: Option<Option<ObjId>>,
    prev_fwd_cell: Option<Cell>,
    /// Only updated when the cell in front is a door (as in Python).
    fwd_door_was_open: Option<bool>,
    /// Number of `replan` calls.
    replans: u64,
}

impl Bot {
    /// `BabyAIBot(env)`: an empty map and the stack built from the instruction.
    pub fn new(env: &BabyAiEnv) -> Bot {
        let w = &env.world;
        let mut bot = Bot {
            planner: Planner::new(w.grid.width, w.grid.height),
            stack: Vec::new(),
            prev_agent_pos: None,
            prev_carrying: None,
            prev_fwd_cell: None,
            fwd_door_was_open: None,
            replans: 0,
        };
        bot.process_instr(&env.instr.root);
        bot
    }

    /// Makes this bot as new for another episode, keeping its buffers.
    pub fn reset(&mut self, env: &BabyAiEnv) {
        let w = &env.world;
        if self.planner.width != w.grid.width || self.planner.height != w.grid.height {
            self.planner = Planner::new(w.grid.width, w.grid.height);
        } else {
            self.planner.vis.fill(false);
            self.planner.invalidate();
        }
        self.stack.clear();
        self.prev_agent_pos = None;
        self.prev_carrying = None;
        self.prev_fwd_cell = None;
        self.fwd_door_was_open = None;
        self.replans = 0;
        self.process_instr(&env.instr.root);
    }

    /// The cells the bot has seen, indexed `y * width + x`.
    pub fn vis_mask(&self) -> &[bool] {
        &self.planner.vis
    }

    /// Whether the bot has seen cell `p`.
    pub fn has_seen(&self, p: Pos) -> bool {
        self.planner.visible(p)
    }

    /// Number of subgoals on the stack.
    pub fn stack_len(&self) -> usize {
        self.stack.len()
    }

    /// `(replan calls, searches started)` (the port's own counters, not Python's `bfs_counter`).
    pub fn stats(&self) -> (u64, u64) {
        (self.replans, self.planner.searches)
    }

    /// The subgoal stack after the last replan, bottom first, in the format of the `bot_stack` field
    /// of snapshot records (see [`SubgoalSummary::to_json`]).
    pub fn stack_summary(&self, env: &BabyAiEnv) -> Vec<SubgoalSummary> {
        self.stack.iter().map(|s| s.summary(env)).collect()
    }

    /// `_process_instr`: pushes the subgoals of an instruction (top = executed first).
    fn process_instr(&mut self, node: &Node) {
        match node {
            Node::Leaf(l) => match l.kind {
                LeafKind::GoTo(d) => self.push(Subgoal::go(Datum::InstrDesc(d), None)),
                LeafKind::Open(d) => {
                    self.push(Subgoal::open(None));
                    self.push(Subgoal::go(Datum::InstrDesc(d), Some(Reason::Open)));
                }
                LeafKind::Pickup(d) => {
                    // Picked up then dropped again, so that later parts can carry other objects.
                    self.push(Subgoal::new(SubgoalKind::Drop));
                    self.push(Subgoal::new(SubgoalKind::Pickup));
                    self.push(Subgoal::go(Datum::InstrDesc(d), None));
                }
                LeafKind::PutNext { mv, fixed } => {
                    self.push(Subgoal::new(SubgoalKind::Drop));
                    self.push(Subgoal::go(Datum::InstrDesc(fixed), Some(Reason::PutNext)));
                    self.push(Subgoal::new(SubgoalKind::Pickup));
                    self.push(Subgoal::go(Datum::InstrDesc(mv), None));
                }
            },
            Node::Seq(s) => match s.kind {
                SeqKind::Before | SeqKind::And => {
                    self.process_instr(&s.b);
                    self.process_instr(&s.a);
                }
                SeqKind::After => {
                    self.process_instr(&s.a);
                    self.process_instr(&s.b);
                }
            },
        }
    }

    #[inline]
    fn push(&mut self, s: Subgoal) {
        self.stack.push(s);
    }

    #[inline]
    fn pop(&mut self) {
        self.stack.pop();
    }

    fn top_name(&self, env: &BabyAiEnv) -> String {
        self.stack
            .last()
            .map_or_else(|| "(none)".to_string(), |s| s.summary(env).to_string())
    }

    fn assertion(&self, env: &BabyAiEnv, what: impl Into<String>) -> BotError {
        BotError::Assertion {
            step: env.world.step_count,
            subgoal: self.top_name(env),
            what: what.into(),
        }
    }

    /// `replan(action_taken)`: update the map, adjust the plan to the action taken (`None`: the
    /// bot's own suggestion, or the first call) and suggest the next action (`done` when the stack
    /// is empty).
    ///
    /// # Panics
    /// If `env`'s grid is not the size of the one the bot was made (or last reset) for.
    pub fn replan(
        &mut self,
        env: &BabyAiEnv,
        action_taken: Option<Action>,
    ) -> Result<Action, BotError> {
        let w = &env.world;
        assert!(
            w.grid.width == self.planner.width && w.grid.height == self.planner.height,
            "Bot::replan: the environment's grid is {}x{} but the bot was made for {}x{}",
            w.grid.width,
            w.grid.height,
            self.planner.width,
            self.planner.height
        );
        self.replans += 1;
        self.planner.process_obs(w);
        self.check_erroneous_box_opening(w, action_taken)?;
        let ctx = Ctx::new(w);

        if !self.stack.is_empty() {
            self.replan_after_action(env, &ctx, action_taken)?;
        }

        while self.stack.last().is_some_and(|s| s.is_exploratory()) {
            self.pop();
        }

        let mut suggested = None;
        let mut iters = 0;
        while !self.stack.is_empty() {
            iters += 1;
            if iters > MAX_REPLAN_ITERS {
                return Err(BotError::ReplanLoop {
                    step: ctx.step,
                    iters: MAX_REPLAN_ITERS,
                    subgoal: self.top_name(env),
                });
            }
            suggested = self.replan_before_action(env, &ctx)?;
            if suggested.is_some() {
                break;
            }
        }
        let action = match suggested {
            Some(a) if !self.stack.is_empty() => a,
            _ => Action::Done,
        };

        self.remember_current_state(w);
        Ok(action)
    }

    /// `_check_erroneous_box_opening`.
    fn check_erroneous_box_opening(
        &self,
        w: &MiniGrid,
        action: Option<Action>,
    ) -> Result<(), BotError> {
        if action != Some(Action::Toggle) {
            return Ok(());
        }
        match self.prev_fwd_cell {
            None => Err(BotError::NoPreviousState {
                step: w.step_count,
                action: Action::Toggle,
                what: "prev_fwd_cell",
            }),
            Some(Cell::Obj(id)) if w.obj(id).kind == ObjType::Box => {
                Err(BotError::DisappearedBox { step: w.step_count })
            }
            Some(_) => Ok(()),
        }
    }

    /// `_remember_current_state`.
    fn remember_current_state(&mut self, w: &MiniGrid) {
        self.prev_agent_pos = Some(w.agent_pos);
        self.prev_carrying = Some(w.carrying);
        let fwd = w.grid.get(w.front_pos());
        if let Cell::Obj(id) = fwd {
            let o = w.obj(id);
            if o.kind == ObjType::Door {
                self.fwd_door_was_open = Some(o.is_open);
            }
        }
        self.prev_fwd_cell = Some(fwd);
    }

    /// `stack[-1].replan_after_action(action_taken)`.
    fn replan_after_action(
        &mut self,
        env: &BabyAiEnv,
        ctx: &Ctx,
        action: Option<Action>,
    ) -> Result<(), BotError> {
        use Action::*;
        let top = self.stack.last().expect("stack is not empty");
        match top.kind {
            SubgoalKind::Close => match action {
                None | Some(Toggle) => self.pop(),
                Some(a @ (Forward | Left | Right)) => self.plan_undo_action(env, ctx, a)?,
                _ => {}
            },
            SubgoalKind::Open => match action {
                None | Some(Toggle) => {
                    let reason = top.reason;
                    self.pop();
                    if reason == Some(Reason::Unlock) {
                        // Chosen now rather than in advance: the cell may be taken by then.
                        let p = self.planner.find_drop_pos(&env.world, None);
                        self.push(Subgoal::new(SubgoalKind::Drop));
                        self.push(Subgoal::go_pos(p));
                    }
                }
                Some(a) => self.plan_undo_action(env, ctx, a)?,
            },
            SubgoalKind::Drop => match action {
                None | Some(Drop) => self.pop(),
                Some(a @ (Forward | Left | Right)) => self.plan_undo_action(env, ctx, a)?,
                _ => {}
            },
            SubgoalKind::Pickup => match action {
                None | Some(Pickup) => self.pop(),
                Some(a @ (Left | Right)) => self.plan_undo_action(env, ctx, a)?,
                _ => {}
            },
            SubgoalKind::GoNextTo => {
                if let Some(a @ (Pickup | Drop | Toggle)) = action {
                    self.plan_undo_action(env, ctx, a)?;
                }
            }
            SubgoalKind::Explore => {}
        }
        Ok(())
    }

    /// `Subgoal._plan_undo_action`: plan how to undo an action other than the suggested one (only
    /// when the bot advises another policy).
    fn plan_undo_action(
        &mut self,
        env: &BabyAiEnv,
        ctx: &Ctx,
        action: Action,
    ) -> Result<(), BotError> {
        let w = &env.world;
        let missing = |what| BotError::NoPreviousState {
            step: ctx.step,
            action,
            what,
        };
        match action {
            Action::Forward => {
                let prev = self
                    .prev_agent_pos
                    .ok_or_else(|| missing("prev_agent_pos"))?;
                if prev != ctx.pos {
                    self.push(Subgoal::go(Datum::Pos(ctx.pos), None));
                }
            }
            Action::Left => self.push(Subgoal::go(Datum::Pos(ctx.pos + ctx.right_vec), None)),
            Action::Right => self.push(Subgoal::go(Datum::Pos(ctx.pos - ctx.right_vec), None)),
            Action::Drop => {
                let prev = self.prev_carrying.ok_or_else(|| missing("prev_carrying"))?;
                if prev != ctx.carrying {
                    let ok = matches!(ctx.fwd_cell, Cell::Obj(id) if w.obj(id).kind.can_pickup());
                    if !ok {
                        return Err(self.assertion(
                            env,
                            "after a drop the cell in front must hold a key, box or ball",
                        ));
                    }
                    self.push(Subgoal::new(SubgoalKind::Pickup));
                }
            }
            Action::Pickup => {
                let prev = self.prev_carrying.ok_or_else(|| missing("prev_carrying"))?;
                if prev != ctx.carrying {
                    self.push(Subgoal::new(SubgoalKind::Drop));
                }
            }
            Action::Toggle => {
                if let Cell::Obj(id) = ctx.fwd_cell {
                    let o = w.obj(id);
                    if o.kind == ObjType::Door {
                        let was = self
                            .fwd_door_was_open
                            .ok_or_else(|| missing("fwd_door_was_open"))?;
                        if was != o.is_open {
                            self.push(if o.is_open {
                                Subgoal::new(SubgoalKind::Close)
                            } else {
                                Subgoal::open(None)
                            });
                        }
                    }
                }
            }
            Action::Done => {}
        }
        Ok(())
    }

    /// `stack[-1].replan_before_action()`.
    fn replan_before_action(
        &mut self,
        env: &BabyAiEnv,
        ctx: &Ctx,
    ) -> Result<Option<Action>, BotError> {
        let w = &env.world;
        let top = self.stack.last().expect("stack is not empty");
        match top.kind {
            SubgoalKind::Close => {
                let o = self.front_door(env, ctx)?;
                if !o.is_open {
                    return Err(self.assertion(env, "Forward door must be open"));
                }
                Ok(Some(Action::Toggle))
            }
            SubgoalKind::Open => self.open_before(env, ctx),
            SubgoalKind::Drop => {
                if w.carrying.is_none() {
                    return Err(self.assertion(env, "Drop: the agent must be carrying something"));
                }
                if ctx.fwd_cell != Cell::Empty {
                    return Err(self.assertion(env, "Drop: the cell in front must be empty"));
                }
                Ok(Some(Action::Drop))
            }
            SubgoalKind::Pickup => {
                if w.carrying.is_some() {
                    return Err(
                        self.assertion(env, "Pickup: the agent must not be carrying anything")
                    );
                }
                Ok(Some(Action::Pickup))
            }
            SubgoalKind::GoNextTo => self.go_next_to_before(env, ctx),
            SubgoalKind::Explore => self.explore_before(env, ctx),
        }
    }

    /// `ObjDesc("key", color)` resolved now (`find_matching_objs`, location unused).
    fn key_desc(env: &BabyAiEnv, color: Color) -> Box<ObjDesc> {
        let mut d = ObjDesc::new(DescSpec::new(Some(ObjType::Key), Some(color), None));
        d.find_matching_objs(&env.world, &env.layout, true);
        Box::new(d)
    }

    fn carrying_key_of(w: &MiniGrid, color: Color) -> bool {
        w.carrying.is_some_and(|c| {
            let k = w.obj(c);
            k.kind == ObjType::Key && k.color == color
        })
    }

    /// The door in front (Close and Open assert there is one).
    fn front_door<'e>(
        &self,
        env: &'e BabyAiEnv,
        ctx: &Ctx,
    ) -> Result<&'e crate::env::grid::WorldObj, BotError> {
        match ctx.fwd_cell {
            Cell::Empty => Err(self.assertion(env, "Forward cell is empty")),
            Cell::Obj(id) if env.world.obj(id).kind == ObjType::Door => Ok(env.world.obj(id)),
            _ => Err(self.assertion(env, "Forward cell has to be a door")),
        }
    }

    /// `OpenSubgoal.replan_before_action`.
    fn open_before(&mut self, env: &BabyAiEnv, ctx: &Ctx) -> Result<Option<Action>, BotError> {
        let w = &env.world;
        let door = self.front_door(env, ctx)?;
        let got_the_key = Self::carrying_key_of(w, door.color);
        if door.is_locked && !got_the_key {
            let key_desc = Self::key_desc(env, door.color);
            self.pop();
            if ctx.carrying.is_some() {
                // Drop what we carry, fetch the key, open the door, take the object back.
                let drop_pos_cur = self.planner.find_drop_pos(w, None);
                self.push(Subgoal::new(SubgoalKind::Pickup));
                self.push(Subgoal::go_pos(drop_pos_cur));
                self.push(Subgoal::open(None));
                self.push(Subgoal::go(Datum::Pos(ctx.fwd_pos), None));
                self.push(Subgoal::new(SubgoalKind::Pickup));
                self.push(Subgoal::go(Datum::OwnDesc(key_desc), None));
                self.push(Subgoal::new(SubgoalKind::Drop));
                self.push(Subgoal::go_pos(drop_pos_cur));
            } else {
                self.push(Subgoal::open(None));
                self.push(Subgoal::go(Datum::Pos(ctx.fwd_pos), None));
                self.push(Subgoal::new(SubgoalKind::Pickup));
                self.push(Subgoal::go(Datum::OwnDesc(key_desc), None));
            }
            return Ok(None);
        }
        if door.is_open {
            // Close it first; it is opened again right after.
            self.push(Subgoal::new(SubgoalKind::Close));
            return Ok(None);
        }
        let reason = self.stack.last().and_then(|s| s.reason);
        if door.is_locked && reason.is_none() {
            self.pop();
            self.push(Subgoal::open(Some(Reason::Unlock)));
            return Ok(None);
        }
        Ok(Some(Action::Toggle))
    }

    /// `GoNextToSubgoal.replan_before_action`.
    fn go_next_to_before(
        &mut self,
        env: &BabyAiEnv,
        ctx: &Ctx,
    ) -> Result<Option<Action>, BotError> {
        let w = &env.world;
        let top = self.stack.last().expect("stack is not empty");
        let reason = top.reason;
        let put_next = reason == Some(Reason::PutNext);

        // 1. The target.
        let desc = match &top.datum {
            Datum::InstrDesc(id) => Some(&env.instr.descs[*id]),
            Datum::OwnDesc(d) => Some(&**d),
            _ => None,
        };
        let (target_obj, target_pos) = if let Some(desc) = desc {
            match self.planner.find_obj_pos(w, desc, put_next) {
                Ok(Some((o, p))) => (Some(o), p),
                Ok(None) => {
                    // Nothing seen matches: explore.
                    self.push(Subgoal::new(SubgoalKind::Explore));
                    return Ok(None);
                }
                Err(what) => return Err(self.assertion(env, what)),
            }
        } else {
            match top.datum {
                Datum::Obj(id) => (Some(id), w.obj(id).cur_pos),
                Datum::Pos(p) => (None, p),
                _ => {
                    return Err(BotError::NoTarget {
                        step: ctx.step,
                        subgoal: self.top_name(env),
                    })
                }
            }
        };

        // 2. Going to a locked door to open it with empty hands: fetch the key first.
        if reason == Some(Reason::Open) {
            if let Some(t) = target_obj {
                let o = w.obj(t);
                if o.kind == ObjType::Door && o.is_locked && ctx.carrying.is_none() {
                    let key_desc = Self::key_desc(env, o.color);
                    self.pop();
                    self.push(Subgoal::go(Datum::Obj(t), Some(Reason::Open)));
                    self.push(Subgoal::new(SubgoalKind::Pickup));
                    self.push(Subgoal::go(Datum::OwnDesc(key_desc), None));
                    return Ok(None);
                }
            }
        }

        // 3. Standing on the target (next to it for PutNext): step away.
        if target_pos.manhattan(ctx.pos) == if put_next { 1 } else { 0 } {
            if steppable(w, ctx.fwd_cell) {
                return Ok(Some(Action::Forward));
            }
            if steppable(w, w.grid.get(ctx.pos + ctx.right_vec)) {
                return Ok(Some(Action::Right));
            }
            if steppable(w, w.grid.get(ctx.pos - ctx.right_vec)) {
                return Ok(Some(Action::Left));
            }
            // Spin and hope for the best.
            return Ok(Some(Action::Left));
        }

        // 4. Facing the target: done.
        if put_next {
            if target_pos.manhattan(ctx.fwd_pos) == 1 {
                if ctx.fwd_cell == Cell::Empty {
                    self.pop();
                    return Ok(None);
                }
                if let Cell::Obj(id) = ctx.fwd_cell {
                    let o = w.obj(id);
                    if o.kind == ObjType::Door && o.is_open {
                        // Cannot drop in a doorway: go through and face the cell beyond.
                        self.push(Subgoal::go(Datum::Pos(ctx.fwd_pos + ctx.dir_vec * 2), None));
                        return Ok(None);
                    }
                }
            }
        } else if target_pos == ctx.fwd_pos {
            self.pop();
            return Ok(None);
        }

        // 5. A path, without blockers if possible (a second `_shortest_path` call with blockers
        // would redo the same plain search first, so one call with blockers is the same).
        let path = self
            .planner
            .find_pos(w, target_pos, true)
            .filter(|h| h.len > 0);
        let Some(next) = path.and_then(|h| h.first) else {
            self.push(Subgoal::new(SubgoalKind::Explore));
            return Ok(None);
        };

        // 6. The next cell is in front.
        if next == ctx.fwd_pos {
            match ctx.fwd_cell {
                Cell::Empty => return Ok(Some(Action::Forward)),
                Cell::Obj(id) if w.obj(id).kind == ObjType::Door => {
                    let o = w.obj(id);
                    if o.is_locked {
                        return Err(self.assertion(
                            env,
                            "assert not self.fwd_cell.is_locked (the path goes through a locked door)",
                        ));
                    }
                    if !o.is_open {
                        self.push(Subgoal::open(None));
                        return Ok(None);
                    }
                    return Ok(Some(Action::Forward));
                }
                _ => {
                    // A blocker: move it out of the way.
                    if ctx.carrying.is_some() {
                        let drop_pos_cur = self.planner.find_drop_pos(w, None);
                        let drop_pos_block = self.planner.find_drop_pos(w, drop_pos_cur);
                        self.push(Subgoal::new(SubgoalKind::Pickup));
                        self.push(Subgoal::go_pos(drop_pos_cur));
                        self.push(Subgoal::new(SubgoalKind::Drop));
                        self.push(Subgoal::go_pos(drop_pos_block));
                        self.push(Subgoal::new(SubgoalKind::Pickup));
                        self.push(Subgoal::go(Datum::Pos(ctx.fwd_pos), None));
                        self.push(Subgoal::new(SubgoalKind::Drop));
                        self.push(Subgoal::go_pos(drop_pos_cur));
                    } else {
                        let drop_pos = self.planner.find_drop_pos(w, None);
                        self.push(Subgoal::new(SubgoalKind::Drop));
                        self.push(Subgoal::go_pos(drop_pos));
                        self.push(Subgoal::new(SubgoalKind::Pickup));
                    }
                    return Ok(None);
                }
            }
        }

        // 7. Turn towards the next cell; when it is behind, to the side whose nearest wall or door
        // is further away.
        let delta = next - ctx.pos;
        if delta == ctx.right_vec {
            return Ok(Some(Action::Right));
        }
        if delta == -ctx.right_vec {
            return Ok(Some(Action::Left));
        }
        let distance_right = Planner::closest_wall_or_door(w, ctx.pos, ctx.right_vec);
        let distance_left = Planner::closest_wall_or_door(w, ctx.pos, -ctx.right_vec);
        if distance_left > distance_right {
            return Ok(Some(Action::Left));
        }
        Ok(Some(Action::Right))
    }

    /// `ExploreSubgoal.replan_before_action`.
    fn explore_before(&mut self, env: &BabyAiEnv, ctx: &Ctx) -> Result<Option<Action>, BotError> {
        let w = &env.world;
        // The closest unseen cell.
        if let Some(h) = self.planner.find(w, true, |vis, c| !vis[c]) {
            self.push(Subgoal::go(Datum::Pos(h.finish), Some(Reason::Explore)));
            return Ok(None);
        }
        // Else the closest closed unlocked door, else the closest closed door.
        let cells = w.grid.cells();
        let closed_door = |c: usize, unlocked_only: bool| match cells[c] {
            Cell::Obj(id) => {
                let o = w.obj(id);
                o.kind == ObjType::Door && !o.is_open && !(unlocked_only && o.is_locked)
            }
            _ => false,
        };
        let door = self
            .planner
            .find(w, true, |_, c| closed_door(c, true))
            .or_else(|| self.planner.find(w, true, |_, c| closed_door(c, false)));
        if let Some(h) = door {
            let Cell::Obj(id) = w.grid.get(h.finish) else {
                unreachable!("the search accepted a door cell")
            };
            let o = w.obj(id);
            let got_the_key = Self::carrying_key_of(w, o.color);
            let reason = (o.is_locked && got_the_key).then_some(Reason::KeepKey);
            self.pop();
            self.push(Subgoal::open(reason));
            self.push(Subgoal::go(Datum::Obj(id), Some(Reason::Open)));
            return Ok(None);
        }
        Err(BotError::NothingToExplore {
            step: ctx.step,
            subgoal: self.top_name(env),
        })
    }
}

/// A finished bot rollout.
#[derive(Clone, Debug)]
pub struct BotRun {
    /// Every action taken, in order.
    pub actions: Vec<Action>,
    /// What the last `step` returned.
    pub last: StepResult,
    /// The mission was accomplished (the verifier answered success).
    pub success: bool,
}

/// Runs the demo protocol of MiniGrid's `tests/test_baby_ai_bot.py` from the current start state:
/// `a = bot.replan(last); env.step(a); last = a` until terminated or truncated.
pub fn solve(env: &mut BabyAiEnv) -> Result<BotRun, BotError> {
    solve_with(env, |_, _, _| {})
}

/// [`solve`], calling `observe(env, bot, action)` after each replan and before the step (the env
/// still shows the observation the action is taken from).
pub fn solve_with<F>(env: &mut BabyAiEnv, observe: F) -> Result<BotRun, BotError>
where
    F: FnMut(&BabyAiEnv, &Bot, Action),
{
    let mut bot = Bot::new(env);
    solve_with_bot(&mut bot, env, observe)
}

/// [`solve_with`] reusing `bot` (reset for this episode), to keep its buffers across episodes.
pub fn solve_with_bot<F>(
    bot: &mut Bot,
    env: &mut BabyAiEnv,
    mut observe: F,
) -> Result<BotRun, BotError>
where
    F: FnMut(&BabyAiEnv, &Bot, Action),
{
    bot.reset(env);
    let mut actions = Vec::new();
    let mut last = None;
    loop {
        let a = bot.replan(env, last)?;
        observe(env, bot, a);
        let r = env.step(a);
        actions.push(a);
        last = Some(a);
        if r.terminated || r.truncated {
            return Ok(BotRun {
                actions,
                last: r,
                success: r.status == Status::Success,
            });
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::babyai::instr::InstrSpec;
    use crate::env::babyai::layout::RoomLayout;
    use crate::env::grid::{DoorState, WorldObj};
    use std::collections::HashMap;

    /// An 8x8 room (walls around) with the agent at `pos` facing `dir`.
    fn room(pos: (i32, i32), dir: u8) -> MiniGrid {
        let mut w = MiniGrid::new(8, 8);
        w.grid.wall_rect(0, 0, 8, 8);
        w.agent_pos = Pos::new(pos.0, pos.1);
        w.agent_dir = dir;
        w
    }

    fn put(w: &mut MiniGrid, obj: WorldObj, p: (i32, i32)) -> ObjId {
        let id = w.new_obj(obj);
        w.put_obj(id, Pos::new(p.0, p.1));
        id
    }

    fn all_visible(w: &MiniGrid) -> Planner {
        let mut p = Planner::new(w.grid.width, w.grid.height);
        p.vis.fill(true);
        p
    }

    fn order(p: &Planner) -> Vec<(i32, i32)> {
        p.plain
            .order
            .iter()
            .map(|&c| {
                let q = p.pos(c as usize);
                (q.x, q.y)
            })
            .collect()
    }

    #[test]
    fn neighbour_table_is_the_reflection_of_the_heading() {
        let idx = |v: (i32, i32)| DIR_TO_VEC.iter().position(|&d| d == v).unwrap() as u8;
        for d in 0..4 {
            let (dx, dy) = DIR_TO_VEC[d];
            let want = [(dx, dy), (dy, dx), (-dy, -dx), (-dx, -dy)].map(idx);
            assert_eq!(NEIGHBOURS[d], want, "heading {d}");
        }
        // East: E, S, N, W; south: S, E, W, N; west: W, N, S, E; north: N, W, E, S.
        assert_eq!(
            NEIGHBOURS,
            [[0, 1, 3, 2], [1, 0, 2, 3], [2, 3, 1, 0], [3, 2, 0, 1]]
        );
    }

    #[test]
    fn bfs_visits_in_python_order() {
        // First 12 cells of `previous_pos` from MiniGrid's `_breadth_first_search` in an open 8x8
        // room, agent at (3, 3), for each heading.
        #[rustfmt::skip]
        let want: [[(i32, i32); 12]; 4] = [
            [(3, 3), (4, 3), (3, 4), (3, 2), (2, 3), (5, 3), (4, 4), (4, 2), (3, 5), (2, 4), (3, 1), (2, 2)],
            [(3, 3), (3, 4), (4, 3), (2, 3), (3, 2), (3, 5), (4, 4), (2, 4), (5, 3), (4, 2), (1, 3), (2, 2)],
            [(3, 3), (2, 3), (3, 2), (3, 4), (4, 3), (1, 3), (2, 2), (2, 4), (3, 1), (4, 2), (3, 5), (4, 4)],
            [(3, 3), (3, 2), (2, 3), (4, 3), (3, 4), (3, 1), (2, 2), (4, 2), (1, 3), (2, 4), (5, 3), (4, 4)],
        ];
        for dir in 0..4u8 {
            let w = room((3, 3), dir);
            let mut p = all_visible(&w);
            p.plain(&w);
            let vis = p.vis.clone();
            p.plain.complete(&w, &vis, false);
            assert_eq!(order(&p)[..12], want[dir as usize], "heading {dir}");
            // Every interior cell and every wall next to one (walls are visited, not expanded).
            assert_eq!(p.plain.order.len(), 36 + 24);
        }
        // Ties between equal-length paths follow the order: the diagonal cell (4, 4) is reached
        // through the east cell when facing east or north, through the south cell when facing
        // south or west.
        for (dir, first) in [(0, (4, 3)), (1, (3, 4)), (2, (3, 4)), (3, (4, 3))] {
            let w = room((3, 3), dir);
            let mut p = all_visible(&w);
            let h = p.find_pos(&w, Pos::new(4, 4), false).unwrap();
            assert_eq!(h.len, 2);
            assert_eq!(h.first, Some(Pos::new(first.0, first.1)), "dir {dir}");
            assert!(!h.with_blockers);
        }
    }

    #[test]
    fn blocker_search_is_seeded_facing_east() {
        // A ball at (4, 3) blocks a one-cell corridor towards (5, 3)...(6, 3).
        let mut w = room((2, 3), 0);
        for y in [1, 2, 4, 5, 6] {
            w.grid.set(Pos::new(4, y), Cell::Wall);
        }
        put(&mut w, WorldObj::new(ObjType::Ball, Color::Red), (4, 3));
        let mut p = all_visible(&w);
        assert_eq!(p.find_pos(&w, Pos::new(6, 3), false), None);
        let h = p.find_pos(&w, Pos::new(6, 3), true).unwrap();
        assert_eq!(h.len, 4);
        assert_eq!(h.first, Some(Pos::new(3, 3)));
        assert!(h.with_blockers);
        // The ball itself is found by the plain search (accepted before the blocker test).
        let b = p.find_pos(&w, Pos::new(4, 3), true).unwrap();
        assert_eq!((b.len, b.with_blockers), (2, false));
        // Accepting the agent's cell: the empty path, found without blockers (the BFS path
        // `[start]` is truthy, so no retry), e.g. a door the agent stands in.
        let s = p.find_pos(&w, Pos::new(2, 3), true).unwrap();
        assert_eq!((s.len, s.first, s.with_blockers), (0, None, false));
        let s = p.find_pos(&w, Pos::new(2, 3), false).unwrap();
        assert_eq!((s.len, s.first, s.with_blockers), (0, None, false));
    }

    #[test]
    fn unseen_cells_are_targets_but_not_expanded() {
        let w = room((3, 3), 0);
        let mut p = Planner::new(8, 8);
        for (x, y) in [(3, 3), (4, 3), (5, 3)] {
            p.vis[y * 8 + x] = true;
        }
        p.plain(&w);
        let vis = p.vis.clone();
        p.plain.complete(&w, &vis, false);
        assert_eq!(
            order(&p),
            [
                (3, 3),
                (4, 3),
                (3, 4),
                (3, 2),
                (2, 3),
                (5, 3),
                (4, 4),
                (4, 2),
                (6, 3),
                (5, 4),
                (5, 2)
            ]
        );
        let h = p.find(&w, true, |vis, c| !vis[c]).unwrap();
        assert_eq!((h.finish, h.len), (Pos::new(3, 4), 1));
    }

    /// A literal transcription of Python's `_breadth_first_search` / `_shortest_path` (list queue,
    /// duplicates queued, visited at dequeue, dict `previous_pos`), to check the fast version.
    #[allow(clippy::collapsible_match)] // an open door must not fall through to the blocker arm
    fn python_shortest_path(
        w: &MiniGrid,
        vis: &[bool],
        accept: &dyn Fn(Pos) -> bool,
        try_with_blockers: bool,
    ) -> (Option<Vec<Pos>>, Option<Pos>, bool) {
        let width = w.grid.width;
        let bfs = |init: Vec<(Pos, Pos)>, ignore: bool| {
            let mut queue: std::collections::VecDeque<((Pos, Pos), Option<Pos>)> =
                init.into_iter().map(|s| (s, None)).collect();
            let mut prev: HashMap<Pos, Option<Pos>> = HashMap::new();
            let mut keys: Vec<Pos> = Vec::new();
            while let Some(((p, d), pp)) = queue.pop_front() {
                if prev.contains_key(&p) {
                    continue;
                }
                prev.insert(p, pp);
                keys.push(p);
                let cell = w.grid.get(p);
                if accept(p) {
                    let mut path = vec![];
                    let mut q = Some(p);
                    while let Some(x) = q {
                        path.push(x);
                        q = prev[&x];
                    }
                    return (Some(path), Some(p), prev, keys);
                }
                if !vis[(p.y * width + p.x) as usize] {
                    continue;
                }
                match cell {
                    Cell::Wall => continue,
                    Cell::Obj(id) if w.obj(id).kind == ObjType::Door => {
                        if !w.obj(id).is_open {
                            continue;
                        }
                    }
                    Cell::Obj(_) if !ignore => continue,
                    _ => {}
                }
                for (k, l) in [(d.x, d.y), (d.y, d.x), (-d.y, -d.x), (-d.x, -d.y)] {
                    let n = Pos::new(p.x + k, p.y + l);
                    if w.grid.in_bounds(n) {
                        queue.push_back(((n, Pos::new(k, l)), Some(p)));
                    }
                }
            }
            (None, None, prev, keys)
        };
        let (mut path, mut finish, prev, keys) = bfs(vec![(w.agent_pos, w.dir_vec())], false);
        let mut with_blockers = false;
        if path.is_none() && try_with_blockers {
            with_blockers = true;
            let (p2, f2, _, _) = bfs(keys.iter().map(|&k| (k, Pos::new(1, 0))).collect(), true);
            finish = f2;
            path = p2.map(|mut p2| {
                let mut q = Some(*p2.last().unwrap());
                let mut extra = vec![];
                while let Some(x) = q {
                    extra.push(x);
                    q = prev[&x];
                }
                p2.extend_from_slice(&extra[1..]);
                p2
            });
        }
        let path = path.map(|mut p| {
            p.reverse();
            p.remove(0);
            p
        });
        (path, finish, with_blockers)
    }

    /// A small deterministic generator for the randomised comparison.
    struct Lcg(u64);
    impl Lcg {
        fn next(&mut self, n: u64) -> u64 {
            self.0 = self
                .0
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (self.0 >> 33) % n
        }
    }

    #[test]
    fn fast_search_matches_python_transcription() {
        let mut rng = Lcg(7);
        for round in 0..300 {
            let mut w = MiniGrid::new(10, 9);
            w.grid.wall_rect(0, 0, 10, 9);
            for x in 1..9 {
                for y in 1..8 {
                    let p = (x, y);
                    match rng.next(12) {
                        0 | 1 => w.grid.set(Pos::new(x, y), Cell::Wall),
                        2 => {
                            put(&mut w, WorldObj::new(ObjType::Ball, Color::Blue), p);
                        }
                        3 => {
                            let s = [DoorState::Open, DoorState::Closed, DoorState::Locked]
                                [rng.next(3) as usize];
                            put(&mut w, WorldObj::door(Color::Red, s), p);
                        }
                        _ => {}
                    }
                }
            }
            let a = Pos::new(1 + rng.next(8) as i32, 1 + rng.next(7) as i32);
            w.grid.set(a, Cell::Empty);
            w.agent_pos = a;
            w.agent_dir = rng.next(4) as u8;
            let mut p = Planner::new(10, 9);
            for v in p.vis.iter_mut() {
                *v = rng.next(5) != 0;
            }
            p.vis[(a.y * 10 + a.x) as usize] = true;
            for _ in 0..20 {
                let t = Pos::new(rng.next(10) as i32, rng.next(9) as i32);
                let blockers = rng.next(2) == 0;
                let (path, finish, wb) = python_shortest_path(&w, &p.vis, &|q| q == t, blockers);
                let got = p.find_pos(&w, t, blockers);
                match (&path, got) {
                    (None, None) => {}
                    (Some(path), Some(h)) => {
                        assert_eq!(Some(h.finish), finish, "round {round} target {t:?}");
                        assert_eq!(h.len as usize, path.len(), "round {round} target {t:?}");
                        assert_eq!(h.first, path.first().copied(), "round {round} target {t:?}");
                        assert_eq!(h.with_blockers, wb, "round {round} target {t:?}");
                    }
                    _ => panic!("round {round} target {t:?}: python {path:?} fast {got:?}"),
                }
            }
            // Same for "first unseen cell".
            let vis = p.vis.clone();
            let (path, finish, _) =
                python_shortest_path(&w, &vis, &|q| !vis[(q.y * 10 + q.x) as usize], true);
            let got = p.find(&w, true, |v, c| !v[c]);
            assert_eq!(got.map(|h| h.finish), finish, "round {round}");
            assert_eq!(
                got.map(|h| h.len as usize),
                path.map(|p| p.len()),
                "round {round}"
            );
        }
    }

    // Expected values in the tests below were obtained from MiniGrid's bot on the same grids
    // (`bot.vis_mask[:] = True; bot._find_drop_pos(...)`, `bot._breadth_first_search(...)`).

    #[test]
    fn drop_pos_open_room() {
        // Agent in an open room facing east: the cell in front is free all around.
        let w = room((3, 3), 0);
        let mut p = all_visible(&w);
        assert_eq!(p.find_drop_pos(&w, None), Some(Pos::new(4, 3)));
        // Excluding it, the next cell in BFS order, (3, 4), is taken: in its ring the excluded
        // cell is class 2 but has the agent's cell (class 0) beside it, and there are 2 changes.
        assert_eq!(
            p.find_drop_pos(&w, Some(Pos::new(4, 3))),
            Some(Pos::new(3, 4))
        );
    }

    #[test]
    fn drop_pos_avoids_corridors() {
        // Corridor y = 3 from x = 1 to 4 (walls above and below), opening into the room at x >= 5;
        // the agent at (2, 3) facing east.
        let mut w = room((2, 3), 0);
        for x in 1..5 {
            w.grid.set(Pos::new(x, 2), Cell::Wall);
            w.grid.set(Pos::new(x, 4), Cell::Wall);
        }
        let p = all_visible(&w);
        // Inside the corridor the ring changes 4 times; at the mouth (5, 3) too (walls at (4, 2)
        // and (4, 4) around the empty (4, 3)); the dead end (1, 3) and the room are fine.
        assert!(!ring_ok(&w, &p.vis, 8, 8, 3 * 8 + 3, None));
        assert!(!ring_ok(&w, &p.vis, 8, 8, 3 * 8 + 4, None));
        assert!(!ring_ok(&w, &p.vis, 8, 8, 3 * 8 + 5, None));
        assert!(ring_ok(&w, &p.vis, 8, 8, 3 * 8 + 1, None));
        assert!(ring_ok(&w, &p.vis, 8, 8, 3 * 8 + 6, None));
        let mut p = all_visible(&w);
        // BFS order from (2, 3) east: (3, 3), (2, 4), (2, 2), (1, 3), ... so the dead end wins.
        assert_eq!(p.find_drop_pos(&w, None), Some(Pos::new(1, 3)));
        assert_eq!(
            p.find_drop_pos(&w, Some(Pos::new(1, 3))),
            Some(Pos::new(6, 3))
        );
        // A corridor closed at x = 5: its far end (4, 3) is a dead end as well.
        let mut w2 = w.clone();
        for y in 1..7 {
            w2.grid.set(Pos::new(5, y), Cell::Wall);
        }
        let mut p2 = all_visible(&w2);
        assert_eq!(p2.find_drop_pos(&w2, None), Some(Pos::new(1, 3)));
        assert_eq!(
            p2.find_drop_pos(&w2, Some(Pos::new(3, 3))),
            Some(Pos::new(1, 3))
        );
        assert_eq!(
            p2.find_drop_pos(&w2, Some(Pos::new(1, 3))),
            Some(Pos::new(4, 3))
        );
    }

    #[test]
    fn drop_pos_keeps_objects_reachable() {
        // A key at (5, 2), diagonal to the candidate (4, 3), with walls at (4, 2) and (5, 3): in
        // (4, 3)'s ring the key (class 2) has no empty cell beside it, so (4, 3) is rejected.
        let mut w = room((3, 3), 0);
        put(&mut w, WorldObj::new(ObjType::Key, Color::Green), (5, 2));
        w.grid.set(Pos::new(4, 2), Cell::Wall);
        w.grid.set(Pos::new(5, 3), Cell::Wall);
        let mut p = all_visible(&w);
        assert!(!ring_ok(&w, &p.vis, 8, 8, 3 * 8 + 4, None));
        assert_eq!(p.find_drop_pos(&w, None), Some(Pos::new(3, 4)));
        // Unseen cells are class 2 as well: the same key with (4, 2) and (5, 3) empty but unseen.
        let mut w = room((3, 3), 0);
        put(&mut w, WorldObj::new(ObjType::Key, Color::Green), (5, 2));
        let mut p = all_visible(&w);
        assert!(ring_ok(&w, &p.vis, 8, 8, 3 * 8 + 4, None));
        p.vis[2 * 8 + 4] = false;
        p.vis[3 * 8 + 5] = false;
        assert!(!ring_ok(&w, &p.vis, 8, 8, 3 * 8 + 4, None));
        assert_eq!(p.find_drop_pos(&w, None), Some(Pos::new(3, 4)));
    }

    #[test]
    fn drop_pos_through_blockers() {
        // Agent boxed into the corner (1, 1) by two balls: only the blocker search finds room.
        let mut w = room((1, 1), 0);
        put(&mut w, WorldObj::new(ObjType::Ball, Color::Red), (2, 1));
        put(&mut w, WorldObj::new(ObjType::Ball, Color::Blue), (1, 2));
        let mut p = all_visible(&w);
        assert_eq!(p.find_drop_pos(&w, None), Some(Pos::new(3, 1)));
        let h = p.find_pos(&w, Pos::new(3, 1), true).unwrap();
        assert_eq!(
            (h.len, h.first, h.with_blockers),
            (2, Some(Pos::new(2, 1)), true)
        );
    }

    fn env_with(w: MiniGrid, spec: InstrSpec) -> BabyAiEnv {
        BabyAiEnv::start(w, RoomLayout::new(8, 1, 1), spec, None)
    }

    #[test]
    fn goto_visible_ball() {
        let mut w = room((1, 1), 0);
        put(&mut w, WorldObj::new(ObjType::Ball, Color::Red), (4, 3));
        let spec = InstrSpec::GoTo(DescSpec::new(Some(ObjType::Ball), Some(Color::Red), None));
        let mut env = env_with(w, spec);
        let bot = Bot::new(&env);
        assert_eq!(
            bot.stack_summary(&env)[0].to_json().to_string(),
            r#"["GoNextTo",{"desc":["ball","red",null]},null]"#
        );
        let run = solve(&mut env).unwrap();
        assert!(run.success);
        // (1,1) -> east to (3,1)? No: BFS prefers the straight-on neighbour first, so it walks
        // east along y = 1, then turns right (south) and walks to face (4, 3) from (4, 2).
        assert_eq!(
            run.actions,
            [
                Action::Forward,
                Action::Forward,
                Action::Forward,
                Action::Right,
                Action::Forward
            ]
        );
    }

    /// Two 8x8 rooms side by side (15x8, wall x = 7), as `RoomLayout::new(8, 1, 2)`.
    fn two_rooms(agent: (i32, i32), dir: u8) -> MiniGrid {
        let mut w = MiniGrid::new(15, 8);
        w.grid.wall_rect(0, 0, 15, 8);
        w.grid.vert_wall(7, 0, 8);
        w.agent_pos = Pos::new(agent.0, agent.1);
        w.agent_dir = dir;
        w
    }

    /// Runs the demo protocol; returns the actions, the stacks (as JSON) after each replan and
    /// whether the mission succeeded.
    fn run_recorded(w: MiniGrid, spec: InstrSpec) -> (Vec<u8>, Vec<String>, bool) {
        let mut env = BabyAiEnv::start(w, RoomLayout::new(8, 1, 2), spec, Some(128));
        let mut stacks = Vec::new();
        let run = solve_with(&mut env, |e, b, _| {
            let s: Vec<_> = b.stack_summary(e).iter().map(|s| s.to_json()).collect();
            stacks.push(serde_json::Value::Array(s).to_string());
        })
        .unwrap();
        let actions = run.actions.iter().map(|a| a.index()).collect();
        (actions, stacks, run.success)
    }

    fn desc(t: ObjType, c: Color) -> DescSpec {
        DescSpec::new(Some(t), Some(c), None)
    }

    // Expected actions and stacks below come from MiniGrid's bot on the same grids.

    #[test]
    fn locked_door_fetches_the_key_then_unlocks() {
        let mut w = two_rooms((3, 3), 0);
        put(
            &mut w,
            WorldObj::door(Color::Red, DoorState::Locked),
            (7, 3),
        );
        put(&mut w, WorldObj::new(ObjType::Key, Color::Red), (2, 5));
        put(&mut w, WorldObj::new(ObjType::Ball, Color::Blue), (5, 1));
        let (actions, stacks, success) =
            run_recorded(w, InstrSpec::Open(desc(ObjType::Door, Color::Red)));
        assert!(success);
        assert_eq!(actions, [1, 2, 2, 1, 3, 1, 2, 2, 1, 2, 2, 2, 5]);
        assert_eq!(
            stacks[0],
            r#"[["Open",null,null],["GoNextTo",{"obj":["door","red",[7,3]]},"Open"],["Pickup",null,null],["GoNextTo",{"desc":["key","red",null]},null],["Explore",null,null],["GoNextTo",{"pos":[2,3]},"Explore"]]"#
        );
        assert_eq!(stacks[12], r#"[["Open",null,"Unlock"]]"#);
    }

    #[test]
    fn blocker_is_moved_while_carrying() {
        // Put the green ball next to the grey key; a box in the doorway's exit blocks the way.
        let mut w = two_rooms((3, 5), 3);
        put(
            &mut w,
            WorldObj::door(Color::Yellow, DoorState::Open),
            (7, 3),
        );
        put(&mut w, WorldObj::new(ObjType::Ball, Color::Green), (2, 2));
        put(&mut w, WorldObj::new(ObjType::Box, Color::Purple), (8, 3));
        put(&mut w, WorldObj::new(ObjType::Key, Color::Grey), (11, 3));
        let spec = InstrSpec::PutNext {
            mv: desc(ObjType::Ball, Color::Green),
            fixed: desc(ObjType::Key, Color::Grey),
        };
        let (actions, stacks, success) = run_recorded(w, spec);
        assert!(success);
        #[rustfmt::skip]
        let want = [
            2, 2, 2, 0, 3, 0, 0, 2, 2, 2, 1, 2, 0, 2, 1, 1, 2, 4, 1, 1, 2, 3, 1, 1, 2, 1, 2, 0, 2,
            2, 0, 4, 0, 2, 1, 3, 2, 0, 2, 2, 2, 2, 4,
        ];
        assert_eq!(actions, want);
        // Drop the ball at (5, 3), move the box to (4, 3), take the ball back.
        assert_eq!(
            stacks[14],
            r#"[["Drop",null,null],["GoNextTo",{"desc":["key","grey",null]},"PutNext"],["Pickup",null,null],["GoNextTo",{"pos":[5,3]},null],["Drop",null,null],["GoNextTo",{"pos":[4,3]},null],["Pickup",null,null],["GoNextTo",{"pos":[8,3]},null],["Drop",null,null],["GoNextTo",{"pos":[5,3]},null]]"#
        );
        assert_eq!(
            stacks[5],
            r#"[["Drop",null,null],["GoNextTo",{"desc":["key","grey",null]},"PutNext"],["Explore",null,null],["GoNextTo",{"pos":[3,6]},"Explore"]]"#
        );
    }

    #[test]
    fn open_door_is_closed_then_opened() {
        let mut w = two_rooms((5, 3), 0);
        put(&mut w, WorldObj::door(Color::Red, DoorState::Open), (7, 3));
        let (actions, stacks, success) =
            run_recorded(w, InstrSpec::Open(desc(ObjType::Door, Color::Red)));
        assert!(success);
        assert_eq!(actions, [2, 5, 5]);
        assert_eq!(stacks[1], r#"[["Open",null,null],["Close",null,null]]"#);
        assert_eq!(stacks[2], r#"[["Open",null,null]]"#);
    }

    #[test]
    fn standing_in_the_target_doorway_steps_away_first() {
        // The agent stands in the open red door, facing the wall: `_find_obj_pos` gives distance
        // 0 -> 2 for it, GoNextTo steps away to the right (forward is a wall), then turns back.
        let mut w = two_rooms((7, 3), 3);
        put(&mut w, WorldObj::door(Color::Red, DoorState::Open), (7, 3));
        let (actions, _, success) =
            run_recorded(w, InstrSpec::GoTo(desc(ObjType::Door, Color::Red)));
        assert!(success);
        assert_eq!(actions, [1, 2, 1, 1]);
    }

    #[test]
    fn reused_bot_matches_fresh_bots() {
        let mut a = two_rooms((3, 3), 0);
        put(
            &mut a,
            WorldObj::door(Color::Red, DoorState::Locked),
            (7, 3),
        );
        put(&mut a, WorldObj::new(ObjType::Key, Color::Red), (2, 5));
        let a = BabyAiEnv::start(
            a,
            RoomLayout::new(8, 1, 2),
            InstrSpec::Open(desc(ObjType::Door, Color::Red)),
            Some(128),
        );
        let mut b = room((1, 1), 0);
        put(&mut b, WorldObj::new(ObjType::Ball, Color::Red), (4, 3));
        let b = env_with(b, InstrSpec::GoTo(desc(ObjType::Ball, Color::Red)));
        let mut bot = Bot::new(&b);
        for env in [&a, &b, &a, &a, &b] {
            let fresh = solve(&mut env.clone()).unwrap();
            let reused = solve_with_bot(&mut bot, &mut env.clone(), |_, _, _| {}).unwrap();
            assert_eq!(fresh.actions, reused.actions);
            assert!(reused.success);
        }
    }

    #[test]
    fn summary_json_round_trip() {
        let cases = [
            r#"["GoNextTo",{"desc":["key","yellow",null]},"PutNext"]"#,
            r#"["GoNextTo",{"obj":["door","red",[7,3]]},"Open"]"#,
            r#"["GoNextTo",{"pos":[2,5]},"Explore"]"#,
            r#"["Open",null,"KeepKey"]"#,
            r#"["Drop",null,null]"#,
        ];
        for c in cases {
            let v: serde_json::Value = serde_json::from_str(c).unwrap();
            let s = SubgoalSummary::from_json(&v).unwrap();
            assert_eq!(s.to_json(), v);
        }
        assert!(SubgoalSummary::from_json(&serde_json::json!(["Fly", null, null])).is_err());
    }
}
