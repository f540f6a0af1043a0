//! Temporary files beside their destination, as lcsd's atomic writers make them, and the checks
//! that keep them from piling up or from being made too late.
//!
//! A file is written as `.NAME.tmp.PID.N` in its destination's folder (NAME the destination's
//! file name, PID the writer's process id, N a per-process counter) and renamed over the
//! destination once complete, so a reader never sees half a file.
//!
//! * [`TempFile`] removes its file when dropped unless [`TempFile::commit`] renamed it into
//!   place: a write error (a full disk) leaves nothing behind.
//! * [`sweep_stale`] removes the temporary files that processes which no longer run left in a
//!   folder (a killed `lcsd gen` leaves its whole data file), saying so on stderr. A process
//!   counts as gone when `/proc/PID` does not exist; without `/proc` (not Linux) nothing is
//!   removed. (A writer in another PID namespace sharing the folder would look gone too: lcsd
//!   does not support two containers writing one folder.)
//! * [`check_writable_dir`] and [`check_writable_file`] create (and remove) a probe file where a
//!   command will write, so that an unwritable output fails before the work, not after it.

use std::fs::{File, OpenOptions};
use std::io::{self, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

/// An operating-system error on `path`, with what was being done. (The I/O error is part of
/// the message, not a separate `source`, so that an error chain does not print it twice.)
#[derive(Debug, thiserror::Error)]
#[error("{}: {action}: {err}", path.display())]
pub struct FsError {
    pub path: PathBuf,
    pub action: &'static str,
    pub err: io::Error,
}

impl FsError {
    fn new(path: &Path, action: &'static str, err: io::Error) -> Self {
        FsError {
            path: path.to_path_buf(),
            action,
            err,
        }
    }
}

/// What sits between the destination's name and the pid.
const MARK: &str = ".tmp.";

static COUNTER: AtomicU64 = AtomicU64::new(0);

/// The folder of `path` (`.` for a bare file name).
pub fn parent(path: &Path) -> &Path {
    match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    }
}

/// A temporary file for a destination, removed when dropped unless committed.
#[derive(Debug)]
pub struct TempFile {
    path: PathBuf,
    armed: bool,
}

impl TempFile {
    /// Creates a new, empty temporary file for `dest`, in `dest`'s folder (which must exist).
    pub fn create_for(dest: &Path) -> Result<(TempFile, File), FsError> {
        let dir = parent(dest);
        let name = dest
            .file_name()
            .map_or_else(|| "file".into(), |n| n.to_string_lossy().into_owned());
        loop {
            let path = dir.join(format!(
                ".{name}{MARK}{}.{}",
                std::process::id(),
                COUNTER.fetch_add(1, Ordering::Relaxed)
            ));
            match OpenOptions::new().write(true).create_new(true).open(&path) {
                Ok(f) => return Ok((TempFile { path, armed: true }, f)),
                Err(e) if e.kind() == io::ErrorKind::AlreadyExists => continue,
                Err(e) => return Err(FsError::new(&path, "creating a temporary file", e)),
            }
        }
    }

    /// The temporary file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Renames the file over `dest` (fsync its folder with [`sync_dir`] to make that durable).
    pub fn commit(mut self, dest: &Path) -> Result<(), FsError> {
        std::fs::rename(&self.path, dest)
            .map_err(|e| FsError::new(dest, "renaming into place", e))?;
        self.armed = false;
        Ok(())
    }
}

impl Drop for TempFile {
    fn drop(&mut self) {
        if self.armed {
            let _ = std::fs::remove_file(&self.path);
        }
    }
}

/// fsyncs a folder, so that the renames and creations in it are durable (a no-op where folders
/// cannot be opened as files).
pub fn sync_dir(dir: &Path) -> Result<(), FsError> {
    #[cfg(unix)]
    File::open(dir)
        .and_then(|d| d.sync_all())
        .map_err(|e| FsError::new(dir, "syncing the folder", e))?;
    #[cfg(not(unix))]
    let _ = dir;
    Ok(())
}

/// Writes `bytes` to `path` atomically and durably: a [`TempFile`] beside it (removed again if
/// anything fails), fsync, rename, fsync of the folder.
// On wasm32 (the web explorer, which never writes files) `File` is a stub without `Drop`.
#[cfg_attr(target_arch = "wasm32", allow(clippy::drop_non_drop))]
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), FsError> {
    let (tmp, mut f) = TempFile::create_for(path)?;
    f.write_all(bytes)
        .map_err(|e| FsError::new(tmp.path(), "writing", e))?;
    f.sync_all()
        .map_err(|e| FsError::new(tmp.path(), "syncing", e))?;
    drop(f);
    tmp.commit(path)?;
    sync_dir(parent(path))
}

/// The pid in a temporary file name of this module's scheme (`.NAME.tmp.PID.N`), if it is one.
pub fn temp_owner(file_name: &str) -> Option<u32> {
    let digits = |s: &str| !s.is_empty() && s.bytes().all(|b| b.is_ascii_digit());
    let rest = file_name.strip_prefix('.')?;
    let (rest, n) = rest.rsplit_once('.')?;
    let (rest, pid) = rest.rsplit_once('.')?;
    let name = rest.strip_suffix(&MARK[..MARK.len() - 1])?;
    if name.is_empty() || !digits(n) || !digits(pid) {
        return None;
    }
    pid.parse().ok()
}

