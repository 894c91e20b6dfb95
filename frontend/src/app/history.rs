//! The History tab: the runs as they page in, newest first, each listed run's small map
//! fetched one at a time while the list is shown, and the run opened from the list.

use super::page::{unless_refused, Env, Update};
use super::replay;
use super::App;
use crate::history::{self, RunFilter, Runs};
use crate::net::{self, CallError};
use crate::view::history::{self as history_list, history_tab};
use shared::api::{RunDetail, RunsPage};
use yew::html::Scope;
use yew::prelude::*;

pub(crate) enum Msg {
    /// A page of the history arrived.
    Runs(Result<RunsPage, CallError>),
    /// The next, older page of the history.
    More,
    /// On a fleet: the list narrowed to one robot, one outcome.
    Filter(RunFilter),
    /// A listed run's details arrived, for its map picture.
    Thumbnail(i64, Result<RunDetail, CallError>),
    /// Open a run's page.
    Open(i64),
    /// Back from a run's page to the list.
    Back,
    /// For the open run's page.
    Run(replay::Msg),
}

#[derive(Default)]
pub(super) struct Page {
    runs: Runs,
    /// The run whose page is open.
    open: Option<replay::Page>,
}

impl Page {
    /// The tab was opened: it lists the newest runs afresh.
    pub(super) fn show(&mut self, env: &Env<'_>) {
        self.open = None;
        self.runs.reload();
        self.fetch_runs(env, None);
    }

    /// Stops a playing replay where it is.
    pub(super) fn pause(&mut self) {
        if let Some(run) = &mut self.open {
            run.pause();
        }
    }

    /// `shown`: the History tab is the one shown.
    pub(super) fn update(&mut self, msg: Msg, env: &Env<'_>, shown: bool) -> Update {
        match msg {
            Msg::Runs(result) => {
                match result {
                    Ok(page) => {
                        self.runs.arrived(page);
                        self.next_thumbnail(env, shown);
                    }
                    Err(e) => self.runs.failed(unless_refused(e)?.sentence()),
                }
                Ok(true)
            }
            Msg::More => {
                if let Some(before) = self.runs.more() {
                    self.fetch_runs(env, Some(before));
                }
                Ok(true)
            }
            Msg::Filter(filter) => {
                if self.runs.filter_by(filter) {
                    self.open = None;
                    self.fetch_runs(env, None);
                }
                Ok(true)
            }
            Msg::Thumbnail(id, result) => {
                let map = match result {
                    Ok(detail) => detail.map,
                    // A picture is not worth an error: the run keeps its blank square.
                    Err(e) => {
                        unless_refused(e)?;
                        None
                    }
                };
                self.runs.map_arrived(id, map);
                self.next_thumbnail(env, shown);
                Ok(shown)
            }
            Msg::Open(id) => {
                let Some(run) = replay::Page::open(id, env) else {
                    return Ok(false);
                };
                self.open = Some(run);
                Ok(true)
            }
            Msg::Back => {
                self.open = None;
                self.next_thumbnail(env, shown);
                Ok(true)
            }
            Msg::Run(msg) => match &mut self.open {
                Some(run) => run.update(msg, env),
                // The page has closed since.
                None => Ok(false),
            },
        }
    }

    /// `robots`: on a fleet, the site's robots, to filter by.
    pub(super) fn view(
        &self,
        resized: u32,
        robots: Option<Vec<String>>,
        link: &Scope<App>,
    ) -> Html {
        match &self.open {
            Some(run) => run.view(resized, link.callback(|()| Msg::Back), link),
            None => history_tab(&history_list::Props {
                runs: &self.runs,
                robots,
                on_open: link.callback(Msg::Open),
                on_more: link.callback(|()| Msg::More),
                on_filter: link.callback(Msg::Filter),
            }),
        }
    }

    /// Asks for a page of the history: the newest, or those older than `before`.
    fn fetch_runs(&self, env: &Env<'_>, before: Option<i64>) {
        let filter = self.runs.filter.clone();
        env.call(move |token| async move {
            Msg::Runs(net::runs(&token, before, history::PAGE, &filter).await)
        });
    }

    /// Fetches the next listed run's map for its picture, one at a time and only while the
    /// list is shown, so the requests stay as few as the runs listed.
    fn next_thumbnail(&mut self, env: &Env<'_>, shown: bool) {
        if !shown || self.open.is_some() || env.token.is_none() {
            return;
        }
        let Some(id) = self.runs.next_map() else {
            return;
        };
        env.call(move |token| async move { Msg::Thumbnail(id, net::run(&token, id).await) });
    }
}
