//! The write-ahead log: every stored batch is appended here, and acknowledged only once its
//! record is on disk.
//!
//! On disk, beside the checkpoints (`<checkpoint_dir>/wal/`):
//! ```text
//! wal-<first lsn>.log   segments; the i-th record of a segment has lsn first + i
//! ```
//! A record ([`record`]) is a 36-byte header and a body: the batch's columns, most of them as
//! runs of equal elements.
//!
//! **Group commit.** Inserts append their record to one in-memory buffer (under their table's
//! lock, so the log's order is the tables' order) and wait. One flusher thread takes the whole
//! buffer, writes it and fsyncs it once, then publishes "durable up to lsn N": that one fsync
//! acknowledges every batch that arrived while the previous one ran. Each buffer the flusher takes
//! is one *epoch*, stamped in its records.
//!
//! **Recovery.** Records are read back in lsn order and checked (magic, length, crc). A bad
//! record in the last segment is a torn tail if every intact record after it belongs to the last
//! epoch and the record before it to that epoch or the one before: only the last write can be
//! torn, since each write is fsynced before the next begins. The tail is then cut (and the log
//! says how many bytes). A bad record anywhere else is damage to data that was fsynced, hence
//! acknowledged: recovery refuses with [`WalError::Corrupt`], naming the file and offset, rather
//! than drop acknowledged batches silently.
//!
//! **Checkpoints** call [`Wal::rotate`] before they snapshot (later records go to a new segment
//! starting at lsn R) and [`Wal::truncate_before`] once `DONE` is durable: every segment before R
//! is deleted. A table remembers the lsn of the last record it applied, checkpoints store it, and
//! recovery skips records a checkpoint already holds.
//!
//! **Failure.** If a write or fsync fails (a full disk), the batches waiting on it are answered
//! with an error, never acknowledged, and the log refuses every insert until a checkpoint
//! succeeds: the checkpoint makes everything in memory durable and starts a fresh segment.

use std::fs::{self, File};
use std::io::{BufReader, Read};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::thread::JoinHandle;

use crc32fast::Hasher;
use tokio::sync::{Notify, watch};

mod record;
pub use record::{Encoded, HEADER_BYTES, MAGIC, Record, encode_insert, encode_insert_wire};
use record::{MAX_BODY, decode_body, parse_at};

const SEGMENT_PREFIX: &str = "wal-";
const SEGMENT_SUFFIX: &str = ".log";

#[derive(Debug, thiserror::Error)]
pub enum WalError {
    #[error("write-ahead log: {0}")]
    Io(#[source] durable::IoError),
    #[error(
        "write-ahead log {path} is damaged at byte {offset}: {reason}. Refusing to start: the \
         damaged part was fsynced, so it held acknowledged batches, and cutting it would lose \
         them. To accept that loss, cut the file there (truncate -s {offset} {path}) and restart"
    )]
    Corrupt {
        path: PathBuf,
        offset: u64,
        reason: String,
    },
    #[error("write-ahead log {path}: {reason}")]
    Invalid { path: PathBuf, reason: String },
    #[error(
        "the write-ahead log could not be written ({0}); this batch was not acknowledged, and \
         inserts are refused until a checkpoint succeeds"
    )]
    Failed(Arc<str>),
    #[error("the write-ahead log is closed")]
    Closed,
}

fn io<'a>(action: &'static str, path: &'a Path) -> impl FnOnce(std::io::Error) -> WalError + 'a {
    move |source| WalError::Io(durable::io(action, path)(source))
}

/// Where a test can make the flusher fail or stop, as a full disk or a crash would.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WalFailPoint {
    /// The next write fails with ENOSPC (a full disk).
    DiskFull,
    /// The next buffer is written whole, then the flusher dies before its fsync (a kill between
    /// write and fsync). Nothing in it is acknowledged.
    CrashBeforeFsync,
    /// Only the first half of the next buffer reaches the file, then the flusher dies (a crash
    /// mid-record).
    CrashMidWrite,
}

fn segment_name(first: u64) -> String {
    format!("{SEGMENT_PREFIX}{first:020}{SEGMENT_SUFFIX}")
}

/// Lists `wal-<lsn>.log` segments, oldest first.
fn segments(dir: &Path) -> Result<Vec<(u64, PathBuf)>, WalError> {
    let mut out = Vec::new();
    let entries = match fs::read_dir(dir) {
        Ok(e) => e,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(out),
        Err(e) => return Err(io("listing", dir)(e)),
    };
    for entry in entries {
        let entry = entry.map_err(io("listing", dir))?;
        let name = entry.file_name();
        let Some(name) = name.to_str() else { continue };
        if let Some(first) = name
            .strip_prefix(SEGMENT_PREFIX)
            .and_then(|s| s.strip_suffix(SEGMENT_SUFFIX))
            .and_then(|s| s.parse::<u64>().ok())
        {
            out.push((first, entry.path()));
        }
    }
    out.sort_by_key(|e| e.0);
    Ok(out)
}

