//! Setup shared by the integration tests: finding and running the `lcsd` binary, its output as
//! text, a file size limit that acts as a full disk, a child process killed when a test ends,
//! and checkpoint and folder copies. Each test file includes it with `mod common;` (it is not
//! a test target of its own) and uses what it needs, hence `dead_code` allowed here.
#![allow(dead_code)]

use std::path::Path;
use std::process::{Child, Command, Output};

/// The crate's root, where Cargo.toml is: the folder the tests run `lcsd` in.
pub fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

/// The `lcsd` binary cargo built for these tests, to be run in the crate's root (a test may
/// change that with `current_dir`).
pub fn lcsd_command() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_lcsd"));
    c.current_dir(root());
    c
}

/// Runs `lcsd ARGS` in the crate's root to the end, capturing its stdout and stderr.
pub fn lcsd(args: &[&str]) -> Output {
    lcsd_command().args(args).output().expect("run lcsd")
}

/// A run's stdout followed by its stderr, as text (for assertions and failure messages).
pub fn text(o: &Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

/// A path as an argument (the tests' paths are UTF-8).
pub fn p(x: &Path) -> &str {
    x.to_str().unwrap()
}

/// Limits the files `c` writes to `bytes` each, as a full disk would stop a write, and turns
/// off core dumps: with `kill` the process is killed by SIGXFSZ when it writes past the limit,
/// without it SIGXFSZ is ignored and the write fails (an error the process reports).
#[cfg(unix)]
pub fn limit_file_size(c: &mut Command, bytes: u64, kill: bool) {
    use std::os::unix::process::CommandExt;
    // SAFETY: only async-signal-safe calls between fork and exec.
    unsafe {
        c.pre_exec(move || {
            let none = libc::rlimit {
                rlim_cur: 0,
                rlim_max: 0,
            };
            let lim = libc::rlimit {
                rlim_cur: bytes,
                rlim_max: bytes,
            };
            libc::setrlimit(libc::RLIMIT_CORE, &none);
            libc::setrlimit(libc::RLIMIT_FSIZE, &lim);
            if !kill {
                libc::signal(libc::SIGXFSZ, libc::SIG_IGN);
            }
            Ok(())
        });
    }
}

/// A child process (a server, a terminal UI) killed and reaped when the test ends, passing or
/// not.
pub struct KillOnDrop(pub Child);

impl Drop for KillOnDrop {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// Records the current `model.safetensors` of checkpoint folder `ckpt` in its checkpoint.json,
/// as training would have: a test that swaps in other weights reaches the check after the hash.
pub fn rehash_weights(ckpt: &Path) {
    let path = ckpt.join("checkpoint.json");
    let mut m: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    m["weights"] =
        serde_json::json!([lcsd::train::WeightFile::of(ckpt, "model.safetensors").unwrap()]);
    std::fs::write(&path, serde_json::to_vec_pretty(&m).unwrap()).unwrap();
}

/// Copies the files of folder `from` (not its subfolders) into `to`, created if missing.
pub fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        std::fs::copy(e.path(), to.join(e.file_name())).unwrap();
    }
}
