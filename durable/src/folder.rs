//! The checkpoint folder protocol, shared by the learner's and the replay server's checkpoints.
//!
//! A checkpoint `<parent>/<name>` is written as `<parent>/.tmp-<name>` ([`Staging::begin`]), its
//! files each fsynced by the caller ([`crate::write_synced`], [`crate::fsync`]); then the folder
//! is fsynced, renamed into place and its parent fsynced ([`Staging::rename`]); then a `DONE`
//! marker is written and fsynced with its folder ([`Renamed::finish`]). A crash at any step
//! leaves the previous complete checkpoints and at most a folder without `DONE` or a
//! `.tmp-` folder, which [`list`] reports as incomplete and restores skip. The steps are
//! separate calls so that a caller's tests can stop between them, as a crash would.

use std::fs;
use std::io;
use std::path::{Path, PathBuf};

/// The marker of a complete checkpoint folder, written last.
pub const DONE: &str = "DONE";
/// The prefix of a folder being written.
pub const STAGING_PREFIX: &str = ".tmp-";

/// A checkpoint folder being written, not yet in place.
#[derive(Debug)]
pub struct Staging {
    parent: PathBuf,
    tmp: PathBuf,
    fin: PathBuf,
}

impl Staging {
    /// Starts `<parent>/<name>`: creates `parent` if needed and a fresh `.tmp-<name>` folder in
    /// it (a leftover one from a crash is removed first).
    pub fn begin(parent: &Path, name: &str) -> io::Result<Staging> {
        fs::create_dir_all(parent)?;
        let tmp = parent.join(format!("{STAGING_PREFIX}{name}"));
        if tmp.exists() {
            fs::remove_dir_all(&tmp)?;
        }
        fs::create_dir(&tmp)?;
        Ok(Staging {
            parent: parent.to_path_buf(),
            fin: parent.join(name),
            tmp,
        })
    }

    /// The temporary folder: write the checkpoint's files here, each fsynced.
    pub fn path(&self) -> &Path {
        &self.tmp
    }

    /// Fsyncs the temporary folder, renames it into place (replacing a folder of the same name,
    /// e.g. the same learner step written twice) and fsyncs the parent. Not complete yet.
    pub fn rename(self) -> io::Result<Renamed> {
        crate::fsync(&self.tmp)?;
        if self.fin.exists() {
            fs::remove_dir_all(&self.fin)?;
        }
        fs::rename(&self.tmp, &self.fin)?;
        crate::fsync(&self.parent)?;
        Ok(Renamed { path: self.fin })
    }
}

/// A checkpoint folder in place, not yet marked complete.
#[derive(Debug)]
pub struct Renamed {
    path: PathBuf,
}

impl Renamed {
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Writes `DONE` (holding `marker`) and fsyncs it and the folder: the checkpoint is
    /// complete. Returns its path.
    pub fn finish(self, marker: &[u8]) -> io::Result<PathBuf> {
        crate::write_synced(&self.path.join(DONE), marker)?;
        crate::fsync(&self.path)?;
        Ok(self.path)
    }
}

/// Whether `folder` is a complete checkpoint (it has `DONE`).
pub fn is_complete(folder: &Path) -> bool {
    folder.join(DONE).is_file()
}

/// A checkpoint folder `<prefix><id>` found by [`list`].
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Found {
    pub id: u64,
    pub path: PathBuf,
    pub complete: bool,
}

/// The folders `<parent>/<prefix><id>`, by id ascending, complete or not; none if `parent` does
/// not exist. Other entries (including `.tmp-` folders) are ignored.
pub fn list(parent: &Path, prefix: &str) -> io::Result<Vec<Found>> {
    let entries = match fs::read_dir(parent) {
        Ok(e) => e,
        Err(e) if e.kind() == io::ErrorKind::NotFound => return Ok(Vec::new()),
        Err(e) => return Err(e),
    };
    let mut out = Vec::new();
    for entry in entries {
        let entry = entry?;
        let name = entry.file_name();
        let Some(id) = name
            .to_str()
            .and_then(|n| n.strip_prefix(prefix))
            .and_then(|s| s.parse::<u64>().ok())
        else {
            continue;
        };
        let path = entry.path();
        out.push(Found {
            id,
            complete: is_complete(&path),
            path,
        });
    }
    out.sort_by_key(|f| f.id);
    Ok(out)
}

