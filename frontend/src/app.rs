//! The console's root component: it owns the session, the live socket and the REST calls,
//! feeds what they report into [`Live`], and hands what to show to the components in
//! [`crate::view`].

use crate::browser::{now_ms, precise_ms};
use crate::history::{self, Replay, Runs, Shown};
use crate::model::{self, Effect, Link, Live};
use crate::net::{self, CallError, SocketEvent};
use crate::preview::{self, Preview};
use crate::session::Session;
use crate::view::banner::banner;
use crate::view::dashboard::{self, dashboard};
use crate::view::history::{self as history_list, history_tab};
use crate::view::login::LoginForm;
use crate::view::preview::{self as preview_tab, preview_tab};
use crate::view::replay::{self as replay_page, run_page};
use crate::view::top_bar::{self, top_bar};
use crate::view::Tab;
use gloo::events::EventListener;
use gloo::timers::callback::{Interval, Timeout};
use shared::api::{LoginResponse, RunDetail, RunsPage};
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
    /// Time to work out the next slice of the preview.
    PreviewSlice,
    /// A page of the history arrived.
    Runs(Result<RunsPage, CallError>),
    /// The next, older page of the history.
    More,
    /// A listed run's details arrived, for its map picture.
    Thumbnail(i64, Result<RunDetail, CallError>),
    /// Open a run's page.
    Open(i64),
    Opened(i64, Result<RunDetail, CallError>),
    /// Back from a run's page to the list.
    Back,
    Seek(usize),
    PlayPause,
    Speed(u32),
    /// Time to move a playing replay on.
    Frame,
}

/// A run as read for its page: `None` while it is read, then the run or why it could not be.
type RunRead = Option<Result<Rc<Shown>, String>>;

/// How often a playing replay is moved on: often enough for 16× to look smooth.
const FRAME_MS: u32 = 50;

/// How long one slice of working out the preview may hold the browser's thread: within a
/// frame, so the page keeps drawing and answering while a large map's route is worked out.
const PREVIEW_SLICE_MS: f64 = 12.0;

