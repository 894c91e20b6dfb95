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
//!
//! The tests speak in user steps on page objects, one a page of the console as its `view`
//! has them: [`login::LoginPage`], [`shell::Shell`] (the top bar, the banner, the session),
//! [`live::LivePage`], [`preview::PreviewPage`], [`history::HistoryPage`] and
//! [`replay::ReplayPage`], and a fleet's [`site::SitePage`]. Each wraps the [`browser::Browser`], where waiting, scripts,
//! clicks and reading are written once; `harness` starts the processes, `proxy` is trunk's
//! kind of proxy.

#[path = "../support/mod.rs"]
mod support;

mod browser;
mod harness;
mod history;
mod live;
mod login;
mod preview;
mod proxy;
mod replay;
mod shell;
mod site;

use browser::{Browser, Screen};
use harness::{chromium_here, start_chromedriver, Gateway, Killed, OLGA, VIC};
use live::{LivePage, CONDITIONS};
use login::{LoginPage, WRONG_PASSWORD};
use proxy::Proxy;
use serde_json::json;
use shell::Shell;
use std::path::Path;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn r_auth_r_start_r_stop_r_blink_hue_r_no_manual_the_console_in_a_real_browser() {
    if !chromium_here() {
        return;
    }
    let _turn = support::my_turn().await;
    let dir = support::temp_dir("console-e2e");
    let gateway = Gateway::start(&dir, "127.0.0.1:0", &[OLGA, VIC], &[]);
    let (_driver, driver) = start_chromedriver();

    // ---- Desktop, as the operator.
    let desk = Browser::open(&driver, Screen::Desktop, &gateway.url()).await;
    the_operator_starts_and_stops_a_run(&desk).await;
    the_operator_previews_and_replays_the_run(&desk).await;
    a_refused_token_brings_the_login_back(&desk).await;
    desk.close().await;

    // ---- A phone, as a viewer: everything but START and STOP.
    let phone = Browser::open(&driver, Screen::Phone, &gateway.url()).await;
    the_viewer_watches_on_a_phone(&phone).await;
    let gateway = the_gateway_goes_away_and_comes_back(&phone, gateway, &dir).await;
    wrong_passwords_are_throttled_and_a_gone_gateway_is_said(&phone, gateway).await;
    phone.close().await;
}

/// R-Auth, R-Start, R-Stop, R-BlinkHue: a wrong password is refused; the operator logs in,
/// START becomes possible, the run cleans the map with the lamp blinking, STOP ends it.
async fn the_operator_starts_and_stops_a_run(desk: &Browser) {
    let login = LoginPage(desk);
    let refusal = login.refused(OLGA.name, "not-the-password").await;
    assert_eq!(refusal, WRONG_PASSWORD);
    desk.screenshot("login-wrong-password").await;

    let live = login.log_in(OLGA).await;
    let who = Shell(desk).who().await;
    assert!(who.contains("olga") && who.contains("operator"), "{who}");
    // Every condition turns green once the sensors and sonar1 have reported; then START is
    // possible, and only then.
    live.wait_start_possible().await;
    for id in CONDITIONS {
        assert!(live.condition_met(id).await, "{id}");
    }
    assert!(!live.can_stop().await);
    let legend = live.legend().await;
    for name in [
        "not cleaned",
        "cleaned",
        "obstacle",
        "detected",
        "rechecking",
    ] {
        assert!(legend.contains(name), "legend: {name}");
    }
    assert_eq!(live.cleaned_pixels().await, 0);
    desk.screenshot("ready").await;

    live.watch_lamp().await;
    live.press_start().await;
    live.wait_phase("cleaning").await;
    live.wait_progress(4).await;
    live.wait_lamp_blinked().await;
    let cleaned = live.cleaned_pixels().await;
    assert!(cleaned > 100, "tiles turned clean on the canvas: {cleaned}");
    assert!(!live.can_start().await);
    desk.screenshot("cleaning").await;

    live.press_stop().await;
    live.wait_phase("ended").await;
    assert_eq!(live.run_state().await, "Ended: stopped by olga");
    live.wait_lamp_off().await;
    let events = live.events().await;
    assert!(events.contains("olga"), "{events}");
    // Event times are the time of day, the browser's own within minutes.
    live.wait_newest_event_at_time_of_day().await;
    desk.screenshot("stopped").await;
}

