//! What a collision means, by what the robot was doing: a tile ahead blocked, the wall that
//! fixes the estimate, a moving obstacle to give way to, or something in the way of a
//! correction.

use super::{
    Driver, Output, Running, Step, FRAME, LONGEST_MOVER_NAME, MAX_GIVE_WAY, MOST_MOVERS,
    TOUCH_QUIET, TOUCH_RECENT,
};
use crate::supervisor::{PoseCorrection, RobotEvent, Unsure};
use shared::{Action, Pose};
use std::time::Duration;
use tracing::{debug, info};

impl Driver {
    /// The robot reported a collision at `now`. Only one during a forward move means the tile
    /// ahead is blocked; any other is a moving obstacle brushing a robot that is not advancing.
    pub(crate) fn collision(&mut self, now: Duration, object: &str, out: &mut Vec<Output>) {
        let wall = object == crate::protocol::FLOOR_BORDER;
        let Some(running) = self.running else {
            self.learn_mover(object, wall);
            return self.brushed(now, object, wall, "standing still");
        };
        if self.is_turning() {
            // A turn does not move the robot's centre: as standing still.
            self.learn_mover(object, wall);
        }
        let forward = match running.step {
            Step::Nudge => return self.nudge_stopped(running, out),
            Step::GiveWay { since } => {
                return self.still_touched(now, object, running, since, wall, out)
            }
            Step::Action => running.action == Action::Forward,
            Step::Recentre { distance } => distance > 0.0,
            Step::Touch { .. } | Step::Behind { .. } => true,
        };
        if !forward {
            return self.brushed(now, object, wall, "not moving forward");
        }
        let elapsed = now.saturating_sub(running.started);
        let at_once = elapsed <= 2 * FRAME + self.timing.latency;
        let touched = self
            .touched_at
            .is_some_and(|t| t + TOUCH_RECENT >= running.started);
        if at_once && (touched || self.is_mover(object)) && !wall && running.step == Step::Action {
            return self.give_way(now, object, running);
        }
        // A collision heard within two frames and the latency of sending the command is one
        // the robot met at once, before moving: the usual bump into a tile-sized obstacle next
        // to it. Backing up then would only push it off the grid. Otherwise the move began at
        // the robot's first frame after the command came, half a frame late on average: take
        // that off with the latency.
        let moved = if at_once {
            Duration::ZERO
        } else {
            elapsed.saturating_sub(self.timing.latency + FRAME / 2)
        };
        self.running = None;
        let Some(pose) = self.tracker.as_ref().and_then(|t| t.pose) else {
            info!(object, ?moved, "forward move blocked");
            self.blocked_after = Some(moved.min(self.timing.tile));
            self.finish(RobotEvent::Blocked { wall }, out);
            return;
        };
        let stop = Stop {
            running,
            wall,
            moved,
            pose,
        };
        let correction = if wall {
            self.wall_fix(&stop, out)
        } else {
            None
        };
        if running.step == Step::Action {
            self.forward_blocked(now, object, &stop, correction, out);
        } else {
            self.correction_stopped(now, object, &stop, correction, out);
        }
    }

    /// A collision that blocks nothing the robot is doing: remembered, when not the wall, as a
    /// moving obstacle that was touching it.
    fn brushed(&mut self, now: Duration, object: &str, wall: bool, why: &'static str) {
        if !wall {
            self.touched_at = Some(now);
        }
        debug!(object, why, "collision ignored");
    }

    /// Remembers `object` as one that moves: it touched the robot while its centre stood
    /// still, which nothing fixed can do.
    fn learn_mover(&mut self, object: &str, wall: bool) {
        if wall
            || object.len() > LONGEST_MOVER_NAME
            || self.movers.len() >= MOST_MOVERS
            || self.is_mover(object)
        {
            return;
        }
        info!(
            object,
            "a moving obstacle: it touched the robot standing still"
        );
        self.movers.push(object.to_owned());
    }

    fn is_mover(&self, object: &str) -> bool {
        self.movers.iter().any(|m| m == object)
    }

