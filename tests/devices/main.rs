//! The MQTT devices: the sensors and the virtual sensors against the embedded broker and
//! mosquitto, `ddr sensor`, the lamps (blinker, mock lamp, Hue adapter), and Home Assistant's
//! view of it all.

#[path = "../support/mod.rs"]
mod support;

mod homeassistant;
mod lamp;
mod mosquitto;
mod sensor_cmd;
mod sensors;
mod virtual_sensors;