/// The `.tmp-` folders left in `parent` by checkpoints a crash interrupted.
pub fn leftovers(parent: &Path) -> Vec<PathBuf> {
    let Ok(entries) = fs::read_dir(parent) else {
        return Vec::new();
    };
    entries
        .flatten()
        .filter(|e| e.file_name().to_string_lossy().starts_with(STAGING_PREFIX))
        .map(|e| e.path())
        .collect()
}

/// Keeps the newest `keep` (at least 1) complete checkpoints `<prefix><id>` in `parent`, and
/// removes older complete ones, incomplete ones older than the newest kept, and leftover `.tmp-`
/// folders. Returns what it could not remove (the caller decides how loud to be).
pub fn prune(parent: &Path, prefix: &str, keep: usize) -> io::Result<Vec<(PathBuf, io::Error)>> {
    let all = list(parent, prefix)?;
    let mut kept = 0;
    let mut doomed = Vec::new();
    for f in all.iter().rev() {
        if f.complete && kept < keep.max(1) {
            kept += 1;
        } else if kept > 0 {
            doomed.push(f.path.clone());
        }
    }
    doomed.extend(leftovers(parent));
    Ok(doomed
        .into_iter()
        .filter_map(|p| fs::remove_dir_all(&p).err().map(|e| (p, e)))
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn write(p: &Path, bytes: &[u8]) {
        crate::write_synced(p, bytes).unwrap();
    }

    fn checkpoint(parent: &Path, id: u64) -> PathBuf {
        let s = Staging::begin(parent, &format!("ck-{id:05}")).unwrap();
        write(&s.path().join("data"), &id.to_le_bytes());
        s.rename().unwrap().finish(b"ok").unwrap()
    }

    #[test]
    fn a_checkpoint_is_complete_only_once_finished() {
        let dir = tempfile::tempdir().unwrap();
        let parent = dir.path().join("ckpts");
        let s = Staging::begin(&parent, "ck-00001").unwrap();
        write(&s.path().join("data"), b"x");
        assert_eq!(
            list(&parent, "ck-").unwrap(),
            [],
            "a staging folder is not listed"
        );
        assert_eq!(leftovers(&parent).len(), 1);
        let r = s.rename().unwrap();
        let found = list(&parent, "ck-").unwrap();
        assert_eq!(found.len(), 1);
        assert!(!found[0].complete, "renamed, no DONE yet: incomplete");
        let path = r.finish(b"1\n").unwrap();
        assert!(is_complete(&path));
        assert_eq!(std::fs::read(path.join(DONE)).unwrap(), b"1\n");
        assert_eq!(std::fs::read(path.join("data")).unwrap(), b"x");
        assert!(leftovers(&parent).is_empty());
        assert_eq!(list(&dir.path().join("absent"), "ck-").unwrap(), []);
    }

    #[test]
    fn a_name_written_again_replaces_the_old_folder() {
        let dir = tempfile::tempdir().unwrap();
        checkpoint(dir.path(), 1);
        let s = Staging::begin(dir.path(), "ck-00001").unwrap();
        write(&s.path().join("other"), b"y");
        let p = s.rename().unwrap().finish(b"").unwrap();
        assert!(!p.join("data").exists() && p.join("other").exists());
    }

    #[test]
    fn pruning_keeps_the_newest_complete_and_clears_crashed_ones() {
        let dir = tempfile::tempdir().unwrap();
        for id in 1..=4 {
            checkpoint(dir.path(), id);
        }
        // A crash after the rename of 5, and one while staging 6.
        let torn = Staging::begin(dir.path(), "ck-00005")
            .unwrap()
            .rename()
            .unwrap();
        assert!(!is_complete(torn.path()));
        let _staging = Staging::begin(dir.path(), "ck-00006").unwrap();
        // And an incomplete one older than what is kept.
        std::fs::create_dir(dir.path().join("ck-00000")).unwrap();
        assert!(prune(dir.path(), "ck-", 2).unwrap().is_empty());
        let ids: Vec<(u64, bool)> = list(dir.path(), "ck-")
            .unwrap()
            .into_iter()
            .map(|f| (f.id, f.complete))
            .collect();
        // The torn 5 is newer than every kept one: kept, for a look (restores skip it).
        assert_eq!(ids, [(3, true), (4, true), (5, false)]);
        assert!(leftovers(dir.path()).is_empty());
    }
}