    /// A measuring nudge met something: forward, that is its answer.
    fn nudge_stopped(&mut self, running: Running, out: &mut Vec<Output>) {
        if running.action == Action::Forward {
            self.running = None;
            out.push(Output::Emit(RobotEvent::Nudged { blocked: true }));
        }
    }

    /// A moving obstacle touched the robot just as it set off, or one known to move blocked it
    /// at once: it waits for the obstacle to go rather than take it for the tile ahead.
    fn give_way(&mut self, now: Duration, object: &str, running: Running) {
        info!(
            object,
            "a moving obstacle is touching the robot: waiting for it to go"
        );
        self.touched_at = Some(now);
        self.running = Some(Running {
            step: Step::GiveWay { since: now },
            started: now,
            done_at: now + TOUCH_QUIET,
            ..running
        });
    }

    /// The robot giving way was touched again: it waits on, up to [`MAX_GIVE_WAY`], then
    /// counts the move as blocked.
    fn still_touched(
        &mut self,
        now: Duration,
        object: &str,
        running: Running,
        since: Duration,
        wall: bool,
        out: &mut Vec<Output>,
    ) {
        if now.saturating_sub(since) < MAX_GIVE_WAY {
            self.touched_at = Some(now);
            self.running = Some(Running {
                done_at: now + TOUCH_QUIET,
                ..running
            });
            return;
        }
        info!(
            object,
            "a moving obstacle keeps touching the robot: blocked"
        );
        self.running = None;
        self.blocked_after = Some(Duration::ZERO);
        if self.tracked().is_some() {
            self.emit_estimate(None, out);
        }
        self.finish(RobotEvent::Blocked { wall }, out);
    }

    /// How far the robot got by the timing alone, in floor units, and the uncertainty of a
    /// frame and the relay's jitter on it.
    fn got(&self, moved: Duration) -> (f64, f64) {
        let step = self.distance(FRAME);
        let Some(tracker) = &self.tracker else {
            return (0.0, step);
        };
        let speed = self.speed(tracker);
        let jitter = speed * tracker.locale.latency_jitter.as_secs_f64() * 1000.0 + step;
        (speed * moved.as_secs_f64() * 1000.0, jitter)
    }

    /// A wall stopped the robot: the estimate takes the wall (and learns the speed from the
    /// span since the last wall), and a far-off fix casts doubt on the tiles behind.
    fn wall_fix(&mut self, stop: &Stop, out: &mut Vec<Output>) -> Option<PoseCorrection> {
        let step = self.distance(FRAME);
        let (got, jitter) = self.got(stop.moved);
        let behind = matches!(stop.running.step, Step::Behind { .. });
        let tracker = self.tracker.as_mut()?;
        // What the wall corrects is where the timing alone would have put the robot.
        tracker
            .estimate
            .moved(if behind { -got } else { got }, jitter);
        let factor = tracker.estimate.speed_factor();
        let c = if behind {
            tracker.estimate.at_wall_behind(step)
        } else {
            tracker.estimate.at_wall(step)
        };
        let learned = tracker.estimate.speed_factor();
        if (learned - factor).abs() > 0.002 {
            debug!(factor = learned, "speed learned from a wall stop");
        }
        let speed = c.speed_measured.then_some((factor, learned));
        self.fixed_at_speed(c.axis, c.drift, speed, out);
        Some(PoseCorrection {
            by: c.by,
            axis: c.axis,
            cause: "wall",
        })
    }