/// What recovery found.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Recovery {
    pub segments: usize,
    /// Intact records read (applied or already in the checkpoint).
    pub records: u64,
    /// Bytes cut from a torn tail, and the file they were cut from.
    pub cut_bytes: u64,
    pub cut_from: Option<PathBuf>,
    /// The lsn the next record gets.
    pub next_lsn: u64,
    /// The first lsn still in the log, if any record is.
    pub first_lsn: Option<u64>,
}

/// Reads one segment, calling `apply` on each intact record. A damaged record ends the segment:
/// cut if it is a torn tail of the last segment, [`WalError::Corrupt`] otherwise.
fn read_segment(
    path: &Path,
    first: u64,
    is_last: bool,
    apply: &mut dyn FnMut(Record) -> Result<(), WalError>,
    rec: &mut Recovery,
    max_epoch: &mut u64,
) -> Result<u64, WalError> {
    let file = File::open(path).map_err(io("opening", path))?;
    let file_len = file.metadata().map_err(io("reading", path))?.len();
    let mut r = BufReader::with_capacity(1 << 20, file);
    let mut offset = 0u64;
    let mut lsn = first;
    let mut last_epoch: Option<u64> = None;
    let mut buf = Vec::new();
    loop {
        if offset == file_len {
            return Ok(lsn);
        }
        buf.resize(HEADER_BYTES, 0);
        let whole = offset + HEADER_BYTES as u64 <= file_len && r.read_exact(&mut buf).is_ok() && {
            let len = u32::from_le_bytes([buf[4], buf[5], buf[6], buf[7]]);
            u32::from_le_bytes([buf[0], buf[1], buf[2], buf[3]]) == MAGIC
                && len <= MAX_BODY
                && offset + (HEADER_BYTES as u64) + len as u64 <= file_len
                && {
                    buf.resize(HEADER_BYTES + len as usize, 0);
                    r.read_exact(&mut buf[HEADER_BYTES..]).is_ok()
                }
        };
        let parsed = if whole { parse_at(&buf) } else { None };
        let decoded = parsed.and_then(|(epoch, sampled, duplicates, body, size)| {
            decode_body(body).map(|d| (epoch, sampled, duplicates, d, size))
        });
        let Some((epoch, sampled, duplicates, (table, writer, seq, batch), size)) = decoded else {
            return damaged(
                path, offset, file_len, is_last, last_epoch, lsn, rec, max_epoch,
            );
        };
        if last_epoch.is_some_and(|e| epoch < e) {
            return Err(WalError::Corrupt {
                path: path.to_owned(),
                offset,
                reason: format!("epoch {epoch} after epoch {}", last_epoch.unwrap_or(0)),
            });
        }
        last_epoch = Some(epoch);
        *max_epoch = (*max_epoch).max(epoch);
        apply(Record {
            lsn,
            epoch,
            sampled,
            duplicates,
            table,
            writer,
            seq,
            batch,
        })?;
        rec.records += 1;
        rec.first_lsn.get_or_insert(lsn);
        lsn += 1;
        offset += size as u64;
    }
}

/// Decides what a damaged record at `offset` is (see the module docs) and cuts it if it is a
/// torn tail.
#[allow(clippy::too_many_arguments)]
fn damaged(
    path: &Path,
    offset: u64,
    file_len: u64,
    is_last: bool,
    before: Option<u64>,
    lsn: u64,
    rec: &mut Recovery,
    max_epoch: &mut u64,
) -> Result<u64, WalError> {
    let corrupt = |reason: String| WalError::Corrupt {
        path: path.to_owned(),
        offset,
        reason,
    };
    if !is_last {
        return Err(corrupt(
            "a damaged record in a segment that was fsynced before the next one began".into(),
        ));
    }
    // Look for intact records after the damage.
    let mut rest = Vec::new();
    let mut f = File::open(path).map_err(io("opening", path))?;
    std::io::Seek::seek(&mut f, std::io::SeekFrom::Start(offset)).map_err(io("reading", path))?;
    f.read_to_end(&mut rest).map_err(io("reading", path))?;
    let magic = MAGIC.to_le_bytes();
    let mut after = Vec::new();
    let mut i = 1;
    while i + HEADER_BYTES <= rest.len() {
        if rest[i..i + 4] == magic
            && let Some((epoch, _, _, _, size)) = parse_at(&rest[i..])
        {
            after.push(epoch);
            i += size;
            continue;
        }
        i += 1;
    }
    let last = after.iter().copied().chain(before).max();
    if let Some(last) = last {
        if let Some(&e) = after.iter().find(|&&e| e != last) {
            return Err(corrupt(format!(
                "intact records of an earlier write (epoch {e}) follow it, so that write was \
                 fsynced (the last write was epoch {last})"
            )));
        }
        if let Some(b) = before
            && b + 1 < last
        {
            return Err(corrupt(format!(
                "the record before it is from write {b} and intact records of write {last} \
                 follow it, so whole fsynced writes lie in the damage"
            )));
        }
    }
    let cut = file_len - offset;
    tracing::warn!(path = %path.display(), offset, cut_bytes = cut, intact_after = after.len(),
        "write-ahead log: cut a torn tail of {cut} bytes at byte {offset} (the last write before \
         a crash, never fsynced, so none of it was acknowledged)");
    durable::truncate_synced(path, offset).map_err(io("cutting", path))?;
    rec.cut_bytes += cut;
    rec.cut_from = Some(path.to_owned());
    if let Some(l) = last {
        *max_epoch = (*max_epoch).max(l);
    }
    Ok(lsn)
}

