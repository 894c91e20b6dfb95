//! The fleet: one process with no robot of its own that follows every robot of a site on the
//! site's broker and sends them START and STOP, signed with the site's key.
//!
//! It subscribes to `ddr/<site>/+/presence` and `state`, and on a connection of its own to
//! `answer` (where its commands go too), keeps the [`Roster`], and
//! turns a user's START or STOP into a [`crate::site::SiteCommand`] for one robot; the robot's
//! gateway checks it, applies its own rules and answers, and the answer (or its absence) is
//! what the user is told. Who may send what is decided by the web layer before a command is
//! made; the gateway trusts the signature, not the broker.
//!
//! With `[fleet] database`, it also keeps the site's history: every robot's runs and events,
//! sent by their gateways' outboxes, in PostgreSQL ([`history`]).
//!
//! # Layout
//! - [`config`]: the `[fleet]` table (a leaf: the configuration imports it).
//! - [`roster`]: the robots as last heard, pure.
//! - [`postgres`]: the site's history database: migrations, inserts kept once, pruning.
//! - [`history`]: the task that keeps each gateway's batches and acknowledges them.
//! - this file: the task that keeps the roster and carries commands and answers.

pub(crate) mod config;
pub(crate) mod history;
pub(crate) mod postgres;
pub(crate) mod roster;

use crate::mqtt::Mqtt;
use crate::site::{Answer, Order, SiteCommand, SiteKey, Topics};
use postgres::SiteReader;
use roster::{Applied, Roster};
use shared::api::FleetRobot;
use shared::state::State;
use std::collections::HashMap;
use std::sync::Arc;
use std::time::Duration;
use tokio::sync::{mpsc, oneshot, watch};
use tokio_util::sync::CancellationToken;

/// How long a command waits for its robot's answer.
const ANSWER_WAIT: Duration = Duration::from_secs(5);

/// Commands waiting for their answers, at most; past it a command is refused as busy.
const MAX_PENDING: usize = 1_000;

/// Why a command got no answer from its robot.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub(crate) enum CommandError {
    #[error("no robot {0} on this site")]
    UnknownRobot(String),
    #[error("robot {0} is offline")]
    Offline(String),
    #[error("robot {0} did not answer in time")]
    NoAnswer(String),
    #[error("the fleet is busy or shutting down")]
    Unavailable,
}

struct Outgoing {
    robot: String,
    order: Order,
    user: String,
    reply: oneshot::Sender<Result<Answer, CommandError>>,
}

/// What the web layer holds of the fleet.
#[derive(Clone)]
pub(crate) struct FleetHandle {
    site: String,
    roster: watch::Receiver<Roster>,
    commands: mpsc::Sender<Outgoing>,
    /// The site's history, with `[fleet] database`.
    history: Option<Arc<SiteReader>>,
}

impl FleetHandle {
    pub(crate) fn site(&self) -> &str {
        &self.site
    }

    /// The site's history; `None` when the fleet keeps none.
    pub(crate) fn history(&self) -> Option<&Arc<SiteReader>> {
        self.history.as_ref()
    }

    /// The roster as it changes.
    pub(crate) fn roster(&self) -> watch::Receiver<Roster> {
        self.roster.clone()
    }

    /// A card per robot heard of.
    pub(crate) fn cards(&self) -> Vec<FleetRobot> {
        self.roster.borrow().cards()
    }

    /// One robot's card and whole state.
    pub(crate) fn robot(&self, robot: &str) -> Option<(FleetRobot, Option<State>)> {
        self.roster.borrow().robot(robot)
    }

    /// Sends `order` to `robot` for `user` and waits for the robot's answer.
    pub(crate) async fn command(
        &self,
        robot: &str,
        order: Order,
        user: &str,
    ) -> Result<Answer, CommandError> {
        {
            let roster = self.roster.borrow();
            if !roster.knows(robot) {
                return Err(CommandError::UnknownRobot(robot.to_owned()));
            }
            if !roster.is_online(robot) {
                return Err(CommandError::Offline(robot.to_owned()));
            }
        }
        let (reply, answer) = oneshot::channel();
        let outgoing = Outgoing {
            robot: robot.to_owned(),
            order,
            user: user.to_owned(),
            reply,
        };
        self.commands
            .try_send(outgoing)
            .map_err(|_| CommandError::Unavailable)?;
        match tokio::time::timeout(ANSWER_WAIT, answer).await {
            Ok(Ok(result)) => result,
            Ok(Err(_)) => Err(CommandError::Unavailable),
            Err(_) => Err(CommandError::NoAnswer(robot.to_owned())),
        }
    }
}