/// Actions driven between looks at the clock while working out the preview.
const PREVIEW_STEPS: usize = 20;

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
    /// The preview being worked out, a slice at a time, and the timer for its next slice.
    working: Option<preview::Working>,
    next_slice: Option<Timeout>,
    /// How long working out the preview took in this browser, its slices added up.
    preview_ms: f64,
    resized: u32,
    /// The History tab's list.
    runs: Runs,
    /// The run whose page is open, with what was read of it (`None` while it is read).
    open: Option<(i64, RunRead)>,
    replay: Replay,
    /// Ticks while the replay plays, with the browser's time of the last tick.
    player: Option<(Interval, f64)>,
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
            working: None,
            next_slice: None,
            preview_ms: 0.0,
            resized: 0,
            runs: Runs::default(),
            open: None,
            replay: Replay::new(0),
            player: None,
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
                self.pause();
                self.stop_preview();
                if tab == Tab::History {
                    // Opening the tab lists the newest runs afresh.
                    self.open = None;
                    self.runs.reload();
                    self.fetch_runs(ctx, None);
                }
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
                match result {
                    Ok(saved) => match preview::Working::new(saved.as_ref(), w, h) {
                        Ok(working) => {
                            self.working = Some(working);
                            self.preview_ms = 0.0;
                            self.preview_slice(ctx);
                        }
                        Err(e) => self.preview = Some(Err(e)),
                    },
                    Err(CallError::Unauthorized(why)) => self.end_session(Some(why)),
                    Err(e) => self.preview = Some(Err(e.sentence())),
                }
                true
            }
            Msg::PreviewSlice => {
                self.next_slice = None;
                self.preview_slice(ctx);
                true
            }
            Msg::Runs(result) => {
                match result {
                    Ok(page) => {
                        self.runs.arrived(page);
                        self.next_thumbnail(ctx);
                    }
                    Err(CallError::Unauthorized(why)) => self.end_session(Some(why)),
                    Err(e) => self.runs.failed(e.sentence()),
                }
                true
            }
            Msg::More => {
                if let Some(before) = self.runs.more() {
                    self.fetch_runs(ctx, Some(before));
                }
                true
            }
            Msg::Thumbnail(id, result) => {
                match result {
                    Ok(detail) => self.runs.map_arrived(id, detail.map),
                    Err(CallError::Unauthorized(why)) => {
                        self.end_session(Some(why));
                        return true;
                    }
                    // A picture is not worth an error: the run keeps its blank square.
                    Err(_) => self.runs.map_arrived(id, None),
                }
                self.next_thumbnail(ctx);
                self.tab == Tab::History
            }
            Msg::Open(id) => {
                let Some(session) = &self.session else {
                    return false;
                };
                let token = session.token.clone();
                self.pause();
                self.open = Some((id, None));
                self.replay = Replay::new(0);
                ctx.link()
                    .send_future(async move { Msg::Opened(id, net::run(&token, id).await) });
                true
            }
            Msg::Opened(id, result) => {
                if self.open.as_ref().map(|(open, _)| *open) != Some(id) {
                    return false;
                }
                let shown = match result {
                    Ok(detail) => {
                        self.replay = Replay::new(detail.path.len());
                        Shown::of(detail)
                            .map(Rc::new)
                            .ok_or_else(|| "This run's path fits on no map.".to_string())
                    }
                    Err(CallError::Unauthorized(why)) => {
                        self.end_session(Some(why));
                        return true;
                    }
                    Err(e) => Err(e.sentence()),
                };
                self.open = Some((id, Some(shown)));
                true
            }
            Msg::Back => {
                self.pause();
                self.open = None;
                self.next_thumbnail(ctx);
                true
            }
            Msg::Seek(step) => {
                self.replay.seek(step);
                true
            }
            Msg::PlayPause => {
                self.replay.play_pause();
                if self.replay.playing {
                    let link = ctx.link().clone();
                    let frames = Interval::new(FRAME_MS, move || link.send_message(Msg::Frame));
                    self.player = Some((frames, precise_ms()));
                } else {
                    self.player = None;
                }
                true
            }
            Msg::Speed(speed) => {
                self.replay.set_speed(speed);
                true
            }
            Msg::Frame => {
                let Some((_, last)) = self.player.as_mut() else {
                    return false;
                };
                let now = precise_ms();
                let ms = now - *last;
                *last = now;
                let moved = self.replay.advance(ms);
                if !self.replay.playing {
                    self.player = None;
                    return true;
                }
                moved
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
                progress: self.working.as_ref().map(preview::Working::progress),
                compute_ms: self.preview_ms,
                resized: self.resized,
            }),
            Tab::History => match &self.open {
                Some((id, shown)) => run_page(&replay_page::Props {
                    id: *id,
                    shown: shown.as_ref(),
                    replay: &self.replay,
                    resized: self.resized,
                    on_back: link.callback(|()| Msg::Back),
                    on_seek: link.callback(Msg::Seek),
                    on_play_pause: link.callback(|()| Msg::PlayPause),
                    on_speed: link.callback(Msg::Speed),
                }),
                None => history_tab(&history_list::Props {
                    runs: &self.runs,
                    on_open: link.callback(Msg::Open),
                    on_more: link.callback(|()| Msg::More),
                }),
            },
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

    /// Asks for a page of the history: the newest, or those older than `before`.
    fn fetch_runs(&self, ctx: &Context<Self>, before: Option<i64>) {
        let Some(session) = &self.session else {
            return;
        };
        let token = session.token.clone();
        ctx.link()
            .send_future(async move { Msg::Runs(net::runs(&token, before, history::PAGE).await) });
    }

    /// Fetches the next listed run's map for its picture, one at a time and only while the
    /// list is shown, so the requests stay as few as the runs listed.
    fn next_thumbnail(&mut self, ctx: &Context<Self>) {
        if self.tab != Tab::History || self.open.is_some() {
            return;
        }
        let Some(session) = &self.session else {
            return;
        };
        let Some(id) = self.runs.next_map() else {
            return;
        };
        let token = session.token.clone();
        ctx.link()
            .send_future(async move { Msg::Thumbnail(id, net::run(&token, id).await) });
    }

    /// Stops a playing replay where it is.
    fn pause(&mut self) {
        self.player = None;
        self.replay.playing = false;
    }

    /// Works out the preview for about a frame's time, then lets the browser draw and answer
    /// the user before the next slice.
    fn preview_slice(&mut self, ctx: &Context<Self>) {
        let Some(working) = &mut self.working else {
            return;
        };
        let started = precise_ms();
        let done = loop {
            if let Some(done) = working.advance(PREVIEW_STEPS) {
                break Some(done);
            }
            if precise_ms() - started >= PREVIEW_SLICE_MS {
                break None;
            }
        };
        self.preview_ms += precise_ms() - started;
        match done {
            Some(done) => {
                self.preview = Some(done.map(Rc::new));
                self.working = None;
            }
            None => {
                let link = ctx.link().clone();
                self.next_slice = Some(Timeout::new(0, move || {
                    link.send_message(Msg::PreviewSlice)
                }));
            }
        }
    }

    /// Drops a preview still being worked out, with its next slice.
    fn stop_preview(&mut self) {
        self.working = None;
        self.next_slice = None;
    }

    fn end_session(&mut self, why: Option<String>) {
        Session::forget();
        self.session = None;
        self.generation.set(self.generation.get() + 1);
        self.retry = None;
        self.live = Live::default();
        self.preview = None;
        self.stop_preview();
        self.runs = Runs::default();
        self.open = None;
        self.pause();
        self.tab = Tab::Live;
        self.command_error = None;
        self.login_error = why;
    }
}
