//! The event log, newest first.

use crate::model;
use shared::state::{Level, LogEntry, State};
use yew::prelude::*;

pub fn events_card(state: &State) -> Html {
    html! {
        <section class="card">
            <h2>{ "Events" }</h2>
            <ol id="events" class="events">
                { for state.events.iter().rev().map(|e| html! {
                    <li class={if e.level == Level::Warning { "warn" } else { "" }}>
                        <time>{ time_of_day(e) }</time>{ " " }{ &e.text }
                    </li>
                }) }
            </ol>
        </section>
    }
}

/// The local time of day the event happened at, `HH:MM:SS`; an event without a wall-clock time
/// shows the gateway's time since it started instead.
fn time_of_day(entry: &LogEntry) -> String {
    if entry.wall_ms == 0 {
        return model::clock(entry.at_ms);
    }
    let at = js_sys::Date::new(&wasm_bindgen::JsValue::from_f64(entry.wall_ms as f64));
    format!(
        "{:02}:{:02}:{:02}",
        at.get_hours(),
        at.get_minutes(),
        at.get_seconds()
    )
}
