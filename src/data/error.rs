//! The typed error of the dataset layer.
//!
//! Every variant names the file it concerns and, where it applies, the tensor and what was
//! expected, so that a message alone tells a user what is wrong with a dataset directory.

use std::path::PathBuf;

/// Everything that can go wrong while writing, opening or validating a dataset.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum DataError {
    /// An operating-system error on `path`. (The OS error is part of the message, not a
    /// separate `source`, so that an error chain printed whole, `{:#}`, says it once.)
    #[error("{}: I/O error while {action}: {err}", .path.display())]
    Io {
        /// The file or directory concerned.
        path: PathBuf,
        /// What was being done ("reading", "writing", "renaming", ...).
        action: &'static str,
        /// The underlying error.
        err: std::io::Error,
    },

    /// A file the dataset needs does not exist.
    #[error("{}: missing {what}", .path.display())]
    MissingFile {
        /// The path that was expected.
        path: PathBuf,
        /// What the file is, and what its absence usually means.
        what: &'static str,
    },

    /// The manifest is not valid JSON or lacks fields.
    #[error("{}: invalid manifest JSON: {err}", .path.display())]
    ManifestJson {
        /// The manifest path.
        path: PathBuf,
        /// The parse error (in the message, not a separate `source`, like [`DataError::Io`]).
        err: serde_json::Error,
    },

    /// The manifest's `format` field is not `"lcsd-dataset"`.
    #[error("{}: field `format` is {found}, expected \"{expected}\"", .path.display())]
    WrongFormat {
        /// The manifest path.
        path: PathBuf,
        /// The value found (as JSON).
        found: String,
        /// The expected format name.
        expected: &'static str,
    },

    /// The manifest's `version` is not one this build reads.
    #[error(
        "{}: unsupported dataset version {found} (this build reads version {supported})",
        .path.display()
    )]
    UnsupportedVersion {
        /// The manifest path.
        path: PathBuf,
        /// The version found (as JSON).
        found: String,
        /// The version this build reads.
        supported: u32,
    },

    /// The manifest parses but is internally inconsistent.
    #[error("{}: invalid manifest: {reason}", .path.display())]
    InvalidManifest {
        /// The manifest path.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },

    /// The data file's size differs from the size the manifest records.
    #[error(
        "{}: file is {found} bytes but the manifest records {expected} bytes (truncated or replaced)",
        .path.display()
    )]
    SizeMismatch {
        /// The data file path.
        path: PathBuf,
        /// Size recorded in the manifest.
        expected: u64,
        /// Size on disk.
        found: u64,
    },

    /// The data file's SHA-256 differs from the hash the manifest records.
    #[error(
        "{}: SHA-256 {found} does not match the manifest's data_sha256 {expected} (corrupted or replaced data file)",
        .path.display()
    )]
    HashMismatch {
        /// The data file path.
        path: PathBuf,
        /// Hash recorded in the manifest.
        expected: String,
        /// Hash of the file on disk.
        found: String,
    },

    /// The data file is not a well-formed safetensors file.
    #[error("{}: not a valid safetensors file: {reason}", .path.display())]
    SafeTensors {
        /// The data file path.
        path: PathBuf,
        /// What the safetensors parser reported.
        reason: String,
    },

    /// A required tensor is absent.
    #[error("{}: missing tensor `{tensor}` (expected {expected})", .path.display())]
    MissingTensor {
        /// The data file path.
        path: PathBuf,
        /// The tensor name.
        tensor: String,
        /// The dtype and shape that were expected.
        expected: String,
    },

    /// A tensor has the wrong element type.
    #[error("{}: tensor `{tensor}` has dtype {found}, expected {expected}", .path.display())]
    WrongDtype {
        /// The data file path.
        path: PathBuf,
        /// The tensor name.
        tensor: String,
        /// The accepted dtype(s).
        expected: String,
        /// The dtype found.
        found: String,
    },

    /// A tensor has the wrong shape.
    #[error("{}: tensor `{tensor}` has shape {found:?}, expected {expected}", .path.display())]
    WrongShape {
        /// The data file path.
        path: PathBuf,
        /// The tensor name.
        tensor: String,
        /// The expected shape, in words.
        expected: String,
        /// The shape found.
        found: Vec<usize>,
    },

    /// An offsets tensor does not start at 0, decreases, or does not end at the array length.
    #[error("{}: tensor `{tensor}`: {reason}", .path.display())]
    InvalidOffsets {
        /// The data file path.
        path: PathBuf,
        /// The tensor name.
        tensor: String,
        /// What is wrong.
        reason: String,
    },

    /// A tensor holds a value outside its domain (an action >= 7, a direction >= 4, ...).
    #[error(
        "{}: tensor `{tensor}`: value {value} at index {index} is out of range (expected {expected})",
        .path.display()
    )]
    InvalidValue {
        /// The data file path.
        path: PathBuf,
        /// The tensor name.
        tensor: String,
        /// Flat index of the first bad element.
        index: usize,
        /// The bad value.
        value: u64,
        /// The accepted range.
        expected: String,
    },

    /// An episode's instruction bytes are not valid UTF-8.
    #[error(
        "{}: tensor `instructions`: instruction of episode {episode} (bytes {start}..{end}) is not valid UTF-8",
        .path.display()
    )]
    InvalidUtf8 {
        /// The data file path.
        path: PathBuf,
        /// The episode index.
        episode: usize,
        /// Start byte offset in `instructions`.
        start: usize,
        /// End byte offset (exclusive) in `instructions`.
        end: usize,
    },

    /// The manifest and the data file disagree.
    #[error(
        "{}: manifest records {field} = {manifest} but {} holds {data}",
        .path.display(),
        .data_path.display()
    )]
    ManifestMismatch {
        /// The manifest path.
        path: PathBuf,
        /// The data file path.
        data_path: PathBuf,
        /// The field that disagrees.
        field: String,
        /// The manifest's value.
        manifest: String,
        /// The data file's value.
        data: String,
    },

    /// An episode given to the writer is malformed.
    #[error("episode {index}: {reason}")]
    InvalidEpisode {
        /// Index of the episode in the order it was pushed.
        index: usize,
        /// What is wrong.
        reason: String,
    },

    /// A training seed lies in the evaluation seed range.
    #[error(
        "{}: training seed {seed} lies in the evaluation seed range {start}..{end}; training and evaluation seeds must be disjoint",
        .path.display()
    )]
    SeedOverlap {
        /// The dataset directory or manifest.
        path: PathBuf,
        /// The first overlapping seed.
        seed: u64,
        /// Start of the evaluation range.
        start: u64,
        /// End (exclusive) of the evaluation range.
        end: u64,
    },

    /// The writer found an existing dataset and was not told to overwrite it.
    #[error(
        "{}: a dataset already exists here (manifest.json present); refusing to overwrite",
        .path.display()
    )]
    AlreadyExists {
        /// The dataset directory.
        path: PathBuf,
    },

    /// Generation settings that cannot be carried out (a seed range past `u64::MAX`, worker
    /// threads that cannot start).
    #[error("{reason}")]
    InvalidSettings {
        /// What is wrong, naming the settings.
        reason: String,
    },
}

