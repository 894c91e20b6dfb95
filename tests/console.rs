//! The console end to end in a real headless Chromium, driven over WebDriver (Debian's
//! `chromium` and `chromium-driver`): the bundle `cargo xtask console` builds, served by the
//! `ddr serve` binary with its embedded defaults in scaled time.
//!
//! R-Auth (login, wrong password, throttling, a refused token, logout), R-Start, R-Stop,
//! R-BlinkHue (the lamp indicator follows the lamp) and R-NoManual (a viewer has no START,
//! nobody has more than START and STOP), on a desktop and at a phone's 360×640; the gateway
//! going away and coming back (and the console opened again meanwhile, from what its service
//! worker kept); the manifest; the run card first on a phone; the History tab (the run just
//! stopped listed with its outcome, its path replayed over its map); the live state through a proxy
//! that, like `trunk serve`'s,
//! upgrades the WebSocket without echoing its subprotocol. Screenshots go to
//! `target/screenshots/`. Waits are MutationObservers in the page, not sleeps.

mod support;

use fantoccini::{Client, ClientBuilder, Locator};
use serde_json::{json, Value};
use std::io::{BufRead, BufReader, Write};
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;

const CHROMIUM: &str = "/usr/bin/chromium";
const CHROMEDRIVER: &str = "/usr/bin/chromedriver";
/// The console's colour for a cleaned tile, as canvas pixels read it back.
const CLEANED_RGB: [u8; 3] = [0x3f, 0xa6, 0x6b];

/// A child process that is killed with the test, pass or fail.
struct Killed(Child);

impl Drop for Killed {
    fn drop(&mut self) {
        self.0.kill().ok();
        self.0.wait().ok();
    }
}

fn target_dir() -> PathBuf {
    // CARGO_TARGET_TMPDIR is `<target>/tmp`.
    let tmp = Path::new(env!("CARGO_TARGET_TMPDIR"));
    tmp.parent().unwrap_or(tmp).to_path_buf()
}

/// The console, built once for every test here.
fn bundle() -> PathBuf {
    static BUILT: std::sync::OnceLock<PathBuf> = std::sync::OnceLock::new();
    BUILT
        .get_or_init(|| {
            let out = support::temp_dir("console-bundle");
            build_console(&out);
            out
        })
        .clone()
}

/// Builds the console with `cargo xtask console` into `out`. The nested cargo gets a target
/// folder of its own so it never waits on the one running tests.
fn build_console(out: &Path) {
    let cargo = option_env!("CARGO").unwrap_or("cargo");
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let status = Command::new(cargo)
        .current_dir(&root)
        .env("CARGO_TARGET_DIR", target_dir().join("console-build"))
        .args([
            "run",
            "--quiet",
            "--package",
            "xtask",
            "--",
            "console",
            "--out",
        ])
        .arg(out)
        .status()
        .expect("cargo runs");
    assert!(status.success(), "cargo xtask console failed");
    assert!(out.join("index.html").is_file());
}

/// `ddr user add` for each user, then `ddr serve` in `dir` on `listen`, with `env` on top of
/// the defaults; its address.
fn start_gateway(
    dir: &Path,
    bundle: &Path,
    listen: &str,
    users: &[(&str, &str, &str)],
    env: &[(&str, &str)],
) -> (Killed, String) {
    let ddr = env!("CARGO_BIN_EXE_ddr");
    for (name, role, password) in users {
        let mut add = Command::new(ddr)
            .current_dir(dir)
            .args(["user", "add", name, "--role", role, "--password-stdin"])
            .stdin(Stdio::piped())
            .spawn()
            .expect("ddr user add runs");
        let mut stdin = add.stdin.take().expect("stdin");
        writeln!(stdin, "{password}").expect("password written");
        drop(stdin);
        assert!(add.wait().expect("ddr user add ends").success());
    }
    let mut serve = Command::new(ddr)
        .current_dir(dir)
        .args(["serve", "--time-scale", "4", "--listen", listen])
        .env("DDR_MQTT__EMBEDDED_LISTEN", "127.0.0.1:0")
        .env("DDR_WEB__STATIC_DIR", bundle)
        .env("NO_COLOR", "1")
        .env("RUST_LOG", "info,rumqttd=off")
        .envs(env.iter().copied())
        .stderr(Stdio::piped())
        .spawn()
        .expect("ddr serve runs");
    let stderr = serve.stderr.take().expect("stderr");
    let mut file = std::fs::File::create(dir.join("ddr.log")).ok();
    let address = support::follow_serve_log(stderr, move |line| {
        if let Some(f) = file.as_mut() {
            writeln!(f, "{line}").ok();
        }
    });
    let addr = address
        .recv_timeout(support::PATIENCE)
        .expect("ddr serve reports its address");
    let addr: SocketAddr = addr.parse().expect("an address");
    (Killed(serve), format!("http://{addr}"))
}

