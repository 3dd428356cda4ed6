//! The replay service's wire format and its domain batch.
//!
//! **Invariant:** a [`TransitionBatch`] that came from [`TransitionBatch::from_wire`] or passed
//! [`TransitionBatch::validate`] is non-empty, its columns agree on the row count, every float is
//! finite, every terminal is 0.0 or 1.0.

use bytes::Bytes;

pub use crate::replay_info::{CheckpointInfo, RateLimiterInfo, TableInfo};

/// Generated messages and the tonic client and server for `hwr.replay.v1`.
pub mod v1 {
    tonic::include_proto!("hwr.replay.v1");
}

/// Why a batch was refused. Each message names the column, the row and the values involved, so a
/// client can tell exactly what it sent wrong.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum BatchError {
    #[error("empty batch: count is 0")]
    Empty,
    #[error("{field} is 0")]
    ZeroDim { field: &'static str },
    #[error(
        "column `{column}` has {got} bytes, expected {expected} ({count} rows x {width} x {elem_bytes} bytes)"
    )]
    Length {
        column: &'static str,
        got: usize,
        expected: usize,
        count: usize,
        width: usize,
        elem_bytes: usize,
    },
    #[error("column `{column}` has {got} values, expected {expected}")]
    Values {
        column: &'static str,
        got: usize,
        expected: usize,
    },
    #[error("column `{column}` row {row} element {element} is {value}, not a finite number")]
    NotFinite {
        column: &'static str,
        row: usize,
        element: usize,
        value: f32,
    },
    #[error("column `terminal` row {row} is {value}, expected 0.0 or 1.0")]
    BadTerminal { row: usize, value: f32 },
    #[error("column `hindsight` row {row} is {value}, expected 0 (real) or 1 (hindsight)")]
    BadHindsight { row: usize, value: u8 },
    #[error("batch of {count} rows x {width} is too large to address")]
    Overflow { count: usize, width: usize },
}

/// `n` transitions, columnar and row-major: row `i` of `obs` is `obs[i*obs_dim..(i+1)*obs_dim]`.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct TransitionBatch {
    pub obs_dim: usize,
    pub act_dim: usize,
    pub obs: Vec<f32>,
    pub action: Vec<f32>,
    pub reward: Vec<f32>,
    pub next_obs: Vec<f32>,
    /// 1.0 where the episode ended in a terminal state (goal or collision), else 0.0.
    pub terminal: Vec<f32>,
    /// true for a hindsight-relabeled transition, false for a real environment step.
    pub hindsight: Vec<bool>,
}

impl TransitionBatch {
    /// An empty batch with room for `rows` transitions.
    pub fn with_capacity(obs_dim: usize, act_dim: usize, rows: usize) -> Self {
        Self {
            obs_dim,
            act_dim,
            obs: Vec::with_capacity(rows * obs_dim),
            action: Vec::with_capacity(rows * act_dim),
            reward: Vec::with_capacity(rows),
            next_obs: Vec::with_capacity(rows * obs_dim),
            terminal: Vec::with_capacity(rows),
            hindsight: Vec::with_capacity(rows),
        }
    }

    /// Number of transitions (the length of `reward`).
    pub fn len(&self) -> usize {
        self.reward.len()
    }

    pub fn is_empty(&self) -> bool {
        self.reward.is_empty()
    }

    /// Real environment steps in the batch (the ones the rate limiter counts).
    pub fn real_count(&self) -> usize {
        self.hindsight.iter().filter(|h| !**h).count()
    }

    /// Appends one transition. Slices of the wrong length make the batch invalid, which
    /// [`validate`](Self::validate) and [`to_wire`](Self::to_wire) report.
    pub fn push(
        &mut self,
        obs: &[f32],
        action: &[f32],
        reward: f32,
        next_obs: &[f32],
        terminal: bool,
        hindsight: bool,
    ) {
        self.push_row(Row {
            obs,
            action,
            reward,
            next_obs,
            terminal: if terminal { 1.0 } else { 0.0 },
            hindsight,
        });
    }

