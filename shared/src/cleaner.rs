//! The cleaner: a state machine that turns what happened to the robot into what it does next.
//!
//! It owns the learned map, the robot's pose and the current plan. [`Cleaner::handle`] takes one
//! [`Input`] (start, the last action completed, the last forward move was blocked, stop) and
//! returns the [`Output`]s it causes: map changes, pose changes, the next robot action, or the
//! end of the run. It never waits and never does I/O, so a test or the browser can step it one
//! action at a time.
//!
//! # How it cleans
//!
//! 1. **Sweep.** While a `0` tile is next to the robot it takes it, preferring east or west
//!    (along the current lane), then south, then north: the robot sweeps the room in horizontal
//!    lanes from the top. A room whose empty sweep takes fewer actions in north–south lanes (a
//!    tall one) is swept in those from the left, south or north first. A `0` neighbour with no
//!    other `0` beside it goes first, as a step there and back now is cheaper than a drive
//!    back later. With no `0` neighbour it drives to the nearest `0` tile it can reach,
//!    counting one in the middle of a lane a little further than one at a lane's end, which it
//!    can sweep in one pass (further still on a saved map, where the lanes' ends are known).
//! 2. **Bumps.** A blocked forward move marks the tile ahead `t` (a `p` tile becomes `x`), the
//!    robot backs up to realign with the grid, drops its plan and plans again.
//! 3. **Recheck.** When no `0` tile can be reached, every `t` becomes `p` and the robot tries
//!    each `p` it can reach, along a short tour planned over all of them from where it stands
//!    to the end-point, each `p` reached from the tile it was bumped from (a tour that may
//!    arrive on one side of a thin wall and leave from the other would pass through it): a free
//!    one is cleaned (`1`), a blocked one becomes `x`. Any `0` tiles a freed `p` opens up are
//!    swept as in step 1. A tour counts tiles, not turns, so in a room of up to 1,600 tiles
//!    the round is first driven both ways on a copy of the cleaner, over the map as it is, each
//!    `p` an obstacle, and the tour is kept only if it is the cheaper; otherwise, and in a round
//!    too large to plan a tour for within a few milliseconds, the `p` tiles go nearest first.
//!    By now the map is known but for the `p` tiles, so in such a room each next `p` is
//!    weighed too: the rest of the round is driven from each of the nearest few by that order,
//!    and the one that ends soonest goes next (a rollout, as on a saved map below).
//! 4. **Finish.** Then it drives to the end-point and finishes [`Outcome::Completed`], with the
//!    map to save. If the end-point cannot be reached, the obstacles this run found on the
//!    shortest way to it are tried once more (a moving obstacle may have gone); only then does
//!    it finish [`Outcome::EndUnreachable`]. Before it completes with `0` or `p` tiles it
//!    cannot reach, the obstacles cutting them off that the robot stood on earlier in the run
//!    are tried again the same way (it was not where it was believed, or what blocked them
//!    moved); other `0` tiles it could not reach are left as they are.
//!
//! A tile that blocks a third time in one run becomes `x` at once, so a robot among obstacles
//! that keep moving still finishes.
//!
//! # Saved maps
//!
//! A run may start from the map saved by the last completed one. Its obstacles load as `x`,
//! known obstacles that need not be found again (R-Map), so the route plans around them over
//! the floor it knows. Each is also a goal like a `0` tile, tried once where the route passes
//! it rather than in a round at the end: one still there costs one bump and stays `x`; one that
//! has gone is cleaned. One beside the robot is tried at once, before the next step, unless a
//! lane still to sweep will run into it head-on, where trying it costs no turn.
//!
//! Knowing the room, the cleaner looks ahead. In a room of up to 1,600 tiles the run is first
//! driven on two copies of the cleaner over the saved map, one sweeping east–west lanes and one
//! north–south, and it takes the cheaper. Then wherever it has a choice (the next step among
//! several tiles beside it, or the next place to drive to among the nearest few) it drives the
//! rest of the run from each on a copy, over the map as it now knows it, and takes the one that
//! ends soonest: a rollout of its own rules, so it never does worse than they would on the map
//! it has. How many it weighs shrinks with the room, so a decision stays within a few
//! milliseconds; rooms past 4,800 tiles follow the rules alone. The console's preview is this
//! route. Tiles the saved map calls free but that block now are new findings, and
//! R-AvoidMobile's `t` → `p` → `x` applies to them. So a stale saved map can never make a tile
//! uncleanable or the end-point unreachable, except a tile where a mobile obstacle happens to
//! stand on a saved obstacle's place when it is tried: that stays the obstacle the map knew
//! until a later run finds it gone.

use crate::geom::{Action, Heading, Pos, Pose};
use crate::map::{SizeError, Tile, TileMap};
use crate::planner::{Goal, Planner};
use crate::sweep;
use serde::{Deserialize, Serialize};

/// What happened, as the cleaner is told.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Input {
    /// Start a run, from the map saved by the last completed run if there is one.
    Start { saved: Option<TileMap> },
    /// The action last sent has completed.
    Done,
    /// The forward move last sent was blocked: the robot did not move.
    Blocked,
    /// The robot may not have been on these tiles when the cleaner believed it was (it was
    /// found far from where it was believed): they are to be cleaned again, and what was
    /// detected on them found again. Whatever is pending stays pending.
    Doubt { tiles: Vec<Pos> },
    /// End the run now.
    Stop,
}

/// What the cleaner decided.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Output {
    /// Send this action to the robot, then report [`Input::Done`] or [`Input::Blocked`].
    Act(Action),
    /// A tile changed. At [`Input::Start`] the map begins all `0`, and the changes that follow
    /// describe the saved obstacles and the cleaned start tile.
    Tile { pos: Pos, tile: Tile },
    /// The robot's pose after a move or a turn.
    Pose(Pose),
    /// The run is over. `saved` is the map to save, present only when it completed.
    Finished {
        outcome: Outcome,
        saved: Option<TileMap>,
    },
}

/// How a run ended, as far as the cleaner can tell.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Outcome {
    /// Everything reachable is clean and the robot is on the end-point.
    Completed,
    /// Stopped from outside (the user, the sensors, a lost link).
    Stopped,
    /// Everything reachable is clean, but the end-point cannot be reached.
    EndUnreachable,
}

/// An input that makes no sense in the cleaner's state. The state is left unchanged.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum CleanerError {
    #[error("a run is already going")]
    AlreadyRunning,
    #[error("no run is going")]
    NotRunning,
    #[error("no action is waiting for its result")]
    NothingPending,
    #[error("only a forward move can be blocked, but the pending action is {0:?}")]
    NotAForwardMove(Action),
    #[error("the saved map is {found_width}×{found_height}, the room is {width}×{height}")]
    MapSize {
        width: u16,
        height: u16,
        found_width: u16,
        found_height: u16,
    },
}

/// Blocks of one tile after which it is taken for an obstacle without a recheck.
const BLOCKS_TO_OBSTACLE: u8 = 3;

/// How many times a tile on the way to an end-point that seems cut off is tried again when it
/// was free earlier in the run: a cat that sweeps across the only way through is passed on one
/// of these, a table is not tried more than once.
const REOPEN_MOVING: u8 = 3;