fn start_chromedriver() -> (Killed, String) {
    let port = support::free_port();
    let mut child = Command::new(CHROMEDRIVER)
        .arg(format!("--port={port}"))
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .expect("chromedriver runs");
    let stdout = child.stdout.take().expect("stdout");
    let (ready, started) = mpsc::channel();
    std::thread::spawn(move || {
        for line in BufReader::new(stdout).lines().map_while(Result::ok) {
            if line.contains("started successfully") {
                ready.send(()).ok();
            }
        }
    });
    started
        .recv_timeout(support::PATIENCE)
        .expect("chromedriver starts");
    (Killed(child), format!("http://127.0.0.1:{port}"))
}

/// A browser session: a desktop window, or a phone's screen with touch.
async fn browser(driver: &str, phone: bool) -> Client {
    let mut options = json!({
        "binary": CHROMIUM,
        "args": ["--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
                 "--window-size=1280,900", "--hide-scrollbars"],
    });
    if phone {
        options["mobileEmulation"] = json!({
            "deviceMetrics": {"width": 360, "height": 640, "pixelRatio": 2.0, "touch": true}
        });
    }
    let caps = json!({"browserName": "chrome", "goog:chromeOptions": options});
    let Value::Object(caps) = caps else {
        unreachable!("a JSON object")
    };
    let connector = hyper_util::client::legacy::connect::HttpConnector::new();
    ClientBuilder::new(connector)
        .capabilities(caps)
        .connect(driver)
        .await
        .expect("a WebDriver session")
}

/// Waits until the JavaScript expression `condition` holds in the page, checking again on
/// every change to the DOM.
async fn until(client: &Client, what: &str, condition: &str) {
    let script = format!(
        r#"const done = arguments[arguments.length - 1];
        const check = () => {{ try {{ return !!({condition}); }} catch (e) {{ return false; }} }};
        if (check()) {{ done(true); return; }}
        const seen = new MutationObserver(() => {{ if (check()) {{ seen.disconnect(); done(true); }} }});
        seen.observe(document, {{subtree: true, childList: true, attributes: true, characterData: true}});"#
    );
    match client.execute_async(&script, vec![]).await {
        Ok(Value::Bool(true)) => {}
        other => {
            let shot = screenshot(client, &format!("failed-{}", what.replace(' ', "-"))).await;
            panic!(
                "waiting for {what}: {other:?} (screenshot {})",
                shot.display()
            );
        }
    }
}

async fn screenshot(client: &Client, name: &str) -> PathBuf {
    let dir = target_dir().join("screenshots");
    std::fs::create_dir_all(&dir).ok();
    let path = dir.join(format!("{name}.png"));
    if let Ok(png) = client.screenshot().await {
        std::fs::write(&path, png).ok();
    }
    path
}

async fn js(client: &Client, script: &str) -> Value {
    client
        .execute(script, vec![])
        .await
        .expect("the script runs")
}

async fn log_in(client: &Client, name: &str, password: &str) {
    let user = client
        .wait()
        .at_most(support::PATIENCE)
        .for_element(Locator::Css("#username"))
        .await
        .expect("the login form");
    user.clear().await.expect("clear");
    user.send_keys(name).await.expect("type the user");
    let pass = client
        .find(Locator::Css("#password"))
        .await
        .expect("password");
    pass.clear().await.expect("clear");
    pass.send_keys(password).await.expect("type the password");
    click(client, "#login").await;
}

/// Clicks the element `css` names.
async fn click(client: &Client, css: &str) {
    client
        .find(Locator::Css(css))
        .await
        .unwrap_or_else(|e| panic!("{css} is on the page: {e}"))
        .click()
        .await
        .unwrap_or_else(|e| panic!("{css} takes a click: {e}"));
}

/// The text of the element with this id, empty if there is none.
async fn text(client: &Client, id: &str) -> String {
    let found = js(
        client,
        &format!("const e = document.getElementById('{id}'); return e ? e.textContent : '';"),
    )
    .await;
    found.as_str().unwrap_or_default().to_string()
}

