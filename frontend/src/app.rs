//! The console's one component tree: the login screen, the live dashboard and the map
//! preview. It keeps the session, feeds socket events into [`Live`] and calls the REST API;
//! what to show comes from [`crate::model`], [`crate::draw`] and [`crate::preview`].

use crate::canvas::MapCanvas;
use crate::draw::{self, LEGEND};
use crate::model::{self, Effect, Link, Live};
use crate::net::{self, CallError, SocketEvent};
use crate::preview::{self, Preview};
use gloo_timers::callback::{Interval, Timeout};
use serde::{Deserialize, Serialize};
use shared::api::{LoginResponse, Role};
use shared::state::{Level, Phase, Refusals, State};
use shared::TileMap;
use std::cell::Cell;
use std::rc::Rc;
use wasm_bindgen::closure::Closure;
use wasm_bindgen::JsCast;
use web_sys::HtmlInputElement;
use yew::prelude::*;

/// Where the session is kept: for this browser tab, gone when it closes.
const SESSION_KEY: &str = "ddr.session";

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
struct Session {
    token: String,
    username: String,
    role: Role,
    /// Seconds since the Unix epoch.
    expires_at: u64,
}

impl Session {
    fn load() -> Option<Session> {
        let text = storage()?.get_item(SESSION_KEY).ok()??;
        let session: Session = serde_json::from_str(&text).ok()?;
        (!session.expired()).then_some(session)
    }

    fn save(&self) {
        if let (Some(s), Ok(text)) = (storage(), serde_json::to_string(self)) {
            s.set_item(SESSION_KEY, &text).ok();
        }
    }

    fn forget() {
        if let Some(s) = storage() {
            s.remove_item(SESSION_KEY).ok();
        }
    }

    fn expired(&self) -> bool {
        now_ms() / 1000.0 >= self.expires_at as f64
    }
}

fn storage() -> Option<web_sys::Storage> {
    web_sys::window()?.session_storage().ok()?
}

fn now_ms() -> f64 {
    js_sys::Date::now()
}

/// A monotonic clock with sub-millisecond resolution, for measuring the console's own work.
pub fn precise_ms() -> f64 {
    web_sys::window()
        .and_then(|w| w.performance())
        .map_or_else(js_sys::Date::now, |p| p.now())
}

#[derive(Clone, Copy, PartialEq)]
pub enum Tab {
    Live,
    Preview,
}

