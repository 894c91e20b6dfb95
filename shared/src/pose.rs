//! Where the robot is in floor units: a pose estimate that every move updates and every absolute
//! signal corrects.
//!
//! Timing alone cannot hold a grid position over hundreds of moves: the original environment
//! moves one step per animation frame, so a move of a given time covers a frame more or less,
//! and a real robot slips. So beside the tile pose the gateway keeps the robot's centre as a
//! mean and a variance per axis (a one-dimensional Kalman filter on each), and corrects it with:
//!
//! - **sonar readings**: a sonar at `s` on its axis reports `trunc(s − r)` for the robot at `r`,
//!   so a reading `d` says `r` lies in an interval one unit wide (two for `d = 0`); the estimate
//!   is updated with the interval's centre and then kept inside it. A sonar also reports only
//!   while the robot is within its band across the axis, which bounds the other coordinate.
//! - **walls**: a forward move stopped by the floor's border leaves the centre `wall_clearance`
//!   short of the wall, less up to one frame's step;
//! - **obstacles**: a blocked move covered only the part of the tile timed until the collision
//!   (the caller measures it), with the uncertainty of that timing.
//!
//! It also learns the robot's speed. Calibration leaves `tile_ms` a few percent off, and that
//! error is the same on every move: it adds up along a lane, where walls correct it, and across
//! the lanes, where nothing does until the far wall, so three rows down the robot passes half a
//! unit closer to an obstacle than it believes. Two wall stops on one axis with only timed moves
//! between them measure the real distance against the timed one; [`PoseEstimator::speed_factor`]
//! is their weighted ratio, and the caller scales its speed by it. The original's speed is its
//! frame rate's, and a browser changes that mid-run (another tab, a busy machine), so each new
//! span outweighs all those before it together: a rate that halves is followed within a lane
//! or two, not averaged away.
//!
//! A span cut by an obstacle (a bump, timed only by when its collision came) measures no speed,
//! but still how far the robot was from where it was believed, at the next wall stop. One that
//! ends at the wall it began at went as far out as back: at a steady speed, right or wrong,
//! that took as long both ways, so such a span tells nothing of the speed, except when the way
//! back took longer. Then the robot slowed on the way (a move can be lost, never gained), by at
//! most the ratio of the two, and the estimate takes that.
//!
//! Headings are exact: the original turns by a tween of exactly ±90°, and a real robot's heading
//! error does not show in any signal the protocol has, so the estimate keeps the tile heading.
//!
//! Coordinates: `x` to the right and `y` down from the top-left corner of the floor, in floor
//! units; tile `(i, j)` has its centre at `((i + ½)·w, (j + ½)·h)` for tiles `w × h` units.

use crate::geom::{Heading, Pos};
use serde::{Deserialize, Serialize};

/// An axis of the floor.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Axis {
    X,
    Y,
}

/// A sonar's place and the axis it measures along.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SonarPlace {
    /// Its position in floor units.
    pub x: f64,
    pub y: f64,
    /// The axis its distances are measured along.
    pub axis: Axis,
}

/// The room and robot as the estimate sees them.
#[derive(Clone, Debug, PartialEq)]
pub struct Geometry {
    /// The floor's size in units.
    pub floor: (f64, f64),
    /// Tiles across and down.
    pub tiles: (u16, u16),
    /// Units from the robot's centre to the wall when a wall stops it.
    pub wall_clearance: f64,
    /// Half the width of the band across its axis in which a sonar sees the robot.
    pub sonar_band: f64,
}

impl Geometry {
    /// The size of one tile, in units.
    pub fn tile(&self) -> (f64, f64) {
        (
            self.floor.0 / f64::from(self.tiles.0.max(1)),
            self.floor.1 / f64::from(self.tiles.1.max(1)),
        )
    }

    /// The centre of tile `pos`, in units.
    pub fn centre(&self, pos: Pos) -> (f64, f64) {
        let (w, h) = self.tile();
        ((f64::from(pos.x) + 0.5) * w, (f64::from(pos.y) + 0.5) * h)
    }

    /// Whether the tile beyond `pos` towards `heading` is off the grid: `pos` lies against
    /// that wall.
    pub fn against_wall(&self, pos: Pos, heading: Heading) -> bool {
        pos.step(heading, self.tiles.0, self.tiles.1).is_none()
    }

    /// The side of one tile along `heading`.
    pub fn tile_along(&self, heading: Heading) -> f64 {
        let (w, h) = self.tile();
        match axis_of(heading) {
            Axis::X => w,
            Axis::Y => h,
        }
    }
}