/// The cleaner. See the [module documentation](self) for how it cleans.
#[derive(Clone, Debug)]
pub struct Cleaner {
    map: TileMap,
    pose: Pose,
    planner: Planner,
    /// The rest of the current plan, last action first, so the next one pops off the end.
    plan: Vec<Action>,
    pending: Option<Action>,
    running: bool,
    /// Blocked forward moves into each tile during this run.
    blocks: Vec<u8>,
    /// Obstacles of the saved map not yet tried in this run: goals like `0` tiles, tried once
    /// where the route passes them.
    unconfirmed: Vec<bool>,
    /// Per tile, the index of the tile the robot last bumped into it from: where a recheck
    /// tour tries it again.
    bumped_from: Vec<u32>,
    /// How many tiles are `t`, so deciding whether to recheck costs nothing.
    detected: usize,
    /// The `p` tiles of the recheck round in tour order, the next one last.
    tour: Vec<Pos>,
    /// Per tile, its index in `tour`: how far down the tour a `p` tile comes.
    tour_index: Vec<u32>,
    flood: Flood,
    /// Whether lanes run north–south: on a run from a saved map where that route, driven over
    /// the known floor beforehand, is the cheaper.
    vertical: bool,
    /// Lanes this cleaner must use, as in the trial runs that choose them.
    forced: Option<bool>,
    /// Whether this is a copy driven ahead to price a choice, which makes no trials itself.
    trial: bool,
    /// Whether this run started from a saved map, so the map is worth driving ahead on.
    known: bool,
    /// Per tile, how often it was reopened this run on the way to an end-point that seemed
    /// cut off (see [`Self::reopen_towards_end`]): a bounded number of times, so the run ends.
    reopened: Vec<u8>,
    /// Per tile, whether it was free this run before something blocked it: what blocks it
    /// moves, so it is worth trying again more often than a table.
    was_free: Vec<bool>,
    /// Whether no `0` tile or saved obstacle to try can be reached: found by a search that
    /// found none, and kept until the robot gets onto a tile that was blocked, the only way to
    /// open a way to more. Spares every step of a recheck round a search of the whole room.
    exhausted: bool,
}

/// A breadth-first flood over tiles, its buffers reused: whether any goal can be reached at
/// all, before a search over poses that would otherwise try every pose of the room to learn
/// that none can (milliseconds on 100×100, and it happens at every round's end).
#[derive(Clone, Debug, Default)]
struct Flood {
    seen: Vec<u32>,
    generation: u32,
    queue: Vec<u32>,
}

impl Flood {
    /// Whether a tile `is_goal` accepts is next to a passable tile the robot can reach from
    /// `from`. Stops at the first, so a goal nearby costs little.
    fn reaches(&mut self, map: &TileMap, from: Pos, is_goal: impl Fn(usize, Tile) -> bool) -> bool {
        if self.seen.len() != map.len() {
            self.seen = vec![0; map.len()];
            self.generation = 0;
        }
        self.generation = self.generation.wrapping_add(1);
        if self.generation == 0 {
            self.seen.fill(0);
            self.generation = 1;
        }
        let (w, len) = (usize::from(map.width()), map.len());
        let tiles = map.tiles();
        self.queue.clear();
        let start = map.index(from);
        self.seen[start] = self.generation;
        self.queue.push(start as u32);
        let mut head = 0;
        while let Some(&at) = self.queue.get(head) {
            head += 1;
            for next in neighbours(at as usize, w, len) {
                if self.seen[next] == self.generation {
                    continue;
                }
                self.seen[next] = self.generation;
                let tile = tiles[next];
                if is_goal(next, tile) {
                    return true;
                }
                if passable(tile) {
                    self.queue.push(next as u32);
                }
            }
        }
        false
    }
}

/// Rounds whose tour would take more than this many tile visits to work out (a search of the
/// room per `p` tile) try the `p` tiles nearest first instead, so no decision pauses the robot:
/// a few milliseconds' work at most.
const TOUR_WORK: usize = 100_000;

/// Rounds with more `p` tiles than this try them nearest first: improving the tour costs the
/// square of its length per pass.
const MAX_TOUR: usize = 250;

/// Node pairs the tour's improvement may look at in all, to bound its pause as [`TOUR_WORK`]
/// bounds the distances'.
const TOUR_PAIRS: usize = 200_000;

/// No tile.
const NO_TILE: u32 = u32::MAX;

/// Actions a `p` tile later in the tour must save to be tried before the next one, per place
/// it comes later. A tour counts tiles, not turns; this lets a nearby tile that is cheap to
/// face now go first.
const TOUR_WEIGHT: u32 = 1;

/// Actions a `0` tile in the middle of a lane must save over one at a lane's end to be driven
/// to first: a lane started in its middle leaves half of it to drive back to.
const MID_LANE: u32 = 2;

/// [`MID_LANE`] on a run from a saved map. There the lanes' ends are known, so a lane started
/// in its middle surely leaves half of it to drive back to; on a first run, furniture not yet
/// found may cut the lane short anyway.
const KNOWN_MID_LANE: u32 = 5;

/// The distance between tiles that cannot reach each other.
const FAR: u32 = u32::MAX / 4;

impl Cleaner {
    /// A cleaner for a `width`×`height` room, idle, with an all-`0` map.
    pub fn new(width: usize, height: usize) -> Result<Self, SizeError> {
        let map = TileMap::new(width, height)?;
        let blocks = vec![0; map.len()];
        Ok(Cleaner {
            pose: Pose {
                pos: map.start(),
                heading: Heading::North,
            },
            map,
            planner: Planner::new(),
            plan: Vec::new(),
            pending: None,
            running: false,
            tour_index: vec![0; blocks.len()],
            bumped_from: vec![NO_TILE; blocks.len()],
            unconfirmed: vec![false; blocks.len()],
            reopened: vec![0; blocks.len()],
            was_free: vec![false; blocks.len()],
            flood: Flood::default(),
            vertical: false,
            forced: None,
            trial: false,
            known: false,
            exhausted: false,
            blocks,
            detected: 0,
            tour: Vec::new(),
        })
    }

    /// The learned map.
    pub fn map(&self) -> &TileMap {
        &self.map
    }

    /// Where the robot is, as far as the cleaner knows.
    pub fn pose(&self) -> Pose {
        self.pose
    }

    pub fn is_running(&self) -> bool {
        self.running
    }

    /// The action sent and not yet reported on.
    pub fn pending(&self) -> Option<Action> {
        self.pending
    }