/// Whether process `pid` is known not to run: `/proc` is there and `/proc/PID` is not.
fn known_gone(pid: u32) -> bool {
    if pid == std::process::id() {
        return false;
    }
    let proc = Path::new("/proc");
    proc.join("self").exists() && !proc.join(pid.to_string()).exists()
}

/// Removes the temporary files of this module's scheme in `dir` whose process no longer runs,
/// printing a line on stderr for each, and returns them. A folder that cannot be read holds
/// nothing to remove; a file that cannot be removed is reported and left.
pub fn sweep_stale(dir: &Path) -> Vec<PathBuf> {
    let mut removed = Vec::new();
    let Ok(entries) = std::fs::read_dir(dir) else {
        return removed;
    };
    for e in entries.flatten() {
        let name = e.file_name();
        let Some(pid) = name.to_str().and_then(temp_owner) else {
            continue;
        };
        if !e.file_type().is_ok_and(|t| t.is_file()) || !known_gone(pid) {
            continue;
        }
        let path = e.path();
        let bytes = e.metadata().map_or(0, |m| m.len());
        match std::fs::remove_file(&path) {
            Ok(()) => {
                eprintln!(
                    "note: removed {} ({bytes} bytes), a temporary file left by process {pid}, which no longer runs",
                    path.display()
                );
                removed.push(path);
            }
            Err(err) => eprintln!(
                "warning: cannot remove {}, a temporary file left by process {pid}: {err}",
                path.display()
            ),
        }
    }
    removed
}

/// Creates the folder `dir` (and its parents) if needed and checks that a file can be created
/// in it, by creating and removing a temporary file there.
pub fn check_writable_dir(dir: &Path) -> Result<(), FsError> {
    if dir.exists() && !dir.is_dir() {
        return Err(FsError::new(
            dir,
            "checking the output folder",
            io::Error::new(io::ErrorKind::NotADirectory, "not a folder"),
        ));
    }
    std::fs::create_dir_all(dir).map_err(|e| FsError::new(dir, "creating the output folder", e))?;
    let (tmp, f) = TempFile::create_for(&dir.join("write-check"))
        .map_err(|e| FsError::new(dir, "creating a file in the output folder", e.err))?;
    drop(f);
    drop(tmp);
    Ok(())
}

/// Checks that the file `path` can be written: its folder exists and a file can be created in
/// it, and `path` is not a folder. Nothing is created.
pub fn check_writable_file(path: &Path) -> Result<(), FsError> {
    if path.is_dir() {
        return Err(FsError::new(
            path,
            "checking the output file",
            io::Error::new(io::ErrorKind::IsADirectory, "is a folder"),
        ));
    }
    let (tmp, f) = TempFile::create_for(path)
        .map_err(|e| FsError::new(path, "creating a file beside the output file", e.err))?;
    drop(f);
    drop(tmp);
    Ok(())
}

/// For the writers' tests (issue 10 item 11): runs the child process that `configure` sets up
/// (this test binary again, told to write `dest` in a loop), stops it (SIGSTOP) until it is
/// caught with one of its temporary files in `dir`, kills it (SIGKILL), and returns that
/// temporary file, left behind as a kill leaves it.
#[cfg(all(test, unix))]
pub(crate) fn kill_writer_mid_write(
    dir: &Path,
    dest: &Path,
    configure: impl FnOnce(&mut std::process::Command),
) -> PathBuf {
    let mut cmd = std::process::Command::new(std::env::current_exe().unwrap());
    cmd.stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null());
    configure(&mut cmd);
    let mut child = cmd.spawn().unwrap();
    let pid = child.id() as libc::pid_t;
    let prefix = format!(".{}{MARK}", dest.file_name().unwrap().to_string_lossy());
    let t0 = std::time::Instant::now();
    let found = loop {
        assert!(
            t0.elapsed().as_secs() < 120,
            "the child writer never showed a temporary file"
        );
        let mut status = 0;
        // SAFETY: signalling and waiting for our own child, not yet reaped.
        unsafe {
            libc::kill(pid, libc::SIGSTOP);
            libc::waitpid(pid, &mut status, libc::WUNTRACED);
        }
        assert!(
            libc::WIFSTOPPED(status),
            "the child writer ended (wait status {status})"
        );
        let tmp = std::fs::read_dir(dir).unwrap().flatten().find_map(|e| {
            let name = e.file_name().to_string_lossy().into_owned();
            (name.starts_with(&prefix) && temp_owner(&name) == Some(child.id())).then(|| e.path())
        });
        if let Some(t) = tmp {
            break t;
        }
        // SAFETY: as above.
        unsafe { libc::kill(pid, libc::SIGCONT) };
        std::thread::sleep(std::time::Duration::from_millis(2));
    };
    child.kill().unwrap();
    child.wait().unwrap();
    assert!(found.exists(), "{}", found.display());
    found
}

#[cfg(test)]
mod tests {
    use super::*;