/// Where along its axis a sonar at `place` that reports `distance` puts the robot's centre:
/// `trunc(sonar − robot) = distance`, so `sonar − robot` lies in `[d, d+1)` for `d > 0`,
/// `(d−1, d]` for `d < 0` and `(−1, 1)` for 0.
pub fn sonar_interval(place: &SonarPlace, distance: i64) -> (f64, f64) {
    let at = match place.axis {
        Axis::X => place.x,
        Axis::Y => place.y,
    };
    let d = distance as f64;
    match distance {
        0 => (at - 1.0, at + 1.0),
        d_ if d_ > 0 => (at - d - 1.0, at - d),
        _ => (at - d, at - d + 1.0),
    }
}

impl Geometry {
    /// The tile along `axis` (a column for x, a row for y) a sonar reading puts the robot's
    /// centre on: the one holding the middle of [`sonar_interval`], kept on the grid.
    pub fn sonar_tile(&self, place: &SonarPlace, distance: i64) -> u16 {
        let (lo, hi) = sonar_interval(place, distance);
        let (side, tiles) = match place.axis {
            Axis::X => (self.tile().0, self.tiles.0),
            Axis::Y => (self.tile().1, self.tiles.1),
        };
        let index = ((lo + hi) / 2.0 / side).floor();
        index.clamp(0.0, f64::from(tiles.max(1) - 1)) as u16
    }
}

/// The axis a heading moves along.
pub fn axis_of(heading: Heading) -> Axis {
    match heading {
        Heading::East | Heading::West => Axis::X,
        Heading::North | Heading::South => Axis::Y,
    }
}

/// `+1` when moving towards `heading` increases its axis' coordinate, `-1` otherwise.
pub fn sign_of(heading: Heading) -> f64 {
    match heading {
        Heading::East | Heading::South => 1.0,
        Heading::West | Heading::North => -1.0,
    }
}

/// The estimate as published: where the gateway believes the robot's centre is, and how sure
/// it is (one standard deviation per axis, in units).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Estimate {
    pub x: f64,
    pub y: f64,
    pub sigma_x: f64,
    pub sigma_y: f64,
    pub heading: Heading,
    /// The floor's size these units are of, so a view can place the robot on its grid.
    pub floor: (f64, f64),
}

/// What an absolute signal changed.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Correction {
    /// How far the mean moved, in units.
    pub by: f64,
    /// The axis it moved along.
    pub axis: Axis,
    /// For a wall stop that ends a span: how far the robot really went since the span began
    /// less how far its moves were believed to take it, unclamped by the walls, which hide
    /// a robot that drove much less than it was timed for; else `by`.
    pub drift: f64,
    /// Whether it measured the speed: a wall stop ending a span long enough and not cut
    /// short by an obstacle, or a way back to the wall it left slower than the way out.
    pub speed_measured: bool,
}

/// One coordinate: a mean and its variance.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Coord {
    mean: f64,
    var: f64,
}

impl Coord {
    /// A Kalman update with a measurement `value` of variance `var`; returns how far the mean
    /// moved.
    fn measure(&mut self, value: f64, var: f64) -> f64 {
        let gain = self.var / (self.var + var.max(1e-9));
        let before = self.mean;
        self.mean += gain * (value - self.mean);
        self.var *= 1.0 - gain;
        self.mean - before
    }

    /// Keeps the mean inside `[lo, hi]` and the variance no wider than the interval's.
    fn bound(&mut self, lo: f64, hi: f64) -> f64 {
        let before = self.mean;
        self.mean = self.mean.clamp(lo, hi);
        self.var = self.var.min((hi - lo) * (hi - lo) / 12.0);
        self.mean - before
    }
}

/// The moves along one axis since the robot last stopped at a wall on it.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Span {
    /// Where that wall stop left the centre.
    start: f64,
    /// The signed distance moved since, as the uncorrected speed would time it.
    nominal: f64,
    /// The signed distance moved since as believed when it was moved.
    believed: f64,
    /// The sign of a move away from the wall the span began at.
    away_sign: f64,
    /// How far the moves since went away from that wall and back towards it, as the
    /// uncorrected speed would time them: a span that ends at the wall it began at went as
    /// far out as back, whatever the speed, unless the speed changed on the way.
    away: f64,
    back: f64,
    /// Whether an obstacle stopped a move of the span: how far that move got is known only
    /// from when the collision came, so the span still measures drift but not the speed.
    cut: bool,
}

/// Spans shorter than this many tiles say more about the timing of their last move than
/// about the speed.
const MIN_SPAN_TILES: f64 = 2.0;

/// The weight of the assumption that calibration was right, as the square of a span in units:
/// one span across the room outweighs it.
const SPEED_PRIOR: f64 = 36.0;

/// What is left of the weight of everything measured before when a new span is measured: the
/// robot's speed follows the page's frame rate, which changes as the browser pleases, so the
/// last span counts three times as much as all the others together.
const SPEED_MEMORY: f64 = 0.25;

