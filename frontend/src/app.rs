//! The console's root component: it owns the session, the live socket and the REST calls,
//! feeds what they report into [`Live`], and hands what to show to the components in
//! [`crate::view`].

use crate::browser::{now_ms, precise_ms};
use crate::model::{self, Effect, Link, Live};
use crate::net::{self, CallError, SocketEvent};
use crate::preview::{self, Preview};
use crate::session::Session;
use crate::view::banner::banner;
use crate::view::dashboard::{self, dashboard};
use crate::view::login::LoginForm;
use crate::view::preview::{self as preview_tab, preview_tab};
use crate::view::top_bar::{self, top_bar};
use crate::view::Tab;
use gloo::events::EventListener;
use gloo::timers::callback::{Interval, Timeout};
use shared::api::LoginResponse;
use shared::TileMap;
use std::cell::Cell;
use std::rc::Rc;
use yew::prelude::*;

pub enum Msg {
    Submit(String, String),
    /// The login form was sent with a field empty.
    Incomplete,
    LoggedIn(Result<LoginResponse, String>),
    Logout,
    /// The session ended on the gateway's side (expired or revoked), with why.
    SessionEnded(String),
    Socket(u64, SocketEvent),
    Reconnect,
    /// The gateway's configuration, or the defaults when it could not be read.
    Config {
        time_scale: f64,
        events_kept: Option<usize>,
    },
    Tick,
    Resized,
    Command(bool),
    CommandDone(Result<(), CallError>),
    Show(Tab),
    Saved(Result<Option<TileMap>, CallError>),
}