    /// The actions planned after the pending one, in order.
    pub fn planned(&self) -> impl Iterator<Item = Action> + '_ {
        self.plan.iter().rev().copied()
    }

    /// The tiles the robot will drive over: after the pending action, then along the plan.
    pub fn planned_tiles(&self) -> Vec<Pos> {
        let (w, h) = (self.map.width(), self.map.height());
        let mut pose = self.pose;
        let mut tiles = Vec::new();
        for action in self.pending.into_iter().chain(self.planned()) {
            let Some(next) = pose.after(action, w, h) else {
                break;
            };
            if next.pos != pose.pos {
                tiles.push(next.pos);
            }
            pose = next;
        }
        tiles
    }

    /// Handles one input. On an error nothing has changed.
    pub fn handle(&mut self, input: Input) -> Result<Vec<Output>, CleanerError> {
        let mut out = Vec::new();
        match input {
            Input::Start { saved } => self.start(saved, &mut out)?,
            Input::Done => {
                let action = self.take_pending()?;
                self.completed(action, &mut out);
                self.next(&mut out);
            }
            Input::Blocked => {
                match self.pending {
                    None => return Err(CleanerError::NothingPending),
                    Some(Action::Forward) => {}
                    Some(other) => return Err(CleanerError::NotAForwardMove(other)),
                }
                self.pending = None;
                self.blocked(&mut out);
            }
            Input::Doubt { tiles } => {
                if !self.running {
                    return Err(CleanerError::NotRunning);
                }
                self.doubt(&tiles, &mut out);
            }
            Input::Stop => {
                if !self.running {
                    return Err(CleanerError::NotRunning);
                }
                self.finish(Outcome::Stopped, &mut out);
            }
        }
        Ok(out)
    }

    /// Makes `tiles` `0` again where this run cleaned them or found something on them (`t`,
    /// or `x` from this run's bumps; never the robot's own tile or a saved obstacle), and
    /// plans afresh after the pending action. A tile found blocked while the robot was not
    /// where it was believed may be a free one: it is tried again as if never bumped.
    fn doubt(&mut self, tiles: &[Pos], out: &mut Vec<Output>) {
        let mut changed = false;
        for &pos in tiles {
            if pos == self.pose.pos || !self.map.contains(pos) {
                continue;
            }
            let i = self.map.index(pos);
            let found = match self.map.get(pos) {
                Some(Tile::Cleaned | Tile::Detected) => true,
                Some(Tile::Obstacle) => self.blocks[i] > 0,
                _ => false,
            };
            if found {
                self.blocks[i] = 0;
                self.set(pos, Tile::Uncleaned, out);
                changed = true;
            }
        }
        if changed {
            self.exhausted = false;
            self.plan.clear();
            if self.pending.is_none() {
                self.next(out);
            }
        }
    }

    fn start(&mut self, saved: Option<TileMap>, out: &mut Vec<Output>) -> Result<(), CleanerError> {
        if self.running {
            return Err(CleanerError::AlreadyRunning);
        }
        let (width, height) = (self.map.width(), self.map.height());
        if let Some(saved) = &saved {
            if saved.width() != width || saved.height() != height {
                return Err(CleanerError::MapSize {
                    width,
                    height,
                    found_width: saved.width(),
                    found_height: saved.height(),
                });
            }
        }
        self.map.fill(Tile::Uncleaned);
        self.blocks.fill(0);
        self.bumped_from.fill(NO_TILE);
        self.unconfirmed.fill(false);
        self.reopened.fill(0);
        self.was_free.fill(false);
        self.vertical = false;
        self.known = saved.is_some();
        self.exhausted = false;
        self.detected = 0;
        self.tour.clear();
        self.plan.clear();
        self.pending = None;
        self.running = true;
        self.pose = Pose {
            pos: self.map.start(),
            heading: Heading::North,
        };
        let (start, end) = (self.map.start(), self.map.end());
        if let Some(saved) = &saved {
            // No obstacle stands on the start- or end-point; a map that says so is ignored there.
            for (pos, tile) in saved.iter() {
                if tile.is_blocked() && pos != start && pos != end {
                    self.set(pos, Tile::Obstacle, out);
                    let i = self.map.index(pos);
                    self.unconfirmed[i] = true;
                }
            }
            self.vertical = match self.forced {
                Some(vertical) => vertical,
                None => vertical_is_cheaper(saved),
            };
        } else {
            // Knowing nothing but the room's shape, lanes along its longer side turn less.
            self.vertical = sweep::columns_are_cheaper(width, height);
        }
        self.set(start, Tile::Cleaned, out);
        self.next(out);
        Ok(())
    }

    fn take_pending(&mut self) -> Result<Action, CleanerError> {
        if !self.running {
            return Err(CleanerError::NotRunning);
        }
        self.pending.take().ok_or(CleanerError::NothingPending)
    }

    /// Applies a completed action to the pose and the map.
    fn completed(&mut self, action: Action, out: &mut Vec<Output>) {
        if action == Action::BackUp {
            return;
        }
        let Some(pose) = self.pose.after(action, self.map.width(), self.map.height()) else {
            return; // the planner never leaves the grid
        };
        self.pose = pose;
        if action == Action::Forward && self.map.get(pose.pos) != Some(Tile::Cleaned) {
            if self.map.get(pose.pos) != Some(Tile::Uncleaned) {
                self.exhausted = false;
            }
            let i = self.map.index(pose.pos);
            self.unconfirmed[i] = false; // a saved obstacle that has gone
            self.set(pose.pos, Tile::Cleaned, out);
        }
        out.push(Output::Pose(pose));
    }

    /// Marks the tile ahead and backs up to realign.
    fn blocked(&mut self, out: &mut Vec<Output>) {
        self.plan.clear();
        if let Some(ahead) = self.map.neighbor(self.pose.pos, self.pose.heading) {
            let i = self.map.index(ahead);
            self.bumped_from[i] = self.map.index(self.pose.pos) as u32;
            if std::mem::take(&mut self.unconfirmed[i]) {
                // A saved obstacle, still there: it stays `x`, and no bump of this run counts
                // on it (so a doubt leaves it alone).
                self.send(Action::BackUp, out);
                return;
            }
            self.blocks[i] = self.blocks[i].saturating_add(1);
            let was = self.map.get(ahead);
            if was == Some(Tile::Cleaned) {
                self.was_free[i] = true;
            }
            let tile = if was == Some(Tile::Rechecking) || self.blocks[i] >= BLOCKS_TO_OBSTACLE {
                Tile::Obstacle
            } else {
                Tile::Detected
            };
            self.set(ahead, tile, out);
        }
        self.send(Action::BackUp, out);
    }

    /// Decides what to do now that nothing is pending, and does it.
    fn next(&mut self, out: &mut Vec<Output>) {
        loop {
            if let Some(action) = self.plan.pop() {
                self.send(action, out);
                return;
            }
            if self.plan_lane_step() || self.plan_uncleaned() {
                continue;
            }
            if self.detected > 0 {
                let detected: Vec<Pos> = self
                    .map
                    .iter()
                    .filter(|&(_, t)| t == Tile::Detected)
                    .map(|(p, _)| p)
                    .collect();
                for pos in detected {
                    self.set(pos, Tile::Rechecking, out);
                }
                self.plan_tour();
                continue;
            }
            if self.plan_recheck() {
                continue;
            }
            let end = self.map.end();
            if self.pose.pos == end {
                if self.reopen_towards_leftovers(out) {
                    continue;
                }
                self.finish(Outcome::Completed, out);
                return;
            }
            if self.plan_to(Goal::Tile(end)) {
                continue;
            }
            if self.reopen_towards_end(out) {
                continue;
            }
            self.finish(Outcome::EndUnreachable, out);
            return;
        }
    }

    /// Before the end-point counts as unreachable, the obstacles this run found on the
    /// shortest way to it (as if they were free) are tried once more, as `p`: a moving obstacle
    /// bumped into on a tile three times, or a tile found blocked while the robot was not where
    /// it was believed, may be free now. Saved obstacles are not; a tile is reopened once, or
    /// [`REOPEN_MOVING`] times if it was free earlier in the run (what blocks it moves).
    /// Whether any was reopened.
    fn reopen_towards_end(&mut self, out: &mut Vec<Output>) -> bool {
        let may_reopen = |c: &Cleaner, pos: Pos| {
            let i = c.map.index(pos);
            let most = if c.was_free[i] { REOPEN_MOVING } else { 1 };
            c.map.get(pos) == Some(Tile::Obstacle) && c.blocks[i] > 0 && c.reopened[i] < most
        };
        let end = self.map.end();
        self.reopen_on_the_way(may_reopen, out, |planner, free, from| {
            planner
                .plan(free, from, Goal::Tile(end), passable)
                .map(|(_, path)| path.to_vec())
        })
    }

    /// Before a run completes with tiles left that it cannot reach (`0`, or `p` still to try),
    /// the obstacles that cut them off and that the robot stood on earlier in the run are tried
    /// again, as `p`, on the shortest way to the nearest of them: a tile the robot has been on
    /// is no fixed obstacle, so what blocked it moved, or the robot was not where it was
    /// believed (a gap in a wall marked blocked after the robot went through it). Each at most
    /// [`REOPEN_MOVING`] times a run, as on the way to the end-point. Whether any was reopened.
    fn reopen_towards_leftovers(&mut self, out: &mut Vec<Output>) -> bool {
        let may_reopen = |c: &Cleaner, pos: Pos| {
            let i = c.map.index(pos);
            c.map.get(pos) == Some(Tile::Obstacle)
                && c.was_free[i]
                && c.blocks[i] > 0
                && c.reopened[i] < REOPEN_MOVING
        };
        let left = |t: Tile| matches!(t, Tile::Uncleaned | Tile::Rechecking);
        if !self.map.iter().any(|(_, t)| left(t)) {
            return false;
        }
        self.reopen_on_the_way(may_reopen, out, |planner, free, from| {
            planner
                .plan_best(
                    free,
                    from,
                    |_, t| left(t),
                    |_| 0,
                    |t| passable(t) || t == Tile::Rechecking,
                )
                .map(|(_, path)| path.to_vec())
        })
    }

    /// Makes `p` of the obstacles `may_reopen` allows that lie on the path `plan` finds over
    /// the map with all of them free, from the robot, and counts them reopened; then plans the
    /// round's tour. Whether any was reopened.
    fn reopen_on_the_way(
        &mut self,
        may_reopen: impl Fn(&Cleaner, Pos) -> bool,
        out: &mut Vec<Output>,
        plan: impl FnOnce(&mut Planner, &TileMap, Pose) -> Option<Vec<Action>>,
    ) -> bool {
        let candidates: Vec<Pos> = self
            .map
            .iter()
            .map(|(pos, _)| pos)
            .filter(|&pos| may_reopen(self, pos))
            .collect();
        if candidates.is_empty() {
            return false;
        }
        let mut free = self.map.clone();
        for &pos in &candidates {
            free.set(pos, Tile::Cleaned);
        }
        let Some(path) = plan(&mut self.planner, &free, self.pose) else {
            return false;
        };
        let (width, height) = (self.map.width(), self.map.height());
        let mut pose = self.pose;
        let mut reopened = false;
        for action in path {
            let Some(next) = pose.after(action, width, height) else {
                break;
            };
            pose = next;
            if may_reopen(self, pose.pos) {
                let i = self.map.index(pose.pos);
                self.reopened[i] += 1;
                self.set(pose.pos, Tile::Rechecking, out);
                reopened = true;
            }
        }
        if reopened {
            self.exhausted = false;
            self.plan_tour();
        }
        reopened
    }

    /// Plans one step to a neighbour still to visit. A saved obstacle beside the robot goes
    /// first, fewest turns first: trying it now costs a turn there and back, leaving it costs
    /// a drive back later. Then a `0` tile in lane order (east or west, then south, then north;
    /// with lanes north–south, south or north, then east, then west), except that a `0` tile
    /// with no other `0` beside it goes before the rest: taken now, it is a step there and
    /// back; left behind, it is a drive back later. On a run from a saved map, the first few
    /// of these are weighed by driving the rest of the run from each (see [`Self::alternatives`]),
    /// a saved obstacle a lane will meet among them.
    fn plan_lane_step(&mut self) -> bool {
        let order = if self.vertical {
            [Heading::South, Heading::North, Heading::East, Heading::West]
        } else {
            [Heading::East, Heading::West, Heading::South, Heading::North]
        };
        let here = self.pose.pos;
        let alternatives = self.alternatives(self.known);
        let weigh = alternatives > 1;
        let mut options: Vec<((u32, u32, usize), Heading)> = order
            .into_iter()
            .enumerate()
            .filter_map(|(rank, heading)| {
                let next = self.map.neighbor(here, heading)?;
                if !self.is_to_clean(next) {
                    return None;
                }
                let key = if self.unconfirmed[self.map.index(next)] {
                    if rank >= 2 && self.lane_will_meet(next) {
                        if !weigh {
                            return None;
                        }
                        return Some(((2, 0, rank), heading));
                    }
                    (0, self.pose.heading.turns_to(heading), rank)
                } else {
                    (1, u32::from(self.has_uncleaned_beside(next, here)), rank)
                };
                Some((key, heading))
            })
            .collect();
        options.sort_by_key(|&(key, _)| key);
        // Going on along the lane into open floor needs no weighing: that is what lanes are for.
        let onwards = options
            .first()
            .is_some_and(|&((kind, beside, _), heading)| {
                kind == 1 && beside == 1 && heading == self.pose.heading
            });
        options.truncate(if onwards { 1 } else { alternatives });
        // An obstacle a lane will meet is only ever weighed, never taken unweighed: the rules
        // leave it for the lane.
        if let [((2, _, _), _)] = options[..] {
            options.clear();
        }
        let step = |heading: Heading| {
            // The plan is kept last action first.
            let mut plan = vec![Action::Forward];
            match self.pose.heading.turns_to(heading) {
                0 => {}
                2 => plan.extend([Action::TurnRight, Action::TurnRight]),
                _ if self.pose.heading.left() == heading => plan.push(Action::TurnLeft),
                _ => plan.push(Action::TurnRight),
            }
            plan
        };
        let plans: Vec<Vec<Action>> = options.iter().map(|&(_, h)| step(h)).collect();
        match self.cheapest(plans) {
            Some(plan) => {
                self.plan.extend(plan);
                true
            }
            None => false,
        }
    }

    /// The cheapest of `plans` (each kept last action first, as `plan` is): with one, that
    /// one; with more, the one after which a copy of this cleaner ends the run soonest.
    fn cheapest(&self, mut plans: Vec<Vec<Action>>) -> Option<Vec<Action>> {
        if plans.len() <= 1 {
            return plans.pop();
        }
        plans
            .into_iter()
            .map(|plan| {
                let mut trial = self.clone();
                trial.plan.extend(&plan);
                (trial.trial_actions(), plan)
            })
            .min_by_key(|(cost, _)| *cost)
            .map(|(_, plan)| plan)
    }

    /// How many choices to weigh by driving the rest of the run from each on a copy: where the
    /// map is `known` well enough for that, as many as [`TRIAL_WORK`] allows; otherwise the
    /// first.
    fn alternatives(&self, known: bool) -> usize {
        if known && !self.trial {
            (TRIAL_WORK / self.map.len()).clamp(1, CANDIDATES)
        } else {
            1
        }
    }

    /// Whether a lane still to sweep runs into the saved obstacle at `pos` head-on: a `0` tile
    /// beside it along the lanes, where trying it costs no turn of its own.
    fn lane_will_meet(&self, pos: Pos) -> bool {
        let along = if self.vertical {
            [Heading::North, Heading::South]
        } else {
            [Heading::West, Heading::East]
        };
        along.into_iter().any(|h| {
            self.map
                .neighbor(pos, h)
                .is_some_and(|n| self.map.get(n) == Some(Tile::Uncleaned))
        })
    }

    /// Whether a tile beside `pos`, other than `from`, is `0`.
    fn has_uncleaned_beside(&self, pos: Pos, from: Pos) -> bool {
        Heading::ALL
            .into_iter()
            .filter_map(|h| self.map.neighbor(pos, h))
            .any(|n| n != from && self.map.get(n) == Some(Tile::Uncleaned))
    }

    /// Whether the route still has to visit `pos`: a `0` tile, or a saved obstacle to try.
    fn is_to_clean(&self, pos: Pos) -> bool {
        self.map.get(pos) == Some(Tile::Uncleaned) || self.unconfirmed[self.map.index(pos)]
    }

    /// Plans to the nearest `0` tile or saved obstacle to try, if one can be reached, where a
    /// `0` tile in the middle of a lane counts [`MID_LANE`] actions further ([`KNOWN_MID_LANE`]
    /// on a run from a saved map). On a run from a saved map, the nearest few are weighed by
    /// driving the rest of the run from each.
    fn plan_uncleaned(&mut self) -> bool {
        if self.exhausted {
            return false;
        }
        let alternatives = self.alternatives(self.known);
        let planned = self.plan_cheapest_of_nearest(alternatives, Self::nearest_to_clean);
        self.exhausted = !planned;
        planned
    }

    /// Plans to the cheapest of the first `alternatives` places `nearest` finds, each found
    /// other than those before it; whether there was one.
    fn plan_cheapest_of_nearest(
        &mut self,
        alternatives: usize,
        mut nearest: impl FnMut(&mut Self, &[(Pos, Vec<Action>)]) -> Option<(Pos, Vec<Action>)>,
    ) -> bool {
        let mut candidates: Vec<(Pos, Vec<Action>)> = Vec::new();
        while candidates.len() < alternatives {
            match nearest(self, &candidates) {
                Some(found) => candidates.push(found),
                None => break,
            }
        }
        let plans = candidates
            .into_iter()
            .map(|(_, path)| path.into_iter().rev().collect())
            .collect();
        match self.cheapest(plans) {
            Some(plan) => {
                self.plan.extend(plan);
                true
            }
            None => false,
        }
    }

    /// The path to the nearest `0` tile or saved obstacle to try, other than the `taken` ones.
    fn nearest_to_clean(&mut self, taken: &[(Pos, Vec<Action>)]) -> Option<(Pos, Vec<Action>)> {
        let unconfirmed = &self.unconfirmed;
        let map = &self.map;
        let to_clean = |i: usize, t: Tile| {
            (t == Tile::Uncleaned || unconfirmed[i])
                && !taken.iter().any(|(p, _)| map.index(*p) == i)
        };
        if !self.flood.reaches(map, self.pose.pos, to_clean) {
            return None;
        }
        let is_goal = |pos: Pos, t: Tile| to_clean(map.index(pos), t);
        let mid_lane_cost = if self.known { KNOWN_MID_LANE } else { MID_LANE };
        let (back, ahead) = if self.vertical {
            (Heading::North, Heading::South)
        } else {
            (Heading::West, Heading::East)
        };
        let mid_lane = |pos: Pos| {
            let open = |h| {
                map.neighbor(pos, h)
                    .is_some_and(|n| map.get(n) == Some(Tile::Uncleaned))
            };
            mid_lane_cost * u32::from(open(back) && open(ahead))
        };
        match self
            .planner
            .plan_best(map, self.pose, is_goal, mid_lane, passable)
        {
            Some((goal, path)) if !path.is_empty() => Some((goal, path.to_vec())),
            _ => None,
        }
    }

    /// Orders the `p` tiles into a short tour from the robot to the end-point. Nearest first
    /// leaves stragglers that cost long drives back at the end.
    fn plan_tour(&mut self) {
        self.tour.clear();
        let mut nodes = vec![self.pose.pos];
        nodes.extend(
            self.map
                .iter()
                .filter(|&(_, t)| t == Tile::Rechecking)
                .map(|(p, _)| p),
        );
        if nodes.len() == 1 || nodes.len() > MAX_TOUR || nodes.len() * self.map.len() > TOUR_WORK {
            return;
        }
        nodes.push(self.map.end());
        let order = short_path(
            &distances(&self.map, &nodes, &self.bumped_from),
            nodes.len(),
        );
        self.tour.extend(order.iter().rev().map(|&i| nodes[i]));
        for (i, &pos) in self.tour.iter().enumerate() {
            self.tour_index[self.map.index(pos)] = i as u32;
        }
        if self.trial || self.map.len() > TRIAL_TILES {
            return;
        }
        // A tour counts tiles, not turns, and where walls are thin the robot may try a `p`
        // from its other side: drive the round both ways over the map as it is now, every `p`
        // an obstacle, and keep the tour only if it is the cheaper.
        let with_tour = self.trial_actions();
        let tour = std::mem::take(&mut self.tour);
        if with_tour <= self.trial_actions() {
            self.tour = tour;
        }
    }

    /// The actions the rest of this run takes, the pending one included, if every `p`, `t`
    /// and `x` tile blocks and every other tile is free, driven on a copy of this cleaner;
    /// `usize::MAX` if it does not end within the room's action limit.
    fn trial_actions(&self) -> usize {
        let mut trial = self.clone();
        trial.trial = true;
        let (w, h) = (self.map.width(), self.map.height());
        let limit = sweep::action_limit(w, h);
        let mut out = Vec::new();
        if trial.pending.is_none() {
            trial.next(&mut out);
        }
        for actions in 0..limit {
            let Some(action) = trial.pending else {
                return actions;
            };
            let ahead = (action == Action::Forward)
                .then(|| trial.map.neighbor(trial.pose.pos, trial.pose.heading))
                .flatten();
            // As the map was when the trial began: a copy only ever cleans free tiles and turns
            // blocked ones into `x`.
            let input = match ahead.and_then(|pos| self.map.get(pos)) {
                Some(tile) if tile.is_blocked() => Input::Blocked,
                _ => Input::Done,
            };
            if trial.handle(input).is_err() {
                return usize::MAX;
            }
        }
        usize::MAX
    }

    /// Plans to the next `p` tile: the next in the tour, unless one later in it is cheaper by
    /// [`TOUR_WEIGHT`] actions per place. Without a tour, the nearest. In rooms of up to
    /// [`TRIAL_TILES`] tiles, the map is known by now but for the `p` tiles themselves: the
    /// nearest few are weighed by driving the rest of the round from each.
    fn plan_recheck(&mut self) -> bool {
        while let Some(&pos) = self.tour.last() {
            if self.map.get(pos) == Some(Tile::Rechecking) {
                break;
            }
            self.tour.pop();
        }
        let reachable = self
            .flood
            .reaches(&self.map, self.pose.pos, |_, t| t == Tile::Rechecking);
        if !reachable {
            return false;
        }
        let alternatives = self.alternatives(self.map.len() <= TRIAL_TILES);
        self.plan_cheapest_of_nearest(alternatives, Self::nearest_recheck)
    }

    /// The path to the next `p` tile by the tour's order (see [`Self::plan_recheck`]), other
    /// than the `taken` ones.
    fn nearest_recheck(&mut self, taken: &[(Pos, Vec<Action>)]) -> Option<(Pos, Vec<Action>)> {
        let next = self
            .tour
            .last()
            .map(|&pos| self.tour_index[self.map.index(pos)]);
        let (map, index) = (&self.map, &self.tour_index);
        let penalty = |pos: Pos| match next {
            Some(next) => TOUR_WEIGHT * next.saturating_sub(index[map.index(pos)]),
            None => 0,
        };
        let is_goal =
            |pos: Pos, t: Tile| t == Tile::Rechecking && !taken.iter().any(|(p, _)| *p == pos);
        match self
            .planner
            .plan_best(map, self.pose, is_goal, penalty, passable)
        {
            Some((goal, path)) if !path.is_empty() => Some((goal, path.to_vec())),
            _ => None,
        }
    }

    /// Plans with A* to `goal` through free tiles. A `p` tile is only ever a goal, never a way
    /// through: driving through one would try it again on the way to somewhere else, and a
    /// robot chasing `0` tiles walled in by `p` tiles bumps into every one of them.
    fn plan_to(&mut self, goal: Goal) -> bool {
        match self.planner.plan(&self.map, self.pose, goal, passable) {
            Some((_, path)) if !path.is_empty() => {
                self.plan.extend(path.iter().rev());
                true
            }
            _ => false,
        }
    }

    fn send(&mut self, action: Action, out: &mut Vec<Output>) {
        self.pending = Some(action);
        out.push(Output::Act(action));
    }

    fn set(&mut self, pos: Pos, tile: Tile, out: &mut Vec<Output>) {
        if let Some(was) = self.map.set(pos, tile) {
            if was == tile {
                return;
            }
            if was == Tile::Detected {
                self.detected -= 1;
            }
            if tile == Tile::Detected {
                self.detected += 1;
            }
            out.push(Output::Tile { pos, tile });
        }
    }

    fn finish(&mut self, outcome: Outcome, out: &mut Vec<Output>) {
        self.running = false;
        self.pending = None;
        self.plan.clear();
        let saved = (outcome == Outcome::Completed).then(|| self.map.to_saved());
        out.push(Output::Finished { outcome, saved });
    }
}

