//! Where the bundled sample data is: the checkpoint `ckpt-gotoseq`, the dataset `gotoseq-100`
//! and the showcase snapshots that `lcsd` (no arguments), `lcsd gui` and `lcsd showcase` open.
//!
//! A front end started anywhere should find them, not only in the repository root, so
//! [`locate`] looks, in order, at:
//! 1. `$LCSD_SAMPLE_DATA` (when set, only there: an explicit choice is not second-guessed);
//! 2. `sample_data/` in the current folder and in each folder above it (a shell inside the
//!    checkout);
//! 3. `sample_data/` beside the executable and above it (`target/release/lcsd` inside a
//!    checkout), and `share/lcsd/sample_data/` above it (an installed layout: `PREFIX/bin/lcsd`
//!    with `PREFIX/share/lcsd/sample_data`);
//! 4. the checkout the binary was built from (`cargo install --path .` keeps it there).
//!
//! A folder counts when it holds the sample checkpoint or dataset. When none does, the error
//! lists every place looked, for the front end to show in its own window.

use std::path::{Path, PathBuf};

/// The sample checkpoint's folder name inside the sample data folder.
pub const CHECKPOINT: &str = "ckpt-gotoseq";
/// The sample dataset's folder name inside the sample data folder.
pub const DATASET: &str = "gotoseq-100";
/// The environment variable that names the sample data folder.
pub const ENV: &str = "LCSD_SAMPLE_DATA";

/// The sample data folder found, with what it holds.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct SampleData {
    pub dir: PathBuf,
    /// `dir/ckpt-gotoseq`, when present.
    pub checkpoint: Option<PathBuf>,
    /// `dir/gotoseq-100`, when present.
    pub dataset: Option<PathBuf>,
}

impl SampleData {
    fn at(dir: &Path) -> Option<SampleData> {
        let ck = dir.join(CHECKPOINT);
        let ds = dir.join(DATASET);
        let checkpoint = ck
            .join(crate::checkpoint::layout::META_FILE)
            .is_file()
            .then_some(ck);
        let dataset = ds.join("manifest.json").is_file().then_some(ds);
        (checkpoint.is_some() || dataset.is_some()).then(|| SampleData {
            dir: dir.to_path_buf(),
            checkpoint,
            dataset,
        })
    }

    /// `dir/snapshots`, when present.
    pub fn snapshots(&self) -> Option<PathBuf> {
        let p = self.dir.join("snapshots");
        p.is_dir().then_some(p)
    }
}

/// Nothing found: every folder looked at, in order.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct NotFound {
    pub looked: Vec<PathBuf>,
}

impl NotFound {
    /// Lines for a person: where we looked and how to go on.
    pub fn lines(&self) -> Vec<String> {
        let mut out = vec![format!(
            "no sample data found (looked for {CHECKPOINT}/ or {DATASET}/ in):"
        )];
        out.extend(self.looked.iter().map(|p| format!("  {}", p.display())));
        out.push(format!(
            "load your own: `load checkpoint PATH` and `load data PATH`, or set {ENV}=DIR"
        ));
        out
    }
}

/// The candidate folders, in the order [`locate`] tries them (duplicates removed).
pub fn candidates() -> Vec<PathBuf> {
    let mut c: Vec<PathBuf> = Vec::new();
    if let Some(dir) = std::env::var_os(ENV) {
        return vec![PathBuf::from(dir)];
    }
    if let Ok(cwd) = std::env::current_dir() {
        c.extend(cwd.ancestors().map(|a| a.join("sample_data")));
    }
    if let Some(exe_dir) = std::env::current_exe()
        .ok()
        .and_then(|e| e.canonicalize().ok())
        .and_then(|e| e.parent().map(Path::to_path_buf))
    {
        for a in exe_dir.ancestors() {
            c.push(a.join("sample_data"));
            c.push(a.join("share/lcsd/sample_data"));
        }
    }
    c.push(Path::new(env!("CARGO_MANIFEST_DIR")).join("sample_data"));
    let mut seen = std::collections::HashSet::new();
    c.retain(|p| seen.insert(p.clone()));
    c
}

/// The first candidate folder that holds the sample checkpoint or dataset.
pub fn locate() -> Result<SampleData, NotFound> {
    locate_in(&candidates())
}

/// [`locate`] over given candidates.
pub fn locate_in(candidates: &[PathBuf]) -> Result<SampleData, NotFound> {
    candidates
        .iter()
        .find_map(|d| SampleData::at(d))
        .ok_or_else(|| NotFound {
            looked: candidates.to_vec(),
        })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_first_folder_holding_the_sample_wins_and_misses_list_every_place_item1() {
        let t = tempfile::tempdir().unwrap();
        let empty = t.path().join("a/sample_data");
        let real = t.path().join("b/sample_data");
        std::fs::create_dir_all(&empty).unwrap();
        std::fs::create_dir_all(real.join(DATASET)).unwrap();
        std::fs::write(real.join(DATASET).join("manifest.json"), "{}").unwrap();
        let found = locate_in(&[empty.clone(), real.clone()]).unwrap();
        assert_eq!(found.dir, real);
        assert_eq!(found.dataset, Some(real.join(DATASET)));
        assert_eq!(found.checkpoint, None);
        let miss = locate_in(std::slice::from_ref(&empty)).unwrap_err();
        let text = miss.lines().join("\n");
        assert!(text.contains(&empty.display().to_string()), "{text}");
        assert!(text.contains("load checkpoint PATH"), "{text}");
    }

    #[test]
    fn the_repository_sample_is_found_from_anywhere_item1() {
        // The build's own checkout is always a candidate, whatever the current folder is.
        let c = candidates();
        let repo = Path::new(env!("CARGO_MANIFEST_DIR")).join("sample_data");
        if std::env::var_os(ENV).is_none() {
            assert!(c.contains(&repo), "{c:?}");
            let found = locate().unwrap();
            assert!(
                found.checkpoint.is_some() && found.dataset.is_some(),
                "{found:?}"
            );
        }
    }
}