/// The learned speed stays within these factors of the calibrated one: a page from 60 frames
/// per second down to 15, or the other way round; beyond that the timing is not what is wrong.
pub const SPEED_LIMITS: (f64, f64) = (0.25, 4.0);

/// The pose estimate.
#[derive(Clone, Debug, PartialEq)]
pub struct PoseEstimator {
    geometry: Geometry,
    x: Coord,
    y: Coord,
    heading: Heading,
    /// Per axis (x, y), the span under way, if the last absolute signal on it was a wall stop.
    spans: [Option<Span>; 2],
    /// Per axis, where the last absolute signal on it (a wall, a sonar, the robot placed on
    /// its tile) left the centre.
    anchors: [f64; 2],
    /// Σ real × nominal and Σ nominal² over the spans measured, each older span weighed down by
    /// [`SPEED_MEMORY`]: a least-squares ratio that forgets.
    real_by_nominal: f64,
    nominal_squared: f64,
    /// The weight left of the calibration's word, forgotten like an old span.
    prior: f64,
}

/// The variance of a coordinate known only to lie somewhere on a tile of side `side`.
fn on_tile(side: f64) -> f64 {
    side * side / 12.0
}

impl PoseEstimator {
    /// An estimate that knows only that the robot stands somewhere on tile `pos`.
    pub fn new(geometry: Geometry, pos: Pos, heading: Heading) -> Self {
        let (cx, cy) = geometry.centre(pos);
        let (w, h) = geometry.tile();
        PoseEstimator {
            geometry,
            x: Coord {
                mean: cx,
                var: on_tile(w),
            },
            y: Coord {
                mean: cy,
                var: on_tile(h),
            },
            heading,
            spans: [None, None],
            anchors: [cx, cy],
            real_by_nominal: 0.0,
            nominal_squared: 0.0,
            prior: SPEED_PRIOR,
        }
    }

    /// The geometry it works in.
    pub fn geometry(&self) -> &Geometry {
        &self.geometry
    }

    /// Starts again on tile `pos`, keeping what is known within it: a coordinate whose mean
    /// lies on the tile keeps its mean and variance (a sonar may have measured it), any other
    /// is put at the tile's centre with the tile's width of doubt.
    pub fn reset(&mut self, pos: Pos, heading: Heading) {
        let fresh = PoseEstimator::new(self.geometry.clone(), pos, heading);
        let (w, h) = self.geometry.tile();
        if (self.x.mean - fresh.x.mean).abs() > w / 2.0 {
            self.x = fresh.x;
        }
        if (self.y.mean - fresh.y.mean).abs() > h / 2.0 {
            self.y = fresh.y;
        }
        self.x.var = self.x.var.max(1e-4);
        self.y.var = self.y.var.max(1e-4);
        self.heading = heading;
        // Placed by hand, not stopped by a wall: no span starts here.
        self.spans = [None, None];
        self.anchors = [self.x.mean, self.y.mean];
    }

    /// How much faster than calibrated the robot has shown itself to be between wall stops:
    /// the caller's speed times this is the speed to time moves with.
    pub fn speed_factor(&self) -> f64 {
        let factor = (self.prior + self.real_by_nominal) / (self.prior + self.nominal_squared);
        factor.clamp(SPEED_LIMITS.0, SPEED_LIMITS.1)
    }

    /// Adds a measurement to the speed's least squares (`real × nominal` and `nominal²`),
    /// everything before it forgotten by [`SPEED_MEMORY`].
    fn learn_speed(&mut self, real_by_nominal: f64, nominal_squared: f64) {
        self.prior *= SPEED_MEMORY;
        self.real_by_nominal = SPEED_MEMORY * self.real_by_nominal + real_by_nominal;
        self.nominal_squared = SPEED_MEMORY * self.nominal_squared + nominal_squared;
    }

    fn span(&mut self, axis: Axis) -> &mut Option<Span> {
        match axis {
            Axis::X => &mut self.spans[0],
            Axis::Y => &mut self.spans[1],
        }
    }

    /// The estimate as published.
    pub fn estimate(&self) -> Estimate {
        Estimate {
            x: self.x.mean,
            y: self.y.mean,
            sigma_x: self.x.var.sqrt(),
            sigma_y: self.y.var.sqrt(),
            heading: self.heading,
            floor: self.geometry.floor,
        }
    }

    pub fn heading(&self) -> Heading {
        self.heading
    }

    fn coord(&mut self, axis: Axis) -> &mut Coord {
        match axis {
            Axis::X => &mut self.x,
            Axis::Y => &mut self.y,
        }
    }

    fn coord_ref(&self, axis: Axis) -> Coord {
        match axis {
            Axis::X => self.x,
            Axis::Y => self.y,
        }
    }

