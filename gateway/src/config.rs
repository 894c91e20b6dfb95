//! The gateway's configuration: a TOML file, then environment variables, then flags.
//!
//! Every key has a default, so `ddr serve` with no file at all runs the whole system on
//! loopback. Environment variables are `DDR_` and the key path joined by `__`, e.g.
//! `DDR_CLEANING__MAX_TEMPERATURE=28` or `DDR_ROBOT__ADDRESS=10.0.0.5:8999`. `ddr.example.toml`
//! at the repository's root documents every key.

use crate::fleet::config::FleetConfig;
use crate::history::config::HistoryConfig;
use crate::homeassistant::config::HomeAssistantConfig;
use crate::lamp::config::LampConfig;
use crate::mqtt::config::MqttConfig;
use crate::robot::config::RobotConfig;
use crate::sensors::config::SensorsConfig;
use crate::site::config::SiteConfig;
use crate::supervisor::config::CleaningConfig;
use crate::web::config::WebConfig;
use figment::providers::{Env, Format, Serialized, Toml};
use figment::Figment;
use serde::{Deserialize, Serialize};
use std::net::SocketAddr;
use std::path::{Path, PathBuf};

/// The whole configuration.
#[derive(Deserialize, Serialize, Clone, Debug, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct Config {
    /// Simulated time runs this many times faster than real time: 1 with a real robot; more
    /// for a quick demo against the built-in room (which then runs at the same scale).
    pub time_scale: f64,
    /// The folder the gateway keeps what it makes and learns in: the users, the secrets, the
    /// revoked tokens, the MQTT credentials, `maps_dir` and the history. Each of those given as a relative path is taken
    /// relative to it (`"."`: the current folder, as before there was one).
    pub data_dir: PathBuf,
    /// The folder the learned map is saved in (one file per grid size).
    pub maps_dir: PathBuf,
    pub cleaning: CleaningConfig,
    pub room: RoomConfigSection,
    pub robot: RobotConfig,
    pub mqtt: MqttConfig,
    pub sensors: SensorsConfig,
    pub lamp: LampConfig,
    pub web: WebConfig,
    pub homeassistant: HomeAssistantConfig,
    pub history: HistoryConfig,
    /// The site this gateway joins, if any (`[site]`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub site: Option<SiteConfig>,
    /// What `ddr fleet` keeps (`[fleet]`): the site's history.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub fleet: Option<FleetConfig>,
}

impl Default for Config {
    fn default() -> Self {
        Config {
            time_scale: 1.0,
            data_dir: PathBuf::from(DEFAULT_DATA_DIR),
            maps_dir: PathBuf::from("maps"),
            cleaning: CleaningConfig::default(),
            room: RoomConfigSection::default(),
            robot: RobotConfig::default(),
            mqtt: MqttConfig::default(),
            sensors: SensorsConfig::default(),
            lamp: LampConfig::default(),
            web: WebConfig::default(),
            homeassistant: HomeAssistantConfig::default(),
            history: HistoryConfig::default(),
            site: None,
            fleet: None,
        }
    }
}

/// The built-in virtual room, used when `[robot] address` is not set.
#[derive(Deserialize, Serialize, Clone, Debug, PartialEq, Default)]
#[serde(default, deny_unknown_fields)]
pub struct RoomConfigSection {
    /// A room file (the original environment's scene JSON); unset: the shipped default room.
    pub config: Option<PathBuf>,
    /// Where the built-in room listens; unset: a free port on 127.0.0.1.
    pub(crate) listen: Option<SocketAddr>,
    /// The rules the built-in room runs by (`square` or `original`), whatever the room file
    /// says; unset: the room file's `physics` (square when it has none).
    pub physics: Option<crate::room::PhysicsModel>,
}

