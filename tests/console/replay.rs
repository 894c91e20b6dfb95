//! A run's page: its outcome, and its path replayed over its map, a step at a time with the
//! scrubber or played at a speed.

use crate::browser::Browser;
use crate::history::HistoryPage;

#[derive(Clone, Copy)]
pub struct ReplayPage<'a>(pub &'a Browser);

impl<'a> ReplayPage<'a> {
    /// How the run ended, in words.
    pub async fn outcome(&self) -> String {
        self.0.text("#run-outcome").await
    }

    /// Where the robot is drawn, as the replay notes it.
    pub async fn robot(&self) -> Option<String> {
        self.0.data("#replay", "robot").await
    }

    /// The step drawn.
    pub async fn step(&self) -> Option<String> {
        self.0.data("#replay", "step").await
    }

    /// The path's last step, the scrubber's end.
    pub async fn last_step(&self) -> u64 {
        self.0
            .js("return Number(document.getElementById('scrubber').max)")
            .await
            .as_u64()
            .expect("the scrubber's last step")
    }

    /// Moves the scrubber to `step`, and waits until the robot is drawn there.
    pub async fn scrub_to(&self, step: u64) {
        self.0
            .js(&format!(
                "const s = document.getElementById('scrubber'); s.value = {step};
                 s.dispatchEvent(new Event('input', {{bubbles: true}}));"
            ))
            .await;
        self.0
            .until(
                &format!("the robot at step {step}"),
                &format!("document.getElementById('replay').dataset.step === '{step}'"),
            )
            .await;
    }

    /// The words under the replay on the step drawn.
    pub async fn caption(&self) -> String {
        self.0.text("#replay-step").await
    }

    /// Plays the replay at `speed`× and waits until it has played from the first step to the
    /// last and stopped by itself: how many different steps it drew on the way.
    pub async fn play_through_at(&self, speed: u32) -> u64 {
        let last = self.last_step().await;
        self.0
            .js(
                "window.steps = new Set(); const c = document.getElementById('replay');
                 new MutationObserver(() => window.steps.add(c.dataset.step))
                     .observe(c, {attributes: true, attributeFilter: ['data-step']});",
            )
            .await;
        self.0.click(&format!("#speed-{speed}")).await;
        self.0.click("#play").await;
        self.0
            .until(
                "the replay to play to the end",
                &format!(
                    "window.steps.has('0') \
                     && document.getElementById('replay').dataset.step === '{last}' \
                     && document.getElementById('play').textContent === 'Play'"
                ),
            )
            .await;
        self.0
            .js("return window.steps.size")
            .await
            .as_u64()
            .expect("a number of steps")
    }

    /// Back to the list of runs.
    pub async fn back(&self) -> HistoryPage<'a> {
        self.0.click("#back").await;
        self.0
            .until("the list again", "document.getElementById('runs')")
            .await;
        HistoryPage(self.0)
    }
}