fn cleaned_pixels_script() -> String {
    let [r, g, b] = CLEANED_RGB;
    format!(
        "const c = document.getElementById('map'); if (!c) return 0;
         const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data; let n = 0;
         for (let i = 0; i < d.length; i += 4) if (d[i] === {r} && d[i+1] === {g} && d[i+2] === {b}) n++;
         return n;"
    )
}

fn chromium_here() -> bool {
    let here = Path::new(CHROMIUM).exists() && Path::new(CHROMEDRIVER).exists();
    if !here {
        assert!(
            std::env::var_os("CI").is_none(),
            "CI must install chromium and chromium-driver"
        );
        eprintln!(
            "skipped: install chromium and chromium-driver to run the console's browser test"
        );
    }
    here
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn r_auth_r_start_r_stop_r_blink_hue_r_no_manual_the_console_in_a_real_browser() {
    if !chromium_here() {
        return;
    }
    let _turn = support::my_turn().await;
    let dir = support::temp_dir("console-e2e");
    let bundle = bundle();
    let (gateway, base) = start_gateway(
        &dir,
        &bundle,
        "127.0.0.1:0",
        &[
            ("olga", "operator", "olga-secret-1"),
            ("vic", "viewer", "vic-secret-1"),
        ],
        &[],
    );
    let (_driver, driver) = start_chromedriver();

    // ---- Desktop, as the operator.
    let desk = browser(&driver, false).await;
    desk.goto(&base).await.expect("the console loads");
    log_in(&desk, "olga", "not-the-password").await;
    until(
        &desk,
        "the wrong-password error",
        "document.getElementById('login-error')",
    )
    .await;
    assert_eq!(
        text(&desk, "login-error").await,
        "Wrong user name or password."
    );
    screenshot(&desk, "desktop-login-wrong-password").await;

    log_in(&desk, "olga", "olga-secret-1").await;
    until(&desk, "the map", "document.getElementById('map')").await;
    let who = text(&desk, "who").await;
    assert!(who.contains("olga") && who.contains("operator"), "{who}");
    // Every condition turns green once the sensors and sonar1 have reported; then START is
    // possible, and only then.
    until(
        &desk,
        "START to be possible",
        "!document.getElementById('start').disabled",
    )
    .await;
    for id in ["cond-temperature", "cond-time", "cond-robot", "cond-start"] {
        let ok = js(
            &desk,
            &format!("return document.getElementById('{id}').dataset.ok"),
        )
        .await;
        assert_eq!(ok, json!("true"), "{id}");
    }
    assert_eq!(
        js(&desk, "return document.getElementById('stop').disabled").await,
        json!(true)
    );
    let legend = js(
        &desk,
        "return document.querySelector('.legend').textContent",
    )
    .await;
    for name in [
        "not cleaned",
        "cleaned",
        "obstacle",
        "detected",
        "rechecking",
    ] {
        assert!(
            legend.as_str().is_some_and(|l| l.contains(name)),
            "legend: {name}"
        );
    }
    assert_eq!(js(&desk, &cleaned_pixels_script()).await, json!(0));
    screenshot(&desk, "desktop-ready").await;

    // Record every change of the lamp indicator from here on.
    js(
        &desk,
        "window.lamp = []; const note = () => { const l = document.getElementById('lamp');
         if (l && window.lamp[window.lamp.length - 1] !== l.dataset.on) window.lamp.push(l.dataset.on); };
         note(); new MutationObserver(note).observe(document, {subtree: true, attributes: true, childList: true});",
    )
    .await;
    click(&desk, "#start").await;
    until(
        &desk,
        "the run to start",
        "document.getElementById('run-state').dataset.phase === 'cleaning'",
    )
    .await;
    until(
        &desk,
        "the progress bar to move",
        "Number(document.getElementById('progress').getAttribute('aria-valuenow')) >= 4",
    )
    .await;
    until(
        &desk,
        "the lamp to blink on, off and on",
        "window.lamp.join(',').includes('true,false,true')",
    )
    .await;
    let clean_pixels = js(&desk, &cleaned_pixels_script()).await;
    assert!(
        clean_pixels.as_u64().is_some_and(|n| n > 100),
        "tiles turned clean on the canvas: {clean_pixels}"
    );
    assert_eq!(
        js(&desk, "return document.getElementById('start').disabled").await,
        json!(true)
    );
    screenshot(&desk, "desktop-cleaning").await;

    click(&desk, "#stop").await;
    until(
        &desk,
        "the run to end",
        "document.getElementById('run-state').dataset.phase === 'ended'",
    )
    .await;
    assert_eq!(text(&desk, "run-state").await, "Ended: stopped by olga");
    until(
        &desk,
        "the lamp to go off",
        "document.getElementById('lamp').dataset.on === 'false'",
    )
    .await;
    let events = text(&desk, "events").await;
    assert!(events.contains("olga"), "{events}");
    // Event times are the time of day, the browser's own within minutes.
    until(
        &desk,
        "the newest event's time of day",
        "(() => { const t = document.querySelector('#events time').textContent; \
          if (!/^\\d\\d:\\d\\d:\\d\\d$/.test(t)) return false; \
          const [h, m, s] = t.split(':').map(Number); const d = new Date(); \
          const diff = Math.abs(d.getHours() * 3600 + d.getMinutes() * 60 + d.getSeconds() \
            - (h * 3600 + m * 60 + s)); \
          return diff < 300 || diff > 86100; })()",
    )
    .await;
    screenshot(&desk, "desktop-stopped").await;

    // The map preview: the cleaner's path over the saved map (none yet: an empty room).
    click(&desk, "#tab-preview").await;
    until(
        &desk,
        "the preview",
        "document.getElementById('preview-summary')",
    )
    .await;
    let summary = text(&desk, "preview-summary").await;
    assert!(summary.starts_with("87 actions"), "{summary}");
    screenshot(&desk, "desktop-preview").await;

    // History: the run just stopped comes first, with its outcome. The history is written
    // behind the live state, so the tab is opened again (it lists afresh) until it is there.
    let mut listed = String::new();
    for _ in 0..20 {
        click(&desk, "#tab-history").await;
        until(
            &desk,
            "the history's first page",
            "document.querySelector('#runs[data-loading=\"false\"]') \
             || document.getElementById('history-error')",
        )
        .await;
        listed = js(
            &desk,
            "const r = document.querySelector('#runs li'); \
             return r ? r.dataset.outcome + '|' + r.textContent : ''",
        )
        .await
        .as_str()
        .unwrap_or_default()
        .to_string();
        if listed.starts_with("stopped|") {
            break;
        }
    }
    assert!(listed.starts_with("stopped|"), "{listed}");
    assert!(
        listed.contains("stopped by olga") && listed.contains("started by olga"),
        "{listed}"
    );
    // Its small map follows the list.
    until(
        &desk,
        "the run's map picture",
        "document.querySelector('#runs li canvas')",
    )
    .await;
    screenshot(&desk, "desktop-history").await;

    // Its page: the scrubber moves the robot drawn over the map along the path.
    click(&desk, "#runs li button").await;
    until(
        &desk,
        "the run's replay",
        "document.getElementById('replay') && document.getElementById('scrubber')",
    )
    .await;
    let outcome = text(&desk, "run-outcome").await;
    assert_eq!(outcome, "stopped by olga");
    let robot = "return document.getElementById('replay').dataset.robot";
    let first = js(&desk, robot).await;
    assert_eq!(
        js(
            &desk,
            "return document.getElementById('replay').dataset.step"
        )
        .await,
        json!("0")
    );
    let last = js(
        &desk,
        "return Number(document.getElementById('scrubber').max)",
    )
    .await
    .as_u64()
    .expect("the scrubber's last step");
    assert!(last >= 3, "the path has the run's steps: {last}");
    js(
        &desk,
        "const s = document.getElementById('scrubber'); s.value = s.max;
         s.dispatchEvent(new Event('input', {bubbles: true}));",
    )
    .await;
    until(
        &desk,
        "the robot at the last step",
        &format!("document.getElementById('replay').dataset.step === '{last}'"),
    )
    .await;
    let moved = js(&desk, robot).await;
    assert_ne!(first, moved, "the robot drawn moved along the path");
    let caption = text(&desk, "replay-step").await;
    assert!(
        caption.starts_with(&format!("Step {last} of {last}: at (")),
        "{caption}"
    );
    screenshot(&desk, "desktop-replay").await;
    // Played at 16× from the end, it starts over and runs through every step by itself.
    js(
        &desk,
        "window.steps = new Set(); const c = document.getElementById('replay');
         new MutationObserver(() => window.steps.add(c.dataset.step))
             .observe(c, {attributes: true, attributeFilter: ['data-step']});",
    )
    .await;
    click(&desk, "#speed-16").await;
    click(&desk, "#play").await;
    until(
        &desk,
        "the replay to play to the end",
        &format!(
            "window.steps.has('0') && document.getElementById('replay').dataset.step === '{last}' \
             && document.getElementById('play').textContent === 'Play'"
        ),
    )
    .await;
    let seen = js(&desk, "return window.steps.size").await;
    assert!(
        seen.as_u64().is_some_and(|n| n >= 3),
        "steps drawn on the way: {seen}"
    );
    click(&desk, "#back").await;
    until(&desk, "the list again", "document.getElementById('runs')").await;

    // A token the gateway does not accept brings the login back.
    js(
        &desk,
        "const s = JSON.parse(sessionStorage.getItem('ddr.session'));
         s.token = s.token.slice(0, -4) + 'AAAA'; sessionStorage.setItem('ddr.session', JSON.stringify(s));",
    )
    .await;
    desk.refresh().await.expect("reload");
    until(
        &desk,
        "the login after a refused token",
        "document.getElementById('login-error')",
    )
    .await;
    assert!(js(&desk, "return document.getElementById('map')")
        .await
        .is_null());
    desk.close().await.expect("close the desktop browser");

    // ---- A phone, as a viewer: everything but START and STOP.
    let phone = browser(&driver, true).await;
    phone.goto(&base).await.expect("the console loads");
    log_in(&phone, "vic", "vic-secret-1").await;
    until(
        &phone,
        "the map on the phone",
        "document.getElementById('map')",
    )
    .await;
    until(
        &phone,
        "the run's state",
        "document.getElementById('run-state').dataset.phase === 'ended'",
    )
    .await;
    assert!(phone
        .find_all(Locator::Css("#start"))
        .await
        .expect("query")
        .is_empty());
    assert!(phone
        .find_all(Locator::Css("#stop"))
        .await
        .expect("query")
        .is_empty());
    assert!(
        phone
            .find_all(Locator::Css("#viewer-note"))
            .await
            .expect("query")
            .len()
            == 1
    );
    let width = js(
        &phone,
        "return [window.innerWidth, document.documentElement.scrollWidth]",
    )
    .await;
    assert_eq!(width, json!([360, 360]), "nothing wider than the phone");
    // The run card comes first: on a phone's first screen, above the map.
    let places = js(
        &phone,
        "const run = document.getElementById('run-state').closest('section') \
           .getBoundingClientRect(); \
         const map = document.getElementById('map').getBoundingClientRect(); \
         return [run.bottom <= window.innerHeight, run.top < map.top]",
    )
    .await;
    assert_eq!(
        places,
        json!([true, true]),
        "the run card above the fold and the map"
    );
    let canvas = js(
        &phone,
        "return document.getElementById('map').getBoundingClientRect().width",
    )
    .await;
    assert!(
        canvas.as_f64().is_some_and(|w| w > 250.0 && w <= 360.0),
        "{canvas}"
    );
    let logout_height = js(
        &phone,
        "return document.getElementById('logout').getBoundingClientRect().height",
    )
    .await;
    assert!(
        logout_height.as_f64().is_some_and(|h| h >= 44.0),
        "touch target {logout_height}"
    );
    screenshot(&phone, "phone-viewer").await;

    // A viewer has the History too, and on a phone it fits the screen.
    click(&phone, "#tab-history").await;
    until(
        &phone,
        "the history on the phone",
        "document.querySelector('#runs li[data-outcome=\"stopped\"] canvas')",
    )
    .await;
    let width = js(
        &phone,
        "return [window.innerWidth, document.documentElement.scrollWidth]",
    )
    .await;
    assert_eq!(width, json!([360, 360]), "the history fits the phone");
    screenshot(&phone, "phone-history").await;
    click(&phone, "#tab-live").await;

    // Installable: the manifest says how, and the service worker has kept the console's files.
    let pwa = phone
        .execute_async(
            r#"const done = arguments[arguments.length - 1];
            Promise.all([
              navigator.serviceWorker.ready.then((r) => !!r.active),
              fetch('/manifest.webmanifest').then((r) => r.json()),
              caches.keys(),
            ]).then(([active, m, keys]) => done([active, m.name, m.display,
                m.icons.map((i) => i.sizes), keys.filter((k) => k.startsWith('ddr-shell-')).length]))
              .catch((e) => done(String(e)));"#,
            vec![],
        )
        .await
        .expect("the script runs");
    assert_eq!(
        pwa,
        json!([
            true,
            "ddr console",
            "standalone",
            ["192x192", "512x512", "512x512"],
            1
        ]),
        "manifest and service worker"
    );

    // The gateway goes away: a banner says so. It comes back on the same address: the console
    // reconnects by itself and resynchronises from a fresh snapshot.
    drop(gateway);
    until(
        &phone,
        "the unreachable banner",
        "document.querySelector('#offline.down')",
    )
    .await;
    screenshot(&phone, "phone-gateway-unreachable").await;
    // Opened again with the gateway gone, the console comes from what the service worker kept
    // and says the gateway cannot be reached.
    phone.refresh().await.expect("reload offline");
    until(
        &phone,
        "the kept console, unreachable",
        "document.querySelector('#offline.down')",
    )
    .await;
    let listen = base.trim_start_matches("http://").to_string();
    let (gateway, _) = start_gateway(&dir, &bundle, &listen, &[], &[]);
    until(
        &phone,
        "the console to reconnect",
        "!document.getElementById('offline') && document.getElementById('run-state').dataset.phase === 'idle'",
    )
    .await;
    screenshot(&phone, "phone-reconnected").await;

    // Log out; then wrong passwords until the gateway throttles, which the form says in words.
    click(&phone, "#logout").await;
    let mut throttled = None;
    for _ in 0..8 {
        log_in(&phone, "vic", "a-wrong-guess").await;
        // Submitting clears the last error at once; the answer brings the next one.
        until(
            &phone,
            "the answer to a wrong password",
            "!document.getElementById('login').disabled && document.getElementById('login-error')",
        )
        .await;
        let error = text(&phone, "login-error").await;
        if error.starts_with("Too many attempts") {
            throttled = Some(error);
            break;
        }
        assert_eq!(error, "Wrong user name or password.");
    }
    let throttled = throttled.expect("the gateway throttles wrong passwords");
    assert!(throttled.contains("Try again in"), "{throttled}");
    screenshot(&phone, "phone-login-throttled").await;

    // Gone again: logging in says it cannot be reached.
    drop(gateway);
    log_in(&phone, "vic", "vic-secret-1").await;
    until(
        &phone,
        "the unreachable error",
        "!document.getElementById('login').disabled && document.getElementById('login-error')",
    )
    .await;
    let error = text(&phone, "login-error").await;
    assert!(error.contains("cannot be reached"), "{error}");
    screenshot(&phone, "phone-login-unreachable").await;
    phone.close().await.expect("close the phone browser");
}

