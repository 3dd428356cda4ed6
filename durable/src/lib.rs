//! Crash-safe file primitives shared by the learner's and the replay server's checkpoints.
//!
//! Both write a checkpoint the same way: files into a temporary folder, each fsynced
//! ([`write_synced`], [`fsync`]); the folder fsynced ([`fsync`] again); renamed into place and
//! its parent fsynced; then a `DONE` marker written and fsynced. A crash at any step leaves either
//! the previous complete checkpoint or a folder without `DONE`, which restores skip. The steps
//! stay in each caller (the replay server injects failures between them in its tests); the
//! primitives live here once.

use std::fs::File;
use std::io::{self, Write};
use std::path::Path;

/// Creates (or truncates) `path`, writes `bytes` and fsyncs the file.
pub fn write_synced(path: &Path, bytes: &[u8]) -> io::Result<()> {
    let mut f = File::create(path)?;
    f.write_all(bytes)?;
    f.sync_all()
}

/// Fsyncs an existing file (one written by someone else, e.g. a library's `save`) or a folder
/// (making the creation, removal or rename of its entries durable).
pub fn fsync(path: &Path) -> io::Result<()> {
    File::open(path)?.sync_all()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn writes_are_whole_and_missing_paths_are_errors() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("f");
        write_synced(&p, b"first, longer").unwrap();
        write_synced(&p, b"second").unwrap();
        assert_eq!(std::fs::read(&p).unwrap(), b"second");
        fsync(&p).unwrap();
        fsync(dir.path()).unwrap();
        let missing = dir.path().join("nope");
        assert_eq!(fsync(&missing).unwrap_err().kind(), io::ErrorKind::NotFound);
        assert!(write_synced(&missing.join("x"), b"").is_err());
    }
}