    /// Checks the invariant in the module docs.
    pub fn validate(&self) -> Result<(), BatchError> {
        let n = self.len();
        if n == 0 {
            return Err(BatchError::Empty);
        }
        check_dims(self.obs_dim, self.act_dim)?;
        let cols: [(&'static str, &[f32], usize); 5] = [
            ("obs", &self.obs, self.obs_dim),
            ("action", &self.action, self.act_dim),
            ("reward", &self.reward, 1),
            ("next_obs", &self.next_obs, self.obs_dim),
            ("terminal", &self.terminal, 1),
        ];
        for (column, values, width) in cols {
            let expected = n
                .checked_mul(width)
                .ok_or(BatchError::Overflow { count: n, width })?;
            if values.len() != expected {
                return Err(BatchError::Values {
                    column,
                    got: values.len(),
                    expected,
                });
            }
            check_finite(column, values, width)?;
        }
        if self.hindsight.len() != n {
            return Err(BatchError::Values {
                column: "hindsight",
                got: self.hindsight.len(),
                expected: n,
            });
        }
        check_terminal(&self.terminal)
    }

    /// The wire message, after [`validate`](Self::validate).
    pub fn to_wire(&self) -> Result<v1::TransitionBatch, BatchError> {
        self.validate()?;
        let count = u32::try_from(self.len()).map_err(|_| BatchError::Overflow {
            count: self.len(),
            width: 1,
        })?;
        Ok(v1::TransitionBatch {
            count,
            obs_dim: dim_u32(self.obs_dim)?,
            act_dim: dim_u32(self.act_dim)?,
            obs: encode_f32(&self.obs),
            action: encode_f32(&self.action),
            reward: encode_f32(&self.reward),
            next_obs: encode_f32(&self.next_obs),
            terminal: encode_f32(&self.terminal),
            hindsight: Bytes::from(self.hindsight.iter().map(|&h| h as u8).collect::<Vec<u8>>()),
        })
    }

    /// Decodes and checks a wire batch: byte lengths against `count` and the dimensions, finite
    /// floats, terminal and hindsight flags.
    pub fn from_wire(wire: &v1::TransitionBatch) -> Result<Self, BatchError> {
        Self::from_columns(WireColumns::from(wire))
    }

    /// [`from_wire`](Self::from_wire) for columns in the wire layout wherever they are (a
    /// message, or a write-ahead log record).
    pub fn from_columns(wire: WireColumns<'_>) -> Result<Self, BatchError> {
        let n = wire.count;
        if n == 0 {
            return Err(BatchError::Empty);
        }
        let obs_dim = wire.obs_dim;
        let act_dim = wire.act_dim;
        check_dims(obs_dim, act_dim)?;
        let obs = decode_f32("obs", wire.obs, n, obs_dim)?;
        let action = decode_f32("action", wire.action, n, act_dim)?;
        let reward = decode_f32("reward", wire.reward, n, 1)?;
        let next_obs = decode_f32("next_obs", wire.next_obs, n, obs_dim)?;
        let terminal = decode_f32("terminal", wire.terminal, n, 1)?;
        check_terminal(&terminal)?;
        if wire.hindsight.len() != n {
            return Err(BatchError::Length {
                column: "hindsight",
                got: wire.hindsight.len(),
                expected: n,
                count: n,
                width: 1,
                elem_bytes: 1,
            });
        }
        let mut hindsight = Vec::with_capacity(n);
        for (row, &b) in wire.hindsight.iter().enumerate() {
            match b {
                0 => hindsight.push(false),
                1 => hindsight.push(true),
                value => return Err(BatchError::BadHindsight { row, value }),
            }
        }
        Ok(Self {
            obs_dim,
            act_dim,
            obs,
            action,
            reward,
            next_obs,
            terminal,
            hindsight,
        })
    }
}

impl TryFrom<&v1::TransitionBatch> for TransitionBatch {
    type Error = BatchError;
    fn try_from(wire: &v1::TransitionBatch) -> Result<Self, BatchError> {
        Self::from_wire(wire)
    }
}

impl TryFrom<&TransitionBatch> for v1::TransitionBatch {
    type Error = BatchError;
    fn try_from(batch: &TransitionBatch) -> Result<Self, BatchError> {
        batch.to_wire()
    }
}

fn dim_u32(d: usize) -> Result<u32, BatchError> {
    u32::try_from(d).map_err(|_| BatchError::Overflow { count: 1, width: d })
}

fn check_dims(obs_dim: usize, act_dim: usize) -> Result<(), BatchError> {
    if obs_dim == 0 {
        return Err(BatchError::ZeroDim { field: "obs_dim" });
    }
    if act_dim == 0 {
        return Err(BatchError::ZeroDim { field: "act_dim" });
    }
    Ok(())
}

fn check_finite(column: &'static str, values: &[f32], width: usize) -> Result<(), BatchError> {
    // One pass with a cheap test; the slow path only finds where.
    if values.iter().all(|v| v.is_finite()) {
        return Ok(());
    }
    let i = values.iter().position(|v| !v.is_finite()).unwrap_or(0);
    Err(BatchError::NotFinite {
        column,
        row: i / width.max(1),
        element: i % width.max(1),
        value: values[i],
    })
}

fn check_terminal(terminal: &[f32]) -> Result<(), BatchError> {
    match terminal.iter().position(|&t| t != 0.0 && t != 1.0) {
        None => Ok(()),
        Some(row) => Err(BatchError::BadTerminal {
            row,
            value: terminal[row],
        }),
    }
}

/// Packs f32 values as little-endian bytes.
pub fn encode_f32(values: &[f32]) -> Bytes {
    let mut out = vec![0u8; values.len() * 4];
    put_f32(&mut out, values);
    Bytes::from(out)
}

/// Writes `values` little-endian into `out` (exactly `4 * values.len()` bytes). A fixed-size
/// loop the compiler turns into a plain copy on little-endian machines.
fn put_f32(out: &mut [u8], values: &[f32]) {
    for (dst, v) in out.chunks_exact_mut(4).zip(values) {
        dst.copy_from_slice(&v.to_le_bytes());
    }
}

/// Anything rows can be appended to: a [`TransitionBatch`], or a [`WireBatchBuilder`] that
/// writes the wire columns directly.
pub trait RowSink {
    fn push_row(&mut self, row: Row<'_>);
}

/// One transition, borrowed from wherever it is stored; `terminal` is 1.0 or 0.0.
#[derive(Clone, Copy, Debug)]
pub struct Row<'a> {
    pub obs: &'a [f32],
    pub action: &'a [f32],
    pub reward: f32,
    pub next_obs: &'a [f32],
    pub terminal: f32,
    pub hindsight: bool,
}

impl RowSink for TransitionBatch {
    fn push_row(&mut self, row: Row<'_>) {
        self.obs.extend_from_slice(row.obs);
        self.action.extend_from_slice(row.action);
        self.reward.push(row.reward);
        self.next_obs.extend_from_slice(row.next_obs);
        self.terminal.push(row.terminal);
        self.hindsight.push(row.hindsight);
    }
}

/// Builds a wire batch row by row without an intermediate [`TransitionBatch`]. For rows that
/// were validated when they came in (the replay server's sample path): it does not check them
/// again.
#[derive(Debug)]
pub struct WireBatchBuilder {
    obs_dim: usize,
    act_dim: usize,
    rows: usize,
    obs: Vec<u8>,
    action: Vec<u8>,
    reward: Vec<u8>,
    next_obs: Vec<u8>,
    terminal: Vec<u8>,
    hindsight: Vec<u8>,
}

impl WireBatchBuilder {
    pub fn with_capacity(obs_dim: usize, act_dim: usize, rows: usize) -> Self {
        Self {
            obs_dim,
            act_dim,
            rows: 0,
            obs: Vec::with_capacity(rows * obs_dim * 4),
            action: Vec::with_capacity(rows * act_dim * 4),
            reward: Vec::with_capacity(rows * 4),
            next_obs: Vec::with_capacity(rows * obs_dim * 4),
            terminal: Vec::with_capacity(rows * 4),
            hindsight: Vec::with_capacity(rows),
        }
    }

