//! A run's page: its map with the path replayed over it (a scrubber over the steps, play and
//! pause, a choice of speed, the robot drawn at the step) and the run's facts beside it.

use super::history::local_time;
use super::legend::legend;
use crate::canvas::{Drawing, MapCanvas};
use crate::history::{self, Replay, Shown, SPEEDS};
use std::rc::Rc;
use web_sys::HtmlInputElement;
use yew::prelude::*;

/// What it shows and where what the user does goes.
pub struct Props<'a> {
    /// The run's id, for the heading while it is read.
    pub id: i64,
    /// `None` while the run is read.
    pub shown: Option<&'a Result<Rc<Shown>, String>>,
    pub replay: &'a Replay,
    pub resized: u32,
    /// Back to the list.
    pub on_back: Callback<()>,
    /// The scrubber moved to this step.
    pub on_seek: Callback<usize>,
    pub on_play_pause: Callback<()>,
    pub on_speed: Callback<u32>,
}

pub fn run_page(props: &Props<'_>) -> Html {
    let on_back = props.on_back.clone();
    let back = html! {
        <button id="back" onclick={move |_| on_back.emit(())}>{ "← All runs" }</button>
    };
    let shown = match props.shown {
        None => {
            return page(
                props.id,
                back,
                html! { <p class="muted">{ "Reading the run…" }</p> },
                Html::default(),
            )
        }
        Some(Err(e)) => {
            return page(
                props.id,
                back,
                html! { <p class="error" role="alert">{ e }</p> },
                Html::default(),
            )
        }
        Some(Ok(shown)) => shown,
    };
    let replay = props.replay;
    let drawing = Drawing::Replay {
        map: shown.map.clone(),
        path: shown.path.clone(),
        step: replay.step,
    };
    let label = format!(
        "The map run {} learned, {}×{} tiles, with the robot at step {} of its path",
        shown.run.id,
        shown.map.width(),
        shown.map.height(),
        replay.step
    );
    let caption = match history::pose_at(&shown.path, replay.step) {
        Some(pose) => format!(
            "Step {} of {}: at ({}, {}) facing {}",
            replay.step,
            replay.last,
            pose.pos.x,
            pose.pos.y,
            history::heading_words(pose.heading)
        ),
        None => "No path was recorded for this run.".into(),
    };
    let on_seek = props.on_seek.clone();
    let on_input = Callback::from(move |e: InputEvent| {
        let step = e
            .target_dyn_into::<HtmlInputElement>()
            .and_then(|input| input.value().parse::<usize>().ok());
        if let Some(step) = step {
            on_seek.emit(step);
        }
    });
    let on_play_pause = props.on_play_pause.clone();
    let speeds = SPEEDS.iter().map(|&speed| {
        let on_speed = props.on_speed.clone();
        let chosen = replay.speed == speed;
        html! {
            <button id={format!("speed-{speed}")} class={if chosen { "speed chosen" } else { "speed" }}
                aria-pressed={chosen.to_string()} onclick={move |_| on_speed.emit(speed)}>
                { format!("{speed}×") }
            </button>
        }
    });
    let map = html! {
        <>
        <MapCanvas id="replay" drawing={drawing} generation={props.resized} label={label} />
        <div class="player">
            <button id="play" class="primary" disabled={replay.last == 0}
                onclick={move |_| on_play_pause.emit(())}>
                { if replay.playing { "Pause" } else { "Play" } }
            </button>
            <input id="scrubber" type="range" min="0" max={replay.last.to_string()}
                value={replay.step.to_string()} aria-label="Step of the path" oninput={on_input} />
            <span class="speeds" role="group" aria-label="Play speed">{ for speeds }</span>
        </div>
        <p id="replay-step" class="muted">{ caption }</p>
        if !shown.learned {
            <p class="muted">{ "This run never ended, so no map was kept: its path is drawn on a blank room." }</p>
        }
        { legend(crate::draw::PATH_COLOUR, "the robot and the way it went") }
        </>
    };
    page(props.id, back, map, facts(shown))
}

/// The page around the map and the facts.
fn page(id: i64, back: Html, map: Html, facts: Html) -> Html {
    html! {
        <main class="grid">
            <section class="card map-card">
                <div class="title-line">{ back }<h2>{ format!("Run {id}") }</h2></div>
                { map }
            </section>
            <div class="side">{ facts }</div>
        </main>
    }
}

/// What the history says of the run.
fn facts(shown: &Shown) -> Html {
    let run = &shown.run;
    let ended = run.ended_at.as_deref().map_or("—".into(), local_time);
    html! {
        <section class="card">
            <h2>{ "How it went" }</h2>
            <dl id="run-facts" class="facts">
                <dt>{ "Outcome" }</dt>
                <dd id="run-outcome" class={classes!("outcome", history::outcome_class(run))}>{ history::outcome(run) }</dd>
                <dt>{ "Started" }</dt><dd>{ local_time(&run.started_at) }</dd>
                <dt>{ "Ended" }</dt><dd>{ ended }</dd>
                <dt>{ "Took" }</dt><dd>{ history::duration(run.duration_ms) }</dd>
                <dt>{ "Started by" }</dt><dd>{ &run.started_by }</dd>
                <dt>{ "Tiles cleaned" }</dt><dd>{ history::tiles(run) }</dd>
                <dt>{ "Actions" }</dt><dd>{ run.actions }</dd>
                <dt>{ "Bumps" }</dt><dd>{ run.bumps }</dd>
                <dt>{ "Poses in the path" }</dt><dd>{ shown.path.len() }</dd>
            </dl>
        </section>
    }
}
