//! The robot's actions as a pure state machine: which commands to send, when an action is done,
//! and what a collision means. No I/O and no clock: the link feeds it the time, the requests and
//! the robot's collisions, and carries out what it returns, so every rule here is tested by
//! stepping it.
//!
//! The protocol has no "move finished" message, so an action is done when its time has passed:
//! its duration plus a settling margin, so the next command never lands on a running move or
//! turn (the original drops or bends commands sent during a turn).

use super::config::{RobotConfig, MIN_TURN_MS};
use super::{RobotEvent, RobotRequest};
use crate::protocol::Command;
use shared::Action;
use std::time::Duration;
use tracing::{debug, info, warn};

/// One animation frame of the original at 60 frames per second: a back-up shorter than this
/// would not move the robot at all, so it is not sent.
pub const FRAME: Duration = Duration::from_micros(16_667);

/// The least real time waited after an action, whatever the clock's scale. Network and
/// scheduling delays are real time: at a scale of 50 a 30 ms margin would be 0.6 real
/// milliseconds, less than it takes a command to reach the robot.
pub const MIN_SETTLE_REAL: Duration = Duration::from_millis(10);

/// How long the link's actions take, in simulated time.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Timing {
    /// One tile forward.
    pub tile: Duration,
    /// One 90° turn; never below [`MIN_TURN_MS`].
    pub turn: Duration,
    /// The margin after each action.
    pub settle: Duration,
    /// The round trip of a command and its collision report (see `RobotConfig::latency_ms`).
    pub latency: Duration,
}

impl Timing {
    /// The timing `config` asks for, on a clock running `scale` times real time.
    pub fn new(config: &RobotConfig, scale: f64) -> Self {
        if config.turn_ms < MIN_TURN_MS {
            warn!(
                turn_ms = config.turn_ms,
                "robot.turn_ms below {MIN_TURN_MS}: turns take {MIN_TURN_MS} ms"
            );
        }
        Timing {
            tile: Duration::from_millis(config.tile_ms),
            turn: Duration::from_millis(config.turn_ms.max(MIN_TURN_MS)),
            settle: Duration::from_millis(config.settle_ms).max(MIN_SETTLE_REAL.mul_f64(scale)),
            // Latency is real time: on a faster clock it covers more simulated time.
            latency: Duration::from_millis(config.latency_ms).mul_f64(scale),
        }
    }
}

/// What the driver asks the link to do.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Output {
    /// Write this command to the robot.
    Send(Command),
    /// Tell the application.
    Emit(RobotEvent),
}

/// The action under way.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Running {
    action: Action,
    /// When its command was sent.
    started: Duration,
    /// When it counts as done.
    done_at: Duration,
}

/// The action state machine of one connection. A new connection starts a new one, so an action
/// pending when the link drops is forgotten.
#[derive(Debug)]
pub struct Driver {
    timing: Timing,
    running: Option<Running>,
    /// How long the last forward move had moved when it was blocked, kept for the back-up.
    blocked_after: Option<Duration>,
    /// An alarm asked for during a turn: sent, and the turn cancelled, when the turn is over.
    alarm_after_turn: bool,
}

impl Driver {
    /// An idle driver.
    pub fn new(timing: Timing) -> Self {
        Driver {
            timing,
            running: None,
            blocked_after: None,
            alarm_after_turn: false,
        }
    }

    /// When [`Driver::tick`] must be called next, if an action is under way.
    pub fn deadline(&self) -> Option<Duration> {
        self.running.map(|r| r.done_at)
    }

    /// Whether a turn is under way, when the robot must not be sent anything.
    pub fn is_turning(&self) -> bool {
        self.running
            .is_some_and(|r| matches!(r.action, Action::TurnLeft | Action::TurnRight))
    }

