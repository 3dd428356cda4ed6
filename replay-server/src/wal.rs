//! The write-ahead log: every stored batch is appended here, and acknowledged only once its
//! record is on disk.
//!
//! On disk, beside the checkpoints (`<checkpoint_dir>/wal/`):
//! ```text
//! wal-<first lsn>.log   segments; the i-th record of a segment has lsn first + i
//! ```
//! A record is a 36-byte header and a body, little-endian:
//! ```text
//! magic u32 | len u32 (body bytes) | crc32 u32 (of everything after it) | epoch u64
//! | sampled u64 | duplicates u64 (the table's counters when the batch was stored) | body
//! body: kind u8 | table name (u8 length + bytes) | writer (u16 length + bytes)
//!       | sequence u64 | rows u32 | obs_dim u32 | act_dim u32 | columns
//! kind 2 (written): obs, next_obs, action, reward, terminal (f32), hindsight (u8), each matrix
//!       column by column, each column either raw (u8 0 | rows elements) or as runs of equal
//!       elements (u8 1 | runs u32 | runs × (length u32 | element))
//! kind 1 (read only, logs written before kind 2): the six matrices raw, row-major
//! ```
//!
//! **Runs.** An actor's batch is a few whole episodes, and within an episode the goal and the
//! workspace latent (18 of an observation's 20 numbers, in obs and in next_obs) are the same in
//! every row, as are most rewards, terminals and hindsight flags. So 36 of the 45 numbers of a
//! row are long runs, and a record is 4–6× smaller than the raw columns (4.1× for `hwr bench
//! replay`'s batches of two 25-step episodes; longer episodes shrink more). Equality is bitwise,
//! so every value reads back exactly. A column that does not shrink is written raw.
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
use proto::replay::TransitionBatch;
use tokio::sync::{Notify, watch};

/// "HWRL" in a little-endian u32.
pub const MAGIC: u32 = u32::from_le_bytes(*b"HWRL");
/// magic, len, crc, epoch, sampled, duplicates.
pub const HEADER_BYTES: usize = 36;
const SEGMENT_PREFIX: &str = "wal-";
const SEGMENT_SUFFIX: &str = ".log";
/// Longer bodies than this are damage, not records (a batch is at most one gRPC message).
const MAX_BODY: u32 = 1 << 30;
/// Records written before the columns were run-length encoded (still read).
const KIND_INSERT_RAW: u8 = 1;
const KIND_INSERT: u8 = 2;
const COLUMN_RAW: u8 = 0;
const COLUMN_RUNS: u8 = 1;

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

/// A batch's record body, encoded before any lock is taken.
pub struct Encoded {
    body: Vec<u8>,
    crc: Hasher,
}

fn encode_head(table: &str, writer: &str, seq: u64, n: usize, od: usize, ad: usize) -> Vec<u8> {
    let mut body = Vec::with_capacity(32 + table.len() + writer.len() + n * (2 * od + ad + 2));
    body.push(KIND_INSERT);
    body.push(table.len() as u8);
    body.extend_from_slice(table.as_bytes());
    body.extend_from_slice(&(writer.len() as u16).to_le_bytes());
    body.extend_from_slice(writer.as_bytes());
    body.extend_from_slice(&seq.to_le_bytes());
    body.extend_from_slice(&(n as u32).to_le_bytes());
    body.extend_from_slice(&(od as u32).to_le_bytes());
    body.extend_from_slice(&(ad as u32).to_le_bytes());
    body
}

/// Appends the `cols` columns of a row-major matrix of `rows` rows, whose element `k` (in
/// row-major order) is `at(k)` as `W` little-endian bytes, column by column: each as runs of
/// equal elements when that is shorter, raw otherwise.
fn push_columns<const W: usize>(
    body: &mut Vec<u8>,
    rows: usize,
    cols: usize,
    at: impl Fn(usize) -> [u8; W],
) {
    for c in 0..cols {
        let cell = |r: usize| at(r * cols + c);
        let runs = 1 + (1..rows).filter(|&r| cell(r) != cell(r - 1)).count();
        if rows == 0 || runs * (4 + W) >= rows * W {
            body.push(COLUMN_RAW);
            body.reserve(rows * W);
            (0..rows).for_each(|r| body.extend_from_slice(&cell(r)));
            continue;
        }
        body.push(COLUMN_RUNS);
        body.extend_from_slice(&(runs as u32).to_le_bytes());
        let mut start = 0;
        for r in 1..=rows {
            if r == rows || cell(r) != cell(start) {
                body.extend_from_slice(&((r - start) as u32).to_le_bytes());
                body.extend_from_slice(&cell(start));
                start = r;
            }
        }
    }
}

