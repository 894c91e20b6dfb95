//! The site page of a fleet's console: its robots as the socket last heard them, and START and
//! STOP for each robot the user operates, the only things the console asks of a robot
//! (R-Start, R-Stop, R-NoManual); choosing a robot opens its live view, the live page of a
//! gateway's own console for that robot.

use super::live;
use super::page::{unless_refused, Env, Update};
use super::socket::Socket;
use super::{App, Msg as AppMsg};
use crate::model::Site;
use crate::net::{self, CallError};
use crate::view::site;
use shared::api::{FleetOverview, Role};
use std::collections::{BTreeMap, BTreeSet};
use yew::html::Scope;
use yew::prelude::*;

pub(crate) enum Msg {
    /// (robot, `true` for START).
    Command(String, bool),
    CommandDone(String, Result<(), CallError>),
    Operates(Result<FleetOverview, CallError>),
}

#[derive(Default)]
pub(super) struct Page {
    /// The robots a START or STOP is on its way to.
    busy: BTreeSet<String>,
    /// Why the last START or STOP of each robot failed.
    errors: BTreeMap<String, String>,
    /// The robots the user may START and STOP, as the fleet said; `None` until it has.
    operates: Option<BTreeSet<String>>,
    /// The robots the last question about `operates` was for, so a robot that joins later is
    /// asked about again.
    asked_for: Option<BTreeSet<String>>,
}

impl Page {
    /// The site as the socket last heard it: asks which of its robots the user operates when
    /// the fleet has not said yet for these robots.
    pub(super) fn follow(&mut self, site: &Site, env: &Env<'_>) {
        // Both in name order: compared without a copy, at every frame of the site.
        let same = self.asked_for.as_ref().is_some_and(|asked| {
            asked.len() == site.robots.len()
                && asked.iter().eq(site.robots.iter().map(|r| &r.robot))
        });
        if same {
            return;
        }
        if env.call(|token| async move { Msg::Operates(net::fleet_robots(&token).await) }) {
            self.asked_for = Some(site.robots.iter().map(|r| r.robot.clone()).collect());
        }
    }

    /// Whether the user, in `role`, may START and STOP `robot`.
    fn operates(&self, robot: &str, role: Role) -> bool {
        role == Role::Operator && self.operates.as_ref().is_some_and(|o| o.contains(robot))
    }

    pub(super) fn update(&mut self, msg: Msg, env: &Env<'_>) -> Update {
        match msg {
            Msg::Operates(result) => {
                match result {
                    Ok(overview) => self.operates = Some(overview.operates.into_iter().collect()),
                    // Asked again at the site's next change.
                    Err(e) => {
                        unless_refused(e)?;
                        self.asked_for = None;
                    }
                }
                Ok(true)
            }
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

    /// The session ended: the errors and what the user operated go.
    pub(super) fn session_ended(&mut self) {
        self.errors.clear();
        self.operates = None;
        self.asked_for = None;
    }

    pub(super) fn view(
        &self,
        site: Option<&Site>,
        role: Role,
        resized: u32,
        link: &Scope<App>,
    ) -> Html {
        let operated = site.map_or_else(BTreeSet::new, |site| {
            site.robots
                .iter()
                .filter(|r| self.operates(&r.robot, role))
                .map(|r| r.robot.clone())
                .collect()
        });
        site::site(&site::Props {
            site,
            operated: &operated,
            busy: &self.busy,
            errors: &self.errors,
            resized,
            on_command: link.callback(|(robot, start)| Msg::Command(robot, start)),
            on_open: link.callback(|robot| AppMsg::Choose(Some(robot))),
        })
    }

    /// `robot`'s live view, from its own socket: the live page, with START and STOP when the
    /// user operates it.
    pub(super) fn robot_view(
        &self,
        robot: &str,
        live: &live::Page,
        socket: &Socket,
        role: Role,
        resized: u32,
        link: &Scope<App>,
    ) -> Html {
        let role = if self.operates(robot, role) {
            Role::Operator
        } else {
            Role::Viewer
        };
        let back = link.callback(|_| AppMsg::Choose(None));
        html! {
            <>
            <div class="robot-head" id="robot-view" data-robot={robot.to_owned()}>
                <button id="back-to-site" onclick={back}>{ "← Site" }</button>
                <h2>{ format!("Robot {robot}") }</h2>
            </div>
            { live.view(socket.state(), socket.elapsed_ms(), role, resized, link) }
            </>
        }
    }
}
