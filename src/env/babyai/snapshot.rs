//! Level snapshot records (`shared/babyai-snapshot.md`): JSON Lines, plain or gzip, holding a level's
//! start state, its instruction and optionally what MiniGrid's bot did from there. Reading validates
//! every field and reports `FILE:LINE: what is wrong`; [`Record::build`] rebuilds the start state.

use super::env::BabyAiEnv;
use super::instr::{DescSpec, InstrSpec, Loc, ObjDesc};
use super::layout::RoomLayout;
use crate::env::grid::{Cell, Color, DoorState, MiniGrid, ObjType, Pos, WorldObj};
use serde::{Deserialize, Serialize};
use std::io::{BufRead, BufReader, Write};
use std::path::{Path, PathBuf};

/// An error in a snapshot file, with the file and (1-based) line.
#[derive(Debug, thiserror::Error)]
pub enum SnapshotError {
    #[error("{path}: cannot read: {err}")]
    Io { path: PathBuf, err: std::io::Error },
    #[error("{path}:{line}: {msg}")]
    Invalid {
        path: PathBuf,
        line: usize,
        msg: String,
    },
}

/// A cell encoding triple `[type, colour, state]`.
pub type Enc = [u8; 3];

/// An object description as recorded (with what it matched at the start).
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct DescRec {
    #[serde(rename = "type")]
    pub typ: Option<String>,
    pub color: Option<String>,
    pub loc: Option<String>,
    #[serde(default)]
    pub surface: Option<String>,
    #[serde(default)]
    pub matches: Option<Vec<[i32; 2]>>,
    #[serde(default)]
    pub match_objs: Option<Vec<(String, String)>>,
}

/// An instruction node.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(tag = "kind", rename_all = "lowercase")]
pub enum InstrRec {
    Goto {
        desc: DescRec,
    },
    Open {
        desc: DescRec,
    },
    Pickup {
        desc: DescRec,
    },
    Putnext {
        #[serde(rename = "move")]
        mv: DescRec,
        fixed: DescRec,
    },
    Before {
        a: Box<InstrRec>,
        b: Box<InstrRec>,
    },
    After {
        a: Box<InstrRec>,
        b: Box<InstrRec>,
    },
    And {
        a: Box<InstrRec>,
        b: Box<InstrRec>,
    },
}

/// A carried object.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct CarryRec {
    #[serde(rename = "type")]
    pub typ: String,
    pub color: String,
    #[serde(default)]
    pub enc: Option<Enc>,
}

/// A non-empty cell of the start state (detailed records).
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct CellRec {
    pub x: i32,
    pub y: i32,
    #[serde(rename = "type")]
    pub typ: String,
    pub color: String,
    pub state: Option<String>,
    pub enc: Enc,
}

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct ObsRec {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub image: Option<Vec<Vec<Enc>>>,
    pub direction: u8,
    pub mission: String,
}

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct InitRec {
    pub agent_pos: [i32; 2],
    pub agent_dir: u8,
    pub carrying: Option<CarryRec>,
    /// `[x][y][3]`.
    pub grid_enc: Vec<Vec<Enc>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cells: Option<Vec<CellRec>>,
    pub obs: ObsRec,
}

/// The state after one `env.step` (detailed records).
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct StepRec {
    pub t: u32,
    pub action: u8,
    pub reward: f64,
    pub terminated: bool,
    pub truncated: bool,
    pub agent_pos: [i32; 2],
    pub agent_dir: u8,
    pub carrying: Option<CarryRec>,
    pub direction: u8,
    pub image: Vec<Vec<Enc>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub grid_diff: Option<Vec<[i32; 5]>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub seq_status: Option<serde_json::Value>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub bot_stack: Option<serde_json::Value>,
}

/// The state after the last step (compact records).
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct FinalRec {
    pub t: u32,
    pub reward: f64,
    pub terminated: bool,
    pub truncated: bool,
    pub agent_pos: [i32; 2],
    pub agent_dir: u8,
    pub carrying: Option<CarryRec>,
}

