//! The run: its state and why it ended, progress, elapsed time, the lamp, and START and STOP
//! for operators (R-Start, R-Stop; nothing else drives the robot, R-NoManual).

use crate::model;
use shared::api::Role;
use shared::state::{Phase, Refusals, State};
use yew::prelude::*;

/// What it shows and where what the user does goes.
pub struct Props<'a> {
    pub state: &'a State,
    pub role: Role,
    /// A START or STOP is on its way.
    pub busy: bool,
    /// Why the last START or STOP failed.
    pub command_error: Option<String>,
    /// How long the run has gone on, in gateway ms.
    pub elapsed_ms: Option<u64>,
    /// `true` for START, `false` for STOP.
    pub on_command: Callback<bool>,
}

pub fn run_card(props: &Props<'_>) -> Html {
    let state = props.state;
    let run = &state.run;
    let (cleaned, reachable) = state.progress();
    let percent = if reachable == 0 {
        0.0
    } else {
        100.0 * cleaned as f64 / reachable as f64
    };
    let status_class = match run.phase {
        Phase::Cleaning => "state cleaning",
        Phase::Ended if model::ended_well(run) => "state good",
        Phase::Ended => "state bad",
        Phase::Idle => "state",
    };
    let refusals = state.conditions.refusals(&state.settings);
    let cleaning = run.phase == Phase::Cleaning;
    let can_start = !cleaning && refusals.is_empty() && !props.busy;
    let operator = props.role == Role::Operator;
    let controls = if operator {
        let (start, stop) = (props.on_command.clone(), props.on_command.clone());
        html! {
            <div class="controls">
                <button id="start" class="primary big" disabled={!can_start}
                    onclick={move |_| start.emit(true)}>{ "START" }</button>
                <button id="stop" class="danger big" disabled={!cleaning || props.busy}
                    onclick={move |_| stop.emit(false)}>{ "STOP" }</button>
            </div>
        }
    } else {
        html! { <p class="muted" id="viewer-note">{ "You are a viewer: only operators start and stop." }</p> }
    };
    let lamp = if state.lamp_on { "lamp on" } else { "lamp off" };
    let elapsed = props.elapsed_ms.map_or("not started".into(), |ms| {
        format!("{} elapsed", model::clock(ms))
    });
    html! {
        <section class="card run-card">
            <h2>{ "Run" }</h2>
            <p id="run-state" class={status_class} data-phase={format!("{:?}", run.phase).to_lowercase()}>
                { model::run_summary(run) }
            </p>
            <div id="progress" class="progress" role="progressbar" aria-label="cleaned of reachable so far"
                aria-valuemin="0" aria-valuemax={reachable.to_string()} aria-valuenow={cleaned.to_string()}>
                <div class="fill" style={format!("width:{percent:.1}%")}></div>
            </div>
            <p class="muted">
                <span id="progress-text">{ format!("{cleaned} of {reachable} tiles clean") }</span>
                { " · " }
                <span id="elapsed">{ elapsed }</span>
                if run.phase == Phase::Ended {
                    { format!(" · {} actions", run.actions) }
                }
            </p>
            <p class="lamp-line">
                <span id="lamp" class={lamp} data-on={state.lamp_on.to_string()} aria-hidden="true"></span>
                { if state.lamp_on { "Lamp on" } else { "Lamp off" } }
            </p>
            { controls }
            if operator && !cleaning && !refusals.is_empty() {
                <p class="muted" id="why-not">
                    { format!("START is not possible now: {}.", Refusals(&refusals)) }
                </p>
            }
            if let Some(error) = &props.command_error {
                <p id="command-error" class="error" role="alert">{ error }</p>
            }
        </section>
    }
}
