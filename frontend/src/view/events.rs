//! The event log, newest first.

use crate::model;
use shared::state::{Level, State};
use yew::prelude::*;

pub fn events_card(state: &State) -> Html {
    html! {
        <section class="card">
            <h2>{ "Events" }</h2>
            <ol id="events" class="events">
                { for state.events.iter().rev().map(|e| html! {
                    <li class={if e.level == Level::Warning { "warn" } else { "" }}>
                        <time>{ model::clock(e.at_ms) }</time>{ " " }{ &e.text }
                    </li>
                }) }
            </ol>
        </section>
    }
}
