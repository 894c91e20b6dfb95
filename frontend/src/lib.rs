//! The browser console: it renders the gateway's state and sends START and STOP, nothing else
//! (R-NoManual). It holds no cleaning logic: the map preview runs the `shared` cleaner.
//!
//! - [`model`]: the console's copy of the state and the rules that keep it current.
//! - [`draw`]: where everything goes on the map canvas.
//! - [`preview`]: the coverage path over the saved map.
//! - `app` (wasm only): the Yew components, the REST calls and the WebSocket.

pub mod draw;
pub mod model;
pub mod preview;

#[cfg(target_arch = "wasm32")]
mod app;
#[cfg(target_arch = "wasm32")]
mod canvas;
#[cfg(target_arch = "wasm32")]
mod net;

/// The entry point the bundle's loader calls.
#[cfg(target_arch = "wasm32")]
#[wasm_bindgen::prelude::wasm_bindgen(start)]
pub fn start() {
    yew::Renderer::<app::App>::new().render();
}
