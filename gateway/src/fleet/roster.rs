//! The robots of a site as the fleet knows them, from what their gateways publish. Pure: it is
//! given each message with the time it came, and says what changed.
//!
//! Anyone who may publish on the broker can write these topics, so nothing here is trusted
//! further than it is checked: names must be single topic levels, states must parse, and the
//! roster holds at most [`MAX_ROBOTS`] robots (a flood of made-up names is dropped, not kept).
//! What a robot publishes is shown, never obeyed: commands go the other way, signed.

use crate::site::SignedAnswer;
use shared::api::FleetRobot;
use shared::state::State;
use std::collections::BTreeMap;

/// The most robots one site may have; more are ignored (and logged) rather than kept.
pub(crate) const MAX_ROBOTS: usize = 1_000;

/// One message from a robot's subtree `ddr/<site>/<robot>/...`.
#[derive(Debug, Clone, PartialEq)]
pub(crate) enum SiteMessage {
    Presence {
        robot: String,
        online: bool,
    },
    State {
        robot: String,
        state: Box<State>,
    },
    /// Still to be checked against the site's key.
    Answer {
        robot: String,
        answer: SignedAnswer,
    },
}

/// Why a message on the site's topics was not taken.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub(crate) enum Ignored {
    #[error("not a robot's topic: {0}")]
    Topic(String),
    #[error("robot {0}: a presence other than online or offline")]
    Presence(String),
    #[error("robot {robot}: not a state: {why}")]
    State { robot: String, why: String },
    #[error("robot {robot}: not an answer: {why}")]
    Answer { robot: String, why: String },
}

/// Reads a message on `topic` of the site `site`.
pub(crate) fn parse(site: &str, topic: &str, payload: &[u8]) -> Result<SiteMessage, Ignored> {
    let bad_topic = || Ignored::Topic(topic.chars().take(200).collect());
    let rest = topic
        .strip_prefix("ddr/")
        .and_then(|t| t.strip_prefix(site))
        .and_then(|t| t.strip_prefix('/'))
        .ok_or_else(bad_topic)?;
    let (robot, leaf) = rest.split_once('/').ok_or_else(bad_topic)?;
    if !crate::site::config::is_topic_name(robot) {
        return Err(bad_topic());
    }
    let robot = robot.to_owned();
    match leaf {
        "presence" => match payload {
            b"online" => Ok(SiteMessage::Presence {
                robot,
                online: true,
            }),
            b"offline" => Ok(SiteMessage::Presence {
                robot,
                online: false,
            }),
            _ => Err(Ignored::Presence(robot)),
        },
        "state" => match serde_json::from_slice::<State>(payload) {
            Ok(state) => Ok(SiteMessage::State {
                robot,
                state: Box::new(state),
            }),
            Err(e) => Err(Ignored::State {
                robot,
                why: e.to_string(),
            }),
        },
        "answer" => match serde_json::from_slice::<SignedAnswer>(payload) {
            Ok(answer) => Ok(SiteMessage::Answer { robot, answer }),
            Err(e) => Err(Ignored::Answer {
                robot,
                why: e.to_string(),
            }),
        },
        _ => Err(bad_topic()),
    }
}

#[derive(Debug, Clone, Default, PartialEq)]
struct Entry {
    online: bool,
    state: Option<State>,
    /// Fleet wall-clock time of the last message from the robot.
    seen_ms: u64,
    /// Counts the states taken, so a live view of the robot knows when there is a new one.
    version: u64,
}

/// Every robot heard of on the site.
#[derive(Debug, Clone, Default, PartialEq)]
pub(crate) struct Roster {
    robots: BTreeMap<String, Entry>,
}

/// What applying a message did.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) enum Applied {
    /// The robot's card changed.
    Changed,
    /// A robot past [`MAX_ROBOTS`]: dropped.
    Full,
    /// An answer, for whoever waits for it; the roster is unchanged.
    Answer,
}

impl Roster {
    /// Takes `message`, heard at `now_ms`.
    pub(crate) fn apply(&mut self, message: &SiteMessage, now_ms: u64) -> Applied {
        let robot = match message {
            SiteMessage::Answer { .. } => return Applied::Answer,
            SiteMessage::Presence { robot, .. } | SiteMessage::State { robot, .. } => robot,
        };
        if !self.robots.contains_key(robot) && self.robots.len() >= MAX_ROBOTS {
            return Applied::Full;
        }
        let entry = self.robots.entry(robot.clone()).or_default();
        entry.seen_ms = now_ms;
        match message {
            SiteMessage::Presence { online, .. } => entry.online = *online,
            SiteMessage::State { state, .. } => {
                entry.state = Some((**state).clone());
                entry.version += 1;
            }
            SiteMessage::Answer { .. } => {}
        }
        Applied::Changed
    }

    /// Whether `robot` is on the site (heard of at all).
    pub(crate) fn knows(&self, robot: &str) -> bool {
        self.robots.contains_key(robot)
    }

    /// Whether `robot` said it is online and has not said otherwise (or left a last will).
    pub(crate) fn is_online(&self, robot: &str) -> bool {
        self.robots.get(robot).is_some_and(|e| e.online)
    }

    /// One card per robot, by name.
    pub(crate) fn cards(&self) -> Vec<FleetRobot> {
        self.robots
            .iter()
            .map(|(name, entry)| card(name, entry))
            .collect()
    }