/// A gateway for a `side`×`side` room run from `dir`, and a desktop browser logged in as the
/// operator olga with the live map painted. Keep the first two: dropping them stops them.
async fn square_room_as_olga(dir: &Path, side: u16) -> (Killed, Killed, Client) {
    let side = side.to_string();
    let (gateway, base) = start_gateway(
        dir,
        &bundle(),
        "127.0.0.1:0",
        &[("olga", "operator", "olga-secret-1")],
        &[
            ("DDR_CLEANING__WIDTH", side.as_str()),
            ("DDR_CLEANING__HEIGHT", side.as_str()),
        ],
    );
    let (driver, url) = start_chromedriver();
    let desk = browser(&url, false).await;
    desk.goto(&base).await.expect("the console loads");
    log_in(&desk, "olga", "olga-secret-1").await;
    until(
        &desk,
        &format!("the {side}×{side} map"),
        "document.getElementById('map') && document.getElementById('map').dataset.paintMs",
    )
    .await;
    (gateway, driver, desk)
}

/// A saved 40×40 map: the preview's second run looks ahead at every choice, which takes
/// seconds in wasm on a phone, so it is worked out in slices and the page goes on drawing,
/// showing how far it has got. The longest the page went without answering is printed, not
/// judged.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_console_works_out_a_large_saved_maps_preview_in_slices() {
    if !chromium_here() {
        return;
    }
    let _turn = support::my_turn().await;
    let dir = support::temp_dir("console-40");
    // 2×2 boxes every 6 tiles, none in the last rows and columns (the end-point is there).
    let mut map = String::from("ddr-map v1 40x40\n");
    for y in 0..40 {
        for x in 0..40 {
            let boxed = |k: usize| k < 36 && (2..4).contains(&(k % 6));
            map.push(if boxed(x) && boxed(y) { 'x' } else { '0' });
        }
        map.push('\n');
    }
    std::fs::create_dir_all(dir.join("data/maps")).expect("maps folder");
    std::fs::write(dir.join("data/maps/map-40x40.map"), map).expect("saved map");
    let (_gateway, _driver, desk) = square_room_as_olga(&dir, 40).await;
    // Every 10 ms until the preview is drawn: the longest the page went without answering,
    // and whether the progress line was on screen at one of those moments.
    js(
        &desk,
        "window.ticks40 = {gap: 0, progress: false};
         let last = performance.now();
         const tick = setInterval(() => {
             const now = performance.now();
             window.ticks40.gap = Math.max(window.ticks40.gap, now - last);
             last = now;
             const working = document.getElementById('preview-working');
             if (working && working.textContent.includes(' of ')) window.ticks40.progress = true;
             if (document.getElementById('preview-summary')) clearInterval(tick);
         }, 10);",
    )
    .await;
    click(&desk, "#tab-preview").await;
    until(
        &desk,
        "the 40×40 preview",
        "document.getElementById('preview-summary')",
    )
    .await;
    let seen = js(
        &desk,
        "const s = document.getElementById('preview-summary');
         return [s.textContent, s.dataset.computeMs, window.ticks40.gap, window.ticks40.progress];",
    )
    .await;
    let text = seen[0].as_str().unwrap_or_default();
    assert!(
        text.contains("saved obstacles tried"),
        "a second run: {text}"
    );
    assert!(text.contains("the run ends at the end-point"), "{text}");
    assert_eq!(
        seen[3],
        json!(true),
        "the progress was never drawn: {seen:?}"
    );
    eprintln!(
        "40×40 saved map in Chromium: preview worked out in {} ms of slices; meanwhile the page \
         went at most {:.0} ms without answering",
        seen[1],
        seen[2].as_f64().unwrap_or_default()
    );
    desk.close().await.expect("close the browser");
}