/// What the flusher has made durable.
#[derive(Debug, Clone, Default)]
struct Durable {
    /// Every lsn below this is on disk.
    upto: u64,
    /// The write error that stopped the log, until a checkpoint resets it.
    failed: Option<Arc<str>>,
}

struct Shared {
    buf: Vec<u8>,
    next_lsn: u64,
    epoch: u64,
    /// A rotation asked for: (first lsn of the new segment, byte offset in `buf` where it starts).
    rotate: Option<(u64, usize)>,
    /// The first lsn of the segment being written.
    segment: u64,
    /// Bytes written to the log since the last rotation.
    since_rotation: u64,
    failed: Option<Arc<str>>,
    fail: Option<WalFailPoint>,
    stop: bool,
    /// A fresh segment for the flusher (after a failed log was reset).
    new_file: Option<File>,
    /// The flusher died (an injected crash); nothing more becomes durable.
    dead: bool,
}

struct Inner {
    dir: PathBuf,
    shared: Mutex<Shared>,
    /// Wakes the flusher.
    work: Condvar,
    /// Wakes [`Wal::rotate`] when the flusher finished a rotation.
    rotated: Condvar,
    durable: watch::Sender<Durable>,
    /// Past this many bytes since the last checkpoint, [`Wal::wants_checkpoint`] fires.
    checkpoint_bytes: u64,
    wants_checkpoint: Notify,
    /// Buffers written and fsynced, and the records in them.
    flushes: std::sync::atomic::AtomicU64,
}

impl Inner {
    fn lock(&self) -> MutexGuard<'_, Shared> {
        self.shared.lock().unwrap_or_else(|p| p.into_inner())
    }
}

/// The log of one replay server. Dropping it stops the flusher after it wrote what it has.
pub struct Wal {
    inner: Arc<Inner>,
    flusher: Option<JoinHandle<()>>,
}

impl std::fmt::Debug for Wal {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Wal").field("dir", &self.inner.dir).finish()
    }
}

impl Wal {
    /// Recovers the log in `dir` (creating it if needed): every intact record, oldest first, goes
    /// to `apply`; a torn tail is cut; damage elsewhere is refused. The log then continues in a
    /// new segment at lsn `max(end of the log, min_next_lsn)` (a checkpoint may hold records the
    /// log lost in a torn tail; their lsns are never reused). `checkpoint_bytes`: see
    /// [`wants_checkpoint`](Self::wants_checkpoint).
    pub fn open(
        dir: &Path,
        min_next_lsn: u64,
        checkpoint_bytes: u64,
        mut apply: impl FnMut(Record) -> Result<(), WalError>,
    ) -> Result<(Wal, Recovery), WalError> {
        fs::create_dir_all(dir).map_err(io("creating", dir))?;
        let segs = segments(dir)?;
        let mut rec = Recovery {
            segments: segs.len(),
            ..Recovery::default()
        };
        let mut end = 0u64;
        let mut max_epoch = 0u64;
        for (i, (first, path)) in segs.iter().enumerate() {
            if i > 0 && *first < end {
                return Err(WalError::Corrupt {
                    path: path.clone(),
                    offset: 0,
                    reason: format!(
                        "it starts at lsn {first}, but the segment before it ends at lsn {end}"
                    ),
                });
            }
            end = read_segment(
                path,
                *first,
                i + 1 == segs.len(),
                &mut apply,
                &mut rec,
                &mut max_epoch,
            )?;
        }
        let next = end.max(min_next_lsn);
        rec.next_lsn = next;
        let file = durable::create_synced(&dir.join(segment_name(next))).or_else(|e| {
            // An empty segment at this lsn is left from a start that crashed before writing.
            if e.kind() == std::io::ErrorKind::AlreadyExists {
                fs::OpenOptions::new()
                    .append(true)
                    .open(dir.join(segment_name(next)))
            } else {
                Err(e)
            }
        });
        let file = file.map_err(io("creating a segment in", dir))?;
        let (durable, _) = watch::channel(Durable {
            upto: next,
            failed: None,
        });
        let inner = Arc::new(Inner {
            dir: dir.to_owned(),
            shared: Mutex::new(Shared {
                buf: Vec::with_capacity(1 << 20),
                next_lsn: next,
                epoch: max_epoch + 1,
                rotate: None,
                segment: next,
                since_rotation: 0,
                failed: None,
                fail: None,
                stop: false,
                new_file: None,
                dead: false,
            }),
            work: Condvar::new(),
            rotated: Condvar::new(),
            durable,
            checkpoint_bytes: checkpoint_bytes.max(1),
            wants_checkpoint: Notify::new(),
            flushes: std::sync::atomic::AtomicU64::new(0),
        });
        let inner2 = inner.clone();
        let flusher = std::thread::Builder::new()
            .name("replay-wal".into())
            .spawn(move || flusher(inner2, file, next))
            .map_err(io("starting the flusher for", dir))?;
        Ok((
            Wal {
                inner,
                flusher: Some(flusher),
            },
            rec,
        ))
    }