impl DataError {
    pub(crate) fn io(
        path: impl Into<PathBuf>,
        action: &'static str,
        source: std::io::Error,
    ) -> Self {
        DataError::Io {
            path: path.into(),
            action,
            err: source,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// How `lcsd` prints an error: the whole chain, `error: {:#}`.
    fn printed(e: DataError) -> String {
        format!("{:#}", anyhow::Error::new(e))
    }

    /// Issue 10 item 13 (leftover): an I/O or JSON error of the dataset layer prints the
    /// underlying error once, not once in the message and again as its source (`lcsd gen
    /// --out /proc/x` printed "No such file or directory (os error 2)" twice).
    #[test]
    fn dataset_errors_say_the_os_error_once_item13() {
        let cfg = crate::data::GenConfig {
            level: crate::env::babyai::Level::from_name("BabyAI-GoToRedBall-v0").unwrap(),
            episodes: 3,
            seed: 0,
            threads: 1,
        };
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("file");
        std::fs::write(&file, "x").unwrap();
        let out = file.join("data");
        let e = crate::data::write_bot_dataset(&cfg, &out, false, &|| {}).unwrap_err();
        let text = printed(e);
        assert_eq!(text.matches("(os error").count(), 1, "{text}");
        assert!(text.contains("file/data"), "{text}");
        // A manifest that cannot be read (a folder) and one that is not JSON.
        let ds = dir.path().join("ds");
        std::fs::create_dir_all(ds.join("manifest.json")).unwrap();
        let text = printed(crate::data::Dataset::open(&ds).err().unwrap());
        assert_eq!(text.matches("(os error 21)").count(), 1, "{text}");
        assert!(
            text.contains("manifest.json: I/O error while reading"),
            "{text}"
        );
        std::fs::remove_dir(ds.join("manifest.json")).unwrap();
        std::fs::write(ds.join("manifest.json"), "{oops").unwrap();
        let text = printed(crate::data::Dataset::open(&ds).err().unwrap());
        assert_eq!(text.matches("key must be a string").count(), 1, "{text}");
        assert!(text.contains("invalid manifest JSON"), "{text}");
    }
}
