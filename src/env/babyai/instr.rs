//! The Baby language (`envs/babyai/core/verifier.py`): object descriptions, instruction trees, their
//! mission strings (word for word as MiniGrid writes them) and the verifiers that decide success.
//!
//! An instruction is built from an [`InstrSpec`] (what the generator or a snapshot says) into an
//! [`Instr`]: a tree whose leaves refer to [`ObjDesc`]s by index, because the expert bot keeps
//! references to the same descriptions the verifier updates (MiniGrid shares the Python objects).

use super::layout::RoomLayout;
use crate::env::grid::{Action, Cell, Color, MiniGrid, ObjId, ObjType, Pos, DIR_TO_VEC};
use std::fmt;
use std::str::FromStr;

/// `LOC_NAMES = [left, right, front, behind]`, relative to the agent's start pose.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Loc {
    Left,
    Right,
    Front,
    Behind,
}

impl Loc {
    /// In `LOC_NAMES` order (the generators draw from it).
    pub const ALL: [Loc; 4] = [Loc::Left, Loc::Right, Loc::Front, Loc::Behind];

    pub fn name(self) -> &'static str {
        match self {
            Loc::Left => "left",
            Loc::Right => "right",
            Loc::Front => "front",
            Loc::Behind => "behind",
        }
    }
}

impl Loc {
    /// Whether offset `v` (object minus agent position) lies in this half-plane for an agent
    /// heading `d1`: left/right against the right vector `(-d1.y, d1.x)`, front/behind against `d1`.
    pub fn contains(self, v: Pos, d1: Pos) -> bool {
        let d2 = Pos::new(-d1.y, d1.x);
        match self {
            Loc::Left => v.dot(d2) < 0,
            Loc::Right => v.dot(d2) > 0,
            Loc::Front => v.dot(d1) > 0,
            Loc::Behind => v.dot(d1) < 0,
        }
    }
}

impl FromStr for Loc {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Loc::ALL
            .iter()
            .copied()
            .find(|l| l.name() == s)
            .ok_or_else(|| {
                format!("unknown location '{s}' (expected one of: left, right, front, behind)")
            })
    }
}

/// `OBJ_TYPES = [box, ball, key, door]`.
pub const OBJ_TYPES: [ObjType; 4] = [ObjType::Box, ObjType::Ball, ObjType::Key, ObjType::Door];
/// `OBJ_TYPES_NOT_DOOR = [box, ball, key]`.
pub const OBJ_TYPES_NOT_DOOR: [ObjType; 3] = [ObjType::Box, ObjType::Ball, ObjType::Key];

/// What an object description says: type, colour and location (each optional).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct DescSpec {
    pub typ: Option<ObjType>,
    pub color: Option<Color>,
    pub loc: Option<Loc>,
}

impl DescSpec {
    pub fn new(typ: Option<ObjType>, color: Option<Color>, loc: Option<Loc>) -> DescSpec {
        DescSpec { typ, color, loc }
    }
}

/// `ObjDesc`: a description and the objects it matched.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ObjDesc {
    pub spec: DescSpec,
    /// Matching objects, in MiniGrid scan order (x outer, y inner), fixed at reset.
    pub obj_set: Vec<ObjId>,
    /// Positions of the tracked objects currently in the grid, in scan order. Refreshed after drops,
    /// so it may be shorter than, and misaligned with, `obj_set` (the bot relies on that).
    pub obj_poss: Vec<Pos>,
}

impl ObjDesc {
    pub fn new(spec: DescSpec) -> ObjDesc {
        ObjDesc {
            spec,
            obj_set: Vec::new(),
            obj_poss: Vec::new(),
        }
    }