fn encoded(body: Vec<u8>) -> Encoded {
    let mut crc = Hasher::new();
    crc.update(&body);
    Encoded { body, crc }
}

/// Encodes an insert of `batch` into `table` by `writer` (empty: none) with `seq`.
pub fn encode_insert(table: &str, writer: &str, seq: u64, batch: &TransitionBatch) -> Encoded {
    let (n, od, ad) = (batch.len(), batch.obs_dim, batch.act_dim);
    let mut body = encode_head(table, writer, seq, n, od, ad);
    for (col, dim) in [
        (&batch.obs, od),
        (&batch.next_obs, od),
        (&batch.action, ad),
        (&batch.reward, 1),
        (&batch.terminal, 1),
    ] {
        push_columns::<4>(&mut body, n, dim, |k| col[k].to_le_bytes());
    }
    push_columns::<1>(&mut body, n, 1, |k| [u8::from(batch.hindsight[k])]);
    encoded(body)
}

/// Like [`encode_insert`], straight from the wire columns (already little-endian f32 and 0/1
/// bytes), which `wire` borrows from the request.
pub fn encode_insert_wire(
    table: &str,
    writer: &str,
    seq: u64,
    wire: &proto::replay::WireColumns<'_>,
) -> Encoded {
    let (n, od, ad) = (wire.count, wire.obs_dim, wire.act_dim);
    let mut body = encode_head(table, writer, seq, n, od, ad);
    for (col, dim) in [
        (wire.obs, od),
        (wire.next_obs, od),
        (wire.action, ad),
        (wire.reward, 1),
        (wire.terminal, 1),
    ] {
        push_columns::<4>(&mut body, n, dim, |k| {
            let e = &col[4 * k..4 * k + 4];
            [e[0], e[1], e[2], e[3]]
        });
    }
    push_columns::<1>(&mut body, n, 1, |k| [wire.hindsight[k]]);
    encoded(body)
}

/// One record read back.
#[derive(Debug, Clone)]
pub struct Record {
    pub lsn: u64,
    pub epoch: u64,
    /// The table's sampled and duplicate counters when the batch was stored.
    pub sampled: u64,
    pub duplicates: u64,
    pub table: String,
    /// Empty: no writer.
    pub writer: String,
    pub seq: u64,
    pub batch: TransitionBatch,
}

/// The next `k` bytes of `r`, consumed.
fn take<'a>(r: &mut &'a [u8], k: usize) -> Option<&'a [u8]> {
    if r.len() < k {
        return None;
    }
    let (h, t) = r.split_at(k);
    *r = t;
    Some(h)
}

/// Reads `cols` columns of `rows` elements of `W` bytes written by [`push_columns`] (or, for
/// `raw`, the row-major matrix as it was written before) from `r` into a row-major matrix.
fn take_columns<const W: usize>(
    r: &mut &[u8],
    rows: usize,
    cols: usize,
    raw: bool,
) -> Option<Vec<u8>> {
    let len = rows.checked_mul(cols)?.checked_mul(W)?;
    // A batch was one gRPC message: a length past that is damage (and would not be allocated).
    if len > MAX_BODY as usize {
        return None;
    }
    if raw {
        return take(r, len).map(<[u8]>::to_vec);
    }
    let mut m = vec![0u8; len];
    for c in 0..cols {
        match take(r, 1)?[0] {
            COLUMN_RAW => {
                let col = take(r, rows.checked_mul(W)?)?;
                for (row, e) in col.chunks_exact(W).enumerate() {
                    m[(row * cols + c) * W..][..W].copy_from_slice(e);
                }
            }
            COLUMN_RUNS => {
                let runs = u32::from_le_bytes(take(r, 4)?.try_into().ok()?) as usize;
                let mut row = 0usize;
                for _ in 0..runs {
                    let n = u32::from_le_bytes(take(r, 4)?.try_into().ok()?) as usize;
                    let e = take(r, W)?;
                    if n == 0 || row.checked_add(n)? > rows {
                        return None;
                    }
                    for i in row..row + n {
                        m[(i * cols + c) * W..][..W].copy_from_slice(e);
                    }
                    row += n;
                }
                if row != rows {
                    return None;
                }
            }
            _ => return None,
        }
    }
    Some(m)
}

