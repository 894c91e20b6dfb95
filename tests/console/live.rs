//! The live page: the run card (its state, progress, the lamp, START and STOP), the conditions
//! of START, the map and its legend, the events.

use crate::browser::Browser;

/// The console's colour for a cleaned tile, as canvas pixels read it back.
const CLEANED_RGB: [u8; 3] = [0x3f, 0xa6, 0x6b];

/// The conditions of START the page lists.
pub const CONDITIONS: [&str; 4] = ["cond-temperature", "cond-time", "cond-robot", "cond-start"];

#[derive(Clone, Copy)]
pub struct LivePage<'a>(pub &'a Browser);

impl LivePage<'_> {
    /// Whether the live page is shown (its map is).
    pub async fn is_shown(&self) -> bool {
        self.0.count("#map").await > 0
    }

    /// Waits until START can be pressed.
    pub async fn wait_start_possible(&self) {
        self.0
            .until(
                "START to be possible",
                "document.getElementById('start') && !document.getElementById('start').disabled",
            )
            .await;
    }

    pub async fn can_start(&self) -> bool {
        !self.0.disabled("#start").await
    }

    pub async fn can_stop(&self) -> bool {
        !self.0.disabled("#stop").await
    }

    /// Whether START is on the page at all.
    pub async fn has_start(&self) -> bool {
        self.0.count("#start").await > 0
    }

    /// Whether STOP is on the page at all.
    pub async fn has_stop(&self) -> bool {
        self.0.count("#stop").await > 0
    }

    /// How many notes say that a viewer cannot start or stop.
    pub async fn viewer_notes(&self) -> usize {
        self.0.count("#viewer-note").await
    }

    pub async fn press_start(&self) {
        self.0.click("#start").await;
    }

    pub async fn press_stop(&self) {
        self.0.click("#stop").await;
    }

    /// Whether the condition `id` (one of [`CONDITIONS`]) is shown as met.
    pub async fn condition_met(&self, id: &str) -> bool {
        self.0.data(&format!("#{id}"), "ok").await.as_deref() == Some("true")
    }

    /// Waits until the run card shows the run in `phase` (`idle`, `cleaning`, `ended`).
    pub async fn wait_phase(&self, phase: &str) {
        self.0
            .until(&format!("the run to be {phase}"), &phase_is(phase))
            .await;
    }

    /// The run card's words on the run.
    pub async fn run_state(&self) -> String {
        self.0.text("#run-state").await
    }

    /// Waits until the progress bar is at `percent` or more.
    pub async fn wait_progress(&self, percent: u32) {
        self.0
            .until(
                &format!("the progress bar at {percent}"),
                &format!(
                    "Number(document.getElementById('progress').getAttribute('aria-valuenow')) \
                     >= {percent}"
                ),
            )
            .await;
    }

    /// From here on, records every change of the lamp indicator.
    pub async fn watch_lamp(&self) {
        self.0
            .js(
                "window.lamp = []; const note = () => { const l = document.getElementById('lamp');
                 if (l && window.lamp[window.lamp.length - 1] !== l.dataset.on) window.lamp.push(l.dataset.on); };
                 note(); new MutationObserver(note).observe(document, {subtree: true, attributes: true, childList: true});",
            )
            .await;
    }

    /// Waits until the lamp indicator, watched since [`LivePage::watch_lamp`], has gone on,
    /// off and on again.
    pub async fn wait_lamp_blinked(&self) {
        self.0
            .until(
                "the lamp to blink on, off and on",
                "window.lamp.join(',').includes('true,false,true')",
            )
            .await;
    }

    pub async fn wait_lamp_off(&self) {
        self.0
            .until(
                "the lamp to go off",
                "document.getElementById('lamp').dataset.on === 'false'",
            )
            .await;
    }

    /// The text of the map's legend.
    pub async fn legend(&self) -> String {
        self.0.text(".legend").await
    }

    /// How many of the map's pixels have the cleaned tiles' colour.
    pub async fn cleaned_pixels(&self) -> u64 {
        let [r, g, b] = CLEANED_RGB;
        let count = self
            .0
            .js(&format!(
                "const c = document.getElementById('map'); if (!c) return 0;
                 const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data; let n = 0;
                 for (let i = 0; i < d.length; i += 4) if (d[i] === {r} && d[i+1] === {g} && d[i+2] === {b}) n++;
                 return n;"
            ))
            .await;
        count.as_u64().expect("a number of pixels")
    }

    /// The map's width on screen, in CSS pixels.
    pub async fn map_width(&self) -> f64 {
        let width = self
            .0
            .js("return document.getElementById('map').getBoundingClientRect().width")
            .await;
        width.as_f64().expect("a width")
    }

    /// Where the run card is: [wholly on the first screen, above the map].
    pub async fn run_card_place(&self) -> [bool; 2] {
        let place = self
            .0
            .js(
                "const run = document.getElementById('run-state').closest('section') \
                   .getBoundingClientRect(); \
                 const map = document.getElementById('map').getBoundingClientRect(); \
                 return [run.bottom <= window.innerHeight, run.top < map.top]",
            )
            .await;
        serde_json::from_value(place).expect("two answers")
    }

    /// Waits until the map has been painted once (it notes how long that took).
    pub async fn wait_map_painted(&self) {
        self.0
            .until(
                "the map painted",
                "document.getElementById('map') && document.getElementById('map').dataset.paintMs",
            )
            .await;
    }

    /// From here on, records how long each painting of the map takes.
    pub async fn watch_map_paints(&self) {
        self.0
            .js(
                "window.paints = []; const map = document.getElementById('map');
                 new MutationObserver(() => window.paints.push(Number(map.dataset.paintMs)))
                     .observe(map, {attributes: true, attributeFilter: ['data-paint-ms']});",
            )
            .await;
    }

    /// Waits until the map has been painted `frames` times since
    /// [`LivePage::watch_map_paints`].
    pub async fn wait_map_paints(&self, frames: usize) {
        self.0
            .until(
                &format!("frame {frames} of the live map"),
                &format!("window.paints.length >= {frames}"),
            )
            .await;
    }

    /// How long each painting since [`LivePage::watch_map_paints`] took, in ms.
    pub async fn map_paints(&self) -> Vec<f64> {
        serde_json::from_value(self.0.js("return window.paints").await).expect("paint times")
    }

    /// The events' text, newest first.
    pub async fn events(&self) -> String {
        self.0.text("#events").await
    }

    /// Waits until the newest event's time reads as the time of day, the browser's own
    /// within minutes.
    pub async fn wait_newest_event_at_time_of_day(&self) {
        self.0
            .until(
                "the newest event's time of day",
                "(() => { const t = document.querySelector('#events time').textContent; \
                  if (!/^\\d\\d:\\d\\d:\\d\\d$/.test(t)) return false; \
                  const [h, m, s] = t.split(':').map(Number); const d = new Date(); \
                  const diff = Math.abs(d.getHours() * 3600 + d.getMinutes() * 60 + d.getSeconds() \
                    - (h * 3600 + m * 60 + s)); \
                  return diff < 300 || diff > 86100; })()",
            )
            .await;
    }

    /// Waits until the console is live again after the gateway came back: no banner, and the
    /// run's state from a fresh snapshot (idle).
    pub async fn wait_reconnected(&self) {
        self.0
            .until(
                "the console to reconnect",
                &format!(
                    "!document.getElementById('offline') && {}",
                    phase_is("idle")
                ),
            )
            .await;
    }
}

/// The condition that the run card shows the run in `phase`.
fn phase_is(phase: &str) -> String {
    format!("document.getElementById('run-state').dataset.phase === '{phase}'")
}