    /// How far the centre is ahead of tile `pos`'s centre along the current heading (negative:
    /// behind it).
    pub fn offset_along(&self, pos: Pos) -> f64 {
        let (cx, cy) = self.geometry.centre(pos);
        let axis = axis_of(self.heading);
        let centre = match axis {
            Axis::X => cx,
            Axis::Y => cy,
        };
        (self.coord_ref(axis).mean - centre) * sign_of(self.heading)
    }

    /// How far the centre is believed to be, along the axis of travel, from where the last
    /// absolute signal on that axis left it: the distance over which a speed misjudged
    /// misplaces the robot, whatever it drove on the way.
    pub fn from_fix(&self) -> f64 {
        let axis = axis_of(self.heading);
        (self.coord_ref(axis).mean - self.anchors[Self::index(axis)]).abs()
    }

    fn index(axis: Axis) -> usize {
        match axis {
            Axis::X => 0,
            Axis::Y => 1,
        }
    }

    /// One standard deviation along the current heading.
    pub fn sigma_along(&self) -> f64 {
        self.coord_ref(axis_of(self.heading)).var.sqrt()
    }

    /// The robot moved `distance` units along its heading (negative: backward), give or take
    /// `sigma` units, timed at [`PoseEstimator::speed_factor`] times the calibrated speed.
    pub fn moved(&mut self, distance: f64, sigma: f64) {
        let sign = sign_of(self.heading);
        self.count(sign * distance);
        self.shift(distance, sigma);
    }

    /// Adds a signed move of `along` units (as believed) to the span under way on the axis
    /// of travel.
    fn count(&mut self, along: f64) {
        let factor = self.speed_factor();
        if let Some(span) = self.span(axis_of(self.heading)) {
            span.nominal += along / factor;
            span.believed += along;
            if along * span.away_sign > 0.0 {
                span.away += along.abs() / factor;
            } else {
                span.back += along.abs() / factor;
            }
        }
    }

    /// A move stopped where nothing says how far it got (an alarm mid-move): the span under
    /// way says nothing any more, of the speed or of drift.
    pub fn moved_until_stopped(&mut self, distance: f64, sigma: f64) {
        *self.span(axis_of(self.heading)) = None;
        self.shift(distance, sigma);
    }

    /// A move stopped by an obstacle after `timed` units by when the collision came, of
    /// which the estimate takes `distance` (the timing clamped where it is implausible). The
    /// span under way keeps the timing, so the next wall stop still measures how far the
    /// robot really was from where it was believed, across the bump; it no longer measures
    /// the speed.
    pub fn moved_until_blocked(&mut self, distance: f64, timed: f64, sigma: f64) {
        let sign = sign_of(self.heading);
        if let Some(span) = self.span(axis_of(self.heading)) {
            span.cut = true;
        }
        self.count(sign * timed);
        self.shift(distance, sigma);
    }

    fn shift(&mut self, distance: f64, sigma: f64) {
        let sign = sign_of(self.heading);
        let axis = axis_of(self.heading);
        let (lo, hi) = self.reachable(axis);
        let c = self.coord(axis);
        c.mean += sign * distance;
        c.var += sigma * sigma;
        // The walls stop the robot: a move timed past one ended at it.
        c.mean = c.mean.clamp(lo, hi);
    }

    /// Where the robot's centre can be along `axis`: inside the walls by `wall_clearance`.
    fn reachable(&self, axis: Axis) -> (f64, f64) {
        let (fx, fy) = self.geometry.floor;
        let limit = match axis {
            Axis::X => fx,
            Axis::Y => fy,
        };
        let clearance = self.geometry.wall_clearance.min(limit / 2.0);
        (clearance, limit - clearance)
    }

    /// The robot turned a quarter: exactly, as the original does.
    pub fn turned(&mut self, heading: Heading) {
        self.heading = heading;
    }

    /// A forward move was stopped by the wall ahead: the centre stands `wall_clearance` short
    /// of it, less up to `step` units (the last step not taken).
    pub fn at_wall(&mut self, step: f64) -> Correction {
        self.at_wall_towards(self.heading, step)
    }

    /// A backward move was stopped by the wall behind: as [`PoseEstimator::at_wall`], on the
    /// other side.
    pub fn at_wall_behind(&mut self, step: f64) -> Correction {
        self.at_wall_towards(self.heading.opposite(), step)
    }

