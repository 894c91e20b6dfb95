//! Login throttling: too many failures in a window, for one user name or one address, and
//! further attempts are refused until the oldest failure leaves the window.

use std::collections::{HashMap, VecDeque};
use std::sync::Mutex;
use std::time::{Duration, Instant};

/// Failures per key within the window.
pub struct Throttle {
    max_failures: usize,
    window: Duration,
    failures: Mutex<HashMap<String, VecDeque<Instant>>>,
}

impl Throttle {
    pub fn new(max_failures: usize, window: Duration) -> Throttle {
        Throttle {
            max_failures: max_failures.max(1),
            window,
            failures: Mutex::new(HashMap::new()),
        }
    }

    /// `Err(wait)` if any key has used up its failures: try again after `wait`.
    pub fn check(&self, keys: &[String], now: Instant) -> Result<(), Duration> {
        let Ok(mut failures) = self.failures.lock() else {
            return Err(self.window);
        };
        let mut wait = None::<Duration>;
        for key in keys {
            if let Some(times) = failures.get_mut(key) {
                while times
                    .front()
                    .is_some_and(|t| now.duration_since(*t) >= self.window)
                {
                    times.pop_front();
                }
                if times.len() >= self.max_failures {
                    if let Some(oldest) = times.front() {
                        let left = self.window.saturating_sub(now.duration_since(*oldest));
                        wait = Some(wait.map_or(left, |w| w.max(left)));
                    }
                }
            }
        }
        match wait {
            Some(w) => Err(w),
            None => Ok(()),
        }
    }

    pub fn fail(&self, keys: &[String], now: Instant) {
        if let Ok(mut failures) = self.failures.lock() {
            // Forget keys whose failures have all left the window, so the map stays small.
            failures.retain(|_, times| {
                times
                    .back()
                    .is_some_and(|t| now.duration_since(*t) < self.window)
            });
            for key in keys {
                let times = failures.entry(key.clone()).or_default();
                times.push_back(now);
                while times.len() > self.max_failures {
                    times.pop_front();
                }
            }
        }
    }

    /// A good login clears its user's failures (not its address's).
    pub fn succeed(&self, key: &str) {
        if let Ok(mut failures) = self.failures.lock() {
            failures.remove(key);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn r_auth_five_failures_in_a_minute_lock_the_key_until_the_first_leaves_the_window() {
        let throttle = Throttle::new(5, Duration::from_secs(60));
        let t0 = Instant::now();
        let keys = vec!["user:ann".to_owned(), "addr:1.2.3.4".to_owned()];
        for i in 0..5 {
            assert!(throttle.check(&keys, t0 + Duration::from_secs(i)).is_ok());
            throttle.fail(&keys, t0 + Duration::from_secs(i));
        }
        let wait = throttle
            .check(&keys, t0 + Duration::from_secs(10))
            .unwrap_err();
        assert_eq!(wait, Duration::from_secs(50));
        // Another user from the same address is locked too; another address for ann as well.
        assert!(throttle
            .check(&["addr:1.2.3.4".to_owned()], t0 + Duration::from_secs(10))
            .is_err());
        assert!(throttle
            .check(
                &["user:ann".to_owned(), "addr:5.6.7.8".to_owned()],
                t0 + Duration::from_secs(10)
            )
            .is_err());
        assert!(throttle.check(&keys, t0 + Duration::from_secs(60)).is_ok());
        assert!(throttle.check(&["user:bob".to_owned()], t0).is_ok());
    }
}
