//! A table: a preallocated columnar ring of transitions (FIFO eviction), a uniform selector and a
//! rate limiter, behind one mutex. Blocking calls wait on a [`Notify`] with a deadline; they never
//! sleep-poll.
//!
//! Memory: `capacity * row_bytes` allocated up front with zeroed pages, so the resident size grows
//! as the ring fills: obs, next_obs, action and reward as f32, terminal and hindsight packed in
//! one flag byte; for obs_dim 20, act_dim 2 that is 173 bytes a transition, 173 MB at 1M.
//!
//! **Architecture Invariant:** a batch is stored whole or not at all. Every check that can fail
//! runs before the first byte is copied, and the copy happens under the lock.

use std::collections::HashMap;
use std::sync::atomic::{AtomicU32, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use proto::replay::{RateLimiterInfo, Row, RowSink, TableInfo, TransitionBatch};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use tokio::sync::Notify;

use crate::config::TableConfig;
use crate::limiter::RateLimiter;
use crate::wal::Wal;

/// Why a table refused a call.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TableError {
    #[error("table `{table}` has {field} {expected}, the batch has {got}")]
    Dims {
        table: String,
        field: &'static str,
        expected: usize,
        got: usize,
    },
    #[error("batch of {rows} transitions exceeds table `{table}`'s capacity of {capacity}")]
    InsertTooLarge {
        table: String,
        rows: usize,
        capacity: usize,
    },
    #[error("batch_size must be at least 1")]
    ZeroBatch,
    #[error("batch_size {batch_size} exceeds table `{table}`'s capacity of {capacity}")]
    SampleTooLarge {
        table: String,
        batch_size: usize,
        capacity: usize,
    },
    #[error("{op} on table `{table}` waited {waited:?} without being admitted: {reason}")]
    DeadlineExceeded {
        table: String,
        op: &'static str,
        waited: Duration,
        reason: String,
    },
    #[error("table `{table}` is shutting down")]
    Closed { table: String },
    #[error("writer id of {len} bytes is longer than {MAX_WRITER_BYTES}")]
    WriterTooLong { len: usize },
    #[error("table `{table}` already tracks {MAX_WRITERS} writers; refusing a new one")]
    TooManyWriters { table: String },
    #[error("table `{table}`: {reason}")]
    Log { table: String, reason: String },
}

/// The columnar ring. Global insert index `g` lives in slot `g % capacity`.
#[derive(Debug)]
pub(crate) struct Store {
    pub obs_dim: usize,
    pub act_dim: usize,
    pub capacity: usize,
    pub obs: Vec<f32>,
    pub action: Vec<f32>,
    pub reward: Vec<f32>,
    pub next_obs: Vec<f32>,
    /// Per row: bit 0 terminal, bit 1 hindsight (both are flags by the batch invariant).
    pub flags: Vec<u8>,
    /// Rows stored now (≤ capacity).
    pub size: usize,
    /// Rows ever stored (real + hindsight); the next row gets this global index.
    pub total: u64,
}

impl Store {
    fn new(obs_dim: usize, act_dim: usize, capacity: usize) -> Self {
        // `vec![0.0; n]` asks the allocator for zeroed memory, which the OS maps lazily: pages
        // become resident only when written.
        Self {
            obs_dim,
            act_dim,
            capacity,
            obs: vec![0.0; capacity * obs_dim],
            action: vec![0.0; capacity * act_dim],
            reward: vec![0.0; capacity],
            next_obs: vec![0.0; capacity * obs_dim],
            flags: vec![0; capacity],
            size: 0,
            total: 0,
        }
    }

    /// Global index of the oldest stored row.
    pub fn oldest(&self) -> u64 {
        self.total - self.size as u64
    }

    fn slot(&self, global: u64) -> usize {
        (global % self.capacity as u64) as usize
    }

    /// Appends `b` (already validated against the dimensions and capacity), evicting the oldest.
    pub(crate) fn append(&mut self, b: &TransitionBatch) -> usize {
        let n = b.len();
        let (od, ad) = (self.obs_dim, self.act_dim);
        let mut done = 0;
        while done < n {
            let slot = self.slot(self.total + done as u64);
            let run = (n - done).min(self.capacity - slot);
            let (s, e) = (slot, slot + run);
            let (bs, be) = (done, done + run);
            self.obs[s * od..e * od].copy_from_slice(&b.obs[bs * od..be * od]);
            self.next_obs[s * od..e * od].copy_from_slice(&b.next_obs[bs * od..be * od]);
            self.action[s * ad..e * ad].copy_from_slice(&b.action[bs * ad..be * ad]);
            self.reward[s..e].copy_from_slice(&b.reward[bs..be]);
            let src = b.terminal[bs..be].iter().zip(&b.hindsight[bs..be]);
            for (dst, (&t, &h)) in self.flags[s..e].iter_mut().zip(src) {
                *dst = (t == 1.0) as u8 | (h as u8) << 1;
            }
            done += run;
        }
        let evicted = (self.size + n).saturating_sub(self.capacity);
        self.size = (self.size + n).min(self.capacity);
        self.total += n as u64;
        evicted
    }

