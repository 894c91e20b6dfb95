//! Login throttling, so that logins cannot be used to guess passwords, burn the CPU, or lock
//! someone else out.
//!
//! Attempts are counted per user name and address together, with a looser limit per address:
//! an attacker elsewhere cannot lock a user out (their attempts are another pair), and one who
//! rotates user names from one address still meets the address's limit. An attempt is
//! reserved, atomically, *before* its password is checked, so a burst of concurrent logins
//! cannot all pass the check before the first failure is counted. A success gives its
//! reservation back and clears its pair; an attempt that never got to the check (no
//! verification slot) gives it back too; anything else counts.

use std::collections::{HashMap, VecDeque};
use std::net::IpAddr;
use std::sync::Mutex;
use std::time::{Duration, Instant};

/// How many attempts are allowed in a window.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct Limits {
    /// Per user name and address together.
    pub(crate) per_user_address: usize,
    /// Per address, whatever the user names.
    pub(crate) per_address: usize,
    pub(crate) window: Duration,
}

/// Attempts per key within the window.
pub(crate) struct Throttle {
    limits: Limits,
    state: Mutex<State>,
}

#[derive(Default)]
struct State {
    attempts: HashMap<String, VecDeque<Instant>>,
    pruned: Option<Instant>,
}

/// A reserved attempt. Settle it with [`Attempt::succeeded`] or [`Attempt::not_checked`];
/// dropped otherwise, it counts as a failure.
pub(crate) struct Attempt<'a> {
    throttle: &'a Throttle,
    /// The first is cleared by a success.
    keys: Vec<String>,
    at: Instant,
}

fn keys(user: &str, address: IpAddr) -> [String; 2] {
    [format!("{address} {user}"), address.to_string()]
}

fn device_key(device: &str) -> String {
    format!("device {device}")
}

impl Throttle {
    pub(crate) fn new(limits: Limits) -> Throttle {
        Throttle {
            limits: Limits {
                per_user_address: limits.per_user_address.max(1),
                per_address: limits.per_address.max(1),
                window: limits.window,
            },
            state: Mutex::new(State::default()),
        }
    }

    /// Reserves an attempt for `user` from `address`, or says how long to wait.
    pub(crate) fn reserve(
        &self,
        user: &str,
        address: IpAddr,
        now: Instant,
    ) -> Result<Attempt<'_>, Duration> {
        let keys = keys(user, address);
        let limits = [self.limits.per_user_address, self.limits.per_address];
        self.reserve_keys(keys.into_iter().zip(limits).collect(), now)
    }

    /// Reserves an attempt from a trusted device (see `web::devices`): counted against the
    /// device alone, with the limit of a user at one address, so what others do from its
    /// address or under its user's name cannot lock it out.
    pub(crate) fn reserve_device(
        &self,
        device: &str,
        now: Instant,
    ) -> Result<Attempt<'_>, Duration> {
        self.reserve_keys(
            vec![(device_key(device), self.limits.per_user_address)],
            now,
        )
    }

    fn reserve_keys(
        &self,
        keyed: Vec<(String, usize)>,
        now: Instant,
    ) -> Result<Attempt<'_>, Duration> {
        let window = self.limits.window;
        let Ok(mut state) = self.state.lock() else {
            return Err(window);
        };
        // Forget keys whose attempts have all left the window, at most once a second, so the
        // map stays as small as the attempts of one window.
        if state
            .pruned
            .is_none_or(|t| now.duration_since(t) >= Duration::from_secs(1))
        {
            state.attempts.retain(|_, times| {
                times
                    .back()
                    .is_some_and(|t| now.duration_since(*t) < window)
            });
            state.pruned = Some(now);
        }
        let mut wait = None::<Duration>;
        for (key, limit) in &keyed {
            let limit = *limit;
            if let Some(times) = state.attempts.get_mut(key) {
                while times
                    .front()
                    .is_some_and(|t| now.duration_since(*t) >= window)
                {
                    times.pop_front();
                }
                if times.len() >= limit {
                    if let Some(oldest) = times.get(times.len() - limit) {
                        let left = window.saturating_sub(now.duration_since(*oldest));
                        wait = Some(wait.map_or(left, |w| w.max(left)));
                    }
                }
            }
        }
        if let Some(wait) = wait {
            return Err(wait.max(Duration::from_secs(1)));
        }
        let keys: Vec<String> = keyed.into_iter().map(|(key, _)| key).collect();
        for key in &keys {
            state
                .attempts
                .entry(key.clone())
                .or_default()
                .push_back(now);
        }
        Ok(Attempt {
            throttle: self,
            keys,
            at: now,
        })
    }

    /// Attempts counted for `user` from `address` and for the address.
    #[cfg(test)]
    fn counted(&self, user: &str, address: IpAddr) -> (usize, usize) {
        let [pair, addr] = keys(user, address);
        let Ok(state) = self.state.lock() else {
            return (0, 0);
        };
        let count = |key: &str| state.attempts.get(key).map_or(0, VecDeque::len);
        (count(&pair), count(&addr))
    }

    fn give_back(&self, keys: &[String], at: Instant, clear_pair: bool) {
        let Ok(mut state) = self.state.lock() else {
            return;
        };
        for key in keys {
            if let Some(times) = state.attempts.get_mut(key) {
                if let Some(i) = times.iter().rposition(|t| *t == at) {
                    times.remove(i);
                }
            }
        }
        if clear_pair {
            if let Some(first) = keys.first() {
                state.attempts.remove(first);
            }
        }
    }
}

