//! The map canvas: paints the [`Scene`](crate::draw::Scene) for the map it is given, the
//! robot, the sonars, start and end points and a path, at the device's pixel ratio.

use crate::browser::precise_ms;
use crate::draw::{self, Layout, Scene};
use crate::history;
use crate::preview::Preview;
use shared::pose::Estimate;
use shared::state::State;
use shared::{Pos, Pose, TileMap};
use std::rc::Rc;
use wasm_bindgen::JsCast;
use web_sys::{CanvasRenderingContext2d, HtmlCanvasElement};
use yew::prelude::*;

/// What a canvas shows.
#[derive(Clone, Debug, PartialEq)]
pub enum Drawing {
    /// The live map, the robot and the tiles it plans to drive over next.
    Live {
        map: TileMap,
        pose: Pose,
        /// Where the gateway believes the robot is, in floor units, when it keeps an estimate.
        estimate: Option<Estimate>,
        planned: Vec<Pos>,
    },
    /// The saved map and the path the cleaner would take over it, worked out once.
    Preview(Rc<Preview>),
    /// A run's learned map, small, for its line in the History list.
    Thumbnail(Rc<TileMap>),
    /// A run's map with its path replayed up to `step`: the trail so far, the robot there.
    Replay {
        map: Rc<TileMap>,
        path: Rc<Vec<Pose>>,
        step: usize,
    },
}

impl Drawing {
    /// The live part of `state`.
    pub fn live(state: &State) -> Drawing {
        Drawing::Live {
            map: state.map.clone(),
            pose: state.pose,
            estimate: state.estimate,
            planned: state.planned.clone(),
        }
    }
}

impl Drawing {
    fn map(&self) -> &TileMap {
        match self {
            Drawing::Live { map, .. } => map,
            Drawing::Preview(preview) => &preview.map,
            Drawing::Thumbnail(map) | Drawing::Replay { map, .. } => map,
        }
    }

    fn pose(&self) -> Option<Pose> {
        match self {
            Drawing::Live { pose, .. } => Some(*pose),
            Drawing::Replay { path, step, .. } => history::pose_at(path, *step),
            Drawing::Preview(_) | Drawing::Thumbnail(_) => None,
        }
    }

    /// Where the line goes, in canvas pixels: the plan from the robot, the preview's path
    /// from the start, or a replay's trail so far.
    fn line(&self, l: &Layout) -> Vec<(f64, f64)> {
        match self {
            Drawing::Live { planned, pose, .. } => l.path(Some(pose.pos), planned),
            Drawing::Preview(preview) => l.path(Some(Pos::new(0, 0)), &preview.path),
            Drawing::Thumbnail(_) => Vec::new(),
            Drawing::Replay { path, step, .. } => l.path(None, &history::trail(path, *step)),
        }
    }

    fn path_colour(&self) -> &'static str {
        match self {
            Drawing::Preview(_) => draw::PREVIEW_COLOUR,
            _ => draw::PATH_COLOUR,
        }
    }

    /// The step a replay shows and the robot's pose there (`x,y,heading`), for the page's
    /// readers and its tests.
    fn replayed(&self) -> (Option<String>, Option<String>) {
        let Drawing::Replay { step, .. } = self else {
            return (None, None);
        };
        let pose = self
            .pose()
            .map(|p| format!("{},{},{}", p.pos.x, p.pos.y, p.heading.letter()));
        (Some(step.to_string()), pose)
    }
}

#[derive(Properties, PartialEq, Clone)]
pub struct Props {
    pub drawing: Drawing,
    /// Changes when the window is resized, so the canvas is fitted again.
    pub generation: u32,
    pub id: AttrValue,
    pub label: AttrValue,
}

pub struct MapCanvas {
    canvas: NodeRef,
}

impl Component for MapCanvas {
    type Message = ();
    type Properties = Props;

    fn create(_: &Context<Self>) -> Self {
        MapCanvas {
            canvas: NodeRef::default(),
        }
    }

    fn view(&self, ctx: &Context<Self>) -> Html {
        let p = ctx.props();
        let cleaned = p.drawing.map().count(shared::Tile::Cleaned);
        let (step, robot) = p.drawing.replayed();
        html! {
            <div class="canvas-box">
                <canvas id={p.id.clone()} ref={self.canvas.clone()} role="img"
                    aria-label={p.label.clone()} data-cleaned={cleaned.to_string()}
                    data-step={step} data-robot={robot} />
            </div>
        }
    }

    fn rendered(&mut self, ctx: &Context<Self>, _first: bool) {
        if let Some(canvas) = self.canvas.cast::<HtmlCanvasElement>() {
            let started = precise_ms();
            paint(&canvas, &ctx.props().drawing);
            // How long the last frame took, for anyone checking the console keeps up.
            let took = precise_ms() - started;
            canvas
                .set_attribute("data-paint-ms", &format!("{took:.2}"))
                .ok();
        }
    }
}

