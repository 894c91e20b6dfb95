//! A run's page, opened from the History list: the run as read from the gateway, and its
//! replay, moved on by a timer while it plays.

use super::page::{unless_refused, Env, Update};
use super::App;
use crate::browser::precise_ms;
use crate::history::{Replay, Shown};
use crate::net::{self, CallError};
use crate::view::replay::{self as replay_page, run_page};
use gloo::timers::callback::Interval;
use shared::api::RunDetail;
use std::rc::Rc;
use yew::html::Scope;
use yew::prelude::*;

/// How often a playing replay is moved on: often enough for 16× to look smooth.
const FRAME_MS: u32 = 50;

pub(crate) enum Msg {
    Opened(i64, Result<RunDetail, CallError>),
    Seek(usize),
    PlayPause,
    Speed(u32),
    /// Time to move a playing replay on.
    Frame,
}

pub(super) struct Page {
    id: i64,
    /// `None` while the run is read, then the run or why it could not be.
    shown: Option<Result<Rc<Shown>, String>>,
    replay: Replay,
    /// Ticks while the replay plays, with the browser's time of the last tick.
    player: Option<(Interval, f64)>,
}

impl Page {
    /// Asks for run `id`; `None`, and no page, without a session.
    pub(super) fn open(id: i64, env: &Env<'_>) -> Option<Page> {
        let asked =
            env.call(move |token| async move { Msg::Opened(id, net::run(&token, id).await) });
        asked.then(|| Page {
            id,
            shown: None,
            replay: Replay::new(0),
            player: None,
        })
    }

    /// Stops a playing replay where it is.
    pub(super) fn pause(&mut self) {
        self.player = None;
        self.replay.playing = false;
    }

    pub(super) fn update(&mut self, msg: Msg, env: &Env<'_>) -> Update {
        match msg {
            Msg::Opened(id, result) => {
                if id != self.id {
                    return Ok(false);
                }
                let shown = match result {
                    Ok(detail) => {
                        self.replay = Replay::new(detail.path.len());
                        Shown::of(detail)
                            .map(Rc::new)
                            .ok_or_else(|| "This run's path fits on no map.".to_string())
                    }
                    Err(e) => Err(unless_refused(e)?.sentence()),
                };
                self.shown = Some(shown);
                Ok(true)
            }
            Msg::Seek(step) => {
                self.replay.seek(step);
                Ok(true)
            }
            Msg::PlayPause => {
                self.replay.play_pause();
                self.player = self.replay.playing.then(|| {
                    let link = env.link.clone();
                    let frames = Interval::new(FRAME_MS, move || link.send_message(Msg::Frame));
                    (frames, precise_ms())
                });
                Ok(true)
            }
            Msg::Speed(speed) => {
                self.replay.set_speed(speed);
                Ok(true)
            }
            Msg::Frame => {
                let Some((_, last)) = self.player.as_mut() else {
                    return Ok(false);
                };
                let now = precise_ms();
                let ms = now - *last;
                *last = now;
                let moved = self.replay.advance(ms);
                if !self.replay.playing {
                    self.player = None;
                    return Ok(true);
                }
                Ok(moved)
            }
        }
    }

    pub(super) fn view(&self, resized: u32, on_back: Callback<()>, link: &Scope<App>) -> Html {
        run_page(&replay_page::Props {
            id: self.id,
            shown: self.shown.as_ref(),
            replay: &self.replay,
            resized,
            on_back,
            on_seek: link.callback(Msg::Seek),
            on_play_pause: link.callback(|()| Msg::PlayPause),
            on_speed: link.callback(Msg::Speed),
        })
    }
}