/// One snapshot record (detailed when `steps` is present, compact otherwise).
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct Record {
    pub level: String,
    pub seed: u64,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub subset: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub env_class: Option<String>,
    pub width: i32,
    pub height: i32,
    pub room_size: i32,
    pub num_rows: i32,
    pub num_cols: i32,
    pub agent_view_size: i32,
    pub max_steps: u32,
    pub mission: String,
    #[serde(default)]
    pub rejected_during_generation: Option<u32>,
    pub instr: InstrRec,
    pub num_subgoal_instrs: u32,
    pub init: InitRec,
    pub actions: Vec<u8>,
    pub num_steps: usize,
    pub outcome: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub bot_exception_message: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub steps: Option<Vec<StepRec>>,
    #[serde(default, rename = "final", skip_serializing_if = "Option::is_none")]
    pub final_state: Option<FinalRec>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rewards_nonzero: Option<Vec<(u32, f64)>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub obs_images_sha256: Option<String>,
}

/// A record with where it came from.
#[derive(Clone, Debug)]
pub struct Located {
    pub path: PathBuf,
    pub line: usize,
    pub record: Record,
}

fn is_gzip(path: &Path, head: &[u8]) -> bool {
    head.starts_with(&[0x1f, 0x8b]) || path.extension().is_some_and(|e| e == "gz")
}

/// Reads every record of a `.jsonl` or `.jsonl.gz` file (gzip is detected by its magic bytes).
/// Blank lines are skipped. The first malformed line (bad JSON, missing field, truncated gzip,
/// a line longer than [`crate::limits::MAX_LINE_BYTES`]) is an error naming the file and line.
/// The file is decompressed and parsed one line at a time, so a bad line is refused before
/// anything after it is read, and no line costs more memory than the limit.
pub fn read_records(path: &Path) -> Result<Vec<Located>, SnapshotError> {
    use crate::limits::{BoundedLines, LineErrorKind, MAX_LINE_BYTES};
    let io = |err| SnapshotError::Io {
        path: path.to_path_buf(),
        err,
    };
    let invalid = |line, msg| SnapshotError::Invalid {
        path: path.to_path_buf(),
        line,
        msg,
    };
    let mut file = BufReader::new(std::fs::File::open(path).map_err(io)?);
    let gz = is_gzip(path, file.fill_buf().map_err(io)?);
    let reader: Box<dyn BufRead> = if gz {
        Box::new(BufReader::new(flate2::bufread::MultiGzDecoder::new(file)))
    } else {
        Box::new(file)
    };
    let mut out = Vec::new();
    for line in BoundedLines::new(reader, MAX_LINE_BYTES, "MAX_LINE_BYTES") {
        let line = line.map_err(|e| match e.kind {
            LineErrorKind::Io(err) if gz => {
                invalid(e.line, format!("corrupt or truncated gzip data: {err}"))
            }
            LineErrorKind::Io(err) => io(err),
            kind => invalid(e.line, kind.to_string()),
        })?;
        if line.text.trim().is_empty() {
            continue;
        }
        let record: Record = serde_json::from_str(&line.text).map_err(|e| {
            invalid(
                line.number,
                format!("not a valid snapshot record: {}", json_error(&e)),
            )
        })?;
        out.push(Located {
            path: path.to_path_buf(),
            line: line.number,
            record,
        });
    }
    Ok(out)
}

/// A serde_json error without its "at line 1 column N" (each record is one line): "…, column N".
fn json_error(e: &serde_json::Error) -> String {
    let s = e.to_string();
    let msg = match s.rfind(" at line ") {
        Some(k) => &s[..k],
        None => &s,
    };
    format!("{msg} (column {})", e.column())
}