    fn at_wall_towards(&mut self, heading: Heading, step: f64) -> Correction {
        let axis = axis_of(heading);
        let (fx, fy) = self.geometry.floor;
        let limit = match axis {
            Axis::X => fx,
            Axis::Y => fy,
        };
        let clearance = self.geometry.wall_clearance;
        let (near, far) = if sign_of(heading) > 0.0 {
            (limit - clearance - step, limit - clearance)
        } else {
            (clearance, clearance + step)
        };
        let c = self.coord(axis);
        let before = c.mean;
        c.mean = (near + far) / 2.0;
        c.var = (step * step / 12.0).max(1e-4);
        let at = c.mean;
        let side = self.geometry.tile_along(heading);
        let min_span = MIN_SPAN_TILES * side;
        let drift = match *self.span(axis) {
            Some(span) => (at - span.start) - span.believed,
            None => at - before,
        };
        let mut speed_measured = false;
        if let Some(span) = *self.span(axis) {
            if !span.cut && span.nominal.abs() >= min_span {
                self.learn_speed(
                    (at - span.start) * span.nominal,
                    span.nominal * span.nominal,
                );
                speed_measured = true;
            }
            let home = sign_of(heading) == -span.away_sign && (at - span.start).abs() < side / 2.0;
            if home && drift.abs() >= side / 2.0 && span.back > span.away && span.away >= side {
                // Back at the wall it left, and it took longer to come back than to go out:
                // the robot slowed down on the way (a move is lost, never gained, so this is
                // the only way). How much is known only at most: had it slowed just before
                // turning back, by away / back.
                let slower = self.speed_factor() * span.away / span.back;
                // It counts four times as much as everything measured before.
                let weight = self.prior + self.nominal_squared;
                self.learn_speed(slower * weight, weight);
                speed_measured = true;
            }
        }
        self.anchors[Self::index(axis)] = at;
        *self.span(axis) = Some(Span {
            start: at,
            nominal: 0.0,
            believed: 0.0,
            away_sign: -sign_of(heading),
            away: 0.0,
            back: 0.0,
            cut: false,
        });
        Correction {
            by: at - before,
            axis,
            drift,
            speed_measured,
        }
    }