/// Reads a body; `None` if it is malformed (recovery treats that as damage).
fn decode_body(b: &[u8]) -> Option<(String, String, u64, TransitionBatch)> {
    let mut r = b;
    let raw = match take(&mut r, 1)?[0] {
        KIND_INSERT => false,
        KIND_INSERT_RAW => true,
        _ => return None,
    };
    let tl = take(&mut r, 1)?[0] as usize;
    let table = String::from_utf8(take(&mut r, tl)?.to_vec()).ok()?;
    let wl = u16::from_le_bytes(take(&mut r, 2)?.try_into().ok()?) as usize;
    let writer = String::from_utf8(take(&mut r, wl)?.to_vec()).ok()?;
    let seq = u64::from_le_bytes(take(&mut r, 8)?.try_into().ok()?);
    let n = u32::from_le_bytes(take(&mut r, 4)?.try_into().ok()?) as usize;
    let od = u32::from_le_bytes(take(&mut r, 4)?.try_into().ok()?) as usize;
    let ad = u32::from_le_bytes(take(&mut r, 4)?.try_into().ok()?) as usize;
    let obs = take_columns::<4>(&mut r, n, od, raw)?;
    let next_obs = take_columns::<4>(&mut r, n, od, raw)?;
    let action = take_columns::<4>(&mut r, n, ad, raw)?;
    let reward = take_columns::<4>(&mut r, n, 1, raw)?;
    let terminal = take_columns::<4>(&mut r, n, 1, raw)?;
    let hindsight = take_columns::<1>(&mut r, n, 1, raw)?;
    if !r.is_empty() {
        return None;
    }
    let batch = TransitionBatch::from_columns(proto::replay::WireColumns {
        count: n,
        obs_dim: od,
        act_dim: ad,
        obs: &obs,
        action: &action,
        reward: &reward,
        next_obs: &next_obs,
        terminal: &terminal,
        hindsight: &hindsight,
    })
    .ok()?;
    Some((table, writer, seq, batch))
}

fn header_crc(header: &[u8], body: &[u8]) -> u32 {
    let mut h = Hasher::new();
    h.update(&header[4..8]);
    h.update(&header[12..HEADER_BYTES]);
    h.update(body);
    h.finalize()
}

