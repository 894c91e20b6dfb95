//! One browser session on the console and what every page does with it, written once: wait
//! until a condition holds in the page (a MutationObserver, never a sleep; WebDriver's script
//! timeout is the deadline), run a script, click, type, read. The page objects speak the
//! domain on top of these.

use crate::harness::{target_dir, CHROMIUM};
use crate::support;
use fantoccini::{Client, ClientBuilder, Locator};
use serde_json::{json, Value};
use std::path::PathBuf;

/// The screen a session emulates.
#[derive(Clone, Copy)]
pub enum Screen {
    /// A 1280×900 window.
    Desktop,
    /// A phone's 360×640, with touch.
    Phone,
}

impl Screen {
    /// The first word of its screenshots' names.
    fn name(self) -> &'static str {
        match self {
            Screen::Desktop => "desktop",
            Screen::Phone => "phone",
        }
    }
}

/// A headless Chromium session, driven over WebDriver.
pub struct Browser {
    client: Client,
    screen: Screen,
}

impl Browser {
    /// A session on `screen` through the chromedriver at `driver`, with `url` loaded.
    pub async fn open(driver: &str, screen: Screen, url: &str) -> Browser {
        let mut options = json!({
            "binary": CHROMIUM,
            "args": ["--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
                     "--window-size=1280,900", "--hide-scrollbars"],
        });
        if let Screen::Phone = screen {
            options["mobileEmulation"] = json!({
                "deviceMetrics": {"width": 360, "height": 640, "pixelRatio": 2.0, "touch": true}
            });
        }
        let caps = json!({"browserName": "chrome", "goog:chromeOptions": options});
        let Value::Object(caps) = caps else {
            unreachable!("a JSON object")
        };
        let connector = hyper_util::client::legacy::connect::HttpConnector::new();
        let client = ClientBuilder::new(connector)
            .capabilities(caps)
            .connect(driver)
            .await
            .expect("a WebDriver session");
        client.goto(url).await.expect("the console loads");
        Browser { client, screen }
    }

    /// Loads the page again.
    pub async fn reload(&self) {
        self.client.refresh().await.expect("reload");
    }

    pub async fn resize(&self, width: u32, height: u32) {
        self.client
            .set_window_size(width, height)
            .await
            .expect("resize");
    }

    pub async fn close(self) {
        self.client.close().await.expect("close the browser");
    }

    /// Waits until the JavaScript expression `condition` holds in the page, checking again on
    /// every change to the DOM; fails with a screenshot if it never does.
    pub async fn until(&self, what: &str, condition: &str) {
        let script = format!(
            r#"const done = arguments[arguments.length - 1];
            const check = () => {{ try {{ return !!({condition}); }} catch (e) {{ return false; }} }};
            if (check()) {{ done(true); return; }}
            const seen = new MutationObserver(() => {{ if (check()) {{ seen.disconnect(); done(true); }} }});
            seen.observe(document, {{subtree: true, childList: true, attributes: true, characterData: true}});"#
        );
        match self.client.execute_async(&script, vec![]).await {
            Ok(Value::Bool(true)) => {}
            other => {
                let name = format!("failed-{}-{}", self.screen.name(), what.replace(' ', "-"));
                let shot = self.save_screenshot(&name).await;
                panic!(
                    "waiting for {what}: {other:?} (screenshot {})",
                    shot.display()
                );
            }
        }
    }

    /// Runs `script` in the page; what it returns.
    pub async fn js(&self, script: &str) -> Value {
        self.js_with(script, vec![]).await
    }

    /// Runs `script` in the page with `arguments`; what it returns.
    async fn js_with(&self, script: &str, arguments: Vec<Value>) -> Value {
        self.client
            .execute(script, arguments)
            .await
            .expect("the script runs")
    }

    /// Runs `script` in the page; what it passes to its callback, the last of its arguments.
    pub async fn js_async(&self, script: &str) -> Value {
        self.client
            .execute_async(script, vec![])
            .await
            .expect("the script runs")
    }

    /// Clicks the element `css` names.
    pub async fn click(&self, css: &str) {
        self.client
            .find(Locator::Css(css))
            .await
            .unwrap_or_else(|e| panic!("{css} is on the page: {e}"))
            .click()
            .await
            .unwrap_or_else(|e| panic!("{css} takes a click: {e}"));
    }

    /// Types `text` into the field `css` names, once it is there, in place of what it held.
    pub async fn fill(&self, css: &str, text: &str) {
        let field = self
            .client
            .wait()
            .at_most(support::PATIENCE)
            .for_element(Locator::Css(css))
            .await
            .unwrap_or_else(|e| panic!("{css} is on the page: {e}"));
        field.clear().await.expect("clear");
        field.send_keys(text).await.expect("type");
    }

    /// How many elements `css` names.
    pub async fn count(&self, css: &str) -> usize {
        self.client
            .find_all(Locator::Css(css))
            .await
            .expect("query")
            .len()
    }

    /// The text of the element `css` names, empty if there is none.
    pub async fn text(&self, css: &str) -> String {
        let found = self
            .js_with(
                "const e = document.querySelector(arguments[0]); return e ? e.textContent : '';",
                vec![json!(css)],
            )
            .await;
        found.as_str().unwrap_or_default().to_string()
    }

    /// The element's `data-*` attribute (`key` in camelCase), if it has the element and it.
    pub async fn data(&self, css: &str, key: &str) -> Option<String> {
        let found = self
            .js_with(
                "const e = document.querySelector(arguments[0]);
                 return e && e.dataset[arguments[1]] !== undefined ? e.dataset[arguments[1]] : null;",
                vec![json!(css), json!(key)],
            )
            .await;
        found.as_str().map(str::to_string)
    }

    /// Whether the control `css` names is disabled (it must be on the page).
    pub async fn disabled(&self, css: &str) -> bool {
        let found = self
            .js_with(
                "return document.querySelector(arguments[0]).disabled",
                vec![json!(css)],
            )
            .await;
        found
            .as_bool()
            .unwrap_or_else(|| panic!("{css} can be disabled: {found}"))
    }

    /// The window's inner width and the page's scroll width, in CSS pixels.
    pub async fn widths(&self) -> [u64; 2] {
        let found = self
            .js("return [window.innerWidth, document.documentElement.scrollWidth]")
            .await;
        serde_json::from_value(found).expect("two widths")
    }

    /// Saves a screenshot as `<screen>-<name>.png` in the target folder's `screenshots/`.
    pub async fn screenshot(&self, name: &str) -> PathBuf {
        self.save_screenshot(&format!("{}-{name}", self.screen.name()))
            .await
    }

    async fn save_screenshot(&self, file: &str) -> PathBuf {
        let dir = target_dir().join("screenshots");
        std::fs::create_dir_all(&dir).ok();
        let path = dir.join(format!("{file}.png"));
        if let Ok(png) = self.client.screenshot().await {
            std::fs::write(&path, png).ok();
        }
        path
    }
}
