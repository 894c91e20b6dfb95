//! The History tab's list: the runs, newest first, each with when it started, how long it
//! took, how it ended, its tiles, who started it and a small picture of the map it learned; on
//! a fleet, the robot too, and the list narrowed by robot and by outcome.

use crate::canvas::{Drawing, MapCanvas};
use crate::history::{self, RunFilter, Runs, OUTCOMES};
use shared::api::RunSummary;
use web_sys::HtmlSelectElement;
use yew::prelude::*;

/// What it shows and where what the user does goes.
pub struct Props<'a> {
    pub runs: &'a Runs,
    /// On a fleet: the site's robots, to filter by.
    pub robots: Option<Vec<String>>,
    /// A run was picked: its id.
    pub on_open: Callback<i64>,
    /// The next, older page.
    pub on_more: Callback<()>,
    /// The list narrowed otherwise.
    pub on_filter: Callback<RunFilter>,
}

pub fn history_tab(props: &Props<'_>) -> Html {
    let runs = props.runs;
    let list = if runs.runs.is_empty() && !runs.loading && runs.error.is_none() {
        html! { <p class="muted" id="no-runs">{ "No run has been recorded yet." }</p> }
    } else {
        html! {
            <ol id="runs" class="runs" data-loading={runs.loading.to_string()}>
                { for runs.runs.iter().map(|r| line(r, runs, &props.on_open)) }
            </ol>
        }
    };
    let on_more = props.on_more.clone();
    html! {
        <main class="grid single">
            <section class="card">
                <h2>{ "History" }</h2>
                if let Some(robots) = &props.robots {
                    { filters(&runs.filter, robots, &props.on_filter) }
                }
                { list }
                if runs.loading {
                    <p class="muted">{ "Reading the history…" }</p>
                }
                if let Some(error) = &runs.error {
                    <p id="history-error" class="error" role="alert">{ error }</p>
                }
                if runs.next_before.is_some() && !runs.loading {
                    <button id="more" onclick={move |_| on_more.emit(())}>{ "More" }</button>
                }
            </section>
        </main>
    }
}

/// A fleet's filters: a robot, an outcome, or all.
fn filters(filter: &RunFilter, robots: &[String], on_filter: &Callback<RunFilter>) -> Html {
    let choice = |id: &str,
                  label: &str,
                  all: &str,
                  options: Vec<String>,
                  chosen: &Option<String>,
                  set: fn(&mut RunFilter, Option<String>)| {
        let (filter, on_filter) = (filter.clone(), on_filter.clone());
        let onchange = move |e: Event| {
            let Some(select) = e.target_dyn_into::<HtmlSelectElement>() else {
                return;
            };
            let value = select.value();
            let mut next = filter.clone();
            set(&mut next, (!value.is_empty()).then_some(value));
            on_filter.emit(next);
        };
        html! {
            <label>{ label }
                <select id={id.to_string()} {onchange}>
                    <option value="" selected={chosen.is_none()}>{ all }</option>
                    { for options.into_iter().map(|o| {
                        let selected = chosen.as_deref() == Some(o.as_str());
                        html! { <option value={o.clone()} {selected}>{ o.replace('_', " ") }</option> }
                    }) }
                </select>
            </label>
        }
    };
    html! {
        <div class="filters">
            { choice("filter-robot", "Robot ", "every robot", robots.to_vec(), &filter.robot,
                |f, v| f.robot = v) }
            { choice("filter-outcome", "Outcome ", "any end",
                OUTCOMES.iter().map(|o| o.to_string()).collect(), &filter.outcome,
                |f, v| f.outcome = v) }
        </div>
    }
}

/// One run's line: a button that opens its page.
fn line(run: &RunSummary, runs: &Runs, on_open: &Callback<i64>) -> Html {
    let id = run.id;
    let on_open = on_open.clone();
    // Until its map has come (and for a run without one), a blank square holds its place.
    let picture = match runs.map(id) {
        Some(map) => html! {
            <MapCanvas id={format!("thumb-{id}")} drawing={Drawing::Thumbnail(map.clone())}
                generation={0} label={format!("The map run {id} learned")} />
        },
        None => html! { <span class="thumb-blank"></span> },
    };
    let outcome_class = classes!("outcome", history::outcome_class(run));
    html! {
        <li key={id} data-run={id.to_string()} data-outcome={run.outcome.clone().unwrap_or_default()}>
            <button class="run-line" onclick={move |_| on_open.emit(id)}>
                <span class="thumb" aria-hidden="true">{ picture }</span>
                <span class="run-facts">
                    <span class="when">{ local_time(&run.started_at) }</span>
                    if let Some(robot) = &run.robot {
                        <span class="robot">{ robot }</span>
                    }
                    <span class={outcome_class}>{ history::outcome(run) }</span>
                    <span class="muted">
                        { format!("{} · {} · started by {}", history::duration(run.duration_ms),
                            history::tiles(run), run.started_by) }
                    </span>
                </span>
            </button>
        </li>
    }
}

/// A moment of the history, as the date and time of day in this browser's time zone (as the event
/// times are); the gateway's own text when the browser cannot read it.
pub fn local_time(rfc3339: &str) -> String {
    let at = js_sys::Date::new(&wasm_bindgen::JsValue::from_str(rfc3339));
    if at.get_time().is_nan() {
        return rfc3339.to_string();
    }
    history::date_time(
        at.get_full_year(),
        at.get_month() + 1,
        at.get_date(),
        at.get_hours(),
        at.get_minutes(),
    )
}