    /// `find_matching_objs`. With `use_location` the set is rebuilt (location words relative to the
    /// agent's current pose and room); without it only the positions of the tracked objects are.
    pub fn find_matching_objs(&mut self, w: &MiniGrid, layout: &RoomLayout, use_location: bool) {
        if use_location {
            self.obj_set.clear();
        }
        self.obj_poss.clear();
        let agent_room = layout.room_from_pos(w.agent_pos);
        let d1 = {
            let (x, y) = DIR_TO_VEC[(w.agent_dir & 3) as usize];
            Pos::new(x, y)
        };
        for i in 0..w.grid.width {
            for j in 0..w.grid.height {
                let p = Pos::new(i, j);
                // Walls are not tracked objects here; `matching_walls` lists those MiniGrid's
                // matcher finds (for the article and the recorded matches).
                let Cell::Obj(id) = w.grid.get(p) else {
                    continue;
                };
                if !use_location {
                    if self.obj_set.contains(&id) {
                        self.obj_poss.push(p);
                    }
                    continue;
                }
                let obj = w.obj(id);
                if self.spec.typ.is_some_and(|t| t != obj.kind) {
                    continue;
                }
                if self.spec.color.is_some_and(|c| c != obj.color) {
                    continue;
                }
                if let Some(loc) = self.spec.loc {
                    if !layout.pos_inside(agent_room, p) {
                        continue;
                    }
                    if !loc.contains(p - w.agent_pos, d1) {
                        continue;
                    }
                }
                self.obj_set.push(id);
                self.obj_poss.push(p);
            }
        }
    }

    /// `ObjDesc.surface`: resolves the description, then "the/a [colour] type [location]". The
    /// article counts the walls MiniGrid's matcher also finds (see [`ObjDesc::matching_walls`]).
    pub fn surface(&mut self, w: &MiniGrid, layout: &RoomLayout) -> String {
        self.find_matching_objs(w, layout, true);
        let n = self.obj_set.len() + self.matching_walls(w, layout).len();
        let article = if n > 1 { "a " } else { "the " };
        format!("{article}{}", describe(&self.spec))
    }

    /// The walls `find_matching_objs` adds to `obj_set` (and their cells to `obj_poss`) in
    /// MiniGrid, where walls are grey objects: a description with no type and a grey (or no)
    /// colour matches each wall (with a location word, those inside the start room on that side),
    /// in scan order. Only PickupDist's colour-only descriptions are like that ("pick up a grey
    /// object"). We track no walls: they can be neither picked up nor put anywhere, so only the
    /// mission's article and the recorded `matches` depend on them.
    pub fn matching_walls(&self, w: &MiniGrid, layout: &RoomLayout) -> Vec<Pos> {
        let mut out = Vec::new();
        if self.spec.typ.is_some() || self.spec.color.is_some_and(|c| c != Color::Grey) {
            return out;
        }
        let agent_room = layout.room_from_pos(w.agent_pos);
        let (x, y) = DIR_TO_VEC[(w.agent_dir & 3) as usize];
        let d1 = Pos::new(x, y);
        for i in 0..w.grid.width {
            for j in 0..w.grid.height {
                let p = Pos::new(i, j);
                if w.grid.get(p) != Cell::Wall {
                    continue;
                }
                if let Some(loc) = self.spec.loc {
                    if !layout.pos_inside(agent_room, p) || !loc.contains(p - w.agent_pos, d1) {
                        continue;
                    }
                }
                out.push(p);
            }
        }
        out
    }

    /// What MiniGrid's `obj_poss` holds right after `reset_verifier`, as `(cell, type, colour)`
    /// in scan order: the tracked objects' cells merged with [`ObjDesc::matching_walls`]. Only
    /// meaningful on the start state (later, drops re-scan `obj_poss` apart from `obj_set`).
    pub fn start_matches(&self, w: &MiniGrid, layout: &RoomLayout) -> Vec<(Pos, ObjType, Color)> {
        let mut out: Vec<(Pos, ObjType, Color)> = self
            .obj_poss
            .iter()
            .zip(&self.obj_set)
            .map(|(&p, &id)| (p, w.obj(id).kind, w.obj(id).color))
            .collect();
        let walls = self.matching_walls(w, layout);
        if !walls.is_empty() {
            out.extend(walls.into_iter().map(|p| (p, ObjType::Wall, Color::Grey)));
            out.sort_by_key(|&(p, _, _)| (p.x, p.y));
        }
        out
    }
}

