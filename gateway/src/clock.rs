//! The one clock every task of the gateway reads time from.
//!
//! Time here is *simulated* time: real time multiplied by a scale (1 in production, 50 or more
//! in tests and demos). A task that waits for "one tile forward" or "one lamp period" asks the
//! clock, so the same code runs at the robot's pace or fifty times faster, and a test never
//! sleeps for real time it could scale away. It runs on tokio's clock, so a test that pauses
//! tokio's time also drives this one.

use std::time::Duration;
use tokio::time::Instant;

/// A scaled clock. Cheap to clone; every clone shares the same origin and scale.
#[derive(Clone, Copy, Debug)]
pub struct Clock {
    origin: Instant,
    /// The wall-clock time at `origin`, in milliseconds since the Unix epoch.
    origin_wall_ms: u64,
    scale: f64,
}

/// Now on the wall clock, in milliseconds since the Unix epoch.
pub(crate) fn wall_now_ms() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, millis)
}

/// A duration in whole milliseconds, saturating.
pub(crate) fn millis(duration: Duration) -> u64 {
    u64::try_from(duration.as_millis()).unwrap_or(u64::MAX)
}

/// How a simulated time reads on the wall clock: the wall-clock time at the clock's zero and
/// the scale. Plain data, so the pure supervisor and history recorder stamp what they report
/// without reading a clock.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct WallTime {
    /// The wall-clock time at simulated zero, in ms since the Unix epoch.
    pub origin_ms: u64,
    /// Simulated time per real time.
    pub scale: f64,
}

impl WallTime {
    /// The wall-clock time of the simulated time `at`, in ms since the Unix epoch.
    pub(crate) fn ms_at(&self, at: Duration) -> u64 {
        let real = at.as_secs_f64() * 1000.0 / self.scale;
        self.origin_ms.saturating_add(real as u64)
    }
}

/// A scale that is not a finite number above zero.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
#[error("a time scale must be a finite number above zero, not {0}")]
pub struct ScaleError(pub f64);

impl Clock {
    /// Time running `scale` times faster than real time.
    pub fn scaled(scale: f64) -> Result<Self, ScaleError> {
        if !(scale.is_finite() && scale > 0.0) {
            return Err(ScaleError(scale));
        }
        Ok(Clock {
            origin: Instant::now(),
            origin_wall_ms: wall_now_ms(),
            scale,
        })
    }

    pub(crate) fn scale(&self) -> f64 {
        self.scale
    }

    /// What turns a simulated time of this clock into the wall-clock time it happened at.
    pub(crate) fn wall_time(&self) -> WallTime {
        WallTime {
            origin_ms: self.origin_wall_ms,
            scale: self.scale,
        }
    }

    /// Simulated time since the clock was made.
    pub fn now(&self) -> Duration {
        self.origin.elapsed().mul_f64(self.scale)
    }

    /// The real duration that `simulated` takes.
    pub(crate) fn to_real(self, simulated: Duration) -> Duration {
        simulated.div_f64(self.scale)
    }

    /// Waits for `simulated` time to pass.
    pub async fn sleep(&self, simulated: Duration) {
        tokio::time::sleep(self.to_real(simulated)).await;
    }

    /// Waits until the simulated time `at` (as given by [`Clock::now`]).
    pub(crate) async fn sleep_until(&self, at: Duration) {
        let real = self.to_real(at);
        tokio::time::sleep_until(self.origin + real).await;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scales_must_be_positive_and_finite() {
        assert!(Clock::scaled(0.0).is_err());
        assert!(Clock::scaled(-1.0).is_err());
        assert!(Clock::scaled(f64::NAN).is_err());
        assert!(Clock::scaled(f64::INFINITY).is_err());
        assert_eq!(Clock::scaled(50.0).unwrap().scale(), 50.0);
    }

    #[tokio::test(start_paused = true)]
    async fn simulated_time_runs_at_the_scale() {
        let clock = Clock::scaled(50.0).unwrap();
        clock.sleep(Duration::from_secs(100)).await;
        // 100 simulated seconds are 2 real ones; tokio's paused clock jumps exactly.
        let now = clock.now();
        assert!(
            now >= Duration::from_secs(100) && now < Duration::from_millis(100_100),
            "{now:?}"
        );
        assert_eq!(
            clock.to_real(Duration::from_secs(100)),
            Duration::from_secs(2)
        );
        clock.sleep_until(Duration::from_secs(150)).await;
        assert!(clock.now() >= Duration::from_secs(150));
    }
}