/// On a run from a saved map, how many of the nearest places still to visit are weighed
/// against each other at most, each by driving the rest of the run from it on a copy.
const CANDIDATES: usize = 6;

/// Tiles of room those copies may drive over per decision: each drives the rest of the run,
/// up to a room's worth, so a 40×40 room weighs three choices, a 20×20 one six (when it has
/// them), within about three milliseconds, and a room past this size one: its rules alone.
const TRIAL_WORK: usize = 4_800;

/// Rooms of up to this many tiles choose between routes by driving both over the map first:
/// their lanes on a run from a saved map, their recheck round's order. Two runs of 1,600
/// tiles take about a millisecond and a half.
const TRIAL_TILES: usize = 1600;

/// Whether a run from `saved` costs fewer actions in north–south lanes than in east–west ones,
/// driven over the saved map as if it were the room (what the console's preview shows). Ties,
/// and rooms too large to try in time, keep east–west.
fn vertical_is_cheaper(saved: &TileMap) -> bool {
    if saved.len() > TRIAL_TILES || saved.width() == 1 || saved.height() == 1 {
        return false;
    }
    let cost = |vertical| {
        let mut cleaner =
            Cleaner::new(usize::from(saved.width()), usize::from(saved.height())).ok()?;
        cleaner.forced = Some(vertical);
        cleaner.trial = true;
        cleaner
            .handle(Input::Start {
                saved: Some(saved.clone()),
            })
            .ok()?;
        Some(cleaner.trial_actions())
    };
    match (cost(false), cost(true)) {
        (Some(rows), Some(columns)) => columns < rows,
        _ => false,
    }
}

