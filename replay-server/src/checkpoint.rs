//! Checkpoints: a consistent snapshot of every table, written so that a crash at any point leaves
//! the previous complete checkpoint intact.
//!
//! On disk, under the checkpoint dir:
//! ```text
//! ckpt-<id>/            id: milliseconds since the epoch, zero-padded, strictly increasing
//!   meta.json           format version, counters and shapes of every table
//!   <table>/obs.f32le next_obs.f32le action.f32le reward.f32le terminal.f32le hindsight.u8
//!   DONE                written last; a folder without it is incomplete and never restored
//! .tmp-ckpt-<id>/       a checkpoint being written; renamed to ckpt-<id> once fsynced
//! ```
//! Rows are stored oldest first, little-endian.
//!
//! Steps: snapshot each table's row range and counters under its lock; copy rows out in chunks of
//! `chunk_rows`, taking the lock once per chunk; write and fsync every file and the folder; rename
//! the folder into place and fsync its parent; write `DONE` and fsync it (the folder protocol of
//! [`durable::folder`], shared with the learner). Then prune.
//!
//! **Consistency without a copy.** Samples never change rows, and FIFO eviction overwrites the
//! oldest rows first, which are also the ones copied first. So while a table is being copied,
//! inserts proceed as long as they would only evict rows the copy has already passed (the
//! *cursor*); an insert that would overwrite an uncopied row waits for the next chunk. The
//! snapshot is exactly the table as of the moment it was taken.
//!
//! **Memory bound.** One chunk at a time for the whole checkpoint: `chunk_rows * (row_bytes +
//! 4 * obs_dim)` bytes (the chunk, and its widest column encoded) plus six 64 KiB write buffers,
//! plus a copy of the writer table (at most `MAX_WRITERS` ids of at most 256 bytes; a few KB for
//! a few hundred actors). With the defaults (16 384 rows, obs_dim 20, act_dim 2: 177 + 80 bytes
//! a row) that is 4.2 MB + 0.4 MB, whatever the table size.

use std::fs::{self, File};
use std::io::{BufWriter, Read, Write};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use durable::folder::{self, Staging};
use proto::replay::TransitionBatch;
use serde::{Deserialize, Serialize};

use crate::config::TableConfig;
use crate::limiter::RateLimiter;
use crate::table::{Store, Table};

pub const FORMAT_VERSION: u32 = 1;
const META: &str = "meta.json";
const PREFIX: &str = "ckpt-";

#[derive(Debug, thiserror::Error)]
pub enum CheckpointError {
    #[error(transparent)]
    Io(#[from] durable::IoError),
    #[error("checkpoint {path} is unreadable: {reason}")]
    Corrupt { path: PathBuf, reason: String },
    #[error(
        "checkpoint {path} holds table `{table}` with {field} {found}, but the configuration says \
         {configured}; point --checkpoint-dir elsewhere or fix the configuration"
    )]
    Mismatch {
        path: PathBuf,
        table: String,
        field: &'static str,
        found: usize,
        configured: usize,
    },
    #[error("injected failure at {0:?}")]
    Injected(FailPoint),
    #[error(transparent)]
    Wal(#[from] crate::wal::WalError),
}

fn io<'a>(op: &'static str, path: &'a Path) -> impl FnOnce(std::io::Error) -> CheckpointError + 'a {
    move |source| durable::io(op, path)(source).into()
}

