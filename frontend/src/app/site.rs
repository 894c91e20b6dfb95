//! The site page of a fleet's console: its robots as the socket last heard them, and START and
//! STOP for each, the only things the console asks of a robot (R-Start, R-Stop, R-NoManual).

use super::page::{unless_refused, Env, Update};
use super::App;
use crate::model::Site;
use crate::net::{self, CallError};
use crate::view::site;
use shared::api::Role;
use std::collections::{BTreeMap, BTreeSet};
use yew::html::Scope;
use yew::prelude::*;

pub(crate) enum Msg {
    /// (robot, `true` for START).
    Command(String, bool),
    CommandDone(String, Result<(), CallError>),
}

#[derive(Default)]
pub(super) struct Page {
    /// The robots a START or STOP is on its way to.
    busy: BTreeSet<String>,
    /// Why the last START or STOP of each robot failed.
    errors: BTreeMap<String, String>,
}

impl Page {
    pub(super) fn update(&mut self, msg: Msg, env: &Env<'_>) -> Update {
        match msg {
            Msg::Command(robot, start) => {
                let to = robot.clone();
                if !env.call(|token| async move {
                    let result = net::fleet_command(&token, &to, start).await;
                    Msg::CommandDone(to, result)
                }) {
                    return Ok(false);
                }
                self.errors.remove(&robot);
                self.busy.insert(robot);
                Ok(true)
            }
            Msg::CommandDone(robot, result) => {
                self.busy.remove(&robot);
                if let Err(e) = result {
                    self.errors.insert(robot, unless_refused(e)?.sentence());
                }
                Ok(true)
            }
        }
    }

    /// The session ended: the errors go.
    pub(super) fn session_ended(&mut self) {
        self.errors.clear();
    }

    pub(super) fn view(&self, site: Option<&Site>, role: Role, link: &Scope<App>) -> Html {
        site::site(&site::Props {
            site,
            role,
            busy: &self.busy,
            errors: &self.errors,
            on_command: link.callback(|(robot, start)| Msg::Command(robot, start)),
        })
    }
}