    /// The application asks for something at `now`.
    ///
    /// One action at a time: an action requested while another runs is a bug in the caller; it
    /// is logged and rejected (not queued), since a queued move would start from a pose the
    /// caller has not seen yet.
    pub fn request(&mut self, now: Duration, request: RobotRequest, out: &mut Vec<Output>) {
        let action = match request {
            RobotRequest::Alarm => return self.alarm(out),
            RobotRequest::Act(action) => action,
        };
        if let Some(running) = self.running {
            warn!(
                ?action,
                running = ?running.action,
                "action requested while another runs: rejected"
            );
            return;
        }
        let timing = self.timing;
        let took = match action {
            Action::Forward => {
                out.push(Output::Send(Command::MoveForward(millis(timing.tile))));
                timing.tile
            }
            Action::TurnLeft => {
                out.push(Output::Send(Command::TurnLeft(millis(timing.turn))));
                timing.turn
            }
            Action::TurnRight => {
                out.push(Output::Send(Command::TurnRight(millis(timing.turn))));
                timing.turn
            }
            Action::BackUp => {
                let moved = self.blocked_after.unwrap_or_else(|| {
                    warn!("back-up without a blocked forward move: nothing to back up");
                    Duration::ZERO
                });
                if moved >= FRAME {
                    out.push(Output::Send(Command::MoveBackward(millis(moved))));
                    moved
                } else {
                    debug!(?moved, "back-up shorter than a frame: not sent");
                    Duration::ZERO
                }
            }
        };
        self.blocked_after = None;
        self.running = Some(Running {
            action,
            started: now,
            done_at: now + took + timing.settle,
        });
    }

    /// Stops the robot now and cancels the action under way without reporting it done; during a
    /// turn the alarm waits for the turn's end, as the original breaks on commands mid-turn.
    fn alarm(&mut self, out: &mut Vec<Output>) {
        self.blocked_after = None;
        if self.is_turning() {
            debug!("alarm during a turn: sent when the turn ends");
            self.alarm_after_turn = true;
            return;
        }
        if let Some(running) = self.running.take() {
            info!(action = ?running.action, "action cancelled by an alarm");
        }
        out.push(Output::Send(Command::Alarm));
    }

    /// The robot reported a collision at `now`. Only one during a forward move means the tile
    /// ahead is blocked; any other is a moving obstacle brushing a robot that is not advancing.
    pub fn collision(&mut self, now: Duration, object: &str, out: &mut Vec<Output>) {
        match self.running {
            Some(running) if running.action == Action::Forward => {
                let elapsed = now.saturating_sub(running.started);
                // A collision heard within two frames and the latency of sending the command
                // is one the robot met at once, before moving: the usual bump into a tile-sized
                // obstacle next to it. Backing up then would only push it off the grid.
                // Otherwise the move began at the robot's first frame after the command came,
                // half a frame late on average: take that off with the latency.
                let moved = if elapsed <= 2 * FRAME + self.timing.latency {
                    Duration::ZERO
                } else {
                    elapsed
                        .saturating_sub(self.timing.latency + FRAME / 2)
                        .min(self.timing.tile)
                };
                info!(object, ?moved, "forward move blocked");
                self.running = None;
                self.blocked_after = Some(moved);
                out.push(Output::Emit(RobotEvent::Blocked {
                    wall: object == crate::protocol::FLOOR_BORDER,
                }));
            }
            running => debug!(object, action = ?running.map(|r| r.action), "collision ignored"),
        }
    }

    /// Time has passed: reports the action under way done once its time is up.
    pub fn tick(&mut self, now: Duration, out: &mut Vec<Output>) {
        let Some(running) = self.running else { return };
        if now < running.done_at {
            return;
        }
        self.running = None;
        if std::mem::take(&mut self.alarm_after_turn) {
            out.push(Output::Send(Command::Alarm));
        } else {
            out.push(Output::Emit(RobotEvent::Done(running.action)));
        }
    }
}

/// A duration as the protocol's whole milliseconds.
fn millis(duration: Duration) -> i64 {
    i64::try_from(duration.as_millis()).unwrap_or(i64::MAX)
}

#[cfg(test)]
mod tests {
    use super::*;

    const TIMING: Timing = Timing {
        tile: Duration::from_millis(250),
        turn: Duration::from_millis(300),
        settle: Duration::from_millis(30),
        latency: Duration::ZERO,
    };

    fn ms(n: u64) -> Duration {
        Duration::from_millis(n)
    }

