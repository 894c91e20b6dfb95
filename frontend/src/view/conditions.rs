//! The conditions START needs, each green or red (R-Start, R-TempOk, R-TimeOk).

use shared::state::State;
use yew::prelude::*;

fn item(id: &str, ok: bool, text: String) -> Html {
    html! {
        <li id={id.to_string()} class={if ok { "ok" } else { "bad" }} data-ok={ok.to_string()}>
            <span class="dot" aria-hidden="true"></span>
            <span class="sr">{ if ok { "OK: " } else { "Not OK: " } }</span>
            { text }
        </li>
    }
}

/// The Hue bridge, when one is configured: not a condition of START, but a lamp that cannot be
/// switched off must be seen.
fn lamp_health(state: &State) -> Html {
    let Some(health) = &state.lamp_health else {
        return Html::default();
    };
    let text = match (&health.last_error, health.ok) {
        (_, true) => format!("Hue bridge {} answering", health.bridge),
        (Some(error), false) => format!("Hue bridge {}: {error}", health.bridge),
        (None, false) => format!("Hue bridge {}: not heard from yet", health.bridge),
    };
    item("cond-lamp", health.ok, text)
}

pub fn conditions_card(state: &State) -> Html {
    let c = &state.conditions;
    let s = &state.settings;
    let temperature = match c.temperature {
        Some(t) => format!(
            "Temperature {t:.1} °C (at most {:.1} °C)",
            s.max_temperature
        ),
        None => format!("Temperature unknown (at most {:.1} °C)", s.max_temperature),
    };
    let time = match &c.time {
        Some(t) => format!("Time {t} (window {}–{})", s.window_start, s.window_end),
        None => format!("Time unknown (window {}–{})", s.window_start, s.window_end),
    };
    let robot = if c.robot_connected {
        "Robot connected"
    } else {
        "Robot not connected"
    };
    let at_start = if c.at_start {
        "Robot at the start-point"
    } else {
        "Robot not seen at the start-point"
    };
    html! {
        <section class="card">
            <h2>{ "Conditions" }</h2>
            <ul class="conditions">
                { item("cond-temperature", c.temperature_ok, temperature) }
                { item("cond-time", c.time_ok, time) }
                { item("cond-robot", c.robot_connected, robot.into()) }
                { item("cond-start", c.at_start, at_start.into()) }
                { lamp_health(state) }
            </ul>
        </section>
    }
}