    /// Copies the row at `slot` onto the end of `out`.
    pub(crate) fn push_row<S: RowSink>(&self, slot: usize, out: &mut S) {
        let (od, ad) = (self.obs_dim, self.act_dim);
        out.push_row(Row {
            obs: &self.obs[slot * od..(slot + 1) * od],
            action: &self.action[slot * ad..(slot + 1) * ad],
            reward: self.reward[slot],
            next_obs: &self.next_obs[slot * od..(slot + 1) * od],
            terminal: (self.flags[slot] & 1) as f32,
            hindsight: self.flags[slot] & 2 != 0,
        });
    }
}

pub(crate) struct State {
    pub store: Store,
    pub limiter: RateLimiter,
    pub rng: ChaCha8Rng,
    pub inserted_hindsight: u64,
    pub evicted: u64,
    /// While a checkpoint copies rows out, the global index of the next row it will copy; inserts
    /// that would evict a row at or past it wait.
    pub checkpoint_cursor: Option<u64>,
    pub closed: bool,
    /// The last sequence number stored for each writer id.
    pub writers: HashMap<String, u64>,
    /// Batches acknowledged as duplicates.
    pub duplicates: u64,
    /// The lsn of the last write-ahead log record applied (a checkpoint holds every record of
    /// this table up to it).
    pub last_lsn: Option<u64>,
}

/// Writers a table remembers at most; a new writer beyond this is refused.
pub const MAX_WRITERS: usize = 65_536;
/// Longest writer id.
pub const MAX_WRITER_BYTES: usize = 256;

/// What a table restored from a checkpoint starts with, besides its rows.
#[derive(Debug, Default)]
pub(crate) struct Restored {
    pub inserted_hindsight: u64,
    pub evicted: u64,
    pub writers: HashMap<String, u64>,
    pub duplicates: u64,
    pub last_lsn: Option<u64>,
}

/// Counters and state of a table at one instant.
#[derive(Debug, Clone, PartialEq)]
pub struct TableStats {
    pub size: usize,
    pub capacity: usize,
    pub inserted_real: u64,
    pub inserted_hindsight: u64,
    pub sampled: u64,
    pub evicted: u64,
    pub limiter: RateLimiter,
    pub can_insert: bool,
    pub can_sample: bool,
    pub inserts_waiting: u32,
    pub samples_waiting: u32,
    pub insert_blocked: Duration,
    pub sample_blocked: Duration,
    pub checkpointed_inserts: u64,
    pub duplicates: u64,
    pub writers: usize,
}

/// What an admitted insert did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Inserted {
    pub rows: usize,
    pub evicted: usize,
    pub size: usize,
    /// The writer had already stored this sequence: nothing was stored (`rows` is 0).
    pub duplicate: bool,
    /// With a write-ahead log: the record to wait for before acknowledging (for a duplicate,
    /// the newest record, since the batch it duplicates may still be on its way to disk).
    pub lsn: Option<u64>,
}

pub struct Table {
    cfg: TableConfig,
    pub(crate) state: Mutex<State>,
    /// Woken when an insert may have become possible (after a sample, a checkpoint step, close).
    pub(crate) insert_ready: Notify,
    /// Woken when a sample may have become possible (after an insert, close).
    sample_ready: Notify,
    inserts_waiting: AtomicU32,
    samples_waiting: AtomicU32,
    insert_blocked_ns: AtomicU64,
    sample_blocked_ns: AtomicU64,
    pub(crate) checkpointed_inserts: AtomicU64,
    /// Where stored batches are logged before they are acknowledged; none = no log.
    wal: Option<Arc<Wal>>,
}

/// Decrements a waiting counter and adds the time waited, however the wait ends.
/// Which side of the table a call waits on.
#[derive(Clone, Copy)]
enum Waits {
    Insert,
    Sample,
}

/// What one look at the table, under its lock, decided.
enum Attempt<T> {
    Done(T),
    /// Not now; the reason, for the deadline error.
    Wait(String),
}

struct WaitGuard<'a> {
    started: Option<Instant>,
    waiting: &'a AtomicU32,
    blocked_ns: &'a AtomicU64,
}

