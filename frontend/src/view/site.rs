//! A fleet's site: a card per robot (online or not, its run, progress, temperature, lamp, how
//! its last run ended, what would refuse a START, and a small live map), with START and STOP
//! on each robot the user operates (R-Start, R-Stop; nothing else drives a robot, R-NoManual),
//! and a way into each robot's live view.

use crate::canvas::{Drawing, MapCanvas};
use crate::model::{self, Site};
use shared::api::FleetRobot;
use shared::state::{Phase, Refusals};
use std::collections::{BTreeMap, BTreeSet};
use yew::prelude::*;

/// What it shows and where what the user does goes.
pub struct Props<'a> {
    /// `None` until the fleet's first overview.
    pub site: Option<&'a Site>,
    /// The robots the user may START and STOP.
    pub operated: &'a BTreeSet<String>,
    /// The robots a START or STOP is on its way to.
    pub busy: &'a BTreeSet<String>,
    /// Why the last START or STOP of a robot failed.
    pub errors: &'a BTreeMap<String, String>,
    /// Changes when the window is resized, so the small maps are fitted again.
    pub resized: u32,
    /// (robot, `true` for START).
    pub on_command: Callback<(String, bool)>,
    /// A robot was chosen: its live view.
    pub on_open: Callback<String>,
}

pub fn site(props: &Props<'_>) -> Html {
    let Some(site) = props.site else {
        return html! { <main class="grid"><p class="muted">{ "Waiting for the site's robots…" }</p></main> };
    };
    let online = site.robots.iter().filter(|r| r.online).count();
    html! {
        <main class="site">
            <h2 id="site-name">{ format!("Site {}: {online} of {} robots online", site.name, site.robots.len()) }</h2>
            if site.robots.is_empty() {
                <p class="muted">{ "No robot has joined the site yet." }</p>
            }
            <div class="robots">
                { for site.robots.iter().map(|robot| card(robot, props)) }
            </div>
        </main>
    }
}

fn card(robot: &FleetRobot, props: &Props<'_>) -> Html {
    let name = robot.robot.clone();
    let cleaning = robot.phase == Some(Phase::Cleaning);
    let busy = props.busy.contains(&name);
    let percent = if robot.reachable == 0 {
        0.0
    } else {
        100.0 * robot.cleaned as f64 / robot.reachable as f64
    };
    let phase = match (robot.online, robot.phase) {
        (false, _) => "offline",
        (true, None) => "connecting",
        (true, Some(Phase::Idle)) => "idle",
        (true, Some(Phase::Cleaning)) => "cleaning",
        (true, Some(Phase::Ended)) => "ended",
    };
    let summary = match (robot.online, robot.phase, &robot.reason) {
        (false, _, _) => "Offline".to_owned(),
        (true, Some(Phase::Ended), Some(reason)) => format!("Ended: {reason}"),
        (true, Some(Phase::Cleaning), _) => "Cleaning".to_owned(),
        (true, Some(_), _) => "Ready".to_owned(),
        (true, None, _) => "Connecting…".to_owned(),
    };
    let can_start = robot.online && !cleaning && robot.refusals.is_empty() && !busy;
    let controls = if props.operated.contains(&name) {
        let (start, stop) = (props.on_command.clone(), props.on_command.clone());
        let (a, b) = (name.clone(), name.clone());
        html! {
            <div class="controls">
                <button class="primary start" disabled={!can_start}
                    onclick={move |_| start.emit((a.clone(), true))}>{ "START" }</button>
                <button class="danger stop" disabled={!cleaning || busy || !robot.online}
                    onclick={move |_| stop.emit((b.clone(), false))}>{ "STOP" }</button>
            </div>
        }
    } else {
        Html::default()
    };
    let temperature = robot
        .temperature
        .map_or("temperature unknown".into(), |t| format!("{t:.1} °C"));
    let ended_class = match &robot.reason {
        Some(shared::state::EndReason::Completed) => "state good",
        Some(_) => "state bad",
        None => "state",
    };
    let status_class = if cleaning {
        "state cleaning"
    } else {
        ended_class
    };
    let picture = match (&robot.map, robot.pose) {
        (Some(map), Some(pose)) => html! {
            <div class="card-map">
                <MapCanvas id={format!("card-map-{name}")} generation={props.resized}
                    label={format!("{name}'s map: {} of {} tiles clean", robot.cleaned, robot.tiles)}
                    drawing={Drawing::Live { map: map.clone(), pose, estimate: None, planned: Vec::new() }} />
            </div>
        },
        _ => Html::default(),
    };
    let on_open = props.on_open.clone();
    let open = name.clone();
    html! {
        <section class="card robot" id={format!("robot-{name}")} data-robot={name.clone()}
            data-phase={phase} data-online={robot.online.to_string()}>
            <h3>{ &name }</h3>
            <p class={status_class}>{ summary }</p>
            { picture }
            <div class="progress" role="progressbar" aria-label={format!("{name}: cleaned of reachable")}
                aria-valuemin="0" aria-valuemax={robot.reachable.to_string()}
                aria-valuenow={robot.cleaned.to_string()}>
                <div class="fill" style={format!("width:{percent:.1}%")}></div>
            </div>
            <p class="muted">
                { format!("{} of {} tiles clean · {temperature} · ", robot.cleaned, robot.reachable) }
                <span class={if robot.lamp_on { "lamp on" } else { "lamp off" }} aria-hidden="true"></span>
                { if robot.lamp_on { " lamp on" } else { " lamp off" } }
            </p>
            { controls }
            <button class="open" onclick={move |_| on_open.emit(open.clone())}>
                { format!("Live view of {name}") }
            </button>
            if robot.online && !cleaning && !robot.refusals.is_empty() {
                <p class="muted why-not">
                    { format!("START is not possible now: {}.", Refusals(&robot.refusals)) }
                </p>
            }
            if let Some(error) = props.errors.get(&name) {
                <p class="error command-error" role="alert">{ error }</p>
            }
            if let (Some(start), Some(end)) = (robot.started_at_ms, robot.ended_at_ms) {
                <p class="muted">{ format!("Last run: {}", model::clock(end.saturating_sub(start))) }</p>
            }
        </section>
    }
}