/// Writes records as JSON Lines (gzip when the path ends in `.gz`), atomically and durably, as
/// every lcsd writer does ([`crate::tmpfile`]): to a temporary file `.NAME.tmp.PID.N` beside the
/// target (removed again if anything fails; left by a killed process, it is one that
/// [`crate::tmpfile::sweep_stale`] removes), fsynced, renamed over the target, and the folder
/// fsynced. An error names the file and what was being done.
pub fn write_records(path: &Path, records: &[Record]) -> std::io::Result<()> {
    use crate::tmpfile::{self, FsError, TempFile};
    let fs_err = |e: FsError| std::io::Error::new(e.err.kind(), e.to_string());
    let (tmp, file) = TempFile::create_for(path).map_err(fs_err)?;
    let werr = |e: std::io::Error| {
        fs_err(FsError {
            path: tmp.path().to_path_buf(),
            action: "writing",
            err: e,
        })
    };
    let mut w = std::io::BufWriter::new(file);
    if path.extension().is_some_and(|e| e == "gz") {
        let mut gz = flate2::write::GzEncoder::new(&mut w, flate2::Compression::default());
        write_lines(&mut gz, records).map_err(werr)?;
        // `finish` writes the gzip trailer and reports its errors (a drop would swallow them).
        gz.finish().map_err(werr)?;
    } else {
        write_lines(&mut w, records).map_err(werr)?;
    }
    let file = w.into_inner().map_err(|e| werr(e.into_error()))?;
    file.sync_all().map_err(|e| {
        fs_err(FsError {
            path: tmp.path().to_path_buf(),
            action: "syncing",
            err: e,
        })
    })?;
    drop(file);
    tmp.commit(path).map_err(fs_err)?;
    tmpfile::sync_dir(tmpfile::parent(path)).map_err(fs_err)
}

fn write_lines(w: &mut impl Write, records: &[Record]) -> std::io::Result<()> {
    for r in records {
        serde_json::to_writer(&mut *w, r)?;
        w.write_all(b"\n")?;
    }
    Ok(())
}

fn parse_color(s: &str) -> Result<Color, String> {
    s.parse()
}

fn parse_desc(d: &DescRec) -> Result<DescSpec, String> {
    let typ = match &d.typ {
        None => None,
        Some(t) => {
            let t: ObjType = t.parse()?;
            if !matches!(
                t,
                ObjType::Box | ObjType::Ball | ObjType::Key | ObjType::Door
            ) {
                return Err(format!(
                    "description type '{t}' is not one of box, ball, key, door"
                ));
            }
            Some(t)
        }
    };
    let color = d.color.as_deref().map(parse_color).transpose()?;
    let loc = d.loc.as_deref().map(str::parse::<Loc>).transpose()?;
    Ok(DescSpec { typ, color, loc })
}

/// The instruction tree of a record.
pub fn parse_instr(r: &InstrRec) -> Result<InstrSpec, String> {
    let b = |x: &InstrRec| parse_instr(x).map(Box::new);
    let spec = match r {
        InstrRec::Goto { desc } => InstrSpec::GoTo(parse_desc(desc)?),
        InstrRec::Open { desc } => InstrSpec::Open(parse_desc(desc)?),
        InstrRec::Pickup { desc } => InstrSpec::Pickup(parse_desc(desc)?),
        InstrRec::Putnext { mv, fixed } => InstrSpec::PutNext {
            mv: parse_desc(mv)?,
            fixed: parse_desc(fixed)?,
        },
        InstrRec::Before { a, b: bb } => InstrSpec::Before(b(a)?, b(bb)?),
        InstrRec::After { a, b: bb } => InstrSpec::After(b(a)?, b(bb)?),
        InstrRec::And { a, b: bb } => InstrSpec::And(b(a)?, b(bb)?),
    };
    spec.check()?;
    Ok(spec)
}

/// Recorded descriptions in pre-order (the order of [`crate::env::babyai::Instr::descs`]).
pub fn descs_preorder(r: &InstrRec) -> Vec<&DescRec> {
    let mut out = Vec::new();
    fn go<'a>(r: &'a InstrRec, out: &mut Vec<&'a DescRec>) {
        match r {
            InstrRec::Goto { desc } | InstrRec::Open { desc } | InstrRec::Pickup { desc } => {
                out.push(desc)
            }
            InstrRec::Putnext { mv, fixed } => {
                out.push(mv);
                out.push(fixed);
            }
            InstrRec::Before { a, b } | InstrRec::After { a, b } | InstrRec::And { a, b } => {
                go(a, out);
                go(b, out);
            }
        }
    }
    go(r, &mut out);
    out
}