impl WaitGuard<'_> {
    fn start(&mut self) {
        if self.started.is_none() {
            self.started = Some(Instant::now());
            self.waiting.fetch_add(1, Ordering::Relaxed);
        }
    }
    fn waited(&self) -> Duration {
        self.started.map(|s| s.elapsed()).unwrap_or_default()
    }
}

impl Drop for WaitGuard<'_> {
    fn drop(&mut self) {
        if let Some(s) = self.started {
            self.waiting.fetch_sub(1, Ordering::Relaxed);
            let ns = u64::try_from(s.elapsed().as_nanos()).unwrap_or(u64::MAX);
            self.blocked_ns.fetch_add(ns, Ordering::Relaxed);
        }
    }
}

impl Table {
    /// An empty table. `cfg` must have passed [`TableConfig::validate`].
    pub fn new(cfg: TableConfig) -> Self {
        let store = Store::new(cfg.obs_dim, cfg.act_dim, cfg.capacity);
        let limiter = RateLimiter::new(cfg.rate_limiter);
        Self::from_parts(cfg, store, limiter, Restored::default())
    }

    pub(crate) fn from_parts(
        cfg: TableConfig,
        store: Store,
        limiter: RateLimiter,
        restored: Restored,
    ) -> Self {
        let rng = match cfg.seed {
            Some(s) => ChaCha8Rng::seed_from_u64(s),
            None => ChaCha8Rng::from_os_rng(),
        };
        let checkpointed = store.total;
        Self {
            state: Mutex::new(State {
                store,
                limiter,
                rng,
                inserted_hindsight: restored.inserted_hindsight,
                evicted: restored.evicted,
                checkpoint_cursor: None,
                closed: false,
                writers: restored.writers,
                duplicates: restored.duplicates,
                last_lsn: restored.last_lsn,
            }),
            cfg,
            insert_ready: Notify::new(),
            sample_ready: Notify::new(),
            inserts_waiting: AtomicU32::new(0),
            samples_waiting: AtomicU32::new(0),
            insert_blocked_ns: AtomicU64::new(0),
            sample_blocked_ns: AtomicU64::new(0),
            checkpointed_inserts: AtomicU64::new(checkpointed),
            wal: None,
        }
    }

    /// Logs every batch stored from now on in `wal`, acknowledging it only once durable.
    pub fn set_wal(&mut self, wal: Arc<Wal>) {
        self.wal = Some(wal);
    }

    pub fn wal(&self) -> Option<&Arc<Wal>> {
        self.wal.as_ref()
    }

    /// Applies a record read back from the log (recovery): stored without asking the rate
    /// limiter, since it was admitted before the crash. Records this table already holds (up to
    /// its `last_lsn`, e.g. from the checkpoint) and resends its writer table already has are
    /// skipped. Returns whether the record was applied.
    pub fn replay(&self, r: &crate::wal::Record) -> Result<bool, TableError> {
        self.check_insert(&r.batch)?;
        let mut st = self.lock();
        if st.last_lsn.is_some_and(|l| r.lsn <= l) {
            return Ok(false);
        }
        st.last_lsn = Some(r.lsn);
        if !r.writer.is_empty() && st.writers.get(&r.writer).is_some_and(|&l| r.seq <= l) {
            return Ok(false);
        }
        let real = r.batch.real_count() as u64;
        let evicted = st.store.append(&r.batch);
        st.limiter.inserted(real);
        st.inserted_hindsight += r.batch.len() as u64 - real;
        st.evicted += evicted as u64;
        if !r.writer.is_empty() {
            st.writers.insert(r.writer.clone(), r.seq);
        }
        if r.sampled > st.limiter.samples() {
            st.limiter = RateLimiter::with_counts(
                self.cfg.rate_limiter,
                st.limiter.real_inserts(),
                r.sampled,
            );
        }
        st.duplicates = st.duplicates.max(r.duplicates);
        Ok(true)
    }

    pub(crate) fn empty_store(cfg: &TableConfig) -> Store {
        Store::new(cfg.obs_dim, cfg.act_dim, cfg.capacity)
    }

    pub fn config(&self) -> &TableConfig {
        &self.cfg
    }

    pub fn name(&self) -> &str {
        &self.cfg.name
    }

