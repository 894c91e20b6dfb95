//! What the live socket is doing, when it is not live: connecting, or down until the next try.

use crate::browser::now_ms;
use crate::model::Link;
use yew::prelude::*;

/// The banner for the socket's `link`; drawn again every second, so the countdown runs on.
pub fn banner(link: Link) -> Html {
    match link {
        Link::Live => html! {},
        Link::Connecting => html! {
            <div id="offline" class="banner" role="status">{ "Connecting to the gateway…" }</div>
        },
        Link::Down { retry_at_ms } => {
            let secs = ((retry_at_ms - now_ms()) / 1000.0).ceil().max(0.0);
            html! {
                <div id="offline" class="banner down" role="alert">
                    { format!("The gateway is unreachable. Trying again in {secs} s…") }
                </div>
            }
        }
    }
}