/// Follows the site `site` on `mqtt` until `shutdown`.
pub(crate) fn spawn(
    site: &str,
    key: SiteKey,
    mqtt: &Mqtt,
    history: Option<Arc<SiteReader>>,
    shutdown: CancellationToken,
) -> (FleetHandle, tokio::task::JoinHandle<()>) {
    let (roster_tx, roster) = watch::channel(Roster::default());
    let (commands, requests) = mpsc::channel(MAX_PENDING);
    let topics = ["presence", "state"]
        .map(|leaf| format!("ddr/{site}/+/{leaf}"))
        .to_vec();
    let session = mqtt.session("fleet", topics, shutdown.child_token());
    // Answers on a connection of their own, which also carries the commands: a flood of states
    // that the roster is slow to take must never crowd out the answer a user waits for.
    let answers = mqtt.session(
        "fleet-commands",
        vec![format!("ddr/{site}/+/answer")],
        shutdown.child_token(),
    );
    let task = tokio::spawn(run(
        site.to_owned(),
        key,
        session,
        answers,
        roster_tx,
        requests,
        shutdown,
    ));
    let handle = FleetHandle {
        site: site.to_owned(),
        roster,
        commands,
        history,
    };
    (handle, task)
}

async fn run(
    site: String,
    key: SiteKey,
    mut session: crate::mqtt::MqttSession,
    mut answers: crate::mqtt::MqttSession,
    roster: watch::Sender<Roster>,
    mut requests: mpsc::Receiver<Outgoing>,
    shutdown: CancellationToken,
) {
    let mut pending: HashMap<String, (String, oneshot::Sender<Result<Answer, CommandError>>)> =
        HashMap::new();
    loop {
        tokio::select! {
            _ = shutdown.cancelled() => break,
            message = answers.messages.recv() => {
                let Some(message) = message else { break };
                match roster::parse(&site, &message.topic, &message.payload) {
                    Ok(roster::SiteMessage::Answer { robot, answer }) => {
                        let answer = match answer.open(&robot, &key) {
                            Ok(answer) => answer,
                            Err(why) => {
                                tracing::warn!(%robot, %why, "an answer ignored");
                                continue;
                            }
                        };
                        // Only the robot the command went to answers it.
                        let ours = pending
                            .get(&answer.request)
                            .is_some_and(|(to, _)| *to == robot);
                        if ours {
                            if let Some((_, reply)) = pending.remove(&answer.request) {
                                reply.send(Ok(answer)).ok();
                            }
                        }
                    }
                    Ok(_) => {}
                    Err(why) => tracing::debug!(%why, "a site message ignored"),
                }
            }
            message = session.messages.recv() => {
                let Some(message) = message else { break };
                let parsed = roster::parse(&site, &message.topic, &message.payload);
                let message = match parsed {
                    Ok(message) => message,
                    Err(why) => {
                        tracing::debug!(%why, "a site message ignored");
                        continue;
                    }
                };
                let now = crate::clock::wall_now_ms();
                let mut applied = Applied::Answer;
                roster.send_if_modified(|r| {
                    applied = r.apply(&message, now);
                    applied == Applied::Changed
                });
                if applied == Applied::Full {
                    tracing::warn!(max = roster::MAX_ROBOTS, "a robot past the site's limit ignored");
                }
            }
            request = requests.recv() => {
                let Some(request) = request else { break };
                pending.retain(|_, (_, reply)| !reply.is_closed());
                if pending.len() >= MAX_PENDING {
                    request.reply.send(Err(CommandError::Unavailable)).ok();
                    continue;
                }
                let command = SiteCommand {
                    robot: request.robot.clone(),
                    order: request.order,
                    user: request.user,
                    request: request_id(),
                    at_ms: crate::clock::wall_now_ms(),
                };
                let id = command.request.clone();
                let topic = Topics::new(&site, &request.robot).command;
                let signed = command.sign(&key);
                let sent = serde_json::to_vec(&signed)
                    .map(|json| answers.publisher.publish_reliably(&topic, json, false))
                    .unwrap_or(false);
                if sent {
                    pending.insert(id, (request.robot, request.reply));
                } else {
                    request.reply.send(Err(CommandError::Unavailable)).ok();
                }
            }
        }
    }
}

/// A fresh request id: 128 random bits in hex.
fn request_id() -> String {
    let bytes: [u8; 16] = rand::random();
    crate::hex::encode(&bytes)
}