/// The description without its article: "[colour ]type[ location phrase]".
pub fn describe(spec: &DescSpec) -> String {
    let mut s = spec.typ.map_or("object", |t| t.name()).to_string();
    if let Some(c) = spec.color {
        s = format!("{} {s}", c.name());
    }
    match spec.loc {
        Some(Loc::Front) => s.push_str(" in front of you"),
        Some(Loc::Behind) => s.push_str(" behind you"),
        Some(l) => {
            s.push_str(" on your ");
            s.push_str(l.name());
        }
        None => {}
    }
    s
}

/// The instruction kinds of the Baby language, as a generator or a snapshot states them.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum InstrSpec {
    GoTo(DescSpec),
    Open(DescSpec),
    Pickup(DescSpec),
    PutNext {
        mv: DescSpec,
        fixed: DescSpec,
    },
    /// "A, then B".
    Before(Box<InstrSpec>, Box<InstrSpec>),
    /// "A after you B" (B first).
    After(Box<InstrSpec>, Box<InstrSpec>),
    /// "A and B" (children are actions).
    And(Box<InstrSpec>, Box<InstrSpec>),
}

impl InstrSpec {
    /// `num_navs_needed`: PutNext counts 2, other actions 1, sequences the sum.
    pub fn num_navs(&self) -> u32 {
        match self {
            InstrSpec::PutNext { .. } => 2,
            InstrSpec::GoTo(_) | InstrSpec::Open(_) | InstrSpec::Pickup(_) => 1,
            InstrSpec::Before(a, b) | InstrSpec::After(a, b) | InstrSpec::And(a, b) => {
                a.num_navs() + b.num_navs()
            }
        }
    }

    /// Number of action (leaf) instructions.
    pub fn num_leaves(&self) -> u32 {
        match self {
            InstrSpec::Before(a, b) | InstrSpec::After(a, b) | InstrSpec::And(a, b) => {
                a.num_leaves() + b.num_leaves()
            }
            _ => 1,
        }
    }

    /// Checks MiniGrid's constructor assertions: Open takes a door, Pickup/PutNext move no door,
    /// And joins two actions, Before/After join actions or Ands.
    pub fn check(&self) -> Result<(), String> {
        let is_action = |s: &InstrSpec| {
            !matches!(
                s,
                InstrSpec::Before(..) | InstrSpec::After(..) | InstrSpec::And(..)
            )
        };
        match self {
            InstrSpec::GoTo(_) => Ok(()),
            InstrSpec::Open(d) if d.typ != Some(ObjType::Door) => {
                Err("'open' needs a door description".into())
            }
            InstrSpec::Open(_) => Ok(()),
            InstrSpec::Pickup(d) if d.typ == Some(ObjType::Door) => {
                Err("'pick up' cannot take a door".into())
            }
            InstrSpec::Pickup(_) => Ok(()),
            InstrSpec::PutNext { mv, .. } if mv.typ == Some(ObjType::Door) => {
                Err("'put' cannot move a door".into())
            }
            InstrSpec::PutNext { .. } => Ok(()),
            InstrSpec::And(a, b) => {
                if !is_action(a) || !is_action(b) {
                    return Err("'and' joins two action instructions".into());
                }
                Ok(())
            }
            InstrSpec::Before(a, b) | InstrSpec::After(a, b) => {
                for c in [a, b] {
                    if !is_action(c) && !matches!(**c, InstrSpec::And(..)) {
                        return Err("'then'/'after you' join actions or 'and' instructions".into());
                    }
                    c.check()?;
                }
                Ok(())
            }
        }
    }
}

