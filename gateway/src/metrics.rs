//! Metrics in the Prometheus text format for `GET /metrics`.
//!
//! The parts count through the `metrics` facade (a counter is bumped where its event happens,
//! with no handle passed down to it), and one process-wide recorder keeps the values and
//! renders them. Runs are counted from the published state (by
//! [`crate::observers::spawn_run_counter`]), so the supervisor stays pure.

use metrics_exporter_prometheus::{PrometheusBuilder, PrometheusHandle};
use shared::state::EndReason;
use std::sync::OnceLock;

/// Runs ended, by outcome.
pub(crate) const RUNS: &str = "ddr_runs_total";
/// Actions sent to the robot in ended runs.
pub(crate) const ACTIONS: &str = "ddr_actions_total";
/// Blocked forward moves in ended runs.
pub(crate) const BUMPS: &str = "ddr_bumps_total";
/// WebSocket clients connected now.
pub(crate) const WS_CLIENTS: &str = "ddr_ws_clients";
/// Logins refused for a wrong user name or password.
pub(crate) const LOGIN_FAILURES: &str = "ddr_login_failures_total";
/// Connections to the robot made again after one was lost.
pub(crate) const ROBOT_RECONNECTS: &str = "ddr_robot_link_reconnects_total";
/// Connections to the MQTT broker made again after one was lost, by session.
pub(crate) const MQTT_RECONNECTS: &str = "ddr_mqtt_reconnects_total";
/// Requests to the Hue bridge that failed.
pub(crate) const HUE_ERRORS: &str = "ddr_hue_errors_total";

static HANDLE: OnceLock<Option<PrometheusHandle>> = OnceLock::new();

/// The process's recorder, installed at the first call; `None` if another recorder was
/// installed first (the metrics are then that recorder's business).
pub(crate) fn handle() -> Option<&'static PrometheusHandle> {
    HANDLE
        .get_or_init(|| {
            let recorder = PrometheusBuilder::new().build_recorder();
            let handle = recorder.handle();
            metrics::set_global_recorder(recorder).ok()?;
            describe();
            Some(handle)
        })
        .as_ref()
}

fn describe() {
    use metrics::{describe_counter, describe_gauge};
    describe_counter!(RUNS, "Runs ended, by outcome.");
    describe_counter!(ACTIONS, "Actions sent to the robot in ended runs.");
    describe_counter!(BUMPS, "Blocked forward moves in ended runs.");
    describe_gauge!(WS_CLIENTS, "WebSocket clients connected now.");
    describe_counter!(LOGIN_FAILURES, "Logins refused for wrong credentials.");
    describe_counter!(
        ROBOT_RECONNECTS,
        "Robot connections made again after a loss."
    );
    describe_counter!(
        MQTT_RECONNECTS,
        "MQTT connections made again after a loss, by session."
    );
    describe_counter!(HUE_ERRORS, "Requests to the Hue bridge that failed.");
    // Present from the start, so a dashboard sees zeros rather than nothing.
    metrics::gauge!(WS_CLIENTS).set(0.0);
    for name in [ACTIONS, BUMPS, LOGIN_FAILURES, ROBOT_RECONNECTS, HUE_ERRORS] {
        metrics::counter!(name).absolute(0);
    }
}

/// The text Prometheus scrapes.
pub(crate) fn render() -> String {
    handle().map(PrometheusHandle::render).unwrap_or_default()
}

/// The `outcome` label of a run that ended for `reason`.
pub(crate) fn outcome(reason: &EndReason) -> &'static str {
    match reason {
        EndReason::Completed => "completed",
        EndReason::NotConfirmed => "not_confirmed",
        EndReason::Stopped { .. } => "stopped",
        EndReason::TooHot { .. } => "too_hot",
        EndReason::OutOfHours { .. } => "out_of_hours",
        EndReason::SensorLost { .. } => "sensor_lost",
        EndReason::EndUnreachable => "end_unreachable",
        EndReason::RobotLinkLost { .. } => "robot_link_lost",
        EndReason::RobotNotMoving => "robot_not_moving",
        EndReason::Shutdown => "shutdown",
    }
}