    /// The action's own forward move was stopped: by the wall, which is never an obstacle on a
    /// tile (arrived, then recentred), or by something on the tile ahead (blocked).
    fn forward_blocked(
        &mut self,
        now: Duration,
        object: &str,
        stop: &Stop,
        correction: Option<PoseCorrection>,
        out: &mut Vec<Output>,
    ) {
        let (got, jitter) = self.got(stop.moved);
        let Stop { wall, pose, .. } = *stop;
        let Some(tracker) = self.tracker.as_mut() else {
            return;
        };
        let geometry = tracker.locale.geometry.clone();
        let tiles = geometry.tiles;
        let ahead = pose.pos.step(pose.heading, tiles.0, tiles.1);
        if wall && ahead.is_some() {
            // It overshot onto the tile ahead, or (believed short of it) was further on than
            // believed: the wall, which stands beyond the room's last tiles, put the estimate
            // right. Arrived, and the follow-up brings the robot back to the tile's centre.
            if ahead.is_some_and(|b| geometry.against_wall(b, pose.heading)) {
                info!("the wall stopped the robot on the tile it was moving onto");
            } else {
                info!("the wall stopped the robot: it was further on than believed");
            }
            tracker.pose = pose.after(Action::Forward, tiles.0, tiles.1).or(Some(pose));
            tracker.visit();
            self.note(correction, out);
            self.follow_up(now, Action::Forward, out);
            return;
        }
        if !wall {
            if let Some(ahead) = ahead {
                tracker.note_since_fix(ahead);
            }
            // The obstacle's edge is unknown; the robot got no further than a tile and a
            // half, less the clearance the obstacle keeps.
            let limit = 1.5 * geometry.tile_along(pose.heading) - tracker.locale.obstacle_clearance;
            tracker.estimate.moved_until_blocked(
                got.clamp(0.0, limit.max(0.0)),
                got.max(0.0),
                jitter,
            );
        }
        info!(object, moved = ?stop.moved, "forward move blocked");
        self.note(correction, out);
        self.emit_estimate(None, out);
        self.finish(RobotEvent::Blocked { wall }, out);
    }

    /// A correction (a recentring, a touch of the wall, a back-up to the wall behind, a move
    /// after giving way) was stopped.
    fn correction_stopped(
        &mut self,
        now: Duration,
        object: &str,
        stop: &Stop,
        correction: Option<PoseCorrection>,
        out: &mut Vec<Output>,
    ) {
        let (got, jitter) = self.got(stop.moved);
        let Stop {
            running,
            wall,
            moved,
            pose,
        } = *stop;
        let behind = matches!(running.step, Step::Behind { .. });
        if !wall {
            if let Some(tracker) = self.tracker.as_mut() {
                // Stopped by something else (a moving obstacle): timed only.
                let got = if behind { -got.max(0.0) } else { got.max(0.0) };
                tracker.estimate.moved_until_blocked(got, got, jitter);
            }
        }
        self.note(correction, out);
        if !wall && matches!(running.step, Step::Touch { .. }) && running.action == Action::Forward
        {
            // A wall was to be touched and something else stopped the robot: it was short of
            // the tile believed, with that something between it and the wall. The move onto
            // the tile was blocked after all: the tile stays unentered, found blocked, and the
            // back-up (by the wall behind, the estimate being unsure) finds out how far short
            // the robot was.
            info!(
                object,
                "touching the wall, the robot met something else: short of its tile"
            );
            if let Some(tracker) = self.tracker.as_mut() {
                let tiles = tracker.locale.geometry.tiles;
                if let Some(back) = pose.pos.step(pose.heading.opposite(), tiles.0, tiles.1) {
                    tracker.unvisit(pose.pos);
                    tracker.note_since_fix(pose.pos);
                    tracker.pose = Some(Pose {
                        pos: back,
                        heading: pose.heading,
                    });
                    self.blocked_after = Some(moved.min(self.timing.tile));
                    self.emit_estimate(None, out);
                    return self.finish(RobotEvent::Blocked { wall: false }, out);
                }
            }
        }
        if !wall && matches!(running.step, Step::Recentre { .. }) {
            // A recentring that something stops would only meet it again: the estimate and
            // the room disagree, and trying again does not correct.
            info!(object, "a recentring was blocked: not tried again");
            self.unsure.get_or_insert(Unsure::CorrectionBlocked);
            self.done(running.action, out);
            return;
        }
        // Back from the wall (or whatever stopped it) to the tile's centre.
        if !self.recentre(now, running.action, out) {
            self.done(running.action, out);
        }
    }
}

/// A tracked move that something stopped.
#[derive(Clone, Copy, Debug)]
struct Stop {
    running: Running,
    /// The room's edge (`floor-border`) stopped it.
    wall: bool,
    /// How long it moved before the stop, by the timing.
    moved: Duration,
    /// The tile pose it was believed on when it started.
    pose: Pose,
}