/// Index of a description in [`Instr::descs`].
pub type DescId = usize;

/// A leaf (action) instruction.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum LeafKind {
    GoTo(DescId),
    Open(DescId),
    Pickup(DescId),
    PutNext { mv: DescId, fixed: DescId },
}

#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Leaf {
    pub kind: LeafKind,
    /// `preCarrying` (Pickup and PutNext): what was carried when this leaf was last verified.
    pub pre_carrying: Option<ObjId>,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SeqKind {
    Before,
    After,
    And,
}

/// A verifier's answer; `NotRun` is MiniGrid's initial `False` of `a_done`/`b_done`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Status {
    NotRun,
    Continue,
    Success,
    Failure,
}

impl Status {
    pub fn name(self) -> &'static str {
        match self {
            Status::NotRun => "false",
            Status::Continue => "continue",
            Status::Success => "success",
            Status::Failure => "failure",
        }
    }
}

#[derive(Clone, Debug, PartialEq, Eq)]
pub struct SeqNode {
    pub kind: SeqKind,
    pub a: Node,
    pub b: Node,
    pub a_done: Status,
    pub b_done: Status,
}

#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Node {
    Leaf(Leaf),
    Seq(Box<SeqNode>),
}

/// An instruction tree with its descriptions and verifier state.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Instr {
    pub spec: InstrSpec,
    /// Descriptions in pre-order (subtree a before b; PutNext's move before fixed).
    pub descs: Vec<ObjDesc>,
    pub root: Node,
}

impl Instr {
    pub fn new(spec: InstrSpec) -> Instr {
        let mut descs = Vec::new();
        let root = build(&spec, &mut descs);
        Instr { spec, descs, root }
    }

    /// `Instr.surface`: the mission string; resolves every description against the current state.
    pub fn surface(&mut self, w: &MiniGrid, layout: &RoomLayout) -> String {
        surface_node(&self.root, &mut self.descs, w, layout)
    }

    /// `reset_verifier`: resolves every description (with locations) and clears verifier state.
    pub fn reset_verifier(&mut self, w: &MiniGrid, layout: &RoomLayout) {
        for d in &mut self.descs {
            d.find_matching_objs(w, layout, true);
        }
        reset_node(&mut self.root);
    }

    /// `update_objs_poss`: after a drop, re-scan the positions of the tracked objects.
    pub fn update_objs_poss(&mut self, w: &MiniGrid, layout: &RoomLayout) {
        for d in &mut self.descs {
            d.find_matching_objs(w, layout, false);
        }
    }

    /// `instrs.verify(action)`, after the environment step.
    pub fn verify(&mut self, w: &MiniGrid, action: Action) -> Status {
        verify_node(&mut self.root, &self.descs, w, action)
    }

    /// `num_navs_needed`.
    pub fn num_navs(&self) -> u32 {
        self.spec.num_navs()
    }

    /// The leaves in execution-independent pre-order.
    pub fn leaves(&self) -> Vec<&Leaf> {
        let mut out = Vec::new();
        collect_leaves(&self.root, &mut out);
        out
    }

    /// Pre-order `[a_done, b_done]` of every sequence node (root, subtree a, subtree b).
    pub fn seq_status(&self) -> Vec<[Status; 2]> {
        let mut out = Vec::new();
        seq_status_node(&self.root, &mut out);
        out
    }

    /// `RoomGridLevel.validate_instrs`: rejects PutNext whose objects overlap or are already next to
    /// each other, and (with `unblocking`) any key description whose colour opens a locked door.
    /// Resolves PutNext descriptions as a side effect, as MiniGrid does.
    pub fn validate(
        &mut self,
        w: &MiniGrid,
        layout: &RoomLayout,
        locked_door_colors: Option<&[Color]>,
    ) -> Result<(), &'static str> {
        validate_node(&self.root, &mut self.descs, w, layout, locked_door_colors)
    }
}

