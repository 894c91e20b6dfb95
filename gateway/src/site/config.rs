//! The `[site]` settings: which site this gateway joins, as which robot, and the site's key.

use serde::{Deserialize, Serialize};
use std::path::PathBuf;

/// The `[site]` table. Without it a gateway keeps to itself, as it always did.
#[derive(Deserialize, Serialize, Clone, Debug, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct SiteConfig {
    /// The site's name: one topic level (`ddr/<site>/...`).
    pub name: String,
    /// This robot's name on the site; unset: the host's name.
    #[serde(default)]
    pub robot: Option<String>,
    /// The site's key (at least 32 bytes), shared by the fleet and every gateway of the site:
    /// a command is obeyed only with its signature. Made (0600) at the first start when the
    /// file does not exist; copy it to the other machines of the site.
    #[serde(default = "default_key_file")]
    pub key_file: PathBuf,
    /// How far a command's time may be from this gateway's clock, in milliseconds.
    #[serde(default = "default_window_ms")]
    pub command_window_ms: u64,
}

fn default_key_file() -> PathBuf {
    PathBuf::from("site-key")
}

fn default_window_ms() -> u64 {
    5_000
}

/// Why the `[site]` table cannot be used.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SiteConfigError {
    #[error("[site] {0} {1:?} must be 1 to 64 letters, digits, `_` or `-`")]
    BadName(&'static str, String),
    #[error("[site] command_window_ms must be 100 to 60000")]
    BadWindow,
}

/// Whether `name` may be one topic level: no wildcard, no separator, nothing a shell or a log
/// would mangle.
pub(crate) fn is_topic_name(name: &str) -> bool {
    !name.is_empty()
        && name.len() <= 64
        && name
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-')
}

impl SiteConfig {
    /// Checks the names and the window.
    pub(crate) fn validate(&self) -> Result<(), SiteConfigError> {
        if !is_topic_name(&self.name) {
            return Err(SiteConfigError::BadName("name", self.name.clone()));
        }
        if let Some(robot) = &self.robot {
            if !is_topic_name(robot) {
                return Err(SiteConfigError::BadName("robot", robot.clone()));
            }
        }
        if !(100..=60_000).contains(&self.command_window_ms) {
            return Err(SiteConfigError::BadWindow);
        }
        Ok(())
    }

    /// This robot's name: the configured one, else the host's (made a topic level), else `ddr`.
    /// Where this robot's topics live: `ddr/<site>/<robot>`.
    pub(crate) fn topic_base(&self) -> String {
        topic_base(&self.name, &self.robot_name())
    }

    pub(crate) fn robot_name(&self) -> String {
        if let Some(robot) = &self.robot {
            return robot.clone();
        }
        let host = std::fs::read_to_string("/proc/sys/kernel/hostname")
            .ok()
            .or_else(|| std::env::var("HOSTNAME").ok())
            .unwrap_or_default();
        let name: String = host
            .trim()
            .chars()
            .map(|c| {
                if c.is_ascii_alphanumeric() || c == '-' {
                    c
                } else {
                    '_'
                }
            })
            .take(64)
            .collect();
        if name.is_empty() {
            "ddr".to_owned()
        } else {
            name
        }
    }
}

/// The subtree of `robot` on `site`.
pub(crate) fn topic_base(site: &str, robot: &str) -> String {
    format!("ddr/{site}/{robot}")
}

#[cfg(test)]
mod tests {
    use super::*;

    fn site(name: &str, robot: Option<&str>) -> SiteConfig {
        SiteConfig {
            name: name.into(),
            robot: robot.map(Into::into),
            key_file: default_key_file(),
            command_window_ms: default_window_ms(),
        }
    }

    #[test]
    fn site_and_robot_names_are_single_topic_levels() {
        assert!(site("home", Some("kitchen-1")).validate().is_ok());
        for bad in ["", "a/b", "+", "#", "x y", &"n".repeat(65)] {
            assert!(site(bad, None).validate().is_err(), "{bad:?}");
            assert!(site("home", Some(bad)).validate().is_err(), "{bad:?}");
        }
        let host = site("home", None).robot_name();
        assert!(is_topic_name(&host), "{host:?}");
    }
}
