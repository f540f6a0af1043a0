//! The file reads of loading a checkpoint or a dataset, in one place, so that the web explorer
//! (built for `wasm32-unknown-unknown`, which has no file system) can serve them from files it
//! fetched over HTTP. On every other target these are `std::fs` and `Path::exists`, unchanged.
//!
//! On the web, [`insert`] stores a fetched file under its path (`sample_data/gotoseq-100/
//! manifest.json`); the readers then find it there, so `load data sample_data/gotoseq-100` is the
//! same command, with the same messages, in the browser as on the desktop.

#[cfg(not(target_arch = "wasm32"))]
pub use std::fs::{read, read_to_string};

/// Whether `path` names a file or a folder.
#[cfg(not(target_arch = "wasm32"))]
pub fn exists(path: &std::path::Path) -> bool {
    path.exists()
}

#[cfg(target_arch = "wasm32")]
pub use web::{contains, exists, insert, read, read_shared, read_to_string};

#[cfg(target_arch = "wasm32")]
mod web {
    use std::collections::BTreeMap;
    use std::io;
    use std::path::{Component, Path, PathBuf};
    use std::sync::{Arc, Mutex};

    static FILES: Mutex<BTreeMap<PathBuf, Arc<[u8]>>> = Mutex::new(BTreeMap::new());

    /// `a/./b/` -> `a/b` (fetched paths and typed paths compare equal).
    fn key(path: &Path) -> PathBuf {
        path.components()
            .filter(|c| !matches!(c, Component::CurDir))
            .collect()
    }

    fn files() -> std::sync::MutexGuard<'static, BTreeMap<PathBuf, Arc<[u8]>>> {
        FILES.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Stores the bytes of a fetched file under `path`.
    pub fn insert(path: impl AsRef<Path>, bytes: Vec<u8>) {
        files().insert(key(path.as_ref()), bytes.into());
    }

    /// Whether a file was stored under exactly `path`.
    pub fn contains(path: &Path) -> bool {
        files().contains_key(&key(path))
    }

    /// A stored file, or a folder holding one.
    pub fn exists(path: &Path) -> bool {
        let k = key(path);
        let f = files();
        f.contains_key(&k) || f.keys().any(|p| p.starts_with(&k))
    }

    fn not_found(path: &Path) -> io::Error {
        io::Error::new(
            io::ErrorKind::NotFound,
            format!(
                "{} was not fetched from the server (the web explorer reads files served next to the page)",
                path.display()
            ),
        )
    }

    /// The stored bytes, shared (the web's stand-in for a memory map).
    pub fn read_shared(path: &Path) -> io::Result<Arc<[u8]>> {
        files()
            .get(&key(path))
            .cloned()
            .ok_or_else(|| not_found(path))
    }

    pub fn read(path: impl AsRef<Path>) -> io::Result<Vec<u8>> {
        read_shared(path.as_ref()).map(|b| b.to_vec())
    }

    pub fn read_to_string(path: impl AsRef<Path>) -> io::Result<String> {
        let b = read_shared(path.as_ref())?;
        String::from_utf8(b.to_vec()).map_err(|e| io::Error::new(io::ErrorKind::InvalidData, e))
    }
}
