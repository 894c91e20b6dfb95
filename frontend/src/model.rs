//! The console's copy of the gateway's state, and the rules that keep it current.
//!
//! Pure: the WebSocket and the timers live in the UI, which feeds what they report into
//! [`Live::receive`] and acts on the [`Effect`] it returns. Tested natively.

use shared::api::{ErrorCode, FleetRobot, ServerMessage};
use shared::state::{EndReason, Phase, Run, State};
use shared::Backoff;
use std::time::Duration;

/// The state as far as the console knows it, and how it hears of changes.
#[derive(Clone, Debug, PartialEq)]
pub struct Live {
    /// `None` until the first snapshot; updates change it in place.
    pub state: Option<State>,
    /// The sequence number of the last update applied.
    pub seq: u64,
    pub link: Link,
    /// The waits between reconnection attempts: 0.5 s doubling to 15 s, jittered.
    pub backoff: Backoff,
    /// The gateway's clock as of the last message that told it, and the console's clock then
    /// (both ms), so elapsed time runs on between updates.
    pub gateway_ms: Option<(u64, f64)>,
    /// How many events the gateway keeps (its `events_kept`), so the console keeps as many;
    /// `None` until its configuration has been read, and then nothing is dropped.
    pub events_kept: Option<usize>,
    /// A fleet's site, when the console is a fleet's: its robots instead of one state.
    pub site: Option<Site>,
}

/// A fleet's robots as the console knows them.
#[derive(Clone, Debug, PartialEq)]
pub struct Site {
    pub name: String,
    /// The sequence number of the last change applied.
    pub seq: u64,
    /// A card per robot, by name.
    pub robots: Vec<FleetRobot>,
}

impl Default for Live {
    fn default() -> Self {
        Live {
            state: None,
            seq: 0,
            link: Link::default(),
            backoff: Backoff::new(Duration::from_millis(500), Duration::from_secs(15)),
            gateway_ms: None,
            events_kept: None,
            site: None,
        }
    }
}

/// The WebSocket as the console sees it.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub enum Link {
    #[default]
    Connecting,
    Live,
    /// Down; the next attempt is due at this console time (ms).
    Down {
        retry_at_ms: f64,
    },
}

/// What the UI must do after a message.
#[derive(Clone, Debug, PartialEq)]
pub enum Effect {
    Nothing,
    /// The state changed: draw it again.
    Redraw,
    /// An update was missed: drop the socket and connect again for a fresh snapshot.
    Resync,
    /// The gateway refused the token: back to the login screen with this sentence.
    LogIn(String),
}

impl Live {
    /// A message from the gateway, received at console time `now_ms`.
    pub fn receive(&mut self, message: ServerMessage, now_ms: f64) -> Effect {
        match message {
            ServerMessage::Snapshot { seq, state } => {
                self.link = Link::Live;
                self.backoff.reset();
                self.seq = seq;
                self.note_gateway_time(latest_stamp(&state), now_ms);
                self.state = Some(*state);
                Effect::Redraw
            }
            ServerMessage::Update { seq, update } => {
                let Some(state) = self.state.as_mut() else {
                    return Effect::Resync;
                };
                if seq <= self.seq {
                    return Effect::Nothing;
                }
                if seq != self.seq + 1 {
                    return Effect::Resync;
                }
                self.seq = seq;
                state.apply(&update, self.events_kept.unwrap_or(usize::MAX));
                let latest = latest_stamp(state);
                self.note_gateway_time(latest, now_ms);
                Effect::Redraw
            }
            ServerMessage::Fleet { seq, site, robots } => {
                self.link = Link::Live;
                self.backoff.reset();
                self.site = Some(Site {
                    name: site,
                    seq,
                    robots,
                });
                Effect::Redraw
            }
            ServerMessage::Robots { seq, changes } => {
                let Some(site) = self.site.as_mut() else {
                    return Effect::Resync;
                };
                if seq <= site.seq {
                    return Effect::Nothing;
                }
                if seq != site.seq + 1 {
                    return Effect::Resync;
                }
                site.seq = seq;
                for change in changes {
                    let at = site.robots.partition_point(|r| r.robot < change.robot);
                    let known = site.robots.get(at).filter(|r| r.robot == change.robot);
                    // A change that makes no card: start again from a whole overview.
                    let Ok(card) = change.apply(known) else {
                        return Effect::Resync;
                    };
                    if known.is_some() {
                        site.robots[at] = card;
                    } else {
                        site.robots.insert(at, card);
                    }
                }
                Effect::Redraw
            }
            ServerMessage::Pong { .. } => Effect::Nothing,
            // The gateway closes the socket after either: a refused token means logging in
            // again; anything else (it is shutting down) means connecting again.
            ServerMessage::Error { error, message } => match error {
                ErrorCode::Unauthorized => Effect::LogIn(message),
                _ => Effect::Resync,
            },
        }
    }