/// Where a test can make a checkpoint stop, as a crash would.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FailPoint {
    /// Half-way through a table's data files.
    MidData,
    /// After every file is fsynced, before the rename.
    BeforeRename,
    /// After the rename, before `DONE`.
    BeforeDone,
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct TableMeta {
    pub name: String,
    pub obs_dim: usize,
    pub act_dim: usize,
    pub capacity: usize,
    /// Rows in the files.
    pub rows: u64,
    /// Rows ever inserted (real + hindsight) as of the snapshot.
    pub total: u64,
    pub inserted_real: u64,
    pub inserted_hindsight: u64,
    pub sampled: u64,
    pub evicted: u64,
    /// The last stored sequence of each writer id (for de-duplicating resends after a restore).
    #[serde(default)]
    pub writers: std::collections::BTreeMap<String, u64>,
    #[serde(default)]
    pub duplicates: u64,
    /// The lsn of the last write-ahead log record in these rows (recovery skips it and older).
    #[serde(default)]
    pub wal_lsn: Option<u64>,
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct Meta {
    pub format: u32,
    pub id: u64,
    pub created_unix_ms: u64,
    pub tables: Vec<TableMeta>,
    /// With a write-ahead log: every record below this lsn is in this checkpoint (the log was
    /// rotated here before the snapshot, and the segments before it are deleted once it is done).
    #[serde(default)]
    pub wal_from: Option<u64>,
}

/// A written checkpoint.
#[derive(Debug, Clone)]
pub struct Written {
    pub path: PathBuf,
    pub id: u64,
    pub transitions: u64,
    pub elapsed: Duration,
    /// (rows ever inserted, sampled, duplicates) per table, as snapshotted.
    pub fingerprint: Vec<(u64, u64, u64)>,
}

impl Written {
    /// What the `Checkpoint` call answers about it.
    pub fn info(&self) -> proto::replay::CheckpointInfo {
        proto::replay::CheckpointInfo {
            path: self.path.display().to_string(),
            transitions: self.transitions,
            seconds: self.elapsed.as_secs_f64(),
        }
    }
}

const COLUMNS: [&str; 6] = [
    "obs.f32le",
    "next_obs.f32le",
    "action.f32le",
    "reward.f32le",
    "terminal.f32le",
    "hindsight.u8",
];

fn column_widths(obs_dim: usize, act_dim: usize) -> [(usize, usize); 6] {
    // (values per row, bytes per value)
    [
        (obs_dim, 4),
        (obs_dim, 4),
        (act_dim, 4),
        (1, 4),
        (1, 4),
        (1, 1),
    ]
}

fn fsync_dir(path: &Path) -> Result<(), CheckpointError> {
    durable::fsync(path).map_err(io("fsyncing folder", path))
}

fn now_ms() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_millis() as u64)
        .unwrap_or(0)
}

/// Clears the table's checkpoint cursor however the copy ends, and wakes inserts waiting on it.
struct CursorGuard<'a>(&'a Table);
impl Drop for CursorGuard<'_> {
    fn drop(&mut self) {
        self.0.lock().checkpoint_cursor = None;
        self.0.insert_ready.notify_waiters();
    }
}

