//! The History: the runs listed newest first, each with its outcome and a small map, and the
//! way into a run's replay.

use crate::browser::Browser;
use crate::replay::ReplayPage;
use crate::shell::Shell;

/// How often the History is opened again while the run just ended is not listed yet.
const TRIES: usize = 20;

/// A run as the list shows it.
#[derive(Debug, Default)]
pub struct ListedRun {
    /// Its `data-outcome`: `stopped`, …
    pub outcome: String,
    /// Its row's words.
    pub text: String,
}

#[derive(Clone, Copy)]
pub struct HistoryPage<'a>(pub &'a Browser);

impl<'a> HistoryPage<'a> {
    /// The newest run listed; empty if none is.
    pub async fn newest_run(&self) -> ListedRun {
        let found = self
            .0
            .js("const r = document.querySelector('#runs li'); \
                 return r ? [r.dataset.outcome || '', r.textContent] : ['', '']")
            .await;
        let [outcome, text]: [String; 2] = serde_json::from_value(found).expect("a run's row");
        ListedRun { outcome, text }
    }

    /// The history is written behind the live state: while the newest run listed has not
    /// ended with `outcome`, the tab is opened again (it lists afresh), [`TRIES`] listings in
    /// all. The newest run the last listing showed.
    pub async fn newest_run_once_it_is(&self, outcome: &str) -> ListedRun {
        let mut newest = self.newest_run().await;
        for _ in 1..TRIES {
            if newest.outcome == outcome {
                break;
            }
            Shell(self.0).open_history().await;
            newest = self.newest_run().await;
        }
        newest
    }

    /// Waits for the small map of a run that ended with `outcome` (it follows the list).
    pub async fn wait_picture_of(&self, outcome: &str) {
        self.0
            .until(
                &format!("the map picture of a run {outcome}"),
                &format!("document.querySelector('#runs li[data-outcome=\"{outcome}\"] canvas')"),
            )
            .await;
    }

    /// On a fleet: narrows the list to `robot` (`""`: every robot), once it is listed again.
    pub async fn filter_by_robot(&self, robot: &str) {
        self.0
            .js(&format!(
                "const s = document.getElementById('filter-robot'); s.value = '{robot}'; \
                 s.dispatchEvent(new Event('change'));"
            ))
            .await;
        self.0
            .until(
                "the list narrowed",
                "document.querySelector('#runs[data-loading=\"false\"]') \
                 || document.getElementById('no-runs')",
            )
            .await;
    }

    /// How many runs are listed.
    pub async fn listed(&self) -> usize {
        let n = self
            .0
            .js("return document.querySelectorAll('#runs li').length")
            .await;
        n.as_u64().unwrap_or(0) as usize
    }

    /// Opens the newest run's page, its replay.
    pub async fn open_newest_run(&self) -> ReplayPage<'a> {
        self.0.click("#runs li button").await;
        self.0
            .until(
                "the run's replay",
                "document.getElementById('replay') && document.getElementById('scrubber')",
            )
            .await;
        ReplayPage(self.0)
    }
}