    pub fn len(&self) -> usize {
        self.rows
    }

    pub fn is_empty(&self) -> bool {
        self.rows == 0
    }

    pub fn finish(self) -> v1::TransitionBatch {
        v1::TransitionBatch {
            count: self.rows as u32,
            obs_dim: self.obs_dim as u32,
            act_dim: self.act_dim as u32,
            obs: self.obs.into(),
            action: self.action.into(),
            reward: self.reward.into(),
            next_obs: self.next_obs.into(),
            terminal: self.terminal.into(),
            hindsight: self.hindsight.into(),
        }
    }
}

fn append_f32(out: &mut Vec<u8>, values: &[f32]) {
    let start = out.len();
    out.resize(start + values.len() * 4, 0);
    put_f32(&mut out[start..], values);
}

impl RowSink for WireBatchBuilder {
    fn push_row(&mut self, row: Row<'_>) {
        append_f32(&mut self.obs, row.obs);
        append_f32(&mut self.action, row.action);
        self.reward.extend_from_slice(&row.reward.to_le_bytes());
        append_f32(&mut self.next_obs, row.next_obs);
        self.terminal.extend_from_slice(&row.terminal.to_le_bytes());
        self.hindsight.push(row.hindsight as u8);
        self.rows += 1;
    }
}

/// Unpacks `count * width` little-endian f32 values of `column`, checking the byte length and that
/// every value is finite.
pub fn decode_f32(
    column: &'static str,
    bytes: &[u8],
    count: usize,
    width: usize,
) -> Result<Vec<f32>, BatchError> {
    let expected = count
        .checked_mul(width)
        .and_then(|v| v.checked_mul(4))
        .ok_or(BatchError::Overflow { count, width })?;
    if bytes.len() != expected {
        return Err(BatchError::Length {
            column,
            got: bytes.len(),
            expected,
            count,
            width,
            elem_bytes: 4,
        });
    }
    let mut values = vec![0f32; count * width];
    for (v, c) in values.iter_mut().zip(bytes.chunks_exact(4)) {
        *v = f32::from_le_bytes([c[0], c[1], c[2], c[3]]);
    }
    check_finite(column, &values, width)?;
    Ok(values)
}

/// The columns of a wire batch as received, borrowed: what the replay server stores and logs
/// without decoding them again. Take one only from a batch that passed
/// [`TransitionBatch::from_wire`] (the lengths are then consistent).
#[derive(Clone, Copy, Debug)]
pub struct WireColumns<'a> {
    pub count: usize,
    pub obs_dim: usize,
    pub act_dim: usize,
    /// `count × obs_dim` little-endian f32, row-major.
    pub obs: &'a [u8],
    /// `count × act_dim` little-endian f32.
    pub action: &'a [u8],
    /// `count` little-endian f32.
    pub reward: &'a [u8],
    /// `count × obs_dim` little-endian f32.
    pub next_obs: &'a [u8],
    /// `count` little-endian f32 (0 or 1).
    pub terminal: &'a [u8],
    /// `count` bytes, 0 or 1.
    pub hindsight: &'a [u8],
}

