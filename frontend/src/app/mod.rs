//! The console's root component. It owns only what the pages share (the session, the live
//! socket, the tab shown, and the clocks every page redraws on) and routes each message to the
//! page it is for; each page keeps its own state, makes its own calls and hands what to show
//! to [`crate::view`].
//!
//! The pages are parts of this one component rather than components of their own: each
//! component type costs the bundle about a kilobyte, and some of their state must outlive the
//! tab anyway (a START on its way, the maps already fetched for the History list).

mod history;
mod live;
mod login;
mod page;
mod preview;
mod replay;
mod site;
mod socket;

use crate::net;
use crate::session::Session;
use crate::view::banner::banner;
use crate::view::top_bar::{self, top_bar};
use crate::view::Tab;
use gloo::events::EventListener;
use gloo::timers::callback::Interval;
use page::{Ended, Env, Update};
use socket::Socket;
use yew::prelude::*;

/// Each page's messages, and what the root handles itself. (The pages' message types are
/// `pub(crate)` only because this one is, as `App::Message`; their modules stay private.)
pub(crate) enum Msg {
    Login(login::Msg),
    Socket(socket::Msg),
    Live(live::Msg),
    Preview(preview::Msg),
    History(history::Msg),
    Site(site::Msg),
    /// What the socket of the fleet robot shown reported.
    RobotSocket(socket::Msg),
    /// On a fleet's console, show one robot's live view, or (`None`) the site again.
    Choose(Option<String>),
    Logout,
    Tick,
    Resized,
    Show(Tab),
}

/// The console: the session and socket, the tab shown, and every page's state.
pub(crate) struct App {
    session: Option<Session>,
    socket: Socket,
    tab: Tab,
    login: login::Page,
    live: live::Page,
    preview: preview::Page,
    history: history::Page,
    site: site::Page,
    /// On a fleet's console, the robot whose live view is shown, and its socket.
    chosen: Option<(String, Socket)>,
    _tick: Interval,
    /// Seconds ticked, so what counts time (the banner, the elapsed time) is drawn again.
    ticks: u32,
    /// Bumped when the window is resized, so the map canvases are fitted again.
    resized: u32,
    /// Removes itself from the window when the console goes.
    _on_resize: Option<EventListener>,
}

impl Component for App {
    type Message = Msg;
    type Properties = ();

    fn create(ctx: &Context<Self>) -> Self {
        let tick = {
            let link = ctx.link().clone();
            Interval::new(1000, move || link.send_message(Msg::Tick))
        };
        let on_resize = web_sys::window().map(|window| {
            let link = ctx.link().clone();
            EventListener::new(&window, "resize", move |_| link.send_message(Msg::Resized))
        });
        let mut app = App {
            session: Session::load(),
            socket: Socket::default(),
            tab: Tab::Live,
            login: login::Page::default(),
            live: live::Page::default(),
            preview: preview::Page::default(),
            history: history::Page::default(),
            site: site::Page::default(),
            chosen: None,
            _tick: tick,
            ticks: 0,
            resized: 0,
            _on_resize: on_resize,
        };
        app.connect(ctx);
        app
    }

    fn update(&mut self, ctx: &Context<Self>, msg: Msg) -> bool {
        let session = &self.session;
        match msg {
            Msg::Login(msg) => {
                if let Some(session) = self.login.update(msg, &env(session, ctx)) {
                    self.session = Some(session);
                    self.connect(ctx);
                }
                true
            }
            Msg::Socket(msg) => {
                let env = env(session, ctx);
                let update = self.socket.update(msg, &env);
                if let Some(site) = self.socket.site() {
                    self.site.follow(site, &env);
                }
                self.settle(update)
            }
            Msg::RobotSocket(msg) => {
                let Some((_, socket)) = self.chosen.as_mut() else {
                    return false;
                };
                let update = socket.update(msg, &env(session, ctx));
                self.settle(update)
            }
            Msg::Choose(robot) => {
                if let Some((_, mut socket)) = self.chosen.take() {
                    socket.close();
                }
                if let Some(robot) = robot {
                    let mut socket = Socket::robot(&robot, Msg::RobotSocket);
                    socket.connect(&env(session, ctx));
                    self.chosen = Some((robot, socket));
                }
                true
            }
            Msg::Live(msg) => {
                let robot = self.chosen.as_ref().map(|(robot, _)| robot.as_str());
                let update = self.live.update(msg, &env(session, ctx), robot);
                self.settle(update)
            }
            Msg::Preview(msg) => {
                let env = env(session, ctx);
                let update = self.preview.update(msg, &env, self.socket.state());
                self.settle(update)
            }
            Msg::History(msg) => {
                let env = env(session, ctx);
                let update = self.history.update(msg, &env, self.tab == Tab::History);
                self.settle(update)
            }
            Msg::Site(msg) => {
                let update = self.site.update(msg, &env(session, ctx));
                self.settle(update)
            }
            Msg::Logout => {
                if let Some(session) = self.session.take() {
                    wasm_bindgen_futures::spawn_local(async move {
                        net::logout(&session.token).await;
                    });
                }
                self.end_session(None);
                true
            }
            Msg::Tick => {
                self.ticks = self.ticks.wrapping_add(1);
                if session.as_ref().is_some_and(Session::expired) {
                    self.end_session(Some(
                        "Your session has expired; please log in again.".into(),
                    ));
                }
                true
            }
            Msg::Resized => {
                self.resized = self.resized.wrapping_add(1);
                true
            }
            Msg::Show(tab) => {
                self.tab = tab;
                self.history.pause();
                self.preview.stop();
                match tab {
                    Tab::History => self.history.show(&env(session, ctx)),
                    Tab::Preview => self.preview.show(&env(session, ctx)),
                    Tab::Live => {}
                }
                true
            }
        }
    }