    struct Harness {
        driver: Driver,
    }

    impl Harness {
        fn new() -> Self {
            Harness {
                driver: Driver::new(TIMING),
            }
        }
        fn request(&mut self, at: u64, request: RobotRequest) -> Vec<Output> {
            let mut out = Vec::new();
            self.driver.request(ms(at), request, &mut out);
            out
        }
        fn act(&mut self, at: u64, action: Action) -> Vec<Output> {
            self.request(at, RobotRequest::Act(action))
        }
        fn collision(&mut self, at: u64) -> Vec<Output> {
            let mut out = Vec::new();
            self.driver.collision(ms(at), "table", &mut out);
            out
        }
        fn tick(&mut self, at: u64) -> Vec<Output> {
            let mut out = Vec::new();
            self.driver.tick(ms(at), &mut out);
            out
        }
    }

    fn done(action: Action) -> Vec<Output> {
        vec![Output::Emit(RobotEvent::Done(action))]
    }

    #[test]
    fn the_latency_is_taken_off_a_blocked_move_and_an_immediate_bump_backs_up_nothing() {
        let timing = Timing {
            latency: ms(40),
            ..TIMING
        };
        let mut driver = Driver::new(timing);
        let mut out = Vec::new();
        // Heard 70 ms after sending: within two frames and the latency: it never moved.
        driver.request(ms(0), RobotRequest::Act(Action::Forward), &mut out);
        driver.collision(ms(70), "table", &mut out);
        out.clear();
        driver.request(ms(60), RobotRequest::Act(Action::BackUp), &mut out);
        assert!(out.is_empty(), "no back-up sent: {out:?}");
        driver.tick(ms(60) + timing.settle, &mut out);
        assert_eq!(out, done(Action::BackUp));
        // Heard 198 ms after sending: it had moved for about 150 (less half a frame).
        out.clear();
        driver.request(ms(1000), RobotRequest::Act(Action::Forward), &mut out);
        driver.collision(ms(1199), "cat", &mut out);
        out.clear();
        driver.request(ms(1200), RobotRequest::Act(Action::BackUp), &mut out);
        assert_eq!(out, vec![Output::Send(Command::MoveBackward(150))]);
    }

    #[test]
    fn a_forward_move_is_done_after_a_tile_and_the_settling_time() {
        let mut h = Harness::new();
        assert_eq!(
            h.act(1000, Action::Forward),
            vec![Output::Send(Command::MoveForward(250))]
        );
        assert_eq!(h.driver.deadline(), Some(ms(1280)));
        assert_eq!(h.tick(1279), vec![]);
        assert_eq!(h.tick(1280), done(Action::Forward));
        assert_eq!(h.driver.deadline(), None);
    }

    #[test]
    fn turns_take_the_turn_time_and_block_other_actions() {
        let mut h = Harness::new();
        assert_eq!(
            h.act(0, Action::TurnLeft),
            vec![Output::Send(Command::TurnLeft(300))]
        );
        assert!(h.driver.is_turning());
        assert_eq!(h.act(100, Action::Forward), vec![], "rejected mid-turn");
        assert_eq!(h.tick(330), done(Action::TurnLeft));
        assert_eq!(
            h.act(330, Action::TurnRight),
            vec![Output::Send(Command::TurnRight(300))]
        );
        assert_eq!(h.tick(660), done(Action::TurnRight));
    }

    #[test]
    fn a_turn_is_never_shorter_than_50_ms() {
        let config = RobotConfig {
            turn_ms: 10,
            ..RobotConfig::default()
        };
        let mut driver = Driver::new(Timing::new(&config, 1.0));
        let mut out = Vec::new();
        driver.request(ms(0), RobotRequest::Act(Action::TurnRight), &mut out);
        assert_eq!(out, vec![Output::Send(Command::TurnRight(50))]);
    }

    #[test]
    fn the_settling_time_is_never_under_the_real_minimum() {
        let config = RobotConfig::default();
        assert_eq!(Timing::new(&config, 1.0).settle, ms(30));
        assert_eq!(Timing::new(&config, 50.0).settle, ms(500));
    }

