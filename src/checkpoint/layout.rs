//! Where a checkpoint's files are: the folder names of a run and the file names inside a
//! checkpoint folder, and the one rule that turns what a user gives (a run folder `RUN` or a
//! checkpoint folder `RUN/ckpt`) into the checkpoint folder.
//!
//! ```text
//! RUN/ckpt/model.safetensors      weights + codebook state (the model configuration in the metadata)
//! RUN/ckpt/optimizer.safetensors  AdamW moments (for `train --resume`; snapshots have none)
//! RUN/ckpt/checkpoint.json        method, text encoder, dataset, training configuration,
//!                                 iteration, hashes of the weight files (written last)
//! RUN/ckpt.new/, RUN/ckpt.old/    the two sides of an interrupted checkpoint swap
//! ```
//!
//! [`candidate_dirs`] and [`candidate_files`] are pure path functions (the web build, which
//! fetches files before anything can look at them, uses them); [`resolve_dir`] picks the first
//! candidate that holds a `checkpoint.json` through [`crate::vfs`].

use std::path::{Path, PathBuf};

/// The checkpoint folder of a run.
pub const CKPT: &str = "ckpt";
/// Where a new checkpoint is written before it is swapped in.
pub const CKPT_NEW: &str = "ckpt.new";
/// Where the previous checkpoint waits during the swap.
pub const CKPT_OLD: &str = "ckpt.old";
/// The description of a checkpoint folder (its presence makes the folder complete).
pub const META_FILE: &str = "checkpoint.json";
/// The weights.
pub const MODEL_FILE: &str = "model.safetensors";
/// The optimizer state.
pub const OPTIMIZER_FILE: &str = "optimizer.safetensors";

/// The folders that may be the checkpoint folder of `path`, in the order they are tried:
/// `path` itself (a checkpoint folder given directly), then its `ckpt/`, then the newest complete
/// side of an interrupted swap (`ckpt.new/`, then `ckpt.old/`).
pub fn candidate_dirs(path: &Path) -> [PathBuf; 4] {
    [
        path.to_path_buf(),
        path.join(CKPT),
        path.join(CKPT_NEW),
        path.join(CKPT_OLD),
    ]
}

/// The files a reader of the checkpoint at `path` needs, each with its candidates in the order
/// of [`candidate_dirs`]: `[checkpoint.json candidates, model.safetensors candidates]`. The first
/// candidate of each group that exists is the file.
pub fn candidate_files(path: &Path) -> Vec<Vec<PathBuf>> {
    [META_FILE, MODEL_FILE]
        .iter()
        .map(|f| candidate_dirs(path).iter().map(|d| d.join(f)).collect())
        .collect()
}

/// A run folder or a checkpoint folder -> the checkpoint folder: the first of
/// [`candidate_dirs`] holding `checkpoint.json`, else `path/ckpt` (which then does not hold
/// one). Changes nothing; `train --resume` repairs an interrupted swap first.
pub fn resolve_dir(path: &Path) -> PathBuf {
    candidate_dirs(path)
        .into_iter()
        .find(|d| crate::vfs::exists(&d.join(META_FILE)))
        .unwrap_or_else(|| path.join(CKPT))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_run_folder_and_its_ckpt_folder_resolve_to_the_same_files_item1() {
        let dir = tempfile::tempdir().unwrap();
        let run = dir.path();
        // Nothing there yet: the run's ckpt/ (without a description).
        assert_eq!(resolve_dir(run), run.join(CKPT));
        std::fs::create_dir_all(run.join(CKPT_OLD)).unwrap();
        std::fs::write(run.join(CKPT_OLD).join(META_FILE), "{}").unwrap();
        assert_eq!(resolve_dir(run), run.join(CKPT_OLD));
        std::fs::create_dir_all(run.join(CKPT)).unwrap();
        std::fs::write(run.join(CKPT).join(META_FILE), "{}").unwrap();
        assert_eq!(resolve_dir(run), run.join(CKPT));
        assert_eq!(resolve_dir(&run.join(CKPT)), run.join(CKPT));
        let files = candidate_files(run);
        assert_eq!(files.len(), 2);
        assert_eq!(files[0][0], run.join(META_FILE));
        assert_eq!(files[0][1], run.join("ckpt/checkpoint.json"));
        assert_eq!(files[1][1], run.join("ckpt/model.safetensors"));
        assert!(files.iter().all(|g| g.len() == 4));
    }
}