    fn view(&self, ctx: &Context<Self>) -> Html {
        let link = ctx.link();
        let Some(session) = &self.session else {
            return self.login.view(link);
        };
        // A fleet's console: its site and its history, and no tab of one robot.
        let fleet = self.socket.site().is_some();
        let body = match (&self.chosen, self.tab) {
            (_, Tab::History) if fleet => {
                let robots = self
                    .socket
                    .site()
                    .map(|site| site.robots.iter().map(|r| r.robot.clone()).collect());
                self.history.view(self.resized, robots, link)
            }
            (Some((robot, socket)), _) if fleet => {
                self.site
                    .robot_view(robot, &self.live, socket, session.role, self.resized, link)
            }
            _ if fleet => self
                .site
                .view(self.socket.site(), session.role, self.resized, link),
            (_, Tab::Live) => self.live.view(
                self.socket.state(),
                self.socket.elapsed_ms(),
                session.role,
                self.resized,
                link,
            ),
            (_, Tab::Preview) => self.preview.view(self.resized),
            (_, Tab::History) => self.history.view(self.resized, None, link),
        };
        html! {
            <>
            { top_bar(&top_bar::Props {
                tab: self.tab,
                fleet,
                username: AttrValue::from(session.username.clone()),
                role: session.role,
                on_show: link.callback(Msg::Show),
                // Back to the site: from a robot's live view, or from the History.
                on_site: link.batch_callback(|()| vec![Msg::Choose(None), Msg::Show(Tab::Live)]),
                on_logout: link.callback(|()| Msg::Logout),
            }) }
            { banner(self.socket.link()) }
            { body }
            </>
        }
    }
}

/// What a page works with: the session's token and the root's link.
fn env<'a>(session: &'a Option<Session>, ctx: &'a Context<App>) -> Env<'a> {
    Env {
        token: session.as_ref().map(|s| s.token.as_str()),
        link: ctx.link(),
    }
}

/// Each page's messages, routed back to it by [`App::update`].
macro_rules! route {
    ($($page:ty => $to:expr),* $(,)?) => {$(
        impl From<$page> for Msg {
            fn from(msg: $page) -> Msg {
                $to(msg)
            }
        }
    )*};
}

route! {
    login::Msg => Msg::Login,
    socket::Msg => Msg::Socket,
    live::Msg => Msg::Live,
    preview::Msg => Msg::Preview,
    history::Msg => Msg::History,
    site::Msg => Msg::Site,
    // A run's page is a part of the History tab.
    replay::Msg => |msg| Msg::History(history::Msg::Run(msg)),
}

impl App {
    /// Opens the live socket for the session, if there is one.
    fn connect(&mut self, ctx: &Context<Self>) {
        self.socket.connect(&env(&self.session, ctx));
    }

    /// What a page's message came to: whether to draw again.
    fn settle(&mut self, update: Update) -> bool {
        match update {
            Ok(redraw) => redraw,
            Err(Ended(why)) => {
                self.end_session(Some(why));
                true
            }
        }
    }

    /// Back to the login page, which says `why`; every page starts afresh.
    fn end_session(&mut self, why: Option<String>) {
        Session::forget();
        self.session = None;
        self.socket.close();
        if let Some((_, mut socket)) = self.chosen.take() {
            socket.close();
        }
        self.tab = Tab::Live;
        self.live.session_ended();
        self.site.session_ended();
        self.preview = preview::Page::default();
        self.history = history::Page::default();
        self.login.session_ended(why);
    }
}