    /// The gateway's `events_kept`: from now on the log keeps that many, the newest.
    pub fn keep_events(&mut self, kept: usize) {
        self.events_kept = Some(kept);
        if let Some(state) = self.state.as_mut() {
            let extra = state.events.len().saturating_sub(kept);
            state.events.drain(..extra);
        }
    }

    /// The socket opened; the snapshot is on its way.
    pub fn opened(&mut self) {
        self.link = Link::Connecting;
    }

    /// The socket closed or failed at `now_ms`; `jitter` in `0..1` spreads reconnecting
    /// consoles apart. Returns the delay before the next attempt.
    pub fn closed(&mut self, now_ms: f64, jitter: f64) -> f64 {
        let delay = self.backoff.next_wait(jitter).as_secs_f64() * 1000.0;
        self.link = Link::Down {
            retry_at_ms: now_ms + delay,
        };
        delay
    }

    /// Keeps the latest gateway time seen, with when the console saw it.
    fn note_gateway_time(&mut self, latest: Option<u64>, now_ms: f64) {
        if let Some(at) = latest {
            if self.gateway_ms.is_none_or(|(known, _)| at > known) {
                self.gateway_ms = Some((at, now_ms));
            }
        }
    }

    /// The gateway's clock now, estimated from the last stamp and `time_scale`.
    pub fn gateway_now(&self, now_ms: f64, time_scale: f64) -> Option<u64> {
        let (at, seen) = self.gateway_ms?;
        let since = ((now_ms - seen).max(0.0) * time_scale.max(0.0)) as u64;
        Some(at.saturating_add(since))
    }
}

/// The latest gateway time a state carries: events and run start and end are stamped.
fn latest_stamp(state: &State) -> Option<u64> {
    state
        .events
        .last()
        .map(|e| e.at_ms)
        .into_iter()
        .chain(state.run.started_at_ms)
        .chain(state.run.ended_at_ms)
        .max()
}

/// How long the run has gone on, or went on, in gateway ms.
pub fn elapsed_ms(run: &Run, gateway_now: Option<u64>) -> Option<u64> {
    let start = run.started_at_ms?;
    let end = match run.phase {
        Phase::Cleaning => gateway_now?.max(start),
        _ => run.ended_at_ms?,
    };
    Some(end.saturating_sub(start))
}

/// `m:ss`, or `h:mm:ss` past an hour.
pub fn clock(ms: u64) -> String {
    let s = ms / 1000;
    let (h, m, s) = (s / 3600, (s / 60) % 60, s % 60);
    if h > 0 {
        format!("{h}:{m:02}:{s:02}")
    } else {
        format!("{m}:{s:02}")
    }
}

/// One line that says what the run is doing, or how it ended and why.
pub fn run_summary(run: &Run) -> String {
    match run.phase {
        Phase::Idle => "Ready: no run yet".into(),
        Phase::Cleaning => match &run.started_by {
            Some(by) => format!("Cleaning (started by {by})"),
            None => "Cleaning".into(),
        },
        Phase::Ended => match &run.reason {
            Some(reason) => format!("Ended: {}", reason),
            None => "Ended".into(),
        },
    }
}

/// Whether the way the run ended is good news, for its colour.
pub fn ended_well(run: &Run) -> bool {
    matches!(run.reason, Some(EndReason::Completed))
}

#[cfg(test)]
mod tests {
    use shared::api::CardChange;

    fn card(robot: &str, cleaned: usize) -> FleetRobot {
        FleetRobot {
            robot: robot.into(),
            online: true,
            seen_ms: 0,
            phase: Some(Phase::Idle),
            reason: None,
            cleaned,
            reachable: 64,
            tiles: 64,
            temperature: Some(21.0),
            lamp_on: false,
            refusals: Vec::new(),
            started_at_ms: None,
            ended_at_ms: None,
            map: None,
            pose: None,
        }
    }

