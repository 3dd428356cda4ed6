//! Capped exponential backoff with jitter.
//!
//! Attempt `n` (counting from 0) waits a random duration in `[d/2, d]`, where
//! `d = min(cap, base * 2^n)` ("equal jitter"): the wait still grows with every failure, never
//! exceeds `cap`, and peers that failed together do not retry in lock-step.
//!
//! [`connect`](crate::connect) uses it for the first connection; long-lived streams (an actor's
//! `Insert` stream, a learner re-watching) keep one and call [`Backoff::reset`] once a stream is
//! healthy again.

use std::time::Duration;

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

/// The shape of a [`Backoff`]: first delay and the cap.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BackoffConfig {
    /// The delay before the first retry (before jitter).
    pub base: Duration,
    /// No delay is longer than this.
    pub cap: Duration,
}

impl BackoffConfig {
    /// A backoff starting at `base` and doubling up to `cap`.
    pub const fn new(base: Duration, cap: Duration) -> Self {
        Self { base, cap }
    }

    /// The delay before retry `attempt` (0-based), without jitter: `min(cap, base · 2^attempt)`,
    /// never below `base` (a cap below the base counts as the base), with no overflow for any
    /// attempt count. A process supervisor restarting a crashed role waits exactly this.
    pub fn ceiling(&self, attempt: u32) -> Duration {
        let cap = self.cap.max(self.base);
        let factor = 1u32.checked_shl(attempt.min(31)).unwrap_or(u32::MAX);
        self.base.checked_mul(factor).unwrap_or(cap).min(cap)
    }
}

impl Default for BackoffConfig {
    /// 100 ms, doubling, capped at 5 s.
    fn default() -> Self {
        Self {
            base: Duration::from_millis(100),
            cap: Duration::from_secs(5),
        }
    }
}

/// Capped exponential backoff with jitter. See the module header.
#[derive(Debug, Clone)]
pub struct Backoff {
    config: BackoffConfig,
    attempt: u32,
    rng: StdRng,
}

impl Backoff {
    /// A backoff seeded from the OS (for real use).
    pub fn new(config: BackoffConfig) -> Self {
        Self::with_rng(config, StdRng::from_os_rng())
    }

    /// A backoff with a fixed seed (for reproducible tests).
    pub fn seeded(config: BackoffConfig, seed: u64) -> Self {
        Self::with_rng(config, StdRng::seed_from_u64(seed))
    }

    fn with_rng(config: BackoffConfig, rng: StdRng) -> Self {
        // A cap below the base would make the sequence shrink; treat the base as the cap then.
        let config = BackoffConfig {
            base: config.base,
            cap: config.cap.max(config.base),
        };
        Self {
            config,
            attempt: 0,
            rng,
        }
    }

    /// The delay before the next retry, without jitter: [`BackoffConfig::ceiling`].
    pub fn ceiling(&self) -> Duration {
        self.config.ceiling(self.attempt)
    }

    /// The next delay (in `[ceiling/2, ceiling]`), and count one more failed attempt.
    pub fn next_delay(&mut self) -> Duration {
        let ceiling = self.ceiling();
        self.attempt = self.attempt.saturating_add(1);
        let nanos = u64::try_from(ceiling.as_nanos()).unwrap_or(u64::MAX);
        if nanos == 0 {
            return Duration::ZERO;
        }
        Duration::from_nanos(self.rng.random_range(nanos / 2..=nanos))
    }

    /// Sleep for [`Backoff::next_delay`].
    pub async fn wait(&mut self) {
        tokio::time::sleep(self.next_delay()).await;
    }

    /// How many delays have been handed out since the last reset.
    pub fn attempts(&self) -> u32 {
        self.attempt
    }

    /// Start again from `base` (call after a success).
    pub fn reset(&mut self) {
        self.attempt = 0;
    }

    /// The configuration in use.
    pub fn config(&self) -> BackoffConfig {
        self.config
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cfg(base_ms: u64, cap_ms: u64) -> BackoffConfig {
        BackoffConfig {
            base: Duration::from_millis(base_ms),
            cap: Duration::from_millis(cap_ms),
        }
    }

    #[test]
    fn ceilings_double_then_stop_at_the_cap() {
        let mut b = Backoff::seeded(cfg(100, 1000), 1);
        let mut ceilings = Vec::new();
        for _ in 0..8 {
            ceilings.push(b.ceiling().as_millis());
            b.next_delay();
        }
        assert_eq!(ceilings, vec![100, 200, 400, 800, 1000, 1000, 1000, 1000]);
    }

    #[test]
    fn delays_stay_within_half_ceiling_and_ceiling() {
        let mut b = Backoff::seeded(cfg(10, 640), 7);
        for _ in 0..200 {
            let ceiling = b.ceiling();
            let d = b.next_delay();
            assert!(d <= ceiling, "{d:?} > {ceiling:?}");
            assert!(d >= ceiling / 2, "{d:?} < {:?}", ceiling / 2);
            assert!(d <= Duration::from_millis(640));
        }
    }

    #[test]
    fn jitter_varies_between_seeds_but_is_reproducible_per_seed() {
        let seq = |seed| {
            let mut b = Backoff::seeded(cfg(100, 10_000), seed);
            (0..6).map(|_| b.next_delay()).collect::<Vec<_>>()
        };
        assert_eq!(seq(3), seq(3));
        assert_ne!(seq(3), seq(4));
    }

    #[test]
    fn reset_starts_again_from_base() {
        let mut b = Backoff::seeded(cfg(50, 5000), 2);
        for _ in 0..5 {
            b.next_delay();
        }
        assert_eq!(b.attempts(), 5);
        assert_eq!(b.ceiling(), Duration::from_millis(1600));
        b.reset();
        assert_eq!(b.attempts(), 0);
        assert_eq!(b.ceiling(), Duration::from_millis(50));
        assert!(b.next_delay() <= Duration::from_millis(50));
    }

    #[test]
    fn many_attempts_do_not_overflow() {
        let mut b = Backoff::seeded(cfg(1000, 30_000), 9);
        for _ in 0..10_000 {
            assert!(b.next_delay() <= Duration::from_secs(30));
        }
        assert_eq!(b.ceiling(), Duration::from_secs(30));
    }

    #[test]
    fn cap_below_base_is_raised_to_base() {
        let mut b = Backoff::seeded(cfg(500, 100), 5);
        assert_eq!(b.config().cap, Duration::from_millis(500));
        for _ in 0..5 {
            assert!(b.next_delay() <= Duration::from_millis(500));
        }
    }

    #[test]
    fn zero_base_gives_zero_delays() {
        let mut b = Backoff::seeded(cfg(0, 0), 5);
        assert_eq!(b.next_delay(), Duration::ZERO);
    }
}
