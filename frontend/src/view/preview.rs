//! The map preview tab: the saved map with the path the cleaner would take over it, worked
//! out in this browser by the gateway's own cleaner.

use super::legend::legend;
use crate::canvas::{Drawing, MapCanvas};
use crate::preview::Preview;
use shared::Outcome;
use std::rc::Rc;
use yew::prelude::*;

/// What it shows and where what the user does goes.
pub struct Props {
    /// `None` while it is worked out.
    pub preview: Option<Result<Rc<Preview>, String>>,
    /// While it is worked out: tiles cleaned so far, and how many there are.
    pub progress: Option<(usize, usize)>,
    /// How long working it out took in this browser.
    pub compute_ms: f64,
    pub resized: u32,
}

pub fn preview_tab(props: &Props) -> Html {
    let body = match &props.preview {
        None => {
            let progress = match props.progress {
                Some((cleaned, tiles)) if tiles > 0 => {
                    format!(" {} of {tiles} tiles", cleaned.min(tiles))
                }
                _ => String::new(),
            };
            html! {
                <p id="preview-working" class="muted">
                    { format!("Working out the cleaner's path…{progress}") }
                </p>
            }
        }
        Some(Err(e)) => html! { <p class="error">{ e }</p> },
        Some(Ok(p)) => {
            let outcome = match p.outcome {
                Outcome::Completed => "ends at the end-point",
                _ => "cannot reach the end-point",
            };
            let (label, tries) = if p.second_run {
                (
                    "The saved map with the next run's route",
                    "saved obstacles tried",
                )
            } else {
                ("No saved map yet: a first run's route", "bumps")
            };
            let label = format!("{label}: {} actions", p.actions);
            html! {
                <>
                <MapCanvas id="preview" drawing={Drawing::Preview(p.clone())}
                    generation={props.resized} label={label} />
                <p id="preview-summary" data-compute-ms={format!("{:.1}", props.compute_ms)}>
                    { format!("{} actions ({} forward, {} turns, {} {tries}); the run {outcome}. \
                        Worked out in {:.0} ms in this browser.",
                        p.actions, p.forward, p.turns, p.bumps, props.compute_ms) }
                </p>
                { legend(crate::draw::PREVIEW_COLOUR, "coverage path") }
                </>
            }
        }
    };
    html! {
        <main class="grid single">
            <section class="card map-card">
                <h2>{ "Saved map and the path the cleaner would take" }</h2>
                <p class="muted">{ "Computed in this browser by the gateway's own cleaner, taking the saved map as the truth." }</p>
                { body }
            </section>
        </main>
    }
}