/// Flags that override the file and the environment.
#[derive(Clone, Debug, Default, Serialize)]
pub struct Overrides {
    #[serde(skip_serializing_if = "Option::is_none")]
    pub(crate) time_scale: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub(crate) data_dir: Option<PathBuf>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub(crate) maps_dir: Option<PathBuf>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub(crate) robot: Option<RobotOverride>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub(crate) mqtt: Option<MqttOverride>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub(crate) web: Option<WebOverride>,
}

#[derive(Clone, Debug, Serialize)]
pub(crate) struct WebOverride {
    pub(crate) listen: SocketAddr,
}

#[derive(Clone, Debug, Default, Serialize)]
pub(crate) struct RobotOverride {
    pub(crate) address: String,
}

#[derive(Clone, Debug, Default, Serialize)]
pub(crate) struct MqttOverride {
    pub(crate) broker: String,
}

#[derive(Debug, thiserror::Error)]
pub(crate) enum ConfigError {
    /// Not `#[from]`: a source would make `{:#}` print figment's message twice.
    #[error("configuration: {0}")]
    Load(Box<figment::Error>),
    #[error("configuration: {key}: {problem}")]
    Invalid { key: &'static str, problem: String },
}

/// The file read when `--config` is not given, if it exists.
pub(crate) const DEFAULT_FILE: &str = "ddr.toml";

/// Where the gateway's own files go unless told otherwise: a folder of their own, which git
/// ignores, so running from the repository leaves nothing else behind.
pub(crate) const DEFAULT_DATA_DIR: &str = "data";

/// The `DDR_` variables that are not settings: the configuration file's name, the log format,
/// a prebuilt console for the tests. Read as settings, each would be an unknown key.
const NOT_SETTINGS: &[&str] = &["config", "log_format", "console_bundle"];

impl Config {
    /// Loads the configuration: defaults, then `file` (or `ddr.toml` if it exists), then the
    /// `DDR_` environment, then `overrides`. A named file that is missing is an error.
    pub(crate) fn load(file: Option<&Path>, overrides: &Overrides) -> Result<Config, ConfigError> {
        match file {
            Some(path) => Self::load_from(Toml::file_exact(path), overrides),
            None => Self::load_from(Toml::file(DEFAULT_FILE), overrides),
        }
    }

    /// As [`Config::load`], from `file` if it exists: for `ddr calibrate --write`, which
    /// creates the file it is given.
    pub(crate) fn load_if_there(file: &Path, overrides: &Overrides) -> Result<Config, ConfigError> {
        Self::load_from(Toml::file(file), overrides)
    }

    fn load_from(
        file: figment::providers::Data<Toml>,
        overrides: &Overrides,
    ) -> Result<Config, ConfigError> {
        let mut config: Config = Figment::from(Serialized::defaults(Config::default()))
            .merge(file)
            .merge(Env::prefixed("DDR_").ignore(NOT_SETTINGS).split("__"))
            .merge(Serialized::defaults(overrides))
            .extract()
            .map_err(|e| ConfigError::Load(Box::new(e)))?;
        config.validate()?;
        config.place_data();
        Ok(config.on_site())
    }

    /// The files a gateway from before `data_dir` kept in the current folder that are still
    /// there while the data is kept elsewhere: at start each is warned about, so a user who
    /// upgraded does not silently get a new operator and new secrets.
    pub(crate) fn data_left_behind(&self) -> Vec<PathBuf> {
        let here = Path::new(".");
        if self.data_dir.as_os_str().is_empty() || self.data_dir == here {
            return Vec::new();
        }
        let kept = [
            &self.web.users_file,
            &self.web.secret_file,
            &self.web.revoked_file,
            &self.mqtt.credentials_file,
        ];
        kept.into_iter()
            .filter_map(|path| path.file_name().map(PathBuf::from))
            .filter(|old| old.is_file() && !kept.iter().any(|k| k.as_path() == old.as_path()))
            .collect()
    }

