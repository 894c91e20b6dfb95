//! The live page: the map, the run, its conditions and events as the socket last heard them,
//! and START and STOP for operators, the only things the console asks of the robot
//! (R-Start, R-Stop, R-NoManual).

use super::page::{unless_refused, Env, Update};
use super::App;
use crate::net::{self, CallError};
use crate::view::dashboard::{self, dashboard};
use shared::api::Role;
use shared::state::State;
use yew::html::Scope;
use yew::prelude::*;

pub(crate) enum Msg {
    /// `true` for START, `false` for STOP.
    Command(bool),
    CommandDone(Result<(), CallError>),
}

#[derive(Default)]
pub(super) struct Page {
    /// A START or STOP is on its way.
    busy: bool,
    /// Why the last START or STOP failed.
    command_error: Option<String>,
}

impl Page {
    /// `robot` is the fleet robot shown, whose START and STOP go through the fleet; `None` on
    /// a gateway's own console.
    pub(super) fn update(&mut self, msg: Msg, env: &Env<'_>, robot: Option<&str>) -> Update {
        match msg {
            Msg::Command(start) => {
                let robot = robot.map(str::to_owned);
                if !env.call(|token| async move {
                    let result = match robot {
                        Some(robot) => net::fleet_command(&token, &robot, start).await,
                        None => net::command(&token, start).await,
                    };
                    Msg::CommandDone(result)
                }) {
                    return Ok(false);
                }
                self.busy = true;
                self.command_error = None;
                Ok(true)
            }
            Msg::CommandDone(result) => {
                self.busy = false;
                self.command_error = match result {
                    Ok(()) => None,
                    Err(e) => Some(unless_refused(e)?.sentence()),
                };
                Ok(true)
            }
        }
    }

    /// The session ended: its error goes. A START or STOP still on its way keeps the page busy
    /// until it answers.
    pub(super) fn session_ended(&mut self) {
        self.command_error = None;
    }

    /// The page for the socket's `state` (`None` before the first snapshot).
    pub(super) fn view(
        &self,
        state: Option<&State>,
        elapsed_ms: Option<u64>,
        role: Role,
        resized: u32,
        link: &Scope<App>,
    ) -> Html {
        dashboard(&dashboard::Props {
            state,
            role,
            busy: self.busy,
            command_error: self.command_error.clone(),
            elapsed_ms,
            resized,
            on_command: link.callback(Msg::Command),
        })
    }
}