/// The record at the start of `bytes`, if it is whole and intact: (header fields, body, size).
fn parse_at(bytes: &[u8]) -> Option<(u64, u64, u64, &[u8], usize)> {
    if bytes.len() < HEADER_BYTES {
        return None;
    }
    let u32_at =
        |o: usize| u32::from_le_bytes([bytes[o], bytes[o + 1], bytes[o + 2], bytes[o + 3]]);
    let u64_at = |o: usize| {
        let mut a = [0u8; 8];
        a.copy_from_slice(&bytes[o..o + 8]);
        u64::from_le_bytes(a)
    };
    if u32_at(0) != MAGIC {
        return None;
    }
    let len = u32_at(4);
    if len > MAX_BODY || bytes.len() < HEADER_BYTES + len as usize {
        return None;
    }
    let body = &bytes[HEADER_BYTES..HEADER_BYTES + len as usize];
    if header_crc(&bytes[..HEADER_BYTES], body) != u32_at(8) {
        return None;
    }
    Some((
        u64_at(12),
        u64_at(20),
        u64_at(28),
        body,
        HEADER_BYTES + len as usize,
    ))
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

    /// Two episodes as an actor sends them: position moving, goal and latent fixed, with -0.0 and
    /// a subnormal among the fixed numbers (runs compare bits: both must come back as they were).
    fn actor_batch() -> TransitionBatch {
        let (od, ad) = (20, 2);
        let mut b = TransitionBatch::with_capacity(od, ad, 60);
        for (e, len) in [(0u8, 35), (1, 25)] {
            let mut fixed: Vec<f32> = (2..od)
                .map(|k| (k as f32 * 0.37 + f32::from(e)).sin())
                .collect();
            fixed[3] = -0.0;
            fixed[5] = 1e-40; // subnormal
            for i in 0..len {
                let p = [i as f32 * 0.7, 3.0 + i as f32 * 0.1];
                let o: Vec<f32> = p.iter().chain(&fixed).copied().collect();
                let no: Vec<f32> = [p[0] + 0.7, p[1] + 0.1]
                    .iter()
                    .chain(&fixed)
                    .copied()
                    .collect();
                let last = i + 1 == len;
                let r = if last { 8.0 } else { -0.06 };
                b.push(&o, &[0.6, 0.8], r, &no, last, e == 1);
            }
        }
        b
    }

    fn bits(b: &TransitionBatch) -> Vec<u32> {
        [&b.obs, &b.next_obs, &b.action, &b.reward, &b.terminal]
            .into_iter()
            .flat_map(|c| c.iter().map(|v| v.to_bits()))
            .collect()
    }

    #[test]
    fn actor_shaped_batches_shrink_by_runs_and_read_back_bit_exact() {
        let b = actor_batch();
        let raw_bytes = b.len() * (4 * (2 * b.obs_dim + b.act_dim + 2) + 1);
        let e = encode_insert("t", "w", 3, &b);
        assert!(
            e.body.len() * 4 < raw_bytes,
            "{} body bytes for {raw_bytes} raw",
            e.body.len()
        );
        let (_, _, _, back) = decode_body(&e.body).expect("decodes");
        assert_eq!(bits(&back), bits(&b));
        assert_eq!(back.hindsight, b.hindsight);
        assert!(back.obs[7] == 1e-40 && back.obs[5].to_bits() == (-0.0f32).to_bits());
        // The wire path writes the same bytes.
        let wire = b.to_wire().expect("valid");
        let w = encode_insert_wire("t", "w", 3, &(&wire).into());
        assert_eq!(w.body, e.body);
    }

    #[test]
    fn records_of_the_raw_kind_written_before_runs_still_read_back() {
        let b = rows(0..9, true);
        let mut body = encode_head("t", "w", 4, b.len(), b.obs_dim, b.act_dim);
        body[0] = KIND_INSERT_RAW;
        for col in [&b.obs, &b.next_obs, &b.action, &b.reward, &b.terminal] {
            body.extend(col.iter().flat_map(|v| v.to_le_bytes()));
        }
        body.extend(b.hindsight.iter().map(|&h| h as u8));
        let (table, writer, seq, back) = decode_body(&body).expect("decodes");
        assert_eq!((table.as_str(), writer.as_str(), seq), ("t", "w", 4));
        assert_eq!(back, b);
        // An unknown kind is not a record.
        body[0] = 7;
        assert!(decode_body(&body).is_none());
    }

    #[test]
    fn malformed_runs_are_not_records() {
        let e = encode_insert("t", "w", 3, &actor_batch());
        assert!(decode_body(&e.body).is_some());
        // Find the first run-encoded column (after the head) and break its run lengths.
        let head = encode_head("t", "w", 3, 60, 20, 2).len();
        let mut at = head;
        // obs column 0 (position x) is raw: flag + 60 floats.
        assert_eq!(e.body[at], COLUMN_RAW);
        at += 1 + 60 * 4;
        assert_eq!(e.body[at], COLUMN_RAW, "obs column 1 is raw too");
        at += 1 + 60 * 4;
        assert_eq!(e.body[at], COLUMN_RUNS, "obs column 2 (the goal) is runs");
        for (offset, value) in [(5, 0u32), (5, 36), (1, 1)] {
            // A run of length 0, runs past the rows, and a run count that leaves rows short.
            let mut bad = e.body.clone();
            bad[at + offset..at + offset + 4].copy_from_slice(&value.to_le_bytes());
            assert!(decode_body(&bad).is_none(), "offset {offset} value {value}");
        }
        let mut bad = e.body.clone();
        bad[at] = 9;
        assert!(decode_body(&bad).is_none(), "an unknown column flag");
    }

    proptest::proptest! {
        #[test]
        fn any_batch_reads_back_as_written(
            n in 1usize..40,
            od in 1usize..5,
            ad in 1usize..3,
            values in proptest::collection::vec(0u8..3, 0..1000),
        ) {
            // Values from a set of three, so that columns have runs of every length.
            let v = |k: usize| [0.5f32, -1.25, 3.0][usize::from(values.get(k).copied().unwrap_or(0))];
            let mut b = TransitionBatch::with_capacity(od, ad, n);
            let mut k = 0;
            let mut next = || { k += 1; v(k) };
            for _ in 0..n {
                let o: Vec<f32> = (0..od).map(|_| next()).collect();
                let a: Vec<f32> = (0..ad).map(|_| next()).collect();
                let no: Vec<f32> = (0..od).map(|_| next()).collect();
                let r = next();
                let t = next() > 0.0;
                let h = next() < 0.0;
                b.push(&o, &a, r, &no, t, h);
            }
            let e = encode_insert("table", "writer", 11, &b);
            let (_, _, seq, back) = decode_body(&e.body).expect("decodes");
            proptest::prop_assert_eq!(seq, 11);
            proptest::prop_assert_eq!(back, b);
        }
    }

    #[test]
    fn wire_and_batch_encodings_are_the_same_bytes() {
        let b = rows(0..7, true);
        let wire = b.to_wire().expect("valid");
        let a = encode_insert("t", "w", 9, &b);
        let c = encode_insert_wire("t", "w", 9, &(&wire).into());
        assert_eq!(a.body, c.body);
        assert_eq!(a.crc.clone().finalize(), c.crc.clone().finalize());
        let (table, writer, seq, back) = decode_body(&a.body).expect("decodes");
        assert_eq!((table.as_str(), writer.as_str(), seq), ("t", "w", 9));
        assert_eq!(back, b);
        // A body cut short or with a byte too many is not a record.
        assert!(decode_body(&a.body[..a.body.len() - 1]).is_none());
        let mut long = a.body.clone();
        long.push(0);
        assert!(decode_body(&long).is_none());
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
