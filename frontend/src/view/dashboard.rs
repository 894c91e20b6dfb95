//! The live tab: the map beside the run, the conditions and the events.

use super::conditions::conditions_card;
use super::events::events_card;
use super::legend::legend;
use super::run_card::{self, run_card};
use crate::canvas::{Drawing, MapCanvas};
use shared::api::Role;
use shared::state::State;
use yew::prelude::*;

/// What it shows and where what the user does goes.
pub struct Props<'a> {
    /// `None` until the gateway's first snapshot.
    pub state: Option<&'a State>,
    pub role: Role,
    pub busy: bool,
    pub command_error: Option<String>,
    pub elapsed_ms: Option<u64>,
    /// Changes when the window is resized, so the canvas is fitted again.
    pub resized: u32,
    pub on_command: Callback<bool>,
}

pub fn dashboard(props: &Props<'_>) -> Html {
    let Some(state) = props.state else {
        return html! { <main class="grid"><p class="muted">{ "Waiting for the gateway's state…" }</p></main> };
    };
    let label = format!(
        "The room's map, {}×{} tiles: {} cleaned",
        state.map.width(),
        state.map.height(),
        state.map.count(shared::Tile::Cleaned)
    );
    html! {
        <main class="grid">
            <section class="card map-card">
                <h2>{ "Map" }</h2>
                <MapCanvas id="map" drawing={Drawing::live(state)}
                    generation={props.resized} label={label} />
                { legend(crate::draw::PATH_COLOUR, "robot and its plan") }
            </section>
            <div class="side">
                { run_card(&run_card::Props {
                    state,
                    role: props.role,
                    busy: props.busy,
                    command_error: props.command_error.clone(),
                    elapsed_ms: props.elapsed_ms,
                    on_command: props.on_command.clone(),
                }) }
                { conditions_card(state) }
                { events_card(state) }
            </div>
        </main>
    }
}
