//! What each colour on a map canvas means.

use crate::draw::{self, LEGEND};
use yew::prelude::*;

/// The legend under the live map (`live`: the robot and its plan) or the preview (the
/// coverage path).
pub fn legend(live: bool) -> Html {
    html! {
        <ul class="legend">
            { for LEGEND.iter().map(|(_, colour, name)| html! {
                <li><span class="swatch" style={format!("background:{colour}")}></span>{ *name }</li>
            }) }
            <li><span class="swatch ring" style={format!("border-color:{}", draw::START_COLOUR)}></span>{ "start" }</li>
            <li><span class="swatch ring" style={format!("border-color:{}", draw::END_COLOUR)}></span>{ "end" }</li>
            <li><span class="swatch" style={format!("background:{}", draw::SONAR_COLOUR)}></span>{ "sonar" }</li>
            if live {
                <li><span class="swatch line" style={format!("background:{}", draw::PATH_COLOUR)}></span>{ "robot and its plan" }</li>
            } else {
                <li><span class="swatch line" style={format!("background:{}", draw::PREVIEW_COLOUR)}></span>{ "coverage path" }</li>
            }
        </ul>
    }
}