pub struct App {
    session: Option<Session>,
    login_error: Option<String>,
    logging_in: bool,
    live: Live,
    /// Bumped for every socket, so a dropped one's late reports are ignored.
    generation: Rc<Cell<u64>>,
    retry: Option<Timeout>,
    _tick: Interval,
    /// Seconds ticked, so what counts time (the banner, the elapsed time) is drawn again.
    ticks: u32,
    time_scale: f64,
    busy: bool,
    command_error: Option<String>,
    tab: Tab,
    preview: Option<Result<Rc<Preview>, String>>,
    /// How long working out the preview took in this browser.
    preview_ms: f64,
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
            login_error: None,
            logging_in: false,
            live: Live::default(),
            generation: Rc::new(Cell::new(0)),
            retry: None,
            _tick: tick,
            ticks: 0,
            time_scale: 1.0,
            busy: false,
            command_error: None,
            tab: Tab::Live,
            preview: None,
            preview_ms: 0.0,
            resized: 0,
            _on_resize: on_resize,
        };
        if app.session.is_some() {
            app.connect(ctx);
        }
        app
    }

    fn update(&mut self, ctx: &Context<Self>, msg: Msg) -> bool {
        match msg {
            Msg::Submit(user, pass) => {
                self.logging_in = true;
                self.login_error = None;
                ctx.link()
                    .send_future(async move { Msg::LoggedIn(net::login(user, pass).await) });
                true
            }
            Msg::Incomplete => {
                self.login_error = Some("Enter your user name and password.".into());
                true
            }
            Msg::LoggedIn(result) => {
                self.logging_in = false;
                match result {
                    Ok(answer) => {
                        self.session = Some(Session::start(answer));
                        self.login_error = None;
                        self.connect(ctx);
                    }
                    Err(e) => self.login_error = Some(e),
                }
                true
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
            Msg::SessionEnded(why) => {
                self.end_session(Some(why));
                true
            }
            Msg::Socket(generation, event) => {
                if generation != self.generation.get() {
                    return false;
                }
                self.socket(ctx, event)
            }
            Msg::Reconnect => {
                if self.session.is_some() {
                    self.connect(ctx);
                }
                true
            }
            Msg::Config {
                time_scale,
                events_kept,
            } => {
                self.time_scale = time_scale;
                if let Some(kept) = events_kept {
                    self.live.keep_events(kept);
                }
                true
            }
            Msg::Tick => {
                self.ticks = self.ticks.wrapping_add(1);
                if self.session.as_ref().is_some_and(Session::expired) {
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
            Msg::Command(start) => {
                let Some(session) = &self.session else {
                    return false;
                };
                let token = session.token.clone();
                self.busy = true;
                self.command_error = None;
                ctx.link().send_future(async move {
                    Msg::CommandDone(net::command(&token, start).await)
                });
                true
            }
            Msg::CommandDone(result) => {
                self.busy = false;
                match result {
                    Ok(()) => self.command_error = None,
                    Err(CallError::Unauthorized(why)) => self.end_session(Some(why)),
                    Err(e) => self.command_error = Some(e.sentence()),
                }
                true
            }
            Msg::Show(tab) => {
                self.tab = tab;
                if tab == Tab::Preview {
                    self.preview = None;
                    if let Some(session) = &self.session {
                        let token = session.token.clone();
                        ctx.link()
                            .send_future(async move { Msg::Saved(net::saved_map(&token).await) });
                    }
                }
                true
            }
            Msg::Saved(result) => {
                let (w, h) = self
                    .live
                    .state
                    .as_ref()
                    .map_or((8, 8), |s| (s.settings.width, s.settings.height));
                let started = precise_ms();
                self.preview = Some(match result {
                    Ok(saved) => preview::coverage(saved.as_ref(), w, h).map(Rc::new),
                    Err(CallError::Unauthorized(why)) => {
                        self.end_session(Some(why));
                        return true;
                    }
                    Err(e) => Err(e.sentence()),
                });
                self.preview_ms = precise_ms() - started;
                true
            }
        }
    }

    fn view(&self, ctx: &Context<Self>) -> Html {
        let link = ctx.link();
        let Some(session) = &self.session else {
            return html! {
                <LoginForm error={self.login_error.clone()} busy={self.logging_in}
                    on_submit={link.callback(|(user, pass)| Msg::Submit(user, pass))}
                    on_incomplete={link.callback(|()| Msg::Incomplete)} />
            };
        };
        let body = match self.tab {
            Tab::Live => {
                let gateway_now = self.live.gateway_now(now_ms(), self.time_scale);
                let elapsed_ms = self
                    .live
                    .state
                    .as_ref()
                    .and_then(|s| model::elapsed_ms(&s.run, gateway_now));
                dashboard(&dashboard::Props {
                    state: self.live.state.as_ref(),
                    role: session.role,
                    busy: self.busy,
                    command_error: self.command_error.clone(),
                    elapsed_ms,
                    resized: self.resized,
                    on_command: link.callback(Msg::Command),
                })
            }
            Tab::Preview => preview_tab(&preview_tab::Props {
                preview: self.preview.clone(),
                compute_ms: self.preview_ms,
                resized: self.resized,
            }),
        };
        html! {
            <>
            { top_bar(&top_bar::Props {
                tab: self.tab,
                username: AttrValue::from(session.username.clone()),
                role: session.role,
                on_show: link.callback(Msg::Show),
                on_logout: link.callback(|()| Msg::Logout),
            }) }
            { banner(self.live.link) }
            { body }
            </>
        }
    }
}

impl App {
    /// Drops any socket and opens a new one; the gateway answers with a snapshot. Reads the
    /// gateway's configuration alongside.
    fn connect(&mut self, ctx: &Context<Self>) {
        let Some(session) = &self.session else {
            return;
        };
        self.retry = None;
        let generation = self.generation.get() + 1;
        self.generation.set(generation);
        self.live.link = Link::Connecting;
        let link = ctx.link().clone();
        net::open_socket(&session.token, self.generation.clone(), move |event| {
            link.send_message(Msg::Socket(generation, event))
        });
        let token = session.token.clone();
        ctx.link().send_future(async move {
            match net::config(&token).await {
                Ok(config) => Msg::Config {
                    time_scale: config.time_scale,
                    events_kept: Some(config.events_kept),
                },
                Err(CallError::Unauthorized(why)) => Msg::SessionEnded(why),
                Err(_) => Msg::Config {
                    time_scale: 1.0,
                    events_kept: None,
                },
            }
        });
    }

    /// What the current socket reported; whether to draw again.
    fn socket(&mut self, ctx: &Context<Self>, event: SocketEvent) -> bool {
        match event {
            SocketEvent::Opened => {
                self.live.opened();
                true
            }
            SocketEvent::Message(message) => match self.live.receive(message, now_ms()) {
                Effect::Nothing => false,
                Effect::Redraw => true,
                Effect::Resync => {
                    self.connect(ctx);
                    true
                }
                Effect::LogIn(why) => {
                    self.end_session(Some(why));
                    true
                }
            },
            SocketEvent::Closed => {
                self.generation.set(self.generation.get() + 1);
                let delay = self.live.closed(now_ms(), js_sys::Math::random());
                let link = ctx.link().clone();
                self.retry = Some(Timeout::new(delay as u32, move || {
                    link.send_message(Msg::Reconnect)
                }));
                true
            }
        }
    }

    fn end_session(&mut self, why: Option<String>) {
        Session::forget();
        self.session = None;
        self.generation.set(self.generation.get() + 1);
        self.retry = None;
        self.live = Live::default();
        self.preview = None;
        self.tab = Tab::Live;
        self.command_error = None;
        self.login_error = why;
    }
}