    pub(crate) fn lock(&self) -> std::sync::MutexGuard<'_, State> {
        // A panic while holding the lock cannot leave a half-written batch visible (sizes are
        // updated after the copy), so a poisoned lock is still consistent.
        self.state.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Checks a batch against the table without touching it.
    pub fn check_insert(&self, b: &TransitionBatch) -> Result<(), TableError> {
        let t = || self.cfg.name.clone();
        if b.obs_dim != self.cfg.obs_dim {
            return Err(TableError::Dims {
                table: t(),
                field: "obs_dim",
                expected: self.cfg.obs_dim,
                got: b.obs_dim,
            });
        }
        if b.act_dim != self.cfg.act_dim {
            return Err(TableError::Dims {
                table: t(),
                field: "act_dim",
                expected: self.cfg.act_dim,
                got: b.act_dim,
            });
        }
        if b.len() > self.cfg.capacity {
            return Err(TableError::InsertTooLarge {
                table: t(),
                rows: b.len(),
                capacity: self.cfg.capacity,
            });
        }
        Ok(())
    }

    /// Stores `b` whole, waiting until the rate limiter admits it or `deadline` passes.
    /// `b` must be valid ([`TransitionBatch::validate`]); its dimensions are checked here.
    pub async fn insert(
        &self,
        b: &TransitionBatch,
        deadline: Instant,
    ) -> Result<Inserted, TableError> {
        self.insert_as(b, None, deadline).await
    }

    /// Like [`insert`](Self::insert), for a writer `(id, sequence)`: if the writer already stored
    /// a sequence at or above this one, the batch is a resend and is acknowledged as a duplicate
    /// without being stored or counted. The check and the store happen under one lock, so two
    /// streams of the same writer racing with the same batch store it once.
    /// With a write-ahead log, returns once the batch is durable.
    pub async fn insert_as(
        &self,
        b: &TransitionBatch,
        writer: Option<(&str, u64)>,
        deadline: Instant,
    ) -> Result<Inserted, TableError> {
        let done = self.insert_staged(b, None, writer, deadline).await?;
        if let (Some(wal), Some(lsn)) = (&self.wal, done.lsn) {
            wal.wait_durable(lsn).await.map_err(|e| self.log_error(e))?;
        }
        Ok(done)
    }

    pub(crate) fn log_error(&self, e: crate::wal::WalError) -> TableError {
        TableError::Log {
            table: self.cfg.name.clone(),
            reason: e.to_string(),
        }
    }

    /// Like [`insert_as`](Self::insert_as), but returns as soon as the batch is stored, before it
    /// is durable: the caller must wait for [`Inserted::lsn`] before acknowledging (the insert
    /// stream does, so that it can go on reading while the log fsyncs).
    /// `wire`, if given, is `b` as it came over the wire (the log copies its columns as they are).
    pub(crate) async fn insert_staged(
        &self,
        b: &TransitionBatch,
        wire: Option<proto::replay::WireColumns<'_>>,
        writer: Option<(&str, u64)>,
        deadline: Instant,
    ) -> Result<Inserted, TableError> {
        self.check_insert(b)?;
        if let Some((w, _)) = writer
            && w.len() > MAX_WRITER_BYTES
        {
            return Err(TableError::WriterTooLong { len: w.len() });
        }
        // Encoded before any lock is taken; under the lock it is only copied into the log.
        let record = self.wal.as_ref().map(|_| {
            let (w, seq) = writer.unwrap_or(("", 0));
            match wire {
                Some(wire) => crate::wal::encode_insert_wire(&self.cfg.name, w, seq, &wire),
                None => crate::wal::encode_insert(&self.cfg.name, w, seq, b),
            }
        });
        let real = b.real_count() as u64;
        let hindsight = b.len() as u64 - real;
        let mut gap_logged = false;
        let done = self
            .wait_until(Waits::Insert, deadline, |st| {
                if let Some((w, seq)) = writer {
                    match st.writers.get(w) {
                        Some(&last) if seq <= last => {
                            let lsn = match &self.wal {
                                Some(wal) => {
                                    wal.check().map_err(|e| self.log_error(e))?;
                                    wal.tail()
                                }
                                None => None,
                            };
                            st.duplicates += 1;
                            return Ok(Attempt::Done(Inserted {
                                rows: 0,
                                evicted: 0,
                                size: st.store.size,
                                duplicate: true,
                                lsn,
                            }));
                        }
                        Some(&last) if seq > last + 1 && !gap_logged => {
                            gap_logged = true;
                            // The writer forgets a batch only once it is acknowledged, so a gap
                            // means acknowledged batches are not here (a restart from a
                            // checkpoint with the log off).
                            tracing::warn!(table = %self.cfg.name, writer = w, from = last + 1, to = seq - 1,
                                "writer skipped sequence numbers: batches acknowledged to it are missing");
                        }
                        None if st.writers.len() >= MAX_WRITERS => {
                            return Err(TableError::TooManyWriters {
                                table: self.cfg.name.clone(),
                            });
                        }
                        _ => {}
                    }
                }
                let evicts = (st.store.size + b.len()).saturating_sub(st.store.capacity) as u64;
                let ckpt_ok = match st.checkpoint_cursor {
                    Some(c) => st.store.oldest() + evicts <= c,
                    None => true,
                };
                if !ckpt_ok {
                    return Ok(Attempt::Wait(
                        "a checkpoint is still copying the rows this insert would evict".to_string(),
                    ));
                }
                if !st.limiter.can_insert(real) {
                    return Ok(Attempt::Wait(st.limiter.insert_wait_reason()));
                }
                // Logged first: if the log refuses, nothing is stored.
                let lsn = match (&self.wal, &record) {
                    (Some(wal), Some(rec)) => {
                        let lsn = wal
                            .append(rec, st.limiter.samples(), st.duplicates)
                            .map_err(|e| self.log_error(e))?;
                        st.last_lsn = Some(lsn);
                        Some(lsn)
                    }
                    _ => None,
                };
                let evicted = st.store.append(b);
                st.limiter.inserted(real);
                st.inserted_hindsight += hindsight;
                st.evicted += evicted as u64;
                if let Some((w, seq)) = writer {
                    st.writers.insert(w.to_string(), seq);
                }
                Ok(Attempt::Done(Inserted {
                    rows: b.len(),
                    evicted,
                    size: st.store.size,
                    duplicate: false,
                    lsn,
                }))
            })
            .await?;
        if !done.duplicate {
            self.sample_ready.notify_waiters();
        }
        Ok(done)
    }