/// At 100×100 tiles: how long the live map takes to paint, and the map preview to work out
/// the cleaner's whole path in wasm and paint it. Figures are printed, not judged: this
/// machine is shared, so timing belongs in benchmarks.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_console_draws_and_previews_a_100_by_100_room() {
    if !chromium_here() {
        return;
    }
    let _turn = support::my_turn().await;
    let dir = support::temp_dir("console-100");
    let (_gateway, _driver, desk) = square_room_as_olga(&dir, 100).await;
    // The map is painted again when the window changes size: five sizes, five frames.
    js(
        &desk,
        "window.paints = []; const map = document.getElementById('map');
         new MutationObserver(() => window.paints.push(Number(map.dataset.paintMs)))
             .observe(map, {attributes: true, attributeFilter: ['data-paint-ms']});",
    )
    .await;
    for (i, width) in [1000, 1100, 1200, 1300, 1280].into_iter().enumerate() {
        desk.set_window_size(width, 900).await.expect("resize");
        let frames = i + 1;
        until(
            &desk,
            &format!("frame {frames} of the live map"),
            &format!("window.paints.length >= {frames}"),
        )
        .await;
    }
    let mut frames: Vec<f64> =
        serde_json::from_value(js(&desk, "return window.paints").await).expect("paint times");
    frames.sort_by(f64::total_cmp);
    let live = frames[frames.len() / 2];
    click(&desk, "#tab-preview").await;
    until(
        &desk,
        "the 100×100 preview",
        "document.getElementById('preview') && document.getElementById('preview').dataset.paintMs",
    )
    .await;
    let summary = js(
        &desk,
        "const s = document.getElementById('preview-summary');
         return [s.textContent, s.dataset.computeMs, document.getElementById('preview').dataset.paintMs];",
    )
    .await;
    let text = summary[0].as_str().unwrap_or_default();
    // An empty 100×100 room: a back-and-forth sweep of 100 lanes, ending at the end-point.
    assert!(text.contains("the run ends at the end-point"), "{text}");
    let actions: usize = text
        .split_whitespace()
        .next()
        .and_then(|n| n.parse().ok())
        .expect("the number of actions");
    assert!(actions >= 9_999, "{text}");
    eprintln!(
        "100×100 in Chromium: live map painted in {live:.2} ms (median of {} frames); \
         preview of {actions} actions worked out in {} ms and painted in {} ms",
        frames.len(),
        summary[1],
        summary[2]
    );
    screenshot(&desk, "desktop-preview-100x100").await;
    desk.close().await.expect("close the browser");
}