    #[test]
    fn a_collision_during_a_forward_move_blocks_it_and_the_back_up_undoes_it() {
        let mut h = Harness::new();
        h.act(0, Action::Forward);
        assert_eq!(
            h.collision(120),
            vec![Output::Emit(RobotEvent::Blocked { wall: false })]
        );
        assert_eq!(h.driver.deadline(), None, "a blocked move is over");
        assert_eq!(h.tick(1000), vec![], "and never reported done");
        // 120 ms, less half a frame for the first frame's wait.
        assert_eq!(
            h.act(1000, Action::BackUp),
            vec![Output::Send(Command::MoveBackward(111))]
        );
        assert_eq!(h.tick(1140), vec![]);
        assert_eq!(h.tick(1142), done(Action::BackUp));
    }

    #[test]
    fn a_collision_late_in_the_settling_time_still_blocks_and_backs_up_one_tile_at_most() {
        let mut h = Harness::new();
        h.act(0, Action::Forward);
        assert_eq!(
            h.collision(270),
            vec![Output::Emit(RobotEvent::Blocked { wall: false })]
        );
        assert_eq!(
            h.act(300, Action::BackUp),
            vec![Output::Send(Command::MoveBackward(250))]
        );
    }

    #[test]
    fn a_back_up_shorter_than_a_frame_is_not_sent_but_still_done() {
        let mut h = Harness::new();
        h.act(0, Action::Forward);
        h.collision(16);
        assert_eq!(h.act(20, Action::BackUp), vec![]);
        assert_eq!(h.tick(49), vec![]);
        assert_eq!(h.tick(50), done(Action::BackUp));
    }

    #[test]
    fn a_back_up_remembers_only_the_last_blocked_move() {
        let mut h = Harness::new();
        h.act(0, Action::Forward);
        h.collision(100);
        h.act(100, Action::TurnLeft);
        h.tick(430);
        assert_eq!(h.act(430, Action::BackUp), vec![], "nothing left to undo");
        assert_eq!(h.tick(460), done(Action::BackUp));
    }

    #[test]
    fn collisions_outside_a_forward_move_are_ignored() {
        let mut h = Harness::new();
        assert_eq!(h.collision(0), vec![], "standing still");
        h.act(0, Action::TurnRight);
        assert_eq!(h.collision(100), vec![], "turning");
        assert_eq!(h.tick(330), done(Action::TurnRight));
        h.act(330, Action::Forward);
        h.collision(400);
        h.act(400, Action::BackUp);
        assert_eq!(h.collision(420), vec![], "backing up");
        assert_eq!(h.tick(500), done(Action::BackUp));
    }

    #[test]
    fn an_alarm_stops_at_once_and_cancels_the_action() {
        let mut h = Harness::new();
        h.act(0, Action::Forward);
        assert_eq!(
            h.request(100, RobotRequest::Alarm),
            vec![Output::Send(Command::Alarm)]
        );
        assert_eq!(h.tick(1000), vec![], "never reported done");
        assert_eq!(
            h.request(1000, RobotRequest::Alarm),
            vec![Output::Send(Command::Alarm)],
            "idle: sent too"
        );
    }

    #[test]
    fn an_alarm_during_a_turn_waits_for_its_end_and_cancels_it() {
        let mut h = Harness::new();
        h.act(0, Action::TurnLeft);
        assert_eq!(h.request(100, RobotRequest::Alarm), vec![]);
        assert_eq!(h.tick(329), vec![]);
        assert_eq!(h.tick(330), vec![Output::Send(Command::Alarm)]);
        assert_eq!(h.driver.deadline(), None);
        assert_eq!(
            h.act(330, Action::Forward),
            vec![Output::Send(Command::MoveForward(250))],
            "the next action is accepted"
        );
    }

    #[test]
    fn an_action_requested_while_another_runs_is_rejected() {
        let mut h = Harness::new();
        h.act(0, Action::Forward);
        assert_eq!(h.act(10, Action::TurnLeft), vec![]);
        assert_eq!(
            h.tick(280),
            done(Action::Forward),
            "the first one is unharmed"
        );
    }
}