/// Copies one table into `dir`, returning its meta. Blocking I/O: run on a blocking thread.
fn write_table(
    table: &Table,
    dir: &Path,
    chunk_rows: usize,
    fail: Option<FailPoint>,
) -> Result<TableMeta, CheckpointError> {
    let cfg = table.config();
    fs::create_dir_all(dir).map_err(io("creating", dir))?;
    let (start, end, meta) = {
        let mut st = table.lock();
        st.checkpoint_cursor = Some(st.store.oldest());
        let meta = TableMeta {
            name: cfg.name.clone(),
            obs_dim: cfg.obs_dim,
            act_dim: cfg.act_dim,
            capacity: cfg.capacity,
            rows: st.store.size as u64,
            total: st.store.total,
            inserted_real: st.limiter.real_inserts(),
            inserted_hindsight: st.inserted_hindsight,
            sampled: st.limiter.samples(),
            evicted: st.evicted,
            writers: st.writers.iter().map(|(k, v)| (k.clone(), *v)).collect(),
            duplicates: st.duplicates,
            wal_lsn: st.last_lsn,
        };
        (st.store.oldest(), st.store.total, meta)
    };
    let _cursor = CursorGuard(table);
    let mut files = Vec::with_capacity(COLUMNS.len());
    for name in COLUMNS {
        let p = dir.join(name);
        let f = File::create(&p).map_err(io("creating", &p))?;
        files.push((p, BufWriter::with_capacity(64 * 1024, f)));
    }
    let mut chunk = TransitionBatch::with_capacity(cfg.obs_dim, cfg.act_dim, chunk_rows);
    let mut bytes: Vec<u8> = Vec::with_capacity(chunk_rows * cfg.obs_dim.max(cfg.act_dim) * 4);
    let mut c = start;
    while c < end {
        let k = (end - c).min(chunk_rows as u64);
        chunk.obs.clear();
        chunk.next_obs.clear();
        chunk.action.clear();
        chunk.reward.clear();
        chunk.terminal.clear();
        chunk.hindsight.clear();
        {
            let mut st = table.lock();
            for g in c..c + k {
                let slot = (g % st.store.capacity as u64) as usize;
                st.store.push_row(slot, &mut chunk);
            }
            st.checkpoint_cursor = Some(c + k);
        }
        table.insert_ready.notify_waiters();
        let cols: [&[f32]; 5] = [
            &chunk.obs,
            &chunk.next_obs,
            &chunk.action,
            &chunk.reward,
            &chunk.terminal,
        ];
        for (i, col) in cols.iter().enumerate() {
            bytes.clear();
            for v in col.iter() {
                bytes.extend_from_slice(&v.to_le_bytes());
            }
            let (p, w) = &mut files[i];
            w.write_all(&bytes).map_err(io("writing", p))?;
        }
        bytes.clear();
        bytes.extend(chunk.hindsight.iter().map(|&h| h as u8));
        let (p, w) = &mut files[5];
        w.write_all(&bytes).map_err(io("writing", p))?;
        c += k;
        if fail == Some(FailPoint::MidData) && c - start >= (end - start) / 2 {
            for (_, w) in &mut files {
                let _ = w.flush();
            }
            return Err(CheckpointError::Injected(FailPoint::MidData));
        }
    }
    for (p, w) in files {
        let f = w
            .into_inner()
            .map_err(|e| durable::io("flushing", &p)(e.into_error()))?;
        f.sync_all().map_err(io("fsyncing", &p))?;
    }
    fsync_dir(dir)?;
    Ok(meta)
}

/// Lists `ckpt-<id>` folders, complete or not, newest first.
fn list(dir: &Path) -> Result<Vec<folder::Found>, CheckpointError> {
    let mut all = folder::list(dir, PREFIX).map_err(io("listing", dir))?;
    all.reverse();
    Ok(all)
}

/// Writes checkpoints into one folder. Callers serialise calls (the server holds it in a mutex).
#[derive(Debug)]
pub struct Checkpointer {
    dir: PathBuf,
    keep: usize,
    chunk_rows: usize,
    last_id: u64,
    wal: Option<Arc<crate::wal::Wal>>,
}

impl Checkpointer {
    pub fn new(dir: PathBuf, keep: usize, chunk_rows: usize) -> Result<Self, CheckpointError> {
        fs::create_dir_all(&dir).map_err(io("creating", &dir))?;
        let last_id = list(&dir)?.first().map_or(0, |f| f.id);
        Ok(Self {
            dir,
            keep: keep.max(1),
            chunk_rows: chunk_rows.max(1),
            last_id,
            wal: None,
        })
    }

    /// Rotates `wal` before every snapshot and truncates it after every complete checkpoint.
    pub fn with_wal(mut self, wal: Arc<crate::wal::Wal>) -> Self {
        self.wal = Some(wal);
        self
    }

    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// Writes a checkpoint of `tables`. Blocking I/O: run on a blocking thread.
    pub fn write(&mut self, tables: &[Arc<Table>]) -> Result<Written, CheckpointError> {
        self.write_with(tables, None)
    }