/// Decodes one cell encoding into the world.
fn decode_cell(w: &mut MiniGrid, p: Pos, enc: Enc) -> Result<(), String> {
    let [t, c, s] = enc;
    let typ = ObjType::from_index(t).ok_or_else(|| {
        format!(
            "cell ({}, {}): unknown object index {t} in {enc:?}",
            p.x, p.y
        )
    })?;
    let color = Color::from_index(c).ok_or_else(|| {
        format!(
            "cell ({}, {}): unknown colour index {c} in {enc:?} (expected 0..5: red, green, blue, purple, yellow, grey)",
            p.x, p.y
        )
    })?;
    match typ {
        ObjType::Empty => w.grid.set(p, Cell::Empty),
        ObjType::Wall => {
            if color != Color::Grey {
                return Err(format!(
                    "cell ({}, {}): wall of colour {color}; walls are grey",
                    p.x, p.y
                ));
            }
            w.grid.set(p, Cell::Wall)
        }
        ObjType::Door => {
            let state = DoorState::from_index(s).ok_or_else(|| {
                format!(
                    "cell ({}, {}): door state {s} (expected 0 open, 1 closed, 2 locked)",
                    p.x, p.y
                )
            })?;
            let id = w.new_obj(WorldObj::door(color, state));
            w.put_obj(id, p);
        }
        ObjType::Key | ObjType::Ball | ObjType::Box => {
            if s != 0 {
                return Err(format!(
                    "cell ({}, {}): {typ} with state {s} (expected 0)",
                    p.x, p.y
                ));
            }
            let id = w.new_obj(WorldObj::new(typ, color));
            w.put_obj(id, p);
        }
        other => {
            return Err(format!(
                "cell ({}, {}): object type '{other}' is not used by BabyAI levels",
                p.x, p.y
            ))
        }
    }
    Ok(())
}

/// Decodes a recorded `[vx][vy][3]` image into our byte layout.
pub fn image_from_rec(img: &[Vec<Enc>]) -> Result<crate::env::grid::Image, String> {
    if img.len() != 7 || img.iter().any(|col| col.len() != 7) {
        return Err(format!(
            "image is not 7x7 (got {} columns of lengths {:?})",
            img.len(),
            img.iter().map(|c| c.len()).collect::<Vec<_>>()
        ));
    }
    let mut out = [0u8; 147];
    for (vx, col) in img.iter().enumerate() {
        for (vy, e) in col.iter().enumerate() {
            out[(vx * 7 + vy) * 3..(vx * 7 + vy) * 3 + 3].copy_from_slice(e);
        }
    }
    Ok(out)
}

/// Our image bytes as a `[vx][vy][3]` nested list.
pub fn image_to_rec(img: &crate::env::grid::Image) -> Vec<Vec<Enc>> {
    (0..7)
        .map(|vx| {
            (0..7)
                .map(|vy| {
                    let k = (vx * 7 + vy) * 3;
                    [img[k], img[k + 1], img[k + 2]]
                })
                .collect()
        })
        .collect()
}

impl Record {
    pub fn layout(&self) -> RoomLayout {
        RoomLayout::new(self.room_size, self.num_rows, self.num_cols)
    }

    pub fn is_detailed(&self) -> bool {
        self.steps.is_some()
    }

