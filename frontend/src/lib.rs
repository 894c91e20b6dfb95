//! The browser console. It renders the gateway's state and sends START and STOP.
