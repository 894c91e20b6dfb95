//! The history against the real `ddr serve` and its SQLite file: a run's record and its events
//! survive a restart, even a SIGKILL mid-run, and the history routes answer as documented.

use super::security::{add_user, folder, open_socket, post, serve, token, Gateway, Socket};
use crate::support::{calm_room, error_code, my_turn, within};
use futures_util::StreamExt;
use shared::api::{ErrorCode, EventsPage, RunDetail, RunExport, RunsPage, ServerMessage};
use shared::state::{Phase, State};
use shared::{Heading, Pose, Tile};
use std::path::Path;
use std::time::Duration;
use tokio_tungstenite::tungstenite::Message;

/// The gateway's own copy of the state, kept current from the WebSocket.
struct Follower {
    socket: Socket,
    seq: u64,
    state: Option<State>,
}

impl Follower {
    async fn connect(gateway: &Gateway, token: &str) -> Follower {
        Follower {
            socket: open_socket(gateway, token).await,
            seq: 0,
            state: None,
        }
    }

    /// Reads the socket until the state satisfies `done`; returns it.
    async fn until(&mut self, what: &str, done: impl Fn(&State) -> bool) -> State {
        within(what, async {
            loop {
                if let Some(state) = self.state.as_ref().filter(|s| done(s)) {
                    return state.clone();
                }
                let message = self.socket.next().await.expect("the socket is open");
                let Ok(Message::Text(text)) = message else {
                    continue;
                };
                match serde_json::from_str::<ServerMessage>(&text).unwrap() {
                    ServerMessage::Snapshot { seq, state } => {
                        self.seq = seq;
                        self.state = Some(*state);
                    }
                    ServerMessage::Update { seq, update } if seq > self.seq => {
                        self.seq = seq;
                        if let Some(state) = &mut self.state {
                            state.apply(&update, 200);
                        }
                    }
                    _ => {}
                }
            }
        })
        .await
    }
}

async fn get<T: serde::de::DeserializeOwned>(gateway: &Gateway, path: &str, token: &str) -> T {
    let response = reqwest::Client::new()
        .get(gateway.url(path))
        .bearer_auth(token)
        .send()
        .await
        .unwrap();
    assert_eq!(response.status(), 200, "{path}");
    response.json().await.unwrap()
}