    pub fn write_with(
        &mut self,
        tables: &[Arc<Table>],
        fail: Option<FailPoint>,
    ) -> Result<Written, CheckpointError> {
        let started = Instant::now();
        let id = now_ms().max(self.last_id + 1);
        self.last_id = id;
        let name = format!("{PREFIX}{id:020}");
        let fin = self.dir.join(&name);
        let staging = Staging::begin(&self.dir, &name).map_err(io("creating", &fin))?;
        let tmp = staging.path().to_path_buf();
        // Every record below `wal_from` is in the old segments and in the snapshot below.
        let wal_from = match &self.wal {
            Some(w) => Some(w.rotate()?),
            None => None,
        };
        let mut metas = Vec::with_capacity(tables.len());
        for t in tables {
            metas.push(write_table(t, &tmp.join(t.name()), self.chunk_rows, fail)?);
        }
        let meta = Meta {
            format: FORMAT_VERSION,
            id,
            created_unix_ms: now_ms(),
            tables: metas,
            wal_from,
        };
        let meta_path = tmp.join(META);
        let text = serde_json::to_vec_pretty(&meta).map_err(|e| CheckpointError::Corrupt {
            path: meta_path.clone(),
            reason: e.to_string(),
        })?;
        write_synced(&meta_path, &text)?;
        if fail == Some(FailPoint::BeforeRename) {
            return Err(CheckpointError::Injected(FailPoint::BeforeRename));
        }
        let renamed = staging.rename().map_err(io("renaming", &tmp))?;
        if fail == Some(FailPoint::BeforeDone) {
            return Err(CheckpointError::Injected(FailPoint::BeforeDone));
        }
        renamed
            .finish(format!("{id}\n").as_bytes())
            .map_err(io("marking complete", &fin))?;
        let transitions = meta.tables.iter().map(|t| t.rows).sum();
        for (t, m) in tables.iter().zip(&meta.tables) {
            t.checkpointed_inserts
                .store(m.total, std::sync::atomic::Ordering::Relaxed);
        }
        if let (Some(w), Some(r)) = (&self.wal, wal_from) {
            // The checkpoint is durable: the log it covers can go. On failure the old segments
            // stay, which is harmless (recovery skips what the checkpoint holds).
            if let Err(e) = w.truncate_before(r) {
                tracing::warn!(error = %e, "could not truncate the write-ahead log after a checkpoint");
            }
        }
        self.prune();
        Ok(Written {
            path: fin,
            id,
            transitions,
            elapsed: started.elapsed(),
            fingerprint: meta
                .tables
                .iter()
                .map(|t| (t.total, t.sampled, t.duplicates))
                .collect(),
        })
    }

    /// Keeps the newest `keep` complete checkpoints; removes older ones, incomplete ones and
    /// leftover temporary folders. Failures are logged, not returned: the new checkpoint is done.
    fn prune(&self) {
        match folder::prune(&self.dir, PREFIX, self.keep) {
            Ok(failed) => {
                for (path, e) in failed {
                    tracing::warn!(path = %path.display(), error = %e, "could not prune checkpoint");
                }
            }
            Err(e) => {
                tracing::warn!(dir = %self.dir.display(), error = %e, "could not list checkpoints to prune")
            }
        }
    }
}

fn write_synced(path: &Path, bytes: &[u8]) -> Result<(), CheckpointError> {
    durable::write_synced(path, bytes).map_err(io("writing", path))
}

/// A table as read back from a checkpoint.
pub struct RestoredTable {
    pub table: Table,
    pub meta: TableMeta,
}

/// What [`restore_latest`] found.
pub struct Restored {
    pub path: PathBuf,
    pub id: u64,
    /// Every write-ahead log record below this lsn is in the checkpoint.
    pub wal_from: Option<u64>,
    pub tables: Vec<RestoredTable>,
    /// Configured tables the checkpoint did not have (they start empty).
    pub missing: Vec<String>,
}