    pub fn dir(&self) -> &Path {
        &self.inner.dir
    }

    /// Appends a record (call under the table's lock, so the log's order is the table's) and
    /// returns its lsn. Refused once the log has failed.
    pub fn append(&self, e: &Encoded, sampled: u64, duplicates: u64) -> Result<u64, WalError> {
        let mut s = self.inner.lock();
        if let Some(f) = &s.failed {
            return Err(WalError::Failed(f.clone()));
        }
        if s.stop || s.dead {
            return Err(WalError::Closed);
        }
        let lsn = s.next_lsn;
        s.next_lsn += 1;
        let mut header = [0u8; HEADER_BYTES];
        header[0..4].copy_from_slice(&MAGIC.to_le_bytes());
        header[4..8].copy_from_slice(&(e.body.len() as u32).to_le_bytes());
        header[12..20].copy_from_slice(&s.epoch.to_le_bytes());
        header[20..28].copy_from_slice(&sampled.to_le_bytes());
        header[28..36].copy_from_slice(&duplicates.to_le_bytes());
        let mut h = Hasher::new();
        h.update(&header[4..8]);
        h.update(&header[12..HEADER_BYTES]);
        h.combine(&e.crc);
        header[8..12].copy_from_slice(&h.finalize().to_le_bytes());
        s.buf.extend_from_slice(&header);
        s.buf.extend_from_slice(&e.body);
        drop(s);
        self.inner.work.notify_one();
        Ok(lsn)
    }

    /// The lsn of the newest record appended (a duplicate waits for it: the batch it duplicates
    /// may still be on its way to disk).
    pub fn tail(&self) -> Option<u64> {
        self.inner.lock().next_lsn.checked_sub(1)
    }

    /// Fails if the log has failed (no new record would be accepted).
    pub fn check(&self) -> Result<(), WalError> {
        match &self.inner.lock().failed {
            Some(f) => Err(WalError::Failed(f.clone())),
            None => Ok(()),
        }
    }

    pub fn is_failed(&self) -> bool {
        self.inner.lock().failed.is_some()
    }

    /// A receiver to wait on with [`wait_durable`](Self::wait_durable).
    pub fn watcher(&self) -> DurableWatch {
        DurableWatch(self.inner.durable.subscribe())
    }

    /// Waits until record `lsn` is on disk, or the log failed before it got there.
    pub async fn wait_durable(&self, lsn: u64) -> Result<(), WalError> {
        self.watcher().wait(lsn).await
    }

    /// Resolves when the log has grown past `checkpoint_bytes` since the last checkpoint, or has
    /// failed (a checkpoint is what resets it).
    pub async fn wants_checkpoint(&self) {
        self.inner.wants_checkpoint.notified().await
    }

    /// Buffers the flusher has written and fsynced (each one group commit).
    pub fn flushes(&self) -> u64 {
        self.inner
            .flushes
            .load(std::sync::atomic::Ordering::Relaxed)
    }

    /// Bytes in the log since the last checkpoint's rotation.
    pub fn bytes_since_checkpoint(&self) -> u64 {
        self.inner.lock().since_rotation
    }

