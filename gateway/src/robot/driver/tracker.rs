//! What the driver keeps of a tracked run: the pose estimate and the tiles entered or found
//! blocked since each axis was last fixed, for the doubt a far-off fix casts on them.

use super::{Locale, MAX_DOUBTS_PER_TILE};
use shared::pose::{axis_of, Axis, PoseEstimator};
use shared::{Pos, Pose};

/// A speed learned within this fraction of the one moves were timed with confirms it: the
/// tiles entered before are no longer in doubt for it.
const SPEED_CONFIRMED: f64 = 0.05;

/// A tile entered (or found blocked) while the speed was not yet confirmed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct Entered {
    pub(super) pos: Pos,
    pub(super) axis: Axis,
    /// How far from where its axis was last fixed the robot was believed to be.
    pub(super) from_fix: f64,
    /// The speed factor the moves there were timed with.
    pub(super) factor: f64,
}

/// The estimate, and the tile pose it is kept to.
#[derive(Debug)]
pub(super) struct Tracker {
    pub(super) locale: Locale,
    pub(super) estimate: PoseEstimator,
    /// The tile pose, as the cleaner has it; `None` until a run begins.
    pub(super) pose: Option<Pose>,
    /// How far the back-up under way drives back.
    pub(super) backing: f64,
    /// The tiles the robot's centre has stood on this run, row by row: free of anything fixed,
    /// so a move back over them meets nothing but a moving obstacle.
    pub(super) visited: Vec<bool>,
    /// Per axis (x, y), the tiles entered since that coordinate was last fixed by a wall or a
    /// sonar: the ones in doubt if the fix finds the robot far from where it was believed.
    pub(super) since_fix: [Vec<Pos>; 2],
    /// How often each tile was put in doubt this run: each is cleaned again
    /// [`MAX_DOUBTS_PER_TILE`] times at most, so a page whose rate keeps swinging cannot keep
    /// the run re-cleaning for ever.
    pub(super) doubted: Vec<u8>,
    /// The tiles entered since the speed was last confirmed, oldest first: when a wall stop
    /// finds the speed other than the moves were timed with, a tile entered far from where
    /// its axis was last fixed was misplaced by the difference times that distance. A fix in
    /// between does not clear them: a robot that drove out from a wall and back to it at a
    /// misjudged speed comes back where it is believed, having cleaned the wrong tiles at the
    /// far end.
    pub(super) since_speed: Vec<Entered>,
}

impl Tracker {
    pub(super) fn index(&self, pos: Pos) -> usize {
        usize::from(pos.y) * usize::from(self.locale.geometry.tiles.0) + usize::from(pos.x)
    }

    /// Notes that the robot stands on its tile.
    pub(super) fn visit(&mut self) {
        if let Some(pose) = self.pose {
            let i = self.index(pose.pos);
            if let Some(seen) = self.visited.get_mut(i) {
                *seen = true;
            }
            self.note_since_fix(pose.pos);
        }
    }

    /// Notes `pos` among the tiles since the last fix on each axis: a tile entered, or one
    /// found blocked by where the robot was believed, in doubt if a fix finds it far off.
    pub(super) fn note_since_fix(&mut self, pos: Pos) {
        let most = self.visited.len();
        for tiles in &mut self.since_fix {
            if tiles.len() < most && tiles.last() != Some(&pos) {
                tiles.push(pos);
            }
        }
        if self.since_speed.len() >= 2 * most {
            self.since_speed.remove(0);
        }
        self.since_speed.push(Entered {
            pos,
            axis: axis_of(self.estimate.heading()),
            from_fix: self.estimate.from_fix(),
            factor: self.estimate.speed_factor(),
        });
    }

    /// A wall stop found the speed factor to be `learned` (the moves before it timed with
    /// `before`): the tiles entered since it was last confirmed where the difference, times
    /// how far from its last fix the robot was, misplaced it by half a tile or more are in
    /// doubt (but for those in `already`), and no longer count as visited. A speed within
    /// [`SPEED_CONFIRMED`] of `before` confirms it.
    pub(super) fn speed_learned(&mut self, before: f64, learned: f64, already: &[Pos]) -> Vec<Pos> {
        let (w, h) = self.locale.geometry.tile();
        let mut tiles = Vec::new();
        let mut kept = Vec::new();
        for entered in std::mem::take(&mut self.since_speed) {
            let side = match entered.axis {
                Axis::X => w,
                Axis::Y => h,
            };
            let off = (learned / entered.factor.max(f64::EPSILON) - 1.0).abs() * entered.from_fix;
            if off < side / 2.0 {
                kept.push(entered);
            } else if !tiles.contains(&entered.pos)
                && !already.contains(&entered.pos)
                && self.doubt(entered.pos)
            {
                tiles.push(entered.pos);
            }
        }
        if (learned / before.max(f64::EPSILON) - 1.0).abs() >= SPEED_CONFIRMED {
            self.since_speed = kept;
        }
        for &pos in &tiles {
            self.unvisit(pos);
        }
        tiles
    }

    /// Counts a doubt of `pos`: `false` once it was in doubt [`MAX_DOUBTS_PER_TILE`] times.
    fn doubt(&mut self, pos: Pos) -> bool {
        let j = self.index(pos);
        match self.doubted.get_mut(j) {
            Some(times) if *times < MAX_DOUBTS_PER_TILE => {
                *times += 1;
                true
            }
            _ => false,
        }
    }

    /// Notes that the robot was not on `pos` after all.
    pub(super) fn unvisit(&mut self, pos: Pos) {
        let i = self.index(pos);
        if let Some(seen) = self.visited.get_mut(i) {
            *seen = false;
        }
    }

    /// A fix moved the estimate by `by` along `axis`: of the tiles entered (or found blocked)
    /// since the last fix on it, those where the drift had already grown past half a tile are
    /// in doubt, and no longer count as visited. Drift grows with the distance driven (a speed
    /// misjudged), so the k-th of n tiles is taken to be `by × k / n` off: a lane misjudged by
    /// a tile at its end cleans its second half again, not all of it.
    pub(super) fn fixed(&mut self, axis: shared::pose::Axis, by: f64) -> Option<Vec<Pos>> {
        let (i, side) = match axis {
            shared::pose::Axis::X => (0, self.locale.geometry.tile().0),
            shared::pose::Axis::Y => (1, self.locale.geometry.tile().1),
        };
        let tiles = std::mem::take(&mut self.since_fix[i]);
        if by.abs() < side / 2.0 || tiles.is_empty() || self.pose.is_none() {
            return None;
        }
        let n = tiles.len() as f64;
        let tiles: Vec<Pos> = tiles
            .into_iter()
            .enumerate()
            .filter(|&(k, _)| by.abs() * (k as f64 + 1.0) / n >= side / 2.0)
            .map(|(_, pos)| pos)
            .filter(|&pos| self.doubt(pos))
            .collect();
        for &pos in &tiles {
            self.unvisit(pos);
        }
        (!tiles.is_empty()).then_some(tiles)
    }

    /// How many tiles lie behind the robot up to the wall, if it has stood on all of them.
    pub(super) fn clear_behind(&self) -> Option<u16> {
        let pose = self.pose?;
        let (across, down) = self.locale.geometry.tiles;
        let back = pose.heading.opposite();
        let mut pos = pose.pos;
        let mut tiles = 0;
        while let Some(next) = pos.step(back, across, down) {
            if !self.visited.get(self.index(next)).copied().unwrap_or(false) {
                return None;
            }
            pos = next;
            tiles += 1;
        }
        Some(tiles)
    }
}