    /// The card of `robot`, with its whole state.
    pub(crate) fn robot(&self, robot: &str) -> Option<(FleetRobot, Option<State>)> {
        let entry = self.robots.get(robot)?;
        Some((card(robot, entry), entry.state.clone()))
    }

    /// The last state of `robot` and how many it has published before it (counting from 1),
    /// `None` until its first.
    pub(crate) fn state_of(&self, robot: &str) -> Option<(u64, &State)> {
        let entry = self.robots.get(robot)?;
        entry.state.as_ref().map(|state| (entry.version, state))
    }
}

fn card(name: &str, entry: &Entry) -> FleetRobot {
    let state = entry.state.as_ref();
    let (cleaned, reachable) = state.map_or((0, 0), State::progress);
    FleetRobot {
        robot: name.to_owned(),
        online: entry.online,
        seen_ms: entry.seen_ms,
        phase: state.map(|s| s.run.phase),
        reason: state.and_then(|s| s.run.reason.clone()),
        cleaned,
        reachable,
        tiles: state.map_or(0, |s| s.map.len()),
        temperature: state.and_then(|s| s.conditions.temperature),
        lamp_on: state.is_some_and(|s| s.lamp_on),
        refusals: state.map_or_else(Vec::new, |s| s.conditions.refusals(&s.settings)),
        started_at_ms: state.and_then(|s| s.run.started_at_ms),
        ended_at_ms: state.and_then(|s| s.run.ended_at_ms),
        map: state.map(|s| s.map.clone()),
        pose: state.map(|s| s.pose),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn state_json() -> Vec<u8> {
        let settings = shared::state::Settings {
            width: 3,
            height: 2,
            max_temperature: 25.0,
            window_start: shared::time::TimeOfDay::from_seconds(0).expect("midnight"),
            window_end: shared::time::TimeOfDay::from_seconds(86_399).expect("a second to"),
            sonar_distance: 0,
            lamp_period_ms: 500,
            start_sonar: "sonar1".into(),
            virtual_clock: true,
            virtual_thermometer: true,
        };
        let map = shared::TileMap::new(3, 2).expect("a 3×2 map");
        serde_json::to_vec(&State::idle(map, settings)).expect("encodes")
    }

    #[test]
    fn fleet_reads_presence_state_and_answers_of_its_site_only() {
        assert_eq!(
            parse("home", "ddr/home/kitchen/presence", b"online"),
            Ok(SiteMessage::Presence {
                robot: "kitchen".into(),
                online: true
            })
        );
        assert!(matches!(
            parse("home", "ddr/home/kitchen/state", &state_json()),
            Ok(SiteMessage::State { .. })
        ));
        for topic in [
            "ddr/office/kitchen/presence",
            "ddr/home/presence",
            "ddr/home/kit chen/presence",
            "ddr/home/kitchen/command",
            "ddr/homeX/kitchen/presence",
        ] {
            assert!(
                matches!(parse("home", topic, b"online"), Err(Ignored::Topic(_))),
                "{topic}"
            );
        }
        assert_eq!(
            parse("home", "ddr/home/kitchen/presence", b"maybe"),
            Err(Ignored::Presence("kitchen".into()))
        );
        assert!(matches!(
            parse("home", "ddr/home/kitchen/state", b"{\"run\":1}"),
            Err(Ignored::State { .. })
        ));
    }

    #[test]
    fn fleet_robot_appears_when_it_joins_and_shows_offline_by_its_last_will() {
        let mut roster = Roster::default();
        let online = SiteMessage::Presence {
            robot: "hall".into(),
            online: true,
        };
        assert_eq!(roster.apply(&online, 10), Applied::Changed);
        assert!(roster.is_online("hall"));
        let state = parse("home", "ddr/home/hall/state", &state_json()).expect("a state");
        roster.apply(&state, 20);
        let cards = roster.cards();
        assert_eq!(cards.len(), 1);
        assert_eq!(cards[0].tiles, 6);
        assert_eq!(cards[0].seen_ms, 20);
        assert_eq!(
            cards[0].map.as_ref().map(|m| m.len()),
            Some(6),
            "the card's small map"
        );
        assert_eq!(roster.state_of("hall").map(|(version, _)| version), Some(1));
        roster.apply(&state, 25);
        assert_eq!(roster.state_of("hall").map(|(version, _)| version), Some(2));
        let will = SiteMessage::Presence {
            robot: "hall".into(),
            online: false,
        };
        roster.apply(&will, 30);
        assert!(!roster.is_online("hall"));
        assert!(roster.knows("hall"), "an offline robot keeps its card");
    }

    #[test]
    fn fleet_holds_a_bounded_number_of_robots_against_a_flood_of_names() {
        let mut roster = Roster::default();
        for i in 0..MAX_ROBOTS + 50 {
            let message = SiteMessage::Presence {
                robot: format!("r{i}"),
                online: true,
            };
            let applied = roster.apply(&message, 0);
            assert_eq!(
                applied,
                if i < MAX_ROBOTS {
                    Applied::Changed
                } else {
                    Applied::Full
                }
            );
        }
        assert_eq!(roster.cards().len(), MAX_ROBOTS);
        // A robot already known is still heard.
        let known = SiteMessage::Presence {
            robot: "r0".into(),
            online: false,
        };
        assert_eq!(roster.apply(&known, 1), Applied::Changed);
    }
}
