//! A fleet's console: the site page, a card per robot with a small live map and START and STOP
//! for the robots the user operates, and each robot's live view.

use crate::browser::Browser;
use crate::harness::User;
use crate::live::LivePage;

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

    /// How many START and STOP buttons the page has, for every robot.
    pub async fn commands(&self) -> usize {
        self.0.count(".robot .start, .robot .stop").await
    }

    /// Waits until `robot`'s card says why START is not possible now: its words.
    pub async fn why_not(&self, robot: &str) -> String {
        let css = format!("#robot-{robot} .why-not");
        self.0
            .until(
                &format!("why START is not possible for {robot}"),
                &format!("document.querySelector('{css}')"),
            )
            .await;
        self.0.text(&css).await
    }

    /// How many START and STOP buttons `robot`'s card has.
    pub async fn commands_of(&self, robot: &str) -> usize {
        self.0
            .count(&format!("#robot-{robot} .start, #robot-{robot} .stop"))
            .await
    }

    /// Waits until `robot`'s card has its START and STOP (the fleet has said the user
    /// operates it).
    pub async fn wait_commands(&self, robot: &str) {
        self.0
            .until(
                &format!("START and STOP for {robot}"),
                &format!("document.querySelectorAll('#robot-{robot} .start, #robot-{robot} .stop').length === 2"),
            )
            .await;
    }

    /// Waits until `robot`'s card has painted its small map.
    pub async fn wait_card_map(&self, robot: &str) {
        self.0
            .until(
                &format!("{robot}'s small map"),
                &format!("document.querySelector('#card-map-{robot}')?.dataset.paintMs"),
            )
            .await;
    }

    /// Chooses `robot`: its live view, once its map is painted.
    pub async fn open(&self, robot: &str) -> LivePage<'a> {
        self.0.click(&format!("#robot-{robot} .open")).await;
        self.0
            .until(
                &format!("{robot}'s live view"),
                &format!("document.querySelector('#robot-view')?.dataset.robot === '{robot}'"),
            )
            .await;
        let live = LivePage(self.0);
        live.wait_map_painted().await;
        live
    }

    /// From a robot's live view back to the site.
    pub async fn back(&self) {
        self.0.click("#back-to-site").await;
        self.0
            .until(
                "the site again",
                "document.querySelectorAll('.robot').length > 0",
            )
            .await;
    }

    /// Whether the tabs of one robot (Live, Map preview) are absent; the site's History is
    /// the fleet's own.
    pub async fn has_no_robot_tabs(&self) -> bool {
        self.0.count("#tab-live, #tab-preview").await == 0
    }
}