fn build(spec: &InstrSpec, descs: &mut Vec<ObjDesc>) -> Node {
    let add = |d: &DescSpec, descs: &mut Vec<ObjDesc>| {
        descs.push(ObjDesc::new(*d));
        descs.len() - 1
    };
    let leaf = |kind| {
        Node::Leaf(Leaf {
            kind,
            pre_carrying: None,
        })
    };
    let seq = |kind, a, b| {
        Node::Seq(Box::new(SeqNode {
            kind,
            a,
            b,
            a_done: Status::NotRun,
            b_done: Status::NotRun,
        }))
    };
    match spec {
        InstrSpec::GoTo(d) => leaf(LeafKind::GoTo(add(d, descs))),
        InstrSpec::Open(d) => leaf(LeafKind::Open(add(d, descs))),
        InstrSpec::Pickup(d) => leaf(LeafKind::Pickup(add(d, descs))),
        InstrSpec::PutNext { mv, fixed } => {
            let mv = add(mv, descs);
            let fixed = add(fixed, descs);
            leaf(LeafKind::PutNext { mv, fixed })
        }
        InstrSpec::Before(a, b) => {
            let a = build(a, descs);
            seq(SeqKind::Before, a, build(b, descs))
        }
        InstrSpec::After(a, b) => {
            let a = build(a, descs);
            seq(SeqKind::After, a, build(b, descs))
        }
        InstrSpec::And(a, b) => {
            let a = build(a, descs);
            seq(SeqKind::And, a, build(b, descs))
        }
    }
}

fn surface_node(node: &Node, descs: &mut [ObjDesc], w: &MiniGrid, layout: &RoomLayout) -> String {
    match node {
        Node::Leaf(l) => match l.kind {
            LeafKind::GoTo(d) => format!("go to {}", descs[d].surface(w, layout)),
            LeafKind::Open(d) => format!("open {}", descs[d].surface(w, layout)),
            LeafKind::Pickup(d) => format!("pick up {}", descs[d].surface(w, layout)),
            LeafKind::PutNext { mv, fixed } => {
                let m = descs[mv].surface(w, layout);
                let f = descs[fixed].surface(w, layout);
                format!("put {m} next to {f}")
            }
        },
        Node::Seq(s) => {
            let a = surface_node(&s.a, descs, w, layout);
            let b = surface_node(&s.b, descs, w, layout);
            let sep = match s.kind {
                SeqKind::Before => ", then ",
                SeqKind::After => " after you ",
                SeqKind::And => " and ",
            };
            format!("{a}{sep}{b}")
        }
    }
}

fn reset_node(node: &mut Node) {
    match node {
        Node::Leaf(l) => l.pre_carrying = None,
        Node::Seq(s) => {
            reset_node(&mut s.a);
            reset_node(&mut s.b);
            s.a_done = Status::NotRun;
            s.b_done = Status::NotRun;
        }
    }
}

fn collect_leaves<'a>(node: &'a Node, out: &mut Vec<&'a Leaf>) {
    match node {
        Node::Leaf(l) => out.push(l),
        Node::Seq(s) => {
            collect_leaves(&s.a, out);
            collect_leaves(&s.b, out);
        }
    }
}

fn seq_status_node(node: &Node, out: &mut Vec<[Status; 2]>) {
    if let Node::Seq(s) = node {
        out.push([s.a_done, s.b_done]);
        seq_status_node(&s.a, out);
        seq_status_node(&s.b, out);
    }
}