    /// Rebuilds the start state: the grid from `init.grid_enc`, the agent, the instruction (its
    /// mission, verifier and `max_steps` computed by us: compare them with the record's).
    pub fn build(&self) -> Result<BabyAiEnv, String> {
        if self.agent_view_size != 7 {
            return Err(format!(
                "agent_view_size {} is not supported (expected 7)",
                self.agent_view_size
            ));
        }
        if self.room_size < 3 || self.num_rows < 1 || self.num_cols < 1 {
            return Err(format!(
                "bad room layout: room_size {} ({}x{} rooms)",
                self.room_size, self.num_cols, self.num_rows
            ));
        }
        let layout = self.layout();
        if layout.width() != self.width || layout.height() != self.height {
            return Err(format!(
                "grid size {}x{} does not match room_size {} with {} columns and {} rows of rooms (expected {}x{})",
                self.width, self.height, self.room_size, self.num_cols, self.num_rows,
                layout.width(), layout.height()
            ));
        }
        let g = &self.init.grid_enc;
        if g.len() != self.width as usize {
            return Err(format!(
                "init.grid_enc has {} columns, expected width {}",
                g.len(),
                self.width
            ));
        }
        if let Some((x, col)) = g
            .iter()
            .enumerate()
            .find(|(_, c)| c.len() != self.height as usize)
        {
            return Err(format!(
                "init.grid_enc is ragged: column {x} has {} cells, expected height {}",
                col.len(),
                self.height
            ));
        }
        let mut w = MiniGrid::new(self.width, self.height);
        for (x, col) in g.iter().enumerate() {
            for (y, enc) in col.iter().enumerate() {
                decode_cell(&mut w, Pos::new(x as i32, y as i32), *enc)
                    .map_err(|e| format!("init.grid_enc: {e}"))?;
            }
        }
        let [ax, ay] = self.init.agent_pos;
        let agent = Pos::new(ax, ay);
        if !w.grid.in_bounds(agent) {
            return Err(format!(
                "init.agent_pos ({ax}, {ay}) is outside the {}x{} grid",
                self.width, self.height
            ));
        }
        if !w.cell_can_overlap(w.grid.get(agent)) {
            return Err(format!(
                "init.agent_pos ({ax}, {ay}) is inside a {} (the agent must stand on an empty cell or an open door)",
                match w.grid.get(agent) {
                    Cell::Wall => "wall".to_string(),
                    Cell::Obj(id) => w.obj(id).kind.to_string(),
                    Cell::Empty => "cell".to_string(),
                }
            ));
        }
        if self.init.agent_dir > 3 {
            return Err(format!(
                "init.agent_dir {} (expected 0..3)",
                self.init.agent_dir
            ));
        }
        w.agent_pos = agent;
        w.agent_dir = self.init.agent_dir;
        let mut carried = None;
        if let Some(c) = &self.init.carrying {
            let typ: ObjType = c.typ.parse().map_err(|e| format!("init.carrying: {e}"))?;
            if !typ.can_pickup() {
                return Err(format!("init.carrying: a {typ} cannot be carried"));
            }
            let color = parse_color(&c.color).map_err(|e| format!("init.carrying: {e}"))?;
            let id = w.new_obj(WorldObj::new(typ, color));
            match self.carried_from(&w, typ, color)? {
                // PutNext's `start_carrying`: on the floor while the mission and the verifier
                // are computed, then taken into the agent's hands.
                Some(p) => {
                    w.put_obj(id, p);
                    carried = Some((id, p));
                }
                None => w.carrying = Some(id),
            }
        }
        let spec = parse_instr(&self.instr).map_err(|e| format!("instr: {e}"))?;
        let mut env = BabyAiEnv::start(w, layout, spec, None);
        if let Some((id, p)) = carried {
            env.start_carrying(id, p);
        }
        Ok(env)
    }

    /// Where the object the agent holds at the start lay when the verifier was reset, if it lay
    /// anywhere. MiniGrid's PutNext with `start_carrying` takes the object out of its cell after
    /// `reset_verifier` (`BabyAiEnv::start_carrying`), so its description still tracks it and
    /// lists that cell in `matches` (paired with the object in `match_objs`) although
    /// `init.grid_enc` has the cell empty. A recorded match on an empty cell arises no other way.
    /// `None` when no description matches an empty cell that could have held the carried object
    /// (a hand-made record: the carried object is then tracked by no description); an error when
    /// the matches name two such cells.
    fn carried_from(
        &self,
        w: &MiniGrid,
        typ: ObjType,
        color: Color,
    ) -> Result<Option<Pos>, String> {
        let mut found: Vec<Pos> = Vec::new();
        for d in descs_preorder(&self.instr) {
            let (Some(matches), Ok(spec)) = (&d.matches, parse_desc(d)) else {
                continue;
            };
            if spec.typ.is_some_and(|t| t != typ) || spec.color.is_some_and(|c| c != color) {
                continue;
            }
            for (j, &[x, y]) in matches.iter().enumerate() {
                let p = Pos::new(x, y);
                if !w.grid.in_bounds(p) || w.grid.get(p) != Cell::Empty || p == w.agent_pos {
                    continue;
                }
                let paired = d.match_objs.as_ref().map(|objs| objs.get(j));
                if let Some(obj) = paired {
                    if obj.is_none_or(|(t, c)| *t != typ.name() || *c != color.name()) {
                        continue;
                    }
                }
                if !found.contains(&p) {
                    found.push(p);
                }
                if found.len() > 1 {
                    return Err(format!(
                        "init.carrying: the instr descriptions match two empty cells, ({}, {}) and ({x}, {y}), that could have held the carried {color} {typ}; at most one can (the cell it was taken from after the reset)",
                        found[0].x, found[0].y
                    ));
                }
            }
        }
        Ok(found.pop())
    }
}