impl<'a> From<&'a v1::TransitionBatch> for WireColumns<'a> {
    fn from(w: &'a v1::TransitionBatch) -> Self {
        WireColumns {
            count: w.count as usize,
            obs_dim: w.obs_dim as usize,
            act_dim: w.act_dim as usize,
            obs: &w.obs,
            action: &w.action,
            reward: &w.reward,
            next_obs: &w.next_obs,
            terminal: &w.terminal,
            hindsight: &w.hindsight,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn batch(n: usize, obs_dim: usize, act_dim: usize) -> TransitionBatch {
        let mut b = TransitionBatch::with_capacity(obs_dim, act_dim, n);
        for i in 0..n {
            let o: Vec<f32> = (0..obs_dim).map(|k| (i * 100 + k) as f32 * 0.5).collect();
            let a: Vec<f32> = (0..act_dim).map(|k| -(k as f32) - i as f32).collect();
            let no: Vec<f32> = o.iter().map(|x| x + 1.0).collect();
            b.push(&o, &a, i as f32 * -0.06, &no, i % 7 == 0, i % 3 == 0);
        }
        b
    }

    #[test]
    fn round_trip_is_exact() {
        let b = batch(50, 20, 2);
        let w = b.to_wire().expect("valid");
        assert_eq!(w.count, 50);
        assert_eq!(w.obs.len(), 50 * 20 * 4);
        assert_eq!(w.hindsight.len(), 50);
        let back = TransitionBatch::from_wire(&w).expect("decodes");
        assert_eq!(back, b);
        assert_eq!(
            back.real_count(),
            50 - (0..50).filter(|i| i % 3 == 0).count()
        );
    }

    #[test]
    fn little_endian_on_the_wire() {
        let mut b = TransitionBatch::with_capacity(1, 1, 1);
        b.push(&[1.0], &[-2.0], 0.5, &[3.0], true, false);
        let w = b.to_wire().expect("valid");
        assert_eq!(&w.obs[..], &[0x00, 0x00, 0x80, 0x3f]);
        assert_eq!(&w.terminal[..], &1.0f32.to_le_bytes());
    }

    #[test]
    fn every_defect_is_named() {
        let good = batch(4, 3, 2).to_wire().expect("valid");

        let mut w = good.clone();
        w.count = 0;
        assert_eq!(TransitionBatch::from_wire(&w), Err(BatchError::Empty));

        let mut w = good.clone();
        w.obs_dim = 0;
        assert_eq!(
            TransitionBatch::from_wire(&w),
            Err(BatchError::ZeroDim { field: "obs_dim" })
        );

        let mut w = good.clone();
        w.action = w.action.slice(..w.action.len() - 4);
        let err = TransitionBatch::from_wire(&w).expect_err("short action");
        assert!(matches!(
            err,
            BatchError::Length {
                column: "action",
                got: 28,
                expected: 32,
                ..
            }
        ));
        assert!(
            err.to_string()
                .contains("`action` has 28 bytes, expected 32"),
            "{err}"
        );

        let mut w = good.clone();
        let mut obs = w.obs.to_vec();
        obs[4 * 7..4 * 8].copy_from_slice(&f32::NAN.to_le_bytes());
        w.obs = obs.into();
        let err = TransitionBatch::from_wire(&w).expect_err("nan");
        assert!(
            matches!(
                err,
                BatchError::NotFinite {
                    column: "obs",
                    row: 2,
                    element: 1,
                    ..
                }
            ),
            "{err:?}"
        );

        let mut w = good.clone();
        let mut r = w.reward.to_vec();
        r[0..4].copy_from_slice(&f32::INFINITY.to_le_bytes());
        w.reward = r.into();
        assert!(matches!(
            TransitionBatch::from_wire(&w),
            Err(BatchError::NotFinite {
                column: "reward",
                row: 0,
                ..
            })
        ));

        let mut w = good.clone();
        let mut t = w.terminal.to_vec();
        t[4..8].copy_from_slice(&0.5f32.to_le_bytes());
        w.terminal = t.into();
        assert_eq!(
            TransitionBatch::from_wire(&w),
            Err(BatchError::BadTerminal { row: 1, value: 0.5 })
        );

        let mut w = good.clone();
        w.hindsight = Bytes::from_static(&[0, 1, 2, 0]);
        assert_eq!(
            TransitionBatch::from_wire(&w),
            Err(BatchError::BadHindsight { row: 2, value: 2 })
        );

        let mut w = good.clone();
        w.hindsight = Bytes::from_static(&[0, 1, 0]);
        assert!(matches!(
            TransitionBatch::from_wire(&w),
            Err(BatchError::Length {
                column: "hindsight",
                ..
            })
        ));

        let mut w = good;
        w.count = u32::MAX;
        assert!(TransitionBatch::from_wire(&w).is_err());
    }

    #[test]
    fn builder_matches_to_wire() {
        let b = batch(9, 4, 2);
        let mut w = WireBatchBuilder::with_capacity(4, 2, 9);
        for i in 0..9 {
            w.push_row(Row {
                obs: &b.obs[i * 4..i * 4 + 4],
                action: &b.action[i * 2..i * 2 + 2],
                reward: b.reward[i],
                next_obs: &b.next_obs[i * 4..i * 4 + 4],
                terminal: b.terminal[i],
                hindsight: b.hindsight[i],
            });
        }
        assert_eq!(w.len(), 9);
        assert_eq!(w.finish(), b.to_wire().expect("valid"));
    }

    #[test]
    fn validate_catches_domain_mistakes() {
        let mut b = batch(3, 2, 2);
        b.action.pop();
        assert_eq!(
            b.to_wire(),
            Err(BatchError::Values {
                column: "action",
                got: 5,
                expected: 6
            })
        );
        assert_eq!(
            TransitionBatch::with_capacity(2, 2, 0).validate(),
            Err(BatchError::Empty)
        );
    }

    proptest! {
        #[test]
        fn any_finite_batch_round_trips(
            n in 1usize..40, obs_dim in 1usize..8, act_dim in 1usize..4,
            seed in any::<u32>(),
        ) {
            let mut b = TransitionBatch::with_capacity(obs_dim, act_dim, n);
            let f = |i: usize| ((seed as usize).wrapping_mul(2654435761).wrapping_add(i) % 1000) as f32 - 500.0;
            for i in 0..n {
                let o: Vec<f32> = (0..obs_dim).map(|k| f(i * 31 + k)).collect();
                let a: Vec<f32> = (0..act_dim).map(|k| f(i * 17 + k) / 7.0).collect();
                b.push(&o, &a, f(i) / 3.0, &o, f(i) > 0.0, f(i + 1) > 0.0);
            }
            let w = b.to_wire().expect("valid");
            prop_assert_eq!(TransitionBatch::from_wire(&w).expect("decodes"), b);
        }
    }
}