    /// Starts a new segment at the next lsn R and returns R once every record below R is in the
    /// old segment and fsynced (a checkpoint taken after this holds everything below R). On a
    /// failed log nothing is written: R is returned at once.
    pub fn rotate(&self) -> Result<u64, WalError> {
        let mut s = self.inner.lock();
        if s.failed.is_some() || s.dead {
            return Ok(s.next_lsn);
        }
        let r = match s.rotate {
            Some((r, _)) => r,
            // The current segment holds no record yet (nothing appended since the last
            // rotation): every record below R is already in older, fsynced segments.
            None if s.segment == s.next_lsn => return Ok(s.next_lsn),
            None => {
                let r = s.next_lsn;
                let off = s.buf.len();
                s.rotate = Some((r, off));
                r
            }
        };
        self.inner.work.notify_one();
        while s.segment < r && s.failed.is_none() && !s.dead {
            s = self
                .inner
                .rotated
                .wait(s)
                .unwrap_or_else(|p| p.into_inner());
        }
        if s.dead {
            return Err(WalError::Closed);
        }
        // On a failure the records below R may not be in the log, but the checkpoint about to be
        // taken holds them, and `truncate_before` then restarts the log.
        Ok(r)
    }

    /// After a checkpoint holding every record below `r` is durable: deletes the segments before
    /// `r`. If the log had failed, deletes every segment and starts afresh at the next lsn, and
    /// inserts are accepted again.
    pub fn truncate_before(&self, r: u64) -> Result<(), WalError> {
        let dir = &self.inner.dir;
        let mut s = self.inner.lock();
        if s.failed.is_some() {
            // Nothing was appended since the failure, so the checkpoint holds every record.
            let next = s.next_lsn;
            for (_, path) in segments(dir)? {
                fs::remove_file(&path).map_err(io("removing", &path))?;
            }
            let file = durable::create_synced(&dir.join(segment_name(next)))
                .map_err(io("creating a segment in", dir))?;
            s.buf.clear();
            s.rotate = None;
            s.segment = next;
            s.since_rotation = 0;
            s.failed = None;
            s.fail = None;
            s.new_file = Some(file);
            drop(s);
            self.inner.durable.send_modify(|d| {
                d.upto = next;
                d.failed = None;
            });
            self.inner.work.notify_one();
            tracing::info!(
                lsn = next,
                "write-ahead log restarted after a checkpoint; inserts are accepted again"
            );
            return Ok(());
        }
        drop(s);
        let mut removed = 0;
        for (first, path) in segments(dir)? {
            if first < r {
                fs::remove_file(&path).map_err(io("removing", &path))?;
                removed += 1;
            }
        }
        if removed > 0 {
            durable::fsync(dir).map_err(io("fsyncing", dir))?;
        }
        Ok(())
    }

    /// Test hook: the flusher's next write fails or stops as `fail` says.
    pub fn inject(&self, fail: WalFailPoint) {
        self.inner.lock().fail = Some(fail);
    }
}

impl Drop for Wal {
    fn drop(&mut self) {
        self.inner.lock().stop = true;
        self.inner.work.notify_one();
        if let Some(h) = self.flusher.take() {
            let _ = h.join();
        }
    }
}

/// Waits for durability; one per insert stream.
pub struct DurableWatch(watch::Receiver<Durable>);

impl DurableWatch {
    /// Waits until record `lsn` is on disk (`Ok`), or the log failed before it got there.
    pub async fn wait(&mut self, lsn: u64) -> Result<(), WalError> {
        let d = self
            .0
            .wait_for(|d| d.upto > lsn || d.failed.is_some())
            .await
            .map_err(|_| WalError::Closed)?;
        if d.upto > lsn {
            return Ok(());
        }
        Err(WalError::Failed(
            d.failed.clone().unwrap_or_else(|| "unknown".into()),
        ))
    }
}

/// How one buffer's write ended.
enum Flushed {
    Done,
    /// An injected crash: the flusher stops as a killed process would.
    Died,
}

/// Writes `buf` (split at a rotation if one was asked for) and fsyncs it.
fn write_buf(
    dir: &Path,
    file: &mut File,
    path: &mut PathBuf,
    buf: &[u8],
    rotate: Option<(u64, usize)>,
    fail: Option<WalFailPoint>,
) -> Result<Flushed, String> {
    use std::io::Write;
    let (old, new) = match rotate {
        Some((_, off)) => buf.split_at(off),
        None => (buf, &buf[buf.len()..]),
    };
    let first = if old.is_empty() { new } else { old };
    match fail {
        Some(WalFailPoint::DiskFull) => {
            let e = std::io::Error::from_raw_os_error(28);
            return Err(format!("writing {}: {e} (injected)", path.display()));
        }
        Some(WalFailPoint::CrashBeforeFsync) => {
            let _ = file.write_all(first);
            return Ok(Flushed::Died);
        }
        Some(WalFailPoint::CrashMidWrite) => {
            let _ = file.write_all(&first[..first.len() / 2]);
            return Ok(Flushed::Died);
        }
        None => {}
    }
    if !old.is_empty() {
        durable::append_synced(file, old)
            .map_err(|e| format!("writing {}: {e}", path.display()))?;
    }
    if let Some((r, _)) = rotate {
        let p = dir.join(segment_name(r));
        *file = durable::create_synced(&p).map_err(|e| format!("creating {}: {e}", p.display()))?;
        *path = p;
    }
    if !new.is_empty() {
        durable::append_synced(file, new)
            .map_err(|e| format!("writing {}: {e}", path.display()))?;
    }
    Ok(Flushed::Done)
}

