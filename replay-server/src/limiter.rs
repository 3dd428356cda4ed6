//! The rate limiter: Reverb's `SampleToInsertRatio`, with two changes.
//!
//! - Only *real* environment transitions count as inserts. Hindsight-relabeled ones are stored
//!   and sampled like any other but never move the limiter, so "one update of batch 256 per
//!   environment step" holds however much the relabeling adds.
//! - Inserts and samples come in batches. A batch is admitted when its *first* element would be
//!   admitted on its own; the rest may overshoot the bound by less than one batch. Reverb admits
//!   item by item, which a batch that is stored whole or not at all cannot do, and requiring the
//!   whole batch to fit could block both sides forever.
//!
//! With `diff = real_inserts * samples_per_insert - samples`, `offset = min_size_to_sample *
//! samples_per_insert`, `min_diff = offset - error_buffer` and `max_diff = offset + error_buffer`:
//! - an insert of `r > 0` real transitions may proceed when `diff + samples_per_insert <=
//!   max_diff` (the learner is not too far behind); with `r = 0` it always may;
//! - a sample may proceed when `real_inserts >= min_size_to_sample` and `diff - 1 >= min_diff`
//!   (the learner is not too far ahead).
//!
//! **Architecture Invariant:** with `2 * error_buffer >= samples_per_insert + 1` (checked by the
//! config), at least one of "insert one real transition" and "sample one transition" may proceed
//! in every state, so the limiter alone can never deadlock the system; and `diff` stays within
//! `[min_diff - max_batch, max_diff + (max_real_batch - 1) * samples_per_insert]` after warm-up.

use crate::config::RateLimiterConfig;

#[derive(Debug, Clone, PartialEq)]
pub struct RateLimiter {
    cfg: RateLimiterConfig,
    error_buffer: f64,
    /// Real transitions inserted, ever.
    real_inserts: u64,
    /// Transitions sampled, ever.
    samples: u64,
}

impl RateLimiter {
    pub fn new(cfg: RateLimiterConfig) -> Self {
        Self {
            error_buffer: cfg.error_buffer(),
            cfg,
            real_inserts: 0,
            samples: 0,
        }
    }

    /// Resumes from counters (after a restore).
    pub fn with_counts(cfg: RateLimiterConfig, real_inserts: u64, samples: u64) -> Self {
        Self {
            real_inserts,
            samples,
            ..Self::new(cfg)
        }
    }

    pub fn config(&self) -> &RateLimiterConfig {
        &self.cfg
    }
    pub fn real_inserts(&self) -> u64 {
        self.real_inserts
    }
    pub fn samples(&self) -> u64 {
        self.samples
    }

    pub fn diff(&self) -> f64 {
        self.real_inserts as f64 * self.cfg.samples_per_insert - self.samples as f64
    }
    fn offset(&self) -> f64 {
        self.cfg.min_size_to_sample as f64 * self.cfg.samples_per_insert
    }
    pub fn min_diff(&self) -> f64 {
        self.offset() - self.error_buffer
    }
    pub fn max_diff(&self) -> f64 {
        self.offset() + self.error_buffer
    }
    pub fn error_buffer(&self) -> f64 {
        self.error_buffer
    }

    /// May a batch with `real` real transitions be inserted now?
    pub fn can_insert(&self, real: u64) -> bool {
        if real == 0 || !self.cfg.enabled || self.real_inserts < self.cfg.min_size_to_sample {
            return true;
        }
        self.diff() + self.cfg.samples_per_insert <= self.max_diff()
    }

    /// May a batch of transitions be sampled now? (The batch size only matters for counting.)
    pub fn can_sample(&self) -> bool {
        if self.real_inserts < self.cfg.min_size_to_sample {
            return false;
        }
        !self.cfg.enabled || self.diff() - 1.0 >= self.min_diff()
    }

    /// Records an admitted insert.
    pub fn inserted(&mut self, real: u64) {
        self.real_inserts += real;
    }

    /// Records an admitted sample of `n` transitions.
    pub fn sampled(&mut self, n: u64) {
        self.samples += n;
    }

    /// Why an insert is waiting, for error messages.
    pub fn insert_wait_reason(&self) -> String {
        format!(
            "the learner is behind: {} real inserts x {} samples_per_insert - {} sampled = diff {} \
             would exceed max_diff {}",
            self.real_inserts,
            self.cfg.samples_per_insert,
            self.samples,
            self.diff(),
            self.max_diff()
        )
    }