impl Attempt<'_> {
    /// The password was right: the attempt does not count, and the pair starts afresh (the
    /// address keeps its other attempts).
    pub(crate) fn succeeded(self) {
        self.throttle.give_back(&self.keys, self.at, true);
    }

    /// The password was never checked (no slot in time): the attempt does not count.
    pub(crate) fn not_checked(self) {
        self.throttle.give_back(&self.keys, self.at, false);
    }

    /// The password was wrong: the attempt stays counted.
    pub(crate) fn failed(self) {}
}

#[cfg(test)]
mod tests {
    use super::*;

    fn limits() -> Limits {
        Limits {
            per_user_address: 5,
            per_address: 20,
            window: Duration::from_secs(60),
        }
    }

    fn ip(s: &str) -> IpAddr {
        s.parse().unwrap()
    }

    #[test]
    fn concurrent_logins_are_throttled_before_any_password_is_checked() {
        let throttle = Throttle::new(limits());
        let t0 = Instant::now();
        // Sixty at once: five reservations, fifty-five refusals, before any result is known.
        let held: Vec<_> = (0..60)
            .filter_map(|_| throttle.reserve("admin", ip("10.0.0.9"), t0).ok())
            .collect();
        assert_eq!(held.len(), 5);
        let wait = throttle
            .reserve("admin", ip("10.0.0.9"), t0 + Duration::from_secs(10))
            .err()
            .unwrap();
        assert_eq!(wait, Duration::from_secs(50));
        held.into_iter().for_each(Attempt::failed);
        assert!(throttle
            .reserve("admin", ip("10.0.0.9"), t0 + Duration::from_secs(60))
            .is_ok());
    }

    #[test]
    fn failures_from_elsewhere_do_not_lock_the_user_out() {
        let throttle = Throttle::new(limits());
        let t0 = Instant::now();
        for attacker in ["10.0.0.1", "10.0.0.2", "10.0.0.3"] {
            for _ in 0..5 {
                throttle
                    .reserve("admin", ip(attacker), t0)
                    .unwrap()
                    .failed();
            }
            assert!(throttle.reserve("admin", ip(attacker), t0).is_err());
        }
        throttle
            .reserve("admin", ip("192.168.1.20"), t0)
            .unwrap()
            .succeeded();
        assert_eq!(throttle.counted("admin", ip("192.168.1.20")), (0, 0));
    }

    #[test]
    fn rotating_user_names_meets_the_address_limit() {
        let throttle = Throttle::new(limits());
        let t0 = Instant::now();
        let passed = (0..100)
            .filter_map(|i| throttle.reserve(&format!("u{i}"), ip("10.0.0.7"), t0).ok())
            .map(Attempt::failed)
            .count();
        assert_eq!(passed, 20);
        assert!(throttle.reserve("u0", ip("10.0.0.8"), t0).is_ok());
    }

    #[test]
    fn a_trusted_device_has_its_own_budget_whatever_floods_its_address() {
        let throttle = Throttle::new(limits());
        let t0 = Instant::now();
        // A flood fills the address's and the user's budgets there.
        while let Ok(attempt) = throttle.reserve("olga", ip("10.0.0.5"), t0) {
            attempt.failed();
        }
        assert!(throttle.reserve("olga", ip("10.0.0.5"), t0).is_err());
        // Olga's device, from that address, still gets in.
        throttle.reserve_device("d1", t0).unwrap().succeeded();
        // A device that guesses is throttled on its own.
        for _ in 0..5 {
            throttle.reserve_device("d2", t0).unwrap().failed();
        }
        assert!(throttle.reserve_device("d2", t0).is_err());
        assert!(throttle.reserve_device("d1", t0).is_ok());
    }

    #[test]
    fn an_attempt_never_checked_or_dropped_is_settled_as_it_should() {
        let throttle = Throttle::new(limits());
        let t0 = Instant::now();
        throttle
            .reserve("ann", ip("10.0.0.1"), t0)
            .unwrap()
            .not_checked();
        assert_eq!(throttle.counted("ann", ip("10.0.0.1")), (0, 0));
        drop(throttle.reserve("ann", ip("10.0.0.1"), t0).unwrap());
        assert_eq!(throttle.counted("ann", ip("10.0.0.1")), (1, 1));
    }
}