pub enum Msg {
    Submit,
    LoggedIn(Result<LoginResponse, String>),
    Logout,
    /// The session ended on the gateway's side (expired or revoked), with why.
    SessionEnded(String),
    Socket(u64, SocketEvent),
    Reconnect,
    /// The gateway's configuration, or the defaults when it could not be read.
    Config { time_scale: f64, events_kept: Option<usize> },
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
    username: NodeRef,
    password: NodeRef,
    live: Live,
    /// Bumped for every socket, so a dropped one's late reports are ignored.
    generation: Rc<Cell<u64>>,
    retry: Option<Timeout>,
    _tick: Interval,
    time_scale: f64,
    busy: bool,
    command_error: Option<String>,
    tab: Tab,
    preview: Option<Result<Preview, String>>,
    /// How long working out the preview took in this browser.
    preview_ms: f64,
    resized: u32,
    _on_resize: Option<Closure<dyn Fn()>>,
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
            let closure = Closure::<dyn Fn()>::new(move || link.send_message(Msg::Resized));
            window
                .add_event_listener_with_callback("resize", closure.as_ref().unchecked_ref())
                .ok();
            closure
        });
        let mut app = App {
            session: Session::load(),
            login_error: None,
            logging_in: false,
            username: NodeRef::default(),
            password: NodeRef::default(),
            live: Live::default(),
            generation: Rc::new(Cell::new(0)),
            retry: None,
            _tick: tick,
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
            Msg::Submit => {
                let (Some(user), Some(pass)) = (
                    self.username.cast::<HtmlInputElement>(),
                    self.password.cast::<HtmlInputElement>(),
                ) else {
                    return false;
                };
                let (user, pass) = (user.value().trim().to_string(), pass.value());
                if user.is_empty() || pass.is_empty() {
                    self.login_error = Some("Enter your user name and password.".into());
                    return true;
                }
                self.logging_in = true;
                self.login_error = None;
                ctx.link()
                    .send_future(async move { Msg::LoggedIn(net::login(user, pass).await) });
                true
            }
            Msg::LoggedIn(result) => {
                self.logging_in = false;
                match result {
                    Ok(answer) => {
                        let session = Session {
                            token: answer.token,
                            username: answer.username,
                            role: answer.role,
                            expires_at: answer.expires_at,
                        };
                        session.save();
                        self.session = Some(session);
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
                    Ok(saved) => preview::coverage(saved.as_ref(), w, h),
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
        match &self.session {
            None => self.login_view(ctx),
            Some(session) => self.console_view(ctx, session),
        }
    }
}

impl App {
    /// Drops any socket and opens a new one; the gateway answers with a snapshot.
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

    fn login_view(&self, ctx: &Context<Self>) -> Html {
        let onsubmit = ctx.link().callback(|e: SubmitEvent| {
            e.prevent_default();
            Msg::Submit
        });
        html! {
            <main class="login">
                <form class="card" {onsubmit}>
                    <h1>{ "ddr console" }</h1>
                    <p class="muted">{ "Log in to watch the cleaner, or to start and stop it." }</p>
                    <label for="username">{ "User name" }</label>
                    <input id="username" ref={self.username.clone()} type="text"
                        autocomplete="username" autocapitalize="none" spellcheck="false" required=true />
                    <label for="password">{ "Password" }</label>
                    <input id="password" ref={self.password.clone()} type="password"
                        autocomplete="current-password" required=true />
                    if let Some(error) = &self.login_error {
                        <p id="login-error" class="error" role="alert">{ error }</p>
                    }
                    <button id="login" type="submit" class="primary" disabled={self.logging_in}>
                        { if self.logging_in { "Logging in…" } else { "Log in" } }
                    </button>
                </form>
            </main>
        }
    }

    fn console_view(&self, ctx: &Context<Self>, session: &Session) -> Html {
        let tab = |t: Tab, name: &str, id: &str| {
            let class = if self.tab == t { "tab active" } else { "tab" };
            html! {
                <button id={id.to_string()} class={class} onclick={ctx.link().callback(move |_| Msg::Show(t))}>
                    { name }
                </button>
            }
        };
        html! {
            <>
            <header class="bar">
                <span class="brand">{ "ddr" }</span>
                <nav>
                    { tab(Tab::Live, "Live", "tab-live") }
                    { tab(Tab::Preview, "Map preview", "tab-preview") }
                </nav>
                <span class="who" id="who">{ format!("{} · {}", session.username, session.role.as_str()) }</span>
                <button id="logout" class="quiet" onclick={ctx.link().callback(|_| Msg::Logout)}>{ "Log out" }</button>
            </header>
            { self.banner() }
            {
                match self.tab {
                    Tab::Live => self.dashboard(ctx, session),
                    Tab::Preview => self.preview_view(),
                }
            }
            </>
        }
    }

    fn banner(&self) -> Html {
        match self.live.link {
            Link::Live => html! {},
            Link::Connecting => html! {
                <div id="offline" class="banner" role="status">{ "Connecting to the gateway…" }</div>
            },
            Link::Down { retry_at_ms } => {
                let secs = ((retry_at_ms - now_ms()) / 1000.0).ceil().max(0.0);
                html! {
                    <div id="offline" class="banner down" role="alert">
                        { format!("The gateway is unreachable. Trying again in {secs} s…") }
                    </div>
                }
            }
        }
    }

    fn dashboard(&self, ctx: &Context<Self>, session: &Session) -> Html {
        let Some(state) = &self.live.state else {
            return html! { <main class="grid"><p class="muted">{ "Waiting for the gateway's state…" }</p></main> };
        };
        let label = format!(
            "The room's map, {}×{} tiles: {} cleaned",
            state.map.width(),
            state.map.height(),
            state.map.count(shared::Tile::Cleaned)
        );
        html! {
            <main class="grid">
                <section class="card map-card">
                    <h2>{ "Map" }</h2>
                    <MapCanvas id="map" map={state.map.clone()} pose={Some(state.pose)}
                        path={state.planned.clone()} path_colour={draw::PATH_COLOUR}
                        generation={self.resized} label={label} />
                    { legend(true) }
                </section>
                <div class="side">
                    { self.run_card(ctx, session, state) }
                    { conditions_card(state) }
                    { events_card(state) }
                </div>
            </main>
        }
    }

    fn run_card(&self, ctx: &Context<Self>, session: &Session, state: &State) -> Html {
        let run = &state.run;
        let (cleaned, reachable) = state.progress();
        let percent = if reachable == 0 {
            0.0
        } else {
            100.0 * cleaned as f64 / reachable as f64
        };
        let elapsed = model::elapsed_ms(run, self.live.gateway_now(now_ms(), self.time_scale));
        let status_class = match run.phase {
            Phase::Cleaning => "state cleaning",
            Phase::Ended if model::ended_well(run) => "state good",
            Phase::Ended => "state bad",
            Phase::Idle => "state",
        };
        let refusals = state.conditions.refusals(&state.settings);
        let cleaning = run.phase == Phase::Cleaning;
        let can_start = !cleaning && refusals.is_empty() && !self.busy;
        let controls = if session.role == Role::Operator {
            html! {
                <div class="controls">
                    <button id="start" class="primary big" disabled={!can_start}
                        onclick={ctx.link().callback(|_| Msg::Command(true))}>{ "START" }</button>
                    <button id="stop" class="danger big" disabled={!cleaning || self.busy}
                        onclick={ctx.link().callback(|_| Msg::Command(false))}>{ "STOP" }</button>
                </div>
            }
        } else {
            html! { <p class="muted" id="viewer-note">{ "You are a viewer: only operators start and stop." }</p> }
        };
        let lamp = if state.lamp_on { "lamp on" } else { "lamp off" };
        html! {
            <section class="card">
                <h2>{ "Run" }</h2>
                <p id="run-state" class={status_class} data-phase={format!("{:?}", run.phase).to_lowercase()}>
                    { model::run_summary(run) }
                </p>
                <div id="progress" class="progress" role="progressbar" aria-label="cleaned of reachable so far"
                    aria-valuemin="0" aria-valuemax={reachable.to_string()} aria-valuenow={cleaned.to_string()}>
                    <div class="fill" style={format!("width:{percent:.1}%")}></div>
                </div>
                <p class="muted">
                    <span id="progress-text">{ format!("{cleaned} of {reachable} tiles clean") }</span>
                    { " · " }
                    <span id="elapsed">{ elapsed.map_or("not started".into(), |ms| format!("{} elapsed", model::clock(ms))) }</span>
                    if run.phase == Phase::Ended {
                        { format!(" · {} actions", run.actions) }
                    }
                </p>
                <p class="lamp-line">
                    <span id="lamp" class={lamp} data-on={state.lamp_on.to_string()} aria-hidden="true"></span>
                    { if state.lamp_on { "Lamp on" } else { "Lamp off" } }
                </p>
                { controls }
                if session.role == Role::Operator && !cleaning && !refusals.is_empty() {
                    <p class="muted" id="why-not">
                        { format!("START is not possible now: {}.", Refusals(&refusals)) }
                    </p>
                }
                if let Some(error) = &self.command_error {
                    <p id="command-error" class="error" role="alert">{ error }</p>
                }
            </section>
        }
    }

    fn preview_view(&self) -> Html {
        let body = match &self.preview {
            None => html! { <p class="muted">{ "Working out the cleaner's path…" }</p> },
            Some(Err(e)) => html! { <p class="error">{ e }</p> },
            Some(Ok(p)) => {
                let outcome = match p.outcome {
                    shared::Outcome::Completed => "ends at the end-point",
                    _ => "cannot reach the end-point",
                };
                let label = format!(
                    "The saved map with the cleaner's path: {} actions",
                    p.actions
                );
                html! {
                    <>
                    <MapCanvas id="preview" map={p.map.clone()} pose={None::<shared::Pose>}
                        path={p.path.clone()} path_colour={draw::PREVIEW_COLOUR}
                        generation={self.resized} label={label} />
                    <p id="preview-summary" data-compute-ms={format!("{:.1}", self.preview_ms)}>
                        { format!("{} actions ({} forward, {} turns, {} rechecks); the run {outcome}. \
                            Worked out in {:.0} ms in this browser.",
                            p.actions, p.forward, p.turns, p.bumps, self.preview_ms) }
                    </p>
                    { legend(false) }
                    </>
                }
            }
        };
        html! {
            <main class="grid single">
                <section class="card map-card">
                    <h2>{ "Saved map and the path the cleaner would take" }</h2>
                    <p class="muted">{ "Computed in this browser by the gateway's own cleaner, taking the saved map as the truth." }</p>
                    { body }
                </section>
            </main>
        }
    }
}

fn legend(live: bool) -> Html {
    html! {
        <ul class="legend">
            { for LEGEND.iter().map(|(_, colour, name)| html! {
                <li><span class="swatch" style={format!("background:{colour}")}></span>{ *name }</li>
            }) }
            <li><span class="swatch ring" style={format!("border-color:{}", draw::START_COLOUR)}></span>{ "start" }</li>
            <li><span class="swatch ring" style={format!("border-color:{}", draw::END_COLOUR)}></span>{ "end" }</li>
            <li><span class="swatch" style={format!("background:{}", draw::SONAR_COLOUR)}></span>{ "sonar" }</li>
            if live {
                <li><span class="swatch line" style={format!("background:{}", draw::PATH_COLOUR)}></span>{ "robot and its plan" }</li>
            } else {
                <li><span class="swatch line" style={format!("background:{}", draw::PREVIEW_COLOUR)}></span>{ "coverage path" }</li>
            }
        </ul>
    }
}

fn conditions_card(state: &State) -> Html {
    let c = &state.conditions;
    let s = &state.settings;
    let item = |id: &str, ok: bool, text: String| {
        html! {
            <li id={id.to_string()} class={if ok { "ok" } else { "bad" }} data-ok={ok.to_string()}>
                <span class="dot" aria-hidden="true"></span>
                <span class="sr">{ if ok { "OK: " } else { "Not OK: " } }</span>
                { text }
            </li>
        }
    };
    let temperature = match c.temperature {
        Some(t) => format!(
            "Temperature {t:.1} °C (at most {:.1} °C)",
            s.max_temperature
        ),
        None => format!("Temperature unknown (at most {:.1} °C)", s.max_temperature),
    };
    let time = match &c.time {
        Some(t) => format!("Time {t} (window {}–{})", s.window_start, s.window_end),
        None => format!("Time unknown (window {}–{})", s.window_start, s.window_end),
    };
    html! {
        <section class="card">
            <h2>{ "Conditions" }</h2>
            <ul class="conditions">
                { item("cond-temperature", c.temperature_ok, temperature) }
                { item("cond-time", c.time_ok, time) }
                { item("cond-robot", c.robot_connected, if c.robot_connected { "Robot connected".into() } else { "Robot not connected".into() }) }
                { item("cond-start", c.at_start, if c.at_start { "Robot at the start-point".into() } else { "Robot not seen at the start-point".into() }) }
            </ul>
        </section>
    }
}

fn events_card(state: &State) -> Html {
    html! {
        <section class="card">
            <h2>{ "Events" }</h2>
            <ol id="events" class="events">
                { for state.events.iter().rev().map(|e| html! {
                    <li class={if e.level == Level::Warning { "warn" } else { "" }}>
                        <time>{ model::clock(e.at_ms) }</time>{ " " }{ &e.text }
                    </li>
                }) }
            </ol>
        </section>
    }
}
