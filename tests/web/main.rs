//! The web side against the whole running system: the REST API, login and static files, and
//! the live WebSocket, and attacks on a running `ddr serve` (security).

#[path = "../support/mod.rs"]
mod support;

mod history;
mod rest;
mod router;
mod security;
mod ws;