    /// The wait shared by inserts and samples. Under the table's lock, `attempt` either finishes
    /// (its value is returned, once the lock is released) or says why it must wait; then this
    /// waits for the other side's notification and tries again, until `deadline`. A closed table
    /// ends the wait with [`TableError::Closed`].
    async fn wait_until<T>(
        &self,
        kind: Waits,
        deadline: Instant,
        mut attempt: impl FnMut(&mut State) -> Result<Attempt<T>, TableError>,
    ) -> Result<T, TableError> {
        let (ready, waiting, blocked_ns, op) = match kind {
            Waits::Insert => (
                &self.insert_ready,
                &self.inserts_waiting,
                &self.insert_blocked_ns,
                "insert",
            ),
            Waits::Sample => (
                &self.sample_ready,
                &self.samples_waiting,
                &self.sample_blocked_ns,
                "sample",
            ),
        };
        let mut guard = WaitGuard {
            started: None,
            waiting,
            blocked_ns,
        };
        loop {
            let notified = ready.notified();
            tokio::pin!(notified);
            notified.as_mut().enable();
            let reason = {
                let mut st = self.lock();
                if st.closed {
                    return Err(TableError::Closed {
                        table: self.cfg.name.clone(),
                    });
                }
                match attempt(&mut st)? {
                    Attempt::Done(v) => return Ok(v),
                    Attempt::Wait(reason) => reason,
                }
            };
            guard.start();
            if tokio::time::timeout_at(deadline.into(), notified)
                .await
                .is_err()
            {
                return Err(TableError::DeadlineExceeded {
                    table: self.cfg.name.clone(),
                    op,
                    waited: guard.waited(),
                    reason,
                });
            }
        }
    }

    fn check_sample(&self, batch_size: usize) -> Result<(), TableError> {
        if batch_size == 0 {
            return Err(TableError::ZeroBatch);
        }
        if batch_size > self.cfg.capacity {
            return Err(TableError::SampleTooLarge {
                table: self.cfg.name.clone(),
                batch_size,
                capacity: self.cfg.capacity,
            });
        }
        Ok(())
    }

    /// Draws `batch_size` rows uniformly with replacement, waiting until the rate limiter admits
    /// the sample and the table holds at least `batch_size` rows, or `deadline` passes.
    pub async fn sample(
        &self,
        batch_size: usize,
        deadline: Instant,
    ) -> Result<TransitionBatch, TableError> {
        let (od, ad) = (self.cfg.obs_dim, self.cfg.act_dim);
        self.sample_into(
            batch_size,
            deadline,
            TransitionBatch::with_capacity(od, ad, batch_size),
        )
        .await
    }

