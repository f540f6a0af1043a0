//! Setup shared by the integration tests: finding and running the `lcsd` binary, its output as
//! text, a file size limit that acts as a full disk, a child process killed when a test ends,
//! and checkpoint and folder copies. Each test file includes it with `mod common;` (it is not
//! a test target of its own) and uses what it needs, hence `dead_code` allowed here.
#![allow(dead_code)]

use std::path::Path;
use std::process::{Child, Command, Output};

/// The repository's root, where the workspace's Cargo.toml is: the folder the tests run `lcsd`
/// in. (These tests belong to the binary's package, `ui/`, one folder below.)
pub fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("ui/ has a parent")
}

/// The `lcsd` binary cargo built for these tests, to be run in the repository's root (a test may
/// change that with `current_dir`).
pub fn lcsd_command() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_lcsd"));
    c.current_dir(root());
    c
}

/// Runs `lcsd ARGS` in the repository's root to the end, capturing its stdout and stderr.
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

/// A small but complete evaluation summary.json (3 codes, 2 words), with `edit` applied: the
/// fixture of the report and limits tests.
pub fn eval_summary_json(edit: impl Fn(&mut serde_json::Value)) -> serde_json::Value {
    let counts = vec![vec![3u64, 0], vec![1, 5], vec![0, 0]];
    let per_code: Vec<u64> = counts.iter().map(|r| r.iter().sum()).collect();
    let mut v = serde_json::json!({
        "format": lcsd::eval::rollout::SUMMARY_FORMAT,
        "version": lcsd::eval::rollout::SUMMARY_VERSION,
        "checkpoint": "run/ckpt", "method": "lcsd", "train_iteration": 10,
        "level": "BabyAI-GoToSeq-v0", "trained_level": "BabyAI-GoToSeq-v0", "episodes": 2,
        "seed": 0, "first_seed": 1_000_000_000u64, "seed_rule": "test",
        "sampler": serde_json::to_value(lcsd::model::SamplerSpec::default()).unwrap(),
        "sampler_name": "DDIM-10", "chunk": 1, "threads": 1, "successes": 1,
        "success_rate": 0.5, "ci95": [0.1, 0.9],
        "outcomes": {"success": 1, "failure": 1, "truncated": 0},
        "mean_return": 0.5, "mean_steps": 3.0, "mean_steps_success": 3.0,
        "codebook": serde_json::to_value(lcsd::eval::codebook_stats(&per_code)).unwrap(),
        "skill_word_mi_bits": 0.5,
        "skill_word_map": {"num_codes": 3, "words": ["red", "ball"], "counts": counts},
        "stop_words": ["the"], "not_applicable": null, "elapsed_s": 1.0,
        "episodes_per_s": 2.0, "steps_per_s": 6.0, "lcsd_version": "0",
    });
    edit(&mut v);
    v
}
