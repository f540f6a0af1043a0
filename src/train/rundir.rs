//! Crash safety of a run folder: the checkpoint swap, the lock that keeps a second process out,
//! the metrics log, and the fsyncs that make a rename durable.
//!
//! # The checkpoint swap
//!
//! A checkpoint folder is **complete** when it holds `checkpoint.json`: that file is written
//! last, atomically (temporary file, fsync, rename, fsync of the folder), after every weight
//! file has been written and fsynced, so a folder with `checkpoint.json` always holds a whole
//! checkpoint. Publishing a new checkpoint goes through these states (`+`: complete, `~`:
//! being written, `-`: absent; a fresh run starts at `ckpt -`):
//!
//! | state | `ckpt/` | `ckpt.new/` | `ckpt.old/` | reached by                                 |
//! |-------|---------|-------------|-------------|--------------------------------------------|
//! | S     | + or -  | -           | -           | stable                                     |
//! | W     | + or -  | ~           | -           | writing the new checkpoint's files          |
//! | A     | + or -  | +           | -           | `checkpoint.json` written, folder fsynced  |
//! | B     | -       | +           | +           | `ckpt` renamed to `ckpt.old` (dir fsynced) |
//! | C     | +       | -           | +           | `ckpt.new` renamed to `ckpt` (dir fsynced) |
//! | S     | +       | -           | -           | `ckpt.old` removed                         |
//!
//! [`recover`] (run by `--resume`) brings any of them back to S keeping the newest complete
//! checkpoint: W drops the partial `ckpt.new`; A and B finish the swap (the complete `ckpt.new`
//! is newer than both others); C removes `ckpt.old`; a lone `ckpt.old` (an interrupted swap
//! whose `ckpt.new` was lost) is renamed back to `ckpt`. A `ckpt/` without `checkpoint.json`
//! is no state lcsd leaves, and is refused rather than touched. A fresh run ([`check_fresh`])
//! refuses a folder that holds any of `ckpt/`, `ckpt.old/` or a complete `ckpt.new/`, so it can
//! never delete the only copy of a checkpoint; [`discard_checkpoints`] is the explicit
//! overwrite.
//!
//! # The lock
//!
//! [`RunLock`] holds `RUN/.lock` (the holder's pid) with an exclusive `flock` for as long as a
//! training writes into the folder and removes it when dropped. A lock file left by a process
//! that died is taken over with a warning; the kernel drops a dead process's `flock`, so a pid
//! reused by another program never keeps a run locked.
//!
//! # The metrics log
//!
//! [`MetricsLog`] writes each line with one `write` call, so a kill leaves at most one partial
//! last line; on resume the log is cut back to the checkpoint's iteration (lines with a larger
//! iteration, a partial last line and unreadable lines are dropped) before appending, and a
//! fresh run starts a new log.

use super::trainer::TrainError;
use std::fs::{File, OpenOptions};
use std::io::{Read, Seek, Write};
use std::path::{Path, PathBuf};

type Result<T> = std::result::Result<T, TrainError>;

use crate::checkpoint::layout::{CKPT, CKPT_NEW, CKPT_OLD, META_FILE};
/// The lock file of a run folder.
pub const LOCK_FILE: &str = ".lock";
/// The metrics log of a run folder.
pub const METRICS_FILE: &str = "metrics.jsonl";
/// Where a run keeps the weights of chosen iterations (`--snapshot-every`).
pub const SNAPSHOTS: &str = "snapshots";

pub(crate) fn io<'a>(
    path: &'a Path,
    action: &'static str,
) -> impl FnOnce(std::io::Error) -> TrainError + 'a {
    move |err| TrainError::Io {
        path: path.to_path_buf(),
        action,
        err,
    }
}

/// fsyncs a folder, so that the renames and creations in it are durable.
pub fn sync_dir(dir: &Path) -> Result<()> {
    File::open(dir)
        .and_then(|f| f.sync_all())
        .map_err(io(dir, "syncing the folder"))
}

/// fsyncs a file that something else wrote.
pub fn sync_file(path: &Path) -> Result<()> {
    File::open(path)
        .and_then(|f| f.sync_all())
        .map_err(io(path, "syncing"))
}

fn parent(path: &Path) -> &Path {
    match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    }
}