    /// Like [`sample`](Self::sample), appending the rows to `out` (e.g. straight into wire
    /// columns).
    pub async fn sample_into<S: RowSink>(
        &self,
        batch_size: usize,
        deadline: Instant,
        mut out: S,
    ) -> Result<S, TableError> {
        self.check_sample(batch_size)?;
        self.wait_until(Waits::Sample, deadline, |st| {
            let size = st.store.size;
            if !st.limiter.can_sample() {
                return Ok(Attempt::Wait(st.limiter.sample_wait_reason()));
            }
            if size < batch_size {
                return Ok(Attempt::Wait(format!(
                    "the table holds {size} transitions, fewer than batch_size {batch_size}"
                )));
            }
            let State { store, rng, .. } = st;
            let oldest = store.oldest();
            for _ in 0..batch_size {
                let g = oldest + rng.random_range(0..size as u64);
                store.push_row(store.slot(g), &mut out);
            }
            st.limiter.sampled(batch_size as u64);
            Ok(Attempt::Done(()))
        })
        .await?;
        self.insert_ready.notify_waiters();
        Ok(out)
    }

    /// Refuses new work and wakes every waiter, which returns [`TableError::Closed`].
    pub fn close(&self) {
        self.lock().closed = true;
        self.insert_ready.notify_waiters();
        self.sample_ready.notify_waiters();
    }

    /// The last sequence number stored for each writer id (what exactly-once delivery and an
    /// audit of acknowledged inserts check against).
    pub fn writer_sequences(&self) -> HashMap<String, u64> {
        self.lock().writers.clone()
    }

    /// The table's counters, as `Info` reports them.
    pub fn info(&self) -> TableInfo {
        let s = self.stats();
        let c = self.config();
        let l = &s.limiter;
        TableInfo {
            name: c.name.clone(),
            obs_dim: c.obs_dim as u32,
            act_dim: c.act_dim as u32,
            capacity: s.capacity as u64,
            size: s.size as u64,
            inserted_real: s.inserted_real,
            inserted_hindsight: s.inserted_hindsight,
            sampled: s.sampled,
            evicted: s.evicted,
            rate_limiter: RateLimiterInfo {
                enabled: l.config().enabled,
                samples_per_insert: l.config().samples_per_insert,
                min_size_to_sample: l.config().min_size_to_sample,
                error_buffer: l.error_buffer(),
                diff: l.diff(),
                min_diff: l.min_diff(),
                max_diff: l.max_diff(),
                can_insert: s.can_insert,
                can_sample: s.can_sample,
                inserts_waiting: s.inserts_waiting,
                samples_waiting: s.samples_waiting,
            },
            insert_blocked_seconds: s.insert_blocked.as_secs_f64(),
            sample_blocked_seconds: s.sample_blocked.as_secs_f64(),
            checkpointed_inserts: s.checkpointed_inserts,
            duplicates: s.duplicates,
            writers: s.writers as u32,
        }
    }

