//! Snapshot records: reading, writing and converting them.

use super::*;

/// Issue 10 item 12: the object carried at the start is rebuilt where a description matched it
/// (an empty cell of `init.grid_enc`), on the floor while the verifier is reset and then in the
/// agent's hands, as MiniGrid's PutNext with `start_carrying` leaves it. Two such cells are
/// refused naming `init.carrying`; a carried object that no description matched stays
/// untracked.
#[test]
fn carried_object_is_rebuilt_where_it_was_matched_putnext_carrying_item12() {
    use crate::env::babyai::{record::record_episode, Level};
    let level = Level::from_name("PutNextS5N2Carrying").unwrap();
    let rec = record_episode(level, 3, false);
    let InstrRec::Putnext { mv, .. } = &rec.instr else {
        panic!("{:?}", rec.instr)
    };
    let env = rec.build().unwrap();
    let id = env.world.carrying.expect("carrying");
    assert_eq!(env.instr.descs[0].obj_set, vec![id]);
    let at: Vec<[i32; 2]> = env.instr.descs[0]
        .obj_poss
        .iter()
        .map(|p| [p.x, p.y])
        .collect();
    assert_eq!(Some(at.clone()), mv.matches);
    let [x, y] = at[0];
    assert_eq!(env.world.grid.get(Pos::new(x, y)), Cell::Empty);
    assert!(env.reset_obs.is_some());

    // A second empty cell paired with the same kind of object: which one held it?
    let agent = Pos::new(rec.init.agent_pos[0], rec.init.agent_pos[1]);
    let other = (0..rec.width)
        .flat_map(|x| (0..rec.height).map(move |y| Pos::new(x, y)))
        .find(|&p| {
            rec.init.grid_enc[p.x as usize][p.y as usize] == [1, 0, 0]
                && p != agent
                && [p.x, p.y] != at[0]
        })
        .unwrap();
    let mut two = rec.clone();
    if let InstrRec::Putnext { mv, .. } = &mut two.instr {
        mv.matches.as_mut().unwrap().push([other.x, other.y]);
        let pair = mv.match_objs.as_ref().unwrap()[0].clone();
        mv.match_objs.as_mut().unwrap().push(pair);
    }
    let e = two.build().unwrap_err();
    assert!(
        e.starts_with("init.carrying: the instr descriptions match two empty cells"),
        "{e}"
    );

    // Without recorded matches nothing says where the object was: carried, tracked by none.
    let mut plain = rec.clone();
    if let InstrRec::Putnext { mv, .. } = &mut plain.instr {
        mv.matches = None;
    }
    let env = plain.build().unwrap();
    assert!(env.world.carrying.is_some());
    assert!(env.instr.descs[0].obj_set.is_empty());
    assert!(env.reset_obs.is_none());
}

/// Issue 10 item 9: a `.jsonl.gz` whose first line decompresses past the line limit is
/// refused at that line, having held at most the limit of it.
#[test]
fn a_line_past_the_limit_is_refused_at_its_line_item9() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("long.jsonl.gz");
    let good = std::fs::read(
        Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("tests/fixtures/snapshots/GoToSeq.compact.jsonl.gz"),
    )
    .unwrap();
    let mut first = String::new();
    std::io::Read::read_to_string(&mut flate2::read::GzDecoder::new(&good[..]), &mut first)
        .unwrap();
    let first = first.lines().next().unwrap().to_string();
    {
        let mut gz = flate2::write::GzEncoder::new(
            std::fs::File::create(&p).unwrap(),
            flate2::Compression::fast(),
        );
        // A good record, then a line one byte over the limit.
        writeln!(gz, "{first}").unwrap();
        gz.write_all(&vec![b' '; crate::limits::MAX_LINE_BYTES + 1])
            .unwrap();
        gz.write_all(b"\n").unwrap();
        gz.finish().unwrap();
    }
    let e = read_records(&p).unwrap_err().to_string();
    assert!(
        e.ends_with(
            "long.jsonl.gz:2: line longer than 16777216 bytes (MAX_LINE_BYTES in lcsd::limits)"
        ),
        "{e}"
    );
}
/// The records of a fixture, for the writer's tests.
fn fixture_records(name: &str) -> Vec<Record> {
    let p = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures/snapshots")
        .join(name);
    read_records(&p)
        .unwrap()
        .into_iter()
        .map(|l| l.record)
        .collect()
}

