//! Waits between reconnection attempts: doubling from a minimum up to a maximum, each scaled
//! by a random fraction so that many clients cut off together do not all come back at once.
//!
//! Pure: the caller supplies the random fraction (and sleeps), so the robot link, the MQTT
//! sessions and the console share one rule and test it without a clock or a random source.

use core::time::Duration;

/// Where a run of failed attempts stands; [`Backoff::reset`] after a good connection.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Backoff {
    min: Duration,
    max: Duration,
    /// Failed attempts since the last good one.
    attempts: u32,
}

impl Backoff {
    /// Waits from `min` (at least 1 ms) doubling up to `max` (at least `min`).
    pub fn new(min: Duration, max: Duration) -> Backoff {
        let min = min.max(Duration::from_millis(1));
        Backoff {
            min,
            max: max.max(min),
            attempts: 0,
        }
    }

    /// The wait before the next attempt, counting this failure: the doubled wait scaled by
    /// `0.5 + 0.5 × jitter`, with `jitter` a random fraction in `0..=1` (clamped). "Equal
    /// jitter": never less than half the doubled wait, so the backoff still backs off.
    pub fn next_wait(&mut self, jitter: f64) -> Duration {
        let doubled = self
            .min
            .saturating_mul(1u32 << self.attempts.min(31))
            .min(self.max);
        self.attempts = self.attempts.saturating_add(1);
        let jitter = if jitter.is_nan() {
            1.0
        } else {
            jitter.clamp(0.0, 1.0)
        };
        doubled.mul_f64(0.5 + 0.5 * jitter)
    }

    /// A good connection: the next failure waits the minimum again.
    pub fn reset(&mut self) {
        self.attempts = 0;
    }

    /// Failed attempts since the last good one.
    pub fn attempts(&self) -> u32 {
        self.attempts
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ms(ms: u64) -> Duration {
        Duration::from_millis(ms)
    }

    #[test]
    fn doubles_up_to_the_maximum_and_starts_over_after_a_reset() {
        let mut backoff = Backoff::new(ms(200), ms(1000));
        let waits: Vec<Duration> = (0..5).map(|_| backoff.next_wait(1.0)).collect();
        assert_eq!(waits, [ms(200), ms(400), ms(800), ms(1000), ms(1000)]);
        assert_eq!(backoff.attempts(), 5);
        backoff.reset();
        assert_eq!(backoff.next_wait(1.0), ms(200));
    }

    #[test]
    fn jitter_spreads_each_wait_over_its_upper_half() {
        let mut low = Backoff::new(ms(500), ms(15_000));
        let mut high = low;
        for _ in 0..10 {
            let (a, b) = (low.next_wait(0.0), high.next_wait(1.0));
            assert_eq!(a * 2, b);
        }
        assert_eq!(high.next_wait(1.0), ms(15_000));
        let mut odd = Backoff::new(ms(100), ms(100));
        assert_eq!(odd.next_wait(-3.0), ms(50), "clamped to 0");
        assert_eq!(odd.next_wait(7.0), ms(100), "clamped to 1");
        assert_eq!(odd.next_wait(f64::NAN), ms(100));
    }

    #[test]
    fn many_failures_neither_overflow_nor_pass_the_maximum() {
        let mut backoff = Backoff::new(Duration::ZERO, Duration::from_secs(u64::MAX));
        let mut last = Duration::ZERO;
        for _ in 0..200 {
            let wait = backoff.next_wait(1.0);
            assert!(wait >= last);
            last = wait;
        }
        let mut capped = Backoff::new(ms(50), ms(2000));
        assert!((0..100).all(|_| capped.next_wait(1.0) <= ms(2000)));
    }
}
