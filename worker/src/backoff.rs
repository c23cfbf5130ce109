//! Jittered exponential backoff for reconnecting to the coordinator.
//!
//! Delay number `k` (from 0) is drawn uniformly from `[d/2, d]` with
//! `d = min(max, initial × 2^k)` ("equal jitter"): many workers that lost the coordinator at the
//! same moment spread their retries instead of arriving together. The jitter comes from a small
//! non-cryptographic generator seeded per process; it never touches the science RNG.

use std::time::Duration;

/// Backoff parameters.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BackoffConfig {
    /// First delay (before jitter).
    pub initial: Duration,
    /// Largest delay (before jitter).
    pub max: Duration,
}

impl Default for BackoffConfig {
    fn default() -> Self {
        Self {
            initial: Duration::from_millis(100),
            max: Duration::from_secs(10),
        }
    }
}

/// Backoff state: call [`next_delay`](Self::next_delay) after each failure and
/// [`reset`](Self::reset) after a success.
#[derive(Clone, Debug)]
pub struct Backoff {
    config: BackoffConfig,
    attempt: u32,
    state: u64,
}

impl Backoff {
    /// A fresh backoff with a jitter seed from the clock and the process id.
    pub fn new(config: BackoffConfig) -> Self {
        let t = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_nanos() as u64)
            .unwrap_or(0);
        Self::with_seed(config, t ^ ((std::process::id() as u64) << 32))
    }

    /// A fresh backoff with an explicit jitter seed (tests).
    pub fn with_seed(config: BackoffConfig, seed: u64) -> Self {
        Self {
            config,
            attempt: 0,
            state: seed,
        }
    }

    /// Failures since the last reset.
    pub fn failures(&self) -> u32 {
        self.attempt
    }

    /// Forgets past failures.
    pub fn reset(&mut self) {
        self.attempt = 0;
    }

    /// The delay to wait after one more failure.
    pub fn next_delay(&mut self) -> Duration {
        let exp = self.attempt.min(30);
        self.attempt = self.attempt.saturating_add(1);
        let d = self
            .config
            .initial
            .saturating_mul(1u32 << exp.min(31))
            .min(self.config.max);
        let u = (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64;
        d.mul_f64(0.5 + 0.5 * u)
    }

    fn next_u64(&mut self) -> u64 {
        // splitmix64
        self.state = self.state.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.state;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn delays_grow_then_cap_within_jitter_bounds() {
        let cfg = BackoffConfig {
            initial: Duration::from_millis(100),
            max: Duration::from_secs(2),
        };
        let mut b = Backoff::with_seed(cfg, 1);
        let expected_caps = [100u64, 200, 400, 800, 1600, 2000, 2000, 2000];
        for cap in expected_caps {
            let d = b.next_delay().as_secs_f64() * 1000.0;
            assert!(
                d >= cap as f64 / 2.0 - 1e-9 && d <= cap as f64 + 1e-9,
                "delay {d} ms, cap {cap}"
            );
        }
        b.reset();
        assert!(b.next_delay() <= Duration::from_millis(100));
    }

    #[test]
    fn jitter_spreads_workers() {
        let cfg = BackoffConfig::default();
        let delays: Vec<Duration> = (0..8)
            .map(|s| Backoff::with_seed(cfg, s).next_delay())
            .collect();
        let distinct: std::collections::HashSet<_> = delays.iter().collect();
        assert!(distinct.len() >= 7, "{delays:?}");
    }
}