/// What a plan may drive through: `p` is only ever a goal (see [`Cleaner::plan_to`]).
fn passable(t: Tile) -> bool {
    matches!(t, Tile::Uncleaned | Tile::Cleaned)
}

/// Distances in tiles between all `nodes` (row-major), over passable tiles the first node (the
/// robot) can reach: from a free node its own tile, from a `p` the tile it was bumped from
/// (`bumped_from`), else the reachable tiles next to it. One tile per `p` where it can be: a
/// tour that may arrive on one side of a thin wall and leave from the other would pass
/// through it. Only reachable ones: the unknown inside of a piece of furniture would make its
/// far side look next door.
fn distances(map: &TileMap, nodes: &[Pos], bumped_from: &[u32]) -> Vec<u32> {
    let (w, len) = (usize::from(map.width()), map.len());
    let neighbours = |k: usize| neighbours(k, w, len);
    // The passable tiles the robot can reach.
    let tiles = map.tiles();
    let mut reachable = vec![false; len];
    let mut queue = vec![map.index(nodes[0])];
    reachable[queue[0]] = true;
    let mut head = 0;
    while let Some(&at) = queue.get(head) {
        head += 1;
        for k in neighbours(at) {
            if !reachable[k] && passable(tiles[k]) {
                reachable[k] = true;
                queue.push(k);
            }
        }
    }
    let seeds: Vec<Vec<usize>> = nodes
        .iter()
        .map(|&pos| {
            let k = map.index(pos);
            let from = bumped_from[k] as usize;
            if reachable[k] {
                vec![k]
            } else if from < len && reachable[from] {
                vec![from]
            } else {
                neighbours(k).filter(|&j| reachable[j]).collect()
            }
        })
        .collect();
    // The reachable tiles as a graph of their own, numbered in order, so each search from a
    // node walks only them, without grid arithmetic.
    let mut number = vec![NO_TILE; len];
    let mut count = 0u32;
    for (k, _) in reachable.iter().enumerate().filter(|&(_, &r)| r) {
        number[k] = count;
        count += 1;
    }
    let mut links: Vec<[u32; 4]> = Vec::with_capacity(count as usize);
    for (k, _) in reachable.iter().enumerate().filter(|&(_, &r)| r) {
        let mut link = [NO_TILE; 4];
        for (slot, j) in link.iter_mut().zip(neighbours(k)) {
            *slot = number[j];
        }
        links.push(link);
    }
    let mut near = vec![FAR; count as usize];
    let mut queue: Vec<u32> = Vec::with_capacity(count as usize);
    let n = nodes.len();
    let mut d = vec![FAR; n * n];
    for i in 0..n {
        near.fill(FAR);
        queue.clear();
        for &k in &seeds[i] {
            near[number[k] as usize] = 0;
            queue.push(number[k]);
        }
        let mut head = 0;
        while let Some(&at) = queue.get(head) {
            head += 1;
            let next = near[at as usize] + 1;
            for &j in &links[at as usize] {
                if j != NO_TILE && near[j as usize] == FAR {
                    near[j as usize] = next;
                    queue.push(j);
                }
            }
        }
        for j in 0..n {
            d[i * n + j] = seeds[j]
                .iter()
                .map(|&k| near[number[k] as usize])
                .min()
                .unwrap_or(FAR);
        }
    }
    d
}