/// Asks until the history holds what `done` wants: the writer commits a moment after the
/// state is published, and nothing announces the commit. Bounded by `within`.
async fn until_recorded(
    gateway: &Gateway,
    token: &str,
    what: &str,
    done: impl Fn(&RunsPage) -> bool,
) -> RunsPage {
    within(what, async {
        loop {
            let page: RunsPage = get(gateway, "/api/runs", token).await;
            if done(&page) {
                return page;
            }
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
    })
    .await
}

fn env(room: &Path) -> Vec<(&'static str, String)> {
    vec![
        ("DDR_ROOM__CONFIG", room.display().to_string()),
        ("DDR_TIME_SCALE", "4".into()),
    ]
}

fn serve_with(dir: &Path, env: &[(&'static str, String)]) -> Gateway {
    let env: Vec<(&str, &str)> = env.iter().map(|(k, v)| (*k, v.as_str())).collect();
    serve(dir, &env)
}

/// Starts a run and waits until it has cleaned `tiles` tiles; the state then.
async fn clean_some(follower: &mut Follower, gateway: &Gateway, token: &str, tiles: usize) {
    follower
        .until("START to be possible", |s| {
            s.conditions.refusals(&s.settings).is_empty()
        })
        .await;
    assert_eq!(post(gateway, "/api/clean/start", token).await, 202);
    follower
        .until("some tiles cleaned", |s| {
            s.run.phase == Phase::Cleaning && s.map.count(Tile::Cleaned) >= tiles
        })
        .await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_run_and_its_events_survive_restarts_of_the_real_binary_even_a_sigkill() {
    let _turn = my_turn().await;
    let dir = folder("history");
    let olga = add_user(&dir, "olga", "operator");
    let vic = add_user(&dir, "vic", "viewer");
    let env = env(&calm_room(&dir));
    let gateway = serve_with(&dir, &env);
    let operator = token(&gateway, "olga", &olga).await;
    let viewer = token(&gateway, "vic", &vic).await;

    // A run, stopped by its operator.
    let mut follower = Follower::connect(&gateway, &viewer).await;
    clean_some(&mut follower, &gateway, &operator, 4).await;
    assert_eq!(post(&gateway, "/api/clean/stop", &operator).await, 202);
    let ended = follower
        .until("the run to end", |s| s.run.phase == Phase::Ended)
        .await;
    let page = until_recorded(&gateway, &viewer, "the run's end to be recorded", |p| {
        p.runs.first().is_some_and(|r| r.outcome.is_some())
    })
    .await;
    assert_eq!(page.runs.len(), 1);
    assert_eq!(page.next_before, None);
    let run = page.runs[0].clone();
    assert_eq!(run.started_by, "olga");
    assert_eq!(run.outcome.as_deref(), Some("stopped"));
    assert_eq!(run.reason.as_deref(), Some("stopped by olga"));
    assert_eq!(run.actions, ended.run.actions);
    assert_eq!(run.bumps, ended.run.bumps);
    assert_eq!(run.tiles_cleaned as usize, ended.map.count(Tile::Cleaned));
    assert_eq!(
        run.duration_ms,
        Some(ended.run.ended_at_ms.unwrap() - ended.run.started_at_ms.unwrap())
    );
    let started = chrono::DateTime::parse_from_rfc3339(&run.started_at).unwrap();
    let finished = chrono::DateTime::parse_from_rfc3339(run.ended_at.as_deref().unwrap()).unwrap();
    assert!(
        started < finished,
        "{} to {:?}",
        run.started_at,
        run.ended_at
    );

    let detail: RunDetail = get(&gateway, &format!("/api/runs/{}", run.id), &viewer).await;
    assert_eq!(detail.summary, run);
    assert_eq!(detail.map.as_ref(), Some(&ended.map));
    assert_eq!(detail.path.first(), Some(&Pose::new(0, 0, Heading::North)));
    assert_eq!(detail.path.last(), Some(&ended.pose));
    assert!(detail.path.len() > 4, "{:?}", detail.path);

    let export: RunExport = get(
        &gateway,
        &format!("/api/runs/{}/export?format=json", run.id),
        &viewer,
    )
    .await;
    assert_eq!(export.run, detail);
    let texts: Vec<&str> = export
        .events
        .iter()
        .map(|e| e.entry.text.as_str())
        .collect();
    assert_eq!(
        texts.first(),
        Some(&"cleaning started by olga"),
        "{texts:?}"
    );
    assert_eq!(texts.last(), Some(&"cleaning ended: stopped by olga"));
    let csv = reqwest::Client::new()
        .get(gateway.url(&format!("/api/runs/{}/export?format=csv", run.id)))
        .bearer_auth(&viewer)
        .send()
        .await
        .unwrap();
    assert_eq!(csv.status(), 200);
    assert!(csv.headers()["content-disposition"]
        .to_str()
        .unwrap()
        .contains(&format!("run-{}.csv", run.id)));
    let csv = csv.text().await.unwrap();
    let lines: Vec<&str> = csv.lines().collect();
    assert_eq!(lines[..2], ["step,x,y,heading", "0,0,0,N"]);
    assert_eq!(lines.len(), detail.path.len() + 1);

    // Bad parameters are the usual 400; an unknown run is 404; no token is 401.
    for path in [
        "/api/runs?limit=0",
        "/api/runs?limit=201",
        "/api/runs?limit=ten",
        "/api/runs?before=-1",
        "/api/runs?page=2",
        "/api/events?limit=0",
        "/api/runs/abc",
        "/api/runs/1/export?format=xml",
    ] {
        let response = reqwest::Client::new()
            .get(gateway.url(path))
            .bearer_auth(&viewer)
            .send()
            .await
            .unwrap();
        let body = error_code(response, 400).await;
        assert_eq!(body.error, ErrorCode::BadRequest, "{path}");
        assert!(!body.message.is_empty(), "{path}");
    }
    let response = reqwest::Client::new()
        .get(gateway.url("/api/runs/999999"))
        .bearer_auth(&viewer)
        .send()
        .await
        .unwrap();
    assert_eq!(error_code(response, 404).await.error, ErrorCode::NotFound);
    let response = reqwest::get(gateway.url("/api/runs")).await.unwrap();
    assert_eq!(
        error_code(response, 401).await.error,
        ErrorCode::Unauthorized
    );

    // Killed and started again: the run and its events are as they were.
    let gateway = gateway.restart(
        &env.iter()
            .map(|(k, v)| (*k, v.as_str()))
            .collect::<Vec<_>>(),
    );
    let operator = token(&gateway, "olga", &olga).await;
    let viewer = token(&gateway, "vic", &vic).await;
    let again: RunDetail = get(&gateway, &format!("/api/runs/{}", run.id), &viewer).await;
    assert_eq!(again, detail);
    let events: EventsPage = get(&gateway, "/api/events?limit=200", &viewer).await;
    assert!(events
        .events
        .iter()
        .any(|e| e.run == Some(run.id) && e.entry.text == "cleaning ended: stopped by olga"));
    assert!(
        events.events.windows(2).all(|w| w[0].id > w[1].id),
        "newest first"
    );

    // Killed in the middle of a second run: every event published more than a second before
    // the kill is kept, and the run is kept as interrupted.
    let mut follower = Follower::connect(&gateway, &viewer).await;
    clean_some(&mut follower, &gateway, &operator, 3).await;
    // Long enough into the run that some of its events are over a second old and its path
    // has gone out in a chunk or two.
    let seen = follower
        .until("the run to be 1.5 s old and 50 actions long", |s| {
            s.run.actions >= 50
                && s.events
                    .iter()
                    .any(|e| e.text.starts_with("cleaning started") && e.wall_ms + 1500 <= now_ms())
        })
        .await;
    let killed_at = now_ms();
    let gateway = gateway.restart(
        &env.iter()
            .map(|(k, v)| (*k, v.as_str()))
            .collect::<Vec<_>>(),
    );
    let viewer = token(&gateway, "vic", &vic).await;
    let page: RunsPage = get(&gateway, "/api/runs", &viewer).await;
    assert_eq!(page.runs.len(), 2);
    assert_eq!(page.runs[0].outcome.as_deref(), Some("interrupted"));
    assert_eq!(page.runs[1], run);
    let kept: EventsPage = get(&gateway, "/api/events?limit=200", &viewer).await;
    for event in seen.events.iter().filter(|e| e.wall_ms + 1000 <= killed_at) {
        assert!(
            kept.events.iter().any(|k| k.entry == *event),
            "{event:?} was lost"
        );
    }
    let cut: RunDetail = get(&gateway, &format!("/api/runs/{}", page.runs[0].id), &viewer).await;
    assert!(cut.path.len() >= 32, "{:?}", cut.path);
    assert_eq!(cut.path[0], Pose::new(0, 0, Heading::North));
    assert_eq!(cut.map, None);
    let interrupted: Vec<_> = kept
        .events
        .iter()
        .filter(|e| e.run == Some(page.runs[0].id))
        .collect();
    assert!(
        interrupted
            .iter()
            .any(|e| e.entry.text == "cleaning started by olga"),
        "{interrupted:?}"
    );
}

/// The wall clock, ms since the Unix epoch, as events are stamped.
fn now_ms() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_millis() as u64)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn with_the_history_off_the_event_log_pages_from_memory_and_runs_are_404() {
    let _turn = my_turn().await;
    let dir = crate::support::temp_dir("history-off");
    let mut config = crate::support::web_config(crate::support::calm_config(&dir), &dir);
    config.history.enabled = false;
    let system = gateway::testing::serve::System::start(config)
        .await
        .unwrap();
    let web = crate::support::start_web(&system).await;
    let token = web.token(&web.viewer).await;
    let auth = Some(token.as_str());
    let response = web.get("/api/runs", auth).await;
    let body = error_code(response, 404).await;
    assert!(body.message.contains("history is off"), "{}", body.message);
    let page: EventsPage = web
        .get("/api/events?limit=1", auth)
        .await
        .json()
        .await
        .unwrap();
    assert_eq!(page.events.len(), 1);
    let older = page.next_before.expect("more than one event");
    let next: EventsPage = web
        .get(&format!("/api/events?limit=200&before={older}"), auth)
        .await
        .json()
        .await
        .unwrap();
    assert!(next.events.iter().all(|e| e.id < older));
    assert!(next
        .events
        .iter()
        .any(|e| e.entry.text == "gateway started"));
    assert!(!dir.join(gateway::testing::history::FILE_NAME).exists());
    web.server.shutdown().await;
    system.shutdown().await;
}

/// `ddr serve` with `file` as its history: its exit status and what it said.
fn serve_refused(dir: &Path) -> (std::process::ExitStatus, String) {
    let output = std::process::Command::new(env!("CARGO_BIN_EXE_ddr"))
        .current_dir(dir)
        .args(["serve", "--listen", "127.0.0.1:0"])
        .env("DDR_MQTT__EMBEDDED_LISTEN", "127.0.0.1:0")
        .env("NO_COLOR", "1")
        .stdin(std::process::Stdio::null())
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped())
        .output()
        .expect("ddr serve runs");
    (
        output.status,
        String::from_utf8_lossy(&output.stderr).into_owned(),
    )
}

#[test]
fn the_real_binary_refuses_a_corrupt_or_newer_history_and_leaves_it_untouched() {
    let dir = folder("history-refused");
    let file = dir
        .join("data/maps")
        .join(gateway::testing::history::FILE_NAME);
    std::fs::create_dir_all(file.parent().unwrap()).unwrap();
    let garbage: Vec<u8> = (0..10_000u32).map(|i| (i * 13 % 255) as u8).collect();
    std::fs::write(&file, &garbage).unwrap();
    let (status, said) = serve_refused(&dir);
    assert!(!status.success(), "{said}");
    assert!(said.contains("cannot open the history"), "{said}");
    assert!(said.contains("left untouched"), "{said}");
    assert_eq!(std::fs::read(&file).unwrap(), garbage);

    std::fs::remove_file(&file).unwrap();
    {
        let conn = rusqlite::Connection::open(&file).unwrap();
        conn.execute_batch("CREATE TABLE later (x); PRAGMA user_version = 99;")
            .unwrap();
    }
    let newer = std::fs::read(&file).unwrap();
    let (status, said) = serve_refused(&dir);
    assert!(!status.success(), "{said}");
    assert!(said.contains("schema version 99, newer"), "{said}");
    assert_eq!(std::fs::read(&file).unwrap(), newer);
    assert!(
        !dir.join("data/users.toml").exists(),
        "refused before anything else started"
    );
}
