//! What each colour on a map canvas means.

use crate::draw::{self, LEGEND};
use yew::prelude::*;

/// The legend under a map, with what its line is (the robot's plan, the coverage path, a
/// replay's trail) and the line's colour.
pub fn legend(line_colour: &str, line_name: &str) -> Html {
    html! {
        <ul class="legend">
            { for LEGEND.iter().map(|(_, colour, name)| html! {
                <li><span class="swatch" style={format!("background:{colour}")}></span>{ *name }</li>
            }) }
            <li><span class="swatch ring" style={format!("border-color:{}", draw::START_COLOUR)}></span>{ "start" }</li>
            <li><span class="swatch ring" style={format!("border-color:{}", draw::END_COLOUR)}></span>{ "end" }</li>
            <li><span class="swatch" style={format!("background:{}", draw::SONAR_COLOUR)}></span>{ "sonar" }</li>
            <li><span class="swatch line" style={format!("background:{line_colour}")}></span>{ line_name }</li>
        </ul>
    }
}
