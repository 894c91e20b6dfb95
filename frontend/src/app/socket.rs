//! The live socket, shared by every page: it keeps the console's copy of the state current
//! (the live page draws it, the banner says how the link is, the preview takes the room's size
//! from it), connects again when the socket drops or misses an update, and reads the gateway's
//! configuration alongside.

use super::page::{unless_refused, Ended, Env, Update};
use crate::browser::now_ms;
use crate::model::{self, Effect, Link, Live};
use crate::net::{self, CallError, SocketEvent};
use gloo::timers::callback::Timeout;
use shared::api::ConfigView;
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
            live: Live::default(),
            generation: Rc::new(Cell::new(0)),
            retry: None,
            time_scale: 1.0,
        }
    }
}

impl Socket {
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
        net::open_socket(token, self.generation.clone(), move |event| {
            link.send_message(Msg::Event(generation, event))
        });
        env.call(|token| async move { Msg::Config(net::config(&token).await) });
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
                self.retry = Some(Timeout::new(delay as u32, move || {
                    link.send_message(Msg::Reconnect)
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