/// Restores the newest complete checkpoint in `dir` into tables shaped by `configs`. Incomplete
/// or unreadable checkpoints are skipped with a warning; a checkpoint whose table shapes disagree
/// with the configuration is an error (restoring it would be wrong, skipping it would lose data).
pub fn restore_latest(
    dir: &Path,
    configs: &[TableConfig],
    chunk_rows: usize,
) -> Result<Option<Restored>, CheckpointError> {
    for path in folder::leftovers(dir) {
        tracing::warn!(path = %path.display(),
            "skipping incomplete checkpoint (never renamed into place); it will be removed after the next checkpoint");
    }
    for folder::Found { id, path, complete } in list(dir)? {
        if !complete {
            tracing::warn!(path = %path.display(), "skipping incomplete checkpoint: no DONE marker");
            continue;
        }
        match load(&path, configs, chunk_rows.max(1)) {
            Ok((tables, missing, wal_from)) => {
                return Ok(Some(Restored {
                    path,
                    id,
                    wal_from,
                    tables,
                    missing,
                }));
            }
            Err(e @ CheckpointError::Mismatch { .. }) => return Err(e),
            Err(e) => {
                tracing::warn!(path = %path.display(), error = %e, "skipping unreadable checkpoint");
            }
        }
    }
    Ok(None)
}

fn corrupt(path: &Path, reason: impl Into<String>) -> CheckpointError {
    CheckpointError::Corrupt {
        path: path.to_owned(),
        reason: reason.into(),
    }
}

/// What [`load`] restores: the tables, the names of tables dropped from the config, and the
/// checkpoint's id when it has one.
type Loaded = (Vec<RestoredTable>, Vec<String>, Option<u64>);

fn load(
    path: &Path,
    configs: &[TableConfig],
    chunk_rows: usize,
) -> Result<Loaded, CheckpointError> {
    let meta_path = path.join(META);
    let text = fs::read(&meta_path).map_err(io("reading", &meta_path))?;
    let meta: Meta =
        serde_json::from_slice(&text).map_err(|e| corrupt(&meta_path, e.to_string()))?;
    if meta.format != FORMAT_VERSION {
        return Err(corrupt(
            path,
            format!("format {} (this build reads {FORMAT_VERSION})", meta.format),
        ));
    }
    // Check every shape and file length before reading any data.
    for tm in &meta.tables {
        let Some(cfg) = configs.iter().find(|c| c.name == tm.name) else {
            continue;
        };
        for (field, found, configured) in [
            ("obs_dim", tm.obs_dim, cfg.obs_dim),
            ("act_dim", tm.act_dim, cfg.act_dim),
        ] {
            if found != configured {
                return Err(CheckpointError::Mismatch {
                    path: path.to_owned(),
                    table: tm.name.clone(),
                    field,
                    found,
                    configured,
                });
            }
        }
        if tm.rows > tm.total || tm.rows > tm.capacity as u64 {
            return Err(corrupt(
                path,
                format!("table `{}`: rows {} out of range", tm.name, tm.rows),
            ));
        }
        let tdir = path.join(&tm.name);
        for (name, (width, elem)) in COLUMNS.iter().zip(column_widths(tm.obs_dim, tm.act_dim)) {
            let p = tdir.join(name);
            let len = fs::metadata(&p).map_err(io("reading", &p))?.len();
            let want = tm.rows * (width * elem) as u64;
            if len != want {
                return Err(corrupt(&p, format!("{len} bytes, expected {want}")));
            }
        }
    }
    let mut tables = Vec::new();
    for tm in &meta.tables {
        let Some(cfg) = configs.iter().find(|c| c.name == tm.name) else {
            tracing::warn!(table = %tm.name, "checkpoint table is not configured; dropping it");
            continue;
        };
        tables.push(RestoredTable {
            table: load_table(&path.join(&tm.name), tm, cfg, chunk_rows)?,
            meta: tm.clone(),
        });
    }
    let missing = configs
        .iter()
        .filter(|c| !meta.tables.iter().any(|t| t.name == c.name))
        .map(|c| c.name.clone())
        .collect();
    Ok((tables, missing, meta.wal_from))
}

