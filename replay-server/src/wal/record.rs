//! A record of the write-ahead log: how one stored batch is laid out on disk, encoded and read
//! back. (The log itself, segments, group commit and recovery, is [`super`].)
//!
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

use crc32fast::Hasher;
use proto::replay::TransitionBatch;

/// "HWRL" in a little-endian u32.
pub const MAGIC: u32 = u32::from_le_bytes(*b"HWRL");
/// magic, len, crc, epoch, sampled, duplicates.
pub const HEADER_BYTES: usize = 36;
/// Longer bodies than this are damage, not records (a batch is at most one gRPC message).
pub(super) const MAX_BODY: u32 = 1 << 30;
/// Records written before the columns were run-length encoded (still read).
const KIND_INSERT_RAW: u8 = 1;
const KIND_INSERT: u8 = 2;
const COLUMN_RAW: u8 = 0;
const COLUMN_RUNS: u8 = 1;

/// A batch's record body, encoded before any lock is taken.
pub struct Encoded {
    pub(super) body: Vec<u8>,
    pub(super) crc: Hasher,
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
pub(super) fn decode_body(b: &[u8]) -> Option<(String, String, u64, TransitionBatch)> {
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
pub(super) fn parse_at(bytes: &[u8]) -> Option<(u64, u64, u64, &[u8], usize)> {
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::table::tests::rows;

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
}