/// The recorded form of a description resolved in the start state `env` (surface phrase and
/// matches, walls included as MiniGrid's matcher finds them: see `ObjDesc::matching_walls`).
pub fn desc_to_rec(env: &BabyAiEnv, d: &ObjDesc) -> DescRec {
    let matches = d.start_matches(&env.world, &env.layout);
    let article = if matches.len() > 1 { "a " } else { "the " };
    DescRec {
        typ: d.spec.typ.map(|t| t.name().to_string()),
        color: d.spec.color.map(|c| c.name().to_string()),
        loc: d.spec.loc.map(|l| l.name().to_string()),
        surface: Some(format!("{article}{}", super::instr::describe(&d.spec))),
        matches: Some(matches.iter().map(|(p, _, _)| [p.x, p.y]).collect()),
        match_objs: Some(
            matches
                .iter()
                .map(|(_, t, c)| (t.name().to_string(), c.name().to_string()))
                .collect(),
        ),
    }
}

/// The instruction tree of `env` as a record (descriptions with their start-state matches).
pub fn instr_to_rec(env: &BabyAiEnv) -> InstrRec {
    let mut k = 0;
    fn go(env: &BabyAiEnv, s: &InstrSpec, k: &mut usize) -> InstrRec {
        let next = |k: &mut usize| {
            let d = desc_to_rec(env, &env.instr.descs[*k]);
            *k += 1;
            d
        };
        match s {
            InstrSpec::GoTo(_) => InstrRec::Goto { desc: next(k) },
            InstrSpec::Open(_) => InstrRec::Open { desc: next(k) },
            InstrSpec::Pickup(_) => InstrRec::Pickup { desc: next(k) },
            InstrSpec::PutNext { .. } => {
                let mv = next(k);
                InstrRec::Putnext { mv, fixed: next(k) }
            }
            InstrSpec::Before(a, b) => InstrRec::Before {
                a: Box::new(go(env, a, k)),
                b: Box::new(go(env, b, k)),
            },
            InstrSpec::After(a, b) => InstrRec::After {
                a: Box::new(go(env, a, k)),
                b: Box::new(go(env, b, k)),
            },
            InstrSpec::And(a, b) => InstrRec::And {
                a: Box::new(go(env, a, k)),
                b: Box::new(go(env, b, k)),
            },
        }
    }
    go(env, &env.instr.spec, &mut k)
}

/// The carried object of `w` as a record.
pub fn carry_to_rec(w: &MiniGrid) -> Option<CarryRec> {
    w.carrying.map(|id| {
        let o = w.obj(id);
        CarryRec {
            typ: o.kind.name().to_string(),
            color: o.color.name().to_string(),
            enc: Some(o.encode()),
        }
    })
}

/// The full grid encoding `[x][y][3]`.
pub fn grid_to_rec(w: &MiniGrid) -> Vec<Vec<Enc>> {
    (0..w.grid.width)
        .map(|x| {
            (0..w.grid.height)
                .map(|y| w.encode_cell(w.grid.get(Pos::new(x, y))))
                .collect()
        })
        .collect()
}

/// Every non-empty cell, row-major (y outer, x inner).
pub fn cells_to_rec(w: &MiniGrid) -> Vec<CellRec> {
    let mut out = Vec::new();
    for y in 0..w.grid.height {
        for x in 0..w.grid.width {
            let c = w.grid.get(Pos::new(x, y));
            let (typ, color, state) = match c {
                Cell::Empty => continue,
                Cell::Wall => ("wall", "grey", None),
                Cell::Obj(id) => {
                    let o = w.obj(id);
                    let st = (o.kind == ObjType::Door).then(|| o.door_state().name().to_string());
                    (o.kind.name(), o.color.name(), st)
                }
            };
            out.push(CellRec {
                x,
                y,
                typ: typ.to_string(),
                color: color.to_string(),
                state,
                enc: w.encode_cell(c),
            });
        }
    }
    out
}

#[cfg(test)]
mod tests;
