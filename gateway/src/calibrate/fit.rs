//! The arithmetic of a calibration, pure: the speed from sonar1's readings against the time
//! driven (a least-squares line), whether the rate held steady, and where the robot stops
//! short of a wall.

/// One stop on the way: the forward time driven so far and what sonar1 reported there.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sample {
    /// Milliseconds of forward moves since the start-point.
    pub(crate) moved_ms: f64,
    /// sonar1's distance, in floor units.
    pub distance: i64,
}

/// The speed over the first half of the readings against the second half's, when they
/// disagree by more than [`UNSTEADY_RATIO`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Unsteady {
    pub(crate) first: f64,
    pub(crate) second: f64,
}

/// How far apart the two halves' speeds may be before the measurement is not trusted: the
/// truncated readings of half a column already make them differ by up to a tenth or so.
pub(crate) const UNSTEADY_RATIO: f64 = 1.25;

/// Whether the speed changed between the first and the second half of `samples` (each half
/// fitted on its own, sharing the middle reading).
pub(crate) fn unsteadiness(samples: &[Sample]) -> Option<Unsteady> {
    if samples.len() < 5 {
        return None;
    }
    let middle = samples.len() / 2;
    let first = fit(&samples[..=middle])?.slope.abs();
    let second = fit(&samples[middle..])?.slope.abs();
    let (slow, fast) = (first.min(second), first.max(second));
    (slow <= f64::EPSILON || fast / slow > UNSTEADY_RATIO).then_some(Unsteady { first, second })
}

/// A distance known to lie within `within` of `units`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Clearance {
    pub units: f64,
    pub(crate) within: f64,
}

/// How far back from the wall each reading of [`Driving::wall_clearance`] is taken, in units:
/// from the wall to past the start tile's centre.
pub(crate) const CLEARANCE_STEPS: [f64; 9] = [0.0, 0.25, 0.5, 0.75, 1.0, 1.25, 1.5, 1.75, 2.0];

/// Where the robot's centre can be along sonar1's axis for a reading `d` of a sonar at `s`:
/// it reports `trunc(s − y)`.
fn interval(s: f64, d: i64) -> (f64, f64) {
    let d = d as f64;
    match d {
        _ if d > 0.0 => (s - d - 1.0, s - d),
        _ if d < 0.0 => (s - d, s - d + 1.0),
        _ => (s - 1.0, s + 1.0),
    }
}

/// Where the wall stop must be for readings `(back, d)` taken `back` units from it: the
/// stretch of the candidates (every 0.05 unit over `0..=limit`) that the most readings agree
/// with, as its middle and half its width; `None` when no candidate suits half of them.
pub(crate) fn wall_stop(readings: &[(f64, i64)], sonar: f64, limit: f64) -> Option<Clearance> {
    let candidates: Vec<f64> = (0..=(limit / 0.05).round() as usize)
        .map(|i| i as f64 * 0.05)
        .collect();
    let agree = |y: f64| {
        readings
            .iter()
            .filter(|&&(back, d)| {
                let (lo, hi) = interval(sonar, d);
                (lo - 1e-9..=hi + 1e-9).contains(&(y + back))
            })
            .count()
    };
    let best = candidates.iter().map(|&y| agree(y)).max()?;
    if best * 2 < readings.len() {
        return None;
    }
    let fits: Vec<f64> = candidates
        .into_iter()
        .filter(|&y| agree(y) == best)
        .collect();
    let (lo, hi) = (*fits.first()?, *fits.last()?);
    Some(Clearance {
        units: (lo + hi) / 2.0,
        within: (hi - lo) / 2.0 + 0.05,
    })
}

/// A least-squares line.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Line {
    /// Floor units per millisecond (signed as the sonar's distances).
    pub(crate) slope: f64,
    /// The distance at time zero.
    pub(crate) intercept: f64,
    /// Root mean square distance of the points from the line.
    pub(crate) residual: f64,
}

