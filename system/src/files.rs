//! Whole files the CLI keeps (summaries, locks, configs, reports): one JSON writer, always through
//! [`durable::write_atomic`], so a reader or a restart after a crash sees the old file or the new,
//! never a torn one. (`clippy.toml` refuses `std::fs::write`; see ARCHITECTURE.md.) And
//! [`IoError`], the one error of a file operation that names it and its path.

use std::path::{Path, PathBuf};

use serde::Serialize;

/// A file that could not be written, with its path.
#[derive(Debug, thiserror::Error)]
#[error("writing {}: {source}", path.display())]
pub struct WriteError {
    pub path: PathBuf,
    #[source]
    pub source: std::io::Error,
}

pub use durable::{IoError, io};

/// Writes `bytes` to `path` atomically and durably.
pub fn write_bytes(path: &Path, bytes: &[u8]) -> Result<(), WriteError> {
    durable::write_atomic(path, bytes).map_err(|source| WriteError {
        path: path.to_path_buf(),
        source,
    })
}

/// Reads a JSON file; `None` if it is missing or does not parse as `T` (a file a crashed or
/// older process may have left, where absence is the answer).
pub fn read_json<T: serde::de::DeserializeOwned>(path: &Path) -> Option<T> {
    serde_json::from_slice(&std::fs::read(path).ok()?).ok()
}

/// Writes `v` as pretty JSON with a final newline, atomically and durably.
pub fn write_json(path: &Path, v: &impl Serialize) -> Result<(), WriteError> {
    let mut text = serde_json::to_vec_pretty(v).map_err(|e| WriteError {
        path: path.to_path_buf(),
        source: std::io::Error::other(e),
    })?;
    text.push(b'\n');
    write_bytes(path, &text)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn json_lands_whole_and_errors_name_the_path() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("a").join("summary.json");
        write_json(&p, &serde_json::json!({"step": 3})).unwrap();
        let back: serde_json::Value = read_json(&p).unwrap();
        assert_eq!(back["step"], 3);
        assert!(
            read_json::<u64>(&p).is_none(),
            "another shape reads as none"
        );
        assert!(read_json::<serde_json::Value>(&dir.path().join("none.json")).is_none());
        assert!(std::fs::read_to_string(&p).unwrap().ends_with("}\n"));
        let e = write_json(dir.path(), &1).unwrap_err();
        assert!(
            e.to_string().contains(&dir.path().display().to_string()),
            "{e}"
        );
    }

    #[test]
    fn an_io_error_names_the_operation_and_the_path() {
        let e = io("reading", Path::new("/no/such"))(std::io::Error::from(
            std::io::ErrorKind::NotFound,
        ));
        assert!(e.to_string().starts_with("reading /no/such: "), "{e}");
        assert_eq!(e.source.kind(), std::io::ErrorKind::NotFound);
    }
}