/// Issue 10 item 11: the snapshot writer makes its temporary file by the shared scheme
/// (`.NAME.tmp.PID.N`, `crate::tmpfile`), so what a killed writer leaves is recognised and
/// removed by `sweep_stale`; a failed write leaves nothing, and a written file reads back.
/// (A child process, this test binary again, writes in a loop until it is stopped with a
/// temporary file present and killed.)
#[test]
fn a_killed_snapshot_writer_leaves_a_sweepable_temp_file_item11() {
    const CHILD: &str = "LCSD_ITEM11_SNAPSHOT_WRITER";
    let records = fixture_records("BossLevel.compact.jsonl.gz");
    if let Some(dest) = std::env::var_os(CHILD) {
        let many: Vec<Record> = records
            .iter()
            .cycle()
            .take(20 * records.len())
            .cloned()
            .collect();
        loop {
            write_records(Path::new(&dest), &many).unwrap();
        }
    }
    let dir = tempfile::tempdir().unwrap();
    // Written whole, plain and gzipped; no temporary file stays.
    for name in ["a.jsonl", "a.jsonl.gz"] {
        let p = dir.path().join(name);
        write_records(&p, &records).unwrap();
        let back: Vec<Record> = read_records(&p)
            .unwrap()
            .into_iter()
            .map(|l| l.record)
            .collect();
        assert_eq!(back, records);
    }
    // A failed write (the rename onto a non-empty folder fails) leaves no temporary file;
    // a missing folder is an error naming the path, with the OS error once.
    let blocked = dir.path().join("blocked.jsonl");
    std::fs::create_dir_all(blocked.join("inside")).unwrap();
    let e = write_records(&blocked, &records).unwrap_err().to_string();
    assert!(e.contains("blocked.jsonl: renaming into place"), "{e}");
    let e = write_records(&dir.path().join("none/x.jsonl"), &records).unwrap_err();
    let e = format!("{:#}", anyhow::Error::new(e));
    assert!(
        e.contains("none/.x.jsonl.tmp.") && e.matches("(os error").count() == 1,
        "{e}"
    );
    let listing = |d: &Path| {
        let mut v: Vec<String> = std::fs::read_dir(d)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        v.sort();
        v
    };
    assert_eq!(
        listing(dir.path()),
        ["a.jsonl", "a.jsonl.gz", "blocked.jsonl"]
    );
    if !Path::new("/proc/self").exists() {
        return;
    }
    // Killed mid-write.
    let dest = dir.path().join("killed.jsonl.gz");
    let test = format!(
        "{}::a_killed_snapshot_writer_leaves_a_sweepable_temp_file_item11",
        module_path!()
    );
    let test = test.strip_prefix("lcsd::").unwrap_or(&test);
    let leftover = crate::tmpfile::kill_writer_mid_write(dir.path(), &dest, |cmd| {
        cmd.args([test, "--exact", "--nocapture", "--test-threads=1"])
            .env(CHILD, &dest);
    });
    let name = leftover.file_name().unwrap().to_str().unwrap();
    assert!(name.starts_with(".killed.jsonl.gz.tmp."), "{name}");
    assert_eq!(
        crate::tmpfile::sweep_stale(dir.path()),
        std::slice::from_ref(&leftover)
    );
    assert!(!leftover.exists());
    // What the killed writer had renamed into place, if anything, is whole.
    if dest.exists() {
        read_records(&dest).unwrap();
    }
}