fn load_table(
    dir: &Path,
    tm: &TableMeta,
    cfg: &TableConfig,
    chunk_rows: usize,
) -> Result<Table, CheckpointError> {
    let mut store: Store = Table::empty_store(cfg);
    // If the configured capacity shrank, keep the newest rows.
    let keep = tm.rows.min(cfg.capacity as u64);
    let skip = tm.rows - keep;
    store.total = tm.total - keep;
    let mut readers = Vec::new();
    for (name, (width, elem)) in COLUMNS.iter().zip(column_widths(tm.obs_dim, tm.act_dim)) {
        let p = dir.join(name);
        let mut f = std::io::BufReader::with_capacity(
            64 * 1024,
            File::open(&p).map_err(io("opening", &p))?,
        );
        std::io::copy(
            &mut (&mut f).take(skip * (width * elem) as u64),
            &mut std::io::sink(),
        )
        .map_err(io("reading", &p))?;
        readers.push((p, f, width * elem));
    }
    let mut chunk = TransitionBatch::with_capacity(cfg.obs_dim, cfg.act_dim, chunk_rows);
    let mut bytes = Vec::new();
    let mut left = keep;
    while left > 0 {
        let k = left.min(chunk_rows as u64) as usize;
        let mut cols: [Vec<f32>; 5] = Default::default();
        for (i, col) in cols.iter_mut().enumerate() {
            let (p, r, row_bytes) = &mut readers[i];
            bytes.resize(k * *row_bytes, 0);
            r.read_exact(&mut bytes).map_err(io("reading", p))?;
            *col = bytes
                .chunks_exact(4)
                .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                .collect();
        }
        let (p, r, _) = &mut readers[5];
        bytes.resize(k, 0);
        r.read_exact(&mut bytes).map_err(io("reading", p))?;
        let [obs, next_obs, action, reward, terminal] = cols;
        chunk.obs = obs;
        chunk.next_obs = next_obs;
        chunk.action = action;
        chunk.reward = reward;
        chunk.terminal = terminal;
        chunk.hindsight = bytes.iter().map(|&b| b != 0).collect();
        chunk
            .validate()
            .map_err(|e| corrupt(dir, format!("rows fail validation: {e}")))?;
        store.append(&chunk);
        left -= k as u64;
    }
    let limiter = RateLimiter::with_counts(cfg.rate_limiter, tm.inserted_real, tm.sampled);
    Ok(Table::from_parts(
        cfg.clone(),
        store,
        limiter,
        crate::table::Restored {
            inserted_hindsight: tm.inserted_hindsight,
            evicted: tm.evicted + skip,
            writers: tm.writers.iter().map(|(k, v)| (k.clone(), *v)).collect(),
            duplicates: tm.duplicates,
            last_lsn: tm.wal_lsn,
        },
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::RateLimiterConfig;
    use crate::table::tests::{cfg, rows};
    use durable::folder::DONE;

    fn soon() -> Instant {
        Instant::now() + Duration::from_secs(5)
    }

    /// Every live row's id (the id is stored in `reward`), oldest first, plus the counters.
    fn contents(t: &Table) -> (Vec<u32>, u64, u64, u64, u64, u64) {
        let st = t.lock();
        let ids = (st.store.oldest()..st.store.total)
            .map(|g| st.store.reward[(g % st.store.capacity as u64) as usize] as u32)
            .collect();
        (
            ids,
            st.store.total,
            st.limiter.real_inserts(),
            st.inserted_hindsight,
            st.limiter.samples(),
            st.evicted,
        )
    }

    fn full_rows_match(t: &Table) {
        let st = t.lock();
        for g in st.store.oldest()..st.store.total {
            let s = (g % st.store.capacity as u64) as usize;
            let id = st.store.reward[s];
            assert_eq!(&st.store.obs[s * 3..s * 3 + 3], &[id, id + 0.25, id + 0.5]);
            assert_eq!(
                &st.store.next_obs[s * 3..s * 3 + 3],
                &[id + 1.0, id + 1.25, id + 1.5]
            );
            assert_eq!(&st.store.action[s * 2..s * 2 + 2], &[id, -id]);
            let term = if (id as u32).is_multiple_of(5) {
                1.0
            } else {
                0.0
            };
            assert_eq!((st.store.flags[s] & 1) as f32, term);
        }
    }

    #[tokio::test]
    async fn round_trip_restores_rows_and_counters() {
        let dir = tempfile::tempdir().expect("tempdir");
        let t = Arc::new(Table::new(cfg(10, RateLimiterConfig::disabled())));
        t.insert(&rows(0..7, false), soon()).await.expect("insert");
        t.insert(&rows(7..13, true), soon())
            .await
            .expect("insert wraps");
        t.sample(4, soon()).await.expect("sample");
        let before = contents(&t);
        assert_eq!(before.0, (3..13).collect::<Vec<_>>());

        let mut ck = Checkpointer::new(dir.path().to_owned(), 2, 3).expect("checkpointer");
        let w = ck.write(std::slice::from_ref(&t)).expect("written");
        assert_eq!(w.transitions, 10);
        assert!(w.path.join(DONE).exists());

        let r = restore_latest(dir.path(), &[t.config().clone()], 4)
            .expect("restores")
            .expect("found one");
        assert_eq!(r.id, w.id);
        let back = &r.tables[0].table;
        assert_eq!(contents(back), before);
        full_rows_match(back);
        let hs: Vec<u8> = {
            let st = back.lock();
            (st.store.oldest()..st.store.total)
                .map(|g| st.store.flags[(g % 10) as usize] >> 1)
                .collect()
        };
        assert_eq!(hs, [0, 0, 0, 0, 1, 1, 1, 1, 1, 1]);
        // The restored table keeps working: FIFO continues from the restored position.
        back.insert(&rows(13..15, false), soon())
            .await
            .expect("insert after restore");
        assert_eq!(contents(back).0, (5..15).collect::<Vec<_>>());

        // A smaller configured capacity keeps the newest rows.
        let mut small = t.config().clone();
        small.capacity = 4;
        let r = restore_latest(dir.path(), &[small], 4)
            .expect("ok")
            .expect("found");
        let c = contents(&r.tables[0].table);
        assert_eq!(c.0, vec![9, 10, 11, 12]);
        assert_eq!(c.5, before.5 + 6);

        // Changed dimensions are refused, not silently restored or skipped.
        let mut wrong = t.config().clone();
        wrong.obs_dim = 4;
        assert!(matches!(
            restore_latest(dir.path(), &[wrong], 4),
            Err(CheckpointError::Mismatch {
                field: "obs_dim",
                ..
            })
        ));
    }

    #[tokio::test]
    async fn a_crash_mid_checkpoint_leaves_the_previous_one() {
        let dir = tempfile::tempdir().expect("tempdir");
        let t = Arc::new(Table::new(cfg(1000, RateLimiterConfig::disabled())));
        t.insert(&rows(0..100, false), soon())
            .await
            .expect("insert");
        let mut ck = Checkpointer::new(dir.path().to_owned(), 5, 16).expect("checkpointer");
        let a = ck.write(std::slice::from_ref(&t)).expect("checkpoint A");
        let at_a = contents(&t);

        t.insert(&rows(100..400, false), soon())
            .await
            .expect("more");
        // A "complete" checkpoint whose data file was truncated afterwards (bit rot, a lying disk).
        let b = ck.write(std::slice::from_ref(&t)).expect("checkpoint B");
        let obs = b.path.join(t.name()).join("obs.f32le");
        let len = fs::metadata(&obs).expect("obs").len();
        fs::OpenOptions::new()
            .write(true)
            .open(&obs)
            .and_then(|f| f.set_len(len - 12))
            .expect("truncate");

        // Then crashes at each stage of a newer one.
        for fail in [
            FailPoint::MidData,
            FailPoint::BeforeRename,
            FailPoint::BeforeDone,
        ] {
            let err = ck
                .write_with(std::slice::from_ref(&t), Some(fail))
                .expect_err("injected");
            assert!(matches!(err, CheckpointError::Injected(f) if f == fail));
            // Inserts are not left blocked behind a dead checkpoint's cursor.
            assert_eq!(t.lock().checkpoint_cursor, None);
        }
        let names: Vec<String> = fs::read_dir(dir.path())
            .expect("ls")
            .map(|e| e.expect("entry").file_name().to_string_lossy().into_owned())
            .collect();
        assert!(
            names.iter().any(|n| n.starts_with(folder::STAGING_PREFIX)),
            "{names:?}"
        );
        assert_eq!(
            names.iter().filter(|n| n.starts_with(PREFIX)).count(),
            3,
            "{names:?}"
        );

        let r = restore_latest(dir.path(), &[t.config().clone()], 64)
            .expect("restores")
            .expect("found A");
        assert_eq!(r.id, a.id, "restored {} instead of A", r.path.display());
        assert_eq!(contents(&r.tables[0].table), at_a);
        full_rows_match(&r.tables[0].table);
    }

    #[tokio::test]
    async fn pruning_keeps_the_newest_complete() {
        let dir = tempfile::tempdir().expect("tempdir");
        let t = Arc::new(Table::new(cfg(10, RateLimiterConfig::disabled())));
        let mut ck = Checkpointer::new(dir.path().to_owned(), 2, 4).expect("checkpointer");
        let mut ids = Vec::new();
        for i in 0..4 {
            t.insert(&rows(i..i + 1, false), soon())
                .await
                .expect("insert");
            ids.push(ck.write(std::slice::from_ref(&t)).expect("write").id);
        }
        let left: Vec<u64> = list(dir.path())
            .expect("ls")
            .into_iter()
            .map(|f| f.id)
            .collect();
        assert_eq!(left, vec![ids[3], ids[2]]);
        // Ids keep increasing across a restart of the checkpointer.
        let mut ck2 = Checkpointer::new(dir.path().to_owned(), 2, 4).expect("again");
        assert!(ck2.write(std::slice::from_ref(&t)).expect("write").id > ids[3]);
    }

    /// Inserts keep flowing while a checkpoint copies (chunk of 7 rows, ring of 50, constant
    /// eviction), and the checkpoint is still exactly one instant of the table: consecutive ids
    /// ending at `total - 1`, with the counters of that instant.
    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn snapshot_is_consistent_under_concurrent_inserts() {
        let dir = tempfile::tempdir().expect("tempdir");
        let t = Arc::new(Table::new(cfg(50, RateLimiterConfig::disabled())));
        t.insert(&rows(0..50, false), soon()).await.expect("fill");
        let stop = Arc::new(std::sync::atomic::AtomicBool::new(false));
        let (t2, stop2) = (t.clone(), stop.clone());
        let writer = tokio::spawn(async move {
            let mut next = 50u32;
            while !stop2.load(std::sync::atomic::Ordering::Relaxed) {
                t2.insert(&rows(next..next + 3, next.is_multiple_of(2)), soon())
                    .await
                    .expect("insert");
                next += 3;
                tokio::task::yield_now().await;
            }
            next
        });
        let mut ck = Checkpointer::new(dir.path().to_owned(), 50, 7).expect("checkpointer");
        for _ in 0..20 {
            let tables = vec![t.clone()];
            let (c, w) = tokio::task::spawn_blocking(move || {
                let w = ck.write(&tables);
                (ck, w)
            })
            .await
            .expect("join");
            ck = c;
            let w = w.expect("written");
            let r = restore_latest(dir.path(), &[t.config().clone()], 7)
                .expect("restores")
                .expect("found");
            assert_eq!(r.id, w.id);
            let (ids, total, real, hind, _, evicted) = contents(&r.tables[0].table);
            assert_eq!(ids.len(), 50);
            let first = ids[0];
            assert_eq!(
                ids,
                (first..first + 50).collect::<Vec<_>>(),
                "a torn snapshot"
            );
            assert_eq!(total as u32, first + 50);
            assert_eq!(real + hind, total);
            assert_eq!(evicted, total - 50);
            full_rows_match(&r.tables[0].table);
        }
        stop.store(true, std::sync::atomic::Ordering::Relaxed);
        let inserted = writer.await.expect("writer");
        assert!(
            inserted > 50,
            "the writer made no progress during checkpoints"
        );
    }
}