    fn names(dir: &Path) -> Vec<String> {
        let mut v: Vec<String> = std::fs::read_dir(dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        v.sort();
        v
    }

    #[test]
    fn temp_names_parse_back_to_their_pid_item11() {
        let dir = tempfile::tempdir().unwrap();
        let (tmp, _f) = TempFile::create_for(&dir.path().join("data.safetensors")).unwrap();
        let name = tmp
            .path()
            .file_name()
            .unwrap()
            .to_str()
            .unwrap()
            .to_string();
        assert!(name.starts_with(".data.safetensors.tmp."), "{name}");
        assert_eq!(temp_owner(&name), Some(std::process::id()));
        assert_eq!(temp_owner(".data.safetensors.tmp.123.4"), Some(123));
        assert_eq!(temp_owner(".a.b.tmp.7.0"), Some(7));
        for not in [
            "data.safetensors.tmp.123.4",
            ".data.safetensors.tmp.123",
            ".data.safetensors.tmp.x.4",
            ".data.safetensors.tmp.1.",
            ".tmp.1.2",
            ".data.safetensors.123.4",
            "manifest.json",
        ] {
            assert_eq!(temp_owner(not), None, "{not}");
        }
    }

    /// Issue 10 item 11: a dead process's temporary files are removed, a live one's (this
    /// process's, and those of a process still running) and other files are kept.
    #[test]
    fn sweep_removes_only_dead_processes_temp_files_item11() {
        if !Path::new("/proc/self").exists() {
            return; // Not Linux: nothing is ever removed (checked below for the live case).
        }
        let dir = tempfile::tempdir().unwrap();
        let mut child = std::process::Command::new("true").spawn().unwrap();
        let dead = child.id();
        child.wait().unwrap();
        let mut live = std::process::Command::new("sleep")
            .arg("30")
            .spawn()
            .unwrap();
        let stale = format!(".data.safetensors.tmp.{dead}.0");
        let running = format!(".data.safetensors.tmp.{}.0", live.id());
        let mine = format!(".manifest.json.tmp.{}.3", std::process::id());
        for n in [&stale, &running, &mine, &"manifest.json".to_string()] {
            std::fs::write(dir.path().join(n), "x").unwrap();
        }
        // A folder of that name is not a temporary file.
        std::fs::create_dir(dir.path().join(format!(".x.tmp.{dead}.1"))).unwrap();
        let removed = sweep_stale(dir.path());
        let _ = live.kill();
        let _ = live.wait();
        assert_eq!(removed, [dir.path().join(&stale)]);
        let mut want = vec![
            running,
            mine,
            "manifest.json".to_string(),
            format!(".x.tmp.{dead}.1"),
        ];
        want.sort();
        assert_eq!(names(dir.path()), want);
    }

    /// Issue 10 item 11: a failed write leaves no temporary file, and an existing destination
    /// is left as it was.
    #[test]
    fn a_failed_write_leaves_no_temp_file_item11() {
        let dir = tempfile::tempdir().unwrap();
        let dest = dir.path().join("summary.json");
        std::fs::write(&dest, "old").unwrap();
        {
            let (tmp, mut f) = TempFile::create_for(&dest).unwrap();
            f.write_all(b"half").unwrap();
            assert!(tmp.path().exists());
            // An error before the commit: the guard is dropped.
        }
        assert_eq!(names(dir.path()), ["summary.json"]);
        assert_eq!(std::fs::read_to_string(&dest).unwrap(), "old");
        // The rename fails (the destination is a non-empty folder): the temporary file goes.
        let blocked = dir.path().join("blocked");
        std::fs::create_dir_all(blocked.join("inside")).unwrap();
        let e = write_atomic(&blocked, b"new").unwrap_err();
        assert_eq!(e.action, "renaming into place", "{e}");
        assert_eq!(names(dir.path()), ["blocked", "summary.json"]);
        write_atomic(&dest, b"new").unwrap();
        assert_eq!(std::fs::read_to_string(&dest).unwrap(), "new");
        assert_eq!(names(dir.path()), ["blocked", "summary.json"]);
    }

    /// Issue 10 item 13: the probes fail at once on a file where a folder is expected, and
    /// leave nothing behind when they pass.
    #[test]
    fn writability_probes_item13() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("a/b");
        check_writable_dir(&out).unwrap();
        assert!(out.is_dir());
        assert!(names(&out).is_empty());
        let file = dir.path().join("file");
        std::fs::write(&file, "x").unwrap();
        let e = check_writable_dir(&file.join("sub")).unwrap_err();
        assert!(e.to_string().contains("file/sub"), "{e}");
        let e = check_writable_dir(&file).unwrap_err();
        assert!(e.to_string().contains("not a folder"), "{e}");
        check_writable_file(&out.join("report.json")).unwrap();
        assert!(names(&out).is_empty());
        let e = check_writable_file(&out).unwrap_err();
        assert!(e.to_string().contains("is a folder"), "{e}");
        let e = check_writable_file(&dir.path().join("missing/report.json")).unwrap_err();
        assert!(e.to_string().contains("missing"), "{e}");
    }
}