    /// Puts each data file given as a relative path in `data_dir`.
    fn place_data(&mut self) {
        let dir = self.data_dir.clone();
        let history = self.history.file.as_mut();
        let site_key = self.site.as_mut().map(|site| &mut site.key_file);
        let paths = [
            Some(&mut self.maps_dir),
            Some(&mut self.web.users_file),
            Some(&mut self.web.secret_file),
            Some(&mut self.web.revoked_file),
            Some(&mut self.mqtt.credentials_file),
            history,
            site_key,
        ];
        for path in paths.into_iter().flatten() {
            if path.is_relative() {
                *path = dir.join(&*path);
            }
        }
    }

    /// On a site, the device topics left at their defaults become the robot's own, under
    /// `ddr/<site>/<robot>/` (`sensors/thermometer`, `sensors/clock`, `lamp/ctrl`, `state`):
    /// gateways sharing the site's broker would otherwise read each other's thermometers and
    /// clocks, blink each other's mock lamps and overwrite each other's retained state. A topic
    /// set by hand stays as set.
    pub(crate) fn on_site(mut self) -> Config {
        let Some(site) = &self.site else {
            return self;
        };
        let base = site.topic_base();
        let own = |topic: &mut String, default: String, leaf: &str| {
            if *topic == default {
                *topic = format!("{base}/{leaf}");
            }
        };
        own(
            &mut self.sensors.temperature_topic,
            SensorsConfig::default().temperature_topic,
            "sensors/thermometer",
        );
        own(
            &mut self.sensors.clock_topic,
            SensorsConfig::default().clock_topic,
            "sensors/clock",
        );
        own(
            &mut self.lamp.control_topic,
            LampConfig::default().control_topic,
            "lamp/ctrl",
        );
        own(
            &mut self.cleaning.state_topic,
            CleaningConfig::default().state_topic,
            "state",
        );
        self
    }

