//! The MQTT devices: the sensors and the virtual sensors against the embedded broker and
//! mosquitto, `ddr sensor`, and the lamps (blinker, mock lamp, Hue adapter).

#[path = "../support/mod.rs"]
mod support;

mod lamp;
mod mosquitto;
mod sensor_cmd;
mod sensors;
mod virtual_sensors;