/// The indices of the up to four tiles beside tile `k` of a map `w` tiles wide and `len` long.
fn neighbours(k: usize, w: usize, len: usize) -> impl Iterator<Item = usize> {
    let (x, y) = (k % w, k / w);
    [
        (x > 0).then(|| k - 1),
        (x + 1 < w).then(|| k + 1),
        (y > 0).then(|| k - w),
        (k + w < len).then(|| k + w),
    ]
    .into_iter()
    .flatten()
}

/// A short path from node 0 through every node to node `n - 1`, over distance table `d`:
/// nearest neighbour, then 2-opt and moving single nodes until neither helps. Returns the nodes
/// between the two ends, in order.
fn short_path(d: &[u32], n: usize) -> Vec<usize> {
    let at = |a: usize, b: usize| i64::from(d[a * n + b]);
    let mut seq = vec![0];
    let mut left: Vec<usize> = (1..n - 1).collect();
    while let Some((k, _)) = left
        .iter()
        .enumerate()
        .min_by_key(|&(_, &j)| at(seq[seq.len() - 1], j))
    {
        seq.push(left.swap_remove(k));
    }
    seq.push(n - 1);
    let m = seq.len();
    // Each pass strictly shortens the path; the cap only bounds the work.
    for _ in 0..(TOUR_PAIRS / (2 * m * m)).clamp(1, 100) {
        let mut improved = false;
        for i in 0..m - 2 {
            for j in i + 2..m - 1 {
                let (a, b, c, e) = (seq[i], seq[i + 1], seq[j], seq[j + 1]);
                if at(a, c) + at(b, e) < at(a, b) + at(c, e) {
                    seq[i + 1..=j].reverse();
                    improved = true;
                }
            }
        }
        for i in 1..m - 1 {
            let (p, x, q) = (seq[i - 1], seq[i], seq[i + 1]);
            let saved = at(p, x) + at(x, q) - at(p, q);
            let best = (0..m - 1)
                .filter(|&k| k != i && k + 1 != i)
                .map(|k| {
                    (
                        saved - (at(seq[k], x) + at(x, seq[k + 1]) - at(seq[k], seq[k + 1])),
                        k,
                    )
                })
                .max();
            if let Some((_, k)) = best.filter(|&(gain, _)| gain > 0) {
                seq.remove(i);
                seq.insert(if k > i { k } else { k + 1 }, x);
                improved = true;
            }
        }
        if !improved {
            break;
        }
    }
    seq[1..m - 1].to_vec()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::{self, Room};

    #[test]
    fn r_floor_clean_tiles_in_doubt_are_cleaned_again_before_the_run_ends() {
        let mut c = Cleaner::new(4, 4).unwrap();
        let mut out = c.handle(Input::Start { saved: None }).unwrap();
        let act = |out: &[Output]| out.iter().any(|o| matches!(o, Output::Act(_)));
        // Along the first lane, then the robot is found far from where it was believed.
        for _ in 0..6 {
            assert!(act(&out));
            out = c.handle(Input::Done).unwrap();
        }
        let lane: Vec<Pos> = (0..4).map(|x| Pos::new(x, 0)).collect();
        let cleaned = |c: &Cleaner| {
            lane.iter()
                .filter(|&&p| c.map().get(p) == Some(Tile::Cleaned))
                .count()
        };
        let before = cleaned(&c);
        assert!(before >= 3, "{:?}", c.map());
        let doubt = c
            .handle(Input::Doubt {
                tiles: lane.clone(),
            })
            .unwrap();
        let reset = doubt
            .iter()
            .filter(|o| {
                matches!(
                    o,
                    Output::Tile {
                        tile: Tile::Uncleaned,
                        ..
                    }
                )
            })
            .count();
        assert_eq!(reset, before - usize::from(lane.contains(&c.pose().pos)));
        let mut finished = false;
        for _ in 0..200 {
            out = c.handle(Input::Done).unwrap();
            if out.iter().any(|o| matches!(o, Output::Finished { .. })) {
                finished = true;
                break;
            }
        }
        assert!(finished);
        assert_eq!(cleaned(&c), 4, "the lane was cleaned again: {:?}", c.map());
    }

    /// Drives `c` in a room whose only obstacle tiles are `blocked`, until `until` holds after
    /// an answer or the run ends; returns whether it ended.
    fn drive(
        c: &mut Cleaner,
        mut out: Vec<Output>,
        blocked: &[Pos],
        until: impl Fn(&Cleaner) -> bool,
    ) -> bool {
        for _ in 0..500 {
            if out.iter().any(|o| matches!(o, Output::Finished { .. })) {
                return true;
            }
            if until(c) {
                return false;
            }
            let (w, h) = (c.map().width(), c.map().height());
            let pose = c.pose();
            let into_obstacle = c.pending() == Some(Action::Forward)
                && pose
                    .pos
                    .step(pose.heading, w, h)
                    .is_some_and(|p| blocked.contains(&p));
            let input = if into_obstacle {
                Input::Blocked
            } else {
                Input::Done
            };
            out = c.handle(input).unwrap();
        }
        panic!("the run did not end: {:?}", c.map());
    }

    /// Answers `c` until its run ends: a forward move into a tile `blocks` says is blocked
    /// (given the cleaner, which may be asked what it has cleaned) is blocked, every other
    /// action done. The outcome.
    fn finish_with(
        c: &mut Cleaner,
        mut out: Vec<Output>,
        mut blocks: impl FnMut(&Cleaner, Pos) -> bool,
    ) -> Outcome {
        for _ in 0..500 {
            if let Some(Output::Finished { outcome, .. }) =
                out.iter().find(|o| matches!(o, Output::Finished { .. }))
            {
                return *outcome;
            }
            let pose = c.pose();
            let (w, h) = (c.map().width(), c.map().height());
            let ahead = pose.pos.step(pose.heading, w, h);
            let blocked =
                c.pending() == Some(Action::Forward) && ahead.is_some_and(|ahead| blocks(c, ahead));
            out = c
                .handle(if blocked { Input::Blocked } else { Input::Done })
                .unwrap();
        }
        panic!("the run did not end: {:?}", c.map());
    }

    #[test]
    fn r_avoid_mobile_an_end_point_cut_off_by_what_this_run_found_is_tried_again_before_giving_up()
    {
        // A corridor one tile wide; a cat sits on its third tile for the first two bumps.
        let cat = Pos::new(0, 2);
        let mut c = Cleaner::new(1, 4).unwrap();
        let out = c.handle(Input::Start { saved: None }).unwrap();
        let mut bumps = 0;
        let outcome = finish_with(&mut c, out, |_, ahead| {
            let blocked = ahead == cat && bumps < 2;
            bumps += usize::from(blocked);
            blocked
        });
        assert_eq!(outcome, Outcome::Completed, "{:?}", c.map());
        assert_eq!(bumps, 2);
        assert_eq!(c.map().get(cat), Some(Tile::Cleaned));
    }

    #[test]
    fn r_floor_clean_a_gap_found_blocked_after_the_robot_went_through_it_is_tried_again_before_completing(
    ) {
        // 3×3 with a wall over (0, 1) and (1, 1): the only way between the rows is the gap at
        // (2, 1). Once the robot is through it, the first row is found in doubt, and the gap
        // blocks the next two tries (the robot was a row off), then no more.
        let wall = [Pos::new(0, 1), Pos::new(1, 1)];
        let gap = Pos::new(2, 1);
        let first_row: Vec<Pos> = (0..3).map(|x| Pos::new(x, 0)).collect();
        let mut c = Cleaner::new(3, 3).unwrap();
        let mut out = c.handle(Input::Start { saved: None }).unwrap();
        let (mut doubted, mut gap_bumps) = (false, 0);
        let mut outcome = None;
        for _ in 0..500 {
            if let Some(Output::Finished { outcome: o, .. }) =
                out.iter().find(|o| matches!(o, Output::Finished { .. }))
            {
                outcome = Some(*o);
                break;
            }
            if !doubted && c.pose().pos == Pos::new(0, 2) {
                doubted = true;
                out = c
                    .handle(Input::Doubt {
                        tiles: first_row.clone(),
                    })
                    .unwrap();
                continue;
            }
            let pose = c.pose();
            let ahead = pose.pos.step(pose.heading, 3, 3);
            let forward = c.pending() == Some(Action::Forward);
            let blocked = forward
                && ahead
                    .is_some_and(|a| wall.contains(&a) || (a == gap && doubted && gap_bumps < 2));
            if blocked && ahead == Some(gap) {
                gap_bumps += 1;
            }
            out = c
                .handle(if blocked { Input::Blocked } else { Input::Done })
                .unwrap();
        }
        assert!(
            doubted,
            "the robot never got through the gap: {:?}",
            c.map()
        );
        assert_eq!(outcome, Some(Outcome::Completed), "{:?}", c.map());
        assert_eq!(gap_bumps, 2);
        assert_eq!(c.map().get(gap), Some(Tile::Cleaned), "{:?}", c.map());
        for pos in first_row {
            assert_eq!(c.map().get(pos), Some(Tile::Cleaned), "{:?}", c.map());
        }
        for pos in wall {
            assert_eq!(c.map().get(pos), Some(Tile::Obstacle), "{:?}", c.map());
        }
    }

    #[test]
    fn r_avoid_mobile_a_cat_that_sits_on_the_way_to_the_end_for_a_while_is_waited_out() {
        // 3×3: after the robot has cleaned (2, 1), a cat comes to sit on it and on (1, 2), both
        // ways to the end-point, for the next `stays` bumps, then leaves.
        let ways = [Pos::new(2, 1), Pos::new(1, 2)];
        let mut c = Cleaner::new(3, 3).unwrap();
        let out = c.handle(Input::Start { saved: None }).unwrap();
        let stays = 7;
        let mut bumps = 0;
        let outcome = finish_with(&mut c, out, |c, ahead| {
            let cat_came = c.map().get(ways[0]) != Some(Tile::Uncleaned);
            let blocked = cat_came && ways.contains(&ahead) && bumps < stays;
            bumps += usize::from(blocked);
            blocked
        });
        assert_eq!(outcome, Outcome::Completed, "{:?}", c.map());
        assert!(bumps >= stays, "{bumps}");
    }

    #[test]
    fn r_end_an_end_point_walled_off_by_obstacles_that_stay_is_unreachable_in_the_end() {
        let wall = Pos::new(0, 2);
        let mut c = Cleaner::new(1, 4).unwrap();
        let out = c.handle(Input::Start { saved: None }).unwrap();
        let outcome = finish_with(&mut c, out, |_, ahead| ahead == wall);
        assert_eq!(outcome, Outcome::EndUnreachable);
        assert_eq!(c.map().get(wall), Some(Tile::Obstacle));
    }

    #[test]
    fn r_avoid_fix_an_obstacle_found_this_run_is_tried_again_when_in_doubt_a_saved_one_is_not() {
        let found = Pos::new(2, 1);
        let saved_at = Pos::new(1, 2);
        let mut saved = TileMap::new(4, 4).unwrap();
        saved.set(saved_at, Tile::Obstacle);
        let mut c = Cleaner::new(4, 4).unwrap();
        let out = c
            .handle(Input::Start {
                saved: Some(saved.to_saved()),
            })
            .unwrap();
        let blocked = [found, saved_at];
        // Both found: the new one bumped into until it is `x`, the saved one tried once.
        let both = |c: &Cleaner| {
            c.map().get(found) == Some(Tile::Obstacle)
                && c.map().get(saved_at) == Some(Tile::Obstacle)
                && !c.unconfirmed[c.map().index(saved_at)]
        };
        assert!(!drive(&mut c, out, &blocked, both), "{:?}", c.map());
        let out = c
            .handle(Input::Doubt {
                tiles: vec![found, saved_at],
            })
            .unwrap();
        let reset: Vec<Pos> = out
            .iter()
            .filter_map(|o| match o {
                Output::Tile {
                    pos,
                    tile: Tile::Uncleaned,
                } => Some(*pos),
                _ => None,
            })
            .collect();
        assert_eq!(reset, vec![found], "only the obstacle this run found");
        assert_eq!(c.map().get(saved_at), Some(Tile::Obstacle));
        // Found again, and kept.
        assert!(drive(&mut c, out, &blocked, |_| false));
        assert_eq!(c.map().get(found), Some(Tile::Obstacle), "{:?}", c.map());
    }

    /// Drives `room` from `saved`, and at the first input after which `at` holds, checks that
    /// the cleaner's trial of the rest of the run takes exactly the actions the run then
    /// takes: where the room is as the map says, a trial is the route itself.
    fn trial_is_exact(
        room: &str,
        cleaner: Cleaner,
        saved: Option<TileMap>,
        at: impl Fn(&[Output]) -> bool,
    ) {
        let room = Room::parse(room).unwrap();
        let mut sent = 0;
        let mut predicted = None;
        let limit = sweep::action_limit(room.width(), room.height());
        let report = sim::Drive::new(&room, cleaner, saved, limit)
            .to_end(|c, i| {
                let out = c.handle(i)?;
                sent += out.iter().filter(|o| matches!(o, Output::Act(_))).count();
                if predicted.is_none() && at(&out) {
                    // The action just sent is the first of the rest.
                    predicted = Some((sent - 1, c.trial_actions()));
                }
                Ok(out)
            })
            .unwrap();
        let (before, rest) = predicted.expect("the moment came");
        assert_eq!(report.actions.len() - before, rest);
    }

    /// Furnished rooms of 4 to 17 tiles a side, nothing moving, from a fixed seed.
    fn furnished_rooms(n: usize) -> Vec<Room> {
        let mut seed = 0x5eed_2018_u64;
        let mut below = |n: usize| {
            seed ^= seed << 13;
            seed ^= seed >> 7;
            seed ^= seed << 17;
            (seed % n as u64) as usize
        };
        (0..n)
            .map(|_| {
                let (w, h) = (4 + below(14), 4 + below(14));
                let share = 5 + below(20);
                let cells = (0..w * h)
                    .map(|_| {
                        if below(100) < share {
                            sim::Cell::Fixed
                        } else {
                            sim::Cell::Free
                        }
                    })
                    .collect();
                Room::from_cells(w, h, cells).unwrap()
            })
            .collect()
    }

    /// Drives `room` from `saved` twice, looking ahead and by the rules alone, and checks that
    /// looking ahead cleans the same, ends the same and costs no more. Whether it cost less.
    fn looks_ahead_no_worse(room: &Room, saved: Option<TileMap>) -> bool {
        let limit = sweep::action_limit(room.width(), room.height());
        let ahead = sim::run(room, saved.clone(), limit, |c, i| c.handle(i)).unwrap();
        let mut rules = Cleaner::new(room.width().into(), room.height().into()).unwrap();
        rules.trial = true;
        let rules = sim::Drive::new(room, rules, saved, limit)
            .to_end(|c, i| c.handle(i))
            .unwrap();
        assert_eq!(ahead.cleaned_tiles, rules.cleaned_tiles);
        assert_eq!(ahead.outcome, rules.outcome);
        assert!(
            ahead.actions.len() <= rules.actions.len(),
            "{} > {}\n{}",
            ahead.actions.len(),
            rules.actions.len(),
            room.render()
        );
        ahead.actions.len() < rules.actions.len()
    }

    #[test]
    fn r_map_looking_ahead_never_costs_more_than_the_rules_alone_where_the_map_is_right() {
        let mut better = 0;
        for room in furnished_rooms(100) {
            let limit = sweep::action_limit(room.width(), room.height());
            let first = sim::run(&room, None, limit, |c, i| c.handle(i)).unwrap();
            let Some(saved) = first.saved else { continue };
            better += usize::from(looks_ahead_no_worse(&room, Some(saved)));
        }
        assert!(better > 10, "looking ahead helped in {better} rooms only");
    }

    #[test]
    fn r_avoid_mobile_a_recheck_round_weighed_by_trials_never_costs_more_than_the_rules_alone() {
        // Nothing moves in these rooms, so every `p` blocks, as the trials take it to.
        let better = furnished_rooms(100)
            .iter()
            .filter(|room| looks_ahead_no_worse(room, None))
            .count();
        assert!(
            better > 10,
            "weighing the round helped in {better} rooms only"
        );
    }

    #[test]
    fn r_map_by_the_rules_a_saved_obstacle_beside_the_route_is_tried_as_the_robot_passes() {
        // A box under the first lane. The middle of its top side can only be tried from the
        // first lane: the rules try it as the robot passes above it, before the lane goes on,
        // not on a drive back later. (Looking ahead may find a cheaper order still.)
        let room = Room::parse("........\n...###..\n........\n........\n").unwrap();
        let limit = sweep::action_limit(8, 4);
        let saved = sim::run(&room, None, limit, |c, i| c.handle(i))
            .unwrap()
            .saved;
        let mut rules = Cleaner::new(8, 4).unwrap();
        rules.trial = true;
        let second = sim::Drive::new(&room, rules, saved, limit)
            .to_end(|c, i| c.handle(i))
            .unwrap();
        assert_eq!(second.outcome, Outcome::Completed);
        // Along the top lane: east, east, east, east, then the turn to face (4,1) and the bump.
        let start = [
            Action::TurnRight,
            Action::Forward,
            Action::Forward,
            Action::Forward,
        ];
        assert_eq!(&second.actions[..4], &start);
        assert_eq!(
            &second.actions[4..9],
            &[
                Action::Forward,
                Action::TurnRight,
                Action::Forward,
                Action::BackUp,
                Action::TurnLeft
            ],
            "{:?}",
            second.actions
        );
    }

    #[test]
    fn r_map_a_run_from_a_saved_map_drives_to_a_lanes_end_before_a_nearer_middle() {
        // Two lanes cleaned, the third still to clean, the robot above its second tile facing
        // south: stepping down starts the lane in its middle (1 action), its west end is 4
        // actions away.
        let goal = |known: bool| {
            let mut cleaner = Cleaner::new(5, 3).unwrap();
            for y in 0..2 {
                for x in 0..5 {
                    cleaner.map.set(Pos::new(x, y), Tile::Cleaned);
                }
            }
            cleaner.pose = Pose::new(1, 1, Heading::South);
            cleaner.known = known;
            cleaner.nearest_to_clean(&[]).map(|(pos, _)| pos)
        };
        // A first run counts the middle 2 actions further, so 3 against 4: lanes may still turn
        // out shorter than they look.
        assert_eq!(goal(false), Some(Pos::new(1, 2)));
        // From a saved map it counts the middle 5 further: the lane's ends are known.
        assert_eq!(goal(true), Some(Pos::new(0, 2)));
    }

    const ROOM: &str =
        "..........\n.##...#...\n.##...#.#.\n......#.#.\n..#.......\n..#..##...\n..........\n";

    #[test]
    fn a_recheck_round_is_priced_by_driving_it_on_the_map() {
        let rechecking = |out: &[Output]| {
            out.iter().any(|o| {
                matches!(
                    o,
                    Output::Tile {
                        tile: Tile::Rechecking,
                        ..
                    }
                )
            })
        };
        // The rules alone, as in a trial: a cleaner that weighs its round by trials does better.
        let mut rules = Cleaner::new(10, 7).unwrap();
        rules.trial = true;
        trial_is_exact(ROOM, rules, None, rechecking);
    }

    #[test]
    fn a_run_from_a_saved_map_is_priced_by_driving_it_on_the_map() {
        let room = Room::parse(ROOM).unwrap();
        let limit = sweep::action_limit(room.width(), room.height());
        let first = sim::run(&room, None, limit, |c, i| c.handle(i)).unwrap();
        // A cleaner that follows its rules alone, as its trials do: one that looks ahead
        // itself does better than the trial of its rules (see below).
        let mut rules = Cleaner::new(10, 7).unwrap();
        rules.trial = true;
        trial_is_exact(ROOM, rules, first.saved, |_| true);
    }

    #[test]
    fn short_path_visits_each_node_once_in_a_short_order() {
        // Nodes on a line, at these places; the path runs from node 0 to node 5.
        let place: [i64; 6] = [0, 3, 1, 4, 2, 5];
        let n = place.len();
        let d: Vec<u32> = (0..n * n)
            .map(|k| (place[k / n] - place[k % n]).unsigned_abs() as u32)
            .collect();
        assert_eq!(short_path(&d, n), vec![2, 4, 1, 3]);
        assert!(short_path(&d[..4], 2).is_empty());
    }
}