fn verify_leaf(l: &mut Leaf, descs: &[ObjDesc], w: &MiniGrid, action: Action) -> Status {
    match l.kind {
        // Success on any action that leaves the agent facing a tracked position.
        LeafKind::GoTo(d) => {
            let front = w.front_pos();
            if descs[d].obj_poss.contains(&front) {
                Status::Success
            } else {
                Status::Continue
            }
        }
        LeafKind::Open(d) => {
            if action != Action::Toggle {
                return Status::Continue;
            }
            if let Cell::Obj(id) = w.grid.get(w.front_pos()) {
                if descs[d].obj_set.contains(&id) && w.obj(id).is_open {
                    return Status::Success;
                }
            }
            Status::Continue
        }
        LeafKind::Pickup(d) => {
            let pre = l.pre_carrying;
            l.pre_carrying = w.carrying;
            if action != Action::Pickup {
                return Status::Continue;
            }
            if pre.is_none() {
                if let Some(c) = w.carrying {
                    if descs[d].obj_set.contains(&c) {
                        return Status::Success;
                    }
                }
            }
            l.pre_carrying = w.carrying;
            Status::Continue
        }
        LeafKind::PutNext { mv, fixed } => {
            let pre = l.pre_carrying;
            l.pre_carrying = w.carrying;
            if action != Action::Drop {
                return Status::Continue;
            }
            for &a in &descs[mv].obj_set {
                if pre != Some(a) {
                    continue;
                }
                let pa = w.obj(a).cur_pos;
                if descs[fixed]
                    .obj_poss
                    .iter()
                    .any(|&pb| pa.manhattan(pb) == 1)
                {
                    return Status::Success;
                }
            }
            Status::Continue
        }
    }
}

fn verify_node(node: &mut Node, descs: &[ObjDesc], w: &MiniGrid, action: Action) -> Status {
    let s = match node {
        Node::Leaf(l) => return verify_leaf(l, descs, w, action),
        Node::Seq(s) => s,
    };
    match s.kind {
        // Before/After: when the first part succeeds, the second is checked on the same step
        // (MiniGrid calls `self.verify(action)` again).
        SeqKind::Before => {
            if s.a_done != Status::Success {
                s.a_done = verify_node(&mut s.a, descs, w, action);
                match s.a_done {
                    Status::Failure => return Status::Failure,
                    Status::Success => {}
                    _ => return Status::Continue,
                }
            }
            s.b_done = verify_node(&mut s.b, descs, w, action);
            match s.b_done {
                Status::Failure | Status::Success => s.b_done,
                _ => Status::Continue,
            }
        }
        SeqKind::After => {
            if s.b_done != Status::Success {
                s.b_done = verify_node(&mut s.b, descs, w, action);
                match s.b_done {
                    Status::Failure => return Status::Failure,
                    Status::Success => {}
                    _ => return Status::Continue,
                }
            }
            s.a_done = verify_node(&mut s.a, descs, w, action);
            match s.a_done {
                Status::Failure | Status::Success => s.a_done,
                _ => Status::Continue,
            }
        }
        SeqKind::And => {
            if s.a_done != Status::Success {
                s.a_done = verify_node(&mut s.a, descs, w, action);
            }
            if s.b_done != Status::Success {
                s.b_done = verify_node(&mut s.b, descs, w, action);
            }
            if s.a_done == Status::Success && s.b_done == Status::Success {
                Status::Success
            } else {
                Status::Continue
            }
        }
    }
}

fn validate_node(
    node: &Node,
    descs: &mut [ObjDesc],
    w: &MiniGrid,
    layout: &RoomLayout,
    locked: Option<&[Color]>,
) -> Result<(), &'static str> {
    match node {
        Node::Leaf(l) => {
            if let LeafKind::PutNext { mv, fixed } = l.kind {
                descs[mv].find_matching_objs(w, layout, true);
                descs[fixed].find_matching_objs(w, layout, true);
                let (m, f) = (&descs[mv], &descs[fixed]);
                if m.obj_set.iter().any(|o| f.obj_set.contains(o)) {
                    return Err("there are objects that match both lhs and rhs of PutNext");
                }
                let next = m.obj_set.iter().any(|&a| {
                    let pa = w.obj(a).cur_pos;
                    f.obj_poss.iter().any(|&pb| pa.manhattan(pb) == 1)
                });
                if next {
                    return Err("objs already next to each other");
                }
                if m.obj_set.len() == 1 && f.obj_set.len() == 1 && m.obj_set[0] == f.obj_set[0] {
                    return Err("cannot move an object next to itself");
                }
            }
            if let Some(colors) = locked {
                let ids: Vec<DescId> = match l.kind {
                    LeafKind::GoTo(d) | LeafKind::Open(d) | LeafKind::Pickup(d) => vec![d],
                    LeafKind::PutNext { mv, fixed } => vec![mv, fixed],
                };
                for d in ids {
                    let s = descs[d].spec;
                    if s.typ == Some(ObjType::Key) && s.color.is_some_and(|c| colors.contains(&c)) {
                        return Err(
                            "cannot do anything with/to a key that can be used to open a door",
                        );
                    }
                }
            }
            Ok(())
        }
        Node::Seq(s) => {
            validate_node(&s.a, descs, w, layout, locked)?;
            validate_node(&s.b, descs, w, layout, locked)
        }
    }
}

