//! What the console has around every page once logged in: the top bar (the tabs, who is
//! logged in, logging out), the banner on the link to the gateway, the session it keeps, and
//! what makes it installable.

use crate::browser::Browser;
use crate::history::HistoryPage;
use crate::live::LivePage;
use crate::login::LoginPage;
use crate::preview::PreviewPage;
use serde_json::Value;

#[derive(Clone, Copy)]
pub struct Shell<'a>(pub &'a Browser);

impl<'a> Shell<'a> {
    /// The top bar's "user · role".
    pub async fn who(&self) -> String {
        self.0.text("#who").await
    }

    pub async fn open_live(&self) -> LivePage<'a> {
        self.0.click("#tab-live").await;
        LivePage(self.0)
    }

    /// Opens the Map preview; it works out the cleaner's path from there.
    pub async fn open_preview(&self) -> PreviewPage<'a> {
        self.0.click("#tab-preview").await;
        PreviewPage(self.0)
    }

    /// Opens the History (it lists afresh each time), once its first page is listed, it says
    /// there is no run yet, or it says why not.
    pub async fn open_history(&self) -> HistoryPage<'a> {
        self.0.click("#tab-history").await;
        self.0
            .until(
                "the history's first page",
                "document.querySelector('#runs[data-loading=\"false\"]') \
                 || document.getElementById('no-runs') \
                 || document.getElementById('history-error')",
            )
            .await;
        HistoryPage(self.0)
    }

    pub async fn log_out(&self) -> LoginPage<'a> {
        self.0.click("#logout").await;
        LoginPage(self.0)
    }

    /// The height of the log-out button, a touch target, in CSS pixels.
    pub async fn logout_height(&self) -> f64 {
        let height = self
            .0
            .js("return document.getElementById('logout').getBoundingClientRect().height")
            .await;
        height.as_f64().expect("a height")
    }

    /// Whether a banner says the link to the gateway is not live.
    pub async fn banner_shown(&self) -> bool {
        self.0.count("#offline").await > 0
    }

    /// Waits for the banner that says the gateway cannot be reached.
    pub async fn wait_unreachable(&self) {
        self.0
            .until(
                "the unreachable banner",
                "document.querySelector('#offline.down')",
            )
            .await;
    }

    /// Spoils the token the console keeps in its session (its signature no longer holds), as
    /// if it had been tampered with.
    pub async fn spoil_token(&self) {
        self.0
            .js(
                "const s = JSON.parse(sessionStorage.getItem('ddr.session'));
                 s.token = s.token.slice(0, -4) + 'AAAA';
                 sessionStorage.setItem('ddr.session', JSON.stringify(s));",
            )
            .await;
    }

    /// What makes the console installable: whether its service worker is active, the
    /// manifest's name, display and icon sizes, and how many caches of the shell's files the
    /// worker keeps.
    pub async fn installable(&self) -> Value {
        self.0
            .js_async(
                r#"const done = arguments[arguments.length - 1];
                Promise.all([
                  navigator.serviceWorker.ready.then((r) => !!r.active),
                  fetch('/manifest.webmanifest').then((r) => r.json()),
                  caches.keys(),
                ]).then(([active, m, keys]) => done([active, m.name, m.display,
                    m.icons.map((i) => i.sizes), keys.filter((k) => k.startsWith('ddr-shell-')).length]))
                  .catch((e) => done(String(e)));"#,
            )
            .await
    }
}