    #[test]
    fn a_fleets_overview_then_its_changes_in_order_and_a_gap_resyncs() {
        let mut live = Live::default();
        let first = ServerMessage::Fleet {
            seq: 4,
            site: "home".into(),
            robots: vec![card("hall", 0), card("kitchen", 0)],
        };
        assert_eq!(live.receive(first, 0.0), Effect::Redraw);
        assert_eq!(live.link, Link::Live);
        let kitchen = card("kitchen", 0);
        let change = ServerMessage::Robots {
            seq: 5,
            changes: vec![
                CardChange::between(Some(&kitchen), &card("kitchen", 3)),
                CardChange::between(None, &card("attic", 0)),
            ],
        };
        assert_eq!(live.receive(change.clone(), 0.0), Effect::Redraw);
        let site = live.site.clone().unwrap();
        let names: Vec<&str> = site.robots.iter().map(|r| r.robot.as_str()).collect();
        assert_eq!(names, ["attic", "hall", "kitchen"], "kept in name order");
        assert_eq!(site.robots[2], card("kitchen", 3));
        assert_eq!(site.robots[0], card("attic", 0));
        assert_eq!(live.receive(change, 0.0), Effect::Nothing, "seen already");
        let gap = ServerMessage::Robots {
            seq: 7,
            changes: vec![CardChange::between(None, &card("hall", 9))],
        };
        assert_eq!(live.receive(gap, 0.0), Effect::Resync);
        // A change that makes no card (a robot not known, and only part of a card).
        let partial = ServerMessage::Robots {
            seq: 6,
            changes: vec![CardChange::between(Some(&kitchen), &card("cellar", 1))],
        };
        assert_eq!(live.receive(partial, 0.0), Effect::Resync);
        assert_eq!(
            Live::default().receive(
                ServerMessage::Robots {
                    seq: 1,
                    changes: Vec::new()
                },
                0.0
            ),
            Effect::Resync,
            "changes before any overview"
        );
    }

    use super::*;
    use shared::state::{Settings, Update};
    use shared::{Pos, Tile, TileMap};

    fn state() -> State {
        let settings = Settings {
            width: 4,
            height: 3,
            max_temperature: 25.0,
            window_start: shared::time::TimeOfDay::hm(9, 0),
            window_end: shared::time::TimeOfDay::hm(11, 0),
            sonar_distance: 5,
            lamp_period_ms: 1000,
            start_sonar: "sonar1".to_owned(),
            virtual_clock: true,
            virtual_thermometer: true,
        };
        State::idle(TileMap::new(4, 3).expect("size"), settings)
    }

    fn snapshot(seq: u64) -> ServerMessage {
        ServerMessage::Snapshot {
            seq,
            state: Box::new(state()),
        }
    }

    fn tile(seq: u64, x: u16) -> ServerMessage {
        ServerMessage::Update {
            seq,
            update: Update::Tile {
                pos: Pos::new(x, 0),
                tile: Tile::Cleaned,
            },
        }
    }

    #[test]
    fn a_snapshot_then_updates_in_order_keep_the_copy_current() {
        let mut live = Live::default();
        assert_eq!(live.receive(snapshot(10), 0.0), Effect::Redraw);
        assert_eq!(live.link, Link::Live);
        assert_eq!(live.receive(tile(11, 1), 1.0), Effect::Redraw);
        assert_eq!(live.receive(tile(12, 2), 2.0), Effect::Redraw);
        let map = &live.state.as_ref().expect("state").map;
        assert_eq!(map.get(Pos::new(1, 0)), Some(Tile::Cleaned));
        assert_eq!(map.get(Pos::new(2, 0)), Some(Tile::Cleaned));
        assert_eq!(live.seq, 12);
    }