/// Writes `bytes` to `path` atomically and durably: a temporary file beside it (removed again
/// if anything fails), fsync, rename, fsync of the folder ([`crate::tmpfile::write_atomic`]).
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    crate::tmpfile::write_atomic(path, bytes).map_err(|e| TrainError::Io {
        path: e.path,
        action: e.action,
        err: e.err,
    })
}

/// What one checkpoint folder holds.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Slot {
    Absent,
    /// The folder exists without `checkpoint.json`.
    Incomplete,
    /// The folder holds `checkpoint.json` (and so every other file).
    Complete,
}

fn slot(dir: &Path) -> Slot {
    if dir.join(META_FILE).is_file() {
        Slot::Complete
    } else if dir.exists() {
        Slot::Incomplete
    } else {
        Slot::Absent
    }
}

/// The state of a run folder's three checkpoint folders.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Slots {
    pub ckpt: Slot,
    pub new: Slot,
    pub old: Slot,
}

impl Slots {
    pub fn of(run: &Path) -> Slots {
        Slots {
            ckpt: slot(&run.join(CKPT)),
            new: slot(&run.join(CKPT_NEW)),
            old: slot(&run.join(CKPT_OLD)),
        }
    }

    /// The folders that exist, for messages ("ckpt/, ckpt.old/").
    fn describe(&self) -> String {
        let mut v = vec![];
        for (name, s) in [
            (CKPT, self.ckpt),
            (CKPT_NEW, self.new),
            (CKPT_OLD, self.old),
        ] {
            match s {
                Slot::Absent => {}
                Slot::Incomplete => v.push(format!("{name}/ (incomplete)")),
                Slot::Complete => v.push(format!("{name}/")),
            }
        }
        v.join(", ")
    }
}

fn remove_dir(dir: &Path) -> Result<()> {
    std::fs::remove_dir_all(dir).map_err(io(dir, "removing"))
}

fn rename(from: &Path, to: &Path, action: &'static str) -> Result<()> {
    std::fs::rename(from, to).map_err(io(from, action))?;
    sync_dir(parent(to))
}

fn not_ours(run: &Path, dir: &str) -> TrainError {
    TrainError::Config {
        path: run.join(dir),
        msg: format!(
            "a checkpoint folder without checkpoint.json, which lcsd never leaves behind; move it away (or delete it) before training into {}",
            run.display()
        ),
    }
}

/// Brings an interrupted checkpoint swap back to its stable state (see the module
/// documentation), keeping the newest complete checkpoint. Returns `RUN/ckpt` when the folder
/// holds a checkpoint.
pub fn recover(run: &Path) -> Result<Option<PathBuf>> {
    let (cur, new, old) = (run.join(CKPT), run.join(CKPT_NEW), run.join(CKPT_OLD));
    let s = Slots::of(run);
    if s.ckpt == Slot::Incomplete {
        return Err(not_ours(run, CKPT));
    }
    match s.new {
        Slot::Complete => {
            // A or B: the complete new checkpoint is the newest; finish the swap.
            if s.ckpt == Slot::Complete {
                if s.old != Slot::Absent {
                    remove_dir(&old)?;
                }
                rename(&cur, &old, "moving the previous checkpoint aside")?;
            }
            rename(&new, &cur, "moving the new checkpoint into place")?;
        }
        Slot::Incomplete => {
            // W: a partial write, never a checkpoint.
            remove_dir(&new)?;
            sync_dir(run)?;
        }
        Slot::Absent => {}
    }
    let s = Slots::of(run);
    match (s.ckpt, s.old) {
        (Slot::Complete, Slot::Absent) => {}
        (Slot::Complete, _) => {
            // C: the swap is done.
            remove_dir(&old)?;
            sync_dir(run)?;
        }
        (Slot::Absent, Slot::Complete) => {
            rename(&old, &cur, "moving the previous checkpoint back into place")?;
        }
        (Slot::Absent, Slot::Incomplete) => return Err(not_ours(run, CKPT_OLD)),
        (Slot::Absent, Slot::Absent) => return Ok(None),
        (Slot::Incomplete, _) => return Err(not_ours(run, CKPT)),
    }
    Ok(Some(cur))
}