/// A proxy in front of the gateway that forwards the WebSocket upgrade but drops
/// `Sec-WebSocket-Protocol` from the answer, as trunk's proxy does. Every plain request gets
/// `connection: close`, so an upgrade is always the first request of its connection and its
/// answer always goes through the filter.
struct Proxy {
    addr: SocketAddr,
    _task: tokio::task::JoinHandle<()>,
}

impl Proxy {
    async fn start(backend: SocketAddr) -> Proxy {
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0")
            .await
            .expect("the proxy binds");
        let addr = listener.local_addr().expect("the proxy's address");
        let task = tokio::spawn(async move {
            while let Ok((client, _)) = listener.accept().await {
                tokio::spawn(proxy_connection(client, backend));
            }
        });
        Proxy { addr, _task: task }
    }
}

/// Reads an HTTP head (up to the blank line); the head and whatever came after it.
async fn read_head(stream: &mut tokio::net::TcpStream) -> Option<(String, Vec<u8>)> {
    use tokio::io::AsyncReadExt;
    let mut buf = Vec::new();
    let mut chunk = [0u8; 4096];
    loop {
        if let Some(end) = buf.windows(4).position(|w| w == b"\r\n\r\n") {
            let rest = buf.split_off(end + 4);
            return Some((String::from_utf8_lossy(&buf).into_owned(), rest));
        }
        match stream.read(&mut chunk).await {
            Ok(0) | Err(_) => return None,
            Ok(n) => buf.extend_from_slice(&chunk[..n]),
        }
    }
}

