//! The browser console: it renders the gateway's state and sends START and STOP, nothing else
//! (R-NoManual). It holds no cleaning logic: the map preview runs the `shared` cleaner.
//!
//! - [`model`]: the console's copy of the state and the rules that keep it current.
//! - [`draw`]: where everything goes on the map canvas.
//! - [`preview`]: the coverage path over the saved map.
//! - [`history`]: the History tab's list, a run's replay, and a run's facts in words.
//!
//! The browser-only parts (wasm32):
//! - `app`: the root component: the session, the live socket and the tab, routing each message
//!   to its page (login, live, preview, history and a run's replay), which makes its own calls.
//! - `view`: the components it draws with, one per file.
//! - `canvas`: the map canvas.
//! - `net`: the gateway over HTTP and the WebSocket.
//! - `session`, `browser`: the session in the tab's storage; the browser's clocks.

pub mod draw;
pub mod history;
pub mod model;
pub mod preview;

#[cfg(target_arch = "wasm32")]
mod app;
#[cfg(target_arch = "wasm32")]
mod browser;
#[cfg(target_arch = "wasm32")]
mod canvas;
#[cfg(target_arch = "wasm32")]
mod net;
#[cfg(target_arch = "wasm32")]
mod session;
#[cfg(target_arch = "wasm32")]
mod view;

/// The entry point the bundle's loader calls.
#[cfg(target_arch = "wasm32")]
#[wasm_bindgen::prelude::wasm_bindgen(start)]
pub fn start() {
    yew::Renderer::<app::App>::new().render();
}