/// The newest complete checkpoint folder of a run, without changing anything (for readers:
/// `ckpt/`, else the `ckpt.new/` or `ckpt.old/` of an interrupted swap).
pub fn newest_complete(run: &Path) -> Option<PathBuf> {
    [CKPT, CKPT_NEW, CKPT_OLD]
        .into_iter()
        .map(|n| run.join(n))
        .find(|d| slot(d) == Slot::Complete)
}

/// Refuses to start a fresh run in a folder that holds a checkpoint, or the remains of an
/// interrupted swap that may be its only copy. A partial `ckpt.new/` (no checkpoint in it) is
/// removed.
pub fn check_fresh(run: &Path) -> Result<()> {
    let s = Slots::of(run);
    if s.ckpt == Slot::Absent && s.old == Slot::Absent && s.new != Slot::Complete {
        if s.new == Slot::Incomplete {
            remove_dir(&run.join(CKPT_NEW))?;
        }
        return Ok(());
    }
    Err(TrainError::Mismatch(format!(
        "{} already holds a training run ({}); pass --resume to continue it, --overwrite to discard it and start afresh, or choose another --out",
        run.display(),
        s.describe()
    )))
}

/// The explicit overwrite (`lcsd train --overwrite`): removes a run's checkpoints (every state
/// of the swap, complete or not), its snapshots and its metrics log, under the run's lock.
pub fn discard_checkpoints(run: &Path) -> Result<()> {
    if !run.exists() {
        return Ok(());
    }
    let lock = RunLock::acquire(run)?;
    discard_checkpoints_locked(run, &lock)
}

/// [`discard_checkpoints`] by the holder of the run's lock (a training about to start afresh).
pub fn discard_checkpoints_locked(run: &Path, _lock: &RunLock) -> Result<()> {
    for name in [CKPT_NEW, CKPT, CKPT_OLD, SNAPSHOTS] {
        let d = run.join(name);
        if std::fs::symlink_metadata(&d).is_ok() {
            remove_dir(&d)?;
        }
    }
    let m = run.join(METRICS_FILE);
    if std::fs::symlink_metadata(&m).is_ok() {
        std::fs::remove_file(&m).map_err(io(&m, "removing"))?;
    }
    sync_dir(run)
}

/// Publishes a checkpoint: `write` fills `RUN/ckpt.new/` (fsyncing every file and writing
/// `checkpoint.json` last, see [`write_atomic`]); then the swap of the module documentation.
/// If writing fails, the partial `ckpt.new/` is removed and `ckpt/` is left as it was.
pub fn publish_checkpoint(run: &Path, write: impl FnOnce(&Path) -> Result<()>) -> Result<PathBuf> {
    let (cur, new, old) = (run.join(CKPT), run.join(CKPT_NEW), run.join(CKPT_OLD));
    if new.exists() {
        remove_dir(&new)?;
    }
    if old.exists() && cur.join(META_FILE).is_file() {
        remove_dir(&old)?;
    }
    let staged = (|| {
        std::fs::create_dir_all(&new).map_err(io(&new, "creating"))?;
        write(&new)?;
        if slot(&new) != Slot::Complete {
            return Err(TrainError::Mismatch(format!(
                "{}: internal error: checkpoint.json was not written",
                new.display()
            )));
        }
        sync_dir(&new)?;
        sync_dir(run)
    })();
    if let Err(e) = staged {
        let _ = std::fs::remove_dir_all(&new);
        return Err(e);
    }
    // A -> B -> C -> S.
    if cur.exists() {
        rename(&cur, &old, "moving the previous checkpoint aside")?;
    }
    rename(&new, &cur, "moving the new checkpoint into place")?;
    if old.exists() {
        remove_dir(&old)?;
        sync_dir(run)?;
    }
    Ok(cur)
}

/// The exclusive lock of a run folder (see the module documentation); released when dropped.
#[derive(Debug)]
pub struct RunLock {
    path: PathBuf,
    file: Option<File>,
}

#[cfg(unix)]
fn flock_exclusive(f: &File) -> std::io::Result<()> {
    use std::os::fd::AsRawFd;
    // SAFETY: flock on a file descriptor this process owns.
    let r = unsafe { libc::flock(f.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) };
    if r == 0 {
        Ok(())
    } else {
        Err(std::io::Error::last_os_error())
    }
}