/// The group-commit loop: take everything appended, write it, fsync once, publish.
fn flusher(inner: Arc<Inner>, mut file: File, first: u64) {
    let mut path = inner.dir.join(segment_name(first));
    let mut spare: Vec<u8> = Vec::with_capacity(1 << 20);
    loop {
        let (upto, rotate, fail) = {
            let mut s = inner.lock();
            loop {
                if let Some(f) = s.new_file.take() {
                    file = f;
                    path = inner.dir.join(segment_name(s.segment));
                }
                if s.failed.is_none() && (!s.buf.is_empty() || s.rotate.is_some()) {
                    break;
                }
                if s.stop {
                    return;
                }
                s = inner.work.wait(s).unwrap_or_else(|p| p.into_inner());
            }
            std::mem::swap(&mut s.buf, &mut spare);
            s.epoch += 1;
            (s.next_lsn, s.rotate.take(), s.fail.take())
        };
        let result = write_buf(&inner.dir, &mut file, &mut path, &spare, rotate, fail);
        let mut s = inner.lock();
        match result {
            Ok(Flushed::Done) => {
                match rotate {
                    Some((r, off)) => {
                        s.segment = r;
                        s.since_rotation = (spare.len() - off) as u64;
                    }
                    None => s.since_rotation += spare.len() as u64,
                }
                let big = s.since_rotation >= inner.checkpoint_bytes;
                drop(s);
                inner
                    .flushes
                    .fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                inner.rotated.notify_all();
                inner.durable.send_modify(|d| d.upto = d.upto.max(upto));
                if big {
                    inner.wants_checkpoint.notify_one();
                }
            }
            Ok(Flushed::Died) => {
                s.dead = true;
                drop(s);
                inner.rotated.notify_all();
                inner.durable.send_modify(|d| {
                    d.failed = Some("the log's flusher stopped (an injected crash)".into())
                });
                return;
            }
            Err(msg) => {
                tracing::error!(error = %msg, "write-ahead log failed; refusing inserts until a checkpoint succeeds");
                let msg: Arc<str> = msg.into();
                s.failed = Some(msg.clone());
                s.buf.clear();
                s.rotate = None;
                drop(s);
                inner.rotated.notify_all();
                inner.durable.send_modify(|d| d.failed = Some(msg));
                inner.wants_checkpoint.notify_one();
            }
        }
        spare.clear();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::checkpoint::{Checkpointer, restore_latest};
    use crate::config::RateLimiterConfig;
    use crate::table::tests::{cfg, rows};
    use crate::table::{Table, TableError};
    use std::time::{Duration, Instant};

    fn soon() -> Instant {
        Instant::now() + Duration::from_secs(5)
    }

    /// A crash-restart: the newest checkpoint in `dir/ckpt` (if any), then the log in `dir/wal`.
    fn open(dir: &Path) -> (Arc<Table>, Arc<Wal>, Recovery) {
        let c = cfg(1000, RateLimiterConfig::disabled());
        let restored =
            restore_latest(&dir.join("ckpt"), std::slice::from_ref(&c), 64).expect("restore");
        let wal_from = restored.as_ref().and_then(|r| r.wal_from);
        let mut t = match restored {
            Some(mut r) => r.tables.remove(0).table,
            None => Table::new(c),
        };
        let (wal, rec) = crate::server::recover(
            &dir.join("wal"),
            std::slice::from_ref(&t),
            wal_from,
            1 << 30,
        )
        .expect("recovers");
        let wal = Arc::new(wal);
        t.set_wal(wal.clone());
        (Arc::new(t), wal, rec)
    }

    fn ids(t: &Table) -> Vec<u32> {
        let st = t.lock();
        (st.store.oldest()..st.store.total)
            .map(|g| st.store.reward[(g % st.store.capacity as u64) as usize] as u32)
            .collect()
    }

    async fn put(t: &Table, r: std::ops::Range<u32>, seq: u64) -> Result<(), TableError> {
        t.insert_as(&rows(r, seq.is_multiple_of(2)), Some(("w", seq)), soon())
            .await
            .map(|_| ())
    }

    /// The one segment holding records, and the (offset, size) of each of its records.
    fn records(dir: &Path) -> (PathBuf, Vec<(usize, usize)>) {
        let (_, path) = segments(&dir.join("wal"))
            .expect("ls")
            .into_iter()
            .find(|(_, p)| fs::metadata(p).map(|m| m.len() > 0).unwrap_or(false))
            .expect("a segment with records");
        let bytes = fs::read(&path).expect("read");
        let mut out = Vec::new();
        let mut o = 0;
        while let Some((_, _, _, _, size)) = parse_at(&bytes[o..]) {
            out.push((o, size));
            o += size;
        }
        assert_eq!(o, bytes.len(), "every byte is in a record");
        (path, out)
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn acknowledged_batches_survive_a_crash_and_a_checkpoint_truncates_the_log() {
        let dir = tempfile::tempdir().expect("tempdir");
        {
            let (t, _wal, rec) = open(dir.path());
            assert_eq!(rec.records, 0);
            put(&t, 0..10, 1).await.expect("durable");
            put(&t, 10..20, 2).await.expect("durable");
            t.sample(5, soon()).await.expect("sample");
            put(&t, 20..25, 3).await.expect("durable");
        } // a crash: no checkpoint, no shutdown
        let (t, wal, rec) = open(dir.path());
        assert_eq!((rec.records, rec.cut_bytes), (3, 0));
        assert_eq!(ids(&t), (0..25).collect::<Vec<_>>());
        let st = t.stats();
        assert_eq!((st.inserted_real, st.inserted_hindsight), (15, 10));
        assert_eq!(
            st.sampled, 5,
            "the sample counter travels with the next record"
        );
        // Exactly-once survives: the writer's resend of seq 3 is a duplicate.
        let again = t
            .insert_as(&rows(20..25, false), Some(("w", 3)), soon())
            .await
            .expect("answered");
        assert!(again.duplicate);

        // A checkpoint truncates the log it covers; the restart reads the checkpoint, then only
        // the records after it.
        let mut ck = Checkpointer::new(dir.path().join("ckpt"), 2, 16)
            .expect("checkpointer")
            .with_wal(wal.clone());
        let w = ck.write(std::slice::from_ref(&t)).expect("checkpoint");
        assert_eq!(w.transitions, 25);
        // Another checkpoint with no insert since (only a sample): nothing to rotate.
        t.sample(1, soon()).await.expect("sample");
        ck.write(std::slice::from_ref(&t))
            .expect("a checkpoint right after another");
        assert!(!wal.is_failed());
        let segs = segments(&dir.path().join("wal")).expect("ls");
        assert_eq!(segs.len(), 1, "older segments are deleted: {segs:?}");
        assert_eq!(fs::metadata(&segs[0].1).expect("stat").len(), 0);
        put(&t, 25..30, 4).await.expect("durable");
        drop((t, wal, ck));
        let (t, _wal, rec) = open(dir.path());
        assert_eq!(
            rec.records, 1,
            "only the record after the checkpoint is read"
        );
        assert_eq!(ids(&t), (0..30).collect::<Vec<_>>());
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_kill_between_write_and_fsync_loses_nothing_acknowledged() {
        let dir = tempfile::tempdir().expect("tempdir");
        {
            let (t, wal, _) = open(dir.path());
            put(&t, 0..10, 1).await.expect("durable");
            wal.inject(WalFailPoint::CrashBeforeFsync);
            let e = put(&t, 10..20, 2).await.expect_err("never acknowledged");
            assert!(matches!(e, TableError::Log { .. }), "{e}");
        }
        // The unsynced write reached the page cache whole, so it is read back: stored, though it
        // was never acknowledged (its resend will be a duplicate). What was acknowledged is there.
        let (t, _wal, rec) = open(dir.path());
        assert_eq!(rec.cut_bytes, 0);
        assert_eq!(ids(&t), (0..20).collect::<Vec<_>>());
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_crash_mid_record_cuts_the_torn_tail_and_says_how_much() {
        let dir = tempfile::tempdir().expect("tempdir");
        let (path, before) = {
            let (t, wal, _) = open(dir.path());
            put(&t, 0..10, 1).await.expect("durable");
            let (path, recs) = records(dir.path());
            let len = recs.iter().map(|r| r.1).sum::<usize>();
            wal.inject(WalFailPoint::CrashMidWrite);
            assert!(put(&t, 10..20, 2).await.is_err(), "never acknowledged");
            (path, len as u64)
        };
        let torn = fs::metadata(&path).expect("stat").len();
        assert!(torn > before, "half a record was written");
        let (t, wal, rec) = open(dir.path());
        assert_eq!(rec.cut_bytes, torn - before);
        assert_eq!(rec.cut_from.as_deref(), Some(path.as_path()));
        assert_eq!(fs::metadata(&path).expect("stat").len(), before);
        assert_eq!(ids(&t), (0..10).collect::<Vec<_>>());
        // The log goes on cleanly after the cut, across another crash.
        put(&t, 20..30, 2).await.expect("durable");
        drop((t, wal));
        let (t, _wal, rec) = open(dir.path());
        assert_eq!((rec.records, rec.cut_bytes), (2, 0));
        assert_eq!(ids(&t), (0..10).chain(20..30).collect::<Vec<_>>());
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_corrupt_byte_mid_log_is_refused_and_a_damaged_last_write_is_cut() {
        let dir = tempfile::tempdir().expect("tempdir");
        {
            let (t, _wal, _) = open(dir.path());
            // Three inserts, each acknowledged before the next: three writes (epochs).
            for (k, seq) in [(0u32, 1u64), (10, 2), (20, 3)] {
                put(&t, k..k + 10, seq).await.expect("durable");
            }
        }
        let (path, recs) = records(dir.path());
        assert_eq!(recs.len(), 3);
        let clean = fs::read(&path).expect("read");
        let flip = |at: usize| {
            let mut b = clean.clone();
            b[at] ^= 0x40;
            #[allow(clippy::disallowed_methods)] // a test fixture, written directly
            fs::write(&path, b).expect("write");
        };

        // A byte in the middle record: an intact, later write follows, so that record was
        // fsynced and acknowledged. Refused, naming the file and offset.
        let (mid, size) = recs[1];
        flip(mid + size / 2);
        let c = cfg(1000, RateLimiterConfig::disabled());
        let err = crate::server::recover(
            &dir.path().join("wal"),
            &[Table::new(c.clone())],
            None,
            1 << 30,
        )
        .expect_err("refused");
        match &err {
            WalError::Corrupt {
                offset, path: p, ..
            } => {
                assert_eq!((*offset, p), (mid as u64, &path));
            }
            other => panic!("not Corrupt: {other}"),
        }
        assert!(err.to_string().contains("truncate -s"), "{err}");
        assert_eq!(
            fs::read(&path).expect("read").len(),
            clean.len(),
            "nothing was cut"
        );

        // The same damage in the last write: it may be torn, so it is cut.
        let (last, size) = recs[2];
        flip(last + size / 2);
        let (t, _wal, rec) = open(dir.path());
        assert_eq!(rec.cut_bytes, size as u64);
        assert_eq!(ids(&t), (0..20).collect::<Vec<_>>());
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_full_disk_refuses_inserts_and_loses_nothing_acknowledged() {
        let dir = tempfile::tempdir().expect("tempdir");
        {
            let (t, wal, _) = open(dir.path());
            put(&t, 0..10, 1).await.expect("durable");
            wal.inject(WalFailPoint::DiskFull);
            let e = put(&t, 10..20, 2).await.expect_err("not durable");
            assert!(e.to_string().contains("No space left on device"), "{e}");
            assert!(e.to_string().contains("not acknowledged"), "{e}");
            // The log now refuses before anything is stored.
            let size = t.stats().size;
            let e = put(&t, 20..30, 3).await.expect_err("refused");
            assert!(matches!(e, TableError::Log { .. }), "{e}");
            assert_eq!(t.stats().size, size, "a refused insert stored nothing");
        }
        // Crash while the disk is full: what was acknowledged is there.
        let (t, wal, _) = open(dir.path());
        assert_eq!(ids(&t), (0..10).collect::<Vec<_>>());

        // Full again; then space is freed and a checkpoint succeeds: it holds what is in memory
        // and restarts the log, and inserts are accepted again.
        wal.inject(WalFailPoint::DiskFull);
        assert!(put(&t, 10..20, 2).await.is_err());
        let mut ck = Checkpointer::new(dir.path().join("ckpt"), 2, 16)
            .expect("checkpointer")
            .with_wal(wal.clone());
        ck.write(std::slice::from_ref(&t)).expect("checkpoint");
        assert!(!wal.is_failed());
        let again = t
            .insert_as(&rows(10..20, true), Some(("w", 2)), soon())
            .await
            .expect("the resend is answered");
        assert!(
            again.duplicate,
            "the checkpoint made the unacknowledged batch durable"
        );
        put(&t, 20..30, 3).await.expect("durable again");
        drop((t, wal, ck));
        let (t, _wal, _) = open(dir.path());
        assert_eq!(ids(&t), (0..30).collect::<Vec<_>>());
    }
}