/// The head without the headers `drop` names, with `extra` lines added.
fn rewrite_head(head: &str, drop: &[&str], extra: &[&str]) -> String {
    let mut lines: Vec<&str> = head
        .trim_end_matches("\r\n")
        .split("\r\n")
        .filter(|line| {
            let name = line.split(':').next().unwrap_or("").trim();
            !drop.iter().any(|d| name.eq_ignore_ascii_case(d))
        })
        .collect();
    lines.extend_from_slice(extra);
    format!("{}\r\n\r\n", lines.join("\r\n"))
}

async fn proxy_connection(mut client: tokio::net::TcpStream, backend: SocketAddr) {
    use tokio::io::AsyncWriteExt;
    let Some((head, rest)) = read_head(&mut client).await else {
        return;
    };
    let Ok(mut server) = tokio::net::TcpStream::connect(backend).await else {
        return;
    };
    let upgrade = head.to_ascii_lowercase().contains("\r\nupgrade: websocket");
    let request = if upgrade {
        head
    } else {
        rewrite_head(&head, &["connection"], &["connection: close"])
    };
    if server.write_all(request.as_bytes()).await.is_err() || server.write_all(&rest).await.is_err()
    {
        return;
    }
    if upgrade {
        let Some((answer, rest)) = read_head(&mut server).await else {
            return;
        };
        let answer = rewrite_head(&answer, &["sec-websocket-protocol"], &[]);
        if client.write_all(answer.as_bytes()).await.is_err()
            || client.write_all(&rest).await.is_err()
        {
            return;
        }
    }
    tokio::io::copy_bidirectional(&mut client, &mut server)
        .await
        .ok();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn r_start_the_live_state_arrives_through_a_proxy_that_does_not_echo_the_subprotocol() {
    if !chromium_here() {
        return;
    }
    let _turn = support::my_turn().await;
    let dir = support::temp_dir("console-proxy");
    let bundle = bundle();
    let (_gateway, base) = start_gateway(
        &dir,
        &bundle,
        "127.0.0.1:0",
        &[("olga", "operator", "olga-secret-1")],
        &[],
    );
    let backend: SocketAddr = base
        .trim_start_matches("http://")
        .parse()
        .expect("the gateway's address");
    let proxy = Proxy::start(backend).await;
    let (_driver, driver) = start_chromedriver();
    let desk = browser(&driver, false).await;
    desk.goto(&format!("http://{}", proxy.addr))
        .await
        .expect("the console loads through the proxy");

    // The proxy is like trunk's: a socket that asks for a subprotocol is refused by the browser.
    let refused = desk
        .execute_async(
            "const done = arguments[arguments.length - 1];
             const ws = new WebSocket(`ws://${location.host}/ws`, ['ddr.v1']);
             ws.onopen = () => { ws.close(); done('open'); };
             ws.onerror = () => done('refused');",
            vec![],
        )
        .await
        .expect("the probe runs");
    assert_eq!(refused, json!("refused"), "the proxy drops the subprotocol");

    // The console authenticates with its first message instead, and goes live.
    log_in(&desk, "olga", "olga-secret-1").await;
    until(
        &desk,
        "START to be possible through the proxy",
        "document.getElementById('start') && !document.getElementById('start').disabled",
    )
    .await;
    assert!(js(&desk, "return document.getElementById('offline')")
        .await
        .is_null());
    click(&desk, "#start").await;
    until(
        &desk,
        "the run's updates through the proxy",
        "Number(document.getElementById('progress').getAttribute('aria-valuenow')) >= 3",
    )
    .await;
    screenshot(&desk, "desktop-through-a-proxy").await;
    click(&desk, "#stop").await;
    until(
        &desk,
        "the run to end",
        "document.getElementById('run-state').dataset.phase === 'ended'",
    )
    .await;
    desk.close().await.expect("close the browser");
}