#[cfg(not(unix))]
fn flock_exclusive(_f: &File) -> std::io::Result<()> {
    Err(std::io::ErrorKind::Unsupported.into())
}

#[cfg(unix)]
fn pid_alive(pid: i32) -> bool {
    if pid <= 0 {
        return false;
    }
    // SAFETY: signal 0 only checks that the process exists.
    let r = unsafe { libc::kill(pid, 0) };
    r == 0 || std::io::Error::last_os_error().raw_os_error() == Some(libc::EPERM)
}

/// Without `kill(pid, 0)`, a pid in the lock file counts as running.
#[cfg(not(unix))]
fn pid_alive(pid: i32) -> bool {
    pid > 0
}

#[cfg(not(unix))]
fn same_file(_f: &File, path: &Path) -> bool {
    path.exists()
}

#[cfg(unix)]
fn same_file(f: &File, path: &Path) -> bool {
    use std::os::unix::fs::MetadataExt;
    match (f.metadata(), std::fs::metadata(path)) {
        (Ok(a), Ok(b)) => a.ino() == b.ino() && a.dev() == b.dev(),
        _ => false,
    }
}

impl RunLock {
    /// Takes `RUN/.lock`, or fails naming the process that holds it.
    pub fn acquire(run: &Path) -> Result<RunLock> {
        let path = run.join(LOCK_FILE);
        let me = std::process::id();
        for _ in 0..16 {
            let mut f = OpenOptions::new()
                .read(true)
                .write(true)
                .create(true)
                .truncate(false)
                .open(&path)
                .map_err(io(&path, "opening the run's lock file"))?;
            let mut text = String::new();
            let held = flock_exclusive(&f);
            // A pid and a newline; bounded, should the file be anything else.
            let _ = (&f).take(64).read_to_string(&mut text);
            let holder: Option<i32> = text.trim().parse().ok();
            match held {
                Ok(()) => {}
                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {
                    return Err(TrainError::Mismatch(format!(
                        "{} is being trained into by another process ({}; lock {}); wait for it to finish or choose another --out",
                        run.display(),
                        holder.map_or("pid unknown".to_string(), |p| format!("pid {p}")),
                        path.display()
                    )));
                }
                // No flock on this file system: fall back on the pid in the file.
                Err(_) => {
                    if let Some(p) = holder.filter(|&p| p != me as i32 && pid_alive(p)) {
                        return Err(TrainError::Mismatch(format!(
                            "{} is being trained into by another process (pid {p}; lock {})",
                            run.display(),
                            path.display()
                        )));
                    }
                }
            }
            // The previous holder may have removed the file between our open and our lock.
            if !same_file(&f, &path) {
                continue;
            }
            if let Some(p) = holder.filter(|&p| p != me as i32) {
                eprintln!(
                    "warning: taking over the stale lock {} of process {p}, which no longer runs there",
                    path.display()
                );
            }
            f.set_len(0)
                .and_then(|_| f.seek(std::io::SeekFrom::Start(0)))
                .and_then(|_| f.write_all(format!("{me}\n").as_bytes()))
                .and_then(|_| f.sync_all())
                .map_err(io(&path, "writing the lock file"))?;
            return Ok(RunLock {
                path,
                file: Some(f),
            });
        }
        Err(TrainError::Mismatch(format!(
            "{}: the lock file keeps changing; is another process training into {}?",
            path.display(),
            run.display()
        )))
    }

    /// The lock file.
    pub fn path(&self) -> &Path {
        &self.path
    }
}

impl Drop for RunLock {
    fn drop(&mut self) {
        // Removed while still locked, so no one can lock the file about to disappear and
        // believe they hold the run.
        let _ = std::fs::remove_file(&self.path);
        drop(self.file.take());
    }
}

/// `RUN/metrics.jsonl`, one JSON object per line, one `write` per line.
pub struct MetricsLog {
    path: PathBuf,
    file: File,
}