    /// Why a sample is waiting, for error messages.
    pub fn sample_wait_reason(&self) -> String {
        if self.real_inserts < self.cfg.min_size_to_sample {
            format!(
                "warming up: {} of min_size_to_sample {} real transitions inserted",
                self.real_inserts, self.cfg.min_size_to_sample
            )
        } else {
            format!(
                "the learner is ahead: diff {} would fall below min_diff {}",
                self.diff(),
                self.min_diff()
            )
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn cfg(spi: f64, min: u64, eb: f64) -> RateLimiterConfig {
        RateLimiterConfig {
            enabled: true,
            samples_per_insert: spi,
            min_size_to_sample: min,
            error_buffer: Some(eb),
        }
    }

    #[test]
    fn paper_defaults_warm_up_then_one_batch_per_step() {
        let mut l = RateLimiter::new(cfg(256.0, 10_000, 256.0 * 4.0));
        // Warm-up: samples wait, inserts never do.
        for _ in 0..199 {
            assert!(l.can_insert(50));
            l.inserted(50);
            assert!(!l.can_sample());
        }
        assert!(l.can_insert(50));
        l.inserted(50);
        assert_eq!(l.real_inserts(), 10_000);
        assert!(l.can_sample());
        // Exactly 4 + 4 batches of 256 fit around the target before samples must wait.
        let mut batches = 0;
        while l.can_sample() {
            l.sampled(256);
            batches += 1;
        }
        assert_eq!(batches, 4);
        // Now the learner is ahead; a real step lets one more batch through.
        assert!(l.can_insert(1));
        l.inserted(1);
        assert!(l.can_sample());
        l.sampled(256);
        assert!(!l.can_sample());
        // Hindsight-only inserts never move the limiter.
        let before = l.clone();
        l.inserted(0);
        assert_eq!(l, before);
        assert!(!l.can_sample());
    }

    #[test]
    fn inserts_block_when_the_learner_is_behind() {
        let mut l = RateLimiter::new(cfg(2.0, 10, 4.0));
        l.inserted(10); // warm-up done, diff = 20 = offset
        assert!(l.can_insert(1)); // 22 <= 24
        l.inserted(1);
        assert!(l.can_insert(1)); // 24 <= 24
        l.inserted(1);
        assert!(!l.can_insert(1)); // 26 > 24
        assert!(l.can_insert(0), "hindsight-only batches are never limited");
        l.sampled(2);
        assert!(l.can_insert(1));
    }

    #[test]
    fn disabled_only_gates_warm_up() {
        let mut l = RateLimiter::new(RateLimiterConfig {
            enabled: false,
            min_size_to_sample: 5,
            ..cfg(1.0, 5, 1.0)
        });
        assert!(!l.can_sample());
        l.inserted(5);
        for _ in 0..1000 {
            assert!(l.can_sample());
            l.sampled(256);
        }
        assert!(l.can_insert(1_000_000));
    }

    #[derive(Debug, Clone)]
    enum Op {
        Insert { real: u64 },
        Sample(u64),
    }

    fn op() -> impl Strategy<Value = Op> {
        prop_oneof![
            (0u64..60).prop_map(|real| Op::Insert { real }),
            (1u64..300).prop_map(Op::Sample),
        ]
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(400))]

        /// Whatever callers try, admitted operations keep `diff` within the stated bounds, the
        /// limiter never leaves both sides blocked, and only real transitions count.
        #[test]
        fn bounds_liveness_and_counting(
            spi in prop_oneof![Just(256.0), Just(1.0), Just(0.5), 1.0f64..64.0],
            min in 0u64..500,
            eb_factor in 0.0f64..8.0,
            ops in proptest::collection::vec(op(), 1..400),
        ) {
            let eb = (spi + 1.0) / 2.0 + eb_factor * spi;
            let c = cfg(spi, min, eb);
            let mut l = RateLimiter::new(c);
            let (mut real_total, mut sampled_total) = (0u64, 0u64);
            let (mut max_real, mut max_sample) = (1u64, 1u64);
            for op in ops {
                // Liveness: some progress is always possible.
                prop_assert!(l.can_insert(1) || l.can_sample(), "both blocked: {l:?}");
                match op {
                    Op::Insert { real } => {
                        if l.can_insert(real) {
                            l.inserted(real);
                            real_total += real;
                            max_real = max_real.max(real);
                        } else {
                            prop_assert!(real > 0, "a hindsight-only batch was refused");
                        }
                    }
                    Op::Sample(n) => {
                        let warm = l.real_inserts() >= min;
                        if l.can_sample() {
                            prop_assert!(warm, "sampled during warm-up");
                            l.sampled(n);
                            sampled_total += n;
                            max_sample = max_sample.max(n);
                        }
                    }
                }
                prop_assert_eq!(l.real_inserts(), real_total);
                prop_assert_eq!(l.samples(), sampled_total);
                let d = l.diff();
                prop_assert!(d <= l.max_diff() + (max_real - 1) as f64 * spi + 1e-9,
                    "diff {d} above bound, {l:?}");
                if sampled_total > 0 {
                    prop_assert!(d >= l.min_diff() - max_sample as f64 + 1e-9 - 1.0,
                        "diff {d} below bound, {l:?}");
                }
            }
        }

        /// Alternating greedily, the long-run ratio of samples to real inserts is
        /// samples_per_insert, within (offset + error buffer + one batch) / inserts.
        #[test]
        fn long_run_ratio(spi in 1.0f64..300.0, batch in 1u64..300, real in 1u64..60) {
            let eb = spi.max(batch as f64) * 2.0;
            let mut l = RateLimiter::new(cfg(spi, 100, eb));
            for _ in 0..20_000 {
                if l.can_sample() { l.sampled(batch); } else if l.can_insert(real) { l.inserted(real); }
            }
            let expected = l.real_inserts() as f64 * spi;
            let slack = 100.0 * spi + eb + batch as f64 + real as f64 * spi;
            prop_assert!((l.samples() as f64 - expected).abs() <= slack,
                "samples {} vs {expected}", l.samples());
        }
    }
}
