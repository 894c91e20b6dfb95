//! The map preview page: it fetches the saved map each time the tab is opened and works out
//! the path the cleaner would take over it in slices of a frame, so the page keeps drawing and
//! answering while a large map's route is worked out.

use super::page::{unless_refused, Env, Update};
use super::App;
use crate::browser::precise_ms;
use crate::net::{self, CallError};
use crate::preview::{Preview, Working};
use crate::view::preview::{self as preview_tab, preview_tab};
use gloo::timers::callback::Timeout;
use shared::state::State;
use shared::TileMap;
use std::rc::Rc;
use yew::html::Scope;
use yew::prelude::*;

/// How long one slice of working out the preview may hold the browser's thread: within a
/// frame.
const SLICE_MS: f64 = 12.0;

/// Actions driven between looks at the clock while working out the preview.
const STEPS: usize = 20;

pub(crate) enum Msg {
    Saved(Result<Option<TileMap>, CallError>),
    /// Time to work out the next slice.
    Slice,
}

#[derive(Default)]
pub(super) struct Page {
    /// `None` while it is worked out.
    preview: Option<Result<Rc<Preview>, String>>,
    /// The preview being worked out, a slice at a time, and the timer for its next slice.
    working: Option<Working>,
    next_slice: Option<Timeout>,
    /// How long working out the preview took in this browser, its slices added up.
    compute_ms: f64,
}

impl Page {
    /// The tab was opened: asks for the saved map afresh.
    pub(super) fn show(&mut self, env: &Env<'_>) {
        self.preview = None;
        env.call(|token| async move { Msg::Saved(net::saved_map(&token).await) });
    }

    /// Drops a preview still being worked out, with its next slice.
    pub(super) fn stop(&mut self) {
        self.working = None;
        self.next_slice = None;
    }

    /// `state` gives the room's size for a first run's route, when no map is saved yet.
    pub(super) fn update(&mut self, msg: Msg, env: &Env<'_>, state: Option<&State>) -> Update {
        match msg {
            Msg::Saved(result) => {
                let (w, h) = state.map_or((8, 8), |s| (s.settings.width, s.settings.height));
                match result {
                    Ok(saved) => match Working::new(saved.as_ref(), w, h) {
                        Ok(working) => {
                            self.working = Some(working);
                            self.compute_ms = 0.0;
                            self.slice(env.link);
                        }
                        Err(e) => self.preview = Some(Err(e)),
                    },
                    Err(e) => self.preview = Some(Err(unless_refused(e)?.sentence())),
                }
                Ok(true)
            }
            Msg::Slice => {
                self.next_slice = None;
                self.slice(env.link);
                Ok(true)
            }
        }
    }

    pub(super) fn view(&self, resized: u32) -> Html {
        preview_tab(&preview_tab::Props {
            preview: self.preview.clone(),
            progress: self.working.as_ref().map(Working::progress),
            compute_ms: self.compute_ms,
            resized,
        })
    }

    /// Works out the preview for about a frame's time, then lets the browser draw and answer
    /// the user before the next slice.
    fn slice(&mut self, link: &Scope<App>) {
        let Some(working) = &mut self.working else {
            return;
        };
        let started = precise_ms();
        let done = loop {
            if let Some(done) = working.advance(STEPS) {
                break Some(done);
            }
            if precise_ms() - started >= SLICE_MS {
                break None;
            }
        };
        self.compute_ms += precise_ms() - started;
        match done {
            Some(done) => {
                self.preview = Some(done.map(Rc::new));
                self.working = None;
            }
            None => {
                let link = link.clone();
                self.next_slice = Some(Timeout::new(0, move || link.send_message(Msg::Slice)));
            }
        }
    }
}