/// The map preview of the next run, then the run just stopped in the History and replayed.
async fn the_operator_previews_and_replays_the_run(desk: &Browser) {
    let shell = Shell(desk);
    // The map preview: the cleaner's path over the saved map (none yet: an empty room).
    let summary = shell.open_preview().await.wait_summary().await;
    assert!(summary.starts_with("87 actions"), "{summary}");
    desk.screenshot("preview").await;

    // History: the run just stopped comes first, with its outcome.
    let history = shell.open_history().await;
    let newest = history.newest_run_once_it_is("stopped").await;
    assert_eq!(newest.outcome, "stopped", "{newest:?}");
    assert!(
        newest.text.contains("stopped by olga") && newest.text.contains("started by olga"),
        "{newest:?}"
    );
    // Its small map follows the list.
    history.wait_picture_of("stopped").await;
    desk.screenshot("history").await;

    // Its page: the scrubber moves the robot drawn over the map along the path.
    let replay = history.open_newest_run().await;
    assert_eq!(replay.outcome().await, "stopped by olga");
    let first = replay.robot().await;
    assert_eq!(replay.step().await.as_deref(), Some("0"));
    let last = replay.last_step().await;
    assert!(last >= 3, "the path has the run's steps: {last}");
    replay.scrub_to(last).await;
    let moved = replay.robot().await;
    assert_ne!(first, moved, "the robot drawn moved along the path");
    let caption = replay.caption().await;
    assert!(
        caption.starts_with(&format!("Step {last} of {last}: at (")),
        "{caption}"
    );
    desk.screenshot("replay").await;
    // Played at 16× from the end, it starts over and runs through every step by itself.
    let drawn = replay.play_through_at(16).await;
    assert!(drawn >= 3, "steps drawn on the way: {drawn}");
    replay.back().await;
}

/// R-Auth: a token the gateway does not accept brings the login back.
async fn a_refused_token_brings_the_login_back(desk: &Browser) {
    Shell(desk).spoil_token().await;
    desk.reload().await;
    LoginPage(desk).wait_error().await;
    assert!(!LivePage(desk).is_shown().await);
}

/// R-NoManual: the viewer has no START and no STOP; on a phone nothing is wider than the
/// screen, the run card comes first, the History fits, and the console is installable.
async fn the_viewer_watches_on_a_phone(phone: &Browser) {
    let shell = Shell(phone);
    let live = LoginPage(phone).log_in(VIC).await;
    live.wait_phase("ended").await;
    assert!(!live.has_start().await);
    assert!(!live.has_stop().await);
    assert_eq!(live.viewer_notes().await, 1);
    assert_eq!(
        phone.widths().await,
        [360, 360],
        "nothing wider than the phone"
    );
    // The run card comes first: on a phone's first screen, above the map.
    assert_eq!(
        live.run_card_place().await,
        [true, true],
        "the run card above the fold and the map"
    );
    let map = live.map_width().await;
    assert!(map > 250.0 && map <= 360.0, "{map}");
    let logout = shell.logout_height().await;
    assert!(logout >= 44.0, "touch target {logout}");
    phone.screenshot("viewer").await;

    // A viewer has the History too, and on a phone it fits the screen.
    shell.open_history().await.wait_picture_of("stopped").await;
    assert_eq!(
        phone.widths().await,
        [360, 360],
        "the history fits the phone"
    );
    phone.screenshot("history").await;
    shell.open_live().await;

    // Installable: the manifest says how, and the service worker has kept the console's files.
    assert_eq!(
        shell.installable().await,
        json!([
            true,
            "ddr console",
            "standalone",
            ["192x192", "512x512", "512x512"],
            1
        ]),
        "manifest and service worker"
    );
}

/// The gateway goes away: a banner says so. It comes back on the same address: the console
/// reconnects by itself and resynchronises from a fresh snapshot. The gateway back.
async fn the_gateway_goes_away_and_comes_back(
    phone: &Browser,
    gateway: Gateway,
    dir: &Path,
) -> Gateway {
    let shell = Shell(phone);
    let listen = gateway.addr.to_string();
    drop(gateway);
    shell.wait_unreachable().await;
    phone.screenshot("gateway-unreachable").await;
    // Opened again with the gateway gone, the console comes from what the service worker kept
    // and says the gateway cannot be reached.
    phone.reload().await;
    shell.wait_unreachable().await;
    let gateway = Gateway::start(dir, &listen, &[], &[]);
    LivePage(phone).wait_reconnected().await;
    phone.screenshot("reconnected").await;
    gateway
}