impl fmt::Display for InstrSpec {
    /// A mission-like rendering without articles resolved (for logs).
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            InstrSpec::GoTo(d) => write!(f, "go to {}", describe(d)),
            InstrSpec::Open(d) => write!(f, "open {}", describe(d)),
            InstrSpec::Pickup(d) => write!(f, "pick up {}", describe(d)),
            InstrSpec::PutNext { mv, fixed } => {
                write!(f, "put {} next to {}", describe(mv), describe(fixed))
            }
            InstrSpec::Before(a, b) => write!(f, "{a}, then {b}"),
            InstrSpec::After(a, b) => write!(f, "{a} after you {b}"),
            InstrSpec::And(a, b) => write!(f, "{a} and {b}"),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::babyai::env::BabyAiEnv;
    use crate::env::grid::WorldObj;

    /// One 8x8 room, the agent at (3, 3) facing right, a red ball at (5, 3), two blue keys.
    fn world() -> (MiniGrid, RoomLayout) {
        let layout = RoomLayout::new(8, 1, 1);
        let mut w = MiniGrid::new(8, 8);
        w.grid.wall_rect(0, 0, 8, 8);
        w.agent_pos = Pos::new(3, 3);
        w.agent_dir = 0;
        for (t, c, p) in [
            (ObjType::Ball, Color::Red, Pos::new(5, 3)),
            (ObjType::Key, Color::Blue, Pos::new(1, 1)),
            (ObjType::Key, Color::Blue, Pos::new(6, 6)),
        ] {
            let id = w.new_obj(WorldObj::new(t, c));
            w.put_obj(id, p);
        }
        (w, layout)
    }

    fn d(t: ObjType, c: Option<Color>, l: Option<Loc>) -> DescSpec {
        DescSpec::new(Some(t), c, l)
    }

    #[test]
    fn surfaces_use_articles_by_match_count_and_location_phrases() {
        let (w, layout) = world();
        let spec = InstrSpec::Before(
            Box::new(InstrSpec::GoTo(d(ObjType::Ball, Some(Color::Red), None))),
            Box::new(InstrSpec::And(
                Box::new(InstrSpec::Pickup(d(ObjType::Key, Some(Color::Blue), None))),
                Box::new(InstrSpec::Pickup(d(ObjType::Key, None, Some(Loc::Right)))),
            )),
        );
        let env = BabyAiEnv::start(w, layout, spec, None);
        assert_eq!(
            env.mission,
            "go to the red ball, then pick up a blue key and pick up the key on your right"
        );
        // Right of an agent facing +x is +y: only the key at (6, 6).
        assert_eq!(env.instr.descs[2].obj_poss, vec![Pos::new(6, 6)]);
        assert_eq!(env.world.max_steps, 3 * 64);
    }

