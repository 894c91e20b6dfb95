//! The bar across the top: the tabs, who is logged in, and logging out.

use super::Tab;
use shared::api::Role;
use yew::prelude::*;

/// What it shows and where what the user does goes.
pub struct Props {
    pub tab: Tab,
    /// A fleet's console: the site and its history, and no tab of one robot.
    pub fleet: bool,
    pub username: AttrValue,
    pub role: Role,
    pub on_show: Callback<Tab>,
    /// On a fleet's console, back to the site from a robot's live view.
    pub on_site: Callback<()>,
    pub on_logout: Callback<()>,
}

pub fn top_bar(props: &Props) -> Html {
    let tab = |t: Tab, name: &str, id: &str| {
        let class = if props.tab == t { "tab active" } else { "tab" };
        let on_show = props.on_show.clone();
        html! {
            <button id={id.to_string()} class={class} onclick={move |_| on_show.emit(t)}>
                { name }
            </button>
        }
    };
    let on_logout = props.on_logout.clone();
    let on_site = props.on_site.clone();
    html! {
        <header class="bar">
            <span class="brand">{ "ddr" }</span>
            if props.fleet {
                <nav>
                    // The site, and a robot's live view from it, are the fleet's Live tab.
                    <button id="tab-site" class={if props.tab == Tab::Live { "tab active" } else { "tab" }}
                        onclick={move |_| on_site.emit(())}>
                        { "Site" }
                    </button>
                    { tab(Tab::History, "History", "tab-history") }
                </nav>
            } else {
                <nav>
                    { tab(Tab::Live, "Live", "tab-live") }
                    { tab(Tab::Preview, "Map preview", "tab-preview") }
                    { tab(Tab::History, "History", "tab-history") }
                </nav>
            }
            <span class="who" id="who">{ format!("{} · {}", props.username, props.role.as_str()) }</span>
            <button id="logout" class="quiet" onclick={move |_| on_logout.emit(())}>{ "Log out" }</button>
        </header>
    }
}
