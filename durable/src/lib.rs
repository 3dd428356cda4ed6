//! Crash-safe file primitives: [`write_atomic`] for every whole file a process keeps, and the
//! steps of the learner's and the replay server's checkpoints.
//!
//! Both write a checkpoint the same way, through [`folder`]: files into a temporary folder, each
//! fsynced ([`write_synced`], [`fsync`]); the folder fsynced; renamed into place and its parent
//! fsynced; then a `DONE` marker written and fsynced. A crash at any step leaves either the
//! previous complete checkpoint or a folder without `DONE`, which restores skip. The steps are
//! separate calls, so the replay server's tests stop between them as a crash would.
//!
//! The replay server's write-ahead log appends instead: [`create_synced`] makes a new segment's
//! name durable, [`append_synced`] makes appended bytes durable (group commit calls it once for
//! many records), [`truncate_synced`] cuts a torn tail.

use std::fs::File;
use std::io::{self, Write};
use std::path::{Path, PathBuf};

/// A file operation that failed: what it was, the path, and the OS error. Every checkpoint, log
/// and CLI file error carries one.
#[derive(Debug, thiserror::Error)]
#[error("{op} {}: {source}", path.display())]
pub struct IoError {
    pub op: &'static str,
    pub path: PathBuf,
    #[source]
    pub source: io::Error,
}

/// For `map_err`: `std::fs::create_dir_all(&d).map_err(durable::io("create", &d))?`.
pub fn io<'a>(op: &'static str, path: &'a Path) -> impl FnOnce(io::Error) -> IoError + 'a {
    move |source| IoError {
        op,
        path: path.to_path_buf(),
        source,
    }
}

pub mod folder;

/// Creates (or truncates) `path`, writes `bytes` and fsyncs the file.
pub fn write_synced(path: &Path, bytes: &[u8]) -> io::Result<()> {
    let mut f = File::create(path)?;
    f.write_all(bytes)?;
    f.sync_all()
}

/// Replaces `path` with `bytes` atomically and durably: a reader (or a restart after a crash)
/// sees the old contents or the new, never a torn file. Writes a sibling temporary file, fsyncs
/// it, renames it over `path` and fsyncs the folder. Creates missing parent folders. The one
/// way this codebase writes a whole file it keeps (summaries, configs, weights, reports).
pub fn write_atomic(path: &Path, bytes: &[u8]) -> io::Result<()> {
    let name = path.file_name().ok_or_else(|| {
        io::Error::new(
            io::ErrorKind::InvalidInput,
            format!("{} names no file", path.display()),
        )
    })?;
    let parent = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    };
    std::fs::create_dir_all(parent)?;
    let mut tmp_name = std::ffi::OsString::from(".");
    tmp_name.push(name);
    tmp_name.push(format!(".tmp-{}", std::process::id()));
    let tmp = parent.join(tmp_name);
    let written = write_synced(&tmp, bytes).and_then(|()| std::fs::rename(&tmp, path));
    if let Err(e) = written {
        let _ = std::fs::remove_file(&tmp);
        return Err(e);
    }
    fsync(parent)
}

/// Fsyncs an existing file (one written by someone else, e.g. a library's `save`) or a folder
/// (making the creation, removal or rename of its entries durable).
pub fn fsync(path: &Path) -> io::Result<()> {
    File::open(path)?.sync_all()
}

/// Creates `path` (failing if it exists) and fsyncs its parent folder, so the new, empty file
/// survives a crash. Returns it opened for appending.
pub fn create_synced(path: &Path) -> io::Result<File> {
    let f = std::fs::OpenOptions::new()
        .append(true)
        .create_new(true)
        .open(path)?;
    f.sync_all()?;
    if let Some(parent) = path.parent() {
        fsync(parent)?;
    }
    Ok(f)
}

/// Appends `bytes` to `f` and makes them durable (`fdatasync`: the data and the file length).
pub fn append_synced(f: &mut File, bytes: &[u8]) -> io::Result<()> {
    f.write_all(bytes)?;
    f.sync_data()
}

/// Cuts `path` to `len` bytes and fsyncs it.
pub fn truncate_synced(path: &Path, len: u64) -> io::Result<()> {
    let f = std::fs::OpenOptions::new().write(true).open(path)?;
    f.set_len(len)?;
    f.sync_all()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn atomic_writes_replace_whole_files_and_leave_nothing_behind() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("sub").join("summary.json");
        write_atomic(&p, b"first, longer").unwrap();
        write_atomic(&p, b"second").unwrap();
        assert_eq!(std::fs::read(&p).unwrap(), b"second");
        let names: Vec<_> = std::fs::read_dir(p.parent().unwrap())
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        assert_eq!(names, vec![std::ffi::OsString::from("summary.json")]);
        // A folder in the way: an error, the folder untouched, no temporary left.
        let blocked = dir.path().join("blocked");
        std::fs::create_dir_all(blocked.join("inner")).unwrap();
        assert!(write_atomic(&blocked, b"x").is_err());
        assert!(blocked.join("inner").is_dir());
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 2);
        assert_eq!(
            write_atomic(Path::new("/"), b"x").unwrap_err().kind(),
            io::ErrorKind::InvalidInput
        );
    }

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

        let log = dir.path().join("log");
        let mut f = create_synced(&log).unwrap();
        assert!(
            create_synced(&log).is_err(),
            "an existing file is not recreated"
        );
        append_synced(&mut f, b"abc").unwrap();
        append_synced(&mut f, b"def").unwrap();
        assert_eq!(std::fs::read(&log).unwrap(), b"abcdef");
        truncate_synced(&log, 4).unwrap();
        assert_eq!(std::fs::read(&log).unwrap(), b"abcd");
    }
}