    #[test]
    fn goto_succeeds_on_any_action_facing_the_target() {
        let (w, layout) = world();
        let spec = InstrSpec::GoTo(d(ObjType::Ball, Some(Color::Red), None));
        let mut env = BabyAiEnv::start(w, layout, spec, None);
        assert_eq!(env.step(Action::Forward).status, Status::Success);
        assert_eq!(env.world.step_count, 1);
        assert_eq!(env.step(Action::Done).reward, 1.0 - 0.9 * (2.0 / 64.0));
    }

    #[test]
    fn before_checks_the_second_part_on_the_same_step() {
        let (w, layout) = world();
        // Both parts are satisfied by facing the ball: one step completes the sequence.
        let g = InstrSpec::GoTo(d(ObjType::Ball, Some(Color::Red), None));
        let spec = InstrSpec::Before(Box::new(g.clone()), Box::new(g));
        let mut env = BabyAiEnv::start(w, layout, spec, None);
        let r = env.step(Action::Forward);
        assert!(r.terminated && r.reward > 0.0);
    }

    #[test]
    fn after_does_the_second_part_first() {
        let (w, layout) = world();
        let a = InstrSpec::GoTo(d(ObjType::Ball, Some(Color::Red), None));
        let b = InstrSpec::Pickup(d(ObjType::Ball, Some(Color::Red), None));
        let spec = InstrSpec::After(Box::new(a), Box::new(b));
        let mut env = BabyAiEnv::start(w, layout, spec, None);
        assert_eq!(
            env.mission,
            "go to the red ball after you pick up the red ball"
        );
        // Facing the ball does not count: the pickup must come first.
        assert_eq!(env.step(Action::Forward).status, Status::Continue);
        assert_eq!(
            env.instr.seq_status(),
            vec![[Status::NotRun, Status::Continue]]
        );
        // After the pickup, the ball's old position still counts for GoTo (obj_poss is only
        // refreshed after drops), so the same step completes the sequence.
        let r = env.step(Action::Pickup);
        assert_eq!(r.status, Status::Success);
    }

    #[test]
    fn putnext_needs_a_drop_next_to_a_fixed_object() {
        let (w, layout) = world();
        let spec = InstrSpec::PutNext {
            mv: d(ObjType::Ball, Some(Color::Red), None),
            fixed: d(ObjType::Key, None, Some(Loc::Right)),
        };
        let mut env = BabyAiEnv::start(w, layout, spec, None);
        assert_eq!(env.world.max_steps, 128);
        env.step(Action::Forward);
        env.step(Action::Pickup);
        assert!(env.world.carrying.is_some());
        // Walk to (5, 5) facing down so that the drop lands at (5, 6), next to the key at (6, 6).
        for a in [
            Action::Forward,
            Action::Right,
            Action::Forward,
            Action::Forward,
        ] {
            assert_eq!(env.step(a).status, Status::Continue);
        }
        assert_eq!(env.world.agent_pos, Pos::new(5, 5));
        assert_eq!(env.step(Action::Drop).status, Status::Success);
    }

    #[test]
    fn validation_rejects_keys_that_open_locked_doors() {
        let (w, layout) = world();
        let mut i = Instr::new(InstrSpec::GoTo(d(ObjType::Key, Some(Color::Blue), None)));
        assert!(i.validate(&w, &layout, Some(&[Color::Blue])).is_err());
        assert!(i.validate(&w, &layout, Some(&[Color::Red])).is_ok());
        assert!(i.validate(&w, &layout, None).is_ok());
    }

    #[test]
    fn spec_checks_refuse_malformed_trees() {
        let door = d(ObjType::Door, None, None);
        assert!(InstrSpec::Pickup(door).check().is_err());
        assert!(InstrSpec::Open(d(ObjType::Ball, None, None))
            .check()
            .is_err());
        let g = InstrSpec::GoTo(door);
        let seq = InstrSpec::Before(Box::new(g.clone()), Box::new(g.clone()));
        assert!(InstrSpec::And(Box::new(seq.clone()), Box::new(g))
            .check()
            .is_err());
        assert!(seq.check().is_ok());
    }
}