    /// A sonar at `place` reported `distance`: `trunc(sonar − robot)` along its axis, seen
    /// only within `sonar_band` across it.
    pub fn sonar(&mut self, place: &SonarPlace, distance: i64) -> Correction {
        let (along, across, line) = match place.axis {
            Axis::X => (Axis::X, Axis::Y, place.y),
            Axis::Y => (Axis::Y, Axis::X, place.x),
        };
        let (lo, hi) = sonar_interval(place, distance);
        let c = self.coord(along);
        let moved = c.measure((lo + hi) / 2.0, (hi - lo) * (hi - lo) / 12.0) + c.bound(lo, hi);
        self.anchors[Self::index(along)] = self.coord_ref(along).mean;
        let band = self.geometry.sonar_band;
        // A span goes on: it measures wall to wall against the moves sent, whatever the mean
        // was corrected to on the way.
        self.coord(across).bound(line - band, line + band);
        Correction {
            by: moved,
            axis: along,
            drift: moved,
            speed_measured: false,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The shipped room: 24×24 units, 8×8 tiles of 3, a point robot.
    fn geometry() -> Geometry {
        Geometry {
            floor: (24.0, 24.0),
            tiles: (8, 8),
            wall_clearance: 0.0,
            sonar_band: 1.5,
        }
    }

    fn sonar1() -> SonarPlace {
        SonarPlace {
            x: 1.5,
            y: 0.0,
            axis: Axis::Y,
        }
    }

    fn sonar2() -> SonarPlace {
        SonarPlace {
            x: 24.0,
            y: 22.5,
            axis: Axis::X,
        }
    }

    fn close(a: f64, b: f64, within: f64) -> bool {
        (a - b).abs() <= within
    }

    #[test]
    fn r_end_a_sonar2_reading_of_3_is_the_tile_before_the_end_not_the_end() {
        // sonar2 on the right wall (x = 24): trunc(24 − x) = d.
        let g = geometry();
        assert_eq!(g.sonar_tile(&sonar2(), 0), 7);
        assert_eq!(g.sonar_tile(&sonar2(), 1), 7);
        assert_eq!(g.sonar_tile(&sonar2(), 2), 7);
        // x in (20, 21]: tile 6, one short, though within the start distance of 5.
        assert_eq!(g.sonar_tile(&sonar2(), 3), 6);
        assert_eq!(g.sonar_tile(&sonar2(), 23), 0);
        // sonar1 on the top wall (y = 0) reads negative distances down column 0.
        assert_eq!(g.sonar_tile(&sonar1(), -1), 0);
        assert_eq!(g.sonar_tile(&sonar1(), -4), 1);
    }

    #[test]
    fn r_floor_clean_moves_follow_the_heading_and_grow_the_doubt() {
        let mut e = PoseEstimator::new(geometry(), Pos::new(0, 0), Heading::East);
        let before = e.estimate().sigma_x;
        e.moved(3.0, 0.1);
        e.moved(3.0, 0.1);
        let est = e.estimate();
        assert!(close(est.x, 7.5, 1e-9) && close(est.y, 1.5, 1e-9));
        assert!(est.sigma_x > before);
        assert!(close(e.offset_along(Pos::new(2, 0)), 0.0, 1e-9));
        e.turned(Heading::South);
        e.moved(3.0, 0.1);
        assert!(close(e.estimate().y, 4.5, 1e-9));
    }

    #[test]
    fn r_floor_clean_a_drift_is_corrected_by_the_wall() {
        // Driving east along the top row, each move a little short: the estimate believes it
        // is on the last tile's centre, 22.5; the wall stops the robot at 24 less one step.
        let mut e = PoseEstimator::new(geometry(), Pos::new(0, 0), Heading::East);
        for _ in 0..7 {
            e.moved(3.0, 0.1);
        }
        assert!(close(e.offset_along(Pos::new(7, 0)), 0.0, 1e-9));
        let c = e.at_wall(0.2);
        assert_eq!(c.axis, Axis::X);
        assert!(close(e.estimate().x, 23.9, 1e-9), "{:?}", e.estimate());
        assert!(e.estimate().sigma_x < 0.1);
        // 1.4 units past the tile's centre: the link backs up that much.
        assert!(close(e.offset_along(Pos::new(7, 0)), 1.4, 1e-9));
        // Westward, the wall is at 0 and a robot that keeps a clearance stops short of it.
        let mut g = geometry();
        g.wall_clearance = 1.5;
        let mut e = PoseEstimator::new(g, Pos::new(1, 3), Heading::West);
        e.moved(2.5, 0.1);
        e.at_wall(0.0);
        assert!(close(e.estimate().x, 1.5, 1e-9));
    }

    #[test]
    fn r_end_a_drift_is_corrected_by_a_sonar_reading_and_its_truncation() {
        // Believed on the centre of the start tile (y = 1.5), but sonar1 at y = 0 reads −2:
        // 0 − y in (−3, −2], so y in [2, 3).
        let mut e = PoseEstimator::new(geometry(), Pos::new(0, 0), Heading::South);
        let c = e.sonar(&sonar1(), -2);
        assert_eq!(c.axis, Axis::Y);
        let y = e.estimate().y;
        assert!((2.0..3.0).contains(&y), "{y}");
        assert!(c.by > 0.4);
        // Reading −1 (the tile's centre) keeps it within (1, 2]; the band bounds x.
        let mut e = PoseEstimator::new(geometry(), Pos::new(0, 0), Heading::North);
        e.moved(-2.0, 0.1); // really backed up: believed at y = 3.5
        e.sonar(&sonar1(), -1);
        assert!((1.0..=2.0).contains(&e.estimate().y));
        // sonar2 at x = 24 reads 2 for the robot at x in (21, 22]: the end tile's centre is
        // 22.5, so the robot is short of it.
        let mut e = PoseEstimator::new(geometry(), Pos::new(7, 7), Heading::East);
        e.sonar(&sonar2(), 2);
        let est = e.estimate();
        assert!((21.0..=22.0).contains(&est.x), "{est:?}");
        assert!(e.offset_along(Pos::new(7, 7)) < -0.4);
        // Zero: within a unit either side.
        let mut e = PoseEstimator::new(geometry(), Pos::new(7, 7), Heading::East);
        e.sonar(&sonar2(), 0);
        assert!(e.estimate().x > 23.0);
    }

    #[test]
    fn r_avoid_fix_a_blocked_move_counts_only_the_part_driven() {
        // Moving south from (2, 1) towards a table: the collision came 0.6 units into the move.
        let mut e = PoseEstimator::new(geometry(), Pos::new(2, 1), Heading::South);
        e.moved(0.6, 0.3);
        assert!(close(e.offset_along(Pos::new(2, 1)), 0.6, 1e-9));
        // Backing up by the estimate returns to the tile's centre.
        e.moved(-e.offset_along(Pos::new(2, 1)), 0.05);
        assert!(close(e.estimate().y, 4.5, 1e-9));
        assert!(e.estimate().sigma_y > 0.3, "the bump's doubt remains");
    }

    #[test]
    fn r_floor_clean_a_move_timed_past_the_wall_ends_at_it() {
        let mut e = PoseEstimator::new(geometry(), Pos::new(6, 0), Heading::East);
        e.moved(5.0, 0.2);
        assert!(close(e.estimate().x, 24.0, 1e-9), "{:?}", e.estimate());
        e.turned(Heading::North);
        e.moved(3.0, 0.2);
        assert!(close(e.estimate().y, 0.0, 1e-9));
    }

    #[test]
    fn r_avoid_fix_a_bump_s_doubt_is_cleared_by_the_wall_behind() {
        // Facing east on (3, 2) after a bump whose timing left a unit of doubt; backing up
        // until the west wall stops the robot puts it at x = 0 plus up to a step.
        let mut e = PoseEstimator::new(geometry(), Pos::new(3, 2), Heading::East);
        e.moved(0.8, 1.0);
        let c = e.at_wall_behind(0.2);
        assert_eq!(c.axis, Axis::X);
        assert!(close(e.estimate().x, 0.1, 1e-9), "{:?}", e.estimate());
        assert!(e.estimate().sigma_x < 0.1);
        assert_eq!(e.heading(), Heading::East, "it still faces the obstacle");
        assert!(close(e.offset_along(Pos::new(3, 2)), -10.4, 1e-9));
    }

    /// Drives a robot `real` times as fast as calibrated from the west wall to the east one
    /// along row 0 as the driver would (recentre, seven tiles, touch the wall), and back.
    fn lane_there_and_back(e: &mut PoseEstimator, real: f64) -> f64 {
        let mut truth = 0.1;
        e.turned(Heading::West);
        e.at_wall(0.2);
        for (heading, wall) in [(Heading::East, 23.9), (Heading::West, 0.1)] {
            e.turned(heading);
            let sign = sign_of(heading);
            let recentre = (1.5 - e.offset_along(Pos::new(if sign > 0.0 { 0 } else { 7 }, 0)))
                .abs()
                .min(1.5);
            for distance in std::iter::once(recentre).chain([3.0; 7]) {
                let timed = distance * e.speed_factor();
                e.moved(timed, 0.05);
                truth += sign * timed / e.speed_factor() * real;
            }
            // The touch, until the wall stops it: the collision's timing says how long the
            // rest took, which at the speed believed is this far.
            let got = (wall - truth).abs() / real * e.speed_factor();
            e.moved(got, 0.3);
            e.at_wall(0.2);
            truth = wall;
        }
        truth
    }

    #[test]
    fn r_floor_clean_a_speed_calibrated_5_percent_low_is_learned_between_wall_stops() {
        let mut e = PoseEstimator::new(geometry(), Pos::new(0, 0), Heading::North);
        assert_eq!(e.speed_factor(), 1.0);
        lane_there_and_back(&mut e, 1.05);
        let learned = e.speed_factor();
        assert!((1.03..=1.06).contains(&learned), "{learned}");
        // Three rows down at the learned speed, the robot is where it is believed to be
        // within a few hundredths, not 0.45 units off.
        let start = e.estimate().y;
        e.turned(Heading::South);
        for _ in 0..3 {
            e.moved(3.0, 0.05);
        }
        let real = 9.0 / learned * 1.05;
        assert!(((e.estimate().y - start) - real).abs() < 0.1);
    }

    #[test]
    fn r_avoid_fix_a_span_cut_short_by_an_obstacle_or_too_short_teaches_nothing() {
        let mut e = PoseEstimator::new(geometry(), Pos::new(0, 0), Heading::West);
        e.at_wall(0.2);
        e.turned(Heading::East);
        for _ in 0..5 {
            e.moved(3.0, 0.05);
        }
        // A box stopped the robot: how far it got is a guess, clamped.
        e.moved_until_stopped(0.4, 0.5);
        e.moved(6.0, 0.1);
        e.at_wall(0.2);
        assert_eq!(e.speed_factor(), 1.0);
        // Back from the east wall and at once against it again: a span under two tiles.
        e.turned(Heading::West);
        e.moved(1.4, 0.05);
        e.turned(Heading::East);
        e.moved(1.0, 0.3);
        e.at_wall(0.2);
        assert_eq!(e.speed_factor(), 1.0);
        // A run begins on a tile placed by hand: no span either.
        e.reset(Pos::new(3, 0), Heading::East);
        e.moved(12.0, 0.05);
        e.at_wall(0.2);
        assert_eq!(e.speed_factor(), 1.0);
    }

    #[test]
    fn the_learned_speed_stays_within_a_quarter_and_four_times_the_calibrated_one() {
        // Moves timed for 6 units cross the whole floor, 23.8, time after time.
        let mut e = PoseEstimator::new(geometry(), Pos::new(0, 0), Heading::West);
        e.at_wall(0.2);
        for heading in [Heading::East, Heading::West].repeat(5) {
            e.turned(heading);
            e.moved(6.0 * e.speed_factor(), 0.1);
            e.at_wall(0.2);
        }
        let learned = e.speed_factor();
        assert!((3.9..=4.0).contains(&learned), "{learned}");
        // And moves timed for the floor that get nowhere near across it.
        let mut e = PoseEstimator::new(geometry(), Pos::new(0, 0), Heading::West);
        e.at_wall(0.2);
        for heading in [Heading::East, Heading::West].repeat(5) {
            e.turned(heading);
            e.moved(96.0 * e.speed_factor(), 0.1);
            e.at_wall(0.2);
        }
        assert_eq!(e.speed_factor(), 0.25);
    }

    #[test]
    fn r_floor_clean_a_frame_rate_halved_mid_run_is_followed_within_two_lanes() {
        // Calibrated at 60 frames a second; two lanes there and back at that rate, then the
        // page drops to 30.
        let mut e = PoseEstimator::new(geometry(), Pos::new(0, 0), Heading::North);
        lane_there_and_back(&mut e, 1.0);
        assert!((0.97..=1.03).contains(&e.speed_factor()));
        // The first lane at half the speed: the touch at its end runs long (the collision
        // comes late, as `got` below) and the span measures the truth.
        lane_there_and_back(&mut e, 0.5);
        let learned = e.speed_factor();
        assert!((0.5..=0.6).contains(&learned), "{learned}");
        lane_there_and_back(&mut e, 0.5);
        let learned = e.speed_factor();
        assert!((0.49..=0.52).contains(&learned), "{learned}");
    }

    /// From the west wall, `out` moves of a tile east (timed at the speed believed), the
    /// first `fast` of them at the calibrated speed and the rest at `real` times it, then a
    /// bump at once and the back-up to the west wall, timed by when the wall stopped it.
    fn out_bump_and_back(e: &mut PoseEstimator, out: usize, fast: usize, real: f64) -> Correction {
        e.turned(Heading::West);
        e.at_wall(0.2);
        e.turned(Heading::East);
        let mut truth = 0.1;
        for k in 0..out {
            e.moved(3.0, 0.05);
            truth += 3.0 / e.speed_factor() * if k < fast { 1.0 } else { real };
        }
        e.moved_until_blocked(0.0, 0.0, 0.5);
        // The way back, at the speed it goes now, as the speed believed would time it.
        e.moved(-(truth - 0.1) / real * e.speed_factor(), 0.3);
        e.at_wall_behind(0.2)
    }

    #[test]
    fn r_floor_clean_a_way_back_to_the_wall_slower_than_the_way_out_teaches_a_slower_speed() {
        // Out four tiles from the west wall, the page halving its rate after two; a box.
        let mut e = PoseEstimator::new(geometry(), Pos::new(0, 2), Heading::East);
        let c = out_bump_and_back(&mut e, 4, 2, 0.5);
        assert!(c.speed_measured);
        assert!(
            c.drift > 1.5,
            "the robot was far from where it was believed: {c:?}"
        );
        // Had it slowed just before the bump, to 12 / 18 of the speed: that far at most.
        let learned = e.speed_factor();
        assert!((0.7..=0.76).contains(&learned), "{learned}");
    }

    #[test]
    fn r_avoid_fix_a_way_back_as_long_as_the_way_out_or_shorter_teaches_nothing() {
        // At a steady speed, even a wrong one, out and back to one wall take the same time.
        let mut e = PoseEstimator::new(geometry(), Pos::new(0, 2), Heading::East);
        let c = out_bump_and_back(&mut e, 4, 0, 0.5);
        assert!(!c.speed_measured && c.drift.abs() < 0.2, "{c:?}");
        assert_eq!(e.speed_factor(), 1.0);
        // A way back shorter than the way out: a move lost (a stalled page), or a faster page;
        // which, it cannot tell.
        let c = out_bump_and_back(&mut e, 4, 2, 2.0);
        assert!(!c.speed_measured && c.drift < -1.5, "{c:?}");
        assert_eq!(e.speed_factor(), 1.0);
    }

    #[test]
    fn r_floor_clean_how_far_from_its_last_fix_the_robot_is_believed_is_kept_per_axis() {
        let mut e = PoseEstimator::new(geometry(), Pos::new(0, 2), Heading::East);
        assert_eq!(e.from_fix(), 0.0, "placed on the tile's centre");
        e.turned(Heading::West);
        e.at_wall(0.2);
        e.turned(Heading::East);
        e.moved(3.0, 0.05);
        e.moved(3.0, 0.05);
        assert!(close(e.from_fix(), 6.0, 1e-9));
        e.turned(Heading::South);
        e.moved(3.0, 0.05);
        assert!(
            close(e.from_fix(), 3.0, 1e-9),
            "from where it was placed, on y"
        );
        e.sonar(&sonar1(), 0);
        assert_eq!(e.from_fix(), 0.0, "a sonar fixes y");
    }

    #[test]
    fn r_map_a_reset_keeps_what_a_sonar_measured_on_the_tile() {
        let mut e = PoseEstimator::new(geometry(), Pos::new(0, 0), Heading::North);
        e.sonar(&sonar1(), 0); // y in (−1, 1): north of the centre
        let y = e.estimate().y;
        assert!(y < 1.0);
        e.reset(Pos::new(0, 0), Heading::North);
        assert_eq!(e.estimate().y, y);
        e.reset(Pos::new(5, 5), Heading::West);
        assert!(close(e.estimate().x, 16.5, 1e-9) && close(e.estimate().y, 16.5, 1e-9));
    }
}