    pub fn stats(&self) -> TableStats {
        let st = self.lock();
        TableStats {
            size: st.store.size,
            capacity: st.store.capacity,
            inserted_real: st.limiter.real_inserts(),
            inserted_hindsight: st.inserted_hindsight,
            sampled: st.limiter.samples(),
            evicted: st.evicted,
            limiter: st.limiter.clone(),
            can_insert: st.limiter.can_insert(1),
            can_sample: st.store.size > 0 && st.limiter.can_sample(),
            inserts_waiting: self.inserts_waiting.load(Ordering::Relaxed),
            samples_waiting: self.samples_waiting.load(Ordering::Relaxed),
            insert_blocked: Duration::from_nanos(self.insert_blocked_ns.load(Ordering::Relaxed)),
            sample_blocked: Duration::from_nanos(self.sample_blocked_ns.load(Ordering::Relaxed)),
            checkpointed_inserts: self.checkpointed_inserts.load(Ordering::Relaxed),
            duplicates: st.duplicates,
            writers: st.writers.len(),
        }
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::config::RateLimiterConfig;

    pub(crate) fn cfg(capacity: usize, limiter: RateLimiterConfig) -> TableConfig {
        TableConfig {
            name: "t".into(),
            obs_dim: 3,
            act_dim: 2,
            capacity,
            seed: Some(7),
            rate_limiter: limiter,
        }
    }

    /// Rows whose every value encodes their id, so samples can be traced back.
    pub(crate) fn rows(ids: std::ops::Range<u32>, hindsight: bool) -> TransitionBatch {
        let mut b = TransitionBatch::with_capacity(3, 2, ids.len());
        for id in ids {
            let v = id as f32;
            b.push(
                &[v, v + 0.25, v + 0.5],
                &[v, -v],
                v,
                &[v + 1.0, v + 1.25, v + 1.5],
                id % 5 == 0,
                hindsight,
            );
        }
        b
    }

    fn soon() -> Instant {
        Instant::now() + Duration::from_secs(5)
    }

    fn ids(b: &TransitionBatch) -> Vec<u32> {
        b.reward.iter().map(|&r| r as u32).collect()
    }

    #[tokio::test]
    async fn fifo_eviction_keeps_the_newest() {
        let t = Table::new(cfg(10, RateLimiterConfig::disabled()));
        let r = t.insert(&rows(0..7, false), soon()).await.expect("fits");
        assert_eq!((r.size, r.evicted), (7, 0));
        // Wraps around the ring: evicts 0..4.
        let r = t.insert(&rows(7..14, false), soon()).await.expect("fits");
        assert_eq!((r.size, r.evicted), (10, 4));
        {
            let st = t.lock();
            assert_eq!(st.store.oldest(), 4);
            let mut seen: Vec<u32> = (st.store.oldest()..st.store.total)
                .map(|g| st.store.reward[st.store.slot(g)] as u32)
                .collect();
            seen.sort();
            assert_eq!(seen, (4..14).collect::<Vec<_>>());
            // Rows stay intact across the wrap: obs and next_obs belong to the same id.
            for g in st.store.oldest()..st.store.total {
                let s = st.store.slot(g);
                let id = st.store.reward[s];
                assert_eq!(&st.store.obs[s * 3..s * 3 + 3], &[id, id + 0.25, id + 0.5]);
                assert_eq!(st.store.next_obs[s * 3], id + 1.0);
                assert_eq!(&st.store.action[s * 2..s * 2 + 2], &[id, -id]);
            }
        }
        let s = t.stats();
        assert_eq!((s.evicted, s.inserted_real), (4, 14));
        // Samples only ever return live rows.
        for _ in 0..50 {
            let b = t.sample(10, soon()).await.expect("samples");
            assert!(
                ids(&b).iter().all(|id| (4..14).contains(id)),
                "{:?}",
                ids(&b)
            );
            assert_eq!(b.validate(), Ok(()));
        }
    }

    #[tokio::test]
    async fn refusals_change_nothing() {
        let t = Table::new(cfg(10, RateLimiterConfig::disabled()));
        t.insert(&rows(0..3, false), soon()).await.expect("fits");
        let before = t.stats();
        assert!(matches!(
            t.insert(&rows(0..11, false), soon()).await,
            Err(TableError::InsertTooLarge {
                rows: 11,
                capacity: 10,
                ..
            })
        ));
        let mut wrong = rows(0..2, false);
        wrong.obs_dim = 4;
        assert!(matches!(
            t.insert(&wrong, soon()).await,
            Err(TableError::Dims {
                field: "obs_dim",
                expected: 3,
                got: 4,
                ..
            })
        ));
        assert_eq!(t.sample(0, soon()).await, Err(TableError::ZeroBatch));
        assert!(matches!(
            t.sample(11, soon()).await,
            Err(TableError::SampleTooLarge { batch_size: 11, .. })
        ));
        assert_eq!(t.stats(), before);
    }

    /// Chi-square goodness of fit of sampled row ids against the uniform distribution, fixed seed.
    /// With 99 degrees of freedom the 0.999 quantile is 148.2; a selector that favoured recent
    /// rows, or skipped the ring's wrapped part, lands far above it.
    #[tokio::test]
    async fn sampling_is_uniform() {
        let t = Table::new(cfg(100, RateLimiterConfig::disabled()));
        // Wrap the ring so the live rows are split across its end.
        t.insert(&rows(0..60, false), soon()).await.expect("fits");
        t.insert(&rows(60..160, false), soon()).await.expect("fits");
        let mut counts = [0u64; 100];
        let draws = 100_000;
        for _ in 0..draws / 100 {
            for id in ids(&t.sample(100, soon()).await.expect("samples")) {
                counts[(id - 60) as usize] += 1;
            }
        }
        let expected = draws as f64 / 100.0;
        let chi2: f64 = counts
            .iter()
            .map(|&c| (c as f64 - expected).powi(2) / expected)
            .sum();
        assert!(
            chi2 < 148.2,
            "chi-square {chi2} over 99 dof: not uniform, counts {counts:?}"
        );
        // And it is not trivially flat either (a broken "uniform" that cycles would give ~0).
        assert!(
            chi2 > 50.0,
            "chi-square {chi2} suspiciously low, counts {counts:?}"
        );
    }

    #[tokio::test]
    async fn blocked_calls_hit_their_deadline() {
        let lim = RateLimiterConfig {
            enabled: true,
            samples_per_insert: 1.0,
            min_size_to_sample: 4,
            error_buffer: Some(2.0),
        };
        let t = Table::new(cfg(100, lim));
        // Warm-up: sampling waits, and says why.
        let started = Instant::now();
        let err = t
            .sample(2, Instant::now() + Duration::from_millis(50))
            .await
            .expect_err("warming up");
        assert!(started.elapsed() < Duration::from_secs(2));
        match &err {
            TableError::DeadlineExceeded {
                op: "sample",
                reason,
                ..
            } => {
                assert!(reason.contains("warming up"), "{reason}")
            }
            other => panic!("{other:?}"),
        }
        t.insert(&rows(0..4, false), soon())
            .await
            .expect("warm-up insert");
        // diff = 4 = offset; max_diff = 6: two more real inserts fit, then the learner is behind.
        t.insert(&rows(4..6, false), soon())
            .await
            .expect("within buffer");
        let err = t
            .insert(
                &rows(6..7, false),
                Instant::now() + Duration::from_millis(50),
            )
            .await
            .expect_err("learner behind");
        assert!(
            matches!(err, TableError::DeadlineExceeded { op: "insert", .. }),
            "{err:?}"
        );
        // Hindsight-only inserts are not limited.
        t.insert(&rows(100..110, true), soon())
            .await
            .expect("hindsight passes");
        let s = t.stats();
        assert_eq!((s.inserted_real, s.inserted_hindsight, s.size), (6, 10, 16));
        assert!(s.insert_blocked >= Duration::from_millis(40));
        assert!(s.sample_blocked >= Duration::from_millis(40));
        assert_eq!((s.inserts_waiting, s.samples_waiting), (0, 0));
    }

    #[tokio::test]
    async fn a_sample_unblocks_a_waiting_insert() {
        let lim = RateLimiterConfig {
            enabled: true,
            samples_per_insert: 1.0,
            min_size_to_sample: 2,
            error_buffer: Some(1.0),
        };
        let t = std::sync::Arc::new(Table::new(cfg(100, lim)));
        t.insert(&rows(0..3, false), soon())
            .await
            .expect("warm-up + 1");
        // diff = 3 > max_diff - spi = 2: blocked until the learner samples.
        let t2 = t.clone();
        let waiter = tokio::spawn(async move { t2.insert(&rows(3..4, false), soon()).await });
        tokio::time::sleep(Duration::from_millis(30)).await;
        assert!(!waiter.is_finished());
        assert_eq!(t.stats().inserts_waiting, 1);
        t.sample(1, soon()).await.expect("sample admitted");
        let r = waiter
            .await
            .expect("joins")
            .expect("admitted after the sample");
        assert_eq!(r.size, 4);
    }

    #[tokio::test]
    async fn a_writer_resend_is_stored_once() {
        let t = Table::new(cfg(100, RateLimiterConfig::disabled()));
        // Writer "a"'s batch `seq`: five rows numbered from seq·10.
        let send = |seq: u32| {
            let (t, b) = (&t, rows(seq * 10..seq * 10 + 5, false));
            async move { t.insert_as(&b, Some(("a", seq as u64)), soon()).await }
        };
        for seq in 1..=3 {
            let r = send(seq).await.expect("stored");
            assert!(!r.duplicate);
        }
        // Reconnected, resending 2 and 3, then new work as 4; another writer is independent.
        for seq in [2u32, 3] {
            let r = send(seq).await.expect("acknowledged");
            assert!(r.duplicate && r.rows == 0, "{r:?}");
        }
        t.insert_as(&rows(40..45, false), Some(("a", 4)), soon())
            .await
            .expect("stored");
        t.insert_as(&rows(50..55, false), Some(("b", 2)), soon())
            .await
            .expect("stored");
        t.insert(&rows(60..65, false), soon())
            .await
            .expect("no writer, no dedup");
        let s = t.stats();
        assert_eq!(
            (s.size, s.inserted_real, s.duplicates, s.writers),
            (30, 30, 2, 2)
        );
        let long = "x".repeat(MAX_WRITER_BYTES + 1);
        assert!(matches!(
            t.insert_as(&rows(0..1, false), Some((&long, 1)), soon())
                .await,
            Err(TableError::WriterTooLong { .. })
        ));
    }

    #[tokio::test]
    async fn close_wakes_waiters() {
        let t = std::sync::Arc::new(Table::new(cfg(100, RateLimiterConfig::default())));
        let t2 = t.clone();
        let waiter = tokio::spawn(async move { t2.sample(1, soon()).await });
        tokio::time::sleep(Duration::from_millis(20)).await;
        t.close();
        let r = tokio::time::timeout(Duration::from_secs(1), waiter).await;
        assert!(matches!(r, Ok(Ok(Err(TableError::Closed { .. })))), "{r:?}");
    }
}