impl MetricsLog {
    /// A new, empty log (a fresh run; whatever a failed run left there is replaced).
    pub fn fresh(path: &Path) -> Result<MetricsLog> {
        let file = OpenOptions::new()
            .write(true)
            .create(true)
            .truncate(true)
            .open(path)
            .map_err(io(path, "creating the metrics log"))?;
        Ok(MetricsLog {
            path: path.to_path_buf(),
            file,
        })
    }

    /// The log of a resumed run: cut back to `iteration` (the checkpoint's, see [`cut_log`]),
    /// then appended to.
    pub fn resume(path: &Path, iteration: u64) -> Result<MetricsLog> {
        if path.exists() {
            cut_log(path, iteration)?;
        }
        let file = OpenOptions::new()
            .create(true)
            .append(true)
            .open(path)
            .map_err(io(path, "opening the metrics log"))?;
        Ok(MetricsLog {
            path: path.to_path_buf(),
            file,
        })
    }

    /// Appends `value` as one line, in one `write` call.
    pub fn write_line(&mut self, value: &serde_json::Value) -> Result<()> {
        let mut line = value.to_string().into_bytes();
        line.push(b'\n');
        let n = self.file.write(&line).map_err(io(&self.path, "writing"))?;
        if n < line.len() {
            // A short write (disk full): finish it if the system lets us; a partial last line
            // is dropped by the next resume.
            self.file
                .write_all(&line[n..])
                .map_err(io(&self.path, "writing"))?;
        }
        Ok(())
    }

    /// fsyncs the log.
    pub fn sync(&self) -> Result<()> {
        self.file.sync_data().map_err(io(&self.path, "syncing"))
    }
}

/// Whether a whole line (without its `\n`) of a metrics log is kept when the log is cut back to
/// `iteration`: a JSON object whose `iteration` is at most that.
fn keeps_line(line: &[u8], iteration: u64) -> bool {
    serde_json::from_slice::<serde_json::Value>(line)
        .ok()
        .and_then(|v| v.get("iteration").and_then(|i| i.as_u64()))
        .is_some_and(|i| i <= iteration)
}

/// The whole lines of a metrics log whose `iteration` is at most `iteration` (a partial last
/// line and lines that are not a JSON object with an iteration are dropped).
pub fn truncate_log(text: &[u8], iteration: u64) -> Vec<u8> {
    let mut out = Vec::with_capacity(text.len());
    let mut rest = text;
    while let Some(end) = rest.iter().position(|&b| b == b'\n') {
        let line = &rest[..=end];
        rest = &rest[end + 1..];
        if keeps_line(&line[..end], iteration) {
            out.extend_from_slice(line);
        }
    }
    out
}