/// R-Auth: after logging out, wrong passwords until the gateway throttles, which the form says
/// in words; with the gateway gone, logging in says it cannot be reached.
async fn wrong_passwords_are_throttled_and_a_gone_gateway_is_said(
    phone: &Browser,
    gateway: Gateway,
) {
    let login = Shell(phone).log_out().await;
    let mut throttled = None;
    for _ in 0..8 {
        let error = login.refused(VIC.name, "a-wrong-guess").await;
        if error.starts_with("Too many attempts") {
            throttled = Some(error);
            break;
        }
        assert_eq!(error, WRONG_PASSWORD);
    }
    let throttled = throttled.expect("the gateway throttles wrong passwords");
    assert!(throttled.contains("Try again in"), "{throttled}");
    phone.screenshot("login-throttled").await;

    // Gone again: logging in says it cannot be reached.
    drop(gateway);
    let error = login.refused(VIC.name, VIC.password).await;
    assert!(error.contains("cannot be reached"), "{error}");
    phone.screenshot("login-unreachable").await;
}

/// A gateway for a `side`×`side` room run from `dir`, and a desktop browser logged in as the
/// operator olga with the live map painted. Keep the first two: dropping them stops them.
async fn square_room_as_olga(dir: &Path, side: u16) -> (Gateway, Killed, Browser) {
    let side = side.to_string();
    let gateway = Gateway::start(
        dir,
        "127.0.0.1:0",
        &[OLGA],
        &[
            ("DDR_CLEANING__WIDTH", side.as_str()),
            ("DDR_CLEANING__HEIGHT", side.as_str()),
        ],
    );
    let (driver, url) = start_chromedriver();
    let desk = Browser::open(&url, Screen::Desktop, &gateway.url()).await;
    LoginPage(&desk).log_in(OLGA).await.wait_map_painted().await;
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
    desk.js("window.ticks40 = {gap: 0, progress: false};
         let last = performance.now();
         const tick = setInterval(() => {
             const now = performance.now();
             window.ticks40.gap = Math.max(window.ticks40.gap, now - last);
             last = now;
             const working = document.getElementById('preview-working');
             if (working && working.textContent.includes(' of ')) window.ticks40.progress = true;
             if (document.getElementById('preview-summary')) clearInterval(tick);
         }, 10);")
        .await;
    let preview = Shell(&desk).open_preview().await;
    let summary = preview.wait_summary().await;
    let ticks = desk.js("return window.ticks40").await;
    assert!(
        summary.contains("saved obstacles tried"),
        "a second run: {summary}"
    );
    assert!(
        summary.contains("the run ends at the end-point"),
        "{summary}"
    );
    assert_eq!(
        ticks["progress"],
        json!(true),
        "the progress was never drawn: {ticks}"
    );
    eprintln!(
        "40×40 saved map in Chromium: preview worked out in {} ms of slices; meanwhile the page \
         went at most {:.0} ms without answering",
        preview.compute_ms().await,
        ticks["gap"].as_f64().unwrap_or_default()
    );
    desk.close().await;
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
    let live = LivePage(&desk);
    // The map is painted again when the window changes size: five sizes, five frames.
    live.watch_map_paints().await;
    for (i, width) in [1000, 1100, 1200, 1300, 1280].into_iter().enumerate() {
        desk.resize(width, 900).await;
        live.wait_map_paints(i + 1).await;
    }
    let mut frames = live.map_paints().await;
    frames.sort_by(f64::total_cmp);
    let painted = frames[frames.len() / 2];
    let preview = Shell(&desk).open_preview().await;
    preview.wait_painted().await;
    let summary = preview.summary().await;
    // An empty 100×100 room: a back-and-forth sweep of 100 lanes, ending at the end-point.
    assert!(
        summary.contains("the run ends at the end-point"),
        "{summary}"
    );
    let actions: usize = summary
        .split_whitespace()
        .next()
        .and_then(|n| n.parse().ok())
        .expect("the number of actions");
    assert!(actions >= 9_999, "{summary}");
    eprintln!(
        "100×100 in Chromium: live map painted in {painted:.2} ms (median of {} frames); \
         preview of {actions} actions worked out in {} ms and painted in {} ms",
        frames.len(),
        preview.compute_ms().await,
        preview.paint_ms().await
    );
    desk.screenshot("preview-100x100").await;
    desk.close().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn r_start_the_live_state_arrives_through_a_proxy_that_does_not_echo_the_subprotocol() {
    if !chromium_here() {
        return;
    }
    let _turn = support::my_turn().await;
    let dir = support::temp_dir("console-proxy");
    let gateway = Gateway::start(&dir, "127.0.0.1:0", &[OLGA], &[]);
    let proxy = Proxy::start(gateway.addr).await;
    let (_driver, driver) = start_chromedriver();
    let through_proxy = format!("http://{}", proxy.addr);
    let desk = Browser::open(&driver, Screen::Desktop, &through_proxy).await;

    // The proxy is like trunk's: a socket that asks for a subprotocol is refused by the browser.
    assert_eq!(
        proxy::socket_with_a_subprotocol(&desk).await,
        json!("refused"),
        "the proxy drops the subprotocol"
    );

    // The console authenticates with its first message instead, and goes live.
    let live = LoginPage(&desk).log_in(OLGA).await;
    live.wait_start_possible().await;
    assert!(!Shell(&desk).banner_shown().await);
    live.press_start().await;
    live.wait_progress(3).await;
    desk.screenshot("through-a-proxy").await;
    live.press_stop().await;
    live.wait_phase("ended").await;
    desk.close().await;
}

/// A fleet's console (R-Start, R-Stop, R-NoManual across a site): two gateways join a site;
/// the fleet's console shows a card each, START and STOP on one card reach that robot only, an
/// operator of the kitchen alone is refused the hall with the fleet's reason, and a viewer on a
/// phone sees both cards, fitting the screen, with no START or STOP.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn r_start_r_stop_a_fleets_console_starts_the_robot_chosen_and_only_it() {
    use gateway::testing::fleet::Fleet;
    use gateway::testing::serve::System;
    use gateway::testing::site::SiteConfig;
    use gateway::testing::web::users::{Role, Users};
    use site::SitePage;
    if !chromium_here() {
        return;
    }
    let _turn = support::my_turn().await;
    let dir = support::temp_dir("console-fleet");
    let broker = gateway::testing::mqtt::start_embedded_broker(
        std::net::SocketAddr::from(([127, 0, 0, 1], 0)),
        None,
    )
    .await
    .unwrap();
    let site = |robot: &str| SiteConfig {
        name: "home".into(),
        robot: Some(robot.into()),
        key_file: dir.join("site-key"),
        command_window_ms: 5_000,
    };
    let mut gateways = Vec::new();
    for robot in ["kitchen", "hall"] {
        let own = dir.join(robot);
        std::fs::create_dir_all(&own).unwrap();
        let mut config = support::calm_config(&own);
        config.mqtt.broker = Some(broker.address().to_string());
        config.site = Some(site(robot));
        if robot == "hall" {
            // Its thermometer reads more than its limit: its gateway refuses START.
            config.cleaning.max_temperature = -40.0;
        }
        gateways.push(System::start(config).await.unwrap());
    }
    let fleet_dir = dir.join("fleet");
    std::fs::create_dir_all(&fleet_dir).unwrap();
    let mut config = support::web_config(support::calm_config(&fleet_dir), &fleet_dir);
    config.mqtt.broker = Some(broker.address().to_string());
    config.site = Some(site("fleet"));
    config.web.static_dir = harness::bundle();
    // With PostgreSQL, the fleet keeps the site's history, and its History tab shows it.
    let postgres = match support::postgres::postgres_or_skip("the fleet console's History") {
        Some(bin) => Some(support::postgres::Postgres::start(&bin).await),
        None => None,
    };
    config.fleet = postgres
        .as_ref()
        .map(|postgres| gateway::testing::fleet::FleetConfig {
            database: postgres.url(),
        });
    const KAI: harness::User = harness::User {
        name: "kai",
        role: "operator",
        password: "kai-secret-1",
    };
    let mut users = Users::load(&config.web.users_file).unwrap();
    users.add(OLGA.name, Role::Operator, OLGA.password).unwrap();
    users.add(VIC.name, Role::Viewer, VIC.password).unwrap();
    users.add(KAI.name, Role::Operator, KAI.password).unwrap();
    users
        .set_robots(KAI.name, Some(vec!["kitchen".into()]))
        .unwrap();
    users.save().unwrap();
    let fleet = Fleet::start(config).await.expect("the fleet starts");
    let url = format!("http://{}", fleet.web.local_addr);
    let (_driver, driver) = start_chromedriver();

    // ---- Desktop, as an operator of every robot.
    let desk = Browser::open(&driver, Screen::Desktop, &url).await;
    let site = SitePage::log_in(&desk, OLGA, 2).await;
    assert_eq!(site.robots().await, ["hall", "kitchen"]);
    assert!(
        site.has_no_robot_tabs().await,
        "a fleet has no robot of its own"
    );
    site.wait_card_map("hall").await;
    site.wait_card_map("kitchen").await;
    // The hall's own rules refuse START, and its card says why.
    let why = site.why_not("hall").await;
    assert!(why.contains("°C"), "{why}");
    site.wait_start_possible("kitchen").await;
    desk.screenshot("site").await;
    site.press_start("kitchen").await;
    site.wait_phase("kitchen", "cleaning").await;
    assert_eq!(site.phase("hall").await.as_deref(), Some("idle"));
    assert_eq!(
        gateways[1].app.state().state.run.phase,
        shared::state::Phase::Idle,
        "the hall was not started"
    );
    desk.screenshot("site-cleaning").await;
    // Choosing the kitchen opens its live view through the fleet: the run, its map, its
    // conditions and events; STOP there stops it.
    let kitchen = site.open("kitchen").await;
    kitchen.wait_phase("cleaning").await;
    assert!(kitchen.has_start().await && kitchen.has_stop().await);
    assert!(
        !kitchen.events().await.is_empty(),
        "its events come with it"
    );
    desk.screenshot("site-robot").await;
    kitchen.press_stop().await;
    kitchen.wait_phase("ended").await;
    site.back().await;
    site.wait_phase("kitchen", "ended").await;
    if postgres.is_some() {
        // The site's History: the kitchen's run with its robot named; narrowed to the hall,
        // none; the kitchen's replayed as on its gateway.
        let history = Shell(&desk).open_history().await;
        let newest = history.newest_run_once_it_is("stopped").await;
        assert_eq!(newest.outcome, "stopped", "{}", newest.text);
        assert!(newest.text.contains("kitchen"), "{}", newest.text);
        desk.screenshot("site-history").await;
        history.filter_by_robot("hall").await;
        assert_eq!(history.listed().await, 0, "the hall has run nothing");
        history.filter_by_robot("kitchen").await;
        assert_eq!(history.listed().await, 1);
        history.open_newest_run().await;
        desk.screenshot("site-replay").await;
        desk.click("#tab-site").await;
        site.wait_phase("kitchen", "ended").await;
    }
    Shell(&desk).log_out().await;

    // ---- An operator of the kitchen only: no START or STOP for the hall, on its card or in
    // its live view.
    let site = SitePage::log_in(&desk, KAI, 2).await;
    site.wait_commands("kitchen").await;
    assert_eq!(
        site.commands_of("hall").await,
        0,
        "kai does not operate the hall"
    );
    let hall = site.open("hall").await;
    assert!(!hall.has_start().await && !hall.has_stop().await);
    assert_eq!(hall.viewer_notes().await, 1);
    site.back().await;
    desk.close().await;

    // ---- A viewer on a phone: both robots, no START or STOP, nothing wider than the phone,
    // also in a robot's live view.
    let phone = Browser::open(&driver, Screen::Phone, &url).await;
    let site = SitePage::log_in(&phone, VIC, 2).await;
    assert_eq!(site.commands().await, 0, "a viewer commands nothing");
    site.wait_card_map("kitchen").await;
    assert_eq!(phone.widths().await, [360, 360], "the site fits the phone");
    phone.screenshot("site").await;
    let kitchen = site.open("kitchen").await;
    assert!(!kitchen.has_start().await);
    assert_eq!(
        phone.widths().await,
        [360, 360],
        "a robot's view fits the phone"
    );
    phone.screenshot("site-robot").await;
    phone.close().await;

    fleet.shutdown().await;
    for gateway in gateways {
        gateway.shutdown().await;
    }
}
