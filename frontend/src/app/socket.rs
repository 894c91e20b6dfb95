//! The live socket, shared by every page: it keeps the console's copy of the state current
//! (the live page draws it, the banner says how the link is, the preview takes the room's size
//! from it), connects again when the socket drops or misses an update, and reads the gateway's
//! configuration alongside. A fleet's console has a second one, for the robot chosen: the same
//! socket at that robot's path, its messages routed back to it by the root.

use super::page::{unless_refused, Ended, Env, Update};
use crate::browser::now_ms;
use crate::model::{self, Effect, Link, Live};
use crate::net::{self, CallError, SocketEvent};
use gloo::timers::callback::Timeout;
use shared::api::{route, ConfigView};
use shared::state::State;
use std::cell::Cell;
use std::rc::Rc;

pub(crate) enum Msg {
    /// What the socket of this generation reported.
    Event(u64, SocketEvent),
    Reconnect,
    Config(Result<ConfigView, CallError>),
}

pub(super) struct Socket {
    /// Where it connects: [`route::WS`], or a fleet robot's live view.
    path: String,
    /// How its messages reach it through the root.
    wrap: fn(Msg) -> super::Msg,
    live: Live,
    /// Bumped for every socket, so a dropped one's late reports are ignored.
    generation: Rc<Cell<u64>>,
    retry: Option<Timeout>,
    /// The gateway's time scale, for the elapsed time between updates.
    time_scale: f64,
}

impl Default for Socket {
    fn default() -> Self {
        Socket {
            path: route::WS.to_owned(),
            wrap: super::Msg::Socket,
            live: Live::default(),
            generation: Rc::new(Cell::new(0)),
            retry: None,
            time_scale: 1.0,
        }
    }
}

impl Socket {
    /// The live view of one robot of a fleet, its messages wrapped by `wrap`. A fleet has no
    /// configuration of its robots' to read: their times are shown unscaled.
    pub(super) fn robot(robot: &str, wrap: fn(Msg) -> super::Msg) -> Socket {
        Socket {
            path: route::fleet_robot_ws(robot),
            wrap,
            ..Socket::default()
        }
    }

    /// Whether this is the page's own socket, which reads the configuration.
    fn own(&self) -> bool {
        self.path == route::WS
    }

    /// `None` until the gateway's first snapshot.
    pub(super) fn state(&self) -> Option<&State> {
        self.live.state.as_ref()
    }

    /// A fleet's site, when the console is a fleet's (`None` for a gateway's).
    pub(super) fn site(&self) -> Option<&crate::model::Site> {
        self.live.site.as_ref()
    }

    /// How the socket is: live, connecting, or down until the next try.
    pub(super) fn link(&self) -> Link {
        self.live.link
    }

    /// How long the run has gone on, by the gateway's clock now.
    pub(super) fn elapsed_ms(&self) -> Option<u64> {
        let gateway_now = self.live.gateway_now(now_ms(), self.time_scale);
        self.state()
            .and_then(|s| model::elapsed_ms(&s.run, gateway_now))
    }

    /// Drops any socket and opens a new one; the gateway answers with a snapshot. Reads the
    /// gateway's configuration alongside. Nothing without a session.
    pub(super) fn connect(&mut self, env: &Env<'_>) {
        let Some(token) = env.token else {
            return;
        };
        self.retry = None;
        let generation = self.next_generation();
        self.live.link = Link::Connecting;
        let link = env.link.clone();
        let wrap = self.wrap;
        net::open_socket(token, &self.path, self.generation.clone(), move |event| {
            link.send_message(wrap(Msg::Event(generation, event)))
        });
        if self.own() {
            env.call(|token| async move { wrap(Msg::Config(net::config(&token).await)) });
        }
    }

    /// Drops the socket and forgets the state: the session ended.
    pub(super) fn close(&mut self) {
        self.next_generation();
        self.retry = None;
        self.live = Live::default();
    }

    pub(super) fn update(&mut self, msg: Msg, env: &Env<'_>) -> Update {
        match msg {
            Msg::Event(generation, event) => {
                if generation != self.generation.get() {
                    return Ok(false);
                }
                self.event(event, env)
            }
            Msg::Reconnect => {
                self.connect(env);
                Ok(true)
            }
            Msg::Config(config) => {
                // Without the configuration, the defaults.
                let (time_scale, events_kept) = match config {
                    Ok(config) => (config.time_scale, Some(config.events_kept)),
                    Err(e) => {
                        unless_refused(e)?;
                        (1.0, None)
                    }
                };
                self.time_scale = time_scale;
                if let Some(kept) = events_kept {
                    self.live.keep_events(kept);
                }
                Ok(true)
            }
        }
    }

    /// What the current socket reported.
    fn event(&mut self, event: SocketEvent, env: &Env<'_>) -> Update {
        match event {
            SocketEvent::Opened => {
                self.live.opened();
                Ok(true)
            }
            SocketEvent::Message(message) => match self.live.receive(message, now_ms()) {
                Effect::Nothing => Ok(false),
                Effect::Redraw => Ok(true),
                Effect::Resync => {
                    self.connect(env);
                    Ok(true)
                }
                Effect::LogIn(why) => Err(Ended(why)),
            },
            SocketEvent::Closed => {
                self.next_generation();
                let delay = self.live.closed(now_ms(), js_sys::Math::random());
                let link = env.link.clone();
                let wrap = self.wrap;
                self.retry = Some(Timeout::new(delay as u32, move || {
                    link.send_message(wrap(Msg::Reconnect))
                }));
                Ok(true)
            }
        }
    }

    /// Moves the generation on, so the socket open until now stops reporting; the new one.
    fn next_generation(&self) -> u64 {
        let generation = self.generation.get() + 1;
        self.generation.set(generation);
        generation
    }
}
