//! The replay service's counters in domain form: what `Info` and `Checkpoint` answer, as plain
//! structs with the wire's field names, and the conversions both ways. The server builds these
//! from its tables; clients, metrics and summaries read them; only the gRPC edges see `v1`.

use crate::replay::v1;

/// One table's counters (`Info`).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct TableInfo {
    pub name: String,
    pub obs_dim: u32,
    pub act_dim: u32,
    pub capacity: u64,
    pub size: u64,
    pub inserted_real: u64,
    pub inserted_hindsight: u64,
    /// Transitions handed out (a batch of 256 counts 256).
    pub sampled: u64,
    pub evicted: u64,
    pub rate_limiter: RateLimiterInfo,
    /// Total time calls spent blocked by the rate limiter, in seconds.
    pub insert_blocked_seconds: f64,
    pub sample_blocked_seconds: f64,
    /// Real + hindsight transitions inserted as of the newest durable checkpoint (0 if none).
    pub checkpointed_inserts: u64,
    /// Batches acknowledged as duplicates (resent by a writer).
    pub duplicates: u64,
    /// Writers known to the table.
    pub writers: u32,
}

/// A table's rate limiter: its settings and where it stands.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct RateLimiterInfo {
    pub enabled: bool,
    pub samples_per_insert: f64,
    pub min_size_to_sample: u64,
    pub error_buffer: f64,
    /// `real_inserted · samples_per_insert − sampled`.
    pub diff: f64,
    pub min_diff: f64,
    pub max_diff: f64,
    /// Whether one more real transition could be inserted / one more transition sampled now.
    pub can_insert: bool,
    pub can_sample: bool,
    /// Calls waiting on the limiter right now.
    pub inserts_waiting: u32,
    pub samples_waiting: u32,
}

/// A checkpoint the server wrote (`Checkpoint`).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct CheckpointInfo {
    /// The checkpoint's folder on the server.
    pub path: String,
    /// Transitions written, all tables together.
    pub transitions: u64,
    pub seconds: f64,
}

/// `From` both ways between a domain struct and its wire message with the same fields. Each
/// struct literal names every field of its target, so a field added on either side without the
/// other fails to compile.
macro_rules! same_fields {
    ($domain:ty, $wire:ty, { $($field:ident),* $(,)? } $(, $extra:ident via $to_domain:path, $to_wire:path)*) => {
        impl From<$wire> for $domain {
            fn from(w: $wire) -> Self {
                Self { $($field: w.$field,)* $($extra: $to_domain(w.$extra),)* }
            }
        }
        impl From<$domain> for $wire {
            fn from(d: $domain) -> Self {
                Self { $($field: d.$field,)* $($extra: $to_wire(d.$extra),)* }
            }
        }
    };
}

same_fields!(RateLimiterInfo, v1::RateLimiterInfo, {
    enabled,
    samples_per_insert,
    min_size_to_sample,
    error_buffer,
    diff,
    min_diff,
    max_diff,
    can_insert,
    can_sample,
    inserts_waiting,
    samples_waiting,
});

same_fields!(CheckpointInfo, v1::CheckpointResponse, { path, transitions, seconds });

same_fields!(TableInfo, v1::TableInfo, {
    name,
    obs_dim,
    act_dim,
    capacity,
    size,
    inserted_real,
    inserted_hindsight,
    sampled,
    evicted,
    insert_blocked_seconds,
    sample_blocked_seconds,
    checkpointed_inserts,
    duplicates,
    writers,
}, rate_limiter via limiter_from_wire, limiter_to_wire);

/// A wire message without a rate limiter (not sent by this server) reads as a default one.
fn limiter_from_wire(w: Option<v1::RateLimiterInfo>) -> RateLimiterInfo {
    w.map(Into::into).unwrap_or_default()
}

fn limiter_to_wire(d: RateLimiterInfo) -> Option<v1::RateLimiterInfo> {
    Some(d.into())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn table_info_survives_the_wire_both_ways() {
        let d = TableInfo {
            name: "t".into(),
            obs_dim: 20,
            act_dim: 2,
            capacity: 9,
            size: 8,
            inserted_real: 7,
            inserted_hindsight: 6,
            sampled: 5,
            evicted: 4,
            rate_limiter: RateLimiterInfo {
                enabled: true,
                samples_per_insert: 2.5,
                min_size_to_sample: 3,
                error_buffer: 1.5,
                diff: -1.0,
                min_diff: -2.0,
                max_diff: 2.0,
                can_insert: true,
                can_sample: false,
                inserts_waiting: 1,
                samples_waiting: 2,
            },
            insert_blocked_seconds: 0.25,
            sample_blocked_seconds: 0.5,
            checkpointed_inserts: 11,
            duplicates: 12,
            writers: 13,
        };
        let wire = v1::TableInfo::from(d.clone());
        assert_eq!(wire.rate_limiter.as_ref().map(|l| l.diff), Some(-1.0));
        assert_eq!(TableInfo::from(wire), d);
        let c = CheckpointInfo {
            path: "p".into(),
            transitions: 3,
            seconds: 0.5,
        };
        assert_eq!(
            CheckpointInfo::from(v1::CheckpointResponse::from(c.clone())),
            c
        );
    }

    #[test]
    fn a_wire_table_without_a_limiter_reads_as_a_default_one() {
        let d = TableInfo::from(v1::TableInfo {
            name: "t".into(),
            ..Default::default()
        });
        assert_eq!(d.rate_limiter, RateLimiterInfo::default());
    }
}