    /// Checks what serde cannot.
    pub(crate) fn validate(&self) -> Result<(), ConfigError> {
        let invalid = |key, problem: String| Err(ConfigError::Invalid { key, problem });
        if !(self.time_scale.is_finite() && self.time_scale > 0.0) {
            return invalid(
                "time_scale",
                format!("{} is not above zero", self.time_scale),
            );
        }
        let c = &self.cleaning;
        if !(1..=256).contains(&c.width) || !(1..=256).contains(&c.height) {
            return invalid(
                "cleaning.width/height",
                format!("{}×{} is not 1 to 256 tiles a side", c.width, c.height),
            );
        }
        if !c.max_temperature.is_finite() {
            return invalid("cleaning.max_temperature", "not a number".into());
        }
        if c.sonar_distance < 0 {
            return invalid("cleaning.sonar_distance", "below zero".into());
        }
        if c.stale_after_ms == 0 {
            return invalid("cleaning.stale_after_ms", "zero".into());
        }
        if let Some(Err(e)) = self.site.as_ref().map(SiteConfig::validate) {
            return invalid("site", e.to_string());
        }
        if let Some(Err(problem)) = self.fleet.as_ref().map(FleetConfig::validate) {
            return invalid("fleet", problem);
        }
        if let Err(e) = self.robot.validate() {
            return invalid("robot", e.to_string());
        }
        if let Err(problem) = self.homeassistant.validate() {
            return invalid("homeassistant", problem);
        }
        if let Some(listen) = self.room.listen {
            if !listen.ip().is_loopback() {
                // Whoever reaches the port drives the robot: the protocol has no login.
                return invalid(
                    "room.listen",
                    format!("{listen} is not a loopback address: the robot's port takes commands from anyone who reaches it"),
                );
            }
        }
        if let Err(e) = self.sensors.validate() {
            return invalid("sensors", e.to_string());
        }
        if let Some(hue) = &self.lamp.hue {
            if let Err(e) = hue.validate() {
                return invalid("lamp.hue", e.to_string());
            }
        }
        if self.lamp.period_ms == 0 {
            return invalid("lamp.period_ms", "zero".into());
        }
        if let Err(problem) = self.web.validate() {
            return invalid("web", problem);
        }
        if let Err(problem) = self.history.validate() {
            return invalid("history", problem);
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn on_a_site_the_default_device_topics_become_the_robots_own() {
        let mut config = Config::default();
        config.sensors.clock_topic = "house/clock".into();
        assert_eq!(config.clone().on_site(), config, "no site: nothing moves");
        config.site = Some(SiteConfig {
            name: "home".into(),
            robot: Some("kitchen".into()),
            key_file: "site-key".into(),
            command_window_ms: 5_000,
        });
        let scoped = config.on_site();
        assert_eq!(
            scoped.sensors.temperature_topic,
            "ddr/home/kitchen/sensors/thermometer"
        );
        assert_eq!(
            scoped.sensors.clock_topic, "house/clock",
            "set by hand: kept"
        );
        assert_eq!(scoped.lamp.control_topic, "ddr/home/kitchen/lamp/ctrl");
        assert_eq!(scoped.cleaning.state_topic, "ddr/home/kitchen/state");
        assert_eq!(scoped.clone().on_site(), scoped, "once is enough");
    }

    use super::*;
    use shared::TimeOfDay;

    #[test]
    #[allow(clippy::result_large_err)] // figment's Jail decides the closure's error type
    fn the_ddr_variables_that_are_not_settings_do_not_break_loading() {
        figment::Jail::expect_with(|jail| {
            jail.set_env("DDR_CONFIG", "elsewhere.toml");
            jail.set_env("DDR_LOG_FORMAT", "json");
            jail.set_env("DDR_CONSOLE_BUNDLE", "/nowhere");
            jail.set_env("DDR_TIME_SCALE", "3");
            let config = Config::load(None, &Overrides::default()).map_err(|e| e.to_string())?;
            assert_eq!(config.time_scale, 3.0);
            Ok(())
        });
    }

    #[test]
    fn defaults_follow_the_2018_design() {
        let c = Config::default();
        assert_eq!((c.cleaning.width, c.cleaning.height), (8, 8));
        assert_eq!(c.cleaning.max_temperature, 25.0);
        assert_eq!(c.cleaning.window_start, TimeOfDay::hm(9, 0));
        assert_eq!(c.cleaning.window_end, TimeOfDay::hm(11, 0));
        assert_eq!(c.lamp.period_ms, 1000);
        c.validate().unwrap();
    }

    #[test]
    fn a_built_in_room_off_loopback_is_refused() {
        let mut c = Config::default();
        c.room.listen = Some("0.0.0.0:8999".parse().unwrap());
        let err = c.validate().unwrap_err().to_string();
        assert!(err.contains("room.listen"), "{err}");
        c.room.listen = Some("127.0.0.1:8999".parse().unwrap());
        c.validate().unwrap();
    }

    #[test]
    fn the_example_file_parses_and_matches_the_defaults() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../ddr.example.toml");
        let text = std::fs::read_to_string(&path).unwrap();
        let parsed: Config = toml::from_str(&text).unwrap();
        assert_eq!(
            parsed,
            Config::default(),
            "keep ddr.example.toml in step with the defaults"
        );
    }

    #[test]
    #[allow(clippy::result_large_err)] // figment's Jail decides the closure's error type
    fn the_gateways_own_files_go_in_the_data_folder_unless_given_elsewhere() {
        figment::Jail::expect_with(|jail| {
            let c = Config::load(None, &Overrides::default()).map_err(|e| e.to_string())?;
            assert_eq!(c.web.users_file, Path::new("data/users.toml"));
            assert_eq!(c.web.secret_file, Path::new("data/jwt-secret"));
            assert_eq!(
                c.mqtt.credentials_file,
                Path::new("data/mqtt-credentials.toml")
            );
            assert_eq!(c.maps_dir, Path::new("data/maps"));
            assert_eq!(
                c.web.static_dir,
                Path::new("static"),
                "not the gateway's data"
            );
            jail.create_file("users.toml", "")?;
            assert_eq!(c.data_left_behind(), vec![PathBuf::from("users.toml")]);
            jail.create_file("ddr.toml", "[web]\nusers_file = \"/etc/ddr/users.toml\"\n")?;
            let overrides = Overrides {
                data_dir: Some(PathBuf::from(".")),
                ..Overrides::default()
            };
            let c = Config::load(None, &overrides).map_err(|e| e.to_string())?;
            assert_eq!(c.web.users_file, Path::new("/etc/ddr/users.toml"));
            assert_eq!(c.maps_dir, Path::new("./maps"));
            assert!(
                c.data_left_behind().is_empty(),
                "the current folder is the data folder"
            );
            Ok(())
        });
    }

    #[test]
    #[allow(clippy::result_large_err)] // figment's Jail decides the closure's error type
    fn a_file_then_the_environment_then_flags() {
        figment::Jail::expect_with(|jail| {
            jail.create_file(
                "mine.toml",
                "time_scale = 2.0\n[cleaning]\nmax_temperature = 30.0\nwidth = 10\n",
            )?;
            jail.set_env("DDR_CLEANING__WIDTH", "12");
            jail.set_env("DDR_HISTORY__KEEP_DAYS", "30");
            let overrides = Overrides {
                time_scale: Some(5.0),
                ..Overrides::default()
            };
            let c = Config::load(Some(Path::new("mine.toml")), &overrides)
                .map_err(|e| e.to_string())?;
            assert_eq!(c.cleaning.max_temperature, 30.0);
            assert_eq!(c.cleaning.width, 12);
            assert_eq!(c.time_scale, 5.0);
            assert_eq!(c.history.keep_days, 30);
            jail.create_file("bad.toml", "[cleaning]\nwindow_start = \"25:00\"\n")?;
            let err = Config::load(Some(Path::new("bad.toml")), &Overrides::default())
                .unwrap_err()
                .to_string();
            assert!(err.contains("window_start"), "{err}");
            jail.create_file("typo.toml", "[cleaning]\nmax_temprature = 3\n")?;
            assert!(Config::load(Some(Path::new("typo.toml")), &Overrides::default()).is_err());
            assert!(Config::load(Some(Path::new("missing.toml")), &Overrides::default()).is_err());
            Ok(())
        });
    }

    #[test]
    #[allow(clippy::result_large_err)] // figment's Jail decides the closure's error type
    fn the_fleets_database_comes_from_its_table_or_the_environment_and_must_parse() {
        figment::Jail::expect_with(|jail| {
            jail.create_file(
                "fleet.toml",
                "[fleet]\ndatabase = \"postgres://ddr@localhost/ddr\"\n",
            )?;
            let load = |file: &str| Config::load(Some(Path::new(file)), &Overrides::default());
            let c = load("fleet.toml").map_err(|e| e.to_string())?;
            let url = c.fleet.as_ref().map(|f| f.database.clone());
            assert_eq!(url.as_deref(), Some("postgres://ddr@localhost/ddr"));
            jail.create_file("odd.toml", "[fleet]\ndatabase = \"x\"\nspeed = 3\n")?;
            assert!(load("odd.toml").is_err(), "an unknown key");
            jail.create_file("bad.toml", "[fleet]\ndatabase = \"postgres://x@h:port/\"\n")?;
            let bad = load("bad.toml").map_err(|e| e.to_string());
            assert!(bad.is_err_and(|e| e.contains("fleet")));
            jail.set_env(
                "DDR_FLEET__DATABASE",
                "postgres://ddr:s3cret@db.lan:5433/site",
            );
            let c = load("fleet.toml").map_err(|e| e.to_string())?;
            let url = c.fleet.as_ref().map(|f| f.database.clone());
            assert_eq!(
                url.as_deref(),
                Some("postgres://ddr:s3cret@db.lan:5433/site")
            );
            Ok(())
        });
    }
}
