//! The browser's clocks, for the components that show or measure time.

/// The wall clock, ms since the Unix epoch: token expiry and the gateway's time between updates.
pub fn now_ms() -> f64 {
    js_sys::Date::now()
}

/// A monotonic clock with sub-millisecond resolution, for measuring the console's own work.
pub fn precise_ms() -> f64 {
    web_sys::window()
        .and_then(|w| w.performance())
        .map_or_else(js_sys::Date::now, |p| p.now())
}
