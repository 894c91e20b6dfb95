//! A fleet's console: the site page, a card per robot with START and STOP for operators.

use crate::browser::Browser;
use crate::harness::User;

#[derive(Clone, Copy)]
pub struct SitePage<'a>(pub &'a Browser);

impl<'a> SitePage<'a> {
    /// Logs in as `user` on a fleet's console: the site page, once `robots` cards are there.
    pub async fn log_in(browser: &'a Browser, user: User, robots: usize) -> SitePage<'a> {
        browser.fill("#username", user.name).await;
        browser.fill("#password", user.password).await;
        browser.click("#login").await;
        browser
            .until(
                "the site's robots",
                &format!("document.querySelectorAll('.robot').length === {robots}"),
            )
            .await;
        SitePage(browser)
    }

    /// The robots' names, in the order shown.
    pub async fn robots(&self) -> Vec<String> {
        let names = self
            .0
            .js("return [...document.querySelectorAll('.robot')].map(e => e.dataset.robot)")
            .await;
        serde_json::from_value(names).expect("names")
    }

    /// Waits until `robot`'s card says `phase` (`idle`, `cleaning`, `ended`, `offline`).
    pub async fn wait_phase(&self, robot: &str, phase: &str) {
        self.0
            .until(
                &format!("{robot} {phase}"),
                &format!("document.querySelector('#robot-{robot}')?.dataset.phase === '{phase}'"),
            )
            .await;
    }

    pub async fn phase(&self, robot: &str) -> Option<String> {
        self.0.data(&format!("#robot-{robot}"), "phase").await
    }

    /// Waits until START can be pressed on `robot`'s card.
    pub async fn wait_start_possible(&self, robot: &str) {
        self.0
            .until(
                &format!("START possible for {robot}"),
                &format!(
                    "(b => b && !b.disabled)(document.querySelector('#robot-{robot} .start'))"
                ),
            )
            .await;
    }

    pub async fn press_start(&self, robot: &str) {
        self.0.click(&format!("#robot-{robot} .start")).await;
    }

    pub async fn press_stop(&self, robot: &str) {
        self.0.click(&format!("#robot-{robot} .stop")).await;
    }

    /// How many START and STOP buttons the page has, for every robot.
    pub async fn commands(&self) -> usize {
        self.0.count(".robot .start, .robot .stop").await
    }

    /// Waits for an error on `robot`'s card: its words.
    pub async fn error(&self, robot: &str) -> String {
        let css = format!("#robot-{robot} .command-error");
        self.0
            .until(
                &format!("an error on {robot}"),
                &format!("document.querySelector('{css}')"),
            )
            .await;
        self.0.text(&css).await
    }

    /// Whether the tabs of one robot (Live, Map preview) are absent; the site's History is
    /// the fleet's own.
    pub async fn has_no_robot_tabs(&self) -> bool {
        self.0.count("#tab-live, #tab-preview").await == 0
    }
}
