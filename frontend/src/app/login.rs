//! The login page: it sends the form's user name and password and keeps what the form shows,
//! a login on its way, or why the last attempt failed or the session ended. A good login
//! gives the root its session.

use super::page::Env;
use super::App;
use crate::net;
use crate::session::Session;
use crate::view::login::LoginForm;
use shared::api::LoginResponse;
use yew::html::Scope;
use yew::prelude::*;

pub(crate) enum Msg {
    Submit(String, String),
    /// The login form was sent with a field empty.
    Incomplete,
    LoggedIn(Result<LoginResponse, String>),
}

#[derive(Default)]
pub(super) struct Page {
    error: Option<String>,
    busy: bool,
}

impl Page {
    /// The session, when a login succeeded. The page always draws again.
    pub(super) fn update(&mut self, msg: Msg, env: &Env<'_>) -> Option<Session> {
        match msg {
            Msg::Submit(user, pass) => {
                self.busy = true;
                self.error = None;
                env.link
                    .send_future(async move { Msg::LoggedIn(net::login(user, pass).await) });
                None
            }
            Msg::Incomplete => {
                self.error = Some("Enter your user name and password.".into());
                None
            }
            Msg::LoggedIn(result) => {
                self.busy = false;
                match result {
                    Ok(answer) => {
                        self.error = None;
                        Some(Session::start(answer))
                    }
                    Err(e) => {
                        self.error = Some(e);
                        None
                    }
                }
            }
        }
    }

    /// The session ended: the page says why (nothing after logging out).
    pub(super) fn session_ended(&mut self, why: Option<String>) {
        self.error = why;
    }

    pub(super) fn view(&self, link: &Scope<App>) -> Html {
        html! {
            <LoginForm error={self.error.clone()} busy={self.busy}
                on_submit={link.callback(|(user, pass)| Msg::Submit(user, pass))}
                on_incomplete={link.callback(|()| Msg::Incomplete)} />
        }
    }
}