    #[test]
    fn old_updates_are_ignored_and_a_gap_asks_for_a_resync() {
        let mut live = Live::default();
        assert_eq!(
            live.receive(tile(3, 1), 0.0),
            Effect::Resync,
            "no snapshot yet"
        );
        live.receive(snapshot(10), 0.0);
        assert_eq!(live.receive(tile(9, 1), 0.0), Effect::Nothing);
        assert_eq!(live.receive(tile(10, 1), 0.0), Effect::Nothing);
        let before = live.clone();
        assert_eq!(live.receive(tile(12, 1), 0.0), Effect::Resync);
        assert_eq!(live, before, "a gapped update changes nothing");
        // The resync's snapshot replaces everything.
        assert_eq!(live.receive(snapshot(40), 0.0), Effect::Redraw);
        assert_eq!(live.seq, 40);
    }

    #[test]
    fn a_refused_token_brings_the_login_back() {
        let mut live = Live::default();
        let effect = live.receive(
            ServerMessage::Error {
                error: ErrorCode::Unauthorized,
                message: "the token has expired".into(),
            },
            0.0,
        );
        assert_eq!(effect, Effect::LogIn("the token has expired".into()));
        let shutting_down = ServerMessage::Error {
            error: ErrorCode::Unavailable,
            message: "the gateway is shutting down".into(),
        };
        assert_eq!(live.receive(shutting_down, 0.0), Effect::Resync);
    }

    fn event(seq: u64, at_ms: u64) -> ServerMessage {
        ServerMessage::Update {
            seq,
            update: Update::Event {
                entry: shared::state::LogEntry {
                    at_ms,
                    wall_ms: 0,
                    level: shared::state::Level::Info,
                    text: format!("event {at_ms}"),
                },
            },
        }
    }

    #[test]
    fn the_log_keeps_as_many_events_as_the_gateway() {
        let mut live = Live::default();
        live.receive(snapshot(0), 0.0);
        for seq in 1..=5 {
            live.receive(event(seq, seq), 0.0);
        }
        // Before the gateway's configuration is known, nothing is dropped.
        let events = |live: &Live| live.state.as_ref().map_or(0, |s| s.events.len());
        assert_eq!(events(&live), 5);
        live.keep_events(3);
        assert_eq!(events(&live), 3);
        for seq in 6..=9 {
            live.receive(event(seq, seq), 0.0);
        }
        let state = live.state.as_ref().expect("state");
        let kept: Vec<u64> = state.events.iter().map(|e| e.at_ms).collect();
        assert_eq!(kept, [7, 8, 9], "the newest, oldest first");
    }

    #[test]
    fn reconnecting_backs_off_and_resets_on_a_snapshot() {
        let mut live = Live::default();
        let delays: Vec<f64> = (0..8).map(|_| live.closed(0.0, 1.0)).collect();
        assert_eq!(delays[..4], [500.0, 1000.0, 2000.0, 4000.0]);
        assert!(delays.iter().all(|d| *d <= 15_000.0));
        assert_eq!(delays[7], 15_000.0);
        assert_eq!(
            live.link,
            Link::Down {
                retry_at_ms: 15_000.0
            }
        );
        assert_eq!(
            Live::default().closed(0.0, 0.0),
            250.0,
            "jitter halves at most"
        );
        live.receive(snapshot(1), 0.0);
        assert_eq!(live.backoff.attempts(), 0);
        assert_eq!(live.closed(0.0, 1.0), 500.0);
    }

    #[test]
    fn elapsed_time_runs_on_between_updates_at_the_time_scale() {
        let mut live = Live::default();
        let mut s = state();
        s.run.phase = Phase::Cleaning;
        s.run.started_at_ms = Some(60_000);
        live.receive(
            ServerMessage::Snapshot {
                seq: 1,
                state: Box::new(s),
            },
            1_000.0,
        );
        // Two real seconds at four times real time.
        let now = live.gateway_now(3_000.0, 4.0);
        assert_eq!(now, Some(68_000));
        let run = &live.state.as_ref().expect("state").run;
        assert_eq!(elapsed_ms(run, now), Some(8_000));
        assert_eq!(clock(8_000), "0:08");
        assert_eq!(clock(3_725_000), "1:02:05");
        let mut ended = run.clone();
        ended.phase = Phase::Ended;
        ended.ended_at_ms = Some(90_500);
        ended.reason = Some(EndReason::Stopped { by: "ada".into() });
        assert_eq!(elapsed_ms(&ended, now), Some(30_500));
        assert_eq!(run_summary(&ended), "Ended: stopped by ada");
        assert!(!ended_well(&ended));
    }
}