fn paint(canvas: &HtmlCanvasElement, drawing: &Drawing) {
    let map = drawing.map();
    let Some(window) = web_sys::window() else {
        return;
    };
    let dpr = window.device_pixel_ratio().max(1.0);
    let width = canvas
        .parent_element()
        .map_or(320.0, |e| f64::from(e.client_width()));
    let max_h = window
        .inner_height()
        .ok()
        .and_then(|h| h.as_f64())
        .map_or(600.0, |h| h * 0.72);
    let height = Layout::height_for(width, map.width(), map.height(), max_h);
    let (px_w, px_h) = ((width * dpr).round() as u32, (height * dpr).round() as u32);
    if canvas.width() != px_w || canvas.height() != px_h {
        canvas.set_width(px_w);
        canvas.set_height(px_h);
        let style = format!("width:{width}px;height:{height}px");
        canvas.set_attribute("style", &style).ok();
    }
    let Some(ctx) = canvas
        .get_context("2d")
        .ok()
        .flatten()
        .and_then(|c| c.dyn_into::<CanvasRenderingContext2d>().ok())
    else {
        return;
    };
    ctx.set_transform(dpr, 0.0, 0.0, dpr, 0.0, 0.0).ok();
    ctx.clear_rect(0.0, 0.0, width, height);
    let scene = Scene::of(map, width, height);
    let l = scene.layout;
    for (tile, rects) in &scene.fills {
        ctx.set_fill_style_str(draw::colour(*tile));
        for r in rects {
            ctx.fill_rect(r.x, r.y, r.w, r.h);
        }
    }
    let grid = l.grid();
    if scene.grid_lines {
        ctx.begin_path();
        for x in 0..=l.width {
            let gx = l.left + f64::from(x) * l.tile;
            ctx.move_to(gx, grid.y);
            ctx.line_to(gx, grid.y + grid.h);
        }
        for y in 0..=l.height {
            let gy = l.top + f64::from(y) * l.tile;
            ctx.move_to(grid.x, gy);
            ctx.line_to(grid.x + grid.w, gy);
        }
        ctx.set_stroke_style_str("rgba(255,255,255,0.7)");
        ctx.set_line_width(1.0);
        ctx.stroke();
    }
    ctx.set_stroke_style_str("#444b55");
    ctx.set_line_width(1.5);
    ctx.stroke_rect(grid.x, grid.y, grid.w, grid.h);
    // Start and end points: rings inside their tiles.
    let ring = (l.tile * 0.08).max(1.5);
    let start = l.tile_rect(shared::Pos::new(0, 0));
    let end = l.tile_rect(shared::Pos::new(
        l.width.saturating_sub(1),
        l.height.saturating_sub(1),
    ));
    ctx.set_line_width(ring);
    for (r, colour) in [(start, draw::START_COLOUR), (end, draw::END_COLOUR)] {
        ctx.set_stroke_style_str(colour);
        ctx.stroke_rect(r.x + ring, r.y + ring, r.w - 2.0 * ring, r.h - 2.0 * ring);
    }
    ctx.set_fill_style_str(draw::SONAR_COLOUR);
    for s in l.sonars() {
        ctx.fill_rect(s.x, s.y, s.w, s.h);
    }
    let pose = drawing.pose();
    let path = drawing.line(&l);
    if path.len() > 1 {
        ctx.begin_path();
        ctx.set_stroke_style_str(drawing.path_colour());
        ctx.set_line_width((l.tile * 0.12).clamp(1.0, 4.0));
        for (i, (x, y)) in path.iter().enumerate() {
            if i == 0 {
                ctx.move_to(*x, *y);
            } else {
                ctx.line_to(*x, *y);
            }
        }
        ctx.stroke();
    }
    let estimate = match drawing {
        Drawing::Live { estimate, .. } => *estimate,
        _ => None,
    };
    if let Some(pose) = pose {
        // Where the gateway believes the robot is, with a ring of its doubt; else on its tile.
        let [a, b, c] = match &estimate {
            Some(e) => {
                let (at, (rx, ry)) = l.estimated(e);
                ctx.begin_path();
                ctx.ellipse(
                    at.0,
                    at.1,
                    rx.max(1.0),
                    ry.max(1.0),
                    0.0,
                    0.0,
                    std::f64::consts::TAU,
                )
                .ok();
                ctx.set_stroke_style_str(draw::ROBOT_COLOUR);
                ctx.set_line_width(1.0);
                ctx.stroke();
                l.arrow(at, e.heading)
            }
            None => l.robot(pose),
        };
        ctx.begin_path();
        ctx.move_to(a.0, a.1);
        ctx.line_to(b.0, b.1);
        ctx.line_to(c.0, c.1);
        ctx.close_path();
        ctx.set_fill_style_str(draw::ROBOT_COLOUR);
        ctx.fill();
        ctx.set_stroke_style_str("#ffffff");
        ctx.set_line_width(1.0);
        ctx.stroke();
    }
}
