//! The web side against the whole running system: the REST API, login and static files, and
//! the live WebSocket.

#[path = "../support/mod.rs"]
mod support;

mod rest;
mod ws;