/// Fits distance against forward time; `None` without two different times.
pub(crate) fn fit(samples: &[Sample]) -> Option<Line> {
    let n = samples.len() as f64;
    if samples.len() < 2 {
        return None;
    }
    let mean_x = samples.iter().map(|s| s.moved_ms).sum::<f64>() / n;
    let mean_y = samples.iter().map(|s| s.distance as f64).sum::<f64>() / n;
    let sxx: f64 = samples.iter().map(|s| (s.moved_ms - mean_x).powi(2)).sum();
    if sxx <= f64::EPSILON {
        return None;
    }
    let sxy: f64 = samples
        .iter()
        .map(|s| (s.moved_ms - mean_x) * (s.distance as f64 - mean_y))
        .sum();
    let slope = sxy / sxx;
    let intercept = mean_y - slope * mean_x;
    let squares: f64 = samples
        .iter()
        .map(|s| (s.distance as f64 - (intercept + slope * s.moved_ms)).powi(2))
        .sum();
    Some(Line {
        slope,
        intercept,
        residual: (squares / n).sqrt(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn samples(points: &[(f64, i64)]) -> Vec<Sample> {
        points
            .iter()
            .map(|&(moved_ms, distance)| Sample { moved_ms, distance })
            .collect()
    }

    /// sonar1's readings down the column of a robot at `speed` units per ms for the first
    /// `change_at` tiles of 250 ms and `after` units per ms from then on.
    fn column(speed: f64, after: f64, change_at: usize) -> Vec<Sample> {
        let mut y = 1.3;
        let mut samples = vec![Sample {
            moved_ms: 0.0,
            distance: -(y as i64),
        }];
        for i in 1..8 {
            y += 250.0 * if i <= change_at { speed } else { after };
            samples.push(Sample {
                moved_ms: 250.0 * i as f64,
                distance: -(y as i64),
            });
        }
        samples
    }

    #[test]
    fn a_steady_rate_is_trusted_at_any_speed_and_one_that_halves_is_not() {
        // 60, 30 and 10 frames a second of 0.2 units: 0.012, 0.006, 0.002 units per ms.
        for speed in [0.012, 0.006, 0.002] {
            assert_eq!(unsteadiness(&column(speed, speed, 8)), None, "{speed}");
        }
        let halved = unsteadiness(&column(0.012, 0.006, 3)).expect("unsteady");
        assert!(halved.first > 1.5 * halved.second, "{halved:?}");
        assert!(unsteadiness(&column(0.006, 0.012, 4)).is_some());
    }

    #[test]
    fn the_fit_recovers_the_speed_of_truncated_readings() {
        // The default room: 0.012 units per ms, distances truncated towards zero.
        let points: Vec<(f64, i64)> = (0..8)
            .map(|k| {
                let moved = 250.0 * f64::from(k);
                (moved, -(1.5 + 0.012 * moved).trunc() as i64)
            })
            .collect();
        let line = fit(&samples(&points)).unwrap();
        assert!((line.slope + 0.012).abs() < 1e-9, "{line:?}");
        assert!(line.residual < 1e-9);
        let line = fit(&samples(&[(0.0, 0), (100.0, 3), (200.0, 4), (300.0, 7)])).unwrap();
        assert!((line.slope - 0.022).abs() < 1e-9, "{line:?}");
        assert!(line.residual > 0.1);
    }

    /// sonar1's readings of a robot whose centre stops `stop` units from the wall, taken at
    /// each of the clearance steps back from it (sonar1 on the wall: `trunc(0 − y)`).
    fn from_the_wall(stop: f64) -> Vec<(f64, i64)> {
        CLEARANCE_STEPS
            .iter()
            .map(|&back| (back, (-(stop + back)).trunc() as i64))
            .collect()
    }

    #[test]
    fn r_floor_clean_the_wall_stop_is_read_from_sonar1_as_the_robot_backs_off() {
        // The original's point robot stops within a step of the wall; a square one flush, its
        // centre half a tile out.
        for stop in [0.1, 0.4, 1.5, 0.9] {
            let found = wall_stop(&from_the_wall(stop), 0.0, 3.0).unwrap();
            assert!(
                (found.units - stop).abs() <= found.within && found.within <= 0.2,
                "{stop}: {found:?}"
            );
        }
        // One reading taken while the robot still rolled is outvoted.
        let mut readings = from_the_wall(0.1);
        readings[4].1 = -3;
        let found = wall_stop(&readings, 0.0, 3.0).unwrap();
        assert!((found.units - 0.1).abs() <= found.within, "{found:?}");
        // Readings that fit nowhere say nothing.
        let nonsense: Vec<(f64, i64)> = CLEARANCE_STEPS
            .iter()
            .enumerate()
            .map(|(i, &back)| (back, if i % 2 == 0 { -5 } else { 3 }))
            .collect();
        assert_eq!(wall_stop(&nonsense, 0.0, 3.0), None);
    }

    #[test]
    fn no_line_without_two_different_times() {
        assert_eq!(fit(&samples(&[(0.0, 1)])), None);
        assert_eq!(fit(&samples(&[(250.0, 1), (250.0, 4)])), None);
    }
}