/// Cuts the metrics log at `path` back to `iteration` as [`truncate_log`] does, reading it one
/// line at a time (a log of a million iterations is hundreds of MB): while every line is kept
/// nothing is written; from the first dropped line on, the kept lines go to a temporary file
/// that replaces the log atomically at the end. A line longer than
/// [`crate::limits::MAX_LINE_BYTES`] (no line lcsd writes; a corrupt file or a device) is
/// refused, naming the file, the line and the limit.
pub fn cut_log(path: &Path, iteration: u64) -> Result<()> {
    use crate::limits::{read_line_bounded, LineError, LineErrorKind, LineRead, MAX_LINE_BYTES};
    use std::io::{BufReader, BufWriter};
    let fs_err = |e: crate::tmpfile::FsError| TrainError::Io {
        path: e.path,
        action: e.action,
        err: e.err,
    };
    let reading = "reading the metrics log";
    let mut reader = BufReader::new(File::open(path).map_err(io(path, reading))?);
    let mut buf = Vec::new();
    // Bytes of the lines read so far while all were kept; then the rewrite.
    let mut kept: u64 = 0;
    let mut rewrite: Option<(crate::tmpfile::TempFile, BufWriter<File>)> = None;
    for line in 1.. {
        let newline = match read_line_bounded(&mut reader, &mut buf, MAX_LINE_BYTES)
            .map_err(io(path, reading))?
        {
            LineRead::Eof => break,
            LineRead::Line { newline } => newline,
            LineRead::TooLong => {
                let e = LineError {
                    line,
                    kind: LineErrorKind::TooLong {
                        limit: MAX_LINE_BYTES,
                        constant: "MAX_LINE_BYTES",
                    },
                };
                return Err(TrainError::Config {
                    path: path.to_path_buf(),
                    msg: format!(
                        "{e}: not a metrics log, or a corrupt one; move it away to resume"
                    ),
                });
            }
        };
        let keep = newline && keeps_line(&buf, iteration);
        match &mut rewrite {
            None if keep => kept += buf.len() as u64 + 1,
            None => {
                let (tmp, f) = crate::tmpfile::TempFile::create_for(path).map_err(fs_err)?;
                let mut w = BufWriter::new(f);
                let mut prefix = File::open(path).map_err(io(path, reading))?.take(kept);
                let copied =
                    std::io::copy(&mut prefix, &mut w).map_err(io(tmp.path(), "writing"))?;
                if copied != kept {
                    return Err(TrainError::Mismatch(format!(
                        "{}: the metrics log changed while it was being cut back",
                        path.display()
                    )));
                }
                rewrite = Some((tmp, w));
            }
            Some((tmp, w)) => {
                if keep {
                    w.write_all(&buf)
                        .and_then(|()| w.write_all(b"\n"))
                        .map_err(io(tmp.path(), "writing"))?;
                }
            }
        }
    }
    if let Some((tmp, w)) = rewrite {
        let f = w
            .into_inner()
            .map_err(|e| io(tmp.path(), "writing")(e.into_error()))?;
        f.sync_all().map_err(io(tmp.path(), "syncing"))?;
        drop(f);
        tmp.commit(path).map_err(fs_err)?;
        sync_dir(parent(path))?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ckpt(dir: &Path, iteration: u64) {
        std::fs::create_dir_all(dir).unwrap();
        std::fs::write(dir.join("model.safetensors"), format!("w{iteration}")).unwrap();
        std::fs::write(dir.join("checkpoint.json"), format!("{iteration}")).unwrap();
    }

    fn iteration(dir: &Path) -> u64 {
        std::fs::read_to_string(dir.join("checkpoint.json"))
            .unwrap()
            .parse()
            .unwrap()
    }

    fn names(run: &Path) -> Vec<String> {
        let mut v: Vec<String> = std::fs::read_dir(run)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        v.sort();
        v
    }

    /// Issue 10 item 2: every intermediate state of the swap is recovered to the newest
    /// complete checkpoint, and a fresh run refuses every state that holds a checkpoint.
    #[test]
    fn every_swap_state_recovers_item2() {
        // (setup, expected iteration after recovery)
        type Setup = fn(&Path);
        let cases: [(&str, Setup, Option<u64>); 8] = [
            ("S", |r| ckpt(&r.join(CKPT), 5), Some(5)),
            (
                "W",
                |r| {
                    ckpt(&r.join(CKPT), 5);
                    std::fs::create_dir_all(r.join(CKPT_NEW)).unwrap();
                    std::fs::write(r.join(CKPT_NEW).join("model.safetensors"), "part").unwrap();
                },
                Some(5),
            ),
            (
                "A",
                |r| {
                    ckpt(&r.join(CKPT), 5);
                    ckpt(&r.join(CKPT_NEW), 10);
                },
                Some(10),
            ),
            (
                "B",
                |r| {
                    ckpt(&r.join(CKPT_OLD), 5);
                    ckpt(&r.join(CKPT_NEW), 10);
                },
                Some(10),
            ),
            (
                "C",
                |r| {
                    ckpt(&r.join(CKPT_OLD), 5);
                    ckpt(&r.join(CKPT), 10);
                },
                Some(10),
            ),
            ("only ckpt.old", |r| ckpt(&r.join(CKPT_OLD), 5), Some(5)),
            ("only ckpt.new", |r| ckpt(&r.join(CKPT_NEW), 10), Some(10)),
            (
                "only a partial ckpt.new",
                |r| std::fs::create_dir_all(r.join(CKPT_NEW)).unwrap(),
                None,
            ),
        ];
        for (name, setup, want) in cases {
            let dir = tempfile::tempdir().unwrap();
            let run = dir.path();
            setup(run);
            // Readers see the newest complete checkpoint without changing anything.
            let before = names(run);
            let seen = newest_complete(run).map(|d| iteration(&d));
            assert_eq!(names(run), before, "{name}: a reader changed the folder");
            let fresh = check_fresh(run);
            assert_eq!(fresh.is_ok(), want.is_none(), "{name}: {fresh:?}");
            if let Err(e) = fresh {
                assert!(e.to_string().contains("--resume"), "{name}: {e}");
                assert_eq!(names(run), before, "{name}: a refused fresh run changed it");
            }
            let got = recover(run).unwrap();
            assert_eq!(got.as_ref().map(|d| iteration(d)), want, "{name}");
            if let Some(w) = want {
                assert_eq!(names(run), [CKPT], "{name}");
                assert!(seen.is_some(), "{name}");
                assert_eq!(
                    std::fs::read_to_string(run.join(CKPT).join("model.safetensors")).unwrap(),
                    format!("w{w}"),
                    "{name}: the weights must travel with their checkpoint.json"
                );
            } else {
                assert!(names(run).is_empty(), "{name}: {:?}", names(run));
            }
            // Recovery is idempotent.
            assert_eq!(recover(run).unwrap().map(|d| iteration(&d)), want, "{name}");
        }
        // A ckpt/ without checkpoint.json is not touched.
        let dir = tempfile::tempdir().unwrap();
        std::fs::create_dir_all(dir.path().join(CKPT)).unwrap();
        ckpt(&dir.path().join(CKPT_OLD), 5);
        let e = recover(dir.path()).unwrap_err().to_string();
        assert!(e.contains("without checkpoint.json"), "{e}");
        assert!(dir.path().join(CKPT_OLD).join("checkpoint.json").exists());
    }

    /// Publishing walks the states; a failed write leaves `ckpt/` as it was and no partial
    /// `ckpt.new/`.
    #[test]
    fn publish_swaps_and_cleans_up_after_a_failed_write_item2() {
        let dir = tempfile::tempdir().unwrap();
        let run = dir.path();
        let write = |it: u64| {
            move |d: &Path| -> Result<()> {
                std::fs::write(d.join("model.safetensors"), format!("w{it}")).unwrap();
                write_atomic(&d.join("checkpoint.json"), it.to_string().as_bytes())
            }
        };
        publish_checkpoint(run, write(1)).unwrap();
        assert_eq!(iteration(&run.join(CKPT)), 1);
        publish_checkpoint(run, write(2)).unwrap();
        assert_eq!(iteration(&run.join(CKPT)), 2);
        assert_eq!(names(run), [CKPT]);
        let e = publish_checkpoint(run, |d: &Path| {
            std::fs::write(d.join("model.safetensors"), "half").unwrap();
            Err(TrainError::Mismatch("disk full".into()))
        })
        .unwrap_err();
        assert!(e.to_string().contains("disk full"));
        assert_eq!(names(run), [CKPT]);
        assert_eq!(iteration(&run.join(CKPT)), 2);
    }

    /// Issue 10 item 5: the lock keeps a second holder out, is removed when released, and a
    /// dead process's lock is taken over.
    #[test]
    fn run_lock_keeps_a_second_process_out_item5() {
        let dir = tempfile::tempdir().unwrap();
        let lock = RunLock::acquire(dir.path()).unwrap();
        let text = std::fs::read_to_string(lock.path()).unwrap();
        assert_eq!(text.trim(), std::process::id().to_string());
        let e = RunLock::acquire(dir.path()).unwrap_err().to_string();
        assert!(
            e.contains("another process") && e.contains(&format!("pid {}", std::process::id())),
            "{e}"
        );
        drop(lock);
        assert!(!dir.path().join(LOCK_FILE).exists());
        // A stale lock: the pid of a process that has exited.
        let mut child = std::process::Command::new("true").spawn().unwrap();
        let dead = child.id();
        child.wait().unwrap();
        std::fs::write(dir.path().join(LOCK_FILE), format!("{dead}\n")).unwrap();
        let lock = RunLock::acquire(dir.path()).unwrap();
        let text = std::fs::read_to_string(lock.path()).unwrap();
        assert_eq!(text.trim(), std::process::id().to_string());
    }

    /// Issue 10 item 5: resume cuts the log back to the checkpoint's iteration and drops a
    /// partial last line; lines are whole.
    #[test]
    fn metrics_log_is_cut_back_on_resume_item5() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("metrics.jsonl");
        let mut log = MetricsLog::fresh(&p).unwrap();
        for i in 1..=6u64 {
            log.write_line(&serde_json::json!({"iteration": i, "loss": 1.0}))
                .unwrap();
        }
        drop(log);
        // A kill mid-line.
        let mut f = OpenOptions::new().append(true).open(&p).unwrap();
        f.write_all(b"{\"iteration\":7,\"lo").unwrap();
        drop(f);
        let mut log = MetricsLog::resume(&p, 4).unwrap();
        log.write_line(&serde_json::json!({"iteration": 5, "loss": 2.0}))
            .unwrap();
        let text = std::fs::read_to_string(&p).unwrap();
        let its: Vec<u64> = text
            .lines()
            .map(|l| {
                serde_json::from_str::<serde_json::Value>(l).unwrap()["iteration"]
                    .as_u64()
                    .unwrap()
            })
            .collect();
        assert_eq!(its, [1, 2, 3, 4, 5]);
        assert!(text.ends_with('\n'));
        // A fresh run replaces the log.
        drop(MetricsLog::fresh(&p).unwrap());
        assert_eq!(std::fs::read_to_string(&p).unwrap(), "");
    }

    /// Issue 10 item 9: resume reads the metrics log one bounded line at a time. It cuts it
    /// exactly as `truncate_log` does (left alone when every line is kept), refuses a line over
    /// `MAX_LINE_BYTES` or a device without end quickly, naming the file, the line and the
    /// constant, and leaves no temporary file behind.
    #[test]
    fn metrics_log_is_cut_in_bounded_lines_item9() {
        use crate::limits::MAX_LINE_BYTES;
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join(METRICS_FILE);
        let line = |i: u64| format!("{{\"iteration\":{i},\"loss\":1.0}}\n");
        let cases: Vec<String> = vec![
            (1..=5).map(line).collect(),
            (1..=9).map(line).collect(),
            format!("{}garbage\n{}{{\"iter", line(1), line(2)),
            format!("{}[1]\n\n{}{}", line(3), line(9), line(4)),
            String::new(),
        ];
        for text in &cases {
            std::fs::write(&p, text).unwrap();
            let before = std::fs::metadata(&p).unwrap().modified().unwrap();
            cut_log(&p, 5).unwrap();
            let got = std::fs::read(&p).unwrap();
            assert_eq!(got, truncate_log(text.as_bytes(), 5), "{text:?}");
            if got == text.as_bytes() {
                assert_eq!(std::fs::metadata(&p).unwrap().modified().unwrap(), before);
            }
            assert_eq!(names(dir.path()), [METRICS_FILE]);
        }
        // A long log streams through (the lines after the checkpoint dropped).
        let long: String = (1..=20_000).map(line).collect();
        std::fs::write(&p, &long).unwrap();
        drop(MetricsLog::resume(&p, 10_000).unwrap());
        assert_eq!(std::fs::read_to_string(&p).unwrap().lines().count(), 10_000);
        // One line over the limit: refused, the log left as it was.
        let mut text = line(1).into_bytes();
        text.extend(std::iter::repeat_n(b'x', MAX_LINE_BYTES + 1));
        text.push(b'\n');
        std::fs::write(&p, &text).unwrap();
        let t0 = std::time::Instant::now();
        let e = MetricsLog::resume(&p, 5).err().unwrap().to_string();
        assert!(t0.elapsed().as_secs() < 10, "{:?}", t0.elapsed());
        assert!(
            e.contains("metrics.jsonl: line 2: line longer than 16777216 bytes (MAX_LINE_BYTES in lcsd::limits)"),
            "{e}"
        );
        assert_eq!(std::fs::read(&p).unwrap(), text);
        assert_eq!(names(dir.path()), [METRICS_FILE]);
        // A symlink to /dev/zero.
        std::fs::remove_file(&p).unwrap();
        std::os::unix::fs::symlink("/dev/zero", &p).unwrap();
        let t0 = std::time::Instant::now();
        let e = MetricsLog::resume(&p, 5).err().unwrap().to_string();
        assert!(t0.elapsed().as_secs() < 10, "{:?}", t0.elapsed());
        assert!(e.contains("line 1: line longer than"), "{e}");
    }
}
